"""benchmarks.descent: the recall matcher and the target checks by hand, and a --quick run end to end."""
import json

import numpy as np

from benchmarks import descent


def test_match_frame_greedy_by_score_class_agnostic_and_aware():
    gt = np.array([[0, 0, 10, 10], [20, 0, 30, 10]], float)
    gt_labels = np.array([1, 2])
    # det 0 covers gt 0 (IoU 1) with the wrong class, det 1 covers gt 0 too (IoU 0.81), det 2 misses everything
    boxes = np.array([[0, 0, 10, 10], [0, 0, 9, 9], [50, 50, 60, 60]], float)
    scores = np.array([0.9, 0.8, 0.7])
    labels = np.array([2, 1, 1])
    found, aware = descent.match_frame(gt, gt_labels, boxes, scores, labels)
    # agnostic: det 0 takes gt 0; aware: det 1 (class 1) takes gt 0; gt 1 is missed by both
    assert found.tolist() == [True, False] and aware.tolist() == [True, False]
    found, aware = descent.match_frame(gt, gt_labels, np.zeros((0, 4)), np.zeros(0), np.zeros(0, int))
    assert found.tolist() == [False, False] and aware.tolist() == [False, False]


def test_miss_details_tells_a_low_score_from_a_bad_box():
    gt = np.array([[0, 0, 10, 10], [20, 0, 30, 8], [50, 50, 54, 56]], float)
    labels = np.array([1, 2, 1])
    # gt 1 [20,0,30,8] is boxed well by a 0.3 detection [20,0,30,10] (IoU 80/100 = 0.8) and badly by a 0.9 one
    # [20,0,40,16] (IoU 80/320 = 0.25); gt 2 [50,50,54,56] only by [52,50,60,56] (IoU 12/(24+48-12) = 0.2)
    boxes = np.array([[20, 0, 30, 10], [20, 0, 40, 16], [52, 50, 60, 56]], float)
    scores = np.array([0.3, 0.9, 0.6])
    out = descent.miss_details(gt, labels, np.array([False, True, True]), boxes, scores)
    assert len(out) == 2
    # gt 1: only the 0.3 detection is at IoU >= 0.5; gt 2: none is (a box problem, not a score problem)
    assert out[0] == {"label": 2, "width_px": 10.0, "height_px": 8.0, "best_iou": 0.8, "best_score_at_iou": 0.3}
    assert out[1] == {"label": 1, "width_px": 4.0, "height_px": 6.0, "best_iou": 0.2, "best_score_at_iou": None}
    assert descent.miss_details(gt, labels, np.zeros(3, bool), boxes, scores) == []
    assert descent.miss_details(gt, labels, np.ones(3, bool), np.zeros((0, 4)), np.zeros(0))[0]["best_iou"] == 0.0


def test_object_coverage_by_hand():
    # object 1 in frames 1 and 2 (10 x 10), object 2 in frame 1 (4 x 6)
    gt = np.array([[1, 1, 0, 0, 10, 10], [2, 1, 0, 0, 10, 10], [1, 2, 50, 50, 54, 56]], float)
    dets = {1: (np.array([[0, 0, 10, 10], [50, 50, 54, 60]], float), np.array([0.4, 0.9])),  # IoU 1; 24/40 = 0.6
            2: (np.array([[0, 0, 20, 10]], float), np.array([0.8]))}  # IoU 100/200 = 0.5
    # tracks: frame 1 a box on object 1 shifted by 4 px (IoU 60/140 = 0.43, centres 4 px apart), frame 2 none
    hyp = np.array([[1, 7, 4, 0, 14, 10, 0.4]], float)
    out = descent.object_coverage(gt, dets, hyp, operating=0.5, low=0.1)
    assert out["1"] == {"frames": 2, "median_width_px": 10.0, "median_height_px": 10.0, "detected_operating": 1,
                        "detected_low": 2, "tracked_iou": 0, "tracked_centre": 1, "median_best_iou": 0.75,
                        "best_score_at_iou": 0.8}
    assert out["2"] == {"frames": 1, "median_width_px": 4.0, "median_height_px": 6.0, "detected_operating": 1,
                        "detected_low": 1, "tracked_iou": 0, "tracked_centre": 0, "median_best_iou": 0.6,
                        "best_score_at_iou": 0.9}


def test_check_targets_reports_each_target():
    def row(recalls, fps):
        return {"bins": {b: {"recall": r, "fps": f} for b, r, f in zip(("10-30", "30-50"), recalls, fps)},
                "overall": {"fps": sum(fps) / 2}}

    dsc = {"rows": {"sliced": row([0.8, 0.5], [1.0, 1.0]), "dss_v2": row([0.79, 0.4], [4.0, 1.5])}}
    sweep = {"mot": {"IDF1": 0.85}, "switches_per_100_frames": 1.5,
             "ms_per_frame": {"overhead_ms_median": 1.2, "overhead_ms_mean": 1.4}, "georef_error_m": {"n": 3,
                                                                                                     "median": 0.4}}
    t = descent.check_targets(dsc, sweep)
    assert t["descent_recall_every_bin"]["met"] is False  # 0.4 < 0.5 - 0.02 in 30-50
    assert t["descent_recall_every_bin"]["bins"]["10-30"]["recall_ok"] is True  # 0.79 >= 0.8 - 0.02
    assert t["descent_fps_2x_every_bin"]["met"] is False and t["descent_fps_2x_overall"]["ratio"] == 2.75
    assert t["sweep_idf1"]["met"] is True and t["sweep_id_switches"]["met"] is False
    assert t["tracking_ms_per_frame"]["met"] is True and t["georef_error_reported"]["met"] is True


def test_quick_run_writes_json_and_plot(tmp_path, capsys):
    out = tmp_path / "results"
    assert descent.main(["--quick", "--cache-dir", str(tmp_path / "cache"), "--out-dir", str(out)]) == 0
    result = json.loads((out / "descent.json").read_text())
    assert result["zoom_verification"] is True
    rows = result["descent"]["rows"]
    assert list(rows) == ["sliced", "dss_v2", "resized_640"]
    # 7 frames from 150 m to 10 m: one per 20 m bin
    assert list(rows["sliced"]["bins"]) == ["10-30", "30-50", "50-70", "70-90", "90-110", "110-130", "130-150"]
    assert all(b["frames"] == 1 and b["fps"] > 0 for b in rows["dss_v2"]["bins"].values())
    # every missed ground-truth box is listed, once
    for row in rows.values():
        bins = [b for b in row["bins"].values() if b["gt_boxes"]]
        missed = sum(b["gt_boxes"] - round(b["recall"] * b["gt_boxes"]) for b in bins)
        assert len(row["misses"]) == missed == row["overall"]["gt_boxes"] - round(
            row["overall"]["recall"] * row["overall"]["gt_boxes"])
    sweep = result["sweep"]
    assert sweep["mode"] == "ground" and sweep["frames"] == 12 and sweep["assignment"] == "cost_limited"
    assert {"MOTA", "IDF1", "num_switches"} <= set(sweep["mot"]) and "overhead_ms_median" in sweep["ms_per_frame"]
    assert set(result["targets"]) >= {"sweep_idf1", "descent_recall_every_bin", "tracking_ms_per_frame"}
    assert result["wall_s"]["total"] > 0 and len(result["load_average_before"]) == 3
    assert "targets:" in capsys.readouterr().out


def test_idf1_ceiling_counts_boxes_some_detection_covers():
    # Frame 1: gt A [0,0,10,10] covered by a 0.9 detection (IoU 1); gt B [20,0,30,10] only by a 0.2 one
    # [20,0,30,12] (IoU 100/120 = 0.83). Frame 2: gt A, and a detection [5,0,15,10] (IoU 50/150 = 0.33): not covered.
    gt = np.array([[1, 1, 0, 0, 10, 10], [1, 2, 20, 0, 30, 10], [2, 1, 0, 0, 10, 10]], float)
    dets = {1: (np.array([[0, 0, 10, 10], [20, 0, 30, 12]], float), np.array([0.9, 0.2])),
            2: (np.array([[5, 0, 15, 10]], float), np.array([0.9]))}
    low = descent.idf1_ceiling(gt, dets, 0.1)
    assert low["gt_boxes_covered"] == 2 and low["idf1_max"] == 2 * 2 / (3 + 2)
    high = descent.idf1_ceiling(gt, dets, 0.5)
    assert high["gt_boxes_covered"] == 1 and high["idf1_max"] == 2 * 1 / (3 + 1)
    assert descent.idf1_ceiling(gt, {}, 0.1)["idf1_max"] == 0.0


def test_quick_sweep_only(tmp_path, capsys):
    out = tmp_path / "results"
    assert descent.main(["--quick", "--scenario", "sweep", "--cache-dir", str(tmp_path / "cache"),
                         "--out-dir", str(out), "--no-verify", "--track-threshold", "0.6",
                         "--assignment", "max_matches"]) == 0
    assert not (out / "descent.json").exists() and not (out / "descent.png").exists()
    result = json.loads((out / "descent_sweep.json").read_text())
    assert result["zoom_verification"] is False and result["sweep"]["operating_threshold"] == 0.6
    assert result["sweep"]["assignment"] == "max_matches"
    assert result["descent"] is None and result["scenario"] == "sweep" and list(result["flights"]) == ["sweep"]
    assert set(result["targets"]) == {"sweep_idf1", "sweep_id_switches", "tracking_ms_per_frame",
                                      "georef_error_reported"}
    sweep = result["sweep"]
    assert sweep["mot_center_px"]["center_threshold_px"] == descent.CENTER_PX
    assert set(sweep["idf1_ceiling"]) == {"tracker_low", "operating"}
    assert sum(o["frames"] for o in sweep["objects"].values()) == sweep["mot"]["num_objects"]
    assert "IDF1 ceiling" in capsys.readouterr().out


def test_a_rescorer_sets_the_threshold_of_the_rescored_row_only(tmp_path):
    import torch

    from maritime_sod.models.checkpoint import default_weights_path, load_checkpoint
    from maritime_sod.models.pipeline import stored_operating_threshold
    from maritime_sod.models.rescore import CandidateClassifier, CandidateRescorer, RescorerConfig, save_rescorer

    torch.manual_seed(0)
    net = CandidateClassifier(RescorerConfig(widths=(4, 8, 8), hidden=8)).eval()
    ckpt = save_rescorer(tmp_path / "r.pt", CandidateRescorer(net, weight=0.25, operating_threshold=0.9))
    out = tmp_path / "results"
    assert descent.main(["--quick", "--scenario", "descent", "--cache-dir", str(tmp_path / "cache"),
                         "--out-dir", str(out), "--rescorer", str(ckpt)]) == 0
    d = json.loads((out / "descent_descent.json").read_text())["descent"]
    detector_threshold = stored_operating_threshold(load_checkpoint(default_weights_path())[1])
    assert d["score_threshold"] == detector_threshold and d["rescored_threshold"] == 0.9
    assert {name: row["score_threshold"] for name, row in d["rows"].items()} == {
        "sliced": detector_threshold, "dss_v2": 0.9, "resized_640": detector_threshold}


def test_track_threshold_is_checked(tmp_path, capsys):
    import pytest

    with pytest.raises(SystemExit):
        descent.main(["--quick", "--scenario", "sweep", "--track-threshold", "0.05", "--cache-dir",
                      str(tmp_path / "cache"), "--out-dir", str(tmp_path / "out")])
    assert "--track-threshold: expected a number in (0.1, 1]" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_zoom_magnify_and_take_box_are_checked(tmp_path, capsys):
    import pytest

    for extra, message in ((["--zoom-magnify", "nan"], "--zoom-magnify: expected a finite number >= 1, got nan"),
                           (["--zoom-magnify", "1.5", "--no-verify"], "which --no-verify turns off"),
                           (["--zoom-take-box", "native", "--no-verify"], "--zoom-take-box: applies to the zoom")):
        with pytest.raises(SystemExit):
            descent.main(["--quick", "--scenario", "sweep", "--cache-dir", str(tmp_path / "cache"), "--out-dir",
                          str(tmp_path / "out"), *extra])
        assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_default_out_dir_keeps_other_flights_out_of_the_shipped_results():
    from pathlib import Path

    shipped = descent.RESULTS
    assert descent.default_out_dir(None, False, "dji_m210_1080p", 0) == shipped
    assert descent.default_out_dir(None, False, "dji_m210_1080p", 0, 70, 200) == shipped
    assert descent.default_out_dir("x/y", True, "dji_m210_4k", 3) == Path("x/y")
    assert descent.default_out_dir(None, True, "dji_m210_1080p", 0) == Path("runs/descent_quick")
    assert descent.default_out_dir(None, False, "dji_m210_4k", 0) == Path("runs/descent_dji_m210_4k")
    assert descent.default_out_dir(None, False, "dji_m210_1080p", 1) == Path("runs/descent_seed1")
    assert (descent.default_out_dir(None, False, "dji_mavic_4k", 2, 35, 200)
            == Path("runs/descent_dji_mavic_4k_seed2_descent35"))
    assert descent.default_out_dir(None, False, "dji_m210_1080p", 0, None, 50) == Path("runs/descent_sweep50")


def test_a_too_small_max_tile_side_is_refused_before_any_work(tmp_path, capsys):
    import pytest

    with pytest.raises(SystemExit):
        descent.main(["--quick", "--max-tile-side", "300", "--cache-dir", str(tmp_path / "cache"), "--out-dir",
                      str(tmp_path / "out")])
    assert "--max-tile-side: expected a side >= the tile size 640, got 300" in capsys.readouterr().err
    for bad, message in ((["--max-stretch", "-1"], "--max-stretch: expected a share >= 0 (e.g. 0.25), got -1.0"),
                         (["--max-stretch", "0.25", "--max-tile-side", "1920"],
                          "--max-tile-side: cannot be combined with --max-stretch 0.25")):
        with pytest.raises(SystemExit):
            descent.main(["--quick", *bad, "--cache-dir", str(tmp_path / "cache"), "--out-dir", str(tmp_path / "out")])
        assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_unknown_camera_is_refused_before_any_work(tmp_path, capsys):
    import pytest

    with pytest.raises(SystemExit):
        descent.main(["--quick", "--camera", "gopro", "--cache-dir", str(tmp_path / "cache"), "--out-dir",
                      str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert "--camera: expected one of [" in err and "'dji_m210_4k'" in err and "got 'gopro'" in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_replayed_tracking_equals_a_direct_run_and_follows_the_threshold(tmp_path):
    """A stand-in detector boxes every ground-truth object exactly, at score 0.45: tracked at threshold 0.4 the
    replay gives what tracking the detector directly gives; at 0.5 no track can start (0.45 < 0.5)."""
    import pytest
    import torch

    from maritime_sod.data.synthetic.flight import plan_flight, write_flight
    from maritime_sod.eval.mot import evaluate_mot
    from maritime_sod.video import default_tracker, mot_rows, track_video

    write_flight(plan_flight("hover", frames=6, seed=1, size=(320, 180)), tmp_path)
    gt, _, _ = descent._ground_truth(tmp_path)
    objects = len(set(gt[:, 1].astype(int).tolist()))
    assert objects >= 1

    class Perfect:
        calls = 0

        def __call__(self, images, altitudes=None, metas=None):
            self.calls += 1
            rows = gt[gt[:, 0] == self.calls]
            n = len(rows)
            return [{"boxes": torch.tensor(rows[:, 2:6], dtype=torch.float32).reshape(n, 4),
                     "scores": torch.full((n,), 0.45), "labels": torch.ones(n, dtype=torch.int64)}]

    fps = json.loads((tmp_path / "flight.json").read_text())["fps"]
    recorder = descent.RecordingDetector(Perfect())
    direct = track_video(tmp_path / "flight.mp4", recorder, srt=tmp_path / "flight.srt", camera="dji_m210_1080p",
                         operating_threshold=0.4, tracker=default_tracker(0.4, fps=fps))
    assert len(recorder.outputs) == 6
    expected = evaluate_mot(gt, mot_rows(direct), iou_threshold=descent.IOU)
    assert expected["IDF1"] > 0.5 and len(direct.tracks) == objects
    got = descent.replay_thresholds(tmp_path, recorder.outputs, "dji_m210_1080p", [0.4, 0.5], fps, gt)
    assert set(got) == {"0.400", "0.500"}
    assert got["0.400"]["IDF1"] == expected["IDF1"] and got["0.400"]["MOTA"] == expected["MOTA"]
    assert got["0.400"]["tracks"] == objects
    assert got["0.500"]["tracks"] == 0 and got["0.500"]["IDF1"] == 0.0
    replay = descent.ReplayDetector(recorder.outputs[:1])
    replay([None])
    with pytest.raises(RuntimeError, match="call 2 beyond the 1 recorded"):
        replay([None])


def test_replay_thresholds_are_checked(tmp_path, capsys):
    import pytest

    for extra, message in ((["--replay-thresholds", "0.05"], "--replay-thresholds: expected numbers in (0.1, 1]"),
                           (["--replay-thresholds", "0.5", "--scenario", "descent"], "applies to the sweep")):
        with pytest.raises(SystemExit):
            descent.main(["--quick", "--cache-dir", str(tmp_path / "cache"), "--out-dir", str(tmp_path / "out"),
                          *extra])
        assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()
