"""maritime_sod.tiling.fragments: cut boxes, fragment suppression, FragmentFilter."""
import pytest
import torch

from maritime_sod.tiling.fragments import FragmentFilter, resolve_fragments, suppress_fragments, window_cut_mask

# a 1000 x 600 image, two tiles side by side: [0, 640) and [512, 1000) (the second extends beyond the image)
LEFT = [0.0, 0.0, 640.0, 640.0]
RIGHT = [512.0, 0.0, 1152.0, 640.0]


def test_window_cut_mask_only_counts_edges_inside_the_image():
    boxes = torch.tensor([
        [600.0, 10.0, 640.0, 50.0],   # ends on the left tile's right edge (x 640 < width 1000): cut
        [100.0, 10.0, 200.0, 50.0],   # well inside: not cut
        [0.0, 10.0, 50.0, 50.0],      # on the left tile's left edge, which is the image border: not cut
        [520.0, 10.0, 600.0, 50.0],   # 8 px from the right tile's left edge (512 > 0): cut at margin 32
        [900.0, 560.0, 1000.0, 600.0],  # right tile, at the image's right and bottom borders: not cut
    ])
    windows = torch.tensor([LEFT, LEFT, LEFT, RIGHT, RIGHT])
    assert window_cut_mask(boxes, windows, 600, 1000).tolist() == [True, False, False, True, False]
    # margin 4: the box 8 px from its edge is no longer cut, the one exactly on the edge is
    assert window_cut_mask(boxes, windows, 600, 1000, margin=4.0).tolist() == [True, False, False, False, False]


def test_a_fragment_covered_by_a_larger_box_is_dropped_a_small_object_is_kept():
    boxes = torch.tensor([
        [560.0, 100.0, 640.0, 200.0],  # 0: the left tile's piece of a boat [560, 760) (cut at 640)
        [560.0, 100.0, 760.0, 200.0],  # 1: the whole boat, from the right tile
        [570.0, 150.0, 590.0, 170.0],  # 2: a swimmer on the boat's box, 50 px from the tile edge: kept
        [610.0, 300.0, 640.0, 330.0],  # 3: a small object cut at 640, nothing larger covers it: kept
    ])
    scores = torch.tensor([0.8, 0.6, 0.7, 0.5])
    windows = torch.tensor([LEFT, RIGHT, LEFT, LEFT])
    keep = suppress_fragments(boxes, scores, windows, 600, 1000)
    # box 0: area 8000, covered wholly by box 1 (area 20000 >= 1.5 x 8000, score 0.6 >= 0.5 x 0.8): dropped
    assert keep.tolist() == [False, True, True, True]


def test_the_rule_thresholds():
    boxes = torch.tensor([[560.0, 100.0, 640.0, 200.0], [560.0, 100.0, 760.0, 200.0]])
    windows = torch.tensor([LEFT, RIGHT])
    # the covering box scores 0.3 < 0.5 x 0.8: the fragment stays (a weak box does not erase a strong one)
    assert suppress_fragments(boxes, torch.tensor([0.8, 0.3]), windows, 600, 1000).tolist() == [True, True]
    assert suppress_fragments(boxes, torch.tensor([0.8, 0.3]), windows, 600, 1000,
                              score_ratio=0.25).tolist() == [False, True]
    # area ratio 20000 / 8000 = 2.5: dropped at area_ratio 2.5, kept at 2.6
    s = torch.tensor([0.8, 0.8])
    assert suppress_fragments(boxes, s, windows, 600, 1000, area_ratio=2.5).tolist() == [False, True]
    assert suppress_fragments(boxes, s, windows, 600, 1000, area_ratio=2.6).tolist() == [True, True]
    # containment: the covering box shifted to x >= 580 covers 60 of the fragment's 80 px width (0.75)
    shifted = torch.tensor([[560.0, 100.0, 640.0, 200.0], [580.0, 100.0, 800.0, 200.0]])
    assert suppress_fragments(shifted, s, windows, 600, 1000, containment=0.75).tolist() == [False, True]
    assert suppress_fragments(shifted, s, windows, 600, 1000, containment=0.76).tolist() == [True, True]


def _random_boxes(n, max_side, seed):
    """(boxes, scores, windows): `n` random boxes in a 1000 x 600 frame, each in the LEFT or RIGHT window."""
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g) * 900
    wh = torch.rand(n, 2, generator=g) * max_side + 1
    windows = torch.tensor([LEFT, RIGHT])[torch.randint(0, 2, (n,), generator=g)]
    return torch.cat([xy, xy + wh], 1), torch.rand(n, generator=g), windows


def test_empty_one_box_and_a_brute_force_reference():
    e = suppress_fragments(torch.zeros(0, 4), torch.zeros(0), torch.zeros(0, 4), 600, 1000)
    assert e.shape == (0,) and e.dtype == torch.bool
    one = suppress_fragments(torch.tensor([[600.0, 0.0, 640.0, 40.0]]), torch.tensor([0.9]),
                             torch.tensor([LEFT]), 600, 1000)
    assert one.tolist() == [True]
    # random boxes: the same mask as a brute-force N x N reference written out here
    boxes, scores, windows = _random_boxes(300, 200, seed=0)
    got = suppress_fragments(boxes, scores, windows, 600, 1000)
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    lt = torch.maximum(boxes[:, None, :2], boxes[None, :, :2])
    rb = torch.minimum(boxes[:, None, 2:], boxes[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1).double()
    covered = inter >= 0.8 * area[:, None].double()
    rule = covered & (area[None, :] >= 1.5 * area[:, None]) & (scores[None, :] >= 0.5 * scores[:, None])
    expected = ~(window_cut_mask(boxes, windows, 600, 1000) & rule.any(1))
    assert torch.equal(got, expected) and 0 < int((~got).sum()) < 300


def test_errors_name_the_argument():
    b = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
    with pytest.raises(ValueError, match=r"windows: expected shape \(1, 4\)"):
        window_cut_mask(b, torch.zeros(2, 4), 10, 10)
    with pytest.raises(ValueError, match=r"scores: expected shape \(1,\), got \(2,\)"):
        suppress_fragments(b, torch.zeros(2), torch.zeros(1, 4), 10, 10)
    with pytest.raises(ValueError, match="containment"):
        FragmentFilter(containment=0.0)
    with pytest.raises(ValueError, match="area_ratio"):
        FragmentFilter(area_ratio=0.5)
    with pytest.raises(ValueError, match="margin"):
        FragmentFilter(margin=-1.0)
    with pytest.raises(ValueError, match="fragments: expected True, False, None"):
        resolve_fragments("sometimes")
    assert resolve_fragments(True) == FragmentFilter() and resolve_fragments(None) is None


def test_given_candidate_pairs_give_the_same_mask():
    from maritime_sod.tiling.merge import candidate_pairs

    boxes, scores, windows = _random_boxes(400, 150, seed=4)
    expected = suppress_fragments(boxes, scores, windows, 600, 1000)
    assert torch.equal(suppress_fragments(boxes, scores, windows, 600, 1000, pairs=candidate_pairs(boxes)), expected)
    assert torch.equal(FragmentFilter()(boxes, scores, windows, 600, 1000, pairs=candidate_pairs(boxes)), expected)
    assert 0 < int((~expected).sum())
    with pytest.raises(ValueError, match=r"pairs: expected indices in \[0, 400\)"):
        suppress_fragments(boxes, scores, windows, 600, 1000, pairs=(torch.tensor([0]), torch.tensor([400])))
