"""maritime_sod.commands._common.check_tile_fitting: the one check of --max-stretch / --max-tile-side that
detect, track and the benchmarks share."""
import math

import pytest

from maritime_sod.commands._common import check_tile_fitting


@pytest.mark.parametrize("stretch, side, tile", [(None, None, 640), (0.25, None, 640), (0.0, None, 640),
                                                 (None, 640, 640), (None, 1920, 640), (0.0, 1920, 640),
                                                 (None, 2048, 2048)])
def test_accepted(stretch, side, tile):
    assert check_tile_fitting(stretch, side, tile) is None


@pytest.mark.parametrize("stretch, side, tile, label, message", [
    (-0.1, None, 640, "the tile size", "--max-stretch: expected a share >= 0 (e.g. 0.25), got -0.1"),
    (math.nan, None, 640, "the tile size", "--max-stretch: expected a share >= 0 (e.g. 0.25), got nan"),
    (math.inf, None, 640, "the tile size", "--max-stretch: expected a share >= 0 (e.g. 0.25), got inf"),
    (None, 600, 640, "the tile size", "--max-tile-side: expected a side >= the tile size 640, got 600"),
    (None, 1000, 1024, "--tile-size", "--max-tile-side: expected a side >= --tile-size 1024, got 1000"),
    (0.25, 1920, 640, "the tile size",
     "--max-tile-side: cannot be combined with --max-stretch 0.25 (two ways of fitting tiles; give one)"),
])
def test_refused_with_the_option_and_the_value(stretch, side, tile, label, message):
    with pytest.raises(ValueError) as e:
        check_tile_fitting(stretch, side, tile, label)
    assert str(e.value) == message
