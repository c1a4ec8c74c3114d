"""read_srt / write_srt / telemetry_at on the real DJI fixtures (tests/fixtures/dji_srt) and on hand-written files.

Every expected value below was read by eye from the fixture files (or worked out by hand in a comment).
"""
import datetime as dt
import math
import os
import random
import warnings

import pytest

from maritime_sod.telemetry import (
    TelemetryError,
    TelemetryRecord,
    TelemetryWarning,
    read_srt,
    telemetry_at,
    write_srt,
)

NUMERIC = ("latitude", "longitude", "rel_altitude_m", "abs_altitude_m", "gimbal_pitch_deg", "gimbal_yaw_deg",
           "gimbal_roll_deg", "heading_deg")
OPTIONAL = ("datetime",) + NUMERIC


def R(index, start, end, datetime=None, latitude=None, longitude=None, rel=None, abs_=None, pitch=None, yaw=None,
      roll=None, heading=None):
    return TelemetryRecord(index=index, start_s=start, end_s=end, datetime=datetime, latitude=latitude,
                           longitude=longitude, rel_altitude_m=rel, abs_altitude_m=abs_, gimbal_pitch_deg=pitch,
                           gimbal_yaw_deg=yaw, gimbal_roll_deg=roll, heading_deg=heading)


def assert_same(got, want, tol=1e-9):
    assert got.index == want.index
    assert got.start_s == pytest.approx(want.start_s, abs=1e-9)
    assert got.end_s == pytest.approx(want.end_s, abs=1e-9)
    assert got.datetime == want.datetime
    for name in NUMERIC:
        a, b = getattr(got, name), getattr(want, name)
        if b is None:
            assert a is None, name
        else:
            assert a == pytest.approx(b, abs=tol), name


# --------------------------------------------------------------------------------------------------
# the ten fixtures
# --------------------------------------------------------------------------------------------------
FIXTURES = {
    # file: (count, fields present in every record (all others None in every record), first record, last record)
    "air2s.srt": (17, {"datetime", "latitude", "longitude", "rel_altitude_m"},
                  R(1, 0.0, 0.033, dt.datetime(2022, 8, 7, 13, 40, 40, 774808), 41.424724, 2.234156, rel=117.0),
                  R(17, 0.533, 0.567, dt.datetime(2022, 8, 7, 13, 40, 41, 308639), 41.424730, 2.234102, rel=117.1)),
    "mavic_air2.srt": (25, {"datetime", "latitude", "longitude", "rel_altitude_m"},
                       R(1, 0.0, 0.016, dt.datetime(2022, 5, 1, 15, 1, 58, 531716), 41.420684, 2.162162, rel=27.3),
                       R(25, 0.4, 0.416, dt.datetime(2022, 5, 1, 15, 1, 58, 931885), 41.420686, 2.162162, rel=29.2)),
    "mavic_air.SRT": (2, {"datetime"},
                      R(1, 0.0, 0.039, dt.datetime(2018, 2, 19, 8, 4, 51, 265847)),
                      R(2, 0.039, 0.079, dt.datetime(2018, 2, 19, 8, 4, 51, 305846))),
    # no timecodes: start_s = index - 1 (the dates step by 1 s); the first date line has extra groups
    "mavic_2_style.SRT": (468, {"datetime", "latitude", "longitude"},
                          R(1, 0.0, 1.0, dt.datetime(2017, 8, 5, 14, 11, 51, 393525), -20.2533, 149.0251),
                          R(468, 467.0, 468.0, dt.datetime(2017, 8, 5, 14, 19, 39, 393525), -20.2532, 149.0251)),
    # GPS(lat, lon, 0.0M): latitude first
    "matrice_300.srt": (381, {"datetime", "latitude", "longitude", "rel_altitude_m"},
                        R(1, 0.0, 1.0, dt.datetime(2022, 6, 21, 16, 6, 17), 36.6146, -6.1120, rel=0.3),
                        R(381, 380.0, 381.0, dt.datetime(2022, 6, 21, 16, 12, 37), 36.6146, -6.1120, rel=0.0)),
    # GPS (lon, lat, sats)
    "mavic_mini.SRT": (117, {"latitude", "longitude", "rel_altitude_m"},
                       R(1, 0.0, 1.0, None, 48.0771, -121.7458, rel=200.70),
                       R(117, 116.0, 117.0, None, 48.0775, -121.7476, rel=200.80)),
    "p4p_sample.SRT": (5, {"latitude", "longitude", "rel_altitude_m"},
                       R(1, 0.0, 1.0, None, 47.4692, 8.2090, rel=45.60),
                       R(5, 4.0, 5.0, None, 47.4692, 8.2090, rel=45.60)),
    # G.PRY (-24.4°, 0.0°, 110.4°) = gimbal (pitch, roll, yaw); F.PRY third value = heading
    "p4_rtk.SRT": (55, {"latitude", "longitude", "rel_altitude_m", "gimbal_pitch_deg", "gimbal_yaw_deg",
                        "gimbal_roll_deg", "heading_deg"},
                   R(1, 0.0, 1.0, None, -34.237922, -58.851745, rel=85.80, pitch=-24.4, yaw=110.4, roll=0.0,
                     heading=110.1),
                   R(55, 54.0, 55.0, None, -34.232349, -58.849196, rel=85.80, pitch=-24.4, yaw=111.9, roll=0.0,
                     heading=109.2)),
}


@pytest.fixture(scope="module")
def srt_dir(fixtures_dir):
    return fixtures_dir / "dji_srt"


@pytest.mark.parametrize("name", sorted(FIXTURES))
def test_fixture_counts_fields_first_and_last(srt_dir, name):
    count, present, first, last = FIXTURES[name]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the good fixtures read without any warning
        records = read_srt(srt_dir / name)
    assert len(records) == count
    assert_same(records[0], first)
    assert_same(records[-1], last)
    for field in OPTIONAL:
        values = [getattr(r, field) for r in records]
        if field in present:
            assert all(v is not None for v in values), field
        else:
            assert all(v is None for v in values), field
    starts = [r.start_s for r in records]
    assert all(a < b for a, b in zip(starts, starts[1:]))
    assert [r.index for r in records] == list(range(1, count + 1))


def test_fixture_details_read_by_eye(srt_dir):
    m300 = read_srt(srt_dir / "matrice_300.srt")
    # record 379: "00:06:18,000 --> 00:06:19,000", "2022.06.21 16:12:35", "BAROMETER:-0.1M"
    assert_same(m300[378], R(379, 378.0, 379.0, dt.datetime(2022, 6, 21, 16, 12, 35), 36.6146, -6.1120, rel=-0.1))
    m2 = read_srt(srt_dir / "mavic_2_style.SRT")
    # records 279-281: dates 14:16:29, 14:16:31, 14:16:31 (the 1 s clock skips and repeats); times by number
    assert_same(m2[278], R(279, 278.0, 279.0, dt.datetime(2017, 8, 5, 14, 16, 29, 393525), -20.2532, 149.0260))
    assert_same(m2[279], R(280, 279.0, 280.0, dt.datetime(2017, 8, 5, 14, 16, 31, 393525), -20.2532, 149.0259))
    assert_same(m2[280], R(281, 280.0, 281.0, dt.datetime(2017, 8, 5, 14, 16, 31, 393525), -20.2533, 149.0258))
    rtk = read_srt(srt_dir / "p4_rtk.SRT")
    # record 6: GPS (-58.851624, -34.237664, 14), H 86.07m, F.PRY (5.7°, -21.7°, 109.8°),
    # G.PRY (-24.3°, 0.0°, 111.3°)
    assert_same(rtk[5], R(6, 5.0, 6.0, None, -34.237664, -58.851624, rel=86.07, pitch=-24.3, yaw=111.3, roll=0.0,
                          heading=109.8))


def test_broken_empty(srt_dir):
    with pytest.raises(TelemetryError, match=r"broken_empty\.SRT:1: empty file"):
        read_srt(srt_dir / "broken_empty.SRT")


def test_broken_incomplete_raises_then_reads_with_allow_truncated(srt_dir):
    path = srt_dir / "broken_incomplete.SRT"
    # record 20 starts at line 115 (6 lines per record) and stops after its HOME line
    with pytest.raises(TelemetryError, match=r"broken_incomplete\.SRT:115: record 20: missing position, altitude "
                                             r"\(written in 19 of the 20 records\).*truncated"):
        read_srt(path)
    with pytest.raises(TelemetryError, match="truncated"):
        read_srt(path, allow_truncated=True, strict=True)
    with pytest.warns(TelemetryWarning, match=r"broken_incomplete\.SRT:115: record 20: dropped a truncated last"):
        records = read_srt(path, allow_truncated=True)
    assert len(records) == 19
    # HOME(-58.4563,-34.7386) 2017.07.03 10:15:03 / GPS(-58.4563,-34.7383,19) BAROMETER:20.1: longitude first
    assert_same(records[0], R(1, 1.0, 2.0, dt.datetime(2017, 7, 3, 10, 15, 3), -34.7383, -58.4563, rel=20.1))
    assert_same(records[-1], R(19, 19.0, 20.0, dt.datetime(2017, 7, 3, 10, 15, 21), -34.7383, -58.4563, rel=7.7))


# --------------------------------------------------------------------------------------------------
# GPS order
# --------------------------------------------------------------------------------------------------
def _write(tmp_path, text, name="t.srt"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _comma_file(gps_lines):
    """P4-style records, one a second, with the given text after 'F/2.8, SS 100, ISO 100, EV 0, '."""
    out = []
    for i, body in enumerate(gps_lines):
        out.append(f"{i + 1}\n00:00:{i:02d},000 --> 00:00:{i + 1:02d},000\nF/2.8, SS 100, ISO 100, EV 0, {body}\n")
    return "\n".join(out)


def test_gps_order_range_rule(tmp_path):
    # |b| > 90: b must be the longitude, although this format is longitude-first by default
    path = _write(tmp_path, _comma_file(["GPS (8.2000, 120.5000, 12), H 10.0m"] * 2 + [
        "GPS (8.2001, 45.0000, 12), H 10.0m"]))
    records = read_srt(path)
    assert (records[0].latitude, records[0].longitude) == (8.2, 120.5)
    assert (records[2].latitude, records[2].longitude) == (8.2001, 45.0)


def test_gps_order_contradiction_raises(tmp_path):
    path = _write(tmp_path, _comma_file(["GPS (-121.0, 48.0, 12), H 1m", "GPS (48.0, -121.0, 12), H 1m"]))
    with pytest.raises(TelemetryError, match=r"t\.srt:7: GPS values put the longitude second.*line 3"):
        read_srt(path)


def test_gps_order_home_distance_rule(tmp_path):
    # Latitude first here: 0.02 deg of longitude at 60 N = 0.02 * pi/180 * 6371008.8 m * cos(60 deg) = 1111.95 m,
    # the written D; read longitude first it would be 0.02 deg of latitude = 2223.9 m. The satellite count as third
    # value would otherwise mean longitude first (rule 4).
    path = _write(tmp_path, _comma_file([
        "GPS (60.000000, 10.020000, 12), HOME (60.000000, 10.000000, 5.00m), D 1111.95m, H 50.00m"] * 3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        records = read_srt(path)
    assert (records[0].latitude, records[0].longitude) == (60.0, 10.02)


def test_gps_order_format_rule(tmp_path):
    text = "1\n00:00:00,000 --> 00:00:01,000\n2022.06.21 16:06:17\nGPS(36.6146,-6.1120,{third}) BAROMETER:0.3{unit}\n"
    m300 = read_srt(_write(tmp_path, text.format(third="0.0M", unit="M"), "m300.srt"))
    assert (m300[0].latitude, m300[0].longitude) == (36.6146, -6.1120)
    old = read_srt(_write(tmp_path, text.format(third="19", unit=""), "old.srt"))
    assert (old[0].latitude, old[0].longitude) == (-6.1120, 36.6146)


def test_gps_order_argument(srt_dir):
    records = read_srt(srt_dir / "p4p_sample.SRT", gps_order="latlon")
    assert (records[0].latitude, records[0].longitude) == (8.2090, 47.4692)
    with pytest.raises(ValueError, match=r"gps_order: expected None, 'lonlat' or 'latlon', got 'xy'"):
        read_srt(srt_dir / "p4p_sample.SRT", gps_order="xy")


def test_home_check_warns_on_wrong_order(srt_dir, tmp_path):
    with pytest.warns(TelemetryWarning, match="does not match the written distance D"):
        read_srt(srt_dir / "p4_rtk.SRT", gps_order="latlon")
    # HOME without D: a position 1 deg of latitude (111 km) from HOME
    path = _write(tmp_path, "1\n00:00:00,000 --> 00:00:01,000\nHOME(10.0,50.0) 2017.07.03 10:15:03\n"
                            "GPS(10.0,51.0,19) BAROMETER:20.1\n")
    with pytest.warns(TelemetryWarning, match=r"t\.srt:4: GPS position 111 km from HOME"):
        read_srt(path)


# --------------------------------------------------------------------------------------------------
# broken input
# --------------------------------------------------------------------------------------------------
def _bracket_record(i, start_ms, end_ms, alt="[altitude: 100.000000]", lat="41.000000", extra=""):
    def tc(ms):
        return f"00:00:{ms // 1000:02d},{ms % 1000:03d}"

    return (f"{i}\n{tc(start_ms)} --> {tc(end_ms)}\n<font size=\"36\">SrtCnt : {i}, DiffTime : {end_ms - start_ms}ms\n"
            f"2022-08-07 13:40:{40 + start_ms // 1000:02d},{start_ms % 1000:03d},000\n{extra}"
            f"[iso : 100] [latitude: {lat}] [longitude: 2.000000] {alt} </font>\n")


def _bracket_file(n=5, changes=None):
    """n records 1 s apart; changes maps a 1-based record number to keyword overrides of _bracket_record."""
    recs = []
    for i in range(1, n + 1):
        kwargs = dict(start_ms=(i - 1) * 1000, end_ms=i * 1000)
        kwargs.update((changes or {}).get(i, {}))
        recs.append(_bracket_record(i, **kwargs))
    return "\n".join(recs)


def test_hand_written_bracket_file_reads(tmp_path):
    records = read_srt(_write(tmp_path, _bracket_file(3)))
    assert_same(records[1], R(2, 1.0, 2.0, dt.datetime(2022, 8, 7, 13, 40, 41), 41.0, 2.0, rel=100.0))


def test_isolated_garbage_line_is_skipped_with_warning(tmp_path):
    # record 3 starts at line 13 (6 lines per record); its garbage line is line 17
    path = _write(tmp_path, _bracket_file(5, {3: dict(extra="@@@ ### !!!\n")}))
    with pytest.warns(TelemetryWarning, match=r"t\.srt: skipped 1 bad record\(s\) among good ones: line 17: "
                                              r"record 3: unrecognised line '@@@ ### !!!'"):
        records = read_srt(path)
    assert [r.index for r in records] == [1, 2, 4, 5]
    with pytest.raises(TelemetryError, match=r"t\.srt:17: record 3: unrecognised line"):
        read_srt(path, strict=True)


def test_garbage_in_last_or_first_record_raises(tmp_path):
    path = _write(tmp_path, _bracket_file(3, {3: dict(extra="garbage\n")}))
    with pytest.raises(TelemetryError, match=r"t\.srt:17: record 3: unrecognised line 'garbage'"):
        read_srt(path)
    path = _write(tmp_path, "garbage before\n\n" + _bracket_file(3))
    with pytest.raises(TelemetryError, match=r"t\.srt:1: text outside a subtitle record: 'garbage before'"):
        read_srt(path)


def test_two_bad_records_in_a_row_raise(tmp_path):
    path = _write(tmp_path, _bracket_file(6, {3: dict(extra="x\n"), 4: dict(extra="y\n")}))
    with pytest.raises(TelemetryError, match=r"t\.srt:17: record 3: unrecognised line 'x'"):
        read_srt(path)


def test_stray_text_between_records_is_skipped(tmp_path):
    recs = _bracket_file(4).split("\n\n")
    path = _write(tmp_path, "\n\n".join(recs[:2] + ["stray text"] + recs[2:]))
    with pytest.warns(TelemetryWarning, match="text outside a subtitle record: 'stray text'"):
        records = read_srt(path)
    assert len(records) == 4


def test_time_going_backwards(tmp_path):
    # a single record whose timecode jumps back: skipped
    path = _write(tmp_path, _bracket_file(5, {3: dict(start_ms=500, end_ms=900)}))
    with pytest.warns(TelemetryWarning, match=r"line 14: record 3: time goes backwards: start time gives 0\.500 s "
                                              r"after 1\.000 s"):
        records = read_srt(path)
    assert [r.index for r in records] == [1, 2, 4, 5]
    # the clock restarts at record 4 (records 4, 5, 6 all before record 3): an error
    restart = {4: dict(start_ms=0, end_ms=1000), 5: dict(start_ms=1000, end_ms=2000), 6: dict(start_ms=2000,
                                                                                               end_ms=3000)}
    path = _write(tmp_path, _bracket_file(7, restart))
    with pytest.raises(TelemetryError, match=r"t\.srt:20: record 4: time goes backwards"):
        read_srt(path)
    # end before start
    path = _write(tmp_path, _bracket_file(3, {3: dict(start_ms=2000, end_ms=1500)}))
    with pytest.raises(TelemetryError, match=r"t\.srt:14: record 3: ends \(1\.500 s\) before it starts"):
        read_srt(path)


def test_date_going_backwards(tmp_path):
    text = _bracket_file(3).replace("2022-08-07 13:40:42,000,000", "2022-08-07 13:39:00,000,000")
    with pytest.raises(TelemetryError, match=r"t\.srt:14: record 3: time goes backwards: date 2022-08-07 13:39:00"):
        read_srt(_write(tmp_path, text))


def test_missing_altitude(tmp_path):
    path = _write(tmp_path, _bracket_file(5, {3: dict(alt="")}))
    with pytest.warns(TelemetryWarning, match=r"line 13: record 3: missing altitude \(written in 4 of the 5 records\)"):
        records = read_srt(path)
    assert [r.index for r in records] == [1, 2, 4, 5]
    path = _write(tmp_path, _bracket_file(5, {5: dict(alt="")}))
    with pytest.raises(TelemetryError, match=r"t\.srt:25: record 5: missing altitude \(written in 4 of the 5 "
                                             r"records\).*allow_truncated=True"):
        read_srt(path)


def test_bad_values(tmp_path):
    path = _write(tmp_path, _bracket_file(3, {3: dict(lat="41.0.1")}))
    with pytest.raises(TelemetryError, match=r"t\.srt:17: record 3: cannot read latitude from '41\.0\.1'"):
        read_srt(path)
    path = _write(tmp_path, _bracket_file(3, {3: dict(lat="95.000000")}))
    with pytest.raises(TelemetryError, match=r"t\.srt:13: record 3: latitude 95 outside \[-90, 90\]"):
        read_srt(path)
    path = _write(tmp_path, _comma_file(["GPS (10.0, 50.0, 12), H 1m", "GPS (10.0), H 1m"]))
    with pytest.raises(TelemetryError, match=r"t\.srt:7: record 2: GPS\(10\.0\): expected at least 2 values"):
        read_srt(path)


def test_not_available_and_no_fix_read_as_none(tmp_path):
    path = _write(tmp_path, _comma_file(["GPS (0.0, 0.0, 0), D n/a, H n/a", "GPS (8.2, 47.4, 9), H 45.60m"]))
    records = read_srt(path)
    assert (records[0].latitude, records[0].longitude, records[0].rel_altitude_m) == (None, None, None)
    assert (records[1].latitude, records[1].longitude, records[1].rel_altitude_m) == (47.4, 8.2, 45.6)


def test_missing_blank_line_and_crlf(tmp_path):
    text = _bracket_file(3).replace("</font>\n\n2\n", "</font>\n2\n").replace("\n", "\r\n")
    records = read_srt(_write(tmp_path, text))
    assert [r.index for r in records] == [1, 2, 3]


def test_empty_and_bad_arguments(tmp_path):
    with pytest.raises(TelemetryError, match=r"blank\.srt:1: empty file"):
        read_srt(_write(tmp_path, "\n  \n\n", "blank.srt"))
    with pytest.raises(FileNotFoundError):
        read_srt(tmp_path / "missing.srt")
    with pytest.raises(ValueError, match="path: expected a file path"):
        read_srt(3)


# --------------------------------------------------------------------------------------------------
# telemetry_at
# --------------------------------------------------------------------------------------------------
T0 = dt.datetime(2023, 5, 1, 12, 0, 0)
A = R(1, 0.0, 1.0, T0, 10.0, 179.0, rel=100.0, abs_=120.0, pitch=-90.0, yaw=170.0, roll=0.0, heading=350.0)
B = R(2, 1.0, 2.0, T0 + dt.timedelta(seconds=2), 11.0, -179.0, rel=110.0, abs_=None, pitch=-80.0, yaw=-170.0,
      roll=2.0, heading=10.0)


def test_telemetry_at_interpolates_linear_and_on_the_circle():
    got = telemetry_at([A, B], 0.25)
    # linear: a + 0.25 (b - a); circle: 170 -> -170 is +20 deg, 350 -> 10 is +20 deg, 179 -> -179 is +2 deg
    want = R(1, 0.25, 0.25, T0 + dt.timedelta(seconds=0.5), 10.25, 179.5, rel=102.5, abs_=None, pitch=-87.5,
             yaw=175.0, roll=0.5, heading=355.0)
    assert_same(got, want)
    later = telemetry_at([A, B], 0.75)
    assert later.gimbal_yaw_deg == pytest.approx(-175.0)  # 170 + 15 = 185 -> -175 (signed, as written)
    assert later.heading_deg == pytest.approx(5.0)  # 350 + 15 = 365 -> 5
    assert later.longitude == pytest.approx(-179.5)


def test_telemetry_at_on_a_record_and_clamping():
    assert_same(telemetry_at([A, B], 0.0), R(1, 0.0, 0.0, T0, 10.0, 179.0, rel=100.0, abs_=120.0, pitch=-90.0,
                                              yaw=170.0, roll=0.0, heading=350.0))
    on_b = R(2, 1.0, 1.0, B.datetime, 11.0, -179.0, rel=110.0, pitch=-80.0, yaw=-170.0, roll=2.0, heading=10.0)
    assert_same(telemetry_at([A, B], 1.0), on_b)
    # last record covers [1, 2); clamped up to one interval (1 s) after its end
    assert_same(telemetry_at([A, B], 2.9), R(2, 2.9, 2.9, B.datetime, 11.0, -179.0, rel=110.0, pitch=-80.0,
                                             yaw=-170.0, roll=2.0, heading=10.0))
    assert telemetry_at([A, B], -0.5).latitude == 10.0
    with pytest.raises(ValueError, match=r"t_s=3\.5: after the end of the telemetry \(last record ends at 2 s"):
        telemetry_at([A, B], 3.5)
    with pytest.raises(ValueError, match=r"t_s=-1\.5: before the start"):
        telemetry_at([A, B], -1.5)
    assert telemetry_at([A], 0.5).latitude == 10.0  # one record: held over its interval


def test_telemetry_at_errors():
    with pytest.raises(ValueError, match="records: expected at least one TelemetryRecord"):
        telemetry_at([], 0.0)
    with pytest.raises(ValueError, match=r"t_s: expected a finite number of seconds, got nan"):
        telemetry_at([A, B], float("nan"))


def test_telemetry_at_real_file(srt_dir):
    records = read_srt(srt_dir / "p4_rtk.SRT")
    got = telemetry_at(records, 0.5)
    # records 1 and 2: GPS (-58.851745, -34.237922) and (-58.851740, -34.237911), H 85.80m / 85.83m,
    # F.PRY yaw 110.1 / 110.3, G.PRY (-24.4, 0.0, 110.4) / (-24.4, 0.0, 110.5)
    assert_same(got, R(1, 0.5, 0.5, None, -34.2379165, -58.8517425, rel=85.815, pitch=-24.4, yaw=110.45, roll=0.0,
                       heading=110.2))


def test_telemetry_at_stays_between_neighbours():
    rng = random.Random(0)
    starts = sorted(rng.sample(range(1, 10_000), 50))
    records = [R(i + 1, s / 100.0, s / 100.0 + 0.001, None, rng.uniform(-80, 80), rng.uniform(-170, 170),
                 rel=rng.uniform(0, 500), pitch=rng.uniform(-90, 0)) for i, s in enumerate(starts)]
    for _ in range(200):
        k = rng.randrange(len(records) - 1)
        left, right = records[k], records[k + 1]
        t = rng.uniform(left.start_s, right.start_s)
        got = telemetry_at(records, t)
        for name in ("latitude", "rel_altitude_m", "gimbal_pitch_deg"):
            lo, hi = sorted((getattr(left, name), getattr(right, name)))
            assert lo - 1e-9 <= getattr(got, name) <= hi + 1e-9
    for r in records:
        assert telemetry_at(records, r.start_s).latitude == r.latitude


# --------------------------------------------------------------------------------------------------
# write_srt
# --------------------------------------------------------------------------------------------------
def test_write_srt_exact_text(tmp_path):
    rec = R(1, 0.0, 0.033, dt.datetime(2023, 5, 1, 12, 0, 0, 123456), 63.4305, 10.3951, rel=50.0, abs_=62.5,
            pitch=-90.0, yaw=12.0, roll=0.0, heading=11.5)
    bare = R(2, 0.033, 0.066)
    path = write_srt([rec, bare], tmp_path / "out.srt")
    assert path == tmp_path / "out.srt"
    assert path.read_text(encoding="utf-8") == (
        "1\n00:00:00,000 --> 00:00:00,033\n<font size=\"28\">FrameCnt: 1, DiffTime: 33ms\n"
        "2023-05-01 12:00:00,123,456\n[latitude: 63.430500] [longitude: 10.395100] [rel_alt: 50.000 abs_alt: 62.500]"
        " [gb_yaw: 12.0 gb_pitch: -90.0 gb_roll: 0.0] [drone_yaw: 11.5] </font>\n"
        "\n2\n00:00:00,033 --> 00:00:00,066\n<font size=\"28\">FrameCnt: 2, DiffTime: 33ms </font>\n")


def test_write_then_read_round_trip(tmp_path):
    rng = random.Random(1)
    records = []
    for i in range(40):
        start = i / 30.0
        records.append(R(i + 1, start, start + 1 / 30.0, dt.datetime(2023, 5, 1, 12) + dt.timedelta(seconds=start),
                         rng.uniform(-89, 89), rng.uniform(-179, 179), rel=rng.uniform(0, 400),
                         abs_=rng.uniform(-50, 900), pitch=rng.uniform(-90, 30), yaw=rng.uniform(-180, 180),
                         roll=rng.uniform(-10, 10), heading=rng.uniform(-180, 180)))
    path = write_srt(records, tmp_path / "flight.srt")
    back = read_srt(path)
    assert len(back) == len(records)
    for got, want in zip(back, records):
        assert got.index == want.index
        assert got.start_s == round(want.start_s, 3) and got.end_s == round(want.end_s, 3)
        assert abs((got.datetime - want.datetime).total_seconds()) <= 1e-6
        assert got.latitude == pytest.approx(want.latitude, abs=5e-7)
        assert got.longitude == pytest.approx(want.longitude, abs=5e-7)
        for name in ("rel_altitude_m", "abs_altitude_m"):
            assert getattr(got, name) == pytest.approx(getattr(want, name), abs=5e-4)
        for name in ("gimbal_pitch_deg", "gimbal_yaw_deg", "gimbal_roll_deg", "heading_deg"):
            assert getattr(got, name) == pytest.approx(getattr(want, name), abs=0.05 + 1e-9)


def test_write_srt_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "out.srt"
    path.write_text("old content", encoding="utf-8")
    write_srt([R(1, 0.0, 1.0, latitude=1.0, longitude=2.0)], path)
    assert read_srt(path)[0].latitude == 1.0
    assert sorted(os.listdir(tmp_path)) == ["out.srt"]

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    before = path.read_text(encoding="utf-8")
    with pytest.raises(OSError, match="disk full"):
        write_srt([R(1, 0.0, 1.0, latitude=5.0, longitude=6.0)], path)
    assert path.read_text(encoding="utf-8") == before  # untouched
    assert sorted(os.listdir(tmp_path)) == ["out.srt"]  # temporary file removed


@pytest.mark.parametrize("records, style, match", [
    ([], "bracket", r"records: expected a non-empty sequence"),
    ([R(1, 0.0, 1.0)], "gps", r"style: expected one of 'bracket', got 'gps'"),
    ([R(1, 0.0, 1.0), R(2, 0.0004, 1.0)], "bracket", r"records\[1\]\.start_s: expected a time after the previous"),
    ([R(2, 0.0, 1.0), R(2, 1.0, 2.0)], "bracket", r"records\[1\]\.index: expected an integer above 2"),
    ([R(1, 1.0, 0.5)], "bracket", r"records\[0\]: expected 0 <= start_s <= end_s"),
    ([R(1, 0.0, 1.0, rel=math.nan)], "bracket", r"records\[0\]\.rel_altitude_m: expected a finite number"),
    ([R(1, 0.0, 1.0, latitude=91.0, longitude=0.0)], "bracket", r"records\[0\]\.latitude: expected a value in"),
    (["not a record"], "bracket", r"records\[0\]: expected a TelemetryRecord, got str"),
])
def test_write_srt_errors(tmp_path, records, style, match):
    with pytest.raises(ValueError, match=match):
        write_srt(records, tmp_path / "x.srt", style=style)
    assert not (tmp_path / "x.srt").exists()
    assert os.listdir(tmp_path) == []
