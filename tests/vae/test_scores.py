import numpy as np
import pytest
import torch
from torch import nn

from maritime_sod.vae import ConvVAE, feature_score, infer_threshold, instance_score
from maritime_sod.vae.scores import percentile


class Constant(nn.Module):
    """Stand-in VAE reconstructing every input as a constant grey, with a parameter for the device."""

    def __init__(self, value=0.5):
        super().__init__()
        self.value = nn.Parameter(torch.tensor(value))

    def forward(self, x):
        return torch.full_like(x, float(self.value)), None, None


def test_feature_score_is_channel_mean_squared_error():
    x = torch.zeros(2, 3, 4, 4)
    x[0, 0, 1, 2] = 1.0  # one white red-channel pixel: (1 - 0.2)^2 on 1 of 3 channels, (0 - 0.2)^2 elsewhere
    fs = feature_score(Constant(0.2), x, samples=3, batch_size=1)
    assert fs.shape == (2, 1, 4, 4)
    expected = torch.full((2, 1, 4, 4), 0.04)
    expected[0, 0, 1, 2] = (0.64 + 0.04 + 0.04) / 3
    assert torch.allclose(fs, expected)


def test_feature_score_averages_samples_of_a_real_vae():
    torch.manual_seed(0)
    m = ConvVAE("compact")
    x = torch.rand(5, 3, 64, 64)
    a = feature_score(m, x, samples=4, batch_size=2)
    assert a.shape == (5, 1, 64, 64) and torch.all(a >= 0)
    # one sample, one batch: exactly the channel-mean squared error of one stochastic reconstruction
    torch.manual_seed(1)
    one = feature_score(m, x, samples=1, batch_size=None)
    torch.manual_seed(1)
    with torch.no_grad():
        ref = (x - m(x)[0]).pow(2).mean(1, keepdim=True)
    assert torch.allclose(one, ref, atol=1e-6)
    # averaging over samples lowers the spread across repeated calls
    spread1 = torch.stack([feature_score(m, x[:1], samples=1) for _ in range(6)]).std(0).mean()
    spread8 = torch.stack([feature_score(m, x[:1], samples=8) for _ in range(6)]).std(0).mean()
    assert spread8 < spread1
    assert feature_score(m, x[:0]).shape == (0, 1, 64, 64)
    with pytest.raises(ValueError, match="samples"):
        feature_score(m, x, samples=0)


def test_instance_score_top_percent():
    fs = torch.arange(10.0).reshape(1, 1, 2, 5).repeat(2, 1, 1, 1)
    fs[1] = 1.0
    assert instance_score(fs, 100).tolist() == [4.5, 1.0]
    assert instance_score(fs, 20).tolist() == [8.5, 1.0]  # ceil(0.2 * 10) = 2 -> mean(9, 8)
    assert instance_score(fs, 1).tolist() == [9.0, 1.0]   # at least one feature
    with pytest.raises(ValueError, match="outlier_perc"):
        instance_score(fs, 0)


def test_infer_threshold_is_numpy_percentile():
    g = torch.Generator().manual_seed(3)
    s = torch.rand(1001, generator=g)
    for q in (0, 12.5, 90, 100):
        assert infer_threshold(s, q).item() == pytest.approx(float(np.percentile(s.numpy(), q)), abs=1e-6)
    # a mixed set 200:75 -> 90th percentile flags 10 %
    scores = torch.cat([torch.zeros(200), torch.ones(75)])
    # 90th percentile: position 0.9 * 274 = 246.6 lies among the ones -> nothing is above it
    assert infer_threshold(scores, 90).item() == 1.0
    assert (scores > infer_threshold(scores, 70)).sum().item() == 75
    with pytest.raises(ValueError, match="threshold_perc"):
        infer_threshold(s, 101)
    with pytest.raises(ValueError, match="scores: expected at least one"):
        infer_threshold(s[:0])
    assert torch.isnan(percentile(s[:0], 50))


def test_glitter_aware_error_splits_grey_and_colour_residuals():
    from maritime_sod.vae.scores import glitter_aware_error, squared_error

    x_hat = torch.full((1, 3, 1, 4), 0.5)
    x = x_hat.clone()
    x[0, :, 0, 0] = 0.8                               # glitter: +0.3 in every channel (grey, brighter)
    x[0, :, 0, 1] = torch.tensor([0.8, 0.5, 0.2])     # colour only: r = (0.3, 0, -0.3), a = 0
    x[0, :, 0, 2] = 0.3                               # darker grey: -0.2 in every channel
    #                                                   pixel 3: perfect reconstruction
    out = glitter_aware_error(x, x_hat, bright_weight=0.1, dark_weight=0.5)
    assert out.shape == (1, 1, 1, 4)
    # by hand: grey pixel 0.1 * 0.3^2; colour pixel (0.09 + 0 + 0.09) / 3; dark pixel 0.5 * 0.2^2; exact pixel 0
    expected = torch.tensor([0.1 * 0.09, 0.18 / 3, 0.5 * 0.04, 0.0]).reshape(1, 1, 1, 4)
    assert torch.allclose(out, expected, atol=1e-7)
    # weights 1: exactly the channel-mean squared error (mean_c r^2 = mean_c (r - a)^2 + a^2)
    mse = torch.tensor([0.09, 0.06, 0.04, 0.0]).reshape(1, 1, 1, 4)
    assert torch.allclose(glitter_aware_error(x, x_hat, 1.0, 1.0), mse, atol=1e-7)
    assert torch.allclose(squared_error(x, x_hat), mse, atol=1e-7)
    # one channel: no colour part, only the weighted grey residual
    g = glitter_aware_error(x[:, :1], x_hat[:, :1], 0.1, 0.5)
    assert torch.allclose(g, torch.tensor([0.1 * 0.09, 0.1 * 0.09, 0.5 * 0.04, 0.0]).reshape(1, 1, 1, 4), atol=1e-7)
    # empty batch and a constant (perfectly reconstructed) map
    assert glitter_aware_error(x[:0], x_hat[:0]).shape == (0, 1, 1, 4)
    assert torch.equal(glitter_aware_error(x_hat, x_hat), torch.zeros(1, 1, 1, 4))


def test_glitter_aware_error_errors():
    from maritime_sod.vae.scores import glitter_aware_error, squared_error

    x = torch.zeros(2, 3, 4, 4)
    with pytest.raises(ValueError, match="bright_weight: expected"):
        glitter_aware_error(x, x, bright_weight=-0.1)
    with pytest.raises(ValueError, match="dark_weight: expected"):
        glitter_aware_error(x, x, dark_weight=float("nan"))
    with pytest.raises(ValueError, match=r"x_hat: expected the shape of x \(2, 3, 4, 4\), got \(2, 3, 4, 5\)"):
        glitter_aware_error(x, torch.zeros(2, 3, 4, 5))
    with pytest.raises(ValueError, match=r"x: expected a Tensor\[N, C, S, S\], got \(3, 4, 4\)"):
        squared_error(x[0], x[0])


def test_feature_score_with_the_glitter_error():
    x = torch.zeros(1, 3, 2, 2)
    x[0, :, 0, 0] = 0.9                                    # white speck on black: grey residual +0.7 vs 0.2
    x[0, :, 1, 1] = torch.tensor([0.8, 0.2, 0.2])          # red pixel: r = (0.6, 0, 0), a = 0.2
    fs = feature_score(Constant(0.2), x, samples=2, error="glitter",
                       error_kwargs={"bright_weight": 0.0, "dark_weight": 1.0})
    # by hand: speck 0 (grey and bright, weight 0); red (0.4^2 + 0.2^2 + 0.2^2) / 3 = 0.08 + 0 * 0.04;
    # background pixels r = -0.2 in every channel: dark grey, 1.0 * 0.04
    expected = torch.tensor([[0.0, 0.04], [0.04, 0.08]]).reshape(1, 1, 2, 2)
    assert torch.allclose(fs, expected, atol=1e-6)
    with pytest.raises(ValueError, match="error: expected one of"):
        feature_score(Constant(0.2), x, error="ssim")
