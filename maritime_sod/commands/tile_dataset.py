"""`maritime-sod tile-dataset`: a tiled COCO training set (2 x 2 grid as the thesis, or fixed crops), with an
optional deterministic train/val/test split.

Examples:

    maritime-sod tile-dataset train.json --images images/ --out tiles/
    maritime-sod tile-dataset train.json --images images/ --out tiles/ --crop 640 --overlap 0.2 --empty-fraction 0.1
    maritime-sod tile-dataset all.json --images images/ --out tiles/ --split 0.7,0.2,0.1

Writes `OUT/images/...` and `OUT/annotations.json` (and `OUT/train.json`, `OUT/val.json`,
`OUT/test.json` with `--split`; tiles of one image stay in one split), and `OUT/run.json`. See
`maritime_sod.data.tiled`.

Safety: `--out` may not be the folder of ANN, and `OUT/images` not the source image folder (unless
`--overwrite`); an `--out` that already holds a tiled set (`annotations.json`) needs `--overwrite`, which
first removes the old annotation files, so an interrupted run never leaves new tiles next to old labels (the
annotation files are written last, atomically). Source images that are missing, empty or truncated are
reported and skipped (exit status 1; `--strict`: stop).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import List, Tuple, Union

from ._common import finite_float

__all__ = ["register", "run", "parse_pair"]


def parse_pair(text: str, name: str) -> Union[int, Tuple[int, int]]:
    """`"640"` -> 640, `"2x3"` -> (2, 3) (first number: rows / height)."""
    try:
        parts = [int(p) for p in text.lower().split("x")]
    except ValueError:
        parts = []
    if len(parts) not in (1, 2) or any(p <= 0 for p in parts):
        raise ValueError(f"{name}: expected N or AxB with positive ints, got {text!r}")
    return parts[0] if len(parts) == 1 else (parts[0], parts[1])


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("tile-dataset", help="cut a COCO dataset into tiles (and split it)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("ann", metavar="ANN.json", help="COCO annotation file")
    p.add_argument("--images", metavar="DIR", default=None, help="image folder (default: next to ANN)")
    p.add_argument("--out", metavar="DIR", required=True, help="output folder")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--grid", metavar="RxC", default=None, help="grid of R rows x C cols (default 2x2)")
    mode.add_argument("--crop", metavar="N|HxW", default=None, help="fixed tile size instead of a grid")
    p.add_argument("--overlap", type=finite_float, default=0.2, help="overlap ratio of --crop tiles (default 0.2)")
    p.add_argument("--min-visibility", type=finite_float, default=0.3,
                   help="drop a box from a tile keeping less than this share of its area (default 0.3)")
    p.add_argument("--empty-fraction", type=finite_float, default=0.0,
                   help="share of the empty tiles to keep, drawn with --seed (default 0)")
    p.add_argument("--seed", type=int, default=0, help="seed of the empty-tile sample and the split (0)")
    p.add_argument("--ext", default=None, help="tile image extension, e.g. .png (default: the source's)")
    p.add_argument("--split", metavar="F,F[,F]", default=None,
                   help="also split the tiles into train/val[/test], e.g. 0.7,0.2,0.1")
    p.add_argument("--strict", action="store_true",
                   help="stop at the first source image that is missing or damaged (default: skip it, exit status 1)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a tiled set already in --out, or allow --out to be a folder holding the inputs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    import sys

    from maritime_sod.data.coco import CocoDetection, load_coco
    from maritime_sod.data.image import check_image_file
    from maritime_sod.data.tiled import split_dataset, tile_coco_dataset
    from maritime_sod.outputs import OutputDir, OutputError, same_file, atomic_write_json
    from maritime_sod.tiling.grid import TileLimitError

    from ._common import BatchRun, one_line, tile_limit_message

    grid = None
    if args.grid is not None:
        grid = parse_pair(args.grid, "--grid")
        grid = (grid, grid) if isinstance(grid, int) else grid
    crop = parse_pair(args.crop, "--crop") if args.crop is not None else None
    if crop is not None and not 0.0 <= args.overlap < 1.0:
        raise ValueError(f"--overlap: expected a ratio in [0, 1), got {args.overlap!r}")
    fractions: List[float] = []
    if args.split:
        try:
            fractions = [float(f) for f in args.split.split(",")]
        except ValueError:
            raise ValueError(f"--split: expected comma-separated fractions such as 0.7,0.2,0.1, got {args.split!r}") \
                from None
    ann = Path(args.ann)
    if not ann.is_file():
        raise FileNotFoundError(f"ANN.json: no such file {args.ann!r}")
    if args.images is not None and not Path(args.images).is_dir():
        raise FileNotFoundError(f"--images: no such folder {args.images!r}")
    ds = CocoDetection(ann, image_dir=args.images, load_images=False, include_ignored=True)
    image_dir = Path(ds.image_dir)
    sources = [ds.image_path(i) for i in range(len(ds))]
    out_path = Path(args.out)
    if not args.overwrite and (out_path / "images").is_dir() and same_file(out_path / "images", image_dir):
        raise OutputError(f"--out {args.out!r}: its images folder is the source image folder {str(image_dir)!r}; "
                          "tiles would be mixed into the source images (choose another folder)")
    old = [n for n in ("annotations.json", "train.json", "val.json", "test.json") if (out_path / n).is_file()]
    if "annotations.json" in old and not args.overwrite:
        raise OutputError(f"--out {args.out!r}: already holds a tiled set (annotations.json); choose another folder "
                          "or pass --overwrite to replace it")
    for name in old:
        if same_file(out_path / name, ann):
            raise OutputError(f"--out {args.out!r}: writing there would replace ANN itself ({str(ann)!r}), even with "
                              "--overwrite; choose another folder")
    with OutputDir(out_path, inputs=[ann] + sources, input_dirs=[ann.parent, image_dir],
                   allow_inputs=args.overwrite) as out:
        for name in old:  # --overwrite: old labels go first, so new tiles never sit next to them
            out.target(name).unlink()
        batch = BatchRun("tile-dataset", strict=args.strict)
        bad = {i for i, src in enumerate(sources) if batch.read(src, lambda: check_image_file(src)) is None}
        source = ann
        if bad:
            data = load_coco(ann)
            drop = {ds.image_ids[i] for i in bad}
            source = {**data, "images": [im for im in data["images"] if im["id"] not in drop],
                      "annotations": [a for a in data["annotations"] if a["image_id"] not in drop]}
        try:
            path = tile_coco_dataset(source, str(image_dir), out.path, grid=grid, crop_size=crop, overlap=args.overlap,
                                     min_visibility=args.min_visibility, empty_fraction=args.empty_fraction,
                                     seed=args.seed, image_ext=args.ext,
                                     show_progress=not args.no_progress and sys.stderr.isatty())
        except TileLimitError as exc:
            raise ValueError(tile_limit_message(exc, "--crop", args.crop, "--overlap", args.overlap)) from None
        except BaseException as exc:
            batch.failed = None if isinstance(exc, KeyboardInterrupt) else one_line(exc)
            batch.interrupted = isinstance(exc, KeyboardInterrupt)
            out.write_json("run.json", batch.record(len(sources)), indent=1)
            raise
        with open(path, "r", encoding="utf-8") as fh:
            written = json.load(fh)
        stats = written["info"]["tiling"]
        if bad:  # record the real source and what was left out
            stats["source"] = str(ann)
            stats["skipped_images"] = [s["file"] for s in batch.skipped]
            atomic_write_json(path, written, separators=(",", ":"))
        batch.done = len(sources) - len(bad)
        print(f"wrote {path}: {stats['tiles_with_objects'] + stats['empty_tiles_kept']} tiles "
              f"({stats['tiles_with_objects']} with objects, {stats['empty_tiles_kept']} of {stats['empty_tiles']} "
              f"empty) from {stats['parent_images']} images; boxes {stats['boxes_in']} -> {stats['boxes_out']} "
              f"({stats['fragments_dropped']} fragments below min-visibility dropped)")
        if fractions:
            for name, split_path in split_dataset(path, out.path, fractions, seed=args.seed).items():
                print(f"wrote {split_path}")
        out.write_json("run.json", batch.record(len(sources)), indent=1)
    batch.report(len(sources), out_path)
    return batch.exit_code()
