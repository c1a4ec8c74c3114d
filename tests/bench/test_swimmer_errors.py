"""benchmarks.swimmer_errors: the causes of the rescue metric's false alarms and misses, and the oracle, on a
hand-made frame whose counts are worked out below."""
import pytest
import torch

from benchmarks.swimmer_errors import swimmer_errors


def _gt():
    # image 1: swimmers A (0-10) and B (50-60), a boat (100-140); image 2: empty sea
    anns = [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "area": 100, "iscrowd": 0},
            {"id": 2, "image_id": 1, "category_id": 1, "bbox": [50, 50, 10, 10], "area": 100, "iscrowd": 0},
            {"id": 3, "image_id": 1, "category_id": 2, "bbox": [100, 100, 40, 40], "area": 1600, "iscrowd": 0}]
    images = [{"id": i, "width": 300, "height": 300, "file_name": f"{i}.jpg"} for i in (1, 2)]
    cats = [{"id": c, "name": n} for c, n in ((1, "swimmer"), (2, "boat"))]
    return {"images": images, "annotations": anns, "categories": cats}


def test_causes_by_hand_and_the_oracle():
    boxes = torch.tensor([[0, 0, 10, 10],        # 0.9 on A: a hit
                          [50, 50, 56, 56],      # 0.8 inside B: IoU 36 / 100 = 0.36, all inside
                          [0, 0, 10, 10],        # 0.7 A again: a duplicate
                          [100, 100, 140, 140],  # 0.6 a swimmer box on the boat
                          [200, 200, 210, 210]], dtype=torch.float32)  # 0.5 open sea
    preds = [{"image_id": 1, "boxes": boxes, "scores": torch.tensor([0.9, 0.8, 0.7, 0.6, 0.5]),
              "labels": torch.ones(5, dtype=torch.long)},
             {"image_id": 2, "boxes": torch.zeros(0, 4), "scores": torch.zeros(0),
              "labels": torch.zeros(0, dtype=torch.long)}]
    res = swimmer_errors(_gt(), preds)
    # two images: two false alarms allowed; by score: hit, FA, FA, FA -> the threshold is 0.7, recall 1 / 2
    assert res["rescue"]["threshold"] == pytest.approx(0.7) and res["rescue"]["recall"] == 0.5
    assert res["false_alarms"] == {"inside_swimmer": 1, "on_swimmer": 0, "duplicate": 1, "other_class": 0,
                                   "background": 0}
    assert res["misses"] == {"never_boxed": 1, "below_threshold": 0}  # B: no box at IoU >= 0.5 at any score
    # the oracle moves the 0.36 box onto B and NMS merges the duplicate into the 0.9 box: hits A and B, two false
    # alarms (boat, sea) within the budget
    assert res["oracle"]["recall"] == 1.0 and res["oracle"]["num_false_alarms"] == 2
    # with oracle_iou above 0.36 the box stays: B is still missed
    assert swimmer_errors(_gt(), preds, oracle_iou=0.4)["oracle"]["recall"] == 0.5
