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
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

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
    source = None
    m = _mapping(meta, where)
    if m is not None:
        for layer, _ in _layers(m, where):
            if layer.get(SOURCE_KEY) is not None:
                source = layer.get(SOURCE_KEY)
                break
    return {"altitude_m": resolve_altitude(meta, where), "gimbal_pitch": resolve_gimbal_pitch(meta, where),
            "camera": resolve_camera(meta, where), "source": source}
