"""maritime_sod.models.training: a short run reduces the loss; resume; time bound; schedule; errors."""
import multiprocessing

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


# ----------------------------------------------------------------------------------------------------------------
# Sample-loading workers (TrainConfig.workers)
# ----------------------------------------------------------------------------------------------------------------
class _IndexSet:
    """A dataset whose sample i is an image filled with i (and one swimmer box)."""

    def __init__(self, n):
        self.n = n

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        return torch.full((3, 4, 4), float(i)), {"boxes": torch.tensor([[0.0, 0.0, 2.0, 2.0]]),
                                                 "labels": torch.tensor([1])}, None


def _expected_order(n, seed, epoch):
    # the documented rule: a permutation seeded with seed * 100003 + epoch
    return torch.randperm(n, generator=torch.Generator().manual_seed(seed * 100003 + epoch)).tolist()


def test_prefetcher_gives_each_epochs_order_in_batches_and_starts_over_on_a_jump():
    from maritime_sod.models.training import BatchPrefetcher

    n, bs, seed = 7, 3, 5
    before = len(multiprocessing.active_children())
    pf = BatchPrefetcher(_IndexSet(n), None, seed, bs, epochs=3, steps_per_epoch=3, workers=2)
    try:
        def ids(samples):
            return [int(img[0, 0, 0]) for img, _ in samples]

        e0, e1 = _expected_order(n, seed, 0), _expected_order(n, seed, 1)
        # epoch 0's three batches (the last one short: 7 = 3 + 3 + 1), then epoch 1 follows on its own
        assert [ids(pf.batch(0, b)) for b in range(3)] == [e0[0:3], e0[3:6], e0[6:7]]
        assert ids(pf.batch(1, 0)) == e1[0:3]
        # a jump (a resume) starts over from the asked key
        assert ids(pf.batch(2, 1)) == _expected_order(n, seed, 2)[3:6]
        assert ids(pf.batch(0, 2)) == e0[6:7]
        assert pf.batch(0, 2)[0][1]["labels"].tolist() == [1]  # asked again: starts over; targets come along
        assert len(multiprocessing.active_children()) == before + 2
    finally:
        pf.close()
    assert len(multiprocessing.active_children()) == before  # close() ends the workers


def test_sample_seeds_differ_per_sample_and_fit_in_63_bits():
    from maritime_sod.models.training import sample_seed

    keys = [(s, e, b, j) for s in (0, 1) for e in range(3) for b in range(4) for j in range(8)]
    seeds = [sample_seed(*k) for k in keys]
    assert len(set(seeds)) == len(keys)
    assert all(0 <= x < 2 ** 63 for x in seeds)
    assert sample_seed(3, 1, 2, 0) == sample_seed(3, 1, 2, 0)


def test_workers_give_the_same_run_with_any_count_and_resume_exactly(toy_coco, tmp_path):
    one = train(_cfg(toy_coco, tmp_path / "one", max_steps=5, val=None, workers=1))
    two = train(_cfg(toy_coco, tmp_path / "two", max_steps=5, val=None, workers=2))
    np.testing.assert_allclose(one["losses"], two["losses"], rtol=1e-5)
    train(_cfg(toy_coco, tmp_path / "res", max_steps=2, val=None, workers=2))
    resumed = train(_cfg(toy_coco, tmp_path / "res", max_steps=5, val=None, workers=2,
                         resume=str(tmp_path / "res" / "det.pt")))
    np.testing.assert_allclose(resumed["losses"], one["losses"][2:], rtol=1e-4)
    a = load_checkpoint(tmp_path / "one" / "det.pt")[0].state_dict()
    b = load_checkpoint(tmp_path / "two" / "det.pt")[0].state_dict()
    for k in a:
        torch.testing.assert_close(a[k], b[k])
    # the in-process loader (workers=0) draws one stream for the run: other batches, other losses
    zero = train(_cfg(toy_coco, tmp_path / "zero", max_steps=5, val=None))
    assert not np.allclose(zero["losses"], one["losses"])


def test_workers_errors(toy_coco, tmp_path):
    from maritime_sod.models.ddp import train_ddp

    with pytest.raises(ValueError, match="workers: expected an int >= 0, got -1"):
        train(_cfg(toy_coco, tmp_path, workers=-1))
    with pytest.raises(ValueError, match=r"workers: expected 0 under torchrun .*got 2"):
        train_ddp(_cfg(toy_coco, tmp_path, workers=2))


def _batch_norm_stats(model):
    return {n: (m.running_mean.clone(), m.running_var.clone(), int(m.num_batches_tracked))
            for n, m in model.named_modules() if isinstance(m, torch.nn.BatchNorm2d)}


def test_freeze_norm_keeps_the_batch_norm_statistics_of_the_init_weights(toy_coco, tmp_path):
    start = tmp_path / "start"
    train(_cfg(toy_coco, start, max_steps=2, val=None))
    before = _batch_norm_stats(load_checkpoint(start / "det.pt")[0])
    assert before  # the tiny backbone has BatchNorm layers
    frozen = train(_cfg(toy_coco, tmp_path / "frozen", max_steps=3, val=None, init=str(start / "det.pt"),
                        freeze_norm=True))
    model, ckpt = load_checkpoint(tmp_path / "frozen" / "det.pt")
    assert frozen["steps"] == 3 and ckpt["meta"]["train_config"]["freeze_norm"] is True
    for name, (mean, var, count) in _batch_norm_stats(model).items():
        torch.testing.assert_close(mean, before[name][0], rtol=0, atol=0)
        torch.testing.assert_close(var, before[name][1], rtol=0, atol=0)
        assert count == before[name][2]
    # the weights did train (the affine parameters of the frozen layers among them)
    start_sd = load_checkpoint(start / "det.pt")[0].state_dict()
    bn_weights = [k for k in start_sd if k.endswith(".weight") and k.rsplit(".", 1)[0] in before]
    assert bn_weights and any(not torch.equal(model.state_dict()[k], start_sd[k]) for k in bn_weights)
    # without it the same run moves the statistics
    train(_cfg(toy_coco, tmp_path / "free", max_steps=3, val=None, init=str(start / "det.pt")))
    free = _batch_norm_stats(load_checkpoint(tmp_path / "free" / "det.pt")[0])
    assert all(free[n][2] == before[n][2] + 3 for n in before)
    assert any(not torch.equal(free[n][0], before[n][0]) for n in before)


def test_freeze_batch_norm_and_train_mode():
    from maritime_sod.models.training import freeze_batch_norm, train_mode

    net = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4), torch.nn.GroupNorm(2, 4),
                              torch.nn.Sequential(torch.nn.BatchNorm1d(4)))
    assert freeze_batch_norm(net) == 2
    assert not net[1].training and not net[3][0].training and net[2].training and net[0].training
    train_mode(net)  # a plain train() undoes it
    assert net[1].training and net[3][0].training
    train_mode(net, freeze_norm=True)
    assert net.training and not net[1].training and not net[3][0].training and net[2].training
    assert freeze_batch_norm(torch.nn.Linear(2, 2)) == 0


def test_freeze_norm_error(toy_coco, tmp_path):
    with pytest.raises(ValueError, match="freeze_norm: expected a bool, got 'yes'"):
        train(_cfg(toy_coco, tmp_path, freeze_norm="yes"))
