"""A tiny progress bar on stderr: count, rate and ETA (no dependency). Used by the training loop
(`maritime_sod.trainer`), the data generators and the commands."""
from __future__ import annotations

import sys
import time
from typing import Iterable, Iterator, Optional, TypeVar

__all__ = ["progress"]

T = TypeVar("T")


def _fmt_time(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


def progress(iterable: Iterable[T], total: Optional[int] = None, desc: str = "", force: bool = False,
             stream=None, min_interval: float = 0.5) -> Iterator[T]:
    """Yield from ``iterable`` while printing ``desc: n/total rate it/s ETA`` to stderr.

    Args:
        iterable: anything iterable.
        total: number of items (default ``len(iterable)`` when it has one).
        desc: label printed first.
        force: print even when the stream is not a TTY (then one line per update instead of ``\\r``).
        stream: output stream (default ``sys.stderr``).
        min_interval: seconds between updates.
    """
    stream = sys.stderr if stream is None else stream
    if total is None:
        try:
            total = len(iterable)  # type: ignore[arg-type]
        except TypeError:
            total = None
    tty = hasattr(stream, "isatty") and stream.isatty()
    if not (tty or force):
        yield from iterable
        return
    end = "\r" if tty else "\n"
    start = last = time.perf_counter()
    n = 0

    def line() -> str:
        el = time.perf_counter() - start
        rate = n / el if el > 0 else 0.0
        tot = f"/{total}" if total is not None else ""
        eta = f" ETA {_fmt_time((total - n) / rate)}" if total is not None and rate > 0 else ""
        return f"{desc + ': ' if desc else ''}{n}{tot} {rate:.2f} it/s elapsed {_fmt_time(el)}{eta}"

    for item in iterable:
        yield item
        n += 1
        now = time.perf_counter()
        if now - last >= min_interval or (total is not None and n == total):
            last = now
            stream.write(line() + end)
            stream.flush()
    if tty:
        stream.write("\n")
        stream.flush()
