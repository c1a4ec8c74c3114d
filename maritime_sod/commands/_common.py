"""Helpers shared by the subcommands: option types and checks that name the option, the device check, and the
per-item failure policy of batch commands (`BatchRun`).

Per-item failure policy (detect, anomaly; tile-dataset for its source images): an input that cannot be read is
reported on stderr (`maritime-sod COMMAND: skipped FILE: reason`) and skipped, the results for the others are
written, the summary lists what was skipped, `OUT/run.json` records it, and the exit status is 1
(`maritime_sod.outputs.EXIT_SKIPPED`). `--strict` stops at the first bad input instead (exit status 2). Ctrl-C
stops the loop: the results of the inputs done so far are written (atomically), `run.json` says
`"status": "interrupted"`, and the exit status is 130. `run.json`'s status is one of "complete",
"complete_with_skips", "interrupted" and "failed" (an error stopped the run; `error` holds it).
"""
from __future__ import annotations

import argparse
import datetime
import math
import sys
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, TypeVar

from ..outputs import EXIT_INTERRUPTED, EXIT_OK, EXIT_SKIPPED

__all__ = ["finite_float", "positive_int", "nonnegative_float", "resolve_device", "check_unit_interval",
           "check_tile_options", "tile_limit_message", "one_line", "BatchRun", "image_file_option",
           "command_line", "running_command"]

T = TypeVar("T")

#: the arguments `maritime_sod.cli.main` runs (None: not inside `main`; `command_line` then reads `sys.argv`)
_RUNNING: Optional[List[str]] = None


class running_command:
    """`with running_command(args):` — what `command_line` records while a command runs (`maritime_sod.cli.main`
    sets it to the arguments it was given, so `main([...])` called from Python records those, not the caller's
    `sys.argv`); the previous value is restored on exit."""

    def __init__(self, args: Sequence[str]) -> None:
        self.args = [str(a) for a in args]
        self._before: Optional[List[str]] = None

    def __enter__(self) -> "running_command":
        global _RUNNING
        self._before, _RUNNING = _RUNNING, self.args
        return self

    def __exit__(self, *exc: Any) -> None:
        global _RUNNING
        _RUNNING = self._before


def command_line() -> str:
    """The command being run, as `run.json` and checkpoints record it: `maritime-sod ARGS...`, each
    argument shell-quoted (`shlex.quote`), ARGS those `maritime_sod.cli.main` was given (outside `main`:
    `sys.argv[1:]`)."""
    import shlex

    args = _RUNNING if _RUNNING is not None else sys.argv[1:]
    return "maritime-sod " + " ".join(shlex.quote(a) for a in args)


def one_line(exc: BaseException) -> str:
    """The message of `exc` on one line (whitespace runs, newlines included, become one space)."""
    text = " ".join(str(exc).split())
    if isinstance(exc, KeyError) and text.startswith("'"):
        text = f"missing key {text}"
    return text or type(exc).__name__


def finite_float(text: str) -> float:
    """argparse type: a finite float (NaN and infinities are refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def nonnegative_float(text: str) -> float:
    """argparse type: a finite float >= 0."""
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an int > 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def check_unit_interval(value: float, option: str, open_low: bool = False) -> float:
    """`value` in [0, 1] (or (0, 1] with `open_low`), else a ValueError naming `option`."""
    ok = math.isfinite(value) and (0.0 < value <= 1.0 if open_low else 0.0 <= value <= 1.0)
    if not ok:
        raise ValueError(f"{option}: expected a number in {'(0, 1]' if open_low else '[0, 1]'}, got {value!r}")
    return value


def check_tile_options(tile_size: int, overlap: float, size_option: str = "--tile-size",
                       overlap_option: str = "--overlap") -> None:
    """Tile side > 0 and overlap ratio in [0, 1) (so the tile step is >= 1 px), named as the user typed them."""
    if not isinstance(tile_size, int) or tile_size <= 0:
        raise ValueError(f"{size_option}: expected a positive number of pixels, got {tile_size!r}")
    if not (math.isfinite(overlap) and 0.0 <= overlap < 1.0):
        raise ValueError(f"{overlap_option}: expected a ratio in [0, 1), got {overlap!r}")


def check_tile_fitting(max_stretch: Optional[float], max_tile_side: Optional[int], tile_size: int = 640,
                       size_label: str = "the tile size") -> None:
    """`--max-stretch` (a share >= 0) and `--max-tile-side` (a side >= the tile size `tile_size`, named
    `size_label` in the message) as the tiled commands and benchmarks take them; a stretch > 0 with a side is two
    ways of fitting tiles (a stretch of 0 with one is `maritime_sod.models.pipeline.tiling_options`' own value)."""
    if max_stretch is not None and not (math.isfinite(max_stretch) and max_stretch >= 0):
        raise ValueError(f"--max-stretch: expected a share >= 0 (e.g. 0.25), got {max_stretch!r}")
    if max_tile_side is None:
        return
    if max_tile_side < tile_size:
        raise ValueError(f"--max-tile-side: expected a side >= {size_label} {tile_size}, got {max_tile_side}")
    if max_stretch:
        raise ValueError(f"--max-tile-side: cannot be combined with --max-stretch {max_stretch:g} (two ways of "
                         "fitting tiles; give one)")


def tile_limit_message(exc: Exception, size_option: str, size: Any, overlap_option: str, overlap: Any) -> str:
    """A `maritime_sod.tiling.grid.TileLimitError` told with the options the user typed."""
    return (f"{size_option} {size} with {overlap_option} {overlap} (a step of {exc.step} px) cuts a "
            f"{exc.width}x{exc.height} frame into {exc.count:,} tiles, more than the {exc.max_tiles:,} allowed per "
            f"frame: use a larger {size_option} or a smaller {overlap_option}")


def resolve_device(value: Optional[str], option: str = "--device"):
    """The torch device for `value` (None: cuda when available, else cpu), checked to exist on this machine."""
    import torch

    if value is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(value)
    except (RuntimeError, ValueError, TypeError):
        raise ValueError(f"{option}: expected cpu, cuda or cuda:N, got {value!r}") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{option} {value}: no CUDA GPU is available on this machine (torch "
                             f"{torch.__version__}); use --device cpu")
        count = torch.cuda.device_count()
        if device.index is not None and device.index >= count:
            raise ValueError(f"{option} {value}: this machine has {count} CUDA device(s) (cuda:0 to cuda:{count - 1})")
    elif device.type == "mps":
        mps = getattr(torch.backends, "mps", None)
        if mps is None or not mps.is_available():
            raise ValueError(f"{option} {value}: MPS is not available on this machine; use --device cpu")
    elif device.type != "cpu":
        raise ValueError(f"{option}: expected cpu, cuda or cuda:N, got {value!r}")
    return device


def image_file_option(value: Optional[str], option: str) -> Optional[Path]:
    """An output image path given by an option: its extension must be one OpenCV writes."""
    if value is None:
        return None
    from ..outputs import IMAGE_WRITE_EXTENSIONS, check_output_file

    p = Path(value)
    if p.suffix.lower() not in IMAGE_WRITE_EXTENSIONS:
        raise ValueError(f"{option} {value!r}: expected an image file name ending in one of "
                         f"{', '.join(IMAGE_WRITE_EXTENSIONS)}, got {p.suffix or 'no extension'!r}")
    return check_output_file(p, option)


class BatchRun:
    """The per-item failure policy of a batch command (see the module docstring).

    Args:
        command: the subcommand name, for messages.
        strict: abort at the first bad input (re-raise) instead of skipping it.
    """

    #: Errors that mean "this input cannot be used" (decoding, a missing file, a bad meta value).
    ITEM_ERRORS = (ValueError, FileNotFoundError, PermissionError, IsADirectoryError)

    def __init__(self, command: str, strict: bool = False) -> None:
        self.command = command
        self.strict = bool(strict)
        self.skipped: List[Dict[str, str]] = []
        self.done = 0
        self.interrupted = False
        self.failed: Optional[str] = None  # the error that stopped the run, if any
        self.started = datetime.datetime.now().isoformat(timespec="seconds")

    def read(self, path: Path, fn: Callable[[], T]) -> Optional[T]:
        """`fn()` (reading one input), or None after reporting and recording the failure (unless strict)."""
        try:
            return fn()
        except self.ITEM_ERRORS as exc:
            reason = one_line(exc)
            if str(path) not in reason:
                reason = f"{path}: {reason}"
            if self.strict:
                raise ValueError(f"{reason} (--strict: stopped at the first bad input)") from None
            print(f"maritime-sod {self.command}: skipped {path}: {one_line(exc)}", file=sys.stderr, flush=True)
            self.skipped.append({"file": str(path), "error": one_line(exc)})
            return None

    @property
    def status(self) -> str:
        if self.failed is not None:
            return "failed"
        if self.interrupted:
            return "interrupted"
        return "complete_with_skips" if self.skipped else "complete"

    def exit_code(self) -> int:
        if self.interrupted:
            return EXIT_INTERRUPTED
        return EXIT_SKIPPED if self.skipped else EXIT_OK

    def record(self, total: int, **extra: Any) -> Dict[str, Any]:
        """The `run.json` content."""
        rec = {"command": command_line(), "status": self.status, "inputs": total,
               "done": self.done, "skipped": self.skipped, "started": self.started,
               "finished": datetime.datetime.now().isoformat(timespec="seconds"), **extra}
        if self.failed is not None:
            rec["error"] = self.failed
        return rec

    def report(self, total: int, out: Path) -> None:
        """Print the skipped inputs and the interruption, if any (the command prints its own summary line)."""
        if self.skipped:
            names = ", ".join(Path(s["file"]).name for s in self.skipped[:10])
            more = f" and {len(self.skipped) - 10} more" if len(self.skipped) > 10 else ""
            print(f"skipped {len(self.skipped)} of {total} input(s) that could not be read: {names}{more} "
                  f"(reasons above and in {out / 'run.json'})")
        if self.interrupted:
            print(f"interrupted: results for the {self.done} of {total} input(s) done so far are in {out} "
                  f"(run.json says \"interrupted\")")


def names_for(paths: Sequence[Path], suffix: str, tag: str = "") -> Dict[Path, str]:
    """`maritime_sod.outputs.output_names` (the deterministic collision rule)."""
    from ..outputs import output_names

    return output_names(paths, suffix, tag)


def add_rescorer_arg(p: argparse.ArgumentParser, where: str, threshold: Optional[str] = None) -> None:
    """`--rescorer auto|none|default|CKPT` (the candidate classifier, `maritime_sod.models.rescore`), shared by
    `detect`, `track` and the benchmarks; `where`: what it re-scores, `threshold`: what its calibrated threshold
    replaces (None: no threshold is involved). Resolved by `rescorer_option` (the benchmarks:
    `benchmarks.fps_vs_map.rescorer_from_args`)."""
    replaces = "" if threshold is None else f"; its calibrated threshold replaces {threshold}"
    p.add_argument("--rescorer", default="auto", metavar="auto|none|default|CKPT",
                   help=f"re-score {where} with a candidate classifier (maritime_sod.models.rescore), after the "
                        "zoom verification: 'auto' (the default) the shipped maritime_sod/weights/rescorer.pt "
                        "with the shipped detector (or a byte-identical copy) and none with other --weights, "
                        "'none' off, 'default' the shipped one, or a checkpoint of maritime-sod train-rescorer"
                        + replaces)


def check_rescorer_option(value: Optional[str]) -> None:
    """`--rescorer VALUE` names a rescorer (`maritime_sod.models.rescore.check_rescorer_name`), else a
    FileNotFoundError naming the option; run with the other option checks, before anything is written."""
    from ..models.rescore import check_rescorer_name

    try:
        check_rescorer_name(value)
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"--rescorer: {exc}") from exc


def rescorer_option(value: Optional[str], weights: Optional[str]):
    """The `CandidateRescorer` (or None) of `--rescorer VALUE` with `--weights WEIGHTS` (None: the shipped
    detector; `maritime_sod.models.rescore.rescorer_from_name`); errors name the option."""
    from ..models.rescore import rescorer_from_name

    try:
        return rescorer_from_name(value, weights)
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"--rescorer: {exc}") from exc
    except ValueError as exc:
        raise ValueError(f"--rescorer: {exc}") from exc
