"""`maritime-sod train-vae`: train the VAE anomaly detector on background patches of COCO images.

Examples:

    maritime-sod train-vae --data cache/synthetic/background/annotations.json --out runs/vae.pt \\
        --preset compact --epochs 30 --max-minutes 40 --threads 1

Inlier patches are the Table 3.3 patches touching no annotated box (all patches of images without annotations).
Writes a checkpoint after every epoch and, at the end, the calibrated one (see `maritime_sod.vae.train`).
`--out` is checked to be a writable file name (not a folder, not an input) before any patch is read; the
checkpoint is written atomically and a lock file next to it keeps a second run from writing the same one.
"""
from __future__ import annotations

import argparse
import json

__all__ = ["register", "run"]


def register(subparsers) -> argparse.ArgumentParser:
    from ..registry import names

    p = subparsers.add_parser("train-vae", help="train the VAE anomaly detector on background patches",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, nargs="+", metavar="COCO", help="COCO annotation file(s)")
    p.add_argument("--images", metavar="DIR", help="image folder (default: next to the annotation file)")
    p.add_argument("--out", required=True, metavar="CKPT", help="checkpoint path to write")
    p.add_argument("--preset", default="compact", choices=names("vae preset"),
                   help="VAE preset (maritime_sod.vae.VAE_PRESETS; default compact; paper: thesis Figure 3.17)")
    p.add_argument("--epochs", type=int, default=20, help="passes over the training patches (20)")
    p.add_argument("--max-minutes", type=float, default=None, help="time budget of this run in minutes; the epoch it cuts short is still validated and saved")
    p.add_argument("--batch-size", type=int, default=64, help="patches per optimisation step (64)")
    p.add_argument("--lr", type=float, default=1e-3,
                   help="Adam learning rate (default 1e-3; the thesis used 1e-4 for 50-100 GPU epochs)")
    p.add_argument("--beta", type=float, default=1.0, help="KL weight (default 1)")
    p.add_argument("--max-patches", type=int, default=None, help="cap on training patches")
    p.add_argument("--val-fraction", type=float, default=0.1, help="share of images held out (default 0.1)")
    p.add_argument("--mixed-data", nargs="+", metavar="COCO",
                   help="object images for the mixed-set percentile threshold (threshold 'percentile')")
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's choice)")
    p.add_argument("--seed", type=int, default=0, help="seed of the split, patch order and weights (0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..outputs import RunLock, check_output_file

    inputs = list(args.data) + list(args.mixed_data or [])
    for name, paths in (("--data", args.data), ("--mixed-data", args.mixed_data or [])):
        for path in paths:
            if not Path(path).is_file():
                raise FileNotFoundError(f"{name}: no such file {path!r}")
    out = check_output_file(args.out, "--out", inputs=inputs)
    if args.max_minutes is not None and not (0 < args.max_minutes < float("inf")):
        raise ValueError(f"--max-minutes: expected a positive number of minutes, got {args.max_minutes!r}")
    if not 0.0 <= args.val_fraction < 1.0:
        raise ValueError(f"--val-fraction: expected a share in [0, 1), got {args.val_fraction!r}")
    with RunLock(out.parent, name=f".{out.name}.lock", option="--out"):
        return _train(args)


def _train(args: argparse.Namespace) -> int:
    from ..vae.train import TrainConfig, train_vae

    cfg = TrainConfig(data=args.data, out=args.out, image_dir=args.images, preset=args.preset, epochs=args.epochs,
                      max_minutes=args.max_minutes, batch_size=args.batch_size, lr=args.lr, beta=args.beta,
                      max_patches=args.max_patches, val_fraction=args.val_fraction, mixed_data=args.mixed_data,
                      threads=args.threads, seed=args.seed, progress=False if args.no_progress else None)
    meta = train_vae(cfg)
    summary = {k: meta[k] for k in ("out", "train_patches", "val_patches", "epochs", "steps", "stopped",
                                    "total_minutes") if k in meta}
    summary["min_score"] = meta["calibration"]["min_score"]
    print(json.dumps(summary, indent=2))
    return 0
