"""`torchrun --nproc-per-node 2 -m maritime_sod track` over several videos: the gathered folders and index equal
one process's (with a skipped video and colliding stems across the ranks); more ranks than videos; a failing rank
leaves no videos.json. The gather's checks run in one process. (CPU, gloo, tiny synthetic flights, the shipped
weights as the detect tests use them.)"""
import csv
import io
import json
import shutil

import cv2
import pytest

from maritime_sod.cli import main
from maritime_sod.commands.track import gather_track_shards
from maritime_sod.data.synthetic.flight import plan_flight, write_flight
from maritime_sod.outputs import OutputDir

from .conftest import torchrun

FRAMES = 4
# a fixed track threshold (the fallback's 0.4), so that the flights give tracks to compare whatever operating
# threshold the shipped checkpoint stores
OPTIONS = ["--camera", "dji_m210_1080p", "--policy", "none", "--device", "cpu", "--no-progress",
           "--track-threshold", "0.4"]
FILES = ("tracks.mp4", "tracks.csv", "frames.csv", "mot.txt", "tracks.geojson", "tracks.kml")


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    """Five 160 x 90 hover flights of 4 frames (seeds 1-5) and b0.mp4, which is not a video:

    v/a.mp4 + a.SRT, v/b.mp4 + b.srt, v/b0.mp4, v/c.mp4 (no SRT), v/d.mp4 + d.SRT, v/x/a.mp4 + x/a.SRT.
    Sorted: a, b, b0, c, d, x/a, so rank 0 gets a, b0, d and rank 1 gets b, c, x/a: the two stems "a"
    (folders a__mp4 and a__mp4__2) are tracked by different ranks."""
    root = tmp_path_factory.mktemp("flights")
    v = root / "v"
    (v / "x").mkdir(parents=True)
    for seed, (name, srt) in enumerate((("a", ".SRT"), ("b", ".srt"), ("c", None), ("d", ".SRT"),
                                        ("x/a", ".SRT")), 1):
        tmp = root / f"flight{seed}"
        write_flight(plan_flight("hover", frames=FRAMES, seed=seed, size=(160, 90)), tmp)
        shutil.copy(tmp / "flight.mp4", v / f"{name}.mp4")
        if srt:
            shutil.copy(tmp / "flight.srt", v / f"{name}{srt}")
    (v / "b0.mp4").write_bytes(b"not a video" * 20)
    return v


def _frames_without_times(path):
    """frames.csv without its stage times (wall clock)."""
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    return [{k: x for k, x in r.items() if not k.endswith("_ms")} for r in rows]


def _same_outputs(a, b, folder):
    """The files of one input in two runs: equal (tracks, ids, positions), frames.csv but for its times."""
    da, db = (a / folder if folder != "." else a), (b / folder if folder != "." else b)
    for name in ("tracks.csv", "mot.txt", "tracks.geojson", "tracks.kml"):
        assert (da / name).is_file() == (db / name).is_file(), (folder, name)
        if (da / name).is_file():
            assert (db / name).read_bytes() == (da / name).read_bytes(), (folder, name)
    assert _frames_without_times(db / "frames.csv") == _frames_without_times(da / "frames.csv")
    if (da / "tracks.mp4").is_file():
        caps = [cv2.VideoCapture(str(d / "tracks.mp4")) for d in (da, db)]
        assert [int(c.get(cv2.CAP_PROP_FRAME_COUNT)) for c in caps] == [FRAMES, FRAMES]
        for c in caps:
            c.release()


def _run_record(out):
    return json.loads((out / "run.json").read_text())


def test_two_ranks_give_the_single_process_result(videos, tmp_path):
    ins = sorted(videos.glob("*.mp4")) + [videos / "x" / "a.mp4"]
    single, sharded = tmp_path / "single", tmp_path / "sharded"
    assert main(["track", *map(str, ins), *OPTIONS, "--out", str(single)]) == 1  # b0 skipped
    proc = torchrun(["-m", "maritime_sod", "track", *ins, *OPTIONS, "--out", sharded], cwd=tmp_path)
    assert proc.returncode == 1, proc.stderr[-3000:]  # a skipped input: status 1, as one process
    i1 = json.loads((single / "videos.json").read_text())
    i2 = json.loads((sharded / "videos.json").read_text())
    assert i2 == i1  # inputs in order, folders, SRTs, status, mode, frames, tracks, files
    assert [(e["folder"], e["status"]) for e in i1] == [
        ("a__mp4", "done"), ("b", "done"), ("b0", "skipped"), ("c", "done"), ("d", "done"), ("a__mp4__2", "done")]
    assert [e["srt"] is not None for e in i1] == [True, True, False, False, True, True]
    assert [e["mode"] for e in i1 if e["status"] == "done"] == ["ground", "ground", "pixel", "ground", "ground"]
    assert sum(e.get("tracks", 0) for e in i1) >= 3  # something to compare
    for e in i1:
        if e["status"] == "done":
            _same_outputs(single, sharded, e["folder"])
    r1, r2 = _run_record(single), _run_record(sharded)
    for key in ("status", "inputs", "done", "skipped", "tracks", "modes", "index"):
        assert r2[key] == r1[key], key
    assert r2["status"] == "complete_with_skips" and r2["skipped"][0]["file"] == str(videos / "b0.mp4")
    assert r2["world_size"] == 2 and [r["inputs"] for r in r2["ranks"]] == [3, 3]
    assert sorted(p.name for p in sharded.iterdir()) == sorted(p.name for p in single.iterdir())  # no .shards
    assert "5 of 6 input(s) tracked" in proc.stdout and "(2 ranks)" in proc.stdout


def test_more_ranks_than_videos(videos, tmp_path):
    """One video with an explicit --srt: rank 1 has none; the one-input layout (files straight in OUT)."""
    args = [videos / "a.mp4", "--srt", videos / "a.SRT", *OPTIONS, "--no-video"]
    single, sharded = tmp_path / "single", tmp_path / "sharded"
    assert main(["track", *map(str, args), "--out", str(single)]) == 0
    proc = torchrun(["-m", "maritime_sod", "track", *args, "--out", sharded], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    index = json.loads((sharded / "videos.json").read_text())
    assert index == json.loads((single / "videos.json").read_text())
    assert [(e["folder"], e["mode"], e["srt"]) for e in index] == [(".", "ground", str(videos / "a.SRT"))]
    _same_outputs(single, sharded, ".")
    record = _run_record(sharded)
    assert record["status"] == "complete" and [r["inputs"] for r in record["ranks"]] == [1, 0]
    assert sorted(p.name for p in sharded.iterdir()) == ["frames.csv", "mot.txt", "run.json", "tracks.csv",
                                                         "tracks.geojson", "tracks.kml", "videos.json"]


def test_a_failing_rank_fails_the_run_and_leaves_no_index(videos, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "videos.json").write_text("[]")  # a previous run's index must not survive a failed run
    # sorted a, b0: rank 1 gets b0, which --strict makes an error
    proc = torchrun(["-m", "maritime_sod", "track", videos / "a.mp4", videos / "b0.mp4", *OPTIONS, "--strict",
                     "--no-video", "--out", out], cwd=tmp_path)
    assert proc.returncode != 0
    assert not (out / "videos.json").exists() and not (out / "a").exists()
    record = _run_record(out)
    assert record["status"] == "failed" and record["error"].startswith("rank 1: ") and "b0.mp4" in record["error"]
    assert "rank 1 of 2 failed" in proc.stderr and "no videos.json was written" in proc.stderr
    assert (out / ".shards" / "rank-00000" / "a" / "tracks.csv").is_file()  # rank 0's part, kept for inspection


# ------------------------------------------------------------------------------------- the gather, one process
def _shard(d, entries):
    d.mkdir(parents=True)
    (d / "videos.json").write_text(json.dumps(entries))
    (d / "run.json").write_text(json.dumps({"status": "complete", "started": "2024-01-01T00:00:00"}))


def _done(path, folder, outputs=()):
    return {"input": str(path), "srt": None, "folder": folder, "status": "done", "mode": "pixel", "frames": 1,
            "tracks": 0, "outputs": [f"{folder}/{n}" for n in outputs]}


def test_gather_moves_files_orders_the_index_and_removes_stale_maps(tmp_path):
    a, b = tmp_path / "a.mp4", tmp_path / "b.mp4"
    out = tmp_path / "out"
    (out / "a").mkdir(parents=True)
    (out / "a" / "tracks.geojson").write_text("old")  # a previous ground-mode run of a.mp4
    d0, d1 = out / ".shards" / "r0", out / ".shards" / "r1"
    _shard(d1, [_done(a, "a", ["tracks.csv"])])  # the ranks in any order: the index follows the inputs
    (d1 / "a").mkdir()
    (d1 / "a" / "tracks.csv").write_text("new a")
    _shard(d0, [{"input": str(b), "srt": None, "folder": "b", "status": "skipped", "error": "bad"}])
    with OutputDir(out) as o:
        record = gather_track_shards(o, [a, b], [d0, d1])
    index = json.loads((out / "videos.json").read_text())
    assert [(e["input"], e["status"]) for e in index] == [(str(a), "done"), (str(b), "skipped")]
    assert (out / "a" / "tracks.csv").read_text() == "new a" and not (out / "a" / "tracks.geojson").exists()
    assert (record["status"], record["done"], record["skipped"]) == ("complete_with_skips", 1,
                                                                    [{"file": str(b), "error": "bad"}])


@pytest.mark.parametrize("case, message", [
    ("unknown", "shards list inputs that are not inputs of this run"),
    ("missing", "the shards do not list every input once"),
    ("twice", "the shards do not list every input once"),
    ("file", "listed in"),
])
def test_gather_refuses_inconsistent_shards(tmp_path, case, message):
    a, b = tmp_path / "a.mp4", tmp_path / "b.mp4"
    out = tmp_path / "out"
    d0, d1 = out / ".shards" / "r0", out / ".shards" / "r1"
    first = {"unknown": [_done(tmp_path / "z.mp4", "z")], "missing": [_done(a, "a")],
             "twice": [_done(a, "a"), _done(b, "b")], "file": [_done(a, "a", ["tracks.csv"])]}[case]
    _shard(d0, first)
    _shard(d1, [] if case == "missing" else [_done(b, "b")])
    with OutputDir(out) as o, pytest.raises(ValueError, match=message):
        gather_track_shards(o, [a, b], [d0, d1])
    assert not (out / "videos.json").exists()
