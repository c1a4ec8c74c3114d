"""Helpers shared by the benchmark scripts."""
from __future__ import annotations

import os
import platform
import statistics
import time
from typing import Callable, Dict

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
