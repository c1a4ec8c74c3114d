"""Histogram thresholds on a float heat map: Otsu and Triangle (OpenCV) and Yen (torch).

OpenCV's automatic thresholds accept 8-bit single-channel images only, so a float map ``h`` is quantised to 8 bit
with :func:`to_uint8`::

    level = ceil(255 * (h - vmin) / (vmax - vmin))  clipped to [0, 255]

with ``vmin, vmax`` the map's own minimum and maximum unless given (pass fixed values to compare maps on one
scale). With the ceiling, ``level > t`` holds exactly when ``h > vmin + t * (vmax - vmin) / 255``, so every
function here returns the threshold in the heat map's own units and the mask is ``h > threshold``, matching OpenCV's
``THRESH_BINARY`` on the 8-bit image. A constant map returns its value (nothing is above it); an empty one ``+inf``.

Yen's method (Yen, Chang and Chang 1995; the formula scikit-image uses) on the normalised 256-bin histogram ``p``:
``P1 = cumsum(p)``, ``S1 = cumsum(p^2)``, ``S2 = reverse-cumsum(p^2)``; the threshold level is the ``t`` maximising
``log((P1[t] (1 - P1[t]))^2 / (S1[t] S2[t + 1]))`` over ``t = 0..254`` (undefined terms, from empty end bins, are
skipped).

:func:`frame_quantile_threshold` is no histogram method but a per-frame background statistic: the ``q``-th
percentile of each map itself. Objects cover a tiny share of a sea frame, so that percentile measures the frame's
own background level (high on a glittering or whitecapped sea, low on a calm one) and a threshold there flags about
``100 - q`` % of the frame, whatever the sea (an absolute floor keeps a calm sea silent).

The OpenCV paths copy the map to the host (they are per-image post-processing, not a batched hot path); Yen runs on
the map's device.
"""
from __future__ import annotations

from typing import Optional, Tuple

import cv2
import numpy as np
import torch
from torch import Tensor

from ..registry import Registry
from ..validation import check_number
from .scores import percentile

__all__ = ["to_uint8", "otsu_threshold", "triangle_threshold", "yen_threshold", "yen_level", "histogram_threshold",
           "HISTOGRAM_THRESHOLDS", "frame_quantile_threshold"]


def _check_map(heatmap: Tensor) -> None:
    if not isinstance(heatmap, Tensor):
        raise ValueError(f"heatmap: expected a Tensor, got {type(heatmap).__name__}")
    if heatmap.is_complex() or not (heatmap.is_floating_point() or heatmap.dtype == torch.uint8):
        raise ValueError(f"heatmap: expected a float (or uint8) tensor, got {heatmap.dtype}")


def _range(heatmap: Tensor, vmin: Optional[float], vmax: Optional[float]) -> Tuple[Tensor, Tensor]:
    h = heatmap.float()
    lo = h.amin() if vmin is None else h.new_tensor(float(vmin))
    hi = h.amax() if vmax is None else h.new_tensor(float(vmax))
    return lo, hi


def to_uint8(heatmap: Tensor, vmin: Optional[float] = None, vmax: Optional[float] = None) -> Tuple[Tensor, Tensor, Tensor]:
    """Quantise ``heatmap (Tensor[...])`` to 8-bit levels (see the module doc).

    Returns:
        ``(levels uint8 Tensor[...], vmin, vmax)`` -- 0-dim float tensors; a constant map gives all zeros.
    """
    _check_map(heatmap)
    if heatmap.numel() == 0:
        z = heatmap.new_zeros((), dtype=torch.float32)
        return heatmap.to(torch.uint8), z, z
    lo, hi = _range(heatmap, vmin, vmax)
    span = (hi - lo).clamp_min(torch.finfo(torch.float32).tiny)
    levels = torch.ceil((heatmap.float() - lo) * (255.0 / span)).clamp_(0, 255).to(torch.uint8)
    levels = torch.where(hi > lo, levels, torch.zeros_like(levels))
    return levels, lo, hi


def _level_to_value(level: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    return torch.where(hi > lo, lo + level.float() * (hi - lo) / 255.0, hi)


def _cv2_threshold(heatmap: Tensor, flag: int, vmin, vmax) -> Tensor:
    _check_map(heatmap)
    if heatmap.numel() == 0:
        return heatmap.new_tensor(float("inf"), dtype=torch.float32)
    levels, lo, hi = to_uint8(heatmap, vmin, vmax)
    arr = np.ascontiguousarray(levels.reshape(-1, levels.shape[-1] if levels.ndim else 1).cpu().numpy())
    t, _ = cv2.threshold(arr, 0, 255, cv2.THRESH_BINARY | flag)
    return _level_to_value(lo.new_tensor(float(t)), lo, hi)


def otsu_threshold(heatmap: Tensor, vmin: Optional[float] = None, vmax: Optional[float] = None) -> Tensor:
    """Otsu's threshold (OpenCV ``THRESH_OTSU`` on the 8-bit map) in heat-map units; 0-dim float tensor."""
    return _cv2_threshold(heatmap, cv2.THRESH_OTSU, vmin, vmax)


def triangle_threshold(heatmap: Tensor, vmin: Optional[float] = None, vmax: Optional[float] = None) -> Tensor:
    """The triangle threshold (OpenCV ``THRESH_TRIANGLE`` on the 8-bit map) in heat-map units; 0-dim float tensor."""
    return _cv2_threshold(heatmap, cv2.THRESH_TRIANGLE, vmin, vmax)


def yen_level(hist: Tensor) -> Tensor:
    """Yen's threshold index for a histogram ``hist (Tensor[K])`` of counts (K >= 2); 0-dim int64 tensor.

    Bins ``<= index`` are background, bins ``> index`` foreground.
    """
    if hist.ndim != 1 or hist.numel() < 2:
        raise ValueError(f"hist: expected a Tensor[K] with K >= 2, got shape {tuple(hist.shape)}")
    p = hist.double() / hist.double().sum().clamp_min(1e-300)
    p1 = torch.cumsum(p, 0)
    p_sq = p * p
    s1 = torch.cumsum(p_sq, 0)
    s2 = torch.flip(torch.cumsum(torch.flip(p_sq, [0]), 0), [0])
    a = p1[:-1]
    crit = torch.log((a * (1.0 - a)).pow(2) / (s1[:-1] * s2[1:]))
    crit = torch.where(torch.isfinite(crit), crit, torch.full_like(crit, -float("inf")))
    return torch.argmax(crit)


def yen_threshold(heatmap: Tensor, vmin: Optional[float] = None, vmax: Optional[float] = None) -> Tensor:
    """Yen's threshold on the 256-bin histogram of the 8-bit map, in heat-map units; 0-dim float tensor."""
    _check_map(heatmap)
    if heatmap.numel() == 0:
        return heatmap.new_tensor(float("inf"), dtype=torch.float32)
    levels, lo, hi = to_uint8(heatmap, vmin, vmax)
    hist = torch.bincount(levels.reshape(-1).long(), minlength=256)
    return _level_to_value(yen_level(hist), lo, hi)


#: Histogram thresholds by name (a `maritime_sod.registry.Registry` of `fn(heatmap, vmin, vmax) -> Tensor[]`).
HISTOGRAM_THRESHOLDS: Registry = Registry("histogram threshold", {"otsu": otsu_threshold, "triangle": triangle_threshold,
                                                                  "yen": yen_threshold}, arg="method")


def histogram_threshold(heatmap: Tensor, method: str = "yen", vmin: Optional[float] = None,
                        vmax: Optional[float] = None) -> Tensor:
    """Dispatch to ``method`` in :data:`HISTOGRAM_THRESHOLDS` ("otsu", "triangle", "yen")."""
    return HISTOGRAM_THRESHOLDS.get(method)(heatmap, vmin, vmax)


def frame_quantile_threshold(heatmaps: Tensor, q: float) -> Tensor:
    """The ``q``-th percentile of each map (linear interpolation, as ``numpy.percentile``): a per-frame threshold.

    Args:
        heatmaps (Tensor[H, W] or Tensor[B, H, W]): float maps (e.g. block maps, one per frame).
        q: percentile in [0, 100].

    Returns:
        Tensor[] or Tensor[B] (float32): the threshold of each map (the mask is ``map > threshold``); NaN for an
        empty map (nothing is above it).
    """
    q = check_number("q", q, 0.0, 100.0, what="a percentile in [0, 100]")
    _check_map(heatmaps)
    if heatmaps.ndim not in (2, 3):
        raise ValueError(f"heatmaps: expected a Tensor[H, W] or Tensor[B, H, W], got shape {tuple(heatmaps.shape)}")
    return percentile(heatmaps.flatten(-2), q, dim=-1)
