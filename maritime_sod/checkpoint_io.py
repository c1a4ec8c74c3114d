"""Safe reading and atomic writing of the project's `torch.save` checkpoints.

Every checkpoint maritime_sod reads goes through `read_checkpoint`, which loads with
`torch.load(weights_only=True)`: only tensors and plain values (dict, list, tuple, str, numbers, bool, None) can
come out of the file, and a pickle that would call a function while loading (e.g. `os.system`) is refused before
anything runs. `to_plain` turns what training code stores (numpy arrays and scalars, `torch.__version__`,
paths, dataclasses) into such plain values, so everything `write_checkpoint` saves loads back that way.

Errors are one line naming the file: a missing or empty file, a file that is not a torch checkpoint, a checkpoint
holding Python objects (named), or a checkpoint of another kind (a VAE given as a detector and the reverse).
"""
from __future__ import annotations

import dataclasses
import enum
import os
import pickle
import re
import warnings
from pathlib import Path, PurePath
from typing import Any, Dict, Optional, Union

__all__ = ["read_checkpoint", "write_checkpoint", "to_plain", "resave_plain", "CHECKPOINT_KINDS"]

PathLike = Union[str, os.PathLike]

#: Known `format` entries and how to describe them in messages.
CHECKPOINT_KINDS: Dict[str, str] = {
    "maritime_sod.detector": "a 'maritime_sod.detector' checkpoint (a detector, written by maritime-sod "
                             "train-detector)",
    "maritime_sod.vae": "a 'maritime_sod.vae' checkpoint (a VAE, written by maritime-sod train-vae)",
    "maritime_sod.rescorer": "a 'maritime_sod.rescorer' checkpoint (a candidate classifier, written by maritime-sod "
                             "train-rescorer)",
    "maritime_sod.mined_candidates": "a 'maritime_sod.mined_candidates' file (candidate crops, written by "
                                     "maritime-sod train-rescorer --mined-out)",
}


def to_plain(obj: Any) -> Any:
    """`obj` with every value that `torch.load(weights_only=True)` cannot read replaced by a plain one.

    Tensors, str, int, float, bool, None, bytes and `torch.Size` / dtypes stay; dicts, lists, tuples and sets are
    converted recursively (tuple subclasses such as named tuples become tuples); str subclasses (e.g.
    `torch.__version__`) become str; numpy arrays become lists and numpy scalars Python numbers (so
    `np.random.get_state()` round-trips through `np.random.set_state`); paths become str; dataclasses dicts;
    enums their value; anything else its `str`.
    """
    import numpy as np
    import torch

    if obj is None or type(obj) in (bool, int, float, str, bytes, complex):
        return obj
    if isinstance(obj, torch.Tensor):
        return obj.detach()
    if isinstance(obj, (torch.Size, torch.dtype)):
        return obj
    if isinstance(obj, dict):
        return {to_plain(k): to_plain(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [to_plain(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(to_plain(v) for v in obj)
    if isinstance(obj, (set, frozenset)):
        return {to_plain(v) for v in obj}
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, enum.Enum):
        return to_plain(obj.value)
    if isinstance(obj, bool):
        return bool(obj)
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return float(obj)
    if isinstance(obj, str):
        return str(obj)
    if isinstance(obj, PurePath):
        return str(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_plain(dataclasses.asdict(obj))
    if isinstance(obj, torch.device):
        return str(obj)
    return str(obj)


def write_checkpoint(path: PathLike, blob: Dict[str, Any]) -> Path:
    """Save `to_plain(blob)` with `torch.save`, atomically (see `maritime_sod.outputs`); returns the path."""
    from .outputs import save_torch

    return save_torch(path, to_plain(blob))


def resave_plain(src: PathLike, dst: PathLike) -> Path:
    """Convert a checkpoint you trust, saved by an older maritime_sod (numpy RNG states, `torch.__version__`
    objects), into one that loads with `weights_only=True`: tensors are kept bit for bit, the rest becomes plain
    values (`to_plain`).

    Warning: this loads `src` with `weights_only=False`, which runs any code the file holds. Only use it on
    files you made yourself (e.g. your own older training runs), never on downloaded files.
    """
    import torch

    blob = torch.load(Path(src), map_location="cpu", weights_only=False)
    return write_checkpoint(dst, blob)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    line = text.splitlines()[0].strip() if text else ""
    if len(line) < 12:  # e.g. a bare KeyError code: say what kind of error it was
        line = f"{type(exc).__name__} {line}".strip()
    return line if len(line) <= 160 else line[:157] + "..."


def read_checkpoint(path: PathLike, expected_format: str, label: Optional[str] = None,
                    map_location: Any = "cpu") -> Dict[str, Any]:
    """Load a checkpoint dict safely (`weights_only=True`) and check its `format` entry.

    Args:
        path: the file.
        expected_format: e.g. `"maritime_sod.detector"` (a key of `CHECKPOINT_KINDS`).
        label: how messages start, default `checkpoint '<path>'`.
        map_location: as `torch.load`.

    Returns:
        The checkpoint dict.

    Raises:
        FileNotFoundError: no such file.
        ValueError: one line naming the file: a folder, an empty file, not a torch checkpoint, a pickle holding
            Python objects (the first one is named; nothing of it was run), or a checkpoint of another kind.
    """
    import torch

    p = Path(path)
    what = label if label is not None else f"checkpoint {str(p)!r}"
    if not p.exists():
        raise FileNotFoundError(f"{what}: no such file")
    if p.is_dir():
        raise ValueError(f"{what}: expected a checkpoint file, got a folder")
    if p.stat().st_size == 0:
        raise ValueError(f"{what}: the file is empty (0 bytes), not a checkpoint")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # e.g. torch's note on the pickle protocol of a foreign file
            blob = torch.load(p, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"GLOBAL ([\w.]+)", str(exc))
        if found:
            raise ValueError(
                f"{what}: refused, it holds Python objects ({found.group(1)}) that loading would have to "
                "run, and nothing of it was run; maritime_sod checkpoints hold only tensors and plain values (one "
                "saved by an older maritime_sod may hold numpy RNG states: if you trust it, convert it with "
                "maritime_sod.checkpoint_io.resave_plain)") from None
        detail = re.search(r"WeightsUnpickler error:\s*(\S[^\n]*)", str(exc))
        reason = detail.group(1).strip() if detail else _first_line(exc)
        raise ValueError(f"{what}: cannot be read, not a torch checkpoint ({reason})") from None
    except Exception as exc:  # noqa: BLE001 - zip / EOF / format errors of a file that is no checkpoint
        raise ValueError(f"{what}: cannot be read as a torch checkpoint ({_first_line(exc)})") from None
    fmt = blob.get("format") if isinstance(blob, dict) else None
    if fmt != expected_format:
        want = CHECKPOINT_KINDS.get(expected_format, f"a {expected_format!r} checkpoint")
        if isinstance(fmt, str) and fmt in CHECKPOINT_KINDS:
            got = CHECKPOINT_KINDS[fmt]
        elif fmt is not None:
            got = f"a checkpoint of format {fmt!r}"
        elif isinstance(blob, dict):
            keys = ", ".join(repr(k) for k in list(blob)[:5])
            got = f"a dict without a 'format' entry (keys {keys})" if keys else "an empty dict"
        else:
            got = f"a {type(blob).__name__}"
        raise ValueError(f"{what}: expected {want}, got {got}")
    return blob
