"""The single output layer: every file maritime_sod writes goes through this module.

Rules (the README's "Safety of your data" summarises them for users):

* **Atomic writes.** A file is written to a hidden temporary name in its target folder
  (`.NAME.<pid>.<random>.tmp`), flushed, `fsync`'d and renamed onto `NAME` with `os.replace` only when
  complete. A failure on the way (disk full, an encoder error, Ctrl-C) removes the temporary file and leaves the
  previous `NAME`, if any, untouched: there is never a partial file under a final name. A process killed
  outright (SIGKILL, power loss) may leave a hidden `.*.tmp` file behind, nothing else.
* **Checked image writes.** Images are encoded in memory with `cv2.imencode` (whose success flag is checked:
  an unknown extension or a failed encoder is an error naming the file), then written atomically as above.
* **Inputs are never overwritten.** `OutputDir` refuses (`OutputError`) an output folder that holds
  inputs of the run (images, annotation files) and any output file that is an input file (compared with
  `os.path.samefile`, so links and different spellings of a path are caught), unless `allow_inputs=True`
  (the `--overwrite` flag of the commands).
* **One run per output folder.** `RunLock` creates `.maritime_sod.lock` in the output folder with
  `O_CREAT | O_EXCL` and holds an `fcntl` lock on it for the run; the file records the pid, host, start
  time and command. A second run into the same folder is refused with a message naming the first. *Stale locks*
  (the holder was killed and could not delete the file): where `fcntl` exists, a lock file whose `fcntl` lock
  nobody holds is stale and is taken over silently (the kernel drops the lock of a dead process, so this is
  exact); elsewhere a lock whose pid is not running on this host is taken over. A lock from another host (a
  shared drive) is never taken over: delete the file by hand when no run is active.
* **Deterministic output names.** `output_names` maps input files to output names: `<stem><suffix>`,
  except when several inputs share a stem (compared case-insensitively, as on macOS and Windows file systems):
  then each of them gets `<stem>__<ext><suffix>` (`x.jpg`, `x.png` -> `x__jpg.jpg`, `x__png.jpg`), so
  the name says which input it came from; a name still taken gets `__2`, `__3`, ... in sorted input order.

Exit statuses of the commands (`EXIT_OK` ...): 0 success; 1 the run finished but skipped some inputs
(listed in the summary and in `run.json`); 2 an error (bad option, unreadable input, refused output; nothing
or only complete files written); 130 interrupted by Ctrl-C (what was complete is kept).
"""
from __future__ import annotations

import contextlib
import datetime
import json
import os
import secrets
import socket
import sys
from pathlib import Path
from typing import IO, Any, Dict, Iterable, Iterator, List, Optional, Sequence, Union

__all__ = [
    "EXIT_OK",
    "EXIT_SKIPPED",
    "EXIT_ERROR",
    "EXIT_INTERRUPTED",
    "OutputError",
    "LockedError",
    "atomic_open",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "save_torch",
    "encode_image",
    "write_image",
    "check_output_file",
    "check_output_dir",
    "output_names",
    "RunLock",
    "OutputDir",
    "LOCK_NAME",
]

PathLike = Union[str, os.PathLike]

EXIT_OK = 0
EXIT_SKIPPED = 1
EXIT_ERROR = 2
EXIT_INTERRUPTED = 130

#: Name of the lock file `RunLock` creates in an output folder.
LOCK_NAME = ".maritime_sod.lock"

IMAGE_WRITE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


class OutputError(ValueError):
    """An output that would overwrite an input, a folder given where a file is expected (or the reverse), or a
    place that cannot be written; the message names the option and the path."""


class LockedError(OutputError):
    """The output folder is in use by another run (see `RunLock`)."""


def _write(fh: IO[bytes], data: bytes) -> None:
    """The one place bytes reach a file (the fault-injection tests patch it to simulate a full disk)."""
    fh.write(data)


def _tmp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


class _AtomicFile:
    """The file object `atomic_open` yields: binary `write` only, through `_write`."""

    def __init__(self, raw: IO[bytes]) -> None:
        self._raw = raw

    def write(self, data: bytes) -> int:
        _write(self._raw, bytes(data))
        return len(data)


@contextlib.contextmanager
def atomic_open(path: PathLike) -> Iterator[_AtomicFile]:
    """A binary file to write `path` through: a temporary file next to it that is flushed, fsync'd and renamed
    onto `path` on a clean exit of the `with` block.

    On an exception (including KeyboardInterrupt) the temporary file is removed and `path` is left as it was.

    Args:
        path: the final file; its folder is created if needed. Must not be a folder.

    Raises:
        OutputError: `path` is an existing folder.
        OSError: the write failed (disk full, permissions); the message names `path`.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"cannot write {str(path)!r}: it is a folder")
    tmp = _tmp_path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "xb") as raw:
            yield _AtomicFile(raw)
            raw.flush()
            os.fsync(raw.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        _unlink_quietly(tmp)
        if exc.filename in (None, str(tmp)):
            raise OSError(exc.errno, f"could not write {str(path)!r}: {exc.strerror or exc}") from None
        raise
    except BaseException:
        _unlink_quietly(tmp)
        raise


def _unlink_quietly(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def atomic_write_bytes(path: PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically (see the module docstring); returns the path."""
    with atomic_open(path) as fh:
        view = memoryview(data)
        step = 1 << 22
        for i in range(0, len(view), step):
            fh.write(view[i:i + step])
    return Path(path)


def atomic_write_text(path: PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Write `text` to `path` atomically; returns the path."""
    return atomic_write_bytes(path, text.encode(encoding))


def atomic_write_json(path: PathLike, obj: Any, **dump_kwargs: Any) -> Path:
    """`json.dumps(obj, **dump_kwargs)` and a final newline written to `path` atomically; returns the path."""
    return atomic_write_text(path, json.dumps(obj, **dump_kwargs) + "\n")


def encode_image(path: PathLike, bgr: Any, params: Optional[Sequence[int]] = None) -> bytes:
    """Encode `bgr` (ndarray[H, W, 3] uint8 BGR, or [H, W]) in the format of `path`'s extension.

    Raises:
        OutputError: the extension is not an image format OpenCV writes, or the encoder failed (the message
            names the file).
    """
    import cv2

    p = Path(path)
    ext = p.suffix.lower()
    if ext not in IMAGE_WRITE_EXTENSIONS:
        raise OutputError(f"could not write image {str(p)!r}: no writer for the extension {p.suffix or 'none'!r} "
                          f"(expected one of {', '.join(IMAGE_WRITE_EXTENSIONS)})")
    try:
        ok, buf = cv2.imencode(ext, bgr, list(params or []))
    except cv2.error as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise OutputError(f"could not write image {str(p)!r}: OpenCV could not encode it ({msg})") from None
    if not ok or buf is None or buf.size == 0:
        raise OutputError(f"could not write image {str(p)!r}: OpenCV's {ext} encoder failed")
    return buf.tobytes()


def write_image(path: PathLike, bgr: Any, params: Optional[Sequence[int]] = None) -> Path:
    """Encode (checked, `encode_image`) and write an image atomically; returns the path."""
    return atomic_write_bytes(path, encode_image(path, bgr, params))


# ------------------------------------------------------------------------------------------- checks of places
def same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def _probe_writable(folder: Path, option: str) -> None:
    probe = folder / f".maritime_sod.probe.{os.getpid()}.{secrets.token_hex(4)}"
    try:
        fd = os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{option} {str(folder)!r}: cannot write there ({exc.strerror or exc})") from None


def _existing_parent(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output_file(path: PathLike, option: str = "--out", inputs: Iterable[PathLike] = ()) -> Path:
    """Check, before any work, that `path` can be written as a file (training commands run this first).

    Refused (`OutputError` naming `option`): an existing folder, one of `inputs`, a parent that is a
    file, a folder that cannot be created or written. Nothing is left behind by the check.
    """
    p = Path(path)
    if p.is_dir():
        raise OutputError(f"{option} {str(p)!r}: expected a file name, got an existing folder")
    for inp in inputs:
        if inp is not None and Path(inp).exists() and p.exists() and same_file(p, Path(inp)):
            raise OutputError(f"{option} {str(p)!r}: is an input of this run; refusing to overwrite it")
    base = _existing_parent(p.parent)
    if not base.is_dir():
        raise OutputError(f"{option} {str(p)!r}: {str(base)!r} is a file, not a folder")
    if base == p.parent.absolute():
        _probe_writable(base, option)
    else:
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{option} {str(p)!r}: cannot create its folder ({exc.strerror or exc})") from None
        _probe_writable(p.parent, option)
    return p


def _choose_another(overwrite_option: Optional[str], what: str = "") -> str:
    """The hint ending an `OutputError` about inputs: the flag that allows it only where the command has one."""
    if not overwrite_option:
        return "(choose another folder)"
    return f"(choose another folder, or pass {overwrite_option}{' ' + what if what else ''})"


def check_output_dir(path: PathLike, option: str = "--out", input_dirs: Iterable[PathLike] = (),
                     allow_inputs: bool = False, create: bool = True,
                     overwrite_option: Optional[str] = "--overwrite") -> Path:
    """Check (and create) an output folder.

    Refused (`OutputError` naming `option`): an existing file; one of `input_dirs` (folders holding
    the run's inputs) unless `allow_inputs`; a place that cannot be created or written. `overwrite_option`: the
    command's flag that sets `allow_inputs`, named in the message (None: the command has none).
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{option} {str(p)!r}: expected a folder, got an existing file")
    if not allow_inputs:
        for d in input_dirs:
            if d is not None and p.is_dir() and Path(d).is_dir() and same_file(p, Path(d)):
                raise OutputError(
                    f"{option} {str(p)!r}: is a folder holding this run's inputs; outputs there could replace them "
                    + _choose_another(overwrite_option, "to allow it"))
    if create:
        base = _existing_parent(p)
        if not base.is_dir():
            raise OutputError(f"{option} {str(p)!r}: {str(base)!r} is a file, not a folder")
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{option} {str(p)!r}: cannot create the folder ({exc.strerror or exc})") from None
        _probe_writable(p, option)
    return p


def output_names(inputs: Sequence[PathLike], suffix: str = ".jpg", tag: str = "") -> Dict[Path, str]:
    """Deterministic output file names for input files (see the module docstring for the rule).

    Args:
        inputs: input files (any order; the result does not depend on it).
        suffix: extension of the outputs, e.g. `".jpg"`.
        tag: text added after the stem, e.g. `"_anomaly"`.

    Returns:
        `{input path: output file name}`, the names distinct even case-insensitively.

    Example:
        `[a/x.jpg, a/x.png, a/y.tif]` with `suffix=".jpg"` -> `x__jpg.jpg`, `x__png.jpg`, `y.jpg`.
    """
    paths = sorted({Path(p) for p in inputs}, key=lambda p: (str(p).casefold(), str(p)))
    by_stem: Dict[str, List[Path]] = {}
    for p in paths:
        by_stem.setdefault(p.stem.casefold(), []).append(p)
    wanted: Dict[Path, str] = {}
    for group in by_stem.values():
        for p in group:
            if len(group) == 1:
                wanted[p] = f"{p.stem}{tag}{suffix}"
            else:
                ext = p.suffix.lstrip(".") or "noext"
                wanted[p] = f"{p.stem}__{ext}{tag}{suffix}"
    used: Dict[str, Path] = {}
    result: Dict[Path, str] = {}
    for p in paths:
        name = wanted[p]
        if name.casefold() in used:
            stem = name[: len(name) - len(suffix)] if suffix and name.endswith(suffix) else name
            k = 2
            while f"{stem}__{k}{suffix}".casefold() in used:
                k += 1
            name = f"{stem}__{k}{suffix}"
        used[name.casefold()] = p
        result[p] = name
    return result


# ------------------------------------------------------------------------------------------------------ lock
try:  # POSIX
    import fcntl as _fcntl
except ImportError:  # pragma: no cover - Windows
    _fcntl = None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


class RunLock:
    """Exclusive use of an output folder for one run (see the module docstring for stale locks).

    Use as a context manager (`with RunLock(out): ...`) or with `acquire` / `release`. The lock
    file is removed on release, also after an exception or Ctrl-C.

    Args:
        folder: the output folder (must exist).
        name: lock file name (default `LOCK_NAME`).
        option: the option the user gave the folder with, for messages.
    """

    def __init__(self, folder: PathLike, name: str = LOCK_NAME, option: str = "--out") -> None:
        self.folder = Path(folder)
        self.path = self.folder / name
        self.option = option
        self._fd: Optional[int] = None

    def _record(self) -> bytes:
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "started": datetime.datetime.now().isoformat(timespec="seconds"),
                "command": " ".join(sys.argv)}
        return (json.dumps(info) + "\n").encode()

    def _holder(self) -> str:
        try:
            info = json.loads(self.path.read_text() or "{}")
        except (OSError, ValueError):
            return "another run"
        return (f"another run (pid {info.get('pid')} on {info.get('host')}, started {info.get('started')}: "
                f"{info.get('command')})")

    def _busy(self) -> LockedError:
        return LockedError(
            f"{self.option} {str(self.folder)!r}: is in use by {self._holder()}; wait for it to finish or choose "
            f"another folder (if no run is active, delete {str(self.path)!r})")

    def acquire(self) -> "RunLock":
        """Take the lock or raise `LockedError`."""
        for _ in range(5):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o644)
                fresh = True
            except FileExistsError:
                try:
                    fd = os.open(self.path, os.O_RDWR)
                except FileNotFoundError:
                    continue  # released meanwhile: try again
                fresh = False
            if _fcntl is not None:
                try:
                    _fcntl.flock(fd, _fcntl.LOCK_EX | _fcntl.LOCK_NB)
                except OSError:
                    os.close(fd)
                    raise self._busy() from None
                try:  # the file we locked must still be the one at self.path (not unlinked by its releaser)
                    same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
                except FileNotFoundError:
                    same = False
                if not same:
                    os.close(fd)
                    continue
            elif not fresh:  # pragma: no cover - no fcntl: judge the recorded pid
                try:
                    info = json.loads(self.path.read_text() or "{}")
                except (OSError, ValueError):
                    info = {}
                pid, host = info.get("pid"), info.get("host")
                if host != socket.gethostname() or (isinstance(pid, int) and _pid_alive(pid)):
                    os.close(fd)
                    raise self._busy()
            os.ftruncate(fd, 0)
            os.write(fd, self._record())
            self._fd = fd
            return self
        raise self._busy()

    def release(self) -> None:
        """Remove the lock file and drop the lock (idempotent)."""
        if self._fd is None:
            return
        _unlink_quietly(self.path)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()


# ------------------------------------------------------------------------------------------ output folders
class OutputDir:
    """An output folder of a command: checked, locked, and the only way the command writes files.

    Args:
        path: the folder (created).
        inputs: the run's input files (never written onto, unless `allow_inputs`).
        input_dirs: folders holding the run's inputs (refused as `path` unless `allow_inputs`); by default the
            folders of `inputs`.
        allow_inputs: the `--overwrite` flag.
        option: the option naming the folder, for messages.
        lock: take a `RunLock` (released by `close` / the context manager).
        overwrite_option: the command's flag that sets `allow_inputs`, named in the messages (None: the command
            has none, and the messages only say to choose another folder).
    """

    def __init__(self, path: PathLike, inputs: Iterable[PathLike] = (), input_dirs: Optional[Iterable[PathLike]] = None,
                 allow_inputs: bool = False, option: str = "--out", lock: bool = True,
                 overwrite_option: Optional[str] = "--overwrite") -> None:
        self.inputs = [Path(p) for p in inputs if p is not None]
        dirs = [p.parent for p in self.inputs] if input_dirs is None else [Path(d) for d in input_dirs if d is not None]
        self.allow_inputs = bool(allow_inputs)
        self.option = option
        self.overwrite_option = overwrite_option
        self.path = check_output_dir(path, option, dirs, allow_inputs, overwrite_option=overwrite_option)
        self._lock = RunLock(self.path, option=option) if lock else None
        if self._lock is not None:
            self._lock.acquire()
        self._input_ids = set()
        for p in self.inputs:
            try:
                st = p.stat()
                self._input_ids.add((st.st_dev, st.st_ino))
            except OSError:
                pass

    def target(self, name: Union[str, PathLike]) -> Path:
        """`path / name`, refused (`OutputError`) when that file is one of the run's inputs."""
        p = self.path / name
        if not self.allow_inputs and p.exists():
            st = p.stat()
            if (st.st_dev, st.st_ino) in self._input_ids:
                raise OutputError(f"{self.option}: refusing to overwrite the input file {str(p)!r} "
                                  + _choose_another(self.overwrite_option))
        return p

    def write_bytes(self, name: Union[str, PathLike], data: bytes) -> Path:
        return atomic_write_bytes(self.target(name), data)

    def write_json(self, name: Union[str, PathLike], obj: Any, **dump_kwargs: Any) -> Path:
        return atomic_write_json(self.target(name), obj, **dump_kwargs)

    def write_image(self, name: Union[str, PathLike], bgr: Any, params: Optional[Sequence[int]] = None) -> Path:
        target = self.target(name)
        return atomic_write_bytes(target, encode_image(target, bgr, params))

    def close(self) -> None:
        if self._lock is not None:
            self._lock.release()

    def __enter__(self) -> "OutputDir":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def save_torch(path: PathLike, obj: Any) -> Path:
    """`torch.save(obj)` written to `path` atomically (serialised in memory first); returns the path."""
    import io

    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return atomic_write_bytes(path, buf.getbuffer())
