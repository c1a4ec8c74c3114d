"""Dense clusters in maritime_sod/tiling/merge.py: the bounded-memory paths (blocked greedy, streamed components)
and torchvision's NMS kernel give exactly the results of the default sparse engine and of a literal reference."""
import numpy as np
import pytest
import torch

from maritime_sod.tiling import merge as merge_module
from maritime_sod.tiling.boxes import box_ios, box_iou
from maritime_sod.tiling.merge import greedy_nmm, nmm, nms


def random_inputs(n, seed, size=200.0, max_side=40.0, integer=False, score_levels=0, num_labels=3, zero_area=0):
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g) * size
    wh = torch.rand(n, 2, generator=g) * max_side
    if zero_area:
        wh[:zero_area, 0] = 0.0
    boxes = torch.cat((xy, xy + wh), dim=1)
    if integer:
        boxes = boxes.round()
    if score_levels:
        scores = torch.randint(0, score_levels, (n,), generator=g).float() / score_levels
    else:
        scores = torch.rand(n, generator=g)
    return boxes, scores, torch.randint(0, num_labels, (n,), generator=g)


def clustered(n, centers, seed, spread=4.0):
    """``n`` boxes of 30-40 px jittered around a few centres (two classes): nearly every pair overlaps."""
    g = torch.Generator().manual_seed(seed)
    c = torch.rand(centers, 2, generator=g) * 1000
    xy = c[torch.randint(0, centers, (n,), generator=g)] + torch.randn(n, 2, generator=g) * spread
    boxes = torch.cat((xy, xy + 30 + torch.rand(n, 2, generator=g) * 10), dim=1)
    return boxes, torch.rand(n, generator=g), torch.randint(0, 2, (n,), generator=g)


def ref_groups(boxes, scores, labels, threshold, metric, class_agnostic, strict, transitive):
    """Literal O(N^2) reference: keepers in (score desc, index asc) order take unassigned matches."""
    m = (box_ios(boxes, boxes) if metric == "ios" else box_iou(boxes, boxes)).double().numpy()
    match = m > threshold if strict else m >= threshold
    if not class_agnostic:
        lab = labels.numpy()
        match &= lab[:, None] == lab[None, :]
    np.fill_diagonal(match, False)
    s = scores.tolist()
    assigned = np.zeros(len(s), dtype=bool)
    groups = []
    for i in sorted(range(len(s)), key=lambda k: (-s[k], k)):
        if assigned[i]:
            continue
        assigned[i] = True
        group, frontier = [i], [i]
        while frontier:
            new = np.flatnonzero(match[frontier].any(axis=0) & ~assigned)
            assigned[new] = True
            group += new.tolist()
            frontier = new.tolist() if transitive else []
        groups.append(group)
    return groups


def dense(monkeypatch, block=16):
    monkeypatch.setattr(merge_module, "_DENSE_PAIRS", 0)
    monkeypatch.setattr(merge_module, "_DENSE_BLOCK", block)


CASES = [
    dict(n=0, seed=0),
    dict(n=1, seed=1),
    dict(n=2, seed=2, size=5.0),
    dict(n=80, seed=3, zero_area=5),
    dict(n=150, seed=4, integer=True, score_levels=4),
    dict(n=300, seed=5, size=100.0, score_levels=10),
    dict(n=400, seed=6, integer=True, max_side=10.0, size=60.0),
    dict(n=250, seed=9, size=60.0, num_labels=1),
]


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("metric", ["ios", "iou"])
@pytest.mark.parametrize("class_agnostic", [False, True])
def test_dense_paths_equal_the_default_engine(monkeypatch, case, metric, class_agnostic):
    boxes, scores, labels = random_inputs(**case)
    want = [f(boxes, scores, labels, 0.5, metric, class_agnostic) for f in (greedy_nmm, nmm)]
    monkeypatch.setattr(merge_module, "_TORCHVISION_NMS", False)
    want_keep = nms(boxes, scores, labels, 0.4, metric, class_agnostic)
    dense(monkeypatch)
    for f, w in zip((greedy_nmm, nmm), want):
        got = f(boxes, scores, labels, 0.5, metric, class_agnostic)
        for a, b in zip(got, w):
            assert a.dtype == b.dtype and torch.equal(a, b)
    assert torch.equal(nms(boxes, scores, labels, 0.4, metric, class_agnostic), want_keep)


@pytest.mark.parametrize("transitive", [False, True])
def test_dense_paths_equal_the_literal_reference(monkeypatch, transitive):
    boxes, scores, labels = random_inputs(200, 21, size=70.0, integer=True, score_levels=6)
    dense(monkeypatch, block=12)
    f = nmm if transitive else greedy_nmm
    b, s, l = f(boxes, scores, labels, 0.5, "ios")
    groups = ref_groups(boxes, scores, labels, 0.5, "ios", False, strict=False, transitive=transitive)
    assert len(groups) == b.shape[0]
    keepers = torch.tensor([g[0] for g in groups])
    assert torch.equal(s, scores[keepers]) and torch.equal(l, labels[keepers])
    for row, g in zip(b, groups):
        member = boxes[g]
        assert torch.equal(row, torch.cat((member[:, :2].min(0).values, member[:, 2:].max(0).values)))
    keep = nms(boxes, scores, labels, 0.5, "ios")
    ref = ref_groups(boxes, scores, labels, 0.5, "ios", False, strict=True, transitive=False)
    assert keep.tolist() == [g[0] for g in ref]


def test_a_dense_cluster_takes_the_bounded_path_and_gives_the_same_result(monkeypatch):
    """2500 boxes on two objects: about 1.5M candidate pairs. With the dense threshold lowered the bounded paths
    run (the default path's full match list is never built) and agree with the default path."""
    boxes, scores, labels = clustered(2500, centers=2, seed=3)
    want = [f(boxes, scores, labels, 0.5, "ios") for f in (greedy_nmm, nmm)]
    monkeypatch.setattr(merge_module, "_TORCHVISION_NMS", False)
    want_keep = nms(boxes, scores, labels, 0.5, "iou")
    monkeypatch.setattr(merge_module, "_DENSE_PAIRS", 100_000)

    def refuse(*args, plan=None, **kwargs):
        if plan is not None:  # the whole set's match list: exactly what the dense path must avoid
            raise AssertionError("full match list built on a dense input")
        return original(*args, **kwargs)

    original = merge_module._match_pairs
    monkeypatch.setattr(merge_module, "_match_pairs", refuse)
    for f, w in zip((greedy_nmm, nmm), want):
        for a, b in zip(f(boxes, scores, labels, 0.5, "ios"), w):
            assert torch.equal(a, b)
    assert torch.equal(nms(boxes, scores, labels, 0.5, "iou"), want_keep)
    assert want[0][0].shape[0] < 100  # a handful of merged boxes per object and class


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("class_agnostic", [False, True])
def test_torchvision_nms_path_equals_the_engine(monkeypatch, seed, class_agnostic):
    """Ties in score (score_levels) and exact IoU ties (integer boxes) included."""
    boxes, scores, labels = random_inputs(400, seed, size=120.0, integer=seed == 1, score_levels=5 * seed)
    for threshold in (0.0, 0.3, 0.5, 1.0):
        fast = nms(boxes, scores, labels, threshold, "iou", class_agnostic)
        monkeypatch.setattr(merge_module, "_TORCHVISION_NMS", False)
        slow = nms(boxes, scores, labels, threshold, "iou", class_agnostic)
        monkeypatch.setattr(merge_module, "_TORCHVISION_NMS", True)
        assert torch.equal(fast, slow)


def test_torchvision_nms_keeps_dtype_and_zero_area_boxes():
    boxes = torch.tensor([[0, 0, 10, 10], [0, 0, 10, 10], [5, 5, 5, 9], [5, 5, 5, 9]], dtype=torch.float64)
    scores = torch.tensor([0.5, 0.9, 0.3, 0.3], dtype=torch.float64)
    # the duplicate with the lower score goes; zero-area boxes match nothing, not even each other
    assert nms(boxes, scores, None, 0.5).tolist() == [1, 2, 3]
    assert nms(boxes.half(), scores.half(), None, 0.5).tolist() == [1, 2, 3]
