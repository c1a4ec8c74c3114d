"""Tiled training sets (the thesis trains on 2 x 2 tiles) and deterministic train/val/test splits.

:func:`tile_coco_dataset` cuts every image of a COCO dataset into an R x C grid or fixed-size crops
(:func:`maritime_sod.tiling.grid.tile_grid`), keeps the boxes that keep at least ``min_visibility`` of
their area in a tile (clipped to it), keeps every tile with an object and a seeded share of the empty
ones, and writes the tile images plus a COCO file. Each tile's image entry keeps its parent's keys
(``meta``, ``source``, ...) and adds ``parent_id``, ``parent_file_name``, ``parent_width``,
``parent_height``, ``window`` [x1, y1, x2, y2] and ``offset`` [x, y] in the parent; each annotation has
``parent_annotation_id``. :func:`split_dataset` splits by image, keeping the tiles of one parent together.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor

from maritime_sod.data.coco import CocoDetection, load_coco, write_coco
from maritime_sod.data.image import save_image
from maritime_sod.tiling.boxes import box_area, xyxy_to_xywh
from maritime_sod.tiling.grid import tile_grid
from maritime_sod.utils.progress import progress
from maritime_sod.validation import check_fraction

__all__ = ["grid_windows", "tile_windows", "crop_boxes", "tile_coco_dataset", "split_dataset", "SPLIT_NAMES"]

PathLike = Union[str, os.PathLike]
SizeArg = Union[int, Tuple[int, int]]

#: Split names for 2 or 3 fractions.
SPLIT_NAMES: Tuple[str, ...] = ("train", "val", "test")


def _positive_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


def grid_windows(height: int, width: int, grid: Tuple[int, int] = (2, 2)) -> Tensor:
    """Windows of an R x C grid covering the image without overlap.

    Args:
        height, width: image size in pixels.
        grid: ``(rows, cols)``; cell edges at ``floor(i * H / rows)`` and ``floor(j * W / cols)``.

    Returns:
        LongTensor[rows * cols, 4]: x1, y1, x2, y2, row-major.
    """
    if not (isinstance(grid, (tuple, list)) and len(grid) == 2 and all(_positive_int(g) for g in grid)):
        raise ValueError(f"grid: expected (rows, cols) of positive ints, got {grid!r}")
    rows, cols = int(grid[0]), int(grid[1])
    if not (_positive_int(height) and _positive_int(width)):
        raise ValueError(f"height, width: expected positive ints, got {height!r}, {width!r}")
    if rows > height or cols > width:
        raise ValueError(f"grid: expected at most {height} rows and {width} cols for a {width}x{height} image, "
                         f"got {rows}x{cols}")
    ys = torch.div(torch.arange(rows + 1) * height, rows, rounding_mode="floor")
    xs = torch.div(torch.arange(cols + 1) * width, cols, rounding_mode="floor")
    y1, x1 = torch.meshgrid(ys[:-1], xs[:-1], indexing="ij")
    y2, x2 = torch.meshgrid(ys[1:], xs[1:], indexing="ij")
    return torch.stack((x1.reshape(-1), y1.reshape(-1), x2.reshape(-1), y2.reshape(-1)), dim=1)


def tile_windows(height: int, width: int, grid: Optional[Tuple[int, int]] = None,
                 crop_size: Optional[SizeArg] = None, overlap: Union[float, int] = 0.2) -> Tensor:
    """Tile windows of one image: an R x C ``grid`` (default 2 x 2) or fixed ``crop_size`` tiles.

    Fixed-size windows come from :func:`maritime_sod.tiling.grid.tile_grid` (``overlap`` ratio or
    pixels) and are clipped to the image, so an image smaller than a crop gives one smaller tile.

    Returns:
        LongTensor[T, 4]: x1, y1, x2, y2 inside the image, row-major.
    """
    if grid is not None and crop_size is not None:
        raise ValueError(f"grid, crop_size: expected one of them, got grid={grid!r} and crop_size={crop_size!r}")
    if crop_size is None:
        return grid_windows(height, width, (2, 2) if grid is None else grid)
    windows = tile_grid(height, width, crop_size, overlap)
    limit = torch.tensor([width, height, width, height], dtype=windows.dtype)
    return torch.minimum(windows, limit)


def crop_boxes(boxes: Tensor, windows: Tensor, min_visibility: float = 0.3) -> Tuple[Tensor, Tensor, Tensor]:
    """Boxes as seen from each window.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 in image pixels.
        windows (Tensor[T, 4]): x1, y1, x2, y2 of the tiles in the same image.
        min_visibility: keep a box in a tile when the part inside keeps at least this fraction of the
            box's area (and is not empty).

    Returns:
        local (Tensor[T, N, 4]): the boxes clipped to each window, in tile coordinates;
        keep (BoolTensor[T, N]): which of them to keep;
        visibility (Tensor[T, N]): fraction of each box's area inside each window (0 for empty boxes).
    """
    if not (isinstance(min_visibility, (int, float)) and 0.0 <= min_visibility <= 1.0):
        raise ValueError(f"min_visibility: expected a float in [0, 1], got {min_visibility!r}")
    boxes = boxes.to(torch.float64)
    win = windows.to(device=boxes.device, dtype=torch.float64)[:, None, :]  # [T, 1, 4]
    lt = torch.maximum(boxes[None, :, :2], win[..., :2])
    rb = torch.minimum(boxes[None, :, 2:], win[..., 2:])
    wh = (rb - lt).clamp(min=0)
    inter = wh[..., 0] * wh[..., 1]  # [T, N]
    area = box_area(boxes)[None, :]
    visibility = torch.where(area > 0, inter / area.clamp(min=1e-12), torch.zeros_like(inter))
    keep = (inter > 0) & (visibility >= min_visibility)
    rb = torch.maximum(rb, lt)
    local = torch.cat((lt, rb), dim=-1) - win[..., :2].repeat(1, 1, 2)
    return local, keep, visibility


def tile_coco_dataset(
    ann_file: PathLike,
    image_dir: Optional[PathLike],
    out_dir: PathLike,
    grid: Optional[Tuple[int, int]] = None,
    crop_size: Optional[SizeArg] = None,
    overlap: Union[float, int] = 0.2,
    min_visibility: float = 0.3,
    empty_fraction: float = 0.0,
    seed: int = 0,
    image_ext: Optional[str] = None,
    show_progress: bool = False,
    scale_policy: Any = None,
    empty_share: Optional[float] = None,
) -> Path:
    """Write a tiled copy of a COCO dataset: ``out_dir/images/...`` and ``out_dir/annotations.json``.

    Args:
        ann_file: COCO JSON (validated; boxes outside their image are clipped with an
            :class:`~maritime_sod.data.coco.AnnotationWarning`, as in :class:`CocoDetection`).
        image_dir: folder of the images (None: the :class:`CocoDetection` default).
        out_dir: output folder.
        grid: ``(rows, cols)``; default (2, 2) when ``crop_size`` is not given.
        crop_size: fixed tile size (int or (h, w)) instead of a grid, with ``overlap`` (ratio or pixels).
        min_visibility: drop a box from a tile when less than this fraction of its area is inside.
        empty_fraction: share of the empty tiles (no box of a category > 0 kept) to keep, chosen at
            random with ``seed`` over the whole dataset; 0 keeps only tiles with objects.
        image_ext: tile file extension (e.g. ".png"); default the parent's. Tiles are 8-bit RGB.
        show_progress: progress bar on stderr.
        scale_policy: a scale policy (name of maritime_sod.tiling.scaling's registry, e.g. "dss_v2", or a
            ScalePolicy), or a list of them: every image is resized to `policy.target_size(H, W, altitude,
            camera)` (altitude from its meta, camera from its `source` or size), boxes scaled with it, then tiled:
            tiles at the scale the altitude-aware inference feeds the detector (scale-matched training). A list
            tiles every image once per policy (e.g. ["none", "dss_v2"]: native and DSS tiles in one set; tiles of
            the k-th policy but the first are named `<stem>_s<k>_x.._y..`). None: native size only. Tiles of a
            resized image record `scale` [sy, sx] (scaled / original); their `window`/`offset` are in the scaled
            frame's pixels.
        empty_share: instead of `empty_fraction`, keep empty tiles up to this share of all kept tiles (e.g. 0.2:
            at most 20 % empty tiles, as in the thesis), **hard negatives first**: empty tiles that show one of
            the parent's `distractors` (the synthetic renderer records them) are drawn before plain sea.

    Returns:
        Path of the written ``annotations.json``; its ``info["tiling"]`` holds the settings and counts
        (``parent_images``, ``tiles``, ``tiles_with_objects``, ``empty_tiles``, ``empty_tiles_kept``,
        ``boxes_in``, ``boxes_out``, ``fragments_dropped`` (box parts below ``min_visibility``), and the
        reader's ``clipped`` / ``dropped_zero_area`` counts).
    """
    min_visibility = check_fraction("min_visibility", min_visibility)
    empty_fraction = check_fraction("empty_fraction", empty_fraction)
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ValueError(f"seed: expected an int, got {seed!r}")
    if image_ext is not None and not (isinstance(image_ext, str) and image_ext.startswith(".")):
        raise ValueError(f"image_ext: expected an extension such as '.png', got {image_ext!r}")
    if grid is not None and crop_size is not None:
        raise ValueError(f"grid, crop_size: expected one of them, got grid={grid!r} and crop_size={crop_size!r}")
    if empty_share is not None:
        empty_share = check_fraction("empty_share", empty_share)
        if empty_share >= 1.0:
            raise ValueError(f"empty_share: expected a share in [0, 1), got {empty_share!r}")
    from maritime_sod.tiling.scaling import ScalePolicy, dss_policy

    raw_policies = [None] if scale_policy is None else (
        list(scale_policy) if isinstance(scale_policy, (list, tuple)) else [scale_policy])
    policies: List[Optional[ScalePolicy]] = []
    for pol in raw_policies:
        pol = dss_policy(pol) if isinstance(pol, str) else pol
        if pol is not None and not isinstance(pol, ScalePolicy):
            raise ValueError(f"scale_policy: expected policy names or ScalePolicy objects, got {scale_policy!r}")
        policies.append(pol)
    if not policies:
        raise ValueError("scale_policy: expected at least one policy, got an empty list")
    ds = CocoDetection(ann_file, image_dir=image_dir, load_images=True, include_ignored=True)
    out_dir = Path(out_dir)

    def scaled_size(i: int, policy: Optional[ScalePolicy]) -> Tuple[int, int]:
        meta = ds.get_meta(i)
        if policy is None:
            return meta["height"], meta["width"]
        return policy.target_size(meta["height"], meta["width"], meta["altitude_m"], meta["camera"])

    # Plan every tile first (no pixels needed), so the empty tiles can be drawn over the whole set.
    plans: List[Tuple[int, Tensor, Tensor, Tensor, Tensor]] = []  # (image index, windows, local, keep, has_obj)
    counts = dict(parent_images=len(ds), tiles=0, tiles_with_objects=0, empty_tiles=0, empty_tiles_kept=0,
                  boxes_in=ds.stats["boxes"], boxes_out=0, fragments_dropped=0)
    empty_refs: List[Tuple[int, int]] = []
    hard_refs: set = set()
    sizes: List[Tuple[int, int]] = []
    suffixes: List[str] = []
    for i, pk in ((i, pk) for i in range(len(ds)) for pk in range(len(policies))):
        meta, target = ds.get_meta(i), ds.get_target(i)
        h, w = scaled_size(i, policies[pk])
        if pk and (h, w) == sizes[-1]:
            continue  # this policy leaves the image as the previous one did: no duplicate tiles
        sizes.append((h, w))
        suffixes.append(f"_s{pk}" if pk else "")
        factors = target["boxes"].new_tensor([w / meta["width"], h / meta["height"]] * 2)
        windows = tile_windows(h, w, grid, crop_size, overlap)
        local, keep, visibility = crop_boxes(target["boxes"] * factors, windows, min_visibility)
        has_obj = (keep & (target["labels"] != 0)[None, :]).any(dim=1)
        counts["fragments_dropped"] += int(((visibility > 0) & ~keep).sum())
        plans.append((i, windows, local, keep, has_obj))
        counts["tiles"] += windows.shape[0]
        counts["tiles_with_objects"] += int(has_obj.sum())
        empty = (~has_obj).nonzero().flatten()
        empty_refs.extend((len(plans) - 1, int(t)) for t in empty)
        distractors = ds.image_entry(i).get("distractors") or []
        if distractors and empty.numel():
            d = torch.tensor([x["bbox"] for x in distractors], dtype=torch.float32).reshape(-1, 4)
            d = torch.cat([d[:, :2], d[:, :2] + d[:, 2:]], dim=1) * factors.float()
            _, shown, _ = crop_boxes(d, windows[empty], 0.5)
            hard_refs.update((len(plans) - 1, int(t)) for t in empty[shown.any(dim=1)])
    counts["empty_tiles"] = len(empty_refs)
    counts["hard_negative_tiles"] = len(hard_refs)
    g = torch.Generator().manual_seed(seed)
    order = [empty_refs[j] for j in torch.randperm(len(empty_refs), generator=g).tolist()]
    if empty_share is None:
        n_keep = int(round(empty_fraction * len(empty_refs)))
    else:  # hard negatives first, then plain sea, up to empty_share of the kept tiles
        n_keep = min(len(empty_refs), int(empty_share / (1.0 - empty_share) * counts["tiles_with_objects"]))
        order = [r for r in order if r in hard_refs] + [r for r in order if r not in hard_refs]
    chosen = set(order[:n_keep])
    counts["empty_tiles_kept"] = len(chosen)
    counts["hard_negative_tiles_kept"] = len(chosen & hard_refs)

    images: List[Dict[str, Any]] = []
    annotations: List[Dict[str, Any]] = []
    planned = progress(plans, desc="tiling", force=True) if show_progress else plans
    loaded: Tuple[int, Any] = (-1, None)
    for p, (i, windows, local, keep, has_obj) in enumerate(planned):
        selected = [t for t in range(windows.shape[0]) if bool(has_obj[t]) or (p, t) in chosen]
        if not selected:
            continue
        if loaded[0] != i:
            loaded = (i, ds[i])
        pixels, target, _ = loaded[1]
        parent = ds.image_entry(i)
        scale = None
        if tuple(pixels.shape[-2:]) != sizes[p]:
            from maritime_sod.tiling.scaling import resize_image

            pixels, scale = resize_image(pixels, sizes[p])
        ann_ids = ds.annotation_ids(i)
        name = Path(parent["file_name"])
        ext = image_ext or name.suffix or ".png"
        for t in selected:
            x1, y1, x2, y2 = (int(v) for v in windows[t].tolist())
            file_name = f"{name.with_suffix('').as_posix()}{suffixes[p]}_x{x1}_y{y1}{ext}"
            save_image(out_dir / "images" / file_name, pixels[:, y1:y2, x1:x2])
            entry = {k: v for k, v in parent.items() if k not in ("id", "file_name", "width", "height")}
            entry.update(id=len(images) + 1, file_name=file_name, width=x2 - x1, height=y2 - y1,
                         parent_id=parent["id"], parent_file_name=parent["file_name"],
                         parent_width=int(parent.get("parent_width", parent["width"])),
                         parent_height=int(parent.get("parent_height", parent["height"])),
                         window=[x1, y1, x2, y2], offset=[x1, y1])
            if scale is not None:
                entry["scale"] = [float(v) for v in scale.tolist()]
            entry.pop("distractors", None)
            images.append(entry)
            k = keep[t].nonzero().flatten()
            xywh = xyxy_to_xywh(local[t, k]).tolist()
            for bbox, label, crowd, ann_id in zip(xywh, target["labels"][k].tolist(), target["iscrowd"][k].tolist(),
                                                 ann_ids[k].tolist()):
                annotations.append({"id": len(annotations) + 1, "image_id": entry["id"], "category_id": label,
                                    "bbox": bbox, "area": bbox[2] * bbox[3], "iscrowd": crowd,
                                    "parent_annotation_id": ann_id})
    counts["boxes_out"] = len(annotations)
    settings = dict(grid=list(grid or (2, 2)) if crop_size is None else None,
                    crop_size=crop_size if crop_size is None or isinstance(crop_size, int) else list(crop_size),
                    overlap=overlap if crop_size is not None else 0, min_visibility=min_visibility,
                    empty_fraction=empty_fraction, empty_share=empty_share, seed=seed,
                    scale_policy=None if scale_policy is None else [str(x) for x in raw_policies])
    info = dict(ds.coco.get("info") or {})
    info["tiling"] = {**settings, **counts, "clipped": ds.stats["clipped"],
                      "dropped_zero_area": ds.stats["dropped_zero_area"], "source": str(ann_file)}
    return write_coco(out_dir / "annotations.json", images, annotations, ds.coco.get("categories"), info)


def _split_counts(n: int, fractions: Sequence[float]) -> List[int]:
    """Largest-remainder rounding of ``n * fractions`` (sums to n; ties go to the earlier split)."""
    raw = [n * f for f in fractions]
    counts = [math.floor(r) for r in raw]
    order = sorted(range(len(raw)), key=lambda i: (-(raw[i] - counts[i]), i))
    for i in order[: n - sum(counts)]:
        counts[i] += 1
    return counts


def split_dataset(
    ann_file: PathLike,
    out_dir: PathLike,
    fractions: Sequence[float] = (0.7, 0.2, 0.1),
    seed: int = 0,
    names: Optional[Sequence[str]] = None,
) -> Dict[str, Path]:
    """Deterministic split of a COCO file by image into ``out_dir/<name>.json`` (same image folder).

    Images are grouped by ``parent_id`` when they have one (tiles of one frame stay together),
    groups are shuffled with ``seed`` and cut by ``fractions`` (largest-remainder rounding). Each
    split keeps the file order of its images, their annotations, the categories and the ``info``.

    Args:
        fractions: 2 or 3 non-negative numbers summing to 1 (train, val[, test]).
        names: split names; default ``("train", "val", "test")[:len(fractions)]``.

    Returns:
        dict split name -> written path.
    """
    try:
        fractions = [float(f) for f in fractions]
    except (TypeError, ValueError):
        raise ValueError(f"fractions: expected 2 or 3 numbers summing to 1, got {fractions!r}") from None
    if not 2 <= len(fractions) <= 3 or any(not 0 <= f <= 1 for f in fractions) or abs(sum(fractions) - 1) > 1e-6:
        raise ValueError(f"fractions: expected 2 or 3 numbers in [0, 1] summing to 1, got {fractions}")
    names = list(SPLIT_NAMES[: len(fractions)] if names is None else names)
    if len(names) != len(fractions) or len(set(names)) != len(names):
        raise ValueError(f"names: expected {len(fractions)} distinct names, got {names}")
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ValueError(f"seed: expected an int, got {seed!r}")
    data = load_coco(ann_file)
    groups: Dict[Any, List[int]] = {}
    for image in data["images"]:
        groups.setdefault(image.get("parent_id", ("image", image["id"])), []).append(image["id"])
    keys = list(groups)
    perm = torch.randperm(len(keys), generator=torch.Generator().manual_seed(seed)).tolist()
    split_of: Dict[int, str] = {}
    start = 0
    for name, count in zip(names, _split_counts(len(keys), fractions)):
        for j in perm[start:start + count]:
            for image_id in groups[keys[j]]:
                split_of[image_id] = name
        start += count
    out_dir = Path(out_dir)
    paths = {}
    for name, fraction in zip(names, fractions):
        images = [im for im in data["images"] if split_of[im["id"]] == name]
        ids = {im["id"] for im in images}
        anns = [a for a in data.get("annotations", []) if a["image_id"] in ids]
        info = dict(data.get("info") or {})
        info["split"] = {"name": name, "fraction": fraction, "seed": seed, "source": str(ann_file)}
        paths[name] = write_coco(out_dir / f"{name}.json", images, anns, data.get("categories"), info)
    return paths
