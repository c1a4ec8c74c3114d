"""Peak memory of sliced inference on a 100 MP frame (12000 x 8000) against a 4K frame (3840 x 2160).

Each setting runs in a fresh Python process (so peaks do not mix): the frame is made as a decoded image is
(numpy uint8 [H, W, 3], every page touched), the process's resident set is read (`frame_rss_mb`, torch and the
frame loaded), the kernel's peak-RSS counter is reset (`/proc/self/clear_refs`; without it the process's lifetime
peak is used, which the frame dominates anyway), the detector runs once, and the peak resident set is read
(`peak_rss_mb`). `working_mb = peak_rss_mb - frame_rss_mb` is what the framework needed on top of the decoded frame.

The model is a cheap stand-in (`StandInDetector`) so that the figures are about the framework, not a network: like
a torchvision detector it copies each batch of tiles into one float32 batch tensor (`batch_size * 3 * 640 * 640 * 4`
bytes: 39 MB for 8 tiles), and it returns `--boxes` boxes per tile. Settings: `SlicedDetector` (640 px tiles, 20 %
overlap, batch 8; also 60 % overlap on the 100 MP frame, 3.6x the tiles on the same frame, and 100 boxes per tile),
`AltitudeAwareDetector` with policy `none` and with `dss_v2` at 120 m (the 4K frame with the dji_mavic_4k camera
is downscaled to 2688 x 1512, the 100 MP frame with a 65 degree camera to 2688 x 1792).

Run: `python -m benchmarks.bench_memory`; writes `benchmarks/results/bench_memory.json` (`--out`). Needs about
2.5 GB of free memory.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Dict, List

RESULTS = Path(__file__).resolve().parent / "results" / "bench_memory.json"
FRAMES = {"4k": (2160, 3840), "100mp": (8000, 12000)}

#: (name, frame, wrapper, overlap, batch, boxes per tile, policy, altitude)
SETTINGS: List[Dict[str, Any]] = [
    {"name": "sliced 4k", "frame": "4k", "wrapper": "sliced", "overlap": 0.2},
    {"name": "sliced 100mp", "frame": "100mp", "wrapper": "sliced", "overlap": 0.2},
    {"name": "sliced 100mp overlap 0.6", "frame": "100mp", "wrapper": "sliced", "overlap": 0.6},
    {"name": "sliced 100mp overlap 0.6, 100 boxes/tile", "frame": "100mp", "wrapper": "sliced", "overlap": 0.6,
     "boxes": 100},
    {"name": "altitude none 4k", "frame": "4k", "wrapper": "altitude", "policy": "none"},
    {"name": "altitude none 100mp", "frame": "100mp", "wrapper": "altitude", "policy": "none"},
    {"name": "altitude dss_v2 120 m 4k", "frame": "4k", "wrapper": "altitude", "policy": "dss_v2", "altitude": 120.0},
    {"name": "altitude dss_v2 120 m 100mp", "frame": "100mp", "wrapper": "altitude", "policy": "dss_v2",
     "altitude": 120.0},
]


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    raise KeyError(key)


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # resets VmHWM to the current RSS (Linux >= 4.0)
        return True
    except OSError:
        return False


def _child(setting: Dict[str, Any]) -> Dict[str, Any]:
    """One measurement (run in a fresh process)."""
    import numpy as np
    import torch
    from torch import nn

    from maritime_sod.models import AltitudeAwareDetector, SlicedDetector
    from maritime_sod.tiling.camera import Camera, get_camera
    from maritime_sod.tiling.grid import count_tiles

    torch.set_num_threads(1)
    k = int(setting.get("boxes", 5))

    class StandInDetector(nn.Module):
        """Copies each batch into one float32 tensor (as a detector's transform does); `k` boxes per tile."""

        def __init__(self) -> None:
            super().__init__()
            g = torch.Generator().manual_seed(0)
            wh = 8 + torch.rand(k, 2, generator=g) * 40
            xy = torch.rand(k, 2, generator=g) * (600 - wh)
            self.boxes = torch.cat((xy, xy + wh), dim=1)
            self.scores = torch.rand(k, generator=g)
            self.labels = torch.randint(1, 6, (k,), generator=g)
            self.tiles = 0

        def forward(self, images):
            h = max(int(im.shape[-2]) for im in images)
            w = max(int(im.shape[-1]) for im in images)
            batch = images[0].new_zeros((len(images), 3, h, w))
            for i, im in enumerate(images):
                batch[i, :, :im.shape[-2], :im.shape[-1]].copy_(im)
            self.tiles += len(images)
            s = batch.mean(dim=(1, 2, 3))  # the batch is read, as a network would
            return [{"boxes": self.boxes.clone(), "scores": (self.scores + 0 * s[i]).clone(),
                     "labels": self.labels.clone()} for i in range(len(images))]

    height, width = FRAMES[setting["frame"]]
    frame = np.full((height, width, 3), 90, dtype=np.uint8)  # a decoded frame, every page touched
    model = StandInDetector()
    overlap = float(setting.get("overlap", 0.2))
    sliced = SlicedDetector(model, tile_size=640, overlap=overlap, batch_size=8, merge="nms", match_metric="iou")
    altitudes = None
    scaled = (height, width)
    if setting["wrapper"] == "sliced":
        detector = sliced
    else:
        camera = get_camera("dji_mavic_4k") if setting["frame"] == "4k" else Camera(
            name="generic_100mp", width=width, height=height, hfov_deg=65.0)
        detector = AltitudeAwareDetector(sliced, policy=setting["policy"], camera=camera, size_prior=None,
                                         verifier=None)
        altitudes = [setting.get("altitude")]
        scaled = detector.policy.target_size(height, width, altitude_m=altitudes[0], camera=camera)
    frame_rss = _status_kb("VmRSS")
    reset = _reset_peak()
    t = time.perf_counter()
    out = detector([frame]) if altitudes is None else detector([frame], altitudes=altitudes)
    seconds = time.perf_counter() - t
    peak = _status_kb("VmHWM")
    mb = 1024.0
    return {
        **setting, "boxes_per_tile": k, "frame_px": f"{width}x{height}", "scaled_px": f"{scaled[1]}x{scaled[0]}",
        "tiles": count_tiles(scaled[0], scaled[1], 640, overlap), "tiles_run": model.tiles,
        "frame_uint8_mb": round(frame.nbytes / 2 ** 20, 1), "frame_float32_mb": round(frame.nbytes * 4 / 2 ** 20, 1),
        "tile_batch_float32_mb": round(8 * 3 * 640 * 640 * 4 / 2 ** 20, 1),
        "frame_rss_mb": round(frame_rss / mb, 1), "peak_rss_mb": round(peak / mb, 1),
        "working_mb": round((peak - frame_rss) / mb, 1), "peak_reset": reset, "seconds": round(seconds, 2),
        "detections": int(out[0]["boxes"].shape[0]),
    }


def run(settings: List[Dict[str, Any]]) -> List[Dict[str, Any]]:
    rows = []
    root = str(Path(__file__).resolve().parent.parent)
    for s in settings:
        code = ("import json, sys; from benchmarks.bench_memory import _child; "
                "print(json.dumps(_child(json.loads(sys.argv[1]))))")
        proc = subprocess.run([sys.executable, "-c", code, json.dumps(s)], cwd=root, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"setting {s['name']!r} failed: {proc.stderr.strip().splitlines()[-1:]}")
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{row['name']}: {row['tiles']} tiles, frame {row['frame_rss_mb']} MB RSS, peak {row['peak_rss_mb']} MB "
              f"(+{row['working_mb']} MB), {row['seconds']} s", file=sys.stderr)
    return rows


def markdown(rows: List[Dict[str, Any]]) -> str:
    from benchmarks._common import markdown_table  # here: the measuring children import nothing they don't need

    return markdown_table(
        ["setting", "frame", "detected at", "tiles", "RSS with frame (MB)", "peak RSS (MB)", "working (MB)"],
        [(r["name"], r["frame_px"], r["scaled_px"], r["tiles"], r["frame_rss_mb"], r["peak_rss_mb"], r["working_mb"])
         for r in rows])


def main(argv: List[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_memory", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON output path")
    args = parser.parse_args(argv)
    from benchmarks._common import machine_info
    from maritime_sod.outputs import atomic_write_json

    load_before = os.getloadavg()
    rows = run(SETTINGS)
    table = markdown(rows)
    print(table)
    payload = {
        "command": "python -m benchmarks.bench_memory " + " ".join(argv if argv is not None else sys.argv[1:]),
        "setup": {"input": "numpy uint8 [H, W, 3] frame (as decoded), one image per call",
                  "model": "stand-in: one float32 batch tensor per 8 tiles, N fixed boxes per tile",
                  "sliced": "640 px tiles, batch 8, merge nms/iou", "threads": 1,
                  "measure": "VmRSS before the call, VmHWM after it (peak reset with /proc/self/clear_refs)"},
        "machine": machine_info(),
        "load_average_1m": {"before": round(load_before[0], 2), "after": round(os.getloadavg()[0], 2)},
        "results": rows,
        "markdown": table,
    }
    atomic_write_json(args.out, payload, indent=1)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
