"""The exact allocation, a mixed-integer program solved by HiGHS (``scipy.optimize.milp``):
the yardstick for the heuristics on small instances.

Variables: ``x[r, j]`` robot r does task j first; ``y[i, j]`` task j follows task i on the same
robot; ``T[j]`` when task j starts [s] (at its first errand, not before its release); ``u[j]``
an order (Miller-Tucker-Zemlin, so zero-length cycles cannot close); ``z`` the makespan. Each
task has one predecessor (a robot or a task), each robot and task at most one successor, and

    T[j] >= t0[r] + S[r, j] + W[r, j]     if x[r, j]
    T[j] >= T[i] + D[i] + C[i, j]         if y[i, j]

each written with its own tight big-M. The objective is ``z >= T[j] + D[j]`` minimised
(makespan) or the sum of ``T[j] + D[j]`` (sum of completion times).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ._costs import CostTable

__all__ = ["milp"]


def milp(ct: CostTable, pool: Sequence[int], objective: str, *, time_limit: float = 60.0,
         upper: float | None = None) -> tuple[list[list[int]], bool]:
    """Routes minimising ``objective`` exactly, and whether HiGHS proved them optimal (False:
    the time limit stopped it with the best routes found). ``upper``: the objective of known
    routes (a heuristic's), which bounds every start time and so tightens the big-Ms."""
    from scipy.optimize import Bounds, LinearConstraint, milp as highs
    from scipy.sparse import coo_matrix

    m, P = len(ct.t0), list(pool)
    n = len(P)
    if n == 0:
        return [[] for _ in range(m)], True
    S = ct.S[:, P] + ct.W[:, P]
    C = ct.C[np.ix_(P, P)]
    D, rel, t0 = ct.D[P], ct.release[P], ct.t0
    fin_in = np.concatenate([np.where(np.isfinite(S), S, -math.inf), np.where(np.isfinite(C), C,
                                                                           -math.inf)]).max(0)
    H = np.full(n, float(t0.max() + rel.max() + D.sum() + np.maximum(fin_in, 0).sum() + 1.0))
    if upper is not None and math.isfinite(upper):
        # the latest any task may start in a solution no worse than ``upper``
        slack = 1e-6 * max(1.0, abs(upper))
        if objective == "makespan":
            H = np.minimum(H, upper + slack - D)
        else:
            lb = np.maximum(rel, np.min(t0[:, None] + S, axis=0)) + D  # earliest finishes
            H = np.minimum(H, upper + slack - (lb.sum() - lb) - D)
        H = np.maximum(H, rel)
    nx, ny = m * n, n * n
    iT, iu, iz = nx + ny, nx + ny + n, nx + ny + 2 * n
    nv = iz + (1 if objective == "makespan" else 0)
    X = lambda r, j: r * n + j  # noqa: E731
    Y = lambda i, j: nx + i * n + j  # noqa: E731
    lo, hi = np.zeros(nv), np.ones(nv)
    for r in range(m):
        for j in range(n):
            if not math.isfinite(S[r, j]):
                hi[X(r, j)] = 0
    for i in range(n):
        for j in range(n):
            if i == j or not math.isfinite(C[i, j]):
                hi[Y(i, j)] = 0
    lo[iT:iT + n], hi[iT:iT + n] = rel, H
    lo[iu:iu + n], hi[iu:iu + n] = 1, n
    if objective == "makespan":
        lo[iz], hi[iz] = 0, float((H + D).max())
    rows, cols, vals, lb, ub = [], [], [], [], []

    def row(entries, low, high):
        k = len(lb)
        for c, v in entries:
            rows.append(k)
            cols.append(c)
            vals.append(v)
        lb.append(low)
        ub.append(high)

    for j in range(n):  # one predecessor
        row([(X(r, j), 1) for r in range(m)] + [(Y(i, j), 1) for i in range(n) if i != j], 1, 1)
    for r in range(m):  # a robot starts at most one chain
        row([(X(r, j), 1) for j in range(n)], 0, 1)
    for i in range(n):  # at most one successor
        row([(Y(i, j), 1) for j in range(n) if j != i], 0, 1)
    for r in range(m):
        for j in range(n):
            if math.isfinite(S[r, j]):
                M = t0[r] + S[r, j] - rel[j]
                if M > 0:
                    row([(iT + j, 1), (X(r, j), -M)], t0[r] + S[r, j] - M, math.inf)
    for i in range(n):
        for j in range(n):
            if i != j and math.isfinite(C[i, j]):
                M = H[i] + D[i] + C[i, j] - rel[j]
                row([(iT + j, 1), (iT + i, -1), (Y(i, j), -M)], D[i] + C[i, j] - M, math.inf)
                row([(iu + j, 1), (iu + i, -1), (Y(i, j), -n)], 1 - n, math.inf)
    if objective == "makespan":
        for j in range(n):
            row([(iz, 1), (iT + j, -1)], D[j], math.inf)
    A = coo_matrix((vals, (rows, cols)), shape=(len(lb), nv)).tocsr()
    c = np.zeros(nv)
    if objective == "makespan":
        c[iz] = 1.0
    else:
        c[iT:iT + n] = 1.0
    integrality = np.zeros(nv)
    integrality[:nx + ny] = 1
    res = highs(c, constraints=LinearConstraint(A, lb, ub), integrality=integrality,
                bounds=Bounds(lo, hi), options={"time_limit": float(time_limit)})
    if res.x is None:
        return [[] for _ in range(m)], False
    v = np.round(res.x[:nx + ny]).astype(int)
    succ = {i: j for i in range(n) for j in range(n) if i != j and v[Y(i, j)]}
    routes: list[list[int]] = []
    for r in range(m):
        first = [j for j in range(n) if v[X(r, j)]]
        seq = []
        j = first[0] if first else None
        while j is not None and len(seq) <= n:
            seq.append(P[j])
            j = succ.get(j)
        routes.append(seq)
    return routes, bool(res.status == 0)
