"""Tests of maritime_sod.tracking's association rules: ByteTrack's stage order (confirmed tracks first, low-score
detections only for tracks matched in the previous frame, tentative tracks last), duplicate boxes that start no
track, the box-size term of the cost, and re-identification after missed frames. Expected values by hand."""
import numpy as np
import pytest

from maritime_sod.eval.mot import evaluate_mot
from maritime_sod.tracking import Tracker


def _sq(cx, cy, size=10.0):
    return [cx - size / 2, cy - size / 2, cx + size / 2, cy + size / 2]


def _step(tracker, dets, frame=None):
    """dets: list of (box, score, east, north); ground mode. Returns {track_id: (box, score)}."""
    boxes = np.array([d[0] for d in dets], dtype=np.float64).reshape(-1, 4)
    scores = np.array([d[1] for d in dets], dtype=np.float64)
    pos = np.array([d[2:4] for d in dets], dtype=np.float64).reshape(-1, 2)
    out = tracker.update(boxes, scores, np.ones(len(dets), np.int64), positions=pos, frame=frame)
    return {int(i): (b, float(s)) for i, b, s in zip(out["track_ids"], out["boxes"].tolist(), out["scores"])}


def _confirmed(tracker, box=None, east=0.0, frames=(1, 2)):
    """A track confirmed (id 1, min_hits=2) by high-score detections at (east, 0) in `frames`."""
    for f in frames:
        _step(tracker, [(box or _sq(100, 100), 0.9, east, 0.0)], frame=f)
    return tracker


# ----------------------------------------------------------------------------------------------------------------
# Missed frames, low-score detections
# ----------------------------------------------------------------------------------------------------------------
def test_track_missing_three_frames_keeps_its_id():
    # Last matched in frame 2, max_age=4: ended in frame 2 + 4 = 6 unless matched there. Frames 3, 4, 5 have no
    # detection; frame 6 brings the object back 0.2 m away (inside the 3 m gate): same id, third hit.
    tr = _confirmed(Tracker(min_hits=2, max_age=4))
    for f in (3, 4, 5):
        assert _step(tr, [], frame=f) == {}
    assert list(_step(tr, [(_sq(100, 100), 0.9, 0.2, 0.0)], frame=6)) == [1]
    (s,) = tr.tracks
    assert (s.track_id, s.hits, s.last_frame) == (1, 3, 6)


def test_low_score_continues_a_tracked_track_but_not_a_coasting_one():
    tr = _confirmed(Tracker(high_thresh=0.5, low_thresh=0.1, min_hits=2, max_age=10))
    # Frame 3: matched in frame 2, so a low-score (0.3) detection continues it.
    assert _step(tr, [(_sq(100, 100), 0.3, 0.0, 0.0)], frame=3) == {1: (_sq(100, 100), pytest.approx(0.3))}
    # Frame 4 empty: the track coasts. Frame 5: a low-score detection on it is not taken (the track missed frame 4)
    # and does not start a track either.
    assert _step(tr, [], frame=4) == {}
    assert _step(tr, [(_sq(100, 100), 0.3, 0.0, 0.0)], frame=5) == {}
    assert [(s.track_id, s.hits, s.last_frame) for s in tr.tracks] == [(1, 3, 3)]
    # Frame 6: a high-score detection picks it up again; frame 7: then a low-score one continues it.
    assert list(_step(tr, [(_sq(100, 100), 0.9, 0.0, 0.0)], frame=6)) == [1]
    assert _step(tr, [(_sq(100, 100), 0.3, 0.0, 0.0)], frame=7)[1][1] == pytest.approx(0.3)
    assert tr.tracks[0].hits == 5


def test_low_score_detections_alone_never_start_a_track():
    tr = Tracker(high_thresh=0.5, low_thresh=0.1, min_hits=1)
    for f in range(1, 6):
        assert _step(tr, [(_sq(100, 100), 0.45, 0.0, 0.0)], frame=f) == {}
    assert tr.tracks == [] and tr.summaries() == []


# ----------------------------------------------------------------------------------------------------------------
# Stage order: confirmed tracks before tentative ones
# ----------------------------------------------------------------------------------------------------------------
def test_confirmed_track_takes_the_detection_before_a_tentative_one():
    tr = _confirmed(Tracker(min_hits=2, max_age=10))  # id 1 at (0, 0)
    # Frame 3: the object at (0, 0) and a new detection X at (1, 0) m (another pixel place): X starts a
    # tentative track.
    assert list(_step(tr, [(_sq(100, 100), 0.9, 0.0, 0.0), (_sq(300, 100), 0.9, 1.0, 0.0)], frame=3)) == [1]
    assert [s.track_id for s in tr.tracks] == [1, -1]
    # Frame 4: one detection at (0.8, 0): 0.8 m from the confirmed track, 0.2 m from the tentative one. A joint
    # assignment would give it to the tentative track (and end id 1's run); the confirmed track goes first and
    # keeps it, the tentative track misses the frame and is dropped.
    assert list(_step(tr, [(_sq(100, 100), 0.9, 0.8, 0.0)], frame=4)) == [1]
    assert [(s.track_id, s.hits) for s in tr.tracks] == [(1, 4)]
    assert tr.finished == []


# ----------------------------------------------------------------------------------------------------------------
# Duplicate boxes
# ----------------------------------------------------------------------------------------------------------------
def test_box_over_a_matched_box_does_not_start_a_track():
    # Track on [0, 0, 10, 10] (area 100). [5, 0, 25, 20] meets it in [5, 0, 10, 10]: 50 = 0.5 of the smaller box,
    # at birth_overlap=0.5 a duplicate; [6, 0, 26, 20] meets it in 4 x 10 = 40 = 0.4: a new track.
    def frame3(dup_box, birth_overlap=0.5):
        tr = _confirmed(Tracker(min_hits=2, birth_overlap=birth_overlap), box=[0, 0, 10, 10])
        out = _step(tr, [([0, 0, 10, 10], 0.9, 0.0, 0.0), (dup_box, 0.8, 0.3, 0.0)], frame=3)
        assert list(out) == [1] and out[1][0] == [0, 0, 10, 10]
        return len(tr.tracks)

    assert frame3([5, 0, 25, 20]) == 1
    assert frame3([6, 0, 26, 20]) == 2
    assert frame3([5, 0, 25, 20], birth_overlap=None) == 2


def test_overlapping_new_boxes_start_one_track_the_highest_score():
    # Frame 1, no tracks: [0, 0, 10, 10] (0.8) and [2, 2, 12, 12] (0.9) meet in 8 x 8 = 64 = 0.64 of either.
    tr = Tracker(min_hits=1)
    out = _step(tr, [([0, 0, 10, 10], 0.8, 0.0, 0.0), ([2, 2, 12, 12], 0.9, 0.1, 0.1)])
    assert out == {1: ([2, 2, 12, 12], pytest.approx(0.9))}
    assert len(tr.tracks) == 1
    tr = Tracker(min_hits=1, birth_overlap=0.7)  # 0.64 < 0.7: two objects
    assert len(_step(tr, [([0, 0, 10, 10], 0.8, 0.0, 0.0), ([2, 2, 12, 12], 0.9, 0.1, 0.1)])) == 2


def test_duplicate_boxes_end_to_end_mot():
    # One object moving 5 px a frame over 10 frames (pixel mode); each frame the detector gives its tight 10 px
    # box (0.9) and a concentric 20 px box (0.8), IoU 100 / 400 = 0.25 with the ground truth.
    def run(**kw):
        tr = Tracker(min_hits=2, **kw)
        gt, hyp = [], []
        for f in range(1, 11):
            tight, big = _sq(50 + 5 * f, 80), _sq(50 + 5 * f, 80, 20.0)
            gt.append([f, 1, *tight])
            out = tr.update(np.array([tight, big]), np.array([0.9, 0.8]), np.array([1, 1]), frame=f)
            hyp += [[f, i, *b] for i, b in zip(out["track_ids"].tolist(), out["boxes"].tolist())]
        return evaluate_mot(gt, hyp)

    # The 20 px box covers the tight one entirely (1.0 of the smaller box): one track, frames 2-10 matched:
    # IDTP 9, IDFP 0, IDFN 1, IDF1 = 18 / 19.
    m = run()
    assert m["num_unique_predictions"] == 1 and m["IDF1"] == pytest.approx(18 / 19) and m["num_switches"] == 0
    # Without the check, the 20 px boxes make a second track whose 9 rows are all false: IDTP 9, IDFP 9,
    # IDFN 1, IDF1 = 18 / 28.
    m = run(birth_overlap=None)
    assert m["num_unique_predictions"] == 2 and m["IDF1"] == pytest.approx(18 / 28)


# ----------------------------------------------------------------------------------------------------------------
# Box size
# ----------------------------------------------------------------------------------------------------------------
def test_smoothed_box_size():
    # sqrt(w h): 10, then 20 -> 10 + 0.3 (20 - 10) = 13, then 10 x 40 (20) -> 13 + 0.3 (20 - 13) = 15.1.
    tr = Tracker(min_hits=1)
    sizes = []
    for f, box in enumerate([[0, 0, 10, 10], [0, 0, 20, 20], [0, 0, 10, 40]], start=1):
        _step(tr, [(box, 0.9, 0.0, 0.0)], frame=f)
        sizes.append(tr.tracks[0].size)
    assert sizes == pytest.approx([10.0, 13.0, 15.1])


def test_output_box_is_the_detection_centre_with_the_smoothed_width_and_height():
    # One track (min_hits 1), detections centred at (100 + f, 50): widths 10, 10, 20, 10 and heights 10, 10, 10,
    # 30. With weight 0.3 for the newest box: width 10, 10, 10 + 0.3 * 10 = 13, 13 - 0.3 * 3 = 12.1; height 10,
    # 10, 10, 10 + 0.3 * 20 = 16.
    def box(f, w, h):
        cx, cy = 100.0 + f, 50.0
        return [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]

    sizes = [(10, 10), (10, 10), (20, 10), (10, 30)]
    expected = [(10, 10), (10, 10), (13, 10), (12.1, 16)]
    for smoothing, want in ((0.3, expected), (1.0, sizes)):
        tr = Tracker(min_hits=1, space="pixel", box_smoothing=smoothing)
        for f, ((w, h), (ew, eh)) in enumerate(zip(sizes, want)):
            out = tr.update(np.array([box(f, w, h)]), np.array([0.9]), np.array([1]))
            assert out["track_ids"].tolist() == [1]
            assert out["boxes"][0].tolist() == pytest.approx(box(f, ew, eh), abs=1e-4)
        assert tr.tracks[0].box.tolist() == pytest.approx(box(3, *want[-1]), abs=1e-4)


@pytest.mark.parametrize("size_weight, expected", [(0.5, "far"), (0.0, "near")])
def test_size_term_picks_the_box_of_the_track_size(size_weight, expected):
    # A 10 px track at (0, 0) m. Two detections inside its gate: "near" 0.5 m away with a 30 px box, "far"
    # 1.0 m away with a 10 px box. Costs (gate_m 3): near 0.5 + 0.5 * 3 * ln 3 = 2.15, far 1.0 + 0 = 1.0; with
    # size_weight=0 just the distances, 0.5 < 1.0.
    tr = _confirmed(Tracker(min_hits=2, size_weight=size_weight, box_smoothing=1.0), box=_sq(100, 100))
    boxes = {"near": _sq(100, 400, 30.0), "far": _sq(400, 100)}
    out = _step(tr, [(boxes["near"], 0.9, 0.5, 0.0), (boxes["far"], 0.9, -1.0, 0.0)], frame=3)
    assert out[1][0] == boxes[expected]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(birth_overlap=0), r"birth_overlap: expected None or a number in \(0.0, 1.0\], got 0"),
        (dict(birth_overlap=1.5), r"birth_overlap: expected None or a number in \(0.0, 1.0\], got 1.5"),
        (dict(size_weight=-1), "size_weight: expected a finite number >= 0, got -1"),
        (dict(size_weight=float("nan")), "size_weight: expected a finite number >= 0"),
        (dict(box_smoothing=0), r"box_smoothing: expected a number in \(0, 1\], got 0"),
        (dict(box_smoothing=1.5), r"box_smoothing: expected a number in \(0, 1\], got 1.5"),
    ],
)
def test_new_option_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Tracker(**kwargs)


# ----------------------------------------------------------------------------------------------------------------
# Assignment rule: a missed object in a crowd
# ----------------------------------------------------------------------------------------------------------------
def _row_of_three(assignment):
    """Objects A, B, C at east 0, 2.5, 5 m (pixel x 100, 200, 300), confirmed in frames 1-2; frame 3 misses A and
    brings a new object D at 7.5 m (x 400). Returns {track id: box centre x} of frames 2 and 3."""
    tr = Tracker(min_hits=2, max_age=10, assignment=assignment)
    objs = [(_sq(100 * (k + 1), 100), 0.9, 2.5 * k, 0.0) for k in range(3)]
    _step(tr, objs, frame=1)
    before = {i: (b[0] + b[2]) / 2 for i, (b, _) in _step(tr, objs, frame=2).items()}
    after = {i: (b[0] + b[2]) / 2 for i, (b, _) in _step(tr, objs[1:] + [(_sq(400, 100), 0.9, 7.5, 0.0)],
                                                         frame=3).items()}
    return before, after


def test_cost_limited_assignment_keeps_identities_when_a_neighbour_is_missed():
    # Every neighbour is 2.5 m away, inside the 3 m gate. Matching B's and C's tracks to their own detections
    # (distance 0) has margins 2 L against 3 (L - 2.5) for the chain A->b, B->c, C->d, with L <= 6 m (the gate's
    # cap, 2 gate_m): the chain loses, A's track coasts, D gets a tentative track of its own.
    before, after = _row_of_three("cost_limited")
    assert sorted(before.values()) == [100, 200, 300]
    ids = {x: i for i, x in before.items()}
    assert after == {ids[200]: 200, ids[300]: 300}


def test_max_matches_assignment_shifts_identities_along_the_chain():
    # The rule before 2026-12-24: three pairs beat two, so every identity moves one object along.
    before, after = _row_of_three("max_matches")
    ids = {x: i for i, x in before.items()}
    assert after == {ids[100]: 200, ids[200]: 300, ids[300]: 400}


def test_assignment_must_be_a_known_rule():
    with pytest.raises(ValueError, match=r"assignment: expected one of \['cost_limited', 'max_matches'\], got 'x'"):
        Tracker(assignment="x")
