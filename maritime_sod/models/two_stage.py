"""Two-stage detection (thesis Figures 3.9b and 3.16): ROI proposals -> altitude-scaled crops -> detector.

Instead of tiling the whole (DSS-scaled) frame, a cheap first stage proposes regions of interest and the
detector only sees detector-sized crops around them. `TwoStageDetector.forward` composes the inference core
(`maritime_sod.models.core`) and the crop planner (`maritime_sod.tiling.crops`):

1. **Scale**: the frame geometry and the DSS policy give each image's scaled size for its altitude and camera
   (the thesis: "choose the patch size from the altitude-aware scaling, the target size and the camera"); a
   `crop_size` crop of the scaled frame is what the detector was trained on.
2. **Proposals**: `proposer(images)` (`maritime_sod.proposers`) gives ROI boxes in original pixels.
3. **Plan**: ROIs grown by `context_px`, merged, covered by crop windows (`roi_regions`, `plan_crops`).
4. **Detect**: the crops of all images in batches of `batch_size` (`iter_window_batches`): gathered from the
   scaled frame (`extract="resize"`: the exact pixels of the DSS-sliced pass) or cut from the original with
   `crop_and_resize` (`"roi_align"`; `"auto"`: on CUDA); boxes shifted back and clipped (`detect_windows`).
5. **Merge**: boxes mapped to original pixels and merged per image as tiles are (`merge_per_image`); the size
   prior; the zoom verification (`maritime_sod.models.verify`), as in `AltitudeAwareDetector`.

An image without ROIs gets no detections (`no_roi="none"`) or the full DSS-sliced pass (`no_roi="sliced"`). Only
the `max_rois` best-scored ROIs of an image are kept (default 32; ties keep the proposer's order; the others are
counted in `last_stats["rois_dropped"]`). An image whose
planned crops would cost at least as many detector-input pixels (`crops * crop_size^2`) as its full DSS-sliced
pass (`tiles * tile_h * tile_w`) gets the full pass instead (`cap_crops=True`, counted in
`last_stats["fallback_images"]`): by construction the two-stage pipeline never sends the detector more pixels
than the DSS-sliced one. An image the DSS policy scales to
a single tile (`direct_max_tiles=1`, e.g. a 4K frame below 30 m) skips the proposer and gets that tile.
"""
from __future__ import annotations

from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor, nn

from ..meta import frame_geometry
from ..proposers import PROPOSERS, check_proposals, get_proposer, register_proposer
from ..tiling.boxes import clip_to_windows
from ..tiling.crops import crop_and_resize, merge_rois, plan_crops, roi_regions
from ..tiling.grid import gather_windows
from ..tiling.scaling import target_sizes
from ..validation import check_choice, check_int, check_number, check_positive_int
from .core import (Detections, ImagesLike, LazyFrames, StageTimer, apply_size_prior, detect_windows, image_sizes,
                   images_for_resize, iter_window_batches, merge_per_image, model_device, resolve_camera_arg,
                   resolve_policy, resolve_size_prior, size_scale, unscale_results, windows_per_call)
from .rescore import resolve_rescorer
from .verify import first_look_scales, resolve_verifier
from .sliced import SlicedDetector

__all__ = ["TwoStageDetector", "merge_rois", "plan_crops", "PROPOSERS", "get_proposer", "register_proposer"]


class TwoStageDetector(nn.Module):
    """ROI proposals -> DSS-scaled, detector-sized crops around them -> detector -> boxes in the original image.

    Args:
        proposer: first stage (`maritime_sod.proposers.Proposer`, e.g. `maritime_sod.vae.RoiProposer`).
        detector: a torchvision-style detector, or a `SlicedDetector` (its model, tile size, batch size, merge
            settings, class-agnosticism, score threshold and `validate` are then the defaults of the arguments
            below, and it serves the full sliced pass).
        policy: a ScalePolicy or policy name; None: `dss_policy("dss_v2")`.
        camera: a Camera or preset name for every image; None: per image from `cameras`, else the meta's
            `camera`, else guessed from the image size and meta `source`.
        crop_size: crop side in scaled pixels (default 320, the detector's training crop size: on validation
            frames 320 px crops with `max_rois=32` took 0.73x the time of 640 px crops with 64 ROIs, at a higher
            AP50; `python -m benchmarks.two_stage_settings`).
        context_px: margin added around every ROI, in scaled pixels (>= 0).
        min_roi_score: drop ROIs scoring below this (None: keep all).
        no_roi: "none" (an image without ROIs gets no detections) or "sliced" (the full DSS-sliced pass).
        merge, match_metric, match_threshold: how predictions of overlapping crops are merged
            (`maritime_sod.tiling.merge.merge_predictions`); None: the SlicedDetector's, else "greedy_nmm",
            "ios", 0.5.
        batch_size: crops per detector call; None: the SlicedDetector's (whose own None, the default, leaves it to
            `maritime_sod.models.core.windows_per_call`: two 640 px crops per call on a CPU, 8 on a GPU).
        crop_overlap: overlap of the crops tiling an ROI larger than a crop (and of the full sliced pass of a raw
            model).
        extract: "auto", "resize" or "roi_align" (module docstring, step 4).
        cap_crops: give an image the full sliced pass when its crops would cost at least as many detector-input
            pixels as that pass (module docstring).
        max_rois: keep only this many ROIs per image, the best-scored (default 32; None: all); the ROIs left
            out are counted in `last_stats["rois_dropped"]`.
        altitude_proposals: call the proposer as `proposer(images, altitudes=..., cameras=...)` with each staged
            image's altitude and camera (None where unknown), e.g. for the altitude-aware scaling of
            `maritime_sod.vae.RoiProposer` (thesis sections 3.5.2 and 5.2); False (default): `proposer(images)`.
        proposer_input: "original" (the proposer sees the input images, as float, or as uint8 where the input is
            uint8 on a CPU and the proposer `accepts_uint8`; the interface's contract) or "scaled"
            (it sees the DSS-scaled frames and returns boxes in their pixels: a cheaper first stage for a
            size-dependent proposer such as Otsu; the resize is then counted in `proposer_s`).
        direct_max_tiles: an image whose full sliced pass has at most this many tiles skips the proposer and gets
            that pass (default 1); 0: every image goes through the proposer.
        size_prior: as in AltitudeAwareDetector ("default": `SizePrior()` whenever the altitude and camera are
            known; None: off).
        verifier: as in AltitudeAwareDetector ("default": `ZoomVerifier()`, the second look at each frame's best
            boxes at the original resolution, after the size prior; None: off).
        rescorer: as in AltitudeAwareDetector (the candidate classifier, after the verifier; None, the default: off).

    `forward(images, altitudes=None, cameras=None, metas=None) -> list[dict(boxes Tensor[K, 4], scores Tensor[K],
    labels LongTensor[K])]`, boxes in original pixels on the detector's device. `images`: a list of
    Tensor[3, H, W] or a Tensor[B, 3, H, W] (anything `maritime_sod.models.prepare_images` accepts);
    `altitudes`: metres or None per image (else read from `metas[i]` by `maritime_sod.meta`); `cameras`: a
    Camera, preset name or None per image; `metas`: dataset meta dicts.

    Your own proposer: any callable `images -> list of dict(boxes Tensor[K, 4], scores Tensor[K])` (boxes in the
    pixels of the images it is given: the originals, or the DSS-scaled frames with `proposer_input="scaled"`), e.g.

        def bright_spots(images):  # list of Tensor[3, H, W], float in [0, 1]
            out = []
            for im in images:
                ys, xs = (im.mean(0) > 0.9).nonzero(as_tuple=True)
                boxes = (torch.stack([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])[None].float()
                         if len(xs) else torch.zeros(0, 4))
                out.append({"boxes": boxes, "scores": torch.ones(len(boxes))})
            return out

        det = TwoStageDetector(bright_spots, SlicedDetector(load_detector()), no_roi="sliced")
        results = det(images, altitudes=[60.0] * len(images))

    To pick it by name (`from_names`, `maritime-sod detect --two-stage --proposer NAME`), register a factory with
    `maritime_sod.proposers.register_proposer(NAME, factory)`. With `altitude_proposals=True` it is called as
    `proposer(images, altitudes=..., cameras=...)`.

    After each call `last_stats` holds: `images`, `rois` (proposals kept), `regions` (after growth and merging),
    `crops` (crops sent to the detector), `sliced_images` and `sliced_tiles` (full passes), `direct_images` (full
    passes without proposals, see `direct_max_tiles`), `fallback_images` (images whose crops would have cost at
    least their full pass, see `cap_crops`), `detector_pixel_ratio` (pixels sent to the detector / pixels of the
    DSS-scaled frames; above 1 the detector saw more pixels than the frames have, e.g. overlapping crops or
    tiles), `pixel_share` (deprecated alias of `detector_pixel_ratio`, to be removed in the next release),
    `proposer_s` (first stage), `detector_s` (everything after it: planning, extraction,
    detector, merging) and `model_s` (detector calls only), in seconds (CUDA synchronised).
    """

    def __init__(self, proposer: Any, detector: nn.Module, policy: Any = None, camera: Any = None,
                 crop_size: int = 320, context_px: float = 32, min_roi_score: Optional[float] = None,
                 no_roi: str = "none", merge: Optional[str] = None, match_metric: Optional[str] = None,
                 match_threshold: Optional[float] = None, batch_size: Optional[int] = None,
                 crop_overlap: Union[float, int] = 0.2, extract: str = "auto", cap_crops: bool = True,
                 proposer_input: str = "original", direct_max_tiles: int = 1, size_prior: Any = "default",
                 max_rois: Optional[int] = 32, altitude_proposals: bool = False, verifier: Any = "default",
                 rescorer: Any = None) -> None:
        super().__init__()
        if not callable(proposer):
            raise ValueError(f"proposer: expected a callable images -> list of dict(boxes, scores), "
                             f"got {type(proposer).__name__}")
        if not isinstance(detector, nn.Module):
            raise ValueError(f"detector: expected a torch.nn.Module (a detector or a SlicedDetector), "
                             f"got {type(detector).__name__}")
        base = detector if isinstance(detector, SlicedDetector) else None
        self.crop_size = check_positive_int("crop_size", crop_size)
        self.context_px = check_number("context_px", context_px, 0.0)
        self.min_roi_score = check_number("min_roi_score", min_roi_score, allow_none=True)
        self.no_roi = check_choice("no_roi", no_roi, ("none", "sliced"))
        self.direct_max_tiles = check_int("direct_max_tiles", direct_max_tiles, minimum=0)
        self.max_rois = None if max_rois is None else check_positive_int("max_rois", max_rois)
        self.altitude_proposals = bool(altitude_proposals)
        self.proposer_input = check_choice("proposer_input", proposer_input, ("original", "scaled"))
        self.extract = check_choice("extract", extract, ("auto", "resize", "roi_align"))
        if isinstance(crop_overlap, float) and not 0.0 <= crop_overlap < 1.0:
            raise ValueError(f"crop_overlap: expected a float in [0, 1) or int pixels, got {crop_overlap!r}")

        def pick(value: Any, attr: str, default: Any) -> Any:
            return value if value is not None else (getattr(base, attr) if base is not None else default)

        # The SlicedDetector checks merge, match_metric, match_threshold and batch_size, and serves full passes.
        self.sliced = SlicedDetector(
            base.model if base is not None else detector,
            tile_size=base.tile_size if base is not None else 640,
            overlap=base.overlap if base is not None else crop_overlap,
            batch_size=pick(batch_size, "batch_size", None), merge=pick(merge, "merge", "greedy_nmm"),
            match_metric=pick(match_metric, "match_metric", "ios"),
            match_threshold=pick(match_threshold, "match_threshold", 0.5),
            class_agnostic=pick(None, "class_agnostic", False), full_image_pass=pick(None, "full_image_pass", False),
            score_threshold=pick(None, "score_threshold", None), validate=pick(None, "validate", True),
            fragments=pick(None, "fragments", "default"), max_stretch=pick(None, "max_stretch", 0.0),
            max_tile_side=pick(None, "max_tile_side", None))
        self.policy = resolve_policy(policy)
        self.camera = resolve_camera_arg(camera)
        self.size_prior = resolve_size_prior(size_prior)
        self.verifier = resolve_verifier(verifier)
        self.rescorer = resolve_rescorer(rescorer)
        if self.rescorer is not None:
            self.rescorer.to(model_device(self.sliced.model))
        self.proposer = proposer
        self.crop_overlap = crop_overlap
        self.cap_crops = bool(cap_crops)
        self.last_stats: Dict[str, float] = {}

    @property
    def model(self) -> nn.Module:
        """The wrapped torchvision-style detector."""
        return self.sliced.model

    def extra_repr(self) -> str:
        return (f"crop_size={self.crop_size}, context_px={self.context_px}, min_roi_score={self.min_roi_score}, "
                f"no_roi={self.no_roi!r}, crop_overlap={self.crop_overlap}, extract={self.extract!r}, "
                f"cap_crops={self.cap_crops}, proposer_input={self.proposer_input!r}, "
                f"direct_max_tiles={self.direct_max_tiles}, max_rois={self.max_rois}")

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
        """Build with a named proposer (`maritime_sod.proposers.PROPOSERS`: "vae" loads the shipped VAE, "otsu")
        and a detector (None: `maritime_sod.models.load_detector` with the shipped weights). The proposer is
        moved to the detector's device. `kwargs` go to the constructor."""
        if not isinstance(proposer, str):
            raise ValueError(f"proposer: expected a name from {PROPOSERS.names()}, got {type(proposer).__name__}")
        if detector is None:
            from .checkpoint import load_detector

            detector = load_detector()
        prop = get_proposer(proposer, **dict(proposer_options or {}))
        if isinstance(prop, nn.Module):
            model = detector.model if isinstance(detector, SlicedDetector) else detector
            prop = prop.to(model_device(model))
        return cls(prop, detector, **kwargs)

    def frame_geometry(self, images: Sequence[Tensor], altitudes=None, cameras=None, metas=None) -> list:
        """(altitude_m, camera, gimbal_pitch) per image (`maritime_sod.meta.frame_geometry`; a fixed `camera`
        wins over `cameras[i]`, which wins over the meta's)."""
        return frame_geometry(image_sizes(images), altitudes, metas, camera=self.camera, cameras=cameras)

    # -- forward ------------------------------------------------------------------------------------------------

    @torch.inference_mode()
    def forward(self, images: ImagesLike, altitudes: Optional[Sequence[Optional[float]]] = None,
                cameras: Optional[Sequence[Any]] = None,
                metas: Optional[Sequence[Optional[Mapping[str, Any]]]] = None) -> List[Dict[str, Tensor]]:
        device = model_device(self.sliced.model)
        timer = StageTimer(device)
        imgs = images_for_resize(images, device, validate=self.sliced.validate)  # uint8 on CPU: resized first
        sizes = image_sizes(imgs)
        geometry = self.frame_geometry(imgs, altitudes, cameras, metas)
        targets = target_sizes(self.policy, sizes, [g[0] for g in geometry], [g[1] for g in geometry])
        frames = LazyFrames(imgs, targets)
        direct = [i for i, t in enumerate(targets) if self._tiles(t) <= self.direct_max_tiles]
        staged = [i for i in range(len(imgs)) if i not in direct]
        with timer("proposer_s"):
            proposals = self._propose(frames, staged, geometry)
        with timer("detector_s"):
            plans, full, stats = self._plan(proposals, sizes, targets, direct)
            crops = self._detect_crops(frames, plans, sizes, targets, timer)
            results = merge_per_image(crops, sizes, self.sliced.merge_spec, self.sliced.score_threshold,
                                      self.sliced.fragments)
            if full:
                with timer("model_s"):
                    passes = self.sliced.detect([frames.scaled(i) for i in full])
                scales = [size_scale(sizes[i], targets[i], device) for i in full]
                for i, res in zip(full, unscale_results(passes, scales, [sizes[i] for i in full])):
                    results[i] = res
            results = apply_size_prior(results, geometry, sizes, self.size_prior)
            if self.verifier is not None:
                with timer("model_s"):
                    results = self.verifier(self.sliced.model, imgs, results,
                                            first_scales=first_look_scales(sizes, targets))
            if self.rescorer is not None:
                with timer("model_s"):
                    results = self.rescorer(imgs, results)
        sliced_tiles = sum(self._tiles(targets[i]) for i in full)
        n_crops = sum(p.shape[0] for p in plans.values())
        pass_pixels = sum(self._pass_pixels(targets[i]) for i in full)
        ratio = (n_crops * self.crop_size ** 2 + pass_pixels) / sum(h * w for h, w in targets)
        self.last_stats = {
            "images": len(imgs), **stats, "crops": n_crops, "sliced_images": len(full), "direct_images": len(direct),
            "sliced_tiles": sliced_tiles, **timer.totals, "detector_pixel_ratio": ratio,
            "pixel_share": ratio,  # deprecated alias of detector_pixel_ratio (one release)
        }
        return results

    # -- stages -------------------------------------------------------------------------------------------------

    def _tiles(self, size: Tuple[int, int]) -> int:
        """Tiles of the full sliced pass of a scaled frame of `size`."""
        return self.sliced.count_tiles(size[0], size[1])

    def _pass_pixels(self, size: Tuple[int, int]) -> int:
        """Detector-input pixels of the full sliced pass of a scaled frame of `size` (tiles x tile area, the tile
        fitted to the frame as the SlicedDetector cuts it)."""
        th, tw = self.sliced.tile_size_for(size[0], size[1])
        return self._tiles(size) * th * tw

    def _crop_cap(self, size: Tuple[int, int]) -> int:
        """Fewest crops costing at least as many detector-input pixels as the full sliced pass of `size`."""
        full = self._pass_pixels(size)
        return max(1, -(-full // self.crop_size ** 2))

    def _propose(self, frames: LazyFrames, staged: List[int], geometry: list) -> Dict[int, Tuple[Tensor, Tensor]]:
        """Stage 1: checked (boxes, scores) on the CPU per staged image, in the pixels the proposer saw."""
        if not staged:
            return {}
        if self.proposer_input == "scaled":
            inputs = [frames.scaled(i) for i in staged]
        elif getattr(self.proposer, "accepts_uint8", False):  # e.g. RoiProposer: downscales before converting
            inputs = [frames.images[i] for i in staged]
        else:
            inputs = [frames.full(i) for i in staged]
        if self.altitude_proposals:
            out = self.proposer(inputs, altitudes=[geometry[i][0] for i in staged],
                                cameras=[geometry[i][1] for i in staged])
        else:
            out = self.proposer(inputs)
        return dict(zip(staged, check_proposals(out, len(staged), self.min_roi_score)))

    def _plan(self, proposals: Dict[int, Tuple[Tensor, Tensor]], sizes: List[Tuple[int, int]],
              targets: List[Tuple[int, int]], direct: List[int]) -> Tuple[Dict[int, Tensor], List[int], dict]:
        """Crop windows per image (scaled-frame pixels, CPU), the images that get the full pass, and counts."""
        plans: Dict[int, Tensor] = {}
        full = list(direct)
        n_rois = n_regions = n_fallback = n_dropped = 0
        for i, (boxes, scores) in proposals.items():
            nh, nw = targets[i]
            if self.max_rois is not None and boxes.shape[0] > self.max_rois:
                n_dropped += int(boxes.shape[0]) - self.max_rois
                keep = torch.sort(scores, descending=True, stable=True)[1][:self.max_rois]
                boxes, scores = boxes[keep], scores[keep]
            scale = None if self.proposer_input == "scaled" else size_scale(sizes[i], targets[i])
            regions, rscores = roi_regions(boxes, scores, scale, nh, nw, self.context_px)
            n_rois, n_regions = n_rois + int(boxes.shape[0]), n_regions + int(regions.shape[0])
            cap = self._crop_cap(targets[i]) if self.cap_crops else None
            windows = plan_crops(regions, nh, nw, self.crop_size, rscores, self.crop_overlap, max_crops=cap)
            if windows.shape[0] == 0:
                if self.no_roi == "sliced":
                    full.append(i)
            elif cap is not None and windows.shape[0] >= cap:
                full.append(i)
                n_fallback += 1
            else:
                plans[i] = windows
        return plans, sorted(full), {"rois": n_rois, "rois_dropped": n_dropped, "regions": n_regions,
                                   "fallback_images": n_fallback}

    def _detect_crops(self, frames: LazyFrames, plans: Dict[int, Tensor], sizes: List[Tuple[int, int]],
                      targets: List[Tuple[int, int]], timer: StageTimer) -> Detections:
        """Stage 2: the planned crops of all images through the detector, boxes in original pixels."""
        device = model_device(self.sliced.model)
        if not plans:
            return Detections.empty(device)
        roi_align = self.extract == "roi_align" or (self.extract == "auto" and device.type == "cuda")
        scales = {i: size_scale(sizes[i], targets[i], device) for i in plans}

        def extract(i: int, windows: Tensor, out: Tensor) -> None:
            if roi_align and sizes[i] != targets[i]:  # crop-then-resize from the original frame
                crop_and_resize(frames.full(i), windows, scales[i], self.crop_size, out=out)
            else:
                gather_windows(frames.scaled(i), windows, out=out)

        order = sorted(plans)
        windows = torch.cat([plans[i] for i in order])
        owner = [i for i in order for _ in range(plans[i].shape[0])]
        c = self.crop_size
        per_call = windows_per_call(self.sliced.batch_size, (c, c), device, self.sliced.model)
        parts = []
        for pixels, win, index in iter_window_batches(extract, windows, owner, per_call,
                                                      (frames.images[order[0]].shape[0], c, c), device):
            with timer("model_s"):
                parts.append(detect_windows(self.sliced.model, list(pixels.unbind(0)), win, index))
        dets = Detections.cat(parts, device)
        # Scaled-frame pixels -> original: clipped to the scaled frame (padding beyond a frame smaller than a
        # crop), divided by the scale of its image.
        frame = torch.tensor([[0, 0, w, h] for h, w in targets], dtype=dets.boxes.dtype, device=device)
        factors = torch.stack([size_scale(s, t, device) for s, t in zip(sizes, targets)]).flip(1).repeat(1, 2)
        boxes = clip_to_windows(dets.boxes, frame[dets.image]) / factors[dets.image]
        return Detections(boxes, dets.scores, dets.labels, dets.image, dets.window / factors[dets.image])
