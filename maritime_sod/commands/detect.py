"""``maritime-sod detect``: run the detector (DSS rescaling + sliced inference) on images.

Examples::

    maritime-sod detect photo.jpg --altitude 40 --out runs/detect
    maritime-sod detect images/ --meta instances_val.json --policy dss_v2 --out runs/detect
    maritime-sod detect images/ --policy none --weights my.pt --score-threshold 0.3 --out runs/detect

Writes ``OUT/<image stem>.jpg`` (boxes with class name and score) and ``OUT/detections.json`` (COCO results;
image ids from ``--meta`` when the file names match, else 1, 2, ... in the order processed, listed in
``OUT/images.json``).

Extensions (e.g. a later ``--two-stage`` option) plug in with :func:`register_extension`: they add arguments
and wrap the detector callable built by :func:`build_pipeline`.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

__all__ = ["register", "run", "build_pipeline", "register_extension", "draw_detections", "find_images"]

# (add_arguments(parser), wrap(args, detect_fn) -> detect_fn) pairs; see register_extension.
_EXTENSIONS: List[Tuple[Callable[[argparse.ArgumentParser], None], Callable[..., Any]]] = []

#: BGR colours per class id (OpenCV drawing).
_COLORS = {0: (128, 128, 128), 1: (0, 0, 255), 2: (255, 128, 0), 3: (0, 200, 255), 4: (0, 255, 0), 5: (255, 0, 255)}


def register_extension(add_arguments: Callable[[argparse.ArgumentParser], None],
                       wrap: Callable[[argparse.Namespace, Callable[..., Any]], Callable[..., Any]]) -> None:
    """Hook for optional stages: ``add_arguments(parser)`` adds options, ``wrap(args, detect)`` returns a new
    ``detect(images: list[Tensor[3, H, W]], altitudes: list[float|None], metas: list[dict|None]) ->
    list[dict(boxes, scores, labels)]`` (e.g. a two-stage filter around the detector). Register before
    :func:`register` runs (i.e. at import of the extension module)."""
    _EXTENSIONS.append((add_arguments, wrap))


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("detect", help="detect objects in images (DSS + sliced inference)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="IMAGE_OR_DIR", help="an image file or a folder of images")
    alt = p.add_mutually_exclusive_group()
    alt.add_argument("--altitude", type=float, metavar="M", help="flight altitude in metres (all images)")
    alt.add_argument("--meta", metavar="COCO.json", help="COCO/SeaDronesSee file with per-image altitude meta")
    p.add_argument("--camera", metavar="PRESET", help="camera preset (default: guessed from the image size)")
    p.add_argument("--policy", default="dss_v2", choices=["dss_v2", "dss_v1", "formula", "none"],
                   help="rescaling policy before slicing (default dss_v2; none: native resolution)")
    p.add_argument("--weights", metavar="CKPT", help="detector checkpoint (default: the shipped weights)")
    p.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    p.add_argument("--score-threshold", type=float, default=0.3, help="minimal score kept (default 0.3)")
    p.add_argument("--tile-size", type=int, default=640)
    p.add_argument("--overlap", type=float, default=0.2)
    p.add_argument("--batch-size", type=int, default=8, help="tiles per forward pass")
    p.add_argument("--merge", default="nms", choices=["nms", "greedy_nmm", "nmm", "none"],
                   help="merging of tile predictions (default nms: best AP with the shipped weights)")
    p.add_argument("--match-metric", default=None, choices=["iou", "ios"],
                   help="merge metric (default iou for nms, ios for the merging methods)")
    p.add_argument("--match-threshold", type=float, default=0.5)
    p.add_argument("--class-agnostic", action="store_true",
                   help="merge boxes across classes (one box per object when the detector hesitates between "
                        "classes; the kept box has the best score's class)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--no-draw", action="store_true", help="only write detections.json")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--two-stage", action="store_true",
                   help="two-stage detection: ROI proposals, then the detector only on crops around them")
    p.add_argument("--proposer", default="vae", choices=["vae", "otsu"],
                   help="first stage of --two-stage (default vae: the shipped VAE anomaly proposer; otsu: OpenCV)")
    for add_arguments, _ in _EXTENSIONS:
        add_arguments(p)
    p.set_defaults(func=run)
    return p


def find_images(path: Path) -> List[Path]:
    """The image files of ``path`` (a file, or a folder scanned non-recursively, sorted)."""
    from ..data.image import IMAGE_EXTENSIONS

    if path.is_file():
        return [path]
    if not path.is_dir():
        raise FileNotFoundError(f"IMAGE_OR_DIR: no such file or folder {str(path)!r}")
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file())
    if not files:
        raise ValueError(f"IMAGE_OR_DIR: expected image files ({', '.join(IMAGE_EXTENSIONS)}) in {str(path)!r}, "
                         "got none")
    return files


def build_pipeline(args: argparse.Namespace) -> Callable[..., List[Dict[str, Any]]]:
    """The ``detect(images, altitudes, metas)`` callable of the command (detector + DSS + extensions)."""
    import torch

    from ..models import AltitudeAwareDetector, SlicedDetector, load_detector

    if not 0.0 <= args.score_threshold <= 1.0:
        raise ValueError(f"--score-threshold: expected a float in [0, 1], got {args.score_threshold}")
    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    model = load_detector(args.weights, device=device)
    model.score_thresh = min(float(model.score_thresh), args.score_threshold)
    metric = args.match_metric or ("iou" if args.merge == "nms" else "ios")
    sliced = SlicedDetector(model, tile_size=args.tile_size, overlap=args.overlap, batch_size=args.batch_size,
                            merge=args.merge, match_metric=metric, match_threshold=args.match_threshold,
                            class_agnostic=getattr(args, "class_agnostic", False),
                            score_threshold=args.score_threshold)
    aware = AltitudeAwareDetector(sliced, policy=args.policy, camera=args.camera)
    if getattr(args, "two_stage", False):
        from ..models.two_stage import TwoStageDetector

        aware = TwoStageDetector.from_names(args.proposer, sliced, policy=args.policy, camera=args.camera)

    def detect(images, altitudes, metas):
        return aware(images, altitudes=altitudes, metas=metas)

    for _, wrap in _EXTENSIONS:
        detect = wrap(args, detect)
    return detect


def draw_detections(image_rgb, boxes, scores, labels):
    """Draw boxes with ``class score`` captions on a copy of ``image_rgb`` (ndarray[H, W, 3] uint8 RGB);
    returns ndarray[H, W, 3] uint8 BGR for ``cv2.imwrite``."""
    import cv2

    from ..classes import CLASS_NAMES

    canvas = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)
    thick = max(1, round(max(canvas.shape[:2]) / 1200))
    for (x1, y1, x2, y2), s, c in zip(boxes, scores, labels):
        color = _COLORS.get(int(c), (255, 255, 255))
        p1, p2 = (int(round(x1)), int(round(y1))), (int(round(x2)), int(round(y2)))
        cv2.rectangle(canvas, p1, p2, color, thick)
        text = f"{CLASS_NAMES.get(int(c), str(int(c)))} {s:.2f}"
        cv2.putText(canvas, text, (p1[0], max(p1[1] - 3, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.4 * thick, color,
                    thick, cv2.LINE_AA)
    return canvas


def _meta_lookup(meta_path: Optional[str]) -> Dict[str, Tuple[int, Dict[str, Any]]]:
    """file name (and base name) -> (image id, meta dict) from a COCO file."""
    if not meta_path:
        return {}
    from ..data.coco import CocoDetection

    ds = CocoDetection(meta_path, load_images=False)
    table: Dict[str, Tuple[int, Dict[str, Any]]] = {}
    for i, image_id in enumerate(ds.image_ids):
        meta = ds.get_meta(i)
        table[str(meta["file_name"])] = (image_id, meta)
        table.setdefault(Path(str(meta["file_name"])).name, (image_id, meta))
    return table


def run(args: argparse.Namespace) -> int:
    import cv2
    import torch

    from ..data.coco import write_coco_results
    from ..data.image import image_to_uint8_hwc, load_image
    from ..utils.progress import progress

    if args.altitude is not None and not args.altitude > 0:
        raise ValueError(f"--altitude: expected a positive number of metres, got {args.altitude}")
    files = find_images(Path(args.input))
    lookup = _meta_lookup(args.meta)
    detect = build_pipeline(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    predictions, index = [], []
    missing_meta = 0
    for n, path in enumerate(progress(files, desc="detect", force=not args.no_progress) if not args.no_progress
                             else files, start=1):
        image = load_image(path, dtype=torch.uint8)  # decoded pixels; DSS downscales them before float conversion
        image_id, meta = lookup.get(path.name, (n, None))
        if args.meta and meta is None:
            missing_meta += 1
        pred = detect([image], [args.altitude], [meta])[0]
        boxes, scores, labels = (pred["boxes"].cpu(), pred["scores"].cpu(), pred["labels"].cpu())
        predictions.append({"image_id": image_id, "boxes": boxes, "scores": scores, "labels": labels})
        index.append({"id": image_id, "file_name": str(path), "detections": int(boxes.shape[0])})
        if not args.no_draw:
            canvas = draw_detections(image_to_uint8_hwc(image), boxes.tolist(), scores.tolist(), labels.tolist())
            cv2.imwrite(str(out / f"{path.stem}.jpg"), canvas)
    write_coco_results(out / "detections.json", predictions)
    (out / "images.json").write_text(json.dumps(index, indent=1))
    total = sum(i["detections"] for i in index)
    print(f"{len(files)} image(s), {total} detection(s) -> {out / 'detections.json'}")
    if missing_meta:
        print(f"warning: {missing_meta} image(s) not found in {args.meta}: no altitude, ids numbered in order")
    return 0
