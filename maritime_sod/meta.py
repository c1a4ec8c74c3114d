"""The image metadata keys maritime_sod reads, in one place (the API, the CLI and the COCO reader use these).

A meta dict may be either of:

* the normalised dict of `maritime_sod.data.coco.CocoDetection` (`altitude_m`, `gimbal_pitch`, `camera`,
  `source`, ...);
* a raw SeaDronesSee / COCO image `meta` as written in the annotation file: `height_above_takeoff(meter)` and
  `gimbal_pitch(degrees)` (video frames) or `altitude` and `gimbal_pitch` (Trinity multispectral frames);
* a whole COCO image entry, whose nested `meta` is then read too.

Keys are tried in the order of `ALTITUDE_KEYS` / `GIMBAL_PITCH_KEYS`; the first present and not None wins. A value
that is not a finite number, an altitude that is not positive, or a `camera` that names no preset of
`maritime_sod.tiling.camera` is a `ValueError` naming where it was found (e.g. `metas[0]['altitude']`): nothing
is silently ignored. `source` (a drone name or a SeaDronesSee source dict) is only a hint for guessing the camera
from the image size, so an unknown source is not an error (see `maritime_sod.tiling.camera.camera_for_image`).
"""
from __future__ import annotations

import math
import numbers
from typing import Any, Dict, List, Mapping, NamedTuple, Optional, Sequence, Tuple

__all__ = [
    "RAW_ALTITUDE_KEYS",
    "ALTITUDE_KEYS",
    "GIMBAL_PITCH_KEYS",
    "CAMERA_KEY",
    "SOURCE_KEY",
    "meta_number",
    "check_altitude",
    "resolve_altitude",
    "resolve_gimbal_pitch",
    "resolve_camera",
    "read_meta",
    "LATITUDE_KEYS",
    "LONGITUDE_KEYS",
    "YAW_KEYS",
    "resolve_position",
    "resolve_yaw",
]

#: Altitude keys of raw SeaDronesSee meta: video frames, then Trinity multispectral frames.
RAW_ALTITUDE_KEYS: Tuple[str, ...] = ("height_above_takeoff(meter)", "altitude")
#: Altitude keys a meta dict passed to the API may use: the normalised `altitude_m` first, then the raw ones.
ALTITUDE_KEYS: Tuple[str, ...] = ("altitude_m",) + RAW_ALTITUDE_KEYS
#: Gimbal pitch keys (degrees, 90 = nadir in SeaDronesSee): video frames, then Trinity / normalised.
GIMBAL_PITCH_KEYS: Tuple[str, ...] = ("gimbal_pitch(degrees)", "gimbal_pitch")
#: Camera preset name (`maritime_sod.tiling.camera.CAMERAS`).
CAMERA_KEY = "camera"
#: Data source (a drone name such as "mavic", or a SeaDronesSee dict with a "drone" entry).
SOURCE_KEY = "source"
#: Camera position keys (degrees, WGS84): SeaDronesSee video frames (`latitude`), then Trinity frames
#: (`gps_latitude`, with `gps_latitude_ref` "N" / "S"); see `resolve_position`.
LATITUDE_KEYS: Tuple[str, ...] = ("latitude", "gps_latitude")
LONGITUDE_KEYS: Tuple[str, ...] = ("longitude", "gps_longitude")
#: Heading of the camera, degrees clockwise from north: a normalised `yaw_deg`, the gimbal's heading of
#: SeaDronesSee video frames, then the aircraft's compass heading.
YAW_KEYS: Tuple[str, ...] = ("yaw_deg", "gimbal_heading(degrees)", "compass_heading(degrees)")


def _mapping(meta: Any, where: str) -> Optional[Mapping[str, Any]]:
    if meta is None:
        return None
    if not isinstance(meta, Mapping):
        raise ValueError(f"{where}: expected a dict of image metadata or None, got {type(meta).__name__}")
    return meta


def _layers(meta: Mapping[str, Any], where: str):
    """(dict, where) pairs to search: the dict itself, then a nested COCO `meta` dict."""
    yield meta, where
    inner = meta.get("meta")
    if isinstance(inner, Mapping):
        yield inner, f"{where}['meta']"


def meta_number(meta: Optional[Mapping[str, Any]], keys: Sequence[str], where: str = "meta"
                ) -> Optional[Tuple[float, str]]:
    """The first of `keys` present (and not None) in `meta`, as `(float value, "where[key]")`; None if none is.

    Numbers written as strings (`"20.5"`) are accepted, as the COCO reader always did; bools are not numbers.

    Raises:
        ValueError: the value is not a finite number (the message names `where` and the key).
    """
    meta = _mapping(meta, where)
    if meta is None:
        return None
    for layer, name in _layers(meta, where):
        for key in keys:
            value = layer.get(key)
            if value is None:
                continue
            label = f"{name}[{key!r}]"
            if isinstance(value, bool):
                number = float("nan")
            elif isinstance(value, numbers.Real):
                number = float(value)
            else:
                try:
                    number = float(value)
                except (TypeError, ValueError):
                    number = float("nan")
            if not math.isfinite(number):
                raise ValueError(f"{label}: expected a finite number, got {value!r}")
            return number, label
    return None


def check_altitude(value: Any, where: str) -> Optional[float]:
    """`value` as a positive finite altitude in metres (None passes); else a ValueError naming `where`."""
    if value is None:
        return None
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    number = float(value) if ok else float("nan")
    if not (math.isfinite(number) and number > 0.0):
        raise ValueError(f"{where}: expected a positive altitude in metres, got {value!r}")
    return number


def resolve_altitude(meta: Optional[Mapping[str, Any]], where: str = "meta") -> Optional[float]:
    """Altitude in metres from a meta dict (keys `ALTITUDE_KEYS`, see the module docstring), or None.

    Example:
        `resolve_altitude({"altitude": 20})` is 20.0 (the Trinity key), as is
        `resolve_altitude({"meta": {"height_above_takeoff(meter)": 20}})` (a COCO image entry).

    Raises:
        ValueError: not a finite number, or not positive (the message names `where` and the key).
    """
    found = meta_number(meta, ALTITUDE_KEYS, where)
    if found is None:
        return None
    value, label = found
    if not value > 0.0:
        raise ValueError(f"{label}: expected a positive altitude in metres, got {value:g}")
    return value


def resolve_gimbal_pitch(meta: Optional[Mapping[str, Any]], where: str = "meta") -> Optional[float]:
    """Gimbal pitch in degrees from a meta dict (keys `GIMBAL_PITCH_KEYS`), or None."""
    found = meta_number(meta, GIMBAL_PITCH_KEYS, where)
    return None if found is None else found[0]


def resolve_camera(meta: Optional[Mapping[str, Any]], where: str = "meta"):
    """The `maritime_sod.tiling.camera.Camera` named by `meta["camera"]`, or None when the key is absent/empty.

    Raises:
        ValueError: the name is no camera preset (the known names are listed).
    """
    from .tiling.camera import CAMERAS, Camera, get_camera

    meta = _mapping(meta, where)
    if meta is None:
        return None
    for layer, name in _layers(meta, where):
        value = layer.get(CAMERA_KEY)
        if value is None or value == "":
            continue
        if isinstance(value, Camera):
            return value
        if not isinstance(value, str) or value not in CAMERAS:
            raise ValueError(f"{name}[{CAMERA_KEY!r}]: expected a camera preset name, one of {sorted(CAMERAS)}, "
                             f"got {value!r}")
        return get_camera(value)
    return None


def read_meta(meta: Optional[Mapping[str, Any]], where: str = "meta") -> Dict[str, Any]:
    """Everything the project reads from a meta dict: `altitude_m`, `gimbal_pitch`, `camera` (a Camera or None)
    and `source` (as given, or None); errors as the resolvers above."""
    return {"altitude_m": resolve_altitude(meta, where), "gimbal_pitch": resolve_gimbal_pitch(meta, where),
            "camera": resolve_camera(meta, where), "source": _source(meta, where)}


def _source(meta: Optional[Mapping[str, Any]], where: str) -> Any:
    """The meta's `source` (the dict's own, else its nested COCO `meta`'s), or None."""
    m = _mapping(meta, where)
    if m is not None:
        for layer, _ in _layers(m, where):
            if layer.get(SOURCE_KEY) is not None:
                return layer.get(SOURCE_KEY)
    return None


def _hemisphere(meta: Mapping[str, Any], key: str) -> Optional[Any]:
    for layer, _ in _layers(meta, "meta"):
        if layer.get(key) is not None:
            return layer.get(key)
    return None


def resolve_position(meta: Optional[Mapping[str, Any]], where: str = "meta") -> Optional[Tuple[float, float]]:
    """(latitude, longitude) in degrees from a meta dict (keys `LATITUDE_KEYS` / `LONGITUDE_KEYS`), or None.

    Trinity frames of SeaDronesSee write `gps_latitude` / `gps_longitude` as positive numbers with a hemisphere in
    `gps_latitude_ref` / `gps_longitude_ref` ("S" and "W" negate the value); some of them hold the coordinates in
    the `*_ref` keys themselves (a number there and no `gps_latitude`), which is read as the coordinate. A position
    of exactly (0, 0) is "no GPS fix" (None), as DJI writes it; a latitude or longitude without the other is None.

    Example:
        `resolve_position({"meta": {"latitude": 47.67209, "longitude": 9.267889}})` is (47.67209, 9.267889).

    Raises:
        ValueError: a value that is not a finite number, or out of range ([-90, 90] / [-180, 180]); the message
            names `where` and the key.
    """
    m = _mapping(meta, where)
    if m is None:
        return None
    coords = []
    for keys, ref_key, negative, limit in ((LATITUDE_KEYS, "gps_latitude_ref", "S", 90.0),
                                           (LONGITUDE_KEYS, "gps_longitude_ref", "W", 180.0)):
        found = meta_number(m, keys, where)
        ref = _hemisphere(m, ref_key)
        if found is None and isinstance(ref, numbers.Real) and not isinstance(ref, bool):
            found = meta_number({ref_key: ref}, (ref_key,), where)
            ref = None
        if found is None:
            return None
        value, label = found
        if isinstance(ref, str) and ref.strip().upper() == negative and value > 0:
            value = -value
        if not -limit <= value <= limit:
            raise ValueError(f"{label}: expected degrees in [{-limit:g}, {limit:g}], got {value:g}")
        coords.append(value)
    if coords[0] == 0.0 and coords[1] == 0.0:
        return None
    return coords[0], coords[1]


def resolve_yaw(meta: Optional[Mapping[str, Any]], where: str = "meta") -> Optional[float]:
    """Heading of the camera in degrees clockwise from north (keys `YAW_KEYS`), or None.

    Raises:
        ValueError: not a finite number (the message names `where` and the key).
    """
    found = meta_number(meta, YAW_KEYS, where)
    return None if found is None else found[0]


class FrameGeometry(NamedTuple):
    """What the pipelines know of one frame: altitude in metres, camera (a Camera adapted to nothing yet) and
    gimbal pitch in degrees (meta convention), each None when unknown. A tuple `(altitude_m, camera, pitch)`."""

    altitude_m: Optional[float]
    camera: Any
    gimbal_pitch: Optional[float]


def frame_geometry(sizes: Sequence[Tuple[int, int]], altitudes: Optional[Sequence[Optional[float]]] = None,
                   metas: Optional[Sequence[Optional[Mapping[str, Any]]]] = None, camera: Any = None,
                   cameras: Optional[Sequence[Any]] = None) -> List[FrameGeometry]:
    """`FrameGeometry` per frame, resolved the one way every pipeline resolves it.

    * altitude: `altitudes[i]` when given and not None, else the meta's (`resolve_altitude`);
    * camera: the fixed `camera` when given; else `cameras[i]` (a Camera or preset name) when given and not None;
      else the meta's `camera` name (`resolve_camera`); else guessed from the frame size and the meta's `source`
      (`maritime_sod.tiling.camera.camera_for_image`; None when nothing matches);
    * gimbal pitch: the meta's (`resolve_gimbal_pitch`).

    Args:
        sizes: `(height, width)` per frame.
        altitudes: metres or None per frame.
        metas: meta dicts (or None) per frame.
        camera: a Camera for every frame (already resolved) or None.
        cameras: a Camera, preset name or None per frame.

    Raises:
        ValueError: a list of the wrong length, a bad altitude or camera (the message names `altitudes[i]`,
            `metas[i]` or `cameras[i]`).
    """
    from .tiling.camera import Camera, camera_for_image, get_camera

    n = len(sizes)
    if altitudes is not None and len(altitudes) != n:
        raise ValueError(f"altitudes: expected {n} values (one per image), got {len(altitudes)}")
    if metas is not None and len(metas) != n:
        raise ValueError(f"metas: expected {n} dicts (one per image), got {len(metas)}")
    if cameras is not None and (isinstance(cameras, (str, Camera)) or not isinstance(cameras, Sequence)
                                or len(cameras) != n):
        what = len(cameras) if isinstance(cameras, Sequence) and not isinstance(cameras, str) else cameras
        raise ValueError(f"cameras: expected a list of {n} cameras (Camera, preset name or None), got {what!r}")
    out = []
    for i, (h, w) in enumerate(sizes):
        meta = metas[i] if metas is not None else None
        alt = check_altitude(altitudes[i], f"altitudes[{i}]") if altitudes is not None else None
        if alt is None:
            alt = resolve_altitude(meta, f"metas[{i}]")
        pitch = resolve_gimbal_pitch(meta, f"metas[{i}]")
        cam = camera
        if cam is None and cameras is not None and cameras[i] is not None:
            cam = cameras[i]
            if isinstance(cam, str):
                cam = get_camera(cam)
            elif not isinstance(cam, Camera):
                raise ValueError(f"cameras[{i}]: expected a Camera, a preset name or None, got {type(cam).__name__}")
        if cam is None:
            cam = resolve_camera(meta, f"metas[{i}]")
        if cam is None:
            cam = camera_for_image(int(w), int(h), source=_source(meta, f"metas[{i}]"))
        out.append(FrameGeometry(alt, cam, pitch))
    return out
