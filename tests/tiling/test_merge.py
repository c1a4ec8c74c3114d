"""Tests of maritime_sod/tiling/merge.py: NMS (torchvision parity), greedy NMM, transitive NMM, the dispatcher."""
import numpy as np
import pytest
import torch
import torchvision

from maritime_sod.tiling import merge as merge_module
from maritime_sod.tiling.boxes import box_ios, box_iou
from maritime_sod.tiling.merge import greedy_nmm, merge_predictions, nmm, nms


# ------------------------------------------------------------------------------------------ reference (O(N^2))
def _rank_order(scores):
    s = scores.tolist()
    return sorted(range(len(s)), key=lambda i: (-s[i], i))  # descending, ties in input order


def _match_matrix(boxes, labels, threshold, metric, class_agnostic, strict):
    m = (box_ios(boxes, boxes) if metric == "ios" else box_iou(boxes, boxes)).double().numpy()
    match = m > threshold if strict else m >= threshold
    if not class_agnostic:
        lab = labels.numpy()
        match &= lab[:, None] == lab[None, :]
    np.fill_diagonal(match, False)
    return match


def ref_greedy_groups(boxes, scores, labels, threshold, metric, class_agnostic=False, strict=False):
    """Greedy assignment, literally: keepers in score order absorb unassigned matches of their own box."""
    match = _match_matrix(boxes, labels, threshold, metric, class_agnostic, strict)
    assigned = np.zeros(len(scores), dtype=bool)
    groups = []
    for i in _rank_order(scores):
        if assigned[i]:
            continue
        members = np.flatnonzero(match[i] & ~assigned)
        assigned[i] = True
        assigned[members] = True
        groups.append([i] + members.tolist())
    return groups


def ref_transitive_groups(boxes, scores, labels, threshold, metric, class_agnostic=False):
    """BFS growth: a keeper's group takes matches of any member among the unassigned boxes."""
    match = _match_matrix(boxes, labels, threshold, metric, class_agnostic, strict=False)
    assigned = np.zeros(len(scores), dtype=bool)
    groups = []
    for i in _rank_order(scores):
        if assigned[i]:
            continue
        assigned[i] = True
        group, frontier = [i], [i]
        while frontier:
            new = np.flatnonzero(match[frontier].any(axis=0) & ~assigned)
            assigned[new] = True
            group += new.tolist()
            frontier = new.tolist()
        groups.append(group)
    return groups


def groups_to_output(boxes, scores, labels, groups):
    """Union box, keeper's score and label of each group (groups list their keeper first)."""
    gid = np.empty(len(boxes), dtype=np.int64)
    for k, g in enumerate(groups):
        gid[g] = k
    b = boxes.numpy()
    out = np.empty((len(groups), 4), dtype=b.dtype)
    out[:, :2], out[:, 2:] = np.inf, -np.inf
    for col, reduce in ((0, np.minimum), (1, np.minimum), (2, np.maximum), (3, np.maximum)):
        reduce.at(out[:, col], gid, b[:, col])
    keepers = torch.tensor([g[0] for g in groups], dtype=torch.int64)
    return torch.from_numpy(out), scores[keepers], labels[keepers]


def assert_same(out, ref):
    for a, b in zip(out, ref):
        assert a.shape == b.shape and a.dtype == b.dtype
        assert torch.equal(a, b)


# -------------------------------------------------------------------------------------------------- inputs
def random_inputs(n, seed, size=200.0, max_side=40.0, integer=False, score_levels=0, num_labels=3):
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g) * size
    wh = torch.rand(n, 2, generator=g) * max_side
    boxes = torch.cat((xy, xy + wh), dim=1)
    if integer:  # many exact ties in the metric, exact threshold hits
        boxes = boxes.round()
    if score_levels:  # many tied scores
        scores = torch.randint(0, score_levels, (n,), generator=g).float() / score_levels
    else:
        scores = torch.rand(n, generator=g)
    labels = torch.randint(0, num_labels, (n,), generator=g)
    return boxes, scores, labels


CASES = [
    dict(n=0, seed=0),
    dict(n=1, seed=1),
    dict(n=2, seed=2, size=5.0),
    dict(n=60, seed=3),
    dict(n=150, seed=4, integer=True, score_levels=4),
    dict(n=300, seed=5, size=400.0, score_levels=10),
    dict(n=400, seed=6, integer=True, max_side=10.0, size=60.0),
    dict(n=1500, seed=7, size=1000.0),  # > 4000 coordinates: torchvision's per-class path
    dict(n=1200, seed=8, integer=True, score_levels=20, size=800.0),
]


# ------------------------------------------------------------------------------------------------------- NMS
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("threshold", [0.0, 0.3, 0.5, 0.7])
def test_nms_iou_keeps_what_torchvision_keeps(case, threshold):
    boxes, scores, labels = random_inputs(**case)
    keep = nms(boxes, scores, labels, threshold)
    ref = torchvision.ops.batched_nms(boxes, scores, labels, threshold)
    assert keep.dtype == torch.int64
    assert sorted(keep.tolist()) == sorted(ref.tolist())
    s = scores[keep]
    assert bool((s[:-1] >= s[1:]).all())  # by descending score
    if scores.unique().numel() == scores.numel():
        assert torch.equal(keep, ref)


@pytest.mark.parametrize("case", CASES[3:7])
def test_nms_class_agnostic_equals_plain_nms(case):
    boxes, scores, labels = random_inputs(**case)
    keep = nms(boxes, scores, labels, 0.4, class_agnostic=True)
    assert sorted(keep.tolist()) == sorted(torchvision.ops.nms(boxes, scores, 0.4).tolist())


@pytest.mark.parametrize("case", CASES)
def test_nms_ios_equals_reference(case):
    boxes, scores, labels = random_inputs(**case)
    keep = nms(boxes, scores, labels, 0.5, metric="ios")
    ref = [g[0] for g in ref_greedy_groups(boxes, scores, labels, 0.5, "ios", strict=True)]
    assert keep.tolist() == ref


def test_nms_ties_keep_the_earlier_box():
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [1.0, 0.0, 11.0, 10.0], [0.0, 1.0, 10.0, 11.0]])
    scores = torch.tensor([0.5, 0.9, 0.9])
    assert nms(boxes, scores, None, 0.5).tolist() == [1]
    assert nms(boxes.flip(0), scores.flip(0), None, 0.5).tolist() == [0]


# ----------------------------------------------------------------------------------------------- NMM variants
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("metric", ["ios", "iou"])
@pytest.mark.parametrize("class_agnostic", [False, True])
@pytest.mark.parametrize("f,reference", [(greedy_nmm, ref_greedy_groups), (nmm, ref_transitive_groups)])
def test_merging_equals_reference(f, reference, case, metric, class_agnostic):
    boxes, scores, labels = random_inputs(**case)
    out = f(boxes, scores, labels, 0.5, metric, class_agnostic)
    groups = reference(boxes, scores, labels, 0.5, metric, class_agnostic)
    assert_same(out, groups_to_output(boxes, scores, labels, groups))


CHAIN = torch.tensor(
    [
        [0.0, 0.0, 10.0, 10.0],  # A
        [6.0, 0.0, 16.0, 10.0],  # B: IoS(A, B) = 0.4
        [12.0, 0.0, 22.0, 10.0],  # C: IoS(B, C) = 0.4, IoS(A, C) = 0
    ]
)
CHAIN_SCORES = torch.tensor([0.9, 0.8, 0.7])


def test_chain_greedy_versus_transitive():
    labels = torch.tensor([1, 1, 1])
    b, s, l = greedy_nmm(CHAIN, CHAIN_SCORES, labels, threshold=0.4)
    assert b.tolist() == [[0.0, 0.0, 16.0, 10.0], [12.0, 0.0, 22.0, 10.0]]  # {A, B}, {C}
    assert s.tolist() == pytest.approx([0.9, 0.7]) and l.tolist() == [1, 1]
    b, s, l = nmm(CHAIN, CHAIN_SCORES, labels, threshold=0.4)
    assert b.tolist() == [[0.0, 0.0, 22.0, 10.0]]  # {A, B, C}
    assert s.tolist() == pytest.approx([0.9])
    # C above B: greedy gives {A, B} then {C}; B is taken by A first even though C also matches B.
    b, _, _ = greedy_nmm(CHAIN, torch.tensor([0.9, 0.7, 0.8]), labels, threshold=0.4)
    assert b.tolist() == [[0.0, 0.0, 16.0, 10.0], [12.0, 0.0, 22.0, 10.0]]
    # B on top: it absorbs both A and C.
    b, s, _ = greedy_nmm(CHAIN, torch.tensor([0.7, 0.9, 0.8]), labels, threshold=0.4)
    assert b.tolist() == [[0.0, 0.0, 22.0, 10.0]] and s.tolist() == pytest.approx([0.9])


def test_long_chain_needs_the_sequential_finish():
    """200 boxes, each matching only its neighbours, scores decreasing along the chain (> 32 waves)."""
    n = 200
    x = torch.arange(n, dtype=torch.float32) * 6
    boxes = torch.stack((x, torch.zeros(n), x + 10, torch.full((n,), 10.0)), dim=1)
    scores = torch.linspace(1.0, 0.01, n)
    b, s, _ = greedy_nmm(boxes, scores, None, threshold=0.4)
    assert b.shape == (n // 2, 4)  # pairs (0, 1), (2, 3), ...
    assert torch.equal(b[:, 0], x[0::2]) and torch.equal(b[:, 2], x[1::2] + 10)
    assert torch.equal(s, scores[0::2])
    assert nms(boxes, scores, None, 0.35, metric="ios").tolist() == list(range(0, n, 2))
    b, _, _ = nmm(boxes, scores, None, threshold=0.4)
    assert b.tolist() == [[0.0, 0.0, float(x[-1]) + 10, 10.0]]


@pytest.mark.parametrize("waves", [0, 1, 2])
@pytest.mark.parametrize("case", CASES[3:])
def test_sequential_finish_equals_reference(monkeypatch, waves, case):
    monkeypatch.setattr(merge_module, "_MAX_WAVES", waves)
    boxes, scores, labels = random_inputs(**case)
    out = greedy_nmm(boxes, scores, labels, 0.5)
    ref = groups_to_output(boxes, scores, labels, ref_greedy_groups(boxes, scores, labels, 0.5, "ios"))
    assert_same(out, ref)
    keep = nms(boxes, scores, labels, 0.5)
    assert sorted(keep.tolist()) == sorted(torchvision.ops.batched_nms(boxes, scores, labels, 0.5).tolist())


def test_exact_threshold_merges_but_does_not_suppress():
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [5.0, 0.0, 15.0, 10.0]])  # IoS exactly 0.5
    scores = torch.tensor([0.6, 0.9])
    b, s, l = greedy_nmm(boxes, scores, None, threshold=0.5, metric="ios")
    assert b.tolist() == [[0.0, 0.0, 15.0, 10.0]] and s.tolist() == pytest.approx([0.9])
    assert nms(boxes, scores, None, threshold=0.5, metric="ios").tolist() == [1, 0]
    assert nms(boxes, scores, None, threshold=0.49, metric="ios").tolist() == [1]
    b, _, _ = greedy_nmm(boxes, scores, None, threshold=0.5000001, metric="ios")
    assert b.shape == (2, 4)


def test_merged_box_is_union_with_keeper_score_and_label():
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [2.0, -3.0, 9.0, 12.0], [1.0, 1.0, 12.0, 9.0]])
    scores = torch.tensor([0.4, 0.8, 0.6])
    labels = torch.tensor([3, 1, 2])
    b, s, l = greedy_nmm(boxes, scores, labels, 0.5, class_agnostic=True)
    assert b.tolist() == [[0.0, -3.0, 12.0, 12.0]]
    assert s.tolist() == pytest.approx([0.8]) and l.tolist() == [1]
    # class-aware: nothing merges
    b, s, l = greedy_nmm(boxes, scores, labels, 0.5)
    assert l.tolist() == [1, 2, 3] and torch.equal(b, boxes[[1, 2, 0]])


def test_ties_in_score_keep_the_earlier_box_as_keeper():
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [1.0, 1.0, 11.0, 11.0]])
    scores = torch.tensor([0.5, 0.5])
    labels = torch.tensor([1, 2])
    for f in (greedy_nmm, nmm):
        _, _, l = f(boxes, scores, labels, 0.5, class_agnostic=True)
        assert l.tolist() == [1]
        _, _, l = f(boxes.flip(0), scores, labels.flip(0), 0.5, class_agnostic=True)
        assert l.tolist() == [2]


def test_zero_area_boxes_pass_through():
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [5.0, 5.0, 5.0, 5.0], [2.0, 2.0, 2.0, 8.0]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    for f in (greedy_nmm, nmm):
        b, s, _ = f(boxes, scores, None, 0.1)
        assert torch.equal(b, boxes)
    assert nms(boxes, scores, None, 0.0).tolist() == [0, 1, 2]


@pytest.mark.parametrize("f", [greedy_nmm, nmm])
@pytest.mark.parametrize("n", [0, 1])
def test_empty_and_single_inputs(f, n):
    boxes, scores, labels = random_inputs(n, 9)
    b, s, l = f(boxes, scores, labels)
    assert b.shape == (n, 4) and b.dtype == torch.float32
    assert s.shape == (n,) and s.dtype == torch.float32
    assert l.shape == (n,) and l.dtype == torch.int64
    keep = nms(boxes, scores, labels)
    assert keep.shape == (n,) and keep.dtype == torch.int64
    for method in ("greedy_nmm", "nmm", "nms", "none"):
        out = merge_predictions(boxes, scores, labels, method=method)
        assert [t.shape[0] for t in out] == [n, n, n]


def test_dtypes_are_kept():
    boxes, scores, labels = random_inputs(50, 10)
    b, s, l = greedy_nmm(boxes.double(), scores.half(), labels.int(), 0.5)
    assert b.dtype == torch.float64 and s.dtype == torch.float16 and l.dtype == torch.int32
    ref = greedy_nmm(boxes.double(), scores.half().float(), labels, 0.5)
    assert torch.equal(b, ref[0]) and torch.equal(l.long(), ref[2])


def test_huge_box_and_far_away_boxes():
    """One box spanning everything (a single band) and boxes at negative / large coordinates."""
    boxes, scores, labels = random_inputs(300, 11, size=500.0)
    extra = torch.tensor([[-50.0, -50.0, 600.0, 600.0], [-1e4, -1e4, -9e3, -9e3], [1e5, 1e5, 1.0001e5, 1.0001e5]])
    boxes = torch.cat((boxes, extra))
    scores = torch.cat((scores, torch.tensor([0.5, 0.5, 0.5])))
    labels = torch.cat((labels, torch.tensor([0, 0, 1])))
    for metric in ("ios", "iou"):
        ref = groups_to_output(boxes, scores, labels, ref_greedy_groups(boxes, scores, labels, 0.3, metric))
        assert_same(greedy_nmm(boxes, scores, labels, 0.3, metric), ref)


def test_pair_chunks_give_the_same_pairs():
    boxes, scores, labels = random_inputs(800, 12, size=300.0)
    one = merge_module._match_pairs(boxes, labels, 0.2, "iou", strict=False, class_agnostic=False)
    many = merge_module._match_pairs(boxes, labels, 0.2, "iou", strict=False, class_agnostic=False, chunk=1000)
    key = lambda p: sorted(zip(p[0].tolist(), p[1].tolist()))  # noqa: E731
    assert len(key(one)) > 100 and key(one) == key(many)
    assert bool((one[0] < one[1]).all())


def test_ten_thousand_boxes():
    """10,000 boxes of a 4K image: the engine runs and equals the literal reference (per-class matrices)."""
    g = torch.Generator().manual_seed(13)
    n = 10_000
    wh = 4 + torch.rand(n, 2, generator=g) * 60
    xy = torch.rand(n, 2, generator=g) * torch.tensor([3840.0, 2160.0])
    boxes = torch.cat((xy, xy + wh), dim=1)
    scores = torch.rand(n, generator=g)
    labels = torch.randint(1, 6, (n,), generator=g)
    b, s, l = greedy_nmm(boxes, scores, labels, 0.5, "ios")
    assert n / 2 < b.shape[0] < n
    # reference per class (class-aware merging never crosses classes)
    for c in range(1, 6):
        idx = (labels == c).nonzero().squeeze(1)
        groups = ref_greedy_groups(boxes[idx], scores[idx], labels[idx], 0.5, "ios")
        ref = groups_to_output(boxes[idx], scores[idx], labels[idx], groups)
        mine = l == c
        assert_same((b[mine], s[mine], l[mine]), ref)
    keep = nms(boxes, scores, labels, 0.5)
    assert sorted(keep.tolist()) == sorted(torchvision.ops.batched_nms(boxes, scores, labels, 0.5).tolist())


# ---------------------------------------------------------------------------------------------- dispatcher
def test_merge_predictions_dispatch():
    boxes, scores, labels = random_inputs(200, 14)
    assert_same(merge_predictions(boxes, scores, labels), greedy_nmm(boxes, scores, labels, 0.5, "ios"))
    assert_same(merge_predictions(boxes, scores, labels, "nmm", "iou", 0.3), nmm(boxes, scores, labels, 0.3, "iou"))
    keep = nms(boxes, scores, labels, 0.5, "iou")
    assert_same(merge_predictions(boxes, scores, labels, "nms"), (boxes[keep], scores[keep], labels[keep]))
    out = merge_predictions(boxes, scores, labels, "none")
    assert out[0] is boxes and out[1] is scores and out[2] is labels
    b, s, l = merge_predictions(boxes, scores, None, "nms")
    assert l.dtype == torch.int64 and bool((l == 0).all())


# -------------------------------------------------------------------------------------------------- bad inputs
GOOD = random_inputs(3, 15)


@pytest.mark.parametrize("f", [nms, greedy_nmm, nmm])
@pytest.mark.parametrize(
    "index,value,match",
    [
        (0, torch.tensor([[0.0, 0.0, 1.0, 1.0], [5.0, 0.0, 4.0, 1.0], [0.0, 0.0, 1.0, 1.0]]), r"boxes: .*row 1"),
        (0, torch.zeros(3, 5), r"boxes: expected a Tensor\[N, 4\], got shape \(3, 5\)"),
        (0, torch.zeros(3, 4, dtype=torch.int64), r"boxes: expected a floating dtype, got torch.int64"),
        (1, torch.zeros(4), r"scores: expected a Tensor\[3\] \(one per box\), got \(4,\)"),
        (1, torch.zeros(3, 1), r"scores: expected a Tensor\[3\] \(one per box\), got \(3, 1\)"),
        (1, torch.zeros(3, dtype=torch.int64), r"scores: expected a floating dtype, got torch.int64"),
        (1, torch.tensor([0.1, float("nan"), 0.3]), r"scores: expected finite values"),
        (2, torch.zeros(2, dtype=torch.int64), r"labels: expected a Tensor\[3\] \(one per box\), got \(2,\)"),
        (2, torch.zeros(3), r"labels: expected an integer dtype, got torch.float32"),
    ],
)
def test_bad_tensors(f, index, value, match):
    args = list(GOOD)
    args[index] = value
    with pytest.raises(ValueError, match=match):
        f(*args)


@pytest.mark.parametrize(
    "f,kwargs,match",
    [
        (nms, dict(threshold=1.5), r"threshold: expected a float in \[0, 1\], got 1.5"),
        (nms, dict(threshold=-0.1), r"threshold: expected a float in \[0, 1\], got -0.1"),
        (nms, dict(threshold=float("nan")), r"threshold: expected a float in \[0, 1\], got nan"),
        (greedy_nmm, dict(threshold=0.0), r"threshold: expected a float in \(0, 1\], got 0.0"),
        (nmm, dict(threshold=2), r"threshold: expected a float in \(0, 1\], got 2"),
        (nms, dict(metric="giou"), r"metric: expected one of \['ios', 'iou'\], got 'giou'"),
        (greedy_nmm, dict(metric="IOS"), r"metric: expected one of \['ios', 'iou'\], got 'IOS'"),
        (merge_predictions, dict(method="soft_nms"), r"method: expected one of \['greedy_nmm', 'nmm', 'nms', 'none'\]"),
    ],
)
def test_bad_options(f, kwargs, match):
    with pytest.raises(ValueError, match=match):
        f(*GOOD, **kwargs)


def test_device_parity(device):
    boxes, scores, labels = random_inputs(3000, 16, size=2000.0, score_levels=50)
    moved = [t.to(device) for t in (boxes, scores, labels)]
    for f in (greedy_nmm, nmm):
        out = f(*moved, 0.5)
        assert out[0].device.type == device.type
        assert_same(tuple(t.cpu() for t in out), f(boxes, scores, labels, 0.5))
    assert torch.equal(nms(*moved, 0.5).cpu(), nms(boxes, scores, labels, 0.5))


def test_overlap_candidates_cover_every_intersecting_pair_in_any_chunking():
    from maritime_sod.tiling.merge import overlap_candidates

    g = torch.Generator().manual_seed(3)
    xy = torch.rand(300, 2, generator=g) * 900
    wh = torch.rand(300, 2, generator=g) * 120 + 1
    boxes = torch.cat([xy, xy + wh], 1)
    boxes[5, 2] = boxes[5, 0]  # zero width: never a candidate
    queries = torch.arange(0, 300, 3)
    # brute force: (q, j), j != q, with a positive intersection
    lt = torch.maximum(boxes[queries, None, :2], boxes[None, :, :2])
    rb = torch.minimum(boxes[queries, None, 2:], boxes[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1) > 0
    inter[torch.arange(len(queries)), queries] = False
    expected = {(int(queries[a]), int(b)) for a, b in inter.nonzero().tolist()}
    for chunk in (1 << 20, 7):
        got = [(int(q), int(j)) for qs, js in overlap_candidates(boxes, queries, chunk) for q, j in zip(qs, js)]
        assert len(got) == len(set(got))  # no pair twice
        assert expected <= set(got) and all(j != 5 and q != j for q, j in got)
    assert list(overlap_candidates(boxes, queries[:0])) == []


# ------------------------------------------------------------------------------- shared candidate pairs
def _intersecting_pairs(boxes):
    """Brute force: unordered pairs {i, j} of boxes that intersect with a positive area."""
    lt = torch.maximum(boxes[:, None, :2], boxes[None, :, :2])
    rb = torch.minimum(boxes[:, None, 2:], boxes[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1) > 0
    inter.fill_diagonal_(False)
    return {(a, b) for a, b in inter.nonzero().tolist() if a < b}


@pytest.mark.parametrize("seed, n, size, max_side", [(0, 300, 900.0, 120.0), (1, 500, 200.0, 15.0),
                                                     (2, 40, 3000.0, 2500.0)])
def test_candidate_pairs_are_the_intersecting_pairs_each_once(seed, n, size, max_side):
    from maritime_sod.tiling.merge import candidate_pairs

    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g) * size
    wh = torch.rand(n, 2, generator=g) * max_side + 0.5
    boxes = torch.cat([xy, xy + wh], 1)
    boxes[3, 3] = boxes[3, 1]  # zero height: in no pair
    i, j = candidate_pairs(boxes)
    got = [(min(a, b), max(a, b)) for a, b in zip(i.tolist(), j.tolist())]
    assert len(got) == len(set(got))  # each pair once
    assert set(got) == _intersecting_pairs(boxes) and len(got) > 0  # exactly the intersecting ones


def test_candidate_pairs_edge_cases(monkeypatch):
    from maritime_sod.tiling.merge import candidate_pairs

    one_valid = torch.tensor([[0.0, 0.0, 4.0, 4.0], [9.0, 9.0, 9.0, 12.0]])  # the second has zero width
    for boxes in (torch.zeros(0, 4), torch.tensor([[0.0, 0.0, 4.0, 4.0]]), one_valid):
        i, j = candidate_pairs(boxes)
        assert i.shape == j.shape == (0,) and i.dtype == torch.int64
    # two overlapping boxes are a pair; two that only touch (intersection of zero area) are not
    i, j = candidate_pairs(torch.tensor([[0.0, 0.0, 4.0, 4.0], [3.0, 3.0, 8.0, 8.0]]))
    assert sorted([i.tolist()[0], j.tolist()[0]]) == [0, 1]
    i, j = candidate_pairs(torch.tensor([[0.0, 0.0, 4.0, 4.0], [4.0, 0.0, 8.0, 4.0]]))
    assert i.numel() == 0
    monkeypatch.setattr(merge_module, "_DENSE_PAIRS", 10)
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0]]).repeat(8, 1)  # 28 pairs > 10: left to the dense paths
    assert candidate_pairs(boxes) is None


def test_restrict_pairs_renumbers_the_kept_boxes():
    from maritime_sod.tiling.merge import restrict_pairs

    pairs = (torch.tensor([0, 1, 3, 4]), torch.tensor([2, 3, 4, 0]))
    keep = torch.tensor([True, False, True, True, True])  # box 1 dropped: 0, 2, 3, 4 -> 0, 1, 2, 3
    i, j = restrict_pairs(pairs, keep)
    assert list(zip(i.tolist(), j.tolist())) == [(0, 1), (2, 3), (3, 0)]


@pytest.mark.parametrize("case", CASES[1:] + [dict(n=400, seed=9, num_labels=2)])
@pytest.mark.parametrize("fn", [greedy_nmm, nmm])
def test_merging_with_given_pairs_equals_searching_them(case, fn):
    from maritime_sod.tiling.merge import candidate_pairs, restrict_pairs

    boxes, scores, labels = random_inputs(**case)
    if case.get("num_labels") == 2:
        labels = labels * 1_000_000  # sparse label ids: numbered 0..L-1 inside the engine
    for agnostic in (False, True):
        assert_same(fn(boxes, scores, labels, 0.5, class_agnostic=agnostic, pairs=candidate_pairs(boxes)),
                    fn(boxes, scores, labels, 0.5, class_agnostic=agnostic))
    keep = torch.rand(len(boxes), generator=torch.Generator().manual_seed(1)) > 0.3
    pairs = restrict_pairs(candidate_pairs(boxes), keep)
    assert_same(fn(boxes[keep], scores[keep], labels[keep], 0.5, pairs=pairs),
                fn(boxes[keep], scores[keep], labels[keep], 0.5))
    assert_same(merge_predictions(boxes, scores, labels, "greedy_nmm", pairs=candidate_pairs(boxes)),
                greedy_nmm(boxes, scores, labels, 0.5))


def test_pairs_errors_name_the_argument():
    boxes, scores, labels = random_inputs(5, 0)
    with pytest.raises(ValueError, match=r"pairs: expected two LongTensor\[P\]"):
        greedy_nmm(boxes, scores, labels, pairs=(torch.tensor([0.0]), torch.tensor([1.0])))
    with pytest.raises(ValueError, match=r"pairs: expected two LongTensor\[P\]"):
        nmm(boxes, scores, labels, pairs=torch.tensor([0, 1]))
    with pytest.raises(ValueError, match=r"pairs: expected indices in \[0, 5\) \(one per box\), got range \[0, 7\]"):
        greedy_nmm(boxes, scores, labels, pairs=(torch.tensor([0]), torch.tensor([7])))
    assert merge_module.takes_pairs("greedy_nmm") and not merge_module.takes_pairs("nms")
