"""`torchrun --nproc-per-node 2 -m maritime_sod detect`: the gathered result equals one process's; a rank with
no images; a failing, a dying and a hanging rank leave no detections.json (CPU, gloo, tiny images)."""
import json

import pytest
import torch

from maritime_sod.cli import main
from maritime_sod.data.image import save_image

from .conftest import HERE, torchrun

# the shipped weights at a small tile, every box shown: many boxes per image to compare
OPTIONS = ["--policy", "none", "--tile-size", "64", "--score-threshold", "0.05", "--device", "cpu", "--no-progress"]


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    """im0..im3 (96 x 120 sea with bright squares) and im0b.png, which cannot be decoded.

    Sorted: im0, im0b, im1, im2, im3, so rank 0 gets im0, im1, im3 and rank 1 gets im0b, im2."""
    root = tmp_path_factory.mktemp("images")
    g = torch.Generator().manual_seed(0)
    for i in range(4):
        img = torch.zeros(3, 96, 120)
        img[1], img[2] = 0.3, 0.5
        for _ in range(3):
            x, y = (int(torch.randint(0, 100, (), generator=g)), int(torch.randint(0, 80, (), generator=g)))
            img[:, y:y + 10, x:x + 10] = 1.0
        save_image(root / f"im{i}.png", img)
    (root / "im0b.png").write_bytes(b"this is not a png")
    return root


def _outputs(out):
    results = json.loads((out / "detections.json").read_text())
    index = [{k: v for k, v in e.items() if k != "ms"} for e in json.loads((out / "images.json").read_text())]
    return results, index, json.loads((out / "run.json").read_text())


def _same_results(a, b):
    assert [(r["image_id"], r["category_id"]) for r in a] == [(r["image_id"], r["category_id"]) for r in b]
    for x, y in zip(a, b):
        assert x["bbox"] == pytest.approx(y["bbox"], abs=1e-4) and x["score"] == pytest.approx(y["score"], abs=1e-5)


def test_two_ranks_give_the_single_process_result(images, tmp_path):
    single, sharded = tmp_path / "single", tmp_path / "sharded"
    assert main(["detect", str(images), *OPTIONS, "--out", str(single)]) == 1  # im0b skipped
    proc = torchrun(["-m", "maritime_sod", "detect", images, *OPTIONS, "--out", sharded], cwd=tmp_path)
    assert proc.returncode == 1, proc.stderr[-3000:]  # skipped inputs: status 1, as one process
    r1, i1, run1 = _outputs(single)
    r2, i2, run2 = _outputs(sharded)
    assert len(r1) > 20 and {r["image_id"] for r in r1} == {1, 2, 3, 4}  # im0b consumed no id
    _same_results(r2, r1)
    assert i2 == i1  # ids, files, drawings (names and order), counts
    assert [e["file_name"] for e in i2] == [str(images / f"im{i}.png") for i in range(4)]
    assert sorted(p.name for p in sharded.glob("*.jpg")) == ["im0.jpg", "im1.jpg", "im2.jpg", "im3.jpg"]
    for key in ("status", "inputs", "done", "skipped", "counts", "images_without_meta", "altitude_sources"):
        assert run2[key] == run1[key], key
    assert run2["status"] == "complete_with_skips" and run2["skipped"][0]["file"] == str(images / "im0b.png")
    assert run2["world_size"] == 2 and not (sharded / ".shards").exists()
    assert "5 image(s)" not in proc.stdout and "4 image(s)" in proc.stdout and "(2 ranks)" in proc.stdout


def test_more_ranks_than_images(images, tmp_path):
    one = images / "im2.png"
    single, sharded = tmp_path / "single", tmp_path / "sharded"
    assert main(["detect", str(one), *OPTIONS, "--no-draw", "--out", str(single)]) == 0
    proc = torchrun(["-m", "maritime_sod", "detect", one, *OPTIONS, "--no-draw", "--out", sharded], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r1, i1, _ = _outputs(single)
    r2, i2, run2 = _outputs(sharded)
    _same_results(r2, r1)
    assert i2 == i1 and [e["id"] for e in i2] == [1]
    assert run2["status"] == "complete" and [r["inputs"] for r in run2["ranks"]] == [1, 0]


def test_a_failing_rank_fails_the_run_and_leaves_no_detections(images, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "detections.json").write_text("[]")  # a previous run's result must not survive a failed run
    proc = torchrun(["-m", "maritime_sod", "detect", images, *OPTIONS, "--strict", "--out", out], cwd=tmp_path)
    assert proc.returncode != 0
    assert not (out / "detections.json").exists() and not (out / "images.json").exists()
    record = json.loads((out / "run.json").read_text())
    assert record["status"] == "failed" and record["error"].startswith("rank 1: ") and "im0b.png" in record["error"]
    assert "rank 1 of 2 failed" in proc.stderr
    assert (out / ".shards" / "rank-00000" / "detections.json").is_file()  # rank 0's part, kept for inspection


def test_a_rank_that_dies_leaves_no_detections(images, tmp_path):
    out = tmp_path / "out"
    proc = torchrun([HERE / "_detect_worker.py", "die", images, out], cwd=tmp_path)
    assert proc.returncode != 0
    assert not (out / "detections.json").exists()
    assert (out / "run.json").is_file(), proc.stderr[-3000:]
    # rank 0 sees the lost peer in the gather ("failed"), unless torchrun stopped it first ("running")
    assert json.loads((out / "run.json").read_text())["status"] in ("failed", "running")


def test_a_rank_that_hangs_times_out(images, tmp_path):
    out = tmp_path / "out"
    # 8 s: long enough for both processes to start on a loaded machine, far below the hang's 60 s
    proc = torchrun([HERE / "_detect_worker.py", "hang", images, out], cwd=tmp_path,
                    env={"MARITIME_SOD_DIST_TIMEOUT": "8"})
    assert proc.returncode != 0
    assert not (out / "detections.json").exists()
    assert (out / "run.json").is_file(), proc.stderr[-3000:]
    record = json.loads((out / "run.json").read_text())
    assert record["status"] == "failed" and "MARITIME_SOD_DIST_TIMEOUT" in record["error"]
