"""One synthetic UAV image of the sea: layout (where objects go) and rendering (what the pixels look like).

Two random streams are spawned from the seed: the **layout** stream places objects and distractors and picks
their appearance; the **render** stream draws the sea, sparkles and noise. Masks depend on the layout only, so
``render_scene(..., layout_only=True)`` returns exactly the annotations of the full render without drawing any
pixel (used to check class and size statistics quickly).

Pipeline of a render (3840x2160 in about a second on a 2-core CPU, JPEG encoding included):

1. layout: objects at physical size through the per-row ground scale (:mod:`.geometry`), non-overlapping, fully
   inside the image; swimmers partly in groups; their masks (-> boxes, areas, RLE);
2. sea at compose resolution (<= 1920 px wide): spectral waves in metres, whitecaps, streaks, glitter, haze
   (:mod:`.sea`), plus object wakes, splashes and shadows;
3. upsample to the native size (uint8), full-resolution glitter sparkles, objects and distractors drawn in their
   patches, Gaussian blur, sensor noise, and for some images an earlier JPEG compression.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple, Union

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from ...classes import TARGET_CLASS_IDS
from ...tiling.camera import Camera, get_camera
from .geometry import ViewGeometry
from .objects import ObjectSpec, Raster, build_distractor, build_object, draw_effects, rasterize
from .sea import SEA_CONDITIONS, get_sea_condition, sample_sea_params, sea_fields, shade_sea

__all__ = ["SceneConfig", "SceneResult", "render_scene", "render", "mask_to_rle", "SDS_VAL_CLASS_FREQ", "add_sparkles",
           "add_sensor_noise"]

#: Class frequencies of SeaDronesSee ODv2 val (share of boxes): swimmer 6206, boat 2214, jetski 320, life-saving
#: 330, buoy 560 of 9630.
SDS_VAL_CLASS_FREQ: Dict[int, float] = {1: 0.644, 2: 0.230, 3: 0.033, 4: 0.034, 5: 0.058}

SeedLike = Union[int, np.random.SeedSequence]


@dataclass(frozen=True)
class SceneConfig:
    """What goes into a scene.

    Attributes:
        class_weights (dict): category id -> relative frequency of objects (default: SeaDronesSee val).
        objects_per_image (tuple of int): inclusive range of the number of objects tried per image (uniform).
        swimmer_group_prob (float): probability that a swimmer joins the previous swimmer's group.
        group_radius_m (tuple of float): distance range (m) of a group member to the group's first swimmer.
        distractors_per_image (tuple of int): inclusive range of non-target debris items (never annotated).
        sea_conditions (tuple of str): conditions to draw from when none is given.
        min_area_px (int): objects whose mask covers fewer pixels are left out (not drawn, not annotated).
        max_extent (float): largest object extent as a fraction of the image's shorter side.
        place_tries (int): placement attempts per object.
    """

    class_weights: Dict[int, float] = field(default_factory=lambda: dict(SDS_VAL_CLASS_FREQ))
    objects_per_image: Tuple[int, int] = (1, 11)
    swimmer_group_prob: float = 0.55
    group_radius_m: Tuple[float, float] = (1.2, 6.0)
    distractors_per_image: Tuple[int, int] = (0, 6)
    sea_conditions: Tuple[str, ...] = tuple(SEA_CONDITIONS)
    min_area_px: int = 6
    max_extent: float = 0.8
    place_tries: int = 40

    def __post_init__(self) -> None:
        bad = sorted(set(self.class_weights) - set(TARGET_CLASS_IDS))
        if bad:
            raise ValueError(f"class_weights: expected keys in {TARGET_CLASS_IDS}, got {bad}")
        if any(w < 0 for w in self.class_weights.values()) or sum(self.class_weights.values()) <= 0:
            raise ValueError(f"class_weights: expected non-negative weights with a positive sum, got "
                             f"{self.class_weights}")
        lo, hi = self.objects_per_image
        if not (0 <= lo <= hi):
            raise ValueError(f"objects_per_image: expected 0 <= low <= high, got {self.objects_per_image}")
        for name in self.sea_conditions:
            get_sea_condition(name)


@dataclass
class SceneResult:
    """A rendered (or laid-out) scene.

    Attributes:
        image (ndarray[H, W, 3] uint8 RGB or None): None for ``layout_only``.
        annotations (list of dict): ``bbox`` (x1, y1, x2, y2 float, tight around the mask), ``category_id``,
            ``segmentation`` (COCO RLE, counts as str), ``area`` (mask pixels), ``kind`` (object sub-type).
        sea_condition (str): the condition name.
        gimbal_pitch_deg (float), altitude_m (float), camera (str).
        num_distractors (int): non-target items drawn.
        distractors (list of dict): the drawn non-target items, ``bbox`` (x1, y1, x2, y2 float) and ``kind``
            (never annotated as objects; recorded so that training can pick hard negatives and error analysis can
            name the cause of a false positive).
    """

    image: Optional[np.ndarray]
    annotations: List[dict]
    sea_condition: str
    altitude_m: float
    gimbal_pitch_deg: float
    camera: str
    num_distractors: int = 0
    distractors: List[dict] = field(default_factory=list)


def mask_to_rle(raster: Raster, height: int, width: int) -> dict:
    """COCO RLE (``counts`` as str) of a patch mask placed in a ``height`` x ``width`` image.

    Built from the patch only: the column-major run lengths of the full image follow from the patch's columns
    (an ``H x w`` strip) plus the empty columns before and after it.
    """
    ph, pw = raster.mask.shape
    strip = np.zeros((height, pw), np.uint8)
    strip[raster.y0:raster.y0 + ph] = raster.mask
    flat = strip.ravel(order="F")
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds).astype(np.int64)
    if flat[0] == 1:
        runs = np.concatenate([[0], runs])
    runs[0] += raster.x0 * height
    tail = (width - raster.x0 - pw) * height
    if tail:
        if len(runs) % 2 == 1:  # ends with a run of zeros
            runs[-1] += tail
        else:
            runs = np.concatenate([runs, [tail]])
    rle = mask_utils.frPyObjects({"size": [height, width], "counts": runs.tolist()}, height, width)
    return {"size": [int(height), int(width)], "counts": rle["counts"].decode("ascii")}


def _seed_sequence(seed: SeedLike) -> np.random.SeedSequence:
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected a non-negative int, got {seed!r}")
    return np.random.SeedSequence(int(seed))


# ---------------------------------------------------------------------------------------------------------------
# Layout
# ---------------------------------------------------------------------------------------------------------------


def _boxes_overlap(a: Tuple[float, float, float, float], boxes: List[Tuple[float, float, float, float]],
                   margin: float) -> bool:
    for b in boxes:
        if a[0] - margin < b[2] and b[0] < a[2] + margin and a[1] - margin < b[3] and b[1] < a[3] + margin:
            return True
    return False


def _place(spec: ObjectSpec, geom: ViewGeometry, rng: np.random.Generator, placed: List[Tuple[float, ...]],
           cfg: SceneConfig, anchor: Optional[Tuple[float, float]] = None) -> bool:
    """Find a position for ``spec`` (fully inside, no overlap, not too big or too small); set it in place."""
    w, h = geom.width, geom.height
    limit = cfg.max_extent * min(w, h)
    area_m2 = spec.area_m2()
    for _ in range(cfg.place_tries):
        if anchor is None:
            cx, cy = float(rng.uniform(0, w)), float(rng.uniform(0, h))
        else:
            dist = float(rng.uniform(*cfg.group_radius_m))
            a = float(rng.uniform(0, 2 * math.pi))
            sx0, sy0 = geom.scale_at_row(np.array([anchor[1]]))
            cx = anchor[0] + dist * math.cos(a) * float(sx0[0])
            cy = anchor[1] - dist * math.sin(a) * float(sy0[0])
            if not (0 <= cx < w and 0 <= cy < h):
                continue
        sx, sy = geom.scale_at_row(np.array([cy]))
        spec.center = (cx, cy)
        spec.angle = float(rng.uniform(0, 2 * math.pi))
        spec.scale = (float(sx[0]), float(sy[0]))
        if area_m2 * spec.scale[0] * spec.scale[1] < cfg.min_area_px:
            continue
        box = spec.extent_px()
        if box[0] < 1 or box[1] < 1 or box[2] > w - 1 or box[3] > h - 1:
            continue
        if max(box[2] - box[0], box[3] - box[1]) > limit:
            continue
        margin = 0.3 * spec.scale[0] + 2.0
        if _boxes_overlap(box, placed, margin):
            continue
        placed.append(box)
        return True
    return False


def _layout(geom: ViewGeometry, cfg: SceneConfig, rng: np.random.Generator, background: bool,
            num_objects: Optional[int]) -> Tuple[List[ObjectSpec], List[ObjectSpec]]:
    """Objects (annotated) and distractors of one scene, placed."""
    ids = sorted(cfg.class_weights)
    p = np.array([cfg.class_weights[i] for i in ids], float)
    p /= p.sum()
    if background:
        n = 0
    elif num_objects is not None:
        n = int(num_objects)
    else:
        n = int(rng.integers(cfg.objects_per_image[0], cfg.objects_per_image[1] + 1))
    classes = [ids[i] for i in rng.choice(len(ids), size=n, p=p)] if n else []
    # big things first, swimmers last (so groups fill the gaps)
    order = sorted(range(n), key=lambda i: {2: 0, 3: 1, 4: 2, 5: 3, 1: 4}[classes[i]])
    placed: List[Tuple[float, ...]] = []
    objects: List[ObjectSpec] = []
    light_dir = float(rng.uniform(0, 2 * math.pi))
    anchor: Optional[Tuple[float, float]] = None
    for i in order:
        cid = classes[i]
        join = cid == 1 and anchor is not None and rng.random() < cfg.swimmer_group_prob
        for _attempt in range(3):  # a new object (new size) if it does not fit at this altitude
            spec = build_object(cid, rng)
            spec.extra["light_dir"] = light_dir
            if _place(spec, geom, rng, placed, cfg, anchor if join else None):
                objects.append(spec)
                if cid == 1 and not join:
                    anchor = spec.center
                break
    distractors: List[ObjectSpec] = []
    lo, hi = cfg.distractors_per_image
    for _ in range(int(rng.integers(lo, hi + 1)) if hi > 0 else 0):
        spec = build_distractor(rng)
        spec.extra["light_dir"] = light_dir
        if _place(spec, geom, rng, placed, cfg):
            distractors.append(spec)
    return objects, distractors


# ---------------------------------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------------------------------


def add_sparkles(img: np.ndarray, glitter: Optional[np.ndarray], factor: int, strength: float,
              rng: np.random.Generator) -> None:
    """Full-resolution sun-glint sparkles where the compose-resolution glitter field is high."""
    if glitter is None or strength <= 0:
        return
    h, w = img.shape[:2]
    prob = np.clip(glitter * glitter * np.float32(0.04 * strength), 0.0, 0.5)
    u = rng.random(prob.shape, dtype=np.float32)
    ys, xs = np.nonzero(u < prob)
    if ys.size == 0:
        return
    ys = np.minimum(ys * factor + rng.integers(0, factor, ys.size), h - 1)
    xs = np.minimum(xs * factor + rng.integers(0, factor, xs.size), w - 1)
    val = rng.uniform(180, 255, ys.size).astype(np.float32)
    cur = img[ys, xs].astype(np.float32)
    img[ys, xs] = np.maximum(cur, val[:, None] * np.array([1.0, 0.98, 0.93], np.float32)).astype(np.uint8)
    # a second, dimmer pixel next to the brightest ones (glints are rarely single pixels)
    big = val > 225
    if big.any():
        y2 = np.minimum(ys[big] + 1, h - 1)
        x2 = np.minimum(xs[big] + rng.integers(0, 2, int(big.sum())), w - 1)
        cur2 = img[y2, x2].astype(np.float32)
        img[y2, x2] = np.maximum(cur2, 0.75 * val[big, None]).astype(np.uint8)


def add_sensor_noise(img: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """Add sensor noise in place (saturating): a Gaussian tile of odd size (about a quarter of the image,
    numpy-seeded) laid with a random phase; cheaper than full-size noise and without visible period at these
    levels."""
    h, w = img.shape[:2]
    th, tw = min(h, h // 2 + 7), min(w, w // 2 + 13)
    tile = np.rint(rng.standard_normal((th, tw, 3), dtype=np.float32) * np.float32(std)).astype(np.int16)
    oy, ox = int(rng.integers(th)), int(rng.integers(tw))
    for y in range(-oy, h, th):
        for x in range(-ox, w, tw):
            y0, x0 = max(y, 0), max(x, 0)
            y1, x1 = min(y + th, h), min(x + tw, w)
            view = img[y0:y1, x0:x1]
            view[...] = cv2.add(view, tile[y0 - y:y1 - y, x0 - x:x1 - x], dtype=cv2.CV_8U)
    return img


def render(camera: Union[str, Camera], altitude_m: float, gimbal_pitch_deg: float = 90.0, seed: SeedLike = 0,
           config: Optional[SceneConfig] = None, sea_condition: Optional[str] = None,
           num_objects: Optional[int] = None, background: bool = False, layout_only: bool = False) -> SceneResult:
    """Render one scene (see :func:`render_scene`); returns a :class:`SceneResult` with all details."""
    cam = get_camera(camera) if not isinstance(camera, Camera) else camera
    if isinstance(altitude_m, bool) or not isinstance(altitude_m, (int, float, np.floating, np.integer)) or \
            not (math.isfinite(float(altitude_m)) and altitude_m > 0):
        raise ValueError(f"altitude_m: expected a positive finite number of metres, got {altitude_m!r}")
    if num_objects is not None and (isinstance(num_objects, bool) or int(num_objects) != num_objects
                                    or num_objects < 0):
        raise ValueError(f"num_objects: expected None or an int >= 0, got {num_objects!r}")
    cfg = config if config is not None else SceneConfig()
    ss = _seed_sequence(seed)
    layout_ss, render_ss = ss.spawn(2)
    rng_layout = np.random.default_rng(layout_ss)
    rng = np.random.default_rng(render_ss)
    if sea_condition is None:
        sea_condition = cfg.sea_conditions[int(rng_layout.integers(len(cfg.sea_conditions)))]
    cond = get_sea_condition(sea_condition)
    w, h = cam.width, cam.height
    geom = ViewGeometry(w, h, float(altitude_m), float(gimbal_pitch_deg), float(cam.gsd(float(altitude_m))))
    objects, distractors = _layout(geom, cfg, rng_layout, background, num_objects)

    rasters: List[Optional[Raster]] = [rasterize(o, h, w) for o in objects]
    keep = [i for i, r in enumerate(rasters) if r is not None and r.area >= cfg.min_area_px]
    objects = [objects[i] for i in keep]
    annotations = []
    for i, o in zip(keep, objects):
        r = rasters[i]
        annotations.append({"bbox": list(r.bbox()), "category_id": int(o.category_id),
                            "segmentation": mask_to_rle(r, h, w), "area": r.area, "kind": o.kind})
    drawn = []
    for o in distractors:
        r = rasterize(o, h, w)
        if r is not None and r.area > 0:
            drawn.append({"bbox": [float(v) for v in r.bbox()], "kind": o.kind})
    result = SceneResult(None, annotations, cond.name, float(altitude_m), float(gimbal_pitch_deg), cam.name,
                         len(distractors), drawn)
    if layout_only:
        return result

    params = sample_sea_params(cond, geom, rng)
    fields = sea_fields(geom, params, rng)
    hc, wc = fields.slope_x.shape
    foam = np.zeros((hc, wc), np.float32)
    shadow = np.zeros((hc, wc), np.float32)
    for o in objects + distractors:
        draw_effects(o, foam, shadow, fields.factor, params.sun_zenith, params.sun_azimuth, rng)
    col, glitter = shade_sea(geom, fields, params, rng, foam, shadow)
    small = cv2.convertScaleAbs(col, alpha=255.0)
    img = small if fields.factor == 1 and small.shape[:2] == (h, w) else \
        cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    add_sparkles(img, glitter, fields.factor, params.glitter, rng)
    for o in distractors + objects:
        rasterize(o, h, w, image=img)
    if params.blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), params.blur_sigma)
    add_sensor_noise(img, params.noise_std, rng)
    if params.jpeg_pre_quality is not None:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, params.jpeg_pre_quality])
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)  # channel order is kept as is (RGB stays RGB)
    result.image = img
    return result


def render_scene(camera: Union[str, Camera], altitude_m: float, gimbal_pitch_deg: float = 90.0,
                 seed: SeedLike = 0, config: Optional[SceneConfig] = None, sea_condition: Optional[str] = None,
                 num_objects: Optional[int] = None, background: bool = False, layout_only: bool = False
                 ) -> Tuple[Optional[np.ndarray], List[dict]]:
    """Render a UAV image of the sea with objects at their physical size.

    Args:
        camera (str or Camera): a preset name of :mod:`maritime_sod.tiling.camera` or a Camera (native size used).
        altitude_m (float): altitude above the sea in metres, > 0.
        gimbal_pitch_deg (float): 90 = nadir; down to 45 (oblique: objects shrink towards the top of the image).
        seed (int or SeedSequence): the same seed gives the same image, byte for byte.
        config (SceneConfig, optional): class mix, objects per image, distractors.
        sea_condition (str, optional): a name of :data:`SEA_CONDITIONS` (default: drawn from the config's).
        num_objects (int, optional): number of objects to try to place (default: drawn from the config).
        background (bool): no objects (distractors are still drawn: they are not targets).
        layout_only (bool): skip all pixels; the annotations are those of the full render.

    Returns:
        (image, annotations): ``image`` uint8 RGB ``[H, W, 3]`` (None with ``layout_only``); ``annotations`` list of
        dict with ``bbox`` (x1, y1, x2, y2 float pixels), ``category_id``, ``segmentation`` (COCO RLE, counts str),
        ``area`` (mask pixels) and ``kind``.
    """
    res = render(camera, altitude_m, gimbal_pitch_deg, seed, config, sea_condition, num_objects, background,
                 layout_only)
    return res.image, res.annotations



