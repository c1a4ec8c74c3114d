"""The synthetic training sets of the shipped detector: render, split, tile (once, reused afterwards).

`prepare_synthetic_data(root)` is what `maritime-sod train-detector --synthetic DIR` runs before training; it
composes `maritime_sod.data.synthetic.generate_dataset`, `maritime_sod.data.tiled.split_dataset` and
`maritime_sod.data.tiled.tile_coco_dataset`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional, Sequence, Union

from ...validation import check_int, check_positive_int

__all__ = ["prepare_synthetic_data"]

PathLike = Union[str, Path]


def _log(msg: str) -> None:
    from ...trainer import log_line

    log_line(msg)


def prepare_synthetic_data(root: PathLike, seed: int = 0, num_train: Optional[int] = None,
                           num_test: Optional[int] = None, tile_size: int = 640, val_fraction: float = 0.1,
                           empty_fraction: float = 0.15, workers: int = 2, test_seed: int = 2023,
                           show_progress: bool = True, scales: Sequence[str] = ("none",),
                           empty_share: Optional[float] = None, flights: int = 0,
                           flight_every: int = 1) -> Dict[str, Path]:
    """Generate (once) the synthetic sets used for the shipped weights under `root`.

    * `root/train_full`: `maritime_sod.data.synthetic.generate_dataset` recipe `"train"` (`seed`,
      `num_train` images, default the recipe's 400);
    * `root/splits/{train,val}.json`: a split by image (`val_fraction` held out,
      `maritime_sod.data.tiled.split_dataset`);
    * `root/tiles_{train,val}`: `tile_size` crops, 20 % overlap, of every frame at each scale of `scales`
      (scale policy names: `"none"` native, `"dss_v2"` the size altitude-aware inference gives the frame:
      scale-matched training), tiles with objects plus `empty_fraction` of the empty ones, or with
      `empty_share` empty tiles up to that share of the set, hard negatives (tiles showing a distractor)
      first (`maritime_sod.data.tiled.tile_coco_dataset`);
    * `root/test`: recipe `"default"` with `test_seed` (full frames, for sliced evaluation; 2023 is the
      project's benchmark test set, as in `benchmarks/fps_vs_map.py`);
    * with `flights` > 0, frames of synthetic flights in the training split only (the validation split stays
      stills): the first `flights` of `flight_frames.training_flights(flights, seed)` are written under
      `root/flights/<name>/` (`write_flight`), every `flight_every`-th frame of each decoded into
      `root/train_full/images/<name>_<frame>.jpg` (`flight_frames.flight_frames_coco`), the training split plus
      these frames (`data.coco.merge_coco`) written as
      `root/splits/train_flights<flights>_every<flight_every>.json` and tiled into
      `root/tiles_train_flights<flights>_every<flight_every>` (so a set prepared without flights is never reused
      for one with them, nor the reverse).

    Existing outputs are reused (each step writes its `annotations.json` last). Returns paths `train`,
    `val` (tiled), `val_full`, `test`.
    """
    from ..tiled import split_dataset, tile_coco_dataset
    from .dataset import generate_dataset

    flights = check_int("flights", flights, minimum=0, what="a non-negative int")
    flight_every = check_positive_int("flight_every", flight_every)
    root = Path(root)
    full = root / "train_full" / "annotations.json"
    if not full.is_file():
        _log(f"generating the synthetic 'train' recipe under {full.parent}")
        generate_dataset(full.parent, recipe="train", seed=seed, num_images=num_train, workers=workers,
                         show_progress=show_progress)
    split_dir = root / "splits"
    if not (split_dir / "train.json").is_file() or not (split_dir / "val.json").is_file():
        split_dataset(full, split_dir, fractions=(1.0 - val_fraction, val_fraction), seed=seed)
    out: Dict[str, Path] = {"val_full": split_dir / "val.json"}
    splits = {"train": split_dir / "train.json", "val": split_dir / "val.json"}
    tile_dirs = {"train": root / "tiles_train", "val": root / "tiles_val"}
    if flights:
        tag = f"flights{flights}_every{flight_every}"
        splits["train"] = _with_flights(root, splits["train"], full.parent / "images", flights, flight_every, seed,
                                        split_dir / f"train_{tag}.json", show_progress)
        tile_dirs["train"] = root / f"tiles_train_{tag}"
    for name in ("train", "val"):
        tiles = tile_dirs[name] / "annotations.json"
        if not tiles.is_file():
            _log(f"tiling the {name} split into {tile_size} px crops under {tiles.parent}")
            tile_coco_dataset(splits[name], full.parent / "images", tiles.parent,
                              crop_size=tile_size, overlap=0.2, empty_fraction=empty_fraction, seed=seed,
                              show_progress=show_progress, scale_policy=list(scales), empty_share=empty_share)
        out[name] = tiles
    test = root / "test" / "annotations.json"
    if not test.is_file():
        _log(f"generating the synthetic 'default' recipe (test) under {test.parent}")
        generate_dataset(test.parent, recipe="default", seed=test_seed, num_images=num_test, workers=workers,
                         show_progress=show_progress)
    out["test"] = test
    return out


def _with_flights(root: Path, train_split: Path, image_dir: Path, flights: int, every: int, seed: int,
                  out_json: Path, show_progress: bool) -> Path:
    """The training split plus the frames of `flights` training flights (see `prepare_synthetic_data`)."""
    from ..coco import load_coco, merge_coco, write_coco
    from .flight_frames import training_flight_frames

    if out_json.is_file():
        return out_json
    parts = training_flight_frames(flights, seed, root / "flights", image_dir, every=every,
                                   show_progress=show_progress, log=_log)
    merged = merge_coco(load_coco(train_split), parts)
    n_frames = sum(len(p["images"]) for p in parts)
    _log(f"training split: {len(merged['images']) - n_frames} stills + {n_frames} flight frames -> {out_json}")
    return write_coco(out_json, merged["images"], merged["annotations"], merged.get("categories"),
                      merged.get("info"))
