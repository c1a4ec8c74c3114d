"""maritime_sod.data.synthetic.flight_frames: flight frames as a COCO set (boxes, meta, decoded MP4 frames), the
training flight schedule, merging sets, and prepare_synthetic_data(flights=...)."""
import json

import cv2
import numpy as np
import pytest

from maritime_sod.data.synthetic import flight as flight_mod
from maritime_sod.data.synthetic import flight_frames as ff
from maritime_sod.data.synthetic.flight import plan_flight, write_flight

SIZE = (320, 180)


@pytest.fixture(scope="module")
def hover(tmp_path_factory):
    """A 5-frame hover (50 m, nadir) and the truth each frame was rendered with."""
    folder = tmp_path_factory.mktemp("flight") / "hover"
    seen = {}

    def keep(frame):
        seen[frame.pose.frame] = (frame.image.copy(), [(t.category_id, t.kind, t.box, t.area) for t in frame.truth],
                                  list(frame.truth))

    write_flight(plan_flight("hover", frames=5, seed=3, size=SIZE), folder, on_frame=keep)
    return folder, seen


def test_every_other_frame_with_its_boxes_and_meta(hover, tmp_path):
    folder, seen = hover
    coco = ff.flight_frames_coco(folder, tmp_path / "img", every=2)
    assert [im["frame"] for im in coco["images"]] == [1, 3, 5]
    assert [im["id"] for im in coco["images"]] == [1, 2, 3]
    im = coco["images"][1]
    assert im["file_name"] == "hover_00003.jpg" and (im["width"], im["height"]) == SIZE
    assert im["source"] == "dji_m210_1080p"
    # hover: 50 m, DJI pitch -90 -> SeaDronesSee's 90 (nadir)
    assert im["meta"]["height_above_takeoff(meter)"] == 50.0 and im["meta"]["gimbal_pitch(degrees)"] == 90.0
    expected = []
    for frame, image_id in ((1, 1), (3, 2), (5, 3)):
        for cat, kind, box, area in seen[frame][1]:
            if box is not None:  # visible objects only, x1 y1 x2 y2 -> x y w h
                expected.append((image_id, cat, kind, [box[0], box[1], box[2] - box[0], box[3] - box[1]],
                                 float(area)))
    got = [(a["image_id"], a["category_id"], a["kind"], a["bbox"], a["area"]) for a in coco["annotations"]]
    assert got == expected and len(got) > 0
    assert [a["id"] for a in coco["annotations"]] == list(range(1, 1 + len(got)))
    assert {c["name"] for c in coco["categories"]} >= {"swimmer", "boat", "buoy"}


def test_read_truth_gives_back_what_write_flight_wrote(hover, tmp_path):
    folder, seen = hover
    back = flight_mod.read_truth(folder / "truth.csv")
    assert sorted(back) == [1, 2, 3, 4, 5]
    for frame, (_, _, truths) in seen.items():
        got = back[frame]
        assert [(t.object_id, t.category_id, t.kind, t.box, t.area) for t in got] == \
            [(t.object_id, t.category_id, t.kind, t.box, t.area) for t in truths]
        # written with 8 decimals (lat/lon) and 3 (metres)
        for a, b in zip(got, truths):
            assert (a.lat, a.lon) == pytest.approx((b.lat, b.lon), abs=1e-8)
            assert (a.east_m, a.north_m) == pytest.approx((b.east_m, b.north_m), abs=1e-3)
    bad = tmp_path / "truth.csv"
    bad.write_text((folder / "truth.csv").read_text().splitlines()[0] + "\n1,0.0,2,1,swimmer\n")
    with pytest.raises(ValueError, match=r"truth.csv, line 2: not a flight truth row"):
        flight_mod.read_truth(bad)


def test_frames_are_the_decoded_video_not_the_raw_render(hover, tmp_path):
    folder, seen = hover
    coco = ff.flight_frames_coco(folder, tmp_path, every=1, prefix="p")
    assert [im["file_name"] for im in coco["images"]] == [f"p_{k:05d}.jpg" for k in range(1, 6)]
    jpg = cv2.cvtColor(cv2.imread(str(tmp_path / "p_00004.jpg")), cv2.COLOR_BGR2RGB).astype(np.float64)
    raw = seen[4][0].astype(np.float64)
    cap = cv2.VideoCapture(str(folder / "flight.mp4"))
    for _ in range(4):
        ok, bgr = cap.read()
    cap.release()
    mp4 = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float64)
    assert np.abs(jpg - mp4).mean() < np.abs(jpg - raw).mean()  # the MP4's frame, re-encoded at quality 95
    assert np.abs(jpg - raw).mean() < 10.0  # and still the same picture


def test_errors_name_the_argument_and_file(hover, tmp_path):
    folder, _ = hover
    with pytest.raises(ValueError, match="every: expected a positive int, got 0"):
        ff.flight_frames_coco(folder, tmp_path, every=0)
    with pytest.raises(FileNotFoundError, match="flight.srt' is missing"):
        broken = tmp_path / "broken"
        broken.mkdir()
        for name in ("flight.json", "flight.mp4", "truth.csv"):
            (broken / name).write_bytes((folder / name).read_bytes())
        ff.flight_frames_coco(broken, tmp_path / "img")
    short = tmp_path / "short"
    short.mkdir()
    for name in ("flight.json", "flight.mp4", "truth.csv"):
        (short / name).write_bytes((folder / name).read_bytes())
    text = (folder / "flight.srt").read_text().strip().split("\n\n")
    (short / "flight.srt").write_text("\n\n".join(text[:3]) + "\n")
    with pytest.raises(ValueError, match="flight.srt: 3 records for 5 video frames"):
        ff.flight_frames_coco(short, tmp_path / "img")
    bad = tmp_path / "bad"
    bad.mkdir()
    for name in ("flight.json", "flight.mp4", "flight.srt"):
        (bad / name).write_bytes((folder / name).read_bytes())
    lines = (folder / "truth.csv").read_text().splitlines()
    (bad / "truth.csv").write_text("\n".join(lines[:2] + ["1,0.0,x"]) + "\n")
    with pytest.raises(ValueError, match="truth.csv, line 3: not a flight truth row"):
        ff.flight_frames_coco(bad, tmp_path / "img")


def test_training_flight_schedule():
    fl = ff.training_flights(7, seed=14)
    assert [f.seed for f in fl] == [2400, 2401, 2402, 2403, 2404, 2405, 2406]  # 1000 + 100 * 14 + k
    assert [(f.scenario, f.camera) for f in fl[:5]] == list(ff.TRAINING_FLIGHT_SCHEDULE)
    assert (fl[5].scenario, fl[5].camera, fl[5].frames) == ("sweep", "dji_m210_1080p", 60)
    assert fl[1].frames == 30 and fl[4].frames == 20
    assert fl[2].name == "flight02_sweep_dji_m210_4k_s2402"
    assert ff.training_flights(0) == []
    assert min(f.seed for f in ff.training_flights(20, seed=0)) == 1000  # never a benchmark flight's seed 0-4
    with pytest.raises(ValueError, match="flights: expected a non-negative int, got -1"):
        ff.training_flights(-1)


def test_prepare_adds_flight_frames_to_the_training_split_only(tmp_path, monkeypatch):
    from maritime_sod.data.synthetic import generate_dataset
    from maritime_sod.data.synthetic.prepare import prepare_synthetic_data

    root = tmp_path / "synth"
    generate_dataset(root / "train_full", recipe="quick", seed=1, num_images=3)
    (root / "test").mkdir()
    (root / "test" / "annotations.json").write_text("{}")  # present: not generated here
    monkeypatch.setattr(ff, "training_flights",
                        lambda n, seed: [ff.TrainingFlight(0, "hover", "dji_m210_1080p", 1000 + 100 * seed, 3)][:n])
    small = plan_flight
    monkeypatch.setattr(flight_mod, "plan_flight", lambda *a, **k: small(*a, size=SIZE, **k))
    sets = prepare_synthetic_data(root, seed=1, val_fraction=0.34, flights=1, show_progress=False)
    assert sets["train"].parent.name == "tiles_train_flights1_every1"
    merged = json.loads((root / "splits" / "train_flights1_every1.json").read_text())
    plain = json.loads((root / "splits" / "train.json").read_text())
    names = [im["file_name"] for im in merged["images"]]
    assert names[:len(plain["images"])] == [im["file_name"] for im in plain["images"]]
    assert names[len(plain["images"]):] == [f"flight00_hover_dji_m210_1080p_s1100_{k:05d}.jpg" for k in (1, 2, 3)]
    assert all((root / "train_full" / "images" / n).is_file() for n in names)
    assert (root / "flights" / "flight00_hover_dji_m210_1080p_s1100" / "flight.mp4").is_file()
    tiles = json.loads(sets["train"].read_text())
    assert any(im["file_name"].startswith("flight00_") for im in tiles["images"])
    val = json.loads(sets["val"].read_text())
    assert not any(im["file_name"].startswith("flight") for im in val["images"])  # validation stays stills
    with pytest.raises(ValueError, match="flight_every: expected a positive int, got 0"):
        prepare_synthetic_data(root, flights=1, flight_every=0)


@pytest.fixture
def tiny_flights(monkeypatch):
    """training_flights -> one 3-frame hover of 320 x 180 px per data seed (fast)."""
    monkeypatch.setattr(ff, "training_flights",
                        lambda n, seed: [ff.TrainingFlight(0, "hover", "dji_m210_1080p", 1000 + 100 * seed, 3)][:n])
    small = plan_flight
    monkeypatch.setattr(flight_mod, "plan_flight", lambda *a, **k: small(*a, size=SIZE, **k))


def test_generate_dataset_adds_flight_frames_after_the_stills(tmp_path, tiny_flights):
    from maritime_sod.data.synthetic import generate_dataset

    plain = json.loads(generate_dataset(tmp_path / "plain", recipe="quick", seed=2, num_images=2).read_text())
    ann = generate_dataset(tmp_path / "both", recipe="quick", seed=2, num_images=2, flights=1, flight_every=2)
    both = json.loads(ann.read_text())
    names = [im["file_name"] for im in both["images"]]
    assert names == [im["file_name"] for im in plain["images"]] + [
        "flight00_hover_dji_m210_1080p_s1200_00001.jpg", "flight00_hover_dji_m210_1080p_s1200_00003.jpg"]
    assert [im["id"] for im in both["images"]] == [1, 2, 3, 4]
    assert both["annotations"][:len(plain["annotations"])] == plain["annotations"]  # the stills are unchanged
    frames = [a for a in both["annotations"] if a["image_id"] > 2]
    assert frames and all(a["id"] > len(plain["annotations"]) for a in frames)
    assert all((tmp_path / "both" / "images" / n).is_file() for n in names)
    assert (tmp_path / "both" / "flights" / "flight00_hover_dji_m210_1080p_s1200" / "flight.mp4").is_file()
    # num_images 0: the flight frames alone
    only = json.loads(generate_dataset(tmp_path / "only", seed=2, num_images=0, flights=1).read_text())
    assert [im["frame"] for im in only["images"]] == [1, 2, 3]


def test_generate_dataset_flight_errors(tmp_path):
    from maritime_sod.data.synthetic import generate_dataset

    with pytest.raises(ValueError, match=r"num_images: expected a positive int \(0 only with flights\), got 0"):
        generate_dataset(tmp_path, recipe="quick", num_images=0)
    with pytest.raises(ValueError, match="flights: expected a non-negative int, got -1"):
        generate_dataset(tmp_path, recipe="quick", num_images=1, flights=-1)
    with pytest.raises(ValueError, match="flight_every: expected a positive int, got 0"):
        generate_dataset(tmp_path, recipe="quick", num_images=1, flights=1, flight_every=0)


def test_synth_cli_flights(tmp_path, tiny_flights, capsys):
    from maritime_sod.cli import main

    assert main(["synth", "--out", str(tmp_path / "f"), "--seed", "4", "--num-images", "0", "--flights", "1",
                 "--no-progress"]) == 0
    assert "wrote 3 images" in capsys.readouterr().out
    data = json.loads((tmp_path / "f" / "annotations.json").read_text())
    assert [im["file_name"] for im in data["images"]][0] == "flight00_hover_dji_m210_1080p_s1400_00001.jpg"
    for argv, msg in ((["--flights", "-1"], "--flights: expected a non-negative int, got -1"),
                      (["--flights", "1", "--flight-every", "0"], "--flight-every: expected a positive int, got 0"),
                      (["--num-images", "0"], r"--num-images: expected a positive int \(0 only with --flights\), got 0")):
        assert main(["synth", "--out", str(tmp_path / "e"), "--no-progress", *argv]) == 2
        assert msg.replace("\\", "") in capsys.readouterr().err
