"""What changes an :class:`~cpad.runtime.Arbiter` from outside its update loop: grants held
elsewhere (a transport's leases, a restarted arbiter: revoke, restore, keep, let_go,
block_path), a robot's new path (a parked robot's join: :mod:`cpad._arbiter_join`), and moving obstacles' paths added or removed while the robots
run. A mixin of the arbiter, apart from the update and the decisions."""

from __future__ import annotations

from typing import Any, Iterable, Mapping

from .arbiter_values import RuntimeEvent
from ._arbiter_join import ArbiterJoin
from .errors import Error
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
        """Swap ``robot``'s path (it must be outside every region) and update incrementally."""
        r = self._robot(robot, "replace_path")
        for rid in list(r.owned):
            if self.inside(robot, rid):
                raise ReplanRefused(f"{robot!r} is inside region {rid}: it cannot replan there")
        progress = {x.id: x.s for x in self._robots.values()}
        self.coord.replace_path(robot, path, progress=progress)  # refused: nothing changed
        for rid in list(r.owned):
            self._release(robot, rid)
        r.length = self.coord.paths[robot].length
        r.s = 0.0
        r.next_sec = 0
        r.granted.clear()
        r.waiting_since = None
        if robot in self._paused:
            self._paused[robot] = None   # its stop, found again on the new path
        self._restructure(skip=robot)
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
                if committed:
                    o.granted.add(sec.id)
                    for rid in sec.regions:
                        self._take(o.id, rid)
                    continue
                # It stops at this hold point and asks again (a new obstacle region is checked
                # first): it must not hold, meanwhile, regions further on that it is not in.
                for later in rest[k:]:
                    for rid in set(later.regions) & o.owned:
                        if not self.inside(o.id, rid):
                            self._release(o.id, rid)
                break
