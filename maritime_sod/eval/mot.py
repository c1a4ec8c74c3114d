"""CLEAR MOT and identity (IDF1) metrics, and MOTChallenge text files, without a new dependency.

Rows
----
Ground truth and hypotheses are rows `(frame, id, x1, y1, x2, y2, ...)`: an (N, >= 6) array, Tensor or
sequence of rows, boxes in pixels; extra columns are ignored. Frames and ids are integers; an id may appear at
most once per frame.

Matching (CLEAR MOT, as the MOTChallenge TrackEval code does it)
----------------------------------------------------------------
In each frame a ground-truth object and a hypothesis may be matched when their IoU >= `iou_threshold` (or,
with `center_threshold_px`, when their box centres are at most that many pixels apart). The frame's
matching is a maximum-weight bipartite matching whose weight is 1000 for a pair that was matched in the
previous frame plus its similarity (IoU, or 1 - d / (2 threshold) for centre distance): previous-frame
correspondences that are still valid are kept, the rest maximise the similarity. A matched object whose
previous match (in any earlier frame) was a different hypothesis counts one identity switch. Only the
previous frame's correspondences get the keep bonus (TrackEval); py-motmetrics also keeps a correspondence
across frames in which the object was missed, so the two can differ after such gaps (on gap-free random
scenarios they agree on MOTA, MOTP, IDF1 and the switches). Then

* MOTA = 1 - (FN + FP + IDSW) / GT, GT the number of ground-truth boxes (may be negative);
* MOTP = the mean IoU of the matched pairs (higher is better), or with `center_threshold_px` the mean centre
  distance in pixels (lower is better);
* IDF1 = 2 IDTP / (2 IDTP + IDFP + IDFN), IDP = IDTP / (IDTP + IDFP), IDR = IDTP / (IDTP + IDFN), where each
  ground-truth trajectory is mapped to at most one hypothesis trajectory (one-to-one) by the global
  matching that maximises IDTP, the number of frames in which a mapped pair is within the threshold;
  IDFN = GT boxes - IDTP and IDFP = hypothesis boxes - IDTP;
* mostly tracked / partially tracked / mostly lost: objects matched in > 80 %, 20-80 %, < 20 % of their frames.

Undefined values (a ratio with a zero denominator: MOTA without ground truth, MOTP without a match, IDF1
with neither ground truth nor hypotheses, ...) are NaN, not -1, since MOTA can be any negative number.

Files
-----
MOTChallenge text: one box per line `frame,id,x,y,w,h,conf,-1,-1,-1` (x, y the top-left corner, frames
1-based). `read_mot` returns rows `(frame, id, x1, y1, x2, y2, conf)` in the same frame numbers; `write_mot`
writes such rows (atomically: a temporary file in the same folder, then `os.replace`).
"""
from __future__ import annotations

import math
import os
import tempfile
from typing import Dict, Optional, Sequence, Union

import numpy as np
import torch
from torch import Tensor

from maritime_sod.tiling.boxes import box_iou, xywh_to_xyxy, xyxy_to_xywh
from maritime_sod.tracking import assign_sparse, linear_assignment

__all__ = ["evaluate_mot", "read_mot", "write_mot", "MOT_KEYS"]

RowsLike = Union[np.ndarray, Tensor, Sequence[Sequence[float]]]

#: Keys of the dict returned by `evaluate_mot`.
MOT_KEYS = (
    "MOTA", "MOTP", "IDF1", "IDP", "IDR", "IDTP", "IDFP", "IDFN", "precision", "recall",
    "num_switches", "num_false_positives", "num_misses", "num_matches", "num_objects", "num_predictions",
    "num_frames", "num_unique_objects", "num_unique_predictions",
    "mostly_tracked", "partially_tracked", "mostly_lost",
)

_KEEP_BONUS = 1000.0  # weight of a still-valid previous-frame correspondence (similarities are <= 1)
_EPS = float(np.finfo(np.float64).eps)  # tolerance of the threshold test (as TrackEval)


def _rows(x: RowsLike, name: str) -> np.ndarray:
    """Validate rows (frame, id, x1, y1, x2, y2, ...) and return a float64 (N, >= 6) array."""
    if isinstance(x, Tensor):
        x = x.detach().cpu().numpy()
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: expected rows of numbers (frame, id, x1, y1, x2, y2), got {type(x).__name__}") from e
    if a.size == 0:
        return np.zeros((0, max(6, a.shape[1] if a.ndim == 2 else 6)))
    if a.ndim != 2 or a.shape[1] < 6:
        raise ValueError(f"{name}: expected shape (N, >= 6) rows (frame, id, x1, y1, x2, y2), got {a.shape}")
    fin = np.isfinite(a[:, :6]).all(1)
    if not fin.all():
        k = int(np.flatnonzero(~fin)[0])
        raise ValueError(f"{name}: expected finite values, got row {k} = {a[k, :6].tolist()}")
    fi = a[:, :2]
    bad = (fi != np.round(fi)).any(1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}: expected integer frame and id, got row {k} = {a[k, :6].tolist()}")
    bad = (a[:, 4] < a[:, 2]) | (a[:, 5] < a[:, 3])
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}: expected x2 >= x1 and y2 >= y1, got row {k} = {a[k, :6].tolist()}")
    key = a[:, :2].astype(np.int64)
    _, first, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    if (counts > 1).any():
        k = int(first[np.flatnonzero(counts > 1)[0]])
        raise ValueError(f"{name}: expected each id at most once per frame, got frame {key[k, 0]} id {key[k, 1]} twice")
    return a


def _frame_slices(frames: np.ndarray, keys: np.ndarray) -> tuple:
    """Start/stop of each key's rows in `frames` (sorted)."""
    return np.searchsorted(frames, keys, "left"), np.searchsorted(frames, keys, "right")


def _ratio(num: float, den: float) -> float:
    return float(num) / float(den) if den > 0 else math.nan


def evaluate_mot(
    gt: RowsLike,
    hyp: RowsLike,
    iou_threshold: float = 0.5,
    center_threshold_px: Optional[float] = None,
) -> Dict[str, float]:
    """CLEAR MOT (MOTA, MOTP, switches) and identity (IDF1, IDP, IDR) metrics of one sequence.

    Args:
        gt (ndarray[N, >= 6]): ground-truth rows (frame, id, x1, y1, x2, y2, ...), pixels.
        hyp (ndarray[M, >= 6]): tracker rows, same layout (for example `read_mot` output).
        iou_threshold: a pair can match when IoU >= this, in (0, 1].
        center_threshold_px: if given (> 0), match on centre distance <= this many pixels instead of IoU
            (suits objects of a few pixels); MOTP is then the mean centre distance in pixels.

    Returns:
        dict with the `MOT_KEYS`: MOTA, MOTP, IDF1, IDP, IDR, precision (TP / hypotheses), recall (TP / GT)
        as floats (NaN when undefined, see the module docstring); IDTP, IDFP, IDFN, num_switches,
        num_false_positives, num_misses, num_matches, num_objects (GT boxes), num_predictions (hypothesis
        boxes), num_frames (frames with a GT or hypothesis row), num_unique_objects / num_unique_predictions
        (trajectories), mostly_tracked / partially_tracked / mostly_lost (object counts) as ints.
    """
    if isinstance(iou_threshold, bool) or not isinstance(iou_threshold, (int, float)) or not 0 < iou_threshold <= 1:
        raise ValueError(f"iou_threshold: expected a number in (0, 1], got {iou_threshold!r}")
    if center_threshold_px is not None and (
        isinstance(center_threshold_px, bool) or not isinstance(center_threshold_px, (int, float))
        or not (math.isfinite(center_threshold_px) and center_threshold_px > 0)
    ):
        raise ValueError(f"center_threshold_px: expected a positive number or None, got {center_threshold_px!r}")
    g = _rows(gt, "gt")
    h = _rows(hyp, "hyp")
    g = g[np.argsort(g[:, 0], kind="stable")]
    h = h[np.argsort(h[:, 0], kind="stable")]
    g_uid, g_idx = np.unique(g[:, 1].astype(np.int64), return_inverse=True)
    h_uid, h_idx = np.unique(h[:, 1].astype(np.int64), return_inverse=True)
    ng_ids, nh_ids = g_uid.size, h_uid.size
    g_frames, h_frames = g[:, 0].astype(np.int64), h[:, 0].astype(np.int64)
    frames = np.union1d(g_frames, h_frames)
    gs, ge = _frame_slices(g_frames, frames)
    hs, he = _frame_slices(h_frames, frames)
    g_box = torch.from_numpy(np.ascontiguousarray(g[:, 2:6]))
    h_box = torch.from_numpy(np.ascontiguousarray(h[:, 2:6]))
    g_ctr = 0.5 * (g[:, 2:4] + g[:, 4:6])
    h_ctr = 0.5 * (h[:, 2:4] + h[:, 4:6])

    prev_step = np.full(ng_ids, -1, dtype=np.int64)  # hypothesis matched in the previous frame
    last = np.full(ng_ids, -1, dtype=np.int64)  # hypothesis matched last (any earlier frame)
    matched_frames = np.zeros(ng_ids, dtype=np.int64)
    pair_codes = []
    tp = switches = 0
    motp_sum = 0.0
    for f in range(frames.size):
        a0, a1, b0, b1 = int(gs[f]), int(ge[f]), int(hs[f]), int(he[f])
        gi = g_idx[a0:a1]
        mg = mh = np.zeros(0, np.int64)
        if a1 > a0 and b1 > b0:
            hi = h_idx[b0:b1]
            if center_threshold_px is None:
                sim = box_iou(g_box[a0:a1], h_box[b0:b1]).numpy()
                quality = sim
                ok = (sim >= iou_threshold - _EPS) & (sim > 0)
            else:
                d = g_ctr[a0:a1, None, :] - h_ctr[None, b0:b1, :]
                quality = np.sqrt((d * d).sum(-1))
                ok = quality <= center_threshold_px + _EPS * center_threshold_px
                sim = 1.0 - quality / (2.0 * center_threshold_px)
            r, c = np.nonzero(ok)
            if r.size:
                pair_codes.append(gi[r] * nh_ids + hi[c])
                kept = prev_step[gi][:, None] == hi[None, :]
                weight = np.where(ok, -(_KEEP_BONUS * kept + sim), np.inf)
                rr, cc = linear_assignment(weight)
                mg, mh = gi[rr], hi[cc]
                motp_sum += float(quality[rr, cc].sum())
                tp += rr.size
                switches += int(((last[mg] >= 0) & (last[mg] != mh)).sum())
                last[mg] = mh
                matched_frames[mg] += 1
        prev_step[:] = -1
        prev_step[mg] = mh

    num_gt, num_hyp = g.shape[0], h.shape[0]
    fn, fp = num_gt - tp, num_hyp - tp

    idtp = 0
    if pair_codes:
        codes, counts = np.unique(np.concatenate(pair_codes), return_counts=True)
        rows, cols = codes // nh_ids, codes % nh_ids
        mr, mc = assign_sparse(rows, cols, -counts.astype(np.float64))
        lookup = dict(zip(codes.tolist(), counts.tolist()))
        idtp = int(sum(lookup[int(a) * nh_ids + int(b)] for a, b in zip(mr.tolist(), mc.tolist())))
    idfp, idfn = num_hyp - idtp, num_gt - idtp

    gt_len = np.bincount(g_idx, minlength=ng_ids) if ng_ids else np.zeros(0, np.int64)
    ratio = matched_frames / np.maximum(gt_len, 1)
    return {
        "MOTA": 1.0 - _ratio(fn + fp + switches, num_gt) if num_gt else math.nan,
        "MOTP": _ratio(motp_sum, tp),
        "IDF1": _ratio(2 * idtp, 2 * idtp + idfp + idfn),
        "IDP": _ratio(idtp, idtp + idfp),
        "IDR": _ratio(idtp, idtp + idfn),
        "IDTP": idtp,
        "IDFP": idfp,
        "IDFN": idfn,
        "precision": _ratio(tp, num_hyp),
        "recall": _ratio(tp, num_gt),
        "num_switches": switches,
        "num_false_positives": fp,
        "num_misses": fn,
        "num_matches": tp,
        "num_objects": num_gt,
        "num_predictions": num_hyp,
        "num_frames": int(frames.size),
        "num_unique_objects": int(ng_ids),
        "num_unique_predictions": int(nh_ids),
        "mostly_tracked": int((ratio > 0.8).sum()),
        "partially_tracked": int(((ratio >= 0.2) & (ratio <= 0.8)).sum()),
        "mostly_lost": int((ratio < 0.2).sum()),
    }


def read_mot(path: Union[str, os.PathLike]) -> np.ndarray:
    """Read a MOTChallenge text file.

    Args:
        path: file of lines `frame,id,x,y,w,h[,conf,...]` (x, y top-left, pixels); blank lines are skipped,
            columns after the 7th (class, visibility, world coordinates) are dropped.

    Returns:
        ndarray[N, 7] float64: frame, id, x1, y1, x2, y2, conf (conf 1 when the file has 6 columns), in the
        file's frame numbers and order.

    Raises:
        ValueError: a line that is not comma-separated numbers, has fewer than 6 columns, a non-integer
            frame/id or a negative width/height (the message names the file and line).
    """
    path = os.fspath(path)
    out = []
    with open(path, "r", encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, 1):
            line = line.strip()
            if not line:
                continue
            parts = line.split(",")
            try:
                vals = [float(v) for v in parts]
            except ValueError:
                raise ValueError(f"{path}:{lineno}: expected comma-separated numbers, got {line!r}") from None
            if len(vals) < 6:
                raise ValueError(f"{path}:{lineno}: expected at least 6 columns (frame,id,x,y,w,h), got {len(vals)}")
            if not all(math.isfinite(v) for v in vals[:6]):
                raise ValueError(f"{path}:{lineno}: expected finite values, got {line!r}")
            if vals[0] != round(vals[0]) or vals[1] != round(vals[1]):
                raise ValueError(f"{path}:{lineno}: expected integer frame and id, got {line!r}")
            if vals[4] < 0 or vals[5] < 0:
                raise ValueError(f"{path}:{lineno}: expected w >= 0 and h >= 0, got {line!r}")
            out.append(vals[:7] if len(vals) >= 7 else vals[:6] + [1.0])
    if not out:
        return np.zeros((0, 7))
    a = np.asarray(out, dtype=np.float64)
    a[:, 2:6] = xywh_to_xyxy(torch.from_numpy(np.ascontiguousarray(a[:, 2:6]))).numpy()
    return a


def _fmt(v: float) -> str:
    s = f"{v:.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s


def write_mot(path: Union[str, os.PathLike], rows: RowsLike) -> None:
    """Write rows `(frame, id, x1, y1, x2, y2[, conf])` as a MOTChallenge text file, atomically.

    Args:
        path: output file (its folder must exist); written to a temporary name in the same folder and moved
            into place with `os.replace`, so a reader never sees a partial file.
        rows (ndarray[N, >= 6]): frames >= 1 (MOTChallenge is 1-based; no shift is applied), integer ids,
            boxes in pixels; column 7, when present, is the confidence (else 1). Lines are
            `frame,id,x,y,w,h,conf,-1,-1,-1` in the given order, numbers with up to 6 decimals.
    """
    a = _rows(rows, "rows")
    if a.shape[0] and a[:, 0].min() < 1:
        k = int(np.argmin(a[:, 0]))
        raise ValueError(f"rows: expected frames >= 1 (MOTChallenge is 1-based), got frame {a[k, 0]:g} in row {k}")
    conf = a[:, 6] if a.shape[1] >= 7 else np.ones(a.shape[0])
    if not np.isfinite(conf).all():
        raise ValueError("rows: expected a finite confidence (column 7), got NaN or inf")
    xywh = xyxy_to_xywh(torch.from_numpy(np.ascontiguousarray(a[:, 2:6]))).numpy() if a.shape[0] else a[:, 2:6]
    lines = [
        f"{int(fr)},{int(i)},{_fmt(x)},{_fmt(y)},{_fmt(w)},{_fmt(hh)},{_fmt(c)},-1,-1,-1\n"
        for fr, i, (x, y, w, hh), c in zip(a[:, 0].tolist(), a[:, 1].tolist(), xywh.tolist(), conf.tolist())
    ]
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp_", suffix=".txt", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.writelines(lines)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
