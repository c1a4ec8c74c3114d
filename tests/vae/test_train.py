import pytest
import torch

from maritime_sod.vae import ConvVAE, TrainConfig, load_vae, save_checkpoint


def test_training_reduces_loss_and_writes_checkpoint(trained_ckpt):
    path, meta = trained_ckpt
    hist = meta["history"]
    assert len(hist) == 6 and meta["stopped"] == "epochs"
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    assert hist[-1]["val_loss"] < hist[0]["val_loss"]
    # 8 images x 6 patches, 2 images held out
    assert meta["train_patches"] == 36 and meta["val_patches"] == 12
    m = load_vae(path, preset="compact", input_size=64)
    assert not m.training and m.preset == "compact"
    cal = m.calibration
    assert cal["num_patches"] == 12 and cal["min_score"] == cal["block_quantiles"]["99.9"]
    q = cal["pixel_quantiles"]
    assert 0 < q["50.0"] <= q["90.0"] <= q["99.0"] <= q["99.9"]
    assert m.checkpoint["training"]["epochs"] == 6


def test_time_bound(tiny_background, tmp_path, fake_clock):
    from maritime_sod.vae import train_vae

    # one fake minute per step, 2.5 min: exactly 3 steps, in the first epoch (5 steps of 8 of the 36 patches)
    meta = train_vae(TrainConfig(data=str(tiny_background), out=str(tmp_path / "t.pt"), epochs=50, batch_size=8,
                                 max_minutes=2.5, progress=False))
    assert meta["stopped"] == "max_minutes" and meta["steps"] == 3 and meta["epochs"] == 1
    assert load_vae(tmp_path / "t.pt").checkpoint["training"]["stopped"] == "max_minutes"


def test_deprecated_config_names_still_work(tmp_path):
    with pytest.warns(DeprecationWarning, match="num_threads is deprecated, use threads"):
        cfg = TrainConfig(data="x.json", out="y.pt", num_threads=1)
    assert cfg.threads == 1
    with pytest.warns(DeprecationWarning, match="show_progress is deprecated, use progress"):
        cfg = TrainConfig(data="x.json", out="y.pt", show_progress=False)
    assert cfg.progress is False
    with pytest.warns(DeprecationWarning):
        cfg = TrainConfig(data="x.json", out="y.pt", threads=2, num_threads=1)
    assert cfg.threads == 2  # the new name wins


def test_threads_are_restored(tiny_background, tmp_path):
    from maritime_sod.vae import train_vae

    before = torch.get_num_threads()
    target = 1 if before != 1 else 2
    train_vae(TrainConfig(data=str(tiny_background), out=str(tmp_path / "t.pt"), epochs=1, batch_size=16,
                          threads=target, progress=False))
    assert torch.get_num_threads() == before


def test_mixed_threshold(tiny_background, tiny_coco, tmp_path):
    from maritime_sod.vae import train_vae

    meta = train_vae(TrainConfig(data=str(tiny_background), out=str(tmp_path / "m.pt"), epochs=1, batch_size=16,
                                 mixed_data=str(tiny_coco), progress=False))
    cal = meta["calibration"]
    assert cal["mixed_threshold"] > 0 and cal["mixed_ratio"] == [200, 75]


def test_checkpoint_mismatch_errors(tmp_path):
    path = save_checkpoint(tmp_path / "paper_small.pt", ConvVAE("compact", latent_dim=8))
    with pytest.raises(ValueError, match=r"paper_small\.pt: expected preset 'paper', got 'compact'"):
        load_vae(path, preset="paper")
    with pytest.raises(ValueError, match=r"paper_small\.pt: expected input size 128, got 64"):
        load_vae(path, input_size=128)
    assert load_vae(path).fc_mu.out_features == 8  # overrides are restored from the stored config
    blob = torch.load(path, weights_only=True)
    blob["config"]["latent_dim"] = 16
    torch.save(blob, tmp_path / "broken.pt")
    with pytest.raises(ValueError, match=r"broken\.pt: weights do not fit"):
        load_vae(tmp_path / "broken.pt")
    torch.save({"hello": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match=r"other\.pt: expected a 'maritime_sod.vae' checkpoint"):
        load_vae(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError, match="nothing.pt"):
        load_vae(tmp_path / "nothing.pt")


def test_config_errors(tmp_path):
    with pytest.raises(ValueError, match="epochs: expected an int >= 1"):
        TrainConfig(data="x.json", out="y.pt", epochs=0)
    with pytest.raises(ValueError, match="preset: expected one of"):
        TrainConfig(data="x.json", out="y.pt", preset="big")


def test_recalibrate_adds_mixed_threshold(trained_ckpt, tiny_coco, tmp_path):
    from maritime_sod.vae import RoiProposer
    from maritime_sod.vae.train import recalibrate

    out = tmp_path / "recal.pt"
    cal = recalibrate(trained_ckpt[0], out=out, mixed_data=str(tiny_coco), min_score_quantile=99.0)
    assert cal["num_patches"] == 12 and cal["min_score"] == cal["block_quantiles"]["99.0"]
    vae = load_vae(out)
    assert vae.calibration["mixed_threshold"] == cal["mixed_threshold"] > 0
    assert RoiProposer(vae, threshold="percentile").threshold == pytest.approx(cal["mixed_threshold"])
    with pytest.raises(ValueError, match="overrides"):
        recalibrate(trained_ckpt[0], out=out, lr=1.0)
