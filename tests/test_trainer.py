"""maritime_sod.trainer: the shared training loop (stopping rules, time budget, resume, logging, threads)."""
import io

import pytest
import torch

from maritime_sod.trainer import TrainingLoop, torch_threads

from conftest import FakeClock


def _recorder():
    calls = []

    def step(epoch, batch):
        calls.append((epoch, batch))
        return 1.0
    return calls, step


def test_runs_every_batch_of_every_epoch_in_order():
    calls, step = _recorder()
    ends = []
    out = TrainingLoop(epochs=2, steps_per_epoch=3, log_every=0, progress=False, stream=io.StringIO()).run(
        step, on_epoch_end=lambda e, complete: ends.append((e, complete)))
    assert calls == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]
    assert ends == [(1, True), (2, True)]
    assert (out.epoch, out.step, out.stopped, out.losses) == (2, 6, "epochs", [1.0] * 6)


def test_time_budget_of_this_invocation_with_a_fake_clock():
    # one minute per step, 2.5 min budget: after steps 1 and 2 (1, 2 min) it goes on, step 3 reaches 3 min
    calls, step = _recorder()
    ends = []
    loop = TrainingLoop(epochs=10, steps_per_epoch=100, max_minutes=2.5, log_every=0, progress=False,
                        stream=io.StringIO(), clock=FakeClock(60.0))
    out = loop.run(step, start_epoch=4, start_step=450, on_epoch_end=lambda e, c: ends.append((e, c)))
    # earlier runs (450 steps) do not count against the budget: exactly 3 more steps, the epoch cut short
    assert out.stopped == "max_minutes" and out.step == 453 and len(calls) == 3
    assert ends == [(4, False)] and out.seconds == pytest.approx(180.0)
    assert loop.time_fraction() == pytest.approx(180.0 / 150.0)


def test_tiny_budget_still_runs_one_step():
    calls, step = _recorder()
    out = TrainingLoop(epochs=3, steps_per_epoch=5, max_minutes=1e-9, log_every=0, progress=False,
                       stream=io.StringIO(), clock=FakeClock(1.0)).run(step)
    assert out.step == 1 and out.stopped == "max_minutes" and calls == [(0, 0)]


def test_resume_mid_epoch_skips_the_batches_done():
    calls, step = _recorder()
    out = TrainingLoop(epochs=2, steps_per_epoch=4, log_every=0, progress=False, stream=io.StringIO()).run(
        step, start_epoch=0, start_step=3)
    assert calls == [(0, 3), (1, 0), (1, 1), (1, 2), (1, 3)] and out.step == 8 and out.epoch == 2


def test_max_steps_counts_steps_of_earlier_runs():
    calls, step = _recorder()
    out = TrainingLoop(epochs=5, steps_per_epoch=4, max_steps=6, log_every=0, progress=False,
                       stream=io.StringIO()).run(step, start_epoch=1, start_step=4)
    assert out.stopped == "max_steps" and out.step == 6 and calls == [(1, 0), (1, 1)]


def test_loss_lines_are_logged_to_a_stream_that_is_not_a_terminal():
    stream = io.StringIO()
    losses = iter([{"cls": 1.0, "box": 2.0}, {"cls": 0.5, "box": 0.5}, {"cls": 0.0, "box": 1.0}])
    TrainingLoop(epochs=1, steps_per_epoch=3, log_every=2, progress=False, stream=stream).run(
        lambda e, b: next(losses))
    lines = stream.getvalue().splitlines()
    # step 2: mean of the totals 3.0 and 1.0; the parts of the last step; then the epoch line (mean of 3, 1, 1)
    assert "step 2 epoch 1 loss 2.0000 (cls 0.500 box 0.500)" in lines[0]
    assert "epoch 1/1: 3 steps, mean loss 1.6667, step 3" in lines[1] and len(lines) == 2


def test_progress_bar_goes_to_the_stream_when_forced():
    stream = io.StringIO()
    TrainingLoop(epochs=1, steps_per_epoch=2, log_every=0, progress=True, stream=stream).run(lambda e, b: 0.0)
    assert "epoch 1/1: 2/2" in stream.getvalue()


def test_agree_shares_the_budget_the_stop_and_the_loss_of_every_process():
    # what maritime_sod.models.ddp.agree does for two ranks, the other one 1.5x slower and with loss 3.0: this
    # process reads 1, 2, 3 min on its clock; the other reaches 3 min >= 2.5 after step 2, so both stop there
    seen = []

    def agree(stop, elapsed_s, loss):
        seen.append((stop, elapsed_s, loss))
        other = 1.5 * elapsed_s
        return stop or other >= 150.0, max(elapsed_s, other), (loss + 3.0) / 2

    calls, step = _recorder()
    loop = TrainingLoop(epochs=10, steps_per_epoch=100, max_minutes=2.5, log_every=0, progress=False,
                        stream=io.StringIO(), clock=FakeClock(60.0), agree=agree)
    out = loop.run(step)
    assert seen == [(False, 60.0, 1.0), (False, 120.0, 1.0)]  # this process alone would not have stopped
    assert out.stopped == "max_minutes" and out.step == 2 and len(calls) == 2
    assert out.losses == [2.0, 2.0]  # the agreed (mean) losses
    assert out.seconds == pytest.approx(180.0) and loop.time_fraction() == pytest.approx(180.0 / 150.0)


def test_agree_with_max_steps_and_quiet():
    stream = io.StringIO()
    seen = []

    def agree(stop, elapsed_s, loss):
        seen.append(stop)
        return stop, elapsed_s, loss

    calls, step = _recorder()
    out = TrainingLoop(epochs=3, steps_per_epoch=2, max_steps=3, log_every=1, progress=True, stream=stream,
                       agree=agree, quiet=True).run(step)
    assert seen == [False, False, True] and out.stopped == "max_steps" and out.step == 3
    assert stream.getvalue() == ""  # quiet: no bar, no loss or epoch lines


@pytest.mark.parametrize("kwargs, match", [
    (dict(epochs=0), r"epochs: expected an int >= 1, got 0"),
    (dict(steps_per_epoch=0), r"steps_per_epoch: expected an int >= 1, got 0"),
    (dict(max_steps=0), r"max_steps: expected None or an int >= 1, got 0"),
    (dict(max_minutes=0.0), r"max_minutes: expected a positive number or None, got 0.0"),
    (dict(max_minutes=float("nan")), r"max_minutes: expected a positive number or None, got nan"),
    (dict(log_every=-1), r"log_every: expected an int >= 0, got -1"),
    (dict(agree=3), r"agree: expected None or a callable, got int"),
])
def test_bad_settings(kwargs, match):
    base = dict(epochs=1, steps_per_epoch=1)
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        TrainingLoop(**base)


def test_torch_threads_restores_the_setting_even_after_an_error():
    before = torch.get_num_threads()
    target = 1 if before != 1 else 2
    with pytest.raises(RuntimeError):
        with torch_threads(target):
            assert torch.get_num_threads() == target
            raise RuntimeError("boom")
    assert torch.get_num_threads() == before
    with torch_threads(None):
        assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match=r"threads: expected None or an int >= 1, got 0"):
        with torch_threads(0):
            pass
