"""Ctrl-C (SIGINT) in a real `maritime-sod detect` process: what is complete is kept, nothing incomplete looks
complete, the lock is released, the exit status is 130."""
import json
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from .conftest import PYTHON, python_env, write_image

SLOW_DETECT = textwrap.dedent("""
    import signal, sys, time, torch
    # a runner started in the background (nohup, `cmd &`, some CI services) passes SIGINT on as ignored, and
    # Python then installs no KeyboardInterrupt handler: restore it, as an interactive shell has it
    signal.signal(signal.SIGINT, signal.default_int_handler)
    import maritime_sod.models as models

    class Slow(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.score_thresh = 0.05
            self.weight = torch.nn.Parameter(torch.zeros(1))

        def forward(self, images):
            time.sleep(0.25)
            return [{"boxes": torch.tensor([[2.0, 2.0, 9.0, 9.0]]), "scores": torch.tensor([0.9]),
                     "labels": torch.tensor([1])} for _ in images]

    models.load_detector = lambda *a, **k: Slow()
    from maritime_sod.cli import main
    sys.exit(main(sys.argv[1:]))
""")


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_sigint_keeps_the_images_done_and_says_interrupted(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    for i in range(40):
        write_image(src / f"{i:02d}.png", 24, 24, seed=i)
    proc = subprocess.Popen([PYTHON, "-c", SLOW_DETECT, "detect", str(src), "--out", str(out), "--policy", "none",
                             "--tile-size", "32", "--rescorer", "none", "--no-progress"],  # a stand-in's box
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=python_env())
    try:
        deadline = time.time() + 60
        while len(list(out.glob("*.jpg"))) < 2:
            assert proc.poll() is None and time.time() < deadline, proc.communicate()
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "interrupted" in stdout
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "interrupted" and 2 <= run["done"] < 40
    index = json.loads((out / "images.json").read_text())
    drawings = sorted(p.name for p in out.glob("*.jpg"))
    assert [e["drawing"] for e in index] == drawings and len(drawings) == run["done"]  # nothing partial
    results = json.loads((out / "detections.json").read_text())
    assert sorted({r["image_id"] for r in results}) == [e["id"] for e in index]
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no temporary file, no lock left
