"""The tile slicer: the tile grid of an image and batched, zero-Python-loop tile extraction.

Grid semantics are those of the common sliced-inference tools (so results are comparable with theirs):

* ``overlap_px = floor(ratio * tile)`` (or an overlap given directly in pixels), ``step = tile - overlap_px``;
* per axis of length ``L``: one tile if ``L <= tile``, else ``1 + ceil((L - tile) / step)`` tiles starting at
  ``0, step, 2 * step, ...``, the last one shifted back to end exactly at the border (``L - tile``);
* tiles are listed row-major (all tiles of the top row from left to right, then the next row).

Every tile has exactly the requested size. `fit_tile_size` picks a larger size (up to `max_stretch`) that saves a
row or column of that grid, `cover_tile_size` the size that covers the image with the fewest tiles of at most
`max_tile_side` px (one tile when the image fits); cut with either and the overlap in pixels, the rules above hold for
the larger size. On an axis shorter than the tile, the single tile ``[0, tile)``
extends beyond the image and the extraction pads the missing part (bottom / right) with ``pad_value``: 0.0 by
default (black, as torchvision's padding transforms; a black band is the least object-like fill for a detector
on sea images), or ``"mean"`` (the image's per-channel mean). Predictions falling in the padding should be
clipped with :func:`maritime_sod.tiling.clip_boxes` after :func:`shift_boxes`.

A grid is capped at `max_tiles` tiles per image (default `DEFAULT_MAX_TILES` = 10,000; `None` lifts
the cap): more raise `TileLimitError` (a `ValueError` naming tile size and overlap) before anything is
allocated, since `overlap=0.99` (a 7 px step for 640 px tiles) or `tile_size=1` on a 4K frame would ask for
10^5 to 10^7 tiles. The overlap is always below the tile side, so the step is at least 1 px.

Example (the thesis's section 3.4 slicing, as the common tools cut): a 1080 x 1920 image with 512-px tiles at 20 % overlap has 3 x 5 = 15 tiles,
x starts 0, 410, 820, 1230, 1408 and y starts 0, 410, 568.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Iterator, List, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor

from ..validation import check_int, check_positive_int, is_int

__all__ = [
    "TileBatch",
    "tile_grid",
    "grid_shape",
    "count_tiles",
    "DEFAULT_MAX_STRETCH",
    "overlap_pixels",
    "iter_tile_batches",
    "TileViews",
    "iter_tile_views",
    "shift_boxes",
    "gather_windows",
    "DEFAULT_MAX_TILES",
    "TileLimitError",
    "check_tile_count",
    "fit_tile_size",
    "cover_tile_size",
    "planned_tile_size",
]

#: Most tiles one frame may be cut into (`max_tiles` default): a 4K frame at 640 px / 20 % has 32; 10,000 tiles
#: is already hours of detector time on a CPU, and `overlap=0.99` or `tile_size=1` would ask for 10^5-10^7.
DEFAULT_MAX_TILES = 10_000

SizeArg = Union[int, Tuple[int, int], Sequence[int]]
OverlapArg = Union[float, int, Tuple[Union[float, int], Union[float, int]]]


class TileLimitError(ValueError):
    """A tile plan asks for more tiles than `max_tiles` (a `ValueError`; the message names the tile size,
    the overlap and the tile count; attributes `count`, `rows`, `cols`, `step` (str, px), `max_tiles`,
    `height`, `width`)."""


def _tile_hw(tile_size: SizeArg) -> Tuple[int, int]:
    """``tile_size`` as ``(tile_h, tile_w)`` positive ints."""
    if is_int(tile_size):
        pair = (tile_size, tile_size)
    elif isinstance(tile_size, (tuple, list)) and len(tile_size) == 2:
        pair = tuple(tile_size)
    else:
        pair = None
    if pair is None or not all(is_int(v) and v > 0 for v in pair):
        raise ValueError(
            f"tile_size: expected a positive int or a (height, width) pair of positive ints, got {tile_size!r}"
        )
    return int(pair[0]), int(pair[1])


def _overlap_1d(value, tile: int) -> int:
    """One axis' overlap in pixels: int = pixels in [0, tile), float = ratio in [0, 1)."""
    if is_int(value):
        if not 0 <= value < tile:
            raise ValueError(f"overlap: expected pixels in [0, {tile}) for a {tile}-px tile, got {value!r}")
        return int(value)
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        ratio = float(value)
        if not 0.0 <= ratio < 1.0:  # also rejects NaN
            raise ValueError(f"overlap: expected a float in [0, 1), got {value!r}")
        return int(math.floor(ratio * tile))
    raise ValueError(f"overlap: expected a float ratio in [0, 1) or int pixels, got {value!r}")


def overlap_pixels(tile_size: SizeArg = 640, overlap: OverlapArg = 0.2) -> Tuple[int, int]:
    """Overlap between neighbouring tiles in pixels, ``(overlap_y, overlap_x)``.

    Args:
        tile_size: tile side in pixels, or ``(tile_h, tile_w)``.
        overlap: a float is a ratio in ``[0, 1)`` of the tile side (``floor(ratio * tile)`` pixels); an int is
            a number of pixels in ``[0, tile)``; a pair ``(overlap_y, overlap_x)`` gives each axis its own value.

    Returns:
        ``(overlap_y, overlap_x)`` in pixels; the grid step is ``tile - overlap`` on each axis.
    """
    th, tw = _tile_hw(tile_size)
    if isinstance(overlap, (tuple, list)):
        if len(overlap) != 2:
            raise ValueError(f"overlap: expected a number or an (overlap_y, overlap_x) pair, got {overlap!r}")
        oy, ox = overlap
    else:
        oy = ox = overlap
    return _overlap_1d(oy, th), _overlap_1d(ox, tw)


def _axis_starts(length: int, tile: int, overlap_px: int) -> List[int]:
    """Tile start coordinates along one axis (see the module docstring)."""
    if length <= tile:
        return [0]
    step = tile - overlap_px
    n = 1 + -(-(length - tile) // step)  # 1 + ceil((L - tile) / step), in exact integer arithmetic
    return [i * step for i in range(n - 1)] + [length - tile]


def _axis_count(length: int, tile: int, overlap_px: int) -> int:
    if length <= tile:
        return 1
    return 1 + -(-(length - tile) // (tile - overlap_px))


def grid_shape(height: int, width: int, tile_size: SizeArg = 640, overlap: OverlapArg = 0.2) -> Tuple[int, int]:
    """Number of tile rows and columns, ``(rows, cols)``, without building the grid.

    Args: as :func:`tile_grid`.
    """
    height = check_positive_int("height", height)
    width = check_positive_int("width", width)
    th, tw = _tile_hw(tile_size)
    oy, ox = overlap_pixels((th, tw), overlap)
    return _axis_count(height, th, oy), _axis_count(width, tw, ox)


#: Tile stretch of `maritime-sod detect` / `track` (`SlicedDetector(max_stretch=...)`, re-exported as
#: `maritime_sod.models.pipeline.DEFAULT_MAX_STRETCH`) and of the DSS policies' tile counts: tiles may grow by a
#: quarter where that saves a row or column. DSS sizes are on the tile ladder in width but not in height (a
#: 1152 x 648 frame is 2 x 2 fixed tiles, 2 fitted ones); chosen on the benchmark's validation seeds, see the
#: README's "Fitted tiles".
DEFAULT_MAX_STRETCH: float = 0.25


def count_tiles(height: int, width: int, tile_size: SizeArg = 640, overlap: OverlapArg = 0.2,
                max_stretch: float = 0.0, max_tile_side: Optional[int] = None) -> int:
    """Number of tiles of :func:`tile_grid` (``rows * cols``), computed without allocating anything.

    Args: as :func:`tile_grid`; with `max_stretch` > 0 the count of the grid cut with the tile size of
    :func:`fit_tile_size` (what `SlicedDetector(max_stretch=...)` runs), with `max_tile_side` that of
    :func:`cover_tile_size` (`SlicedDetector(max_tile_side=...)`; the two exclude each other).
    """
    if max_stretch or max_tile_side is not None:
        size = planned_tile_size(height, width, tile_size, overlap, max_stretch, max_tile_side)
        tile_size, overlap = size, overlap_pixels(tile_size, overlap)
    rows, cols = grid_shape(height, width, tile_size, overlap)
    return rows * cols


def check_tile_count(height: int, width: int, tile_size: SizeArg = 640, overlap: OverlapArg = 0.2,
                     max_tiles: Optional[int] = DEFAULT_MAX_TILES) -> int:
    """Number of tiles of an `height` x `width` image, refused when above `max_tiles`.

    Args:
        height, width, tile_size, overlap: as `tile_grid`.
        max_tiles: the cap (default `DEFAULT_MAX_TILES`); `None`: no cap.

    Returns:
        The tile count (`rows * cols`).

    Raises:
        TileLimitError: more than `max_tiles` tiles; the message names the tile size, the overlap, the step and
            the count, e.g. `overlap=0.99` on a 3840 x 2160 frame (step 7 px: about 100,000 tiles).
    """
    max_tiles = check_positive_int("max_tiles", max_tiles, allow_none=True, what="a positive int or None")
    rows, cols = grid_shape(height, width, tile_size, overlap)
    n = rows * cols
    if max_tiles is not None and n > max_tiles:
        th, tw = _tile_hw(tile_size)
        oy, ox = overlap_pixels((th, tw), overlap)
        size = f"{th}" if th == tw else f"{th}x{tw}"
        step = f"{th - oy}" if (th - oy) == (tw - ox) else f"{th - oy}x{tw - ox}"
        exc = TileLimitError(
            f"tile_size {size} with overlap {overlap!r} (a step of {step} px) cuts a {width}x{height} image into "
            f"{n:,} tiles ({rows} x {cols}), more than max_tiles={max_tiles:,}: use a larger tile size or a "
            "smaller overlap"
        )
        exc.count, exc.rows, exc.cols, exc.step, exc.max_tiles = n, rows, cols, step, max_tiles
        exc.height, exc.width = height, width
        raise exc
    return n


def _checked_frame(height: int, width: int, tile_size: SizeArg, overlap: OverlapArg
                   ) -> Tuple[int, int, Tuple[int, int], Tuple[int, int]]:
    """`(height, width, (tile_h, tile_w), (overlap_y, overlap_x))`, checked (the errors name the argument)."""
    height = check_positive_int("height", height)
    width = check_positive_int("width", width)
    th, tw = _tile_hw(tile_size)
    return height, width, (th, tw), overlap_pixels((th, tw), overlap)


def _fit_axis(length: int, tile: int, overlap_px: int, longest: int) -> int:
    """Tile side along one axis for :func:`fit_tile_size` (arguments checked there)."""
    n = _axis_count(length, tile, overlap_px)
    if n < 2:
        return tile
    # n - 1 tiles that overlap by at least `overlap_px`: (n - 1) * side - (n - 2) * overlap_px >= length
    side = length if n == 2 else -(-(length + (n - 2) * overlap_px) // (n - 1))
    return side if side <= longest else tile


def fit_tile_size(height: int, width: int, tile_size: SizeArg = 640, overlap: OverlapArg = 0.2,
                  max_stretch: float = 0.0) -> Tuple[int, int]:
    """The tile size that saves a row or column of the fixed grid when tiles may grow by up to `max_stretch`.

    A fixed grid spends a whole row or column of tiles on a few pixels of remainder: a 1152 x 648 frame (the DSS
    size of a 4K frame at 30-60 m) has 2 x 2 tiles of 640 px at 20 % overlap, the two rows overlapping by 632 px.
    Per axis with `n` >= 2 fixed tiles, this gives the side with which `n - 1` tiles cover the axis at an overlap
    of at least the original `overlap_px`, `ceil((L + (n - 2) * overlap_px) / (n - 1))`, when that side is at
    most `floor(tile * (1 + max_stretch))`; otherwise (and on an axis of one tile) the tile side is kept. That
    1152 x 648 frame gets 648 x 640 tiles, one row (2 tiles, 0.83 MP of detector input instead of 1.64 MP).
    Cut the image with the returned size and the overlap in pixels (:func:`overlap_pixels` of the original
    tile): :func:`tile_grid` then gives one tile fewer along every stretched axis.

    Args:
        height, width: image size in pixels (> 0).
        tile_size: tile side, or `(tile_h, tile_w)`.
        overlap: as :func:`tile_grid`.
        max_stretch: how much a tile side may grow, as a share of it (>= 0; 0 keeps `tile_size`).

    Returns:
        `(tile_h, tile_w)`.
    """
    height, width, (th, tw), (oy, ox) = _checked_frame(height, width, tile_size, overlap)
    if isinstance(max_stretch, bool) or not isinstance(max_stretch, numbers.Real) or not max_stretch >= 0 \
            or not math.isfinite(max_stretch):
        raise ValueError(f"max_stretch: expected a finite number >= 0, got {max_stretch!r}")
    return (_fit_axis(height, th, oy, int(math.floor(th * (1.0 + max_stretch)))),
            _fit_axis(width, tw, ox, int(math.floor(tw * (1.0 + max_stretch)))))


def _cover_axis(length: int, tile: int, overlap_px: int, longest: int) -> int:
    """Tile side along one axis for :func:`cover_tile_size` (arguments checked there)."""
    if length <= tile:
        return tile
    if length <= longest:
        return length
    # the fewest k tiles of side <= longest overlapping by overlap_px: k * side - (k - 1) * overlap_px >= length
    k = -(-(length - overlap_px) // (longest - overlap_px))
    return max(tile, -(-(length + (k - 1) * overlap_px) // k))


def cover_tile_size(height: int, width: int, tile_size: SizeArg = 640, overlap: OverlapArg = 0.2,
                    max_tile_side: int = 1920) -> Tuple[int, int]:
    """The tile size that covers an image with the fewest tiles of at most `max_tile_side` px a side.

    A fully convolutional detector finds the same objects in one large input as in the tiles cut from it (away
    from the tiles' edges), and every pixel of an overlap is computed twice: on this project's CPU the descent
    benchmark's native 1080 x 1920 frames take 629-697 ms in one input against 1,166-1,339 ms in six fitted 640 px
    tiles (`benchmarks/results/descent_max_tile_side_1920.json` against `descent_only_fitted_tiles.json`, the
    dss_v2 rows above 70 m). Tiles then only bound the memory of one model input. Per axis of length `L` (tile
    side `t`, overlap `o` px of the original tile, :func:`overlap_pixels`): `t` when `L <= t` (one tile, padded as the fixed grid pads); `L` when
    `t < L <= max_tile_side` (one tile, the whole axis); else the side `ceil((L + (k - 1) * o) / k)` of the fewest
    `k = ceil((L - o) / (max_tile_side - o))` tiles that overlap by at least `o`, never below `t`. A 1080 x 1920
    frame with `max_tile_side=1920` is one 1080 x 1920 tile; a 2160 x 3840 one 2 x 3 tiles of 1144 x 1366 (28 fitted 640 px
    tiles). Cut the image with the returned size and the overlap in pixels: :func:`tile_grid` then gives at most
    those `k` tiles per axis.

    Args:
        height, width: image size in pixels (> 0).
        tile_size: the tile side, or `(tile_h, tile_w)`: the smallest tile (a shorter axis is padded to it).
        overlap: as :func:`tile_grid`.
        max_tile_side: the longest tile side in pixels (an int >= the tile's sides).

    Returns:
        `(tile_h, tile_w)`.
    """
    height, width, (th, tw), (oy, ox) = _checked_frame(height, width, tile_size, overlap)
    if not is_int(max_tile_side) or max_tile_side < max(th, tw):
        raise ValueError(f"max_tile_side: expected an int >= the tile side {max(th, tw)}, got {max_tile_side!r}")
    return _cover_axis(height, th, oy, int(max_tile_side)), _cover_axis(width, tw, ox, int(max_tile_side))


def planned_tile_size(height: int, width: int, tile_size: SizeArg = 640, overlap: OverlapArg = 0.2,
                      max_stretch: float = 0.0, max_tile_side: Optional[int] = None) -> Tuple[int, int]:
    """The tile size a frame is cut with: :func:`cover_tile_size` with `max_tile_side`, :func:`fit_tile_size` with
    `max_stretch` > 0, else `tile_size` (as `(tile_h, tile_w)`); cut with the overlap in pixels of `tile_size`.
    `max_tile_side` and `max_stretch` > 0 are two ways of fitting tiles and exclude each other (ValueError)."""
    if max_tile_side is not None:
        if max_stretch:
            raise ValueError(f"max_tile_side: expected max_stretch=0 with it (two ways of fitting tiles), got "
                             f"max_stretch={max_stretch!r}")
        return cover_tile_size(height, width, tile_size, overlap, max_tile_side)
    if max_stretch:
        return fit_tile_size(height, width, tile_size, overlap, max_stretch)
    return _checked_frame(height, width, tile_size, overlap)[2]


def tile_grid(
    height: int,
    width: int,
    tile_size: SizeArg = 640,
    overlap: OverlapArg = 0.2,
    device: Optional[Union[str, torch.device]] = None,
    max_tiles: Optional[int] = DEFAULT_MAX_TILES,
) -> Tensor:
    """Tile windows of an image.

    Args:
        height: image height in pixels (> 0).
        width: image width in pixels (> 0).
        tile_size: tile side, or ``(tile_h, tile_w)`` for rectangular tiles.
        overlap: float ratio in ``[0, 1)``, int pixels, or an ``(overlap_y, overlap_x)`` pair
            (see :func:`overlap_pixels`).
        device: device of the returned tensor (default CPU).
        max_tiles: refuse grids of more tiles than this (default `DEFAULT_MAX_TILES`; `None`: no cap),
            checked before anything is allocated.

    Returns:
        LongTensor[N, 4]: x1, y1, x2, y2 of every tile, row-major; ``x2 - x1 == tile_w`` and
        ``y2 - y1 == tile_h`` always (a window extends beyond an image axis shorter than the tile).

    Raises:
        TileLimitError: more than `max_tiles` tiles (see `check_tile_count`).
    """
    height = check_positive_int("height", height)
    width = check_positive_int("width", width)
    th, tw = _tile_hw(tile_size)
    oy, ox = overlap_pixels((th, tw), overlap)
    check_tile_count(height, width, (th, tw), overlap, max_tiles)
    ys = torch.tensor(_axis_starts(height, th, oy), dtype=torch.int64, device=device)
    xs = torch.tensor(_axis_starts(width, tw, ox), dtype=torch.int64, device=device)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    gx = gx.reshape(-1)
    gy = gy.reshape(-1)
    return torch.stack((gx, gy, gx + tw, gy + th), dim=1)


@dataclass
class TileBatch:
    """A chunk of tiles, ready for a detector.

    Attributes:
        tiles (Tensor[n, C, tile_h, tile_w]): the pixels, same dtype and device as the input images.
        offsets (Tensor[n, 2]): float32 ``(x, y)`` of each tile's top-left corner in its image; add it to
            tile-local boxes with :func:`shift_boxes`.
        image_index (LongTensor[n]): which input image each tile comes from.
        windows (LongTensor[n, 4]): x1, y1, x2, y2 of each tile in its image (as :func:`tile_grid`).
    """

    tiles: Tensor
    offsets: Tensor
    image_index: Tensor
    windows: Tensor

    def __len__(self) -> int:
        return int(self.tiles.shape[0])


def _as_image_list(images) -> List[Tensor]:
    """Validate ``images`` and return a list of (C, H, W) tensors (views, no copies)."""
    if isinstance(images, Tensor):
        if images.ndim == 3:
            imgs = [images]
        elif images.ndim == 4:
            imgs = list(images.unbind(0))
        else:
            raise ValueError(
                f"images: expected a Tensor[C, H, W], a Tensor[B, C, H, W] or a list of Tensor[C, H, W], "
                f"got a tensor of shape {tuple(images.shape)}"
            )
        first = images
    elif isinstance(images, (list, tuple)):
        imgs = list(images)
        for i, img in enumerate(imgs):
            if not isinstance(img, Tensor) or img.ndim != 3:
                what = tuple(img.shape) if isinstance(img, Tensor) else type(img).__name__
                raise ValueError(f"images[{i}]: expected a Tensor[C, H, W], got {what}")
        first = imgs[0] if imgs else None
    else:
        raise ValueError(
            f"images: expected a Tensor[C, H, W], a Tensor[B, C, H, W] or a list of Tensor[C, H, W], "
            f"got {type(images).__name__}"
        )
    if first is not None and (first.dtype == torch.bool or first.is_complex()):
        raise ValueError(f"images: expected a floating or integer dtype, got {first.dtype}")
    for i, img in enumerate(imgs):
        if img.shape[1] == 0 or img.shape[2] == 0:
            raise ValueError(f"images[{i}]: expected a non-empty image, got shape {tuple(img.shape)}")
        if i and (img.dtype != imgs[0].dtype or img.device != imgs[0].device or img.shape[0] != imgs[0].shape[0]):
            raise ValueError(
                f"images[{i}]: expected the channels, dtype and device of images[0] "
                f"({imgs[0].shape[0]}, {imgs[0].dtype}, {imgs[0].device}), "
                f"got ({img.shape[0]}, {img.dtype}, {img.device})"
            )
    return imgs


def _padded(image: Tensor, th: int, tw: int, pad_value: Union[float, str]) -> Tensor:
    """``image`` grown at the bottom/right to at least (th, tw) (a copy only when it is smaller)."""
    c, h, w = image.shape
    if h >= th and w >= tw:
        return image
    out = image.new_empty((c, max(h, th), max(w, tw)))
    if pad_value == "mean":
        fill = image.float().mean(dim=(1, 2))
        if not image.is_floating_point():
            fill = fill.round()
        out.copy_(fill.to(image.dtype)[:, None, None].expand_as(out))
    else:
        out.fill_(pad_value)
    out[:, :h, :w] = image
    return out


def _window_view(source: Tensor, th: int, tw: int) -> Tensor:
    """Zero-copy view ``V[p] = source[:, y:y+th, x:x+tw]`` for ``p = y * stride_h + x * stride_w``.

    Every possible tile position is one index of the first dimension, so one ``index_select`` gathers any set
    of tiles (regular or not, e.g. the last tile shifted back to the border) in a single kernel.
    """
    c, h, w = source.shape
    sc, sh, sw = source.stride()
    length = (h - th) * sh + (w - tw) * sw + 1
    return source.as_strided((length, c, th, tw), (1, sc, sh, sw), source.storage_offset())


def gather_windows(
    image: Tensor,
    windows: Tensor,
    out: Optional[Tensor] = None,
    pad_value: Union[float, str] = 0.0,
) -> Tensor:
    """Gather equally sized windows of one image into one tensor with one ``index_select`` (no Python loop).

    The engine of `iter_tile_batches`, for any set of windows (regular tiles or planned crops). As tiles, windows
    lie inside the image, except on an axis where the image is smaller than a window: there they start at 0 and
    read `pad_value` beyond the image (0.0, black, or ``"mean"``).

    Args:
        image (Tensor[C, H, W]): any dtype, any device.
        windows (LongTensor[n, 4]): x1, y1, x2, y2, all of one size ``(th, tw)`` (``x2 - x1 == tw``,
            ``y2 - y1 == th``), inside ``[0, max(W, tw)] x [0, max(H, th)]``; checked when on the CPU (planners
            build them there), used as given on another device.
        out (Tensor[n, C, th, tw] | None): written in place when given (inference only: ``out=`` kernels record
            no autograd graph), else a new tensor is returned.
        pad_value: fill beyond the image (a number or ``"mean"``).

    Returns:
        Tensor[n, C, th, tw] in the image's dtype (or `out`'s), on the image's device.
    """
    if not isinstance(image, Tensor) or image.ndim != 3:
        raise ValueError(f"image: expected a Tensor[C, H, W], got {getattr(image, 'shape', type(image).__name__)}")
    if not isinstance(windows, Tensor) or windows.ndim != 2 or windows.shape[1] != 4:
        what = tuple(windows.shape) if isinstance(windows, Tensor) else type(windows).__name__
        raise ValueError(f"windows: expected a LongTensor[n, 4], got {what}")
    c = image.shape[0]
    if windows.shape[0] == 0:
        return image.new_empty((0, c, 0, 0)) if out is None else out
    th = int(windows[0, 3] - windows[0, 1])
    tw = int(windows[0, 2] - windows[0, 0])
    if th <= 0 or tw <= 0:
        raise ValueError(f"windows: expected windows of positive size, got {windows[0].tolist()}")
    h, w = int(image.shape[1]), int(image.shape[2])
    if windows.device.type == "cpu":
        size = torch.tensor([tw, th])
        lo, hi = windows[:, :2], windows[:, 2:]
        inside = (lo >= 0).all(1) & (hi <= torch.tensor([max(w, tw), max(h, th)])).all(1) & (hi - lo == size).all(1)
        if not bool(inside.all()):
            row = int((~inside).nonzero()[0, 0])
            raise ValueError(f"windows: expected {th}x{tw} windows inside the {h}x{w} image (or starting at 0 where it "
                             f"is smaller), got row {row} = {windows[row].tolist()}")
    source = _padded(image, th, tw, pad_value)
    sh, sw = source.stride()[1:]
    lin = (windows[:, 1] * sh + windows[:, 0] * sw).to(image.device)
    view = _window_view(source, th, tw)
    if out is None:
        return torch.index_select(view, 0, lin)
    torch.index_select(view, 0, lin, out=out)
    return out


def iter_tile_batches(
    images: Union[Tensor, Sequence[Tensor]],
    tile_size: SizeArg = 640,
    overlap: OverlapArg = 0.2,
    batch_size: int = 8,
    pad_value: Union[float, str] = 0.0,
    *,
    buffer: Optional[Tensor] = None,
    max_tiles: Optional[int] = DEFAULT_MAX_TILES,
) -> Iterator[TileBatch]:
    """Cut images into tiles and yield them in batches of at most ``batch_size`` tiles.

    Tiles are taken image by image, each image's tiles in :func:`tile_grid` order; a batch may hold tiles of
    consecutive images (``image_index`` says which). Each batch is gathered by one ``index_select`` per image
    it touches from a zero-copy strided view of that image (no per-tile Python copies), on the images' device.
    Memory is bounded by one batch (``batch_size * C * tile_h * tile_w`` elements) plus, for an image smaller
    than a tile on some axis, one padded copy of that image (at most one tile row or column larger).

    Args:
        images: a Tensor[C, H, W], a Tensor[B, C, H, W] (images of one size) or a list of Tensor[C, H, W]
            (sizes may differ; channels, dtype and device must agree). Floating or integer dtype.
        tile_size: tile side, or ``(tile_h, tile_w)``.
        overlap: ratio in ``[0, 1)``, int pixels, or an ``(overlap_y, overlap_x)`` pair (see :func:`tile_grid`).
        batch_size: maximum number of tiles per batch (> 0).
        pad_value: fill of the part of a tile beyond an image smaller than the tile: a number (default 0.0,
            black) or ``"mean"`` (the image's per-channel mean).
        buffer: optional preallocated Tensor[>= batch_size, C, tile_h, tile_w] (dtype and device of the images)
            that every batch is written into, reusable across calls, instead of a fresh tensor per batch. On
            CPU this avoids the page faults of first touching fresh memory for each batch (large batches of
            float tiles are then several times faster), but each batch's ``tiles`` (a view of ``buffer``) are
            overwritten by the next batch: consume (or clone) a batch before advancing the iterator. For
            inference only (``out=`` kernels record no autograd graph); without a buffer, gradients flow from
            the tiles back to images that require grad.
        max_tiles: most tiles per image (default `DEFAULT_MAX_TILES`; `None`: no cap).

    Raises:
        ValueError: at the call (not at the first ``next``) for a bad argument.

    Yields:
        :class:`TileBatch` with ``tiles`` (n, C, tile_h, tile_w), ``offsets`` (n, 2) float32 (x, y),
        ``image_index`` (n,) and ``windows`` (n, 4), all on the images' device.
    """
    imgs = _as_image_list(images)
    th, tw = _tile_hw(tile_size)
    oy, ox = overlap_pixels((th, tw), overlap)
    check_int("batch_size", batch_size, minimum=1, what="a positive int")
    if isinstance(pad_value, str):
        if pad_value != "mean":
            raise ValueError(f"pad_value: expected a number or 'mean', got {pad_value!r}")
    elif isinstance(pad_value, bool) or not isinstance(pad_value, numbers.Real) or not math.isfinite(pad_value):
        raise ValueError(f"pad_value: expected a finite number or 'mean', got {pad_value!r}")
    if not imgs:
        return iter(())
    device = imgs[0].device
    channels = imgs[0].shape[0]
    if buffer is not None:
        want = (channels, th, tw)
        if (
            not isinstance(buffer, Tensor)
            or buffer.ndim != 4
            or tuple(buffer.shape[1:]) != want
            or buffer.shape[0] < batch_size
            or buffer.dtype != imgs[0].dtype
            or buffer.device != device
        ):
            what = (
                f"{tuple(buffer.shape)} {buffer.dtype} on {buffer.device}"
                if isinstance(buffer, Tensor)
                else type(buffer).__name__
            )
            raise ValueError(
                f"buffer: expected a Tensor[>= {batch_size}, {channels}, {th}, {tw}] {imgs[0].dtype} on {device}, "
                f"got {what}"
            )

    # Host-side plan from Python ints only (image sizes are known on the host): no device sync.
    windows_list: List[Tensor] = []
    counts: List[int] = []
    max_tiles = check_positive_int("max_tiles", max_tiles, allow_none=True, what="a positive int or None")
    for img in imgs:  # every image's count is checked before any grid is built
        check_tile_count(int(img.shape[1]), int(img.shape[2]), (th, tw), overlap, max_tiles)
    for img in imgs:
        win = tile_grid(img.shape[1], img.shape[2], (th, tw), (oy, ox), device=device, max_tiles=None)
        windows_list.append(win)
        counts.append(int(win.shape[0]))
    windows = torch.cat(windows_list)
    image_index = torch.repeat_interleave(
        torch.arange(len(imgs), device=device), torch.tensor(counts, device=device), output_size=sum(counts)
    )
    starts = [0]
    for n in counts:
        starts.append(starts[-1] + n)
    return _generate_batches(imgs, windows_list, windows, image_index, starts, (th, tw), batch_size, pad_value, buffer)


def _generate_batches(
    imgs: List[Tensor],
    windows_list: List[Tensor],
    windows: Tensor,
    image_index: Tensor,
    starts: List[int],
    tile_hw: Tuple[int, int],
    batch_size: int,
    pad_value: Union[float, str],
    buffer: Optional[Tensor],
) -> Iterator[TileBatch]:
    """The generator behind :func:`iter_tile_batches` (inputs validated, plan computed)."""
    th, tw = tile_hw
    channels = imgs[0].shape[0]
    offsets = windows[:, :2].to(torch.float32)
    differentiable = torch.is_grad_enabled() and any(img.requires_grad for img in imgs)
    total = starts[-1]
    cached: Tuple[int, Optional[Tensor], Optional[Tensor]] = (-1, None, None)  # (image, view, linear offsets)
    g0 = 0
    image = 0
    while g0 < total:
        g1 = min(g0 + batch_size, total)
        n = g1 - g0
        if buffer is not None:
            out = buffer[:n]
        elif differentiable:
            parts: List[Tensor] = []
        else:
            out = imgs[0].new_empty((n, channels, th, tw))
        k = g0
        while k < g1:
            while starts[image + 1] <= k:
                image += 1
            if cached[0] != image:
                source = _padded(imgs[image], th, tw, pad_value)
                sh, sw = source.stride()[1:]
                win = windows_list[image]
                cached = (image, _window_view(source, th, tw), win[:, 1] * sh + win[:, 0] * sw)
            seg_end = min(g1, starts[image + 1])
            local = cached[2][k - starts[image] : seg_end - starts[image]]
            if buffer is None and differentiable:  # out= kernels do not record autograd
                parts.append(torch.index_select(cached[1], 0, local))
            else:
                torch.index_select(cached[1], 0, local, out=out[k - g0 : seg_end - g0])
            k = seg_end
        if buffer is None and differentiable:
            out = torch.cat(parts) if len(parts) > 1 else parts[0]
        yield TileBatch(
            tiles=out,
            offsets=offsets[g0:g1],
            image_index=image_index[g0:g1],
            windows=windows[g0:g1],
        )
        g0 = g1


@dataclass
class TileViews:
    """A chunk of tiles as zero-copy views of their images (see :func:`iter_tile_views`).

    Attributes:
        tiles (list of Tensor[C, h, w]): views ``image[:, y1:y2, x1:x2]`` (no pixels copied); ``h <= tile_h`` and
            ``w <= tile_w``, smaller only where the image itself is smaller than a tile.
        offsets (Tensor[n, 2]): float32 ``(x, y)`` of each tile's top-left corner in its image.
        image_index (LongTensor[n]): which input image each tile comes from.
        windows (LongTensor[n, 4]): x1, y1, x2, y2 of each view in its image (:func:`tile_grid` clipped to the
            image, so exactly the pixels of the view).
    """

    tiles: List[Tensor]
    offsets: Tensor
    image_index: Tensor
    windows: Tensor

    def __len__(self) -> int:
        return len(self.tiles)


def iter_tile_views(
    images: Union[Tensor, Sequence[Tensor]],
    tile_size: SizeArg = 640,
    overlap: OverlapArg = 0.2,
    batch_size: int = 8,
    max_tiles: Optional[int] = DEFAULT_MAX_TILES,
) -> Iterator[TileViews]:
    """The tiles of :func:`iter_tile_batches` as lists of zero-copy views, in the same order and batches.

    For models that take a list of images (torchvision's detection interface) and copy their inputs anyway
    (normalisation, batching), gathering the tiles into a new tensor first is pure overhead: on a 3840 x 2160
    float image the gather costs tens to hundreds of milliseconds on a CPU, the views nothing. Tiles of an image
    smaller than a tile are not padded: the view is the whole image along that axis.

    Args:
        images: a Tensor[C, H, W], a Tensor[B, C, H, W] or a list of Tensor[C, H, W] (sizes may differ;
            channels, dtype and device must agree).
        tile_size: tile side, or ``(tile_h, tile_w)``.
        overlap: ratio in ``[0, 1)``, int pixels, or an ``(overlap_y, overlap_x)`` pair (see :func:`tile_grid`).
        batch_size: maximum number of tiles per batch (> 0).
        max_tiles: most tiles per image (default `DEFAULT_MAX_TILES`; `None`: no cap).

    Raises:
        ValueError: at the call for a bad argument; `TileLimitError` for more than `max_tiles` tiles.

    Yields:
        :class:`TileViews`; ``offsets``, ``image_index`` and ``windows`` are on the images' device (computed from
        the host-side image sizes: no device synchronisation).
    """
    imgs = _as_image_list(images)
    th, tw = _tile_hw(tile_size)
    oy, ox = overlap_pixels((th, tw), overlap)
    check_int("batch_size", batch_size, minimum=1, what="a positive int")
    max_tiles = check_positive_int("max_tiles", max_tiles, allow_none=True, what="a positive int or None")
    for img in imgs:  # every image's count is checked before any plan is built
        check_tile_count(int(img.shape[1]), int(img.shape[2]), (th, tw), overlap, max_tiles)
    plan: List[Tuple[int, int, int, int, int]] = []  # (image, x1, y1, x2, y2), windows clipped to the image
    for i, img in enumerate(imgs):
        h, w = int(img.shape[1]), int(img.shape[2])
        for y in _axis_starts(h, th, oy):
            for x in _axis_starts(w, tw, ox):
                plan.append((i, x, y, min(x + tw, w), min(y + th, h)))
    if not plan:
        return iter(())
    device = imgs[0].device
    table = torch.tensor(plan, dtype=torch.int64, device=device)
    return _generate_views(imgs, plan, table, batch_size)


def _generate_views(imgs: List[Tensor], plan: List[Tuple[int, int, int, int, int]], table: Tensor,
                    batch_size: int) -> Iterator[TileViews]:
    """The generator behind :func:`iter_tile_views` (inputs validated, plan computed)."""
    offsets = table[:, 1:3].to(torch.float32)
    for g0 in range(0, len(plan), batch_size):
        g1 = min(g0 + batch_size, len(plan))
        views = [imgs[i][:, y1:y2, x1:x2] for i, x1, y1, x2, y2 in plan[g0:g1]]
        yield TileViews(tiles=views, offsets=offsets[g0:g1], image_index=table[g0:g1, 0], windows=table[g0:g1, 1:])


def shift_boxes(boxes: Tensor, offsets: Tensor) -> Tensor:
    """Move tile-local boxes into image coordinates.

    Args:
        boxes (Tensor[..., 4]): x1, y1, x2, y2 relative to a tile.
        offsets (Tensor[..., 2]): ``(x, y)`` of the tile's top-left corner (``TileBatch.offsets``), one row per
            box or any shape broadcastable against ``boxes[..., :2]`` (e.g. a single ``(2,)`` offset).

    Returns:
        Tensor[..., 4]: ``boxes + (x, y, x, y)``, in the dtype of ``boxes``.
    """
    if not isinstance(boxes, Tensor) or boxes.ndim == 0 or boxes.shape[-1] != 4:
        what = tuple(boxes.shape) if isinstance(boxes, Tensor) else type(boxes).__name__
        raise ValueError(f"boxes: expected a Tensor[..., 4], got {what}")
    if not isinstance(offsets, Tensor) or offsets.ndim == 0 or offsets.shape[-1] != 2:
        what = tuple(offsets.shape) if isinstance(offsets, Tensor) else type(offsets).__name__
        raise ValueError(f"offsets: expected a Tensor[..., 2] of (x, y), got {what}")
    if not boxes.is_floating_point():
        raise ValueError(f"boxes: expected a floating dtype, got {boxes.dtype}")
    offsets = offsets.to(boxes.dtype)
    return boxes + torch.cat((offsets, offsets), dim=-1)
