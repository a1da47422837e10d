"""The CPAD builder: from a set of planned paths to conflict regions, checkpoints, priorities and
per-robot mission plans.

>>> import cpad
>>> c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]},
...                {"a": cpad.Footprint(0.5), "b": cpad.Footprint(0.5)}, margin=0.2)
>>> r = c.regions[0]
>>> r.kind.value, round(r.on_a.lo, 2), round(r.on_a.hi, 2)
('crossing', 3.8, 6.2)
>>> [round(cp.s, 2) for cp in c.checkpoints]
[3.3, 3.3]
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from . import _conflicts as K
from . import _orders as O
from .coordination import ConvoyError, Coordination, HardCycleError, PrecedenceError
from .errors import InputError
from . import limits
from .limits import check_count, check_range
from .geometry import Footprint, Interval, Path
from .types import (Action, ActionKind, Checkpoint, CheckpointKind, ConflictRegion, Convoy,
                    CriticalSection, HardPrecedence, MissionPlan, ObstaclePath, Problem,
                    ProblemKind, RegionKind, RobotId)

__all__ = ["build", "Coordination", "HardCycleError", "PrecedenceError", "ConvoyError",
           "DEFAULT_MARGIN", "DEFAULT_STOPPING_DISTANCE"]

log = logging.getLogger(__name__)

DEFAULT_MARGIN = 0.2             # [m] clearance kept between footprints outside regions
DEFAULT_STOPPING_DISTANCE = 0.5  # [m] hold points lie at least this far before a region
SAME_DIRECTION_COS = math.cos(math.radians(10.0))
_EPS = 1e-9


def _per_robot(value: Any, robots: Sequence[RobotId], name: str, default: float) -> dict:
    if value is None:
        return {r: default for r in robots}
    if isinstance(value, Mapping):
        out = {}
        for r in robots:
            v = value.get(r, default)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise InputError(f"{name}[{r!r}] must be a non-negative finite number, got {v!r}")
            out[r] = float(v)
        return out
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise InputError(f"{name} must be a non-negative finite number, got {value!r}")
    return {r: float(value) for r in robots}


@dataclass
class _Index:
    """Segments of every path (robots first, then obstacles) and a spatial index over them."""

    owners: list[RobotId]
    seg: K.SegmentTable
    tree: Any = None
    stale: set = field(default_factory=set)  # owners whose segments in the tree are out of date


def region_kind(score: float) -> RegionKind:
    """SAME_DIRECTION / HEAD_ON when most of the region (by length) runs parallel / opposite
    within 10 degrees; CROSSING otherwise."""
    if score > 0.5:
        return RegionKind.SAME_DIRECTION
    if score < -0.5:
        return RegionKind.HEAD_ON
    return RegionKind.CROSSING


def _normalise_paths(paths: Mapping[RobotId, Any]) -> dict[RobotId, Path]:
    if not isinstance(paths, Mapping) or not paths:
        raise InputError("paths must be a non-empty mapping from robot id to a path")
    check_count(len(paths), limits.MAX_ROBOTS, "paths: robots")
    out = {r: p if isinstance(p, Path) else Path(p, name=f"paths[{r!r}]") for r, p in paths.items()}
    check_count(sum(len(p) for p in out.values()), limits.MAX_TOTAL_WAYPOINTS, "paths: waypoints in all")
    return out


def _normalise_footprints(footprints: Any, robots: Sequence[RobotId]) -> dict[RobotId, Footprint]:
    out = {}
    for r in robots:
        f = footprints.get(r) if isinstance(footprints, Mapping) else footprints
        if f is None:
            raise InputError(f"footprints: no footprint for robot {r!r}")
        if not isinstance(f, Footprint):
            try:
                f = Footprint(float(f))
            except (TypeError, ValueError) as e:
                raise InputError(f"footprints[{r!r}]: {e}") from None
        out[r] = f
    return out


def build(
    paths: Mapping[RobotId, Path | Any],
    footprints: Mapping[RobotId, Footprint | float] | Footprint | float,
    *,
    margin: float = DEFAULT_MARGIN,
    stopping_distance: float | Mapping[RobotId, float] = DEFAULT_STOPPING_DISTANCE,
    speeds: float | Mapping[RobotId, float] | None = None,
    hard: Iterable[HardPrecedence] = (),
    convoys: Iterable[Convoy] = (),
    obstacles: Mapping[RobotId, ObstaclePath] | None = None,
    priorities: Sequence[RobotId] | Mapping[Any, RobotId] | None = None,
    follow: bool = False,
    follow_gap: float = 1.0,
    plan_order: bool = False,
) -> Coordination:
    """Find every conflict region between the paths, place checkpoints, assign priorities.

    Parameters
    ----------
    paths : mapping robot id -> :class:`Path` or (N, 2) array-like of waypoints [m]
    footprints : mapping robot id -> :class:`Footprint` or radius [m] (or one for all)
    margin : clearance kept between footprints outside regions [m]
    stopping_distance : how far before a region a robot's hold point lies [m]
    speeds : nominal speeds [m/s] (default 1.0), for the default priorities
    hard : hard precedences; a cycle with path order raises :class:`HardCycleError`; one
        that a start or goal contradicts (``after`` starts inside the region, ``before``
        parks in it) is a blocking :attr:`ProblemKind.HARD_CYCLE` problem
    convoys : leader/follower pairs that may share same-direction regions with a gap
    obstacles : moving obstacles' virtual paths (top, unshiftable priority)
    priorities : overrides of the default soft priorities, either a ranking (earlier wins) or a
        mapping ``(i, j) -> winner`` or ``region_id -> winner``.
    follow : following in same-direction regions: a robot may enter one behind the robot
        inside it and follow it, ``follow_gap`` [m] plus its stopping distance behind (convoys
        generalised to every same-direction overlap; head-on and crossing regions stay
        exclusive). Off by default. A pair with a declared convoy keeps its convoy's order.
    plan_order : acquire plan-ordered sections region by region: a section whose regions are
        all ordered by ``hard`` precedences (as :func:`cpad.planning.from_timed_paths` orders a
        MAPF plan) is split into steps (:attr:`CriticalSection.step`), each with its hold point
        just before its regions, inside the regions before it: the robot waits there owning
        them. The builder proves it safe: a step stays only where the graph of events (each
        robot's path order, every precedence from the event it names to the hold point of the
        section that waits for it, and following) has no cycle through its hold point; the
        others are merged back (they then wait as whole sections do). Off by default.

    Default priority: whoever reaches the region first at nominal speed; ties go to the robot
    listed first in ``paths``.
    """
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not math.isfinite(margin) or margin < 0:
        raise InputError(f"margin must be a non-negative finite number [m], got {margin!r}")
    if not isinstance(follow, bool):
        raise InputError(f"follow must be True or False, got {follow!r}")
    follow_gap = check_range(follow_gap, "follow_gap [m]", 0.0)
    P = _normalise_paths(paths)
    robots = list(P)
    F = _normalise_footprints(footprints, robots)
    obstacles = checked_obstacles(obstacles or {}, P)
    check_count(len(P) + len(obstacles), limits.MAX_ROBOTS, "paths and obstacles")
    coord = Coordination(
        paths=P, footprints=F,
        speeds=_per_robot(speeds, robots, "speeds", 1.0),
        stopping_distance=_per_robot(stopping_distance, robots, "stopping_distance",
                                     DEFAULT_STOPPING_DISTANCE),
        margin=float(margin), regions=[], sections={}, checkpoints=[], priority={}, hard=[],
        convoys=list(convoys), obstacles=obstacles, problems=[], plans={},
        given_hard=tuple(hard), _user_priorities=priorities, follow=follow,
        follow_gap=follow_gap, plan_order=check_flag(plan_order, "plan_order"))
    for r, v in coord.speeds.items():
        if v <= 0:
            raise InputError(f"speeds[{r!r}] must be positive, got {v}")
    O.check_convoy_names(coord.convoys, P)

    idx = coord.segment_index = make_index(coord)
    owners, seg = idx.owners, idx.seg
    n_rob = len(robots)
    allowed = np.ones((len(owners), len(owners)), dtype=bool)
    allowed[n_rob:, n_rob:] = False  # obstacles do not conflict with each other
    i, j = K.candidate_pairs(seg, coord.margin, allowed=allowed)
    comp = K.conflict_components(seg, i, j, coord.margin, SAME_DIRECTION_COS)
    regions = _regions_from_components(comp, owners, n_rob)
    coord.regions = regions
    O.check_convoy_regions(coord)
    _check_priority_names(coord, priorities)
    assign_priorities(coord, regions, priorities, None)
    finish(coord, set(robots), strict=True)
    return coord


def check_flag(value: Any, name: str) -> bool:
    if not isinstance(value, bool):
        raise InputError(f"{name} must be True or False, got {value!r}")
    return value


def _check_priority_names(coord: Coordination, priorities) -> None:
    """Priorities that name robots or regions the coordination does not have."""
    if isinstance(priorities, (str, bytes)) or not isinstance(priorities, (Mapping, Sequence,
                                                                            type(None))):
        raise InputError(f"priorities must be a ranking of robots or a mapping, got "
                         f"{priorities!r}")
    if priorities is None:
        return
    if not isinstance(priorities, Mapping):   # a ranking: each robot once, every one known
        seen: set = set()
        for who in priorities:
            if who not in coord.paths:
                raise InputError(f"priorities: unknown robot {who!r} in the ranking")
            if who in seen:
                raise InputError(f"priorities: robot {who!r} is ranked twice")
            seen.add(who)
        return
    ids = {r.id for r in coord.regions}
    for key, winner in priorities.items():
        if isinstance(key, int) and not isinstance(key, bool):
            if key not in ids:
                raise InputError(f"priorities[{key!r}]: there is no region {key}")
            continue
        for who in (key if isinstance(key, tuple) else ()):
            if who not in coord.paths:
                raise InputError(f"priorities[{key!r}]: unknown robot {who!r}")


def checked_obstacles(obstacles: Mapping[RobotId, Any], robots: Mapping[RobotId, Any]
                       ) -> dict[RobotId, ObstaclePath]:
    if not isinstance(obstacles, Mapping):
        raise InputError(f"obstacles must be a mapping from id to ObstaclePath, got "
                         f"{type(obstacles).__name__}")
    out = dict(obstacles)
    check_count(len(out) + len(robots), limits.MAX_ROBOTS, "obstacles and robots")
    for o, op in out.items():
        if o in robots:
            raise InputError(f"obstacles: id {o!r} is also a robot id")
        if not isinstance(op, ObstaclePath):
            raise InputError(f"obstacles[{o!r}] must be an ObstaclePath, got {type(op).__name__}")
    return out


def make_index(coord: Coordination) -> _Index:
    """The segments of every current path (robots first, then obstacles)."""
    robots, obst = list(coord.paths), list(coord.obstacles.values())
    polylines = [coord.paths[r].points for r in robots] + [op.path.points for op in obst]
    arcs = [coord.paths[r].s for r in robots] + [op.path.s for op in obst]
    radii = np.array([coord.footprints[r].radius for r in robots] + [op.radius for op in obst])
    return _Index(robots + list(coord.obstacles), K.SegmentTable(polylines, arcs, radii))


def _radius(coord: Coordination, owner: RobotId) -> float:
    op = coord.obstacles.get(owner)
    return op.radius if op is not None else coord.footprints[owner].radius


def _regions_from_components(comp, owners, n_rob, first_id: int = 0) -> list[ConflictRegion]:
    order = np.lexsort((comp["a_lo"], comp["b"], comp["a"]))
    out = []
    for rid, k in enumerate(order, start=first_id):
        a, b = int(comp["a"][k]), int(comp["b"][k])
        out.append(ConflictRegion(
            rid, owners[a], owners[b],
            Interval(float(comp["a_lo"][k]), float(comp["a_hi"][k])),
            Interval(float(comp["b_lo"][k]), float(comp["b_hi"][k])),
            region_kind(float(comp["cos"][k])), obstacle=b >= n_rob))
    return out


def regions_for_owner(idx: _Index, coord: Coordination, robot: RobotId, path: Path):
    """Regions between ``robot``'s new ``path`` and every other path, from the spatial index."""
    import shapely

    seg = idx.seg
    if idx.tree is None:
        idx.tree = shapely.STRtree(shapely.linestrings(np.stack([seg.p0, seg.p1], axis=1)))
    me = idx.owners.index(robot)
    r_me = _radius(coord, robot)
    rmax = float(seg.radius.max()) if len(seg) else r_me
    new_lines = shapely.linestrings(np.stack([path.points[:-1], path.points[1:]], axis=1))
    _, hits = idx.tree.query(new_lines, predicate="dwithin", distance=r_me + rmax + coord.margin)
    hits = np.unique(hits)
    stale_idx = {idx.owners.index(o) for o in idx.stale} | {me}
    hits = hits[~np.isin(seg.owner[hits], list(stale_idx))]
    # Rows of the local table: my new path (owner 0), fresh segments of other owners, and the
    # current paths of owners replaced earlier (their rows in the tree are stale).
    local_owner = [me]
    polylines, arcs, radii = [path.points], [path.s], [r_me]
    extra = []
    for o in sorted(set(seg.owner[hits].tolist())):
        rows = hits[seg.owner[hits] == o]
        extra.append((o, rows))
    for o in sorted(stale_idx - {me}):
        oid = idx.owners[o]
        p = coord.paths.get(oid) or coord.obstacles[oid].path
        local_owner.append(o)
        polylines.append(p.points)
        arcs.append(p.s)
        radii.append(_radius(coord, oid))
    sub = K.SegmentTable(polylines, arcs, np.array(radii))
    # Append the fresh rows of other owners, keeping their own local index and arc length.
    for o, rows in extra:
        local_owner.append(o)
        k = len(local_owner) - 1
        sub.owner = np.concatenate([sub.owner, np.full(len(rows), k)])
        sub.local = np.concatenate([sub.local, seg.local[rows]])
        for name in ("p0", "p1", "s0", "length", "unit", "radius"):
            setattr(sub, name, np.concatenate([getattr(sub, name), getattr(seg, name)[rows]]))
    n_rob = len(coord.paths)
    is_obst = np.array([o >= n_rob for o in local_owner])
    allowed = np.zeros((len(local_owner), len(local_owner)), dtype=bool)
    # The new path against every other (an obstacle's only against robots).
    allowed[0, 1:] = ~is_obst[1:] if is_obst[0] else True
    allowed[1:, 0] = allowed[0, 1:]
    i, j = K.candidate_pairs(sub, coord.margin, allowed=allowed)
    comp = K.conflict_components(sub, i, j, coord.margin, SAME_DIRECTION_COS)
    idx.stale.add(robot)
    rows_out = []
    for k in np.lexsort((comp["a_lo"], comp["b"], comp["a"])):
        a, b = int(comp["a"][k]), int(comp["b"][k])
        ga, gb = local_owner[a], local_owner[b]
        ia = Interval(float(comp["a_lo"][k]), float(comp["a_hi"][k]))
        ib = Interval(float(comp["b_lo"][k]), float(comp["b_hi"][k]))
        if ga > gb and not is_obst[a]:  # keep the robot listed first as region.a
            ga, gb, ia, ib = gb, ga, ib, ia
        obstacle = bool(is_obst[a] or is_obst[b])
        if is_obst[a]:
            ga, gb, ia, ib = gb, ga, ib, ia
        rows_out.append((idx.owners[ga], idx.owners[gb], ia, ib, float(comp["cos"][k]), obstacle))
    return rows_out


def assign_priorities(coord: Coordination, regions: list[ConflictRegion], priorities,
                       progress: Mapping[RobotId, float] | None) -> None:
    order = {r: k for k, r in enumerate(coord.paths)}
    rank = None
    pair: dict = {}
    per_region: dict = {}
    if priorities is not None:
        if isinstance(priorities, Mapping):
            for key, winner in priorities.items():
                if isinstance(key, int):
                    per_region[key] = winner
                else:
                    try:
                        i, j = key
                    except (TypeError, ValueError):
                        raise InputError(f"priorities: key {key!r} must be a region id or a pair "
                                         "(i, j)") from None
                    if winner not in (i, j):
                        raise InputError(f"priorities[{key!r}] = {winner!r} is not one of the pair")
                    pair[frozenset((i, j))] = winner
        else:
            rank = {r: k for k, r in enumerate(priorities)}
            unknown = [r for r in rank if r not in coord.paths]
            if unknown:
                raise InputError(f"priorities: unknown robots {unknown!r}")
    prog = progress or {}
    for reg in regions:
        if reg.obstacle:
            if per_region.get(reg.id, reg.b) != reg.b:
                raise InputError(f"priorities[{reg.id}]: region {reg.id} lies on moving obstacle "
                                 f"{reg.b!r}'s virtual path; its top priority cannot be lowered")
            coord.priority[reg.id] = reg.b
            continue
        if reg.id in per_region:
            w = per_region[reg.id]
            if w not in (reg.a, reg.b):
                raise InputError(f"priorities[{reg.id}] = {w!r} is not a robot of that region")
        elif frozenset((reg.a, reg.b)) in pair:
            w = pair[frozenset((reg.a, reg.b))]
        elif rank is not None and (reg.a in rank or reg.b in rank):
            w = min((reg.a, reg.b), key=lambda r: rank.get(r, math.inf))
        else:
            def eta(r):
                return max(0.0, reg.interval(r).lo - prog.get(r, 0.0)) / coord.speeds[r]
            w = min((reg.a, reg.b), key=lambda r: (round(eta(r), 9), order[r]))
        coord.priority[reg.id] = w


def _sections_for(coord: Coordination, robot: RobotId, next_id: int):
    """Critical sections of ``robot``: regions merged where no hold point fits between them."""
    regs = coord.regions_of(robot)
    d = coord.stopping_distance[robot]
    sections: list[tuple[Interval, list[int]]] = []
    for r in regs:
        iv = r.interval(robot)
        if sections and iv.lo - d < sections[-1][0].hi + _EPS:
            span, ids = sections[-1]
            sections[-1] = (span.hull(iv), ids + [r.id])
        else:
            sections.append((iv, [r.id]))
    out = []
    for span, ids in sections:
        hold = max(0.0, span.lo - d) if span.lo > _EPS else 0.0
        if out and hold < out[-1].span.hi:
            hold = out[-1].span.hi
        out.append(CriticalSection(next_id, robot, span, tuple(ids), hold))
        next_id += 1
    return out, next_id


def finish(coord: Coordination, affected: set, strict: bool = False) -> None:
    """(Re)compute sections, checkpoints, problems, precedences and plans."""
    robots = list(coord.paths)
    coord.forget_lookups()
    next_id = max((s.id for secs in coord.sections.values() for s in secs), default=-1) + 1
    for r in robots:
        if r in affected or r not in coord.sections:
            coord.sections[r], next_id = _sections_for(coord, r, next_id)
    coord.forget_lookups()
    by_id = coord.region_index()[0]
    coord.hard = O.resolve_hard(coord, strict)
    if coord.plan_order:
        _split_plan_ordered(coord, affected, next_id)
    problems, initial, forced = _endpoint_problems(coord, robots, by_id)
    merged: list = []
    while coord.plan_order:  # until what the first sections force closes no cycle through steps
        more = O.settle_plan_order(coord, coord.hard + forced)
        if not more:
            break
        merged += more
        problems, initial, forced = _endpoint_problems(coord, robots, by_id)
    for step in merged:
        pt = tuple(float(x) for x in coord.paths[step.robot].point_at(step.hold_s))
        problems.append(Problem(
            ProblemKind.STEPS_MERGED, (step.robot,), step.regions[0], pt,
            f"{step.robot!r} takes regions {list(step.regions)} with the regions before them, "
            f"not at s={step.hold_s:.3g}: waiting there would close a cycle of waits"))
    _check_cycles(coord, problems, initial, forced)


def _split_plan_ordered(coord: Coordination, affected: set, next_id: int) -> None:
    """Split the sections of ``affected`` robots whose regions are all ordered by hard
    precedences into steps (:func:`cpad._orders.split_plan_ordered`)."""
    ordered: dict[RobotId, set] = {}
    for h in coord.hard:
        ordered.setdefault(h.before, set()).add(h.region)
        ordered.setdefault(h.after, set()).add(h.region)
    for r in coord.paths:
        if r in affected or not any(s.step for s in coord.sections[r]):
            coord.sections[r], next_id = O.split_plan_ordered(
                coord, r, coord.sections[r], ordered.get(r, set()), next_id)
    coord.forget_lookups()


def _endpoint_problems(coord: Coordination, robots: list, by_id: Mapping
                       ) -> tuple[list[Problem], dict[int, RobotId], list[HardPrecedence]]:
    """Starts and goals inside regions: the problems, the regions owned from the start
    (``coord.initial_convoy`` is set too) and the precedences that goals parked in regions
    force."""
    # Starts inside regions: the robot owns its whole first section from the start.
    problems: list[Problem] = []
    initial: dict[int, RobotId] = {}
    waits: dict[int, int] = {}  # region -> index of its "the other waits" note in problems
    dropped: set[int] = set()   # notes a blocking problem of the same region contradicts
    coord.initial_convoy = {}
    for r in robots:
        secs = coord.sections[r]
        if not secs or secs[0].span.lo > _EPS:
            continue
        pt = tuple(float(x) for x in coord.paths[r].start)
        for rid in secs[0].regions:
            reg = by_id[rid]
            other = reg.other(r)
            if reg.obstacle:
                problems.append(Problem(ProblemKind.START_IN_REGION, (r, other), rid, pt,
                                        f"{r!r} starts on obstacle path {other!r}'s band"))
            elif rid in initial and reg.kind is RegionKind.SAME_DIRECTION and (
                    c := coord.convoy(initial[rid], r)) is not None and O.lined_up(coord, reg, c):
                # a convoy lined up on its road: the follower shares from the start
                coord.initial_convoy[rid] = c.follower
                if c.follower == initial[rid]:
                    initial[rid] = r
            elif rid in initial and reg.kind is RegionKind.SAME_DIRECTION and (
                    c := coord.convoy(initial[rid], r)) is not None:
                dropped.add(waits.pop(rid, -1))
                problems.append(Problem(ProblemKind.START_IN_REGION, (c.leader, c.follower), rid,
                                        pt, f"{c.follower!r} starts level with or ahead of its "
                                        f"convoy leader {c.leader!r} in region {rid}",
                                        blocking=True))
            elif rid in initial:
                dropped.add(waits.pop(rid, -1))  # nobody can wait there: drop the note
                problems.append(Problem(ProblemKind.START_IN_REGION, (initial[rid], r), rid, pt,
                                        f"{initial[rid]!r} and {r!r} both start in sections "
                                        f"that share region {rid}", blocking=True))
            else:
                initial[rid] = r
                waits[rid] = len(problems)
                problems.append(Problem(ProblemKind.START_IN_REGION, (r, other), rid, pt,
                                        f"{r!r} starts inside region {rid} with {other!r}: "
                                        f"{other!r} waits until it has left"))
    problems = [p for k, p in enumerate(problems) if k not in dropped]
    # Goals inside regions: the robot parks there for good, so the other must pass first.
    forced: list[HardPrecedence] = []
    parked: dict[int, list[RobotId]] = {}
    for reg in coord.regions:
        for who in (reg.a, reg.b):
            if who in coord.obstacles:
                continue
            path = coord.paths[who]
            if reg.interval(who).hi >= path.length - _EPS:
                parked.setdefault(reg.id, []).append(who)
    for rid, whos in parked.items():
        reg = by_id[rid]
        for who in whos:
            other = reg.other(who)
            pt = tuple(float(x) for x in coord.paths[who].goal)
            both = len(whos) > 1
            problems.append(Problem(
                ProblemKind.GOAL_IN_REGION, (who, other), rid, pt,
                f"{who!r} and {other!r} both park inside region {rid}" if both else
                f"{who!r}'s goal lies inside region {rid} with {other!r}: {other!r} must pass first",
                blocking=both or reg.obstacle))
            if initial.get(rid) == who and not both:
                problems.append(Problem(
                    ProblemKind.GOAL_IN_REGION, (who, other), rid, pt,
                    f"{who!r} starts and parks inside region {rid}: {other!r} can never pass",
                    blocking=True))
            elif not both and not reg.obstacle:
                forced.append(HardPrecedence(other, who, rid, reg.interval(other).hi))

    return problems, initial, forced


def _check_cycles(coord: Coordination, problems: list, initial: dict, forced: list) -> None:
    """Precedences in a cycle with path order (an error, or a blocking problem where goals
    force them), then the checkpoints and mission plans."""
    robots = list(coord.paths)
    by_id = coord.region_index().by_id
    cyc = O.precedence_cycle(coord, coord.hard)
    if cyc:
        desc = ", ".join(f"{h.before!r} before {h.after!r} in region {h.region}" for h in cyc)
        err = HardCycleError(f"hard precedences form a cycle with path order: {desc}")
        err.cycle = list(cyc)
        raise err
    for h, why in O.started_against(coord, coord.hard, initial):
        problems.append(Problem(
            ProblemKind.HARD_CYCLE, (h.before, h.after), h.region,
            tuple(float(x) for x in coord.paths[h.after].start),
            f"hard precedence {h.before!r} before {h.after!r} in region {h.region} cannot be "
            f"kept: {why}", blocking=True))
    cyc = O.precedence_cycle(coord, coord.hard + forced)
    if cyc:
        names = tuple(dict.fromkeys(x for h in cyc for x in (h.before, h.after)))
        given = set(coord.hard)
        problems.append(Problem(ProblemKind.HARD_CYCLE, names, cyc[0].region, None,
                                "goals parked inside regions force an order that cannot be kept: "
                                + ", ".join(f"{h.before!r} before {h.after!r} (region {h.region}: "
                                            + ("a hard precedence given" if h in given else
                                               f"{h.after!r} parks there") + ")"
                                            for h in cyc), blocking=True))
        bad = {h.region for h in cyc}
        forced = [f for f in forced if f.region not in bad]
    coord.forced = forced
    coord.initial_owner = initial
    coord.problems = problems
    if coord.feasible:  # nothing is called feasible before the certificate has proven it
        from .certificate import certify

        problems += certify(coord).problems()  # whole: a change never hides an old gap

    # Checkpoints and mission plans.
    hard_after = {}
    for h in (*coord.hard, *coord.forced):
        hard_after.setdefault(h.after, set()).add(h.region)
    blocking_of: dict[RobotId, list[Problem]] = {}
    for p in problems:
        if p.blocking:
            for who in dict.fromkeys(p.robots):
                blocking_of.setdefault(who, []).append(p)
    coord.checkpoints = []
    coord.plans = {}
    for r in robots:
        actions: list[Action] = []
        for sec in coord.sections[r]:
            regs = [by_id[k] for k in sec.regions]
            if any(g.obstacle for g in regs):
                kind = CheckpointKind.OBSTACLE
            elif set(sec.regions) & hard_after.get(r, set()):
                kind = CheckpointKind.HARD
            else:
                kind = CheckpointKind.SOFT
            if not (sec.span.lo <= _EPS and sec.hold_s <= _EPS):
                coord.checkpoints.append(Checkpoint(r, sec.hold_s, sec.id, sec.regions, kind))
                actions.append(Action(ActionKind.DRIVE_TO, sec.hold_s, sec.id))
                actions.append(Action(ActionKind.HOLD, sec.hold_s, sec.id, kind.value))
            for g in regs:
                cv = coord.convoy(g.a, g.b)
                if cv is not None and cv.follower == r and g.kind is RegionKind.SAME_DIRECTION:
                    actions.append(Action(ActionKind.FOLLOW_LEADER, g.interval(r).lo, sec.id,
                                          str(cv.leader)))
            actions.append(Action(ActionKind.ENTER, sec.span.lo, sec.id))
            actions.append(Action(ActionKind.EXIT, sec.span.hi, sec.id))
        for p in blocking_of.get(r, ()):
            actions.append(Action(ActionKind.REQUEST_REPLAN, 0.0, None, p.message))
        actions.append(Action(ActionKind.ARRIVE, coord.paths[r].length))
        coord.plans[r] = MissionPlan(r, tuple(actions))
