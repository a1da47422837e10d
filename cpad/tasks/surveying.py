"""Survey an area: a polygon and a sensor footprint become viewpoints that cover it on the map.

:func:`plan_survey` samples the free part of the polygon on a grid, puts candidate viewpoints on
the free cells in and around it (where the robot's disc fits), works out what each viewpoint
sees (within the sensor's range and field of view, with a line of sight through free cells of
the map), picks viewpoints by greedy set cover until every visible sample is covered, and
orders them into a short tour (nearest neighbour, then 2-opt, straight lines). The
:class:`SurveyPlan` reports the share of the free samples covered, and splits the tour among k
robots (the paper's three ATVs surveying an area) as k tasks of kind ``"survey"``.

>>> plan = plan_survey([(0, 0), (20, 0), (20, 10), (0, 10)], Sensor(range=4.0))
>>> plan.coverage >= 0.95, len(plan.viewpoints) < 30
(True, True)
>>> [t.id for t in plan.tasks("area", 3)]
['area.0', 'area.1', 'area.2']
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .model import Errand, Task, TaskError

__all__ = ["Sensor", "SurveyPlan", "plan_survey", "survey"]

_MAX_SAMPLES = 40_000  # free samples of one area (bounds memory and time; coarser beyond)


@dataclass(frozen=True)
class Sensor:
    """A sensor footprint: ``range`` [m], field of view ``fov`` [rad] centred on the heading
    (``2 pi``: all round), and for a narrower view the number of ``headings`` a viewpoint may
    face (evenly spaced; default 8)."""

    range: float
    fov: float = math.tau
    headings: int | None = None

    def __post_init__(self) -> None:
        if isinstance(self.range, bool) or not isinstance(self.range, (int, float)) \
                or not math.isfinite(self.range) or self.range <= 0:
            raise TaskError(f"sensor range must be a positive distance [m], got {self.range!r}")
        if isinstance(self.fov, bool) or not isinstance(self.fov, (int, float)) \
                or not math.isfinite(self.fov) or not 0 < self.fov <= math.tau + 1e-9:
            raise TaskError(f"sensor fov must be in (0, 2 pi] [rad], got {self.fov!r}")
        h = self.headings
        if h is not None and (isinstance(h, bool) or not isinstance(h, int) or h < 1):
            raise TaskError(f"sensor headings must be a positive integer, got {h!r}")
        object.__setattr__(self, "range", float(self.range))
        object.__setattr__(self, "fov", min(float(self.fov), math.tau))

    @property
    def all_round(self) -> bool:
        return self.fov >= math.tau - 1e-9

    def heading_choices(self) -> np.ndarray:
        """The headings [rad] a viewpoint may face (one, 0, when all round)."""
        if self.all_round:
            return np.zeros(1)
        k = self.headings or 8
        return np.arange(k) * (math.tau / k)


@dataclass(frozen=True)
class SurveyPlan:
    """Viewpoints covering an area, in tour order.

    ``viewpoints`` (k, 2) [m]; ``headings`` (k,) [rad] or None (an all-round sensor);
    ``samples`` (s, 2) [m] the free samples of the area; ``seen`` (s,) which the viewpoints
    cover; ``coverage`` their share (``seen.mean()``); ``resolution`` [m] the sample step;
    ``tour_length`` [m] straight-line length of the tour.
    """

    area: tuple[tuple[float, float], ...]
    sensor: Sensor
    viewpoints: np.ndarray
    headings: np.ndarray | None
    samples: np.ndarray
    seen: np.ndarray
    coverage: float
    resolution: float
    tour_length: float

    def split(self, k: int) -> list[np.ndarray]:
        """The tour cut into ``k`` consecutive stretches of about equal length (viewpoint
        indices); fewer when there are fewer viewpoints than ``k``."""
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise TaskError(f"survey split: k must be a positive integer, got {k!r}")
        n = len(self.viewpoints)
        k = min(k, n)
        if k <= 1:
            return [np.arange(n)]
        legs = np.hypot(*np.diff(self.viewpoints, axis=0).T)
        # every viewpoint weighs one leg's mean besides the legs, so short tours still split
        cum = np.concatenate([[0.0], np.cumsum(legs + legs.mean())])
        cuts = np.searchsorted(cum, cum[-1] * np.arange(1, k) / k)
        cuts = np.clip(cuts, np.arange(1, k), n - k + np.arange(1, k))
        cuts = np.maximum.accumulate(cuts)
        return [p for p in np.split(np.arange(n), cuts) if len(p)]

    def tasks(self, id: str, k: int = 1, *, service: float = 0.0, release: float = 0.0,
              deadline: float | None = None, priority: int = 0) -> list[Task]:
        """The survey as ``k`` tasks of kind ``"survey"`` (ids ``id`` for one, else ``id.0``
        ...), each a stretch of the tour, ``service`` [s] at each viewpoint."""
        parts = self.split(k)
        out = []
        for i, idx in enumerate(parts):
            errs = tuple(Errand(tuple(self.viewpoints[q]), service, "view",
                                None if self.headings is None else float(self.headings[q]))
                         for q in idx.tolist())
            out.append(Task(id if len(parts) == 1 else f"{id}.{i}", errs, release, deadline,
                            priority, "survey", self.area))
        return out


def _polygon(area: Any, where: str):
    import shapely

    if isinstance(area, shapely.Polygon):
        poly = area
    else:
        try:
            pts = np.asarray(area, dtype=float).reshape(-1, 2)
        except (TypeError, ValueError):
            raise TaskError(f"{where}: area must be a polygon [[x, y], ...] [m], got {area!r}") \
                from None
        if len(pts) < 3 or not np.isfinite(pts).all():
            raise TaskError(f"{where}: area needs at least 3 finite corners, got {area!r}")
        poly = shapely.Polygon(pts)
    if poly.is_empty or not poly.is_valid or poly.area <= 0:
        raise TaskError(f"{where}: area is not a valid polygon with positive area")
    return poly


def _map_step(map: Any) -> float | None:
    if map is None:
        return None
    if hasattr(map, "cell"):
        return float(map.cell) / 2
    from ..planning.protocol import map_frame

    try:
        return map_frame(map)[1]
    except (TypeError, ValueError):
        return None


class _Grid:
    """Free cells over a box at step ``h`` (``map.is_free`` at radius 0; all free without a
    map)."""

    def __init__(self, box: Sequence[float], h: float, map: Any) -> None:
        x0, y0, x1, y1 = box
        self.x0, self.y0, self.h = x0, y0, h
        self.W = max(1, int(math.ceil((x1 - x0) / h)))
        self.H = max(1, int(math.ceil((y1 - y0) / h)))
        if self.W * self.H > 16 * _MAX_SAMPLES:
            raise TaskError(f"survey: the area at a {h:g} m step needs {self.W * self.H} cells; "
                            f"give a coarser resolution")
        xs = x0 + (np.arange(self.W) + 0.5) * h
        ys = y0 + (np.arange(self.H) + 0.5) * h
        gx, gy = np.meshgrid(xs, ys)
        self.centres = np.column_stack([gx.ravel(), gy.ravel()])
        if map is None:
            self.free = np.ones(self.W * self.H, dtype=bool)
        else:
            self.free = np.asarray(map.is_free(self.centres, 0.0), dtype=bool).ravel()

    def ids(self, pts: np.ndarray) -> np.ndarray:
        ix = np.floor((pts[..., 0] - self.x0) / self.h).astype(np.int64)
        iy = np.floor((pts[..., 1] - self.y0) / self.h).astype(np.int64)
        ok = (ix >= 0) & (ix < self.W) & (iy >= 0) & (iy < self.H)
        return np.where(ok, iy * self.W + ix, -1)

    def clear(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(N,) bool: the segments a[i] -> b[i] cross only free cells (checked every half
        cell; the end cells themselves not counted)."""
        if len(a) == 0:
            return np.zeros(0, dtype=bool)
        L = np.hypot(*(b - a).T)
        n = max(2, int(math.ceil(L.max() / (0.5 * self.h))) + 1)
        t = np.linspace(0.0, 1.0, n)
        out = np.empty(len(a), dtype=bool)
        chunk = max(1, 1_000_000 // n)  # points held at once
        for i in range(0, len(a), chunk):
            pa, pb = a[i:i + chunk], b[i:i + chunk]
            pts = pa[:, None, :] + t[None, :, None] * (pb - pa)[:, None, :]
            ids = self.ids(pts)
            ends = (ids == self.ids(pa)[:, None]) | (ids == self.ids(pb)[:, None])
            ok = np.where(ids >= 0, self.free[np.maximum(ids, 0)], False) | ends
            out[i:i + chunk] = ok.all(axis=1)
        return out


def _visible(viewpoint: Sequence[float], heading: float | None, points: np.ndarray,
            sensor: Sensor, grid: _Grid) -> np.ndarray:
    """(N,) bool: which sample ``points`` (cell centres of ``grid``) a sensor at ``viewpoint``
    facing ``heading`` sees: the whole cell within range and inside the field of view (so the
    share of samples seen does not overstate the share of the area), a clear line of sight."""
    v = np.asarray(viewpoint, dtype=float)
    d = points - v
    dist = np.hypot(d[:, 0], d[:, 1])
    ok = dist <= sensor.range - grid.h * math.sqrt(0.5)
    if not sensor.all_round and heading is not None:
        ang = np.abs((np.arctan2(d[:, 1], d[:, 0]) - heading + math.pi) % math.tau - math.pi)
        half = grid.h * math.sqrt(0.5)  # the whole cell inside the field of view
        ok &= ang + np.arctan2(half, np.maximum(dist, 1e-12)) <= sensor.fov / 2 + 1e-12
    idx = np.flatnonzero(ok)
    ok[idx] = grid.clear(np.repeat(v[None], len(idx), axis=0), points[idx])
    return ok


def _tour(P: np.ndarray, start: np.ndarray | None) -> np.ndarray:
    """An open tour through points P: nearest neighbour from the point nearest ``start`` (or
    the first), then 2-opt until no reversal shortens it."""
    n = len(P)
    if n <= 2:
        return np.arange(n)
    Dm = np.hypot(P[:, None, 0] - P[None, :, 0], P[:, None, 1] - P[None, :, 1])
    cur = 0 if start is None else int(np.argmin(np.hypot(*(P - start).T)))
    order, left = [cur], np.ones(n, dtype=bool)
    left[cur] = False
    for _ in range(n - 1):
        d = np.where(left, Dm[cur], np.inf)
        cur = int(np.argmin(d))
        order.append(cur)
        left[cur] = False
    o = np.array(order)
    for _ in range(50 * n):
        best, move = -1e-9, None
        a, b = o[:-1], o[1:]
        # reverse o[i+1..j]: legs (a_i, b_i) and (a_j, b_j) become (a_i, a_j) and (b_i, b_j);
        # reversing a tail (j = end) drops the second leg
        for i in range(n - 1):
            old = Dm[a[i], b[i]] + np.concatenate([Dm[a[i + 1:], b[i + 1:]], [0.0]])
            new = Dm[a[i], o[i + 1:]] + np.concatenate([Dm[b[i], b[i + 1:]], [0.0]])
            gain = old - new
            j = int(np.argmax(gain))
            if gain[j] > best + 1e-9 and j > 0:
                best, move = gain[j], (i, i + 1 + j)
        if move is None:
            break
        i, j = move
        o[i + 1:j + 1] = o[i + 1:j + 1][::-1]
    return o


def _connected(cand: np.ndarray, map: Any, radius: float, start: Sequence[float] | None,
               where: str) -> np.ndarray:
    """The candidates a robot can drive between: those in the map's connected free region of
    ``start``, or without a start the region holding most of them."""
    from ._costs import space_for

    sp = space_for(map, radius)[0]
    comp = np.asarray(sp.component)[sp.ids(cand)]
    ok = np.array([sp.free_id(c, radius) is not None for c in cand], dtype=bool)
    if start is not None:
        s = np.asarray(start, dtype=float)[:2]
        fid = sp.free_id(s, radius)
        if fid is None:
            raise TaskError(f"{where}: start {tuple(s.tolist())} is blocked or off the map")
        target = int(sp.component[fid])
    else:
        if not ok.any():
            return cand[ok]
        vals, counts = np.unique(comp[ok], return_counts=True)
        target = int(vals[np.argmax(counts)])
    return cand[ok & (comp == target)]


def plan_survey(area: Any, sensor: Sensor, *, map: Any = None, resolution: float | None = None,
                radius: float = 0.0, start: Sequence[float] | None = None,
                task_id: str | None = None) -> SurveyPlan:
    """Viewpoints that see the free part of ``area`` (a polygon [[x, y], ...] [m] or a shapely
    Polygon) with ``sensor``, on ``map`` (None: no obstacles).

    ``resolution`` [m] is the sample step and the step lines of sight are checked at (default
    ``sensor.range / 5``, no finer than the map's own step; an obstacle thinner than it may be
    seen through); viewpoints are where a disc of ``radius`` [m] is free, in one connected free
    region of the map (``start``'s, else the one holding most candidates), so a robot can
    drive between them; ``start`` [m] is also where the tour begins (near). Raises :class:`TaskError` when the area has no free cell.
    """
    import shapely
    from scipy.sparse import csr_matrix

    where = f"survey {task_id!r}" if task_id else "survey"
    if not isinstance(sensor, Sensor):
        raise TaskError(f"{where}: sensor must be a Sensor, got {sensor!r}")
    poly = _polygon(area, where)
    step = _map_step(map)
    h = sensor.range / 5 if resolution is None else resolution
    if isinstance(h, bool) or not isinstance(h, (int, float)) or not math.isfinite(h) or h <= 0:
        raise TaskError(f"{where}: resolution must be a positive step [m], got {resolution!r}")
    if resolution is None and step is not None:
        h = max(h, step)  # no finer than the map itself resolves
    h = max(h, math.sqrt(poly.area / _MAX_SAMPLES))
    if h * math.sqrt(0.5) >= sensor.range:
        raise TaskError(f"{where}: the area ({poly.area:.6g} m^2) is too large for a "
                        f"{sensor.range:g} m sensor: at most {_MAX_SAMPLES} samples, a step of "
                        f"{h:.3g} m, and a sample cell must fit within the range")
    reach = poly.buffer(0.5 * sensor.range)
    grid = _Grid(reach.buffer(h).bounds, h, map)
    inside = shapely.contains_xy(poly, grid.centres[:, 0], grid.centres[:, 1])
    samples = grid.centres[inside & grid.free]
    if len(samples) == 0:
        raise TaskError(f"{where}: the area has no free cell (at a {h:g} m step)")
    cand = grid.centres[shapely.contains_xy(reach, grid.centres[:, 0], grid.centres[:, 1])
                        & grid.free]
    # candidates on a coarser lattice (a third of the range), each must hold the robot's disc
    stride = max(1, int(round(sensor.range / 3 / h)))
    ij = np.round((cand - [grid.x0, grid.y0]) / h - 0.5).astype(np.int64)
    cand = cand[(ij[:, 0] % stride == 0) & (ij[:, 1] % stride == 0)]
    if map is not None and len(cand):
        cand = cand[np.asarray(map.is_free(cand, radius), dtype=bool).ravel()]
        cand = _connected(cand, map, radius, start, where)
    if len(cand) == 0:
        raise TaskError(f"{where}: no free place for a viewpoint near the area")
    heads = sensor.heading_choices()
    from scipy.spatial import cKDTree

    tree = cKDTree(samples)
    rows, cols, views = [], [], []
    for c in cand:
        near = np.array(tree.query_ball_point(c, sensor.range), dtype=np.int64)  # superset
        for hd in heads:
            if len(near):
                seen = _visible(c, None if sensor.all_round else float(hd), samples[near],
                               sensor, grid)
                idx = near[seen]
            else:
                idx = near
            if len(idx):
                rows.append(np.full(len(idx), len(views)))
                cols.append(idx)
                views.append((c, float(hd)))
    if not views:
        raise TaskError(f"{where}: no viewpoint sees any of the area")
    r, cidx = np.concatenate(rows), np.concatenate(cols)
    V = csr_matrix((np.ones(len(r), dtype=np.int32), (r, cidx)), shape=(len(views), len(samples)))
    coverable = np.asarray(V.sum(axis=0)).ravel() > 0
    covered = np.zeros(len(samples), dtype=bool)
    chosen: list[int] = []
    while True:
        gain = V @ (~covered).astype(np.int32)
        k = int(np.argmax(gain))
        if gain[k] <= 0:
            break
        chosen.append(k)
        covered[V.indices[V.indptr[k]:V.indptr[k + 1]]] = True
        if covered[coverable].all():
            break
    P = np.array([views[k][0] for k in chosen])
    o = _tour(P, None if start is None else np.asarray(start, dtype=float))
    P = P[o]
    H = None if sensor.all_round else np.array([views[chosen[i]][1] for i in o])
    length = float(np.hypot(*np.diff(P, axis=0).T).sum()) if len(P) > 1 else 0.0
    pts = tuple((float(x), float(y)) for x, y in np.asarray(poly.exterior.coords)[:-1])
    return SurveyPlan(pts, sensor, P, H, samples, covered, float(covered.mean()), float(h),
                      length)


def survey(id: str, area: Any, sensor: Sensor, *, map: Any = None, service: float = 0.0,
           release: float = 0.0, deadline: float | None = None, priority: int = 0,
           resolution: float | None = None, radius: float = 0.0,
           start: Sequence[float] | None = None) -> Task:
    """One task of kind ``"survey"``: the viewpoints of :func:`plan_survey` in tour order,
    ``service`` [s] at each. Use ``plan_survey(...).tasks(id, k)`` to split it among k robots."""
    plan = plan_survey(area, sensor, map=map, resolution=resolution, radius=radius, start=start,
                       task_id=id)
    return plan.tasks(id, 1, service=service, release=release, deadline=deadline,
                      priority=priority)[0]
