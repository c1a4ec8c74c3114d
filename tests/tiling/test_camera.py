"""Tests for maritime_sod.tiling.camera: Eq. 2.1 / 3.3, Table 3.1, presets and camera_for_image."""
import json
import math
import random

import pytest
import torch

from maritime_sod.tiling import camera as cam_mod
from maritime_sod.tiling.camera import (
    CAMERAS,
    Camera,
    camera_for_image,
    get_camera,
    ground_footprint,
    gsd,
    max_altitude,
    min_resolution,
    pixel_print,
    register_camera,
)

# Thesis Table 3.1 (altitude -> p for the 73° and 65° columns; the "50°" column separately).
TABLE_3_1 = {
    10: (191, 164, 95),
    20: (382, 328, 190),
    30: (573, 493, 285),
    240: (4585, 3947, 2284),
    250: (4776, 4112, 2379),
}


@pytest.fixture
def clean_registry(monkeypatch):
    """Let a test register cameras without leaking them to other tests."""
    monkeypatch.setattr(cam_mod, "CAMERAS", cam_mod.CAMERAS.copy())
    monkeypatch.setattr(cam_mod, "_SOURCE_CAMERAS", dict(cam_mod._SOURCE_CAMERAS))


# ----------------------------------------------------------------------------------------------------- Table 3.1


@pytest.mark.parametrize("altitude", sorted(TABLE_3_1))
def test_min_resolution_reproduces_table_3_1_73_and_65_degrees(altitude):
    p73, p65, _ = TABLE_3_1[altitude]
    assert min_resolution(altitude, 73.0) == p73
    assert min_resolution(altitude, 65.0) == p65
    assert min_resolution(float(altitude), 65, object_area_m2=0.48, rec_px2=80.0) == p65
    assert isinstance(min_resolution(altitude, 73.0), int)


def test_table_3_1_third_column_matches_about_40_47_degrees_not_50():
    """The thesis labels it 50°; Eq. 3.3 reproduces it with any FOV in [40.466°, 40.478°]."""
    third = [TABLE_3_1[h][2] for h in sorted(TABLE_3_1)]
    assert [min_resolution(h, 40.47) for h in sorted(TABLE_3_1)] == third
    assert [min_resolution(h, 50.0) for h in sorted(TABLE_3_1)] != third
    assert min_resolution(10, 50.0) == 120  # 2 * 10 * tan(25°) * sqrt(80 / 0.48) = 120.40


def test_camera_presets_reproduce_table_3_1():
    for altitude, (p73, p65, _) in TABLE_3_1.items():
        assert get_camera("trinity_20mp").min_resolution(altitude) == p73
        assert get_camera("dji_mavic_4k").min_resolution(altitude) == p65


def test_min_resolution_tensor_matches_scalar():
    alts = torch.tensor(sorted(TABLE_3_1), dtype=torch.float64)
    out = min_resolution(alts, 73.0)
    assert out.dtype == torch.int64 and out.shape == (5,)
    assert out.tolist() == [TABLE_3_1[h][0] for h in sorted(TABLE_3_1)]
    assert min_resolution(torch.empty(0, dtype=torch.float64), 65.0).shape == (0,)


def test_min_resolution_not_floored_below_an_exact_integer():
    # fov = 90°: tan(45°) = 1 (computed as 0.9999999999999999); rec / obj = 4 -> p = 2 h * 2 = 4 h exactly.
    assert [min_resolution(h, 90.0, object_area_m2=1.0, rec_px2=4.0) for h in (1, 10, 160, 1000)] == [
        4,
        40,
        640,
        4000,
    ]


def test_min_resolution_scales_with_object_and_rec():
    # p ∝ sqrt(rec / obj): 4x rec -> 2x width (before the floor)
    base = cam_mod._min_width(100.0, 65.0, 0.48, 80.0)
    assert cam_mod._min_width(100.0, 65.0, 0.48, 320.0) == pytest.approx(2 * base, rel=1e-12)
    assert cam_mod._min_width(100.0, 65.0, 1.92, 80.0) == pytest.approx(base / 2, rel=1e-12)


# ------------------------------------------------------------------------------------------------ geometry values


def test_gsd_and_footprint_mavic_hand_computed():
    mavic = get_camera("dji_mavic_4k")
    # 2 * 100 m * tan(32.5°) = 2 * 100 * 0.6370702 = 127.41404 m across 3840 px
    width_m, height_m = mavic.footprint(100.0)
    assert width_m == pytest.approx(127.41404, abs=1e-4)
    assert height_m == pytest.approx(127.41404 * 2160 / 3840, abs=1e-4)
    assert mavic.gsd(100.0) == pytest.approx(127.41404 / 3840, rel=1e-6)
    assert mavic.gsd(100.0, image_width=640) == pytest.approx(127.41404 / 640, rel=1e-6)
    assert gsd(100.0, 65.0, 3840) == mavic.gsd(100.0)
    assert ground_footprint(100.0, 65.0) == width_m
    # vertical FOV from the 16:9 aspect: 2 atan(0.6370702 * 9 / 16) = 2 * 19.7152° = 39.4305°
    assert mavic.vfov_deg == pytest.approx(39.4305, abs=1e-3)


def test_gsd_equals_eq_2_1_with_sensor_and_focal_length():
    # Phantom 4 RTK: 13.2 mm sensor width, 8.8 mm lens, 5472 px; published GSD at 120 m: 3.3 cm/px
    cam = Camera.from_lens("p4rtk", 5472, 3648, sensor_width_mm=13.2, focal_length_mm=8.8)
    eq_2_1 = 13.2 * 120.0 / (8.8 * 5472)
    assert cam.gsd(120.0) == pytest.approx(eq_2_1, rel=1e-12)
    assert round(cam.gsd(120.0) * 100, 1) == 3.3
    assert cam.hfov_deg == pytest.approx(math.degrees(2 * math.atan(13.2 / 17.6)))


def test_pixel_print_and_max_altitude_hand_computed():
    mavic = get_camera("dji_mavic_4k")
    # 0.48 m² at GSD 127.41404 / 3840 m/px -> 0.48 / 0.0331807² = 435.98 px²
    assert mavic.pixel_print(100.0, 0.48) == pytest.approx(0.48 / (127.41404 / 3840) ** 2, rel=1e-6)
    assert mavic.pixel_print(100.0, 0.48) == pytest.approx(435.98, abs=0.01)
    # 3840 * sqrt(0.48 / 80) / (2 tan 32.5°) = 3840 * 0.0774597 / 1.2741404 = 233.45 m
    assert mavic.max_altitude() == pytest.approx(233.45, abs=0.01)
    assert mavic.max_altitude(image_width=640) == pytest.approx(233.45 / 6, abs=0.01)
    assert max_altitude(65.0, 3840) == mavic.max_altitude(0.48, 80.0)


def test_inverse_round_trip_on_random_inputs():
    rng = random.Random(0)
    for _ in range(200):
        fov = rng.uniform(5.0, 170.0)
        width = rng.randint(16, 10000)
        area = rng.uniform(0.01, 50.0)
        rec = rng.uniform(1.0, 1000.0)
        h = max_altitude(fov, width, area, rec)
        assert pixel_print(h, fov, width, area) == pytest.approx(rec, rel=1e-9)
        # and Eq. 3.3 at that altitude asks for exactly that width
        assert cam_mod._min_width(h, fov, area, rec) == pytest.approx(width, rel=1e-9)
        # pixel print falls with the square of the altitude
        assert pixel_print(2 * h, fov, width, area) == pytest.approx(rec / 4, rel=1e-9)


def test_tensor_altitudes_batched():
    alts = torch.tensor([10.0, 50.0, 100.0], dtype=torch.float64)
    mavic = get_camera("dji_mavic_4k")
    g = mavic.gsd(alts)
    assert isinstance(g, torch.Tensor) and g.shape == (3,)
    assert g.tolist() == pytest.approx([mavic.gsd(a) for a in (10.0, 50.0, 100.0)], rel=1e-12)
    pp = mavic.pixel_print(alts, 0.48)
    assert pp.tolist() == pytest.approx([mavic.pixel_print(a, 0.48) for a in (10.0, 50.0, 100.0)], rel=1e-12)


# ------------------------------------------------------------------------------------------------------ Camera


def test_presets():
    assert {"dji_mavic_4k", "trinity_20mp", "trinity_multispectral", "dji_m210_1080p"} <= set(CAMERAS)
    expected = {
        "dji_mavic_4k": (3840, 2160, 65.0),
        "trinity_20mp": (5456, 3632, 73.0),
        "trinity_multispectral": (1230, 930, 50.0),
        "dji_m210_1080p": (1920, 1080, 57.12),
    }
    for name, (w, h, fov) in expected.items():
        c = get_camera(name)
        assert (c.name, c.width, c.height, c.hfov_deg) == (name, w, h, fov)


def test_sensor_width_and_focal_length_derived_from_each_other():
    c = Camera("x", 4000, 3000, 60.0, sensor_width_mm=12.0)
    assert c.focal_length_mm == pytest.approx(12.0 / (2 * math.tan(math.radians(30))))
    c2 = Camera("x", 4000, 3000, 60.0, focal_length_mm=c.focal_length_mm)
    assert c2.sensor_width_mm == pytest.approx(12.0)
    # both given and consistent (within 0.5°): kept as given
    c3 = Camera("x", 4000, 3000, 60.3, sensor_width_mm=12.0, focal_length_mm=c.focal_length_mm)
    assert c3.hfov_deg == 60.3
    with pytest.raises(ValueError, match="hfov_deg"):
        Camera("x", 4000, 3000, 70.0, sensor_width_mm=12.0, focal_length_mm=c.focal_length_mm)


def test_camera_is_frozen():
    with pytest.raises(Exception):
        get_camera("dji_mavic_4k").hfov_deg = 10.0


def test_rotation_and_with_size():
    t = get_camera("trinity_20mp")
    r = t.with_size(3632, 5456)
    assert (r.width, r.height, r.name) == (3632, 5456, "trinity_20mp")
    assert r.hfov_deg == pytest.approx(t.vfov_deg)
    assert r.vfov_deg == pytest.approx(t.hfov_deg)
    # the ground footprint is the same rectangle, turned
    assert r.footprint(200.0)[0] == pytest.approx(t.footprint(200.0)[1])
    assert r.footprint(200.0)[1] == pytest.approx(t.footprint(200.0)[0])
    # a resized frame keeps the FOV; same size returns the object itself
    assert t.with_size(2728, 1816).hfov_deg == t.hfov_deg
    assert t.with_size(5456, 3632) is t
    # sensor width rotates with the camera, focal length stays
    c = Camera("x", 4000, 3000, 60.0, sensor_width_mm=12.0).rotated()
    assert (c.width, c.height) == (3000, 4000)
    assert c.sensor_width_mm == pytest.approx(9.0)
    assert c.hfov_deg == pytest.approx(math.degrees(2 * math.atan(9.0 / (2 * c.focal_length_mm))))


# ------------------------------------------------------------------------------------------- camera_for_image


@pytest.mark.parametrize(
    "size, source, name",
    [
        ((3840, 2160), None, "dji_mavic_4k"),
        ((3840, 2160), "mavic", "dji_mavic_4k"),
        ((3840, 2160), "m210", "dji_m210_4k"),
        ((3840, 2160), {"drone": "M210", "video": "x.MP4"}, "dji_m210_4k"),
        ((1920, 1080), None, "dji_m210_1080p"),
        ((1920, 1080), "mavic", "dji_m210_1080p"),  # no Mavic camera of that size: the source is ignored
        ((5456, 3632), None, "trinity_20mp"),
        ((3632, 5456), "trinity", "trinity_20mp"),
        ((1230, 930), None, "trinity_multispectral"),
        ((1231, 933), None, "trinity_multispectral"),
        ((1229, 934), {"drone": "trinity"}, "trinity_multispectral"),
        ((1291, 976), None, "trinity_multispectral"),  # +4.96 % / +4.95 %
    ],
)
def test_camera_for_image(size, source, name):
    c = camera_for_image(*size, source=source)
    assert c is not None and c.name == name
    assert (c.width, c.height) == size


def test_camera_for_image_portrait_uses_vertical_fov():
    c = camera_for_image(3632, 5456)
    t = get_camera("trinity_20mp")
    assert c.hfov_deg == pytest.approx(t.vfov_deg) and c.hfov_deg < t.hfov_deg
    # a near-native multispectral frame keeps the FOV, with the image's own size
    m = camera_for_image(1231, 933)
    assert m.hfov_deg == 50.0 and m.gsd(100.0) == pytest.approx(gsd(100.0, 50.0, 1231))


@pytest.mark.parametrize("size", [(1300, 930), (640, 640), (4000, 3000), (1, 1)])
def test_camera_for_image_unknown_sizes(size):
    assert camera_for_image(*size) is None


def test_camera_for_image_on_real_seadronessee_val(fixtures_dir):
    """Every val image of SeaDronesSee gets a camera consistent with its source drone."""
    data = json.loads((fixtures_dir / "seadronessee" / "instances_val.json").read_text())
    prefix = {"mavic": "dji_mavic", "m210": "dji_m210", "trinity": "trinity"}
    for im in data["images"]:
        c = camera_for_image(im["width"], im["height"], im.get("source"))
        assert c is not None, im
        assert c.name.startswith(prefix[im["source"]["drone"]]), (im, c.name)
        assert (c.width, c.height) == (im["width"], im["height"])


def test_register_camera_and_sources(clean_registry):
    cam = Camera("my_cam", 3840, 2160, 80.0)
    register_camera(cam, sources=("mydrone",))
    assert get_camera("my_cam") is cam
    assert cam_mod.camera_for_image(3840, 2160).name == "dji_mavic_4k"  # registry order wins without a source
    assert cam_mod.camera_for_image(3840, 2160, source="MyDrone").name == "my_cam"
    with pytest.raises(ValueError, match="already registered"):
        register_camera(cam)
    register_camera(Camera("my_cam", 100, 100, 80.0), overwrite=True)
    assert get_camera("my_cam").width == 100
    with pytest.raises(ValueError, match="camera: expected a Camera"):
        register_camera("my_cam")


# --------------------------------------------------------------------------------------------------- bad input


def test_get_camera_unknown_lists_names():
    with pytest.raises(ValueError, match=r"name: expected one of \[.*'dji_mavic_4k'.*\], got 'nope'"):
        get_camera("nope")


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), "10", None, True])
def test_bad_altitude(bad):
    with pytest.raises(ValueError, match=r"altitude_m: expected a positive finite number, got"):
        gsd(bad, 65.0, 3840)
    with pytest.raises(ValueError, match="altitude_m"):
        min_resolution(bad, 65.0)
    with pytest.raises(ValueError, match="altitude_m"):
        get_camera("dji_mavic_4k").footprint(bad)


def test_bad_altitude_tensor_names_the_value():
    with pytest.raises(ValueError, match=r"altitude_m: expected positive finite values, got -3.0"):
        min_resolution(torch.tensor([10.0, -3.0]), 65.0)
    with pytest.raises(ValueError, match=r"altitude_m: .*got nan"):
        gsd(torch.tensor([float("nan")]), 65.0, 640)


@pytest.mark.parametrize("bad", [0, 180, -5, 200.0, float("nan"), None])
def test_bad_fov(bad):
    with pytest.raises(ValueError, match=r"fov_deg: expected a field of view in degrees in \(0, 180\), got"):
        min_resolution(10.0, bad)
    with pytest.raises(ValueError, match="hfov_deg"):
        Camera("x", 100, 100, bad)


@pytest.mark.parametrize("field, args", [("width", (0, 10)), ("width", (-4, 10)), ("height", (10, 2.5))])
def test_bad_camera_size(field, args):
    with pytest.raises(ValueError, match=rf"{field}: expected a positive int, got"):
        Camera("x", args[0], args[1], 60.0)
    with pytest.raises(ValueError, match=rf"{field}: expected a positive int"):
        camera_for_image(*args)


def test_bad_other_arguments():
    with pytest.raises(ValueError, match=r"image_width: expected a positive finite number, got 0"):
        gsd(10.0, 65.0, 0)
    with pytest.raises(ValueError, match=r"object_area_m2: expected a positive finite number, got -1"):
        min_resolution(10.0, 65.0, object_area_m2=-1)
    with pytest.raises(ValueError, match=r"rec_px2: .*got nan"):
        max_altitude(65.0, 640, rec_px2=float("nan"))
    with pytest.raises(ValueError, match="sensor_width_mm"):
        Camera("x", 10, 10, 60.0, sensor_width_mm=0.0)
    with pytest.raises(ValueError, match="name"):
        Camera("", 10, 10, 60.0)
    with pytest.raises(ValueError, match="source"):
        camera_for_image(3840, 2160, source=5)
    with pytest.raises(ValueError, match="image_width"):
        get_camera("dji_mavic_4k").gsd(10.0, image_width=-640)
