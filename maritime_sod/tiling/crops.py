"""Crop planning for detection on regions of interest: ROI growth and grouping, crop windows, crop extraction.

The planning half of two-stage detection (`maritime_sod.models.TwoStageDetector`), as pure functions:

1. **Regions** (`roi_regions`): ROI boxes (original pixels) are mapped into the DSS-scaled frame with
   `maritime_sod.tiling.scaling.scale_boxes`, grown by a context margin on every side, clipped, and merged
   (`merge_rois`: the union of boxes that overlap after growth, repeated until stable, so ROIs closer than twice
   the margin end up in one region; thousands of ROIs are first grouped on a coarse occupancy raster).
2. **Crops** (`plan_crops`): a region larger than a crop is covered by a `maritime_sod.tiling.grid.tile_grid` of
   crops over it (overlap `overlap`), so nothing is dropped; the remaining small regions are packed greedily: the
   best-scored unassigned region seeds a crop, its nearest neighbours join while their union still fits in one
   crop, the crop is centred on that union and shifted inside the scaled frame (a frame smaller than a crop is
   padded with 0, as `maritime_sod.tiling.grid.gather_windows` pads), and every region lying inside the final crop
   is covered by it. Crop windows are integer scaled-frame pixels.
3. **Extraction**: from the scaled frame with `maritime_sod.tiling.grid.gather_windows` (one `index_select`), or
   from the original frame with `crop_and_resize` (one batched `torchvision.ops.roi_align`: the scaled frame is
   never materialised, the right choice on a GPU).

Planning runs on the host on the few ROI boxes of each image (one small copy per image).
"""
from __future__ import annotations

from typing import List, Optional, Tuple, Union

import torch
from torch import Tensor

from .boxes import check_boxes, clip_boxes
from .grid import tile_grid
from .merge import nmm
from .scaling import scale_boxes, unscale_boxes
from ..validation import check_number, check_positive_int

__all__ = ["merge_rois", "plan_crops", "roi_regions", "crop_and_resize"]

# Threshold of the "any overlap" merge: IoS >= this means a positive intersection for any realistic box size.
_ANY_OVERLAP = 1e-9


def merge_rois(boxes: Tensor, scores: Optional[Tensor] = None, max_exact: int = 256,
               cell: int = 8) -> Tuple[Tensor, Tensor]:
    """Merge overlapping regions into their union until no two regions overlap.

    Regions with a positive intersection are grouped transitively (`maritime_sod.tiling.merge.nmm`,
    class-agnostic) and replaced by their enclosing box; since a union can reach regions none of its members
    touched, this repeats until the count is stable. Regions that only touch (zero-area intersection) stay apart.

    More than `max_exact` regions (a threshold proposer on a rough sea can give thousands, one of them huge,
    which defeats the sparse pair search) are first grouped on a coarse occupancy raster: the boxes are painted
    on a grid of `cell`-pixel cells with a 2-D difference array (no loop over boxes or cells), the grid's
    4-connected components (OpenCV) group the boxes, and each group becomes the exact union of its members'
    boxes; regions less than one cell apart may then merge too. The exact merge then finishes on the unions.

    Args:
        boxes (Tensor[K, 4]): x1, y1, x2, y2 in absolute pixels (float, >= 0).
        scores (Tensor[K] | None): region scores (`None`: all 1); a union gets its members' maximum.
        max_exact: largest count merged exactly from the start.
        cell: raster cell in pixels for larger counts.

    Returns:
        (Tensor[M, 4], Tensor[M]): pairwise non-overlapping regions and scores, by descending score, M <= K.
    """
    check_boxes(boxes, "boxes")
    if scores is None:
        scores = torch.ones(boxes.shape[0], dtype=boxes.dtype, device=boxes.device)
    if boxes.shape[0] > max_exact:
        boxes, scores = _raster_groups(boxes, scores, cell)
    n = boxes.shape[0]
    while n > 1:
        boxes, scores, _ = nmm(boxes, scores, None, threshold=_ANY_OVERLAP, metric="ios", class_agnostic=True)
        if boxes.shape[0] == n:
            break
        n = boxes.shape[0]
    return boxes, scores


def _raster_groups(boxes: Tensor, scores: Tensor, cell: int) -> Tuple[Tensor, Tensor]:
    """Unions of the boxes (Tensor[K, 4], >= 0) whose `cell`-pixel footprints are 4-connected (see
    `merge_rois`); computed on the CPU, returned on the boxes' device."""
    import cv2

    b = boxes.detach().to("cpu", torch.float64)
    lo = torch.div(b[:, :2], cell, rounding_mode="floor").clamp(min=0).to(torch.int64)
    hi = torch.maximum(torch.ceil(b[:, 2:] / cell).to(torch.int64), lo + 1)
    gw, gh = int(hi[:, 0].max()), int(hi[:, 1].max())
    diff = torch.zeros(gh + 1, gw + 1, dtype=torch.int32)
    ones = torch.ones(b.shape[0], dtype=torch.int32)
    for (ys, xs), sign in (((lo[:, 1], lo[:, 0]), 1), ((lo[:, 1], hi[:, 0]), -1), ((hi[:, 1], lo[:, 0]), -1),
                           ((hi[:, 1], hi[:, 0]), 1)):
        diff.index_put_((ys, xs), sign * ones, accumulate=True)
    occupied = (diff.cumsum(0).cumsum(1)[:gh, :gw] > 0).to(torch.uint8).numpy()
    _, labels = cv2.connectedComponents(occupied, connectivity=4)
    group = torch.from_numpy(labels.astype("int64"))[lo[:, 1], lo[:, 0]]
    _, group = torch.unique(group, return_inverse=True)
    m = int(group.max()) + 1
    g2 = group[:, None].expand(-1, 2).to(boxes.device)
    xy1 = boxes.new_full((m, 2), float("inf")).scatter_reduce(0, g2, boxes[:, :2], reduce="amin")
    xy2 = boxes.new_full((m, 2), float("-inf")).scatter_reduce(0, g2, boxes[:, 2:], reduce="amax")
    best = scores.new_full((m,), float("-inf")).scatter_reduce(0, group.to(scores.device), scores, reduce="amax")
    return torch.cat([xy1, xy2], 1), best


def _fit_start(lo: Tensor, length: Tensor, crop: int, size: int) -> Tensor:
    """Start of a `crop` window centred on `[lo, lo + length)` (integer tensors), shifted inside `[0, size)`
    (start 0 when `size < crop`: the window then extends beyond the frame and is padded)."""
    start = lo + torch.div(length - crop, 2, rounding_mode="floor")
    return start.clamp(min=0, max=max(size - crop, 0))


def plan_crops(rois: Tensor, height: int, width: int, crop_size: int = 640, scores: Optional[Tensor] = None,
               overlap: Union[float, int] = 0.2, max_crops: Optional[int] = None) -> Tensor:
    """Crop windows covering every region of interest (see the module docstring, step 4).

    Args:
        rois (Tensor[K, 4]): regions x1, y1, x2, y2 in pixels of the (scaled) frame, already grown, clipped and
            merged (`merge_rois`); any float values are accepted and rounded outwards.
        height, width: frame size in pixels.
        crop_size: side of a square crop in pixels.
        scores (Tensor[K] | None): seeds of the greedy packing are taken by descending score (`None`: in order).
        overlap: overlap of the crops tiling a region larger than a crop (ratio in [0, 1) or int pixels, as
            `maritime_sod.tiling.grid.tile_grid`).
        max_crops: stop planning once this many windows are planned (the caller then prefers a full sliced pass);
            the result then has at least `max_crops` rows and may not cover every region.

    Returns:
        LongTensor[N, 4]: crop windows x1, y1, x2, y2 (`x2 - x1 == y2 - y1 == crop_size`), on the CPU, inside the
        frame unless the frame is smaller than a crop (then they start at 0 and extend beyond it). Every region is
        covered: a region no larger than a crop lies inside one window, a larger one inside the union of its grid.
    """
    check_boxes(rois, "rois")
    for name, value in (("height", height), ("width", width), ("crop_size", crop_size)):
        check_positive_int(name, value)
    k = rois.shape[0]
    if scores is not None and (not isinstance(scores, Tensor) or scores.shape != (k,)):
        what = tuple(scores.shape) if isinstance(scores, Tensor) else type(scores).__name__
        raise ValueError(f"scores: expected a Tensor[{k}] (one per ROI), got {what}")
    c = crop_size
    if k == 0:
        return torch.zeros(0, 4, dtype=torch.int64)
    r = rois.detach().to("cpu", torch.float64)
    ib = torch.cat([r[:, :2].floor(), r[:, 2:].ceil()], 1).to(torch.int64)
    lo = ib[:, :2].clamp(min=0)
    hi = torch.stack([ib[:, 2].clamp(max=width), ib[:, 3].clamp(max=height)], 1)
    hi = torch.maximum(hi, lo)
    size_xy = hi - lo
    large = (size_xy > c).any(1)
    windows: List[Tensor] = []
    n_win = 0
    for i in large.nonzero().flatten().tolist():  # few large regions: a tile grid over each
        (x1, y1), (w, h) = lo[i].tolist(), size_xy[i].tolist()
        grid = tile_grid(max(h, 1), max(w, 1), c, overlap)
        sx = grid[:, 0] + x1 if w > c else _fit_start(lo[i, 0], size_xy[i, 0], c, width).expand(grid.shape[0])
        sy = grid[:, 1] + y1 if h > c else _fit_start(lo[i, 1], size_xy[i, 1], c, height).expand(grid.shape[0])
        windows.append(torch.stack([sx, sy, sx + c, sy + c], 1))
        n_win += grid.shape[0]
        if max_crops is not None and n_win >= max_crops:
            return torch.cat(windows)
    small = (~large).nonzero().flatten()
    assigned = torch.zeros(k, dtype=torch.bool)
    assigned[large] = True
    if windows:
        assigned |= _covered(lo, hi, torch.cat(windows))
    order = small if scores is None else small[torch.sort(scores.detach().cpu()[small], descending=True,
                                                            stable=True)[1]]
    centre2 = lo + hi  # twice the centre, in integers
    for seed in order.tolist():  # one iteration per crop; each is vectorised over the regions
        if assigned[seed]:
            continue
        cand = (~assigned).nonzero().flatten()
        dist = (centre2[cand] - centre2[seed]).pow(2).sum(1)
        dist[cand == seed] = -1  # the seed first, even when another region shares its centre
        cand = cand[torch.sort(dist, stable=True)[1]]
        u_lo = torch.cummin(lo[cand], 0).values
        u_hi = torch.cummax(hi[cand], 0).values
        n_fit = int(((u_hi - u_lo) <= c).all(1).sum())  # unions only grow: the fitting ones are a prefix
        ulo, uhi = u_lo[n_fit - 1], u_hi[n_fit - 1]
        sx = _fit_start(ulo[0], uhi[0] - ulo[0], c, width)
        sy = _fit_start(ulo[1], uhi[1] - ulo[1], c, height)
        win = torch.stack([sx, sy, sx + c, sy + c])[None]
        windows.append(win)
        assigned[cand[:n_fit]] = True
        assigned |= _covered(lo, hi, win)
        n_win += 1
        if max_crops is not None and n_win >= max_crops:
            break
    return torch.cat(windows)


def _covered(lo: Tensor, hi: Tensor, windows: Tensor) -> Tensor:
    """BoolTensor[K]: region `[lo, hi)` lies inside at least one window (integer tensors)."""
    inside = ((lo[:, None, :] >= windows[None, :, :2]) & (hi[:, None, :] <= windows[None, :, 2:])).all(2)
    return inside.any(1)


def roi_regions(boxes: Tensor, scores: Tensor, scale: Optional[Tensor], height: int, width: int,
                context_px: float = 32.0) -> Tuple[Tensor, Tensor]:
    """Step 1 of the module docstring: ROIs -> grown, clipped, merged regions of the scaled frame.

    Args:
        boxes (Tensor[K, 4]): ROIs x1, y1, x2, y2 in original pixels (or in scaled-frame pixels when `scale` is
            None).
        scores (Tensor[K]): ROI scores.
        scale (Tensor[2] | None): `(sy, sx)` from the original to the scaled frame (`resize_image`'s).
        height, width: the scaled frame's size.
        context_px: margin added on every side, in scaled pixels (>= 0).

    Returns:
        (Tensor[M, 4], Tensor[M]): regions and scores (`merge_rois`), on the boxes' device.
    """
    context_px = check_number("context_px", context_px, 0.0)
    r = boxes if scale is None else scale_boxes(boxes, scale.to(boxes.device))
    m = context_px
    r = clip_boxes(r + r.new_tensor([-m, -m, m, m]), height, width)
    return merge_rois(r, scores)


def crop_and_resize(image: Tensor, windows: Tensor, scale: Tensor, crop_size: int,
                    out: Optional[Tensor] = None) -> Tensor:
    """Crops of the scaled frame cut from the original frame, without making the scaled frame.

    Each window (scaled-frame pixels) is mapped to original pixels (`unscale_boxes`) and cropped-and-resized to
    `crop_size` by one batched `torchvision.ops.roi_align` call (`aligned=True`, adaptive sampling ratio, which
    anti-aliases a downscale by averaging `ceil(1 / scale)^2` samples per output pixel; bilinear sampling at bin
    centres, i.e. the geometry of `align_corners=False`, so boxes map back with the same factors). Measured on
    the 2-core CPU of this project (3840x2160 frame): one 640x640 crop takes 0.44 s, resizing the whole frame to
    1152x648 0.12 s, so on a CPU `gather_windows` from the resized frame is cheaper from the second crop on; on a
    GPU both are negligible.

    Args:
        image (Tensor[C, H, W]): the original frame (float).
        windows (LongTensor[n, 4]): crop windows in scaled-frame pixels, `crop_size` square.
        scale (Tensor[2]): `(sy, sx)` from the original to the scaled frame.
        crop_size: output side.
        out (Tensor[n, C, crop_size, crop_size] | None): written in place when given.

    Returns:
        Tensor[n, C, crop_size, crop_size] float32 on the image's device.
    """
    from torchvision.ops import roi_align

    c = check_positive_int("crop_size", crop_size)
    rois = unscale_boxes(windows.to(image.device, torch.float32), scale.to(image.device), validate=False)
    rois = torch.cat([rois.new_zeros(rois.shape[0], 1), rois], 1)
    crops = roi_align(image[None].float(), rois, (c, c), spatial_scale=1.0, sampling_ratio=-1, aligned=True)
    if out is None:
        return crops
    out.copy_(crops)
    return out
