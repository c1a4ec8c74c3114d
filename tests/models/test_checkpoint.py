"""maritime_sod.models.checkpoint: round trip, shipped weights, clear errors naming the file."""
import pytest
import torch

from maritime_sod.classes import CLASS_NAMES
from maritime_sod.models import (build_detector, default_weights_path, load_checkpoint, load_detector,
                                 save_checkpoint)

_SMALL = dict(widths=(8, 16, 16, 16), depths=(0, 0, 0, 0), strides=(4, 8, 16), fpn_channels=16)


def test_round_trip_rebuilds_the_model_from_the_file_alone(tmp_path):
    torch.manual_seed(0)
    model = build_detector("fcos_tiny", score_thresh=0.01, **_SMALL).eval()
    with torch.no_grad():  # make the weights non-default
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    path = save_checkpoint(tmp_path / "sub" / "m.pt", model, meta={"epochs": 3})
    loaded, ckpt = load_checkpoint(path)
    assert not loaded.training
    assert ckpt["meta"] == {"epochs": 3}
    assert ckpt["class_names"] == CLASS_NAMES
    assert ckpt["model"]["preset"] == "fcos_tiny" and ckpt["model"]["overrides"]["fpn_channels"] == 16
    assert loaded.score_thresh == 0.01
    x = [torch.rand(3, 64, 64)]
    with torch.inference_mode():
        a, b = model(x)[0], loaded(x)[0]
    torch.testing.assert_close(a["boxes"], b["boxes"])
    torch.testing.assert_close(a["scores"], b["scores"])
    assert load_detector(path, score_thresh=0.5).score_thresh == 0.5


def test_the_centerness_weight_travels_with_the_checkpoint_and_can_be_overridden(tmp_path):
    model = build_detector("fcos_tiny", centerness_weight=0.0, **_SMALL).eval()
    path = save_checkpoint(tmp_path / "m.pt", model)
    loaded, ckpt = load_checkpoint(path)
    assert ckpt["model"]["overrides"]["centerness_weight"] == 0.0 and loaded.centerness_weight == 0.0
    assert load_detector(path, centerness_weight=0.25).centerness_weight == 0.25
    with pytest.raises(ValueError, match=r"centerness_weight: expected a number in \[0, 1\], got -1"):
        load_detector(path, centerness_weight=-1)
    assert load_detector().centerness_weight == 0.5  # the shipped checkpoint has no override: torchvision's score


def test_corrupt_file_error_names_the_file(tmp_path):
    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"this is not a checkpoint")
    with pytest.raises(ValueError, match=r"checkpoint '.*broken\.pt': cannot be read"):
        load_checkpoint(bad)
    other = tmp_path / "other.pt"
    torch.save({"weights": 1}, other)
    with pytest.raises(ValueError, match=r"checkpoint '.*other\.pt': expected a 'maritime_sod.detector' checkpoint"):
        load_detector(other)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_detector(tmp_path / "missing.pt")


def test_class_count_mismatch_error_names_the_file(tmp_path):
    path = save_checkpoint(tmp_path / "three.pt", build_detector("fcos_tiny", num_classes=3, **_SMALL))
    with pytest.raises(ValueError, match=r"checkpoint '.*three\.pt': expected a detector for 6 classes, got one "
                                         r"for 3 classes"):
        load_detector(path)
    model, _ = load_checkpoint(path, num_classes=None)
    assert model.head.classification_head.num_classes == 3


def test_weights_that_do_not_match_the_config(tmp_path):
    path = save_checkpoint(tmp_path / "m.pt", build_detector("fcos_tiny", **_SMALL))
    ckpt = torch.load(path, weights_only=False)
    ckpt["model"]["overrides"]["fpn_channels"] = 24
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match=r"checkpoint '.*m\.pt': weights do not match its model config"):
        load_checkpoint(path)


def test_save_refuses_a_foreign_model(tmp_path):
    with pytest.raises(ValueError, match="model: expected a model from maritime_sod.models.build_detector"):
        save_checkpoint(tmp_path / "x.pt", torch.nn.Linear(2, 2))


def test_shipped_weights_load_by_default():
    path = default_weights_path()
    assert path.name == "detector.pt" and path.parent.name == "weights"
    assert path.stat().st_size <= 20 * 1024 * 1024
    model = load_detector()
    assert not model.training
    with torch.inference_mode():
        out = model([torch.rand(3, 64, 64)])
    assert set(out[0]) == {"boxes", "scores", "labels"}


# ------------------------------------------------------------------------------------------ weight averaging
def _perturbed(seed):
    torch.manual_seed(seed)
    model = build_detector("fcos_tiny", **_SMALL)
    with torch.no_grad():
        for t in model.state_dict().values():
            if t.is_floating_point():
                t.add_(torch.randn_like(t))
            else:
                t.fill_(seed + 1)  # batch-norm step counters: distinguishable per model
    return model


def test_average_checkpoints_is_the_mean_of_every_float_entry(tmp_path):
    from maritime_sod.models import average_checkpoints

    a, b, c = _perturbed(1), _perturbed(2), _perturbed(3)
    paths = [save_checkpoint(tmp_path / f"{n}.pt", m, meta={"run": n, "operating_threshold": {"threshold": 0.5}})
             for n, m in (("a", a), ("b", b), ("c", c))]
    out = average_checkpoints(paths, tmp_path / "avg.pt")
    avg, ckpt = load_checkpoint(out)
    sa, sb, sc, got = a.state_dict(), b.state_dict(), c.state_dict(), avg.state_dict()
    floats = [k for k, v in sa.items() if v.is_floating_point()]
    ints = [k for k, v in sa.items() if not v.is_floating_point()]
    assert floats and ints  # weights and batch-norm counters both present
    for k in floats:
        torch.testing.assert_close(got[k], (sa[k] + sb[k] + sc[k]) / 3)
    for k in ints:
        assert torch.equal(got[k], sa[k]) and int(got[k]) == 2  # the first checkpoint's counter (seed 1 + 1)
    assert ckpt["meta"]["run"] == "a" and "operating_threshold" not in ckpt["meta"]
    assert ckpt["meta"]["weight_average_of"] == [str(p) for p in paths]
    assert "optimizer" not in ckpt and "scheduler" not in ckpt


def test_average_checkpoints_errors(tmp_path):
    from maritime_sod.models import average_checkpoints

    a = save_checkpoint(tmp_path / "a.pt", _perturbed(1))
    with pytest.raises(ValueError, match=r"^paths: expected two or more checkpoints to average, got 1$"):
        average_checkpoints([a], tmp_path / "o.pt")
    other = save_checkpoint(tmp_path / "b.pt", build_detector("fcos_tiny", **{**_SMALL, "fpn_channels": 24}))
    with pytest.raises(ValueError, match=r"checkpoint '.*b\.pt': expected the model of '.*a\.pt'"):
        average_checkpoints([a, other], tmp_path / "o.pt")
    assert not (tmp_path / "o.pt").exists()


def test_a_folded_model_loads_folded_and_is_not_saved(tmp_path):
    model = build_detector("fcos_tiny", **_SMALL).eval()
    path = save_checkpoint(tmp_path / "m.pt", model)
    folded = load_detector(path, fold_batchnorm=True)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in load_detector(path).modules())  # the default: unfolded
    with pytest.raises(ValueError, match=r"model: its BatchNorm layers were folded for inference \(fold_batchnorm\)"):
        save_checkpoint(tmp_path / "again.pt", folded)
    assert not (tmp_path / "again.pt").exists()
