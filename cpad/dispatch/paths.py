"""Paths for a lifelong run: from where a robot stands to its next errand on the planning map,
around the robots parked on the way (they are obstacles), with the map's free space sampled once.

>>> from cpad.planning import FreeSpace
>>> mp = MapPaths(FreeSpace((0, 0, 20, 10)), radius=0.4)
>>> leg = mp.plan((1, 1), (18, 8), avoid=[(10, 5, 1.5)])
>>> leg.status, leg.path.length > 17.0
('ok', True)
>>> mp.plan((1, 1), (30, 8)).status
'off_map'
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

from ..geometry import Path

__all__ = ["MapPaths", "Leg"]

_BLOCKED = 1e6   # an edge into a cell near a parked robot costs this many times its length


@dataclass(frozen=True)
class Leg:
    """A planned leg: ``status`` ``"ok"`` (``path`` set), ``"here"`` (already there),
    ``"blocked"`` (only through a parked robot: try again later), ``"unreachable"`` (another
    component of free space), ``"off_map"`` or ``"not_free"`` (the goal or the start)."""

    status: str
    path: Path | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"


class MapPaths:
    """Shortest 8-connected paths over ``map`` for a disc of ``radius`` [m] (the map's free
    space rasterised once, at ``resolution`` [m] or the map's own), shortened by line of sight.
    ``margin`` [m] is kept around parked robots beyond the two radii."""

    def __init__(self, map: Any, radius: float, *, resolution: float | None = None,
                 margin: float = 0.2):
        from ..planning.protocol import Raster

        self.map = map
        self.radius = float(radius)
        self.margin = float(margin)
        self.raster = Raster(map, self.radius, resolution=resolution)
        #: [m] kept from parked robots beyond the two radii: the margin, plus two cells (paths
        #: run between cell centres and are shortened between samples)
        self.keep = self.margin + 2.0 * self.raster.resolution
        self._labels = None

    def _components(self) -> np.ndarray:
        if self._labels is None:
            from scipy.sparse.csgraph import connected_components

            T = self.raster.graph8()[0]
            self._labels = connected_components(T, directed=False)[1]
        return self._labels

    def cell_id(self, p: Sequence[float]) -> int | None:
        """The flat cell id of point ``p``, or None off the raster."""
        R = self.raster
        c = R.cell_of(p)
        if not R.inside(c)[0]:
            return None
        return int(c[0, 1] * R.width + c[0, 0])

    def where(self, p: Sequence[float]) -> str:
        """``"ok"``, ``"off_map"`` or ``"not_free"`` (an obstacle within the radius) for ``p``."""
        cid = self.cell_id(p)
        if cid is None:
            return "off_map"
        return "ok" if self.raster.valid(np.asarray(p, float))[0] else "not_free"

    def reachable(self, a: Sequence[float], b: Sequence[float]) -> bool:
        """Whether free space connects ``a`` and ``b`` (ignoring robots)."""
        ia, ib = self.cell_id(a), self.cell_id(b)
        if ia is None or ib is None:
            return False
        lab = self._components()
        return bool(lab[ia] == lab[ib]) and self.where(a) == "ok" and self.where(b) == "ok"

    def distance(self, a: Sequence[float], points: Iterable[Sequence[float]]) -> np.ndarray:
        """Path lengths [m] on the free cells from ``a`` to each of ``points`` (inf where none)."""
        from scipy.sparse.csgraph import dijkstra

        pts = [tuple(p) for p in points]
        ia = self.cell_id(a)
        out = np.full(len(pts), math.inf)
        if ia is None or not pts:
            return out
        T, perm, rr, cc, base = self.raster.graph8()
        G = T.copy()
        G.data = base[perm]
        d = dijkstra(G, directed=True, indices=ia)
        for k, p in enumerate(pts):
            ib = self.cell_id(p)
            if ib is not None:
                out[k] = d[ib]
        return out

    def _weighted(self, blocked: np.ndarray):
        """The 8-connected graph with every edge out of a ``blocked`` cell (flat bool) costing
        ``_BLOCKED`` times its length: a path through a parked robot pays that at least once."""
        from scipy.sparse import csr_matrix

        T, perm, rr, cc, base = self.raster.graph8()
        if getattr(self, "_w0", None) is None:
            self._w0 = base[perm]
        w = self._w0.copy()
        rows = np.flatnonzero(blocked)
        if len(rows):
            lo, hi = T.indptr[rows], T.indptr[rows + 1]
            n = hi - lo
            pos = np.repeat(lo - np.concatenate([[0], np.cumsum(n)[:-1]]), n) + np.arange(n.sum())
            w[pos] *= _BLOCKED
        return csr_matrix((w, T.indices, T.indptr), shape=T.shape)

    def sampler(self, near: Iterable[Sequence[float]]):
        """``sample(rng) -> (x, y)``: a free cell's centre drawn uniformly among the cells free
        space connects to one of the points ``near`` (the robots' starts)."""
        lab = self._components()
        ids = [self.cell_id(p) for p in near]
        keep = {int(lab[i]) for i in ids if i is not None}
        flat = np.flatnonzero(self.raster.free.ravel() & np.isin(lab, list(keep)))
        if not len(flat):
            raise ValueError("no free cell connected to the robots' starts")
        R = self.raster

        def sample(rng) -> tuple[float, float]:
            k = int(flat[int(rng.integers(len(flat)))])
            x, y = R.centres(np.array([[k % R.width, k // R.width]]))[0]
            return float(x), float(y)
        return sample

    def blocked_cells(self, avoid: Iterable[tuple[float, float, float]]) -> np.ndarray:
        """(H, W) bool: cells whose centre lies within ``radius + R +`` :attr:`keep` of a
        parked robot ``(x, y, R)``."""
        R = self.raster
        out = np.zeros((R.height, R.width), dtype=bool)
        x0, y0, res = R.bounds[0], R.bounds[1], R.resolution
        for x, y, rad in avoid:
            reach = self.radius + float(rad) + self.keep
            i0 = max(0, int(math.floor((x - reach - x0) / res)))
            i1 = min(R.width, int(math.ceil((x + reach - x0) / res)) + 1)
            j0 = max(0, int(math.floor((y - reach - y0) / res)))
            j1 = min(R.height, int(math.ceil((y + reach - y0) / res)) + 1)
            if i0 >= i1 or j0 >= j1:
                continue
            cx = x0 + (np.arange(i0, i1) + 0.5) * res
            cy = y0 + (np.arange(j0, j1) + 0.5) * res
            out[j0:j1, i0:i1] |= np.hypot(cx[None, :] - x, cy[:, None] - y) < reach
        return out

    def refuge(self, start: Sequence[float], avoid: Iterable[tuple[float, float, float]],
               clear: Sequence[Sequence[float]], *, near: float = 1.5, far: float = 10.0
               ) -> tuple[float, float] | None:
        """A free place to step aside to: the nearest cell centre between ``near`` and ``far``
        metres (on the map, around the parked robots ``avoid``) from ``start`` that is clear
        of the points ``clear`` (another robot's way) by two radii and the margin."""
        from scipy.sparse.csgraph import dijkstra
        from scipy.spatial import cKDTree

        R = self.raster
        ia = self.cell_id(start)
        if ia is None:
            return None
        flat = self.blocked_cells(avoid).ravel()
        flat[ia] = False
        T, perm, rr, cc, base = R.graph8()
        G = T.copy()
        G.data = np.where(flat[rr] | flat[cc], np.inf, base)[perm]
        G.data[~np.isfinite(G.data)] = 0.0
        G.eliminate_zeros()
        dist = dijkstra(G, directed=True, indices=ia, limit=far)
        ok = np.isfinite(dist) & (dist >= near) & R.free.ravel() & ~flat
        cand = np.flatnonzero(ok)
        if not len(cand):
            return None
        pts = R.centres(np.column_stack([cand % R.width, cand // R.width]))
        if len(clear):
            gap = cKDTree(np.asarray(clear, float)).query(pts)[0]
            keep = gap > 2 * self.radius + self.margin
            cand, pts = cand[keep], pts[keep]
        if not len(cand):
            return None
        k = int(np.argmin(dist[cand]))
        return float(pts[k, 0]), float(pts[k, 1])

    def plan(self, start: Sequence[float], goal: Sequence[float],
             avoid: Iterable[tuple[float, float, float]] = ()) -> Leg:
        """A leg from ``start`` to ``goal`` [m] keeping clear of the parked robots ``avoid``
        (``(x, y, radius)`` each)."""
        from scipy.sparse.csgraph import dijkstra

        from ..planning.grid_astar import shorten

        s, g = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
        if float(np.hypot(*(g - s))) < 1e-6:
            return Leg("here")
        for p in (g, s):
            w = self.where(p)
            if w != "ok":
                return Leg(w)
        if not self.reachable(s, g):
            return Leg("unreachable")
        R = self.raster
        ia, ib = self.cell_id(s), self.cell_id(g)
        blocked = self.blocked_cells(avoid)
        flat = blocked.ravel().copy()
        flat[ia] = False
        if flat[ib]:
            return Leg("blocked")
        G = self._weighted(flat)
        crow = float(np.hypot(*(g - s)))
        dist, pred = dijkstra(G, directed=True, indices=ia, return_predecessors=True,
                              limit=3.0 * crow + 10.0)   # most legs: a fraction of the map
        if not np.isfinite(dist[ib]):
            dist, pred = dijkstra(G, directed=True, indices=ia, return_predecessors=True)
        if not np.isfinite(dist[ib]) or dist[ib] >= _BLOCKED * R.resolution * 0.5:
            return Leg("blocked")
        ids = [ib]
        while ids[-1] != ia:
            ids.append(int(pred[ids[-1]]))
        ids = np.array(ids[::-1])
        pts = R.centres(np.column_stack([ids % R.width, ids // R.width]))
        pts = np.vstack([s, pts[1:-1], g]) if len(pts) > 2 else np.vstack([s, g])
        Rb = copy.copy(R)
        Rb.free = R.free & ~flat.reshape(blocked.shape)
        pts = shorten(pts, Rb)
        return Leg("ok", Path(pts, name="leg"))
