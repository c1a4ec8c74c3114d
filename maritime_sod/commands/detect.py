"""`maritime-sod detect`: what an operator is shown: one box per object, above a calibrated threshold, on images.

Examples:

    maritime-sod detect photo.jpg --altitude 40 --out runs/detect
    maritime-sod detect DJI_photos/ --geojson --verbose --out runs/detect      # altitude, attitude, GPS from XMP
    maritime-sod detect images/ --meta instances_val.json --out runs/detect
    maritime-sod detect images/ --policy none --no-consensus --score-threshold 0.3 --out runs/detect

The pipeline is maritime_sod.models.pipeline.build_field_detector with its defaults: each frame is rescaled by
the DSS policy for its altitude (`--policy`), sliced into tiles, merged (NMS), boxes of a size no object of their
class has at that altitude are dropped (the metric size prior; `--no-size-prior`), the best boxes of each frame are
looked at again at native resolution and re-scored (zoom verification, maritime_sod.models.verify; `--no-verify`),
boxes of different classes on one object become one box with the best class (class consensus; `--no-consensus` for per-class boxes), and boxes
below the operating threshold are not shown. That threshold is the one `maritime-sod calibrate-detector` chose on
validation frames and stored in the checkpoint (`meta["operating_threshold"]`); a checkpoint without one uses the
fallback (maritime_sod.models.pipeline.FALLBACK_THRESHOLD); `--score-threshold` overrides both.

Altitude, per image: `--altitude` (every image), else the `--meta` entry (SeaDronesSee / COCO meta keys, see
maritime_sod.meta), else for images without a `--meta` entry the DJI XMP packet of the photo
(`drone-dji:RelativeAltitude`, the height above the take-off point, read as the height above the sea; with
GimbalPitchDegree, GimbalYawDegree / FlightYawDegree, GimbalRollDegree and GpsLatitude / GpsLongitude). A frame
with no altitude stays at its native size and gets no size prior: a warning at the end counts them.

Writes:

- `OUT/<image stem>.jpg`: the boxes with class and score, a legend with the count per class and a title line
  (altitude and its source, camera, policy and scaled size, tiles); not with `--no-draw`.
- `OUT/detections.json`: COCO results (`image_id`, `category_id` = the best class, `bbox` [x, y, w, h],
  `score`) with, under the consensus, `class_scores` (every class's best score on that object, e.g.
  `{"swimmer": 0.71, "boat": 0.12, ...}`; COCO tools ignore the extra key). Image ids come from `--meta` when
  the file names match, else 1, 2, ... in the order processed (with `--meta`: numbered after the file's largest
  id, so they never collide with an id of the file).
- `OUT/images.json`: per image its id, file, size, camera, altitude and its source, the scaled size, the tiles,
  the count per class, the time, and (with `--geojson`) its camera position or why it has none.
- `OUT/detections.geojson` (`--geojson`): a FeatureCollection of Points, one per shown detection of every image
  with a camera position (GPS from XMP or `--meta`), an altitude and a known camera: the box centre's ray meets
  the sea plane (maritime_sod.geo.pixel_to_latlon with the camera preset's field of view, the yaw and the gimbal
  pitch; coordinates [longitude, latitude], WGS84). Properties: image, image_id, class, class_id, score, box
  (x1, y1, x2, y2 pixels). Images without a position are listed at the end with the reason.
- `OUT/run.json`: status, skipped inputs, the threshold and its origin, altitude sources, counts.

Console: a progress bar (or, with `--verbose`, one line per image: file, camera, altitude and source, scale,
tiles, boxes per class, milliseconds), then the count table (boxes per class per image and in total, images done
and skipped) and the warnings (frames without altitude, unreadable XMP, images without positions).

Safety (see maritime_sod.outputs): every file is written atomically and every image write is checked; `--out`
may not be the input folder (or the folder of `--meta`) unless `--overwrite`; two runs cannot share an
`--out` (lock file); images whose stems collide (`x.jpg`, `x.png`) are drawn to `x__jpg.jpg` and
`x__png.jpg`. An image that cannot be read is reported and skipped (exit status 1; `--strict`: stop, status
2); Ctrl-C keeps the results of the images done so far (`run.json`: "interrupted", status 130).

Extensions (e.g. a later stage) plug in with `register_extension`: they add arguments and wrap the detector
callable built by `build_pipeline`.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

from ._common import add_rescorer_arg, finite_float, positive_int

__all__ = ["register", "run", "build_pipeline", "register_extension", "find_images", "DetectPipeline",
           "FramePlan", "coco_results", "georeference", "counts_table", "FALLBACK_THRESHOLD_TEXT"]

# (add_arguments(parser), wrap(args, detect_fn) -> detect_fn) pairs; see register_extension.
_EXTENSIONS: List[Tuple[Callable[[argparse.ArgumentParser], None], Callable[..., Any]]] = []

#: maritime_sod.models.pipeline.FALLBACK_THRESHOLD as the help text writes it (importing the models package here
#: would cost every `maritime-sod` start a second; tests/commands/test_detect.py keeps the two equal).
FALLBACK_THRESHOLD_TEXT = "0.4"
#: maritime_sod.models.pipeline.DEFAULT_MAX_STRETCH as the help text writes it (kept equal by the same test file).
MAX_STRETCH_TEXT = "0.25"

#: maritime_sod.models.pipeline.DEFAULT_MERGE_IOU as the help text writes it (kept equal by the same test file).
MERGE_IOU_TEXT = "0.3"

#: Per-image lines of the final count table; longer runs print the total only (images.json has every image).
_TABLE_ROWS = 20


def register_extension(add_arguments: Callable[[argparse.ArgumentParser], None],
                       wrap: Callable[[argparse.Namespace, Callable[..., Any]], Callable[..., Any]]) -> None:
    """Hook for optional stages: `add_arguments(parser)` adds options, `wrap(args, detect)` returns a new
    `detect(images: list[Tensor[3, H, W]], altitudes: list[float|None], metas: list[dict|None]) ->
    list[dict(boxes, scores, labels[, class_scores])]` (e.g. a filter around the detector). Register before
    `register` runs (i.e. at import of the extension module)."""
    _EXTENSIONS.append((add_arguments, wrap))


def register(subparsers) -> argparse.ArgumentParser:
    from ..registry import names

    p = subparsers.add_parser("detect", help="detect objects in images: one box per object (DSS + sliced inference)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="IMAGE_OR_DIR", help="an image file or a folder of images")
    alt = p.add_mutually_exclusive_group()
    alt.add_argument("--altitude", type=finite_float, metavar="M",
                     help="flight altitude above the sea in metres (all images; overrides the XMP altitude)")
    alt.add_argument("--meta", metavar="COCO.json", help="COCO/SeaDronesSee file with per-image altitude meta "
                                                         "(and latitude/longitude for --geojson)")
    p.add_argument("--camera", metavar="PRESET", help="camera preset (default: the meta's, else guessed from the "
                                                      "image size)")
    p.add_argument("--policy", default="dss_v2", choices=names("scale policy"),
                   help="rescaling policy before slicing (default dss_v2; none: native resolution)")
    p.add_argument("--weights", metavar="CKPT", help="detector checkpoint (default: the shipped weights)")
    p.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    p.add_argument("--score-threshold", type=finite_float, default=None, metavar="X",
                   help="minimal score of a shown box, in [0, 1] (default: the operating threshold stored in the "
                        "checkpoint by maritime-sod calibrate-detector, meta['operating_threshold']; "
                        f"{FALLBACK_THRESHOLD_TEXT} when the checkpoint stores none)")
    p.add_argument("--no-consensus", action="store_true",
                   help="per-class boxes as the detector gives them (default: one box per object, the best class, "
                        "every class's score in detections.json)")
    p.add_argument("--consensus-iou", type=finite_float, default=0.5, metavar="IOU",
                   help="IoU at which boxes of different classes are one object (default 0.5)")
    p.add_argument("--class-agnostic", action="store_true",
                   help="older spelling of the default (one box per object, now the class consensus); cannot be "
                        "combined with --no-consensus")
    p.add_argument("--no-size-prior", action="store_true",
                   help="keep boxes of any metric size (default: drop sizes no object of the class has, whenever "
                        "the altitude and camera are known)")
    p.add_argument("--no-verify", action="store_true",
                   help="skip the zoom verification (default: each frame's 16 best boxes are looked at again in "
                        "128 px windows of the original frame and re-scored, maritime_sod.models.verify)")
    add_rescorer_arg(p, "each frame's best boxes", "the detector checkpoint's")
    p.add_argument("--full-image-pass", action="store_true",
                   help="also run the model once on each whole (scaled) frame resized to the tile size, for "
                        "objects larger than a tile")
    p.add_argument("--tile-size", type=positive_int, default=640, help="tile side in pixels (default 640)")
    p.add_argument("--overlap", type=finite_float, default=0.2,
                   help="tile overlap ratio in [0, 1) (default 0.2; at most 10,000 tiles per frame)")
    p.add_argument("--max-stretch", type=finite_float, default=None,
                   help=f"let tiles grow by up to this share of --tile-size where that saves a row or column of "
                        f"tiles, the overlap in pixels kept (default {MAX_STRETCH_TEXT}; 0: the fixed grid of the "
                        f"common tools)")
    p.add_argument("--max-tile-side", type=positive_int, default=None, metavar="N",
                   help="cut each (scaled) frame into the fewest tiles of at most N px a side instead, the overlap "
                        "in pixels of --tile-size kept: a frame that fits is one detector input and no overlap is "
                        "computed twice (faster on a CPU, a little less accurate: README, 'Covering tiles'; N >= "
                        "--tile-size; excludes --max-stretch)")
    p.add_argument("--batch-size", type=positive_int, default=None,
                   help="tiles per forward pass (default: chosen for the device, "
                        "maritime_sod.models.core.windows_per_call: on a CPU as many as fit in two 640 x 640 tiles, "
                        "which is faster there than larger calls; on a GPU 8)")
    p.add_argument("--merge", default="nms", choices=names("merge method"),
                   help="merging of tile predictions (default nms: best AP with the shipped weights)")
    p.add_argument("--match-metric", default=None, choices=names("box metric"),
                   help="merge metric (default iou for nms, ios for the merging methods)")
    p.add_argument("--match-threshold", type=finite_float, default=None,
                   help=f"merge threshold in [0, 1] (default {MERGE_IOU_TEXT}, chosen on validation frames: "
                        f"maritime_sod.models.pipeline.DEFAULT_MERGE_IOU)")
    p.add_argument("--geojson", action="store_true",
                   help="write OUT/detections.geojson: a point on the sea per shown detection of the images with "
                        "GPS (XMP or --meta latitude/longitude) and altitude")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--no-draw", action="store_true", help="only write the JSON files")
    p.add_argument("--strict", action="store_true",
                   help="stop at the first image that cannot be read (default: report it, skip it, exit status 1)")
    p.add_argument("--overwrite", action="store_true",
                   help="allow --out to be a folder holding the inputs (drawings may then replace input images)")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="one line per image (camera, altitude and source, scale, tiles, boxes per class, ms) "
                        "instead of the progress bar")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--two-stage", action="store_true",
                   help="two-stage detection: ROI proposals, then the detector only on crops around them")
    p.add_argument("--proposer", default="vae", choices=names("proposer"),
                   help="first stage of --two-stage (default vae: the shipped VAE anomaly proposer; otsu: OpenCV)")
    p.add_argument("--vae-weights", default=None, metavar="CKPT",
                   help="VAE checkpoint for --two-stage --proposer vae (written by `maritime-sod train-vae`; "
                        "default: the shipped maritime_sod/weights/vae_compact.pt)")
    for add_arguments, _ in _EXTENSIONS:
        add_arguments(p)
    p.set_defaults(func=run)
    return p


def find_images(path: Path) -> List[Path]:
    """The image files of `path` (a file, or a folder scanned non-recursively, sorted)."""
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
    from ._common import check_rescorer_option, check_tile_fitting, check_tile_options, check_unit_interval

    check_altitude(getattr(args, "altitude", None), "--altitude")
    check_rescorer_option(getattr(args, "rescorer", None))
    if args.score_threshold is not None:
        check_unit_interval(args.score_threshold, "--score-threshold")
    check_unit_interval(getattr(args, "consensus_iou", 0.5), "--consensus-iou")
    if getattr(args, "class_agnostic", False) and getattr(args, "no_consensus", False):
        raise ValueError("--class-agnostic: asks for one box per object (the default), --no-consensus for "
                         "per-class boxes; give one of them")
    check_tile_options(args.tile_size, args.overlap)
    check_tile_fitting(getattr(args, "max_stretch", None), getattr(args, "max_tile_side", None), args.tile_size,
                       "--tile-size")
    if args.merge != "none" and args.match_threshold is not None:
        check_unit_interval(args.match_threshold, "--match-threshold", open_low=args.merge != "nms")
    if args.camera is not None and args.camera not in CAMERAS:
        raise ValueError(f"--camera: expected one of {sorted(CAMERAS)}, got {args.camera!r}")
    vae_weights = getattr(args, "vae_weights", None)
    if vae_weights is not None:
        if not getattr(args, "two_stage", False) or args.proposer != "vae":
            got = f"--proposer {args.proposer}" if getattr(args, "two_stage", False) else "no --two-stage"
            raise ValueError(f"--vae-weights: needs --two-stage with --proposer vae, got {got}")
        if not Path(vae_weights).is_file():
            raise ValueError(f"--vae-weights: expected a VAE checkpoint file, got {vae_weights!r} (no such file)")


# ------------------------------------------------------------------------------------------------- pipeline
@dataclass
class FramePlan:
    """What the pipeline does with one frame (for the verbose line, the drawing's title and images.json).

    Attributes:
        width, height: the frame's size in pixels.
        altitude_m: the altitude used (None: unknown); camera: the preset name (None: unknown).
        gimbal_pitch: the meta's gimbal pitch as written (None: nadir assumed).
        scaled: (width, height) after the scale policy; tiles: detector inputs (tiles, plus the full-frame pass).
    """

    width: int
    height: int
    altitude_m: Optional[float]
    camera: Any
    gimbal_pitch: Optional[float]
    scaled: Tuple[int, int]
    tiles: int


class DetectPipeline:
    """The callable `detect(images, altitudes, metas) -> list of dicts` of the command, with what it runs.

    Attributes:
        field: the maritime_sod.models.pipeline.FieldDetector (consensus + threshold around DSS + slicing).
        threshold, threshold_source: the operating threshold and where it came from ("--score-threshold",
            "checkpoint", "rescorer" or "fallback").
        policy: the scale policy name; detect: the callable after the registered extensions wrapped it.
    """

    def __init__(self, field_detector: Any, threshold: float, threshold_source: str, args: argparse.Namespace):
        from torch import nn

        from ..models import AltitudeAwareDetector

        self.field = field_detector
        #: what `--rescorer` turned on (`maritime_sod.models.rescore.describe_rescorer`)
        self.rescorer = "off"
        self.threshold = float(threshold)
        self.threshold_source = threshold_source
        self.policy = args.policy
        self.tile_size = args.tile_size
        self.overlap = args.overlap
        self.sliced = field_detector_sliced(field_detector)
        self.full_image_pass = bool(getattr(args, "full_image_pass", False))
        self.two_stage = bool(getattr(args, "two_stage", False))
        # plans with the detector's own rules (maritime_sod.meta keys, camera choice), nothing is run
        self._planner = AltitudeAwareDetector(nn.Identity(), policy=args.policy, camera=args.camera,
                                              size_prior=None, verifier=None)

        def base(images, altitudes, metas):
            return self.field(images, altitudes=altitudes, metas=metas)

        detect = base
        for _, wrap in _EXTENSIONS:
            detect = wrap(args, detect)
        self.detect = detect

    def __call__(self, images, altitudes, metas):
        return self.detect(images, altitudes, metas)

    def plan(self, image: Any, altitude: Optional[float], meta: Optional[Mapping[str, Any]]) -> FramePlan:
        """The FramePlan of one image (Tensor[3, H, W]) with its `altitude` and `meta` as the detector gets them."""
        from ..tiling.grid import count_tiles

        h, w = int(image.shape[-2]), int(image.shape[-1])
        ((alt, cam, pitch),) = self._planner.frame_geometry([image], [altitude], [meta])
        nh, nw = (int(v) for v in self._planner.policy.target_size(h, w, altitude_m=alt, camera=cam))
        tiles = (self.sliced.count_tiles(nh, nw) if self.sliced is not None
                 else count_tiles(nh, nw, self.tile_size, self.overlap))
        if self.full_image_pass and max(nh, nw) > self.tile_size:
            tiles += 1
        return FramePlan(w, h, alt, cam, pitch, (nw, nh), tiles)

    def inputs_used(self, plan: FramePlan) -> Tuple[int, str]:
        """(count, word) of the detector inputs of the last call: tiles, or the two-stage detector's crops."""
        if self.two_stage:
            stats = getattr(self.field.detector, "last_stats", {}) or {}
            return int(stats.get("crops", 0) + stats.get("sliced_tiles", 0)), "crop"
        return plan.tiles, "tile"


def field_detector_sliced(field_detector: Any) -> Any:
    """The SlicedDetector inside a built pipeline (None when there is none): its cut counts the tiles."""
    from ..models import SlicedDetector

    sliced = getattr(getattr(field_detector, "detector", None), "sliced", None)
    return sliced if isinstance(sliced, SlicedDetector) else None


def operating_threshold(args: argparse.Namespace, rescorer: Any = None) -> Tuple[float, str]:
    """(threshold, source): `--score-threshold`, else the threshold calibrated with `rescorer` (the resolved
    `--rescorer`, when it stores one), else the checkpoint's stored operating threshold, else the fallback
    (maritime_sod.models.pipeline)."""
    from ..checkpoint_io import read_checkpoint
    from ..models.checkpoint import CHECKPOINT_FORMAT, default_weights_path
    from ..models.pipeline import FALLBACK_THRESHOLD, stored_operating_threshold

    if args.score_threshold is not None:
        return float(args.score_threshold), "--score-threshold"
    if rescorer is not None and rescorer.operating_threshold is not None:
        return rescorer.operating_threshold, "rescorer"
    path = Path(args.weights) if args.weights else default_weights_path()
    label = f"--weights {str(path)!r}" if args.weights else None
    stored = stored_operating_threshold(read_checkpoint(path, CHECKPOINT_FORMAT, label=label))
    if stored is not None:
        return stored, "checkpoint"
    return FALLBACK_THRESHOLD, "fallback"


def build_pipeline(args: argparse.Namespace) -> DetectPipeline:
    """The `detect(images, altitudes, metas)` callable of the command: build_field_detector with the options,
    wrapped by the registered extensions."""
    from ..models import load_detector
    from ..models.pipeline import build_field_detector
    from ..models.rescore import describe_rescorer
    from ._common import rescorer_option, resolve_device

    check_options(args)
    device = resolve_device(args.device)
    # read once: its threshold and the stage
    rescorer = rescorer_option(getattr(args, "rescorer", "none"), args.weights)
    threshold, source = operating_threshold(args, rescorer)
    model = load_detector(args.weights, device=device, fold_batchnorm=True)  # inference only
    two_stage = args.proposer if getattr(args, "two_stage", False) else None
    two_stage_options = None
    if two_stage == "vae" and getattr(args, "vae_weights", None) is not None:
        from ..vae.train import load_vae

        try:
            vae = load_vae(args.vae_weights, map_location=device)
        except ValueError as exc:
            raise ValueError(f"--vae-weights: {exc}") from exc
        two_stage_options = {"vae": vae}
    field_detector = build_field_detector(
        model, policy=args.policy, camera=args.camera, size_prior=None if args.no_size_prior else "default",
        score_threshold=threshold, consensus_iou=None if args.no_consensus else args.consensus_iou,
        tile_size=args.tile_size, overlap=args.overlap, batch_size=args.batch_size, merge=args.merge,
        match_metric=args.match_metric,
        **({} if args.match_threshold is None else {"match_threshold": args.match_threshold}),
        full_image_pass=args.full_image_pass, two_stage=two_stage, two_stage_options=two_stage_options,
        verifier=None if getattr(args, "no_verify", False) else "default",
        rescorer=rescorer,
        **({} if getattr(args, "max_stretch", None) is None else {"max_stretch": args.max_stretch}),
        max_tile_side=getattr(args, "max_tile_side", None))
    pipeline = DetectPipeline(field_detector, threshold, source, args)
    pipeline.rescorer = describe_rescorer(getattr(args, "rescorer", "none"), rescorer)
    return pipeline


# ---------------------------------------------------------------------------------------------------- inputs
def _line_of(text: str, needle: str) -> Optional[int]:
    """1-based line of the first occurrence of `needle` in `text` (None if absent)."""
    at = text.find(needle)
    return None if at < 0 else text.count("\n", 0, at) + 1


@dataclass
class _Entry:
    image_id: int
    meta: Dict[str, Any]
    position: Optional[Tuple[float, float]] = None
    yaw_deg: Optional[float] = None


def _meta_lookup(meta_path: Optional[str], positions: bool = False) -> Tuple[Dict[str, _Entry], int]:
    """file name (and base name) -> _Entry (image id, meta dict, camera position) from a COCO file, and the
    file's largest image id.

    Every image's altitude, gimbal pitch and camera (and with `positions` its latitude/longitude and heading) are
    checked here (maritime_sod.meta), so a bad value is an error naming the file, the image and its line, not an
    internal argument."""
    if not meta_path:
        return {}, 0
    from ..data.coco import CocoDetection, load_coco
    from ..meta import read_meta, resolve_camera, resolve_position, resolve_yaw

    if not Path(meta_path).is_file():
        raise FileNotFoundError(f"--meta: no such file {meta_path!r}")
    data = load_coco(meta_path)  # validated; errors name the file
    text = Path(meta_path).read_text(encoding="utf-8", errors="replace")
    poses: Dict[str, Tuple[Optional[Tuple[float, float]], Optional[float]]] = {}
    for entry in data["images"]:  # the values as the user wrote them, before anything is derived from them
        name = str(entry["file_name"])
        try:
            raw = entry.get("meta")
            read_meta(raw if isinstance(raw, dict) else None, "meta")
            resolve_camera({k: v for k, v in entry.items() if k != "meta"}, "image")
            if positions:
                poses[name] = (resolve_position(entry, "image"), resolve_yaw(entry, "image"))
        except ValueError as exc:
            line = _line_of(text, json.dumps(name))
            where = f"{meta_path}" + (f", line {line}" if line else "")
            raise ValueError(f"--meta {where}: image {name!r} (id {entry.get('id')}): {exc}") from None
    ds = CocoDetection(data, load_images=False)
    table: Dict[str, _Entry] = {}
    for i, image_id in enumerate(ds.image_ids):
        entry = ds.image_entry(i)
        name = str(entry["file_name"])
        meta = ds.get_meta(i)
        written = read_meta(entry)["camera"]  # a camera the file names wins over the guess from the image size
        if written is not None:
            meta = {**meta, "camera": written.name}
        position, yaw = poses.get(name, (None, None))
        record = _Entry(image_id, meta, position, yaw)
        table[name] = record
        table.setdefault(Path(name).name, record)
    return table, max(ds.image_ids, default=0)


@dataclass
class _Frame:
    """One image's inputs: id, the meta the detector gets, the altitude's source, the camera pose for --geojson."""

    image_id: int
    meta: Optional[Dict[str, Any]]
    altitude_source: str = "none"
    position: Optional[Tuple[float, float]] = None
    position_source: Optional[str] = None
    yaw_deg: Optional[float] = None
    pitch_deg: Optional[float] = None  # DJI convention (0 horizon, -90 nadir); None: nadir assumed
    roll_deg: Optional[float] = None
    notes: List[str] = field(default_factory=list)


def _xmp_frame(path: Path, image_id: int, altitude: Optional[float]) -> _Frame:
    """The _Frame of an image without a --meta entry: its DJI XMP telemetry, if any (maritime_sod.telemetry)."""
    from ..telemetry import TelemetryError, xmp_record

    frame = _Frame(image_id, None, "--altitude" if altitude is not None else "none")
    try:
        rec = xmp_record(path)
    except (TelemetryError, OSError) as exc:
        frame.notes.append(f"XMP telemetry unreadable ({' '.join(str(exc).split())})")
        return frame
    if rec is None:
        return frame
    meta: Dict[str, Any] = {}
    if rec.gimbal_pitch_deg is not None:
        meta["gimbal_pitch"] = rec.gimbal_pitch_deg  # DJI convention; the size prior reads its magnitude
        frame.pitch_deg = rec.gimbal_pitch_deg
    if altitude is None and rec.rel_altitude_m is not None:
        if rec.rel_altitude_m > 0:
            meta["altitude_m"] = rec.rel_altitude_m
            frame.altitude_source = "XMP"
        else:
            frame.notes.append(f"XMP RelativeAltitude {rec.rel_altitude_m:g} m is not above the sea")
    frame.meta = meta or None
    if rec.latitude is not None and rec.longitude is not None:
        frame.position, frame.position_source = (rec.latitude, rec.longitude), "XMP"
    frame.yaw_deg = rec.gimbal_yaw_deg if rec.gimbal_yaw_deg is not None else rec.heading_deg
    frame.roll_deg = rec.gimbal_roll_deg
    return frame


def _meta_frame(entry: _Entry, altitude: Optional[float]) -> _Frame:
    from ..meta import resolve_altitude

    frame = _Frame(entry.image_id, entry.meta)
    if altitude is not None:
        frame.altitude_source = "--altitude"
    elif resolve_altitude(entry.meta) is not None:
        frame.altitude_source = "meta"
    if entry.position is not None:
        frame.position, frame.position_source = entry.position, "meta"
    frame.yaw_deg = entry.yaw_deg
    pitch = entry.meta.get("gimbal_pitch")
    if pitch is not None:
        from ..models.size_prior import dji_pitch

        frame.pitch_deg = dji_pitch(pitch)  # SeaDronesSee writes nadir as +90, DJI as -90
    return frame


# ---------------------------------------------------------------------------------------------------- outputs
def coco_results(image_id: int, prediction: Mapping[str, Any]) -> List[Dict[str, Any]]:
    """COCO results of one image's prediction (boxes Tensor[K, 4] x1, y1, x2, y2, scores, labels and optionally
    class_scores Tensor[K, C]): `image_id`, `category_id` (the label: the best class under the consensus),
    `bbox` [x, y, w, h], `score`, and with class_scores `class_scores` {class name: score} for the target classes
    (rounded to 4 decimals)."""
    from ..classes import CLASS_NAMES, TARGET_CLASS_IDS
    from ..data.coco import predictions_to_coco_results

    rows = predictions_to_coco_results([{"image_id": image_id, "boxes": prediction["boxes"],
                                         "scores": prediction["scores"], "labels": prediction["labels"]}])
    class_scores = prediction.get("class_scores")
    if class_scores is not None:
        for row, scores in zip(rows, class_scores.detach().cpu().tolist()):
            row["class_scores"] = {CLASS_NAMES[c]: round(float(scores[c]), 4) for c in TARGET_CLASS_IDS
                                   if c < len(scores)}
    return rows


def georeference(boxes: Any, width: int, height: int, hfov_deg: float, latitude: float, longitude: float,
                 altitude_m: float, yaw_deg: float = 0.0, pitch_deg: float = -90.0, roll_deg: float = 0.0):
    """WGS84 (lat, lon) of each box centre on the sea plane (maritime_sod.geo.pixel_to_latlon).

    Args:
        boxes (Tensor[K, 4] or K x 4 numbers): x1, y1, x2, y2 in pixels of the `width` x `height` image.
        hfov_deg: the field of view along the image width; the pose as in pixel_to_latlon (DJI pitch, -90 nadir).

    Returns:
        (lat ndarray[K], lon ndarray[K]) float64, NaN for boxes whose centre looks at or above the horizon.
    """
    import numpy as np

    from ..geo import pixel_to_latlon

    b = np.asarray(boxes.detach().cpu().numpy() if hasattr(boxes, "detach") else boxes, dtype=np.float64)
    b = b.reshape(-1, 4)
    if b.shape[0] == 0:
        return np.zeros(0), np.zeros(0)
    u, v = (b[:, 0] + b[:, 2]) / 2.0, (b[:, 1] + b[:, 3]) / 2.0
    lat, lon = pixel_to_latlon(u, v, width=width, height=height, hfov_deg=hfov_deg, latitude=latitude,
                               longitude=longitude, altitude_m=altitude_m, yaw_deg=yaw_deg, pitch_deg=pitch_deg,
                               roll_deg=roll_deg, above_horizon="nan")
    return np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)


def counts_table(rows: Sequence[Tuple[str, Mapping[int, int]]], total_label: str,
                 max_rows: int = _TABLE_ROWS) -> str:
    """The count table: one line per (image name, {class id: boxes}) (at most `max_rows`, else the total only),
    then the total line labelled `total_label`; columns are the target classes and the total."""
    from ..classes import CLASS_NAMES, TARGET_CLASS_IDS

    names = [CLASS_NAMES[c] for c in TARGET_CLASS_IDS]
    totals = {c: sum(r.get(c, 0) for _, r in rows) for c in TARGET_CLASS_IDS}
    shown = list(rows) if len(rows) <= max_rows else []
    first = max([len("image"), len(total_label)] + [len(n) for n, _ in shown])
    widths = [max(len(n), len(str(totals[c]))) for n, c in zip(names, TARGET_CLASS_IDS)]
    tw = max(len("total"), len(str(sum(totals.values()))))

    def line(label: str, counts: Mapping[int, int]) -> str:
        cells = [f"{counts.get(c, 0):>{w}d}" for c, w in zip(TARGET_CLASS_IDS, widths)]
        return "  ".join([f"{label:<{first}}", *cells, f"{sum(counts.get(c, 0) for c in TARGET_CLASS_IDS):>{tw}d}"])

    header = "  ".join([f"{'image':<{first}}", *[f"{n:>{w}}" for n, w in zip(names, widths)], f"{'total':>{tw}}"])
    return "\n".join([header] + [line(n, r) for n, r in shown] + [line(total_label, totals)])


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}{'es' if word.endswith('x') else 's'}"


def _listing(names: Sequence[str], limit: int = 5) -> str:
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def _altitude_text(plan: FramePlan, source: str) -> str:
    return "no altitude" if plan.altitude_m is None else f"altitude {plan.altitude_m:.1f} m ({source})"


def _scale_text(plan: FramePlan, policy: str) -> str:
    (w, h), (nw, nh) = (plan.width, plan.height), plan.scaled
    if (nw, nh) == (w, h):
        return f"{w}x{h} native ({policy})"
    return f"{w}x{h} -> {nw}x{nh} ({policy})"


def _class_counts(labels: Sequence[int]) -> Dict[int, int]:
    counts: Dict[int, int] = {}
    for c in labels:
        counts[int(c)] = counts.get(int(c), 0) + 1
    return counts


def _counts_text(counts: Mapping[int, int]) -> str:
    from ..classes import CLASS_NAMES

    n = sum(counts.values())
    parts = [f"{CLASS_NAMES.get(c, str(c))} {k}" for c, k in sorted(counts.items()) if k]
    return _plural(n, "box") + (f" ({', '.join(parts)})" if parts else "")


def _threshold_text(pipeline: DetectPipeline) -> str:
    source = {"--score-threshold": "--score-threshold",
              "checkpoint": "the operating threshold stored in the checkpoint",
              "rescorer": "the operating threshold calibrated with the rescorer",
              "fallback": "the fallback: the checkpoint stores no operating threshold; maritime-sod "
                          "calibrate-detector chooses one"}[pipeline.threshold_source]
    return f"score >= {pipeline.threshold:.3f} ({source})"


def run(args: argparse.Namespace) -> int:
    import torch

    from ..classes import CLASS_NAMES
    from ..data.image import image_to_uint8_hwc
    from ..data.loader import FrameLoader
    from ..draw import draw_detections
    from ..outputs import OutputDir
    from ..tiling.grid import TileLimitError
    from ..utils.progress import progress
    from ._common import BatchRun, names_for, one_line, tile_limit_message

    from ..distributed import run_sharded_detect, world_size

    if world_size() > 1 and getattr(args, "files", None) is None:  # torchrun: shard, run, gather (issue 16)
        return run_sharded_detect(args, run)
    check_options(args)
    files = args.files if getattr(args, "files", None) is not None else find_images(Path(args.input))
    lookup, max_meta_id = _meta_lookup(args.meta, positions=args.geojson)
    input_dirs = sorted({f.parent for f in files} | ({Path(args.meta).parent} if args.meta else set()))
    protected = files + [Path(p) for p in (args.meta, args.weights) if p]
    geojson_name = "detections.geojson"
    # the output folder is checked and locked before the model loads: a refused --out costs nothing
    with OutputDir(args.out, inputs=protected, input_dirs=input_dirs, allow_inputs=args.overwrite) as out:
        pipeline = build_pipeline(args)
        drawings = names_for(files, ".jpg")
        batch = BatchRun("detect", strict=args.strict)
        results: List[Dict[str, Any]] = []
        index: List[Dict[str, Any]] = []
        rows: List[Tuple[str, Dict[int, int]]] = []
        features: List[Dict[str, Any]] = []
        missing_meta: List[str] = []
        no_altitude: List[str] = []
        no_camera: List[str] = []
        notes: List[str] = []
        no_position: List[Tuple[str, str]] = []
        no_heading: List[str] = []
        above_horizon = 0
        georeferenced = 0
        sources: Dict[str, int] = {}
        next_id = max_meta_id + 1 if args.meta else 1
        show_bar = not (args.no_progress or args.verbose)
        frames = FrameLoader(files, workers=getattr(args, "workers", 0), device=args.device)  # --workers N
        items = progress(files, desc="detect", force=True) if show_bar else files
        try:
            for number, path in enumerate(items, 1):
                # decoded pixels (uint8: DSS downscales them before the float conversion); unreadable -> skipped
                image = batch.read(path, lambda: frames.get(path))
                if image is None:
                    continue
                entry = lookup.get(path.name)
                if entry is None:
                    if args.meta:
                        missing_meta.append(path.name)
                    frame = _xmp_frame(path, next_id, args.altitude)
                    next_id += 1
                else:
                    frame = _meta_frame(entry, args.altitude)
                plan = pipeline.plan(image, args.altitude, frame.meta)
                if plan.altitude_m is None:
                    frame.altitude_source = "none"
                start = time.perf_counter()
                try:
                    pred = pipeline([image], [args.altitude], [frame.meta])[0]
                except TileLimitError as exc:  # the options' fault, not the image's: stop, naming them
                    raise ValueError(tile_limit_message(exc, "--tile-size", args.tile_size, "--overlap",
                                                        args.overlap)) from None
                ms = (time.perf_counter() - start) * 1000.0
                pred = {k: (v.cpu() if isinstance(v, torch.Tensor) else v) for k, v in pred.items()}
                boxes, scores, labels = pred["boxes"], pred["scores"], pred["labels"]
                counts = _class_counts(labels.tolist())
                n_inputs, word = pipeline.inputs_used(plan)
                camera = plan.camera.name if plan.camera is not None else None
                if not args.no_draw:
                    title = " | ".join([
                        "no altitude" if plan.altitude_m is None
                        else f"{plan.altitude_m:.1f} m ({frame.altitude_source})",
                        camera or "camera unknown", f"{args.policy} {plan.scaled[0]}x{plan.scaled[1]}",
                        _plural(n_inputs, word)])
                    canvas = draw_detections(image_to_uint8_hwc(image), boxes.tolist(), scores.tolist(),
                                             labels.tolist(), legend=True, title=title)
                    out.write_image(drawings[path], canvas)
                # --geojson: the box centres on the sea
                image_features: List[Dict[str, Any]] = []
                reason = None
                if args.geojson:
                    if frame.position is None:
                        reason = "no GPS position (no latitude/longitude in --meta or XMP GpsLatitude/GpsLongitude)"
                    elif plan.altitude_m is None:
                        reason = "no altitude"
                    elif plan.camera is None:
                        reason = (f"camera unknown for a {plan.width}x{plan.height} image (give --camera): no "
                                  "field of view")
                    else:
                        hfov = plan.camera.with_size(plan.width, plan.height).hfov_deg
                        yaw = frame.yaw_deg if frame.yaw_deg is not None else 0.0
                        if frame.yaw_deg is None:
                            no_heading.append(path.name)
                        lat, lon = georeference(boxes, plan.width, plan.height, hfov, frame.position[0],
                                                frame.position[1], plan.altitude_m, yaw,
                                                -90.0 if frame.pitch_deg is None else frame.pitch_deg,
                                                frame.roll_deg or 0.0)
                        for k in range(boxes.shape[0]):
                            if not (math.isfinite(lat[k]) and math.isfinite(lon[k])):
                                above_horizon += 1
                                continue
                            c = int(labels[k])
                            image_features.append({
                                "type": "Feature",
                                "geometry": {"type": "Point",
                                             "coordinates": [round(float(lon[k]), 8), round(float(lat[k]), 8)]},
                                "properties": {"image": path.name, "image_id": frame.image_id,
                                               "class": CLASS_NAMES.get(c, str(c)), "class_id": c,
                                               "score": round(float(scores[k]), 4),
                                               "box": [round(float(x), 2) for x in boxes[k].tolist()]}})
                results.extend(coco_results(frame.image_id, pred))
                features.extend(image_features)
                record: Dict[str, Any] = {
                    "id": frame.image_id, "file_name": str(path), "width": plan.width, "height": plan.height,
                    "camera": camera, "altitude_m": plan.altitude_m, "altitude_source": frame.altitude_source,
                    "scaled_size": list(plan.scaled), "policy": args.policy, f"{word}s": n_inputs,
                    "detections": int(boxes.shape[0]),
                    "counts": {CLASS_NAMES.get(c, str(c)): k for c, k in sorted(counts.items())},
                    "ms": round(ms, 1)}
                if args.geojson:
                    if reason is None:
                        georeferenced += 1
                        record["position"] = {
                            "latitude": frame.position[0], "longitude": frame.position[1],
                            "source": frame.position_source, "altitude_m": plan.altitude_m,
                            "yaw_deg": frame.yaw_deg, "pitch_deg": frame.pitch_deg, "roll_deg": frame.roll_deg}
                    else:
                        record["no_position"] = reason
                        no_position.append((path.name, reason))
                if frame.notes:
                    record["notes"] = list(frame.notes)
                    notes.extend(f"{path.name}: {n}" for n in frame.notes)
                if not args.no_draw:
                    record["drawing"] = drawings[path]
                index.append(record)
                rows.append((path.name, counts))
                sources[frame.altitude_source] = sources.get(frame.altitude_source, 0) + 1
                if plan.altitude_m is None:
                    no_altitude.append(path.name)
                elif plan.camera is None:
                    no_camera.append(f"{path.name} ({plan.width}x{plan.height})")
                batch.done += 1
                if args.verbose:
                    print(f"[{number}/{len(files)}] {path.name}: camera {camera or 'unknown'}, "
                          f"{_altitude_text(plan, frame.altitude_source)}, {_scale_text(plan, args.policy)}, "
                          f"{_plural(n_inputs, word)}, {_counts_text(counts)}, {ms:.0f} ms", flush=True)
        except KeyboardInterrupt:
            batch.interrupted = True
        except BaseException as exc:
            batch.failed = one_line(exc)
            raise
        finally:  # also on an error: what is complete is written (atomically), run.json says how it ended
            written_geojson = False
            if batch.done or batch.interrupted or batch.skipped:
                out.write_json("detections.json", results, separators=(",", ":"))
                out.write_json("images.json", index, indent=1)
                if args.geojson:
                    if georeferenced:
                        out.write_json(geojson_name, {"type": "FeatureCollection", "features": features}, indent=1)
                        written_geojson = True
                    elif out.target(geojson_name).exists():  # a previous run's map would contradict this one
                        out.target(geojson_name).unlink()
            totals = {CLASS_NAMES.get(c, str(c)): sum(r.get(c, 0) for _, r in rows)
                      for c in sorted({c for _, r in rows for c in r})}
            extra: Dict[str, Any] = {
                "images_without_meta": missing_meta,
                "score_threshold": {"value": pipeline.threshold, "source": pipeline.threshold_source},
                "consensus_iou": None if args.no_consensus else args.consensus_iou,
                "size_prior": not args.no_size_prior, "zoom_verification": not args.no_verify,
                "rescorer": pipeline.rescorer,
                "policy": args.policy,
                "altitude_sources": sources, "images_without_altitude": no_altitude, "counts": totals}
            if args.geojson:
                extra["geojson"] = {"written": written_geojson, "features": len(features),
                                    "images_with_position": georeferenced,
                                    "images_without_position": [{"file": n, "reason": r} for n, r in no_position]}
            out.write_json("run.json", batch.record(len(files), **extra), indent=1)
    out_dir = Path(args.out)
    print(f"{batch.done} image(s), {len(results)} detection(s) -> {out_dir / 'detections.json'}")
    consensus = "per-class boxes" if args.no_consensus else f"one box per object (class consensus at IoU " \
                                                            f"{args.consensus_iou:g})"
    print(f"shown: {_threshold_text(pipeline)}; {consensus}; size prior "
          f"{'off' if args.no_size_prior else 'on where the altitude is known'}; zoom verification "
          f"{'off' if args.no_verify else 'on'}; rescorer {pipeline.rescorer}")
    print(counts_table(rows, f"all {_plural(batch.done, 'image')}"))
    if len(rows) > _TABLE_ROWS:
        print(f"(counts per image: {out_dir / 'images.json'})")
    print(f"images: {batch.done} done, {len(batch.skipped)} skipped")
    batch.report(len(files), out_dir)
    if missing_meta:
        print(f"warning: {len(missing_meta)} image(s) not found in {args.meta} ({_listing(missing_meta)}): no "
              f"altitude from it, ids numbered from {max_meta_id + 1}")
    effect = [e for e, on in (("kept at native size", args.policy != "none"),
                              ("no size prior", not args.no_size_prior)) if on]
    if no_altitude and effect:
        print(f"warning: {len(no_altitude)} of {_plural(batch.done, 'image')} had no altitude (no --altitude, no "
              f"--meta altitude, no XMP RelativeAltitude): {', '.join(effect)}: {_listing(no_altitude)}",
              file=sys.stderr)
    if no_camera and effect:
        print(f"warning: {len(no_camera)} image(s) of a size no camera preset has (give --camera): "
              f"{', '.join(effect)}: {_listing(no_camera)}", file=sys.stderr)
    if notes:
        print(f"warning: {len(notes)} telemetry problem(s): {_listing(notes, 3)}", file=sys.stderr)
    if args.geojson:
        if written_geojson:
            print(f"{len(features)} position(s) from {georeferenced} of {_plural(batch.done, 'image')} -> "
                  f"{out_dir / geojson_name}")
        else:
            print(f"no {geojson_name} written: no image has a position")
        if no_position:
            print(f"no positions for {len(no_position)} image(s): "
                  + "; ".join(f"{n}: {r}" for n, r in no_position[:5])
                  + (f"; and {len(no_position) - 5} more (images.json)" if len(no_position) > 5 else ""))
        if no_heading:
            print(f"warning: {len(no_heading)} image(s) have no heading (yaw): their positions assume the image "
                  f"top points north: {_listing(no_heading)}", file=sys.stderr)
        if above_horizon:
            print(f"{above_horizon} detection(s) look at or above the horizon: no position", file=sys.stderr)
    return batch.exit_code()


from ..accel import add_detect_options as _gpu_options, wrap_detect as _gpu_wrap  # noqa: E402 (--amp, --workers)

register_extension(_gpu_options, _gpu_wrap)
