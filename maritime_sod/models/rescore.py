"""Candidate re-scoring: a small classifier's look at each candidate box, trained on the detector's own mistakes.

The shipped detector is a dense one-stage model small enough for a CPU (`fcos_tiny`: one 32-channel head conv per
location), and what keeps the rescue metric and the video tracks down is how it *ranks* few-pixel swimmers against
sea clutter ("What limits it" in `maritime_sod/weights/README.md`). The classic remedy of a cascade is a second,
sparse stage with far more capacity per candidate than the dense stage can afford per location: here a conv net
that sees a `crop_size` px crop of the frame around each candidate (`candidate_crops`: a square window of `context`
times the box's long side, at least `min_window` px, at the frame's original resolution) and the box's size, and
gives the probability of background and of each class. It is trained on the detector's own candidates on training
frames (`maritime_sod.models.rescore_train`), labelled by their IoU with the ground truth, so its negatives are
exactly the clutter the detector scores high. Each candidate's score becomes

    score' = (1 - weight) * score + weight * p(label)

(`fuse_class_probability`), where `p(label)` is the classifier's probability of the candidate's class. Without a
box head, boxes and labels are unchanged and nothing is dropped. The stage runs after the merge, the size prior and
the zoom verification (`CandidateRescorer`, the `rescorer` of `AltitudeAwareDetector` and `TwoStageDetector`).

Box refinement (`RescorerConfig(box_head=True)`): many of the detector's confident false alarms on swimmers
are boxes of the visible body inside the annotated box, which also takes in the faint limbs (IoU under 0.5: a
false alarm and a miss at once; `benchmarks.swimmer_errors` counts them). A second head regresses the object's
box from a 4 x 4 grid of the crop's features, as offsets of its corners in units of the window
(`encode_box_deltas` / `decode_box_deltas`); the rescorer moves each looked-at box whose largest offset is at
least `refine_min`, then merges boxes of one class that now overlap (NMS at `nms_iou`). It is trained on
candidates labelled as their object when they lie inside it (`maritime_sod.models.rescore_train.part_box_labels`),
with part boxes of the ground truth added (`part_boxes`). `views` averages the classifier over a crop's dihedral
views (`dihedral_views`, `dihedral_box_deltas`).

Cost: one crop per looked-at box, about 22 M multiply-adds each (the six 3x3 convs at 32, 16 and 8 px): the
`max_candidates` best boxes of a frame scoring at least `min_score` (the rest are scored as if the classifier gave
them `p = 0`, so they keep their order below every looked-at box they were below). With the shipped weight 0.35,
operating threshold 0.627 and track threshold 0.56 any `min_score` up to 0.323 leaves the boxes above either
threshold exactly as they are (boxes not looked at are not moved either).

The assembled pipelines (`maritime_sod.models.pipeline.build_field_detector`, `maritime_sod.video.
build_video_detector`, `maritime-sod detect` and `track`, the benchmarks) take `rescorer="auto"` by default:
the shipped rescorer with the shipped detector, none with any other (`auto_rescorer`), since it was trained on
that detector's candidates and calibrated with it. The building blocks (`AltitudeAwareDetector`,
`TwoStageDetector`) take it only when given.

The functions are pure tensor functions on any device (`candidate_crops`, `candidate_windows`, `box_log_side`,
`fuse_class_probability`, the box-delta maps, `dihedral_views`); host copies: one read of the window corners per
frame (Python slicing of the crops).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..classes import NUM_CLASSES
from ..data.image import to_float_image
from ..tiling.boxes import check_boxes, clip_boxes, top_score_indices
from ..validation import check_bool, check_choice, check_fraction, check_int, check_number
from .factory import DetectorConfig
from .verify import zoom_windows

__all__ = ["RescorerConfig", "CandidateClassifier", "CandidateRescorer", "candidate_crops", "box_log_side",
           "fuse_class_probability", "resolve_rescorer", "auto_rescorer", "is_shipped_detector", "rescorer_from_name",
           "check_rescorer_name", "describe_rescorer", "RESCORER_NAMES", "default_rescorer_path", "save_rescorer",
           "load_rescorer", "rescorer_from_checkpoint", "RESCORER_FORMAT", "PROBABILITIES",
           "DEFAULT_MIN_SCORE", "dihedral_views", "VIEWS", "candidate_windows", "encode_box_deltas",
           "decode_box_deltas", "dihedral_box_deltas", "mirror_x_deltas", "mirror_y_deltas", "transpose_deltas"]

#: `CandidateRescorer(probability=...)` choices.
PROBABILITIES = ("class", "object")
#: `format` of a rescorer checkpoint (`maritime_sod.checkpoint_io`).
RESCORER_FORMAT = "maritime_sod.rescorer"
#: the names a command-line `--rescorer` takes besides a checkpoint path (`rescorer_from_name`).
RESCORER_NAMES = ("auto", "none", "default")
#: `CandidateRescorer(min_score=...)` by default (and of checkpoints that store none): with the shipped weight
#: 0.35 and thresholds 0.627 / 0.56 (operating / track; round 12's: 0.25 and 0.442) the boxes above them are
#: those of 0 exactly (up to 0.323 they would be), at a fraction of the crops where boxes go down to 0.1
#: (tracking). Chosen on the validation frames and flights against 0 and 0.1 (`maritime_sod/weights/README.md`,
#: "The rescorer by default").
DEFAULT_MIN_SCORE = 0.2
#: the box head's view of the last conv stage: a BOX_GRID x BOX_GRID average of it (`RescorerConfig.box_head`)
BOX_GRID = 4
#: `CandidateRescorer(views=...)` choices: how many of a crop's eight dihedral views (`dihedral_views`) the
#: classifier's probabilities are averaged over.
VIEWS = (1, 2, 4, 8)
_VERSION = 1

Result = Dict[str, Tensor]


@dataclass(frozen=True)
class RescorerConfig:
    """What a `CandidateClassifier` looks at and how it is built (stored in its checkpoint).

    Attributes:
        crop_size: side of the classifier's input in pixels (>= 8, a multiple of 4).
        context: a candidate's window is `context` times its long side (>= 1).
        min_window: the smallest window side in frame pixels (>= 1): few-pixel boxes keep some sea around them.
        widths: channels of the three conv stages (two 3x3 convs each, 2x2 max-pool between stages).
        hidden: width of the hidden layer of the head.
        num_classes: outputs: background (index 0, the dataset's "ignored" id) and one per class id 1..
        box_head: also regress each candidate's box (`CandidateClassifier.predict`): four offsets of its corners
            in units of its window (`encode_box_deltas`), applied by `CandidateRescorer` (`refine_boxes`).
    """

    crop_size: int = 32
    context: float = 2.0
    min_window: int = 12
    widths: Tuple[int, int, int] = (24, 48, 96)
    hidden: int = 64
    num_classes: int = NUM_CLASSES
    box_head: bool = False

    def __post_init__(self) -> None:
        check_int("crop_size", self.crop_size, minimum=8)
        if self.crop_size % 4:
            raise ValueError(f"crop_size: expected a multiple of 4, got {self.crop_size}")
        check_number("context", self.context, 1.0)
        check_int("min_window", self.min_window, minimum=1)
        if len(self.widths) != 3:
            raise ValueError(f"widths: expected 3 stage widths, got {list(self.widths)}")
        for w in self.widths:
            check_int("widths", w, minimum=1)
        check_int("hidden", self.hidden, minimum=1)
        check_int("num_classes", self.num_classes, minimum=2)
        check_bool("box_head", self.box_head)

    def to_dict(self) -> Dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RescorerConfig":
        known = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        if "widths" in known:
            known["widths"] = tuple(known["widths"])
        return cls(**known)


def box_log_side(boxes: Tensor) -> Tensor:
    """`log2` of each box's long side in pixels (at least 1 px, so at least 0).

    Args:
        boxes (Tensor[K, 4]): x1, y1, x2, y2 in pixels.

    Returns:
        Tensor[K] float32, on the boxes' device (empty for K = 0).
    """
    b = check_boxes(boxes).float()
    return torch.log2((b[:, 2:] - b[:, :2]).amax(dim=1).clamp(min=1.0))


def candidate_windows(boxes: Tensor, height: int, width: int, context: float = 2.0, min_window: int = 12) -> Tensor:
    """The window of the frame each candidate's crop is cut from (`candidate_crops`).

    Args:
        boxes (Tensor[K, 4]): x1, y1, x2, y2 in pixels of a `height` x `width` frame.
        context, min_window: the window side is `max(min_window, ceil(context * long side))` px.

    Returns:
        LongTensor[K, 4]: x1, y1, x2, y2 of each window (`maritime_sod.models.verify.zoom_windows`: cut to the
        frame where it is smaller, centred on the box where the frame allows, else moved inside it).
    """
    return zoom_windows(boxes, height, width, window=min_window, context=context)


def _window_size(windows: Tensor) -> Tensor:
    w = (windows[:, 2:] - windows[:, :2]).float().clamp(min=1.0)
    return torch.cat([w, w], dim=1)


def encode_box_deltas(boxes: Tensor, targets: Tensor, windows: Tensor) -> Tensor:
    """The box head's regression target: how far each corner of `targets` lies from the candidate's, in units of
    its window's width (x) and height (y).

    Args:
        boxes (Tensor[K, 4]), targets (Tensor[K, 4]): x1, y1, x2, y2 in frame pixels (candidate, object).
        windows (Tensor[K, 4]): the candidates' windows (`candidate_windows`).

    Returns:
        Tensor[K, 4] float32: `(targets - boxes) / (window w, h, w, h)`.
    """
    check_boxes(boxes)
    check_boxes(targets)
    return (targets.float() - boxes.float()) / _window_size(windows).to(boxes.device)


def decode_box_deltas(boxes: Tensor, deltas: Tensor, windows: Tensor) -> Tensor:
    """The inverse of `encode_box_deltas`: `boxes + deltas * (window w, h, w, h)`, with x2 >= x1 and y2 >= y1
    (a corner pair that crossed is set to its mean). Returns Tensor[K, 4] float32 in frame pixels."""
    check_boxes(boxes)
    b = boxes.float() + deltas.float() * _window_size(windows).to(boxes.device)
    lo, hi = torch.minimum(b[:, :2], b[:, 2:]), torch.maximum(b[:, :2], b[:, 2:])
    crossed = b[:, :2] > b[:, 2:]
    mid = (b[:, :2] + b[:, 2:]) / 2
    return torch.cat([torch.where(crossed, mid, lo), torch.where(crossed, mid, hi)], dim=1)


def mirror_x_deltas(d: Tensor) -> Tensor:
    """Box deltas (Tensor[K, 4], `encode_box_deltas`) of the crop mirrored left-right (x -> 1 - x)."""
    return torch.stack([-d[:, 2], d[:, 1], -d[:, 0], d[:, 3]], dim=1)


def mirror_y_deltas(d: Tensor) -> Tensor:
    """Box deltas (Tensor[K, 4]) of the crop turned upside down (y -> 1 - y)."""
    return torch.stack([d[:, 0], -d[:, 3], d[:, 2], -d[:, 1]], dim=1)


def transpose_deltas(d: Tensor) -> Tensor:
    """Box deltas (Tensor[K, 4]) of the transposed crop (x <-> y)."""
    return d[:, [1, 0, 3, 2]]


def dihedral_box_deltas(deltas: Tensor, view: int) -> Tensor:
    """Box deltas (`encode_box_deltas`, Tensor[K, 4]) predicted on view `view` (0-7) of `dihedral_views`, mapped
    back to the crop itself.

    The view was made by (in this order) a transpose (views 4-7), a left-right mirror (1, 3, 5, 7) and an
    upside-down flip (2, 3, 6, 7); each is its own inverse, and the deltas undo them in the reverse order.
    Returns Tensor[K, 4] float32."""
    check_int("view", view, minimum=0)
    if view > 7:
        raise ValueError(f"view: expected 0..7, got {view}")
    d = deltas.float()
    if view in (2, 3, 6, 7):
        d = mirror_y_deltas(d)
    if view in (1, 3, 5, 7):
        d = mirror_x_deltas(d)
    if view >= 4:
        d = transpose_deltas(d)
    return d


def candidate_crops(image: Tensor, boxes: Tensor, crop_size: int = 32, context: float = 2.0,
                    min_window: int = 12, windows: Optional[Tensor] = None) -> Tensor:
    """The classifier's view of each candidate: a square window around it, resized to `crop_size`.

    Args:
        image (Tensor[3, H, W]): the frame at its original resolution, uint8 or float in [0, 1].
        boxes (Tensor[K, 4]): x1, y1, x2, y2 in pixels of that frame.
        crop_size: the output side (>= 1).
        context, min_window: the window side is `max(min_window, ceil(context * long side))` px, cut to the
            frame where the frame is smaller, centred on the box where the frame allows, else moved inside it
            (`maritime_sod.models.verify.zoom_windows`).
        windows (LongTensor[K, 4] or None): the boxes' windows when the caller has them already
            (`candidate_windows` with the same `context` and `min_window`); None: computed here.

    Returns:
        Tensor[K, 3, crop_size, crop_size] float32 in [0, 1] on the image's device: bilinear with antialiasing
        (an area average when the window is larger than the crop). K = 0 gives an empty tensor. A uint8 frame on
        a CPU is resized on its uint8 pixels (torch's uint8 kernel, as `ZoomVerifier.crops`; within one level of the
        rounded float result, and a multiple of 1 / 255, as the crops `maritime_sod.models.rescore_train` stores and
        trains on), not on a float copy of each window: a boat's window at low altitude is thousands of pixels a
        side, and its float copy is made only to be shrunk to 32 px. Elsewhere the window is converted first.
    """
    if not isinstance(image, Tensor) or image.ndim != 3 or image.shape[0] != 3:
        raise ValueError(f"image: expected a Tensor[3, H, W], got {getattr(image, 'shape', type(image).__name__)}")
    check_int("crop_size", crop_size, minimum=1)
    check_boxes(boxes)
    h, w = int(image.shape[-2]), int(image.shape[-1])
    if boxes.shape[0] == 0:
        return torch.zeros((0, 3, crop_size, crop_size), dtype=torch.float32, device=image.device)
    if windows is None:
        windows = candidate_windows(boxes, h, w, context=context, min_window=min_window)
    elif tuple(windows.shape) != tuple(boxes.shape):
        raise ValueError(f"windows: expected a Tensor[{boxes.shape[0]}, 4] (one per box), got {tuple(windows.shape)}")
    on_uint8 = image.dtype == torch.uint8 and image.device.type == "cpu"  # uint8 bilinear kernels are CPU-only
    out = []
    for x1, y1, x2, y2 in windows.tolist():  # one host read per frame
        crop = image[:, y1:y2, x1:x2]
        if image.dtype == torch.uint8 and not on_uint8:
            crop = to_float_image(crop)
        out.append(F.interpolate(crop[None] if on_uint8 else crop[None].float(), size=(crop_size, crop_size),
                                 mode="bilinear", align_corners=False, antialias=True)[0])
    if on_uint8:
        return torch.stack(out).to(torch.float32).div_(255.0)  # to_float_image's uint8 conversion, batched
    return torch.stack(out).clamp_(0.0, 1.0)


def dihedral_views(crops: Tensor, views: int = 8) -> Tensor:
    """The first `views` of each crop's eight dihedral views (the rotations by 0, 90, 180, 270 degrees and their
    mirror images): the sea seen from above has no up or left, and the classifier was trained on all eight
    (`maritime_sod.models.rescore_train`'s augmentation).

    Args:
        crops (Tensor[K, C, S, S]): square crops.
        views: 1 (the crops), 2 (+ mirrored left-right), 4 (+ upside down, + both: the 180 degree rotation) or 8
            (+ the four transposed views: the 90 and 270 degree rotations and their mirror images).

    Returns:
        Tensor[views, K, C, S, S] on the crops' device and of their dtype; view 0 is the crops themselves.
    """
    views = check_choice("views", check_int("views", views, minimum=1), VIEWS)
    if not isinstance(crops, Tensor) or crops.ndim != 4 or crops.shape[-1] != crops.shape[-2]:
        got = tuple(crops.shape) if isinstance(crops, Tensor) else type(crops).__name__
        raise ValueError(f"crops: expected a Tensor[K, C, S, S], got {got}")
    out = [crops, crops.flip(-1), crops.flip(-2), crops.flip(-2, -1)][:views]
    if views == 8:
        t = crops.transpose(-2, -1)
        out += [t, t.flip(-1), t.flip(-2), t.flip(-2, -1)]
    return torch.stack(out)


def fuse_class_probability(scores: Tensor, labels: Tensor, probs: Tensor, weight: float = 0.5) -> Tensor:
    """`(1 - weight) * scores + weight * probs[i, labels[i]]`.

    Args:
        scores (Tensor[N]); labels (LongTensor[N]): class ids in [0, C).
        probs (Tensor[N, C]): the classifier's probabilities (index 0: background).
        weight: the classifier's share, in [0, 1].

    Returns:
        Tensor[N] of the scores' dtype.
    """
    weight = check_fraction("weight", weight)
    if probs.ndim != 2 or probs.shape[0] != scores.shape[0] or labels.shape != scores.shape:
        raise ValueError(f"probs: expected a Tensor[N, C] with N = len(scores) = len(labels) = {scores.shape[0]}, "
                         f"got probs {tuple(probs.shape)}, labels {tuple(labels.shape)}")
    if scores.numel() == 0:
        return scores.clone()
    lab = labels.long()
    if int(lab.min()) < 0 or int(lab.max()) >= probs.shape[1]:
        raise ValueError(f"labels: expected class ids in [0, {probs.shape[1]}), got {int(lab.min())}..{int(lab.max())}")
    p = probs.gather(1, lab[:, None])[:, 0].to(scores.dtype)
    return (1.0 - weight) * scores + weight * p


def _stage(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class CandidateClassifier(nn.Module):
    """A small conv net: a candidate's crop and size -> logits of background and each class.

    `forward(crops (Tensor[K, 3, S, S] float in [0, 1]), log_side (Tensor[K]: `box_log_side`)) -> Tensor[K, C]`
    logits (index 0: background). Three stages of two 3x3 conv-BN-ReLU (`config.widths`), 2x2 max-pooling between
    them, global average pooling, the log side appended, a hidden layer, C outputs. With `config.box_head` a
    second head gives four box deltas (`encode_box_deltas`) from a 4 x 4 average of the last stage (where the
    object lies in the crop) and the log side; `predict` returns both.
    """

    def __init__(self, config: Optional[RescorerConfig] = None) -> None:
        super().__init__()
        self.config = config or RescorerConfig()
        w = self.config.widths
        self.features = nn.Sequential(_stage(3, w[0]), nn.MaxPool2d(2), _stage(w[0], w[1]), nn.MaxPool2d(2),
                                      _stage(w[1], w[2]))
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.head = nn.Sequential(nn.Linear(w[2] + 1, self.config.hidden), nn.ReLU(inplace=True),
                                  nn.Linear(self.config.hidden, self.config.num_classes))
        self.box = None
        if self.config.box_head:
            # where the object lies in the crop: a 4 x 4 grid of the last stage (a global average has no position)
            self.box_pool = nn.AdaptiveAvgPool2d(BOX_GRID)
            self.box = nn.Sequential(nn.Linear(w[2] * BOX_GRID ** 2 + 1, self.config.hidden), nn.ReLU(inplace=True),
                                     nn.Linear(self.config.hidden, 4))
            nn.init.zeros_(self.box[-1].weight)  # starts at "the candidate's box"
            nn.init.zeros_(self.box[-1].bias)
        norm = DetectorConfig()  # the detector's input normalisation (ImageNet statistics)
        self.register_buffer("mean", torch.tensor(norm.image_mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(norm.image_std).view(1, 3, 1, 1), persistent=False)

    def _feature_map(self, crops: Tensor) -> Tensor:
        s = self.config.crop_size
        if crops.ndim != 4 or tuple(crops.shape[1:]) != (3, s, s):
            raise ValueError(f"crops: expected a Tensor[K, 3, {s}, {s}], got {tuple(crops.shape)}")
        return self.features((crops.float() - self.mean) / self.std)

    def _with_side(self, z: Tensor, log_side: Tensor) -> Tensor:
        if log_side.shape != z.shape[:1]:
            raise ValueError(f"log_side: expected a Tensor[{z.shape[0]}], got {tuple(log_side.shape)}")
        return torch.cat([z, ((log_side.float() - 4.0) / 2.0)[:, None]], dim=1)

    def _logits(self, f: Tensor, log_side: Tensor) -> Tensor:
        return self.head(self._with_side(self.pool(f).flatten(1), log_side))

    def forward(self, crops: Tensor, log_side: Tensor) -> Tensor:
        return self._logits(self._feature_map(crops), log_side)

    def predict(self, crops: Tensor, log_side: Tensor) -> Tuple[Tensor, Optional[Tensor]]:
        """(logits Tensor[K, C], box deltas Tensor[K, 4] or None without a box head), from one pass of the
        features."""
        if self.box is None:
            return self(crops, log_side), None
        f = self._feature_map(crops)
        return self._logits(f, log_side), self.box(self._with_side(self.box_pool(f).flatten(1), log_side))


class CandidateRescorer(nn.Module):
    """The pipelines' re-scoring stage: `rescorer(images, results) -> results` with new scores.

    Args:
        classifier: a `CandidateClassifier` (in eval mode while it runs).
        weight: the classifier's share of the fused score, in [0, 1] (`fuse_class_probability`).
        max_candidates: the best boxes per frame looked at (by descending score); the others' scores become
            `(1 - weight) * score`, as if the classifier gave them 0, so they stay below every box they were below.
        min_score: only boxes scoring at least this are looked at (in [0, 1]; the others as those beyond
            `max_candidates`). Looked at, a box below it would end below `(1 - weight) * min_score + weight`, so with
            `min_score <= (threshold - weight) / (1 - weight)` the boxes above an operating `threshold` are exactly
            those of `min_score=0`; only the ranking below it changes.
        batch_size: crops per classifier call (>= 1).
        probability: "class" (the default): the fused score uses the probability of the candidate's class;
            "object": of any object (1 - p(background)), for class-agnostic uses such as tracking.
        operating_threshold: the score threshold calibrated for the detector with this rescorer
            (`maritime-sod train-rescorer --val`), or None; the pipelines use it instead of the detector's own
            when the rescorer is on.
        track_threshold: the score a detection needs to start a track in `maritime-sod track`
            (`maritime_sod.video.build_video_detector`), chosen on validation flights and stored with
            `maritime-sod train-rescorer --calibrate CKPT --track-threshold T`, or None (the default): tracks
            start at `operating_threshold`. A tracker continues its tracks with weaker detections, so the score
            that best starts tracks can lie below the still frames' F1 point.
        views: the classifier's probabilities of a candidate are the mean over this many of its crop's dihedral
            views (`dihedral_views`: 1, 2, 4 or 8); each view costs one more classifier input per candidate.
        refine_boxes: with a classifier that has a box head (`RescorerConfig.box_head`), move each looked-at
            box to the one the head regresses (`decode_box_deltas`, cut to the frame; the mean over the views);
            then boxes of one class that now overlap at IoU > `nms_iou` are merged by NMS (the best score kept),
            since boxes of parts of one object become boxes of the whole object. None (the default): whenever the
            classifier has a box head. False: scores only.
        nms_iou: the IoU of that NMS (in (0, 1]).
        refine_min: a looked-at box moves only when the head moves one of its corners by at least this share of
            its window (in [0, 1]; 0: every looked-at box): the head's small corrections of boxes that are right
            already cost the fine localisation (AP at IoU 0.75 and above) more than they gain, its large ones are
            boxes of the visible part of an object grown to the object.
        refine_steps: with `refine_boxes`, how many times a box is regressed (>= 1; 1: once). Each further step
            crops every box the step before moved again, around its new position, and regresses it once more (an
            iterative refinement: a box of a small part of an object sees more of the object from its grown
            window); a moved box's class probabilities are then those of its last crop, which shows the box it
            ends as.

    `images`: the frames at their original resolution (Tensor[3, H, W], uint8 or float in [0, 1]); `results`:
    one dict per frame with `boxes` (Tensor[N, 4] in that frame's pixels), `scores`, `labels`. Returns new dicts
    (other keys kept) with `scores` replaced; boxes, labels and order unchanged unless boxes are refined (then
    the boxes NMS keeps, in descending score order, with every per-box key indexed alike). An `nn.Module`, so the
    pipeline that holds it moves it with `.to(device)`; the crops are cut where the frames are and moved to the
    classifier.
    """

    def __init__(self, classifier: CandidateClassifier, weight: float = 0.5, max_candidates: int = 100,
                 batch_size: int = 256, probability: str = "class",
                 operating_threshold: Optional[float] = None, min_score: float = DEFAULT_MIN_SCORE,
                 views: int = 1, refine_boxes: Optional[bool] = None, nms_iou: float = 0.5,
                 refine_min: float = 0.0, refine_steps: int = 1,
                 track_threshold: Optional[float] = None) -> None:
        super().__init__()
        if not isinstance(classifier, CandidateClassifier):
            raise ValueError(f"classifier: expected a CandidateClassifier, got {type(classifier).__name__}")
        self.classifier = classifier
        self.weight = check_fraction("weight", weight)
        self.max_candidates = check_int("max_candidates", max_candidates, minimum=1)
        self.batch_size = check_int("batch_size", batch_size, minimum=1)
        self.probability = check_choice("probability", probability, PROBABILITIES)
        self.operating_threshold = check_fraction("operating_threshold", operating_threshold, allow_none=True)
        self.track_threshold = check_fraction("track_threshold", track_threshold, allow_none=True)
        self.min_score = check_fraction("min_score", min_score)
        self.views = check_choice("views", check_int("views", views, minimum=1), VIEWS)
        has_head = bool(getattr(classifier.config, "box_head", False))
        if refine_boxes is None:
            refine_boxes = has_head
        check_bool("refine_boxes", refine_boxes)
        if refine_boxes and not has_head:
            raise ValueError("refine_boxes: True needs a classifier with a box head (RescorerConfig(box_head=True)), "
                             "got one without")
        self.refine_boxes = bool(refine_boxes)
        self.nms_iou = check_number("nms_iou", nms_iou, 0.0, 1.0, low_open=True)
        self.refine_min = check_fraction("refine_min", refine_min)
        self.refine_steps = check_int("refine_steps", refine_steps, minimum=1)

    def extra_repr(self) -> str:
        return (f"weight={self.weight}, max_candidates={self.max_candidates}, min_score={self.min_score}, "
                f"probability={self.probability!r}, views={self.views}, refine_boxes={self.refine_boxes}"
                + (f", refine_min={self.refine_min}, refine_steps={self.refine_steps}, nms_iou={self.nms_iou}"
                   if self.refine_boxes else ""))

    def candidates(self, scores: Tensor) -> Tensor:
        """LongTensor[K]: indices of the boxes looked at (score >= `min_score`, the `max_candidates` best, by
        descending score; ties in order of appearance)."""
        return top_score_indices(scores, self.max_candidates, self.min_score)

    def predictions(self, images: Sequence[Tensor], boxes: Sequence[Tensor]
                    ) -> List[Tuple[Tensor, Optional[Tensor]]]:
        """The classifier's view of `boxes[i]` (Tensor[K_i, 4]) of `images[i]`: (probabilities Tensor[K_i, C],
        refined boxes Tensor[K_i, 4] in that frame's pixels, or None when boxes are not refined), each the mean
        over the crop's first `views` dihedral views (the box deltas mapped back from each view,
        `dihedral_box_deltas`)."""
        cfg = self.classifier.config
        device = next(self.classifier.parameters()).device
        windows = [candidate_windows(b, int(im.shape[-2]), int(im.shape[-1]), context=cfg.context,
                                     min_window=cfg.min_window) for im, b in zip(images, boxes)]
        crops = [candidate_crops(im, b, cfg.crop_size, cfg.context, cfg.min_window, windows=win).to(device)
                 for im, b, win in zip(images, boxes, windows)]
        sides = [box_log_side(b).to(device) for b in boxes]
        x, s = torch.cat(crops) if crops else torch.zeros(0), torch.cat(sides) if sides else torch.zeros(0)
        k = len(x)
        if self.views > 1 and k:
            x, s = dihedral_views(x, self.views).flatten(0, 1), s.repeat(self.views)
        was_training = self.classifier.training
        self.classifier.eval()
        try:
            with torch.inference_mode():
                if self.refine_boxes:
                    outs = [self.classifier.predict(x[i:i + self.batch_size], s[i:i + self.batch_size])
                            for i in range(0, len(x), self.batch_size)]
                else:
                    outs = [(self.classifier(x[i:i + self.batch_size], s[i:i + self.batch_size]), None)
                            for i in range(0, len(x), self.batch_size)]
        finally:
            self.classifier.train(was_training)
        probs = (torch.cat([o[0].float().softmax(dim=1) for o in outs]) if outs
                 else torch.zeros((0, cfg.num_classes), device=device))
        deltas = torch.cat([o[1].float() for o in outs]) if outs and self.refine_boxes else None
        if self.views > 1 and k:
            probs = probs.view(self.views, k, -1).mean(dim=0)
            if deltas is not None:
                deltas = torch.stack([dihedral_box_deltas(d, v)
                                      for v, d in enumerate(deltas.view(self.views, k, 4))]).mean(dim=0)
        sizes = [len(b) for b in boxes]
        prob_parts = list(probs.split(sizes))
        if not self.refine_boxes:
            return [(p, None) for p in prob_parts]
        if deltas is None:
            deltas = torch.zeros((0, 4), device=device)
        out = []
        for im, b, win, p, d in zip(images, boxes, windows, prob_parts, deltas.split(sizes)):
            d = d.to(b.device)
            if self.refine_min > 0:  # small corrections left out: the box stays
                d = torch.where(d.abs().amax(dim=1, keepdim=True) >= self.refine_min, d, torch.zeros_like(d))
            refined = clip_boxes(decode_box_deltas(b, d, win), int(im.shape[-2]), int(im.shape[-1]))
            out.append((p, refined.to(b.dtype) if b.is_floating_point() else refined))
        return out

    def probabilities(self, images: Sequence[Tensor], boxes: Sequence[Tensor]) -> List[Tensor]:
        """The classifier's probabilities (Tensor[K_i, C]) for `boxes[i]` (Tensor[K_i, 4]) of `images[i]`: the
        mean over the crop's first `views` dihedral views (`predictions` without the boxes)."""
        return [p for p, _ in self.predictions(images, boxes)]

    def forward(self, images: Sequence[Tensor], results: Sequence[Result]) -> List[Result]:
        if len(images) != len(results):
            raise ValueError(f"results: expected one dict per image ({len(images)}), got {len(results)}")
        if self.weight == 0.0 and not self.refine_boxes:
            return [dict(r) for r in results]
        picks = [self.candidates(r["scores"]) for r in results]
        looked = [r["boxes"][p] for r, p in zip(results, picks)]
        preds = self.predictions(images, looked)
        if self.refine_boxes and self.refine_steps > 1:
            preds = self._refine_again(images, looked, preds)
        out = []
        for r, pick, (p, refined) in zip(results, picks, preds):
            fused = r["scores"] * (1.0 - self.weight)
            if len(pick):
                p = p.to(r["scores"].device)
                if self.probability == "object":  # any object: the complement of background
                    fused[pick] = (1.0 - self.weight) * r["scores"][pick] + self.weight * (1.0 - p[:, 0])
                else:
                    fused[pick] = fuse_class_probability(r["scores"][pick], r["labels"][pick], p, self.weight)
            res = {**r, "scores": fused}
            if refined is not None:
                res = self._merge_refined(res, pick, refined)
            out.append(res)
        return out

    def _refine_again(self, images: Sequence[Tensor], boxes: Sequence[Tensor],
                      preds: List[Tuple[Tensor, Optional[Tensor]]]) -> List[Tuple[Tensor, Optional[Tensor]]]:
        """Steps 2.. of `refine_steps`: the boxes the last step moved, cropped and regressed again (their
        probabilities those of the new crop); the others as they are."""
        probs = [p.clone() for p, _ in preds]
        now = [r.clone() for _, r in preds]
        before = [b.to(r.dtype) for b, (_, r) in zip(boxes, preds)]
        for _ in range(self.refine_steps - 1):
            moved = [(r != b).any(dim=1) for r, b in zip(now, before)]
            if not any(bool(m.any()) for m in moved):
                break
            again = self.predictions(images, [r[m] for r, m in zip(now, moved)])
            before = [r.clone() for r in now]
            for p, r, m, (p2, r2) in zip(probs, now, moved, again):
                p[m.to(p.device)] = p2.to(p.device, p.dtype)
                r[m] = r2.to(r.dtype)
        return list(zip(probs, now))

    def _merge_refined(self, res: Result, pick: Tensor, refined: Tensor) -> Result:
        """`res` with the looked-at boxes `pick` moved to `refined`, then class-wise NMS at `nms_iou`."""
        from torchvision.ops import batched_nms

        boxes = res["boxes"].clone()
        boxes[pick] = refined.to(device=boxes.device, dtype=boxes.dtype)
        n = int(boxes.shape[0])
        keep = batched_nms(boxes.float(), res["scores"].float(), res["labels"], self.nms_iou)
        merged = {}
        for key, v in res.items():
            if key == "boxes":
                merged[key] = boxes[keep]
            elif isinstance(v, Tensor) and v.ndim >= 1 and int(v.shape[0]) == n:
                merged[key] = v[keep]
            else:
                merged[key] = v
        return merged


def default_rescorer_path() -> Path:
    """The shipped rescorer weights, `maritime_sod/weights/rescorer.pt`."""
    return Path(__file__).resolve().parent.parent / "weights" / "rescorer.pt"


def save_rescorer(path: Union[str, Path], rescorer: CandidateRescorer,
                  meta: Optional[Mapping[str, Any]] = None) -> Path:
    """Write `rescorer` (its classifier's config and weights, `weight`, `probability`, `operating_threshold`,
    `track_threshold`, `min_score`, `views`, `refine_boxes`, `nms_iou`, `refine_min`, `refine_steps`) to `path`
    (temporary name, then rename)."""
    from ..checkpoint_io import write_checkpoint

    net = rescorer.classifier
    blob = {"format": RESCORER_FORMAT, "version": _VERSION, "config": net.config.to_dict(),
            "weight": float(rescorer.weight), "probability": rescorer.probability,
            "operating_threshold": rescorer.operating_threshold, "track_threshold": rescorer.track_threshold,
            "min_score": float(rescorer.min_score),
            "views": int(rescorer.views), "refine_boxes": bool(rescorer.refine_boxes),
            "nms_iou": float(rescorer.nms_iou), "refine_min": float(rescorer.refine_min),
            "refine_steps": int(rescorer.refine_steps),
            "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()}, "meta": dict(meta or {})}
    return write_checkpoint(Path(path), blob)


def load_rescorer(path: Union[str, Path, None] = None, device: Union[str, torch.device, None] = None,
                  **overrides: Any) -> CandidateRescorer:
    """A `CandidateRescorer` from a checkpoint of `save_rescorer` (None: the shipped one); `overrides`: the
    rescorer's arguments (`weight`, `max_candidates`, `min_score`, `batch_size`, `probability`,
    `operating_threshold`, `track_threshold`, `views`, `refine_boxes`, `nms_iou`, `refine_min`, `refine_steps`)
    instead of the stored ones (a checkpoint that stores no `views` or `refine_steps` has 1; no `refine_boxes`:
    whenever its classifier has a box head; no `track_threshold`: None)."""
    from ..checkpoint_io import read_checkpoint

    path = default_rescorer_path() if path is None else Path(path)
    blob = read_checkpoint(path, RESCORER_FORMAT, label=f"rescorer checkpoint {str(path)!r}")
    return rescorer_from_checkpoint(blob, device, **overrides)


def rescorer_from_checkpoint(blob: Mapping[str, Any], device: Union[str, torch.device, None] = None,
                             **overrides: Any) -> CandidateRescorer:
    """`load_rescorer` of a checkpoint already read (`maritime_sod.checkpoint_io.read_checkpoint` with
    `RESCORER_FORMAT`), for a caller that also needs its other keys (its `meta`)."""
    classifier = CandidateClassifier(RescorerConfig.from_dict(blob["config"]))
    classifier.load_state_dict(blob["state_dict"])
    classifier.to(torch.device("cpu") if device is None else torch.device(device)).eval()
    options = {"weight": float(blob.get("weight", 0.5)), "probability": blob.get("probability", "class"),
               "operating_threshold": blob.get("operating_threshold"), "track_threshold": blob.get("track_threshold"),
               "min_score": float(blob.get("min_score", DEFAULT_MIN_SCORE)), "views": int(blob.get("views", 1)),
               "refine_boxes": blob.get("refine_boxes"), "nms_iou": float(blob.get("nms_iou", 0.5)),
               "refine_min": float(blob.get("refine_min", 0.0)), "refine_steps": int(blob.get("refine_steps", 1)),
               **overrides}
    return CandidateRescorer(classifier, **options)


def is_shipped_detector(weights: object) -> bool:
    """Whether `weights` (a detector checkpoint path, None for the shipped one, or a built model) is the shipped
    detector `maritime_sod/weights/detector.pt`, the one the shipped rescorer was trained on: that file, or a
    byte-identical copy of it (compared only when the sizes match; a fine-tuned or re-saved checkpoint is another
    detector). A built model: False, it cannot be told."""
    import filecmp

    from .checkpoint import default_weights_path

    if weights is None:
        return True
    if not isinstance(weights, (str, Path)):
        return False
    path, shipped = Path(weights), default_weights_path()
    try:
        if path.resolve() == shipped.resolve():
            return True
        return (path.is_file() and path.stat().st_size == shipped.stat().st_size
                and filecmp.cmp(path, shipped, shallow=False))
    except OSError:
        return False


def auto_rescorer(rescorer: object, weights: object = None) -> object:
    """The assembled pipelines' `rescorer` argument with "auto" (their default) resolved against the detector:
    "auto" -> "default" (the shipped rescorer) when `weights` is the shipped detector (`is_shipped_detector`: it
    was trained on that detector's candidates and calibrated with it), else None (off: it would be paired with a
    detector it has never seen); any other value unchanged."""
    if isinstance(rescorer, str) and rescorer == "auto":
        return "default" if is_shipped_detector(weights) else None
    return rescorer


def rescorer_from_name(value: Optional[str], weights: object = None) -> Optional[CandidateRescorer]:
    """The rescorer a command-line value names, for the detector `weights`: "none" (or None) -> off, "auto" ->
    `auto_rescorer`, "default" -> the shipped one, else a checkpoint path (FileNotFoundError when there is no
    such file)."""
    check_rescorer_name(value)
    if value is None or value == "none":
        return None
    return resolve_rescorer(auto_rescorer(value, weights))


def check_rescorer_name(value: Optional[str]) -> None:
    """FileNotFoundError unless `value` is None, "auto", "none", "default" or an existing file (checked before
    any work by the commands)."""
    if value is not None and value not in RESCORER_NAMES and not Path(value).is_file():
        raise FileNotFoundError(f"no such file {value!r} (expected auto, none, default or a checkpoint of "
                                "maritime-sod train-rescorer)")


#: `describe_rescorer`'s record of "auto" with a detector other than the shipped one
AUTO_OFF = "off (auto: the detector is not the shipped one)"


def describe_rescorer(value: Optional[str], rescorer: Optional[CandidateRescorer]) -> str:
    """What a command-line `value` turned on, for run records and summaries: "off" ("off (auto: ...)" when "auto"
    turned it off because the detector is not the shipped one), "shipped" (the shipped rescorer, by "auto" or
    "default") or the checkpoint path."""
    if rescorer is None:
        return AUTO_OFF if value == "auto" else "off"
    return "shipped" if value in ("auto", "default") else str(value)


def resolve_rescorer(rescorer: object) -> Optional[CandidateRescorer]:
    """The `rescorer` argument of the pipelines: "default" -> the shipped rescorer (`load_rescorer()`), None /
    False -> off, a `CandidateRescorer` as it is, a path -> `load_rescorer(path)`. "auto" is resolved first
    against the detector (`auto_rescorer`), by the functions that know it."""
    if rescorer is None or rescorer is False:
        return None
    if isinstance(rescorer, str) and rescorer == "auto":
        raise ValueError("rescorer: 'auto' depends on the detector; resolve it with auto_rescorer(rescorer, weights) "
                         "(build_field_detector and build_video_detector do), or pass 'default', None, a "
                         "CandidateRescorer or a checkpoint path")
    if isinstance(rescorer, str) and rescorer == "default":
        return load_rescorer()
    if isinstance(rescorer, CandidateRescorer):
        return rescorer
    if isinstance(rescorer, (str, Path)):
        return load_rescorer(rescorer)
    raise ValueError(f"rescorer: expected 'default', None, a CandidateRescorer or a checkpoint path, got {rescorer!r}")
