"""DJI subtitle (.SRT) telemetry: `read_srt` and `write_srt`.

DJI aircraft write one subtitle record per video frame (newer models) or per second (older ones). A record is a
number, usually a timecode line `HH:MM:SS,mmm --> HH:MM:SS,mmm`, then one to three text lines. The formats read here
(all found in the test fixtures, tests/fixtures/dji_srt/, except where marked):

1. Bracket style (Mavic Air / Air 2 / Air 2S; Mini 3 and later): `<font size="36">SrtCnt : 1, DiffTime : 33ms`
   (or `FrameCnt`), a date line `2022-08-07 13:40:40,774,808` (milliseconds, microseconds), then
   `[iso : 100] ... [latitude: 41.424724] [longitude: 2.234156] [altitude: 117.000000] </font>`. Later firmware
   writes `[rel_alt: 1.300 abs_alt: 137.843]` instead of `[altitude: ..]`, and some models add
   `[gb_yaw: .. gb_pitch: .. gb_roll: ..]` (gimbal) and `[drone_yaw: ..]` (aircraft heading): these three are read
   and written but are not in the fixtures.
2. Bracket style without timecodes (mavic_2_style): the number, a date line `2017.08.05 14:11:52,393,525`, then
   `[latitude : -20.2533] [longtitude : 149.0251] ...` (DJI's misspelling of longitude).
3. Comma style (Phantom 4 Pro, Phantom 4 RTK, Mavic Mini): `F/2.8, SS 30.15, ISO 260, EV -1.7,
   GPS (-121.7458, 48.0771, 17), D 221.21m, H 200.70m, H.S n/a, V.S n/a`, the P4 RTK adding
   `HOME (lon, lat, alt m)`, `F.PRY (p°, r°, y°)` (aircraft) and `G.PRY (p°, r°, y°)` (gimbal). The third GPS
   value is the satellite count, `D` the distance from the home point, `H` the height above the take-off point.
4. Line style (older firmware, Phantom 3 era): `HOME(-58.4563,-34.7386) 2017.07.03 10:15:03`,
   `GPS(-58.4563,-34.7383,19) BAROMETER:20.1`, `ISO:100 Shutter:400 EV:-1/3 Fnum:F2.8`.
5. Matrice 300 style: a date line `2022.06.21 16:06:17`, then `GPS(36.6146,-6.1120,0.0M) BAROMETER:0.3M`.

What goes where (nothing is converted: every format already writes gimbal pitch in DJI's convention, 0 = horizon,
-90 = straight down, positive up; G.PRY (-24.4°, 0.0°, 110.4°) is a camera tilted 24.4° below the horizon):

- latitude, longitude: `[latitude]`, `[longitude]`/`[longtitude]`, or the first two values of `GPS(..)` in the
  order decided per file (below). DJI writes 0.0, 0.0 before the GPS fix: read as None, None. `n/a` reads as None.
- rel_altitude_m: `[rel_alt]`, `[altitude]`, `H .. m` or `BAROMETER:..`. `[altitude]` (Air 2 / Air 2S) is taken
  as the height above take-off (an inference, DJI does not document it): in mavic_air2.srt it reads 27.3 m at
  41.4207 N 2.1622 E, on the hills of north-east Barcelona (by the Turo de la Rovira) whose ground lies well above
  27 m, so it cannot be an altitude above sea level.
- abs_altitude_m: `[abs_alt]` only. The third value of `GPS(..)` is not an altitude in formats 3 and 4 (satellite
  count) and of unknown meaning in format 5 (`0.0M` throughout matrice_300.srt), so it is not read; nor is the
  HOME altitude.
- gimbal_pitch/roll/yaw_deg: `G.PRY (pitch, roll, yaw)` or `[gb_pitch]`, `[gb_roll]`, `[gb_yaw]`.
- heading_deg: the third value (yaw) of `F.PRY`, or `[drone_yaw]`.
- datetime: the first date-time on the record's lines (date `-`, `.` or `/` separated; then optional `,mmm` or
  `.mmm` milliseconds and `,uuu` microseconds; more groups, as in the first record of mavic_2_style.SRT, are
  ignored). Naive: DJI writes no time zone.
- start_s, end_s: the timecode. A file without timecodes (format 2) gets start_s = (index - first index) * step
  and end_s = start_s + step, step being the median difference between consecutive dates (1 s in
  mavic_2_style.SRT, whose one-second clock repeats or skips a second now and then).

Longitude/latitude order in `GPS(a, b, ..)`, decided once per file, first rule that applies:

1. the `gps_order` argument ("lonlat" or "latlon");
2. range: a value with |a| > 90 in any record means a is the longitude; |b| > 90 means b is; both -> TelemetryError;
3. home distance: where records give both `HOME(..)` and `D .. m`, the order whose great-circle distance from GPS to
   HOME matches D (total absolute error less than half the other order's);
4. format: a third value with a unit `M` (format 5, Matrice 300) means latitude first; otherwise (formats 3 and 4)
   longitude first, as those firmwares write.

HOME is written in the same order as GPS, so it cannot decide the order alone; it checks it: where D is given the
distance must match it (median error under 15 m + 5 %), otherwise every position must lie within 50 km of HOME. A
failed check gives a TelemetryWarning (the records are still returned).

Broken input. A record is bad when a line is not recognised (no telemetry field, date or known camera field on it),
text stands outside a record, a value cannot be read (`GPS(12.3.4, ..)`), a latitude/longitude is out of range, a
field that more than half of the file's parsable records have is missing (timecode, date, position, altitude,
gimbal or heading), or time does not move forward (start_s not above the previous good record's, end before
start, date earlier than the previous good record's, record number not increasing in a file without timecodes).
A bad record with good records on both sides is skipped, and one TelemetryWarning gives the count and the first
few. Any other bad record (the first or last one, two in a row, or any with strict=True) raises TelemetryError
`"{path}:{line}: record {n}: {reason}"`. A last record missing fields is a truncated file: an error naming it,
unless allow_truncated=True, which drops it with a warning. An empty file raises `"{path}:1: empty file ..."`.

The ten fixtures (tests/fixtures/dji_srt/, from JuanIrache/DJI_SRT_Parser, MIT) read as follows; "first" is the
first record as written in the file (lat, lon in degrees, rel = rel_altitude_m); fields not listed are None in
every record; no warning is given for the eight good files:

- air2s.srt: 17 records, 0.000-0.567 s (30 fps); datetime, latitude, longitude, rel (`[altitude]`).
  First: 0.000-0.033 s, 2022-08-07 13:40:40.774808, lat 41.424724, lon 2.234156, rel 117.0.
- broken_empty.SRT: TelemetryError "broken_empty.SRT:1: empty file: no subtitle records".
- broken_incomplete.SRT: TelemetryError "broken_incomplete.SRT:115: record 20: missing position, altitude
  (written in 19 of the 20 records): the file ends inside this record (truncated file?) ...": record 20 stops after
  its HOME line. With allow_truncated=True: 19 records, 1.0-20.0 s, and a TelemetryWarning; datetime (HOME line),
  latitude, longitude (GPS longitude first, rule 4), rel (BAROMETER). First: 1.0-2.0 s, 2017-07-03 10:15:03,
  lat -34.7383, lon -58.4563, rel 20.1.
- matrice_300.srt (CRLF): 381 records, 0-381 s; datetime, latitude, longitude (GPS latitude first, rule 4), rel
  (BAROMETER). First: 0-1 s, 2022-06-21 16:06:17, lat 36.6146, lon -6.1120, rel 0.3.
- mavic_2_style.SRT: 468 records without timecodes, start_s = 0, 1, ..., 467; datetime, latitude, longitude
  (`[longtitude]`); no altitude. First: 0-1 s, 2017-08-05 14:11:51.393525, lat -20.2533, lon 149.0251.
- mavic_air.SRT: 2 records, 0.000-0.079 s; datetime only (no GPS, no altitude). First: 0.000-0.039 s,
  2018-02-19 08:04:51.265847.
- mavic_air2.srt: 25 records, 0.000-0.416 s (60 fps); datetime, latitude, longitude, rel (`[altitude]`).
  First: 0.000-0.016 s, 2022-05-01 15:01:58.531716, lat 41.420684, lon 2.162162, rel 27.3.
- mavic_mini.SRT: 117 records, 0-117 s; latitude, longitude (GPS longitude first, rule 2: -121.7458), rel (H); no
  datetime. First: 0-1 s, lat 48.0771, lon -121.7458, rel 200.7.
- p4_rtk.SRT: 55 records, 0-55 s; latitude, longitude (GPS longitude first, rule 3: HOME and D), rel (H), gimbal
  pitch/roll/yaw (G.PRY), heading (F.PRY); no datetime. First: 0-1 s, lat -34.237922, lon -58.851745, rel 85.8,
  gimbal pitch -24.4, roll 0.0, yaw 110.4, heading 110.1.
- p4p_sample.SRT: 5 records, 0-5 s; latitude, longitude (GPS longitude first, rule 4), rel (H); no datetime.
  First: 0-1 s, lat 47.4692, lon 8.2090, rel 45.6.

`write_srt` writes format 1 (`[latitude: ..] [longitude: ..] [rel_alt: .. abs_alt: ..] [gb_yaw: .. gb_pitch: ..
gb_roll: ..] [drone_yaw: ..]`, only the fields that are not None), which `read_srt` reads back.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import os
import re
import statistics
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

from .record import TelemetryError, TelemetryRecord, TelemetryWarning

__all__ = ["read_srt", "write_srt", "SRT_STYLES"]

PathLike = Union[str, "os.PathLike[str]"]

SRT_STYLES: Tuple[str, ...] = ("bracket",)

_INDEX_RE = re.compile(r"^\s*(\d+)\s*$")
_TIMECODE_RE = re.compile(
    r"^\s*(\d{1,3}):(\d{2}):(\d{2})[,.](\d{1,3})\s*-->\s*(\d{1,3}):(\d{2}):(\d{2})[,.](\d{1,3})\s*$")
_TAG_RE = re.compile(r"<[^<>]*>")
_DATETIME_RE = re.compile(
    r"(\d{4})[-./](\d{1,2})[-./](\d{1,2})[ T](\d{1,2}):(\d{2}):(\d{2})(?:[.,](\d{1,3})(?:[.,](\d{1,3}))?)?")
_BRACKET_RE = re.compile(r"\[([^\[\]]*)\]")
_PAIR_RE = re.compile(r"([A-Za-z_]+)\s*:\s*([^\s\]]+)")
_TUPLE_RE = re.compile(r"\b(GPS|HOME|F\.PRY|G\.PRY)\s*\(([^()]*)\)")
_BAROMETER_RE = re.compile(r"\bBAROMETER\s*:\s*([^\s,]+)")
_ITEM_RE = re.compile(r"(?:^|,)\s*(H|D)\s+([^,\s]+)")
_KNOWN_RE = re.compile(
    r"\[\s*[A-Za-z_]+\s*:|\b(?:GPS|HOME|RTK|F\.PRY|G\.PRY)\s*\(|\bBAROMETER\s*:|\b(?:SrtCnt|FrameCnt|DiffTime)\b"
    r"|\bISO\s*[: ]\s*\d|\bF/\d")
_NUMBER_RE = re.compile(r"\s*([-+]?(?:\d+\.?\d*|\.\d+))\s*(?:m|M|°|Â°)?\s*")
_NOT_AVAILABLE = ("n/a", "na", "nan", "none", "")

# What a record may carry, for the "missing field" check; names as they appear in messages.
_FIELD_NAMES = {
    "timecode": "timecode",
    "datetime": "date",
    "position": "position",
    "rel_alt": "altitude",
    "abs_alt": "absolute altitude",
    "gimbal": "gimbal angles",
    "heading": "heading",
}


class _Bad(Exception):
    """A bad record: the line to name and the reason."""

    def __init__(self, line: int, reason: str, kind: str = "bad"):
        super().__init__(reason)
        self.line = line
        self.reason = reason
        self.kind = kind


@dataclass
class _Block:
    line: int  # first line of the block (1-based)
    index: Optional[int]  # None: text outside any record
    lines: List[Tuple[int, str]] = field(default_factory=list)


@dataclass
class _Raw:
    block: _Block
    present: set = field(default_factory=set)
    start_s: Optional[float] = None
    end_s: Optional[float] = None
    timecode_line: Optional[int] = None
    datetime: Optional[_dt.datetime] = None
    lat: Optional[float] = None
    lon: Optional[float] = None
    gps: Optional[Tuple[Optional[float], Optional[float], str]] = None
    gps_line: Optional[int] = None
    home: Optional[Tuple[Optional[float], Optional[float]]] = None
    home_latlon: Optional[Tuple[float, float]] = None
    distance: Optional[float] = None
    alts: Dict[str, Optional[float]] = field(default_factory=dict)
    abs_alt: Optional[float] = None
    gimbal: Dict[str, Optional[float]] = field(default_factory=dict)
    heading: Optional[float] = None
    record: Optional[TelemetryRecord] = None
    bad: Optional[_Bad] = None


# --------------------------------------------------------------------------------------------------
# small parsers
# --------------------------------------------------------------------------------------------------
def _number(text: str, what: str, line: int) -> Optional[float]:
    """A number as DJI writes it (`85.80m`, `0.3M`, `-24.4°`, `+1.0`); None for `n/a`."""
    cleaned = text.strip()
    if cleaned.lower() in _NOT_AVAILABLE:
        return None
    match = _NUMBER_RE.fullmatch(cleaned)
    if match is None:
        raise _Bad(line, f"cannot read {what} from {text.strip()!r}")
    value = float(match.group(1))
    if not math.isfinite(value):
        raise _Bad(line, f"cannot read {what} from {text.strip()!r}")
    return value


def _seconds(h: str, m: str, s: str, frac: str) -> float:
    return int(h) * 3600 + int(m) * 60 + int(s) + int(frac.ljust(3, "0")) / 1000.0


def _parse_datetime(match: "re.Match[str]", line: int) -> _dt.datetime:
    year, month, day, hour, minute, second, ms, us = match.groups()
    micro = int(ms.ljust(3, "0")) * 1000 if ms else 0
    if us:
        micro += int(us.ljust(3, "0"))
    try:
        return _dt.datetime(int(year), int(month), int(day), int(hour), int(minute), int(second), micro)
    except ValueError as exc:
        raise _Bad(line, f"cannot read the date {match.group(0)!r}: {exc}") from None


def _split_blocks(lines: List[str]) -> List[_Block]:
    """Records: a number line after a blank line (or before a timecode line), up to the next blank line."""
    blocks: List[_Block] = []
    current: Optional[_Block] = None
    after_blank = True
    for i, text in enumerate(lines):
        lineno = i + 1
        if not text.strip():
            current = None
            after_blank = True
            continue
        index = _INDEX_RE.match(text)
        next_is_timecode = i + 1 < len(lines) and _TIMECODE_RE.match(lines[i + 1]) is not None
        if index is not None and (after_blank or next_is_timecode):
            current = _Block(line=lineno, index=int(index.group(1)))
            blocks.append(current)
        elif current is None:
            current = _Block(line=lineno, index=None, lines=[(lineno, text)])
            blocks.append(current)
        else:
            current.lines.append((lineno, text))
        after_blank = False
    return blocks


def _parse_block(block: _Block) -> _Raw:
    raw = _Raw(block=block)
    if block.index is None:
        line, text = block.lines[0]
        raise _Bad(line, f"text outside a subtitle record: {text.strip()[:60]!r}")
    data = block.lines
    if data and _TIMECODE_RE.match(data[0][1]):
        lineno, text = data[0]
        g = _TIMECODE_RE.match(text).groups()
        raw.start_s, raw.end_s = _seconds(*g[:4]), _seconds(*g[4:])
        raw.timecode_line = lineno
        raw.present.add("timecode")
        data = data[1:]
    for lineno, text in data:
        if _TIMECODE_RE.match(text):
            raise _Bad(lineno, "a timecode line inside the record (missing blank line or record number?)")
        clean = _TAG_RE.sub(" ", text).strip()
        if not clean:
            continue  # e.g. a lone </font>
        dt_match = _DATETIME_RE.search(clean)
        if dt_match is None and _KNOWN_RE.search(clean) is None:
            raise _Bad(lineno, f"unrecognised line {text.strip()[:60]!r}")
        if dt_match is not None and raw.datetime is None:
            raw.datetime = _parse_datetime(dt_match, lineno)
            raw.present.add("datetime")
        _parse_fields(raw, clean, lineno)
    return raw


def _parse_fields(raw: _Raw, text: str, line: int) -> None:
    for inner in _BRACKET_RE.findall(text):
        for key, value in _PAIR_RE.findall(inner):
            key = key.lower()
            if key == "latitude":
                raw.lat = _number(value, "latitude", line)
                raw.present.add("position")
            elif key in ("longitude", "longtitude"):
                raw.lon = _number(value, "longitude", line)
                raw.present.add("position")
            elif key in ("rel_alt", "altitude"):
                raw.alts[key] = _number(value, key, line)
                raw.present.add("rel_alt")
            elif key == "abs_alt":
                raw.abs_alt = _number(value, key, line)
                raw.present.add("abs_alt")
            elif key in ("gb_pitch", "gb_roll", "gb_yaw"):
                raw.gimbal[key[3:]] = _number(value, key, line)
                raw.present.add("gimbal")
            elif key == "drone_yaw":
                raw.heading = _number(value, key, line)
                raw.present.add("heading")
    for name, inner in _TUPLE_RE.findall(text):
        parts = [p.strip() for p in inner.split(",")]
        if name == "GPS":
            if len(parts) < 2:
                raise _Bad(line, f"GPS({inner}): expected at least 2 values, got {len(parts)}")
            raw.gps = (_number(parts[0], "GPS", line), _number(parts[1], "GPS", line),
                       parts[2] if len(parts) > 2 else "")
            raw.gps_line = line
            raw.present.add("position")
        elif name == "HOME":
            if len(parts) < 2:
                raise _Bad(line, f"HOME({inner}): expected at least 2 values, got {len(parts)}")
            raw.home = (_number(parts[0], "HOME", line), _number(parts[1], "HOME", line))
        else:
            if len(parts) != 3:
                raise _Bad(line, f"{name}({inner}): expected 3 values (pitch, roll, yaw), got {len(parts)}")
            pitch, roll, yaw = (_number(p, name, line) for p in parts)
            if name == "G.PRY":
                raw.gimbal.update(pitch=pitch, roll=roll, yaw=yaw)
                raw.present.add("gimbal")
            else:
                raw.heading = yaw
                raw.present.add("heading")
    baro = _BAROMETER_RE.search(text)
    if baro is not None:
        raw.alts["barometer"] = _number(baro.group(1), "BAROMETER", line)
        raw.present.add("rel_alt")
    for key, value in _ITEM_RE.findall(_TUPLE_RE.sub("", text)):
        if key == "H":
            raw.alts["h"] = _number(value, "H (height)", line)
            raw.present.add("rel_alt")
        else:
            raw.distance = _number(value, "D (distance)", line)


# --------------------------------------------------------------------------------------------------
# GPS order
# --------------------------------------------------------------------------------------------------
def _haversine_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2.0) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2.0) ** 2
    return 2.0 * 6371008.8 * math.asin(min(1.0, math.sqrt(a)))


def _pair(a: float, b: float, lon_first: bool) -> Tuple[float, float]:
    """(lat, lon) from the two GPS values."""
    return (b, a) if lon_first else (a, b)


def _valid_latlon(lat: float, lon: float) -> bool:
    return -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0


def _gps_order(raws: List[_Raw], gps_order: Optional[str], name: str) -> bool:
    """True when GPS(a, b) is (longitude, latitude) in this file (rules in the module docstring)."""
    if gps_order is not None:
        return gps_order == "lonlat"
    usable = [r for r in raws if r.gps is not None and r.gps[0] is not None and r.gps[1] is not None
              and not (r.gps[0] == 0.0 and r.gps[1] == 0.0)]
    if not usable:
        return True
    first_a = next((r for r in usable if abs(r.gps[0]) > 90.0), None)
    first_b = next((r for r in usable if abs(r.gps[1]) > 90.0), None)
    if first_a is not None and first_b is not None:
        raise TelemetryError(
            f"{name}:{first_b.gps_line}: GPS values put the longitude second here ({first_b.gps[1]:g} is not a "
            f"latitude) but first at line {first_a.gps_line} ({first_a.gps[0]:g}): cannot decide the order")
    if first_a is not None or first_b is not None:
        return first_a is not None
    errors = {True: 0.0, False: 0.0}
    used = 0
    for r in usable:
        if r.home is None or None in r.home or r.distance is None or r.distance < 30.0:
            continue
        for lon_first in (True, False):
            lat, lon = _pair(r.gps[0], r.gps[1], lon_first)
            hlat, hlon = _pair(r.home[0], r.home[1], lon_first)
            errors[lon_first] += abs(_haversine_m(lat, lon, hlat, hlon) - r.distance)
        used += 1
    if used and min(errors.values()) < 0.5 * max(errors.values()):
        return errors[True] < errors[False]
    third = next((r.gps[2] for r in usable if r.gps[2]), "")
    return not re.fullmatch(r"[-+]?[\d.]+\s*[mM]", third)


def _check_home(raws: List[_Raw], name: str) -> Optional[str]:
    """A warning text when the positions disagree with HOME (and D), else None."""
    with_home = [r for r in raws if r.record is not None and r.home is not None and None not in r.home
                 and r.record.latitude is not None and r.record.longitude is not None]
    if not with_home:
        return None
    with_d = [r for r in with_home if r.distance is not None and r.distance >= 30.0]
    if with_d:
        ratios = []
        for r in with_d:
            hlat, hlon = r.home_latlon
            d = _haversine_m(r.record.latitude, r.record.longitude, hlat, hlon)
            ratios.append(abs(d - r.distance) / (15.0 + 0.05 * r.distance))
        if statistics.median(ratios) > 1.0:
            return (f"{name}: the distance from GPS to HOME does not match the written distance D (median error "
                    f"{statistics.median(ratios):.1f} x tolerance): check the GPS order (gps_order=)")
        return None
    far = max(with_home, key=lambda r: _haversine_m(r.record.latitude, r.record.longitude, *r.home_latlon))
    dist = _haversine_m(far.record.latitude, far.record.longitude, *far.home_latlon)
    if dist > 50_000.0:
        return (f"{name}:{far.gps_line}: GPS position {dist / 1000.0:.0f} km from HOME: check the GPS order "
                f"(gps_order=)")
    return None


# --------------------------------------------------------------------------------------------------
# read_srt
# --------------------------------------------------------------------------------------------------
def _read_text(path: Path) -> str:
    data = path.read_bytes()
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    return text.replace("\r\n", "\n").replace("\r", "\n")


def _build_record(raw: _Raw, lon_first: bool) -> TelemetryRecord:
    line = raw.block.line
    lat, lon = raw.lat, raw.lon
    if lat is None and lon is None and raw.gps is not None:
        a, b = raw.gps[0], raw.gps[1]
        lat, lon = (b, a) if lon_first else (a, b)
        line = raw.gps_line or line
    if lat == 0.0 and lon == 0.0:
        lat = lon = None  # no GPS fix yet
    if lat is not None and not -90.0 <= lat <= 90.0:
        raise _Bad(line, f"latitude {lat:g} outside [-90, 90]")
    if lon is not None and not -180.0 <= lon <= 180.0:
        raise _Bad(line, f"longitude {lon:g} outside [-180, 180]")
    if raw.home is not None and None not in raw.home:
        raw.home_latlon = _pair(raw.home[0], raw.home[1], lon_first)
        if not _valid_latlon(*raw.home_latlon):
            raise _Bad(raw.gps_line or line, f"HOME{raw.home} is not a valid position in the file's GPS order")
    else:
        raw.home = None
    rel = None
    for key in ("rel_alt", "altitude", "h", "barometer"):
        if key in raw.alts:
            rel = raw.alts[key]
            break
    return TelemetryRecord(
        index=raw.block.index, start_s=raw.start_s if raw.start_s is not None else 0.0,
        end_s=raw.end_s if raw.end_s is not None else 0.0, datetime=raw.datetime, latitude=lat, longitude=lon,
        rel_altitude_m=rel, abs_altitude_m=raw.abs_alt, gimbal_pitch_deg=raw.gimbal.get("pitch"),
        gimbal_yaw_deg=raw.gimbal.get("yaw"), gimbal_roll_deg=raw.gimbal.get("roll"), heading_deg=raw.heading)


def read_srt(path: PathLike, *, gps_order: Optional[str] = None, strict: bool = False,
             allow_truncated: bool = False) -> List[TelemetryRecord]:
    """Read the telemetry of a DJI subtitle file.

    Args:
        path: the .SRT file.
        gps_order: "lonlat" or "latlon" to force the order of the two values in `GPS(a, b, ..)`; None (default)
            decides per file (rules in the module docstring).
        strict: raise on any bad record instead of skipping isolated ones with a warning.
        allow_truncated: drop a truncated last record (one missing fields the others have) with a warning instead
            of raising.

    Returns:
        The records in file order (strictly increasing start_s), each a TelemetryRecord.

    Raises:
        TelemetryError: (a ValueError) "{path}:{line}: ..." for an empty file, a bad record that is not isolated,
            a truncated last record, contradictory GPS values.
        FileNotFoundError: `path` does not exist.

    Warns:
        TelemetryWarning: isolated bad records were skipped (with their count), a truncated last record was
            dropped, or the positions disagree with the home point.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f"path: expected a file path (str or os.PathLike), got {type(path).__name__}")
    if gps_order not in (None, "lonlat", "latlon"):
        raise ValueError(f"gps_order: expected None, 'lonlat' or 'latlon', got {gps_order!r}")
    path = Path(path)
    name = str(path)
    text = _read_text(path)
    if not text.strip():
        raise TelemetryError(f"{name}:1: empty file: no subtitle records")
    blocks = _split_blocks(text.split("\n"))

    raws: List[_Raw] = []
    for block in blocks:
        try:
            raws.append(_parse_block(block))
        except _Bad as bad:
            raws.append(_Raw(block=block, bad=bad))
    parsed = [r for r in raws if r.bad is None]

    # Fields most records (that parse) carry must be in every record.
    total = len(parsed)
    counts = {key: sum(key in r.present for r in parsed) for key in _FIELD_NAMES}
    expected = [key for key, count in counts.items() if count * 2 > total]
    for r in parsed:
        missing = [key for key in expected if key not in r.present]
        if missing:
            if len({counts[key] for key in missing}) == 1:
                what = (", ".join(_FIELD_NAMES[key] for key in missing)
                        + f" (written in {counts[missing[0]]} of the {total} records)")
            else:
                what = ", ".join(f"{_FIELD_NAMES[key]} (written in {counts[key]} of the {total} records)"
                                 for key in missing)
            r.bad = _Bad(r.block.line, f"missing {what}", kind="missing")

    lon_first = _gps_order([r for r in raws if r.bad is None], gps_order, name)
    for r in raws:
        if r.bad is None:
            try:
                r.record = _build_record(r, lon_first)
            except _Bad as bad:
                r.bad = bad

    good = [r for r in raws if r.bad is None]
    has_timecodes = "timecode" in expected
    if not has_timecodes and good:
        if "datetime" not in expected:
            raise TelemetryError(f"{name}:{good[0].block.line}: records have neither timecodes nor dates: "
                                 f"cannot place them in time")
        gaps = [(b.datetime - a.datetime).total_seconds() for a, b in zip(good, good[1:])]
        step = statistics.median(gaps) if gaps else 1.0
        if step <= 0.0:
            raise TelemetryError(f"{name}:{good[0].block.line}: the dates do not advance (median step {step:g} s):"
                                 f" cannot place records without timecodes in time")
        first_index = good[0].block.index
        for r in good:
            start = (r.block.index - first_index) * step
            r.record = _replace_times(r.record, start, start + step)

    # Time must move forward.
    previous: Optional[_Raw] = None
    previous_dt: Optional[_dt.datetime] = None
    for r in raws:
        if r.bad is not None:
            continue
        rec = r.record
        line = r.timecode_line or r.block.line
        if rec.end_s < rec.start_s:
            r.bad = _Bad(line, f"ends ({rec.end_s:.3f} s) before it starts ({rec.start_s:.3f} s)")
        elif previous is not None and rec.start_s <= previous.record.start_s:
            what = "start time" if has_timecodes else "record number"
            r.bad = _Bad(line, f"time goes backwards: {what} gives {rec.start_s:.3f} s after "
                               f"{previous.record.start_s:.3f} s at line {previous.block.line}")
        elif previous_dt is not None and rec.datetime is not None and rec.datetime < previous_dt:
            r.bad = _Bad(line, f"time goes backwards: date {rec.datetime} after {previous_dt}")
        if r.bad is None:
            previous = r
            if rec.datetime is not None:
                previous_dt = rec.datetime

    records, skipped = _select(raws, name, strict=strict, allow_truncated=allow_truncated)
    messages = []
    if skipped:
        listed = "; ".join(f"line {r.bad.line}: {_label(r)}{r.bad.reason}" for r in skipped[:3])
        more = f"; and {len(skipped) - 3} more" if len(skipped) > 3 else ""
        messages.append(f"{name}: skipped {len(skipped)} bad record(s) among good ones: {listed}{more}")
    home_warning = _check_home([r for r in raws if r.bad is None], name)
    if home_warning:
        messages.append(home_warning)
    for message in messages:
        warnings.warn(message, TelemetryWarning, stacklevel=2)
    return records


def _label(raw: _Raw) -> str:
    return f"record {raw.block.index}: " if raw.block.index is not None else ""


def _replace_times(record: TelemetryRecord, start: float, end: float) -> TelemetryRecord:
    return dataclasses.replace(record, start_s=start, end_s=end)


def _select(raws: List[_Raw], name: str, *, strict: bool, allow_truncated: bool
            ) -> Tuple[List[TelemetryRecord], List[_Raw]]:
    """Keep the good records; skip isolated bad ones; raise for the rest."""
    n = len(raws)
    skipped: List[_Raw] = []
    for i, r in enumerate(raws):
        if r.bad is None:
            continue
        last = i == n - 1
        if last and r.bad.kind == "missing" and n > 1:
            if allow_truncated and not strict:
                warnings.warn(f"{name}:{r.bad.line}: {_label(r)}dropped a truncated last record ({r.bad.reason})",
                              TelemetryWarning, stacklevel=3)
                continue
            raise TelemetryError(f"{name}:{r.bad.line}: {_label(r)}{r.bad.reason}: the file ends inside this "
                                 f"record (truncated file?); pass allow_truncated=True to drop it")
        isolated = 0 < i < n - 1 and raws[i - 1].bad is None and raws[i + 1].bad is None
        if strict or not isolated:
            raise TelemetryError(f"{name}:{r.bad.line}: {_label(r)}{r.bad.reason}")
        skipped.append(r)
    return [r.record for r in raws if r.bad is None], skipped


# --------------------------------------------------------------------------------------------------
# write_srt
# --------------------------------------------------------------------------------------------------
def _timecode(ms: int) -> str:
    h, rest = divmod(ms, 3_600_000)
    m, rest = divmod(rest, 60_000)
    s, rest = divmod(rest, 1000)
    return f"{h:02d}:{m:02d}:{s:02d},{rest:03d}"


def _finite(value, what: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{what}: expected a finite number or None, got {value!r}")


def _bracket_lines(rec: TelemetryRecord, where: str) -> List[str]:
    for attr in ("latitude", "longitude", "rel_altitude_m", "abs_altitude_m", "gimbal_pitch_deg", "gimbal_yaw_deg",
                 "gimbal_roll_deg", "heading_deg"):
        value = getattr(rec, attr)
        if value is not None:
            _finite(value, f"{where}.{attr}")
    if rec.latitude is not None and not -90.0 <= rec.latitude <= 90.0:
        raise ValueError(f"{where}.latitude: expected a value in [-90, 90], got {rec.latitude!r}")
    if rec.longitude is not None and not -180.0 <= rec.longitude <= 180.0:
        raise ValueError(f"{where}.longitude: expected a value in [-180, 180], got {rec.longitude!r}")
    parts = []
    if rec.latitude is not None:
        parts.append(f"[latitude: {rec.latitude:.6f}]")
    if rec.longitude is not None:
        parts.append(f"[longitude: {rec.longitude:.6f}]")
    alt = []
    if rec.rel_altitude_m is not None:
        alt.append(f"rel_alt: {rec.rel_altitude_m:.3f}")
    if rec.abs_altitude_m is not None:
        alt.append(f"abs_alt: {rec.abs_altitude_m:.3f}")
    if alt:
        parts.append("[" + " ".join(alt) + "]")
    gimbal = []
    for key, attr in (("gb_yaw", "gimbal_yaw_deg"), ("gb_pitch", "gimbal_pitch_deg"), ("gb_roll", "gimbal_roll_deg")):
        value = getattr(rec, attr)
        if value is not None:
            gimbal.append(f"{key}: {value:.1f}")
    if gimbal:
        parts.append("[" + " ".join(gimbal) + "]")
    if rec.heading_deg is not None:
        parts.append(f"[drone_yaw: {rec.heading_deg:.1f}]")
    return [" ".join(parts)] if parts else []


def write_srt(records: Sequence[TelemetryRecord], path: PathLike, style: str = "bracket") -> Path:
    """Write telemetry as a DJI subtitle file that read_srt reads back.

    style="bracket" writes DJI's newer format (format 1 of the module docstring), one record as:

        1
        00:00:00,000 --> 00:00:00,033
        <font size="28">FrameCnt: 1, DiffTime: 33ms
        2023-05-01 12:00:00,000,000
        [latitude: 63.430500] [longitude: 10.395100] [rel_alt: 50.000 abs_alt: 62.500] [gb_yaw: 12.0 ...
            ... gb_pitch: -90.0 gb_roll: 0.0] [drone_yaw: 11.5] </font>

    (the bracket fields and `</font>` on one line), records separated by a blank line, LF line ends, UTF-8.

    Only the fields that are not None are written (the date line only with a datetime). Precision, as DJI writes:
    latitude/longitude 6 decimals, altitudes 3, angles 1; times in whole milliseconds. A position of exactly
    0.0, 0.0 reads back as None (DJI's "no fix"). A datetime's time zone is not written.

    The file is written to a temporary file in the same folder, then renamed over `path` (os.replace), so a reader
    never sees half a file.

    Args:
        records: at least one TelemetryRecord; indices strictly increasing positive integers, start_s strictly
            increasing (after rounding to milliseconds), 0 <= start_s <= end_s.
        path: the file to write (its folder must exist).
        style: one of SRT_STYLES ("bracket").

    Returns:
        `path` as a Path.

    Raises:
        ValueError: a record or argument that cannot be written (the message names it).
    """
    if style not in SRT_STYLES:
        raise ValueError(f"style: expected one of {', '.join(repr(s) for s in SRT_STYLES)}, got {style!r}")
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f"path: expected a file path (str or os.PathLike), got {type(path).__name__}")
    if isinstance(records, (str, bytes)) or not isinstance(records, Sequence) or len(records) == 0:
        raise ValueError(f"records: expected a non-empty sequence of TelemetryRecord, got {records!r:.80}")
    out: List[str] = []
    previous_index, previous_ms = 0, -1
    for i, rec in enumerate(records):
        where = f"records[{i}]"
        if not isinstance(rec, TelemetryRecord):
            raise ValueError(f"{where}: expected a TelemetryRecord, got {type(rec).__name__}")
        if isinstance(rec.index, bool) or not isinstance(rec.index, int) or rec.index <= previous_index:
            raise ValueError(f"{where}.index: expected an integer above {previous_index} (strictly increasing, "
                             f"from 1), got {rec.index!r}")
        _finite(rec.start_s, f"{where}.start_s")
        _finite(rec.end_s, f"{where}.end_s")
        if rec.start_s < 0.0 or rec.end_s < rec.start_s:
            raise ValueError(f"{where}: expected 0 <= start_s <= end_s, got start_s={rec.start_s!r}, "
                             f"end_s={rec.end_s!r}")
        start_ms, end_ms = round(rec.start_s * 1000.0), round(rec.end_s * 1000.0)
        if start_ms <= previous_ms:
            raise ValueError(f"{where}.start_s: expected a time after the previous record's (in whole "
                             f"milliseconds), got {rec.start_s!r}")
        if rec.datetime is not None and not isinstance(rec.datetime, _dt.datetime):
            raise ValueError(f"{where}.datetime: expected a datetime.datetime or None, got {rec.datetime!r}")
        previous_index, previous_ms = rec.index, start_ms
        lines = [f'<font size="28">FrameCnt: {rec.index}, DiffTime: {end_ms - start_ms}ms']
        if rec.datetime is not None:
            d = rec.datetime
            lines.append(f"{d:%Y-%m-%d %H:%M:%S},{d.microsecond // 1000:03d},{d.microsecond % 1000:03d}")
        lines.extend(_bracket_lines(rec, where))
        lines[-1] += " </font>"
        out.append(f"{rec.index}\n{_timecode(start_ms)} --> {_timecode(end_ms)}\n" + "\n".join(lines) + "\n")
    text = "\n".join(out)

    path = Path(path)
    target_mode = path.stat().st_mode & 0o777 if path.exists() else 0o644
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(path.parent))
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, target_mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path
