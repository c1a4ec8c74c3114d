"""maritime_sod.eval.operating: class-agnostic matching, the F1-best threshold, boxes per object."""
import pytest
import torch

from maritime_sod.eval.operating import boxes_per_object, match_detections, operating_threshold


def _b(*rows):
    return torch.tensor(rows, dtype=torch.float32).reshape(-1, 4)


def test_match_detections_greedy_by_score_each_gt_once():
    gt = _b([0, 0, 10, 10], [20, 20, 30, 30])
    pred = _b([0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30], [50, 50, 60, 60])
    scores = torch.tensor([0.5, 0.9, 0.3, 0.8])
    # 0.9 takes gt 0 (IoU 0.82); 0.8 matches nothing; 0.5 is a duplicate of gt 0; 0.3 takes gt 1
    assert match_detections(pred, scores, gt).tolist() == [False, True, True, False]
    assert match_detections(_b(), torch.zeros(0), gt).tolist() == []
    assert match_detections(pred, scores, _b()).tolist() == [False] * 4


def test_operating_threshold_picks_the_f1_maximum():
    # image 1: gt A, B; predictions A (0.9), clutter (0.8), B (0.4), clutter (0.2)
    # image 2: gt C;    prediction C (0.7)
    gts = [_b([0, 0, 10, 10], [20, 0, 30, 10]), _b([0, 0, 10, 10])]
    preds = [{"boxes": _b([0, 0, 10, 10], [50, 50, 60, 60], [20, 0, 30, 10], [70, 70, 80, 80]),
              "scores": torch.tensor([0.9, 0.8, 0.4, 0.2])},
             {"boxes": _b([0, 0, 10, 10]), "scores": torch.tensor([0.7])}]
    # ranked: 0.9 TP, 0.8 FP, 0.7 TP, 0.4 TP, 0.2 FP  (3 gt)
    # t=0.9: P 1, R 1/3, F1 0.5; t=0.8: P .5, R 1/3, F1 .4; t=0.7: P 2/3, R 2/3, F1 2/3;
    # t=0.4: P 3/4, R 1, F1 6/7 = 0.857; t=0.2: P 3/5, R 1, F1 0.75 -> 0.4
    r = operating_threshold(preds, gts)
    assert r["threshold"] == pytest.approx(0.4)
    assert r["precision"] == pytest.approx(0.75) and r["recall"] == pytest.approx(1.0)
    assert r["f1"] == pytest.approx(6 / 7)
    assert r["num_gt"] == 3 and r["num_images"] == 2
    curve = {round(t, 2): (p, rc, f) for t, p, rc, f in r["curve"]}
    assert curve[0.5] == pytest.approx((2 / 3, 2 / 3, 2 / 3), abs=1e-4)  # keeps 0.9, 0.8, 0.7
    assert curve[0.95] == (0.0, 0.0, 0.0)


def test_operating_threshold_ties_take_the_lower_threshold_and_empty_input():
    gts = [_b([0, 0, 10, 10], [20, 0, 30, 10])]
    # 0.9 TP, 0.6 FP, 0.5 TP: F1 at 0.9 = 2/3 (P 1, R .5); at 0.6 = 0.5; at 0.5 = 2/3 (P 2/3, R 1) -> tie -> 0.5
    preds = [{"boxes": _b([0, 0, 10, 10], [50, 0, 60, 10], [20, 0, 30, 10]), "scores": torch.tensor([0.9, 0.6, 0.5])}]
    assert operating_threshold(preds, gts)["threshold"] == pytest.approx(0.5)
    r = operating_threshold([{"boxes": _b(), "scores": torch.zeros(0)}], [_b()])
    assert r["f1"] == 0.0 and r["num_gt"] == 0
    with pytest.raises(ValueError, match="ground_truth: expected 1 entries"):
        operating_threshold(preds, [])


def test_boxes_per_object():
    preds = [{"boxes": _b([0, 0, 1, 1], [0, 0, 2, 2]), "scores": torch.tensor([0.9, 0.2])}]
    assert boxes_per_object(preds, [_b([0, 0, 1, 1])]) == 2.0
    assert boxes_per_object(preds, [_b([0, 0, 1, 1])], threshold=0.5) == 1.0
    assert boxes_per_object(preds, [_b()]) == float("inf")
