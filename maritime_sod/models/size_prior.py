"""A metric size prior: drop (or down-weight) detections whose size in metres no object of their class has.

With the altitude and the camera, the ground sample distance (GSD, metres per pixel) of every box is known, and so
its long side in metres. A swimmer is not 20 m long, a boat is not 30 cm: the thesis's field experiment (section
3.1.2) shows a detector deciding the class "based on the size (background-to-object ratio)" it sees; the prior
makes that physical. The default ranges come from the real SeaDronesSee val annotations
(`tests/fixtures/seadronessee/instances_val.json`, CC0): for every box of an image with an altitude, the long side
times the GSD at the box's centre (the oblique ground geometry of maritime_sod.geo where the meta gives a gimbal
pitch, the nadir formula otherwise), then per class the 0.5th and 99.5th percentiles widened by a margin of 1.5x.
One physical floor lowers a range's low end where the annotations stop short of the smallest object that can show
(`PHYSICAL_MIN_LONG_SIDE_M`): a swimmer of whom only the head is above the water is about 0.2 m long (an adult
head), smaller than almost every annotated swimmer (0.5th percentile 0.42 m), and a rescue tool must not drop it;
so the swimmer range starts at 0.2 / 1.5 = 0.13 m instead of the annotations' 0.28 m. One physical ceiling raises a
range's high end where the annotations stop short of the largest object of the class (`PHYSICAL_MAX_LONG_SIDE_M`):
the real life-saving appliances are mostly ring buoys and life jackets (median 0.74 m), but a life raft is one too,
and rafts are sized by the people they carry: the LSA Code rates an inflatable raft at one person per 0.372 m^2 of
floor, so a 25-person raft has 9.3 m^2, a round floor 3.4 m across, about 4 m with its buoyancy tubes;
so the range ends at 4.0 x 1.5 = 6.0 m instead of the annotations' 2.1 m.
`python -m benchmarks.size_prior` reproduces the table and the share of real boxes each range rejects.

    class                   range (m)     real p5 / median / p95 (m)   real boxes rejected
    swimmer                 0.13 - 4.2    0.54 / 0.98 / 1.99           2 of 3989
    boat                    1.6 - 28      3.6 / 5.6 / 14.6             4 of 1813
    jet-ski                 0.94 - 7.7    1.7 / 2.7 / 4.2              0 of 252
    life-saving appliance   0.32 - 6.0    0.55 / 0.74 / 0.95           0 of 306
    buoy                    0.99 - 6.6    1.7 / 2.0 / 3.8              0 of 522

On an oblique frame the GSD used is the "range" GSD of maritime_sod.geo (metres per pixel across the line of sight
at the box's distance): a box's visible width or height measures that, while the area GSD also contains the
foreshortened along-track stretch (with it, boats at 10 deg of pitch would measure 40 m).

Public API:

- `SizePrior(ranges=None, mode="drop", soft_sigma=0.25)`: `keep_mask(boxes, labels, gsd) -> Tensor[N] bool`,
  `weights(boxes, labels, gsd) -> Tensor[N] float`, `apply(prediction, gsd) -> prediction`;
- `long_side_m(boxes, gsd) -> Tensor[N]`;
- `derive_size_ranges(long_sides, quantiles, margin, floors, ceilings) -> dict`: the derivation, from per-class
  samples.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, Mapping, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor

from ..classes import CLASS_IDS, CLASS_NAMES, TARGET_CLASS_IDS
from ..validation import check_number

__all__ = ["SizePrior", "DEFAULT_SIZE_RANGES_M", "long_side_m", "derive_size_ranges", "DEFAULT_QUANTILES",
           "DEFAULT_MARGIN", "PHYSICAL_MIN_LONG_SIDE_M", "PHYSICAL_MAX_LONG_SIDE_M", "frame_box_gsd", "dji_pitch"]

#: Percentiles of the real long sides that bound each class's range (before the margin).
DEFAULT_QUANTILES: Tuple[float, float] = (0.5, 99.5)
#: Factor the percentile range is widened by (low / margin, high * margin).
DEFAULT_MARGIN: float = 1.5
#: Smallest long side in metres an object of the class can show, where the annotations stop short of it (class id
#: -> metres): a swimmer with only the head above the water, an adult head being about 0.2 m long. A range's low
#: end is at most this divided by the margin.
PHYSICAL_MIN_LONG_SIDE_M: Dict[int, float] = {1: 0.2}
#: Largest long side in metres an object of the class can show, where the annotations stop short of it (class id
#: -> metres): a 25-person inflatable life raft, about 4 m across (see the module docstring). A range's high end
#: is at least this times the margin.
PHYSICAL_MAX_LONG_SIDE_M: Dict[int, float] = {4: 4.0}

#: Plausible long side in metres per class id (1 swimmer, 2 boat, 3 jet-ski, 4 life-saving appliance, 5 buoy):
#: the output of `python -m benchmarks.size_prior` on the real SeaDronesSee val annotations (see module docstring).
DEFAULT_SIZE_RANGES_M: Dict[int, Tuple[float, float]] = {
    1: (0.13, 4.2),   # swimmer: real p5 / median / p95 0.54 / 0.98 / 1.99 m (3989 boxes); low end: a head
    2: (1.6, 28.0),   # boat: 3.6 / 5.6 / 14.6 m (1813)
    3: (0.94, 7.7),   # jet-ski: 1.7 / 2.7 / 4.2 m (252)
    4: (0.32, 6.0),   # life-saving appliance: 0.55 / 0.74 / 0.95 m (306); high end: a 25-person life raft
    5: (0.99, 6.6),   # buoy: 1.7 / 2.0 / 3.8 m (522)
}

GsdLike = Union[float, int, Tensor]


def _check_ranges(ranges: Mapping) -> Dict[int, Tuple[float, float]]:
    if not isinstance(ranges, Mapping):
        raise ValueError(f"ranges: expected a mapping of class id -> (low_m, high_m), got {type(ranges).__name__}")
    out: Dict[int, Tuple[float, float]] = {}
    for key, value in ranges.items():
        cid = CLASS_IDS.get(key, key) if isinstance(key, str) else key
        if isinstance(cid, bool) or not isinstance(cid, int):
            raise ValueError(f"ranges: expected class ids (int) or names "
                             f"{[CLASS_NAMES[i] for i in TARGET_CLASS_IDS]} as keys, got {key!r}")
        try:
            lo, hi = (float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f"ranges[{key!r}]: expected a pair (low_m, high_m), got {value!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"ranges[{key!r}]: expected finite metres, got ({lo}, {hi})")
        if lo < 0 or hi <= 0:
            raise ValueError(f"ranges[{key!r}]: expected 0 <= low_m < high_m, got ({lo}, {hi})")
        if lo > hi:
            raise ValueError(f"ranges[{key!r}]: expected low_m <= high_m, got ({lo}, {hi})")
        out[int(cid)] = (lo, hi)
    return out


def _check_gsd(gsd: GsdLike, n: int, ref: Tensor) -> Tensor:
    """``gsd`` as Tensor[N] on ``ref``'s device; > 0 and finite (one host sync for a tensor: public boundary)."""
    if isinstance(gsd, Tensor):
        g = gsd.to(device=ref.device, dtype=torch.float32)
        if g.ndim == 0:
            g = g.expand(n)
        if g.shape != (n,):
            raise ValueError(f"gsd: expected a float or a Tensor[{n}] (one per box), got shape {tuple(gsd.shape)}")
        if n and not bool(((g > 0) & torch.isfinite(g) | torch.isnan(g)).all()):
            raise ValueError(f"gsd: expected positive finite metres per pixel (NaN: unknown), got min "
                             f"{float(g[~torch.isnan(g)].min())}")
        return g
    if isinstance(gsd, bool) or not isinstance(gsd, (int, float)) or not (math.isfinite(gsd) and gsd > 0):
        raise ValueError(f"gsd: expected positive finite metres per pixel, got {gsd!r}")
    return torch.full((n,), float(gsd), device=ref.device, dtype=torch.float32)


def dji_pitch(gimbal_pitch: Optional[float]) -> float:
    """A gimbal pitch from image meta in DJI's convention (0 = horizon, -90 = straight down).

    SeaDronesSee writes nadir as +90 (`gimbal_pitch(degrees)`: 90 looks straight down), DJI's own telemetry as
    -90; both mean a downward-looking camera, so the magnitude is what counts: `-abs(pitch)`. None (no pitch in
    the meta): nadir, -90.
    """
    if gimbal_pitch is None:
        return -90.0
    p = float(gimbal_pitch)
    if not math.isfinite(p) or abs(p) > 90.0:
        raise ValueError(f"gimbal_pitch: expected degrees in [-90, 90], got {gimbal_pitch!r}")
    return -abs(p)


def frame_box_gsd(boxes: Tensor, height: int, width: int, camera, altitude_m: float,
                  gimbal_pitch: Optional[float] = None) -> Tensor:
    """GSD (m/px) at each box of a frame: the oblique ground geometry (maritime_sod.geo.box_gsd, `kind="range"`:
    metres per pixel across the line of sight at the box's distance, what a box's visible extent measures) for the
    frame's camera, altitude and gimbal pitch (meta convention, see `dji_pitch`; None: nadir, where it equals
    the nadir formula `camera.gsd(altitude)` of thesis Eq. 2.1).

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 in pixels of the `height` x `width` frame.
        camera: a maritime_sod.tiling.camera.Camera (adapted to the frame's size with `with_size`).
        altitude_m: altitude above the sea in metres, > 0.

    Returns:
        Tensor[N] on the boxes' device; NaN for boxes centred at or above the horizon.
    """
    from ..geo import box_gsd

    cam = camera.with_size(int(width), int(height))
    return box_gsd(boxes.float(), width=int(width), height=int(height), hfov_deg=cam.hfov_deg,
                   altitude_m=float(altitude_m), pitch_deg=dji_pitch(gimbal_pitch), kind="range")


def long_side_m(boxes: Tensor, gsd: GsdLike) -> Tensor:
    """Long side of each box in metres.

    Args:
        boxes (Tensor[N, 4]): x1, y1, x2, y2 in pixels.
        gsd (float or Tensor[N]): metres per pixel (of the whole image, or at each box); in a tensor NaN means
            unknown (e.g. a box centre at or above the horizon of an oblique frame) and gives NaN.

    Returns:
        Tensor[N] float32 on the boxes' device.
    """
    if not isinstance(boxes, Tensor) or boxes.ndim != 2 or boxes.shape[-1] != 4:
        raise ValueError(f"boxes: expected a Tensor[N, 4], got {getattr(boxes, 'shape', type(boxes).__name__)}")
    g = _check_gsd(gsd, boxes.shape[0], boxes)
    wh = (boxes[:, 2:] - boxes[:, :2]).float()
    return wh.amax(dim=1) * g


@dataclass
class SizePrior:
    """Per-class plausible long side in metres; gates detections by their metric size.

    Args:
        ranges: class id (or name) -> (low_m, high_m); classes not listed are always kept. Default
            `DEFAULT_SIZE_RANGES_M` (from the real SeaDronesSee val annotations).
        mode: "drop" (`apply` removes implausible boxes) or "weight" (`apply` multiplies their scores by
            `weights`, which fall off smoothly outside the range).
        soft_sigma: with "weight", the width of the fall-off in natural-log units of the size ratio (0.25: a box
            1.28x too large keeps exp(-0.5) = 0.61 of its score, 2x too large exp(-0.5 * 2.77^2) = 0.02).

    Raises:
        ValueError: a range with low > high, a negative, NaN or infinite bound, a bad mode or sigma.
    """

    ranges: Optional[Mapping] = None
    mode: str = "drop"
    soft_sigma: float = 0.25
    _lo: Tensor = field(init=False, repr=False)
    _hi: Tensor = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.ranges = _check_ranges(DEFAULT_SIZE_RANGES_M if self.ranges is None else self.ranges)
        if self.mode not in ("drop", "weight"):
            raise ValueError(f"mode: expected 'drop' or 'weight', got {self.mode!r}")
        if isinstance(self.soft_sigma, bool) or not isinstance(self.soft_sigma, (int, float)) \
                or not (math.isfinite(self.soft_sigma) and self.soft_sigma > 0):
            raise ValueError(f"soft_sigma: expected a positive number, got {self.soft_sigma!r}")
        size = max(list(self.ranges) + [max(CLASS_NAMES)]) + 1
        lo = torch.zeros(size)
        hi = torch.full((size,), float("inf"))
        for cid, (a, b) in self.ranges.items():
            lo[cid], hi[cid] = a, b
        self._lo, self._hi = lo, hi

    def _bounds(self, labels: Tensor) -> Tuple[Tensor, Tensor]:
        if not isinstance(labels, Tensor) or labels.ndim != 1:
            raise ValueError(f"labels: expected a Tensor[N] of class ids, got "
                             f"{getattr(labels, 'shape', type(labels).__name__)}")
        lo, hi = self._lo.to(labels.device), self._hi.to(labels.device)
        idx = labels.long().clamp(0, lo.shape[0] - 1)
        known = (labels >= 0) & (labels < lo.shape[0])
        return torch.where(known, lo[idx], torch.zeros_like(lo[idx])), \
            torch.where(known, hi[idx], torch.full_like(hi[idx], float("inf")))

    def keep_mask(self, boxes: Tensor, labels: Tensor, gsd: GsdLike) -> Tensor:
        """Tensor[N] bool: True where the box's long side in metres lies within its class's range (or its GSD is
        NaN, unknown: nothing to judge by).

        Args:
            boxes (Tensor[N, 4]): x1, y1, x2, y2 in pixels.
            labels (Tensor[N] int64): class ids.
            gsd (float or Tensor[N]): metres per pixel, > 0.
        """
        length = long_side_m(boxes, gsd)
        if labels.shape[0] != boxes.shape[0]:
            raise ValueError(f"labels: expected {boxes.shape[0]} labels (one per box), got {labels.shape[0]}")
        lo, hi = self._bounds(labels)
        return ((length >= lo) & (length <= hi)) | torch.isnan(length)

    def weights(self, boxes: Tensor, labels: Tensor, gsd: GsdLike) -> Tensor:
        """Tensor[N] float in (0, 1]: 1 inside the range, `exp(-0.5 (d / soft_sigma)^2)` outside, with `d` the
        natural-log distance of the long side to the nearer bound."""
        length = long_side_m(boxes, gsd)
        if labels.shape[0] != boxes.shape[0]:
            raise ValueError(f"labels: expected {boxes.shape[0]} labels (one per box), got {labels.shape[0]}")
        lo, hi = self._bounds(labels)
        tiny = torch.finfo(torch.float32).tiny
        d = torch.clamp(torch.log(lo.clamp_min(tiny)) - torch.log(length.clamp_min(tiny)), min=0) \
            + torch.clamp(torch.log(length.clamp_min(tiny)) - torch.log(hi), min=0)
        return torch.exp(-0.5 * (torch.nan_to_num(d, nan=0.0) / self.soft_sigma) ** 2)

    def apply(self, prediction: Mapping[str, Tensor], gsd: GsdLike) -> Dict[str, Tensor]:
        """A prediction dict (`boxes`, `scores`, `labels`, any per-box extras) gated by the prior: implausible
        boxes removed ("drop") or their scores multiplied by `weights` ("weight"); other keys copied."""
        boxes, labels = prediction["boxes"], prediction["labels"]
        n = boxes.shape[0]
        out = dict(prediction)
        if self.mode == "drop":
            keep = self.keep_mask(boxes, labels, gsd)
            for k, v in prediction.items():
                if isinstance(v, Tensor) and v.ndim >= 1 and v.shape[0] == n:
                    out[k] = v[keep]
            return out
        out["scores"] = prediction["scores"] * self.weights(boxes, labels, gsd).to(prediction["scores"].dtype)
        return out


def derive_size_ranges(long_sides: Mapping[int, Sequence[float]],
                       quantiles: Tuple[float, float] = DEFAULT_QUANTILES,
                       margin: float = DEFAULT_MARGIN,
                       floors: Optional[Mapping[int, float]] = None,
                       ceilings: Optional[Mapping[int, float]] = None) -> Dict[int, Tuple[float, float]]:
    """Per-class ranges from samples of long sides in metres: `(min(q_low, floor) / margin,
    max(q_high, ceiling) * margin)`, rounded to two significant digits outward (percentiles in [0, 100], numpy's
    linear interpolation).

    Args:
        long_sides: class id -> long sides in metres (e.g. the real annotations with an altitude).
        quantiles: (low, high) percentiles.
        margin: >= 1.
        floors: class id -> the smallest long side in metres an object of the class can show (> 0); a class's low
            end is at most `floor / margin`. None: `PHYSICAL_MIN_LONG_SIDE_M`; {}: the percentiles alone.
        ceilings: class id -> the largest long side in metres an object of the class can show (> 0); a class's
            high end is at least `ceiling * margin`. None: `PHYSICAL_MAX_LONG_SIDE_M`; {}: the percentiles alone.
    """
    lo_q, hi_q = quantiles
    if not 0 <= lo_q < hi_q <= 100:
        raise ValueError(f"quantiles: expected 0 <= low < high <= 100, got {quantiles!r}")
    if not (isinstance(margin, (int, float)) and math.isfinite(margin) and margin >= 1):
        raise ValueError(f"margin: expected a number >= 1, got {margin!r}")
    floors = PHYSICAL_MIN_LONG_SIDE_M if floors is None else floors
    ceilings = PHYSICAL_MAX_LONG_SIDE_M if ceilings is None else ceilings
    for name, bounds in (("floors", floors), ("ceilings", ceilings)):
        for cid, value in bounds.items():
            check_number(f"{name}[{cid!r}]", value, 0.0, low_open=True, what="a positive number of metres")
    import numpy as np

    out = {}
    for cid, values in sorted(long_sides.items()):
        v = np.asarray(list(values), dtype=np.float64)
        v = v[np.isfinite(v) & (v > 0)]
        if v.size == 0:
            continue
        lo = min(float(np.percentile(v, lo_q)), float(floors.get(int(cid), math.inf))) / margin
        hi = max(float(np.percentile(v, hi_q)), float(ceilings.get(int(cid), 0.0))) * margin
        out[int(cid)] = (_round_sig(lo, down=True), _round_sig(hi, down=False))
    return out


def _round_sig(x: float, down: bool, digits: int = 2) -> float:
    if x <= 0:
        return 0.0
    e = math.floor(math.log10(x)) - (digits - 1)
    q = 10.0 ** e
    return round((math.floor(x / q) if down else math.ceil(x / q)) * q, 10)
