"""Region proposers: the first stage of two-stage detection (`maritime_sod.models.TwoStageDetector`).

Proposer interface (`Proposer`): any callable (typically an `nn.Module`, so `.to(device)` moves it along) with
`proposer(images: list[Tensor[3, H, W]] float in [0, 1]) -> list[dict]`, one dict per image with `boxes`
(Tensor[K, 4], x1, y1, x2, y2 in that image's pixels, float) and `scores` (Tensor[K]); extra keys (`heatmap`,
`threshold`) are ignored by the detector. Met by `maritime_sod.vae.RoiProposer` (the VAE anomaly map, thesis
section 3.5) and `OtsuProposer` (the thesis's OpenCV baseline, section 4.2.2). A thermal-band proposer fits the
same contract: it takes the same RGB tensors (or reads its band from elsewhere, aligned with the RGB frame) and
returns boxes in the RGB frame's pixels.

Named proposers live in `PROPOSERS` (a `maritime_sod.registry.Registry` of factories `factory(**options) ->
proposer`): `"vae"` (the shipped VAE) and `"otsu"`; add yours with `register_proposer` and it can be picked by
name everywhere, `TwoStageDetector.from_names` and the `--proposer` option of the command line included.
"""
from __future__ import annotations

from typing import Any, Callable, Dict, List, Mapping, Optional, Protocol, Sequence, Tuple, runtime_checkable

import numpy as np
import torch
from torch import Tensor, nn

from .registry import Registry

__all__ = ["Proposer", "OtsuProposer", "PROPOSERS", "register_proposer", "get_proposer", "check_proposals",
           "proposer_images", "grayscale"]


@runtime_checkable
class Proposer(Protocol):
    """Images -> ROIs: `proposer(images) -> list of dict(boxes Tensor[K, 4] xyxy pixels, scores Tensor[K], ...)`.

    `images` are Tensor[3, H, W] float in [0, 1] as `maritime_sod.models.TwoStageDetector` calls a proposer; one
    whose `accepts_uint8` attribute is true (`maritime_sod.vae.RoiProposer`) is given uint8 frames as they are
    instead (Tensor[3, H, W] uint8, as `maritime_sod.data.image.load_image` decodes them), so that it can
    downscale them before making a float copy.
    """

    def __call__(self, images: Sequence[Tensor]) -> List[Dict[str, Tensor]]:
        ...


def proposer_images(images: Any, keep_uint8: bool = False) -> List[Tensor]:
    """A proposer's input as a list of Tensor[3, H, W] float in [0, 1] (anything
    `maritime_sod.data.image.to_float_image` accepts, or a Tensor[B, 3, H, W]). With `keep_uint8`, uint8 images
    come back as Tensor[3, H, W] uint8 instead (`maritime_sod.data.image.to_uint8_image`: a 3-channel one as it
    is), for a proposer that downscales before converting (`maritime_sod.vae.RoiProposer`)."""
    from .data.image import is_uint8_image, to_float_image, to_uint8_image

    if isinstance(images, Tensor) and images.ndim == 4:
        images = list(images)
    if not isinstance(images, (list, tuple)):
        raise ValueError(f"images: expected a list of Tensor[3, H, W] (or a Tensor[B, 3, H, W]), got "
                         f"{type(images).__name__}")
    return [to_uint8_image(im) if keep_uint8 and is_uint8_image(im) else to_float_image(im) for im in images]


def check_proposals(out: Any, n: int, min_score: Optional[float] = None) -> List[Tuple[Tensor, Tensor]]:
    """A proposer's output, checked: `(boxes Tensor[K, 4], scores Tensor[K])` float32 per image on the CPU (for
    planning), ROIs scoring below `min_score` dropped.

    Raises:
        ValueError: not one dict(boxes, scores) per image, mismatched lengths or malformed boxes (the message
            names the image).
    """
    from .tiling.boxes import check_boxes

    if not isinstance(out, (list, tuple)) or len(out) != n:
        what = f"{len(out)} items" if isinstance(out, (list, tuple)) else type(out).__name__
        raise ValueError(f"proposer: expected a list of {n} dicts (one per image), got {what}")
    props = []
    for i, p in enumerate(out):
        if not isinstance(p, Mapping) or "boxes" not in p or "scores" not in p:
            raise ValueError(f"proposer: expected dict(boxes, scores) for image {i}, got {type(p).__name__}")
        boxes = torch.as_tensor(p["boxes"]).to(device="cpu", dtype=torch.float32).reshape(-1, 4)
        scores = torch.as_tensor(p["scores"]).to(device="cpu", dtype=torch.float32).reshape(-1)
        if scores.shape[0] != boxes.shape[0]:
            raise ValueError(f"proposer: expected one score per box for image {i}, got {boxes.shape[0]} boxes "
                             f"and {scores.shape[0]} scores")
        if min_score is not None:
            keep = scores >= min_score
            boxes, scores = boxes[keep], scores[keep]
        props.append((check_boxes(boxes, f"proposer boxes of image {i}"), scores))
    return props


def grayscale(image: Tensor) -> Tensor:
    """`image (Tensor[3, H, W])` in [0, 1] -> `Tensor[H, W]` luma (ITU-R BT.601, as `cv2.COLOR_RGB2GRAY`)."""
    w = image.new_tensor([0.299, 0.587, 0.114]).reshape(3, 1, 1)
    return (image * w).sum(0)


class OtsuProposer(nn.Module):
    """The thesis's baseline (Figure 4.6): OpenCV Otsu threshold on the grayscale image.

    The grayscale image is quantised to 8 bit (`round(255 * gray)`, as a uint8 photo would be), optionally
    Gaussian-blurred (`blur` odd kernel, 0 = off, the thesis used none), and thresholded with
    `cv2.THRESH_OTSU`. Otsu splits into a bright and a dark class; the *smaller* class is taken as foreground
    (objects are the minority of a sea image), which decides the polarity. The heat map is the grayscale image in
    that polarity (`gray` or `1 - gray`), so its pixel AUROC is what thresholding it at any level can reach; ROI
    scores are the mean heat inside each component.

    `forward(images)` -> list of `dict(boxes Tensor[K, 4], scores Tensor[K], heatmap Tensor[H, W],
    threshold Tensor[])` (threshold in heat-map units).
    """

    def __init__(self, blur: int = 0, min_area: int = 1) -> None:
        super().__init__()
        if not isinstance(blur, int) or blur < 0 or (blur and blur % 2 == 0):
            raise ValueError(f"blur: expected 0 or an odd int, got {blur!r}")
        self.blur = blur
        self.min_area = min_area

    @torch.no_grad()
    def forward(self, images: Sequence[Tensor]) -> List[Dict[str, Tensor]]:
        import cv2

        from .vae.roi import extract_rois

        results = []
        for im in proposer_images(images):
            gray = grayscale(im.float())
            g8 = (gray.clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy()
            if self.blur:
                g8 = cv2.GaussianBlur(g8, (self.blur, self.blur), 0)
            t8, _ = cv2.threshold(g8, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
            g = torch.from_numpy(g8.astype(np.float32) / 255.0).to(im.device)
            invert = bool((g8 > t8).mean() > 0.5)
            heat = 1.0 - g if invert else g
            # levels are 1/255 apart: a half-level offset makes `heat > thr` exactly the Otsu class
            thr = 1.0 - (t8 + 0.5) / 255.0 if invert else (t8 + 0.5) / 255.0
            rois = extract_rois(heat, float(thr), method="mean", min_area=self.min_area)
            results.append({"boxes": rois["boxes"], "scores": rois["scores"], "heatmap": heat,
                            "threshold": rois["threshold"]})
        return results


# ---------------------------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------------------------


def _vae_proposer(**options: Any) -> nn.Module:
    from .vae import RoiProposer

    return RoiProposer(**options)


def _check_factory(name: str, factory: Any) -> None:
    if not callable(factory):
        raise ValueError(f"factory: expected a callable returning a proposer, got {factory!r}")


#: Proposer factories by name (`factory(**options) -> proposer`), used by `get_proposer`,
#: `TwoStageDetector.from_names` and the command line.
PROPOSERS: Registry = Registry("proposer", {"vae": _vae_proposer, "otsu": OtsuProposer}, check=_check_factory)


def register_proposer(name: str, factory: Callable[..., Any], overwrite: bool = False) -> None:
    """Add a proposer factory (`factory(**options)` returning a proposer, see the module docstring)."""
    PROPOSERS.register(name, factory, overwrite=overwrite)


def get_proposer(name: str, **options: Any) -> Any:
    """Build the named proposer (`"vae"`: the shipped VAE `maritime_sod.vae.RoiProposer`, `"otsu"`)."""
    return PROPOSERS.get(name)(**options)
