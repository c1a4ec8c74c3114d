"""Tests of maritime_sod/tiling/grid.py: the tile grid (REFERENCE.md section 4) and batched tile extraction."""
import math
import random

import pytest
import torch

from maritime_sod.tiling.grid import (
    TileBatch,
    TileViews,
    count_tiles,
    grid_shape,
    iter_tile_batches,
    iter_tile_views,
    overlap_pixels,
    shift_boxes,
    tile_grid,
)


# --------------------------------------------------------------------------------------------- worked examples
@pytest.mark.parametrize(
    "height,width,tile,expected",
    [(1080, 1920, 512, 15), (1024, 1024, 512, 9), (600, 1000, 512, 6), (2160, 3840, 640, 32), (1512, 2688, 640, 15)],
)
def test_reference_tile_counts(height, width, tile, expected):
    grid = tile_grid(height, width, tile, 0.2)
    assert grid.shape == (expected, 4)
    assert grid.dtype == torch.int64
    assert count_tiles(height, width, tile, 0.2) == expected


def test_reference_starts_1080p():
    grid = tile_grid(1080, 1920, 512, 0.2)
    assert sorted(set(grid[:, 0].tolist())) == [0, 410, 820, 1230, 1408]
    assert sorted(set(grid[:, 1].tolist())) == [0, 410, 568]
    assert grid_shape(1080, 1920, 512, 0.2) == (3, 5)
    # Row-major: the first row's five tiles, left to right.
    assert grid[:5].tolist() == [[x, 0, x + 512, 512] for x in (0, 410, 820, 1230, 1408)]
    assert grid[5, :2].tolist() == [0, 410]


def test_dss_ladder_widths_have_no_remainder():
    # 640 + 512 k wide images are cut into k + 1 columns at 20 % overlap, the last one not shifted.
    for k in range(5):
        grid = tile_grid(360, 640 + 512 * k, 640, 0.2)
        assert grid[:, 0].tolist() == [512 * i for i in range(k + 1)]


def test_overlap_in_pixels_and_pairs():
    assert overlap_pixels(512, 0.2) == (102, 102)
    assert overlap_pixels((300, 500), 0.25) == (75, 125)
    assert overlap_pixels(640, 100) == (100, 100)
    assert overlap_pixels((300, 500), (10, 0.1)) == (10, 50)
    # int pixels == the equivalent ratio
    assert torch.equal(tile_grid(1080, 1920, 512, 102), tile_grid(1080, 1920, 512, 0.2))


def test_rectangular_tiles():
    grid = tile_grid(1000, 1000, (400, 600), 0)
    assert sorted(set(grid[:, 1].tolist())) == [0, 400, 600]
    assert sorted(set(grid[:, 0].tolist())) == [0, 400]
    assert bool(((grid[:, 2] - grid[:, 0]) == 600).all()) and bool(((grid[:, 3] - grid[:, 1]) == 400).all())


def test_image_smaller_than_tile_gives_one_extending_window():
    assert tile_grid(300, 200, 640, 0.2).tolist() == [[0, 0, 640, 640]]
    # small on one axis only
    grid = tile_grid(300, 1500, 640, 0.2)
    assert grid[:, 1].tolist() == [0, 0, 0] and grid[:, 3].tolist() == [640] * 3
    assert grid[:, 2].max() == 1500


def test_zero_overlap_exact_fit():
    assert tile_grid(1280, 1280, 640, 0.0).tolist() == [
        [0, 0, 640, 640],
        [640, 0, 1280, 640],
        [0, 640, 640, 1280],
        [640, 640, 1280, 1280],
    ]


# ---------------------------------------------------------------------------------------------------- properties
def _axis_starts(grid, axis):
    return sorted(set(grid[:, axis].tolist()))


@pytest.mark.parametrize("seed", range(40))
def test_grid_properties_on_random_sizes(seed):
    rng = random.Random(seed)
    th, tw = rng.randint(16, 200), rng.randint(16, 200)
    height, width = rng.randint(th, 1500), rng.randint(tw, 1500)
    overlap = rng.choice([rng.uniform(0, 0.6), rng.randint(0, min(th, tw) - 1)])
    grid = tile_grid(height, width, (th, tw), overlap)
    oy, ox = overlap_pixels((th, tw), overlap)
    # every tile has the tile size and lies inside the image
    assert bool(((grid[:, 2] - grid[:, 0]) == tw).all()) and bool(((grid[:, 3] - grid[:, 1]) == th).all())
    assert int(grid[:, :2].min()) >= 0 and int(grid[:, 2].max()) <= width and int(grid[:, 3].max()) <= height
    # every pixel covered
    cover = torch.zeros(height, width, dtype=torch.int32)
    for x1, y1, x2, y2 in grid.tolist():
        cover[y1:y2, x1:x2] += 1
    assert int(cover.min()) >= 1
    # row-major, full lattice of row starts x column starts
    ys, xs = _axis_starts(grid, 1), _axis_starts(grid, 0)
    assert grid[:, :2].tolist() == [[x, y] for y in ys for x in xs]
    for starts, tile, ov, length in ((ys, th, oy, height), (xs, tw, ox, width)):
        # neighbours overlap by at least the requested pixels
        for a, b in zip(starts, starts[1:]):
            assert a + tile - b >= ov
            assert b > a
        # minimal: one tile fewer, even packed at the step, cannot reach the border
        n = len(starts)
        if n >= 2:
            assert tile + (n - 2) * (tile - ov) < length
        else:
            assert length <= tile
    assert count_tiles(height, width, (th, tw), overlap) == grid.shape[0]


def test_count_tiles_large_image_without_allocating():
    # A 100k x 100k image: 1 + ceil((100000 - 640) / 512) = 196 per axis
    assert count_tiles(100_000, 100_000, 640, 0.2) == 196 * 196
    assert grid_shape(100_000, 50, 640, 0.2) == (196, 1)


# -------------------------------------------------------------------------------------------------- extraction
def _all_batches(images, **kw):
    return list(iter_tile_batches(images, **kw))


def _reference_tile(image, window, pad):
    x1, y1, x2, y2 = window
    c, h, w = image.shape
    out = torch.full((c, y2 - y1, x2 - x1), pad, dtype=image.dtype)
    crop = image[:, y1:min(y2, h), x1:min(x2, w)]
    out[:, : crop.shape[1], : crop.shape[2]] = crop
    return out


def test_extraction_equals_slicing():
    image = torch.rand(3, 53, 77, generator=torch.Generator().manual_seed(0))
    batches = _all_batches(image, tile_size=(16, 24), overlap=0.3, batch_size=5)
    grid = tile_grid(53, 77, (16, 24), 0.3)
    windows = torch.cat([b.windows for b in batches])
    assert torch.equal(windows, grid)
    for b in batches:
        assert isinstance(b, TileBatch)
        assert len(b) <= 5 and b.tiles.shape[1:] == (3, 16, 24)
        assert torch.equal(b.offsets, b.windows[:, :2].float()) and b.offsets.dtype == torch.float32
        assert bool((b.image_index == 0).all())
        for tile, (x1, y1, x2, y2) in zip(b.tiles, b.windows.tolist()):
            assert torch.equal(tile, image[:, y1:y2, x1:x2])


@pytest.mark.parametrize("batch_size", [1, 3, 7, 100])
def test_batches_respect_size_and_cover_each_tile_once(batch_size):
    images = torch.rand(2, 1, 40, 50, generator=torch.Generator().manual_seed(1))
    batches = _all_batches(images, tile_size=16, overlap=4, batch_size=batch_size)
    per_image = count_tiles(40, 50, 16, 4)
    sizes = [len(b) for b in batches]
    assert all(s <= batch_size for s in sizes) and sum(sizes) == 2 * per_image
    assert all(s == batch_size for s in sizes[:-1])  # only the last batch may be short
    seen = [(int(i), tuple(w)) for b in batches for i, w in zip(b.image_index, b.windows.tolist())]
    assert len(set(seen)) == len(seen) == 2 * per_image
    for b in batches:  # tiles of two images may share a batch
        for tile, i, (x1, y1, x2, y2) in zip(b.tiles, b.image_index.tolist(), b.windows.tolist()):
            assert torch.equal(tile, images[i, :, y1:y2, x1:x2])


def test_list_of_different_sizes_with_padding():
    g = torch.Generator().manual_seed(2)
    images = [torch.rand(3, 45, 60, generator=g), torch.rand(3, 10, 70, generator=g), torch.rand(3, 8, 9, generator=g)]
    batches = _all_batches(images, tile_size=32, overlap=0.25, batch_size=4, pad_value=0.5)
    expected = [(i, w) for i, img in enumerate(images) for w in tile_grid(*img.shape[1:], 32, 0.25).tolist()]
    got = [(int(i), w) for b in batches for i, w in zip(b.image_index, b.windows.tolist())]
    assert got == expected
    for b in batches:
        for tile, i, w in zip(b.tiles, b.image_index.tolist(), b.windows.tolist()):
            assert torch.equal(tile, _reference_tile(images[i], w, 0.5))


def test_small_image_padding_default_and_mean():
    image = torch.full((2, 5, 7), 0.25)
    image[1] = 0.75
    (b,) = _all_batches(image, tile_size=16)
    assert b.windows.tolist() == [[0, 0, 16, 16]]
    assert torch.equal(b.tiles[0, :, :5, :7], image)
    assert float(b.tiles[0, :, 5:, :].abs().sum()) == 0.0 and float(b.tiles[0, :, :, 7:].abs().sum()) == 0.0
    (b,) = _all_batches(image, tile_size=16, pad_value="mean")
    assert b.tiles[0, 0, 10, 10] == 0.25 and b.tiles[0, 1, 15, 0] == 0.75


def test_uint8_and_non_contiguous_inputs():
    g = torch.Generator().manual_seed(3)
    hwc = (torch.rand(41, 37, 3, generator=g) * 255).to(torch.uint8)
    image = hwc.permute(2, 0, 1)  # channels-last view, not contiguous
    assert not image.is_contiguous()
    for b in iter_tile_batches(image, tile_size=20, overlap=0.5, batch_size=3, pad_value="mean"):
        assert b.tiles.dtype == torch.uint8 and b.tiles.is_contiguous()
        for tile, (x1, y1, x2, y2) in zip(b.tiles, b.windows.tolist()):
            assert torch.equal(tile, image[:, y1:y2, x1:x2])
    crop = image[:, 5:30, 3:33]  # a view with a storage offset
    for b in iter_tile_batches(crop, tile_size=16, overlap=0.2, batch_size=2):
        for tile, (x1, y1, x2, y2) in zip(b.tiles, b.windows.tolist()):
            assert torch.equal(tile, crop[:, y1:y2, x1:x2])


def test_buffer_is_reused():
    image = torch.rand(3, 30, 30, generator=torch.Generator().manual_seed(4))
    buf = torch.empty(4, 3, 16, 16)
    fresh = [b.tiles.clone() for b in iter_tile_batches(image, 16, 0.2, batch_size=4)]
    reused = []
    for b in iter_tile_batches(image, 16, 0.2, batch_size=4, buffer=buf):
        assert b.tiles.data_ptr() == buf.data_ptr()
        reused.append(b.tiles.clone())
    assert all(torch.equal(a, b) for a, b in zip(fresh, reused)) and len(fresh) == len(reused)


def test_gradients_flow_back_to_the_image():
    image = torch.rand(1, 20, 30, requires_grad=True)
    total = sum(b.tiles.sum() for b in iter_tile_batches(image, 12, 0.5, batch_size=4))
    total.backward()
    cover = torch.zeros(20, 30)
    for x1, y1, x2, y2 in tile_grid(20, 30, 12, 0.5).tolist():
        cover[y1:y2, x1:x2] += 1
    assert torch.equal(image.grad[0], cover)


def test_errors_are_raised_at_the_call():
    with pytest.raises(ValueError, match="batch_size"):
        iter_tile_batches(torch.zeros(3, 8, 8), batch_size=-1)


def test_empty_inputs_yield_nothing():
    assert _all_batches([]) == []
    assert _all_batches(torch.zeros(0, 3, 50, 50)) == []


# ------------------------------------------------------------------------------------------ zero-copy views
@pytest.mark.parametrize("batch_size", [1, 3, 8])
def test_views_match_batches_and_share_memory(batch_size):
    g = torch.Generator().manual_seed(5)
    images = [torch.rand(3, 45, 60, generator=g), torch.rand(3, 64, 40, generator=g)]
    views = list(iter_tile_views(images, tile_size=24, overlap=0.25, batch_size=batch_size))
    batches = _all_batches(images, tile_size=24, overlap=0.25, batch_size=batch_size)
    assert [len(v) for v in views] == [len(b) for b in batches]
    for v, b in zip(views, batches):
        assert isinstance(v, TileViews)
        assert torch.equal(v.windows, b.windows) and torch.equal(v.offsets, b.offsets)
        assert torch.equal(v.image_index, b.image_index) and v.offsets.dtype == torch.float32
        for view, tile, i in zip(v.tiles, b.tiles, v.image_index.tolist()):
            assert torch.equal(view, tile)
            assert view.untyped_storage().data_ptr() == images[i].untyped_storage().data_ptr()  # no copy


def test_views_of_an_image_smaller_than_a_tile_are_not_padded():
    image = torch.rand(3, 10, 70, generator=torch.Generator().manual_seed(6))
    (v,) = list(iter_tile_views(image, tile_size=32, overlap=0.25, batch_size=16))
    assert v.windows.tolist() == [[0, 0, 32, 10], [24, 0, 56, 10], [38, 0, 70, 10]]
    for view, (x1, y1, x2, y2) in zip(v.tiles, v.windows.tolist()):
        assert view.shape == (3, y2 - y1, x2 - x1) and torch.equal(view, image[:, y1:y2, x1:x2])


def test_views_errors_and_empty_inputs():
    with pytest.raises(ValueError, match="batch_size: expected a positive int, got 0"):
        iter_tile_views(torch.zeros(3, 8, 8), batch_size=0)
    with pytest.raises(ValueError, match=r"images\[1\]: expected a Tensor\[C, H, W\]"):
        iter_tile_views([torch.zeros(3, 8, 8), torch.zeros(8, 8)])
    assert list(iter_tile_views([])) == []
    assert list(iter_tile_views(torch.zeros(0, 3, 50, 50))) == []


def test_memory_is_bounded_by_batch_size():
    # A huge (expanded, zero-memory) image: only batch_size tiles are materialised at a time.
    image = torch.zeros(1, 1, 1).expand(3, 20_000, 20_000)
    it = iter_tile_batches(image, tile_size=640, overlap=0.2, batch_size=2)
    batch = next(it)
    assert batch.tiles.shape == (2, 3, 640, 640)
    assert batch.windows[1].tolist() == [512, 0, 1152, 640]


def test_shift_boxes():
    boxes = torch.tensor([[1.0, 2.0, 3.0, 4.0], [0.0, 0.0, 10.0, 10.0]])
    offsets = torch.tensor([[100.0, 200.0], [5.0, 6.0]])
    assert shift_boxes(boxes, offsets).tolist() == [[101.0, 202.0, 103.0, 204.0], [5.0, 6.0, 15.0, 16.0]]
    assert shift_boxes(boxes, torch.tensor([1, 2])).tolist()[0] == [2.0, 4.0, 4.0, 6.0]
    assert shift_boxes(torch.zeros(0, 4), torch.zeros(0, 2)).shape == (0, 4)
    batched = shift_boxes(torch.zeros(2, 3, 4), torch.tensor([[1.0, 2.0], [3.0, 4.0]])[:, None, :])
    assert batched[1, 2].tolist() == [3.0, 4.0, 3.0, 4.0]


def test_tiles_and_shift_round_trip():
    """A box drawn in an image, seen in a tile, shifts back to where it was."""
    image = torch.zeros(1, 100, 150)
    image[0, 60:70, 120:130] = 1.0
    for b in iter_tile_batches(image, 64, 0.25, batch_size=16):
        for tile, off in zip(b.tiles, b.offsets):
            ys, xs = torch.nonzero(tile[0] > 0, as_tuple=True)
            if ys.numel() == 100:  # the whole object inside this tile
                local = torch.tensor([[xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]], dtype=torch.float32)
                assert shift_boxes(local, off).tolist() == [[120.0, 60.0, 130.0, 70.0]]


# -------------------------------------------------------------------------------------------------- bad inputs
@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(overlap=1.2), r"overlap: expected a float in \[0, 1\), got 1.2"),
        (dict(overlap=-0.1), r"overlap: expected a float in \[0, 1\), got -0.1"),
        (dict(overlap=1.0), r"overlap: expected a float in \[0, 1\), got 1.0"),
        (dict(overlap=float("nan")), r"overlap: expected a float in \[0, 1\), got nan"),
        (dict(overlap=640), r"overlap: expected pixels in \[0, 640\) for a 640-px tile, got 640"),
        (dict(overlap="0.2"), r"overlap: expected a float ratio in \[0, 1\) or int pixels, got '0.2'"),
        (dict(overlap=(0.1, 0.2, 0.3)), r"overlap: expected a number or an \(overlap_y, overlap_x\) pair"),
        (dict(tile_size=0), r"tile_size: expected a positive int .*got 0"),
        (dict(tile_size=-640), r"tile_size: .*got -640"),
        (dict(tile_size=(640, 0)), r"tile_size: .*got \(640, 0\)"),
        (dict(tile_size=640.0), r"tile_size: .*got 640.0"),
        (dict(height=0), r"height: expected a positive int, got 0"),
        (dict(width=-5), r"width: expected a positive int, got -5"),
        (dict(width=10.5), r"width: expected a positive int, got 10.5"),
    ],
)
def test_grid_bad_inputs(kwargs, match):
    args = dict(height=100, width=100, tile_size=640, overlap=0.2)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        tile_grid(**args)
    if "height" not in kwargs and "width" not in kwargs:
        with pytest.raises(ValueError, match=match):
            next(iter_tile_batches(torch.zeros(1, 8, 8), tile_size=args["tile_size"], overlap=args["overlap"]))


@pytest.mark.parametrize(
    "images,kwargs,match",
    [
        (torch.zeros(8, 8), {}, r"images: expected .*got a tensor of shape \(8, 8\)"),
        (torch.zeros(1, 1, 1, 8, 8), {}, r"got a tensor of shape \(1, 1, 1, 8, 8\)"),
        ([torch.zeros(3, 8, 8), torch.zeros(8, 8)], {}, r"images\[1\]: expected a Tensor\[C, H, W\], got \(8, 8\)"),
        ([torch.zeros(3, 8, 8), torch.zeros(1, 8, 8)], {}, r"images\[1\]: expected the channels, dtype and device"),
        ([torch.zeros(3, 8, 8), torch.zeros(3, 8, 8, dtype=torch.float64)], {}, r"images\[1\]: .*torch.float64"),
        (torch.zeros(3, 8, 8, dtype=torch.bool), {}, r"images: expected a floating or integer dtype, got torch.bool"),
        (torch.zeros(3, 0, 8), {}, r"images\[0\]: expected a non-empty image, got shape \(3, 0, 8\)"),
        ("image.jpg", {}, r"images: expected .*got str"),
        (torch.zeros(3, 8, 8), dict(batch_size=0), r"batch_size: expected a positive int, got 0"),
        (torch.zeros(3, 8, 8), dict(pad_value="median"), r"pad_value: expected a number or 'mean', got 'median'"),
        (torch.zeros(3, 8, 8), dict(pad_value=float("inf")), r"pad_value: expected a finite number or 'mean'"),
        (
            torch.zeros(3, 8, 8),
            dict(tile_size=4, batch_size=2, buffer=torch.zeros(1, 3, 4, 4)),
            r"buffer: expected a Tensor\[>= 2, 3, 4, 4\] torch.float32 on cpu, got \(1, 3, 4, 4\)",
        ),
    ],
)
def test_extraction_bad_inputs(images, kwargs, match):
    with pytest.raises(ValueError, match=match):
        next(iter_tile_batches(images, **kwargs))


def test_shift_boxes_bad_inputs():
    with pytest.raises(ValueError, match=r"boxes: expected a Tensor\[..., 4\], got \(3,\)"):
        shift_boxes(torch.zeros(3), torch.zeros(2))
    with pytest.raises(ValueError, match=r"offsets: expected a Tensor\[..., 2\] of \(x, y\), got \(1, 4\)"):
        shift_boxes(torch.zeros(1, 4), torch.zeros(1, 4))
    with pytest.raises(ValueError, match=r"boxes: expected a floating dtype, got torch.int64"):
        shift_boxes(torch.zeros(1, 4, dtype=torch.int64), torch.zeros(1, 2))


def test_device_parity(device):
    images = [torch.rand(3, 300, 500), torch.rand(3, 100, 90)]
    cpu = list(iter_tile_batches(images, 128, 0.2, batch_size=5))
    moved = list(iter_tile_batches([i.to(device) for i in images], 128, 0.2, batch_size=5))
    assert len(cpu) == len(moved)
    for a, b in zip(cpu, moved):
        assert {b.tiles.device.type, b.offsets.device.type, b.windows.device.type} == {device.type}
        assert torch.equal(a.tiles, b.tiles.cpu()) and torch.equal(a.windows, b.windows.cpu())
        assert torch.equal(a.image_index, b.image_index.cpu())
    assert math.isclose(float(shift_boxes(torch.ones(1, 4, device=device), torch.ones(2, device=device)).sum()), 8.0)


def test_gather_windows_any_windows_with_padding(device):
    from maritime_sod.tiling import gather_windows

    image = torch.arange(2 * 5 * 6, dtype=torch.float32).reshape(2, 5, 6).to(device)
    windows = torch.tensor([[0, 0, 3, 3], [3, 2, 6, 5], [1, 1, 4, 4]])  # any positions, one size
    out = gather_windows(image, windows)
    assert out.shape == (3, 2, 3, 3) and out.device.type == device.type
    assert torch.equal(out[0], image[:, 0:3, 0:3]) and torch.equal(out[1], image[:, 2:5, 3:6])
    assert torch.equal(out[2], image[:, 1:4, 1:4])
    buf = torch.empty(3, 2, 3, 3, device=device)
    assert gather_windows(image, windows, out=buf) is buf and torch.equal(buf, out)
    # a window larger than the image on one axis starts at 0 there and reads black beyond the image
    (tall,) = gather_windows(image, torch.tensor([[2, 0, 5, 8]]))
    expected = torch.zeros(2, 8, 3, device=device)
    expected[:, :5] = image[:, :, 2:5]
    assert torch.equal(tall, expected)
    assert gather_windows(image, torch.zeros(0, 4, dtype=torch.int64)).shape[0] == 0
    with pytest.raises(ValueError, match=r"windows: expected a LongTensor\[n, 4\], got \(2,\)"):
        gather_windows(image, torch.zeros(2, dtype=torch.int64))
    with pytest.raises(ValueError, match=r"windows: expected 3x3 windows inside the 5x6 image .*row 1 = \[4, 3, 7, 6\]"):
        gather_windows(image, torch.tensor([[0, 0, 3, 3], [4, 3, 7, 6]]))
