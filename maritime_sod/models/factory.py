"""Detector factory: small-object FCOS detectors built from scratch, with a preset registry.

Every model returned here is a :class:`SmallObjectFCOS`, a :class:`torchvision.models.detection.FCOS` whose
only changes are how a location's score combines its class and centerness outputs and a faster final NMS that
keeps the same boxes (`maritime_sod.tiling.boxes.batched_nms_topk`; the torchvision detection
interface: ``model(list of Tensor[3, h, w] in [0, 1])`` in eval mode returns a list of dicts with ``boxes``
(Tensor[K, 4] x1, y1, x2, y2 in absolute pixels of the input), ``scores`` (Tensor[K]) and ``labels``
(LongTensor[K])), set up for tiny objects:

* a tiny conv-BN-ReLU backbone (``"tiny"``) or a truncated torchvision ResNet-18 (``"resnet18"``), random init,
  nothing downloaded;
* an FPN whose finest level has stride 4 (swimmers are 4-30 px), anchor sizes equal to the strides (FCOS
  regression ranges 0-4s, 4s-8s, ... per level);
* a lean FCOS head (fewer channels and convs than torchvision's 256 x 4, which is far too slow at stride 4);
* :class:`NativeScaleTransform`: normalisation (mean/std) stays in the model, but images are *never resized*
  (torchvision's transform would upsample a 640 px tile to 800 px otherwise).
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import asdict, dataclass, fields, replace
from functools import partial
from typing import Any, Dict, List, Optional, Tuple

import torch
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval
from torchvision.models.detection import FCOS
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.fcos import FCOSClassificationHead, FCOSHead, FCOSRegressionHead
from torchvision.models.detection.transform import GeneralizedRCNNTransform
from torchvision.ops.feature_pyramid_network import FeaturePyramidNetwork

from ..classes import NUM_CLASSES
from ..registry import Registry
from ..tiling.boxes import batched_nms_topk, clip_boxes
from ..validation import check_fraction

__all__ = [
    "DetectorConfig",
    "DETECTOR_PRESETS",
    "get_detector_config",
    "build_detector",
    "fold_batchnorm",
    "NativeScaleTransform",
    "TinyBackbone",
    "DEFAULT_PRESET",
    "CLS_LOSSES",
    "quality_focal_loss",
    "fcos_scores",
    "SmallObjectFCOS",
]

#: Preset used when none is named (the CPU-fast one).
DEFAULT_PRESET = "fcos_tiny"


@dataclass(frozen=True)
class DetectorConfig:
    """Configuration of a small-object FCOS detector.

    Attributes:
        backbone: ``"tiny"`` (conv-BN-ReLU stages, CPU-fast) or ``"resnet18"`` (truncated, random init).
        widths: channels of the backbone stages at strides 2, 4, 8, 16, 32 (``"tiny"`` only; a shorter tuple
            stops earlier).
        depths: conv blocks per stage after the strided one (``"tiny"`` only), same length as ``widths``.
        strides: FPN output strides, a subset of (4, 8, 16, 32), finest first.
        fpn_channels: channels of the FPN outputs and of the head.
        head_convs: conv-norm-ReLU layers in each head branch (torchvision's default is 4).
        head_norm_groups: GroupNorm groups in the head (0: BatchNorm).
        center_sampling_radius: FCOS centre-sampling radius, in units of the level stride.
        score_thresh: minimal score kept by post-processing (0.05 for evaluation).
        nms_thresh: IoU threshold of the per-tile NMS.
        detections_per_img: detections kept per input image, i.e. per tile in sliced inference (100, as
            torchvision and the COCO metric's maxDets; a sliced 4K frame still keeps up to 100 per tile before
            merging). 300 gave the same AP and 5x slower merging (``python -m benchmarks.detector_diagnostics``).
        topk_candidates: candidates kept per level before NMS.
        image_mean, image_std: normalisation applied inside the model (inputs stay in [0, 1]).
        channels_last: store the weights in ``torch.channels_last`` memory format, so convolutions run in NHWC
            (faster for these thin layers on CPU, for inference and training alike, see
            ``python -m benchmarks.bench_detector``; outputs are the same up to float rounding).
        cls_loss: classification loss in training: ``"focal"`` (torchvision's FCOS: sigmoid focal loss against
            one-hot targets) or ``"quality_focal"`` (the target of a positive location is the IoU of its decoded
            box with its ground-truth box, `quality_focal_loss`, so a better-placed box learns a higher score).
            Inference is the same either way.
        centerness_weight: ``w`` in a location's score ``sigmoid(cls) ** (1 - w) * sigmoid(ctr) ** w``
            (`fcos_scores`), in [0, 1]; inference only. 0.5 is torchvision's ``sqrt(cls * ctr)``; 0 ranks by the
            class output alone. The centerness target of a box a few pixels wide cannot come near 1 at stride 4
            (no location lies near its centre), so the default product scores such boxes lower than larger ones
            the model is as sure of; 0 was measured and not kept (``maritime_sod/weights/README.md``, "Scoring
            without centerness").
    """

    backbone: str = "tiny"
    widths: Tuple[int, ...] = (16, 32, 64, 96, 128)
    depths: Tuple[int, ...] = (0, 1, 1, 1, 1)
    strides: Tuple[int, ...] = (4, 8, 16, 32)
    fpn_channels: int = 32
    head_convs: int = 1
    head_norm_groups: int = 8
    center_sampling_radius: float = 1.5
    score_thresh: float = 0.05
    nms_thresh: float = 0.6
    detections_per_img: int = 100
    topk_candidates: int = 1000
    image_mean: Tuple[float, float, float] = (0.485, 0.456, 0.406)
    image_std: Tuple[float, float, float] = (0.229, 0.224, 0.225)
    channels_last: bool = True
    cls_loss: str = "focal"
    centerness_weight: float = 0.5

    def to_dict(self) -> Dict[str, Any]:
        """Plain dict (tuples as lists) for checkpoints / JSON."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


#: Named presets. ``fcos_tiny`` is the CPU default (<= 60 ms per 640 x 640 tile on 2 cores, see
#: ``python -m benchmarks.bench_detector``); ``fcos_small`` trades speed for capacity; ``fcos_resnet18``
#: is meant for GPUs.
DETECTOR_PRESETS: Registry = Registry("detector preset", arg="name", items={
    "fcos_tiny": DetectorConfig(),
    "fcos_small": DetectorConfig(
        widths=(24, 48, 96, 160, 192), depths=(0, 1, 2, 2, 1), fpn_channels=48, head_convs=2,
        head_norm_groups=8,
    ),
    "fcos_resnet18": DetectorConfig(
        backbone="resnet18", strides=(4, 8, 16, 32), fpn_channels=128, head_convs=3, head_norm_groups=32,
    ),
})


def get_detector_config(name: str, **overrides: Any) -> DetectorConfig:
    """The preset ``name`` with fields replaced by ``overrides``.

    Raises:
        ValueError: unknown preset name (the message lists the known ones) or unknown override field.
    """
    DETECTOR_PRESETS.check(name)
    known = {f.name for f in fields(DetectorConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"overrides: expected fields of DetectorConfig {sorted(known)}, got {unknown}")
    cleaned = {k: (tuple(v) if isinstance(v, list) else v) for k, v in overrides.items()}
    cfg = replace(DETECTOR_PRESETS[name], **cleaned)
    if not cfg.strides or not set(cfg.strides) <= {4, 8, 16, 32}:
        raise ValueError(f"strides: expected a subset of [4, 8, 16, 32], got {list(cfg.strides)}")
    if cfg.cls_loss not in CLS_LOSSES:
        raise ValueError(f"cls_loss: expected one of {list(CLS_LOSSES)}, got {cfg.cls_loss!r}")
    _check_centerness_weight(cfg.centerness_weight)
    return cfg


def _check_centerness_weight(value: Any) -> float:
    return check_fraction("centerness_weight", value, what="a number in [0, 1]")


def fcos_scores(cls_logits: Tensor, ctr_logits: Tensor, centerness_weight: float = 0.5) -> Tensor:
    """Scores of FCOS locations: ``sigmoid(cls) ** (1 - w) * sigmoid(ctr) ** w`` with ``w = centerness_weight``.

    Args:
        cls_logits (Tensor[..., C]): class logits per location.
        ctr_logits (Tensor[..., 1]): centerness logit per location (broadcast over the classes).
        centerness_weight: ``w`` in [0, 1]; 0.5 gives torchvision's ``sqrt(sigmoid(cls) * sigmoid(ctr))``
            (computed that way, so the result is torchvision's to the bit), 0 the class probability alone.

    Returns:
        Tensor[..., C] in [0, 1].
    """
    w = float(centerness_weight)
    if w == 0.5:
        return torch.sqrt(torch.sigmoid(cls_logits) * torch.sigmoid(ctr_logits))
    return ((1.0 - w) * nn.functional.logsigmoid(cls_logits) + w * nn.functional.logsigmoid(ctr_logits)).exp()


class SmallObjectFCOS(FCOS):
    """torchvision's :class:`FCOS` with the location score of `fcos_scores` (``centerness_weight``, default 0.5:
    torchvision's own). Training and everything else are torchvision's.

    ``centerness_weight`` is a checked attribute (a ValueError unless a number in [0, 1]):
    `load_detector(..., centerness_weight=w)` or setting it on a built model changes how the next calls score.
    """

    def __init__(self, *args: Any, centerness_weight: float = 0.5, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.centerness_weight = centerness_weight

    @property
    def centerness_weight(self) -> float:
        return self._centerness_weight

    @centerness_weight.setter
    def centerness_weight(self, value: float) -> None:
        self._centerness_weight = _check_centerness_weight(value)

    def postprocess_detections(self, head_outputs: Dict[str, List[Tensor]], anchors: List[List[Tensor]],
                               image_shapes: List[Tuple[int, int]]) -> List[Dict[str, Tensor]]:
        """torchvision's FCOS post-processing, per image: the locations' `fcos_scores` above `score_thresh`, the
        `topk_candidates` best per level, decoded and clipped to the image, then class-wise NMS at `nms_thresh`
        keeping the `detections_per_img` best. The NMS is `maritime_sod.tiling.boxes.batched_nms_topk`, which
        returns torchvision's first boxes from the best-scoring candidates only (the same boxes, several times
        faster on thousands of candidates); with ``w = 0.5`` the scores are torchvision's to the bit.

        Args:
            head_outputs: "cls_logits" (Tensor[B, A_l, C] per level), "bbox_regression" (Tensor[B, A_l, 4]),
                "bbox_ctrness" (Tensor[B, A_l, 1]), the head's outputs split by level.
            anchors: per image, the anchors of each level (Tensor[A_l, 4]).
            image_shapes: (h, w) of each image.
        """
        w = self.centerness_weight
        levels = list(zip(head_outputs["cls_logits"], head_outputs["bbox_regression"], head_outputs["bbox_ctrness"]))
        detections: List[Dict[str, Tensor]] = []
        for index, (height, width) in enumerate(image_shapes):
            boxes, scores, labels = [], [], []
            for (logits, regression, ctrness), level_anchors in zip(levels, anchors[index]):
                num_classes = logits.shape[-1]
                level_scores = fcos_scores(logits[index], ctrness[index], w).flatten()
                candidates = torch.nonzero(level_scores > self.score_thresh).flatten()
                top_scores, order = level_scores[candidates].topk(min(self.topk_candidates, candidates.numel()))
                candidates = candidates[order]
                location = torch.div(candidates, num_classes, rounding_mode="floor")
                decoded = self.box_coder.decode(regression[index][location], level_anchors[location])
                boxes.append(clip_boxes(decoded, int(height), int(width)))
                scores.append(top_scores)
                labels.append(candidates % num_classes)
            boxes_i, scores_i, labels_i = torch.cat(boxes), torch.cat(scores), torch.cat(labels)
            keep = batched_nms_topk(boxes_i, scores_i, labels_i, self.nms_thresh, int(self.detections_per_img))
            detections.append({"boxes": boxes_i[keep], "scores": scores_i[keep], "labels": labels_i[keep]})
        return detections


class NativeScaleTransform(GeneralizedRCNNTransform):
    """torchvision's detection transform without any resizing: normalise, pad to ``size_divisible``, batch.

    Boxes come back in the input's own pixel coordinates; ``min_size``/``max_size`` are ignored.
    """

    def __init__(self, image_mean: List[float], image_std: List[float], size_divisible: int = 32) -> None:
        super().__init__(min_size=1, max_size=1 << 30, image_mean=image_mean, image_std=image_std,
                         size_divisible=size_divisible)

    def resize(self, image: Tensor, target: Optional[Dict[str, Tensor]] = None):  # type: ignore[override]
        """Identity: tiles reach the network at their native scale."""
        return image, target

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}(mean={list(self.image_mean)}, std={list(self.image_std)}, "
                f"size_divisible={self.size_divisible}, no resizing)")


def _conv_bn_relu(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


class _Residual(nn.Module):
    """x + conv-BN(ReLU(conv-BN(x))), then ReLU (a ResNet basic block of constant width)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(channels, channels, 3, 1, 1, bias=False), nn.BatchNorm2d(channels), nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, 1, 1, bias=False), nn.BatchNorm2d(channels),
        )
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.act(x + self.body(x))


class TinyBackbone(nn.Module):
    """Conv-BN-ReLU stages at strides 2, 4, 8, ... (one strided conv + ``depth`` residual blocks each).

    Args:
        widths: channels per stage.
        depths: residual blocks per stage (after its strided conv).

    ``forward(x: Tensor[B, 3, H, W]) -> dict[str(stride), Tensor[B, C_s, H/s, W/s]]`` for strides >= 4.
    """

    def __init__(self, widths: Tuple[int, ...], depths: Tuple[int, ...]) -> None:
        super().__init__()
        if len(widths) != len(depths) or len(widths) < 2:
            raise ValueError(f"widths/depths: expected equal lengths >= 2, got {widths} and {depths}")
        stages, cin = [], 3
        for w, d in zip(widths, depths):
            stages.append(nn.Sequential(_conv_bn_relu(cin, w, 2), *[_Residual(w) for _ in range(d)]))
            cin = w
        self.stages = nn.ModuleList(stages)
        self.channels = {2 ** (i + 1): w for i, w in enumerate(widths)}

    def forward(self, x: Tensor) -> Dict[int, Tensor]:
        out: Dict[int, Tensor] = {}
        for i, stage in enumerate(self.stages):
            x = stage(x)
            out[2 ** (i + 1)] = x
        return out


class _ResNet18Trunk(nn.Module):
    """torchvision ResNet-18 (``weights=None``) trunk returning strides 4, 8, 16, 32."""

    def __init__(self) -> None:
        super().__init__()
        from torchvision.models import resnet18

        r = resnet18(weights=None)
        self.stem = nn.Sequential(r.conv1, r.bn1, r.relu, r.maxpool)
        self.layers = nn.ModuleList([r.layer1, r.layer2, r.layer3, r.layer4])
        self.channels = {4: 64, 8: 128, 16: 256, 32: 512}

    def forward(self, x: Tensor) -> Dict[int, Tensor]:
        x = self.stem(x)
        out: Dict[int, Tensor] = {}
        for i, layer in enumerate(self.layers):
            x = layer(x)
            out[4 * 2 ** i] = x
        return out


class _BackboneWithFPN(nn.Module):
    """Trunk + torchvision FPN on the chosen strides; ``out_channels`` as torchvision detection expects."""

    def __init__(self, trunk: nn.Module, strides: Tuple[int, ...], out_channels: int) -> None:
        super().__init__()
        missing = [s for s in strides if s not in trunk.channels]
        if missing:
            raise ValueError(f"strides: expected a subset of {sorted(trunk.channels)}, got {list(strides)}")
        self.trunk = trunk
        self.strides = tuple(strides)
        self.fpn = FeaturePyramidNetwork([trunk.channels[s] for s in strides], out_channels)
        self.out_channels = out_channels

    def forward(self, x: Tensor) -> "OrderedDict[str, Tensor]":
        feats = self.trunk(x)
        return self.fpn(OrderedDict((str(s), feats[s]) for s in self.strides))


#: Classification losses of `DetectorConfig.cls_loss`.
CLS_LOSSES = ("focal", "quality_focal")


def quality_focal_loss(logits: Tensor, targets: Tensor, beta: float = 2.0) -> Tensor:
    """Quality focal loss (Li et al., Generalized Focal Loss, NeurIPS 2020), summed.

    ``BCE(sigmoid(x), y) * |y - sigmoid(x)| ** beta`` per element: the soft target y in [0, 1] is the localisation
    quality (IoU) of a positive location for its class and 0 elsewhere; the factor focuses the loss on the
    elements whose score is far from their target, as the focal loss does for one-hot targets.

    Args:
        logits (Tensor[..., C]), targets (Tensor[..., C]) in [0, 1], same shape.
        beta: focusing exponent (2, the paper's).

    Returns:
        Tensor[]: the sum over all elements.
    """
    p = logits.sigmoid()
    bce = nn.functional.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    return (bce * (targets - p).abs().pow(beta)).sum()


class LeanFCOSHead(FCOSHead):
    """torchvision's :class:`FCOSHead` with a configurable depth and normalisation, and with ``cls_loss=
    "quality_focal"`` an IoU-valued classification target (`DetectorConfig.cls_loss`)."""

    def __init__(self, in_channels: int, num_classes: int, num_convs: int, norm_groups: int,
                 cls_loss: str = "focal") -> None:
        nn.Module.__init__(self)
        self.cls_loss = cls_loss
        norm = partial(nn.GroupNorm, norm_groups) if norm_groups > 0 else nn.BatchNorm2d
        from torchvision.models.detection import _utils as det_utils

        self.box_coder = det_utils.BoxLinearCoder(normalize_by_size=True)
        self.classification_head = FCOSClassificationHead(in_channels, 1, num_classes, num_convs, norm_layer=norm)
        self.regression_head = FCOSRegressionHead(in_channels, 1, num_convs, norm_layer=norm)

    def compute_loss(self, targets: List[Dict[str, Tensor]], head_outputs: Dict[str, Tensor],
                     anchors: List[Tensor], matched_idxs: List[Tensor]) -> Dict[str, Tensor]:
        """torchvision's FCOS losses; with ``cls_loss="quality_focal"`` the classification term is
        `quality_focal_loss` with the IoU of each positive location's decoded box (detached) as its target."""
        losses = super().compute_loss(targets, head_outputs, anchors, matched_idxs)
        if self.cls_loss == "focal":
            return losses
        from ..tiling.boxes import broadcast_metric

        cls_logits, regression = head_outputs["cls_logits"], head_outputs["bbox_regression"]  # [N, HWA, C/4]
        quality = torch.zeros_like(cls_logits)
        num_foreground = 0
        for i, (t, m) in enumerate(zip(targets, matched_idxs)):
            fg = (m >= 0).nonzero().squeeze(1)
            num_foreground += int(fg.numel())
            if fg.numel() == 0:
                continue
            gt = t["boxes"][m[fg]]
            pred = self.box_coder.decode(regression[i, fg], anchors[i][fg]).detach()
            iou = broadcast_metric(pred.float(), gt.float(), "iou").clamp(0.0, 1.0).to(quality.dtype)
            quality[i, fg, t["labels"][m[fg]]] = iou
        losses["classification"] = quality_focal_loss(cls_logits, quality) / max(1, num_foreground)
        return losses


def build_detector(name: str = DEFAULT_PRESET, num_classes: int = NUM_CLASSES, **overrides: Any) -> FCOS:
    """Build a randomly initialised small-object FCOS detector.

    Args:
        name: a key of :data:`DETECTOR_PRESETS` (``"fcos_tiny"``, ``"fcos_small"``, ``"fcos_resnet18"``).
        num_classes: logits per location, background id 0 included (torchvision convention); 6 for the
            SeaDronesSee classes of :mod:`maritime_sod.classes`.
        **overrides: fields of :class:`DetectorConfig` to change (e.g. ``score_thresh=0.3``).

    Returns:
        A :class:`SmallObjectFCOS` (a :class:`torchvision.models.detection.FCOS`) with a
        :class:`NativeScaleTransform`; its
        ``maritime_sod_config`` attribute holds ``{"preset", "num_classes", "overrides"}`` for checkpoints.
    """
    if not isinstance(num_classes, int) or num_classes < 2:
        raise ValueError(f"num_classes: expected an int >= 2, got {num_classes!r}")
    cfg = get_detector_config(name, **overrides)
    if cfg.backbone == "tiny":
        n_stages = max(int(s).bit_length() - 1 for s in cfg.strides)  # stride 2**n needs n stages
        if min(len(cfg.widths), len(cfg.depths)) < n_stages:
            raise ValueError(f"widths/depths: expected at least {n_stages} stages for strides {list(cfg.strides)}, "
                             f"got {len(cfg.widths)} and {len(cfg.depths)}")
        trunk: nn.Module = TinyBackbone(tuple(cfg.widths)[:n_stages], tuple(cfg.depths)[:n_stages])
    elif cfg.backbone == "resnet18":
        trunk = _ResNet18Trunk()
    else:
        raise ValueError(f"backbone: expected 'tiny' or 'resnet18', got {cfg.backbone!r}")
    strides = tuple(sorted(cfg.strides))
    backbone = _BackboneWithFPN(trunk, strides, cfg.fpn_channels)
    anchor_gen = AnchorGenerator(tuple((s,) for s in strides), ((1.0,),) * len(strides))
    head = LeanFCOSHead(cfg.fpn_channels, num_classes, cfg.head_convs, cfg.head_norm_groups, cfg.cls_loss)
    model = SmallObjectFCOS(
        backbone,
        num_classes,
        anchor_generator=anchor_gen,
        head=head,
        center_sampling_radius=cfg.center_sampling_radius,
        score_thresh=cfg.score_thresh,
        nms_thresh=cfg.nms_thresh,
        detections_per_img=cfg.detections_per_img,
        topk_candidates=cfg.topk_candidates,
        centerness_weight=cfg.centerness_weight,
    )
    model.transform = NativeScaleTransform(list(cfg.image_mean), list(cfg.image_std), size_divisible=max(strides))
    if cfg.channels_last:
        model = model.to(memory_format=torch.channels_last)
    model.maritime_sod_config = {"preset": name, "num_classes": num_classes, "overrides": dict(overrides)}
    return model


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """Fold every eval-mode `BatchNorm2d` that directly follows a `Conv2d` in an `nn.Sequential` into that conv,
    in place, for inference: the conv gets `weight * g` and `(bias - running_mean) * g + beta` with
    `g = gamma / sqrt(running_var + eps)` per output channel, and the BatchNorm becomes `nn.Identity`. The outputs
    are those of the unfolded model up to float rounding, with one normalisation pass per layer fewer (on this
    project's CPU the gain is within `benchmarks.bench_detector`'s run-to-run noise). GroupNorm (the head's) and
    BatchNorm anywhere else are left as they are.

    The folded model is for inference only: it has no BatchNorm to train and no longer matches its preset's
    state dict, so `maritime_sod.models.save_checkpoint` refuses it (`batchnorm_folded` is set to True); keep
    the checkpoint it was loaded from. The convs keep their memory format (channels-last stays channels-last).

    Args:
        model: any module in eval mode (a BatchNorm in training mode raises ValueError, as a folded one could not
            update its statistics).

    Returns:
        `model` itself, folded.
    """
    if not isinstance(model, nn.Module):
        raise ValueError(f"model: expected a torch.nn.Module, got {type(model).__name__}")
    training = [name for name, m in model.named_modules() if isinstance(m, nn.BatchNorm2d) and m.training]
    if training:
        raise ValueError(f"model: expected eval mode to fold BatchNorm, got {training[0]!r} in training mode "
                         "(call model.eval() first)")
    for seq in [m for m in model.modules() if isinstance(m, nn.Sequential)]:
        children = list(seq.named_children())
        for (a, conv), (b, bn) in zip(children, children[1:]):
            if (isinstance(conv, nn.Conv2d) and not conv.training and isinstance(bn, nn.BatchNorm2d)
                    and bn.track_running_stats and bn.running_var is not None
                    and bn.num_features == conv.out_channels):
                setattr(seq, a, fuse_conv_bn_eval(conv, bn))  # torch's fold; keeps the weight's memory format
                setattr(seq, b, nn.Identity())
    model.batchnorm_folded = True
    return model
