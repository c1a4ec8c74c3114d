"""maritime_sod.meta.frame_geometry: the one resolution of altitude, camera and gimbal pitch per frame."""
import pytest

from maritime_sod.meta import FrameGeometry, frame_geometry
from maritime_sod.tiling.camera import get_camera


def test_altitude_from_the_list_else_from_the_meta():
    metas = [{"altitude_m": 50.0}, {"height_above_takeoff(meter)": 30, "gimbal_pitch(degrees)": 90.0}, None]
    geo = frame_geometry([(2160, 3840)] * 3, altitudes=[80.0, None, None], metas=metas)
    assert [g.altitude_m for g in geo] == [80.0, 30.0, None]
    assert [g.gimbal_pitch for g in geo] == [None, 90.0, None]
    assert all(isinstance(g, FrameGeometry) and g.camera.name == "dji_mavic_4k" for g in geo)  # guessed: 4K size


def test_camera_precedence_fixed_then_per_image_then_meta_then_guess():
    mavic, m210 = get_camera("dji_mavic_4k"), get_camera("dji_m210_4k")
    sizes = [(2160, 3840)] * 3
    metas = [{"camera": "dji_m210_4k"}, {"camera": "dji_m210_4k"}, {"source": "m210"}]
    geo = frame_geometry(sizes, metas=metas, cameras=["dji_mavic_4k", None, None])
    assert [g.camera.name for g in geo] == ["dji_mavic_4k", "dji_m210_4k", "dji_m210_4k"]  # source hint: m210
    fixed = frame_geometry(sizes, metas=metas, camera=mavic, cameras=[m210, m210, m210])
    assert [g.camera.name for g in fixed] == ["dji_mavic_4k"] * 3
    assert frame_geometry([(100, 100)])[0].camera is None  # no preset of that size


@pytest.mark.parametrize("kwargs, match", [
    (dict(altitudes=[1.0, 2.0]), r"altitudes: expected 1 values \(one per image\), got 2"),
    (dict(metas=[]), r"metas: expected 1 dicts \(one per image\), got 0"),
    (dict(altitudes=[-3.0]), r"altitudes\[0\]: expected a positive altitude in metres, got -3.0"),
    (dict(metas=[{"altitude": "high"}]), r"metas\[0\]\['altitude'\]: expected a finite number, got 'high'"),
    (dict(metas=[{"camera": "gopro"}]), r"metas\[0\]\['camera'\]: expected a camera preset name"),
    (dict(cameras="dji_mavic_4k"), r"cameras: expected a list of 1 cameras \(Camera, preset name or None\)"),
    (dict(cameras=[3]), r"cameras\[0\]: expected a Camera, a preset name or None, got int"),
    (dict(cameras=["gopro"]), r"name: expected one of \[.*\], got 'gopro'"),
])
def test_errors_name_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        frame_geometry([(2160, 3840)], **kwargs)
