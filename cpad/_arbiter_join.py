"""A parked robot joins the running coordination with a new path (:meth:`Arbiter.join`), while
the others keep moving: a mixin of the arbiter, beside its other changes from outside.

Why a join, as checked here, is safe and live (a coordination without trails or plan-ordered
steps, what :func:`cpad.build` makes; DESIGN.md §3, §10):

* **Parked means at the end of its path.** A robot at its goal (or at an errand: each leg of a
  lifelong mission is a path ending at the errand) owns every region its stand point lies in
  (a goal inside a region is kept, and a layout change grants a robot past its hold point its
  section whole), so nobody drives through where it stands: a parked robot is an obstacle.
* **Regions are built incrementally** (:meth:`Coordination.replace_path`): only the joining
  robot's regions change, and the sections of the robots it shares them with.
* **Its start must be grantable.** The new path starts where the robot stands; the regions of
  its first section, when that section starts at s = 0, are taken at the join, atomically. If
  another robot owns one of them (it is inside, or committed to it), the join is refused for
  now: the robot stays parked (its old layout kept it safe) and asks again later.
* **Nobody stands in its way unprotected.** A robot whose progress lies in one of the new
  regions (at s = 0 of a leg it has not been granted yet, where a region clipped to its start
  begins) but does not own it would be driven into: refused for now.
* **No wait on a parked robot.** A region further on whose other robot parks in it and is
  already there (or committed to it) would make the joining robot wait until that robot
  leaves, which nothing guarantees: refused for now. A robot still on its way to park there
  waits for the joining robot instead (the builder's forced precedence).
* **No region to two robots.** A section of another robot that gains a region may move its
  hold point back past where that robot waits; the arbiter then grants it the section whole
  (it can no longer stop before it), which must not hand it a region someone else holds.
  (The arbiter does not: it stops that robot where it stands instead, and records it; the
  join is refused for now all the same. Regions the robot has passed do not count.)
  (Taking that grant back instead, the robot waiting where it stands inside the new region,
  was tried: safe, but at 50 robots the fleet held 41 % of the time instead of 22 % and did
  16 % fewer errands.)
* **No cycle of precedences** (the builder's check of forced and hard precedences with path
  order), and no blocking problem naming the joining robot.

Then every wait is one the arbiter's liveness argument covers: at a hold point for a region
owned by a robot that never waits while it owns one (only parked robots do, and nobody waits
on those), or for a precedence that is acyclic. A refused join leaves the coordination, the
grants and the events exactly as they were (a snapshot is restored) and says whether asking
again later may succeed (``retry``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .arbiter_values import RobotMode, RuntimeEvent
from .errors import InputError
from .geometry import Path
from .types import RobotId

__all__ = ["ArbiterJoin", "JoinResult"]

_EPS = 1e-9
#: [m] how far a new path may start from where the robot stands (rounding of the planner)
JOIN_TOLERANCE = 0.05


@dataclass(frozen=True)
class JoinResult:
    """What :meth:`Arbiter.join` did: ``ok`` (joined), else ``reason`` and whether asking again
    later may succeed (``retry``: the obstacle is another robot that will move)."""

    ok: bool
    reason: str = ""
    retry: bool = False
    robots: tuple = ()      # the robots in the way (retry: when they have moved)

    def __bool__(self) -> bool:
        return self.ok


class ArbiterJoin:
    """The arbiter's :meth:`join` (see the module)."""

    def parked(self, robot: RobotId) -> bool:
        """Whether ``robot`` stands at the end of its path (arrived, or at an errand)."""
        r = self._robot(robot, "parked")
        return not r.failed and r.speed < 1e-3 and (
            r.s >= r.length - 1e-6 or r.mode is RobotMode.ARRIVED)

    def waiting(self, robot: RobotId) -> bool:
        """Whether ``robot`` stands held (at a hold point, or behind a trail's leader) now."""
        return self._robot(robot, "waiting").waiting_since is not None

    def join(self, robot: RobotId, path: Path | Any, *,
             check: Callable[[Any], str | None] | None = None) -> JoinResult:
        """Give parked ``robot`` a new ``path`` from where it stands, joining the running
        coordination while the others move; refused (nothing changed) unless safe and live now.

        ``check(coord)`` is called on the new layout before it is kept (the certificate): a
        string it returns refuses the join with that reason. A robot that is not parked, or a
        path that does not start where it stands, raises :class:`~cpad.InputError`.
        """
        r = self._robot(robot, "join")
        if not self.parked(robot):
            raise InputError(f"join: {robot!r} is not parked (s={r.s:.3f} of {r.length:.3f} m, "
                             f"speed {r.speed:.3f} m/s): only a robot at the end of its path joins")
        path = path if isinstance(path, Path) else Path(path, name=f"join[{robot!r}]")
        r.s = r.length   # arrived: it stands at its goal (a vehicle stops within a tolerance)
        here = self.coord.paths[robot].point_at(r.s)
        gap = float(np.hypot(*(path.start - here)))
        if gap > JOIN_TOLERANCE:
            raise InputError(f"join: {robot!r}'s new path starts {gap:.3f} m from where it stands "
                             f"{np.round(here, 3).tolist()} (at most {JOIN_TOLERANCE} m)")
        undo = self._save()
        # a refused update raises and changes nothing; the join's own checks follow
        self._install_path(robot, path, strict=False)
        self._release_passed(robot)
        why, retry, who = self._join_blocked(robot)
        if not why and check is not None:   # refused now, it may pass once others moved on
            why, retry = check(self.coord), True
        if why:
            undo()
            self.events.append(self._event(robot, "join_refused", why))
            return JoinResult(False, why, retry, tuple(who))
        secs = self._sections[robot]
        if secs and secs[0].span.lo <= _EPS:
            self._grant(r, secs[0])
        self.events.append(self._event(robot, "join", f"{path.length:.2f} m"))
        return JoinResult(True)

    # -- the checks ------------------------------------------------------------------------
    def _join_blocked(self, robot: RobotId) -> tuple[str, bool, list]:
        """Why the layout just installed cannot take ``robot`` now ('' if it can), whether
        later may do, and the robots in the way (see the module)."""
        c = self.coord
        for x, sec in getattr(self, "_denied", ()):
            # the same, as the arbiter now handles it: rather than granting the section whole
            # it stops the robot where it stands, inside the new region (safe, but see the
            # module: the fleet waits far more), so the join is refused for now instead
            held = self._held_regions(self._robots[x], sec)
            who = set().union(*(self.owner.get(rid, set()) for rid in held)) - {x}
            return (f"the new layout would stop {x!r} past its hold point (section {sec.id}: "
                    f"a region held by {sorted(map(str, who))})"), True, sorted(who, key=str)
        for rid, holders in self.owner.items():
            # a section that gained a region moved its hold point back past a robot waiting
            # at the old one: the layout would grant it a region another robot holds
            if len(holders) > 1 and not c.may_share(rid):
                return (f"the new layout would give region {rid} to {sorted(map(str, holders))} "
                        "at once"), True, sorted(holders - {robot}, key=str)
        for p in c.problems:
            if p.kind.value == "uncertified":
                continue   # the certificate's own verdict: the caller's check (see join)
            if p.blocking and robot in p.robots and not self._stale_start(p, robot):
                return f"{p.kind.value}: {p.message}", True, [w for w in p.robots if w != robot]
        secs = self._sections[robot]
        first = secs[0] if secs and secs[0].span.lo <= _EPS else None
        for rid in (first.regions if first else ()):
            reg = self._regions[rid]
            if reg.obstacle:
                if self._obstacle_blocks(self._robots[robot], reg):
                    return f"starts on obstacle {reg.other(robot)!r}'s band (region {rid})", True, []
                continue
            holders = self.owner.get(rid, set()) - {robot}
            if holders:
                return (f"starts inside region {rid}, owned by {sorted(map(str, holders))}: "
                        "waits until it can be granted"), True, sorted(holders, key=str)
        for reg in c.regions_of(robot):
            if reg.obstacle:
                continue
            x = self._robots[reg.other(robot)]
            lo, hi = self._iv[(reg.id, x.id)]
            if lo - _EPS <= x.s < hi - _EPS and reg.id not in x.owned:
                # x stands where the new path runs (e.g. at s = 0 of a leg it has not been
                # granted yet) and holds nothing to keep the joining robot out
                return (f"would pass where {x.id!r} stands (region {reg.id}, not granted to "
                        "it)"), True, [x.id]
            if first and reg.id in first.regions:
                continue
            parks = hi >= x.length - 1e-6
            if parks and (x.s >= lo - _EPS or reg.id in x.owned):
                return (f"would wait in region {reg.id} for {x.id!r}, parked there "
                        "(nothing says when it leaves)"), True, [x.id]
        return "", False, []

    def _release_passed(self, robot: RobotId) -> None:
        """Release the regions others own but have passed (a layout change grants a committed
        robot its section whole, the part behind it too; its next report would release them)."""
        for x in self._robots.values():
            if x.id == robot or x.failed:
                continue
            for rid in list(x.owned):
                if self._passed(x, rid):
                    self._release(x.id, rid)

    def _stale_start(self, p, robot: RobotId) -> bool:
        """A start problem of another robot that has long left its start (the builder reads
        every path from s = 0; the joining robot is the only one starting now)."""
        if p.kind.value != "start_in_region":
            return False
        others = [w for w in p.robots if w != robot and w in self._robots]
        return bool(others) and all(
            self._robots[w].s > max(self._iv.get((p.region, w), (0.0, 0.0))[1], _EPS)
            for w in others)

    # -- undo ------------------------------------------------------------------------------
    def _save(self) -> Callable[[], None]:
        """A callable that puts the coordination and every grant back as they are now."""
        undo_coord = self.coord.snapshot()
        robots = {k: dataclasses.replace(r, granted=set(r.granted), owned=set(r.owned))
                  for k, r in self._robots.items()}
        owner = {k: set(v) for k, v in self.owner.items()}
        leader, priority, n_events = dict(self._leader), dict(self.priority), len(self.events)

        def restore() -> None:
            undo_coord()
            self._robots, self.owner, self._leader = robots, owner, leader
            self.priority = priority
            del self.events[n_events:]
            self._reindex()
        return restore

    def _event(self, robot: RobotId, kind: str, detail: str) -> RuntimeEvent:
        return RuntimeEvent(self.t if math.isfinite(self.t) else 0.0, robot, kind, detail=detail)
