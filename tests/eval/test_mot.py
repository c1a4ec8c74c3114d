"""Tests of maritime_sod.eval.mot: CLEAR MOT / IDF1 on hand-made scenarios, MOTChallenge files."""
import math
import os

import numpy as np
import pytest
import torch

from maritime_sod.eval import MOT_KEYS, evaluate_mot, read_mot, write_mot


def _b(x, y=0.0, w=10.0, h=10.0):
    return [x, y, x + w, y + h]


def _track(tid, frames, x, y=0.0):
    """Rows of one trajectory standing at (x, y) in the given frames."""
    return [[f, tid, *_b(x, y)] for f in frames]


# ----------------------------------------------------------------------------------------------------------------
# CLEAR MOT / IDF1 on hand-made scenarios
# ----------------------------------------------------------------------------------------------------------------
def test_perfect_tracking():
    # Two objects, three frames, hypotheses identical with other ids: every count 0, MOTA = IDF1 = MOTP = 1.
    gt = _track(1, [1, 2, 3], 0) + _track(2, [1, 2, 3], 100)
    hyp = _track(10, [1, 2, 3], 0) + _track(20, [1, 2, 3], 100)
    m = evaluate_mot(gt, hyp)
    assert set(m) == set(MOT_KEYS)
    assert (m["MOTA"], m["MOTP"], m["IDF1"], m["IDP"], m["IDR"]) == (1.0, 1.0, 1.0, 1.0, 1.0)
    assert (m["num_switches"], m["num_false_positives"], m["num_misses"]) == (0, 0, 0)
    assert (m["num_objects"], m["num_predictions"], m["num_frames"], m["num_matches"]) == (6, 6, 3, 6)
    assert (m["mostly_tracked"], m["partially_tracked"], m["mostly_lost"]) == (2, 0, 0)


def test_one_id_change_in_the_middle():
    # One object, frames 1-5; the tracker covers it with id 7 in frames 1-3 and id 8 in frames 4-5.
    # CLEAR: 5 matches, 1 switch (frame 4): MOTA = 1 - 1/5 = 0.8.
    # IDF1: the object maps to id 7 (3 common frames, better than 2): IDTP = 3, IDFP = 5 - 3 = 2 (id 8's boxes),
    # IDFN = 5 - 3 = 2 -> IDF1 = 6 / (6 + 2 + 2) = 0.6, IDP = IDR = 3/5.
    gt = _track(1, range(1, 6), 0)
    hyp = _track(7, [1, 2, 3], 0) + _track(8, [4, 5], 0)
    m = evaluate_mot(gt, hyp)
    assert m["num_switches"] == 1
    assert m["MOTA"] == pytest.approx(0.8)
    assert (m["IDTP"], m["IDFP"], m["IDFN"]) == (3, 2, 2)
    assert m["IDF1"] == pytest.approx(0.6)
    assert m["IDP"] == pytest.approx(0.6) and m["IDR"] == pytest.approx(0.6)


def test_two_tracks_swap_ids():
    # Objects 1 (x=0) and 2 (x=100), frames 1-4; ids a=10 / b=20 swap after frame 2.
    # CLEAR: both objects switch in frame 3: IDSW = 2, MOTA = 1 - 2/8 = 0.75.
    # IDF1: any one-to-one mapping shares 2 frames per pair: IDTP = 4, IDFP = IDFN = 4, IDF1 = 8/16 = 0.5.
    gt = _track(1, range(1, 5), 0) + _track(2, range(1, 5), 100)
    hyp = _track(10, [1, 2], 0) + _track(10, [3, 4], 100) + _track(20, [1, 2], 100) + _track(20, [3, 4], 0)
    m = evaluate_mot(gt, hyp)
    assert m["num_switches"] == 2
    assert m["MOTA"] == pytest.approx(0.75)
    assert m["IDF1"] == pytest.approx(0.5)


def test_all_misses_far_hypotheses():
    # 3 GT boxes, 3 hypotheses elsewhere (IoU 0): FN = 3, FP = 3, MOTA = 1 - 6/3 = -1; IDTP = 0 so IDF1 = 0.
    m = evaluate_mot(_track(1, [1, 2, 3], 0), _track(5, [1, 2, 3], 500))
    assert (m["num_misses"], m["num_false_positives"], m["num_matches"]) == (3, 3, 0)
    assert m["MOTA"] == pytest.approx(-1.0)
    assert m["IDF1"] == 0.0 and m["IDP"] == 0.0 and m["IDR"] == 0.0
    assert math.isnan(m["MOTP"])  # no match
    assert m["mostly_lost"] == 1


def test_empty_hypothesis():
    # MOTA = 1 - 4/4 = 0; IDR = recall = 0; IDP and precision undefined (0/0); IDF1 = 0 / (0 + 0 + 4) = 0.
    m = evaluate_mot(_track(1, [1, 2], 0) + _track(2, [1, 2], 50), [])
    assert m["MOTA"] == 0.0 and m["IDF1"] == 0.0 and m["IDR"] == 0.0 and m["recall"] == 0.0
    assert math.isnan(m["IDP"]) and math.isnan(m["precision"]) and math.isnan(m["MOTP"])
    assert (m["num_misses"], m["num_frames"], m["num_unique_predictions"]) == (4, 2, 0)


def test_extra_false_positives():
    # Perfect tracking of 6 GT boxes plus a 2-frame ghost track far away: FP = 2, MOTA = 1 - 2/6 = 2/3;
    # IDTP = 6, IDFP = 2, IDFN = 0 -> IDF1 = 12/14 = 6/7, IDP = 6/8, IDR = 1.
    gt = _track(1, [1, 2, 3], 0) + _track(2, [1, 2, 3], 100)
    hyp = _track(1, [1, 2, 3], 0) + _track(2, [1, 2, 3], 100) + _track(3, [2, 3], 400)
    m = evaluate_mot(gt, hyp)
    assert m["num_false_positives"] == 2
    assert m["MOTA"] == pytest.approx(2 / 3)
    assert m["IDF1"] == pytest.approx(6 / 7)
    assert m["IDP"] == pytest.approx(0.75) and m["IDR"] == 1.0


def test_empty_ground_truth():
    # No GT: MOTA, IDR, recall undefined; FP = 3; IDF1 = 0 / (0 + 3 + 0) = 0, IDP = 0.
    m = evaluate_mot(np.zeros((0, 6)), _track(1, [1, 2, 3], 0))
    assert math.isnan(m["MOTA"]) and math.isnan(m["IDR"]) and math.isnan(m["recall"])
    assert m["num_false_positives"] == 3 and m["IDF1"] == 0.0 and m["IDP"] == 0.0
    assert m["num_objects"] == 0 and m["num_frames"] == 3
    both = evaluate_mot([], [])
    assert math.isnan(both["MOTA"]) and math.isnan(both["IDF1"]) and both["num_frames"] == 0


def test_previous_correspondence_is_kept():
    # Frame 1: GT [0,0,10,10] matched to id a (IoU 1). Frame 2: id a has box [0,0,10,8] (IoU 80/100 = 0.8) and a
    # new id b sits exactly on the object (IoU 1). The CLEAR MOT rule keeps a (still >= 0.5): no switch, b is a
    # FP. MOTA = 1 - 1/2 = 0.5, MOTP = (1 + 0.8) / 2 = 0.9.
    gt = [[1, 1, 0, 0, 10, 10], [2, 1, 0, 0, 10, 10]]
    hyp = [[1, 1, 0, 0, 10, 10], [2, 1, 0, 0, 10, 8], [2, 2, 0, 0, 10, 10]]
    m = evaluate_mot(gt, hyp)
    assert (m["num_switches"], m["num_false_positives"]) == (0, 1)
    assert m["MOTA"] == pytest.approx(0.5)
    assert m["MOTP"] == pytest.approx(0.9)


def test_switch_is_counted_across_a_gap():
    # GT frames 1-3; id a at frame 1, nothing at frame 2 (a miss), id b at frame 3: the last match was a, so one
    # switch. MOTA = 1 - (1 FN + 1 IDSW) / 3 = 1/3.
    gt = _track(1, [1, 2, 3], 0)
    hyp = _track(1, [1], 0) + _track(2, [3], 0)
    m = evaluate_mot(gt, hyp)
    assert (m["num_misses"], m["num_switches"]) == (1, 1)
    assert m["MOTA"] == pytest.approx(1 / 3)


def test_frame_matching_is_optimal_not_greedy():
    # GT1 = [0,0,10,10], GT2 = [4,0,14,10]; h1 = [1,0,11,10], h2 = [-1,0,9,10].
    # IoU(h1, GT1) = 90/110 = 9/11, IoU(h1, GT2) = 70/130 = 7/13, IoU(h2, GT1) = 9/11, IoU(h2, GT2) = 50/150 < 0.5.
    # Greedy could give h1 to GT1 and leave two unmatched; the optimum matches h2-GT1 and h1-GT2:
    # MOTA = 1, MOTP = (9/11 + 7/13) / 2.
    gt = [[1, 1, 0, 0, 10, 10], [1, 2, 4, 0, 14, 10]]
    hyp = [[1, 1, 1, 0, 11, 10], [1, 2, -1, 0, 9, 10]]
    m = evaluate_mot(gt, hyp)
    assert m["MOTA"] == 1.0 and m["num_matches"] == 2
    assert m["MOTP"] == pytest.approx((9 / 11 + 7 / 13) / 2)


def test_idf1_global_matching_is_optimal():
    # g1 at x=0 in frames 1-9, g2 at x=100 in frames 1-4. h1 covers g2 in frames 1-4 and g1 in frames 5-9;
    # h2 covers g1 in frames 1-4. Common frames: (g1, h1) = 5, (g2, h1) = 4, (g1, h2) = 4.
    # Greedy (g1, h1) gives IDTP 5; the optimum (g1, h2) + (g2, h1) gives 8: IDFP = 13 - 8 = 5, IDFN = 13 - 8 = 5,
    # IDF1 = 16 / 26 = 8/13. CLEAR: g1 goes from h2 to h1 in frame 5, 1 switch, MOTA = 1 - 1/13 = 12/13.
    gt = _track(1, range(1, 10), 0) + _track(2, range(1, 5), 100)
    hyp = _track(1, range(1, 5), 100) + _track(1, range(5, 10), 0) + _track(2, range(1, 5), 0)
    m = evaluate_mot(gt, hyp)
    assert (m["IDTP"], m["IDFP"], m["IDFN"]) == (8, 5, 5)
    assert m["IDF1"] == pytest.approx(8 / 13)
    assert m["num_switches"] == 1 and m["MOTA"] == pytest.approx(12 / 13)


def test_center_distance_matching():
    # 4 px objects: GT [0,0,4,4], hypothesis [3,0,7,4]: IoU = 4/28 < 0.5 (a miss and a FP), but the centres are
    # 3 px apart: with center_threshold_px = 5 it is a match, MOTP = 3 px.
    gt = [[1, 1, 0, 0, 4, 4]]
    hyp = [[1, 1, 3, 0, 7, 4]]
    assert evaluate_mot(gt, hyp)["MOTA"] == pytest.approx(-1.0)
    m = evaluate_mot(gt, hyp, center_threshold_px=5.0)
    assert m["MOTA"] == 1.0 and m["MOTP"] == pytest.approx(3.0)
    assert evaluate_mot(gt, hyp, center_threshold_px=2.0)["num_matches"] == 0


def test_iou_threshold_boundary():
    # IoU([0,0,10,10], [0,0,10,5]) = 0.5 exactly: matched at 0.5, not at 0.6.
    gt, hyp = [[1, 1, 0, 0, 10, 10]], [[1, 1, 0, 0, 10, 5]]
    assert evaluate_mot(gt, hyp)["num_matches"] == 1
    assert evaluate_mot(gt, hyp, iou_threshold=0.6)["num_matches"] == 0


def test_relabelled_random_hypotheses_are_perfect():
    # Property: hypotheses = GT with ids permuted, rows shuffled, as a Tensor -> MOTA = IDF1 = 1.
    rng = np.random.default_rng(0)
    rows = []
    for tid in range(1, 9):
        start = rng.integers(1, 20)
        for f in range(start, start + rng.integers(1, 15)):
            x, y = rng.uniform(0, 1000, 2)
            rows.append([f, tid, x, y, x + rng.uniform(2, 30), y + rng.uniform(2, 30)])
    gt = np.array(rows)
    hyp = gt.copy()
    perm = rng.permutation(9)
    hyp[:, 1] = perm[hyp[:, 1].astype(int)] + 100
    hyp = torch.from_numpy(hyp[rng.permutation(len(hyp))])
    m = evaluate_mot(gt, hyp)
    assert m["MOTA"] == 1.0 and m["IDF1"] == 1.0 and m["num_switches"] == 0


@pytest.mark.parametrize(
    "gt, kwargs, match",
    [
        ([[1, 1, 0, 0, 10]], {}, r"gt: expected shape \(N, >= 6\)"),
        ([[1, 1, 0, 0, 10, 10], [1, 1, 5, 5, 9, 9]], {}, "gt: expected each id at most once per frame, got frame 1 id 1"),
        ([[1.5, 1, 0, 0, 10, 10]], {}, "gt: expected integer frame and id"),
        ([[1, 1, 10, 0, 0, 10]], {}, "gt: expected x2 >= x1 and y2 >= y1, got row 0"),
        ([[1, 1, 0, np.nan, 10, 10]], {}, "gt: expected finite values"),
        ([[1, 1, 0, 0, 10, 10]], {"iou_threshold": 0.0}, r"iou_threshold: expected a number in \(0, 1\]"),
        ([[1, 1, 0, 0, 10, 10]], {"center_threshold_px": -1.0}, "center_threshold_px: expected a positive"),
    ],
)
def test_evaluate_errors(gt, kwargs, match):
    with pytest.raises(ValueError, match=match):
        evaluate_mot(gt, [], **kwargs)


# ----------------------------------------------------------------------------------------------------------------
# MOTChallenge files
# ----------------------------------------------------------------------------------------------------------------
def test_write_mot_text_and_round_trip(tmp_path):
    path = tmp_path / "seq.txt"
    rows = [[1, 7, 10, 20, 15, 30, 0.9], [2, 7, 11.5, 20.25, 16.5, 30.25, 0.8]]
    write_mot(path, rows)
    # xyxy (10, 20, 15, 30) -> x, y, w, h = 10, 20, 5, 10.
    assert path.read_text().splitlines() == [
        "1,7,10,20,5,10,0.9,-1,-1,-1",
        "2,7,11.5,20.25,5,10,0.8,-1,-1,-1",
    ]
    np.testing.assert_allclose(read_mot(path), rows)
    assert os.listdir(tmp_path) == ["seq.txt"]  # no temporary file left behind
    write_mot(path, np.array([[3, 1, 0, 0, 1, 1]]))  # replaces; 6 columns -> conf 1
    assert path.read_text() == "3,1,0,0,1,1,1,-1,-1,-1\n"
    write_mot(path, [])
    assert path.read_text() == "" and read_mot(path).shape == (0, 7)


def test_read_mot_formats(tmp_path):
    path = tmp_path / "gt.txt"
    # A MOT17-style GT line (9 columns), a 6-column line and a blank line.
    path.write_text("1,3,100,50,20,10,1,1,0.8\n\n2,3,104,50,20,10\n")
    np.testing.assert_allclose(read_mot(path), [[1, 3, 100, 50, 120, 60, 1], [2, 3, 104, 50, 124, 60, 1]])


@pytest.mark.parametrize(
    "text, match",
    [
        ("1,1,0,0,a,1\n", r"gt.txt:1: expected comma-separated numbers"),
        ("1,1,0,0,1,1\n1,1,0,0\n", r"gt.txt:2: expected at least 6 columns"),
        ("1.5,1,0,0,1,1\n", r"gt.txt:1: expected integer frame and id"),
        ("1,1,0,0,-1,1\n", r"gt.txt:1: expected w >= 0 and h >= 0"),
    ],
)
def test_read_mot_errors(tmp_path, text, match):
    path = tmp_path / "gt.txt"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        read_mot(path)


def test_write_mot_errors(tmp_path):
    with pytest.raises(ValueError, match="rows: expected frames >= 1 .*got frame 0 in row 1"):
        write_mot(tmp_path / "x.txt", [[1, 1, 0, 0, 1, 1], [0, 2, 0, 0, 1, 1]])
    with pytest.raises(ValueError, match="rows: expected integer frame and id"):
        write_mot(tmp_path / "x.txt", [[1, 1.5, 0, 0, 1, 1]])
    assert os.listdir(tmp_path) == []
