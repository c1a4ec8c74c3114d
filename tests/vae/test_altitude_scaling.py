"""Altitude-aware VAE proposals (thesis 3.5.2 / 5.2): the scale where a 0.3 m head spans 4 px."""
import pytest
import torch

from maritime_sod.tiling.camera import Camera
from maritime_sod.vae import ConvVAE, RoiProposer
from maritime_sod.vae.proposers import altitude_scaling

# 90 degree FOV: footprint = 2 * altitude * tan(45) = 2 * altitude metres over the image width.
CAM = Camera("test_90deg", 1000, 500, 90.0)


def test_altitude_scaling_by_hand():
    # 20 m: gsd = 40 m / 1000 px = 0.04 m/px; s = 4 * 0.04 / 0.3 = 0.5333; 500 * s = 266.7 -> 5 patches = 320
    assert altitude_scaling(500, 1000, 20.0, CAM) == 320
    # 50 m: gsd 0.1, s = 1.33 -> never up: 500 -> 8 patches = 512
    assert altitude_scaling(500, 1000, 50.0, CAM) == 512
    # 1 m: 500 * 4 * 0.002 / 0.3 = 13.3 px -> at least one patch
    assert altitude_scaling(500, 1000, 1.0, CAM) == 64
    # a half-resolution frame at 20 m: gsd = 40 / 500 = 0.08, s = 1.07 -> 1: 250 -> 256
    assert altitude_scaling(250, 500, 20.0, CAM) == 256
    # 8 px for the head at 20 m: s = 8 * 0.04 / 0.3 = 1.07 -> 512; patch 32: 266.7 -> 9 * 32 = 288
    assert altitude_scaling(500, 1000, 20.0, CAM, target_px=8.0) == 512
    assert altitude_scaling(500, 1000, 20.0, CAM, patch_size=32) == 288
    assert altitude_scaling(500, 1000, 20.0, "dji_mavic_4k") % 64 == 0


def test_altitude_scaling_errors():
    with pytest.raises(ValueError, match=r"altitude_m: expected a positive number, got -1\.0"):
        altitude_scaling(500, 1000, -1.0, CAM)
    with pytest.raises(ValueError, match="target_m: expected a positive number"):
        altitude_scaling(500, 1000, 20.0, CAM, target_m=0)
    with pytest.raises(ValueError, match="target_px"):
        RoiProposer(ConvVAE("compact"), target_px=-4)


def test_roi_proposer_uses_the_altitude_scale_when_known():
    torch.manual_seed(0)
    prop = RoiProposer(ConvVAE("compact").eval(), threshold=0.0, samples=1)
    imgs = [torch.rand(3, 500, 1000), torch.rand(3, 500, 1000)]
    assert prop.scalings(imgs, [20.0, None], CAM) == [320, "thesis"]
    assert prop.scalings(imgs, [20.0, 20.0], [CAM, None]) == [320, "thesis"]
    assert prop.scalings(imgs) == ["thesis", "thesis"]
    maps = prop.heatmaps(imgs[:1], [20.0], [CAM])
    assert maps[0]["layout"].size == (320, 640)  # long side 1000 * 320 / 500
    out = prop(imgs[:1], altitudes=[20.0], cameras=[CAM])[0]
    assert out["heatmap"].shape == (500, 1000)
    with pytest.raises(ValueError, match=r"altitudes, cameras: expected one per image \(2\), got 1 and 2"):
        prop.scalings(imgs, [20.0], CAM)
