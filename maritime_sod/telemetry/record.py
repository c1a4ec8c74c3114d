"""The telemetry record shared by the SRT and XMP readers, its errors, and interpolation in time.

Conventions of `TelemetryRecord` (every field is None where the source does not say):

- `latitude`, `longitude`: WGS84 degrees, north and east positive.
- `rel_altitude_m`: height above the take-off point (barometric on DJI aircraft), metres.
- `abs_altitude_m`: altitude above a vertical datum as the aircraft writes it (DJI: geodetic/GPS altitude; which
  datum depends on the model), metres.
- `gimbal_pitch_deg`: DJI's convention, 0 = camera level with the horizon, -90 = camera straight down (nadir),
  positive = up. Every format read here writes this convention (see maritime_sod.telemetry.srt and .xmp); nothing is
  converted.
- `gimbal_yaw_deg`, `heading_deg`: degrees clockwise from north (NED yaw) of the gimbal and of the aircraft body, as
  written (DJI writes -180..180).
- `gimbal_roll_deg`: degrees, as written.
- `start_s`, `end_s`: the record's display interval in the video, seconds from the start of the video.
- `datetime`: naive `datetime.datetime` as the aircraft writes it (local time of the aircraft's clock; DJI writes no
  time zone).
"""
from __future__ import annotations

import datetime as _dt
import math
import numbers
from dataclasses import dataclass
from typing import Optional, Sequence

__all__ = [
    "TelemetryRecord",
    "TelemetryError",
    "TelemetryWarning",
    "telemetry_at",
]


class TelemetryError(ValueError):
    """A telemetry file or packet cannot be read; the message starts with `path:line:` where known."""


class TelemetryWarning(UserWarning):
    """Telemetry was read with something left out (bad records skipped, a truncated record dropped, a check failed)."""


@dataclass(frozen=True)
class TelemetryRecord:
    """One telemetry sample (one SRT subtitle, or one photo's XMP).

    Attributes:
        index: the SRT subtitle number (1-based, as written); 0 for a photo.
        start_s: start of the record's display interval, seconds from the start of the video (0.0 for a photo).
        end_s: end of that interval (>= start_s).
        datetime: wall-clock time written by the aircraft, or None.
        latitude: degrees north, or None.
        longitude: degrees east, or None.
        rel_altitude_m: height above the take-off point in metres, or None.
        abs_altitude_m: altitude above the aircraft's vertical datum in metres, or None.
        gimbal_pitch_deg: 0 = horizon, -90 = straight down (DJI convention), or None.
        gimbal_yaw_deg: gimbal yaw, degrees clockwise from north, or None.
        gimbal_roll_deg: gimbal roll in degrees, or None.
        heading_deg: aircraft yaw, degrees clockwise from north, or None.
    """

    index: int
    start_s: float
    end_s: float
    datetime: Optional[_dt.datetime] = None
    latitude: Optional[float] = None
    longitude: Optional[float] = None
    rel_altitude_m: Optional[float] = None
    abs_altitude_m: Optional[float] = None
    gimbal_pitch_deg: Optional[float] = None
    gimbal_yaw_deg: Optional[float] = None
    gimbal_roll_deg: Optional[float] = None
    heading_deg: Optional[float] = None


# Fields interpolated linearly, and fields interpolated on the circle (degrees).
_LINEAR_FIELDS = ("latitude", "rel_altitude_m", "abs_altitude_m", "gimbal_pitch_deg", "gimbal_roll_deg")
_ANGLE_FIELDS = ("longitude", "gimbal_yaw_deg", "heading_deg")


def _wrap_like(value: float, a: float, b: float) -> float:
    """Wrap `value` (degrees) into [0, 360) when both inputs are written that way (one above 180, none negative),
    else into [-180, 180)."""
    if min(a, b) >= 0.0 and max(a, b) > 180.0:
        return value % 360.0
    return (value + 180.0) % 360.0 - 180.0


def _lerp_angle(a: float, b: float, w: float) -> float:
    """Interpolate from angle `a` to angle `b` (degrees) along the shorter arc; w in [0, 1]."""
    if w <= 0.0:
        return a
    if w >= 1.0:
        return b
    delta = (b - a) % 360.0
    if delta > 180.0:
        delta -= 360.0
    return _wrap_like(a + w * delta, a, b)


def _interpolate(left: TelemetryRecord, right: TelemetryRecord, w: float, t_s: float) -> TelemetryRecord:
    values = {}
    for name in _LINEAR_FIELDS + _ANGLE_FIELDS:
        a, b = getattr(left, name), getattr(right, name)
        if w <= 0.0:
            values[name] = a
        elif w >= 1.0:
            values[name] = b
        elif a is None or b is None:
            values[name] = None
        elif name in _ANGLE_FIELDS:
            values[name] = _lerp_angle(a, b, w)
        else:
            values[name] = a + w * (b - a)
    if w <= 0.0:
        when = left.datetime
    elif w >= 1.0:
        when = right.datetime
    elif left.datetime is None or right.datetime is None:
        when = None
    else:
        when = left.datetime + (right.datetime - left.datetime) * w
    index = left.index if w < 1.0 else right.index
    return TelemetryRecord(index=index, start_s=t_s, end_s=t_s, datetime=when, **values)


def _interval(record: TelemetryRecord, neighbour: Optional[TelemetryRecord]) -> float:
    """One record interval at an end of the track: the record's own duration, else the gap to its neighbour."""
    duration = record.end_s - record.start_s
    if duration > 0.0:
        return duration
    if neighbour is not None:
        return abs(record.start_s - neighbour.start_s)
    return 0.0


def telemetry_at(records: Sequence[TelemetryRecord], t_s: float) -> TelemetryRecord:
    """The telemetry at video time `t_s`, interpolated linearly between the records around it.

    Between the start times of two consecutive records every numeric field is interpolated linearly; longitude,
    gimbal yaw and heading along the shorter arc of the circle (so 179 -> -179 passes through 180, not 0). A field
    that is None in either neighbour is None in the result (unless `t_s` falls exactly on a record). The datetime
    is interpolated when both neighbours have one.

    Ends (clamping): from the last record's start to its end (`end_s`), and up to one record interval (the last
    record's duration) beyond that, the last record's values are returned; likewise up to one interval (the first
    record's duration) before the first record's start. Further out a ValueError naming `t_s` is raised.

    Args:
        records: telemetry sorted by strictly increasing `start_s`, as read_srt returns it. This is not checked:
            the lookup is a binary search (O(log n) per call, for use once per video frame).
        t_s: video time in seconds.

    Returns:
        A TelemetryRecord with start_s = end_s = t_s and `index` of the record at or before `t_s`.

    Raises:
        ValueError: `records` is empty, `t_s` is not a finite number, or `t_s` is outside the covered range (see
            above).
    """
    if isinstance(t_s, bool) or not isinstance(t_s, numbers.Real) or not math.isfinite(t_s):
        raise ValueError(f"t_s: expected a finite number of seconds, got {t_s!r}")
    if len(records) == 0:
        raise ValueError("records: expected at least one TelemetryRecord, got an empty sequence")
    t_s = float(t_s)
    first, last = records[0], records[-1]
    n = len(records)
    if t_s < first.start_s:
        tolerance = _interval(first, records[1] if n > 1 else None)
        if t_s < first.start_s - tolerance:
            raise ValueError(
                f"t_s={t_s:g}: before the start of the telemetry (first record starts at {first.start_s:g} s; "
                f"clamping reaches back to {first.start_s - tolerance:g} s)")
        return _interpolate(first, first, 0.0, t_s)
    if t_s >= last.start_s:
        tolerance = _interval(last, records[-2] if n > 1 else None)
        end = max(last.end_s, last.start_s)
        if t_s > end + tolerance:
            raise ValueError(
                f"t_s={t_s:g}: after the end of the telemetry (last record ends at {end:g} s; clamping reaches "
                f"{end + tolerance:g} s)")
        return _interpolate(last, last, 0.0, t_s)
    # Binary search for the last record with start_s <= t_s (first.start_s <= t_s < last.start_s here).
    lo, hi = 0, n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if records[mid].start_s <= t_s:
            lo = mid
        else:
            hi = mid
    left, right = records[lo], records[lo + 1]
    return _interpolate(left, right, (t_s - left.start_s) / (right.start_s - left.start_s), t_s)
