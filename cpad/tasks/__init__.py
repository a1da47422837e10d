"""Tasks for a fleet: the model (:mod:`.model`), survey decomposition (:mod:`.surveying`) and
allocation to robots (:mod:`.allocation`).

The model is plain Python and loads at once; survey (shapely, numpy) and allocation (numpy,
scipy) load on first use.
"""

from __future__ import annotations

from typing import Any

from .model import (ERRAND_KINDS, TASK_KINDS, Errand, Task, TaskError, load_tasks, patrol,
                    pick_and_drop, visit)

__all__ = ["Errand", "Task", "TaskError", "ERRAND_KINDS", "TASK_KINDS", "visit", "pick_and_drop",
           "patrol", "load_tasks", "survey", "plan_survey", "Sensor", "SurveyPlan", "allocate",
           "Allocation", "RobotSlot"]

_LAZY = {"survey": "surveying", "plan_survey": "surveying", "Sensor": "surveying",
         "SurveyPlan": "surveying",
         "allocate": "allocation", "Allocation": "allocation", "RobotSlot": "allocation"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'cpad.tasks' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
