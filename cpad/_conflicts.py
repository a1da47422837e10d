"""Exact conflict sets between footprint-swept polylines, vectorised.

Two robots on paths A and B conflict at arc lengths (u, v) when ``|A(u) - B(v)| < R`` with
``R = r_a + r_b + margin``. Over one pair of segments the set is convex (the distance between two
affine functions is convex), and non-empty exactly when the segments are closer than ``R``. The
conflict set of two paths is the union of these convex pieces; two pieces in neighbouring cells of
the (segment of A, segment of B) grid are connected exactly when the shared edge of the cells meets
the set, i.e. when the shared vertex is closer than ``R`` to the other segment. Connected components
of that piece graph are the conflict regions, and their projections on each path are the hulls of
the pieces' projections (the projection of a connected set is an interval).

The projection of one piece on A is the set of ``u`` for which ``A(u)`` lies in the open capsule
of radius ``R`` around segment B: the union of a rectangle and two discs, each cut by a line in an
interval, so it is computed in closed form.
"""

from __future__ import annotations

import numpy as np

from .geometry import unbounded_division

__all__ = ["SegmentTable", "candidate_pairs", "segment_distance", "capsule_interval",
           "point_segment_distance", "conflict_components"]


class SegmentTable:
    """All segments of a set of polylines, as flat arrays.

    ``owner[k]`` is the polyline index of segment ``k``, ``local[k]`` its index in that polyline,
    ``p0``/``p1`` its ends, ``s0`` the arc length at ``p0``, ``length`` and ``unit`` its length and
    direction, ``radius[k]`` the owner's footprint radius.
    """

    __slots__ = ("owner", "local", "p0", "p1", "s0", "length", "unit", "radius", "first")

    def __init__(self, polylines: list[np.ndarray], arclengths: list[np.ndarray],
                 radii: np.ndarray):
        counts = np.array([len(p) - 1 for p in polylines], dtype=np.int64)
        self.first = np.concatenate([[0], np.cumsum(counts)])
        self.owner = np.repeat(np.arange(len(polylines), dtype=np.int64), counts)
        self.local = np.arange(self.first[-1], dtype=np.int64) - self.first[self.owner]
        if polylines:
            self.p0 = np.concatenate([p[:-1] for p in polylines])
            self.p1 = np.concatenate([p[1:] for p in polylines])
            self.s0 = np.concatenate([s[:-1] for s in arclengths])
        else:
            self.p0 = self.p1 = np.zeros((0, 2))
            self.s0 = np.zeros(0)
        d = self.p1 - self.p0
        self.length = np.hypot(d[:, 0], d[:, 1])
        self.unit = d / np.where(self.length > 0, self.length, 1.0)[:, None]
        self.radius = np.asarray(radii, dtype=float)[self.owner]

    def __len__(self) -> int:
        return len(self.owner)


def point_segment_distance(q: np.ndarray, p0: np.ndarray, unit: np.ndarray,
                           length: np.ndarray) -> np.ndarray:
    t = np.clip(np.einsum("ij,ij->i", q - p0, unit), 0.0, length)
    foot = p0 + unit * t[:, None]
    return np.hypot(*(q - foot).T)


def _point_segment_xy(qx, qy, px, py, ux, uy, length):
    """:func:`point_segment_distance` on coordinate columns (the same arithmetic)."""
    t = np.clip((qx - px) * ux + (qy - py) * uy, 0.0, length)
    return np.hypot(qx - (px + ux * t), qy - (py + uy * t))


def _segment_distance_xy(a, b) -> np.ndarray:
    """:func:`segment_distance` on columns ``(x0, y0, x1, y1, ux, uy, length)`` of each side."""
    ax0, ay0, ax1, ay1, aux, auy, al = a
    bx0, by0, bx1, by1, bux, buy, bl = b
    d = np.minimum(np.minimum(_point_segment_xy(ax0, ay0, bx0, by0, bux, buy, bl),
                              _point_segment_xy(ax1, ay1, bx0, by0, bux, buy, bl)),
                   np.minimum(_point_segment_xy(bx0, by0, ax0, ay0, aux, auy, al),
                              _point_segment_xy(bx1, by1, ax0, ay0, aux, auy, al)))

    def orient(px, py, qx, qy, rx, ry):
        return np.sign((qx - px) * (ry - py) - (qy - py) * (rx - px))

    crossing = ((orient(ax0, ay0, ax1, ay1, bx0, by0) * orient(ax0, ay0, ax1, ay1, bx1, by1) < 0)
                & (orient(bx0, by0, bx1, by1, ax0, ay0) * orient(bx0, by0, bx1, by1, ax1, ay1) < 0))
    d[crossing] = 0.0
    return d


def _closer_than_xy(a, b, R) -> np.ndarray:
    """``_segment_distance_xy(a, b) < R``, the same decisions with less work: the distance
    is the least of four point-segment distances (0 where the segments cross), so a pair is
    closer than R exactly when one of them is, or they cross (and R > 0); the first one
    settles most pairs, the others are computed for the rest only."""
    ax0, ay0, ax1, ay1, aux, auy, al = a
    bx0, by0, bx1, by1, bux, buy, bl = b
    close = _point_segment_xy(ax0, ay0, bx0, by0, bux, buy, bl) < R
    rest = np.flatnonzero(~close)
    if rest.size:
        sub = _segment_distance_xy([c[rest] for c in a], [c[rest] for c in b])
        close[rest] = sub < R[rest]
    return close


def segment_distance(a0, a1, au, al, b0, b1, bu, bl) -> np.ndarray:
    """Distance between segments (vectorised over rows)."""
    return _segment_distance_xy((a0[:, 0], a0[:, 1], a1[:, 0], a1[:, 1], au[:, 0], au[:, 1], al),
                                (b0[:, 0], b0[:, 1], b1[:, 0], b1[:, 1], bu[:, 0], bu[:, 1], bl))


def _line_disc(ox, oy, ex, ey, cx, cy, R):
    """Interval of t with |o + t e - c| < R (e unit): (lo, hi), NaN where empty (columns)."""
    wx, wy = ox - cx, oy - cy
    b = wx * ex + wy * ey
    cc = (wx * wx + wy * wy) - R * R
    disc = b * b - cc
    root = np.sqrt(np.where(disc > 0, disc, np.nan))
    return -b - root, -b + root


def _linear_between(c0, c1, lo, hi):
    """Interval of t with lo < c0 + c1 t < hi (unbounded -> inf), NaN where empty."""
    with unbounded_division():
        t_a = (lo - c0) / c1
        t_b = (hi - c0) / c1
    tl = np.where(c1 > 0, t_a, np.where(c1 < 0, t_b, -np.inf))
    th = np.where(c1 > 0, t_b, np.where(c1 < 0, t_a, np.inf))
    const_ok = (c0 > lo) & (c0 < hi)
    tl = np.where((c1 == 0) & ~const_ok, np.nan, tl)
    th = np.where((c1 == 0) & ~const_ok, np.nan, th)
    return tl, th


def capsule_interval(o, e, L, b0, bu, bl, R):
    """Interval of ``t`` in ``[0, L]`` where ``o + t e`` lies in the open capsule of radius ``R``
    around segment (b0, bu, bl). Returns (lo, hi); NaN where empty. Vectorised over rows."""
    return _capsule_interval_xy((o[:, 0], o[:, 1], e[:, 0], e[:, 1], L),
                                (b0[:, 0], b0[:, 1], bu[:, 0], bu[:, 1], bl), R)


def _capsule_interval_xy(a, b, R):
    """:func:`capsule_interval` on columns ``(x0, y0, ux, uy, length)`` of the moving point's
    segment ``a`` and of the capsule's segment ``b``."""
    ox, oy, ex, ey, L = a
    bx, by, bux, buy, bl = b
    wx, wy = ox - bx, oy - by
    # rectangle: 0 <= longitudinal <= bl and |lateral| < R (lateral along (-buy, bux))
    l_lo, l_hi = _linear_between(wx * bux + wy * buy, ex * bux + ey * buy,
                                 -1e-12 * (1 + bl), bl * (1 + 1e-12))
    n_lo, n_hi = _linear_between(wx * -buy + wy * bux, ex * -buy + ey * bux, -R, R)
    r_lo, r_hi = np.maximum(l_lo, n_lo), np.minimum(l_hi, n_hi)
    empty = ~(r_lo < r_hi)
    r_lo[empty] = np.nan
    r_hi[empty] = np.nan
    d0_lo, d0_hi = _line_disc(ox, oy, ex, ey, bx, by, R)
    d1_lo, d1_hi = _line_disc(ox, oy, ex, ey, bx + bux * bl, by + buy * bl, R)
    lo = np.fmin(np.fmin(r_lo, d0_lo), d1_lo)
    hi = np.fmax(np.fmax(r_hi, d0_hi), d1_hi)
    lo = np.maximum(lo, 0.0)
    hi = np.minimum(hi, L)
    bad = ~(lo < hi)
    lo[bad] = np.nan
    hi[bad] = np.nan
    return lo, hi


#: candidate pairs materialised at once in the broad phase (memory ~ 100 bytes each)
PAIR_CHUNK = 1 << 21
#: at most this many grid pieces per segment on average (long segments cut coarser past it)
_PIECES_PER_SEGMENT = 16


def candidate_pairs(seg: SegmentTable, margin: float, *, allowed: np.ndarray | None = None,
                    obstacles_from: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Segment pairs (i, j) of different owners closer than ``r_i + r_j + margin``, each
    unordered pair once with ``owner[i] < owner[j]``. ``allowed[owner_i, owner_j]`` (a boolean
    matrix) may exclude owner pairs; ``obstacles_from``: owners from this index on (obstacles)
    are never paired with each other (the same as such a matrix, without its n^2 memory).

    Broad phase on a uniform grid in numpy: segments are cut into pieces no longer than the
    reach, each piece is filed under the cell of its midpoint, and pieces of *different*
    owners in the same or neighbouring cells are paired (pieces of one owner, however densely a
    recorded track folds on itself, are never paired). Pieces are sorted by (cell, owner), so
    the pieces of one owner in one cell (a *group*) share their partner ranges: the ranges are
    found once per group and per neighbouring cell. Each candidate passes a box test on the
    pieces' boxes padded by their radii and half the margin, then the narrow phase (the exact
    segment distance). Pairs are generated and filtered in chunks of :data:`PAIR_CHUNK`, so
    memory stays proportional to the pieces plus the pairs that are really near, whatever the
    distribution of segment lengths.
    """
    empty = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if len(seg) == 0 or seg.owner.max() == 0:
        return empty
    reach = 2.0 * float(seg.radius.max()) + margin
    lo_all = np.minimum(seg.p0, seg.p1).min(axis=0)
    extent = float((np.maximum(seg.p0, seg.p1).max(axis=0) - lo_all).max())
    # pieces no longer than the reach, unless that would make far more pieces than segments
    # (a few kilometre-long segments beside centimetre footprints), and cells at most 2^20 a side
    piece = max(reach, float(seg.length.sum()) / (_PIECES_PER_SEGMENT * len(seg)),
                extent / float(1 << 20), 1e-6)
    n_cut = np.maximum(1, np.ceil(seg.length / piece).astype(np.int64))
    if int(n_cut.max()) == 1:
        row = np.arange(len(seg))
        a0, a1 = seg.p0, seg.p1
    else:
        row = np.repeat(np.arange(len(seg)), n_cut)
        k = np.arange(len(row)) - np.repeat(np.cumsum(n_cut) - n_cut, n_cut)
        d = (seg.p1 - seg.p0)[row] / n_cut[row][:, None]
        a0 = seg.p0[row] + d * k[:, None]            # the piece's ends
        a1 = a0 + d
        del k, d
    mid = 0.5 * (a0 + a1)
    # two pieces closer than `reach` have midpoints closer than reach + both half lengths
    h = reach + float((seg.length / n_cut).max())
    cell = np.floor((mid - mid.min(axis=0)) / h).astype(np.int64)
    del mid
    ny = int(cell[:, 1].max()) + 3
    n_own = int(seg.owner.max()) + 1
    ckey = (cell[:, 0] + 1) * ny + (cell[:, 1] + 1)
    del cell
    own = seg.owner[row]
    skey = ckey * n_own + own
    order = np.argsort(skey, kind="stable")
    row, own, skey = row[order], own[order], skey[order]
    # the pieces' boxes padded by their radius and half the margin (two boxes overlap exactly
    # when the pieces' boxes are within r_i + r_j + margin), a hair wider for rounding
    pad = (seg.radius[row] + 0.5 * margin) * (1.0 + 1e-9) + 1e-12
    lo = np.minimum(a0, a1)[order]
    hi = np.maximum(a0, a1)[order]
    box = [lo[:, 0] - pad, lo[:, 1] - pad, hi[:, 0] + pad, hi[:, 1] + pad]
    del a0, a1, order, lo, hi, pad
    # groups: the pieces of one owner in one cell; cells: the groups of one cell
    n = len(row)
    g_first = np.flatnonzero(np.concatenate([[True], skey[1:] != skey[:-1]]))
    g_end = np.append(g_first[1:], n)
    g_key = skey[g_first]
    g_own = own[g_first]
    g_cell = g_key // n_own
    del skey
    c_at = np.flatnonzero(np.concatenate([[True], g_cell[1:] != g_cell[:-1]]))
    c_key = g_cell[c_at]
    c_first = g_first[c_at]
    c_end = np.append(c_first[1:], n)
    # Partner ranges of each group: for each of the 5 cells of a half neighbourhood, the
    # pieces of other owners there (for its own cell, of larger owners only).
    starts, stops = [], []
    for dx, dy in ((0, 0), (1, -1), (1, 0), (1, 1), (0, 1)):
        if dx == 0 and dy == 0:
            c = np.searchsorted(c_key, g_cell)
            starts.append(g_end)
            stops.append(c_end[c])
            continue
        target = g_cell + dx * ny + dy
        c = np.minimum(np.searchsorted(c_key, target), len(c_key) - 1)
        hit = c_key[c] == target
        lo_c = np.where(hit, c_first[c], 0)
        hi_c = np.where(hit, c_end[c], 0)
        # my owner's group in that cell, if any: [o_lo, o_hi) splits the cell's range
        g = np.searchsorted(g_key, target * n_own + g_own)
        o_lo = np.where(g < len(g_key), g_first[np.minimum(g, len(g_key) - 1)], n)
        there = (g < len(g_key)) & (g_key[np.minimum(g, len(g_key) - 1)] == target * n_own + g_own)
        o_hi = np.where(there, g_end[np.minimum(g, len(g_key) - 1)], o_lo)
        o_lo = np.clip(o_lo, lo_c, hi_c)
        o_hi = np.clip(o_hi, lo_c, hi_c)
        starts += [lo_c, o_hi]
        stops += [o_lo, hi_c]
    starts, stops = np.stack(starts, axis=1), np.stack(stops, axis=1)
    counts = np.maximum(stops - starts, 0)
    del stops
    g_size = g_end - g_first
    per_piece = np.repeat(counts.sum(axis=1), g_size)   # partners of each (sorted) piece
    piece_group = np.repeat(np.arange(len(g_first)), g_size)
    cum = np.cumsum(per_piece)
    # the narrow phase's columns in the pieces' (sorted) order: gathers stay near each other
    cols = [x[row] for x in (seg.p0[:, 0], seg.p0[:, 1], seg.p1[:, 0], seg.p1[:, 1],
                             seg.unit[:, 0], seg.unit[:, 1], seg.length)]
    rad = seg.radius[row]
    out_i, out_j = [], []
    first = 0
    while first < n:
        # the next chunk of pieces whose pairs fit in PAIR_CHUNK (at least one piece)
        done = cum[first - 1] if first else 0
        last = max(int(np.searchsorted(cum, done + PAIR_CHUNK, side="right")), first + 1)
        grp = piece_group[first:last]
        c = counts[grp].ravel()
        total = int(c.sum())
        if total:
            pa = np.repeat(np.arange(first, last), per_piece[first:last])
            nz = np.flatnonzero(c)   # most of the 9 ranges of a piece are empty
            cn = c[nz]
            pb = np.repeat(starts[grp].ravel()[nz] - (np.cumsum(cn) - cn), cn)
            pb += np.arange(total)
            if allowed is not None or obstacles_from is not None:
                oa, ob = own[pa], own[pb]
                keep = np.ones(total, bool)
                if allowed is not None:
                    keep &= allowed[np.minimum(oa, ob), np.maximum(oa, ob)]
                if obstacles_from is not None:
                    keep &= (oa < obstacles_from) | (ob < obstacles_from)
                pa, pb = pa[keep], pb[keep]
                del oa, ob, keep
            near = ((box[0][pa] <= box[2][pb]) & (box[0][pb] <= box[2][pa])
                    & (box[1][pa] <= box[3][pb]) & (box[1][pb] <= box[3][pa]))
            pa, pb = pa[near], pb[near]
            del near
            # the distance is symmetric (the same four point-segment distances and crossing
            # test either way round), so the pair is ordered by owner afterwards
            R = rad[pa] + rad[pb] + margin
            close = _closer_than_xy([c[pa] for c in cols], [c[pb] for c in cols], R)
            pa, pb = pa[close], pb[close]
            swap = own[pa] > own[pb]
            out_i.append(row[np.where(swap, pb, pa)])
            out_j.append(row[np.where(swap, pa, pb)])
        first = last
    if not out_i:
        return empty
    i, j = np.concatenate(out_i), np.concatenate(out_j)
    # pieces of a segment that was cut may pair with the same segment more than once
    multi = (n_cut[i] > 1) | (n_cut[j] > 1)
    if multi.any():
        uniq = np.unique(i[multi] * len(seg) + j[multi])
        i = np.concatenate([i[~multi], uniq // len(seg)])
        j = np.concatenate([j[~multi], uniq % len(seg)])
    return i, j


def segment_tree(seg: SegmentTable):
    """A shapely STRtree over the segments (as line strings)."""
    import shapely

    return shapely.STRtree(shapely.linestrings(np.stack([seg.p0, seg.p1], axis=1)))


def expanded_boxes(p0: np.ndarray, p1: np.ndarray, reach: np.ndarray | float):
    """Axis-aligned boxes around segments, grown by ``reach`` [m]."""
    import shapely

    reach = np.broadcast_to(np.asarray(reach, dtype=float), (len(p0),))
    lo = np.minimum(p0, p1) - reach[:, None]
    hi = np.maximum(p0, p1) + reach[:, None]
    return shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1])


def conflict_components(seg: SegmentTable, i: np.ndarray, j: np.ndarray, margin: float,
                        parallel_cos: float = 0.985):
    """Group conflicting segment pairs into regions.

    Returns a dict of arrays, one row per region: ``a``, ``b`` (owners, as ordered in the pairs),
    ``a_lo``, ``a_hi``, ``b_lo``, ``b_hi`` (arc-length intervals), ``cos`` (in [-1, 1]: the
    length-weighted share of the region where the paths run parallel, minus the share where they
    run opposite; pieces within ``parallel_cos`` of neither count as crossing).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(i)
    empty = {k: np.zeros(0) for k in ("a_lo", "a_hi", "b_lo", "b_hi", "cos")}
    if n == 0:
        return {"a": np.zeros(0, np.int64), "b": np.zeros(0, np.int64), **empty}
    oa, ob = seg.owner[i], seg.owner[j]
    la, lb = seg.local[i], seg.local[j]
    R = seg.radius[i] + seg.radius[j] + margin

    # Projections of each convex piece onto each path.
    side_i = (seg.p0[i, 0], seg.p0[i, 1], seg.unit[i, 0], seg.unit[i, 1], seg.length[i])
    side_j = (seg.p0[j, 0], seg.p0[j, 1], seg.unit[j, 0], seg.unit[j, 1], seg.length[j])
    ua_lo, ua_hi = _capsule_interval_xy(side_i, side_j, R)
    ub_lo, ub_hi = _capsule_interval_xy(side_j, side_i, R)
    # Pieces that only touch (distance == R within rounding) have empty projections: drop them.
    ok = np.isfinite(ua_lo) & np.isfinite(ub_lo)
    if not ok.all():
        i, j, oa, ob, la, lb, R = (x[ok] for x in (i, j, oa, ob, la, lb, R))
        ua_lo, ua_hi, ub_lo, ub_hi = ua_lo[ok], ua_hi[ok], ub_lo[ok], ub_hi[ok]
        side_i, side_j = tuple(x[ok] for x in side_i), tuple(x[ok] for x in side_j)
        n = len(i)
        if n == 0:
            return {"a": np.zeros(0, np.int64), "b": np.zeros(0, np.int64), **empty}

    # Piece graph: neighbours (a+1, b) and (a, b+1) within one owner pair.
    _, pair = np.unique(oa * (int(seg.owner.max()) + 1) + ob, return_inverse=True)
    pair = pair.astype(np.int64)
    span = int(max(la.max(), lb.max())) + 2
    key = (pair * span + la) * span + lb
    order = np.argsort(key, kind="stable")
    skey = key[order]
    rows, cols = [], []
    for da, step in ((1, span), (0, 1)):
        # the neighbour's key is the key plus `step` (la + 1 and lb + 1 stay below span): the
        # queries come sorted, which keeps the binary searches in cache
        nkey = skey + step
        pos_c = np.minimum(np.searchsorted(skey, nkey), n - 1)
        hit = skey[pos_c] == nkey
        src = order[hit]
        dst = order[pos_c[hit]]
        # shared vertex: the end of A's segment i tested against B's segment j (or the other
        # way round)
        end, other = (i, side_j) if da else (j, side_i)
        x0, y0, ux, uy, length = (c[src] for c in other)
        dist = _point_segment_xy(seg.p1[end[src], 0], seg.p1[end[src], 1], x0, y0, ux, uy, length)
        link = dist < R[src]
        rows.append(src[link])
        cols.append(dst[link])
    rows_a, cols_a = np.concatenate(rows), np.concatenate(cols)
    g = coo_matrix((np.ones(len(rows_a), dtype=np.int8), (rows_a, cols_a)), shape=(n, n))
    ncomp, label = connected_components(g, directed=False)

    a_lo = seg.s0[i] + ua_lo
    a_hi = seg.s0[i] + ua_hi
    b_lo = seg.s0[j] + ub_lo
    b_hi = seg.s0[j] + ub_hi
    # a piece's weight: its extent on the shorter side, so that many short segments (a
    # sampled arc) against one long segment do not outweigh a long parallel stretch
    w = np.minimum(ua_hi - ua_lo, ub_hi - ub_lo)
    cosang = side_i[2] * side_j[2] + side_i[3] * side_j[3]
    del side_i, side_j

    out_a = np.zeros(ncomp, np.int64)
    out_b = np.zeros(ncomp, np.int64)
    out_a[label] = oa
    out_b[label] = ob
    res = {"a": out_a, "b": out_b}
    for name, vals, fn in (("a_lo", a_lo, np.minimum), ("b_lo", b_lo, np.minimum),
                           ("a_hi", a_hi, np.maximum), ("b_hi", b_hi, np.maximum)):
        init = np.full(ncomp, np.inf if fn is np.minimum else -np.inf)
        fn.at(init, label, vals)
        res[name] = init
    # Kind score: +1 where the directions agree within `parallel_cos`, -1 where they oppose,
    # 0 otherwise, weighted by the piece's extent (the smaller of its two projections); the majority decides.
    score = np.where(cosang >= parallel_cos, 1.0, np.where(cosang <= -parallel_cos, -1.0, 0.0))
    wsum = np.bincount(label, weights=w, minlength=ncomp)
    csum = np.bincount(label, weights=w * score, minlength=ncomp)
    res["cos"] = csum / np.where(wsum > 0, wsum, 1.0)
    return res
