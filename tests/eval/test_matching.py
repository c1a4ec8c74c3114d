"""maritime_sod.eval.matching: COCO's greedy per-detection verdicts, every detection judged."""
import numpy as np
import pytest

from maritime_sod.eval import coco_match, evaluate_coco
from maritime_sod.eval.matching import FALSE_POSITIVE, IGNORED, NOT_EVALUATED, TRUE_POSITIVE


def _gt():
    return {"images": [{"id": 1, "file_name": "a", "width": 300, "height": 300},
                       {"id": 2, "file_name": "b", "width": 300, "height": 300}],
            "annotations": [{"id": 10, "image_id": 1, "category_id": 1, "bbox": [0, 0, 20, 20]},
                            {"id": 11, "image_id": 1, "category_id": 2, "bbox": [100, 100, 40, 40]},
                            {"id": 12, "image_id": 2, "category_id": 1, "bbox": [50, 50, 100, 100], "iscrowd": 1}]}


def test_verdicts_and_matched_ground_truth():
    dets = [{"image_id": 1, "category_id": 1, "bbox": [1, 0, 20, 20], "score": 0.5},   # hit (IoU 19/21)
            {"image_id": 1, "category_id": 1, "bbox": [0, 0, 20, 20], "score": 0.9},   # better score: it takes the GT
            {"image_id": 1, "category_id": 2, "bbox": [0, 0, 20, 20], "score": 0.8},   # boat box on the swimmer
            {"image_id": 2, "category_id": 1, "bbox": [60, 60, 10, 10], "score": 0.7},  # inside the crowd box
            {"image_id": 2, "category_id": 0, "bbox": [0, 0, 5, 5], "score": 0.7}]      # category 0: not evaluated
    m = coco_match(_gt(), dets)
    assert m.categories == [1, 2]
    assert m.status.tolist() == [FALSE_POSITIVE, TRUE_POSITIVE, FALSE_POSITIVE, IGNORED, NOT_EVALUATED]
    assert m.gt_index.tolist() == [-1, 0, -1, 2, -1]  # rows of the GT annotations list
    assert m.num_gt == {1: 1, 2: 1} and m.num_images == 2  # the crowd box is not counted
    assert m.scores.tolist() == [0.5, 0.9, 0.8, 0.7, 0.7] and m.labels.tolist() == [1, 1, 2, 1, 0]


def test_no_cap_of_100_detections_per_image():
    """COCO's AP looks at the 100 best per image and class; the verdicts cover every detection."""
    gt = {"images": [{"id": 1, "file_name": "a", "width": 3000, "height": 300}],
          "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [2900, 0, 20, 20]}]}
    dets = [{"image_id": 1, "category_id": 1, "bbox": [25 * i, 100, 20, 20], "score": 0.9 - i * 1e-3}
            for i in range(110)]
    dets.append({"image_id": 1, "category_id": 1, "bbox": [2900, 0, 20, 20], "score": 0.01})  # rank 111
    m = coco_match(gt, dets)
    assert (m.status == FALSE_POSITIVE).sum() == 110 and m.status[-1] == TRUE_POSITIVE
    assert evaluate_coco(gt, dets)["AR100"] == 0.0  # COCO's own cut drops it


def test_empty_and_bad_input():
    m = coco_match(_gt(), [])
    assert m.status.shape == (0,) and m.gt_index.dtype == np.int64
    with pytest.raises(ValueError, match="iou"):
        coco_match(_gt(), [], iou=0.0)
    with pytest.raises(ValueError, match="not in ground truth"):
        coco_match(_gt(), [{"image_id": 5, "category_id": 1, "bbox": [0, 0, 1, 1], "score": 0.5}])
