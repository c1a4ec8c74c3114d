"""CLI: `maritime-sod anomaly` and `maritime-sod train-vae` (fixtures: tests/conftest.py)."""
import json

import cv2

from maritime_sod.cli import main


def test_anomaly_cli(trained_ckpt, tiny_coco, tmp_path):
    images = tiny_coco.parent / "images"
    out = tmp_path / "out"
    rc = main(["anomaly", str(images), "--out", str(out), "--weights", str(trained_ckpt[0]), "--threshold", "otsu",
               "--no-progress"])
    assert rc == 0
    recs = json.loads((out / "rois.json").read_text())
    assert len(recs) == 6 and all(set(r) == {"file", "boxes", "scores", "threshold"} for r in recs)
    ov = cv2.imread(str(out / "img_0_anomaly.jpg"))
    assert ov is not None and ov.shape == (128, 192, 3)
    rc = main(["anomaly", str(images / "img_1.png"), "--out", str(tmp_path / "b"), "--baseline", "otsu",
               "--no-progress"])
    assert rc == 0 and (tmp_path / "b" / "img_1_anomaly.jpg").is_file()
    assert main(["anomaly", str(tmp_path / "missing"), "--out", str(out), "--weights", str(trained_ckpt[0])]) == 2


def test_train_vae_cli(tiny_background, tmp_path, capsys):
    out = tmp_path / "cli.pt"
    rc = main(["train-vae", "--data", str(tiny_background), "--out", str(out), "--epochs", "1", "--batch-size", "16",
               "--no-progress"])
    assert rc == 0 and out.is_file()
    summary = json.loads(capsys.readouterr().out)
    assert summary["epochs"] == 1 and summary["min_score"] > 0
