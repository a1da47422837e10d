"""From a validated :class:`~.schema.ScenarioFile` to a :class:`~.model.Scenario`, with the
checks that relate several fields: robot ids named elsewhere, limits over the whole file
(waypoints, steps, people, grid cells), paths against bounds and obstacles, replay files."""

from __future__ import annotations

import math
import pathlib
from typing import Any

from cpad.limits import (MAX_GRID_CELLS, MAX_OBSTACLES, MAX_PEOPLE, MAX_SIM_STEPS,
                         MAX_TOTAL_WAYPOINTS)

from . import schema as S
from .errors import ScenarioError, fail
from .model import PersonSpec, RobotSpec, Scenario

__all__ = ["to_scenario", "finite_tree"]

SENSING_RESOLUTION = 0.1   # [m] the cell of sim2d.sensing's grid (motion_structure, lidar)
KNOWN_MAP_RESOLUTION = 0.2  # [m] sim2d.watching's default known-map cell


def finite_tree(v: Any, file: str, key: str) -> None:
    """Every number in a free-form value (nested tables and arrays) is finite."""
    if isinstance(v, float) and not math.isfinite(v):
        raise fail(file, key, "must be finite", v)
    if isinstance(v, dict):
        for k, x in v.items():
            finite_tree(x, file, f"{key}.{k}")
    elif isinstance(v, list):
        for i, x in enumerate(v):
            finite_tree(x, file, f"{key}[{i}]")


def _distinct(points: list, file: str, key: str) -> list:
    pts = [p for k, p in enumerate(points) if k == 0 or p != points[k - 1]]
    if len(pts) < 2:
        raise fail(file, key, "needs at least two distinct points (a path of zero length)", points)
    return pts


def _robots(f: S.ScenarioFile, data: dict, file: str) -> list[RobotSpec]:
    out, seen = [], set()
    total = sum(len(r.waypoints) for r in f.robots if r.waypoints is not None)
    if total > MAX_TOTAL_WAYPOINTS:
        raise fail(file, "robots", f"{total} waypoints in all, over the limit of "
                   f"{MAX_TOTAL_WAYPOINTS} (cpad.limits.MAX_TOTAL_WAYPOINTS)")
    for i, r in enumerate(f.robots):
        key = f"robots[{i}]"
        if r.id in seen:
            raise fail(file, f"{key}.id", "duplicate robot id", r.id)
        seen.add(r.id)
        if f.dispatch is not None:   # a lifelong run: a start, and tasks instead of a goal
            if r.waypoints is not None or r.goal is not None:
                raise fail(file, f"{key}.{'waypoints' if r.waypoints is not None else 'goal'}",
                           "with [dispatch] a robot has a start only (its tasks say where to go)")
            if r.start is None:
                raise fail(file, f"{key}.start", "missing required key (with [dispatch] a robot "
                           "needs a start)")
        elif r.waypoints is not None:
            if r.start is not None or r.goal is not None:
                raise fail(file, f"{key}.{'start' if r.start is not None else 'goal'}",
                           "give either waypoints, or start and goal (not both)")
            _distinct(r.waypoints, file, f"{key}.waypoints")
        elif r.start is None or r.goal is None:
            raise fail(file, f"{key}.{'goal' if r.start is not None else 'start'}" if (
                r.start is not None or r.goal is not None) else f"{key}.waypoints",
                "missing required key (a robot needs waypoints, or start and goal)")
        elif r.start == r.goal:
            raise fail(file, f"{key}.goal", "is the start: nothing to plan", list(r.goal))
        if r.start_delay >= f.duration:
            raise fail(file, f"{key}.start_delay", f"the robot would start after the run ends "
                       f"(duration = {f.duration:g} s)", r.start_delay)
        v = r.vehicle
        wheelbase = v.wheelbase if v.wheelbase is not None else max(0.5, 1.6 * r.radius)
        spec = RobotSpec(
            r.id, None if r.waypoints is None else [tuple(p) for p in r.waypoints], radius=r.radius, speed=r.speed,
            start_delay=r.start_delay, kind=v.kind, wheelbase=wheelbase,
            min_turning_radius=(v.min_turning_radius if v.min_turning_radius is not None
                                else 1.5 * wheelbase),
            max_accel=v.max_accel, max_decel=v.max_decel, max_yaw_rate=v.max_yaw_rate,
            driver=v.driver,
            driver_options={k: getattr(v, k) for k in ("url", "channel", "dbc")
                            if getattr(v, k) is not None})
        ends = ((r.start, r.start) if f.dispatch is not None else (r.start, r.goal)
                if spec.waypoints is None else (spec.waypoints[0], spec.waypoints[-1]))
        spec.start, spec.goal = (tuple(ends[0]), tuple(ends[1]))
        finite_tree(v.options, file, f"{key}.vehicle.options")
        if v.driver == "sim":
            for k in ("url", "channel", "dbc", "options"):
                if k in data["robots"][i].get("vehicle", {}):
                    raise fail(file, f"{key}.vehicle.{k}", "only for a vehicle driver other "
                               "than sim: it would do nothing here")
        spec.driver_options.update(v.options)
        if v.driver != "sim":
            import vehicles as drivers

            if v.driver not in drivers.available():
                raise fail(file, f"{key}.vehicle.driver", "unknown vehicle driver (available: "
                           f"{', '.join(drivers.available())})", v.driver)
        if r.lidar is not None:
            li = r.lidar
            if li.period < f.dt:
                raise fail(file, f"{key}.lidar.period", f"must be at least dt ({f.dt:g} s): "
                           "the simulator scans at most once a step", li.period)
            if li.min_range >= li.max_range:
                raise fail(file, f"{key}.lidar.min_range", f"must be below max_range "
                           f"({li.max_range:g})", li.min_range)
            spec.lidar = {"beams": li.beams, "fov_deg": li.fov_deg, "max_range": li.max_range,
                          "min_range": li.min_range, "noise": li.noise, "period": li.period}
        out.append(spec)
    return out


# keys that do something only for one kind of person: a given key the run would ignore is an error
_REPLAY_ONLY = {"offset": "a replay file", "rotation": "a replay file"}
_ROUTE_ONLY = {k: "a route (a replay moves as recorded)" for k in
               ("speed", "noise", "at_end", "start_time", "rate", "stop_time", "virtual_path")}


def _people(f: S.ScenarioFile, raw: list, file: str, base: pathlib.Path) -> list[PersonSpec]:
    out = []
    expected = 0.0   # people the scenario puts in the world over its duration
    for i, p in enumerate(f.people):
        key = f"people[{i}]"
        if (p.route is None) == (p.file is None):
            raise fail(file, key, "needs exactly one of route or file")
        unused = dict(_ROUTE_ONLY if p.file is not None else _REPLAY_ONLY)
        if p.route is not None and p.rate == 0:
            unused["stop_time"] = "a spawner (rate > 0)"
        for k in raw[i]:
            if k in unused:
                raise fail(file, f"{key}.{k}", f"only for {unused[k]}: it would do nothing here")
        if p.stop_time is not None and p.stop_time < p.start_time:
            raise fail(file, f"{key}.stop_time", f"must not be before start_time "
                       f"({p.start_time:g})", p.stop_time)
        ps = PersonSpec(speed=p.speed, noise=p.noise, at_end=p.at_end, start_time=p.start_time,
                        rate=p.rate, stop_time=p.stop_time, virtual_path=p.virtual_path,
                        radius=p.radius, offset=tuple(p.offset), rotation=p.rotation)
        if p.route is not None:
            _distinct(p.route, file, f"{key}.route")
            ps.route = [tuple(q) for q in p.route]
            end = f.duration if p.stop_time is None else min(p.stop_time, f.duration)
            expected += p.rate * max(0.0, end - p.start_time) if p.rate > 0 else 1
        else:
            fp = pathlib.Path(p.file)
            ps.file = fp if fp.is_absolute() else base / fp
            expected += _replay_count(ps.file, file, f"{key}.file")
        if expected > MAX_PEOPLE:
            raise fail(file, key, f"about {expected:.0f} people over the run, over the limit of "
                       f"{MAX_PEOPLE} (cpad.limits.MAX_PEOPLE; lower rate or duration)")
        out.append(ps)
    return out


def _replay_count(path: pathlib.Path, file: str, key: str) -> int:
    """The number of recorded walks in a replay file (read now, so a bad file fails here)."""
    from ..people import load_ucy

    try:
        n = len(load_ucy(path))
    except ValueError as e:   # PedestrianFileError: names the file and the line
        raise fail(file, key, str(e)) from None
    if n == 0:
        raise fail(file, key, f"{path}: no pedestrian with two samples or more: nothing to "
                   "replay")
    return n


def _within_path(s: float | None, r: RobotSpec, file: str, key: str) -> None:
    """``s`` [m] lies on ``r``'s given path (a planned one is not known yet)."""
    if s is None or r.waypoints is None:
        return
    length = sum(math.dist(p, q) for p, q in zip(r.waypoints, r.waypoints[1:]))
    if s > length:
        raise fail(file, key, f"lies beyond the end of {r.id!r}'s path ({length:.2f} m): the "
                   "robot after it would wait for ever", s)


def _pairs(co: S.Coordination, robots: dict[str, RobotSpec], file: str
           ) -> tuple[list[dict], list[dict]]:
    ids = robots.keys()
    hard, convoys = [], []
    seen = set()
    for table, first, second, out in (("hard", "before", "after", hard),
                                      ("convoys", "leader", "follower", convoys)):
        for i, h in enumerate(getattr(co, table)):
            key = f"coordination.{table}[{i}]"
            a, b = getattr(h, first), getattr(h, second)
            for k, x in ((first, a), (second, b)):
                if x not in ids:
                    raise fail(file, f"{key}.{k}", "unknown robot id", x)
            if a == b:
                raise fail(file, key, f"{first} and {second} are the same robot", a)
            if table == "convoys":
                if (a, b) in seen:
                    raise fail(file, key, f"duplicate convoy {a!r} -> {b!r}")
                seen.add((a, b))
                out.append({"leader": a, "follower": b, "gap": h.gap})
            else:
                _within_path(h.s, robots[a], file, f"{key}.s")
                out.append({"before": a, "after": b, "s": h.s})
    _contradictions(co, file)
    return hard, convoys


def _contradictions(co: S.Coordination, file: str) -> None:
    """Orders no run can keep: a convoy cycle (A follows B, B follows A, or longer), a hard
    precedence against a convoy (the follower to enter before its leader), and two hard
    precedences in opposite directions at the regions' entries (no ``s``), each a deadlock."""
    follows = {}   # follower -> [(leader, index)]
    for i, c in enumerate(co.convoys):
        follows.setdefault(c.follower, []).append((c.leader, i))
    for i, c in enumerate(co.convoys):   # a leader chain that comes back to this follower
        seen, todo = {c.follower}, [c.leader]
        while todo:
            x = todo.pop()
            if x in seen:
                if x == c.follower:
                    raise fail(file, f"coordination.convoys[{i}]", f"convoy cycle: {c.follower!r} "
                               f"follows {c.leader!r}, and {c.leader!r} follows {c.follower!r} "
                               "(directly or down a convoy chain): each would wait behind the "
                               "other", [c.leader, c.follower])
                continue
            seen.add(x)
            todo += [lead for lead, _ in follows.get(x, [])]
    pairs = {(c.leader, c.follower): i for i, c in enumerate(co.convoys)}
    entry = {}
    for i, h in enumerate(co.hard):
        j = pairs.get((h.after, h.before))
        if j is not None:
            raise fail(file, f"coordination.hard[{i}]", f"{h.before!r} before {h.after!r} "
                       f"contradicts coordination.convoys[{j}], where {h.before!r} follows "
                       f"{h.after!r}")
        if h.s is None:
            k = entry.get((h.after, h.before))
            if k is not None:
                raise fail(file, f"coordination.hard[{i}]", f"{h.before!r} before {h.after!r} "
                           f"contradicts coordination.hard[{k}] ({h.after!r} before "
                           f"{h.before!r}, both at the regions' entries)")
            entry[(h.before, h.after)] = i


def _grid_cells(bounds, resolution: float) -> float:
    xmin, ymin, xmax, ymax = bounds
    return math.ceil((xmax - xmin) / resolution) * math.ceil((ymax - ymin) / resolution)


def _motion_structure(f: S.ScenarioFile, bounds, ids: set[str], file: str) -> None:
    ms = f.motion_structure
    for i, o in enumerate(ms.observers or []):
        if o not in ids:
            raise fail(file, f"motion_structure.observers[{i}]", "unknown robot id", o)
    if ms.enabled:
        grids = [("motion_structure.resolution", ms.resolution or KNOWN_MAP_RESOLUTION)]
        if ms.source == "lidar":
            grids.append(("world.bounds", SENSING_RESOLUTION))
        for key, res in grids:
            n = _grid_cells(bounds, res)
            if n > MAX_GRID_CELLS:
                raise fail(file, key, f"the motion_structure grids would have {n:.3g} cells of "
                           f"{res:g} m, over the limit of {MAX_GRID_CELLS} "
                           "(cpad.limits.MAX_GRID_CELLS)")


def _map(w: S.World, file: str, base: pathlib.Path):
    """The world's ROS map as obstacles (:func:`sim2d.maps.map_obstacles`), or (None, None)."""
    if w.map is None:
        return None, None
    from cpad.errors import InputError

    from ..maps import map_obstacles

    path = pathlib.Path(w.map)
    path = path if path.is_absolute() else base / path
    try:
        return map_obstacles(path, unknown_is_free=w.map_unknown == "free"), path
    except InputError as e:   # occupancy.io.MapFileError and the limits: name the file
        raise fail(file, "world.map", str(e)) from None


def to_scenario(f: S.ScenarioFile, data: dict, path: str | pathlib.Path | None) -> Scenario:
    """The :class:`Scenario` of a converted file, after the cross-field checks."""
    file = str(path) if path is not None else "<scenario>"
    base = pathlib.Path(path).parent if path is not None else pathlib.Path(".")
    w = f.world
    extra, map_path = _map(w, file, base)
    b = w.bounds if w.bounds is not None else (extra.bounds if extra is not None else None)
    if b is None:
        raise fail(file, "world.bounds", "missing required key (needed unless world.map is given)")
    if not (b[2] > b[0] and b[3] > b[1]):
        raise fail(file, "world.bounds", "needs xmax > xmin and ymax > ymin", list(b))
    steps = f.duration / f.dt
    if steps > MAX_SIM_STEPS:
        raise fail(file, "duration", f"is {steps:.3g} steps of dt = {f.dt:g} s, over the limit of "
                   f"{MAX_SIM_STEPS} (cpad.limits.MAX_SIM_STEPS)", f.duration)
    if len(w.obstacles) + len(w.walls) > MAX_OBSTACLES:
        raise fail(file, "world", f"{len(w.obstacles) + len(w.walls)} obstacles and walls, over "
                   f"the limit of {MAX_OBSTACLES} (cpad.limits.MAX_OBSTACLES)")
    obstacles = [{"name": o.name if o.name is not None else f"obstacle{i}",
                  "polygon": [tuple(p) for p in o.polygon]} for i, o in enumerate(w.obstacles)]
    walls = []
    for i, o in enumerate(w.walls):
        if o.from_ == o.to:
            raise fail(file, f"world.walls[{i}]", "from and to are the same point", list(o.to))
        walls.append({"name": o.name if o.name is not None else f"wall{i}",
                      "from": tuple(o.from_), "to": tuple(o.to), "thickness": o.thickness})
    if extra is not None:
        if len(obstacles) + len(walls) + len(extra.obstacles) > MAX_OBSTACLES:
            raise fail(file, "world.map", f"{len(extra.obstacles)} map rectangles with the "
                       f"{len(obstacles) + len(walls)} obstacles and walls are over the limit of "
                       f"{MAX_OBSTACLES} (cpad.limits.MAX_OBSTACLES)")
        obstacles += extra.obstacles
    robots = _robots(f, data, file)
    ids = {r.id for r in robots}
    co = f.coordination
    if co.priorities is not None:
        for i, x in enumerate(co.priorities):
            if x not in ids:
                raise fail(file, f"coordination.priorities[{i}]", "unknown robot id", x)
            if x in co.priorities[:i]:
                raise fail(file, f"coordination.priorities[{i}]", "robot listed twice", x)
    hard, convoys = _pairs(co, {r.id: r for r in robots}, file)
    diagonal = math.hypot(b[2] - b[0], b[3] - b[1])
    if co.margin > diagonal:
        raise fail(file, "coordination.margin", f"is larger than the world (its diagonal is "
                   f"{diagonal:.3g} m): every path would conflict with every other", co.margin)
    ms = f.motion_structure
    if ms.period is not None and ms.period < f.dt:
        raise fail(file, "motion_structure.period", f"must be at least dt ({f.dt:g} s): the "
                   "watcher runs at most once a step", ms.period)
    _motion_structure(f, b, ids, file)
    people = _people(f, data.get("people", []), file, base)
    scn = Scenario(
        name=f.name if f.name is not None else pathlib.Path(file).stem,
        path=pathlib.Path(path) if path is not None else None,
        bounds=tuple(float(x) for x in b), robots=robots, people=people, obstacles=obstacles,
        walls=walls, boundary=w.boundary, seed=f.seed, duration=f.duration,
        deadlock_timeout=f.deadlock_timeout, dt=f.dt, margin=co.margin,
        stopping_distance=co.stopping_distance,
        priorities=list(co.priorities) if co.priorities is not None else None,
        hard=hard, convoys=convoys, policy=co.policy, follow=co.follow,
        follow_gap=co.follow_gap,
        motion_structure=dict(data.get("motion_structure", {})),
        occupancy=dict(data.get("occupancy", {})), planning=dict(data.get("planning", {})),
        map=map_path)
    if f.dispatch is not None:
        _lifelong(f, data, scn, file)
    elif f.tasks or f.chargers:
        raise fail(file, "tasks" if f.tasks else "chargers", "needs a [dispatch] table (a "
                   "lifelong run)")
    check_geometry(scn, file)
    return scn


def _lifelong(f: S.ScenarioFile, data: dict, scn: Scenario, file: str) -> None:
    """The ``[dispatch]``, ``[[tasks]]`` and ``[[chargers]]`` of a lifelong run, as given
    (tasks are read by :func:`cpad.tasks.load_tasks` on the map when the run starts)."""
    d = f.dispatch
    if d.horizon / f.dt > MAX_SIM_STEPS:
        raise fail(file, "dispatch.horizon", f"{d.horizon / f.dt:.0f} steps of dt = {f.dt:g} s, "
                   f"over the limit of {MAX_SIM_STEPS} (cpad.limits.MAX_SIM_STEPS)", d.horizon)
    for k, (lo, hi) in (("pause_duration", d.pause_duration),
                        ("generator.service", d.generator.service if d.generator else (0, 0))):
        if lo > hi:
            raise fail(file, f"dispatch.{k}", "low above high", [lo, hi])
    g = d.generator
    if g is not None and (g.rate is None) == (g.backlog is None):
        raise fail(file, "dispatch.generator", "give exactly one of rate [1/s] and backlog")
    if d.energy is not None and not f.chargers:
        raise fail(file, "chargers", "[dispatch.energy] needs at least one [[chargers]] place")
    if not f.tasks and g is None:
        raise fail(file, "tasks", "a lifelong run needs [[tasks]] or a [dispatch.generator]")
    xmin, ymin, xmax, ymax = scn.bounds
    for i, c in enumerate(f.chargers):
        if not (xmin <= c.point[0] <= xmax and ymin <= c.point[1] <= ymax):
            raise fail(file, f"chargers[{i}].point", f"lies outside world.bounds "
                       f"{list(scn.bounds)}", list(c.point))
    scn.dispatch = dict(data["dispatch"])
    scn.tasks = [dict(t) for t in data.get("tasks", [])]
    scn.chargers = [tuple(c.point) for c in f.chargers]


def check_geometry(scn: Scenario, file: str) -> None:
    """Starts, goals and paths against the bounds and the static obstacles."""
    import shapely

    xmin, ymin, xmax, ymax = scn.bounds
    solids = []
    for i, o in enumerate(scn.obstacles):
        poly = shapely.Polygon(o["polygon"])
        if not poly.is_valid or poly.area <= 0:
            raise fail(file, f"world.obstacles[{i}].polygon", "is not a simple polygon with "
                       f"positive area ({shapely.is_valid_reason(poly)})")
        solids.append((o["name"], poly))
    for w in scn.walls:
        solids.append((w["name"], shapely.LineString([w["from"], w["to"]]).buffer(w["thickness"] / 2)))
    tree = shapely.STRtree([s for _, s in solids])
    _check_endpoints(scn, file, solids, tree)
    for i, r in enumerate(scn.robots):
        key = f"robots[{i}]"
        if r.waypoints is None:
            continue
        for j, (x, y) in enumerate(r.waypoints):
            if not (xmin <= x <= xmax and ymin <= y <= ymax):
                raise fail(file, f"{key}.waypoints[{j}]", f"lies outside world.bounds "
                           f"{list(scn.bounds)}", [x, y])
        start = shapely.Point(r.waypoints[0]).buffer(r.radius)
        line = shapely.LineString(_distinct(r.waypoints, file, f"{key}.waypoints"))
        for k in sorted(tree.query(start, predicate="intersects")):
            raise fail(file, f"{key}.waypoints[0]", f"robot {r.id!r} starts inside obstacle "
                       f"{solids[k][0]!r}", list(r.waypoints[0]))
        for k in sorted(tree.query(line, predicate="intersects")):
            x, y = line.intersection(solids[k][1]).representative_point().coords[0]
            raise fail(file, f"{key}.waypoints", f"path of robot {r.id!r} runs through obstacle "
                       f"{solids[k][0]!r} at ({x:.2f}, {y:.2f})")


def _check_endpoints(scn: Scenario, file: str, solids: list, tree) -> None:
    """Robots to plan for: start and goal inside the bounds, clear of the obstacles, and no two
    robots' discs overlapping at their starts or at their goals."""
    import shapely

    xmin, ymin, xmax, ymax = scn.bounds
    plan = [(i, r) for i, r in enumerate(scn.robots) if r.waypoints is None]
    for which in ("start", "goal"):
        for i, r in plan:
            key = f"robots[{i}].{which}"
            x, y = p = getattr(r, which)
            if not (xmin + r.radius <= x <= xmax - r.radius and ymin + r.radius <= y <= ymax - r.radius):
                raise fail(file, key, f"robot {r.id!r} does not fit inside world.bounds "
                           f"{list(scn.bounds)} there", list(p))
            disc = shapely.Point(p).buffer(r.radius)
            for k in sorted(tree.query(disc, predicate="intersects")):
                raise fail(file, key, f"robot {r.id!r} would stand inside obstacle "
                           f"{solids[k][0]!r}", list(p))
    _overlaps(scn, file)


def _overlaps(scn: Scenario, file: str) -> None:
    """No two robots' discs overlap at their starts (a collision at t = 0) or at their goals
    (one of them could never arrive); touching is allowed."""
    import numpy as np
    import shapely

    rmax = max(r.radius for r in scn.robots)
    for which in ("start", "goal"):
        pts = np.array([getattr(r, which) for r in scn.robots], dtype=float)
        tree = shapely.STRtree(shapely.points(pts))
        for n, r in enumerate(scn.robots):
            for m in sorted(tree.query(shapely.Point(pts[n]), predicate="dwithin",
                                       distance=r.radius + rmax)):
                o = scn.robots[m]
                if m < n and math.dist(pts[m], pts[n]) < r.radius + o.radius - 1e-9:
                    if r.waypoints is None:
                        key = f"robots[{n}].{which}"
                    else:
                        key = f"robots[{n}].waypoints[{0 if which == 'start' else len(r.waypoints) - 1}]"
                    raise fail(file, key, f"robots {o.id!r} and {r.id!r} overlap at their "
                               f"{which}s", pts[n].tolist())
