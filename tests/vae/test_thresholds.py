import cv2
import pytest
import torch

from maritime_sod.vae import otsu_threshold, to_uint8, triangle_threshold, yen_threshold
from maritime_sod.vae.thresholds import histogram_threshold, yen_level


def bimodal(seed=0, n=4000):
    g = torch.Generator().manual_seed(seed)
    a = 0.2 + 0.05 * torch.randn(int(n * 0.8), generator=g)
    b = 0.7 + 0.08 * torch.randn(n - int(n * 0.8), generator=g)
    return torch.cat([a, b]).clamp(0, 1)[torch.randperm(n, generator=g)].reshape(40, -1)


def test_yen_on_hand_computed_histogram():
    # p = [1, 2, 4, 1] / 8: P1 = [.125, .375, .875], S1 = [.015625, .078125, .328125],
    # S2[1:] = [.328125, .265625, .015625]; (P1 (1 - P1))^2 / (S1 S2) = [2.333, 2.647, 2.333] -> t = 1
    assert yen_level(torch.tensor([1, 2, 4, 1])).item() == 1
    # p = [2, 1, 1] / 4: criteria [log 2, log 1.8] -> t = 0
    assert yen_level(torch.tensor([2, 1, 1])).item() == 0
    # empty end bins are skipped, not chosen
    assert yen_level(torch.tensor([0, 1, 2, 4, 1, 0])).item() == 2


def test_to_uint8_levels_and_inverse():
    h = torch.tensor([0.0, 0.5, 1.0, 0.25])
    levels, lo, hi = to_uint8(h)
    assert levels.tolist() == [0, 128, 255, 64] and lo.item() == 0.0 and hi.item() == 1.0
    levels, _, _ = to_uint8(torch.full((3, 3), 0.7))
    assert levels.sum().item() == 0


@pytest.mark.parametrize("fn, flag", [(otsu_threshold, cv2.THRESH_OTSU), (triangle_threshold, cv2.THRESH_TRIANGLE)])
def test_opencv_thresholds_match_cv2_masks(fn, flag):
    h = bimodal() * 3.0 + 1.0  # arbitrary units
    t = fn(h)
    levels, _, _ = to_uint8(h)
    t8, ref = cv2.threshold(levels.numpy(), 0, 255, cv2.THRESH_BINARY | flag)
    assert torch.equal(h > t, torch.from_numpy(ref > 0))
    assert 0 < t8 < 255


def test_yen_on_bimodal_map_separates_modes():
    h = bimodal(1)
    t = yen_threshold(h)
    levels, _, _ = to_uint8(h)
    level = yen_level(torch.bincount(levels.reshape(-1).long(), minlength=256))
    assert torch.equal(h > t, levels > level)
    assert 0.2 < t.item() < 0.7  # between the modes' centres
    assert histogram_threshold(h, "yen").item() == t.item()


def test_constant_empty_and_fixed_range():
    c = torch.full((5, 5), 0.3)
    for fn in (otsu_threshold, triangle_threshold, yen_threshold):
        assert (c > fn(c)).sum().item() == 0
        assert fn(torch.zeros(0, 4)).item() == float("inf")
    h = bimodal(2)
    assert otsu_threshold(h, 0.0, 2.0).item() < 1.0
    with pytest.raises(ValueError, match="method: expected one of"):
        histogram_threshold(h, "li")
    with pytest.raises(ValueError, match="heatmap: expected a float"):
        yen_threshold(torch.zeros(3, 3, dtype=torch.int64))


def test_frame_quantile_threshold_per_map():
    from maritime_sod.vae.thresholds import frame_quantile_threshold

    maps = torch.stack([torch.arange(10.0).reshape(2, 5), torch.full((2, 5), 3.0)])
    # by hand, 10 sorted values 0..9: the 50th percentile lies at position 4.5 -> 4.5; the 90th at 8.1 -> 8.1
    assert frame_quantile_threshold(maps, 50).tolist() == pytest.approx([4.5, 3.0])
    assert frame_quantile_threshold(maps, 90).tolist() == pytest.approx([8.1, 3.0])
    assert frame_quantile_threshold(maps, 100).tolist() == [9.0, 3.0]
    one = frame_quantile_threshold(maps[0], 0)
    assert one.shape == () and one.item() == 0.0
    # a constant map: its value, so nothing is above it; an empty map: NaN, nothing is above it either
    assert (maps[1] > frame_quantile_threshold(maps[1], 97)).sum() == 0
    empty = frame_quantile_threshold(torch.zeros(2, 0, 5), 50)
    assert empty.shape == (2,) and torch.isnan(empty).all()
    with pytest.raises(ValueError, match="q: expected a percentile in"):
        frame_quantile_threshold(maps, 101)
    with pytest.raises(ValueError, match=r"heatmaps: expected a Tensor\[H, W\] or Tensor\[B, H, W\]"):
        frame_quantile_threshold(torch.zeros(5), 50)
