"""maritime_sod.eval.rescue: swimmer recall at <= F false alarms per image, hand-computed cases, evaluate, CLI."""
import json

import numpy as np
import pytest

from maritime_sod.cli import main
from maritime_sod.eval import evaluate_coco, format_metrics, recall_at_fppi, rescue_key

SWIMMER, BOAT = 1, 2


def _image(i):
    return {"id": i, "file_name": f"{i}.jpg", "width": 400, "height": 400}


def _ann(k, image_id, cat, bbox, crowd=0):
    return {"id": k, "image_id": image_id, "category_id": cat, "bbox": list(bbox), "iscrowd": crowd}


def _det(image_id, cat, bbox, score):
    return {"image_id": image_id, "category_id": cat, "bbox": list(bbox), "score": score}


A, B, C = (10, 10, 20, 20), (100, 100, 20, 20), (200, 200, 20, 20)
EMPTY = [(300, 10, 20, 20), (10, 300, 20, 20), (300, 300, 20, 20)]


@pytest.fixture()
def two_images():
    """Image 1: swimmers at A and B; image 2: a swimmer at C. Swimmer detections, best first:
    0.9 A (hit), 0.8 empty (false alarm), 0.7 C (hit), 0.6 empty (FA), 0.5 B (hit), 0.4 empty (FA)."""
    gt = {"images": [_image(1), _image(2)],
          "annotations": [_ann(1, 1, SWIMMER, A), _ann(2, 1, SWIMMER, B), _ann(3, 2, SWIMMER, C)]}
    dets = [_det(1, SWIMMER, A, 0.9), _det(1, SWIMMER, EMPTY[0], 0.8), _det(2, SWIMMER, C, 0.7),
            _det(2, SWIMMER, EMPTY[1], 0.6), _det(1, SWIMMER, B, 0.5), _det(2, SWIMMER, EMPTY[2], 0.4)]
    return gt, dets


def test_budget_of_one_false_alarm_per_image(two_images):
    gt, dets = two_images
    # 2 images -> at most 2 false alarms: threshold 0.5 keeps 3 hits and 2 FAs; 0.4 would make 3 FAs.
    r = recall_at_fppi(gt, dets)
    assert r == {"recall": 1.0, "threshold": 0.5, "fppi": 1.0, "num_gt": 3, "num_images": 2,
                 "num_true_positives": 3, "num_false_alarms": 2, "category_id": 1, "max_fppi": 1.0, "iou": 0.5}


@pytest.mark.parametrize("max_fppi, threshold, recall, fppi", [
    (0.5, 0.7, 2 / 3, 0.5),   # at most 1 FA: down to 0.7 (hits A, C; FA 0.8)
    (0.0, 0.9, 1 / 3, 0.0),   # no FA: only the top detection
    (10.0, 0.4, 1.0, 1.5),    # everything fits: the lowest score
])
def test_other_budgets(two_images, max_fppi, threshold, recall, fppi):
    r = recall_at_fppi(*two_images, max_fppi=max_fppi)
    assert (r["threshold"], r["fppi"]) == (threshold, fppi)
    assert r["recall"] == pytest.approx(recall)


def test_images_without_swimmers_widen_the_budget(two_images):
    gt, dets = two_images
    gt = dict(gt, images=gt["images"] + [_image(3), _image(4)])  # 4 images: 4 false alarms allowed at 1 FPPI
    r = recall_at_fppi(gt, dets, max_fppi=0.5)  # 2 FAs allowed: as 1 FPPI on 2 images
    assert (r["threshold"], r["recall"], r["fppi"], r["num_images"]) == (0.5, 1.0, 0.5, 4)


def test_class_aware_false_alarms():
    """A swimmer box on a boat is a false alarm; a boat box on a swimmer is neither a hit nor a swimmer alarm."""
    gt = {"images": [_image(1)], "annotations": [_ann(1, 1, SWIMMER, A), _ann(2, 1, BOAT, B)]}
    dets = [_det(1, BOAT, A, 0.95), _det(1, SWIMMER, B, 0.9)]
    r = recall_at_fppi(gt, dets)
    assert (r["recall"], r["threshold"], r["num_false_alarms"], r["num_true_positives"]) == (0.0, 0.9, 1, 0)
    r = recall_at_fppi(gt, dets, max_fppi=0.5)  # the one swimmer box already exceeds the budget: nothing kept
    assert (r["recall"], r["threshold"], r["fppi"], r["num_false_alarms"]) == (0.0, None, 0.0, 0)
    # the boat class measured the same way: its box on the swimmer is its false alarm
    r = recall_at_fppi(gt, dets, category_id=BOAT)
    assert (r["recall"], r["threshold"], r["num_false_alarms"]) == (0.0, 0.95, 1)


def test_duplicates_are_false_alarms_and_crowd_regions_are_ignored():
    gt = {"images": [_image(1)], "annotations": [_ann(1, 1, SWIMMER, A), _ann(2, 1, SWIMMER, (150, 150, 100, 100), 1)]}
    dets = [_det(1, SWIMMER, (160, 160, 20, 20), 0.95),  # inside the crowd region: ignored
            _det(1, SWIMMER, A, 0.9),                     # hit
            _det(1, SWIMMER, (11, 10, 20, 20), 0.8)]      # duplicate of A: false alarm
    r = recall_at_fppi(gt, dets, max_fppi=0.0)
    assert (r["recall"], r["threshold"], r["num_gt"], r["num_false_alarms"]) == (1.0, 0.9, 1, 0)
    r = recall_at_fppi(gt, dets, max_fppi=1.0)
    assert (r["threshold"], r["fppi"], r["num_false_alarms"]) == (0.8, 1.0, 1)


def test_iou_threshold_of_a_hit():
    gt = {"images": [_image(1)], "annotations": [_ann(1, 1, SWIMMER, (0, 0, 20, 20))]}
    shifted = [_det(1, SWIMMER, (10, 0, 20, 20), 0.9)]  # IoU = 200 / 600 = 1/3
    assert recall_at_fppi(gt, shifted, iou=0.5)["num_false_alarms"] == 1
    assert recall_at_fppi(gt, shifted, iou=0.3)["recall"] == 1.0


def test_ties_are_kept_or_dropped_together():
    gt = {"images": [_image(1)], "annotations": [_ann(1, 1, SWIMMER, A), _ann(2, 1, SWIMMER, B)]}
    dets = [_det(1, SWIMMER, A, 0.9), _det(1, SWIMMER, B, 0.7), _det(1, SWIMMER, C, 0.7)]
    r = recall_at_fppi(gt, dets, max_fppi=0.0)  # 0.7 would bring a hit and a false alarm: stop at 0.9
    assert (r["threshold"], r["recall"]) == (0.9, 0.5)


def test_empty_cases():
    gt = {"images": [_image(1)], "annotations": [_ann(1, 1, BOAT, A)]}
    r = recall_at_fppi(gt, [_det(1, SWIMMER, A, 0.5)])
    assert (r["recall"], r["num_gt"], r["threshold"], r["num_false_alarms"]) == (-1.0, 0, 0.5, 1)
    r = recall_at_fppi({"images": [_image(1)], "annotations": [_ann(1, 1, SWIMMER, A)]}, [])
    assert (r["recall"], r["threshold"], r["fppi"], r["num_gt"]) == (0.0, None, 0.0, 1)


def _reference(gt, dets, max_fppi, iou=0.5):
    """Independent brute force (no crowd): greedy per image by score, then every threshold tried."""
    def box_iou(a, b):
        ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
        iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
        inter = ix * iy
        return inter / (a[2] * a[3] + b[2] * b[3] - inter)

    sw = [d for d in dets if d["category_id"] == SWIMMER]
    hit = []
    for image in gt["images"]:
        boxes = [a["bbox"] for a in gt["annotations"] if a["image_id"] == image["id"] and a["category_id"] == SWIMMER]
        taken = [False] * len(boxes)
        for d in sorted([d for d in sw if d["image_id"] == image["id"]], key=lambda d: -d["score"]):
            best, best_iou = -1, iou
            for j, g in enumerate(boxes):
                v = box_iou(d["bbox"], g)
                if not taken[j] and v >= best_iou:
                    best, best_iou = j, v
            if best >= 0:
                taken[best] = True
            hit.append((d["score"], best >= 0))
    n_gt = sum(1 for a in gt["annotations"] if a["category_id"] == SWIMMER)
    best = (0.0, None)
    for s in sorted({h[0] for h in hit}):
        tp = sum(1 for sc, h in hit if sc >= s and h)
        fa = sum(1 for sc, h in hit if sc >= s and not h)
        if fa / len(gt["images"]) <= max_fppi:
            return tp / n_gt, s
    return best


@pytest.mark.parametrize("seed", range(4))
def test_matches_a_brute_force_reference_on_random_scenes(seed):
    rng = np.random.default_rng(seed)
    images, anns, dets = [], [], []
    for i in range(1, 7):
        images.append(_image(i))
        for _ in range(int(rng.integers(0, 5))):
            x, y = rng.uniform(0, 360, 2)
            anns.append(_ann(len(anns) + 1, i, int(rng.choice([SWIMMER, BOAT])), (x, y, 24, 24)))
            for _ in range(int(rng.integers(0, 3))):  # hits, duplicates, misplaced boxes, other classes
                dx, dy = rng.normal(0, 3, 2)
                dets.append(_det(i, int(rng.choice([SWIMMER, BOAT])), (x + dx, y + dy, 24, 24),
                                 float(np.round(rng.uniform(0, 1), 2))))
        for _ in range(int(rng.integers(0, 4))):
            dets.append(_det(i, SWIMMER, (*rng.uniform(0, 360, 2), 20, 20), float(np.round(rng.uniform(0, 1), 2))))
    gt = {"images": images, "annotations": anns}
    if not any(a["category_id"] == SWIMMER for a in anns):
        pytest.skip("no swimmer drawn")
    for max_fppi in (0.0, 0.5, 1.0, 3.0):
        r = recall_at_fppi(gt, dets, max_fppi=max_fppi)
        recall, threshold = _reference(gt, dets, max_fppi)
        assert (r["recall"], r["threshold"]) == (pytest.approx(recall), threshold)


@pytest.mark.parametrize("kwargs, match", [
    ({"max_fppi": -1}, "max_fppi"), ({"max_fppi": float("nan")}, "max_fppi"), ({"max_fppi": "1"}, "max_fppi"),
    ({"iou": 0.0}, "iou"), ({"iou": 1.5}, "iou"), ({"category_id": "swimmer"}, "category_id"),
])
def test_bad_arguments(two_images, kwargs, match):
    with pytest.raises(ValueError, match=match):
        recall_at_fppi(*two_images, **kwargs)


def test_in_evaluate_coco_and_its_table(two_images):
    gt, dets = two_images
    r = evaluate_coco(gt, dets)
    assert r["swimmer_recall_at_1fppi"] == 1.0 and r["rescue"]["threshold"] == 0.5
    assert rescue_key(0.5) == "swimmer_recall_at_0.5fppi"
    assert evaluate_coco(gt, dets, max_fppi=0.5)["swimmer_recall_at_0.5fppi"] == pytest.approx(2 / 3)
    assert "swimmer recall at <= 1 false alarm / image (IoU 0.5): 1.0000 (score >= 0.500, 1.00 false alarms / " \
           "image, 3 of 3 swimmers, 2 images)" in format_metrics(r)
    assert "rescue" not in evaluate_coco(gt, [_det(1, BOAT, A, 0.5)], categories=[BOAT])  # swimmers not evaluated
    with pytest.raises(ValueError, match="max_fppi"):
        evaluate_coco(gt, dets, max_fppi=-0.5)


def test_cli_json_and_flag(two_images, tmp_path, capsys):
    gt, dets = two_images
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "pred.json").write_text(json.dumps(dets))
    args = ["evaluate", str(tmp_path / "gt.json"), str(tmp_path / "pred.json")]
    assert main(args + ["--json", "--max-fppi", "0.5"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["swimmer_recall_at_0.5fppi"] == pytest.approx(2 / 3) and out["rescue"]["threshold"] == 0.7
    assert main(args) == 0
    assert "swimmer recall at <= 1 false alarm / image" in capsys.readouterr().out
    assert main(args + ["--max-fppi", "-1"]) == 2  # the CLI reports errors as one line, exit code 2
    assert "--max-fppi: expected a finite number >= 0" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------------------------
# recall_at_fppi_interval: bootstrap over images
# ----------------------------------------------------------------------------------------------------------------
def test_interval_values_by_hand(two_images):
    from maritime_sod.eval import recall_at_fppi_interval

    # At most 0.5 false alarms per image. A resample draws two images with replacement:
    # images 1 and 2 (either order): the set as given, recall 2/3 (threshold 0.7);
    # image 1 twice: hits 0.9 x2, false alarms 0.8 x2 (2 > 1 allowed: the tie goes as a whole), so threshold 0.9:
    #   2 of its 4 swimmers, 0.5;
    # image 2 twice: hits 0.7 x2, false alarms 0.6 x2: threshold 0.7, 2 of 2 swimmers, 1.0.
    # Probabilities 1/2, 1/4, 1/4: mean 0.7083, central 95 % interval [0.5, 1.0].
    r = recall_at_fppi_interval(*two_images, max_fppi=0.5, num_samples=4000, seed=1)
    assert r["recall"] == pytest.approx(2 / 3)
    assert (r["low"], r["high"]) == (0.5, 1.0)
    assert r["mean"] == pytest.approx(0.25 * 0.5 + 0.5 * 2 / 3 + 0.25 * 1.0, abs=0.01)
    assert r["num_samples"] == 4000 and r["seed"] == 1 and r["level"] == 0.95


def test_interval_of_one_image_is_its_value_and_resamples_without_swimmers_are_left_out():
    from maritime_sod.eval import recall_at_fppi_interval

    gt = {"images": [_image(1)], "annotations": [_ann(1, 1, SWIMMER, A), _ann(2, 1, SWIMMER, B)]}
    dets = [_det(1, SWIMMER, A, 0.9), _det(1, SWIMMER, EMPTY[0], 0.8)]
    r = recall_at_fppi_interval(gt, dets, num_samples=50)
    assert r["recall"] == r["low"] == r["high"] == r["mean"] == 0.5 and r["num_samples"] == 50
    # a second image without swimmers: the resamples that draw it twice have no swimmer and are not counted
    gt2 = {"images": [_image(1), _image(2)], "annotations": gt["annotations"]}
    r2 = recall_at_fppi_interval(gt2, dets, num_samples=400, seed=0)
    assert 0 < r2["num_samples"] < 400
    assert r2["low"] == r2["high"] == 0.5  # budget 2 false alarms: image 1 drawn twice brings 2, which fit


@pytest.mark.parametrize("kwargs, message", [
    (dict(level=1.0), r"level: expected a number in \(0(\.0)?, 1(\.0)?\), got 1.0"),
    (dict(num_samples=0), "num_samples: expected an int >= 1, got 0"),
    (dict(max_fppi=-1), "max_fppi: expected a finite number >= 0"),
])
def test_interval_errors(two_images, kwargs, message):
    from maritime_sod.eval import recall_at_fppi_interval

    with pytest.raises(ValueError, match=message):
        recall_at_fppi_interval(*two_images, **kwargs)
