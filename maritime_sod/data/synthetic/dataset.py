"""Synthetic datasets on disk (JPEG images + SeaDronesSee-style COCO JSON) and a contact sheet to look at them.

``annotations.json`` layout:

- ``images``: ``id``, ``file_name``, ``width``, ``height``, ``source`` (the camera preset name), ``sea_condition``
  (always; also inside ``meta``), ``distractors`` (the non-target items drawn: COCO ``bbox`` x, y, w, h and
  ``kind``; hard negatives for training, causes for error analysis), ``meta``: SeaDronesSee's video schema ``{"height_above_takeoff(meter)",
  "gimbal_pitch(degrees)", "sea_condition"}``, its multispectral schema ``{"altitude", "gimbal_pitch",
  "sea_condition"}`` for ``trinity_multispectral``, or ``null`` (no altitude, like 454 real val images).
- ``annotations``: ``id``, ``image_id``, ``category_id``, ``bbox`` (COCO x, y, w, h: the tight box of the mask),
  ``area`` (mask pixel count), ``iscrowd`` 0, ``segmentation`` (COCO RLE, counts as str), ``kind`` (sub-type).
- ``categories``: :func:`maritime_sod.classes.coco_categories`.
"""
from __future__ import annotations

import json
import math
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Dict, List, Optional, Tuple, Union

import cv2
import numpy as np
import torch

from ...classes import CLASS_NAMES, TARGET_CLASS_IDS, coco_categories
from ...outputs import atomic_write_bytes, atomic_write_text, write_image
from ...tiling.boxes import xyxy_to_xywh
from ...validation import check_int, check_positive_int
from .recipes import ImagePlan, get_recipe, plan_images
from .scene import render

__all__ = ["generate_dataset", "generate_annotations", "make_contact_sheet", "JPEG_QUALITY", "RENDERER_VERSION"]

#: JPEG quality of the written images.
JPEG_QUALITY = 90
#: Version of what the renderer draws. Bump it whenever a change alters the images or annotations of a
#: (recipe, seed): caches of generated sets (the benchmarks' test sets) are keyed on it, so stale ones are not reused.
RENDERER_VERSION = "3"


def _image_entry(plan: ImagePlan, image_id: int, width: int, height: int) -> dict:
    if plan.meta_null:
        meta = None
    elif plan.meta_schema == "multispectral":
        meta = {"altitude": plan.altitude_m, "gimbal_pitch": plan.gimbal_pitch_deg,
                "sea_condition": plan.sea_condition}
    else:
        meta = {"height_above_takeoff(meter)": plan.altitude_m, "gimbal_pitch(degrees)": plan.gimbal_pitch_deg,
                "sea_condition": plan.sea_condition}
    return {"id": image_id, "file_name": f"{image_id:06d}.jpg", "width": width, "height": height,
            "source": plan.camera, "sea_condition": plan.sea_condition, "meta": meta}


def _one(args: Tuple[ImagePlan, str, Optional[str], bool]) -> Tuple[dict, List[dict]]:
    """Render (or lay out) one planned image; write its JPEG when ``image_dir`` is given."""
    plan, recipe_name, image_dir, layout_only = args
    recipe = get_recipe(recipe_name)
    res = render(plan.camera, plan.altitude_m, plan.gimbal_pitch_deg, plan.seed, recipe.scene, plan.sea_condition,
                 background=recipe.background, layout_only=layout_only)
    from ...tiling.camera import get_camera

    cam = get_camera(plan.camera)
    entry = _image_entry(plan, plan.index + 1, cam.width, cam.height)
    entry["distractors"] = [{"bbox": [d["bbox"][0], d["bbox"][1], d["bbox"][2] - d["bbox"][0],
                                      d["bbox"][3] - d["bbox"][1]], "kind": d["kind"]} for d in res.distractors]
    if image_dir is not None and res.image is not None:
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(res.image, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise RuntimeError(f"JPEG encoding failed for image {entry['file_name']}")
        atomic_write_bytes(Path(image_dir) / entry["file_name"], buf.tobytes())  # maritime_sod.outputs
    return entry, res.annotations


def _coco(entries: List[dict], per_image: List[List[dict]], recipe_name: str, seed: int) -> dict:
    anns = []
    flat = [(e["id"], a) for e, al in zip(entries, per_image) for a in al]
    if flat:
        xyxy = torch.tensor([a["bbox"] for _, a in flat], dtype=torch.float64)
        xywh = xyxy_to_xywh(xyxy).tolist()
    else:
        xywh = []
    for k, ((image_id, a), box) in enumerate(zip(flat, xywh)):
        anns.append({"id": k + 1, "image_id": image_id, "category_id": a["category_id"],
                     "bbox": [float(v) for v in box], "area": float(a["area"]), "iscrowd": 0,
                     "segmentation": a["segmentation"], "kind": a["kind"]})
    return {
        "info": {"description": f"maritime_sod synthetic scenes, recipe {recipe_name!r}, seed {seed}",
                 "version": RENDERER_VERSION, "contributor": "maritime_sod.data.synthetic"},
        "licenses": [],
        "images": entries,
        "annotations": anns,
        "categories": coco_categories(),
    }


def _run(tasks: List[tuple], workers: int, show_progress: bool, desc: str) -> List[Tuple[dict, List[dict]]]:
    from ...utils.progress import progress

    if workers == 1 or len(tasks) <= 1:
        return [_one(t) for t in progress(tasks, total=len(tasks), desc=desc, force=False) ] if show_progress \
            else [_one(t) for t in tasks]
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        it = pool.map(_one, tasks, chunksize=1)
        if show_progress:
            it = progress(it, total=len(tasks), desc=desc)
        return list(it)


def generate_annotations(recipe: str = "default", seed: int = 0, num_images: Optional[int] = None,
                         workers: int = 1) -> dict:
    """The COCO dict of a recipe without rendering any pixel (layout only; same annotations as the full render)."""
    rec = get_recipe(recipe)
    seed = check_int("seed", seed, minimum=0, what="a non-negative int")
    n = check_positive_int("num_images", num_images, allow_none=True, what="a positive int") or rec.num_images
    workers = check_positive_int("workers", workers)
    plans = plan_images(rec, seed, n)
    out = _run([(p, rec.name, None, True) for p in plans], workers, False, "layout")
    return _coco([e for e, _ in out], [a for _, a in out], rec.name, seed)


def generate_dataset(out_dir: Union[str, Path], recipe: str = "default", seed: int = 0,
                     num_images: Optional[int] = None, workers: int = 1, show_progress: bool = False,
                     flights: int = 0, flight_every: int = 1) -> Path:
    """Render a synthetic dataset: ``out_dir/images/*.jpg`` (quality 90) and ``out_dir/annotations.json``.

    Deterministic: the same ``(recipe, seed, num_images)`` gives byte-identical files, whatever ``workers``.

    Args:
        out_dir (str or Path): output folder (created).
        recipe (str): a name of :data:`RECIPES` (``default``, ``train``, ``quick``, ``background``).
        seed (int): >= 0.
        num_images (int, optional): > 0; default the recipe's; 0 (no stills) only with ``flights``.
        workers (int): processes rendering in parallel (>= 1).
        show_progress (bool): a progress bar on stderr.
        flights (int): also render the first ``flights`` training flights of ``seed``
            (`maritime_sod.data.synthetic.flight_frames.training_flight_frames`: sweeps, descents and a hover
            in the M210 cameras, seeds from ``TRAINING_FLIGHT_SEED_BASE + 100 * seed``) under
            ``out_dir/flights/`` and add their decoded frames (``<flight>_<frame>.jpg``, with ``flight`` and
            ``frame`` keys) after the stills; default 0. Rendered flights are reused by a rerun.
        flight_every (int): with ``flights``, every ``flight_every``-th frame of each flight (default 1: all).

    Returns:
        Path: the annotation file, written once, last, atomically (stills and flight frames together).
    """
    from ..coco import merge_coco
    from .flight_frames import training_flight_frames

    rec = get_recipe(recipe)
    seed = check_int("seed", seed, minimum=0, what="a non-negative int")
    flights = check_int("flights", flights, minimum=0, what="a non-negative int")
    flight_every = check_positive_int("flight_every", flight_every)
    if num_images == 0 and flights:
        n = 0
    else:
        n = check_positive_int("num_images", num_images, allow_none=True,
                               what="a positive int (0 only with flights)") or rec.num_images
    workers = check_positive_int("workers", workers)
    out = Path(out_dir)
    image_dir = out / "images"
    image_dir.mkdir(parents=True, exist_ok=True)
    parts = training_flight_frames(flights, seed, out / "flights", image_dir, every=flight_every,
                                   show_progress=show_progress)
    plans = plan_images(rec, seed, n) if n else []
    res = _run([(p, rec.name, str(image_dir), False) for p in plans], workers, show_progress, f"synth {rec.name}")
    coco = merge_coco(_coco([e for e, _ in res], [a for _, a in res], rec.name, seed), parts)
    ann_file = out / "annotations.json"
    atomic_write_text(ann_file, json.dumps(coco))
    return ann_file


# ---------------------------------------------------------------------------------------------------------------
# Contact sheet
# ---------------------------------------------------------------------------------------------------------------

_CLASS_COLORS = {1: (255, 60, 60), 2: (60, 200, 255), 3: (255, 220, 40), 4: (255, 140, 0), 5: (80, 255, 80)}


def _label(img: np.ndarray, text: str, org: Tuple[int, int], scale: float = 0.4) -> None:
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    x, y = org
    cv2.rectangle(img, (x - 2, y - th - 2), (x + tw + 2, y + base), (0, 0, 0), -1)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)


def make_contact_sheet(ann_file: Union[str, Path], image_dir: Union[str, Path, None], out_png: Union[str, Path],
                       columns: int = 4, thumb_width: int = 320, crops_per_class: int = 6, crop_size: int = 96,
                       max_images: int = 16) -> Path:
    """A PNG grid of image thumbnails (boxes drawn, camera / altitude / condition labelled) plus object close-ups.

    Close-ups: for each class, up to ``crops_per_class`` objects (spread over sizes), cropped with context
    (at least 48 px, up to 2.5x the box) and scaled to ``crop_size``, box drawn.

    Args:
        ann_file: the COCO JSON written by :func:`generate_dataset`.
        image_dir: its image folder (default ``ann_file``'s folder / ``images``).
        out_png: output path.
    """
    from ..image import load_image

    ann_file = Path(ann_file)
    coco = json.loads(ann_file.read_text())
    image_dir = Path(image_dir) if image_dir is not None else ann_file.parent / "images"
    images = coco["images"][:max_images]
    by_image: Dict[int, List[dict]] = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)

    cache: Dict[int, np.ndarray] = {}

    def load(entry: dict) -> np.ndarray:
        if entry["id"] not in cache:
            t = load_image(image_dir / entry["file_name"])
            cache[entry["id"]] = (t.permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
        return cache[entry["id"]]

    thumbs = []
    th = int(round(thumb_width * 9 / 16))
    for e in images:
        img = load(e)
        scale = thumb_width / e["width"]
        t = cv2.resize(img, (thumb_width, max(1, int(round(e["height"] * scale)))), interpolation=cv2.INTER_AREA)
        canvas = np.zeros((th, thumb_width, 3), np.uint8)
        hh = min(th, t.shape[0])
        canvas[:hh] = t[:hh]
        for a in by_image.get(e["id"], []):
            x, y, w, h = a["bbox"]
            p0 = (int(x * scale) - 2, int(y * scale) - 2)
            p1 = (int(math.ceil((x + w) * scale)) + 2, int(math.ceil((y + h) * scale)) + 2)
            cv2.rectangle(canvas, p0, p1, _CLASS_COLORS.get(a["category_id"], (255, 255, 255)), 1)
        meta = e.get("meta") or {}
        alt = meta.get("height_above_takeoff(meter)", meta.get("altitude"))
        pitch = meta.get("gimbal_pitch(degrees)", meta.get("gimbal_pitch"))
        alt_s = f"{alt:.0f} m" if alt is not None else "no alt"
        pitch_s = f" {pitch:.0f}deg" if pitch is not None else ""
        _label(canvas, f"{e['source']} {alt_s}{pitch_s}", (4, 13))
        _label(canvas, f"{e.get('sea_condition', '')} n={len(by_image.get(e['id'], []))}", (4, th - 6))
        thumbs.append(canvas)
    rows = []
    for i in range(0, len(thumbs), columns):
        row = thumbs[i:i + columns]
        row += [np.zeros_like(thumbs[0])] * (columns - len(row))
        rows.append(np.concatenate(row, axis=1))
    grid = np.concatenate(rows, axis=0) if rows else np.zeros((th, thumb_width * columns, 3), np.uint8)

    crop_rows = []
    id2img = {e["id"]: e for e in images}
    for cid in TARGET_CLASS_IDS:
        anns = sorted((a for a in coco["annotations"] if a["category_id"] == cid and a["image_id"] in id2img),
                      key=lambda a: a["area"])
        if not anns:
            continue
        pick = [anns[int(round(k))] for k in np.linspace(0, len(anns) - 1, min(crops_per_class, len(anns)))]
        tiles = []
        for a in pick:
            e = id2img[a["image_id"]]
            img = load(e)
            x, y, w, h = a["bbox"]
            side = max(48.0, min(2.5 * max(w, h), max(w, h) + 160.0))
            cx, cy = x + w / 2, y + h / 2
            x0 = int(max(0, min(e["width"] - side, cx - side / 2)))
            y0 = int(max(0, min(e["height"] - side, cy - side / 2)))
            s = int(min(side, e["width"], e["height"]))
            crop = img[y0:y0 + s, x0:x0 + s]
            k = crop_size / s
            tile = cv2.resize(crop, (crop_size, crop_size),
                              interpolation=cv2.INTER_NEAREST if k > 1 else cv2.INTER_AREA)
            cv2.rectangle(tile, (int((x - x0) * k) - 1, int((y - y0) * k) - 1),
                          (int((x + w - x0) * k) + 1, int((y + h - y0) * k) + 1), _CLASS_COLORS[cid], 1)
            _label(tile, f"{int(round(w))}x{int(round(h))}", (3, crop_size - 5), 0.33)
            tiles.append(tile)
        label = np.zeros((crop_size, 110, 3), np.uint8)
        _label(label, CLASS_NAMES[cid][:14], (4, crop_size // 2), 0.4)
        row = np.concatenate([label] + tiles, axis=1)
        crop_rows.append(row)
    if crop_rows:
        width = max(grid.shape[1], max(r.shape[1] for r in crop_rows))
        pad = lambda a: np.pad(a, ((0, 0), (0, width - a.shape[1]), (0, 0)))  # noqa: E731
        sheet = np.concatenate([pad(grid)] + [pad(r) for r in crop_rows], axis=0)
    else:
        sheet = grid
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    write_image(out_png, cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])  # checked
    return out_png
