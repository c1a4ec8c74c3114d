"""`maritime-sod average-weights`: average detectors fine-tuned from one checkpoint into one ("model soup").

Example:

    maritime-sod average-weights runs/det_a.pt runs/det_b.pt --out runs/det_avg.pt
    maritime-sod calibrate-detector --weights runs/det_avg.pt --val VAL.json --images DIR --out runs/det_avg.pt

Every floating-point weight and batch-norm statistic is the mean over the checkpoints
(`maritime_sod.models.average_checkpoints`). Only meaningful for fine-tunes of one starting point; the models must
be the same (preset, classes, options). The result has no operating threshold: calibrate it.
"""
from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["register", "run"]


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("average-weights", help="average fine-tuned detectors into one checkpoint",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("weights", nargs="+", metavar="CKPT", help="two or more detector checkpoints")
    p.add_argument("--out", required=True, metavar="CKPT", help="checkpoint to write")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from ..models.checkpoint import average_checkpoints

    if len(args.weights) < 2:
        raise ValueError(f"CKPT: expected two or more checkpoints to average, got {len(args.weights)}")
    for path in args.weights:
        if not Path(path).is_file():
            raise FileNotFoundError(f"CKPT: no such file {path!r}")
    out = average_checkpoints(args.weights, args.out)
    print(f"averaged {len(args.weights)} checkpoints into {out} (no operating threshold: run "
          f"maritime-sod calibrate-detector on it)")
    return 0
