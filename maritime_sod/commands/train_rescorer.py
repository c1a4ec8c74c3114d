"""`maritime-sod train-rescorer`: train the candidate classifier that re-scores the detector's boxes.

Example (two sets of training frames, mined side by side, then one training run):

    maritime-sod train-rescorer --coco runs/synth_a/splits/train.json --images runs/synth_a/train_full/images \
        --mined-out runs/mined_a.pt
    maritime-sod train-rescorer --coco runs/synth_b/splits/train.json --images runs/synth_b/train_full/images \
        --mined-out runs/mined_b.pt
    maritime-sod train-rescorer --mined runs/mined_a.pt runs/mined_b.pt --out runs/rescorer.pt

Mining runs the detector (`--weights`, default the shipped one) through the pipeline of the DSS v2 benchmark row
(DSS v2, fitted 640 px tiles, NMS at IoU 0.3 per class, the size prior, the zoom verification; no rescorer) on
each frame, keeps its candidates (score >= `--min-score`, the 150 best), adds two jittered copies of every
ground-truth box and labels their crops by IoU with the ground truth (`maritime_sod.models.rescore_train`).
Training needs no detector: `--mined` reads the sets written by `--mined-out`. Without `--out` the command only
mines. The written checkpoint holds the classifier, its crop settings and the fusion `--weight`; the pipelines use
the shipped one by default (`maritime_sod/weights/rescorer.pt`). Frames used here must not be the ones the
operating threshold is calibrated on (`maritime-sod calibrate-detector`) or the benchmarks run on.

With `--box-head` the classifier also regresses each candidate's box; `--part-copies N` (mining) adds boxes of
the visible part of each object and `--part-cover F` (training) labels such part boxes as their objects, so the
head learns to grow them to the object. `--crop-size` and `--context` (mining) set the crops (default 32 px
of a window twice the box's long side); training takes them from the mined sets, which must agree, and the
checkpoint keeps them. `--calibrate CKPT --val COCO --out CKPT2` trains nothing: it calibrates
an existing rescorer's operating threshold (with `--refine-min` / `--refine-steps` / `--views` / `--weight` /
`--track-threshold` given: after setting them; `--track-threshold T` without `--val` sets only the score that
starts a track in `maritime-sod track`); the command is stored in the checkpoint's meta (`calibrated`, earlier
ones in `calibrated_before`).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._common import command_line

__all__ = ["register", "run", "mining_pipeline", "MINED_FORMAT"]

#: `format` of the files of `--mined-out`.
MINED_FORMAT = "maritime_sod.mined_candidates"


def register(subparsers) -> argparse.ArgumentParser:
    from ._common import nonnegative_float, positive_int

    p = subparsers.add_parser("train-rescorer", help="train the candidate classifier that re-scores detections",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--coco", nargs="+", default=[], metavar="COCO", help="training frames (COCO JSON with altitude meta)")
    p.add_argument("--images", nargs="+", default=[], metavar="DIR",
                   help="the image folder of each --coco file, in the same order (default: images/ next to each "
                        "JSON, else its folder)")
    p.add_argument("--weights", default=None, metavar="CKPT", help="detector whose candidates are mined (default: shipped)")
    p.add_argument("--max-images", type=positive_int, default=None, metavar="N", help="the first N frames of each set")
    p.add_argument("--min-score", type=float, default=0.1, metavar="S", help="candidates kept: score >= S (default 0.1)")
    p.add_argument("--part-copies", type=int, default=0, metavar="N",
                   help="also mine N boxes inside every ground-truth box (maritime_sod.models.rescore_train."
                        "part_boxes: what a box of an object's visible part looks like; default 0)")
    p.add_argument("--copies-only", action="store_true",
                   help="mine only the copies of the ground truth (jittered and --part-copies), no detector run "
                        "(fast; to add to a set mined with the detector)")
    p.add_argument("--mined-out", default=None, metavar="FILE", help="write the mined candidates here")
    p.add_argument("--crop-size", type=int, default=None, metavar="S",
                   help="mining: side of each candidate's crop in pixels, a multiple of 4 >= 8 "
                        "(RescorerConfig.crop_size; default 32); training takes it from the mined sets")
    p.add_argument("--context", type=float, default=None, metavar="C",
                   help="mining: each crop shows a window of C times its box's long side, C >= 1 "
                        "(RescorerConfig.context; default 2); training takes it from the mined sets")
    p.add_argument("--mined", nargs="+", default=[], metavar="FILE", help="mined sets to train on (from --mined-out)")
    p.add_argument("--out", default=None, metavar="CKPT", help="rescorer checkpoint to write")
    p.add_argument("--epochs", type=positive_int, default=6, metavar="N", help="passes over the crops (default 6)")
    p.add_argument("--max-minutes", type=nonnegative_float, default=None, metavar="M", help="stop training after M minutes")
    p.add_argument("--weight", type=float, default=None, metavar="W",
                   help="the classifier's share of the fused score stored in the checkpoint, in [0, 1] (default 0.5; "
                        "with --calibrate: the checkpoint's)")
    p.add_argument("--probability", choices=("class", "object"), default="class",
                   help="fuse the probability of the candidate's class (default) or of any object (stored)")
    p.add_argument("--val", default=None, metavar="COCO",
                   help="calibrate the operating threshold of the detector with this rescorer on these frames and "
                        "store it (maritime_sod.models.calibrate_operating_threshold)")
    p.add_argument("--val-images", default=None, metavar="DIR", help="the image folder of --val")
    p.add_argument("--box-head", action="store_true",
                   help="also train a box head that moves each looked-at box to the object's "
                        "(RescorerConfig(box_head=True); the rescorer then refines boxes and merges the ones that "
                        "come to overlap, CandidateRescorer(refine_boxes=...))")
    p.add_argument("--part-cover", type=float, default=None, metavar="F",
                   help="label a candidate with at least this share of its area inside an object (and IoU >= "
                        "--part-iou) as that object, not as ignored or background (part boxes; with --box-head "
                        "their box is regressed to the object's); default: as mined")
    p.add_argument("--part-iou", type=float, default=0.15, metavar="U",
                   help="the least IoU of a part box with its object (default 0.15)")
    p.add_argument("--box-weight", type=float, default=5.0, metavar="B",
                   help="the box loss's share with --box-head (default 5)")
    p.add_argument("--refine-min", type=float, default=None, metavar="D",
                   help="with --box-head: a box moves only when the head moves a corner by at least D of its "
                        "window (CandidateRescorer(refine_min=D), stored; default 0)")
    p.add_argument("--refine-steps", type=int, default=None, metavar="K",
                   help="with --box-head: regress a moved box K times, each from a crop at its new position "
                        "(CandidateRescorer(refine_steps=K), stored; default 1)")
    p.add_argument("--views", type=int, default=None, metavar="N",
                   help="average the classifier over N of a crop's dihedral views, 1, 2, 4 or 8 "
                        "(CandidateRescorer(views=N), stored; default 1; each view is one more classifier input)")
    p.add_argument("--track-threshold", type=float, default=None, metavar="T",
                   help="the score that starts a track in maritime-sod track with this rescorer, in [0, 1] "
                        "(CandidateRescorer(track_threshold=T), stored; chosen on validation flights, e.g. with "
                        "python -m benchmarks.descent --scenario sweep --replay-thresholds; default: none, tracks "
                        "start at the operating threshold)")
    p.add_argument("--calibrate", default=None, metavar="CKPT",
                   help="calibrate this rescorer checkpoint's operating threshold on --val instead of training "
                        "one (with --refine-min, --refine-steps, --views, --weight or --track-threshold given: set "
                        "first; with --track-threshold and no --val only that is set); writes --out")
    p.add_argument("--threads", type=positive_int, default=None, metavar="N", help="torch CPU threads")
    p.add_argument("--seed", type=int, default=0, help="jitter, initialisation and shuffling (default 0)")
    p.add_argument("--device", default=None, help="cpu | cuda | cuda:N for the mining's detector (default cpu)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def mining_pipeline(weights, device=None):
    """`pipeline(image, meta) -> dict` of the candidates mined: `detect`'s pipeline (`build_field_detector`) with no
    threshold, no class consensus and no rescorer, i.e. DSS v2 with the benchmark row's tiles, merge, size prior and
    zoom verification."""
    from ..models.pipeline import build_field_detector

    det = build_field_detector(weights, device=device, score_threshold=None, consensus_iou=None, rescorer=None)

    def run(image, meta):
        return det([image], metas=[meta])[0]

    return run


def _frames(ann: Path, image_dir, max_images):
    import torch

    from ..data.coco import CocoDetection
    from ..data.image import load_image

    ds = CocoDetection(ann, image_dir=image_dir, load_images=False)
    n = len(ds) if max_images is None else min(max_images, len(ds))
    for i in range(n):
        meta = ds.get_meta(i)
        target = ds.get_target(i)
        image = load_image(ds.image_path(i), dtype=torch.uint8)
        yield image, meta, target["boxes"], target["labels"], int(ds.image_ids[i])


def _ticker(name: str):
    def tick(count: int) -> None:
        print(f"\r{name}: {count} frames mined", end="", file=sys.stderr, flush=True)
    return tick


def _with_crop(config, option: str, **change):
    """`config` with one crop setting changed; RescorerConfig's check, its message naming the option."""
    from dataclasses import replace

    try:
        return replace(config, **change)
    except ValueError as e:
        raise ValueError(f"{option}: {e}") from None


def _calibrate(rescorer, args: argparse.Namespace) -> None:
    """Store in `rescorer` the operating threshold calibrated with it on `--val` (printed)."""
    from ..models.pipeline import calibrate_operating_threshold

    result = calibrate_operating_threshold(args.weights, args.val, image_dir=args.val_images,
                                           progress=not args.no_progress, rescorer=rescorer)
    rescorer.operating_threshold = float(result["threshold"])
    print(f"operating threshold with the rescorer {result['threshold']:.3f}: precision {result['precision']:.3f}, "
          f"recall {result['recall']:.3f}, F1 {result['f1']:.3f} on {result['num_images']} frames",
          file=sys.stderr)


def _rescorer_options(args: argparse.Namespace) -> dict:
    """The `CandidateRescorer` settings the command line gives (`--weight`, `--refine-min`, `--refine-steps`,
    `--views`, `--track-threshold`); those left out keep the checkpoint's (`--calibrate`) or the rescorer's
    defaults (training)."""
    given = {"weight": args.weight, "refine_min": args.refine_min, "refine_steps": args.refine_steps,
             "views": args.views, "track_threshold": args.track_threshold}
    return {k: v for k, v in given.items() if v is not None}


def _calibrate_only(args: argparse.Namespace) -> int:
    """`--calibrate CKPT`: an existing rescorer's operating threshold on `--val` (or, with `--track-threshold`
    and no `--val`, only its track threshold set), written to `--out`."""
    import torch

    from ..checkpoint_io import read_checkpoint
    from ..models.rescore import RESCORER_FORMAT, rescorer_from_checkpoint, save_rescorer

    if args.coco or args.mined:
        raise ValueError("--calibrate: trains nothing; give it without --coco / --mined")
    if args.val is None and args.track_threshold is None:
        raise ValueError("--calibrate: needs --val frames (or --track-threshold to set only that), got neither")
    if args.out is None:
        raise ValueError("--calibrate: needs an --out checkpoint to write")
    for option, path in (("--calibrate", args.calibrate), ("--val", args.val)):
        if path is None:
            continue
        if not Path(path).is_file():
            raise FileNotFoundError(f"{option}: no such file {path!r}")
    if Path(args.out).exists():
        raise FileExistsError(f"--out: {args.out!r} exists; remove it or choose another name")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    blob = read_checkpoint(Path(args.calibrate), RESCORER_FORMAT, label=f"--calibrate {args.calibrate!r}")
    rescorer = rescorer_from_checkpoint(blob, **_rescorer_options(args))
    if args.val is not None:
        _calibrate(rescorer, args)
    if rescorer.track_threshold is not None:
        op = rescorer.operating_threshold
        print(f"track threshold {rescorer.track_threshold:.3f} (maritime-sod track starts tracks there; operating "
              f"threshold {'none' if op is None else f'{op:.3f}'})", file=sys.stderr)
    meta = dict(blob.get("meta", {}))
    if "calibrated" in meta:  # an earlier calibration's command is kept, not replaced
        meta["calibrated_before"] = [*meta.get("calibrated_before", []), meta["calibrated"]]
    meta["calibrated"] = command_line()
    save_rescorer(args.out, rescorer, meta=meta)
    print(f"wrote {args.out}")
    return 0


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    import torch

    from ..checkpoint_io import write_checkpoint
    from ..models.rescore import VIEWS, CandidateRescorer, RescorerConfig, save_rescorer
    from ..models.rescore_train import MATCH_KEYS, MINED_KEYS, merge_mined, mine_candidates, train_classifier
    from ..validation import check_choice, check_fraction, check_int, check_number
    from ._common import resolve_device

    check_fraction("--weight", args.weight, allow_none=True)
    check_fraction("--refine-min", args.refine_min, allow_none=True)
    check_int("--refine-steps", args.refine_steps, minimum=1, allow_none=True, what="an int >= 1")
    check_fraction("--track-threshold", args.track_threshold, allow_none=True)
    if args.views is not None:
        check_choice("--views", args.views, VIEWS)
    check_fraction("--min-score", args.min_score)
    if args.calibrate is not None:
        return _calibrate_only(args)
    check_fraction("--part-cover", args.part_cover, allow_none=True)
    check_fraction("--part-iou", args.part_iou)
    check_number("--box-weight", args.box_weight, 0.0)
    if args.part_copies < 0:
        raise ValueError(f"--part-copies: expected a count >= 0, got {args.part_copies}")
    if args.copies_only and not args.coco:
        raise ValueError("--copies-only: needs --coco frames to copy the ground truth of")
    if not args.coco and not args.mined:
        raise ValueError("--coco / --mined: expected training frames to mine or mined sets to train on, got neither")
    if args.images and len(args.images) != len(args.coco):
        raise ValueError(f"--images: expected one folder per --coco file ({len(args.coco)}), got {len(args.images)}")
    if args.coco and args.out is None and args.mined_out is None:
        raise ValueError("--out / --mined-out: expected somewhere to write the result, got neither")
    if args.mined_out is not None and not args.coco:
        raise ValueError("--mined-out: needs --coco frames to mine")
    if args.coco and args.mined:
        raise ValueError("--coco / --mined: give either frames to mine or mined sets, not both")
    if args.val is not None and args.out is None:
        raise ValueError("--val: calibrates the trained rescorer, which needs --out")
    for option, paths in (("--coco", args.coco), ("--mined", args.mined), ("--val", [args.val] if args.val else [])):
        for path in paths:
            if not Path(path).is_file():
                raise FileNotFoundError(f"{option}: no such file {path!r}")
    for option, path in (("--out", args.out), ("--mined-out", args.mined_out)):
        if path is not None and Path(path).exists():
            raise FileExistsError(f"{option}: {path!r} exists; remove it or choose another name")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if (args.crop_size is not None or args.context is not None) and not args.coco:
        raise ValueError("--crop-size / --context: set the crops of mining (--coco); training on --mined sets "
                         "takes them from the sets")
    config = RescorerConfig()  # the crop settings of mining (no box head: that is the training's)
    if args.crop_size is not None:
        config = _with_crop(config, "--crop-size", crop_size=args.crop_size)
    if args.context is not None:
        config = _with_crop(config, "--context", context=args.context)
    if args.coco:
        device = None if args.device is None else resolve_device(args.device)
        pipeline = None if args.copies_only else mining_pipeline(args.weights, device)
        sets = []
        for k, ann in enumerate(args.coco):
            image_dir = Path(args.images[k]) if args.images else None  # None: the dataset's default
            tick = None if args.no_progress else _ticker(Path(ann).name)
            sets.append(mine_candidates(pipeline, _frames(Path(ann), image_dir, args.max_images), config,
                                        min_score=args.min_score, seed=args.seed + k, on_frame=tick,
                                        part_copies=args.part_copies))
            if tick is not None:
                print(file=sys.stderr)
        mined = merge_mined(sets)
        if args.mined_out is not None:
            write_checkpoint(Path(args.mined_out), {"format": MINED_FORMAT,
                                                    "config": config.to_dict(), **mined})
            print(f"mined {len(mined['labels'])} candidates ({int((mined['labels'] > 0).sum())} objects, "
                  f"{int((mined['labels'] == 0).sum())} background) into {args.mined_out}")
    else:
        sets, first = [], None
        for path in args.mined:
            from ..checkpoint_io import read_checkpoint

            blob = read_checkpoint(Path(path), MINED_FORMAT, label=f"--mined {str(path)!r}")
            stored = replace(RescorerConfig.from_dict(blob.get("config", {})), box_head=False)
            if first is None:
                first, config = path, stored  # the crop settings of the sets are the classifier's
            elif stored != config:
                raise ValueError(f"--mined: {str(path)!r} was mined with other crop settings than {str(first)!r}: "
                                 f"crop_size {stored.crop_size}, context {stored.context}, min_window "
                                 f"{stored.min_window} against {config.crop_size}, {config.context}, "
                                 f"{config.min_window}")
            sets.append({k: blob[k] for k in MINED_KEYS + MATCH_KEYS if k in blob})
        mined = merge_mined(sets)
    if args.out is None:
        return 0
    net = train_classifier(mined, replace(config, box_head=args.box_head), epochs=args.epochs,
                           max_minutes=args.max_minutes, seed=args.seed,
                           log=lambda line: print(line, file=sys.stderr, flush=True), part_cover=args.part_cover,
                           part_iou=args.part_iou, box_weight=args.box_weight)
    rescorer = CandidateRescorer(net, probability=args.probability, **_rescorer_options(args))
    if args.val is not None:
        _calibrate(rescorer, args)
    save_rescorer(args.out, rescorer,
                  meta={"command": command_line(),
                        "candidates": int((mined["labels"] >= 0).sum()), "epochs": args.epochs,
                        "box_head": bool(args.box_head), "part_cover": args.part_cover,
                        "detector": str(args.weights) if args.weights else "shipped"})
    print(f"wrote {args.out}")
    return 0
