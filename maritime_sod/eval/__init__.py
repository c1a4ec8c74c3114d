"""COCO evaluation (thesis metrics and the official SeaDronesSee protocol), see :mod:`.coco_eval`."""
from .coco_eval import *  # noqa: F401,F403
from . import coco_eval
from .matching import MatchResult, coco_match
from .rescue import recall_at_fppi, recall_at_fppi_interval, rescue_key
from .stats import CocoAP, MatchTable, bootstrap_indices, paired_bootstrap, percentile_interval, resample_coco
from .analysis import ERROR_TYPES, ErrorAnalysis, analyze_errors, false_positive_causes
from . import analysis, matching, rescue, stats
from .mot import evaluate_mot, read_mot, write_mot, MOT_KEYS
from . import mot

__all__ = list(coco_eval.__all__) + list(mot.__all__)
__all__ += ["MatchResult", "coco_match", "recall_at_fppi", "recall_at_fppi_interval", "rescue_key", "CocoAP",
            "MatchTable", "bootstrap_indices", "paired_bootstrap", "percentile_interval", "resample_coco", "ERROR_TYPES",
            "ErrorAnalysis", "analyze_errors", "false_positive_causes"]
