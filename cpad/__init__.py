"""cpad — Checkpoint/Priority/Action Database coordination for teams of ground vehicles.

Each robot plans its own path; :func:`cpad.build` finds where the paths conflict, places
checkpoints and assigns priorities; the runtime (:mod:`cpad.runtime`) grants regions so that
no two robots meet and none deadlocks.

>>> import cpad
>>> c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]},
...                {"a": cpad.Footprint(0.5), "b": cpad.Footprint(0.5)})
>>> len(c.regions)
1

From starts and goals instead of paths, :func:`cpad.plan_fleet` (:mod:`cpad.planning.fleet`)
plans, builds and repairs; :func:`cpad.from_timed_paths` executes a MAPF solver's timed plan;
:func:`cpad.allocate` (:mod:`cpad.tasks`) gives robots sequences of tasks.
"""

from __future__ import annotations

from typing import Any

from ._deps import MissingDependency
from .errors import DriverError, Error, InputError, NotFound
from .geometry import Footprint, Interval, Path
from .transport import InProcessTransport, Transport
from .types import (Action, ActionKind, Checkpoint, CheckpointKind, ConflictRegion, Convoy, Trail,
                    CriticalSection, HardPrecedence, MissionPlan, Observation, ObstaclePath, Problem,
                    ProblemKind, RegionKind)
from .vehicle import (Pose, Vehicle, VehicleCapabilities, VehicleState, VehicleStatus,
                      check_vehicle)

__version__ = "0.1.0"

__all__ = [
    "Path", "Footprint", "Interval", "ConflictRegion", "RegionKind", "Checkpoint",
    "CheckpointKind", "CriticalSection", "HardPrecedence", "Convoy", "Trail", "Action", "ActionKind",
    "MissionPlan", "Observation", "Problem", "ProblemKind", "Pose", "Vehicle",
    "VehicleCapabilities", "VehicleState", "VehicleStatus", "check_vehicle", "Transport",
    "InProcessTransport", "MissingDependency", "build", "Coordination", "ObstaclePath",
    "Error", "InputError", "NotFound", "DriverError", "Outcome", "RobotOutcome", "plan_fleet",
    "from_timed_paths", "allocate", "certify",
]

# name -> submodule holding it, imported on first use (cpad.planning's own table then loads
# plan_fleet's and from_timed_paths' modules, with numpy and scipy, only when they are called)
_LAZY = {"build": "builder", "Coordination": "builder", "Outcome": "outcome",
         "RobotOutcome": "outcome", "plan_fleet": "planning", "from_timed_paths": "planning",
         "allocate": "tasks", "certify": "certificate"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'cpad' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
