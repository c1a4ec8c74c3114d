"""Sliced inference (tiles in batches, merged back) and altitude-aware (DSS) rescaling around it.

Both are thin compositions of the inference core (`maritime_sod.models.core`): `SlicedDetector` = tiles (+ the
full-frame pass) -> model on batches of tiles -> boxes shifted and clipped -> merged per image;
`AltitudeAwareDetector` = frame geometry -> policy size -> resize -> `SlicedDetector.detect` -> boxes mapped back
-> size prior -> zoom verification (`maritime_sod.models.verify`). Both take any model that follows torchvision's detection interface: in eval mode,
`model(list of Tensor[3, h, w] float in [0, 1]) -> list of dict(boxes Tensor[K, 4], scores Tensor[K],
labels LongTensor[K])` with boxes x1, y1, x2, y2 in absolute pixels of each input.
"""
from __future__ import annotations

from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor, nn

from ..data.image import check_validate
from ..meta import FrameGeometry, frame_geometry
from ..tiling.fragments import FragmentFilter, resolve_fragments
from ..tiling.grid import count_tiles, planned_tile_size
from ..tiling.scaling import target_sizes
from ..validation import check_int, check_number
from .core import (Detections, ImagesLike, MergeSpec, apply_size_prior, detect_resized, detect_tiles, image_sizes,
                   images_for_resize, merge_per_image, model_device, prepare_images, rescale, resolve_camera_arg,
                   resolve_policy, resolve_size_prior, unscale_results)
from .rescore import resolve_rescorer
from .verify import first_look_scales, resolve_verifier

__all__ = ["SlicedDetector", "AltitudeAwareDetector", "prepare_images", "images_for_resize", "model_device"]


class SlicedDetector(nn.Module):
    """Slice images into overlapping tiles, detect on batches of tiles, shift back and merge per image.

    Args:
        model: a torchvision-style detector (see module docstring); it is put in eval mode.
        tile_size: tile side in pixels (int or (h, w)); an image smaller than a tile along an axis is passed
            whole along that axis (the model pads its inputs to its stride itself).
        overlap: overlap ratio in [0, 1) (or int pixels), as `maritime_sod.tiling.grid.tile_grid`.
        batch_size: tiles per model call; None (the default): chosen per tile size and device
            (`maritime_sod.models.core.windows_per_call`): the model's fixed batch if it has one (an exported
            runner of a static batch), else on a CPU as many as fit in `CPU_BATCH_PIXELS` (two 640 x 640 tiles,
            one fitted tile larger than that: smaller calls are faster per pixel there), on a GPU 8.
        max_stretch: let tiles grow by up to this share of `tile_size` along an axis where that saves a row or
            column of tiles, the overlap in pixels kept (`maritime_sod.tiling.grid.fit_tile_size`): a
            1152 x 648 frame is then cut into two 648 x 640 tiles instead of 2 x 2 tiles of 640 whose rows
            overlap by 632 px. 0.0 (the default) keeps the fixed grid of the common tools.
        max_tile_side: cut each image into the fewest tiles of at most this many pixels a side instead (an int >=
            the tile side; `maritime_sod.tiling.grid.cover_tile_size`): an image that fits is one model input, no
            pixel of an overlap is computed twice, and a fully convolutional detector sees the same objects away
            from tile edges (faster on a CPU, `maritime_sod.tiling.grid.cover_tile_size`; the overlap's second look
            at objects near the edges is lost, README "Covering tiles"). The model's per-input box
            cap grows with the tile's area (`maritime_sod.models.core.detect_tiles`); peak memory grows with the
            input. None (the default): `max_stretch` decides; the two exclude each other.
        merge: `"greedy_nmm"`, `"nmm"`, `"nms"` or `"none"`
            (`maritime_sod.tiling.merge.merge_predictions`). For COCO AP at low score thresholds use
            `"nms"` with `"iou"`: greedy NMM/IoS unions of low-score boxes swallow the good ones.
        match_metric: `"ios"` or `"iou"` for merging.
        match_threshold: overlap above which two predictions are merged / suppressed.
        class_agnostic: merge across classes.
        full_image_pass: also run the model once on each whole image *resized to the tile size* (longest side
            = the tile's longest side, aspect ratio kept; the common tools' "standard prediction") and merge its
            boxes, mapped back to the image's pixels, with the tiles'. It finds objects larger than a tile that
            the tiles only see in fragments. Images that fit in one tile are skipped (their one tile is the whole
            image already).
        fragments: drop the fragments of larger objects before merging: boxes cut by an edge of their tile that
            lies inside the image and mostly covered by a larger box from another tile or the full-frame pass
            (`maritime_sod.tiling.fragments`). True or "default" (the default): `FragmentFilter()`; a
            `FragmentFilter` for other settings; False / None: off. Objects smaller than the overlap are always
            seen whole in some tile, so they are not affected.
        score_threshold: drop predictions below this score before merging (`None`: keep what the model
            returns).
        validate: check float images for values outside [0, 1] or NaN (`maritime_sod.data.image.to_float_image`):
            True (default) reads `to_float_image`'s deterministic sample (every `ceil(H / SAMPLE_ROWS)`-th row,
            the last row, every `COLUMN_STRIDE`-th value of the first and last columns: about 1.5 % of a 3840 x
            2160 frame, under 1 ms on one CPU core, and one device-to-host read on a GPU), which catches a float frame in 0-255 and NaN / inf areas but not a
            single bad pixel between the sampled rows; "full" reads every value (about 7 ms per 3840 x 2160
            frame on a quiet core); False skips the check for float frames known to be in range (from
            `load_image`, a decoder's uint8 divided by 255, this package's own resizes). uint8 frames never need
            it. `AltitudeAwareDetector` and `TwoStageDetector` check with this setting, once per call.

    `forward(images) -> list[dict(boxes Tensor[K, 4], scores Tensor[K], labels LongTensor[K])]`, boxes in
    original image pixels, on the model's device. `images`: see `prepare_images`. `detect(images)` is the same
    for images that are already float Tensor[3, H, W] on the model's device (no conversion, no checks), and
    `detections(images)` gives the unmerged boxes (`maritime_sod.models.core.Detections`).

    Every tile box is clipped to its tile window (a model returning boxes outside its tile is not trusted) and
    to the image; boxes that become empty are dropped.
    """

    def __init__(
        self,
        model: nn.Module,
        tile_size: Union[int, Tuple[int, int]] = 640,
        overlap: Union[float, int] = 0.2,
        batch_size: Optional[int] = None,
        merge: str = "greedy_nmm",
        match_metric: str = "ios",
        match_threshold: float = 0.5,
        class_agnostic: bool = False,
        full_image_pass: bool = False,
        score_threshold: Optional[float] = None,
        validate: Union[bool, str] = True,
        fragments: Union[bool, str, FragmentFilter, None] = "default",
        max_stretch: float = 0.0,
        max_tile_side: Optional[int] = None,
    ) -> None:
        super().__init__()
        if not isinstance(model, nn.Module):
            raise ValueError(f"model: expected a torch.nn.Module, got {type(model).__name__}")
        check_int("batch_size", batch_size, minimum=1, allow_none=True)
        self.merge_spec = MergeSpec(merge, match_metric, match_threshold, class_agnostic)  # checks the three
        check_number("score_threshold", score_threshold, 0.0, 1.0, allow_none=True, what="None or a float in [0, 1]")
        if isinstance(overlap, float) and not 0.0 <= overlap < 1.0:
            raise ValueError(f"overlap: expected a float in [0, 1), got {overlap!r}")
        self.model = model.eval()
        self.tile_size = tile_size
        self.overlap = overlap
        self.batch_size = batch_size
        self.full_image_pass = bool(full_image_pass)
        self.score_threshold = None if score_threshold is None else float(score_threshold)
        self.validate = check_validate(validate)  # True, False or "full"
        self.fragments = resolve_fragments(fragments)
        planned_tile_size(1, 1, tile_size, overlap, max_stretch, max_tile_side)  # checks all four, naming the bad one
        self.max_stretch = float(max_stretch)
        self.max_tile_side = None if max_tile_side is None else int(max_tile_side)

    # The merge settings live in `merge_spec` (a frozen MergeSpec, checked); these read and replace them.
    merge = property(lambda self: self.merge_spec.merge,
                     lambda self, v: self._set_merge(merge=v), doc="Merge method name.")
    match_metric = property(lambda self: self.merge_spec.match_metric,
                            lambda self, v: self._set_merge(match_metric=v), doc="Match metric of merging.")
    match_threshold = property(lambda self: self.merge_spec.match_threshold,
                               lambda self, v: self._set_merge(match_threshold=v), doc="Merge threshold.")
    class_agnostic = property(lambda self: self.merge_spec.class_agnostic,
                              lambda self, v: self._set_merge(class_agnostic=v), doc="Merge across classes.")

    def _set_merge(self, **change: Any) -> None:
        from dataclasses import replace

        self.merge_spec = replace(self.merge_spec, **change)

    def extra_repr(self) -> str:
        return (f"tile_size={self.tile_size}, overlap={self.overlap}, batch_size={self.batch_size}, "
                f"merge={self.merge!r}, match_metric={self.match_metric!r}, match_threshold={self.match_threshold}, "
                f"class_agnostic={self.class_agnostic}, full_image_pass={self.full_image_pass}, "
                f"score_threshold={self.score_threshold}, fragments={self.fragments}, max_stretch={self.max_stretch}, "
                f"max_tile_side={self.max_tile_side}")

    def tile_size_for(self, height: int, width: int) -> Tuple[int, int]:
        """`(tile_h, tile_w)` an `height` x `width` image is cut with (fixed, fitted or covering tiles)."""
        return planned_tile_size(height, width, self.tile_size, self.overlap, self.max_stretch, self.max_tile_side)

    def count_tiles(self, height: int, width: int) -> int:
        """Model inputs of the tiles of an `height` x `width` image (the full-frame pass not counted)."""
        return count_tiles(height, width, self.tile_size, self.overlap, self.max_stretch, self.max_tile_side)

    def train(self, mode: bool = True) -> "SlicedDetector":
        """Inference-only wrapper: the wrapped model always stays in eval mode."""
        super().train(mode)
        self.model.eval()
        return self

    @torch.inference_mode()
    def forward(self, images: ImagesLike) -> List[Dict[str, Tensor]]:
        return self.detect(prepare_images(images, model_device(self.model), validate=self.validate))

    @torch.inference_mode()
    def detect(self, images: Sequence[Tensor]) -> List[Dict[str, Tensor]]:
        """`forward` for float Tensor[3, H, W] images already on the model's device (no conversion, no checks):
        tiles (+ the full-frame pass) -> fragments dropped -> merged boxes per image."""
        return merge_per_image(self.detections(images), image_sizes(images), self.merge_spec, self.score_threshold,
                               self.fragments)

    @torch.inference_mode()
    def detections(self, images: Sequence[Tensor]) -> Detections:
        """The unmerged boxes of every tile (and of the full-frame pass), in image pixels, clipped to their tile."""
        parts = [detect_tiles(self.model, images, self.tile_size, self.overlap, self.batch_size, self.max_stretch,
                              self.max_tile_side)]
        if self.full_image_pass:
            parts.append(detect_resized(self.model, images, self.tile_size, self.batch_size))
        return Detections.cat(parts)


class AltitudeAwareDetector(nn.Module):
    """Dynamic Sliced Scaling: rescale each image by a DSS policy for its altitude, slice, detect, map back.

    Args:
        sliced: the `SlicedDetector` (or any callable `list of Tensor[3, h, w] -> list of dicts`).
        policy: a `maritime_sod.tiling.scaling.ScalePolicy` or a policy name for
            `maritime_sod.tiling.scaling.dss_policy`; `None`: `dss_policy("dss_v2")`.
        camera: a `maritime_sod.tiling.camera.Camera` or preset name used for every image; `None`:
            the meta's `camera` name, else `maritime_sod.tiling.camera.camera_for_image` from the
            image size and meta `source`.
        size_prior: a `maritime_sod.models.SizePrior` applied to every image whose altitude and camera are known
            (boxes whose long side in metres, at the GSD of the box's position — oblique geometry when the meta
            has a `gimbal_pitch` — no object of their class has are dropped or down-weighted); "default" (the
            default): `SizePrior()`; None: off.
        verifier: the second look at each frame's best boxes at the original resolution
            (`maritime_sod.models.verify.ZoomVerifier`, after the size prior): "default" (the default):
            `ZoomVerifier()`; a `ZoomVerifier` for other settings; None: off.
        rescorer: the candidate classifier's re-scoring of every frame's best boxes, after the verifier
            (`maritime_sod.models.rescore.CandidateRescorer`): "default": the shipped one; a
            `CandidateRescorer` or a checkpoint path; None (the default): off.

    `forward(images, altitudes=None, metas=None)`: `images` as `prepare_images` takes them (uint8
    images are resized before their conversion to float, which is cheaper on CPU); `altitudes` is a list of
    metres (or `None` per image); without it the altitude is read from `metas[i]` (dataset meta dicts of
    `maritime_sod.data.coco.CocoDetection` or raw SeaDronesSee meta: the keys of `maritime_sod.meta`,
    `altitude_m`, `height_above_takeoff(meter)`, `altitude`; an unknown `camera` name is an error). Returns the
    sliced detector's dicts with boxes mapped back to the input resolution with the exact scale factors of the resize
    (`maritime_sod.tiling.scaling.unscale_boxes`), then re-scored by the verifier.
    """

    def __init__(self, sliced: nn.Module, policy: Any = None, camera: Any = None,
                 size_prior: Any = "default", verifier: Any = "default", rescorer: Any = None) -> None:
        super().__init__()
        self.size_prior = resolve_size_prior(size_prior)
        self.verifier = resolve_verifier(verifier)
        self.rescorer = resolve_rescorer(rescorer)
        self.policy = resolve_policy(policy)
        model = getattr(sliced, "model", sliced)
        if self.rescorer is not None and isinstance(model, nn.Module):
            self.rescorer.to(model_device(model))
        self.camera = resolve_camera_arg(camera)
        self.sliced = sliced

    def frame_geometry(self, images: Sequence[Tensor], altitudes: Optional[Sequence[Optional[float]]] = None,
                       metas: Optional[Sequence[Optional[Mapping[str, Any]]]] = None) -> List[FrameGeometry]:
        """(altitude_m, camera, gimbal_pitch) per image (`maritime_sod.meta.frame_geometry`): the altitude from
        `altitudes[i]`, else the meta's; the camera as documented in the class; the gimbal pitch from the meta."""
        return frame_geometry(image_sizes(images), altitudes, metas, camera=self.camera)

    def target_sizes(self, images: Sequence[Tensor], altitudes: Optional[Sequence[Optional[float]]] = None,
                     metas: Optional[Sequence[Optional[Mapping[str, Any]]]] = None) -> List[Tuple[int, int]]:
        """(new_h, new_w) per image from the policy (images: list of Tensor[C, H, W])."""
        geometry = self.frame_geometry(images, altitudes, metas)
        return target_sizes(self.policy, image_sizes(images), [g[0] for g in geometry], [g[1] for g in geometry])

    @torch.inference_mode()
    def forward(self, images: ImagesLike, altitudes: Optional[Sequence[Optional[float]]] = None,
                metas: Optional[Sequence[Optional[Mapping[str, Any]]]] = None) -> List[Dict[str, Tensor]]:
        sliced = self.sliced if isinstance(self.sliced, SlicedDetector) else None
        model = getattr(self.sliced, "model", self.sliced)
        device = model_device(model) if isinstance(model, nn.Module) else None
        # uint8 input stays uint8 through the resize on CPU (torch's uint8 kernels are several times faster than
        # float32 ones, and the float copy is then made of the smaller image); everything else as prepare_images.
        imgs = images_for_resize(images, device, validate=getattr(self.sliced, "validate", True))
        sizes = image_sizes(imgs)
        geometry = self.frame_geometry(imgs, altitudes, metas)
        targets = target_sizes(self.policy, sizes, [g[0] for g in geometry], [g[1] for g in geometry])
        scaled, scales = rescale(imgs, targets)
        results = sliced.detect(scaled) if sliced is not None else self.sliced(scaled)
        results = apply_size_prior(unscale_results(results, scales, sizes), geometry, sizes, self.size_prior)
        if self.verifier is not None:
            results = self.verifier(model, imgs, results, first_scales=first_look_scales(sizes, targets))
        if self.rescorer is not None:
            results = self.rescorer(imgs, results)
        return results
