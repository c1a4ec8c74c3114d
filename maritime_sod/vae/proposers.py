"""The VAE anomaly ROI proposer (`RoiProposer`).

The proposer interface (`Proposer`), the thesis's OpenCV Otsu baseline (`OtsuProposer`) and the registry of named
proposers live in `maritime_sod.proposers` (they are no VAE things); they are re-exported here for compatibility.
The interface: a list of images `Tensor[3, H, W]` (float in [0, 1], or anything
`maritime_sod.data.image.to_float_image` accepts: grayscale, RGBA, uint8, HWC numpy) in, one dict per image with at
least `boxes (Tensor[K, 4])` (x1, y1, x2, y2 in original-image pixels) and `scores (Tensor[K])` out; `RoiProposer`
also returns `heatmap (Tensor[H, W])`.

`RoiProposer` pipeline per image: Table 3.3 scaling and 64x64 patches (`patchify`) -> per-pixel
feature score with `samples` reconstructions (`feature_score`, all patches of all images batched together)
-> `unpatchify` -> block max pooling (`pool`: one value per `pool x pool` block) -> smoothing of the
block map (None by default, "knn" or "median"; a 3x3 window covers 3x3 blocks) -> threshold -> connected components of blocks
-> boxes scaled to the original image; the returned heat map is the block map expanded to the scaled size and resized
(bilinearly) to the original size.

Threshold: "yen", "otsu", "triangle" (per image, on the 8-bit map), "percentile" (the checkpoint's mixed-set
threshold, absolute), "background" (absolute: the `background_quantile` percentile of post-processed block
scores on held-out background patches, from the checkpoint's calibration; it flags about `100 - q` % of a clean
sea and does not depend on what else is in the image) or a float (absolute). Every threshold is raised to `min_score`, an *absolute* floor that
defaults to the checkpoint's calibrated `min_score` (the 90th percentile of post-processed block scores on held-out
background patches of all sea conditions; see `maritime_sod.vae.train`): a histogram threshold splits any map
in two, so without the floor a clean sea would still give ROIs; with it, a calm or clean sea gives none. Whitecaps,
sun glitter and floating debris are anomalies to the VAE too: a rough background sea still gives some ROIs unless
the floor is raised (`min_score`), at a cost in recall (measured in maritime_sod/weights/VAE_README.md).
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence, Union

import torch
from torch import Tensor, nn

from ..proposers import OtsuProposer, Proposer, grayscale, proposer_images
from .patches import patchify, unpatchify
from .roi import expand_blocks, extract_rois, max_pool_heatmap, smooth_heatmap
from .scores import feature_score
from .thresholds import HISTOGRAM_THRESHOLDS

__all__ = ["Proposer", "RoiProposer", "OtsuProposer", "THRESHOLD_MODES", "grayscale"]

THRESHOLD_MODES = tuple(HISTOGRAM_THRESHOLDS.names()) + ("percentile", "background")


class RoiProposer(nn.Module):
    """VAE anomaly ROI proposer (thesis 3.5 / 4.2.3), an `nn.Module`.

    Args:
        vae: a `maritime_sod.vae.ConvVAE`; None loads the shipped compact checkpoint (`load_vae`).
        threshold: "yen" (default), "otsu", "triangle", "percentile", "background" or a float (module doc).
        background_quantile: percentile used by `threshold="background"` (a key of the checkpoint's
            `calibration["block_quantiles"]`).
        pool: block max-pooling size in scaled-image pixels (1 = off); ROIs are unions of such blocks.
        smoothing: None (default: max pooling alone, the thesis's ROI method), "knn" or "median" (on the block map).
        smoothing_kwargs: passed to the smoothing function (`k`/`window` or `kernel`).
        samples: stochastic reconstructions averaged per patch.
        batch_size: patches per VAE forward pass.
        min_score: absolute floor of the threshold; None: `vae.calibration["min_score"]` if the VAE has one, else
            0 (no floor).
        min_peak: ROIs whose peak heat is `<= min_peak` are dropped (hysteresis; default None: off). Use it with
            `min_score=0` to draw ROIs at the histogram threshold but keep only those with a calibrated peak.
        min_area: smallest component, in blocks.
        score: ROI score, "max" or "mean" heat inside the component.
        scaling: patch scaling (`patchify`), default the thesis's Table 3.3.

    `forward(images)` -> list of `dict(boxes Tensor[K, 4], scores Tensor[K], heatmap Tensor[H, W],
    threshold Tensor[])` in original-image pixels.
    """

    def __init__(self, vae: Optional[nn.Module] = None, threshold: Union[str, float] = "yen", pool: int = 4,
                 smoothing: Optional[str] = None, smoothing_kwargs: Optional[dict] = None, samples: int = 4,
                 batch_size: int = 256, min_score: Optional[float] = None, min_area: int = 1, score: str = "max",
                 scaling: Union[str, int, None] = "thesis", background_quantile: float = 97.5,
                 min_peak: Optional[float] = None) -> None:
        super().__init__()
        if vae is None:
            from .train import load_vae

            vae = load_vae()
        if isinstance(threshold, str) and threshold not in THRESHOLD_MODES:
            raise ValueError(f"threshold: expected a float or one of {THRESHOLD_MODES}, got {threshold!r}")
        if not isinstance(threshold, str) and not isinstance(threshold, (int, float)):
            raise ValueError(f"threshold: expected a float or one of {THRESHOLD_MODES}, got {threshold!r}")
        calibration = dict(getattr(vae, "calibration", {}) or {})
        if threshold == "percentile":
            if "mixed_threshold" not in calibration:
                raise ValueError("threshold: 'percentile' needs a checkpoint calibrated on a mixed set "
                                 "(train-vae --mixed-data), this VAE has no calibration['mixed_threshold']")
            threshold = float(calibration["mixed_threshold"])
        elif threshold == "background":
            table = calibration.get("block_quantiles") or {}
            if str(float(background_quantile)) not in table:
                raise ValueError(f"background_quantile: expected one of {sorted(float(k) for k in table)} (the "
                                 f"checkpoint's calibration['block_quantiles']), got {background_quantile!r}")
            threshold = float(table[str(float(background_quantile))])
        if smoothing not in (None, "none", "knn", "median"):
            raise ValueError(f"smoothing: expected 'knn', 'median' or None, got {smoothing!r}")
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size: expected an int >= 1, got {batch_size!r}")
        self.vae = vae
        self.threshold = threshold
        self.pool = pool
        self.smoothing = smoothing
        self.smoothing_kwargs = dict(smoothing_kwargs or {})
        self.samples = samples
        self.batch_size = batch_size
        self.min_score = float(calibration.get("min_score", 0.0)) if min_score is None else float(min_score)
        self.min_peak = None if min_peak is None else float(min_peak)
        self.min_area = min_area
        self.score = score
        self.scaling = scaling

    @property
    def patch_size(self) -> int:
        return int(self.vae.config.input_size)

    @torch.no_grad()
    def heatmaps(self, images: Sequence[Tensor]) -> List[Dict[str, object]]:
        """Post-processed block maps: list of `dict(map Tensor[h, w], layout)`.

        `map` is the block-max-pooled (`pool`) and smoothed feature-score map of the scaled image: one value
        per `pool x pool` block, `h = ceil(H' / pool)`.
        """
        ims = proposer_images(images)
        device = next(self.vae.parameters()).device
        layouts, chunks = [], []
        for im in ims:
            p, layout = patchify(im.to(device), self.patch_size, self.scaling)
            layouts.append(layout)
            chunks.append(p)
        if not chunks:
            return []
        scores = feature_score(self.vae, torch.cat(chunks), self.samples, self.batch_size)
        out = []
        for layout, fs in zip(layouts, scores.split([lay.num_patches for lay in layouts])):
            m = max_pool_heatmap(unpatchify(fs, layout), self.pool, expand=False)
            m = smooth_heatmap(m, self.smoothing, **self.smoothing_kwargs)
            out.append({"map": m[0, 0], "layout": layout})
        return out

    def forward(self, images: Sequence[Tensor]) -> List[Dict[str, Tensor]]:
        results = []
        for item in self.heatmaps(images):
            m, layout = item["map"], item["layout"]
            (H, W), (h, w) = layout.original_size, layout.size
            sy, sx = (1.0, 1.0) if layout.padded else (H / h, W / w)
            rois = extract_rois(m, self.threshold, method=self.score, min_area=self.min_area,
                                min_score=self.min_score, box_scale=(sy * self.pool, sx * self.pool),
                                min_peak=self.min_peak)
            boxes = rois["boxes"]
            if boxes.numel():
                boxes = torch.stack([boxes[:, 0].clamp(0, W), boxes[:, 1].clamp(0, H),
                                     boxes[:, 2].clamp(0, W), boxes[:, 3].clamp(0, H)], 1)
            heat = expand_blocks(m, self.pool, (h, w))
            heat = heat[:H, :W] if layout.padded else layout.to_original(heat)
            results.append({"boxes": boxes, "scores": rois["scores"], "heatmap": heat, "threshold": rois["threshold"]})
        return results
