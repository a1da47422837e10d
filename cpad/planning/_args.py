"""Argument checks of the planning entry points (:func:`~cpad.planning.plan_fleet`,
:func:`~cpad.planning.solve_on_grid`, :func:`~cpad.planning.from_timed_paths`), each called in
one line at the top of its function: a bad argument is an :class:`~cpad.InputError` naming the
function, the argument and the value, before any work (never a numpy or a KeyError from deep
inside)."""

from __future__ import annotations

import math
import numbers
from typing import Any, Mapping

from ..errors import InputError
from ..limits import check_robot_ids

__all__ = ["check_seed", "check_plan_fleet", "check_solve_on_grid", "check_timed_paths"]


def check_seed(seed: Any, where: str) -> int:
    """``seed`` as an int >= 0 (a Python or numpy integer, not a bool), else an InputError."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise InputError(f"{where}: seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def _time_limit(t: Any, where: str, *, positive: bool) -> None:
    ok = not isinstance(t, bool) and isinstance(t, numbers.Real) and not math.isnan(t)
    if not ok or (positive and not (math.isfinite(t) and t > 0)):
        need = "a positive number of seconds" if positive else "a number of seconds"
        raise InputError(f"{where}: time_limit must be {need}, got {t!r}")


def _ends(starts: Any, goals: Any, where: str) -> None:
    """Mappings robot -> point with the same robots, named by strings."""
    for name, m in (("starts", starts), ("goals", goals)):
        if not isinstance(m, Mapping):
            raise InputError(f"{where}: {name} must be a mapping robot -> (x, y) [m], got "
                             f"{type(m).__name__}")
        check_robot_ids(m, f"{where}: {name}")
    odd = sorted(set(starts) ^ set(goals))
    if odd:
        raise InputError(f"{where}: robots with a start but no goal or a goal but no start: "
                         f"{odd[:10]}")


def check_plan_fleet(starts: Any, goals: Any, *, seed: Any, time_limit: Any) -> None:
    """plan_fleet's seed and time limit, and the robot ids of mapping starts and goals (the
    sequence form names them ``r0, r1, ...``)."""
    check_seed(seed, "plan_fleet")
    _time_limit(time_limit, "plan_fleet", positive=True)
    if isinstance(starts, Mapping) and isinstance(goals, Mapping):
        _ends(starts, goals, "plan_fleet")


def check_solve_on_grid(starts: Any, goals: Any, *, seed: Any, time_limit: Any) -> None:
    """solve_on_grid's ends (mappings with the same robots), seed and time limit (any number:
    plan_fleet passes what is left of its own, which may be spent)."""
    check_seed(seed, "solve_on_grid")
    _time_limit(time_limit, "solve_on_grid", positive=False)
    _ends(starts, goals, "solve_on_grid")


def check_timed_paths(timed_paths: Any, places: Any) -> None:
    """from_timed_paths' robots (a mapping named by strings) and ``places`` (one per step of
    every robot's timed path)."""
    if not isinstance(timed_paths, Mapping):
        raise InputError(f"from_timed_paths: timed_paths must be a mapping robot -> positions, "
                         f"got {type(timed_paths).__name__}")
    check_robot_ids(timed_paths, "from_timed_paths: timed_paths")
    if places is None:
        return
    if not isinstance(places, Mapping) or set(places) != set(timed_paths):
        got = sorted(map(str, places)) if isinstance(places, Mapping) else type(places).__name__
        raise InputError(f"from_timed_paths: places must map each robot of timed_paths to its "
                         f"places, got {got}")
    for r, steps in timed_paths.items():
        n, m = _len(steps), _len(places[r])
        if n is None or m is None or n != m:
            raise InputError(f"from_timed_paths: places[{r!r}] has {m} entries for the {n} "
                             "steps of its timed path (one place per step)")


def _len(x: Any) -> int | None:
    try:
        return len(x)
    except TypeError:
        return None
