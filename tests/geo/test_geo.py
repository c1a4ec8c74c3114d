"""Tests for maritime_sod.geo: pixel <-> sea plane <-> WGS84, GSD at oblique views, box GSD, CameraPose.

Expected values are derived by hand in each test (pinhole camera, flat sea, first-order ellipsoid geodesy), not
taken from the code under test.
"""
import math

import numpy as np
import pytest
import torch

from maritime_sod.geo import (
    CameraPose,
    box_gsd,
    enu_to_latlon,
    ground_sample_distance,
    ground_to_pixel,
    latlon_to_enu,
    latlon_to_pixel,
    pixel_to_ground,
    pixel_to_latlon,
)
from maritime_sod.tiling.camera import Camera, gsd

W, H, HFOV = 3840, 2160, 65.0  # DJI Mavic 4K frame (thesis Table 3.1)
ALT = 100.0
CAM = dict(width=W, height=H, hfov_deg=HFOV)
T = math.tan(math.radians(HFOV) / 2)  # tan(hfov / 2)
TV = T * H / W  # tan(vfov / 2), square pixels
F = (W / 2) / T  # focal length in px
LAT0, LON0 = 63.4305, 10.3951  # Trondheim harbour

# WGS84, written out here independently of the module.
A_WGS, F_WGS = 6378137.0, 1 / 298.257223563
E2_WGS = F_WGS * (2 - F_WGS)


def radii(lat_deg):
    """WGS84 meridional (M) and prime-vertical (N) radii of curvature at a latitude."""
    s2 = math.sin(math.radians(lat_deg)) ** 2
    n = A_WGS / math.sqrt(1 - E2_WGS * s2)
    m = A_WGS * (1 - E2_WGS) / (1 - E2_WGS * s2) ** 1.5
    return m, n


def first_order_latlon(east, north, lat0=LAT0, lon0=LON0):
    """Latitude/longitude of a point east/north of (lat0, lon0), first order: dlat = n / M, dlon = e / (N cos)."""
    m, n = radii(lat0)
    lat = lat0 + np.degrees(np.asarray(north) / m)
    lon = lon0 + np.degrees(np.asarray(east) / (n * math.cos(math.radians(lat0))))
    return lat, lon


def haversine_m(lat1, lon1, lat2, lon2, r=6371008.8):
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dp, dl = p2 - p1, np.radians(np.asarray(lon2) - np.asarray(lon1))
    s = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * r * np.arcsin(np.sqrt(s))


def rotate_cw(east, north, yaw_deg):
    """A ground vector turned clockwise (seen from above) by yaw: what a heading change does to the footprint."""
    s, c = math.sin(math.radians(yaw_deg)), math.cos(math.radians(yaw_deg))
    return east * c + north * s, -east * s + north * c


# ------------------------------------------------------------------------------------------------ nadir closed forms


def test_nadir_centre_edges_and_corners():
    e, n = pixel_to_ground(W / 2, H / 2, **CAM, altitude_m=ALT)
    assert (e, n) == (0.0, 0.0)
    # Right edge centre: east = h tan(hfov / 2); top edge centre: north = h tan(vfov / 2).
    e, n = pixel_to_ground(W, H / 2, **CAM, altitude_m=ALT)
    assert e == pytest.approx(ALT * T, rel=1e-12) and n == pytest.approx(0.0, abs=1e-12)
    e, n = pixel_to_ground(W / 2, 0.0, **CAM, altitude_m=ALT)
    assert e == pytest.approx(0.0, abs=1e-12) and n == pytest.approx(ALT * TV, rel=1e-12)
    # Top-left corner of the image: west and north.
    e, n = pixel_to_ground(0.0, 0.0, **CAM, altitude_m=ALT)
    assert (e, n) == (pytest.approx(-ALT * T, rel=1e-12), pytest.approx(ALT * TV, rel=1e-12))
    # Bottom edge: south.
    e, n = pixel_to_ground(W / 2, H, **CAM, altitude_m=ALT)
    assert n == pytest.approx(-ALT * TV, rel=1e-12)


def test_pixel_centre_convention_is_continuous_top_left_origin():
    # Pixel column W/2 - 1 has its centre at u = W/2 - 0.5: half a nadir GSD west of the nadir point.
    g = 2 * ALT * T / W
    e, n = pixel_to_ground(W / 2 - 1 + 0.5, H / 2 - 1 + 0.5, **CAM, altitude_m=ALT)
    assert e == pytest.approx(-0.5 * g, rel=1e-9) and n == pytest.approx(0.5 * g, rel=1e-9)


def test_nadir_yaw_turns_the_footprint_clockwise():
    # yaw 90: image top points east, right edge points south; yaw 180: top south; yaw -90: top west.
    top = (W / 2, 0.0)
    right = (W, H / 2)
    e, n = pixel_to_ground(*top, **CAM, altitude_m=ALT, yaw_deg=90.0)
    assert (e, n) == (pytest.approx(ALT * TV, rel=1e-12), pytest.approx(0.0, abs=1e-12))
    e, n = pixel_to_ground(*right, **CAM, altitude_m=ALT, yaw_deg=90.0)
    assert (e, n) == (pytest.approx(0.0, abs=1e-12), pytest.approx(-ALT * T, rel=1e-12))
    e, n = pixel_to_ground(*top, **CAM, altitude_m=ALT, yaw_deg=180.0)
    assert n == pytest.approx(-ALT * TV, rel=1e-12)
    e, n = pixel_to_ground(*top, **CAM, altitude_m=ALT, yaw_deg=-90.0)
    assert e == pytest.approx(-ALT * TV, rel=1e-12)
    # Any yaw: the yaw-0 ground point turned clockwise by yaw.
    u = np.array([0.0, 100.5, 2000.0, 3839.5])
    v = np.array([5.0, 2100.0, 1080.0, 0.5])
    e0, n0 = -ALT * T + u * ALT / F, ALT * TV - v * ALT / F  # hand: east = h (u - W/2) / f, north = -h (v - H/2) / f
    for yaw in (37.0, -123.4, 250.0):
        e, n = pixel_to_ground(u, v, **CAM, altitude_m=ALT, yaw_deg=yaw)
        er, nr = rotate_cw(e0, n0, yaw)
        np.testing.assert_allclose(e, er, atol=1e-9)
        np.testing.assert_allclose(n, nr, atol=1e-9)


def test_roll_at_nadir_acts_like_yaw():
    u = np.array([10.0, 3000.0])
    v = np.array([2000.0, 300.0])
    e1, n1 = pixel_to_ground(u, v, **CAM, altitude_m=ALT, roll_deg=20.0)
    e2, n2 = pixel_to_ground(u, v, **CAM, altitude_m=ALT, yaw_deg=20.0)
    np.testing.assert_allclose(e1, e2, atol=1e-9)
    np.testing.assert_allclose(n1, n2, atol=1e-9)


# ----------------------------------------------------------------------------------------------- oblique closed forms


@pytest.mark.parametrize("yaw", [0.0, 30.0, -135.0])
def test_pitch_minus_45_centre_and_edges(yaw):
    # Centre ray 45 degrees below the horizon: it meets the sea h ahead in the yaw direction.
    e, n = pixel_to_ground(W / 2, H / 2, **CAM, altitude_m=ALT, pitch_deg=-45.0, yaw_deg=yaw)
    assert e == pytest.approx(ALT * math.sin(math.radians(yaw)), abs=1e-9)
    assert n == pytest.approx(ALT * math.cos(math.radians(yaw)), abs=1e-9)
    # Top / bottom edge centres: vfov / 2 above / below the axis, i.e. 45 +- vfov/2 from the vertical.
    half_v = math.degrees(math.atan(TV))
    for v, angle in ((0.0, 45 + half_v), (float(H), 45 - half_v)):
        e, n = pixel_to_ground(W / 2, v, **CAM, altitude_m=ALT, pitch_deg=-45.0, yaw_deg=yaw)
        assert math.hypot(e, n) == pytest.approx(ALT * math.tan(math.radians(angle)), rel=1e-12)
        assert math.degrees(math.atan2(e, n)) % 360 == pytest.approx(yaw % 360, abs=1e-9)


def test_pitch_minus_45_whole_image_hand_formula():
    # Yaw 0, pitch -45: forward = (north 1, down 1)/sqrt2, image-down = (north -1, down 1)/sqrt2, right = east.
    # The ray (1, a, b) then has north (1 - b)/sqrt2, east a, down (1 + b)/sqrt2, so it meets the sea at
    # north = h (1 - b) / (1 + b), east = h sqrt2 a / (1 + b).
    rng = np.random.default_rng(0)
    u, v = rng.uniform(0, W, 50), rng.uniform(0, H, 50)
    a, b = (u - W / 2) / F, (v - H / 2) / F
    e, n = pixel_to_ground(u, v, **CAM, altitude_m=ALT, pitch_deg=-45.0)
    np.testing.assert_allclose(n, ALT * (1 - b) / (1 + b), rtol=1e-12)
    np.testing.assert_allclose(e, ALT * math.sqrt(2) * a / (1 + b), rtol=1e-12, atol=1e-9)


def test_other_pitches():
    # pitch -30: the centre lies h / tan(30) ahead; pitch 0: the bottom edge centre h / tan(vfov/2) ahead.
    e, n = pixel_to_ground(W / 2, H / 2, **CAM, altitude_m=ALT, pitch_deg=-30.0)
    assert n == pytest.approx(ALT / math.tan(math.radians(30)), rel=1e-12) and abs(e) < 1e-9
    e, n = pixel_to_ground(W / 2, H, **CAM, altitude_m=ALT, pitch_deg=0.0)
    assert n == pytest.approx(ALT / TV, rel=1e-12)


def test_positive_roll_turns_the_right_side_down():
    # Level camera looking north, rolled 30 deg: the right edge centre ray (1, tan(hfov/2), 0) gets a downward
    # component T sin30 and an east component T cos30: it meets the sea h / (T sin30) north, h cos30/sin30 east.
    e, n = pixel_to_ground(W, H / 2, **CAM, altitude_m=ALT, pitch_deg=0.0, roll_deg=30.0)
    assert n == pytest.approx(ALT / (T * 0.5), rel=1e-12)
    assert e == pytest.approx(ALT * math.sqrt(3), rel=1e-12)
    # ...and the left side went up, above the horizon.
    with pytest.raises(ValueError, match="above the horizon"):
        pixel_to_ground(0.0, H / 2, **CAM, altitude_m=ALT, pitch_deg=0.0, roll_deg=30.0)


# ---------------------------------------------------------------------------------------------------- round trips


def _random_poses(rng, k):
    for _ in range(k):
        yield dict(
            altitude_m=float(rng.uniform(10, 500)),
            yaw_deg=float(rng.uniform(-180, 180)),
            pitch_deg=float(rng.uniform(-90, -20)),
            roll_deg=float(rng.uniform(-15, 15)),
        )


def test_pixel_ground_pixel_round_trip_random_poses():
    rng = np.random.default_rng(1)
    checked = 0
    for pose in _random_poses(rng, 40):
        u, v = rng.uniform(0, W, 200), rng.uniform(0, H, 200)
        e, n = pixel_to_ground(u, v, **CAM, **pose, above_horizon="nan")
        ok = np.isfinite(e) & (np.hypot(e, n) < 50 * pose["altitude_m"])  # drop near-horizon grazing rays
        u2, v2 = ground_to_pixel(e[ok], n[ok], **CAM, **pose)
        assert np.abs(u2 - u[ok]).max() < 0.01 and np.abs(v2 - v[ok]).max() < 0.01
        checked += int(ok.sum())
    assert checked > 4000


def test_round_trip_float32_tensors():
    u = torch.tensor([0.5, 1919.5, 3839.5, 100.0])
    v = torch.tensor([2159.5, 1080.0, 1500.0, 700.0])
    pose = dict(altitude_m=80.0, yaw_deg=200.0, pitch_deg=-50.0, roll_deg=5.0)
    e, n = pixel_to_ground(u, v, **CAM, **pose)
    assert e.dtype == torch.float32 and n.dtype == torch.float32
    u2, v2 = ground_to_pixel(e, n, **CAM, **pose)
    assert (u2 - u).abs().max() < 0.01 and (v2 - v).abs().max() < 0.01


# -------------------------------------------------------------------------------------------- georeferencing error


def _georef_errors(pitch):
    """Pixels whose sea points are derived by hand, turned into true lat/lon, then georeferenced by the module."""
    u, v = np.meshgrid(np.linspace(0.5, W - 0.5, 7), np.linspace(0.5, H - 0.5, 5))
    u, v = u.ravel(), v.ravel()
    a, b = (u - W / 2) / F, (v - H / 2) / F
    if pitch == -90.0:
        east, north = ALT * a, -ALT * b
    else:  # pitch -45, hand formula of test_pitch_minus_45_whole_image_hand_formula
        east, north = ALT * math.sqrt(2) * a / (1 + b), ALT * (1 - b) / (1 + b)
    lat_true, lon_true = first_order_latlon(east, north)
    kw = dict(**CAM, latitude=LAT0, longitude=LON0, altitude_m=ALT, pitch_deg=pitch)
    lat, lon = pixel_to_latlon(u, v, **kw)
    err = haversine_m(lat, lon, lat_true, lon_true)
    # And the other way: the known lat/lon projected to a pixel and georeferenced back.
    u2, v2 = latlon_to_pixel(lat_true, lon_true, **kw)
    lat2, lon2 = pixel_to_latlon(u2, v2, **kw)
    return err, haversine_m(lat2, lon2, lat_true, lon_true), np.hypot(east, north).max()


def test_georeferencing_error_at_nadir():
    err, round_trip, dmax = _georef_errors(-90.0)
    assert dmax > 70  # the corners are 73 m out
    assert err.max() <= 0.005 * ALT
    # The first-order truth itself is off by ~ d^2 tan(lat) / (2 R) ~ 2 mm at 73 m: the module does better.
    assert err.max() < 0.01
    assert round_trip.max() < 1e-6


def test_georeferencing_error_at_pitch_minus_45():
    err, round_trip, dmax = _georef_errors(-45.0)
    assert dmax > 250
    assert err.max() <= 0.01 * ALT
    assert err.max() < 0.05  # second-order terms of the first-order truth at ~300 m
    assert round_trip.max() < 1e-6


def test_georeferencing_with_yaw_moves_points_to_the_heading():
    # Nadir, yaw 90: the top edge centre is h tan(vfov/2) due east of the drone.
    kw = dict(**CAM, latitude=LAT0, longitude=LON0, altitude_m=ALT, yaw_deg=90.0)
    lat, lon = pixel_to_latlon(W / 2, 0.0, **kw)
    lat_t, lon_t = first_order_latlon(ALT * TV, 0.0)
    assert haversine_m(lat, lon, lat_t, lon_t) < 1e-3
    # Due east the local radius of curvature is N: a haversine on that sphere gives back the distance.
    assert haversine_m(LAT0, LON0, lat, lon, r=radii(LAT0)[1]) == pytest.approx(ALT * TV, rel=1e-6)


# --------------------------------------------------------------------------------------------- enu <-> lat/lon


def test_enu_to_latlon_due_east_exact_geometry():
    # The tangent-plane point e metres east keeps the ECEF z of the origin and is sqrt(p0^2 + e^2) from the axis,
    # p0 = N cos(lat0): its longitude is lon0 + atan(e / p0) exactly; its latitude drops by e^2 tan(lat0) / (2 N)
    # metres (second order: the tangent plane leaves the parallel).
    m, n = radii(LAT0)
    p0 = n * math.cos(math.radians(LAT0))
    for e in (300.0, 1000.0, -1000.0):
        lat, lon = enu_to_latlon(e, 0.0, LAT0, LON0)
        assert lon == pytest.approx(LON0 + math.degrees(math.atan(e / p0)), abs=1e-12)
        drop_m = math.radians(lat - LAT0) * m
        assert drop_m == pytest.approx(-e * e * math.tan(math.radians(LAT0)) / (2 * n), abs=1e-5)


def test_enu_to_latlon_due_north_at_equator():
    m0, _ = radii(0.0)  # a (1 - e^2)
    lat, lon = enu_to_latlon(0.0, 1000.0, 0.0, 25.0)
    assert math.radians(lat) * m0 == pytest.approx(1000.0, abs=1e-3)
    assert lon == pytest.approx(25.0, abs=1e-12)


def test_enu_latlon_round_trip_and_antimeridian():
    rng = np.random.default_rng(2)
    e, n = rng.uniform(-3000, 3000, 500), rng.uniform(-3000, 3000, 500)
    lat, lon = enu_to_latlon(e, n, LAT0, LON0)
    e2, n2 = latlon_to_enu(lat, lon, LAT0, LON0)
    assert np.abs(e2 - e).max() < 1e-6 and np.abs(n2 - n).max() < 1e-6
    # 100 m east of a point 1 m west of the antimeridian: across it, longitude near -180.
    lon0 = 180.0 - math.degrees(1.0 / A_WGS)
    lat, lon = enu_to_latlon(100.0, 0.0, 0.0, lon0)
    assert -180.0 < lon < -179.999
    e2, n2 = latlon_to_enu(lat, lon, 0.0, lon0)
    assert e2 == pytest.approx(100.0, abs=1e-6) and n2 == pytest.approx(0.0, abs=1e-6)


def test_latlon_to_enu_matches_first_order_near_origin():
    lat, lon = first_order_latlon(40.0, -25.0)
    e, n = latlon_to_enu(lat, lon, LAT0, LON0)
    assert e == pytest.approx(40.0, abs=1e-3) and n == pytest.approx(-25.0, abs=1e-3)


# ------------------------------------------------------------------------------------------------------------ GSD


def test_gsd_at_nadir_is_the_nadir_formula_everywhere():
    rng = np.random.default_rng(3)
    u, v = rng.uniform(0, W, 100), rng.uniform(0, H, 100)
    g = ground_sample_distance(u, v, **CAM, altitude_m=ALT)
    assert np.all(g == gsd(ALT, HFOV, W))  # bit-identical to maritime_sod.tiling.camera.gsd
    assert g[0] == pytest.approx(2 * ALT * T / W, rel=1e-14)
    # Heading does not matter; nor, at nadir, does roll (a rotation of the image about the vertical).
    g2 = ground_sample_distance(u, v, **CAM, altitude_m=ALT, yaw_deg=77.0, roll_deg=12.0)
    np.testing.assert_allclose(g2, g, rtol=1e-12)


def test_gsd_at_pitch_minus_45_centre_closed_form():
    # Range sqrt2 h; one pixel spans range / f across, range / (f cos45) along: sqrt of the product = h/f 2^(3/4).
    g = ground_sample_distance(W / 2, H / 2, **CAM, altitude_m=ALT, pitch_deg=-45.0)
    assert g == pytest.approx(ALT / F * 2**0.75, rel=1e-12)


@pytest.mark.parametrize("pitch", [-60.0, -45.0, -30.0])
def test_gsd_grows_with_distance_and_is_constant_along_rows(pitch):
    v = np.linspace(H, 0, 50)  # bottom (near) to top (far)
    g = ground_sample_distance(np.full_like(v, W / 2), v, **CAM, altitude_m=ALT, pitch_deg=pitch)
    assert np.all(np.diff(g) > 0)
    # Image centre: down component of the ray sin|pitch|, GSD = (h / f) / sin|pitch|^1.5 > the nadir GSD.
    centre = ground_sample_distance(W / 2, H / 2, **CAM, altitude_m=ALT, pitch_deg=pitch)
    assert centre == pytest.approx(ALT / F / math.sin(math.radians(-pitch)) ** 1.5, rel=1e-12)
    assert centre > gsd(ALT, HFOV, W)
    # Roll 0: the down component of the ray (1, a, b) does not depend on a, so a row has one GSD.
    row = ground_sample_distance(np.linspace(0, W, 9), 500.0, **CAM, altitude_m=ALT, pitch_deg=pitch)
    np.testing.assert_allclose(row, row[0], rtol=1e-12)


def test_gsd_is_sqrt_det_jacobian_on_random_poses():
    rng = np.random.default_rng(4)
    step = 1e-3
    for pose in _random_poses(rng, 10):
        u, v = rng.uniform(0, W, 20), rng.uniform(H / 2, H, 20)
        g = ground_sample_distance(u, v, **CAM, **{k: pose[k] for k in ("altitude_m", "pitch_deg", "roll_deg")})
        e_u1, n_u1 = pixel_to_ground(u + step, v, **CAM, **pose)
        e_u0, n_u0 = pixel_to_ground(u - step, v, **CAM, **pose)
        e_v1, n_v1 = pixel_to_ground(u, v + step, **CAM, **pose)
        e_v0, n_v0 = pixel_to_ground(u, v - step, **CAM, **pose)
        det = ((e_u1 - e_u0) * (n_v1 - n_v0) - (n_u1 - n_u0) * (e_v1 - e_v0)) / (2 * step) ** 2
        np.testing.assert_allclose(g, np.sqrt(np.abs(det)), rtol=1e-5)


def test_box_gsd():
    boxes = torch.tensor([[1900.0, 1000.0, 1940.0, 1160.0], [0.0, 0.0, 10.0, 20.0], [3830.0, 2150.0, 3840.0, 2160.0]])
    kw = dict(**CAM, altitude_m=ALT, pitch_deg=-45.0)
    g = box_gsd(boxes, **kw)
    assert g.shape == (3,) and g.dtype == torch.float32
    cu, cv = np.array([1920.0, 5.0, 3835.0]), np.array([1080.0, 10.0, 2155.0])
    np.testing.assert_allclose(g.numpy(), ground_sample_distance(cu, cv, **kw), rtol=1e-6)
    assert float(g[0]) == pytest.approx(ALT / F * 2**0.75, rel=1e-6)
    # Nadir: the nadir formula for every box; float64 boxes stay float64.
    g = box_gsd(boxes.double(), **CAM, altitude_m=ALT)
    assert g.dtype == torch.float64 and torch.all(g == gsd(ALT, HFOV, W))
    # Half boxes are computed and returned in float32; empty boxes give an empty result.
    assert box_gsd(boxes.half(), **kw).dtype == torch.float32
    empty = box_gsd(torch.zeros(0, 4), **kw)
    assert empty.shape == (0,) and empty.dtype == torch.float32


def test_box_gsd_above_horizon_is_nan_by_default_and_raises_on_request():
    # Pitch -10: the horizon is 10 deg above the centre, inside the frame (vfov/2 = 19.8 deg).
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [1900.0, 1900.0, 1940.0, 2000.0]])
    g = box_gsd(boxes, **CAM, altitude_m=ALT, pitch_deg=-10.0)
    assert math.isnan(float(g[0])) and math.isfinite(float(g[1]))
    with pytest.raises(ValueError, match=r"1 of 2 box centre\(s\) lie at or above the horizon.*index \(0,\)"):
        box_gsd(boxes, **CAM, altitude_m=ALT, pitch_deg=-10.0, above_horizon="raise")


def test_box_gsd_on_every_device_without_host_sync(device):
    boxes = torch.tensor([[1900.0, 1000.0, 1940.0, 1160.0]], device=device)
    if device.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.set_sync_debug_mode("error")  # any device-to-host synchronisation raises
    try:
        g = box_gsd(boxes, **CAM, altitude_m=ALT, pitch_deg=-45.0)
    finally:
        if device.type == "cuda":
            torch.cuda.set_sync_debug_mode("default")
    assert g.device == boxes.device
    assert float(g[0]) == pytest.approx(ALT / F * 2**0.75, rel=1e-6)


def test_box_gsd_rejects_bad_boxes():
    with pytest.raises(ValueError, match=r"boxes: expected a Tensor\[N, 4\], got shape \(3,\)"):
        box_gsd(torch.zeros(3), **CAM, altitude_m=ALT)
    with pytest.raises(ValueError, match="boxes: expected a floating dtype, got torch.int64"):
        box_gsd(torch.zeros(2, 4, dtype=torch.long), **CAM, altitude_m=ALT)
    with pytest.raises(ValueError, match="boxes: expected a Tensor"):
        box_gsd(np.zeros((2, 4)), **CAM, altitude_m=ALT)


# ----------------------------------------------------------------------------------------------------- array kinds


def test_kinds_shapes_and_broadcasting():
    e, n = pixel_to_ground(100, 200, **CAM, altitude_m=ALT)
    assert type(e) is float and type(n) is float
    e, n = pixel_to_ground([100.0, 200.0], 300.0, **CAM, altitude_m=ALT)
    assert isinstance(e, np.ndarray) and e.shape == (2,) and e.dtype == np.float64
    e, n = pixel_to_ground(np.arange(6, dtype=np.float32).reshape(2, 3), np.zeros((2, 1)), **CAM, altitude_m=ALT)
    assert e.shape == (2, 3) and e.dtype == np.float64  # float32 with float64 promotes
    e, n = pixel_to_ground(torch.arange(4), torch.tensor(5.0, dtype=torch.float64), **CAM, altitude_m=ALT)
    assert e.dtype == torch.float64 and e.shape == (4,)
    e, _ = pixel_to_ground(torch.arange(4), 0, **CAM, altitude_m=ALT)
    assert e.dtype == torch.get_default_dtype()
    lat, lon = pixel_to_latlon(torch.tensor([1.0]), torch.tensor([2.0]), **CAM, latitude=LAT0, longitude=LON0,
                               altitude_m=ALT)  # fmt: skip
    assert lat.dtype == torch.float64 and lon.dtype == torch.float64  # float32 cannot hold lat/lon to a metre
    with pytest.raises(ValueError, match=r"u, v: expected shapes that broadcast, got u \(2,\), v \(3,\)"):
        pixel_to_ground(np.zeros(2), np.zeros(3), **CAM, altitude_m=ALT)
    with pytest.raises(ValueError, match="u: expected a number, a numpy array or a torch tensor, got str"):
        pixel_to_ground("1", 2.0, **CAM, altitude_m=ALT)
    with pytest.raises(ValueError, match="v: expected a real-valued tensor, got dtype torch.bool"):
        pixel_to_ground(1.0, torch.tensor([True]), **CAM, altitude_m=ALT)


def test_empty_inputs():
    kw = dict(**CAM, altitude_m=ALT, pitch_deg=-45.0)
    for e, n in (
        pixel_to_ground(np.zeros(0), np.zeros(0), **kw),
        ground_to_pixel(np.zeros(0), np.zeros(0), **kw),
        enu_to_latlon(np.zeros(0), np.zeros(0), LAT0, LON0),
        latlon_to_enu(np.zeros(0), np.zeros(0), LAT0, LON0),
        pixel_to_latlon(np.zeros(0), np.zeros(0), **kw, latitude=LAT0, longitude=LON0),
        latlon_to_pixel(np.zeros(0), np.zeros(0), **kw, latitude=LAT0, longitude=LON0),
    ):
        assert e.shape == (0,) and n.shape == (0,)
    e, n = pixel_to_ground(torch.zeros(0, 2), torch.zeros(0, 2), **kw)
    assert isinstance(e, torch.Tensor) and e.shape == (0, 2)
    assert ground_sample_distance(torch.zeros(0), torch.zeros(0), **kw).shape == (0,)


def test_autograd_flows():
    u = torch.tensor([3000.0], dtype=torch.float64, requires_grad=True)
    e, _ = pixel_to_ground(u, torch.tensor([1080.0], dtype=torch.float64), **CAM, altitude_m=ALT)
    e.sum().backward()
    assert float(u.grad) == pytest.approx(ALT / F, rel=1e-12)  # nadir: d east / d u = GSD


# ------------------------------------------------------------------------------------------- horizon / behind camera


def test_above_horizon_raise_names_the_pixels_and_nan_masks_them():
    u = np.array([1920.0, 1920.0, 10.0])
    v = np.array([2100.0, 0.0, 5.0])  # pitch -10: the top rows look above the horizon
    kw = dict(**CAM, altitude_m=ALT, pitch_deg=-10.0)
    with pytest.raises(ValueError, match=r"u, v: 2 of 3 pixel\(s\) look at or above the horizon.*pitch_deg=-10"
                                         r".*index \(1,\) \(u=1920 v=0\); index \(2,\) \(u=10 v=5\)"
                                         r".*above_horizon='nan'"):  # fmt: skip
        pixel_to_ground(u, v, **kw)
    e, n = pixel_to_ground(u, v, **kw, above_horizon="nan")
    assert np.isfinite(e[0]) and np.isnan(e[1:]).all() and np.isnan(n[1:]).all()
    lat, lon = pixel_to_latlon(u, v, **kw, latitude=LAT0, longitude=LON0, above_horizon="nan")
    assert np.isfinite(lat[0]) and np.isnan(lat[1:]).all() and np.isnan(lon[1:]).all()
    g = ground_sample_distance(u, v, **kw, above_horizon="nan")
    assert np.isfinite(g[0]) and np.isnan(g[1:]).all()
    # The exact horizon (pitch 0, centre row) counts as above it.
    with pytest.raises(ValueError, match=r"u, v: pixel\(s\) look at or above the horizon.*\(u=1920 v=1080\)"):
        pixel_to_ground(W / 2, H / 2, **CAM, altitude_m=ALT, pitch_deg=0.0)


def test_positive_pitch_error_hints_at_the_dji_convention():
    with pytest.raises(ValueError, match="did you mean -90"):
        pixel_to_ground(W / 2, H / 2, **CAM, altitude_m=ALT, pitch_deg=90.0)


def test_behind_camera():
    kw = dict(**CAM, altitude_m=ALT, pitch_deg=-30.0)  # looking north: points far south are behind it
    with pytest.raises(ValueError, match=r"east_m, north_m: 1 of 2 ground point\(s\) lie behind the camera"
                                         r".*index \(1,\) \(east_m=0 north_m=-500\).*behind_camera='nan'"):  # fmt: skip
        ground_to_pixel(np.array([0.0, 0.0]), np.array([50.0, -500.0]), **kw)
    u, v = ground_to_pixel(np.array([0.0, 0.0]), np.array([50.0, -500.0]), **kw, behind_camera="nan")
    assert np.isfinite(u[0]) and np.isnan(u[1]) and np.isnan(v[1])
    lat, lon = first_order_latlon(0.0, -500.0)
    with pytest.raises(ValueError, match=r"lat, lon: point\(s\) lie behind the camera"):
        latlon_to_pixel(lat, lon, **kw, latitude=LAT0, longitude=LON0)


def test_nonfinite_coordinates():
    with pytest.raises(ValueError, match=r"v: expected finite values, got nan at index \(1,\)"):
        pixel_to_ground(np.zeros(2), np.array([1.0, np.nan]), **CAM, altitude_m=ALT)
    e, _ = pixel_to_ground(np.zeros(2), np.array([1.0, np.nan]), **CAM, altitude_m=ALT, above_horizon="nan")
    assert np.isfinite(e[0]) and np.isnan(e[1])
    with pytest.raises(ValueError, match="east_m: expected finite values, got inf"):
        ground_to_pixel(math.inf, 0.0, **CAM, altitude_m=ALT)


# -------------------------------------------------------------------------------------------------- bad arguments


@pytest.mark.parametrize(
    "override, match",
    [
        (dict(altitude_m=0.0), r"altitude_m: expected a positive finite number \(metres above the sea\), got 0.0"),
        (dict(altitude_m=-5), "altitude_m: expected a positive finite number.*got -5"),
        (dict(altitude_m=math.nan), "altitude_m: expected a positive finite number.*got nan"),
        (dict(hfov_deg=0.0), r"hfov_deg: expected a field of view in degrees in \(0, 180\), got 0.0"),
        (dict(hfov_deg=180), r"hfov_deg: expected .* in \(0, 180\), got 180"),
        (dict(hfov_deg=math.inf), "hfov_deg: expected .*got inf"),
        (dict(width=0), r"width: expected a positive int \(pixels\), got 0"),
        (dict(height=1080.0), r"height: expected a positive int \(pixels\), got 1080.0"),
        (dict(pitch_deg=-100.0), r"pitch_deg: expected degrees \(0 = horizon, -90 = straight down\) in \[-90, 90\]"),
        (dict(pitch_deg=math.nan), "pitch_deg: expected degrees.*got nan"),
        (dict(yaw_deg=math.inf), "yaw_deg: expected a finite number, got inf"),
        (dict(roll_deg="5"), r"roll_deg: expected degrees in \[-180, 180\], got '5'"),
        (dict(above_horizon="clip"), r"above_horizon: expected one of \['raise', 'nan'\], got 'clip'"),
    ],
)
def test_bad_arguments(override, match):
    kw = dict(**CAM, altitude_m=ALT, yaw_deg=0.0, pitch_deg=-90.0, roll_deg=0.0, above_horizon="raise")
    kw.update(override)
    with pytest.raises(ValueError, match=match):
        pixel_to_ground(1.0, 1.0, **kw)


def test_bad_latlon_arguments():
    with pytest.raises(ValueError, match=r"lat0: expected a latitude in degrees in \[-90, 90\], got 91"):
        enu_to_latlon(0.0, 0.0, 91, 0.0)
    with pytest.raises(ValueError, match=r"longitude: expected a longitude in degrees in \[-180, 180\], got 200"):
        pixel_to_latlon(1.0, 1.0, **CAM, latitude=0.0, longitude=200, altitude_m=ALT)
    with pytest.raises(ValueError, match=r"lat: expected latitudes .*\[-90, 90\], got 100.0 at index \(1,\) "
                                         r"\(latitude and longitude swapped\?\)"):  # fmt: skip
        latlon_to_enu(np.array([63.0, 100.0]), np.array([10.0, 63.0]), 63.0, 10.0)
    with pytest.raises(ValueError, match="behind_camera: expected one of"):
        ground_to_pixel(0.0, 0.0, **CAM, altitude_m=ALT, behind_camera="drop")


# ---------------------------------------------------------------------------------------------------- CameraPose


def test_camera_pose_methods_match_the_functions():
    pose = CameraPose(LAT0, LON0, 120.0, yaw_deg=45.0, pitch_deg=-60.0, roll_deg=2.0)
    kw = dict(**CAM, altitude_m=120.0, yaw_deg=45.0, pitch_deg=-60.0, roll_deg=2.0)
    u, v = np.array([10.0, 1920.0]), np.array([2000.0, 1500.0])
    np.testing.assert_array_equal(pose.pixel_to_ground(u, v, "dji_mavic_4k"), pixel_to_ground(u, v, **kw))
    ll = pose.pixel_to_latlon(u, v, "dji_mavic_4k")
    np.testing.assert_array_equal(ll, pixel_to_latlon(u, v, **kw, latitude=LAT0, longitude=LON0))
    np.testing.assert_allclose(pose.latlon_to_pixel(*ll, "dji_mavic_4k"), (u, v), atol=1e-6)
    e, n = pose.pixel_to_ground(u, v, "dji_mavic_4k")
    np.testing.assert_allclose(pose.ground_to_pixel(e, n, "dji_mavic_4k"), (u, v), atol=1e-6)
    np.testing.assert_array_equal(
        pose.ground_sample_distance(u, v, "dji_mavic_4k"), ground_sample_distance(u, v, **kw)
    )
    boxes = torch.tensor([[0.0, 1990.0, 20.0, 2010.0]])
    assert torch.equal(pose.box_gsd(boxes, "dji_mavic_4k"), box_gsd(boxes, **kw))


def test_camera_pose_resized_image_and_camera_object():
    pose = CameraPose(LAT0, LON0, ALT)
    # A 1920x1080 version of the 4K frame covers the same ground: its right edge centre is still h tan(hfov/2) east.
    e, n = pose.pixel_to_ground(1920.0, 540.0, "dji_mavic_4k", size=(1920, 1080))
    assert e == pytest.approx(ALT * T, rel=1e-12)
    cam = Camera("test_cam", 1000, 500, 90.0)
    e, n = pose.pixel_to_ground(1000.0, 0.0, cam)
    assert (e, n) == (pytest.approx(ALT, rel=1e-12), pytest.approx(ALT / 2, rel=1e-12))
    with pytest.raises(ValueError, match="name: expected one of"):
        pose.pixel_to_ground(0.0, 0.0, "no_such_camera")
    with pytest.raises(ValueError, match=r"size: expected None or \(width, height\), got 1920"):
        pose.pixel_to_ground(0.0, 0.0, "dji_mavic_4k", size=1920)


def test_camera_pose_validation_and_docstring_example():
    pose = CameraPose(63.43, 10.39, 100.0, yaw_deg=90.0)
    e, n = pose.pixel_to_ground(3840.0, 1080.0, "dji_mavic_4k")  # right edge at nadir heading east: south
    assert e == pytest.approx(0.0, abs=1e-9) and n == pytest.approx(-100 * T, rel=1e-12)
    assert pose.pitch_deg == -90.0 and isinstance(pose.altitude_m, float)
    with pytest.raises(ValueError, match="altitude_m: expected a positive finite number"):
        CameraPose(0.0, 0.0, -1.0)
    with pytest.raises(ValueError, match=r"latitude: expected a latitude in degrees in \[-90, 90\], got 95"):
        CameraPose(95, 0.0, 10.0)
    with pytest.raises(ValueError, match="pitch_deg: expected degrees"):
        CameraPose(0.0, 0.0, 10.0, pitch_deg=-91.0)
    with pytest.raises(Exception):  # frozen
        pose.altitude_m = 5.0  # type: ignore[misc]


def test_range_gsd_is_the_cross_line_of_sight_scale():
    """kind="range": altitude / (f * d_down), the metres one pixel spans across the line of sight at the pixel's
    distance; equal to the area GSD at nadir, and at the centre of a -45 deg frame (d_down = sin 45 for the
    unnormalised ray (1, 0, 0) rotated: the ray's down component is 1 / sqrt(2) of its unit length, and the
    distance to the sea is h * sqrt(2)) it is h * sqrt(2) / f."""
    import math as _m

    from maritime_sod.geo import box_gsd, ground_sample_distance

    w, h, hfov, alt = 3840, 2160, 65.0, 100.0
    f = (w / 2) / _m.tan(_m.radians(hfov / 2))
    nadir = ground_sample_distance(1000.0, 500.0, width=w, height=h, hfov_deg=hfov, altitude_m=alt, kind="range")
    assert nadir == pytest.approx(2 * alt * _m.tan(_m.radians(hfov / 2)) / w, rel=1e-12)
    centre = ground_sample_distance(w / 2, h / 2, width=w, height=h, hfov_deg=hfov, altitude_m=alt, pitch_deg=-45.0,
                                    kind="range")
    assert centre == pytest.approx(alt * _m.sqrt(2) / f, rel=1e-9)
    area = ground_sample_distance(w / 2, h / 2, width=w, height=h, hfov_deg=hfov, altitude_m=alt, pitch_deg=-45.0)
    assert area == pytest.approx(centre * 2 ** 0.25, rel=1e-9)  # area = range / sqrt(d_down), d_down = 2^-0.5
    b = torch.tensor([[w / 2 - 5, h / 2 - 5, w / 2 + 5, h / 2 + 5]])
    assert float(box_gsd(b, width=w, height=h, hfov_deg=hfov, altitude_m=alt, pitch_deg=-45.0, kind="range")[0]) \
        == pytest.approx(centre, rel=1e-6)
    with pytest.raises(ValueError, match="kind: expected one of"):
        ground_sample_distance(0.0, 0.0, width=w, height=h, hfov_deg=hfov, altitude_m=alt, kind="volume")
