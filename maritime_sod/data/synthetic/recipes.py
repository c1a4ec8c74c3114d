"""Dataset recipes: which cameras, altitudes, gimbal pitches and sea conditions a synthetic set mixes.

Registry :data:`RECIPES` (``get_recipe(name)``):

- ``default``: the benchmark test set, 40 images mixing cameras and altitudes like SeaDronesSee: DJI Mavic 4K
  5-150 m (most), M210 1080p 5-60 m (a few), Trinity 20 MP and multispectral 50-260 m (nadir); about 12 % of the
  images without altitude (``meta: null``: most Trinity 20 MP frames, as in the real data, and some M210 ones);
  class mix of SeaDronesSee val; 1-11 objects per image (mean 6), swimmers partly in groups.
- ``train``: the same distribution from a different seed stream, 400 images (detector training).
- ``quick``: 4 small images (1920x1080 and 1230x930) for tests.
- ``background``: 200 object-free images across all sea conditions (distractors included) for the VAE.

Cameras, null-meta images and sea conditions are assigned by quota (largest remainder), so a small set still has
the intended shares; altitudes and pitches are drawn per image.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Tuple

import numpy as np

from ...registry import Registry
from ...tiling.camera import get_camera
from .scene import SceneConfig
from .sea import SEA_CONDITIONS

__all__ = ["CameraSpec", "Recipe", "RECIPES", "get_recipe", "ImagePlan", "plan_images"]


@dataclass(frozen=True)
class CameraSpec:
    """One camera's share of a recipe.

    Attributes:
        camera (str): camera preset name.
        weight (float): share of the images.
        altitude_m (tuple of float): altitude range (m).
        log_altitude (bool): draw altitudes log-uniformly (else uniformly).
        nadir_fraction (float): share of nadir images (pitch 90); the others draw a pitch in ``pitch_deg``.
        pitch_deg (tuple of float): oblique pitch range (degrees, within [45, 90]).
        meta_null_fraction (float): share of this camera's images written with ``meta: null`` (no altitude).
        meta_schema (str): ``"video"`` (``height_above_takeoff(meter)``, ``gimbal_pitch(degrees)``) or
            ``"multispectral"`` (``altitude``, ``gimbal_pitch``), the two SeaDronesSee schemas.
    """

    camera: str
    weight: float
    altitude_m: Tuple[float, float]
    log_altitude: bool = True
    nadir_fraction: float = 1.0
    pitch_deg: Tuple[float, float] = (45.0, 89.0)
    meta_null_fraction: float = 0.0
    meta_schema: str = "video"

    def __post_init__(self) -> None:
        get_camera(self.camera)
        lo, hi = self.altitude_m
        if not (0 < lo <= hi):
            raise ValueError(f"altitude_m: expected 0 < low <= high, got {self.altitude_m}")
        if self.meta_schema not in ("video", "multispectral"):
            raise ValueError(f"meta_schema: expected 'video' or 'multispectral', got {self.meta_schema!r}")


@dataclass(frozen=True)
class Recipe:
    """A synthetic dataset recipe.

    Attributes:
        name (str): registry name.
        num_images (int): default number of images.
        stream (int): seed stream: recipes with the same ``seed`` but different streams draw different images.
        cameras (tuple of CameraSpec): camera mix.
        scene (SceneConfig): objects and distractors.
        background (bool): object-free images.
        sea_conditions (tuple of str): conditions, assigned in equal shares.
        description (str): one line.
    """

    name: str
    num_images: int
    stream: int
    cameras: Tuple[CameraSpec, ...]
    scene: SceneConfig = field(default_factory=SceneConfig)
    background: bool = False
    sea_conditions: Tuple[str, ...] = tuple(SEA_CONDITIONS)
    description: str = ""


_SDS_CAMERAS = (
    CameraSpec("dji_mavic_4k", 0.60, (5.0, 150.0), nadir_fraction=0.5),
    CameraSpec("dji_m210_1080p", 0.10, (5.0, 60.0), nadir_fraction=0.5, meta_null_fraction=0.25),
    CameraSpec("trinity_20mp", 0.15, (50.0, 260.0), log_altitude=False, meta_null_fraction=0.7),
    CameraSpec("trinity_multispectral", 0.15, (50.0, 260.0), log_altitude=False, meta_schema="multispectral"),
)

#: Recipes by name.
RECIPES: Registry = Registry("recipe", {
    r.name: r
    for r in (
        Recipe("default", 40, 0, _SDS_CAMERAS, description="benchmark test set, SeaDronesSee-like mix"),
        Recipe("train", 400, 1, _SDS_CAMERAS, description="detector training set, same mix, other seed stream"),
        Recipe("quick", 4, 2, (
            CameraSpec("dji_m210_1080p", 0.5, (8.0, 40.0), nadir_fraction=0.5, meta_null_fraction=0.5),
            CameraSpec("trinity_multispectral", 0.5, (50.0, 120.0), log_altitude=False,
                       meta_schema="multispectral"),
        ), description="4 small images for tests"),
        Recipe("background", 200, 3, _SDS_CAMERAS, background=True,
               description="object-free sea (with distractors) for VAE training"),
    )
})


def get_recipe(name: str) -> Recipe:
    """The recipe called ``name``; ValueError listing the known names otherwise."""
    if isinstance(name, Recipe):
        return name
    return RECIPES.get(name)


def _quotas(weights: List[float], n: int) -> List[int]:
    """Largest-remainder apportionment of ``n`` items by ``weights``."""
    w = np.asarray(weights, float)
    exact = w / w.sum() * n
    base = np.floor(exact).astype(int)
    rest = n - int(base.sum())
    order = np.argsort(-(exact - base), kind="stable")
    base[order[:rest]] += 1
    return base.tolist()


@dataclass(frozen=True)
class ImagePlan:
    """What one image of a recipe will be."""

    index: int
    camera: str
    altitude_m: float
    gimbal_pitch_deg: float
    meta_null: bool
    meta_schema: str
    sea_condition: str
    seed: np.random.SeedSequence


def plan_images(recipe: Recipe, seed: int, num_images: int) -> List[ImagePlan]:
    """Per-image camera, altitude, pitch, condition and seed of a recipe (deterministic from ``seed``)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), recipe.stream]))
    counts = _quotas([c.weight for c in recipe.cameras], num_images)
    cams: List[Tuple[int, bool]] = []
    for ci, (spec, k) in enumerate(zip(recipe.cameras, counts)):
        nulls = int(math.floor(spec.meta_null_fraction * k + 0.5))
        cams += [(ci, j < nulls) for j in range(k)]
    order = rng.permutation(len(cams))
    conds = [recipe.sea_conditions[i % len(recipe.sea_conditions)] for i in range(num_images)]
    conds = [conds[i] for i in rng.permutation(num_images)]
    plans = []
    for idx in range(num_images):
        ci, null = cams[int(order[idx])]
        spec = recipe.cameras[ci]
        img_ss = np.random.SeedSequence([int(seed), recipe.stream, idx])
        plan_ss, scene_ss = img_ss.spawn(2)
        r = np.random.default_rng(plan_ss)
        lo, hi = spec.altitude_m
        alt = float(np.exp(r.uniform(math.log(lo), math.log(hi)))) if spec.log_altitude else float(r.uniform(lo, hi))
        pitch = 90.0 if r.random() < spec.nadir_fraction else float(r.uniform(*spec.pitch_deg))
        plans.append(ImagePlan(idx, spec.camera, round(alt, 2), round(pitch, 1), null, spec.meta_schema, conds[idx],
                               scene_ss))
    return plans
