"""The scenario file format as msgspec Structs: types, ranges and known keys in one place.

``msgspec.convert(data, ScenarioFile)`` checks every table against these (unknown keys, wrong
types, out-of-range values, too many items); :mod:`.errors` turns its error into the file's
one-line message. Every float has both bounds, so NaN and infinities never pass. Checks that
relate several fields (robot ids named by convoys, paths against obstacles) are in
:mod:`.checks`. :func:`scenario_json_schema` publishes the same types as a JSON Schema.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta

from cpad.limits import (MAX_ACCEL, MAX_COORD, MAX_LIDAR_BEAMS, MAX_OBSTACLES, MAX_PEOPLE,
                         MAX_ROBOTS, MAX_SIM_STEPS, MAX_SPEED, MAX_WAYPOINTS, MAX_YAW_RATE, MIN_DT)

__all__ = ["ScenarioFile", "World", "Obstacle", "Wall", "Coordination", "Hard", "ConvoyEntry",
           "Robot", "Vehicle", "Lidar", "Person", "MotionStructure", "Occupancy", "Planning",
           "Dispatch", "Task", "Errand", "Charger", "Generator", "Energy", "Sensor",
           "MAX_TIME", "scenario_json_schema"]

FORMAT = 1
MAX_TIME = float(MAX_SIM_STEPS)  # [s] no run lasts longer: MAX_SIM_STEPS steps of at most 1 s



def _limited(t: Any, limit: str, **bounds: Any) -> Any:
    """``t`` within ``bounds``; an error names ``limit`` (a name in :mod:`cpad.limits`)."""
    return Annotated[t, Meta(**bounds, extra={"limit": limit})]


Coord = _limited(float, "MAX_COORD", ge=-MAX_COORD, le=MAX_COORD)
Point = tuple[Coord, Coord]
Length = _limited(float, "MAX_COORD", gt=0, le=MAX_COORD)          # [m] > 0
Distance = _limited(float, "MAX_COORD", ge=0, le=MAX_COORD)        # [m] >= 0
Speed = _limited(float, "MAX_SPEED", gt=0, le=MAX_SPEED)           # [m/s]
Accel = _limited(float, "MAX_ACCEL", gt=0, le=MAX_ACCEL)           # [m/s²]
Time = _limited(float, "MAX_SIM_STEPS", ge=0, le=MAX_TIME)         # [s] >= 0
Period = _limited(float, "MAX_SIM_STEPS", gt=0, le=MAX_TIME)       # [s] > 0
NonNeg = Annotated[float, Meta(ge=0, le=1.0e300)]
Positive = Annotated[float, Meta(gt=0, le=1.0e300)]
Name = Annotated[str, Meta(min_length=1, max_length=200)]


def _points(min_length: int) -> Any:
    return _limited(list[Point], "MAX_WAYPOINTS", min_length=min_length, max_length=MAX_WAYPOINTS)


class _Table(msgspec.Struct, forbid_unknown_fields=True, omit_defaults=True):
    """A TOML table: unknown keys are errors."""


class Obstacle(_Table):
    polygon: _points(3)
    name: Name | None = None


class Wall(_Table):
    from_: Point = msgspec.field(name="from")
    to: Point
    thickness: Length = 0.2
    name: Name | None = None


class World(_Table):
    bounds: tuple[Coord, Coord, Coord, Coord] | None = None   # [xmin, ymin, xmax, ymax]
    boundary: bool = True                       # walls along the bounds
    obstacles: _limited(list[Obstacle], "MAX_OBSTACLES", max_length=MAX_OBSTACLES) = []
    walls: _limited(list[Wall], "MAX_OBSTACLES", max_length=MAX_OBSTACLES) = []
    map: Name | None = None           # a ROS map_server YAML (relative to the scenario file):
    map_unknown: Literal["occupied", "free"] = "occupied"   # its blocked cells are obstacles


class Hard(_Table):
    before: Name
    after: Name
    s: Distance | None = None     # [m] along ``before``'s path (default: the region's entry)


class ConvoyEntry(_Table):
    leader: Name
    follower: Name
    gap: Distance = 1.0


class Coordination(_Table):
    margin: Distance = 0.2
    stopping_distance: Distance | None = None
    priorities: _limited(list[Name], "MAX_ROBOTS", max_length=MAX_ROBOTS) | None = None
    hard: _limited(list[Hard], "MAX_ROBOTS", max_length=MAX_ROBOTS * MAX_ROBOTS) = []
    convoys: _limited(list[ConvoyEntry], "MAX_ROBOTS", max_length=MAX_ROBOTS) = []
    policy: Literal["cpad", "fixed", "none"] = "cpad"
    follow: bool = False          # same-direction regions may be shared behind a robot inside
    follow_gap: Distance = 1.0    # [m] behind it, plus the follower's stopping distance


class Vehicle(_Table):
    kind: Literal["bicycle", "diff"] = "bicycle"
    wheelbase: Length | None = None             # default max(0.5, 1.6 radius)
    min_turning_radius: Length | None = None    # default 1.5 wheelbase
    max_accel: Accel = 1.0
    max_decel: Accel = 2.0
    max_yaw_rate: _limited(float, "MAX_YAW_RATE", gt=0, le=MAX_YAW_RATE) = 1.5
    driver: Name = "sim"
    url: Name | None = None
    channel: Name | None = None
    dbc: Name | None = None
    options: dict[str, Any] = {}                # free-form for the driver (finite numbers)


class Lidar(_Table):
    beams: _limited(int, "MAX_LIDAR_BEAMS", ge=2, le=MAX_LIDAR_BEAMS) = 181
    fov_deg: Annotated[float, Meta(gt=0, le=360.0)] = 270.0
    max_range: Length = 12.0
    min_range: Distance = 0.05
    noise: Distance = 0.01
    period: Period = 0.2


class Robot(_Table):
    id: Name
    waypoints: _points(2) | None = None   # the robot's own planned path, or
    start: Point | None = None            # a start and a goal: cpad.planning.plan_fleet plans
    goal: Point | None = None             # the path (with [planning])
    radius: Length = 0.5
    speed: Speed = 1.0
    start_delay: Time = 0.0
    vehicle: Vehicle = msgspec.field(default_factory=Vehicle)
    lidar: Lidar | None = None


class Person(_Table):
    route: _points(2) | None = None       # a walked route, or
    file: Name | None = None              # a recorded UCY/ETH file (replay)
    speed: Speed = 1.3
    noise: Distance = 0.15
    at_end: Literal["remove", "loop", "reverse", "stay"] = "reverse"
    start_time: Time = 0.0
    rate: _limited(float, "MAX_PEOPLE", ge=0, le=float(MAX_PEOPLE)) = 0.0   # > 0: people per second
    stop_time: Time | None = None
    virtual_path: bool = False
    radius: Length = 0.25
    offset: Point = (0.0, 0.0)
    rotation: Annotated[float, Meta(ge=-2 * math.pi, le=2 * math.pi)] = 0.0   # [rad]


class MotionStructure(_Table):
    """Read by :func:`sim2d.watching.attach_motion_structure` (defaults there)."""

    enabled: bool = False
    observers: _limited(list[Name], "MAX_ROBOTS", max_length=MAX_ROBOTS) | None = None
    source: Literal["lidar", "truth"] = "lidar"
    period: Period | None = None
    horizon: Period | None = None
    replan_crossings: Positive | None = None
    risk_threshold: Positive | None = None
    weight: NonNeg | None = None
    penalty: NonNeg | None = None
    max_replans: Annotated[int, Meta(ge=0, le=1_000_000)] | None = None
    resolution: Annotated[float, Meta(ge=0.01, le=MAX_COORD)] | None = None   # [m] known map
    checkpoints: bool = True
    reinsert_tolerance: NonNeg | None = None


class Occupancy(_Table):
    """Format 1 has no occupancy settings yet: the table is accepted and must be empty."""


class Planning(_Table):
    """Settings for ``cpad.planning.plan_fleet``: it plans the robots given as start and goal,
    and with ``repair`` repairs every robot's path (those given as waypoints too)."""

    repair: bool = False
    time_limit: Period | None = None      # [s] planning budget (default: plan_fleet's)


ErrandKind = Literal["visit", "pick", "drop", "view", "charge"]
Count = Annotated[int, Meta(ge=1, le=1_000_000)]


class Errand(_Table):
    point: Point
    service: Time = 0.0
    kind: ErrandKind = "visit"


class Sensor(_Table):
    range: Length
    fov: Annotated[float, Meta(gt=0, le=2 * math.pi)] = 2 * math.pi   # [rad]
    headings: Annotated[int, Meta(ge=1, le=360)] | None = None


class Task(_Table):
    """A ``[[tasks]]`` entry, read by :func:`cpad.tasks.load_tasks` (which checks the rules
    between fields: a pick_and_drop has two errands, a survey an area and a sensor, ...)."""

    id: Name
    errands: _limited(list[Point | Errand], "MAX_WAYPOINTS", min_length=1,
                      max_length=MAX_WAYPOINTS) | None = None
    release: Time = 0.0
    deadline: Time | None = None
    priority: Annotated[int, Meta(ge=-1_000_000, le=1_000_000)] = 0
    kind: Literal["visit", "pick_and_drop", "patrol", "survey"] = "visit"
    service: Time | None = None
    laps: Annotated[int, Meta(ge=1, le=1000)] | None = None
    area: _points(3) | None = None
    sensor: Sensor | None = None
    robots: _limited(int, "MAX_ROBOTS", ge=1, le=MAX_ROBOTS) | None = None


class Charger(_Table):
    point: Point
    name: Name | None = None


class Generator(_Table):
    rate: Annotated[float, Meta(gt=0, le=1000.0)] | None = None     # [1/s]
    backlog: Annotated[float, Meta(gt=0, le=100_000.0)] | None = None
    errands: Annotated[int, Meta(ge=1, le=16)] = 2
    service: tuple[Time, Time] = (0.0, 0.0)
    points: _points(2) | None = None
    limit: Count = 100_000
    seed: Annotated[int, Meta(ge=0, le=2**63 - 1)] | None = None


class Energy(_Table):
    capacity: Positive = 100.0
    per_metre: NonNeg = 0.1
    per_second: NonNeg = 0.01
    margin: NonNeg = 5.0
    charge_rate: Positive = 1.0
    initial: Annotated[float, Meta(gt=0, le=1.0)] = 1.0


class Dispatch(_Table):
    """A lifelong run (:mod:`cpad.dispatch`): robots given a start only, tasks over time."""

    horizon: Period = 600.0
    allocation: Literal["regret", "hungarian", "greedy", "milp"] = "regret"
    queue_limit: Count | None = None
    retry_every: Period = 1.0
    max_join_wait: Period = 120.0
    allocate_every: Period = 1.0
    resolution: Annotated[float, Meta(ge=0.01, le=MAX_COORD)] | None = None   # [m]
    generator: Generator | None = None
    energy: Energy | None = None
    pause_rate: Annotated[float, Meta(ge=0, le=10.0)] = 0.0    # [1/s] random delays per robot
    pause_duration: tuple[Time, Time] = (1.0, 4.0)


class ScenarioFile(_Table):
    format: Literal[1]
    world: World
    robots: _limited(list[Robot], "MAX_ROBOTS", min_length=1, max_length=MAX_ROBOTS)
    name: Name | None = None
    description: str | None = None
    seed: Annotated[int, Meta(ge=0, le=2**63 - 1)] = 0
    duration: Period = 300.0              # [s] the run stops here at the latest
    deadlock_timeout: Period = 30.0       # [s] no progress for this long is a deadlock
    dt: _limited(float, "MIN_DT", ge=MIN_DT, le=1.0) = 0.05   # [s] simulation step
    coordination: Coordination = msgspec.field(default_factory=Coordination)
    people: _limited(list[Person], "MAX_PEOPLE", max_length=MAX_PEOPLE) = []
    motion_structure: MotionStructure = msgspec.field(default_factory=MotionStructure)
    occupancy: Occupancy = msgspec.field(default_factory=Occupancy)
    planning: Planning = msgspec.field(default_factory=Planning)
    dispatch: Dispatch | None = None
    tasks: Annotated[list[Task], Meta(max_length=100_000)] = []
    chargers: _limited(list[Charger], "MAX_OBSTACLES", max_length=MAX_OBSTACLES) = []


# what each key means, for editors that show a schema's descriptions (units in brackets)
DESCRIPTIONS = {
    "ScenarioFile": {
        "format": "Format version: this cpad reads 1.",
        "name": "Name of the scenario (default: the file's stem).",
        "seed": "Seed of every random draw of the run.",
        "duration": "[s] The run stops here at the latest.",
        "deadlock_timeout": "[s] No progress of the robots for this long is a deadlock.",
        "dt": "[s] Simulation step.",
        "people": "Pedestrians: route walkers, spawners (rate > 0) or replayed files.",
        "dispatch": "A lifelong run: robots given a start only get tasks until the horizon.",
        "tasks": "Tasks for [dispatch]: ordered errands, released over time.",
        "chargers": "Charging places for [dispatch.energy]."},
    "Dispatch": {
        "horizon": "[s] A lifelong run ends here, not when robots arrive.",
        "allocation": "cpad.allocate's method: regret, hungarian, greedy or milp.",
        "queue_limit": "Released tasks waiting for a robot beyond this are refused "
                       "(default 4 per robot).",
        "retry_every": "[s] A join that cannot be proven safe and live now is asked again.",
        "max_join_wait": "[s] A leg that cannot join this long is refused with its reason.",
        "allocate_every": "[s] At most one allocation this often.",
        "resolution": "[m] Cell of the map legs are planned on (default 0.1 m, coarser for "
                      "large worlds).",
        "pause_rate": "[1/s] Random delays per robot.", "pause_duration": "[s] (lo, hi)."},
    "Task": {
        "id": "Unique name.", "errands": "[m] Points [x, y] or {point, service, kind}, in order.",
        "release": "[s] Not known or startable before.", "deadline": "[s] Reported.",
        "priority": "Higher first.", "kind": "visit, pick_and_drop, patrol or survey.",
        "service": "[s] At each errand given as a bare point.",
        "laps": "Patrol: the loop this many times.",
        "area": "[m] Survey: the polygon to cover.", "sensor": "Survey: range [m], fov [rad].",
        "robots": "Survey: split among this many robots."},
    "Generator": {
        "rate": "[1/s] Poisson releases (or backlog).",
        "backlog": "Keep this many released unfinished tasks.",
        "errands": "Per task (2: pick then drop).", "service": "[s] (lo, hi) per errand.",
        "points": "[m] Errand points drawn from (default: free cells of the map).",
        "limit": "At most this many tasks.", "seed": "Default: the scenario's seed."},
    "Energy": {
        "capacity": "Battery units.", "per_metre": "Drain per metre.",
        "per_second": "Drain per second.", "margin": "Units kept in reserve.",
        "charge_rate": "Units per second at a charger.", "initial": "Share of capacity at start."},
    "World": {
        "bounds": "[m] [xmin, ymin, xmax, ymax] (default: the extent of map).",
        "boundary": "Walls along the bounds.",
        "obstacles": "Static polygons.",
        "walls": "Straight walls with rounded ends.",
        "map": "A ROS map_server YAML (PGM image), relative to the scenario file: its blocked "
               "cells are static obstacles.",
        "map_unknown": "Whether the map's unknown cells are obstacles (occupied) or free."},
    "Coordination": {
        "margin": "[m] Safety margin added to the footprints.",
        "stopping_distance": "[m] For every robot (default: from its speed and braking).",
        "priorities": "Robot ids, highest first: a ranking over first-come priorities.",
        "hard": "Hard precedences: after may enter a shared region only once before has "
                "passed s.",
        "convoys": "A follower may share same-direction regions with its leader, gap behind.",
        "policy": "cpad, or the baselines fixed (no swap) and none (uncoordinated).",
        "follow": "Following: a robot may enter a same-direction region behind the robot "
                  "inside it and follow it (head-on and crossing regions stay exclusive).",
        "follow_gap": "[m] With follow: the gap kept behind the robot followed, plus the "
                      "follower's stopping distance."},
    "Robot": {
        "waypoints": "[m] The robot's own planned path (or give start and goal).",
        "start": "[m] Where the robot starts, when cpad.planning plans its path to goal.",
        "goal": "[m] Where the robot goes, when cpad.planning plans its path.",
        "radius": "[m] Disc footprint.", "speed": "[m/s] Nominal speed.",
        "start_delay": "[s] The robot starts this late."},
    "Vehicle": {
        "kind": "bicycle (car-like) or diff (differential drive).",
        "wheelbase": "[m] Default max(0.5, 1.6 radius).",
        "min_turning_radius": "[m] Default 1.5 wheelbase; corners are rounded to it.",
        "max_accel": "[m/s²]", "max_decel": "[m/s²]", "max_yaw_rate": "[rad/s]",
        "driver": "sim, or a vehicles driver (mavlink, can-dbw, ...) this robot drives.",
        "options": "Free-form options of the driver."},
    "Lidar": {"beams": "Number of beams.", "fov_deg": "[deg] Field of view.",
              "max_range": "[m]", "min_range": "[m]", "noise": "[m] Range noise (sd).",
              "period": "[s] Time between scans."},
    "Person": {
        "route": "[m] The walked route (or give file).",
        "file": "A UCY/ETH 'frame ped_id x y' file to replay, relative to the scenario file.",
        "speed": "[m/s]", "noise": "[m] Sideways wander (sd).",
        "at_end": "What a walker does at the end of its route.",
        "start_time": "[s]", "rate": "[people/s] > 0: a spawner of walkers.",
        "stop_time": "[s] A spawner stops here.",
        "virtual_path": "The route is known to the coordination (obstacle checkpoints).",
        "radius": "[m]", "offset": "[m] Shift of a replay.", "rotation": "[rad] Of a replay."},
    "Planning": {
        "repair": "Repair every robot's path with cpad.planning.plan_fleet.",
        "time_limit": "[s] Planning budget."},
}


def _describe(schema: dict) -> dict:
    for name, fields in DESCRIPTIONS.items():
        props = schema["$defs"][name]["properties"]
        for k, text in fields.items():
            props[k] = {"description": text, **props[k]}
    return schema


def _drop_null(node: Any) -> Any:
    """TOML has no null: ``X | None`` fields are optional keys, not nullable values."""
    if isinstance(node, dict):
        if "anyOf" in node:
            alts = [a for a in node["anyOf"] if a != {"type": "null"}]
            if len(alts) == 1:
                rest = {k: v for k, v in node.items() if k != "anyOf"}
                node = {**alts[0], **rest}
        if node.get("default", 0) is None:
            node = {k: v for k, v in node.items() if k != "default"}
        return {k: _drop_null(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_drop_null(v) for v in node]
    return node


def scenario_json_schema() -> dict:
    """The scenario file format (``format = 1``) as a JSON Schema (draft 2020-12), for editors
    and for validating files with any JSON Schema tool; ``cpad schema scenario`` prints it.

    The schema holds the types, ranges, limits and known keys; cross-field rules (robot ids
    named by convoys, paths clear of obstacles, steps per run) are checked by
    :func:`sim2d.scenario.load_scenario` only.
    """
    s = _describe(_drop_null(msgspec.json.schema(ScenarioFile)))
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": "cpad scenario file (format = 1)",
            "description": "TOML scenario for the cpad 2D simulator; see sim2d/scenario.",
            **s}
