"""The rescue metric: swimmer recall at <= 1 false alarm per image.

Definition (`recall_at_fppi`, defaults category 1 = swimmer in maritime_sod.classes, max_fppi 1, IoU 0.5):

1. Take every detection labelled with the category, over all images, and judge it with COCO's greedy matching
   (maritime_sod.eval.matching): in decreasing score order a detection is a true positive when it matches a
   not yet matched ground-truth box of the category with IoU >= 0.5, ignored when its best match is a crowd /
   ignore region of the category (as COCO ignores it: neither hit nor false alarm), and a false alarm otherwise.
   There is no cap of 100 detections per image: every box counts.
2. A score threshold s keeps the detections with score >= s. Because greedy matching by score is
   prefix-consistent, the hits TP(s) and false alarms FA(s) of the kept set are the counts above among them.
3. FPPI(s) = FA(s) / number of images (all images of the ground truth, with or without the category).
   The operating threshold is the lowest detection score s with FPPI(s) <= max_fppi (ties: all detections of
   equal score are kept or dropped together); recall = TP(s) / number of non-crowd ground-truth boxes of the
   category. Since TP grows as s falls, this is the highest recall reachable within the false-alarm budget.
   When even the highest-scored detections exceed the budget (or there are none), nothing is kept: recall 0,
   FPPI 0, threshold None.

Class-aware by choice: only detections labelled with the category can be hits or false alarms. A swimmer box on
a boat (or on empty sea) is a false alarm; a boat box on a swimmer is neither a hit nor a swimmer false alarm
(the swimmer stays missed). Counting other classes' boxes at swimmer-free places as swimmer alarms would mix
alerts an operator reads separately ("person in water" against "vessel"); their own cost shows in their AP.
"""
from __future__ import annotations

from typing import Any, Dict, Mapping, Sequence, Union

import numpy as np

from maritime_sod.classes import CLASS_IDS

from .coco_eval import PathLike
from ..validation import check_int, check_number
from .matching import FALSE_POSITIVE, TRUE_POSITIVE, MatchResult, check_iou, coco_match

__all__ = ["recall_at_fppi", "recall_at_fppi_interval", "rescue_key", "SWIMMER_ID"]

#: The class the rescue metric is about.
SWIMMER_ID: int = CLASS_IDS["swimmer"]


def rescue_key(max_fppi: float = 1.0, category_name: str = "swimmer") -> str:
    """The result key of the metric, e.g. "swimmer_recall_at_1fppi" (max_fppi 1) or "..._at_0.5fppi"."""
    return f"{category_name}_recall_at_{max_fppi:g}fppi"


def check_max_fppi(max_fppi: Any) -> float:
    """A false-alarm budget per image: a finite number >= 0, as a float."""
    return check_number("max_fppi", max_fppi, 0.0, what="a finite number >= 0 (false alarms per image)")


def _operating_point(scores: np.ndarray, is_tp: np.ndarray, is_fa: np.ndarray, num_gt: int, num_images: int,
                     max_fppi: float) -> Dict[str, Any]:
    """The lowest-threshold operating point within the budget, from the judged detections of one category.

    Args:
        scores (ndarray[D]): detection scores.
        is_tp (ndarray[D] bool), is_fa (ndarray[D] bool): verdicts (ignored detections are neither).
    """
    out = {"recall": -1.0 if num_gt == 0 else 0.0, "threshold": None, "fppi": 0.0, "num_gt": int(num_gt),
           "num_images": int(num_images), "num_true_positives": 0, "num_false_alarms": 0}
    if scores.size == 0 or num_images == 0:
        return out
    order = np.argsort(-scores, kind="mergesort")
    s = scores[order]
    tp = np.cumsum(is_tp[order])
    fa = np.cumsum(is_fa[order])
    last_of_tie = np.flatnonzero(np.append(s[1:] != s[:-1], True))  # a threshold keeps whole ties
    ok = last_of_tie[fa[last_of_tie] / num_images <= max_fppi]
    if ok.size == 0:
        return out
    j = int(ok[-1])
    out.update(threshold=float(s[j]), fppi=float(fa[j]) / num_images, num_true_positives=int(tp[j]),
               num_false_alarms=int(fa[j]))
    if num_gt:
        out["recall"] = float(tp[j]) / num_gt
    return out


def _from_matches(m: MatchResult, category_id: int, max_fppi: float) -> Dict[str, Any]:
    sel = m.labels == category_id
    return _operating_point(m.scores[sel], m.status[sel] == TRUE_POSITIVE, m.status[sel] == FALSE_POSITIVE,
                            m.num_gt.get(category_id, 0), m.num_images, max_fppi)


def _check_args(category_id: Any, max_fppi: Any, iou: Any) -> tuple:
    """(category id as int, max_fppi, iou), checked as `recall_at_fppi` documents."""
    if isinstance(category_id, bool) or not isinstance(category_id, (int, np.integer)):
        raise ValueError(f"category_id: expected an int class id, got {category_id!r}")
    return int(category_id), check_max_fppi(max_fppi), check_iou(iou)


def recall_at_fppi(
    gt: Union[PathLike, Mapping[str, Any]],
    predictions: Union[PathLike, Sequence[Mapping[str, Any]]],
    category_id: int = SWIMMER_ID,
    max_fppi: float = 1.0,
    iou: float = 0.5,
) -> Dict[str, Any]:
    """Recall of one class at the lowest score threshold with at most `max_fppi` false alarms per image.

    See the module docstring for the exact definition (class-aware, COCO greedy matching, crowd ignored).

    Args:
        gt: ground-truth COCO path or dict.
        predictions: COCO results path or list, or detector outputs.
        category_id: the class (default 1, swimmer).
        max_fppi: false alarms per image allowed (>= 0).
        iou: IoU a hit needs, in (0, 1].

    Returns:
        dict with `recall` (TP / num_gt; -1 when the class has no ground truth), `threshold` (the lowest kept
        score; None when nothing fits the budget), `fppi` (false alarms per image there), `num_gt`, `num_images`,
        `num_true_positives`, `num_false_alarms`, and the arguments `category_id`, `max_fppi`, `iou`.

    Raises:
        ValueError: bad inputs, `max_fppi` negative or not finite, `iou` outside (0, 1], `category_id` not an int.
    """
    cid, max_fppi, iou = _check_args(category_id, max_fppi, iou)
    m = coco_match(gt, predictions, categories=[cid], iou=iou)
    return {**_from_matches(m, cid, max_fppi), "category_id": cid, "max_fppi": max_fppi, "iou": iou}


def recall_at_fppi_interval(
    gt: Union[PathLike, Mapping[str, Any]],
    predictions: Union[PathLike, Sequence[Mapping[str, Any]]],
    category_id: int = SWIMMER_ID,
    max_fppi: float = 1.0,
    iou: float = 0.5,
    num_samples: int = 200,
    seed: int = 0,
    level: float = 0.95,
) -> Dict[str, Any]:
    """A bootstrap interval over images of `recall_at_fppi`: how much the rescue metric of a test set of this size
    moves with the images drawn.

    The detections are judged once (COCO matching is per image); each resample draws the images with replacement
    (`maritime_sod.eval.stats.bootstrap_indices`, duplicates counted: an image drawn twice brings its boxes, hits,
    false alarms and ground truth twice), and its operating point is found as in `recall_at_fppi` with the
    resample's image count and ground-truth count. Resamples without ground truth of the class are left out.

    Args:
        gt, predictions, category_id, max_fppi, iou: as `recall_at_fppi`.
        num_samples: resamples (>= 1); seed: of the draws; level: of the central percentile interval, in (0, 1).

    Returns:
        dict with `recall` (of the set as given), `low`, `high` (the interval; NaN when no resample has ground
        truth), `mean` (of the resamples), `num_samples` (those with ground truth), `seed`, `level`.
    """
    from .stats import bootstrap_indices, percentile_interval

    cid, max_fppi, iou = _check_args(category_id, max_fppi, iou)
    level = check_number("level", level, 0.0, 1.0, low_open=True, high_open=True)
    check_int("num_samples", num_samples, 1)
    m = coco_match(gt, predictions, categories=[cid], iou=iou)
    point = _from_matches(m, cid, max_fppi)
    images = [int(im["id"]) for im in m.data["images"]]
    out = {"recall": point["recall"], "low": float("nan"), "high": float("nan"), "mean": float("nan"),
           "num_samples": 0, "seed": int(seed), "level": float(level)}
    if not images:
        return out
    position = {image_id: k for k, image_id in enumerate(images)}
    gt_per_image = np.zeros(len(images), dtype=np.int64)
    for a in m.data["annotations"]:
        if a["category_id"] == cid and not a["iscrowd"]:
            gt_per_image[position[int(a["image_id"])]] += 1
    sel = m.labels == cid
    scores, status = m.scores[sel], m.status[sel]
    det_image = np.array([position[int(i)] for i in m.image_ids[sel]], dtype=np.int64)
    recalls = []
    for draw in bootstrap_indices(len(images), num_samples, seed):
        times = np.bincount(draw, minlength=len(images))  # how often each image was drawn
        num_gt = int((gt_per_image * times).sum())
        if num_gt == 0:
            continue
        rep = np.repeat(np.arange(scores.size), times[det_image])
        op = _operating_point(scores[rep], status[rep] == TRUE_POSITIVE, status[rep] == FALSE_POSITIVE, num_gt,
                              len(images), max_fppi)
        recalls.append(op["recall"])
    if recalls:
        low, high = percentile_interval(recalls, level)
        out.update(low=low, high=high, mean=float(np.mean(recalls)), num_samples=len(recalls))
    return out


def rescue_block(data: dict, results: list, max_fppi: float) -> Dict[str, Any]:
    """The swimmer metric for evaluate_coco from its already validated inputs."""
    m = coco_match(data, results, categories=[SWIMMER_ID], iou=0.5)
    return {**_from_matches(m, SWIMMER_ID, max_fppi), "category_id": SWIMMER_ID, "max_fppi": max_fppi, "iou": 0.5}
