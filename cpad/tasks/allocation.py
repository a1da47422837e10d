"""Allocation: robots and tasks in, a sequence of tasks per robot out.

:func:`allocate` prices every robot-task pair on the planning map (path lengths from Dijkstra
distance fields, :mod:`._costs`; straight lines without a map), then assigns by one of

* ``"regret"``: sequential insertion with regret-2 (every robot bids its best insertion for
  every open task, as Open-RMF's fleets bid; the task whose second-best bid is worst off goes
  first), then relocate/swap local search between robots;
* ``"hungarian"``: the Hungarian algorithm (``scipy.optimize.linear_sum_assignment``), one task
  per robot (bottleneck-optimal for the makespan), further rounds while tasks are left;
* ``"greedy"``: the robot that is free first takes the nearest task (the baseline);
* ``"milp"``: the exact optimum of a mixed-integer program (``scipy.optimize.milp``), for small
  instances (the yardstick).

A robot drives to a task's first errand at once, waits there until the task's release, serves
each errand (its service time) and drives on between them. ``objective="makespan"`` minimises
the last finish, ``"sum"`` the sum of the tasks' finish times.

``wait_weight > 0`` with a ``coordination`` (a :class:`cpad.Coordination`, or the running
paths as a mapping robot -> points) adds to each robot-task cost the expected waiting of the
straight path robot -> errands against the running paths, times ``wait_weight``
(:func:`._costs.price_waiting`): the paper's "minimize conflict".

>>> from cpad.tasks import visit
>>> a = allocate({"r1": (0, 0), "r2": (10, 0)}, [visit("t1", [(9, 0)]), visit("t2", [(1, 0)])])
>>> a.sequences
{'r1': ['t2'], 'r2': ['t1']}
>>> a.makespan
1.0
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Hashable, Iterable, Mapping, Sequence

import numpy as np

from ._costs import CostTable, cost_table, price_waiting, route_times
from .model import Task, TaskError

__all__ = ["RobotSlot", "Allocation", "allocate", "METHODS", "OBJECTIVES"]

RobotId = Hashable
METHODS = ("regret", "hungarian", "greedy", "milp")
OBJECTIVES = ("makespan", "sum")
MILP_MAX_TASKS = 60  # the program has tasks^2 binaries; beyond this use the heuristics


@dataclass(frozen=True)
class RobotSlot:
    """A robot as allocation sees it: where it is [m], when it is free [s], and the tasks it has
    committed to (``carrying``: task ids from the ``tasks`` given to :func:`allocate`, or Task
    values), done first, in this order."""

    position: tuple[float, float]
    available_at: float = 0.0
    carrying: tuple[str | Task, ...] = ()


@dataclass
class Allocation:
    """What :func:`allocate` decided.

    Attributes
    ----------
    sequences : dict robot -> list of task ids
        Every robot (in the order given), its carried tasks first.
    makespan : float
        [s] the last finish (0 when nothing is assigned).
    sum_completion : float
        [s] the sum of all assigned tasks' finish times (carried ones included).
    unassigned : dict task id -> reason
    costs : dict robot -> float
        [s] when each robot finishes its sequence (its ``available_at`` if it has none).
    start, finish : dict task id -> float
        [s] when each assigned task starts (at its first errand, after its release) and ends.
    assigned : dict task id -> robot
    method, objective : str
    optimal : bool or None
        ``"milp"`` only: HiGHS proved optimality (False: stopped by its time limit).
    cpu : float
        [s] process time of the call, cost fields included.
    late : dict task id -> float
        [s] how long after its deadline each late task finishes (deadlines are reported, not
        optimised).
    """

    sequences: dict[RobotId, list[str]]
    makespan: float
    sum_completion: float
    unassigned: dict[str, str]
    costs: dict[RobotId, float]
    start: dict[str, float] = field(default_factory=dict)
    finish: dict[str, float] = field(default_factory=dict)
    assigned: dict[str, RobotId] = field(default_factory=dict)
    method: str = "regret"
    objective: str = "makespan"
    optimal: bool | None = None
    cpu: float = 0.0
    late: dict[str, float] = field(default_factory=dict)


def _slot(who: Any, v: Any) -> RobotSlot:
    if isinstance(v, RobotSlot):
        s = v
    else:
        try:
            s = RobotSlot(tuple(v))
        except TypeError:
            raise TaskError(f"robot {who!r}: expected a RobotSlot or a point (x, y), got "
                            f"{v!r}") from None
    p = s.position
    try:
        x, y = (float(c) for c in p)
    except (TypeError, ValueError):
        raise TaskError(f"robot {who!r}: position must be a point (x, y) [m], got {p!r}") \
            from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise TaskError(f"robot {who!r}: position must be finite, got {p!r}")
    t = s.available_at
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
        raise TaskError(f"robot {who!r}: available_at must be a finite time >= 0 [s], got {t!r}")
    if isinstance(s.carrying, (str, Task)):
        raise TaskError(f"robot {who!r}: carrying must be a list of task ids or Tasks, got "
                        f"{s.carrying!r}")
    return RobotSlot((x, y), float(t), tuple(s.carrying))


def _positive(v: Any, what: str, *, zero: bool = False) -> float:
    ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) \
        and (v >= 0 if zero else v > 0)
    if not ok:
        raise TaskError(f"allocate: {what} must be a finite number {'>= 0' if zero else '> 0'}, "
                        f"got {v!r}")
    return float(v)


def allocate(robots: Mapping[RobotId, RobotSlot | Sequence[float]], tasks: Sequence[Task], *,
             map: Any = None, method: str = "regret", objective: str = "makespan",
             speed: float = 1.0, radius: float = 0.0, coordination: Any = None,
             wait_weight: float = 0.0, seed: int = 0, time_limit: float = 60.0) -> Allocation:
    """A sequence of tasks per robot.

    Parameters
    ----------
    robots : mapping robot id -> RobotSlot or (x, y)
    tasks : sequence of Task
        Ids unique; a task a robot carries may be listed here too (it is then not reassigned).
    map : planning map or None
        Costs are path lengths on it (a CellMap / MovingAI grid: 4-connected cells; any other
        map: its raster for a disc of ``radius``); None: straight lines.
    method : "regret", "hungarian", "greedy" or "milp"
    objective : "makespan" or "sum"
    speed : float
        [m/s] every robot's speed (travel time = length / speed).
    radius : float
        [m] footprint radius the raster is inflated by (maps that are not grids of cells).
    coordination, wait_weight
        Price the expected waiting against running paths (see the module); ``wait_weight`` is
        dimensionless (1.0: the expected wait counts as itself). Not with ``"milp"``.
    seed : int
        Accepted for a uniform signature; every method here is deterministic.
    time_limit : float
        [s] HiGHS's limit (``"milp"``); ``Allocation.optimal`` says whether it proved the optimum.

    A task's ``deadline`` is reported (``Allocation.late``) and its ``priority`` kept for the
    dispatcher; neither changes the objective. Tasks that cannot be done (an errand blocked or
    off the map, unreachable from the errand before, or reachable by no robot) are listed in
    ``unassigned`` with the reason; bad input (an unknown method, a NaN position, duplicate
    ids, ...) raises :class:`TaskError`.
    """
    t_cpu = time.process_time()
    if method not in METHODS:
        raise TaskError(f"allocate: method must be one of {', '.join(METHODS)}, got {method!r}")
    if objective not in OBJECTIVES:
        raise TaskError(f"allocate: objective must be one of {', '.join(OBJECTIVES)}, got "
                        f"{objective!r}")
    speed = _positive(speed, "speed")
    radius = _positive(radius, "radius", zero=True)
    wait_weight = _positive(wait_weight, "wait_weight", zero=True)
    time_limit = _positive(time_limit, "time_limit")
    if wait_weight and method == "milp":
        raise TaskError("allocate: method 'milp' does not price waiting (wait_weight must be 0)")
    if not isinstance(robots, Mapping):
        raise TaskError(f"allocate: robots must be a mapping robot id -> RobotSlot or (x, y), got "
                        f"{type(robots).__name__}")
    names = list(robots)
    slots = [_slot(r, robots[r]) for r in names]
    if isinstance(tasks, (str, bytes, Mapping)) or not isinstance(tasks, Iterable):
        raise TaskError(f"allocate: tasks must be a sequence of Task, got {type(tasks).__name__}")
    tasks = list(tasks)
    if method == "milp" and len(tasks) > MILP_MAX_TASKS:
        raise TaskError(f"allocate: method 'milp' is for small instances (at most "
                        f"{MILP_MAX_TASKS} tasks), got {len(tasks)}")
    by_id: dict[str, int] = {}
    for k, t in enumerate(tasks):
        if not isinstance(t, Task):
            raise TaskError(f"allocate: tasks[{k}] must be a Task, got {t!r}")
        if t.id in by_id:
            raise TaskError(f"allocate: task id {t.id!r} appears twice")
        by_id[t.id] = k
    carried: list[list[int]] = []
    owner: dict[int, Any] = {}
    for r, s in zip(names, slots):
        seq = []
        for c in s.carrying:
            if isinstance(c, Task):
                if c.id in by_id and tasks[by_id[c.id]] != c:
                    raise TaskError(f"robot {r!r}: carries a task {c.id!r} that differs from the "
                                    f"listed task of that id")
                if c.id not in by_id:
                    by_id[c.id] = len(tasks)
                    tasks.append(c)
                k = by_id[c.id]
            elif isinstance(c, str) and c in by_id:
                k = by_id[c]
            else:
                raise TaskError(f"robot {r!r}: carries {c!r}, which is neither a Task nor the id "
                                f"of one of the tasks")
            if k in owner:
                raise TaskError(f"task {tasks[k].id!r} is carried by both {owner[k]!r} and {r!r}")
            owner[k] = r
            seq.append(k)
        carried.append(seq)

    if not names:
        return Allocation({}, 0.0, 0.0, {t.id: "no robots" for t in tasks}, {}, method=method,
                          objective=objective, cpu=time.process_time() - t_cpu)
    starts = np.array([s.position for s in slots], dtype=float)
    t0 = np.array([s.available_at for s in slots], dtype=float)
    ct = cost_table(starts, t0, tasks, map=map, radius=radius, speed=speed, names=names)
    if wait_weight and coordination is not None:
        _price(ct, starts, tasks, names, coordination, radius, speed, wait_weight)
    for r, seq in enumerate(carried):
        for k in seq:
            if k in ct.bad:
                raise TaskError(f"robot {names[r]!r}: carried task {tasks[k].id!r}: {ct.bad[k]}")
    # fold each robot's carried tasks into where and when it is free
    S_eff, t0_eff = ct.S.copy(), ct.t0.copy()
    for r, seq in enumerate(carried):
        if seq:
            _, fins = route_times(ct, r, seq)
            if not math.isfinite(fins[-1]):
                raise TaskError(f"robot {names[r]!r}: cannot reach its carried task(s) "
                                f"{[tasks[k].id for k in seq]}")
            t0_eff[r] = fins[-1]
            S_eff[r] = ct.C[seq[-1]]
    eff = CostTable(S_eff, ct.C, ct.D, ct.W, ct.release, t0_eff, ct.bad)
    unassigned = {tasks[k].id: why for k, why in ct.bad.items()}
    pool = [k for k in range(len(tasks)) if k not in owner and k not in ct.bad]
    reach = np.isfinite(S_eff[:, pool]).any(axis=0) if pool else np.zeros(0, bool)
    for k, ok in zip(list(pool), reach.tolist()):
        if not ok:
            unassigned[tasks[k].id] = "no robot can reach its first errand"
    pool = [k for k, ok in zip(pool, reach.tolist()) if ok]

    from . import _milp, _solve

    optimal = None
    if method == "milp":
        # the regret routes bound the optimum, which tightens the program
        seed_routes = _solve.regret(eff, pool, objective)
        ub = _objective(eff, seed_routes, objective)
        routes, optimal = _milp.milp(eff, pool, objective, time_limit=time_limit, upper=ub)
        if not any(routes) and any(seed_routes) or _objective(eff, routes, objective) > ub:
            routes = seed_routes  # HiGHS stopped before it matched the heuristic
    else:
        routes = getattr(_solve, method)(eff, pool, objective)
    done = {k for seq in routes for k in seq}
    for k in pool:
        if k not in done:
            unassigned[tasks[k].id] = "no robot can reach it after its other tasks"
    return _result(ct, names, tasks, carried, routes, unassigned, method, objective, optimal,
                   time.process_time() - t_cpu)


def _objective(ct, routes, objective: str) -> float:
    fins = [f for r, seq in enumerate(routes) for f in route_times(ct, r, seq)[1]]
    if objective == "makespan":
        return max(fins, default=0.0)
    return float(sum(fins))


def _price(ct, starts, tasks, names, coordination, radius, speed, weight) -> None:
    """Expected waiting against the running paths (footprints and speeds from the
    coordination when it has them, else ``radius`` and ``speed``)."""
    others = getattr(coordination, "paths", coordination)
    if not isinstance(others, Mapping):
        raise TaskError(f"allocate: coordination must be a cpad.Coordination or a mapping "
                        f"robot -> path, got {type(coordination).__name__}")
    fps = getattr(coordination, "footprints", {}) or {}
    spd = getattr(coordination, "speeds", {}) or {}

    def radius_of(q):
        f = fps.get(q)
        return float(f.radius) if f is not None else radius

    def speed_of(q):
        v = spd.get(q)
        return float(v) if v and v > 0 else speed

    if radius_of(names[0]) + max((radius_of(q) for q in others), default=0.0) <= 0:
        raise TaskError("allocate: pricing waiting needs a footprint: radius is 0 and the "
                        "coordination gives none")
    price_waiting(ct, starts, tasks, names, others, radius_of, speed_of, weight)


def _result(ct, names, tasks, carried, routes, unassigned, method, objective, optimal,
            cpu) -> Allocation:
    seqs, costs, start, finish, assigned = {}, {}, {}, {}, {}
    for r, who in enumerate(names):
        seq = carried[r] + list(routes[r])
        st, fi = route_times(ct, r, seq)
        seqs[who] = [tasks[k].id for k in seq]
        costs[who] = fi[-1] if fi else float(ct.t0[r])
        for k, a, b in zip(seq, st, fi):
            start[tasks[k].id], finish[tasks[k].id] = a, b
            assigned[tasks[k].id] = who
    by_id = {t.id: t for t in tasks}
    late = {i: f - by_id[i].deadline for i, f in finish.items()
            if by_id[i].deadline is not None and f > by_id[i].deadline}
    return Allocation(seqs, max(finish.values(), default=0.0), float(sum(finish.values())),
                      unassigned, costs, start, finish, assigned, method, objective, optimal, cpu,
                      late)
