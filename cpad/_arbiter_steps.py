"""Incremental decisions of the :class:`~cpad.runtime.Arbiter` (a mixin): a step decides
again only the robots whose decision may have changed since they were last decided, in the
order a full update decides every robot, and fails the robots silent for too long from a heap
of report times. :meth:`ArbiterSteps.step` says why the outcome is a full update's."""

from __future__ import annotations

import heapq
import math
from typing import Iterable, Mapping

from .arbiter_values import Decision, ObstacleState, RobotMode, RobotReport
from .errors import InputError
from .limits import check_finite
from .types import RobotId

__all__ = ["ArbiterSteps"]


class ArbiterSteps:
    """The arbiter's incremental step (see the module)."""

    def step(self, t: float, reports: Iterable[RobotReport] = (),
             obstacles: Mapping[RobotId, ObstacleState | Iterable[ObstacleState]] | None = None
             ) -> dict[RobotId, Decision]:
        """:meth:`update`, returning only the decisions made in this step: those of the
        robots whose decision may have changed since they were last decided (every robot's
        latest is in :attr:`decisions`).

        The outcome is :meth:`update` deciding every robot, in the same order (robots waiting
        longest first, then in coordination order): a robot's decision reads its own state
        and that of the robots it shares a region with, trails, convoys and precedences; it
        is decided again only when one of them changed in a way it reads (a robot that is not
        waiting before a section reads nobody's progress but its leaders'), and a robot whose
        state changes after it was decided in a step is decided again in the next step, as
        a full update would see the change only then."""
        t = check_finite(t, "update: t")
        if t < self.t:
            raise InputError(f"update: t={t!r} is before the last update's t={self.t!r} "
                             "(time going backwards)")
        checked = [self._check_report(rep) for rep in reports]
        if obstacles is not None:
            obstacles = self._check_obstacles(obstacles)
        self.t = t
        for rep, row in checked:
            self._apply_report(rep, *row)
        if obstacles is not None:
            if obstacles != self.obstacles:
                self._dirty.update(self._obstacle_robots)
            self.obstacles = obstacles
        if self.report_timeout < math.inf:
            self._timeouts(t)
        robots = self._robots
        if self._all_dirty or not self.incremental:
            self._all_dirty = False
            self._dirty = set()
            order = sorted(robots.values(), key=self._order)
            return self._decide_all(order)
        dirty, self._dirty = self._dirty, set()
        heap = [(self._order(robots[x]), x) for x in dirty]
        heapq.heapify(heap)
        out: dict[RobotId, Decision] = {}
        while heap:
            key, x = heapq.heappop(heap)
            if x in out:
                continue
            out[x] = d = self._decide(robots[x])
            self._note(x, d)
            if self._dirty:
                # changed by this decision (a grant): those after it in the order are decided
                # in this step, those before it (or decided already) in the next
                for y in list(self._dirty):
                    if y not in out and (k := self._order(robots[y])) > key:
                        heapq.heappush(heap, (k, y))
                        self._dirty.discard(y)
        return out

    def _decide_all(self, order: list) -> dict[RobotId, Decision]:
        out = {}
        for r in order:
            out[r.id] = d = self._decide(r)
            self._note(r.id, d)
        # a decision changes others only through grants: those decided before it see the
        # change in the next step (as a full update would)
        return out

    def _note(self, x: RobotId, d: Decision) -> None:
        self.decisions[x] = d
        if d.section is not None and d.reason != "approaching":
            self._blocked.add(x)
        else:
            self._blocked.discard(x)

    @staticmethod
    def _order(r) -> tuple:
        return (r.waiting_since is None, r.waiting_since or 0.0, r.index)

    def _touch(self, x: RobotId) -> None:
        """``x``'s state changed: it and the robots that read what changed are to be
        decided again (see :meth:`step`)."""
        d = self._dirty
        d.add(x)
        if self._all_dirty:
            return
        blocked, watch, robots = self._blocked, self._watch[x], self._robots
        owned = robots[x].owned
        for y in self._nbrs[x]:
            if y not in d and (y in blocked or y in watch
                               or (owned and not owned.isdisjoint(robots[y].owned))):
                d.add(y)

    def _timeouts(self, t: float) -> None:
        """Fail the robots silent for longer than ``report_timeout`` (a heap of report times:
        only the overdue are looked at)."""
        heap, limit = self._silent, t - self.report_timeout
        while heap and heap[0][0] < limit:
            t_rep, _, x = heapq.heappop(heap)
            r = self._robots.get(x)
            if r is None or r.t != t_rep:
                continue      # reported since (a later entry), or gone
            if not r.failed and r.mode is not RobotMode.ARRIVED and t - r.t > self.report_timeout:
                self._fail(r, f"no report for {t - r.t:.2f} s")

    def _index_readers(self) -> None:
        """Who reads whose state when deciding (after the coordination changed)."""
        c = self.coord
        # Who reads whose state when deciding: the other robot of each region of its path;
        # ``_watch``: who reads a robot's progress even when not waiting (trails, convoys,
        # hard precedences). Obstacle states are read by the robots crossing their paths.
        robots = self._robots
        nbrs: dict[RobotId, set] = {r: set() for r in robots}
        watch: dict[RobotId, set] = {r: set() for r in robots}
        self._obstacle_robots = set()
        for reg in c.regions:
            if reg.obstacle:
                self._obstacle_robots.add(reg.a)
            elif reg.a in robots and reg.b in robots:
                nbrs[reg.a].add(reg.b)
                nbrs[reg.b].add(reg.a)
        for h in (*c.hard, *c.forced):
            if h.before in robots:
                nbrs[h.before].add(h.after)
                watch[h.before].add(h.after)
        for tr in c.trails:
            nbrs[tr.leader].add(tr.robot)
            watch[tr.leader].add(tr.robot)
        for cv in c.convoys:
            for x, y in ((cv.leader, cv.follower), (cv.follower, cv.leader)):
                nbrs[x].add(y)
                watch[x].add(y)
        self._nbrs = {r: tuple(v) for r, v in nbrs.items()}
        self._watch = watch
        self._all_dirty = True
