"""An operating threshold for the people who act on detections: the score above which a box is shown.

COCO AP integrates over every threshold; an operator sees boxes above one. `operating_threshold` chooses it on
validation data: every prediction is matched to the ground truth **class-agnostically** (an operator first needs
"something is there"; the class is secondary), greedily by descending score, IoU >= `iou`; for every candidate
threshold precision, recall and F1 are computed exactly from the ranked matches, and the threshold of the highest
F1 (the lowest such threshold on ties) is returned with the whole curve. `maritime-sod calibrate-detector` stores
the result in a checkpoint's meta (`operating_threshold`), and `maritime-sod detect` uses it by default.
"""
from __future__ import annotations

from typing import Any, Dict, List, Mapping, Optional, Sequence

import numpy as np
import torch
from torch import Tensor

from ..tiling.boxes import box_iou

__all__ = ["match_detections", "operating_threshold", "boxes_per_object"]


def match_detections(pred_boxes: Tensor, pred_scores: Tensor, gt_boxes: Tensor, iou: float = 0.5) -> Tensor:
    """Greedy class-agnostic matching of one image's predictions (by descending score) to its ground truth.

    Args:
        pred_boxes (Tensor[N, 4]), pred_scores (Tensor[N]): predictions, x1, y1, x2, y2 pixels.
        gt_boxes (Tensor[M, 4]): ground truth in the same pixels.
        iou: minimum IoU of a match.

    Returns:
        Tensor[N] bool, in the input order: True for a prediction that matched a not yet matched ground truth box
        (each ground truth matches at most once: its best-IoU free box among those above `iou`).
    """
    n, m = pred_boxes.shape[0], gt_boxes.shape[0]
    tp = torch.zeros(n, dtype=torch.bool)
    if n == 0 or m == 0:
        return tp
    ious = box_iou(pred_boxes.float().cpu(), gt_boxes.float().cpu())
    order = torch.argsort(pred_scores.cpu(), descending=True, stable=True)
    free = torch.ones(m, dtype=torch.bool)
    for k in order.tolist():
        cand = torch.where(free, ious[k], torch.full_like(ious[k], -1.0))
        j = int(torch.argmax(cand))
        if float(cand[j]) >= iou:
            free[j] = False
            tp[k] = True
    return tp


def operating_threshold(predictions: Sequence[Mapping[str, Tensor]], ground_truth: Sequence[Tensor],
                        iou: float = 0.5, min_threshold: float = 0.05) -> Dict[str, Any]:
    """The F1-best score threshold on a validation set (module docstring).

    Args:
        predictions: one dict per image with `boxes` (Tensor[N, 4]) and `scores` (Tensor[N]).
        ground_truth: one Tensor[M, 4] per image (the boxes to find; ignore regions left out).
        iou: match IoU.
        min_threshold: thresholds below this are not considered.

    Returns:
        dict: `threshold`, `precision`, `recall`, `f1` at it, `num_gt`, `num_images`, and `curve` (a list of
        [threshold, precision, recall, f1] at the thresholds 0.05, 0.10, ..., 0.95 for plots/tables).
    """
    if len(predictions) != len(ground_truth):
        raise ValueError(f"ground_truth: expected {len(predictions)} entries (one per image), got "
                         f"{len(ground_truth)}")
    scores: List[np.ndarray] = []
    hits: List[np.ndarray] = []
    num_gt = 0
    for p, g in zip(predictions, ground_truth):
        tp = match_detections(p["boxes"], p["scores"], g, iou)
        scores.append(p["scores"].detach().float().cpu().numpy())
        hits.append(tp.numpy())
        num_gt += int(g.shape[0])
    s = np.concatenate(scores) if scores else np.zeros(0)
    h = np.concatenate(hits) if hits else np.zeros(0, bool)
    keep = s >= min_threshold
    s, h = s[keep], h[keep]
    order = np.argsort(-s, kind="stable")
    s, h = s[order], h[order]
    ctp = np.cumsum(h)
    n = np.arange(1, s.size + 1)
    precision = ctp / np.maximum(n, 1)
    recall = ctp / max(num_gt, 1)
    f1 = np.where(precision + recall > 0, 2 * precision * recall / np.maximum(precision + recall, 1e-12), 0.0)
    # a threshold t keeps every prediction with score >= t: evaluate at the last index of each distinct score
    last = np.r_[np.nonzero(np.diff(s))[0], s.size - 1] if s.size else np.zeros(0, int)
    if last.size:
        best = last[int(np.argmax(f1[last]))]  # argmax: the first maximum, i.e. the highest threshold on ties
        ties = last[f1[last] == f1[best]]
        best = int(ties[-1])  # the lowest threshold among the ties: more recall at the same F1
        result = {"threshold": float(s[best]), "precision": float(precision[best]), "recall": float(recall[best]),
                  "f1": float(f1[best])}
    else:
        result = {"threshold": float(min_threshold), "precision": 0.0, "recall": 0.0, "f1": 0.0}

    def at(t: float) -> List[float]:
        k = int(np.searchsorted(-s, -t, side="right")) - 1  # last index with score >= t
        if k < 0:
            return [round(t, 2), 0.0, 0.0, 0.0]
        return [round(t, 2), round(float(precision[k]), 4), round(float(recall[k]), 4), round(float(f1[k]), 4)]

    result.update(num_gt=num_gt, num_images=len(predictions),
                  curve=[at(t) for t in np.round(np.arange(0.05, 0.951, 0.05), 2)])
    return result


def boxes_per_object(predictions: Sequence[Mapping[str, Tensor]], ground_truth: Sequence[Tensor],
                     threshold: Optional[float] = None) -> float:
    """Boxes shown per ground-truth object: predictions with score >= `threshold` (all when None) over all
    images, divided by the number of ground-truth boxes (inf when there is none and a box is shown)."""
    shown = sum(int((p["scores"] >= threshold).sum()) if threshold is not None else int(p["scores"].numel())
                for p in predictions)
    num_gt = sum(int(g.shape[0]) for g in ground_truth)
    return shown / num_gt if num_gt else (float("inf") if shown else 0.0)
