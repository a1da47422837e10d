"""cpad.planning — single-robot path planning over an occupancy map, with motion-aware costs,
and replanning of a coordination.

- :class:`Planner` protocol: ``plan(start, goal, map, cost=None, *, time_budget, seed) ->
  PlanResult(status, path, cost, time)``; :class:`PlanStatus` is truthy only for solutions.
- :class:`GridDijkstra` (old name ``GridAStar``): deterministic 8-connected shortest paths
  over the map's raster (tests, fallback).
- :class:`OmplPlanner`: OMPL 2.x (RealVector 2D, Dubins or Reeds-Shepp SE2), RRT*/BIT*/PRM*,
  seeded, simplified and smoothed. OMPL is imported only when it plans.
- :class:`CostModel`, :class:`Penalty`: length + weight x density integral + region penalties.
- :func:`plan_around`, :func:`improve`: a mission controller's replan, and the builder's
  conflict-reducing replanning of a :class:`~cpad.builder.Coordination`.
- :func:`plan_fleet`: from starts and goals to a feasible coordination (paths, build, repair),
  a :class:`FleetPlan` outcome; :func:`from_timed_paths`: a MAPF solver's timed paths as a
  coordination executed in the solver's order (on trails); :func:`solve_mapf`: LaCAM with
  PIBT on a grid of cells (:class:`MapfSolution`, :func:`check_mapf`), no dependency.
- Maps without sensor data: :class:`CellMap` (a grid of cells; :mod:`.movingai` reads
  MovingAI maps and scenarios), :class:`FreeSpace` (a rectangle with polygonal obstacles).

``import cpad.planning`` loads neither OMPL, shapely, pymapf nor the builder.
"""

from __future__ import annotations

import importlib
from typing import Any

from .costs import CostModel, Penalty, penalties_along
from .grid_astar import GridAStar, GridDijkstra
from .protocol import MapLike, PlanResult, PlanStatus, Planner, Raster, map_frame

__all__ = ["Planner", "PlanResult", "PlanStatus", "MapLike", "Raster", "map_frame", "CostModel",
           "Penalty", "penalties_along", "GridDijkstra", "GridAStar", "OmplPlanner", "plan_around",
           "improve", "Change", "ImproveReport", "expected_times", "plan_fleet", "FleetPlan",
           "FleetStatus", "FleetSettings", "CellMap", "FreeSpace", "from_timed_paths", "TimedPlan",
           "solve_on_grid", "solve_mapf", "check_mapf", "MapfSolution"]

_LAZY = {"OmplPlanner": "ompl_backend", "plan_around": "replan", "improve": "replan",
         "Change": "replan", "ImproveReport": "replan", "expected_times": "replan",
         "plan_fleet": "fleet", "FleetPlan": "fleet", "FleetStatus": "fleet",
         "FleetSettings": "fleet", "CellMap": "maps",
         "FreeSpace": "maps", "from_timed_paths": "timed", "TimedPlan": "timed",
         "solve_on_grid": "timed", "MapfSolution": "lacam"}
_RENAMED = {"solve_mapf": ("lacam", "solve"), "check_mapf": ("mapf_check", "check")}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    if name in _RENAMED:
        mod, attr = _RENAMED[name]
        return getattr(importlib.import_module(f".{mod}", __name__), attr)
    raise AttributeError(f"module 'cpad.planning' has no attribute {name!r}")
