"""Detectors: a small-object FCOS factory, sliced, altitude-aware and two-stage inference, checkpoints, training.

Any model following torchvision's detection interface (`model(list of Tensor[3, h, w] in [0, 1])` in eval
mode returns `list[dict(boxes, scores, labels)]`) plugs into `SlicedDetector`, `AltitudeAwareDetector` and
`TwoStageDetector`, thin compositions of the inference core `maritime_sod.models.core`; both altitude-aware
pipelines end with the zoom verification (`ZoomVerifier`, `maritime_sod.models.verify`).
"""
from .factory import (DEFAULT_PRESET, DETECTOR_PRESETS, DetectorConfig, NativeScaleTransform, SmallObjectFCOS,
                      build_detector, fcos_scores, get_detector_config, quality_focal_loss)
from .sliced import AltitudeAwareDetector, SlicedDetector, prepare_images
from .checkpoint import average_checkpoints, default_weights_path, load_checkpoint, load_detector, save_checkpoint
from .augment import AugmentConfig
from .training import TrainConfig, evaluate_detector, train
from .two_stage import TwoStageDetector
from .size_prior import SizePrior
from .verify import ZoomVerifier
from .pipeline import FieldDetector, build_field_detector, calibrate_operating_threshold

__all__ = [
    "build_detector", "DETECTOR_PRESETS", "DetectorConfig", "get_detector_config", "DEFAULT_PRESET",
    "NativeScaleTransform", "SlicedDetector", "AltitudeAwareDetector", "prepare_images",
    "load_detector", "save_checkpoint", "load_checkpoint", "default_weights_path", "average_checkpoints",
    "AugmentConfig", "TrainConfig", "train", "evaluate_detector", "TwoStageDetector",
    "SizePrior", "ZoomVerifier", "FieldDetector", "build_field_detector", "calibrate_operating_threshold", "quality_focal_loss",
    "SmallObjectFCOS", "fcos_scores",
]
