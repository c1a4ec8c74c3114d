"""`detect --workers N` (decoding ahead) gives the result of the default loop; `--amp bf16` runs under
autocast; bad values are one-line errors naming the option (one process, CPU, tiny images)."""
import json

import pytest
import torch

from maritime_sod.cli import main
from maritime_sod.data.image import save_image

OPTIONS = ["--policy", "none", "--tile-size", "64", "--score-threshold", "0.05", "--device", "cpu", "--no-progress",
           "--no-draw"]


@pytest.fixture(autouse=True)
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    root = tmp_path_factory.mktemp("images")
    for i in range(2):
        img = torch.zeros(3, 64, 80)
        img[2] = 0.5
        img[:, 10 + 20 * i:20 + 20 * i, 30:40] = 1.0
        save_image(root / f"im{i}.png", img)
    (root / "im0b.png").write_bytes(b"not an image")  # between the two: skipped in its turn
    return root


def test_workers_give_the_same_result_and_skip_the_same_image(images, tmp_path, capsys):
    assert main(["detect", str(images), *OPTIONS, "--out", str(tmp_path / "a")]) == 1
    assert main(["detect", str(images), *OPTIONS, "--workers", "2", "--out", str(tmp_path / "b")]) == 1
    a = json.loads((tmp_path / "a" / "detections.json").read_text())
    b = json.loads((tmp_path / "b" / "detections.json").read_text())
    assert a == b and len(a) > 0
    run = json.loads((tmp_path / "b" / "run.json").read_text())
    assert [s["file"] for s in run["skipped"]] == [str(images / "im0b.png")] and run["done"] == 2


def test_amp_bf16_runs_the_pipeline_under_autocast(images, tmp_path, monkeypatch):
    import maritime_sod.accel as accel

    entered = []
    real = accel.autocast

    def spy(device, amp):
        entered.append((str(device), amp))
        return real(device, amp)

    monkeypatch.setattr(accel, "autocast", spy)
    one = images / "im1.png"
    assert main(["detect", str(one), *OPTIONS, "--amp", "bf16", "--out", str(tmp_path / "amp")]) == 0
    assert entered == [("cpu", "bf16")]
    results = json.loads((tmp_path / "amp" / "detections.json").read_text())
    assert all(0.05 <= r["score"] <= 1.0 and r["image_id"] == 1 for r in results)


@pytest.mark.parametrize("argv, message", [
    (["--workers", "-1"], "argument --workers: expected an integer >= 0, got '-1'"),
    (["--workers", "two"], "argument --workers: expected an integer >= 0, got 'two'"),
    (["--amp", "fp8"], "argument --amp: invalid choice: 'fp8'"),
])
def test_bad_values_are_one_line_errors(images, tmp_path, capsys, argv, message):
    assert main(["detect", str(images), *argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("maritime-sod detect: error: ") and message in err and "\n" not in err
