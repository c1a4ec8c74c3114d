"""Helpers shared by the benchmark scripts."""
from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path
from typing import Callable, Dict, Iterable, Optional, Sequence

import torch


def machine_info() -> Dict[str, object]:
    """What the figures were measured on: CPU model, cores, torch version and threads, CUDA device if any."""
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }


def machine_summary(device: torch.device) -> str:
    """One line for tables and plot titles."""
    m = machine_info()
    text = f"{m['cpu']}, {m['cpu_count']} cores, torch {m['torch']} ({m['torch_threads']} threads)"
    if device.type == "cuda":
        text += f", GPU {torch.cuda.get_device_name(device)}"
    return text


def median_seconds(fn: Callable[[], object], device: torch.device, repeat: int, warmup: int = 2) -> float:
    """Median wall time of ``fn()`` over ``repeat`` calls after ``warmup`` ones, under ``torch.inference_mode``
    (CUDA synchronised around each call)."""
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    with torch.inference_mode():
        for _ in range(warmup):
            fn()
        times = []
        for _ in range(repeat):
            sync()
            t = time.perf_counter()
            fn()
            sync()
            times.append(time.perf_counter() - t)
    return statistics.median(times)


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A markdown table: the header, the separator line, then one line per row (cells as `str` gives them)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def save_figure(fig, path, dpi: int = 100) -> Path:
    """Render `fig` as PNG in memory and write it to `path` atomically (`maritime_sod.outputs`), so an interrupted
    run never leaves a half-written plot where the previous one was; closes the figure. Returns the path."""
    import io

    from maritime_sod.outputs import atomic_write_bytes

    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi)
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())  # creates the folder


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend, or None (with a message) when matplotlib is missing:
    the benchmarks then write their JSON only."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        import sys

        print("matplotlib is not installed: no plot (pip install 'maritime_sod[plots]')", file=sys.stderr)
        return None
    return plt


def default_output(given: Optional[str], shipped: Path, script: str, coco: Optional[str]) -> Path:
    """Where a benchmark writes: `given` when the user named an output; else `shipped` (a folder, or a file) for
    the built-in test set; else, for a run on the user's own annotations (`--coco FILE`), `runs/<script>_<FILE
    stem>` under the current directory (with `shipped`'s file name when `shipped` is a file), so such a run never
    replaces the shipped results in `benchmarks/results/`."""
    if given is not None:
        return Path(given)
    if coco is None:
        return shipped
    own = Path("runs") / f"{script}_{Path(coco).stem}"
    return own / shipped.name if shipped.suffix else own
