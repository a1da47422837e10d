"""The numba kernels of :mod:`occupancy._kernels` (imported only by its ``kernels()``: this
module imports numba). Module-level functions, so that ``cache=True`` keeps their machine code
between processes."""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["mark_free", "apply"]

#: [cells] as ``occupancy._raycast._SNAP`` (checked by the tests)
_SNAP = 1e-9

jit = numba.njit(cache=True, nogil=True)


@jit
def t_last(a0, a1):
    fa0 = math.floor(a0)
    n = abs(math.floor(a1) - fa0)
    if n <= 0:
        return -1.0
    da = a1 - a0
    pos = 1.0 if da > 0 else 0.0
    step = 1.0 if da > 0 else -1.0
    return (fa0 + pos + step * (n - 1) - a0) / da


@jit
def axis(flat, a0, a1, b0, b1, drop, a_stride, b_stride):
    """The crossings of one axis (``_raycast._axis_ids``), marked in ``flat``."""
    m = a0.size
    b_max = 0.0
    for r in range(m):
        b_max = max(b_max, b0[r], b1[r])
    b_max_cell = math.floor(b_max)
    size = flat.size
    # each ray's crossings once (both passes below read them)
    ngs = np.empty(m, np.int64)
    ia0s = np.empty(m, np.int64)
    stgs = np.empty(m, np.int64)
    dbs = np.empty(m)
    b_at0s = np.empty(m)
    for r in range(m):
        fa0 = math.floor(a0[r])
        da = a1[r] - a0[r]
        n = int(abs(math.floor(a1[r]) - fa0))
        pos = da > 0
        if n > 0:
            t0 = (fa0 + (1.0 if pos else 0.0) - a0[r]) / da
            dt = (1.0 if pos else -1.0) / da
        else:
            t0 = 0.0
            dt = 0.0
        dbs[r] = dt * (b1[r] - b0[r])
        ngs[r] = n - (1 if drop[r] else 0)
        b_at0s[r] = b0[r] + t0 * (b1[r] - b0[r])
        stgs[r] = 1 if pos else -1
        ia0s[r] = int(fa0) + stgs[r]
    for falling in (False, True):
        snap = -_SNAP if falling else _SNAP
        start_i = 0
        for r in range(m):
            db = dbs[r]
            if (db < 0) != falling:
                continue
            ng = ngs[r]
            if ng <= 0:
                continue
            base = b_at0s[r] + snap - float(start_i) * db
            stg = stgs[r]
            ia0 = ia0s[r]
            for k in range(ng):
                b = base + float(start_i + k) * db
                if falling:
                    ib = int(max(math.ceil(b), 1.0)) - 1
                else:
                    ib = int(min(b, b_max_cell))
                cid = (ia0 + stg * k) * a_stride + ib * b_stride
                if 0 <= cid < size:
                    flat[cid] = True
            start_i += ng


@jit
def mark_free(flat, width, u0, v0, u1, v1):
    m = u1.size
    drop_x = np.zeros(m, np.bool_)
    drop_y = np.zeros(m, np.bool_)
    for r in range(m):
        tlx = t_last(u0[r], u1[r])
        tly = t_last(v0[r], v1[r])
        drop_x[r] = tlx >= 0 and tlx >= tly
        drop_y[r] = tly >= 0 and tly >= tlx
        if tlx >= 0 or tly >= 0:
            cid = int(v0[r]) * width + int(u0[r])
            if 0 <= cid < flat.size:
                flat[cid] = True
    one = np.int64(1)
    axis(flat, u0, u1, v0, v1, drop_x, one, np.int64(width))
    axis(flat, v0, v1, u0, u1, drop_y, np.int64(width), one)


@jit
def _add_clamped(a, f, add, lo, hi):
    """``a[j] += add`` where ``f[j]`` (``+ 0`` elsewhere), clamped to ``[lo, hi]``, float32."""
    zero = np.float32(0.0)
    for j in range(a.size):
        x = a[j] + (add if f[j] else zero)
        x = lo if x < lo else x
        a[j] = hi if x > hi else x


@jit
def _or_into(o, f):
    for j in range(o.size):
        o[j] = o[j] | f[j]


@jit
def apply(ls, ld, obs, width, v0, u0, free_w, static_l, moving_l, c):
    """Both layers of the window of ``free_w``'s shape at row ``v0``, column ``u0`` of the
    flat (row-major, ``width`` wide) grids ``ls``, ``ld``, ``obs``; ``static_l``/``moving_l``
    the window's flat ids of static and motion hits (never free cells); ``c`` the float32
    constants (see :func:`occupancy._kernels.apply_update`). Three passes: the hits' old
    values kept, every window cell plus its miss (0 where not free, so hits only clamped),
    then the hits from their old values; the same values as one pass of numpy."""
    h, w = free_w.shape
    ns, nm = static_l.size, moving_l.size
    qs = np.empty(ns, np.int64)
    qm = np.empty(nm, np.int64)
    for k in range(ns):
        qs[k] = (v0 + static_l[k] // w) * width + u0 + static_l[k] % w
    for k in range(nm):
        qm[k] = (v0 + moving_l[k] // w) * width + u0 + moving_l[k] % w
    old_s = np.empty(ns + nm, np.float32)
    old_d = np.empty(ns + nm, np.float32)
    for k in range(ns):
        old_s[k], old_d[k] = ls[qs[k]], ld[qs[k]]
    seen_m = np.empty(nm, np.bool_)
    for k in range(nm):
        old_s[ns + k], old_d[ns + k] = ls[qm[k]], ld[qm[k]]
        seen_m[k] = obs[qm[k]]
    zero = np.float32(0.0)
    # the constants as scalars: read from `c` in the loop they would be reloaded (c might alias
    # the grids, as far as the compiler knows) and the loop would not vectorise
    miss_s, miss_d = c[0], c[1]
    lo_s, hi_s, lo_d, hi_d = c[5], c[6], c[7], c[8]
    # row by row, one layer at a time, on 1-D slices: loops the compiler vectorises (one loop
    # over the three layers does not: it cannot tell they do not overlap)
    for i in range(h):
        row = (v0 + i) * width + u0
        f = free_w[i]
        _add_clamped(ls[row:row + w], f, miss_s, lo_s, hi_s)
        _add_clamped(ld[row:row + w], f, miss_d, lo_d, hi_d)
        _or_into(obs[row:row + w], f)
    for k in range(ns + nm):
        q = qs[k] if k < ns else qm[k - ns]
        if k < ns:
            ds, dd = c[2], c[3]
        else:
            ds, dd = (c[10] if seen_m[k - ns] else zero), c[4]
        x = old_s[k] + ds
        x = c[5] if x < c[5] else x
        ls[q] = c[6] if x > c[6] else x
        y = old_d[k] + dd
        y = c[7] if y < c[7] else y
        ld[q] = c[8] if y > c[8] else y
        if k < ns:
            obs[q] = True


@jit
def neighbourhood(hit_g, ls, obs, width, height, m):
    """For each hit cell: the largest static log-odds and whether every cell is observed in
    its (2m + 1)^2 neighbourhood, clamped at the grid's edge (``OccupancyGrid._classify_hits``)."""
    n = hit_g.size
    neigh = np.full(n, -np.inf, np.float32)
    seen = np.ones(n, np.bool_)
    for k in range(n):
        iy, ix = hit_g[k] // width, hit_g[k] % width
        best = neigh[k]
        ok = True
        for dy in range(-m, m + 1):
            yy = min(max(iy + dy, 0), height - 1) * width
            for dx in range(-m, m + 1):
                nb = yy + min(max(ix + dx, 0), width - 1)
                if ls[nb] > best:
                    best = ls[nb]
                ok = ok and obs[nb]
        neigh[k] = best
        seen[k] = ok
    return neigh, seen


@jit
def close_pairs(x, y, r):
    """All pairs (i < j) of points with ``|p_i - p_j| <= r``, by testing every pair (for the
    few hundred moving cells of a scan; cKDTree.query_pairs' set, in another order)."""
    n = x.size
    r2 = r * r
    count = 0
    for i in range(n):
        for j in range(i + 1, n):
            dx, dy = x[i] - x[j], y[i] - y[j]
            if dx * dx + dy * dy <= r2:
                count += 1
    out = np.empty((count, 2), np.int64)
    c = 0
    for i in range(n):
        for j in range(i + 1, n):
            dx, dy = x[i] - x[j], y[i] - y[j]
            if dx * dx + dy * dy <= r2:
                out[c, 0] = i
                out[c, 1] = j
                c += 1
    return out


@jit
def components(n, pairs):
    """Connected-component labels numbered by each component's smallest node (union-find)."""
    root = np.arange(n)
    for k in range(pairs.shape[0]):
        a, b = pairs[k, 0], pairs[k, 1]
        while root[a] != a:
            a = root[a]
        while root[b] != b:
            b = root[b]
        if a < b:
            root[b] = a
        elif b < a:
            root[a] = b
    lab = np.empty(n, np.int64)
    nxt = 0
    for i in range(n):        # a root is its component's smallest node: met first
        r = i
        while root[r] != r:
            r = root[r]
        if r == i:
            lab[i] = nxt
            nxt += 1
        else:
            lab[i] = lab[r]
    return lab


@jit
def not_seen_through(eu, ev, ch, sh, ls, obs, width, height, behind, l_free):
    """Per hit beam: whether a cell 1 .. ``behind`` cells beyond its end (along the beam,
    clamped at the grid's edge) is unobserved or not confidently free (``ls > l_free``, a
    float32 as numpy compares it)."""
    n = eu.size
    bad = np.zeros(n, np.bool_)
    for r in range(n):
        for k in range(1, behind + 1):
            bu = min(max(int(eu[r] + k * ch[r]), 0), width - 1)
            bv = min(max(int(ev[r] + k * sh[r]), 0), height - 1)
            q = bv * width + bu
            if not obs[q] or ls[q] > l_free:
                bad[r] = True
    return bad


@jit
def fill_disc(mask, u0, v0, rho):
    """``occupancy._kernels.fill_disc``: set the cells of the 2-D ``mask`` whose nearest point
    lies within ``rho`` of ``(u0, v0)`` (the same float expressions, cell by cell)."""
    h, w = mask.shape
    x0, x1 = max(int(math.floor(u0 - rho)), 0), min(int(math.floor(u0 + rho)), w - 1)
    y0, y1 = max(int(math.floor(v0 - rho)), 0), min(int(math.floor(v0 + rho)), h - 1)
    r2 = rho * rho
    for y in range(y0, y1 + 1):
        ys = float(y)
        dy = max(max(ys - v0, v0 - (ys + 1.0)), 0.0)
        dy2 = dy * dy
        for x in range(x0, x1 + 1):
            xs = float(x)
            dx = max(max(xs - u0, u0 - (xs + 1.0)), 0.0)
            if dy2 + dx * dx < r2:
                mask[y, x] = True


@jit
def beam_ends(su, sv, du, dv, width, height):
    """``t_exit`` (``occupancy._raycast.exit_parameter`` of the beams from ``(su, sv)`` along
    ``(du, dv)``) and the beams' ends ``su + du * min(t_exit, 1)`` (and for v): the same
    operations, element by element, as ``OccupancyGrid.insert_scan``'s numpy code."""
    n = du.size
    t_exit = np.empty(n)
    eu = np.empty(n)
    ev = np.empty(n)
    w, h = float(width), float(height)
    for r in range(n):
        a, b = du[r], dv[r]
        tu = (w - su) / a if a > 0 else ((-su) / a if a < 0 else np.inf)
        tv = (h - sv) / b if b > 0 else ((-sv) / b if b < 0 else np.inf)
        t = (tu if tu < tv else tv) * (1.0 - 1e-9)
        t_exit[r] = t
        scale = t if t < 1.0 else 1.0
        eu[r] = su + a * scale
        ev[r] = sv + b * scale
    return t_exit, eu, ev


@jit
def widest_gap(a):
    """The widest gap between neighbouring values of ``a`` (angles in [0, 2 pi)), the one
    across 2 pi included: ``OccupancyGrid``'s ``_angle_gaps`` (sort, then the differences)."""
    b = np.sort(a)
    widest = 2 * math.pi - (b[b.size - 1] - b[0])
    for i in range(1, b.size):
        d = b[i] - b[i - 1]
        if d > widest:
            widest = d
    return widest
