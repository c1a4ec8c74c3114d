"""The project's one image-loading path: read, convert, save.

Conventions
-----------
* **Tensors are channels-first** (``[C, H, W]`` or ``[H, W]``), **numpy arrays are channels-last**
  (``[H, W, C]`` or ``[H, W]``), as torchvision and OpenCV give them.
* Channel order is RGB. :func:`load_image` converts OpenCV's BGR/BGRA itself; arrays passed to
  :func:`to_float_image` are taken to be RGB already.
* Conversion to a float image (``Tensor[3, H, W]`` float32 in [0, 1]):

  ==================  =====================================================
  input               result
  ==================  =====================================================
  1 channel / 2-D     grayscale, repeated to 3 channels
  3 channels          kept
  4 channels          alpha dropped (not composited)
  uint8               divided by 255
  uint16              divided by 65535
  float16/32/64       checked: finite and in [0, 1], else ``ValueError`` (a row sample, or every value)
  bool, other ints    ``ValueError`` (ambiguous scale)
  other rank          ``ValueError``
  ==================  =====================================================

EXIF orientation is not applied (``cv2.IMREAD_UNCHANGED``): pixels come as stored, which is what
annotation tools that record ``width``/``height`` in COCO files see.

Damaged files
-------------
A file is read whole and decoded with `cv2.imdecode`, which refuses what it cannot decode completely. Before
that, two checks catch files cut short that a lenient decoder would fill with grey: a JPEG must have an
end-of-image marker (FF D9) after its last start-of-scan marker (FF DA), so trailing data after a complete image
(e.g. a second, embedded image) is fine but a file cut anywhere in its image data is not; a PNG must contain
its IEND chunk. A 0-byte file is refused too. Every such error is a `ValueError` naming the file.

Writing (`save_image`) goes through `maritime_sod.outputs`: encoded in memory, the encoder's success
checked, written to a temporary file and renamed when complete.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Tuple, Union

import cv2
import numpy as np
import torch
from torch import Tensor

__all__ = ["load_image", "rgb_hwc_to_chw", "to_float_image", "to_uint8_image", "is_uint8_image", "FLOAT_TOLERANCE",
           "SAMPLE_ROWS", "COLUMN_STRIDE", "check_validate", "image_to_uint8_hwc", "save_image", "image_size",
           "check_image_file", "IMAGE_EXTENSIONS"]

PathLike = Union[str, os.PathLike]
ImageLike = Union[Tensor, np.ndarray]

#: File extensions treated as images when a folder is scanned (lower case, with the dot).
IMAGE_EXTENSIONS: Tuple[str, ...] = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")

_INT_SCALE = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}
_TORCH_INT_SCALE = {torch.uint8: 255.0, torch.uint16: 65535.0}
#: Float images may exceed [0, 1] by this much (rounding of a resize) and are then clamped; beyond it, refused.
FLOAT_TOLERANCE = 1e-4
#: The default float check (`to_float_image(validate=True)`) reads every `ceil(H / SAMPLE_ROWS)`-th row, from the
#: first, plus the last row and every `COLUMN_STRIDE`-th value of the first and last columns: all of an image of at
#: most `SAMPLE_ROWS` rows, about 1.5 % of a 2160-row frame (under 1 ms on a CPU core when the frame is not in
#: cache: `python -m benchmarks.bench_overhead`, `SlicedDetector` against `validate=False`).
SAMPLE_ROWS = 32
#: Row step of the default check's reads of the first and last columns (a NaN border is found; one bad border
#: pixel between two of them is not, as for the pixels between the sampled rows).
COLUMN_STRIDE = 16


def check_validate(value: object, name: str = "validate") -> Union[bool, str]:
    """The float-image check mode `value` (True: the row sample, "full": every value, False: none) as True,
    False or "full" (numpy bools accepted).

    Raises:
        ValueError: any other value (the message names `name`).
    """
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, str) and value == "full":
        return "full"
    raise ValueError(f"{name}: expected True, False or 'full', got {value!r}")


def _check_complete(p: Path, data: bytes) -> None:
    """Refuse empty and truncated files (the rule of the module docstring, "Damaged files")."""
    if not data:
        raise ValueError(f"could not read image {p}: the file is empty (0 bytes)")
    if data[:3] == b"\xff\xd8\xff":  # JPEG: the last scan (SOS, FF DA) must be followed by an EOI marker (FF D9)
        sos = data.rfind(b"\xff\xda")
        if sos < 0:
            raise ValueError(f"could not read image {p}: truncated or corrupt JPEG (no image data: no start-of-scan "
                             "marker)")
        if data.find(b"\xff\xd9", sos + 2) < 0:
            raise ValueError(f"could not read image {p}: truncated JPEG (no end-of-image marker after the image "
                             f"data; {len(data)} bytes, the file was probably cut short)")
    elif data[:8] == b"\x89PNG\r\n\x1a\n" and data.rfind(b"IEND") < 0:
        raise ValueError(f"could not read image {p}: truncated PNG (no IEND chunk; {len(data)} bytes, the file was "
                         "probably cut short)")


def check_image_file(path: PathLike) -> Path:
    """Check, without decoding, that `path` exists and is not an empty or truncated JPEG / PNG (the rule of
    "Damaged files" in the module docstring); returns the path. Errors as `load_image`."""
    return _read_checked_bytes(path)[0]


def _read_checked_bytes(path: PathLike) -> "tuple[Path, bytes]":
    """(path, the file's bytes) after the existence and completeness checks, errors naming the path."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"image file not found: {p}")
    if p.is_dir():
        raise ValueError(f"path: expected an image file, got the folder {p}")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ValueError(f"could not read image {p}: {exc.strerror or exc}") from None
    _check_complete(p, data)
    return p, data


def _read_raw(path: PathLike) -> np.ndarray:
    """The file's decoded pixels (`cv2.imdecode(..., IMREAD_UNCHANGED)`), with errors naming the path."""
    p, data = _read_checked_bytes(path)
    log = getattr(getattr(cv2, "utils", None), "logging", None)
    previous = log.getLogLevel() if log is not None else None
    if log is not None:  # the decoders' own log lines would only repeat the error below
        log.setLogLevel(log.LOG_LEVEL_SILENT)
    try:
        array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        array = None
    finally:
        if log is not None:
            log.setLogLevel(previous)
    if array is None or array.size == 0:
        raise ValueError(f"could not read image {p}: OpenCV cannot decode it (corrupt, truncated or unsupported "
                         "format)")
    return array


def rgb_hwc_to_chw(array: np.ndarray) -> Tensor:
    """``ndarray[H, W, 3]`` uint8 RGB -> ``Tensor[3, H, W]`` uint8 sharing its memory (channels-last strides;
    copied only when the array itself is not C-contiguous, e.g. a reversed-channel view)."""
    if array.dtype != np.uint8 or array.ndim != 3 or array.shape[2] != 3:
        raise ValueError(f"array: expected a uint8 ndarray[H, W, 3], got {_describe(array)}")
    return torch.from_numpy(np.ascontiguousarray(array)).permute(2, 0, 1)


def load_image(path: PathLike, dtype: torch.dtype = torch.float32) -> Tensor:
    """Read an image file as ``Tensor[3, H, W]`` RGB: float32 in [0, 1] (default), or uint8.

    Handles 8- and 16-bit files, grayscale, BGR and BGRA (alpha dropped), see the module docstring.

    Args:
        path: the image file.
        dtype: ``torch.float32`` (:func:`to_float_image`) or ``torch.uint8`` (the decoded 8-bit pixels as they
            are; 16-bit files are rounded to 8 bits, :func:`to_uint8_image`). uint8 is a quarter of the memory
            and lets :class:`maritime_sod.models.AltitudeAwareDetector` downscale before converting to float.
            A colour 8-bit file comes back as a channels-first view of the decoded channels-last pixels (no
            copy; ``image.unsqueeze(0)`` is ``torch.channels_last``), on which torch's uint8 resize kernels
            (:func:`maritime_sod.tiling.scaling.resize_image`) run about 1.5x faster (`python -m
            benchmarks.bench_overhead`'s conversions); call ``.contiguous()`` for channels-first memory. The
            values are the same either way.

    Raises:
        FileNotFoundError: the file does not exist (the path is in the message).
        ValueError: the file is empty, truncated or cannot be decoded (the path is in the message; see "Damaged
            files" in the module docstring), or `dtype` is not one of the two.
    """
    if dtype not in (torch.float32, torch.uint8):
        raise ValueError(f"dtype: expected torch.float32 or torch.uint8, got {dtype!r}")
    array = _read_raw(path)
    if array.ndim == 3 and array.shape[2] == 3:
        array = cv2.cvtColor(array, cv2.COLOR_BGR2RGB)
    elif array.ndim == 3 and array.shape[2] == 4:
        array = cv2.cvtColor(array, cv2.COLOR_BGRA2RGBA)
    if dtype == torch.uint8 and array.dtype == np.uint8 and array.ndim == 3 and array.shape[2] == 3:
        return rgb_hwc_to_chw(array)
    try:
        # a float file (e.g. 32-bit TIFF) is checked value by value: decoding costs far more than the scan
        return to_float_image(array, validate="full") if dtype == torch.float32 else to_uint8_image(array)
    except ValueError as exc:
        raise ValueError(f"could not read image {Path(path)}: {exc}") from None


def image_size(path: PathLike) -> Tuple[int, int]:
    """``(height, width)`` of an image file (decodes it; errors as :func:`load_image`)."""
    array = _read_raw(path)
    return int(array.shape[0]), int(array.shape[1])


def _describe(image: ImageLike) -> str:
    return f"{type(image).__name__} of shape {tuple(image.shape)} and dtype {image.dtype}"


def to_float_image(image: ImageLike, validate: Union[bool, str] = True) -> Tensor:
    """Convert an image to ``Tensor[3, H, W]`` float32 in [0, 1] (same device as a tensor input).

    Args:
        image: ``Tensor[C, H, W]`` / ``Tensor[H, W]`` (channels first) or ``ndarray[H, W, C]`` /
            ``ndarray[H, W]`` (channels last), RGB, with C in (1, 3, 4); dtype uint8, uint16 or float.
        validate: how float values are checked (finite, in [0, 1]; within `FLOAT_TOLERANCE` outside is clamped);
            integer images need no check, whatever the mode:

            * True (default): a deterministic sample, every `ceil(H / SAMPLE_ROWS)`-th row from the first, the
              last row, and every `COLUMN_STRIDE`-th value of the first and last columns, of every channel: the
              whole image up to `SAMPLE_ROWS` rows, about 1.5 % of the pixels of a 3840 x 2160 frame (under 1 ms
              on one CPU core; on a GPU one device-to-host read of the sample's range). It catches what the
              check exists for: a float image in 0-255 instead of 0-1, NaN / inf areas, a border of NaN. Values
              it does not read are passed on as they are (as with False): a single bad pixel between the sampled
              rows (or values of the border columns) is not seen, and is not clamped.
            * "full": every value is read (`torch.aminmax`, memory-bound: about 7 ms for a 3840 x 2160 float
              frame on one quiet core of this project's CPU), so a single bad pixel is found; for data of
              unknown origin (`load_image` uses it for float files, `to_uint8_image` for float images).
            * False: no check, for float images known to be in range (decoded by `load_image`, produced by this
              package, or checked by the caller): converted to float32 and passed on unchecked and unclamped.

            Rank, channels and dtype are always checked (free).

    Raises:
        ValueError: wrong rank or channel count, bool/other integer dtype, a `validate` other than True, False
            or "full", or (checked) float values that are not finite or outside [0, 1] (the range found in the
            values read is in the message). Values at most :data:`FLOAT_TOLERANCE` outside [0, 1] (float rounding
            of a resize) are clamped instead.
    """
    validate = check_validate(validate)
    tensor = _as_chw_tensor(image)
    if not tensor.dtype.is_floating_point and not tensor.is_contiguous():
        tensor = tensor.contiguous()  # e.g. HWC numpy: reorder the small integer pixels, not their float copy

    if tensor.dtype.is_floating_point:
        out = tensor.to(torch.float32)
        if validate and out.numel():
            lo, hi = _value_range(out, full=validate == "full")
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError("image: expected finite float values in [0, 1], got NaN or infinite values")
            if not (lo >= -FLOAT_TOLERANCE and hi <= 1.0 + FLOAT_TOLERANCE):
                raise ValueError(f"image: expected float values in [0, 1], got range [{lo:g}, {hi:g}]")
            if lo < 0.0 or hi > 1.0:  # rounding of a resampling step: clamp, do not refuse
                out = out.clamp(0.0, 1.0)
    elif tensor.dtype == torch.uint8:
        out = tensor.to(torch.float32).div_(255.0)  # no int32 detour: one allocation
    else:
        scale = _TORCH_INT_SCALE[tensor.dtype]
        # uint16 tensors support few ops: go through int32 first.
        out = tensor.to(torch.int32).to(torch.float32).div_(scale)

    return _three_channels(out)


def _value_range(image: Tensor, full: bool) -> Tuple[float, float]:
    """(min, max) of Tensor[C, H, W] (`full`) or of its sample (`to_float_image`, `validate=True`); NaN if any
    value read is NaN (`amin` / `amax` / `aminmax` propagate it), +-inf if one is infinite. One host read."""
    h, w = int(image.shape[-2]), int(image.shape[-1])
    if full:
        parts = [image]
    else:
        stride = -(-h // SAMPLE_ROWS)  # ceil: at most SAMPLE_ROWS rows from row 0, every row when h <= SAMPLE_ROWS
        # the rows and every COLUMN_STRIDE-th value of the first and last columns (copied first; a column reads one
        # value per cache line and per page, which costs more than the rows on a frame that is not in cache)
        parts = [image[:, ::stride], image[:, ::COLUMN_STRIDE, ::max(w - 1, 1)].contiguous()]
        if (h - 1) % stride:
            parts.append(image[:, -1:])
    # one pass over a contiguous part; amin and amax read a strided view (the sampled rows) where it lies, where
    # `torch.aminmax` would copy it first
    ranges = torch.stack([v for p in parts for v in (torch.aminmax(p) if p.is_contiguous() else (p.amin(), p.amax()))
                          ]).tolist()  # (lo, hi) per part
    los, his = ranges[0::2], ranges[1::2]
    if any(math.isnan(v) for v in ranges):
        return math.nan, math.nan
    return min(los), max(his)


def _three_channels(image: Tensor) -> Tensor:
    """Tensor[C, H, W] with C in (1, 3, 4) -> contiguous Tensor[3, H, W] (gray repeated, alpha dropped)."""
    channels = image.shape[0]
    if channels == 1:
        image = image.expand(3, -1, -1)
    elif channels == 4:
        image = image[:3]
    return image.contiguous()


def _as_chw_tensor(image: ImageLike) -> Tensor:
    """Check rank, channels and dtype as :func:`to_float_image` does; numpy HWC -> a CHW tensor view."""
    if isinstance(image, np.ndarray):
        if image.ndim == 2:
            image = image[:, :, None]
        if image.ndim != 3 or image.shape[2] not in (1, 3, 4):
            raise ValueError(
                "image: expected a numpy array [H, W], or [H, W, C] with C in (1, 3, 4) (numpy arrays are "
                f"channels-last), got {_describe(image)}"
            )
        if image.dtype not in _INT_SCALE and image.dtype.kind != "f":
            raise ValueError(f"image: expected dtype uint8, uint16 or float, got {_describe(image)}")
        return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)
    if isinstance(image, Tensor):
        if image.ndim == 2:
            image = image[None]
        if image.ndim != 3 or image.shape[0] not in (1, 3, 4):
            raise ValueError(
                "image: expected a tensor [H, W], or [C, H, W] with C in (1, 3, 4) (tensors are channels-first; "
                f"use .permute(2, 0, 1) for [H, W, C]), got {_describe(image)}"
            )
        if image.dtype == torch.bool or (not image.dtype.is_floating_point and image.dtype not in _TORCH_INT_SCALE):
            raise ValueError(f"image: expected dtype uint8, uint16 or float, got {_describe(image)}")
        return image
    raise ValueError(f"image: expected a torch.Tensor or numpy.ndarray, got {type(image).__name__}")


def is_uint8_image(image: Any) -> bool:
    """Whether `image` is a uint8 tensor or numpy array (the 8-bit pixels a decoder gives; any shape)."""
    return (isinstance(image, Tensor) and image.dtype == torch.uint8) or (
        isinstance(image, np.ndarray) and image.dtype == np.uint8)


def to_uint8_image(image: ImageLike) -> Tensor:
    """Convert an image to ``Tensor[3, H, W]`` uint8 RGB (same device as a tensor input).

    uint8 input is kept as it is (channels as in :func:`to_float_image`); a 3-channel uint8 input is returned
    itself, not copied, so the channels-last view :func:`load_image` returns keeps its memory layout (on which
    :func:`maritime_sod.tiling.scaling.resize_image` runs torch's faster uint8 kernel: `python -m
    benchmarks.bench_overhead`'s conversions); uint16 and float images (checked as :func:`to_float_image` does
    with `validate="full"`: every value, as the conversion reads every value anyway) become ``round(x * 255)`` of
    their float version.

    Raises:
        ValueError: as :func:`to_float_image`.
    """
    tensor = _as_chw_tensor(image)
    if tensor.dtype == torch.uint8:
        return tensor if tensor.shape[0] == 3 else _three_channels(tensor)
    return to_float_image(tensor, validate="full").mul(255.0).round_().clamp_(0, 255).to(torch.uint8)


def image_to_uint8_hwc(image: ImageLike) -> np.ndarray:
    """Convert an image (anything :func:`to_float_image` takes) to ``ndarray[H, W, 3]`` uint8 RGB.

    A uint8 ``[H, W, 3]`` array is returned unchanged (contiguous); otherwise values are
    ``round(x * 255)`` of the float image.
    """
    if isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3:
        return np.ascontiguousarray(image)
    return to_uint8_image(image).permute(1, 2, 0).cpu().numpy().copy()


def save_image(path: PathLike, image: ImageLike, quality: int = 95) -> Path:
    """Write an image file; the format follows the extension (``.jpg``, ``.png``, ...).

    Args:
        path: destination; parent folders are created.
        image: float ``Tensor[3, H, W]`` in [0, 1], uint8 ``ndarray[H, W, 3]`` RGB, or anything
            :func:`to_float_image` takes (stored as 8-bit RGB).
        quality: JPEG quality 1..100 (ignored for other formats).

    Returns:
        The path written.

    Raises:
        ValueError: bad image (see :func:`to_float_image`), bad quality, or OpenCV cannot write that
            format (the path is in the message).
        OSError: the file could not be written (disk full, permissions); nothing is left under `path`.
    """
    if not isinstance(quality, int) or not 1 <= quality <= 100:
        raise ValueError(f"quality: expected an int in [1, 100], got {quality!r}")
    from ..outputs import write_image

    p = Path(path)
    rgb = image_to_uint8_hwc(image)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if p.suffix.lower() in (".jpg", ".jpeg") else []
    write_image(p, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)  # checked encode, atomic write
    return p
