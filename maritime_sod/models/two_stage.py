"""Two-stage detection (thesis Figures 3.9b and 3.16): ROI proposals -> altitude-scaled crops -> detector.

Instead of tiling the whole (DSS-scaled) frame, a cheap first stage proposes regions of interest and the
detector only sees detector-sized crops around them. Pipeline per image (:class:`TwoStageDetector`):

1. **Proposals**: ``proposer(images)`` on the original images gives ROI boxes in original pixels.
2. **Scale**: the DSS policy gives the image's scaled size for its altitude and camera (the thesis: "choose the
   patch size from the altitude-aware scaling, the target size and the camera"); a ``crop_size`` crop of the
   scaled frame is what the detector was trained on, i.e. ``crop_size / scale`` original pixels.
3. **ROIs in the scaled frame**: mapped with :func:`~maritime_sod.tiling.scaling.scale_boxes`, grown by
   ``context_px`` (scaled pixels) on every side, clipped, and merged (:func:`merge_rois`: union of boxes that
   overlap after growth, repeated until stable, so ROIs closer than ``2 * context_px`` end up in one region).
4. **Crops** (:func:`plan_crops`): a region larger than a crop is covered by a :func:`~maritime_sod.tiling.grid.tile_grid`
   of crops over it (overlap ``crop_overlap``), so nothing is dropped; the remaining small regions are packed
   greedily: the best-scored unassigned region seeds a crop, its nearest neighbours join while their union still
   fits in one crop, the crop is centred on that union and shifted inside the scaled frame (a frame smaller than a
   crop is padded with 0, as :func:`~maritime_sod.tiling.grid.iter_tile_batches` pads), and every region lying
   inside the final crop is covered by it. Crop windows are integer scaled-frame pixels.
5. **Extraction** (``extract``): ``"resize"`` resizes the whole frame once with
   :func:`~maritime_sod.tiling.scaling.resize_image` (the exact pixels the DSS-sliced pass sees) and gathers the
   windows with one ``index_select`` from a strided view; ``"roi_align"`` resizes only the needed regions: each
   window is mapped to original pixels and cropped-and-resized by one batched :func:`torchvision.ops.roi_align`
   call per image and batch (``aligned=True``, adaptive sampling ratio, which anti-aliases a downscale by
   averaging ``ceil(1 / scale)^2`` samples per output pixel; bilinear sampling at bin centres, i.e. the geometry of
   ``align_corners=False``, so boxes map back with the same factors). ``"auto"`` (default): ``roi_align`` on CUDA,
   ``resize`` elsewhere. Measured on the 2-core CPU of this project (3840x2160 frame): resizing the whole frame to
   1152x648 takes 0.12 s, one 640x640 ``roi_align`` crop 0.44 s (0.10 s at a sampling ratio of 2), so on CPU a
   whole-frame resize is cheaper from the second crop on; on a GPU both are negligible and ``roi_align`` never
   materialises the scaled frame. Unscaled frames (scale 1) are always gathered directly.
6. **Detection**: the crops of all images go through the detector in batches of ``batch_size``
   (:class:`~maritime_sod.models.SlicedDetector`'s model call), boxes are shifted back, clipped to their crop window
   and the scaled frame, mapped to original pixels with :func:`~maritime_sod.tiling.scaling.unscale_boxes`, and
   merged per image with :func:`~maritime_sod.tiling.merge.merge_predictions` as tiles are (an object straddling two
   crops becomes one box).

An image without ROIs gets no detections (``no_roi="none"``) or the full DSS-sliced pass (``no_roi="sliced"``). An
image whose ROIs need at least as many crops as the full pass has tiles gets the full pass (``cap_crops=True``):
the two-stage pipeline never costs more detector inputs than the DSS-sliced one. An image the DSS policy scales to
a single tile (``direct_max_tiles=1``, e.g. a 4K frame below 30 m) skips the proposer and gets that tile: no
plan can be cheaper.

Proposer interface
------------------
Any callable (typically an ``nn.Module``, so ``.to(device)`` moves it along) with
``proposer(images: list[Tensor[3, H, W]] float in [0, 1]) -> list[dict]``, one dict per image with ``boxes``
(Tensor[K, 4], x1, y1, x2, y2 in original-image pixels, float) and ``scores`` (Tensor[K]); extra keys (``heatmap``,
``threshold``) are ignored. It is the :class:`maritime_sod.vae.proposers.Proposer` protocol, met by
:class:`maritime_sod.vae.RoiProposer` (VAE anomaly map) and :class:`maritime_sod.vae.proposers.OtsuProposer`
(the thesis's OpenCV baseline). A thermal-band proposer fits the same contract: it takes the same RGB tensors (or
reads its band from elsewhere, aligned with the RGB frame) and returns boxes in the RGB frame's pixels. Named
proposers for :meth:`TwoStageDetector.from_names` live in :data:`PROPOSERS` (:func:`register_proposer`,
:func:`get_proposer`).

Crop planning (steps 3-4) runs on the host on the few ROI boxes of each image (one small copy per image); the pixel
work (resize or ``roi_align``, gather, detector, box mapping, merging) stays on the detector's device.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor, nn

from ..data.image import to_float_image
from ..tiling.boxes import check_boxes, clip_boxes
from ..tiling.camera import Camera, get_camera
from ..tiling.grid import _padded, _window_view, count_tiles, tile_grid
from ..tiling.merge import MERGE_METHODS, merge_predictions, nmm
from ..tiling.scaling import resize_image, scale_boxes, unscale_boxes
from .size_prior import frame_box_gsd
from .sliced import AltitudeAwareDetector, SlicedDetector, _clip_to_windows, images_for_resize, model_device

__all__ = ["TwoStageDetector", "merge_rois", "plan_crops", "PROPOSERS", "get_proposer", "register_proposer"]

ImagesLike = Union[Tensor, Sequence[Any]]
_EXTRACT = ("auto", "resize", "roi_align")
_NO_ROI = ("none", "sliced")
_PROPOSER_INPUT = ("original", "scaled")
# Threshold of the "any overlap" merge: IoS >= this means a positive intersection for any realistic box size.
_ANY_OVERLAP = 1e-9


# ---------------------------------------------------------------------------------------------------------------
# Proposer registry
# ---------------------------------------------------------------------------------------------------------------


def _vae_proposer(**options: Any) -> nn.Module:
    from ..vae import RoiProposer

    return RoiProposer(**options)


def _otsu_proposer(**options: Any) -> nn.Module:
    from ..vae.proposers import OtsuProposer

    return OtsuProposer(**options)


#: Proposer factories by name (``factory(**options) -> proposer``), used by :meth:`TwoStageDetector.from_names`.
PROPOSERS: Dict[str, Callable[..., Any]] = {"vae": _vae_proposer, "otsu": _otsu_proposer}


def register_proposer(name: str, factory: Callable[..., Any], overwrite: bool = False) -> None:
    """Add a proposer factory (``factory(**options)`` returning a proposer, see the module docstring)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"name: expected a non-empty str, got {name!r}")
    if name in PROPOSERS and not overwrite:
        raise ValueError(f"name: a proposer named {name!r} is already registered (pass overwrite=True)")
    if not callable(factory):
        raise ValueError(f"factory: expected a callable returning a proposer, got {factory!r}")
    PROPOSERS[name] = factory


def get_proposer(name: str, **options: Any) -> Any:
    """Build the named proposer (``"vae"``: the shipped VAE :class:`~maritime_sod.vae.RoiProposer`, ``"otsu"``)."""
    if name not in PROPOSERS:
        raise ValueError(f"proposer: expected one of {sorted(PROPOSERS)}, got {name!r}")
    return PROPOSERS[name](**options)


# ---------------------------------------------------------------------------------------------------------------
# Pure planning functions
# ---------------------------------------------------------------------------------------------------------------


def merge_rois(boxes: Tensor, scores: Optional[Tensor] = None, max_exact: int = 256,
               cell: int = 8) -> Tuple[Tensor, Tensor]:
    """Merge overlapping regions into their union until no two regions overlap.

    Regions with a positive intersection are grouped transitively (:func:`~maritime_sod.tiling.merge.nmm`,
    class-agnostic) and replaced by their enclosing box; since a union can reach regions none of its members
    touched, this repeats until the count is stable. Regions that only touch (zero-area intersection) stay apart.

    More than ``max_exact`` regions (a threshold proposer on a rough sea can give thousands, one of them huge,
    which defeats the sparse pair search) are first grouped on a coarse occupancy raster: the boxes are painted
    on a grid of ``cell``-pixel cells with a 2-D difference array (no loop over boxes or cells), the grid's
    4-connected components (OpenCV) group the boxes, and each group becomes the exact union of its members'
    boxes; regions less than one cell apart may then merge too. The exact merge then finishes on the unions.

    Args:
        boxes (Tensor[K, 4]): x1, y1, x2, y2 in absolute pixels (float, >= 0).
        scores (Tensor[K] | None): region scores (``None``: all 1); a union gets its members' maximum.
        max_exact: largest count merged exactly from the start.
        cell: raster cell in pixels for larger counts.

    Returns:
        (Tensor[M, 4], Tensor[M]): pairwise non-overlapping regions and scores, by descending score, M <= K.
    """
    check_boxes(boxes, "boxes")
    if scores is None:
        scores = torch.ones(boxes.shape[0], dtype=boxes.dtype, device=boxes.device)
    if boxes.shape[0] > max_exact:
        boxes, scores = _raster_groups(boxes, scores, cell)
    n = boxes.shape[0]
    while n > 1:
        boxes, scores, _ = nmm(boxes, scores, None, threshold=_ANY_OVERLAP, metric="ios", class_agnostic=True)
        if boxes.shape[0] == n:
            break
        n = boxes.shape[0]
    return boxes, scores


def _raster_groups(boxes: Tensor, scores: Tensor, cell: int) -> Tuple[Tensor, Tensor]:
    """Unions of the boxes (Tensor[K, 4], >= 0) whose ``cell``-pixel footprints are 4-connected (see
    :func:`merge_rois`); computed on the CPU, returned on the boxes' device."""
    import cv2

    b = boxes.detach().to("cpu", torch.float64)
    lo = torch.div(b[:, :2], cell, rounding_mode="floor").clamp(min=0).to(torch.int64)
    hi = torch.maximum(torch.ceil(b[:, 2:] / cell).to(torch.int64), lo + 1)
    gw, gh = int(hi[:, 0].max()), int(hi[:, 1].max())
    diff = torch.zeros(gh + 1, gw + 1, dtype=torch.int32)
    ones = torch.ones(b.shape[0], dtype=torch.int32)
    for (ys, xs), sign in (((lo[:, 1], lo[:, 0]), 1), ((lo[:, 1], hi[:, 0]), -1), ((hi[:, 1], lo[:, 0]), -1),
                           ((hi[:, 1], hi[:, 0]), 1)):
        diff.index_put_((ys, xs), sign * ones, accumulate=True)
    occupied = (diff.cumsum(0).cumsum(1)[:gh, :gw] > 0).to(torch.uint8).numpy()
    _, labels = cv2.connectedComponents(occupied, connectivity=4)
    group = torch.from_numpy(labels.astype("int64"))[lo[:, 1], lo[:, 0]]
    _, group = torch.unique(group, return_inverse=True)
    m = int(group.max()) + 1
    g2 = group[:, None].expand(-1, 2).to(boxes.device)
    xy1 = boxes.new_full((m, 2), float("inf")).scatter_reduce(0, g2, boxes[:, :2], reduce="amin")
    xy2 = boxes.new_full((m, 2), float("-inf")).scatter_reduce(0, g2, boxes[:, 2:], reduce="amax")
    best = scores.new_full((m,), float("-inf")).scatter_reduce(0, group.to(scores.device), scores, reduce="amax")
    return torch.cat([xy1, xy2], 1), best


def _fit_start(lo: Tensor, length: Tensor, crop: int, size: int) -> Tensor:
    """Start of a ``crop`` window centred on ``[lo, lo + length)`` (integer tensors), shifted inside ``[0, size)``
    (start 0 when ``size < crop``: the window then extends beyond the frame and is padded)."""
    start = lo + torch.div(length - crop, 2, rounding_mode="floor")
    return start.clamp(min=0, max=max(size - crop, 0))


def plan_crops(rois: Tensor, height: int, width: int, crop_size: int = 640, scores: Optional[Tensor] = None,
               overlap: Union[float, int] = 0.2, max_crops: Optional[int] = None) -> Tensor:
    """Crop windows covering every region of interest (see the module docstring, step 4).

    Args:
        rois (Tensor[K, 4]): regions x1, y1, x2, y2 in pixels of the (scaled) frame, already grown, clipped and
            merged (:func:`merge_rois`); any float values are accepted and rounded outwards.
        height, width: frame size in pixels.
        crop_size: side of a square crop in pixels.
        scores (Tensor[K] | None): seeds of the greedy packing are taken by descending score (``None``: in order).
        overlap: overlap of the crops tiling a region larger than a crop (ratio in [0, 1) or int pixels, as
            :func:`~maritime_sod.tiling.grid.tile_grid`).
        max_crops: stop planning once this many windows are planned (the caller then prefers a full sliced pass);
            the result then has at least ``max_crops`` rows and may not cover every region.

    Returns:
        LongTensor[N, 4]: crop windows x1, y1, x2, y2 (``x2 - x1 == y2 - y1 == crop_size``), on the CPU, inside the
        frame unless the frame is smaller than a crop (then they start at 0 and extend beyond it). Every region is
        covered: a region no larger than a crop lies inside one window, a larger one inside the union of its grid.
    """
    check_boxes(rois, "rois")
    for name, value in (("height", height), ("width", width), ("crop_size", crop_size)):
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise ValueError(f"{name}: expected a positive int, got {value!r}")
    k = rois.shape[0]
    if scores is not None and (not isinstance(scores, Tensor) or scores.shape != (k,)):
        what = tuple(scores.shape) if isinstance(scores, Tensor) else type(scores).__name__
        raise ValueError(f"scores: expected a Tensor[{k}] (one per ROI), got {what}")
    c = crop_size
    if k == 0:
        return torch.zeros(0, 4, dtype=torch.int64)
    r = rois.detach().to("cpu", torch.float64)
    ib = torch.cat([r[:, :2].floor(), r[:, 2:].ceil()], 1).to(torch.int64)
    lo = ib[:, :2].clamp(min=0)
    hi = torch.stack([ib[:, 2].clamp(max=width), ib[:, 3].clamp(max=height)], 1)
    hi = torch.maximum(hi, lo)
    size_xy = hi - lo
    large = (size_xy > c).any(1)
    windows: List[Tensor] = []
    n_win = 0
    for i in large.nonzero().flatten().tolist():  # few large regions: a tile grid over each
        (x1, y1), (w, h) = lo[i].tolist(), size_xy[i].tolist()
        grid = tile_grid(max(h, 1), max(w, 1), c, overlap)
        sx = grid[:, 0] + x1 if w > c else _fit_start(lo[i, 0], size_xy[i, 0], c, width).expand(grid.shape[0])
        sy = grid[:, 1] + y1 if h > c else _fit_start(lo[i, 1], size_xy[i, 1], c, height).expand(grid.shape[0])
        windows.append(torch.stack([sx, sy, sx + c, sy + c], 1))
        n_win += grid.shape[0]
        if max_crops is not None and n_win >= max_crops:
            return torch.cat(windows)
    small = (~large).nonzero().flatten()
    assigned = torch.zeros(k, dtype=torch.bool)
    assigned[large] = True
    if windows:
        assigned |= _covered(lo, hi, torch.cat(windows))
    order = small if scores is None else small[torch.sort(scores.detach().cpu()[small], descending=True,
                                                            stable=True)[1]]
    centre2 = lo + hi  # twice the centre, in integers
    for seed in order.tolist():  # one iteration per crop; each is vectorised over the regions
        if assigned[seed]:
            continue
        cand = (~assigned).nonzero().flatten()
        dist = (centre2[cand] - centre2[seed]).pow(2).sum(1)
        dist[cand == seed] = -1  # the seed first, even when another region shares its centre
        cand = cand[torch.sort(dist, stable=True)[1]]
        u_lo = torch.cummin(lo[cand], 0).values
        u_hi = torch.cummax(hi[cand], 0).values
        n_fit = int(((u_hi - u_lo) <= c).all(1).sum())  # unions only grow: the fitting ones are a prefix
        ulo, uhi = u_lo[n_fit - 1], u_hi[n_fit - 1]
        sx = _fit_start(ulo[0], uhi[0] - ulo[0], c, width)
        sy = _fit_start(ulo[1], uhi[1] - ulo[1], c, height)
        win = torch.stack([sx, sy, sx + c, sy + c])[None]
        windows.append(win)
        assigned[cand[:n_fit]] = True
        assigned |= _covered(lo, hi, win)
        n_win += 1
        if max_crops is not None and n_win >= max_crops:
            break
    return torch.cat(windows)


def _covered(lo: Tensor, hi: Tensor, windows: Tensor) -> Tensor:
    """BoolTensor[K]: region ``[lo, hi)`` lies inside at least one window (integer tensors)."""
    inside = ((lo[:, None, :] >= windows[None, :, :2]) & (hi[:, None, :] <= windows[None, :, 2:])).all(2)
    return inside.any(1)


# ---------------------------------------------------------------------------------------------------------------
# The module
# ---------------------------------------------------------------------------------------------------------------


def _check_number(name: str, value: Any, low: float, allow_none: bool = False) -> Optional[float]:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < low:
        extra = "None or " if allow_none else ""
        raise ValueError(f"{name}: expected {extra}a finite number >= {low}, got {value!r}")
    return float(value)


class TwoStageDetector(nn.Module):
    """ROI proposals -> DSS-scaled, detector-sized crops around them -> detector -> boxes in the original image.

    Args:
        proposer: first stage, see the module docstring (e.g. :class:`maritime_sod.vae.RoiProposer`).
        detector: a torchvision-style detector, or a :class:`SlicedDetector` (its model, tile size, batch size,
            merge settings, class-agnosticism and score threshold are then the defaults of the arguments below,
            and it serves the full sliced pass).
        policy: a :class:`~maritime_sod.tiling.scaling.ScalePolicy` or policy name; ``None``: ``dss_policy("dss_v2")``.
        camera: a :class:`~maritime_sod.tiling.camera.Camera` or preset name for every image; ``None``: per image
            from ``cameras``, else the meta's ``camera``, else guessed from the image size and meta ``source``.
        crop_size: crop side in scaled pixels; ``None``: the SlicedDetector's (int) tile size, else 640.
        context_px: margin added around every ROI, in scaled pixels (>= 0).
        min_roi_score: drop ROIs scoring below this (``None``: keep all).
        no_roi: ``"none"`` (an image without ROIs gets no detections) or ``"sliced"`` (the full DSS-sliced pass).
        merge, match_metric, match_threshold: how predictions of overlapping crops are merged
            (:func:`~maritime_sod.tiling.merge.merge_predictions`); ``None``: the SlicedDetector's, else
            ``"greedy_nmm"``, ``"ios"``, 0.5.
        batch_size: crops per detector call; ``None``: the SlicedDetector's, else 8.
        crop_overlap: overlap of the crops tiling an ROI larger than a crop (and of the full sliced pass of a raw
            model).
        extract: ``"auto"``, ``"resize"`` or ``"roi_align"`` (module docstring, step 5).
        cap_crops: give an image the full sliced pass when its ROIs need at least as many crops.
        proposer_input: ``"original"`` (the proposer sees the input images; the interface's contract) or
            ``"scaled"`` (it sees the DSS-scaled frames and returns boxes in their pixels: a cheaper first stage for
            a size-dependent proposer such as Otsu; the resize is then counted in ``proposer_s``).
        direct_max_tiles: an image whose full sliced pass has at most this many tiles skips the proposer and gets
            that pass (default 1: a frame the DSS policy scales to one tile, e.g. a 4K frame below 30 m, cannot
            get cheaper than one detector input); 0: every image goes through the proposer.
        size_prior: as in AltitudeAwareDetector ("default": `SizePrior()` whenever the altitude and camera are
            known; None: off).

    ``forward(images, altitudes=None, cameras=None, metas=None) -> list[dict(boxes Tensor[K, 4], scores Tensor[K],
    labels LongTensor[K])]``, boxes in original pixels on the detector's device. ``images``: a list of
    Tensor[3, H, W] or a Tensor[B, 3, H, W] (anything :func:`~maritime_sod.models.prepare_images` accepts);
    `altitudes`: metres or `None` per image (else read from `metas[i]` by `maritime_sod.meta`); `cameras`: a Camera, preset
    name or ``None`` per image; ``metas``: dataset meta dicts.

    After each call ``last_stats`` holds: ``images``, ``rois`` (proposals kept), ``regions`` (after growth and
    merging), ``crops`` (crops sent to the detector), ``sliced_images`` and ``sliced_tiles`` (full passes),
    ``direct_images`` (full passes without proposals, see ``direct_max_tiles``),
    ``pixel_share`` (pixels sent to the detector / pixels of the DSS-scaled frames), ``proposer_s`` (first stage),
    ``detector_s`` (everything after it: planning, extraction, detector, merging) and ``model_s`` (detector calls
    only), in seconds (CUDA synchronised).
    """

    def __init__(
        self,
        proposer: Any,
        detector: nn.Module,
        policy: Any = None,
        camera: Any = None,
        crop_size: Optional[int] = None,
        context_px: float = 32,
        min_roi_score: Optional[float] = None,
        no_roi: str = "none",
        merge: Optional[str] = None,
        match_metric: Optional[str] = None,
        match_threshold: Optional[float] = None,
        batch_size: Optional[int] = None,
        crop_overlap: Union[float, int] = 0.2,
        extract: str = "auto",
        cap_crops: bool = True,
        proposer_input: str = "original",
        direct_max_tiles: int = 1,
        size_prior: Any = "default",
    ) -> None:
        super().__init__()
        if not callable(proposer):
            raise ValueError(f"proposer: expected a callable images -> list of dict(boxes, scores), "
                             f"got {type(proposer).__name__}")
        if not isinstance(detector, nn.Module):
            raise ValueError(f"detector: expected a torch.nn.Module (a detector or a SlicedDetector), "
                             f"got {type(detector).__name__}")
        base = detector if isinstance(detector, SlicedDetector) else None
        if crop_size is None:
            crop_size = base.tile_size if base is not None and isinstance(base.tile_size, int) else 640
        if isinstance(crop_size, bool) or not isinstance(crop_size, int) or crop_size <= 0:
            raise ValueError(f"crop_size: expected a positive int, got {crop_size!r}")
        _check_number("context_px", context_px, 0.0)
        _check_number("min_roi_score", min_roi_score, float("-inf"), allow_none=True)
        if no_roi not in _NO_ROI:
            raise ValueError(f"no_roi: expected one of {list(_NO_ROI)}, got {no_roi!r}")
        if isinstance(direct_max_tiles, bool) or not isinstance(direct_max_tiles, int) or direct_max_tiles < 0:
            raise ValueError(f"direct_max_tiles: expected an int >= 0, got {direct_max_tiles!r}")
        if proposer_input not in _PROPOSER_INPUT:
            raise ValueError(f"proposer_input: expected one of {list(_PROPOSER_INPUT)}, got {proposer_input!r}")
        if extract not in _EXTRACT:
            raise ValueError(f"extract: expected one of {list(_EXTRACT)}, got {extract!r}")
        if merge is not None and merge not in MERGE_METHODS:
            raise ValueError(f"merge: expected one of {list(MERGE_METHODS)}, got {merge!r}")
        if isinstance(crop_overlap, float) and not 0.0 <= crop_overlap < 1.0:
            raise ValueError(f"crop_overlap: expected a float in [0, 1) or int pixels, got {crop_overlap!r}")

        def pick(value, attr, default):
            return value if value is not None else (getattr(base, attr) if base is not None else default)

        # The SlicedDetector validates merge, match_metric, match_threshold and batch_size.
        self.sliced = SlicedDetector(
            detector.model if base is not None else detector,
            tile_size=base.tile_size if base is not None else crop_size,
            overlap=base.overlap if base is not None else crop_overlap,
            batch_size=pick(batch_size, "batch_size", 8),
            merge=pick(merge, "merge", "greedy_nmm"),
            match_metric=pick(match_metric, "match_metric", "ios"),
            match_threshold=pick(match_threshold, "match_threshold", 0.5),
            class_agnostic=base.class_agnostic if base is not None else False,
            full_image_pass=base.full_image_pass if base is not None else False,
            score_threshold=base.score_threshold if base is not None else None,
        )
        # Policy / camera validation and per-image target sizes are AltitudeAwareDetector's (it only plans here).
        self._scaler = AltitudeAwareDetector(nn.Identity(), policy=policy, camera=camera, size_prior=size_prior)
        self.size_prior = self._scaler.size_prior
        self.proposer = proposer
        self.crop_size = crop_size
        self.context_px = float(context_px)
        self.min_roi_score = None if min_roi_score is None else float(min_roi_score)
        self.no_roi = no_roi
        self.crop_overlap = crop_overlap
        self.extract = extract
        self.cap_crops = bool(cap_crops)
        self.proposer_input = proposer_input
        self.direct_max_tiles = direct_max_tiles
        self.last_stats: Dict[str, float] = {}

    @property
    def policy(self):
        return self._scaler.policy

    @property
    def camera(self) -> Optional[Camera]:
        return self._scaler.camera

    @property
    def model(self) -> nn.Module:
        """The wrapped torchvision-style detector."""
        return self.sliced.model

    def extra_repr(self) -> str:
        return (f"crop_size={self.crop_size}, context_px={self.context_px}, min_roi_score={self.min_roi_score}, "
                f"no_roi={self.no_roi!r}, crop_overlap={self.crop_overlap}, extract={self.extract!r}, "
                f"cap_crops={self.cap_crops}, proposer_input={self.proposer_input!r}, "
                f"direct_max_tiles={self.direct_max_tiles}")

    def train(self, mode: bool = True) -> "TwoStageDetector":
        """Inference-only wrapper: the detector stays in eval mode, the proposer too when it is a module."""
        super().train(mode)
        self.sliced.model.eval()
        if isinstance(self.proposer, nn.Module):
            self.proposer.eval()
        return self

    @classmethod
    def from_names(cls, proposer: str = "vae", detector: Optional[nn.Module] = None,
                   proposer_options: Optional[Mapping[str, Any]] = None, **kwargs: Any) -> "TwoStageDetector":
        """Build with a named proposer (:data:`PROPOSERS`: ``"vae"`` loads the shipped VAE, ``"otsu"``) and a
        detector (``None``: :func:`maritime_sod.models.load_detector` with the shipped weights). The proposer is
        moved to the detector's device. ``kwargs`` go to the constructor."""
        if not isinstance(proposer, str):
            raise ValueError(f"proposer: expected a name from {sorted(PROPOSERS)}, got {type(proposer).__name__}")
        if detector is None:
            from .checkpoint import load_detector

            detector = load_detector()
        prop = get_proposer(proposer, **dict(proposer_options or {}))
        if isinstance(prop, nn.Module) and isinstance(detector, nn.Module):
            model = detector.model if isinstance(detector, SlicedDetector) else detector
            prop = prop.to(model_device(model))
        return cls(prop, detector, **kwargs)

    # -- helpers ------------------------------------------------------------------------------------------------

    def _geometry(self, imgs: List[Tensor], altitudes, cameras, metas) -> List[Tuple[Any, Any, Any]]:
        """(altitude_m, camera, gimbal_pitch) per image: AltitudeAwareDetector.frame_geometry, with a per-image
        `cameras[i]` taking the place of the meta's camera (unless the module has a fixed camera)."""
        n = len(imgs)
        base = self._scaler.frame_geometry(imgs, altitudes, metas)  # validates altitudes / metas
        if cameras is None:
            return base
        if isinstance(cameras, (str, Camera)) or not isinstance(cameras, Sequence) or len(cameras) != n:
            what = len(cameras) if isinstance(cameras, Sequence) and not isinstance(cameras, str) else cameras
            raise ValueError(f"cameras: expected a list of {n} cameras (Camera, preset name or None), got {what!r}")
        out = []
        for i, ((alt, cam0, pitch), cam) in enumerate(zip(base, cameras)):
            if cam is None or self.camera is not None:
                out.append((alt, cam0, pitch))
                continue
            if isinstance(cam, str):
                cam = get_camera(cam)
            elif not isinstance(cam, Camera):
                raise ValueError(f"cameras[{i}]: expected a Camera, a preset name or None, got {type(cam).__name__}")
            out.append((alt, cam, pitch))
        return out

    def _target_sizes(self, imgs: List[Tensor], altitudes, cameras, metas) -> List[Tuple[int, int]]:
        return [tuple(int(v) for v in self.policy.target_size(int(img.shape[-2]), int(img.shape[-1]),
                                                              altitude_m=alt, camera=cam))
                for img, (alt, cam, _) in zip(imgs, self._geometry(imgs, altitudes, cameras, metas))]

    def _proposals(self, imgs: List[Tensor]) -> List[Tuple[Tensor, Tensor]]:
        """Proposer call -> validated (boxes Tensor[K, 4], scores Tensor[K]) per image, on the CPU (for planning)."""
        out = self.proposer(imgs)
        if not isinstance(out, (list, tuple)) or len(out) != len(imgs):
            what = f"{len(out)} items" if isinstance(out, (list, tuple)) else type(out).__name__
            raise ValueError(f"proposer: expected a list of {len(imgs)} dicts (one per image), got {what}")
        props = []
        for i, p in enumerate(out):
            if not isinstance(p, Mapping) or "boxes" not in p or "scores" not in p:
                raise ValueError(f"proposer: expected dict(boxes, scores) for image {i}, got {type(p).__name__}")
            boxes = torch.as_tensor(p["boxes"]).to(device="cpu", dtype=torch.float32).reshape(-1, 4)
            scores = torch.as_tensor(p["scores"]).to(device="cpu", dtype=torch.float32).reshape(-1)
            if scores.shape[0] != boxes.shape[0]:
                raise ValueError(f"proposer: expected one score per box for image {i}, got {boxes.shape[0]} boxes "
                                 f"and {scores.shape[0]} scores")
            if self.min_roi_score is not None:
                keep = scores >= self.min_roi_score
                boxes, scores = boxes[keep], scores[keep]
            props.append((check_boxes(boxes, f"proposer boxes of image {i}"), scores))
        return props

    def _regions(self, boxes: Tensor, scores: Tensor, scale: Optional[Tensor], nh: int, nw: int
                 ) -> Tuple[Tensor, Tensor]:
        """ROIs (original pixels; scaled-frame pixels when ``scale`` is None) -> grown, clipped, merged regions in
        the scaled frame."""
        r = boxes if scale is None else scale_boxes(boxes, scale.cpu())
        m = self.context_px
        r = clip_boxes(r + r.new_tensor([-m, -m, m, m]), nh, nw)
        return merge_rois(r, scores)

    def _full_pass_tiles(self, nh: int, nw: int) -> int:
        """Tiles of the full sliced pass of an ``nh x nw`` scaled frame."""
        return count_tiles(nh, nw, self.sliced.tile_size, self.sliced.overlap)

    def _use_roi_align(self, device: torch.device) -> bool:
        return self.extract == "roi_align" or (self.extract == "auto" and device.type == "cuda")

    def _gather(self, img: Tensor, scaled: Optional[Tensor], size: Tuple[int, int], scale: Tensor,
                windows: Tensor, out: Tensor) -> None:
        """Write the crops ``windows`` (LongTensor[n, 4] on the CPU, scaled-frame pixels) of one image into
        ``out`` (Tensor[n, C, c, c])."""
        c = self.crop_size
        if scaled is None:  # crop-then-resize from the original frame
            from torchvision.ops import roi_align

            rois = unscale_boxes(windows.to(img.device, torch.float32), scale)
            rois = torch.cat([rois.new_zeros(rois.shape[0], 1), rois], 1)
            out.copy_(roi_align(img[None].float(), rois, (c, c), spatial_scale=1.0, sampling_ratio=-1,
                                aligned=True))
            return
        source = _padded(scaled, c, c, 0.0)
        sh, sw = source.stride()[1:]
        lin = (windows[:, 1] * sh + windows[:, 0] * sw).to(img.device)
        torch.index_select(_window_view(source, c, c), 0, lin, out=out)

    # -- forward ------------------------------------------------------------------------------------------------

    @torch.inference_mode()
    def forward(self, images: ImagesLike, altitudes: Optional[Sequence[Optional[float]]] = None,
                cameras: Optional[Sequence[Any]] = None,
                metas: Optional[Sequence[Optional[Mapping[str, Any]]]] = None) -> List[Dict[str, Tensor]]:
        device = model_device(self.sliced.model)
        sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
        imgs = images_for_resize(images, device)  # uint8 on CPU stays uint8 until resized (cheaper)
        floats: Dict[int, Tensor] = {}

        def full_res(i: int) -> Tensor:
            """The original frame as float (converted once, only when a step needs it)."""
            if i not in floats:
                floats[i] = imgs[i] if imgs[i].is_floating_point() else to_float_image(imgs[i])
            return floats[i]

        geometry = self._geometry(imgs, altitudes, cameras, metas)
        sizes = [tuple(int(v) for v in self.policy.target_size(int(im.shape[-2]), int(im.shape[-1]), altitude_m=alt,
                                                               camera=cam))
                 for im, (alt, cam, _) in zip(imgs, geometry)]
        c = self.crop_size
        roi_align_mode = self._use_roi_align(device)
        scales = [torch.tensor([nh / im.shape[-2], nw / im.shape[-1]], dtype=torch.float32, device=device)
                  for im, (nh, nw) in zip(imgs, sizes)]

        def rescaled(i: int) -> Tensor:
            # uint8 -> float; float: the antialiased resize's rounding overshoot is clamped
            return to_float_image(resize_image(imgs[i], sizes[i])[0])

        # Images whose full pass is at most ``direct_max_tiles`` tiles skip the first stage: no crop plan can be
        # cheaper than that pass.
        direct = [i for i, (nh, nw) in enumerate(sizes) if self._full_pass_tiles(nh, nw) <= self.direct_max_tiles]
        staged = [i for i in range(len(imgs)) if i not in direct]
        sync()
        t0 = time.perf_counter()
        scaled: List[Optional[Tensor]] = [None] * len(imgs)
        if self.proposer_input == "scaled":
            for i in staged:
                scaled[i] = rescaled(i)
        props = dict(zip(staged, self._proposals([scaled[i] if self.proposer_input == "scaled" else full_res(i)
                                                  for i in staged]))) if staged else {}
        sync()
        t1 = time.perf_counter()

        # Plan: crop windows per image (host, few boxes), or a full sliced pass.
        plans: List[Optional[Tensor]] = [None] * len(imgs)
        n_rois = n_regions = 0
        full: List[int] = list(direct)
        for i in staged:
            (nh, nw), (boxes, scores) = sizes[i], props[i]
            n_rois += int(boxes.shape[0])
            regions, rscores = self._regions(boxes, scores, None if self.proposer_input == "scaled" else scales[i],
                                             nh, nw)
            n_regions += int(regions.shape[0])
            cap = self._full_pass_tiles(nh, nw) if self.cap_crops else None
            windows = plan_crops(regions, nh, nw, c, rscores, self.crop_overlap, max_crops=cap)
            if windows.shape[0] == 0:
                if self.no_roi == "sliced":
                    full.append(i)
            elif cap is not None and windows.shape[0] >= cap:
                full.append(i)
            else:
                plans[i] = windows
        full.sort()

        # Scaled frames, when extracting from them (resize mode, full passes, unscaled frames).
        for i, (img, (nh, nw)) in enumerate(zip(imgs, sizes)):
            need = i in full or (plans[i] is not None and (not roi_align_mode or (nh, nw) == tuple(img.shape[-2:])))
            if need and scaled[i] is None:
                scaled[i] = rescaled(i)

        # Second stage on the crops of all images, batched across images.
        crop_img = [i for i, p in enumerate(plans) if p is not None for _ in range(p.shape[0])]
        all_windows = torch.cat([p for p in plans if p is not None]) if crop_img else torch.zeros(0, 4, dtype=torch.int64)
        parts_b, parts_s, parts_l, parts_i = [], [], [], []
        model_s = 0.0
        bs = self.sliced.batch_size
        channels = imgs[0].shape[0]
        for g0 in range(0, len(crop_img), bs):
            g1 = min(g0 + bs, len(crop_img))
            batch = torch.empty((g1 - g0, channels, c, c), dtype=torch.float32, device=device)
            k = g0
            while k < g1:  # one gather per image segment of the batch
                i = crop_img[k]
                e = k
                while e < g1 and crop_img[e] == i:
                    e += 1
                self._gather(full_res(i) if scaled[i] is None else imgs[i], scaled[i], sizes[i], scales[i],
                             all_windows[k:e], batch[k - g0:e - g0])
                k = e
            sync()
            tm = time.perf_counter()
            boxes, scores, labels, idx = self.sliced._run_model(list(batch.unbind(0)))
            sync()
            model_s += time.perf_counter() - tm
            win = all_windows[g0:g1].to(device)[idx]
            boxes = _clip_to_windows(boxes + win[:, :2].to(boxes.dtype).repeat(1, 2), win)
            parts_b.append(boxes)
            parts_s.append(scores)
            parts_l.append(labels)
            parts_i.append(torch.tensor(crop_img[g0:g1], device=device, dtype=torch.int64)[idx])

        results: List[Dict[str, Tensor]] = []
        if parts_b:
            boxes, scores, labels, index = (torch.cat(parts_b), torch.cat(parts_s), torch.cat(parts_l),
                                            torch.cat(parts_i))
        else:
            boxes = torch.zeros(0, 4, device=device)
            scores = torch.zeros(0, device=device)
            labels = torch.zeros(0, dtype=torch.int64, device=device)
            index = torch.zeros(0, dtype=torch.int64, device=device)
        if self.sliced.score_threshold is not None:
            keep = scores >= self.sliced.score_threshold
            boxes, scores, labels, index = boxes[keep], scores[keep], labels[keep], index[keep]

        sliced_out: Dict[int, Dict[str, Tensor]] = {}
        if full:
            sync()
            tm = time.perf_counter()
            outs = self.sliced([scaled[i] for i in full])
            sync()
            model_s += time.perf_counter() - tm
            sliced_out = dict(zip(full, outs))

        for i, img in enumerate(imgs):
            h, w = int(img.shape[-2]), int(img.shape[-1])
            nh, nw = sizes[i]
            if i in sliced_out:
                res = sliced_out[i]
                b = clip_boxes(unscale_boxes(res["boxes"], scales[i]), h, w)
                results.append({"boxes": b, "scores": res["scores"], "labels": res["labels"]})
                continue
            m = index == i
            b = clip_boxes(boxes[m], nh, nw)  # padding beyond a frame smaller than a crop
            b = clip_boxes(unscale_boxes(b, scales[i]), h, w)
            s, l = scores[m], labels[m]
            ok = (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])
            b, s, l = merge_predictions(b[ok], s[ok], l[ok], method=self.sliced.merge,
                                        metric=self.sliced.match_metric, threshold=self.sliced.match_threshold,
                                        class_agnostic=self.sliced.class_agnostic)
            results.append({"boxes": b, "scores": s, "labels": l})
        if self.size_prior is not None:
            for i, (img, (alt, cam, pitch)) in enumerate(zip(imgs, geometry)):
                if alt is not None and cam is not None:
                    gsd = frame_box_gsd(results[i]["boxes"], int(img.shape[-2]), int(img.shape[-1]), cam, alt, pitch)
                    results[i] = self.size_prior.apply(results[i], gsd)
        sync()
        t2 = time.perf_counter()

        sliced_tiles = sum(self._full_pass_tiles(*sizes[i]) for i in full)
        th, tw = (self.sliced.tile_size,) * 2 if isinstance(self.sliced.tile_size, int) else self.sliced.tile_size
        scaled_px = sum(nh * nw for nh, nw in sizes)
        self.last_stats = {
            "images": len(imgs),
            "rois": n_rois,
            "regions": n_regions,
            "crops": len(crop_img),
            "sliced_images": len(full),
            "direct_images": len(direct),
            "sliced_tiles": sliced_tiles,
            "pixel_share": (len(crop_img) * c * c + sliced_tiles * th * tw) / scaled_px,
            "proposer_s": t1 - t0,
            "detector_s": t2 - t1,
            "model_s": model_s,
        }
        return results
