"""Tiling math: camera geometry, altitude-aware scaling (DSS), the tile slicer, box ops, merging, crop planning.

Every public name of the submodules is re-exported here (``maritime_sod.tiling.tile_grid`` etc.).
"""
from .camera import *  # noqa: F401,F403
from .scaling import *  # noqa: F401,F403
from .boxes import *  # noqa: F401,F403
from .grid import *  # noqa: F401,F403
from .merge import *  # noqa: F401,F403
from .crops import *  # noqa: F401,F403
from . import boxes, camera, crops, grid, merge, scaling

__all__ = camera.__all__ + scaling.__all__ + boxes.__all__ + grid.__all__ + merge.__all__ + crops.__all__
