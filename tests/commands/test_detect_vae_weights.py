"""`maritime-sod detect --two-stage --vae-weights CKPT`: one's own VAE for the first stage; clear errors."""
from pathlib import Path

import pytest
import torch

from maritime_sod.cli import main

SHIPPED_VAE = Path(__file__).resolve().parents[2] / "maritime_sod" / "weights" / "vae_compact.pt"


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    from maritime_sod.data.image import save_image
    from maritime_sod.models import DEFAULT_PRESET, build_detector, save_checkpoint

    root = tmp_path_factory.mktemp("vae_weights")
    torch.manual_seed(0)
    save_checkpoint(root / "random.pt", build_detector(DEFAULT_PRESET))
    sea = torch.full((3, 200, 260), 0.2)
    sea[:, 100:110, 150:162] = 0.95
    save_image(root / "sea.png", sea)
    return root


def _run(capsys, *argv):
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def test_detect_two_stage_uses_the_given_vae_weights(frame, tmp_path, capsys, monkeypatch):
    from maritime_sod.models import TwoStageDetector

    seen = []
    forward = TwoStageDetector.forward

    def spy(self, *args, **kwargs):
        seen.append(self.proposer.vae.checkpoint)
        return forward(self, *args, **kwargs)

    monkeypatch.setattr(TwoStageDetector, "forward", spy)
    rc, err = _run(capsys, "detect", frame / "sea.png", "--weights", frame / "random.pt", "--two-stage",
                   "--vae-weights", SHIPPED_VAE, "--altitude", "30", "--policy", "none", "--out", tmp_path / "out",
                   "--no-progress", "--no-draw")
    assert rc == 0, err
    assert len(seen) == 1 and str(SHIPPED_VAE) in str(seen[0])
    assert (tmp_path / "out" / "detections.json").is_file()


def test_vae_weights_errors_name_the_option(frame, tmp_path, capsys):
    base = ["detect", frame / "sea.png", "--weights", frame / "random.pt", "--out", tmp_path / "out",
            "--no-progress", "--no-draw"]
    rc, err = _run(capsys, *base, "--two-stage", "--vae-weights", tmp_path / "missing.pt")
    assert rc == 2 and "--vae-weights: expected a VAE checkpoint file" in err and "no such file" in err
    rc, err = _run(capsys, *base, "--two-stage", "--vae-weights", frame / "random.pt")  # a detector checkpoint
    assert rc == 2 and "--vae-weights:" in err and "got a 'maritime_sod.detector' checkpoint" in err
    rc, err = _run(capsys, *base, "--vae-weights", SHIPPED_VAE)
    assert rc == 2 and "--vae-weights: needs --two-stage with --proposer vae, got no --two-stage" in err
    rc, err = _run(capsys, *base, "--two-stage", "--proposer", "otsu", "--vae-weights", SHIPPED_VAE)
    assert rc == 2 and "got --proposer otsu" in err
