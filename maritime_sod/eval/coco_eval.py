"""COCO bbox evaluation with pycocotools: COCO metrics, the thesis's AP50 per size, and the official
SeaDronesSee protocol, overall and per altitude bin / source / camera.

How it works
------------
``pycocotools.COCOeval.evaluate()`` runs **once** (per image and category matching is independent of
every other image and category); every figure is then accumulated from the subset of its per-image
results: by category (per-class AP, the SeaDronesSee protocol) and by image (altitude bins, sources).
This gives exactly what separate runs on filtered files would give, in a fraction of the time.

Ground truth is copied before evaluation (pycocotools writes ``ignore`` flags into annotation dicts);
missing ``iscrowd`` keys become 0 and missing ``area`` keys w * h in that copy only.

Protocols
---------
``"coco"``
    One evaluation over the categories (default: every ground-truth category except 0 "ignored").
    Category-0 boxes are not evaluated: they are neither targets nor ignore regions, and predictions
    labelled 0 are not scored. Means skip the value -1 (pycocotools: "no ground truth in that range").
``"seadronessee"``
    The organisers' ``od.py`` (SeaDronesSee repository, "OD/evaluation of OD V2/required files"):
    ``COCOeval`` with ``params.catIds = c`` for each c in 1..5, then the plain mean over the 5
    categories of ``stats[0]`` (AP), ``stats[1]`` (AP50), ``stats[2]`` (AP75), ``stats[6]`` (AR1) and
    ``stats[7]`` (AR10). As in their script a category without ground truth contributes its -1 to that
    overall mean (with a warning). The other keys (AP_small, ..., AP50_large, AR100), and every key of
    the ``by_altitude`` / ``by_source`` / ``by_camera`` groups, are means over the categories whose value
    is defined (> -1): a class absent from one altitude bin would otherwise make its AP negative (the
    organisers' ``eval_altitude.py`` does that; their figures differ from ours only for such bins, which
    list the class under ``absent_classes``). On the shipped val pair the overall figures are AP 0.3916,
    AP50 0.7089, AP75 0.3773 (all five classes have ground truth there, so "coco" gives the same).

Metric keys
-----------
``AP`` (IoU .50:.95), ``AP50``, ``AP75``, ``AP_small`` / ``AP_medium`` / ``AP_large`` (COCO area ranges
32² and 96² px²), ``AR1`` / ``AR10`` / ``AR100``, ``AR_small`` / ``AR_medium`` / ``AR_large``, and the
thesis's ``AP50_small`` / ``AP50_medium`` / ``AP50_large``: AP at IoU 0.5 per area range, the mean of
``eval["precision"][0, :, k, area, maxDets=100]`` over recall thresholds and categories. -1 means
undefined (no ground truth of that kind).

When swimmers (category 1) are evaluated, the rescue metric of maritime_sod.eval.rescue as well:
``swimmer_recall_at_1fppi`` (swimmer recall at the lowest score threshold with <= 1 false alarm per image,
class-aware, IoU 0.5; the key follows ``max_fppi``) and its operating point under ``rescue``.
Related: maritime_sod.eval.analysis (the COCO analysis tool's error curves, false positives by cause) and
maritime_sod.eval.stats (paired bootstrap intervals over images).
"""
from __future__ import annotations

import bisect
import contextlib
import copy
import io
import math
import os
import warnings
from collections import Counter
from typing import Any, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from maritime_sod.classes import CLASS_NAMES, TARGET_CLASS_IDS
from maritime_sod.validation import is_int, is_number
from maritime_sod.data.coco import (  # check_bbox, read_json: the shared input checks of the COCO format
    check_bbox,
    read_json,
    load_coco,
    predictions_to_coco_results,
    read_altitude,
    read_source,
    validate_coco,
)
from maritime_sod.tiling.camera import camera_for_image

__all__ = [
    "PROTOCOLS",
    "DEFAULT_ALTITUDE_EDGES",
    "altitude_label",
    "altitude_order",
    "METRIC_KEYS",
    "evaluate_coco",
    "load_predictions",
    "format_metrics",
    "format_rescue",
]

PathLike = Union[str, os.PathLike]

PROTOCOLS: Tuple[str, ...] = ("coco", "seadronessee")
#: (low, high] bins 0-50, 50-100, 100-150 and >150 m, as the SeaDronesSee altitude splits.
DEFAULT_ALTITUDE_EDGES: Tuple[float, ...] = (0.0, 50.0, 100.0, 150.0)
METRIC_KEYS: Tuple[str, ...] = (
    "AP", "AP50", "AP75", "AP_small", "AP_medium", "AP_large",
    "AR1", "AR10", "AR100", "AR_small", "AR_medium", "AR_large",
    "AP50_small", "AP50_medium", "AP50_large",
)
# The figures the organisers' script averages over categories with -1 included.
_OFFICIAL_KEYS: Tuple[str, ...] = ("AP", "AP50", "AP75", "AR1", "AR10")
_PER_CLASS_KEYS: Tuple[str, ...] = ("AP", "AP50", "AP75", "AR100", "AP50_small", "AP50_medium", "AP50_large")


@contextlib.contextmanager
def quiet_pycocotools(verbose: bool) -> Iterator[None]:
    """Swallow pycocotools' printing unless ``verbose``."""
    if verbose:
        yield
    else:
        with contextlib.redirect_stdout(io.StringIO()):
            yield


def mean_defined(values: np.ndarray) -> float:
    defined = values[values > -1]
    return float(np.mean(defined)) if defined.size else -1.0


# --------------------------------------------------------------------------------------------------
# inputs
# --------------------------------------------------------------------------------------------------
def load_predictions(predictions: Union[PathLike, Sequence[Mapping[str, Any]]]) -> List[Dict[str, Any]]:
    """COCO results list from a results JSON path, a results list, or detector outputs.

    Detector outputs are dicts with ``image_id``, ``boxes`` (xyxy), ``scores``, ``labels`` and are
    converted by :func:`maritime_sod.data.coco.predictions_to_coco_results`.

    Raises:
        FileNotFoundError: missing file. ValueError: malformed JSON or entries (index and field named).
    """
    source = "predictions"
    if isinstance(predictions, (str, os.PathLike)):
        source = str(predictions)
        predictions = read_json(predictions, what="predictions file")
    if isinstance(predictions, Mapping) and "annotations" in predictions:
        raise ValueError(f"{source}: expected a COCO results list, got a ground-truth style object")
    if not isinstance(predictions, (list, tuple)):
        raise ValueError(f"{source}: expected a list of predictions, got {type(predictions).__name__}")
    if predictions and isinstance(predictions[0], Mapping) and "boxes" in predictions[0]:
        return predictions_to_coco_results(predictions)
    out = []
    for i, det in enumerate(predictions):
        where = f"{source}[{i}]"
        if not isinstance(det, Mapping):
            raise ValueError(f"{where}: expected an object, got {type(det).__name__}")
        for key in ("image_id", "category_id"):
            if not is_int(det.get(key)):
                raise ValueError(f"{where}.{key}: expected an int, got {det.get(key)!r}")
        check_bbox(det.get("bbox"), where)
        if not is_number(det.get("score")):
            raise ValueError(f"{where}.score: expected a finite number, got {det.get('score')!r}")
        out.append(det)
    return out


def _gt_copy(gt: Mapping[str, Any]) -> Dict[str, Any]:
    """The GT dict pycocotools may scribble on, with iscrowd/area filled in; the caller's dict is untouched."""
    annotations = []
    for ann in gt.get("annotations", []):
        ann = dict(ann)
        ann.setdefault("iscrowd", 0)
        if "area" not in ann:
            ann["area"] = float(ann["bbox"][2]) * float(ann["bbox"][3])
        annotations.append(ann)
    categories = gt.get("categories")
    if categories is None:
        ids = sorted({a["category_id"] for a in annotations})
        categories = [{"id": i, "name": CLASS_NAMES.get(i, str(i))} for i in ids]
    return {
        "images": [dict(im) for im in gt["images"]],
        "annotations": annotations,
        "categories": [dict(c) for c in categories],
    }


def _coco(dataset: Dict[str, Any]):
    from pycocotools.coco import COCO

    with quiet_pycocotools(False):
        coco = COCO()
        coco.dataset = dataset
        coco.createIndex()
    return coco


def load_inputs(gt: Union[PathLike, Mapping[str, Any]], predictions: Union[PathLike, Sequence[Mapping[str, Any]]]
                 ) -> Tuple[Dict[str, Any], List[Dict[str, Any]], str]:
    """Validated GT copy (see `_gt_copy`), COCO results list and the GT's name for messages.

    Shared by every evaluation of this package (evaluate_coco, the rescue metric, the error analysis, the
    bootstrap): one set of input checks.

    Raises:
        ValueError: invalid GT or predictions, or predictions for image ids that are not in the GT (a few named).
    """
    if isinstance(gt, Mapping):
        gt_data, gt_name = validate_coco(gt), "ground truth"
    else:
        gt_data, gt_name = load_coco(gt), str(gt)
    results = load_predictions(predictions)
    data = _gt_copy(gt_data)
    image_ids = {im["id"] for im in data["images"]}
    unknown = sorted({d["image_id"] for d in results} - image_ids)
    if unknown:
        few = ", ".join(str(i) for i in unknown[:5]) + (f", ... ({len(unknown)} in all)" if len(unknown) > 5 else "")
        raise ValueError(f"predictions: image id(s) {few} are not in {gt_name} "
                         f"({len({d['image_id'] for d in results})} predicted image ids, {len(image_ids)} GT images)")
    return data, results, gt_name


def coco_category_ids(names: Dict[int, str], protocol: str, categories: Optional[Sequence[int]]) -> List[int]:
    """The evaluated category ids (default: every GT category but 0 for "coco", 1..5 for "seadronessee");
    adds a name to ``names`` for any id it lacks."""
    if categories is None:
        cat_ids = list(TARGET_CLASS_IDS) if protocol == "seadronessee" else sorted(c for c in names if c != 0)
    else:
        cat_ids = sorted({int(c) for c in categories})
    if not cat_ids:
        raise ValueError(f"categories: expected at least one category id to evaluate, got {list(categories or [])}")
    for c in cat_ids:
        names.setdefault(c, CLASS_NAMES.get(c, str(c)))
    return cat_ids


def coco_pair(data: Dict[str, Any], results: Sequence[Mapping[str, Any]]):
    """pycocotools COCO objects of a `_gt_copy` and a results list; detection ``k`` of ``results`` gets id k + 1."""
    dets = []
    for i, det in enumerate(results, start=1):
        x, y, w, h = det["bbox"]
        dets.append({"id": i, "image_id": det["image_id"], "category_id": det["category_id"],
                     "bbox": [x, y, w, h], "score": det["score"], "area": w * h, "iscrowd": 0})
    coco_gt = _coco(data)
    coco_dt = _coco({"images": data["images"], "categories": data["categories"], "annotations": dets})
    return coco_gt, coco_dt


def _altitude_edges(by_altitude: Any) -> Optional[List[float]]:
    if by_altitude is None or by_altitude is False:
        return None
    if by_altitude is True:
        return list(DEFAULT_ALTITUDE_EDGES)
    try:
        edges = [float(e) for e in by_altitude]
    except (TypeError, ValueError):
        raise ValueError(f"by_altitude: expected None, True or increasing finite edges, got {by_altitude!r}") from None
    if not edges or not all(math.isfinite(e) for e in edges) or any(b <= a for a, b in zip(edges, edges[1:])):
        raise ValueError(f"by_altitude: expected None, True or increasing finite edges, got {by_altitude!r}")
    return edges


def altitude_label(altitude: Optional[float], edges: Sequence[float] = DEFAULT_ALTITUDE_EDGES) -> str:
    """The altitude bin of `altitude` (m) for `edges`: "<=0", "0-50" (lower edge open, upper closed), ..., ">150",
    or "unknown" for None (the groups of `evaluate_coco(by_altitude=...)`)."""
    if altitude is None:
        return "unknown"
    i = bisect.bisect_left(edges, altitude)  # altitude in (edges[i-1], edges[i]]
    fmt = lambda e: f"{e:g}"  # noqa: E731
    if i == 0:
        return f"<={fmt(edges[0])}"
    if i == len(edges):
        return f">{fmt(edges[-1])}"
    return f"{fmt(edges[i - 1])}-{fmt(edges[i])}"


def altitude_order(edges: Sequence[float] = DEFAULT_ALTITUDE_EDGES) -> List[str]:
    """Every label `altitude_label` gives for `edges`, low to high, then "unknown"."""
    fmt = lambda e: f"{e:g}"  # noqa: E731
    return ([f"<={fmt(edges[0])}"] + [f"{fmt(a)}-{fmt(b)}" for a, b in zip(edges, edges[1:])]
            + [f">{fmt(edges[-1])}", "unknown"])


# --------------------------------------------------------------------------------------------------
# metrics from a COCOeval's per-image results
# --------------------------------------------------------------------------------------------------
def _subset(E, img_ids: Optional[Sequence[int]] = None):
    """A COCOeval restricted to ``img_ids`` (its evaluate() results reused, ready to accumulate)."""
    if img_ids is None:
        return E
    pe = E._paramsEval
    wanted = set(img_ids)
    img_idx = [i for i, image_id in enumerate(pe.imgIds) if image_id in wanted]
    n_img, n_area = len(pe.imgIds), len(pe.areaRng)
    sub = copy.copy(E)
    sub.params = copy.copy(E.params)
    sub.params.imgIds = [pe.imgIds[i] for i in img_idx]
    sub.params.catIds = list(pe.catIds)
    sub._paramsEval = copy.copy(sub.params)
    sub.evalImgs = [E.evalImgs[k * n_area * n_img + a * n_img + i]
                    for k in range(len(pe.catIds)) for a in range(n_area) for i in img_idx]
    sub.eval, sub.stats = {}, []
    return sub


def _stats(precision: np.ndarray, recall: np.ndarray, params) -> Dict[str, float]:
    """The 12 COCOeval.summarize() stats plus AP50 per area, from precision [T,R,K,A,M] / recall [T,K,A,M]
    already restricted to the wanted categories (axis K)."""
    area = {label: i for i, label in enumerate(params.areaRngLbl)}
    max_dets = list(params.maxDets)
    m_last = len(max_dets) - 1
    t50 = int(np.flatnonzero(np.isclose(params.iouThrs, 0.5))[0])
    t75 = int(np.flatnonzero(np.isclose(params.iouThrs, 0.75))[0])
    a_all = area["all"]
    out = {
        "AP": mean_defined(precision[:, :, :, a_all, m_last]),
        "AP50": mean_defined(precision[t50, :, :, a_all, m_last]),
        "AP75": mean_defined(precision[t75, :, :, a_all, m_last]),
    }
    for name in ("small", "medium", "large"):
        out[f"AP_{name}"] = mean_defined(precision[:, :, :, area[name], m_last])
    for m, det in enumerate(max_dets):
        out[f"AR{det}"] = mean_defined(recall[:, :, a_all, m])
    for name in ("small", "medium", "large"):
        out[f"AR_{name}"] = mean_defined(recall[:, :, area[name], m_last])
    for name in ("small", "medium", "large"):
        out[f"AP50_{name}"] = mean_defined(precision[t50, :, :, area[name], m_last])
    return out


def _metrics(E, protocol: str, cat_ids: Sequence[int], names: Mapping[int, str], num_gt: Mapping[int, int],
             official: bool, verbose: bool) -> Dict[str, Any]:
    """Accumulate ``E`` and compute the protocol's metrics and the per-class table.

    ``official``: for the "seadronessee" protocol, average AP/AP50/AP75/AR1/AR10 over all categories with
    -1 for those without ground truth, as the organisers' script; otherwise over the defined values only.
    """
    with quiet_pycocotools(verbose):
        E.accumulate()
        if verbose:
            E.summarize()
    precision, recall = E.eval["precision"], E.eval["recall"]
    per_cat = [_stats(precision[:, :, k:k + 1], recall[:, k:k + 1], E.params) for k in range(len(cat_ids))]
    if protocol == "coco":
        result = _stats(precision, recall, E.params)
    else:
        result = {}
        for key in METRIC_KEYS:
            values = np.array([s[key] for s in per_cat], dtype=np.float64)
            result[key] = float(values.mean()) if official and key in _OFFICIAL_KEYS else mean_defined(values)
    result["per_class"] = {
        names[c]: {**{key: s[key] for key in _PER_CLASS_KEYS}, "num_gt": int(num_gt.get(c, 0))}
        for c, s in zip(cat_ids, per_cat)
    }
    absent = [names[c] for c in cat_ids if not num_gt.get(c, 0)]
    if absent:
        result["absent_classes"] = absent
    return result


# --------------------------------------------------------------------------------------------------
# public entry point
# --------------------------------------------------------------------------------------------------
def evaluate_coco(
    gt: Union[PathLike, Mapping[str, Any]],
    predictions: Union[PathLike, Sequence[Mapping[str, Any]]],
    protocol: str = "coco",
    by_altitude: Union[None, bool, Sequence[float]] = None,
    by_source: bool = False,
    categories: Optional[Sequence[int]] = None,
    altitude_from_filename: bool = False,
    verbose: bool = False,
    max_fppi: float = 1.0,
) -> Dict[str, Any]:
    """Evaluate bbox predictions against COCO ground truth (see the module docstring for definitions).

    Args:
        gt: ground-truth COCO path or dict (validated; never modified).
        predictions: COCO results JSON path or list, or detector outputs
            (dicts with ``image_id``, ``boxes`` xyxy, ``scores``, ``labels``). May be empty (all metrics 0
            where ground truth exists).
        protocol: ``"coco"`` or ``"seadronessee"`` (the official per-category average).
        by_altitude: None, True (edges 0, 50, 100, 150) or increasing edges: the metrics per (low, high]
            altitude bin, plus ``<=first`` when such images exist, ``>last`` and ``unknown``.
        by_source: also per ``source`` (e.g. SeaDronesSee drone name) and per guessed camera preset.
        categories: category ids to evaluate; default every GT category but 0 ("coco"), 1..5 ("seadronessee").
        altitude_from_filename: read MOBDrone-style altitudes from file names when meta has none.
        verbose: let pycocotools print its progress and summaries.
        max_fppi: false alarms per image allowed by the rescue metric (default 1).

    Returns:
        dict with ``protocol``, ``categories``, ``num_images``, ``num_gt``, ``num_predictions``,
        ``num_predictions_evaluated`` (those of evaluated categories), the :data:`METRIC_KEYS`, ``per_class``
        (name -> AP, AP50, AP75, AR100, AP50_small, num_gt) and, when asked, ``by_altitude``, ``by_source``,
        ``by_camera`` (label -> the same metrics plus ``num_images`` and ``num_gt``). When category 1 (swimmer)
        is evaluated, the rescue metric (maritime_sod.eval.rescue): ``swimmer_recall_at_1fppi`` (the key names
        ``max_fppi``, e.g. ``swimmer_recall_at_0.5fppi``; -1 without swimmer ground truth) and ``rescue``
        (recall, threshold, fppi, num_gt, num_images, num_true_positives, num_false_alarms, max_fppi, iou).

    Raises:
        ValueError: unknown protocol, invalid GT or predictions, or predictions for image ids that are
            not in the ground truth (a few of them named).
    """
    from pycocotools.cocoeval import COCOeval

    from .rescue import SWIMMER_ID, check_max_fppi, rescue_block, rescue_key

    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol: expected one of {list(PROTOCOLS)}, got {protocol!r}")
    max_fppi = check_max_fppi(max_fppi)
    edges = _altitude_edges(by_altitude)
    data, results, gt_name = load_inputs(gt, predictions)
    image_ids = {im["id"] for im in data["images"]}
    names = {c["id"]: str(c.get("name", c["id"])) for c in data["categories"]}
    cat_ids = coco_category_ids(names, protocol, categories)

    coco_gt, coco_dt = coco_pair(data, results)
    E = COCOeval(coco_gt, coco_dt, "bbox")
    E.params.catIds = cat_ids
    with quiet_pycocotools(verbose):
        E.evaluate()

    wanted = set(cat_ids)
    gt_cats = [(a["image_id"], a["category_id"]) for a in data["annotations"]
               if a["category_id"] in wanted and not a["iscrowd"]]

    def block(img_ids: Optional[Sequence[int]]) -> Dict[str, Any]:
        subset_ids = set(img_ids) if img_ids is not None else image_ids
        num_gt = Counter(c for i, c in gt_cats if i in subset_ids)
        out = {"num_images": len(subset_ids), "num_gt": int(sum(num_gt.values()))}
        out.update(_metrics(_subset(E, img_ids), protocol, cat_ids, names, num_gt,
                            official=img_ids is None, verbose=verbose and img_ids is None))
        return out

    overall = block(None)
    if protocol == "seadronessee" and "absent_classes" in overall:
        warnings.warn(f"{gt_name}: no ground truth for {', '.join(overall['absent_classes'])}: as in the official "
                      "SeaDronesSee script, each counts as -1 in the averaged AP, AP50, AP75, AR1, AR10",
                      stacklevel=2)
    result: Dict[str, Any] = {
        "protocol": protocol,
        "categories": cat_ids,
        "num_images": overall.pop("num_images"),
        "num_gt": overall.pop("num_gt"),
        "num_predictions": len(results),
        "num_predictions_evaluated": sum(1 for d in results if d["category_id"] in wanted),
    }
    result.update(overall)
    if SWIMMER_ID in cat_ids:
        rescue = rescue_block(data, results, max_fppi)
        result[rescue_key(max_fppi)] = rescue["recall"]
        result["rescue"] = rescue

    images = data["images"]
    if edges is not None:
        labels = [altitude_label(read_altitude(im, from_filename=altitude_from_filename), edges) for im in images]
        result["by_altitude"] = _groups(images, labels, altitude_order(edges), block, keep_empty=True)
    if by_source:
        sources = [read_source(im) or "unknown" for im in images]
        result["by_source"] = _groups(images, sources, sorted(set(sources)), block)
        cameras = []
        for im, source in zip(images, sources):
            cam = camera_for_image(int(im.get("parent_width", im["width"])), int(im.get("parent_height", im["height"])),
                                   None if source == "unknown" else source)
            cameras.append(cam.name if cam is not None else "unknown")
        result["by_camera"] = _groups(images, cameras, sorted(set(cameras)), block)
    return result


def _groups(images, labels: Sequence[str], order: Sequence[str], block, keep_empty: bool = False) -> Dict[str, Any]:
    members: Dict[str, List[int]] = {label: [] for label in order}
    for im, label in zip(images, labels):
        members.setdefault(label, []).append(im["id"])
    out = {}
    for label, ids in members.items():
        # Leading "<=first" bin only when it has images; the regular bins always appear.
        if ids or (keep_empty and not label.startswith("<=")):
            out[label] = block(ids)
    return out


# --------------------------------------------------------------------------------------------------
# text output
# --------------------------------------------------------------------------------------------------
_TABLE_COLUMNS: Tuple[str, ...] = ("AP", "AP50", "AP75", "AP50_small", "AP50_medium", "AP50_large", "AR100")


def _cell(value: Optional[float]) -> str:
    if value is None:
        return ""
    return "-" if value < 0 else f"{value:.4f}"


def format_metrics(result: Mapping[str, Any]) -> str:
    """A readable table of an :func:`evaluate_coco` result ("-" marks undefined values)."""
    head = f"{'':30s} " + " ".join(f"{c:>11s}" for c in _TABLE_COLUMNS) + f" {'images':>7s} {'gt':>7s}"
    lines = [f"protocol: {result['protocol']}   categories: {result['categories']}   "
             f"predictions: {result['num_predictions']} ({result['num_predictions_evaluated']} evaluated)", head]

    def row(name: str, metrics: Mapping[str, Any], images: Any = "", gt: Any = "") -> str:
        cells = " ".join(f"{_cell(metrics.get(c)):>11s}" for c in _TABLE_COLUMNS)
        return f"{name[:30]:30s} {cells} {str(images):>7s} {str(gt):>7s}"

    lines.append(row("all", result, result["num_images"], result["num_gt"]))
    for name, metrics in result["per_class"].items():
        lines.append(row(f"  class {name}", metrics, "", metrics.get("num_gt", "")))
    for key, title in (("by_altitude", "altitude (m)"), ("by_source", "source"), ("by_camera", "camera")):
        if key in result:
            lines.append(f"{title}:")
            for label, metrics in result[key].items():
                lines.append(row(f"  {label}", metrics, metrics["num_images"], metrics["num_gt"]))
    if "rescue" in result:
        lines.append(format_rescue(result["rescue"]))
    return "\n".join(lines)


def format_rescue(rescue: Mapping[str, Any]) -> str:
    """One line for the rescue metric (a `recall_at_fppi` dict), e.g.
    "swimmer recall at <= 1 false alarm / image (IoU 0.5): 0.8000 (score >= 0.412, 0.95 false alarms / image,
    40 of 50 swimmers, 38 images)"."""
    name = CLASS_NAMES.get(int(rescue.get("category_id", 1)), str(rescue.get("category_id")))
    head = f"{name} recall at <= {rescue['max_fppi']:g} false alarm / image (IoU {rescue['iou']:g}): "
    if rescue["num_gt"] == 0:
        return head + f"- (no {name} ground truth, {rescue['num_images']} images)"
    where = ("no detection fits the budget" if rescue["threshold"] is None
             else f"score >= {rescue['threshold']:.3f}, {rescue['fppi']:.2f} false alarms / image")
    return (head + f"{rescue['recall']:.4f} ({where}, {rescue['num_true_positives']} of {rescue['num_gt']} "
            f"{name}s, {rescue['num_images']} images)")
