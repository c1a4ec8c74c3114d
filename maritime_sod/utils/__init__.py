"""Deprecated package kept for compatibility: `maritime_sod.utils.progress` is `maritime_sod.progress`."""
