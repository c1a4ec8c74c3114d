"""Render time of the synthetic scene generator: ``python -m benchmarks.bench_synthetic [--num-images N]``.

Renders N frames of the DJI Mavic 4K camera (3840x2160, objects included, JPEG encoding excluded) and reports the
median wall and CPU seconds per frame; writes ``benchmarks/results/bench_synthetic.json``.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import List, Optional

from benchmarks._common import machine_info
from maritime_sod.data.synthetic import render_scene
from maritime_sod.outputs import atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_synthetic", description=__doc__.split("\n\n")[0])
    p.add_argument("--num-images", type=int, default=6)
    p.add_argument("--camera", default="dji_mavic_4k")
    p.add_argument("--out", default=str(RESULTS / "bench_synthetic.json"))
    args = p.parse_args(argv)
    if args.num_images < 1:
        p.error(f"--num-images: expected an int >= 1, got {args.num_images}")
    render_scene(args.camera, 60.0, seed=999)  # warm-up
    wall, cpu = [], []
    for i in range(args.num_images):
        altitude = 10.0 + 130.0 * i / max(args.num_images - 1, 1)
        t0, c0 = time.perf_counter(), time.process_time()
        image, _ = render_scene(args.camera, altitude, seed=i)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    result = {
        "camera": args.camera,
        "size": list(image.shape[:2]),
        "images": args.num_images,
        "median_wall_s": statistics.median(wall),
        "median_cpu_s": statistics.median(cpu),
        "machine": machine_info(),
        "command": "python -m benchmarks.bench_synthetic " + " ".join(sys.argv[1:]),
    }
    atomic_write_json(args.out, result, indent=2)
    print(f"{args.camera} {image.shape[1]}x{image.shape[0]}: median {result['median_wall_s']:.2f} s wall, "
          f"{result['median_cpu_s']:.2f} s CPU per frame over {args.num_images} frames")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
