"""benchmarks/gpu_round.sh: argument handling (the round itself needs a GPU; its CPU smoke run is documented in
maritime_sod/weights/README.md, "On a GPU")."""
import os
import shutil
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "gpu_round.sh"
pytestmark = pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")


def _run(*args, env=None):
    return subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, timeout=60,
                          env=os.environ if env is None else env)


def test_script_parses():
    assert subprocess.run(["bash", "-n", str(SCRIPT)], capture_output=True).returncode == 0


def test_unknown_stage_is_refused_with_the_usage():
    r = _run("evaluate", env={**os.environ, "OUT": "/nonexistent"})
    assert r.returncode == 2
    assert "usage:" in r.stderr and "train|select|all" in r.stderr and "'evaluate'" in r.stderr


def test_out_is_required():
    r = _run("train", env={k: v for k, v in os.environ.items() if k != "OUT"})
    assert r.returncode != 0 and "set OUT to the folder the results go to" in r.stderr
