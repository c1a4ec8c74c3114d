"""Outlier scores as alibi-detect's OutlierVAE computes them (the thesis's library), in batched torch.

* feature score: per-pixel squared reconstruction error averaged over ``samples`` stochastic reconstructions
  (each from a fresh latent sample) and -- unlike alibi-detect, which keeps channels -- over the colour channels,
  giving one score map per patch (`error="mse"`, `squared_error`).
* glitter-aware feature score (`error="glitter"`, `glitter_aware_error`, beyond the thesis): the residual
  `r = x - x_hat` of each pixel is split into its grey part `a = mean_c r` (brighter or darker than the
  reconstruction, equally in every channel) and its colour part `r - a`; the score is
  `mean_c (r - a)^2 + dark_weight * min(a, 0)^2 + bright_weight * max(a, 0)^2`. Sun-glitter facets, whitecaps
  and foam are *brighter and white* -- a grey residual -- while the targets (life jackets, boats, swimmers,
  debris) differ in colour or are darker, so down-weighting the grey part (above all the bright one) makes glitter
  normal without retraining. With both weights 1 it is exactly the squared error.
* instance score: mean of the top ``outlier_perc`` % of an instance's feature scores.
* threshold: the ``threshold_perc`` percentile (linear interpolation, as ``numpy.percentile``) of scores on a
  (mixed) reference set; a score is an outlier when it is ``> threshold``.
"""
from __future__ import annotations

import math
from typing import Callable, Dict, Optional

import torch
from torch import Tensor, nn

from ..registry import Registry
from ..validation import check_number

__all__ = ["feature_score", "instance_score", "infer_threshold", "percentile", "squared_error", "glitter_aware_error",
           "PIXEL_ERRORS", "GLITTER_BRIGHT_WEIGHT", "GLITTER_DARK_WEIGHT"]

#: Default weights of the grey (brightness) residual in `glitter_aware_error` (chosen on a validation set, see
#: maritime_sod/weights/VAE_README.md); the colour residual has weight 1.
GLITTER_BRIGHT_WEIGHT = 0.03
GLITTER_DARK_WEIGHT = 0.1


def _check_pair(x: Tensor, x_hat: Tensor) -> None:
    if not isinstance(x, Tensor) or x.ndim != 4:
        shape = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
        raise ValueError(f"x: expected a Tensor[N, C, S, S], got {shape}")
    if not isinstance(x_hat, Tensor) or tuple(x_hat.shape) != tuple(x.shape):
        shape = tuple(x_hat.shape) if isinstance(x_hat, Tensor) else type(x_hat).__name__
        raise ValueError(f"x_hat: expected the shape of x {tuple(x.shape)}, got {shape}")


def squared_error(x: Tensor, x_hat: Tensor) -> Tensor:
    """Channel-mean squared reconstruction error (alibi-detect's feature score, averaged over channels).

    Args:
        x (Tensor[N, C, S, S]): inputs; x_hat (Tensor[N, C, S, S]): reconstructions.

    Returns:
        Tensor[N, 1, S, S]: `mean_c (x - x_hat)^2`.
    """
    _check_pair(x, x_hat)
    return (x - x_hat).pow(2).mean(1, keepdim=True)


def glitter_aware_error(x: Tensor, x_hat: Tensor, bright_weight: float = GLITTER_BRIGHT_WEIGHT,
                        dark_weight: float = GLITTER_DARK_WEIGHT) -> Tensor:
    """Reconstruction error with the grey part of the residual down-weighted (module doc).

    Args:
        x (Tensor[N, C, S, S]): inputs; x_hat (Tensor[N, C, S, S]): reconstructions.
        bright_weight: weight (>= 0) of `max(a, 0)^2`, `a = mean_c (x - x_hat)` (pixel brighter than its
            reconstruction in all channels: glitter, whitecaps).
        dark_weight: weight (>= 0) of `min(a, 0)^2` (pixel darker than its reconstruction).

    Returns:
        Tensor[N, 1, S, S]: `mean_c (r - a)^2 + dark_weight * min(a, 0)^2 + bright_weight * max(a, 0)^2` with
        `r = x - x_hat`; both weights 1 give `squared_error`; a one-channel input has no colour part.
    """
    bright_weight = check_number("bright_weight", bright_weight, 0.0)
    dark_weight = check_number("dark_weight", dark_weight, 0.0)
    _check_pair(x, x_hat)
    r = x - x_hat
    a = r.mean(1, keepdim=True)
    colour = (r - a).pow(2).mean(1, keepdim=True)
    return colour + dark_weight * a.clamp(max=0).pow(2) + bright_weight * a.clamp(min=0).pow(2)


#: Per-pixel error functions `f(x, x_hat, **kwargs) -> Tensor[N, 1, S, S]` of `feature_score` by name.
PIXEL_ERRORS: Registry = Registry("pixel error", {"mse": squared_error, "glitter": glitter_aware_error},
                                  arg="error")


@torch.no_grad()
def feature_score(model: nn.Module, patches: Tensor, samples: int = 4, batch_size: Optional[int] = 256,
                  error: str = "mse", error_kwargs: Optional[Dict[str, float]] = None,
                  generator: Optional[torch.Generator] = None) -> Tensor:
    """Per-pixel outlier score of each patch.

    Args:
        model: a :class:`~maritime_sod.vae.ConvVAE` (``model(x) -> (x_hat, mu, logvar)``, sampling the latent).
        patches (Tensor[N, C, S, S]): inputs in [0, 1]; moved to the model's device/dtype.
        samples: number of stochastic reconstructions averaged.
        batch_size: patches per forward pass (each pass holds ``batch_size * samples`` reconstructions); None: all.
        error: per-pixel error, a name of `PIXEL_ERRORS`: "mse" (default, `squared_error`) or "glitter"
            (`glitter_aware_error`); error_kwargs: its keyword arguments (e.g. `bright_weight`).
        generator: where the latent samples come from (``model(x, generator=...)``, a generator on the model's
            device), so the same patches give the same scores whatever ran before; None: torch's global RNG.

    Returns:
        Tensor[N, 1, S, S]: the error averaged over the samples (for "mse" ``mean_samples mean_channels
        (x - x_hat)^2``), on the model's device.
    """
    err_fn: Callable[..., Tensor] = PIXEL_ERRORS.get(error)
    kwargs = dict(error_kwargs or {})
    if not isinstance(samples, int) or samples < 1:
        raise ValueError(f"samples: expected an int >= 1, got {samples!r}")
    if patches.ndim != 4:
        raise ValueError(f"patches: expected a Tensor[N, C, S, S], got shape {tuple(patches.shape)}")
    if batch_size is not None and batch_size < 1:
        raise ValueError(f"batch_size: expected an int >= 1 or None, got {batch_size!r}")
    param = next(model.parameters())
    n, _, h, w = patches.shape
    out = torch.empty((n, 1, h, w), device=param.device, dtype=param.dtype)
    was_training = model.training
    model.eval()
    step = n if batch_size is None else batch_size
    for start in range(0, n, max(step, 1)):
        x = patches[start:start + step].to(device=param.device, dtype=param.dtype)
        xr = x.repeat(samples, 1, 1, 1)
        x_hat = (model(xr) if generator is None else model(xr, generator=generator))[0]
        err = err_fn(xr, x_hat, **kwargs)
        out[start:start + x.shape[0]] = err.reshape(samples, x.shape[0], 1, h, w).mean(0)
    model.train(was_training)
    return out


def instance_score(feature_scores: Tensor, outlier_perc: float = 100.0) -> Tensor:
    """Mean of the top ``outlier_perc`` % feature scores of each instance.

    Args:
        feature_scores (Tensor[N, ...]): per-feature scores (e.g. the output of :func:`feature_score`).
        outlier_perc: percentage in (0, 100] of the highest scores averaged; ``ceil(outlier_perc / 100 * D)``
            features with D the features per instance (alibi-detect's rule).

    Returns:
        Tensor[N] instance scores.
    """
    if not 0 < outlier_perc <= 100:
        raise ValueError(f"outlier_perc: expected a float in (0, 100], got {outlier_perc}")
    if feature_scores.ndim < 1:
        raise ValueError("feature_scores: expected a Tensor[N, ...], got a scalar")
    flat = feature_scores.reshape(feature_scores.shape[0], -1)
    d = flat.shape[1]
    if flat.shape[0] == 0 or d == 0:
        return flat.new_zeros((flat.shape[0],))
    k = max(1, int(math.ceil(0.01 * outlier_perc * d)))
    return flat.topk(k, dim=1).values.mean(1)


def percentile(values: Tensor, q: float, dim: Optional[int] = None) -> Tensor:
    """``q``-th percentile (q in [0, 100]) with linear interpolation (numpy's default): of all of ``values``, or
    along ``dim`` (one per slice, that dimension removed).

    Sort-based, so it has no size limit (unlike ``torch.quantile``). An empty input (or dimension) gives NaN.
    """
    if not 0 <= q <= 100:
        raise ValueError(f"q: expected a float in [0, 100], got {q}")
    v = values.reshape(-1) if dim is None else values.movedim(dim, -1)
    n = v.shape[-1]
    if n == 0:
        return v.new_full(v.shape[:-1], float("nan"), dtype=torch.float32)
    v = v.float().sort(dim=-1).values
    pos = (n - 1) * q / 100.0
    lo = int(math.floor(pos))
    hi = min(lo + 1, n - 1)
    return v[..., lo] + (v[..., hi] - v[..., lo]) * (pos - lo)


def infer_threshold(scores: Tensor, threshold_perc: float = 90.0) -> Tensor:
    """Outlier threshold: the ``threshold_perc`` percentile of ``scores (Tensor[...])`` on a reference set.

    With a mixed set of known inlier fraction f, ``threshold_perc = 100 f`` flags the expected share of outliers
    (the thesis used 90 on instance scores of a 200:75 mixed set). Returns a 0-dim float tensor.
    """
    if not 0 <= threshold_perc <= 100:
        raise ValueError(f"threshold_perc: expected a float in [0, 100], got {threshold_perc}")
    if scores.numel() == 0:
        raise ValueError("scores: expected at least one score, got an empty tensor")
    return percentile(scores, threshold_perc)
