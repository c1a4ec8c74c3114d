"""maritime_sod.data.coco: validated loading, SeaDronesSee meta, the Dataset, writers."""
import copy
import json
import warnings

import numpy as np
import pytest
import torch

from maritime_sod.data.coco import (
    AnnotationWarning,
    CocoDetection,
    collate_fn,
    load_coco,
    merge_coco,
    predictions_to_coco_results,
    read_altitude,
    read_gimbal_pitch,
    read_source,
    validate_coco,
    write_coco,
    write_coco_results,
)
from maritime_sod.data.image import save_image


@pytest.fixture(scope="module")
def val_path(fixtures_dir):
    return fixtures_dir / "seadronessee" / "instances_val.json"


@pytest.fixture(scope="module")
def val_dataset(val_path):
    with warnings.catch_warnings():
        warnings.simplefilter("error", AnnotationWarning)  # the real val file needs no clipping
        return CocoDetection(val_path, load_images=False)


def _small(tmp_path, anns=None, images=None, draw=True):
    """Two 40x60 (h x w) images with rectangles drawn where the boxes are; returns the annotation path."""
    images = images or [
        {"id": 1, "file_name": "a.png", "width": 60, "height": 40,
         "meta": {"height_above_takeoff(meter)": 30.0, "gimbal_pitch(degrees)": 90.0}, "source": {"drone": "mavic"}},
        {"id": 2, "file_name": "b.png", "width": 60, "height": 40, "meta": None},
    ]
    anns = anns if anns is not None else [
        {"id": 10, "image_id": 1, "category_id": 1, "bbox": [5, 6, 10, 8]},
        {"id": 11, "image_id": 1, "category_id": 2, "bbox": [30, 10, 20, 20], "iscrowd": 0},
    ]
    (tmp_path / "images").mkdir(exist_ok=True)
    if draw:
        for im in images:
            pixels = np.zeros((im["height"], im["width"], 3), dtype=np.uint8)
            for a in anns:
                if a["image_id"] == im["id"]:
                    x, y, w, h = (int(v) for v in a["bbox"])
                    pixels[max(y, 0):y + h, max(x, 0):x + w] = 255
            save_image(tmp_path / "images" / im["file_name"], pixels)
    path = tmp_path / "ann.json"
    path.write_text(json.dumps({"images": images, "annotations": anns, "categories": [
        {"id": i, "name": n} for i, n in enumerate(["ignored", "swimmer", "boat", "jetski", "lsa", "buoy"])]}))
    return path


# ------------------------------------------------------------------------------------------- real val file
def test_real_val_counts_and_schemas(val_dataset):
    ds = val_dataset
    assert len(ds) == 1547
    assert ds.stats["annotations"] == 9630 and ds.stats["boxes"] == 9630
    assert ds.stats["clipped"] == ds.stats["dropped_zero_area"] == 0
    labels = torch.cat([ds.get_target(i)["labels"] for i in range(len(ds))])
    assert torch.bincount(labels, minlength=6).tolist() == [0, 6206, 2214, 320, 330, 560]
    metas = [ds.get_meta(i) for i in range(len(ds))]
    assert sum(m["altitude_m"] is None for m in metas) == 454  # meta: null
    raw = ds.coco["images"]
    trinity = [m for m, im in zip(metas, raw) if im["meta"] and "altitude" in im["meta"]]
    assert len(trinity) == 63 and all(m["altitude_m"] is not None and m["gimbal_pitch"] is not None for m in trinity)
    assert {m["source"] for m in metas} == {"mavic", "m210", "trinity"}
    cameras = {m["camera"] for m in metas}
    assert {"dji_mavic_4k", "trinity_20mp", "trinity_multispectral", "dji_m210_1080p"} <= cameras


def test_real_val_first_item(val_dataset, val_path):
    raw = json.loads(val_path.read_text())
    image, target, meta = val_dataset[0]
    assert image is None
    x, y, w, h = raw["annotations"][0]["bbox"]  # first annotation belongs to the first image
    assert raw["annotations"][0]["image_id"] == raw["images"][0]["id"] == target["image_id"]
    assert target["boxes"][0].tolist() == [x, y, x + w, y + h]
    assert target["boxes"].dtype == torch.float32 and target["labels"].dtype == torch.int64
    assert target["iscrowd"].tolist() == [0] * len(target["labels"])  # no iscrowd key in the file
    assert meta["altitude_m"] == pytest.approx(raw["images"][0]["meta"]["height_above_takeoff(meter)"])
    assert set(meta) == {"altitude_m", "gimbal_pitch", "source", "camera", "file_name", "width", "height"}
    assert "iscrowd" not in raw["annotations"][0]


# ------------------------------------------------------------------------------------------- meta readers
def test_read_altitude_schemas():
    assert read_altitude({"meta": {"height_above_takeoff(meter)": 12.5, "altitude": 99}}) == 12.5
    assert read_altitude({"meta": {"altitude": 120}}) == 120.0
    assert read_altitude({"meta": None}) is None
    assert read_altitude({}) is None
    assert read_altitude({"meta": {"height_above_takeoff(meter)": None, "altitude": 7}}) == 7.0
    with pytest.raises(ValueError, match="altitude"):
        read_altitude({"id": 3, "meta": {"altitude": "high"}})


@pytest.mark.parametrize("name, expected", [
    ("DJI_0001_40m_0005.jpg", 40.0), ("sub/frame_12.5m.png", 12.5), ("x-60m-y.jpg", 60.0),
    ("DJI_0040.jpg", None), ("lens_10mm_3.jpg", None), ("40m_start.jpg", 40.0),
])
def test_read_altitude_from_mobdrone_file_names(name, expected):
    assert read_altitude({"file_name": name, "meta": None}, from_filename=True) == expected
    assert read_altitude({"file_name": name, "meta": None}) is None  # only when asked
    assert read_altitude({"file_name": name, "meta": {"altitude": 5}}, from_filename=True) == 5.0


def test_gimbal_pitch_and_source():
    assert read_gimbal_pitch({"meta": {"gimbal_pitch(degrees)": 45.0}}) == 45.0
    assert read_gimbal_pitch({"meta": {"gimbal_pitch": 90}}) == 90.0
    assert read_gimbal_pitch({"meta": None}) is None
    assert read_source({"source": {"drone": "m210", "video": "x"}}) == "m210"
    assert read_source({"source": "synthetic:dji_mavic_4k"}) == "synthetic:dji_mavic_4k"
    assert read_source({}) is None


# ------------------------------------------------------------------------------------------- bad input
def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.json"):
        load_coco(tmp_path / "missing.json")


def test_malformed_json_names_file_and_position(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"images": [1, 2,]}')
    with pytest.raises(ValueError, match=r"bad\.json: malformed JSON at line 1 column"):
        load_coco(bad)


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d.pop("images"), "missing key 'images'"),
    (lambda d: d["images"][0].pop("width"), r"images\[0\] \(id 1\)\.width"),
    (lambda d: d["images"][1].update(id=1), r"images: duplicate id\(s\) 1"),
    (lambda d: d["annotations"][1].update(id=10), r"annotations: duplicate id\(s\) 10"),
    (lambda d: d["annotations"][0].update(image_id=99), r"unknown image id\(s\) 99 \(first at annotations\[0\]"),
    (lambda d: d["annotations"][0].update(bbox=[1, 2, 3]), r"annotations\[0\] \(id 10\)\.bbox"),
    (lambda d: d["annotations"][0].update(bbox=[1, 2, -3, 4]), r"\.bbox: expected"),
    (lambda d: d["annotations"][0].update(bbox=[1, 2, float("nan"), 4]), r"\.bbox"),
    (lambda d: d["annotations"][0].pop("category_id"), r"\.category_id: expected an int"),
    (lambda d: d["annotations"][0].update(category_id=42), r"category_id: expected one of the categories"),
    (lambda d: d["annotations"][0].update(iscrowd=2), r"\.iscrowd"),
    (lambda d: d["annotations"].append("x"), r"annotations\[2\]: expected an object"),
])
def test_invalid_content_names_the_field(tmp_path, mutate, match):
    data = json.loads(_small(tmp_path, draw=False).read_text())
    mutate(data)
    path = tmp_path / "broken.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=match) as info:
        load_coco(path)
    assert "broken.json" in str(info.value)


def test_results_file_is_not_ground_truth():
    with pytest.raises(ValueError, match="results file"):
        validate_coco([{"image_id": 1}])


def test_boxes_outside_are_clipped_and_empty_dropped_with_counts(tmp_path):
    anns = [
        {"id": 1, "image_id": 1, "category_id": 1, "bbox": [-5, -5, 10, 10]},    # clipped to 0..5
        {"id": 2, "image_id": 1, "category_id": 1, "bbox": [55, 30, 20, 20]},    # clipped to the corner
        {"id": 3, "image_id": 1, "category_id": 2, "bbox": [10, 10, 0, 5]},      # zero area
        {"id": 4, "image_id": 1, "category_id": 2, "bbox": [100, 100, 5, 5]},    # entirely outside
        {"id": 5, "image_id": 2, "category_id": 5, "bbox": [1, 1, 2, 2]},        # area 4
        {"id": 6, "image_id": 2, "category_id": 0, "bbox": [1, 1, 20, 20]},      # ignored class
    ]
    path = _small(tmp_path, anns=anns, draw=False)
    with pytest.warns(AnnotationWarning, match=r"clipped 2 box\(es\).*dropped 2 box\(es\)"):
        ds = CocoDetection(path, load_images=False)
    assert ds.stats == {"images": 2, "annotations": 6, "boxes": 3, "clipped": 2, "dropped_zero_area": 2,
                        "dropped_small": 0, "ignored": 1}
    t = ds.get_target(0)
    assert t["boxes"].tolist() == [[0, 0, 5, 5], [55, 30, 60, 40]]
    assert t["area"].tolist() == [25, 50]
    assert ds.annotation_ids(0).tolist() == [1, 2]
    with pytest.warns(AnnotationWarning, match="min_area=4"):
        ds = CocoDetection(path, load_images=False, min_area=4, include_ignored=True)
    assert ds.stats["dropped_small"] == 1 and ds.stats["ignored"] == 0
    assert ds.get_target(1)["labels"].tolist() == [0]


def test_empty_image_has_empty_tensors(tmp_path):
    ds = CocoDetection(_small(tmp_path, draw=False), load_images=False)
    target = ds[1][1]
    assert target["boxes"].shape == (0, 4) and target["labels"].shape == (0,) and target["area"].shape == (0,)


def test_unreadable_image_names_its_path(tmp_path):
    path = _small(tmp_path)
    (tmp_path / "images" / "b.png").write_bytes(b"broken")
    ds = CocoDetection(path)
    with pytest.raises(ValueError, match="b.png"):
        ds[1]
    (tmp_path / "images" / "b.png").unlink()
    with pytest.raises(FileNotFoundError, match="b.png"):
        ds[1]


def test_image_size_mismatch_is_an_error(tmp_path):
    path = _small(tmp_path)
    save_image(tmp_path / "images" / "a.png", np.zeros((10, 10, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match=r"expected 60x40.*got 10x10"):
        CocoDetection(path)[0]


def test_argument_checks(tmp_path):
    path = _small(tmp_path, draw=False)
    with pytest.raises(ValueError, match="min_area"):
        CocoDetection(path, min_area=-1)
    with pytest.raises(ValueError, match="image_dir"):
        CocoDetection(json.loads(path.read_text()))
    ds = CocoDetection(path, load_images=False)
    with pytest.raises(IndexError, match="index"):
        ds[5]
    with pytest.raises(ValueError, match="image_id"):
        ds.index_of(77)


# ------------------------------------------------------------------------------------------- dataset with images
def test_dataset_loads_images_boxes_match_pixels(tmp_path):
    ds = CocoDetection(_small(tmp_path))
    assert ds.image_dir == tmp_path / "images"
    image, target, meta = ds[0]
    assert image.shape == (3, 40, 60)
    for x1, y1, x2, y2 in target["boxes"].long().tolist():
        assert image[:, y1:y2, x1:x2].min() == 1.0  # drawn rectangles are inside the boxes
    assert image.sum() == pytest.approx(3 * (10 * 8 + 20 * 20))
    assert meta["altitude_m"] == 30.0 and meta["gimbal_pitch"] == 90.0 and meta["source"] == "mavic"
    assert meta["camera"] is None  # a 60x40 image matches no preset
    assert ds.index_of(2) == 1 and ds.image_ids == [1, 2]


def test_transforms_and_collate(tmp_path):
    def flip(image, target):
        target = dict(target, boxes=target["boxes"][:, [2, 1, 0, 3]] * torch.tensor([-1, 1, -1, 1]) + torch.tensor(
            [60, 0, 60, 0]))
        return image.flip(-1), target

    ds = CocoDetection(_small(tmp_path), transforms=flip)
    images, targets, metas = collate_fn([ds[0], ds[1]])
    assert isinstance(images, list) and len(images) == len(targets) == len(metas) == 2
    x1, y1, x2, y2 = targets[0]["boxes"][0].long().tolist()
    assert (x1, x2) == (60 - 15, 60 - 5)
    assert images[0][:, y1:y2, x1:x2].min() == 1.0
    loader = torch.utils.data.DataLoader(ds, batch_size=2, collate_fn=collate_fn)
    assert [len(b[0]) for b in loader] == [2]
    assert collate_fn([]) == ([], [], [])


# ------------------------------------------------------------------------------------------- writers
def test_predictions_to_coco_results_and_file(tmp_path):
    preds = [
        {"image_id": torch.tensor(3), "boxes": torch.tensor([[1.0, 2.0, 11.0, 7.0], [0, 0, 1, 1]]),
         "scores": torch.tensor([0.9, 0.25]), "labels": torch.tensor([2, 1])},
        {"image_id": 4, "boxes": torch.zeros(0, 4), "scores": torch.zeros(0), "labels": torch.zeros(0, dtype=torch.long)},
    ]
    results = predictions_to_coco_results(preds)
    assert results == [
        {"image_id": 3, "category_id": 2, "bbox": [1.0, 2.0, 10.0, 5.0], "score": pytest.approx(0.9)},
        {"image_id": 3, "category_id": 1, "bbox": [0.0, 0.0, 1.0, 1.0], "score": 0.25},
    ]
    path = write_coco_results(tmp_path / "out" / "res.json", preds)
    assert json.loads(path.read_text())[0]["bbox"] == [1.0, 2.0, 10.0, 5.0]
    with pytest.raises(ValueError, match=r"predictions\[0\]: expected boxes \[K, 4\]"):
        predictions_to_coco_results([{"image_id": 1, "boxes": torch.zeros(2, 4), "scores": torch.zeros(3),
                                      "labels": torch.zeros(2)}])
    with pytest.raises(ValueError, match="image_id, boxes, scores, labels"):
        predictions_to_coco_results([{"boxes": torch.zeros(0, 4)}])


def test_write_coco_fills_defaults_and_round_trips(tmp_path):
    images = [{"id": 7, "file_name": "x.jpg", "width": 100, "height": 50, "meta": {"altitude": 80}}]
    anns = [{"image_id": 7, "category_id": 1, "bbox": [1, 2, 3, 4]}, {"id": 3, "image_id": 7, "category_id": 5,
                                                                       "bbox": [0, 0, 10, 10]}]
    before = copy.deepcopy(anns)
    path = write_coco(tmp_path / "gt.json", images, anns)
    assert anns == before  # inputs untouched
    data = load_coco(path)
    assert [a["id"] for a in data["annotations"]] == [4, 3]
    assert data["annotations"][0]["area"] == 12 and data["annotations"][0]["iscrowd"] == 0
    assert [c["id"] for c in data["categories"]] == [0, 1, 2, 3, 4, 5]
    assert read_altitude(data["images"][0]) == 80
    with pytest.raises(ValueError, match="unknown image id"):
        write_coco(tmp_path / "bad.json", images, [{"image_id": 8, "category_id": 1, "bbox": [0, 0, 1, 1]}])


def test_merge_coco_renumbers_after_the_base():
    base = {"info": {"a": 1}, "images": [{"id": 4, "file_name": "a.jpg"}],
            "annotations": [{"id": 10, "image_id": 4}]}
    extra = {"images": [{"id": 1, "file_name": "f1.jpg"}, {"id": 2, "file_name": "f2.jpg"}],
             "annotations": [{"id": 1, "image_id": 2}, {"id": 2, "image_id": 2}, {"id": 3, "image_id": 1}]}
    out = merge_coco(base, [extra])
    assert [(im["id"], im["file_name"]) for im in out["images"]] == [(4, "a.jpg"), (5, "f1.jpg"), (6, "f2.jpg")]
    assert [(a["id"], a["image_id"]) for a in out["annotations"]] == [(10, 4), (11, 6), (12, 6), (13, 5)]
    assert out["info"] == {"a": 1} and len(base["images"]) == 1 and extra["images"][0]["id"] == 1
    with pytest.raises(ValueError, match="annotation 7 refers to image 9"):
        merge_coco(base, [{"images": [], "annotations": [{"id": 7, "image_id": 9}]}])
