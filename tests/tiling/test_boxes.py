"""Tests of maritime_sod/tiling/boxes.py: areas, IoU / IoS matrices, clipping, conversions, validation."""
import pytest
import torch
import torchvision

from maritime_sod.tiling.boxes import (
    box_area,
    box_cover,
    box_ios,
    box_iou,
    box_pair_metric,
    check_boxes,
    clip_boxes,
    xywh_to_xyxy,
    xyxy_to_xywh,
)


def random_boxes(n, seed, size=100.0, max_side=40.0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g) * size
    wh = 0.5 + torch.rand(n, 2, generator=g) * max_side
    return torch.cat((xy, xy + wh), dim=1).to(dtype)


A = torch.tensor([[0.0, 0.0, 10.0, 10.0]])  # area 100


def test_area_hand_made():
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [2.0, 3.0, 5.0, 7.0], [1.0, 1.0, 1.0, 5.0]])
    assert box_area(boxes).tolist() == [100.0, 12.0, 0.0]


def test_iou_ios_hand_made():
    b = torch.tensor(
        [
            [5.0, 0.0, 15.0, 10.0],  # half overlap: inter 50, union 150
            [2.0, 2.0, 4.0, 4.0],  # inside A: inter 4, IoS 1
            [10.0, 0.0, 20.0, 10.0],  # touching edge: inter 0
            [30.0, 30.0, 40.0, 40.0],  # disjoint
            [0.0, 0.0, 10.0, 10.0],  # identical
        ]
    )
    iou = box_iou(A, b)[0]
    ios = box_ios(A, b)[0]
    assert iou.tolist() == pytest.approx([50 / 150, 4 / 100, 0.0, 0.0, 1.0])
    assert ios.tolist() == pytest.approx([0.5, 1.0, 0.0, 0.0, 1.0])
    assert float(ios[0]) == 0.5  # exact, used by the merge threshold tests


def test_ios_is_symmetric_and_le_one():
    a = random_boxes(30, 0)
    b = random_boxes(20, 1)
    ios = box_ios(a, b)
    assert torch.equal(ios, box_ios(b, a).T)
    assert bool((ios <= 1).all()) and bool((ios >= 0).all())
    assert bool((ios >= box_iou(a, b)).all())


def test_degenerate_boxes_give_zero_not_nan():
    point = torch.tensor([[3.0, 3.0, 3.0, 3.0]])
    line = torch.tensor([[0.0, 5.0, 10.0, 5.0]])
    for m in (box_iou(point, point), box_ios(point, A), box_ios(line, A), box_iou(line, line)):
        assert not bool(m.isnan().any())
        assert float(m.sum()) == 0.0


def test_iou_matches_torchvision_bitwise():
    a = random_boxes(50, 2)
    b = random_boxes(70, 3)
    assert torch.equal(box_iou(a, b), torchvision.ops.box_iou(a, b))
    assert torch.equal(box_area(a), torchvision.ops.box_area(a))


def test_pair_metric_equals_matrix_entries():
    a = random_boxes(40, 4)
    b = random_boxes(40, 5)
    idx = torch.arange(40)
    assert torch.equal(box_pair_metric(a, b, "iou"), box_iou(a, b)[idx, idx])
    assert torch.equal(box_pair_metric(a, b, "ios"), box_ios(a, b)[idx, idx])


@pytest.mark.parametrize("n,m", [(0, 3), (3, 0), (0, 0)])
def test_empty_inputs(n, m):
    a = random_boxes(n, 6)
    b = random_boxes(m, 7)
    for f in (box_iou, box_ios):
        out = f(a, b)
        assert out.shape == (n, m) and out.dtype == torch.float32
    assert box_area(a).shape == (n,)
    assert clip_boxes(a, 10, 10).shape == (n, 4)
    assert xywh_to_xyxy(a).shape == (n, 4)
    assert check_boxes(a) is a


def test_half_precision_is_upcast():
    a = random_boxes(5, 8, dtype=torch.float16)
    assert box_iou(a, a).dtype == torch.float32
    assert torch.allclose(box_iou(a, a), box_iou(a.float(), a.float()))


def test_clip_boxes():
    boxes = torch.tensor([[-5.0, -2.0, 30.0, 8.0], [2.0, 3.0, 4.0, 5.0]])
    out = clip_boxes(boxes, height=6, width=20)
    assert out.tolist() == [[0.0, 0.0, 20.0, 6.0], [2.0, 3.0, 4.0, 5.0]]
    assert boxes[0, 0] == -5.0  # input untouched


def test_coco_conversion_round_trip():
    xywh = torch.tensor([[10.0, 20.0, 5.0, 7.0]])
    assert xywh_to_xyxy(xywh).tolist() == [[10.0, 20.0, 15.0, 27.0]]
    boxes = random_boxes(20, 9)
    assert torch.allclose(xywh_to_xyxy(xyxy_to_xywh(boxes)), boxes)


def test_check_boxes_accepts_valid():
    boxes = random_boxes(10, 10)
    assert check_boxes(boxes) is boxes


@pytest.mark.parametrize(
    "value,match",
    [
        (torch.zeros(3), r"boxes: expected a Tensor\[N, 4\], got shape \(3,\)"),
        (torch.zeros(2, 5), r"boxes: expected a Tensor\[N, 4\], got shape \(2, 5\)"),
        (torch.zeros(2, 4, dtype=torch.int64), r"boxes: expected a floating dtype, got torch.int64"),
        ([[0, 0, 1, 1]], r"boxes: expected a Tensor\[N, 4\], got list"),
        (torch.tensor([[0.0, 0, 1, 1], [5.0, 0, 4, 1]]), r"x2 >= x1 .*row 1 = \[5.0, 0.0, 4.0, 1.0\]"),
        (torch.tensor([[0.0, 3, 1, 1]]), r"row 0"),
        (torch.tensor([[0.0, 0, float("nan"), 1]]), r"finite values .*row 0"),
    ],
)
def test_check_boxes_errors(value, match):
    with pytest.raises(ValueError, match=match):
        check_boxes(value)


def test_check_boxes_names_the_argument():
    with pytest.raises(ValueError, match=r"^gt_boxes: "):
        check_boxes(torch.tensor([[1.0, 0, 0, 1]]), name="gt_boxes")


def test_matrix_functions_check_shapes():
    with pytest.raises(ValueError, match=r"boxes2: expected a Tensor\[N, 4\]"):
        box_iou(A, torch.zeros(4))
    with pytest.raises(ValueError, match="metric: expected one of"):
        box_pair_metric(A, A, "giou")
    with pytest.raises(ValueError, match="boxes2: expected 1 rows"):
        box_pair_metric(A, torch.zeros(2, 4))
    with pytest.raises(ValueError, match="height: expected a positive number, got 0"):
        clip_boxes(A, 0, 10)


def test_device_parity(device, float_dtype):
    a = random_boxes(100, 11).to(float_dtype)
    b = random_boxes(80, 12).to(float_dtype)
    for f in (box_iou, box_ios):
        out = f(a.to(device), b.to(device))
        assert out.device.type == device.type and out.dtype == float_dtype
        assert torch.allclose(out.cpu(), f(a, b))


def test_clip_to_windows(float_dtype):
    from maritime_sod.tiling import clip_to_windows

    boxes = torch.tensor([[-5.0, 3.0, 50.0, 60.0], [10.0, 10.0, 20.0, 20.0]], dtype=float_dtype)
    per_box = clip_to_windows(boxes, torch.tensor([[0, 0, 40, 40], [12, 0, 100, 15]]))
    assert per_box.tolist() == [[0.0, 3.0, 40.0, 40.0], [12.0, 10.0, 20.0, 15.0]] and per_box.dtype == float_dtype
    one = clip_to_windows(boxes, torch.tensor([0, 0, 40, 40]))
    assert one.tolist() == [[0.0, 3.0, 40.0, 40.0], [10.0, 10.0, 20.0, 20.0]]
    assert clip_to_windows(torch.zeros(0, 4), torch.zeros(0, 4)).shape == (0, 4)


# ---------------------------------------------------------------------------------------------- batched_nms_topk
def clustered_candidates(n, seed, clusters=30):
    """A detector's candidates: `n` jittered copies of `clusters` objects, 5 classes, distinct random scores."""
    g = torch.Generator().manual_seed(seed)
    centres = random_boxes(clusters, seed, size=600.0, max_side=30.0)
    pick = torch.randint(0, clusters, (n,), generator=g)
    boxes = centres[pick] + torch.randn(n, 4, generator=g) * 2.0
    boxes[:, 2:] = torch.maximum(boxes[:, 2:], boxes[:, :2] + 0.5)
    return boxes, torch.rand(n, generator=g), torch.randint(0, 5, (n,), generator=g)


@pytest.mark.parametrize("n, k, first", [(3000, 100, 400), (3000, 100, 1), (500, 100, 400), (50, 100, 10),
                                         (2000, 1, 16), (4000, 300, 400)])
def test_batched_nms_topk_equals_torchvision_cut_to_k(n, k, first):
    from maritime_sod.tiling.boxes import batched_nms_topk

    for seed in range(3):
        boxes, scores, labels = clustered_candidates(n, seed)
        expected = torchvision.ops.batched_nms(boxes, scores, labels, 0.6)[:k]
        assert torch.equal(batched_nms_topk(boxes, scores, labels, 0.6, k, first=first), expected)


def test_batched_nms_topk_empty_and_errors():
    from maritime_sod.tiling.boxes import batched_nms_topk

    out = batched_nms_topk(torch.zeros(0, 4), torch.zeros(0), torch.zeros(0, dtype=torch.int64), 0.5, 10)
    assert out.shape == (0,) and out.dtype == torch.int64
    # one box per group: all kept whatever they overlap; by decreasing score
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0]] * 3)
    out = batched_nms_topk(boxes, torch.tensor([0.2, 0.9, 0.5]), torch.tensor([0, 1, 2]), 0.5, 10, first=1)
    assert out.tolist() == [1, 2, 0]
    for name, kwargs in (("k", {"k": 0}), ("first", {"k": 3, "first": 0}), ("k", {"k": True})):
        with pytest.raises(ValueError, match=f"{name}: expected an int >= 1"):
            batched_nms_topk(boxes, torch.rand(3), torch.zeros(3, dtype=torch.int64), 0.5, **kwargs)


def test_batched_nms_topk_on_the_device(device):
    from maritime_sod.tiling.boxes import batched_nms_topk

    boxes, scores, labels = clustered_candidates(1000, 4)
    out = batched_nms_topk(boxes.to(device), scores.to(device), labels.to(device), 0.6, 50)
    assert out.device.type == device.type
    assert torch.equal(out.cpu(), torchvision.ops.batched_nms(boxes, scores, labels, 0.6)[:50])


def test_top_score_indices_by_hand(device):
    from maritime_sod.tiling.boxes import top_score_indices

    scores = torch.tensor([0.3, 0.9, 0.5, 0.9, 0.1], device=device)
    # by descending score, the tie (0.9 at 1 and 3) in order of appearance
    assert top_score_indices(scores, 10).tolist() == [1, 3, 2, 0, 4]
    assert top_score_indices(scores, 3).tolist() == [1, 3, 2]
    assert top_score_indices(scores, 10, min_score=0.3).tolist() == [1, 3, 2, 0]  # 0.3 is kept, 0.1 is not
    assert top_score_indices(scores, 2, min_score=0.95).tolist() == []
    out = top_score_indices(scores.new_zeros(0), 5)
    assert out.shape == (0,) and out.dtype == torch.int64 and out.device.type == device.type
    with pytest.raises(ValueError, match="k: expected an int >= 1"):
        top_score_indices(scores, 0)


def test_box_cover_by_hand():
    a = torch.tensor([[0.0, 0.0, 10.0, 10.0],    # a quarter of it inside [5, 15]^2: 25 / 100
                      [2.0, 2.0, 4.0, 4.0],      # all inside the big box
                      [0.0, 0.0, 10.0, 10.0],    # the big box around a small one: 4 / 100 (IoS would say 1)
                      [3.0, 3.0, 3.0, 8.0],      # no area: 0
                      [0.0, 0.0, 2.0, 2.0]])     # disjoint
    b = torch.tensor([[5.0, 5.0, 15.0, 15.0], [0.0, 0.0, 10.0, 10.0], [2.0, 2.0, 4.0, 4.0],
                      [0.0, 0.0, 10.0, 10.0], [5.0, 5.0, 6.0, 6.0]])
    assert box_cover(a, b).tolist() == pytest.approx([0.25, 1.0, 0.04, 0.0, 0.0])
    assert box_cover(a[:0], b[:0]).shape == (0,)
    with pytest.raises(ValueError, match="boxes2: expected 5 rows like boxes1, got 2"):
        box_cover(a, b[:2])
