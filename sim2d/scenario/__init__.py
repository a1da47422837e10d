"""Scenario files: TOML with ``format = 1``.

Every error names the file, the key (a dotted path such as ``robots[1].vehicle.wheelbase``) and
the bad value, on one line. Unknown keys are errors, so a typo never passes silently.

Layout (see ``examples/`` for complete files)::

    format = 1
    name = "intersection"
    seed = 0
    duration = 120.0          # [s] the run stops here at the latest
    deadlock_timeout = 20.0   # [s] no progress for this long is a deadlock
    dt = 0.05                 # [s] simulation step

    [world]
    bounds = [xmin, ymin, xmax, ymax]
    boundary = true                     # walls along the bounds
    obstacles = [{polygon = [[x, y], ...], name = "..."}]
    walls = [{from = [x, y], to = [x, y], thickness = 0.2}]
    map = "maps/depot.yaml"             # a ROS map_server map (PGM + YAML, relative to this
    map_unknown = "occupied"            # file): its blocked cells are obstacles (or "free");
                                        # without bounds, the world is the map's extent

    [coordination]
    margin = 0.2                        # [m]
    stopping_distance = 1.0             # [m] (default from each vehicle's speed and braking)
    priorities = ["A1", "A2"]           # ranking overriding first-come priorities
    hard = [{before = "A1", after = "A2", s = 12.0}]
    convoys = [{leader = "A1", follower = "A2", gap = 1.0}]
    policy = "cpad"                     # or the baselines "fixed", "none"
    follow = false                      # true: a robot may enter a same-direction region
    follow_gap = 1.0                    # behind the one inside, gap [m] + stopping distance

    [[robots]]
    id = "A1"
    waypoints = [[x, y], ...]           # the robot's own planned path, or
    # start = [x, y]                    # a start and a goal, for cpad.planning.plan_fleet
    # goal = [x, y]                     # (Scenario.to_plan lists these robots)
    radius = 0.6                        # [m] footprint
    speed = 1.5                         # [m/s] nominal
    start_delay = 0.0                   # [s]
    vehicle = {kind = "bicycle", wheelbase = 1.2, min_turning_radius = 2.5,
               max_accel = 1.0, max_decel = 2.0, driver = "sim"}
    lidar = {beams = 181, fov_deg = 270, max_range = 12, noise = 0.01, period = 0.2}

    [[people]]
    route = [[x, y], ...]               # or file = "path/to/ucy.txt" (replay)
    speed = 1.3
    noise = 0.15
    at_end = "reverse"                  # remove | loop | reverse | stay
    start_time = 0.0
    rate = 0.0                          # > 0: a spawner, people per second
    virtual_path = true                 # the route is a known virtual path (obstacle checkpoints)
    radius = 0.25

The format is defined once, as msgspec Structs (:mod:`.schema`), and published as a JSON Schema
by :func:`scenario_json_schema`. Everything a file may hold is bounded (:mod:`cpad.limits`:
robots, waypoints, people, obstacles, coordinates, steps per run, lidar beams, grid cells), so
any scenario that loads runs in bounded time and memory.
"""

from __future__ import annotations

import pathlib
import sys
from typing import Any, Mapping

import msgspec


from .checks import to_scenario
from .errors import ScenarioError, fail, from_validation
from .model import PersonSpec, RobotSpec, Scenario
from .schema import MotionStructure, ScenarioFile, scenario_json_schema

__all__ = ["ScenarioError", "Scenario", "RobotSpec", "PersonSpec", "load_scenario",
           "parse_scenario", "scenario_json_schema", "motion_structure_options"]

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser as the tomli package (a dependency there)
    import tomli as tomllib


def read_text(path: pathlib.Path, what: str, limit: int | str) -> str:
    """A UTF-8 text file within ``limit`` (bytes, or a cpad.limits name), or a
    :class:`ScenarioError` naming it (and the line of a bad byte): cpad's bounded reader."""
    from cpad._files import read_text as bounded

    return bounded(path, limit, what, error=ScenarioError)


def load_scenario(path: str | pathlib.Path) -> Scenario:
    """Read and validate a scenario file."""
    p = pathlib.Path(path)
    text = read_text(p, "scenario file", "MAX_SCENARIO_BYTES")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{p}: not valid TOML: {e}") from None
    except RecursionError:   # arrays nested thousands deep
        raise ScenarioError(f"{p}: not valid TOML: nested too deep") from None
    return parse_scenario(data, path=p)


def parse_scenario(data: Mapping[str, Any], *, path: str | pathlib.Path | None = None) -> Scenario:
    """Validate a scenario already parsed into a dict (``path`` names it in errors)."""
    file = str(path) if path is not None else "<scenario>"
    if not isinstance(data, Mapping):
        raise fail(file, "", "a scenario must be a table", data)
    data = dict(data)
    try:
        f = msgspec.convert(data, ScenarioFile, strict=True)
    except msgspec.ValidationError as e:
        raise from_validation(e, data, ScenarioFile, file) from None
    except RecursionError:
        raise fail(file, "", "values nested too deep") from None
    return to_scenario(f, data, path)


def motion_structure_options(options: Mapping[str, Any], file: str | pathlib.Path | None = None
                             ) -> MotionStructure:
    """``[motion_structure]`` settings (a scenario's table, with a caller's overrides) checked
    as the loader checks them: a :class:`~.schema.MotionStructure` whose unset fields are None
    (their defaults are the reader's, :mod:`sim2d.watching`), or a ScenarioError naming
    ``motion_structure.KEY``."""
    name = str(file) if file is not None else "<scenario>"
    try:
        return msgspec.convert(dict(options), MotionStructure, strict=True)
    except msgspec.ValidationError as e:
        raise from_validation(e, dict(options), MotionStructure, name, "motion_structure") from None

