"""Run a scenario: the pymunk world driven by the CPAD runtime through the Vehicle protocol.

>>> from sim2d.runner import run_scenario                      # doctest: +SKIP
>>> out = run_scenario("examples/intersection.toml", seed=1)   # doctest: +SKIP
>>> out.outcome.collisions, out.outcome.deadlock, out.outcome.ok   # doctest: +SKIP
(0, False, True)

``out.outcome`` is a :class:`cpad.Outcome` (DESIGN §6; ``to_dict()`` is the JSON of ``cpad run
--json``) with the discrete outcomes golden tests compare: the order in which robots entered
each region (``entries``) and where each robot held and why (``held``).

Robots given as a start and a goal (``Scenario.to_plan``), and every robot under ``[planning]
repair = true``, get their paths from :func:`cpad.planning.plan_fleet` on the scenario's known
map before anything is built (:func:`plan_scenario`); the outcome then has a ``"planning"``
part (what the planner did and which robots' paths it changed).
"""

from __future__ import annotations

import logging
import math
import pathlib
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

import cpad
from cpad.builder import Coordination
from cpad.errors import DriverError, InputError
from cpad.executor import RegionMonitor
from cpad.mission import MissionController
from cpad.outcome import Outcome, RobotOutcome
from cpad.runtime import Arbiter, ObstacleState
from cpad.vehicle import VehicleState

from .scenario import Scenario, ScenarioError, load_scenario

__all__ = ["run_scenario", "RunOutcome", "build_world", "build_coordination", "Run",
           "plan_scenario", "ScenarioPlan", "PlanningError", "planned_paths"]

log = logging.getLogger(__name__)


@dataclass
class RunOutcome:
    """What :func:`run_scenario` returns: the run's :class:`cpad.Outcome` and what it leaves
    behind for pictures (the coordination, the kept frames, the static world)."""

    outcome: Outcome
    coordination: Coordination
    frames: list = field(default_factory=list)
    static: Any = None
    wall_time: float = 0.0  # [s]
    plan: "ScenarioPlan | None" = None  # where the paths came from (None: a coordination given)

    @property
    def result(self) -> dict:
        """``outcome.to_dict()``: the JSON of ``cpad run --json`` (DESIGN §6)."""
        return self.outcome.to_dict()

    @property
    def realtime_factor(self) -> float:
        return self.outcome.sim_time / self.wall_time if self.wall_time > 0 else math.inf


def _stopping_distance(spec, scn: Scenario) -> float:
    if scn.stopping_distance is not None:
        return scn.stopping_distance
    v = spec.speed
    # braking distance, one control step of reaction, and room for tracking error
    return v * v / (2.0 * spec.max_decel) + v * scn.dt + 0.3


def virtual_paths(scn: Scenario) -> dict[str, cpad.ObstaclePath]:
    """The people's routes declared ``virtual_path = true``, as obstacle paths."""
    out = {}
    for i, p in enumerate(scn.people):
        if p.virtual_path and p.route is not None:
            out[f"person_route{i}"] = cpad.ObstaclePath(
                p.route, radius=p.radius + 2.0 * p.noise + 0.2, speed=p.speed)
    return out


def _as_path(p) -> cpad.Path:
    return p if isinstance(p, cpad.Path) else cpad.Path(p)


def _drivable(r, p: cpad.Path) -> cpad.Path:
    """The path robot ``r`` follows: corners rounded to its turning radius (car-like robots),
    so the coordination is computed on the path the vehicle drives. Rounding two corners that
    share a short segment can leave two arc ends a rounding error apart; those points are
    merged (a segment of 1e-15 m sums to no arc length and the vehicle's tracker divides by it)."""
    if r.kind != "bicycle":
        return p
    q = p.rounded(r.min_turning_radius)
    pts = q.points
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-9
    keep[-1] = True
    return q if keep.all() else cpad.Path(pts[keep])


def planned_paths(scn: Scenario) -> dict[str, cpad.Path]:
    """The robots' own waypoints as drivable paths (robots given as start and goal have none:
    :func:`plan_scenario` plans them)."""
    return {r.id: _drivable(r, cpad.Path(r.waypoints, name=f"robots[{r.id!r}].waypoints"))
            for r in scn.robots if r.waypoints is not None}


class PlanningError(InputError):
    """:func:`cpad.planning.plan_fleet` could not give a scenario's robots coordinated paths;
    the message (one line) names the file, the robots and the places."""


@dataclass
class ScenarioPlan:
    """The paths a scenario's robots drive and where they came from.

    ``paths``: robot -> drivable path (every robot); ``fleet``: the
    :class:`cpad.planning.FleetPlan` (None when nothing was planned); ``planned``: the robots
    given as start and goal; ``changed``: robot given as waypoints -> the repair step that
    replaced its path; ``own``: the robots' own paths (:func:`planned_paths`); ``before``: the
    blocking problems of those paths, built as the scenario says (None when some robots had no
    path), for reports.
    """

    paths: dict[str, cpad.Path]
    fleet: Any = None
    planned: tuple[str, ...] = ()
    changed: dict[str, str] = field(default_factory=dict)
    own: dict[str, cpad.Path] = field(default_factory=dict)
    before: list | None = None

    def to_dict(self) -> dict:
        """The outcome's ``"planning"`` part."""
        d = {"planned": list(self.planned), "changed": dict(self.changed),
             "lengths": {r: round(p.length, 3) for r, p in self.paths.items()},
             "blocking_before": None if self.before is None else [p.to_dict() for p in self.before]}
        if self.fleet is not None:
            d.update(status=self.fleet.status.value, method=self.fleet.method,
                     steps=list(self.fleet.steps), cpu_s=round(self.fleet.cpu_s, 4))
        return d

    def report(self) -> list[str]:
        """One line per planned or replaced path, and the planner's steps (for the CLI)."""
        if self.fleet is None:
            return []
        fp = self.fleet
        out = [f"planning: plan_fleet {fp.status.value} by {fp.method} in {fp.cpu_s:.2f} s CPU "
               "(blocking problems: " + ", ".join(
                   f"{st['step']} {st['blocking_before']} -> {st['blocking']}"
                   if "blocking_before" in st else f"{st['step']} {st['blocking']}"
                   for st in fp.steps) + ")"]
        for r in self.planned:
            out.append(f"  planned {r}: {self.paths[r].length:.2f} m")
        for r, how in self.changed.items():
            out.append(f"  changed {r} ({how}): {self.own[r].length:.2f} m -> "
                       f"{self.paths[r].length:.2f} m")
        if not self.planned and not self.changed:
            out.append("  no path changed")
        return out


def _stopping_distances(scn: Scenario) -> dict[str, float]:
    return {r.id: _stopping_distance(r, scn) for r in scn.robots}


def plan_scenario(scn: Scenario, *, seed: int | None = None, repair: bool | None = None
                  ) -> ScenarioPlan:
    """Every robot's path: its own waypoints, or :func:`cpad.planning.plan_fleet`'s.

    plan_fleet runs when some robots give only a start and a goal, or with ``repair`` (default:
    ``[planning] repair``), on the scenario's static obstacles (:meth:`sim2d.maps.KnownMap.
    for_planning`), with each robot's radius, the scenario's margin, stopping distances and
    speeds, ``seed`` (default: the scenario's) and ``[planning] time_limit``. The robots' own
    waypoints are its first paths; without ``repair`` they must stay as they are (plan_fleet
    cannot pin a path, so a plan that would replace one is refused). A plan that stays
    infeasible, an endpoint off the free space or unreachable: :class:`PlanningError`.
    """
    repair = bool(scn.planning.get("repair", False)) if repair is None else bool(repair)
    own = planned_paths(scn)
    if not scn.to_plan and not repair:
        return ScenarioPlan(own, own=own)
    from cpad.planning import plan_fleet

    from .maps import KnownMap

    file = scn.path or scn.name
    seed = scn.seed if seed is None else seed
    before = None
    if not scn.to_plan:
        before = [p for p in build_coordination(scn, paths=own).problems if p.blocking]
    limit = scn.planning.get("time_limit")
    try:
        fp = plan_fleet(KnownMap.for_planning(scn),
                        {r.id: own[r.id].start if r.id in own else r.start for r in scn.robots},
                        {r.id: own[r.id].goal if r.id in own else r.goal for r in scn.robots},
                        {r.id: cpad.Footprint(r.radius) for r in scn.robots}, seed=int(seed),
                        paths={r: p.points for r, p in own.items()}, margin=scn.margin,
                        stopping_distance=_stopping_distances(scn),
                        speeds={r.id: r.speed for r in scn.robots},
                        **({} if limit is None else {"time_limit": float(limit)}))
    except InputError as e:
        raise PlanningError(f"{file}: [planning]: {e}") from None
    if not fp:
        where = "; ".join(fp.why.splitlines())
        raise PlanningError(
            f"{file}: [planning]: plan_fleet found no coordinated paths ({fp.status.value} after "
            f"{fp.cpu_s:.1f} s CPU; {len(fp.problems)} blocking problems left: {where})")
    moved = sorted(r for r in fp.changed if r in own)
    if moved and not repair:
        raise PlanningError(
            f"{file}: [planning]: robots {moved} give waypoints, and plan_fleet can coordinate "
            "the robots given as start and goal only by changing them (it cannot keep a path "
            "fixed); set [planning] repair = true to let it, or give them a start and a goal")
    paths = {}
    for r in scn.robots:
        p = own.get(r.id)
        paths[r.id] = p if p is not None and r.id not in fp.changed else \
            _drivable(r, cpad.Path(fp.coordination.paths[r.id].points))
    return ScenarioPlan(paths, fp, tuple(r.id for r in scn.to_plan),
                        {r: fp.changed[r] for r in moved}, own, before)


def build_coordination(scn: Scenario, *, obstacles: dict | None = None,
                       paths: dict | None = None) -> Coordination:
    """The CPAD for the scenario's paths (``paths`` overrides them; default
    :func:`plan_scenario`'s, planned with the scenario's seed)."""
    paths = paths or plan_scenario(scn).paths
    try:
        return cpad.build(
            paths, {r.id: cpad.Footprint(r.radius) for r in scn.robots},
            margin=scn.margin,
            stopping_distance=_stopping_distances(scn),
            speeds={r.id: r.speed for r in scn.robots},
            hard=[cpad.HardPrecedence(h["before"], h["after"], s=h["s"]) for h in scn.hard],
            convoys=[cpad.Convoy(c["leader"], c["follower"], c["gap"]) for c in scn.convoys],
            obstacles=virtual_paths(scn) if obstacles is None else obstacles,
            priorities=scn.priorities, follow=scn.follow, follow_gap=scn.follow_gap)
    except InputError as e:  # a contradiction among the file's orders: name the file
        if scn.path is None or str(scn.path) in str(e):
            raise
        raise _named(e, f"{scn.path}: {e}") from None


def _named(e: InputError, message: str) -> InputError:
    """``e``'s class with ``message`` (a ScenarioError if that class takes other arguments)."""
    try:
        return type(e)(message)
    except TypeError:
        return ScenarioError(message)


def build_world(scn: Scenario, *, seed: int | None = None, paths: dict | None = None):
    """The pymunk world: bounds, obstacles, robots at their starts (headed along ``paths``,
    default :func:`plan_scenario`'s for ``seed``), people."""
    from .lidar import LidarSpec
    from .world import World

    seed = scn.seed if seed is None else seed
    paths = paths or plan_scenario(scn, seed=seed).paths
    w = World(scn.bounds, dt=scn.dt, seed=seed)
    if scn.boundary:
        w.add_boundary()
    for o in scn.obstacles:
        w.add_obstacle(o["polygon"], name=o["name"])
    for wall in scn.walls:
        w.add_wall(wall["from"], wall["to"], wall["thickness"], name=wall["name"])
    for r in scn.robots:
        path = _as_path(paths[r.id])
        lidar = LidarSpec.from_dict(r.lidar) if r.lidar else None
        w.add_robot(r.id, (*path.start, path.heading_at(0.0)), r.radius, kind=r.kind,
                    wheelbase=r.wheelbase, min_turning_radius=r.min_turning_radius,
                    max_yaw_rate=r.max_yaw_rate, max_speed=r.speed, max_accel=r.max_accel,
                    max_decel=r.max_decel, lidar=lidar)
    rng = np.random.default_rng([seed, 7])
    for p in scn.people:
        if p.file is not None:
            from .people import load_ucy

            w.add_replay(load_ucy(p.file), offset=p.offset, rotation=p.rotation, radius=p.radius)
        elif p.rate > 0:
            w.add_spawner(p.route, p.rate, speed=p.speed, noise=p.noise, radius=p.radius,
                          start_time=p.start_time,
                          stop_time=math.inf if p.stop_time is None else p.stop_time,
                          at_end=p.at_end)
        else:
            w.add_person(p.route, speed=p.speed, noise=p.noise, radius=p.radius,
                         start_time=p.start_time, at_end=p.at_end,
                         rng=np.random.default_rng(rng.integers(2**32)))
    return w


def obstacle_states(world, virtual_paths: dict) -> dict[str, list[ObstacleState]]:
    """For each virtual path, the people on its band: their arc length along it and their
    signed speed along it (ground truth from the world)."""
    out: dict[str, list[ObstacleState]] = {}
    if not virtual_paths:
        return out
    people = world.people_states()
    for oid, op in virtual_paths.items():
        states = []
        for p in people:
            q = (p.x, p.y)
            s = op.path.project(q)
            foot = op.path.point_at(s)
            if math.hypot(q[0] - foot[0], q[1] - foot[1]) <= op.radius + p.radius:
                h = op.path.heading_at(s)
                states.append(ObstacleState(s, p.vx * math.cos(h) + p.vy * math.sin(h)))
        out[oid] = states
    return out


class Run:
    """One scenario run, stepped by :meth:`step` (``run_scenario`` loops it to the end).

    Each step: controllers report, the arbiter decides (with the people's positions on the
    virtual paths), controllers command their vehicles, the world steps.
    """

    def __init__(self, scn: Scenario, *, seed: int | None = None, policy: str | None = None,
                 coordination: Coordination | None = None, world=None,
                 vehicles: dict | None = None):
        self.scn = scn
        self.seed = scn.seed if seed is None else seed
        #: the planned paths (None when a coordination was given)
        self.plan = plan_scenario(scn, seed=self.seed) if coordination is None else None
        paths = self.plan.paths if self.plan is not None else dict(coordination.paths)
        self.world = world if world is not None else build_world(scn, seed=self.seed, paths=paths)
        self.coord = coordination if coordination is not None else \
            build_coordination(scn, paths=paths)
        self.arbiter = Arbiter(self.coord, policy=policy or scn.policy,
                               report_timeout=max(1.0, 10 * scn.dt))
        vehicles = dict(vehicles or {})
        self.external: dict = {}  # robots driven through a driver; the world mirrors them
        for r in scn.robots:
            if r.driver != "sim" and r.id not in vehicles:
                import vehicles as drivers

                try:
                    vehicles[r.id] = drivers.open(r.driver, **r.driver_options)
                except Exception as e:  # a driver that cannot open names the robot
                    raise DriverError(f"{scn.path}: robots[{r.id!r}].vehicle: driver "
                                       f"{r.driver!r} failed to open: {e}") from e
        for rid, veh in vehicles.items():
            if veh is not self.world.robot(rid):
                self.external[rid] = veh
        self.realtime = any(getattr(v.capabilities, "realtime", False) for v in self.external.values())
        self.controllers = {
            r.id: MissionController(r.id, vehicles.get(r.id) or self.world.robot(r.id),
                                    self.arbiter, speed=r.speed)
            for r in scn.robots}
        self.delay = {r.id: r.start_delay for r in scn.robots}
        self.started: set = set()
        self.monitor = RegionMonitor(self.coord)
        self.last_progress_t = 0.0
        self.last_s = {r.id: 0.0 for r in scn.robots}
        self.deadlock = False
        self.hooks: list[Callable[["Run"], None]] = []

    @property
    def t(self) -> float:
        return self.world.t

    def obstacle_states(self) -> dict[str, list[ObstacleState]]:
        """Where people stand on the virtual paths (ground truth from the world)."""
        return obstacle_states(self.world, self.coord.obstacles)  # learned ones included

    def done(self) -> bool:
        return all(c.stats.arrival_time is not None for c in self.controllers.values())

    def step(self) -> None:
        t = self.world.t
        for rid, ctl in self.controllers.items():
            if rid not in self.started and t + 1e-9 >= self.delay[rid]:
                ctl.start()
                self.started.add(rid)
            if rid in self.started:
                ctl.report(t)
            else:
                self.arbiter.report(cpad.runtime.RobotReport(rid, 0.0, 0.0, "stopped", t))
        decisions = self.arbiter.update(t, obstacles=self.obstacle_states())
        for rid in self.started:
            self.controllers[rid].apply(t, decisions[rid])
        for hook in self.hooks:
            hook(self)
        for rid, veh in self.external.items():
            self.world.robot(rid).mirror(veh.pose(), veh.speed())
        self.monitor.observe(t, self.arbiter)
        moved = len(self.started) < len(self.controllers)
        for rid, ctl in self.controllers.items():
            st = ctl.vehicle.status()
            if st.state is VehicleState.NOT_READY:
                # a real autopilot still converging after boot (bounded by its driver's readiness
                # timeout, then a fault): waiting for it is not a deadlock
                moved = True
            s = st.progress or 0.0
            if s > self.last_s[rid] + 1e-3:
                self.last_s[rid] = s
                moved = True
        if moved:
            self.last_progress_t = t
        elif t - self.last_progress_t > self.scn.deadlock_timeout and not self.done():
            self.deadlock = True
        self.world.step()

    def close(self) -> None:
        """Close the drivers of externally driven robots (leaves them stopped)."""
        for veh in self.external.values():
            try:
                veh.close()
            except Exception:  # noqa: BLE001 - closing must not hide the run's outcome
                log.exception("closing a vehicle driver failed")

    def outcome(self) -> Outcome:
        """The run so far as an :class:`cpad.Outcome`: the standard fields, the order in which
        robots entered each region (``entries``), where each robot held and why (``held``),
        and every event (the arbiter's, contacts, arrivals) in time order."""
        stats = {r: c.stats for r, c in self.controllers.items()}
        contacts = list(self.world.contacts)
        events = [e.to_dict() for e in self.arbiter.events]
        for c in contacts:
            events.append({"t": round(c.t, 6), "robot": c.a, "kind": "contact",
                           "other": c.b, "contact": c.kind, "where": [round(v, 3) for v in c.point]})
        for r, st in stats.items():
            if st.arrival_time is not None:
                events.append({"t": round(st.arrival_time, 6), "robot": r, "kind": "arrive"})
        events.sort(key=lambda e: (e["t"], str(e["robot"]), e["kind"]))
        return Outcome(
            scenario=self.scn.name, seed=int(self.seed), sim_time=self.world.t,
            robots={r: RobotOutcome(st.arrival_time is not None, st.arrival_time,
                                    st.waiting_time, st.replans, st.checkpoints_held)
                    for r, st in stats.items()},
            collisions=len(contacts),
            collisions_by_kind={k: sum(1 for c in contacts if c.kind == k)
                                for k in ("robot-robot", "robot-obstacle", "robot-person")},
            deadlock=bool(self.deadlock),
            entries={str(k): v for k, v in sorted(self.monitor.entries.items())},
            held={r: [[round(t, 3), sec, why] for t, sec, why in st.held_at]
                  for r, st in stats.items()},
            region_violations=self.monitor.violations,
            problems=[p.to_dict() for p in self.coord.problems],
            events=events,
            parts={} if self.plan is None or self.plan.fleet is None
            else {"planning": self.plan.to_dict()})

    def result(self) -> dict:
        """``outcome().to_dict()`` (the JSON of ``cpad run --json``)."""
        return self.outcome().to_dict()


def run_scenario(scenario: Scenario | str | pathlib.Path, *, seed: int | None = None,
                 policy: str | None = None, record: str | pathlib.Path | None = None,
                 keep_frames: float | None = None, progress: Callable[[float, float], None] | None = None,
                 coordination: Coordination | None = None,
                 setup: Callable[[Run], None] | None = None,
                 motion_structure: bool | None = None,
                 observe: Callable[[Run], None] | None = None) -> RunOutcome:
    """Run ``scenario`` to completion, deadlock or its duration.

    ``record``: write an MCAP log there. ``keep_frames``: keep a snapshot every this many
    seconds (for pictures). ``progress(t, duration)`` is called about once a simulated second.
    ``setup(run)`` may add hooks before the first step. ``motion_structure`` switches the
    scenario's ``[motion_structure]`` loop on or off (None: as the file says). ``observe(run)``
    is called between steps, in the run's thread (a live view: it may pace the run to wall
    time and apply an operator's commands there).
    """
    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    run = Run(scn, seed=seed, policy=policy, coordination=coordination)
    if motion_structure if motion_structure is not None else scn.motion_structure.get("enabled"):
        from .watching import attach_motion_structure

        attach_motion_structure(run)
    if setup is not None:
        setup(run)
    rec = None
    if record is not None:
        from .recording import Recorder

        rec = Recorder(record, foxglove=True, scene_period=0.2)
        cd = run.coord.to_dict()
        cd["paths"] = {r: p.to_list() for r, p in run.coord.paths.items()}
        rec.write_coordination(cd)
    frames = []
    every = None if keep_frames is None else max(1, round(keep_frames / scn.dt))
    t0 = time.perf_counter()
    next_tick = 0.0
    try:
        while run.world.t < scn.duration and not run.done() and not run.deadlock:
            if run.realtime:  # a real or emulated vehicle in the loop: sim time is wall time
                lag = run.world.t - (time.perf_counter() - t0)
                if lag > 0:
                    time.sleep(lag)
            run.step()
            if rec is not None:
                rec.record(run.world)
            if every is not None and run.world.steps % every == 0:
                frames.append(run.world.snapshot())
            if progress is not None and run.world.t >= next_tick:
                progress(run.world.t, scn.duration)
                next_tick += 1.0
            if observe is not None:
                observe(run)
        wall = time.perf_counter() - t0
        outcome = run.outcome()
        if every is not None:
            frames.append(run.world.snapshot())
        if rec is not None:
            summary = outcome.to_dict()
            for e in summary.pop("events"):
                rec.write_event(e)
            rec.write_summary(summary)
    finally:
        run.close()
        if rec is not None:
            rec.close()
    return RunOutcome(outcome, run.coord, frames, run.world.static(), wall, run.plan)


def plan_picture(scn: Scenario, paths: dict | None = None):
    """The static world and a frame with every robot at the start of its path (``paths``,
    default :func:`plan_scenario`'s), without the physics engine (for ``cpad plan --png``)."""
    import shapely

    from .frames import Frame, RobotFrame, RobotInfo, WorldStatic

    polys = [tuple(map(tuple, o["polygon"])) for o in scn.obstacles]
    names = [o["name"] for o in scn.obstacles]
    for w in scn.walls:
        g = shapely.LineString([w["from"], w["to"]]).buffer(w["thickness"] / 2)
        polys.append(tuple(g.exterior.coords)[:-1])
        names.append(w["name"])
    robots, frames = {}, []
    given = paths or plan_scenario(scn).paths
    paths = {}
    for r in scn.robots:
        p = _as_path(given[r.id])
        robots[r.id] = RobotInfo(r.radius, r.kind)
        paths[f"{r.id}#1"] = tuple(map(tuple, p.to_list()))
        x, y = p.start
        frames.append(RobotFrame(r.id, float(x), float(y), float(p.heading_at(0.0)), 0.0, "idle",
                                 0.0, f"{r.id}#1", None))
    static = WorldStatic(scn.bounds, tuple(polys), robots, paths, tuple(names))
    return static, Frame(0.0, 0, tuple(frames))
