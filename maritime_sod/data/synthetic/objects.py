"""Objects at physical size: swimmers, boats, jet-skis, buoys, life-saving appliances and non-target debris.

Every object is a list of :class:`Part` polygons in **object-local metres** (``u`` forward along the heading, ``v``
to the left). :class:`ObjectSpec` places it: centre pixel, heading, and the ground scale ``(s_x, s_y)`` px/m of its
row (see :mod:`.geometry`). :func:`rasterize` draws it in its local patch only (``cv2.fillPoly``, anti-aliased,
1/16-px vertex precision, supersampled 16x to 1x by size and averaged down: anti-aliased edges
without growing the shape) and returns the **mask**: the pixels whose coverage by
the object's annotated parts is > 0.5. Boxes, areas and RLE come from that mask, so they agree exactly with the
drawn pixels. Wakes, splashes and shadows are not part of the mask; they are drawn into the sea's foam and shadow
layers by :func:`draw_effects` at compose resolution.

Sizes (metres; SeaDronesSee classes):

- swimmer (1): ``head`` (head and shoulders, about 0.3 x 0.5), ``upright`` (treading water, arms out, ~0.35 x 1.1),
  ``swimming`` (prone, ~1.8 x 0.5-1.0), ``floating`` (on the back, arms and legs spread, ~1.8 x 1.2-1.6);
  skin, hair or cap, dark or bright clothing, some with orange life jackets; submerged parts tinted by the water.
- boat (2): ``motorboat`` 3.5-10 m, ``rib`` 3-7 m, ``sailboat`` 6-10 m, ``kayak`` 2.5-5 m, ``rowboat`` 2-4.5 m;
  white or coloured hulls, deck, cabin, engine; wake when moving, shadow.
- jetski (3): 2.2-3.2 x 0.9-1.2 m (stand-up to three-seat personal watercraft), usually with a rider and a wake.
- life_saving_appliances (4): ``ring`` (0.6-0.85 m ring buoy, orange with white bands), ``raft`` (1.2-2.2 m),
  ``jacket`` (a life jacket on its own).
- buoy (5): 1.45-1.95 m, red, green, yellow or orange (the large marker buoys of SeaDronesSee: their long side
  is 1.56-1.92 m, 5th-95th percentile, in the real val annotations at gimbal pitch >= 60 deg).
- distractors (category 0, never annotated): planks, seaweed, foam blobs, plastic.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import cv2
import numpy as np

__all__ = ["Part", "ObjectSpec", "build_object", "build_distractor", "rasterize", "draw_effects", "Raster"]

Color = np.ndarray


@dataclass
class Part:
    """One filled polygon (with optional holes) of an object.

    Attributes:
        contours (list of ndarray[N, 2]): outer contour and holes, in object-local metres ``(u, v)``.
        color (ndarray[3]): RGB in [0, 1].
        in_mask (bool): counts for the object's annotation mask.
        tint (float): how much of the local water colour shows through (submerged parts), in [0, 1].
        alpha (float): opacity (semi-transparent foam debris < 1).
    """

    contours: List[np.ndarray]
    color: Color
    in_mask: bool = True
    tint: float = 0.0
    alpha: float = 1.0


@dataclass
class ObjectSpec:
    """An object of the scene.

    Attributes:
        category_id (int): SeaDronesSee class id (1..5); 0 for a distractor (drawn, never annotated).
        kind (str): sub-type (``"floating"``, ``"motorboat"``, ``"ring"``, ``"plank"`` ...).
        parts (list of Part): drawn in order.
        length_m (float), width_m (float): overall extent along ``u`` and ``v``.
        center (tuple of float): pixel position of the local origin ``(x, y)``.
        angle (float): heading in radians (ground frame, counter-clockwise from the image x axis).
        scale (tuple of float): ``(s_x, s_y)`` px per metre at the object's row.
        speed (float): 0 (drifting) .. 1 (fast): wake length and strength.
        shadow_height_m (float): height of the shadow-casting part above the water.
        splash (float): ripple/splash ring strength around the object (0..1).
        shade (float): strength of the sun-side shading of the object's colours.
    """

    category_id: int
    kind: str
    parts: List[Part]
    length_m: float
    width_m: float
    center: Tuple[float, float] = (0.0, 0.0)
    angle: float = 0.0
    scale: Tuple[float, float] = (1.0, 1.0)
    speed: float = 0.0
    shadow_height_m: float = 0.0
    splash: float = 0.0
    shade: float = 0.15
    extra: dict = field(default_factory=dict)

    @property
    def annotated(self) -> bool:
        return self.category_id > 0

    def to_pixels(self, pts: np.ndarray, factor: float = 1.0) -> np.ndarray:
        """Object-local metres ``[N, 2]`` to pixel coordinates ``[N, 2]`` (divided by ``factor``)."""
        c, s = math.cos(self.angle), math.sin(self.angle)
        gx = pts[:, 0] * c - pts[:, 1] * s
        gy = pts[:, 0] * s + pts[:, 1] * c
        x = self.center[0] + gx * self.scale[0]
        y = self.center[1] - gy * self.scale[1]
        return np.stack([x, y], axis=1) / factor

    def extent_px(self) -> Tuple[float, float, float, float]:
        """Float box ``(x1, y1, x2, y2)`` around all parts' vertices in pixels."""
        pts = self.to_pixels(np.concatenate([c for p in self.parts for c in p.contours]))
        return float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max())

    def area_m2(self) -> float:
        """Approximate area of the annotated parts' outer contours (upper bound; overlaps counted once each)."""
        return float(sum(_poly_area(p.contours[0]) for p in self.parts if p.in_mask))


def _poly_area(pts: np.ndarray) -> float:
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))))


# ---------------------------------------------------------------------------------------------------------------
# Shape helpers (object-local metres)
# ---------------------------------------------------------------------------------------------------------------


def _ellipse(cu: float, cv: float, au: float, av: float, n: int = 20, rot: float = 0.0) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    u, v = au * np.cos(t), av * np.sin(t)
    c, s = math.cos(rot), math.sin(rot)
    return np.stack([cu + u * c - v * s, cv + u * s + v * c], axis=1)


def _segment(p0: Sequence[float], p1: Sequence[float], w0: float, w1: Optional[float] = None) -> np.ndarray:
    """A tapered bar from ``p0`` to ``p1`` with widths ``w0`` and ``w1`` (rounded ends approximated)."""
    w1 = w0 if w1 is None else w1
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    n = np.array([-d[1], d[0]]) / (np.linalg.norm(d) + 1e-9)
    t = d / (np.linalg.norm(d) + 1e-9)
    return np.array([p0 + n * w0 / 2 - t * w0 * 0.3, p1 + n * w1 / 2, p1 + t * w1 * 0.4, p1 - n * w1 / 2,
                     p0 - n * w0 / 2 - t * w0 * 0.3])


def _limb(p0: Sequence[float], p1: Sequence[float], w0: float, w1: float, bend: float, scale: float,
          color: Color, tint: float) -> List["Part"]:
    """An arm or leg from ``p0`` to ``p1`` bent at its middle by ``bend`` (fraction of its length, sideways)."""
    p0, p1 = np.asarray(p0, float) * scale, np.asarray(p1, float) * scale
    d = p1 - p0
    n = np.array([-d[1], d[0]])
    mid = (p0 + p1) / 2 + n * bend
    wm = (w0 + w1) / 2 * scale
    return [Part([_segment(p0, mid, w0 * scale, wm)], color, tint=tint),
            Part([_segment(mid, p1, wm, w1 * scale)], color, tint=tint)]


def _rect(u0: float, u1: float, v0: float, v1: float) -> np.ndarray:
    return np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], float)


def _blob(r: float, rng: np.random.Generator, n: int = 24, rough: float = 0.3, elong: float = 1.0) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rad = np.ones(n)
    for k in (2, 3, 5):
        rad += rough / k * rng.uniform(-1, 1) * np.cos(k * t + rng.uniform(0, 2 * np.pi))
    rad = np.clip(rad, 0.3, None) * r
    return np.stack([rad * np.cos(t) * elong, rad * np.sin(t)], axis=1)


def _hull(length: float, beam: float, transom: float = 0.8, bow_start: float = 0.45, n: int = 14,
          double_ended: bool = False) -> np.ndarray:
    """Hull outline seen from above, stern at ``u = -L/2``, bow at ``+L/2``."""
    t = np.linspace(0.0, 1.0, n)
    if double_ended:
        w = np.sin(np.pi * np.clip(t, 0.0, 1.0)) ** 0.7
    else:
        w = np.where(t < bow_start, transom + (1 - transom) * np.sqrt(np.clip(t / bow_start, 0, 1)),
                     np.sqrt(np.clip(1 - ((t - bow_start) / (1 - bow_start)) ** 2, 0, 1)))
    u = -length / 2 + t * length
    half = beam / 2 * w
    right = np.stack([u, -half], axis=1)
    left = np.stack([u[::-1], half[::-1]], axis=1)
    return np.concatenate([right, left])


def _scaled(pts: np.ndarray, k: float, center: Tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    c = np.asarray(center, float)
    return (pts - c) * k + c


def _pick(rng: np.random.Generator, options: Sequence, weights: Optional[Sequence[float]] = None):
    if weights is None:
        return options[int(rng.integers(len(options)))]
    w = np.asarray(weights, float)
    return options[int(rng.choice(len(options), p=w / w.sum()))]


def _jit(rng: np.random.Generator, rgb: Sequence[float], amount: float = 0.08) -> np.ndarray:
    return np.clip(np.asarray(rgb, float) * rng.uniform(1 - amount, 1 + amount, 3), 0.0, 1.0)


_SKIN = [(0.87, 0.67, 0.55), (0.78, 0.57, 0.44), (0.62, 0.43, 0.31), (0.42, 0.28, 0.20), (0.93, 0.76, 0.66)]
_HAIR = [(0.05, 0.04, 0.03), (0.20, 0.13, 0.08), (0.42, 0.30, 0.17), (0.72, 0.60, 0.36), (0.32, 0.30, 0.29)]
_CAPS = [(0.95, 0.95, 0.95), (0.9, 0.15, 0.1), (0.95, 0.85, 0.1), (0.2, 0.4, 0.9), (0.95, 0.45, 0.05)]
_DARK_CLOTH = [(0.04, 0.04, 0.05), (0.07, 0.09, 0.20), (0.20, 0.20, 0.22), (0.09, 0.14, 0.09), (0.25, 0.1, 0.08)]
_BRIGHT_CLOTH = [(0.92, 0.92, 0.92), (0.85, 0.12, 0.10), (0.95, 0.85, 0.12), (0.15, 0.60, 0.22), (0.2, 0.45, 0.9),
                 (0.95, 0.45, 0.70)]
_JACKET = [(0.98, 0.42, 0.04), (1.0, 0.55, 0.08), (0.95, 0.28, 0.05), (0.96, 0.80, 0.10)]
_HULL = [(0.93, 0.93, 0.92), (0.80, 0.81, 0.82), (0.75, 0.12, 0.10), (0.10, 0.20, 0.50), (0.06, 0.25, 0.15),
         (0.92, 0.78, 0.12), (0.08, 0.08, 0.09), (0.40, 0.55, 0.70)]
_HULL_W = [0.42, 0.14, 0.08, 0.1, 0.05, 0.05, 0.08, 0.08]


# ---------------------------------------------------------------------------------------------------------------
# Builders
# ---------------------------------------------------------------------------------------------------------------


def _swimmer(rng: np.random.Generator) -> ObjectSpec:
    kind = _pick(rng, ["head", "upright", "swimming", "floating"], [0.22, 0.18, 0.25, 0.35])
    s = float(rng.uniform(0.85, 1.1)) * (0.7 if rng.random() < 0.1 else 1.0)
    skin = _jit(rng, _pick(rng, _SKIN))
    hair = _jit(rng, _pick(rng, _CAPS)) if rng.random() < 0.15 else _jit(rng, _pick(rng, _HAIR))
    jacket = rng.random() < (0.6 if kind == "floating" else 0.3)
    cloth = _jit(rng, _pick(rng, _DARK_CLOTH) if rng.random() < 0.6 else _pick(rng, _BRIGHT_CLOTH))
    torso_col = _jit(rng, _pick(rng, _JACKET)) if jacket else cloth
    limb_col = skin if rng.random() < 0.6 else cloth
    parts: List[Part] = []
    if kind in ("head", "upright"):
        sw = 0.26 if jacket else 0.23
        if kind == "upright":
            for side in (-1, 1):
                end = (float(rng.uniform(-0.05, 0.25)), side * float(rng.uniform(0.4, 0.55)))
                parts += _limb((0.0, side * 0.18), end, 0.14, 0.10, float(rng.uniform(-0.15, 0.15)), s, limb_col,
                               0.65)
        parts.append(Part([_ellipse(-0.03, 0.0, 0.13 if jacket else 0.11, sw) * s], torso_col,
                          tint=0.15 if jacket else 0.4))
        parts.append(Part([_ellipse(0.05, 0.0, 0.115, 0.09) * s], hair))
        if rng.random() < 0.5:
            parts.append(Part([_ellipse(0.11, 0.0, 0.05, 0.065) * s], skin))
        length, width = 0.33 * s, 2 * sw * s if kind == "head" else 1.15 * s
        splash = float(rng.uniform(0.05, 0.3)) if rng.random() < 0.6 else 0.0
    else:
        head_u = 0.78
        legs_spread = float(rng.uniform(0.08, 0.35)) if kind == "floating" else float(rng.uniform(0.05, 0.15))
        for side in (-1, 1):
            parts += _limb((0.12, side * 0.09), (-0.68, side * legs_spread), 0.17, 0.11,
                           float(rng.uniform(-0.12, 0.12)), s, limb_col if kind == "floating" else cloth,
                           0.6 if kind == "floating" else 0.72)
        if kind == "floating":
            for side in (-1, 1):
                end = (0.6 + float(rng.uniform(-0.45, 0.2)), side * float(rng.uniform(0.5, 0.72)))
                parts += _limb((0.6, side * 0.19), end, 0.14, 0.10, float(rng.uniform(-0.2, 0.2)), s, limb_col, 0.5)
        else:
            if rng.random() < 0.5:  # crawl: one arm forward, one back
                parts += _limb((0.62, 0.18), (1.2, 0.2), 0.14, 0.10, float(rng.uniform(-0.1, 0.1)), s, limb_col, 0.5)
                parts += _limb((0.6, -0.2), (0.12, -0.3), 0.14, 0.10, float(rng.uniform(-0.1, 0.1)), s, limb_col,
                               0.65)
            else:  # breaststroke: both arms out
                for side in (-1, 1):
                    parts += _limb((0.62, side * 0.18), (1.0, side * 0.46), 0.14, 0.10, side * 0.15, s, limb_col,
                                   0.55)
        parts.append(Part([_ellipse(0.42, 0.0, 0.3, 0.2 if jacket else 0.18) * s], torso_col,
                          tint=0.15 if jacket else (0.3 if kind == "floating" else 0.45)))
        if kind == "floating":
            parts.append(Part([_ellipse(head_u + 0.03, 0.0, 0.12, 0.1) * s], hair))
            parts.append(Part([_ellipse(head_u - 0.01, 0.0, 0.09, 0.075) * s], skin))
        else:
            parts.append(Part([_ellipse(head_u, 0.0, 0.115, 0.09) * s], hair))
        length, width = 1.9 * s, (1.5 if kind == "floating" else 0.9) * s
        splash = float(rng.uniform(0.05, 0.35)) if rng.random() < 0.6 else 0.0
    return ObjectSpec(1, kind, parts, length, width, splash=splash, shadow_height_m=0.05, shade=0.1)


def _boat(rng: np.random.Generator) -> ObjectSpec:
    kind = _pick(rng, ["motorboat", "rib", "sailboat", "kayak", "rowboat"], [0.56, 0.16, 0.12, 0.08, 0.08])
    if kind == "motorboat":
        length = float(rng.uniform(4.5, 10.0))
        beam = length * float(rng.uniform(0.34, 0.42))
    elif kind == "rib":
        length = float(rng.uniform(4.0, 7.5))
        beam = length * float(rng.uniform(0.42, 0.48))
    elif kind == "sailboat":
        length = float(rng.uniform(6.0, 10.0))
        beam = length * float(rng.uniform(0.3, 0.36))
    elif kind == "kayak":
        length = float(rng.uniform(3.0, 5.0))
        beam = length * float(rng.uniform(0.13, 0.18))
    else:
        length = float(rng.uniform(2.5, 4.5))
        beam = length * float(rng.uniform(0.36, 0.42))
    hull_col = _jit(rng, _pick(rng, _HULL, _HULL_W), 0.06)
    parts: List[Part] = []
    speed, shadow_h = 0.0, 0.3
    if kind == "kayak":
        hull_col = _jit(rng, _pick(rng, [(0.95, 0.8, 0.1), (0.9, 0.2, 0.1), (0.98, 0.5, 0.05), (0.1, 0.5, 0.8),
                                          (0.15, 0.6, 0.25)]))
        hull = _hull(length, beam, double_ended=True)
        parts.append(Part([hull], hull_col))
        parts.append(Part([_ellipse(0.0, 0.0, 0.35, beam * 0.3)], np.array([0.08, 0.08, 0.08])))
        parts.append(Part([_ellipse(-0.02, 0.0, 0.12, 0.22)], _jit(rng, _pick(rng, _JACKET + _DARK_CLOTH))))
        parts.append(Part([_ellipse(0.04, 0.0, 0.11, 0.09)], _jit(rng, _pick(rng, _HAIR))))
        a = float(rng.uniform(-0.6, 0.6))
        parts.append(Part([_segment((-1.1 * math.sin(a), -1.1 * math.cos(a)), (1.1 * math.sin(a), 1.1 * math.cos(a)),
                                    0.05)], np.array([0.1, 0.1, 0.1])))
        speed = float(rng.uniform(0.05, 0.2)) if rng.random() < 0.5 else 0.0
        shadow_h = 0.2
        width = max(beam, 2.2)
    else:
        transom = 0.85 if kind in ("motorboat", "rib") else 0.6
        hull = _hull(length, beam, transom=transom, bow_start=0.45 if kind != "sailboat" else 0.35)
        if kind == "rib":
            tube = _jit(rng, _pick(rng, [(0.25, 0.26, 0.28), (0.55, 0.56, 0.58), (0.95, 0.45, 0.08), (0.1, 0.1, 0.1)]))
            parts.append(Part([hull], tube))
            parts.append(Part([_scaled(hull, 0.72)], _jit(rng, (0.3, 0.3, 0.32))))
            parts.append(Part([_rect(-0.1 * length, 0.05 * length, -0.18 * beam, 0.18 * beam)],
                              _jit(rng, (0.85, 0.85, 0.85))))
        else:
            parts.append(Part([hull], hull_col))
            deck = _jit(rng, _pick(rng, [(0.95, 0.95, 0.94), (0.62, 0.45, 0.28), (0.75, 0.76, 0.77)]))
            parts.append(Part([_scaled(hull, 0.82)], deck))
            if kind == "motorboat" and rng.random() < 0.8:
                c0, c1 = -0.2 * length, float(rng.uniform(0.02, 0.15)) * length
                cab = _jit(rng, _pick(rng, [(0.96, 0.96, 0.96), (0.7, 0.72, 0.74), (0.2, 0.22, 0.25)]))
                parts.append(Part([_rect(c0, c1, -0.3 * beam, 0.3 * beam)], cab))
                parts.append(Part([_rect(c1 - 0.04 * length, c1, -0.28 * beam, 0.28 * beam)],
                                  np.array([0.08, 0.1, 0.12])))
            elif kind == "sailboat":
                parts.append(Part([_rect(-0.42 * length, -0.15 * length, -0.22 * beam, 0.22 * beam)],
                                  _jit(rng, (0.55, 0.5, 0.45))))
                parts.append(Part([_rect(-0.1 * length, 0.15 * length, -0.25 * beam, 0.25 * beam)],
                                  _jit(rng, (0.9, 0.9, 0.88))))
                parts.append(Part([_segment((0.12 * length, 0.0), (-0.35 * length, 0.0), 0.08)],
                                  np.array([0.75, 0.75, 0.78])))
            elif kind == "rowboat":
                for k in (-0.15, 0.15):
                    parts.append(Part([_rect(k * length - 0.1, k * length + 0.1, -0.4 * beam, 0.4 * beam)],
                                      _jit(rng, (0.45, 0.32, 0.2))))
        if kind in ("motorboat", "rib") and rng.random() < 0.85:
            parts.append(Part([_rect(-length / 2 - 0.35, -length / 2 + 0.05, -0.16, 0.16)],
                              _jit(rng, _pick(rng, [(0.1, 0.1, 0.1), (0.85, 0.85, 0.85), (0.3, 0.3, 0.32)]))))
        if kind in ("motorboat", "rib"):
            speed = float(rng.uniform(0.3, 1.0)) if rng.random() < 0.6 else 0.0
            shadow_h = float(rng.uniform(0.5, 1.5))
        elif kind == "sailboat":
            speed = float(rng.uniform(0.1, 0.3)) if rng.random() < 0.3 else 0.0
            shadow_h = 1.0
        else:
            speed = float(rng.uniform(0.05, 0.15)) if rng.random() < 0.3 else 0.0
        width = beam
    return ObjectSpec(2, kind, parts, length + 0.4, width, speed=speed, shadow_height_m=shadow_h,
                      splash=0.0, shade=0.12)


def _jetski(rng: np.random.Generator) -> ObjectSpec:
    length, beam = float(rng.uniform(2.2, 3.2)), float(rng.uniform(0.9, 1.2))
    hull_col = _jit(rng, _pick(rng, [(0.93, 0.93, 0.93), (0.08, 0.08, 0.09), (0.95, 0.8, 0.1), (0.85, 0.15, 0.1),
                                      (0.15, 0.35, 0.85)]))
    accent = _jit(rng, _pick(rng, [(0.95, 0.8, 0.1), (0.1, 0.1, 0.1), (0.85, 0.15, 0.1), (0.15, 0.55, 0.9)]))
    hull = _hull(length, beam, transom=0.8, bow_start=0.5)
    parts = [Part([hull], hull_col), Part([_scaled(hull, 0.7, (0.3, 0.0))], accent),
             Part([_rect(-0.95, 0.25, -0.2, 0.2)], np.array([0.07, 0.07, 0.08])),
             Part([_rect(0.42, 0.5, -0.38, 0.38)], np.array([0.1, 0.1, 0.1]))]
    if rng.random() < 0.85:
        jacket = rng.random() < 0.7
        torso = _jit(rng, _pick(rng, _JACKET)) if jacket else _jit(rng, _pick(rng, _DARK_CLOTH + _BRIGHT_CLOTH))
        skin = _jit(rng, _pick(rng, _SKIN))
        for side in (-1, 1):
            parts.append(Part([_segment((0.0, side * 0.2), (0.45, side * 0.34), 0.09, 0.08)], skin))
        parts.append(Part([_ellipse(-0.12, 0.0, 0.2, 0.24)], torso))
        parts.append(Part([_ellipse(-0.02, 0.0, 0.12, 0.1)], _jit(rng, _pick(rng, _HAIR + _CAPS))))
    speed = float(rng.uniform(0.4, 1.0)) if rng.random() < 0.85 else 0.0
    return ObjectSpec(3, "jetski", parts, length, beam, speed=speed, shadow_height_m=0.6, shade=0.15)


def _ring_contours(r_out: float, r_in: float, n: int = 28) -> List[np.ndarray]:
    return [_ellipse(0, 0, r_out, r_out, n), _ellipse(0, 0, r_in, r_in, n)]


def _lsa(rng: np.random.Generator) -> ObjectSpec:
    kind = _pick(rng, ["ring", "raft", "jacket"], [0.7, 0.18, 0.12])
    orange = _jit(rng, _pick(rng, [(1.0, 0.42, 0.05), (0.95, 0.3, 0.08), (0.98, 0.55, 0.1), (0.85, 0.12, 0.08)]))
    white = np.array([0.95, 0.95, 0.93])
    parts: List[Part] = []
    if kind == "ring":
        r = float(rng.uniform(0.3, 0.42))
        ri = r * float(rng.uniform(0.55, 0.62))
        parts.append(Part(_ring_contours(r, ri), orange))
        for k in range(4):
            a = k * np.pi / 2 + np.pi / 4
            t = np.linspace(a - 0.22, a + 0.22, 6)
            outer = np.stack([r * 1.01 * np.cos(t), r * 1.01 * np.sin(t)], 1)
            inner = np.stack([ri * 0.99 * np.cos(t[::-1]), ri * 0.99 * np.sin(t[::-1])], 1)
            parts.append(Part([np.concatenate([outer, inner])], white))
        size = 2 * r
        length = width = size
    elif kind == "raft":
        length = float(rng.uniform(1.2, 2.2))
        width = length * float(rng.uniform(0.7, 1.0))
        outline = _ellipse(0, 0, length / 2, width / 2, n=8, rot=np.pi / 8)
        parts.append(Part([outline], orange))
        inner = _jit(rng, _pick(rng, [(0.15, 0.15, 0.15), (0.8, 0.3, 0.05), (0.3, 0.3, 0.3)]))
        parts.append(Part([_scaled(outline, 0.72)], inner))
        if rng.random() < 0.5:
            parts.append(Part([_ellipse(0, 0, length * 0.3, width * 0.3, n=16)], _jit(rng, orange * 0.9)))
    else:
        length, width = float(rng.uniform(0.5, 0.65)), float(rng.uniform(0.4, 0.55))
        parts.append(Part([_ellipse(0, 0, length / 2, width / 2, n=12)], orange, tint=0.1))
        parts.append(Part([_rect(-0.02, 0.02, -width / 2, width / 2)], np.array([0.1, 0.1, 0.1])))
    return ObjectSpec(4, kind, parts, length, width, splash=float(rng.uniform(0.0, 0.15)), shadow_height_m=0.1,
                      shade=0.2)


def _buoy(rng: np.random.Generator) -> ObjectSpec:
    d = float(rng.uniform(1.45, 1.95))
    col = _jit(rng, _pick(rng, [(0.85, 0.1, 0.08), (0.05, 0.5, 0.15), (0.96, 0.82, 0.05), (1.0, 0.45, 0.05)]), 0.06)
    r = d / 2
    parts = [Part([_ellipse(0, 0, r, r, 24)], col)]
    if rng.random() < 0.4:  # white band / dark top mark
        parts.append(Part([_ellipse(0, 0, r * 0.55, r * 0.55, 20)],
                          np.array([0.92, 0.92, 0.92]) if rng.random() < 0.5 else np.array([0.1, 0.1, 0.1])))
    parts.append(Part([_ellipse(r * 0.3, r * 0.25, r * 0.3, r * 0.22, 12)], np.clip(col * 1.3 + 0.25, 0, 1)))
    return ObjectSpec(5, "buoy", parts, d, d, splash=float(rng.uniform(0.0, 0.2)), shadow_height_m=r, shade=0.3)


def build_object(category_id: int, rng: np.random.Generator) -> ObjectSpec:
    """A random object of class ``category_id`` (1..5) at physical size (not yet placed)."""
    builders = {1: _swimmer, 2: _boat, 3: _jetski, 4: _lsa, 5: _buoy}
    if category_id not in builders:
        raise ValueError(f"category_id: expected one of {sorted(builders)}, got {category_id!r}")
    return builders[category_id](rng)


def build_distractor(rng: np.random.Generator) -> ObjectSpec:
    """A floating non-target (category 0): plank, seaweed, foam blob or plastic. Never annotated."""
    kind = _pick(rng, ["plank", "weed", "foam", "plastic"], [0.25, 0.3, 0.3, 0.15])
    if kind == "plank":
        length, width = float(rng.uniform(0.3, 1.5)), float(rng.uniform(0.08, 0.25))
        parts = [Part([_rect(-length / 2, length / 2, -width / 2, width / 2)],
                      _jit(rng, _pick(rng, [(0.45, 0.33, 0.2), (0.3, 0.22, 0.15), (0.6, 0.55, 0.5)])), tint=0.2)]
    elif kind == "weed":
        r = float(rng.uniform(0.2, 0.9))
        length = width = 2 * r
        parts = [Part([_blob(r, rng, rough=0.6, elong=float(rng.uniform(1, 2.5)))],
                      _jit(rng, _pick(rng, [(0.18, 0.2, 0.08), (0.25, 0.2, 0.1), (0.1, 0.15, 0.08)])), tint=0.45,
                      alpha=0.85)]
    elif kind == "foam":
        r = float(rng.uniform(0.2, 1.0))
        length = width = 2 * r
        parts = [Part([_blob(r, rng, rough=0.7, elong=float(rng.uniform(1, 2)))], np.array([0.88, 0.9, 0.92]),
                      tint=0.3, alpha=float(rng.uniform(0.3, 0.65)))]
        # drawn into the sea's foam layer (soft, textured), not as a solid patch
        return ObjectSpec(0, kind, parts, length, width, shade=0.0, extra={"sea_layer": True})
    else:
        length, width = float(rng.uniform(0.1, 0.35)), float(rng.uniform(0.06, 0.15))
        parts = [Part([_ellipse(0, 0, length / 2, width / 2, 10)],
                      _jit(rng, _pick(rng, [(0.92, 0.92, 0.92), (0.3, 0.5, 0.85), (0.7, 0.85, 0.9)])), tint=0.2)]
    return ObjectSpec(0, kind, parts, length, width, shade=0.1)


# ---------------------------------------------------------------------------------------------------------------
# Rasterisation
# ---------------------------------------------------------------------------------------------------------------


@dataclass
class Raster:
    """An object's mask in its patch: ``mask[y - y0, x - x0]`` for ``y0 <= y < y0 + h``."""

    x0: int
    y0: int
    mask: np.ndarray  # bool [h, w]

    @property
    def area(self) -> int:
        return int(self.mask.sum())

    def bbox(self) -> Tuple[float, float, float, float]:
        """Tight ``(x1, y1, x2, y2)`` of the mask (pixel edges: ``x2 = last column + 1``)."""
        ys = np.flatnonzero(self.mask.any(axis=1))
        xs = np.flatnonzero(self.mask.any(axis=0))
        return (float(self.x0 + xs[0]), float(self.y0 + ys[0]), float(self.x0 + xs[-1] + 1),
                float(self.y0 + ys[-1] + 1))


def _patch_box(spec: ObjectSpec, height: int, width: int) -> Optional[Tuple[int, int, int, int]]:
    x1, y1, x2, y2 = spec.extent_px()
    px0, py0 = max(0, int(math.floor(x1)) - 1), max(0, int(math.floor(y1)) - 1)
    px1, py1 = min(width, int(math.ceil(x2)) + 2), min(height, int(math.ceil(y2)) + 2)
    if px1 <= px0 or py1 <= py0:
        return None
    return px0, py0, px1, py1


def _coverage(contours_px: List[np.ndarray], origin: Tuple[int, int], ph: int, pw: int, ss: int) -> np.ndarray:
    """Coverage in [0, 1] of the filled contours, ``[ph, pw]`` float32: a binary fill at ``ss`` x the resolution
    averaged down (cv2's LINE_AA fill grows shapes by about half a pixel per side, which biases small objects)."""
    buf = np.zeros((ph * ss, pw * ss), np.uint8)
    pts = [np.round(((c - np.asarray(origin, float)) * ss - 0.5) * 16.0).astype(np.int32) for c in contours_px]
    cv2.fillPoly(buf, pts, 255, lineType=cv2.LINE_8, shift=4)
    if ss > 1:
        buf = cv2.resize(buf, (pw, ph), interpolation=cv2.INTER_AREA)
    return buf.astype(np.float32) * np.float32(1.0 / 255.0)


def rasterize(spec: ObjectSpec, height: int, width: int, image: Optional[np.ndarray] = None) -> Optional[Raster]:
    """Rasterise ``spec`` in its patch; with ``image`` (uint8 RGB ``[H, W, 3]``) also draw it there in place.

    The mask depends on the geometry only, so a layout-only pass and a full render give the same annotations.

    Returns:
        Raster or None when the object falls outside the image.
    """
    box = _patch_box(spec, height, width)
    if box is None:
        return None
    x0, y0, x1, y1 = box
    ph, pw = y1 - y0, x1 - x0
    ext = max(ph, pw)
    # cv2 fills pixel centres in [round(a), round(b)]: half a (sub)pixel too much per side; at ss x that bias is
    # 0.5 / ss px, well under 1 % of the area for every size below
    ss = 16 if ext < 32 else (8 if ext < 128 else (4 if ext < 512 else (2 if ext < 1024 else 1)))
    cover = np.zeros((ph, pw), np.float32)
    covers = []
    for part in spec.parts:
        a = _coverage([spec.to_pixels(c) for c in part.contours], (x0, y0), ph, pw, ss)
        if part.in_mask:
            np.maximum(cover, a, out=cover)
        covers.append(a)
    mask = cover > 0.5
    if image is not None and not spec.extra.get("sea_layer", False):
        patch = image[y0:y1, x0:x1].astype(np.float32) * np.float32(1.0 / 255.0)
        water = np.median(patch.reshape(-1, 3), axis=0)
        # sun-side shading across the object (a simple sense of relief)
        yy, xx = np.mgrid[0:ph, 0:pw].astype(np.float32)
        direction = spec.extra.get("light_dir", 0.7)
        ramp = ((xx - pw / 2) * math.cos(direction) + (yy - ph / 2) * math.sin(direction)) / max(ext, 1)
        gain = (1.0 + spec.shade * 2.0 * ramp)[..., None]
        soft = max(0.0, 0.03 * min(spec.scale))  # submerged parts: edges blurred by ~3 cm of water
        for part, a in zip(spec.parts, covers):
            if part.tint >= 0.5 and soft > 0.4:
                a = cv2.GaussianBlur(a, (0, 0), soft)
            col = (part.color * (1 - part.tint) + water * part.tint).astype(np.float32)
            a3 = (a * np.float32(part.alpha))[..., None]
            patch += (col[None, None, :] * gain - patch) * a3
        image[y0:y1, x0:x1] = np.clip(patch * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return Raster(x0, y0, mask)


# ---------------------------------------------------------------------------------------------------------------
# Effects on the sea (compose resolution)
# ---------------------------------------------------------------------------------------------------------------


def _blend_into(dst: np.ndarray, contours: List[Tuple[List[np.ndarray], float]], blur_px: float,
                texture_px: float = 0.0, rng: Optional[np.random.Generator] = None, contrast: float = 1.0) -> None:
    """Draw filled ``(contours, value)`` into ``dst`` (max-combined) after a local Gaussian blur.

    With ``texture_px > 0`` the result is broken up by a smooth random field of that grain (foam is never uniform):
    ``value * clip(1 - contrast / 2 + contrast * noise, 0, 1)``.
    """
    hh, ww = dst.shape
    allpts = np.concatenate([c for cs, _ in contours for c in cs])
    pad = int(math.ceil(3 * blur_px)) + 2
    x0 = max(0, int(math.floor(allpts[:, 0].min())) - pad)
    y0 = max(0, int(math.floor(allpts[:, 1].min())) - pad)
    x1 = min(ww, int(math.ceil(allpts[:, 0].max())) + pad)
    y1 = min(hh, int(math.ceil(allpts[:, 1].max())) + pad)
    if x1 - x0 < 1 or y1 - y0 < 1:
        return
    buf = np.zeros((y1 - y0, x1 - x0), np.float32)
    off = np.array([x0, y0], float)
    for cs, val in contours:
        pts = [np.round((c - off - 0.5) * 16).astype(np.int32) for c in cs]
        cv2.fillPoly(buf, pts, float(val), lineType=cv2.LINE_AA, shift=4)
    if blur_px > 0.3:
        buf = cv2.GaussianBlur(buf, (0, 0), blur_px)
    if texture_px > 0 and rng is not None:
        bh, bw = buf.shape
        gh = max(2, int(math.ceil(bh / max(texture_px, 1.0))) + 1)
        gw = max(2, int(math.ceil(bw / max(texture_px, 1.0))) + 1)
        small = rng.random((gh, gw), dtype=np.float32)
        tex = cv2.resize(small, (bw, bh), interpolation=cv2.INTER_CUBIC)
        buf *= np.clip(1.0 - contrast / 2 + contrast * tex, 0.0, 1.0)
    np.maximum(dst[y0:y1, x0:x1], buf, out=dst[y0:y1, x0:x1])


def draw_effects(spec: ObjectSpec, foam: np.ndarray, shadow: np.ndarray, factor: int, sun_zenith: float,
                 sun_azimuth: float, rng: np.random.Generator) -> None:
    """Wake, bow wave, splash and shadow of ``spec`` into the compose-resolution ``foam`` and ``shadow`` layers.

    Wakes: a turbulent centre trail behind the stern widening and fading over ``L (1.5 + 6 speed)`` and the two
    Kelvin arms (19.5°) from the bow shoulders, broken up by random texture. Shadows: the hull outline shifted away
    from the sun by ``height tan(zenith)``, faint (water shows shadows weakly), blurred.
    """
    L, B = spec.length_m, spec.width_m
    px_per_m = max(spec.scale) / factor
    if spec.shadow_height_m > 0 and spec.category_id in (2, 3, 5):
        off = math.tan(sun_zenith) * spec.shadow_height_m
        base = spec.parts[0].contours[0]
        c, s = math.cos(spec.angle), math.sin(spec.angle)
        # shadow falls away from the sun; express the ground offset in object-local coordinates
        gx, gy = -off * math.cos(sun_azimuth), -off * math.sin(sun_azimuth)
        lu, lv = gx * c + gy * s, -gx * s + gy * c
        shifted = base + np.array([lu, lv])
        _blend_into(shadow, [([spec.to_pixels(shifted, factor)], 0.16)], max(0.5, 0.12 * B * px_per_m))
    if spec.speed > 0:
        v = spec.speed
        lw = L * (1.5 + 6.0 * v)
        stern = -L / 2
        segs = []
        n = 10
        for i in range(n):
            a0, a1 = i / n, (i + 1) / n
            u0, u1 = stern - a0 * lw, stern - a1 * lw
            w0, w1 = 0.3 * B + a0 * lw * 0.1, 0.3 * B + a1 * lw * 0.1
            val = (0.8 * v + 0.1) * (1 - a0) ** 2
            segs.append(([spec.to_pixels(np.array([[u0, -w0], [u1, -w1], [u1, w1], [u0, w0]]), factor)], val))
            # Kelvin arms (19.5 deg) from the bow shoulders
            for side in (-1, 1):
                k0, k1 = a0 * (lw + L) * 0.6, a1 * (lw + L) * 0.6
                p0 = np.array([L * 0.25 - k0, side * (B / 2 + k0 * 0.354)])
                p1 = np.array([L * 0.25 - k1, side * (B / 2 + k1 * 0.354)])
                segs.append(([spec.to_pixels(_segment(p0, p1, 0.1 * B + 0.05), factor)], 0.45 * val))
        _blend_into(foam, segs, max(0.6, 0.1 * B * px_per_m), texture_px=max(1.5, 0.35 * px_per_m), rng=rng,
                    contrast=1.6)
        hull = spec.parts[0].contours[0]
        _blend_into(foam, [([spec.to_pixels(_scaled(hull, 1.1, (L * 0.1, 0.0)), factor)], 0.4 * v + 0.15)],
                    max(0.5, 0.08 * B * px_per_m), texture_px=max(1.5, 0.25 * px_per_m), rng=rng, contrast=1.4)
    if spec.extra.get("sea_layer", False):
        part = spec.parts[0]
        _blend_into(foam, [([spec.to_pixels(c, factor) for c in part.contours], part.alpha)],
                    max(0.5, 0.1 * spec.width_m * px_per_m), texture_px=max(1.5, 0.12 * px_per_m), rng=rng,
                    contrast=1.5)
    if spec.splash > 0:
        r = 0.35 * max(L, B) + 0.1
        center = np.array([L * 0.2 if spec.category_id == 1 else 0.0, 0.0])
        blob = _blob(r, rng, n=20, rough=0.8) + center
        _blend_into(foam, [([spec.to_pixels(blob, factor)], spec.splash)], max(0.5, 0.3 * r * px_per_m),
                    texture_px=max(1.5, 0.15 * px_per_m), rng=rng, contrast=1.8)
