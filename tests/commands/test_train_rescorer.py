"""maritime-sod train-rescorer: mine the detector's candidates, train the classifier, calibrate, and use it."""
import json

import pytest
import torch

from maritime_sod.cli import main


@pytest.fixture(scope="module")
def quick_set(tmp_path_factory):
    from maritime_sod.data.synthetic import generate_dataset

    return generate_dataset(tmp_path_factory.mktemp("quick"), recipe="quick", seed=0, num_images=2)


def test_mine_train_calibrate_and_detect(tmp_path, quick_set, capsys):
    from maritime_sod.models.rescore import load_rescorer

    mined = tmp_path / "mined.pt"
    assert main(["train-rescorer", "--coco", str(quick_set), "--mined-out", str(mined), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "candidates" in printed and str(mined) in printed
    blob = torch.load(mined, weights_only=True)
    assert blob["format"] == "maritime_sod.mined_candidates" and blob["crops"].dtype == torch.uint8
    n = len(blob["labels"])
    assert n > 0 and blob["crops"].shape == (n, 3, 32, 32)
    # every ground-truth object is in the set twice as a jittered copy (score -1), mostly labelled as itself
    gt = json.loads(quick_set.read_text())["annotations"]
    jittered = blob["scores"] < 0
    assert int(jittered.sum()) == 2 * sum(1 for a in gt if a["category_id"] > 0)

    out = tmp_path / "rescorer.pt"
    assert main(["train-rescorer", "--mined", str(mined), "--epochs", "1", "--weight", "0.4",
                 "--probability", "object", "--val", str(quick_set), "--out", str(out), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "epoch 1/1" in err and "operating threshold with the rescorer" in err
    r = load_rescorer(out)
    assert r.weight == 0.4 and r.probability == "object" and 0.05 <= r.operating_threshold <= 1.0

    copies = tmp_path / "copies.pt"
    assert main(["train-rescorer", "--coco", str(quick_set), "--copies-only", "--part-copies", "3", "--mined-out",
                 str(copies), "--no-progress"]) == 0
    capsys.readouterr()
    cblob = torch.load(copies, weights_only=True)
    objects = sum(1 for a in gt if a["category_id"] > 0)
    assert len(cblob["labels"]) == (2 + 3) * objects and (cblob["scores"] == -1).all()  # no detector candidate

    # the candidates' matches are mined too: a box head and part boxes train from the same set
    assert {"match_iou", "match_cover", "match_class", "box_deltas"} <= set(blob)
    boxed = tmp_path / "boxed.pt"
    assert main(["train-rescorer", "--mined", str(mined), "--epochs", "1", "--box-head", "--part-cover", "0.7",
                 "--out", str(boxed), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "part boxes labelled as their objects" in err and "with a box target" in err
    rb = load_rescorer(boxed)
    assert rb.classifier.config.box_head and rb.refine_boxes and rb.refine_min == 0.0
    # --calibrate trains nothing: the same classifier, the refine_min given, a threshold calibrated on --val
    cal = tmp_path / "cal.pt"
    assert main(["train-rescorer", "--calibrate", str(boxed), "--refine-min", "0.1", "--refine-steps", "2",
                 "--val", str(quick_set), "--out", str(cal), "--no-progress"]) == 0
    assert "operating threshold with the rescorer" in capsys.readouterr().err
    rc = load_rescorer(cal)
    assert rc.refine_min == 0.1 and rc.refine_steps == 2 and rb.refine_steps == 1
    assert rc.weight == rb.weight and 0.05 <= rc.operating_threshold <= 1.0
    x, side = torch.rand(2, 3, 32, 32), torch.rand(2)
    assert torch.equal(rc.classifier(x, side), rb.classifier(x, side))
    # calibrating again keeps the first calibration's command in the meta
    cal2 = tmp_path / "cal2.pt"
    assert main(["train-rescorer", "--calibrate", str(cal), "--weight", "0.4", "--views", "2", "--val", str(quick_set),
                 "--out", str(cal2), "--no-progress"]) == 0
    capsys.readouterr()
    meta = torch.load(cal2, weights_only=False)["meta"]
    assert "--weight 0.4" in meta["calibrated"] and "--refine-steps 2" in meta["calibrated_before"][0]
    assert len(meta["calibrated_before"]) == 1 and load_rescorer(cal2).weight == 0.4
    assert load_rescorer(cal2).views == 2 and rc.views == 1
    assert main(["train-rescorer", "--calibrate", str(boxed), "--mined", str(mined), "--val", str(quick_set),
                 "--out", str(tmp_path / "c2.pt")]) == 2
    assert "--calibrate: trains nothing" in capsys.readouterr().err
    assert main(["train-rescorer", "--calibrate", str(boxed), "--out", str(tmp_path / "c2.pt")]) == 2
    assert "--calibrate: needs --val frames (or --track-threshold to set only that), got neither" in \
        capsys.readouterr().err
    assert main(["train-rescorer", "--calibrate", str(boxed), "--val", str(quick_set)]) == 2
    assert "--calibrate: needs an --out checkpoint to write" in capsys.readouterr().err
    # --track-threshold without --val: only the score that starts tracks is set, the rest as it was
    tracked = tmp_path / "tracked.pt"
    assert main(["train-rescorer", "--calibrate", str(cal2), "--track-threshold", "0.55", "--out", str(tracked),
                 "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "operating threshold with the rescorer" not in err  # nothing calibrated
    assert f"track threshold 0.550 (maritime-sod track starts tracks there; operating threshold " \
           f"{load_rescorer(cal2).operating_threshold:.3f})" in err
    rt = load_rescorer(tracked)
    assert rt.track_threshold == 0.55 and load_rescorer(cal2).track_threshold is None
    assert rt.operating_threshold == load_rescorer(cal2).operating_threshold and rt.views == 2
    meta = torch.load(tracked, weights_only=False)["meta"]
    assert "--track-threshold 0.55" in meta["calibrated"] and len(meta["calibrated_before"]) == 2
    for bad in ("1.5", "-0.1", "nan"):
        assert main(["train-rescorer", "--calibrate", str(cal2), "--track-threshold", bad, "--out",
                     str(tmp_path / "t2.pt")]) == 2
        assert "--track-threshold" in capsys.readouterr().err
    assert not (tmp_path / "t2.pt").exists()

    det_out = tmp_path / "det"
    assert main(["detect", str(quick_set.parent / "images"), "--meta", str(quick_set), "--rescorer", str(out),
                 "--out", str(det_out)]) == 0
    printed = capsys.readouterr().out
    assert "the operating threshold calibrated with the rescorer" in printed and f"rescorer {out}" in printed
    run = json.loads((det_out / "run.json").read_text())
    assert run["score_threshold"] == {"value": pytest.approx(r.operating_threshold), "source": "rescorer"}


def test_train_rescorer_errors(tmp_path, quick_set, capsys):
    assert main(["train-rescorer", "--out", str(tmp_path / "o.pt")]) == 2
    assert "expected training frames to mine or mined sets to train on" in capsys.readouterr().err
    assert main(["train-rescorer", "--coco", str(quick_set)]) == 2
    assert "--out / --mined-out: expected somewhere to write the result" in capsys.readouterr().err
    assert main(["train-rescorer", "--coco", str(quick_set), "--images", "a", "b", "--out", "x.pt"]) == 2
    assert "--images: expected one folder per --coco file (1), got 2" in capsys.readouterr().err
    assert main(["train-rescorer", "--mined", str(tmp_path / "none.pt"), "--out", str(tmp_path / "o.pt")]) == 2
    assert "--mined: no such file" in capsys.readouterr().err
    existing = tmp_path / "exists.pt"
    existing.write_bytes(b"x")
    assert main(["train-rescorer", "--mined", str(existing), "--out", str(existing)]) == 2
    assert "--out: " in capsys.readouterr().err
    assert main(["train-rescorer", "--mined", str(existing), "--out", str(tmp_path / "o.pt")]) == 2
    assert f"--mined {str(existing)!r}: cannot be read" in capsys.readouterr().err
    other = tmp_path / "other.pt"
    torch.save({"format": "maritime_sod.vae"}, other)
    assert main(["train-rescorer", "--mined", str(other), "--out", str(tmp_path / "o.pt")]) == 2
    assert "expected a 'maritime_sod.mined_candidates' file" in capsys.readouterr().err
    assert main(["train-rescorer", "--mined", str(existing), "--weight", "2", "--out", str(tmp_path / "o.pt")]) == 2
    assert "--weight" in capsys.readouterr().err
    o = str(tmp_path / "o.pt")
    assert main(["train-rescorer", "--mined", str(existing), "--copies-only", "--out", o]) == 2
    assert "--copies-only: needs --coco frames" in capsys.readouterr().err
    assert main(["train-rescorer", "--coco", str(quick_set), "--part-copies", "-1", "--out", o]) == 2
    assert "--part-copies: expected a count >= 0, got -1" in capsys.readouterr().err
    assert main(["train-rescorer", "--mined", str(existing), "--part-cover", "1.5", "--out", o]) == 2
    assert "--part-cover: expected a float in [0, 1], got 1.5" in capsys.readouterr().err
    assert main(["train-rescorer", "--mined", str(existing), "--views", "3", "--out", o]) == 2
    assert "--views: expected one of [1, 2, 4, 8], got 3" in capsys.readouterr().err
    assert main(["train-rescorer", "--mined", str(existing), "--refine-steps", "0", "--out", o]) == 2
    assert "--refine-steps: expected an int >= 1, got 0" in capsys.readouterr().err
    assert main(["train-rescorer", "--mined", str(existing), "--box-weight", "-1", "--out", o]) == 2
    assert "--box-weight" in capsys.readouterr().err


def test_crop_settings_of_mining_are_the_classifiers(tmp_path, quick_set, capsys):
    from maritime_sod.models.rescore import load_rescorer

    wide = tmp_path / "wide.pt"
    assert main(["train-rescorer", "--coco", str(quick_set), "--copies-only", "--crop-size", "40", "--context", "3",
                 "--mined-out", str(wide), "--no-progress"]) == 0
    blob = torch.load(wide, weights_only=True)
    n = len(blob["labels"])
    assert n > 0 and blob["crops"].shape == (n, 3, 40, 40)
    assert blob["config"]["crop_size"] == 40 and blob["config"]["context"] == 3.0
    plain = tmp_path / "plain.pt"
    assert main(["train-rescorer", "--coco", str(quick_set), "--copies-only", "--mined-out", str(plain),
                 "--no-progress"]) == 0
    pblob = torch.load(plain, weights_only=True)
    assert pblob["crops"].shape[-1] == 32 and pblob["config"]["context"] == 2.0
    capsys.readouterr()
    # training takes the crops' settings from the sets, and the checkpoint keeps them for inference
    out = tmp_path / "r.pt"
    assert main(["train-rescorer", "--mined", str(wide), "--epochs", "1", "--out", str(out), "--no-progress"]) == 0
    config = load_rescorer(out).classifier.config
    assert config.crop_size == 40 and config.context == 3.0 and config.min_window == 12
    # sets of other crops cannot be trained on together
    assert main(["train-rescorer", "--mined", str(wide), str(plain), "--out", str(tmp_path / "x.pt")]) == 2
    err = capsys.readouterr().err
    assert f"--mined: {str(plain)!r} was mined with other crop settings than {str(wide)!r}: crop_size 32, " \
           "context 2.0, min_window 12 against 40, 3.0, 12" in err
    assert not (tmp_path / "x.pt").exists()
    for option, bad, message in (("--crop-size", "30", "--crop-size: crop_size: expected a multiple of 4, got 30"),
                                 ("--context", "0.5", "--context: context: expected a finite number >= 1.0, got 0.5")):
        assert main(["train-rescorer", "--coco", str(quick_set), "--copies-only", option, bad, "--mined-out",
                     str(tmp_path / "bad.pt")]) == 2
        assert message in capsys.readouterr().err
    assert main(["train-rescorer", "--mined", str(wide), "--context", "2", "--out", str(tmp_path / "x.pt")]) == 2
    assert "--crop-size / --context: set the crops of mining (--coco)" in capsys.readouterr().err
    assert not (tmp_path / "bad.pt").exists() and not (tmp_path / "x.pt").exists()
