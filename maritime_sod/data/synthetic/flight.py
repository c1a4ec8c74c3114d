"""Synthetic drone flights: a video of persistent, drifting objects over one consistent sea, with DJI telemetry
and ground truth (MOTChallenge boxes and every object's true latitude/longitude per frame).

Scenarios (`plan_flight`; frames at `fps`, default 10; nadir camera unless `pitch_deg` is given):

- `descent`: the drone descends from 150 m to 10 m, linearly over the frames, straight above a swimmer and a small
  boat (length <= 5 m) drifting side by side with a weak current (0.05-0.15 m/s); heading north.
- `sweep`: a lawn-mower pattern over six swimmers scattered over about 130 m x 70 m and drifting with a common
  current (0.1-0.3 m/s, +-0.05 m/s each): three 80 m legs north-south, 50 m apart, joined by half-circle turns, at
  constant ground speed, the altitude rising linearly from 60 m to 100 m along the path, the camera heading along
  the track (so the yaw turns through the turns).
- `hover`: a fixed position at 50 m over two swimmers, a boat, a life ring (all drifting, 0.3-0.5 m/s) and an
  anchored buoy.

Each scenario also has a few floating non-targets (debris, never annotated). Everything is deterministic per
`seed` (the same seed gives the same frames, byte for byte, and the same files).

World. Positions are east/north metres on the sea plane around a home point (`home_lat`, `home_lon`, default
63.47 N 10.38 E, the Trondheimsfjord; nothing depends on it), turned into WGS84 with `maritime_sod.geo`
(`enu_to_latlon`, the tangent plane at home). Camera poses use the conventions of `maritime_sod.geo` (yaw clockwise
from north, DJI gimbal pitch: -90 = straight down).

How a frame is drawn (the steps of `maritime_sod.data.synthetic.scene.render`, split into what is fixed on the sea
and what belongs to one frame):

1. Sea canvases, once per flight: the renderer's sea (`sea.sample_sea_params`, `sea_fields`, `shade_sea`: waves
   in metres, whitecaps, streaks, glitter field) is shaded on north-up canvases in ground coordinates that cover
   the camera footprints of the flight. One canvas cannot resolve the sea at 10 m and cover it at 150 m, so there
   are levels, each twice as coarse as the next (a frame uses the level whose resolution is between 0.625 and
   1.25 times its ground sample distance). A finer level is its coarser parent resampled plus its own high
   frequencies (a Laplacian pyramid), so the waves do not change when the descent switches level. Canvases hold
   at most `MAX_CANVAS_PX` pixels (a larger area is drawn coarser: the sweep's canvas is up to 1.55x coarser
   than its 60 m frames at 1920x1080, like `render`'s own 4K frames, whose sea is composed at half resolution). The sea's
   vignetting and illumination ramp (camera effects in `render`) are left out, and its sun glitter patch is fixed
   on the sea instead of following the camera.
2. Per frame: the camera's footprint is sampled from the canvas with one `cv2.warpPerspective` (the ground plane
   maps to the image by a homography for any position, yaw, pitch and altitude, built from `geo.pixel_to_ground`
   at the image corners), then, as in `render`: sun-glint sparkles drawn afresh from the warped glitter field,
   object shadows and splashes (`objects.draw_effects`, blended in image space), the objects and debris at their
   ground positions (`objects.rasterize`, the polygons projected through the same homography, so their size
   follows the altitude), blur and fresh sensor noise. No earlier JPEG pass: the MP4 encoding is the compression.

Truth. A box is the tight box of the object's drawn mask (as in `render`), listed when the mask has at least
`MIN_AREA_PX` pixels inside the frame (objects at the border give the box of their visible part). The object's
true position is its ground position (the centre of its shape).

Files (`write_flight`): `flight.mp4` (mp4v), `flight.srt` (DJI's bracket format, one record per frame:
`maritime_sod.telemetry.write_srt`), `gt.txt` (MOTChallenge), `truth.csv` (every object every frame: lat/lon,
east/north, visibility, box) and `flight.json` (the plan: camera, fps, home, objects, sea).

Cost at 1920x1080 on one (shared) CPU core: about 0.15 s per frame plus 2-15 s per canvas (the descent has four
canvases of about 5 MP, the sweep one of 16 MP; the sweep's shading peaks at about 2.6 GB of memory).
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import cv2
import numpy as np

from ...classes import CLASS_NAMES
from ...validation import check_int
from ...tiling.camera import Camera, get_camera
from .geometry import ViewGeometry
from .objects import ObjectSpec, build_distractor, build_object, draw_effects, rasterize
from .sea import get_sea_condition, sample_sea_params, sea_fields, shade_sea

__all__ = [
    "SCENARIOS",
    "DEFAULT_FRAMES",
    "FLIGHT_VERSION",
    "MAX_CANVAS_PX",
    "MIN_AREA_PX",
    "FlightPose",
    "FlightObject",
    "FlightPlan",
    "ObjectTruth",
    "FlightFrame",
    "plan_flight",
    "render_flight",
    "write_flight",
    "read_truth",
]

#: Scenario names of `plan_flight`.
SCENARIOS = ("descent", "sweep", "hover")
#: Frames of each scenario when `frames` is None.
DEFAULT_FRAMES: Dict[str, int] = {"descent": 140, "sweep": 300, "hover": 100}
#: Version of what a flight looks like; bump it when a change alters the frames or truth of a (scenario, seed), so
#: benchmark caches are not reused.
FLIGHT_VERSION = "1"
#: Largest sea canvas (pixels); a larger area is drawn at a coarser resolution.
MAX_CANVAS_PX = 16_000_000
#: Smallest mask (pixels inside the frame) listed in the ground truth (the renderer's `SceneConfig.min_area_px`).
MIN_AREA_PX = 6
#: Sea conditions a flight draws from (no `glitter`/`dark`: a glitter patch fixed on the sea would sweep through
#: the frames unlike the real sun glint, and the dark condition is rare at sea in daylight).
FLIGHT_SEA_CONDITIONS = ("calm_blue", "calm_green", "choppy_blue", "choppy_turquoise", "greygreen_foam")

_DEFAULT_HOME = (63.47, 10.38)
_START = _dt.datetime(2023, 6, 1, 12, 0, 0)
# A canvas may be this much coarser than the finest frame that uses it (levels then differ by 2x: 0.625..1.25).
_LEVEL_SLACK = 1.25
# Gaussian sigma (in fine-level pixels, per unit of parent/fine resolution ratio) separating a parent's band from a
# level's own high frequencies: the half-power point of exp(-s^2 k^2 / 2) at the sea's cutoff 0.8 pi / (2 px).
_BAND_SIGMA = 0.94


# ---------------------------------------------------------------------------------------------------------------
# Plan
# ---------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FlightPose:
    """The camera of one frame.

    Attributes:
        frame: 1-based frame number (MOTChallenge numbering).
        time_s: video time of the frame, (frame - 1) / fps.
        east_m, north_m: camera position on the sea plane, metres from home.
        altitude_m: height above the sea.
        yaw_deg: heading of the camera, clockwise from north.
        pitch_deg: DJI gimbal pitch (-90 = straight down).
        roll_deg: roll (0 in every scenario).
    """

    frame: int
    time_s: float
    east_m: float
    north_m: float
    altitude_m: float
    yaw_deg: float
    pitch_deg: float = -90.0
    roll_deg: float = 0.0


@dataclass
class FlightObject:
    """An object of the flight: its look (`spec`, from `objects.build_object`) and its motion on the sea.

    Attributes:
        object_id: 1-based id (the MOTChallenge ground-truth id); 0 for debris (never annotated).
        spec: the object's shape, at physical size.
        east_m, north_m: position at time 0, metres from home.
        velocity_e, velocity_n: drift in m/s.
        heading_rad: orientation on the sea, counter-clockwise from east (the spec's `u` axis points there).
    """

    object_id: int
    spec: ObjectSpec
    east_m: float
    north_m: float
    velocity_e: float
    velocity_n: float
    heading_rad: float

    @property
    def category_id(self) -> int:
        return int(self.spec.category_id)

    def position(self, time_s: float) -> Tuple[float, float]:
        """(east, north) in metres at `time_s`."""
        return self.east_m + self.velocity_e * time_s, self.north_m + self.velocity_n * time_s


@dataclass
class FlightPlan:
    """Everything a flight renders from (built by `plan_flight`)."""

    scenario: str
    seed: int
    camera: Camera
    fps: float
    home_lat: float
    home_lon: float
    poses: List[FlightPose]
    objects: List[FlightObject]
    debris: List[FlightObject]
    sea_condition: str
    start: _dt.datetime = _START

    @property
    def num_frames(self) -> int:
        return len(self.poses)

    def telemetry(self) -> list:
        """One `maritime_sod.telemetry.TelemetryRecord` per frame (the SRT that `write_flight` writes)."""
        from ...geo import enu_to_latlon
        from ...telemetry import TelemetryRecord

        e = np.array([p.east_m for p in self.poses])
        n = np.array([p.north_m for p in self.poses])
        lat, lon = enu_to_latlon(e, n, self.home_lat, self.home_lon)
        out = []
        step = 1.0 / self.fps
        for p, la, lo in zip(self.poses, lat.tolist(), lon.tolist()):
            yaw = (p.yaw_deg + 180.0) % 360.0 - 180.0
            out.append(TelemetryRecord(
                index=p.frame, start_s=p.time_s, end_s=p.time_s + step,
                datetime=self.start + _dt.timedelta(seconds=round(p.time_s, 3)), latitude=la, longitude=lo,
                rel_altitude_m=p.altitude_m, gimbal_pitch_deg=p.pitch_deg, gimbal_yaw_deg=yaw,
                gimbal_roll_deg=p.roll_deg, heading_deg=yaw))
        return out

    def to_dict(self) -> dict:
        """JSON-ready description (what `flight.json` holds)."""
        from ...geo import enu_to_latlon

        def obj(o: FlightObject) -> dict:
            lat, lon = enu_to_latlon(o.east_m, o.north_m, self.home_lat, self.home_lon)
            return {"object_id": o.object_id, "category_id": o.category_id,
                    "class": CLASS_NAMES.get(o.category_id, "debris"), "kind": o.spec.kind,
                    "length_m": round(o.spec.length_m, 3), "width_m": round(o.spec.width_m, 3),
                    "start_lat": lat, "start_lon": lon, "start_east_m": o.east_m, "start_north_m": o.north_m,
                    "velocity_e_mps": o.velocity_e, "velocity_n_mps": o.velocity_n,
                    "heading_deg": math.degrees(o.heading_rad)}

        alts = [p.altitude_m for p in self.poses]
        return {
            "scenario": self.scenario, "seed": self.seed, "frames": self.num_frames, "fps": self.fps,
            "camera": self.camera.name, "width": self.camera.width, "height": self.camera.height,
            "hfov_deg": self.camera.hfov_deg, "home_lat": self.home_lat, "home_lon": self.home_lon,
            "altitude_m": [min(alts), max(alts)], "sea_condition": self.sea_condition,
            "start": self.start.isoformat(), "flight_version": FLIGHT_VERSION,
            "objects": [obj(o) for o in self.objects], "debris": [obj(o) for o in self.debris],
        }


def _resolve_camera(camera: Union[str, Camera], size: Optional[Tuple[int, int]]) -> Camera:
    if isinstance(camera, str):
        cam = get_camera(camera)
    elif isinstance(camera, Camera):
        cam = camera
    else:
        raise ValueError(f"camera: expected a camera preset name or a Camera, got {type(camera).__name__}")
    if size is not None:
        if not (isinstance(size, (tuple, list)) and len(size) == 2):
            raise ValueError(f"size: expected (width, height) in pixels, got {size!r}")
        w, h = (check_int("size", v, 16) for v in size)
        cam = cam.with_size(w, h)
    return cam


def _current(rng: np.random.Generator, lo: float, hi: float) -> Tuple[float, float]:
    speed = float(rng.uniform(lo, hi))
    direction = float(rng.uniform(0, 2 * math.pi))
    return speed * math.cos(direction), speed * math.sin(direction)


def _object(rng: np.random.Generator, object_id: int, category_id: int, at_time: float, east: float, north: float,
            velocity: Tuple[float, float], max_length_m: Optional[float] = None) -> FlightObject:
    """An object of class `category_id` that is at (east, north) at time `at_time` (drifting, no wake)."""
    spec = build_object(category_id, rng) if category_id else build_distractor(rng)
    for _ in range(20):
        if max_length_m is None or spec.length_m <= max_length_m:
            break
        spec = build_object(category_id, rng)
    spec.speed = 0.0  # drifting: no wake
    heading = float(rng.uniform(0, 2 * math.pi))
    ve, vn = velocity
    return FlightObject(object_id, spec, east - ve * at_time, north - vn * at_time, ve, vn, heading)


def _debris(rng: np.random.Generator, count: int, box: Tuple[float, float, float, float],
            velocity: Tuple[float, float]) -> List[FlightObject]:
    out = []
    for _ in range(count):
        e, n = float(rng.uniform(box[0], box[2])), float(rng.uniform(box[1], box[3]))
        out.append(_object(rng, 0, 0, 0.0, e, n, velocity))
    return out


def _plan_descent(rng, n: int, fps: float, pitch: float):
    duration = (n - 1) / fps
    alts = np.linspace(150.0, 10.0, n)
    poses = [FlightPose(i + 1, i / fps, 0.0, 0.0, float(a), 0.0, pitch) for i, a in enumerate(alts)]
    cur = _current(rng, 0.05, 0.15)
    # where they are at the end of the descent: side by side near the centre of the 10 m view (11 m x 6 m)
    swimmer = _object(rng, 1, 1, duration, -1.4, 0.5, cur)
    boat = _object(rng, 2, 2, duration, 1.8, -0.3, cur, max_length_m=5.0)
    debris = _debris(rng, 2, (-12.0, -8.0, 12.0, 8.0), cur)
    return poses, [swimmer, boat], debris


def _sweep_path(n: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points of the lawn-mower path at n equal arc lengths: east, north, yaw (deg), path fraction in [0, 1]."""
    leg, spacing = 80.0, 50.0
    r = spacing / 2.0
    pieces = []  # (length, fn(s) -> (e, n, yaw))
    pieces.append((leg, lambda s: (0.0, s, 0.0)))
    pieces.append((math.pi * r, lambda s: (r - r * math.cos(s / r), leg + r * math.sin(s / r),
                                           math.degrees(s / r))))
    pieces.append((leg, lambda s: (spacing, leg - s, 180.0)))
    pieces.append((math.pi * r, lambda s: (spacing + r - r * math.cos(s / r), -r * math.sin(s / r),
                                           180.0 - math.degrees(s / r))))
    pieces.append((leg, lambda s: (2 * spacing, s, 0.0)))
    total = sum(p[0] for p in pieces)
    es, ns, ys = [], [], []
    for s in np.linspace(0.0, total, n):
        for length, fn in pieces:
            if s <= length + 1e-9:
                e, nn, y = fn(min(s, length))
                break
            s -= length
        es.append(e)
        ns.append(nn)
        ys.append(y)
    return np.array(es), np.array(ns), np.array(ys), np.linspace(0.0, 1.0, n)


def _plan_sweep(rng, n: int, fps: float, pitch: float):
    e, nn, yaw, frac = _sweep_path(n)
    alts = 60.0 + 40.0 * frac
    poses = [FlightPose(i + 1, i / fps, float(e[i]), float(nn[i]), float(alts[i]), float(yaw[i]), pitch)
             for i in range(n)]
    cur = _current(rng, 0.1, 0.3)
    duration = (n - 1) / fps
    objects: List[FlightObject] = []
    placed: List[Tuple[float, float]] = []
    while len(objects) < 6:
        for _ in range(200):
            pe, pn = float(rng.uniform(-15.0, 115.0)), float(rng.uniform(5.0, 75.0))
            if all(math.hypot(pe - a, pn - b) >= 15.0 for a, b in placed):
                break
        placed.append((pe, pn))
        own = (cur[0] + float(rng.uniform(-0.05, 0.05)), cur[1] + float(rng.uniform(-0.05, 0.05)))
        # positions are drawn for the middle of the flight, so drift keeps them inside the swept area
        objects.append(_object(rng, len(objects) + 1, 1, duration / 2, pe, pn, own))
    debris = _debris(rng, 4, (-15.0, 5.0, 115.0, 75.0), cur)
    return poses, objects, debris


def _plan_hover(rng, n: int, fps: float, pitch: float):
    poses = [FlightPose(i + 1, i / fps, 0.0, 0.0, 50.0, 0.0, pitch) for i in range(n)]
    cur = _current(rng, 0.3, 0.5)
    duration = (n - 1) / fps
    # positions at mid-flight, inside the 54 m x 31 m view
    spots = [(-12.0, 6.0), (9.0, -6.0), (-4.0, -7.0), (14.0, 7.0), (2.0, 3.0)]
    classes = [1, 1, 2, 4, 5]
    objects = []
    for i, ((pe, pn), cid) in enumerate(zip(spots, classes)):
        vel = (0.0, 0.0) if cid == 5 else cur  # the buoy is anchored
        objects.append(_object(rng, i + 1, cid, duration / 2, pe + float(rng.uniform(-2, 2)),
                               pn + float(rng.uniform(-2, 2)), vel, max_length_m=8.0 if cid == 2 else None))
    debris = _debris(rng, 3, (-20.0, -10.0, 20.0, 10.0), cur)
    return poses, objects, debris


_PLANNERS: Dict[str, Callable] = {"descent": _plan_descent, "sweep": _plan_sweep, "hover": _plan_hover}


def plan_flight(scenario: str, frames: Optional[int] = None, seed: int = 0,
                camera: Union[str, Camera] = "dji_m210_1080p", size: Optional[Tuple[int, int]] = None,
                fps: float = 10.0, pitch_deg: float = -90.0, home: Tuple[float, float] = _DEFAULT_HOME,
                sea_condition: Optional[str] = None) -> FlightPlan:
    """Plan a flight: camera poses per frame, the objects and their drift, the sea (see the module docstring).

    Args:
        scenario: "descent", "sweep" or "hover".
        frames: number of frames (>= 2; None: `DEFAULT_FRAMES[scenario]`). The path is the same whatever the
            number (more frames: smaller steps).
        seed: the same seed gives the same flight.
        camera: a preset name of `maritime_sod.tiling.camera` or a Camera.
        size: (width, height) to render at instead of the camera's native size (same field of view).
        fps: frames per second of the video (> 0).
        pitch_deg: DJI gimbal pitch of every frame, in [-90, -45] (-90: nadir).
        home: (latitude, longitude) of the origin of the east/north metres.
        sea_condition: a name of `sea.SEA_CONDITIONS` (default: drawn from `FLIGHT_SEA_CONDITIONS`).

    Returns:
        FlightPlan.
    """
    if scenario not in _PLANNERS:
        raise ValueError(f"scenario: expected one of {list(SCENARIOS)}, got {scenario!r}")
    n = DEFAULT_FRAMES[scenario] if frames is None else check_int("frames", frames, 2)
    seed = check_int("seed", seed, 0)
    cam = _resolve_camera(camera, size)
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive number, got {fps!r}")
    if isinstance(pitch_deg, bool) or not isinstance(pitch_deg, (int, float)) or not -90.0 <= pitch_deg <= -45.0:
        raise ValueError(f"pitch_deg: expected degrees in [-90, -45] (-90 = straight down), got {pitch_deg!r}")
    lat, lon = home
    if not (-80.0 <= float(lat) <= 80.0 and -180.0 <= float(lon) <= 180.0):
        raise ValueError(f"home: expected (latitude in [-80, 80], longitude in [-180, 180]), got {home!r}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, SCENARIOS.index(scenario)]))
    if sea_condition is None:
        sea_condition = FLIGHT_SEA_CONDITIONS[int(rng.integers(len(FLIGHT_SEA_CONDITIONS)))]
    get_sea_condition(sea_condition)
    poses, objects, debris = _PLANNERS[scenario](rng, n, float(fps), float(pitch_deg))
    return FlightPlan(scenario, seed, cam, float(fps), float(lat), float(lon), poses, objects, debris, sea_condition)


# ---------------------------------------------------------------------------------------------------------------
# Geometry: the ground plane <-> image homography of a pose
# ---------------------------------------------------------------------------------------------------------------


def _homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """3x3 H with dst ~ H src for 4 point pairs (ndarray[4, 2] each), float64, H[2, 2] = 1."""
    a = np.zeros((8, 8))
    b = np.zeros(8)
    for i, ((x, y), (u, v)) in enumerate(zip(src, dst)):
        a[2 * i] = [x, y, 1, 0, 0, 0, -u * x, -u * y]
        a[2 * i + 1] = [0, 0, 0, x, y, 1, -v * x, -v * y]
        b[2 * i], b[2 * i + 1] = u, v
    h = np.linalg.solve(a, b)
    return np.append(h, 1.0).reshape(3, 3)


def _apply(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points ndarray[N, 2] through the homography `h` -> ndarray[N, 2]."""
    q = pts @ h[:, :2].T + h[:, 2]
    return q[:, :2] / q[:, 2:3]


@dataclass
class _View:
    """Ground -> image mapping of one pose: `to_image` maps camera-relative (east, north) metres to continuous
    pixels; `footprint` holds the world (east, north) of the image corners; `gsd` is at the image centre."""

    to_image: np.ndarray
    to_ground: np.ndarray
    origin: Tuple[float, float]
    footprint: np.ndarray
    gsd: float


def _view(pose: FlightPose, cam: Camera) -> _View:
    from ...geo import ground_sample_distance, pixel_to_ground

    w, h = cam.width, cam.height
    corners = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
    kw = dict(width=w, height=h, hfov_deg=cam.hfov_deg, altitude_m=pose.altitude_m, yaw_deg=pose.yaw_deg,
              pitch_deg=pose.pitch_deg, roll_deg=pose.roll_deg)
    e, n = pixel_to_ground(corners[:, 0], corners[:, 1], **kw)
    ground = np.stack([e, n], axis=1)
    to_image = _homography(ground, corners)
    to_ground = _homography(corners, ground)
    gsd = float(ground_sample_distance(w / 2.0, h / 2.0, **kw))
    world = ground + np.array([pose.east_m, pose.north_m])
    return _View(to_image, to_ground, (pose.east_m, pose.north_m), world, gsd)


# ---------------------------------------------------------------------------------------------------------------
# Sea canvases
# ---------------------------------------------------------------------------------------------------------------


@dataclass
class _Canvas:
    """A north-up sea canvas: pixel (i, j) has its centre at east = east0 + (i + 0.5) res, north = north0 -
    (j + 0.5) res."""

    rgb: np.ndarray  # uint8 [H, W, 3]
    glitter: Optional[np.ndarray]  # float32 [H, W]
    east0: float
    north0: float
    res: float
    float_rgb: Optional[np.ndarray] = None  # kept while a finer level is built from it


def _canvas_levels(views: Sequence[_View]) -> Tuple[List[int], Dict[int, Tuple[float, Tuple[float, ...]]]]:
    """Level of each frame and, per level, (resolution, (east_min, north_min, east_max, north_max))."""
    gmin = min(v.gsd for v in views)
    base = _LEVEL_SLACK * gmin
    level = [max(0, int(math.floor(math.log2(v.gsd / gmin) + 1e-9))) for v in views]
    spec: Dict[int, Tuple[float, Tuple[float, ...]]] = {}
    for k in sorted(set(level)):
        pts = np.concatenate([v.footprint for v, lv in zip(views, level) if lv <= k])
        res = base * 2 ** k
        lo, hi = pts.min(0) - 4 * res, pts.max(0) + 4 * res
        area = float(np.prod(hi - lo))
        res = max(res, math.sqrt(area / MAX_CANVAS_PX))
        spec[k] = (res, (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))
    return level, spec


def _canvas_geometry(res: float, bounds: Tuple[float, ...], hfov: float) -> ViewGeometry:
    """Nadir geometry of a canvas of `res` m/px over `bounds`: a "camera" whose view spans the canvas at the
    flight camera's field of view, so that Fresnel reflection and haze vary over it as over a frame."""
    wc = max(8, int(math.ceil((bounds[2] - bounds[0]) / res)))
    hc = max(8, int(math.ceil((bounds[3] - bounds[1]) / res)))
    altitude = (wc * res / 2.0) / math.tan(math.radians(hfov) / 2.0)
    return ViewGeometry(wc, hc, altitude, 90.0, res)


def _shade(res: float, bounds: Tuple[float, ...], hfov: float, params, rng: np.random.Generator):
    """The renderer's sea (float RGB [Hc, Wc, 3], glitter [Hc, Wc] or None) on a canvas over `bounds`."""
    geom = _canvas_geometry(res, bounds, hfov)
    wc, hc = geom.width, geom.height
    fields = sea_fields(geom, params, rng, max_width=wc, max_grid_px=wc * hc // 4 + 4096)
    col, glitter = shade_sea(geom, fields, params, rng)
    return col, glitter


def _build_canvases(plan: FlightPlan, levels: Dict[int, Tuple[float, Tuple[float, ...]]], params,
                    seed_seq: np.random.SeedSequence) -> Dict[int, _Canvas]:
    """The sea canvas of every level, coarsest first (each finer one built on its parent)."""
    out: Dict[int, _Canvas] = {}
    parent: Optional[_Canvas] = None
    parent_glitter: Optional[np.ndarray] = None
    for k, child_seq in zip(sorted(levels, reverse=True), seed_seq.spawn(len(levels))):
        res, bounds = levels[k]
        rng = np.random.default_rng(child_seq)
        col, glitter = _shade(res, bounds, plan.camera.hfov_deg, params, rng)
        hc, wc = col.shape[:2]
        if parent is not None:
            # Laplacian pyramid: the parent's band (resampled) plus this level's own high frequencies
            ratio = parent.res / res
            m = np.array([[1.0 / ratio, 0.0, (bounds[0] - parent.east0) / parent.res + 0.5 / ratio - 0.5],
                          [0.0, 1.0 / ratio, (parent.north0 - bounds[3]) / parent.res + 0.5 / ratio - 0.5]])
            flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
            base = cv2.warpAffine(parent.float_rgb, m, (wc, hc), flags=flags, borderMode=cv2.BORDER_REFLECT)
            sigma = _BAND_SIGMA * ratio
            col = base + (col - cv2.GaussianBlur(col, (0, 0), sigma))
            if glitter is not None and parent_glitter is not None:
                gbase = cv2.warpAffine(parent_glitter, m, (wc, hc), flags=flags, borderMode=cv2.BORDER_REFLECT)
                glitter = np.clip(gbase + (glitter - cv2.GaussianBlur(glitter, (0, 0), sigma)), 0.0, 1.0)
            parent.float_rgb = None
        canvas = _Canvas(cv2.convertScaleAbs(col, alpha=255.0), glitter, bounds[0], bounds[3], res, col)
        out[k] = canvas
        parent, parent_glitter = canvas, glitter
    if parent is not None:
        parent.float_rgb = None
    return out


# ---------------------------------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------------------------------


class _PlacedSpec(ObjectSpec):
    """An ObjectSpec whose object-local metres map to pixels through a homography (`extra["_to_image"]`): the
    renderer's rasteriser and effects then draw it at its ground position for any camera pose."""

    def to_pixels(self, pts: np.ndarray, factor: float = 1.0) -> np.ndarray:
        return _apply(self.extra["_to_image"], np.asarray(pts, dtype=np.float64)) / factor


def _placed(spec: ObjectSpec) -> _PlacedSpec:
    values = {f.name: getattr(spec, f.name) for f in dataclasses.fields(ObjectSpec)}
    values["extra"] = dict(spec.extra)
    return _PlacedSpec(**values)


@dataclass(frozen=True)
class ObjectTruth:
    """One object in one frame.

    Attributes:
        object_id, category_id, kind: as in FlightObject / ObjectSpec.
        lat, lon: true WGS84 position; east_m, north_m: the same in metres from home.
        box: (x1, y1, x2, y2) of the drawn mask in pixels, or None when fewer than `MIN_AREA_PX` pixels show.
        area: mask pixels inside the frame.
    """

    object_id: int
    category_id: int
    kind: str
    lat: float
    lon: float
    east_m: float
    north_m: float
    box: Optional[Tuple[float, float, float, float]]
    area: int


@dataclass
class FlightFrame:
    """A rendered frame: its pose, the image (ndarray[H, W, 3] uint8 RGB) and the truth of every object."""

    pose: FlightPose
    image: np.ndarray
    truth: List[ObjectTruth] = field(default_factory=list)


def _place(obj: FlightObject, spec: _PlacedSpec, view: _View, time_s: float) -> Tuple[float, float]:
    e, n = obj.position(time_s)
    c, s = math.cos(obj.heading_rad), math.sin(obj.heading_rad)
    local_to_ground = np.array([[c, -s, e - view.origin[0]], [s, c, n - view.origin[1]], [0.0, 0.0, 1.0]])
    h = view.to_image @ local_to_ground
    spec.extra["_to_image"] = h
    cx, cy = h[0, 2] / h[2, 2], h[1, 2] / h[2, 2]
    # local scale (px per metre): sqrt |det| of the Jacobian of the projective map at the origin
    j = np.array([[h[0, 0] - cx * h[2, 0], h[0, 1] - cx * h[2, 1]],
                  [h[1, 0] - cy * h[2, 0], h[1, 1] - cy * h[2, 1]]]) / h[2, 2]
    scale = math.sqrt(abs(float(np.linalg.det(j))))
    spec.center = (float(cx), float(cy))
    spec.angle = obj.heading_rad  # ground frame: draw_effects turns the sun's ground direction into local axes
    spec.scale = (scale, scale)
    return e, n


def _blend_effects(img: np.ndarray, foam: np.ndarray, shadow: np.ndarray, exposure: float) -> None:
    """Object foam (splashes, foam debris) and shadows into the frame, as `sea.shade_sea` mixes them."""
    active = (foam > 0.002) | (shadow > 0.002)
    if not active.any():
        return
    ys, xs = np.nonzero(active.any(1))[0], np.nonzero(active.any(0))[0]
    y0, y1, x0, x1 = ys[0], ys[-1] + 1, xs[0], xs[-1] + 1
    f = foam[y0:y1, x0:x1, None]
    sh = shadow[y0:y1, x0:x1, None]
    patch = img[y0:y1, x0:x1].astype(np.float32)
    foam_rgb = np.array([0.86, 0.90, 0.92], np.float32) * np.float32(255.0 * (0.8 + 0.2 * exposure))
    patch = (patch * (1.0 - f) + foam_rgb * f) * (1.0 - sh)
    img[y0:y1, x0:x1] = np.clip(patch + 0.5, 0, 255).astype(np.uint8)


def render_flight(plan: FlightPlan) -> Iterator[FlightFrame]:
    """Render the frames of `plan` in order (a generator: one frame in memory at a time, plus the sea canvases).

    Yields:
        FlightFrame for frames 1 .. plan.num_frames.
    """
    from ...geo import enu_to_latlon
    from .scene import add_sensor_noise, add_sparkles  # the renderer's own sparkles and sensor noise

    cam = plan.camera
    w, h = cam.width, cam.height
    views = [_view(p, cam) for p in plan.poses]
    level_of, levels = _canvas_levels(views)
    root = np.random.SeedSequence([plan.seed, SCENARIOS.index(plan.scenario), 7])
    sea_seq, canvas_seq, frame_seq = root.spawn(3)
    # one sea look for the whole flight, drawn on the coarsest canvas's geometry
    geom = _canvas_geometry(*levels[max(levels)], cam.hfov_deg)
    params = sample_sea_params(get_sea_condition(plan.sea_condition), geom, np.random.default_rng(sea_seq))
    params = dataclasses.replace(params, vignette=0.0, gradient=(0.0, 0.0), jpeg_pre_quality=None)
    canvases = _build_canvases(plan, levels, params, canvas_seq)
    specs = {id(o): _placed(o.spec) for o in plan.objects + plan.debris}
    lights = np.random.default_rng(root.spawn(1)[0]).uniform(0, 2 * math.pi)
    for s in specs.values():
        s.extra["light_dir"] = float(lights)
    frame_seqs = frame_seq.spawn(len(plan.poses))
    for pose, view, k, fseq in zip(plan.poses, views, level_of, frame_seqs):
        rng = np.random.default_rng(fseq)
        canvas = canvases[k]
        # frame pixel index (x, y) -> continuous pixel -> ground (camera-relative) -> world -> canvas index
        px = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
        to_canvas = np.array([[1.0 / canvas.res, 0.0, (view.origin[0] - canvas.east0) / canvas.res - 0.5],
                              [0.0, -1.0 / canvas.res, (canvas.north0 - view.origin[1]) / canvas.res - 0.5],
                              [0.0, 0.0, 1.0]])
        m = to_canvas @ view.to_ground @ px
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        img = cv2.warpPerspective(canvas.rgb, m, (w, h), flags=flags, borderMode=cv2.BORDER_REFLECT)
        if canvas.glitter is not None and params.glitter > 0:
            glitter = cv2.warpPerspective(canvas.glitter, m, (w, h), flags=flags, borderMode=cv2.BORDER_REFLECT)
            add_sparkles(img, glitter, 1, params.glitter, rng)
        positions = {}
        for o in plan.objects + plan.debris:
            positions[id(o)] = _place(o, specs[id(o)], view, pose.time_s)
        foam = np.zeros((h, w), np.float32)
        shadow = np.zeros((h, w), np.float32)
        for o in plan.debris + plan.objects:
            spec = specs[id(o)]
            x1, y1, x2, y2 = spec.extent_px()
            if x2 < -50 or y2 < -50 or x1 > w + 50 or y1 > h + 50:
                continue
            draw_effects(spec, foam, shadow, 1, params.sun_zenith, params.sun_azimuth, rng)
        _blend_effects(img, foam, shadow, params.exposure)
        rasters = {}
        for o in plan.debris + plan.objects:
            rasters[id(o)] = rasterize(specs[id(o)], h, w, image=img)
        if params.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), params.blur_sigma)
        add_sensor_noise(img, params.noise_std, rng)
        en = np.array([positions[id(o)] for o in plan.objects]).reshape(-1, 2)
        lat, lon = enu_to_latlon(en[:, 0], en[:, 1], plan.home_lat, plan.home_lon)
        truth = []
        for o, la, lo, (e, n) in zip(plan.objects, np.atleast_1d(lat).tolist(), np.atleast_1d(lon).tolist(),
                                     en.tolist()):
            r = rasters[id(o)]
            area = 0 if r is None else r.area
            box = r.bbox() if r is not None and area >= MIN_AREA_PX else None
            truth.append(ObjectTruth(o.object_id, o.category_id, o.spec.kind, la, lo, e, n, box, area))
        yield FlightFrame(pose, img, truth)


# ---------------------------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------------------------


#: Names of the files `write_flight` writes, by role.
FLIGHT_FILES = {"video": "flight.mp4", "srt": "flight.srt", "gt": "gt.txt", "truth": "truth.csv",
                "meta": "flight.json"}

_TRUTH_HEADER = "frame,time_s,object_id,category_id,class,kind,lat,lon,east_m,north_m,visible,x1,y1,x2,y2,area\n"


def _truth_lines(frame: FlightFrame) -> List[str]:
    lines = []
    for t in frame.truth:
        box = ",".join(f"{v:g}" for v in t.box) if t.box is not None else ",,,"
        lines.append(f"{frame.pose.frame},{frame.pose.time_s:.3f},{t.object_id},{t.category_id},"
                     f"{CLASS_NAMES.get(t.category_id, t.category_id)},{t.kind},{t.lat:.8f},{t.lon:.8f},"
                     f"{t.east_m:.3f},{t.north_m:.3f},{int(t.box is not None)},{box},{t.area}\n")
    return lines


def read_truth(path: Union[str, os.PathLike]) -> Dict[int, List[ObjectTruth]]:
    """Read a flight's `truth.csv` (written by `write_flight`) back: {frame: [ObjectTruth of every object]}, frames
    1-based, `box` None where the object was not visible.

    Raises:
        ValueError: a row that is not a truth row, naming the file and line.
    """
    import csv

    out: Dict[int, List[ObjectTruth]] = {}
    with open(path, newline="") as fh:
        for line, row in enumerate(csv.DictReader(fh), start=2):
            try:
                box = (tuple(float(row[k]) for k in ("x1", "y1", "x2", "y2")) if int(row["visible"]) == 1
                       else None)
                truth = ObjectTruth(int(row["object_id"]), int(row["category_id"]), row["kind"], float(row["lat"]),
                                    float(row["lon"]), float(row["east_m"]), float(row["north_m"]), box,
                                    int(row["area"]))
                out.setdefault(int(row["frame"]), []).append(truth)
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{path}, line {line}: not a flight truth row ({exc})") from None
    return out


def write_flight(plan: FlightPlan, out_dir: Union[str, os.PathLike], progress: bool = False,
                 on_frame: Optional[Callable[[FlightFrame], None]] = None) -> Dict[str, Path]:
    """Render `plan` and write its files into `out_dir` (created; see `FLIGHT_FILES`), each atomically.

    Args:
        plan: from `plan_flight`.
        out_dir: output folder.
        progress: a progress line with fps and ETA on stderr.
        on_frame: called with each FlightFrame after it is written (for example to keep a few frames).

    Returns:
        {role: path} for "video", "srt", "gt", "truth", "meta".

    Raises:
        OutputError (a ValueError): `out_dir` cannot be written; OSError: OpenCV cannot write MP4 there.
    """
    from ...eval.mot import write_mot
    from ...outputs import OutputDir, atomic_write_json, atomic_write_text
    from ...telemetry import write_srt
    from ...utils.progress import progress as progress_bar

    paths: Dict[str, Path] = {}
    with OutputDir(out_dir) as out:
        for role, name in FLIGHT_FILES.items():
            paths[role] = out.target(name)
        tmp_video = paths["video"].with_name(f".{paths['video'].name}.{os.getpid()}.{secrets.token_hex(4)}.tmp.mp4")
        cam = plan.camera
        writer = cv2.VideoWriter(str(tmp_video), cv2.VideoWriter_fourcc(*"mp4v"), plan.fps, (cam.width, cam.height))
        if not writer.isOpened():
            raise OSError(f"could not write {str(paths['video'])!r}: OpenCV has no mp4v encoder for it")
        gt_rows: List[Tuple[float, ...]] = []
        truth = [_TRUTH_HEADER]
        frames = render_flight(plan)
        if progress:
            frames = progress_bar(frames, total=plan.num_frames, desc=f"synth-video {plan.scenario}", force=True)
        try:
            for frame in frames:
                writer.write(cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
                for t in frame.truth:
                    if t.box is not None:
                        gt_rows.append((frame.pose.frame, t.object_id, *t.box, 1.0))
                truth.extend(_truth_lines(frame))
                if on_frame is not None:
                    on_frame(frame)
            writer.release()
            os.replace(tmp_video, paths["video"])
        except BaseException:
            writer.release()
            if tmp_video.exists():
                tmp_video.unlink()
            raise
        write_srt(plan.telemetry(), paths["srt"])
        write_mot(paths["gt"], np.array(gt_rows, dtype=np.float64).reshape(-1, 7))
        atomic_write_text(paths["truth"], "".join(truth))
        meta = plan.to_dict()
        meta["files"] = {role: p.name for role, p in paths.items()}
        atomic_write_json(paths["meta"], meta, indent=1)
    return paths
