"""What an operator is shown: one box per object, above a threshold chosen on validation data.

`FieldDetector` composes a detector that maps frames to boxes in original pixels (an `AltitudeAwareDetector`, which
applies DSS, slicing, merging, the metric size prior and the zoom verification, or a `TwoStageDetector`) with two operator-level stages:

1. `class_consensus` (maritime_sod.tiling.merge): boxes of different classes on one object (IoU >= `consensus_iou`)
   become one box with the best class, and every class's score is kept in `class_scores` (Tensor[K, C]);
2. the operating threshold: boxes below `score_threshold` are not shown. "auto" reads the threshold stored in the
   checkpoint's meta by `maritime-sod calibrate-detector` (`operating_threshold`), else `FALLBACK_THRESHOLD`.

`build_field_detector(...)` builds the pipeline `maritime-sod detect` runs with its defaults.
"""
from __future__ import annotations

from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

import torch
from torch import Tensor, nn

from ..classes import NUM_CLASSES
from ..tiling.grid import DEFAULT_MAX_STRETCH  # the tile stretch of `detect` / `track` (defined with the tiling)
from ..tiling.merge import class_consensus

__all__ = ["FieldDetector", "build_field_detector", "FALLBACK_THRESHOLD", "DEFAULT_MAX_STRETCH", "DEFAULT_MERGE_IOU",
           "stored_operating_threshold", "tiling_options", "predict_frames", "calibrate_operating_threshold"]

#: Score threshold when a checkpoint stores no operating threshold (the thesis's confidence for sliced inference
#: was 0.4: the setting of its Approach 1 experiments, thesis sections 3.4 and 4.1).
FALLBACK_THRESHOLD: float = 0.4

#: IoU threshold of the NMS that merges the tiles' boxes in `maritime-sod detect`, `maritime-sod track` and the
#: benchmarks' rows (`benchmarks.fps_vs_map.DEFAULT_MERGE`): a box is dropped when it overlaps a better box of its
#: class with IoU > 0.3. Chosen on validation frames, not on a test set: on 60 frames each of the data seeds 8 and 9
#: (never trained on by the shipped weights), the `dss_v2` row of `benchmarks.fps_vs_map` gave swimmer recall at
#: <= 1 false alarm per image 0.711 / 0.682 at 0.3, 0.697 / 0.682 at 0.4 and 0.688 / 0.678 at 0.5 (the earlier
#: default), AP50 0.804 / 0.790, 0.778 / 0.790 and 0.779 / 0.791. Why lower helps: the detector puts a second,
#: smaller box on part of a swimmer (IoU 0.3-0.5 with the whole one), which NMS at 0.5 keeps as a false alarm.
DEFAULT_MERGE_IOU: float = 0.3



def tiling_options(max_stretch: Optional[float], max_tile_side: Optional[int]) -> Dict[str, Any]:
    """The tiling keyword arguments of a pipeline's SlicedDetector: `max_tile_side` as given (None: off);
    `max_stretch` as given, None -> 0 with `max_tile_side` (the covering tiles replace the fitted ones), else
    `DEFAULT_MAX_STRETCH`. A side with a stretch > 0 is the SlicedDetector's error."""
    if max_stretch is None:
        max_stretch = 0.0 if max_tile_side is not None else DEFAULT_MAX_STRETCH
    return {"max_stretch": float(max_stretch), "max_tile_side": max_tile_side}


def stored_operating_threshold(checkpoint: Mapping[str, Any]) -> Optional[float]:
    """The operating threshold a checkpoint dict stores (`meta["operating_threshold"]["threshold"]`), or None."""
    op = (checkpoint.get("meta") or {}).get("operating_threshold")
    if isinstance(op, Mapping) and isinstance(op.get("threshold"), (int, float)):
        return float(op["threshold"])
    return None


class FieldDetector(nn.Module):
    """One box per object above an operating threshold, around any frames -> boxes detector.

    Args:
        detector: callable `detector(images, altitudes=None, metas=None) -> list of dict(boxes, scores, labels)` in
            original pixels (AltitudeAwareDetector, TwoStageDetector).
        score_threshold: boxes below it are dropped after the consensus (float in [0, 1]; None: keep all).
        consensus_iou: IoU at which boxes of different classes are one object; None: no consensus (per-class
            boxes as the detector gives them, no `class_scores`).
        num_classes: columns of `class_scores`.

    `forward(images, altitudes=None, metas=None)` returns one dict per image: `boxes` (Tensor[K, 4] x1, y1, x2, y2
    in original pixels), `scores` (Tensor[K]), `labels` (Tensor[K]) and, with the consensus, `class_scores`
    (Tensor[K, num_classes]).
    """

    def __init__(self, detector: nn.Module, score_threshold: Optional[float] = FALLBACK_THRESHOLD,
                 consensus_iou: Optional[float] = 0.5, num_classes: int = NUM_CLASSES) -> None:
        super().__init__()
        if not callable(detector):
            raise ValueError(f"detector: expected a callable detector, got {type(detector).__name__}")
        for name, v in (("score_threshold", score_threshold), ("consensus_iou", consensus_iou)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0):
                raise ValueError(f"{name}: expected None or a number in [0, 1], got {v!r}")
        self.detector = detector
        self.score_threshold = None if score_threshold is None else float(score_threshold)
        self.consensus_iou = None if consensus_iou is None else float(consensus_iou)
        self.num_classes = int(num_classes)

    def extra_repr(self) -> str:
        return f"score_threshold={self.score_threshold}, consensus_iou={self.consensus_iou}"

    def postprocess(self, prediction: Mapping[str, Tensor]) -> Dict[str, Tensor]:
        """The two operator stages on one image's prediction dict."""
        boxes, scores, labels = prediction["boxes"], prediction["scores"], prediction["labels"]
        out: Dict[str, Tensor] = {}
        if self.consensus_iou is not None:
            boxes, scores, labels, class_scores = class_consensus(boxes, scores, labels, self.num_classes,
                                                                  self.consensus_iou)
            out["class_scores"] = class_scores
        if self.score_threshold is not None:
            keep = scores >= self.score_threshold
            boxes, scores, labels = boxes[keep], scores[keep], labels[keep]
            if "class_scores" in out:
                out["class_scores"] = out["class_scores"][keep]
        out.update(boxes=boxes, scores=scores, labels=labels)
        return out

    @torch.inference_mode()
    def forward(self, images: Any, altitudes: Optional[Sequence[Optional[float]]] = None,
                metas: Optional[Sequence[Optional[Mapping[str, Any]]]] = None) -> List[Dict[str, Tensor]]:
        raw = self.detector(images, altitudes=altitudes, metas=metas)
        return [self.postprocess(p) for p in raw]


def build_field_detector(weights: Optional[Any] = None, device: Optional[Union[str, torch.device]] = None,
                         policy: Any = "dss_v2", camera: Any = None, size_prior: Any = "default",
                         score_threshold: Union[str, float, None] = "auto", consensus_iou: Optional[float] = 0.5,
                         tile_size: int = 640, overlap: float = 0.2, batch_size: Optional[int] = None,
                         merge: str = "nms",
                         match_metric: Optional[str] = None, match_threshold: float = DEFAULT_MERGE_IOU,
                         full_image_pass: bool = False, two_stage: Optional[str] = None,
                         two_stage_options: Optional[Mapping[str, Any]] = None,
                         max_stretch: Optional[float] = None, verifier: Any = "default",
                         max_tile_side: Optional[int] = None, rescorer: Any = "auto") -> FieldDetector:
    """The pipeline of `maritime-sod detect` (its defaults are these defaults).

    Args:
        weights: a detector checkpoint path (None: the shipped weights; loaded with its BatchNorm folded into the
            convs, `maritime_sod.models.factory.fold_batchnorm`) or an already built torchvision-style model (used
            as it is; then "auto" thresholds fall back to `FALLBACK_THRESHOLD`).
        policy, camera, size_prior, verifier, rescorer: as in AltitudeAwareDetector (`verifier`: the zoom
            verification, `maritime_sod.models.verify.ZoomVerifier`; None: off; `rescorer`: the candidate
            classifier, `maritime_sod.models.rescore.CandidateRescorer`; "auto" (the default): the shipped one
            when `weights` is the shipped detector, else off (`maritime_sod.models.rescore.auto_rescorer`);
            None: off).
        score_threshold: "auto" (the calibrated operating threshold: the rescorer's when a rescorer is on and
            stores one, else the checkpoint's, else `FALLBACK_THRESHOLD`), a number, or None (keep every box the
            model returns).
        consensus_iou: as in FieldDetector.
        tile_size, overlap, batch_size, merge, match_metric, match_threshold, full_image_pass, max_stretch,
            max_tile_side: the SlicedDetector (`batch_size` None: tiles per call chosen for the device,
            `maritime_sod.models.core.windows_per_call`; `tiling_options`: by default tiles fitted with
            `DEFAULT_MAX_STRETCH`; `max_tile_side=N`: the fewest tiles of at most N px instead, faster on a CPU,
            see the README's "Covering tiles"; `max_stretch=0`: the fixed grid of the common tools).
        two_stage: None, or a proposer name (e.g. "vae", "otsu") for a TwoStageDetector first stage;
            `two_stage_options`: the proposer's keyword arguments.
    """
    from .checkpoint import default_weights_path, load_checkpoint
    from .rescore import auto_rescorer, resolve_rescorer
    from .sliced import AltitudeAwareDetector, SlicedDetector

    rescorer = resolve_rescorer(auto_rescorer(rescorer, weights))
    stored = None
    if weights is None or not isinstance(weights, nn.Module):
        # the pipeline's own copy, for inference only: folded
        model, ckpt = load_checkpoint(default_weights_path() if weights is None else weights, device=device,
                                      fold_batchnorm=True)
        stored = stored_operating_threshold(ckpt)
    else:
        model = weights if device is None else weights.to(device)
    if rescorer is not None and rescorer.operating_threshold is not None:
        stored = rescorer.operating_threshold
    if score_threshold == "auto":
        threshold: Optional[float] = stored if stored is not None else FALLBACK_THRESHOLD
    elif isinstance(score_threshold, str):
        raise ValueError(f"score_threshold: expected 'auto', a number in [0, 1] or None, got {score_threshold!r}")
    else:
        threshold = score_threshold
    if hasattr(model, "score_thresh"):
        # the model keeps every box that can still pass: the consensus needs the other classes' evidence
        model.score_thresh = min(float(model.score_thresh), 0.05 if threshold is None else min(threshold, 0.05))
    metric = match_metric or ("iou" if merge == "nms" else "ios")
    sliced = SlicedDetector(model, tile_size=tile_size, overlap=overlap, batch_size=batch_size, merge=merge,
                            match_metric=metric, match_threshold=match_threshold, full_image_pass=full_image_pass,
                            **tiling_options(max_stretch, max_tile_side))
    if two_stage:
        from .two_stage import TwoStageDetector

        inner: nn.Module = TwoStageDetector.from_names(two_stage, sliced, proposer_options=two_stage_options,
                                                       policy=policy, camera=camera, size_prior=size_prior,
                                                       verifier=verifier, rescorer=rescorer)
    else:
        inner = AltitudeAwareDetector(sliced, policy=policy, camera=camera, size_prior=size_prior,
                                      verifier=verifier, rescorer=rescorer)
    return FieldDetector(inner, score_threshold=threshold, consensus_iou=consensus_iou)


def predict_frames(detector: nn.Module, ann_file: Any, image_dir: Any = None, max_images: Optional[int] = None,
                   progress: bool = False) -> tuple:
    """Run a frames -> boxes detector (FieldDetector, AltitudeAwareDetector, ...) over a COCO set with its meta.

    Returns:
        (predictions, ground_truth, image_ids): per image a dict of CPU tensors, the target boxes
        (Tensor[M, 4], labels > 0 only) and the COCO image id.
    """
    from ..data.coco import CocoDetection
    from ..utils.progress import progress as bar

    dataset = CocoDetection(ann_file, image_dir=image_dir)
    n = len(dataset) if max_images is None else min(len(dataset), int(max_images))
    preds, gts, ids = [], [], []
    for i in (bar(range(n), total=n, desc="predict") if progress else range(n)):
        image, target, meta = dataset[i]
        (p,) = detector([image], metas=[meta])
        preds.append({k: v.detach().cpu() for k, v in p.items()})
        keep = target["labels"] > 0
        gts.append(target["boxes"][keep].float())
        ids.append(int(target["image_id"]))
    return preds, gts, ids


def calibrate_operating_threshold(weights: Any, ann_file: Any, image_dir: Any = None,
                                  max_images: Optional[int] = None, progress: bool = False,
                                  device: Optional[Union[str, torch.device]] = None,
                                  **pipeline: Any) -> Dict[str, Any]:
    """Choose the operating threshold of a detector on validation frames (maritime_sod.eval.operating).

    Runs `build_field_detector(weights, score_threshold=None, **pipeline)` (every box the pipeline shows before
    a threshold: DSS, size prior, one box per object) on the frames of `ann_file` with their meta, then picks the
    F1-best threshold of the class-agnostic matches (IoU 0.5). `device`: where the detector runs (as in
    `build_field_detector`; not part of the stored pipeline options, it does not change the threshold).

    Returns:
        the dict of `operating_threshold` plus `boxes_per_object` at the threshold, `annotations` and `pipeline`
        (the options used), ready to be stored as a checkpoint's `meta["operating_threshold"]`.
    """
    from ..eval.operating import boxes_per_object, operating_threshold

    det = build_field_detector(weights, device=device, score_threshold=None, **pipeline)
    preds, gts, _ = predict_frames(det, ann_file, image_dir, max_images, progress)
    result = operating_threshold(preds, gts)
    result["boxes_per_object"] = round(boxes_per_object(preds, gts, result["threshold"]), 4)
    result["annotations"] = str(ann_file)
    result["pipeline"] = {k: (v if isinstance(v, (int, float, str, bool, type(None))) else str(v))
                          for k, v in pipeline.items()}
    return result
