"""maritime_sod.eval.stats: paired bootstrap over images, resampled COCO sets, the exact match-table fast path."""
import numpy as np
import pytest

from maritime_sod.eval import (CocoAP, MatchTable, bootstrap_indices, evaluate_coco, paired_bootstrap,
                               percentile_interval, resample_coco)
from maritime_sod.eval.stats import COCO_AP_KEYS


def _image(i):
    return {"id": i, "file_name": f"{i}.jpg", "width": 300, "height": 300}


def _one_object_per_image(n=10):
    """n images with one 50x50 swimmer each; `all_found` detects every one, `half_found` images 1..n/2 only."""
    gt = {"images": [_image(i) for i in range(1, n + 1)],
          "annotations": [{"id": i, "image_id": i, "category_id": 1, "bbox": [10, 10, 50, 50]}
                          for i in range(1, n + 1)]}
    all_found = [{"image_id": i, "category_id": 1, "bbox": [10, 10, 50, 50], "score": 0.9} for i in range(1, n + 1)]
    return gt, all_found, all_found[: n // 2]


def _random_scene(seed, n_images=8):
    rng = np.random.default_rng(seed)
    images, anns, dets = [], [], []
    for i in range(1, n_images + 1):
        images.append(_image(i))
        for _ in range(int(rng.integers(0, 5))):
            s = float(rng.choice([12, 40, 120]))
            x, y = rng.uniform(0, 160, 2)
            c = int(rng.integers(1, 4))
            anns.append({"id": len(anns) + 1, "image_id": i, "category_id": c, "bbox": [x, y, s, s],
                         "iscrowd": int(rng.random() < 0.1)})
            if rng.random() < 0.7:
                dets.append({"image_id": i, "category_id": c if rng.random() < 0.85 else int(rng.integers(1, 4)),
                             "bbox": list(np.array([x, y, s, s]) + rng.normal(0, s * 0.15, 4)),
                             "score": float(np.round(rng.uniform(0, 1), 1))})  # coarse scores: many ties
        for _ in range(int(rng.integers(0, 3))):
            dets.append({"image_id": i, "category_id": int(rng.integers(1, 4)),
                         "bbox": [*rng.uniform(0, 250, 2), 20.0, 20.0], "score": float(np.round(rng.uniform(0, 1), 1))})
    return {"images": images, "annotations": anns}, dets


def test_identical_predictions_give_exactly_zero():
    gt, dets = _random_scene(0)
    r = paired_bootstrap(gt, dets, [dict(d) for d in dets], CocoAP("AP50"), num_samples=50, seed=1)
    assert r["delta"] == 0.0 and r["low"] == 0.0 and r["high"] == 0.0 and r["mean"] == 0.0
    assert r["samples"] == [0.0] * r["num_samples"] and r["num_samples"] + r["num_undefined"] == 50


def test_a_row_that_finds_more_objects_has_a_positive_interval():
    gt, all_found, half_found = _one_object_per_image()
    r = paired_bootstrap(gt, all_found, half_found, CocoAP("AP50"), num_samples=200, seed=0)
    # full set: AP 1 against recall 0.5 at precision 1, i.e. 51 of the 101 recall thresholds
    assert r["delta"] == pytest.approx(1 - 51 / 101)
    assert 0 < r["low"] <= r["mean"] <= r["high"] <= 1
    assert all(s >= 0 for s in r["samples"])
    flipped = paired_bootstrap(gt, half_found, all_found, CocoAP("AP50"), num_samples=200, seed=0)
    assert (flipped["low"], flipped["high"]) == pytest.approx((-r["high"], -r["low"]))  # same draws, negated


def test_resampled_set_counts_a_duplicated_image_twice():
    gt, all_found, _ = _one_object_per_image(2)
    dets = all_found[:1]  # image 1 found, image 2 missed
    g, p = resample_coco(gt, dets, [1, 1, 2])
    assert [im["id"] for im in g["images"]] == [1, 2, 3] and [a["id"] for a in g["annotations"]] == [1, 2, 3]
    assert [a["image_id"] for a in g["annotations"]] == [1, 2, 3] and [d["image_id"] for d in p] == [1, 2]
    # recall 2/3 at precision 1: recall thresholds 0.00..0.66 -> 67 of 101
    assert evaluate_coco(g, p)["AP50"] == pytest.approx(67 / 101)
    assert MatchTable(gt, dets).ap([0, 0, 1]) == pytest.approx(67 / 101)
    assert gt["images"][0]["id"] == 1 and len(gt["images"]) == 2  # input untouched
    with pytest.raises(ValueError, match="image_ids"):
        resample_coco(gt, dets, [7])


@pytest.mark.parametrize("seed", range(3))
def test_fast_path_equals_evaluate_coco_on_resampled_sets(seed):
    gt, dets = _random_scene(seed)
    table = MatchTable(gt, dets, iou_thresholds=(0.5, 0.75))
    ids = sorted(im["id"] for im in gt["images"])
    full = evaluate_coco(gt, dets)
    for key, (iou, area) in COCO_AP_KEYS.items():
        assert table.ap(None, iou, area) == full[key]
    for draw in bootstrap_indices(len(ids), 6, seed):
        g, p = resample_coco(gt, dets, [ids[i] for i in draw])
        ref = evaluate_coco(g, p)
        for key, (iou, area) in COCO_AP_KEYS.items():
            assert table.ap(draw, iou, area) == pytest.approx(ref[key], abs=1e-12), key


def test_fast_and_reference_bootstrap_agree():
    gt, dets = _random_scene(5)
    other = [dict(d, score=round(1 - d["score"], 1)) for d in dets]  # same boxes, reversed ranking
    fast = paired_bootstrap(gt, dets, other, CocoAP("AP50", "AP50_small"), num_samples=8, seed=3)

    def reference(g, p):  # evaluate_coco on each resampled set; undefined (-1) as NaN, as CocoAP gives it
        r = evaluate_coco(g, p)
        return {k: r[k] if r[k] >= 0 else float("nan") for k in ("AP50", "AP50_small")}

    slow = paired_bootstrap(gt, dets, other, reference, num_samples=8, seed=3)
    for key in ("AP50", "AP50_small"):
        assert fast[key]["num_undefined"] == slow[key]["num_undefined"]
        assert fast[key]["samples"] == pytest.approx(slow[key]["samples"], abs=1e-12)
        assert fast[key]["delta"] == pytest.approx(slow[key]["delta"], abs=1e-12)
    assert len(set(fast["AP50"]["samples"])) > 1  # the draws differ: not a trivial agreement


def test_undefined_resamples_are_dropped_and_counted():
    # small objects only in image 1: a draw without image 1 has no AP50_small
    gt = {"images": [_image(1), _image(2)],
          "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [10, 10, 20, 20]},
                          {"id": 2, "image_id": 2, "category_id": 1, "bbox": [10, 10, 60, 60]}]}
    dets = [{"image_id": 1, "category_id": 1, "bbox": [10, 10, 20, 20], "score": 0.9}]
    r = paired_bootstrap(gt, dets, [], CocoAP("AP50_small"), num_samples=40, seed=2)
    without_image_1 = int((bootstrap_indices(2, 40, 2) != 0).all(axis=1).sum())
    assert without_image_1 > 0
    assert r["num_undefined"] == without_image_1 and r["num_samples"] == 40 - without_image_1
    assert r["delta"] == pytest.approx(1.0) and r["samples"] == pytest.approx([1.0] * r["num_samples"])


def test_bootstrap_indices_and_percentiles():
    a, b = bootstrap_indices(5, 7, seed=11), bootstrap_indices(5, 7, seed=11)
    assert a.shape == (7, 5) and a.dtype == np.int64 and (a == b).all() and a.min() >= 0 and a.max() <= 4
    assert percentile_interval(np.arange(101.0)) == pytest.approx((2.5, 97.5))
    assert percentile_interval([3.0]) == (3.0, 3.0)
    low, high = percentile_interval([])
    assert low != low and high != high  # NaN: nothing to summarise


@pytest.mark.parametrize("call, match", [
    (lambda: bootstrap_indices(0, 5), "num_images"),
    (lambda: bootstrap_indices(3, 0), "num_samples"),
    (lambda: percentile_interval([1.0], level=1.0), "level"),
    (lambda: CocoAP("AP42"), "keys"),
    (lambda: MatchTable(*_one_object_per_image(2)[:2]).ap([0, 2]), "positions"),
    (lambda: MatchTable(*_one_object_per_image(2)[:2]).ap(iou=0.75), "iou"),
    (lambda: MatchTable(*_one_object_per_image(2)[:2]).ap(area="tiny"), "area"),
    (lambda: paired_bootstrap(*_one_object_per_image(2), CocoAP(), num_samples=0), "num_samples"),
    (lambda: paired_bootstrap({"images": [], "annotations": []}, [], [], CocoAP()), "at least one image"),
])
def test_bad_arguments(call, match):
    with pytest.raises(ValueError, match=match):
        call()
