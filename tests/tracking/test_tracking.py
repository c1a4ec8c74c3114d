"""Tests of maritime_sod.tracking: assignment, the Kalman filter, and the tracker's behaviour."""
import itertools

import numpy as np
import pytest
import torch

from maritime_sod.eval.mot import evaluate_mot
from maritime_sod.tracking import (
    MotionNoise,
    Tracker,
    cv_predict,
    cv_update,
    linear_assignment,
)


# ----------------------------------------------------------------------------------------------------------------
# linear_assignment
# ----------------------------------------------------------------------------------------------------------------
def _brute_force(a):
    """Smallest total cost over all partial matchings of negative entries (exhaustive)."""
    r, c = a.shape
    best = 0.0
    for k in range(1, min(r, c) + 1):
        for rows in itertools.combinations(range(r), k):
            for cols in itertools.permutations(range(c), k):
                vals = a[list(rows), list(cols)]
                if np.all(vals < 0):
                    best = min(best, float(vals.sum()))
    return best


def test_assignment_beats_greedy():
    # Greedy takes (0, 0) = -4 first, then (1, 1) = -1: total -5. The optimum is (0, 1) + (1, 0) = -3 - 3 = -6.
    r, c = linear_assignment(np.array([[-4.0, -3.0], [-3.0, -1.0]]))
    assert r.tolist() == [0, 1] and c.tolist() == [1, 0]


def test_assignment_ignores_nonnegative_inf_nan():
    a = np.array([[-1.0, 5.0, np.inf], [0.0, np.nan, 2.0]])
    r, c = linear_assignment(a)
    assert r.tolist() == [0] and c.tolist() == [0]


@pytest.mark.parametrize("shape", [(0, 0), (0, 3), (4, 0)])
def test_assignment_empty(shape):
    r, c = linear_assignment(np.zeros(shape))
    assert r.shape == (0,) and c.shape == (0,) and r.dtype == np.int64


def test_assignment_errors():
    with pytest.raises(ValueError, match="cost: expected a 2-D matrix"):
        linear_assignment(np.zeros(3))
    with pytest.raises(ValueError, match="cost: expected no -inf"):
        linear_assignment(np.array([[-np.inf, -1.0]]))


def test_assignment_matches_brute_force_on_random_matrices():
    rng = np.random.default_rng(1)
    for _ in range(300):
        r, c = rng.integers(1, 6, size=2)
        a = rng.normal(size=(r, c))
        a[rng.random((r, c)) < rng.random()] = np.inf  # random sparsity: several components
        if rng.random() < 0.3:
            a = np.round(a)  # ties
        rows, cols = linear_assignment(a)
        assert len(set(rows.tolist())) == rows.size and len(set(cols.tolist())) == cols.size
        assert np.all(a[rows, cols] < 0)
        assert a[rows, cols].sum() == pytest.approx(_brute_force(a), abs=1e-9)


def test_assignment_matches_scipy_on_larger_matrices():
    scipy_opt = pytest.importorskip("scipy.optimize")  # a test-only cross-check; scipy is no runtime dependency
    rng = np.random.default_rng(2)
    for _ in range(40):
        r, c = rng.integers(5, 40, size=2)
        a = rng.normal(size=(r, c))
        a[rng.random((r, c)) < 0.7] = np.inf
        rows, cols = linear_assignment(a)
        w = np.where(np.isfinite(a), np.minimum(a, 0.0), 0.0)
        sr, sc = scipy_opt.linear_sum_assignment(w)
        assert a[rows, cols].sum() == pytest.approx(w[sr, sc].sum(), abs=1e-9)


# ----------------------------------------------------------------------------------------------------------------
# Kalman filter: compare the isotropic closed form with a generic 4 x 4 filter
# ----------------------------------------------------------------------------------------------------------------
def test_kalman_matches_full_matrix_filter():
    rng = np.random.default_rng(3)
    t = 6
    mean = rng.normal(size=(t, 4))
    l = rng.normal(size=(t, 2, 2))
    pc = l @ l.transpose(0, 2, 1) + 0.1 * np.eye(2)  # per-axis (pos, vel) covariance, positive definite
    cov = np.stack([pc[:, 0, 0], pc[:, 0, 1], pc[:, 1, 1]], 1)
    accel = rng.uniform(0.1, 1.0, t)
    meas = rng.uniform(0.1, 1.0, t)
    z = rng.normal(size=(t, 2))
    dt = 3.0
    m1, c1 = cv_predict(mean, cov, dt, accel)
    m2, c2 = cv_update(m1, c1, z, meas)
    for i in range(t):
        # state order x, y, vx, vy
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt
        q1 = accel[i] ** 2 * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        q = np.zeros((4, 4))
        p = np.zeros((4, 4))
        for ax in (0, 1):
            idx = np.ix_([ax, ax + 2], [ax, ax + 2])
            q[idx] = q1
            p[idx] = pc[i]
        x = f @ mean[i]
        p = f @ p @ f.T + q
        np.testing.assert_allclose(m1[i], x)
        np.testing.assert_allclose(c1[i], [p[0, 0], p[0, 2], p[2, 2]])
        np.testing.assert_allclose(p[0, 1], 0.0, atol=1e-12)  # axes stay uncorrelated
        h = np.zeros((2, 4))
        h[0, 0] = h[1, 1] = 1.0
        s = h @ p @ h.T + meas[i] ** 2 * np.eye(2)
        k = p @ h.T @ np.linalg.inv(s)
        x = x + k @ (z[i] - h @ x)
        p = (np.eye(4) - k @ h) @ p
        np.testing.assert_allclose(m2[i], x)
        np.testing.assert_allclose(c2[i], [p[0, 0], p[0, 2], p[2, 2]])


def test_motion_noise_validation():
    with pytest.raises(ValueError, match="velocity_std: expected a positive number, got 0"):
        MotionNoise(0.5, 0, 0.1)


# ----------------------------------------------------------------------------------------------------------------
# Tracker helpers
# ----------------------------------------------------------------------------------------------------------------
def _box(cx, cy, size=10.0):
    return [cx - size / 2, cy - size / 2, cx + size / 2, cy + size / 2]


def _frame(tracker, objs, positions=True, frame=None):
    """objs: list of (cx, cy, score, label[, east, north]); returns {track_id: (label, position, score)}."""
    boxes = torch.tensor([_box(o[0], o[1]) for o in objs], dtype=torch.float32).reshape(-1, 4)
    scores = torch.tensor([o[2] for o in objs], dtype=torch.float32)
    labels = torch.tensor([o[3] for o in objs], dtype=torch.int64)
    pos = torch.tensor([o[4:6] for o in objs], dtype=torch.float64).reshape(-1, 2) if positions else None
    out = tracker.update(boxes, scores, labels, positions=pos, frame=frame)
    return {
        int(i): (int(l), out["positions"][k].tolist(), float(out["scores"][k]))
        for k, (i, l) in enumerate(zip(out["track_ids"], out["labels"]))
    }


# ----------------------------------------------------------------------------------------------------------------
# Ground mode
# ----------------------------------------------------------------------------------------------------------------
def test_ground_crossing_objects_keep_ids_despite_drone_motion():
    # A moves (+1, +1) m/frame from (0, 0); B moves (-1, +1) from (20, 0.3): at frame 10 they pass 0.3 m apart.
    # The pixel boxes jump by 120 px a frame (the drone turns), so only ground positions can associate them.
    tracker = Tracker(min_hits=2)
    seen = {}
    for t in range(21):
        a = (t, t)
        b = (20 - t, 0.3 + t)
        shift = 120.0 * t
        out = _frame(tracker, [(100 + shift, 100, 0.9, 1, *a), (100 + shift, 300, 0.8, 2, *b)])
        if t == 0:
            assert out == {}  # tentative (min_hits=2)
            continue
        assert sorted(out) == [1, 2]
        for tid, (label, pos, _) in out.items():
            da, db = np.hypot(pos[0] - a[0], pos[1] - a[1]), np.hypot(pos[0] - b[0], pos[1] - b[1])
            truth = "A" if da < db else "B"
            assert min(da, db) < 0.5  # filtered positions (they lag a little while the velocity is learned)
            seen.setdefault(tid, set()).add(truth)
            assert label == (1 if truth == "A" else 2)
    assert seen == {1: {"A"}, 2: {"B"}}
    assert tracker.mode == "ground"
    # The filter learned the velocities (noise-free detections): (+1, +1) and (-1, +1) m/frame.
    vel = {s.track_id: s.velocity for s in tracker.tracks}
    np.testing.assert_allclose(vel[1], [1, 1], atol=0.05)
    np.testing.assert_allclose(vel[2], [-1, 1], atol=0.05)


def test_ground_gate_rejects_far_detection():
    # A track at (0, 0) standing still; next frame a detection 10 m away (gate 3 m + 3 sigma, at most 6 m) is a
    # new object, not the same one.
    tracker = Tracker(min_hits=1)
    assert list(_frame(tracker, [(0, 0, 0.9, 1, 0.0, 0.0)])) == [1]
    assert list(_frame(tracker, [(0, 0, 0.9, 1, 10.0, 0.0)])) == [2]


# ----------------------------------------------------------------------------------------------------------------
# Pixel mode
# ----------------------------------------------------------------------------------------------------------------
def test_pixel_small_fast_objects():
    # Two 10 px objects moving 15 px/frame (consecutive boxes do not overlap: IoU 0), 40 px apart.
    tracker = Tracker(min_hits=2)
    ids = {}
    for t in range(25):
        objs = [(100 + 15 * t, 200, 0.9, 1), (100 + 15 * t, 240, 0.9, 5)]
        out = _frame(tracker, objs, positions=False)
        if t == 0:
            assert out == {}
            continue
        assert len(out) == 2
        for tid, (label, pos, _) in out.items():
            np.testing.assert_allclose(pos[0], 100 + 15 * t, atol=1.0)
            ids.setdefault(label, set()).add(tid)
    assert ids == {1: {1}, 5: {2}}
    assert tracker.mode == "pixel"
    assert all(len(s.history) == 25 for s in tracker.tracks)


def test_pixel_tracking_end_to_end_mot():
    # One object, 10 frames; min_hits=2 loses only frame 1: FN = 1 of 10 GT boxes, so MOTA = 1 - 1/10 = 0.9;
    # IDTP = 9, IDFP = 0, IDFN = 1, IDF1 = 18 / (18 + 0 + 1) = 18/19.
    tracker = Tracker(min_hits=2)
    gt, hyp = [], []
    for f in range(1, 11):
        b = _box(50 + 15 * f, 80)
        gt.append([f, 1, *b])
        out = tracker.update(np.array([b]), np.array([0.9]), np.array([2]), frame=f)
        for i, bb in zip(out["track_ids"].tolist(), out["boxes"].tolist()):
            hyp.append([f, i, *bb])
    m = evaluate_mot(gt, hyp)
    assert m["MOTA"] == pytest.approx(0.9)
    assert m["IDF1"] == pytest.approx(18 / 19)
    assert m["num_switches"] == 0


# ----------------------------------------------------------------------------------------------------------------
# ByteTrack second stage, lifecycle
# ----------------------------------------------------------------------------------------------------------------
def test_low_score_detection_continues_but_does_not_start():
    tracker = Tracker(high_thresh=0.5, low_thresh=0.1, min_hits=2)
    # Frames 1-2: a high-score object at (0, 0) is confirmed as id 1; a lone low-score (0.3) detection far away
    # never starts a track.
    for _ in range(2):
        out = _frame(tracker, [(0, 0, 0.9, 1, 0.0, 0.0), (0, 0, 0.3, 1, 50.0, 50.0)])
    assert list(out) == [1]
    assert len(tracker.tracks) == 1
    # Frames 3-5: only low-score (0.3) detections of the object: the track continues with that score.
    for _ in range(3):
        out = _frame(tracker, [(0, 0, 0.3, 1, 0.0, 0.0)])
        assert list(out) == [1] and out[1][2] == pytest.approx(0.3)
    # A score below low_thresh is ignored: no output, the track coasts.
    assert _frame(tracker, [(0, 0, 0.05, 1, 0.0, 0.0)]) == {}
    assert [s.track_id for s in tracker.tracks] == [1]
    assert tracker.tracks[0].best_score == pytest.approx(0.9)
    assert tracker.tracks[0].hits == 5


def test_low_score_does_not_confirm_tentative():
    tracker = Tracker(min_hits=2)
    assert _frame(tracker, [(0, 0, 0.9, 1, 0.0, 0.0)]) == {}  # tentative
    assert len(tracker.tracks) == 1 and tracker.tracks[0].track_id == -1
    assert _frame(tracker, [(0, 0, 0.3, 1, 0.0, 0.0)]) == {}  # a low score cannot confirm it
    assert tracker.tracks == []  # a tentative track that misses a frame is dropped
    assert tracker.finished == []  # and it is never a finished (confirmed) track


def test_max_age():
    # max_age=3, confirmed in frames 1-2 (last match at 2).
    def start():
        tr = Tracker(min_hits=2, max_age=3)
        for f in (1, 2):
            _frame(tr, [(0, 0, 0.9, 1, 0.0, 0.0)], frame=f)
        return tr

    # Missed frames 3 and 4 (2 < 3): matched again in frame 5 with the same id.
    tr = start()
    for f in (3, 4):
        assert _frame(tr, [], frame=f) == {}
    assert list(_frame(tr, [(0, 0, 0.9, 1, 0.0, 0.0)], frame=5)) == [1]
    # Missed frames 3, 4, 5: ended in frame 5 (5 - 2 = 3 = max_age); the object seen again is a new track.
    tr = start()
    for f in (3, 4, 5):
        _frame(tr, [], frame=f)
    assert tr.tracks == []
    (s,) = tr.finished
    assert (s.track_id, s.first_frame, s.last_frame, s.hits, s.label) == (1, 1, 2, 2, 1)
    assert _frame(tr, [(0, 0, 0.9, 1, 0.0, 0.0)], frame=6) == {}
    assert list(_frame(tr, [(0, 0, 0.9, 1, 0.0, 0.0)], frame=7)) == [2]
    # Skipped frame numbers count as missed frames: last match at 2, next call at frame 5.
    tr = start()
    _frame(tr, [], frame=5)
    assert tr.tracks == [] and len(tr.finished) == 1


def test_class_vote_weighted_by_score():
    # Labels 1, 1, 1, 2, 2 with scores 0.5, 0.5, 0.5, 0.9, 0.9. Votes after each frame:
    # {1: 0.5} (tentative), {1: 1.0} -> 1, {1: 1.5} -> 1, {1: 1.5, 2: 0.9} -> 1, {1: 1.5, 2: 1.8} -> 2
    # (the count majority is 1, the score-weighted one 2).
    tracker = Tracker(high_thresh=0.5, min_hits=2)
    got = []
    for label, score in [(1, 0.5), (1, 0.5), (1, 0.5), (2, 0.9), (2, 0.9)]:
        out = _frame(tracker, [(0, 0, score, label, 0.0, 0.0)])
        got += [v[0] for v in out.values()]
    assert got == [1, 1, 1, 2]
    assert tracker.tracks[0].label_votes == pytest.approx({1: 1.5, 2: 1.8})
    # A tie goes to the label seen first: 3 (0.6) then 4 (0.6) -> 3.
    tracker = Tracker(min_hits=1)
    _frame(tracker, [(0, 0, 0.6, 3, 0.0, 0.0)])
    assert _frame(tracker, [(0, 0, 0.6, 4, 0.0, 0.0)])[1][0] == 3


def test_memory_bounds():
    tracker = Tracker(min_hits=1, max_age=1, max_history=5, max_finished=2)
    for f in range(1, 51):
        _frame(tracker, [(0, 0, 0.9, 1, 0.0, 0.0)], frame=f)
    (s,) = tracker.tracks
    assert s.history.shape == (5, 3)
    assert s.history[:, 0].tolist() == [46, 47, 48, 49, 50]
    # Four more short tracks, each ended by the next frame's miss (max_age=1): the finished queue keeps 2.
    for k, f in enumerate(range(60, 68, 2)):
        _frame(tracker, [(0, 0, 0.9, 1, 100.0 * (k + 1), 0.0)], frame=f)
        _frame(tracker, [], frame=f + 1)
    assert [s.track_id for s in tracker.finished] == [4, 5]
    assert tracker.num_dropped == 3  # ids 1, 2, 3 went out of the queue
    assert [s.track_id for s in tracker.pop_finished()] == [4, 5]
    assert tracker.finished == [] and tracker.summaries() == []


def test_max_tracks_keeps_highest_scores():
    tracker = Tracker(min_hits=1, max_tracks=3)
    # five objects 10 m apart on the sea and 20 px apart in the image (disjoint 10 px boxes: no duplicates)
    objs = [(20.0 * k, 0, s, 1, 10.0 * k, 0.0) for k, s in enumerate([0.6, 0.9, 0.7, 0.95, 0.55])]
    out = _frame(tracker, objs)
    assert sorted(round(v[2], 2) for v in out.values()) == [0.7, 0.9, 0.95]
    assert len(tracker.tracks) == 3


def test_empty_frames_and_coasting():
    tracker = Tracker(min_hits=2)
    for t in range(5):  # moving +1 m/frame east
        _frame(tracker, [(0, 0, 0.9, 1, float(t), 0.0)])
    for empty in (torch.zeros(0, 4), np.zeros((0, 4)), []):
        out = tracker.update(empty, [], [], positions=None)
        assert out["boxes"].shape == (0, 4) and out["track_ids"].shape == (0,)
        assert out["positions"].shape == (0, 2) and out["labels"].dtype == torch.int64
    # Three empty frames (6, 7, 8): the prediction moved on with the velocity, to about x = 7.
    assert tracker.tracks[0].position[0] == pytest.approx(7.0, abs=0.3)
    assert list(_frame(tracker, [(0, 0, 0.9, 1, 8.0, 0.0)])) == [1]
    # An empty first frame is fine too.
    tr = Tracker()
    assert tr.update(np.zeros((0, 4)), np.zeros(0), np.zeros(0))["scores"].shape == (0,)
    assert tr.mode is None and tr.frame == 1


def test_output_types():
    tracker = Tracker(min_hits=1)
    out = tracker.update(torch.tensor([[0.0, 0.0, 10.0, 10.0]], dtype=torch.float64), torch.tensor([0.9]),
                         torch.tensor([2]))
    assert out["boxes"].dtype == torch.float64 and out["track_ids"].tolist() == [1]
    assert out["positions"].tolist() == [[5.0, 5.0]]  # pixel mode: the box centre
    out = tracker.update(np.array([[1.0, 0.0, 11.0, 10.0]]), np.array([0.9]), np.array([2.0]))
    assert out["boxes"].dtype == torch.float32 and out["boxes"].tolist() == [[1.0, 0.0, 11.0, 10.0]]


# ----------------------------------------------------------------------------------------------------------------
# Input checks
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(high_thresh=0.3, low_thresh=0.4), r"low_thresh: expected low_thresh <= high_thresh = 0.3, got 0.4"),
        (dict(min_hits=0), "min_hits: expected a positive integer, got 0"),
        (dict(max_age=1.5), "max_age: expected a positive integer"),
        (dict(gate_m=-1.0), "gate_m: expected a positive number"),
        (dict(max_history=0), "max_history"),
        (dict(space="image"), "space: expected one of"),
        (dict(noise_ground=(1, 2, 3)), "noise_ground: expected a MotionNoise"),
        (dict(high_thresh=float("nan")), "high_thresh: expected a finite number"),
    ],
)
def test_constructor_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Tracker(**kwargs)


def test_update_errors():
    tr = Tracker()
    b = np.array([[0.0, 0.0, 10.0, 10.0]])
    with pytest.raises(ValueError, match=r"boxes: expected shape \(N, 4\), got \(1, 5\)"):
        tr.update(np.zeros((1, 5)), [0.9], [1])
    with pytest.raises(ValueError, match=r"scores: expected shape \(1,\) like boxes, got \(2,\)"):
        tr.update(b, [0.9, 0.8], [1])
    with pytest.raises(ValueError, match=r"labels: expected shape \(1,\)"):
        tr.update(b, [0.9], [1, 2])
    with pytest.raises(ValueError, match="labels: expected integer class ids"):
        tr.update(b, [0.9], [1.5])
    with pytest.raises(ValueError, match=r"boxes: expected x2 >= x1 and y2 >= y1, got row 0"):
        tr.update(np.array([[10.0, 0.0, 0.0, 10.0]]), [0.9], [1])
    with pytest.raises(ValueError, match="boxes: expected finite values"):
        tr.update(np.array([[np.nan, 0.0, 0.0, 10.0]]), [0.9], [1])
    with pytest.raises(ValueError, match=r"positions: expected shape \(1, 2\)"):
        tr.update(b, [0.9], [1], positions=np.zeros((1, 3)))
    with pytest.raises(ValueError, match="frame: expected an integer"):
        tr.update(b, [0.9], [1], frame=1.0)
    # Ground mode requires positions once chosen; frames must increase.
    tr.update(b, [0.9], [1], positions=[[0.0, 0.0]], frame=3)
    with pytest.raises(ValueError, match="frame: expected a frame after 3, got 3"):
        tr.update(b, [0.9], [1], positions=[[0.0, 0.0]], frame=3)
    with pytest.raises(ValueError, match="positions: expected .* ground mode"):
        tr.update(b, [0.9], [1])
    # Auto mode that chose pixels refuses positions later; space="pixel" ignores them.
    tr = Tracker()
    tr.update(b, [0.9], [1])
    with pytest.raises(ValueError, match="positions: expected None"):
        tr.update(b, [0.9], [1], positions=[[0.0, 0.0]])
    tr = Tracker(space="pixel", min_hits=1)
    out = tr.update(b, [0.9], [1], positions=[[1000.0, 1000.0]])
    assert out["positions"].tolist() == [[5.0, 5.0]]

