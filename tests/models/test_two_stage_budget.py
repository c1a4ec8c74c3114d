"""TwoStageDetector's budget rules: pixel-based fallback to the DSS pass, max_rois, detector_pixel_ratio,
altitude-aware proposer calls."""
import pytest
import torch

from maritime_sod.models import SlicedDetector
from maritime_sod.models.two_stage import TwoStageDetector
from maritime_sod.tiling import dss_policy

from .stubs import BrightBoxModel

NONE = dss_policy("none")


class ScoredProposer:
    """The same ROIs (original pixels) and scores on every call."""

    def __init__(self, boxes, scores):
        self.boxes = torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4)
        self.scores = torch.tensor(scores, dtype=torch.float32)

    def __call__(self, images):
        return [{"boxes": self.boxes.clone(), "scores": self.scores.clone()} for _ in images]


# Six 10 x 10 ROIs of a 1000 x 1500 frame that need six separate 640 crops (unions > 640 px apart).
SIX = [[x, y, x + 10, y + 10] for y in (50, 940) for x in (50, 750, 1440)]


def _det(rois, **kw):
    # Full pass: 320 tiles, overlap 0.2 (stride 256): x 1 + ceil((1500 - 320) / 256) = 6, y 1 + ceil(680 / 256) = 4
    # -> 24 tiles = 24 * 320^2 = 2_457_600 px = 6 crops of 640^2. A tile-count cap would allow 23 crops.
    sliced = SlicedDetector(BrightBoxModel(), tile_size=320, overlap=0.2, batch_size=8)
    return TwoStageDetector(ScoredProposer(rois, [1.0] * len(rois)), sliced, crop_size=640, policy=NONE,
                            direct_max_tiles=0, **kw)


def test_crops_costing_the_full_pass_pixels_fall_back_to_it():
    img = torch.zeros(3, 1000, 1500)
    det = _det(SIX[:5])
    det([img])
    st = det.last_stats
    assert (st["crops"], st["sliced_images"], st["fallback_images"]) == (5, 0, 0)
    assert st["detector_pixel_ratio"] == pytest.approx(5 * 640 * 640 / (1000 * 1500))
    det = _det(SIX)
    det([img])
    st = det.last_stats
    assert (st["crops"], st["sliced_images"], st["sliced_tiles"], st["fallback_images"]) == (0, 1, 24, 1)
    assert st["detector_pixel_ratio"] == pytest.approx(24 * 320 * 320 / (1000 * 1500))
    det = _det(SIX, cap_crops=False)
    det([img])
    assert (det.last_stats["crops"], det.last_stats["fallback_images"]) == (6, 0)


def test_pixel_share_is_a_deprecated_alias():
    det = _det(SIX[:1])
    det([torch.zeros(3, 1000, 1500)])
    assert det.last_stats["pixel_share"] == det.last_stats["detector_pixel_ratio"] == pytest.approx(
        640 * 640 / (1000 * 1500))


def test_max_rois_keeps_the_best_scored():
    img = torch.zeros(3, 1000, 1500)
    for x1, y1, x2, y2 in SIX[:3]:
        img[:, y1:y2, x1:x2] = 1.0
    prop = ScoredProposer(SIX[:3], [0.2, 0.9, 0.5])
    det = TwoStageDetector(prop, BrightBoxModel(), policy=NONE, direct_max_tiles=0, max_rois=2)
    out = det([img])[0]
    assert det.last_stats["rois"] == 2 and det.last_stats["rois_dropped"] == 1 and det.last_stats["crops"] == 2
    assert sorted(out["boxes"][:, 0].tolist()) == [750.0, 1440.0]  # ROI 0 (score 0.2) dropped
    det = TwoStageDetector(prop, BrightBoxModel(), policy=NONE, direct_max_tiles=0, max_rois=None)
    assert det([img])[0]["boxes"].shape == (3, 4)
    assert TwoStageDetector(prop, BrightBoxModel()).max_rois == 32
    with pytest.raises(ValueError, match="max_rois"):
        TwoStageDetector(prop, BrightBoxModel(), max_rois=0)


def test_altitude_proposals_pass_altitudes_and_cameras():
    seen = []

    def proposer(images, altitudes=None, cameras=None):
        seen.append((len(images), altitudes, None if cameras is None else [getattr(c, "name", c) for c in cameras]))
        return [{"boxes": torch.zeros(0, 4), "scores": torch.zeros(0)} for _ in images]

    det = TwoStageDetector(proposer, BrightBoxModel(), policy=NONE, direct_max_tiles=0, altitude_proposals=True)
    det([torch.zeros(3, 700, 900), torch.zeros(3, 700, 900)], altitudes=[40.0, None],
        cameras=["dji_mavic_4k", None])
    assert seen == [(2, [40.0, None], ["dji_mavic_4k", None])]
    seen.clear()
    TwoStageDetector(proposer, BrightBoxModel(), policy=NONE, direct_max_tiles=0)(
        [torch.zeros(3, 700, 900)], altitudes=[40.0], cameras=["dji_mavic_4k"])
    assert seen == [(1, None, None)]  # off by default: proposer(images)
