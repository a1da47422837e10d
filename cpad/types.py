"""Shared value types of the coordination: regions, checkpoints, priorities, mission plans,
observations. All frozen; JSON-ready through ``to_dict`` / ``from_dict``."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any, Hashable, Sequence

import numpy as np

from .errors import InputError
from .geometry import Interval

__all__ = [
    "RobotId", "RegionKind", "ConflictRegion", "CheckpointKind", "Checkpoint",
    "CriticalSection", "HardPrecedence", "Convoy", "Trail", "ActionKind", "Action", "MissionPlan",
    "Observation", "Problem", "ProblemKind", "ObstaclePath",
]

RobotId = Hashable  # usually str; obstacles use ids of their own (see ConflictRegion.obstacle)


class RegionKind(str, Enum):
    """How the two paths meet: the angle between their directions inside the region."""

    CROSSING = "crossing"
    HEAD_ON = "head_on"
    SAME_DIRECTION = "same_direction"


@dataclass(frozen=True, slots=True)
class ConflictRegion:
    """Where robots ``a`` and ``b`` cannot both be: an arc-length interval on each path.

    ``b`` may be a moving obstacle (``obstacle=True``), whose virtual path has top priority.
    """

    id: int
    a: RobotId
    b: RobotId
    on_a: Interval  # [m] along a's path
    on_b: Interval  # [m] along b's path
    kind: RegionKind
    obstacle: bool = False

    def interval(self, robot: RobotId) -> Interval:
        if robot == self.a:
            return self.on_a
        if robot == self.b:
            return self.on_b
        raise KeyError(f"robot {robot!r} is not part of region {self.id}")

    def other(self, robot: RobotId) -> RobotId:
        if robot == self.a:
            return self.b
        if robot == self.b:
            return self.a
        raise KeyError(f"robot {robot!r} is not part of region {self.id}")

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "a": self.a, "b": self.b, "on_a": [self.on_a.lo, self.on_a.hi],
                "on_b": [self.on_b.lo, self.on_b.hi], "kind": self.kind.value,
                "obstacle": self.obstacle}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ConflictRegion":
        return cls(int(d["id"]), d["a"], d["b"], Interval(*d["on_a"]), Interval(*d["on_b"]),
                   RegionKind(d["kind"]), bool(d.get("obstacle", False)))


class CheckpointKind(str, Enum):
    SOFT = "soft"          # soft priority: may pass when the other is not near
    HARD = "hard"          # hard precedence: waits for a named event of another robot
    OBSTACLE = "obstacle"  # a moving obstacle's virtual path: top priority, never demoted
    HOLD = "hold"          # a plain hold point (e.g. convoy spacing)


@dataclass(frozen=True, slots=True)
class CriticalSection:
    """A stretch ``span`` of one robot's path, reserved all at once: one or more regions with
    no hold point between them. ``hold_s`` is where the robot waits before it [m].

    ``step``: a step of a plan-ordered section (``cpad.build(..., plan_order=True)``): its
    hold point lies inside the sections before it, so the robot waits there while it still owns
    their regions (every region involved is ordered by hard precedences, and the builder has
    checked that these waits close no cycle)."""

    id: int
    robot: RobotId
    span: Interval
    regions: tuple[int, ...]
    hold_s: float
    step: bool = False

    def to_dict(self) -> dict[str, Any]:
        d = {"id": self.id, "robot": self.robot, "span": [self.span.lo, self.span.hi],
             "regions": list(self.regions), "hold_s": self.hold_s}
        if self.step:
            d["step"] = True
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "CriticalSection":
        return cls(int(d["id"]), d["robot"], Interval(*d["span"]),
                   tuple(int(r) for r in d["regions"]), float(d["hold_s"]),
                   bool(d.get("step", False)))


@dataclass(frozen=True, slots=True)
class Checkpoint:
    """A hold point: ``robot`` may stop at ``s`` [m] before critical section ``section``."""

    robot: RobotId
    s: float
    section: int
    regions: tuple[int, ...]
    kind: CheckpointKind = CheckpointKind.SOFT

    def to_dict(self) -> dict[str, Any]:
        return {"robot": self.robot, "s": self.s, "section": self.section,
                "regions": list(self.regions), "kind": self.kind.value}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Checkpoint":
        return cls(d["robot"], float(d["s"]), int(d["section"]),
                   tuple(int(r) for r in d["regions"]), CheckpointKind(d["kind"]))


@dataclass(frozen=True, slots=True)
class HardPrecedence:
    """``after`` may enter its part of ``region`` only once ``before`` has passed ``s`` on its
    own path [m] (default: the end of its interval in the region, i.e. it has left it).

    The paper's Fig. 9 is ``HardPrecedence(before="A1", after="A2", region=k, s=<A1 inside>)``.
    """

    before: RobotId
    after: RobotId
    region: int | None = None  # None: every region the two share
    s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"before": self.before, "after": self.after, "region": self.region, "s": self.s}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "HardPrecedence":
        return cls(d["before"], d["after"], d.get("region"), d.get("s"))


@dataclass(frozen=True, slots=True)
class Trail:
    """``robot`` passes ``region`` behind ``leader``, kept off what the leader has still to
    drive there: while the leader's progress is at most ``leader_s[k]`` (and above
    ``leader_s[k - 1]``), ``robot``'s progress stays at most ``bound[k]`` [m]; past the last
    row it is free. The region is then not exclusive: both may be in it at once, as close as
    the geometry allows (``cpad._trails``; :func:`cpad.planning.from_timed_paths` builds them
    from a MAPF plan's order)."""

    robot: RobotId
    leader: RobotId
    region: int
    leader_s: tuple[float, ...]   # [m] increasing
    bound: tuple[float, ...]      # [m] non-decreasing, one per row

    def __post_init__(self) -> None:
        ls, b = self.leader_s, self.bound
        if len(ls) != len(b) or not ls:
            raise InputError(f"trail of {self.robot!r} behind {self.leader!r}: leader_s and "
                             f"bound must be non-empty and of one length, got {len(ls)} and "
                             f"{len(b)}")
        a_ls, a_b = np.asarray(ls, dtype=float), np.asarray(b, dtype=float)
        if not (np.isfinite(a_ls).all() and np.isfinite(a_b).all()):
            raise InputError(f"trail of {self.robot!r} behind {self.leader!r}: non-finite row")
        if (np.diff(a_ls) <= 0).any() or (np.diff(a_b) < 0).any():
            raise InputError(f"trail of {self.robot!r} behind {self.leader!r}: leader_s must "
                             f"increase and bound must not decrease")
        if self.robot == self.leader:
            raise InputError(f"trail: robot {self.robot!r} cannot trail itself")

    def to_dict(self) -> dict[str, Any]:
        return {"robot": self.robot, "leader": self.leader, "region": self.region,
                "leader_s": list(self.leader_s), "bound": list(self.bound)}


@dataclass(frozen=True, slots=True)
class Convoy:
    """``follower`` drives behind ``leader`` keeping at least ``gap`` [m] between footprints in
    same-direction regions they share (which may then be occupied by both at once)."""

    leader: RobotId
    follower: RobotId
    gap: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gap) and self.gap >= 0):
            raise InputError(f"convoy gap must be a non-negative finite number, got {self.gap!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"leader": self.leader, "follower": self.follower, "gap": self.gap}


class ActionKind(str, Enum):
    DRIVE_TO = "drive_to"              # drive to arc length s
    HOLD = "hold"                      # hold at checkpoint until the arbiter grants the section
    ENTER = "enter"                    # enter critical section
    EXIT = "exit"                      # leave critical section (its end s)
    FOLLOW_LEADER = "follow_leader"    # keep convoy gap behind leader
    REQUEST_REPLAN = "request_replan"  # ask for a new plan (the path cannot be coordinated)
    ARRIVE = "arrive"                  # goal reached


@dataclass(frozen=True, slots=True)
class Action:
    kind: ActionKind
    s: float
    section: int | None = None
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind.value, "s": self.s, "section": self.section, "detail": self.detail}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Action":
        return cls(ActionKind(d["kind"]), float(d["s"]), d.get("section"), d.get("detail", ""))


@dataclass(frozen=True, slots=True)
class MissionPlan:
    """One robot's ordered actions from the action database."""

    robot: RobotId
    actions: tuple[Action, ...]

    def checkpoints(self) -> list[float]:
        return [a.s for a in self.actions if a.kind is ActionKind.HOLD]

    def to_dict(self) -> dict[str, Any]:
        return {"robot": self.robot, "actions": [a.to_dict() for a in self.actions]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "MissionPlan":
        return cls(d["robot"], tuple(Action.from_dict(a) for a in d["actions"]))


class ProblemKind(str, Enum):
    START_IN_REGION = "start_in_region"  # a robot starts inside a region it shares
    GOAL_IN_REGION = "goal_in_region"    # a robot's goal lies inside a region it shares
    NO_HOLD_POINT = "no_hold_point"      # no room to stop before a section
    HARD_CYCLE = "hard_cycle"
    STEPS_MERGED = "steps_merged"        # plan_order: a step merged back (a wait in it closed a cycle)
    UNCERTIFIED = "uncertified"          # the safety certificate (cpad.certificate) found a gap


@dataclass(frozen=True, slots=True)
class Problem:
    """Why a set of fixed paths cannot be coordinated as it stands: hand it to replanning."""

    kind: ProblemKind
    robots: tuple[RobotId, ...]
    region: int | None
    where: tuple[float, float] | None  # (x, y) [m]
    message: str
    blocking: bool = False  # True: the runtime cannot execute these paths safely as they are

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind.value, "robots": list(self.robots), "region": self.region,
                "where": list(self.where) if self.where is not None else None,
                "message": self.message, "blocking": self.blocking}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Problem":
        w = d.get("where")
        return cls(ProblemKind(d["kind"]), tuple(d["robots"]), d.get("region"),
                   tuple(w) if w is not None else None, d["message"], bool(d.get("blocking")))


@dataclass(frozen=True, slots=True)
class Observation:
    """A moving object seen at time ``t`` [s]: ``position`` (x, y) [m] in the world frame,
    ``size`` its characteristic diameter [m], ``kind`` ("person", "vehicle", "unknown", ...),
    an optional ``track_id`` and optional ``velocity`` (vx, vy) [m/s]."""

    t: float
    position: tuple[float, float]
    size: float = 0.5
    kind: str = "unknown"
    track_id: int | None = None
    velocity: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        pos = tuple(float(v) for v in self.position)
        if len(pos) != 2 or not all(math.isfinite(v) for v in pos):
            raise InputError(f"observation position must be two finite numbers, got {self.position!r}")
        object.__setattr__(self, "position", pos)
        if not math.isfinite(self.t):
            raise InputError(f"observation time must be finite, got {self.t!r}")
        if not (math.isfinite(self.size) and self.size >= 0):
            raise InputError(f"observation size must be a non-negative finite number, got {self.size!r}")
        if self.velocity is not None:
            vel = tuple(float(v) for v in self.velocity)
            if len(vel) != 2 or not all(math.isfinite(v) for v in vel):
                raise InputError(f"observation velocity must be two finite numbers, got {self.velocity!r}")
            object.__setattr__(self, "velocity", vel)

    def to_dict(self) -> dict[str, Any]:
        return {"t": self.t, "position": list(self.position), "size": self.size, "kind": self.kind,
                "track_id": self.track_id,
                "velocity": list(self.velocity) if self.velocity is not None else None}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Observation":
        v = d.get("velocity")
        return cls(float(d["t"]), tuple(d["position"]), float(d.get("size", 0.5)),
                   d.get("kind", "unknown"), d.get("track_id"), tuple(v) if v is not None else None)


def observations_array(batch: Sequence[Observation]) -> np.ndarray:
    """(N, 4) array of ``t, x, y, size`` for a batch."""
    return np.array([(o.t, *o.position, o.size) for o in batch], dtype=float).reshape(-1, 4)


@dataclass(frozen=True, slots=True, eq=False)
class ObstaclePath:
    """A moving obstacle's virtual path: where people or vehicles are expected to travel.

    ``path`` is a :class:`~cpad.geometry.Path` (or an (N, 2) array-like), ``radius`` [m] the
    half-width of the band it sweeps (object size plus spread). Its regions with robots have the
    top, unshiftable priority; ``active`` says whether an obstacle is on it right now.
    """

    path: Any
    radius: float = 0.5
    speed: float = 1.3      # [m/s] typical speed along it
    active: bool = True

    def __post_init__(self) -> None:
        from .geometry import Path

        if not isinstance(self.path, Path):
            object.__setattr__(self, "path", Path(self.path, name="obstacle path"))
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise InputError(f"obstacle path radius must be positive and finite, got {self.radius!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form: ``{"path": [[x, y], ...], "radius": r, "speed": v, "active": b}``
        ([m], [m], [m/s]); :meth:`from_dict` reads it back."""
        return {"path": self.path.to_list(), "radius": self.radius, "speed": self.speed,
                "active": self.active}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ObstaclePath":
        """The inverse of :meth:`to_dict`; ``speed`` and ``active`` may be left out (1.3 m/s,
        True). A missing ``path`` or ``radius`` raises KeyError, a bad value ValueError."""
        return cls(d["path"], float(d["radius"]), float(d.get("speed", 1.3)),
                   bool(d.get("active", True)))
