"""`maritime-sod detect`: run the detector (DSS rescaling + sliced inference) on images.

Examples::

    maritime-sod detect photo.jpg --altitude 40 --out runs/detect
    maritime-sod detect images/ --meta instances_val.json --policy dss_v2 --out runs/detect
    maritime-sod detect images/ --policy none --weights my.pt --score-threshold 0.3 --out runs/detect

Writes `OUT/<image stem>.jpg` (boxes with class name and score) and `OUT/detections.json` (COCO results;
image ids from `--meta` when the file names match, else 1, 2, ... in the order processed (with `--meta`:
numbered after the file's largest id, so they never collide with an id of the file), listed in
`OUT/images.json`), and `OUT/run.json` (status, skipped inputs).

Safety (see maritime_sod.outputs): every file is written atomically and every image write is checked; `--out`
may not be the input folder (or the folder of `--meta`) unless `--overwrite`; two runs cannot share an
`--out` (lock file); images whose stems collide (`x.jpg`, `x.png`) are drawn to `x__jpg.jpg` and
`x__png.jpg`. An image that cannot be read is reported and skipped (exit status 1; `--strict`: stop, status
2); Ctrl-C keeps the results of the images done so far (`run.json`: "interrupted", status 130).

Extensions (e.g. a later `--two-stage` option) plug in with `register_extension`: they add arguments
and wrap the detector callable built by `build_pipeline`.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

from ._common import finite_float, positive_int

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
    alt.add_argument("--altitude", type=finite_float, metavar="M", help="flight altitude in metres (all images)")
    alt.add_argument("--meta", metavar="COCO.json", help="COCO/SeaDronesSee file with per-image altitude meta")
    p.add_argument("--camera", metavar="PRESET", help="camera preset (default: guessed from the image size)")
    p.add_argument("--policy", default="dss_v2", choices=["dss_v2", "dss_v1", "formula", "none"],
                   help="rescaling policy before slicing (default dss_v2; none: native resolution)")
    p.add_argument("--weights", metavar="CKPT", help="detector checkpoint (default: the shipped weights)")
    p.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    p.add_argument("--score-threshold", type=finite_float, default=0.3, help="minimal score kept (default 0.3)")
    p.add_argument("--tile-size", type=positive_int, default=640, help="tile side in pixels (default 640)")
    p.add_argument("--overlap", type=finite_float, default=0.2,
                   help="tile overlap ratio in [0, 1) (default 0.2; at most 10,000 tiles per frame)")
    p.add_argument("--batch-size", type=positive_int, default=8, help="tiles per forward pass")
    p.add_argument("--merge", default="nms", choices=["nms", "greedy_nmm", "nmm", "none"],
                   help="merging of tile predictions (default nms: best AP with the shipped weights)")
    p.add_argument("--match-metric", default=None, choices=["iou", "ios"],
                   help="merge metric (default iou for nms, ios for the merging methods)")
    p.add_argument("--match-threshold", type=finite_float, default=0.5, help="merge threshold in [0, 1] (0.5)")
    p.add_argument("--class-agnostic", action="store_true",
                   help="merge boxes across classes (one box per object when the detector hesitates between "
                        "classes; the kept box has the best score's class)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--no-draw", action="store_true", help="only write detections.json")
    p.add_argument("--strict", action="store_true",
                   help="stop at the first image that cannot be read (default: report it, skip it, exit status 1)")
    p.add_argument("--overwrite", action="store_true",
                   help="allow --out to be a folder holding the inputs (drawings may then replace input images)")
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


def check_options(args: argparse.Namespace) -> None:
    """Option checks whose errors name the option as typed (run before anything is loaded or written)."""
    from ..meta import check_altitude
    from ..tiling.camera import CAMERAS
    from ._common import check_tile_options, check_unit_interval

    check_altitude(getattr(args, "altitude", None), "--altitude")
    check_unit_interval(args.score_threshold, "--score-threshold")
    check_tile_options(args.tile_size, args.overlap)
    if args.merge != "none":
        check_unit_interval(args.match_threshold, "--match-threshold", open_low=args.merge != "nms")
    if args.camera is not None and args.camera not in CAMERAS:
        raise ValueError(f"--camera: expected one of {sorted(CAMERAS)}, got {args.camera!r}")


def build_pipeline(args: argparse.Namespace) -> Callable[..., List[Dict[str, Any]]]:
    """The ``detect(images, altitudes, metas)`` callable of the command (detector + DSS + extensions)."""
    from ..models import AltitudeAwareDetector, SlicedDetector, load_detector
    from ._common import resolve_device

    check_options(args)
    device = resolve_device(args.device)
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


def _line_of(text: str, needle: str) -> Optional[int]:
    """1-based line of the first occurrence of `needle` in `text` (None if absent)."""
    at = text.find(needle)
    return None if at < 0 else text.count("\n", 0, at) + 1


def _meta_lookup(meta_path: Optional[str]) -> Tuple[Dict[str, Tuple[int, Dict[str, Any]]], int]:
    """file name (and base name) -> (image id, meta dict) from a COCO file, and the file's largest image id.

    Every image's altitude, gimbal pitch and camera are checked here (maritime_sod.meta), so a bad value is an
    error naming the file, the image and its line, not an internal argument."""
    if not meta_path:
        return {}, 0
    from ..data.coco import CocoDetection, load_coco
    from ..meta import read_meta, resolve_camera

    if not Path(meta_path).is_file():
        raise FileNotFoundError(f"--meta: no such file {meta_path!r}")
    data = load_coco(meta_path)  # validated; errors name the file
    text = Path(meta_path).read_text(encoding="utf-8", errors="replace")
    for entry in data["images"]:  # the values as the user wrote them, before anything is derived from them
        name = str(entry["file_name"])
        try:
            raw = entry.get("meta")
            read_meta(raw if isinstance(raw, dict) else None, "meta")
            resolve_camera({k: v for k, v in entry.items() if k != "meta"}, "image")
        except ValueError as exc:
            line = _line_of(text, json.dumps(name))
            where = f"{meta_path}" + (f", line {line}" if line else "")
            raise ValueError(f"--meta {where}: image {name!r} (id {entry.get('id')}): {exc}") from None
    ds = CocoDetection(data, load_images=False)
    table: Dict[str, Tuple[int, Dict[str, Any]]] = {}
    for i, image_id in enumerate(ds.image_ids):
        entry = ds.image_entry(i)
        name = str(entry["file_name"])
        meta = ds.get_meta(i)
        written = read_meta(entry)["camera"]  # a camera the file names wins over the guess from the image size
        if written is not None:
            meta = {**meta, "camera": written.name}
        table[name] = (image_id, meta)
        table.setdefault(Path(name).name, (image_id, meta))
    return table, max(ds.image_ids, default=0)


def run(args: argparse.Namespace) -> int:
    import torch

    from ..data.coco import write_coco_results
    from ..data.image import image_to_uint8_hwc, load_image
    from ..outputs import OutputDir
    from ..tiling.grid import TileLimitError
    from ..utils.progress import progress
    from ._common import BatchRun, names_for, one_line, tile_limit_message

    check_options(args)
    files = find_images(Path(args.input))
    lookup, max_meta_id = _meta_lookup(args.meta)
    input_dirs = sorted({f.parent for f in files} | ({Path(args.meta).parent} if args.meta else set()))
    protected = files + [Path(p) for p in (args.meta, args.weights) if p]
    # the output folder is checked and locked before the model loads: a refused --out costs nothing
    with OutputDir(args.out, inputs=protected, input_dirs=input_dirs, allow_inputs=args.overwrite) as out:
        detect = build_pipeline(args)
        drawings = names_for(files, ".jpg")
        batch = BatchRun("detect", strict=args.strict)
        predictions, index = [], []
        missing_meta: List[str] = []
        next_id = max_meta_id + 1 if args.meta else 1
        items = progress(files, desc="detect", force=True) if not args.no_progress else files
        try:
            for path in items:
                # decoded pixels (uint8: DSS downscales them before the float conversion); unreadable -> skipped
                image = batch.read(path, lambda: load_image(path, dtype=torch.uint8))
                if image is None:
                    continue
                found = lookup.get(path.name)
                if found is None:
                    image_id, meta = next_id, None
                    next_id += 1
                    if args.meta:
                        missing_meta.append(path.name)
                else:
                    image_id, meta = found
                try:
                    pred = detect([image], [args.altitude], [meta])[0]
                except TileLimitError as exc:  # the options' fault, not the image's: stop, naming them
                    raise ValueError(tile_limit_message(exc, "--tile-size", args.tile_size, "--overlap",
                                                        args.overlap)) from None
                boxes, scores, labels = (pred["boxes"].cpu(), pred["scores"].cpu(), pred["labels"].cpu())
                if not args.no_draw:
                    canvas = draw_detections(image_to_uint8_hwc(image), boxes.tolist(), scores.tolist(),
                                             labels.tolist())
                    out.write_image(drawings[path], canvas)
                predictions.append({"image_id": image_id, "boxes": boxes, "scores": scores, "labels": labels})
                entry = {"id": image_id, "file_name": str(path), "detections": int(boxes.shape[0])}
                if not args.no_draw:
                    entry["drawing"] = drawings[path]
                index.append(entry)
                batch.done += 1
        except KeyboardInterrupt:
            batch.interrupted = True
        except BaseException as exc:
            batch.failed = one_line(exc)
            raise
        finally:  # also on an error: what is complete is written (atomically), run.json says how it ended
            if batch.done or batch.interrupted or batch.skipped:
                write_coco_results(out.target("detections.json"), predictions)
                out.write_json("images.json", index, indent=1)
            out.write_json("run.json", batch.record(len(files), images_without_meta=missing_meta), indent=1)
    total = sum(i["detections"] for i in index)
    print(f"{batch.done} image(s), {total} detection(s) -> {Path(args.out) / 'detections.json'}")
    batch.report(len(files), Path(args.out))
    if missing_meta:
        names = ", ".join(missing_meta[:5]) + (f" and {len(missing_meta) - 5} more" if len(missing_meta) > 5 else "")
        print(f"warning: {len(missing_meta)} image(s) not found in {args.meta} ({names}): no altitude from it, "
              f"ids numbered from {max_meta_id + 1}")
    return batch.exit_code()
