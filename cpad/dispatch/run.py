"""A lifelong run to a horizon: the dispatcher's legs executed by mission controllers over
kinematic vehicles under the arbiter, with seeded random cruise speeds and random pauses
(delays), checked for contacts and deadlocks at every step, as :class:`cpad.executor.Executor`
does for one batch of missions.

>>> from cpad.planning import FreeSpace
>>> from cpad.tasks import visit
>>> from cpad.dispatch import Dispatcher, LifelongExecutor
>>> d = Dispatcher({"a": (2, 2), "b": (2, 8)}, map=FreeSpace((0, 0, 20, 10)), radius=0.4)
>>> _ = d.submit(visit("t1", [(15, 8)], service=2.0)); _ = d.submit(visit("t2", [(15, 2)]))
>>> res = LifelongExecutor(d, seed=1).run(horizon=60.0)
>>> res.collisions, res.deadlock, res.tasks["finished"]
(0, False, 2)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..builder import build
from ..executor import Contact, RegionMonitor, contact_pairs
from ..kinematic import KinematicVehicle
from ..limits import MAX_SIM_STEPS, MIN_DT, check_count, check_range
from ..mission import MissionController
from ..outcome import Outcome, RobotOutcome
from ..runtime import Arbiter
from .dispatcher import Dispatcher, DispatchError
from .hooks import certify_layout

__all__ = ["LifelongExecutor", "LifelongResult", "stand_paths"]

_KEPT = ("join", "join_refused", "swap", "failed")
_STAND = 1e-3   # [m] a robot's first path: this short, ending where it stands


def stand_paths(dispatcher: Dispatcher) -> dict:
    """Each robot's first path: a millimetre ending where it stands (it is parked there)."""
    return {a.id: [(a.home[0] - _STAND, a.home[1]), a.home] for a in dispatcher.agents.values()}


@dataclass
class LifelongResult:
    """What :meth:`LifelongExecutor.run` measured: the checks (contacts, region violations,
    deadlock), the ``tasks`` summary (:meth:`Dispatcher.summary`), planning CPU and events."""

    horizon: float
    sim_time: float
    contacts: list[Contact]
    region_violations: int
    deadlock: bool
    tasks: dict
    waiting: dict
    legs: dict
    plan_cpu: list = field(default_factory=list)   # ([s] CPU, joins) of each step that joined
    events: list = field(default_factory=list)
    seed: int = 0
    min_clearance: float = math.inf
    violation_log: list = field(default_factory=list)   # (t, region, a, b)

    @property
    def collisions(self) -> int:
        return len(self.contacts)

    def outcome(self, scenario: str = "lifelong") -> Outcome:
        """This run as a :class:`cpad.Outcome` with a ``tasks`` part. A lifelong mission has
        no final goal: a robot counts as arrived when it did not run out of energy."""
        stranded = {s["robot"] for s in self.tasks.get("energy", {}).get("stranded", ())}
        return Outcome(
            scenario=scenario, seed=self.seed, sim_time=self.sim_time,
            robots={r: RobotOutcome(r not in stranded, None, self.waiting[r], self.legs[r], 0)
                    for r in self.waiting},
            collisions=self.collisions,
            collisions_by_kind={"robot-robot": self.collisions, "robot-obstacle": 0,
                                "robot-person": 0},
            deadlock=self.deadlock, region_violations=self.region_violations,
            events=self.events, parts={"tasks": self.tasks})


class LifelongExecutor:
    """Run a :class:`Dispatcher`'s fleet to a horizon.

    Parameters
    ----------
    dispatcher : the tasks and the map (robots stand at its starts)
    dt : [s] time step
    seed : seeds cruise speeds and pauses
    speed_range : cruise speed as a fraction of the nominal one, drawn per robot
    pause_rate : [1/s] random pauses (delays) per robot; ``pause_duration`` (lo, hi) [s]
    deadlock_timeout : [s] robots on legs, not paused, none of them progressing this long (a
        step aside is no progress: parked robots shuffling between refuges would hide a
        standstill of the robots on their errands)
    policy : ``"cpad"``, or ``"none"`` (open loop: the dispatcher must not coordinate)
    follow : same-direction regions shared behind the robot inside (:func:`cpad.build`)
    grant_horizon : [s] the arbiter's (a robot is granted this far ahead of a hold point)
    """

    def __init__(self, dispatcher: Dispatcher, *, dt: float = 0.1, seed: int = 0,
                 speed_range: tuple[float, float] = (1.0, 1.0), pause_rate: float = 0.0,
                 pause_duration: tuple[float, float] = (1.0, 4.0), deadlock_timeout: float = 60.0,
                 accel: float = 1.0, decel: float = 2.0, stopping_distance: float = 0.5,
                 margin: float | None = None, policy: str = "cpad", check_regions: bool = True,
                 follow: bool = False, grant_horizon: float = 1.0):
        check_range(dt, "dt", MIN_DT)
        check_range(pause_rate, "pause_rate", 0.0, 10.0)
        lo, hi = (check_range(v, "speed_range", 0.0, lo_open=True) for v in speed_range)
        plo, phi = (check_range(v, "pause_duration", 0.0) for v in pause_duration)
        if lo > hi or plo > phi:
            raise DispatchError("speed_range / pause_duration: low above high")
        check_range(deadlock_timeout, "deadlock_timeout", 0.0, lo_open=True)
        self.d = dispatcher
        self.dt, self.seed = dt, seed
        self.rng = np.random.default_rng(seed)
        self.pause_rate, self.pause_duration = pause_rate, (plo, phi)
        self.deadlock_timeout = deadlock_timeout
        self.check_regions = check_regions
        robots = list(dispatcher.agents)
        self.robots = robots
        margin = dispatcher.paths.margin if margin is None else margin
        coord = build(stand_paths(dispatcher), dispatcher.radius, margin=margin,
                      stopping_distance=stopping_distance, speeds=dispatcher.speed, follow=follow)
        bad = [p for p in coord.problems if p.blocking]
        if bad:
            raise DispatchError(f"robots start too close together: {bad[0].message}")
        why = certify_layout(coord, dispatcher.map) if dispatcher.certify else None
        if why:
            raise DispatchError(f"the starting layout is not certified: {why}")
        self.coord = coord
        self.arbiter = Arbiter(coord, policy=policy, grant_horizon=grant_horizon)
        self.vehicles, self.controllers, self.cruise = {}, {}, {}
        for r in robots:
            v = dispatcher.speed * float(self.rng.uniform(lo, hi))
            veh = KinematicVehicle(coord.paths[r], max_speed=max(dispatcher.speed, v),
                                   max_accel=accel, max_decel=decel, name=str(r))
            veh.set_speed(v)
            self.vehicles[r], self.cruise[r] = veh, v
            self.controllers[r] = MissionController(r, veh, self.arbiter, speed=v)
        self._radius = np.full(len(robots), dispatcher.radius)

    def _next_pause(self, t: float) -> float:
        return t + float(self.rng.exponential(1.0 / self.pause_rate)) if self.pause_rate else math.inf

    def run(self, horizon: float) -> LifelongResult:
        horizon = check_range(horizon, "horizon", 0.0, lo_open=True)
        check_count(int(horizon / self.dt), MAX_SIM_STEPS,
                    f"steps of horizon={horizon:g} s at dt={self.dt:g} s")
        d, arb, dt = self.d, self.arbiter, self.dt
        ctl, veh = self.controllers, self.vehicles
        pause_at = {r: self._next_pause(0.0) for r in self.robots}
        contacts: list[Contact] = []
        touching: set = set()
        monitor = RegionMonitor(self.coord)
        last_s = {r: 0.0 for r in self.robots}
        last_progress, min_clear, deadlock = 0.0, math.inf, False
        plan_cpu: list[float] = []
        kept: list = []
        for r in self.robots:
            ctl[r].start()
        t = 0.0
        while t <= horizon + 1e-9:
            for r in self.robots:
                if t >= pause_at[r]:
                    ctl[r].pause(t, float(self.rng.uniform(*self.pause_duration)))
                    pause_at[r] = self._next_pause(t)
                ctl[r].report(t)
            decisions = arb.update(t)
            moved = {}
            for r in self.robots:
                s = veh[r].progress
                moved[r] = max(0.0, s - last_s[r])
            c0 = time.process_time()
            joined = set(d.tick(t, arb, dt, moved))
            if joined:
                plan_cpu.append((time.process_time() - c0, len(joined)))
            for r in self.robots:
                if r in joined:
                    ctl[r].restart()
                    last_s[r] = 0.0
                    if ctl[r].paused(t):
                        veh[r].emergency_stop()   # a pause outlasts the new leg's start
                else:
                    ctl[r].apply(t, decisions[r])
            pos = np.array([veh[r].pose().as_array() for r in self.robots])
            pairs, g = contact_pairs(pos, self._radius)
            min_clear = min(min_clear, g)
            for a, b in pairs - touching:
                contacts.append(Contact(t, self.robots[a], self.robots[b],
                                        float(np.hypot(*(pos[a] - pos[b])))))
            touching = pairs
            if self.check_regions:
                monitor.observe(t, arb)
            if len(arb.events) > 20_000:   # a long run: keep what the outcome reports
                kept += [e for e in arb.events if e.kind in _KEPT]
                arb.events.clear()
            # a deadlock: robots on legs, none of them paused, none progressing (a step aside
            # to a refuge is not a leg of its own: what parked robots do is not progress)
            free_working = False
            for r in self.robots:
                s = veh[r].progress
                ag = d.agents[r]
                on_leg = ag.phase == "drive" and not ag.aside and not ctl[r].paused(t)
                if s > last_s[r] + 1e-6 and on_leg:
                    last_progress = t
                if r not in joined:
                    last_s[r] = max(last_s[r], s)
                free_working = free_working or on_leg
            if not free_working:
                last_progress = t
            if t - last_progress > self.deadlock_timeout:
                deadlock = True
                break
            for r in self.robots:
                veh[r].step(dt)
            t = round(t + dt, 9)
        held = {r: round(ctl[r].stats.waiting_time, 3) for r in self.robots}
        events = sorted((e.to_dict() for e in kept + [e for e in arb.events if e.kind in _KEPT]),
                        key=lambda e: e["t"])
        events = sorted(events + d.events, key=lambda e: (e["t"], str(e.get("robot"))))
        return LifelongResult(
            horizon=horizon, sim_time=min(t, horizon), contacts=contacts,
            region_violations=monitor.violations, deadlock=deadlock,
            tasks=d.summary(min(t, horizon), held), waiting=held,
            legs={r: d.agents[r].legs for r in self.robots}, plan_cpu=plan_cpu,
            events=events, seed=self.seed, min_clearance=min_clear,
            violation_log=list(monitor.violation_log))
