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
                        lambda w, ann, limit, verifier: seen.append((ann.name, verifier.magnify,
                                                                     verifier.take_box)) or {"rows": {}})
    monkeypatch.setattr(detector_levers, "markdown", lambda result: "")
    out = tmp_path / "levers.json"
    assert detector_levers.main(["--seeds", "7", "--zoom-magnify", "1.25", "--out", str(out)]) == 0
    assert seen == [("7.json", 1.25, "higher")]
    assert json.loads(out.read_text())["zoom_magnify"] == 1.25
