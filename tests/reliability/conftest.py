"""Fixtures of the fault-injection suite: a stand-in detector, tiny images, a CLI runner."""
import errno
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

REPO = Path(__file__).resolve().parents[2]


class OneBoxModel(nn.Module):
    """Stand-in detector (torchvision interface): one box (4, 4, 20, 20), score 0.9, label 1 on every input."""

    def __init__(self) -> None:
        super().__init__()
        self.score_thresh = 0.05
        self.weight = nn.Parameter(torch.zeros(1))  # a device for model_device()
        self.calls = 0

    def forward(self, images):
        self.calls += 1
        return [{"boxes": torch.tensor([[4.0, 4.0, 20.0, 20.0]]), "scores": torch.tensor([0.9]),
                 "labels": torch.tensor([1])} for _ in images]


@pytest.fixture
def stub_detector(monkeypatch):
    """`maritime_sod.models.load_detector` returns a OneBoxModel (the real loader still checks nothing)."""
    import maritime_sod.models as models

    model = OneBoxModel()

    def load(path=None, device=None, **kwargs):
        if path is not None:  # keep the real checks of a --weights file
            from maritime_sod.models.checkpoint import load_checkpoint

            load_checkpoint(path)
        return model

    monkeypatch.setattr(models, "load_detector", load)
    return model


def write_image(path: Path, height: int = 40, width: int = 48, seed: int = 0) -> Path:
    import cv2

    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), (rng.random((height, width, 3)) * 255).astype(np.uint8))
    return path


@pytest.fixture
def cli(capsys):
    """`cli(*argv) -> (exit status, stdout, stderr)` of maritime_sod.cli.main in this process."""
    from maritime_sod.cli import main

    def run(*argv):
        rc = main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return rc, out, err

    return run


def enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def python_env():
    """Environment of a subprocess running this checkout."""
    import os

    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


PYTHON = sys.executable
