"""Decoding the next frames while the model works: `FrameLoader`.

A command that detects image after image spends the decoding time (JPEG/PNG/TIFF, tens of milliseconds for a
4K frame) idle on the GPU. `FrameLoader` decodes ahead in `torch.utils.data.DataLoader` worker processes, in
order, as `Tensor[3, H, W]` uint8 (a quarter of the float32 bytes cross to the device; the float conversion
happens there), in pinned memory on CUDA so that the copy to the GPU can overlap the computation
(`non_blocking=True`). An image that cannot be read is not an error of the loader: its exception is handed over
in its turn, so the command's per-item failure policy (`maritime_sod.commands._common.BatchRun`) still applies.

With `workers=0` every frame is decoded in the calling process when it is asked for (today's behaviour).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterator, List, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor

__all__ = ["FrameLoader", "decode_uint8"]

PathLike = Union[str, Path]


def decode_uint8(path: PathLike) -> Tensor:
    """`maritime_sod.data.image.load_image(path, dtype=torch.uint8)`: Tensor[3, H, W] uint8 RGB."""
    from .image import load_image

    return load_image(path, dtype=torch.uint8)


class _Frames(torch.utils.data.Dataset):
    """(index, image or the exception its decoding raised) per file; run in the loader's workers."""

    def __init__(self, files: Sequence[Path], decode: Callable[[Path], Tensor]) -> None:
        self.files = list(files)
        self.decode = decode

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> Tuple[int, Any]:
        try:
            return i, self.decode(self.files[i])
        except Exception as exc:  # noqa: BLE001 - handed to the consumer, which applies its failure policy
            return i, exc


class FrameLoader:
    """Frames of `files`, decoded ahead by `workers` processes, handed out in order.

    Args:
        files: the image files, in the order they will be asked for.
        workers: decoding processes (0: decode in the caller, on demand).
        device: the device the frames go to; a CUDA device pins the decoded frames (page-locked memory) so
            that `frame.to(device, non_blocking=True)` overlaps the GPU's work. None: CUDA when available
            (the commands' `--device` default), else CPU (no pinning).
        prefetch: frames decoded ahead per worker (DataLoader's `prefetch_factor`).
        decode: `decode(path) -> Tensor[3, H, W]` (default `decode_uint8`); must be picklable with workers.

    Use `get(path)` once per file in order (it returns the frame, or raises what decoding raised), or iterate
    `(path, frame or exception)` pairs. `close()` stops the workers (also at garbage collection).

    Raises:
        ValueError: `workers` or `prefetch` out of range.
    """

    def __init__(self, files: Sequence[PathLike], workers: int = 0, device: Any = None, prefetch: int = 2,
                 decode: Optional[Callable[[Path], Tensor]] = None) -> None:
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 0:
            raise ValueError(f"workers: expected an integer >= 0, got {workers!r}")
        if not isinstance(prefetch, int) or prefetch < 1:
            raise ValueError(f"prefetch: expected an integer >= 1, got {prefetch!r}")
        self.files: List[Path] = [Path(f) for f in files]
        self.workers = workers
        dev = torch.device(device) if device is not None else None
        self.pin_memory = torch.cuda.is_available() and (dev is None or dev.type == "cuda")
        self.decode = decode or decode_uint8
        self.prefetch = prefetch
        self._next = 0
        self._it: Optional[Iterator[Tuple[int, Any]]] = None

    def __len__(self) -> int:
        return len(self.files)

    def _iterator(self) -> Iterator[Tuple[int, Any]]:
        dataset = _Frames(self.files, self.decode)
        if self.workers == 0:
            return (self._pin(item) for item in (dataset[i] for i in range(len(dataset))))
        loader = torch.utils.data.DataLoader(dataset, batch_size=None, shuffle=False, num_workers=self.workers,
                                             pin_memory=self.pin_memory, prefetch_factor=self.prefetch,
                                             persistent_workers=False)
        return iter(loader)

    def _pin(self, item: Tuple[int, Any]) -> Tuple[int, Any]:
        i, value = item
        if self.pin_memory and isinstance(value, Tensor):
            value = value.pin_memory()
        return i, value

    def get(self, path: PathLike) -> Tensor:
        """The next frame, which must be `path`'s; raises the exception its decoding raised.

        Raises:
            RuntimeError: `path` is not the next file in order (a caller's bug, not a bad image: it is not one
                of the errors the commands skip an image for; the message names both).
        """
        if self._next >= len(self.files):
            raise RuntimeError(f"path: expected no more frames (all {len(self.files)} handed out), got {str(path)!r}")
        expected = self.files[self._next]
        if Path(path) != expected:
            raise RuntimeError(f"path: expected the next file in order, {str(expected)!r}, got {str(path)!r}")
        if self._it is None:
            self._it = self._iterator()
        i, value = next(self._it)
        self._next += 1
        if isinstance(value, BaseException):
            raise value
        return value

    def __iter__(self) -> Iterator[Tuple[Path, Any]]:
        for i, value in self._iterator():
            yield self.files[i], value

    def close(self) -> None:
        """Stop the workers (the frames not yet asked for are dropped)."""
        it, self._it = self._it, None
        shutdown = getattr(it, "_shutdown_workers", None)
        if shutdown is not None:
            shutdown()

    def __enter__(self) -> "FrameLoader":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
