"""`maritime-sod synth-video`: render a synthetic drone flight (MP4 + DJI SRT + ground truth).

Examples:

    maritime-sod synth-video --scenario descent --out runs/descent          # 150 m -> 10 m over a swimmer and a boat
    maritime-sod synth-video --scenario sweep --frames 300 --seed 1 --out runs/sweep
    maritime-sod synth-video --scenario hover --size 640x360 --frames 30 --out /tmp/hover

Writes `OUT/flight.mp4` (mp4v), `OUT/flight.srt` (DJI bracket format, one record per frame), `OUT/gt.txt`
(MOTChallenge ground truth), `OUT/truth.csv` (every object's true latitude/longitude per frame) and
`OUT/flight.json` (the plan). Scenarios and rendering: `maritime_sod.data.synthetic.flight`.
"""
from __future__ import annotations

import argparse
import time

from ._common import finite_float, positive_int

__all__ = ["register", "run"]


def _size(text: str):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels (e.g. 1280x720), got {text!r}") from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"expected at least 16x16 pixels, got {text!r}")
    return w, h


def register(subparsers) -> argparse.ArgumentParser:
    from ..data.synthetic.flight import DEFAULT_FRAMES, SCENARIOS

    p = subparsers.add_parser("synth-video", help="render a synthetic drone flight (MP4 + SRT + ground truth)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", required=True, choices=list(SCENARIOS),
                   help="descent (150 m -> 10 m), sweep (lawn-mower at 60-100 m) or hover (50 m)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--frames", type=positive_int, default=None, metavar="N",
                   help="number of frames (default " + ", ".join(f"{k} {v}" for k, v in DEFAULT_FRAMES.items()) + ")")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--camera", default="dji_m210_1080p", metavar="PRESET",
                   help="camera preset (default dji_m210_1080p: 1920x1080, 57.12 deg)")
    p.add_argument("--size", type=_size, default=None, metavar="WxH",
                   help="render at this size with the preset's field of view (default: the preset's size)")
    p.add_argument("--fps", type=finite_float, default=10.0, help="frames per second (default 10)")
    p.add_argument("--pitch", type=finite_float, default=-90.0, metavar="DEG",
                   help="gimbal pitch, DJI convention, -90 (nadir, default) to -45")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from ..data.synthetic.flight import plan_flight, write_flight
    from ..tiling.camera import get_camera

    if args.frames is not None and args.frames < 2:
        raise ValueError(f"--frames: expected at least 2 frames, got {args.frames}")
    if args.seed < 0:
        raise ValueError(f"--seed: expected a non-negative integer, got {args.seed}")
    if not args.fps > 0:
        raise ValueError(f"--fps: expected a positive number, got {args.fps:g}")
    if not -90.0 <= args.pitch <= -45.0:
        raise ValueError(f"--pitch: expected degrees in [-90, -45] (-90 = straight down), got {args.pitch:g}")
    try:
        camera = get_camera(args.camera)
    except ValueError as exc:
        raise ValueError(f"--camera: {str(exc).removeprefix('name: ')}") from None
    plan = plan_flight(args.scenario, frames=args.frames, seed=args.seed, camera=camera, size=args.size,
                       fps=args.fps, pitch_deg=args.pitch)
    t0 = time.perf_counter()
    paths = write_flight(plan, args.out, progress=not args.no_progress)
    dt = time.perf_counter() - t0
    cam = plan.camera
    print(f"{plan.scenario}: {plan.num_frames} frames {cam.width}x{cam.height} at {plan.fps:g} fps, "
          f"{len(plan.objects)} object(s), sea {plan.sea_condition}, in {dt:.1f} s -> {paths['video'].parent}")
    for role in ("video", "srt", "gt", "truth", "meta"):
        print(f"  {paths[role].name}")
    return 0
