"""The certificate's liveness rule (:mod:`cpad.certificate`, which documents it): the claims'
waits as gates, and their least fixed point from the starts."""

from __future__ import annotations

import bisect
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
    x = fixed_point(L, [gt for gt in gates if gt[0] in L and gt[1] in L])
    for r in k.robots:
        if x[r] < L[r] - TOL:
            k.flag("stuck", (r,), ((x[r], x[r]),), k.where(r, x[r]),
                      f"{r!r} gets no further than s={x[r]:.3f} m of {L[r]:.3f} m whatever "
                      f"the timing: its waits (precedences, trails, starts) form a cycle")


def fixed_point(length: dict, tables: list[tuple]) -> dict:
    """How far each robot gets whatever the timing: the least fixed point of the gate tables
    from every robot at its start. A table ``(robot, other, q, p, strict)`` holds ``robot`` at
    ``p[k]`` while ``other`` has not passed ``q[k]`` (``x[other] > q[k]`` when strict, a trail
    row as the runtime reads it, ``>=`` otherwise, each within 1e-9 m); ``p`` does not
    decrease, so its first row not passed is its limit. The
    constraints are monotone, so the iteration reaches the least fixed point in any order."""
    mine: dict = {r: [] for r in length}
    led: dict = {r: [] for r in length}
    for k, t in enumerate(tables):
        mine[t[0]].append(k)
        led[t[1]].append(k)
    x = {r: 0.0 for r in length}

    def row(t) -> int:  # the first row of table t its other robot has not passed
        _, o, q, _, strict = t
        return bisect.bisect_left(q, x[o] - 1e-9) if strict else bisect.bisect_right(
            q, x[o] + 1e-9)

    lim = []
    for t in tables:
        k = row(t)
        lim.append(t[3][k] if k < len(t[3]) else math.inf)
    todo, queued = list(length), set(length)
    while todo:
        r = todo.pop()
        queued.discard(r)
        new = max(x[r], min([length[r]] + [lim[k] for k in mine[r]]))
        if new > x[r] + 1e-12:
            x[r] = new
            for k in led[r]:
                t = tables[k]
                n = row(t)
                lim[k] = t[3][n] if n < len(t[3]) else math.inf
                if t[0] not in queued:
                    queued.add(t[0])
                    todo.append(t[0])
    return x
