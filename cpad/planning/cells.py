"""The grids :func:`~cpad.planning.plan_fleet` routes and prices paths on: cells with flat ids
``iy * W + ix``, either the 4-connected centres of a :class:`~cpad.planning.CellMap` or the
raster of any planning map for one footprint (8-connected
:class:`~cpad.planning.GridDijkstra`, shortened)."""

from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np

from ..geometry import Path
from .costs import CostModel
from .grid_astar import GridDijkstra
from .maps import CellMap
from .protocol import PlanResult, PlanStatus, Raster, check_point

__all__ = ["Space", "Cells4", "Raster8", "SpacePlanner", "PARKED_STUB"]

PARKED_STUB = 0.01  # [m] length of the path of a robot whose start is its goal


# --- the grids paths run over --------------------------------------------------------------
class Space:
    """Cells paths are priced on: ``n`` cells with flat ids ``iy * W + ix``."""

    W: int
    H: int
    step: float  # [m] cell side

    @property
    def n(self) -> int:
        return self.W * self.H

    def ids(self, points: Any) -> np.ndarray:
        """Flat ids of the cells under points (clipped to the grid)."""
        c = self.cell_of(points)
        return np.clip(c[:, 1], 0, self.H - 1) * self.W + np.clip(c[:, 0], 0, self.W - 1)

    def _densify(self, pts: np.ndarray) -> np.ndarray:
        """The polyline's points every half cell (at most), its vertices kept."""
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        if len(pts) < 2:
            return pts
        seg = np.hypot(*np.diff(pts, axis=0).T)
        if seg.sum() <= 2 * PARKED_STUB:
            return pts
        n = np.maximum(1, np.ceil(seg / (0.5 * self.step)).astype(np.int64))
        t = np.concatenate([np.arange(k) / k for k in n.tolist()] + [[1.0]])
        i = np.concatenate([np.full(k, j) for j, k in enumerate(n.tolist())] + [[len(seg) - 1]])
        return pts[i] + t[:, None] * (pts[i + 1] - pts[i])

    def along(self, path: Path) -> np.ndarray:
        """Flat ids of the cells a path visits."""
        return np.unique(self.ids(self._densify(path.points)))

    def near(self, pts: Any, dist: float) -> np.ndarray:
        """Flat ids of the cells whose centres lie within ``dist`` [m] of a polyline (sampled
        every half cell)."""
        q = self._densify(pts)
        m = int(math.ceil(dist / self.step))
        off = np.array([(dx, dy) for dy in range(-m, m + 1) for dx in range(-m, m + 1)])
        cand = self.cell_of(q)[:, None, :] + off[None, :, :]            # (nq, noff, 2)
        ctr = self._centres(cand.reshape(-1, 2)).reshape(cand.shape)
        close = ((ctr - q[:, None, :]) ** 2).sum(axis=2) <= dist * dist + 1e-9
        c = cand[close]
        ok = (c[:, 0] >= 0) & (c[:, 0] < self.W) & (c[:, 1] >= 0) & (c[:, 1] < self.H)
        return np.unique(c[ok, 1] * self.W + c[ok, 0])

    def density(self, extra: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """``extra`` (n,) [m per metre] as a cost field over points (for a CostModel)."""
        return lambda points: extra[self.ids(points)]


class Cells4(Space):
    """4-connected moves between the centres of a :class:`CellMap`'s free cells."""

    name = "cells4"

    def __init__(self, cm: CellMap) -> None:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        self.map = cm
        self.W, self.H, self.step = cm.width, cm.height, cm.cell
        ids = np.arange(self.n).reshape(self.H, self.W)
        f = cm.free
        self._a = np.concatenate([ids[:, :-1][f[:, :-1] & f[:, 1:]], ids[:-1, :][f[:-1, :] & f[1:, :]]])
        self._b = np.concatenate([ids[:, 1:][f[:, :-1] & f[:, 1:]], ids[1:, :][f[:-1, :] & f[1:, :]]])
        g = coo_matrix((np.ones(len(self._a)), (self._a, self._b)), shape=(self.n, self.n))
        self.component = connected_components(g, directed=False)[1]
        # a CSR template built once: stored entry k is undirected edge perm[k] of (a, b) + (b, a)
        rr, cc = np.concatenate([self._a, self._b]), np.concatenate([self._b, self._a])
        T = coo_matrix((np.arange(1, len(rr) + 1, dtype=float), (rr, cc)),
                       shape=(self.n, self.n)).tocsr()
        self._T, self._perm = T, T.data.astype(np.int64) - 1
        xs, ys = np.meshgrid(np.arange(self.W), np.arange(self.H))
        self._all = cm.centres(np.column_stack([xs.ravel(), ys.ravel()]))

    def cell_of(self, points: Any) -> np.ndarray:
        return self.map.cell_of(points)

    def _centres(self, cells: np.ndarray) -> np.ndarray:
        return self.map.centres(cells)

    def free_id(self, point: np.ndarray, radius: float) -> int | None:
        """The flat id of the free cell under ``point``, or None."""
        c = self.cell_of(point)
        return int(self.ids(point)[0]) if self.map.cell_free(c)[0] else None

    def route(self, s: np.ndarray, g: np.ndarray, radius: float, extra: np.ndarray | None
              ) -> Path | None:
        from scipy.sparse.csgraph import dijkstra

        i0, i1 = int(self.ids(s)[0]), int(self.ids(g)[0])
        if i0 == i1:
            return Path(np.vstack([s, g])) if not np.allclose(s, g) else None
        dist, pred = dijkstra(self._graph(extra), directed=True, indices=i0,
                              return_predecessors=True)
        if not np.isfinite(dist[i1]):
            return None
        cells, u = [], i1
        while u != i0:
            cells.append(u)
            u = int(pred[u])
        cells.append(i0)
        ids = np.array(cells[::-1])
        pts = self.map.centres(np.column_stack([ids % self.W, ids // self.W]))
        pts[0], pts[-1] = s, g
        return Path(merge_collinear(pts), name="cells4 path")

    def _graph(self, extra: np.ndarray | None = None):
        w = np.full(len(self._a), self.step) if extra is None else \
            self.step * (1.0 + 0.5 * (extra[self._a] + extra[self._b]))
        G = self._T.copy()
        G.data = np.concatenate([w, w])[self._perm]
        return G

    def distances(self, sources: Any) -> np.ndarray:
        """Path lengths [m] (k, n) from each source cell (flat ids) to every cell; inf where
        unreachable (one Dijkstra field per source, scipy.sparse.csgraph)."""
        from scipy.sparse.csgraph import dijkstra

        src = np.asarray(sources, dtype=np.int64).reshape(-1)
        return dijkstra(self._graph(), directed=True, indices=src).reshape(len(src), self.n)

    def planner(self, radius: float) -> "SpacePlanner":
        return SpacePlanner(self, radius)


class Raster8(Space):
    """:class:`GridDijkstra` (8-connected, shortened) over the map's raster for one radius."""

    name = "grid_dijkstra"

    def __init__(self, m: Any, radius: float) -> None:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        self.map = m
        self.R = Raster(m, radius)
        self.W, self.H, self.step = self.R.width, self.R.height, self.R.resolution
        self.dijkstra = GridDijkstra(radius)
        f = self.R.free.ravel()
        ids = np.arange(self.n).reshape(self.H, self.W)
        fr = self.R.free
        a = [ids[:, :-1][fr[:, :-1] & fr[:, 1:]], ids[:-1, :][fr[:-1, :] & fr[1:, :]],
             ids[:-1, :-1][fr[:-1, :-1] & fr[1:, 1:] & fr[:-1, 1:] & fr[1:, :-1]],
             ids[1:, :-1][fr[1:, :-1] & fr[:-1, 1:] & fr[1:, 1:] & fr[:-1, :-1]]]
        b = [ids[:, 1:][fr[:, :-1] & fr[:, 1:]], ids[1:, :][fr[:-1, :] & fr[1:, :]],
             ids[1:, 1:][fr[:-1, :-1] & fr[1:, 1:] & fr[:-1, 1:] & fr[1:, :-1]],
             ids[:-1, 1:][fr[1:, :-1] & fr[:-1, 1:] & fr[1:, 1:] & fr[:-1, :-1]]]
        a, b = np.concatenate(a), np.concatenate(b)
        g = coo_matrix((np.ones(len(a)), (a, b)), shape=(self.n, self.n))
        comp = connected_components(g, directed=False)[1]
        self.component = np.where(f, comp, -1)

    def cell_of(self, points: Any) -> np.ndarray:
        return self.R.cell_of(points)

    def _centres(self, cells: np.ndarray) -> np.ndarray:
        return self.R.centres(cells)

    def free_id(self, point: np.ndarray, radius: float) -> int | None:
        if not (self.R.valid(point)[0] and self.R.exact_valid(point)):
            return None
        return int(self.ids(point)[0])

    def route(self, s: np.ndarray, g: np.ndarray, radius: float, extra: np.ndarray | None
              ) -> Path | None:
        cost = None if extra is None else CostModel(1.0, self.density(extra))
        res = self.dijkstra.plan(s, g, self.map, cost, time_budget=1e9, raster=self.R)
        return res.path if res.status is PlanStatus.EXACT else None

    def distances(self, sources: Any) -> np.ndarray:
        """Path lengths [m] (k, n) over the raster's 8-connected graph (no corner cutting) from
        each source cell (flat ids) to every cell; inf where unreachable."""
        from scipy.sparse.csgraph import dijkstra

        T, perm, _, _, base = self.R.graph8()
        G = T.copy()
        G.data = base[perm]
        src = np.asarray(sources, dtype=np.int64).reshape(-1)
        return dijkstra(G, directed=True, indices=src).reshape(len(src), self.n)

    def planner(self, radius: float) -> "SpacePlanner":
        return SpacePlanner(self, radius)


class SpacePlanner:
    """A space's routes as a :class:`~cpad.planning.Planner` (for ``improve``)."""

    def __init__(self, space: Space, radius: float) -> None:
        self.space, self.radius = space, radius

    def plan(self, start, goal, map=None, cost=None, *, time_budget: float = 1.0,
             seed: int = 0) -> PlanResult:
        t0 = time.perf_counter()
        s, g = check_point("start", start)[:2], check_point("goal", goal)[:2]
        extra = None if cost is None or cost.is_length else cost.extra(
            self.space._centres(np.column_stack([np.arange(self.space.n) % self.space.W,
                                                 np.arange(self.space.n) // self.space.W])))
        p = self.space.route(s, g, self.radius, extra)
        if p is None:
            return PlanResult(PlanStatus.INFEASIBLE, None, math.inf, time.perf_counter() - t0)
        c = p.length if cost is None else cost.path_cost(p.points)
        return PlanResult(PlanStatus.EXACT, p, c, time.perf_counter() - t0)


def merge_collinear(pts: np.ndarray) -> np.ndarray:
    if len(pts) <= 2:
        return pts
    d = np.diff(pts, axis=0)
    cross = d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0]
    dot = (d[:-1] * d[1:]).sum(axis=1)
    keep = np.ones(len(pts), dtype=bool)
    keep[1:-1] = ~((np.abs(cross) < 1e-12) & (dot > 0))
    return pts[keep]
