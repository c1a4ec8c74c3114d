"""maritime_sod.tiling.merge.class_consensus: one box per object across classes, per-class scores kept."""
import pytest
import torch

from maritime_sod.tiling.merge import class_consensus


def test_one_box_per_object_keeps_every_class_score():
    # a buoy seen as buoy (0.7), jetski (0.4) and swimmer (0.3) with nearly the same box; a boat elsewhere
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [0.5, 0.0, 10.0, 10.0], [0.0, 0.5, 10.0, 10.5],
                          [50.0, 50.0, 90.0, 70.0]])
    scores = torch.tensor([0.7, 0.4, 0.3, 0.9])
    labels = torch.tensor([5, 3, 1, 2])
    b, s, l, cs = class_consensus(boxes, scores, labels, num_classes=6)
    assert b.tolist() == [[50.0, 50.0, 90.0, 70.0], [0.0, 0.0, 10.0, 10.0]]
    assert s.tolist() == pytest.approx([0.9, 0.7]) and l.tolist() == [2, 5]
    assert cs[1].tolist() == pytest.approx([0.0, 0.3, 0.0, 0.4, 0.0, 0.7])
    assert cs[0].tolist() == pytest.approx([0.0, 0.0, 0.9, 0.0, 0.0, 0.0])


def test_separate_objects_stay_and_empty_input():
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [8.0, 0.0, 18.0, 10.0]])  # IoU 2/18 < 0.5
    _, s, l, cs = class_consensus(boxes, torch.tensor([0.6, 0.5]), torch.tensor([1, 1]), num_classes=2)
    assert l.tolist() == [1, 1] and cs.shape == (2, 2)
    b, s, l, cs = class_consensus(torch.zeros(0, 4), torch.zeros(0), torch.zeros(0, dtype=torch.int64), 6)
    assert b.shape == (0, 4) and cs.shape == (0, 6)
    with pytest.raises(ValueError, match="labels: expected class ids < num_classes=2, got 5"):
        class_consensus(boxes, torch.tensor([0.6, 0.5]), torch.tensor([1, 5]), num_classes=2)


def test_random_property_kept_boxes_do_not_overlap_and_scores_bound():
    g = torch.Generator().manual_seed(0)
    xy = torch.rand(300, 2, generator=g) * 200
    wh = torch.rand(300, 2, generator=g) * 30 + 2
    boxes = torch.cat([xy, xy + wh], 1)
    scores = torch.rand(300, generator=g)
    labels = torch.randint(1, 6, (300,), generator=g)
    b, s, l, cs = class_consensus(boxes, scores, labels, num_classes=6, threshold=0.5)
    from maritime_sod.tiling.boxes import box_iou

    iou = box_iou(b, b) - torch.eye(b.shape[0])
    assert float(iou.max()) < 0.5
    assert torch.equal(cs.max(dim=1).values, s) and torch.equal(cs.argmax(dim=1), l)
    assert bool((cs <= scores.max()).all())
