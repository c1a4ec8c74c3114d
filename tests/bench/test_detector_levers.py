"""benchmarks.detector_levers: its options are checked before any set is generated or weights are loaded."""
import json

import pytest

from benchmarks import detector_levers


@pytest.mark.parametrize("value, shown", [("0.5", "0.5"), ("nan", "nan"), ("inf", "inf")])
def test_zoom_magnify_is_checked_before_any_work(value, shown, tmp_path, capsys, monkeypatch):
    def no_work(*args, **kwargs):
        raise AssertionError("work started before the options were checked")

    monkeypatch.setattr(detector_levers, "ensure_set", no_work)
    with pytest.raises(SystemExit):
        detector_levers.main(["--zoom-magnify", value, "--out", str(tmp_path / "x.json")])
    assert f"--zoom-magnify: expected a finite number >= 1, got {shown}" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_zoom_magnify_reaches_the_verification_row_and_the_json(tmp_path, monkeypatch, capsys):
    seen = []
    monkeypatch.setattr(detector_levers, "ensure_set", lambda seed: tmp_path / f"{seed}.json")
    monkeypatch.setattr(detector_levers, "run_levers",
                        lambda w, ann, limit, verifier, rescorer: seen.append((ann.name, verifier.magnify,
                                                                               verifier.take_box, rescorer))
                        or {"rows": {}})
    monkeypatch.setattr(detector_levers, "markdown", lambda result: "")
    out = tmp_path / "levers.json"
    assert detector_levers.main(["--seeds", "7", "--zoom-magnify", "1.25", "--out", str(out)]) == 0
    assert seen == [("7.json", 1.25, "higher", "auto")]
    assert json.loads(out.read_text())["zoom_magnify"] == 1.25
    ckpt = tmp_path / "r.pt"
    ckpt.write_bytes(b"x")  # named, checked to exist; read by run_levers (replaced here)
    assert detector_levers.main(["--seeds", "7", "--rescorer", str(ckpt), "--out", str(out)]) == 0
    assert seen[-1][-1] == str(ckpt) and json.loads(out.read_text())["rescorer"] == str(ckpt)


def test_a_missing_rescorer_is_an_error_before_any_work(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(detector_levers, "ensure_set", lambda seed: pytest.fail("work started"))
    with pytest.raises(SystemExit):
        detector_levers.main(["--rescorer", str(tmp_path / "none.pt"), "--out", str(tmp_path / "x.json")])
    assert f"--rescorer: no such file {str(tmp_path / 'none.pt')!r}" in capsys.readouterr().err


def test_levers_of_other_weights_have_no_rescorer_row_and_each_frame_once(tmp_path):
    # an untrained checkpoint is not the shipped detector: no rescorer row, and the verified row is the last
    # stage; the verification keeps every box, so it holds exactly the boxes of the row before it (a frame's
    # boxes counted twice would double them)
    import torch

    from maritime_sod.data.synthetic import generate_dataset
    from maritime_sod.models import build_detector, save_checkpoint

    ann = generate_dataset(tmp_path / "quick", recipe="quick", seed=3, num_images=2)
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "tiny.pt", build_detector("fcos_tiny").eval())
    rows = detector_levers.run_levers(ckpt, ann)["rows"]
    assert detector_levers.RESCORE_ROW not in rows
    assert list(rows)[-2:] == [detector_levers.VERIFY_ROW, "detect defaults"]
    assert rows[detector_levers.VERIFY_ROW]["boxes"] == rows[detector_levers.IOU_ROW]["boxes"] > 0
    # a rescorer named: its row comes back, after the verified row
    named = detector_levers.run_levers(ckpt, ann, limit=1, rescorer="default")["rows"]
    assert list(named)[-3:] == [detector_levers.VERIFY_ROW, detector_levers.RESCORE_ROW, "detect defaults"]
