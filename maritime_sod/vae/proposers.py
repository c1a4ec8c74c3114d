"""The VAE anomaly ROI proposer (`RoiProposer`).

The proposer interface (`Proposer`), the thesis's OpenCV Otsu baseline (`OtsuProposer`) and the registry of named
proposers live in `maritime_sod.proposers` (they are no VAE things); they are re-exported here for compatibility.
The interface: a list of images `Tensor[3, H, W]` (float in [0, 1], or anything
`maritime_sod.data.image.to_float_image` accepts: grayscale, RGBA, uint8, HWC numpy) in, one dict per image with at
least `boxes (Tensor[K, 4])` (x1, y1, x2, y2 in original-image pixels) and `scores (Tensor[K])` out; `RoiProposer`
also returns `heatmap (Tensor[H, W])`.

`RoiProposer` pipeline per image: Table 3.3 scaling and 64x64 patches (`patchify`) -> per-pixel
feature score with `samples` reconstructions (`feature_score`, all patches of all images batched together; the
per-pixel `error` is "mse", the squared error, or "glitter", `glitter_aware_error`: the grey part of the residual,
which sun glitter, whitecaps and foam make, down-weighted against its colour part; the default is the error the
checkpoint was calibrated for, `calibration["error"]`, "glitter" for the shipped weights)
-> `unpatchify` -> block max pooling (`pool`: one value per `pool x pool` block) -> smoothing of the
block map (None by default, "knn" or "median"; a 3x3 window covers 3x3 blocks) -> threshold -> connected components of blocks
-> boxes scaled to the original image; the returned heat map is the block map expanded to the scaled size and resized
(bilinearly) to the original size.

Threshold: "yen", "otsu", "triangle" (per image, on the 8-bit map), "percentile" (the checkpoint's mixed-set
threshold, absolute), "background" (absolute: the `background_quantile` percentile of post-processed block
scores on held-out background patches, from the checkpoint's calibration; it flags about `100 - q` % of a clean
sea and does not depend on what else is in the image), "frame" (per-frame background statistics: the
`frame_quantile` percentile of this image's own block map, `frame_quantile_threshold`; it flags at most about
`100 - frame_quantile` % of the blocks of a rough or glittering frame, where an absolute threshold would flag whole
glitter patches, while the floor below keeps a calm sea silent) or a float (absolute). Every threshold is raised to `min_score`, an *absolute* floor that
defaults to the checkpoint's calibrated `min_score` (the 90th percentile of post-processed block scores on held-out
background patches of all sea conditions; see `maritime_sod.vae.train`): a histogram threshold splits any map
in two, so without the floor a clean sea would still give ROIs; with it, a calm or clean sea gives none. Whitecaps,
sun glitter and floating debris are anomalies to the VAE too: a rough background sea still gives some ROIs unless
the floor is raised (`min_score`), at a cost in recall (measured in maritime_sod/weights/VAE_README.md).

Altitude-aware proposals (the thesis's future work, sections 3.5.2 and 5.2: apply the altitude-aware scaling to
the VAE too): `forward(images, altitudes, cameras)` runs the VAE on each image whose altitude and camera are known
at the scale where the smallest target, a swimmer's head of `target_m = 0.3` m, still spans `target_px = 4`
pixels (`altitude_scaling`), instead of the fixed Table 3.3 size; an image without altitude or camera keeps
`scaling`.
"""
from __future__ import annotations

import math
from typing import Any, Dict, List, Optional, Sequence, Union

import torch
from torch import Tensor, nn

from ..proposers import OtsuProposer, Proposer, grayscale, proposer_images
from ..validation import check_int, check_number
from .patches import patchify, unpatchify
from .roi import expand_blocks, extract_rois, max_pool_heatmap, smooth_heatmap
from .scores import PIXEL_ERRORS, feature_score
from .thresholds import HISTOGRAM_THRESHOLDS, frame_quantile_threshold

__all__ = ["Proposer", "RoiProposer", "OtsuProposer", "THRESHOLD_MODES", "grayscale", "altitude_scaling"]

THRESHOLD_MODES = tuple(HISTOGRAM_THRESHOLDS.names()) + ("percentile", "background", "frame")

#: Smallest target of the search (a swimmer's head seen from above, metres) and the pixels it must span.
SMALLEST_TARGET_M = 0.3
SMALLEST_TARGET_PX = 4.0


def altitude_scaling(height: int, width: int, altitude_m: float, camera: object, patch_size: int = 64,
                     target_m: float = SMALLEST_TARGET_M, target_px: float = SMALLEST_TARGET_PX) -> int:
    """Shorter side (a multiple of `patch_size`) to scale an image to so a `target_m` object spans `target_px`.

    With the nadir ground sampling distance `gsd = camera.gsd(altitude_m, width)` (m/px of this image), the
    target spans `target_m / gsd` pixels; the image is scaled by `s = min(1, target_px * gsd / target_m)` (never
    up) and its shorter side `s * min(height, width)` rounded up to a multiple of `patch_size` (at least one
    patch), so the target spans at least `target_px` pixels after `patchify(..., scaling=side)`.

    Args:
        height, width: image size in pixels.
        altitude_m: altitude in metres (> 0).
        camera: a `maritime_sod.tiling.camera.Camera` or preset name.
        patch_size: the VAE's patch side.
        target_m, target_px: smallest target size in metres and the pixels it must span (> 0).

    Returns:
        int: the `scaling` argument of `patchify`.
    """
    from ..tiling.camera import get_camera

    for name, value in (("altitude_m", altitude_m), ("target_m", target_m), ("target_px", target_px)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ValueError(f"{name}: expected a positive number, got {value!r}")
    cam = get_camera(camera)
    gsd = float(cam.gsd(float(altitude_m), width))
    s = min(1.0, target_px * gsd / target_m)
    side = -(-int(math.ceil(s * min(height, width) - 1e-9)) // patch_size) * patch_size
    return max(patch_size, side)


# Any valid camera for the argument checks of `RoiProposer.__init__`.
_ANY_CAMERA = "dji_mavic_4k"


class RoiProposer(nn.Module):
    """VAE anomaly ROI proposer (thesis 3.5 / 4.2.3), an `nn.Module`.

    uint8 images are scaled to the patch grid on their uint8 pixels (`patchify`) and only then made float, so a
    TwoStageDetector hands it uint8 frames as they are (`accepts_uint8`).

    Args:
        vae: a `maritime_sod.vae.ConvVAE`; None loads the shipped compact checkpoint (`load_vae`).
        threshold: "frame" (default), "yen", "otsu", "triangle", "percentile", "background" or a float (module
            doc).
        background_quantile: percentile used by `threshold="background"` (a key of the checkpoint's
            `calibration["block_quantiles"]`).
        frame_quantile: percentile of each frame's block map used by `threshold="frame"` (in [0, 100]).
        pool: block max-pooling size in scaled-image pixels (1 = off); ROIs are unions of such blocks.
        smoothing: None (default: max pooling alone, the thesis's ROI method), "knn" or "median" (on the block map).
        smoothing_kwargs: passed to the smoothing function (`k`/`window` or `kernel`).
        samples: stochastic reconstructions averaged per patch (default 1: on the validation set, default recipe
            seed 1, 1 and 4 gave the same pixel AUROC, recall and flagged share, 0.906 / 0.918 / 5.5 %, and the VAE
            costs a quarter; the thesis's alibi-detect averaged several).
        seed: the latent samples of each call come from a generator seeded with it, so an image gives the same
            ROIs on every run and whatever ran before (default 0); None: torch's global RNG (run-to-run
            variation unless the caller seeds it).
        batch_size: patches per VAE forward pass (default 128, about half a megapixel of 64 px patches, in the
            spirit of the tiles' `maritime_sod.models.core.CPU_BATCH_PIXELS`: smaller calls stay in a CPU's caches;
            in `benchmarks.fps_vs_map` the proposer's time moved within the run-to-run noise against 256). The
            generator's latent draws do not depend on it, and the scores agree to float rounding (about 1e-7).
        error: per-pixel error of `feature_score`, "mse" or "glitter" (`maritime_sod.vae.scores.PIXEL_ERRORS`);
            None (default): the checkpoint's `calibration["error"]` ("mse" if it has none). The calibrated
            thresholds (`min_score`, "percentile", "background") are in the units of that error: with another
            error, a calibrated checkpoint needs an explicit `min_score` and a histogram, "frame" or float
            threshold (else a ValueError).
        error_kwargs: keyword arguments of the error (e.g. `bright_weight`, `dark_weight` of "glitter"); None:
            the checkpoint's `calibration["error_kwargs"]` when `error` is the calibrated one, else the defaults.
        min_score: absolute floor of the threshold; None: `vae.calibration["min_score"]` if the VAE has one, else
            0 (no floor).
        min_peak: ROIs whose peak heat is `<= min_peak` are dropped (hysteresis; default None: off). Use it with
            `min_score=0` to draw ROIs at the histogram threshold but keep only those with a calibrated peak.
        min_area: smallest component, in blocks.
        score: ROI score, "max" or "mean" heat inside the component.
        scaling: patch scaling (`patchify`), default the thesis's Table 3.3; used for images without a known
            altitude and camera.
        target_m, target_px: smallest target (metres) and the pixels it must span, for altitude-aware scaling
            (`altitude_scaling`; defaults: a 0.3 m swimmer's head, 4 px).

    `forward(images, altitudes=None, cameras=None)` -> list of `dict(boxes Tensor[K, 4], scores Tensor[K],
    heatmap Tensor[H, W], threshold Tensor[])` in original-image pixels. `altitudes` (metres or None per image)
    and `cameras` (a Camera, preset name or None per image, or one for all) switch an image to altitude-aware
    scaling (module docstring) when both are known.
    """

    #: `maritime_sod.proposers.Proposer`: uint8 frames are passed as they are (see the class docstring).
    accepts_uint8 = True

    def __init__(self, vae: Optional[nn.Module] = None, threshold: Union[str, float] = "frame", pool: int = 4,
                 smoothing: Optional[str] = None, smoothing_kwargs: Optional[dict] = None, samples: int = 1,
                 batch_size: int = 128, min_score: Optional[float] = None, min_area: int = 1, score: str = "max",
                 scaling: Union[str, int, None] = "thesis", background_quantile: float = 97.5,
                 min_peak: Optional[float] = None, target_m: float = SMALLEST_TARGET_M,
                 target_px: float = SMALLEST_TARGET_PX, error: Optional[str] = None,
                 error_kwargs: Optional[Dict[str, float]] = None, frame_quantile: float = 97.0,
                 seed: Optional[int] = 0) -> None:
        super().__init__()
        if vae is None:
            from .train import load_vae

            vae = load_vae()
        if isinstance(threshold, str) and threshold not in THRESHOLD_MODES:
            raise ValueError(f"threshold: expected a float or one of {THRESHOLD_MODES}, got {threshold!r}")
        if not isinstance(threshold, str) and not isinstance(threshold, (int, float)):
            raise ValueError(f"threshold: expected a float or one of {THRESHOLD_MODES}, got {threshold!r}")
        calibration = dict(getattr(vae, "calibration", {}) or {})
        calibrated_error = calibration.get("error") or "mse"
        if error is None:
            error = calibrated_error
        PIXEL_ERRORS.check(error)
        uses_calibration = (min_score is None and "min_score" in calibration) or threshold in ("percentile",
                                                                                             "background")
        if error != calibrated_error and uses_calibration:
            raise ValueError(f"error: {error!r} is not the error the checkpoint was calibrated for "
                             f"({calibrated_error!r}); give min_score and a histogram or float threshold, or "
                             f"recalibrate the checkpoint (maritime_sod.vae.train.recalibrate(..., error={error!r}))")
        if error_kwargs is None:
            error_kwargs = dict(calibration.get("error_kwargs") or {}) if error == calibrated_error else {}
        error_kwargs = dict(error_kwargs)
        try:  # unknown names or bad weights fail here, not at the first image
            PIXEL_ERRORS.get(error)(torch.zeros(1, 3, 1, 1), torch.zeros(1, 3, 1, 1), **error_kwargs)
        except TypeError as exc:
            raise ValueError(f"error_kwargs: expected keyword arguments of the {error!r} error, got "
                             f"{sorted(error_kwargs)} ({exc})") from exc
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
        self.frame_quantile = check_number("frame_quantile", frame_quantile, 0.0, 100.0,
                                           what="a percentile in [0, 100]")
        if smoothing not in (None, "none", "knn", "median"):
            raise ValueError(f"smoothing: expected 'knn', 'median' or None, got {smoothing!r}")
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size: expected an int >= 1, got {batch_size!r}")
        self.vae = vae
        self.error = error
        self.error_kwargs = error_kwargs
        self.threshold = threshold
        self.pool = pool
        self.smoothing = smoothing
        self.smoothing_kwargs = dict(smoothing_kwargs or {})
        self.samples = samples
        self.batch_size = batch_size
        self.seed = check_int("seed", seed, 0, allow_none=True, what="None or an int >= 0")
        self.min_score = float(calibration.get("min_score", 0.0)) if min_score is None else float(min_score)
        self.min_peak = None if min_peak is None else float(min_peak)
        self.min_area = min_area
        self.score = score
        self.scaling = scaling
        altitude_scaling(64, 64, 1.0, _ANY_CAMERA, 64, target_m, target_px)  # checks target_m, target_px
        self.target_m, self.target_px = float(target_m), float(target_px)

    @property
    def patch_size(self) -> int:
        return int(self.vae.config.input_size)

    def scalings(self, images: Sequence[Tensor], altitudes: Optional[Sequence[Optional[float]]] = None,
                 cameras: Any = None) -> list:
        """The `patchify` scaling of each image: `altitude_scaling` where its altitude and camera are known,
        else `scaling`."""
        n = len(images)
        alts = [None] * n if altitudes is None else list(altitudes)
        cams = cameras if isinstance(cameras, (list, tuple)) else [cameras] * n
        if len(alts) != n or len(cams) != n:
            raise ValueError(f"altitudes, cameras: expected one per image ({n}), got {len(alts)} and {len(cams)}")
        out = []
        for im, alt, cam in zip(images, alts, cams):
            if alt is None or cam is None:
                out.append(self.scaling)
            else:
                h, w = int(im.shape[-2]), int(im.shape[-1])
                out.append(altitude_scaling(h, w, alt, cam, self.patch_size, self.target_m, self.target_px))
        return out

    @torch.no_grad()
    def heatmaps(self, images: Sequence[Tensor], altitudes: Optional[Sequence[Optional[float]]] = None,
                 cameras: Any = None) -> List[Dict[str, object]]:
        """Post-processed block maps: list of `dict(map Tensor[h, w], layout)`.

        `map` is the block-max-pooled (`pool`) and smoothed feature-score map of the scaled image: one value
        per `pool x pool` block, `h = ceil(H' / pool)`. `altitudes`, `cameras`: as in `forward`.
        """
        ims = proposer_images(images, keep_uint8=True)  # uint8 frames are downscaled before their float copy
        device = next(self.vae.parameters()).device
        layouts, chunks = [], []
        for im, scaling in zip(ims, self.scalings(ims, altitudes, cameras)):
            p, layout = patchify(im.to(device), self.patch_size, scaling)
            layouts.append(layout)
            chunks.append(p)
        if not chunks:
            return []
        generator = None if self.seed is None else torch.Generator(device=device).manual_seed(self.seed)
        scores = feature_score(self.vae, torch.cat(chunks), self.samples, self.batch_size, self.error,
                               self.error_kwargs, generator=generator)
        out = []
        for layout, fs in zip(layouts, scores.split([lay.num_patches for lay in layouts])):
            m = max_pool_heatmap(unpatchify(fs, layout), self.pool, expand=False)
            m = smooth_heatmap(m, self.smoothing, **self.smoothing_kwargs)
            out.append({"map": m[0, 0], "layout": layout})
        return out

    def forward(self, images: Sequence[Tensor], altitudes: Optional[Sequence[Optional[float]]] = None,
                cameras: Any = None) -> List[Dict[str, Tensor]]:
        results = []
        for item in self.heatmaps(images, altitudes, cameras):
            m, layout = item["map"], item["layout"]
            (H, W), (h, w) = layout.original_size, layout.size
            sy, sx = (1.0, 1.0) if layout.padded else (H / h, W / w)
            threshold = self.threshold
            if threshold == "frame":
                threshold = frame_quantile_threshold(m, self.frame_quantile)
            rois = extract_rois(m, threshold, method=self.score, min_area=self.min_area,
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
