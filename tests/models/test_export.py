"""maritime_sod.models.export and `maritime-sod export`: ONNX / TorchScript tile detectors against PyTorch.

The shipped weights are exported once per module; the test tiles are crops of one synthetic 4K scene (boats and
swimmers at 30 m). "Same detections" means: the same number, and a one-to-one match with the same label, box
coordinates within 1e-3 px and scores within 1e-3 (matching tolerates a different order of near-equal scores).
"""
import sys

import pytest
import torch

from maritime_sod.cli import main
from maritime_sod.data.image import to_float_image
from maritime_sod.data.synthetic import render_scene
from maritime_sod.models import SlicedDetector, build_detector, load_detector
from maritime_sod.models.export import (ExportableTileDetector, OnnxTileModel, TorchScriptTileModel, export_onnx,
                                        export_torchscript)
from maritime_sod.models.sliced import model_device

ATOL = 1e-3


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = load_detector()
        image, _ = render_scene("dji_mavic_4k", altitude_m=30.0, seed=1)
        frame = to_float_image(image)
        # tiles with boats and swimmers in them (annotations of this scene), and open sea
        tiles = [frame[:, 1000:1640, 1000:1640], frame[:, 800:1440, 2500:3140], frame[:, 0:640, 0:640]]
        folder = tmp_path_factory.mktemp("export")
        ts_path = export_torchscript(model, folder / "tile.ts")
        with torch.inference_mode():
            reference = model(tiles)
    finally:
        torch.set_num_threads(threads)
    return {"model": model, "frame": frame, "tiles": tiles, "ref": reference, "folder": folder, "ts": ts_path}


@pytest.fixture(scope="module")
def onnx_path(setup):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return export_onnx(setup["model"], setup["folder"] / "tile.onnx")
    finally:
        torch.set_num_threads(threads)


def assert_same_detections(got, want, atol=ATOL):
    """One-to-one match of two detection dicts (label equal, boxes and scores within atol)."""
    n = want["boxes"].shape[0]
    assert got["boxes"].shape == (n, 4) and got["scores"].shape == (n,) and got["labels"].shape == (n,)
    assert got["labels"].dtype == torch.int64
    free = torch.ones(n, dtype=torch.bool)
    for i in torch.argsort(want["scores"], descending=True).tolist():
        ok = (free & (got["labels"] == want["labels"][i])
              & ((got["scores"] - want["scores"][i]).abs() <= atol)
              & ((got["boxes"] - want["boxes"][i]).abs().amax(dim=1) <= atol))
        assert ok.any(), f"no match for detection {i}: {want['boxes'][i].tolist()} {float(want['scores'][i])}"
        free[torch.nonzero(ok)[0, 0]] = False


def _run(model, tiles):
    with torch.inference_mode():
        return model(tiles)


def test_test_tiles_have_confident_detections(setup):
    # the comparison is meaningful: the scene's objects are found, not only low-score noise
    assert all(r["boxes"].shape[0] > 0 for r in setup["ref"])
    assert (setup["ref"][0]["scores"] > 0.5).any() and (setup["ref"][1]["scores"] > 0.5).any()


def test_wrapper_equals_the_torchvision_model(setup):
    wrapper = ExportableTileDetector(setup["model"]).eval()
    tiles = setup["tiles"]
    with torch.inference_mode():
        boxes, scores, labels = wrapper(torch.stack(tiles), torch.full((3, 2), 640.0))
    assert boxes.shape == (3, 100, 4) and scores.shape == (3, 100) and labels.shape == (3, 100)
    for i, ref in enumerate(setup["ref"]):
        keep = labels[i] >= 0
        assert_same_detections({"boxes": boxes[i][keep], "scores": scores[i][keep], "labels": labels[i][keep]},
                               ref, atol=1e-5)
        assert bool((scores[i][:-1] >= scores[i][1:]).all())  # sorted


@pytest.mark.parametrize("weight", [0.0, 0.25, 0.5])
def test_wrapper_scores_with_the_models_centerness_weight(setup, weight):
    model = load_detector(centerness_weight=weight)
    wrapper = ExportableTileDetector(model).eval()
    tiles = setup["tiles"][:2]
    with torch.inference_mode():
        boxes, scores, labels = wrapper(torch.stack(tiles), torch.full((2, 2), 640.0))
        ref = model(tiles)
    for i in range(2):
        keep = labels[i] >= 0
        assert_same_detections({"boxes": boxes[i][keep], "scores": scores[i][keep], "labels": labels[i][keep]},
                               ref[i], atol=1e-5)


def test_onnx_scores_with_the_models_centerness_weight(setup, onnx_path):
    # onnx_path: the shipped model (w = 0.5) exported, which also skips without onnx / onnxruntime
    model = load_detector(centerness_weight=0.25)
    path = export_onnx(model, setup["folder"] / "tile_w025.onnx")
    assert OnnxTileModel(path).meta["centerness_weight"] == 0.25
    tiles = setup["tiles"][:2]
    with torch.inference_mode():
        ref = model(tiles)
    for got, want in zip(_run(OnnxTileModel(path), tiles), ref):
        assert_same_detections(got, want, atol=ATOL)


def test_unused_slots_are_padding():
    # an untrained model with a score threshold no score reaches: every slot is padding
    model = build_detector("fcos_tiny", score_thresh=0.999).eval()
    wrapper = ExportableTileDetector(model, tile_size=64).eval()
    with torch.inference_mode():
        boxes, scores, labels = wrapper(torch.full((2, 3, 64, 64), 0.5))
    assert boxes.shape == (2, 100, 4)
    assert bool((boxes == 0).all()) and bool((scores == 0).all()) and bool((labels == -1).all())


def test_export_traces_eval_mode_and_keeps_the_models_mode(tmp_path):
    model = build_detector("fcos_tiny", score_thresh=0.0).train()
    path = export_torchscript(model, tmp_path / "m.ts", tile_size=64)
    assert model.training and model.backbone.training  # restored
    tiles = [torch.rand(3, 64, 64, generator=torch.Generator().manual_seed(0))]
    got = _run(TorchScriptTileModel(path), tiles)[0]
    model.eval()
    assert_same_detections(got, _run(model, tiles)[0], atol=1e-5)  # eval-mode BatchNorm, score_thresh 0


def test_wrapper_checks_its_arguments():
    with pytest.raises(ValueError, match="model: expected a torchvision FCOS detector"):
        ExportableTileDetector(torch.nn.Conv2d(3, 3, 1))
    with pytest.raises(ValueError, match="tile_size: expected a multiple of 32"):
        ExportableTileDetector(build_detector("fcos_tiny"), tile_size=100)
    with pytest.raises(ValueError, match="tile_size: expected a positive int"):
        ExportableTileDetector(build_detector("fcos_tiny"), tile_size=0)


@pytest.mark.parametrize("n", [1, 3])
def test_torchscript_matches_pytorch_at_any_batch(setup, n):
    model = TorchScriptTileModel(setup["ts"])  # traced at batch 2
    out = _run(model, setup["tiles"][:n])
    assert len(out) == n
    for got, want in zip(out, setup["ref"]):
        assert_same_detections(got, want)


@pytest.mark.parametrize("n", [1, 3])
def test_onnx_matches_pytorch_at_any_batch(setup, onnx_path, n):
    model = OnnxTileModel(onnx_path)
    assert model.fixed_batch is None
    out = _run(model, setup["tiles"][:n])
    assert len(out) == n
    for got, want in zip(out, setup["ref"]):
        assert_same_detections(got, want)


def test_a_tile_smaller_than_640(setup, onnx_path):
    small = setup["tiles"][0][:, :450, :500]
    with torch.inference_mode():  # torchvision pads it to 640 x 640 in a batch with a full tile
        want = setup["model"]([setup["tiles"][1], small])[1]
    for model in (OnnxTileModel(onnx_path), TorchScriptTileModel(setup["ts"])):
        got = _run(model, [small])[0]
        assert_same_detections(got, want)
        assert float(got["boxes"][:, [0, 2]].max()) <= 500 and float(got["boxes"][:, [1, 3]].max()) <= 450


def test_inside_sliced_detector_same_merged_results(setup, onnx_path):
    frame = setup["frame"][:, 1000:1640, 900:1980]  # 640 x 1080: 2 full tiles, overlapping by 200 px
    kwargs = dict(tile_size=640, overlap=0.2, batch_size=4, merge="nms", match_metric="iou")
    want = SlicedDetector(setup["model"], **kwargs)([frame])[0]
    # both tiles (x in [0, 640) and [440, 1080)) contribute: boxes only one of them sees
    assert bool((want["boxes"][:, 0] >= 640).any()) and bool((want["boxes"][:, 2] <= 440).any())
    for model in (OnnxTileModel(onnx_path), TorchScriptTileModel(setup["ts"])):
        got = SlicedDetector(model, **kwargs)([frame])[0]
        assert_same_detections(got, want)


def test_onnx_model_has_no_parameters_and_runs_on_cpu(onnx_path):
    model = OnnxTileModel(onnx_path)
    assert list(model.parameters()) == [] and list(model.buffers()) == []
    assert model_device(model) == torch.device("cpu")
    assert _run(model, []) == []


def test_input_checks(setup, onnx_path):
    for model in (OnnxTileModel(onnx_path), TorchScriptTileModel(setup["ts"])):
        with pytest.raises(ValueError, match=r"images\[1\]: expected a tile of at most 640 x 640 pixels .* 641 x 10"):
            model([setup["tiles"][0], torch.zeros(3, 641, 10)])
        with pytest.raises(ValueError, match=r"images\[0\]: expected a Tensor\[3, h, w\], got \(1, 64, 64\)"):
            model([torch.zeros(1, 64, 64)])
        with pytest.raises(ValueError, match=r"images\[0\]: expected a float tensor in \[0, 1\], got torch.uint8"):
            model([torch.zeros(3, 64, 64, dtype=torch.uint8)])


def test_file_errors(tmp_path, onnx_path):
    with pytest.raises(FileNotFoundError, match="no such ONNX file"):
        OnnxTileModel(tmp_path / "missing.onnx")
    with pytest.raises(FileNotFoundError, match="no such TorchScript file"):
        TorchScriptTileModel(tmp_path / "missing.ts")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="onnxruntime could not load it"):
        OnnxTileModel(junk)
    with pytest.raises(ValueError, match="not a TorchScript file"):
        TorchScriptTileModel(junk)


def test_a_foreign_onnx_file_is_refused(tmp_path, onnx_path):
    import onnx

    proto = onnx.load(str(onnx_path))
    del proto.metadata_props[:]
    foreign = tmp_path / "foreign.onnx"
    onnx.save(proto, str(foreign))
    with pytest.raises(ValueError, match="expected a tile detector exported by maritime_sod"):
        OnnxTileModel(foreign)


def test_missing_onnxruntime_is_a_clear_import_error(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import fails as if not installed
    with pytest.raises(ImportError, match=r"pip install maritime_sod\[onnx\]"):
        OnnxTileModel(tmp_path / "x.onnx")


def test_cli_static_batch_onnx_chunks_and_pads(setup, onnx_path, tmp_path, capsys):
    out = tmp_path / "b2.onnx"
    assert main(["export", "--format", "onnx", "--batch", "2", "--out", str(out)]) == 0
    assert "batch 2" in capsys.readouterr().out
    model = OnnxTileModel(out)
    assert model.fixed_batch == 2
    got = _run(model, setup["tiles"])  # 3 tiles: a batch of 2, then 1 padded to 2
    for g, want in zip(got, setup["ref"]):
        assert_same_detections(g, want)


def test_cli_errors(tmp_path, capsys):
    assert main(["export", "--out", str(tmp_path / "x.bin")]) == 2
    assert "--format: expected onnx or torchscript" in capsys.readouterr().err
    assert main(["export", "--weights", str(tmp_path / "nope.pt"), "--out", str(tmp_path / "x.ts")]) == 2
    assert "--weights: no such file" in capsys.readouterr().err
    assert main(["export", "--tile-size", "100", "--out", str(tmp_path / "x.ts")]) == 2
    assert "--tile-size: expected a multiple of 32" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing written
