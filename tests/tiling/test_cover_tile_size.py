"""Tests of `maritime_sod.tiling.grid.cover_tile_size` / `planned_tile_size`: the fewest tiles of at most
`max_tile_side` px that cover an image."""
import random

import pytest
import torch

from maritime_sod.tiling.grid import (count_tiles, cover_tile_size, fit_tile_size, grid_shape, overlap_pixels,
                                      planned_tile_size, tile_grid)


# --------------------------------------------------------------------------------------------- worked examples
# 640 px tiles at 20 % overlap: overlap 128 px.
@pytest.mark.parametrize(
    "height,width,max_tile_side,expected",
    [
        # a 1080p frame fits in one 1920 px tile: one input of the whole frame
        (1080, 1920, 1920, (1080, 1920)),
        # 4K: columns 3840 > 1920: k = ceil((3840 - 128) / (1920 - 128)) = ceil(2.07) = 3 tiles of
        # ceil((3840 + 2 * 128) / 3) = 1366; rows 2160: k = ceil(2032 / 1792) = 2 of ceil((2160 + 128) / 2) = 1144
        (2160, 3840, 1920, (1144, 1366)),
        # the DSS v2 size of a 4K frame at 30-60 m: one 648 x 1152 tile
        (648, 1152, 1920, (648, 1152)),
        # an axis shorter than the tile keeps the tile (padded, as the fixed grid): 360 rows -> 640
        (360, 640, 1920, (640, 640)),
        # max_tile_side = the tile: the fixed grid's tile, and 700 columns need ceil(572 / 512) = 2 tiles of
        # ceil((700 + 128) / 2) = 414 -> never below the tile: 640
        (640, 700, 640, (640, 640)),
        # 1000 columns at max_tile_side 800: k = ceil(872 / 672) = 2 tiles of ceil(1128 / 2) = 564 -> 640 (the tile)
        (640, 1000, 800, (640, 640)),
        # 2000 columns at max_tile_side 800: k = ceil(1872 / 672) = 3 of ceil(2256 / 3) = 752
        (640, 2000, 800, (640, 752)),
    ],
)
def test_worked_examples(height, width, max_tile_side, expected):
    assert cover_tile_size(height, width, 640, 0.2, max_tile_side) == expected


def test_tile_counts_of_the_worked_examples():
    # 1080 x 1920: 8 fixed tiles (2 x 4), 6 fitted at 25 %, 1 covering; 4K: 32 fixed, 28 fitted, 2 x 3 = 6
    assert count_tiles(1080, 1920, 640, 0.2) == 8
    assert count_tiles(1080, 1920, 640, 0.2, max_stretch=0.25) == 6
    assert count_tiles(1080, 1920, 640, 0.2, max_tile_side=1920) == 1
    assert count_tiles(2160, 3840, 640, 0.2) == 32
    assert count_tiles(2160, 3840, 640, 0.2, max_stretch=0.25) == 28
    assert count_tiles(2160, 3840, 640, 0.2, max_tile_side=1920) == 6


def test_planned_tile_size_picks_the_rule():
    assert planned_tile_size(1080, 1920, 640, 0.2) == (640, 640)
    assert planned_tile_size(1080, 1920, 640, 0.2, max_stretch=0.25) == fit_tile_size(1080, 1920, 640, 0.2, 0.25)
    assert planned_tile_size(1080, 1920, 640, 0.2, max_tile_side=1920) == (1080, 1920)
    assert planned_tile_size(100, 100, (512, 640)) == (512, 640)


# --------------------------------------------------------------------------------------------- properties
def test_random_sizes_fewest_tiles_full_coverage_overlap_kept():
    rng = random.Random(0)
    for _ in range(300):
        h, w = rng.randint(1, 8000), rng.randint(1, 8000)
        tile = rng.choice([256, 512, 640])
        ratio = rng.choice([0.0, 0.1, 0.2, 0.3])
        max_tile_side = rng.choice([tile, tile + 1, 2 * tile, 3 * tile, 5000])
        th, tw = cover_tile_size(h, w, tile, ratio, max_tile_side)
        oy, ox = overlap_pixels(tile, ratio)
        assert tile <= th <= max(tile, max_tile_side) and tile <= tw <= max(tile, max_tile_side)
        rows, cols = grid_shape(h, w, (th, tw), (oy, ox))
        # no fewer tiles of side <= max_tile_side can cover an axis with that overlap: k - 1 tiles reach at most
        # (k - 1) * max_tile_side - (k - 2) * overlap px
        for n, length, o in ((rows, h, oy), (cols, w, ox)):
            assert n == 1 or (n - 1) * max_tile_side - (n - 2) * o < length
            assert n <= grid_shape(length, length, tile, ratio)[0]  # never more than the fixed grid
        grid = tile_grid(h, w, (th, tw), (oy, ox))
        assert grid.shape[0] == rows * cols == count_tiles(h, w, tile, ratio, max_tile_side=max_tile_side)
        cover_y = torch.zeros(h, dtype=torch.bool)
        cover_x = torch.zeros(w, dtype=torch.bool)
        for x1, y1, x2, y2 in grid.tolist():
            cover_y[y1:y2] = True
            cover_x[x1:x2] = True
        assert bool(cover_y.all()) and bool(cover_x.all())
        ys = sorted(set(grid[:, 1].tolist()))
        xs = sorted(set(grid[:, 0].tolist()))
        assert all(b - a <= th - oy for a, b in zip(ys, ys[1:]))
        assert all(b - a <= tw - ox for a, b in zip(xs, xs[1:]))


# --------------------------------------------------------------------------------------------- errors
@pytest.mark.parametrize("bad", [639, 0, -5, 1920.0, "1920", True, None])
def test_bad_max_tile_side_names_the_argument(bad):
    with pytest.raises(ValueError, match=r"max_tile_side: expected an int >= the tile side 640, got"):
        cover_tile_size(100, 100, 640, 0.2, bad)


def test_max_tile_side_and_max_stretch_exclude_each_other():
    with pytest.raises(ValueError, match=r"max_tile_side: expected max_stretch=0 with it .*got max_stretch=0.25"):
        planned_tile_size(100, 100, 640, 0.2, max_stretch=0.25, max_tile_side=1920)
    with pytest.raises(ValueError, match="max_tile_side"):
        count_tiles(100, 100, 640, 0.2, max_stretch=0.25, max_tile_side=1920)


def test_bad_sizes_name_the_argument():
    with pytest.raises(ValueError, match="height"):
        cover_tile_size(0, 100)
    with pytest.raises(ValueError, match="width"):
        planned_tile_size(100, 0)
    with pytest.raises(ValueError, match="overlap"):
        planned_tile_size(100, 100, 640, 1.5)
