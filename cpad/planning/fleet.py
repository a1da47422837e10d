"""From starts and goals to a coordinated fleet: :func:`plan_fleet`.

Every robot gets its own path, :func:`cpad.build` coordinates them, and what the builder calls
blocking (a start or a goal inside another robot's region, two robots starting or parking in one
region, forced orders that form a cycle) is repaired by replanning paths, never by reserving
space-time, in four steps, each kept only where it lowers the number of blocking problems:

1. **endpoint-aware paths**: each robot's cheapest path with other robots' goals priced at
   ``goal_weight`` metres (they park there for good: crossing one forces an order, and such
   orders can form a cycle) and their starts at one of ``start_weights`` (crossing one chains
   the crosser's first critical section to the starter's), plus a congestion price of one of
   ``use_weights`` metres per other robot's path on a cell (shared stretches merge regions into
   long critical sections), in ``use_passes`` passes over the fleet; one build per weight pair,
   the fewest blocking problems, then the lowest expected fleet time
   (:func:`~cpad.planning.expected_times`), wins; when no start weight alone is feasible,
   **departure orders** too (prioritized planning for robots that go one after another: each keeps off
   the goals of the robots before it and the starts of those after it, :func:`ordered_prices`,
   so the orders its crossings force all follow one sequence);
2. **negotiated repair** (as in negotiated-congestion routing, PathFinder): the robots a
   blocking problem says should go round something (:func:`repair_movers`) get a growing
   history price on those cells and are replanned together, one build a round;
3. :func:`~cpad.planning.improve` on the robots still named in blocking problems, **movers
   first** (:func:`movers_first`), with step 1's price field as its density;
4. on grid maps (:class:`~cpad.planning.CellMap`, a MovingAI map), when fixed paths stay
   infeasible: a MAPF solver's timed plan (:mod:`cpad.planning.lacam`) executed by the CPAD
   runtime on trails in the solver's order (:func:`~cpad.planning.from_timed_paths`); with
   ``timed_first`` (the default) this step comes first, as soon as the shortest paths are not
   feasible; and when
   steps 1-3 did find a feasible coordination, with ``compare_timed`` and time left, the
   solver's plan too, the one with the lower expected fleet time kept (a MAPF solver's plan
   is often the faster one in crowds: its waits are planned, not left to the regions).

Paths run over a grid of cells: on a :class:`~cpad.planning.CellMap` 4-connected moves between
cell centres (the MAPF moves), on any other map the 8-connected
:class:`~cpad.planning.GridDijkstra` over the map's raster for each footprint, shortened.
Deterministic for a seed; the time limit is CPU time, checked between path queries and builds.

Longer than 600 lines, as one module: the four steps share one price field, one candidate
record and one time budget, and reading them in order is reading the pipeline.
"""

from __future__ import annotations

import itertools
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..errors import InputError
from ..geometry import Footprint, Path
from ..types import Problem, RobotId
from .cells import PARKED_STUB, Cells4, Raster8, Space
from .maps import as_cell_map
from .protocol import check_point

__all__ = ["plan_fleet", "FleetPlan", "FleetStatus", "movers_first", "repair_movers",
           "departure_order", "ordered_prices", "PARKED_STUB"]



class FleetStatus(str, Enum):
    """Outcome of :func:`plan_fleet`; truthy only for a feasible coordination."""

    FEASIBLE = "feasible"      # every blocking problem resolved
    INFEASIBLE = "infeasible"  # repair stopped with blocking problems left (see problems)
    TIMEOUT = "timeout"        # the time limit ran out with blocking problems left

    def __bool__(self) -> bool:
        return self is FleetStatus.FEASIBLE


@dataclass
class FleetPlan:
    """What :func:`plan_fleet` returns.

    ``coordination``: the feasible one, or the build with the fewest blocking problems;
    ``method``: the step that made it ("shortest", "endpoint_aware", "repair", "improve",
    "timed_paths"); ``changed``: robot -> the step that gave it a path other than its first
    one; ``problems``: blocking problems left (robots and places); ``steps``: per step, its
    blocking problems before and after, what it did and its CPU time; ``cpu_s``: CPU time [s].
    """

    status: FleetStatus
    coordination: Any
    method: str
    changed: dict[RobotId, str] = field(default_factory=dict)
    problems: list[Problem] = field(default_factory=list)
    steps: list[dict[str, Any]] = field(default_factory=list)
    cpu_s: float = 0.0

    def __bool__(self) -> bool:
        return bool(self.status)

    @property
    def why(self) -> str:
        """One line per blocking problem left: its kind, robots, place and message."""
        return "\n".join(
            f"{p.kind.value} {list(p.robots)}"
            + (f" at ({p.where[0]:.2f}, {p.where[1]:.2f})" if p.where is not None else "")
            + f": {p.message}" for p in self.problems)

    def to_dict(self) -> dict[str, Any]:
        return {"status": self.status.value, "method": self.method, "changed": dict(self.changed),
                "problems": [p.to_dict() for p in self.problems], "steps": list(self.steps),
                "cpu_s": round(self.cpu_s, 4)}


# --- the repair steps ----------------------------------------------------------------------
def _n_blocking(coord) -> int:
    return sum(p.blocking for p in coord.problems)


def _movable(coord, r) -> bool:
    return coord.paths[r].length > 2 * PARKED_STUB


def _reach(coord, a, b) -> float:
    """[m] centre distance under which robots ``a`` and ``b`` conflict."""
    return coord.footprints[a].radius + coord.footprints[b].radius + coord.margin


def endpoint_prices(space: Space, coord, goal_weight: float, start_weight: float) -> np.ndarray:
    """Extra cost (n,) [m per metre]: ``goal_weight`` on the cells where a robot crossing them
    would meet a robot parked at its goal, ``start_weight`` where it would meet one still at
    its start (the larger where both). A robot's own start and goal lie on all its paths: a
    constant, no effect on its choice."""
    out = np.zeros(space.n)
    rmax = max(f.radius for f in coord.footprints.values())
    for r, p in coord.paths.items():
        d = coord.footprints[r].radius + rmax + coord.margin
        for pt, w in ((p.start, start_weight), (p.goal, goal_weight)):
            c = space.near(pt, d)
            out[c] = np.maximum(out[c], w)
    return out


def _endpoint_cells(space: Space, coord) -> dict[RobotId, tuple[np.ndarray, np.ndarray]]:
    """robot -> (cells near its start, cells near its goal) where a robot of the largest
    footprint would meet it."""
    rmax = max(f.radius for f in coord.footprints.values())
    out = {}
    for r, p in coord.paths.items():
        d = coord.footprints[r].radius + rmax + coord.margin
        out[r] = (space.near(p.start, d), space.near(p.goal, d))
    return out


def departure_order(coord, ends: Mapping[RobotId, tuple[np.ndarray, np.ndarray]],
                    space: Space) -> list[RobotId]:
    """Robots in the order they should leave when they go one after another: a robot whose
    start lies on many other robots' paths early (it blocks them while it waits), one whose goal
    lies on many late (it blocks them once parked); ties by name."""
    cells = {r: space.along(p) for r, p in coord.paths.items()}
    use = np.zeros(space.n)
    for c in cells.values():
        use[c] += 1

    def score(r):
        s, g = ends[r]
        own_s, own_g = np.isin(s, cells[r]).sum(), np.isin(g, cells[r]).sum()
        return (use[g].sum() - own_g) - (use[s].sum() - own_s)
    return sorted(coord.paths, key=lambda r: (score(r), str(r)))


def ordered_prices(space: Space, ends: Mapping[RobotId, tuple[np.ndarray, np.ndarray]],
                   order: Sequence[RobotId], block: float, passing: float
                   ) -> dict[RobotId, np.ndarray]:
    """Per robot, endpoint prices for robots that go one after another in ``order`` (prioritized
    planning for well-formed infrastructures): ``block`` [m per metre] near the goals of the
    robots before it (parked there when it goes) and the starts of the robots after it (still
    waiting there); ``passing`` near the others' endpoints (crossing them orders the two robots
    as ``order`` does, so no cycle, but one waits)."""
    rank = {r: i for i, r in enumerate(order)}
    out = {}
    for r in order:
        e = np.zeros(space.n)
        for q in order:
            if q == r:
                continue
            s, g = ends[q]
            hard, soft = (g, s) if rank[q] < rank[r] else (s, g)
            e[soft] = np.maximum(e[soft], passing)
            e[hard] = block
        out[r] = e
    return out


def _route_all(coord, space: Space, space_of: Callable[[RobotId], Space], robots,
               endp: np.ndarray | Mapping[RobotId, np.ndarray], use_weight: float,
               history: Mapping[RobotId, np.ndarray], passes: int, deadline: float) -> dict:
    """Each robot of ``robots`` in turn gets its cheapest path (on ``space_of(robot)``) under
    ``endp`` (one field, or one per robot) + ``use_weight`` per other robot's path on a cell +
    its own history, all priced on ``space``'s cells (every raster of one map shares its frame);
    returns robot -> waypoints."""
    cur = dict(coord.paths)
    cells = {r: space.along(p) for r, p in cur.items()}
    use = np.zeros(space.n)
    for c in cells.values():
        use[c] += 1
    for _ in range(max(1, passes) if use_weight > 0 else 1):
        for r in robots:
            if time.process_time() > deadline:
                break
            use[cells[r]] -= 1
            extra = (endp[r] if isinstance(endp, Mapping) else endp) + use_weight * use
            if r in history:
                extra = extra + history[r]
            p = space_of(r).route(cur[r].start, cur[r].goal, coord.footprints[r].radius, extra)
            if p is not None:
                cur[r] = p
                cells[r] = space.along(p)
            use[cells[r]] += 1
    return {r: p.points for r, p in cur.items()}


def movers_first(coord) -> list[RobotId]:
    """Robots named in blocking problems, the ones whose path runs into the other robot's start
    or goal first: for a pair where one robot starts (or parks) inside the region and the other
    only crosses it, the crosser gets the replan (the starter or parker cannot move its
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
            if r in coord.paths and _crosses(coord, reg, r):
                mover[r] += 1
    return sorted(named, key=lambda r: (-mover[r], -named[r], str(r)))


def _crosses(coord, reg, r) -> bool:
    """``r`` passes through region ``reg``: it neither starts nor parks inside it."""
    iv = reg.interval(r)
    return iv.lo > 1e-6 and iv.hi < coord.paths[r].length - 1e-6


def _stretch(coord, reg, who) -> np.ndarray:
    p, iv = coord.paths[who], reg.interval(who)
    lo, hi = max(0.0, iv.lo), min(p.length, iv.hi)
    return p.slice(lo, hi).points if hi > lo else p.point_at(lo)[None, :]


def repair_movers(coord, space: Space, deadline: float = math.inf
                  ) -> dict[RobotId, np.ndarray]:
    """Who should go round what, for each blocking problem: robot -> flat cell ids to price.

    A region of a blocking pair where one robot crosses and the other starts or parks: the
    crosser, round the other's stretch (both, round each other's, when neither crosses). Two
    robots whose first sections share a region: also every robot crossing either one's start
    (that crossing is what pins the start inside a critical section), round that start. A cycle
    of forced orders: every robot of it that crosses a region of the cycle. Problems are read
    in order until ``deadline`` (process CPU time [s]): what was read by then."""
    out: dict[RobotId, np.ndarray] = {}

    def add(r, pts, other):
        cells = space.near(pts, _reach(coord, r, other))
        out[r] = np.union1d(out.get(r, np.zeros(0, dtype=np.int64)), cells)

    for p in coord.problems:
        if time.process_time() > deadline:
            break
        if not p.blocking or p.region is None:
            continue
        try:
            reg = coord.region(p.region)
        except KeyError:
            continue
        pair = [r for r in (reg.a, reg.b) if r in coord.paths]
        if len(pair) == 2:
            for r in [r for r in pair if _crosses(coord, reg, r)] or pair:
                add(r, _stretch(coord, reg, reg.other(r)), reg.other(r))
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
                    add(z, _stretch(coord, g, x), x)
    return out


# --- plan_fleet ----------------------------------------------------------------------------
def _ids_and_points(starts, goals) -> tuple[list[RobotId], dict, dict]:
    if isinstance(starts, Mapping) != isinstance(goals, Mapping):
        raise InputError("plan_fleet: starts and goals must both be mappings robot -> point or "
                         "both sequences")
    if isinstance(starts, Mapping):
        robots = list(starts)
        if set(robots) != set(goals):
            raise InputError(f"plan_fleet: robots with a start but no goal or a goal but no start: "
                             f"{sorted(map(str, set(robots) ^ set(goals)))}")
        S, G = dict(starts), dict(goals)
    else:
        S, G = list(starts), list(goals)
        if len(S) != len(G):
            raise InputError(f"plan_fleet: {len(S)} starts but {len(G)} goals")
        robots = [f"r{i}" for i in range(len(S))]
        S, G = dict(zip(robots, S)), dict(zip(robots, G))
    if not robots:
        raise InputError("plan_fleet: no robots")
    S = {r: check_point(f"start of robot {r!r}", S[r], (2,)) for r in robots}
    G = {r: check_point(f"goal of robot {r!r}", G[r], (2,)) for r in robots}
    return robots, S, G


def _footprints(footprints, robots) -> dict[RobotId, Footprint]:
    def one(r):
        f = footprints.get(r) if isinstance(footprints, Mapping) else footprints
        try:
            return f if isinstance(f, Footprint) else Footprint(float(f))
        except (TypeError, ValueError) as e:
            raise InputError(f"plan_fleet: footprint of robot {r!r}: {e}") from None
    return {r: one(r) for r in robots}


def _check_endpoints(spaces: dict, space_of, robots, S, G, F, margin: float) -> None:
    """One InputError naming the robots and the places: an endpoint off the free space, a goal
    the start cannot reach, two starts (or goals) where the footprints and margin overlap."""
    from scipy.spatial import cKDTree

    for r in robots:
        sp = space_of(r)
        ids = []
        for what, pt in (("start", S[r]), ("goal", G[r])):
            i = sp.free_id(pt, F[r].radius)
            if i is None:
                raise InputError(f"plan_fleet: the {what} ({pt[0]:g}, {pt[1]:g}) of robot {r!r} is "
                                 f"blocked or off the map for a footprint of radius "
                                 f"{F[r].radius:g} m (cell {tuple(int(v) for v in sp.cell_of(pt)[0])})")
            ids.append(i)
        if sp.component[ids[0]] != sp.component[ids[1]]:
            raise InputError(f"plan_fleet: robot {r!r} cannot reach its goal ({G[r][0]:g}, "
                             f"{G[r][1]:g}) from its start ({S[r][0]:g}, {S[r][1]:g}): no free "
                             f"way for a footprint of radius {F[r].radius:g} m")
    rmax = max(f.radius for f in F.values())
    for what, P in (("start", S), ("goal", G)):
        pts = np.array([P[r] for r in robots])
        for i, j in sorted(cKDTree(pts).query_pairs(2 * rmax + margin)):
            a, b = robots[i], robots[j]
            d = float(np.hypot(*(pts[i] - pts[j])))
            if d < F[a].radius + F[b].radius + margin:
                raise InputError(
                    f"plan_fleet: robots {a!r} and {b!r} have their {what}s {d:.3g} m apart "
                    f"({pts[i][0]:g}, {pts[i][1]:g}) and ({pts[j][0]:g}, {pts[j][1]:g}): closer "
                    f"than their radii and margin ({F[a].radius + F[b].radius + margin:g} m), so "
                    f"no paths can coordinate them")


SIMULATE_UP_TO = 30   # robots: compare_timed runs both plans up to this many, else estimates


def plan_fleet(map: Any, starts: Sequence | Mapping, goals: Sequence | Mapping,
               footprints: Footprint | float | Mapping[RobotId, Footprint | float], *,
               seed: int = 0, time_limit: float = 10.0, paths: Mapping[RobotId, Any] | None = None,
               margin: float | None = None, stopping_distance: float | Mapping | None = None,
               speeds: float | Mapping[RobotId, float] | None = None,
               goal_weight: float = 1000.0, start_weights: Sequence[float] = (10.0, 100.0, 1000.0),
               use_weights: Sequence[float] = (0.0, 1.0, 3.0), use_passes: int = 2,
               history_weight: float = 20.0, candidate_share: float = 0.4,
               repair_share: float = 0.6,
               refine: int = 2, orders: int = 4, stall_rounds: int = 4,
               improve_penalty: float = 20.0,
               fallback: bool = True, fallback_share: float = 0.5,
               follow: bool = False, compare_timed: bool | None = None,
               timed_first: bool | None = None,
               compare_share: float = 0.25) -> FleetPlan:
    """Plan, coordinate and repair a fleet from starts and goals (module docstring).

    Parameters
    ----------
    map : a :class:`~cpad.planning.CellMap`, a MovingAI
        :class:`~cpad.planning.movingai.GridMap` or a 2-D bool array (4-connected cells), or
        any planning map (:mod:`cpad.planning.protocol`: an occupancy grid, a
        :class:`~cpad.planning.FreeSpace`, ...)
    starts, goals : (x, y) [m] per robot, as mappings robot -> point or sequences (robots
        ``r0, r1, ...``)
    footprints : one footprint (or radius [m]) for all, or a mapping robot -> footprint
    seed : seeds the MAPF fallback and ``improve``'s planner calls
    time_limit : CPU seconds for the whole call, checked between path queries and builds; a
        step that needs a build starts only when one more build (timed on the first) fits
    paths : first paths of some robots (waypoints [m] from their start to their goal), kept
        unless repair changes them; the others get their shortest path
    margin, stopping_distance, speeds : as :func:`cpad.build` (defaults: the builder's)
    goal_weight, start_weights, use_weights, use_passes : step 1's prices [m]
    candidate_share : share of ``time_limit`` step 1 may spend on weight pairs (one at least;
        up to ``repair_share`` while no pair gave a feasible build); the fewest blocking
        problems, then the lowest expected fleet time, wins
    refine : after the first weight pair that gives a feasible build, step 1 tries at most
        this many more (for a lower expected fleet time)
    orders : when no start weight alone (use weight 0) gives a feasible build, step 1 tries up
        to this many departure orders before the congestion prices (:func:`departure_order`, then permutations drawn from ``seed``):
        each robot priced ``goal_weight`` near the goals of the robots before it and the
        starts of those after it (:func:`ordered_prices`)
    history_weight : step 2's price increment per round [m]; 0 skips step 2
    repair_share : share of ``time_limit`` after which step 2 gives way to step 3
    stall_rounds : step 2 stops after this many rounds without fewer blocking problems
    improve_penalty : ``improve``'s extra cost inside a contested region [m/m]
    fallback : on grid maps, the MAPF solver when repair leaves blocking problems
    follow : build with following in same-direction regions (:func:`cpad.build`'s
        ``follow``; proven in the runtime's tests): the same blocking problems, less waiting
        where robots share a road in one direction
    fallback_share : with the fallback on a grid map, step 3 stops at this share of
        ``time_limit`` so that the solver and its build get the rest
    compare_timed : on grid maps with the fallback on, when steps 1-3 give a feasible
        coordination, also run the MAPF solver (as step 4 does) and keep the feasible one with
        the lower summed time, both figures in the ``compare_timed`` step: each run once
        without pauses by :class:`cpad.executor.Executor` up to ``SIMULATE_UP_TO`` robots,
        else :func:`~cpad.planning.expected_times` (which counts no trail's waits); tried only
        while ``compare_share`` of ``time_limit`` (and the time left) covers three builds and
        step 1's CPU time. ``None`` (default): on for grid maps; no effect on other maps
    timed_first : on grid maps with the fallback on, when the shortest paths are not
        feasible, try the MAPF solver's plan (executed on trails: :func:`from_timed_paths`)
        before steps 1-3, within ``fallback_share`` of ``time_limit``, and keep it when it is
        feasible (the "timed_first" step). On crowded grids repair rarely matches the solver's
        sum of costs and spends the budget finding out. ``None`` (default): on for grid maps
    compare_share : share of ``time_limit`` the comparison's solver and builds may take (the
        fixed paths are already feasible: where the solver's order and the regions disagree,
        its builds would otherwise spend the whole budget on a plan that is then dropped)

    Returns
    -------
    FleetPlan
        truthy with a feasible coordination; otherwise the problems left name the robots and
        the places.

    Raises
    ------
    InputError
        A start or goal blocked, off the map or unreachable, two robots whose starts (or goals)
        overlap, a footprint the free space cannot hold.

    >>> import numpy as np
    >>> corridor = np.ones((3, 7), dtype=bool); corridor[0, 1:6] = corridor[2, 1:6] = False
    >>> fp = plan_fleet(corridor, [(0.5, 1.5), (6.5, 1.5)], [(6.5, 1.5), (0.5, 1.5)], 0.45,
    ...                 margin=0.05, stopping_distance=0.25)
    >>> bool(fp), fp.coordination.feasible
    (False, False)
    >>> sorted(fp.problems[0].robots)  # a swap in a corridor: no plan can do it
    ['r0', 'r1']
    """
    from ..builder import DEFAULT_MARGIN, DEFAULT_STOPPING_DISTANCE, build
    from .replan import expected_times, improve

    t0 = time.process_time()
    if isinstance(time_limit, bool) or not isinstance(time_limit, (int, float)) \
            or not math.isfinite(time_limit) or time_limit <= 0:
        raise InputError(f"plan_fleet: time_limit must be a positive number of seconds, "
                         f"got {time_limit!r}")
    deadline = t0 + float(time_limit)
    margin = DEFAULT_MARGIN if margin is None else margin
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) \
            or not math.isfinite(margin) or margin < 0:
        raise InputError(f"plan_fleet: margin must be a non-negative number [m], got {margin!r}")
    stopping = DEFAULT_STOPPING_DISTANCE if stopping_distance is None else stopping_distance
    if not isinstance(follow, bool):
        raise InputError(f"plan_fleet: follow must be True or False, got {follow!r}")
    if compare_timed is not None and not isinstance(compare_timed, bool):
        raise InputError(f"plan_fleet: compare_timed must be True, False or None, got "
                         f"{compare_timed!r}")
    for name, v in (("refine", refine), ("orders", orders)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise InputError(f"plan_fleet: {name} must be a non-negative integer, got {v!r}")
    if isinstance(fallback_share, bool) or not isinstance(fallback_share, (int, float)) \
            or not 0 < fallback_share <= 1:
        raise InputError(f"plan_fleet: fallback_share must be in (0, 1], got {fallback_share!r}")
    if timed_first is not None and not isinstance(timed_first, bool):
        raise InputError(f"plan_fleet: timed_first must be True, False or None, got "
                         f"{timed_first!r}")
    if isinstance(compare_share, bool) or not isinstance(compare_share, (int, float)) \
            or not 0 < compare_share <= 1:
        raise InputError(f"plan_fleet: compare_share must be in (0, 1], got {compare_share!r}")
    robots, S, G = _ids_and_points(starts, goals)
    F = _footprints(footprints, robots)

    cm = as_cell_map(map)
    compare = fallback and cm is not None and compare_timed is not False
    spaces: dict[float, Space] = {}
    if cm is not None:
        too_big = [r for r in robots if F[r].radius > cm.cell / 2]
        if too_big:
            raise InputError(f"plan_fleet: footprints wider than a cell ({cm.cell:g} m) cannot "
                             f"move between cells: robots {too_big[:5]} (radius "
                             f"{F[too_big[0]].radius:g} m)")
        grid = Cells4(cm)
        space_of = lambda r: grid  # noqa: E731
    else:
        def space_of(r):
            rad = F[r].radius
            if rad not in spaces:
                spaces[rad] = Raster8(map, rad)
                if not spaces[rad].R.free.any():
                    raise InputError(f"plan_fleet: the map's free space cannot hold a footprint "
                                     f"of radius {rad:g} m (robots "
                                     f"{[x for x in robots if F[x].radius == rad][:5]})")
            return spaces[rad]
    _check_endpoints(spaces, space_of, robots, S, G, F, float(margin))

    def do_build(p):
        return build(p, F, margin=margin, stopping_distance=stopping, speeds=speeds,
                     follow=follow)

    first: dict[RobotId, np.ndarray] = {}
    for r in robots:
        if np.allclose(S[r], G[r], atol=1e-9):
            first[r] = np.vstack([S[r], S[r] + [PARKED_STUB, 0.0]])
        elif paths is not None and r in paths:
            p = Path(paths[r], name=f"paths[{r!r}]")
            if not (np.allclose(p.start, S[r]) and np.allclose(p.goal, G[r])):
                raise InputError(f"plan_fleet: paths[{r!r}] must run from its start to its goal")
            first[r] = p.points
        else:
            p = space_of(r).route(S[r], G[r], F[r].radius, None)
            if p is None:  # unreachable cells were refused above: only raster corner cases
                raise InputError(f"plan_fleet: no path for robot {r!r} from ({S[r][0]:g}, "
                                 f"{S[r][1]:g}) to ({G[r][0]:g}, {G[r][1]:g})")
            first[r] = p.points
    if paths is not None:  # a user's paths must clear the map (the certificate's map rule)
        from ..certificate import check_on_map

        check_on_map(map, {r: first[r] for r in robots if r in paths},
                     {r: F[r].radius for r in robots}, "paths")
    tb = time.process_time()
    coord = do_build(first)
    # a build cannot be interrupted: a step that needs builds runs only while that many fit
    t_build = time.process_time() - tb
    affords = lambda n, until=deadline: time.process_time() + n * t_build <= until  # noqa: E731
    steps: list[dict[str, Any]] = []

    def record(d: dict) -> None:
        """A step's entry, with the CPU time [s] since the previous one ended."""
        now = time.process_time()
        steps.append({**d, "cpu_s": round(now - (steps[-1]["_end"] if steps else t0), 4),
                      "_end": now})

    record({"step": "shortest", "blocking": _n_blocking(coord)})
    method = "shortest"
    out_of_time = lambda: time.process_time() > deadline  # noqa: E731

    def finish(c, how, timed_out=False):
        changed = {}
        for r in robots:
            pr = c.paths.get(r)
            if pr is not None and not (pr.points.shape == first[r].shape
                                       and np.allclose(pr.points, first[r])):
                changed[r] = how
        st = FleetStatus.FEASIBLE if c.feasible else (
            FleetStatus.TIMEOUT if timed_out else FleetStatus.INFEASIBLE)
        return FleetPlan(st, c, how, changed, [p for p in c.problems if p.blocking],
                         [{k: v for k, v in d.items() if k != "_end"} for d in steps],
                         time.process_time() - t0)

    def timed_plan(until=deadline):
        from .timed import TimedPlan, solve_on_grid

        try:
            return solve_on_grid(cm, S, G, F, seed=seed, time_limit=until - time.process_time(),
                                 margin=margin, stopping_distance=stopping, speeds=speeds)
        except InputError as e:  # a solve too large for cpad.limits: repair goes on without it
            return TimedPlan(None, [], [], [], {}, math.nan, math.nan, "lacam", 0.0,
                             {"solver_solved": False, "solver_reason": str(e)})

    def fleet_time(c) -> float:
        """The fleet's summed time [s]: run without pauses where that is cheap (a few dozen
        robots; the regions' waits then count as they happen), else the expected times."""
        if len(c.paths) > SIMULATE_UP_TO:
            return sum(expected_times(c).values())
        from ..executor import Executor

        res = Executor(c, dt=0.1).run()
        if not res.all_arrived:
            return math.inf
        return float(sum(res.arrival_time.values()))

    def finished(c, how):
        """``c`` is feasible: with ``compare``, the solver's plan too, the faster one kept."""
        # a build cannot be interrupted: the solver's plan (two builds of longer paths) must
        # fit in the time left, and so must as much as step 1 took
        step1 = next((d["cpu_s"] for d in steps if d["step"] == "endpoint_aware"), 0.0)
        until = min(deadline, time.process_time() + compare_share * float(time_limit))
        if not compare or not affords(3, until) or time.process_time() + step1 > until:
            return finish(c, how)
        fixed_s = fleet_time(c)
        fb = timed_plan(until)
        ok = fb.coordination is not None and fb.coordination.feasible
        timed_s = fleet_time(fb.coordination) if ok else None
        won = "timed_paths" if ok and timed_s < fixed_s else how
        record({"step": "compare_timed", "chosen": won, "fixed": how,
                "fixed_expected_s": round(fixed_s, 4),
                "timed_expected_s": None if timed_s is None else round(timed_s, 4),
                "timed_feasible": ok, "solver_solved": bool(fb.extra.get("solver_solved"))})
        return finish(fb.coordination, won) if won == "timed_paths" else finish(c, how)

    if coord.feasible:
        return finished(coord, method)
    tried = None
    if fallback and cm is not None and timed_first is not False and affords(3):
        tried = timed_plan(min(deadline, t0 + fallback_share * float(time_limit)))
        record({"step": "timed_first", **tried.summary()})
        if tried.coordination is not None and tried.coordination.feasible:
            return finish(tried.coordination, "timed_paths")
    # one space prices every robot's cells (the grid, or the raster of the largest footprint)
    price_space = grid if cm is not None else space_of(max(robots, key=lambda r: F[r].radius))
    movable = [r for r in robots if _movable(coord, r)]

    # 1. endpoint-aware paths
    start_w = use_w = 0.0
    order: list[RobotId] | None = None
    if start_weights:
        n0 = _n_blocking(coord)
        cands, seen = [], set()
        stop = t0 + candidate_share * float(time_limit)
        # until one pair gives a feasible build, step 1 may go on up to repair_share (its
        # weights fix more than steps 2 and 3 do); after that only within candidate_share
        # (on grids with the fallback, not past fallback_share)
        share = max(candidate_share, repair_share)
        if fallback and cm is not None:
            share = min(share, max(candidate_share, fallback_share))
        stop_unsolved = t0 + share * float(time_limit)

        last = [t_build]  # [s] the last candidate's routing and build: the next one's guess

        def candidate(info, endp, wu, passes):
            tc = time.process_time()
            p = _route_all(coord, price_space, space_of, movable, endp, wu, {}, passes, deadline)
            key = hash(b"".join(p[r].tobytes() for r in robots))
            if key in seen:  # other weights gave the same paths: nothing new to build
                return
            seen.add(key)
            c = do_build(p)
            cands.append((_n_blocking(c), sum(expected_times(c).values()), len(cands), info, c))
            last[0] = max(t_build, time.process_time() - tc)

        def room() -> bool:
            solved = [i for i, c in enumerate(cands) if c[0] == 0]
            if solved and len(cands) - 1 - solved[0] >= refine:
                return False
            until = (stop if solved else stop_unsolved) if cands else deadline
            return time.process_time() + last[0] <= until

        def pairs(wus):
            for ws, wu in itertools.product(start_weights, wus):
                if not room():
                    return
                candidate({"start_weight": ws, "use_weight": wu},
                          endpoint_prices(price_space, coord, goal_weight, ws), wu, use_passes)

        def departures():
            # one after another: each robot keeps off the goals of those before it and the
            # starts of those after it, so the orders its crossings force follow one sequence
            ends = _endpoint_cells(price_space, coord)
            seq = departure_order(coord, ends, price_space)
            rng = np.random.default_rng(seed)
            for i in range(orders):
                if not room() or any(c[0] == 0 for c in cands):
                    return
                o = seq if i == 0 else [seq[j] for j in rng.permutation(len(seq))]
                candidate({"order": o},
                          ordered_prices(price_space, ends, o, goal_weight, min(start_weights)),
                          0.0, 1)

        # the start weights alone first; unsolved, the departure orders; then congestion prices
        first_wus = [w for w in use_weights if w == 0] or list(use_weights[:1])
        pairs(first_wus)
        if orders > 0 and not any(c[0] == 0 for c in cands):
            departures()
        pairs([w for w in use_weights if w not in first_wus])
        if cands:
            cands.sort(key=lambda x: x[:3])
            best = cands[0]
            if best[0] < n0:
                coord, method = best[4], "endpoint_aware"
                start_w = best[3].get("start_weight", min(start_weights))
                use_w = best[3].get("use_weight", 0.0)
                order = best[3].get("order")
            record({"step": "endpoint_aware", "blocking_before": n0,
                    "blocking": _n_blocking(coord), "builds": len(cands),
                    "start_weight": start_w, "use_weight": use_w,
                    "order": None if order is None else [str(r) for r in order]})
    if coord.feasible:
        return finished(coord, method)

    # 2. negotiated repair
    endp = endpoint_prices(price_space, coord, goal_weight, start_w)
    route_endp: np.ndarray | dict = endp if order is None else ordered_prices(
        price_space, _endpoint_cells(price_space, coord), order, goal_weight, start_w)
    if history_weight > 0 and not out_of_time():
        n0 = _n_blocking(coord)
        history: dict[RobotId, np.ndarray] = {}
        best, cur, rounds, stall = coord, coord, 0, 0
        stop = t0 + repair_share * float(time_limit)
        t_round = t_build  # [s] the last round (movers, routes, build): the next one's guess
        while _n_blocking(cur) and time.process_time() + t_round <= stop \
                and stall < stall_rounds:
            tr = time.process_time()
            movers = repair_movers(cur, price_space, stop)
            movers = {r: c for r, c in movers.items() if _movable(cur, r)}
            if not movers:
                break
            for r, cells in movers.items():
                history.setdefault(r, np.zeros(price_space.n))[cells] += history_weight
            cur = do_build(_route_all(cur, price_space, space_of, sorted(movers, key=str),
                                      route_endp, use_w, history, 1, stop))
            rounds += 1
            t_round = max(t_build, time.process_time() - tr)
            if _n_blocking(cur) < _n_blocking(best):
                best, stall = cur, 0
            else:
                stall += 1
        if _n_blocking(best) < n0:
            coord, method = best, "repair"
        record({"step": "repair", "blocking_before": n0, "blocking": _n_blocking(coord),
                "rounds": rounds})
    if coord.feasible:
        return finished(coord, method)

    # 3. improve, movers first (on grids with the fallback, only until fallback_share)
    n0 = _n_blocking(coord)
    kept = 0
    density = price_space.density(endp)
    until = t0 + fallback_share * float(time_limit) if fallback and cm is not None else deadline
    while not coord.feasible and time.process_time() <= until:
        changed = False
        for r in movers_first(coord):
            if time.process_time() > until:
                break
            if r not in coord.paths or not _movable(coord, r):
                continue
            rep = improve(coord, space_of(r).planner(F[r].radius), map, robots=[r],
                          density=density, weight=1.0, penalty=improve_penalty, bound=1e6,
                          max_rounds=1, time_budget=max(1e-3, until - time.process_time()),
                          seed=seed, time_limit=max(0.0, until - time.process_time()))
            kept += len(rep.changes)
            changed |= bool(rep.changes)
        if not changed:
            break
    if _n_blocking(coord) < n0:
        method = "improve"
    record({"step": "improve", "blocking_before": n0, "blocking": _n_blocking(coord),
            "changes": kept})
    if coord.feasible:
        return finished(coord, method)

    # 4. a MAPF solver's timed plan, on grids
    solved_first = tried is not None and tried.extra.get("solver_solved")
    # (two builds of longer, timed paths; not the same solver call again)
    if fallback and cm is not None and affords(3) and not solved_first:
        fb = timed_plan()
        record({"step": "timed_paths", **fb.summary()})
        if fb.coordination is not None and fb.coordination.feasible:
            return finish(fb.coordination, "timed_paths")
    return finish(coord, method, timed_out=out_of_time())

