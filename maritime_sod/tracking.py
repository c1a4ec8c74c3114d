"""Multi-object tracking of small objects seen from a drone (ByteTrack-style two-threshold association).

How it works
------------
Each call of `Tracker.update` handles one frame:

1. Every active track is predicted to the frame with a constant-velocity Kalman filter (`cv_predict`).
2. Stage 1: detections with `score >= high_thresh` are matched to the confirmed tracks (those matched in the
   previous frame and the coasting ones) by minimum-cost assignment (`linear_assignment`) inside a gate.
3. Stage 2 (the ByteTrack idea): confirmed tracks left unmatched that were matched in the previous `update`
   (ByteTrack's "tracked" state) are matched to the low-score detections (`low_thresh <= score < high_thresh`)
   with the same gate. A low-score detection can continue a track but never starts one, confirms a tentative
   one, nor picks up a coasting one (with many weak clutter detections a frame, a coasting track's widening
   gate would otherwise land on noise). Detections below `low_thresh` are dropped.
4. Stage 3: tentative tracks are matched to the high-score detections still free, after the confirmed tracks
   (so a new track on a second box of a tracked object cannot take that object's detection).
5. Matched tracks are corrected with their detection (`cv_update`); unmatched high-score detections start
   tentative tracks, highest scores first, except duplicates: a detection whose box and the box of a detection
   matched in this frame, or of a higher-scoring one starting a track in this frame, intersect in at least
   `birth_overlap` of the smaller box's area (a second, differently sized box on one object, which NMS at
   IoU 0.5 keeps when the object is a few pixels wide: a 10 px box inside a 16 px one has IoU 0.39). A
   tentative track is confirmed (and gets its id, ids count 1, 2, ... in confirmation order) once it has been
   matched in `min_hits` consecutive frames (the frame that started it included); it is dropped as soon as it
   misses a frame before that. A confirmed track is ended in the frame that makes `max_age` consecutive frames
   without a match (so it can be matched again after up to `max_age - 1` missed frames: last matched in frame
   f, it is ended in frame f + max_age unless matched there).

Association space
-----------------
Ground mode: the caller gives each detection's position on the sea plane, `positions (N, 2)` east, north in
metres (for instance from the camera pose). Tracking there removes the drone's own motion (a hovering or
turning drone moves every object in the image). Cost = Euclidean distance in metres; a track and a detection
may be matched when the distance is below `gate_m + 3 sigma` (sigma: the track's predicted position standard
deviation per axis), at most `2 * gate_m`.

Pixel mode (no positions): box centres in pixels. IoU fails for small fast objects (a 10 px object moving
15 px a frame has IoU 0 with its previous box), so the cost is the centre distance divided by the track's box
size s = sqrt(w h) (floored at 2 px), and the gate, in pixels, is `max(gate_px, gate_rel * s) + 3 sigma`, at
most twice the first term.

Box size. Each track keeps a smoothed size of its boxes, s_t = sqrt(w h) in pixels (an exponential average,
weight `_SIZE_SMOOTHING` for the newest box), and the cost of a pair adds `size_weight * base * |ln(s_d / s_t)|`
(s_d the detection's box size, base the track's base gate: `gate_m`, or `max(gate_px, gate_rel * s)` pixels):
with `size_weight=0.5` a box twice or half the track's size costs 0.35 base gates more than one of its size. It
only ranks the candidates inside the gate (the gate is the distance alone), so of two boxes on one object the
track keeps the one of its usual size. In ground mode the sizes are pixels too: they change slowly with the
altitude (1 % a frame for a 10 m/s descent at 100 m and 10 fps).

Output boxes. As SORT and ByteTrack report their filtered box rather than the raw detection, a track's box in
`update`'s output is centred on the matched detection with the track's smoothed width and height: an exponential
average of its detections' widths and heights, weight `box_smoothing` for the newest (1: the detection's box as
is). A detector that boxes a 10 px swimmer at 10 px in most frames and at 20 px (head and wake) in a few gives a
track whose box stays near 10 px, so the box still overlaps the object at IoU >= 0.5 where the raw one did not.
The smoothed size follows a real change of size (the descent, a turning boat) with a lag of a few frames.

The mode is fixed by `space` ("ground" / "pixel"), or, with `space="auto"`, by the first frame that has
detections: ground when it gives `positions`. In ground mode every frame with detections must give positions;
in auto mode a frame that gives positions after pixel mode was chosen is an error (a mixed sequence would
compare metres with pixels); with `space="pixel"` positions are accepted and ignored.

Motion model
------------
Per track the state is (x, y, vx, vy) in the association space, velocities per frame. The process noise is
white acceleration, isotropic, and the measurement is the position with isotropic noise, so the x and y
covariances stay equal and uncorrelated: each track's covariance is stored as the three numbers of one axis
(p_pp, p_pv, p_vv), and predict/update are closed-form numpy expressions batched over tracks. Noise levels
are `MotionNoise` values: metres in ground mode (`GROUND_NOISE`), box sizes in pixel mode (`PIXEL_NOISE`).

Assignment
----------
`linear_assignment` finds the minimum-cost matching over the negative entries of a cost matrix (the Hungarian
algorithm, shortest augmenting paths with potentials, on each connected component of the candidate pairs;
isolated pairs are matched directly). No scipy needed. Candidates are the pairs inside their gate; two rules
(`Tracker(assignment=...)`):

* "cost_limited" (the default, the cost-limited assignment of lapjv as ByteTrack uses it): the matrix is
  `cost - L`, L the track's gate in cost units (`gate / scale`), so the assignment maximises the summed margins
  `L - cost` of its pairs: a pair near the edge of the gate adds little, and a pair whose size term takes its cost
  past L is not matched. A track whose object was missed in this frame does not take a neighbour's detection to
  let that neighbour take a third one: in a crowd that chain would swap every identity along it.
* "max_matches" (before 2026-12-24): `cost - G` with G a constant above every candidate's cost, so it matches as
  many gated pairs as it can and only then minimises their summed cost; in a crowd with a missed detection it
  shifts identities along such chains.

Chosen with `python -m benchmarks.bench_tracker` (simulated scenes, 300 frames; "ID purity" there, the share of
tracked rows on their track's own object, max_matches -> cost_limited): crowded into 40 m x 40 m with 10 clutter
detections a frame, 10 objects 0.881 -> 0.922 (ground mode) and 0.859 -> 0.896 (pixel mode), 50 objects 0.710 ->
0.805 and 0.638 -> 0.703, 200 objects 0.328 -> 0.445 and 0.285 -> 0.358; spread over 1 km x 1 km the same within
0.005 (200 objects: 0.999 -> 0.994, 0.993 -> 0.989). On the validation and test sweep flights (objects 100s of
metres apart: `python -m benchmarks.descent --scenario sweep --seed 1`, and `--seed 0`) every MOT figure is
the same under both rules (README, sweep paragraph).

Memory
------
Each track keeps at most `max_history` points (frame, x, y) of its filtered position. Ended confirmed tracks
become `TrackState` summaries in `Tracker.finished`, a queue of at most `max_finished` items (older ones are
dropped and counted in `Tracker.num_dropped`); `Tracker.pop_finished` hands them over and empties the queue, so
memory stays bounded on long videos. At most `max_tracks` tracks are active (new tracks beyond that are not
started, highest scores first).

Cost
----
One host copy of the inputs per frame, then numpy on arrays of the active tracks plus a Python loop over the
matched tracks for their bookkeeping. `python -m benchmarks.bench_tracker` measures `update` on simulated scenes
(`benchmarks/results/bench_tracker.json`, README "Tracker cost"): on one core of the project's CPU, during a slow
spell of that machine (its 4K float resize took 280 ms against its usual 75 ms), the median per frame was 1.4-1.6 ms
with 10 objects spread over 1 km x 1 km (2.0-2.3 ms crowded), 1.8-2.0 ms with 50 spread out, 5-7 ms with 50 crowded
into 40 m x 40 m with 10 clutter detections a frame (large assignment components) and 5.4-5.9 ms with 200 spread
out.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Deque, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch import Tensor

from .validation import check_choice, check_int, check_number

__all__ = [
    "MotionNoise",
    "GROUND_NOISE",
    "PIXEL_NOISE",
    "TrackState",
    "Tracker",
    "cv_predict",
    "cv_update",
    "linear_assignment",
    "ASSIGNMENTS",
]

ArrayLike = Union[Tensor, np.ndarray, Sequence]

#: Standard deviations of the gate: a detection within 3 sigma of the predicted position is not cut by the gate.
_GATE_SIGMAS = 3.0
#: The uncertainty term at most doubles the base gate (a coasting track's gate stops growing there).
_GATE_MAX_FACTOR = 2.0
#: Smallest box size (sqrt(w h), pixels) used to scale pixel-mode distances and noise.
_MIN_SIZE_PX = 2.0
#: Weight of the newest box in a track's smoothed box size (an exponential moving average).
_SIZE_SMOOTHING = 0.3
#: Allowed values of `Tracker(space=...)`.
_SPACES = ("auto", "ground", "pixel")
#: Allowed values of `Tracker(assignment=...)` (module docstring, "Assignment"); the first is the default.
ASSIGNMENTS = ("cost_limited", "max_matches")


# --------------------------------------------------------------------------------------------------------------
# Motion model
# --------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MotionNoise:
    """Noise of the constant-velocity model, in the association unit (metres, or box sizes in pixel mode).

    Attributes:
        measurement_std: standard deviation of a detection's position, per axis.
        velocity_std: standard deviation of a new track's (unknown, zero-mean) velocity, per frame.
        acceleration_std: standard deviation of the white acceleration noise, per frame squared.
    """

    measurement_std: float
    velocity_std: float
    acceleration_std: float

    def __post_init__(self) -> None:
        for name in ("measurement_std", "velocity_std", "acceleration_std"):
            check_number(name, getattr(self, name), 0.0, low_open=True, what="a positive number")


#: Ground mode defaults, metres: 0.5 m position noise, up to a few m/frame unknown velocity of a new track.
GROUND_NOISE = MotionNoise(measurement_std=0.5, velocity_std=1.0, acceleration_std=0.1)
#: Pixel mode defaults, in box sizes s = sqrt(w h): a new track may move about one box size a frame.
PIXEL_NOISE = MotionNoise(measurement_std=0.1, velocity_std=1.0, acceleration_std=0.1)


def cv_predict(mean: np.ndarray, cov: np.ndarray, dt: float, accel_std: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Constant-velocity Kalman prediction, batched over tracks (isotropic: one axis's covariance per track).

    Args:
        mean (ndarray[T, 4]): x, y, vx, vy (velocities per frame).
        cov (ndarray[T, 3]): p_pp, p_pv, p_vv, the covariance of (position, velocity) along either axis.
        dt: frames to predict (> 0).
        accel_std (ndarray[T] or float): white acceleration noise standard deviation per track.

    Returns:
        (ndarray[T, 4], ndarray[T, 3]): new arrays; x += dt vx, and P = F P F^T + Q with
        Q = a^2 [[dt^3 / 3, dt^2 / 2], [dt^2 / 2, dt]].
    """
    q = np.asarray(accel_std, dtype=np.float64) ** 2
    new_mean = mean.copy()
    new_mean[:, :2] += dt * mean[:, 2:]
    ppp, ppv, pvv = cov[:, 0], cov[:, 1], cov[:, 2]
    new_cov = np.empty_like(cov)
    new_cov[:, 0] = ppp + 2.0 * dt * ppv + dt * dt * pvv + q * dt ** 3 / 3.0
    new_cov[:, 1] = ppv + dt * pvv + q * dt * dt / 2.0
    new_cov[:, 2] = pvv + q * dt
    return new_mean, new_cov


def cv_update(
    mean: np.ndarray, cov: np.ndarray, z: np.ndarray, meas_std: np.ndarray
) -> Tuple[np.ndarray, np.ndarray]:
    """Kalman correction with a position measurement, batched over tracks.

    Args:
        mean (ndarray[T, 4]): predicted x, y, vx, vy.
        cov (ndarray[T, 3]): predicted p_pp, p_pv, p_vv.
        z (ndarray[T, 2]): measured x, y.
        meas_std (ndarray[T] or float): measurement standard deviation per axis.

    Returns:
        (ndarray[T, 4], ndarray[T, 3]): corrected mean and covariance (new arrays).
    """
    r = np.asarray(meas_std, dtype=np.float64) ** 2
    ppp, ppv, pvv = cov[:, 0], cov[:, 1], cov[:, 2]
    s = ppp + r
    kp = ppp / s
    kv = ppv / s
    innov = z - mean[:, :2]
    new_mean = mean.copy()
    new_mean[:, :2] += kp[:, None] * innov
    new_mean[:, 2:] += kv[:, None] * innov
    new_cov = np.empty_like(cov)
    new_cov[:, 0] = (1.0 - kp) * ppp
    new_cov[:, 1] = (1.0 - kp) * ppv
    new_cov[:, 2] = pvv - kv * ppv
    return new_mean, new_cov


# --------------------------------------------------------------------------------------------------------------
# Assignment
# --------------------------------------------------------------------------------------------------------------
def _hungarian(a: np.ndarray) -> np.ndarray:
    """Minimum-cost full assignment of the rows of a finite (n, m) matrix, n <= m.

    Shortest augmenting paths with row/column potentials (the O(n^2 m) Hungarian algorithm), with the inner
    loop over columns vectorised. Returns col (ndarray[n] int): the column of each row.
    """
    n, m = a.shape
    u = np.zeros(n + 1)
    v = np.zeros(m + 1)
    p = np.zeros(m + 1, dtype=np.int64)  # p[j]: row (1-based) assigned to column j; 0 = free
    way = np.zeros(m + 1, dtype=np.int64)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = np.full(m + 1, np.inf)
        used = np.zeros(m + 1, dtype=bool)
        while True:
            used[j0] = True
            i0 = p[j0]
            free = ~used[1:]
            cur = a[i0 - 1] - u[i0] - v[1:]
            better = free & (cur < minv[1:])
            minv[1:][better] = cur[better]
            way[1:][better] = j0
            masked = np.where(free, minv[1:], np.inf)
            j1 = int(np.argmin(masked)) + 1
            delta = masked[j1 - 1]
            u[p[used]] += delta
            v[used] -= delta
            minv[1:][free] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while j0:
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
    col = np.empty(n, dtype=np.int64)
    assigned = np.flatnonzero(p[1:])
    col[p[1:][assigned] - 1] = assigned
    return col


def _assign_component(w: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Minimum-cost matching over the negative entries of a dense (r, c) matrix whose other entries are 0."""
    r, c = w.shape
    if r == 1:
        j = int(np.argmin(w[0]))
        return (np.zeros(1, np.int64), np.array([j])) if w[0, j] < 0 else (np.zeros(0, np.int64),) * 2
    if c == 1:
        i = int(np.argmin(w[:, 0]))
        return (np.array([i]), np.zeros(1, np.int64)) if w[i, 0] < 0 else (np.zeros(0, np.int64),) * 2
    # Entries are <= 0, so a full assignment of the smaller side restricted to its negative pairs is a
    # minimum-cost partial matching (any partial matching extends to a full one at no extra cost).
    if r <= c:
        rows = np.arange(r)
        cols = _hungarian(w)
    else:
        cols = np.arange(c)
        rows = _hungarian(w.T)
    keep = w[rows, cols] < 0
    return rows[keep], cols[keep]


def assign_sparse(
    rows: np.ndarray, cols: np.ndarray, weights: np.ndarray
) -> Tuple[np.ndarray, np.ndarray]:
    """Minimum-cost matching over candidate pairs (rows[k], cols[k]) with weights[k] < 0 (pairs unique).

    Pairs whose row and column have no other candidate are matched directly; the rest is split into
    connected components (union-find) and each component is solved densely.
    """
    if rows.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    rdeg = np.bincount(rows)
    cdeg = np.bincount(cols)
    isolated = (rdeg[rows] == 1) & (cdeg[cols] == 1)
    out_r = [rows[isolated]]
    out_c = [cols[isolated]]
    rest = ~isolated
    if rest.any():
        rr, cc, ww = rows[rest], cols[rest], weights[rest]
        ur, ri = np.unique(rr, return_inverse=True)
        uc, ci = np.unique(cc, return_inverse=True)
        nr = ur.size
        parent = list(range(nr + uc.size))

        def find(x: int) -> int:
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        for a, b in zip(ri.tolist(), (ci + nr).tolist()):
            fa, fb = find(a), find(b)
            if fa != fb:
                parent[fa] = fb
        roots = np.fromiter((find(a) for a in ri.tolist()), dtype=np.int64, count=ri.size)
        order = np.argsort(roots, kind="stable")
        bounds = np.flatnonzero(np.diff(roots[order])) + 1
        for part in np.split(order, bounds):
            pr, pc = ri[part], ci[part]
            lr, lri = np.unique(pr, return_inverse=True)
            lc, lci = np.unique(pc, return_inverse=True)
            dense = np.zeros((lr.size, lc.size))
            dense[lri, lci] = ww[part]
            mr, mc = _assign_component(dense)
            out_r.append(ur[lr[mr]])
            out_c.append(uc[lc[mc]])
    r = np.concatenate(out_r).astype(np.int64)
    c = np.concatenate(out_c).astype(np.int64)
    order = np.argsort(r, kind="stable")
    return r[order], c[order]


def linear_assignment(cost: ArrayLike) -> Tuple[np.ndarray, np.ndarray]:
    """Minimum-cost matching (one-to-one, not necessarily complete) over the negative entries of a cost matrix.

    Among all sets of pairs (i, j) with `cost[i, j] < 0`, each row and column used at most once, returns one
    whose total cost is smallest. Entries >= 0, +inf and NaN are never matched, so a gate is written as
    `cost = where(inside, d - limit, inf)` (the cost-limited assignment of lapjv / ByteTrack). For a plain
    rectangular assignment of finite costs subtract a constant above the largest cost.

    Exact (the Hungarian algorithm on each connected component of the candidate pairs), no scipy needed.

    Args:
        cost (ndarray[R, C]): pairwise costs (array-like; a Tensor is copied to the host).

    Returns:
        (ndarray[K] int64, ndarray[K] int64): matched row and column indices, sorted by row.
    """
    if isinstance(cost, Tensor):
        cost = cost.detach().cpu().numpy()
    a = np.asarray(cost, dtype=np.float64)
    if a.ndim != 2:
        raise ValueError(f"cost: expected a 2-D matrix, got shape {a.shape}")
    with np.errstate(invalid="ignore"):
        cand = a < 0
    if a.size == 0 or not cand.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if np.isneginf(a).any():
        raise ValueError("cost: expected no -inf entries, got at least one")
    r, c = np.nonzero(cand)
    return assign_sparse(r, c, a[r, c])


# --------------------------------------------------------------------------------------------------------------
# Tracks
# --------------------------------------------------------------------------------------------------------------
@dataclass
class TrackState:
    """A snapshot of one track (active ones from `Tracker.tracks`, ended ones from `Tracker.finished`).

    Attributes:
        track_id: id >= 1, given at confirmation; -1 while tentative.
        label: class, the score-weighted majority vote over the track's detections (ties: the label seen first).
        score: score of the last matched detection.
        best_score: highest score of its detections.
        first_frame / last_frame: frames of its first and last matched detection.
        hits: number of matched detections.
        box (ndarray[4]): the output box of the last match (x1, y1, x2, y2 in pixels): the matched detection's
            centre with the track's smoothed width and height (`Tracker(box_smoothing=...)`).
        position (ndarray[2]): filtered position in the association space (east, north metres in ground mode,
            box-centre pixels in pixel mode), at the last update.
        velocity (ndarray[2]): filtered velocity, same unit per frame.
        confirmed: whether the track is confirmed.
        history (ndarray[L, 3]): frame, x, y of the filtered position after each match, the last L <=
            `max_history` of them.
        label_votes: label -> summed detection score.
        size: smoothed box size sqrt(w h) in pixels (see "Box size" in the module docstring).
    """

    track_id: int
    label: int
    score: float
    best_score: float
    first_frame: int
    last_frame: int
    hits: int
    box: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    confirmed: bool
    history: np.ndarray
    label_votes: Dict[int, float] = field(default_factory=dict)
    size: float = 0.0


class _Track:
    """Bookkeeping of one active track (its filter state lives in the tracker's arrays)."""

    __slots__ = ("track_id", "votes", "label", "score", "best_score", "first_frame", "last_frame", "hits",
                 "confirmed", "history")

    def __init__(self, label: int, score: float, frame: int, max_history: int) -> None:
        self.track_id = -1
        self.votes: Dict[int, float] = {label: score}
        self.label = label
        self.score = score
        self.best_score = score
        self.first_frame = frame
        self.last_frame = frame
        self.hits = 1
        self.confirmed = False
        self.history: Deque[Tuple[int, float, float]] = deque(maxlen=max_history)

    def add(self, label: int, score: float, frame: int) -> None:
        self.votes[label] = self.votes.get(label, 0.0) + score
        if label != self.label:
            self.label = max(self.votes, key=self.votes.__getitem__)  # first maximum: the label seen first
        self.score = score
        if score > self.best_score:
            self.best_score = score
        self.last_frame = frame
        self.hits += 1


def _overlap_of_smaller(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection area over the smaller box's area of each pair: ndarray[A, 4], ndarray[B, 4] -> ndarray[A, B]
    (x1, y1, x2, y2 boxes; a zero-area box inside or on the edge of the other counts as covered, 1)."""
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(iw, 0.0, None) * np.clip(ih, 0.0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    smaller = np.minimum(area_a[:, None], area_b[None, :])
    inside = (iw >= 0) & (ih >= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(smaller > 0, inter / smaller, inside.astype(np.float64))


def _to_numpy(x: ArrayLike, name: str) -> np.ndarray:
    if isinstance(x, Tensor):
        x = x.detach().cpu().numpy()
    try:
        a = np.asarray(x)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: expected an array or Tensor, got {type(x).__name__}") from e
    if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise ValueError(f"{name}: expected numbers, got dtype {a.dtype}")
    return a


class Tracker:
    """Multi-object tracker for small objects seen from a drone (see the module docstring).

    Args:
        high_thresh: detections with `score >= high_thresh` are matched first and may start tracks.
        low_thresh: detections with `low_thresh <= score < high_thresh` may only continue confirmed tracks that
            were matched in the previous update; lower scores are ignored. Requires `low_thresh <= high_thresh`.
        min_hits: consecutive matched frames that confirm a track (1: confirmed at once).
        max_age: a confirmed track is ended when it has missed this many consecutive frames.
        gate_m: ground-mode base gate in metres (3 m suits swimmers and boats at video frame rates; the
            track's position uncertainty is added, up to twice this).
        gate_px: pixel-mode base gate floor in pixels.
        gate_rel: pixel-mode base gate in box sizes (the gate is max(gate_px, gate_rel * s) plus uncertainty).
        max_tracks: at most this many active tracks (tentative included).
        max_history: points of position history kept per track.
        max_finished: ended confirmed tracks kept in `finished` (older ones are dropped).
        space: "auto", "ground" or "pixel" (see the module docstring).
        noise_ground: motion noise in metres; None: `GROUND_NOISE`.
        noise_pixel: motion noise in box sizes; None: `PIXEL_NOISE`.
        birth_overlap: an unmatched high-score detection whose box overlaps a box matched in the same frame, or
            the box of a higher-scoring detection starting a track, by at least this share of the smaller box's
            area does not start a track (a duplicate box of one object); in (0, 1], None: every unmatched
            high-score detection starts one.
        size_weight: weight (>= 0) of the box-size term of the association cost, in base gates per unit of
            |ln(size ratio)|; 0: distance only.
        assignment: how the candidates inside their gates are matched (module docstring, "Assignment"):
            "cost_limited" (default; ByteTrack's cost-limited assignment) or "max_matches" (as many pairs as
            possible, then the smallest summed cost: the rule before 2026-12-24).
        box_smoothing: weight in (0, 1] of the newest detection in the smoothed width and height of a track's
            output box (see "Output boxes" in the module docstring); 1: output the matched detection's box. The
            default 0.2 was chosen on a validation flight (`python -m benchmarks.descent --scenario sweep --seed 1`,
            not the benchmark's seed 0): IDF1 0.821 with the detection boxes, 0.852 at 0.2, 0.846 at 0.3 and 0.5.

    Example:
        >>> tracker = Tracker()
        >>> out = tracker.update(boxes, scores, labels, positions=None)  # each frame
        >>> out["track_ids"], out["boxes"]  # confirmed tracks matched in this frame
    """

    def __init__(
        self,
        high_thresh: float = 0.5,
        low_thresh: float = 0.1,
        min_hits: int = 2,
        max_age: int = 30,
        gate_m: float = 3.0,
        gate_px: float = 8.0,
        gate_rel: float = 2.0,
        max_tracks: int = 1000,
        max_history: int = 300,
        max_finished: int = 1000,
        space: str = "auto",
        noise_ground: Optional[MotionNoise] = None,
        noise_pixel: Optional[MotionNoise] = None,
        birth_overlap: Optional[float] = 0.5,
        size_weight: float = 0.5,
        box_smoothing: float = 0.2,
        assignment: str = "cost_limited",
    ) -> None:
        for name, v in (("high_thresh", high_thresh), ("low_thresh", low_thresh)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name}: expected a finite number, got {v!r}")
        if low_thresh > high_thresh:
            raise ValueError(
                f"low_thresh: expected low_thresh <= high_thresh = {high_thresh!r}, got {low_thresh!r}"
            )
        for name, value in (("min_hits", min_hits), ("max_age", max_age), ("max_tracks", max_tracks),
                            ("max_history", max_history)):
            check_int(name, value, 1, what="a positive integer")
        check_int("max_finished", max_finished, 0, what="a non-negative integer")
        for name, value in (("gate_m", gate_m), ("gate_px", gate_px), ("gate_rel", gate_rel)):
            check_number(name, value, 0.0, low_open=True, what="a positive number")
        check_number("birth_overlap", birth_overlap, 0.0, 1.0, low_open=True, allow_none=True)
        check_number("size_weight", size_weight, 0.0, what="a finite number >= 0")
        check_number("box_smoothing", box_smoothing, 0.0, 1.0, low_open=True, what="a number in (0, 1]")
        check_choice("assignment", assignment, ASSIGNMENTS)
        if space not in _SPACES:
            raise ValueError(f"space: expected one of {list(_SPACES)}, got {space!r}")
        for name, nz in (("noise_ground", noise_ground), ("noise_pixel", noise_pixel)):
            if nz is not None and not isinstance(nz, MotionNoise):
                raise ValueError(f"{name}: expected a MotionNoise or None, got {type(nz).__name__}")
        self.high_thresh = float(high_thresh)
        self.low_thresh = float(low_thresh)
        self.min_hits = int(min_hits)
        self.max_age = int(max_age)
        self.gate_m = float(gate_m)
        self.gate_px = float(gate_px)
        self.gate_rel = float(gate_rel)
        self.max_tracks = int(max_tracks)
        self.max_history = int(max_history)
        self.max_finished = int(max_finished)
        self.birth_overlap = None if birth_overlap is None else float(birth_overlap)
        self.size_weight = float(size_weight)
        self.box_smoothing = float(box_smoothing)
        self.assignment = assignment
        self.space = space
        self.noise_ground = noise_ground if noise_ground is not None else GROUND_NOISE
        self.noise_pixel = noise_pixel if noise_pixel is not None else PIXEL_NOISE
        self.reset()

    # ---------------------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every track, the finished queue, the frame counter and (in auto mode) the chosen space."""
        self._mode: Optional[str] = None if self.space == "auto" else self.space
        self._frame: Optional[int] = None
        self._next_id = 1
        self._mean = np.zeros((0, 4))
        self._cov = np.zeros((0, 3))
        self._scale = np.zeros(0)  # box size in pixel mode, 1 in ground mode
        self._box = np.zeros((0, 4))  # output box: last matched detection's centre, smoothed width and height
        self._wh = np.zeros((0, 2))  # smoothed width and height of the matched detections, pixels
        self._size = np.zeros(0)  # smoothed box size sqrt(w h), pixels
        self._meta: List[_Track] = []
        self._finished: Deque[TrackState] = deque(maxlen=self.max_finished)
        self.num_dropped = 0

    @property
    def mode(self) -> Optional[str]:
        """"ground" or "pixel" once chosen; None before the first frame with detections in auto mode."""
        return self._mode

    @property
    def frame(self) -> Optional[int]:
        """The last frame given to `update` (None before the first call)."""
        return self._frame

    @property
    def tracks(self) -> List[TrackState]:
        """Snapshots of the active tracks (tentative ones included, `track_id` -1), in creation order."""
        return [self._snapshot(k) for k in range(len(self._meta))]

    @property
    def finished(self) -> List[TrackState]:
        """Ended confirmed tracks still in the bounded queue, oldest first."""
        return list(self._finished)

    def pop_finished(self) -> List[TrackState]:
        """Return the ended confirmed tracks and empty the queue (for streaming over long videos)."""
        out = list(self._finished)
        self._finished.clear()
        return out

    def summaries(self) -> List[TrackState]:
        """Finished tracks still kept plus the active confirmed tracks, sorted by track id."""
        out = list(self._finished) + [self._snapshot(k) for k, t in enumerate(self._meta) if t.confirmed]
        return sorted(out, key=lambda s: s.track_id)

    # ---------------------------------------------------------------------------------------------------------
    def _snapshot(self, k: int) -> TrackState:
        t = self._meta[k]
        hist = np.array(t.history, dtype=np.float64).reshape(-1, 3)
        return TrackState(
            track_id=t.track_id, label=t.label, score=t.score, best_score=t.best_score,
            first_frame=t.first_frame, last_frame=t.last_frame, hits=t.hits, box=self._box[k].copy(),
            position=self._mean[k, :2].copy(), velocity=self._mean[k, 2:].copy(), confirmed=t.confirmed,
            history=hist, label_votes=dict(t.votes), size=float(self._size[k]),
        )

    def _noise(self) -> MotionNoise:
        return self.noise_ground if self._mode == "ground" else self.noise_pixel

    def _gates(self, tidx: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gate, base gate (association unit) and cost scale of tracks `tidx`: cost = distance / scale."""
        sigma = np.sqrt(self._cov[tidx, 0])
        if self._mode == "ground":
            base = np.full(tidx.size, self.gate_m)
            scale = np.ones(tidx.size)
        else:
            scale = self._scale[tidx]
            base = np.maximum(self.gate_px, self.gate_rel * scale)
        gate = np.minimum(base + _GATE_SIGMAS * sigma, _GATE_MAX_FACTOR * base)
        return gate, base, scale

    def _associate(self, tidx: np.ndarray, didx: np.ndarray, z: np.ndarray,
                   dsize: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Match tracks `tidx` to detections `didx` (positions z[didx], box sizes dsize[didx]); returns the
        matched (tidx, didx) subsets."""
        if tidx.size == 0 or didx.size == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        diff = self._mean[tidx, None, :2] - z[None, didx]
        dist = np.sqrt((diff * diff).sum(-1))  # (T, D) in the association unit
        gate, base, scale = self._gates(tidx)
        inside = dist < gate[:, None]
        if not inside.any():
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        cost = dist / scale[:, None]
        if self.size_weight > 0:
            ratio = np.abs(np.log(dsize[None, didx] / self._size[tidx, None]))
            cost = cost + (self.size_weight * base / scale)[:, None] * ratio
        if self.assignment == "cost_limited":  # margins L - cost: near-edge pairs add little (module docstring)
            limit = (gate / scale)[:, None]
        else:  # "max_matches": a constant above every candidate, as many pairs as possible first
            limit = 2.0 * float(cost[inside].max()) + 1.0
        r, c = linear_assignment(np.where(inside, cost - limit, np.inf))
        return tidx[r], didx[c]

    def _check_inputs(
        self, boxes: ArrayLike, scores: ArrayLike, labels: ArrayLike, positions: Optional[ArrayLike]
    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, Optional[np.ndarray]]:
        b = _to_numpy(boxes, "boxes").astype(np.float64, copy=False)
        if b.ndim == 1 and b.size == 0:
            b = b.reshape(0, 4)
        if b.ndim != 2 or b.shape[1] != 4:
            raise ValueError(f"boxes: expected shape (N, 4), got {b.shape}")
        n = b.shape[0]
        s = _to_numpy(scores, "scores").astype(np.float64, copy=False)
        if s.shape != (n,):
            raise ValueError(f"scores: expected shape ({n},) like boxes, got {s.shape}")
        lab = _to_numpy(labels, "labels")
        if lab.shape != (n,):
            raise ValueError(f"labels: expected shape ({n},) like boxes, got {lab.shape}")
        if lab.dtype.kind == "f":
            if not np.all(np.isfinite(lab) & (lab == np.round(lab))):
                raise ValueError(f"labels: expected integer class ids, got {lab[:5].tolist()}...")
        lab = lab.astype(np.int64)
        if not np.isfinite(b).all():
            raise ValueError(f"boxes: expected finite values, got row {int(np.flatnonzero(~np.isfinite(b).all(1))[0])}")
        bad = (b[:, 2] < b[:, 0]) | (b[:, 3] < b[:, 1])
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(f"boxes: expected x2 >= x1 and y2 >= y1, got row {k} = {b[k].tolist()}")
        if not np.isfinite(s).all():
            raise ValueError("scores: expected finite values, got NaN or inf")
        p = None
        if positions is not None:
            p = _to_numpy(positions, "positions").astype(np.float64, copy=False)
            if p.ndim == 1 and p.size == 0:
                p = p.reshape(0, 2)
            if p.shape != (n, 2):
                raise ValueError(f"positions: expected shape ({n}, 2) (east, north metres), got {p.shape}")
            if not np.isfinite(p).all():
                raise ValueError("positions: expected finite values, got NaN or inf")
        return b, s, lab, p

    def _choose_mode(self, n: int, p: Optional[np.ndarray]) -> None:
        if n == 0:
            return
        if self._mode is None:
            self._mode = "ground" if p is not None else "pixel"
        elif self._mode == "ground" and p is None:
            raise ValueError("positions: expected (N, 2) ground positions (the tracker is in ground mode), got None")
        elif self._mode == "pixel" and p is not None and self.space == "auto":
            raise ValueError(
                "positions: expected None (the tracker chose pixel mode on its first frame with detections), "
                "got positions; use space='pixel' to ignore them or reset()"
            )

    # ---------------------------------------------------------------------------------------------------------
    def update(
        self,
        boxes: ArrayLike,
        scores: ArrayLike,
        labels: ArrayLike,
        positions: Optional[ArrayLike] = None,
        frame: Optional[int] = None,
    ) -> Dict[str, Tensor]:
        """Track one frame.

        Args:
            boxes (Tensor[N, 4] or ndarray): detections, x1, y1, x2, y2 in pixels (N = 0 for an empty frame).
            scores (Tensor[N]): detection scores.
            labels (Tensor[N]): integer class ids.
            positions (Tensor[N, 2], optional): east, north in metres on the sea plane (ground mode).
            frame: frame number, increasing; None: the previous frame + 1 (the first is 1, as in MOTChallenge).
                Skipped numbers count as frames without a match.

        Returns:
            dict of the confirmed tracks matched in this frame, sorted by id (K of them):
            `track_ids` (Tensor[K] int64), `boxes` (Tensor[K, 4], the matched detections' centres with the
            tracks' smoothed widths and heights; `box_smoothing=1`: the detection boxes), `scores`
            (Tensor[K], the matched detection scores), `labels` (Tensor[K] int64, the voted class),
            `positions` (Tensor[K, 2] float64, filtered positions in the association space). Tensors are on the
            device of `boxes` when it is a Tensor (boxes and scores in its dtype), else on the CPU in float32.
        """
        device = boxes.device if isinstance(boxes, Tensor) else torch.device("cpu")
        fdtype = boxes.dtype if isinstance(boxes, Tensor) and boxes.is_floating_point() else torch.float32
        b, s, lab, p = self._check_inputs(boxes, scores, labels, positions)
        if frame is None:
            frame = 1 if self._frame is None else self._frame + 1
        else:
            if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)):
                raise ValueError(f"frame: expected an integer or None, got {frame!r}")
            frame = int(frame)
            if self._frame is not None and frame <= self._frame:
                raise ValueError(f"frame: expected a frame after {self._frame}, got {frame}")
        n = b.shape[0]
        self._choose_mode(n, p)
        prev_frame = self._frame
        dt = 1 if prev_frame is None else frame - prev_frame
        self._frame = frame
        noise = self._noise()
        ground = self._mode == "ground"

        if self._meta:
            self._mean, self._cov = cv_predict(self._mean, self._cov, dt, noise.acceleration_std * self._scale)

        z = (p if ground else 0.5 * (b[:, :2] + b[:, 2:])) if n else np.zeros((0, 2))
        wh = b[:, 2:] - b[:, :2]
        dsize = np.maximum(np.sqrt(wh[:, 0] * wh[:, 1]), _MIN_SIZE_PX)  # (N,) box sizes, pixels
        high = np.flatnonzero(s >= self.high_thresh)
        low = np.flatnonzero((s >= self.low_thresh) & (s < self.high_thresh))

        num = len(self._meta)
        confirmed = np.fromiter((t.confirmed for t in self._meta), dtype=bool, count=num)
        # Stage 1: confirmed tracks (matched in the previous frame or coasting) <- high-score detections.
        t1, d1 = self._associate(np.flatnonzero(confirmed), high, z, dsize)
        free = np.ones(num, dtype=bool)
        free[t1] = False
        # Stage 2: confirmed tracks matched in the previous update, still free <- low-score detections.
        tracked = confirmed & np.fromiter((t.last_frame == prev_frame for t in self._meta), dtype=bool, count=num)
        t2, d2 = self._associate(np.flatnonzero(free & tracked), low, z, dsize)
        # Stage 3: tentative tracks <- the high-score detections still free.
        taken = np.zeros(n, dtype=bool)
        taken[d1] = True
        t3, d3 = self._associate(np.flatnonzero(~confirmed), high[~taken[high]], z, dsize)
        tm = np.concatenate([t1, t2, t3])
        dm = np.concatenate([d1, d2, d3])

        if tm.size:
            self._mean[tm], self._cov[tm] = cv_update(
                self._mean[tm], self._cov[tm], z[dm], noise.measurement_std * self._scale[tm]
            )
            self._wh[tm] += self.box_smoothing * (wh[dm] - self._wh[tm])
            centre = 0.5 * (b[dm, :2] + b[dm, 2:])
            self._box[tm] = np.concatenate([centre - 0.5 * self._wh[tm], centre + 0.5 * self._wh[tm]], axis=1)
            self._size[tm] += _SIZE_SMOOTHING * (dsize[dm] - self._size[tm])
            if not ground:
                self._scale[tm] = dsize[dm]
            pos = self._mean[tm, :2].tolist()
            for k, d, (x, y) in zip(tm.tolist(), dm.tolist(), pos):
                t = self._meta[k]
                t.add(int(lab[d]), float(s[d]), frame)
                t.history.append((frame, x, y))
                if not t.confirmed and t.hits >= self.min_hits:
                    self._confirm(t)

        # End tracks: tentative ones that missed this frame, confirmed ones past max_age.
        matched = np.zeros(num, dtype=bool)
        matched[tm] = True
        keep = np.ones(num, dtype=bool)
        for k in np.flatnonzero(~matched).tolist():
            t = self._meta[k]
            if not t.confirmed:
                keep[k] = False
            elif frame - t.last_frame >= self.max_age:
                keep[k] = False
                self._finish(k)
        out_idx = [k for k in tm.tolist() if self._meta[k].confirmed]
        if not keep.all():
            remap = np.cumsum(keep) - 1
            out_idx = [int(remap[k]) for k in out_idx]  # matched tracks are always kept
            self._mean, self._cov = self._mean[keep], self._cov[keep]
            self._scale, self._box, self._size = self._scale[keep], self._box[keep], self._size[keep]
            self._wh = self._wh[keep]
            self._meta = [t for t, kp in zip(self._meta, keep.tolist()) if kp]

        # New tentative tracks from unmatched high-score detections, highest scores first, without duplicates (a box
        # covering a matched box or a stronger new one).
        used = np.zeros(n, dtype=bool)
        used[dm] = True
        new = high[~used[high]]
        new = new[np.argsort(-s[new], kind="stable")]
        if self.birth_overlap is not None and new.size:
            new = self._not_duplicates(b, new, dm)
        room = self.max_tracks - len(self._meta)
        if new.size and room > 0:
            new = new[:room]
            m = new.size
            mean = np.zeros((m, 4))
            mean[:, :2] = z[new]
            scale = np.ones(m) if ground else dsize[new]
            cov = np.zeros((m, 3))
            cov[:, 0] = (noise.measurement_std * scale) ** 2
            cov[:, 2] = (noise.velocity_std * scale) ** 2
            base = len(self._meta)
            self._mean = np.concatenate([self._mean, mean])
            self._cov = np.concatenate([self._cov, cov])
            self._scale = np.concatenate([self._scale, scale])
            self._box = np.concatenate([self._box, b[new]])
            self._wh = np.concatenate([self._wh, wh[new]])
            self._size = np.concatenate([self._size, dsize[new]])
            for j, d in enumerate(new.tolist()):
                t = _Track(int(lab[d]), float(s[d]), frame, self.max_history)
                t.history.append((frame, float(z[d, 0]), float(z[d, 1])))
                self._meta.append(t)
                if self.min_hits <= 1:
                    self._confirm(t)
                    out_idx.append(base + j)

        out_idx.sort(key=lambda k: self._meta[k].track_id)
        idx = np.asarray(out_idx, dtype=np.int64)
        metas = [self._meta[k] for k in out_idx]
        return {
            "track_ids": torch.tensor([t.track_id for t in metas], dtype=torch.int64, device=device),
            "boxes": torch.as_tensor(self._box[idx].reshape(-1, 4), dtype=fdtype, device=device),
            "scores": torch.tensor([t.score for t in metas], dtype=fdtype, device=device),
            "labels": torch.tensor([t.label for t in metas], dtype=torch.int64, device=device),
            "positions": torch.as_tensor(self._mean[idx, :2].reshape(-1, 2), dtype=torch.float64, device=device),
        }

    def _not_duplicates(self, b: np.ndarray, new: np.ndarray, matched: np.ndarray) -> np.ndarray:
        """The candidates `new` (indices into b, by decreasing score) that cover less than `birth_overlap` of the
        smaller box of every matched detection and of every candidate kept before them (greedy, like NMS)."""
        thr = self.birth_overlap
        ok = np.ones(new.size, dtype=bool)
        if matched.size:
            ok = _overlap_of_smaller(b[new], b[matched]).max(1) < thr
        among = _overlap_of_smaller(b[new], b[new]) >= thr
        for i in range(new.size):
            if ok[i]:
                ok[i + 1:] &= ~among[i, i + 1:]
        return new[ok]

    def _confirm(self, t: _Track) -> None:
        t.confirmed = True
        t.track_id = self._next_id
        self._next_id += 1

    def _finish(self, k: int) -> None:
        if self.max_finished == 0:
            self.num_dropped += 1
            return
        if len(self._finished) == self.max_finished:
            self.num_dropped += 1
        self._finished.append(self._snapshot(k))
