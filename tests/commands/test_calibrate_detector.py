"""maritime-sod calibrate-detector: the operating threshold is chosen on frames and stored in the checkpoint."""
import pytest
import torch

from maritime_sod.cli import main


@pytest.fixture(scope="module")
def quick_set(tmp_path_factory):
    from maritime_sod.data.synthetic import generate_dataset

    return generate_dataset(tmp_path_factory.mktemp("quick"), recipe="quick", seed=0, num_images=2)


def test_calibrate_detector_stores_the_threshold(tmp_path, quick_set, capsys):
    from maritime_sod.models import load_checkpoint
    from maritime_sod.models.checkpoint import default_weights_path
    from maritime_sod.models.pipeline import build_field_detector, stored_operating_threshold

    out = tmp_path / "calibrated.pt"
    rc = main(["calibrate-detector", "--weights", str(default_weights_path()), "--val", str(quick_set),
               "--out", str(out), "--no-progress"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "operating threshold" in printed and str(out) in printed
    _, ckpt = load_checkpoint(out)
    op = ckpt["meta"]["operating_threshold"]
    assert 0.05 <= op["threshold"] <= 1.0 and op["num_images"] == 2
    assert set(op) >= {"precision", "recall", "f1", "boxes_per_object", "curve"}
    assert stored_operating_threshold(ckpt) == op["threshold"]
    assert build_field_detector(out).score_threshold == pytest.approx(op["threshold"])


def test_calibrate_detector_errors(tmp_path, capsys):
    assert main(["calibrate-detector", "--weights", str(tmp_path / "none.pt"), "--val", "x.json",
                 "--out", str(tmp_path / "o.pt")]) == 2
    assert "--weights: no such file" in capsys.readouterr().err


def test_calibrate_detector_sets_the_centerness_weight(tmp_path, quick_set, capsys):
    from maritime_sod.models import load_checkpoint
    from maritime_sod.models.checkpoint import default_weights_path

    src, _ = load_checkpoint(default_weights_path())
    out = tmp_path / "w0.pt"
    assert main(["calibrate-detector", "--weights", str(default_weights_path()), "--val", str(quick_set),
                 "--out", str(out), "--centerness-weight", "0", "--no-progress"]) == 0
    assert "centerness weight 0;" in capsys.readouterr().out
    model, ckpt = load_checkpoint(out)
    assert model.centerness_weight == 0.0 and ckpt["model"]["overrides"]["centerness_weight"] == 0.0
    assert ckpt["meta"]["operating_threshold"]["num_images"] == 2
    for a, b in zip(model.state_dict().values(), src.state_dict().values()):  # the weights are unchanged
        assert torch.equal(a, b)
    assert main(["calibrate-detector", "--weights", str(default_weights_path()), "--val", str(quick_set),
                 "--out", str(out), "--centerness-weight", "1.5"]) == 2
    assert "--centerness-weight: expected a number in [0, 1], got 1.5" in capsys.readouterr().err


def test_calibrate_detector_device(tmp_path, quick_set, capsys, monkeypatch):
    import maritime_sod.models.pipeline as pipeline

    seen = []
    build = pipeline.build_field_detector

    def spy(*args, **kwargs):
        seen.append(kwargs.get("device"))
        return build(*args, **kwargs)

    monkeypatch.setattr(pipeline, "build_field_detector", spy)
    from maritime_sod.models.checkpoint import default_weights_path

    out = tmp_path / "cpu.pt"
    assert main(["calibrate-detector", "--weights", str(default_weights_path()), "--val", str(quick_set),
                 "--out", str(out), "--no-progress", "--max-images", "1", "--device", "cpu"]) == 0
    assert seen == [torch.device("cpu")]
    assert "device" not in torch.load(out, weights_only=True)["meta"]["operating_threshold"]["pipeline"]
    capsys.readouterr()
    assert main(["calibrate-detector", "--weights", str(default_weights_path()), "--val", str(quick_set),
                 "--out", str(tmp_path / "bad.pt"), "--device", "tpu"]) == 2
    assert "--device: expected cpu, cuda or cuda:N, got 'tpu'" in capsys.readouterr().err
    assert not (tmp_path / "bad.pt").exists()
    if not torch.cuda.is_available():
        assert main(["calibrate-detector", "--weights", str(default_weights_path()), "--val", str(quick_set),
                     "--out", str(tmp_path / "bad.pt"), "--device", "cuda"]) == 2
        assert "--device cuda: no CUDA GPU is available" in capsys.readouterr().err


def test_average_weights_command(tmp_path, capsys):
    from maritime_sod.models import build_detector, load_checkpoint, save_checkpoint

    small = dict(widths=(8, 16, 16, 16), depths=(0, 0, 0, 0), strides=(4, 8, 16), fpn_channels=16)
    paths = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        paths.append(str(save_checkpoint(tmp_path / f"m{seed}.pt", build_detector("fcos_tiny", **small))))
    out = tmp_path / "avg.pt"
    assert main(["average-weights", *paths, "--out", str(out)]) == 0
    assert "averaged 2 checkpoints into" in capsys.readouterr().out
    _, ckpt = load_checkpoint(out)
    assert ckpt["meta"]["weight_average_of"] == paths
    assert main(["average-weights", paths[0], "--out", str(out)]) == 2
    assert "CKPT: expected two or more checkpoints to average, got 1" in capsys.readouterr().err
    assert main(["average-weights", paths[0], str(tmp_path / "none.pt"), "--out", str(out)]) == 2
    assert "CKPT: no such file" in capsys.readouterr().err
