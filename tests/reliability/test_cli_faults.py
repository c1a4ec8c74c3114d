"""Fault injection through the command line: bad files among good ones, disk full, failed image writes, writes
into the input folder, name collisions, concurrent runs, wrong checkpoints. Every case of issue 13's classes 2-4."""
import json
import shutil

import cv2
import numpy as np
import pytest

from maritime_sod import outputs
from maritime_sod.models.checkpoint import default_weights_path
from maritime_sod.outputs import LOCK_NAME, RunLock

from .conftest import enospc, write_image

# the stand-in detector's one box on noise images is not re-scored: the shipped rescorer judges real candidates,
# and which side of its operating threshold a noise box falls on is not what these tests are about
FAST = ["--policy", "none", "--tile-size", "64", "--rescorer", "none", "--no-progress"]


@pytest.fixture
def folder(tmp_path):
    """Three good images and a 0-byte one."""
    src = tmp_path / "in"
    for i, name in enumerate(("a.jpg", "b.png", "c.jpg")):
        write_image(src / name, seed=i)
    (src / "zero.jpg").write_bytes(b"")
    return src


def one_error_line(err, command):
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"maritime-sod {command}: error: "), err
    assert "Traceback" not in err
    return lines[0]


# --------------------------------------------------------------------------------------- one bad file
def test_a_zero_byte_image_is_skipped_and_the_others_are_written(stub_detector, folder, tmp_path, cli):
    out = tmp_path / "out"
    rc, stdout, err = cli("detect", folder, "--out", out, *FAST)
    assert rc == 1  # finished, but an input was skipped
    assert "skipped" in err and "zero.jpg" in err and "the file is empty (0 bytes)" in err
    assert "skipped 1 of 4 input(s)" in stdout and "zero.jpg" in stdout
    results = json.loads((out / "detections.json").read_text())
    assert sorted({r["image_id"] for r in results}) == [1, 2, 3]  # one box per good image
    index = json.loads((out / "images.json").read_text())
    assert [e["file_name"].split("/")[-1] for e in index] == ["a.jpg", "b.png", "c.jpg"]
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "complete_with_skips" and run["done"] == 3 and run["inputs"] == 4
    assert [s["file"].split("/")[-1] for s in run["skipped"]] == ["zero.jpg"]
    assert sorted(p.name for p in out.glob("*.jpg")) == ["a.jpg", "b.jpg", "c.jpg"]


def test_strict_stops_at_the_first_bad_image(stub_detector, folder, tmp_path, cli):
    (folder / "a0.jpg").write_bytes(cv2.imencode(".jpg", np.zeros((40, 40, 3), np.uint8))[1].tobytes()[:200])
    rc, _, err = cli("detect", folder, "--out", tmp_path / "out", "--strict", *FAST)
    assert rc == 2
    line = one_error_line(err, "detect")
    assert "a0.jpg" in line and "truncated or corrupt JPEG" in line and "--strict" in line
    run = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run["status"] == "failed" and run["done"] == 1  # a.jpg was done before a0.jpg


def test_truncated_image_in_anomaly_is_skipped(folder, tmp_path, cli):
    data = (folder / "a.jpg").read_bytes()
    (folder / "cut.jpg").write_bytes(data[: len(data) // 3])
    rc, stdout, err = cli("anomaly", folder, "--out", tmp_path / "an", "--baseline", "otsu", "--no-progress")
    assert rc == 1 and "cut.jpg" in err and "truncated JPEG" in err
    assert len(json.loads((tmp_path / "an" / "rois.json").read_text())) == 3
    assert json.loads((tmp_path / "an" / "run.json").read_text())["status"] == "complete_with_skips"


# ------------------------------------------------------------------------------------ inputs never overwritten
def test_detect_refuses_its_input_folder_as_out(stub_detector, folder, cli):
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    rc, _, err = cli("detect", folder, "--out", folder, *FAST)
    assert rc == 2
    assert "is a folder holding this run's inputs" in one_error_line(err, "detect")
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # nothing replaced, nothing added
    assert stub_detector.calls == 0  # refused before any work
    rc, _, _ = cli("detect", folder / "a.jpg", "--out", folder, *FAST)  # a single image: its folder
    assert rc == 2 and (folder / "a.jpg").read_bytes() == before["a.jpg"]


def test_overwrite_allows_the_input_folder(stub_detector, folder, cli):
    rc, _, _ = cli("detect", folder, "--out", folder, "--overwrite", "--no-draw", *FAST)
    assert rc == 1 and (folder / "detections.json").is_file()


def test_detect_refuses_the_folder_of_meta(stub_detector, folder, tmp_path, cli):
    meta = tmp_path / "m" / "images.json"  # detect writes OUT/images.json: it would replace --meta
    meta.parent.mkdir()
    meta.write_text(json.dumps({"images": [], "annotations": [], "categories": []}))
    rc, _, err = cli("detect", folder, "--meta", meta, "--out", meta.parent, *FAST)
    assert rc == 2 and "holding this run's inputs" in err
    assert json.loads(meta.read_text()) == {"images": [], "annotations": [], "categories": []}


def test_tile_dataset_refuses_the_annotation_folder(tmp_path, cli):
    src = tmp_path / "set"
    write_image(src / "images" / "a.png", 40, 60)
    ann = src / "annotations.json"
    ann.write_text(json.dumps({"images": [{"id": 1, "file_name": "a.png", "width": 60, "height": 40}],
                               "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [5, 5, 8, 8]}],
                               "categories": [{"id": 1, "name": "swimmer"}]}))
    before = ann.read_bytes()
    for extra in ([], ["--overwrite"]):
        rc, _, err = cli("tile-dataset", ann, "--out", src, "--no-progress", *extra)
        assert rc == 2 and ann.read_bytes() == before
        assert sorted(p.name for p in (src / "images").iterdir()) == ["a.png"]
    one_error_line(err, "tile-dataset")
    rc, _, _ = cli("tile-dataset", ann, "--out", tmp_path / "tiles", "--no-progress")
    assert rc == 0
    rc, _, err = cli("tile-dataset", ann, "--out", tmp_path / "tiles", "--no-progress")  # an existing set
    assert rc == 2 and "already holds a tiled set" in err
    assert cli("tile-dataset", ann, "--out", tmp_path / "tiles", "--no-progress", "--overwrite")[0] == 0


def test_colliding_stems_are_drawn_to_distinct_files(stub_detector, tmp_path, cli):
    src = tmp_path / "in"
    write_image(src / "x.jpg", seed=1)
    write_image(src / "x.png", 30, 30, seed=2)
    out = tmp_path / "out"
    assert cli("detect", src, "--out", out, *FAST)[0] == 0
    assert sorted(p.name for p in out.glob("*.jpg")) == ["x__jpg.jpg", "x__png.jpg"]
    assert cv2.imread(str(out / "x__png.jpg")).shape == (30, 30, 3)
    index = json.loads((out / "images.json").read_text())
    assert [(e["file_name"].split("/")[-1], e["drawing"]) for e in index] == [("x.jpg", "x__jpg.jpg"),
                                                                             ("x.png", "x__png.jpg")]


# --------------------------------------------------------------------------------- non-atomic, unchecked writes
def test_disk_full_while_writing_detections_keeps_the_previous_file(stub_detector, folder, tmp_path, cli,
                                                                    monkeypatch):
    (folder / "zero.jpg").unlink()
    out = tmp_path / "out"
    assert cli("detect", folder, "--out", out, "--no-draw", *FAST)[0] == 0
    good = (out / "detections.json").read_bytes()
    real = outputs.atomic_write_bytes

    def full_for_detections(path, data):
        if str(path).endswith("detections.json"):
            return enospc()
        return real(path, data)

    monkeypatch.setattr(outputs, "atomic_write_bytes", full_for_detections)
    rc, _, err = cli("detect", folder, "--out", out, "--no-draw", *FAST)
    assert rc == 2 and "No space left on device" in one_error_line(err, "detect")
    assert (out / "detections.json").read_bytes() == good
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


def test_a_failed_image_write_is_an_error_not_a_count(stub_detector, folder, tmp_path, cli, monkeypatch):
    (folder / "zero.jpg").unlink()
    real = cv2.imencode
    calls = []

    def second_fails(ext, img, params=None):
        calls.append(ext)
        return (False, None) if len(calls) == 2 else real(ext, img, params or [])

    monkeypatch.setattr(cv2, "imencode", second_fails)
    out = tmp_path / "out"
    rc, stdout, err = cli("detect", folder, "--out", out, *FAST)
    assert rc == 2 and "encoder failed" in one_error_line(err, "detect") and "3 image(s)" not in stdout
    assert sorted(p.name for p in out.glob("*.jpg")) == ["a.jpg"]  # the first drawing, nothing partial
    assert json.loads((out / "run.json").read_text())["status"] == "failed"
    assert len(json.loads((out / "images.json").read_text())) == 1  # exactly what is on disk


def test_train_commands_check_out_before_training(tmp_path, cli, monkeypatch):
    import maritime_sod.models.training as training
    import maritime_sod.vae.train as vae_train

    def never(*a, **k):
        raise AssertionError("training started")

    monkeypatch.setattr(training, "train", never)
    monkeypatch.setattr(vae_train, "train_vae", never)
    coco = tmp_path / "c.json"
    coco.write_text(json.dumps({"images": [], "annotations": [], "categories": []}))
    (tmp_path / "ckpt_dir").mkdir()
    (tmp_path / "afile").write_text("x")
    cases = [
        ("train-detector", ["--train", coco, "--out", tmp_path / "ckpt_dir"],
         "expected a file name, got an existing folder"),
        ("train-detector", ["--train", coco, "--out", tmp_path / "afile" / "x.pt"], "is a file, not a folder"),
        ("train-detector", ["--train", coco, "--out", coco], "is an input of this run"),
        ("train-detector", ["--train", coco, "--out", tmp_path / "d.pt", "--metrics-out", tmp_path / "ckpt_dir"],
         "--metrics-out"),
        ("train-detector", ["--train", coco, "--out", tmp_path / "d.pt", "--resume", outputs.__file__],
         "--resume"),
        ("train-detector", ["--train", coco, "--out", tmp_path / "d.pt", "--init", outputs.__file__], "--init"),
        ("train-detector", ["--train", coco, "--out", tmp_path / "d.pt", "--init", outputs.__file__,
                            "--resume", outputs.__file__], "expected --init or --resume, got both"),
        ("train-detector", ["--train", coco, "--out", tmp_path / "d.pt", "--init", default_weights_path(),
                            "--preset", "fcos_small"], "holds a 'fcos_tiny' model, expected --preset 'fcos_small'"),
        ("train-vae", ["--data", coco, "--out", tmp_path / "ckpt_dir"], "expected a file name, got an existing folder"),
    ]
    for command, argv, match in cases:
        rc, _, err = cli(command, *argv)
        assert rc == 2 and match in one_error_line(err, command), (command, argv, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "c.json", "ckpt_dir"]  # no .tmp, no lock
    assert list((tmp_path / "ckpt_dir").iterdir()) == []


# ------------------------------------------------------------------------------------------------ concurrency
def test_a_second_run_into_a_locked_folder_is_refused(stub_detector, folder, tmp_path, cli):
    out = tmp_path / "out"
    out.mkdir()
    with RunLock(out):  # another run holds the folder
        rc, _, err = cli("detect", folder, "--out", out, *FAST)
        assert rc == 2 and "is in use by another run" in one_error_line(err, "detect")
        rc, _, err = cli("synth", "--out", out, "--recipe", "quick", "--num-images", "1", "--no-progress")
        assert rc == 2 and "is in use by another run" in err
    assert stub_detector.calls == 0 and sorted(p.name for p in out.iterdir()) == []
    (out / LOCK_NAME).write_text('{"pid": 999999999}')  # stale: left by a killed run
    assert cli("detect", folder, "--out", out, *FAST)[0] == 1
    assert not (out / LOCK_NAME).exists()


def test_synth_refuses_an_existing_dataset_and_a_bad_contact_sheet(tmp_path, cli, monkeypatch):
    import maritime_sod.data.synthetic as synthetic

    def never(*a, **k):
        raise AssertionError("rendering started")

    monkeypatch.setattr(synthetic, "generate_dataset", never)
    rc, _, err = cli("synth", "--out", tmp_path / "s", "--contact-sheet", tmp_path / "sheet.txt")
    assert rc == 2 and "--contact-sheet" in one_error_line(err, "synth") and "'.txt'" in err
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "annotations.json").write_text("{}")
    rc, _, err = cli("synth", "--out", tmp_path / "s")
    assert rc == 2 and "already holds a dataset" in err and (tmp_path / "s" / "annotations.json").read_text() == "{}"


# ----------------------------------------------------------------------------------------------- checkpoints
def test_wrong_kind_and_malicious_checkpoints_on_the_command_line(folder, tmp_path, cli):
    import os

    import torch

    from maritime_sod.vae.train import DEFAULT_WEIGHTS

    from .test_checkpoints import SystemCall

    rc, _, err = cli("detect", folder, "--weights", DEFAULT_WEIGHTS, "--out", tmp_path / "o", *FAST)
    line = one_error_line(err, "detect")
    assert rc == 2 and "expected a 'maritime_sod.detector' checkpoint" in line and "got a 'maritime_sod.vae'" in line
    marker = tmp_path / "PWNED"
    torch.save({"format": "maritime_sod.detector", "x": SystemCall(f"touch {marker}")}, tmp_path / "evil.pt")
    rc, _, err = cli("detect", folder, "--weights", tmp_path / "evil.pt", "--out", tmp_path / "o", *FAST)
    assert rc == 2 and "refused" in one_error_line(err, "detect") and not marker.exists()
    rc, _, err = cli("anomaly", folder, "--weights", tmp_path / "evil.pt", "--out", tmp_path / "o2")
    assert rc == 2 and "refused" in one_error_line(err, "anomaly") and not marker.exists()
    shutil.rmtree(tmp_path / "o", ignore_errors=True)
    assert os.name != "posix" or not marker.exists()
