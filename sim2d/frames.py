"""Per-step snapshots of the simulated world, and the static description they refer to.

These are plain frozen value types with no pymunk or matplotlib import, so recordings can be
read back and rendered without the physics engine. Everything round-trips through JSON
(``to_dict`` / ``from_dict``) exactly: Python's float repr is lossless, so a replayed
:class:`Frame` compares equal to the recorded one.

Units: metres, seconds, radians (yaw counter-clockwise from +x).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Hashable, Mapping, Sequence

__all__ = [
    "Contact", "ContactKind", "RobotFrame", "PersonFrame", "Frame", "RobotInfo", "WorldStatic",
    "LidarScan",
]

RobotId = Hashable


class ContactKind:
    """The pairs that count as contacts (the ground truth of "collisions")."""

    ROBOT_ROBOT = "robot-robot"
    ROBOT_OBSTACLE = "robot-obstacle"
    ROBOT_PERSON = "robot-person"
    ALL = (ROBOT_ROBOT, ROBOT_OBSTACLE, ROBOT_PERSON)


@dataclass(frozen=True, slots=True)
class Contact:
    """One touching episode between robot ``a`` and body ``b``, counted when it starts.

    ``b`` is another robot's id, an obstacle's name, or a person's id (an ``int``), as ``kind``
    says. ``point`` is where the shapes first touched [m]; ``t`` the time [s].
    """

    t: float
    a: RobotId
    b: Any
    point: tuple[float, float]
    kind: str

    def to_dict(self) -> dict[str, Any]:
        return {"t": self.t, "a": self.a, "b": self.b, "point": list(self.point), "kind": self.kind}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Contact":
        return cls(float(d["t"]), d["a"], d["b"], (float(d["point"][0]), float(d["point"][1])),
                   str(d["kind"]))


@dataclass(frozen=True, slots=True)
class RobotFrame:
    """One robot at one instant: pose [m, rad], speed [m/s], vehicle state (a
    :class:`cpad.vehicle.VehicleState` value), progress along its path [m], the key of that
    path in :attr:`WorldStatic.paths` and the active hold point [m] (None without)."""

    id: RobotId
    x: float
    y: float
    yaw: float
    speed: float
    state: str
    progress: float | None = None
    path_key: str | None = None
    hold_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "x": self.x, "y": self.y, "yaw": self.yaw, "speed": self.speed,
                "state": self.state, "progress": self.progress, "path_key": self.path_key,
                "hold_s": self.hold_s}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RobotFrame":
        return cls(d["id"], float(d["x"]), float(d["y"]), float(d["yaw"]), float(d["speed"]),
                   str(d["state"]), _opt_float(d.get("progress")), d.get("path_key"),
                   _opt_float(d.get("hold_s")))


@dataclass(frozen=True, slots=True)
class PersonFrame:
    """One pedestrian: ground-truth position [m], velocity [m/s] and body radius [m]."""

    id: int
    x: float
    y: float
    vx: float
    vy: float
    radius: float

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "x": self.x, "y": self.y, "vx": self.vx, "vy": self.vy,
                "radius": self.radius}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PersonFrame":
        return cls(int(d["id"]), float(d["x"]), float(d["y"]), float(d["vx"]), float(d["vy"]),
                   float(d["radius"]))


@dataclass(frozen=True, slots=True)
class Frame:
    """The world at time ``t`` [s] after ``step`` steps.

    ``contacts`` is the number of contact episodes so far; ``new_contacts`` those that began
    during this step. ``annotations`` is free JSON-ready data a runner may attach (e.g. which
    robot waits for which) with :func:`dataclasses.replace`.
    """

    t: float
    step: int
    robots: tuple[RobotFrame, ...]
    people: tuple[PersonFrame, ...] = ()
    contacts: int = 0
    new_contacts: tuple[Contact, ...] = ()
    annotations: Mapping[str, Any] = field(default_factory=dict)

    def robot(self, robot_id: RobotId) -> RobotFrame:
        for r in self.robots:
            if r.id == robot_id:
                return r
        raise KeyError(f"no robot {robot_id!r} in the frame at t={self.t}")

    def to_dict(self) -> dict[str, Any]:
        return {"t": self.t, "step": self.step, "robots": [r.to_dict() for r in self.robots],
                "people": [p.to_dict() for p in self.people], "contacts": self.contacts,
                "new_contacts": [c.to_dict() for c in self.new_contacts],
                "annotations": dict(self.annotations)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Frame":
        return cls(float(d["t"]), int(d["step"]),
                   tuple(RobotFrame.from_dict(r) for r in d["robots"]),
                   tuple(PersonFrame.from_dict(p) for p in d.get("people", ())),
                   int(d.get("contacts", 0)),
                   tuple(Contact.from_dict(c) for c in d.get("new_contacts", ())),
                   dict(d.get("annotations", {})))


@dataclass(frozen=True, slots=True)
class RobotInfo:
    """What does not change about a robot: its footprint (disc ``radius`` [m], optional
    ``polygon`` in the robot frame, x forward) and its ``kind`` ("bicycle" or "diff")."""

    radius: float
    kind: str = "bicycle"
    polygon: tuple[tuple[float, float], ...] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"radius": self.radius, "kind": self.kind,
                "polygon": [list(p) for p in self.polygon] if self.polygon else None}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RobotInfo":
        poly = d.get("polygon")
        return cls(float(d["radius"]), str(d.get("kind", "bicycle")),
                   tuple((float(x), float(y)) for x, y in poly) if poly else None)


@dataclass(frozen=True, slots=True)
class WorldStatic:
    """What frames refer to: world ``bounds`` (xmin, ymin, xmax, ymax) [m], static
    ``obstacles`` as polygons (walls included, as their outline), robots' :class:`RobotInfo`
    and every path ever given to a robot, by the key that :attr:`RobotFrame.path_key` names."""

    bounds: tuple[float, float, float, float]
    obstacles: tuple[tuple[tuple[float, float], ...], ...] = ()
    robots: Mapping[RobotId, RobotInfo] = field(default_factory=dict)
    paths: Mapping[str, tuple[tuple[float, float], ...]] = field(default_factory=dict)
    obstacle_names: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"bounds": list(self.bounds),
                "obstacles": [[list(p) for p in poly] for poly in self.obstacles],
                "obstacle_names": list(self.obstacle_names),
                # JSON object keys must be strings: robots go as a list of (id, info) pairs
                "robots": [[rid, info.to_dict()] for rid, info in self.robots.items()],
                "paths": {k: [list(p) for p in pts] for k, pts in self.paths.items()}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "WorldStatic":
        b = d["bounds"]
        return cls((float(b[0]), float(b[1]), float(b[2]), float(b[3])),
                   tuple(_points(poly) for poly in d.get("obstacles", ())),
                   {_hashable(rid): RobotInfo.from_dict(info) for rid, info in d.get("robots", ())},
                   {str(k): _points(v) for k, v in d.get("paths", {}).items()},
                   tuple(str(n) for n in d.get("obstacle_names", ())))

    def with_path(self, key: str, points: Sequence[Sequence[float]]) -> "WorldStatic":
        """A copy with one more path."""
        paths = dict(self.paths)
        paths[key] = _points(points)
        return WorldStatic(self.bounds, self.obstacles, self.robots, paths, self.obstacle_names)


@dataclass(frozen=True, slots=True, eq=False)
class LidarScan:
    """One 2D lidar sweep of ``robot`` at time ``t`` [s].

    ``pose`` (x, y, yaw) is the sensor origin in the world frame [m, rad]; ``angles`` are the
    beam bearings relative to the sensor heading [rad] and ``ranges`` the measured distances
    [m], both read-only numpy arrays. A beam without a return reads ``max_range`` exactly.
    """

    robot: RobotId
    t: float
    pose: tuple[float, float, float]
    angles: Any   # np.ndarray (n,) [rad]
    ranges: Any   # np.ndarray (n,) [m]
    max_range: float

    def hits(self) -> Any:
        """World-frame (m, 2) points of the beams that returned (range < max_range)."""
        import numpy as np

        keep = self.ranges < self.max_range
        a = self.angles[keep] + self.pose[2]
        r = self.ranges[keep]
        return np.column_stack([self.pose[0] + r * np.cos(a), self.pose[1] + r * np.sin(a)])

    def to_dict(self) -> dict[str, Any]:
        return {"robot": self.robot, "t": self.t, "pose": list(self.pose),
                "angles": self.angles.tolist(), "ranges": self.ranges.tolist(),
                "max_range": self.max_range}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "LidarScan":
        import numpy as np

        ang = np.asarray(d["angles"], dtype=float)
        rng = np.asarray(d["ranges"], dtype=float)
        ang.setflags(write=False)
        rng.setflags(write=False)
        p = d["pose"]
        return cls(d["robot"], float(d["t"]), (float(p[0]), float(p[1]), float(p[2])), ang, rng,
                   float(d["max_range"]))


def _opt_float(v: Any) -> float | None:
    return None if v is None else float(v)


def _points(pts: Sequence[Sequence[float]]) -> tuple[tuple[float, float], ...]:
    out = tuple((float(p[0]), float(p[1])) for p in pts)
    for p in out:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            raise ValueError(f"non-finite point {p} in a polygon or path")
    return out


def _hashable(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v
