"""Tests of `maritime_sod.tiling.grid.fit_tile_size`: tiles that grow to save a row or column of the grid."""
import random

import pytest
import torch

from maritime_sod.tiling.grid import count_tiles, fit_tile_size, grid_shape, overlap_pixels, tile_grid


# --------------------------------------------------------------------------------------------- worked examples
# 640 px tiles at 20 % overlap: overlap 128 px, step 512 px.
@pytest.mark.parametrize(
    "height,width,stretch,expected",
    [
        # 1152 x 648 (DSS v2 for a 4K frame at 30-60 m): 648 rows need 2 tiles of 640 but 1 of 648 (8 px = 1.25 %);
        # 1152 = 640 + 512 is on the tile ladder, no stretch saves a column (1 tile would be 1152 px).
        (648, 1152, 0.25, (648, 640)),
        # the same frame without stretch: the fixed grid.
        (648, 1152, 0.0, (640, 640)),
        # 2816 rows: fixed 1 + ceil(2176 / 512) = 6 tiles; 5 need ceil((2816 + 4 * 128) / 5) = 666 <=
        # floor(640 * 1.25) = 800. 4224 columns: fixed 1 + ceil(3584 / 512) = 8; 7 need ceil((4224 + 6 * 128) / 7)
        # = 714 <= 800.
        (2816, 4224, 0.25, (666, 714)),
        # at 5 % (longest 672) only the columns' 714 is too long: 666 rows, 640 columns.
        (2816, 4224, 0.05, (666, 640)),
        # 864 rows (multispectral at DSS v2): 1 tile would be 864 > 800 at 25 %; 864 <= 864 at 35 %.
        (864, 1152, 0.25, (640, 640)),
        (864, 1152, 0.35, (864, 640)),
        # an image smaller than a tile keeps the tile (the view is the image itself).
        (360, 640, 0.5, (640, 640)),
    ],
)
def test_worked_examples(height, width, stretch, expected):
    assert fit_tile_size(height, width, 640, 0.2, stretch) == expected


def test_fewer_tiles_with_the_fitted_size_on_the_worked_examples():
    # 1152 x 648: 4 fixed tiles -> 2; 4224 x 2816: 8 x 6 = 48 -> 7 x 5 = 35.
    assert count_tiles(648, 1152, 640, 0.2) == 4
    assert count_tiles(648, 1152, fit_tile_size(648, 1152, 640, 0.2, 0.25), (128, 128)) == 2
    assert count_tiles(2816, 4224, 640, 0.2) == 48
    assert count_tiles(2816, 4224, fit_tile_size(2816, 4224, 640, 0.2, 0.25), (128, 128)) == 35


def test_rectangular_tiles_and_pixel_overlap():
    # tile 512 x 640 with overlap 100 px: rows 1100 -> fixed 1 + ceil((1100 - 512) / 412) = 3; 2 tiles need
    # ceil((1100 + 100) / 2) = 600 <= floor(512 * 1.2) = 614. Columns 1100: fixed 1 + ceil(460 / 540) = 2; 1 tile
    # would be 1100 > 768: unchanged.
    assert fit_tile_size(1100, 1100, (512, 640), 100, 0.2) == (600, 640)


# --------------------------------------------------------------------------------------------- properties
def test_random_sizes_one_tile_fewer_per_stretched_axis_full_coverage_overlap_kept():
    rng = random.Random(0)
    for _ in range(300):
        h, w = rng.randint(1, 6000), rng.randint(1, 6000)
        tile = rng.choice([256, 512, 640])
        ratio = rng.choice([0.0, 0.1, 0.2, 0.3])
        stretch = rng.choice([0.0, 0.1, 0.25, 0.5, 1.0])
        th, tw = fit_tile_size(h, w, tile, ratio, stretch)
        oy, ox = overlap_pixels(tile, ratio)
        assert tile <= th <= int(tile * (1 + stretch)) and tile <= tw <= int(tile * (1 + stretch))
        rows, cols = grid_shape(h, w, tile, ratio)
        assert grid_shape(h, w, (th, tw), (oy, ox)) == (rows - (th > tile), cols - (tw > tile))
        grid = tile_grid(h, w, (th, tw), (oy, ox))
        cover = torch.zeros(h, dtype=torch.bool)  # every row and column is inside some tile
        cols = torch.zeros(w, dtype=torch.bool)
        for x1, y1, x2, y2 in grid.tolist():
            cover[y1:y2] = True
            cols[x1:x2] = True
        assert bool(cover.all()) and bool(cols.all())
        # neighbouring tiles still overlap by at least the original overlap in pixels
        ys = sorted(set(grid[:, 1].tolist()))
        xs = sorted(set(grid[:, 0].tolist()))
        assert all(b - a <= th - oy for a, b in zip(ys, ys[1:]))
        assert all(b - a <= tw - ox for a, b in zip(xs, xs[1:]))


# --------------------------------------------------------------------------------------------- errors
@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), "0.2", True, None])
def test_bad_max_stretch_names_the_argument(bad):
    with pytest.raises(ValueError, match="max_stretch"):
        fit_tile_size(100, 100, 640, 0.2, bad)


def test_bad_sizes_name_the_argument():
    with pytest.raises(ValueError, match="height"):
        fit_tile_size(0, 100)
    with pytest.raises(ValueError, match="overlap"):
        fit_tile_size(100, 100, 640, 1.5)
