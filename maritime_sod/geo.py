"""Camera geometry over a flat sea: pixel <-> ground (east/north metres) <-> WGS84 latitude/longitude, and GSD.

A pinhole camera at `altitude_m` above a flat sea looks along a direction given by a heading (yaw), a gimbal pitch
and a roll. Every pixel defines a ray; where the ray meets the sea is a point east/north of the point below the
camera (the nadir point), which is then turned into WGS84 latitude/longitude. The nadir special case is the
geometry of `maritime_sod.tiling.camera` (`gsd`, `ground_footprint`); this module adds oblique views, heading and
georeferencing.

Conventions
-----------

Pixels. `u` runs along the image width (to the right), `v` down the image height. Both are continuous coordinates
with (0, 0) the top-left corner of the top-left pixel, so the centre of pixel (column i, row j) is
(i + 0.5, j + 0.5), the image spans [0, width] x [0, height] and the principal point is (width / 2, height / 2).
This is the convention of the project's boxes (x1, y1, x2, y2 in continuous pixels, `maritime_sod.tiling.boxes`):
the centre of a box is ((x1 + x2) / 2, (y1 + y2) / 2). Pixels outside the image are allowed (extrapolation).

Intrinsics. `hfov_deg` is the field of view along the image width (as in `maritime_sod.tiling.camera`), square
pixels, no distortion: focal length in pixels `f = (width / 2) / tan(hfov / 2)`, and the vertical field of view
follows from `tan(vfov / 2) = tan(hfov / 2) * height / width`.

Ground frame. East/north metres on the plane of the sea (z = 0), origin at the nadir point; the camera is at
z = `altitude_m` (> 0) above it.

Attitude (all in degrees), applied in the aerospace yaw-pitch-roll order (intrinsic Z-Y'-X'': yaw about the
vertical, then pitch about the camera's right axis, then roll about the optical axis), the usual reading of DJI
gimbal angles:

- `yaw_deg`: heading of the optical axis, clockwise from true north seen from above (0 = north, 90 = east). For a
  tilted camera it is the compass direction it looks at; for a nadir camera it is the direction the image top
  points to: with yaw 0 and pitch -90 the image top points north (the right edge east), with yaw 90 and pitch -90
  the image top points east (the right edge south).
- `pitch_deg`: DJI's gimbal pitch, the elevation of the optical axis: 0 = horizon, -90 = straight down (nadir),
  -45 = looking down at 45 degrees in the yaw direction; in [-90, 90]. (The thesis and
  `maritime_sod.data.synthetic.geometry` write nadir as +90; here it is -90.) With pitch in (-90, 0) the image top
  is the far side of the view.
- `roll_deg`: rotation about the optical axis, positive = the right side of the image turns down (as for an
  aircraft banking right) when the camera is level. At nadir the optical axis is vertical and roll turns the image
  clockwise seen from above, exactly like yaw (the gimbal lock of this Euler sequence).

In matrix form, with the camera frame (forward = optical axis, right = +u, down = +v) and the world frame (north,
east, down): `R = Rz(yaw) Ry(pitch) Rx(roll)`; the ray of pixel (u, v) is `d = R (1, a, b)` with
`a = (u - width / 2) / f`, `b = (v - height / 2) / f`. It meets the sea at `t = altitude / d_down` (only if
`d_down > 0`, i.e. below the horizon): north = t d_north, east = t d_east.

Ground sample distance
----------------------

`ground_sample_distance` is the geometric mean of the ground lengths covered by one pixel step, sqrt(|det J|) with
J = d(east, north) / d(u, v): the square root of the ground area seen by one pixel. In closed form
`GSD = altitude / (f * d_down ** 1.5)` (solid angle of a pixel `1 / (f^2 |d|^3)`, times range squared
`(altitude |d| / d_down)^2`, over the cosine of the incidence `d_down / |d|` gives `altitude^2 / (f^2 d_down^3)`).
At nadir `d_down = 1` at every pixel, so it equals `2 altitude tan(hfov / 2) / width`, the formula of
`maritime_sod.tiling.camera.gsd`, exactly (same floating-point operations). It does not depend on the yaw.
Oblique, it grows towards the top of the image (objects further away look smaller).

Latitude/longitude
------------------

The sea plane is the tangent plane of the WGS84 ellipsoid (a = 6378137 m, f = 1 / 298.257223563) at the nadir
point (`latitude`, `longitude`). `enu_to_latlon` returns the geodetic latitude/longitude of the tangent-plane
point (east, north) through earth-centred (ECEF) coordinates: the point on the ellipsoid straight below it, along
the ellipsoid normal. `latlon_to_enu` is its exact inverse (the tangent-plane point whose normal passes through
the given latitude/longitude). ECEF-to-geodetic uses two iterations of Bowring's formula; the round trip agrees to
about 2e-9 m in float64 (the cancellation of ECEF coordinates of ~6.4e6 m).

Approximation error at the ranges of UAV frames (a few hundred metres to 1 km from the nadir point):

- The conversion itself is exact for the tangent-plane model (measured: < 1e-8 m within 5 km). The simpler
  linear formula north = dlat * M, east = dlon * N * cos(lat0) (M, N the WGS84 meridional and prime-vertical
  radii at lat0) would be off by about d^2 tan(lat0) / (2 N) for a displacement d east: the point moving east
  along the tangent plane drifts towards the equator on the ellipsoid. That is 0.8 cm at 300 m and 7.8 cm at 1 km
  at latitude 45, and 1.4 cm / 15.7 cm at 63.4 (Trondheim): not "far below 0.1 m" at 1 km in Norway, hence ECEF.
- The flat sea is the real limit. The sea falls below the tangent plane by d^2 / (2 R) (R ~ 6371 km): 7 mm at
  300 m, 7.8 cm at 1 km. A ray that descends 1 m per d / altitude metres of ground therefore meets the real sea
  further out, by about d^3 / (2 R altitude): 2.1 cm at 300 m from 100 m altitude, 0.26 m at 1 km from 300 m,
  0.78 m at 1 km from 100 m (the low grazing case, 0.08 % of the range). Atmospheric refraction bends such rays
  the other way by a few tenths of this. Both are far below the effect of the telemetry itself: 1 degree of yaw
  or pitch error moves a point at 1 km by ~17 m (pitch: more at grazing angles), 1 m of altitude error moves it
  by d / altitude metres, and consumer GNSS is good to a few metres.

Array kinds
-----------

Coordinates (`u`, `v`, `east_m`, `north_m`, `lat`, `lon`) may be Python numbers (the result is a Python float),
numpy arrays or lists (numpy arrays out) or torch tensors (tensors out, on the input's device; pose and camera
values stay Python numbers). They broadcast against each other; empty inputs give empty outputs. The computation
runs in float64 (float32 on MPS, which has no float64); metric and pixel outputs take the input's floating dtype
(float64 for integer numpy input, torch's default dtype for integer tensors), latitude/longitude outputs are always
float64 (float32 resolves only ~1 m in longitude). Tensor code makes no host copies; only the checks of the
"raise" policies (`above_horizon`, `behind_camera`) and of latitude ranges synchronise once. `box_gsd` never
synchronises by default. Autograd flows through the tensor path.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch import Tensor

from maritime_sod.tiling.camera import Camera, get_camera
from maritime_sod.validation import check_choice, check_fov_deg, check_number, check_positive_int

__all__ = [
    "CameraPose",
    "pixel_to_ground",
    "ground_to_pixel",
    "pixel_to_latlon",
    "latlon_to_pixel",
    "enu_to_latlon",
    "latlon_to_enu",
    "ground_sample_distance",
    "box_gsd",
    "focal_length_px",
    "WGS84_A",
    "WGS84_F",
    "INVALID_POLICIES",
]

ArrayLike = Union[float, int, np.ndarray, Tensor, Sequence[float]]

#: WGS84 semi-major axis (m).
WGS84_A = 6378137.0
#: WGS84 flattening.
WGS84_F = 1.0 / 298.257223563
_B = WGS84_A * (1.0 - WGS84_F)
_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
_EP2 = _E2 / (1.0 - _E2)  # second eccentricity squared
# Bowring iterations for ECEF -> geodetic: within 5 km of the origin one already leaves ~2e-9 m, two agree with six
# to the last bit of float64.
_BOWRING_ITERS = 2

#: Values of `above_horizon` / `behind_camera`: raise ValueError, or return NaN for those entries.
INVALID_POLICIES = ("raise", "nan")

_INT_DTYPES = (torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64)
# How many offending entries an error message lists.
_SHOW = 3


# ---------------------------------------------------------------------------------------------------------------
# Input checks
# ---------------------------------------------------------------------------------------------------------------


def _check_range(name: str, value: Any, lo: float, hi: float, what: str) -> float:
    return check_number(name, value, lo, hi, what=f"{what} in [{lo:g}, {hi:g}]")


def _check_altitude(value: Any) -> float:
    return check_number("altitude_m", value, 0.0, low_open=True, what="a positive finite number (metres above the sea)")


def _check_camera(width: Any, height: Any, hfov_deg: Any) -> Tuple[float, float, float]:
    for name, value in (("width", width), ("height", height)):
        check_positive_int(name, value, what="a positive int (pixels)")
    return float(width), float(height), check_fov_deg("hfov_deg", hfov_deg)


def _check_attitude(yaw_deg: Any, pitch_deg: Any, roll_deg: Any) -> Tuple[float, float, float]:
    yaw = check_number("yaw_deg", yaw_deg)
    pitch = _check_range("pitch_deg", pitch_deg, -90.0, 90.0, "degrees (0 = horizon, -90 = straight down)")
    roll = _check_range("roll_deg", roll_deg, -180.0, 180.0, "degrees")
    return yaw, pitch, roll


def _check_lat0_lon0(lat0: Any, lon0: Any, names: Tuple[str, str] = ("lat0", "lon0")) -> Tuple[float, float]:
    lat0 = _check_range(names[0], lat0, -90.0, 90.0, "a latitude in degrees")
    lon0 = _check_range(names[1], lon0, -180.0, 180.0, "a longitude in degrees")
    return lat0, lon0


def _tan_half(fov_deg: float) -> float:
    # Same expression as maritime_sod.tiling.camera, so that the nadir GSD is bit-identical to camera.gsd.
    return math.tan(math.radians(fov_deg) / 2.0)


def focal_length_px(width: int, hfov_deg: float) -> float:
    """Focal length in pixels of a pinhole camera with `hfov_deg` along an image `width` px wide.

    `f = (width / 2) / tan(hfov / 2)`.
    """
    w, _, hfov = _check_camera(width, 1, hfov_deg)
    return (w / 2.0) / _tan_half(hfov)


# ---------------------------------------------------------------------------------------------------------------
# Array kinds: Python float / numpy / torch in, the same kind out; float64 work tensors inside
# ---------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Kind:
    kind: str  # "float", "numpy" or "torch"
    device: torch.device
    work: torch.dtype
    out: Any  # torch.dtype, numpy dtype or None

    def finish(self, t: Tensor, exact: bool = False) -> Any:
        """`t` (a work tensor) as the caller's kind; `exact`: keep the work dtype (latitude/longitude)."""
        if self.kind == "float":
            return float(t)
        if self.kind == "numpy":
            a = t.detach().cpu().numpy()
            return a if exact else a.astype(self.out, copy=False)
        return t if exact else t.to(self.out)


def _work_dtype(device: torch.device) -> torch.dtype:
    return torch.float32 if device.type == "mps" else torch.float64


def _prepare(args: Sequence[Tuple[str, Any]]) -> Tuple[_Kind, List[Tensor]]:
    """Convert the coordinate arguments to broadcast work tensors; remember how to give results back."""
    first = next((x for _, x in args if isinstance(x, Tensor)), None)
    if first is not None:
        kind, device = "torch", first.device
    elif any(isinstance(x, (np.ndarray, list, tuple)) for _, x in args):
        kind, device = "numpy", torch.device("cpu")
    else:
        kind, device = "float", torch.device("cpu")
    work = _work_dtype(device)
    tensors: List[Tensor] = []
    floats: List[Any] = []
    for name, x in args:
        if isinstance(x, Tensor):
            if x.dtype == torch.bool or x.is_complex() or not (x.is_floating_point() or x.dtype in _INT_DTYPES):
                raise ValueError(f"{name}: expected a real-valued tensor, got dtype {x.dtype}")
            if x.device != device:
                raise ValueError(f"{name}: expected a tensor on {device} like {args[0][0]}, got one on {x.device}")
            if x.is_floating_point():
                floats.append(x.dtype)
            tensors.append(x.to(work))
        elif isinstance(x, (np.ndarray, list, tuple)):
            try:
                a = np.asarray(x)
            except (TypeError, ValueError) as err:
                raise ValueError(f"{name}: expected an array of real numbers, got {type(x).__name__} ({err})")
            if a.dtype.kind not in "iuf":
                raise ValueError(f"{name}: expected an array of real numbers, got dtype {a.dtype}")
            if a.dtype.kind == "f":
                floats.append(a.dtype)
            tensors.append(torch.as_tensor(a.astype(np.float64), device=device).to(work))
        elif isinstance(x, numbers.Real) and not isinstance(x, bool):
            if kind == "torch":
                tensors.append(torch.full((), float(x), dtype=work, device=device))
            else:
                tensors.append(torch.tensor(float(x), dtype=work))
        else:
            raise ValueError(f"{name}: expected a number, a numpy array or a torch tensor, got {type(x).__name__}")
    try:
        tensors = list(torch.broadcast_tensors(*tensors))
    except RuntimeError:
        shapes = ", ".join(f"{name} {tuple(t.shape)}" for (name, _), t in zip(args, tensors))
        raise ValueError(f"{', '.join(n for n, _ in args)}: expected shapes that broadcast, got {shapes}") from None
    if kind == "torch":
        out: Any = torch.get_default_dtype()
        if floats:
            out = floats[0]
            for dt in floats[1:]:
                out = torch.promote_types(out, dt)
    elif kind == "numpy":
        out = np.result_type(*floats) if floats else np.dtype(np.float64)
    else:
        out = None
    return _Kind(kind, device, work, out), tensors


def _where_label(index: Tuple[int, ...], ndim: int) -> str:
    return "" if ndim == 0 else f"index {index} "


def _raise_nonfinite(names: Sequence[str], tensors: Sequence[Tensor]) -> None:
    """ValueError naming the first non-finite coordinate (one host synchronisation per tensor)."""
    for name, t in zip(names, tensors):
        bad = ~torch.isfinite(t)
        if bool(bad.any()):
            idx = tuple(int(i) for i in bad.nonzero()[0].tolist())
            where = f" at index {idx}" if t.ndim else ""
            raise ValueError(
                f"{name}: expected finite values, got {float(t[idx])}{where} (NaN passes only with the 'nan' policy)"
            )


def _raise_invalid(
    names: Sequence[str], tensors: Sequence[Tensor], invalid: Tensor, problem: str, policy_name: str, pose: str
) -> None:
    """ValueError listing the first offending entries (called only after a host check found some)."""
    n_bad = int(invalid.sum())
    idxs = invalid.nonzero()[:_SHOW].tolist()
    items = []
    for idx in idxs:
        idx = tuple(int(i) for i in idx)
        coords = " ".join(f"{n}={float(t[idx]):.6g}" for n, t in zip(names, tensors))
        items.append(f"{_where_label(idx, invalid.ndim)}({coords})")
    more = f" and {n_bad - len(items)} more" if n_bad > len(items) else ""
    count = "" if invalid.ndim == 0 else f"{n_bad} of {invalid.numel()} "
    raise ValueError(
        f"{', '.join(names)}: {count}{problem} with {pose}: {'; '.join(items)}{more}. "
        f"Pass {policy_name}='nan' to get NaN for them instead."
    )


# ---------------------------------------------------------------------------------------------------------------
# Rotation
# ---------------------------------------------------------------------------------------------------------------


def _sincos_deg(deg: float) -> Tuple[float, float]:
    """sin and cos of an angle in degrees, exact at multiples of 90 (so nadir is exactly nadir)."""
    r = math.fmod(deg, 360.0)
    if r % 90.0 == 0.0:
        return ((0.0, 1.0), (1.0, 0.0), (0.0, -1.0), (-1.0, 0.0))[int(r // 90.0) % 4]
    rad = math.radians(deg)
    return math.sin(rad), math.cos(rad)


def _rotation(yaw_deg: float, pitch_deg: float, roll_deg: float) -> Tuple[Tuple[float, float, float], ...]:
    """`R = Rz(yaw) Ry(pitch) Rx(roll)`: camera (forward, right, down) -> world (north, east, down), row-major."""
    sy, cy = _sincos_deg(yaw_deg)
    sp, cp = _sincos_deg(pitch_deg)
    sr, cr = _sincos_deg(roll_deg)
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def _pose_label(altitude_m: float, yaw: float, pitch: float, roll: float) -> str:
    return f"altitude_m={altitude_m:g}, yaw_deg={yaw:g}, pitch_deg={pitch:g}, roll_deg={roll:g}"


def _pitch_hint(pitch: float) -> str:
    if pitch > 0:
        return f" (pitch_deg uses DJI's convention, 0 = horizon and -90 = straight down: did you mean {-pitch:g}?)"
    return ""


# ---------------------------------------------------------------------------------------------------------------
# Core (work tensors, checked Python scalars)
# ---------------------------------------------------------------------------------------------------------------


def _normalised(u: Tensor, v: Tensor, width: float, height: float, hfov: float) -> Tuple[Tensor, Tensor]:
    f = (width / 2.0) / _tan_half(hfov)
    return (u - width / 2.0) / f, (v - height / 2.0) / f


def _ray_down(a: Tensor, b: Tensor, R) -> Tensor:
    """Down component of the (unnormalised) ray `R (1, a, b)`."""
    return R[2][0] + R[2][1] * a + R[2][2] * b


def _pixel_to_ground(
    u: Tensor, v: Tensor, width: float, height: float, hfov: float, h: float, R
) -> Tuple[Tensor, Tensor, Tensor]:
    a, b = _normalised(u, v, width, height, hfov)
    d_n = R[0][0] + R[0][1] * a + R[0][2] * b
    d_e = R[1][0] + R[1][1] * a + R[1][2] * b
    d_d = _ray_down(a, b, R)
    valid = d_d > 0
    t = h / torch.where(valid, d_d, torch.ones_like(d_d))
    return t * d_e, t * d_n, valid


def _ground_to_pixel(
    e: Tensor, n: Tensor, width: float, height: float, hfov: float, h: float, R
) -> Tuple[Tensor, Tensor, Tensor]:
    # Camera-frame components of the vector from the camera to the ground point, (north, east, down) = (n, e, h).
    x = R[0][0] * n + R[1][0] * e + R[2][0] * h
    y = R[0][1] * n + R[1][1] * e + R[2][1] * h
    z = R[0][2] * n + R[1][2] * e + R[2][2] * h
    valid = x > 0
    x = torch.where(valid, x, torch.ones_like(x))
    f = (width / 2.0) / _tan_half(hfov)
    return width / 2.0 + f * (y / x), height / 2.0 + f * (z / x), valid


def _apply_policy(
    outputs: Sequence[Tensor],
    valid: Tensor,
    policy: str,
    names: Sequence[str],
    inputs: Sequence[Tensor],
    problem: str,
    policy_name: str,
    pose: str,
) -> List[Tensor]:
    if policy == "raise":
        _raise_nonfinite(names, inputs)
        if valid.numel() and not bool(valid.all()):
            _raise_invalid(names, inputs, ~valid, problem, policy_name, pose)
        return list(outputs)
    return [o.masked_fill(~valid, float("nan")) for o in outputs]


# ---------------------------------------------------------------------------------------------------------------
# Pixel <-> ground
# ---------------------------------------------------------------------------------------------------------------


def pixel_to_ground(
    u: ArrayLike,
    v: ArrayLike,
    *,
    width: int,
    height: int,
    hfov_deg: float,
    altitude_m: float,
    yaw_deg: float = 0.0,
    pitch_deg: float = -90.0,
    roll_deg: float = 0.0,
    above_horizon: str = "raise",
) -> Tuple[Any, Any]:
    """Where the rays of pixels (u, v) meet the flat sea, in metres east and north of the nadir point.

    Args:
        u, v (float, ndarray or Tensor[...], broadcastable): continuous pixel coordinates ((0, 0) = top-left
            corner of the image; pixel centres at i + 0.5).
        width, height (int): image size in px (that of the image the pixels refer to).
        hfov_deg (float): field of view along the image width, degrees in (0, 180).
        altitude_m (float): camera height above the sea, > 0.
        yaw_deg, pitch_deg, roll_deg (float): attitude in degrees (module docstring: yaw clockwise from north,
            DJI pitch 0 = horizon and -90 = nadir, roll positive = right side down).
        above_horizon (str): "raise" (ValueError naming the pixels whose rays do not descend, and any non-finite
            coordinate) or "nan" (NaN for those entries; no host synchronisation).

    Returns:
        (east_m, north_m): same kind and broadcast shape as (u, v).
    """
    width_f, height_f, hfov = _check_camera(width, height, hfov_deg)
    h = _check_altitude(altitude_m)
    yaw, pitch, roll = _check_attitude(yaw_deg, pitch_deg, roll_deg)
    check_choice("above_horizon", above_horizon, INVALID_POLICIES)
    kind, (ut, vt) = _prepare((("u", u), ("v", v)))
    e, n, valid = _pixel_to_ground(ut, vt, width_f, height_f, hfov, h, _rotation(yaw, pitch, roll))
    e, n = _apply_policy(
        (e, n), valid, above_horizon, ("u", "v"), (ut, vt),
        "pixel(s) look at or above the horizon (their rays never meet the sea)",
        "above_horizon", _pose_label(h, yaw, pitch, roll) + _pitch_hint(pitch),
    )  # fmt: skip
    return kind.finish(e), kind.finish(n)


def ground_to_pixel(
    east_m: ArrayLike,
    north_m: ArrayLike,
    *,
    width: int,
    height: int,
    hfov_deg: float,
    altitude_m: float,
    yaw_deg: float = 0.0,
    pitch_deg: float = -90.0,
    roll_deg: float = 0.0,
    behind_camera: str = "raise",
) -> Tuple[Any, Any]:
    """Pixel (u, v) at which a point on the sea, east/north of the nadir point, is seen.

    The inverse of `pixel_to_ground`. The result may lie outside [0, width] x [0, height] (a point outside the
    frame); points behind the camera (not in front of its image plane) have no pixel.

    Args:
        east_m, north_m (float, ndarray or Tensor[...], broadcastable): metres east and north of the nadir point.
        width, height, hfov_deg, altitude_m, yaw_deg, pitch_deg, roll_deg: as in `pixel_to_ground`.
        behind_camera (str): "raise" (ValueError naming the points behind the camera, and any non-finite
            coordinate) or "nan" (NaN for those entries).

    Returns:
        (u, v): continuous pixel coordinates, same kind and broadcast shape as the inputs.
    """
    width_f, height_f, hfov = _check_camera(width, height, hfov_deg)
    h = _check_altitude(altitude_m)
    yaw, pitch, roll = _check_attitude(yaw_deg, pitch_deg, roll_deg)
    check_choice("behind_camera", behind_camera, INVALID_POLICIES)
    kind, (et, nt) = _prepare((("east_m", east_m), ("north_m", north_m)))
    u, v, valid = _ground_to_pixel(et, nt, width_f, height_f, hfov, h, _rotation(yaw, pitch, roll))
    u, v = _apply_policy(
        (u, v), valid, behind_camera, ("east_m", "north_m"), (et, nt),
        "ground point(s) lie behind the camera (they cannot be imaged)", "behind_camera",
        _pose_label(h, yaw, pitch, roll),
    )  # fmt: skip
    return kind.finish(u), kind.finish(v)


# ---------------------------------------------------------------------------------------------------------------
# East/north <-> latitude/longitude (WGS84, tangent plane at the nadir point, through ECEF)
# ---------------------------------------------------------------------------------------------------------------


def _frame(lat0: float, lon0: float):
    """ECEF origin and east/north/up unit vectors of the tangent plane at (lat0, lon0, height 0)."""
    sp, cp = _sincos_deg(lat0)
    sl, cl = _sincos_deg(lon0)
    n_rad = WGS84_A / math.sqrt(1.0 - _E2 * sp * sp)
    origin = (n_rad * cp * cl, n_rad * cp * sl, n_rad * (1.0 - _E2) * sp)
    east = (-sl, cl, 0.0)
    north = (-sp * cl, -sp * sl, cp)
    up = (cp * cl, cp * sl, sp)
    return origin, east, north, up


def _enu_to_latlon(e: Tensor, n: Tensor, lat0: float, lon0: float) -> Tuple[Tensor, Tensor]:
    origin, ex, nx, _ = _frame(lat0, lon0)
    x = origin[0] + ex[0] * e + nx[0] * n
    y = origin[1] + ex[1] * e + nx[1] * n
    z = origin[2] + nx[2] * n  # ex[2] == 0
    p = torch.hypot(x, y)
    # Bowring (1976): parametric latitude beta, then geodetic latitude phi.
    beta = torch.atan2(z, (1.0 - WGS84_F) * p)
    for _ in range(_BOWRING_ITERS):
        phi = torch.atan2(z + _EP2 * _B * torch.sin(beta) ** 3, p - _E2 * WGS84_A * torch.cos(beta) ** 3)
        beta = torch.atan2((1.0 - WGS84_F) * torch.sin(phi), torch.cos(phi))
    return torch.rad2deg(phi), torch.rad2deg(torch.atan2(y, x))


def _latlon_to_enu(lat: Tensor, lon: Tensor, lat0: float, lon0: float) -> Tuple[Tensor, Tensor]:
    origin, ex, nx, ux = _frame(lat0, lon0)
    phi, lam = torch.deg2rad(lat), torch.deg2rad(lon)
    sp, cp, sl, cl = torch.sin(phi), torch.cos(phi), torch.sin(lam), torch.cos(lam)
    n_rad = WGS84_A / torch.sqrt(1.0 - _E2 * sp * sp)
    # Point on the ellipsoid, relative to the origin, and its normal.
    dx = n_rad * cp * cl - origin[0]
    dy = n_rad * cp * sl - origin[1]
    dz = n_rad * (1.0 - _E2) * sp - origin[2]
    nx_, ny_, nz_ = cp * cl, cp * sl, sp
    # Slide along the normal onto the tangent plane (up component 0): the inverse of the ECEF -> geodetic step.
    s = -(ux[0] * dx + ux[1] * dy + ux[2] * dz) / (ux[0] * nx_ + ux[1] * ny_ + ux[2] * nz_)
    dx, dy, dz = dx + s * nx_, dy + s * ny_, dz + s * nz_
    east = ex[0] * dx + ex[1] * dy
    north = nx[0] * dx + nx[1] * dy + nx[2] * dz
    return east, north


def _check_latlon_values(lat: Tensor, lon: Tensor, names: Tuple[str, str]) -> None:
    """Latitudes in [-90, 90], longitudes in [-180, 180] (NaN passes); one host synchronisation."""
    for name, t, lim, what in ((names[0], lat, 90.0, "latitudes"), (names[1], lon, 180.0, "longitudes")):
        bad = t.abs() > lim
        if t.numel() and bool(bad.any()):
            idx = tuple(int(i) for i in bad.nonzero()[0].tolist())
            where = f" at index {idx}" if t.ndim else ""
            raise ValueError(
                f"{name}: expected {what} in degrees in [{-lim:g}, {lim:g}], got {float(t[idx])}{where} "
                f"(latitude and longitude swapped?)"
            )


def enu_to_latlon(east_m: ArrayLike, north_m: ArrayLike, lat0: float, lon0: float) -> Tuple[Any, Any]:
    """WGS84 latitude/longitude of points east/north of (lat0, lon0) on the tangent plane there.

    Exact for the tangent-plane model (through ECEF; module docstring for the error of the flat sea itself).

    Args:
        east_m, north_m (float, ndarray or Tensor[...], broadcastable): metres east and north of (lat0, lon0).
        lat0, lon0 (float): origin latitude in [-90, 90] and longitude in [-180, 180], degrees.

    Returns:
        (lat, lon): degrees, same kind and shape as the inputs, always float64 (float32 on MPS); longitudes in
        (-180, 180].
    """
    lat0, lon0 = _check_lat0_lon0(lat0, lon0)
    kind, (et, nt) = _prepare((("east_m", east_m), ("north_m", north_m)))
    lat, lon = _enu_to_latlon(et, nt, lat0, lon0)
    return kind.finish(lat, exact=True), kind.finish(lon, exact=True)


def latlon_to_enu(lat: ArrayLike, lon: ArrayLike, lat0: float, lon0: float) -> Tuple[Any, Any]:
    """Metres east/north of (lat0, lon0), on its tangent plane, of points given by WGS84 latitude/longitude.

    The exact inverse of `enu_to_latlon`. Meant for points within a few tens of km of the origin.

    Args:
        lat, lon (float, ndarray or Tensor[...], broadcastable): degrees; latitudes in [-90, 90], longitudes in
            [-180, 180] (ValueError otherwise, one host synchronisation for tensors; NaN passes through).
        lat0, lon0 (float): origin latitude and longitude in degrees.

    Returns:
        (east_m, north_m): same kind and shape as the inputs (the input's floating dtype).
    """
    lat0, lon0 = _check_lat0_lon0(lat0, lon0)
    kind, (lat_t, lon_t) = _prepare((("lat", lat), ("lon", lon)))
    _check_latlon_values(lat_t, lon_t, ("lat", "lon"))
    e, n = _latlon_to_enu(lat_t, lon_t, lat0, lon0)
    return kind.finish(e), kind.finish(n)


# ---------------------------------------------------------------------------------------------------------------
# Pixel <-> latitude/longitude
# ---------------------------------------------------------------------------------------------------------------


def pixel_to_latlon(
    u: ArrayLike,
    v: ArrayLike,
    *,
    width: int,
    height: int,
    hfov_deg: float,
    latitude: float,
    longitude: float,
    altitude_m: float,
    yaw_deg: float = 0.0,
    pitch_deg: float = -90.0,
    roll_deg: float = 0.0,
    above_horizon: str = "raise",
) -> Tuple[Any, Any]:
    """WGS84 latitude/longitude of the sea point seen at pixels (u, v): `pixel_to_ground` then `enu_to_latlon`.

    Args:
        u, v: continuous pixel coordinates (see `pixel_to_ground`).
        width, height, hfov_deg: the image and its field of view along the width.
        latitude, longitude (float): the camera's position (degrees, WGS84); the nadir point is below it.
        altitude_m, yaw_deg, pitch_deg, roll_deg, above_horizon: as in `pixel_to_ground`.

    Returns:
        (lat, lon): degrees, same kind and shape as (u, v), float64 (see `enu_to_latlon`).
    """
    lat0, lon0 = _check_lat0_lon0(latitude, longitude, ("latitude", "longitude"))
    width_f, height_f, hfov = _check_camera(width, height, hfov_deg)
    h = _check_altitude(altitude_m)
    yaw, pitch, roll = _check_attitude(yaw_deg, pitch_deg, roll_deg)
    check_choice("above_horizon", above_horizon, INVALID_POLICIES)
    kind, (ut, vt) = _prepare((("u", u), ("v", v)))
    e, n, valid = _pixel_to_ground(ut, vt, width_f, height_f, hfov, h, _rotation(yaw, pitch, roll))
    lat, lon = _enu_to_latlon(e, n, lat0, lon0)
    lat, lon = _apply_policy(
        (lat, lon), valid, above_horizon, ("u", "v"), (ut, vt),
        "pixel(s) look at or above the horizon (their rays never meet the sea)",
        "above_horizon", _pose_label(h, yaw, pitch, roll) + _pitch_hint(pitch),
    )  # fmt: skip
    return kind.finish(lat, exact=True), kind.finish(lon, exact=True)


def latlon_to_pixel(
    lat: ArrayLike,
    lon: ArrayLike,
    *,
    width: int,
    height: int,
    hfov_deg: float,
    latitude: float,
    longitude: float,
    altitude_m: float,
    yaw_deg: float = 0.0,
    pitch_deg: float = -90.0,
    roll_deg: float = 0.0,
    behind_camera: str = "raise",
) -> Tuple[Any, Any]:
    """Pixel (u, v) at which sea points given by WGS84 latitude/longitude are seen: the inverse of `pixel_to_latlon`.

    Args:
        lat, lon (float, ndarray or Tensor[...], broadcastable): the points, degrees.
        width, height, hfov_deg, latitude, longitude, altitude_m, yaw_deg, pitch_deg, roll_deg: as in
            `pixel_to_latlon`.
        behind_camera (str): as in `ground_to_pixel`.

    Returns:
        (u, v): continuous pixel coordinates (possibly outside the image), same kind and shape as the inputs.
    """
    lat0, lon0 = _check_lat0_lon0(latitude, longitude, ("latitude", "longitude"))
    width_f, height_f, hfov = _check_camera(width, height, hfov_deg)
    h = _check_altitude(altitude_m)
    yaw, pitch, roll = _check_attitude(yaw_deg, pitch_deg, roll_deg)
    check_choice("behind_camera", behind_camera, INVALID_POLICIES)
    kind, (lat_t, lon_t) = _prepare((("lat", lat), ("lon", lon)))
    _check_latlon_values(lat_t, lon_t, ("lat", "lon"))
    e, n = _latlon_to_enu(lat_t, lon_t, lat0, lon0)
    u, v, valid = _ground_to_pixel(e, n, width_f, height_f, hfov, h, _rotation(yaw, pitch, roll))
    u, v = _apply_policy(
        (u, v), valid, behind_camera, ("lat", "lon"), (lat_t, lon_t),
        "point(s) lie behind the camera (they cannot be imaged)", "behind_camera", _pose_label(h, yaw, pitch, roll),
    )  # fmt: skip
    return kind.finish(u), kind.finish(v)


# ---------------------------------------------------------------------------------------------------------------
# Ground sample distance
# ---------------------------------------------------------------------------------------------------------------


_GSD_KINDS = ("area", "range")


def _gsd(
    u: Tensor, v: Tensor, width: float, height: float, hfov: float, h: float, R, kind: str = "area"
) -> Tuple[Tensor, Tensor]:
    if kind not in _GSD_KINDS:
        raise ValueError(f"kind: expected one of {list(_GSD_KINDS)}, got {kind!r}")
    a, b = _normalised(u, v, width, height, hfov)
    q = _ray_down(a, b, R)
    valid = q > 0
    # (h * 2 tan(hfov / 2)) / width: the expression of maritime_sod.tiling.camera.gsd, so nadir (q == 1) is exact.
    g0 = (h * (2.0 * _tan_half(hfov))) / width
    q = torch.where(valid, q, torch.ones_like(q))
    return g0 / (q.pow(1.5) if kind == "area" else q), valid


def ground_sample_distance(
    u: ArrayLike,
    v: ArrayLike,
    *,
    width: int,
    height: int,
    hfov_deg: float,
    altitude_m: float,
    pitch_deg: float = -90.0,
    roll_deg: float = 0.0,
    yaw_deg: float = 0.0,
    above_horizon: str = "raise",
    kind: str = "area",
) -> Any:
    """Ground sample distance (m/px) at pixels (u, v): sqrt(|det J|) of the pixel -> ground Jacobian.

    With `kind="range"` instead: `altitude / (f * d_down)`, the metres one pixel spans *across the line of sight* at
    the pixel's distance (an image-row step on the sea with roll 0, or the height of an upright object); it is
    what a box's visible width or height measures on an oblique frame, where the area GSD also holds the
    foreshortened along-track stretch. Both are equal at nadir.

    The geometric mean of the ground distances covered by one pixel step (the square root of the sea area one
    pixel sees): `altitude / (f * d_down ** 1.5)` with `f` the focal length in px and `d_down` the down component
    of the ray `R (1, a, b)` (module docstring). At nadir it is `2 altitude tan(hfov / 2) / width` at every pixel,
    bit-identical to `maritime_sod.tiling.camera.gsd`.

    Args:
        u, v (float, ndarray or Tensor[...], broadcastable): continuous pixel coordinates.
        width, height, hfov_deg, altitude_m, pitch_deg, roll_deg: as in `pixel_to_ground`.
        yaw_deg (float): accepted so that one set of pose keywords fits every function; the GSD does not depend on
            it (it is still checked).
        above_horizon (str): "raise" or "nan", as in `pixel_to_ground`.

    Returns:
        float, ndarray or Tensor[...]: metres per pixel, same kind and shape as (u, v).
    """
    width_f, height_f, hfov = _check_camera(width, height, hfov_deg)
    h = _check_altitude(altitude_m)
    yaw, pitch, roll = _check_attitude(yaw_deg, pitch_deg, roll_deg)
    check_choice("above_horizon", above_horizon, INVALID_POLICIES)
    gsd_kind = kind
    kind, (ut, vt) = _prepare((("u", u), ("v", v)))
    g, valid = _gsd(ut, vt, width_f, height_f, hfov, h, _rotation(0.0, pitch, roll), gsd_kind)
    (g,) = _apply_policy(
        (g,), valid, above_horizon, ("u", "v"), (ut, vt),
        "pixel(s) look at or above the horizon (their rays never meet the sea)",
        "above_horizon", _pose_label(h, yaw, pitch, roll) + _pitch_hint(pitch),
    )  # fmt: skip
    return kind.finish(g)


def box_gsd(
    boxes: Tensor,
    *,
    width: int,
    height: int,
    hfov_deg: float,
    altitude_m: float,
    pitch_deg: float = -90.0,
    roll_deg: float = 0.0,
    yaw_deg: float = 0.0,
    above_horizon: str = "nan",
    kind: str = "area",
) -> Tensor:
    """Ground sample distance (m/px) at the centres of boxes, for gating detections by metric size (`kind` as in
    `ground_sample_distance`: "area" or "range").

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 in continuous pixels of a `width` x `height` image, floating dtype,
            any device.
        width, height, hfov_deg, altitude_m, pitch_deg, roll_deg, yaw_deg: as in `ground_sample_distance`.
        above_horizon (str): "nan" (default: NaN for boxes centred at or above the horizon, and NaN boxes give
            NaN; no host synchronisation) or "raise" (one synchronisation).

    Returns:
        Tensor[N]: metres per pixel at each box centre ((x1 + x2) / 2, (y1 + y2) / 2), on the boxes' device, in
        the boxes' dtype (float32 for half-precision boxes).
    """
    if not isinstance(boxes, Tensor):
        raise ValueError(f"boxes: expected a Tensor[N, 4], got {type(boxes).__name__}")
    if boxes.ndim != 2 or boxes.shape[-1] != 4:
        raise ValueError(f"boxes: expected a Tensor[N, 4], got shape {tuple(boxes.shape)}")
    if not boxes.is_floating_point():
        raise ValueError(f"boxes: expected a floating dtype, got {boxes.dtype}")
    width_f, height_f, hfov = _check_camera(width, height, hfov_deg)
    h = _check_altitude(altitude_m)
    yaw, pitch, roll = _check_attitude(yaw_deg, pitch_deg, roll_deg)
    check_choice("above_horizon", above_horizon, INVALID_POLICIES)
    out_dtype = torch.float32 if boxes.dtype in (torch.float16, torch.bfloat16) else boxes.dtype
    b = boxes.to(_work_dtype(boxes.device))
    cu = (b[:, 0] + b[:, 2]) * 0.5
    cv = (b[:, 1] + b[:, 3]) * 0.5
    g, valid = _gsd(cu, cv, width_f, height_f, hfov, h, _rotation(0.0, pitch, roll), kind)
    (g,) = _apply_policy(
        (g,), valid, above_horizon, ("box centre u", "box centre v"), (cu, cv),
        "box centre(s) lie at or above the horizon", "above_horizon",
        _pose_label(h, yaw, pitch, roll) + _pitch_hint(pitch),
    )  # fmt: skip
    return g.to(out_dtype)


# ---------------------------------------------------------------------------------------------------------------
# CameraPose
# ---------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraPose:
    """Where a camera is and where it looks: position (WGS84), height above the sea and attitude.

    The methods call the module functions with this pose and a camera from `maritime_sod.tiling.camera` (a
    `Camera` or a preset name), optionally resized to the image the pixels refer to (`camera.with_size`).

    Attributes:
        latitude, longitude (float): degrees, WGS84; latitude in [-90, 90], longitude in [-180, 180].
        altitude_m (float): height above the sea surface in metres, > 0.
        yaw_deg (float): heading, clockwise from north (module docstring).
        pitch_deg (float): DJI gimbal pitch in [-90, 90]: 0 = horizon, -90 = straight down (default).
        roll_deg (float): positive = right side of the image down, in [-180, 180].

    Example:
        >>> pose = CameraPose(63.43, 10.39, 100.0, yaw_deg=90.0)
        >>> e, n = pose.pixel_to_ground(3840.0, 1080.0, "dji_mavic_4k")  # right edge, nadir, heading east
        >>> round(e, 6), round(n, 3)
        (0.0, -63.707)
    """

    latitude: float
    longitude: float
    altitude_m: float
    yaw_deg: float = 0.0
    pitch_deg: float = -90.0
    roll_deg: float = 0.0

    def __post_init__(self) -> None:
        lat, lon = _check_lat0_lon0(self.latitude, self.longitude, ("latitude", "longitude"))
        yaw, pitch, roll = _check_attitude(self.yaw_deg, self.pitch_deg, self.roll_deg)
        for name, value in (
            ("latitude", lat),
            ("longitude", lon),
            ("altitude_m", _check_altitude(self.altitude_m)),
            ("yaw_deg", yaw),
            ("pitch_deg", pitch),
            ("roll_deg", roll),
        ):
            object.__setattr__(self, name, value)

    @property
    def attitude(self) -> dict:
        """`altitude_m`, `yaw_deg`, `pitch_deg`, `roll_deg` as keywords for the module functions."""
        return {
            "altitude_m": self.altitude_m,
            "yaw_deg": self.yaw_deg,
            "pitch_deg": self.pitch_deg,
            "roll_deg": self.roll_deg,
        }

    @staticmethod
    def _intrinsics(camera: Union[Camera, str], size: Optional[Tuple[int, int]]) -> dict:
        cam = get_camera(camera)
        if size is not None:
            if not (isinstance(size, (tuple, list)) and len(size) == 2):
                raise ValueError(f"size: expected None or (width, height), got {size!r}")
            cam = cam.with_size(*size)
        return {"width": cam.width, "height": cam.height, "hfov_deg": cam.hfov_deg}

    def pixel_to_ground(
        self, u: ArrayLike, v: ArrayLike, camera: Union[Camera, str], *, size=None, above_horizon: str = "raise"
    ) -> Tuple[Any, Any]:
        """`pixel_to_ground` with this pose; `size`: (width, height) of a resized image of `camera`."""
        return pixel_to_ground(u, v, **self._intrinsics(camera, size), **self.attitude, above_horizon=above_horizon)

    def ground_to_pixel(
        self, east_m: ArrayLike, north_m: ArrayLike, camera: Union[Camera, str], *, size=None,
        behind_camera: str = "raise",
    ) -> Tuple[Any, Any]:  # fmt: skip
        """`ground_to_pixel` with this pose."""
        return ground_to_pixel(
            east_m, north_m, **self._intrinsics(camera, size), **self.attitude, behind_camera=behind_camera
        )

    def pixel_to_latlon(
        self, u: ArrayLike, v: ArrayLike, camera: Union[Camera, str], *, size=None, above_horizon: str = "raise"
    ) -> Tuple[Any, Any]:
        """`pixel_to_latlon` with this pose."""
        return pixel_to_latlon(
            u, v, **self._intrinsics(camera, size), latitude=self.latitude, longitude=self.longitude,
            **self.attitude, above_horizon=above_horizon,
        )  # fmt: skip

    def latlon_to_pixel(
        self, lat: ArrayLike, lon: ArrayLike, camera: Union[Camera, str], *, size=None, behind_camera: str = "raise"
    ) -> Tuple[Any, Any]:
        """`latlon_to_pixel` with this pose."""
        return latlon_to_pixel(
            lat, lon, **self._intrinsics(camera, size), latitude=self.latitude, longitude=self.longitude,
            **self.attitude, behind_camera=behind_camera,
        )  # fmt: skip

    def ground_sample_distance(
        self, u: ArrayLike, v: ArrayLike, camera: Union[Camera, str], *, size=None, above_horizon: str = "raise"
    ) -> Any:
        """`ground_sample_distance` with this pose."""
        return ground_sample_distance(
            u, v, **self._intrinsics(camera, size), **self.attitude, above_horizon=above_horizon
        )

    def box_gsd(
        self, boxes: Tensor, camera: Union[Camera, str], *, size=None, above_horizon: str = "nan"
    ) -> Tensor:
        """`box_gsd` with this pose."""
        return box_gsd(boxes, **self._intrinsics(camera, size), **self.attitude, above_horizon=above_horizon)
