"""The allocation heuristics over a :class:`~cpad.tasks._costs.CostTable`: the Hungarian
algorithm (one task each, in rounds), greedy nearest-first (the baseline), sequential insertion
with regret (an auction: every robot bids its best insertion, the task whose second-best bid is
worst off goes first) followed by relocate/swap local search.

Routes are lists of task indices per robot index; a robot drives to a task's first errand at
once, waits there until the task's release, then serves it (:func:`~._costs.route_times`).
``objective`` is ``"makespan"`` (the last finish; ties broken by the sum) or ``"sum"`` (the sum
of the tasks' finish times; ties broken by the makespan).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ._costs import CostTable

__all__ = ["hungarian", "greedy", "regret", "improve"]

_EPS = 1e-9


class _Eval:
    """Route timing over plain lists (fast in pure Python)."""

    def __init__(self, ct: CostTable) -> None:
        self.S, self.C, self.W = ct.S.tolist(), ct.C.tolist(), ct.W.tolist()
        self.D, self.rel, self.t0 = ct.D.tolist(), ct.release.tolist(), ct.t0.tolist()
        self.count = 0  # route evaluations made (the local search's budget)

    def tail(self, r: int, t: float, prev: int, seq: Sequence[int]) -> tuple[float, float]:
        """Finish time and sum of finishes of ``seq`` from time ``t`` after task ``prev``."""
        S, C, W, D, rel = self.S[r], self.C, self.W[r], self.D, self.rel
        tot = 0.0
        for j in seq:
            s = t + (S[j] if prev < 0 else C[prev][j]) + W[j]
            if s < rel[j]:
                s = rel[j]
            t = s + D[j]
            tot += t
            prev = j
        return t, tot

    def route(self, r: int, seq: Sequence[int]) -> tuple[float, float]:
        self.count += 1
        return self.tail(r, self.t0[r], -1, seq)


def _key(objective: str, fins: Sequence[float], tots: Sequence[float]) -> tuple[float, float]:
    mk, sm = max(fins, default=0.0), sum(tots)
    return (mk, sm) if objective == "makespan" else (sm, mk)


def _better(a: tuple[float, float], b: tuple[float, float]) -> bool:
    tol = _EPS * max(1.0, abs(b[0]))
    return a[0] < b[0] - tol or (a[0] <= b[0] + tol and a[1] < b[1] - _EPS * max(1.0, abs(b[1])))


def _assign(M: np.ndarray, objective: str) -> list[tuple[int, int]]:
    """Pairs (row, col) of a most-cardinality assignment over finite entries of ``M``, minimising
    the sum, or (makespan) the largest entry then the sum (bottleneck by bisection)."""
    from scipy.optimize import linear_sum_assignment

    fin = np.isfinite(M)
    if not fin.any():
        return []
    big = float(np.abs(M[fin]).sum() + 1.0) * (M.shape[0] + M.shape[1] + 1)

    def solve(mask: np.ndarray) -> list[tuple[int, int]]:
        A = np.where(mask, np.where(fin, M, 0.0), big)
        r, c = linear_sum_assignment(A)
        return [(i, j) for i, j in zip(r.tolist(), c.tolist()) if mask[i, j]]

    pairs = solve(fin)
    if objective == "makespan" and pairs:
        k = len(pairs)
        vals = np.unique(M[fin])
        lo, hi = 0, len(vals) - 1  # smallest threshold that still matches k pairs
        while lo < hi:
            mid = (lo + hi) // 2
            if len(solve(fin & (M <= vals[mid]))) == k:
                hi = mid
            else:
                lo = mid + 1
        pairs = solve(fin & (M <= vals[lo]))
    return pairs


def hungarian(ct: CostTable, pool: Sequence[int], objective: str) -> list[list[int]]:
    """One task per robot by the Hungarian algorithm (``linear_sum_assignment``); with more
    tasks than robots, further rounds from where each robot finishes."""
    ev = _Eval(ct)
    m = len(ct.t0)
    routes: list[list[int]] = [[] for _ in range(m)]
    state = [(ev.t0[r], -1) for r in range(m)]
    left = list(pool)
    while left:
        M = np.empty((m, len(left)))
        for r in range(m):
            t, prev = state[r]
            for c, j in enumerate(left):
                M[r, c] = ev.tail(r, t, prev, [j])[0]
        pairs = _assign(M, objective)
        if not pairs:
            break
        for r, c in pairs:
            routes[r].append(left[c])
            state[r] = (M[r, c], left[c])
        taken = {c for _, c in pairs}
        left = [j for c, j in enumerate(left) if c not in taken]
    return routes


def greedy(ct: CostTable, pool: Sequence[int], objective: str) -> list[list[int]]:
    """The baseline: the robot that is free first takes the nearest task (least travel time
    from where it is), until none is left."""
    ev = _Eval(ct)
    m = len(ct.t0)
    routes: list[list[int]] = [[] for _ in range(m)]
    t = list(ev.t0)
    prev = [-1] * m
    left = list(pool)
    active = set(range(m))
    while left and active:
        r = min(active, key=lambda q: (t[q], q))
        row = ev.S[r] if prev[r] < 0 else ev.C[prev[r]]
        j = min(left, key=lambda k: (row[k], k))
        if not math.isfinite(row[j]):
            active.discard(r)
            continue
        t[r] = ev.tail(r, t[r], prev[r], [j])[0]
        prev[r] = j
        routes[r].append(j)
        left.remove(j)
    return routes


def _best_insertion(ev: _Eval, r: int, seq: list[int], j: int, objective: str,
                    tot_r: float) -> tuple[float, int]:
    """Robot r's bid for task j: (cost, position) of its best insertion. The cost is the
    route's new finish (makespan) or the growth of its sum of finishes (sum)."""
    best, where = math.inf, -1
    t, prev, acc = ev.t0[r], -1, 0.0
    for p in range(len(seq) + 1):
        f, tt = ev.tail(r, t, prev, [j] + seq[p:])
        cost = f if objective == "makespan" else acc + tt - tot_r
        if cost < best - _EPS:
            best, where = cost, p
        if p < len(seq):
            t, _ = ev.tail(r, t, prev, [seq[p]])
            prev = seq[p]
            acc += t
    return best, where


def regret(ct: CostTable, pool: Sequence[int], objective: str) -> list[list[int]]:
    """Sequential insertion with regret-2: each round every robot bids for every open task;
    the task with the largest gap between its best and second-best bid is inserted where its
    best bid said. Then :func:`improve`, from these routes and from :func:`hungarian`'s; the
    better is kept."""
    ev = _Eval(ct)
    m = len(ct.t0)
    routes: list[list[int]] = [[] for _ in range(m)]
    tots = [0.0] * m
    open_ = list(pool)
    N = len(open_)
    cost = np.full((N, m), math.inf)  # cost[k, r]: robot r's bid for task open_[k]
    where = np.zeros((N, m), dtype=np.int64)
    for k, j in enumerate(open_):
        for r in range(m):
            cost[k, r], where[k, r] = _best_insertion(ev, r, routes[r], j, objective, 0.0)
    alive = np.ones(N, dtype=bool)
    for _ in range(N):
        c = np.where(alive[:, None], cost, math.inf)
        if m > 1:
            two = np.partition(c, 1, axis=1)[:, :2]
        else:
            two = np.column_stack([c[:, 0], np.full(N, math.inf)])
        b1, b2 = two[:, 0], two[:, 1]
        ok = alive & np.isfinite(b1)
        if not ok.any():
            break  # nobody can do what is left (the caller reports it)
        # largest regret first (a task only one robot can do: infinite regret), then the
        # cheapest best bid, then the task's order
        with np.errstate(invalid="ignore"):
            reg = np.where(np.isfinite(b2), b2 - b1, math.inf)
        cand = np.flatnonzero(ok)
        order = np.lexsort((cand, b1[cand], -reg[cand]))
        k = int(cand[order[0]])
        r = int(np.argmin(cost[k]))
        j = open_[k]
        alive[k] = False
        routes[r].insert(int(where[k, r]), j)
        tots[r] = ev.route(r, routes[r])[1]
        for q in np.flatnonzero(alive).tolist():
            cost[q, r], where[q, r] = _best_insertion(ev, r, routes[r], open_[q], objective,
                                                      tots[r])
    best = improve(ct, routes, objective)
    # the local search also starts from the Hungarian rounds' routes (cheap; keeps the better)
    other = improve(ct, hungarian(ct, pool, objective), objective)
    keys = [_key(objective, *zip(*[ev.route(r, s) for r, s in enumerate(x)]))
            for x in (best, other)]
    return other if _better(keys[1], keys[0]) else best


def improve(ct: CostTable, routes: list[list[int]], objective: str, *,
            max_moves: int = 2000, max_evaluations: int = 300_000) -> list[list[int]]:
    """Local search: relocate one task to any position of any route, or swap two tasks of
    different routes, whenever the objective (then its tie-break) improves; first improvement,
    until none is left, ``max_moves`` moves are made or ``max_evaluations`` route evaluations
    are spent (a deterministic budget: large fleets stop early rather than late)."""
    ev = _Eval(ct)
    m = len(routes)
    routes = [list(s) for s in routes]
    fin, tot = [0.0] * m, [0.0] * m
    for r in range(m):
        fin[r], tot[r] = ev.route(r, routes[r])
    for _ in range(max_moves):
        if ev.count > max_evaluations or not _one_move(ev, routes, fin, tot, objective):
            break
    return routes


def _one_move(ev: _Eval, routes: list[list[int]], fin: list[float], tot: list[float],
              objective: str) -> bool:
    """Make the first improving relocate (else swap) move, in place; False when none is."""
    m = len(routes)
    total = sum(tot)
    cur = _key(objective, fin, tot)
    top = sorted(range(m), key=lambda q: -fin[q])[:3]

    def key(a: int, fa: float, ta: float, b: int, fb: float, tb: float) -> tuple[float, float]:
        others = next((fin[q] for q in top if q != a and q != b), 0.0)
        if b == a:
            mk, sm = max(others, fa), total - tot[a] + ta
        else:
            mk, sm = max(others, fa, fb), total - tot[a] - tot[b] + ta + tb
        return (mk, sm) if objective == "makespan" else (sm, mk)

    def commit(a: int, na: list[int], b: int, nb: list[int]) -> bool:
        routes[a], routes[b] = na, nb
        for q in {a, b}:
            fin[q], tot[q] = ev.route(q, routes[q])
        return True

    for a in range(m):
        for p in range(len(routes[a])):
            j = routes[a][p]
            rest = routes[a][:p] + routes[a][p + 1:]
            fa, ta = ev.route(a, rest)
            for b in range(m):
                base = rest if b == a else routes[b]
                for q in range(len(base) + 1):
                    if b == a and q == p:
                        continue
                    nb = base[:q] + [j] + base[q:]
                    fb, tb = ev.route(b, nb)
                    if b == a:
                        if _better(key(a, fb, tb, a, fb, tb), cur):
                            return commit(a, nb, a, nb)
                    elif _better(key(a, fa, ta, b, fb, tb), cur):
                        return commit(a, rest, b, nb)
    for a in range(m):
        for p, j in enumerate(routes[a]):
            for b in range(a + 1, m):
                for q, k in enumerate(routes[b]):
                    na = routes[a][:p] + [k] + routes[a][p + 1:]
                    nb = routes[b][:q] + [j] + routes[b][q + 1:]
                    fa, ta = ev.route(a, na)
                    fb, tb = ev.route(b, nb)
                    if _better(key(a, fa, ta, b, fb, tb), cur):
                        return commit(a, na, b, nb)
    return False
