"""DJI photo telemetry: the `drone-dji:` fields of the XMP packet in a JPEG (or any file that embeds one).

DJI cameras write an XMP packet (`<x:xmpmeta ...> ... </x:xmpmeta>`, in an APP1 segment of the JPEG) whose
`rdf:Description` carries fields in the namespace `http://www.dji.com/drone-dji/1.0/`, as attributes
(`drone-dji:RelativeAltitude="+100.20"`) or as elements (`<drone-dji:RelativeAltitude>+100.20</...>`). DJI's
manuals describe them: AbsoluteAltitude (geodetic altitude), RelativeAltitude (above the take-off point),
GimbalRollDegree / GimbalYawDegree / GimbalPitchDegree and FlightRollDegree / FlightYawDegree / FlightPitchDegree
(NED frame, rotation order ZYX), GpsLatitude, GpsLongitude (some firmware spells it GpsLongtitude). Gimbal pitch is
DJI's convention (0 = horizon, -90 = straight down), which TelemetryRecord uses too: nothing is converted.

No dependency beyond the standard library: the bytes are scanned for the packet, which is parsed with
xml.etree.ElementTree.
"""
from __future__ import annotations

import datetime as _dt
import math
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Dict, List, Optional, Union

from .record import TelemetryError, TelemetryRecord

__all__ = ["read_dji_xmp", "xmp_record", "DJI_XMP_NAMESPACE"]

DJI_XMP_NAMESPACE = "http://www.dji.com/drone-dji/1.0/"

_START = b"<x:xmpmeta"
_END = b"</x:xmpmeta>"
_XMP_NAMESPACE = "http://ns.adobe.com/xap/1.0/"
_NUMBER_RE = re.compile(r"\s*[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?\s*")

Source = Union[str, "os.PathLike[str]", bytes, bytearray, memoryview]


def _load(path_or_bytes: Source) -> "tuple[bytes, str]":
    if isinstance(path_or_bytes, (bytes, bytearray, memoryview)):
        return bytes(path_or_bytes), "<bytes>"
    if isinstance(path_or_bytes, (str, os.PathLike)):
        path = Path(path_or_bytes)
        return path.read_bytes(), str(path)
    raise ValueError(f"path_or_bytes: expected a file path or the file's bytes, got {type(path_or_bytes).__name__}")


def _packets(data: bytes, name: str) -> List[str]:
    """Every `<x:xmpmeta ...>...</x:xmpmeta>` packet in the bytes, decoded as UTF-8."""
    packets = []
    start = data.find(_START)
    while start != -1:
        end = data.find(_END, start)
        if end == -1:
            raise TelemetryError(f"{name}: XMP packet at byte {start} has no closing </x:xmpmeta> (truncated file?)")
        end += len(_END)
        packets.append(data[start:end].decode("utf-8", errors="replace"))
        start = data.find(_START, end)
    return packets


def _convert(text: str):
    """'+100.20' -> 100.2; anything that is not a number stays a string."""
    if _NUMBER_RE.fullmatch(text):
        value = float(text)
        if math.isfinite(value):
            return value
    return text.strip()


def _split(tag: str) -> "tuple[str, str]":
    if tag.startswith("{"):
        namespace, _, local = tag[1:].partition("}")
        return namespace, local
    return "", tag


def _is_dji(namespace: str) -> bool:
    return namespace.startswith("http://www.dji.com/drone-dji/")


def _parse_packet(packet: str, name: str) -> "tuple[Dict[str, object], Optional[str]]":
    """(drone-dji fields, xmp:CreateDate or None) of one packet."""
    try:
        root = ET.fromstring(packet)
    except ET.ParseError as exc:
        raise TelemetryError(f"{name}: the XMP packet is not well-formed XML ({exc})") from None
    fields: Dict[str, object] = {}
    created: Optional[str] = None
    for element in root.iter():
        for key, value in element.attrib.items():
            namespace, local = _split(key)
            if _is_dji(namespace):
                fields.setdefault(local, _convert(value))
            elif namespace == _XMP_NAMESPACE and local == "CreateDate" and created is None:
                created = value
        namespace, local = _split(element.tag)
        if _is_dji(namespace) and len(element) == 0:
            fields.setdefault(local, _convert(element.text or ""))
        elif namespace == _XMP_NAMESPACE and local == "CreateDate" and created is None:
            created = (element.text or "").strip()
    return fields, created


def _dji_fields(path_or_bytes: Source) -> "tuple[Dict[str, object], Optional[str], str]":
    data, name = _load(path_or_bytes)
    for packet in _packets(data, name):
        fields, created = _parse_packet(packet, name)
        if fields:
            return fields, created, name
    return {}, None, name


def read_dji_xmp(path_or_bytes: Source) -> Dict[str, object]:
    """The `drone-dji:` fields of the first XMP packet that has any.

    Args:
        path_or_bytes: a file path (JPEG, DNG, ...) or the file's bytes.

    Returns:
        {local name: value}, e.g. {"RelativeAltitude": 100.2, "GimbalPitchDegree": -90.0, "Model": "..."}:
        numbers as float ("+100.20" -> 100.2), other values as str. Empty when the file has no XMP packet or no
        drone-dji field.

    Raises:
        TelemetryError: a packet without its closing tag, or one that is not well-formed XML.
        ValueError: `path_or_bytes` is neither a path nor bytes.
        FileNotFoundError: the path does not exist.
    """
    return _dji_fields(path_or_bytes)[0]


def _number(fields: Dict[str, object], name: str, *keys: str) -> Optional[float]:
    for key in keys:
        if key in fields:
            value = fields[key]
            if isinstance(value, float):
                return value
            raise TelemetryError(f"{name}: drone-dji:{key}: expected a number, got {value!r}")
    return None


def _created(text: Optional[str]) -> Optional[_dt.datetime]:
    if not text:
        return None
    try:
        return _dt.datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError:
        return None


def xmp_record(path_or_bytes: Source) -> Optional[TelemetryRecord]:
    """A photo's DJI XMP telemetry as a TelemetryRecord, or None when it has no drone-dji field.

    Mapping: RelativeAltitude -> rel_altitude_m, AbsoluteAltitude -> abs_altitude_m, GimbalPitchDegree /
    GimbalYawDegree / GimbalRollDegree -> gimbal_*_deg, FlightYawDegree -> heading_deg, GpsLatitude -> latitude,
    GpsLongitude (or GpsLongtitude) -> longitude, xmp:CreateDate (ISO 8601) -> datetime when it parses. index 0,
    start_s = end_s = 0.0. A position of 0.0, 0.0 (no GPS fix) gives None, None.

    Raises:
        TelemetryError: as read_dji_xmp, or a field that should be a number is not, or a latitude/longitude is out
            of range; the message names the file and the field.
    """
    fields, created, name = _dji_fields(path_or_bytes)
    if not fields:
        return None
    lat = _number(fields, name, "GpsLatitude")
    lon = _number(fields, name, "GpsLongitude", "GpsLongtitude")
    if lat == 0.0 and lon == 0.0:
        lat = lon = None
    if lat is not None and not -90.0 <= lat <= 90.0:
        raise TelemetryError(f"{name}: drone-dji:GpsLatitude: expected a value in [-90, 90], got {lat:g}")
    if lon is not None and not -180.0 <= lon <= 180.0:
        raise TelemetryError(f"{name}: drone-dji:GpsLongitude: expected a value in [-180, 180], got {lon:g}")
    return TelemetryRecord(
        index=0, start_s=0.0, end_s=0.0, datetime=_created(created), latitude=lat, longitude=lon,
        rel_altitude_m=_number(fields, name, "RelativeAltitude"),
        abs_altitude_m=_number(fields, name, "AbsoluteAltitude"),
        gimbal_pitch_deg=_number(fields, name, "GimbalPitchDegree"),
        gimbal_yaw_deg=_number(fields, name, "GimbalYawDegree"),
        gimbal_roll_deg=_number(fields, name, "GimbalRollDegree"),
        heading_deg=_number(fields, name, "FlightYawDegree"),
    )
