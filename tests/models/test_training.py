"""maritime_sod.models.training: a short run reduces the loss; resume; time bound; schedule; errors."""
import numpy as np
import pytest
import torch

from maritime_sod.models import AugmentConfig, TrainConfig, load_checkpoint, train
from maritime_sod.models.training import WarmupCosine

_SMALL = dict(widths=(8, 16, 16, 16), depths=(0, 0, 0, 0), strides=(4, 8, 16), fpn_channels=16)


def _cfg(toy_coco, tmp_path, **kw):
    base = dict(train=str(toy_coco), val=str(toy_coco), out=str(tmp_path / "det.pt"), overrides=_SMALL,
                epochs=100, batch_size=3, lr=3e-3, warmup_steps=3, augment=AugmentConfig(crop_size=64),
                val_every=0, log_every=0, progress=False, seed=0)
    base.update(kw)
    return TrainConfig(**base)


def test_short_run_reduces_the_loss_and_writes_a_checkpoint(toy_coco, tmp_path):
    out = train(_cfg(toy_coco, tmp_path, max_steps=40))
    losses = out["losses"]
    assert len(losses) == 40 and out["stopped"] == "max_steps"
    assert np.mean(losses[-8:]) < 0.8 * np.mean(losses[:8])
    model, ckpt = load_checkpoint(tmp_path / "det.pt")
    assert ckpt["step"] == 40 and "optimizer" in ckpt and "rng" in ckpt
    assert ckpt["meta"]["train_config"]["max_steps"] == 40
    assert set(out["val"]) >= {"AP", "AP50", "per_class"}
    assert out["history"][-1]["step"] == 40


def test_resume_continues_exactly(toy_coco, tmp_path):
    straight = train(_cfg(toy_coco, tmp_path / "a", max_steps=6, val=None))
    train(_cfg(toy_coco, tmp_path / "b", max_steps=3, val=None))
    resumed = train(_cfg(toy_coco, tmp_path / "b", max_steps=6, val=None, resume=str(tmp_path / "b" / "det.pt")))
    assert resumed["steps"] == 6
    np.testing.assert_allclose(resumed["losses"], straight["losses"][3:], rtol=1e-4)
    a = load_checkpoint(tmp_path / "a" / "det.pt")[0].state_dict()
    b = load_checkpoint(tmp_path / "b" / "det.pt")[0].state_dict()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5)


def test_time_budget_stops_cleanly(toy_coco, tmp_path, fake_clock):
    # the loop's clock advances one minute per reading: a 2.5 min budget gives exactly 3 steps
    out = train(_cfg(toy_coco, tmp_path, max_minutes=2.5, val=None))
    assert out["stopped"] == "max_minutes" and out["steps"] == 3
    assert out["minutes_this_run"] == pytest.approx(3.0)
    _, ckpt = load_checkpoint(tmp_path / "det.pt")
    assert ckpt["step"] == 3 and ckpt["elapsed_s"] == pytest.approx(180.0)


def test_resume_gets_the_budget_of_its_own_invocation(toy_coco, tmp_path, fake_clock):
    first = train(_cfg(toy_coco, tmp_path, max_steps=2, val=None))  # 2 fake minutes of training
    assert first["steps"] == 2 and first["minutes"] == pytest.approx(2.0)
    # a 1.5 min budget for the resumed run: 2 more steps (1 min, then 2 min >= 1.5), although the earlier run
    # already took 2 min; the total time goes on counting
    again = train(_cfg(toy_coco, tmp_path, max_minutes=1.5, val=None, resume=str(tmp_path / "det.pt")))
    assert again["stopped"] == "max_minutes" and again["steps"] == 4
    assert again["minutes_this_run"] == pytest.approx(2.0) and again["minutes"] == pytest.approx(4.0)


def test_threads_are_restored_after_training(toy_coco, tmp_path):
    before = torch.get_num_threads()  # 1 here (tests/models/conftest.py)
    train(_cfg(toy_coco, tmp_path, max_steps=1, val=None, threads=2))
    assert torch.get_num_threads() == before


def test_warmup_cosine_schedule():
    opt = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    s = WarmupCosine(opt, warmup_steps=4, min_lr_ratio=0.1)
    # the very first optimisation step runs at warm-up 1/4 (not the peak lr)
    assert opt.param_groups[0]["lr"] == pytest.approx(0.25)
    assert s.factor(0, 0.0) == pytest.approx(0.25)
    assert s.factor(3, 0.0) == pytest.approx(1.0)
    assert s.factor(10, 0.5) == pytest.approx(0.55)
    assert s.factor(10, 1.0) == pytest.approx(0.1)
    s.step(0.5)  # first step: warm-up 2/4 = 0.5, cosine at half way 0.1 + 0.9 * 0.5 = 0.55 -> lr 0.275
    assert opt.param_groups[0]["lr"] == pytest.approx(0.275)
    s.step(1.0)  # warm-up 3/4, end of the cosine 0.1 -> lr 0.075
    assert opt.param_groups[0]["lr"] == pytest.approx(0.075)


def test_bad_settings(toy_coco, tmp_path):
    with pytest.raises(ValueError, match="epochs: expected an int >= 1, got 0"):
        train(_cfg(toy_coco, tmp_path, epochs=0))
    with pytest.raises(ValueError, match="max_minutes: expected a positive number or None, got -1"):
        train(_cfg(toy_coco, tmp_path, max_minutes=-1))
    with pytest.raises(ValueError, match="train: expected a COCO annotation file"):
        train(_cfg(toy_coco, tmp_path, train=""))
    with pytest.raises(ValueError, match="threads: expected None or an int >= 1, got 0"):
        train(_cfg(toy_coco, tmp_path, threads=0))


def test_init_starts_from_the_weights_with_a_fresh_schedule(toy_coco, tmp_path):
    train(_cfg(toy_coco, tmp_path / "a", max_steps=4, val=None))
    first = load_checkpoint(tmp_path / "a" / "det.pt")[0].state_dict()
    # max_steps=0 would not run; one step at lr ~0 (warm-up step 1 of 1000) leaves the weights almost unchanged
    out = train(_cfg(toy_coco, tmp_path / "b", max_steps=1, val=None, warmup_steps=1000,
                     init=str(tmp_path / "a" / "det.pt")))
    assert out["steps"] == 1  # fresh step counter, not the 4 of the init run
    model, ck = load_checkpoint(tmp_path / "b" / "det.pt")
    assert ck["step"] == 1 and ck["epoch"] == 0
    after = model.state_dict()
    fresh = train(_cfg(toy_coco, tmp_path / "c", max_steps=1, val=None, warmup_steps=1000))
    scratch = load_checkpoint(tmp_path / "c" / "det.pt")[0].state_dict()
    # parameters only: one training forward moves BatchNorm's running statistics whatever the lr
    floats = [k for k, _ in model.named_parameters()]
    moved_from_init = max(float((after[k] - first[k]).abs().max()) for k in floats)
    moved_from_scratch = max(float((scratch[k] - first[k]).abs().max()) for k in floats)
    assert moved_from_init < 1e-3 < moved_from_scratch
    assert fresh["steps"] == 1


def test_init_errors(toy_coco, tmp_path):
    train(_cfg(toy_coco, tmp_path, max_steps=1, val=None))
    ck = str(tmp_path / "det.pt")
    with pytest.raises(ValueError, match="expected init or resume, got both"):
        train(_cfg(toy_coco, tmp_path / "x", init=ck, resume=ck))
    with pytest.raises(ValueError, match=r"holds a 'fcos_tiny' model, expected preset 'fcos_small'"):
        train(_cfg(toy_coco, tmp_path / "y", init=ck, preset="fcos_small", overrides={}))


def test_schedule_progress():
    from maritime_sod.models.training import schedule_progress

    assert schedule_progress(25, 100) == pytest.approx(0.25)
    # a budget half spent, started at 0.6 of the schedule: 0.6 + 0.4 * 0.5 = 0.8 (beyond the step fraction 0.25)
    assert schedule_progress(25, 100, 0.6, 0.5) == pytest.approx(0.8)
    assert schedule_progress(90, 100, 0.0, 0.5) == pytest.approx(0.9)  # steps further than the budget
    assert schedule_progress(3, 0) == pytest.approx(3.0)  # no division by zero (the schedule clamps to 1)
