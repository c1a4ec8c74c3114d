"""Box operations on ``x1, y1, x2, y2`` tensors in absolute pixels (the project's single box convention).

All functions are pure, batched tensor code that runs on the input's device (no host copies), in the style of
:mod:`torchvision.ops.boxes`. Empty inputs (``N = 0`` or ``M = 0``) give empty results of the right shape.

The pairwise metrics are:

* IoU: ``intersection / union``, defined as 0 when the union is 0 (two degenerate boxes; torchvision gives NaN).
* IoS: ``intersection / min(area_a, area_b)`` ("intersection over the smaller box", the match metric of the common
  sliced-inference tools), defined as 0 when the smaller area is 0.

:func:`box_iou` / :func:`box_ios` (matrices) and :func:`box_pair_metric` (aligned pairs) share one arithmetic
path, so a value computed either way is bit-identical; the merging code in :mod:`maritime_sod.tiling.merge`
relies on that. For non-degenerate boxes :func:`box_iou` is bit-identical to :func:`torchvision.ops.box_iou`.

COCO ``x, y, w, h`` conversion lives here only (:func:`xywh_to_xyxy`, :func:`xyxy_to_xywh`).

:func:`batched_nms_topk` is :func:`torchvision.ops.batched_nms` cut to its first ``k`` boxes, computed on the
best-scoring boxes only where that gives the same answer (a detector's final NMS over thousands of candidates).
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..registry import Registry
from ..validation import check_int

__all__ = [
    "box_area",
    "box_iou",
    "box_ios",
    "box_pair_metric",
    "box_cover",
    "clip_boxes",
    "clip_to_windows",
    "check_boxes",
    "broadcast_metric",
    "upcast_boxes",
    "xywh_to_xyxy",
    "xyxy_to_xywh",
    "batched_nms_topk",
    "top_score_indices",
    "BOX_METRICS",
]

#: The pairwise match metrics understood by `box_pair_metric` and the merging functions (a
#: `maritime_sod.registry.Registry`; the entries are `broadcast_metric`'s metric names).
BOX_METRICS: Registry = Registry("box metric", {"iou": "iou", "ios": "ios"}, arg="metric")


def _check_shape(boxes: Tensor, name: str) -> None:
    """Cheap (no host sync) checks: a tensor of shape (N, 4)."""
    if not isinstance(boxes, Tensor):
        raise ValueError(f"{name}: expected a Tensor[N, 4], got {type(boxes).__name__}")
    if boxes.ndim != 2 or boxes.shape[-1] != 4:
        raise ValueError(f"{name}: expected a Tensor[N, 4], got shape {tuple(boxes.shape)}")


def check_boxes(boxes: Tensor, name: str = "boxes") -> Tensor:
    """Validate a box tensor and return it unchanged.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 in absolute pixels.
        name: argument name used in the error messages.

    Raises:
        ValueError: not a tensor, shape not (N, 4), dtype not floating, a non-finite value, or a row with
            ``x2 < x1`` or ``y2 < y1`` (the message names ``name``, the first offending row and its values).

    Note:
        The value checks need one device-to-host synchronisation; call this at the top of public functions,
        not inside loops.
    """
    _check_shape(boxes, name)
    if not boxes.is_floating_point():
        raise ValueError(f"{name}: expected a floating dtype, got {boxes.dtype}")
    if boxes.shape[0] == 0:
        return boxes
    finite = torch.isfinite(boxes).all(dim=1)
    ordered = (boxes[:, 2] >= boxes[:, 0]) & (boxes[:, 3] >= boxes[:, 1])
    bad = ~(finite & ordered)
    if bool(bad.any()):
        row = int(bad.nonzero()[0, 0])
        values = [float(v) for v in boxes[row].tolist()]
        what = "finite values" if not bool(finite[row]) else "x2 >= x1 and y2 >= y1"
        raise ValueError(f"{name}: expected {what} (x1, y1, x2, y2), got row {row} = {values}")
    return boxes


def upcast_boxes(t: Tensor) -> Tensor:
    """Half-precision boxes as float32 (as torchvision computes them, to avoid overflow of areas); other dtypes
    unchanged."""
    if t.dtype in (torch.float16, torch.bfloat16):
        return t.float()
    return t


def box_area(boxes: Tensor) -> Tensor:
    """Area of each box.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2.

    Returns:
        Tensor[N]: ``(x2 - x1) * (y2 - y1)`` (float32 for half inputs, else the input dtype).
    """
    _check_shape(boxes, "boxes")
    boxes = upcast_boxes(boxes)
    return (boxes[..., 2] - boxes[..., 0]) * (boxes[..., 3] - boxes[..., 1])


def broadcast_metric(a: Tensor, b: Tensor, metric: str) -> Tensor:
    """IoU or IoS of broadcastable box tensors `a (Tensor[..., 4])` and `b (Tensor[..., 4])`: the one arithmetic
    path behind `box_iou`, `box_ios`, `box_pair_metric`, `box_cover` and the merging code (no shape checks:
    callers check). `metric` "ioa", the intersection over `a`'s area (asymmetric, so not one of `BOX_METRICS`),
    is `box_cover`'s.

    Returns:
        Tensor[...]: the metric of each broadcast pair; 0 where the denominator is 0.
    """
    a = upcast_boxes(a)
    b = upcast_boxes(b)
    area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
    area_b = (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
    lt = torch.max(a[..., :2], b[..., :2])
    rb = torch.min(a[..., 2:], b[..., 2:])
    wh = (rb - lt).clamp(min=0)
    inter = wh[..., 0] * wh[..., 1]
    if metric == "iou":
        denom = area_a + area_b - inter
    elif metric == "ios":
        denom = torch.min(area_a, area_b)
    elif metric == "ioa":
        denom = area_a.expand_as(inter)
    else:
        raise BOX_METRICS.error(metric)
    positive = denom > 0
    return torch.where(positive, inter / torch.where(positive, denom, torch.ones_like(denom)), torch.zeros_like(inter))


def box_iou(boxes1: Tensor, boxes2: Tensor) -> Tensor:
    """Pairwise intersection over union.

    Args:
        boxes1 (Tensor[N, 4]): x1, y1, x2, y2.
        boxes2 (Tensor[M, 4]): x1, y1, x2, y2.

    Returns:
        Tensor[N, M]: IoU of every pair; 0 where the union is 0.
    """
    _check_shape(boxes1, "boxes1")
    _check_shape(boxes2, "boxes2")
    return broadcast_metric(boxes1[:, None, :], boxes2[None, :, :], "iou")


def box_ios(boxes1: Tensor, boxes2: Tensor) -> Tensor:
    """Pairwise intersection over the smaller box's area (IoS).

    Args:
        boxes1 (Tensor[N, 4]): x1, y1, x2, y2.
        boxes2 (Tensor[M, 4]): x1, y1, x2, y2.

    Returns:
        Tensor[N, M]: ``inter / min(area1, area2)`` of every pair; 0 where the smaller area is 0.
    """
    _check_shape(boxes1, "boxes1")
    _check_shape(boxes2, "boxes2")
    return broadcast_metric(boxes1[:, None, :], boxes2[None, :, :], "ios")


def box_pair_metric(boxes1: Tensor, boxes2: Tensor, metric: str = "iou") -> Tensor:
    """Metric of aligned pairs ``(boxes1[i], boxes2[i])`` (bit-identical to the matrix functions' entries).

    Args:
        boxes1 (Tensor[N, 4]): x1, y1, x2, y2.
        boxes2 (Tensor[N, 4]): x1, y1, x2, y2.
        metric: ``"iou"`` or ``"ios"``.

    Returns:
        Tensor[N]: the metric of each pair.
    """
    _check_shape(boxes1, "boxes1")
    _check_shape(boxes2, "boxes2")
    if boxes1.shape[0] != boxes2.shape[0]:
        raise ValueError(
            f"boxes2: expected {boxes1.shape[0]} rows like boxes1, got {boxes2.shape[0]}"
        )
    return broadcast_metric(boxes1, boxes2, metric)


def box_cover(boxes1: Tensor, boxes2: Tensor) -> Tensor:
    """The share of each box's area inside its partner: ``area(boxes1[i] & boxes2[i]) / area(boxes1[i])``.

    Args:
        boxes1 (Tensor[N, 4]), boxes2 (Tensor[N, 4]): x1, y1, x2, y2, aligned pairs.

    Returns:
        Tensor[N]: in [0, 1]; 0 where `boxes1[i]` has no area.
    """
    _check_shape(boxes1, "boxes1")
    _check_shape(boxes2, "boxes2")
    if boxes1.shape[0] != boxes2.shape[0]:
        raise ValueError(f"boxes2: expected {boxes1.shape[0]} rows like boxes1, got {boxes2.shape[0]}")
    return broadcast_metric(boxes1, boxes2, "ioa")


def batched_nms_topk(boxes: Tensor, scores: Tensor, idxs: Tensor, iou_threshold: float, k: int,
                     first: int = 400) -> Tensor:
    """The first `k` indices `torchvision.ops.batched_nms(boxes, scores, idxs, iou_threshold)` keeps, found on the
    `m` best-scoring boxes for `m = first, 4 * first, ...` until `k` of them survive (else on all).

    Greedy NMS decides each box from the higher-scoring boxes of its group alone, so the boxes kept among the `m`
    best are exactly the full run's kept boxes among them; once there are `k`, they are its first `k`. A
    detector's candidates (thousands, most of them overlapping their neighbours) usually need a few hundred,
    so the NMS runs on those instead of on all. Boxes of exactly equal score at the cut may be ordered otherwise
    than in the full run (torchvision's order among equal scores is not specified either).

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2.
        scores (Tensor[N]), idxs (Tensor[N] int64): score and group (e.g. class) of each box; boxes of different
            groups never suppress each other.
        iou_threshold: boxes of a group overlapping a kept, higher-scoring one with IoU > this are dropped.
        k: how many kept boxes are wanted (>= 1).
        first: the first `m` (>= 1).

    Returns:
        LongTensor[min(k, kept)]: indices into `boxes`, by decreasing score.
    """
    from torchvision.ops import batched_nms

    check_int("k", k, minimum=1)
    check_int("first", first, minimum=1)
    m = first
    while m < scores.numel():
        top = scores.topk(m).indices
        keep = batched_nms(boxes[top], scores[top], idxs[top], iou_threshold)
        if keep.numel() >= k:  # one count read per try
            return top[keep[:k]]
        m *= 4
    return batched_nms(boxes, scores, idxs, iou_threshold)[:k]


def top_score_indices(scores: Tensor, k: int, min_score: float = 0.0) -> Tensor:
    """Indices of the `k` best scores that are at least `min_score`, by descending score (ties in order of
    appearance): the boxes a second stage looks at (`ZoomVerifier`, `CandidateRescorer`).

    Args:
        scores (Tensor[N]): any device.
        k: at most this many (>= 1).
        min_score: scores below it are never picked.

    Returns:
        LongTensor[min(k, N')] on the scores' device, N' the scores >= `min_score` (empty for N = 0).
    """
    check_int("k", k, minimum=1)
    order = torch.sort(scores, descending=True, stable=True)[1][:k]
    return order[scores[order] >= min_score]


def clip_boxes(boxes: Tensor, height: int, width: int) -> Tensor:
    """Clip boxes to the image ``[0, width] x [0, height]``.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2.
        height: image height in pixels (> 0).
        width: image width in pixels (> 0).

    Returns:
        Tensor[N, 4]: a new tensor with x clamped to ``[0, width]`` and y to ``[0, height]``.
    """
    _check_shape(boxes, "boxes")
    for name, value in (("height", height), ("width", width)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ValueError(f"{name}: expected a positive number, got {value!r}")
    x = boxes[:, 0::2].clamp(min=0, max=width)
    y = boxes[:, 1::2].clamp(min=0, max=height)
    return torch.stack((x[:, 0], y[:, 0], x[:, 1], y[:, 1]), dim=1)


def clip_to_windows(boxes: Tensor, windows: Tensor) -> Tensor:
    """Clip each box to its own window (batched, no loop, no value checks: pure tensor code).

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2.
        windows (Tensor[N, 4]): x1, y1, x2, y2 of the window of each box (e.g. the tile or crop it was found in),
            any real dtype; broadcastable (a Tensor[4] clips every box to one window).

    Returns:
        Tensor[N, 4]: a new tensor, x clamped to `[wx1, wx2]` and y to `[wy1, wy2]` (boxes' dtype).
    """
    _check_shape(boxes, "boxes")
    w = windows.to(boxes.dtype)
    lo = torch.cat((w[..., :2], w[..., :2]), dim=-1)
    hi = torch.cat((w[..., 2:], w[..., 2:]), dim=-1)
    return torch.maximum(torch.minimum(boxes, hi), lo)


def xywh_to_xyxy(boxes: Tensor) -> Tensor:
    """COCO ``x, y, w, h`` to ``x1, y1, x2, y2``.

    Args:
        boxes (Tensor[N, 4]): x, y (top-left), width, height.

    Returns:
        Tensor[N, 4]: x1, y1, x2, y2.
    """
    _check_shape(boxes, "boxes")
    return torch.cat((boxes[:, :2], boxes[:, :2] + boxes[:, 2:]), dim=1)


def xyxy_to_xywh(boxes: Tensor) -> Tensor:
    """``x1, y1, x2, y2`` to COCO ``x, y, w, h``.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2.

    Returns:
        Tensor[N, 4]: x, y (top-left), width, height.
    """
    _check_shape(boxes, "boxes")
    return torch.cat((boxes[:, :2], boxes[:, 2:] - boxes[:, :2]), dim=1)
