"""Damaged input files and silent fallbacks: truncated / empty images, HWC tensors given to patchify, meta keys
of the API (altitude, camera), NaN thresholds."""
import cv2
import numpy as np
import pytest
import torch

from maritime_sod.data.image import check_image_file, load_image


def encoded(ext, height=120, width=160, seed=0):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur((rng.random((height, width, 3)) * 255).astype(np.uint8), (0, 0), 2)
    ok, buf = cv2.imencode(ext, img)
    assert ok
    return buf.tobytes()


@pytest.mark.parametrize("ext, fraction, match", [
    (".jpg", 1 / 3, r"truncated JPEG \(no end-of-image marker"),
    (".jpg", 0.9, r"truncated JPEG"),
    (".png", 1 / 3, r"truncated PNG \(no IEND chunk"),
    (".bmp", 1 / 3, r"OpenCV cannot decode it"),
    (".tif", 1 / 3, r"OpenCV cannot decode it"),
])
def test_a_file_cut_short_is_refused_naming_it(tmp_path, ext, fraction, match):
    data = encoded(ext)
    path = tmp_path / f"cut{ext}"
    path.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(ValueError, match=rf"could not read image .*cut\{ext}: {match}"):
        load_image(path)
    with pytest.raises(ValueError):
        load_image(path, dtype=torch.uint8)


def test_the_grey_fill_of_a_lenient_decoder_is_not_accepted(tmp_path):
    """cv2.imread fills a JPEG cut to a third with grey rows and returns it: the issue's silent fallback."""
    data = encoded(".jpg", 480, 640)
    path = tmp_path / "third.jpg"
    path.write_bytes(data[: len(data) // 3])
    lenient = cv2.imread(str(path))
    if lenient is not None:  # OpenCV builds differ; where imread is lenient the bottom rows are one flat grey
        assert lenient.shape == (480, 640, 3)
    with pytest.raises(ValueError, match="truncated JPEG"):
        load_image(path)
    with pytest.raises(ValueError, match="truncated JPEG"):
        check_image_file(path)


def test_empty_files_and_garbage(tmp_path):
    (tmp_path / "empty.jpg").write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty\.jpg: the file is empty \(0 bytes\)"):
        load_image(tmp_path / "empty.jpg")
    (tmp_path / "text.png").write_bytes(b"not an image")
    with pytest.raises(ValueError, match=r"text\.png: OpenCV cannot decode it"):
        load_image(tmp_path / "text.png")
    (tmp_path / "nosos.jpg").write_bytes(b"\xff\xd8\xff\xe0" + b"\x00" * 50 + b"\xff\xd9")
    with pytest.raises(ValueError, match="no start-of-scan marker"):
        load_image(tmp_path / "nosos.jpg")


def test_complete_files_with_trailing_data_still_load(tmp_path):
    """A complete JPEG followed by another one (camera files embed previews so) is fine; so is a PNG."""
    first, second = encoded(".jpg", seed=1), encoded(".jpg", 30, 40, seed=2)
    (tmp_path / "two.jpg").write_bytes(first + second)
    assert load_image(tmp_path / "two.jpg", dtype=torch.uint8).shape == (3, 120, 160)
    (tmp_path / "ok.png").write_bytes(encoded(".png"))
    assert load_image(tmp_path / "ok.png").shape == (3, 120, 160)
    assert check_image_file(tmp_path / "ok.png") == tmp_path / "ok.png"


# ------------------------------------------------------------------------------------------------- patchify
def test_patchify_refuses_an_hwc_tensor():
    from maritime_sod.vae.patches import patchify

    with pytest.raises(ValueError, match=r"expected 1 or 3 channels.*got shape \(128, 192, 3\).*permute\(2, 0, 1\)"):
        patchify(torch.rand(128, 192, 3))
    with pytest.raises(ValueError, match=r"got shape \(2, 4, 64, 64\)"):
        patchify(torch.rand(2, 4, 64, 64))
    assert patchify(torch.rand(1, 64, 64))[0].shape[1] == 1


# ----------------------------------------------------------------------------------------------- meta keys
class SizeRecorder(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.sizes = []

    def forward(self, images):
        self.sizes += [tuple(im.shape[-2:]) for im in images]
        return [{"boxes": torch.zeros(0, 4), "scores": torch.zeros(0), "labels": torch.zeros(0, dtype=torch.int64)}
                for _ in images]


@pytest.mark.parametrize("meta", [
    {"altitude": 20},  # SeaDronesSee Trinity key
    {"height_above_takeoff(meter)": 20.0},  # SeaDronesSee video frames
    {"altitude_m": 20.0},  # CocoDetection's normalised dict
    {"id": 3, "file_name": "a.jpg", "meta": {"altitude": "20"}},  # a whole COCO image entry, value as a string
])
def test_api_honours_every_altitude_key(meta):
    from maritime_sod.models import AltitudeAwareDetector

    det = AltitudeAwareDetector(SizeRecorder(), policy="dss_v2", camera="dji_mavic_4k")
    image = torch.zeros(3, 2160, 3840, dtype=torch.uint8)
    want = det.target_sizes([image], altitudes=[20.0])
    assert det.target_sizes([image], metas=[meta]) == want
    assert want != det.target_sizes([image], metas=[{}])  # no altitude: the frame stays native (36x the pixels)


@pytest.mark.parametrize("meta, match", [
    ({"altitude": -5}, r"metas\[0\]\['altitude'\]: expected a positive altitude in metres, got -5"),
    ({"altitude": "high"}, r"metas\[0\]\['altitude'\]: expected a finite number, got 'high'"),
    ({"altitude_m": float("nan")}, r"metas\[0\]\['altitude_m'\]: expected a finite number"),
    ({"camera": "dji_mavic_5k"}, r"metas\[0\]\['camera'\]: expected a camera preset name, one of \[.*'dji_mavic_4k'"),
    ({"meta": {"camera": 7}}, r"metas\[0\]\['meta'\]\['camera'\]: expected a camera preset name"),
])
def test_api_refuses_bad_meta_values_naming_them(meta, match):
    from maritime_sod.models import AltitudeAwareDetector

    det = AltitudeAwareDetector(SizeRecorder(), policy="dss_v2")
    with pytest.raises(ValueError, match=match):
        det.target_sizes([torch.zeros(3, 64, 64)], metas=[meta])


def test_api_altitude_argument_errors_name_the_argument():
    from maritime_sod.models import AltitudeAwareDetector

    det = AltitudeAwareDetector(SizeRecorder(), policy="dss_v2")
    for bad in (0, -1.0, float("nan"), float("inf"), "40", True):
        with pytest.raises(ValueError, match=r"altitudes\[0\]: expected a positive altitude in metres"):
            det.target_sizes([torch.zeros(3, 64, 64)], altitudes=[bad])


def test_meta_module_is_the_one_place_for_keys():
    from maritime_sod import meta
    from maritime_sod.data import coco

    assert meta.ALTITUDE_KEYS == ("altitude_m", "height_above_takeoff(meter)", "altitude")
    assert coco.ALTITUDE_KEYS == meta.RAW_ALTITUDE_KEYS == ("height_above_takeoff(meter)", "altitude")
    assert coco.GIMBAL_PITCH_KEYS == meta.GIMBAL_PITCH_KEYS
    assert coco.read_altitude({"id": 1, "meta": {"altitude": 20}}) == 20.0
    assert meta.read_meta({"meta": {"gimbal_pitch(degrees)": 45, "altitude": 12}, "source": "mavic"}) == {
        "altitude_m": 12.0, "gimbal_pitch": 45.0, "camera": None, "source": "mavic"}
    assert meta.resolve_altitude(None) is None and meta.resolve_camera({"camera": ""}) is None
    with pytest.raises(ValueError, match=r"image 1: meta\['altitude'\]: expected a finite number"):
        coco.read_altitude({"id": 1, "meta": {"altitude": "nan"}})
