import numpy as np
import pytest
import torch

from maritime_sod.vae import OtsuProposer, Proposer, RoiProposer, load_vae

from .conftest import sea


def test_vae_proposer_finds_the_object_and_maps_to_original(trained_ckpt):
    vae = load_vae(trained_ckpt[0])
    torch.manual_seed(0)
    img = torch.from_numpy(sea(50, 300, 420)).permute(2, 0, 1).contiguous()
    img[:, 150:162, 200:212] = torch.tensor([0.95, 0.9, 0.2])[:, None, None]
    prop = RoiProposer(vae, threshold="yen", min_score=0.0)
    assert isinstance(prop, Proposer) and isinstance(prop, torch.nn.Module)
    (res,) = prop([img])
    assert res["heatmap"].shape == (300, 420)
    assert res["boxes"].shape[1] == 4 and len(res["boxes"]) == len(res["scores"]) >= 1
    best = res["boxes"][res["scores"].argmax()]
    # the top ROI overlaps the object (pooled, so a little larger) in original pixels
    assert best[0] <= 212 and best[2] >= 200 and best[1] <= 162 and best[3] >= 150
    assert (res["boxes"][:, 2] <= 420).all() and (res["boxes"][:, 3] <= 300).all()


def test_all_background_gives_no_rois_with_the_floor(trained_ckpt):
    vae = load_vae(trained_ckpt[0])
    bg = torch.from_numpy(sea(60, 300, 420)).permute(2, 0, 1).contiguous()
    torch.manual_seed(0)
    no_floor = RoiProposer(vae, threshold="otsu", min_score=0.0)([bg])[0]
    assert len(no_floor["boxes"]) > 0  # a histogram threshold alone always splits the map
    peak = float(no_floor["heatmap"].max())
    floored = RoiProposer(vae, threshold="otsu", min_score=1.5 * peak)([bg])[0]
    assert floored["boxes"].shape == (0, 4) and floored["scores"].shape == (0,)
    # the default floor comes from the checkpoint's calibration
    assert RoiProposer(vae).min_score == vae.calibration["min_score"] > 0


def test_small_grayscale_rgba_and_batches(trained_ckpt):
    vae = load_vae(trained_ckpt[0])
    prop = RoiProposer(vae, threshold=0.05, samples=2)
    gray = (np.random.default_rng(0).random((20, 30)) * 255).astype(np.uint8)
    rgba = np.zeros((50, 70, 4), np.uint8)
    out = prop([gray, rgba, torch.rand(3, 128, 128)])
    assert [tuple(o["heatmap"].shape) for o in out] == [(20, 30), (50, 70), (128, 128)]
    for o in out:
        assert o["boxes"].numel() == 0 or ((o["boxes"] >= 0).all() and o["boxes"][:, 2].max() <= 130)
    assert prop([]) == []
    with pytest.raises(ValueError, match="image: expected"):
        prop([np.zeros((5, 5, 2), np.uint8)])


def test_errors(trained_ckpt):
    vae = load_vae(trained_ckpt[0])
    with pytest.raises(ValueError, match="threshold: expected a float or one of"):
        RoiProposer(vae, threshold="li")
    with pytest.raises(ValueError, match="percentile"):
        RoiProposer(vae, threshold="percentile")  # not calibrated on a mixed set
    with pytest.raises(ValueError, match="smoothing"):
        RoiProposer(vae, smoothing="gauss")
    with pytest.raises(ValueError, match="background_quantile: expected one of"):
        RoiProposer(vae, threshold="background", background_quantile=42.0)


def test_background_threshold_and_peak(trained_ckpt):
    vae = load_vae(trained_ckpt[0])
    prop = RoiProposer(vae, threshold="background", background_quantile=99.0)
    assert prop.threshold == vae.calibration["block_quantiles"]["99.0"]
    bg = torch.from_numpy(sea(61, 200, 300)).permute(2, 0, 1).contiguous()
    torch.manual_seed(0)
    loose = RoiProposer(vae, threshold=0.0, min_score=0.0)([bg])[0]
    assert len(loose["boxes"]) == 1  # everything is above 0: one ROI, the whole image
    assert loose["boxes"][0].tolist() == [0.0, 0.0, 300.0, 200.0]
    peak = float(loose["scores"][0])
    assert RoiProposer(vae, threshold=0.0, min_score=0.0, min_peak=peak)([bg])[0]["boxes"].shape == (0, 4)


def test_otsu_baseline():
    img = torch.full((3, 60, 80), 0.2)
    img[:, 10:20, 30:45] = 0.9
    (res,) = OtsuProposer()([img])
    assert res["boxes"].tolist() == [[30.0, 10.0, 45.0, 20.0]]
    assert res["heatmap"].shape == (60, 80)
    dark = 1.0 - img  # dark object on a bright sea: the minority class is still the object
    assert OtsuProposer()([dark])[0]["boxes"].tolist() == [[30.0, 10.0, 45.0, 20.0]]
    assert isinstance(OtsuProposer(), Proposer)
    with pytest.raises(ValueError, match="blur"):
        OtsuProposer(blur=4)


def test_shipped_weights_clean_sea_and_one_object():
    torch.manual_seed(0)
    prop = RoiProposer()  # maritime_sod/weights/vae_compact.pt, calibrated floor
    assert prop.vae.preset == "compact" and prop.min_score > 0
    img = torch.from_numpy(sea(0, 540, 960)).permute(2, 0, 1).contiguous()
    with_obj = img.clone()
    with_obj[:, 200:212, 300:312] = torch.tensor([0.95, 0.4, 0.1])[:, None, None]
    clean, found = prop([img, with_obj])
    assert clean["boxes"].shape == (0, 4)  # all background: no ROI, not an error
    assert len(found["boxes"]) == 1
    x1, y1, x2, y2 = found["boxes"][0].tolist()
    assert x1 <= 300 and y1 <= 200 and x2 >= 312 and y2 >= 212 and (x2 - x1) * (y2 - y1) < 30 * 30


def test_shipped_weights_on_a_uint8_frame_find_what_the_float_frame_gives():
    from maritime_sod.proposers import proposer_images

    prop = RoiProposer()
    assert prop.accepts_uint8
    img = torch.from_numpy(sea(0, 540, 960)).permute(2, 0, 1).contiguous()
    img[:, 200:212, 300:312] = torch.tensor([0.95, 0.4, 0.1])[:, None, None]
    u8 = (img * 255).round().to(torch.uint8).permute(1, 2, 0).contiguous().permute(2, 0, 1)  # channels-last memory
    (kept,) = proposer_images([u8], keep_uint8=True)
    assert kept.data_ptr() == u8.data_ptr() and proposer_images([u8])[0].dtype == torch.float32
    a, b = prop.heatmaps([u8])[0]["map"], prop.heatmaps([u8.float() / 255.0])[0]["map"]
    # the 540 x 960 frame is shrunk to 512 x 896 on its uint8 pixels: one level of difference in the patches
    assert a.shape == b.shape and float((a - b).abs().max()) < 0.01 * float(b.max())
    found, found_f = prop([u8])[0], prop([u8.float() / 255.0])[0]
    assert len(found["boxes"]) == len(found_f["boxes"]) == 1
    assert torch.allclose(found["boxes"], found_f["boxes"], atol=5.0)  # one 4 px block (pool) at most


def test_frame_threshold_is_the_frames_own_percentile(trained_ckpt):
    from maritime_sod.vae.thresholds import frame_quantile_threshold

    vae = load_vae(trained_ckpt[0])
    img = torch.from_numpy(sea(62, 200, 300)).permute(2, 0, 1).contiguous()
    torch.manual_seed(0)
    prop = RoiProposer(vae, threshold="frame", frame_quantile=90.0, min_score=0.0)
    block = prop.heatmaps([img])[0]["map"]
    # independently: numpy's percentile of the block map
    expected = float(np.percentile(block.numpy(), 90.0))
    torch.manual_seed(0)
    res = prop([img])[0]
    assert res["threshold"].item() == pytest.approx(expected, rel=1e-5)
    assert frame_quantile_threshold(block, 90.0).item() == pytest.approx(expected, rel=1e-5)
    # the floor still wins when it is higher: nothing above the map's maximum
    torch.manual_seed(0)
    high = RoiProposer(vae, threshold="frame", min_score=float(block.max()) * 2)([img])[0]
    assert high["boxes"].shape == (0, 4)
    with pytest.raises(ValueError, match="frame_quantile: expected a percentile in"):
        RoiProposer(vae, threshold="frame", frame_quantile=101.0)


def test_error_option_and_its_calibration(trained_ckpt, tmp_path):
    from maritime_sod.vae.train import recalibrate

    vae = load_vae(trained_ckpt[0])
    assert vae.calibration["error"] == "mse" and RoiProposer(vae).error == "mse"
    # the calibrated floor is in mse units: another error needs an explicit floor and threshold
    with pytest.raises(ValueError, match="error: 'glitter' is not the error the checkpoint was calibrated for"):
        RoiProposer(vae, error="glitter")
    with pytest.raises(ValueError, match="error: expected one of"):
        RoiProposer(vae, error="ssim", min_score=0.0)
    # an uncalibrated VAE has no floor in any units: any error goes
    from maritime_sod.vae import ConvVAE

    assert RoiProposer(ConvVAE("compact"), error="glitter").error == "glitter"
    with pytest.raises(ValueError, match="error_kwargs: expected keyword arguments"):
        RoiProposer(vae, error="glitter", min_score=0.0, error_kwargs={"gamma": 1.0})
    with pytest.raises(ValueError, match="bright_weight"):
        RoiProposer(vae, error="glitter", min_score=0.0, error_kwargs={"bright_weight": -1.0})
    # weights 1 make the glitter error the squared error: same map as "mse"
    img = torch.from_numpy(sea(63, 128, 128)).permute(2, 0, 1).contiguous()
    torch.manual_seed(0)
    a = RoiProposer(vae, min_score=0.0).heatmaps([img])[0]["map"]
    torch.manual_seed(0)
    b = RoiProposer(vae, error="glitter", min_score=0.0, threshold="yen",
                    error_kwargs={"bright_weight": 1.0, "dark_weight": 1.0}).heatmaps([img])[0]["map"]
    assert torch.allclose(a, b, atol=1e-6)
    # a checkpoint recalibrated for the glitter error makes it the proposer's default, kwargs included
    out = tmp_path / "glitter.pt"
    cal = recalibrate(trained_ckpt[0], out=out, error="glitter", error_kwargs={"bright_weight": 0.05})
    assert cal["error"] == "glitter" and cal["error_kwargs"] == {"bright_weight": 0.05}
    prop = RoiProposer(load_vae(out))
    assert prop.error == "glitter" and prop.error_kwargs == {"bright_weight": 0.05}
    assert prop.min_score == cal["min_score"] > 0


def test_proposals_are_reproducible_whatever_ran_before():
    from maritime_sod.vae import ConvVAE

    torch.manual_seed(0)
    vae = ConvVAE("compact").eval()
    img = torch.rand(3, 120, 160)

    def heat(prop, global_seed):
        torch.manual_seed(global_seed)  # what ran before: a different global RNG state each time
        torch.rand(int(global_seed) + 1)
        return prop([img])[0]["heatmap"]

    seeded = RoiProposer(vae, threshold=0.0, samples=2)  # seed 0 by default
    assert torch.equal(heat(seeded, 1), heat(seeded, 2))
    other = RoiProposer(vae, threshold=0.0, samples=2, seed=1)
    assert not torch.equal(heat(seeded, 1), heat(other, 1))  # the seed does choose the samples
    unseeded = RoiProposer(vae, threshold=0.0, samples=2, seed=None)  # torch's global RNG: follows its state
    assert not torch.equal(heat(unseeded, 1), heat(unseeded, 2))
    assert torch.equal(heat(unseeded, 3), heat(unseeded, 3))


def test_vae_sample_comes_from_the_generator():
    from maritime_sod.vae import ConvVAE
    from maritime_sod.vae.scores import feature_score

    torch.manual_seed(0)
    vae = ConvVAE("compact").eval()
    side = vae.config.input_size
    x = torch.rand(4, 3, side, side)
    a = vae(x, generator=torch.Generator().manual_seed(5))[0]
    torch.rand(10)  # global RNG moves; the generator's draws do not
    b = vae(x, generator=torch.Generator().manual_seed(5))[0]
    assert torch.equal(a, b)
    # the latent noise is the generator's: mu + eps * exp(logvar / 2) with eps = randn(seed 5)
    mu, logvar = vae.encode(x)
    eps = torch.randn(mu.shape, generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(a, vae.decode(mu + eps * torch.exp(0.5 * logvar)))
    fa = feature_score(vae, x, samples=3, generator=torch.Generator().manual_seed(2))
    fb = feature_score(vae, x, samples=3, generator=torch.Generator().manual_seed(2))
    assert torch.equal(fa, fb)


def test_proposer_seed_is_checked():
    from maritime_sod.vae import ConvVAE

    with pytest.raises(ValueError, match="seed: expected None or an int >= 0, got -1"):
        RoiProposer(ConvVAE("compact"), seed=-1)


def test_the_proposer_gives_the_same_rois_whatever_its_batch_size(trained_ckpt):
    vae = load_vae(trained_ckpt[0])
    assert RoiProposer(vae).batch_size == 128
    img = torch.from_numpy(sea(52, 300, 420)).permute(2, 0, 1).contiguous()
    img[:, 150:162, 200:212] = torch.tensor([0.95, 0.9, 0.2])[:, None, None]
    runs = [RoiProposer(vae, threshold="yen", min_score=0.0, batch_size=b)([img])[0] for b in (1, 7, 128, 4096)]
    for other in runs[1:]:  # the generator's draws do not depend on the batching; the convs' rounding may
        torch.testing.assert_close(other["heatmap"], runs[0]["heatmap"], rtol=0, atol=1e-5)
        assert torch.equal(other["boxes"], runs[0]["boxes"])
        torch.testing.assert_close(other["scores"], runs[0]["scores"], rtol=0, atol=1e-5)
