"""Helpers of the multi-process tests: torchrun in a subprocess (2 CPU processes, gloo, on 127.0.0.1)."""
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent


def torchrun(args, cwd, nproc=2, timeout=90, env=None):
    """`python -m torch.distributed.run --standalone --nproc-per-node nproc ARGS` -> CompletedProcess.

    `--standalone` runs the rendezvous on localhost at a free port; every process uses one thread (torchrun's
    default), as the in-process reference runs of the tests do."""
    full = dict(os.environ)
    full.update({"PYTHONPATH": str(REPO) + os.pathsep + full.get("PYTHONPATH", ""), "OMP_NUM_THREADS": "1",
                 "MASTER_ADDR": "127.0.0.1"})
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "LOCAL_WORLD_SIZE", "MASTER_PORT"):
        full.pop(name, None)
    full.update(env or {})
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}", *map(str, args)]
    return subprocess.run(cmd, cwd=cwd, env=full, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """The reference runs in this process use one thread, as each torchrun worker does."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
