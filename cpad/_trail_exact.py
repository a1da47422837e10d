"""Exact trail tables: the conflicts of two polylines computed segment by segment.

For a follower piece (a stretch of one segment, ``u`` its arc length) and a leader piece
(``v``), the pairs of places closer than ``R`` form the convex set

    E = { (u, v) : |F(u) - L(v)| <= R }       (an ellipse, a strip when the pieces are parallel)

cut by the pieces' ranges (a box) and, for a timed plan, by the cap ``v <= cap(u)`` (the
conflicts the leader passes first; linear on a piece). What a table needs of such a convex set
``K`` is exact and closed-form: a linear objective over ``K`` is extreme on one of a few lines
(the box's sides, the cap's line, or where ``E`` is tangent to the objective's direction), so
intersecting ``E`` with those lines (a quadratic each) and clipping by the other constraints
gives the first follower place ``min u``, the leader's range ``[min v, max v]`` and, at a given
leader place, the first follower place (the set's left boundary, convex in ``v``).

A table (:func:`tables`) pools, per job, one entry ``(U, V)`` per piece pair and per leader
sub-range of at most ``resolution`` metres: ``U`` the first follower place in conflict with
that sub-range, ``V`` its last leader place. ``bound(b) = min { U : V >= b }`` keeps the
follower short of every conflict with the leader's road ahead (exact: no conflict is missed,
whatever lies between two rows), and its rows are where that minimum changes. The only
approximation is on the permissive side: within one sub-range the follower waits for the
leader to clear the whole sub-range.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

_TOL = 1e-9          # [m] the sets are taken this much wider (closed, rounding on the safe side)


def _on_line(F, z0p, z0q, gp, gq):
    """The stretch of the line ``z0 + t g`` (arrays or numbers per problem) inside ``E``, the
    box and under the cap: (non-empty?, (p, q) at one end, (p, q) at the other).

    Coordinates are local: ``p = u - u_a`` in ``[0, lf]``, ``q = v - v_a`` in ``[0, ll]``;
    the cap ``q <= c0 + kap p``. ``F``: the problems' ``c = d.e``, ``wd = w.d``, ``we = w.e``,
    ``k0 = |w|^2 - R^2`` (``w = F(u_a) - L(v_a)``), ``lf``, ``ll``, ``c0``, ``kap``."""
    c, wd, we, k0 = F["c"], F["wd"], F["we"], F["k0"]
    # f(p, q) = p^2 + q^2 - 2c pq + 2 wd p - 2 we q + k0 along the line: a t^2 + 2 hb t + k
    a = gp * gp + gq * gq - 2 * c * gp * gq
    hb = z0p * gp + z0q * gq - c * (z0p * gq + z0q * gp) + wd * gp - we * gq
    k = z0p * z0p + z0q * z0q - 2 * c * z0p * z0q + 2 * wd * z0p - 2 * we * z0q + k0
    a = np.broadcast_to(a, np.shape(k))
    quad = a > 1e-12
    disc = hb * hb - a * k
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        m = -(hb + np.where(hb >= 0, sq, -sq))           # the stable roots m/a and k/m
        r1 = m / a
        r2 = np.where(m != 0, k / m, r1)
        lin = -k / (2 * hb)
    lin_ok = np.abs(hb) > 1e-12
    ok = np.where(quad, disc >= 0, lin_ok | (k <= 0))
    t_lo = np.where(quad, np.minimum(r1, r2), np.where(lin_ok & (hb < 0), lin, -np.inf))
    t_hi = np.where(quad, np.maximum(r1, r2), np.where(lin_ok & (hb > 0), lin, np.inf))
    # the constraints A p + B q + C <= 0 (the box, the cap), each a bound on t
    for A, B, C in ((-1.0, 0.0, 0.0), (1.0, 0.0, -F["lf"]), (0.0, -1.0, 0.0),
                    (0.0, 1.0, -F["ll"]), (-F["kap"], 1.0, -F["c0"])):
        al = A * gp + B * gq
        be = A * z0p + B * z0q + C
        if np.isscalar(al) and al == 0:
            ok = ok & (be <= _TOL)
            continue
        flat = np.abs(al) <= 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -be / al
        ok = ok & (~flat | (be <= _TOL))
        t_hi = np.where(~flat & (al > 0), np.minimum(t_hi, t), t_hi)
        t_lo = np.where(~flat & (al < 0), np.maximum(t_lo, t), t_lo)
    ok = ok & np.isfinite(t_lo) & np.isfinite(t_hi) & (t_lo <= t_hi + 1e-12)
    return ok, (z0p + t_lo * gp, z0q + t_lo * gq), (z0p + t_hi * gp, z0q + t_hi * gq)


def pair_extremes(w, d, e, lf, ll, R, c0, kap):
    """Per piece pair: (conflict?, min p, the q there, max q, the p there) of ``K``."""
    F = _coefficients(w, d, e, lf, ll, R, c0, kap)
    c, wd, we = F["c"], F["wd"], F["we"]
    # the box's sides, the cap's line, and where E is tangent to p (df/dq = 0: q = c p + we)
    # or to q (df/dp = 0: p = c q - wd): a linear objective is extreme on one of them
    lines = ((0.0, 0.0, 0.0, 1.0), (lf, 0.0, 0.0, 1.0), (0.0, 0.0, 1.0, 0.0),
             (0.0, ll, 1.0, 0.0), (0.0, c0, 1.0, kap), (0.0, we, 1.0, c), (-wd, 0.0, c, 1.0))
    N = len(lf)
    hit = np.zeros(N, dtype=bool)
    pmin = np.full(N, np.inf)
    q_at = np.zeros(N)
    qmax = np.full(N, -np.inf)
    p_top = np.zeros(N)
    for line in lines:
        ok, (p1, q1), (p2, q2) = _on_line(F, *line)
        p1, q1, p2, q2 = (np.broadcast_to(x, (N,)) for x in (p1, q1, p2, q2))
        hit |= ok
        for p, q in ((p1, q1), (p2, q2)):
            better = ok & (p < pmin)
            pmin = np.where(better, p, pmin)
            q_at = np.where(better, q, q_at)
            higher = ok & (q > qmax)
            qmax = np.where(higher, q, qmax)
            p_top = np.where(higher, p, p_top)
    return hit, pmin, q_at, qmax, p_top


def _coefficients(w, d, e, lf, ll, R, c0, kap) -> dict:
    """Per problem, what :func:`first_at` and :func:`highest_at` need (``_on_line``'s F)."""
    return {"c": d[:, 0] * e[:, 0] + d[:, 1] * e[:, 1],
            "wd": w[:, 0] * d[:, 0] + w[:, 1] * d[:, 1],
            "we": w[:, 0] * e[:, 0] + w[:, 1] * e[:, 1],
            "k0": w[:, 0] ** 2 + w[:, 1] ** 2 - (R + _TOL) ** 2,
            "lf": lf, "ll": ll, "c0": c0, "kap": kap}


def first_at(F: dict, q: np.ndarray) -> np.ndarray:
    """Per problem: the least p with (p, q) in ``K`` at the leader place ``q`` (inf: none)."""
    # along q = const: p^2 + 2 (wd - c q) p + (q^2 - 2 we q + k0) <= 0
    bh = F["wd"] - F["c"] * q
    disc = bh * bh - (q * q - 2 * F["we"] * q + F["k0"])
    sq = np.sqrt(np.maximum(disc, 0.0))
    lo = np.maximum(-bh - sq, 0.0)
    hi = np.minimum(-bh + sq, F["lf"])
    # the cap: q <= c0 + kap p
    kap, c0 = F["kap"], F["c0"]
    with np.errstate(divide="ignore", invalid="ignore"):
        need = np.where(kap > 1e-12, (q - c0) / kap, np.where(q <= c0 + _TOL, -np.inf, np.inf))
    lo = np.maximum(lo, need)
    ok = (disc >= 0) & (lo <= hi + 1e-12) & (q >= -_TOL) & (q <= F["ll"] + _TOL)
    return np.where(ok, lo, np.inf)


def highest_at(F: dict, p: np.ndarray) -> np.ndarray:
    """Per problem: the largest q with (p, q) in ``K`` at the follower place ``p`` (-inf:
    none)."""
    # along p = const: q^2 - 2 (c p + we) q + (p^2 + 2 wd p + k0) <= 0
    hb = F["c"] * p + F["we"]
    disc = hb * hb - (p * p + 2 * F["wd"] * p + F["k0"])
    sq = np.sqrt(np.maximum(disc, 0.0))
    hi = np.minimum(np.minimum(hb + sq, F["ll"]), F["c0"] + F["kap"] * p)
    ok = (disc >= 0) & (hi >= np.maximum(hb - sq, 0.0) - 1e-12) & (p >= -_TOL) \
        & (p <= F["lf"] + _TOL)
    return np.where(ok, hi, -np.inf)


_CHUNK = 200_000     # entries computed at once (a bounded working set)


def _rows(job, fa, la, pmin, q_at, qmax, p_top, F, resolution, big):
    """The rows (job, leader_s, bound) of the pairs given (whole jobs, in job order).

    Each pair's entries: (first follower place, last leader place) of its conflicts with the
    leader up to q_at (where the follower's first place, pmin, is least), then with each
    leader sub-range [q_m-1, q_m] above it: there the follower's first place is the set's left
    boundary at q_m-1 (convex, least at q_at, so rising above it). Below q_at each sub-range
    would begin later and end sooner than [.., q_at]: dominated. The levels q_m step by at
    most ``resolution`` in the leader's place and in the follower's first place (a uniform
    grid of each, the follower's mapped to the leader places where the boundary reaches it),
    so a row is never more than that behind the exact bound."""
    n = len(job)
    nq = np.maximum(np.ceil((qmax - q_at) / resolution - 1e-9).astype(int), 1)
    n_p = np.maximum(np.ceil((p_top - pmin) / resolution - 1e-9).astype(int), 1) - 1
    rq = np.repeat(np.arange(n), nq)
    jq = np.arange(nq.sum()) - np.repeat(np.cumsum(nq) - nq, nq) + 1
    lev_q = np.where(jq == nq[rq], qmax[rq], q_at[rq] + jq * ((qmax - q_at) / nq)[rq])
    rp = np.repeat(np.arange(n), n_p)
    jp = np.arange(len(rp)) - np.repeat(np.cumsum(n_p) - n_p, n_p) + 1
    p_lv = pmin[rp] + jp * ((p_top - pmin) / (n_p + 1))[rp]
    lev_p = highest_at({key: v[rp] for key, v in F.items()}, p_lv)
    lev_p = np.clip(np.where(np.isfinite(lev_p), lev_p, q_at[rp]), q_at[rp], qmax[rp])
    pair = np.concatenate([rq, rp])
    lev = np.concatenate([lev_q, lev_p])
    order = np.lexsort((lev, pair))
    pair, lev = pair[order], lev[order]
    start = np.concatenate([[True], pair[1:] != pair[:-1]])
    below = np.where(start, q_at[pair], np.concatenate([[0.0], lev[:-1]]))
    p_s = first_at({key: v[pair] for key, v in F.items()}, below)
    p_s = np.where(np.isfinite(p_s), np.maximum(p_s, pmin[pair]), pmin[pair])
    U = np.concatenate([fa + pmin, fa[pair] + p_s]) - _TOL
    V = np.concatenate([la + q_at, la[pair] + lev])
    J_of = np.concatenate([job, job[pair]])
    # per job: bound(b) = min {U : V >= b}; rows where the prefix maximum of V (by U) rises
    order = np.argsort(U, kind="stable")
    order = order[np.argsort(J_of[order], kind="stable")]
    J_of, U, V = J_of[order], U[order], V[order]
    top = np.maximum.accumulate(V + J_of * big) - J_of * big
    first = np.concatenate([[True], J_of[1:] != J_of[:-1]])
    prev = np.concatenate([[-np.inf], top[:-1]])
    rise = first | (top > prev)
    return J_of[rise], top[rise], np.maximum(U[rise], 0.0)


def _dominated(job: np.ndarray, U: np.ndarray, V_first: np.ndarray, V_last: np.ndarray
               ) -> np.ndarray:
    """Pairs (job, U, ...) whose conflicts, from U on and up to the leader place V_last, an
    entry (U', V_first') of another pair of the job covers: U' <= U and V_first' >= V_last."""
    if len(job) == 0:
        return np.zeros(0, dtype=bool)
    order = np.lexsort((-V_first, U, job))
    jo = job[order]
    big = 2.0 * (float(max(np.abs(V_first).max(), np.abs(V_last).max())) + 2.0)
    top = np.maximum.accumulate(V_first[order] + jo * big) - jo * big
    first = np.concatenate([[True], jo[1:] != jo[:-1]])
    prev = np.concatenate([[-np.inf], top[:-1]])   # the entries before, of other pairs
    out = np.empty(len(job), dtype=bool)
    out[order] = ~first & (prev >= V_last[order])
    return out


def _pieces(jobs: Sequence[tuple], which: int, lo: np.ndarray, hi: np.ndarray,
            extra: tuple[np.ndarray, np.ndarray] | None):
    """The pieces of each job's path ``jobs[k][which]`` on ``[lo[k], hi[k]]``, cut at the path's
    vertices and at ``extra`` = (job, arc length) knots: arrays (job, u_a, u_b, point at u_a,
    unit direction), in job order then along the path."""
    own = [np.arange(len(jobs)), np.arange(len(jobs))]
    xs = [lo, hi]
    groups: dict[int, list[int]] = {}
    for k, j in enumerate(jobs):
        groups.setdefault(id(j[which]), []).append(k)
    for ks in groups.values():
        ks = np.asarray(ks)
        cum = jobs[ks[0]][which].s
        i0 = np.searchsorted(cum, lo[ks], "right")
        i1 = np.searchsorted(cum, hi[ks], "left")
        n = np.maximum(i1 - i0, 0)
        if n.sum():
            rep = np.repeat(np.arange(len(ks)), n)
            idx = i0[rep] + np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
            own.append(ks[rep])
            xs.append(cum[idx])
    if extra is not None and len(extra[0]):
        jo, x = extra
        keep = (x > lo[jo]) & (x < hi[jo])
        own.append(jo[keep])
        xs.append(x[keep])
    own_a, x_a = np.concatenate(own), np.concatenate(xs)
    order = np.lexsort((x_a, own_a))
    own_a, x_a = own_a[order], x_a[order]
    same = own_a[1:] == own_a[:-1]
    keep = same & (x_a[1:] > x_a[:-1] + 1e-9)
    # a job whose interval is a point gets one piece of length 0
    single = np.ones(len(jobs), dtype=bool)
    single[own_a[1:][keep]] = False
    j_of = np.concatenate([own_a[:-1][keep], np.nonzero(single)[0]])
    ua = np.concatenate([x_a[:-1][keep], lo[single]])
    ub = np.concatenate([x_a[1:][keep], hi[single]])
    order = np.lexsort((ua, j_of))
    j_of, ua, ub = j_of[order], ua[order], ub[order]
    A = np.empty((len(ua), 2))
    D = np.empty((len(ua), 2))
    gid = np.empty(len(jobs), dtype=int)
    for g, ks in enumerate(groups.values()):
        gid[ks] = g
    g_of = gid[j_of]
    by_g = np.argsort(g_of, kind="stable")
    cut = np.searchsorted(g_of[by_g], np.arange(len(groups) + 1))
    for g, ks in enumerate(groups.values()):
        path = jobs[ks[0]][which]
        sel = by_g[cut[g]:cut[g + 1]]
        cum, P = path.s, path.points
        seg = np.clip(np.searchsorted(cum, 0.5 * (ua[sel] + ub[sel]), "right") - 1, 0,
                      len(cum) - 2)
        dv = P[seg + 1] - P[seg]
        ln = np.maximum(np.hypot(dv[:, 0], dv[:, 1]), 1e-12)
        D[sel] = dv / ln[:, None]
        A[sel] = P[seg] + D[sel] * (ua[sel] - cum[seg])[:, None]
    return j_of, ua, ub, A, D


def tables(jobs: Sequence[tuple], cap: Callable | None, pad: float, resolution: float
           ) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
    """The step tables of ``jobs`` (``cpad._trails.trail_tables``): exact (module docstring)."""
    J = len(jobs)
    if J == 0:
        return []
    f_lo = np.array([max(0.0, j[1][0] - pad) for j in jobs])
    f_hi = np.array([min(j[0].length, j[1][1] + pad) for j in jobs])
    l_lo = np.array([max(0.0, j[3][0]) for j in jobs])
    l_hi = np.array([min(j[2].length, j[3][1]) for j in jobs])
    R = np.array([float(j[4]) for j in jobs])
    knots = None
    if cap is not None and hasattr(cap, "knots"):
        knots = cap.knots(f_lo, f_hi)
    fj, fa, fb, FA, FD = _pieces(jobs, 0, f_lo, f_hi, knots)
    lj, la, lb, LA, LD = _pieces(jobs, 2, l_lo, l_hi, None)
    # the cap on each follower piece, linear between its knots (else its largest value there:
    # a non-decreasing cap is at most that on the piece, and a larger cap is safe)
    if cap is None:
        c_a = c_b = np.full(len(fa), np.inf)
    else:
        c_b_at = np.asarray(cap(fj, fb), dtype=float)
        if knots is None:
            c_a = c_b = c_b_at
        else:
            c_a = np.asarray(cap(fj, fa), dtype=float)
            tau = np.minimum(1e-6, 0.25 * (fb - fa))
            near = np.asarray(cap(fj, fb - tau), dtype=float)
            long = fb - fa > 4e-9
            with np.errstate(divide="ignore", invalid="ignore"):
                c_b = np.where(long, c_a + (near - c_a) * (fb - fa) / (fb - fa - tau), c_b_at)
            c_b = np.maximum(c_b, c_a)
    # every follower piece with every leader piece of its job
    nf = np.bincount(fj, minlength=J)
    nl = np.bincount(lj, minlength=J)
    f0 = np.concatenate([[0], np.cumsum(nf)[:-1]])
    l0 = np.concatenate([[0], np.cumsum(nl)[:-1]])
    npair = nf * nl
    job = np.repeat(np.arange(J), npair)
    m = np.arange(npair.sum()) - np.repeat(np.cumsum(npair) - npair, npair)
    i = f0[job] + m // nl[job]
    k = l0[job] + m % nl[job]
    # boxes within reach
    fe = FA[i] + FD[i] * (fb[i] - fa[i])[:, None]
    le = LA[k] + LD[k] * (lb[k] - la[k])[:, None]
    gap = np.maximum(np.maximum(np.minimum(FA[i], fe) - np.maximum(LA[k], le),
                                np.minimum(LA[k], le) - np.maximum(FA[i], fe)), 0.0)
    near = np.hypot(gap[:, 0], gap[:, 1]) <= R[job] + 1e-6
    job, i, k = job[near], i[near], k[near]
    lf, ll = fb[i] - fa[i], lb[k] - la[k]
    w = FA[i] - LA[k]
    # the cap in local coordinates: q <= c0 + kap p
    ca, cb = c_a[i], c_b[i]
    fin = np.isfinite(ca) & np.isfinite(cb)
    with np.errstate(divide="ignore", invalid="ignore"):
        kap = np.where(fin & (lf > 1e-12), (cb - ca) / lf, 0.0)
    c0 = np.where(fin, np.where(lf > 1e-12, ca, cb) - la[k], ll + 1.0)
    kap = np.maximum(kap, 0.0)
    args = (w, FD[i], LD[k], lf, ll, R[job], c0, kap)
    hit, pmin, q_at, qmax, p_top = pair_extremes(*args)
    sel = np.nonzero(hit)[0]
    job, i, k = job[sel], i[sel], k[sel]
    args = tuple(a[sel] for a in args)
    pmin, q_at, qmax, p_top = pmin[sel], q_at[sel], qmax[sel], p_top[sel]
    # a pair all of whose conflicts come no sooner and end no later than those of another
    # pair's first entry (below) adds nothing
    keep = ~_dominated(job, fa[i] + pmin, la[k] + q_at, la[k] + qmax)
    job, i, k = job[keep], i[keep], k[keep]
    pmin, q_at, qmax, p_top = pmin[keep], q_at[keep], qmax[keep], p_top[keep]
    args = tuple(a[keep] for a in args)
    F = _coefficients(*args)
    big = 2.0 * (max(max(j[0].length, j[2].length) for j in jobs) + 2.0)
    # chunks of whole jobs (pairs come in job order), a bounded number of entries each
    est = np.cumsum(2 + 2 * (qmax - q_at + p_top - pmin) / resolution)
    starts = np.searchsorted(job, np.arange(J + 1))     # each job's first pair
    out = []
    lo_p = 0
    while lo_p < len(job):
        hi_p = max(int(np.searchsorted(est, est[lo_p] + _CHUNK, "right")), lo_p + 1)
        hi_p = int(starts[job[hi_p - 1] + 1])           # to the end of that job
        sl = slice(lo_p, hi_p)
        out.append(_rows(job[sl], fa[i[sl]], la[k[sl]], pmin[sl], q_at[sl], qmax[sl],
                         p_top[sl], {key: v[sl] for key, v in F.items()}, resolution, big))
        lo_p = hi_p
    if not out:
        return [((), ())] * J
    J_r, V_r, U_r = (np.concatenate(x) for x in zip(*out))
    cut = np.searchsorted(J_r, np.arange(J + 1))
    return [(tuple(V_r[cut[q]:cut[q + 1]].tolist()), tuple(U_r[cut[q]:cut[q + 1]].tolist()))
            for q in range(J)]
