"""Flight telemetry: DJI subtitle files (.SRT) and DJI photo XMP, as TelemetryRecord.

- record: TelemetryRecord (fields and conventions), TelemetryError, TelemetryWarning, telemetry_at (interpolation
  in video time).
- srt: read_srt, write_srt (the formats read, the per-file rules and what each test fixture gives are in its
  docstring).
- xmp: read_dji_xmp, xmp_record.

Every public name of the submodules is re-exported here (`maritime_sod.telemetry.read_srt` etc.).
"""
from .record import *  # noqa: F401,F403
from .srt import *  # noqa: F401,F403
from .xmp import *  # noqa: F401,F403
from . import record, srt, xmp

__all__ = record.__all__ + srt.__all__ + xmp.__all__
