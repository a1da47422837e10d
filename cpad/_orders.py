"""Orders between robots that the builder checks: convoys and hard precedences.

A convoy or a precedence no execution can keep is a build error (:class:`ConvoyError`,
:class:`PrecedenceError`, :class:`HardCycleError`): a robot following or preceding itself, a
pair given twice or both ways, leaders in a cycle, a convoy with no same-direction region to
share, a precedence between robots that share no region or that makes a follower pass before its
leader, and precedences in a cycle with path order. A precedence that the paths' starts and goals
contradict is a blocking problem instead (:func:`started_against`; goals parked in regions force
orders that close cycles with it).
"""

from __future__ import annotations

import math
import weakref
from typing import Any, Mapping

from .coordination import ConvoyError, Coordination, PrecedenceError
from .types import ConflictRegion, Convoy, CriticalSection, HardPrecedence, RegionKind, RobotId

__all__ = ["check_convoy_names", "check_convoy_regions", "resolve_hard", "precedence_cycle",
           "lined_up", "split_plan_ordered", "merge_step", "merge_run", "settle_plan_order",
           "event_cycle", "event_graph", "graph_cycles", "redirect_holds", "started_against"]

_EPS = 1e-9
_STEP_TOL = 1e-6  # [m] a step's hold point may lie this far before the step before it (rounding)


def check_convoy_names(convoys: list, robots: Mapping[RobotId, Any]) -> None:
    """Refuse convoys that no execution can keep: unknown or repeated robots, a pair given
    twice (in either direction) and cycles of leaders (each would wait behind the next)."""
    if not convoys:
        return
    import networkx as nx

    by_pair: dict[frozenset, Convoy] = {}
    g = nx.DiGraph()
    for c in convoys:
        if not isinstance(c, Convoy):
            raise ConvoyError(f"convoys: expected Convoy, got {c!r}")
        for who in (c.leader, c.follower):
            if who not in robots:
                raise ConvoyError(f"convoy leader={c.leader!r} follower={c.follower!r}: "
                                  f"unknown robot {who!r}")
        if c.leader == c.follower:
            raise ConvoyError(f"convoy leader={c.leader!r} follower={c.follower!r}: a robot "
                              "cannot follow itself")
        prev = by_pair.get(frozenset((c.leader, c.follower)))
        if prev is not None and prev.leader == c.leader:
            raise ConvoyError(f"convoy leader={c.leader!r} follower={c.follower!r} is given twice")
        if prev is not None:
            raise ConvoyError(f"convoys leader={prev.leader!r} follower={prev.follower!r} and "
                              f"leader={c.leader!r} follower={c.follower!r} contradict: each "
                              "would wait behind the other (a deadlock)")
        by_pair[frozenset((c.leader, c.follower))] = c
        g.add_edge(c.leader, c.follower)
    try:
        cyc = nx.find_cycle(g)
    except nx.NetworkXNoCycle:
        return
    raise ConvoyError("convoys form a cycle, each robot would wait behind the next (a "
                      "deadlock): " + ", ".join(f"{a!r} leads {b!r}" for a, b in cyc))


def check_convoy_regions(coord: Coordination) -> None:
    """A convoy needs a same-direction region between its robots: it means nothing else."""
    for c in coord.convoys:
        if not any(r.kind is RegionKind.SAME_DIRECTION and {r.a, r.b} == {c.leader, c.follower}
                   for r in coord.regions):
            raise ConvoyError(f"convoy leader={c.leader!r} follower={c.follower!r}: their paths "
                              "never run together in the same direction (no same-direction "
                              "region to share)")


def resolve_hard(coord: Coordination, strict: bool = False) -> list[HardPrecedence]:
    """The user's hard precedences, one per region they apply to, with ``s`` set. ``strict``
    (at build): a precedence between robots that share no region is an error too (after a
    replan it may simply no longer apply)."""
    out = []
    for h in coord.given_hard:
        if not isinstance(h, HardPrecedence):
            raise PrecedenceError(f"hard: expected HardPrecedence, got {h!r}")
        what = f"hard precedence {h.before!r} before {h.after!r}"
        for who in (h.before, h.after):
            if who not in coord.paths:
                raise PrecedenceError(f"{what}: unknown robot {who!r}")
        if h.before == h.after:
            raise PrecedenceError(f"{what}: a robot cannot go before itself")
        if h.s is not None and (isinstance(h.s, bool) or not isinstance(h.s, (int, float))
                                or not math.isfinite(h.s)):
            raise PrecedenceError(f"{what}: s must be a finite number [m], got {h.s!r}")
        shared = [r for r in coord.regions if {r.a, r.b} == {h.before, h.after}]
        if h.region is not None:
            shared = [r for r in shared if r.id == h.region]
            if not shared:
                raise PrecedenceError(f"{what}: region {h.region!r} is not shared by them")
        if strict and not shared:
            raise PrecedenceError(f"{what}: their paths share no region, so it orders nothing")
        cv = coord.convoy(h.before, h.after)
        for reg in shared:
            iv = reg.interval(h.before)
            s = iv.hi if h.s is None else float(h.s)
            if not (0.0 <= s <= coord.paths[h.before].length):
                raise PrecedenceError(f"{what}: s={s} is not on {h.before!r}'s path (length "
                                      f"{coord.paths[h.before].length:.3f})")
            if cv is not None and cv.follower == h.before and reg.kind is RegionKind.SAME_DIRECTION:
                raise ConvoyError(f"{what} in region {reg.id} contradicts convoy "
                                  f"leader={cv.leader!r} follower={cv.follower!r}: the follower "
                                  "would have to pass the region before its leader enters it")
            if s < iv.hi - _EPS:
                if cv is None or cv.leader != h.before or reg.kind is not RegionKind.SAME_DIRECTION:
                    raise PrecedenceError(
                        f"hard precedence {h.before!r} before {h.after!r} at s={s} lets "
                        f"{h.after!r} enter region {reg.id} while {h.before!r} is still inside it "
                        f"(its interval ends at {iv.hi:.3f}); declare Convoy(leader={h.before!r}, "
                        f"follower={h.after!r}) or leave s unset")
            out.append(HardPrecedence(h.before, h.after, reg.id, s))
    return out


def started_against(coord: Coordination, precs: list[HardPrecedence], initial: Mapping[int, RobotId]
                    ) -> list[tuple[HardPrecedence, str]]:
    """The precedences no execution can keep because ``after`` starts inside their region, with
    why: it owns the region from the start (``initial``), or shares it from the start as a
    convoy's follower lined up behind its leader (``coord.initial_convoy``) while the precedence
    lets it enter only once ``before`` has left (``s`` at the end of ``before``'s interval).
    Each (before, after, region) once."""
    out: dict[tuple, tuple[HardPrecedence, str]] = {}
    for h in precs:
        b, a = h.before, h.after
        if initial.get(h.region) == a:
            why = (f"{a!r} starts inside the region (holds it from the start), so it is there "
                   f"before {b!r} can pass")
        elif (coord.initial_convoy.get(h.region) == a
              and h.s >= coord.region(h.region).interval(b).hi - _EPS):
            why = (f"{a!r} starts inside it behind its convoy leader {b!r}, but the precedence "
                   f"lets {a!r} enter only once {b!r} has left (an s inside the region orders "
                   "the entries only)")
        else:
            continue
        out.setdefault((b, a, h.region), (h, why))
    return list(out.values())


def _section_of_region(coord: Coordination, robot: RobotId, rid: int) -> CriticalSection:
    for s in coord.sections[robot]:
        if rid in s.regions:
            return s
    raise KeyError(rid)


def precedence_cycle(coord: Coordination, precs: list[HardPrecedence]):
    """A cycle of precedences with path order, as the precedences on it, or None."""
    cyc = event_cycle(coord, precs)
    return None if cyc is None else [h for _, _, h in cyc if h is not None]


def event_cycle(coord: Coordination, precs: list[HardPrecedence], every: bool = False):
    """A cycle in the event graph (:func:`event_graph`), as its edges ``(u, v, precedence or
    None)``, or None; ``every``: a list of edge-disjoint cycles instead, covering every
    strongly connected component (:func:`graph_cycles`). The graph is first checked for a
    topological order without networkx (:func:`_acyclic`); only a graph with a cycle is
    built to name it."""
    if not precs:
        return None
    events, edges = _event_edges(coord, precs)
    if _acyclic(events, edges):
        return None
    return graph_cycles(_graph(events, edges), every)


def event_graph(coord: Coordination, precs: list[HardPrecedence]):
    """The event graph: nodes are events ``(robot, s)``, a robot passing ``s`` [m]; edges are
    path order (each robot's events by ``s``) and each precedence from ``(before, s)`` to
    ``(after, hold point of the section that holds the region)`` (edge attribute ``precs``,
    the precedences on it). With plan-ordered sections (:attr:`Coordination.plan_order`) a
    follower sharing a region behind its leader waits for the leader's progress too: an edge
    from where the leader must be to each event of the follower while it follows
    (:func:`_follow_edges`)."""
    return _graph(*_event_edges(coord, precs))


def _event_edges(coord: Coordination, precs: list[HardPrecedence]) -> tuple[dict, list]:
    """The event graph's events (robot -> set of s) and its edges other than path order,
    ``(u, v, precedence or None)``."""
    events: dict[RobotId, set] = {r: set() for r in coord.paths}
    edges = []
    for h in precs:
        sec = _section_of_region(coord, h.after, h.region)
        a = (h.before, float(h.s))
        b = (h.after, sec.hold_s)
        events[h.before].add(a[1])
        events[h.after].add(b[1])
        edges.append((a, b, h))
    if coord.plan_order:
        edges += _follow_edges(coord, precs, events)
    return events, edges


def _graph(events: dict, edges: list):
    """The networkx graph of :func:`_event_edges`' events (chained in path order) and edges."""
    import networkx as nx

    g = nx.DiGraph()
    for r, ss in events.items():
        ss = sorted(ss)
        for x, y in zip(ss, ss[1:]):
            g.add_edge((r, x), (r, y), precs=[])
    for a, b, h in edges:
        if a == b:
            continue
        if g.has_edge(a, b):
            if h is not None:
                g.edges[a, b]["precs"].append(h)
        else:
            g.add_edge(a, b, precs=[] if h is None else [h])
    return g


def _acyclic(events: dict, edges: list) -> bool:
    """Whether the graph of :func:`_graph` has no cycle (Kahn's topological sort on integer
    nodes: linear time, no graph objects)."""
    ids: dict = {}
    succ: list[list[int]] = []

    def node(v) -> int:
        k = ids.get(v)
        if k is None:
            k = ids[v] = len(succ)
            succ.append([])
        return k

    for r, ss in events.items():
        prev = -1
        for s in sorted(ss):
            k = node((r, s))
            if prev >= 0:
                succ[prev].append(k)
            prev = k
    for a, b, _ in edges:
        if a != b:
            succ[node(a)].append(node(b))
    indeg = [0] * len(succ)
    for out in succ:
        for k in out:
            indeg[k] += 1
    ready = [k for k, d in enumerate(indeg) if d == 0]
    done = 0
    while ready:
        k = ready.pop()
        done += 1
        for m in succ[k]:
            indeg[m] -= 1
            if indeg[m] == 0:
                ready.append(m)
    return done == len(succ)


def graph_cycles(g, every: bool = False):
    """One cycle of ``g`` as edges ``(u, v, first precedence on it or None)``, or None;
    ``every``: edge-disjoint cycles of each strongly connected component (each needs a fix of
    its own), or None."""
    import networkx as nx

    def edges(cyc):
        return [(u, v, (g.edges[u, v]["precs"] or [None])[0]) for u, v in cyc]

    if not every:
        try:
            return edges(nx.find_cycle(g))
        except nx.NetworkXNoCycle:
            return None
    out = []
    for comp in nx.strongly_connected_components(g):
        if len(comp) < 2:
            continue
        h = g.subgraph(comp).copy()
        while True:
            try:
                cyc = nx.find_cycle(h)
            except nx.NetworkXNoCycle:
                break
            out.append(edges(cyc))
            h.remove_edges_from(cyc)
    return out or None


def redirect_holds(g, coord: Coordination, robot: RobotId, before: list) -> None:
    """After ``robot``'s sections changed from ``before`` (merged steps), move the edges into
    each old step's hold point to the hold point of the section that now holds its regions."""
    now = {rid: s.hold_s for s in coord.sections[robot] for rid in s.regions}
    for s in before:
        new = now[s.regions[0]]
        old, tgt = (robot, s.hold_s), (robot, new)
        if new == s.hold_s or old not in g:
            continue
        for u, _, d in list(g.in_edges(old, data=True)):
            if u[0] == robot or not d["precs"]:
                continue
            if g.has_edge(u, tgt):
                g.edges[u, tgt]["precs"].extend(d["precs"])
            else:
                g.add_edge(u, tgt, precs=list(d["precs"]))
            g.remove_edge(u, old)


_FOLLOW_MEMO: "weakref.WeakKeyDictionary[Coordination, dict]" = weakref.WeakKeyDictionary()

#: [m] slack on where a leader must be for its follower to reach an event (projection rounding)
FOLLOW_SLACK = 0.05


def _follow_edges(coord: Coordination, precs: list[HardPrecedence], events: dict) -> list:
    """Edges ``((leader, s_L), (follower, e), None)``: a follower sharing region ``g`` behind
    its leader (a precedence with ``s`` before the leader's end of ``g``, i.e. a convoy's entry
    order, or a convoy lined up from the start) reaches its event ``e`` only once the leader is
    at ``s_L``. The runtime keeps the follower ``r_L + r_f + gap`` behind the leader's position
    projected on its path until the leader leaves ``g``, and stops keeping it once the follower
    has left ``g`` itself; so every event of the follower from its hold point before ``g`` to
    the end of its ``g`` (that end added as an event) gets one, ``s_L`` the leader's arc length
    where its position projects that far ahead of ``e`` (at most the leader's end of ``g``).
    ``events`` (robot -> set of s) gets the added events."""
    by_id = {r.id: r for r in coord.regions}
    memo = _FOLLOW_MEMO.setdefault(coord, {})
    shares = []
    for h in precs:
        reg = by_id[h.region]
        if h.s is not None and h.s < reg.interval(h.before).hi - _EPS:
            shares.append((h.before, h.after, reg))
    for rid, f in coord.initial_convoy.items():
        reg = by_id[rid]
        shares.append((reg.other(f), f, reg))
    out = []
    for L, f, reg in shares:
        cv = coord.convoy(L, f)
        gap = cv.gap if cv is not None else coord.follow_gap + coord.stopping_distance[f]
        lo_l, hi_l = reg.interval(L).lo, reg.interval(L).hi
        lo_f, hi_f = reg.interval(f).lo, reg.interval(f).hi
        hold = _section_of_region(coord, f, reg.id).hold_s
        rr = coord.footprints[L].radius + coord.footprints[f].radius
        R = rr + coord.margin
        pf, pl = coord.paths[f], coord.paths[L]
        events[f].add(hi_f)
        for e in sorted(x for x in events[f] if hold < x <= hi_f + _EPS):
            x = e + rr + gap
            key = (L, f, reg.id, x)
            s_l = memo.get(key)
            if s_l is None and x > min(hi_f + R, pf.length):
                s_l = hi_l
            elif s_l is None:
                s_l = min(hi_l, pl.project(pf.point_at(x), s_min=max(0.0, lo_l - R),
                                           s_max=min(pl.length, hi_l + R)) + FOLLOW_SLACK)
            memo[key] = s_l
            events[L].add(s_l)
            out.append(((L, s_l), (f, e), None))
    return out


def split_plan_ordered(coord: Coordination, robot: RobotId, secs: list[CriticalSection],
                       ordered: set, next_id: int) -> tuple[list[CriticalSection], int]:
    """``robot``'s sections with each section whose regions are all in ``ordered`` (ordered
    by hard precedences) split into steps acquired one after the other: a region starts a new
    step where its own hold point (its start minus the stopping distance) lies at or after the
    start of the step before; the step's hold point is there, inside the regions before it.
    The first step keeps the section's id and hold point; the others are ``step`` sections
    with new ids from ``next_id``."""
    by_id = coord.region_index().by_id
    d = coord.stopping_distance[robot]
    out: list[CriticalSection] = []
    for sec in secs:
        if len(sec.regions) < 2 or not set(sec.regions) <= ordered:
            out.append(sec)
            continue
        groups: list[tuple] = []
        for rid in sec.regions:
            iv = by_id[rid].interval(robot)
            if groups and iv.lo - d < groups[-1][0].lo - _STEP_TOL:
                groups[-1] = (groups[-1][0].hull(iv), groups[-1][1] + (rid,))
            else:
                groups.append((iv, (rid,)))
        for k, (span, ids) in enumerate(groups):
            if k == 0:
                out.append(CriticalSection(sec.id, robot, span, ids, sec.hold_s))
            else:
                out.append(CriticalSection(next_id, robot, span, ids,
                                           max(span.lo - d, groups[k - 1][0].lo), step=True))
                next_id += 1
    return out, next_id


def merge_step(coord: Coordination, robot: RobotId, sid: int) -> None:
    """Merge ``robot``'s step section ``sid`` into the section before it (the robot then
    acquires both at once, at the earlier hold point)."""
    secs = coord.sections[robot]
    k = next(i for i, s in enumerate(secs) if s.id == sid)
    prev, cur = secs[k - 1], secs[k]
    secs[k - 1:k + 1] = [CriticalSection(prev.id, robot, prev.span.hull(cur.span),
                                         prev.regions + cur.regions, prev.hold_s, prev.step)]
    coord.forget_lookups()


def merge_run(coord: Coordination, robot: RobotId, rid: int) -> None:
    """Merge back all the steps of the split section that holds region ``rid`` of
    ``robot`` (the section is acquired whole again)."""
    secs = coord.sections[robot]
    k = next(i for i, s in enumerate(secs) if rid in s.regions)
    i, j = k, k
    while i > 0 and secs[i].step:
        i -= 1
    while j + 1 < len(secs) and secs[j + 1].step:
        j += 1
    while j > i:
        merge_step(coord, robot, secs[j].id)
        j -= 1


def settle_plan_order(coord: Coordination, precs: list[HardPrecedence]
                      ) -> list[CriticalSection]:
    """Merge steps back while the event graph of ``precs`` (with path order and following)
    has a cycle through a step's hold point: what is left waits only where no cycle can form
    (a robot waiting owns regions only others ordered after it need, and those wait, by the
    acyclic graph, for nothing it waits for). Returns the merged steps; a cycle through no
    step's hold point is left for the builder's checks (it is there with whole sections too)."""
    merged = []
    while True:
        cycles = event_cycle(coord, precs, every=True)
        if cycles is None:
            return merged
        steps = {(s.robot, s.hold_s): s for secs in coord.sections.values() for s in secs
                 if s.step}
        hits = {}
        for cyc in cycles:  # one step of each independent cycle
            hit = next((steps[v] for _, v, _ in cyc if v in steps), None)
            if hit is not None:
                hits[hit.id] = hit
        if not hits:
            return merged
        for hit in hits.values():
            merge_step(coord, hit.robot, hit.id)
            merged.append(hit)


def lined_up(coord: Coordination, reg: ConflictRegion, c: Convoy) -> bool:
    """Whether a convoy's leader starts ahead of its follower on their shared region (the
    follower then only waits behind it; the other way round the leader would drive into it)."""
    iv = reg.interval(c.follower)
    lead = coord.paths[c.leader].start
    R = coord.footprints[c.leader].radius + coord.footprints[c.follower].radius + coord.margin
    path = coord.paths[c.follower]
    return path.project(lead, s_min=max(0.0, iv.lo - R), s_max=min(path.length, iv.hi + R)) > _EPS
