"""The CPAD arbiter: grants critical sections to robots at hold points.

The contract (docs/contract.md, where each rule's proof is named):

* a robot only stops at hold points (outside every region); regions with no hold point between
  them form one critical section, granted all at once;
* **soft priority**: at its hold point a robot may enter when no other robot owns any region of
  the section and, for each region, it holds priority or the other robot is not approaching within
  its safe distance (a robot that is waiting, paused or failed is not approaching). Entering gives
  the entering robot the region until it leaves — when the lower-priority robot enters first, the
  pair's priority is reversed (the paper's swap) and recorded as an event;
* **hard precedence**: "j may enter region k only after i has passed s";
* **convoys**: a follower may share a same-direction region with its leader once the leader is in
  it, keeping ``gap`` behind it; with **following** on (``cpad.build(..., follow=True)``) any
  robot may so enter a same-direction region behind the robot inside it, ``follow_gap`` plus its
  stopping distance behind (head-on and crossing regions stay exclusive). A robot starts to
  follow only at a hold point, where it holds no region and so nobody follows it: the robots
  each waiting behind another never form a cycle;
* **trails** (:class:`~cpad.types.Trail`, what :func:`cpad.planning.from_timed_paths` builds): a
  trailed region is not exclusive; the robot behind is limited to the bound its table gives
  for the leader's progress, which keeps it off everything the leader has still to drive there
  (``cpad._trails``: safe for any timing; live when the trails' fixed point reaches every goal,
  which the builder and the document reader check);
* **obstacles**: a region on a moving obstacle's virtual path is granted only while no obstacle is
  in it or predicted to reach it before the robot has cleared it; the obstacle is never demoted;
* a robot that stops reporting is **failed**: it keeps every region it owns and those it may reach,
  and robots waiting for them are told to replan;
* an **operator's pause** (:meth:`pause`, :meth:`resume`): the robot is granted nothing more and
  stops outside every region, or at its next hold point, giving back grants it will not reach.

No robot ever waits while it owns a region (its next hold point lies after its section), so there
is no hold-and-wait and no deadlock among robots; hard precedences are acyclic with path order (the
builder checks it), and goals parked in regions are ordered by forced precedences.

The one exception is a **plan-ordered** coordination (``cpad.build(..., plan_order=True)``, what
:func:`cpad.planning.from_timed_paths` builds): there a section whose regions are all ordered by
hard precedences is split into steps (:attr:`~cpad.types.CriticalSection.step`), each granted
here like any section, and a robot waits at a step's hold point inside the regions it owns, as a
MAPF plan's action dependency graph waits. No deadlock follows from the event graph the builder
checks: a robot waits at an event (a hold point, or behind a leader) only for another robot's
event that precedes it in that graph, and everyone who waits for a region it owns is ordered
after it, so a cycle of waits would be a cycle in the graph, which has none.

>>> import cpad
>>> from cpad.runtime import Arbiter, RobotReport
>>> c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]}, 0.5)
>>> arb = Arbiter(c)
>>> d = arb.update(0.0, [RobotReport("a", 3.3, 0.0, "holding"), RobotReport("b", 3.3, 0.0, "holding")])
>>> d["a"].limit, round(d["b"].limit, 2)   # a has priority (tie: listed first); b holds
(10.0, 3.3)

Longer than 600 lines: the grant rules above (sections, priorities, precedences, convoys and
following, trails, obstacles, failures) are one decision per robot and read best together.
"""

from __future__ import annotations

import heapq
import logging
import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

from .arbiter_values import (Decision, ObstacleState, Policy, RobotMode, RobotReport,
                             RobotState, RuntimeEvent)
from .coordination import Coordination, UnknownRobot
from ._trails import trail_limit
from ._arbiter_changes import ArbiterChanges, ReplanRefused
from ._arbiter_steps import ArbiterSteps
from .errors import InputError
from .limits import check_finite, check_range
from .types import RegionKind, RobotId

__all__ = ["Arbiter", "RobotReport", "Decision", "ObstacleState", "RobotMode", "Policy",
           "RuntimeEvent", "RobotState", "ReplanRefused"]

log = logging.getLogger(__name__)
_EPS = 1e-9


@dataclass
class _Robot:
    id: RobotId
    index: int
    length: float
    s: float = 0.0
    speed: float = 0.0
    mode: RobotMode = RobotMode.STOPPED
    t: float = -math.inf
    next_sec: int = 0                  # index of the first section not yet left
    granted: set = field(default_factory=set)   # section ids granted, not yet left
    owned: set = field(default_factory=set)     # region ids owned
    waiting_since: float | None = None
    failed: bool = False
    elsewhere: frozenset = frozenset()  # sections another shard granted it (its report says)


class Arbiter(ArbiterSteps, ArbiterChanges):
    """Grants critical sections; one object, fed robots' progress, answering with limits.

    Parameters
    ----------
    coord : the :class:`~cpad.builder.Coordination` to execute
    policy : ``"cpad"`` (default), or the baselines ``"fixed"`` and ``"none"``
    grant_horizon : [s] a robot is granted its next section once within its stopping distance
        plus this many seconds of travel of the hold point
    safe_time : [s] a higher-priority robot within its stopping distance plus this many seconds of
        a region is "approaching" it
    report_timeout : [s] a robot silent for longer is marked failed
    incremental : decide again only the robots whose decision may have changed (see
        :meth:`step`); False decides every robot at every update (the specification the
        incremental decisions are tested against)
    decides : the section ids this arbiter decides (a shard, :mod:`cpad.fleet.shards`); None:
        all. At a section another shard decides, a robot's decision here stops looking
        further unless the robot holds that section (:meth:`hold_elsewhere`)
    """

    def __init__(self, coord: Coordination, *, policy: Policy | str = Policy.CPAD,
                 grant_horizon: float = 1.0, safe_time: float = 2.0,
                 report_timeout: float = math.inf, obstacle_clearance: float = 1.0,
                 incremental: bool = True, decides: Iterable[int] | None = None):
        for name, v in (("grant_horizon", grant_horizon), ("safe_time", safe_time),
                        ("obstacle_clearance", obstacle_clearance)):
            check_range(v, f"Arbiter: {name}", 0.0)
        if not (isinstance(report_timeout, (int, float)) and report_timeout > 0):
            raise InputError(f"Arbiter: report_timeout must be a positive number of seconds "
                             f"(inf: never), got {report_timeout!r}")
        try:
            policy = Policy(policy)
        except ValueError:
            raise InputError(f"Arbiter: policy {policy!r} is not one of "
                             f"{[p.value for p in Policy]}") from None
        self.coord = coord
        self.policy = policy
        self.grant_horizon = grant_horizon
        self.safe_time = safe_time
        self.report_timeout = report_timeout
        self.obstacle_clearance = obstacle_clearance
        self.incremental = bool(incremental)
        self.decides = None if decides is None else frozenset(decides)
        self.events: list[RuntimeEvent] = []
        self.obstacles: dict[RobotId, ObstacleState] = {}
        self.t = 0.0
        self._robots: dict[RobotId, _Robot] = {}
        for k, r in enumerate(coord.paths):
            self._robots[r] = _Robot(r, k, coord.paths[r].length)
        self.owner: dict[int, set] = {}
        # Incremental decisions (see step): the latest decision of each robot, the robots
        # whose decision may have changed since, and who reads whose state.
        self.decisions: dict[RobotId, Decision] = {}
        self._dirty: set = set()
        self._all_dirty = True
        self._blocked: set = set()      # robots whose latest decision waits before a section
        self._silent: list = []         # heap of (report time, robot) for report_timeout
        self._reindex()
        for rid, who in coord.initial_owner.items():
            self._take(who, rid)
        self._leader: dict[tuple[int, RobotId], RobotId] = {}  # (region, follower) -> leader
        self._paused: dict[RobotId, float | None] = {}  # operator's pauses -> where it stops
        for rid, who in coord.initial_convoy.items():
            (leader,) = self.owner.get(rid, set()) - {who} or {None}
            self._take(who, rid)
            if leader is not None:
                self._leader[(rid, who)] = leader
        for r in self._robots.values():
            secs = self._sections[r.id]
            if secs and secs[0].span.lo <= _EPS and secs[0].hold_s <= _EPS:
                if secs[0].id in self._foreign:
                    r.elsewhere = frozenset({secs[0].id})   # its shard grants it
                else:
                    r.granted.add(secs[0].id)
            self._silent.append((r.t, r.index, r.id))    # never reported: due from the start
        heapq.heapify(self._silent)

    # -- structure -------------------------------------------------------------------------
    def _reindex(self) -> None:
        c = self.coord
        self.priority: dict[int, RobotId] = dict(getattr(self, "priority", {}))
        for k, w in c.priority.items():
            self.priority.setdefault(k, w)
        self._regions = {r.id: r for r in c.regions}
        self.priority = {k: w for k, w in self.priority.items() if k in self._regions}
        self._sections = {r: list(c.sections_of(r)) for r in c.paths}
        self._iv = {}
        for reg in c.regions:
            self._iv[(reg.id, reg.a)] = (reg.on_a.lo, reg.on_a.hi)
            self._iv[(reg.id, reg.b)] = (reg.on_b.lo, reg.on_b.hi)
        self._hard: dict[RobotId, list] = {}
        for h in (*c.hard, *c.forced):
            self._hard.setdefault(h.after, []).append(h)
        self._convoy = {}
        for cv in c.convoys:
            self._convoy[(cv.leader, cv.follower)] = cv
        self._pairs_with_convoy = {frozenset((cv.leader, cv.follower)) for cv in c.convoys}
        self._blocking = {r for p in c.problems if p.blocking for r in p.robots}
        self._trailed = c.trailed_regions
        self._trailed_secs = {sec.id for secs in self._sections.values() for sec in secs
                              if self._trailed and self._trailed.issuperset(sec.regions)}
        all_sids = {sec.id for secs in self._sections.values() for sec in secs}
        self._foreign = frozenset() if self.decides is None else frozenset(all_sids - self.decides)
        mine = None if self.decides is None else {
            rid for secs in self._sections.values() for sec in secs if sec.id in self.decides
            for rid in sec.regions}
        self._trails: dict[RobotId, list] = {}
        for tr in c.trails:
            if mine is None or tr.region in mine:     # a shard keeps the trails it decides
                self._trails.setdefault(tr.robot, []).append(tr)
        self._index_readers()

    # -- ownership -------------------------------------------------------------------------
    def _take(self, robot: RobotId, rid: int) -> None:
        self.owner.setdefault(rid, set()).add(robot)
        self._robots[robot].owned.add(rid)
        self._touch(robot)

    def _release(self, robot: RobotId, rid: int, t: float | None = None) -> None:
        self._drop(robot, rid)
        self.events.append(RuntimeEvent(self.t if t is None else t, robot, "release", region=rid))

    def _drop(self, robot: RobotId, rid: int) -> None:
        self._touch(robot)    # before: who shares the region with it is still to be seen
        if self._leader:
            for key in [k for k, v in self._leader.items()
                        if k[0] == rid and robot in (k[1], v)]:
                del self._leader[key]
        holders = self.owner.get(rid)
        if holders is not None:
            holders.discard(robot)
            if not holders:
                del self.owner[rid]
        self._robots[robot].owned.discard(rid)

    def inside(self, robot: RobotId, rid: int) -> bool:
        """Whether ``robot`` is inside region ``rid`` (strictly within its interval)."""
        lo, hi = self._iv[(rid, robot)]
        s = self._robots[robot].s
        return lo + _EPS < s < hi - _EPS

    def _robot(self, robot: RobotId, what: str) -> _Robot:
        r = self._robots.get(robot)
        if r is None:
            raise UnknownRobot(f"{what}: unknown robot {robot!r}")
        return r

    def state(self, robot: RobotId) -> RobotState:
        """What the arbiter knows of ``robot`` now (a snapshot)."""
        r = self._robot(robot, "state")
        leaders = frozenset((rid, L) for (rid, f), L in self._leader.items() if f == r.id)
        return RobotState(r.id, r.s, r.speed, r.mode, r.t, r.next_sec, frozenset(r.granted),
                          frozenset(r.owned), r.waiting_since, r.failed, leaders)

    def trail_bound(self, robot: RobotId) -> float:
        """[m] how far ``robot`` may go on its trails now, from its leaders' last known
        progress (the path's length without trails): what a decision says before any
        decision is made (a leader's progress only grows, so it stays safe)."""
        r = self._robot(robot, "trail_bound")
        out = r.length
        for tr in self._trails.get(robot, ()):
            out = min(out, max(r.s, trail_limit(tr, self._robots[tr.leader].s)))
        return out

    def hold_elsewhere(self, robot: RobotId, sections: Iterable[int]) -> None:
        """The sections of ``robot`` that other shards granted it (what its report lists as
        held, of the sections this arbiter does not decide)."""
        r = self._robot(robot, "hold_elsewhere")
        held = frozenset(sections) & self._foreign
        if held != r.elsewhere:
            r.elsewhere = held
            self._touch(robot)

    def granted(self, robot: RobotId) -> frozenset:
        """The sections granted to ``robot`` that it has not left (cheaper than
        :meth:`state` when that is all one needs)."""
        return frozenset(self._robot(robot, "granted").granted)

    def set_state(self, states: Iterable[RobotState],
                  priority: Mapping[int, RobotId] | None = None) -> None:
        """Install robots' states wholesale (ownership of regions follows ``owned``) and,
        optionally, region priorities: for model checking (:mod:`cpad.verify`) and tests. The
        events are cleared. Robots not named keep their state."""
        states = list(states)
        for st in states:
            r = self._robot(st.id, "set_state")
            check_range(st.s, f"set_state: {st.id!r} s", 0.0, r.length)
            unknown = set(st.owned) - set(self._regions)
            if unknown:
                raise InputError(f"set_state: {st.id!r} owns unknown regions {sorted(unknown)}")
        for k, w in (priority or {}).items():
            if k not in self._regions or w not in (self._regions[k].a, self._regions[k].b):
                raise InputError(f"set_state: priority[{k!r}] = {w!r} is not a robot of a region")
        self.events.clear()
        self._all_dirty = True
        if priority:
            self.priority.update(priority)
        for st in states:
            r = self._robots[st.id]
            for rid in list(r.owned):
                self._drop(r.id, rid)
            r.s, r.speed, r.mode, r.t = float(st.s), float(st.speed), RobotMode(st.mode), st.t
            r.next_sec, r.granted = st.next_section, set(st.granted)
            r.waiting_since, r.failed = st.waiting_since, st.failed
            heapq.heappush(self._silent, (r.t, r.index, r.id))
            for rid in st.owned:
                self._take(r.id, rid)
        for st in states:  # who follows whom where both hold the region
            for rid, leader in st.leaders:
                if {st.id, leader} <= self.owner.get(rid, set()):
                    self._leader[(rid, st.id)] = leader

    def interval(self, region: int, robot: RobotId) -> tuple[float, float]:
        """``(lo, hi)`` [m]: where region ``region`` lies on ``robot``'s path."""
        try:
            return self._iv[(region, robot)]
        except KeyError:
            raise UnknownRobot(f"interval: {robot!r} has no region {region!r}") from None

    def follows(self, follower: RobotId, leader: RobotId) -> bool:
        """Whether ``follower`` may share same-direction regions behind ``leader`` (a convoy)."""
        return (leader, follower) in self._convoy

    def leader_of(self, robot: RobotId, region: int) -> RobotId | None:
        """The robot that ``robot`` follows in ``region`` now (both hold it: a convoy, or
        following in a same-direction region), or None."""
        leader = self._leader.get((region, robot))
        if leader is None:  # shared outside a grant (a restart, a change of layout)
            holders = self.owner.get(region, ())
            if robot in holders and len(holders) == 2:
                (other,) = set(holders) - {robot}
                if (other, robot) in self._convoy:
                    leader = other
        return leader if leader in self.owner.get(region, ()) else None

    def _share_gap(self, leader: RobotId, follower: RobotId, reg) -> float | None:
        """The gap [m] ``follower`` keeps behind ``leader`` in ``reg`` if it may follow it there:
        a convoy's gap, or, with following on (``Coordination.follow``), the coordination's
        ``follow_gap`` plus the follower's stopping distance; None: the region is exclusive."""
        if reg.kind is not RegionKind.SAME_DIRECTION or reg.obstacle:
            return None
        cv = self._convoy.get((leader, follower))
        if cv is not None:
            return cv.gap
        if self.coord.follow and frozenset((leader, follower)) not in self._pairs_with_convoy:
            return self.coord.follow_gap + self.coord.stopping_distance[follower]
        return None

    def can_enter(self, robot: RobotId, section: int) -> tuple[bool, str, bool]:
        """Whether ``robot`` may enter its section ``section`` now: (ok, why not, whether the
        wait calls for a replan). Changes nothing."""
        r = self._robot(robot, "can_enter")
        return self._can_enter(r, self._section(r, section))

    def try_grant(self, robot: RobotId, section: int) -> bool:
        """Grant ``robot`` its section ``section`` if it may enter now (as :meth:`update` would
        at its hold point); returns whether it was granted."""
        r = self._robot(robot, "try_grant")
        sec = self._section(r, section)
        if not self._can_enter(r, sec)[0]:
            return False
        self._grant(r, sec)
        return True

    def _section(self, r: _Robot, sid: int):
        sec = next((x for x in self._sections[r.id] if x.id == sid), None)
        if sec is None:
            raise InputError(f"robot {r.id!r} has no section {sid!r}")
        return sec

    def progress(self, robot: RobotId) -> float:
        """The robot's last reported arc length [m]."""
        return self._robots[robot].s

    @property
    def regions(self) -> dict:
        """The current regions by id (they change when a robot replans)."""
        return self._regions

    # -- the update ------------------------------------------------------------------------
    def update(self, t: float, reports: Iterable[RobotReport] = (),
               obstacles: Mapping[RobotId, ObstacleState | Iterable[ObstacleState]] | None = None
               ) -> dict[RobotId, Decision]:
        """Take reports (any subset of robots) and obstacle states (one or several per virtual
        path; ``None`` keeps the last ones); return every robot's decision.

        A time that is not finite or goes backwards, a report from an unknown robot, a
        progress off the robot's path, or an obstacle state that is not finite raises
        :class:`~cpad.InputError`, and the arbiter is left as it was."""
        self.step(t, reports, obstacles)
        return dict(self.decisions)

    #: [m] how far past either end of its path a reported progress may lie (rounding)
    progress_slack = 1e-3

    def report(self, rep: RobotReport) -> None:
        """Take one robot's report (checked as in :meth:`update`)."""
        rep, row = self._check_report(rep)
        self._apply_report(rep, *row)

    def _check_report(self, rep: Any) -> tuple:
        if type(rep) is not RobotReport and not isinstance(rep, RobotReport):
            raise InputError(f"report: expected a RobotReport, got {rep!r}")
        r = self._robots.get(rep.robot)
        if r is None:
            raise UnknownRobot(f"report from unknown robot {rep.robot!r}")
        s, v, mode, t = rep.s, rep.speed, rep.mode, rep.t
        # the common case in a few comparisons (NaN fails them); the checks name what is wrong
        if not (type(s) is float and type(v) is float
                and -self.progress_slack <= s <= r.length + self.progress_slack
                and -math.inf < v < math.inf):
            who = f"report from {rep.robot!r}"
            s = check_range(s, f"{who}: s", -self.progress_slack,
                            r.length + self.progress_slack)
            v = check_finite(v, f"{who}: speed")
        if type(mode) is not RobotMode:
            try:
                mode = RobotMode(mode)
            except ValueError:
                raise InputError(f"report from {rep.robot!r}: mode {mode!r} is not one of "
                                 f"{[m.value for m in RobotMode]}") from None
        if t is not None:
            t = check_finite(t, f"report from {rep.robot!r}: t")
        return rep, (r, s if s > 0.0 else 0.0, v, mode, t)

    def _check_obstacles(self, obstacles: Any) -> dict:
        if not isinstance(obstacles, Mapping):
            raise InputError(f"update: obstacles must be a mapping, got {type(obstacles).__name__}")
        out = {}
        for o, states in obstacles.items():
            # states of an obstacle path not (or no longer) here are kept but never read: a
            # path may be removed while its last states are on their way
            if isinstance(states, ObstacleState):
                rows = (states,)
            elif isinstance(states, (list, tuple)):
                rows = tuple(states)
            else:
                raise InputError(f"update: obstacles[{o!r}] must be an ObstacleState or a "
                                 f"list of them, got {states!r}")
            for st in rows:
                if not isinstance(st, ObstacleState):
                    raise InputError(f"update: obstacles[{o!r}]: expected ObstacleState, got {st!r}")
                if st.s is not None:
                    check_finite(st.s, f"update: obstacles[{o!r}].s")
                check_finite(st.speed, f"update: obstacles[{o!r}].speed")
            out[o] = states
        return out

    def _apply_report(self, rep: RobotReport, r: _Robot, s: float, v: float, mode: RobotMode,
                      t: float | None) -> None:
        r.t = self.t if t is None else t
        if self.report_timeout < math.inf:
            heapq.heappush(self._silent, (r.t, r.index, r.id))
        s_was, mode_was = r.s, r.mode
        if r.failed and mode is not RobotMode.FAILED:
            r.failed = False
            self.events.append(RuntimeEvent(self.t, r.id, "recovered"))
        r.s = min(max(s, r.s if mode is not RobotMode.FAILED else s), r.length)
        r.speed = max(0.0, v)
        r.mode = mode
        if mode is RobotMode.FAILED and not r.failed:
            self._fail(r, "reported a fault")
        if r.s != s_was or r.mode is not mode_was:
            self._touch(r.id)
        else:
            self._dirty.add(r.id)
        # Release what it has left. A region that reaches its goal is kept: it parks there.
        for rid in list(r.owned):
            if self._passed(r, rid) and not r.failed:
                self._release(r.id, rid, r.t)  # when the report said it had left
        secs = self._sections[r.id]
        while r.next_sec < len(secs) and r.s >= secs[r.next_sec].span.hi - _EPS \
                and secs[r.next_sec].span.hi < r.length - _EPS:
            r.granted.discard(secs[r.next_sec].id)
            r.next_sec += 1

    def _fail(self, r: _Robot, why: str) -> None:
        self._touch(r.id)
        r.failed = True
        r.mode = RobotMode.FAILED
        r.waiting_since = None
        # It may be anywhere it could reach: keep what it owns and block the regions ahead of it
        # within its stopping distance (it might still be rolling).
        reach = r.s + self.coord.stopping_distance[r.id] + r.speed * 1.0
        for reg in self.coord.regions_of(r.id):
            lo, hi = self._iv[(reg.id, r.id)]
            if lo < reach and hi > r.s:
                self._take(r.id, reg.id)
        self.events.append(RuntimeEvent(self.t, r.id, "failed", detail=why))

    # -- decisions -------------------------------------------------------------------------
    def _decide(self, r: _Robot) -> Decision:
        if r.failed:
            return Decision(r.id, r.s, None, "failed", False)
        secs = self._sections[r.id]
        limit = r.length
        k = r.next_sec
        reason, held, replan = "", None, False
        foreign = self._foreign
        while k < len(secs):
            sec = secs[k]
            if sec.id in r.granted or sec.id in self._trailed_secs:
                k += 1
                continue
            if foreign and sec.id in foreign:
                if sec.id in r.elsewhere:
                    k += 1
                    continue
                break      # another shard decides it (and its limit holds the robot there)
            if self.policy is Policy.UNCOORDINATED:
                k += 1
                continue
            lookahead = (self.coord.stopping_distance[r.id]
                         + max(r.speed, 0.0) * self.grant_horizon + 0.05)
            if sec.hold_s - r.s > lookahead:
                limit, held, reason = sec.hold_s, sec.id, "approaching"
                break
            if r.id in self._paused:  # an operator's pause: granted nothing, as if denied
                limit, held, reason = max(sec.hold_s, min(r.s, sec.span.lo)), sec.id, "paused"
                break
            ok, why, rep = self._can_enter(r, sec)
            if ok:
                self._grant(r, sec)
                k += 1
                continue
            limit, held, reason, replan = max(sec.hold_s, min(r.s, sec.span.lo)), sec.id, why, rep
            break
        if r.id in self._paused:
            limit, held, reason = self._pause_limit(r, limit, held, reason)
        limit = self._convoy_limit(r, limit)
        trail = self._trail_limit(r, limit) if r.id in self._trails else None
        if trail is not None:
            limit, trail = trail
            held, reason = None, f"trail: behind {trail.leader} in region {trail.region}"
            replan = replan or self._robots[trail.leader].failed
        waiting = ((held is not None or trail is not None) and r.s >= limit - 0.05
                   and reason != "approaching")
        if waiting and r.waiting_since is None:
            r.waiting_since = self.t
            self.events.append(RuntimeEvent(self.t, r.id, "hold", section=held, detail=reason))
        elif not waiting:
            r.waiting_since = None
        if r.id in self._blocking:
            replan = True
        return Decision(r.id, limit, held, reason, replan)

    def _grant(self, r: _Robot, sec) -> None:
        r.granted.add(sec.id)
        r.waiting_since = None
        for rid in sec.regions:
            if rid in self._trailed:
                continue
            reg = self._regions[rid]
            other = reg.other(r.id)
            holders = self.owner.get(rid, set()) - {r.id}
            if holders:  # shared: it follows the robot inside (checked by _can_enter)
                (self._leader[(rid, r.id)],) = holders
            # Entering first against the region's priority is the swap; entering behind the
            # robot inside (a convoy, following) goes second and swaps nothing.
            elif not reg.obstacle and self.priority.get(rid) == other:
                self.priority[rid] = r.id
                if self._robots[other].s < self._iv[(rid, other)][1] - _EPS:
                    # the other still has to pass: the pair's priority is reversed (the swap)
                    self.events.append(RuntimeEvent(self.t, r.id, "swap", region=rid, other=other))
            self._take(r.id, rid)
        self.events.append(RuntimeEvent(self.t, r.id, "grant", section=sec.id,
                                        detail=",".join(map(str, sec.regions))))

    def _can_enter(self, r: _Robot, sec) -> tuple[bool, str, bool]:
        for h in self._hard.get(r.id, ()):
            if h.region in sec.regions:
                b = self._robots[h.before]
                if b.s < h.s - _EPS:
                    return False, f"hard: {h.before} to pass s={h.s:.2f}", b.failed
        for rid in sec.regions:
            reg = self._regions[rid]
            other = reg.other(r.id)
            if rid in self._trailed:
                continue
            if reg.obstacle:
                if self._obstacle_blocks(r, reg):
                    return False, f"obstacle {other}", False
                continue
            o = self._robots[other]
            holders = self.owner.get(rid, set()) - {r.id}
            if holders:
                if not self._convoy_share(r, reg, holders):
                    return False, f"owned by {other}", o.failed
                continue
            if self.policy is Policy.FIXED:
                if self.priority[rid] == other and o.s < self._iv[(rid, other)][1] - _EPS:
                    return False, f"fixed priority: {other} first", o.failed
                continue
            if self.priority.get(rid) == other and self._approaching(o, rid):
                return False, f"priority: {other} approaching", False
        return True, "", False

    def _approaching(self, o: _Robot, rid: int) -> bool:
        if o.mode is not RobotMode.MOVING or o.failed:
            return False
        lo, _ = self._iv[(rid, o.id)]
        d = lo - o.s
        if d < -_EPS:
            return False
        safe = self.coord.stopping_distance[o.id] + self.coord.speeds[o.id] * self.safe_time
        return d <= safe

    def _convoy_share(self, r: _Robot, reg, holders: set) -> bool:
        """Whether ``r`` may enter ``reg`` behind the one robot holding it: the holder is
        inside it already, and ``r`` may follow it there (a convoy, or following on). ``r``,
        at its hold point, holds no region, so nobody follows it: following never closes a
        cycle of robots each waiting behind the next."""
        if len(holders) != 1:
            return False
        (leader,) = holders
        if self._share_gap(leader, r.id, reg) is None:
            return False
        lo, _ = self._iv[(reg.id, leader)]
        return self._robots[leader].s >= lo

    def _convoy_limit(self, r: _Robot, limit: float) -> float:
        """A follower sharing a region with its leader keeps the gap behind it."""
        if not r.owned or not (self._leader or self._convoy):
            return limit
        for rid in r.owned:
            leader = self.leader_of(r.id, rid)
            if leader is not None:
                gap = self._share_gap(leader, r.id, self._regions[rid])
                if gap is None:
                    continue
                L = self._robots[leader]
                hi_l = self._iv[(rid, leader)][1]
                if L.s >= hi_l - _EPS and hi_l < L.length - _EPS:
                    continue  # the leader has left (a leader parked at its goal still counts)
                pos = self.coord.paths[leader].point_at(L.s)
                lo, hi = self._iv[(rid, r.id)]
                R = (self.coord.footprints[leader].radius + self.coord.footprints[r.id].radius
                     + self.coord.margin)
                s_proj = self.coord.paths[r.id].project(pos, s_min=max(0.0, lo - R),
                                                        s_max=min(r.length, hi + R))
                rr = self.coord.footprints[leader].radius + self.coord.footprints[r.id].radius
                limit = min(limit, max(r.s, s_proj - rr - gap))
        return limit

    def _trail_limit(self, r: _Robot, limit: float):
        """(The lowest bound of ``r``'s trails, the trail) where it is below ``limit``, or None."""
        out = None
        for tr in self._trails[r.id]:
            b = trail_limit(tr, self._robots[tr.leader].s)
            if b < limit:
                limit = max(r.s, b)
                out = (limit, tr)
        return out

    def _obstacle_blocks(self, r: _Robot, reg) -> bool:
        """Whether an obstacle on the virtual path is in the region or reaches it before the
        robot has cleared it (plus ``obstacle_clearance`` seconds)."""
        states = self.obstacles.get(reg.b)
        if states is None:
            return False
        if isinstance(states, ObstacleState):
            states = (states,)
        lo, hi = reg.on_b.lo, reg.on_b.hi
        _, hi_r = self._iv[(reg.id, r.id)]
        v = max(self.coord.speeds[r.id], 1e-3)
        t_clear = (hi_r - r.s) / v + self.obstacle_clearance
        for st in states:
            s = st.s
            if s is None:
                continue
            if lo - _EPS <= s <= hi + _EPS:
                return True
            if st.speed > 0 and s < lo and (lo - s) / st.speed < t_clear:
                return True
            if st.speed < 0 and s > hi and (s - hi) / -st.speed < t_clear:
                return True
        return False
