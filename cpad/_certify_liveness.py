"""The certificate's liveness rule (:mod:`cpad.certificate`, which documents it): the claims'
waits as gates, and their least fixed point from the starts."""

from __future__ import annotations

import math

TOL = 1e-6  # [m] as cpad.certificate's


def check_liveness(k) -> None:
    """The ``liveness`` rule (:mod:`cpad.certificate`) on ``k``, that module's kernel (its coordination, lookups and ``flag``)."""
    c, L = k.c, k.length
    gates: list[tuple] = []   # (robot, at most p, until other, has passed q, strictly)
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
            gates.append((h.after, sec.hold_s, h.before, s - 1e-9, False))
    for t in c.trails:
        for q, b in zip(t.leader_s, t.bound):
            gates.append((t.robot, max(b, 0.0), t.leader, q + 1e-9, True))
    for rid, r in c.initial_owner.items():
        g = k.regions.get(rid)
        if g is None or r not in (g.a, g.b) or g.obstacle:
            continue
        o, hi = g.other(r), g.interval(r).hi
        sec = k.sec_of.get((rid, o))
        if sec is not None and rid not in k.trailed and not k.shared(g):
            gates.append((o, sec.hold_s, r, hi if hi < L[r] - TOL else math.inf, False))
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
    x = fixed_point(L, [gt for gt in gates if gt[0] in L and gt[2] in L])
    for r in k.robots:
        if x[r] < L[r] - TOL:
            k.flag("stuck", (r,), ((x[r], x[r]),), k.where(r, x[r]),
                      f"{r!r} gets no further than s={x[r]:.3f} m of {L[r]:.3f} m whatever "
                      f"the timing: its waits (precedences, trails, starts) form a cycle")


def fixed_point(length: dict, gates: list[tuple]) -> dict:
    """How far each robot gets whatever the timing: the least fixed point of the gates from
    every robot at its start (a gate holds ``robot`` at ``p`` until ``other`` is past ``q``:
    ``x[other] > q`` when strict, ``>= q`` otherwise)."""
    mine: dict = {r: [] for r in length}
    led: dict = {r: [] for r in length}
    for k, g in enumerate(gates):
        mine[g[0]].append(k)
        led[g[2]].append(k)
    x = {r: 0.0 for r in length}

    def limit(r) -> float:
        lim = length[r]
        for k in mine[r]:
            _, p, o, q, strict = gates[k]
            passed = x[o] > q if strict else x[o] >= q
            if not passed:
                lim = min(lim, p)
        return max(lim, x[r])

    todo, queued = list(length), set(length)
    while todo:
        r = todo.pop()
        queued.discard(r)
        new = limit(r)
        if new > x[r] + 1e-12:
            x[r] = new
            for k in led[r]:
                w = gates[k][0]
                if w not in queued:
                    queued.add(w)
                    todo.append(w)
    return x

