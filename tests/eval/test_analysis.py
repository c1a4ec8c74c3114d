"""maritime_sod.eval.analysis: the COCO analysis tool's curves and false positives by cause, hand-made cases."""
import contextlib
import copy
import io

import numpy as np
import pytest

from maritime_sod.classes import coco_categories
from maritime_sod.eval import ERROR_TYPES, analyze_errors, evaluate_coco, false_positive_causes

SWIMMER, BOAT, JETSKI = 1, 2, 3


def _image(i, **extra):
    return {"id": i, "file_name": f"{i}.jpg", "width": 400, "height": 400, **extra}


def _ann(k, image_id, cat, bbox, crowd=0):
    return {"id": k, "image_id": image_id, "category_id": cat, "bbox": list(bbox), "iscrowd": crowd}


def _det(image_id, cat, bbox, score):
    return {"image_id": image_id, "category_id": cat, "bbox": list(bbox), "score": score}


def _aps(analysis, area="all", category=None):
    return {t: analysis.ap(t, area, category) for t in ERROR_TYPES}


def test_perfect_detector_every_curve_is_one():
    gt = {"images": [_image(1), _image(2)], "categories": coco_categories(),
          "annotations": [_ann(1, 1, SWIMMER, (10, 10, 20, 20)), _ann(2, 1, BOAT, (100, 100, 60, 60)),
                          _ann(3, 2, BOAT, (50, 50, 150, 120))]}
    dets = [_det(a["image_id"], a["category_id"], a["bbox"], 0.9) for a in gt["annotations"]]
    a = analyze_errors(gt, dets)
    for area in ("all", "small", "medium", "large"):  # small: the swimmer, medium: 60x60, large: 150x120
        assert _aps(a, area) == pytest.approx({t: 1.0 for t in ERROR_TYPES}), area
        assert a.curve("C75", area) == pytest.approx(np.ones(101))
    assert "share the supercategory 'maritime'" in a.note and "Sim" in a.note


def test_one_box_at_iou_0_3_is_fixed_by_loc():
    gt = {"images": [_image(1)], "annotations": [_ann(1, 1, SWIMMER, (10, 10, 50, 50))]}
    # shifted by 27 px: IoU = 23 * 50 / (2 * 2500 - 23 * 50) = 1150 / 3850 = 0.299
    a = analyze_errors(gt, [_det(1, SWIMMER, (37, 10, 50, 50), 0.9)])
    assert _aps(a) == pytest.approx({"C75": 0, "C50": 0, "Loc": 1, "Sim": 1, "Oth": 1, "BG": 1, "FN": 1})


def test_one_box_of_the_wrong_class_is_fixed_by_oth():
    """Swimmer at A, boat at B; boat boxes at A (0.9: a class confusion) and B (0.8, a hit)."""
    A, B = (10, 10, 50, 50), (200, 200, 50, 50)
    gt = {"images": [_image(1)], "categories": coco_categories(),
          "annotations": [_ann(1, 1, SWIMMER, A), _ann(2, 1, BOAT, B)]}
    a = analyze_errors(gt, [_det(1, BOAT, A, 0.9), _det(1, BOAT, B, 0.8)])
    # boat: precision 1/2 at recall 1 -> 0.5 at every threshold; Oth ignores the box on the swimmer -> 1
    assert _aps(a, category=BOAT) == pytest.approx({"C75": .5, "C50": .5, "Loc": .5, "Sim": 1, "Oth": 1, "BG": 1,
                                                     "FN": 1})
    # swimmer: never detected; only FN fills it
    assert _aps(a, category=SWIMMER) == pytest.approx({t: (1.0 if t == "FN" else 0.0) for t in ERROR_TYPES})
    assert _aps(a) == pytest.approx({"C75": .25, "C50": .25, "Loc": .25, "Sim": .5, "Oth": .5, "BG": .5, "FN": 1})


def test_duplicates_are_not_fixed_by_loc_but_by_bg():
    A, B = (10, 10, 50, 50), (200, 200, 50, 50)
    gt = {"images": [_image(1)], "annotations": [_ann(1, 1, SWIMMER, A), _ann(2, 1, SWIMMER, B)]}
    a = analyze_errors(gt, [_det(1, SWIMMER, A, 0.9), _det(1, SWIMMER, (12, 10, 50, 50), 0.8),
                            _det(1, SWIMMER, B, 0.7)])
    # ranks: hit (P 1, R .5), duplicate (P .5), hit (P 2/3, R 1): 51 thresholds at 1, 50 at 2/3
    expected = (51 + 50 * 2 / 3) / 101
    assert _aps(a) == pytest.approx({"C75": expected, "C50": expected, "Loc": expected, "Sim": expected,
                                     "Oth": expected, "BG": 1, "FN": 1})


def test_per_size_and_undefined_sizes():
    gt = {"images": [_image(1)], "annotations": [_ann(1, 1, SWIMMER, (10, 10, 20, 20)),     # small, found
                                                 _ann(2, 1, SWIMMER, (100, 100, 150, 150))]}  # large, missed
    a = analyze_errors(gt, [_det(1, SWIMMER, (10, 10, 20, 20), 0.9)])
    assert a.ap("C50", "small") == pytest.approx(1.0) and a.ap("C50", "large") == 0.0
    assert a.ap("FN", "large") == 1.0 and a.ap("BG", "large") == 0.0
    assert all(a.ap(t, "medium") == -1 for t in ERROR_TYPES)  # no medium object: undefined, not 0
    assert a.ap("C50") == pytest.approx(51 / 101)
    d = a.to_dict()
    assert d["ap"]["medium"]["FN"] == -1 and d["per_class"]["swimmer"]["small"]["C50"] == 1.0
    assert len(d["curves"]["all"]["C50"]) == len(d["recall_thresholds"]) == 101


def test_sim_differs_from_oth_with_two_supercategories():
    cats = [{"id": 1, "name": "swimmer", "supercategory": "person"},
            {"id": 2, "name": "boat", "supercategory": "vessel"},
            {"id": 3, "name": "jetski", "supercategory": "vessel"}]
    A, B, C = (10, 10, 50, 50), (150, 150, 50, 50), (300, 300, 50, 50)
    gt = {"images": [_image(1)], "categories": cats,
          "annotations": [_ann(1, 1, BOAT, A), _ann(2, 1, JETSKI, B), _ann(3, 1, SWIMMER, C)]}
    dets = [_det(1, BOAT, B, 0.9), _det(1, BOAT, C, 0.8), _det(1, BOAT, A, 0.7)]
    a = analyze_errors(gt, dets, categories=[BOAT])
    # C50: FP, FP, hit -> 1/3; Sim ignores the box on the jet-ski (same supercategory) -> 1/2; Oth both -> 1
    assert _aps(a, category=BOAT) == pytest.approx({"C75": 1 / 3, "C50": 1 / 3, "Loc": 1 / 3, "Sim": 1 / 2,
                                                     "Oth": 1, "BG": 1, "FN": 1})
    assert "Sim removes confusions within each supercategory" in a.note


def _tool_reference(gt, dets, cat_ids):
    """The analysis tool's own procedure (per class: relabelled deep copies, one COCOeval each), precision [7,R,K,A]."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    def coco(dataset):
        c = COCO()
        c.dataset = copy.deepcopy(dataset)
        c.createIndex()
        return c

    gt = copy.deepcopy(gt)
    for a in gt["annotations"]:
        a.setdefault("iscrowd", 0)
        a["area"] = a["bbox"][2] * a["bbox"][3]
    dt = [dict(d, id=i + 1, area=d["bbox"][2] * d["bbox"][3], iscrowd=0) for i, d in enumerate(dets)]

    def precision(g, iou_thrs):
        with contextlib.redirect_stdout(io.StringIO()):
            E = COCOeval(coco(g), coco({**g, "annotations": dt}), "bbox")
            E.params.catIds, E.params.iouThrs, E.params.maxDets = cat_ids, np.array(iou_thrs), [100]
            E.evaluate()
            E.accumulate()
        return E.eval["precision"][..., 0]

    ps = precision(gt, [0.75, 0.5, 0.1])
    ps = np.concatenate([ps, np.zeros((4,) + ps.shape[1:])])
    for k, cat in enumerate(cat_ids):
        g = copy.deepcopy(gt)
        for a in g["annotations"]:
            if a["category_id"] != cat:
                a.update(ignore=1, iscrowd=1, category_id=cat)
        ps[4, :, k] = precision(g, [0.1])[0, :, k]
    ps[3] = ps[4]  # one supercategory
    undefined = ps[1] == -1
    ps[ps == -1] = 0
    ps[5] = ps[4] > 0
    ps[6] = 1.0
    ps[:, undefined] = -1
    return ps


@pytest.mark.parametrize("seed", range(3))
def test_matches_the_tools_procedure_and_evaluate_coco(seed):
    rng = np.random.default_rng(seed)
    images, anns, dets = [], [], []
    for i in range(1, 7):
        images.append(_image(i))
        for _ in range(int(rng.integers(1, 5))):
            s = float(rng.choice([14, 50, 130]))
            x, y = rng.uniform(0, 250, 2)
            c = int(rng.integers(1, 4))
            anns.append(_ann(len(anns) + 1, i, c, (x, y, s, s)))
            for _ in range(int(rng.integers(0, 3))):
                jitter = rng.normal(0, s * 0.3, 2)
                dets.append(_det(i, int(rng.integers(1, 4)) if rng.random() < 0.3 else c,
                                 (x + jitter[0], y + jitter[1], s, s), float(rng.uniform(0, 1))))
        for _ in range(int(rng.integers(0, 3))):
            dets.append(_det(i, int(rng.integers(1, 4)), (*rng.uniform(0, 350, 2), 20, 20), float(rng.uniform(0, 1))))
    gt = {"images": images, "annotations": anns, "categories": coco_categories()}
    a = analyze_errors(gt, dets)
    assert a.categories == [1, 2, 3, 4, 5]
    ref = _tool_reference(gt, dets, a.categories)
    assert a.precision == pytest.approx(ref, abs=1e-12)
    r = evaluate_coco(gt, dets)
    assert a.ap("C50") == r["AP50"] and a.ap("C75") == r["AP75"] and a.ap("C50", "small") == r["AP50_small"]
    # each curve is at least the one before it
    for area in ("all", "small"):
        aps = [a.ap(t, area) for t in ERROR_TYPES]
        assert all(x <= y + 1e-12 for x, y in zip(aps, aps[1:])), aps


def test_bad_arguments():
    gt = {"images": [_image(1)], "annotations": [_ann(1, 1, SWIMMER, (10, 10, 20, 20))]}
    a = analyze_errors(gt, [])
    with pytest.raises(ValueError, match="error_type"):
        a.ap("C90")
    with pytest.raises(ValueError, match="area"):
        a.curve("C50", "huge")
    with pytest.raises(ValueError, match="category"):
        a.ap("C50", category=4)
    with pytest.raises(ValueError, match="predictions"):
        analyze_errors(gt, [_det(9, SWIMMER, (0, 0, 5, 5), 0.5)])


# ------------------------------------------------------------------------------------------ false positives
SWIMMER_AT = (10, 10, 20, 20)
BOAT_AT = (100, 100, 200, 100)
FOAM_AT = (20, 300, 30, 30)


@pytest.fixture()
def scene():
    """Image 1 (glitter sea): a swimmer, a boat and a foam distractor; image 2 (calm sea): a crowd region only."""
    gt = {"images": [_image(1, sea_condition="glitter", distractors=[{"bbox": list(FOAM_AT), "kind": "foam"},
                                                                     {"bbox": [350, 10, 20, 20], "kind": "plank"}]),
                     _image(2, meta={"sea_condition": "calm_blue"}, distractors=[])],
          "categories": coco_categories(),
          "annotations": [_ann(1, 1, SWIMMER, SWIMMER_AT), _ann(2, 1, BOAT, BOAT_AT),
                          _ann(3, 2, SWIMMER, (200, 200, 100, 100), crowd=1)]}
    dets = [
        _det(1, SWIMMER, SWIMMER_AT, 0.9),                # hit
        _det(1, SWIMMER, (11, 10, 20, 20), 0.8),          # duplicate (IoU 0.905 with the matched swimmer)
        _det(1, BOAT, SWIMMER_AT, 0.85),                  # wrong class
        _det(1, SWIMMER, (22, 302, 30, 30), 0.7),         # on the foam (IoU 0.77)
        _det(1, BOAT, (345, 5, 60, 60), 0.65),            # encloses the plank (IoS 1, IoU 0.11)
        _det(1, SWIMMER, (150, 120, 20, 20), 0.6),        # inside the boat
        _det(1, SWIMMER, (0, 0, 40, 40), 0.55),           # around the swimmer: IoU 400/1600 = 0.25
        _det(1, JETSKI, (200, 300, 20, 20), 0.5),         # empty glitter sea
        _det(2, SWIMMER, (10, 10, 20, 20), 0.45),         # empty calm sea
        _det(2, SWIMMER, (210, 210, 20, 20), 0.9),        # in the crowd region: ignored
        _det(2, SWIMMER, (10, 200, 20, 20), 0.1),         # below the threshold: not counted
    ]
    return gt, dets


def test_false_positives_by_cause(scene):
    r = false_positive_causes(*scene, score_threshold=0.3)
    assert r["num_detections"] == 10 and r["num_true_positives"] == 1 and r["num_ignored"] == 1
    assert r["num_false_positives"] == 8 and r["images_with_distractor_metadata"] == 2
    assert r["causes"] == {"background": 1, "background (glitter/whitecap sea)": 1, "distractor:foam": 1,
                           "distractor:plank": 1, "duplicate": 1, "part of object": 1, "poor localisation": 1,
                           "wrong class": 1}
    assert r["by_class"]["boat"] == {"distractor:plank": 1, "wrong class": 1}
    assert r["by_class"]["jetski"] == {"background (glitter/whitecap sea)": 1}
    assert sum(r["by_class"]["swimmer"].values()) == 5


def test_causes_at_a_per_class_threshold_and_precedence(scene):
    gt, dets = scene
    r = false_positive_causes(gt, dets, score_threshold={"swimmer": 0.75, "boat": 0.7, 3: 0.3, 4: 0.5, "5": 0.5})
    # swimmers >= 0.75: the hit, the duplicate, the crowd one; boats >= 0.7: the wrong-class box; the jet-ski box
    assert r["causes"] == {"background (glitter/whitecap sea)": 1, "duplicate": 1, "wrong class": 1}
    assert r["score_threshold"]["swimmer"] == 0.75
    # a box on a real object of another class is "wrong class" even when it also covers a distractor
    gt["images"][0]["distractors"].append({"bbox": list(SWIMMER_AT), "kind": "weed"})
    assert false_positive_causes(gt, dets, 0.84)["causes"] == {"wrong class": 1}
    with pytest.raises(ValueError, match="missing"):
        false_positive_causes(gt, dets, {"swimmer": 0.5})
    with pytest.raises(ValueError, match="score_threshold"):
        false_positive_causes(gt, dets, "high")


def test_no_metadata_no_false_positives():
    gt = {"images": [_image(1)], "annotations": [_ann(1, 1, SWIMMER, SWIMMER_AT)]}
    r = false_positive_causes(gt, [_det(1, SWIMMER, SWIMMER_AT, 0.9)])
    assert (r["num_false_positives"], r["causes"], r["images_with_distractor_metadata"]) == (0, {}, 0)
    r = false_positive_causes(gt, [_det(1, SWIMMER, (300, 300, 10, 10), 0.9)])
    assert r["causes"] == {"background": 1}  # no sea_condition: plain background
