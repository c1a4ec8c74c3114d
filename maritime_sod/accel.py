"""The GPU path of the commands: mixed precision (`--amp`) and decoding ahead (`--workers`).

* `autocast(device, amp)`: `torch.autocast` for "bf16" or "fp16" (None: a no-op context). bf16 keeps float32's
  range (no overflow in the head's logits) and is the choice on recent GPUs and on CPU; fp16 is for GPUs without
  bf16 (Volta, Turing, Jetson Xavier). The detector's outputs are returned in float32 either way, and merging
  runs in float32.
* `add_detect_options(parser)` / `wrap_detect(args, detect)`: the `detect` command's `--amp bf16|fp16` and
  `--workers N` options (registered with `maritime_sod.commands.detect.register_extension`); `--workers` is
  read by the command's image loop (`maritime_sod.data.loader.FrameLoader`).
"""
from __future__ import annotations

import argparse
import contextlib
from typing import Any, Callable, ContextManager, Dict, List, Optional

__all__ = ["AMP_DTYPES", "amp_dtype", "autocast", "add_detect_options", "wrap_detect", "float32_outputs"]

#: `--amp` choices.
AMP_DTYPES = ("bf16", "fp16")


def amp_dtype(amp: Optional[str], option: str = "--amp"):
    """The torch dtype of an `--amp` value ("bf16", "fp16"; None: None)."""
    import torch

    if amp is None:
        return None
    table = {"bf16": torch.bfloat16, "fp16": torch.float16}
    if amp not in table:
        raise ValueError(f"{option}: expected one of {list(AMP_DTYPES)}, got {amp!r}")
    return table[amp]


def autocast(device: Any, amp: Optional[str]) -> ContextManager[Any]:
    """`torch.autocast(device.type, dtype)` for `amp` ("bf16" | "fp16"), or a no-op context for None."""
    import torch

    dtype = amp_dtype(amp)
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=dtype)


def float32_outputs(preds: List[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """Detector dicts with every floating tensor (boxes, scores) as float32."""
    import torch

    return [{k: (v.float() if isinstance(v, torch.Tensor) and v.is_floating_point() else v) for k, v in p.items()}
            for p in preds]


def add_detect_options(parser: argparse.ArgumentParser) -> None:
    """`--amp` and `--workers` of `maritime-sod detect`."""
    def workers(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = -1
        if value < 0:
            raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
        return value

    parser.add_argument("--amp", choices=AMP_DTYPES, default=None,
                        help="mixed precision for the detector (bf16: recent GPUs and CPUs; fp16: older GPUs); "
                             "default float32")
    parser.add_argument("--workers", type=workers, default=0, metavar="N",
                        help="processes decoding the next images while the detector works (default 0: decode in "
                             "the main process); on CUDA the frames are pinned for an asynchronous copy")


def wrap_detect(args: argparse.Namespace, detect: Callable[..., List[Dict[str, Any]]]) -> Callable[..., Any]:
    """The detect callable under `torch.autocast` when `--amp` is given (outputs in float32)."""
    amp = getattr(args, "amp", None)
    if amp is None:
        return detect
    from .commands._common import resolve_device

    device = resolve_device(getattr(args, "device", None))
    amp_dtype(amp)

    def detect_amp(images, altitudes, metas):
        with autocast(device, amp):
            preds = detect(images, altitudes, metas)
        return float32_outputs(preds)

    return detect_amp
