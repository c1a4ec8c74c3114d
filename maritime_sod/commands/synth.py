"""`maritime-sod synth`: render a synthetic dataset of UAV sea images (JPEG + SeaDronesSee-style COCO JSON).

Examples:

    maritime-sod synth --out data/synth_test                      # the benchmark set (recipe default, 40 images)
    maritime-sod synth --out data/synth_train --recipe train --workers 2
    maritime-sod synth --out /tmp/q --recipe quick --contact-sheet /tmp/q/sheet.png
    maritime-sod synth --out data/flights_8 --seed 8 --num-images 0 --flights 10   # frames of 10 flights only

Writes `OUT/images/*.jpg` and `OUT/annotations.json`; recipes: default, train, quick, background.
`--flights N` also renders the first N training flights of `--seed` (sweeps, descents and a hover in the M210
cameras, MP4-compressed, as `train-detector --synthetic-flights` adds them) under `OUT/flights/` and adds every
`--flight-every`-th decoded frame to the set; `--num-images 0` then gives the flight frames alone.

Safety: two runs cannot write into one `--out` at once (lock file); an `--out` that already holds a dataset
(`annotations.json`) needs `--overwrite`, which removes the old annotation file first, so an interrupted run
never leaves new images next to old labels (`annotations.json` is written last, atomically).
`--contact-sheet` must name an image file (`.png`, `.jpg`, ...) and is checked before rendering.
"""
from __future__ import annotations

import argparse
import json
import time

__all__ = ["register", "run"]


def register(subparsers) -> argparse.ArgumentParser:
    from ..registry import names

    p = subparsers.add_parser("synth", help="render a synthetic maritime dataset (images + COCO JSON)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--recipe", default="default", choices=names("recipe"),
                   help="dataset recipe (default: default, the benchmark set)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--num-images", type=int, default=None, metavar="N", help="number of images (default: recipe's)")
    p.add_argument("--workers", type=int, default=1, help="rendering processes (default 1)")
    p.add_argument("--flights", type=int, default=0, metavar="N",
                   help="also add the frames of the first N training flights of --seed (default 0; rendered "
                        "one after the other in this process, --workers renders the stills)")
    p.add_argument("--flight-every", type=int, default=1, metavar="K",
                   help="with --flights: every K-th frame of each flight (default 1: all)")
    p.add_argument("--contact-sheet", metavar="PNG", default=None, help="also write a contact sheet PNG")
    p.add_argument("--overwrite", action="store_true", help="replace a dataset already in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..data.synthetic import generate_dataset, make_contact_sheet
    from ..outputs import OutputDir, OutputError
    from ._common import image_file_option

    sheet = image_file_option(args.contact_sheet, "--contact-sheet")  # checked before hours of rendering
    if args.flights < 0:
        raise ValueError(f"--flights: expected a non-negative int, got {args.flights}")
    if args.flight_every < 1:
        raise ValueError(f"--flight-every: expected a positive int, got {args.flight_every}")
    if args.num_images is not None and (args.num_images < 0 or (args.num_images == 0 and not args.flights)):
        raise ValueError(f"--num-images: expected a positive int (0 only with --flights), got {args.num_images}")
    out_path = Path(args.out)
    if (out_path / "annotations.json").is_file() and not args.overwrite:
        raise OutputError(f"--out {args.out!r}: already holds a dataset (annotations.json); choose another folder "
                          "or pass --overwrite to replace it")
    t0 = time.perf_counter()
    with OutputDir(out_path) as out:
        if (out.path / "annotations.json").is_file():  # --overwrite: the old labels go before new images come
            (out.path / "annotations.json").unlink()
        ann = generate_dataset(out.path, recipe=args.recipe, seed=args.seed, num_images=args.num_images,
                               workers=args.workers, show_progress=not args.no_progress, flights=args.flights,
                               flight_every=args.flight_every)
        data = json.loads(ann.read_text())
        dt = time.perf_counter() - t0
        print(f"wrote {len(data['images'])} images, {len(data['annotations'])} objects to {ann.parent} "
              f"in {dt:.1f} s ({dt / max(1, len(data['images'])):.2f} s/image)")
        if sheet is not None:
            png = make_contact_sheet(ann, ann.parent / "images", sheet)
            print(f"contact sheet: {png}")
    return 0
