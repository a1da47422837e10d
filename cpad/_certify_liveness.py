"""The certificate's liveness rule (:mod:`cpad.certificate`, which documents it): the claims'
waits as gates, and their least fixed point from the starts."""

from __future__ import annotations

import bisect
import heapq
import math

TOL = 1e-6  # [m] as cpad.certificate's


def check_liveness(k) -> None:
    """The ``liveness`` rule (:mod:`cpad.certificate`) on ``k``, that module's kernel (its coordination, lookups and ``flag``)."""
    c, L = k.c, k.length
    # gates as tables (robot, other, [q...], [p...], strict): robot at most p[k] while other
    # has not passed q[k] (q increasing, p non-decreasing); one row for a precedence or a start
    gates: list[tuple] = []
    ordered: dict[int, set] = {}   # region -> (first, second) pairs, first has left
    any_order: set = set()          # regions some precedence orders
    for h in k.precs:
        g = k.regions.get(h.region)
        sec = k.sec_of.get((h.region, h.after))
        if g is None or sec is None or h.before not in c.paths:
            k.flag("claim", (h.before, h.after), (), None,
                      f"hard precedence {h.before!r} before {h.after!r} names region "
                      f"{h.region!r}, not a region of both in a section of {h.after!r}")
            continue
        if all(rid in k.trailed for rid in sec.regions):
            continue  # the arbiter grants no trailed section: its precedences wait for none
        any_order.add(h.region)
        s = h.s if h.s is not None else g.interval(h.before).hi
        if s >= g.interval(h.before).hi - TOL:  # the other has left when it opens
            ordered.setdefault(h.region, set()).add((h.before, h.after))
        if c.initial_owner.get(h.region) != h.after:
            gates.append((h.after, h.before, (s,), (sec.hold_s,), False))
    for t in c.trails:
        gates.append((t.robot, t.leader, t.leader_s, t.bound, True))
    for rid, r in c.initial_owner.items():
        g = k.regions.get(rid)
        if g is None or r not in (g.a, g.b) or g.obstacle:
            continue
        o, hi = g.other(r), g.interval(r).hi
        sec = k.sec_of.get((rid, o))
        if sec is not None and rid not in k.trailed and not k.shared(g):
            gates.append((o, r, (hi if hi < L[r] - TOL else math.inf,), (sec.hold_s,), False))
    for g in c.regions:   # goals parked in exclusive regions: the other goes first there
        if g.obstacle or g.id in k.trailed or k.shared(g):
            continue
        for r in (g.a, g.b):
            o = g.other(r)
            if g.interval(r).hi >= L[r] - TOL and (o, r) not in ordered.get(g.id, set()):
                k.flag("goal", (r, o), (g.interval(r),), k.where(r, L[r]),
                      f"{r!r} parks at its goal inside region {g.id} and nothing "
                      f"orders {o!r} through it first: {o!r} may wait for ever")
    for r, secs in k.sections.items():   # a step waits owning regions: all ordered
        for n, sec in enumerate(secs):
            if not sec.step:
                continue
            owned = [rid for x in secs[:n] if x.span.hi > sec.hold_s + TOL
                     for rid in x.regions]
            for rid in (*sec.regions, *owned):
                if rid in k.regions and rid not in any_order and rid not in k.trailed:
                    k.flag("step", (r,), (), k.where(r, sec.hold_s),
                          f"{r!r} waits at s={sec.hold_s:.3f} m (plan-ordered step "
                          f"{sec.id}) owning region {rid}, which no precedence orders")
    waits_while_owning(k, ordered)
    x = fixed_point(L, [gt for gt in gates if gt[0] in L and gt[1] in L])
    for r in k.robots:
        if x[r] < L[r] - TOL:
            k.flag("stuck", (r,), ((x[r], x[r]),), k.where(r, x[r]),
                      f"{r!r} gets no further than s={x[r]:.3f} m of {L[r]:.3f} m whatever "
                      f"the timing: its waits (precedences, trails, starts) form a cycle")


def waits_while_owning(k, ordered: dict) -> None:
    """A trail that holds its robot A inside a section A owns: A, stopped by a row's bound
    past the hold point and inside the span of an exclusive section S, owns S's regions while
    it waits for its leader B. When B, to pass that row, must first get a region of S at its
    own hold point (the row it waits in there), and no precedence sends B through it first,
    neither moves: a cycle (``"stuck"``, naming both)."""
    if not k.c.trails:
        return
    mine: dict = {}   # (robot, other) -> (section, region) for the exclusive regions of both
    for a, secs in k.sections.items():
        for sec in secs:
            for rid in sec.regions:
                g = k.regions.get(rid)
                if (g is None or g.obstacle or rid in k.trailed or k.shared(g)
                        or a not in (g.a, g.b)):
                    continue
                mine.setdefault((a, g.other(a)), []).append((sec, g))
    for t in k.c.trails:
        a, b = t.robot, t.leader
        for sec, g in mine.get((a, b), ()):
            theirs = k.sec_of.get((g.id, b))
            if theirs is None or (b, a) in ordered.get(g.id, ()):
                continue   # no section of b (the sections rule names it), or b goes first
            n = bisect.bisect_left(t.leader_s, theirs.hold_s - 1e-9)   # b waits in row n
            if n < len(t.bound) and sec.hold_s + TOL < t.bound[n] < sec.span.hi - TOL:
                s = t.bound[n]
                k.flag("stuck", (a, b), ((s, s), (theirs.hold_s, theirs.hold_s)), k.where(a, s),
                       f"{a!r} may wait at s={s:.3f} m inside its section {sec.id}, owning "
                       f"region {g.id}, for {b!r} to pass s={t.leader_s[n]:.3f} m (trail of "
                       f"region {t.region}), which {b!r} cannot before it gets region {g.id} "
                       f"at its hold point s={theirs.hold_s:.3f} m: neither moves")


def fixed_point(length: dict, tables: list[tuple]) -> dict:
    """How far each robot gets whatever the timing: the least fixed point of the gate tables
    from every robot at its start. A table ``(robot, other, q, p, strict)`` holds ``robot`` at
    ``p[k]`` while ``other`` has not passed ``q[k]`` (``x[other] > q[k]`` when strict, a trail
    row as the runtime reads it, ``>=`` otherwise, each within 1e-9 m); ``p`` does not
    decrease, so its first row not passed is its limit. The constraints are monotone, so the
    iteration reaches the least fixed point in any order. Each robot's tables wait in a heap
    keyed by the next row's ``q``, so a move looks only at the rows it passes, and a robot is
    looked at again only when a table that held it (its limit was the robot's place) lets it
    further."""
    mine: dict = {r: [] for r in length}
    x = {r: 0.0 for r in length}

    def row(t, n: int = 0) -> int:  # the first row of table t not passed (from row n)
        v = x[t[1]]
        return (bisect.bisect_left(t[2], v - 1e-9, n) if t[4] else
                bisect.bisect_right(t[2], v + 1e-9, n))

    at = [row(t) for t in tables]
    lim = [t[3][n] if n < len(t[3]) else math.inf for t, n in zip(tables, at)]
    # other -> two heaps of (next q, table): the strict tables and the others
    waiting: dict = {r: ([], []) for r in length}
    for k, t in enumerate(tables):
        mine[t[0]].append(k)
        if at[k] < len(t[2]):
            waiting[t[1]][0 if t[4] else 1].append((t[2][at[k]], k))
    for hs in waiting.values():
        for h in hs:
            heapq.heapify(h)
    todo, queued = list(length), set(length)
    while todo:
        r = todo.pop()
        queued.discard(r)
        new = min([length[r]] + [lim[k] for k in mine[r]])
        if new <= x[r] + 1e-12:
            continue
        x[r] = new
        strict, loose = waiting[r]
        for h, reach in ((strict, new - 1e-9), (loose, new + 1e-9)):
            while h and (h[0][0] < reach if h is strict else h[0][0] <= reach):
                k = heapq.heappop(h)[1]   # r has passed its next row
                t = tables[k]
                at[k] = n = row(t, at[k])
                old, lim[k] = lim[k], t[3][n] if n < len(t[3]) else math.inf
                if n < len(t[2]):
                    heapq.heappush(h, (t[2][n], k))
                f = t[0]
                if old <= x[f] + 1e-12 and f not in queued:   # it held f: f may go on
                    queued.add(f)
                    todo.append(f)
    return x
