"""A MAPF solver's plan executed by the CPAD runtime: :func:`from_timed_paths`.

A MAPF solver (CBS, PIBT, LaCAM, ...) returns, for each robot, its position at every time step.
Executed open loop, such a plan collides as soon as one robot is late. Here the positions become
cpad paths (waits dropped), :func:`cpad.build` finds the regions, and every region is ordered as
the plan passes it: the robot that leaves the region first goes first (a hard precedence, and
its priority), so the runtime keeps the plan's order whatever the delays: a pause or a slow
robot only shifts the others in time.

Where the regions and the plan cannot agree, the result says so (:class:`Disagreement`):

* two passages of one region overlap in the plan's time. In a same-direction region where one
  robot follows the other in (leader enters and leaves first) this is following: a
  :class:`cpad.Convoy` lets the follower in behind the leader (``follow=True``, once per pair).
  Otherwise (head-on, crossing, a robot stepping aside and back inside one region) the runtime
  keeps the region exclusive: the order is kept, the plan's timing is not (the other robot
  waits longer than in the plan);
* a robot that starts inside a region goes first, one that parks inside it goes last (as the
  builder forces), even where the plan says otherwise;
* with ``plan_order`` (the default) a robot takes the regions of a section one after the
  other, waiting inside the ones it owns, where all of them are ordered (``cpad.build(...,
  plan_order=True)``, an action dependency graph's way); a step that would close a cycle of
  waits is merged back ("merged");
* an order that closes a cycle with path order (sections group regions, and a robot waits at
  the hold point of its section) is dropped: that region is ordered at run time, and the
  sections that hold it are acquired whole;
* the builder's blocking problems on the plan's paths (two robots starting in one section, a
  robot starting and parking in one section): the coordination is not feasible, and said so.

:func:`solve_on_grid` runs pymapf's LaCAM (extra ``cpad[mapf]``) on a
:class:`~cpad.planning.CellMap` and hands its plan to :func:`from_timed_paths`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import InputError
from ..geometry import Footprint, Path
from ..types import Convoy, HardPrecedence, ProblemKind, RobotId

__all__ = ["from_timed_paths", "TimedPlan", "Disagreement", "solve_on_grid", "timed_positions"]

_PARKED_STUB = 0.01  # [m] (as plan_fleet's PARKED_STUB)


@dataclass(frozen=True)
class Disagreement:
    """Where a region and the plan's order cannot agree: ``kind`` is "overlap" (both passages
    in the region at once in the plan: the order is kept, not the timing), "start" (the plan
    lets the other robot pass first through a region the first robot starts in), "cycle" (this
    order closed a cycle with path order: the region is ordered at run time) or "blocking" (a
    blocking problem of the builder on these paths, e.g. a robot that starts and parks in one
    section: the coordination is not feasible), "merged" (plan order: a step merged back into
    the section before it, its wait would close a cycle), "timeout" (the time limit ran out
    while ordering); ``times`` are each robot's (enter, leave) plan times [s] in the region."""

    kind: str
    region: int | None
    robots: tuple[RobotId, ...]
    times: tuple[tuple[float, float], ...]
    message: str

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "region": self.region, "robots": list(self.robots),
                "times": [list(t) for t in self.times], "message": self.message}


@dataclass
class TimedPlan:
    """What :func:`from_timed_paths` returns: the coordination (None when the orders form a
    cycle), the orders it was given (``hard``), the convoys of following robots, the
    disagreements, and each robot's plan as ``(arc length [m], time [s])`` breakpoints."""

    coordination: Any
    hard: list[HardPrecedence]
    convoys: list[Convoy]
    disagreements: list[Disagreement]
    schedule: dict[RobotId, tuple[np.ndarray, np.ndarray]]
    sum_of_costs: float  # [s] summed arrival times of the plan (last move of each robot)
    makespan: float      # [s]
    solver: str = ""
    cpu_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)
    paths: dict[RobotId, Path] = field(default_factory=dict)  # the plan's paths, waits dropped

    @property
    def ok(self) -> bool:
        return self.coordination is not None and self.coordination.feasible

    def position(self, robot: RobotId, t: float) -> np.ndarray:
        """Where the plan has ``robot`` at time ``t`` [s] (open-loop execution)."""
        s_k, t_k = self.schedule[robot]
        return self.paths[robot].point_at(float(np.interp(t, t_k, s_k)))

    def summary(self) -> dict[str, Any]:
        kinds: dict[str, int] = {}
        for d in self.disagreements:
            kinds[d.kind] = kinds.get(d.kind, 0) + 1
        return {"solver": self.solver, "solved": self.coordination is not None,
                "feasible": self.ok, "sum_of_costs": self.sum_of_costs,
                "makespan": self.makespan, "hard": len(self.hard), "convoys": len(self.convoys),
                "disagreements": kinds, "cpu_s": round(self.cpu_s, 4), **self.extra}


def timed_positions(steps: Sequence[Any], nodes: Mapping[Any, Any] | None, robot: RobotId
                    ) -> np.ndarray:
    """One robot's positions (T, 2) [m] at steps 0..T-1: points, or ``nodes[step]``."""
    try:
        pts = [nodes[x] for x in steps] if nodes is not None else list(steps)
    except KeyError as e:
        raise InputError(f"timed path of robot {robot!r}: node {e.args[0]!r} has no position") \
            from None
    a = np.asarray(pts, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2 or len(a) == 0 or not np.isfinite(a).all():
        raise InputError(f"timed path of robot {robot!r}: expected a non-empty sequence of finite "
                         f"(x, y) [m], got shape {a.shape}")
    return a


def _schedule(pts: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Waypoints (waits dropped) and the plan's breakpoints (s [m], t [s]): the robot moves
    linearly within a step, so s(t) is piecewise linear; a wait is a flat piece."""
    moved = np.any(np.diff(pts, axis=0) != 0.0, axis=1)
    keep = np.concatenate([[True], moved])
    way = pts[keep]
    seg = np.hypot(*np.diff(pts, axis=0).T) if len(pts) > 1 else np.zeros(0)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(len(pts)) * dt
    return way, s, t


def _enter_leave(s_k: np.ndarray, t_k: np.ndarray, lo: float, hi: float, length: float
                 ) -> tuple[float, float]:
    """Plan times [s] a robot passes ``lo`` (enters) and reaches ``hi`` (leaves) on its path:
    -inf when it starts inside, +inf when it parks inside."""
    eps = 1e-9
    if lo <= eps:
        enter = -math.inf
    else:  # the last breakpoint at or before lo, then linear within the step
        k = int(np.nonzero(s_k <= lo + eps)[0][-1])
        enter = float(t_k[k]) if k + 1 == len(s_k) else float(
            t_k[k] + (lo - s_k[k]) / max(s_k[k + 1] - s_k[k], eps) * (t_k[k + 1] - t_k[k]))
    if hi >= length - eps:
        leave = math.inf
    else:  # the first breakpoint at or after hi, linear back within the step
        k = int(np.nonzero(s_k >= hi - eps)[0][0])
        leave = float(t_k[k]) if k == 0 else float(
            t_k[k] - (s_k[k] - hi) / max(s_k[k] - s_k[k - 1], eps) * (t_k[k] - t_k[k - 1]))
    return enter, leave


def from_timed_paths(timed_paths: Mapping[RobotId, Sequence[Any]],
                     footprints: Footprint | float | Mapping[RobotId, Footprint | float], *,
                     nodes: Mapping[Any, Any] | None = None, dt: float = 1.0,
                     margin: float | None = None, stopping_distance: Any = None,
                     speeds: Any = None, follow: bool = True, gap: float | None = None,
                     solver: str = "", time_limit: float = math.inf,
                     plan_order: bool = True, trail: bool = True,
                     places: Mapping[RobotId, Sequence[Any]] | None = None) -> TimedPlan:
    """Turn a MAPF plan into a coordination executed in the plan's order (module docstring).

    Parameters
    ----------
    timed_paths : robot -> positions at time steps 0, 1, 2, ...: (x, y) points [m], or node ids
        of ``nodes`` (a graph's or grid's node -> (x, y) [m]); a robot stays at its last
        position after its sequence ends
    footprints : one footprint (or radius [m]) for all, or a mapping robot -> footprint
    dt : [s] the plan's time step (with unit cells and speed 1 m/s: 1 s)
    margin, stopping_distance, speeds : as :func:`cpad.build` (defaults: the builder's)
    follow : let a robot that follows another into a same-direction region in the plan share
        it behind the leader (a :class:`cpad.Convoy` with ``gap`` [m]; default ``margin`` plus
        ``(sqrt(2) - 1)`` times the two radii: the runtime keeps the gap along the follower's
        path, and where a grid path turns a right angle into the leader's, the footprints are
        closer than the arc length between them by up to that factor)
    time_limit : CPU seconds for ordering the regions; past it, no coordination and a
        "timeout" disagreement
    trail : pass every region as the plan orders it with a :class:`cpad.Trail` (the second
        robot kept off what the first has still to drive there, and no more): no region is
        exclusive, and the plan's timing is kept wherever the footprints allow it. Used when
        the trails' fixed point (``cpad._trails``) brings every robot to its goal, which
        proves no execution deadlocks; otherwise (a "stuck" disagreement) the orders below
    places : robot -> what each step's position is for the plan's order (a grid cell, a graph
        node), one per step; default: the node ids, or the points themselves
    plan_order : build with ``plan_order=True`` (:func:`cpad.build`): where every region of a
        critical section is ordered, the robot takes them one after the other, waiting inside
        the ones it owns, as an action dependency graph executes a MAPF plan; steps whose
        waits would close a cycle are merged back ("merged" disagreements). False: whole
        sections, as before

    Returns
    -------
    TimedPlan
        ``coordination`` has one hard precedence (and priority) per region between robots;
        ``disagreements`` names where the regions and the plan cannot agree.

    >>> tp = from_timed_paths({"a": [(0, 0), (1, 0), (2, 0)],
    ...                        "b": [(1, -1), (1, -1), (1, -1), (1, 0), (1, 1)]}, 0.3,
    ...                       margin=0.1, stopping_distance=0.2)
    >>> [(h.before, h.after) for h in tp.hard], tp.disagreements, tp.sum_of_costs
    ([('a', 'b')], [], 6.0)

    One step later, ``b`` would enter the crossing while ``a`` is still in it: an "overlap"
    (the runtime keeps the order, ``b`` waits a little longer than the plan says).
    """
    from ..builder import DEFAULT_MARGIN, DEFAULT_STOPPING_DISTANCE, HardCycleError, build
    from ..certificate import certify
    from . import _timed_orders as TO, _timed_trails as TT
    from ._timed_check import check_steps

    t0 = time.process_time()
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise InputError(f"from_timed_paths: dt must be a positive number of seconds, got {dt!r}")
    if not timed_paths:
        raise InputError("from_timed_paths: no robots")
    margin = DEFAULT_MARGIN if margin is None else float(margin)
    stopping = DEFAULT_STOPPING_DISTANCE if stopping_distance is None else stopping_distance
    gap = None if gap is None else float(gap)
    robots = list(timed_paths)
    paths, sched, arrive, raw = {}, {}, {}, {}
    for r in robots:
        pts = raw[r] = timed_positions(timed_paths[r], nodes, r)
        way, s, t = _schedule(pts, float(dt))
        moves = np.nonzero(np.any(np.diff(pts, axis=0) != 0.0, axis=1))[0]
        arrive[r] = float((moves[-1] + 1) * dt) if len(moves) else 0.0
        if len(way) < 2:  # never moves: parked on a stub
            way = np.vstack([way[0], way[0] + [_PARKED_STUB, 0.0]])
            s, t = np.array([0.0]), np.array([0.0])
        paths[r] = Path(way, name=f"timed path of {r!r}")
        sched[r] = (s, t)
    # a plan that puts two robots on one spot at one step is not a plan
    T = max(len(x) for x in raw.values())
    P = np.stack([np.vstack([x, np.repeat(x[-1:], T - len(x), axis=0)]) for x in raw.values()])
    for k in range(T):
        _, first_of, count = np.unique(P[:, k], axis=0, return_index=True, return_counts=True)
        if (count > 1).any():
            spot = P[first_of[count > 1][0], k]
            who = [robots[i] for i in np.nonzero(np.all(P[:, k] == spot, axis=1))[0]]
            raise InputError(f"from_timed_paths: robots {who[0]!r} and {who[1]!r} are both at "
                             f"({spot[0]:g}, {spot[1]:g}) at step {k}")

    def do_build(**kw):
        return build(paths, footprints, margin=margin, stopping_distance=stopping, speeds=speeds,
                     **kw)

    plain = do_build()
    check_steps(raw, {r: plain.footprints[r].radius for r in robots}, places)
    if trail:
        keys = places if places is not None else (
            timed_paths if nodes is not None else
            {r: [tuple(p) for p in raw[r].tolist()] for r in robots})
        adg, rotations = TT.dependency_schedule(raw, {r: list(keys[r]) for r in robots},
                                              float(dt))
        stuck: list[Disagreement] = []
        done = TT.trail_plan(plain, adg, stuck)
        if done is None and rotations:
            stuck.append(Disagreement("stuck", None, tuple(robots), (),
                                      f"the plan has {rotations} rotation(s) (robots entering "
                                      f"each other's cells in one step, in a cycle): trails "
                                      f"keep them only below 0.71 cells between footprints"))
        if done is not None and not (cert := certify(done)):  # never trusted: certified
            stuck.append(Disagreement("uncertified", None, tuple(robots), (),
                                      f"the trails do not keep the plan safe: {cert.why()}"))
            done = None
        if done is not None:  # the orders' disagreements are the other route's
            return TimedPlan(done, [], [], [], sched, float(sum(arrive.values())),
                             float(max(arrive.values())), solver, time.process_time() - t0,
                             extra={"trails": len(done.trails)}, paths=paths)
    dis: list[Disagreement] = list(stuck) if trail else []
    hard: list[HardPrecedence] = []
    prio: dict[int, RobotId] = {}
    convoys: dict[frozenset, Convoy] = {}
    for reg in plain.regions:
        if reg.obstacle:
            continue
        a, b = reg.a, reg.b
        ta = _enter_leave(*sched[a], reg.on_a.lo, reg.on_a.hi, paths[a].length)
        tb = _enter_leave(*sched[b], reg.on_b.lo, reg.on_b.hi, paths[b].length)
        times = (ta, tb)
        # first: who leaves first (ties: who enters first, then path order)
        first, second = (a, b) if (ta[1], ta[0]) <= (tb[1], tb[0]) else (b, a)
        tf, ts = (ta, tb) if first == a else (tb, ta)
        if ta[0] == -math.inf and tb[0] != -math.inf and first != a:
            dis.append(Disagreement("start", reg.id, (a, b), times,
                                    f"{a!r} starts in region {reg.id}: it goes first"))
            first, second, tf, ts = a, b, ta, tb
        elif tb[0] == -math.inf and ta[0] != -math.inf and first != b:
            dis.append(Disagreement("start", reg.id, (b, a), times,
                                    f"{b!r} starts in region {reg.id}: it goes first"))
            first, second, tf, ts = b, a, tb, ta
        overlap = ts[0] < tf[1]
        pair = frozenset((a, b))
        share = (follow and overlap and reg.kind.value == "same_direction" and ts[0] > tf[0]
                 and (pair in convoys and convoys[pair].leader == first
                      or pair not in convoys and not TO.leads(convoys, second, first)))
        if share:
            rr = plain.footprints[first].radius + plain.footprints[second].radius
            convoys[pair] = Convoy(first, second, margin + (math.sqrt(2.0) - 1.0) * rr
                                   if gap is None else gap)
            s_in = reg.interval(first).lo
            hard.append(HardPrecedence(first, second, reg.id, min(s_in + 1e-6,
                                                                   reg.interval(first).hi)))
        else:
            hard.append(HardPrecedence(first, second, reg.id))
            if overlap:
                dis.append(Disagreement(
                    "overlap", reg.id, (first, second), times,
                    f"{first!r} and {second!r} are both in region {reg.id} ({reg.kind.value}) in "
                    f"the plan: {second!r} waits until {first!r} has left it"))
        prio[reg.id] = first
    hard = TO.unshare_reversed(plain, hard, convoys, dis)
    if plan_order:
        broken = TO.break_cycles_stepped(plain, hard, list(convoys.values()), t0 + time_limit)
    else:
        broken = TO.break_cycles(plain, hard, t0 + time_limit)
    if broken is None:
        dis.append(Disagreement("timeout", None, tuple(robots), (),
                                f"the time limit ({time_limit:g} s) ran out while ordering the "
                                f"regions"))
        return TimedPlan(None, hard, list(convoys.values()), dis, sched,
                         float(sum(arrive.values())), float(max(arrive.values())), solver,
                         time.process_time() - t0, paths=paths)
    for h in broken:
        hard.remove(h)
        if h.s is not None:  # a convoy's entry order: the pair shares no more in it
            convoys.pop(frozenset((h.before, h.after)), None)
        dis.append(Disagreement(
            "cycle", h.region, (h.before, h.after), (),
            f"{h.before!r} before {h.after!r} in region {h.region} closes a cycle of orders with "
            f"path order (sections group regions): that region is ordered at run time"))
    keep = {frozenset((c.leader, c.follower)) for c in convoys.values()}
    hard = [h for h in hard if h.s is None or frozenset((h.before, h.after)) in keep]
    coord = None
    while True:
        try:
            coord = do_build(hard=hard, priorities=prio, convoys=list(convoys.values()),
                             plan_order=plan_order)
            break
        except HardCycleError as e:  # not expected after the cycles were broken: say so
            dis.append(Disagreement("cycle", None, tuple(robots), (), str(e)))
            if not plan_order or not e.cycle or time.process_time() > t0 + time_limit:
                coord = None
                break
            # the builder merged steps in another order than _break_cycles_stepped: drop the
            # latest order on the cycle it found and build again
            rank = {(h.before, h.after, h.region): i for i, h in enumerate(hard)}
            h = max(e.cycle, key=lambda x: rank.get((x.before, x.after, x.region), -1))
            hard = [x for x in hard if (x.before, x.after, x.region) != (h.before, h.after,
                                                                          h.region)]
            if h.s is not None and h.s < plain.region(h.region).interval(h.before).hi - 1e-9:
                convoys.pop(frozenset((h.before, h.after)), None)
    if coord is not None:
        same = [(g.id, g.a, g.b) for g in coord.regions] == [(g.id, g.a, g.b) for g in plain.regions]
        if not same:  # the orders name regions by id: both builds must find the same ones
            raise AssertionError("from_timed_paths: convoys changed the regions")
        for p in coord.problems:
            if p.blocking:
                dis.append(Disagreement("blocking", p.region, p.robots, (),
                                        f"{p.kind.value}: {p.message}"))
            elif p.kind is ProblemKind.STEPS_MERGED:
                dis.append(Disagreement("merged", p.region, p.robots, (), p.message))
    return TimedPlan(coord, hard, list(convoys.values()), dis, sched,
                     float(sum(arrive.values())), float(max(arrive.values())), solver,
                     time.process_time() - t0, paths=paths)


def solve_on_grid(cm: Any, starts: Mapping[RobotId, Any], goals: Mapping[RobotId, Any],
                  footprints: Any, *, seed: int = 0, time_limit: float = 10.0,
                  solver: str = "lacam", **build_kw: Any) -> TimedPlan:
    """A MAPF solver's plan (first solution) on the cells of ``cm`` (a
    :class:`~cpad.planning.CellMap` or anything :func:`~cpad.planning.maps.as_cell_map` takes),
    then :func:`from_timed_paths` with one step = one cell at the robots' speed. ``starts`` and
    ``goals`` are points [m]; the cells under them are the solver's. ``solver``: "lacam"
    (:mod:`cpad.planning.lacam`, no rotations, no dependency) or "pymapf" (pymapf's LaCAM,
    extra ``cpad[mapf]``; its plans may hold rotations). Without a solution within
    ``time_limit`` [s], the result has no coordination and ``extra["solver_solved"] = False``
    (``extra["solver_reason"]`` says why)."""
    from .maps import as_cell_map
    from .mapf_check import check

    grid = as_cell_map(cm)
    if grid is None:
        raise InputError(f"solve_on_grid: needs a grid of cells, got {type(cm).__name__}")
    if solver not in ("lacam", "pymapf"):
        raise InputError(f"solve_on_grid: solver must be 'lacam' or 'pymapf', got {solver!r}")
    t0 = time.process_time()
    robots = list(starts)
    cell = lambda p: tuple(int(v) for v in grid.cell_of(p)[0])  # noqa: E731  (x, y)
    S, G = [cell(starts[r]) for r in robots], [cell(goals[r]) for r in robots]
    limit = max(1e-3, float(time_limit))
    if solver == "lacam":
        from .lacam import solve

        sol = solve(grid.free, S, G, seed=seed, time_limit=limit)
        paths, why = (sol.paths if sol.solved else None), sol.reason
        soc, makespan = sol.sum_of_costs, sol.makespan
    else:
        from .._deps import require

        pymapf = require("pymapf", "mapf")
        g = pymapf.GridMap((~grid.free).astype(int).tolist())
        agents = [pymapf.Agent(str(r), s[::-1], e[::-1]) for r, s, e in zip(robots, S, G)]
        got = pymapf.LaCAM(time_limit=limit, seed=seed).solve(pymapf.MAPFProblem(g, agents))
        # pymapf cells are (row, column)
        paths = None if got is None else [[(c[1], c[0]) for c in got.paths[str(r)]]
                                          for r in robots]
        why = "no solution" if got is None else (check(grid.free, paths) or "")
        if why and paths is not None:
            paths = None
        soc, makespan = (0, 0) if got is None else (got.sum_of_costs, got.makespan)
    cpu = time.process_time() - t0
    name = "lacam" if solver == "lacam" else "pymapf-lacam"
    if paths is None:
        return TimedPlan(None, [], [], [], {}, math.nan, math.nan, name, cpu,
                         {"solver_solved": False, "solver_cpu_s": round(cpu, 4),
                          "solver_reason": why})
    timed, places = {}, {}
    for r, cells in zip(robots, paths):
        places[r] = cells
        pts = grid.centres(cells)
        pts[0] = starts[r]
        if len(pts) > 1:
            pts[-1] = goals[r]
        timed[r] = pts
    out = from_timed_paths(timed, footprints, solver=name, places=places,
                           time_limit=max(0.0, float(time_limit) - cpu), **build_kw)
    out.cpu_s += cpu
    out.extra.update({"solver_solved": True, "solver_cpu_s": round(cpu, 4),
                      "solver_sum_of_costs": int(soc), "solver_makespan": int(makespan)})
    return out
