"""What a scenario file describes, once validated: plain dataclasses the runner reads."""

from __future__ import annotations

import pathlib
from dataclasses import dataclass, field

__all__ = ["Scenario", "RobotSpec", "PersonSpec"]


@dataclass
class RobotSpec:
    """One robot: its planned path (``waypoints``), or only a ``start`` and a ``goal`` to plan
    for (``waypoints`` None). ``start`` and ``goal`` are always set: the path's ends, when given."""

    id: str
    waypoints: list[tuple[float, float]] | None
    radius: float = 0.5
    speed: float = 1.0
    start_delay: float = 0.0
    kind: str = "bicycle"
    wheelbase: float = 1.0
    min_turning_radius: float = 1.5
    max_accel: float = 1.0
    max_decel: float = 2.0
    max_yaw_rate: float = 1.5
    driver: str = "sim"
    driver_options: dict = field(default_factory=dict)
    lidar: dict | None = None
    start: tuple[float, float] | None = None   # [m]
    goal: tuple[float, float] | None = None    # [m]


@dataclass
class PersonSpec:
    route: list[tuple[float, float]] | None = None
    file: pathlib.Path | None = None
    speed: float = 1.3
    noise: float = 0.15
    at_end: str = "reverse"
    start_time: float = 0.0
    rate: float = 0.0
    stop_time: float | None = None
    virtual_path: bool = False
    radius: float = 0.25
    offset: tuple[float, float] = (0.0, 0.0)
    rotation: float = 0.0


@dataclass
class Scenario:
    name: str
    path: pathlib.Path | None
    bounds: tuple[float, float, float, float]
    robots: list[RobotSpec]
    people: list[PersonSpec] = field(default_factory=list)
    obstacles: list[dict] = field(default_factory=list)   # {"name", "polygon"}
    walls: list[dict] = field(default_factory=list)       # {"from", "to", "thickness"}
    boundary: bool = True
    seed: int = 0
    duration: float = 300.0
    deadlock_timeout: float = 30.0
    dt: float = 0.05
    margin: float = 0.2
    stopping_distance: float | None = None
    priorities: list[str] | None = None
    hard: list[dict] = field(default_factory=list)
    convoys: list[dict] = field(default_factory=list)
    policy: str = "cpad"
    follow: bool = False        # cpad.build(follow=): same-direction regions shared behind
    follow_gap: float = 1.0     # [m] cpad.build(follow_gap=)
    motion_structure: dict = field(default_factory=dict)
    occupancy: dict = field(default_factory=dict)
    planning: dict = field(default_factory=dict)
    map: pathlib.Path | None = None   # the ROS map whose occupied cells are in ``obstacles``
    dispatch: dict | None = None      # a lifelong run's [dispatch] (sim2d.lifelong), as given
    tasks: list[dict] = field(default_factory=list)          # its [[tasks]], as given
    chargers: list[tuple[float, float]] = field(default_factory=list)   # [m]

    @property
    def lifelong(self) -> bool:
        """A lifelong run (``[dispatch]``): robots have a start only; tasks come over time."""
        return self.dispatch is not None

    def robot(self, rid: str) -> RobotSpec:
        for r in self.robots:
            if r.id == rid:
                return r
        raise KeyError(rid)

    @property
    def to_plan(self) -> list[RobotSpec]:
        """Robots given as start and goal, whose paths ``cpad.planning.plan_fleet`` plans."""
        return [r for r in self.robots if r.waypoints is None]

    @property
    def needs_planning(self) -> bool:
        """Whether ``cpad.planning.plan_fleet`` must run before the coordination is built:
        some robots have no path, or ``[planning] repair = true``. Its options are
        ``planning`` (``repair``, ``time_limit`` [s], as given), the map its static obstacles
        (``sim2d.maps.KnownMap(scn)``), each robot's start, goal and radius."""
        return not self.lifelong and (bool(self.to_plan) or bool(self.planning.get("repair", False)))
