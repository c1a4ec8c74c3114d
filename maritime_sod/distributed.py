"""Several processes, one result: torchrun rank discovery, process groups, sharding and gathering.

maritime_sod uses PyTorch's own launcher and engine, `torchrun` and `torch.distributed`; nothing here starts a
process. Under `torchrun --nproc-per-node N -m maritime_sod COMMAND ...` every process reads its place from the
environment torchrun sets (`RANK`, `WORLD_SIZE`, `LOCAL_RANK`, `LOCAL_WORLD_SIZE`, `MASTER_ADDR`,
`MASTER_PORT`); without them a command runs as one process and every function here is a no-op.

* `dist_info()`: those variables, checked (a malformed value is a ValueError naming the variable).
* `init(device)`: `torch.distributed.init_process_group` once per process (gloo on CPU; on CUDA
  `cpu:gloo,cuda:nccl`, so tensors on the GPU go through NCCL and control messages through gloo), with the
  timeout of `MARITIME_SOD_DIST_TIMEOUT` (seconds, default 1800: how long a rank waits in a collective for the
  others, e.g. for rank 0's validation or for the last shard to finish). On CUDA each process uses
  `cuda:LOCAL_RANK`.
* `shard(items, rank, world_size)`: the deterministic split, sorted inputs taken rank-strided
  (`sorted(items)[rank::world_size]`: balanced to one item, a rank may get none).
* `run_sharded(args, run_fn, command)`: a batch command over several processes (below), given its
  `ShardedCommand` (how rank 0 checks the options and lists the inputs, how it gathers the shards, which final
  files it writes); `run_sharded_detect(args, run_fn)` is detect's, `maritime_sod.commands.track` has track's
  (`torchrun ... -m maritime_sod track A.mp4 B.mp4 ... --out OUT`: whole videos are the inputs, each rank tracks
  its videos into per-video folders, rank 0 moves them under `OUT` and writes `OUT/videos.json`).

Sharded detection (`torchrun --nproc-per-node N -m maritime_sod detect DIR ... --out OUT`; track's steps are the
same with videos for images and `videos.json` for `detections.json`):

1. Rank 0 checks the options, lists the images (sorted), checks and locks `OUT` (`maritime_sod.outputs.OutputDir`),
   removes what a previous run left there (`detections.json`, `images.json`, `detections.geojson`,
   `OUT/.shards`), writes `OUT/run.json` with status "running" and broadcasts the image list; an error there
   stops every rank (exit status 2, rank 0 prints it).
2. Every rank runs the ordinary single-process command on its shard into `OUT/.shards/rank-RRRRR/` (drawings,
   `detections.json`, `images.json`, `run.json`, its console summary in `console.txt`, all written
   atomically), then writes `shard.json` (its status) and joins one collective that every rank must reach
   (the barrier, with the timeout above).
3. Rank 0, once every rank has reported and none failed, gathers the shards into `OUT/detections.json`,
   `OUT/images.json`, `OUT/run.json` (and `OUT/detections.geojson`) in the single-process order (sorted files;
   each image's boxes in the order the detector gave them) with the single-process ids (numbered again in that
   order, so the content equals the one-process run's), moves the drawings to `OUT` under their single-process
   names, prints the run's summary and removes `OUT/.shards`.

Failure: a rank whose shard raised (e.g. `--strict` and an unreadable image) reports it at the barrier; rank 0
then writes `OUT/run.json` with status "failed" naming the rank and the error, writes no `detections.json`
(partial per-rank results stay in `OUT/.shards` for inspection), and every failing rank exits with status 2.
A rank that dies outright never reaches the barrier: torchrun stops the other ranks (or, without torchrun, the
barrier times out), so rank 0 never writes the final files either. `OUT` must be a folder every rank sees (one
machine, or a shared file system for several nodes).
"""
from __future__ import annotations

import argparse
import atexit
import contextlib
import datetime
import io
import json
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, TypeVar

__all__ = ["DistInfo", "dist_info", "world_size", "rank", "is_main_process", "default_backend", "init",
           "is_initialized", "shutdown", "barrier", "broadcast_object", "all_gather_objects", "rank0_first",
           "shard", "normalise_results", "ShardedCommand", "run_sharded", "run_sharded_detect",
           "gather_detect_shards", "timeout_seconds", "TIMEOUT_ENV", "SHARDS_DIR", "timeout_error"]

T = TypeVar("T")

#: Environment variable: seconds a rank waits in a collective before the run fails (default 1800).
TIMEOUT_ENV = "MARITIME_SOD_DIST_TIMEOUT"
#: Folder under `--out` holding the per-rank results of a sharded run until they are gathered.
SHARDS_DIR = ".shards"
_DEFAULT_TIMEOUT_S = 1800.0


def _command() -> str:
    """The command a sharded run records (`maritime_sod.commands._common.command_line`)."""
    from .commands._common import command_line

    return command_line()


@dataclass(frozen=True)
class DistInfo:
    """Where this process stands in a torchrun job (one process: rank 0 of 1).

    Attributes:
        rank: global rank in [0, world_size).
        world_size: number of processes.
        local_rank: rank on this machine (the CUDA device index on a GPU node).
        local_world_size: processes on this machine.
        master_addr, master_port: the rendezvous address (None without torchrun).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    local_world_size: int = 1
    master_addr: Optional[str] = None
    master_port: Optional[int] = None

    @property
    def distributed(self) -> bool:
        """More than one process."""
        return self.world_size > 1

    @property
    def main(self) -> bool:
        """Rank 0 (the process that validates, saves and gathers)."""
        return self.rank == 0


def _env_int(env: Mapping[str, str], name: str, default: Optional[int], low: int = 0) -> Optional[int]:
    text = env.get(name)
    if text is None or text == "":
        return default
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{name}: expected an integer >= {low}, got {text!r}") from None
    if value < low:
        raise ValueError(f"{name}: expected an integer >= {low}, got {text!r}")
    return value


def dist_info(environ: Optional[Mapping[str, str]] = None) -> DistInfo:
    """The torchrun variables of `environ` (default `os.environ`), checked.

    Raises:
        ValueError: a variable is not an integer, `RANK` is not below `WORLD_SIZE` (or `LOCAL_RANK` not below
            `LOCAL_WORLD_SIZE`), or `WORLD_SIZE` > 1 without `MASTER_ADDR` / `MASTER_PORT`; the message names
            the variable and shows its value.
    """
    env = os.environ if environ is None else environ
    world = _env_int(env, "WORLD_SIZE", 1, low=1)
    rnk = _env_int(env, "RANK", 0)
    local = _env_int(env, "LOCAL_RANK", rnk)
    local_world = _env_int(env, "LOCAL_WORLD_SIZE", world, low=1)
    port = _env_int(env, "MASTER_PORT", None, low=1)
    addr = env.get("MASTER_ADDR") or None
    if rnk >= world:
        raise ValueError(f"RANK: expected an integer below WORLD_SIZE={world}, got {rnk}")
    if local >= local_world:
        raise ValueError(f"LOCAL_RANK: expected an integer below LOCAL_WORLD_SIZE={local_world}, got {local}")
    if world > 1 and (addr is None or port is None):
        missing = [n for n, v in (("MASTER_ADDR", addr), ("MASTER_PORT", port)) if v is None]
        raise ValueError(f"{' and '.join(missing)}: expected with WORLD_SIZE={world} (start the command with "
                         "torchrun, which sets them), got none")
    return DistInfo(rnk, world, local, local_world, addr, port)


def world_size() -> int:
    """`WORLD_SIZE` (1 without torchrun)."""
    return dist_info().world_size


def rank() -> int:
    """`RANK` (0 without torchrun)."""
    return dist_info().rank


def is_main_process() -> bool:
    """True on rank 0 and in a single-process run."""
    return dist_info().rank == 0


def timeout_seconds(environ: Optional[Mapping[str, str]] = None) -> float:
    """`MARITIME_SOD_DIST_TIMEOUT` in seconds (default 1800), checked to be a positive number."""
    env = os.environ if environ is None else environ
    text = env.get(TIMEOUT_ENV)
    if text is None or text == "":
        return _DEFAULT_TIMEOUT_S
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or value == float("inf"):
        raise ValueError(f"{TIMEOUT_ENV}: expected a positive number of seconds, got {text!r}")
    return value


def default_backend(device: Any = None) -> str:
    """"gloo" for CPU work, "cpu:gloo,cuda:nccl" when `device` (a torch.device or name) is a CUDA device."""
    import torch

    dev = torch.device(device) if device is not None else torch.device("cpu")
    return "cpu:gloo,cuda:nccl" if dev.type == "cuda" else "gloo"


def is_initialized() -> bool:
    """A process group exists in this process."""
    import torch.distributed as dist

    return dist.is_available() and dist.is_initialized()


def init(device: Any = None, backend: Optional[str] = None, timeout_s: Optional[float] = None) -> DistInfo:
    """Join the torchrun job (once per process; later calls return the same `DistInfo`).

    Args:
        device: the device the process computes on; a CUDA device selects `cpu:gloo,cuda:nccl` and makes
            `cuda:LOCAL_RANK` the current device. Default: CUDA when available (the commands' `--device`
            default), else CPU (gloo).
        backend: overrides the choice above (e.g. "gloo" for control messages only).
        timeout_s: collective timeout (default `timeout_seconds()`).

    Returns:
        `dist_info()`. With `WORLD_SIZE` 1 nothing is initialised.
    """
    import datetime as _dt

    import torch
    import torch.distributed as dist

    info = dist_info()
    if not info.distributed or is_initialized():
        return info
    if not dist.is_available():
        raise RuntimeError(f"WORLD_SIZE={info.world_size}: this torch build has no torch.distributed")
    dev = torch.device(device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu"))
    if dev.type == "cuda":
        torch.cuda.set_device(info.local_rank if dev.index is None else dev.index)
    timeout = timeout_seconds() if timeout_s is None else float(timeout_s)
    dist.init_process_group(backend=backend or default_backend(dev), init_method="env://",
                            rank=info.rank, world_size=info.world_size, timeout=_dt.timedelta(seconds=timeout))
    atexit.register(shutdown)
    return info


def shutdown() -> None:
    """Destroy the process group if there is one (registered at exit by `init`)."""
    import torch.distributed as dist

    if is_initialized():
        try:
            dist.destroy_process_group()
        except Exception:  # noqa: BLE001 - best effort at exit
            pass


def timeout_error(exc: BaseException, what: str) -> RuntimeError:
    return RuntimeError(f"{what}: not every rank arrived within {timeout_seconds():g} s ({TIMEOUT_ENV}) or a rank "
                        f"stopped ({' '.join(str(exc).split())[:300]})")


def barrier(what: str = "barrier") -> None:
    """Wait for every rank (no-op in one process). Raises RuntimeError naming `what` on a timeout."""
    import torch.distributed as dist

    if not is_initialized():
        return
    try:
        dist.barrier()
    except RuntimeError as exc:
        raise timeout_error(exc, what) from None


def broadcast_object(obj: Any, src: int = 0, what: str = "broadcast") -> Any:
    """`obj` of rank `src` on every rank (picklable; one process: `obj`)."""
    import torch.distributed as dist

    if not is_initialized():
        return obj
    box = [obj]
    try:
        dist.broadcast_object_list(box, src=src)
    except RuntimeError as exc:
        raise timeout_error(exc, what) from None
    return box[0]


def all_gather_objects(obj: Any, what: str = "gather") -> List[Any]:
    """Every rank's `obj`, indexed by rank (one process: `[obj]`)."""
    import torch.distributed as dist

    if not is_initialized():
        return [obj]
    out: List[Any] = [None] * dist.get_world_size()
    try:
        dist.all_gather_object(out, obj)
    except RuntimeError as exc:
        raise timeout_error(exc, what) from None
    return out


class rank0_first:
    """Context manager: rank 0 runs the block first, the other ranks after it (e.g. data preparation that
    writes files the others then reuse). One process: just the block. Initialises the process group for
    `device` (see `init`) if needed."""

    def __init__(self, what: str = "rank0_first", device: Any = None) -> None:
        self.what = what
        self.device = device

    def __enter__(self) -> "rank0_first":
        info = init(self.device) if dist_info().distributed else dist_info()
        if info.distributed and not info.main:
            barrier(self.what)
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        info = dist_info()
        if info.distributed and info.main and exc_type is None:
            barrier(self.what)


def shard(items: Sequence[T], rank: int, world_size: int, key: Optional[Callable[[T], Any]] = str) -> List[T]:
    """The items of one rank: `sorted(items, key=key)[rank::world_size]`.

    Args:
        items: inputs (any order; paths are sorted by their text by default).
        rank: in [0, world_size).
        world_size: >= 1.
        key: sort key (None: the items' own order).

    Returns:
        Rank-strided items, so the shards differ in size by at most one; a rank past the number of items gets
        an empty list. The shards of all ranks partition the items.

    Example:
        `shard(["c", "a", "b", "d", "e"], 1, 2)` -> `["b", "d"]`.
    """
    if not isinstance(world_size, int) or world_size < 1:
        raise ValueError(f"world_size: expected an integer >= 1, got {world_size!r}")
    if not isinstance(rank, int) or not 0 <= rank < world_size:
        raise ValueError(f"rank: expected an integer in [0, {world_size}), got {rank!r}")
    ordered = list(items) if key is None else sorted(items, key=key)
    return ordered[rank::world_size]


def normalise_results(results: Sequence[Mapping[str, Any]]) -> List[Dict[str, Any]]:
    """COCO results in a canonical order: by image id, category, score (descending), then box.

    Two runs whose detections are the same set compare equal after this, whatever order produced them."""
    return sorted((dict(r) for r in results),
                  key=lambda r: (int(r["image_id"]), int(r["category_id"]), -float(r["score"]),
                                 [float(v) for v in r["bbox"]]))


# ------------------------------------------------------------------------------------------ sharded detect
def _shard_dir(out: Path, rnk: int) -> Path:
    return out / SHARDS_DIR / f"rank-{rnk:05d}"


def _rank_device(args: argparse.Namespace, info: DistInfo) -> Optional[str]:
    """The device of this rank: `cuda` (or the CUDA default) becomes `cuda:LOCAL_RANK`; an explicit index or a
    CPU stays as given."""
    import torch

    dev = args.device
    if dev is None:
        dev = "cuda" if torch.cuda.is_available() else "cpu"
    if dev == "cuda":
        dev = f"cuda:{info.local_rank}"
    return dev


def _read_json(path: Path, default: Any) -> Any:
    if not path.is_file():
        return default
    return json.loads(path.read_text(encoding="utf-8"))


@dataclass(frozen=True)
class ShardedCommand:
    """What `run_sharded` needs to know of a command whose inputs are independent (detect: images; track: videos).

    Attributes:
        name: the subcommand ("detect"), for messages.
        prepare: rank 0, before any work: `prepare(args) -> (inputs, out_dir)`, the run's inputs in the
            single-process order (sorted) and the checked, locked `maritime_sod.outputs.OutputDir` of `--out`;
            raises for a refused option or output folder.
        gather: rank 0, after every rank finished without error: `gather(out_dir, inputs, statuses, shard_dirs,
            info, args) -> exit status` writes the final files from the per-rank folders and prints the summary.
        results: the final files of a run (the first is named in messages); removed at the start, so that a failed
            run leaves none of a previous run's.
    """

    name: str
    prepare: Callable[[argparse.Namespace], Tuple[List[Path], Any]]
    gather: Callable[..., int]
    results: Tuple[str, ...]


def run_sharded(args: argparse.Namespace, run_fn: Callable[[argparse.Namespace], int],
                command: ShardedCommand) -> int:
    """A batch command as one rank of a torchrun job (the steps of the module docstring, for any command).

    Args:
        args: the parsed options of the command (`out`, `device`, `no_progress`, ...).
        run_fn: the single-process command, called on this rank's shard with a copy of `args` whose `out` is the
            rank's shard folder, whose `device` is the rank's and whose `files` attribute lists the shard's inputs
            (never called for a rank without inputs).
        command: the command's `prepare`, `gather` and final files (`ShardedCommand`).

    Returns:
        The exit status: on rank 0 the run's (0, 1 some inputs skipped, 130 interrupted); on the others their
        shard's.

    Raises:
        ValueError: on rank 0, a refused option or output folder, or a failed rank (the message names it); on a
            failed rank, its own error.
    """
    from .commands._common import one_line
    from .outputs import EXIT_ERROR, atomic_write_json, atomic_write_text

    info = dist_info()
    device = _rank_device(args, info)
    init(device=device, backend="gloo")  # only control messages cross ranks: gloo on CPU and GPU alike
    out_dir: Optional[Any] = None
    setup_error: Optional[BaseException] = None
    payload: Dict[str, Any] = {}
    try:
        if info.main:
            try:
                files, out_dir = command.prepare(args)
                for name in command.results:  # a failed run must not leave an old result
                    out_dir.target(name).unlink(missing_ok=True)
                shutil.rmtree(out_dir.path / SHARDS_DIR, ignore_errors=True)
                out_dir.write_json("run.json", {"command": _command(),
                                                "status": "running", "inputs": len(files),
                                                "world_size": info.world_size}, indent=1)
                payload = {"files": [str(f) for f in files], "out": str(out_dir.path)}
            except Exception as exc:  # noqa: BLE001 - reported on every rank, raised on rank 0
                setup_error = exc
                payload = {"error": one_line(exc)}
        payload = broadcast_object(payload, what=f"{command.name}: setup")
        if "error" in payload:
            if setup_error is not None:
                raise setup_error
            print(f"maritime-sod {command.name}: rank {info.rank}: stopped, rank 0 refused the run: "
                  f"{payload['error']}", file=sys.stderr)
            return EXIT_ERROR
        files = [Path(f) for f in payload["files"]]
        out = Path(payload["out"])
        mine = shard(files, info.rank, info.world_size, key=None)  # the list is sorted already
        where = _shard_dir(out, info.rank)
        status: Dict[str, Any] = {"rank": info.rank, "inputs": len(mine), "code": 0, "error": None,
                                  "started": datetime.datetime.now().isoformat(timespec="seconds")}
        failure: Optional[BaseException] = None
        try:
            where.mkdir(parents=True, exist_ok=True)
            if mine:
                shard_args = argparse.Namespace(**vars(args))
                shard_args.out, shard_args.files, shard_args.device = str(where), mine, device
                shard_args.no_progress = bool(args.no_progress) or not info.main
                console = io.StringIO()  # the shard's summary: kept with the shard, rank 0 prints the run's
                try:
                    with contextlib.redirect_stdout(console):
                        status["code"] = int(run_fn(shard_args) or 0)
                finally:
                    atomic_write_text(where / "console.txt", console.getvalue())
        except Exception as exc:  # noqa: BLE001 - reported at the barrier, re-raised below
            failure = exc
            status["code"], status["error"] = EXIT_ERROR, one_line(exc)
        try:
            atomic_write_json(where / "shard.json", status, indent=1)
        except OSError as exc:
            if failure is None:
                failure, status["code"], status["error"] = exc, EXIT_ERROR, one_line(exc)
        try:
            statuses = all_gather_objects(status, what=f"{command.name}: waiting for every rank's shard")
        except RuntimeError as exc:  # a rank hung or vanished: the run failed, say so in OUT/run.json
            if out_dir is not None:
                _write_failed(out_dir, files, info, str(exc), [status])
            raise
        if info.main:
            code = _finish(out_dir, files, statuses, info, args, command)
            if failure is not None:
                raise failure
            return code
        if failure is not None:
            raise failure
        return status["code"]
    finally:
        if out_dir is not None:
            out_dir.close()


def run_sharded_detect(args: argparse.Namespace, run_fn: Callable[[argparse.Namespace], int]) -> int:
    """`maritime-sod detect` as one rank of a torchrun job (see the module docstring): `run_sharded` with the
    images of `args.input` and `gather_detect_shards`.

    Args:
        args: the parsed `detect` options (`input`, `out`, `meta`, `weights`, `device`, `overwrite`,
            `no_progress`, ...).
        run_fn: the single-process command, called on this rank's shard with a copy of `args` whose `out` is
            the rank's shard folder and whose `files` attribute lists the shard's images.

    Returns, Raises: as `run_sharded`.
    """
    return run_sharded(args, run_fn, _DETECT)


def _prepare_detect(args: argparse.Namespace) -> Tuple[List[Path], Any]:
    from .commands.detect import check_options, find_images
    from .outputs import OutputDir

    check_options(args)
    files = find_images(Path(args.input))
    protected = files + [Path(p) for p in (args.meta, args.weights) if p]
    input_dirs = sorted({f.parent for f in files} | ({Path(args.meta).parent} if args.meta else set()))
    return files, OutputDir(args.out, inputs=protected, input_dirs=input_dirs, allow_inputs=args.overwrite)


def _write_failed(out_dir: Any, files: List[Path], info: DistInfo, error: str,
                  statuses: List[Dict[str, Any]]) -> None:
    """OUT/run.json of a failed sharded run (the command's final files are not written)."""
    record = {"command": _command(), "status": "failed", "inputs": len(files),
              "done": 0, "skipped": [], "world_size": info.world_size, "error": error, "ranks": statuses,
              "partial_results": str(out_dir.path / SHARDS_DIR),
              "started": min(s["started"] for s in statuses),
              "finished": datetime.datetime.now().isoformat(timespec="seconds")}
    out_dir.write_json("run.json", record, indent=1)


def _finish(out_dir: "Any", files: List[Path], statuses: List[Dict[str, Any]], info: DistInfo,
            args: argparse.Namespace, command: ShardedCommand) -> int:
    """Rank 0 after the barrier: the final files, or run.json "failed" and an error naming the failed ranks."""
    failed = [s for s in statuses if s.get("error") is not None]
    if failed:
        error = "; ".join(f"rank {s['rank']}: {s['error']}" for s in failed)
        _write_failed(out_dir, files, info, error, statuses)
        ranks = ", ".join(str(s["rank"]) for s in failed)
        raise ValueError(f"rank {ranks} of {info.world_size} failed ({error}); no {command.results[0]} was "
                         f"written (partial per-rank results in {out_dir.path / SHARDS_DIR})")
    shard_dirs = [_shard_dir(out_dir.path, s["rank"]) for s in statuses]
    code = command.gather(out_dir, files, statuses, shard_dirs, info, args)
    shutil.rmtree(out_dir.path / SHARDS_DIR, ignore_errors=True)
    return code


def _gather_detect(out_dir: Any, files: List[Path], statuses: List[Dict[str, Any]], shard_dirs: List[Path],
                   info: DistInfo, args: argparse.Namespace) -> int:
    """`ShardedCommand.gather` of detect: `gather_detect_shards` and the run's summary."""
    from .commands._common import BatchRun

    summary = gather_detect_shards(out_dir, files, shard_dirs, meta_given=bool(args.meta), statuses=statuses)
    batch = BatchRun("detect")
    batch.skipped, batch.done = summary["skipped"], summary["done"]
    batch.interrupted = summary["status"] == "interrupted"
    print(f"{summary['done']} image(s), {summary['detections']} detection(s) -> "
          f"{out_dir.path / 'detections.json'} ({info.world_size} ranks)")
    counts = summary.get("counts") or {}
    if counts:
        print("per class: " + ", ".join(f"{name} {n}" for name, n in counts.items()))
    batch.report(len(files), out_dir.path)
    return batch.exit_code()


_DETECT = ShardedCommand("detect", _prepare_detect, _gather_detect,
                         ("detections.json", "images.json", "detections.geojson"))


def _position(value: Any, order: Mapping[str, int], names: Mapping[str, int]) -> Optional[int]:
    """Global position of a file named by `value` (a path, a base name, or a dict with "file" / "image")."""
    if isinstance(value, Mapping):
        value = value.get("file", value.get("image"))
    if not isinstance(value, str):
        return None
    if value in order:
        return order[value]
    return names.get(Path(value).name)


def _merge_values(values: List[Any], order: Mapping[str, int], names: Mapping[str, int]) -> Any:
    """One value from the ranks' values of a run.json key: lists concatenated (in the global order of the
    files they name), dicts merged key by key, integers summed, booleans or-ed, anything else the first."""
    present = [v for v in values if v is not None]
    if not present:
        return None
    if all(isinstance(v, list) for v in present):
        merged = [x for v in present for x in v]
        keys = [_position(x, order, names) for x in merged]
        if merged and all(k is not None for k in keys):  # stable: ties keep the ranks' order
            merged = [merged[i] for i in sorted(range(len(merged)), key=lambda i: (keys[i], i))]
        return merged
    if all(isinstance(v, Mapping) for v in present):
        keys = list(dict.fromkeys(k for v in present for k in v))
        return {k: _merge_values([v.get(k) for v in present], order, names) for k in keys}
    if all(isinstance(v, bool) for v in present):
        return any(present)
    if all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return sum(present)
    return present[0]


def gather_detect_shards(out_dir: Any, files: Sequence[Path], shard_dirs: Sequence[Path], meta_given: bool,
                         statuses: Optional[Sequence[Mapping[str, Any]]] = None) -> Dict[str, Any]:
    """Gather per-rank `detect` outputs into the single-process files of `out_dir`.

    Args:
        out_dir: the `maritime_sod.outputs.OutputDir` of the run (every file goes through it).
        files: all images of the run in the single-process order (sorted, as `find_images` lists them).
        shard_dirs: the per-rank folders, each holding the outputs of a single-process run on its shard
            (`detections.json`, `images.json`, `run.json`, drawings, `detections.geojson`; none for a rank
            with no images).
        meta_given: `--meta` was given (only the images it does not list are numbered; else all are).
        statuses: the ranks' `shard.json` contents, recorded in `run.json`.

    Returns:
        `{"done", "detections", "skipped", "status"}` of the merged run.

    The ids are those of the one-process run: images numbered by the command (all of them without `--meta`,
    those `--meta` lacks with it) are numbered again from the same first number in the global order; images,
    their boxes, map points and drawings come in that order, the drawings under the names one process gives
    them. `run.json` merges the ranks' records key by key (lists in file order, counts summed).
    """
    from .outputs import output_names

    order = {str(f): i for i, f in enumerate(files)}
    names = {Path(f).name: i for i, f in enumerate(files)}
    entries: List[Dict[str, Any]] = []
    records: List[Dict[str, Any]] = []
    features: List[Tuple[Path, Dict[str, Any]]] = []
    for d in shard_dirs:
        index = _read_json(d / "images.json", [])
        results = _read_json(d / "detections.json", [])
        record = _read_json(d / "run.json", {})
        if index and not (d / "detections.json").is_file():
            raise ValueError(f"{d}: images.json lists {len(index)} image(s) but detections.json is missing (the "
                             "output folder must be one every rank can see)")
        by_id: Dict[int, List[Dict[str, Any]]] = {}
        for r in results:
            by_id.setdefault(int(r["image_id"]), []).append(r)
        without = set(record.get("images_without_meta", []))
        for e in index:
            renumber = (not meta_given) or Path(e["file_name"]).name in without
            entries.append({"entry": e, "results": by_id.get(int(e["id"]), []), "dir": d, "renumber": renumber})
        geo = _read_json(d / "detections.geojson", {})
        features.extend((d, f) for f in geo.get("features", []))
        if record:
            records.append(record)
    unknown = [x["entry"]["file_name"] for x in entries if x["entry"]["file_name"] not in order]
    if unknown:
        raise ValueError(f"shards list images that are not inputs of this run: {unknown[:3]}")
    entries.sort(key=lambda x: order[x["entry"]["file_name"]])
    renumbered = [int(x["entry"]["id"]) for x in entries if x["renumber"]]
    next_id = 1 if not meta_given else (min(renumbered) if renumbered else 0)
    drawings = output_names(list(files), ".jpg")
    new_ids: Dict[Tuple[Path, int], int] = {}
    results_out: List[Dict[str, Any]] = []
    index_out: List[Dict[str, Any]] = []
    for x in entries:
        e = dict(x["entry"])
        if x["renumber"]:
            new_ids[(x["dir"], int(e["id"]))] = next_id
            e["id"], next_id = next_id, next_id + 1
        for r in x["results"]:
            results_out.append({**r, "image_id": e["id"]})
        if "drawing" in e:
            name = drawings[Path(e["file_name"])]
            src = x["dir"] / e["drawing"]
            if src.is_file():
                os.replace(src, out_dir.target(name))
            e["drawing"] = name
        index_out.append(e)
    points = []
    for d, f in features:
        props = dict(f.get("properties", {}))
        if "image_id" in props:
            props["image_id"] = new_ids.get((d, int(props["image_id"])), props["image_id"])
        points.append(({**f, "properties": props}, names.get(str(props.get("image")), len(names))))
    points = [f for f, _ in sorted(points, key=lambda t: t[1])]  # stable: each image's points keep their order

    record = _merge_values(records, order, names) if records else {}
    skipped = list(record.get("skipped") or [])
    done = len(index_out)
    states = {r.get("status") for r in records}
    status = ("interrupted" if "interrupted" in states else "complete_with_skips" if skipped else "complete")
    now = datetime.datetime.now().isoformat(timespec="seconds")
    started = min((r["started"] for r in records if r.get("started")), default=now)
    record.update({"command": _command(), "status": status, "inputs": len(files),
                   "done": done, "skipped": skipped, "started": started, "finished": now,
                   "world_size": len(shard_dirs)})
    if done or skipped or status == "interrupted":  # as one process: nothing done, nothing skipped -> no results
        out_dir.write_json("detections.json", results_out, separators=(",", ":"))
        out_dir.write_json("images.json", index_out, indent=1)
    if points:
        out_dir.write_json("detections.geojson", {"type": "FeatureCollection", "features": points}, indent=1)
    if isinstance(record.get("geojson"), dict):
        record["geojson"]["written"] = bool(points)
    if statuses is not None:
        record["ranks"] = [{k: s.get(k) for k in ("rank", "inputs", "code")} for s in statuses]
    out_dir.write_json("run.json", record, indent=1)
    return {"done": done, "detections": len(results_out), "skipped": skipped, "status": status,
            "counts": record.get("counts") if isinstance(record.get("counts"), dict) else None}
