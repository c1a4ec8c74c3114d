"""`maritime-sod detect`: the operator's defaults (one box per object, calibrated threshold, size prior), the console
output (verbose line, no-altitude warning, count table), DJI XMP telemetry, --geojson, per-class scores in the JSON.

Stand-in detectors (tests/models/stubs.py) replace `maritime_sod.models.load_detector`; the threshold is still read
from the checkpoint file given with --weights. Expected positions are derived by hand from the pinhole model: focal
length f = (W / 2) / tan(hfov / 2), a pixel du right of the centre and dv below it lies du * h / f metres to the
image's right and dv * h / f metres to its bottom at nadir; WGS84 radii turn metres into degrees.
"""
import json
import math
import struct

import cv2
import numpy as np
import pytest
import torch

from maritime_sod.cli import main
from tests.models.stubs import BrightBoxModel, FixedBoxModel

NAMES = ("swimmer", "boat", "jetski", "life_saving_appliances", "buoy")


@pytest.fixture
def cli(capsys):
    """`cli(*argv) -> (exit status, stdout, stderr)` of maritime_sod.cli.main in this process."""

    def call(*argv):
        rc = main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return rc, out, err

    return call


@pytest.fixture
def use_model(monkeypatch):
    """`use_model(model)`: `maritime_sod.models.load_detector` returns `model` (the checkpoint file is still read
    for its operating threshold); `model` is not the shipped detector, so `--rescorer auto` leaves it off."""
    import maritime_sod.models as models
    import maritime_sod.models.rescore as rescore

    def install(model):
        monkeypatch.setattr(models, "load_detector", lambda *a, **k: model)
        monkeypatch.setattr(rescore, "is_shipped_detector", lambda weights: False)
        return model

    return install


def square_image(path, width=384, height=216, centre=None, side=8):
    """A black image with a white `side` px square centred at `centre` (continuous pixels), written with cv2."""
    img = np.zeros((height, width, 3), np.uint8)
    if centre is not None:
        x1, y1 = int(centre[0] - side / 2), int(centre[1] - side / 2)
        img[y1:y1 + side, x1:x1 + side] = 255
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)
    return path


def dji_photo(path, xmp_fields, width=384, height=216, centre=None, side=8):
    """A JPEG (quality 100) with a DJI XMP packet spliced after the SOI marker (as tests/telemetry/test_xmp.py)."""
    img = np.zeros((height, width, 3), np.uint8)
    if centre is not None:
        x1, y1 = int(centre[0] - side / 2), int(centre[1] - side / 2)
        img[y1:y1 + side, x1:x1 + side] = 255
    ok, encoded = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 100])
    assert ok
    attrs = "\n   ".join(f'drone-dji:{k}="{v}"' for k, v in xmp_fields.items())
    xmp = ('<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">'
           '<rdf:Description rdf:about="DJI Meta Data" xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/"\n   '
           f'{attrs}></rdf:Description></rdf:RDF></x:xmpmeta>')
    payload = b"http://ns.adobe.com/xap/1.0/\x00" + xmp.encode()
    data = encoded.tobytes()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data[:2] + b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload + data[2:])
    return path


def wgs84_offset(lat0, north_m, east_m):
    """(dlat, dlon) in degrees of a small north/east step at latitude lat0 (WGS84 meridional / normal radii)."""
    a, e2 = 6378137.0, 6.69437999014e-3
    s2 = math.sin(math.radians(lat0)) ** 2
    m = a * (1 - e2) / (1 - e2 * s2) ** 1.5
    n = a / math.sqrt(1 - e2 * s2)
    return math.degrees(north_m / m), math.degrees(east_m / (n * math.cos(math.radians(lat0))))


def metres_between(lat0, lon_lat_a, lon_lat_b):
    dlat, dlon = wgs84_offset(lat0, 1.0, 1.0)  # degrees per metre
    return math.hypot((lon_lat_a[1] - lon_lat_b[1]) / dlat, (lon_lat_a[0] - lon_lat_b[0]) / dlon)


# ------------------------------------------------------------------------------------------- defaults
def test_defaults_give_one_box_per_object_with_every_class_score(tmp_path, cli, use_model):
    # one object seen as a swimmer (0.9) and as a boat (0.6): IoU 380 / 420 = 0.90 >= 0.5
    use_model(FixedBoxModel([[10.0, 10.0, 30.0, 30.0], [11.0, 10.0, 31.0, 30.0]], scores=[0.9, 0.6], labels=[1, 2]))
    image = square_image(tmp_path / "in" / "a.png", 64, 64)
    rc, out, _ = cli("detect", image, "--out", tmp_path / "o", "--no-progress", "--no-draw")
    assert rc == 0
    (result,) = json.loads((tmp_path / "o" / "detections.json").read_text())
    assert result["category_id"] == 1 and result["score"] == pytest.approx(0.9)
    assert result["bbox"] == [10.0, 10.0, 20.0, 20.0]
    assert result["class_scores"] == {"swimmer": 0.9, "boat": 0.6, "jetski": 0.0, "life_saving_appliances": 0.0,
                                      "buoy": 0.0}
    assert "one box per object (class consensus at IoU 0.5)" in out
    # the older --class-agnostic spelling is the default
    assert cli("detect", image, "--out", tmp_path / "o2", "--no-progress", "--no-draw", "--class-agnostic")[0] == 0
    assert json.loads((tmp_path / "o2" / "detections.json").read_text()) == [result]
    # --no-consensus: the per-class boxes, no class_scores
    assert cli("detect", image, "--out", tmp_path / "o3", "--no-progress", "--no-draw", "--no-consensus")[0] == 0
    per_class = json.loads((tmp_path / "o3" / "detections.json").read_text())
    assert sorted((r["category_id"], r["score"]) for r in per_class) == [(1, pytest.approx(0.9)),
                                                                         (2, pytest.approx(0.6))]
    assert not any("class_scores" in r for r in per_class)
    rc, _, err = cli("detect", image, "--out", tmp_path / "o4", "--class-agnostic", "--no-consensus")
    assert rc == 2 and err.strip() == ("maritime-sod detect: error: --class-agnostic: asks for one box per object "
                                       "(the default), --no-consensus for per-class boxes; give one of them")
    rc, _, err = cli("detect", image, "--out", tmp_path / "o4", "--consensus-iou", "1.5")
    assert rc == 2 and "--consensus-iou: expected a number in [0, 1], got 1.5" in err
    assert not (tmp_path / "o4").exists()


def test_the_operating_threshold_comes_from_the_checkpoint(tmp_path, cli, use_model):
    from maritime_sod.models import build_detector, save_checkpoint
    from maritime_sod.models.pipeline import FALLBACK_THRESHOLD
    from maritime_sod.commands.detect import FALLBACK_THRESHOLD_TEXT

    small = dict(widths=(8, 16, 16, 16), depths=(0, 0, 0, 0), strides=(4, 8, 16), fpn_channels=16)
    net = build_detector("fcos_tiny", **small)
    calibrated = save_checkpoint(tmp_path / "cal.pt", net, meta={"operating_threshold": {"threshold": 0.75}})
    plain = save_checkpoint(tmp_path / "plain.pt", net, meta={})
    # two separate objects, scores 0.9 and 0.6
    use_model(FixedBoxModel([[4.0, 4.0, 20.0, 20.0], [40.0, 40.0, 60.0, 60.0]], scores=[0.9, 0.6], labels=[1, 2]))
    image = square_image(tmp_path / "in" / "a.png", 64, 64)

    def shown(*extra):
        out_dir = tmp_path / f"o{len(list(tmp_path.glob('o*')))}"
        rc, stdout, _ = cli("detect", image, "--out", out_dir, "--no-progress", "--no-draw", *extra)
        assert rc == 0
        scores = sorted(r["score"] for r in json.loads((out_dir / "detections.json").read_text()))
        return scores, json.loads((out_dir / "run.json").read_text())["score_threshold"], stdout

    scores, used, stdout = shown("--weights", calibrated)
    assert scores == [pytest.approx(0.9)] and used == {"value": 0.75, "source": "checkpoint"}
    assert "score >= 0.750 (the operating threshold stored in the checkpoint)" in stdout
    scores, used, _ = shown("--weights", calibrated, "--score-threshold", "0.5")
    assert scores == [pytest.approx(0.6), pytest.approx(0.9)] and used == {"value": 0.5, "source": "--score-threshold"}
    scores, used, stdout = shown("--weights", plain)
    assert len(scores) == 2 and used == {"value": FALLBACK_THRESHOLD, "source": "fallback"}
    assert "maritime-sod calibrate-detector chooses one" in stdout
    # the help text names the fallback the pipeline really uses
    assert FALLBACK_THRESHOLD_TEXT == f"{FALLBACK_THRESHOLD:g}"


def test_the_max_stretch_help_names_the_pipeline_default():
    from maritime_sod.commands.detect import MAX_STRETCH_TEXT
    from maritime_sod.models.pipeline import DEFAULT_MAX_STRETCH

    assert MAX_STRETCH_TEXT == f"{DEFAULT_MAX_STRETCH:g}"


def test_the_match_threshold_help_names_the_pipeline_default():
    from maritime_sod.commands.detect import MERGE_IOU_TEXT
    from maritime_sod.models.pipeline import DEFAULT_MERGE_IOU

    assert MERGE_IOU_TEXT == f"{DEFAULT_MERGE_IOU:g}"


def test_the_size_prior_drops_sizes_no_object_has_when_the_altitude_is_known(tmp_path, cli, use_model):
    # a 200 px "swimmer" on a 384 px wide Mavic frame at 10 m: GSD 2 * 10 * tan(32.5 deg) / 384 = 0.0332 m/px,
    # so 6.6 m long (swimmers: 0.13 to 4.2 m); a 30 px one is 1.0 m
    use_model(FixedBoxModel([[10.0, 10.0, 210.0, 60.0], [250.0, 100.0, 280.0, 110.0]], scores=[0.9, 0.8],
                            labels=[1, 1]))
    image = square_image(tmp_path / "in" / "a.png")
    common = ["--out", None, "--camera", "dji_mavic_4k", "--policy", "none", "--no-progress", "--no-draw",
              "--no-verify"]  # the stub's fixed boxes would land elsewhere in the verification's windows

    def widths(*extra, out):
        argv = [a if a is not None else tmp_path / out for a in common]
        assert cli("detect", image, *argv, *extra)[0] == 0
        return sorted(r["bbox"][2] for r in json.loads((tmp_path / out / "detections.json").read_text()))

    assert widths("--altitude", "10", out="a") == [30.0]
    assert widths("--altitude", "10", "--no-size-prior", out="b") == [30.0, 200.0]
    assert widths(out="c") == [30.0, 200.0]  # no altitude: nothing to judge sizes by


# --------------------------------------------------------------------------------------------- console
def test_verbose_line_and_drawing_title(tmp_path, cli, use_model, monkeypatch):
    import maritime_sod.draw as draw

    titles = []
    real = draw.draw_detections

    def spy(*args, **kwargs):
        titles.append((kwargs.get("title"), kwargs.get("legend")))
        return real(*args, **kwargs)

    monkeypatch.setattr(draw, "draw_detections", spy)
    use_model(BrightBoxModel())
    # 10 m on the Mavic 4K: DSS v2's first bin, [0, 30) m -> 640x360 (thesis Table 3.2); one 640 px tile
    image = square_image(tmp_path / "in" / "a.png", centre=(100, 100), side=32)
    rc, out, err = cli("detect", image, "--altitude", "10", "--camera", "dji_mavic_4k", "--out", tmp_path / "o",
                       "--verbose")
    assert rc == 0 and "detect: 1/1" not in err  # the verbose lines replace the progress bar
    line = out.splitlines()[0]
    prefix = ("[1/1] a.png: camera dji_mavic_4k, altitude 10.0 m (--altitude), 384x216 -> 640x360 (dss_v2), "
              "1 tile, 1 box (swimmer 1), ")
    assert line.startswith(prefix) and line.endswith(" ms") and line[len(prefix):-3].isdigit()
    assert titles == [("10.0 m (--altitude) | dji_mavic_4k | dss_v2 640x360 | 1 tile", True)]
    drawing = cv2.imread(str(tmp_path / "o" / "a.jpg"))
    assert drawing.shape == (216, 384, 3)
    (entry,) = json.loads((tmp_path / "o" / "images.json").read_text())
    assert (entry["altitude_m"], entry["altitude_source"], entry["camera"]) == (10.0, "--altitude", "dji_mavic_4k")
    assert (entry["scaled_size"], entry["tiles"], entry["counts"]) == ([640, 360], 1, {"swimmer": 1})


def test_frames_without_altitude_are_counted_in_one_warning(tmp_path, cli, use_model):
    use_model(BrightBoxModel())
    src = tmp_path / "in"
    for name in ("a.png", "b.png"):
        square_image(src / name, 64, 64)
    rc, _, err = cli("detect", src, "--out", tmp_path / "o", "--no-progress", "--no-draw")
    assert rc == 0
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert warnings == ["warning: 2 of 2 images had no altitude (no --altitude, no --meta altitude, no XMP "
                        "RelativeAltitude): kept at native size, no size prior: a.png, b.png"]
    run = json.loads((tmp_path / "o" / "run.json").read_text())
    assert run["altitude_sources"] == {"none": 2} and run["images_without_altitude"] == ["a.png", "b.png"]
    # native size and no size prior asked for: nothing to warn about
    rc, _, err = cli("detect", src, "--out", tmp_path / "o2", "--no-progress", "--no-draw", "--policy", "none",
                     "--no-size-prior")
    assert rc == 0 and "warning" not in err
    # an altitude, but a frame size no camera preset has: the same consequences, said so
    rc, _, err = cli("detect", src, "--out", tmp_path / "o3", "--no-progress", "--no-draw", "--altitude", "30")
    assert rc == 0 and err.strip() == ("warning: 2 image(s) of a size no camera preset has (give --camera): kept at "
                                       "native size, no size prior: a.png (64x64), b.png (64x64)")


def test_final_count_table(tmp_path, cli, use_model):
    use_model(BrightBoxModel())
    src = tmp_path / "in"
    square_image(src / "a.png", 64, 64, centre=(20, 20))
    square_image(src / "b.png", 64, 64)
    square_image(src / "c.png", 64, 64, centre=(40, 30))
    (src / "zero.png").write_bytes(b"")
    rc, out, _ = cli("detect", src, "--out", tmp_path / "o", "--no-progress", "--no-draw")
    assert rc == 1  # an input was skipped
    lines = out.splitlines()
    start = lines.index(next(line for line in lines if line.startswith("image ")))
    assert lines[start:start + 6] == [
        "image         swimmer  boat  jetski  life_saving_appliances  buoy  total",
        "a.png               1     0       0                       0     0      1",
        "b.png               0     0       0                       0     0      0",
        "c.png               1     0       0                       0     0      1",
        "all 3 images        2     0       0                       0     0      2",
        "images: 3 done, 1 skipped",
    ]
    assert lines[0] == f"3 image(s), 2 detection(s) -> {tmp_path / 'o' / 'detections.json'}"
    assert json.loads((tmp_path / "o" / "run.json").read_text())["counts"] == {"swimmer": 2}


def test_counts_table_prints_the_total_only_for_long_runs():
    from maritime_sod.commands.detect import counts_table

    rows = [(f"{i}.png", {1: 1, 5: 2}) for i in range(21)]
    assert counts_table(rows, "all 21 images").splitlines() == [
        "image          swimmer  boat  jetski  life_saving_appliances  buoy  total",
        "all 21 images       21     0       0                       0    42     63",
    ]
    assert counts_table([], "all 0 images").splitlines()[1] == \
        "all 0 images        0     0       0                       0     0      0"


# ------------------------------------------------------------------------------------------ telemetry, maps
def test_dji_xmp_gives_altitude_and_geojson_positions(tmp_path, cli, use_model):
    use_model(BrightBoxModel())
    lat0, lon0, h = 63.43, 10.39, 50.0
    # nadir, yaw 90: the image top points east, its right edge south. Square centre (288, 54) on a 384x216 frame:
    # du = +96 px, dv = -54 px; f = 192 / tan(32.5 deg) = 301.38 px -> 15.93 m south, 8.96 m east
    src = tmp_path / "in"
    dji_photo(src / "DJI_0001.JPG", {"RelativeAltitude": "+50.00", "GimbalPitchDegree": "-90.00",
                                     "GimbalYawDegree": "+90.00", "FlightYawDegree": "+80.00",
                                     "GimbalRollDegree": "+0.00", "GpsLatitude": lat0, "GpsLongitude": lon0},
              centre=(288, 54))
    square_image(src / "plain.png", 384, 216, centre=(100, 100))  # no telemetry at all
    rc, out, err = cli("detect", src, "--camera", "dji_mavic_4k", "--policy", "none", "--geojson",
                       "--out", tmp_path / "o", "--no-progress", "--no-draw")
    assert rc == 0
    f = 192 / math.tan(math.radians(32.5))
    dlat, dlon = wgs84_offset(lat0, -96 * h / f, 54 * h / f)
    collection = json.loads((tmp_path / "o" / "detections.geojson").read_text())
    assert collection["type"] == "FeatureCollection"
    (feature,) = collection["features"]
    assert feature["geometry"]["type"] == "Point"
    assert metres_between(lat0, feature["geometry"]["coordinates"], [lon0 + dlon, lat0 + dlat]) < 0.5
    props = feature["properties"]
    assert (props["image"], props["class"], props["class_id"], props["score"]) == ("DJI_0001.JPG", "swimmer", 1, 0.9)
    assert props["box"] == pytest.approx([284, 50, 292, 58], abs=1)
    index = {e["file_name"].split("/")[-1]: e for e in json.loads((tmp_path / "o" / "images.json").read_text())}
    dji = index["DJI_0001.JPG"]
    assert (dji["altitude_m"], dji["altitude_source"]) == (50.0, "XMP")
    assert dji["position"] == {"latitude": lat0, "longitude": lon0, "source": "XMP", "altitude_m": 50.0,
                               "yaw_deg": 90.0, "pitch_deg": -90.0, "roll_deg": 0.0}
    assert index["plain.png"]["altitude_source"] == "none" and "position" not in index["plain.png"]
    run = json.loads((tmp_path / "o" / "run.json").read_text())
    assert run["altitude_sources"] == {"XMP": 1, "none": 1}
    assert run["geojson"]["images_without_position"] == [
        {"file": "plain.png", "reason": "no GPS position (no latitude/longitude in --meta or XMP "
                                        "GpsLatitude/GpsLongitude)"}]
    assert f"1 position(s) from 1 of 2 images -> {tmp_path / 'o' / 'detections.geojson'}" in out
    assert "no positions for 1 image(s): plain.png: no GPS position" in out
    assert "1 of 2 images had no altitude" in err and ": plain.png" in err


def test_geojson_from_seadronessee_meta(tmp_path, cli, use_model):
    """The video-frame keys of SeaDronesSee (tests/fixtures/seadronessee/instances_val.json: latitude, longitude,
    height_above_takeoff(meter), gimbal_heading(degrees), gimbal_pitch(degrees) with 90 = nadir)."""
    use_model(BrightBoxModel())
    lat0, lon0, h = 47.67209, 9.267889, 50.0
    src = tmp_path / "in"
    square_image(src / "1.png", 384, 216, centre=(288, 54))
    square_image(src / "2.png", 384, 216, centre=(288, 54))
    meta = {"latitude": lat0, "longitude": lon0, "height_above_takeoff(meter)": h, "gimbal_heading(degrees)": 0.0,
            "compass_heading(degrees)": 45.0, "gimbal_pitch(degrees)": 90.0}
    gt = tmp_path / "gt.json"
    gt.write_text(json.dumps({
        "images": [{"id": 11, "file_name": "1.png", "width": 384, "height": 216, "meta": meta},
                   {"id": 12, "file_name": "2.png", "width": 384, "height": 216,
                    "meta": {"height_above_takeoff(meter)": h}}],
        "annotations": [], "categories": [{"id": 1, "name": "swimmer"}]}))
    rc, out, _ = cli("detect", src, "--meta", gt, "--camera", "dji_mavic_4k", "--policy", "none", "--geojson",
                     "--out", tmp_path / "o", "--no-progress", "--no-draw")
    assert rc == 0
    # yaw 0 (the gimbal heading, not the compass's 45), nadir: right = east, up = north
    f = 192 / math.tan(math.radians(32.5))
    dlat, dlon = wgs84_offset(lat0, 54 * h / f, 96 * h / f)
    (feature,) = json.loads((tmp_path / "o" / "detections.geojson").read_text())["features"]
    assert feature["properties"]["image_id"] == 11
    assert metres_between(lat0, feature["geometry"]["coordinates"], [lon0 + dlon, lat0 + dlat]) < 0.5
    assert "no positions for 1 image(s): 2.png: no GPS position" in out


def test_geojson_without_any_position_writes_no_file(tmp_path, cli, use_model):
    use_model(BrightBoxModel())
    image = square_image(tmp_path / "in" / "a.png", 64, 64, centre=(20, 20))
    out_dir = tmp_path / "o"
    out_dir.mkdir()
    (out_dir / "detections.geojson").write_text("{}")  # a previous run's map
    rc, out, _ = cli("detect", image, "--geojson", "--altitude", "20", "--out", out_dir, "--no-progress",
                     "--no-draw")
    assert rc == 0 and not (out_dir / "detections.geojson").exists()
    assert "no detections.geojson written: no image has a position" in out
    assert "no positions for 1 image(s): a.png: no GPS position" in out


def test_unreadable_xmp_is_a_warning_not_a_failure(tmp_path, cli, use_model):
    use_model(BrightBoxModel())
    path = tmp_path / "in" / "DJI_0002.JPG"
    dji_photo(path, {"RelativeAltitude": "+50.00"})
    data = path.read_bytes()
    path.write_bytes(data.replace(b"</x:xmpmeta>", b"</x:xmpmet>"))  # the packet never closes
    rc, _, err = cli("detect", path, "--out", tmp_path / "o", "--no-progress", "--no-draw")
    assert rc == 0
    assert "warning: 1 telemetry problem(s): DJI_0002.JPG: XMP telemetry unreadable (" in err
    (entry,) = json.loads((tmp_path / "o" / "images.json").read_text())
    assert entry["altitude_source"] == "none" and entry["notes"][0].startswith("XMP telemetry unreadable")


def test_resolve_position_reads_both_seadronessee_layouts():
    from maritime_sod.meta import resolve_position, resolve_yaw

    assert resolve_position({"meta": {"latitude": 47.67209, "longitude": 9.267889}}) == (47.67209, 9.267889)
    # Trinity frames: hemisphere in the *_ref keys, or (a quirk of the file) the coordinates themselves
    assert resolve_position({"gps_latitude": 47.6, "gps_longitude": 9.2, "gps_latitude_ref": "S",
                             "gps_longitude_ref": "W"}) == (-47.6, -9.2)
    assert resolve_position({"gps_latitude_ref": 53.7219727472222, "gps_longitude_ref": 7.16098848333333}) == \
        (53.7219727472222, 7.16098848333333)
    assert resolve_position({"altitude": 30}) is None and resolve_position(None) is None
    assert resolve_position({"latitude": 0.0, "longitude": 0.0}) is None  # no GPS fix
    assert resolve_position({"latitude": 47.0}) is None
    with pytest.raises(ValueError, match=r"img\['meta'\]\['longitude'\]: expected degrees in \[-180, 180\], got 190"):
        resolve_position({"meta": {"latitude": 1.0, "longitude": 190.0}}, "img")
    with pytest.raises(ValueError, match=r"meta\['latitude'\]: expected a finite number, got 'north'"):
        resolve_position({"latitude": "north", "longitude": 1.0})
    assert resolve_yaw({"gimbal_heading(degrees)": 99.3, "compass_heading(degrees)": 116.5}) == 99.3
    assert resolve_yaw({"compass_heading(degrees)": 116.5}) == 116.5 and resolve_yaw({}) is None


def test_georeference_empty_and_above_the_horizon():
    from maritime_sod.commands.detect import georeference

    lat, lon = georeference(torch.zeros(0, 4), 384, 216, 65.0, 10.0, 20.0, 50.0)
    assert lat.shape == (0,) and lon.shape == (0,)
    # camera level with the horizon (pitch 0): the top half of the frame never meets the sea
    lat, lon = georeference([[0, 0, 10, 10], [0, 200, 10, 216]], 384, 216, 65.0, 10.0, 20.0, 50.0, pitch_deg=0.0)
    assert math.isnan(lat[0]) and math.isnan(lon[0]) and math.isfinite(lat[1])
    # nadir, box at the image centre: the point below the camera
    lat, lon = georeference([[182, 98, 202, 118]], 384, 216, 65.0, 10.0, 20.0, 50.0)
    assert (lat[0], lon[0]) == pytest.approx((10.0, 20.0), abs=1e-12)


# ---------------------------------------------------------------------------------- evaluate, real weights
def test_evaluate_reads_detections_with_class_scores(tmp_path, cli, use_model):
    use_model(BrightBoxModel())
    src = tmp_path / "in"
    square_image(src / "a.png", 64, 64, centre=(20, 20), side=10)
    gt = tmp_path / "gt.json"
    gt.write_text(json.dumps({"images": [{"id": 5, "file_name": "a.png", "width": 64, "height": 64}],
                              "annotations": [{"id": 1, "image_id": 5, "category_id": 1, "bbox": [15, 15, 10, 10],
                                               "area": 100, "iscrowd": 0}],
                              "categories": [{"id": 1, "name": "swimmer"}]}))
    assert cli("detect", src, "--meta", gt, "--out", tmp_path / "o", "--no-progress", "--no-draw")[0] == 0
    det = tmp_path / "o" / "detections.json"
    (result,) = json.loads(det.read_text())
    assert result["image_id"] == 5 and result["bbox"] == [15.0, 15.0, 10.0, 10.0] and "class_scores" in result
    rc, out, _ = cli("evaluate", gt, det, "--json")
    assert rc == 0 and json.loads(out)["AP50"] == pytest.approx(1.0)


def test_shipped_weights_defaults(tmp_path, cli):
    from maritime_sod.models import default_weights_path
    from maritime_sod.models.pipeline import FALLBACK_THRESHOLD, stored_operating_threshold
    from maritime_sod.models.rescore import load_rescorer

    rng = np.random.default_rng(0)
    img = (rng.random((160, 160, 3)) * 60 + 40).astype(np.uint8)
    cv2.rectangle(img, (70, 70), (82, 76), (230, 230, 230), -1)
    path = tmp_path / "in" / "sea.png"
    path.parent.mkdir()
    cv2.imwrite(str(path), img)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        rc, _, _ = cli("detect", path, "--out", tmp_path / "o", "--no-progress", "--score-threshold", "0",
                       "--altitude", "20")
    finally:
        torch.set_num_threads(threads)
    assert rc == 0 and cv2.imread(str(tmp_path / "o" / "sea.jpg")).shape == (160, 160, 3)
    results = json.loads((tmp_path / "o" / "detections.json").read_text())
    assert results  # boxes down to the model's own floor (0.05) are shown at threshold 0
    for r in results:  # the best class is the category, its score the box's
        best = max(r["class_scores"], key=r["class_scores"].get)
        assert list(r["class_scores"]) == list(NAMES) and NAMES[r["category_id"] - 1] == best
        assert r["class_scores"][best] == pytest.approx(r["score"], abs=1e-4)
    ckpt = torch.load(default_weights_path(), map_location="cpu", weights_only=True)
    stored = stored_operating_threshold(ckpt)
    # the shipped detector: the shipped rescorer is on by default, and its calibrated threshold is used
    rc, _, _ = cli("detect", path, "--out", tmp_path / "o2", "--no-progress", "--no-draw", "--altitude", "20")
    run = json.loads((tmp_path / "o2" / "run.json").read_text())
    assert rc == 0 and run["rescorer"] == "shipped"
    assert run["score_threshold"] == {"value": load_rescorer().operating_threshold, "source": "rescorer"}
    # without it: the checkpoint's
    rc, _, _ = cli("detect", path, "--out", tmp_path / "o3", "--no-progress", "--no-draw", "--altitude", "20",
                   "--rescorer", "none")
    run = json.loads((tmp_path / "o3" / "run.json").read_text())
    expected = {"value": stored, "source": "checkpoint"} if stored is not None else \
        {"value": FALLBACK_THRESHOLD, "source": "fallback"}
    assert rc == 0 and run["score_threshold"] == expected and run["rescorer"] == "off"
    assert all(r["score"] >= used["value"] for r in json.loads((tmp_path / "o2" / "detections.json").read_text()))


def test_extensions_wrap_the_field_detector(tmp_path, cli, use_model, monkeypatch):
    import maritime_sod.commands.detect as detect

    seen = []

    def add_arguments(parser):
        parser.add_argument("--drop-all", action="store_true")

    def wrap(args, inner):
        def call(images, altitudes, metas):
            preds = inner(images, altitudes, metas)
            seen.append(sorted(preds[0]))
            if not args.drop_all:
                return preds
            return [{k: v[:0] for k, v in p.items()} for p in preds]
        return call

    monkeypatch.setattr(detect, "_EXTENSIONS", [(add_arguments, wrap)])
    use_model(BrightBoxModel())
    image = square_image(tmp_path / "in" / "a.png", 64, 64, centre=(20, 20))
    assert cli("detect", image, "--out", tmp_path / "o", "--no-progress", "--no-draw", "--drop-all")[0] == 0
    assert json.loads((tmp_path / "o" / "detections.json").read_text()) == []
    assert seen == [["boxes", "class_scores", "labels", "scores"]]  # the extension sees the consensus output


def test_detect_fits_tiles_to_the_scaled_frame_or_cuts_the_fixed_grid_or_covering_tiles(tmp_path, cli, use_model):
    # 45 m on the Mavic 4K: DSS v2's [30, 60) m bin -> 1152x648 (thesis Table 3.2). By default one row of 648 px
    # tiles covers it (8 px of stretch, under the default 25 %): 2 tiles of 648 x 640. --max-stretch 0: the fixed
    # grid of 640 px tiles at 20 % overlap (step 512), 2 columns x 2 rows (648 > 640). --max-tile-side 1200: the
    # frame fits in one tile: one input of 648 x 1152. --max-tile-side 1000: columns 1152 > 1000 need
    # ceil((1152 - 128) / (1000 - 128)) = 2 tiles of ceil((1152 + 128) / 2) = 640, rows one of 648.
    model = use_model(BrightBoxModel())
    image = square_image(tmp_path / "in" / "a.png", centre=(100, 100), side=32)
    cases = (((), "o1", [(3, 648, 640)] * 2), (("--max-stretch", "0"), "o2", [(3, 640, 640)] * 4),
             (("--max-tile-side", "1200"), "o3", [(3, 648, 1152)]),
             (("--max-tile-side", "1000"), "o4", [(3, 648, 640)] * 2))
    for extra, out_dir, shapes in cases:
        model.calls.clear()
        rc, _, _ = cli("detect", image, "--altitude", "45", "--camera", "dji_mavic_4k", "--out", tmp_path / out_dir,
                       "--no-progress", "--no-draw", "--no-size-prior", "--no-verify", *extra)
        assert rc == 0
        (entry,) = json.loads((tmp_path / out_dir / "images.json").read_text())
        assert (entry["scaled_size"], entry["tiles"]) == ([1152, 648], len(shapes))
        assert [s for c in model.calls for s in c] == shapes
        assert entry["counts"] == {"swimmer": 1}


def test_detect_verifies_its_best_boxes_unless_no_verify(tmp_path, cli, use_model):
    # the same frame as above (2 fitted tiles at 45 m): one swimmer box, so the verification adds one 128 px window
    # of the original frame; both looks score it 0.9, so it stays shown
    model = use_model(BrightBoxModel())
    image = square_image(tmp_path / "in" / "a.png", centre=(100, 100), side=32)
    for extra, out_dir, inputs, verified in (((), "on", 3, True), (("--no-verify",), "off", 2, False)):
        model.calls.clear()
        rc, stdout, _ = cli("detect", image, "--altitude", "45", "--camera", "dji_mavic_4k", "--out",
                            tmp_path / out_dir, "--no-progress", "--no-draw", "--no-size-prior", *extra)
        assert rc == 0
        assert sum(len(c) for c in model.calls) == inputs
        assert ((3, 128, 128) in model.calls[-1]) is verified
        assert json.loads((tmp_path / out_dir / "run.json").read_text())["zoom_verification"] is verified
        assert f"zoom verification {'on' if verified else 'off'}" in stdout
        (entry,) = json.loads((tmp_path / out_dir / "images.json").read_text())
        assert entry["counts"] == {"swimmer": 1}
