"""The planner interface: what a planner takes (a map, a cost), what it returns (a status value
and a path), and the raster both backends plan over.

A *map* is any object with

* ``is_free(points, radius) -> (N,) bool``: a disc of ``radius`` [m] at each point is clear;
* ``clearance(points) -> (N,) float``: distance [m] to the nearest blocked cell (optional);
* a frame: ``bounds = (xmin, ymin, xmax, ymax)`` [m] and ``resolution`` [m], or a ``spec``
  with ``resolution``, ``width``, ``height`` and ``origin`` (occupancy's ``GridSpec``), as
  ``occupancy.OccupancyGrid`` and ``occupancy.StaticMap`` have.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any, Protocol, Sequence, runtime_checkable

import numpy as np

from .. import limits
from ..errors import InputError
from ..geometry import Path

__all__ = ["PlanStatus", "PlanResult", "Planner", "MapLike", "Raster", "map_frame",
           "check_point", "check_budget"]


class PlanStatus(str, Enum):
    """Outcome of a planning query; truthy only when a path came back (as OMPL's)."""

    EXACT = "exact"                  # reaches the goal
    APPROXIMATE = "approximate"      # ends as near the goal as the planner got
    TIMEOUT = "timeout"              # the time budget ran out with nothing
    INFEASIBLE = "infeasible"        # proven (grid) or found (OMPL) to have no solution
    INVALID_START = "invalid_start"  # start outside the map or in collision
    INVALID_GOAL = "invalid_goal"    # goal outside the map or in collision

    def __bool__(self) -> bool:
        return self in (PlanStatus.EXACT, PlanStatus.APPROXIMATE)


@dataclass(frozen=True)
class PlanResult:
    """``status``; ``path`` (None unless ``status``); ``cost`` of the path under the query's cost
    model ([m]-equivalent; ``inf`` without a path); ``time`` spent planning [s] (wall clock);
    ``headings`` (N,) [rad] at the path's waypoints for SE2 planners, else None."""

    status: PlanStatus
    path: Path | None
    cost: float
    time: float
    headings: np.ndarray | None = None

    def __bool__(self) -> bool:
        return bool(self.status)


@runtime_checkable
class MapLike(Protocol):
    def is_free(self, points: Any, radius: float = 0.0) -> np.ndarray: ...


class Planner(Protocol):
    """Plans one robot's path over a map.

    ``start``/``goal`` are (x, y) [m] or (x, y, yaw) [m, m, rad] (yaw is used by SE2 planners);
    ``cost`` a :class:`~cpad.planning.costs.CostModel` (None: length only).
    """

    def plan(self, start: Sequence[float], goal: Sequence[float], map: Any, cost: Any = None, *,
             time_budget: float = 1.0, seed: int = 0) -> PlanResult: ...


def check_point(name: str, p: Any, dims: tuple[int, ...] = (2, 3)) -> np.ndarray:
    """``p`` as a finite float vector of one of ``dims`` lengths, else an InputError (a
    ValueError) naming it."""
    try:
        a = np.asarray(p, dtype=float).ravel()
    except (TypeError, ValueError):
        raise InputError(f"{name} must be (x, y) or (x, y, yaw) numbers, got {p!r}") from None
    if a.size not in dims or not np.isfinite(a).all():
        raise InputError(f"{name} must be (x, y) or (x, y, yaw) finite numbers, got {p!r}")
    return a


def check_budget(time_budget: float) -> float:
    if isinstance(time_budget, bool) or not isinstance(time_budget, (int, float)) \
            or not math.isfinite(time_budget) or time_budget <= 0:
        raise InputError(f"time_budget must be a positive number of seconds, got {time_budget!r}")
    return float(time_budget)


def map_frame(m: Any) -> tuple[tuple[float, float, float, float], float]:
    """``((xmin, ymin, xmax, ymax), resolution)`` [m] of a map (see module docstring)."""
    if not callable(getattr(m, "is_free", None)):
        raise TypeError(f"map must have is_free(points, radius), got {type(m).__name__}")
    if hasattr(m, "bounds") and hasattr(m, "resolution"):
        b = tuple(float(v) for v in m.bounds)
        res = float(m.resolution)
    elif hasattr(m, "spec"):
        s = m.spec
        res = float(s.resolution)
        ox, oy, yaw = (tuple(s.origin) + (0.0,))[:3]
        w, h = s.width * res, s.height * res
        c, si = math.cos(yaw), math.sin(yaw)
        xs = [ox + c * u - si * v for u, v in ((0, 0), (w, 0), (0, h), (w, h))]
        ys = [oy + si * u + c * v for u, v in ((0, 0), (w, 0), (0, h), (w, h))]
        b = (min(xs), min(ys), max(xs), max(ys))
    else:
        raise TypeError(f"map {type(m).__name__} has neither bounds+resolution nor spec")
    if len(b) != 4 or not all(math.isfinite(v) for v in b) or b[2] <= b[0] or b[3] <= b[1]:
        raise InputError(f"map bounds must be (xmin, ymin, xmax, ymax) with max > min, got {b}")
    if not (math.isfinite(res) and res > 0):
        raise InputError(f"map resolution must be positive [m], got {res!r}")
    return b, res


class Raster:
    """The map's free space for one footprint radius, sampled once on a regular grid.

    ``free[iy, ix]`` is ``map.is_free(centre, radius)`` at cell centre
    ``(xmin + (ix + 0.5) res, ymin + (iy + 0.5) res)``. Both backends plan over this, so a
    validity query during planning is an array lookup, not a call into the map.
    """

    def __init__(self, m: Any, radius: float, *, resolution: float | None = None,
                 unknown_is_free: bool | None = None) -> None:
        if not (math.isfinite(radius) and radius >= 0):
            raise InputError(f"footprint radius must be a non-negative number [m], got {radius!r}")
        bounds, res = map_frame(m)
        if resolution is not None:
            if not (math.isfinite(resolution) and resolution > 0):
                raise InputError(f"resolution must be positive [m], got {resolution!r}")
            res = float(resolution)
        self.map = m
        self.radius = float(radius)
        self.bounds = bounds
        self.resolution = res
        self.unknown_is_free = unknown_is_free
        x0, y0, x1, y1 = bounds
        w, h = max(1.0, round((x1 - x0) / res)), max(1.0, round((y1 - y0) / res))
        if w * h > limits.MAX_GRID_CELLS:   # refused before anything is allocated
            raise InputError(f"map of {x1 - x0:g} x {y1 - y0:g} m at resolution {res:g} m is "
                             f"{w:.0f} x {h:.0f} cells, over the limit of "
                             f"{limits.MAX_GRID_CELLS} (cpad.limits.MAX_GRID_CELLS); give the "
                             "map a coarser resolution")
        self.width, self.height = int(w), int(h)
        xs = x0 + (np.arange(self.width) + 0.5) * res
        ys = y0 + (np.arange(self.height) + 0.5) * res
        gx, gy = np.meshgrid(xs, ys)
        centres = np.column_stack([gx.ravel(), gy.ravel()])
        free = self._query(centres)
        self.free = free.reshape(self.height, self.width)
        self.free.setflags(write=False)

    def _query(self, pts: np.ndarray) -> np.ndarray:
        if self.unknown_is_free is None:
            out = self.map.is_free(pts, self.radius)
        else:
            out = self.map.is_free(pts, self.radius, unknown_is_free=self.unknown_is_free)
        out = np.asarray(out, dtype=bool).ravel()
        if out.shape != (len(pts),):
            raise ValueError(f"map.is_free returned shape {out.shape} for {len(pts)} points")
        return out

    def graph8(self):
        """The 8-connected graph of the free cells (no corner cutting), built once: a CSR
        template ``T`` whose stored entry ``k`` is directed edge ``perm[k]`` of ``rr -> cc``
        (flat cell ids) with length ``base`` [m]; a search sets ``T.data = weights[perm]``."""
        if getattr(self, "_graph8", None) is None:
            from scipy.sparse import coo_matrix

            H, W = self.free.shape
            free, ids = self.free, np.arange(H * W).reshape(H, W)
            rows, cols, lens = [], [], []
            for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
                ys0, ys1 = max(0, -dy), H - max(0, dy)
                xs0, xs1 = max(0, -dx), W - max(0, dx)
                a = (slice(ys0, ys1), slice(xs0, xs1))
                b = (slice(ys0 + dy, ys1 + dy), slice(xs0 + dx, xs1 + dx))
                ok = free[a] & free[b]
                if dx and dy:  # no corner cutting: both side cells free
                    ok &= free[ys0:ys1, xs0 + dx:xs1 + dx] & free[ys0 + dy:ys1 + dy, xs0:xs1]
                rows.append(ids[a][ok])
                cols.append(ids[b][ok])
                lens.append(np.full(int(ok.sum()), (math.sqrt(2.0) if dx and dy else 1.0)
                                    * self.resolution))
            r, c, ln = np.concatenate(rows), np.concatenate(cols), np.concatenate(lens)
            rr, cc, base = np.concatenate([r, c]), np.concatenate([c, r]), np.concatenate([ln, ln])
            T = coo_matrix((np.arange(1, len(rr) + 1, dtype=float), (rr, cc)),
                           shape=(H * W, H * W)).tocsr()
            self._graph8 = (T, T.data.astype(np.int64) - 1, rr, cc, base)
        return self._graph8

    def centres(self, cells: np.ndarray) -> np.ndarray:
        """World points (N, 2) [m] of cells (N, 2) given as ``(ix, iy)``."""
        c = np.asarray(cells, dtype=float).reshape(-1, 2)
        return np.column_stack([self.bounds[0] + (c[:, 0] + 0.5) * self.resolution,
                                self.bounds[1] + (c[:, 1] + 0.5) * self.resolution])

    def cell_of(self, points: Any) -> np.ndarray:
        """Cells ``(ix, iy)`` (N, 2) of world points; may lie outside (see :meth:`inside`)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        return np.floor(np.column_stack([(p[:, 0] - self.bounds[0]) / self.resolution,
                                         (p[:, 1] - self.bounds[1]) / self.resolution])
                        ).astype(np.int64)

    def inside(self, cells: np.ndarray) -> np.ndarray:
        c = np.asarray(cells).reshape(-1, 2)
        return (c[:, 0] >= 0) & (c[:, 0] < self.width) & (c[:, 1] >= 0) & (c[:, 1] < self.height)

    def valid(self, points: Any) -> np.ndarray:
        """(N,) bool: each point lies in the raster on a free cell."""
        c = self.cell_of(points)
        ok = self.inside(c)
        out = np.zeros(len(c), dtype=bool)
        out[ok] = self.free[c[ok, 1], c[ok, 0]]
        return out

    def point_valid(self, x: float, y: float) -> bool:
        """Scalar :meth:`valid` (for per-state callbacks)."""
        ix = math.floor((x - self.bounds[0]) / self.resolution)
        iy = math.floor((y - self.bounds[1]) / self.resolution)
        return 0 <= ix < self.width and 0 <= iy < self.height and bool(self.free[iy, ix])

    def exact_valid(self, point: Sequence[float]) -> bool:
        """The map's own answer at one point (not the raster's cell centre)."""
        return bool(self._query(np.asarray(point, dtype=float).reshape(1, 2))[0])

    def segment_valid(self, p0: Sequence[float], p1: Sequence[float]) -> bool:
        """Every point of the straight segment (checked at half-cell steps) is valid."""
        a, b = np.asarray(p0, float)[:2], np.asarray(p1, float)[:2]
        n = max(2, int(math.ceil(np.hypot(*(b - a)) / (0.5 * self.resolution))) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        return bool(self.valid(a + t * (b - a)).all())
