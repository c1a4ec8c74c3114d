"""Cost of `maritime_sod.tracking.Tracker.update` per frame, by number of objects, crowding and association space.

A simulated scene (`make_scene`): N objects drift at 0.2-1.5 m/s on the sea plane, seen at 10 fps from 80 m
(0.02 m per pixel of a 1920 px frame at 57 deg: `PX_PER_M` pixels per metre); each frame each object is detected
with probability 0.9 (position noise 0.15 m, box side 1-3 m, score U(0.3, 1) or, one time in five, a weak
U(0.1, 0.5) one), plus C clutter detections at random places (score U(0.1, 0.6)). `spread`: the objects over
1 km x 1 km; `crowded`: over 40 m x 40 m, where many of them fall inside each other's gates (large assignment
components). The tracker is the one `maritime-sod track` sets up (`maritime_sod.video.default_tracker`: tracks start at
`OPERATING`, weak detections down to 0.1 continue them, `max_age` 10 s in ground mode and 1 s in pixel mode), fed what the command feeds it: the boxes in pixels, the scores, the labels and, in ground mode, the positions in metres; in pixel mode the
same detections without positions.

Each case runs once per assignment rule (`Tracker(assignment=...)`: "cost_limited", the default, and
"max_matches", the rule before it) on the same scene. Reported per case (JSON and a markdown table): the median and the 95th percentile of the milliseconds per
`update` over the frames after the first `WARMUP` (tracks confirmed, the assignment at its steady size), the
active and confirmed tracks at the end, and the ID consistency of the confirmed tracks (`id_purity`: the share of
tracked rows whose track's most frequent object is theirs), so a fast but wrong tracker does not pass unnoticed.

Run: ``python -m benchmarks.bench_tracker [--objects 10 50 200] [--frames 300] [--clutter 10] [--seed 0]
[--assignment cost_limited max_matches]`` (one to two minutes on one core). Other CPU jobs inflate the figures: the load averages are stored in the JSON.
Writes ``benchmarks/results/bench_tracker.json``.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch

from benchmarks._common import machine_info, markdown_table
from maritime_sod.outputs import atomic_write_json
from maritime_sod.tiling.camera import get_camera
from maritime_sod.tracking import ASSIGNMENTS
from maritime_sod.video import default_tracker

RESULTS = Path(__file__).parent / "results" / "bench_tracker.json"
#: Pixels per metre of the simulated frames: the nadir GSD of the `dji_m210_1080p` preset (1920 px, 57.12 deg) at 80 m.
PX_PER_M = 1.0 / get_camera("dji_m210_1080p").gsd(80.0)
FPS = 10.0
#: The track-starting score: the shipped checkpoint's operating threshold, rounded.
OPERATING = 0.5
WARMUP = 20
AREAS_M = {"spread": 1000.0, "crowded": 40.0}


def make_scene(num_objects: int, frames: int, area_m: float, clutter: int, seed: int) -> List[Dict[str, np.ndarray]]:
    """One frame dict per frame: `boxes` (N, 4) x1, y1, x2, y2 pixels, `scores` (N,), `labels` (N,) int64,
    `positions` (N, 2) east, north metres, `object_ids` (N,) int64 (the true object, 0 for clutter)."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, area_m, (num_objects, 2))
    speed = rng.uniform(0.2, 1.5, num_objects)
    heading = rng.uniform(0, 2 * np.pi, num_objects)
    vel = np.stack([np.cos(heading), np.sin(heading)], 1) * speed[:, None] / FPS  # metres per frame
    side = rng.uniform(1.0, 3.0, num_objects)
    labels = rng.integers(1, 6, num_objects)
    out = []
    for _ in range(frames):
        pos = pos + vel
        seen = rng.random(num_objects) < 0.9
        p = pos[seen] + rng.normal(0, 0.15, (int(seen.sum()), 2))
        s = np.where(rng.random(p.shape[0]) < 0.2, rng.uniform(0.1, 0.5, p.shape[0]), rng.uniform(0.3, 1.0, p.shape[0]))
        sd, lab, ids = side[seen], labels[seen], np.flatnonzero(seen) + 1
        cp = rng.uniform(0, area_m, (clutter, 2))
        p = np.concatenate([p, cp])
        s = np.concatenate([s, rng.uniform(0.1, 0.6, clutter)])
        sd = np.concatenate([sd, rng.uniform(0.5, 2.0, clutter)])
        lab = np.concatenate([lab, rng.integers(1, 6, clutter)])
        ids = np.concatenate([ids, np.zeros(clutter, dtype=np.int64)])
        centre = p * PX_PER_M
        half = (sd * PX_PER_M / 2)[:, None]
        boxes = np.concatenate([centre - half, centre + half], 1)
        out.append({"boxes": boxes.astype(np.float32), "scores": s.astype(np.float32), "labels": lab.astype(np.int64),
                    "positions": p, "object_ids": ids.astype(np.int64)})
    return out


def id_purity(pairs: Sequence[tuple]) -> float:
    """Share of (track id, object id) rows whose object is their track's most frequent one (clutter counts as
    object 0); NaN without rows."""
    if not pairs:
        return float("nan")
    per = defaultdict(Counter)
    for tid, oid in pairs:
        per[tid][oid] += 1
    return sum(c.most_common(1)[0][1] for c in per.values()) / len(pairs)


def run_case(scene: List[Dict[str, np.ndarray]], ground: bool, assignment: str = ASSIGNMENTS[0]) -> Dict[str, float]:
    """Feed the scene to a fresh tracker set up as `maritime-sod track` sets it up; the per-update
    milliseconds and the tracks."""
    tracker = default_tracker(OPERATING, fps=FPS, georeference=ground, assignment=assignment)
    times, pairs = [], []
    for f in scene:
        boxes, scores, labels = torch.from_numpy(f["boxes"]), torch.from_numpy(f["scores"]), torch.from_numpy(
            f["labels"])
        positions = torch.from_numpy(f["positions"]) if ground else None
        t0 = time.perf_counter()
        out = tracker.update(boxes, scores, labels, positions=positions)
        times.append(time.perf_counter() - t0)
        if out["track_ids"].numel():
            # which detection each output row came from: the tracker centres a track's box on its detection
            centres = (0.5 * (out["boxes"][:, :2] + out["boxes"][:, 2:])).numpy()
            dc = 0.5 * (f["boxes"][:, :2] + f["boxes"][:, 2:])
            nearest = np.argmin(((centres[:, None, :] - dc[None]) ** 2).sum(-1), axis=1)
            pairs += list(zip(out["track_ids"].tolist(), f["object_ids"][nearest].tolist()))
    steady = np.asarray(times[WARMUP:] if len(times) > WARMUP else times) * 1000.0
    return {"ms_median": float(statistics.median(steady)), "ms_p95": float(np.percentile(steady, 95)),
            "active_tracks": len(tracker.tracks), "confirmed_tracks": sum(t.confirmed for t in tracker.tracks),
            "id_purity": id_purity(pairs), "tracked_rows": len(pairs)}


def run(objects: Sequence[int], frames: int, clutter: int, seed: int,
        assignments: Sequence[str] = ASSIGNMENTS) -> List[Dict[str, object]]:
    """One row per objects x scene x space x assignment rule (`Tracker(assignment=...)`), same scenes for all."""
    rows = []
    for n in objects:
        for crowd, area in AREAS_M.items():
            scene = make_scene(n, frames, area, clutter, seed)
            for ground in (True, False):
                for rule in assignments:
                    r = run_case(scene, ground, rule)
                    rows.append({"objects": n, "scene": crowd, "space": "ground" if ground else "pixel",
                                 "assignment": rule, "clutter_per_frame": clutter, "frames": frames, **r})
    return rows


def table(rows: List[Dict[str, object]]) -> str:
    return markdown_table(
        ["objects", "scene", "space", "assignment", "ms / frame, median", "p95", "confirmed tracks", "ID purity"],
        [(r["objects"], r["scene"], r["space"], r["assignment"], f"{r['ms_median']:.2f}", f"{r['ms_p95']:.2f}",
          r["confirmed_tracks"], f"{r['id_purity']:.3f}") for r in rows])


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_tracker", description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", type=int, nargs="+", default=[10, 50, 200], help="objects per scene")
    p.add_argument("--frames", type=int, default=300, help=f"frames per scene (> {WARMUP})")
    p.add_argument("--clutter", type=int, default=10, help="clutter detections per frame")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--assignment", nargs="+", choices=ASSIGNMENTS, default=list(ASSIGNMENTS),
                   help="Tracker(assignment=...) rules to compare (default: all)")
    p.add_argument("--out", default=str(RESULTS), help="where the JSON goes")
    args = p.parse_args(argv)
    if args.frames <= WARMUP:
        p.error(f"--frames: expected more than {WARMUP} (the warm-up frames are not timed), got {args.frames}")
    if any(n < 1 for n in args.objects):
        p.error(f"--objects: expected positive counts, got {args.objects}")
    if args.clutter < 0:
        p.error(f"--clutter: expected a count >= 0, got {args.clutter}")
    torch.set_num_threads(1)
    before = list(os.getloadavg())
    rows = run(args.objects, args.frames, args.clutter, args.seed, args.assignment)
    text = table(rows)
    print(text)
    atomic_write_json(Path(args.out), {
        "command": "python -m benchmarks.bench_tracker " + " ".join(sys.argv[1:] if argv is None else argv),
        "rows": rows, "machine": machine_info(), "load_average_before": before,
        "load_average_after": list(os.getloadavg()),
    })
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
