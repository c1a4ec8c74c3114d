"""COCO evaluation (thesis metrics and the official SeaDronesSee protocol), see :mod:`.coco_eval`."""
from .coco_eval import *  # noqa: F401,F403
from . import coco_eval
from .mot import evaluate_mot, read_mot, write_mot, MOT_KEYS
from . import mot

__all__ = list(coco_eval.__all__) + list(mot.__all__)
