"""maritime_sod.models.pipeline: the operator pipeline (consensus + operating threshold) around a detector."""
import pytest
import torch
from torch import nn

from maritime_sod.models.pipeline import FALLBACK_THRESHOLD, FieldDetector, build_field_detector, \
    stored_operating_threshold


class _Fixed(nn.Module):
    """Stand-in frames -> boxes detector: the same predictions for every image, records its arguments."""

    def __init__(self, boxes, scores, labels):
        super().__init__()
        self.pred = {"boxes": torch.tensor(boxes, dtype=torch.float32), "scores": torch.tensor(scores),
                     "labels": torch.tensor(labels)}
        self.seen = []

    def forward(self, images, altitudes=None, metas=None):
        self.seen.append((len(images), altitudes, metas))
        return [dict(self.pred) for _ in images]


def test_one_box_per_object_then_threshold():
    inner = _Fixed([[0, 0, 10, 10], [0, 0, 10, 10.5], [40, 40, 50, 50]], [0.6, 0.5, 0.3], [5, 3, 1])
    det = FieldDetector(inner, score_threshold=0.4)
    (out,) = det([torch.zeros(3, 64, 64)], altitudes=[20.0], metas=[{"a": 1}])
    assert inner.seen == [(1, [20.0], [{"a": 1}])]
    assert out["boxes"].tolist() == [[0.0, 0.0, 10.0, 10.0]] and out["labels"].tolist() == [5]
    assert out["class_scores"].shape == (1, 6)
    assert out["class_scores"][0, 3] == pytest.approx(0.5) and out["class_scores"][0, 5] == pytest.approx(0.6)
    raw = FieldDetector(inner, score_threshold=None, consensus_iou=None)([torch.zeros(3, 8, 8)])[0]
    assert raw["boxes"].shape == (3, 4) and "class_scores" not in raw


def test_bad_arguments():
    with pytest.raises(ValueError, match="score_threshold: expected None or a number in"):
        FieldDetector(_Fixed([], [], []), score_threshold=1.5)
    with pytest.raises(ValueError, match="consensus_iou"):
        FieldDetector(_Fixed([], [], []), consensus_iou=-0.1)


def test_stored_threshold_and_fallback():
    assert stored_operating_threshold({"meta": {"operating_threshold": {"threshold": 0.37}}}) == 0.37
    assert stored_operating_threshold({"meta": {}}) is None
    from tests.models.stubs import BrightBoxModel

    det = build_field_detector(BrightBoxModel())
    assert det.score_threshold == FALLBACK_THRESHOLD
    assert build_field_detector(BrightBoxModel(), score_threshold=0.2).score_threshold == 0.2
    with pytest.raises(ValueError, match="score_threshold: expected 'auto'"):
        build_field_detector(BrightBoxModel(), score_threshold="high")


def test_the_field_and_video_detectors_verify_by_default():
    from maritime_sod.models.verify import ZoomVerifier
    from maritime_sod.video import build_video_detector

    assert build_field_detector().detector.verifier == ZoomVerifier()
    assert build_field_detector(verifier=None).detector.verifier is None
    assert build_field_detector(two_stage="otsu", verifier=None).detector.verifier is None
    assert build_field_detector(verifier=ZoomVerifier(window=96)).detector.verifier.window == 96
    assert build_video_detector()[0].verifier == ZoomVerifier()
    assert build_video_detector(verifier=None)[0].verifier is None


def test_the_pipelines_fit_tiles_by_default_and_cover_with_max_tile_side():
    from maritime_sod.models.pipeline import DEFAULT_MAX_STRETCH, tiling_options
    from maritime_sod.video import build_video_detector

    from .stubs import BrightBoxModel

    assert tiling_options(None, None) == {"max_stretch": DEFAULT_MAX_STRETCH, "max_tile_side": None}
    assert tiling_options(None, 1920) == {"max_stretch": 0.0, "max_tile_side": 1920}
    assert tiling_options(0.5, None) == {"max_stretch": 0.5, "max_tile_side": None}
    assert tiling_options(0.5, 1920) == {"max_stretch": 0.5, "max_tile_side": 1920}  # the SlicedDetector's error
    sliced = build_field_detector(BrightBoxModel()).detector.sliced
    assert (sliced.max_stretch, sliced.max_tile_side) == (DEFAULT_MAX_STRETCH, None)
    sliced = build_field_detector(BrightBoxModel(), max_tile_side=1920).detector.sliced
    assert (sliced.max_stretch, sliced.max_tile_side) == (0.0, 1920)
    assert sliced.tile_size_for(1080, 1920) == (1080, 1920)
    with pytest.raises(ValueError, match="max_tile_side: expected max_stretch=0 with it"):
        build_field_detector(BrightBoxModel(), max_stretch=0.25, max_tile_side=1920)
    video, _ = build_video_detector(max_tile_side=1000)
    assert (video.sliced.max_stretch, video.sliced.max_tile_side) == (0.0, 1000)
    video, _ = build_video_detector()
    assert (video.sliced.max_stretch, video.sliced.max_tile_side) == (DEFAULT_MAX_STRETCH, None)


def test_pipelines_fold_the_batchnorm_of_the_weights_they_load_but_not_of_a_given_model():
    from maritime_sod.models import load_detector
    from maritime_sod.video import build_video_detector

    def batchnorms(model):
        return sum(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())

    assert batchnorms(build_field_detector().detector.sliced.model) == 0
    assert batchnorms(build_video_detector()[0].sliced.model) == 0
    mine = load_detector()
    assert batchnorms(mine) == 13  # the shipped fcos_tiny backbone's
    assert build_field_detector(mine).detector.sliced.model is mine and batchnorms(mine) == 13
