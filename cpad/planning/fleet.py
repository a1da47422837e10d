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

The steps are units in :mod:`cpad.planning._fleet_steps`, each with one budget and one result;
their settings are one dataclass, :class:`~cpad.planning.FleetSettings`, and the rule by which
they share the time limit one object (:class:`cpad.planning._fleet_settings.Budget`). This
module keeps the price fields, the repair's choice of movers and the input checks the steps
use, and :func:`plan_fleet`, which reads its arguments and runs the steps.
"""

from __future__ import annotations

import dataclasses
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
from ._args import check_plan_fleet
from ._fleet_settings import SIMULATE_UP_TO, Budget, FleetSettings
from .cells import PARKED_STUB, Cells4, Raster8, Space
from .maps import as_cell_map
from .protocol import check_point

__all__ = ["plan_fleet", "FleetPlan", "FleetStatus", "FleetSettings", "movers_first",
           "repair_movers", "departure_order", "ordered_prices", "PARKED_STUB",
           "SIMULATE_UP_TO"]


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
def n_blocking(coord) -> int:
    """The number of blocking problems of a build."""
    return sum(p.blocking for p in coord.problems)


def movable(coord, r) -> bool:
    """Robot ``r`` moves at all (not parked on a stub): a replan can change its path."""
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


def endpoint_cells(space: Space, coord) -> dict[RobotId, tuple[np.ndarray, np.ndarray]]:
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


def route_all(coord, space: Space, space_of: Callable[[RobotId], Space], robots,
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


def plan_fleet(map: Any, starts: Sequence | Mapping, goals: Sequence | Mapping,
               footprints: Footprint | float | Mapping[RobotId, Footprint | float], *,
               paths: Mapping[RobotId, Any] | None = None,
               settings: FleetSettings | None = None, **changes: Any) -> FleetPlan:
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
    paths : first paths of some robots (waypoints [m] from their start to their goal), kept
        unless repair changes them; the others get their shortest path
    settings : a :class:`~cpad.planning.FleetSettings` (default: its defaults)
    **changes : any of its fields by name (``seed``, ``time_limit``, ``margin``,
        ``stopping_distance``, ``speeds``, ``follow``, the steps' weights and shares, ...),
        applied over ``settings``

    Returns
    -------
    FleetPlan
        truthy with a feasible coordination; otherwise the problems left name the robots and
        the places.

    Raises
    ------
    InputError
        An unknown setting or a bad value, a start or goal blocked, off the map or
        unreachable, two robots whose starts (or goals) overlap, a footprint the free space
        cannot hold.

    >>> import numpy as np
    >>> corridor = np.ones((3, 7), dtype=bool); corridor[0] = corridor[2] = False
    >>> fp = plan_fleet(corridor, [(0.5, 1.5), (6.5, 1.5)], [(6.5, 1.5), (0.5, 1.5)], 0.45,
    ...                 margin=0.05, stopping_distance=0.25)
    >>> bool(fp), fp.coordination.feasible
    (False, False)
    >>> sorted(fp.problems[0].robots)  # a swap in a corridor: no plan can do it
    ['r0', 'r1']
    """
    t0 = Budget.now()   # the time limit counts from here
    s = FleetSettings.of(settings, changes)
    check_plan_fleet(starts, goals, seed=s.seed, time_limit=s.time_limit)
    fleet = _prepare(map, starts, goals, footprints, paths, s, Budget(s.time_limit, t0))
    from . import _fleet_steps

    return _fleet_steps.run(fleet)


def _prepare(map, starts, goals, footprints, paths, s: FleetSettings, budget: Budget):
    """The robots, their spaces and first paths checked and made: the steps' shared state."""
    from ..builder import DEFAULT_MARGIN, DEFAULT_STOPPING_DISTANCE, build
    from ._fleet_steps import Fleet

    margin = DEFAULT_MARGIN if s.margin is None else s.margin
    stopping = DEFAULT_STOPPING_DISTANCE if s.stopping_distance is None else s.stopping_distance
    s = dataclasses.replace(s, margin=margin, stopping_distance=stopping)
    robots, S, G = _ids_and_points(starts, goals)
    F = _footprints(footprints, robots)
    cm = as_cell_map(map)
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

        check_on_map(cm if cm is not None else map, {r: first[r] for r in robots if r in paths},
                     {r: F[r].radius for r in robots}, "paths")
    # one space prices every robot's cells (the grid, or the raster of the largest footprint)
    price_space = grid if cm is not None else space_of(max(robots, key=lambda r: F[r].radius))

    def do_build(p):
        return build(p, F, margin=margin, stopping_distance=stopping, speeds=s.speeds,
                     follow=s.follow)

    return Fleet(s, budget, robots, S, G, F, map, cm, space_of, price_space, do_build, first)
