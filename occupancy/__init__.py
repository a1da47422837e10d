"""occupancy — a Bayesian occupancy grid that maps static obstacles and hands moving ones on.

>>> from occupancy import GridSpec, OccupancyGrid
>>> grid = OccupancyGrid(GridSpec.from_bounds(0, 0, 20, 20, 0.05))

``grid.insert_scan(pose, angles, ranges, max_range, t=...)`` fuses a 2D scan and returns the
moving objects it saw as ``cpad.Observation`` batches; ``grid.static_map()`` is the frozen static
map planners query (``is_free``, ``clearance``, ``inflated_free``, ``cast_rays``). Map files:
:mod:`occupancy.io`; pictures: :mod:`occupancy.plot`; scores: :mod:`occupancy.evaluate`.
"""

from __future__ import annotations

from typing import Any

from .grid import DynamicModel, OccupancyGrid, Scan, ScanUpdate, SensorModel
from .spec import GridSpec
from .static_map import StaticMap

__all__ = ["GridSpec", "OccupancyGrid", "SensorModel", "DynamicModel", "Scan", "ScanUpdate",
           "StaticMap", "read_map", "write_map", "to_occupancy_grid", "from_occupancy_grid",
           "OccupancyGridMsg", "moving_cell_scores", "plot_map", "Mapper"]

_LAZY = {"read_map": "io", "write_map": "io", "to_occupancy_grid": "io",
         "from_occupancy_grid": "io", "OccupancyGridMsg": "io",
         "moving_cell_scores": "evaluate", "plot_map": "plot", "Mapper": "mapper"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'occupancy' has no attribute {name!r}")
