"""FPS against mAP for every inference setup: the thesis's Table 4.1 and Figure 4.2, reproduced and extended.

Usage::

    python -m benchmarks.fps_vs_map                      # default synthetic test set + shipped weights
    python -m benchmarks.fps_vs_map --limit 5            # first 5 images only
    python -m benchmarks.fps_vs_map --full               # the larger synthetic test set
    python -m benchmarks.fps_vs_map --coco ANN.json --images DIR [--camera PRESET] [--weights CKPT]

One detector serves every row. For each image the decoded image (the 8-bit ``Tensor[3, H, W]`` a decoder gives, in
memory) is handed to each setup in turn and the time until merged boxes in original-image coordinates are back is
measured (CUDA is synchronised): conversion to float, rescaling, tiling, the detector and merging are all inside.
DSS rows downscale the uint8 frame before converting it to float (:class:`maritime_sod.models.AltitudeAwareDetector`). Predictions are scored with :func:`maritime_sod.eval.evaluate_coco`.

Rows (``--rows`` picks a subset):

* ``full_res``: the native image, one forward pass.
* ``resized_640``: longest side resized to 640, one pass, boxes mapped back.
* ``sliced``: 640 tiles, 20 % overlap on the native image (the common tools' fixed grid) plus one pass of the frame
  resized to 640 (the thesis's "SAHI" row: the common tools' sliced prediction runs this "standard prediction" by
  default).
* ``dss_v1``, ``dss_v2``, ``dss_formula``: each altitude-aware scale policy, then 640 px tiles at 20 % overlap
  fitted to the scaled frame as `maritime-sod detect` cuts it (`STRETCH`: up to 25 % larger where that saves a row
  or column; `maritime_sod.tiling.grid.fit_tile_size`; ``--max-stretch S`` sets another stretch for these rows and
  the two-stage ones, 0 the fixed grid; ``--max-tile-side N`` cuts them into the fewest tiles of at most N px
  instead, `maritime_sod.tiling.grid.cover_tile_size`).
* ``two_stage_vae``, ``two_stage_otsu``: ROI proposals, then the detector on crops (when
  :class:`maritime_sod.models.TwoStageDetector` is available).
* Not run by default (`EXTRA_ROWS`; name them in ``--rows``): ``dss_v2_no_rescorer`` (``dss_v2`` without the
  candidate re-scoring) and ``dss_v2_bare`` (without it and without the zoom verification), to measure what those
  stages cost in the same run as ``dss_v2``: rows of one run see the machine alike (each image goes through every
  row in turn), where separate runs with ``--rescorer none`` or ``--no-verify`` differ by this machine's drift.

The DSS and two-stage rows end, as `maritime-sod detect` does, with the zoom verification
(`maritime_sod.models.verify.ZoomVerifier`: each frame's 16 best boxes looked at again in 128 px windows of the
original frame and re-scored; inside the timed call); ``--no-verify`` turns it off for them. ``full_res``,
``resized_640`` and ``sliced`` are the thesis's baselines and never verify.

Besides AP, each row reports the rescue metric (swimmer recall at <= 1 false alarm per image, "swimmer R@1FA":
`maritime_sod.eval.recall_at_fppi`) with a bootstrap 95 % interval over images
(`maritime_sod.eval.recall_at_fppi_interval`, ``swimmer_rescue["interval_95"]``) and, against ``sliced``, a paired
bootstrap 95 % interval over images of the AP50 and AP50_small differences (``--bootstrap B`` resamples, default 200, 0 disables;
`maritime_sod.eval.paired_bootstrap` with its exact match-table fast path, the same resamples for every row).
The thesis's Table 4.1 figures follow as reference rows (copied from the thesis, not measured here).

Accuracy over several processes: ``torchrun --nproc-per-node N -m benchmarks.fps_vs_map --distributed ...``
splits the images over the ranks (sorted indices, rank-strided; `maritime_sod.distributed.shard`), rank 0 gathers
the predictions and writes the accuracy rows to ``fps_vs_map_accuracy.json``; fps, ms and memory are "n/a
(distributed)" there (timings stay single-process: ranks share the machine) and no plot is drawn.

Outputs: a markdown table on stdout, ``benchmarks/results/fps_vs_map.json`` and, when matplotlib is installed,
``benchmarks/results/fps_vs_map.png`` (written atomically, ``maritime_sod.outputs``). With ``--coco`` they go to
``runs/fps_vs_map_<annotation file stem>/`` under the current directory instead, so a run on your own data never
replaces the shipped results; ``--out-dir`` chooses the folder in both cases.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import torch

from benchmarks._common import default_output, machine_summary, pyplot, save_figure
from maritime_sod.commands._common import add_rescorer_arg, check_tile_fitting, positive_int
from maritime_sod.data.coco import CocoDetection
from maritime_sod.data.image import load_image
from maritime_sod.eval import CocoAP, evaluate_coco, paired_bootstrap, recall_at_fppi_interval
from maritime_sod.models.pipeline import DEFAULT_MAX_STRETCH, DEFAULT_MERGE_IOU, tiling_options
from maritime_sod.outputs import atomic_write_json
from maritime_sod.tiling import count_tiles, dss_policy, get_camera

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
CACHE = REPO / "cache"

#: The default test set: recipe "default" of the synthetic generator (seed fixed so every run sees the same images).
DEFAULT_SET = {"recipe": "default", "seed": 2023, "num_images": None}
#: ``--full``: the same distribution, more images.
FULL_SET = {"recipe": "default", "seed": 2023, "num_images": 200}

ALL_ROWS = ["full_res", "resized_640", "sliced", "dss_v1", "dss_v2", "dss_formula", "two_stage_vae", "two_stage_otsu"]
#: Rows `--rows` accepts that the default run leaves out: dss_v2 without its second stages (the module docstring).
EXTRA_ROWS = ["dss_v2_no_rescorer", "dss_v2_bare"]
TILE = 640
OVERLAP = 0.2
#: Tile stretch of the DSS and two-stage rows (`maritime-sod detect`'s); the SAHI row keeps the fixed grid.
STRETCH = DEFAULT_MAX_STRETCH
#: How the rows merge tile predictions (``--merge``, ``--match-metric``, ``--match-threshold``). NMS + IoU, not
#: the common tools' greedy NMM + IoS: with a from-scratch detector that also emits large low-score boxes, the
#: union of an IoS group swallows the small true boxes (measured in the README's benchmark notes).
#: The IoU threshold is `maritime-sod detect`'s (`maritime_sod.models.pipeline.DEFAULT_MERGE_IOU`, chosen on
#: validation frames).
DEFAULT_MERGE = {"merge": "nms", "match_metric": "iou", "match_threshold": DEFAULT_MERGE_IOU}
#: Paired bootstrap against ``sliced``: resamples (``--bootstrap``) and the seed of the draws.
DEFAULT_BOOTSTRAP = 200
BOOTSTRAP_SEED = 0
BOOTSTRAP_KEYS = ("AP50", "AP50_small")
#: The row the bootstrap compares every other row with.
BASELINE_ROW = "sliced"
#: The thesis's Table 4.1 (S. Ahmed, NTNU master's thesis, June 2023, section 4.1: YOLOv5s on its 1075-image
#: SeaDronesSee test split, SAHI-style slicing at 640 px / 20 % overlap): reference rows printed beside ours, not
#: measured here.
#: ``setup`` names our matching row; ``thesis_setup`` is the thesis's own row name.
THESIS_TABLE_4_1 = (
    {"setup": "full_res", "thesis_setup": "Original image (full res)", "AP": 0.29, "AP50": 0.52, "AP50_small": 0.21,
     "AP50_medium": 0.71, "AP50_large": 0.91, "fps": 0.64},
    {"setup": "resized_640", "thesis_setup": "Original image (640px)", "AP": 0.16, "AP50": 0.35, "AP50_small": 0.34,
     "AP50_medium": 0.88, "AP50_large": 1.00, "fps": 7.00},
    {"setup": "sliced", "thesis_setup": "Original image (SAHI)", "AP": 0.34, "AP50": 0.62, "AP50_small": 0.42,
     "AP50_medium": 0.75, "AP50_large": 0.91, "fps": 0.60},
    {"setup": "dss_v1", "thesis_setup": "ScaledV1 (DSS+SAHI)", "AP": 0.25, "AP50": 0.48, "AP50_small": 0.45,
     "AP50_medium": 0.68, "AP50_large": 0.97, "fps": 2.60},
    {"setup": "dss_v2", "thesis_setup": "ScaledV2 (DSS+SAHI)", "AP": 0.27, "AP50": 0.52, "AP50_small": 0.47,
     "AP50_medium": 0.73, "AP50_large": 0.97, "fps": 1.87},
)


@dataclass
class Setup:
    """One benchmark row.

    ``run(image, meta) -> dict(boxes, scores, labels)`` (``meta`` as :class:`CocoDetection` gives it: altitude_m,
    camera, source, ...) and ``tiles(height, width, meta) -> int``, the detector inputs that image costs.
    """

    name: str
    run: Callable[[torch.Tensor, dict], Dict[str, torch.Tensor]]
    tiles: Callable[[int, int, dict], int]
    #: optional ``stats() -> dict[str, float]`` read right after each timed ``run``; each key is averaged over the
    #: images and added to the row (e.g. the two-stage rows' ``detector_pixel_ratio``, ``proposer_ms``,
    #: ``detector_ms``).
    stats: Optional[Callable[[], Dict[str, float]]] = None
    #: the row's boxes are re-scored by the candidate classifier (its calibrated threshold is the row's
    #: operating threshold, `maritime_sod.models.rescore.CandidateRescorer.operating_threshold`)
    rescored: bool = False


class _PeakRss:
    """Samples the process's resident memory in a background thread; ``peak_mb`` is the maximum seen."""

    def __init__(self, interval_s: float = 0.005) -> None:
        self.interval_s = interval_s
        self.peak = 0
        self._stop = threading.Event()
        self._page = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096

    def _rss(self) -> int:
        try:
            with open("/proc/self/statm") as fh:
                return int(fh.read().split()[1]) * self._page
        except OSError:  # not Linux: fall back to ru_maxrss (monotonic, so an upper bound)
            import resource

            return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024

    def __enter__(self) -> "_PeakRss":
        self.base = self._rss()
        self.peak = self.base
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()
        return self

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self._rss())
            time.sleep(self.interval_s)

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self._rss())

    @property
    def delta_mb(self) -> float:
        return (self.peak - self.base) / 2**20


def ensure_test_set(full: bool = False) -> tuple[Path, Path]:
    """Generate (once) and cache the synthetic test set; returns (annotations.json, image dir)."""
    from maritime_sod.data.synthetic import RENDERER_VERSION, generate_dataset

    spec = FULL_SET if full else DEFAULT_SET
    # keyed on the renderer version: a set drawn by an older renderer is not reused
    out = CACHE / f"fps_vs_map_{spec['recipe']}_{spec['seed']}_{spec['num_images'] or 'default'}_r{RENDERER_VERSION}"
    ann = out / "annotations.json"
    if not ann.exists():
        print(f"generating the synthetic test set in {out} (once; cached) ...", file=sys.stderr)
        ann = Path(generate_dataset(out, recipe=spec["recipe"], seed=spec["seed"], num_images=spec["num_images"]))
    return ann, out / "images"


def build_setups(detector: torch.nn.Module, rows: Sequence[str], device: torch.device, camera_override=None,
                 merge: Optional[Dict[str, object]] = None, max_stretch: Optional[float] = None,
                 verify: object = True, max_tile_side: Optional[int] = None,
                 rescorer: object = None, batch_size: Optional[int] = None) -> List[Setup]:
    """The benchmark rows, all sharing one detector. `batch_size`: tiles per model call of the tiled rows (None: the
    pipelines' default, `maritime_sod.models.core.windows_per_call`, as `maritime-sod detect`). `max_stretch`,
    `max_tile_side`: the tile fitting of the DSS and two-stage rows (`SlicedDetector(max_stretch=...,
    max_tile_side=...)`, resolved as `maritime-sod detect` resolves them,
    `maritime_sod.models.pipeline.tiling_options`: by default `STRETCH`). `verify`: the zoom verification of the DSS
    and two-stage rows (True: the pipelines' default, False: none, or a `ZoomVerifier`; `row_verifier`). `rescorer`:
    the candidate re-scoring of the same rows (None: off; a checkpoint path or a
    `maritime_sod.models.rescore.CandidateRescorer`)."""
    from maritime_sod.models import AltitudeAwareDetector, SlicedDetector
    from maritime_sod.models.rescore import resolve_rescorer

    rescorer = resolve_rescorer(rescorer)
    from maritime_sod.models.sliced import prepare_images

    merge = dict(DEFAULT_MERGE if merge is None else merge)
    # the DSS and two-stage rows cut their scaled frames as `maritime-sod detect` does (tiling_options)
    sliced = SlicedDetector(detector, tile_size=TILE, overlap=OVERLAP, batch_size=batch_size,
                            **tiling_options(max_stretch, max_tile_side), **merge)
    # the SAHI row: the common tools' fixed grid + the full-frame pass (on by default in the tools the thesis
    # measured); the DSS rows' frames are mostly a few tiles, where the extra pass costs more than it finds
    sahi = SlicedDetector(detector, tile_size=TILE, overlap=OVERLAP, batch_size=batch_size, full_image_pass=True,
                          max_stretch=0.0, **merge)
    whole = SlicedDetector(detector, tile_size=TILE, overlap=OVERLAP, batch_size=1, **merge)

    def full_res(image, meta):
        with torch.inference_mode():
            out = detector(prepare_images([image], device))[0]
        return {k: out[k] for k in ("boxes", "scores", "labels")}

    def altitude_row(policy_name: str, second_look: bool = True, rescore: bool = True, **options):
        policy = dss_policy(policy_name, **options)
        resize_only = policy_name == "longest_side"  # the resize baseline: one pass, nothing more
        det = AltitudeAwareDetector(whole if resize_only else sliced, policy=policy, camera=camera_override,
                                    verifier=row_verifier(verify) if second_look and not resize_only else None,
                                    rescorer=rescorer if rescore and not resize_only else None)

        def run(image, meta):
            return det([image], metas=[meta])[0]

        def tiles(h, w, meta):
            nh, nw = det.target_sizes([torch.empty(0, h, w)], metas=[meta])[0]
            return (whole if resize_only else sliced).count_tiles(nh, nw)

        return run, tiles, None, det.rescorer is not None

    out: List[Setup] = []
    for name in rows:
        if name == "full_res":
            out.append(Setup(name, full_res, lambda h, w, m: 1))
        elif name == "resized_640":
            out.append(Setup(name, *altitude_row("longest_side", size=640)))
        elif name == "sliced":
            out.append(Setup(name, lambda im, m: sahi([im])[0],
                             lambda h, w, m: count_tiles(h, w, TILE, OVERLAP) + (max(h, w) > TILE)))
        elif name in ("dss_v1", "dss_v2"):
            out.append(Setup(name, *altitude_row(name)))
        elif name == "dss_v2_no_rescorer":
            out.append(Setup(name, *altitude_row("dss_v2", rescore=False)))
        elif name == "dss_v2_bare":
            out.append(Setup(name, *altitude_row("dss_v2", second_look=False, rescore=False)))
        elif name == "dss_formula":
            out.append(Setup(name, *altitude_row("formula", tile_size=TILE, overlap=OVERLAP)))
        elif name in ("two_stage_vae", "two_stage_otsu"):
            setup = _two_stage_setup(name, detector, sliced, camera=camera_override,
                                     verify=verify, rescorer=rescorer)  # None: skipped, says why
            if setup is not None:
                out.append(setup)
        else:
            raise ValueError(f"--rows: expected names from {ALL_ROWS + EXTRA_ROWS}, got {name!r}")
    return out


def add_batch_size_arg(p: argparse.ArgumentParser) -> None:
    """`--batch-size N`: tiles per model call of the tiled rows (this benchmark and `benchmarks.descent`)."""
    p.add_argument("--batch-size", type=positive_int, default=None, metavar="N",
                   help="tiles per model call of the tiled rows (default: the pipelines' choice for the device, "
                        "maritime_sod.models.core.windows_per_call, as maritime-sod detect: on a CPU as many as "
                        "fit in two 640 x 640 tiles, on a GPU 8)")


def describe_batch_size(batch_size: Optional[int], device: torch.device) -> str:
    """The results' record of `--batch-size`: the number, or what the default chose for 640 px tiles."""
    from maritime_sod.models.core import windows_per_call

    if batch_size is not None:
        return str(batch_size)
    return f"auto ({windows_per_call(None, (TILE, TILE), device)} per call of {TILE} px tiles on {device.type})"


def row_verifier(verify: object) -> object:
    """The pipelines' `verifier` argument for a row: True -> "default", False / None -> None, a
    `maritime_sod.models.verify.ZoomVerifier` as it is."""
    if verify is True:
        return "default"
    return None if verify is False or verify is None else verify


def verifier_from_args(args: argparse.Namespace) -> object:
    """`verify` of `build_setups` from `--no-verify`, `--zoom-magnify` and `--zoom-take-box` (checked by
    `check_verify_args`): True (the pipelines' default verifier) unless one of them differs from the default."""
    from maritime_sod.models.verify import ZoomVerifier

    if getattr(args, "no_verify", False):
        return False
    magnify = getattr(args, "zoom_magnify", 1.0)
    take_box = getattr(args, "zoom_take_box", ZoomVerifier.take_box)
    if magnify == 1.0 and take_box == ZoomVerifier.take_box:
        return True
    return ZoomVerifier(magnify=magnify, take_box=take_box)


def add_zoom_args(p: argparse.ArgumentParser) -> None:
    """`--zoom-magnify M` and `--zoom-take-box`: the zoom verification's settings (this benchmark, `benchmarks.descent`
    and `benchmarks.detector_levers`; check with `check_zoom_magnify`)."""
    from maritime_sod.models.verify import TAKE_BOX_CHOICES, ZoomVerifier

    p.add_argument("--zoom-magnify", type=float, default=ZoomVerifier.magnify, metavar="M",
                   help="the zoom verification's magnification of small boxes (ZoomVerifier(magnify=M), >= 1; "
                        "default 1, the pipelines' default: windows of 128 original pixels)")
    p.add_argument("--zoom-take-box", choices=TAKE_BOX_CHOICES, default=ZoomVerifier.take_box,
                   help="when a verified box takes the second look's box (ZoomVerifier(take_box=...)): higher = "
                        "only when it scored higher, native = also whenever its window was not downscaled, finer = "
                        "native only in frames DSS downscaled (default "
                        f"{ZoomVerifier.take_box}, the pipelines' default)")


def check_zoom_magnify(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """`--zoom-magnify` a finite number >= 1, else `p.error` (exit 2) before any work."""
    if not (math.isfinite(args.zoom_magnify) and args.zoom_magnify >= 1.0):
        p.error(f"--zoom-magnify: expected a finite number >= 1, got {args.zoom_magnify:g}")


def rescorer_from_args(p: argparse.ArgumentParser, args: argparse.Namespace):
    """The rescorer of `--rescorer` with `--weights` (`maritime_sod.models.rescore.rescorer_from_name`), or
    `p.error` (exit 2) naming the option before any work."""
    from maritime_sod.models.rescore import rescorer_from_name

    try:
        return rescorer_from_name(args.rescorer, args.weights)
    except (FileNotFoundError, ValueError) as exc:
        p.error(f"--rescorer: {exc}")


def add_verify_args(p: argparse.ArgumentParser, rows: str) -> None:
    """`--no-verify` and `add_zoom_args`'s options, shared by this benchmark and `benchmarks.descent`."""
    p.add_argument("--no-verify", action="store_true",
                   help=f"no zoom verification in {rows} (default: on, as maritime-sod detect and track)")
    add_zoom_args(p)


def check_verify_args(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    check_zoom_magnify(p, args)
    if args.no_verify and args.zoom_magnify != 1.0:
        p.error(f"--zoom-magnify: applies to the zoom verification, which --no-verify turns off (got "
                f"--zoom-magnify {args.zoom_magnify:g} with --no-verify)")
    default_take = p.get_default("zoom_take_box")
    if args.no_verify and args.zoom_take_box != default_take:
        p.error(f"--zoom-take-box: applies to the zoom verification, which --no-verify turns off (got "
                f"--zoom-take-box {args.zoom_take_box} with --no-verify)")


def _two_stage_setup(name: str, detector, sliced, camera=None, verify: object = True,
                     rescorer: object = None) -> Optional[Setup]:
    """The ``two_stage_vae`` / ``two_stage_otsu`` rows: :class:`maritime_sod.models.two_stage.TwoStageDetector`
    with the named proposer (``vae``: the shipped VAE) around the shared sliced detector, dss_v2 scaling.

    ``tiles`` is the number of detector inputs the image cost (crops, plus tiles of any full sliced pass);
    ``stats`` gives the per-image ``detector_pixel_ratio`` (pixels sent to the detector / pixels of the DSS-scaled
    frame; ``pixel_share`` in results written before it was renamed), ``proposer_ms`` and ``detector_ms``
    (second stage: planning, crop extraction, detector, merging). Returns
    None (row skipped, reason on stderr) when the proposer cannot be built, e.g. the VAE weights are missing.
    """
    try:
        from maritime_sod.models.two_stage import TwoStageDetector
    except ImportError as exc:
        print(f"skipping row {name}: maritime_sod.models.two_stage is not available ({exc})", file=sys.stderr)
        return None
    proposer = name[len("two_stage_"):]
    try:
        det = TwoStageDetector.from_names(proposer=proposer, detector=sliced, camera=camera,
                                          verifier=row_verifier(verify), rescorer=rescorer)
    except (FileNotFoundError, ValueError) as exc:
        print(f"skipping row {name}: {exc}", file=sys.stderr)
        return None

    def run(image, meta):
        return det([image], metas=[meta])[0]

    def tiles(h, w, meta):
        return det.last_stats["crops"] + det.last_stats["sliced_tiles"]

    def stats():
        st = det.last_stats
        return {"detector_pixel_ratio": st["detector_pixel_ratio"], "proposer_ms": 1000.0 * st["proposer_s"],
                "detector_ms": 1000.0 * st["detector_s"]}

    return Setup(name, run, tiles, stats=stats, rescored=det.rescorer is not None)


def run_benchmark(args: argparse.Namespace) -> dict:
    """The rows on the images of `args` (as `main` parses them; `args.rescorer_module`: the resolved
    `--rescorer`, None: off)."""
    from maritime_sod.models import load_detector
    from maritime_sod.models.rescore import describe_rescorer

    device = torch.device(args.device)
    distributed = bool(getattr(args, "distributed", False))
    if distributed:  # one rank of a torchrun job: its shard of the images (accuracy rows only)
        from maritime_sod import distributed as D

        info = D.dist_info()
        if device.type == "cuda" and device.index is None:
            device = torch.device("cuda", info.local_rank)
        D.init(device=device, backend="gloo")
    if args.coco:
        ann, image_dir = Path(args.coco), Path(args.images) if args.images else None
        if image_dir is None:
            raise ValueError("--images: required with --coco")
    else:
        ann, image_dir = ensure_test_set(args.full)
    dataset = CocoDetection(ann, image_dir=image_dir, load_images=False)
    n = len(dataset) if args.limit is None else min(args.limit, len(dataset))
    if n <= 0:
        raise ValueError(f"--limit: expected a positive count, got {args.limit}")
    camera_override = get_camera(args.camera) if args.camera else None

    detector = load_detector(args.weights, device=device, fold_batchnorm=True).eval()  # as the pipelines load it
    merge = {"merge": args.merge, "match_metric": args.match_metric, "match_threshold": args.match_threshold}
    setups = build_setups(detector, args.rows, device, camera_override, merge,
                          max_stretch=getattr(args, "max_stretch", None), verify=verifier_from_args(args),
                          max_tile_side=getattr(args, "max_tile_side", None),
                          rescorer=getattr(args, "rescorer_module", None),
                          batch_size=getattr(args, "batch_size", None))

    preds: Dict[str, list] = {s.name: [] for s in setups}
    times: Dict[str, List[float]] = {s.name: [] for s in setups}
    tiles: Dict[str, List[int]] = {s.name: [] for s in setups}
    peak: Dict[str, float] = {s.name: 0.0 for s in setups}
    extra: Dict[str, List[Dict[str, float]]] = {s.name: [] for s in setups}  # Setup.stats() per image
    image_ids = []
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)

    # Warm-up on the first image so one-time costs (allocations, kernel selection) are not counted.
    meta0 = dataset.get_meta(0)
    img0 = load_image(Path(image_dir) / meta0["file_name"], dtype=torch.uint8).to(device)
    for s in setups:
        s.run(img0, meta0)
    del img0

    mine = D.shard(list(range(n)), info.rank, info.world_size, key=None) if distributed else range(n)
    for i in mine:
        meta = dataset.get_meta(i)
        image_ids.append(int(dataset.image_ids[i]))
        # The decoded 8-bit frame, in memory (not timed); each setup converts what it needs inside its time.
        image = load_image(Path(image_dir) / meta["file_name"], dtype=torch.uint8).to(device)
        h, w = image.shape[-2:]
        for s in setups:
            if device.type == "cuda":
                torch.cuda.reset_peak_memory_stats(device)
            with _PeakRss() as mem:
                sync()
                t0 = time.perf_counter()
                out = s.run(image, meta)
                sync()
                dt = time.perf_counter() - t0
            times[s.name].append(dt)
            tiles[s.name].append(int(s.tiles(h, w, meta)))
            if s.stats is not None:
                extra[s.name].append(s.stats())
            used = torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else mem.delta_mb
            peak[s.name] = max(peak[s.name], used)
            preds[s.name].append({"image_id": image_ids[-1], **{k: v.detach().cpu() for k, v in out.items()}})
        print(f"[{i + 1}/{n}] {meta['file_name']} " + " ".join(f"{s.name}={times[s.name][-1]:.2f}s" for s in setups),
              file=sys.stderr)
        del image

    if distributed:  # rank 0 puts every rank's predictions back in image order
        parts = D.all_gather_objects({"index": list(mine), "ids": image_ids, "preds": preds, "tiles": tiles,
                                      "extra": extra}, what="fps_vs_map: predictions")
        if not info.main:
            return None
        order = sorted((i, r, j) for r, part in enumerate(parts) for j, i in enumerate(part["index"]))
        image_ids = [parts[r]["ids"][j] for _, r, j in order]
        for s in setups:
            preds[s.name] = [parts[r]["preds"][s.name][j] for _, r, j in order]
            tiles[s.name] = [parts[r]["tiles"][s.name][j] for _, r, j in order]
            extra[s.name] = [parts[r]["extra"][s.name][j] for _, r, j in order if parts[r]["extra"][s.name]]
    gt = _subset_gt(ann, image_ids)
    rows = []
    results = {s.name: _to_results(preds[s.name]) for s in setups}
    for s in setups:
        metrics = evaluate_coco(gt, results[s.name], by_altitude=True)
        total = sum(times[s.name])
        row = {
            "setup": s.name,
            "AP": metrics["AP"],
            "AP50": metrics["AP50"],
            "AP50_small": metrics["AP50_small"],
            "AP50_medium": metrics["AP50_medium"],
            "AP50_large": metrics["AP50_large"],
            "fps": n / total if total > 0 else float("inf"),
            "ms_per_image": 1000.0 * total / n,
            "tiles_per_image": sum(tiles[s.name]) / n,
            "peak_memory_mb": peak[s.name],
            # Bins without ground truth (pycocotools' -1) are left out.
            "AP50_by_altitude": {k: v["AP50"] for k, v in metrics.get("by_altitude", {}).items() if v["AP50"] >= 0},
            # the rescue metric (-1: no swimmer ground truth); its operating point in "swimmer_rescue"
            "swimmer_recall_at_1fppi": metrics.get("swimmer_recall_at_1fppi", -1.0),
            "swimmer_rescue": {k: v for k, v in metrics.get("rescue", {}).items()
                               if k in ("threshold", "fppi", "num_gt", "num_true_positives", "num_false_alarms")},
        }
        for key in extra[s.name][0] if extra[s.name] else ():  # per-image means of Setup.stats()
            row[key] = sum(d[key] for d in extra[s.name]) / len(extra[s.name])
        if distributed:
            row.update({k: "n/a (distributed)" for k in ("fps", "ms_per_image", "peak_memory_mb")})
        rows.append(row)
    t0 = time.perf_counter()
    bootstrap = bootstrap_vs_baseline(gt, results, rows, getattr(args, "bootstrap", DEFAULT_BOOTSTRAP))
    rescue_intervals(gt, results, rows, bootstrap["num_samples"])
    bootstrap_s = time.perf_counter() - t0
    return {
        "rows": rows,
        "reference_rows": reference_rows(),
        "bootstrap": {**bootstrap, "seconds": round(bootstrap_s, 2)},
        "images": n,
        "annotations": str(ann) if args.coco else f"synthetic {'full' if args.full else 'default'} test set",
        "device": str(device),
        "merge": merge_desc(args),
        **tiling_options(getattr(args, "max_stretch", None), getattr(args, "max_tile_side", None)),
        "batch_size": describe_batch_size(getattr(args, "batch_size", None), device),
        "zoom_verification": not getattr(args, "no_verify", False),
        "rescorer": describe_rescorer(getattr(args, "rescorer", None), getattr(args, "rescorer_module", None)),
        "zoom_magnify": getattr(args, "zoom_magnify", 1.0),
        "zoom_take_box": None if getattr(args, "no_verify", False) else getattr(args, "zoom_take_box", "higher"),
        "machine": machine_summary(device),
        "peak_memory": "CUDA max_memory_allocated" if device.type == "cuda" else "process RSS growth during the call",
        "command": "python -m benchmarks.fps_vs_map " + " ".join(sys.argv[1:]),
        **({"distributed": {"world_size": info.world_size, "timings": "not measured"}} if distributed else {}),
    }


def bootstrap_vs_baseline(gt: dict, results: Dict[str, list], rows: List[dict], num_samples: int,
                          seed: int = BOOTSTRAP_SEED, baseline: str = BASELINE_ROW) -> dict:
    """Paired bootstrap over images of each row's AP50 and AP50_small minus the baseline row's.

    Adds ``row["vs_sliced"] = {key: {delta, mean, low, high}}`` (95 % percentile interval; NaN as None) to every
    row but the baseline, in place. Every row uses the same resamples (same seed and image count), the exact fast
    path of `maritime_sod.eval.CocoAP` (per-image match tables, no COCOeval per resample).

    Returns:
        what the JSON records: ``{"num_samples", "seed", "baseline", "level", "keys", "method"}``, or
        ``{"num_samples": 0, ...}`` when disabled or the baseline row is missing (reason in ``"skipped"``).
    """
    info = {"num_samples": int(num_samples), "seed": int(seed), "baseline": baseline, "level": 0.95,
            "keys": list(BOOTSTRAP_KEYS),
            "method": "paired bootstrap over images (resampled with replacement, duplicates counted), 95 % "
                      "percentile interval; exact per-image COCO match tables (maritime_sod.eval.stats)"}
    if num_samples <= 0:
        return {**info, "num_samples": 0, "skipped": "--bootstrap 0"}
    if baseline not in results:
        return {**info, "num_samples": 0, "skipped": f"no {baseline!r} row"}
    metric = CocoAP(*BOOTSTRAP_KEYS)
    for row in rows:
        if row["setup"] == baseline:
            continue
        out = paired_bootstrap(gt, results[row["setup"]], results[baseline], metric, num_samples=num_samples,
                               seed=seed)
        row[f"vs_{baseline}"] = {key: {k: _finite_or_none(out[key][k]) for k in ("delta", "mean", "low", "high")}
                                 for key in BOOTSTRAP_KEYS}
    return info


def rescue_intervals(gt: dict, results: Dict[str, list], rows: List[dict], num_samples: int,
                     seed: int = BOOTSTRAP_SEED) -> None:
    """Adds ``row["swimmer_rescue"]["interval_95"] = [low, high]`` (a bootstrap over images of the rescue metric,
    `maritime_sod.eval.recall_at_fppi_interval`, the same draws for every row) to every row, in place; nothing
    when `num_samples` is 0 or a row has no swimmer ground truth."""
    if num_samples <= 0:
        return
    for row in rows:
        if row.get("swimmer_recall_at_1fppi", -1.0) < 0:
            continue
        r = recall_at_fppi_interval(gt, results[row["setup"]], num_samples=num_samples, seed=seed)
        row.setdefault("swimmer_rescue", {})["interval_95"] = [_finite_or_none(r["low"]), _finite_or_none(r["high"])]


def _finite_or_none(value: float) -> Optional[float]:
    return float(value) if value == value and abs(value) != float("inf") else None


def reference_rows() -> List[dict]:
    """The thesis's Table 4.1 rows (THESIS_TABLE_4_1), each marked ``"reference": "thesis Table 4.1"``."""
    return [{**r, "reference": "thesis Table 4.1 (not measured here)"} for r in THESIS_TABLE_4_1]


def merge_desc(args: argparse.Namespace) -> str:
    return f"{args.merge} ({args.match_metric} >= {args.match_threshold}), class-aware"


def _subset_gt(ann: Path, image_ids: List[int]) -> dict:
    with open(ann) as fh:
        gt = json.load(fh)
    keep = set(image_ids)
    gt["images"] = [im for im in gt["images"] if im["id"] in keep]
    gt["annotations"] = [a for a in gt["annotations"] if a["image_id"] in keep]
    return gt


def _to_results(preds: list) -> list:
    from maritime_sod.data.coco import predictions_to_coco_results

    return predictions_to_coco_results(preds)


def _ci_cell(diff: Optional[dict]) -> str:
    """"+0.055 [+0.012, +0.101]" from a ``vs_sliced`` entry; "" when there is none."""
    if not diff or diff.get("delta") is None:
        return ""
    low, high = diff.get("low"), diff.get("high")
    ci = "[n/a]" if low is None or high is None else f"[{low:+.3f}, {high:+.3f}]"
    return f"{diff['delta']:+.3f} {ci}"


def markdown_table(result: dict) -> str:
    """The rows as a markdown table (measured rows, then the thesis's reference rows), and AP50 by altitude."""
    cols = ["setup", "AP", "AP50", "AP50_small", "AP50_medium", "AP50_large", "fps", "ms_per_image",
            "tiles_per_image", "peak_memory_mb"]
    baseline = result.get("bootstrap", {}).get("baseline", BASELINE_ROW)
    extra = ["swimmer R@1FA [95 % CI]", f"dAP50 vs {baseline} [95 % CI]", f"dAP50_small vs {baseline} [95 % CI]"]
    lines = ["| " + " | ".join(cols + extra) + " |", "|" + "---|" * (len(cols) + len(extra))]
    for r in result["rows"]:
        cells = []
        for c in cols:
            v = r[c]
            cells.append(v if isinstance(v, str) else (f"{v:.1f}" if c in ("ms_per_image", "peak_memory_mb", "tiles_per_image") else f"{v:.3f}"))
        recall = r.get("swimmer_recall_at_1fppi")
        interval = (r.get("swimmer_rescue") or {}).get("interval_95")
        ci = "" if not interval or None in interval else f" [{interval[0]:.3f}, {interval[1]:.3f}]"
        cells.append("" if recall is None else ("-" if recall < 0 else f"{recall:.3f}{ci}"))
        vs = r.get(f"vs_{baseline}", {})
        cells += [_ci_cell(vs.get("AP50")), _ci_cell(vs.get("AP50_small"))]
        lines.append("| " + " | ".join(cells) + " |")
    for r in result.get("reference_rows", []):
        cells = [f"{r['setup']} (thesis Table 4.1, reference)"]
        cells += [f"{r[c]:.2f}" if c in r else "" for c in cols[1:]]
        lines.append("| " + " | ".join(cells + [""] * len(extra)) + " |")
    boot = result.get("bootstrap", {})
    if boot.get("num_samples"):
        lines += ["", f"d = row minus {baseline}; 95 % percentile interval of a paired bootstrap over images "
                      f"({boot['num_samples']} resamples, seed {boot['seed']}). swimmer R@1FA: swimmer recall at "
                      "<= 1 false alarm per image (IoU 0.5), with the 95 % percentile interval of a bootstrap over "
                      "images (the same draws). Reference rows: the thesis's own figures on its "
                      "SeaDronesSee test split, not measured here."]
    bins = sorted({b for r in result["rows"] for b in r["AP50_by_altitude"]}, key=_bin_key)
    if bins:
        lines += ["", "AP50 by altitude (m):", "", "| setup | " + " | ".join(bins) + " |", "|" + "---|" * (len(bins) + 1)]
        for r in result["rows"]:
            lines.append("| " + r["setup"] + " | " + " | ".join(
                f"{r['AP50_by_altitude'].get(b, float('nan')):.3f}" for b in bins) + " |")
    return "\n".join(lines)


def _bin_key(name: str):
    """Sort key of an altitude bin name ("0-50", "50-100", ">150", "unknown"): by lower edge, unknown last."""
    try:
        return (0, float(name.split("-")[0].strip("(]>=")))
    except ValueError:
        return (1, 0.0)


def plot(result: dict, path: Path) -> Optional[Path]:
    """FPS against AP50 (all sizes) and AP50_small, like the thesis's Figure 4.2. Needs matplotlib."""
    plt = pyplot()
    if plt is None:
        return None
    import matplotlib.ticker
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, key, title in ((axes[0], "AP50", "all sizes"), (axes[1], "AP50_small", "small targets")):
        for i, r in enumerate(result["rows"]):  # a legend, not annotations: close points stay unambiguous
            ax.scatter(r["fps"], r[key], s=60, marker="osD^vP*X"[i % 8], label=r["setup"])
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.xaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.set_xlabel("frames per second (log)")
        ax.set_ylabel(key)
        ax.set_title(f"FPS vs {key} ({title})")
        ax.grid(True, alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center right", fontsize=9, frameon=False)
    fig.suptitle(f"{result['annotations']}, {result['images']} images, {result['machine']}", fontsize=8)
    fig.tight_layout(rect=(0, 0, 0.86, 1))
    return save_figure(fig, path, dpi=110)


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.fps_vs_map", description=__doc__.split("\n\n")[0])
    p.add_argument("--full", action="store_true", help="use the larger synthetic test set")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--limit", type=int, default=None, help="evaluate only the first N images")
    p.add_argument("--coco", default=None, help="your own COCO annotation file (altitude from image meta)")
    p.add_argument("--images", default=None, help="image folder for --coco")
    p.add_argument("--camera", default=None, help="camera preset for every image (default: guessed per image)")
    p.add_argument("--weights", default=None, help="detector checkpoint (default: the shipped weights)")
    p.add_argument("--rows", nargs="+", default=ALL_ROWS,
                   help=f"rows to run (default: all of {ALL_ROWS}; also {EXTRA_ROWS})")
    p.add_argument("--merge", default=DEFAULT_MERGE["merge"], help="greedy_nmm | nmm | nms | none (default nms)")
    p.add_argument("--match-metric", default=DEFAULT_MERGE["match_metric"], help="iou | ios (default iou)")
    p.add_argument("--match-threshold", type=float, default=DEFAULT_MERGE["match_threshold"])
    p.add_argument("--max-stretch", type=float, default=None, metavar="S",
                   help=f"tile stretch of the DSS and two-stage rows (SlicedDetector(max_stretch=S), default "
                        f"{STRETCH:g} as maritime-sod detect; 0: the fixed grid; the sliced row always cuts the "
                        "fixed grid)")
    p.add_argument("--max-tile-side", type=int, default=None, metavar="N",
                   help="cut the DSS and two-stage rows' frames into the fewest tiles of at most N px a side "
                        "instead (SlicedDetector(max_tile_side=N), as maritime-sod detect --max-tile-side; "
                        "excludes --max-stretch)")
    add_verify_args(p, "the DSS and two-stage rows")
    add_rescorer_arg(p, "the candidates of the DSS and two-stage rows, as maritime-sod detect does,")
    add_batch_size_arg(p)
    p.add_argument("--out-dir", default=None,
                   help="where the JSON and PNG go (default: benchmarks/results for the built-in test set; with "
                        "--coco runs/fps_vs_map_<annotation file stem> under the current directory, so a run on "
                        "your own data never overwrites the shipped results)")
    p.add_argument("--bootstrap", type=int, default=DEFAULT_BOOTSTRAP, metavar="B",
                   help=f"paired bootstrap resamples for the intervals against {BASELINE_ROW} "
                        f"(default {DEFAULT_BOOTSTRAP}; 0 disables)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default torch's; 1 is much faster on a CPU shared with other jobs)")
    p.add_argument("--distributed", action="store_true",
                   help="under torchrun: split the images over the ranks, accuracy rows only (no timings)")
    args = p.parse_args(argv)
    if args.threads is not None:
        if args.threads < 1:
            p.error(f"--threads: expected an int >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    try:
        check_tile_fitting(args.max_stretch, args.max_tile_side, TILE)
    except ValueError as e:
        p.error(str(e))
    check_verify_args(p, args)
    args.rescorer_module = rescorer_from_args(p, args)  # read once, shared by the rows
    if args.bootstrap < 0:
        p.error(f"--bootstrap: expected an int >= 0 (0 disables), got {args.bootstrap}")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        p.error("--device: CUDA was asked for but torch.cuda.is_available() is False")
    result = run_benchmark(args)
    if result is None:  # --distributed, rank > 0: rank 0 writes
        return 0
    out_dir = default_output(args.out_dir, RESULTS, "fps_vs_map", args.coco)
    name = "fps_vs_map_accuracy.json" if args.distributed else "fps_vs_map.json"
    atomic_write_json(out_dir / name, result, indent=2)
    print(markdown_table(result))
    png = None if args.distributed else plot(result, out_dir / "fps_vs_map.png")
    print(f"\nwrote {out_dir / name}" + (f" and {png}" if png else ""), file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
