"""Trails: a robot that passes a region behind another keeps off what the other has still to
drive, and no more (:class:`~cpad.types.Trail`).

A region pairs a stretch of each robot's path where their footprints (with the margin) could
touch. Exclusive, it costs the second robot the whole passage of the first: at a right-angle
crossing of two grid paths, about one cell's worth of waiting for every robot that crosses
behind another. A trail replaces exclusivity with the exact condition. In the plane of the two
progresses (a coordination diagram) the region's conflicts are a set ``C`` of pairs ``(s_f,
s_l)`` (follower, leader) closer than ``r_f + r_l + margin``. While the leader is at ``b``, the
follower may be anywhere below

    bound(b) = inf { s_f : (s_f, s_l) in C for some s_l >= b },

the first place whose footprint touches the leader's road ahead. The leader never goes back, so
the follower is never where the leader will be, whatever either does next (safety by
construction, for any timing). ``bound`` does not decrease as ``b`` grows and is stored as a
step table (:func:`trail_table`) computed exactly from the segments (:mod:`cpad._trail_exact`),
below ``bound`` everywhere.

**Liveness.** When every constraint between robots has this form, ``x_f <= bound(x_l)`` with
``bound`` non-decreasing, the states the constraints allow form a lattice (closed under taking
each robot's larger progress), and the progress a fleet can reach is the least fixed point of
``x <- max(x, B(x))`` from the starts, whatever the order in which robots move. So a fleet whose
fixed point (:func:`reachable`) has every robot at its goal cannot deadlock: a deadlock would be
a smaller fixed point. The check is exact and runs in time linear in the tables.
"""

from __future__ import annotations

import bisect
import math
from typing import Iterable, Mapping, Sequence

import numpy as np

from .geometry import Path
from .types import RobotId, Trail

PAD = 0.02         # [m] the follower's interval is taken this much wider at each end
RESOLUTION = 0.05  # [m] the leader sub-ranges a table's rows step by (the permissive side)
_EPS = 1e-9


def trail_table(follower: Path, f_iv: tuple[float, float], leader: Path,
                l_iv: tuple[float, float], radius: float, *, cap=None,
                resolution: float = RESOLUTION) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The step table of a follower's bound behind a leader in one region: ``(leader_s,
    bound)`` with ``leader_s`` increasing; while the leader's progress is at most
    ``leader_s[k]`` (and above ``leader_s[k-1]``), the follower stays at most ``bound[k]``;
    past the last row it is free. ``f_iv`` and ``l_iv`` are the region's intervals [m] on each
    path (the follower's taken ``PAD`` wider), ``radius`` the distance [m] the footprints keep
    (radii plus margin).

    Exact, segment by segment (:mod:`cpad._trail_exact`): every pair of places of the two
    stretches closer than ``radius`` is kept out, whatever lies between two rows; the rows
    step with the leader by at most ``resolution`` [m] (within a step the follower waits for
    the leader to clear all of it). A follower whose stretch starts in conflict at its own
    start gets bound 0: it stays where it is (the pair's other table holds the leader back).

    ``cap`` (follower arc lengths -> leader arc lengths, vectorised, non-decreasing) keeps
    only the conflicts the leader passes first: at most ``cap(s)`` while the follower is at
    ``s`` (for a timed plan, where the leader is when the follower leaves ``s``); the others
    are the leader's to keep, on the table of the pair the other way round. Any two monotone
    schedules give two tables that together exclude every conflict: a pair of places not on
    the follower's table (the leader got there after the follower left its place) is on the
    leader's. Here each piece of the follower's path takes the cap's largest value on it
    (its value at the piece's end): more conflicts kept, as safe; :func:`trail_tables`
    follows a cap that names its knots exactly."""
    one = None if cap is None else (lambda owner, s: cap(s))
    return trail_tables([(follower, f_iv, leader, l_iv, radius)], one,
                        resolution=resolution)[0]


def trail_tables(jobs: Sequence[tuple[Path, tuple[float, float], Path, tuple[float, float],
                                      float]], cap=None, *, resolution: float = RESOLUTION
                 ) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
    """:func:`trail_table` for many ``(follower, f_iv, leader, l_iv, radius)`` at once,
    vectorised over every pair of segments (a fleet of a hundred robots has some ten thousand
    jobs). ``cap``, if given, is ``cap(job, s)`` -> the leader's cap [m] at follower places
    ``s`` of job indices ``job`` (arrays), non-decreasing in ``s``; with a method
    ``cap.knots(lo, hi)`` -> ``(job, s)`` arrays naming, within each job's ``(lo, hi)``, every
    place where the cap bends or jumps (linear in between, right-continuous), it is followed
    exactly, else each piece of the follower's path takes the cap's value at its end."""
    from . import _trail_exact

    return _trail_exact.tables(jobs, cap, PAD, resolution)


def trail_limit(trail: Trail, s_leader: float) -> float:
    """The follower's bound [m] while its leader is at ``s_leader`` (inf: free)."""
    k = bisect.bisect_left(trail.leader_s, s_leader - _EPS)
    return math.inf if k == len(trail.leader_s) else trail.bound[k]


def reachable(lengths: Mapping[RobotId, float], trails: Iterable[Trail],
              start: Mapping[RobotId, float] | None = None) -> dict[RobotId, float]:
    """The least fixed point of the trails from ``start`` (default: every robot at 0): how far
    each robot gets whatever the timing (module docstring). A robot short of its length
    there is stuck for every execution."""
    trails = list(trails)
    x = {r: float((start or {}).get(r, 0.0)) for r in lengths}
    mine: dict[RobotId, list[int]] = {r: [] for r in lengths}   # a follower's trails
    led: dict[RobotId, list[int]] = {r: [] for r in lengths}    # the trails a robot leads
    for i, t in enumerate(trails):
        mine[t.robot].append(i)
        led[t.leader].append(i)
    # each trail's bound now, and its row (leaders only move on: rows only move on)
    row = [bisect.bisect_left(t.leader_s, x[t.leader] - _EPS) for t in trails]
    lim = [math.inf if k == len(t.leader_s) else t.bound[k] for k, t in zip(row, trails)]
    todo = list(lengths)
    queued = set(todo)
    while todo:
        r = todo.pop()
        queued.discard(r)
        new = min([float(lengths[r])] + [lim[i] for i in mine[r]])
        if new <= x[r] + 1e-6:
            continue
        x[r] = new
        for i in led[r]:
            t = trails[i]
            k = bisect.bisect_left(t.leader_s, new - _EPS, row[i])
            if k != row[i]:
                row[i] = k
                lim[i] = math.inf if k == len(t.leader_s) else t.bound[k]
                if t.robot not in queued:
                    queued.add(t.robot)
                    todo.append(t.robot)
    return x


def unsafe_starts(trails: Iterable[Trail], start: Mapping[RobotId, float] | None = None
                  ) -> list[Trail]:
    """Trails whose follower already stands where its leader has still to drive."""
    s = start or {}
    return [t for t in trails
            if trail_limit(t, s.get(t.leader, 0.0)) < s.get(t.robot, 0.0) - 1e-6]


def deadlocks(lengths: Mapping[RobotId, float], trails: Iterable[Trail]
              ) -> tuple[list[Trail], list[tuple[RobotId, float, Trail]]]:
    """What keeps ``trails`` from bringing every robot home from the starts: the trails whose
    follower starts where its leader has still to drive (:func:`unsafe_starts`), and the
    robots stuck short of their goals at the fixed point (:func:`stuck`). Both empty: live."""
    trails = list(trails)
    return unsafe_starts(trails), stuck(lengths, trails, reachable(lengths, trails))


def stuck(lengths: Mapping[RobotId, float], trails: list[Trail],
          x: Mapping[RobotId, float]) -> list[tuple[RobotId, float, Trail]]:
    """For each robot short of its goal at the fixed point ``x``: where it stops and the trail
    that stops it (the one with the lowest bound)."""
    out = []
    for r, L in lengths.items():
        if x[r] >= L - 1e-6:
            continue
        mine = [t for t in trails if t.robot == r]
        if mine:
            t = min(mine, key=lambda t: trail_limit(t, x[t.leader]))
            out.append((r, x[r], t))
    return out
