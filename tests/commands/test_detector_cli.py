"""CLI: `maritime-sod train-detector` and `maritime-sod detect` (single and two-stage) with a tiny checkpoint."""
import json

import pytest
import torch

from maritime_sod.cli import main
from maritime_sod.data.coco import load_coco


@pytest.fixture(scope="module")
def tiny_ckpt(toy_coco, tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    metrics = out.parent / "metrics.json"
    threads = torch.get_num_threads()
    rc = main(["train-detector", "--train", str(toy_coco), "--val", str(toy_coco), "--out", str(out),
               "--epochs", "2", "--batch-size", "3", "--crop-size", "64", "--no-progress", "--threads", "1",
               "--test", str(toy_coco), "--test-tile-size", "64", "--metrics-out", str(metrics)])
    assert torch.get_num_threads() == threads  # --threads applies to the training only
    assert rc == 0
    report = json.loads(metrics.read_text())
    assert report["steps"] == 4 and "AP50" in report["val"] and "AP50" in report["test"]
    assert report["total_minutes"] >= report["minutes"] >= 0  # data + training + test >= training
    return out


def test_detect_writes_annotated_images_and_coco_results(tiny_ckpt, toy_coco, tmp_path):
    images = toy_coco.parent / "images"
    out = tmp_path / "det"
    rc = main(["detect", str(images), "--weights", str(tiny_ckpt), "--policy", "none", "--tile-size", "64",
               "--score-threshold", "0.01", "--meta", str(toy_coco), "--out", str(out), "--no-progress"])
    assert rc == 0
    assert sorted(p.name for p in out.glob("*.jpg")) == sorted(p.stem + ".jpg" for p in images.glob("*.png"))
    results = json.loads((out / "detections.json").read_text())
    gt_ids = {im["id"] for im in load_coco(toy_coco)["images"]}
    assert results and {r["image_id"] for r in results} <= gt_ids
    assert all(len(r["bbox"]) == 4 and r["score"] >= 0.01 for r in results)


def test_detect_single_image_with_altitude(tiny_ckpt, toy_coco, tmp_path):
    image = next((toy_coco.parent / "images").glob("*.png"))
    rc = main(["detect", str(image), "--weights", str(tiny_ckpt), "--altitude", "30", "--out", str(tmp_path),
               "--no-progress", "--no-draw"])
    assert rc == 0 and (tmp_path / "detections.json").is_file() and not list(tmp_path.glob("*.jpg"))


def test_detect_errors(tiny_ckpt, tmp_path, capsys):
    assert main(["detect", str(tmp_path / "nope"), "--weights", str(tiny_ckpt), "--out", str(tmp_path)]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["detect", str(tmp_path / "empty"), "--weights", str(tiny_ckpt), "--out", str(tmp_path)]) == 2
    assert "expected image files" in capsys.readouterr().err
    assert main(["train-detector", "--out", str(tmp_path / "x.pt")]) == 2
    assert "--train: expected a COCO annotation file" in capsys.readouterr().err


@pytest.mark.parametrize("flag,expected", [([], 1), (["--class-agnostic"], 1), (["--no-consensus"], 2)])
def test_detect_class_agnostic_merges_across_classes(monkeypatch, tmp_path, flag, expected):
    import numpy as np

    import maritime_sod.models as models
    from maritime_sod.data.image import save_image

    from models.stubs import FixedBoxModel  # tests/models/stubs.py

    # one object, seen as a swimmer (0.9) and as a boat (0.6) by a hesitating detector
    stub = FixedBoxModel([[10.0, 10.0, 30.0, 30.0], [11.0, 10.0, 31.0, 30.0]], scores=[0.9, 0.6], labels=[1, 2])
    stub.score_thresh = 0.05
    monkeypatch.setattr(models, "load_detector", lambda *a, **k: stub)
    save_image(tmp_path / "a.png", np.zeros((64, 64, 3), np.uint8))
    out = tmp_path / "out"
    rc = main(["detect", str(tmp_path / "a.png"), "--policy", "none", "--tile-size", "64", "--out", str(out),
               "--no-progress", "--no-draw", "--rescorer", "none", *flag])  # the stub is not the shipped detector
    assert rc == 0
    results = json.loads((out / "detections.json").read_text())
    assert len(results) == expected
    assert results[0]["category_id"] == 1 and results[0]["score"] == pytest.approx(0.9)


def test_cli_detect_two_stage(tmp_path, monkeypatch):
    from maritime_sod.models import TwoStageDetector
    from maritime_sod.data.image import save_image
    from maritime_sod.models import DEFAULT_PRESET, build_detector, save_checkpoint

    ckpt = tmp_path / "random.pt"
    save_checkpoint(ckpt, build_detector(DEFAULT_PRESET))
    sea = torch.full((3, 700, 900), 0.2)  # 2 x 2 tiles
    sea[:, 100:110, 150:162] = 0.95
    save_image(tmp_path / "sea.png", sea)
    calls = []
    forward = TwoStageDetector.forward

    def spy(self, *args, **kwargs):
        out = forward(self, *args, **kwargs)
        st = self.last_stats
        calls.append((type(self.proposer).__name__, st["rois"] > 0, st["crops"] + st["sliced_tiles"]))
        return out

    monkeypatch.setattr(TwoStageDetector, "forward", spy)
    out = tmp_path / "out"
    rc = main(["detect", str(tmp_path / "sea.png"), "--weights", str(ckpt), "--two-stage", "--proposer", "otsu",
               "--altitude", "30", "--out", str(out), "--no-progress", "--no-draw"])
    assert rc == 0 and (out / "detections.json").is_file()
    assert calls == [("OtsuProposer", True, 1)]  # one crop instead of 4 tiles


def test_train_detector_cls_loss_is_stored_and_kept_on_resume(toy_coco, tmp_path, capsys):
    out = tmp_path / "qfl.pt"
    args = ["--train", str(toy_coco), "--val", str(toy_coco), "--batch-size", "3", "--crop-size", "64",
            "--no-progress", "--threads", "1"]
    assert main(["train-detector", *args, "--out", str(out), "--epochs", "1", "--cls-loss", "quality_focal"]) == 0
    ck = torch.load(out, weights_only=True)
    assert ck["model"]["overrides"] == {"cls_loss": "quality_focal"}
    # resuming with the other loss is refused, naming both; without --cls-loss the checkpoint's is kept
    assert main(["train-detector", *args, "--out", str(tmp_path / "r.pt"), "--epochs", "2", "--resume", str(out),
                 "--cls-loss", "focal"]) == 2
    assert "--cls-loss focal: --resume" in capsys.readouterr().err
    assert main(["train-detector", *args, "--out", str(tmp_path / "r.pt"), "--epochs", "2",
                 "--resume", str(out)]) == 0
    assert torch.load(tmp_path / "r.pt", weights_only=True)["model"]["overrides"] == {"cls_loss": "quality_focal"}


@pytest.mark.parametrize("flag, value, message", [
    ("--workers", "-1", "--workers: expected an int >= 0, got -1"),
    ("--synthetic-workers", "0", "argument --synthetic-workers: expected a positive integer, got '0'"),
    ("--synthetic-flights", "-2", "--synthetic-flights: expected an int >= 0, got -2"),
    ("--synthetic-flights", "3", "--synthetic-flights 3: expected --synthetic DIR as well, got none"),
    ("--synthetic-flight-every", "0", "argument --synthetic-flight-every: expected a positive integer, got '0'"),
])
def test_train_detector_worker_counts_are_checked(toy_coco, tmp_path, capsys, flag, value, message):
    rc = main(["train-detector", "--train", str(toy_coco), "--out", str(tmp_path / "w.pt"), flag, value])
    assert rc == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "w.pt").exists()


def test_train_detector_workers_reach_the_run(toy_coco, tmp_path):
    out = tmp_path / "w.pt"
    assert main(["train-detector", "--train", str(toy_coco), "--batch-size", "3", "--crop-size", "64", "--epochs", "1",
                 "--no-progress", "--threads", "1", "--workers", "2", "--out", str(out)]) == 0
    assert torch.load(out, weights_only=True)["meta"]["train_config"]["workers"] == 2


def test_train_detector_freeze_norm_reaches_the_run(toy_coco, tmp_path):
    out = tmp_path / "f.pt"
    args = ["train-detector", "--train", str(toy_coco), "--batch-size", "3", "--crop-size", "64", "--epochs", "1",
            "--no-progress", "--threads", "1", "--out", str(out)]
    assert main(args + ["--freeze-norm"]) == 0
    assert torch.load(out, weights_only=True)["meta"]["train_config"]["freeze_norm"] is True
    assert main(args) == 0
    assert torch.load(out, weights_only=True)["meta"]["train_config"]["freeze_norm"] is False
