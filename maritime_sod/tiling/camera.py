"""Camera geometry for nadir UAV images: GSD, ground footprint, pixel print and Eq. 3.3 of the thesis.

Pinhole model, camera looking straight down (gimbal pitch 90°), flat sea. With ``h`` the altitude (m), ``fov`` the
field of view along the image width (degrees) and ``W`` the image width (px):

- ground footprint width ``= 2 h tan(fov / 2)`` (m);
- GSD (Eq. 2.1) ``= sensor_width * h / (focal_length * W) = footprint_width / W`` (m/px), since
  ``sensor_width = 2 focal_length tan(fov / 2)``;
- pixel print of an object of area ``A`` (m²) ``= A / GSD²`` (px²);
- highest altitude at which that object still covers ``rec`` px² at width ``W``:
  ``h = W sqrt(A / rec) / (2 tan(fov / 2))``;
- minimum image width (Eq. 3.3) ``p = 2 h tan(fov / 2) sqrt(rec / A)``.

Conventions:

- ``hfov_deg`` is the field of view **along the image width** (horizontal in the image), whatever way the camera is
  held. A portrait image of a landscape camera (the Trinity's 3632x5456 frames) therefore has as its ``hfov_deg``
  the camera's *vertical* FOV; :meth:`Camera.with_size` and :func:`camera_for_image` do that rotation.
- Square pixels: the vertical FOV follows from the aspect ratio, ``tan(vfov/2) = tan(hfov/2) * height / width``.
- The geometry functions take Python numbers or tensors for the altitude (``Tensor[N]`` in, ``Tensor[N]`` out, on
  the input's device); checks on a tensor cost one host synchronisation (they are not meant for hot loops).

Presets (:data:`CAMERAS`):

- ``dji_mavic_4k``: 3840x2160, 65° (thesis Table 3.1).
- ``trinity_20mp``: 5456x3632, 73° (thesis Table 3.1; Quantum Systems Trinity F90+ RGB camera).
- ``trinity_multispectral``: 1230x930, 50° (thesis Table 3.1; note that the table's 50° column is reproduced by
  Eq. 3.3 with a FOV of about 40.47°, not 50°: we keep the stated 50°).
- ``dji_m210_1080p``: 1920x1080, 57.12°, and ``dji_m210_4k``: 3840x2160, 57.12°. The thesis gives no FOV for the
  DJI Matrice 210 frames of SeaDronesSee. We assume the Zenmuse XT2's visual camera (8 mm lens on a 1/1.7" sensor,
  data-sheet FOV 57.12° x 42.44°): a common M210 payload for search and rescue that records video in both
  3840x2160 and 1920x1080, the two M210 frame sizes found in SeaDronesSee. This is an assumption, not a value read
  from the dataset; register your own camera if you know better.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Dict, Optional, Tuple, Union

import torch
from torch import Tensor

from ..registry import Registry
from ..validation import check_fov_deg, check_positive, check_positive_int

__all__ = [
    "Camera",
    "CAMERAS",
    "get_camera",
    "register_camera",
    "camera_for_image",
    "gsd",
    "ground_footprint",
    "pixel_print",
    "max_altitude",
    "min_resolution",
    "DEFAULT_OBJECT_AREA_M2",
    "DEFAULT_REC_PX2",
]

Number = Union[float, int, Tensor]

#: Area of the default target, a person in the water (0.3 m x 1.6 m), in m².
DEFAULT_OBJECT_AREA_M2 = 0.48
#: Default recognition criterion: minimum pixel print of the target, in px².
DEFAULT_REC_PX2 = 80.0

# Relative slack added before the floor of Eq. 3.3, so that a value that is mathematically an integer but computed
# a few ulps below it (e.g. 639.9999999999999) is not floored to the integer below. 1e-9 is ~5e-6 px at 5000 px:
# far below any real difference, far above float64 rounding.
_FLOOR_EPS = 1e-9
# Largest difference (degrees) tolerated between the given hfov_deg and the one implied by sensor width and focal
# length when all three are given (data sheets round their FOVs).
_FOV_TOLERANCE_DEG = 0.5
# Relative tolerance on width and height used by camera_for_image (SeaDronesSee's multispectral frames vary from
# 1229x932 to 1232x934).
_SIZE_TOLERANCE = 0.05


# ---------------------------------------------------------------------------------------------------------------
# Input checks
# ---------------------------------------------------------------------------------------------------------------


def _tan_half(fov_deg: float) -> float:
    return math.tan(math.radians(fov_deg) / 2.0)


# ---------------------------------------------------------------------------------------------------------------
# Module functions (FOV-based)
# ---------------------------------------------------------------------------------------------------------------


def ground_footprint(altitude_m: Number, fov_deg: float) -> Number:
    """Ground distance (m) covered along the axis of ``fov_deg`` at nadir: ``2 h tan(fov / 2)``.

    Args:
        altitude_m (float or Tensor[N]): altitude above the sea surface in metres, > 0.
        fov_deg (float): field of view along that axis in degrees, in (0, 180).

    Returns:
        float or Tensor[N]: footprint length in metres (same type and device as ``altitude_m``).
    """
    check_positive("altitude_m", altitude_m)
    fov_deg = check_fov_deg("fov_deg", fov_deg)
    return altitude_m * (2.0 * _tan_half(fov_deg))


def gsd(altitude_m: Number, fov_deg: float, image_width: Union[int, float]) -> Number:
    """Ground sampling distance (m/px) at nadir, Eq. 2.1 written with the FOV: footprint width / image width.

    Eq. 2.1, ``sensor_width * h / (focal_length * W)``, is the same value since
    ``sensor_width = 2 focal_length tan(hfov / 2)``.

    Args:
        altitude_m (float or Tensor[N]): altitude in metres, > 0.
        fov_deg (float): field of view along the image width in degrees, in (0, 180).
        image_width (int or float): image width in pixels, > 0.

    Returns:
        float or Tensor[N]: metres per pixel.
    """
    check_positive("image_width", image_width)
    return ground_footprint(altitude_m, fov_deg) / image_width


def pixel_print(
    altitude_m: Number,
    fov_deg: float,
    image_width: Union[int, float],
    object_area_m2: float = DEFAULT_OBJECT_AREA_M2,
) -> Number:
    """Area in px² that an object of ``object_area_m2`` covers at nadir: ``area / GSD²``.

    Args:
        altitude_m (float or Tensor[N]): altitude in metres, > 0.
        fov_deg (float): field of view along the image width in degrees.
        image_width (int or float): image width in pixels.
        object_area_m2 (float): object area in m², > 0.

    Returns:
        float or Tensor[N]: pixel print in px².
    """
    check_positive("object_area_m2", object_area_m2)
    g = gsd(altitude_m, fov_deg, image_width)
    return object_area_m2 / (g * g)


def max_altitude(
    fov_deg: float,
    image_width: Union[int, float],
    object_area_m2: float = DEFAULT_OBJECT_AREA_M2,
    rec_px2: float = DEFAULT_REC_PX2,
) -> float:
    """Highest altitude (m) at which an object of ``object_area_m2`` still covers ``rec_px2`` px² at that width.

    The inverse of :func:`pixel_print` (and of Eq. 3.3): ``h = W sqrt(area / rec) / (2 tan(fov / 2))``.

    Args:
        fov_deg (float): field of view along the image width in degrees.
        image_width (int or float): image width in pixels, > 0.
        object_area_m2 (float): object area in m², > 0.
        rec_px2 (float): required pixel print in px², > 0.

    Returns:
        float: altitude in metres.
    """
    fov_deg = check_fov_deg("fov_deg", fov_deg)
    check_positive("image_width", image_width)
    check_positive("object_area_m2", object_area_m2)
    check_positive("rec_px2", rec_px2)
    return image_width * math.sqrt(object_area_m2 / rec_px2) / (2.0 * _tan_half(fov_deg))


def _min_width(altitude_m: Number, fov_deg: float, object_area_m2: float, rec_px2: float) -> Number:
    """Eq. 3.3 without the floor (checked inputs): ``2 h tan(fov / 2) sqrt(rec / obj)``."""
    check_positive("object_area_m2", object_area_m2)
    check_positive("rec_px2", rec_px2)
    return ground_footprint(altitude_m, fov_deg) * math.sqrt(rec_px2 / object_area_m2)


def min_resolution(
    altitude_m: Number,
    fov_deg: float,
    object_area_m2: float = DEFAULT_OBJECT_AREA_M2,
    rec_px2: float = DEFAULT_REC_PX2,
) -> Union[int, Tensor]:
    """Minimum image width (px) for an object to cover ``rec_px2`` px²: the floor of Eq. 3.3.

    ``p = floor(2 h tan(fov / 2) sqrt(rec / obj))``, with a relative slack of 1e-9 added before the floor so that a
    mathematically integral value computed a few ulps low is not floored one below. This reproduces the 73° and 65°
    columns of the thesis's Table 3.1 exactly (e.g. 250 m: 4776 and 4112); its "50°" column is reproduced by a FOV
    of about 40.47° (any value in [40.466°, 40.478°]), not by 50°.

    Args:
        altitude_m (float or Tensor[N]): altitude in metres, > 0.
        fov_deg (float): horizontal field of view in degrees, in (0, 180).
        object_area_m2 (float): target area in m² (default 0.48, a 0.3 m x 1.6 m person).
        rec_px2 (float): recognition criterion in px² (default 80).

    Returns:
        int, or LongTensor[N] when ``altitude_m`` is a tensor (computed in the tensor's dtype: pass float64 for
        exact agreement with the scalar result).
    """
    p = _min_width(altitude_m, fov_deg, object_area_m2, rec_px2)
    if isinstance(p, Tensor):
        return torch.floor(p * (1.0 + _FLOOR_EPS)).long()
    return int(math.floor(p * (1.0 + _FLOOR_EPS)))


# ---------------------------------------------------------------------------------------------------------------
# Camera
# ---------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Camera:
    """A camera producing images of ``width`` x ``height`` px with ``hfov_deg`` along the image width.

    ``sensor_width_mm`` and ``focal_length_mm`` are optional: given one, the other is derived through
    ``sensor_width = 2 focal_length tan(hfov / 2)``. Given both, they must agree with ``hfov_deg`` to within 0.5°
    (data sheets round their FOVs), else ValueError; use :meth:`from_lens` to derive the FOV from them instead.

    Attributes:
        name (str): registry name; also the key of the DSS bin tables (:mod:`maritime_sod.tiling.scaling`).
        width (int), height (int): image size in pixels of this camera (orientation included).
        hfov_deg (float): field of view along the image width in degrees, in (0, 180).
        sensor_width_mm (float | None): sensor size along the image width in mm.
        focal_length_mm (float | None): focal length in mm.
    """

    name: str
    width: int
    height: int
    hfov_deg: float
    sensor_width_mm: Optional[float] = None
    focal_length_mm: Optional[float] = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name: expected a non-empty str, got {self.name!r}")
        object.__setattr__(self, "width", check_positive_int("width", self.width))
        object.__setattr__(self, "height", check_positive_int("height", self.height))
        object.__setattr__(self, "hfov_deg", check_fov_deg("hfov_deg", self.hfov_deg))
        sw, fl = self.sensor_width_mm, self.focal_length_mm
        if sw is not None:
            sw = float(check_positive("sensor_width_mm", sw))
        if fl is not None:
            fl = float(check_positive("focal_length_mm", fl))
        t = _tan_half(self.hfov_deg)
        if sw is not None and fl is not None:
            implied = math.degrees(2.0 * math.atan(sw / (2.0 * fl)))
            if abs(implied - self.hfov_deg) > _FOV_TOLERANCE_DEG:
                raise ValueError(
                    f"hfov_deg: expected {implied:.3f} (+-{_FOV_TOLERANCE_DEG}) from sensor_width_mm={sw} and "
                    f"focal_length_mm={fl}, got {self.hfov_deg}"
                )
        elif sw is not None:
            fl = sw / (2.0 * t)
        elif fl is not None:
            sw = 2.0 * fl * t
        object.__setattr__(self, "sensor_width_mm", sw)
        object.__setattr__(self, "focal_length_mm", fl)

    @classmethod
    def from_lens(
        cls, name: str, width: int, height: int, sensor_width_mm: float, focal_length_mm: float
    ) -> "Camera":
        """A camera whose horizontal FOV is derived from its sensor width and focal length: ``2 atan(sw / 2f)``."""
        check_positive("sensor_width_mm", sensor_width_mm)
        check_positive("focal_length_mm", focal_length_mm)
        hfov = math.degrees(2.0 * math.atan(sensor_width_mm / (2.0 * focal_length_mm)))
        return cls(name, width, height, hfov, float(sensor_width_mm), float(focal_length_mm))

    # -- geometry -------------------------------------------------------------------------------------------------

    @property
    def vfov_deg(self) -> float:
        """Field of view along the image height (square pixels): ``2 atan(tan(hfov / 2) * height / width)``."""
        return math.degrees(2.0 * math.atan(_tan_half(self.hfov_deg) * self.height / self.width))

    @property
    def aspect_ratio(self) -> float:
        """``width / height``."""
        return self.width / self.height

    def _width(self, image_width: Optional[Union[int, float]]) -> Union[int, float]:
        if image_width is None:
            return self.width
        return check_positive("image_width", image_width)

    def gsd(self, altitude_m: Number, image_width: Optional[Union[int, float]] = None) -> Number:
        """Ground sampling distance (m/px) at nadir for an image of ``image_width`` px (default: native width).

        Args:
            altitude_m (float or Tensor[N]): altitude in metres, > 0.
            image_width (int or float, optional): width of the (resized) image in px.
        """
        return gsd(altitude_m, self.hfov_deg, self._width(image_width))

    def footprint(self, altitude_m: Number) -> Tuple[Number, Number]:
        """Ground area seen at nadir: ``(width_m, height_m)`` along the image width and height."""
        w = ground_footprint(altitude_m, self.hfov_deg)
        return w, w * (self.height / self.width)

    def pixel_print(
        self, altitude_m: Number, object_area_m2: float, image_width: Optional[Union[int, float]] = None
    ) -> Number:
        """Area (px²) of an object of ``object_area_m2`` at nadir in an image of ``image_width`` px (default native)."""
        return pixel_print(altitude_m, self.hfov_deg, self._width(image_width), object_area_m2)

    def max_altitude(
        self,
        object_area_m2: float = DEFAULT_OBJECT_AREA_M2,
        rec_px2: float = DEFAULT_REC_PX2,
        image_width: Optional[Union[int, float]] = None,
    ) -> float:
        """Highest altitude (m) at which an object of ``object_area_m2`` still covers ``rec_px2`` px² at that width."""
        return max_altitude(self.hfov_deg, self._width(image_width), object_area_m2, rec_px2)

    def min_resolution(
        self, altitude_m: Number, object_area_m2: float = DEFAULT_OBJECT_AREA_M2, rec_px2: float = DEFAULT_REC_PX2
    ) -> Union[int, Tensor]:
        """Eq. 3.3 with this camera's ``hfov_deg``: see :func:`min_resolution`."""
        return min_resolution(altitude_m, self.hfov_deg, object_area_m2, rec_px2)

    # -- variants -------------------------------------------------------------------------------------------------

    @property
    def is_portrait(self) -> bool:
        return self.height > self.width

    def rotated(self) -> "Camera":
        """The same camera turned by 90°: width and height swapped, ``hfov_deg`` becomes the old vertical FOV.

        The sensor width becomes the old sensor height (``sensor_width * height / width``); the focal length stays.
        """
        sw = None if self.sensor_width_mm is None else self.sensor_width_mm * self.height / self.width
        return Camera(self.name, self.height, self.width, self.vfov_deg, sw, self.focal_length_mm)

    def with_size(self, width: int, height: int) -> "Camera":
        """This camera for an image of ``width`` x ``height`` px (a resized, or rotated, frame).

        If the orientation differs (portrait image of a landscape camera or the reverse), the camera is first
        :meth:`rotated`, so ``hfov_deg`` stays the FOV along the new image width. The field of view is otherwise
        kept: a resized image covers the same ground. Returns ``self`` when the size is unchanged.
        """
        width = check_positive_int("width", width)
        height = check_positive_int("height", height)
        if (width, height) == (self.width, self.height):
            return self
        cam = self
        if (width < height and self.width > self.height) or (width > height and self.width < self.height):
            cam = self.rotated()
        if (width, height) == (cam.width, cam.height):
            return cam
        return dataclasses.replace(cam, width=width, height=height)


# ---------------------------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------------------------

#: Camera presets by name (a `maritime_sod.registry.Registry`). Add yours with `register_camera`.
CAMERAS: Registry = Registry("camera", arg="name")

# SeaDronesSee ``source`` (``image["source"]["drone"]``) -> the cameras it may have used, in preference order.
_SOURCE_CAMERAS: Dict[str, Tuple[str, ...]] = {
    "mavic": ("dji_mavic_4k",),
    "m210": ("dji_m210_1080p", "dji_m210_4k"),
    "trinity": ("trinity_20mp", "trinity_multispectral"),
}


def register_camera(camera: Camera, overwrite: bool = False, sources: Tuple[str, ...] = ()) -> Camera:
    """Add ``camera`` to :data:`CAMERAS` under ``camera.name`` and return it.

    Args:
        camera (Camera): the camera.
        overwrite (bool): replace an existing camera of that name (else ValueError).
        sources (tuple of str): data-source names (e.g. SeaDronesSee's ``source["drone"]``) that
            :func:`camera_for_image` should associate with this camera.
    """
    if not isinstance(camera, Camera):
        raise ValueError(f"camera: expected a Camera, got {type(camera).__name__}")
    CAMERAS.register(camera.name, camera, overwrite=overwrite)
    for src in sources:
        key = str(src).lower()
        names = _SOURCE_CAMERAS.get(key, ())
        if camera.name not in names:
            _SOURCE_CAMERAS[key] = names + (camera.name,)
    return camera


def get_camera(name: str) -> Camera:
    """The preset called ``name`` (a :class:`Camera` passes through); ValueError listing the known names otherwise."""
    if isinstance(name, Camera):
        return name
    return CAMERAS.get(name)


def _source_key(source: Any) -> Optional[str]:
    """SeaDronesSee ``source`` (a str or a dict with a ``drone`` entry) as a lower-case key, or None."""
    if source is None:
        return None
    if isinstance(source, Mapping):
        source = source.get("drone")
        if source is None:
            return None
    if not isinstance(source, str):
        raise ValueError(f"source: expected None, a str or a mapping with a 'drone' key, got {source!r}")
    return source.strip().lower() or None


def _size_error(cam: Camera, width: int, height: int) -> Optional[float]:
    """Largest relative size mismatch of (width, height) to the camera in either orientation, if within tolerance."""
    best = None
    for cw, ch in ((cam.width, cam.height), (cam.height, cam.width)):
        err = max(abs(width - cw) / cw, abs(height - ch) / ch)
        if err <= _SIZE_TOLERANCE and (best is None or err < best):
            best = err
    return best


def camera_for_image(width: int, height: int, source: Any = None) -> Optional[Camera]:
    """Guess the camera of an image from its size and, optionally, its SeaDronesSee source.

    A camera matches when width and height are within 5 % of its native size, in either orientation. The closest
    match wins; among equal matches, a camera listed for ``source`` first, then registry order (so a 3840x2160
    frame with no source is ``dji_mavic_4k``, with ``source="m210"`` it is ``dji_m210_4k``). A source names the
    drone (``"mavic"``, ``"m210"``, ``"trinity"``; case-insensitive; a SeaDronesSee ``source`` dict is read at
    its ``"drone"`` key); a source that matches no camera of that size is ignored.

    The returned camera has exactly the image's size: the preset itself when the size is native, else
    ``preset.with_size(width, height)`` (same name), which for a portrait frame of a landscape camera swaps width
    and height and takes the camera's vertical FOV as ``hfov_deg`` (the FOV is always along the image width).

    Args:
        width (int), height (int): image size in pixels.
        source (str | Mapping | None): data source, e.g. ``image["source"]`` of a SeaDronesSee annotation.

    Returns:
        Camera | None: None when no preset matches.

    Example:
        >>> round(camera_for_image(3632, 5456).hfov_deg, 2)  # portrait Trinity 20 MP: the camera's vertical FOV
        52.45
    """
    width = check_positive_int("width", width)
    height = check_positive_int("height", height)
    key = _source_key(source)
    preferred = _SOURCE_CAMERAS.get(key, ()) if key is not None else ()
    best: Optional[Tuple[float, int, int, Camera]] = None
    for order, cam in enumerate(CAMERAS.values()):
        err = _size_error(cam, width, height)
        if err is None:
            continue
        rank = (err, 0 if cam.name in preferred else 1, order)
        if best is None or rank < best[:3]:
            best = (*rank, cam)
    if best is None:
        return None
    return best[3].with_size(width, height)


for _cam in (
    Camera("dji_mavic_4k", 3840, 2160, 65.0),
    Camera("trinity_20mp", 5456, 3632, 73.0),
    Camera("trinity_multispectral", 1230, 930, 50.0),
    Camera("dji_m210_1080p", 1920, 1080, 57.12),
    Camera("dji_m210_4k", 3840, 2160, 57.12),
):
    register_camera(_cam)
del _cam
