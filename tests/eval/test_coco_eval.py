"""maritime_sod.eval.coco_eval: pycocotools metrics, the official SeaDronesSee protocol, groups, bad input, CLI."""
import contextlib
import copy
import io
import json

import numpy as np
import pytest
import torch

from maritime_sod.cli import main
from maritime_sod.eval import METRIC_KEYS, evaluate_coco, format_metrics

SDS = "seadronessee"


@pytest.fixture(scope="module")
def real_pair(fixtures_dir):
    return fixtures_dir / SDS / "instances_val.json", fixtures_dir / SDS / "result_all_classes.json"


@pytest.fixture(scope="module")
def real_gt(real_pair):
    return json.loads(real_pair[0].read_text())


@pytest.fixture(scope="module")
def official(real_pair, real_gt):
    """The one evaluation of the real val pair (a few seconds): official protocol, all groups, GT as a dict."""
    before = copy.deepcopy(real_gt)
    result = evaluate_coco(real_gt, real_pair[1], protocol=SDS, by_altitude=True, by_source=True)
    assert real_gt == before  # the caller's dict (it has no iscrowd keys) is not touched
    return result


def _pycocotools_stats(gt: dict, dets: list, cat_ids):
    """Reference: plain pycocotools on a copy with iscrowd filled in."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    gt = copy.deepcopy(gt)
    for a in gt["annotations"]:
        a.setdefault("iscrowd", 0)
        a.setdefault("area", a["bbox"][2] * a["bbox"][3])
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO()
        coco.dataset = gt
        coco.createIndex()
        E = COCOeval(coco, coco.loadRes(copy.deepcopy(dets)), "bbox")
        E.params.catIds = cat_ids
        E.evaluate()
        E.accumulate()
        E.summarize()
    return E.stats


def _random_pair(seed=0, n_images=12, classes=(1, 2, 3)):
    """GT with altitudes (some unknown) and noisy, partly wrong predictions."""
    rng = np.random.default_rng(seed)
    images, anns, dets = [], [], []
    for i in range(1, n_images + 1):
        meta = None if i % 5 == 0 else {"height_above_takeoff(meter)": float(rng.uniform(5, 200))}
        images.append({"id": i, "file_name": f"{i}.jpg", "width": 1000, "height": 800, "meta": meta,
                       "source": {"drone": ["mavic", "m210"][i % 2]}})
        for _ in range(int(rng.integers(1, 8))):
            s = float(rng.choice([10, 40, 150])) * rng.uniform(0.7, 1.3)
            x, y = rng.uniform(0, 800), rng.uniform(0, 600)
            c = int(rng.choice(classes))
            anns.append({"id": len(anns) + 1, "image_id": i, "category_id": c, "bbox": [x, y, s, s * 0.8]})
            if rng.random() < 0.8:
                jitter = rng.normal(0, s * 0.1, 4)
                dets.append({"image_id": i, "category_id": c if rng.random() < 0.9 else int(rng.choice(classes)),
                             "bbox": [x + jitter[0], y + jitter[1], s + jitter[2], s * 0.8 + jitter[3]],
                             "score": float(rng.uniform(0.1, 1))})
        for _ in range(int(rng.integers(0, 3))):  # false positives
            dets.append({"image_id": i, "category_id": int(rng.choice(classes)),
                         "bbox": [float(rng.uniform(0, 900)), float(rng.uniform(0, 700)), 30.0, 30.0],
                         "score": float(rng.uniform(0, 0.6))})
    gt = {"images": images, "annotations": anns,
          "categories": [{"id": i, "name": n} for i, n in enumerate(["ignored", "swimmer", "boat", "jetski",
                                                                      "life_saving_appliances", "buoy"])]}
    return gt, dets


# ------------------------------------------------------------------------------------------- the real pair
def test_official_seadronessee_figures(official):
    assert official["AP"] == pytest.approx(0.3916, abs=5e-5)
    assert official["AP50"] == pytest.approx(0.7089, abs=5e-5)
    assert official["AP75"] == pytest.approx(0.3773, abs=5e-5)
    assert official["num_images"] == 1547 and official["num_gt"] == 9630 and official["num_predictions"] == 9458
    assert set(official["per_class"]) == {"swimmer", "boat", "jetski", "life_saving_appliances", "buoy"}
    assert official["per_class"]["swimmer"]["num_gt"] == 6206
    # the official average is the plain mean of the five per-class values
    assert official["AP50"] == pytest.approx(np.mean([v["AP50"] for v in official["per_class"].values()]))


def test_official_groups_partition_the_images(official):
    bins = official["by_altitude"]
    assert list(bins) == ["0-50", "50-100", "100-150", ">150", "unknown"]
    assert bins["unknown"]["num_images"] == 454  # meta: null
    assert sum(b["num_images"] for b in bins.values()) == 1547
    assert sum(b["num_gt"] for b in bins.values()) == 9630
    assert {k: v["num_images"] for k, v in official["by_source"].items()} == {"mavic": 937, "m210": 351, "trinity": 259}
    assert sum(v["num_images"] for v in official["by_camera"].values()) == 1547
    for group in list(bins.values()) + list(official["by_source"].values()):
        assert all(-1 <= group[k] <= 1 for k in METRIC_KEYS)
        assert group["AP"] >= 0  # absent classes are skipped in groups, never averaged in as -1
    assert "jetski" in bins[">150"].get("absent_classes", [])


def test_real_gt_is_not_mutated_and_has_no_iscrowd(real_gt, official):
    assert "iscrowd" not in real_gt["annotations"][0]  # pycocotools alone fails on it as shipped
    assert official["per_class"]["boat"]["num_gt"] == 2214


# ------------------------------------------------------------------------------------------- exact values
def test_one_hit_one_miss_gives_51_of_101():
    gt = {"images": [{"id": 1, "file_name": "a", "width": 100, "height": 100}],
          "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [10, 10, 40, 40]},
                          {"id": 2, "image_id": 1, "category_id": 1, "bbox": [60, 60, 30, 30]}]}
    dets = [{"image_id": 1, "category_id": 1, "bbox": [10, 10, 40, 40], "score": 0.9}]
    r = evaluate_coco(gt, dets)
    # 101-point interpolation: precision 1 for recall thresholds 0..0.5 (51 of 101), 0 above
    assert r["AP"] == r["AP50"] == r["AP75"] == pytest.approx(51 / 101)
    assert r["AR100"] == pytest.approx(0.5)
    # per size: the 40x40 box (medium) is found, the 30x30 one (small, < 32²) is missed, no large GT
    assert r["AP50_medium"] == pytest.approx(1.0) and r["AP50_small"] == 0.0 and r["AP50_large"] == -1
    assert r["per_class"]["swimmer"]["AP50"] == pytest.approx(51 / 101)  # names from classes.py


def test_perfect_and_empty_predictions():
    gt, _ = _random_pair(seed=1)
    perfect = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": 1.0}
               for a in gt["annotations"]]
    r = evaluate_coco(gt, perfect)
    assert r["AP"] == pytest.approx(1.0) and r["AP50_small"] == pytest.approx(1.0)
    empty = evaluate_coco(gt, [])
    assert empty["num_predictions"] == 0
    # 0 wherever ground truth exists (defined in the perfect run), -1 where it does not
    assert [empty[k] for k in METRIC_KEYS] == [0.0 if r[k] > -1 else -1.0 for k in METRIC_KEYS]
    assert {k: v["AP"] for k, v in empty["per_class"].items()} == {
        k: (0.0 if v["num_gt"] else -1.0) for k, v in r["per_class"].items()}


def test_matches_pycocotools_on_random_data():
    for seed in range(3):
        gt, dets = _random_pair(seed=seed)
        r = evaluate_coco(gt, dets)
        assert r["categories"] == [1, 2, 3, 4, 5]  # every GT category but 0 (4 and 5 without GT: skipped in means)
        stats = _pycocotools_stats(gt, dets, [1, 2, 3, 4, 5])
        assert [r[k] for k in METRIC_KEYS[:12]] == pytest.approx(list(stats), abs=1e-12)


def _in_altitude_bin(image, label, edges):
    alt = (image["meta"] or {}).get("height_above_takeoff(meter)")
    if label == "unknown":
        return alt is None
    if label.startswith(">"):
        return alt is not None and alt > edges[-1]
    lo, hi = (float(v) for v in label.split("-"))
    return alt is not None and lo < alt <= hi


def test_groups_equal_separate_runs_on_filtered_files():
    gt, dets = _random_pair(seed=4, n_images=20)
    edges = [0, 60, 120]
    for protocol in ("coco", SDS):
        r = evaluate_coco(gt, dets, protocol=protocol, by_altitude=edges, by_source=True, categories=[1, 2, 3])
        groups = [(g, lambda im, label=label: _in_altitude_bin(im, label, edges)) for label, g in r["by_altitude"].items()]
        groups += [(g, lambda im, label=label: im["source"]["drone"] == label) for label, g in r["by_source"].items()]
        assert len(groups) == 4 + 2
        for group, member in groups:
            ids = {im["id"] for im in gt["images"] if member(im)}
            sub_gt = dict(gt, images=[im for im in gt["images"] if im["id"] in ids],
                          annotations=[a for a in gt["annotations"] if a["image_id"] in ids])
            sub = evaluate_coco(sub_gt, [d for d in dets if d["image_id"] in ids], protocol="coco",
                                categories=[1, 2, 3])
            assert group["num_images"] == len(ids) and group["num_gt"] == sub["num_gt"]
            if protocol == "coco":
                assert [group[k] for k in METRIC_KEYS] == pytest.approx([sub[k] for k in METRIC_KEYS], abs=1e-12)
            for name, values in sub["per_class"].items():
                assert group["per_class"][name] == pytest.approx(values, abs=1e-12)


def test_altitude_bins_labels():
    gt, dets = _random_pair(seed=5, n_images=6)
    gt["images"][0]["meta"] = {"altitude": 0.0}  # on the first edge: the "<=0" bin appears
    r = evaluate_coco(gt, dets, by_altitude=True)
    assert list(r["by_altitude"]) == ["<=0", "0-50", "50-100", "100-150", ">150", "unknown"]
    assert r["by_altitude"]["<=0"]["num_images"] == 1
    r = evaluate_coco(gt, dets, by_altitude=[25.5])
    assert set(r["by_altitude"]) <= {"<=25.5", ">25.5", "unknown"}
    with pytest.raises(ValueError, match="by_altitude"):
        evaluate_coco(gt, dets, by_altitude=[50, 10])


def test_empty_bins_are_listed_as_undefined():
    gt = {"images": [{"id": 1, "file_name": "a", "width": 100, "height": 100, "meta": {"altitude": 10}}],
          "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [10, 10, 40, 40]}]}
    r = evaluate_coco(gt, [{"image_id": 1, "category_id": 1, "bbox": [10, 10, 40, 40], "score": 0.5}],
                      by_altitude=True, by_source=True)
    assert {k: (v["num_images"], v["AP"]) for k, v in r["by_altitude"].items()} == {
        "0-50": (1, pytest.approx(1.0)), "50-100": (0, -1.0), "100-150": (0, -1.0), ">150": (0, -1.0),
        "unknown": (0, -1.0)}
    assert list(r["by_source"]) == ["unknown"] and list(r["by_camera"]) == ["unknown"]


# ------------------------------------------------------------------------------------------- protocol details
def test_seadronessee_counts_absent_classes_as_minus_one():
    gt, _ = _random_pair(seed=2, classes=(1, 2))
    perfect = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": 1.0}
               for a in gt["annotations"]]
    with pytest.warns(UserWarning, match="jetski.*counts as -1"):
        r = evaluate_coco(gt, perfect, protocol=SDS, by_altitude=True)
    assert r["AP"] == pytest.approx((1 + 1 - 1 - 1 - 1) / 5)  # as the organisers' od.py
    assert r["AP50_small"] == pytest.approx(1.0)  # non-official keys: defined values only
    assert r["by_altitude"]["0-50"]["AP"] == pytest.approx(1.0)
    assert evaluate_coco(gt, perfect)["AP"] == pytest.approx(1.0)  # "coco": GT categories without 0


def test_category_zero_is_not_evaluated():
    gt, dets = _random_pair(seed=3)
    base = evaluate_coco(gt, dets)
    gt2 = copy.deepcopy(gt)
    gt2["annotations"].append({"id": 999, "image_id": 1, "category_id": 0, "bbox": [0, 0, 500, 500]})
    dets2 = dets + [{"image_id": 2, "category_id": 0, "bbox": [1, 1, 5, 5], "score": 0.99}]
    r = evaluate_coco(gt2, dets2)
    assert r["categories"] == [1, 2, 3, 4, 5]
    assert [r[k] for k in METRIC_KEYS] == [base[k] for k in METRIC_KEYS]
    assert r["num_predictions"] == len(dets2) and r["num_predictions_evaluated"] == len(dets)
    assert "ignored" in evaluate_coco(gt2, dets2, categories=[0, 1])["per_class"]


def test_detector_outputs_and_files(tmp_path):
    gt, dets = _random_pair(seed=6)
    by_image = {}
    for d in dets:
        by_image.setdefault(d["image_id"], []).append(d)
    outputs = []
    for image_id, ds in by_image.items():
        xywh = torch.tensor([d["bbox"] for d in ds], dtype=torch.float64)
        outputs.append({"image_id": image_id, "boxes": torch.cat((xywh[:, :2], xywh[:, :2] + xywh[:, 2:]), 1),
                        "scores": torch.tensor([d["score"] for d in ds]),
                        "labels": torch.tensor([d["category_id"] for d in ds])})
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "pred.json").write_text(json.dumps(dets))
    a = evaluate_coco(tmp_path / "gt.json", tmp_path / "pred.json")
    b = evaluate_coco(gt, outputs)
    assert [a[k] for k in METRIC_KEYS] == pytest.approx([b[k] for k in METRIC_KEYS], abs=1e-6)


# ------------------------------------------------------------------------------------------- bad input
def test_unknown_image_ids_are_named():
    gt, dets = _random_pair(seed=0)
    bad = dets + [{"image_id": i, "category_id": 1, "bbox": [0, 0, 5, 5], "score": 0.5} for i in (501, 502)]
    with pytest.raises(ValueError, match=r"image id\(s\) 501, 502 are not in"):
        evaluate_coco(gt, bad)


@pytest.mark.parametrize("det, match", [
    ({"image_id": 1, "category_id": 1, "bbox": [0, 0, 5], "score": 0.5}, r"predictions\[0\]\.bbox"),
    ({"image_id": 1, "category_id": 1, "bbox": [0, 0, 5, 5], "score": float("nan")}, r"predictions\[0\]\.score"),
    ({"image_id": "1", "category_id": 1, "bbox": [0, 0, 5, 5], "score": 0.5}, r"predictions\[0\]\.image_id"),
])
def test_malformed_predictions(det, match):
    gt, _ = _random_pair(seed=0)
    with pytest.raises(ValueError, match=match):
        evaluate_coco(gt, [det])


def test_bad_files_and_arguments(tmp_path):
    gt, dets = _random_pair(seed=0)
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "bad.json").write_text("[{")
    with pytest.raises(FileNotFoundError, match="missing.json"):
        evaluate_coco(tmp_path / "gt.json", tmp_path / "missing.json")
    with pytest.raises(ValueError, match=r"bad\.json: malformed JSON"):
        evaluate_coco(tmp_path / "gt.json", tmp_path / "bad.json")
    with pytest.raises(ValueError, match=r"bad\.json: malformed JSON"):
        evaluate_coco(tmp_path / "bad.json", dets)
    with pytest.raises(ValueError, match="protocol: expected one of"):
        evaluate_coco(gt, dets, protocol="voc")
    with pytest.raises(ValueError, match="ground-truth style"):
        evaluate_coco(gt, gt)


# ------------------------------------------------------------------------------------------- output
def test_quiet_by_default_verbose_on_request(capsys):
    gt, dets = _random_pair(seed=0)
    evaluate_coco(gt, dets)
    assert capsys.readouterr().out == ""
    evaluate_coco(gt, dets, verbose=True)
    assert "Average Precision" in capsys.readouterr().out


def test_table_and_cli_json(tmp_path, capsys):
    gt, dets = _random_pair(seed=7)
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "pred.json").write_text(json.dumps(dets))
    table = format_metrics(evaluate_coco(gt, dets, by_altitude=True))
    assert "AP50_small" in table and "class swimmer" in table and "unknown" in table
    assert main(["evaluate", str(tmp_path / "gt.json"), str(tmp_path / "pred.json"), "--by-altitude", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"AP", "AP50", "AP75", "AP50_small", "AP50_medium", "AP50_large", "per_class", "by_altitude"} <= set(out)
    with pytest.warns(UserWarning, match="counts as -1"):  # this GT has no life-saving appliances or buoys
        assert main(["evaluate", str(tmp_path / "gt.json"), str(tmp_path / "pred.json"), "--by-altitude", "0,100",
                     "--by-source", "--protocol", SDS]) == 0
    text = capsys.readouterr().out
    assert "0-100" in text and "mavic" in text and "protocol: seadronessee" in text
    assert main(["evaluate", str(tmp_path / "gt.json"), str(tmp_path / "nope.json")]) == 2
    assert "nope.json" in capsys.readouterr().err


def test_altitude_label_bins_are_lower_open_upper_closed():
    from maritime_sod.eval.coco_eval import altitude_label, altitude_order

    # default edges 0, 50, 100, 150 m: (0, 50] -> "0-50", exactly 50 m is still "0-50", 50.5 m "50-100"
    assert [altitude_label(a) for a in (None, 0.0, 10.0, 50.0, 50.5, 150.0, 151.0)] == [
        "unknown", "<=0", "0-50", "0-50", "50-100", "100-150", ">150"]
    assert altitude_label(30.0, (20.0, 40.0)) == "20-40"
    assert altitude_order() == ["<=0", "0-50", "50-100", "100-150", ">150", "unknown"]
    assert altitude_order((20.0, 40.0)) == ["<=20", "20-40", ">40", "unknown"]
