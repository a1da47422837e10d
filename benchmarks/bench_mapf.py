"""CPAD on the MovingAI multi-agent path-finding benchmark (fixed individual paths).

Each agent of a k-agent instance (the first k lines of a scenario file) gets its own shortest
4-connected path on the grid, ignoring the others (BFS, deterministic tie-breaking, see
``_mapf.shortest_path``). The paths go to :func:`cpad.build` and the coordination is executed
by :class:`cpad.executor.Executor`:

* one cell = 1 m, waypoints at cell centres (collinear runs merged);
* one-cell footprint: a disc of radius ``--radius`` (0.45 m) with ``--margin`` (0.05 m), so
  agents on neighbouring cells (1 m apart) do not conflict but two on one cell do;
* unit speed (1 m/s); accelerations of 10 m/s^2 so that a move approximates a unit step (a
  stop and start costs about 0.1 s more than the discrete model);
* stopping distance 0.25 m: a grid agent can stop within a fraction of a cell.

Figures per k (10, 25, 50, 100):

* ``success_all``: share of all instances where every agent reached its goal with no contact,
  no two agents inside one region and no deadlock (an instance the builder calls infeasible
  counts as a failure); ``success_feasible``: the same over the feasible instances. The
  infeasible instances are also executed once as they are (the runtime has nothing to replan
  with; ``--skip-infeasible-runs`` skips this), to show what ignoring the builder's report
  costs: ``infeasible_executed_success``, ``collisions_when_infeasible_executed``;
* ``subset_of_infeasible``: on an infeasible instance, the agents the builder can coordinate
  (agents named in blocking problems dropped, a greedy cover, until feasible): their share and
  the success and cost of executing them;
* ``blocking``: the pairs the builder reports as not resolvable on fixed paths (blocking
  problems: a goal parked in a region another agent must cross while it also starts there,
  two agents starting or parking in one region, forced orders that form a cycle), their count
  and share of all agent pairs and of interacting pairs (pairs sharing a region); replanning
  them is the planning issue's work;
* ``soc_ratio``: sum of costs (sum of arrival times [s] at 1 m/s) over the lower bound (sum of
  the individual 4-connected shortest path lengths); ``makespan`` [s];
* CPU times (``time.process_time``, medians of ``--repeat`` runs): planning (BFS paths and
  :func:`cpad.build`), the execution (the whole simulation) and the arbiter's share of it.

Replanning on (``--replan-k``, default every k): each such instance is built again and,
when infeasible, replanned within ``--replan-time-budget`` CPU seconds (see :func:`replan`), on
a :class:`CellMap` of the grid (1 cell = 1 m, ``bounds = (0, 0, W, H)``) with
:class:`CellPlanner4` (4-connected cell paths, the MAPF moves, so the lower bound stays one).
Every robot keeps one individual path, coordinated by :func:`cpad.build` and the CPAD runtime;
nothing is reserved in space-time. Three steps, each kept only where it lowers the number of
blocking problems:

1. endpoint-aware paths: every robot's cheapest path with other agents' goal cells at
   ``--replan-goal-weight`` metres (they park there for good) and start cells at one of
   ``--replan-start-weights``, with a congestion price of one of ``--replan-use-weights``
   metres per other robot's path on a cell (shared stretches merge regions into long critical
   sections); one :func:`cpad.build` per weight pair, the fewest blocking problems (then the
   lowest expected fleet time) wins, or a candidate with a lower expected time and a few
   blocking problems that step 2 makes feasible;
2. negotiated repair (``--replan-history-weight``): the robots a blocking problem says should
   go round something (the one crossing the other's start or goal, robots pinning a start
   inside a critical section) get a growing price on those cells and are replanned together,
   one build per round, until ``--replan-repair-share`` of the budget;
3. :func:`cpad.planning.improve` on the robots still named in blocking problems (movers
   first), with step 1's cost field as its density; with ``--replan-planner astar8``,
   :class:`cpad.planning.GridAStar` plans this step instead.

The result is executed with the same executor settings. Per k, ``replanned`` gives the share
feasible after replanning, ``success_all``, ``soc_ratio_median``, ``makespan_median``,
replanning CPU time, the blocking pairs before and left, and the fixed-path figures of the same
instances beside them.

Baselines in the same run: the ``fixed`` policy (the lower-priority agent always waits until
the other has passed) on the feasible instances, and pymapf's LaCAM (pure Python, first
solution, not anytime) on every instance when ``pymapf`` is installed: its sum of costs and
makespan [steps] are in the same units (one step = one cell = 1 s).

    python benchmarks/bench_mapf.py [--k 10 25 50 100] [--repeat 3] [--scenarios NAME ...]
                                    [--skip-infeasible-runs] [--no-lacam]
                                    [--replan-k 10 25 50 100] [--replan-planner cells4|astar8]
                                    [--replan-goal-weight 1000]
                                    [--replan-start-weights 10 100 1000]
                                    [--replan-use-weights 0 1 3] [--replan-history-weight 20]
                                    [--replan-time-budget 10]

About 4.5 minutes (wall, 2 shared cores) with the defaults; replanning at k = 100 takes its
whole budget (10 s CPU per instance and repeat).

The last line of stdout is one JSON object with all the figures.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import pathlib
import statistics
import sys
import time
from collections import Counter
from typing import Any, Callable

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import cpad  # noqa: E402
from cpad.executor import Executor  # noqa: E402

import _mapf as M  # noqa: E402
from _data import data_dir  # noqa: E402

SCENARIOS = ("empty-32-32-even-10", "random-32-32-20-even-10", "random-32-32-20-random-1",
             "room-32-32-4-even-10")
PARKED_STUB = 0.01  # [m] length of the path given to an agent whose start is its goal


def median_cpu(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    """Median CPU time [s] of ``repeat`` calls and the last call's result."""
    ts, out = [], None
    for _ in range(max(1, repeat)):
        t0 = time.process_time()
        out = fn()
        ts.append(time.process_time() - t0)
    return statistics.median(ts), out


def plan_paths(grid: M.GridMap, agents: list[M.ScenarioAgent]) -> tuple[dict, dict]:
    """Every agent's own shortest path (cell centres [m]) and its length [cells = m]."""
    paths, lengths = {}, {}
    for i, a in enumerate(agents):
        cells = M.shortest_path(grid, a.start, a.goal)
        lengths[f"a{i}"] = len(cells) - 1
        w = M.cells_to_waypoints(cells)
        if len(w) == 1:
            # Start is goal: a stub path, so the builder sees an agent parked on its cell.
            w = np.vstack([w, w + [PARKED_STUB, 0.0]])
        paths[f"a{i}"] = w
    return paths, lengths


class _ArbiterClock:
    """Adds the CPU time spent in the executor's arbiter's ``report`` and ``update`` calls."""

    def __init__(self, arbiter):
        self.cpu = 0.0
        for name in ("report", "update"):
            setattr(arbiter, name, self._timed(getattr(arbiter, name)))

    def _timed(self, fn):
        def call(*a, **kw):
            t0 = time.process_time()
            try:
                return fn(*a, **kw)
            finally:
                self.cpu += time.process_time() - t0
        return call


def execute(coord, policy: str, args) -> tuple[Any, float]:
    ex = Executor(coord, policy=policy, dt=args.dt, accel=args.accel, decel=args.accel,
                  deadlock_timeout=args.deadlock_timeout)
    clock = _ArbiterClock(ex.arbiter)
    return ex.run(), clock.cpu


def run_figures(res, lb: int) -> dict:
    ok = res.all_arrived and not res.collisions and not res.region_violations and not res.deadlock
    out = {"success": bool(ok), "arrived": int(sum(res.arrived.values())),
           "collisions": res.collisions, "region_violations": res.region_violations,
           "deadlock": bool(res.deadlock), "sim_time_s": round(res.sim_time, 3)}
    if res.all_arrived:
        soc = float(sum(res.arrival_time.values()))
        out.update(soc=round(soc, 3), soc_ratio=round(soc / lb, 4) if lb else None,
                   makespan=round(float(res.makespan), 3))
    return out


def blocking_figures(coord) -> dict:
    robots = list(coord.paths)
    pairs = {frozenset(p.robots) for p in coord.problems if p.blocking and len(p.robots) == 2}
    agents = {r for p in coord.problems if p.blocking for r in p.robots}
    interacting = {frozenset((r.a, r.b)) for r in coord.regions if not r.obstacle}
    n_pairs = len(robots) * (len(robots) - 1) // 2
    kinds = Counter(f"{p.kind.value}{'' if p.blocking else ' (resolved)'}" for p in coord.problems)
    return {
        "blocking_problems": sum(p.blocking for p in coord.problems),
        "blocking_pairs": len(pairs),
        "blocking_pair_share": round(len(pairs) / n_pairs, 4) if n_pairs else 0.0,
        "blocking_share_of_interacting_pairs":
            round(len(pairs) / len(interacting), 4) if interacting else 0.0,
        "agents_in_blocking_share": round(len(agents) / len(robots), 4),
        "hard_cycles": sum(p.kind.value == "hard_cycle" for p in coord.problems),
        "problems_by_kind": dict(sorted(kinds.items())),
    }


def feasible_subset(paths: dict, build: Callable[[dict], Any]) -> tuple[dict, Any]:
    """Drop agents until the builder calls the rest feasible: each round, a greedy cover of the
    blocking problems (the agent named in most of them first), then rebuild."""
    keep = dict(paths)
    while True:
        coord = build(keep)
        drop = blocking_cover(coord)
        if not drop:
            return keep, coord
        keep = {r: w for r, w in keep.items() if r not in drop}


def blocking_cover(coord) -> set:
    """Robots that, once removed, leave none of ``coord``'s blocking problems: a greedy cover,
    the robot named in most blocking problems first (ties by name). Empty when feasible."""
    blocking = [set(p.robots) for p in coord.problems if p.blocking]
    count = Counter(r for b in blocking for r in b)
    drop: set = set()
    for b in blocking:
        if not b & drop:
            drop.add(max(sorted(b, key=str), key=lambda r: count[r]))
    return drop


# --- replanning on -------------------------------------------------------------------------
class CellMap:
    """The MovingAI grid as a planning map (:mod:`cpad.planning.protocol`): 1 cell = 1 m,
    ``bounds = (0, 0, W, H)`` [m]; a disc is free when it overlaps no blocked cell's square and
    stays inside the map (the outside counts as wall)."""

    def __init__(self, grid: M.GridMap, resolution: float = 0.25) -> None:
        self.grid = grid
        self.bounds = (0.0, 0.0, float(grid.width), float(grid.height))
        self.resolution = float(resolution)
        # blocked[y + 1, x + 1]: the grid with a one-cell wall around it
        self._blocked = np.pad(~grid.free, 1, constant_values=True)

    def is_free(self, points: Any, radius: float = 0.0) -> np.ndarray:
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if not (np.isfinite(radius) and 0 <= radius <= 1.0):
            raise ValueError(f"CellMap.is_free: radius must be in [0, 1] m, got {radius!r}")
        W, H = self.grid.width, self.grid.height
        inside = (p[:, 0] >= radius) & (p[:, 0] <= W - radius) & \
                 (p[:, 1] >= radius) & (p[:, 1] <= H - radius)
        free = inside.copy()
        q = p[inside]
        cx, cy = np.floor(q[:, 0]).astype(int), np.floor(q[:, 1]).astype(int)
        ok = np.ones(len(q), dtype=bool)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                x, y = cx + dx, cy + dy
                blocked = self._blocked[np.clip(y + 1, 0, H + 1), np.clip(x + 1, 0, W + 1)]
                # distance from the point to the square [x, x + 1] x [y, y + 1]
                ex = np.maximum.reduce([x - q[:, 0], np.zeros(len(q)), q[:, 0] - (x + 1)])
                ey = np.maximum.reduce([y - q[:, 1], np.zeros(len(q)), q[:, 1] - (y + 1)])
                ok &= ~(blocked & (np.hypot(ex, ey) < radius))
        free[inside] = ok
        return free


class CellPlanner4:
    """4-connected cheapest paths over the MovingAI cells (the moves of the MAPF benchmark, so
    the 4-connected lower bound stays a lower bound): a :class:`cpad.planning.Planner`.

    Edge cost between neighbouring free cells: 1 m x (1 + mean of the cost model's extra at the
    two cell centres). Deterministic (scipy's Dijkstra); ``seed`` is not used.
    """

    name = "cells4"

    def __init__(self, grid: M.GridMap) -> None:
        self.grid = grid
        W, H = grid.width, grid.height
        ids = np.arange(W * H).reshape(H, W)
        f = grid.free
        a = np.concatenate([ids[:, :-1][f[:, :-1] & f[:, 1:]], ids[:-1, :][f[:-1, :] & f[1:, :]]])
        b = np.concatenate([ids[:, 1:][f[:, :-1] & f[:, 1:]], ids[1:, :][f[:-1, :] & f[1:, :]]])
        self._a, self._b = a, b
        xs, ys = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
        self._centres = np.column_stack([xs.ravel(), ys.ravel()])

    def plan(self, start, goal, map=None, cost=None, *, time_budget: float = 1.0, seed: int = 0):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        from cpad.planning import PlanResult, PlanStatus

        t0 = time.perf_counter()
        s = np.asarray(start, dtype=float).ravel()[:2]
        g = np.asarray(goal, dtype=float).ravel()[:2]
        done = lambda st, path=None, c=math.inf: PlanResult(st, path, c, time.perf_counter() - t0)
        sc = (int(math.floor(s[0])), int(math.floor(s[1])))
        gc = (int(math.floor(g[0])), int(math.floor(g[1])))
        if not self.grid.is_free(sc):
            return done(PlanStatus.INVALID_START)
        if not self.grid.is_free(gc):
            return done(PlanStatus.INVALID_GOAL)
        W = self.grid.width
        if sc == gc:
            pts = np.vstack([s, g])
        else:
            n = W * self.grid.height
            e = np.zeros(n) if cost is None or cost.is_length else cost.extra(self._centres)
            w = 1.0 + 0.5 * (e[self._a] + e[self._b])
            G = coo_matrix((np.concatenate([w, w]), (np.concatenate([self._a, self._b]),
                                                     np.concatenate([self._b, self._a]))),
                           shape=(n, n)).tocsr()
            i0, i1 = sc[1] * W + sc[0], gc[1] * W + gc[0]
            dist, pred = dijkstra(G, indices=i0, return_predecessors=True)
            if not np.isfinite(dist[i1]):
                return done(PlanStatus.INFEASIBLE)
            cells, u = [], i1
            while u != i0:
                cells.append((u % W, u // W))
                u = int(pred[u])
            cells.append(sc)
            pts = M.cells_to_waypoints(cells[::-1])
            pts[0], pts[-1] = s, g
        path = cpad.Path(pts, name="cells4 path")
        c = path.length if cost is None else cost.path_cost(path.points)
        return done(PlanStatus.EXACT, path, c)


def _cell_field(grid: M.GridMap, mask: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """``density(points)``: the value of ``mask[y, x]`` of the cell under each point."""
    def density(points: np.ndarray) -> np.ndarray:
        q = np.asarray(points, dtype=float).reshape(-1, 2)
        ix = np.clip(np.floor(q[:, 0]).astype(int), 0, grid.width - 1)
        iy = np.clip(np.floor(q[:, 1]).astype(int), 0, grid.height - 1)
        return mask[iy, ix]
    return density


def endpoint_mask(grid: M.GridMap, coord, goal_weight: float, start_weight: float) -> np.ndarray:
    """Extra cost [m per crossed cell], ``[y, x]``: ``goal_weight`` on every agent's goal cell
    (an agent parks there for good: crossing it forces an order, and two such orders can form
    a cycle), ``start_weight`` on every start cell (crossing it chains the crosser's first
    critical section to the starter's), the larger where a cell is both. A robot's own start
    and goal lie on all of its paths: a constant, no effect on its choice."""
    mask = np.zeros((grid.height, grid.width))
    for p in coord.paths.values():
        for (x, y), w in ((p.start, start_weight), (p.goal, goal_weight)):
            iy, ix = int(math.floor(y)), int(math.floor(x))
            mask[iy, ix] = max(mask[iy, ix], w)
    return mask


def endpoint_density(grid: M.GridMap, coord, goal_weight: float,
                     start_weight: float) -> Callable[[np.ndarray], np.ndarray]:
    """:func:`endpoint_mask` as a cost field for ``improve``'s ``density`` (with ``weight``
    1)."""
    return _cell_field(grid, endpoint_mask(grid, coord, goal_weight, start_weight))


def _n_blocking(coord) -> int:
    return sum(p.blocking for p in coord.problems)


def _cells_of(grid: M.GridMap, path) -> np.ndarray:
    """Flat indices of the cells a 4-connected cell path visits."""
    pts = path.resample(0.5).points if path.length > 2 * PARKED_STUB else path.points
    c = np.floor(pts).astype(int)
    return np.unique(c[:, 1] * grid.width + c[:, 0])


def endpoint_aware_paths(coord, grid: M.GridMap, planner, goal_weight: float,
                         start_weight: float, use_weight: float, passes: int) -> dict:
    """Individual paths that keep off other agents' endpoints and, with ``use_weight`` > 0,
    spread out: each robot in turn (``passes`` times over the fleet) gets its cheapest path
    with :func:`endpoint_mask` plus ``use_weight`` metres per other robot whose current path
    visits a cell (a congestion price, as in negotiated-congestion routing: shared stretches
    make long critical sections, where robots wait for each other). Every path is still
    planned alone and coordinated by :func:`cpad.build`; nothing is reserved in time.
    Returns robot -> (N, 2) waypoints [m]; robots parked on their start keep their stub."""
    from cpad.planning import CostModel

    endp = endpoint_mask(grid, coord, goal_weight, start_weight).ravel()
    cur = dict(coord.paths)
    use = np.zeros(grid.width * grid.height)
    cells = {r: _cells_of(grid, p) for r, p in cur.items()}
    for c in cells.values():
        use[c] += 1
    movable = [r for r, p in cur.items() if p.length > 2 * PARKED_STUB]
    for _ in range(max(1, passes) if use_weight > 0 else 1):
        for r in movable:
            use[cells[r]] -= 1
            mask = (endp + use_weight * use).reshape(grid.height, grid.width)
            res = planner.plan(cur[r].start, cur[r].goal, None,
                               CostModel(1.0, _cell_field(grid, mask)))
            if res:
                cur[r] = res.path
                cells[r] = _cells_of(grid, res.path)
            use[cells[r]] += 1
    return {r: p.points for r, p in cur.items()}


def movers_first(coord) -> list:
    """Robots named in blocking problems, the ones whose path runs into the other robot's
    start or goal first: for a pair where one robot starts (or parks) inside the region and the
    other only crosses it, the crosser gets the replan (the starter or parker cannot move its
    endpoints); then by the number of blocking problems naming it, then by name."""
    mover: Counter = Counter()
    named: Counter = Counter()
    for p in coord.problems:
        if not p.blocking:
            continue
        for r in p.robots:
            named[r] += 1
        if p.region is None or len(p.robots) != 2:
            continue
        try:
            reg = coord.region(p.region)
        except KeyError:
            continue
        for r in p.robots:
            iv, L = reg.interval(r), coord.paths[r].length
            if iv.lo > 1e-6 and iv.hi < L - 1e-6:  # crosses: neither starts nor parks in it
                mover[r] += 1
    return sorted(named, key=lambda r: (-mover[r], -named[r], str(r)))


def _crosses(coord, reg, r) -> bool:
    """``r`` passes through region ``reg``: it neither starts nor parks inside it."""
    iv = reg.interval(r)
    return iv.lo > 1e-6 and iv.hi < coord.paths[r].length - 1e-6


def _stretch_cells(grid: M.GridMap, coord, reg, who) -> np.ndarray:
    """Flat indices of the cells of ``who``'s stretch of region ``reg``."""
    p, iv = coord.paths[who], reg.interval(who)
    lo, hi = max(0.0, iv.lo), min(p.length, iv.hi)
    q = p.slice(lo, hi).resample(0.5).points if hi > lo else p.point_at(lo)[None, :]
    c = np.floor(q).astype(int)
    return np.unique(c[:, 1] * grid.width + c[:, 0])


def repair_movers(coord, grid: M.GridMap) -> dict:
    """Who should go round what, for each blocking problem: robot -> cells to price.

    A region of a blocking pair where one robot crosses and the other starts or parks: the
    crosser, round the other's stretch (both, round each other's, when neither crosses). Two
    robots whose first sections share a region: also every robot crossing either one's start
    cell (that crossing is what pins the start inside a critical section), round that start.
    A cycle of forced orders: every robot of it that crosses a region of the cycle."""
    out: dict = {}

    def add(r, cells):
        out[r] = np.union1d(out.get(r, np.zeros(0, dtype=int)), cells)

    for p in coord.problems:
        if not p.blocking or p.region is None:
            continue
        try:
            reg = coord.region(p.region)
        except KeyError:
            continue
        pair = [r for r in (reg.a, reg.b) if r in coord.paths]
        if len(pair) == 2:
            movers = [r for r in pair if _crosses(coord, reg, r)] or pair
            for r in movers:
                add(r, _stretch_cells(grid, coord, reg, reg.other(r)))
        if p.kind.value != "start_in_region":
            continue
        for x in p.robots:
            secs = coord.sections.get(x) or []
            if not secs:
                continue
            for rid in secs[0].regions:
                g = coord.region(rid)
                z = g.other(x)
                if g.obstacle or g.interval(x).lo > 1e-6 or z in p.robots:
                    continue
                if _crosses(coord, g, z):
                    add(z, _stretch_cells(grid, coord, g, x))
    return out


def repair_paths(coord, grid: M.GridMap, planner, build: Callable[[dict], Any],
                 endpoints: np.ndarray, use_weight: float, history_weight: float,
                 deadline: float) -> tuple:
    """Negotiated repair of the blocking problems left, as in negotiated-congestion routing:
    each round, every robot :func:`repair_movers` names gets ``history_weight`` metres more on
    the cells it should go round (a history that only grows), all of them are replanned alone
    (``endpoints`` + congestion + own history) and the fleet is built again. Rounds stop when
    none is left or at ``deadline`` (process time [s]); the build with the fewest blocking
    problems is returned: ``(coordination, rounds)``."""
    from cpad.planning import CostModel

    W, H = grid.width, grid.height
    history: dict = {}
    best, cur, rounds = coord, coord, 0
    while _n_blocking(cur) and time.process_time() < deadline:
        movers = repair_movers(cur, grid)
        if not movers:
            break
        for r, cells in movers.items():
            history.setdefault(r, np.zeros(W * H))[cells] += history_weight
        visits = {r: _cells_of(grid, p) for r, p in cur.paths.items()}
        use = np.zeros(W * H)
        for c in visits.values():
            use[c] += 1
        paths = {r: p.points for r, p in cur.paths.items()}
        for r in sorted(movers, key=str):
            p = cur.paths[r]
            if p.length <= 2 * PARKED_STUB:
                continue
            use[visits[r]] -= 1
            mask = (endpoints + use_weight * use + history[r]).reshape(H, W)
            res = planner.plan(p.start, p.goal, None, CostModel(1.0, _cell_field(grid, mask)))
            if res:
                paths[r] = res.path.points
                visits[r] = _cells_of(grid, res.path)
            use[visits[r]] += 1
        cur = build(paths)
        rounds += 1
        if _n_blocking(cur) < _n_blocking(best):
            best = cur
    return best, rounds


def replan(coord, grid: M.GridMap, args, build: Callable[[dict], Any] | None = None) -> tuple:
    """Replan the robots of an infeasible coordination; returns ``(coordination, counts)``
    (``coord`` itself is changed in place by step 3 only).

    1. Endpoint-aware paths (when ``build`` is given and ``--replan-start-weights`` is not
       empty): :func:`endpoint_aware_paths` for each pair of start and use weights, one fresh
       ``build`` each; the fewest blocking problems, then the lowest summed
       :func:`cpad.planning.expected_times`, is kept if it leaves fewer than ``coord``. When
       that one is feasible, up to ``--replan-finish-tries`` candidates with a lower expected
       time and at most ``--replan-finish-blocking`` blocking problems are repaired (step 2,
       half the budget between them) and the fastest that ends feasible is kept instead.
    2. :func:`repair_paths` (``--replan-history-weight`` > 0) until ``--replan-repair-share``
       of the budget.
    3. :func:`cpad.planning.improve` on the robots still named in blocking problems, one call
       per robot (``robots=[r]``, ``max_rounds=1``) in :func:`movers_first` order (the budget
       is checked between calls), step 1's cost field as its ``density``, in passes until a
       pass keeps no change, no blocking problem is left, or ``--replan-time-budget`` CPU
       seconds (all steps) are spent. ``improve`` undoes a rejected plan exactly, so one call
       over many robots would be safe too (the stale region ids it once raised ``KeyError`` on
       are gone since commit dc31ea1); per-robot calls keep the movers-first order.

    Counts: ``changes`` kept by ``improve``, planner ``attempts`` and ``unchanged`` plans,
    ``endpoint_aware`` (step 1 kept: its weights, blocking problems before/after, whether it
    was a candidate repaired to feasible),
    ``repair`` (rounds, blocking problems before/after), ``stopped``: "resolved",
    "no_change" or "budget".
    """
    from cpad.planning import GridAStar, expected_times, improve

    t0 = time.process_time()
    cmap = CellMap(grid, args.replan_resolution)
    planner = CellPlanner4(grid) if args.replan_planner == "cells4" else \
        (lambda r: GridAStar(r, resolution=args.replan_resolution))
    cells = CellPlanner4(grid)
    out: dict[str, Any] = {"changes": 0, "attempts": 0, "unchanged": 0, "endpoint_aware": None,
                           "repair": None}
    start_w = use_w = 0.0
    budget = args.replan_time_budget

    def repair(c, ws, wu, deadline):
        mask = endpoint_mask(grid, c, args.replan_goal_weight, ws).ravel()
        return repair_paths(c, grid, cells, build, mask, wu, args.replan_history_weight,
                            deadline)

    if build is not None and args.replan_start_weights and not coord.feasible:
        cands = []  # (blocking problems, expected fleet time [s], (ws, wu), coordination)
        for ws, wu in itertools.product(args.replan_start_weights, args.replan_use_weights):
            c = build(endpoint_aware_paths(coord, grid, cells, args.replan_goal_weight, ws, wu,
                                           args.replan_use_passes))
            cands.append((_n_blocking(c), sum(expected_times(c).values()), (ws, wu), c))
        # fewest blocking problems, then the fleet's expected time (waits included)
        cands.sort(key=lambda x: x[:2])
        best, finished = cands[0], None
        if best[0] == 0 and args.replan_history_weight > 0:
            # Candidates that look faster but keep a few blocking problems: repaired, one kept
            # if it ends feasible with a lower expected time.
            tries = sorted((x for x in cands if 0 < x[0] <= args.replan_finish_blocking
                            and x[1] < best[1]), key=lambda x: x[1])[:args.replan_finish_tries]
            for n, _, (ws, wu), c in tries:
                deadline = min(t0 + args.replan_repair_share * budget,
                               time.process_time() + budget / (2 * args.replan_finish_tries))
                if time.process_time() >= deadline:
                    break
                fixed, _ = repair(c, ws, wu, deadline)
                et = sum(expected_times(fixed).values())
                if fixed.feasible and et < best[1]:
                    best, finished = (0, et, (ws, wu), fixed), n
        if best[0] < _n_blocking(coord):
            out["endpoint_aware"] = {"start_weight": best[2][0], "use_weight": best[2][1],
                                     "blocking_before": _n_blocking(coord),
                                     "blocking_after": best[0] if finished is None
                                     else finished, "repaired_to_feasible": finished is not None}
            (start_w, use_w), coord = best[2], best[3]
    if build is not None and args.replan_history_weight > 0 and not coord.feasible:
        n0 = _n_blocking(coord)
        coord, rounds = repair(coord, start_w, use_w, t0 + args.replan_repair_share * budget)
        out["repair"] = {"rounds": rounds, "blocking_before": n0,
                         "blocking_after": _n_blocking(coord)}
    w_goal = args.replan_goal_weight
    density = endpoint_density(grid, coord, w_goal, start_w) if (w_goal or start_w) else None
    while True:
        named = movers_first(coord)
        if not named:
            return coord, out | {"stopped": "resolved"}
        changed = False
        for r in named:
            if time.process_time() - t0 > args.replan_time_budget:
                return coord, out | {"stopped": "budget"}
            if r not in coord.paths:
                continue
            rep = improve(coord, planner, cmap, robots=[r], bound=args.replan_bound,
                          density=density, weight=1.0, penalty=args.replan_penalty,
                          max_rounds=1, time_budget=5.0)
            out["attempts"] += rep.attempts
            out["unchanged"] += rep.unchanged
            out["changes"] += len(rep.changes)
            changed |= bool(rep.changes)
        if not changed:
            return coord, out | {"stopped": "no_change"}


def replan_figures(build: Callable[[], Any], grid: M.GridMap, lb: int, args) -> dict:
    """Fresh coordination, replanned; CPU time median of ``--repeat`` runs; then executed."""
    ts = []
    for _ in range(max(1, args.repeat)):
        coord = build()
        t0 = time.process_time()
        coord, stats = replan(coord, grid, args, build)
        ts.append(time.process_time() - t0)
    bf = blocking_figures(coord)
    out: dict[str, Any] = {
        "feasible": coord.feasible, **stats, "replan_cpu_s": round(statistics.median(ts), 4),
        "blocking_problems": bf["blocking_problems"], "blocking_pairs": bf["blocking_pairs"],
        "path_length_sum": round(sum(p.length for p in coord.paths.values()), 3)}
    if coord.feasible:
        res, _ = execute(coord, "cpad", args)
        out |= run_figures(res, lb)
    else:
        out["success"] = False
    return out


def lacam_figures(pymapf, grid: M.GridMap, agents, lb: int, args) -> dict:
    g = pymapf.GridMap((~grid.free).astype(int).tolist())
    # pymapf cells are (row, column).
    prob = pymapf.MAPFProblem(g, [pymapf.Agent(f"a{i}", (a.start[1], a.start[0]),
                                               (a.goal[1], a.goal[0]))
                                  for i, a in enumerate(agents)])
    cpu, sol = median_cpu(lambda: pymapf.LaCAM(time_limit=args.lacam_time_limit, seed=0)
                          .solve(prob), args.repeat)
    if sol is None:
        return {"solved": False, "cpu_s": round(cpu, 4)}
    valid = sol.is_valid()
    return {"solved": bool(valid), "valid": bool(valid), "soc": int(sol.sum_of_costs),
            "soc_ratio": round(sol.sum_of_costs / lb, 4) if lb else None,
            "makespan": int(sol.makespan), "cpu_s": round(cpu, 4)}


def one_instance(scen_name: str, k: int, grid, agents, pymapf, args) -> dict:
    inst = M.instance(grid, agents, k, source=f"{scen_name}.scen")
    plan_cpu, (paths, lengths) = median_cpu(lambda: plan_paths(grid, inst), args.repeat)
    lb = sum(lengths.values())
    foot = cpad.Footprint(args.radius)

    def build(p=paths):
        return cpad.build(p, foot, margin=args.margin,
                          stopping_distance=args.stopping_distance, speeds=1.0)

    build_cpu, coord = median_cpu(build, args.repeat)
    row: dict[str, Any] = {
        "scenario": scen_name, "map": grid.name, "k": k, "lower_bound": lb,
        "regions": len(coord.regions), "checkpoints": len(coord.checkpoints),
        "feasible": coord.feasible, **blocking_figures(coord),
        "plan_cpu_s": round(plan_cpu + build_cpu, 4), "build_cpu_s": round(build_cpu, 4),
    }
    # Feasible instances are executed --repeat times; infeasible ones count as failures and are
    # executed once, as they are, as a diagnostic (not with --skip-infeasible-runs).
    reps = args.repeat if coord.feasible else int(not args.skip_infeasible_runs)
    ts = []
    for _ in range(reps):
        t0 = time.process_time()
        res, arb_cpu = execute(coord, "cpad", args)
        ts.append((time.process_time() - t0, arb_cpu))
    if reps:
        row["cpad"] = run_figures(res, lb) | {
            "run_cpu_s": round(statistics.median(t for t, _ in ts), 4),
            "arbiter_cpu_s": round(statistics.median(a for _, a in ts), 4), "runs": reps}
    else:
        row["cpad"] = {"success": False, "executed": False}
    if coord.feasible:
        res_f, _ = execute(coord, "fixed", args)
        row["fixed"] = run_figures(res_f, lb)
    else:
        # The agents the builder can coordinate on fixed paths, the others left to replanning.
        sub_paths, sub = feasible_subset(paths, build)
        sub_lb = sum(lengths[r] for r in sub_paths)
        res_s, _ = execute(sub, "cpad", args)
        row["subset"] = {"agents": len(sub_paths), "agents_share": round(len(sub_paths) / k, 4),
                         "lower_bound": sub_lb} | run_figures(res_s, sub_lb)
    if k in args.replan_k:
        row["replanned"] = replan_figures(build, grid, lb, args)
    if pymapf is not None:
        row["lacam"] = lacam_figures(pymapf, grid, inst, lb, args)
    return row


def _median(xs):
    xs = [x for x in xs if x is not None]
    return round(statistics.median(xs), 4) if xs else None


def summarise(rows: list[dict]) -> dict:
    out = {}
    for k, grp in itertools.groupby(sorted(rows, key=lambda r: r["k"]), key=lambda r: r["k"]):
        grp = list(grp)
        feas = [r for r in grp if r["feasible"]]
        ok = [r for r in grp if r["cpad"]["success"]]
        s = {
            "instances": len(grp),
            "feasible": len(feas),
            "infeasible_share": round(1 - len(feas) / len(grp), 4),
            "success_all": round(len(ok) / len(grp), 4),
            "success_feasible": round(sum(r["cpad"]["success"] for r in feas) / len(feas), 4)
            if feas else None,
            "infeasible_executed": sum(r["cpad"].get("runs", 0) > 0 for r in grp
                                       if not r["feasible"]),
            "infeasible_executed_success": sum(r["cpad"]["success"] for r in grp
                                               if not r["feasible"]),
            "blocking_pairs_median": _median([r["blocking_pairs"] for r in grp]),
            "blocking_pair_share_median": _median([r["blocking_pair_share"] for r in grp]),
            "agents_in_blocking_share_median":
                _median([r["agents_in_blocking_share"] for r in grp]),
            "soc_ratio_median": _median([r["cpad"].get("soc_ratio") for r in ok]),
            "makespan_median": _median([r["cpad"].get("makespan") for r in ok]),
            "plan_cpu_s_median": _median([r["plan_cpu_s"] for r in grp]),
            "run_cpu_s_median": _median([r["cpad"].get("run_cpu_s") for r in grp]),
            "arbiter_cpu_s_median": _median([r["cpad"].get("arbiter_cpu_s") for r in grp]),
            "collisions_when_infeasible_executed": sum(r["cpad"].get("collisions", 0)
                                                       for r in grp if not r["feasible"]),
        }
        subs = [r["subset"] for r in grp if "subset" in r]
        if subs:
            s["subset_of_infeasible"] = {
                "instances": len(subs),
                "agents_share_median": _median([x["agents_share"] for x in subs]),
                "success": round(sum(x["success"] for x in subs) / len(subs), 4),
                "soc_ratio_median": _median([x.get("soc_ratio") for x in subs]),
            }
        fixed = [r["fixed"] for r in feas if "fixed" in r]
        if fixed:
            s["fixed_success"] = round(sum(f["success"] for f in fixed) / len(fixed), 4)
            s["fixed_soc_ratio_median"] = _median([f.get("soc_ratio") for f in fixed])
            s["cpad_soc_ratio_median_same_instances"] = _median(
                [r["cpad"].get("soc_ratio") for r in feas if "fixed" in r])
        rp = [r["replanned"] for r in grp if "replanned" in r]
        if rp:
            rok = [x for x in rp if x["success"]]
            s["replanned"] = {
                "instances": len(rp),
                "feasible_share": round(sum(x["feasible"] for x in rp) / len(rp), 4),
                "success_all": round(len(rok) / len(rp), 4),
                "soc_ratio_median": _median([x.get("soc_ratio") for x in rok]),
                "makespan_median": _median([x.get("makespan") for x in rok]),
                "replan_cpu_s_median": _median([x["replan_cpu_s"] for x in rp]),
                "replan_cpu_s_max": max(x["replan_cpu_s"] for x in rp),
                "changes_median": _median([x["changes"] for x in rp]),
                "endpoint_aware_kept": sum(x.get("endpoint_aware") is not None for x in rp),
                "repair_rounds_median": _median([(x.get("repair") or {}).get("rounds", 0)
                                                 for x in rp]),
                "blocking_pairs_before_median":
                    _median([r["blocking_pairs"] for r in grp if "replanned" in r]),
                "blocking_pairs_left_median": _median([x["blocking_pairs"] for x in rp]),
                "blocking_pairs_left_total": sum(x["blocking_pairs"] for x in rp),
                "collisions": sum(x.get("collisions", 0) for x in rp),
                "stopped": dict(sorted(Counter(x["stopped"] for x in rp).items())),
                # beside it, the fixed paths on the same instances
                "fixed_paths_success_all": round(
                    sum(r["cpad"]["success"] for r in grp if "replanned" in r) / len(rp), 4),
                "fixed_paths_soc_ratio_median": _median(
                    [r["cpad"].get("soc_ratio") for r in grp
                     if "replanned" in r and r["cpad"]["success"]]),
                "soc_ratio_median_where_both_succeeded": {
                    "fixed_paths": _median([r["cpad"].get("soc_ratio") for r in grp
                                            if r.get("replanned", {}).get("success")
                                            and r["cpad"]["success"]]),
                    "replanned": _median([r["replanned"].get("soc_ratio") for r in grp
                                          if r.get("replanned", {}).get("success")
                                          and r["cpad"]["success"]])},
            }
        lac = [r["lacam"] for r in grp if "lacam" in r]
        if lac:
            s["lacam"] = {
                "solved": round(sum(x["solved"] for x in lac) / len(lac), 4),
                "soc_ratio_median": _median([x.get("soc_ratio") for x in lac]),
                "makespan_median": _median([x.get("makespan") for x in lac]),
                "cpu_s_median": _median([x["cpu_s"] for x in lac]),
                "soc_ratio_median_where_cpad_succeeded":
                    _median([r["lacam"].get("soc_ratio") for r in ok if "lacam" in r]),
            }
        out[str(k)] = s
    return out


def load_pymapf(enabled: bool):
    if not enabled:
        return None, "disabled (--no-lacam)"
    try:
        import pymapf
    except ImportError as e:
        return None, f"not installable: {e}"
    return pymapf, f"pymapf {pymapf.__version__}: LaCAM, first solution, seed 0"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--k", type=int, nargs="+", default=[10, 25, 50, 100])
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS),
                    help="scenario file names (without .scen) in mapf/scen")
    ap.add_argument("--repeat", type=int, default=3, help="runs per CPU-time median")
    ap.add_argument("--radius", type=float, default=0.45, help="footprint radius [m]")
    ap.add_argument("--margin", type=float, default=0.05, help="[m]")
    ap.add_argument("--stopping-distance", type=float, default=0.25, help="[m]")
    ap.add_argument("--accel", type=float, default=10.0, help="accel = decel [m/s^2]")
    ap.add_argument("--dt", type=float, default=0.1, help="executor step [s]")
    ap.add_argument("--deadlock-timeout", type=float, default=10.0, help="[s]")
    ap.add_argument("--lacam-time-limit", type=float, default=30.0, help="[s]")
    ap.add_argument("--no-lacam", action="store_true")
    ap.add_argument("--skip-infeasible-runs", action="store_true",
                    help="do not execute the instances the builder calls infeasible")
    ap.add_argument("--replan-k", type=int, nargs="*", default=[10, 25, 50, 100],
                    help="k values whose instances are also run with replanning on")
    ap.add_argument("--replan-planner", choices=("cells4", "astar8"), default="cells4",
                    help="cells4: 4-connected cell paths (MAPF moves); astar8: cpad.planning."
                         "GridAStar (8-connected, shortened: not bound by the 4-connected "
                         "lower bound)")
    ap.add_argument("--replan-resolution", type=float, default=0.25,
                    help="[m] raster of the planning map (astar8 plans on it; at 0.25 or "
                         "0.5 no raster centre in a one-cell corridor fits a 0.45 m disc, so "
                         "astar8 cannot use such corridors: use 1.0 with astar8)")
    ap.add_argument("--replan-penalty", type=float, default=20.0,
                    help="[m/m] improve()'s extra cost inside a contested region")
    ap.add_argument("--replan-bound", type=float, default=1e6,
                    help="[s] improve()'s expected-wait bound (large: replan only robots "
                         "named in blocking problems)")
    ap.add_argument("--replan-goal-weight", type=float, default=1000.0,
                    help="[m] extra cost of crossing another agent's goal cell on a replan")
    ap.add_argument("--replan-start-weights", type=float, nargs="*", default=[10.0, 100.0, 1000.0],
                    help="[m] extra costs of crossing another agent's start cell tried by the "
                         "endpoint-aware step (the fewest blocking problems wins; none: skip "
                         "that step, improve() alone with start weight 0)")
    ap.add_argument("--replan-use-weights", type=float, nargs="+", default=[0.0, 1.0, 3.0],
                    help="[m] congestion prices (per other robot's path on a cell) tried with "
                         "each start weight by the endpoint-aware step")
    ap.add_argument("--replan-use-passes", type=int, default=2,
                    help="passes over the fleet of the congestion-priced step")
    ap.add_argument("--replan-history-weight", type=float, default=20.0,
                    help="[m] per repair round on the cells a robot named in a blocking "
                         "problem should go round (0: no repair step)")
    ap.add_argument("--replan-finish-blocking", type=int, default=5,
                    help="when an endpoint-aware candidate is feasible, candidates with a lower "
                         "expected fleet time and at most this many blocking problems are "
                         "repaired too, and one kept if it ends feasible and still faster")
    ap.add_argument("--replan-finish-tries", type=int, default=3,
                    help="at most this many such candidates, each with half the budget / tries")
    ap.add_argument("--replan-repair-share", type=float, default=0.7,
                    help="share of --replan-time-budget after which the repair step stops "
                         "and improve() takes the rest")
    ap.add_argument("--replan-time-budget", type=float, default=10.0,
                    help="[s] CPU per instance, checked between improve() calls")
    args = ap.parse_args(argv)
    if args.radius * 2 + args.margin > 1.0 + 1e-9:
        ap.error("2 * radius + margin must be at most 1 m: agents on neighbouring cells "
                 "would conflict")
    root = data_dir() / "mapf"
    pymapf, pymapf_note = load_pymapf(not args.no_lacam)
    rows = []
    t_start = time.perf_counter()
    for scen_name in args.scenarios:
        agents = M.load_scenario(root / "scen" / f"{scen_name}.scen")
        grid = M.load_map(root / "maps" / agents[0].map_name)
        for k in args.k:
            row = one_instance(scen_name, k, grid, agents, pymapf, args)
            rows.append(row)
            c = row["cpad"]
            lac = row.get("lacam", {})
            sub = row.get("subset", {})
            print(f"{scen_name} k={k}: feasible={row['feasible']} blocking_pairs="
                  f"{row['blocking_pairs']} | cpad success={c['success']} "
                  f"soc_ratio={c.get('soc_ratio')} makespan={c.get('makespan')} "
                  f"collisions={c.get('collisions')} plan_cpu={row['plan_cpu_s']}s "
                  f"run_cpu={c.get('run_cpu_s')}s | feasible subset: {sub.get('agents', k)} "
                  f"agents success={sub.get('success', c['success'])} "
                  f"soc_ratio={sub.get('soc_ratio', c.get('soc_ratio'))} | lacam "
                  f"soc_ratio={lac.get('soc_ratio')} makespan={lac.get('makespan')} "
                  f"cpu={lac.get('cpu_s')}s", flush=True)
            if "replanned" in row:
                rp = row["replanned"]
                print(f"  replanned: feasible={rp['feasible']} success={rp['success']} "
                      f"blocking_pairs {row['blocking_pairs']} -> {rp['blocking_pairs']} "
                      f"endpoint_aware={rp.get('endpoint_aware')} repair={rp.get('repair')} "
                      f"changes={rp['changes']} attempts={rp['attempts']} "
                      f"stopped={rp['stopped']} soc_ratio={rp.get('soc_ratio')} "
                      f"makespan={rp.get('makespan')} cpu={rp['replan_cpu_s']}s", flush=True)
    result = {
        "benchmark": "mapf",
        "settings": {"radius_m": args.radius, "margin_m": args.margin,
                     "stopping_distance_m": args.stopping_distance, "speed_mps": 1.0,
                     "accel_mps2": args.accel, "dt_s": args.dt, "repeat": args.repeat,
                     "deadlock_timeout_s": args.deadlock_timeout,
                     "lower_bound": "sum of 4-connected shortest path lengths [m = s]",
                     "replanning": {
                         "k": args.replan_k, "planner": args.replan_planner,
                         "map_resolution_m": args.replan_resolution,
                         "penalty_m_per_m": args.replan_penalty, "bound_s": args.replan_bound,
                         "goal_weight_m": args.replan_goal_weight,
                         "start_weights_m": args.replan_start_weights,
                         "use_weights_m": args.replan_use_weights,
                         "use_passes": args.replan_use_passes,
                         "history_weight_m": args.replan_history_weight,
                         "repair_share_of_budget": args.replan_repair_share,
                         "finish_blocking": args.replan_finish_blocking,
                         "finish_tries": args.replan_finish_tries,
                         "calls": "endpoint-aware paths of every robot and one cpad.build per "
                                  "start weight (kept if fewer blocking problems), then one "
                                  "improve(robots=[r], max_rounds=1) per robot named in a "
                                  "blocking problem, movers first, passes until no change",
                         "time_budget_cpu_s_per_instance": args.replan_time_budget,
                         "what": "cpad.planning.improve on a fresh cpad.build of the same "
                                 "paths, then the same executor settings"}},
        "pymapf": pymapf_note,
        "by_k": summarise(rows),
        "instances": rows,
        "wall_s": round(time.perf_counter() - t_start, 1),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
