"""`maritime-sod calibrate-detector`: choose a detector's operating threshold on validation frames and store it.

Example:

    maritime-sod calibrate-detector --weights runs/det.pt --val runs/synth/splits/val.json \
        --images runs/synth/train_full/images --out runs/det.pt

Runs the pipeline of `maritime-sod detect` with its defaults (DSS v2, sliced, size prior, zoom verification, one box per object)
without a threshold on the full validation frames, picks the F1-best score threshold of class-agnostic matches
(IoU 0.5, maritime_sod.eval.operating) and writes the checkpoint with it in `meta["operating_threshold"]`
(threshold, precision, recall, F1, boxes per object, the curve). `maritime-sod detect` then uses it by default.

`--centerness-weight W` first sets how the detector scores a location (`DetectorConfig.centerness_weight`:
`sigmoid(cls) ** (1 - W) * sigmoid(ctr) ** W`; 0.5 is torchvision's FCOS) and stores it in the written checkpoint's
model options; the threshold is chosen with it, since every score changes with it.
"""
from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["register", "run"]


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("calibrate-detector", help="choose and store a detector's operating threshold",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", required=True, metavar="CKPT", help="detector checkpoint to calibrate")
    p.add_argument("--val", required=True, metavar="COCO", help="validation frames (COCO JSON with altitude meta)")
    p.add_argument("--images", metavar="DIR", help="image folder of --val (default: next to the JSON)")
    p.add_argument("--max-images", type=int, default=None, metavar="N", help="use the first N frames only")
    p.add_argument("--out", required=True, metavar="CKPT", help="checkpoint to write (may be --weights itself)")
    p.add_argument("--centerness-weight", type=float, default=None, metavar="W",
                   help="set the checkpoint's centerness weight in [0, 1] before calibrating (default: keep the "
                        "checkpoint's; 0.5 when it has none, torchvision's score)")
    p.add_argument("--device", default=None, help="cpu | cuda | cuda:N (default cpu)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from ..checkpoint_io import read_checkpoint, write_checkpoint
    from ..models.checkpoint import CHECKPOINT_FORMAT, load_detector
    from ..models.pipeline import calibrate_operating_threshold
    from ..validation import check_fraction
    from ._common import resolve_device

    for name, path in (("--weights", args.weights), ("--val", args.val)):
        if not Path(path).is_file():
            raise FileNotFoundError(f"{name}: no such file {path!r}")
    if args.max_images is not None and args.max_images < 1:
        raise ValueError(f"--max-images: expected an int >= 1, got {args.max_images}")
    if args.centerness_weight is not None:
        check_fraction("--centerness-weight", args.centerness_weight, what="a number in [0, 1]")
    device = None if args.device is None else resolve_device(args.device)
    ckpt = read_checkpoint(Path(args.weights), CHECKPOINT_FORMAT)
    weights = args.weights
    if args.centerness_weight is not None:  # the pipeline scores with it; the written checkpoint keeps it
        weights = load_detector(args.weights, device=device, centerness_weight=args.centerness_weight)
        ckpt.setdefault("model", {}).setdefault("overrides", {})["centerness_weight"] = float(args.centerness_weight)
    result = calibrate_operating_threshold(weights, args.val, image_dir=args.images,
                                           max_images=args.max_images, progress=not args.no_progress,
                                           device=device)
    ckpt.setdefault("meta", {})["operating_threshold"] = result
    write_checkpoint(Path(args.out), ckpt)
    weight = ckpt.get("model", {}).get("overrides", {}).get("centerness_weight", 0.5)
    print(f"centerness weight {weight:g}; operating threshold {result['threshold']:.3f}: precision "
          f"{result['precision']:.3f}, recall {result['recall']:.3f}, F1 {result['f1']:.3f}, {result['boxes_per_object']:.2f} boxes per object on "
          f"{result['num_images']} frames ({result['num_gt']} objects); wrote {args.out}")
    return 0
