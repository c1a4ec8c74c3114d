"""maritime-sod track on a tiny synthetic flight with a stand-in detector: every output file exists and parses;
no telemetry, a short SRT, an unreadable video and a camera of another aspect ratio give clear messages."""
import csv
import dataclasses
import json
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest
import torch

from maritime_sod import video
from maritime_sod.cli import main
from maritime_sod.data.synthetic.flight import plan_flight, write_flight
from maritime_sod.eval.mot import read_mot
from maritime_sod.telemetry import read_srt, write_srt

FRAMES = 6


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight")
    write_flight(plan_flight("hover", frames=FRAMES, seed=1, size=(320, 180)), out)
    return out


class FixedDetector:
    """Stand-in detector: the same box every frame (a hovering drone over an object that does not move)."""

    def __init__(self):
        self.altitudes = []

    def __call__(self, images, altitudes=None, metas=None):
        self.altitudes.append(altitudes[0])
        return [{"boxes": torch.tensor([[150.0, 80.0, 160.0, 90.0]]), "scores": torch.tensor([0.9]),
                 "labels": torch.tensor([1])}]


@pytest.fixture()
def stand_in(monkeypatch):
    det = FixedDetector()
    monkeypatch.setattr(video, "build_video_detector", lambda *a, **k: (det, 0.5))
    return det


def run(args, capsys):
    rc = main(["track", *map(str, args), "--no-progress"])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_track_writes_every_output(flight, stand_in, tmp_path, capsys):
    out = tmp_path / "out"
    rc, stdout, err = run([flight / "flight.mp4", "--srt", flight / "flight.srt", "--camera", "dji_m210_1080p",
                           "--out", out], capsys)
    assert rc == 0, err
    assert "note: the frames are 320x180" in err  # resized frames of the 1920x1080 preset
    assert f"{FRAMES} frame(s), 1 track(s) (ground tracking)" in stdout
    assert stand_in.altitudes == [50.0] * FRAMES  # the SRT's altitude reaches the detector every frame
    # GeoJSON: a LineString and the last Point, [lon, lat] near the home point (63.47 N, 10.38 E)
    gj = json.loads((out / "tracks.geojson").read_text())
    assert gj["type"] == "FeatureCollection"
    assert [f["geometry"]["type"] for f in gj["features"]] == ["LineString", "Point"]
    lon, lat = gj["features"][1]["geometry"]["coordinates"]
    assert abs(lon - 10.38) < 1e-3 and abs(lat - 63.47) < 1e-3
    # the table of tracks on the terminal: the swimmer and where it was last, as the GeoJSON has it
    table = stdout.split("track(s) (ground tracking)", 1)[1].split("\n")[1:3]
    assert table[0].split()[:2] == ["track", "class"]
    assert table[1].split()[:2] == ["1", "swimmer"] and table[1].endswith(f"{lat:.6f} N, {lon:.6f} E")
    props = gj["features"][0]["properties"]
    assert props["track_id"] == 1 and props["class"] == "swimmer" and props["best_score"] == 0.9
    assert props["first_frame"] == 2 and props["last_frame"] == FRAMES and props["first_seen"].startswith("2023-06-01")
    # KML: well-formed, two placemarks
    root = ET.parse(out / "tracks.kml").getroot()
    assert root.tag == "{http://www.opengis.net/kml/2.2}kml"
    assert len(root.findall(".//{http://www.opengis.net/kml/2.2}Placemark")) == 2
    # CSV: the documented columns, one row per tracked frame
    with open(out / "tracks.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(video.TRACK_COLUMNS) and len(rows) == FRAMES - 1
    assert {r["track"] for r in rows} == {"1"} and all(r["lat"] and r["flag"] == "ok" for r in rows)
    with open(out / "frames.csv", newline="") as fh:
        frames = list(csv.DictReader(fh))
    assert [int(f["frame"]) for f in frames] == list(range(1, FRAMES + 1)) and frames[0]["altitude_m"] == "50.000"
    mot = read_mot(out / "mot.txt")
    assert mot.shape == (FRAMES - 1, 7) and np.allclose(mot[0, 2:6], [150, 80, 160, 90])
    cap = cv2.VideoCapture(str(out / "tracks.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == FRAMES
    cap.release()
    assert not list(out.glob(".*.tmp*"))  # no temporary file left
    # one input: its files straight in OUT, and an index of one entry naming them
    index = json.loads((out / "videos.json").read_text())
    assert [(e["folder"], e["status"], e["mode"], e["tracks"]) for e in index] == [(".", "done", "ground", 1)]
    assert index[0]["outputs"] == ["tracks.mp4", "tracks.csv", "frames.csv", "mot.txt", "tracks.geojson", "tracks.kml"]
    assert json.loads((out / "run.json").read_text())["status"] == "complete"


def test_track_without_telemetry_says_why_no_map(flight, stand_in, tmp_path, capsys):
    out = tmp_path / "out"
    alone = tmp_path / "alone" / "flight.mp4"  # the video without the SRT beside it
    alone.parent.mkdir()
    alone.write_bytes((flight / "flight.mp4").read_bytes())
    rc, stdout, err = run([alone, "--out", out, "--no-video"], capsys)
    assert rc == 0 and "(pixel tracking)" in stdout
    assert "no tracks.geojson / tracks.kml written: no telemetry (no SRT)" in err
    assert not (out / "tracks.geojson").exists() and not (out / "tracks.kml").exists()
    assert not (out / "tracks.mp4").exists() and (out / "mot.txt").exists()
    assert stand_in.altitudes == [None] * FRAMES


def test_track_flags_frames_beyond_a_short_srt(flight, stand_in, tmp_path, capsys):
    short = tmp_path / "short.srt"
    # three 40 ms records at 0.0, 0.1 and 0.2 s: telemetry_at clamps one record interval past the last end
    # (0.24 + 0.04 s), so of the 0.1 s frames 1-6 (0.0-0.5 s) frames 4-6 have no telemetry
    recs = [dataclasses.replace(r, end_s=r.start_s + 0.04) for r in read_srt(flight / "flight.srt")[:3]]
    write_srt(recs, short)
    out = tmp_path / "out"
    rc, _, err = run([flight / "flight.mp4", "--srt", short, "--camera", "dji_m210_1080p", "--out", out,
                      "--no-video"], capsys)
    assert rc == 0
    assert "ends at 0.24 s, before the video's frames 4-6: 3 frame(s) without telemetry, flagged beyond_srt" in err
    with open(out / "tracks.csv", newline="") as fh:
        late = [r for r in csv.DictReader(fh) if int(r["frame"]) >= 4]
    assert [(r["frame"], r["track"], r["flag"], r["lat"]) for r in late] == [
        (str(k), "0", "beyond_srt", "") for k in (4, 5, 6)]


def test_one_video_without_srt_option_uses_the_srt_beside_it(flight, stand_in, tmp_path, capsys):
    out = tmp_path / "out"
    rc, stdout, err = run([flight / "flight.mp4", "--camera", "dji_m210_1080p", "--out", out, "--no-video"], capsys)
    assert rc == 0 and "(pixel tracking)" not in stdout
    assert f"telemetry: {flight / 'flight.srt'} (the SRT beside the video" in err
    (entry,) = json.loads((out / "videos.json").read_text())
    assert (entry["srt"], entry["mode"]) == (str(flight / "flight.srt"), "ground")
    assert (out / "tracks.geojson").exists()
    assert all(a is not None for a in stand_in.altitudes)


def test_the_index_records_the_track_threshold_used(flight, stand_in, tmp_path, capsys):
    # the stand-in build_video_detector gives 0.5 (a rescorer's track threshold in the real one); the option wins
    for k, (extra, expected) in enumerate([((), 0.5), (("--track-threshold", "0.6"), 0.6)]):
        out = tmp_path / str(k)
        rc, _, err = run([flight / "flight.mp4", "--camera", "dji_m210_1080p", "--out", out, "--no-video", *extra],
                         capsys)
        assert rc == 0, err
        (entry,) = json.loads((out / "videos.json").read_text())
        assert entry["track_threshold"] == expected


def test_track_errors(flight, stand_in, tmp_path, capsys):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00\x01garbage" * 50)
    rc, _, err = run([bad, "--out", tmp_path / "o1"], capsys)
    assert rc == 2 and "cannot open it as a video" in err and len(err.strip().splitlines()) == 1
    rc, _, err = run([flight / "flight.mp4", "--camera", "trinity_multispectral", "--out", tmp_path / "o2"], capsys)
    assert rc == 2 and "--camera trinity_multispectral: the frames are 320x180" in err
    rc, _, err = run([flight / "flight.mp4", "--srt", tmp_path / "none.srt", "--out", tmp_path / "o3"], capsys)
    assert rc == 2 and "--srt: no such file" in err
    empty = tmp_path / "empty.srt"
    empty.write_text("")
    rc, _, err = run([flight / "flight.mp4", "--srt", empty, "--out", tmp_path / "o4"], capsys)
    assert rc == 2 and "empty.srt:1: empty file" in err


# ------------------------------------------------------------------------------------------- several inputs
@pytest.fixture(scope="module")
def videos(flight, tmp_path_factory):
    """v/a.mp4 with v/a.SRT beside it, v/b.mp4 without telemetry, v/x/a.mp4 (a second stem "a", no SRT) and
    v/b0.mp4, which is not a video. Sorted: a, b, b0, x/a."""
    root = tmp_path_factory.mktemp("videos")
    (root / "x").mkdir()
    data = (flight / "flight.mp4").read_bytes()
    for name in ("a.mp4", "b.mp4", "x/a.mp4"):
        (root / name).write_bytes(data)
    (root / "a.SRT").write_bytes((flight / "flight.srt").read_bytes())
    (root / "b0.mp4").write_bytes(b"not a video" * 20)
    return root


def test_track_several_videos_get_a_folder_each_and_an_index(videos, stand_in, tmp_path, capsys):
    out = tmp_path / "out"
    ins = [videos / "x" / "a.mp4", videos / "b.mp4", videos / "a.mp4"]  # any order: tracked sorted
    rc, stdout, err = run([*ins, "--camera", "dji_m210_1080p", "--out", out], capsys)
    assert rc == 0, err
    # the colliding stems: a__mp4 for v/a.mp4, a__mp4__2 for v/x/a.mp4 (sorted paths); b keeps its stem
    assert sorted(p.name for p in out.iterdir()) == ["a__mp4", "a__mp4__2", "b", "run.json", "videos.json"]
    index = json.loads((out / "videos.json").read_text())
    assert [(e["input"], e["folder"], e["srt"], e["mode"], e["status"]) for e in index] == [
        (str(videos / "a.mp4"), "a__mp4", str(videos / "a.SRT"), "ground", "done"),  # the SRT beside it
        (str(videos / "b.mp4"), "b", None, "pixel", "done"),
        (str(videos / "x" / "a.mp4"), "a__mp4__2", None, "pixel", "done")]
    assert index[0]["outputs"] == [f"a__mp4/{n}" for n in ("tracks.mp4", "tracks.csv", "frames.csv", "mot.txt",
                                                            "tracks.geojson", "tracks.kml")]
    assert index[1]["outputs"] == [f"b/{n}" for n in ("tracks.mp4", "tracks.csv", "frames.csv", "mot.txt")]
    assert all((out / rel).is_file() for e in index for rel in e["outputs"])
    assert not (out / "b" / "tracks.geojson").exists()
    # each video has its own tracker: the one object is track 1 in every video, over frames 2-6
    for e in index:
        assert e["tracks"] == 1 and e["frames"] == FRAMES
        mot = read_mot(out / e["folder"] / "mot.txt")
        assert set(mot[:, 1]) == {1} and mot[:, 0].tolist() == list(range(2, FRAMES + 1))
    record = json.loads((out / "run.json").read_text())
    assert (record["status"], record["inputs"], record["done"], record["tracks"]) == ("complete", 3, 3, 3)
    assert record["modes"] == {"ground": 1, "pixel": 2}
    assert stand_in.altitudes == [50.0] * FRAMES + [None] * (2 * FRAMES)  # the SRT reaches a.mp4 only
    assert f"{videos / 'a.mp4'}: {FRAMES} frame(s), 1 track(s) (ground tracking) -> {out / 'a__mp4'}" in stdout
    assert f"3 of 3 input(s) tracked, 3 track(s) -> {out / 'videos.json'}" in stdout
    assert f"{videos / 'b.mp4'}: no tracks.geojson / tracks.kml written: no telemetry (no SRT)" in err


def test_track_several_skips_a_broken_video_and_strict_stops(videos, stand_in, tmp_path, capsys):
    out = tmp_path / "out"
    ins = [videos / "a.mp4", videos / "b0.mp4", videos / "b.mp4", "--no-video"]
    rc, stdout, err = run([*ins, "--out", out], capsys)
    assert rc == 1  # finished, one input skipped
    assert f"maritime-sod track: skipped {videos / 'b0.mp4'}: " in err and "cannot open it as a video" in err
    index = json.loads((out / "videos.json").read_text())
    assert [(e["folder"], e["status"]) for e in index] == [("a", "done"), ("b", "done"), ("b0", "skipped")]
    assert "cannot open it as a video" in index[2]["error"] and not (out / "b0").exists()
    record = json.loads((out / "run.json").read_text())
    assert record["status"] == "complete_with_skips" and record["skipped"][0]["file"] == str(videos / "b0.mp4")
    assert "2 of 3 input(s) tracked" in stdout
    # --strict: the run stops at b0 (status 2); the previous index is gone, run.json says why
    rc, _, err = run([*ins, "--strict", "--out", out], capsys)
    assert rc == 2 and "--strict: stopped at the first bad input" in err
    assert not (out / "videos.json").exists()
    record = json.loads((out / "run.json").read_text())
    assert record["status"] == "failed" and "b0.mp4" in record["error"]


def test_track_several_refuses_bad_inputs_before_any_work(videos, stand_in, tmp_path, capsys):
    out = tmp_path / "out"
    a, b = videos / "a.mp4", videos / "b.mp4"
    rc, _, err = run([a, b, "--srt", videos / "a.SRT", "--out", out], capsys)
    assert rc == 2 and "--srt: names the telemetry of one video, got 2 inputs" in err
    rc, _, err = run([a, b, videos / "x" / ".." / "a.mp4", "--out", out], capsys)
    assert rc == 2 and "is given twice" in err
    own = tmp_path / "videos.json.mp4"  # its folder would be OUT/videos.json, the index
    own.write_bytes(b"")
    rc, _, err = run([a, own, "--out", out], capsys)
    assert rc == 2 and "its output folder would be OUT/videos.json" in err
    assert not out.exists() and stand_in.altitudes == []


def test_track_several_finds_one_srt_beside_each(tmp_path):
    from maritime_sod.commands.track import srt_beside

    (tmp_path / "DJI_0001.MP4").write_bytes(b"")
    (tmp_path / "DJI_0002.MP4").write_bytes(b"")
    (tmp_path / "DJI_0001.SRT").write_text("x")
    (tmp_path / "DJI_0001.MP4.srt").write_text("x")  # another video's name: not DJI_0001's
    (tmp_path / "frames").mkdir()
    (tmp_path / "frames.srt").write_text("x")
    assert srt_beside(tmp_path / "DJI_0001.MP4") == tmp_path / "DJI_0001.SRT"
    assert srt_beside(tmp_path / "DJI_0002.MP4") is None
    assert srt_beside(tmp_path / "frames") == tmp_path / "frames.srt"  # a folder of frames: its full name
    (tmp_path / "DJI_0001.srt").write_text("y")
    if not (tmp_path / "DJI_0001.SRT").samefile(tmp_path / "DJI_0001.srt"):  # a case-sensitive file system
        with pytest.raises(ValueError, match="2 SRT files beside it"):
            srt_beside(tmp_path / "DJI_0001.MP4")


@pytest.mark.parametrize("key, runs", [
    ("verifier", [((), "default"), (("--no-verify",), None)]),
    ("max_tile_side", [((), None), (("--max-tile-side", "1000"), 1000)]),
    ("max_stretch", [((), None), (("--max-stretch", "0.25"), 0.25)]),
])
def test_track_passes_its_detector_options_on(key, runs, flight, monkeypatch, tmp_path, capsys):
    seen = []

    def build(*args, **kwargs):
        seen.append(kwargs.get(key, "not given"))
        return FixedDetector(), 0.5

    monkeypatch.setattr(video, "build_video_detector", build)
    for k, (extra, _) in enumerate(runs):
        rc, _, err = run([flight / "flight.mp4", "--srt", flight / "flight.srt", "--camera", "dji_m210_1080p",
                          "--out", tmp_path / str(k), *extra], capsys)
        assert rc == 0, err
    assert seen == [expected for _, expected in runs]


def test_track_checks_max_tile_side_before_any_work(flight, stand_in, tmp_path, capsys):
    rc, _, err = run([flight / "flight.mp4", "--out", tmp_path / "bad", "--max-tile-side", "600"], capsys)
    assert rc == 2 and "--max-tile-side: expected a side >= the tile size 640, got 600" in err
    rc, _, err = run([flight / "flight.mp4", "--out", tmp_path / "bad", "--max-stretch", "-0.1"], capsys)
    assert rc == 2 and "--max-stretch: expected a share >= 0 (e.g. 0.25), got -0.1" in err
    rc, _, err = run([flight / "flight.mp4", "--out", tmp_path / "bad", "--max-stretch", "0.25", "--max-tile-side",
                      "1920"], capsys)
    assert rc == 2 and "--max-tile-side: cannot be combined with --max-stretch 0.25 (two ways of fitting tiles" in err
    assert not (tmp_path / "bad").exists()


def test_track_accepts_every_registered_scale_policy_and_passes_it_on(flight, monkeypatch, tmp_path, capsys):
    seen = []

    def build(*args, **kwargs):
        seen.append(kwargs.get("policy"))
        return FixedDetector(), 0.5

    monkeypatch.setattr(video, "build_video_detector", build)
    rc, _, err = run([flight / "flight.mp4", "--srt", flight / "flight.srt", "--camera", "dji_m210_1080p",
                      "--policy", "longest_side", "--out", tmp_path / "ls"], capsys)
    assert rc == 0, err
    assert seen == ["longest_side"]
    rc, _, err = run([flight / "flight.mp4", "--policy", "dss_v3", "--out", tmp_path / "bad"], capsys)
    assert rc == 2 and not (tmp_path / "bad").exists()
    assert "--policy" in err and "'dss_v3'" in err and "dss_v2" in err and "longest_side" in err


def test_track_never_writes_over_its_input_and_names_no_flag_it_lacks(flight, stand_in, tmp_path, capsys):
    folder = tmp_path / "v"
    folder.mkdir()
    video_path = folder / "tracks.mp4"  # the name of track's own annotated video
    video_path.write_bytes((flight / "flight.mp4").read_bytes())
    before = video_path.read_bytes()
    rc, _, err = run([video_path, "--camera", "dji_m210_1080p", "--out", folder], capsys)
    assert rc == 2 and "refusing to overwrite the input file" in err and "tracks.mp4" in err
    assert "--overwrite" not in err and err.rstrip().endswith("(choose another folder)")
    assert video_path.read_bytes() == before
