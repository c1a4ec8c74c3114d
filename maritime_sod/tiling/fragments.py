"""Fragments of objects cut by tile edges: find them, and drop those a larger box already covers.

A tile sees only the part of a large object (a boat at low altitude) that falls inside it, and the detector boxes
that part: every tile an object spans adds a "part of an object" box that no NMS removes, since a fragment's IoU
with the whole object's box is small. Two facts tell a fragment from a small object of its own:

* it touches an edge of its window (tile or crop) that lies inside the image: the tile's edge, not the object's,
  ends the box (`window_cut_mask`);
* a larger box, from another window or from the full-frame pass, contains most of it (`suppress_fragments`).

A small object near a tile edge is seen whole in the neighbouring tile (the overlap is wider than it) and a
swimmer beside a boat is not cut by a window edge, so both are kept; only boxes with both marks are dropped.

All functions are batched tensor code on the input's device; `suppress_fragments` finds its candidate pairs (each cut
box against the boxes near it) with the merge engine's grid (`maritime_sod.tiling.merge.overlap_candidates`), or
takes the pairs the inference core shares with its merge (`maritime_sod.tiling.merge.candidate_pairs`); either
reads a few counts back.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import torch
from torch import Tensor

from ..validation import check_number
from .boxes import box_area, broadcast_metric, check_boxes
from .merge import check_pairs, overlap_candidates

__all__ = ["window_cut_mask", "suppress_fragments", "FragmentFilter", "resolve_fragments"]


def window_cut_mask(boxes: Tensor, windows: Tensor, height: int, width: int, margin: float = 32.0) -> Tensor:
    """Which boxes end within `margin` pixels of an edge of their window that is inside the image.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 in image pixels (not checked: see `suppress_fragments`).
        windows (Tensor[N, 4]): x1, y1, x2, y2 of the window (tile, crop, or the whole image) each box was detected
            in, image pixels.
        height, width: the image size; a window edge on (or beyond) the image border cuts nothing.
        margin: pixels from the window edge within which a box counts as cut (>= 0; boxes rarely end exactly
            on the edge).

    Returns:
        BoolTensor[N]: True where the box is cut by its window.
    """
    if windows.shape != boxes.shape:
        raise ValueError(f"windows: expected shape {tuple(boxes.shape)} (one window per box), "
                         f"got {tuple(windows.shape)}")
    check_number("margin", margin, 0.0)
    w = windows.to(boxes.dtype)
    left = (boxes[:, 0] - w[:, 0] < margin) & (w[:, 0] > 0)
    top = (boxes[:, 1] - w[:, 1] < margin) & (w[:, 1] > 0)
    right = (w[:, 2] - boxes[:, 2] < margin) & (w[:, 2] < width)
    bottom = (w[:, 3] - boxes[:, 3] < margin) & (w[:, 3] < height)
    return left | top | right | bottom


def _check_rule(margin: float, containment: float, area_ratio: float, score_ratio: float) -> None:
    check_number("margin", margin, 0.0)
    check_number("containment", containment, 0.0, 1.0, low_open=True)
    check_number("area_ratio", area_ratio, 1.0)
    check_number("score_ratio", score_ratio, 0.0)


def suppress_fragments(boxes: Tensor, scores: Tensor, windows: Tensor, height: int, width: int,
                       margin: float = 32.0, containment: float = 0.8, area_ratio: float = 1.5,
                       score_ratio: float = 0.5, validate: bool = True,
                       pairs: Optional[Tuple[Tensor, Tensor]] = None) -> Tensor:
    """Keep mask that drops the fragments of larger objects (module docstring).

    A box is dropped when (1) its window cuts it (`window_cut_mask` with `margin`) and (2) some other box of any
    class covers at least `containment` of its area (intersection over the fragment's area), is at least
    `area_ratio` times larger and scores at least `score_ratio` times its score. The covering box may itself be a
    fragment (the larger of two pieces survives the smaller); since it must be strictly larger, no two boxes drop
    each other.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 in image pixels, one image's boxes before merging.
        scores (Tensor[N]).
        windows (Tensor[N, 4]): the window of each box (see `window_cut_mask`).
        height, width: the image size.
        margin, containment, area_ratio, score_ratio: the rule above (`containment` in (0, 1],
            `area_ratio` >= 1, `score_ratio` >= 0).
        validate: check the box values (`maritime_sod.tiling.boxes.check_boxes`: one host read) and `pairs`; the
            inference core passes False for its own boxes.
        pairs: the candidate pairs of these boxes (`maritime_sod.tiling.merge.candidate_pairs`), when the caller
            has them already (the inference core shares them with the merge that follows); None: the cut boxes'
            neighbours are searched here (`maritime_sod.tiling.merge.overlap_candidates`). Same result.

    Returns:
        BoolTensor[N]: True for the boxes to keep.

    Raises:
        ValueError: bad boxes, shapes or settings (messages name the argument).
    """
    if validate:
        check_boxes(boxes)
        if pairs is not None:
            check_pairs(pairs, boxes.shape[0], boxes.device)
    if scores.shape != boxes.shape[:1]:
        raise ValueError(f"scores: expected shape ({boxes.shape[0]},), got {tuple(scores.shape)}")
    _check_rule(margin, containment, area_ratio, score_ratio)
    keep = torch.ones(boxes.shape[0], dtype=torch.bool, device=boxes.device)
    if boxes.shape[0] < 2:
        return keep
    b = boxes.float()
    area = box_area(b)
    is_cut = window_cut_mask(b, windows, height, width, margin) & (area > 0)
    cut = is_cut.nonzero().squeeze(1)
    if cut.numel() == 0:
        return keep
    s = scores.float()
    if pairs is not None:  # both orientations of the given pairs, with a cut box first
        q = torch.cat((pairs[0], pairs[1]))
        j = torch.cat((pairs[1], pairs[0]))
        first = is_cut.index_select(0, q).nonzero().squeeze(1)
        chunks = iter([(q.index_select(0, first), j.index_select(0, first))])
    else:
        # candidate pairs (cut box, any box of positive area near it) from the merge engine's grid: memory grows
        # with the nearby pairs, not N^2
        chunks = overlap_candidates(b, cut)
    for q, j in chunks:
        # the covering box is the larger one (area_ratio >= 1), so IoS is the share of the fragment it covers
        # (index_select: several times cheaper than advanced indexing on the CPU)
        aq, aj = area.index_select(0, q), area.index_select(0, j)
        drop = (aj >= area_ratio * aq) & (s.index_select(0, j) >= score_ratio * s.index_select(0, q)) & \
            (broadcast_metric(b.index_select(0, q), b.index_select(0, j), "ios") >= containment)
        keep.index_fill_(0, q.index_select(0, drop.nonzero().squeeze(1)), False)
    return keep


@dataclass(frozen=True)
class FragmentFilter:
    """Settings of `suppress_fragments` as one value (`SlicedDetector(fragments=...)`).

    Defaults: chosen on the project's synthetic validation frames with 640 px tiles at 20 % overlap
    (`maritime_sod/weights/README.md`, "What each lever changed").
    """

    margin: float = 32.0
    containment: float = 0.8
    area_ratio: float = 1.5
    score_ratio: float = 0.5

    def __post_init__(self) -> None:
        _check_rule(self.margin, self.containment, self.area_ratio, self.score_ratio)

    def __call__(self, boxes: Tensor, scores: Tensor, windows: Tensor, height: int, width: int,
                 pairs: Optional[Tuple[Tensor, Tensor]] = None) -> Tensor:
        return suppress_fragments(boxes, scores, windows, height, width, self.margin, self.containment,
                                  self.area_ratio, self.score_ratio, validate=False, pairs=pairs)


def resolve_fragments(fragments: Optional[object]) -> Optional[FragmentFilter]:
    """`True` / `"default"` -> `FragmentFilter()`; `False` / `None` -> None; a `FragmentFilter` as is."""
    if fragments is None or fragments is False:
        return None
    if fragments is True or fragments == "default":
        return FragmentFilter()
    if isinstance(fragments, FragmentFilter):
        return fragments
    raise ValueError(f"fragments: expected True, False, None, 'default' or a FragmentFilter, got {fragments!r}")
