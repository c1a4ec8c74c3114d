"""Video benchmark: detection along a descent (per 20 m altitude bin) and tracking + georeferencing on a sweep.

Usage::

    python -m benchmarks.descent                  # the full run (synthetic flights cached in cache/)
    python -m benchmarks.descent --weights CKPT   # another detector (e.g. newly trained weights)
    python -m benchmarks.descent --quick          # tiny flights (320x180, a few frames), for the tests
    python -m benchmarks.descent --scenario sweep --seed 1   # only the sweep, another seed: runs/descent_seed1/
    python -m benchmarks.descent --scenario descent --camera dji_m210_4k   # 4K frames: runs/descent_dji_m210_4k/
    python -m benchmarks.descent --scenario sweep --seed 1 --replay-thresholds 0.45 0.5 0.55   # one detector pass,
                                                  # the tracker again at each track threshold (sweep.threshold_replay)

Flights (`maritime-sod synth-video`, `maritime_sod.data.synthetic.flight`), rendered once and cached: `descent`
(150 m -> 10 m over a swimmer and a boat) and `sweep` (lawn-mower at 60-100 m over six swimmers), 1920x1080 frames
of the `dji_m210_1080p` camera at 10 fps (a modest frame size keeps the run inside 10 minutes of a 2-core CPU; the
detectors then see fewer pixels than at 4K, see the README). Frames are read back from the MP4, telemetry from the
SRT, as `maritime-sod track` does.

Descent: for each setup (`benchmarks.fps_vs_map.build_setups`: `sliced` = 640 px tiles on the native frame,
`dss_v2` = AltitudeAwareDetector, `resized_640` = longest side 640, one pass) and each 20 m altitude bin of the
SRT altitude: recall (class-agnostic: a ground-truth box counts as found when a detection scoring at least the
operating threshold overlaps it with IoU >= 0.5, greedy by score, one detection per box), class-aware recall,
precision, frames per second (the setup's wall time on the frames of the bin, one frame at a time, decoded uint8
frame in memory) and detector inputs (tiles) per frame. The operating threshold is the checkpoint's (from
`maritime-sod calibrate-detector`), else 0.4. Each row's `misses` lists the ground-truth boxes it did not find
(`miss_details`: frame, altitude, class, size, the best IoU of any detection and the best score of one at IoU >= 0.5,
so a box found with too low a score tells itself from one never boxed well).

Sweep: the whole `maritime-sod track` pipeline (`maritime_sod.video.track_video` with `build_video_detector`:
dss_v2, ground-coordinate tracking, tracks started at `track`'s threshold, the JSON's `sweep.operating_threshold`:
the rescorer's track threshold where it stores one) against the MOTChallenge ground truth: MOTA, IDF1, ID switches
(and per 100 frames) with `maritime_sod.eval.mot.evaluate_mot` (CLEAR MOT / IDF1, IoU >= 0.5); the time per frame of
georeferencing + tracking against the detector's; and the georeferencing error: the distance in metres between each
tracked box's position (the tracker's filtered position) and the true position of the object it covers (matched
per frame at IoU >= 0.5), as median / mean / 95th percentile / max, also relative to the altitude. Two diagnostics
(no target): the same MOT metrics with objects and tracks matched on box centres at most `CENTER_PX` apart instead
of IoU (`mot_center_px`: identities free of the box-size error of few-pixel objects, whose IoU a 1-2 px box error
already halves), and `idf1_ceiling`: 2 A / (GT + A) with A the ground-truth boxes some detection of the frame
(score >= the tracker's low threshold, and >= the operating threshold) overlaps at IoU >= 0.5, the IDF1 no
tracker can beat with these detections; and `objects` (`object_coverage`): per ground-truth object, its size and the
frames a detection (at the operating or the low threshold) or a tracked box covers it.

Outputs: a summary on stdout, `benchmarks/results/descent.json` and, with matplotlib, `descent.png` (other flights
than the shipped ones: `runs/descent_<what differs>/`, see `default_out_dir`; `--out-dir` names another folder).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from benchmarks._common import machine_info, machine_summary, pyplot, save_figure
from maritime_sod.outputs import atomic_write_json

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
CACHE = REPO / "cache"

ROWS = ("sliced", "dss_v2", "resized_640")
CAMERA = "dji_m210_1080p"
FULL = {"descent": 70, "sweep": 200, "size": None}
QUICK = {"descent": 7, "sweep": 12, "size": (320, 180)}
BIN_M = 20.0
IOU = 0.5
#: Centre distance (pixels) of the box-independent MOT diagnostic of the sweep (`evaluate_mot(center_threshold_px=)`).
CENTER_PX = 10.0
#: Which flights `--scenario` runs.
SCENARIOS = ("both", "descent", "sweep")
#: Targets of the issue (reported as met or missed; the metric definitions above do not depend on them).
TARGETS = {"sweep_idf1_min": 0.8, "sweep_switches_per_100_frames_max": 1.0, "tracking_ms_per_frame_max": 5.0,
           "descent_recall_margin": 0.02, "descent_fps_ratio_min": 2.0}


# ---------------------------------------------------------------------------------------------------------------
# Flights
# ---------------------------------------------------------------------------------------------------------------


def ensure_flight(scenario: str, frames: int, seed: int, camera: str, size, cache: Path) -> Path:
    """Render (once; cached by scenario, frames, seed, camera, size and renderer versions) and return its folder."""
    from maritime_sod.data.synthetic import RENDERER_VERSION
    from maritime_sod.data.synthetic.flight import FLIGHT_VERSION, plan_flight, write_flight

    tag = "native" if size is None else f"{size[0]}x{size[1]}"
    out = cache / f"flight_{scenario}_{frames}_{seed}_{camera}_{tag}_f{FLIGHT_VERSION}_r{RENDERER_VERSION}"
    if not (out / "flight.json").exists():
        print(f"rendering the {scenario} flight into {out} (once; cached) ...", file=sys.stderr)
        plan = plan_flight(scenario, frames=frames, seed=seed, camera=camera, size=size)
        write_flight(plan, out, progress=True)
    return out


def _ground_truth(folder: Path) -> Tuple[np.ndarray, Dict[int, int], Dict[Tuple[int, int], Tuple[float, float]]]:
    """gt rows (frame, id, x1, y1, x2, y2, conf), object id -> class, (frame, id) -> (lat, lon)."""
    from maritime_sod.data.synthetic.flight import read_truth
    from maritime_sod.eval.mot import read_mot

    meta = json.loads((folder / "flight.json").read_text())
    classes = {o["object_id"]: o["category_id"] for o in meta["objects"]}
    truth = {(frame, t.object_id): (t.lat, t.lon) for frame, ts in read_truth(folder / "truth.csv").items()
             for t in ts}
    return read_mot(folder / "gt.txt"), classes, truth


# ---------------------------------------------------------------------------------------------------------------
# Descent: detection by altitude bin
# ---------------------------------------------------------------------------------------------------------------


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix (ndarray[len(a), len(b)], float64) of two sets of x1, y1, x2, y2 pixel boxes; empty sets allowed."""
    from maritime_sod.tiling.boxes import box_iou

    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    return box_iou(torch.as_tensor(a, dtype=torch.float64), torch.as_tensor(b, dtype=torch.float64)).numpy()


def match_frame(gt_boxes: np.ndarray, gt_labels: np.ndarray, boxes: np.ndarray, scores: np.ndarray,
                labels: np.ndarray, iou: float = IOU) -> Tuple[np.ndarray, np.ndarray]:
    """Which ground-truth boxes of one frame are found: detections greedy by score, each matched to the unmatched
    ground-truth box it overlaps most (IoU >= `iou`).

    Args:
        gt_boxes (ndarray[G, 4]), gt_labels (ndarray[G]): the frame's truth, x1, y1, x2, y2 in pixels.
        boxes (ndarray[D, 4]), scores (ndarray[D]), labels (ndarray[D]): the detections kept.

    Returns:
        (found, found_class_aware): ndarray[G] bool each; class-aware matches a detection to boxes of its class only.
    """
    if len(gt_boxes) == 0 or len(boxes) == 0:
        none = np.zeros(len(gt_boxes), bool)
        return none, none.copy()
    ious = _iou(boxes, gt_boxes)
    order = np.argsort(-scores, kind="stable")
    out = []
    for aware in (False, True):
        free = np.ones(len(gt_boxes), bool)
        for d in order:
            cand = ious[d] * free
            if aware:
                cand = cand * (gt_labels == labels[d])
            j = int(np.argmax(cand))
            if cand[j] >= iou:
                free[j] = False
        out.append(~free)
    return out[0], out[1]


def miss_details(gt_boxes: np.ndarray, gt_labels: np.ndarray, missed: np.ndarray, boxes: np.ndarray,
                 scores: np.ndarray, iou: float = IOU) -> List[Dict[str, object]]:
    """Why each missed ground-truth box was missed, from all the detector's boxes (any score).

    Args:
        gt_boxes (ndarray[G, 4]), gt_labels (ndarray[G]): the frame's truth, x1, y1, x2, y2 in pixels.
        missed (ndarray[G] bool): the boxes not found at the operating threshold.
        boxes (ndarray[D, 4]), scores (ndarray[D]): every detection of the frame, before the threshold.

    Returns:
        One dict per missed box: `label`, `width_px`, `height_px` (native pixels), `best_iou` (the highest IoU of
        any detection with it, 0 with none) and `best_score_at_iou` (the highest score of a detection overlapping
        it at IoU >= `iou`; None where none does: a box problem, not a score problem).
    """
    idx = np.flatnonzero(missed)
    if len(idx) == 0:
        return []
    g = gt_boxes[idx]
    ious = _iou(g, boxes)
    out = []
    for k, j in enumerate(idx.tolist()):
        near = ious[k] >= iou
        out.append({"label": int(gt_labels[j]), "width_px": round(float(g[k, 2] - g[k, 0]), 1),
                    "height_px": round(float(g[k, 3] - g[k, 1]), 1),
                    "best_iou": round(float(ious[k].max()), 3) if ious.shape[1] else 0.0,
                    "best_score_at_iou": round(float(scores[near].max()), 3) if near.any() else None})
    return out


def _bin_of(altitude: float, lo: float) -> str:
    k = max(0, int(math.floor((altitude - lo) / BIN_M + 1e-9)))
    a = lo + k * BIN_M
    return f"{a:g}-{a + BIN_M:g}"


def run_descent(folder: Path, detector, device, camera, threshold: float, warmup: bool = True,
                verify: object = True, max_tile_side: Optional[int] = None, rescorer: object = None,
                rescored_threshold: Optional[float] = None, max_stretch: Optional[float] = None) -> dict:
    """Recall, precision, fps and tiles per altitude bin of each row on the descent flight in `folder`.

    Each row's recall counts its boxes scoring >= its operating threshold: `rescored_threshold` (the rescorer's
    calibrated one) for the rows the `rescorer` re-scores when it is given, else `threshold` (the detector
    checkpoint's)."""
    from benchmarks.fps_vs_map import build_setups
    from maritime_sod.telemetry import read_srt, telemetry_at
    from maritime_sod.video import FrameSource

    gt, classes, _ = _ground_truth(folder)
    records = read_srt(folder / "flight.srt")
    frames = FrameSource(folder / "flight.mp4")
    setups = build_setups(detector, list(ROWS), device, camera_override=camera, verify=verify,
                          max_tile_side=max_tile_side, max_stretch=max_stretch, rescorer=rescorer)
    thresholds = {s.name: float(rescored_threshold) if s.rescored and rescored_threshold is not None
                  else float(threshold) for s in setups}
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    alts = [r.rel_altitude_m for r in records]
    lo = math.floor(min(alts) / 10.0) * 10.0
    per: Dict[str, Dict[str, Dict[str, float]]] = {s.name: {} for s in setups}
    misses: Dict[str, List[Dict[str, object]]] = {s.name: [] for s in setups}
    first = True
    for frame in frames:
        rec = telemetry_at(records, frame.time_s)
        meta = {"altitude_m": rec.rel_altitude_m, "gimbal_pitch": rec.gimbal_pitch_deg, "camera": camera.name}
        image = frame.image.to(device)
        g = gt[gt[:, 0] == frame.number]
        g_boxes, g_labels = g[:, 2:6], np.array([classes[int(i)] for i in g[:, 1]], dtype=np.int64)
        # the top bin is closed (150 m falls in 130-150)
        name = _bin_of(min(rec.rel_altitude_m, max(alts) - 1e-6), lo)
        if first and warmup:
            for s in setups:
                s.run(image, meta)
            first = False
        for s in setups:
            sync()
            t0 = time.perf_counter()
            out = s.run(image, meta)
            sync()
            dt = time.perf_counter() - t0
            all_boxes = out["boxes"].detach().cpu().double().numpy()
            all_scores = out["scores"].detach().cpu().double().numpy()
            keep = all_scores >= thresholds[s.name]
            boxes, scores = all_boxes[keep], all_scores[keep]
            labels = out["labels"].detach().cpu().numpy()[keep]
            found_mask, aware_mask = match_frame(g_boxes, g_labels, boxes, scores, labels)
            found, aware = int(found_mask.sum()), int(aware_mask.sum())
            misses[s.name] += [{"frame": int(frame.number), "altitude_m": round(float(rec.rel_altitude_m), 1), **m}
                               for m in miss_details(g_boxes, g_labels, ~found_mask, all_boxes, all_scores)]
            acc = per[s.name].setdefault(name, {"frames": 0, "gt": 0, "found": 0, "found_class": 0,
                                                "detections": 0, "seconds": 0.0, "tiles": 0})
            acc["frames"] += 1
            acc["gt"] += len(g_boxes)
            acc["found"] += found
            acc["found_class"] += aware
            acc["detections"] += int(keep.sum())
            acc["seconds"] += dt
            acc["tiles"] += int(s.tiles(frames.height, frames.width, meta))
    rows = {}
    for setup, bins in per.items():
        out_bins = {}
        total = {"frames": 0, "gt": 0, "found": 0, "found_class": 0, "detections": 0, "seconds": 0.0,
                 "tiles": 0}
        for name in sorted(bins, key=lambda b: float(b.split("-")[0])):
            acc = bins[name]
            for k in total:
                total[k] += acc[k]
            out_bins[name] = _summary(acc)
        rows[setup] = {"bins": out_bins, "overall": _summary(total), "score_threshold": thresholds[setup],
                       "misses": misses[setup]}
    return {"rows": rows, "frames": frames.num_frames, "width": frames.width, "height": frames.height,
            "score_threshold": threshold, "rescored_threshold": rescored_threshold if any(
                s.rescored for s in setups) else None, "iou": IOU, "bin_m": BIN_M}


def _summary(acc: Dict[str, float]) -> Dict[str, float]:
    def ratio(a, b):
        return a / b if b else float("nan")

    return {"frames": acc["frames"], "gt_boxes": acc["gt"], "recall": ratio(acc["found"], acc["gt"]),
            "recall_class_aware": ratio(acc["found_class"], acc["gt"]),
            "precision": ratio(acc["found"], acc["detections"]), "fps": ratio(acc["frames"], acc["seconds"]),
            "ms_per_frame": 1000.0 * ratio(acc["seconds"], acc["frames"]),
            "tiles_per_frame": ratio(acc["tiles"], acc["frames"])}


# ---------------------------------------------------------------------------------------------------------------
# Sweep: tracking and georeferencing
# ---------------------------------------------------------------------------------------------------------------


def georef_errors(rows, gt: np.ndarray, truth: Dict[Tuple[int, int], Tuple[float, float]],
                  altitudes: Dict[int, float], iou: float = IOU) -> Tuple[List[float], List[float]]:
    """Metres between each tracked row's (lat, lon) and the true position of the ground-truth object its box
    matches in that frame (one-to-one, greedy by IoU >= `iou`), and the same relative to the frame's altitude."""
    from maritime_sod.geo import latlon_to_enu

    by_frame: Dict[int, list] = {}
    for r in rows:
        if r.track_id > 0 and r.lat is not None:
            by_frame.setdefault(r.frame, []).append(r)
    errors, relative = [], []
    for frame, hyps in by_frame.items():
        g = gt[gt[:, 0] == frame]
        if len(g) == 0:
            continue
        ious = _iou(np.array([h.box for h in hyps], dtype=np.float64), g[:, 2:6])
        pairs = sorted(((ious[i, j], i, j) for i in range(len(hyps)) for j in range(len(g)) if ious[i, j] >= iou),
                       reverse=True)
        used_h, used_g = set(), set()
        for _, i, j in pairs:
            if i in used_h or j in used_g:
                continue
            used_h.add(i)
            used_g.add(j)
            lat, lon = truth[(frame, int(g[j, 1]))]
            e, n = latlon_to_enu(lat, lon, hyps[i].lat, hyps[i].lon)
            d = math.hypot(e, n)
            errors.append(d)
            relative.append(d / altitudes[frame])
    return errors, relative


def _stats(values: Sequence[float]) -> Dict[str, float]:
    if not values:
        return {"n": 0}
    a = np.asarray(values, dtype=np.float64)
    return {"n": int(a.size), "median": float(np.median(a)), "mean": float(a.mean()),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def _histogram(values: Sequence[float], bins: int = 30) -> Dict[str, list]:
    if not values:
        return {"edges": [], "counts": []}
    counts, edges = np.histogram(np.asarray(values, dtype=np.float64), bins=bins)
    return {"edges": [round(float(e), 4) for e in edges], "counts": [int(c) for c in counts]}


def idf1_ceiling(gt: np.ndarray, detections: Dict[int, Tuple[np.ndarray, np.ndarray]], threshold: float,
                 iou: float = IOU) -> Dict[str, float]:
    """The IDF1 no tracker can beat with these detections: with A the ground-truth boxes that some detection
    scoring >= `threshold` overlaps with IoU >= `iou` in their frame, a perfect tracker has IDTP <= A and at
    least A rows, so IDF1 <= 2 A / (GT + A).

    Args:
        gt (ndarray[N, >= 6]): ground-truth rows (frame, id, x1, y1, x2, y2, ...).
        detections: frame -> (boxes ndarray[K, 4], scores ndarray[K]), the detector's output per frame.
    """
    covered = 0
    for frame in np.unique(gt[:, 0]).astype(int).tolist():
        boxes, scores = detections.get(frame, (np.zeros((0, 4)), np.zeros(0)))
        keep = scores >= threshold
        g = gt[gt[:, 0] == frame]
        if keep.any():
            covered += int((_iou(g[:, 2:6], boxes[keep]).max(1) >= iou).sum())
    n = len(gt)
    return {"threshold": float(threshold), "gt_boxes_covered": covered, "gt_boxes": n,
            "idf1_max": 2.0 * covered / (n + covered) if n else float("nan")}


def object_coverage(gt: np.ndarray, detections: Dict[int, Tuple[np.ndarray, np.ndarray]], hyp: np.ndarray,
                    operating: float, low: float, iou: float = IOU,
                    center_px: float = CENTER_PX) -> Dict[str, Dict[str, object]]:
    """Per ground-truth object of a flight: how often the detector and the tracker cover it (where IDF1 is lost).

    Args:
        gt (ndarray[N, >= 6]): ground-truth rows (frame, id, x1, y1, x2, y2, ...).
        detections: frame -> (boxes ndarray[K, 4], scores ndarray[K]), the detector's output per frame.
        hyp (ndarray[M, >= 6]): the tracked rows (frame, track, x1, y1, x2, y2, ...), as `mot_rows` gives them.
        operating, low: the operating threshold and the tracker's low threshold.

    Returns:
        object id (str) -> `frames`, `median_width_px`, `median_height_px`, `detected_operating` / `detected_low`
        (frames with a detection scoring >= that threshold at IoU >= `iou`), `tracked_iou` (frames with a tracked
        box at IoU >= `iou`, what IDF1 counts), `tracked_centre` (a tracked box centre at most `center_px` away),
        `median_best_iou` (median over its frames of the highest IoU of a detection scoring >= `low`) and
        `best_score_at_iou` (the highest score of a detection at IoU >= `iou` in any frame; None: never).
    """
    per: Dict[int, Dict[str, list]] = {}
    for frame in np.unique(gt[:, 0]).astype(int).tolist():
        g = gt[gt[:, 0] == frame]
        boxes, scores = detections.get(frame, (np.zeros((0, 4)), np.zeros(0)))
        h = hyp[hyp[:, 0] == frame, 2:6]
        d_iou, h_iou = _iou(g[:, 2:6], boxes), _iou(g[:, 2:6], h)
        g_c = (g[:, 2:4] + g[:, 4:6]) / 2.0
        h_c = (h[:, 0:2] + h[:, 2:4]) / 2.0
        dist = np.linalg.norm(g_c[:, None, :] - h_c[None, :, :], axis=2)
        for k, oid in enumerate(g[:, 1].astype(int).tolist()):
            at = d_iou[k] >= iou
            low_iou = d_iou[k][scores >= low]
            rec = per.setdefault(oid, {"w": [], "h": [], "op": [], "low": [], "t_iou": [], "t_c": [], "best": [],
                                       "score": []})
            rec["w"].append(g[k, 4] - g[k, 2])
            rec["h"].append(g[k, 5] - g[k, 3])
            rec["op"].append(bool((at & (scores >= operating)).any()))
            rec["low"].append(bool((at & (scores >= low)).any()))
            rec["t_iou"].append(bool((h_iou[k] >= iou).any()))
            rec["t_c"].append(bool((dist[k] <= center_px).any()))
            rec["best"].append(float(low_iou.max()) if len(low_iou) else 0.0)
            if at.any():
                rec["score"].append(float(scores[at].max()))
    return {str(oid): {"frames": len(r["w"]), "median_width_px": round(float(np.median(r["w"])), 1),
                       "median_height_px": round(float(np.median(r["h"])), 1),
                       "detected_operating": int(sum(r["op"])), "detected_low": int(sum(r["low"])),
                       "tracked_iou": int(sum(r["t_iou"])), "tracked_centre": int(sum(r["t_c"])),
                       "median_best_iou": round(float(np.median(r["best"])), 3),
                       "best_score_at_iou": round(max(r["score"]), 3) if r["score"] else None}
            for oid, r in sorted(per.items())}


class RecordingDetector:
    """Wraps a video detector and keeps each call's outputs, in call order (`outputs`), for `ReplayDetector`."""

    def __init__(self, detector: Callable) -> None:
        self.detector = detector
        self.outputs: List[list] = []

    def __call__(self, images, *args, **kwargs):
        out = self.detector(images, *args, **kwargs)
        self.outputs.append([{k: v.clone() for k, v in o.items()} for o in out])
        return out


class ReplayDetector:
    """Gives back a `RecordingDetector`'s outputs, one call after the other: the same flight tracked again at no
    detector cost. A call beyond the recording raises RuntimeError (the flight must be read the same way)."""

    def __init__(self, outputs: Sequence[list]) -> None:
        self.outputs, self.calls = list(outputs), 0

    def __call__(self, images, *args, **kwargs):
        if self.calls >= len(self.outputs):
            raise RuntimeError(f"ReplayDetector: call {self.calls + 1} beyond the {len(self.outputs)} recorded")
        out = self.outputs[self.calls]
        self.calls += 1
        return [{k: v.clone() for k, v in o.items()} for o in out]


def replay_thresholds(folder: Path, outputs: Sequence[list], camera, thresholds: Sequence[float], fps: float,
                      gt, assignment: Optional[str] = None) -> Dict[str, dict]:
    """The sweep tracked again on recorded detections (`RecordingDetector.outputs`) at each track threshold:
    `{"%.3f" % S: {"IDF1", "MOTA", "num_switches", "recall", "precision", "tracks"}}` (IoU >= `IOU`)."""
    from maritime_sod.eval.mot import evaluate_mot
    from maritime_sod.video import default_tracker, mot_rows, track_video

    options = {} if assignment is None else {"assignment": assignment}
    out: Dict[str, dict] = {}
    for s in thresholds:
        replay = ReplayDetector(outputs)
        result = track_video(folder / "flight.mp4", replay, srt=folder / "flight.srt", camera=camera,
                             operating_threshold=float(s), tracker=default_tracker(float(s), fps=fps, **options))
        if replay.calls != len(outputs):
            raise RuntimeError(f"replay_thresholds: {replay.calls} detector calls, {len(outputs)} recorded")
        m = evaluate_mot(gt, mot_rows(result), iou_threshold=IOU)
        out[f"{float(s):.3f}"] = {"IDF1": m["IDF1"], "MOTA": m["MOTA"], "num_switches": m["num_switches"],
                                  "recall": m["recall"], "precision": m["precision"], "tracks": len(result.tracks)}
    return out


def run_sweep(folder: Path, weights, device, camera, verify: object = True,
              track_threshold: Optional[float] = None, assignment: Optional[str] = None,
              replay: Sequence[float] = (), max_tile_side: Optional[int] = None,
              rescorer: object = None, max_stretch: Optional[float] = None) -> dict:
    """The sweep flight through `track`'s pipeline; `assignment`: the tracker's rule (None: `Tracker`'s default);
    `replay`: track thresholds at which the same detections are tracked again (`replay_thresholds`, in
    `"threshold_replay"`; the detector runs once)."""
    from maritime_sod.eval.mot import evaluate_mot
    from benchmarks.fps_vs_map import row_verifier
    from maritime_sod.video import DEFAULT_LOW_THRESHOLD, build_video_detector, default_tracker, mot_rows, track_video

    gt, _, truth = _ground_truth(folder)
    detector, operating = build_video_detector(weights, policy="dss_v2", camera=camera, device=device,
                                               verifier=row_verifier(verify), max_tile_side=max_tile_side,
                                               max_stretch=max_stretch, rescorer=rescorer)
    if track_threshold is not None:  # the score a detection needs to start or re-find a track (track's option)
        operating = float(track_threshold)
    raw: Dict[int, Tuple[np.ndarray, np.ndarray]] = {}

    def keep_raw(frame, step):
        raw[frame.number] = (step.boxes, step.scores)

    t0 = time.perf_counter()
    options = {} if assignment is None else {"assignment": assignment}
    fps = float(json.loads((folder / "flight.json").read_text())["fps"])
    tracker = default_tracker(operating, fps=fps, georeference=True, **options)  # track's, as VideoTracker's
    recorder = RecordingDetector(detector) if replay else None
    result = track_video(folder / "flight.mp4", recorder or detector, srt=folder / "flight.srt", camera=camera,
                         operating_threshold=operating, tracker=tracker, on_frame=keep_raw)
    wall = time.perf_counter() - t0
    replayed = None
    if recorder is not None:
        replayed = replay_thresholds(folder, recorder.outputs, camera, replay, fps, gt, assignment)
    hyp = mot_rows(result)
    metrics = evaluate_mot(gt, hyp, iou_threshold=IOU)
    centre = evaluate_mot(gt, hyp, center_threshold_px=CENTER_PX)
    n_frames = len(result.frames)
    altitudes = {f.frame: f.altitude_m for f in result.frames}
    errors, relative = georef_errors(result.rows, gt, truth, altitudes)
    t = result.timings
    keys = ("MOTA", "MOTP", "IDF1", "IDP", "IDR", "precision", "recall", "num_switches", "num_false_positives",
            "num_misses", "num_objects", "num_unique_objects", "num_unique_predictions", "mostly_tracked",
            "partially_tracked", "mostly_lost")
    low = min(DEFAULT_LOW_THRESHOLD, operating)
    return {
        "frames": n_frames, "mode": result.mode, "tracks": len(result.tracks), "operating_threshold": operating,
        "assignment": tracker.assignment,
        "mot": {k: metrics[k] for k in keys},
        # diagnostics: the same rows matched on box centres (<= CENTER_PX apart; identities without the box-size
        # error of few-pixel objects), and the IDF1 the detections allow at IoU >= IOU
        "mot_center_px": {"center_threshold_px": CENTER_PX, **{k: centre[k] for k in keys if k != "MOTP"}},
        "idf1_ceiling": {"tracker_low": idf1_ceiling(gt, raw, low), "operating": idf1_ceiling(gt, raw, operating)},
        "objects": object_coverage(gt, raw, hyp, operating, low),
        "switches_per_100_frames": 100.0 * metrics["num_switches"] / n_frames if n_frames else float("nan"),
        "ms_per_frame": {k: t[k] for k in sorted(t)},
        "georef_error_m": _stats(errors), "georef_error_rel_altitude": _stats(relative),
        "georef_error_histogram": _histogram(errors),
        "wall_s": wall, "messages": result.messages,
        **({"threshold_replay": replayed} if replayed is not None else {}),
    }


# ---------------------------------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------------------------------


def check_targets(descent: Optional[dict], sweep: Optional[dict]) -> Dict[str, dict]:
    """Each target of the issue: the measured value(s) and whether it is met (only those of the flights run:
    `descent` or `sweep` None for a `--scenario` run)."""
    out: Dict[str, dict] = {}
    if descent is not None:
        out.update(_descent_targets(descent))
    if sweep is not None:
        out.update(_sweep_targets(sweep))
    return out


def _descent_targets(descent: dict) -> Dict[str, dict]:
    out: Dict[str, dict] = {}
    rows = descent["rows"]
    s, d = rows["sliced"], rows["dss_v2"]
    per_bin = {}
    for name, b in s["bins"].items():
        db = d["bins"][name]
        per_bin[name] = {"recall_dss_v2": db["recall"], "recall_sliced": b["recall"],
                         "recall_ok": bool(db["recall"] >= b["recall"] - TARGETS["descent_recall_margin"]
                                           or (math.isnan(b["recall"]) and math.isnan(db["recall"]))),
                         "fps_ratio": db["fps"] / b["fps"], "fps_ok": bool(db["fps"] / b["fps"] >= 2.0)}
    out["descent_recall_every_bin"] = {"met": all(v["recall_ok"] for v in per_bin.values()), "bins": per_bin}
    out["descent_fps_2x_every_bin"] = {"met": all(v["fps_ok"] for v in per_bin.values())}
    ratio = d["overall"]["fps"] / s["overall"]["fps"]
    out["descent_fps_2x_overall"] = {"met": bool(ratio >= TARGETS["descent_fps_ratio_min"]), "ratio": ratio}
    return out


def _sweep_targets(sweep: dict) -> Dict[str, dict]:
    out: Dict[str, dict] = {}
    idf1 = sweep["mot"]["IDF1"]
    out["sweep_idf1"] = {"met": bool(idf1 >= TARGETS["sweep_idf1_min"]), "value": idf1}
    sw = sweep["switches_per_100_frames"]
    out["sweep_id_switches"] = {"met": bool(sw <= TARGETS["sweep_switches_per_100_frames_max"]), "value": sw}
    ms = sweep["ms_per_frame"].get("overhead_ms_median", float("nan"))
    out["tracking_ms_per_frame"] = {"met": bool(ms <= TARGETS["tracking_ms_per_frame_max"]), "median": ms,
                                    "mean": sweep["ms_per_frame"].get("overhead_ms_mean")}
    out["georef_error_reported"] = {"met": sweep["georef_error_m"].get("n", 0) > 0,
                                    "median_m": sweep["georef_error_m"].get("median")}
    return out


def _thresholds_text(d: dict) -> str:
    """The descent's operating threshold(s) for a title: "0.497", or "0.497 (re-scored rows 0.442)"."""
    text = f"{d['score_threshold']:g}"
    if d.get("rescored_threshold") is not None:
        text += f" (re-scored rows {d['rescored_threshold']:g})"
    return text


def summary_text(result: dict) -> str:
    d = result.get("descent")
    lines: List[str] = []
    if d is not None:
        bins = list(d["rows"]["sliced"]["bins"])
        lines += [f"descent ({d['frames']} frames {d['width']}x{d['height']}, recall at score >= "
                  f"{_thresholds_text(d)}, IoU {d['iou']:g}):", "",
                  "| setup | " + " | ".join(f"{b} m" for b in bins) + " | all |", "|" + "---|" * (len(bins) + 2)]
        for name, row in d["rows"].items():
            cells = [f"{row['bins'][b]['recall']:.2f} / {row['bins'][b]['fps']:.2f}" for b in bins]
            cells.append(f"{row['overall']['recall']:.2f} / {row['overall']['fps']:.2f}")
            lines.append(f"| {name} (recall / fps) | " + " | ".join(cells) + " |")
        lines.append("")
    s = result.get("sweep")
    if s is not None:
        lines += _sweep_text(s)
    targets = result["targets"].items()
    lines += ["", "targets: " + ", ".join(f"{k} {'met' if v['met'] else 'MISSED'}" for k, v in targets)]
    return "\n".join(lines)


def _sweep_text(s: dict) -> List[str]:
    m = s["mot"]
    e = s["georef_error_m"]
    lines = [f"sweep ({s['frames']} frames, {s['mode']} tracking): MOTA {m['MOTA']:.3f}, IDF1 {m['IDF1']:.3f}, "
             f"ID switches {m['num_switches']} ({s['switches_per_100_frames']:.2f} per 100 frames), "
             f"recall {m['recall']:.3f}, precision {m['precision']:.3f}",
             f"per frame: detector {s['ms_per_frame'].get('detector_ms_median', float('nan')):.1f} ms, "
             f"georeferencing + tracking {s['ms_per_frame'].get('overhead_ms_median', float('nan')):.2f} ms "
             "(medians)"]
    c, ceil = s.get("mot_center_px"), s.get("idf1_ceiling")
    if c:
        lines.append(f"matched on box centres <= {c['center_threshold_px']:g} px instead of IoU: IDF1 {c['IDF1']:.3f}, "
                     f"MOTA {c['MOTA']:.3f}, ID switches {c['num_switches']}")
    if ceil:
        lo, op = ceil["tracker_low"], ceil["operating"]
        lines.append(f"IDF1 ceiling of the detections at IoU {IOU:g}: {lo['idf1_max']:.3f} (score >= "
                     f"{lo['threshold']:g}: {lo['gt_boxes_covered']} of {lo['gt_boxes']} boxes), {op['idf1_max']:.3f} "
                     f"(score >= {op['threshold']:.2f}: {op['gt_boxes_covered']})")
    if e.get("n"):
        lines.append(f"georeferencing error of track positions: median {e['median']:.2f} m, mean {e['mean']:.2f} m, "
                     f"p95 {e['p95']:.2f} m, max {e['max']:.2f} m over {e['n']} matched boxes")
    for t, r in (s.get("threshold_replay") or {}).items():
        lines.append(f"replayed at track threshold {t}: IDF1 {r['IDF1']:.3f}, MOTA {r['MOTA']:.3f}, ID switches "
                     f"{r['num_switches']}, {r['tracks']} tracks")
    return lines


def plot(result: dict, path: Path) -> Optional[Path]:
    """Recall and fps per altitude bin (descent), georeferencing error distribution (sweep). Needs matplotlib."""
    plt = pyplot()
    if plt is None:
        return None
    d = result["descent"]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for i, (name, row) in enumerate(d["rows"].items()):
        bins = list(row["bins"])
        x = [float(b.split("-")[0]) + BIN_M / 2 for b in bins]
        marker = "osD"[i % 3]
        axes[0].plot(x, [row["bins"][b]["recall"] for b in bins], marker=marker, label=name)
        axes[1].plot(x, [row["bins"][b]["fps"] for b in bins], marker=marker, label=name)
    axes[0].set_title(f"descent: recall (score >= {_thresholds_text(d)}, IoU {d['iou']:g})")
    axes[0].set_ylim(-0.02, 1.02)
    axes[1].set_title("descent: frames per second")
    axes[1].set_yscale("log")
    for ax in axes[:2]:
        ax.set_xlabel("altitude (m, bin centre)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    s = result["sweep"]
    hist = s.get("georef_error_histogram", {})
    if hist.get("counts"):
        edges = hist["edges"]
        axes[2].bar(edges[:-1], hist["counts"], width=np.diff(edges), align="edge")
    axes[2].set_title(f"sweep: georeferencing error, IDF1 {s['mot']['IDF1']:.2f}")
    axes[2].set_xlabel("metres")
    fig.suptitle(result["machine_summary"], fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)


def default_out_dir(given: Optional[str], quick: bool, camera: str, seed: int,
                    descent_frames: Optional[int] = None, sweep_frames: Optional[int] = None) -> Path:
    """Where `main` writes: `given` when the user named a folder; else `benchmarks/results/` for the shipped flights
    (camera `CAMERA`, seed 0, the default frame counts, not quick); else `runs/descent_<tag>` under the current
    directory, the tag naming what differs (`quick`, the camera, `seed<S>`, `descent<N>`, `sweep<N>`), so a run of
    other flights never replaces the shipped results."""
    if given is not None:
        return Path(given)
    tag = ["quick"] if quick else []
    tag += [camera] if camera != CAMERA else []
    tag += [f"seed{seed}"] if seed != 0 else []
    tag += [f"descent{descent_frames}"] if descent_frames not in (None, FULL["descent"]) else []
    tag += [f"sweep{sweep_frames}"] if sweep_frames not in (None, FULL["sweep"]) else []
    return RESULTS if not tag else Path("runs") / ("descent_" + "_".join(tag))


def main(argv: Optional[List[str]] = None) -> int:
    from benchmarks.fps_vs_map import (add_verify_args, check_verify_args, describe_batch_size, rescorer_from_args,
                                       verifier_from_args)
    from maritime_sod.commands._common import add_rescorer_arg, check_tile_fitting

    p = argparse.ArgumentParser(prog="python -m benchmarks.descent", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="tiny flights (320x180, a few frames): a smoke run")
    p.add_argument("--scenario", choices=SCENARIOS, default="both",
                   help="run both flights (default; writes descent.json and descent.png) or only one (writes "
                        "descent_<scenario>.json, no plot)")
    p.add_argument("--weights", default=None, help="detector checkpoint (default: the shipped weights)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1: fastest on a shared CPU)")
    p.add_argument("--seed", type=int, default=0, help="flight seed (default 0)")
    p.add_argument("--camera", default=CAMERA, help=f"camera preset of the flights (default {CAMERA})")
    p.add_argument("--descent-frames", type=int, default=None, help="frames of the descent (default 70)")
    p.add_argument("--sweep-frames", type=int, default=None, help="frames of the sweep (default 200)")
    p.add_argument("--cache-dir", default=str(CACHE), help="where rendered flights are kept")
    p.add_argument("--out-dir", default=None,
                   help="where descent.json and descent.png go (default: benchmarks/results/ for the shipped flights "
                        "(default camera, seed and frames, not --quick), else runs/descent_<what differs>/, so such "
                        "a run never replaces the shipped results)")
    p.add_argument("--track-threshold", type=float, default=None, metavar="S",
                   help="sweep: the score a detection needs to start or re-find a track, in (0.1, 1] (default: "
                        "as maritime-sod track: the rescorer's track threshold, else its operating threshold, else "
                        "the checkpoint's)")
    p.add_argument("--replay-thresholds", type=float, nargs="+", default=(), metavar="S",
                   help="sweep: track the same detections again at each of these thresholds, in (0.1, 1] (the "
                        "detector runs once; MOT figures per threshold in the JSON's sweep.threshold_replay)")
    from maritime_sod.tracking import ASSIGNMENTS

    p.add_argument("--assignment", choices=ASSIGNMENTS, default=ASSIGNMENTS[0],
                   help=f"sweep: the tracker's assignment rule, Tracker(assignment=...) (default {ASSIGNMENTS[0]})")
    add_verify_args(p, "the dss_v2 rows and the sweep's tracker (the operating threshold stays the checkpoint's)")
    add_rescorer_arg(p, "the candidates of the dss_v2 rows and the sweep's tracker",
                     "the detector checkpoint's as those rows' and the tracker's operating threshold")
    p.add_argument("--max-tile-side", type=int, default=None, metavar="N",
                   help="the dss_v2 rows and the sweep cut their frames into the fewest tiles of at most N px a side "
                        "(maritime-sod track --max-tile-side N); default: 640 px tiles fitted as track fits them")
    p.add_argument("--max-stretch", type=float, default=None, metavar="S",
                   help="the stretch of the dss_v2 rows' and the sweep's fitted tiles (maritime-sod track "
                        "--max-stretch S; default 0.25, as track; 0: the fixed grid; excludes --max-tile-side)")
    args = p.parse_args(argv)
    try:
        check_tile_fitting(args.max_stretch, args.max_tile_side)
    except ValueError as e:
        p.error(str(e))
    check_verify_args(p, args)
    args.rescorer_module = rescorer_from_args(p, args)
    if args.threads < 1:
        p.error(f"--threads: expected an int >= 1, got {args.threads}")
    if args.track_threshold is not None and not 0.1 < args.track_threshold <= 1.0:
        p.error(f"--track-threshold: expected a number in (0.1, 1] (above the tracker's low threshold 0.1), got "
                f"{args.track_threshold:g}")
    for s in args.replay_thresholds:
        if not 0.1 < s <= 1.0:
            p.error(f"--replay-thresholds: expected numbers in (0.1, 1] (above the tracker's low threshold 0.1), "
                    f"got {s:g}")
    if args.replay_thresholds and args.scenario == "descent":
        p.error("--replay-thresholds: applies to the sweep, which --scenario descent does not run")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        p.error("--device: CUDA was asked for but torch.cuda.is_available() is False")
    from maritime_sod.registry import names
    from maritime_sod.tiling.camera import get_camera

    if args.camera not in names("camera"):
        p.error(f"--camera: expected one of {names('camera')}, got {args.camera!r}")
    torch.set_num_threads(args.threads)
    from maritime_sod.models import load_detector
    from maritime_sod.models.checkpoint import default_weights_path, load_checkpoint
    from maritime_sod.models.pipeline import FALLBACK_THRESHOLD, stored_operating_threshold, tiling_options

    spec = QUICK if args.quick else FULL
    n_descent = args.descent_frames or spec["descent"]
    n_sweep = args.sweep_frames or spec["sweep"]
    t_start = time.perf_counter()
    load_before = os.getloadavg()
    cache = Path(args.cache_dir)
    run_d, run_s = args.scenario in ("both", "descent"), args.scenario in ("both", "sweep")
    descent_dir = ensure_flight("descent", n_descent, args.seed, args.camera, spec["size"], cache) if run_d else None
    sweep_dir = ensure_flight("sweep", n_sweep, args.seed, args.camera, spec["size"], cache) if run_s else None
    t_rendered = time.perf_counter()
    device = torch.device(args.device)
    flight = json.loads(((descent_dir or sweep_dir) / "flight.json").read_text())
    camera = get_camera(args.camera).with_size(flight["width"], flight["height"])
    descent = sweep = None
    from maritime_sod.models.rescore import describe_rescorer

    rescorer = args.rescorer_module  # read once (main), shared by the rows and the sweep
    if run_d:
        _, ckpt = load_checkpoint(default_weights_path() if args.weights is None else args.weights)
        stored = stored_operating_threshold(ckpt)
        threshold = float(stored if stored is not None else FALLBACK_THRESHOLD)
        # the re-scored rows' threshold: the rescorer's, as the pipelines use it
        rescored = None if rescorer is None else rescorer.operating_threshold
        detector = load_detector(args.weights, device=device, fold_batchnorm=True).eval()  # as the pipelines load it
        descent = run_descent(descent_dir, detector, device, camera, threshold, verify=verifier_from_args(args),
                              max_tile_side=args.max_tile_side, rescorer=rescorer, rescored_threshold=rescored,
                              max_stretch=args.max_stretch)
    t_descent = time.perf_counter()
    if run_s:
        sweep = run_sweep(sweep_dir, args.weights, device, camera, verify=verifier_from_args(args),
                          track_threshold=args.track_threshold, assignment=args.assignment,
                          replay=args.replay_thresholds, max_tile_side=args.max_tile_side,
                          rescorer=rescorer, max_stretch=args.max_stretch)
    t_end = time.perf_counter()
    result = {
        "command": "python -m benchmarks.descent " + " ".join(sys.argv[1:] if argv is None else argv),
        "quick": bool(args.quick),
        "weights": str(args.weights or default_weights_path()),
        "camera": args.camera, "seed": args.seed, "scenario": args.scenario,
        "zoom_verification": not args.no_verify,
        "zoom_magnify": args.zoom_magnify,
        "zoom_take_box": None if args.no_verify else args.zoom_take_box,
        **tiling_options(args.max_stretch, args.max_tile_side),  # the dss_v2 rows' and the sweep's tiles
        "rescorer": describe_rescorer(args.rescorer, rescorer),
        "batch_size": describe_batch_size(None, device),
        "flights": {k: str(v) for k, v in (("descent", descent_dir), ("sweep", sweep_dir)) if v is not None},
        "descent": descent, "sweep": sweep,
        "targets": check_targets(descent, sweep),
        "machine": machine_info(), "machine_summary": machine_summary(device),
        "load_average_before": list(load_before), "load_average_after": list(os.getloadavg()),
        "wall_s": {"total": t_end - t_start, "render_flights": t_rendered - t_start,
                   "descent": t_descent - t_rendered, "sweep": t_end - t_descent},
    }
    out_dir = default_out_dir(args.out_dir, args.quick, args.camera, args.seed, args.descent_frames,
                              args.sweep_frames)
    name = "descent.json" if args.scenario == "both" else f"descent_{args.scenario}.json"
    atomic_write_json(out_dir / name, result, indent=1)
    print(f"results: {out_dir / name}")
    print(summary_text(result))
    print(f"total {result['wall_s']['total']:.0f} s (rendering {result['wall_s']['render_flights']:.0f} s, descent "
          f"{result['wall_s']['descent']:.0f} s, sweep {result['wall_s']['sweep']:.0f} s); load average "
          f"{load_before[0]:.2f} before, {result['load_average_after'][0]:.2f} after")
    png = plot(result, out_dir / "descent.png") if args.scenario == "both" else None
    if png:
        print(f"plot: {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
