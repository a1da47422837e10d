"""The steps of :func:`cpad.planning.plan_fleet`, each a unit with one budget and one result
(module docstring of :mod:`cpad.planning.fleet` for what each does and why).

A :class:`Fleet` holds what the steps share: the problem (robots, starts, goals, footprints,
first paths), the map's spaces, the settings, the :class:`~._fleet_settings.Budget`, the
current best coordination and the step log. Each step reads it, runs within the end its budget
gives, and returns its result (:class:`Step`): the coordination it made (or None) and its log
entry; :func:`run` chains them in order and stops at the first feasible one.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..errors import InputError
from ..types import RobotId
from ._fleet_settings import SIMULATE_UP_TO, Budget, FleetSettings
from .cells import Space
from .maps import FreeSpace
from .fleet import (FleetPlan, FleetStatus, departure_order, endpoint_cells, endpoint_prices,
                    movable, movers_first, n_blocking, ordered_prices, repair_movers, route_all)


@dataclass
class Step:
    """A step's result: the coordination it made (None: none better), the method that names
    it, and its log entry (without the CPU time, which :meth:`Fleet.record` adds)."""

    coordination: Any
    method: str
    entry: dict[str, Any]


@dataclass
class Fleet:
    """What the steps share (module docstring)."""

    settings: FleetSettings
    budget: Budget
    robots: list
    S: dict
    G: dict
    F: dict
    map: Any
    cm: Any                                  # the CellMap, or None off grids
    space_of: Callable[[RobotId], Space]
    price_space: Space | None
    build: Callable[[dict], Any]
    first: dict                              # robot -> its first path's waypoints
    coord: Any = None                        # the best build so far
    method: str = "shortest"
    steps: list = field(default_factory=list)
    # step 1's choice, which steps 2 and 3 price with
    start_w: float = 0.0
    use_w: float = 0.0
    order: list | None = None
    tried: Any = None                        # the timed_first step's plan

    @property
    def grid_fallback(self) -> bool:
        return self.settings.fallback and self.cm is not None

    def record(self, entry: dict) -> None:
        """A step's entry, with the CPU time [s] since the previous one ended."""
        now = self.budget.now()
        self.steps.append({**entry, "cpu_s": round(
            now - (self.steps[-1]["_end"] if self.steps else self.budget.t0), 4), "_end": now})

    def take(self, step: Step | None) -> bool:
        """Log ``step``, keep its coordination if it made one; whether that is feasible."""
        if step is None:
            return False
        self.record(step.entry)
        if step.coordination is not None:
            self.coord, self.method = step.coordination, step.method
        return self.coord.feasible

    def finish(self, c, how: str, timed_out: bool = False) -> FleetPlan:
        # the certificate's map rule on the paths planned too, not only on those given, where
        # it is exact: grids and polygon free space (another is_free map, as sim2d's planning
        # map, may answer with a planner's clearance band, which is not an obstacle)
        exact = self.cm if self.cm is not None else (
            self.map if isinstance(self.map, FreeSpace) else None)
        if c.feasible and exact is not None:
            from ..certificate import map_conflicts

            bad = map_conflicts(exact, {r: c.paths[r].points for r in c.paths},
                                {r: c.footprints[r].radius for r in c.paths})
            c.problems = [*c.problems, *(x.to_problem() for x in bad)]
        changed = {}
        for r in self.robots:
            pr = c.paths.get(r)
            if pr is not None and not (pr.points.shape == self.first[r].shape
                                       and np.allclose(pr.points, self.first[r])):
                changed[r] = how
        st = FleetStatus.FEASIBLE if c.feasible else (
            FleetStatus.TIMEOUT if timed_out else FleetStatus.INFEASIBLE)
        return FleetPlan(st, c, how, changed, [p for p in c.problems if p.blocking],
                         [{k: v for k, v in d.items() if k != "_end"} for d in self.steps],
                         self.budget.now() - self.budget.t0)

    def timed_plan(self, until: float):
        """The MAPF solver's plan executed on trails, within ``until``."""
        from .timed import TimedPlan, solve_on_grid

        s = self.settings
        try:
            return solve_on_grid(self.cm, self.S, self.G, self.F, seed=s.seed,
                                 time_limit=until - self.budget.now(), margin=s.margin,
                                 stopping_distance=s.stopping_distance, speeds=s.speeds)
        except InputError as e:  # a solve too large for cpad.limits: repair goes on without it
            return TimedPlan(None, [], [], [], {}, math.nan, math.nan, "lacam", 0.0,
                             {"solver_solved": False, "solver_reason": str(e)})


def shortest(fl: Fleet) -> Step:
    """The first paths, built; its build time sets the budget's build estimate."""
    tb = fl.budget.now()
    coord = fl.build(fl.first)
    # a build cannot be interrupted: a step that needs builds runs only while that many fit
    fl.budget.t_build = fl.budget.now() - tb
    return Step(coord, "shortest", {"step": "shortest", "blocking": n_blocking(coord)})


def timed_first(fl: Fleet) -> Step | None:
    """The MAPF solver's plan before any repair, within ``fallback_share`` (grids)."""
    if not (fl.grid_fallback and fl.settings.timed_first is not False and fl.budget.affords(3)):
        return None
    fl.tried = fl.timed_plan(min(fl.budget.deadline, fl.budget.at(fl.settings.fallback_share)))
    ok = fl.tried.coordination is not None and fl.tried.coordination.feasible
    return Step(fl.tried.coordination if ok else None, "timed_paths",
                {"step": "timed_first", **fl.tried.summary()})


def endpoint_aware(fl: Fleet) -> Step | None:
    """Step 1: one build per weight pair (and departure order), the best kept."""
    s, b, coord = fl.settings, fl.budget, fl.coord
    if not s.start_weights:
        return None
    from .replan import expected_times

    n0 = n_blocking(coord)
    movers = [r for r in fl.robots if movable(coord, r)]
    cands, seen = [], set()
    stop = b.at(s.candidate_share)
    # until one pair gives a feasible build, step 1 may go on up to repair_share (its weights
    # fix more than steps 2 and 3 do); after that only within candidate_share (on grids with
    # the fallback, not past fallback_share)
    share = max(s.candidate_share, s.repair_share)
    if fl.grid_fallback:
        share = min(share, max(s.candidate_share, s.fallback_share))
    stop_unsolved = b.at(share)
    last = [b.t_build]  # [s] the last candidate's routing and build: the next one's guess
    ps = fl.price_space

    def candidate(info, endp, wu, passes):
        tc = b.now()
        p = route_all(coord, ps, fl.space_of, movers, endp, wu, {}, passes, b.deadline)
        key = hash(b"".join(p[r].tobytes() for r in fl.robots))
        if key in seen:  # other weights gave the same paths: nothing new to build
            return
        seen.add(key)
        c = fl.build(p)
        cands.append((n_blocking(c), sum(expected_times(c).values()), len(cands), info, c))
        last[0] = max(b.t_build, b.now() - tc)

    def room() -> bool:
        solved = [i for i, c in enumerate(cands) if c[0] == 0]
        if solved and len(cands) - 1 - solved[0] >= s.refine:
            return False
        return b.fits(last[0], (stop if solved else stop_unsolved) if cands else b.deadline)

    def pairs(wus):
        for ws, wu in itertools.product(s.start_weights, wus):
            if not room():
                return
            candidate({"start_weight": ws, "use_weight": wu},
                      endpoint_prices(ps, coord, s.goal_weight, ws), wu, s.use_passes)

    def departures():
        # one after another: each robot keeps off the goals of those before it and the starts
        # of those after it, so the orders its crossings force follow one sequence
        ends = endpoint_cells(ps, coord)
        seq = departure_order(coord, ends, ps)
        rng = np.random.default_rng(s.seed)
        for i in range(s.orders):
            if not room() or any(c[0] == 0 for c in cands):
                return
            o = seq if i == 0 else [seq[j] for j in rng.permutation(len(seq))]
            candidate({"order": o},
                      ordered_prices(ps, ends, o, s.goal_weight, min(s.start_weights)), 0.0, 1)

    # the start weights alone first; unsolved, the departure orders; then congestion prices
    first_wus = [w for w in s.use_weights if w == 0] or list(s.use_weights[:1])
    pairs(first_wus)
    if s.orders > 0 and not any(c[0] == 0 for c in cands):
        departures()
    pairs([w for w in s.use_weights if w not in first_wus])
    if not cands:
        return None
    cands.sort(key=lambda x: x[:3])
    best = cands[0]
    made = None
    if best[0] < n0:
        made = best[4]
        fl.start_w = best[3].get("start_weight", min(s.start_weights))
        fl.use_w = best[3].get("use_weight", 0.0)
        fl.order = best[3].get("order")
    return Step(made, "endpoint_aware", {
        "step": "endpoint_aware", "blocking_before": n0,
        "blocking": n_blocking(made if made is not None else coord), "builds": len(cands),
        "start_weight": fl.start_w, "use_weight": fl.use_w,
        "order": None if fl.order is None else [str(r) for r in fl.order]})


def route_prices(fl: Fleet):
    """Step 1's chosen endpoint prices on the current coordination: one field, or one per
    robot for a departure order."""
    s, ps = fl.settings, fl.price_space
    endp = endpoint_prices(ps, fl.coord, s.goal_weight, fl.start_w)
    route = endp if fl.order is None else ordered_prices(
        ps, endpoint_cells(ps, fl.coord), fl.order, s.goal_weight, fl.start_w)
    return endp, route


def repair(fl: Fleet, route_endp) -> Step | None:
    """Step 2: negotiated repair until ``repair_share``, one build a round."""
    s, b = fl.settings, fl.budget
    if not (s.history_weight > 0 and not b.over()):
        return None
    n0 = n_blocking(fl.coord)
    history: dict[RobotId, np.ndarray] = {}
    best, cur, rounds, stall = fl.coord, fl.coord, 0, 0
    stop = b.at(s.repair_share)
    t_round = b.t_build  # [s] the last round (movers, routes, build): the next one's guess
    while n_blocking(cur) and b.fits(t_round, stop) and stall < s.stall_rounds:
        tr = b.now()
        movers = repair_movers(cur, fl.price_space, stop)
        movers = {r: c for r, c in movers.items() if movable(cur, r)}
        if not movers:
            break
        for r, cells in movers.items():
            history.setdefault(r, np.zeros(fl.price_space.n))[cells] += s.history_weight
        cur = fl.build(route_all(cur, fl.price_space, fl.space_of, sorted(movers, key=str),
                                 route_endp, fl.use_w, history, 1, stop))
        rounds += 1
        t_round = max(b.t_build, b.now() - tr)
        if n_blocking(cur) < n_blocking(best):
            best, stall = cur, 0
        else:
            stall += 1
    made = best if n_blocking(best) < n0 else None
    return Step(made, "repair", {"step": "repair", "blocking_before": n0,
                                 "blocking": n_blocking(fl.coord if made is None else made),
                                 "rounds": rounds})


def improve_step(fl: Fleet, endp) -> Step:
    """Step 3: ``improve`` on the robots named in blocking problems, movers first (on grids
    with the fallback, only until ``fallback_share``)."""
    from .replan import improve

    s, b = fl.settings, fl.budget
    n0 = n_blocking(fl.coord)
    kept = 0
    density = fl.price_space.density(endp)
    until = b.at(s.fallback_share) if fl.grid_fallback else b.deadline
    coord = fl.coord   # improve changes it in place
    while not coord.feasible and not b.over(until):
        changed = False
        for r in movers_first(coord):
            if b.over(until):
                break
            if r not in coord.paths or not movable(coord, r):
                continue
            rep = improve(coord, fl.space_of(r).planner(fl.F[r].radius), fl.map, robots=[r],
                          density=density, weight=1.0, penalty=s.improve_penalty, bound=1e6,
                          max_rounds=1, time_budget=max(1e-3, b.left(until)),
                          seed=s.seed, time_limit=max(0.0, b.left(until)))
            kept += len(rep.changes)
            changed |= bool(rep.changes)
        if not changed:
            break
    made = coord if n_blocking(coord) < n0 else None
    return Step(made, "improve", {"step": "improve", "blocking_before": n0,
                                  "blocking": n_blocking(coord), "changes": kept})


def timed_fallback(fl: Fleet) -> Step | None:
    """Step 4: the MAPF solver's plan, on grids, unless timed_first solved it already (two
    builds of longer, timed paths; not the same solver call again)."""
    solved_first = fl.tried is not None and fl.tried.extra.get("solver_solved")
    if not (fl.grid_fallback and fl.budget.affords(3) and not solved_first):
        return None
    fb = fl.timed_plan(fl.budget.deadline)
    ok = fb.coordination is not None and fb.coordination.feasible
    return Step(fb.coordination if ok else None, "timed_paths",
                {"step": "timed_paths", **fb.summary()})


def fleet_time(c) -> float:
    """The fleet's summed time [s]: run without pauses where that is cheap (a few dozen robots;
    the regions' waits then count as they happen), else the expected times."""
    if len(c.paths) > SIMULATE_UP_TO:
        from .replan import expected_times

        return sum(expected_times(c).values())
    from ..executor import Executor

    res = Executor(c, dt=0.1).run()
    if not res.all_arrived:
        return math.inf
    return float(sum(res.arrival_time.values()))


def compare(fl: Fleet) -> Step | None:
    """The current coordination is feasible: with ``compare_timed`` (grids), the solver's plan
    too, the faster one kept, within ``compare_share`` of the limit from now."""
    s, b = fl.settings, fl.budget
    if not (fl.grid_fallback and s.compare_timed is not False):
        return None
    # a build cannot be interrupted: the solver's plan (two builds of longer paths) must fit
    # in the time left, and so must as much as step 1 took
    step1 = next((d["cpu_s"] for d in fl.steps if d["step"] == "endpoint_aware"), 0.0)
    until = b.within(s.compare_share)
    if not b.affords(3, until) or not b.fits(step1, until):
        return None
    fixed_s = fleet_time(fl.coord)
    fb = fl.timed_plan(until)
    ok = fb.coordination is not None and fb.coordination.feasible
    timed_s = fleet_time(fb.coordination) if ok else None
    won = "timed_paths" if ok and timed_s < fixed_s else fl.method
    entry = {"step": "compare_timed", "chosen": won, "fixed": fl.method,
             "fixed_expected_s": round(fixed_s, 4),
             "timed_expected_s": None if timed_s is None else round(timed_s, 4),
             "timed_feasible": ok, "solver_solved": bool(fb.extra.get("solver_solved"))}
    return Step(fb.coordination if won == "timed_paths" else None, "timed_paths", entry)


def run(fl: Fleet) -> FleetPlan:
    """The steps in order, until one gives a feasible coordination (module docstring)."""
    def done() -> FleetPlan:
        fl.take(compare(fl))
        return fl.finish(fl.coord, fl.method)

    if fl.take(shortest(fl)):
        return done()
    step = timed_first(fl)
    if fl.take(step):
        return fl.finish(fl.coord, fl.method)   # the solver's own plan: nothing to compare
    if fl.take(endpoint_aware(fl)):
        return done()
    endp, route_endp = route_prices(fl)
    if fl.take(repair(fl, route_endp)):
        return done()
    if fl.take(improve_step(fl, endp)):
        return done()
    if fl.take(timed_fallback(fl)):
        return fl.finish(fl.coord, fl.method)
    return fl.finish(fl.coord, fl.method, timed_out=fl.budget.over())
