"""maritime_sod.data.synthetic.flight: planning, determinism, persistent drifting objects, a sea that moves with
the camera, truth boxes where geo puts the objects."""
import dataclasses
import math

import numpy as np
import pytest

from maritime_sod.data.synthetic.flight import DEFAULT_FRAMES, plan_flight, render_flight
from maritime_sod.geo import latlon_to_pixel

SIZE = (320, 180)


def frames(plan, n=None):
    out = []
    for f in render_flight(plan):
        out.append(f)
        if n is not None and len(out) == n:
            break
    return out


def test_scenario_paths():
    d = plan_flight("descent", frames=8, size=SIZE)
    assert [p.altitude_m for p in (d.poses[0], d.poses[-1])] == [150.0, 10.0]
    assert [o.category_id for o in d.objects] == [1, 2] and d.objects[1].spec.length_m <= 5.0
    s = plan_flight("sweep", frames=40, size=SIZE)
    alts = [p.altitude_m for p in s.poses]
    assert alts[0] == 60.0 and alts[-1] == pytest.approx(100.0) and all(60.0 <= a <= 100.0 for a in alts)
    assert {o.category_id for o in s.objects} == {1} and len(s.objects) == 6
    assert {round(p.yaw_deg) for p in s.poses} >= {0, 180}  # northbound and southbound legs
    h = plan_flight("hover", size=SIZE)
    assert h.num_frames == DEFAULT_FRAMES["hover"] and {(p.east_m, p.altitude_m) for p in h.poses} == {(0.0, 50.0)}
    buoy = [o for o in h.objects if o.category_id == 5][0]
    assert (buoy.velocity_e, buoy.velocity_n) == (0.0, 0.0)  # anchored
    recs = s.telemetry()
    assert len(recs) == 40 and recs[1].start_s == pytest.approx(0.1) and recs[0].gimbal_pitch_deg == -90.0
    assert all(-180.0 <= r.gimbal_yaw_deg < 180.0 for r in recs)


def test_plan_errors():
    with pytest.raises(ValueError, match="scenario: expected one of"):
        plan_flight("orbit")
    with pytest.raises(ValueError, match=r"pitch_deg: expected degrees in \[-90, -45\]"):
        plan_flight("hover", pitch_deg=-20.0)
    with pytest.raises(ValueError, match="frames: expected an int >= 2"):
        plan_flight("hover", frames=1)
    with pytest.raises(ValueError, match="fps: expected a positive number"):
        plan_flight("hover", fps=0)


def test_deterministic_per_seed():
    a = frames(plan_flight("hover", frames=3, seed=5, size=SIZE))
    b = frames(plan_flight("hover", frames=3, seed=5, size=SIZE))
    c = frames(plan_flight("hover", frames=3, seed=6, size=SIZE))
    assert all(np.array_equal(x.image, y.image) for x, y in zip(a, b))
    assert [x.truth for x in a] == [y.truth for y in b]
    assert not np.array_equal(a[0].image, c[0].image)


def test_objects_persist_and_drift_with_the_current():
    plan = plan_flight("hover", frames=4, seed=1, size=SIZE)
    fr = frames(plan)
    ids = [[t.object_id for t in f.truth] for f in fr]
    assert ids == [[1, 2, 3, 4, 5]] * 4
    for obj in plan.objects:
        e = [f.truth[obj.object_id - 1].east_m for f in fr]
        n = [f.truth[obj.object_id - 1].north_m for f in fr]
        # constant velocity: each 0.1 s frame moves the object by velocity / fps
        assert np.diff(e) == pytest.approx([obj.velocity_e / 10.0] * 3, abs=1e-9)
        assert np.diff(n) == pytest.approx([obj.velocity_n / 10.0] * 3, abs=1e-9)


def test_truth_boxes_sit_where_geo_projects_the_objects():
    # the buoy is a disc centred on its position: its box centre is geo.latlon_to_pixel of its true lat/lon
    plan = plan_flight("hover", frames=2, seed=2, size=(640, 360))
    cam = plan.camera
    f = frames(plan, 1)[0]
    buoy = [t for t in f.truth if t.category_id == 5][0]
    u, v = latlon_to_pixel(buoy.lat, buoy.lon, width=cam.width, height=cam.height, hfov_deg=cam.hfov_deg,
                           latitude=plan.home_lat, longitude=plan.home_lon, altitude_m=50.0)
    x1, y1, x2, y2 = buoy.box
    assert abs((x1 + x2) / 2 - u) <= 1.0 and abs((y1 + y2) / 2 - v) <= 1.0
    # its size follows the GSD: diameter 1.45-1.95 m at 50 m with 640 px over 2 * 50 tan(28.56 deg) m
    gsd = 2 * 50.0 * math.tan(math.radians(cam.hfov_deg / 2)) / cam.width
    assert 1.45 / gsd - 2 <= x2 - x1 <= 1.95 / gsd + 2


def test_sea_moves_with_the_camera():
    # two poses 12 px apart (east): the second frame's sea is the first one shifted 12 px left
    plan = plan_flight("hover", frames=2, seed=3, size=SIZE)
    gsd = 2 * 50.0 * math.tan(math.radians(plan.camera.hfov_deg / 2)) / SIZE[0]
    p0 = plan.poses[0]
    plan = dataclasses.replace(plan, objects=[], debris=[],
                               poses=[p0, dataclasses.replace(p0, frame=2, time_s=0.1, east_m=12 * gsd)])
    a, b = (f.image.astype(np.float32) for f in frames(plan))
    shifted = np.abs(b[:, :-12] - a[:, 12:]).mean()
    unshifted = np.abs(b[:, :-12] - a[:, :-12]).mean()
    assert shifted < 0.6 * unshifted


def test_oblique_pitch_puts_objects_where_geo_projects_them():
    plan = plan_flight("hover", frames=2, seed=4, size=(640, 360), pitch_deg=-60.0)
    f = frames(plan, 1)[0]
    assert f.image.shape == (360, 640, 3) and f.pose.pitch_deg == -60.0
    cam = plan.camera
    for t in f.truth:
        if t.box is None:
            continue
        u, v = latlon_to_pixel(t.lat, t.lon, width=cam.width, height=cam.height, hfov_deg=cam.hfov_deg,
                               latitude=plan.home_lat, longitude=plan.home_lon, altitude_m=50.0, pitch_deg=-60.0)
        x1, y1, x2, y2 = t.box
        assert x1 - 20 <= u <= x2 + 20 and y1 - 20 <= v <= y2 + 20  # the object is where geo says
