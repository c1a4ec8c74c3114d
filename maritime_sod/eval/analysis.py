"""Error analysis: the COCO analysis tool's PR curves (thesis Figure 4.1) and false positives counted by cause.

PR curves (`analyze_errors`)
----------------------------
As the COCO API's `analyze()` (Hoiem-style analysis; cocoapi CocoEval.m, and its Python port in the common
detection toolboxes' coco_error_analysis), on top of pycocotools' COCOeval with 100 detections per image and
category, per class and per COCO area range (all, small < 32², medium, large > 96²):

* C75, C50: precision-recall at IoU .75 and .50 (area under the curve = AP75, AP50 of evaluate_coco);
* Loc: at IoU .10: localisation errors ignored, duplicate detections still false positives;
* Sim: Loc after supercategory false positives are removed: ground-truth boxes of the *other* classes of the
  same supercategory are given the class and made ignore (crowd) regions, so a detection on them is neither a
  true nor a false positive (pycocotools' crowd IoU, intersection over the detection's area, >= .10);
* Oth: the same with the boxes of every other class (all class confusions removed);
* BG: all background false positives removed: precision 1 wherever Oth's precision is > 0 (up to Oth's recall);
* FN: all remaining errors (missed objects) removed: precision 1 everywhere.

The area under each curve is its AP: the mean over the 101 recall thresholds and over the classes that have
ground truth in that area range (the tool sets absent classes to 0 instead; here they are left out, as in
evaluate_coco, so C50 equals evaluate_coco's AP50). "Other classes" means every other category of the ground
truth, category 0 ("ignored") included, as the tool does. All maritime_sod classes share the supercategory
"maritime" (maritime_sod.classes.coco_categories), so Sim equals Oth here, as in the thesis (its annotations had
one supercategory too); `ErrorAnalysis.note` says so.

False positives by cause (`false_positive_causes`)
--------------------------------------------------
Each detection with score >= the threshold is judged by COCO's greedy class-aware matching at IoU .5
(maritime_sod.eval.matching: every detection, no cap of 100). Each false positive gets the first cause that applies:

1. "duplicate": IoU >= .5 with a ground-truth box of its class (which greedy matching gave to a higher-scored
   detection);
2. "wrong class": IoU >= .5 with a ground-truth box of another class;
3. "distractor:<kind>": IoU >= .5 or IoS (intersection over the smaller box) >= .5 with a non-target item the
   synthetic renderer drew (image entry `distractors`: COCO bbox and kind; the one with the largest max(IoU, IoS));
4. "part of object": at least half of the detection lies inside a ground-truth box of any class (intersection over
   the detection's area >= .5) but no IoU reaches .5, e.g. a part box inside a boat;
5. "poor localisation": IoU in [.1, .5) with a ground-truth box of any class (a box around or shifted off an
   object that is not inside it);
6. "background (glitter/whitecap sea)" when the image's `sea_condition` (image entry or its meta) is one of
   `GLITTER_LIKE_SEA` (the renderer's sun-glitter and whitecap conditions), else "background".

Causes 1-2 come first: a box on a real object is explained by that object before any nearby debris.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from maritime_sod.classes import CLASS_NAMES
from maritime_sod.tiling.boxes import box_area, box_ios, box_iou, xywh_to_xyxy

from .coco_eval import PathLike, coco_category_ids, coco_pair, load_inputs, mean_defined, quiet_pycocotools
from .matching import FALSE_POSITIVE, IGNORED, TRUE_POSITIVE, coco_match

__all__ = ["ERROR_TYPES", "AREAS", "ErrorAnalysis", "analyze_errors", "false_positive_causes", "FP_CAUSES",
           "GLITTER_LIKE_SEA"]

#: The curves of the COCO analysis tool, in its order.
ERROR_TYPES: Tuple[str, ...] = ("C75", "C50", "Loc", "Sim", "Oth", "BG", "FN")
#: COCO area ranges, in pycocotools' order.
AREAS: Tuple[str, ...] = ("all", "small", "medium", "large")
#: Sea conditions of the synthetic renderer whose background false positives are reported apart: sun glitter and
#: whitecaps (maritime_sod.data.synthetic.sea: "glitter", and "greygreen_foam" with the largest foam cover).
GLITTER_LIKE_SEA: Tuple[str, ...] = ("glitter", "greygreen_foam")
#: The false-positive causes, in the order they are tried ("distractor:<kind>" one per distractor kind).
FP_CAUSES: Tuple[str, ...] = ("duplicate", "wrong class", "distractor:<kind>", "part of object", "poor localisation",
                              "background (glitter/whitecap sea)", "background")


@dataclass
class ErrorAnalysis:
    """The curves of `analyze_errors`.

    Attributes:
        precision (ndarray[7, R, K, A]): interpolated precision per curve (ERROR_TYPES), recall threshold (R = 101),
            class and area range (AREAS); -1 where the class has no ground truth in that area range.
        recall_thresholds (ndarray[R]).
        categories (list of int), names (list of str): the classes (axis K).
        supercategories (dict): class id -> supercategory ("" when the ground truth gives none).
        note (str): how to read Sim here (e.g. all classes share one supercategory: Sim = Oth).
    """

    precision: np.ndarray
    recall_thresholds: np.ndarray
    categories: List[int]
    names: List[str]
    supercategories: Dict[int, str] = field(default_factory=dict)
    note: str = ""

    def _index(self, error_type: str, area: str, category: Optional[int]) -> Tuple[int, int, Optional[int]]:
        if error_type not in ERROR_TYPES:
            raise ValueError(f"error_type: expected one of {list(ERROR_TYPES)}, got {error_type!r}")
        if area not in AREAS:
            raise ValueError(f"area: expected one of {list(AREAS)}, got {area!r}")
        k = None
        if category is not None:
            if category not in self.categories:
                raise ValueError(f"category: expected one of {self.categories}, got {category!r}")
            k = self.categories.index(category)
        return ERROR_TYPES.index(error_type), AREAS.index(area), k

    def ap(self, error_type: str, area: str = "all", category: Optional[int] = None) -> float:
        """Area under a curve: mean precision over recall thresholds and the classes with ground truth (or one
        class); -1 when none has ground truth in that area range."""
        t, a, k = self._index(error_type, area, category)
        p = self.precision[t, :, :, a] if k is None else self.precision[t, :, k:k + 1, a]
        return mean_defined(p)

    def curve(self, error_type: str, area: str = "all", category: Optional[int] = None) -> np.ndarray:
        """Precision at each recall threshold, ndarray[R] (mean over the classes with ground truth; all -1 if none)."""
        t, a, k = self._index(error_type, area, category)
        p = self.precision[t, :, :, a] if k is None else self.precision[t, :, k:k + 1, a]
        defined = p[0] > -1
        return p[:, defined].mean(axis=1) if defined.any() else -np.ones(p.shape[0])

    def to_dict(self, curves: bool = True) -> Dict[str, Any]:
        """JSON-ready summary: AP per curve and area (overall and per class), the curves when asked."""
        out: Dict[str, Any] = {
            "types": list(ERROR_TYPES), "areas": list(AREAS), "note": self.note,
            "ap": {area: {t: round(self.ap(t, area), 4) for t in ERROR_TYPES} for area in AREAS},
            "per_class": {name: {area: {t: round(self.ap(t, area, c), 4) for t in ERROR_TYPES} for area in AREAS}
                          for c, name in zip(self.categories, self.names)},
        }
        if curves:
            out["recall_thresholds"] = [round(float(r), 2) for r in self.recall_thresholds]
            out["curves"] = {area: {t: [round(float(v), 4) for v in self.curve(t, area)] for t in ERROR_TYPES}
                             for area in AREAS}
        return out


def _precision(data: Dict[str, Any], results: Sequence[Mapping[str, Any]], cat_ids: Sequence[int],
               iou_thresholds: Sequence[float]) -> Tuple[np.ndarray, np.ndarray]:
    """COCOeval precision [T, R, K, A] at maxDets 100 and the recall thresholds."""
    from pycocotools.cocoeval import COCOeval

    coco_gt, coco_dt = coco_pair(data, results)
    E = COCOeval(coco_gt, coco_dt, "bbox")
    E.params.catIds = list(cat_ids)
    E.params.iouThrs = np.array(iou_thresholds, dtype=np.float64)
    E.params.maxDets = [100]
    with quiet_pycocotools(False):
        E.evaluate()
        E.accumulate()
    return E.eval["precision"][..., 0], np.asarray(E.params.recThrs)


def _collapsed(data: Dict[str, Any], cat_ids: Sequence[int], group: Mapping[int, set]) -> Dict[str, Any]:
    """A GT copy in which, for every class k, each box of a category in ``group[k]`` also appears as a crowd
    (ignore) box of class k: per class, exactly the tool's relabelled ground truth (COCOeval evaluates each
    category on its own, so one copy serves every class)."""
    annotations = list(data["annotations"])
    next_id = max((int(a["id"]) for a in annotations), default=0) + 1
    extra = []
    for k in cat_ids:
        for a in data["annotations"]:
            if a["category_id"] != k and a["category_id"] in group[k]:
                extra.append({**a, "id": next_id, "category_id": k, "iscrowd": 1, "ignore": 1})
                next_id += 1
    categories = list(data["categories"])
    known = {c["id"] for c in categories}
    categories += [{"id": k, "name": str(k)} for k in cat_ids if k not in known]
    return {"images": data["images"], "annotations": annotations + extra, "categories": categories}


def analyze_errors(
    gt: Union[PathLike, Mapping[str, Any]],
    predictions: Union[PathLike, Sequence[Mapping[str, Any]]],
    categories: Optional[Sequence[int]] = None,
) -> ErrorAnalysis:
    """The COCO analysis tool's curves C75, C50, Loc, Sim, Oth, BG, FN (module docstring).

    Args:
        gt: ground-truth COCO path or dict (never modified).
        predictions: COCO results path or list, or detector outputs.
        categories: the classes to analyse (default: every GT category but 0).

    Returns:
        ErrorAnalysis.

    Raises:
        ValueError: invalid inputs (see evaluate_coco).
    """
    data, results, _ = load_inputs(gt, predictions)
    names = {c["id"]: str(c.get("name", c["id"])) for c in data["categories"]}
    cat_ids = coco_category_ids(names, "coco", categories)
    supercat = {int(c["id"]): str(c.get("supercategory", "") or "") for c in data["categories"]}
    present = {a["category_id"] for a in data["annotations"]}
    sim_group = {k: {c for c in present if supercat.get(c) and supercat.get(c) == supercat.get(k)} for k in cat_ids}
    oth_group = {k: set(present) for k in cat_ids}

    base, rec = _precision(data, results, cat_ids, [0.75, 0.5, 0.1])  # [3, R, K, A]
    oth = _precision(_collapsed(data, cat_ids, oth_group), results, cat_ids, [0.1])[0][0]
    same = all(sim_group[k] - {k} == oth_group[k] - {k} for k in cat_ids)
    sim = oth if same else _precision(_collapsed(data, cat_ids, sim_group), results, cat_ids, [0.1])[0][0]
    undefined = base[1] == -1  # [R, K, A]: class without ground truth in that area range (the same at every IoU)
    ps = np.concatenate([base, sim[None], oth[None], np.zeros((2,) + base.shape[1:])], axis=0)
    ps[ps == -1] = 0  # as the tool, then BG and FN filled in; undefined entries restored to -1 below
    ps[5] = ps[4] > 0
    ps[6] = 1.0
    ps[:, undefined] = -1.0

    groups = sorted({supercat.get(k, "") for k in cat_ids})
    if same and len(groups) == 1 and groups[0]:
        note = (f"all classes share the supercategory {groups[0]!r}: Sim (supercategory confusions removed) "
                "equals Oth (all class confusions removed), as in the thesis's Figure 4.1")
    elif same:
        note = "no two classes share a supercategory that the other classes lack: Sim equals Oth"
    else:
        note = "Sim removes confusions within each supercategory, Oth all class confusions"
    return ErrorAnalysis(precision=ps, recall_thresholds=rec, categories=list(cat_ids),
                         names=[names.get(k, CLASS_NAMES.get(k, str(k))) for k in cat_ids],
                         supercategories={k: supercat.get(k, "") for k in cat_ids}, note=note)


# --------------------------------------------------------------------------------------------------
# false positives by cause
# --------------------------------------------------------------------------------------------------
def _sea_condition(image: Mapping[str, Any]) -> Optional[str]:
    cond = image.get("sea_condition")
    if cond is None and isinstance(image.get("meta"), Mapping):
        cond = image["meta"].get("sea_condition")
    return None if cond is None else str(cond)


def _thresholds(score_threshold: Union[float, Mapping[Any, float]], cat_ids: Sequence[int],
                names: Mapping[int, str]) -> Dict[int, float]:
    """Per-class thresholds from a number or a mapping (class id, its str, or name -> threshold)."""
    def check(value: Any, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not np.isfinite(value):
            raise ValueError(f"{where}: expected a finite number, got {value!r}")
        return float(value)

    if isinstance(score_threshold, Mapping):
        by_name = {v: k for k, v in names.items()}
        out = {}
        for key, value in score_threshold.items():
            cid = by_name.get(key, None)
            if cid is None:
                try:
                    cid = int(key)
                except (TypeError, ValueError):
                    raise ValueError(f"score_threshold: expected class ids or names as keys, got {key!r}") from None
            out[cid] = check(value, f"score_threshold[{key!r}]")
        missing = [c for c in cat_ids if c not in out]
        if missing:
            raise ValueError(f"score_threshold: expected a threshold for every class {list(cat_ids)}, "
                             f"missing {missing}")
        return out
    value = check(score_threshold, "score_threshold")
    return {c: value for c in cat_ids}


def false_positive_causes(
    gt: Union[PathLike, Mapping[str, Any]],
    predictions: Union[PathLike, Sequence[Mapping[str, Any]]],
    score_threshold: Union[float, Mapping[Any, float]] = 0.3,
    categories: Optional[Sequence[int]] = None,
    glitter_like: Sequence[str] = GLITTER_LIKE_SEA,
) -> Dict[str, Any]:
    """Count the confident false positives by cause (module docstring for the causes and their order).

    Args:
        gt: ground-truth COCO path or dict; image entries may carry `distractors` ([{bbox [x, y, w, h], kind}])
            and `sea_condition` (the synthetic renderer writes both).
        predictions: COCO results path or list, or detector outputs.
        score_threshold: detections with score >= this are counted; a number, or a mapping class id / name ->
            threshold (e.g. a per-class operating threshold).
        categories: evaluated classes (default: every GT category but 0).
        glitter_like: sea conditions whose background false positives are reported apart.

    Returns:
        dict with `score_threshold`, `num_detections` (counted: evaluated classes, score >= threshold),
        `num_true_positives`, `num_false_positives`, `num_ignored` (on crowd regions), `causes` (cause -> count,
        most frequent first), `by_class` (class name -> cause -> count) and `images_with_distractor_metadata`.

    Raises:
        ValueError: invalid inputs, a threshold that is not a finite number.
    """
    m = coco_match(gt, predictions, categories=categories, iou=0.5)
    data = m.data
    names = {c["id"]: str(c.get("name", c["id"])) for c in data["categories"]}
    thresholds = _thresholds(score_threshold, m.categories, names)
    glitter_like = set(glitter_like)
    thr = np.array([thresholds.get(int(c), np.inf) for c in m.labels], dtype=np.float64)
    counted = (m.status != -2) & (m.scores >= thr)
    fp = np.flatnonzero(counted & (m.status == FALSE_POSITIVE))

    gts: Dict[int, List[Mapping[str, Any]]] = {}
    for a in data["annotations"]:
        gts.setdefault(a["image_id"], []).append(a)
    images = {im["id"]: im for im in data["images"]}
    causes: Dict[str, int] = {}
    by_class: Dict[str, Dict[str, int]] = {}
    for image_id in np.unique(m.image_ids[fp]).tolist():
        rows = fp[m.image_ids[fp] == image_id]
        det = xywh_to_xyxy(torch.tensor([m.results[i]["bbox"] for i in rows], dtype=torch.float64))
        anns = gts.get(image_id, [])
        g = xywh_to_xyxy(torch.tensor([a["bbox"] for a in anns], dtype=torch.float64).reshape(-1, 4))
        g_cls = np.array([a["category_id"] for a in anns], dtype=np.int64)
        g_crowd = np.array([bool(a.get("iscrowd", 0)) for a in anns], dtype=bool)
        iou = box_iou(det, g).numpy()
        inter_over_det = (_inter(det, g) / box_area(det)[:, None].clamp_min(1e-12)).numpy()
        distractors = images[image_id].get("distractors") or []
        if distractors:
            d = xywh_to_xyxy(torch.tensor([x["bbox"] for x in distractors], dtype=torch.float64).reshape(-1, 4))
            d_score = torch.maximum(box_iou(det, d), box_ios(det, d)).numpy()
        background = ("background (glitter/whitecap sea)" if _sea_condition(images[image_id]) in glitter_like
                      else "background")
        for j, i in enumerate(rows.tolist()):
            c = int(m.labels[i])
            same, other = (g_cls == c) & ~g_crowd, g_cls != c
            if (iou[j][same] >= 0.5).any():
                cause = "duplicate"
            elif (iou[j][other] >= 0.5).any():
                cause = "wrong class"
            elif distractors and d_score[j].max() >= 0.5:
                cause = f"distractor:{distractors[int(d_score[j].argmax())].get('kind', 'unknown')}"
            elif (inter_over_det[j] >= 0.5).any():
                cause = "part of object"
            elif (iou[j] >= 0.1).any():
                cause = "poor localisation"
            else:
                cause = background
            causes[cause] = causes.get(cause, 0) + 1
            per = by_class.setdefault(names.get(c, str(c)), {})
            per[cause] = per.get(cause, 0) + 1
    order = lambda d: dict(sorted(d.items(), key=lambda kv: (-kv[1], kv[0])))  # noqa: E731
    return {
        "score_threshold": (dict(sorted((names.get(k, str(k)), v) for k, v in thresholds.items()))
                            if isinstance(score_threshold, Mapping) else float(score_threshold)),
        "num_detections": int(counted.sum()),
        "num_true_positives": int((counted & (m.status == TRUE_POSITIVE)).sum()),
        "num_false_positives": int(fp.size),
        "num_ignored": int((counted & (m.status == IGNORED)).sum()),
        "causes": order(causes),
        "by_class": {k: order(v) for k, v in sorted(by_class.items())},
        "images_with_distractor_metadata": sum(1 for im in data["images"] if "distractors" in im),
    }


def _inter(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise intersection areas [N, M]."""
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    return ((rb - lt).clamp_min(0)).prod(dim=-1)
