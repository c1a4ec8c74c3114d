"""benchmarks.fps_vs_map end to end on a tiny synthetic set with an untrained tiny detector."""
import json

import pytest
import torch

from benchmarks import fps_vs_map
from maritime_sod.models import build_detector, save_checkpoint
from tests.models.stubs import BrightBoxModel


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
    # Fixed slicing costs the grid of the native frame: 640 px tiles at 20 % overlap step 512 px, so a side of L
    # > 640 px needs 1 + ceil((L - 640) / 512) tiles. By hand for the "quick" recipe's two cameras: 1920 x 1080
    # (M210 1080p) 1 + ceil(2.5) = 4 columns x 1 + ceil(0.86) = 2 rows = 8 tiles; 1230 x 930 (multispectral;
    # SeaDronesSee frames are 1231 x 933) 1 + ceil(1.15) = 3 columns x 1 + ceil(0.57) = 2 rows = 6 tiles; the
    # SAHI row adds its one full-frame pass to each (both frames are larger than a tile).
    by_hand = {(1080, 1920): 8 + 1, (930, 1230): 6 + 1, (933, 1231): 6 + 1}
    sizes = [(im["height"], im["width"]) for im in json.loads(ann.read_text())["images"]]
    assert set(sizes) <= set(by_hand), sizes
    expected = sum(by_hand[s] for s in sizes) / len(sizes)
    assert by["sliced"]["tiles_per_image"] == pytest.approx(expected)
    assert by["full_res"]["tiles_per_image"] == 1 and by["resized_640"]["tiles_per_image"] == 1
    assert by["dss_v2"]["tiles_per_image"] <= by["sliced"]["tiles_per_image"]
    table = capsys.readouterr().out
    assert "| setup |" in table and "dss_v2" in table
    # rescue metric, bootstrap against sliced and the thesis's reference rows
    assert all("swimmer_recall_at_1fppi" in r and "swimmer_rescue" in r for r in result["rows"])
    assert "vs_sliced" not in by["sliced"] and set(by["dss_v2"]["vs_sliced"]) == {"AP50", "AP50_small"}
    assert result["bootstrap"]["num_samples"] == 200 and result["bootstrap"]["seconds"] >= 0
    assert [r["setup"] for r in result["reference_rows"]] == ["full_res", "resized_640", "sliced", "dss_v1", "dss_v2"]
    assert "swimmer R@1FA" in table and "dAP50 vs sliced [95 % CI]" in table
    assert "sliced (thesis Table 4.1, reference)" in table


def test_extra_rows_are_dss_v2_without_its_second_stages(tiny_setup):
    from maritime_sod.data.image import load_image
    from maritime_sod.models import AltitudeAwareDetector, SlicedDetector, load_detector
    from maritime_sod.models.pipeline import tiling_options
    from maritime_sod.models.rescore import load_rescorer

    ann, images, ckpt, _ = tiny_setup
    detector = load_detector(ckpt)
    meta = json.loads(ann.read_text())["images"][0]
    image = load_image(images / meta["file_name"], dtype=torch.uint8)
    rows = ["dss_v2", "dss_v2_no_rescorer", "dss_v2_bare"]
    assert not set(rows[1:]) & set(fps_vs_map.ALL_ROWS)  # opt-in: the default run leaves them out
    rescorer = load_rescorer()
    setups = fps_vs_map.build_setups(detector, rows, torch.device("cpu"), rescorer=rescorer)
    sliced = SlicedDetector(detector, tile_size=640, overlap=0.2, **tiling_options(None, None),
                            **fps_vs_map.DEFAULT_MERGE)
    by_hand = [AltitudeAwareDetector(sliced, rescorer=rescorer), AltitudeAwareDetector(sliced),
               AltitudeAwareDetector(sliced, verifier=None)]
    for setup, pipeline in zip(setups, by_hand):
        got, want = setup.run(image, meta), pipeline([image], metas=[meta])[0]
        assert setup.name in rows and all(torch.equal(got[k], want[k]) for k in ("boxes", "scores", "labels"))
    assert [s.rescored for s in setups] == [True, False, False]


def test_bad_rows_and_limit(tiny_setup):
    ann, images, ckpt, root = tiny_setup
    with pytest.raises(ValueError, match="--rows"):
        fps_vs_map.main(["--coco", str(ann), "--images", str(images), "--weights", str(ckpt), "--rows", "nope",
                         "--out-dir", str(root / "r2")])
    with pytest.raises(ValueError, match="--limit"):
        fps_vs_map.main(["--coco", str(ann), "--images", str(images), "--weights", str(ckpt), "--limit", "0",
                         "--out-dir", str(root / "r3")])


def test_bootstrap_flag_is_checked(tiny_setup):
    ann, images, ckpt, root = tiny_setup
    with pytest.raises(SystemExit):
        fps_vs_map.main(["--coco", str(ann), "--images", str(images), "--weights", str(ckpt), "--bootstrap", "-1",
                         "--out-dir", str(root / "r4")])


def _tiny_rows():
    """Two images, one swimmer each; `sliced` finds both, `dss_v2` only the first, `full_res` both as sliced."""
    gt = {"images": [{"id": i, "file_name": f"{i}.jpg", "width": 100, "height": 100} for i in (1, 2)],
          "annotations": [{"id": i, "image_id": i, "category_id": 1, "bbox": [10, 10, 20, 20]} for i in (1, 2)]}
    hit = [{"image_id": i, "category_id": 1, "bbox": [10, 10, 20, 20], "score": 0.9} for i in (1, 2)]
    results = {"sliced": hit, "dss_v2": hit[:1], "full_res": [dict(d) for d in hit]}
    rows = [{"setup": name} for name in results]
    return gt, results, rows


def test_bootstrap_against_sliced_on_a_tiny_case():
    gt, results, rows = _tiny_rows()
    info = fps_vs_map.bootstrap_vs_baseline(gt, results, rows, num_samples=50)
    assert info["num_samples"] == 50 and info["baseline"] == "sliced"
    by = {r["setup"]: r for r in rows}
    assert "vs_sliced" not in by["sliced"]
    # identical predictions: exactly zero, every resample
    assert by["full_res"]["vs_sliced"]["AP50"] == {"delta": 0.0, "mean": 0.0, "low": 0.0, "high": 0.0}
    # dss_v2 misses one of two swimmers: AP 51/101 against 1 on the full set; never better on a resample
    d = by["dss_v2"]["vs_sliced"]["AP50"]
    assert d["delta"] == pytest.approx(51 / 101 - 1) and d["high"] <= 0 and d["low"] < 0
    assert by["dss_v2"]["vs_sliced"]["AP50_small"]["delta"] == pytest.approx(51 / 101 - 1)  # 20x20: small
    assert fps_vs_map.bootstrap_vs_baseline(gt, results, [{"setup": "x"}], num_samples=0)["skipped"] == "--bootstrap 0"
    assert "skipped" in fps_vs_map.bootstrap_vs_baseline(gt, {"x": []}, [{"setup": "x"}], num_samples=5)


def test_table_has_the_rescue_and_ci_columns_and_reference_rows():
    gt, results, rows = _tiny_rows()
    fps_vs_map.bootstrap_vs_baseline(gt, results, rows, num_samples=20)
    for r in rows:
        r.update(AP=0.1, AP50=0.2, AP50_small=0.3, AP50_medium=0.4, AP50_large=0.5, fps=1.0, ms_per_image=1000.0,
                 tiles_per_image=1.0, peak_memory_mb=1.0, AP50_by_altitude={}, swimmer_recall_at_1fppi=0.75)
    fps_vs_map.rescue_intervals(gt, results, rows, num_samples=20)
    # full_res finds both swimmers: every resample 1.0; dss_v2 finds the swimmer of image 1 only, so a resample
    # recalls 0 (image 2 twice), 0.5 (both) or 1 (image 1 twice)
    by = {r["setup"]: r for r in rows}
    assert by["full_res"]["swimmer_rescue"]["interval_95"] == [1.0, 1.0]
    low, high = by["dss_v2"]["swimmer_rescue"]["interval_95"]
    assert low in (0.0, 0.5) and high in (0.5, 1.0) and low < high
    result = {"rows": rows, "reference_rows": fps_vs_map.reference_rows(),
              "bootstrap": {"num_samples": 20, "seed": 0, "baseline": "sliced"}}
    table = fps_vs_map.markdown_table(result)
    header = table.splitlines()[0]
    assert header.endswith("| swimmer R@1FA [95 % CI] | dAP50 vs sliced [95 % CI] | dAP50_small vs sliced [95 % CI] |")
    line = next(x for x in table.splitlines() if x.startswith("| full_res |"))
    assert line.endswith("| 0.750 [1.000, 1.000] | +0.000 [+0.000, +0.000] | +0.000 [+0.000, +0.000] |")
    # thesis Table 4.1: fixed slicing ("SAHI") AP50 0.62, small 0.42 at 0.60 fps; DSS v2 small 0.47 at 1.87 fps
    ref = next(x for x in table.splitlines() if x.startswith("| sliced (thesis Table 4.1, reference) |"))
    assert "| 0.34 | 0.62 | 0.42 | 0.75 | 0.91 | 0.60 |" in ref
    assert "| 0.27 | 0.52 | 0.47 | 0.73 | 0.97 | 1.87 |" in table
    assert "paired bootstrap over images (20 resamples" in table
    # older JSON without the new keys still renders
    old = {"rows": [{k: v for k, v in rows[0].items() if k not in ("vs_sliced", "swimmer_recall_at_1fppi")}]}
    assert fps_vs_map.markdown_table(old).splitlines()[2].endswith("|  |  |  |")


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
    # error analysis (Figure 4.1), false positives by cause, rescue metric; the PNG beside the JSON
    ea = r["error_analysis"]
    assert list(ea["ap"]["all"]) == ["C75", "C50", "Loc", "Sim", "Oth", "BG", "FN"] and "Sim" in ea["note"]
    assert ea["ap"]["all"]["C50"] == pytest.approx(r["cap"]["100"]["AP50"], abs=1e-4)
    causes = r["false_positive_causes"]["score>=0.3"]
    assert sum(causes["causes"].values()) == causes["num_false_positives"]
    assert "recall" in r["rescue"] and r["seconds"] > 0
    assert out.with_suffix(".png").stat().st_size > 0
    with pytest.raises(SystemExit):
        detector_diagnostics.main(["--limit", "0"])


def test_detector_diagnostics_counts_false_positives_at_a_calibrated_threshold(tiny_setup, tmp_path):
    """A checkpoint calibrated by `calibrate-detector` stores `meta["operating_threshold"]` as a dict; the
    diagnostics read its threshold and add a second group of false-positive causes at it."""
    from benchmarks import detector_diagnostics

    ann, images, _, _ = tiny_setup
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "calibrated.pt", build_detector("fcos_tiny").eval(),
                           meta={"operating_threshold": {"threshold": 0.05, "precision": 0.5, "recall": 0.5}})
    out = tmp_path / "diag.json"
    assert detector_diagnostics.main(["--coco", str(ann), "--images", str(images), "--weights", str(ckpt),
                                      "--limit", "1", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["operating_threshold"] == 0.05
    assert set(r["false_positive_causes"]) == {"score>=0.3", "operating_threshold=0.050"}
    at_op = r["false_positive_causes"]["operating_threshold=0.050"]
    assert at_op["score_threshold"] == 0.05 and sum(at_op["causes"].values()) == at_op["num_false_positives"]
    # every box of the 0.3 group is also in the 0.05 group
    assert at_op["num_detections"] >= r["false_positive_causes"]["score>=0.3"]["num_detections"]


def test_own_annotations_never_overwrite_the_shipped_results(tiny_setup, tmp_path, monkeypatch):
    """`--coco` without `--out-dir` / `--out` writes under ./runs/<script>_<annotation stem>, not into
    benchmarks/results (whose files stay byte for byte as they were)."""
    from benchmarks import detector_diagnostics

    ann, images, ckpt, _ = tiny_setup
    shipped = [fps_vs_map.RESULTS / "fps_vs_map.json", detector_diagnostics.RESULTS]
    before = [p.read_bytes() if p.exists() else None for p in shipped]
    monkeypatch.chdir(tmp_path)
    assert fps_vs_map.main(["--coco", str(ann), "--images", str(images), "--weights", str(ckpt), "--rows", "dss_v2",
                            "--bootstrap", "0"]) == 0
    assert detector_diagnostics.main(["--coco", str(ann), "--images", str(images), "--weights", str(ckpt),
                                      "--limit", "1"]) == 0
    own = json.loads((tmp_path / "runs" / f"fps_vs_map_{ann.stem}" / "fps_vs_map.json").read_text())
    assert [r["setup"] for r in own["rows"]] == ["dss_v2"]
    diag = tmp_path / "runs" / f"detector_diagnostics_{ann.stem}" / "detector_diagnostics.json"
    assert json.loads(diag.read_text())["images"] == 1
    assert [p.read_bytes() if p.exists() else None for p in shipped] == before
    # no temporary file is left beside what was written
    assert not [p for p in (tmp_path / "runs").rglob("*") if ".tmp" in p.name]


@pytest.mark.parametrize("stretch, shapes", [
    # A 1920 x 1080 frame without altitude stays native. By hand, 640 px tiles at 20 % overlap (128 px):
    # fixed grid 4 columns (1 + ceil(1280 / 512)) x 2 rows (1 + ceil(440 / 512));
    (0.0, [(640, 640)] * 8),
    # stretch 0.25 (tiles up to 800 px): 3 columns overlapping twice by 128 px, ceil((1920 + 2 * 128) / 3) = 726
    # px wide (3 * 726 - 2 * 128 = 1922 >= 1920); 2 rows kept (one row would need 1080 px > 800): 640 x 726;
    (0.25, [(640, 726)] * 6),
    # stretch 2 (up to 1920 px): the same 3 columns and one row of the whole 1080 px height.
    (2.0, [(1080, 726)] * 3),
])
def test_max_stretch_cuts_the_dss_rows_tiles(stretch, shapes):
    rec = BrightBoxModel()  # finds nothing on a black frame, records its inputs
    (dss,) = fps_vs_map.build_setups(rec, ["dss_v2"], torch.device("cpu"), max_stretch=stretch)
    dss.run(torch.zeros(3, 1080, 1920), {})
    assert [shape[-2:] for call in rec.calls for shape in call] == shapes
    assert dss.tiles(1080, 1920, {}) == len(shapes)


def test_max_tile_side_cuts_the_dss_rows_into_the_fewest_covering_tiles():
    # the same native 1920 x 1080 frame: with tiles of at most 1920 px it is one input; at most 1000 px: columns
    # ceil((1920 - 128) / (1000 - 128)) = 3 of ceil((1920 + 2 * 128) / 3) = 726, rows 2 of ceil((1080 + 128) / 2)
    # = 604 -> never below the tile: 640
    for side, shapes in ((1920, [(1080, 1920)]), (1000, [(640, 726)] * 6)):
        rec = BrightBoxModel()
        (dss,) = fps_vs_map.build_setups(rec, ["dss_v2"], torch.device("cpu"), max_tile_side=side)
        dss.run(torch.zeros(3, 1080, 1920), {})
        assert [shape[-2:] for call in rec.calls for shape in call] == shapes
        assert dss.tiles(1080, 1920, {}) == len(shapes)


def test_max_tile_side_flag_is_checked_and_recorded(tiny_setup, capsys):
    ann, images, ckpt, root = tiny_setup
    base = ["--coco", str(ann), "--images", str(images), "--weights", str(ckpt), "--rows", "dss_v2", "--bootstrap", "0"]
    for extra, message in ((["--max-tile-side", "600"],
                            "--max-tile-side: expected a side >= the tile size 640, got 600"),
                           (["--max-tile-side", "1920", "--max-stretch", "0.25"],
                            "--max-tile-side: cannot be combined with --max-stretch 0.25")):
        with pytest.raises(SystemExit):
            fps_vs_map.main([*base, *extra, "--out-dir", str(root / "r7")])
        assert message in capsys.readouterr().err
    out = root / "r8"
    assert fps_vs_map.main([*base, "--max-tile-side", "1920", "--out-dir", str(out)]) == 0
    result = json.loads((out / "fps_vs_map.json").read_text())
    assert (result["max_tile_side"], result["max_stretch"]) == (1920, 0.0)


def test_max_stretch_flag_is_checked_and_recorded(tiny_setup, capsys):
    ann, images, ckpt, root = tiny_setup
    with pytest.raises(SystemExit):
        fps_vs_map.main(["--coco", str(ann), "--images", str(images), "--weights", str(ckpt), "--max-stretch", "-1",
                         "--out-dir", str(root / "r5")])
    assert "--max-stretch: expected a share >= 0 (e.g. 0.25), got -1.0" in capsys.readouterr().err
    out = root / "r6"
    assert fps_vs_map.main(["--coco", str(ann), "--images", str(images), "--weights", str(ckpt), "--rows", "dss_v2",
                            "--max-stretch", "0", "--bootstrap", "0", "--out-dir", str(out)]) == 0
    assert json.loads((out / "fps_vs_map.json").read_text())["max_stretch"] == 0.0


@pytest.mark.parametrize("verify", [True, False])
def test_the_dss_and_two_stage_rows_verify_unless_told_and_the_baselines_never(verify):
    # one bright 10 x 8 box on a 1920 x 1080 frame without altitude (native): the zoom verification adds one
    # 128 px window of the frame around it to the dss_v2 row's model calls; the resize and SAHI rows add none
    frame = torch.zeros(3, 1080, 1920)
    frame[0, 500:508, 900:910] = 1.0
    for row, verifies in (("dss_v2", verify), ("resized_640", False), ("sliced", False)):
        rec = BrightBoxModel()
        (setup,) = fps_vs_map.build_setups(rec, [row], torch.device("cpu"), verify=verify)
        out = setup.run(frame, {})
        assert out["boxes"].shape[0] >= 1
        assert ((128, 128) in [shape[-2:] for call in rec.calls for shape in call]) is verifies, row


def test_a_zoom_verifier_given_to_the_rows_is_the_one_they_run():
    from maritime_sod.models.verify import ZoomVerifier

    frame = torch.zeros(3, 1080, 1920)
    frame[0, 500:508, 900:910] = 1.0
    rec = BrightBoxModel()
    (setup,) = fps_vs_map.build_setups(rec, ["dss_v2"], torch.device("cpu"), verify=ZoomVerifier(window=96))
    setup.run(frame, {})
    shapes = [shape[-2:] for call in rec.calls for shape in call]
    assert (96, 96) in shapes and (128, 128) not in shapes


def test_no_verify_zoom_magnify_and_take_box_flags_are_recorded_and_checked(tiny_setup, capsys):
    ann, images, ckpt, root = tiny_setup
    base = ["--coco", str(ann), "--images", str(images), "--weights", str(ckpt), "--rows", "dss_v2",
            "--bootstrap", "0"]
    for extra, verified, magnify, take in (([], True, 1.0, "higher"), (["--no-verify"], False, 1.0, None),
                                           (["--zoom-magnify", "1.5"], True, 1.5, "higher"),
                                           (["--zoom-take-box", "native"], True, 1.0, "native")):
        out = root / f"verify_{verified}_{magnify}_{take}"
        assert fps_vs_map.main([*base, "--out-dir", str(out), *extra]) == 0
        result = json.loads((out / "fps_vs_map.json").read_text())
        assert result["zoom_verification"] is verified and result["zoom_magnify"] == magnify
        assert result["zoom_take_box"] == take
    for extra, message in ((["--zoom-magnify", "0.5"], "--zoom-magnify: expected a finite number >= 1, got 0.5"),
                           (["--zoom-magnify", "2", "--no-verify"],
                            "--zoom-magnify: applies to the zoom verification, which --no-verify turns off"),
                           (["--zoom-take-box", "finer", "--no-verify"],
                            "--zoom-take-box: applies to the zoom verification, which --no-verify turns off"),
                           (["--zoom-take-box", "always"], "--zoom-take-box: invalid choice: 'always'")):
        with pytest.raises(SystemExit):
            fps_vs_map.main([*base, "--out-dir", str(root / "bad"), *extra])
        assert message in capsys.readouterr().err
    assert not (root / "bad").exists()


def test_verifier_from_args_builds_the_verifier_the_flags_name():
    import argparse

    from maritime_sod.models.verify import ZoomVerifier

    ns = argparse.Namespace
    assert fps_vs_map.verifier_from_args(ns(no_verify=False, zoom_magnify=1.0, zoom_take_box="higher")) is True
    assert fps_vs_map.verifier_from_args(ns(no_verify=True, zoom_magnify=1.0, zoom_take_box="higher")) is False
    assert fps_vs_map.verifier_from_args(ns(no_verify=False, zoom_magnify=1.0, zoom_take_box="finer")) \
        == ZoomVerifier(take_box="finer")
    assert fps_vs_map.verifier_from_args(ns(no_verify=False, zoom_magnify=2.0, zoom_take_box="higher")) \
        == ZoomVerifier(magnify=2.0)


def test_a_rescorer_given_to_the_rows_rescores_the_dss_row_only():
    from maritime_sod.models.rescore import CandidateClassifier, CandidateRescorer

    class Recording(CandidateRescorer):
        def forward(self, images, results):
            self.calls = getattr(self, "calls", 0) + 1
            return super().forward(images, results)

    frame = torch.zeros(3, 1080, 1920)
    frame[0, 500:508, 900:910] = 1.0
    for row, rescored in (("dss_v2", True), ("resized_640", False), ("sliced", False)):
        rescorer = Recording(CandidateClassifier(), weight=0.5)
        (setup,) = fps_vs_map.build_setups(BrightBoxModel(), [row], torch.device("cpu"), rescorer=rescorer)
        plain = fps_vs_map.build_setups(BrightBoxModel(), [row], torch.device("cpu"))[0].run(frame, {})
        out = setup.run(frame, {})
        assert getattr(rescorer, "calls", 0) == (1 if rescored else 0), row
        assert setup.rescored is rescored, row
        # the stub detector's box keeps its place; its score is the fused one only in the rescored row
        assert torch.equal(out["boxes"], plain["boxes"])
        assert torch.equal(out["scores"], plain["scores"]) is not rescored, row
