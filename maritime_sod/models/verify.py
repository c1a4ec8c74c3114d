"""Zoom verification: the detector's second look at its own best candidates, at the frame's native resolution.

DSS shrinks a frame so that its objects keep the pixels they need (thesis Eq. 3.3), which is what makes it fast;
for the smallest objects that is a few pixels, where the detector's score and box are least sure. The second
look costs a few small inputs per frame: the `max_candidates` best boxes (score >= `min_score`) of the merged
result are cut out of the *original* frame in windows of `window` px around them (`zoom_windows`), run through the
same model in batches, and each candidate's score becomes the mean of its two looks (`fuse_zoom`):

    score' = (1 - weight) * score + weight * zoom_score

where `zoom_score` is the best score of a box of the candidate's class in its window that overlaps it with IoU >=
`match_iou` (0 when there is none), and the candidate takes that box when its zoom score is the higher one
(`take_box="higher"`, the default; the native-resolution box is the better placed). `take_box="native"` also takes
it whenever the window reached the model at native resolution (not downscaled: boxes up to `window / context` px),
whatever its score, and `take_box="finer"` does so only in frames the first look saw downscaled. A box that is not verified (below `min_score`, or beyond the
`max_candidates` best) is treated as unconfirmed: `score' = (1 - weight) * score`, so the fusion never lifts it
above a verified box it was below. Boxes keep their order of appearance; nothing is dropped.

Chosen on validation frames (seeds 8 and 9 of the synthetic "train" recipe, 60 frames each, never used to train
the shipped weights; the `dss_v2` row of `benchmarks.fps_vs_map`): swimmer recall at <= 1 false alarm per image
0.711 / 0.682 without it, 0.716 / 0.738 with `take_box="higher"`; AP50 0.804 / 0.790 -> 0.842 / 0.818. The other
settings tried on those frames (the mean without taking the zoom box, the maximum or a geometric mean of the two
scores, weights 0.3-0.6, a class-agnostic match, a match at IoU 0.5, a final NMS, 10-40 candidates, 96 px windows,
only the small boxes, higher minimum scores) did no better on the two seeds together (`maritime_sod/weights/README.md`, "Zoom
verification"). `magnify` > 1 (a magnified second look of small boxes) gained on those frames and lost on the
validation flight's tracks, so it is off by default ("After the zoom verification" there). `take_box="native"`
lifted the recall on those frames to 0.743 / 0.742 (AP50 0.843 / 0.819) and the validation flight's IDF1 from
0.826 to 0.844, but not the test sets' (four sets: the mean recall 0.794 -> 0.790, AP50 0.856 -> 0.846; the test
flight's IDF1 0.728 -> 0.723), so "higher" stays the default ("Taking the native box" there).

The functions are pure tensor functions on any device (`zoom_windows`, `fuse_zoom`); `ZoomVerifier` composes
them with the model. Host copies: one read of the window corners per frame (Python slicing of the crops).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import torch
from torch import Tensor

from ..data.image import to_float_image
from ..tiling.boxes import top_score_indices
from ..tiling.scaling import resize_image
from ..validation import check_choice, check_fraction, check_int, check_number
from .core import Detections, run_model, size_scale

__all__ = ["ZoomVerifier", "zoom_windows", "fuse_zoom", "resolve_verifier", "first_look_scales",
           "TAKE_BOX_CHOICES"]

#: `ZoomVerifier(take_box=...)`: when a candidate takes its confirming zoom box. "higher" (the default): only when
#: the zoom box scored higher; "native": also whenever its window reached the model at native resolution or finer
#: (not downscaled); "finer": as "native", but only in frames the first look saw downscaled (`first_scales` < 1).
TAKE_BOX_CHOICES = ("higher", "native", "finer")

Result = Dict[str, Tensor]


def zoom_windows(boxes: Tensor, height: int, width: int, window: int = 128, context: float = 1.5) -> Tensor:
    """Square windows of the frame around boxes, shifted inside the frame.

    Args:
        boxes (Tensor[K, 4]): x1, y1, x2, y2 in pixels of a `height` x `width` frame.
        height, width: the frame's size (positive ints).
        window: the smallest window side in pixels (>= 1).
        context: a box longer than `window / context` gets a window of `ceil(context * long side)` px, so it
            keeps a margin of context (>= 1).

    Returns:
        LongTensor[K, 4]: x1, y1, x2, y2 of each window, on the boxes' device: side `max(window, ceil(context *
        long side))` cut to the frame's height / width where the frame is smaller, centred on the box where
        the frame allows, else moved inside it.
    """
    check_int("height", height, minimum=1)
    check_int("width", width, minimum=1)
    check_int("window", window, minimum=1)
    context = check_number("context", context, 1.0)
    if not isinstance(boxes, Tensor) or boxes.ndim != 2 or boxes.shape[-1] != 4:
        raise ValueError(f"boxes: expected a Tensor[K, 4], got {getattr(boxes, 'shape', type(boxes).__name__)}")
    b = boxes.float()
    long_side = (b[:, 2:] - b[:, :2]).amax(dim=1)
    side = torch.clamp(torch.ceil(context * long_side), min=window).long()
    limit = torch.tensor([width, height], dtype=torch.int64, device=boxes.device)
    size = torch.minimum(side[:, None], limit)  # (K, 2): window width, height
    centre = (b[:, :2] + b[:, 2:]) / 2
    start = torch.round(centre - size / 2).long()
    start = torch.minimum(start.clamp(min=0), limit - size)
    return torch.cat([start, start + size], dim=1)


def fuse_zoom(boxes: Tensor, scores: Tensor, labels: Tensor, candidates: Tensor, zoom: Detections,
              weight: float = 0.5, match_iou: float = 0.3, prefer_zoom: Optional[Tensor] = None
              ) -> Tuple[Tensor, Tensor]:
    """New boxes and scores of one frame's detections from the second look at its candidates.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 in frame pixels; scores (Tensor[N]); labels (LongTensor[N]).
        candidates (LongTensor[K]): indices into the N boxes that were looked at again.
        zoom: the second look's boxes in frame pixels, `zoom.image[m]` = the position in `candidates` (0..K-1)
            of the window box m was found in.
        weight: the second look's share of the fused score, in [0, 1].
        match_iou: IoU with the candidate a zoom box of its class needs to confirm it, in [0, 1].
        prefer_zoom (BoolTensor[K], optional): candidates that take their best confirming zoom box whatever its
            score (`ZoomVerifier(take_box="native")`: the windows seen at native resolution); default none.

    Returns:
        (Tensor[N, 4], Tensor[N]): the boxes (a candidate takes its best confirming zoom box when that scored
        higher, or when `prefer_zoom` marks it) and the fused scores `(1 - weight) * score + weight *
        zoom_score` (zoom score 0 for boxes that are not candidates or found no confirming box).
    """
    from torchvision.ops import box_iou

    weight = check_fraction("weight", weight)
    match_iou = check_fraction("match_iou", match_iou)
    n, k = int(boxes.shape[0]), int(candidates.shape[0])
    if candidates.ndim != 1:
        raise ValueError(f"candidates: expected a LongTensor[K], got shape {tuple(candidates.shape)}")
    if prefer_zoom is not None and (prefer_zoom.dtype != torch.bool or tuple(prefer_zoom.shape) != (k,)):
        raise ValueError(f"prefer_zoom: expected a BoolTensor[{k}] (one flag per candidate), got "
                         f"{prefer_zoom.dtype} of shape {tuple(prefer_zoom.shape)}")
    fused = scores * (1.0 - weight)
    out_boxes = boxes.clone()
    if n == 0 or k == 0 or len(zoom) == 0:
        return out_boxes, fused
    cand_boxes, cand_scores, cand_labels = boxes[candidates], scores[candidates], labels[candidates]
    iou = box_iou(cand_boxes.float(), zoom.boxes.float())  # (K, M)
    ok = (zoom.image[None, :] == torch.arange(k, device=boxes.device)[:, None]) \
        & (zoom.labels[None, :] == cand_labels[:, None]) & (iou >= match_iou)
    masked = torch.where(ok, zoom.scores[None, :].to(scores.dtype), torch.zeros((), dtype=scores.dtype,
                                                                               device=scores.device))
    best, where = masked.max(dim=1)  # (K,): 0 where nothing confirms
    fused[candidates] = (1.0 - weight) * cand_scores + weight * best
    take = best > cand_scores
    if prefer_zoom is not None:
        take = take | (prefer_zoom & (best > 0))
    out_boxes[candidates] = torch.where(take[:, None], zoom.boxes[where].to(boxes.dtype), cand_boxes)
    return out_boxes, fused


@dataclass(frozen=True)
class ZoomVerifier:
    """The second look at each frame's best boxes, at the original resolution (module docstring).

    Args:
        window: window side in original pixels (the model's input side; >= 32).
        max_candidates: boxes looked at again per frame, the best-scoring first (>= 1).
        min_score: boxes below it are not looked at (in [0, 1]).
        weight: the second look's share of the fused score (in [0, 1]; 0 keeps the scores as they are).
        match_iou: IoU a zoom box of the candidate's class needs to confirm it (in [0, 1]).
        context: a box longer than `window / context` gets a window `context` times its long side, resized to
            `window` (>= 1).
        batch_size: windows per model call (>= 1; the default 16 = `max_candidates`: one call per frame).
        magnify: how much the second look may enlarge a small box (>= 1; 1: never). With `magnify` m a box's
            window is `max(ceil(window / m), ceil(context * long side))` original pixels, resized by
            `min(m, window / side)`, so a box shorter than `window / (m * context)` is seen m times larger and
            every window up to `window` px reaches the model at about `window` px (the same cost as m = 1).
        take_box: when a candidate takes its confirming zoom box (`TAKE_BOX_CHOICES`): "higher" (default) only
            when the zoom box scored higher; "native" also whenever its window was not downscaled, whatever the
            score; "finer": as "native" in frames whose first look was downscaled (`first_scales[i] < 1`, or no
            `first_scales`), as "higher" in the others.

    Raises:
        ValueError: an argument out of its range (the message names it, with the value given).

    `verifier(model, images, results, first_scales=None) -> results`: `images` the original frames
    (Tensor[3, H, W], float in [0, 1] or uint8, on the model's device), `results` one dict per frame of `boxes`
    (Tensor[N, 4], x1, y1, x2, y2 in those frames' pixels), `scores`, `labels` (and any other per-box keys,
    which follow the boxes unchanged);
    `first_scales` (optional, one float per frame): the scale at which the first look saw each frame
    (`first_look_scales`; `AltitudeAwareDetector` and `TwoStageDetector` pass it), used by `take_box="finer"`.

    A model of fixed input size (`maritime_sod.models.export.OnnxTileModel`, `TorchScriptTileModel`: they pad every
    input to their `tile_size`) runs each window as a whole tile, so 16 windows cost 16 tiles: a `UserWarning`
    says so; pass `verifier=None` to the pipeline for such a model (or a `ZoomVerifier` with fewer candidates).
    """

    window: int = 128
    max_candidates: int = 16
    min_score: float = 0.05
    weight: float = 0.5
    match_iou: float = 0.3
    context: float = 1.5
    batch_size: int = 16
    magnify: float = 1.0
    take_box: str = "higher"

    def __post_init__(self) -> None:
        check_int("window", self.window, minimum=32)
        check_int("max_candidates", self.max_candidates, minimum=1)
        check_int("batch_size", self.batch_size, minimum=1)
        for name in ("min_score", "weight", "match_iou"):
            object.__setattr__(self, name, check_fraction(name, getattr(self, name)))
        object.__setattr__(self, "context", check_number("context", self.context, 1.0))
        object.__setattr__(self, "magnify", check_number("magnify", self.magnify, 1.0))
        check_choice("take_box", self.take_box, TAKE_BOX_CHOICES)

    @property
    def min_side(self) -> int:
        """The smallest window side in original pixels: `ceil(window / magnify)`."""
        return max(1, math.ceil(self.window / self.magnify - 1e-9))

    def candidates(self, scores: Tensor) -> Tensor:
        """LongTensor[K]: indices of the boxes looked at again (score >= `min_score`, the `max_candidates` best,
        by descending score; ties in order of appearance)."""
        return top_score_indices(scores, self.max_candidates, self.min_score)

    def crops(self, image: Tensor, windows: Tensor) -> Tuple[List[Tensor], Tensor]:
        """The window pixels of one frame, each resized by `min(magnify, window / longer side)` (with the default
        `magnify` 1: only windows longer than `window`, down to `window`).

        Args:
            image (Tensor[3, H, W]): float in [0, 1] or uint8.
            windows (LongTensor[K, 4]): from `zoom_windows`.

        Returns:
            (list of K Tensor[3, h, w] float in [0, 1], Tensor[K, 2] float32): the crops and each crop's factors
            `(fx, fy)` from crop pixels back to frame pixels (the inverse of the resize's exact scale per axis; 1
            where no resize was needed).
        """
        out, factors = [], []
        for x1, y1, x2, y2 in windows.tolist():  # one host read per frame
            crop = image[:, y1:y2, x1:x2]
            side = max(x2 - x1, y2 - y1)
            f = min(self.magnify, self.window / side)
            size = (max(1, round((y2 - y1) * f)), max(1, round((x2 - x1) * f)))
            if size != (y2 - y1, x2 - x1):
                crop, _ = resize_image(crop, size)
            factors.append(((x2 - x1) / crop.shape[-1], (y2 - y1) / crop.shape[-2]))
            out.append(to_float_image(crop) if crop.dtype == torch.uint8 else crop)
        return out, torch.tensor(factors, dtype=torch.float32, device=image.device).reshape(-1, 2)

    def __call__(self, model: Callable, images: Sequence[Tensor], results: Sequence[Result],
                 first_scales: Optional[Sequence[float]] = None) -> List[Result]:
        if len(images) != len(results):
            raise ValueError(f"results: expected one dict per image ({len(images)}), got {len(results)}")
        if first_scales is not None and len(first_scales) != len(images):
            raise ValueError(f"first_scales: expected one scale per image ({len(images)}), got {len(first_scales)}")
        if self.weight == 0.0:
            return [dict(r) for r in results]
        padded = getattr(model, "tile_size", None)  # the exported tile runners' fixed input side
        if isinstance(padded, int) and padded > self.window and any(len(r["scores"]) for r in results):
            warnings.warn(f"ZoomVerifier: the model pads every input to its tile_size {padded} px, so each "
                          f"{self.window} px window costs a whole tile; pass verifier=None to the pipeline for a "
                          "fixed-size model", UserWarning, stacklevel=2)
        plans = []  # (frame, candidate indices, windows, factors)
        inputs: List[Tensor] = []
        for i, (image, res) in enumerate(zip(images, results)):
            cand = self.candidates(res["scores"])
            h, w = image.shape[-2:]
            windows = zoom_windows(res["boxes"][cand], int(h), int(w), self.min_side, self.context)
            pixels, factors = self.crops(image, windows)
            inputs.extend(pixels)
            plans.append((cand, windows, factors))
        parts = []
        for start in range(0, len(inputs), self.batch_size):
            dets = run_model(model, inputs[start:start + self.batch_size])
            parts.append(Detections(dets.boxes, dets.scores, dets.labels, dets.image + start))
        device = results[0]["boxes"].device if results else torch.device("cpu")
        zoom = Detections.cat(parts, device)
        out, first = [], 0
        for i, (res, (cand, windows, factors)) in enumerate(zip(results, plans)):
            k = int(cand.shape[0])
            mine = zoom.select((zoom.image >= first) & (zoom.image < first + k))
            local = mine.image - first
            win = windows.to(mine.boxes.dtype)
            boxes = mine.boxes * factors[local].to(mine.boxes.dtype).repeat(1, 2) + win[local][:, :2].repeat(1, 2)
            frame_zoom = Detections(boxes, mine.scores, mine.labels, local)
            prefer = None
            if self.take_box == "native" or (self.take_box == "finer" and (first_scales is None
                                                                           or first_scales[i] < 1.0)):
                prefer = (factors <= 1.0).all(dim=1)  # windows not downscaled
            b, s = fuse_zoom(res["boxes"], res["scores"], res["labels"], cand, frame_zoom, self.weight,
                             self.match_iou, prefer)
            out.append({**res, "boxes": b, "scores": s})
            first += k
        return out


def first_look_scales(sizes: Sequence[Tuple[int, int]], targets: Sequence[Tuple[int, int]]) -> List[float]:
    """`ZoomVerifier(...)(..., first_scales=)` of a pipeline that rescaled frame i from `sizes[i]` to
    `targets[i]` (both (h, w)) before its first look: the smaller of `size_scale`'s two factors per frame (1:
    native)."""
    return [float(size_scale(s, t).min()) for s, t in zip(sizes, targets)]


def resolve_verifier(verifier: object) -> Optional[ZoomVerifier]:
    """The `verifier` argument of the pipelines: "default" -> `ZoomVerifier()`, None/False -> off, a
    `ZoomVerifier` as it is."""
    if verifier is None or verifier is False:
        return None
    if isinstance(verifier, str) and verifier == "default":
        return ZoomVerifier()
    if isinstance(verifier, ZoomVerifier):
        return verifier
    raise ValueError(f"verifier: expected 'default', None or a ZoomVerifier, got {verifier!r}")
