"""OMPL 2.x (nanobind bindings) behind the :class:`~cpad.planning.Planner` protocol.

State spaces: ``"realvector"`` (x, y), ``"dubins"`` and ``"reedsshepp"`` (SE2 with the
vehicle's minimum turning radius). Validity is the map's inflated free space for the footprint,
rasterised once per query (:class:`~cpad.planning.Raster`); motions are checked at half a cell.
Objective: plain path length (OMPL's own) or length + extra cost from a
:class:`~cpad.planning.CostModel`, read from the same raster. OMPL's RNG is seeded before
anything in the query draws from it, so ``max_iterations`` gives the same path for the same seed.
"""

from __future__ import annotations

import math
import time
from typing import Any, Sequence

import numpy as np

from .._deps import require
from ..geometry import Path
from .costs import CostModel
from .protocol import PlanResult, PlanStatus, Raster, check_budget, check_point

__all__ = ["OmplPlanner", "SPACES", "PLANNERS"]

SPACES = ("realvector", "dubins", "reedsshepp")
PLANNERS = ("rrtstar", "bitstar", "prmstar", "informedrrtstar", "rrtconnect", "rrt")
_CLASS = {"rrtstar": "RRTstar", "bitstar": "BITstar", "prmstar": "PRMstar",
          "informedrrtstar": "InformedRRTstar", "rrtconnect": "RRTConnect", "rrt": "RRT"}
# RRT* and its informed variant need symmetric distance: not for Dubins / Reeds-Shepp.
_DEFAULT_PLANNER = {"realvector": "rrtstar", "dubins": "bitstar", "reedsshepp": "prmstar"}


def _ompl():
    ompl = require("ompl", "plan")
    from ompl import base as ob, geometric as og, util as ou

    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    return ompl, ob, og, ou


class OmplPlanner:
    """Sampling-based optimal planning with OMPL.

    Parameters
    ----------
    radius : float
        Footprint radius [m] (a disc; bound a polygon by its circumscribed disc).
    space : {"realvector", "dubins", "reedsshepp"}
    turning_radius : float
        Minimum turning radius [m] for the SE2 spaces.
    planner : str or None
        One of :data:`PLANNERS`; default RRT* in 2D, BIT* for Dubins, PRM* for Reeds-Shepp.
    max_iterations : int or None
        Stop after this many planner iterations (or the time budget, whichever first); with a
        seed this makes the result reproducible.
    approximate : bool
        Return OMPL's approximate solutions (status APPROXIMATE). When False (default) a query
        that ends without reaching the goal is a TIMEOUT with no path.
    simplify, smooth : bool
        Shortcut the path (OMPL's ``simplifyMax``); B-spline smoothing (2D only, keeps
        validity); SE2 paths are then interpolated along their curves at half-cell steps.
    resolution : float or None
        Raster cell [m] (default: the map's).
    unknown_is_free : bool or None
        Passed to ``map.is_free`` when not None.
    """

    name = "ompl"

    def __init__(self, radius: float = 0.0, *, space: str = "realvector",
                 turning_radius: float = 1.0, planner: str | None = None,
                 max_iterations: int | None = None, approximate: bool = False,
                 simplify: bool = True, smooth: bool = True, resolution: float | None = None,
                 goal_tolerance: float | None = None,
                 unknown_is_free: bool | None = None) -> None:
        if not (math.isfinite(radius) and radius >= 0):
            raise ValueError(f"radius must be a non-negative number [m], got {radius!r}")
        if space not in SPACES:
            raise ValueError(f"space must be one of {SPACES}, got {space!r}")
        if space != "realvector" and not (math.isfinite(turning_radius) and turning_radius > 0):
            raise ValueError(f"turning_radius must be positive [m], got {turning_radius!r}")
        planner = planner or _DEFAULT_PLANNER[space]
        if planner not in PLANNERS:
            raise ValueError(f"planner must be one of {PLANNERS}, got {planner!r}")
        if space != "realvector" and planner in ("rrtstar", "informedrrtstar", "rrtconnect"):
            raise ValueError(f"planner {planner!r} needs a symmetric space; {space!r} is not")
        if max_iterations is not None and (int(max_iterations) != max_iterations or max_iterations < 1):
            raise ValueError(f"max_iterations must be a positive integer, got {max_iterations!r}")
        self.radius = float(radius)
        self.space = space
        self.turning_radius = float(turning_radius)
        self.planner = planner
        self.max_iterations = None if max_iterations is None else int(max_iterations)
        self.approximate = approximate
        self.simplify = simplify
        self.smooth = smooth
        self.resolution = resolution
        self.goal_tolerance = goal_tolerance
        self.unknown_is_free = unknown_is_free

    def raster(self, map: Any) -> Raster:
        return Raster(map, self.radius, resolution=self.resolution,
                      unknown_is_free=self.unknown_is_free)

    # ------------------------------------------------------------------------------------
    def plan(self, start: Sequence[float], goal: Sequence[float], map: Any,
             cost: CostModel | None = None, *, time_budget: float = 1.0, seed: int = 0,
             raster: Raster | None = None) -> PlanResult:
        """Plan from ``start`` to ``goal``: (x, y) [m], or (x, y, yaw) [rad] for SE2 (a missing
        yaw points at the other end). ``time_budget`` [s] bounds the planner's search (the
        raster, simplification and smoothing come on top: see :attr:`PlanResult.time`)."""
        t0 = time.perf_counter()
        budget = check_budget(time_budget)
        s = check_point("start", start)
        g = check_point("goal", goal)
        if np.allclose(s[:2], g[:2]) and (self.space == "realvector" or len(s) < 3 or len(g) < 3
                                          or math.isclose(s[2], g[2])):
            raise ValueError(f"start and goal coincide at {s.tolist()}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        cost = cost or CostModel()
        R = raster if raster is not None else self.raster(map)

        def done(st, path=None, c=math.inf, headings=None):
            return PlanResult(st, path, c, time.perf_counter() - t0, headings)

        if not (R.valid(s[:2])[0] and R.exact_valid(s[:2])):
            return done(PlanStatus.INVALID_START)
        if not (R.valid(g[:2])[0] and R.exact_valid(g[:2])):
            return done(PlanStatus.INVALID_GOAL)
        se2 = self.space != "realvector"
        if se2:
            toward = math.atan2(g[1] - s[1], g[0] - s[0])
            s = np.array([s[0], s[1], s[2] if len(s) > 2 else toward])
            g = np.array([g[0], g[1], g[2] if len(g) > 2 else toward])
            for v in (s, g):  # OMPL's SO2 bounds are [-pi, pi)
                v[2] = (v[2] + math.pi) % (2 * math.pi) - math.pi

        _, ob, og, ou = _ompl()
        # Seed before any RNG of this query exists (planner, samplers, simplifier): OMPL reseeds
        # its seed generator and logs an error that only means "not the first seed"; hush it.
        ou.setLogLevel(ou.LogLevel.LOG_NONE)
        ou.RNG.setSeed(int(seed) + 1)  # OMPL takes 0 as "pick a random seed"
        ou.setLogLevel(ou.LogLevel.LOG_WARN)

        if self.space == "realvector":
            sp = ob.RealVectorStateSpace(2)
        elif self.space == "dubins":
            sp = ob.DubinsStateSpace(self.turning_radius)
        else:
            sp = ob.ReedsSheppStateSpace(self.turning_radius)
        x0, y0, x1, y1 = R.bounds
        b = ob.RealVectorBounds(2)
        b.setLow(0, x0)
        b.setHigh(0, x1)
        b.setLow(1, y0)
        b.setHigh(1, y1)
        sp.setBounds(b)
        ss = og.SimpleSetup(sp)
        pv = R.point_valid
        if se2:
            ss.setStateValidityChecker(lambda st: pv(st.getX(), st.getY()))
        else:
            ss.setStateValidityChecker(lambda st: pv(st[0], st[1]))
        si = ss.getSpaceInformation()
        extent = max(sp.getMaximumExtent(), R.resolution)
        si.setStateValidityCheckingResolution(min(0.5, 0.5 * R.resolution / extent))

        a, z = sp.allocState(), sp.allocState()
        for st, v in ((a, s), (z, g)):
            if se2:
                st.setXY(float(v[0]), float(v[1]))
                st.setYaw(float(v[2]))
            else:
                st[0], st[1] = float(v[0]), float(v[1])
        tol = self.goal_tolerance if self.goal_tolerance is not None else 0.5 * R.resolution
        ss.setStartAndGoalStates(a, z, float(tol))

        extra_grid = None
        if cost.is_length:
            obj = ob.PathLengthOptimizationObjective(si)
        else:
            W, H = R.width, R.height
            extra_grid = cost.extra(R.centres(np.column_stack(
                [np.tile(np.arange(W), H), np.repeat(np.arange(H), W)]))).reshape(H, W)
            obj = _make_objective(ob, si, R, extra_grid, se2)
        ss.setOptimizationObjective(obj)
        pl = getattr(og, _CLASS[self.planner])(si)
        if hasattr(pl, "setRange") and self.planner in ("rrtstar", "informedrrtstar", "rrt",
                                                        "rrtconnect"):
            pl.setRange(max(4 * R.resolution, 0.1 * extent))
        ss.setPlanner(pl)
        ss.setup()

        deadline = time.perf_counter() + budget
        if self.max_iterations is None:
            ptc = ob.timedPlannerTerminationCondition(budget)
        else:
            count = [0]
            cap = self.max_iterations

            def stop() -> bool:
                count[0] += 1
                return count[0] > cap or time.perf_counter() > deadline

            ptc = ob.PlannerTerminationCondition(stop)
        status = ss.solve(ptc).getStatus()
        T = ob.PlannerStatus.PlannerStatusType
        kind = {T.EXACT_SOLUTION: PlanStatus.EXACT,
                T.APPROXIMATE_SOLUTION: PlanStatus.APPROXIMATE,
                T.INVALID_START: PlanStatus.INVALID_START,
                T.INVALID_GOAL: PlanStatus.INVALID_GOAL,
                T.INFEASIBLE: PlanStatus.INFEASIBLE}.get(status, PlanStatus.TIMEOUT)
        if kind is PlanStatus.APPROXIMATE and not self.approximate:
            kind = PlanStatus.TIMEOUT
        if not kind:
            ss.clear()
            return done(kind)
        path = ss.getSolutionPath()
        if self.simplify:
            ss.getPathSimplifier().simplifyMax(path)
        if self.smooth and not se2:
            ss.getPathSimplifier().smoothBSpline(path, 3)
        if se2:
            length = path.length()
            path.interpolate(max(2, int(math.ceil(length / (0.5 * R.resolution))) + 1))
        n = path.getStateCount()
        if se2:
            arr = np.array([(path.getState(i).getX(), path.getState(i).getY(),
                             path.getState(i).getYaw()) for i in range(n)])
        else:
            arr = np.array([(path.getState(i)[0], path.getState(i)[1]) for i in range(n)])
        ss.clear()
        xy = arr[:, :2]
        if kind is PlanStatus.EXACT:
            xy[0], xy[-1] = s[:2], g[:2]
        keep = np.ones(len(xy), dtype=bool)
        keep[1:] = np.any(np.diff(xy, axis=0) != 0.0, axis=1)
        xy, arr = xy[keep], arr[keep]
        if len(xy) < 2:
            return done(PlanStatus.TIMEOUT)
        out = Path(xy, name="ompl path")
        return done(kind, out, cost.path_cost(out.points), arr[:, 2].copy() if se2 else None)


def _make_objective(ob, si, R: Raster, extra_grid: np.ndarray, se2: bool):
    """Length (the space's metric: Dubins / Reeds-Shepp length in SE2) times one plus the mean
    extra cost along the chord, sampled from ``extra_grid`` every ``max(res / 2, 0.2 m)``. The heuristic
    is the metric itself: admissible since the extra cost is non-negative."""
    x0, y0 = R.bounds[0], R.bounds[1]
    res, W, H = R.resolution, R.width, R.height
    step = max(0.5 * res, 0.2)  # [m] cost sampling: the cost field is smooth at this scale

    def xy(st):
        return (st.getX(), st.getY()) if se2 else (st[0], st[1])

    rows = extra_grid.tolist()  # pure-Python lookups: numpy's per-call overhead dominates here

    def mean_extra(p, q) -> float:
        dx, dy = q[0] - p[0], q[1] - p[1]
        n = max(2, int(math.hypot(dx, dy) / step) + 2)
        tot = 0.0
        for k in range(n):
            t = k / (n - 1)
            ix = min(max(int((p[0] + t * dx - x0) / res), 0), W - 1)
            iy = min(max(int((p[1] + t * dy - y0) / res), 0), H - 1)
            tot += rows[iy][ix]
        return tot / n

    class _Objective(ob.OptimizationObjective):
        def stateCost(self, st):
            return ob.Cost(0.0)

        def motionCost(self, s1, s2):
            return ob.Cost(si.distance(s1, s2) * (1.0 + mean_extra(xy(s1), xy(s2))))

        def motionCostHeuristic(self, s1, s2):
            return ob.Cost(si.distance(s1, s2))

    return _Objective(si)
