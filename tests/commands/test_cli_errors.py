"""The CLI's error policy: one line `maritime-sod COMMAND: error: ...` naming the option / file / line the user
wrote, exit status 2, no traceback unless --debug; quiet exit on a closed pipe; meta-file checks of detect."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from maritime_sod.cli import main

REPO = Path(__file__).resolve().parents[2]
FAST = ["--policy", "none", "--tile-size", "64", "--no-progress"]


def error_line(err, command):
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"maritime-sod {command}: error: ") and "Traceback" not in err
    return lines[0][len(f"maritime-sod {command}: error: "):]


@pytest.fixture
def run(capsys):
    def call(*argv):
        rc = main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return rc, out, err
    return call


@pytest.fixture
def image(tmp_path):
    import cv2

    path = tmp_path / "in" / "a.jpg"
    path.parent.mkdir()
    cv2.imwrite(str(path), np.full((40, 48, 3), 90, np.uint8))
    return path


@pytest.fixture
def stub(monkeypatch):
    import maritime_sod.models as models

    class OneBoxModel(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.score_thresh, self.calls = 0.05, 0
            self.weight = torch.nn.Parameter(torch.zeros(1))

        def forward(self, images):
            self.calls += 1
            return [{"boxes": torch.tensor([[4.0, 4.0, 20.0, 20.0]]), "scores": torch.tensor([0.9]),
                     "labels": torch.tensor([1])} for _ in images]

    model = OneBoxModel()
    monkeypatch.setattr(models, "load_detector", lambda *a, **k: model)
    return model


# ------------------------------------------------------------------------------------------- options
@pytest.mark.parametrize("argv, command, expected", [
    (["detect", "IMG", "--out", "OUT", "--altitude", "nan"], "detect",
     "argument --altitude: expected a finite number, got 'nan' (see maritime-sod detect --help)"),
    (["detect", "IMG", "--out", "OUT", "--altitude", "-5"], "detect",
     "--altitude: expected a positive altitude in metres, got -5.0"),
    (["detect", "IMG", "--out", "OUT", "--overlap", "1"], "detect", "--overlap: expected a ratio in [0, 1), got 1.0"),
    (["detect", "IMG", "--out", "OUT", "--tile-size", "0"], "detect",
     "argument --tile-size: expected a positive integer, got '0' (see maritime-sod detect --help)"),
    (["detect", "IMG", "--out", "OUT", "--max-stretch", "-0.5"], "detect",
     "--max-stretch: expected a share >= 0 (e.g. 0.25), got -0.5"),
    (["detect", "IMG", "--out", "OUT", "--max-tile-side", "600"], "detect",
     "--max-tile-side: expected a side >= --tile-size 640, got 600"),
    (["detect", "IMG", "--out", "OUT", "--max-tile-side", "1920", "--max-stretch", "0.25"], "detect",
     "--max-tile-side: cannot be combined with --max-stretch 0.25 (two ways of fitting tiles; give one)"),
    (["detect", "IMG", "--out", "OUT", "--match-threshold", "1.5"], "detect",
     "--match-threshold: expected a number in [0, 1], got 1.5"),
    (["detect", "IMG", "--out", "OUT", "--camera", "gopro"], "detect", "--camera: expected one of ["),
    (["detect", "IMG", "--out", "OUT", "--rescorer", "nope.pt"], "detect",
     "--rescorer: no such file 'nope.pt' (expected auto, none, default or a checkpoint of maritime-sod "
     "train-rescorer)"),
    (["anomaly", "IMG", "--out", "OUT", "--threshold", "nan"], "anomaly",
     "argument --threshold: expected a finite absolute score >= 0, got 'nan' (see maritime-sod anomaly --help)"),
    (["anomaly", "IMG", "--out", "OUT", "--threshold", "yenn"], "anomaly",
     "argument --threshold: expected one of otsu, triangle, yen, percentile, background, frame or a number, got 'yenn'"),
    (["detect", "IMG", "--out", "OUT", "--no-such-option"], "detect", "unrecognized arguments: --no-such-option"),
])
def test_bad_options_are_one_line_naming_the_option(run, image, tmp_path, argv, command, expected):
    argv = [str(image) if a == "IMG" else str(tmp_path / "o") if a == "OUT" else a for a in argv]
    rc, _, err = run(*argv)
    assert rc == 2
    assert error_line(err, command).startswith(expected)
    assert not (tmp_path / "o").exists()  # refused before anything was written


def test_device_cuda_without_a_gpu(run, image, tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    for command in (["detect", image, "--out", tmp_path / "o"], ["anomaly", image, "--out", tmp_path / "o"]):
        rc, _, err = run(*command, "--device", "cuda")
        assert rc == 2
        assert error_line(err, command[0]).startswith("--device cuda: no CUDA GPU is available on this machine")
    rc, _, err = run("detect", image, "--out", tmp_path / "o", "--device", "tpu")
    assert rc == 2 and error_line(err, "detect") == "--device: expected cpu, cuda or cuda:N, got 'tpu'"


def test_out_an_existing_file(run, image, tmp_path, stub):
    (tmp_path / "file").write_text("keep me")
    for command in ("detect", "anomaly"):
        rc, _, err = run(command, image, "--out", tmp_path / "file")
        assert rc == 2 and "expected a folder, got an existing file" in error_line(err, command)
    rc, _, err = run("synth", "--out", tmp_path / "file")
    assert rc == 2 and "expected a folder, got an existing file" in error_line(err, "synth")
    assert (tmp_path / "file").read_text() == "keep me"


def test_unbounded_tiling_names_tile_size_and_overlap(run, tmp_path, stub):
    import cv2

    big = tmp_path / "big.png"
    cv2.imwrite(str(big), np.zeros((2160, 3840, 3), np.uint8))
    rc, _, err = run("detect", big, "--out", tmp_path / "o", "--policy", "none", "--overlap", "0.99",
                     "--no-progress")
    assert rc == 2
    assert error_line(err, "detect") == (
        "--tile-size 640 with --overlap 0.99 (a step of 7 px) cuts a 3840x2160 frame into 100,521 tiles, more "
        "than the 10,000 allowed per frame: use a larger --tile-size or a smaller --overlap")
    assert stub.calls == 0


def test_debug_shows_the_traceback(image, tmp_path):
    with pytest.raises(ValueError, match="--altitude"):
        main(["detect", str(image), "--out", str(tmp_path / "o"), "--altitude", "-1", "--debug"])


def test_an_internal_error_is_one_line_too(run, image, tmp_path, monkeypatch):
    import maritime_sod.commands.detect as detect

    def bug(args):
        raise KeyError("boxes")

    monkeypatch.setattr(detect, "build_pipeline", bug)
    rc, _, err = run("detect", image, "--out", tmp_path / "o")
    assert rc == 2
    assert error_line(err, "detect") == "KeyError: missing key 'boxes' (an internal error; run with --debug for " \
                                        "the traceback)"


def test_a_closed_pipe_exits_quietly(tmp_path):
    gt = REPO / "tests" / "fixtures" / "seadronessee"
    code = ("import sys, os; r, w = os.pipe(); os.close(r); os.dup2(w, 1); "
            "from maritime_sod.cli import main; sys.exit(main(sys.argv[1:]))")
    proc = subprocess.run([sys.executable, "-c", code, "evaluate", str(gt / "instances_val.json"),
                           str(gt / "result_all_classes.json"), "--json"],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0 and proc.stderr == ""


# ------------------------------------------------------------------------------------------- --meta files
def write_meta(path, images):
    text = json.dumps({"images": images, "annotations": [], "categories": [{"id": 1, "name": "swimmer"}]}, indent=1)
    path.write_text(text)
    return text


def test_meta_ids_never_collide_with_the_file(run, tmp_path, stub):
    import cv2

    src = tmp_path / "in"
    src.mkdir()
    for name in ("a.jpg", "b.jpg", "c.jpg"):
        cv2.imwrite(str(src / name), np.zeros((40, 48, 3), np.uint8))
    meta = tmp_path / "meta.json"
    write_meta(meta, [{"id": 1, "file_name": "b.jpg", "width": 48, "height": 40, "meta": {"altitude": 20}},
                      {"id": 7, "file_name": "x.jpg", "width": 48, "height": 40}])
    rc, out, _ = run("detect", src, "--meta", meta, "--out", tmp_path / "o", "--no-draw", *FAST)
    assert rc == 0
    index = json.loads((tmp_path / "o" / "images.json").read_text())
    # b.jpg keeps its id 1; a.jpg and c.jpg, missing from the file, are numbered after its largest id (7)
    assert [(Path(e["file_name"]).name, e["id"]) for e in index] == [("a.jpg", 8), ("b.jpg", 1), ("c.jpg", 9)]
    assert "2 image(s) not found in" in out and "a.jpg, c.jpg" in out and "ids numbered from 8" in out
    run_json = json.loads((tmp_path / "o" / "run.json").read_text())
    assert run_json["images_without_meta"] == ["a.jpg", "c.jpg"]


@pytest.mark.parametrize("meta, message", [
    ({"altitude": -20}, "meta['altitude']: expected a positive altitude in metres, got -20"),
    ({"height_above_takeoff(meter)": "high"},
     "meta['height_above_takeoff(meter)']: expected a finite number, got 'high'"),
])
def test_bad_meta_values_name_the_file_line_and_image(run, image, tmp_path, stub, meta, message):
    path = tmp_path / "meta.json"
    text = write_meta(path, [{"id": 1, "file_name": "z.jpg", "width": 4, "height": 4},
                             {"id": 2, "file_name": "a.jpg", "width": 48, "height": 40, "meta": meta}])
    line = text.splitlines().index(next(s for s in text.splitlines() if '"a.jpg"' in s)) + 1
    rc, _, err = run("detect", image, "--meta", path, "--out", tmp_path / "o", *FAST)
    assert rc == 2
    assert error_line(err, "detect") == f"--meta {path}, line {line}: image 'a.jpg' (id 2): {message}"


def test_unknown_camera_in_meta_is_an_error(run, image, tmp_path, stub):
    path = tmp_path / "meta.json"
    write_meta(path, [{"id": 1, "file_name": "a.jpg", "width": 48, "height": 40, "camera": "hasselblad"}])
    rc, _, err = run("detect", image, "--meta", path, "--out", tmp_path / "o", *FAST)
    assert rc == 2
    assert "image 'a.jpg' (id 1): image['camera']: expected a camera preset name" in error_line(err, "detect")


def test_the_recorded_command_is_the_one_main_runs(tmp_path, monkeypatch):
    """run.json and checkpoints record `maritime-sod ARGS` of the arguments main() was given (not the caller's
    sys.argv), shell-quoted; outside main: sys.argv."""
    from maritime_sod.commands import _common

    monkeypatch.setattr(sys, "argv", ["pytest", "-k", "x"])
    assert _common.command_line() == "maritime-sod -k x"
    with _common.running_command(["detect", "a b.jpg", "--out", "o"]):
        assert _common.command_line() == "maritime-sod detect 'a b.jpg' --out o"
        with _common.running_command(["evaluate"]):
            assert _common.command_line() == "maritime-sod evaluate"
        assert _common.command_line() == "maritime-sod detect 'a b.jpg' --out o"
    assert _common.command_line() == "maritime-sod -k x"
    seen = []
    monkeypatch.setattr("maritime_sod.commands.synth.run", lambda args: seen.append(_common.command_line()) or 0)
    assert main(["synth", "--out", str(tmp_path / "s"), "--seed", "2"]) == 0
    assert seen == [f"maritime-sod synth --out {tmp_path / 's'} --seed 2"]
