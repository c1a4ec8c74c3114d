"""COCO / SeaDronesSee annotation I/O: validated loading, a torch ``Dataset``, result and annotation writers.

SeaDronesSee specifics handled here:

* image ``meta`` comes in three schemas (video frames with ``height_above_takeoff(meter)`` and
  ``gimbal_pitch(degrees)``, Trinity multispectral with ``altitude`` and ``gimbal_pitch``, and
  ``meta: null``); :func:`read_altitude` / :func:`read_gimbal_pitch` read all of them;
* ``source`` is a dict (``{"drone": "mavic", ...}``) or a plain string; :func:`read_source` gives the name;
* annotations have no ``iscrowd`` key: it defaults to 0.

Box handling in :class:`CocoDetection` is never silent: boxes reaching outside their image are
clipped, boxes left with area <= ``min_area`` are dropped, and both are counted in
``dataset.stats`` and reported once with an :class:`AnnotationWarning`.
"""
from __future__ import annotations

import json
import os
import re
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor

from maritime_sod.classes import coco_categories
from maritime_sod.data.image import load_image
from maritime_sod.meta import GIMBAL_PITCH_KEYS as _META_PITCH_KEYS, RAW_ALTITUDE_KEYS, meta_number
from maritime_sod.tiling.boxes import box_area, clip_boxes, xywh_to_xyxy, xyxy_to_xywh
from maritime_sod.tiling.camera import camera_for_image
from maritime_sod.validation import is_int, is_number

__all__ = [
    "AnnotationWarning",
    "load_coco",
    "validate_coco",
    "read_altitude",
    "read_gimbal_pitch",
    "read_source",
    "CocoDetection",
    "collate_fn",
    "predictions_to_coco_results",
    "write_coco_results",
    "write_coco",
    "merge_coco",
]

PathLike = Union[str, os.PathLike]
CocoSource = Union[PathLike, Mapping[str, Any]]

# The raw meta keys, from the one place that lists them (maritime_sod.meta).
ALTITUDE_KEYS: Tuple[str, ...] = RAW_ALTITUDE_KEYS
GIMBAL_PITCH_KEYS: Tuple[str, ...] = _META_PITCH_KEYS
# MOBDrone-style names: "..._40m_..." or "..._12.5m.jpg"; the number must stand alone between separators.
_ALTITUDE_IN_NAME = re.compile(r"(?:^|[_\-\s])(\d+(?:\.\d+)?)m(?=[_\-\s.]|$)")


class AnnotationWarning(UserWarning):
    """Boxes were clipped or dropped while reading annotations (counts in ``dataset.stats``)."""


# --------------------------------------------------------------------------------------------------
# loading and validation
# --------------------------------------------------------------------------------------------------
def _few(values: Iterable[Any], n: int = 5) -> str:
    values = sorted(set(values), key=str)
    text = ", ".join(str(v) for v in values[:n])
    return text + (f", ... ({len(values)} in all)" if len(values) > n else "")


def _entry(entry: Any, where: str) -> str:
    """Check that a list entry is an object with an int ``id``; return its location text with the id."""
    if not isinstance(entry, Mapping):
        raise ValueError(f"{where}: expected an object, got {type(entry).__name__}")
    if not is_int(entry.get("id")):
        raise ValueError(f"{where}.id: expected an int, got {entry.get('id')!r}")
    return f"{where} (id {entry['id']})"


def check_bbox(bbox: Any, where: str) -> None:
    """A COCO bbox: 4 finite numbers [x, y, w, h] with w, h >= 0."""
    if not (isinstance(bbox, (list, tuple)) and len(bbox) == 4 and all(is_number(v) for v in bbox)
            and bbox[2] >= 0 and bbox[3] >= 0):
        raise ValueError(f"{where}.bbox: expected [x, y, width, height] with 4 finite numbers and "
                         f"width, height >= 0, got {bbox!r}")


def validate_coco(data: Any, source: str = "<dict>") -> Dict[str, Any]:
    """Check a COCO ground-truth dict; return it unchanged.

    Required: ``images`` (list of dicts with int ``id``, positive integral ``width``/``height``, str
    ``file_name``). Optional: ``annotations`` (dicts with int ``id``, ``image_id`` of a listed image,
    int ``category_id``, ``bbox`` = 4 finite numbers [x, y, w, h] with w, h >= 0, ``iscrowd`` 0/1),
    ``categories`` (dicts with int ``id`` and ``name``; when given, every ``category_id`` must be one of them).

    Raises:
        ValueError: naming ``source`` and the offending field, e.g.
            ``val.json: annotations[3] (id 17).bbox: expected ...``; also for duplicate image,
            annotation or category ids and annotations of unknown image ids.
    """
    if not isinstance(data, Mapping):
        hint = " (this looks like a results file, not ground truth)" if isinstance(data, list) else ""
        raise ValueError(f"{source}: expected a JSON object with 'images' and 'annotations', "
                         f"got {type(data).__name__}{hint}")
    if "images" not in data:
        raise ValueError(f"{source}: missing key 'images' (a COCO file needs 'images' and 'annotations')")
    images, annotations = data["images"], data.get("annotations", [])
    for key, value in (("images", images), ("annotations", annotations), ("categories", data.get("categories", []))):
        if not isinstance(value, list):
            raise ValueError(f"{source}: {key}: expected a list, got {type(value).__name__}")

    seen_images: set = set()
    duplicates: List[Any] = []
    for i, image in enumerate(images):
        where = _entry(image, f"{source}: images[{i}]")
        for key in ("width", "height"):
            value = image.get(key)
            if not (is_number(value) and value > 0 and float(value).is_integer()):
                raise ValueError(f"{where}.{key}: expected a positive integer, got {value!r}")
        if not isinstance(image.get("file_name"), str):
            raise ValueError(f"{where}.file_name: expected a string, got {image.get('file_name')!r}")
        if image["id"] in seen_images:
            duplicates.append(image["id"])
        seen_images.add(image["id"])
    if duplicates:
        raise ValueError(f"{source}: images: duplicate id(s) {_few(duplicates)} (image ids must be unique)")

    category_ids: Optional[set] = None
    if "categories" in data:
        category_ids = set()
        for i, category in enumerate(data["categories"]):
            if not isinstance(category, Mapping) or not is_int(category.get("id")):
                got = category.get("id") if isinstance(category, Mapping) else category
                raise ValueError(f"{source}: categories[{i}].id: expected an int, got {got!r}")
            if category["id"] in category_ids:
                raise ValueError(f"{source}: categories: duplicate id {category['id']}")
            category_ids.add(category["id"])

    seen_anns: set = set()
    duplicates, unknown = [], []
    first_unknown = -1
    for i, ann in enumerate(annotations):
        where = _entry(ann, f"{source}: annotations[{i}]")
        for key in ("image_id", "category_id"):
            if not is_int(ann.get(key)):
                raise ValueError(f"{where}.{key}: expected an int, got {ann.get(key)!r}")
        check_bbox(ann.get("bbox"), where)
        if "iscrowd" in ann and ann["iscrowd"] not in (0, 1):
            raise ValueError(f"{where}.iscrowd: expected 0 or 1, got {ann['iscrowd']!r}")
        if "area" in ann and not is_number(ann["area"]):
            raise ValueError(f"{where}.area: expected a finite number, got {ann['area']!r}")
        if category_ids is not None and ann["category_id"] not in category_ids:
            raise ValueError(f"{where}.category_id: expected one of the categories {sorted(category_ids)}, "
                             f"got {ann['category_id']}")
        if ann["id"] in seen_anns:
            duplicates.append(ann["id"])
        seen_anns.add(ann["id"])
        if ann["image_id"] not in seen_images:
            unknown.append(ann["image_id"])
            if first_unknown < 0:
                first_unknown = i
    if duplicates:
        raise ValueError(f"{source}: annotations: duplicate id(s) {_few(duplicates)} (annotation ids must be unique)")
    if unknown:
        raise ValueError(f"{source}: annotations: unknown image id(s) {_few(unknown)} "
                         f"(first at annotations[{first_unknown}]; every image_id must be in 'images')")
    return data  # type: ignore[return-value]


def read_json(path: PathLike, what: str = "annotation file") -> Any:
    """JSON content of a file; FileNotFoundError / ValueError (malformed: line and column) naming the path."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{what} not found: {p}")
    if p.is_dir():
        raise ValueError(f"path: expected a JSON file, got the folder {p}")
    try:
        with open(p, "r", encoding="utf-8") as fh:
            return json.load(fh)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: malformed JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not a UTF-8 text file ({exc.reason})") from None


def load_coco(path: PathLike) -> Dict[str, Any]:
    """Read and validate a COCO ground-truth file (see :func:`validate_coco`).

    The returned dict is the file's content as is: missing ``iscrowd`` keys are *not* filled in
    (readers default them to 0).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: malformed JSON (file, line, column) or invalid content (file and field).
    """
    return validate_coco(read_json(path), source=str(path))


def _as_dataset(gt: CocoSource) -> Tuple[Dict[str, Any], str]:
    """(validated dict, source name) from a path or a dict."""
    if isinstance(gt, Mapping):
        return validate_coco(gt), "<dict>"
    if isinstance(gt, (str, os.PathLike)):
        return load_coco(gt), str(gt)
    raise ValueError(f"ann_file: expected a path or a COCO dict, got {type(gt).__name__}")


# --------------------------------------------------------------------------------------------------
# image metadata
# --------------------------------------------------------------------------------------------------
def _meta_number(image_entry: Mapping[str, Any], keys: Sequence[str]) -> Optional[float]:
    meta = image_entry.get("meta")
    if not isinstance(meta, Mapping):
        return None
    found = meta_number(meta, keys, f"image {image_entry.get('id')!r}: meta")  # maritime_sod.meta
    return None if found is None else found[0]


def read_altitude(image_entry: Mapping[str, Any], from_filename: bool = False) -> Optional[float]:
    """Altitude in metres of a COCO image entry, or ``None`` when unknown.

    Order: ``meta["height_above_takeoff(meter)"]`` (SeaDronesSee video frames), then
    ``meta["altitude"]`` (Trinity); ``meta`` missing or null gives None. With ``from_filename``, a
    MOBDrone-style file name (``..._40m_...``) is used when the meta has no altitude.

    Raises:
        ValueError: the meta field holds something that is not a finite number.
    """
    altitude = _meta_number(image_entry, ALTITUDE_KEYS)
    if altitude is None and from_filename:
        match = _ALTITUDE_IN_NAME.search(Path(str(image_entry.get("file_name", ""))).name)
        if match:
            altitude = float(match.group(1))
    return altitude


def read_gimbal_pitch(image_entry: Mapping[str, Any]) -> Optional[float]:
    """Gimbal pitch in degrees (90 = nadir in SeaDronesSee) from ``meta``, or ``None``.

    Reads ``meta["gimbal_pitch(degrees)"]``, then ``meta["gimbal_pitch"]``.
    """
    return _meta_number(image_entry, GIMBAL_PITCH_KEYS)


def read_source(image_entry: Mapping[str, Any]) -> Optional[str]:
    """Name of the image's source: ``source["drone"]`` for SeaDronesSee dicts, a string source as is, else None."""
    source = image_entry.get("source")
    if isinstance(source, Mapping):
        name = source.get("drone", source.get("camera", source.get("name")))
        return str(name) if name is not None else None
    if isinstance(source, str) and source:
        return source
    return None


def _image_meta(image_entry: Mapping[str, Any], altitude_from_filename: bool) -> Dict[str, Any]:
    width, height = int(image_entry["width"]), int(image_entry["height"])
    source = read_source(image_entry)
    # Tiles carry their parent's size: the camera is guessed from the full frame.
    camera = camera_for_image(int(image_entry.get("parent_width", width)),
                              int(image_entry.get("parent_height", height)), source)
    return {
        "altitude_m": read_altitude(image_entry, from_filename=altitude_from_filename),
        "gimbal_pitch": read_gimbal_pitch(image_entry),
        "source": source,
        "camera": camera.name if camera is not None else None,
        "file_name": image_entry["file_name"],
        "width": width,
        "height": height,
    }


# --------------------------------------------------------------------------------------------------
# Dataset
# --------------------------------------------------------------------------------------------------
class CocoDetection(torch.utils.data.Dataset):
    """A COCO / SeaDronesSee detection dataset in torchvision's target format.

    Item ``i`` is ``(image, target, meta)``:

    * ``image``: ``Tensor[3, H, W]`` float32 RGB in [0, 1] (via :func:`maritime_sod.data.image.load_image`),
      or ``None`` with ``load_images=False`` (evaluation, statistics, tiling plans);
    * ``target``: ``boxes`` (Tensor[N, 4] float32, x1, y1, x2, y2 in absolute pixels, clipped to the
      image), ``labels`` (Tensor[N] int64, COCO category ids), ``area`` (Tensor[N] float32, box area in px²
      after clipping), ``iscrowd`` (Tensor[N] int64, 0 when the file has no such key), ``image_id`` (int);
    * ``meta``: ``altitude_m`` (float | None), ``gimbal_pitch`` (float | None), ``source`` (str | None),
      ``camera`` (preset name guessed by :func:`maritime_sod.tiling.camera.camera_for_image`, or None),
      ``file_name``, ``width``, ``height``.

    Args:
        ann_file: COCO JSON path (validated by :func:`load_coco`) or an already loaded dict.
        image_dir: folder the ``file_name`` entries are relative to. Default: ``<ann dir>/images`` if
            that folder exists, else the annotation file's folder.
        load_images: read image files in ``__getitem__``; False yields ``None`` images.
        transforms: optional ``callable(image, target) -> (image, target)`` (torchvision v2 style).
        min_area: boxes whose clipped area is <= this (px²) are dropped; 0 drops only empty boxes.
        include_ignored: keep category-0 ("ignored") boxes in targets; by default they are left out
            and counted in ``stats["ignored"]``.
        altitude_from_filename: also read altitudes from MOBDrone-style names (see :func:`read_altitude`).

    Attributes:
        stats (dict): ``images``, ``annotations`` (read), ``boxes`` (kept), ``clipped`` (boxes reaching
            outside their image, clipped), ``dropped_zero_area`` (no area left after clipping),
            ``dropped_small`` (0 < area <= min_area), ``ignored`` (category 0 left out).
        image_ids (list[int]): image ids in file order (index ``i`` <-> ``image_ids[i]``).
        coco (dict): the validated annotation dict.
    """

    def __init__(
        self,
        ann_file: CocoSource,
        image_dir: Optional[PathLike] = None,
        load_images: bool = True,
        transforms: Optional[Callable[[Any, Dict[str, Any]], Tuple[Any, Dict[str, Any]]]] = None,
        min_area: float = 0.0,
        include_ignored: bool = False,
        altitude_from_filename: bool = False,
    ) -> None:
        if not is_number(min_area) or min_area < 0:
            raise ValueError(f"min_area: expected a finite number >= 0, got {min_area!r}")
        if transforms is not None and not callable(transforms):
            raise ValueError(f"transforms: expected a callable or None, got {type(transforms).__name__}")
        self.coco, self.source = _as_dataset(ann_file)
        self.ann_file = None if isinstance(ann_file, Mapping) else Path(ann_file)
        if image_dir is None and self.ann_file is not None:
            parent = self.ann_file.parent
            image_dir = parent / "images" if (parent / "images").is_dir() else parent
        if image_dir is None and load_images:
            raise ValueError("image_dir: expected a folder when ann_file is a dict and load_images=True, got None")
        self.image_dir = Path(image_dir) if image_dir is not None else None
        self.load_images = bool(load_images)
        self.transforms = transforms
        self.min_area = float(min_area)
        self.include_ignored = bool(include_ignored)

        images = self.coco["images"]
        self.image_ids: List[int] = [int(im["id"]) for im in images]
        self._index = {image_id: i for i, image_id in enumerate(self.image_ids)}
        self._metas = [_image_meta(im, altitude_from_filename) for im in images]
        by_image: Dict[int, List[Mapping[str, Any]]] = defaultdict(list)
        for ann in self.coco.get("annotations", []):
            by_image[ann["image_id"]].append(ann)

        stats = dict(images=len(images), annotations=len(self.coco.get("annotations", [])), boxes=0, clipped=0,
                     dropped_zero_area=0, dropped_small=0, ignored=0)
        self._targets: List[Dict[str, Tensor]] = []
        self._ann_ids: List[Tensor] = []
        for image in images:
            target, ann_ids, counts = self._build_target(image, by_image.get(image["id"], []))
            self._targets.append(target)
            self._ann_ids.append(ann_ids)
            for key, value in counts.items():
                stats[key] += value
        self.stats: Dict[str, int] = stats
        if stats["clipped"] or stats["dropped_zero_area"] or stats["dropped_small"]:
            warnings.warn(
                f"{self.source}: clipped {stats['clipped']} box(es) reaching outside their image, dropped "
                f"{stats['dropped_zero_area']} box(es) with no area inside the image and {stats['dropped_small']} "
                f"with area <= min_area={self.min_area:g} (counts in dataset.stats)",
                AnnotationWarning,
                stacklevel=2,
            )

    def _build_target(self, image: Mapping[str, Any], anns: List[Mapping[str, Any]]):
        height, width = int(image["height"]), int(image["width"])
        xywh = torch.tensor([a["bbox"] for a in anns], dtype=torch.float64).reshape(-1, 4)
        labels = torch.tensor([a["category_id"] for a in anns], dtype=torch.int64)
        iscrowd = torch.tensor([int(a.get("iscrowd", 0)) for a in anns], dtype=torch.int64)
        ann_ids = torch.tensor([a["id"] for a in anns], dtype=torch.int64)
        boxes = xywh_to_xyxy(xywh)
        clipped = clip_boxes(boxes, height, width)
        area = box_area(clipped)
        inside = area > 0
        big = area > self.min_area
        wanted = (labels != 0) | self.include_ignored  # category 0 left out unless asked for
        keep = big & wanted
        counts = {
            "boxes": int(keep.sum()),
            "ignored": int((~wanted).sum()),
            "clipped": int(((clipped != boxes).any(dim=1) & inside & wanted).sum()),
            "dropped_zero_area": int((~inside & wanted).sum()),
            "dropped_small": int((inside & ~big & wanted).sum()),
        }
        target = {
            "boxes": clipped[keep].to(torch.float32),
            "labels": labels[keep],
            "area": area[keep].to(torch.float32),
            "iscrowd": iscrowd[keep],
            "image_id": int(image["id"]),
        }
        return target, ann_ids[keep], counts

    def __len__(self) -> int:
        return len(self.image_ids)

    def _check_index(self, index: int) -> int:
        if not -len(self) <= index < len(self):
            raise IndexError(f"index: expected an int in [0, {len(self)}), got {index}")
        return index % len(self)

    def index_of(self, image_id: int) -> int:
        """Dataset index of a COCO image id (``ValueError`` if unknown)."""
        try:
            return self._index[int(image_id)]
        except KeyError:
            raise ValueError(f"image_id: expected an id of {self.source}, got {image_id!r}") from None

    def image_entry(self, index: int) -> Dict[str, Any]:
        """The raw COCO ``images`` entry of item ``index``."""
        return self.coco["images"][self._check_index(index)]

    def image_path(self, index: int) -> Path:
        """Path of item ``index``'s image file."""
        if self.image_dir is None:
            raise ValueError("image_dir: no image folder is set for this dataset")
        return self.image_dir / self.image_entry(index)["file_name"]

    def get_meta(self, index: int) -> Dict[str, Any]:
        """``meta`` dict of item ``index`` (a copy), without loading the image."""
        return dict(self._metas[self._check_index(index)])

    def get_target(self, index: int) -> Dict[str, Any]:
        """``target`` dict of item ``index`` (tensors cloned), without loading the image or transforms."""
        target = self._targets[self._check_index(index)]
        return {k: (v.clone() if isinstance(v, Tensor) else v) for k, v in target.items()}

    def annotation_ids(self, index: int) -> Tensor:
        """``Tensor[N]`` int64: the COCO annotation id of each box in ``get_target(index)``."""
        return self._ann_ids[self._check_index(index)].clone()

    def __getitem__(self, index: int) -> Tuple[Optional[Tensor], Dict[str, Any], Dict[str, Any]]:
        index = self._check_index(index)
        target = self.get_target(index)
        meta = self.get_meta(index)
        image = None
        if self.load_images:
            path = self.image_path(index)
            image = load_image(path)
            if tuple(image.shape[1:]) != (meta["height"], meta["width"]):
                raise ValueError(f"image {path}: expected {meta['width']}x{meta['height']} (width x height) as in "
                                 f"{self.source}, got {image.shape[2]}x{image.shape[1]}")
        if self.transforms is not None:
            image, target = self.transforms(image, target)
        return image, target, meta

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.source!r}, images={len(self)}, boxes={self.stats['boxes']}, "
                f"load_images={self.load_images})")


def collate_fn(batch: Sequence[Tuple[Any, ...]]) -> Tuple[List[Any], ...]:
    """DataLoader ``collate_fn``: ``[(img, tgt, meta), ...]`` -> ``([img, ...], [tgt, ...], [meta, ...])``."""
    if len(batch) == 0:
        return [], [], []
    return tuple(list(items) for items in zip(*batch))


# --------------------------------------------------------------------------------------------------
# writers
# --------------------------------------------------------------------------------------------------
def predictions_to_coco_results(predictions: Sequence[Mapping[str, Any]]) -> List[Dict[str, Any]]:
    """Detector outputs -> COCO results list.

    Args:
        predictions: one dict per image with ``image_id`` (int or 0-dim tensor), ``boxes``
            (Tensor[K, 4], x1, y1, x2, y2 in absolute pixels), ``scores`` (Tensor[K]) and ``labels``
            (Tensor[K], category ids; written as they are).

    Returns:
        ``[{"image_id", "category_id", "bbox": [x, y, w, h], "score"}, ...]`` in input order.
    """
    results: List[Dict[str, Any]] = []
    for i, pred in enumerate(predictions):
        if not isinstance(pred, Mapping) or not {"image_id", "boxes", "scores", "labels"} <= set(pred):
            got = sorted(pred) if isinstance(pred, Mapping) else type(pred).__name__
            raise ValueError(f"predictions[{i}]: expected a dict with image_id, boxes, scores, labels, got {got}")
        boxes = torch.as_tensor(pred["boxes"]).detach()
        scores = torch.as_tensor(pred["scores"]).detach()
        labels = torch.as_tensor(pred["labels"]).detach()
        k = boxes.shape[0] if boxes.ndim == 2 else -1
        if boxes.ndim != 2 or boxes.shape[1] != 4 or scores.shape != (k,) or labels.shape != (k,):
            raise ValueError(f"predictions[{i}]: expected boxes [K, 4], scores [K], labels [K], got "
                             f"{tuple(boxes.shape)}, {tuple(scores.shape)}, {tuple(labels.shape)}")
        image_id = int(torch.as_tensor(pred["image_id"]).item())
        xywh = xyxy_to_xywh(boxes.to(torch.float64)).cpu().tolist()
        for bbox, score, label in zip(xywh, scores.cpu().tolist(), labels.cpu().tolist()):
            results.append({"image_id": image_id, "category_id": int(label), "bbox": bbox, "score": float(score)})
    return results


def _write_json(path: PathLike, data: Any) -> Path:
    """Atomic (temporary file + fsync + rename, maritime_sod.outputs): a failed write leaves the old file."""
    from maritime_sod.outputs import atomic_write_json

    return atomic_write_json(path, data, separators=(",", ":"))


def write_coco_results(path: PathLike, predictions: Sequence[Mapping[str, Any]]) -> Path:
    """Write detector outputs (see :func:`predictions_to_coco_results`) as a COCO results JSON; return the path."""
    return _write_json(path, predictions_to_coco_results(predictions))


def write_coco(
    path: PathLike,
    images: Sequence[Mapping[str, Any]],
    annotations: Sequence[Mapping[str, Any]],
    categories: Optional[Sequence[Mapping[str, Any]]] = None,
    info: Optional[Mapping[str, Any]] = None,
) -> Path:
    """Write a COCO ground-truth file; return the path.

    Args:
        images: COCO image entries (``id``, ``file_name``, ``width``, ``height``, any extra keys).
        annotations: COCO annotations with ``image_id``, ``category_id`` and ``bbox`` [x, y, w, h];
            missing ``id`` (numbered after the largest given), ``iscrowd`` (0) and ``area`` (w * h) are
            filled in. The input dicts are not modified.
        categories: default :func:`maritime_sod.classes.coco_categories` (ids 0..5).
        info: optional COCO ``info`` object.

    Raises:
        ValueError: the result does not pass :func:`validate_coco`.
    """
    next_id = 1 + max((a["id"] for a in annotations if is_int(a.get("id"))), default=0)
    out_anns = []
    for ann in annotations:
        ann = dict(ann)
        if "id" not in ann:
            ann["id"], next_id = next_id, next_id + 1
        ann.setdefault("iscrowd", 0)
        if "area" not in ann and isinstance(ann.get("bbox"), (list, tuple)) and len(ann["bbox"]) == 4:
            ann["area"] = float(ann["bbox"][2]) * float(ann["bbox"][3])
        out_anns.append(ann)
    data: Dict[str, Any] = {
        "info": dict(info) if info is not None else {"description": "written by maritime_sod"},
        "images": [dict(im) for im in images],
        "annotations": out_anns,
        "categories": [dict(c) for c in categories] if categories is not None else coco_categories(),
    }
    validate_coco(data, source=str(path))
    return _write_json(path, data)


def merge_coco(base: dict, extra: Sequence[dict]) -> dict:
    """`base` (a COCO dict) with the images and annotations of each of `extra` appended, their ids renumbered
    after the largest of `base`'s (image references follow). `base` is not changed."""
    out = dict(base)
    images = list(base.get("images", []))
    annotations = list(base.get("annotations", []))
    next_image = max((im["id"] for im in images), default=0) + 1
    next_ann = max((a["id"] for a in annotations), default=0) + 1
    for part in extra:
        ids = {}
        for im in part.get("images", []):
            ids[im["id"]] = next_image
            images.append(dict(im, id=next_image))
            next_image += 1
        for a in part.get("annotations", []):
            if a["image_id"] not in ids:
                raise ValueError(f"extra: annotation {a.get('id')!r} refers to image {a['image_id']!r}, which its "
                                 "set does not have")
            annotations.append(dict(a, id=next_ann, image_id=ids[a["image_id"]]))
            next_ann += 1
    out["images"], out["annotations"] = images, annotations
    return out
