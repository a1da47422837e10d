"""The coordination record: :class:`Coordination`, what :func:`cpad.build` returns.

A mutable record of regions, critical sections, checkpoints, priorities and mission plans,
serialised to and from JSON, and updated in place when a robot replans or moving obstacles come
and go. The build pipeline that fills it lives in :mod:`cpad.builder`; the errors of both live
here.

>>> import cpad
>>> c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]}, 0.5)
>>> d = cpad.Coordination.from_json(c.to_json())
>>> [r.kind.value for r in d.regions], d.region_index().by_robot["b"][0].id
(['crossing'], 0)
"""

from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, NamedTuple

from .errors import InputError, NotFound
from .geometry import Footprint, Path
from .limits import check_finite
from .types import (Checkpoint, ConflictRegion, Convoy, CriticalSection, HardPrecedence, Trail,
                    MissionPlan, ObstaclePath, Problem, RegionKind, RobotId)

__all__ = ["Coordination", "RegionIndex", "PrecedenceError", "HardCycleError", "ConvoyError",
           "UnknownRobot", "CoordinationFormatError"]

log = logging.getLogger(__name__)


def _B():
    """The build pipeline (imported on use: it imports this module)."""
    from . import builder
    return builder


class PrecedenceError(InputError):
    """A hard precedence that cannot mean anything: a robot before itself, an unknown robot,
    two robots that share no region, or one that contradicts a convoy."""


class HardCycleError(PrecedenceError):
    """Hard precedences that form a cycle with path order: no execution can satisfy them.
    ``cycle``: the precedences on the cycle (each names ``before``, ``after`` and ``region``)."""

    cycle: list = []


class ConvoyError(InputError):
    """A convoy the runtime could not execute without a deadlock: a robot following itself,
    two convoys on one pair, convoys in a cycle, or robots whose paths never run together in
    the same direction."""


class UnknownRobot(InputError, NotFound):
    """A robot (or obstacle) id the coordination does not have; also a :class:`KeyError`."""


class CoordinationFormatError(InputError):
    """A coordination document (JSON) that is not one: its message names the key and value."""


class RegionIndex(NamedTuple):
    """Lookups over a coordination's regions and sections (see :meth:`Coordination.region_index`)."""

    by_id: dict        # region id -> ConflictRegion
    by_robot: dict     # robot (or obstacle) id -> its regions, by where they start on its path
    sections: dict     # section id -> CriticalSection


def _first(pair: tuple):
    return pair[0]


@dataclass(eq=False)
class Coordination:
    """The CPAD: regions, critical sections, checkpoints, priorities and mission plans.

    ``priority[region_id]`` is the robot (or obstacle) with right of way through that region.
    ``problems`` lists what fixed paths cannot coordinate; ``blocking`` problems make
    :attr:`feasible` false and should go to replanning.
    """

    paths: dict[RobotId, Path]
    footprints: dict[RobotId, Footprint]
    speeds: dict[RobotId, float]
    stopping_distance: dict[RobotId, float]
    margin: float
    regions: list[ConflictRegion]
    sections: dict[RobotId, list[CriticalSection]]
    checkpoints: list[Checkpoint]
    priority: dict[int, RobotId]
    hard: list[HardPrecedence]           # resolved: one per region, with s set
    convoys: list[Convoy]
    obstacles: dict[RobotId, ObstaclePath]
    problems: list[Problem]
    plans: dict[RobotId, MissionPlan]
    forced: list[HardPrecedence] = field(default_factory=list)  # from goals parked in regions
    initial_owner: dict[int, RobotId] = field(default_factory=dict)  # starts inside regions
    initial_convoy: dict[int, RobotId] = field(default_factory=dict)  # followers sharing them
    follow: bool = False                 # same-direction regions shared in path order
    follow_gap: float = 1.0              # [m] kept behind a leader (plus the stopping distance)
    plan_order: bool = False             # plan-ordered sections acquired in steps (builder)
    trails: list[Trail] = field(default_factory=list)  # regions passed behind a leader
    removed_id_floor: int = -1           # the largest region id ever removed (ids never reused)
    given_hard: tuple = ()               # the hard precedences as the caller gave them
    _user_priorities: Any = None
    segment_index: Any = None            # the builder's spatial index over the segments
    _cache: Any = None
    _convoy_lookup: Any = None           # (the convoys list it was made from, its length, dict)

    # -- queries ---------------------------------------------------------------------------
    @property
    def robots(self) -> list[RobotId]:
        return list(self.paths)

    @property
    def feasible(self) -> bool:
        return not any(p.blocking for p in self.problems)

    def region(self, rid: int) -> ConflictRegion:
        try:
            return self.region_index().by_id[rid]
        except KeyError:
            raise NotFound(f"no region {rid!r}") from None

    def regions_of(self, robot: RobotId) -> list[ConflictRegion]:
        """Regions on ``robot``'s path (or an obstacle's), by where they start on it."""
        return list(self.region_index().by_robot.get(robot, ()))

    def sections_of(self, robot: RobotId) -> list[CriticalSection]:
        return self.sections.get(robot, [])

    def section(self, sid: int) -> CriticalSection:
        try:
            return self.region_index().sections[sid]
        except KeyError:
            raise NotFound(f"no critical section {sid}") from None

    def forget_lookups(self) -> None:
        """Drop the cached :meth:`region_index` after regions or sections changed (the builder
        calls it; the next lookup rebuilds it)."""
        self._cache = None
        self._convoy_lookup = None

    def region_index(self) -> RegionIndex:
        """Regions by id, regions by robot in path order and sections by id; cached until the
        coordination changes (treat the dicts as read-only)."""
        if self._cache is None:
            by_id = {r.id: r for r in self.regions}
            keyed: dict[RobotId, list[tuple[float, ConflictRegion]]] = {}
            for r in self.regions:
                keyed.setdefault(r.a, []).append((r.on_a.lo, r))
                keyed.setdefault(r.b, []).append((r.on_b.lo, r))
            by_robot: dict[RobotId, list[ConflictRegion]] = {}
            for who, regs in keyed.items():
                regs.sort(key=_first)   # stable: regions starting together keep their order
                by_robot[who] = [r for _, r in regs]
            secs = {s.id: s for v in self.sections.values() for s in v}
            self._cache = RegionIndex(by_id, by_robot, secs)
        return self._cache


    def hard_for(self, robot: RobotId) -> list[HardPrecedence]:
        """Resolved hard precedences (user and forced) that hold ``robot`` back."""
        return [h for h in (*self.hard, *self.forced) if h.after == robot]

    def may_share(self, rid: int) -> bool:
        """Whether both robots of region ``rid`` may be inside it at once (one following the
        other): a same-direction region of a convoy, or any same-direction region between
        robots with :attr:`follow` on. Head-on, crossing and obstacle regions are exclusive."""
        reg = self.region(rid)
        if self.trails and rid in self.trailed_regions:
            return True
        if reg.kind is not RegionKind.SAME_DIRECTION or reg.obstacle:
            return False
        return self.follow or self.convoy(reg.a, reg.b) is not None

    @property
    def trailed_regions(self) -> frozenset[int]:
        """Regions passed as a :class:`~cpad.types.Trail` says (not exclusive)."""
        key = (id(self.trails), len(self.trails))
        got = self.__dict__.get("_trailed")
        if got is None or got[0] != key:
            got = self.__dict__["_trailed"] = (key, frozenset(t.region for t in self.trails))
        return got[1]

    def convoy(self, a: RobotId, b: RobotId) -> Convoy | None:
        """The convoy of robots ``a`` and ``b`` (either order), or None: a dict lookup, made
        again whenever ``convoys`` is rebound or grows or shrinks (after editing an item in
        place, call :meth:`forget_lookups`)."""
        if not self.convoys:
            return None
        look = self._convoy_lookup
        if look is None or look[0] is not self.convoys or look[1] != len(self.convoys):
            pairs: dict = {}
            for c in self.convoys:      # the first convoy given for a pair, as a scan finds it
                pairs.setdefault((c.leader, c.follower), c)
                pairs.setdefault((c.follower, c.leader), c)
            look = self._convoy_lookup = (self.convoys, len(self.convoys), pairs)
        return look[2].get((a, b))

    def summary(self) -> str:
        kinds = {}
        for r in self.regions:
            kinds[r.kind.value] = kinds.get(r.kind.value, 0) + 1
        return (f"{len(self.paths)} robots, {len(self.regions)} regions {kinds}, "
                f"{len(self.checkpoints)} checkpoints, {len(self.problems)} problems")

    # -- serialisation ---------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": 1,
            "margin": self.margin,
            "robots": {str(r): {"path": p.to_list(), "radius": self.footprints[r].radius,
                                "speed": self.speeds[r],
                                "stopping_distance": self.stopping_distance[r]}
                       for r, p in self.paths.items()},
            "obstacles": {str(o): op.to_dict() for o, op in self.obstacles.items()},
            "regions": [r.to_dict() for r in self.regions],
            "sections": {str(r): [s.to_dict() for s in secs] for r, secs in self.sections.items()},
            "checkpoints": [c.to_dict() for c in self.checkpoints],
            "priority": {str(k): v for k, v in self.priority.items()},
            "hard": [h.to_dict() for h in self.hard],
            "forced": [h.to_dict() for h in self.forced],
            "convoys": [c.to_dict() for c in self.convoys],
            "problems": [p.to_dict() for p in self.problems],
            "initial_owner": {str(k): v for k, v in self.initial_owner.items()},
            "initial_convoy": {str(k): v for k, v in self.initial_convoy.items()},
            "plans": {str(r): p.to_dict() for r, p in self.plans.items()},
            "follow": self.follow,
            "follow_gap": self.follow_gap,
            **({"plan_order": True} if self.plan_order else {}),
            **({"trails": [t.to_dict() for t in self.trails]} if self.trails else {}),
        }

    def to_json(self, **kw: Any) -> str:
        return json.dumps(self.to_dict(), **kw)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Coordination":
        """The coordination a :meth:`to_dict` document describes, checked: a document of the
        wrong shape, with non-finite numbers, unknown robots or regions, intervals off the
        paths, regions no section guards, hold points inside regions or precedences in a cycle
        raises :class:`CoordinationFormatError` (or :class:`HardCycleError`,
        :class:`ConvoyError`) naming the key and the value."""
        from ._document import coordination_from_document

        return coordination_from_document(cls, d)

    @classmethod
    def from_json(cls, text: str | bytes) -> "Coordination":
        """:meth:`from_dict` of a JSON text (at most ``cpad.limits.MAX_DOCUMENT_BYTES``)."""
        from ._document import load_json

        return cls.from_dict(load_json(text))

    # -- incremental update ----------------------------------------------------------------
    def snapshot(self) -> Callable[[], None]:
        """A callable that puts the coordination back exactly as it is now (same region ids,
        priorities, sections, checkpoints, problems and plans): for trying a
        :meth:`replace_path` and undoing it at no rebuild cost.

        Cheap because :meth:`replace_path` rebinds the lists and sets or pops dict entries, never
        mutating a region, section, checkpoint or plan value: a shallow copy of every field
        (and of the spatial index's set of replaced robots) is the whole state.
        """
        saved = {f.name: (dict(v) if isinstance(v, dict) else list(v) if isinstance(v, list) else v)
                 for f in dataclasses.fields(self) for v in (getattr(self, f.name),)}
        idx = self.segment_index
        stale = set(idx.stale) if idx is not None else None

        def restore() -> None:
            for name, v in saved.items():
                if isinstance(v, dict):
                    getattr(self, name).clear()
                    getattr(self, name).update(v)
                else:
                    setattr(self, name, list(v) if isinstance(v, list) else v)
            if stale is not None:
                idx.stale.clear()
                idx.stale.update(stale)
            self._cache = None
        return restore

    def replace_path(self, robot: RobotId, path: Path | Any, *,
                     progress: Mapping[RobotId, float] | None = None) -> "Coordination":
        """Swap ``robot``'s path and update the coordination in place, touching only the
        regions of that robot and the sections of the robots it shares regions with.

        ``progress`` (current arc length of each robot) makes the default priority of the new
        regions "who gets there first from now". Returns ``self``.
        """
        if robot not in self.paths:
            raise UnknownRobot(f"replace_path: unknown robot {robot!r}")
        path = path if isinstance(path, Path) else Path(path, name=f"paths[{robot!r}]")
        for who, s in (progress or {}).items():
            if who not in self.paths:
                raise UnknownRobot(f"replace_path: progress names unknown robot {who!r}")
            check_finite(s, f"replace_path: progress[{who!r}]")
        undo = self.snapshot()
        try:
            return self._replace_path(robot, path, progress)
        except BaseException:
            undo()  # a refused update changes nothing
            raise

    def _replace_path(self, robot: RobotId, path: Path, progress) -> "Coordination":
        old = [r for r in self.regions if robot in (r.a, r.b)]
        affected = {robot} | {r.other(robot) for r in old}
        self.paths[robot] = path
        if self.segment_index is None:                    # e.g. a coordination read from JSON
            self.segment_index = _B().make_index(self)
        idx = self.segment_index
        next_id = self._next_region_id()
        new_rows = _B().regions_for_owner(idx, self, robot, path)
        self.regions = [r for r in self.regions if robot not in (r.a, r.b)]
        self._forget(old)
        if self.trails:  # a trail follows the plan the old path was part of
            gone = {r.id for r in old}
            self.trails = [t for t in self.trails if t.region not in gone]
        new_regions = []
        for rid, (a, b, ia, ib, cos, obstacle) in enumerate(new_rows, start=next_id):
            reg = ConflictRegion(rid, a, b, ia, ib, _B().region_kind(cos), obstacle)
            new_regions.append(reg)
            affected.add(reg.other(robot))
        self.regions.extend(new_regions)
        self._cache = None
        prog = dict(progress or {})
        prog[robot] = 0.0
        _B().assign_priorities(self, new_regions, self._user_priorities, prog)
        affected -= set(self.obstacles)
        _B().finish(self, affected)
        return self

    def add_obstacles(self, obstacles: Mapping[RobotId, ObstaclePath], *,
                      remove: Iterable[RobotId] = ()) -> "Coordination":
        """Add moving obstacles' virtual paths (e.g. learned while the robots run) and update
        in place: their regions get top priority and OBSTACLE checkpoints on the robots whose
        paths they cross; only those robots' sections change. An id already present is
        replaced; the obstacles ``remove`` names go in the same update (as
        :meth:`remove_obstacles`, unknown ids raise KeyError). Returns ``self``."""
        new = _B().checked_obstacles(obstacles, self.paths)
        gone = [o for o in remove if o not in new]
        unknown = [o for o in gone if o not in self.obstacles]
        if unknown:
            raise UnknownRobot(f"remove: unknown obstacles {unknown!r}")
        undo = self.snapshot()
        try:
            return self._add_obstacles(new, gone)
        except BaseException:
            undo()  # a refused update changes nothing
            raise

    def _add_obstacles(self, new: dict, gone: list) -> "Coordination":
        affected = self._drop_obstacles(gone + [o for o in new if o in self.obstacles])
        self.obstacles.update(new)
        idx = self.segment_index = _B().make_index(self)
        next_id = self._next_region_id()
        new_regions = []
        for o, op in new.items():
            for a, b, ia, ib, cos, _ in _B().regions_for_owner(idx, self, o, op.path):
                new_regions.append(ConflictRegion(next_id, a, b, ia, ib, _B().region_kind(cos), True))
                next_id += 1
                affected.add(a)
        self.regions.extend(new_regions)
        self._cache = None
        _B().assign_priorities(self, new_regions, self._user_priorities, None)
        _B().finish(self, affected)
        return self

    def remove_obstacles(self, ids: Iterable[RobotId]) -> "Coordination":
        """Remove moving obstacles (their regions and checkpoints) and update in place, touching
        only the sections of the robots they crossed. Unknown ids raise KeyError. Returns
        ``self``."""
        return self.add_obstacles({}, remove=ids)

    def _drop_obstacles(self, ids: list) -> set:
        """Drop obstacles and their regions; returns the robots whose regions changed."""
        gone = set(ids)
        old = [r for r in self.regions if r.obstacle and r.b in gone]
        self.regions = [r for r in self.regions if not (r.obstacle and r.b in gone)]
        self._forget(old)
        for o in gone:
            del self.obstacles[o]
        self._cache = None
        return {r.a for r in old}

    def _forget(self, removed: list[ConflictRegion]) -> None:
        """The priorities and initial owners of removed regions go; their ids are not reused."""
        for r in removed:
            self.priority.pop(r.id, None)
            self.initial_owner.pop(r.id, None)
        self.removed_id_floor = max([self.removed_id_floor, *(r.id for r in removed)])

    def _next_region_id(self) -> int:
        """Region ids are never reused (a runtime keeps state by region id)."""
        return max(max((r.id for r in self.regions), default=-1), self.removed_id_floor) + 1


