"""Sliced inference (tiles in batches, merged back) and altitude-aware (DSS) rescaling around it.

Both wrappers take any model that follows torchvision's detection interface: in eval mode,
``model(list of Tensor[3, h, w] float in [0, 1]) -> list of dict(boxes Tensor[K, 4], scores Tensor[K],
labels LongTensor[K])`` with boxes x1, y1, x2, y2 in absolute pixels of each input.
"""
from __future__ import annotations

from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch import Tensor, nn

from ..data.image import to_float_image, to_uint8_image
from ..meta import SOURCE_KEY, check_altitude, resolve_altitude, resolve_camera, resolve_gimbal_pitch
from ..tiling.boxes import clip_boxes
from ..tiling.camera import Camera, camera_for_image, get_camera
from ..tiling.grid import iter_tile_views
from ..tiling.merge import merge_predictions
from ..tiling.scaling import dss_policy, resize_image, unscale_boxes

__all__ = ["SlicedDetector", "AltitudeAwareDetector", "prepare_images", "model_device"]

ImagesLike = Union[Tensor, Sequence[Any]]
_MERGE_METHODS = ("greedy_nmm", "nmm", "nms", "none")
_METRICS = ("iou", "ios")


def model_device(model: nn.Module) -> torch.device:
    """Device of the first parameter or buffer of ``model`` (CPU for a model without any)."""
    for t in model.parameters():
        return t.device
    for t in model.buffers():
        return t.device
    return torch.device("cpu")


def _image_sequence(images: ImagesLike) -> Sequence[Any]:
    """``images`` (a Tensor[B, C, H, W], a Tensor[C, H, W] or a list) as a non-empty sequence of images."""
    if isinstance(images, Tensor):
        if images.dim() == 4:
            seq: Sequence[Any] = list(images.unbind(0))
        elif images.dim() == 3:
            seq = [images]
        else:
            raise ValueError(
                f"images: expected a Tensor[B, C, H, W], a Tensor[C, H, W] or a list of images, "
                f"got a tensor of shape {tuple(images.shape)}"
            )
    elif isinstance(images, (list, tuple)):
        seq = images
    else:
        raise ValueError(f"images: expected a tensor or a list of images, got {type(images).__name__}")
    if len(seq) == 0:
        raise ValueError("images: expected at least one image, got an empty batch")
    return seq


def _uint8_image(img: Any, device: Optional[torch.device]) -> Optional[Tensor]:
    """A uint8 image (tensor or numpy) as Tensor[3, H, W] uint8 on ``device`` (the compact pixels travel, not
    their float32 copy); ``None`` for any other input."""
    if (isinstance(img, Tensor) and img.dtype == torch.uint8) or (isinstance(img, np.ndarray) and img.dtype == np.uint8):
        t = to_uint8_image(img)
        return t if device is None else t.to(device, non_blocking=True)
    return None


def prepare_images(images: ImagesLike, device: Optional[torch.device] = None) -> List[Tensor]:
    """Check and convert a batch of images to a list of Tensor[3, H, W] float in [0, 1] on ``device``.

    Args:
        images: a Tensor[B, C, H, W], a Tensor[C, H, W] (one image), or a list/tuple of images in any form
            :func:`maritime_sod.data.image.to_float_image` accepts (numpy or tensor, HWC or CHW, grayscale,
            RGBA, uint8, uint16, float in [0, 1]). uint8 images are moved to ``device`` before conversion.
        device: target device (default: keep).

    Raises:
        ValueError: empty batch, wrong rank, floats outside [0, 1], NaN/inf (from ``to_float_image``).
    """
    out = []
    for img in _image_sequence(images):
        u = _uint8_image(img, device)
        t = to_float_image(u if u is not None else img)  # float32 [3, H, W] in [0, 1]: one check, no copy
        if device is not None:
            t = t.to(device, non_blocking=True)
        out.append(t)
    return out


def images_for_resize(images: ImagesLike, device: Optional[torch.device] = None) -> List[Tensor]:
    """Like :func:`prepare_images`, but uint8 images bound for the CPU stay Tensor[3, H, W] uint8.

    For pipelines that resize before detecting (:class:`AltitudeAwareDetector`, the two-stage detector):
    :func:`maritime_sod.tiling.scaling.resize_image` is several times faster on uint8 than on float32 on CPU,
    and the float copy is then made of the smaller image (convert the resized image with
    :func:`maritime_sod.data.image.to_float_image`). On other devices every image is float32 (uint8 resizing is
    CPU-only), converted after the move.
    """
    out = []
    for img in _image_sequence(images):
        u = _uint8_image(img, device)
        if u is not None and u.device.type != "cpu":
            u = to_float_image(u)
        out.append(u if u is not None else prepare_images([img], device)[0])
    return out


def _clip_to_windows(boxes: Tensor, windows: Tensor) -> Tensor:
    """Clip boxes (Tensor[N, 4]) to per-box windows (Tensor[N, 4], x1, y1, x2, y2); batched, no loops."""
    w = windows.to(boxes.dtype)
    lo = w[:, :2].repeat(1, 2)
    hi = w[:, 2:].repeat(1, 2)
    return torch.maximum(torch.minimum(boxes, hi), lo)


class SlicedDetector(nn.Module):
    """Slice images into overlapping tiles, detect on batches of tiles, shift back and merge per image.

    Args:
        model: a torchvision-style detector (see module docstring); it is put in eval mode.
        tile_size: tile side in pixels (int or (h, w)); an image smaller than a tile along an axis is passed
            whole along that axis (the model pads its inputs to its stride itself).
        overlap: overlap ratio in [0, 1) (or int pixels), as :func:`maritime_sod.tiling.grid.tile_grid`.
        batch_size: tiles per model call.
        merge: ``"greedy_nmm"``, ``"nmm"``, ``"nms"`` or ``"none"``
            (:func:`maritime_sod.tiling.merge.merge_predictions`). For COCO AP at low score thresholds use
            ``"nms"`` with ``"iou"``: greedy NMM/IoS unions of low-score boxes swallow the good ones.
        match_metric: ``"ios"`` or ``"iou"`` for merging.
        match_threshold: overlap above which two predictions are merged / suppressed.
        class_agnostic: merge across classes.
        full_image_pass: also run the model once on each whole image *resized to the tile size* (longest side
            = the tile's longest side, aspect ratio kept; the common tools' "standard prediction") and merge its
            boxes, mapped back to the image's pixels, with the tiles'. It finds objects larger than a tile that
            the tiles only see in fragments. Images that fit in one tile are skipped (their one tile is the whole
            image already).
        score_threshold: drop predictions below this score before merging (``None``: keep what the model
            returns).

    ``forward(images) -> list[dict(boxes Tensor[K, 4], scores Tensor[K], labels LongTensor[K])]``, boxes in
    original image pixels, on the model's device. ``images``: see :func:`prepare_images`.

    Every tile box is clipped to its tile window (a model returning boxes outside its tile is not trusted) and
    to the image; boxes that become empty are dropped.
    """

    def __init__(
        self,
        model: nn.Module,
        tile_size: Union[int, Tuple[int, int]] = 640,
        overlap: Union[float, int] = 0.2,
        batch_size: int = 8,
        merge: str = "greedy_nmm",
        match_metric: str = "ios",
        match_threshold: float = 0.5,
        class_agnostic: bool = False,
        full_image_pass: bool = False,
        score_threshold: Optional[float] = None,
    ) -> None:
        super().__init__()
        if not isinstance(model, nn.Module):
            raise ValueError(f"model: expected a torch.nn.Module, got {type(model).__name__}")
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size: expected an int >= 1, got {batch_size!r}")
        if merge not in _MERGE_METHODS:
            raise ValueError(f"merge: expected one of {list(_MERGE_METHODS)}, got {merge!r}")
        if match_metric not in _METRICS:
            raise ValueError(f"match_metric: expected one of {list(_METRICS)}, got {match_metric!r}")
        if not 0.0 <= float(match_threshold) <= 1.0:
            raise ValueError(f"match_threshold: expected a float in [0, 1], got {match_threshold!r}")
        if score_threshold is not None and not 0.0 <= float(score_threshold) <= 1.0:
            raise ValueError(f"score_threshold: expected None or a float in [0, 1], got {score_threshold!r}")
        if isinstance(overlap, float) and not 0.0 <= overlap < 1.0:
            raise ValueError(f"overlap: expected a float in [0, 1), got {overlap!r}")
        self.model = model.eval()
        self.tile_size = tile_size
        self.overlap = overlap
        self.batch_size = batch_size
        self.merge = merge
        self.match_metric = match_metric
        self.match_threshold = float(match_threshold)
        self.class_agnostic = bool(class_agnostic)
        self.full_image_pass = bool(full_image_pass)
        self.score_threshold = None if score_threshold is None else float(score_threshold)

    def extra_repr(self) -> str:
        return (f"tile_size={self.tile_size}, overlap={self.overlap}, batch_size={self.batch_size}, "
                f"merge={self.merge!r}, match_metric={self.match_metric!r}, match_threshold={self.match_threshold}, "
                f"class_agnostic={self.class_agnostic}, full_image_pass={self.full_image_pass}, "
                f"score_threshold={self.score_threshold}")

    def train(self, mode: bool = True) -> "SlicedDetector":
        """Inference-only wrapper: the wrapped model always stays in eval mode."""
        super().train(mode)
        self.model.eval()
        return self

    def _run_model(self, inputs: List[Tensor]) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
        """Model call on a list of images -> concatenated (boxes, scores, labels, index of the input)."""
        outs = self.model(inputs)
        device = inputs[0].device
        counts = torch.tensor([o["boxes"].shape[0] for o in outs], device=device)
        boxes = torch.cat([o["boxes"].to(device).float().reshape(-1, 4) for o in outs])
        scores = torch.cat([o["scores"].to(device).float().reshape(-1) for o in outs])
        labels = torch.cat([o["labels"].to(device).long().reshape(-1) for o in outs])
        index = torch.repeat_interleave(torch.arange(len(outs), device=device), counts)
        return boxes, scores, labels, index

    @torch.inference_mode()
    def forward(self, images: ImagesLike) -> List[Dict[str, Tensor]]:
        device = model_device(self.model)
        imgs = prepare_images(images, device)
        sizes = torch.tensor([[im.shape[-1], im.shape[-2]] for im in imgs], device=device, dtype=torch.float32)
        all_boxes, all_scores, all_labels, all_index = [], [], [], []
        # Tiles are zero-copy views (the model normalises and batches its inputs anyway: a gather into a
        # tile tensor first would only add a copy of every pixel).
        for batch in iter_tile_views(imgs, tile_size=self.tile_size, overlap=self.overlap,
                                     batch_size=self.batch_size):
            boxes, scores, labels, tile_idx = self._run_model(batch.tiles)
            windows = batch.windows[tile_idx]
            offsets = batch.offsets.to(dtype=boxes.dtype)[tile_idx]
            boxes = _clip_to_windows(boxes + offsets.repeat(1, 2), windows)
            all_boxes.append(boxes)
            all_scores.append(scores)
            all_labels.append(labels)
            all_index.append(batch.image_index[tile_idx])
        if self.full_image_pass:
            tile = self.tile_size if isinstance(self.tile_size, int) else max(self.tile_size)
            big = [i for i, im in enumerate(imgs) if max(im.shape[-2:]) > tile]
            small, factors = [], []
            for i in big:
                h, w = imgs[i].shape[-2:]
                f = tile / max(h, w)
                resized, scale = resize_image(imgs[i], (max(1, round(h * f)), max(1, round(w * f))))
                small.append(resized)
                factors.append(scale.flip(0).repeat(2))  # (sy, sx) -> (sx, sy, sx, sy)
            for start in range(0, len(small), self.batch_size):
                chunk = small[start:start + self.batch_size]
                boxes, scores, labels, idx = self._run_model(chunk)
                boxes = boxes / torch.stack(factors[start:start + self.batch_size])[idx]
                image_idx = torch.tensor(big[start:start + self.batch_size], device=device)[idx]
                all_boxes.append(boxes)
                all_scores.append(scores)
                all_labels.append(labels)
                all_index.append(image_idx)
        boxes = torch.cat(all_boxes)
        scores = torch.cat(all_scores)
        labels = torch.cat(all_labels)
        index = torch.cat(all_index)
        # Clip to the image too (windows are inside it unless a tiler pads), drop empty boxes and low scores.
        boxes = _clip_to_windows(boxes, torch.cat([torch.zeros_like(sizes), sizes], dim=1)[index])
        keep = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        if self.score_threshold is not None:
            keep &= scores >= self.score_threshold
        boxes, scores, labels, index = boxes[keep], scores[keep], labels[keep], index[keep]
        results = []
        for i in range(len(imgs)):
            m = index == i
            b, s, l = merge_predictions(boxes[m], scores[m], labels[m], method=self.merge, metric=self.match_metric,
                                        threshold=self.match_threshold, class_agnostic=self.class_agnostic)
            results.append({"boxes": b, "scores": s, "labels": l})
        return results


class AltitudeAwareDetector(nn.Module):
    """Dynamic Sliced Scaling: rescale each image by a DSS policy for its altitude, slice, detect, map back.

    Args:
        sliced: the :class:`SlicedDetector` (or any callable ``list of Tensor[3, h, w] -> list of dicts``).
        policy: a :class:`maritime_sod.tiling.scaling.ScalePolicy` or a policy name for
            :func:`maritime_sod.tiling.scaling.dss_policy`; ``None``: ``dss_policy("dss_v2")``.
        camera: a :class:`maritime_sod.tiling.camera.Camera` or preset name used for every image; ``None``:
            the meta's ``camera`` name, else :func:`maritime_sod.tiling.camera.camera_for_image` from the
            image size and meta ``source``.
        size_prior: a `maritime_sod.models.SizePrior` applied to every image whose altitude and camera are known
            (boxes whose long side in metres, at the GSD of the box's position — oblique geometry when the meta
            has a `gimbal_pitch` — no object of their class has are dropped or down-weighted); "default" (the
            default): `SizePrior()`; None: off.

    ``forward(images, altitudes=None, metas=None)``: ``images`` as :func:`prepare_images` takes them (uint8
    images are resized before their conversion to float, which is cheaper on CPU); ``altitudes`` is a list of
    metres (or `None` per image); without it the altitude is read from `metas[i]` (dataset meta dicts of
    `maritime_sod.data.coco.CocoDetection` or raw SeaDronesSee meta: the keys of `maritime_sod.meta`,
    `altitude_m`, `height_above_takeoff(meter)`, `altitude`; an unknown `camera` name is an error). Returns the
    sliced detector's dicts with boxes mapped back to the input resolution with the exact scale factors of the resize
    (:func:`maritime_sod.tiling.scaling.unscale_boxes`).
    """

    def __init__(self, sliced: nn.Module, policy: Any = None, camera: Any = None,
                 size_prior: Any = "default") -> None:
        super().__init__()
        from .size_prior import SizePrior

        if isinstance(size_prior, str) and size_prior == "default":
            size_prior = SizePrior()
        elif size_prior is not None and not isinstance(size_prior, SizePrior):
            raise ValueError(f"size_prior: expected 'default', None or a SizePrior, got {size_prior!r}")
        self.size_prior = size_prior
        if policy is None:
            policy = dss_policy("dss_v2")
        elif isinstance(policy, str):
            policy = dss_policy(policy)
        if not hasattr(policy, "target_size"):
            raise ValueError(f"policy: expected None, a policy name or a ScalePolicy, got {type(policy).__name__}")
        if isinstance(camera, str):
            camera = get_camera(camera)
        elif camera is not None and not isinstance(camera, Camera):
            raise ValueError(f"camera: expected None, a preset name or a Camera, got {type(camera).__name__}")
        self.sliced = sliced
        self.policy = policy
        self.camera = camera

    def _camera_for(self, height: int, width: int, meta: Optional[Mapping[str, Any]], where: str = "meta"):
        if self.camera is not None:
            return self.camera
        cam = resolve_camera(meta, where)  # maritime_sod.meta: an unknown camera name is an error
        if cam is not None:
            return cam
        return camera_for_image(width, height, source=(meta or {}).get(SOURCE_KEY))

    def target_sizes(self, images: List[Tensor], altitudes: Optional[Sequence[Optional[float]]] = None,
                     metas: Optional[Sequence[Optional[Mapping[str, Any]]]] = None) -> List[Tuple[int, int]]:
        """(new_h, new_w) per image from the policy (images: list of Tensor[C, H, W])."""
        n = len(images)
        if altitudes is not None and len(altitudes) != n:
            raise ValueError(f"altitudes: expected {n} values (one per image), got {len(altitudes)}")
        if metas is not None and len(metas) != n:
            raise ValueError(f"metas: expected {n} dicts (one per image), got {len(metas)}")
        return [self.policy.target_size(int(img.shape[-2]), int(img.shape[-1]), altitude_m=alt, camera=cam)
                for img, (alt, cam, _) in zip(images, self.frame_geometry(images, altitudes, metas))]

    def frame_geometry(self, images: List[Tensor], altitudes: Optional[Sequence[Optional[float]]] = None,
                       metas: Optional[Sequence[Optional[Mapping[str, Any]]]] = None
                       ) -> List[Tuple[Optional[float], Optional[Camera], Optional[float]]]:
        """(altitude_m, camera, gimbal_pitch) per image: the altitude from `altitudes[i]`, else the meta's
        `altitude_m`; the camera as documented in the class; the gimbal pitch from the meta's `gimbal_pitch`."""
        n = len(images)
        if altitudes is not None and len(altitudes) != n:
            raise ValueError(f"altitudes: expected {n} values (one per image), got {len(altitudes)}")
        if metas is not None and len(metas) != n:
            raise ValueError(f"metas: expected {n} dicts (one per image), got {len(metas)}")
        out = []
        for i, img in enumerate(images):
            h, w = int(img.shape[-2]), int(img.shape[-1])
            meta = metas[i] if metas is not None else None
            alt = check_altitude(altitudes[i], f"altitudes[{i}]") if altitudes is not None else None
            if alt is None:  # maritime_sod.meta: altitude_m, height_above_takeoff(meter) or altitude
                alt = resolve_altitude(meta, f"metas[{i}]")
            pitch = resolve_gimbal_pitch(meta, f"metas[{i}]")
            out.append((alt, self._camera_for(h, w, meta, f"metas[{i}]"), pitch))
        return out

    @torch.inference_mode()
    def forward(self, images: ImagesLike, altitudes: Optional[Sequence[Optional[float]]] = None,
                metas: Optional[Sequence[Optional[Mapping[str, Any]]]] = None) -> List[Dict[str, Tensor]]:
        model = getattr(self.sliced, "model", self.sliced)
        device = model_device(model) if isinstance(model, nn.Module) else None
        # uint8 input stays uint8 through the resize on CPU (torch's uint8 kernels are several times faster than
        # float32 ones, and the float copy is then made of the smaller image); everything else as prepare_images.
        imgs = images_for_resize(images, device)
        geometry = self.frame_geometry(imgs, altitudes, metas)
        sizes = [self.policy.target_size(int(img.shape[-2]), int(img.shape[-1]), altitude_m=alt, camera=cam)
                 for img, (alt, cam, _) in zip(imgs, geometry)]
        scaled, scales = [], []
        for img, (nh, nw) in zip(imgs, sizes):
            if (nh, nw) == tuple(img.shape[-2:]):
                out, scale = img, None
            else:
                out, scale = resize_image(img, (nh, nw))
            scaled.append(to_float_image(out) if out.dtype == torch.uint8 else out)
            scales.append(scale)
        results = self.sliced(scaled)
        mapped = []
        for img, res, scale, (alt, cam, pitch) in zip(imgs, results, scales, geometry):
            boxes = res["boxes"]
            if scale is not None:
                boxes = clip_boxes(unscale_boxes(boxes, scale), int(img.shape[-2]), int(img.shape[-1]))
            out = {**res, "boxes": boxes}
            if self.size_prior is not None and alt is not None and cam is not None:
                from .size_prior import frame_box_gsd

                gsd = frame_box_gsd(boxes, int(img.shape[-2]), int(img.shape[-1]), cam, alt, pitch)
                out = self.size_prior.apply(out, gsd)
            mapped.append(out)
        return mapped
