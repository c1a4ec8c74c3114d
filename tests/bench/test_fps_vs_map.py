"""benchmarks.fps_vs_map end to end on a tiny synthetic set with an untrained tiny detector."""
import json

import pytest
import torch

from benchmarks import fps_vs_map
from maritime_sod.models import build_detector, save_checkpoint


@pytest.fixture(scope="module")
def tiny_setup(tmp_path_factory):
    from maritime_sod.data.synthetic import generate_dataset

    root = tmp_path_factory.mktemp("fps")
    ann = generate_dataset(root / "quick", recipe="quick", seed=3, num_images=2)
    torch.manual_seed(0)
    ckpt = save_checkpoint(root / "tiny.pt", build_detector("fcos_tiny").eval())
    return ann, root / "quick" / "images", ckpt, root


def test_rows_json_and_table(tiny_setup, capsys):
    ann, images, ckpt, root = tiny_setup
    out = root / "results"
    rows = ["full_res", "resized_640", "sliced", "dss_v2"]
    assert fps_vs_map.main(["--coco", str(ann), "--images", str(images), "--weights", str(ckpt),
                            "--rows", *rows, "--out-dir", str(out)]) == 0
    result = json.loads((out / "fps_vs_map.json").read_text())
    assert [r["setup"] for r in result["rows"]] == rows
    assert result["images"] == 2 and "command" in result and "machine" in result
    by = {r["setup"]: r for r in result["rows"]}
    for r in result["rows"]:
        for key in ("AP", "AP50", "AP50_small", "AP50_medium", "AP50_large", "fps", "tiles_per_image",
                    "peak_memory_mb", "AP50_by_altitude"):
            assert key in r, key
        assert r["fps"] > 0
    # Fixed slicing costs the grid of the native frame, computed here from the annotation's image sizes.
    from maritime_sod.tiling import count_tiles

    sizes = [(im["height"], im["width"]) for im in json.loads(ann.read_text())["images"]]
    expected = sum(count_tiles(h, w, 640, 0.2) for h, w in sizes) / len(sizes)
    assert by["sliced"]["tiles_per_image"] == pytest.approx(expected)
    assert by["full_res"]["tiles_per_image"] == 1 and by["resized_640"]["tiles_per_image"] == 1
    assert by["dss_v2"]["tiles_per_image"] <= by["sliced"]["tiles_per_image"]
    table = capsys.readouterr().out
    assert "| setup |" in table and "dss_v2" in table


def test_bad_rows_and_limit(tiny_setup):
    ann, images, ckpt, root = tiny_setup
    with pytest.raises(ValueError, match="--rows"):
        fps_vs_map.main(["--coco", str(ann), "--images", str(images), "--weights", str(ckpt), "--rows", "nope",
                         "--out-dir", str(root / "r2")])
    with pytest.raises(ValueError, match="--limit"):
        fps_vs_map.main(["--coco", str(ann), "--images", str(images), "--weights", str(ckpt), "--limit", "0",
                         "--out-dir", str(root / "r3")])


def test_altitude_bins_sort_by_lower_edge_with_unknown_last():
    names = ["unknown", ">150", "100-150", "0-50", "50-100"]
    assert sorted(names, key=fps_vs_map._bin_key) == ["0-50", "50-100", "100-150", ">150", "unknown"]


def test_cached_test_set_is_keyed_on_the_renderer_version(tmp_path, monkeypatch):
    from maritime_sod.data import synthetic

    calls = []
    monkeypatch.setattr(fps_vs_map, "CACHE", tmp_path)
    monkeypatch.setattr(synthetic, "generate_dataset", lambda out, **kw: calls.append(out) or (out / "annotations.json"))
    ann, images = fps_vs_map.ensure_test_set()
    assert ann.parent.name.endswith(f"_r{synthetic.RENDERER_VERSION}") and images == ann.parent / "images"
    assert calls == [ann.parent]


def test_detector_diagnostics_runs_and_replays_the_same_predictions(tiny_setup, tmp_path):
    from benchmarks import detector_diagnostics

    ann, images, ckpt, _ = tiny_setup
    out = tmp_path / "diag.json"
    assert detector_diagnostics.main(["--coco", str(ann), "--images", str(images), "--weights", str(ckpt),
                                      "--limit", "1", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["images"] == 1 and set(r["cap"]) == {"300", "100"} and len(r["merge"]) == 3
    # the NMS merge at score 0.05 replays exactly what the cap-100 row scored
    assert r["merge"]["nms_iou_score0.05"]["AP50"] == r["cap"]["100"]["AP50"]
    assert set(r["ignore_larger_than"]) == {"128", "640"} and "AP50" in r["class_agnostic"]
    with pytest.raises(SystemExit):
        detector_diagnostics.main(["--limit", "0"])
