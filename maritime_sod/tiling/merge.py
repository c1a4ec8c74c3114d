"""Merging of overlapping predictions: NMS, greedy non-maximum merging (NMM) and transitive NMM.

All three share one scalable engine, vectorized torch on the input's device with no Python loop over boxes or
box pairs and no N x N matrix:

1. Boxes are ranked by score, descending, with a **stable** sort: equal scores keep their input order (the
   earlier box ranks higher).
2. Candidate pairs come from a uniform grid (per class, unless class-agnostic): cells at least as large as the
   largest box (larger where boxes are sparse, about two cells per box), boxes sorted by the cell of their
   top-left corner, so a box is compared only with the boxes of its own and the neighbouring cells; a row of
   three cells is one range of the sorted order, read from the cell table (no search). Pairs are generated and
   scored in bounded chunks, so memory grows with the number of such nearby pairs (typically a few per box),
   never with N^2 unless every box overlaps every other. The inference core finds one image's pairs once
   (`candidate_pairs`) and shares them between the fragment filter and the merge (`pairs=`).
3. The match metric (:func:`~maritime_sod.tiling.boxes.box_pair_metric`, bit-identical to the matrix
   functions) is compared with the threshold in float64, i.e. exactly.
4. The greedy assignment is resolved on the sparse match list in "waves": a box whose higher-ranked matches
   are all absorbed becomes a keeper, a box matched by a keeper is absorbed. Each wave is a few tensor ops over
   the still-active pairs; the number of waves is about half the longest chain of successive matches, typically
   a handful. Greedy selection is inherently sequential on adversarial inputs (a long chain of successive
   matches with decreasing scores), so after 32 waves the boxes still undecided (few, in practice none) are
   finished in rank order on the host.
5. Dense clusters (more than `_DENSE_PAIRS` = 4M candidate pairs, e.g. tens of thousands of boxes piled on a few
   objects) would make the match list itself huge (up to N^2 / 2 pairs). There the greedy methods take boxes in
   rank blocks matched only against the keepers found so far, and transitive NMM scores the candidate pairs chunk
   by chunk into growing components, skipping ranges and pairs already joined: memory stays bounded by a block or
   a chunk of pairs, and the results are identical (tested against the default path).
6. `nms` with `metric="iou"` on the CPU runs torchvision's compiled kernel (per class, ranks passed as
   scores so ties break as here): same IoU arithmetic, same `>` rule, same keepers.

Semantics:

* :func:`nms` suppresses a box when ``metric > threshold`` with a kept higher-ranked box (torchvision's rule;
  with ``metric="iou"`` it keeps exactly what :func:`torchvision.ops.batched_nms` keeps).
* :func:`greedy_nmm`: in rank order, each not-yet-assigned box becomes a keeper and absorbs every unassigned
  lower-ranked box whose metric with the keeper's *original* box is ``>= threshold`` (exactly-threshold values
  merge). A box matched by several keepers joins the highest-ranked one. The keepers are the boxes NMS would
  keep (with ``>=`` instead of ``>``).
* :func:`nmm` (transitive): absorbed boxes pull in their own matches too, i.e. the groups are the connected
  components of the match graph (metric ``>= threshold`` between original boxes, same class unless
  class-agnostic); each group's keeper is its highest-ranked box.
* A merged box is the union (enclosing box) of its group, its score the keeper's (the group's maximum), its label
  the keeper's. Outputs are ordered by descending score (ties: input order).
* Boxes of zero area match nothing (both metrics are 0 for them) and pass through unchanged.
* Class-aware by default: boxes of different labels never match. ``labels=None`` means one class.
"""
from __future__ import annotations

import math
import numbers
from typing import Any, Iterator, List, Optional, Tuple

import numpy as np
import torch
from torch import Tensor

from ..registry import Registry
from .boxes import BOX_METRICS, broadcast_metric, check_boxes, upcast_boxes

__all__ = ["nms", "greedy_nmm", "nmm", "merge_predictions", "MERGE_METHODS", "class_consensus", "match_pairs",
           "overlap_candidates", "candidate_pairs", "restrict_pairs", "takes_pairs", "check_pairs"]


# Upper bound on candidate pairs scored at once (memory: a few tens of bytes per pair).
_PAIR_CHUNK = 1 << 20
# Parallel waves of the greedy resolution before the sequential finish (random scenes need fewer than ~10).
_MAX_WAVES = 32
# Candidate pairs above which merging takes the bounded-memory path (dense clusters; see the module docstring).
_DENSE_PAIRS = 1 << 22
# Ranks per block of the bounded-memory greedy path.
_DENSE_BLOCK = 256
# IoU NMS on the CPU through torchvision's compiled kernel (identical keepers; False: the engine above).
_TORCHVISION_NMS = True


def _check_inputs(
    boxes: Tensor,
    scores: Tensor,
    labels: Optional[Tensor],
    threshold: float,
    metric: str,
    min_threshold_open: bool,
    validate: bool = True,
) -> Tensor:
    """Validate the common arguments; return ``labels`` (zeros when ``None``). Shapes, dtypes, devices and the
    scalar arguments are always checked (free); the value checks (finite, ordered boxes, finite scores: one host
    synchronisation) only with `validate`."""
    if validate:
        check_boxes(boxes, "boxes")
    elif not isinstance(boxes, Tensor) or boxes.ndim != 2 or boxes.shape[-1] != 4:
        raise ValueError(f"boxes: expected a Tensor[N, 4], got {getattr(boxes, 'shape', type(boxes).__name__)}")
    n = boxes.shape[0]
    if not isinstance(scores, Tensor) or scores.ndim != 1 or scores.shape[0] != n:
        what = tuple(scores.shape) if isinstance(scores, Tensor) else type(scores).__name__
        raise ValueError(f"scores: expected a Tensor[{n}] (one per box), got {what}")
    if not scores.is_floating_point():
        raise ValueError(f"scores: expected a floating dtype, got {scores.dtype}")
    if scores.device != boxes.device:
        raise ValueError(f"scores: expected device {boxes.device} like boxes, got {scores.device}")
    if validate and n and not bool(torch.isfinite(scores).all()):
        raise ValueError("scores: expected finite values, got NaN or inf")
    if labels is None:
        labels = torch.zeros(n, dtype=torch.int64, device=boxes.device)
    elif not isinstance(labels, Tensor) or labels.ndim != 1 or labels.shape[0] != n:
        what = tuple(labels.shape) if isinstance(labels, Tensor) else type(labels).__name__
        raise ValueError(f"labels: expected a Tensor[{n}] (one per box), got {what}")
    elif labels.is_floating_point() or labels.is_complex() or labels.dtype == torch.bool:
        raise ValueError(f"labels: expected an integer dtype, got {labels.dtype}")
    elif labels.device != boxes.device:
        raise ValueError(f"labels: expected device {boxes.device} like boxes, got {labels.device}")
    BOX_METRICS.check(metric)
    ok = isinstance(threshold, numbers.Real) and not isinstance(threshold, bool) and math.isfinite(threshold)
    if ok:
        ok = (0.0 < threshold <= 1.0) if min_threshold_open else (0.0 <= threshold <= 1.0)
    if not ok:
        interval = "(0, 1]" if min_threshold_open else "[0, 1]"
        raise ValueError(f"threshold: expected a float in {interval}, got {threshold!r}")
    return labels


def _rank(scores: Tensor) -> Tensor:
    """Indices sorting ``scores`` descending; stable, so ties keep input order."""
    return torch.sort(scores, descending=True, stable=True)[1]


def _grid(d: Tensor, labels: Optional[Tensor]) -> dict:
    """Uniform-grid bucketing of boxes (the candidate search of `_sweep_plan` and `overlap_candidates`).

    Cells are at least as wide and as tall as the widest and the tallest box (with a 1e-6 margin for float64
    rounding), so two boxes that intersect with a positive area have their top-left corners in the same cell or
    in neighbouring ones; cells are made larger where the boxes are sparse, so that there are about two cells
    per box. Cells are numbered row by row (per label when `labels` is given, labels `0..L-1`) and the boxes
    sorted by cell: a row of three neighbouring cells is one contiguous range of the sorted order,
    found with a lookup in the cell table, no search. One host read of seven numbers (extent, largest box, labels).

    Args:
        d (Tensor[M, 4] float64): boxes of positive area.
        labels (LongTensor[M] | None): labels `0..L-1` (None: one class).

    Returns:
        dict with `perm` (LongTensor[M]: the sort order), `cell` (the sorted cell ids), `cx`, `cy` (the sorted
        boxes' cell column and row), `ncx`, `ncy` (ints), `starts`, `ends` (LongTensor[cells]: each cell's range
        in sorted order).
    """
    m = d.shape[0]
    dt = d.t().contiguous()  # coordinate rows: contiguous reductions are several times cheaper than strided ones
    x1, y1, x2, y2 = dt.unbind(0)
    lo = dt[:2].amin(1)
    stats = torch.cat((lo, dt[2:].amax(1), (dt[2:] - dt[:2]).amax(1),
                       (labels.max() + 1).double().reshape(1) if labels is not None else lo.new_ones(1)))
    xmin, ymin, xmax, ymax, wmax, hmax, nlab = stats.tolist()
    nlab = int(nlab)
    width, height = xmax - xmin, ymax - ymin
    side = math.sqrt(width * height * nlab / (2.0 * m))  # about two cells per box, over all labels
    cw = max(wmax, side) * (1.0 + 1e-6)
    ch = max(hmax, side) * (1.0 + 1e-6)
    ncx, ncy = int(width // cw) + 1, int(height // ch) + 1
    cx = torch.floor((x1 - xmin) / cw).long()
    cy = torch.floor((y1 - ymin) / ch).long()
    cell = cy * ncx + cx
    if labels is not None:
        cell = cell + labels * (ncx * ncy)
    perm = torch.argsort(cell)  # the order inside a cell does not matter (each pair is formed once either way)
    cell = cell.index_select(0, perm)
    counts = torch.bincount(cell, minlength=nlab * ncx * ncy)
    ends = counts.cumsum(0)
    return {"perm": perm, "cell": cell, "cx": cx.index_select(0, perm), "cy": cy.index_select(0, perm),
            "ncx": ncx, "ncy": ncy, "starts": ends - counts, "ends": ends}


def _row_range(grid: dict, cell: Tensor, cx: Tensor) -> Tuple[Tensor, Tensor]:
    """(start, end) in sorted order of the cells `cell - 1 .. cell + 1` of a grid row (clipped to the row)."""
    left = cell - (cx > 0).long()
    right = cell + (cx < grid["ncx"] - 1).long()
    return grid["starts"].index_select(0, left), grid["ends"].index_select(0, right)


def _sweep_plan(boxes: Tensor, labels: Tensor, class_agnostic: bool) -> Optional[dict]:
    """The candidate search of `_match_pairs`: per box, the ranges of candidate boxes in sorted order.

    Boxes of positive area are bucketed in a uniform grid (`_grid`; per label unless class-agnostic). A box is
    compared with the boxes after it in its own cell and the boxes of the next cell of its row (one range of the
    sorted order), and with the three cells below (another range): every pair of boxes in the same or
    neighbouring cells is formed once, and no intersecting pair is missed.

    Returns None when fewer than two boxes have a positive area, else a dict with `valid` (indices of the
    boxes of positive area), `perm` (their sort order), `sb` (the sorted boxes), `query`, `start`,
    `count` (the candidate ranges, two per box), `csum` (cumulative counts) and `total` (number of
    candidate pairs, an int).
    """
    device = boxes.device
    b = upcast_boxes(boxes)
    valid = ((b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])).nonzero().squeeze(1)  # zero-area boxes match nothing
    m = valid.numel()
    if m < 2:
        return None
    bv = b.index_select(0, valid)  # index_select: several times cheaper than advanced indexing on the CPU
    lab = None
    if not class_agnostic:
        lab = labels.index_select(0, valid)
        lab = lab - lab.min()
        if int(lab.max()) >= m:  # sparse label ids: number them 0..L-1 (L <= m), so the cell table stays small
            lab = torch.unique(lab, return_inverse=True)[1]
    grid = _grid(bv.double(), lab)
    perm, cell, cx, cy = grid["perm"], grid["cell"], grid["cx"], grid["cy"]
    # range 1: the boxes after this one in its cell, and the next cell of the row
    start1 = torch.arange(1, m + 1, device=device)
    end1 = grid["ends"].index_select(0, cell + (cx < grid["ncx"] - 1).long())
    # range 2: the three cells of the row below (none for the last row)
    below = cy < grid["ncy"] - 1
    start2, end2 = _row_range(grid, torch.where(below, cell + grid["ncx"], cell), cx)
    end2 = torch.where(below, end2, start2)
    query = torch.cat((torch.arange(m, device=device), torch.arange(m, device=device)))
    start = torch.cat((start1, start2))
    count = (torch.cat((end1, end2)) - start).clamp_(min=0)
    csum = count.cumsum(0)
    return {"valid": valid, "perm": perm, "sb": bv.index_select(0, perm), "query": query, "start": start,
            "count": count, "csum": csum, "total": int(csum[-1])}


def _candidate_chunks(plan: dict, chunk: int) -> Iterator[Tuple[Tensor, Tensor]]:
    """Candidate pairs of a `_sweep_plan` as `(rows, cols)` (positions in sorted order), in chunks of
    about `chunk` pairs (a query range is never split, so one chunk may hold one larger range)."""
    query, start, count, csum, total = plan["query"], plan["start"], plan["count"], plan["csum"], plan["total"]
    if total == 0:
        return
    device = query.device
    excl = csum - count  # first pair id of each range
    r = query.numel()
    if total <= chunk:
        bounds = [0, r]
    else:
        targets = torch.arange(1, -(-total // chunk), device=device) * chunk
        cuts = torch.searchsorted(csum, targets, right=True).unique().tolist()
        bounds = [0] + [c for c in cuts if 0 < c < r] + [r]
    pair_ids = [0] + [int(v) for v in csum[torch.tensor(bounds[1:], device=device) - 1].tolist()]
    for c in range(len(bounds) - 1):
        r0, r1 = bounds[c], bounds[c + 1]
        p = pair_ids[c + 1] - pair_ids[c]
        if p == 0:
            continue
        ranges = torch.repeat_interleave(torch.arange(r0, r1, device=device), count[r0:r1], output_size=p)
        rows = query.index_select(0, ranges)
        cols = start.index_select(0, ranges) + (torch.arange(pair_ids[c], pair_ids[c + 1], device=device)
                                                - excl.index_select(0, ranges))
        yield rows, cols


def overlap_candidates(boxes: Tensor, queries: Tensor, chunk: int = _PAIR_CHUNK) -> Iterator[Tuple[Tensor, Tensor]]:
    """Pairs `(q, j)` with `q` in `queries` and `j != q` a box of positive area whose x- and y-ranges may overlap
    the query's, in chunks of about `chunk` pairs: the grid of `_match_pairs` for a set of query boxes against
    all boxes (a superset of the intersecting pairs; the caller scores them).

    Boxes are bucketed in a uniform grid of cells at least as large as any box (`_grid`); a query meets only the
    boxes of the 3 x 3 cells around its corner's cell, three ranges of the sorted order (one per row of cells),
    so no overlapping pair is missed.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 (valid, see `check_boxes`; not checked here).
        queries (LongTensor[M]): indices into `boxes` (of positive area).

    Yields:
        `(q, j)`, two LongTensor[P] of indices into `boxes`.
    """
    valid = ((boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])).nonzero().squeeze(1)
    m = queries.numel()
    if m == 0 or valid.numel() == 0:
        return
    d = upcast_boxes(boxes).index_select(0, valid).double()
    grid = _grid(d, None)
    source = valid.index_select(0, grid["perm"])  # sorted position -> index into boxes
    # the cell of each query among the valid boxes' cells (queries have a positive area, so they are valid)
    where = torch.empty(boxes.shape[0], dtype=torch.int64, device=boxes.device)
    where.index_copy_(0, source, torch.arange(source.numel(), device=boxes.device))
    pos = where.index_select(0, queries)
    cell, cx, cy = grid["cell"].index_select(0, pos), grid["cx"].index_select(0, pos), grid["cy"].index_select(0, pos)
    starts, ends = [], []
    ncx = grid["ncx"]
    for dy, ok in ((-1, cy > 0), (0, None), (1, cy < grid["ncy"] - 1)):  # the rows above, of and below the query
        row = cell if ok is None else torch.where(ok, cell + dy * ncx, cell)
        s0, e0 = _row_range(grid, row, cx)
        starts.append(s0)
        ends.append(e0 if ok is None else torch.where(ok, e0, s0))
    start = torch.cat(starts)
    count = (torch.cat(ends) - start).clamp_(min=0)
    csum = count.cumsum(0)
    plan = {"query": queries.repeat(3), "start": start, "count": count, "csum": csum, "total": int(csum[-1])}
    for q, cols in _candidate_chunks(plan, chunk):
        j = source.index_select(0, cols)
        other = (j != q).nonzero().squeeze(1)
        yield q.index_select(0, other), j.index_select(0, other)


def _match_pairs(
    boxes: Tensor,
    labels: Tensor,
    threshold: float,
    metric: str,
    strict: bool,
    class_agnostic: bool,
    chunk: int = _PAIR_CHUNK,
    plan: Optional[dict] = None,
) -> Tuple[Tensor, Tensor]:
    """All matching pairs `(i, j)`, `i < j`: same label (unless class-agnostic) and metric `>=` (or `>`
    when `strict`) threshold. The threshold must be >= 0 with `strict` and > 0 without: only boxes that
    intersect with a positive area can match.

    Candidates come from the grid of `_sweep_plan` (per class unless class-agnostic): cells at least as large
    as any box, so a box can only intersect boxes whose corner lies in its own or a neighbouring cell; no
    intersecting pair is missed, and the exact metric decides.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 (valid, see `check_boxes`).
        labels (Tensor[N]): integer labels.
        plan: the `_sweep_plan` of these boxes, if already computed.

    Returns:
        two LongTensor[P]: `i` and `j` with `i < j`.
    """
    device = boxes.device
    empty = torch.empty(0, dtype=torch.int64, device=device)
    if plan is None:
        plan = _sweep_plan(boxes, labels, class_agnostic)
    if plan is None:
        return empty, empty
    sb = plan["sb"]
    source = plan["valid"].index_select(0, plan["perm"])  # sorted position -> input index
    out_i: List[Tensor] = []
    out_j: List[Tensor] = []
    for rows, cols in _candidate_chunks(plan, chunk):
        value = broadcast_metric(sb.index_select(0, rows), sb.index_select(0, cols), metric).double()
        ok = (value > threshold if strict else value >= threshold).nonzero().squeeze(1)
        i = source.index_select(0, rows.index_select(0, ok))
        j = source.index_select(0, cols.index_select(0, ok))
        out_i.append(torch.minimum(i, j))
        out_j.append(torch.maximum(i, j))
    if not out_i:
        return empty, empty
    return torch.cat(out_i), torch.cat(out_j)


def match_pairs(boxes: Tensor, labels: Optional[Tensor] = None, threshold: float = 0.5, metric: str = "iou",
                class_agnostic: bool = False) -> Tuple[Tensor, Tensor]:
    """Every pair of boxes whose `metric` is >= `threshold` (> 0), found by the merge engine's grid (no
    N x N matrix: memory grows with the number of nearby pairs).

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 (valid: see `check_boxes`; not checked here).
        labels (Tensor[N] | None): pairs only within a label unless `class_agnostic` (None: one class).
        threshold: in (0, 1].
        metric: `"iou"` or `"ios"`.

    Returns:
        two LongTensor[P]: `i` and `j` with `i < j`, in no particular order.
    """
    if not 0.0 < float(threshold) <= 1.0:
        raise ValueError(f"threshold: expected a float in (0, 1], got {threshold!r}")
    BOX_METRICS.check(metric, arg="metric")
    if labels is None:
        labels = torch.zeros(boxes.shape[0], dtype=torch.int64, device=boxes.device)
    return _match_pairs(boxes, labels, float(threshold), metric, strict=False, class_agnostic=class_agnostic)


def candidate_pairs(boxes: Tensor) -> Optional[Tuple[Tensor, Tensor]]:
    """Every pair `(i, j)` (unordered, each once) of boxes that intersect with a positive area (class-agnostic),
    from the engine's grid: found once and shared by the passes over one image's boxes
    (`suppress_fragments(pairs=...)`, then `greedy_nmm` / `nmm(pairs=...)` after `restrict_pairs`).

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 (valid, see `check_boxes`; not checked here).

    Returns:
        two LongTensor[P], or None when there are more than `_DENSE_PAIRS` candidates (a dense
        cluster: the merge's bounded-memory paths then search their own).
    """
    empty = torch.empty(0, dtype=torch.int64, device=boxes.device)
    plan = _sweep_plan(boxes, empty, class_agnostic=True)
    if plan is None or plan["total"] == 0:
        return empty, empty
    if plan["total"] > _DENSE_PAIRS:
        return None
    rows, cols = next(_candidate_chunks(plan, plan["total"]))  # one chunk: every pair
    # only the pairs that intersect with a positive area (the grid's candidates are a few times more): every later
    # pass over the pairs is that much cheaper
    # per coordinate: gathers into contiguous rows (cheaper than gathering boxes and reading strided columns)
    x1, y1, x2, y2 = plan["sb"].t().contiguous().unbind(0)
    meet = torch.minimum(x2.index_select(0, rows), x2.index_select(0, cols)) \
        > torch.maximum(x1.index_select(0, rows), x1.index_select(0, cols))
    meet &= torch.minimum(y2.index_select(0, rows), y2.index_select(0, cols)) \
        > torch.maximum(y1.index_select(0, rows), y1.index_select(0, cols))
    meet = meet.nonzero().squeeze(1)
    source = plan["valid"].index_select(0, plan["perm"])
    return source.index_select(0, rows.index_select(0, meet)), source.index_select(0, cols.index_select(0, meet))


def restrict_pairs(pairs: Tuple[Tensor, Tensor], keep: Tensor) -> Tuple[Tensor, Tensor]:
    """`pairs` of `candidate_pairs` for the boxes where `keep` (BoolTensor[N]), numbered as `boxes[keep]`."""
    i, j = pairs
    both = (keep.index_select(0, i) & keep.index_select(0, j)).nonzero().squeeze(1)
    new = keep.long().cumsum(0) - 1  # old index -> index among the kept
    return new.index_select(0, i.index_select(0, both)), new.index_select(0, j.index_select(0, both))


def check_pairs(pairs: Any, n: int, device: torch.device) -> None:
    """`pairs`: two LongTensor[P] of indices in [0, n) on `device` (one host read)."""
    ok = isinstance(pairs, (tuple, list)) and len(pairs) == 2 and all(
        isinstance(p, Tensor) and p.ndim == 1 and p.dtype == torch.int64 for p in pairs)
    if not ok or pairs[0].shape != pairs[1].shape:
        what = tuple((type(p).__name__, tuple(getattr(p, "shape", ()))) for p in pairs) \
            if isinstance(pairs, (tuple, list)) else type(pairs).__name__
        raise ValueError(f"pairs: expected two LongTensor[P] of box indices (candidate_pairs), got {what}")
    if pairs[0].device != device or pairs[1].device != device:
        raise ValueError(f"pairs: expected device {device} like boxes, got {pairs[0].device}")
    if pairs[0].numel():
        lo = int(torch.minimum(pairs[0].min(), pairs[1].min()))
        hi = int(torch.maximum(pairs[0].max(), pairs[1].max()))
        if lo < 0 or hi >= n:
            raise ValueError(f"pairs: expected indices in [0, {n}) (one per box), got range [{lo}, {hi}]")


def _greedy_blocked(boxes: Tensor, labels: Tensor, threshold: float, metric: str, strict: bool,
                    class_agnostic: bool, block: int = 256, chunk: int = _PAIR_CHUNK) -> Tensor:
    """Greedy assignment of boxes in rank order with bounded memory (dense clusters).

    Boxes are taken in rank blocks. A block's boxes are first matched against the keepers found so far (a band
    sweep from the block's boxes into the keepers, sorted by band and `x1`; pairs between keepers are never
    formed), and a box matched by a keeper joins the highest-ranked one; the remaining boxes of the block are
    matched among themselves (`_match_pairs`) and resolved by `_greedy_status`. This is exact:
    whether a box is a keeper depends only on the higher-ranked keepers. Memory grows with one block's pairs, not
    with all matching pairs of a dense cluster (up to `N^2 / 2`). Blocks grow with the number of keepers (up to
    `8 * block`) so that sorting the keepers stays a small part of the work.

    Args:
        boxes (Tensor[N, 4]), labels (Tensor[N]): in rank order (index 0 = best).

    Returns:
        LongTensor[N]: for every box the rank of its keeper (itself for a keeper).
    """
    n = boxes.shape[0]
    device = boxes.device
    rep = torch.arange(n, device=device)
    b = upcast_boxes(boxes)
    d = b.double()
    x1, y1, x2, y2 = d.unbind(1)
    pos = (x2 > x1) & (y2 > y1)  # zero-area boxes match nothing: keepers of their own
    if not bool(pos.any()):
        return rep
    dp = d[pos]
    xmin = dp[:, 0].min()
    span = (dp[:, 2].max() - xmin) + 1.0
    band_h = (dp[:, 3] - dp[:, 1]).max() * (1.0 + 1e-6)
    wmax = (dp[:, 2] - dp[:, 0]).max()
    band = torch.floor((y1 - dp[:, 1].min()) / band_h)
    if class_agnostic:
        code = band
    else:  # segments of one label are 3 bands apart from the next label's, so band +- 1 stays in the label
        code = (labels - labels.min()).double() * (band[pos].max() + 3.0) + band
    key = code * span + (x1 - xmin)
    keepers = torch.empty(0, dtype=torch.int64, device=device)  # ranks of positive-area keepers
    b0 = 0
    while b0 < n:
        b1 = min(n, b0 + min(max(block, keepers.numel()), 8 * block))
        blk = torch.arange(b0, b1, device=device)
        assign = torch.full((b1 - b0,), n, dtype=torch.int64, device=device)
        q = blk[pos[b0:b1]]
        if keepers.numel() and q.numel():
            korder = torch.argsort(key[keepers], stable=True)
            sk = keepers[korder]
            skey = key[sk]
            qc, qx1, qx2 = code[q], x1[q] - xmin, x2[q] - xmin
            starts, ends = [], []
            for dc in (-1.0, 0.0, 1.0):  # a keeper intersecting a box lies in its band or a neighbouring one
                base = (qc + dc) * span
                starts.append(torch.searchsorted(skey, base + (qx1 - wmax).clamp(min=0.0)))
                ends.append(torch.searchsorted(skey, base + qx2, right=True))
            start = torch.cat(starts)
            count = (torch.cat(ends) - start).clamp_(min=0)
            csum = count.cumsum(0)
            cross = {"query": torch.arange(q.numel(), device=device).repeat(3), "start": start, "count": count,
                     "csum": csum, "total": int(csum[-1])}
            for rows, cols in _candidate_chunks(cross, chunk):
                qi, ki = q[rows], sk[cols]
                value = broadcast_metric(b[ki], b[qi], metric).double()
                ok = (value > threshold if strict else value >= threshold).nonzero().squeeze(1)
                assign.scatter_reduce_(0, qi[ok] - b0, ki[ok], reduce="amin")
        free = (assign == n).nonzero().squeeze(1)
        if free.numel():
            fr = blk[free]
            hi, lo = _match_pairs(boxes[fr], labels[fr], threshold, metric, strict, class_agnostic, chunk)
            m = fr.numel()
            keep = _greedy_status(m, hi, lo)
            local = torch.arange(m, device=device).scatter_reduce(
                0, lo, torch.where(keep[hi], hi, torch.full_like(hi, m)), reduce="amin"
            )
            assign[free] = fr[local]
            new = fr[keep]
            keepers = torch.cat((keepers, new[pos[new]]))
        rep[b0:b1] = assign
        b0 = b1
    return rep


def _range_table(values: Tensor) -> List[Tensor]:
    """Sparse table of `values` (Tensor[M]): level k holds (min, max) of `values[i : i + 2^k]`."""
    lo, hi = values, values
    levels = [(lo, hi)]
    width = 1
    while 2 * width <= values.numel():
        lo = torch.minimum(lo[:-width], lo[width:])
        hi = torch.maximum(hi[:-width], hi[width:])
        levels.append((lo, hi))
        width *= 2
    return levels


def _range_min_max(levels: List[Tensor], start: Tensor, end: Tensor) -> Tuple[Tensor, Tensor]:
    """(min, max) of `values[start:end]` per range (non-empty ranges) from `_range_table`."""
    length = end - start
    k = torch.floor(torch.log2(length.double())).long()
    lo = torch.empty_like(start)
    hi = torch.empty_like(start)
    for level in torch.unique(k).tolist():
        sel = (k == level).nonzero().squeeze(1)
        tlo, thi = levels[level]
        a, b_ = start[sel], end[sel] - (1 << level)
        lo[sel] = torch.minimum(tlo[a], tlo[b_])
        hi[sel] = torch.maximum(thi[a], thi[b_])
    return lo, hi


def _components_streamed(boxes: Tensor, labels: Tensor, threshold: float, metric: str, class_agnostic: bool,
                         plan: dict, chunk: int, lookahead: int = 4096) -> Tensor:
    """`_components` of the match graph with bounded memory (dense clusters).

    The candidate ranges of the sweep (`_sweep_plan`) are scored a chunk of pairs at a time and merged into
    the components at once, starting from the greedy groups (`_greedy_blocked`, each a connected set). Before
    a chunk is formed, every range whose boxes all lie in its query box's component already is skipped whole
    (range minimum and maximum of the component ids from a sparse table), and inside a chunk the pairs already
    joined are not scored: in a dense cluster most of the `N^2 / 2` candidate pairs are never formed.

    Returns:
        LongTensor[N]: for every box the smallest index of its component.
    """
    n = boxes.shape[0]
    device = boxes.device
    vp, sb = plan["valid"][plan["perm"]], plan["sb"]  # sorted position -> box index
    query, start, count = plan["query"], plan["start"], plan["count"]
    nonempty = (count > 0).nonzero().squeeze(1)
    query, start, count = query[nonempty], start[nonempty], count[nonempty]
    # Greedy groups are connected (every member matches its keeper): start from them, so that in a dense cluster
    # the few pairs joining groups are found early and almost every range is then skipped.
    rep = _greedy_blocked(boxes, labels, threshold, metric, False, class_agnostic, _DENSE_BLOCK, chunk)
    r = 0
    total = query.numel()
    while r < total:
        r1 = min(total, r + lookahead)
        srep = rep[vp]
        lo, hi = _range_min_max(_range_table(srep), start[r:r1], start[r:r1] + count[r:r1])
        own = srep[query[r:r1]]
        todo = (~((lo == own) & (hi == own))).nonzero().squeeze(1)
        if todo.numel() == 0:
            r = r1
            continue
        csum = count[r:r1][todo].cumsum(0)
        take = max(1, int(torch.searchsorted(csum, torch.tensor(chunk, device=device), right=True)))
        take = min(take, todo.numel())
        sel = todo[:take] + r
        sub_count = count[sel]
        sub_csum = sub_count.cumsum(0)
        sub = {"query": query[sel], "start": start[sel], "count": sub_count, "csum": sub_csum,
               "total": int(sub_csum[-1])}
        for rows, cols in _candidate_chunks(sub, chunk):
            i, j = vp[rows], vp[cols]
            pending = (rep[i] != rep[j]).nonzero().squeeze(1)
            if pending.numel() == 0:
                continue
            value = broadcast_metric(sb[rows[pending]], sb[cols[pending]], metric).double()
            ok = (value >= threshold).nonzero().squeeze(1)
            if ok.numel():
                a, c = i[pending[ok]], j[pending[ok]]
                rep = _components(n, torch.minimum(a, c), torch.maximum(a, c), rep)
        r = int(sel[-1]) + 1
    return rep


def _torchvision_nms(boxes: Tensor, labels: Tensor, threshold: float, class_agnostic: bool) -> Tensor:
    """Keepers of IoU NMS on boxes in rank order with torchvision's compiled kernel (CPU).

    Ranks are passed as strictly decreasing scores, so ties are broken exactly as `_rank` does; the
    kernel's IoU (`inter / (area_a + area_b - inter)` in the boxes' dtype) and rule (`> threshold`) are
    those of `_match_pairs` with `strict=True`. Class-aware NMS runs per class (no coordinate offsets,
    which would round the boxes).

    Returns:
        BoolTensor[N]: True for keepers.
    """
    import torchvision

    b = upcast_boxes(boxes)
    n = b.shape[0]
    fake = -torch.arange(n, device=b.device).to(b.dtype)
    keep = torch.zeros(n, dtype=torch.bool, device=b.device)
    if class_agnostic:
        keep[torchvision.ops.nms(b, fake, float(threshold))] = True
        return keep
    for c in torch.unique(labels).tolist():
        idx = (labels == c).nonzero().squeeze(1)
        keep[idx[torchvision.ops.nms(b[idx], fake[idx], float(threshold))]] = True
    return keep


def _greedy_status(n: int, hi: Tensor, lo: Tensor) -> Tensor:
    """Resolve greedy suppression on a sparse match list in rank space.

    Args:
        n: number of boxes (ranks ``0..n-1``, 0 = best).
        hi, lo (LongTensor[P]): matched pairs with ``hi < lo``.

    Returns:
        BoolTensor[n]: True for keepers (a box is a keeper iff no keeper of higher rank matches it).

    Resolved in parallel waves (see the module docstring). Greedy selection in a fixed order is inherently
    sequential on adversarial inputs (a chain of successive matches with decreasing scores needs one wave per
    two boxes), so after :data:`_MAX_WAVES` waves the few boxes still undecided are finished by
    :func:`_greedy_sequential`.
    """
    device = hi.device
    status = torch.zeros(n, dtype=torch.int8, device=device)  # 0 undecided, 1 keeper, 2 absorbed
    zero = torch.zeros(n, dtype=torch.int32, device=device)
    for _ in range(_MAX_WAVES):
        s_hi = status.index_select(0, hi)
        hit = zero.index_add(0, lo, (s_hi == 1).to(torch.int32)) > 0
        status = torch.where((status == 0) & hit, 2, status)
        s_hi = status.index_select(0, hi)
        waiting = zero.index_add(0, lo, (s_hi == 0).to(torch.int32)) > 0
        status = torch.where((status == 0) & ~waiting, 1, status)
        undecided = status == 0
        if not bool(undecided.any()):
            return status == 1
        active = (undecided.index_select(0, lo) & (status.index_select(0, hi) != 2)).nonzero().squeeze(1)
        hi = hi.index_select(0, active)
        lo = lo.index_select(0, active)
    return _greedy_sequential(status, hi, lo)


def _greedy_sequential(status: Tensor, hi: Tensor, lo: Tensor) -> Tensor:
    """Finish :func:`_greedy_status` in rank order on the host (only reached by long chains of matches).

    Args:
        status (Tensor[n] int8): 0 undecided, 1 keeper, 2 absorbed, after some waves.
        hi, lo (LongTensor[P]): the still-active pairs (``lo`` undecided, ``hi`` not absorbed).

    Returns:
        BoolTensor[n] on ``status``'s device: the keepers.
    """
    st = status.cpu().numpy().copy()
    h = hi.cpu().numpy()
    low = lo.cpu().numpy()
    st[low[st[h] == 1]] = 2  # suppressions of the last wave's keepers
    order = np.argsort(h, kind="stable")
    h = h[order]
    low = low[order]
    todo = np.flatnonzero(st == 0)  # ascending rank
    first = np.searchsorted(h, todo, side="left").tolist()
    last = np.searchsorted(h, todo, side="right").tolist()
    for box, a, b in zip(todo.tolist(), first, last):
        if st[box] == 0:  # no keeper above matched it: a keeper, absorbing its lower matches
            st[box] = 1
            st[low[a:b]] = 2
    return torch.from_numpy(st == 1).to(status.device)


def _components(n: int, hi: Tensor, lo: Tensor, rep: Optional[Tensor] = None) -> Tensor:
    """Connected components of a graph on ``0..n-1``: for every node, the smallest node of its component.

    Hook-and-shortcut label propagation (`rep[x] <= x` and in the same component at every step). `rep`: the
    result of an earlier call (components of earlier edges) to extend with the edges `hi`, `lo`.
    """
    if rep is None:
        rep = torch.arange(n, device=hi.device)
    if hi.numel() == 0:
        return rep
    while True:
        a = rep[hi]
        b = rep[lo]
        new = rep.scatter_reduce(0, torch.maximum(a, b), torch.minimum(a, b), reduce="amin")
        new = new[new]
        if torch.equal(new, rep):
            return rep
        rep = new


def _greedy_rep(n: int, hi: Tensor, lo: Tensor) -> Tensor:
    """Greedy groups from the matching pairs in rank space: for every rank the rank of its keeper."""
    keeper = _greedy_status(n, hi, lo)
    # Each absorbed box joins the highest-ranked keeper that matches it (non-keeper pairs contribute n).
    return torch.arange(n, device=hi.device).scatter_reduce(
        0, lo, torch.where(keeper.index_select(0, hi), hi, torch.full_like(hi, n)), reduce="amin"
    )


def _pairs_by_rank(boxes: Tensor, labels: Tensor, order: Tensor, pairs: Tuple[Tensor, Tensor], threshold: float,
                   metric: str, class_agnostic: bool) -> Tuple[Tensor, Tensor]:
    """The candidate `pairs` (input indices) that match (same label unless class-agnostic, metric >= threshold,
    as `_match_pairs` scores them), as ranks `(hi, lo)`, `hi < lo`."""
    i, j = pairs
    if not class_agnostic:
        same = (labels.index_select(0, i) == labels.index_select(0, j)).nonzero().squeeze(1)
        i, j = i.index_select(0, same), j.index_select(0, same)
    b = upcast_boxes(boxes)
    value = broadcast_metric(b.index_select(0, i), b.index_select(0, j), metric).double()
    ok = (value >= threshold).nonzero().squeeze(1)
    rank = torch.empty_like(order).scatter_(0, order, torch.arange(order.numel(), device=order.device))
    ri, rj = rank.index_select(0, i.index_select(0, ok)), rank.index_select(0, j.index_select(0, ok))
    return torch.minimum(ri, rj), torch.maximum(ri, rj)


def _group(
    boxes: Tensor,
    scores: Tensor,
    labels: Tensor,
    threshold: float,
    metric: str,
    class_agnostic: bool,
    transitive: bool,
    pairs: Optional[Tuple[Tensor, Tensor]] = None,
) -> Tuple[Tensor, Tensor, Tensor]:
    """Shared body of :func:`greedy_nmm` and :func:`nmm` (inputs validated)."""
    n = boxes.shape[0]
    if n == 0:
        return boxes.clone(), scores.clone(), labels.clone()
    order = _rank(scores)
    bs, ss, ls = boxes.index_select(0, order), scores.index_select(0, order), labels.index_select(0, order)
    plan = None
    if pairs is None:
        plan = _sweep_plan(bs, ls, class_agnostic)
    dense = plan is not None and plan["total"] > _DENSE_PAIRS
    if pairs is not None:  # candidates given (input indices): the matching ones, in rank space
        hi, lo = _pairs_by_rank(boxes, labels, order, pairs, threshold, metric, class_agnostic)
        rep = _components(n, hi, lo) if transitive else _greedy_rep(n, hi, lo)
    elif transitive and dense:
        rep = _components_streamed(bs, ls, threshold, metric, class_agnostic, plan, _PAIR_CHUNK // 4)
    elif dense:
        rep = _greedy_blocked(bs, ls, threshold, metric, False, class_agnostic, _DENSE_BLOCK)
    else:
        hi, lo = _match_pairs(bs, ls, threshold, metric, strict=False, class_agnostic=class_agnostic, plan=plan)
        rep = _components(n, hi, lo) if transitive else _greedy_rep(n, hi, lo)
    is_keeper = rep == torch.arange(n, device=boxes.device)
    keepers = is_keeper.nonzero().squeeze(1)
    gid_of_rank = is_keeper.cumsum(0) - 1  # keeper ranks -> 0, 1, ... in rank order
    gid = gid_of_rank.index_select(0, rep)[:, None].expand(-1, 2)
    kb = bs.index_select(0, keepers)
    xy1 = kb[:, :2].scatter_reduce(0, gid, bs[:, :2], reduce="amin")
    xy2 = kb[:, 2:].scatter_reduce(0, gid, bs[:, 2:], reduce="amax")
    return torch.cat((xy1, xy2), dim=1), ss.index_select(0, keepers), ls.index_select(0, keepers)


def nms(
    boxes: Tensor,
    scores: Tensor,
    labels: Optional[Tensor],
    threshold: float = 0.5,
    metric: str = "iou",
    class_agnostic: bool = False,
    validate: bool = True,
) -> Tensor:
    """Greedy non-maximum suppression.

    A box is suppressed when its metric with a kept, higher-ranked box of the same label is ``> threshold``.
    With ``metric="iou"`` this keeps exactly what :func:`torchvision.ops.batched_nms` keeps.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 in absolute pixels.
        scores (Tensor[N]): confidences.
        labels (Tensor[N] | None): integer class ids (``None``: one class).
        threshold: in ``[0, 1]``.
        metric: ``"iou"`` or ``"ios"``.
        class_agnostic: let boxes of different labels suppress each other.
        validate: check the values of `boxes` and `scores` (finite, x2 >= x1, y2 >= y1; one host synchronisation).
            False is for callers that hold checked tensors (the inference core); shapes are always checked.

    Returns:
        LongTensor[K]: indices of the kept boxes, by descending score (ties: input order).
    """
    labels = _check_inputs(boxes, scores, labels, threshold, metric, min_threshold_open=False, validate=validate)
    n = boxes.shape[0]
    if n == 0:
        return torch.empty(0, dtype=torch.int64, device=boxes.device)
    order = _rank(scores)
    bs, ls = boxes[order], labels[order]
    if _TORCHVISION_NMS and metric == "iou" and boxes.device.type == "cpu" and n < (1 << 24):
        return order[_torchvision_nms(bs, ls, threshold, class_agnostic)]
    plan = _sweep_plan(bs, ls, class_agnostic)
    if plan is not None and plan["total"] > _DENSE_PAIRS:
        rep = _greedy_blocked(bs, ls, threshold, metric, True, class_agnostic, _DENSE_BLOCK)
        return order[rep == torch.arange(n, device=boxes.device)]
    hi, lo = _match_pairs(bs, ls, threshold, metric, strict=True, class_agnostic=class_agnostic, plan=plan)
    return order[_greedy_status(n, hi, lo)]


def greedy_nmm(
    boxes: Tensor,
    scores: Tensor,
    labels: Optional[Tensor],
    threshold: float = 0.5,
    metric: str = "ios",
    class_agnostic: bool = False,
    validate: bool = True,
    pairs: Optional[Tuple[Tensor, Tensor]] = None,
) -> Tuple[Tensor, Tensor, Tensor]:
    """Greedy non-maximum merging (the common sliced-inference tools' default merge).

    In descending score order, each not-yet-assigned box becomes a keeper and absorbs every unassigned
    lower-ranked box whose metric with the keeper's original box is ``>= threshold``. The merged box is the union
    of the group, with the keeper's score (the maximum) and label. See the module docstring for ties.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 in absolute pixels.
        scores (Tensor[N]): confidences.
        labels (Tensor[N] | None): integer class ids (``None``: one class).
        threshold: in ``(0, 1]``.
        metric: ``"ios"`` (default) or ``"iou"``.
        class_agnostic: let boxes of different labels merge (the keeper's label wins).
        validate: as in `nms` (with `pairs`, also their shape and range).
        pairs: the candidate pairs of these boxes (`candidate_pairs`, or `restrict_pairs` of them after a filter:
            any superset of the pairs of positive-area boxes that intersect), to skip the candidate search when
            they are known already; None: searched here. The result is the same either way.

    Returns:
        (Tensor[K, 4], Tensor[K], Tensor[K]): merged boxes, scores and labels, by descending score.
    """
    labels = _check_inputs(boxes, scores, labels, threshold, metric, min_threshold_open=True, validate=validate)
    if pairs is not None and validate:
        check_pairs(pairs, boxes.shape[0], boxes.device)
    return _group(boxes, scores, labels, threshold, metric, class_agnostic, transitive=False, pairs=pairs)


def nmm(
    boxes: Tensor,
    scores: Tensor,
    labels: Optional[Tensor],
    threshold: float = 0.5,
    metric: str = "ios",
    class_agnostic: bool = False,
    validate: bool = True,
    pairs: Optional[Tuple[Tensor, Tensor]] = None,
) -> Tuple[Tensor, Tensor, Tensor]:
    """Transitive non-maximum merging.

    Like :func:`greedy_nmm`, but absorbed boxes pull in their own matches: a group grows over matches of any of
    its members, so the groups are the connected components of the match graph (metric ``>= threshold`` between
    original boxes). E.g. A~B and B~C but not A~C: greedy NMM gives {A, B}, {C}; NMM gives {A, B, C}.

    Args and returns: as :func:`greedy_nmm`.
    """
    labels = _check_inputs(boxes, scores, labels, threshold, metric, min_threshold_open=True, validate=validate)
    if pairs is not None and validate:
        check_pairs(pairs, boxes.shape[0], boxes.device)
    return _group(boxes, scores, labels, threshold, metric, class_agnostic, transitive=True, pairs=pairs)


def _keep_all(boxes: Tensor, scores: Tensor, labels: Optional[Tensor], threshold: float = 0.5,
              metric: str = "iou", class_agnostic: bool = False, validate: bool = True
              ) -> Tuple[Tensor, Tensor, Tensor]:
    """`merge_predictions(method="none")`: the inputs, checked, unchanged."""
    labels = _check_inputs(boxes, scores, labels, threshold, metric, min_threshold_open=False, validate=validate)
    return boxes, scores, labels


def _nms_merge(boxes: Tensor, scores: Tensor, labels: Optional[Tensor], threshold: float = 0.5,
               metric: str = "iou", class_agnostic: bool = False, validate: bool = True
               ) -> Tuple[Tensor, Tensor, Tensor]:
    """`merge_predictions(method="nms")`: the boxes `nms` keeps."""
    labels = _check_inputs(boxes, scores, labels, threshold, metric, min_threshold_open=False, validate=validate)
    keep = nms(boxes, scores, labels, threshold, metric, class_agnostic, validate=False)
    return boxes[keep], scores[keep], labels[keep]


#: Merge methods of `merge_predictions` (a `maritime_sod.registry.Registry` of functions
#: `fn(boxes, scores, labels, threshold, metric, class_agnostic, validate) -> (boxes, scores, labels)`; register
#: your own with `MERGE_METHODS.register(name, fn)`).
MERGE_METHODS: Registry = Registry("merge method", {"greedy_nmm": greedy_nmm, "nmm": nmm, "nms": _nms_merge,
                                                    "none": _keep_all}, arg="method")
#: The methods that take candidate pairs (`merge_predictions(pairs=...)`).
_PAIR_METHODS = (greedy_nmm, nmm)
#: Default match metric per method when `metric=None` (others: "ios").
_DEFAULT_METRIC = {"nms": "iou", "none": "iou"}


def merge_predictions(
    boxes: Tensor,
    scores: Tensor,
    labels: Optional[Tensor],
    method: str = "greedy_nmm",
    metric: Optional[str] = None,
    threshold: float = 0.5,
    class_agnostic: bool = False,
    validate: bool = True,
    pairs: Optional[Tuple[Tensor, Tensor]] = None,
) -> Tuple[Tensor, Tensor, Tensor]:
    """Merge predictions with one of `MERGE_METHODS`.

    Args:
        boxes (Tensor[N, 4]), scores (Tensor[N]), labels (Tensor[N] | None): predictions in image coordinates.
        method: ``"greedy_nmm"`` (default), ``"nmm"``, ``"nms"`` or ``"none"`` (inputs returned unchanged), or a
            method registered in `MERGE_METHODS`.
        metric: ``"iou"`` or ``"ios"``; default ``"ios"`` for the merging methods and ``"iou"`` for NMS.
        threshold: match threshold (see each method).
        class_agnostic: let boxes of different labels match.
        validate: check the values of `boxes` and `scores` (see `nms`).
        pairs: candidate pairs of the boxes (see `greedy_nmm`), used by the methods that take them
            (`takes_pairs`: greedy_nmm, nmm) and not needed by the others.

    Returns:
        (Tensor[K, 4], Tensor[K], Tensor[K]): boxes, scores, labels.
    """
    fn = MERGE_METHODS.get(method)
    if metric is None:
        metric = _DEFAULT_METRIC.get(method, "ios")
    if pairs is not None and fn in _PAIR_METHODS:
        return fn(boxes, scores, labels, threshold, metric, class_agnostic, validate=validate, pairs=pairs)
    return fn(boxes, scores, labels, threshold, metric, class_agnostic, validate=validate)


def takes_pairs(method: str) -> bool:
    """Whether the merge method `method` uses candidate pairs (`merge_predictions(pairs=...)`)."""
    return MERGE_METHODS.get(method) in _PAIR_METHODS


def class_consensus(boxes: Tensor, scores: Tensor, labels: Tensor, num_classes: int, threshold: float = 0.5,
                    chunk: int = 4096) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
    """One box per object across classes: class-agnostic NMS (IoU), keeping every class's evidence.

    An operator wants one box on a buoy, not a `jetski`, a `life_saving_appliances` and a `swimmer` box on top
    of each other. The boxes are suppressed class-agnostically (torchvision's NMS at IoU `threshold`); each kept
    box gets `class_scores[k, c]`, the highest score of a box of class `c` overlapping it with IoU >= `threshold`
    (itself included), and its label and score are those of its best class (the kept box's own, since it is the
    highest-scoring box of its neighbourhood).

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 in pixels; scores (Tensor[N]); labels (Tensor[N] int64, < num_classes).
        num_classes: columns of `class_scores` (class ids 0 .. num_classes - 1).
        threshold: IoU in [0, 1] above which two boxes are one object.
        chunk: kept boxes compared with all boxes at a time (bounded memory: chunk x N).

    Returns:
        (boxes Tensor[K, 4], scores Tensor[K], labels Tensor[K], class_scores Tensor[K, num_classes]) sorted by
        descending score, on the input's device.
    """
    import torchvision

    labels = _check_inputs(boxes, scores, labels, threshold, "iou", min_threshold_open=False)
    if isinstance(num_classes, bool) or not isinstance(num_classes, int) or num_classes < 1:
        raise ValueError(f"num_classes: expected an int >= 1, got {num_classes!r}")
    n = boxes.shape[0]
    if n and int(labels.max()) >= num_classes:
        raise ValueError(f"labels: expected class ids < num_classes={num_classes}, got {int(labels.max())}")
    if n == 0:
        return boxes, scores, labels, scores.new_zeros((0, num_classes))
    keep = torchvision.ops.nms(boxes.float(), scores.float(), float(threshold))
    kb = boxes[keep]
    class_scores = scores.new_zeros((keep.shape[0], num_classes))
    from .boxes import box_iou

    for s in range(0, keep.shape[0], chunk):
        iou = box_iou(kb[s:s + chunk].float(), boxes.float())
        near = torch.where(iou >= threshold, scores[None, :].to(class_scores.dtype), class_scores.new_zeros(()))
        class_scores[s:s + chunk] = class_scores[s:s + chunk].scatter_reduce(
            1, labels[None, :].expand_as(near), near, reduce="amax", include_self=True)
    best_score, best_label = class_scores.max(dim=1)
    return kb, best_score, best_label, class_scores
