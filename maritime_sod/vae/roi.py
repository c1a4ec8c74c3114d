"""From a reconstruction-error heat map to ROI boxes (thesis 4.2.3, Figures 4.7 and 4.8).

Post-processing (all batched torch on the map's device, shapes ``Tensor[B, 1, H, W]`` or ``Tensor[H, W]``):

* :func:`max_pool_heatmap` -- the thesis's max pooling: each ``k x k`` block takes its maximum (stride k), and the
  block map is expanded back to the input size. A few hot pixels light a whole block, which is what a proposal
  wants, and pixel noise is reduced to block maxima.
* :func:`median_blur` -- ``k x k`` median filter (reflect padding), used in the thesis's reference [33]; strong
  noise suppression, but it pulls narrow peaks down.
* :func:`knn_smooth` -- our concrete reading of the thesis's "k-NN" filter: the classic k-nearest-neighbour
  smoothing filter (Davis and Rosenfeld 1978): each pixel becomes the mean of the ``k`` values in its
  ``window x window`` neighbourhood (itself included) that are closest to its own value. It removes isolated
  spikes only partially and keeps edges (a pixel inside a blob averages blob values), i.e. "some noise
  suppression" without lowering object peaks much.

:func:`extract_rois` thresholds the map (a float, or a histogram method from :mod:`.thresholds`, optionally
raised to an absolute floor ``min_score``), labels the mask with ``cv2.connectedComponentsWithStats``
(8-connectivity, on the host) and returns one box per component with its max or mean heat.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple, Union

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from ..registry import Registry
from ..validation import check_int
from .thresholds import HISTOGRAM_THRESHOLDS, histogram_threshold

__all__ = ["max_pool_heatmap", "expand_blocks", "median_blur", "knn_smooth", "smooth_heatmap", "SMOOTHING", "extract_rois"]


def _as4d(heatmap: Tensor, name: str = "heatmap") -> Tuple[Tensor, int]:
    if not isinstance(heatmap, Tensor) or heatmap.ndim not in (2, 3, 4):
        shape = tuple(heatmap.shape) if isinstance(heatmap, Tensor) else type(heatmap).__name__
        raise ValueError(f"{name}: expected a Tensor[H, W], [K, H, W] or [B, K, H, W], got {shape}")
    nd = heatmap.ndim
    h = heatmap
    while h.ndim < 4:
        h = h.unsqueeze(0)
    return h, nd


def _restore(h: Tensor, nd: int) -> Tensor:
    while h.ndim > nd:
        h = h.squeeze(0)
    return h


def _check_kernel(k: int, name: str, odd: bool) -> None:
    check_int(name, k, 1, what="an odd int >= 1" if odd else "an int >= 1")
    if odd and k % 2 == 0:
        raise ValueError(f"{name}: expected an odd int >= 1, got {k!r}")


def max_pool_heatmap(heatmap: Tensor, kernel: int = 4, expand: bool = True) -> Tensor:
    """Block max pooling (stride ``kernel``, partial edge blocks included).

    With ``expand`` (default) the block map is expanded back to the input size (``Tensor[..., H, W]``), else the
    block map itself is returned (``Tensor[..., ceil(H / kernel), ceil(W / kernel)]``).
    """
    _check_kernel(kernel, "kernel", odd=False)
    h, nd = _as4d(heatmap)
    if kernel == 1 or h.numel() == 0:
        return heatmap
    pooled = F.max_pool2d(h, kernel, stride=kernel, ceil_mode=True)
    if not expand:
        return _restore(pooled, nd)
    return _restore(expand_blocks(pooled, kernel, tuple(h.shape[-2:])), nd)


def expand_blocks(blocks: Tensor, kernel: int, size: Tuple[int, int]) -> Tensor:
    """Expand a block map ``Tensor[..., h, w]`` by ``kernel`` (nearest) and crop to ``size`` = (H, W)."""
    out = blocks.repeat_interleave(kernel, dim=-2).repeat_interleave(kernel, dim=-1)
    return out[..., : size[0], : size[1]]


def _neighbourhoods(h: Tensor, window: int) -> Tensor:
    """``h (Tensor[B, K, H, W])`` -> ``Tensor[B, K, window^2, H, W]`` of reflect-padded neighbourhoods."""
    b, k, H, W = h.shape
    r = window // 2
    mode = "reflect" if min(H, W) > r else "replicate"
    padded = F.pad(h.reshape(b * k, 1, H, W), (r, r, r, r), mode=mode)
    cols = F.unfold(padded, window)  # [b*k, window^2, H*W]
    return cols.reshape(b, k, window * window, H, W)


def median_blur(heatmap: Tensor, kernel: int = 5) -> Tensor:
    """``kernel x kernel`` median filter (odd kernel, reflect padding); same shape as the input."""
    _check_kernel(kernel, "kernel", odd=True)
    h, nd = _as4d(heatmap)
    if kernel == 1 or h.numel() == 0:
        return heatmap
    return _restore(_neighbourhoods(h, kernel).median(dim=2).values, nd)


def knn_smooth(heatmap: Tensor, k: int = 5, window: int = 3) -> Tensor:
    """k-nearest-neighbour smoothing: mean of the ``k`` neighbourhood values closest to each pixel's own value.

    Args:
        heatmap (Tensor[H, W] | [K, H, W] | [B, K, H, W]): the map.
        k: neighbours averaged, ``1 <= k <= window^2`` (k = 1 returns the map unchanged).
        window: odd side of the neighbourhood (reflect padding).
    """
    _check_kernel(window, "window", odd=True)
    if not isinstance(k, int) or not 1 <= k <= window * window:
        raise ValueError(f"k: expected an int in [1, {window * window}], got {k!r}")
    h, nd = _as4d(heatmap)
    if k == 1 or h.numel() == 0:
        return heatmap
    nb = _neighbourhoods(h, window)
    dist = (nb - h.unsqueeze(2)).abs()
    idx = dist.topk(k, dim=2, largest=False).indices
    return _restore(nb.gather(2, idx).mean(2), nd)


#: Smoothing filters of heat maps by name (a `maritime_sod.registry.Registry`; "none" is no filter).
SMOOTHING: Registry = Registry("smoothing", {"none": None, "median": median_blur, "knn": knn_smooth})


def smooth_heatmap(heatmap: Tensor, method: Optional[str] = "knn", **kwargs) -> Tensor:
    """Apply the smoothing ``method`` in :data:`SMOOTHING` ("none"/None, "median", "knn") with its kwargs."""
    if method is None or method == "none":
        return heatmap
    return SMOOTHING.get(method)(heatmap, **kwargs)


def extract_rois(
    heatmap: Tensor,
    threshold: Union[str, float, Tensor] = "yen",
    method: str = "max",
    min_area: int = 1,
    min_score: Optional[float] = None,
    box_scale: Tuple[float, float] = (1.0, 1.0),
    min_peak: Optional[float] = None,
) -> Dict[str, Tensor]:
    """Threshold a heat map and turn its connected components into ROI boxes.

    Args:
        heatmap (Tensor[H, W]): float scores (higher = more anomalous).
        threshold: a value in heat-map units, or a histogram method "yen", "otsu" or "triangle"
            (:mod:`.thresholds`). Pixels ``> threshold`` are foreground.
        method: ROI score, "max" or "mean" heat inside the component.
        min_area: components with fewer pixels (of this map) are dropped.
        min_score: absolute floor; the threshold used is ``max(threshold, min_score)``. This is what makes an
            all-background image give no ROIs: a histogram threshold always splits a map in two, the floor (e.g.
            a high percentile of scores on background patches) says whether anything is anomalous at all.
        box_scale: ``(sy, sx)`` multiplying the boxes (e.g. original / map size to get original-image pixels).
        min_peak: components whose maximum heat is ``<= min_peak`` are dropped (hysteresis: the threshold draws
            the ROI, the peak criterion decides whether it is kept; an absolute ``min_peak`` is the other way to
            make a clean sea give no ROIs while ROIs keep the extent of a lower threshold).

    Returns:
        dict with ``boxes (Tensor[K, 4])`` x1, y1, x2, y2 (pixel edges: a single pixel (x, y) is
        ``[x, y, x + 1, y + 1]``, times ``box_scale``), ``scores (Tensor[K])``, ``areas (Tensor[K])`` in map
        pixels, ``mask (bool Tensor[H, W])`` and ``threshold`` (0-dim) -- boxes ordered by component label
        (raster order of their first pixel), on the map's device.
    """
    if not isinstance(heatmap, Tensor) or heatmap.ndim != 2:
        shape = tuple(heatmap.shape) if isinstance(heatmap, Tensor) else type(heatmap).__name__
        raise ValueError(f"heatmap: expected a Tensor[H, W], got {shape}")
    if method not in ("max", "mean"):
        raise ValueError(f"method: expected 'max' or 'mean', got {method!r}")
    if not isinstance(min_area, int) or min_area < 1:
        raise ValueError(f"min_area: expected an int >= 1, got {min_area!r}")
    device = heatmap.device
    h = heatmap.float()
    if isinstance(threshold, str):
        if threshold not in HISTOGRAM_THRESHOLDS:
            raise ValueError(f"threshold: expected a float or one of {HISTOGRAM_THRESHOLDS.names()}, got {threshold!r}")
        t = histogram_threshold(h, threshold) if h.numel() else h.new_tensor(float("inf"))
    else:
        t = torch.as_tensor(threshold, dtype=torch.float32, device=device).reshape(())
    if min_score is not None:
        t = torch.maximum(t, t.new_tensor(float(min_score)))
    mask = h > t
    empty = {
        "boxes": h.new_zeros((0, 4)),
        "scores": h.new_zeros((0,)),
        "areas": torch.zeros((0,), dtype=torch.int64, device=device),
        "mask": mask,
        "threshold": t,
    }
    if h.numel() == 0:
        return empty
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.to(torch.uint8).cpu().numpy(), connectivity=8)
    if n <= 1:
        return empty
    stats_t = torch.from_numpy(stats[1:].astype(np.int64)).to(device)
    labels_t = torch.from_numpy(labels.astype(np.int64)).to(device).reshape(-1)
    keep = stats_t[:, cv2.CC_STAT_AREA] >= min_area
    flat = h.reshape(-1)
    peak = torch.full((n,), -float("inf"), device=device).scatter_reduce(0, labels_t, flat, "amax")
    if min_peak is not None:
        keep &= peak[1:] > float(min_peak)
    if method == "max":
        agg = peak
    else:
        agg = torch.zeros((n,), device=device).scatter_reduce(0, labels_t, flat, "mean", include_self=False)
    x, y = stats_t[:, cv2.CC_STAT_LEFT], stats_t[:, cv2.CC_STAT_TOP]
    w, hh = stats_t[:, cv2.CC_STAT_WIDTH], stats_t[:, cv2.CC_STAT_HEIGHT]
    boxes = torch.stack([x, y, x + w, y + hh], dim=1).float()
    sy, sx = float(box_scale[0]), float(box_scale[1])
    boxes = boxes * boxes.new_tensor([sx, sy, sx, sy])
    return {
        "boxes": boxes[keep],
        "scores": agg[1:][keep],
        "areas": stats_t[:, cv2.CC_STAT_AREA][keep],
        "mask": mask,
        "threshold": t,
    }
