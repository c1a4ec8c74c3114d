"""Deprecated location: the progress bar lives in `maritime_sod.progress` (re-exported here for compatibility)."""
from ..progress import progress

__all__ = ["progress"]
