"""Physically scaled synthetic UAV images of the sea, with SeaDronesSee-style COCO annotations.

Objects (swimmers, boats, jet-skis, life-saving appliances, buoys) are drawn at their real size through the
camera's GSD (:mod:`maritime_sod.tiling.camera`), nadir or moderately oblique (per-row GSD, :mod:`.geometry`), on
a procedural sea whose look varies enough to defeat a fixed threshold (:mod:`.sea`). Not imported by
:mod:`maritime_sod.data`; import it on demand::

    from maritime_sod.data.synthetic import generate_dataset
    ann = generate_dataset("out/synth", recipe="quick")
"""
from .dataset import JPEG_QUALITY, RENDERER_VERSION, generate_annotations, generate_dataset, make_contact_sheet
from .geometry import ViewGeometry
from .objects import ObjectSpec, Part, build_distractor, build_object
from .recipes import RECIPES, CameraSpec, ImagePlan, Recipe, get_recipe, plan_images
from .scene import SDS_VAL_CLASS_FREQ, SceneConfig, SceneResult, mask_to_rle, render, render_scene
from .sea import SEA_CONDITIONS, SeaCondition, get_sea_condition
from .prepare import prepare_synthetic_data

__all__ = [
    "generate_dataset", "generate_annotations", "make_contact_sheet", "JPEG_QUALITY", "RENDERER_VERSION",
    "ViewGeometry", "ObjectSpec", "Part", "build_object", "build_distractor",
    "RECIPES", "Recipe", "CameraSpec", "ImagePlan", "get_recipe", "plan_images",
    "SceneConfig", "SceneResult", "render_scene", "render", "mask_to_rle", "SDS_VAL_CLASS_FREQ",
    "SEA_CONDITIONS", "SeaCondition", "get_sea_condition", "prepare_synthetic_data",
]
