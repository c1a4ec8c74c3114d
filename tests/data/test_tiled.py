"""maritime_sod.data.tiled: tile windows, box cropping, tiled COCO sets, splits, and the tile-dataset CLI."""
import json

import numpy as np
import pytest
import torch

from maritime_sod.cli import main
from maritime_sod.data.coco import CocoDetection, load_coco, write_coco
from maritime_sod.data.image import load_image, save_image
from maritime_sod.data.tiled import crop_boxes, grid_windows, split_dataset, tile_coco_dataset, tile_windows


# ------------------------------------------------------------------------------------------- windows
def test_grid_windows_2x2_and_odd_sizes():
    assert grid_windows(40, 60).tolist() == [[0, 0, 30, 20], [30, 0, 60, 20], [0, 20, 30, 40], [30, 20, 60, 40]]
    w = grid_windows(5, 7, (2, 3))
    assert w.tolist() == [[0, 0, 2, 2], [2, 0, 4, 2], [4, 0, 7, 2], [0, 2, 2, 5], [2, 2, 4, 5], [4, 2, 7, 5]]
    assert w.dtype == torch.int64
    with pytest.raises(ValueError, match="grid"):
        grid_windows(5, 7, (0, 2))
    with pytest.raises(ValueError, match="at most 5 rows"):
        grid_windows(5, 7, (6, 1))


def test_tile_windows_crop_clips_to_small_images():
    assert tile_windows(300, 500, crop_size=640).tolist() == [[0, 0, 500, 300]]
    w = tile_windows(1080, 1920, crop_size=512, overlap=0.2)
    assert w.shape == (15, 4)  # REFERENCE.md section 4
    assert w[:, 2].max() == 1920 and w[:, 3].max() == 1080
    assert tile_windows(40, 60).tolist() == grid_windows(40, 60).tolist()  # default 2 x 2
    with pytest.raises(ValueError, match="grid, crop_size"):
        tile_windows(40, 60, grid=(2, 2), crop_size=10)


# ------------------------------------------------------------------------------------------- crop_boxes
def test_crop_boxes_exact_visibility():
    windows = torch.tensor([[0, 0, 10, 10], [10, 0, 20, 10]])
    boxes = torch.tensor([[8.0, 2.0, 12.0, 4.0],   # half in each tile
                          [1.0, 1.0, 3.0, 3.0],    # only in tile 0
                          [9.0, 0.0, 19.0, 1.0]])  # 10 % / 90 %
    local, keep, vis = crop_boxes(boxes, windows, min_visibility=0.3)
    assert torch.allclose(vis, torch.tensor([[0.5, 1.0, 0.1], [0.5, 0.0, 0.9]], dtype=vis.dtype))
    assert keep.tolist() == [[True, True, False], [True, False, True]]
    assert local[1, 0].tolist() == [0.0, 2.0, 2.0, 4.0]
    assert local[1, 2].tolist() == [0.0, 0.0, 9.0, 1.0]
    _, keep_all, _ = crop_boxes(boxes, windows, min_visibility=0.0)
    assert keep_all.tolist() == [[True, True, True], [True, False, True]]  # touching is not inside


def test_crop_boxes_empty_and_bad_args():
    local, keep, vis = crop_boxes(torch.zeros(0, 4), torch.tensor([[0, 0, 5, 5]]))
    assert local.shape == (1, 0, 4) and keep.shape == (1, 0) and vis.shape == (1, 0)
    with pytest.raises(ValueError, match="min_visibility"):
        crop_boxes(torch.zeros(0, 4), torch.tensor([[0, 0, 5, 5]]), min_visibility=1.5)


def test_crop_boxes_property_random():
    g = torch.Generator().manual_seed(0)
    xy = torch.rand(50, 2, generator=g) * 90
    boxes = torch.cat((xy, xy + 1 + torch.rand(50, 2, generator=g) * 30), dim=1)
    windows = tile_windows(100, 120, crop_size=32, overlap=0.25)
    local, keep, vis = crop_boxes(boxes, windows, min_visibility=0.2)
    offsets = windows[:, None, :2].repeat(1, 1, 2).double()
    back = local + offsets
    inter = torch.cat((torch.maximum(boxes[None, :, :2], windows[:, None, :2]),
                       torch.minimum(boxes[None, :, 2:], windows[:, None, 2:])), dim=-1).double()
    assert torch.allclose(back[keep], inter[keep])
    assert (local[keep] >= 0).all()
    assert (vis[keep] >= 0.2).all() and ((vis < 0.2) & keep).sum() == 0
    # every box is fully inside at least one 32 px tile when it is at most 8 px (overlap 8)
    small = ((boxes[:, 2:] - boxes[:, :2]) <= 8).all(dim=1)
    assert torch.isclose(vis[:, small].max(dim=0).values.float(), torch.ones(int(small.sum()))).all()


# ------------------------------------------------------------------------------------------- tiled datasets
def _scene(tmp_path, specs, size=(40, 60), parent_meta=None):
    """Images with white rectangles where the boxes are. specs: {file_name: [(cat, x, y, w, h), ...]}"""
    h, w = size
    images, anns = [], []
    rng = np.random.default_rng(0)
    for i, (name, boxes) in enumerate(specs.items(), start=1):
        pixels = rng.integers(0, 100, size=(h, w, 3), dtype=np.uint8)
        for cat, x, y, bw, bh in boxes:
            pixels[y:y + bh, x:x + bw] = 255
            anns.append({"image_id": i, "category_id": cat, "bbox": [x, y, bw, bh]})
        save_image(tmp_path / "src" / name, pixels)
        images.append({"id": i, "file_name": name, "width": w, "height": h,
                       "meta": parent_meta or {"height_above_takeoff(meter)": 10.0 * i}, "source": {"drone": "mavic"},
                       "date_time": "2020"})
    return write_coco(tmp_path / "src" / "ann.json", images, anns)


def test_tile_2x2_boxes_pixels_and_provenance(tmp_path):
    ann = _scene(tmp_path, {"a.png": [(1, 2, 3, 6, 4), (2, 26, 14, 8, 10)], "b.png": []})
    out = tile_coco_dataset(ann, tmp_path / "src", tmp_path / "tiles")
    data = load_coco(out)
    stats = data["info"]["tiling"]
    # box 2 spans x 26..34, y 14..24 over the four tiles of a.png: visibility 4x6/80 = 0.3 in the top two
    # (kept: >= 0.3), 4x4/80 = 0.2 in the bottom two (dropped fragments, so those tiles count as empty)
    assert stats["tiles"] == 8 and stats["empty_tiles"] == 6 and stats["empty_tiles_kept"] == 0
    assert stats["tiles_with_objects"] == 2 and stats["fragments_dropped"] == 2
    assert stats["boxes_in"] == 2 and stats["boxes_out"] == 3
    assert [im["window"] for im in data["images"]] == [[0, 0, 30, 20], [30, 0, 60, 20]]
    assert all(im["parent_id"] == 1 and im["meta"] == {"height_above_takeoff(meter)": 10.0} and
               im["source"] == {"drone": "mavic"} and im["date_time"] == "2020" for im in data["images"])
    assert data["images"][1]["offset"] == [30, 0] and data["images"][1]["file_name"] == "a_x30_y0.png"
    assert data["images"][0]["parent_width"] == 60 and data["images"][0]["width"] == 30

    parent = load_image(tmp_path / "src" / "a.png")
    ds = CocoDetection(out)
    for i in range(len(ds)):
        image, target, meta = ds[i]
        x1, y1, x2, y2 = ds.image_entry(i)["window"]
        assert torch.equal(image, parent[:, y1:y2, x1:x2])
        for bx1, by1, bx2, by2 in target["boxes"].long().tolist():
            assert image[:, by1:by2, bx1:bx2].min() == 1.0
        assert meta["altitude_m"] == 10.0
    boxes = {a["parent_annotation_id"]: [] for a in data["annotations"]}
    for a in data["annotations"]:
        off = next(im["offset"] for im in data["images"] if im["id"] == a["image_id"])
        boxes[a["parent_annotation_id"]].append([a["bbox"][0] + off[0], a["bbox"][1] + off[1], a["bbox"][2], a["bbox"][3]])
    assert boxes[1] == [[2, 3, 6, 4]]
    assert sorted(boxes[2]) == [[26, 14, 4, 6], [30, 14, 4, 6]]


def test_min_visibility_zero_keeps_every_fragment(tmp_path):
    ann = _scene(tmp_path, {"a.png": [(2, 26, 14, 8, 10)]})
    data = load_coco(tile_coco_dataset(ann, None, tmp_path / "t", min_visibility=0.0))
    assert len(data["annotations"]) == 4 and data["info"]["tiling"]["fragments_dropped"] == 0
    assert sum(a["area"] for a in data["annotations"]) == pytest.approx(80)


def test_empty_fraction_is_deterministic_and_counted(tmp_path):
    specs = {f"{i}.png": ([(1, 1, 1, 4, 4)] if i % 2 else []) for i in range(10)}
    ann = _scene(tmp_path, specs)
    runs = [load_coco(tile_coco_dataset(ann, tmp_path / "src", tmp_path / f"t{k}", empty_fraction=0.25, seed=s))
            for k, s in enumerate([3, 3, 4])]
    stats = runs[0]["info"]["tiling"]
    assert stats["tiles"] == 40 and stats["tiles_with_objects"] == 5 and stats["empty_tiles"] == 35
    assert stats["empty_tiles_kept"] == round(0.25 * 35) == len(runs[0]["images"]) - 5
    names = [[im["file_name"] for im in r["images"]] for r in runs]
    assert names[0] == names[1] and names[0] != names[2]
    assert len(load_coco(tile_coco_dataset(ann, None, tmp_path / "all", empty_fraction=1.0))["images"]) == 40


def test_fixed_crops_of_a_small_image_and_camera_from_parent(tmp_path):
    ann = _scene(tmp_path, {"m.png": [(5, 600, 400, 20, 20)]}, size=(930, 1230),
                 parent_meta={"altitude": 120.0, "gimbal_pitch": 90.0})
    images = load_coco(ann)["images"]
    images[0]["source"] = {"drone": "trinity"}
    write_coco(ann, images, load_coco(ann)["annotations"])
    data = load_coco(tile_coco_dataset(ann, None, tmp_path / "crops", crop_size=1300, overlap=0))
    assert [im["window"] for im in data["images"]] == [[0, 0, 1230, 930]]  # smaller than a crop: one tile
    ds = CocoDetection(tmp_path / "crops" / "annotations.json", load_images=False)
    assert ds.get_meta(0)["camera"] == "trinity_multispectral" and ds.get_meta(0)["altitude_m"] == 120.0


def test_tile_argument_errors(tmp_path):
    ann = _scene(tmp_path, {"a.png": []})
    with pytest.raises(ValueError, match="min_visibility"):
        tile_coco_dataset(ann, None, tmp_path / "t", min_visibility=2)
    with pytest.raises(ValueError, match="empty_fraction"):
        tile_coco_dataset(ann, None, tmp_path / "t", empty_fraction=-0.1)
    with pytest.raises(ValueError, match="grid, crop_size"):
        tile_coco_dataset(ann, None, tmp_path / "t", grid=(2, 2), crop_size=8)
    with pytest.raises(FileNotFoundError, match="nope.json"):
        tile_coco_dataset(tmp_path / "nope.json", None, tmp_path / "t")


# ------------------------------------------------------------------------------------------- split
def _many(tmp_path, n, parents=None):
    images = [{"id": i, "file_name": f"{i}.jpg", "width": 10, "height": 10} for i in range(1, n + 1)]
    if parents:
        for im in images:
            im["parent_id"] = parents(im["id"])
    anns = [{"image_id": i, "category_id": 1, "bbox": [0, 0, 2, 2]} for i in range(1, n + 1)]
    return write_coco(tmp_path / "all.json", images, anns)


def test_split_counts_disjoint_and_deterministic(tmp_path):
    ann = _many(tmp_path, 10)
    a = {k: load_coco(p) for k, p in split_dataset(ann, tmp_path / "a", seed=1).items()}
    b = {k: load_coco(p) for k, p in split_dataset(ann, tmp_path / "b", seed=1).items()}
    c = {k: load_coco(p) for k, p in split_dataset(ann, tmp_path / "c", seed=2).items()}
    assert [len(a[k]["images"]) for k in ("train", "val", "test")] == [7, 2, 1]
    ids = [{im["id"] for im in a[k]["images"]} for k in a]
    assert set().union(*ids) == set(range(1, 11)) and sum(map(len, ids)) == 10
    assert a == b and a != c
    for split in a.values():
        image_ids = {im["id"] for im in split["images"]}
        assert {x["image_id"] for x in split["annotations"]} <= image_ids
        assert len(split["annotations"]) == len(image_ids)
    assert [len(v["images"]) for v in
            (load_coco(p) for p in split_dataset(ann, tmp_path / "d", (0.5, 0.5)).values())] == [5, 5]


def test_split_keeps_tiles_of_a_parent_together(tmp_path):
    ann = _many(tmp_path, 40, parents=lambda i: (i - 1) // 4)
    splits = {k: load_coco(p) for k, p in split_dataset(ann, tmp_path / "s").items()}
    parent_split = {}
    for name, data in splits.items():
        for im in data["images"]:
            assert parent_split.setdefault(im["parent_id"], name) == name
    assert [len(splits[k]["images"]) for k in ("train", "val", "test")] == [28, 8, 4]


@pytest.mark.parametrize("fractions", [(0.5, 0.6), (1.0,), (0.5, 0.5, 0.0, 0.0), (-0.1, 0.6, 0.5)])
def test_split_bad_fractions(tmp_path, fractions):
    with pytest.raises(ValueError, match="fractions"):
        split_dataset(_many(tmp_path, 3), tmp_path / "s", fractions)


# ------------------------------------------------------------------------------------------- CLI
def test_cli_tile_dataset_with_split(tmp_path, capsys):
    specs = {f"{i}.png": [(1, 1, 1, 4, 4), (3, 40, 30, 6, 6)] for i in range(5)}
    ann = _scene(tmp_path, specs)
    rc = main(["tile-dataset", str(ann), "--images", str(tmp_path / "src"), "--out", str(tmp_path / "o"),
               "--grid", "2x2", "--split", "0.6,0.2,0.2", "--no-progress"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "10 tiles (10 with objects, 0 of 10 empty) from 5 images" in out
    sizes = [len(json.loads((tmp_path / "o" / f"{k}.json").read_text())["images"]) for k in ("train", "val", "test")]
    assert sizes == [6, 2, 2]
    rc = main(["tile-dataset", str(ann), "--out", str(tmp_path / "o2"), "--crop", "20x30", "--overlap", "0"])
    assert rc == 0 and len(load_coco(tmp_path / "o2" / "annotations.json")["images"]) == 10
    assert main(["tile-dataset", str(ann), "--out", str(tmp_path / "o3"), "--crop", "abc"]) == 2
    assert "--crop: expected" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------- scale-matched tiles
def _m210_frame(tmp_path, distractors=()):
    """One 1920x1080 M210 frame at 20 m with one 30 x 30 px object at (960, 540); optional distractor boxes."""
    img = torch.zeros(3, 1080, 1920)
    img[0, 540:570, 960:990] = 1.0
    save_image(tmp_path / "src" / "images" / "f.png", img)
    entry = {"id": 1, "file_name": "f.png", "width": 1920, "height": 1080, "source": "dji_m210_1080p",
             "meta": {"height_above_takeoff(meter)": 20.0}, "distractors": [{"bbox": list(b), "kind": "plank"}
                                                                             for b in distractors]}
    return write_coco(tmp_path / "src" / "annotations.json", [entry],
                      [{"image_id": 1, "category_id": 1, "bbox": [960, 540, 30, 30]}])


def test_tile_coco_dataset_native_and_dss_scales(tmp_path):
    ann = _m210_frame(tmp_path)
    out = tile_coco_dataset(ann, None, tmp_path / "t", crop_size=640, overlap=0.2, scale_policy=["none", "dss_v2"])
    coco = load_coco(out)
    native = [im for im in coco["images"] if "scale" not in im]
    dss = [im for im in coco["images"] if "scale" in im]
    # native: the object lies in the tiles whose window contains x 960-990, y 540-570 (cols 512 and 1024 ... )
    assert all("_s1_" not in im["file_name"] for im in native) and len(native) >= 1
    # dss_v2 for the M210 1080p at 20 m: the Mavic's 640 px bin read as a GSD -> 640x360, one tile, scale 1/3
    assert len(dss) == 1 and dss[0]["file_name"] == "f_s1_x0_y0.png"
    assert (dss[0]["width"], dss[0]["height"]) == (640, 360)
    assert dss[0]["scale"] == pytest.approx([1 / 3, 1 / 3])
    (a,) = [a for a in coco["annotations"] if a["image_id"] == dss[0]["id"]]
    assert a["bbox"] == pytest.approx([320.0, 180.0, 10.0, 10.0])
    tile = load_image(tmp_path / "t" / "images" / dss[0]["file_name"])
    assert tile.shape == (3, 360, 640) and tile[0, 182:188, 322:328].min() > 0.9
    assert coco["info"]["tiling"]["scale_policy"] == ["none", "dss_v2"]
    with pytest.raises(ValueError, match="scale_policy: expected policy names"):
        tile_coco_dataset(ann, None, tmp_path / "bad", crop_size=640, scale_policy=[3])


def test_tile_coco_dataset_same_size_policies_are_not_duplicated(tmp_path):
    ann = _m210_frame(tmp_path)
    a = load_coco(tile_coco_dataset(ann, None, tmp_path / "a", crop_size=640, scale_policy=["none"]))
    b = load_coco(tile_coco_dataset(ann, None, tmp_path / "b", crop_size=640, scale_policy=["none", "none"]))
    assert len(a["images"]) == len(b["images"])


def test_tile_coco_dataset_empty_share_takes_hard_negatives_first(tmp_path):
    # native 640/0.2 grid of 1920x1080: x 0, 512, 1024, 1280; y 0, 440 -> 8 tiles. The object (960-990, 540-570)
    # is in tiles (512, 0) and (512, 440); a distractor at (100, 100)-(140, 120) only in tile (0, 0).
    ann = _m210_frame(tmp_path, distractors=[(100, 100, 40, 20)])
    out = tile_coco_dataset(ann, None, tmp_path / "t", crop_size=640, overlap=0.2, empty_share=0.5)
    coco = load_coco(out)
    info = coco["info"]["tiling"]
    assert info["tiles"] == 8 and info["tiles_with_objects"] == 2 and info["hard_negative_tiles"] == 1
    # empty tiles up to half the set: 0.5 / (1 - 0.5) * 2 = 2, the hard negative among them
    assert info["empty_tiles_kept"] == 2 and info["hard_negative_tiles_kept"] == 1
    names = {im["file_name"] for im in coco["images"]}
    assert {"f_x0_y0.png", "f_x512_y0.png", "f_x512_y440.png"} <= names and len(names) == 4
    assert all("distractors" not in im for im in coco["images"])
    # 20 %: int(0.25 * 2) = 0 empty tiles
    info = load_coco(tile_coco_dataset(ann, None, tmp_path / "u", crop_size=640, empty_share=0.2))["info"]["tiling"]
    assert info["empty_tiles_kept"] == 0
    with pytest.raises(ValueError, match="empty_share"):
        tile_coco_dataset(ann, None, tmp_path / "bad", crop_size=640, empty_share=1.0)
