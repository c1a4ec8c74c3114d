"""maritime-sod synth-video: every file is written and parses (tiny 320x180 flight)."""
import csv
import json

import cv2
import pytest

from maritime_sod.cli import main
from maritime_sod.eval.mot import read_mot
from maritime_sod.telemetry import read_srt


def test_synth_video_writes_video_srt_and_truth(tmp_path, capsys):
    out = tmp_path / "hover"
    rc = main(["synth-video", "--scenario", "hover", "--frames", "4", "--size", "320x180", "--seed", "2",
               "--out", str(out), "--no-progress"])
    assert rc == 0
    assert "hover: 4 frames 320x180 at 10 fps, 5 object(s)" in capsys.readouterr().out
    cap = cv2.VideoCapture(str(out / "flight.mp4"))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 4
    assert (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))) == (320, 180)
    cap.release()
    records = read_srt(out / "flight.srt")  # DJI bracket format, read back by the project's reader
    assert len(records) == 4 and [r.index for r in records] == [1, 2, 3, 4]
    assert all(r.rel_altitude_m == 50.0 and r.gimbal_pitch_deg == -90.0 and r.gimbal_yaw_deg == 0.0
               for r in records)
    assert records[0].latitude == pytest.approx(63.47) and records[0].longitude == pytest.approx(10.38)
    gt = read_mot(out / "gt.txt")
    assert gt.shape[1] == 7 and set(gt[:, 0].tolist()) <= {1, 2, 3, 4} and set(gt[:, 1].tolist()) <= {1, 2, 3, 4, 5}
    with open(out / "truth.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 * 5 and {"frame", "object_id", "lat", "lon", "visible", "x1"} <= set(rows[0])
    visible = sum(int(r["visible"]) for r in rows)
    assert visible == len(gt)  # one gt.txt line per visible object and frame
    meta = json.loads((out / "flight.json").read_text())
    assert meta["scenario"] == "hover" and meta["width"] == 320 and len(meta["objects"]) == 5
    assert meta["files"]["video"] == "flight.mp4"


@pytest.mark.parametrize("argv,message", [
    (["--pitch", "-20"], "--pitch: expected degrees in [-90, -45]"),
    (["--camera", "nope"], "--camera: expected one of"),
    (["--frames", "1"], "--frames: expected at least 2 frames"),
    (["--size", "10x10"], "expected at least 16x16 pixels"),
])
def test_synth_video_errors(tmp_path, capsys, argv, message):
    rc = main(["synth-video", "--scenario", "hover", "--out", str(tmp_path / "x"), "--no-progress", *argv])
    assert rc == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
