"""The tile-count cap of maritime_sod/tiling/grid.py (max_tiles, TileLimitError)."""
import pytest
import torch

from maritime_sod.tiling.grid import (DEFAULT_MAX_TILES, TileLimitError, check_tile_count, iter_tile_batches,
                                      iter_tile_views, tile_grid)


def test_default_cap_is_ten_thousand():
    assert DEFAULT_MAX_TILES == 10_000


def test_overlap_099_on_a_4k_frame_is_refused_naming_size_and_overlap():
    # 640 px tiles, overlap floor(0.99 * 640) = 633 px: step 7; cols 1 + ceil(3200 / 7) = 459, rows 1 + ceil(1520 / 7)
    # = 219, 100,521 tiles.
    with pytest.raises(TileLimitError, match=r"tile_size 640 with overlap 0\.99 \(a step of 7 px\).*100,521 tiles "
                                             r"\(219 x 459\).*max_tiles=10,000"):
        tile_grid(2160, 3840, 640, 0.99)
    assert issubclass(TileLimitError, ValueError)


def test_tile_size_one_is_refused_before_allocating():
    with pytest.raises(TileLimitError, match="8,294,400 tiles"):
        tile_grid(2160, 3840, 1, 0)


def test_cap_boundary_and_none():
    # 100 x 100 tiles of 1 px: exactly 10,000 is allowed, 10,001 (100 x 101) is not
    assert tile_grid(100, 100, 1, 0).shape == (10_000, 4)
    with pytest.raises(TileLimitError):
        tile_grid(100, 101, 1, 0)
    assert tile_grid(100, 101, 1, 0, max_tiles=None).shape == (10_100, 4)
    assert check_tile_count(10, 10, 5, 0, max_tiles=4) == 4
    with pytest.raises(TileLimitError, match="max_tiles=3"):
        check_tile_count(10, 10, 5, 0, max_tiles=3)


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, "10"])
def test_bad_max_tiles(bad):
    with pytest.raises(ValueError, match="max_tiles: expected a positive int or None"):
        tile_grid(10, 10, 5, 0, max_tiles=bad)


def test_slicers_check_every_image_at_the_call():
    small, big = torch.zeros(3, 20, 20), torch.zeros(3, 40, 40)
    # 40 x 40 with 10 px tiles and no overlap: 16 tiles
    with pytest.raises(TileLimitError, match="16 tiles"):
        iter_tile_views([small, big], 10, 0, max_tiles=15)
    with pytest.raises(TileLimitError, match="16 tiles"):
        iter_tile_batches([small, big], 10, 0, max_tiles=15)
    assert sum(len(b) for b in iter_tile_views([small, big], 10, 0, max_tiles=16)) == 4 + 16


def test_overlap_of_one_or_more_is_refused():
    with pytest.raises(ValueError, match=r"overlap: expected a float in \[0, 1\), got 1\.0"):
        tile_grid(100, 100, 10, 1.0)
    with pytest.raises(ValueError, match=r"overlap: expected pixels in \[0, 10\)"):
        tile_grid(100, 100, 10, 10)
