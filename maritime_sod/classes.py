"""The one place for class names and ids (SeaDronesSee Object Detection v2 convention).

Category 0 (``ignored``) marks regions that evaluation must not count; it is never predicted.
"""
from __future__ import annotations

from typing import Dict, List

__all__ = ["CLASS_NAMES", "CLASS_IDS", "NUM_CLASSES", "TARGET_CLASS_IDS", "CLASS_COLORS", "class_name",
           "coco_categories"]

#: id -> name, as in SeaDronesSee ODv2.
CLASS_NAMES: Dict[int, str] = {
    0: "ignored",
    1: "swimmer",
    2: "boat",
    3: "jetski",
    4: "life_saving_appliances",
    5: "buoy",
}
#: name -> id.
CLASS_IDS: Dict[str, int] = {v: k for k, v in CLASS_NAMES.items()}
#: Number of classes a detector head is built for, background/ignored id 0 included (torchvision convention).
NUM_CLASSES: int = len(CLASS_NAMES)
#: The ids that are real targets (evaluated, predicted).
TARGET_CLASS_IDS: List[int] = [1, 2, 3, 4, 5]
#: id -> RGB drawing colour (annotated detections, contact sheets, track videos), distinct on blue-green sea.
CLASS_COLORS: Dict[int, tuple] = {0: (128, 128, 128), 1: (255, 50, 50), 2: (40, 190, 255), 3: (255, 220, 40),
                                  4: (255, 140, 0), 5: (80, 255, 80)}


def class_name(class_id: int) -> str:
    """Name of a class id; raises ``ValueError`` for an unknown id."""
    try:
        return CLASS_NAMES[int(class_id)]
    except KeyError:
        raise ValueError(f"class_id: expected one of {sorted(CLASS_NAMES)}, got {class_id!r}") from None


def coco_categories(include_ignored: bool = True) -> List[dict]:
    """COCO ``categories`` list for annotation files the project writes."""
    ids = sorted(CLASS_NAMES) if include_ignored else TARGET_CLASS_IDS
    return [{"id": i, "name": CLASS_NAMES[i], "supercategory": "maritime"} for i in ids]
