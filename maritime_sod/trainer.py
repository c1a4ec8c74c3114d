"""The one training loop of the package, shared by the detector (`maritime_sod.models.training.train`), its
several-process form (`maritime_sod.models.ddp.train_ddp`, one loop per rank) and the VAE
(`maritime_sod.vae.train.train_vae`).

`TrainingLoop` runs `step(epoch, batch)` over epochs of `steps_per_epoch` batches and owns what every trainer
need the same way:

- **stopping**: after `epochs` epochs, after `max_steps` optimisation steps in total (counting steps done before a
  resume), or when the time budget is spent, whichever comes first; `stopped` says which ("epochs", "max_steps",
  "max_minutes"). At least one step always runs.
- **time budget** (`max_minutes`): the wall-clock budget of *this invocation*, measured from `run()`: a run resumed
  with `--max-minutes 0.5` trains for half a minute more, whatever the earlier runs took (before, the budget
  counted the earlier run too, so such a resume stopped after one step). The budget is checked after every step,
  so a step in progress is finished, and the caller then validates and saves. `time_fraction()` is the share of
  the budget spent, for learning-rate schedules.
- **resume**: `run(start_epoch, start_step)` continues mid-epoch: the batches of the current epoch already done
  (`start_step - start_epoch * steps_per_epoch`) are skipped, so the caller's per-epoch data order (a function of
  the seed and the epoch) gives the same batches as an uninterrupted run.
- **progress**: a progress bar per epoch on stderr when `progress` is True, or None and stderr is a terminal.
- **loss log**: a line `step N epoch E loss L (parts) ...` every `log_every` steps and one per epoch, on stderr,
  whether or not stderr is a terminal (`log_every=0`: epoch lines only).
- **threads**: `torch_threads(n)` sets `torch.set_num_threads` for a block and restores the previous value.
- **several processes** (`agree=`): after every step the loop hands its stopping decision, its elapsed time and
  the step's loss to `agree(stop, elapsed_s, loss) -> (stop, elapsed_s, loss)` and goes on with what it returns:
  `maritime_sod.models.ddp.agree` (one all-gather: any rank stops, the largest elapsed time, the mean loss), so
  every rank stops after the same step, sees the same elapsed time (the time budget is shared, and a schedule
  reading `time_fraction()` gives every rank the same learning rate) and records the same losses. The rules above
  are the same with and without it. `quiet=True` silences the bar and the log lines (the ranks other than 0).

The clock is `CLOCK` (`time.perf_counter`), read once at the start and once after each step; `clock=` (or
replacing `CLOCK`, as the tests do) substitutes another, e.g. a fake clock that makes time budgets deterministic.
"""
from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, Dict, Iterator, List, Optional, TextIO, Tuple, Union

import torch

from .validation import check_int, check_number

__all__ = ["TrainingLoop", "LoopResult", "torch_threads", "log_line", "CLOCK"]

#: The clock of `TrainingLoop` when none is given: seconds, monotonic.
CLOCK: Callable[[], float] = time.perf_counter

StepOutput = Union[float, Dict[str, float]]
#: `agree(stop, elapsed_s, loss) -> (stop, elapsed_s, loss)`: the decision of all processes of a job (module docstring).
Agree = Callable[[bool, float, float], Tuple[bool, float, float]]


@contextmanager
def torch_threads(threads: Optional[int]) -> Iterator[None]:
    """`torch.set_num_threads(threads)` inside the block, the previous value restored after it (None: unchanged).

    Raises:
        ValueError: `threads` not None or an int >= 1.
    """
    threads = check_int("threads", threads, 1, allow_none=True)
    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


def log_line(msg: str, stream: Optional[TextIO] = None) -> None:
    """`HH:MM:SS msg` on `stream` (default stderr), flushed."""
    stream = sys.stderr if stream is None else stream
    stream.write(time.strftime("%H:%M:%S ") + msg + "\n")
    stream.flush()


@dataclass
class LoopResult:
    """What `TrainingLoop.run` did: `epoch` (completed epochs in total), `step` (steps in total), `stopped`
    ("epochs", "max_steps" or "max_minutes"), `losses` (the total loss of every step of this invocation) and
    `seconds` (this invocation's wall time)."""

    epoch: int
    step: int
    stopped: str
    losses: List[float] = field(default_factory=list)
    seconds: float = 0.0


class TrainingLoop:
    """Epochs of steps with the stopping, budget, resume, progress and logging rules of the module docstring.

    Args:
        epochs: number of epochs in total (>= 1).
        steps_per_epoch: batches per epoch (>= 1).
        max_steps: stop after this many steps in total (None: no limit).
        max_minutes: time budget of this invocation in minutes (> 0; None: no budget).
        progress: progress bar per epoch (None: when stderr is a terminal).
        log_every: a loss line every this many steps (0: only at the end of each epoch).
        desc: label of the progress bar and the log lines ("epoch" gives "epoch 3/20").
        stream: where log lines and the bar go (default stderr).
        clock: seconds, monotonic (default `CLOCK`, looked up when the loop is made).
        agree: `agree(stop, elapsed_s, loss) -> (stop, elapsed_s, loss)` called after every step (several
            processes, see the module docstring); None: this process decides alone.
        quiet: no progress bar and no log lines.

    Raises:
        ValueError: a bad setting (the message names it).
    """

    def __init__(self, epochs: int, steps_per_epoch: int, max_steps: Optional[int] = None,
                 max_minutes: Optional[float] = None, progress: Optional[bool] = None, log_every: int = 50,
                 desc: str = "epoch", stream: Optional[TextIO] = None,
                 clock: Optional[Callable[[], float]] = None, agree: Optional[Agree] = None,
                 quiet: bool = False) -> None:
        self.epochs = check_int("epochs", epochs, 1)
        self.steps_per_epoch = check_int("steps_per_epoch", steps_per_epoch, 1)
        self.max_steps = check_int("max_steps", max_steps, 1, allow_none=True)
        self.max_minutes = check_number("max_minutes", max_minutes, 0.0, low_open=True, allow_none=True,
                                        what="a positive number or None")
        self.log_every = check_int("log_every", log_every, 0)
        self.progress = progress
        self.desc = desc
        self.stream = stream
        self.clock = CLOCK if clock is None else clock
        if agree is not None and not callable(agree):
            raise ValueError(f"agree: expected None or a callable, got {type(agree).__name__}")
        self.agree = agree
        self.quiet = bool(quiet)
        self._t0: Optional[float] = None
        self._now: Optional[float] = None

    # -- time ---------------------------------------------------------------------------------------------------

    def elapsed(self) -> float:
        """Seconds of this invocation up to the last clock reading (0 before `run`); with `agree`, the agreed
        elapsed time of the last step (the same on every process)."""
        return 0.0 if self._t0 is None or self._now is None else self._now - self._t0

    def time_fraction(self) -> float:
        """Share of the time budget spent (0 without a budget), at the last clock reading."""
        return 0.0 if self.max_minutes is None else self.elapsed() / (60.0 * self.max_minutes)

    def budget_spent(self) -> bool:
        return self.max_minutes is not None and self.elapsed() >= 60.0 * self.max_minutes

    # -- the loop -----------------------------------------------------------------------------------------------

    def run(self, step: Callable[[int, int], StepOutput], start_epoch: int = 0, start_step: int = 0,
            on_epoch_end: Optional[Callable[[int, bool], None]] = None) -> LoopResult:
        """Run `step(epoch, batch)` (0-based epoch, batch within the epoch; returns the total loss, or a dict of
        named losses whose sum is the total) until a stopping rule fires.

        Args:
            start_epoch, start_step: completed epochs and steps of earlier runs (resume).
            on_epoch_end: `on_epoch_end(epoch, complete)` after each epoch with `epoch` the number of completed
                epochs (`complete=True`), and once for an epoch cut short by `max_steps` / the budget
                (`complete=False`, `epoch` unchanged); validation and checkpoints go there.
        """
        from .progress import progress as bar

        epoch = check_int("start_epoch", start_epoch, 0)
        n = check_int("start_step", start_step, 0)
        self._t0 = self._now = self.clock()
        losses: List[float] = []
        stopped = "epochs"
        show = self.progress if self.progress is not None else (hasattr(sys.stderr, "isatty") and sys.stderr.isatty())
        show = show and not self.quiet
        while epoch < self.epochs and stopped == "epochs":
            first = max(n - epoch * self.steps_per_epoch, 0)  # > 0 only right after a mid-epoch resume
            batches = range(first, self.steps_per_epoch)
            it = bar(batches, total=len(batches), desc=f"{self.desc} {epoch + 1}/{self.epochs}", force=True,
                     stream=self.stream) if show else batches
            epoch_losses: List[float] = []
            for b in it:
                total, parts = _total(step(epoch, b))
                n += 1
                self._now = self.clock()
                steps_done = self.max_steps is not None and n >= self.max_steps
                stop = steps_done or self.budget_spent()
                if self.agree is not None:  # every process goes on with the same decision, time and loss
                    stop, elapsed_s, total = self.agree(stop, self.elapsed(), total)
                    stop, self._now = bool(stop), self._t0 + float(elapsed_s)
                losses.append(total)
                epoch_losses.append(total)
                if self.log_every and n % self.log_every == 0:
                    self._log(n, epoch, losses[-self.log_every:], parts)
                if stop:
                    stopped = "max_steps" if steps_done else "max_minutes"
                    break
            else:
                epoch += 1
                self._log_epoch(epoch, n, epoch_losses)
                if on_epoch_end is not None:
                    on_epoch_end(epoch, True)
                continue
            self._log_epoch(epoch + 1, n, epoch_losses, partial=True)
            if on_epoch_end is not None:
                on_epoch_end(epoch, False)
        return LoopResult(epoch=epoch, step=n, stopped=stopped, losses=losses, seconds=self.elapsed())

    # -- logging ------------------------------------------------------------------------------------------------

    def _log(self, n: int, epoch: int, recent: List[float], parts: Dict[str, float]) -> None:
        if self.quiet:
            return
        detail = " (" + " ".join(f"{k} {v:.3f}" for k, v in parts.items()) + ")" if len(parts) > 1 else ""
        log_line(f"step {n} {self.desc} {epoch + 1} loss {sum(recent) / len(recent):.4f}{detail} "
                 f"{self.elapsed() / 60:.1f} min", self.stream)

    def _log_epoch(self, epoch: int, n: int, epoch_losses: List[float], partial: bool = False) -> None:
        if not epoch_losses or self.quiet:
            return
        mean = sum(epoch_losses) / len(epoch_losses)
        what = f"{self.desc} {epoch}/{self.epochs}" + (" (stopped early)" if partial else "")
        log_line(f"{what}: {len(epoch_losses)} steps, mean loss {mean:.4f}, step {n}, "
                 f"{self.elapsed() / 60:.1f} min", self.stream)


def _total(out: StepOutput) -> "tuple[float, Dict[str, float]]":
    """A step's output as (total loss, named parts)."""
    if isinstance(out, dict):
        parts = {str(k): float(v) for k, v in out.items()}
        return float(sum(parts.values())), parts
    return float(out), {}
