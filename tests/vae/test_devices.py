"""The VAE pipeline on every device (`device` fixture of tests/conftest.py): the same results as on the CPU."""
import pytest
import torch

from maritime_sod.vae import ConvVAE, RoiProposer, extract_rois, knn_smooth, patchify, unpatchify, yen_threshold


def test_pipeline_matches_cpu(device):
    x = torch.rand(2, 3, 300, 420)
    p_cpu, layout = patchify(x)
    p_dev, layout_dev = patchify(x.to(device))
    assert p_dev.device.type == device.type and layout_dev == layout
    assert torch.allclose(p_dev.cpu(), p_cpu, atol=1e-5)
    assert torch.equal(unpatchify(p_dev, layout).cpu(), unpatchify(p_cpu, layout))
    h = torch.rand(40, 60)
    assert torch.allclose(knn_smooth(h.to(device)).cpu(), knn_smooth(h), atol=1e-6)
    assert yen_threshold(h.to(device)).item() == pytest.approx(yen_threshold(h).item(), abs=1e-6)
    r = extract_rois(h.to(device), 0.9)
    assert r["boxes"].device.type == device.type and torch.equal(r["boxes"].cpu(), extract_rois(h, 0.9)["boxes"])
    vae = ConvVAE("compact").to(device).eval()
    vae.calibration = {"min_score": 0.0}
    out = RoiProposer(vae)([torch.rand(3, 200, 300, device=device)])
    assert out[0]["heatmap"].device.type == device.type and out[0]["boxes"].device.type == device.type
    assert out[0]["heatmap"].shape == (200, 300)
