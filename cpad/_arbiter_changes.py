"""What changes an :class:`~cpad.runtime.Arbiter` from outside its update loop: grants held
elsewhere (a transport's leases, a restarted arbiter: revoke, restore, keep, let_go,
block_path), a robot's new path (a parked robot's join: :mod:`cpad._arbiter_join`), and moving obstacles' paths added or removed while the robots
run. A mixin of the arbiter, apart from the update and the decisions."""

from __future__ import annotations

from typing import Any, Iterable, Mapping

import numpy as np

from ._arbiter_join import ArbiterJoin
from .arbiter_values import Policy, RobotMode, RuntimeEvent
from .errors import Error
from .geometry import Path
from .limits import check_range
from .types import RobotId

__all__ = ["ArbiterChanges", "ReplanRefused"]

_EPS = 1e-9


class ReplanRefused(Error, RuntimeError):
    """A robot asked to replan while it is inside a region (it must stand outside them all)."""


class ArbiterChanges(ArbiterJoin):
    """The arbiter's methods for changes from outside (see the module)."""

    # -- grants held elsewhere (a transport's leases, a restarted arbiter) -------------------
    def revoke(self, robot: RobotId, section: int) -> None:
        """Take back a section granted to ``robot`` that it has not entered: its regions that
        the robot is not inside are released (a lease that expired before the hold point)."""
        r = self._robot(robot, "revoke")
        sec = self._section(r, section)
        r.granted.discard(section)
        for rid in sec.regions:
            if rid in r.owned and not self.inside(robot, rid):
                self._release(robot, rid)

    def restore(self, robot: RobotId, s: float, sections=()) -> None:
        """Re-install what a robot reports holding after the arbiter restarted: its progress
        ``s`` [m] and the sections it was granted (their regions become its own again)."""
        r = self._robot(robot, "restore")
        s = check_range(s, f"restore: {robot!r} s", -self.progress_slack,
                        r.length + self.progress_slack)
        held = [self._section(r, sid) for sid in sections]
        self._all_dirty = True
        r.s = min(max(s, 0.0), r.length)
        secs = self._sections[robot]
        while r.next_sec < len(secs) and r.s >= secs[r.next_sec].span.hi - _EPS \
                and secs[r.next_sec].span.hi < r.length - _EPS:
            r.next_sec += 1
        for sec in held:
            r.granted.add(sec.id)
            for rid in sec.regions:
                if r.s < self._iv[(rid, robot)][1] - _EPS or self._iv[(rid, robot)][1] >= r.length - _EPS:
                    self._take(robot, rid)

    def keep(self, robot: RobotId, regions: Iterable[int]) -> None:
        """Make ``regions`` ``robot``'s again after a change released them (a remote controller
        may still use a grant of the old layout until it has taken the new one); unknown ids
        (regions that went) are skipped. :meth:`let_go` gives them back."""
        self._robot(robot, "keep")
        for rid in regions:
            if rid in self._regions:
                self._take(robot, rid)

    def let_go(self, robot: RobotId, regions: Iterable[int]) -> set[int]:
        """Release those of ``regions`` that ``robot`` holds outside its granted sections and
        can still stop before (it is not inside, and its stopping distance ends before the
        region); returns the ids it still holds."""
        r = self._robot(robot, "let_go")
        granted = {rid for sec in self._sections[robot] if sec.id in r.granted
                   for rid in sec.regions}
        stop = float(self.coord.stopping_distance.get(robot, 0.0))
        kept = set()
        for rid in regions:
            if rid not in r.owned or rid in granted:
                continue
            if r.s + stop <= self._iv[(rid, robot)][0] + _EPS:     # a hold point, or before
                self._release(robot, rid)
            else:
                kept.add(rid)
        return kept

    def block_path(self, robot: RobotId) -> None:
        """Treat every region on ``robot``'s path as occupied by it (a robot whose state is
        unknown after a restart: it may be anywhere on its path)."""
        self._robot(robot, "block_path")
        for reg in self.coord.regions_of(robot):
            self._take(robot, reg.id)

    # -- an operator's pause ---------------------------------------------------------------
    def pause(self, robot: RobotId) -> None:
        """An operator's pause: ``robot`` is granted nothing more and stops at the first point
        at least its stopping distance ahead that lies outside every region of its path and
        every section granted to it (it drives out of what it is in), or at its next hold
        point if that comes first. Sections granted to it that lie wholly beyond that stop are
        taken back (:meth:`revoke`). So it never stands in a region, nor holds one it is not
        in, while others wait: the arbiter sees it as a robot held at a hold point. Pausing a
        paused robot changes nothing; :meth:`resume` lets it go on."""
        self._robot(robot, "pause")
        if robot not in self._paused:
            self._paused[robot] = None   # its stop is fixed at its next decision
            self.events.append(RuntimeEvent(self.t, robot, "pause"))

    def resume(self, robot: RobotId) -> None:
        """End an operator's pause (:meth:`pause`); a robot not paused is left as it is."""
        self._robot(robot, "resume")
        if self._paused.pop(robot, False) is not False:
            self.events.append(RuntimeEvent(self.t, robot, "resume"))

    @property
    def paused(self) -> frozenset:
        """The robots under an operator's pause."""
        return frozenset(self._paused)

    def _pause_limit(self, r, limit: float, held, reason: str) -> tuple:
        """(limit, section held, reason) of a paused robot whose other limit is ``limit``."""
        stop = self._paused.get(r.id)
        if stop is None:
            # standing still, it stops where it stands; rolling, within its stopping distance
            x = r.s + (float(self.coord.stopping_distance.get(r.id, 0.0)) if r.speed > 1e-3
                       else 0.0)
            spans = [self._iv[(reg.id, r.id)] for reg in self.coord.regions_of(r.id)]
            spans += [(sec.span.lo, sec.span.hi) for sec in self._sections[r.id]
                      if sec.id in r.granted]
            for lo, hi in sorted(spans):   # by start: x only grows, one pass is enough
                if lo - _EPS < x < hi + _EPS:
                    x = hi
            stop = self._paused[r.id] = min(x, r.length)
            for sec in self._sections[r.id]:
                if sec.id in r.granted and sec.span.lo > stop + _EPS:
                    self.revoke(r.id, sec.id)
        if stop < limit - _EPS:
            return max(stop, r.s), held, "paused"
        return limit, held, reason

    # -- replanning ------------------------------------------------------------------------
    def replace_path(self, robot: RobotId, path) -> None:
        """Swap ``robot``'s path (it must be outside every region) and update incrementally;
        :class:`ReplanRefused` (nothing changed) unless the new layout is safe from here."""
        self._install_path(robot, path, strict=True)

    def _install_path(self, robot: RobotId, path, *, strict: bool) -> None:
        """:meth:`replace_path`; ``strict=False`` leaves out the checks of a replan on the way
        (start where it is, start regions free, no new blocking problem, room to stop): a
        parked robot's join makes its own (:meth:`join`, which knows whose starts are stale)."""
        r = self._robot(robot, "replace_path")
        for rid in list(r.owned):
            if self.inside(robot, rid):
                raise ReplanRefused(f"{robot!r} is inside region {rid}: it cannot replan there")
        path = path if isinstance(path, Path) else Path(path, name=f"paths[{robot!r}]")
        here = self.coord.paths[robot].point_at(r.s)
        far = float(np.hypot(*(np.asarray(path.start, dtype=float) - here)))
        tol = max(0.05, 0.5 * self.coord.footprints[robot].radius)
        if strict and far > tol:   # a path from elsewhere would move the robot's footprint unchecked
            raise ReplanRefused(
                f"replace_path[{robot!r}]: the new path starts {far:.3f} m from where the robot "
                f"is (({here[0]:.3f}, {here[1]:.3f}) at s={r.s:.3f} m; at most {tol:.3f} m)")
        progress = {x.id: x.s for x in self._robots.values()}
        undo = self.coord.snapshot()
        before = {(p.kind, frozenset(p.robots)) for p in self.coord.problems if p.blocking}
        self.coord.replace_path(robot, path, progress=progress)  # refused: nothing changed
        c = self.coord
        # The new path starts where the robot stands: the regions it starts inside are its own
        # from now (as a coordination's initial owners are at the start), and none of them may
        # be another robot's; a path that brings a new blocking problem (the certificate's or
        # the builder's, of any robots: a new region renumbers and reorders others) is refused
        # too: the robots would run on with a layout nobody proved.
        starts = [rid for rid, who in (*c.initial_owner.items(), *c.initial_convoy.items())
                  if who == robot]
        taken = {rid: self.owner.get(rid, set()) - {robot} for rid in starts}
        taken = {rid: who for rid, who in taken.items() if who and rid in self.owner}
        bad = [p for p in c.problems if p.blocking
               and (p.kind, frozenset(p.robots)) not in before]
        # a moving robot needs its stopping distance before the first hold point it must keep
        # (a hold point at s = 0 stands for "where it has not moved", not where it drives)
        stop = float(c.stopping_distance.get(robot, 0.0))
        short = [sec for sec in c.sections_of(robot) if sec.hold_s < stop - _EPS
                 and not set(sec.regions) <= set(starts) | self._trailed]
        short = short[:1] if r.speed > 1e-3 and r.mode is not RobotMode.STOPPED else []
        # (an uncoordinated arbiter grants everything: a layout there proves nothing, guards
        # nothing, and a replan is not refused for it: the open-loop baseline's legs)
        if strict and (taken or bad or short) and self.policy is not Policy.UNCOORDINATED:
            undo()
            why = (f"it would start inside region(s) {sorted(taken)} that "
                   f"{sorted(map(str, set().union(*taken.values())))} hold" if taken else
                   "the new layout is not feasible: " + "; ".join(p.message for p in bad[:3])
                   if bad else
                   f"it moves at {r.speed:.2f} m/s and the new path's hold point at "
                   f"s={short[0].hold_s:.3f} m is less than its stopping distance "
                   f"{stop:.3f} m ahead (replan standing, or on a path with room to stop)")
            self.events.append(RuntimeEvent(self.t, robot, "replan_refused", detail=why))
            raise ReplanRefused(f"replace_path[{robot!r}]: {why}")
        for rid in list(r.owned):
            self._release(robot, rid)
        r.length = c.paths[robot].length
        r.s = 0.0
        r.next_sec = 0
        r.granted.clear()
        r.waiting_since = None
        if robot in self._paused:
            self._paused[robot] = None   # its stop, found again on the new path
        self._restructure(skip=robot)
        if not strict:
            return   # the join takes its first section itself, once its checks have passed
        for rid in starts:
            self._take(robot, rid)
        secs = self._sections[robot]
        if secs and secs[0].span.lo <= _EPS and secs[0].hold_s <= _EPS and set(
                secs[0].regions) <= r.owned | self._trailed:
            r.granted.add(secs[0].id)   # as at the start: the section it stands in is its own
        self.events.append(RuntimeEvent(self.t, robot, "replan"))

    def add_obstacles(self, obstacles: Mapping[RobotId, Any], *,
                      remove: Iterable[RobotId] = ()) -> None:
        """Add moving obstacles' virtual paths (:class:`cpad.ObstaclePath`, e.g. from the
        map-watching agent) while the robots run: the robots whose paths they cross get
        OBSTACLE checkpoints (:meth:`Coordination.add_obstacles`). A robot already past the
        hold point of a section that changed (or inside one of its regions) is committed: it
        is granted the section whole and drives on; the others hold at the new checkpoints
        while an obstacle is in the region or predicted to reach it (pass its states in
        :meth:`update`). The obstacles ``remove`` names go in the same step (one re-grant,
        as if :meth:`remove_obstacles` had come first)."""
        gone = [o for o in remove if o not in obstacles]
        self.coord.add_obstacles(obstacles, remove=gone)
        self._restructure()
        for o in gone:
            self.obstacles.pop(o, None)
            self.events.append(RuntimeEvent(self.t, o, "obstacle_removed"))
        for o in obstacles:
            self.events.append(RuntimeEvent(self.t, o, "obstacle_added"))

    def remove_obstacles(self, ids: Iterable[RobotId]) -> None:
        """Remove moving obstacles and their checkpoints while the robots run."""
        self.add_obstacles({}, remove=ids)

    def _restructure(self, skip: RobotId | None = None) -> None:
        """After the coordination changed in place: re-index, drop what no longer exists, and
        re-grant the robots (but ``skip``) whose sections changed."""
        old_sections = self._sections
        self._denied: list = []   # (robot, section) past its hold point, not granted whole
        self._reindex()
        for rid in [k for k in self.owner if k not in self._regions]:
            for who in self.owner.pop(rid):
                self._robots[who].owned.discard(rid)
        self._leader = {k: v for k, v in self._leader.items() if k[0] in self._regions}
        # Robots keep what they were granted; sections that changed under a robot that is
        # already committed to them (past the hold point, or holding one of their regions) are
        # granted whole, which is safe because a replanning robot stands outside all its
        # regions. A section with a new obstacle region is granted only to a robot already in
        # it; the others ask again, and the obstacle is checked first.
        for o in self._robots.values():
            if o.id == skip:
                continue
            secs = self._sections[o.id]
            if secs is old_sections.get(o.id):
                continue
            granted_regions = set(o.owned)
            o.granted = set()
            o.next_sec = 0
            while o.next_sec < len(secs) and o.s >= secs[o.next_sec].span.hi - _EPS \
                    and secs[o.next_sec].span.hi < o.length - _EPS:
                o.next_sec += 1
            rest = secs[o.next_sec:]
            for k, sec in enumerate(rest):
                kept = set(sec.regions) & granted_regions
                if any(self._regions[g].obstacle for g in sec.regions):
                    # A person's band appeared ahead: only a robot already in the section
                    # drives on; one before it stops (at its hold point, or where it stands
                    # when past it) until the band is clear.
                    committed = o.s > sec.span.lo + _EPS
                else:
                    committed = o.s > sec.hold_s + _EPS or bool(kept)
                # never granted whole over a region another robot holds (a section that grew
                # under a robot past its new hold point): it stops and asks again
                if committed and self._held_by_others(o, sec):
                    committed = False
                    if self._held_regions(o, sec):   # whole, it would share one (join refuses)
                        self._denied.append((o.id, sec))
                if committed:
                    o.granted.add(sec.id)
                    for rid in sec.regions:
                        if not self._passed(o, rid):   # (one behind it is not taken again)
                            self._take(o.id, rid)
                    continue
                # It stops at this hold point and asks again (a new obstacle region is checked
                # first): it must not hold, meanwhile, regions further on that it is not in.
                # What it stands in (or can no longer stop before) is its own all the same: a
                # new path of another robot may have put a region where it already is.
                for later in rest[k:]:
                    for rid in later.regions:
                        if rid in self._trailed:
                            continue
                        if self._in_or_committed(o, rid):
                            self._take(o.id, rid)
                        elif rid in o.owned:
                            self._release(o.id, rid)
                break

    def _held_by_others(self, o, sec) -> bool:
        """Whether a region of ``sec`` that ``o`` does not hold is held by another robot
        (other than a leader ``o`` may follow into a shared region), or one that a hard or
        forced precedence keeps for another robot that has not passed yet."""
        for h in self._hard.get(o.id, ()):
            if h.region in sec.regions and h.region not in o.owned \
                    and not self._passed(o, h.region) \
                    and self._robots[h.before].s < h.s - _EPS:
                return True
        return bool(self._held_regions(o, sec))

    def _held_regions(self, o, sec) -> list:
        """The regions of ``sec`` still ahead of (or under) ``o`` that it does not hold and
        another robot does (but a leader ``o`` may follow into a shared region)."""
        out = []
        for rid in sec.regions:
            if rid in o.owned or rid in self._trailed or self._passed(o, rid):
                continue
            holders = self.owner.get(rid, set()) - {o.id}
            if holders and not self._convoy_share(o, self._regions[rid], holders):
                out.append(rid)
        return out

    def _passed(self, o, rid: int) -> bool:
        """Whether ``o`` has left region ``rid`` behind for good (its report would release it;
        one that reaches its goal is kept: it parks there). A new region of another robot's
        path can merge into one section a region behind ``o`` and the one it stands in: the
        one behind must neither be taken again nor keep ``o`` waiting for its holder."""
        hi = self._iv[(rid, o.id)][1]
        return o.s >= hi - _EPS and hi < o.length - _EPS

    def _in_or_committed(self, o, rid: int) -> bool:
        """Whether ``o`` must keep region ``rid``: it is inside it, stands at the start of its
        path in a region that begins there (its footprint is on it already), or cannot stop
        before it any more."""
        if self._passed(o, rid):
            return False
        lo, _ = self._iv[(rid, o.id)]
        moving = o.speed > 1e-3 and o.mode is not RobotMode.STOPPED
        stop = float(self.coord.stopping_distance.get(o.id, 0.0)) if moving else 0.0
        return (self.inside(o.id, rid) or o.s + stop > lo + _EPS
                or (lo <= _EPS and o.s <= _EPS))
