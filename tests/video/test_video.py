"""maritime_sod.video: frames, telemetry -> pose, georeferencing and tracking with a stand-in detector, outputs."""
import json
import math
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest
import torch

from maritime_sod.geo import enu_to_latlon, latlon_to_enu
from maritime_sod.telemetry import TelemetryRecord
from maritime_sod.tiling.camera import get_camera
from maritime_sod.tracking import Tracker
from maritime_sod.video import (FLAGS, TRACK_COLUMNS, FrameSource, VideoTracker, anchor_points, frame_pose,
                                mot_rows, resolve_video_camera, track_video, tracks_csv, tracks_geojson, tracks_kml,
                                tracks_table)

LAT0, LON0 = 63.47, 10.38
CAM = get_camera("dji_m210_1080p")  # 1920x1080, hfov 57.12 deg


class ScriptedDetector:
    """Stand-in detector: returns `script[k]` (a list of (box, score, label)) on its k-th call; records what the
    video pipeline passes (altitudes, metas)."""

    def __init__(self, script):
        self.script = list(script)
        self.calls = []

    def __call__(self, images, altitudes=None, metas=None):
        self.calls.append({"shape": tuple(images[0].shape), "altitudes": altitudes, "metas": metas})
        dets = self.script[len(self.calls) - 1] if len(self.calls) <= len(self.script) else []
        boxes = torch.tensor([d[0] for d in dets], dtype=torch.float32).reshape(-1, 4)
        return [{"boxes": boxes, "scores": torch.tensor([d[1] for d in dets], dtype=torch.float32),
                 "labels": torch.tensor([d[2] for d in dets], dtype=torch.int64)}]


def record(index, east=0.0, north=0.0, altitude=100.0, yaw=0.0, pitch=-90.0, **kw):
    lat, lon = enu_to_latlon(east, north, LAT0, LON0)
    fields = dict(latitude=lat, longitude=lon, rel_altitude_m=altitude, gimbal_pitch_deg=pitch, gimbal_yaw_deg=yaw)
    fields.update(kw)
    return TelemetryRecord(index=index, start_s=(index - 1) * 0.1, end_s=index * 0.1, **fields)


def box_at(u, v, half=5.0):
    return [u - half, v - half, u + half, v + half]


def image(w=1920, h=1080):
    return torch.zeros(3, h, w, dtype=torch.uint8)


# ---------------------------------------------------------------------------------------------------- pose


def test_frame_pose_full_and_missing_fields():
    pose, missing = frame_pose(record(1, altitude=50.0, yaw=30.0, pitch=-60.0))
    assert missing == [] and pose.altitude_m == 50.0 and pose.yaw_deg == 30.0 and pose.pitch_deg == -60.0
    # yaw falls back to the aircraft heading; altitude offset added
    r = TelemetryRecord(1, 0.0, 0.1, latitude=LAT0, longitude=LON0, rel_altitude_m=20.0, gimbal_pitch_deg=-90.0,
                        heading_deg=45.0)
    pose, _ = frame_pose(r, altitude_offset_m=5.0)
    assert pose.yaw_deg == 45.0 and pose.altitude_m == 25.0 and pose.roll_deg == 0.0
    r = TelemetryRecord(1, 0.0, 0.1, latitude=LAT0, longitude=LON0, rel_altitude_m=20.0)
    assert frame_pose(r) == (None, ["gimbal pitch", "yaw"])
    r = TelemetryRecord(1, 0.0, 0.1, rel_altitude_m=-3.0, gimbal_pitch_deg=-90.0, gimbal_yaw_deg=0.0)
    pose, missing = frame_pose(r)
    assert pose is None and missing[0] == "latitude/longitude" and "positive altitude" in missing[1]
    assert frame_pose(None) == (None, ["telemetry"])


def test_anchor_points_center_and_bottom():
    u, v = anchor_points(np.array([[10.0, 20.0, 30.0, 60.0]]))
    assert (u[0], v[0]) == (20.0, 40.0)
    u, v = anchor_points(np.array([[10.0, 20.0, 30.0, 60.0]]), "bottom")
    assert (u[0], v[0]) == (20.0, 60.0)
    assert anchor_points(np.zeros((0, 4)))[0].shape == (0,)
    with pytest.raises(ValueError, match="anchor: expected one of"):
        anchor_points(np.zeros((0, 4)), "top")


def test_resolve_video_camera_same_aspect_note_and_other_aspect_error():
    cam, note = resolve_video_camera("dji_m210_1080p", 1920, 1080)
    assert cam.width == 1920 and note is None
    cam, note = resolve_video_camera("dji_m210_1080p", 320, 180, option="--camera")
    assert (cam.width, cam.height, cam.hfov_deg) == (320, 180, CAM.hfov_deg) and "320x180" in note
    with pytest.raises(ValueError, match=r"--camera dji_m210_1080p: the frames are 1000x1000 \(aspect 1.000\)"):
        resolve_video_camera("dji_m210_1080p", 1000, 1000, option="--camera")
    assert resolve_video_camera(None, 1234, 567) == (None, None)


# ---------------------------------------------------------------------------------------------------- tracker


def test_georeferenced_positions_match_hand_derived_nadir_geometry():
    # nadir at 100 m, yaw 0: the image centre is below the camera; u = 1915 (5 px from the right edge) is
    # 100 tan(28.56 deg) * (1915 - 960) / 960 metres east of it; min_hits=1: the first frame's track position is
    # the measurement itself
    det = ScriptedDetector([[(box_at(960, 540), 0.9, 1), (box_at(1920 - 5, 540), 0.9, 2)]])
    vt = VideoTracker(det, camera=CAM, tracker=Tracker(min_hits=1, space="ground"))
    res = vt.step(1, image(), record(1))
    assert det.calls[0]["altitudes"] == [100.0]
    assert det.calls[0]["metas"] == [{"altitude_m": 100.0, "gimbal_pitch": -90.0, "camera": "dji_m210_1080p"}]
    rows = sorted(res.rows, key=lambda r: r.label)
    east = 100.0 * math.tan(math.radians(CAM.hfov_deg / 2)) * (1915 - 960) / 960
    assert rows[0].east_m == pytest.approx(0.0, abs=1e-6) and rows[0].north_m == pytest.approx(0.0, abs=1e-6)
    assert rows[1].east_m == pytest.approx(east, abs=1e-6) and rows[1].north_m == pytest.approx(0.0, abs=1e-6)
    assert rows[0].lat == pytest.approx(LAT0, abs=1e-9) and rows[0].lon == pytest.approx(LON0, abs=1e-9)
    assert res.info.flag == "ok" and res.info.georef_ms >= 0 and vt.origin == pytest.approx((LAT0, LON0))


def test_ground_tracking_removes_the_drones_motion():
    # the drone flies east 10 m a frame over an object fixed 20 m east of the start: the object jumps
    # 10 m / GSD = 176 px a frame in the image but stays put on the sea
    gsd = 2 * 100.0 * math.tan(math.radians(CAM.hfov_deg / 2)) / 1920
    script = [[(box_at(960 + (20.0 - 10.0 * k) / gsd, 540), 0.9, 1)] for k in range(5)]
    det = ScriptedDetector(script)
    vt = VideoTracker(det, camera=CAM, tracker=Tracker(space="ground"))
    tracked = [r for k in range(5) for r in vt.step(k + 1, image(), record(k + 1, east=10.0 * k)).rows]
    assert {r.track_id for r in tracked} == {1}  # confirmed on frame 2 (min_hits 2), one id to the end
    assert [r.frame for r in tracked] == [2, 3, 4, 5]
    assert all(r.east_m == pytest.approx(20.0, abs=0.01) for r in tracked)
    # in pixels the same detections break into several tracks (a 176 px jump is far outside the pixel gate)
    det = ScriptedDetector(script)
    vt = VideoTracker(det, camera=CAM, georeference=False, tracker=Tracker(min_hits=1, space="pixel"))
    ids = [r.track_id for k in range(5) for r in vt.step(k + 1, image(), record(k + 1, east=10.0 * k)).rows]
    assert len(set(ids)) == 5 and all(r.lat is None for r in vt.step(6, image(), None).rows)


def test_frame_without_pose_is_not_tracked_and_tracks_coast():
    det = ScriptedDetector([[(box_at(900, 500), 0.9, 1)]] * 4)
    vt = VideoTracker(det, camera=CAM, tracker=Tracker(min_hits=1, space="ground"))
    vt.step(1, image(), record(1))
    res = vt.step(2, image(), None, flag="beyond_srt")
    assert [(r.track_id, r.lat, r.flag) for r in res.rows] == [(0, None, "beyond_srt")]
    assert det.calls[1]["altitudes"] == [None]
    res = vt.step(3, image(), record(3))
    assert [r.track_id for r in res.rows] == [1]  # the same track after the gap
    summary = vt.summaries()
    assert [(t.track_id, t.first_frame, t.last_frame, t.hits) for t in summary] == [(1, 1, 3, 2)]


def test_videotracker_argument_errors():
    with pytest.raises(ValueError, match="camera: expected a Camera to georeference"):
        VideoTracker(ScriptedDetector([]), camera=None)
    with pytest.raises(ValueError, match="detector: expected a callable"):
        VideoTracker(None, camera=CAM)
    with pytest.raises(ValueError, match="flag: expected one of"):
        VideoTracker(ScriptedDetector([[]]), camera=CAM).step(1, image(), None, flag="late")
    assert "ok" in FLAGS and "beyond_srt" in FLAGS


# ---------------------------------------------------------------------------------------------------- frames


@pytest.fixture()
def frame_dir(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(6):
        img = np.full((180, 320, 3), 40 + i, np.uint8)
        cv2.imwrite(str(folder / f"f{i:03d}.png"), img)
    return folder


def test_frame_source_folder_every_and_errors(frame_dir, tmp_path):
    src = FrameSource(frame_dir, every=2, fps=10.0)
    frames = list(src)
    assert (src.kind, src.width, src.height, len(src)) == ("folder", 320, 180, 3)
    assert [(f.number, f.time_s) for f in frames] == [(1, 0.0), (3, 0.2), (5, 0.4)]
    assert frames[1].image.dtype == torch.uint8 and int(frames[1].image[0, 0, 0]) == 42
    with pytest.raises(FileNotFoundError, match="VIDEO_OR_FRAME_DIR: no such file or folder"):
        FrameSource(tmp_path / "nope", option="VIDEO_OR_FRAME_DIR")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="expected image files"):
        FrameSource(tmp_path / "empty")
    bad = tmp_path / "clip.mp4"
    bad.write_bytes(b"not a video at all" * 10)
    with pytest.raises(ValueError, match="cannot open it as a video"):
        FrameSource(bad)
    cv2.imwrite(str(frame_dir / "f999.png"), np.zeros((90, 160, 3), np.uint8))
    with pytest.raises(ValueError, match=r"frame 7 \(f999.png\) is 160x90, the first frame is 320x180"):
        list(FrameSource(frame_dir))
    with pytest.raises(ValueError, match="every: expected a positive integer"):
        FrameSource(frame_dir, every=0)


def test_track_video_flags_frames_beyond_the_srt(frame_dir):
    cam = CAM.with_size(320, 180)
    det = ScriptedDetector([[(box_at(160, 90, 3), 0.9, 1)]] * 6)
    srt = [record(i, altitude=40.0) for i in (1, 2, 3)]  # 0.0-0.3 s; the 6 frames last 0.6 s at 10 fps
    res = track_video(frame_dir, det, srt=srt, camera=cam, fps=10.0)
    flags = [f.flag for f in res.frames]
    # telemetry_at clamps up to one record interval past the end (0.3 + 0.1 s): frame 6 (0.5 s) is beyond
    assert flags == ["ok"] * 5 + ["beyond_srt"] and res.mode == "ground"
    assert any("frame 6:" in m and "flagged beyond_srt" in m for m in res.messages)
    late = [r for r in res.rows if r.frame == 6]
    assert late and all(r.track_id == 0 and r.flag == "beyond_srt" for r in late)
    assert [c["altitudes"] for c in det.calls[:2]] == [[40.0], [40.0]]


def test_track_video_without_telemetry_tracks_pixels_and_says_why(frame_dir):
    det = ScriptedDetector([[(box_at(160, 90, 3), 0.9, 1)]] * 6)
    res = track_video(frame_dir, det, camera="dji_m210_1080p", fps=10.0)
    assert res.mode == "pixel" and res.origin is None and all(f.flag == "none" for f in res.frames)
    assert "no telemetry" in res.reason and any("pixel tracks only" in m for m in res.messages)
    assert {r.track_id for r in res.rows} == {1} and all(r.lat is None for r in res.rows)
    with pytest.raises(ValueError, match="georeferenced"):
        tracks_geojson(res)
    with pytest.raises(ValueError, match="georeferenced"):
        tracks_kml(res)


def test_track_video_srt_without_pose_fields_says_which(frame_dir):
    det = ScriptedDetector([[]] * 6)
    srt = [TelemetryRecord(i, (i - 1) * 0.1, i * 0.1, rel_altitude_m=30.0) for i in range(1, 7)]
    res = track_video(frame_dir, det, srt=srt, camera="dji_m210_1080p", fps=10.0)
    assert res.mode == "pixel" and "no gimbal pitch" in res.reason and "no latitude/longitude" in res.reason
    assert det.calls[0]["altitudes"] == [30.0] and res.frames[0].flag == "partial"


# ---------------------------------------------------------------------------------------------------- outputs


def test_outputs_geojson_kml_csv_mot(frame_dir):
    cam = CAM.with_size(320, 180)
    gsd = 2 * 40.0 * math.tan(math.radians(CAM.hfov_deg / 2)) / 320
    # an object drifting north 0.5 m a frame from 4 m east of the camera
    script = [[(box_at(160 + 4.0 / gsd, 90 - 0.5 * k / gsd, 3), 0.8 + 0.01 * k, 1)] for k in range(6)]
    srt = [record(i, altitude=40.0) for i in range(1, 7)]
    res = track_video(frame_dir, ScriptedDetector(script), srt=srt, camera=cam, fps=10.0)
    gj = tracks_geojson(res)
    assert gj["type"] == "FeatureCollection"
    kinds = [(f["geometry"]["type"], f["properties"]["feature"]) for f in gj["features"]]
    assert kinds == [("LineString", "track"), ("Point", "last_position")]
    line = gj["features"][0]
    props = line["properties"]
    assert props["class"] == "swimmer" and props["first_frame"] == 2 and props["last_frame"] == 6
    assert props["best_score"] == pytest.approx(0.85, abs=1e-4) and props["last_seen_s"] == pytest.approx(0.5)
    lon, lat = line["geometry"]["coordinates"][0]  # [lon, lat] order
    e, n = latlon_to_enu(lat, lon, LAT0, LON0)
    assert abs(lon - LON0) < 1e-3 and abs(lat - LAT0) < 1e-3 and e == pytest.approx(4.0, abs=0.05)
    assert gj["features"][1]["geometry"]["coordinates"] == line["geometry"]["coordinates"][-1]
    json.dumps(gj)  # serialisable
    root = ET.fromstring(tracks_kml(res).split("\n", 1)[1])
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    marks = root.findall(".//k:Placemark", ns)
    assert len(marks) == 2 and marks[0].find("k:LineString/k:coordinates", ns).text.count(",0") == 5
    lines = tracks_csv(res).strip().split("\n")
    assert lines[0].split(",") == list(TRACK_COLUMNS) and len(lines) == 1 + 5
    assert lines[1].split(",")[:3] == ["2", "0.100", "1"] and lines[1].endswith(",ok")
    mot = mot_rows(res)
    assert mot.shape == (5, 7) and mot[:, 1].tolist() == [1.0] * 5 and mot[0, 0] == 2


def test_tracks_table_reads_as_an_operator_needs_it(frame_dir):
    cam = CAM.with_size(320, 180)
    gsd = 2 * 40.0 * math.tan(math.radians(CAM.hfov_deg / 2)) / 320
    script = [[(box_at(160 + 4.0 / gsd, 90 - 0.5 * k / gsd, 3), 0.8 + 0.01 * k, 1)] for k in range(6)]
    res = track_video(frame_dir, ScriptedDetector(script), srt=[record(i, altitude=40.0) for i in range(1, 7)],
                      camera=cam, fps=10.0)
    header, row = tracks_table(res).split("\n")
    assert header.split() == ["track", "class", "seen", "frames", "best", "last", "position"]
    # matched in frames 2-6 of a 10 fps video: 0.1 s to 0.5 s; best score 0.8 + 0.05
    lon, lat = tracks_geojson(res)["features"][1]["geometry"]["coordinates"]
    assert row.split() == ["1", "swimmer", "00:00.1-00:00.5", "5", "0.85", f"{lat:.6f}", "N,", f"{lon:.6f}", "E"]


def test_tracks_table_order_limit_pixel_mode_and_errors():
    from maritime_sod.video import TrackSummary, VideoTrackResult

    def summary(tid, label, best, points):
        return TrackSummary(tid, label, best, 1, 3, 0.0, 62.5, 3, points=points)

    south_west = [(3, 62.5, -33.5, -70.25)]
    tracks = [summary(1, 2, 0.9, south_west), summary(2, 1, 0.4, south_west), summary(3, 1, 0.7, south_west)]
    res = VideoTrackResult("ground", [], [], tracks, (0.0, 0.0), None, {})
    lines = tracks_table(res, limit=2).split("\n")
    # swimmers first (best score first among them), the boat after; one left out and counted
    assert [line.split()[0] for line in lines[1:3]] == ["3", "2"]
    assert lines[1].split()[2:] == ["00:00.0-01:02.5", "3", "0.70", "33.500000", "S,", "70.250000", "W"]
    assert lines[3] == "... and 1 more track(s) (all in tracks.csv)"
    assert len(tracks_table(res, limit=None).split("\n")) == 4
    pixel = VideoTrackResult("pixel", [], [], [summary(1, 1, 0.5, [(3, 62.5, None, None)])], None, None, {})
    assert tracks_table(pixel).split("\n")[1].split()[-1] == "-"
    assert tracks_table(VideoTrackResult("pixel", [], [], [], None, None, {})) == "no tracks"
    with pytest.raises(ValueError, match="limit: expected None or a positive int, got 0"):
        tracks_table(res, limit=0)


# ---------------------------------------------------------------------------------------------------------------
# default_tracker: the tracker of VideoTracker(tracker=None)
# ---------------------------------------------------------------------------------------------------------------
def test_default_tracker_by_hand():
    from maritime_sod.video import default_tracker

    # 10 s of a 10 fps video in ground mode: max_age 100 frames; 1 s of a 25 fps one in pixel mode: 25
    t = default_tracker(0.5, 0.1, fps=10.0, georeference=True)
    assert (t.high_thresh, t.low_thresh, t.max_age, t.space, t.assignment) == (0.5, 0.1, 100, "ground",
                                                                               "cost_limited")
    t = default_tracker(0.05, 0.1, fps=25.0, georeference=False, assignment="max_matches")
    # the low threshold never exceeds the operating one
    assert (t.high_thresh, t.low_thresh, t.max_age, t.space, t.assignment) == (0.05, 0.05, 25, "pixel",
                                                                               "max_matches")
    assert default_tracker(0.5, fps=0.04).max_age == 1  # 10 s at 0.04 fps is 0.4 frames: at least 1


def test_video_tracker_uses_default_tracker():
    from maritime_sod.video import VideoTracker

    vt = VideoTracker(lambda images, **kw: [], georeference=False, operating_threshold=0.6, fps=20.0)
    assert (vt.tracker.high_thresh, vt.tracker.max_age, vt.tracker.space) == (0.6, 20, "pixel")


@pytest.mark.parametrize("kwargs, message", [
    ({"operating_threshold": 1.5}, r"operating_threshold: expected a number in \[0, 1\], got 1.5"),
    ({"low_threshold": -0.1}, r"low_threshold: expected a number in \[0, 1\], got -0.1"),
    ({"fps": 0}, "fps: expected a positive number of frames per second, got 0"),
    ({"fps": None}, "fps: expected a positive number of frames per second, got None"),
    ({"assignment": "greedy"}, r"assignment: expected one of \['cost_limited', 'max_matches'\], got 'greedy'"),
])
def test_default_tracker_errors_name_the_argument(kwargs, message):
    from maritime_sod.video import default_tracker

    with pytest.raises(ValueError, match=message):
        default_tracker(**kwargs)
