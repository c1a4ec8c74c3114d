"""read_dji_xmp / xmp_record on JPEGs made in the test: cv2.imencode, then an APP1 XMP segment after the SOI marker."""
import datetime as dt
import struct

import cv2
import numpy as np
import pytest

from maritime_sod.telemetry import TelemetryError, read_dji_xmp, xmp_record

# As DJI writes it (attributes on rdf:Description, signed numbers), e.g. a Phantom 4 RTK / Mavic 2 Enterprise photo.
XMP_ATTRIBUTES = """<?xpacket begin="\ufeff" id="W5M0MpCehiHzreSzNTczkc9d"?>
<x:xmpmeta xmlns:x="adobe:ns:meta/">
 <rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">
  <rdf:Description rdf:about="DJI Meta Data"
    xmlns:tiff="http://ns.adobe.com/tiff/1.0/"
    xmlns:exif="http://ns.adobe.com/exif/1.0/"
    xmlns:xmp="http://ns.adobe.com/xap/1.0/"
    xmlns:xmpMM="http://ns.adobe.com/xap/1.0/mm/"
    xmlns:dc="http://purl.org/dc/elements/1.1/"
    xmlns:crs="http://ns.adobe.com/camera-raw-settings/1.0/"
    xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/"
   xmp:ModifyDate="2023-05-01T12:34:56"
   xmp:CreateDate="2023-05-01T12:34:56"
   tiff:Make="DJI"
   tiff:Model="FC6310R"
   dc:format="image/jpg"
   drone-dji:Version="1.6"
   drone-dji:GpsStatus="RTK"
   drone-dji:AltitudeType="RtkAlt"
   drone-dji:GpsLatitude="63.43049811"
   drone-dji:GpsLongitude="10.39512345"
   drone-dji:AbsoluteAltitude="+125.140"
   drone-dji:RelativeAltitude="+100.20"
   drone-dji:GimbalRollDegree="+0.00"
   drone-dji:GimbalYawDegree="-12.30"
   drone-dji:GimbalPitchDegree="-90.00"
   drone-dji:FlightRollDegree="+1.20"
   drone-dji:FlightYawDegree="-11.90"
   drone-dji:FlightPitchDegree="-2.30"
   drone-dji:RtkFlag="50"
   crs:Version="7.0">
   <xmpMM:DocumentID>xmp.did:0001</xmpMM:DocumentID>
  </rdf:Description>
 </rdf:RDF>
</x:xmpmeta>
<?xpacket end="w"?>"""

# The same kind of data as child elements, with DJI's "GpsLongtitude" spelling.
XMP_ELEMENTS = """<x:xmpmeta xmlns:x="adobe:ns:meta/">
 <rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">
  <rdf:Description rdf:about="" xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/">
   <drone-dji:GpsLatitude>-34.23792200</drone-dji:GpsLatitude>
   <drone-dji:GpsLongtitude>-58.85174500</drone-dji:GpsLongtitude>
   <drone-dji:AbsoluteAltitude>+27.820</drone-dji:AbsoluteAltitude>
   <drone-dji:RelativeAltitude>+85.80</drone-dji:RelativeAltitude>
   <drone-dji:GimbalRollDegree>+0.00</drone-dji:GimbalRollDegree>
   <drone-dji:GimbalYawDegree>+110.40</drone-dji:GimbalYawDegree>
   <drone-dji:GimbalPitchDegree>-24.40</drone-dji:GimbalPitchDegree>
   <drone-dji:FlightYawDegree>+110.10</drone-dji:FlightYawDegree>
  </rdf:Description>
 </rdf:RDF>
</x:xmpmeta>"""


def make_jpeg(xmp=None):
    """A 16x24 JPEG from cv2, with an APP1 XMP segment spliced right after the SOI marker."""
    image = np.zeros((16, 24, 3), np.uint8)
    image[:, :12] = (30, 90, 200)
    ok, encoded = cv2.imencode(".jpg", image)
    assert ok
    data = encoded.tobytes()
    assert data[:2] == b"\xff\xd8"
    if xmp is None:
        return data
    payload = b"http://ns.adobe.com/xap/1.0/\x00" + xmp.encode("utf-8")
    segment = b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload
    return data[:2] + segment + data[2:]


def test_attributes_form():
    jpeg = make_jpeg(XMP_ATTRIBUTES)
    decoded = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert decoded is not None and decoded.shape == (16, 24, 3)  # still a valid JPEG
    fields = read_dji_xmp(jpeg)
    assert fields["RelativeAltitude"] == 100.2
    assert fields["AbsoluteAltitude"] == 125.14
    assert fields["GimbalPitchDegree"] == -90.0
    assert fields["GimbalYawDegree"] == -12.3
    assert fields["FlightYawDegree"] == -11.9
    assert fields["GpsLatitude"] == 63.43049811
    assert fields["GpsStatus"] == "RTK"
    assert "Make" not in fields  # tiff:Make is not a drone-dji field
    record = xmp_record(jpeg)
    assert record.index == 0 and record.start_s == 0.0 and record.end_s == 0.0
    assert record.datetime == dt.datetime(2023, 5, 1, 12, 34, 56)
    assert (record.latitude, record.longitude) == (63.43049811, 10.39512345)
    assert (record.rel_altitude_m, record.abs_altitude_m) == (100.2, 125.14)
    assert (record.gimbal_pitch_deg, record.gimbal_yaw_deg, record.gimbal_roll_deg) == (-90.0, -12.3, 0.0)
    assert record.heading_deg == -11.9


def test_elements_form_and_longtitude_spelling(tmp_path):
    path = tmp_path / "DJI_0001.JPG"
    path.write_bytes(make_jpeg(XMP_ELEMENTS))
    fields = read_dji_xmp(path)
    assert fields == {"GpsLatitude": -34.237922, "GpsLongtitude": -58.851745, "AbsoluteAltitude": 27.82,
                      "RelativeAltitude": 85.8, "GimbalRollDegree": 0.0, "GimbalYawDegree": 110.4,
                      "GimbalPitchDegree": -24.4, "FlightYawDegree": 110.1}
    record = xmp_record(str(path))
    assert (record.latitude, record.longitude) == (-34.237922, -58.851745)
    assert (record.rel_altitude_m, record.gimbal_pitch_deg, record.heading_deg) == (85.8, -24.4, 110.1)
    assert record.datetime is None
    assert xmp_record(bytearray(path.read_bytes())) == record


def test_no_xmp_or_no_dji_fields():
    assert read_dji_xmp(make_jpeg()) == {}
    assert xmp_record(make_jpeg()) is None
    other = ('<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">'
             '<rdf:Description xmlns:tiff="http://ns.adobe.com/tiff/1.0/" tiff:Make="Canon"/></rdf:RDF></x:xmpmeta>')
    assert read_dji_xmp(make_jpeg(other)) == {}
    assert xmp_record(make_jpeg(other)) is None
    # a packet without drone-dji fields before the DJI one: the DJI one is used
    assert read_dji_xmp(make_jpeg(other + XMP_ELEMENTS))["RelativeAltitude"] == 85.8


def test_partial_fields_and_no_fix():
    xmp = XMP_ELEMENTS.replace("-34.23792200", "0.0").replace("-58.85174500", "0.0")
    xmp = xmp.replace("<drone-dji:AbsoluteAltitude>+27.820</drone-dji:AbsoluteAltitude>", "")
    record = xmp_record(make_jpeg(xmp))
    assert (record.latitude, record.longitude, record.abs_altitude_m) == (None, None, None)
    assert record.rel_altitude_m == 85.8


def test_broken_packets():
    truncated = make_jpeg(XMP_ELEMENTS)[:-400]
    cut = truncated[: truncated.index(b"</x:xmpmeta>")]
    with pytest.raises(TelemetryError, match=r"<bytes>: XMP packet at byte \d+ has no closing </x:xmpmeta>"):
        read_dji_xmp(cut)
    malformed = XMP_ELEMENTS.replace("</drone-dji:GpsLatitude>", "</drone-dji:GpsLat>")
    with pytest.raises(TelemetryError, match="<bytes>: the XMP packet is not well-formed XML"):
        read_dji_xmp(make_jpeg(malformed))
    not_number = XMP_ELEMENTS.replace("+85.80", "high")
    assert read_dji_xmp(make_jpeg(not_number))["RelativeAltitude"] == "high"
    with pytest.raises(TelemetryError, match=r"drone-dji:RelativeAltitude: expected a number, got 'high'"):
        xmp_record(make_jpeg(not_number))
    out_of_range = XMP_ELEMENTS.replace("-34.23792200", "-134.2")
    with pytest.raises(TelemetryError, match=r"drone-dji:GpsLatitude: expected a value in \[-90, 90\], got -134\.2"):
        xmp_record(make_jpeg(out_of_range))


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="path_or_bytes: expected a file path or the file's bytes, got int"):
        read_dji_xmp(12)
    with pytest.raises(FileNotFoundError):
        xmp_record(tmp_path / "missing.jpg")
