"""A lifelong scenario (``[dispatch]``) in the simulator: robots given a start only, tasks from
``[[tasks]]`` and a ``[dispatch.generator]``, run to the horizon.

The scenario's robots stand at their starts (each on a millimetre-long first path); a
:class:`cpad.dispatch.Dispatcher` on the scenario's known map plans each errand's leg from where
the robot stands and joins it to the running coordination (:meth:`cpad.runtime.Arbiter.join`)
from a hook of the runner's :class:`~sim2d.runner.Run`, which drives the arbiter and the
physics as for any scenario. The outcome gains a ``tasks`` part (:meth:`Dispatcher.summary`).

The running :class:`LifelongRun` is what an operator's window steers: :meth:`LifelongRun.submit_task`,
:meth:`LifelongRun.task_table`, :meth:`LifelongRun.pause_robot` / :meth:`LifelongRun.resume_robot`.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Mapping

import numpy as np

from cpad.errors import InputError

from .scenario import ScenarioError
from .scenario.model import Scenario

__all__ = ["LifelongRun", "run_lifelong", "make_dispatcher"]

_KEPT = ("join", "join_refused", "swap", "failed")
PLANNING_TRACKING = 0.1   # [m] kept from obstacles beyond radius and margin (as sim2d.maps)


def _fail(scn: Scenario, key: str, e: Exception) -> ScenarioError:
    return ScenarioError(f"{scn.path or '<scenario>'}: {key}: {e}")


def make_dispatcher(scn: Scenario, *, seed: int | None = None):
    """The scenario's dispatcher: its known map, robots at their starts, tasks submitted, the
    generator added; a bad task, charger or setting raises a ScenarioError naming the key."""
    from cpad.dispatch import Dispatcher, DispatchError, Energy, TaskStream
    from cpad.tasks import TaskError, load_tasks

    from .maps import KnownMap

    d = dict(scn.dispatch or {})
    seed = scn.seed if seed is None else seed
    xmin, ymin, xmax, ymax = scn.bounds
    res = d.get("resolution") or max(0.1, float(np.sqrt((xmax - xmin) * (ymax - ymin) / 250_000)))
    known = KnownMap(scn, resolution=res)
    energy = None
    try:
        if d.get("energy") is not None:
            energy = Energy(**d["energy"])
        disp = Dispatcher(
            {r.id: r.start for r in scn.robots}, map=known,
            radius=max(r.radius for r in scn.robots) + scn.margin + PLANNING_TRACKING,
            speed=min(r.speed for r in scn.robots), allocation=d.get("allocation", "regret"),
            queue_limit=d.get("queue_limit"), retry_every=d.get("retry_every", 1.0),
            max_join_wait=d.get("max_join_wait", 120.0),
            allocate_every=d.get("allocate_every", 1.0), margin=scn.margin,
            resolution=res, chargers=scn.chargers, energy=energy, seed=seed)
    except (DispatchError, InputError) as e:
        raise _fail(scn, "dispatch", e) from None
    try:
        tasks = load_tasks(scn.tasks, map=known)
    except TaskError as e:
        raise _fail(scn, "tasks", e) from None
    for task in tasks:
        try:
            disp.submit(task)
        except TaskError as e:
            raise _fail(scn, "tasks", e) from None
    g = d.get("generator")
    if g is not None:
        g = dict(g)
        try:
            disp.add_stream(TaskStream(
                rate=g.get("rate"), backlog=g.get("backlog"), points=g.get("points"),
                sampler=None if g.get("points") else disp.paths.sampler(
                    [r.start for r in scn.robots]),
                errands=g.get("errands", 2), service=tuple(g.get("service", (0.0, 0.0))),
                limit=g.get("limit", 100_000), seed=g.get("seed", seed)))
        except InputError as e:
            raise _fail(scn, "dispatch.generator", e) from None
        for i, p in enumerate(g.get("points") or ()):
            w = disp.paths.where(p)
            if w != "ok":
                raise _fail(scn, f"dispatch.generator.points[{i}]",
                            f"{list(p)} is " + ("off the map" if w == "off_map" else "blocked"))
    return disp


class LifelongRun:
    """A lifelong scenario being run: the runner's :class:`~sim2d.runner.Run` with the
    dispatcher in its hooks, random delays, and the lifelong deadlock rule (robots on legs,
    none progressing, none paused, for the scenario's ``deadlock_timeout``)."""

    def __init__(self, scn: Scenario, *, seed: int | None = None, policy: str | None = None):
        from cpad.dispatch import stand_paths
        from cpad.dispatch.hooks import certify_layout

        from .runner import Run, build_coordination

        if not scn.lifelong:
            raise ScenarioError(f"{scn.path or '<scenario>'}: not a lifelong scenario (no [dispatch])")
        self.scn = scn
        self.seed = scn.seed if seed is None else seed
        self.dispatcher = self.d = make_dispatcher(scn, seed=self.seed)
        coord = build_coordination(scn, paths=stand_paths(self.d), obstacles={})
        bad = [p for p in coord.problems if p.blocking]
        if bad:
            raise ScenarioError(f"{scn.path or '<scenario>'}: robots: {bad[0].message}")
        why = certify_layout(coord, self.d.map)
        if why:
            raise ScenarioError(f"{scn.path or '<scenario>'}: the starting layout: {why}")
        self.run = Run(scn, seed=self.seed, policy=policy, coordination=coord)
        if (policy or scn.policy) == "none":
            self.d.coordinate = False
        self.horizon = float(self.scn.dispatch.get("horizon", 600.0))
        self.pause_rate = float(self.scn.dispatch.get("pause_rate", 0.0))
        self.pause_duration = tuple(self.scn.dispatch.get("pause_duration", (1.0, 4.0)))
        self.rng = np.random.default_rng([self.seed, 25])
        self._pause_at = {r: self._next_pause(0.0) for r in self.d.agents}
        self._last_s = {r: 0.0 for r in self.d.agents}
        self._last_progress = 0.0
        self.deadlock = False
        self.kept: list = []
        self.run.hooks.append(self._hook)

    # -- the operator's handles ------------------------------------------------------------
    def submit_task(self, task: Mapping[str, Any]) -> str:
        """Submit a ``[[tasks]]``-shaped dict while the run goes on; returns its id. A bad one
        raises :class:`cpad.tasks.TaskError` naming the field (a refusal is recorded)."""
        from cpad.tasks import Task, TaskError

        if not isinstance(task, Mapping):
            raise TaskError(f"submit_task: a task is a table/dict, got {task!r}")
        task = dict(task)
        task.setdefault("release", self.t)
        return self.d.submit(Task.from_dict(task, map=self.d.map), self.t)

    def task_table(self) -> dict:
        """The queue, each robot's phase and task, and the counts."""
        return self.d.table()

    def pause_robot(self, robot: str, duration: float = math.inf) -> None:
        """Stop ``robot`` where it is (for ``duration`` [s], default until resumed)."""
        ctl = self.run.controllers.get(robot)
        if ctl is None:
            raise InputError(f"pause_robot: unknown robot {robot!r}")
        ctl.pause(self.t, min(duration, self.horizon + 1.0))

    def resume_robot(self, robot: str) -> None:
        """End a pause of ``robot`` now."""
        ctl = self.run.controllers.get(robot)
        if ctl is None:
            raise InputError(f"resume_robot: unknown robot {robot!r}")
        ctl.end_pause(self.t)

    @property
    def t(self) -> float:
        return self.run.world.t

    # -- the loop --------------------------------------------------------------------------
    def _next_pause(self, t: float) -> float:
        return t + float(self.rng.exponential(1.0 / self.pause_rate)) if self.pause_rate else math.inf

    def done(self) -> bool:
        return self.t >= self.horizon - 1e-9 or self.deadlock

    def step(self) -> None:
        t = self.t
        for r, ctl in self.run.controllers.items():
            if t >= self._pause_at[r]:
                ctl.pause(t, float(self.rng.uniform(*self.pause_duration)))
                self._pause_at[r] = self._next_pause(t)
        self.run.step()
        arb = self.run.arbiter
        if len(arb.events) > 20_000:   # a long run: keep what the outcome reports
            self.kept += [e for e in arb.events if e.kind in _KEPT]
            arb.events.clear()

    def _hook(self, run) -> None:
        t, d = run.world.t, self.d
        moved, free_working = {}, False
        held = run.arbiter.paused        # an operator's pauses (the live view's)
        for r, ctl in run.controllers.items():
            s = ctl.vehicle.status().progress or 0.0
            moved[r] = max(0.0, s - self._last_s[r])
            on_leg = d.agents[r].phase == "drive" and not ctl.paused(t) and r not in held
            if s > self._last_s[r] + 1e-3 and on_leg:
                self._last_progress = t
            self._last_s[r] = max(self._last_s[r], s)
            free_working = free_working or on_leg
        joined = d.tick(t, run.arbiter, self.scn.dt, moved)
        for r in joined:
            ctl = run.controllers[r]
            ctl.restart()
            self._last_s[r] = 0.0
            if ctl.paused(t):
                ctl.vehicle.emergency_stop()
        if not free_working or joined:   # a deadlock: robots on legs, not paused, stuck
            self._last_progress = t
        if t - self._last_progress > self.scn.deadlock_timeout:
            self.deadlock = True

    def outcome(self):
        """The run so far as a :class:`cpad.Outcome` with its ``tasks`` part."""
        out = self.run.outcome()
        held = {r: c.stats.waiting_time for r, c in self.run.controllers.items()}
        out.deadlock = self.deadlock
        out.events = sorted([e for e in out.events if e["kind"] in _KEPT + ("contact",)]
                            + [e.to_dict() for e in self.kept] + self.d.events,
                            key=lambda e: (e["t"], str(e.get("robot"))))
        out.entries = {}
        out.held = {}
        out.problems = []   # the last layout's are history (paths read from s = 0)
        out.parts["tasks"] = self.d.summary(min(self.t, self.horizon), held)
        return out


def run_lifelong(scn: Scenario, *, seed: int | None = None, policy: str | None = None,
                 keep_frames: float | None = None,
                 progress: Callable[[float, float], None] | None = None,
                 setup: Callable[[LifelongRun], None] | None = None,
                 observe: Callable[[LifelongRun], None] | None = None):
    """Run a lifelong scenario to its horizon (or a deadlock): a
    :class:`~sim2d.runner.RunOutcome` whose outcome has the ``tasks`` part. ``observe(lr)`` is
    called between steps (the live view, as :func:`sim2d.runner.run_scenario`'s)."""
    from .runner import RunOutcome

    lr = LifelongRun(scn, seed=seed, policy=policy)
    if setup is not None:
        setup(lr)
    frames = []
    world = lr.run.world
    every = None if keep_frames is None else max(1, round(keep_frames / scn.dt))
    t0 = time.perf_counter()
    next_tick = 0.0
    try:
        while not lr.done():
            lr.step()
            if every is not None and world.steps % every == 0:
                frames.append(world.snapshot())
            if progress is not None and world.t >= next_tick:
                progress(world.t, lr.horizon)
                next_tick += 1.0
            if observe is not None:
                observe(lr)
        outcome = lr.outcome()
        if every is not None:
            frames.append(world.snapshot())
    finally:
        lr.run.close()
    return RunOutcome(outcome, lr.run.coord, frames, world.static(), time.perf_counter() - t0, None)
