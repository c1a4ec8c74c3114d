"""Tests of maritime_sod.data.synthetic: determinism, COCO output, physical sizes, recipes, realism vs SeaDronesSee."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO

from maritime_sod.classes import CLASS_IDS, TARGET_CLASS_IDS
from maritime_sod.data.synthetic import (
    RECIPES,
    SEA_CONDITIONS,
    ObjectSpec,
    Part,
    SceneConfig,
    ViewGeometry,
    generate_annotations,
    generate_dataset,
    render_scene,
)
from maritime_sod.data.synthetic.objects import rasterize
from maritime_sod.tiling.camera import get_camera


@pytest.fixture(scope="module")
def quick_set(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("quick")
    return generate_dataset(out, recipe="quick", seed=0)


# ---------------------------------------------------------------------------------------------------------------
# Determinism
# ---------------------------------------------------------------------------------------------------------------


def test_same_seed_same_bytes_different_seed_differs(tmp_path):
    a = generate_dataset(tmp_path / "a", recipe="quick", seed=5, num_images=1)
    b = generate_dataset(tmp_path / "b", recipe="quick", seed=5, num_images=1)
    c = generate_dataset(tmp_path / "c", recipe="quick", seed=6, num_images=1)
    name = "000001.jpg"
    assert (a.parent / "images" / name).read_bytes() == (b.parent / "images" / name).read_bytes()
    assert a.read_bytes() == b.read_bytes()
    assert (a.parent / "images" / name).read_bytes() != (c.parent / "images" / name).read_bytes()


def test_render_scene_deterministic_and_layout_only_matches():
    img1, anns1 = render_scene("trinity_multispectral", 60.0, seed=7)
    img2, anns2 = render_scene("trinity_multispectral", 60.0, seed=7)
    assert img1.dtype == np.uint8 and img1.shape == (930, 1230, 3)
    assert np.array_equal(img1, img2) and anns1 == anns2
    none, anns3 = render_scene("trinity_multispectral", 60.0, seed=7, layout_only=True)
    assert none is None and anns3 == anns1
    img4, _ = render_scene("trinity_multispectral", 60.0, seed=8)
    assert not np.array_equal(img1, img4)


# ---------------------------------------------------------------------------------------------------------------
# COCO output
# ---------------------------------------------------------------------------------------------------------------


def test_coco_file_valid(quick_set):
    coco = COCO(str(quick_set))
    data = json.loads(quick_set.read_text())
    assert len(data["images"]) == RECIPES["quick"].num_images
    assert [c["id"] for c in data["categories"]] == [0] + TARGET_CLASS_IDS
    ids = [a["id"] for a in data["annotations"]]
    assert len(ids) == len(set(ids)) and len(ids) > 0
    for img in data["images"]:
        assert (quick_set.parent / "images" / img["file_name"]).is_file()
        assert img["source"] in ("dji_m210_1080p", "trinity_multispectral")
        cam = get_camera(img["source"])
        assert (img["width"], img["height"]) == (cam.width, cam.height)
        assert img["meta"] is None or img["meta"]["sea_condition"] == img["sea_condition"]
    for a in data["annotations"]:
        img = coco.imgs[a["image_id"]]
        x, y, w, h = a["bbox"]
        assert a["area"] > 0 and w > 0 and h > 0 and a["iscrowd"] == 0
        assert 0 <= x and 0 <= y and x + w <= img["width"] and y + h <= img["height"]
        assert a["category_id"] in TARGET_CLASS_IDS
        m = mask_utils.decode(a["segmentation"])
        assert m.shape == (img["height"], img["width"])
        assert int(m.sum()) == a["area"]
        ys, xs = np.nonzero(m)
        assert [xs.min(), ys.min(), xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min()] == a["bbox"]
        assert list(mask_utils.toBbox(a["segmentation"])) == a["bbox"]


def test_meta_schemas_and_null(quick_set):
    data = json.loads(quick_set.read_text())
    metas = [i["meta"] for i in data["images"]]
    assert any(m is None for m in metas)
    for img in data["images"]:
        m = img["meta"]
        if m is None:
            continue
        if img["source"] == "trinity_multispectral":
            assert m["altitude"] > 0 and m["gimbal_pitch"] == 90.0
        else:
            assert m["height_above_takeoff(meter)"] > 0 and 45 <= m["gimbal_pitch(degrees)"] <= 90


def test_background_recipe_has_no_annotations(tmp_path):
    ann = generate_dataset(tmp_path, recipe="background", num_images=1)
    data = json.loads(ann.read_text())
    assert data["annotations"] == [] and len(data["images"]) == 1
    layout = generate_annotations("background")
    assert layout["annotations"] == [] and len(layout["images"]) == RECIPES["background"].num_images
    # all sea conditions, in equal shares
    conds = [i["sea_condition"] for i in layout["images"]]
    counts = [conds.count(c) for c in SEA_CONDITIONS]
    assert min(counts) >= 1 and max(counts) - min(counts) <= 1


# ---------------------------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------------------------


def test_bad_input(tmp_path):
    with pytest.raises(ValueError, match="recipe: expected one of .*default.*got 'nope'"):
        generate_dataset(tmp_path, recipe="nope")
    with pytest.raises(ValueError, match=r"num_images: expected a positive int \(0 only with flights\), got 0"):
        generate_dataset(tmp_path, recipe="quick", num_images=0)
    with pytest.raises(ValueError, match="seed: expected a non-negative int, got -1"):
        generate_dataset(tmp_path, recipe="quick", seed=-1)
    with pytest.raises(ValueError, match="name: expected one of .*dji_mavic_4k.*got 'gopro'"):
        render_scene("gopro", 10.0)
    with pytest.raises(ValueError, match="altitude_m: expected a positive"):
        render_scene("dji_mavic_4k", 0.0)
    with pytest.raises(ValueError, match="altitude_m: expected a positive"):
        render_scene("dji_mavic_4k", -5.0)
    with pytest.raises(ValueError, match=r"gimbal_pitch_deg: expected a value in \[45, 90\], got 30"):
        render_scene("dji_mavic_4k", 10.0, gimbal_pitch_deg=30)
    with pytest.raises(ValueError, match="sea_condition: expected one of .*calm_blue.*got 'stormy'"):
        render_scene("dji_mavic_4k", 10.0, sea_condition="stormy", layout_only=True)


# ---------------------------------------------------------------------------------------------------------------
# Physical size
# ---------------------------------------------------------------------------------------------------------------


def _rect_swimmer(length_m: float, width_m: float) -> ObjectSpec:
    rect = np.array([[-length_m / 2, -width_m / 2], [length_m / 2, -width_m / 2], [length_m / 2, width_m / 2],
                     [-length_m / 2, width_m / 2]])
    return ObjectSpec(CLASS_IDS["swimmer"], "test", [Part([rect], np.array([0.9, 0.6, 0.5]))], length_m, width_m)


@pytest.mark.parametrize("altitude", [10.0, 20.0, 60.0, 150.0])
def test_swimmer_of_known_length_covers_expected_pixels(altitude):
    cam = get_camera("dji_mavic_4k")
    gsd = 2 * altitude * math.tan(math.radians(65.0) / 2) / 3840  # the thesis's Eq. 2.1 with the 65 deg FOV
    geom = ViewGeometry(cam.width, cam.height, altitude, 90.0, cam.gsd(altitude))
    spec = _rect_swimmer(1.8, 0.5)
    spec.center = (1000.3, 700.7)
    spec.scale = tuple(float(v[0]) for v in geom.scale_at_row(np.array([700.7])))
    r = rasterize(spec, cam.height, cam.width)
    x1, y1, x2, y2 = r.bbox()
    assert abs((x2 - x1) - 1.8 / gsd) <= 1.5 and abs((y2 - y1) - 0.5 / gsd) <= 1.5
    assert r.area == pytest.approx(0.9 / gsd**2, rel=0.03, abs=3)


def test_oblique_objects_shrink_towards_the_top():
    cam = get_camera("dji_mavic_4k")
    geom = ViewGeometry(cam.width, cam.height, 50.0, 60.0, cam.gsd(50.0))
    areas = []
    for y in (300.0, 1080.0, 1900.0):
        spec = _rect_swimmer(1.8, 0.5)
        spec.center = (1900.0, y)
        spec.scale = tuple(float(v[0]) for v in geom.scale_at_row(np.array([y])))
        areas.append(rasterize(spec, cam.height, cam.width).area)
    assert areas[0] < areas[1] < areas[2]
    # area scales with s_x * s_y = (f / h)^2 D^3, D = sin(pitch) - v cos(pitch), v = (cy - y) / f
    f = 50.0 / cam.gsd(50.0)
    d = [math.sin(math.radians(60)) - (1080 - y) / f * math.cos(math.radians(60)) for y in (300.0, 1900.0)]
    assert areas[0] / areas[2] == pytest.approx((d[0] / d[1]) ** 3, rel=0.05)
    # nadir: one scale everywhere, equal to 1 / GSD
    nadir = ViewGeometry(cam.width, cam.height, 50.0, 90.0, cam.gsd(50.0))
    sx, sy = nadir.scale_at_row(np.array([0.0, 1080.0, 2160.0]))
    assert np.allclose(sx, 1 / cam.gsd(50.0)) and np.allclose(sy, 1 / cam.gsd(50.0))


def test_rendered_buoys_have_their_physical_diameter():
    """Buoys are discs of 1.45-1.95 m: whatever their orientation, the mask gives back the diameter."""
    cfg = SceneConfig(class_weights={5: 1.0}, distractors_per_image=(0, 0))
    altitude = 25.0
    gsd = get_camera("dji_m210_1080p").gsd(altitude)
    _, anns = render_scene("dji_m210_1080p", altitude, seed=3, config=cfg, num_objects=8, layout_only=True)
    assert len(anns) >= 5
    for a in anns:
        diameter = 2 * math.sqrt(a["area"] / math.pi) * gsd
        assert 1.42 <= diameter <= 1.98, diameter
        x1, y1, x2, y2 = a["bbox"]
        assert 1.42 <= (x2 - x1) * gsd <= 2.0


# ---------------------------------------------------------------------------------------------------------------
# Recipes: class mix, meta null share, realism against SeaDronesSee val
# ---------------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def default_layout() -> dict:
    """Annotations of the default recipe (layout only, 160 images: 4x the benchmark set, for stable shares)."""
    return generate_annotations("default", seed=0, num_images=160)


def test_default_class_frequencies_near_seadronessee(default_layout):
    targets = {"swimmer": 0.64, "boat": 0.23, "buoy": 0.06, "life_saving_appliances": 0.03, "jetski": 0.03}
    cats = [a["category_id"] for a in default_layout["annotations"]]
    n = len(cats)
    assert 4.5 <= n / len(default_layout["images"]) <= 7.5  # SeaDronesSee val: 6.2 objects per image
    for name, share in targets.items():
        got = cats.count(CLASS_IDS[name]) / n
        assert abs(got - share) <= (0.05 if share > 0.1 else 0.025), (name, got)


def test_meta_null_share(default_layout):
    for images in (default_layout["images"], generate_annotations("default")["images"]):
        share = np.mean([i["meta"] is None for i in images])
        assert 0.10 <= share <= 0.15, share
    assert {i["source"] for i in default_layout["images"]} == {
        "dji_mavic_4k", "dji_m210_1080p", "trinity_20mp", "trinity_multispectral"}
    # trinity_20mp is mostly without altitude, as in the real data
    t20 = [i for i in default_layout["images"] if i["source"] == "trinity_20mp"]
    assert np.mean([i["meta"] is None for i in t20]) > 0.5


def _per_class_medians(coco: dict, value, min_pitch=lambda cid: 60.0) -> dict:
    """(median, count) per class of `value(bbox, altitude)` over 3840x2160 images whose |gimbal pitch| is at least
    `min_pitch(class id)`."""
    images = {i["id"]: i for i in coco["images"]}
    values: dict = {}
    for a in coco["annotations"]:
        img = images[a["image_id"]]
        meta = img.get("meta")
        if (img["width"], img["height"]) != (3840, 2160) or not meta:
            continue
        alt = meta.get("height_above_takeoff(meter)", meta.get("altitude"))
        pitch = meta.get("gimbal_pitch(degrees)", meta.get("gimbal_pitch"))
        if alt is None or pitch is None or abs(pitch) < min_pitch(a["category_id"]):
            continue
        values.setdefault(a["category_id"], []).append(value(a["bbox"], alt))
    return {c: (float(np.median(v)), len(v)) for c, v in values.items()}


def _size_altitude_medians(coco: dict) -> dict:
    """Median of sqrt(w * h) x altitude (px m) per class over 4K images with gimbal pitch >= 60."""
    return _per_class_medians(coco, lambda b, alt: math.sqrt(b[2] * b[3]) * alt)


def test_realism_size_altitude_medians_within_factor_of_real(fixtures_dir, default_layout):
    real = _size_altitude_medians(json.loads((fixtures_dir / "seadronessee" / "instances_val.json").read_text()))
    # the figures quoted in the data issue (4K camera, pitch >= 60 deg)
    assert real[1][0] == pytest.approx(3500, rel=0.02)
    assert real[2][0] == pytest.approx(15200, rel=0.02)
    assert real[4][0] == pytest.approx(2150, rel=0.02)
    synth = _size_altitude_medians(default_layout)
    for cid in (1, 2, 4):
        assert synth[cid][1] >= 10, (cid, synth[cid])
        ratio = synth[cid][0] / real[cid][0]
        assert 1 / 1.5 <= ratio <= 1.5, (cid, synth[cid][0], real[cid][0])


# ---------------------------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------------------------


def test_cli_synth_quick(tmp_path, capsys):
    from maritime_sod.cli import main

    png = tmp_path / "sheet.png"
    rc = main(["synth", "--out", str(tmp_path / "q"), "--recipe", "quick", "--num-images", "2", "--no-progress",
               "--contact-sheet", str(png)])
    assert rc == 0
    data = json.loads((tmp_path / "q" / "annotations.json").read_text())
    assert len(data["images"]) == 2 and len(list((tmp_path / "q" / "images").glob("*.jpg"))) == 2
    assert png.is_file() and png.stat().st_size > 1000
    assert "wrote 2 images" in capsys.readouterr().out
    assert main(["synth", "--out", str(tmp_path / "bad"), "--recipe", "quick", "--seed", "-3"]) == 2
    assert "seed: expected a non-negative int, got -3" in capsys.readouterr().err


def test_distractors_are_recorded_per_image_never_as_annotations():
    coco = generate_annotations("default", seed=0, num_images=12)
    boxes = [(im, d) for im in coco["images"] for d in im["distractors"]]
    assert len(boxes) >= 12  # 0-6 per image by default
    for im, d in boxes:
        x, y, w, h = d["bbox"]
        assert w > 0 and h > 0 and x >= 0 and y >= 0 and x + w <= im["width"] + 1e-6 and y + h <= im["height"] + 1e-6
        assert isinstance(d["kind"], str) and d["kind"]
    assert all(a["category_id"] != 0 for a in coco["annotations"])


def test_realism_long_side_in_metres_all_five_classes(fixtures_dir, default_layout):
    """Long side x nadir GSD (4K frames, |pitch| >= 60 deg; jet-skis >= 45 deg): synthetic medians within 1.35x of
    the real SeaDronesSee val medians for every class (real: swimmer 1.34, boat 6.27, jet-ski 2.05, LSA 0.83,
    buoy 1.66 m)."""
    def medians(coco):
        gsd = lambda alt: 2 * alt * math.tan(math.radians(65.0 / 2)) / 3840  # noqa: E731 (thesis Eq. 2.1)
        out = _per_class_medians(coco, lambda b, alt: max(b[2], b[3]) * gsd(alt),
                                 min_pitch=lambda cid: 45.0 if cid == 3 else 60.0)
        return {c: m for c, (m, _) in out.items()}

    real = medians(json.loads((fixtures_dir / "seadronessee" / "instances_val.json").read_text()))
    for cid, value in {1: 1.34, 2: 6.27, 3: 2.05, 4: 0.83, 5: 1.66}.items():
        assert real[cid] == pytest.approx(value, abs=0.01), (cid, real[cid])
    synth = medians(default_layout)
    for cid in (1, 2, 3, 4, 5):
        ratio = synth[cid] / real[cid]
        assert 1 / 1.35 <= ratio <= 1.35, (cid, synth[cid], real[cid])
