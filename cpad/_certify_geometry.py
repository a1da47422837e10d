"""The geometry of the safety certificate (:mod:`cpad.certificate`): exact, numpy-vectorised,
and written for it alone (it shares no code with the builder's :mod:`cpad._conflicts`).

* :func:`segment_table`: every segment of a set of polylines as flat arrays;
* :func:`box_pairs`: the broad phase, a uniform grid over axis-aligned boxes; each pair of
  overlapping boxes is reported once (in the cell holding the low corner of their overlap);
* :func:`segment_distance`: the exact distance between two segments (0 when they cross; else
  the least of the four endpoint-to-segment distances, where the minimum of two segments that do
  not cross is always attained);
* :func:`near_span`: the exact interval of ``t`` in ``[0, L]`` where the point ``o + t e`` lies
  closer than ``R`` to a segment (the union of two discs and a slab, which is an interval
  because the distance to a segment is convex along a line);
* :func:`map_faults`: where a path's footprint touches a map's obstacles (exact for
  :class:`~cpad.planning.CellMap` grids and :class:`~cpad.planning.FreeSpace` polygons, a
  conservative sampling for any other ``is_free(points, radius)`` map).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .errors import InputError

__all__ = ["Segments", "segment_table", "box_pairs", "candidate_pairs", "segment_distance", "near_span",
           "point_at", "map_faults"]

MAX_BROAD_ROWS = 50_000_000  # bound on the broad phase's (cell, box) and pair rows


class Segments(NamedTuple):
    owner: np.ndarray   # polyline index
    p0: np.ndarray      # (N, 2)
    p1: np.ndarray
    s0: np.ndarray      # arc length at p0
    length: np.ndarray
    unit: np.ndarray    # (N, 2), zero for a zero-length segment
    radius: np.ndarray  # the owner's footprint radius


def segment_table(polylines: list[np.ndarray], radii: list[float]) -> Segments:
    pts = [np.asarray(p, dtype=float) for p in polylines]
    counts = np.array([len(p) - 1 for p in pts], dtype=np.int64)
    owner = np.repeat(np.arange(len(pts)), counts)
    if pts:
        p0 = np.concatenate([p[:-1] for p in pts])
        p1 = np.concatenate([p[1:] for p in pts])
    else:
        p0 = p1 = np.zeros((0, 2))
    d = p1 - p0
    length = np.hypot(d[:, 0], d[:, 1])
    unit = d / np.where(length > 0, length, 1.0)[:, None]
    s0 = np.concatenate([np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])[:-1]
                         for p in pts]) if pts else np.zeros(0)
    return Segments(owner, p0, p1, s0, length, unit, np.asarray(radii, dtype=float)[owner])


def box_pairs(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``i < j`` of boxes ``[lo, hi]`` (N, 2) that overlap (closed boxes)."""
    n = len(lo)
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    ext = np.maximum(hi - lo, 0).max(axis=1)
    cell = max(float(np.percentile(ext, 90)), 1e-6)
    base = lo.min(axis=0)
    while True:
        i0 = np.floor((lo - base) / cell).astype(np.int64)
        i1 = np.floor((hi - base) / cell).astype(np.int64)
        span = i1 - i0 + 1
        cnt = span[:, 0] * span[:, 1]
        if cnt.sum() <= 8 * n + 100_000:
            break
        cell *= 2.0
    total = int(cnt.sum())
    box = np.repeat(np.arange(n), cnt)
    k = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    cx = i0[box, 0] + k % span[box, 0]
    cy = i0[box, 1] + k // span[box, 0]
    key = cx * (int(i1[:, 1].max()) + 2) + cy
    order = np.argsort(key, kind="stable")
    key, box, cx, cy = key[order], box[order], cx[order], cy[order]
    end = np.searchsorted(key, key, side="right")
    later = end - np.arange(total) - 1
    m = int(later.sum())
    if m > MAX_BROAD_ROWS:
        raise InputError(f"certify: {m} candidate segment pairs in the broad phase is over the "
                         f"bound of {MAX_BROAD_ROWS} (paths piled on one spot)")
    a = np.repeat(np.arange(total), later)
    b = a + 1 + (np.arange(m) - np.repeat(np.cumsum(later) - later, later))
    bi, bj = box[a], box[b]
    ov = np.all((lo[bi] <= hi[bj]) & (lo[bj] <= hi[bi]), axis=1)
    corner = np.floor((np.maximum(lo[bi], lo[bj]) - base) / cell).astype(np.int64)
    keep = ov & (corner[:, 0] == cx[a]) & (corner[:, 1] == cy[a])
    bi, bj = bi[keep], bj[keep]
    return np.minimum(bi, bj), np.maximum(bi, bj)


def candidate_pairs(owner: np.ndarray, lo: np.ndarray, hi: np.ndarray, chunk: int = 4
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``i < j`` of segment boxes of different owners that overlap. Runs of
    ``chunk`` consecutive segments of one owner share a box in the grid (:func:`box_pairs`), so
    a path's own neighbours cost nothing; chunk pairs are then expanded and filtered."""
    n = len(owner)
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    new_owner = np.concatenate([[True], owner[1:] != owner[:-1]])
    first = np.flatnonzero(new_owner)
    local = np.arange(n) - np.repeat(first, np.diff(np.append(first, n)))
    start = np.flatnonzero(new_owner | (local % chunk == 0))
    size = np.diff(np.append(start, n))
    clo, chi = np.minimum.reduceat(lo, start, axis=0), np.maximum.reduceat(hi, start, axis=0)
    ci, cj = box_pairs(clo, chi)
    other = owner[start[ci]] != owner[start[cj]]
    ci, cj = ci[other], cj[other]
    cnt = size[ci] * size[cj]
    total = int(cnt.sum())
    if total > MAX_BROAD_ROWS:
        raise InputError(f"certify: {total} candidate segment pairs is over the bound of "
                         f"{MAX_BROAD_ROWS} (paths piled on one spot)")
    q = np.repeat(np.arange(len(ci), dtype=np.int32), cnt)
    k = np.arange(total, dtype=np.int32) - np.repeat((np.cumsum(cnt) - cnt).astype(np.int32), cnt)
    sj = size[cj].astype(np.int32)[q]
    i = start[ci].astype(np.int32)[q] + k // sj
    j = start[cj].astype(np.int32)[q] + k % sj
    x0, y0, x1, y1 = lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]
    ov = (x0[i] <= x1[j]) & (x0[j] <= x1[i]) & (y0[i] <= y1[j]) & (y0[j] <= y1[i])
    return i[ov].astype(np.int64), j[ov].astype(np.int64)


def _point_segment(q, p0, p1):
    d = p1 - p0
    dd = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
    w = q - p0
    t = np.clip((w[:, 0] * d[:, 0] + w[:, 1] * d[:, 1]) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    f = p0 + d * t[:, None]
    return np.hypot(*(q - f).T)


def segment_distance(a0, a1, b0, b1) -> np.ndarray:
    """Exact distance between segments [a0, a1] and [b0, b1] (rows)."""
    d = np.minimum(np.minimum(_point_segment(a0, b0, b1), _point_segment(a1, b0, b1)),
                   np.minimum(_point_segment(b0, a0, a1), _point_segment(b1, a0, a1)))

    def side(p, q, r):
        return np.sign((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1])
                       - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))

    cross = (side(a0, a1, b0) * side(a0, a1, b1) < 0) & (side(b0, b1, a0) * side(b0, b1, a1) < 0)
    return np.where(cross, 0.0, d)


def _dot(a, b):
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]


def _disc(w, e, ee, R):
    """t with |w + t e| < R for unit (or zero, ``ee = |e|^2``) e: (lo, hi), NaN where empty."""
    b = _dot(w, e)
    c = _dot(w, w) - R * R
    disc = b * b - ee * c
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(np.where(disc > 0, disc, np.nan))
        lo, hi = (-b - root) / ee, (-b + root) / ee
    still = ee == 0  # a point: all t or none
    if still.any():
        lo = np.where(still, np.where(c < 0, -np.inf, np.nan), lo)
        hi = np.where(still, np.where(c < 0, np.inf, np.nan), hi)
    return lo, hi


def _between(c0, c1, lo, hi):
    """t with lo < c0 + c1 t < hi: (lo, hi), NaN where empty."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (lo - c0) / c1, (hi - c0) / c1
    tl, th = np.minimum(ta, tb), np.maximum(ta, tb)
    flat = c1 == 0
    if flat.any():
        inside = (c0 > lo) & (c0 < hi)
        tl = np.where(flat, np.where(inside, -np.inf, np.nan), tl)
        th = np.where(flat, np.where(inside, np.inf, np.nan), th)
    return tl, th


def near_span(o, e, L, b0, b1, R) -> tuple[np.ndarray, np.ndarray]:
    """The interval of ``t`` in ``[0, L]`` where ``o + t e`` (``e`` unit or zero) lies closer
    than ``R`` to segment [b0, b1]: (lo, hi), NaN where empty (rows)."""
    d = b1 - b0
    bl = np.hypot(d[:, 0], d[:, 1])
    bu = d / np.where(bl > 0, bl, 1.0)[:, None]
    n = np.stack([-bu[:, 1], bu[:, 0]], axis=1)
    w = o - b0
    ee = _dot(e, e)
    l_lo, l_hi = _between(_dot(w, bu), _dot(e, bu), 0.0, bl)
    n_lo, n_hi = _between(_dot(w, n), _dot(e, n), -R, R)
    slab_lo, slab_hi = np.fmax(l_lo, n_lo), np.fmin(l_hi, n_hi)
    no_slab = ~(slab_lo < slab_hi) | np.isnan(l_lo) | np.isnan(n_lo) | (bl == 0)
    slab_lo, slab_hi = np.where(no_slab, np.nan, slab_lo), np.where(no_slab, np.nan, slab_hi)
    d0 = _disc(w, e, ee, R)
    d1 = _disc(o - b1, e, ee, R)
    lo = np.fmin(np.fmin(slab_lo, d0[0]), d1[0])
    hi = np.fmax(np.fmax(slab_hi, d0[1]), d1[1])
    lo, hi = np.maximum(lo, 0.0), np.minimum(hi, L)
    empty = ~(lo <= hi)
    return np.where(empty, np.nan, lo), np.where(empty, np.nan, hi)


def point_at(points: np.ndarray, s_at: np.ndarray, s: float) -> tuple[float, float]:
    """The point at arc length ``s`` of a polyline with cumulative arc lengths ``s_at``."""
    x = float(np.interp(s, s_at, points[:, 0]))
    y = float(np.interp(s, s_at, points[:, 1]))
    return (x, y)


# -- the map --------------------------------------------------------------------------------
def _grid_faults(free: np.ndarray, cell: float, p0, p1, r) -> np.ndarray:
    """Per segment: the footprint swept along it touches a blocked cell or leaves the grid."""
    H, W = free.shape
    lo = (np.minimum(p0, p1) - r[:, None]) / cell
    hi = (np.maximum(p0, p1) + r[:, None]) / cell
    # off the grid (the outside is wall): a convex rectangle, so the ends decide
    bad = ~np.all((np.minimum(p0, p1) >= r[:, None]) &
                  (np.maximum(p0, p1) <= np.array([W, H]) * cell - r[:, None]), axis=1)
    i0 = np.clip(np.floor(lo).astype(np.int64), 0, [W - 1, H - 1])
    i1 = np.clip(np.floor(hi).astype(np.int64), 0, [W - 1, H - 1])
    span = i1 - i0 + 1
    cnt = span[:, 0] * span[:, 1]
    if cnt.sum() > MAX_BROAD_ROWS:
        raise InputError("certify: the paths cover too many map cells to check")
    seg = np.repeat(np.arange(len(p0)), cnt)
    k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    cx, cy = i0[seg, 0] + k % span[seg, 0], i0[seg, 1] + k // span[seg, 0]
    blocked = ~free[cy, cx]
    seg, cx, cy = seg[blocked], cx[blocked], cy[blocked]
    if len(seg):
        c = np.stack([cx, cy], axis=1) * cell
        corners = [c, c + [cell, 0], c + [cell, cell], c + [0, cell]]
        a0, a1 = p0[seg], p1[seg]
        d = np.min([segment_distance(a0, a1, corners[q], corners[(q + 1) % 4])
                    for q in range(4)], axis=0)
        inside = np.all((a0 >= c) & (a0 <= c + cell), axis=1)
        hit = (d < r[seg]) | inside
        bad[np.unique(seg[hit])] = True
    return bad


def map_faults(m: Any, p0: np.ndarray, p1: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Per segment: True where the footprint of radius ``r`` swept along it is not clear of
    the map ``m`` (see the module docstring for how exact each kind of map is)."""
    if len(p0) == 0:
        return np.zeros(0, dtype=bool)
    free, cell = getattr(m, "free", None), getattr(m, "cell", 1.0)
    if isinstance(free, np.ndarray) and free.ndim == 2 and free.dtype == bool:
        return _grid_faults(free, float(cell), p0, p1, r)
    polys, bounds = getattr(m, "obstacles", None), getattr(m, "bounds", None)
    if isinstance(polys, tuple) and bounds is not None and len(bounds) == 4:
        import shapely

        x0, y0, x1, y1 = (float(v) for v in bounds)
        bad = ~np.all((np.minimum(p0, p1) > np.array([x0, y0]) + r[:, None]) &
                      (np.maximum(p0, p1) < np.array([x1, y1]) - r[:, None]), axis=1)
        if polys:
            lines = shapely.linestrings(np.stack([p0, p1], axis=1))
            solid = shapely.union_all(list(polys))
            bad |= shapely.distance(solid, lines) <= r
        return bad
    if not callable(getattr(m, "is_free", None)):
        raise InputError(f"certify: map must have is_free(points, radius), got "
                         f"{type(m).__name__}")
    # Any other map: samples every h along each segment, each checked with a disc h/2 larger
    # (every point of the segment lies within h/2 of a sample): conservative.
    h = float(getattr(m, "resolution", 0.05) or 0.05)
    h = min(h, 0.05) if math.isfinite(h) and h > 0 else 0.05
    n = np.maximum(np.ceil(np.hypot(*(p1 - p0).T) / h).astype(np.int64), 1) + 1
    seg = np.repeat(np.arange(len(p0)), n)
    t = (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)) / (n[seg] - 1)
    q = p0[seg] + (p1 - p0)[seg] * t[:, None]
    ok = np.ones(len(q), dtype=bool)
    for rad in np.unique(r):
        rows = r[seg] == rad
        ok[rows] = np.asarray(m.is_free(q[rows], float(rad) + h / 2), dtype=bool).reshape(-1)
    bad = np.zeros(len(p0), dtype=bool)
    bad[np.unique(seg[~ok])] = True
    return bad
