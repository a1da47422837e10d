"""What a task costs a robot: travel times from the map's distance fields, task durations, and
(optionally) the waiting the running coordination predicts.

Travel between two points is the length of the shortest path on the planning map's grid (a
:class:`~cpad.planning.cells.Cells4` for grids of cells, 4-connected; a
:class:`~cpad.planning.cells.Raster8` for any other map and the footprint radius, 8-connected
without corner cutting), one Dijkstra field per distinct errand cell, plus the straight offsets
of both points from their cells' centres (so a cost is never below the straight line). Without a
map, straight lines. All times are [s] at ``speed`` [m/s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .model import Task, TaskError

__all__ = ["CostTable", "cost_table", "route_times", "price_waiting", "space_for"]

_CHUNK = 64  # distance fields computed at once (bounds memory: chunk x cells floats)


@dataclass
class CostTable:
    """Travel and service times over robots ``0..m-1`` and tasks ``0..n-1``.

    ``S[r, j]`` travel time from robot r's position to task j's first errand; ``C[i, j]`` from
    task i's last errand to task j's first; ``D[j]`` task j's own duration (legs between its
    errands and its service times); ``W[r, j]`` the priced waiting of robot r doing task j;
    ``release[j]``; ``t0[r]`` when robot r is free. ``inf`` marks what cannot be reached.
    """

    S: np.ndarray
    C: np.ndarray
    D: np.ndarray
    W: np.ndarray
    release: np.ndarray
    t0: np.ndarray
    bad: dict[int, str] = field(default_factory=dict)  # task index -> why it cannot be done


def space_for(map: Any, radius: float):
    """The grid paths are priced on for ``map`` and a disc of ``radius`` [m], and the function
    giving its cells' centres: a Cells4 for grids of cells, else a Raster8."""
    from ..planning.cells import Cells4, Raster8
    from ..planning.maps import as_cell_map

    cm = as_cell_map(map)
    if cm is not None:
        return Cells4(cm), cm.centres
    sp = Raster8(map, radius)
    return sp, sp.R.centres


def _fmt(p: Sequence[float]) -> str:
    return f"({p[0]:.6g}, {p[1]:.6g})"


class _Distances:
    """Path lengths [m] between a fixed set of points on the map (or straight lines)."""

    def __init__(self, points: np.ndarray, map: Any, radius: float) -> None:
        self.points = points
        self.map = map
        n = len(points)
        self.ok = np.ones(n, dtype=bool)
        if map is None:
            return
        sp, centres = space_for(map, radius)
        cell = np.full(n, -1, dtype=np.int64)
        for k in range(n):
            fid = sp.free_id(points[k], radius)
            if fid is None:
                self.ok[k] = False
            else:
                cell[k] = fid
        self.cell = cell
        ids = cell.copy()
        ids[~self.ok] = 0
        c = centres(np.column_stack([ids % sp.W, ids // sp.W]))
        self.offset = np.where(self.ok, np.hypot(*(points - c).T), 0.0)
        self.space = sp
        self.targets, self.col = np.unique(cell[self.ok], return_inverse=True)
        self.fields: dict[int, np.ndarray] = {}  # source cell -> lengths to self.targets

    def need(self, sources: Sequence[int]) -> None:
        """Compute the fields of the cells of points ``sources`` (indices), in chunks."""
        if self.map is None:
            return
        cells = sorted({int(self.cell[k]) for k in sources if self.ok[k]} - set(self.fields))
        for i in range(0, len(cells), _CHUNK):
            part = cells[i:i + _CHUNK]
            d = self.space.distances(part)[:, self.targets]
            for c, row in zip(part, d):
                self.fields[c] = row

    def between(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(len(a), len(b)) path lengths [m] between points ``a`` and ``b`` (indices); the
        fields of ``b``'s cells must have been computed (the graph is undirected)."""
        pa, pb = self.points[a], self.points[b]
        straight = np.hypot(pa[:, None, 0] - pb[None, :, 0], pa[:, None, 1] - pb[None, :, 1])
        if self.map is None:
            return straight
        out = np.full((len(a), len(b)), math.inf)
        col = np.full(len(self.points), -1, dtype=np.int64)
        col[np.flatnonzero(self.ok)] = self.col
        ia, jb = np.flatnonzero(self.ok[a]), np.flatnonzero(self.ok[b])
        if len(ia) and len(jb):
            ka, kb = a[ia], b[jb]
            F = np.stack([self.fields[int(self.cell[k])] for k in kb])  # (len jb, targets)
            d = F[:, col[ka]].T + self.offset[ka][:, None] + self.offset[kb][None, :]
            same = self.cell[ka][:, None] == self.cell[kb][None, :]
            out[np.ix_(ia, jb)] = np.where(same, straight[np.ix_(ia, jb)], d)
        return out


def cost_table(starts: np.ndarray, t0: np.ndarray, tasks: Sequence[Task], *, map: Any,
               radius: float, speed: float, names: Sequence[Any] = ()) -> CostTable:
    """The :class:`CostTable` of robots at ``starts`` (m, 2), free at ``t0``, and ``tasks``.

    Tasks with an errand off the map or blocked, or with an errand unreachable from the one
    before, are marked in ``bad`` (their rows and columns are inf); a robot whose position is
    blocked or off the map raises :class:`TaskError` naming it.
    """
    m, n = len(starts), len(tasks)
    first, last, pts = [], [], [np.asarray(starts, dtype=float).reshape(-1, 2)]
    errand_idx: list[list[int]] = []
    k = m
    for t in tasks:
        e = np.array(t.points, dtype=float)
        pts.append(e)
        errand_idx.append(list(range(k, k + len(e))))
        first.append(k)
        last.append(k + len(e) - 1)
        k += len(e)
    P = np.vstack(pts)
    dist = _Distances(P, map, radius)
    if not dist.ok[:m].all():
        r = int(np.flatnonzero(~dist.ok[:m])[0])
        who = f"robot {names[r]!r}" if len(names) > r else f"robot {r}"
        raise TaskError(f"{who}: position {_fmt(P[r])} is blocked or off the map "
                        f"(footprint radius {radius:g} m)")
    bad: dict[int, str] = {}
    for j, t in enumerate(tasks):
        blocked = [i for i, q in enumerate(errand_idx[j]) if not dist.ok[q]]
        if blocked:
            i = blocked[0]
            bad[j] = f"errand {i} at {_fmt(t.points[i])} is blocked or off the map"
    good = [j for j in range(n) if j not in bad]
    dist.need([first[j] for j in good] + [q for j in good for q in errand_idx[j][1:]])
    D = np.zeros(n)
    for j in good:
        e = errand_idx[j]
        legs = [dist.between(np.array([e[i]]), np.array([e[i + 1]]))[0, 0]
                for i in range(len(e) - 1)]
        inf_leg = [i for i, v in enumerate(legs) if not math.isfinite(v)]
        if inf_leg:
            i = inf_leg[0]
            bad[j] = (f"errand {i + 1} at {_fmt(tasks[j].points[i + 1])} cannot be reached from "
                      f"errand {i} at {_fmt(tasks[j].points[i])}")
            continue
        D[j] = sum(legs) / speed + tasks[j].service
    good = [j for j in range(n) if j not in bad]
    S = np.full((m, n), math.inf)
    C = np.full((n, n), math.inf)
    if good:
        g = np.array(good)
        fi = np.array([first[j] for j in good])
        S[:, g] = dist.between(np.arange(m), fi) / speed
        C[np.ix_(g, g)] = dist.between(np.array([last[j] for j in good]), fi) / speed
        np.fill_diagonal(C, math.inf)
    D[[j for j in bad]] = math.inf
    release = np.array([t.release for t in tasks], dtype=float)
    return CostTable(S, C, D, np.zeros((m, n)), release, np.asarray(t0, dtype=float), bad)


def route_times(ct: CostTable, r: int, seq: Sequence[int]) -> tuple[list[float], list[float]]:
    """Start and finish times [s] of robot ``r`` doing tasks ``seq`` in order (it drives on at
    once, waits at a task's first errand until its release, then serves it)."""
    t = float(ct.t0[r])
    starts, finishes = [], []
    prev = -1
    for j in seq:
        travel = ct.S[r, j] if prev < 0 else ct.C[prev, j]
        s = max(t + travel + ct.W[r, j], ct.release[j])
        t = s + ct.D[j]
        starts.append(float(s))
        finishes.append(float(t))
        prev = j
    return starts, finishes


def price_waiting(ct: CostTable, starts: np.ndarray, tasks: Sequence[Task], robots: Sequence,
                  others: Mapping[Any, Any], radius_of: Callable[[Any], float],
                  speed_of: Callable[[Any], float], weight: float) -> None:
    """Add to ``ct.W`` the expected waiting of each robot doing each task, times ``weight``.

    The candidate path is the straight polyline from the robot through the task's errands; the
    running paths are ``others`` (robot -> points or Path; the robot's own path is skipped). Each
    stretch of the candidate that passes within ``R = r_robot + r_other`` of a running path is
    one conflict region; its expected wait is half the time the other robot needs to clear it,
    ``(stretch length + R) / (2 speed_other)`` (the two meet there or not, even odds). Cheap on
    purpose: one shapely intersection per (robot, task, nearby running path), prefiltered by an
    STRtree; no coordination is built.
    """
    import shapely

    names = list(others)
    if not names or weight == 0.0:
        return
    lines = []
    for q in names:
        p = others[q]
        pts = np.asarray(getattr(p, "points", p), dtype=float).reshape(-1, 2)
        if len(pts) == 0 or not np.isfinite(pts).all():
            raise TaskError(f"running path of {q!r}: needs finite points, got {p!r}")
        lines.append(shapely.LineString(pts) if len(pts) >= 2 else shapely.Point(pts[0]))
    cand_r = [radius_of(w) for w in robots]
    reach = max(cand_r, default=0.0) + max(radius_of(q) for q in names)
    tree = shapely.STRtree(shapely.buffer(np.array(lines, dtype=object), reach + 1e-9))
    for r, who in enumerate(robots):
        for j, t in enumerate(tasks):
            if j in ct.bad:
                continue
            pts = np.vstack([starts[r], np.array(t.points)])
            if np.allclose(pts, pts[0]):
                continue
            cand = shapely.LineString(pts)
            wait = 0.0
            for z in tree.query(cand, predicate="intersects").tolist():
                q = names[z]
                if q == who:
                    continue
                R = cand_r[r] + radius_of(q)
                if R <= 0:
                    continue
                part = shapely.intersection(cand, lines[z].buffer(R))
                for piece in getattr(part, "geoms", [part]):
                    if not piece.is_empty:
                        wait += (piece.length + R) / (2.0 * speed_of(q))
            ct.W[r, j] = weight * wait
