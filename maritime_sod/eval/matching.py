"""Per-detection outcome of COCO's greedy matching: true positive, false positive or ignored.

`coco_match` runs pycocotools' own per-image matching (`COCOeval.evaluateImg`), so its verdicts are exactly
the ones behind `evaluate_coco`'s AP at that IoU: per image and category, detections in decreasing score order
(stable for ties) each take the unmatched ground-truth box of their class with the highest IoU >= `iou`; a
detection whose best match is a crowd region (`iscrowd` 1; pycocotools' IoU with a crowd box is intersection over
the detection's area) is ignored, neither true nor false. Unlike COCO's AP there is no cap of 100 detections per
image and category: every detection is judged (the rescue metric and the false-positive analysis count every
box an operator would see). Greedy matching by score is prefix-consistent: keeping only detections with score
>= s does not change the verdict of any detection kept, so one matching serves every score threshold.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np

from .coco_eval import PathLike, coco_category_ids, coco_pair, load_inputs, quiet_pycocotools
from ..validation import check_number

__all__ = ["MatchResult", "coco_match", "TRUE_POSITIVE", "FALSE_POSITIVE", "IGNORED", "NOT_EVALUATED"]

TRUE_POSITIVE = 1
FALSE_POSITIVE = 0
IGNORED = -1  # matched to a crowd / ignore region
NOT_EVALUATED = -2  # its category is not among the evaluated ones


@dataclass
class MatchResult:
    """Outcome of `coco_match`.

    Attributes:
        data (dict): the validated GT copy that was evaluated (`images`, `annotations`, `categories`).
        results (list of dict): the COCO results list, in input order.
        categories (list of int): the evaluated category ids.
        status (ndarray[D] int8): per detection of `results`: 1 true positive, 0 false positive, -1 ignored
            (crowd region), -2 category not evaluated.
        gt_index (ndarray[D] int64): index into `data["annotations"]` of the ground truth a detection matched
            (true positives and ignored ones), -1 otherwise.
        scores (ndarray[D] float64), image_ids (ndarray[D] int64), labels (ndarray[D] int64): of `results`.
        num_gt (dict): category id -> number of non-crowd ground-truth boxes.
    """

    data: dict
    results: list
    categories: list
    status: np.ndarray
    gt_index: np.ndarray
    scores: np.ndarray
    image_ids: np.ndarray
    labels: np.ndarray
    num_gt: dict

    @property
    def num_images(self) -> int:
        return len(self.data["images"])


def check_iou(iou: Any) -> float:
    """An IoU threshold in (0, 1], as a float."""
    return check_number("iou", iou, 0.0, 1.0, low_open=True)


def coco_match(
    gt: Union[PathLike, Mapping[str, Any]],
    predictions: Union[PathLike, Sequence[Mapping[str, Any]]],
    categories: Optional[Sequence[int]] = None,
    iou: float = 0.5,
) -> MatchResult:
    """Judge every detection with COCO's greedy, class-aware matching at one IoU threshold (module docstring).

    Args:
        gt: ground-truth COCO path or dict (validated, never modified).
        predictions: COCO results path or list, or detector outputs (as `evaluate_coco` takes them).
        categories: category ids to judge (default: every GT category but 0).
        iou: the IoU a match needs, in (0, 1] (a match needs IoU >= iou).

    Returns:
        MatchResult.

    Raises:
        ValueError: invalid inputs (the argument named), `iou` outside (0, 1].
    """
    from pycocotools.cocoeval import COCOeval

    iou = check_iou(iou)
    data, results, _ = load_inputs(gt, predictions)
    names = {c["id"]: str(c.get("name", c["id"])) for c in data["categories"]}
    cat_ids = coco_category_ids(names, "coco", categories)
    wanted = set(cat_ids)
    n = len(results)
    scores = np.array([float(d["score"]) for d in results], dtype=np.float64)
    image_ids = np.array([int(d["image_id"]) for d in results], dtype=np.int64)
    labels = np.array([int(d["category_id"]) for d in results], dtype=np.int64)
    status = np.full(n, NOT_EVALUATED, dtype=np.int8)
    gt_index = np.full(n, -1, dtype=np.int64)
    num_gt = {c: 0 for c in cat_ids}
    for a in data["annotations"]:
        if a["category_id"] in wanted and not a["iscrowd"]:
            num_gt[a["category_id"]] += 1
    evaluated = np.isin(labels, np.array(cat_ids, dtype=np.int64)) if n else np.zeros(0, dtype=bool)
    if evaluated.any():
        per_image = np.bincount(np.unique(image_ids[evaluated], return_inverse=True)[1]) if n else [0]
        coco_gt, coco_dt = coco_pair(data, results)
        E = COCOeval(coco_gt, coco_dt, "bbox")
        E.params.catIds = cat_ids
        E.params.iouThrs = np.array([iou])
        E.params.areaRng = [[0.0, float("inf")]]
        E.params.areaRngLbl = ["all"]
        E.params.maxDets = [int(max(per_image.max(), 1))]  # no cap: every detection is judged
        with quiet_pycocotools(False):
            E.evaluate()
        row_of_gt = {a["id"]: i for i, a in enumerate(data["annotations"])}
        for e in E.evalImgs:
            if e is None or not e["dtIds"]:
                continue
            det = np.asarray(e["dtIds"], dtype=np.int64) - 1
            matched = e["dtMatches"][0]
            ignored = e["dtIgnore"][0].astype(bool)
            status[det] = np.where(ignored, IGNORED, np.where(matched > 0, TRUE_POSITIVE, FALSE_POSITIVE))
            gt_index[det] = [row_of_gt.get(int(m), -1) if m > 0 else -1 for m in matched]
    return MatchResult(data=data, results=results, categories=cat_ids, status=status, gt_index=gt_index,
                       scores=scores, image_ids=image_ids, labels=labels, num_gt=num_gt)
