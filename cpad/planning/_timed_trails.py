"""The trail route of :func:`cpad.planning.from_timed_paths`: a MAPF plan's conflicts each
given to the robot that passes second, by the plan's action-dependency schedule, as
:class:`cpad.Trail` tables (:mod:`cpad._trails`), kept when their fixed point brings every robot
to its goal."""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np

from ..types import RobotId
from .timed import Disagreement

__all__ = ["dependency_schedule", "trail_plan"]


def dependency_schedule(raw: Mapping[RobotId, np.ndarray], places: Mapping[RobotId, list],
                         dt: float) -> dict[RobotId, tuple[np.ndarray, np.ndarray]] | None:
    """The plan executed as an action dependency graph runs it, each move as early as it may:
    a robot enters a place once the robot there before it (in the plan) has reached its next
    place, and each move takes one step. On a grid of cells wider than two footprints plus
    the margin no two robots ever come closer than a cell then, whatever the plan's own
    timing (two moves that share no cell are a cell apart), which the plan's synchronous
    moves do not keep (one robot turning into the cell another leaves: 0.71 cells).
    Breakpoints ``(s [m], t [s])`` per robot, and the number of rotations (moves in one step
    that wait for each other in a cycle, which no dependency graph executes): those keep the
    plan's synchronous timing, clear only for footprints less than 0.71 cells apart."""
    robots = list(raw)
    T = max(len(x) for x in raw.values())
    end = {r: 0.0 for r in robots}
    s_now = {r: 0.0 for r in robots}
    bp = {r: ([0.0], [0.0]) for r in robots}
    left: dict = {}   # place -> time its last occupant reached its next place
    rotations = 0
    for k in range(1, T):
        def move(r: RobotId, start: float) -> None:
            # r moves from step k-1 to step k, starting at ``start``, taking one step
            seg = float(np.hypot(*(raw[r][k] - raw[r][k - 1])))
            ss, tt = bp[r]
            if start > tt[-1] + 1e-12:
                ss.append(s_now[r])
                tt.append(start)
            s_now[r] += seg
            end[r] = start + dt
            ss.append(s_now[r])
            tt.append(end[r])

        movers = [r for r in robots if k < len(raw[r]) and places[r][k] != places[r][k - 1]]
        vacating = {places[r][k - 1]: r for r in movers}
        done: set = set()
        todo = movers
        while todo:
            later = []
            for r in todo:
                v = vacating.get(places[r][k])
                if v is not None and v != r and v not in done:
                    later.append(r)
                    continue
                move(r, max(end[r], left.get(places[r][k], 0.0)))
                left[places[r][k - 1]] = end[r]
                done.add(r)
            if len(later) == len(todo):  # a rotation: its moves together, as the plan has them
                common = max(max(end[r], 0.0 if places[r][k] in vacating
                                 else left.get(places[r][k], 0.0)) for r in todo)
                for r in todo:
                    move(r, common)
                for r in todo:
                    left[places[r][k - 1]] = end[r]
                rotations += 1
                later = []
            todo = later
    return {r: (np.asarray(bp[r][0]), np.asarray(bp[r][1])) for r in robots}, rotations


def where_when_left(sched: Mapping, me: np.ndarray, other: np.ndarray, robots: list):
    """The caps of :func:`cpad._trails.trail_tables` for jobs whose follower and leader are
    ``robots[me[j]]`` and ``robots[other[j]]``: where the leader is when the follower leaves
    each place. Between its breakpoints a robot moves (it leaves a place as it reaches it); at
    a breakpoint it may wait, and leaves at the wait's end (the cap jumps there). Its
    ``knots``: where the cap bends or jumps, the follower's breakpoints and its places when
    the leader's bend (in between both move linearly: the cap is linear)."""
    # every robot's schedule in one lifted array: robot i's places + i * big, times + i * big_t
    big = 2.0 * (max(float(sched[r][0][-1]) for r in robots) + 2.0)
    big_t = 2.0 * (max(float(sched[r][1][-1]) for r in robots) + 2.0)
    S = np.concatenate([sched[r][0] + i * big for i, r in enumerate(robots)])
    Tm = np.concatenate([sched[r][1] + i * big_t for i, r in enumerate(robots)])
    first = np.cumsum([0] + [len(sched[r][0]) for r in robots])
    # each robot's distinct places, when it first reaches and when it last leaves each
    su, tf, tl = [], [], []
    for i, r in enumerate(robots):
        s_m, t_m = sched[r]
        s_u, k_first = np.unique(s_m, return_index=True)
        _, k_last = np.unique(s_m[::-1], return_index=True)
        su.append(s_u + i * big)
        tf.append(t_m[k_first])
        tl.append(t_m[::-1][k_last])
    SU, TF, TL = np.concatenate(su), np.concatenate(tf), np.concatenate(tl)
    first_u = np.cumsum([0] + [len(x) for x in su])

    def cap(owner: np.ndarray, s: np.ndarray) -> np.ndarray:
        f, o = me[owner], other[owner]
        lo_u, hi_u = first_u[f], first_u[f + 1] - 1
        k = np.clip(np.searchsorted(SU, s + f * big + 1e-9, side="right") - 1, lo_u, hi_u)
        nxt = np.minimum(k + 1, hi_u)
        ds = np.maximum(SU[nxt] - SU[k], 1e-12)
        frac = np.clip((s + f * big - SU[k]) / ds, 0.0, 1.0)
        t = np.where(nxt == k, TL[k], TL[k] + frac * (TF[nxt] - TL[k]))   # it leaves s
        t = np.clip(t, Tm[first[o]] - o * big_t, Tm[first[o + 1] - 1] - o * big_t)
        return np.interp(t + o * big_t, Tm, S) - o * big     # the leader then (waits flat)

    def knots(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(job, place) of every follower place in (lo, hi) where the cap may bend or jump:
        the follower's breakpoints, and its places at the leader's breakpoint times (a
        superset: the times the follower is anywhere near its interval)."""
        def ragged(keys, a, b):
            i0 = np.searchsorted(keys, a, "right")
            i1 = np.searchsorted(keys, b, "left")
            k = np.maximum(i1 - i0, 0)
            job = np.repeat(np.arange(len(a)), k)
            return job, i0[job] + np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)

        jf, idx = ragged(S, lo + me * big, hi + me * big)
        out_j, out_x = [jf], [S[idx] - me[jf] * big]
        # the follower's times around its interval: from the breakpoint before lo to the one
        # after hi
        i_lo = np.clip(np.searchsorted(S, lo + me * big, "left") - 1, first[me], first[me + 1] - 1)
        i_hi = np.clip(np.searchsorted(S, hi + me * big, "right"), first[me], first[me + 1] - 1)
        t_a, t_b = Tm[i_lo] - me * big_t, Tm[i_hi] - me * big_t
        jl, idx = ragged(Tm, t_a + other * big_t - 1e-9, t_b + other * big_t + 1e-9)
        t = Tm[idx] - other[jl] * big_t        # the leader's breakpoint times
        f = me[jl]
        t = np.clip(t, Tm[first[f]] - f * big_t, Tm[first[f + 1] - 1] - f * big_t)
        out_j.append(jl)
        out_x.append(np.interp(t + f * big_t, Tm, S) - f * big)
        return np.concatenate(out_j), np.concatenate(out_x)

    cap.knots = knots
    return cap


def trail_plan(plain: Any, sched: Mapping, dis: list[Disagreement]) -> Any:
    """``plain`` with trails in every region between robots, each robot behind the other
    where the other passes first in the plan (``sched``), when their fixed point brings every
    robot to its goal: the builder's problems on those regions are then resolved (not
    blocking). None, with "stuck" disagreements, otherwise."""
    from .. import _trails as T
    from ..types import Trail

    robots = list(plain.paths)
    index = {r: k for k, r in enumerate(robots)}
    jobs, who = [], []
    for reg in plain.regions:
        if reg.obstacle:
            continue
        R = plain.footprints[reg.a].radius + plain.footprints[reg.b].radius + plain.margin
        for me, other in ((reg.a, reg.b), (reg.b, reg.a)):
            iv_m, iv_o = reg.interval(me), reg.interval(other)
            jobs.append((plain.paths[me], (iv_m.lo, iv_m.hi), plain.paths[other],
                         (iv_o.lo, iv_o.hi), R))
            who.append((index[me], index[other], reg.id))
    # each robot keeps off the conflicts the other passes first: where it is when I leave
    order = sorted(range(len(jobs)), key=lambda k: who[k])    # by follower, then leader
    jobs, who = [jobs[k] for k in order], [who[k] for k in order]
    w = np.array(who, dtype=int).reshape(-1, 3)
    caps = where_when_left(sched, w[:, 0], w[:, 1], robots)
    lengths = {r: p.length for r, p in plain.paths.items()}
    tables = T.trail_tables(jobs, caps)
    trails = [Trail(robots[m], robots[o], rid, *rows)
              for (m, o, rid), rows in zip(who, tables) if rows[0]]
    bad, stuck = T.deadlocks(lengths, trails)
    if bad or stuck:
        for tr in bad:
            dis.append(Disagreement("stuck", tr.region, (tr.robot, tr.leader), (),
                                    f"{tr.robot!r} starts where {tr.leader!r}, before it in the "
                                    f"plan, has still to drive (region {tr.region})"))
        for r, s, tr in stuck:
            dis.append(Disagreement("stuck", tr.region, (r, tr.leader), (),
                                    f"trails: {r!r} could never pass s={s:.2f} behind "
                                    f"{tr.leader!r} (region {tr.region}): regions are "
                                    f"ordered instead"))
        return None
    plain.trails = trails
    done = plain.trailed_regions
    plain.problems = [p if not p.blocking or (p.region is not None and p.region not in done)
                      else dataclasses.replace(p, blocking=False,
                                               message=p.message + " (passed on a trail)")
                      for p in plain.problems]
    plain.forget_lookups()
    return plain
