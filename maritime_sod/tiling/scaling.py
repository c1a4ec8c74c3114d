"""Altitude-aware image scaling (dynamic spatial scaling, DSS) and exact resizing of images and boxes.

A :class:`ScalePolicy` decides the size an image is resized to before it is tiled; :func:`resize_image` does the
resize on the image's device and returns the exact scale factors, so that predictions on the resized image map
back to the original with :func:`unscale_boxes` (or ``scale_boxes(boxes, 1 / scale)``).

Policies (:data:`SCALE_POLICIES`, built with :func:`dss_policy`):

- ``"none"``: the size is unchanged.
- ``"longest_side"``: the longest side becomes ``size`` (default 640), aspect ratio kept (the thesis's "resized
  to 640" baseline).
- ``"dss_v1"``, ``"dss_v2"``: the thesis's altitude bins per camera (thesis section 3.4, Table 3.2), stored
  as data in :data:`DSS_TABLES`. See :class:`DSSPolicy` for the documented edge cases.
- ``"formula"``: Eq. 3.3 for the image's altitude and camera, snapped up to the tile ladder
  ``tile + k (tile - overlap_px)`` (640, 1152, 1664, ... for 640 px tiles at 20 %), height by aspect ratio.

Sizes returned by :meth:`ScalePolicy.target_size` are ``(height, width)`` like tensor shapes; sizes written in
the DSS tables are ``(width, height)`` like the thesis writes them (``640x360``).
"""
from __future__ import annotations

import abc
import bisect
import dataclasses
import functools
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Sequence, Tuple, Union

import torch
import torch.nn.functional as F
from torch import Tensor

from ..registry import Registry
from ..validation import check_positive, check_positive_int, is_int
from .boxes import check_boxes
from .grid import DEFAULT_MAX_STRETCH, count_tiles, overlap_pixels
from .camera import (
    DEFAULT_OBJECT_AREA_M2,
    DEFAULT_REC_PX2,
    CAMERAS,
    Camera,
    camera_for_image,
    get_camera,
    min_resolution,
)

__all__ = [
    "ScalePolicy",
    "NoScalePolicy",
    "LongestSidePolicy",
    "FormulaScalePolicy",
    "DSSPolicy",
    "AltitudeBins",
    "DSS_TABLES",
    "SCALE_POLICIES",
    "dss_policy",
    "register_dss_table",
    "register_scale_policy",
    "target_sizes",
    "tile_ladder_width",
    "resize_image",
    "scale_boxes",
    "unscale_boxes",
]

CameraLike = Union[Camera, str, None]
#: A DSS bin entry: ``(width, height)`` in px, or ``"unchanged"`` (native size), or ``"formula"`` (Eq. 3.3 ladder).
SizeSpec = Union[Tuple[int, int], str]
_SIZE_WORDS = ("unchanged", "formula")


# ---------------------------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------------------------


def _check_altitude(altitude_m: Any) -> Optional[float]:
    """None, or a positive finite Python number (as float)."""
    if altitude_m is None:
        return None
    if isinstance(altitude_m, Tensor):
        raise ValueError(f"altitude_m: expected a positive finite number or None, got a Tensor {altitude_m!r}")
    return float(check_positive("altitude_m", altitude_m))


def _resolve_camera(camera: CameraLike, height: int, width: int) -> Optional[Camera]:
    """The camera for an image of ``height`` x ``width``: given (by name or object) and adapted to the image with
    :meth:`Camera.with_size` (portrait rotation), or guessed with :func:`camera_for_image`; None if unknown."""
    if camera is None:
        return camera_for_image(width, height)
    if isinstance(camera, str):
        camera = get_camera(camera)
    if not isinstance(camera, Camera):
        raise ValueError(f"camera: expected a Camera, a camera name or None, got {type(camera).__name__}")
    return camera.with_size(width, height)


def _check_request(height: Any, width: Any, altitude_m: Any) -> Tuple[int, int, Optional[float]]:
    return check_positive_int("height", height), check_positive_int("width", width), _check_altitude(altitude_m)


def _height_for_width(new_width: int, height: int, width: int) -> int:
    """Height keeping the aspect ratio, rounded half up, at least 1."""
    return max(1, int(math.floor(new_width * height / width + 0.5)))


def tile_ladder_width(min_width: int, tile_size: int = 640, overlap: Union[float, int] = 0.2) -> int:
    """Smallest width ``tile + k * (tile - overlap_px)``, ``k >= 0``, that is >= ``min_width``.

    Such a width is cut into ``k + 1`` tile columns with no remainder (the slicing of thesis section 3.4, as the common tools cut).
    ``overlap_px`` is :func:`~maritime_sod.tiling.grid.overlap_pixels`: ``floor(overlap * tile)`` for a float
    ratio in [0, 1), or ``overlap`` itself for an int.

    Args:
        min_width (int): required width in px (>= 0).
        tile_size (int | (int, int)): tile side in px, or ``(tile_h, tile_w)`` (the ladder uses ``tile_w``).
        overlap (float | int | pair): overlap ratio in [0, 1) or pixels in [0, tile), as in the slicer.

    Returns:
        int: 640, 1152, 1664, ... for the defaults.
    """
    if isinstance(min_width, bool) or not isinstance(min_width, numbers.Integral) or min_width < 0:
        raise ValueError(f"min_width: expected an int >= 0, got {min_width!r}")
    tile_w, step = _ladder_step(tile_size, overlap)
    if min_width <= tile_w:
        return tile_w
    k = -(-(int(min_width) - tile_w) // step)  # ceil in integers: exact
    return tile_w + k * step


def _ladder_step(tile_size: Any, overlap: Any) -> Tuple[int, int]:
    """``(tile_w, step)`` along the image width; checks through :func:`~maritime_sod.tiling.grid.overlap_pixels`."""
    _, overlap_x = overlap_pixels(tile_size, overlap)
    tile_w = int(tile_size if isinstance(tile_size, numbers.Integral) else tile_size[1])
    return tile_w, tile_w - overlap_x


# ---------------------------------------------------------------------------------------------------------------
# Policies
# ---------------------------------------------------------------------------------------------------------------


class ScalePolicy(abc.ABC):
    """Decides the size an image is resized to, from its size, altitude and camera.

    Calling a policy on an image resizes it: ``resized, scale = policy(image, altitude_m, camera)``.
    """

    @abc.abstractmethod
    def target_size(
        self, height: int, width: int, altitude_m: Optional[float] = None, camera: CameraLike = None
    ) -> Tuple[int, int]:
        """``(new_height, new_width)`` for an image of ``height`` x ``width`` px.

        Args:
            height (int), width (int): image size in px (the image's own orientation).
            altitude_m (float, optional): altitude in metres (> 0), None when unknown.
            camera (Camera | str | None): the camera (object or registry name); None: guessed from the size
                with :func:`~maritime_sod.tiling.camera.camera_for_image`. A landscape camera given for a
                portrait image is rotated (:meth:`Camera.with_size`).
        """

    def __call__(
        self, image: Tensor, altitude_m: Optional[float] = None, camera: CameraLike = None
    ) -> Tuple[Tensor, Tensor]:
        """Resize ``image`` (Tensor[C, H, W] or [B, C, H, W], float) to :meth:`target_size`.

        Returns:
            (Tensor, Tensor[2]): the resized image and its scale ``(sy, sx)``; see :func:`resize_image`.
        """
        if not isinstance(image, Tensor) or image.ndim not in (3, 4):
            raise ValueError(f"image: expected a Tensor[C, H, W] or [B, C, H, W], got {_describe(image)}")
        size = self.target_size(int(image.shape[-2]), int(image.shape[-1]), altitude_m, camera)
        return resize_image(image, size)


@dataclass(frozen=True)
class NoScalePolicy(ScalePolicy):
    """``"none"``: every image keeps its size."""

    def target_size(self, height, width, altitude_m=None, camera=None):
        height, width, _ = _check_request(height, width, altitude_m)
        return height, width


@dataclass(frozen=True)
class LongestSidePolicy(ScalePolicy):
    """``"longest_side"``: scale so that the longest side is ``size`` px, keeping the aspect ratio.

    The other side is rounded half up (at least 1). With ``allow_upscale=False`` an image whose longest side is
    already <= ``size`` is kept as is; the default (True) always gives a longest side of exactly ``size``, like a
    detector's fixed input size.
    """

    size: int = 640
    allow_upscale: bool = True

    def __post_init__(self) -> None:
        check_positive_int("size", self.size)
        if not isinstance(self.allow_upscale, bool):
            raise ValueError(f"allow_upscale: expected a bool, got {self.allow_upscale!r}")

    def target_size(self, height, width, altitude_m=None, camera=None):
        height, width, _ = _check_request(height, width, altitude_m)
        longest = max(height, width)
        if longest == self.size or (longest < self.size and not self.allow_upscale):
            return height, width
        if height >= width:
            return self.size, _height_for_width(self.size, width, height)
        return _height_for_width(self.size, height, width), self.size


@dataclass(frozen=True)
class FormulaScalePolicy(ScalePolicy):
    """``"formula"``: Eq. 3.3 at the image's altitude, snapped up to the tile ladder.

    Steps for an image of ``height`` x ``width`` at altitude ``h``:

    1. ``p = min_resolution(h, camera.hfov_deg, object_area_m2, rec_px2)`` (floor of Eq. 3.3, with the camera
       adapted to the image: for a portrait frame the FOV along its width).
    2. ``new_width`` = the smallest ``tile_size + k (tile_size - overlap_px)``, k >= 0, that is >= p
       (:func:`tile_ladder_width`).
    3. ``new_width`` is clamped to ``[min_size, max_size]`` when given (bounds on the output width, applied after
       the snap: a bound off the ladder gives an off-ladder width).
    4. Without ``allow_upscale``, a ``new_width`` >= the image width gives the image's own size, unchanged.
    5. ``new_height = round(new_width * height / width)`` (half up, at least 1).

    Attributes:
        object_area_m2 (float): target area in m² (default 0.48).
        rec_px2 (float): recognition criterion in px² (default 80).
        tile_size (int | (int, int)): tile side in px (default 640), as given to the slicer.
        overlap (float | int | pair): tile overlap, ratio in [0, 1) or pixels (default 0.2, i.e. 128 px: step
            512), as given to the slicer.
        allow_upscale (bool): allow sizes above the native size (default False: capped, native size returned).
        min_size (int | None), max_size (int | None): bounds on the output width in px.
        missing_altitude (str | int): when the altitude is None: ``"unchanged"`` (default) keeps the size,
            ``"error"`` raises ValueError, an int is used as the width before steps 3-5.
        missing_camera (str): when the camera is unknown (None and not guessed from the size): ``"unchanged"``
            (default) or ``"error"``.
    """

    object_area_m2: float = DEFAULT_OBJECT_AREA_M2
    rec_px2: float = DEFAULT_REC_PX2
    tile_size: Union[int, Tuple[int, int]] = 640
    overlap: Union[float, int, Tuple[Union[float, int], Union[float, int]]] = 0.2
    allow_upscale: bool = False
    min_size: Optional[int] = None
    max_size: Optional[int] = None
    missing_altitude: Union[str, int] = "unchanged"
    missing_camera: str = "unchanged"

    def __post_init__(self) -> None:
        check_positive("object_area_m2", self.object_area_m2)
        check_positive("rec_px2", self.rec_px2)
        _ladder_step(self.tile_size, self.overlap)
        if not isinstance(self.allow_upscale, bool):
            raise ValueError(f"allow_upscale: expected a bool, got {self.allow_upscale!r}")
        lo = check_positive_int("min_size", self.min_size, allow_none=True)
        hi = check_positive_int("max_size", self.max_size, allow_none=True)
        if lo is not None and hi is not None and lo > hi:
            raise ValueError(f"max_size: expected >= min_size={lo}, got {hi}")
        m = self.missing_altitude
        if not (m in ("unchanged", "error") if isinstance(m, str) else (is_int(m) and m > 0)):
            raise ValueError(f"missing_altitude: expected 'unchanged', 'error' or a positive int width, got {m!r}")
        if self.missing_camera not in ("unchanged", "error"):
            raise ValueError(f"missing_camera: expected 'unchanged' or 'error', got {self.missing_camera!r}")

    def width_for(self, altitude_m: float, camera: Camera) -> int:
        """Steps 1-2: the ladder width for ``camera`` (already adapted to the image) at ``altitude_m``."""
        p = min_resolution(altitude_m, camera.hfov_deg, self.object_area_m2, self.rec_px2)
        return tile_ladder_width(p, self.tile_size, self.overlap)

    def _finish(self, new_width: int, height: int, width: int) -> Tuple[int, int]:
        """Steps 3-5."""
        if self.min_size is not None:
            new_width = max(new_width, self.min_size)
        if self.max_size is not None:
            new_width = min(new_width, self.max_size)
        if new_width >= width and not self.allow_upscale:
            return height, width
        return _height_for_width(new_width, height, width), new_width

    def target_size(self, height, width, altitude_m=None, camera=None):
        height, width, altitude_m = _check_request(height, width, altitude_m)
        cam = _resolve_camera(camera, height, width)
        return self.target_for_camera(height, width, altitude_m, cam)

    def target_for_camera(self, height: int, width: int, altitude_m: Optional[float], cam: Optional[Camera]
                          ) -> Tuple[int, int]:
        """`target_size` for checked arguments and a camera already resolved for the image (None: unknown)."""
        if altitude_m is None:
            if self.missing_altitude == "unchanged":
                return height, width
            if self.missing_altitude == "error":
                raise ValueError("altitude_m: expected a positive number (the 'formula' policy needs it), got None")
            return self._finish(int(self.missing_altitude), height, width)
        if cam is None:
            if self.missing_camera == "error":
                raise ValueError(
                    f"camera: expected a Camera or a camera name (no preset matches a {width}x{height} image), "
                    "got None"
                )
            return height, width
        return self._finish(self.width_for(altitude_m, cam), height, width)


@dataclass(frozen=True)
class AltitudeBins:
    """DSS bins of one camera: the size to use at each altitude, as data.

    Bin ``i`` covers ``edges[i - 1] <= altitude < edges[i]`` (lower edge inclusive, upper edge exclusive, the
    first bin starts at 0 and the last is open): with ``edges=(50, 90)`` an altitude of exactly 50 m falls in the
    second bin, matching the thesis's "< 50", "50–90", ">= 150".

    Attributes:
        edges (tuple of float): increasing bin edges in metres (may be empty: one bin for every altitude).
        sizes (tuple): ``len(edges) + 1`` entries, each a landscape-or-portrait ``(width, height)`` in px as the
            thesis writes it, ``"unchanged"`` (native size) or ``"formula"`` (the policy's formula ladder).
            A size whose orientation differs from the image's is swapped (portrait images).
        missing (size entry): used when the altitude is unknown (default ``"unchanged"``).
    """

    edges: Tuple[float, ...] = ()
    sizes: Tuple[SizeSpec, ...] = ("unchanged",)
    missing: SizeSpec = "unchanged"

    def __post_init__(self) -> None:
        edges = tuple(self.edges)
        for i, e in enumerate(edges):
            check_positive(f"edges[{i}]", e)
            if i and not edges[i - 1] < e:
                raise ValueError(f"edges: expected strictly increasing values, got {edges}")
        sizes = tuple(_check_size_spec(f"sizes[{i}]", s) for i, s in enumerate(self.sizes))
        if len(sizes) != len(edges) + 1:
            raise ValueError(f"sizes: expected {len(edges) + 1} entries (len(edges) + 1), got {len(sizes)}")
        object.__setattr__(self, "edges", tuple(float(e) for e in edges))
        object.__setattr__(self, "sizes", sizes)
        object.__setattr__(self, "missing", _check_size_spec("missing", self.missing))

    def lookup(self, altitude_m: Optional[float]) -> SizeSpec:
        """The entry for ``altitude_m`` (``missing`` when None)."""
        if altitude_m is None:
            return self.missing
        return self.sizes[bisect.bisect_right(self.edges, altitude_m)]


def _check_size_spec(name: str, spec: Any) -> SizeSpec:
    if isinstance(spec, str):
        if spec not in _SIZE_WORDS:
            raise ValueError(f"{name}: expected (width, height) or one of {_SIZE_WORDS}, got {spec!r}")
        return spec
    if isinstance(spec, Sequence) and len(spec) == 2 and all(is_int(v) and v > 0 for v in spec):
        return int(spec[0]), int(spec[1])
    raise ValueError(f"{name}: expected (width, height) or one of {_SIZE_WORDS}, got {spec!r}")


#: DSS bin tables: table name -> camera name -> :class:`AltitudeBins`. Thesis section 3.4, Table 3.2.
DSS_TABLES: Registry = Registry("dss table", arg="table", items={
    "dss_v1": {
        "dji_mavic_4k": AltitudeBins(
            edges=(50, 90, 110, 130, 150),
            sizes=((640, 360), (1152, 648), (1664, 936), (2176, 1224), (2688, 1512), "unchanged"),
        ),
        "trinity_multispectral": AltitudeBins(edges=(50, 150), sizes=((640, 480), (1152, 864), (1664, 1248))),
        "trinity_20mp": AltitudeBins(sizes=("formula",), missing=(3712, 2470)),
    },
    "dss_v2": {
        "dji_mavic_4k": AltitudeBins(
            edges=(30, 60, 90, 120, 150),
            sizes=((640, 360), (1152, 648), (1664, 936), (2176, 1224), (2688, 1512), "unchanged"),
        ),
        "trinity_multispectral": AltitudeBins(edges=(150,), sizes=((1152, 864), (1664, 1248))),
        "trinity_20mp": AltitudeBins(sizes=("formula",), missing=(4224, 2816)),
    },
})


@dataclass(frozen=True)
class DSSPolicy(ScalePolicy):
    """Binned dynamic spatial scaling: the size is looked up in a :data:`DSS_TABLES` table by camera and altitude.

    ``"dss_v1"`` / ``"dss_v2"`` are the thesis's Table 3.2 (section 3.4):

    - DJI Mavic 4K: v1 ``[0, 50)`` 640x360, ``[50, 90)`` 1152x648, ``[90, 110)`` 1664x936, ``[110, 130)``
      2176x1224, ``[130, 150)`` 2688x1512, ``>= 150`` unchanged; v2 the same sizes at edges 30, 60, 90, 120, 150.
      Bins are lower-inclusive, upper-exclusive (exactly 50 m is in ``[50, 90)``).
    - Trinity multispectral: v1 ``[0, 50)`` 640x480, ``[50, 150)`` 1152x864, ``>= 150`` 1664x1248; v2 ``[0, 150)``
      1152x864, ``>= 150`` 1664x1248. Table sizes are applied as given, so these frames (~1230x930) are
      *upscaled* at high altitude, as in the thesis.
    - Trinity 20 MP with altitude missing (all of SeaDronesSee's): v1 3712x2470, v2 4224x2816 (3632x5456 portrait
      frames get 2470x3712 / 2816x4224). With an altitude, the 20 MP camera uses the :attr:`formula` ladder
      (Eq. 3.3 at 73°, 640 px tiles, 20 % overlap, capped at native size); the thesis's two sizes are rungs of
      that ladder (4224 = 640 + 7 * 512 is its width at about 200–220 m, where the thesis estimates these frames
      were taken).
    - Altitude missing for the Mavic 4K or the multispectral camera: unchanged.
    - Portrait images: a table size whose orientation differs from the image's is swapped.
    - The camera is the one given, adapted to the image's size/orientation, else guessed from the size with
      :func:`~maritime_sod.tiling.camera.camera_for_image` (so every 3840x2160 frame is the Mavic 4K, as the
      thesis binned them). A camera with no table entry (e.g. ``dji_m210_1080p`` or ``dji_m210_4k``, absent
      from Table 3.2, or any camera a user registers) follows ``fallback``:

      * ``"gsd"`` (default): the table of the ``reference`` camera (the Mavic 4K) is read as a target ground
        sample distance per altitude bin: its bin width ``W_ref`` at altitude ``h`` means a GSD of
        ``2 h tan(fov_ref / 2) / W_ref``; the image is scaled to the width that gives the same GSD with its own
        camera, ``W_ref * tan(fov / 2) / tan(fov_ref / 2)`` (the altitude cancels), snapped up to the tile ladder
        (:func:`tile_ladder_width`) and never above the native width. An ``"unchanged"`` reference bin means the
        reference camera's native GSD. A size that needs as many tiles as the native frame (``count_tiles`` with
        the policy's tile size, overlap and :attr:`max_stretch`) saves the detector nothing but detail: the frame
        keeps its native size. So an M210 4K frame (57.12°) at 45 m gets 1152 px (1152 * 0.8541 = 984, snapped up),
        an M210 1080p frame at 20 m 640 px, at 70 m its native 1920 (1664 px would be 6 fitted tiles, as many as
        the native frame); no altitude: unchanged.
      * ``"unchanged"``: native size; ``"formula"``: the :attr:`formula` policy (unchanged when no camera is known).

    Attributes:
        table (str): key of :data:`DSS_TABLES`.
        fallback (str): ``"gsd"``, ``"unchanged"`` or ``"formula"``, for cameras without bins.
        reference (str): camera whose bins define the target GSD for ``fallback="gsd"`` (default the Mavic 4K; a
            table without bins for it leaves such images unchanged).
        formula (FormulaScalePolicy or mapping of its options): used by ``"formula"`` entries and the fallback;
            its ``tile_size`` and ``overlap`` are also the tiling of the ``"gsd"`` fallback's tile counts.
        max_stretch (float): the tile fitting of the detector the sizes feed (``SlicedDetector(max_stretch=...)``;
            default :data:`~maritime_sod.tiling.grid.DEFAULT_MAX_STRETCH`, what ``maritime-sod detect`` cuts), for
            the ``"gsd"`` fallback's tile counts.
    """

    table: str = "dss_v1"
    fallback: str = "gsd"
    reference: str = "dji_mavic_4k"
    formula: FormulaScalePolicy = field(default_factory=FormulaScalePolicy)
    max_stretch: float = DEFAULT_MAX_STRETCH

    def __post_init__(self) -> None:
        DSS_TABLES.check(self.table)
        if self.fallback not in ("gsd", "unchanged", "formula"):
            raise ValueError(f"fallback: expected 'gsd', 'unchanged' or 'formula', got {self.fallback!r}")
        if not isinstance(self.reference, str) or self.reference not in CAMERAS:
            raise ValueError(f"reference: expected a camera preset name, got {self.reference!r}")
        formula = self.formula
        if isinstance(formula, Mapping):
            formula = FormulaScalePolicy(**formula)
        if not isinstance(formula, FormulaScalePolicy):
            raise ValueError(f"formula: expected a FormulaScalePolicy or a mapping of its options, got {formula!r}")
        object.__setattr__(self, "formula", formula)
        stretch = self.max_stretch
        if isinstance(stretch, bool) or not isinstance(stretch, numbers.Real) or not 0.0 <= stretch <= 1.0:
            raise ValueError(f"max_stretch: expected a number in [0, 1], got {stretch!r}")

    def target_size(self, height, width, altitude_m=None, camera=None):
        height, width, altitude_m = _check_request(height, width, altitude_m)
        cam = _resolve_camera(camera, height, width)
        bins = None if cam is None else DSS_TABLES[self.table].get(cam.name)
        if bins is None:
            if self.fallback == "gsd":
                return self._gsd_matched(height, width, altitude_m, cam)
            spec: SizeSpec = self.fallback
        else:
            spec = bins.lookup(altitude_m)
        if spec == "unchanged":
            return height, width
        if spec == "formula":
            return self.formula.target_for_camera(height, width, altitude_m, cam)
        tw, th = spec
        if (tw < th) != (width < height) and tw != th and width != height:
            tw, th = th, tw
        return th, tw


    def _gsd_matched(self, height: int, width: int, altitude_m: Optional[float],
                     cam: Optional[Camera]) -> Tuple[int, int]:
        """``fallback="gsd"``: the reference camera's bin read as a target GSD (see the class docstring)."""
        if cam is None or altitude_m is None or self.reference not in DSS_TABLES[self.table]:
            return height, width
        ref = get_camera(self.reference)
        spec = DSS_TABLES[self.table][self.reference].lookup(altitude_m)
        if spec == "formula":
            return self.formula.target_for_camera(height, width, altitude_m, cam)
        ref_width = max(ref.width, ref.height) if spec == "unchanged" else max(spec)
        ref_fov = ref.hfov_deg if ref.width >= ref.height else ref.rotated().hfov_deg
        needed = ref_width * math.tan(math.radians(cam.hfov_deg) / 2) / math.tan(math.radians(ref_fov) / 2)
        tile, overlap = self.formula.tile_size, self.formula.overlap
        new_width = tile_ladder_width(int(math.ceil(needed - 1e-9)), tile, overlap)
        if new_width >= width:
            return height, width
        new_height = _height_for_width(new_width, height, width)
        if count_tiles(new_height, new_width, tile, overlap, self.max_stretch) >= \
                count_tiles(height, width, tile, overlap, self.max_stretch):
            return height, width  # no tile saved: keep the detail
        return new_height, new_width


# ---------------------------------------------------------------------------------------------------------------
# Registries
# ---------------------------------------------------------------------------------------------------------------

def _check_factory(name: str, factory: Any) -> None:
    if not callable(factory):
        raise ValueError(f"factory: expected a callable returning a ScalePolicy, got {factory!r}")


#: Policy factories by name (a `maritime_sod.registry.Registry`); `dss_policy(name, **options)` calls
#: `SCALE_POLICIES[name](**options)`.
SCALE_POLICIES: Registry = Registry("scale policy", arg="name", check=_check_factory, items={
    "none": NoScalePolicy,
    "longest_side": LongestSidePolicy,
    "formula": FormulaScalePolicy,
    "dss_v1": functools.partial(DSSPolicy, table="dss_v1"),
    "dss_v2": functools.partial(DSSPolicy, table="dss_v2"),
})


def register_scale_policy(name: str, factory: Callable[..., ScalePolicy], overwrite: bool = False) -> None:
    """Add a policy factory (a ScalePolicy class or any callable returning one) to :data:`SCALE_POLICIES`."""
    SCALE_POLICIES.register(name, factory, overwrite=overwrite)


def register_dss_table(name: str, bins: Mapping, overwrite: bool = False) -> None:
    """Add a DSS table ``{camera_name: AltitudeBins}`` to :data:`DSS_TABLES` and a policy ``name`` using it.

    Example:
        >>> register_dss_table("my_dss", {"dji_mavic_4k": AltitudeBins((40,), ((1152, 648), "unchanged"))})
        >>> dss_policy("my_dss").target_size(2160, 3840, altitude_m=20.0)
        (648, 1152)
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"name: expected a non-empty str, got {name!r}")
    if (name in DSS_TABLES or name in SCALE_POLICIES) and not overwrite:
        raise ValueError(f"name: a DSS table or scale policy named {name!r} exists (pass overwrite=True)")
    if not isinstance(bins, Mapping) or not all(
        isinstance(k, str) and isinstance(v, AltitudeBins) for k, v in bins.items()
    ):
        raise ValueError(f"bins: expected a mapping of camera name -> AltitudeBins, got {bins!r}")
    DSS_TABLES.register(name, dict(bins), overwrite=True)
    SCALE_POLICIES.register(name, functools.partial(DSSPolicy, table=name), overwrite=True)


def dss_policy(name: str, **options: Any) -> ScalePolicy:
    """Build the scale policy ``name`` (a key of :data:`SCALE_POLICIES`) with ``options``.

    Example:
        >>> dss_policy("dss_v2").target_size(2160, 3840, altitude_m=45.0)
        (648, 1152)
        >>> dss_policy("formula", allow_upscale=True).target_size(930, 1230, altitude_m=250.0, camera="trinity_multispectral")
        (2420, 3200)
    """
    factory = SCALE_POLICIES.get(name)
    target = getattr(factory, "func", factory)
    if dataclasses.is_dataclass(target):
        known = {f.name for f in dataclasses.fields(target) if f.init} - set(getattr(factory, "keywords", {}))
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"options: expected some of {sorted(known)} for policy {name!r}, got {unknown}")
    return factory(**options)


def target_sizes(
    policy: Union[ScalePolicy, str],
    sizes: Sequence[Tuple[int, int]],
    altitudes: Optional[Sequence[Optional[float]]] = None,
    cameras: Optional[Sequence[CameraLike]] = None,
) -> list:
    """The scale step of every pipeline: `(new_h, new_w)` per image from a policy (pure, no tensors).

    Args:
        policy: a `ScalePolicy` or a name of `SCALE_POLICIES`.
        sizes: `(height, width)` of each image in pixels.
        altitudes: metres (or None) per image; None: unknown for every image.
        cameras: a Camera, preset name or None per image; None: guessed from each size (see
            `ScalePolicy.target_size`).

    Returns:
        list of (int, int): the target size per image.

    Example:
        >>> target_sizes("dss_v2", [(2160, 3840), (2160, 3840)], altitudes=[45.0, None])
        [(648, 1152), (2160, 3840)]
    """
    if isinstance(policy, str):
        policy = dss_policy(policy)
    if not hasattr(policy, "target_size"):
        raise ValueError(f"policy: expected a policy name or a ScalePolicy, got {type(policy).__name__}")
    n = len(sizes)
    if altitudes is not None and len(altitudes) != n:
        raise ValueError(f"altitudes: expected {n} values (one per image), got {len(altitudes)}")
    if cameras is not None and len(cameras) != n:
        raise ValueError(f"cameras: expected {n} cameras (one per image), got {len(cameras)}")
    return [tuple(int(v) for v in policy.target_size(int(h), int(w),
                                                     altitude_m=None if altitudes is None else altitudes[i],
                                                     camera=None if cameras is None else cameras[i]))
            for i, (h, w) in enumerate(sizes)]


# ---------------------------------------------------------------------------------------------------------------
# Resizing
# ---------------------------------------------------------------------------------------------------------------


def _describe(x: Any) -> str:
    if isinstance(x, Tensor):
        return f"a Tensor of shape {tuple(x.shape)} and dtype {x.dtype}"
    return type(x).__name__


def resize_image(image: Tensor, size: Sequence[int]) -> Tuple[Tensor, Tensor]:
    """Resize an image (or a batch) to ``size = (new_h, new_w)`` on its own device.

    Bilinear interpolation (``align_corners=False``), antialiased when either side shrinks (``antialias=True``),
    plain bilinear when both sides grow. With ``align_corners=False`` pixel edges map linearly, so a box in
    absolute pixels maps exactly by multiplying by the returned scale.

    Args:
        image (Tensor[C, H, W] or Tensor[B, C, H, W]): floating-point image(s), e.g. in [0, 1], or uint8
            image(s). uint8 is resized by torch's uint8 kernels on CPU (several times faster than float32 there,
            so downscale before converting; about 1.5x faster again on channels-last memory, as
            ``maritime_sod.data.image.load_image`` returns it, with the same result) and through float32
            elsewhere; the result is uint8, within 1 of the rounded float result. Other integer dtypes are refused (convert with
            ``maritime_sod.data.image.to_float_image``).
        size (tuple of int): ``(new_h, new_w)``, positive.

    Returns:
        (Tensor, Tensor[2]): the resized image, same dtype and device (the input itself, not a copy, when the
        size is unchanged), and ``scale = (sy, sx) = (new_h / H, new_w / W)`` as float32 on the image's device.
    """
    if not isinstance(image, Tensor) or image.ndim not in (3, 4):
        raise ValueError(f"image: expected a Tensor[C, H, W] or [B, C, H, W], got {_describe(image)}")
    if not image.is_floating_point() and image.dtype != torch.uint8:
        raise ValueError(
            "image: expected a floating-point or uint8 tensor (see maritime_sod.data.image.to_float_image), "
            f"got {image.dtype}"
        )
    if isinstance(size, (str, bytes)) or not isinstance(size, Sequence) or len(size) != 2:
        raise ValueError(f"size: expected (new_h, new_w), got {size!r}")
    new_h = check_positive_int("size[0]", size[0])
    new_w = check_positive_int("size[1]", size[1])
    old_h, old_w = int(image.shape[-2]), int(image.shape[-1])
    if old_h == 0 or old_w == 0:
        raise ValueError(f"image: expected a non-empty image, got shape {tuple(image.shape)}")
    scale = torch.tensor([new_h / old_h, new_w / old_w], dtype=torch.float32, device=image.device)
    if (new_h, new_w) == (old_h, old_w):
        return image, scale
    if image.numel() == 0:  # B = 0 or C = 0
        return image.new_zeros(*image.shape[:-2], new_h, new_w), scale
    batch = image if image.ndim == 4 else image.unsqueeze(0)
    shrink = new_h < old_h or new_w < old_w
    if image.dtype == torch.uint8 and image.device.type != "cpu":  # uint8 bilinear kernels are CPU-only
        out = F.interpolate(batch.float(), size=(new_h, new_w), mode="bilinear", align_corners=False,
                            antialias=shrink).round_().clamp_(0, 255).to(torch.uint8)
    else:
        out = F.interpolate(batch, size=(new_h, new_w), mode="bilinear", align_corners=False, antialias=shrink)
    return (out if image.ndim == 4 else out.squeeze(0)), scale


def _box_factors(boxes: Tensor, scale: Any, validate: bool = True) -> Tensor:
    """``[sx, sy, sx, sy]`` in the boxes' dtype and device from a scale Tensor[2] (sy, sx), a pair or a number."""
    if isinstance(scale, Tensor):
        if scale.numel() == 1:
            scale = scale.reshape(1).expand(2)
        if scale.shape != (2,) or scale.is_complex() or scale.dtype == torch.bool:
            raise ValueError(f"scale: expected a Tensor[2] (sy, sx) or a number, got {_describe(scale)}")
        s = scale.to(device=boxes.device, dtype=boxes.dtype)
        if validate and bool((~(torch.isfinite(s) & (s > 0))).any()):
            raise ValueError(f"scale: expected positive finite factors, got {scale.tolist()}")
    else:
        pair = (scale, scale) if isinstance(scale, numbers.Real) else scale
        if isinstance(pair, (str, bytes)) or not isinstance(pair, Sequence) or len(pair) != 2:
            raise ValueError(f"scale: expected a Tensor[2] (sy, sx), a pair (sy, sx) or a number, got {scale!r}")
        sy = check_positive("scale", pair[0])
        sx = check_positive("scale", pair[1])
        s = torch.tensor([float(sy), float(sx)], dtype=boxes.dtype, device=boxes.device)
    return s.flip(0).repeat(2)


def scale_boxes(boxes: Tensor, scale: Union[Tensor, Tuple[float, float], float], validate: bool = True) -> Tensor:
    """Multiply boxes by a scale: ``x * sx``, ``y * sy``.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 in absolute pixels (floating dtype).
        scale (Tensor[2] | (sy, sx) | float): as returned by :func:`resize_image` (maps boxes of the original image
            onto the resized one); use ``1 / scale`` or :func:`unscale_boxes` to map back.
        validate: check the values of `boxes` and of a tensor `scale` (one host synchronisation); False for
            callers holding checked tensors (the inference core).

    Returns:
        Tensor[N, 4]: new tensor, same dtype and device.
    """
    if validate:
        check_boxes(boxes, "boxes")
    return boxes * _box_factors(boxes, scale, validate)


def unscale_boxes(boxes: Tensor, scale: Union[Tensor, Tuple[float, float], float], validate: bool = True) -> Tensor:
    """Divide boxes by a scale (the inverse of :func:`scale_boxes`): predictions on a resized image -> original.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 in absolute pixels of the resized image.
        scale (Tensor[2] | (sy, sx) | float): the scale :func:`resize_image` returned.
        validate: as in `scale_boxes`.

    Returns:
        Tensor[N, 4]: boxes in the original image's pixels.
    """
    if validate:
        check_boxes(boxes, "boxes")
    return boxes / _box_factors(boxes, scale, validate)
