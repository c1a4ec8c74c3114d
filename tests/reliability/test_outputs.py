"""maritime_sod/outputs.py: atomic writes under faults, checked image writes, input protection, locks, names."""
import errno
import json
import os
import random
import subprocess
import textwrap
import time

import numpy as np
import pytest

from maritime_sod import outputs
from maritime_sod.outputs import (LOCK_NAME, LockedError, OutputDir, OutputError, RunLock, atomic_write_json,
                                  atomic_write_text, check_output_dir, check_output_file, output_names, write_image)

from .conftest import PYTHON, enospc, python_env


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


# ----------------------------------------------------------------------------------------------- atomic writes
def test_atomic_write_json_ends_with_a_newline(tmp_path):
    target = atomic_write_json(tmp_path / "r.json", {"a": [1, 2]}, indent=1)
    assert target.read_text() == '{\n "a": [\n  1,\n  2\n ]\n}\n'


def test_disk_full_keeps_the_previous_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "detections.json"
    atomic_write_json(target, [{"good": 1}])
    monkeypatch.setattr(outputs, "_write", enospc)
    with pytest.raises(OSError, match=r"could not write '.*detections\.json': No space left on device") as info:
        atomic_write_json(target, [{"new": 2}] * 1000)
    assert info.value.errno == errno.ENOSPC
    assert json.loads(target.read_text()) == [{"good": 1}]
    assert leftovers(tmp_path) == []


def test_a_failure_half_way_keeps_the_previous_file(tmp_path, monkeypatch):
    """The first 4 MiB chunk reaches the disk, the second does not (disk full in the middle)."""
    target = tmp_path / "big.bin"
    target.write_bytes(b"old")
    real = outputs._write
    calls = []

    def second_fails(fh, data):
        calls.append(len(data))
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(fh, data)

    monkeypatch.setattr(outputs, "_write", second_fails)
    with pytest.raises(OSError):
        outputs.atomic_write_bytes(target, b"x" * (5 << 20))
    assert calls == [4 << 20, 1 << 20] and target.read_bytes() == b"old" and leftovers(tmp_path) == []


def test_ctrl_c_during_a_write_keeps_the_previous_file(tmp_path, monkeypatch):
    target = tmp_path / "a.txt"
    target.write_text("old")

    def interrupt(fh, data):
        raise KeyboardInterrupt

    monkeypatch.setattr(outputs, "_write", interrupt)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_text(target, "new")
    assert target.read_text() == "old" and leftovers(tmp_path) == []


def test_coco_writers_are_atomic(tmp_path, monkeypatch):
    import torch

    from maritime_sod.data.coco import write_coco, write_coco_results

    results = tmp_path / "detections.json"
    pred = {"image_id": 1, "boxes": torch.tensor([[0.0, 0.0, 2.0, 3.0]]), "scores": torch.tensor([0.5]),
            "labels": torch.tensor([1])}
    write_coco_results(results, [pred])
    gt = write_coco(tmp_path / "gt.json", [{"id": 1, "file_name": "a.jpg", "width": 4, "height": 4}], [])
    before = results.read_bytes(), gt.read_bytes()
    monkeypatch.setattr(outputs, "_write", enospc)
    with pytest.raises(OSError, match="No space left"):
        write_coco_results(results, [pred] * 3)
    with pytest.raises(OSError, match="No space left"):
        write_coco(gt, [{"id": 2, "file_name": "b.jpg", "width": 4, "height": 4}], [])
    assert (results.read_bytes(), gt.read_bytes()) == before and leftovers(tmp_path) == []


def test_atomic_write_refuses_a_folder(tmp_path):
    with pytest.raises(OutputError, match="it is a folder"):
        atomic_write_text(tmp_path, "x")


# ------------------------------------------------------------------------------------------------ image writes
def test_image_writes_are_checked(tmp_path, monkeypatch):
    import cv2

    img = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(OutputError, match=r"could not write image '.*x\.txt': no writer for the extension '\.txt'"):
        write_image(tmp_path / "x.txt", img)
    monkeypatch.setattr(cv2, "imencode", lambda ext, im, params=None: (False, None))
    with pytest.raises(OutputError, match=r"could not write image '.*y\.jpg': OpenCV's \.jpg encoder failed"):
        write_image(tmp_path / "y.jpg", img)
    assert list(tmp_path.iterdir()) == []


def test_save_image_goes_through_the_checked_writer(tmp_path, monkeypatch):
    import cv2

    from maritime_sod.data.image import save_image

    monkeypatch.setattr(cv2, "imencode", lambda ext, im, params=None: (False, None))
    with pytest.raises(ValueError, match="encoder failed"):
        save_image(tmp_path / "a.png", np.zeros((4, 4, 3), np.uint8))
    assert not (tmp_path / "a.png").exists()


# ------------------------------------------------------------------------------------------- output names
def test_colliding_stems_get_their_extension_in_the_name(tmp_path):
    files = [tmp_path / n for n in ("x.jpg", "x.png", "X.tif", "y.jpg", "x__png.jpg")]
    want = {"x.jpg": "x__jpg.jpg", "x.png": "x__png.jpg", "X.tif": "X__tif.jpg", "y.jpg": "y.jpg",
            "x__png.jpg": "x__png__2.jpg"}  # x.png sorts before x__png.jpg and keeps the plain form
    for seed in range(3):  # the mapping does not depend on the input order
        shuffled = files[:]
        random.Random(seed).shuffle(shuffled)
        assert {p.name: n for p, n in output_names(shuffled, ".jpg").items()} == want
    assert {p.name: n for p, n in output_names(files[3:4], ".jpg", "_anomaly").items()} == {"y.jpg": "y_anomaly.jpg"}
    assert output_names([], ".jpg") == {}


# ---------------------------------------------------------------------------------------- places and inputs
def test_output_dir_refuses_an_input_folder_and_input_files(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    (src / "a.jpg").write_bytes(b"original")
    with pytest.raises(OutputError, match=r"--out '.*in': is a folder holding this run's inputs.*--overwrite"):
        OutputDir(src, inputs=[src / "a.jpg"])
    with pytest.raises(OutputError, match="is a folder holding"):  # another spelling of the same folder
        OutputDir(tmp_path / "in" / ".." / "in", inputs=[src / "a.jpg"])
    with OutputDir(src, inputs=[src / "a.jpg"], allow_inputs=True) as out:  # --overwrite
        assert out.target("b.jpg") == src / "b.jpg"
    with OutputDir(tmp_path / "out", inputs=[src / "a.jpg"], input_dirs=[]) as out:
        os.link(src / "a.jpg", tmp_path / "out" / "a.jpg")  # the same file under the output folder
        with pytest.raises(OutputError, match="refusing to overwrite the input file"):
            out.write_bytes("a.jpg", b"drawing")
    assert (src / "a.jpg").read_bytes() == b"original"


def test_the_messages_name_an_overwrite_flag_only_where_the_command_has_one(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    (src / "a.jpg").write_bytes(b"original")
    with pytest.raises(OutputError) as err:
        OutputDir(src, inputs=[src / "a.jpg"], overwrite_option="--force")
    assert str(err.value).endswith("(choose another folder, or pass --force to allow it)")
    with pytest.raises(OutputError) as err:
        OutputDir(src, inputs=[src / "a.jpg"], overwrite_option=None)
    assert str(err.value).endswith("outputs there could replace them (choose another folder)")
    for flag, ending in (("--overwrite", "(choose another folder, or pass --overwrite)"),
                         (None, "(choose another folder)")):
        with OutputDir(tmp_path / f"out{flag}", inputs=[src / "a.jpg"], input_dirs=[], overwrite_option=flag) as out:
            os.link(src / "a.jpg", out.path / "a.jpg")
            with pytest.raises(OutputError) as err:
                out.write_bytes("a.jpg", b"drawing")
            assert str(err.value) == f"--out: refusing to overwrite the input file {str(out.path / 'a.jpg')!r} {ending}"
    assert (src / "a.jpg").read_bytes() == b"original"


def test_check_output_file_and_dir(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match=r"--out '.*': expected a file name, got an existing folder"):
        check_output_file(tmp_path, "--out")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        check_output_file(tmp_path / "f" / "ckpt.pt", "--out")
    with pytest.raises(OutputError, match="expected a folder, got an existing file"):
        check_output_dir(tmp_path / "f")
    assert check_output_file(tmp_path / "new" / "deeper" / "c.pt") == tmp_path / "new" / "deeper" / "c.pt"
    assert sorted(p.name for p in (tmp_path / "new" / "deeper").iterdir()) == []  # the probe left nothing


# ------------------------------------------------------------------------------------------------------ locks
def test_a_second_lock_is_refused_and_release_removes_the_file(tmp_path):
    with RunLock(tmp_path) as lock:
        info = json.loads(lock.path.read_text())
        assert info["pid"] == os.getpid()
        with pytest.raises(LockedError, match=rf"is in use by another run \(pid {os.getpid()} .*delete"):
            RunLock(tmp_path).acquire()
    assert not (tmp_path / LOCK_NAME).exists()
    RunLock(tmp_path).acquire().release()


def test_a_stale_lock_is_taken_over(tmp_path):
    """A lock file left by a killed run (nobody holds its fcntl lock) does not block the next run."""
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": 999999999, "host": "gone", "command": "x"}))
    with RunLock(tmp_path) as lock:
        assert json.loads(lock.path.read_text())["pid"] == os.getpid()


def test_a_lock_held_by_another_process_is_refused(tmp_path):
    script = textwrap.dedent(f"""
        import time
        from maritime_sod.outputs import RunLock
        lock = RunLock({str(tmp_path)!r}).acquire()
        print("locked", flush=True)
        time.sleep(30)
    """)
    proc = subprocess.Popen([PYTHON, "-c", script], stdout=subprocess.PIPE, text=True, env=python_env())
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(LockedError, match=rf"pid {proc.pid}"):
            RunLock(tmp_path).acquire()
    finally:
        proc.kill()
        proc.wait()
    deadline = time.time() + 5  # the killed holder's lock is stale now: taken over
    while True:
        try:
            RunLock(tmp_path).acquire().release()
            break
        except LockedError:
            assert time.time() < deadline
            time.sleep(0.05)
