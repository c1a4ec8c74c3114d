"""maritime_sod.data.image: the one image-loading path (dtype / channel conversions, errors naming paths)."""
import cv2
import numpy as np
import pytest
import torch

from maritime_sod.data.image import (
    image_size,
    image_to_uint8_hwc,
    load_image,
    rgb_hwc_to_chw,
    save_image,
    to_float_image,
    to_uint8_image,
)


def _rgb(h=5, w=7, seed=0):
    return np.random.default_rng(seed).integers(0, 256, size=(h, w, 3), dtype=np.uint8)


# ---------------------------------------------------------------------------------------------- to_float_image
def test_uint8_hwc_array_is_divided_by_255_and_made_chw():
    a = _rgb()
    out = to_float_image(a)
    assert out.shape == (3, 5, 7) and out.dtype == torch.float32
    assert torch.equal(out, torch.from_numpy(a).permute(2, 0, 1).float() / 255)


def test_uint16_is_divided_by_65535():
    a = np.array([[0, 65535], [32768, 1]], dtype=np.uint16)
    out = to_float_image(a)
    assert out.shape == (3, 2, 2)
    assert torch.allclose(out[0], torch.tensor([[0.0, 1.0], [32768 / 65535, 1 / 65535]]))
    t = to_float_image(torch.from_numpy(a.astype(np.int32)).to(torch.uint16))
    assert torch.allclose(t, out)


@pytest.mark.parametrize("shape", [(4, 6), (4, 6, 1)])
def test_grayscale_array_becomes_three_equal_channels(shape):
    a = np.arange(24, dtype=np.uint8).reshape(shape)
    out = to_float_image(a)
    assert out.shape == (3, 4, 6)
    assert torch.equal(out[0], out[1]) and torch.equal(out[1], out[2])
    assert out[0, 1, 0] == pytest.approx(6 / 255)


def test_rgba_drops_alpha_without_compositing():
    a = np.zeros((2, 3, 4), dtype=np.uint8)
    a[..., 0] = 200
    a[..., 3] = 0  # fully transparent: still the colour, not black
    out = to_float_image(a)
    assert out.shape == (3, 2, 3)
    assert torch.allclose(out[0], torch.full((2, 3), 200 / 255))


def test_tensors_are_channels_first_and_keep_values():
    t = torch.rand(3, 4, 5)
    assert torch.equal(to_float_image(t), t)
    gray = torch.rand(1, 4, 5)
    assert torch.equal(to_float_image(gray), gray.expand(3, -1, -1))
    assert to_float_image(torch.rand(4, 5)).shape == (3, 4, 5)
    assert to_float_image(torch.rand(4, 4, 5)).shape == (3, 4, 5)  # RGBA tensor
    assert to_float_image(torch.rand(3, 4, 5, dtype=torch.float64)).dtype == torch.float32
    u8 = torch.tensor([[[0, 255]]], dtype=torch.uint8).expand(3, 1, 2)
    assert torch.equal(to_float_image(u8)[:, 0, 1], torch.ones(3))


def test_float_limits_are_inclusive():
    out = to_float_image(np.array([[0.0, 1.0]], dtype=np.float32))
    assert out.min() == 0 and out.max() == 1


@pytest.mark.parametrize("value", [1.5, -0.1])
def test_float_outside_unit_range_names_the_range(value):
    a = np.full((2, 2, 3), 0.5, dtype=np.float32)
    a[0, 0, 0] = value
    with pytest.raises(ValueError, match=r"\[0, 1\], got range"):
        to_float_image(a)
    with pytest.raises(ValueError, match=f"{value:g}"):
        to_float_image(torch.from_numpy(a).permute(2, 0, 1))


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_floats_are_rejected(bad):
    t = torch.rand(3, 2, 2)
    t[1, 1, 1] = bad
    with pytest.raises(ValueError, match="NaN or infinite"):
        to_float_image(t)


@pytest.mark.parametrize("shape", [(5,), (2, 3, 4, 3), (4, 4, 2), (4, 4, 5)])
def test_wrong_rank_or_channel_count_array(shape):
    with pytest.raises(ValueError, match=r"image: expected a numpy array"):
        to_float_image(np.zeros(shape, dtype=np.uint8))


def test_hwc_tensor_is_rejected_with_a_hint():
    with pytest.raises(ValueError, match=r"permute\(2, 0, 1\)"):
        to_float_image(torch.rand(8, 8, 3))
    with pytest.raises(ValueError, match="tensor"):
        to_float_image(torch.rand(1, 3, 8, 8))


@pytest.mark.parametrize("dtype", [np.bool_, np.int32, np.int8])
def test_ambiguous_dtypes_are_rejected(dtype):
    with pytest.raises(ValueError, match="uint8, uint16 or float"):
        to_float_image(np.zeros((2, 2, 3), dtype=dtype))
    with pytest.raises(ValueError, match="uint8, uint16 or float"):
        to_float_image(torch.zeros((3, 2, 2), dtype=torch.from_numpy(np.zeros(1, dtype=dtype)).dtype))


def test_not_an_image():
    with pytest.raises(ValueError, match="torch.Tensor or numpy.ndarray"):
        to_float_image([[0, 1]])


def test_image_to_uint8_round_trips_uint8():
    a = _rgb(seed=3)
    assert np.array_equal(image_to_uint8_hwc(to_float_image(a)), a)
    assert np.array_equal(image_to_uint8_hwc(a), a)
    assert image_to_uint8_hwc(torch.full((1, 2, 2), 0.5)).tolist() == [[[128] * 3] * 2] * 2


# --------------------------------------------------------------------------------------------- files
def test_png_round_trip_is_exact_and_rgb(tmp_path):
    a = _rgb(6, 9, seed=1)
    a[0, 0] = (255, 0, 0)  # pure red must stay red (BGR handled)
    path = save_image(tmp_path / "sub" / "x.png", a)
    assert path.exists()
    loaded = load_image(path)
    assert loaded.shape == (3, 6, 9) and loaded.dtype == torch.float32
    assert loaded[:, 0, 0].tolist() == [1.0, 0.0, 0.0]
    assert np.array_equal(image_to_uint8_hwc(loaded), a)
    assert image_size(path) == (6, 9)


def test_save_float_tensor_then_load(tmp_path):
    t = torch.rand(3, 10, 12, generator=torch.Generator().manual_seed(0))
    loaded = load_image(save_image(tmp_path / "t.png", t))
    assert torch.allclose(loaded, t, atol=0.5 / 255 + 1e-6)


def test_load_16bit_grayscale_and_bgra_files(tmp_path):
    gray16 = (np.arange(12, dtype=np.uint16).reshape(3, 4) * 5000)
    cv2.imwrite(str(tmp_path / "g16.png"), gray16)
    out = load_image(tmp_path / "g16.png")
    assert out.shape == (3, 3, 4)
    assert out[2, 2, 3].item() == pytest.approx(11 * 5000 / 65535)
    bgra = np.zeros((2, 2, 4), dtype=np.uint8)
    bgra[..., 0] = 255  # blue in OpenCV order
    bgra[..., 3] = 128
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    assert load_image(tmp_path / "a.png")[:, 0, 0].tolist() == [0.0, 0.0, 1.0]


def test_load_as_uint8_keeps_the_decoded_pixels(tmp_path):
    a = _rgb(6, 9, seed=2)
    path = save_image(tmp_path / "x.png", a)
    u8 = load_image(path, dtype=torch.uint8)
    assert u8.dtype == torch.uint8 and u8.shape == (3, 6, 9)
    # a view of the decoded channels-last pixels: strides (1, W * 3, 3), no channels-first copy
    assert u8.stride() == (1, 27, 3) and u8.unsqueeze(0).is_contiguous(memory_format=torch.channels_last)
    assert np.array_equal(u8.permute(1, 2, 0).numpy(), a)
    assert torch.equal(u8.contiguous(), torch.from_numpy(a).permute(2, 0, 1).contiguous())
    assert torch.equal(u8.float() / 255, load_image(path))
    gray16 = (np.arange(12, dtype=np.uint16).reshape(3, 4) * 5000)
    cv2.imwrite(str(tmp_path / "g16.png"), gray16)
    g = load_image(tmp_path / "g16.png", dtype=torch.uint8)
    assert g.shape == (3, 3, 4) and int(g[1, 2, 3]) == round(11 * 5000 / 65535 * 255)
    with pytest.raises(ValueError, match=r"dtype: expected torch.float32 or torch.uint8, got torch.float16"):
        load_image(path, dtype=torch.float16)


def test_rgb_hwc_to_chw_shares_memory_and_checks_its_input():
    a = _rgb(4, 5, seed=3)
    t = rgb_hwc_to_chw(a)
    assert t.shape == (3, 4, 5) and t.data_ptr() == a.ctypes.data  # no copy
    assert int(t[2, 3, 1]) == int(a[3, 1, 2])
    flipped = a[..., ::-1]  # a reversed-channel view is copied once, then shared
    assert torch.equal(rgb_hwc_to_chw(flipped), torch.from_numpy(flipped.copy()).permute(2, 0, 1))
    for bad in (a[..., :2], a.astype(np.uint16), a[:, :, 0]):
        with pytest.raises(ValueError, match=r"array: expected a uint8 ndarray\[H, W, 3\], got"):
            rgb_hwc_to_chw(bad)


def test_is_uint8_image():
    from maritime_sod.data.image import is_uint8_image

    assert is_uint8_image(torch.zeros(3, 2, 2, dtype=torch.uint8)) and is_uint8_image(np.zeros((2, 2, 3), np.uint8))
    assert not is_uint8_image(torch.zeros(3, 2, 2)) and not is_uint8_image(np.zeros((2, 2, 3), np.uint16))
    assert not is_uint8_image([[0, 1]]) and not is_uint8_image(None)


def test_to_uint8_image_keeps_a_three_channel_uint8_image_without_a_copy():
    a = _rgb(4, 5, seed=4)
    view = torch.from_numpy(a).permute(2, 0, 1)  # channels-last memory, as load_image returns it
    out = to_uint8_image(view)
    assert out.data_ptr() == view.data_ptr() and out.stride() == (1, 15, 3)
    from_numpy = to_uint8_image(a)  # an HWC array: the same view of its memory
    assert from_numpy.data_ptr() == a.ctypes.data and from_numpy.stride() == (1, 15, 3)
    contiguous = view.contiguous()
    assert to_uint8_image(contiguous).data_ptr() == contiguous.data_ptr()
    rgba = np.concatenate([a, np.zeros((4, 5, 1), np.uint8)], axis=2)
    assert to_uint8_image(rgba).is_contiguous()  # 4 or 1 channels: converted, a new channels-first tensor


def test_to_uint8_image_conversions_and_errors():
    a = _rgb(4, 5, seed=3)
    t = torch.from_numpy(a).permute(2, 0, 1)
    assert torch.equal(to_uint8_image(a), t) and torch.equal(to_uint8_image(t), t)
    assert to_uint8_image(a[:, :, 0]).shape == (3, 4, 5)  # gray -> 3 channels
    rgba = np.concatenate([a, np.full((4, 5, 1), 7, np.uint8)], axis=2)
    assert torch.equal(to_uint8_image(rgba), t)  # alpha dropped
    f = torch.tensor([[[0.0, 0.5, 1.0, 0.2 / 255]]]).expand(3, 1, 4)
    assert to_uint8_image(f)[0, 0].tolist() == [0, 128, 255, 0]
    with pytest.raises(ValueError, match=r"range \[0, 2\]"):
        to_uint8_image(torch.full((3, 2, 2), 2.0).index_fill_(1, torch.tensor([0]), 0.0))
    with pytest.raises(ValueError, match="dtype uint8, uint16 or float"):
        to_uint8_image(torch.zeros(3, 2, 2, dtype=torch.int32))


def test_missing_file_names_the_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.jpg"):
        load_image(tmp_path / "nope.jpg")


def test_unreadable_file_names_the_path(tmp_path):
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"this is not a jpeg")
    with pytest.raises(ValueError, match="broken.jpg"):
        load_image(bad)
    with pytest.raises(ValueError, match="folder"):
        load_image(tmp_path)


def test_save_errors(tmp_path):
    with pytest.raises(ValueError, match="no writer|could not write"):
        save_image(tmp_path / "x.unknownext", _rgb())
    with pytest.raises(ValueError, match="quality"):
        save_image(tmp_path / "x.jpg", _rgb(), quality=0)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        save_image(tmp_path / "x.png", torch.full((3, 2, 2), 2.0))


def test_float_rounding_just_outside_the_range_is_clamped_not_refused():
    import torch

    from maritime_sod.data.image import FLOAT_TOLERANCE, to_float_image

    img = torch.full((3, 4, 4), 0.5)
    img[0, 0, 0] = 1.0 + FLOAT_TOLERANCE / 2
    img[1, 0, 0] = -FLOAT_TOLERANCE / 2
    out = to_float_image(img)
    assert float(out.max()) == 1.0 and float(out.min()) == 0.0
    img[0, 0, 0] = 1.0 + 10 * FLOAT_TOLERANCE
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        to_float_image(img)


def test_validate_false_skips_the_float_range_scan():
    bad = torch.tensor([[[2.0, float("nan")]]])  # outside [0, 1] and NaN: refused when validated
    with pytest.raises(ValueError, match="NaN or infinite"):
        to_float_image(bad)
    out = to_float_image(bad, validate=False)  # converted (3 channels, float32) and passed on as it is
    assert out.shape == (3, 1, 2) and out.dtype == torch.float32
    assert out[0, 0, 0].item() == 2.0 and torch.isnan(out[0, 0, 1])
    with pytest.raises(ValueError, match="image: expected a tensor"):  # shapes and dtypes are always checked
        to_float_image(torch.zeros(2, 2, 2, 2), validate=False)


# ------------------------------------------------------------------------- float check: row sample vs "full"
def _rows_image():
    """Tensor[3, 200, 300] whose value is the row index: a float frame in 0-255 by mistake. The default check
    reads every ceil(200 / 32) = 7th row (0, 7, ..., 196), the last row 199 and every 16th value (rows 0, 16,
    ...) of the columns 0 and 299."""
    return torch.arange(200, dtype=torch.float32)[None, :, None].expand(3, 200, 300).contiguous()


def test_default_check_refuses_a_float_image_in_0_255_with_the_range_it_read():
    from maritime_sod.data.image import SAMPLE_ROWS

    assert -(-200 // SAMPLE_ROWS) == 7  # the stride the docstring of _rows_image assumes
    # rows 0 ... 196 and 199 read: the range is [0, 199], the same message as a full scan gives
    with pytest.raises(ValueError, match=r"^image: expected float values in \[0, 1\], got range \[0, 199\]$"):
        to_float_image(_rows_image())
    with pytest.raises(ValueError, match=r"^image: expected float values in \[0, 1\], got range \[0, 199\]$"):
        to_float_image(_rows_image(), validate="full")


@pytest.mark.parametrize("row, col", [(14, 150), (199, 150), (16, 0), (32, 299), (0, 77)])
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_default_check_finds_non_finite_values_in_the_rows_and_border_it_reads(row, col, bad):
    # (14, 150): a sampled row; (199, 150): the last row, not on the stride; (16, 0) / (32, 299): unsampled rows,
    # but the first / last column on its 16-row step; (0, 77): the first row
    img = torch.full((3, 200, 300), 0.5)
    img[1, row, col] = bad
    with pytest.raises(ValueError, match=r"^image: expected finite float values in \[0, 1\], got NaN or infinite"):
        to_float_image(img)


def test_full_check_finds_the_single_bad_pixel_the_sample_does_not_read():
    img = torch.full((3, 200, 300), 0.5)
    img[2, 5, 100] = 2.0  # row 5: between the sampled rows 0 and 7, not on the border
    out = to_float_image(img)  # the default check does not read it: passed on as it is (not clamped)
    assert out[2, 5, 100].item() == 2.0 and out.data_ptr() == img.data_ptr()
    with pytest.raises(ValueError, match=r"^image: expected float values in \[0, 1\], got range \[0.5, 2\]$"):
        to_float_image(img, validate="full")
    img[2, 5, 100] = float("nan")
    assert torch.isnan(to_float_image(img)[2, 5, 100])
    with pytest.raises(ValueError, match="NaN or infinite"):
        to_float_image(img, validate="full")
    assert torch.isnan(to_float_image(img, validate=False)[2, 5, 100])  # False: no check at all
    img[2, 5, 100] = 0.5
    img[0, 8, 0] = float("nan")  # the first column, between its reads at rows 0 and 16: not read by default
    assert torch.isnan(to_float_image(img)[0, 8, 0])
    img[2, 7, 100] = float("nan")  # row 7 is read by the default check
    with pytest.raises(ValueError, match="NaN or infinite"):
        to_float_image(img)


def test_small_images_are_read_whole_and_uint8_is_never_scanned():
    img = torch.full((3, 32, 5), 0.5)  # 32 rows: every row is read by the default check
    img[0, 17, 2] = 1.5
    with pytest.raises(ValueError, match=r"got range \[0.5, 1.5\]"):
        to_float_image(img)
    u8 = torch.full((3, 200, 300), 255, dtype=torch.uint8)
    for mode in (True, "full", False):
        assert torch.equal(to_float_image(u8, validate=mode), torch.ones(3, 200, 300))


@pytest.mark.parametrize("value", ["yes", "sample", 1, None])
def test_validate_mode_errors(value):
    with pytest.raises(ValueError, match=r"^validate: expected True, False or 'full', got "):
        to_float_image(torch.rand(3, 4, 4), validate=value)


def test_uint8_conversion_and_float_files_check_every_value(tmp_path):
    img = torch.full((3, 200, 300), 0.5)
    img[0, 5, 100] = 2.0  # not read by the default row sample
    with pytest.raises(ValueError, match=r"got range \[0.5, 2\]"):  # saving / drawing: the full check
        to_uint8_image(img)
    path = tmp_path / "float.tiff"
    if not cv2.imwrite(str(path), img.permute(1, 2, 0).numpy()):  # a 32-bit float TIFF
        pytest.skip("this OpenCV build writes no float TIFF")
    with pytest.raises(ValueError, match=r"could not read image .*float\.tiff: image: expected float values"):
        load_image(path)
