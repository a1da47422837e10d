"""A deterministic, seeded executor: many mission controllers over kinematic vehicles, with
random cruise speeds, random pauses and random start delays, checked for safety at every step.

Time advances in fixed steps ``dt``; events (start delays ending, pauses, failures) are
scheduled on that clock. Everything random comes from ``seed``.

>>> import cpad
>>> from cpad.executor import Executor
>>> c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]}, 0.5)
>>> res = Executor(c, seed=1).run()
>>> res.all_arrived, res.collisions, res.region_violations
(True, 0, 0)
>>> res.outcome("demo").ok     # the one outcome type (cpad.Outcome), as ``cpad run --json``
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from .builder import Coordination
from .kinematic import KinematicVehicle
from .mission import MissionController
from .outcome import Outcome, RobotOutcome
from .errors import InputError
from .limits import MAX_SIM_STEPS, MIN_DT, check_count, check_range
from .runtime import Arbiter, Policy
from .types import RobotId

__all__ = ["Executor", "RunResult", "Contact", "RegionMonitor", "contact_pairs"]


class RegionMonitor:
    """Watches who is inside each region: entry order, occupancy intervals and violations
    (two robots inside one region outside a convoy)."""

    def __init__(self, coord: Coordination):
        self.coord = coord
        self.entries: dict[int, list] = {}
        self.occupancy: dict[int, list] = {}
        self.violation_log: list[tuple] = []
        self._inside: set = set()      # (region, robot) pairs inside at the last look
        self._tables = None
        self._regions_key = None

    @property
    def violations(self) -> int:
        return len(self.violation_log)

    def _index(self, arb):
        # per robot: arrays of the (lo, hi) intervals of its robot-robot regions, and their ids
        regions = arb.regions
        key = id(regions), len(regions)
        if self._regions_key != key:
            rows: dict = {}
            for reg in regions.values():
                if reg.obstacle:
                    continue
                for who, iv in ((reg.a, reg.on_a), (reg.b, reg.on_b)):
                    rows.setdefault(who, []).append((iv.lo, iv.hi, reg.id))
            self._tables = {who: (np.array([r[0] for r in v]) + 1e-9, np.array([r[1] for r in v]) - 1e-9,
                                  np.array([r[2] for r in v]))
                            for who, v in rows.items()}
            self._regions_key = key
        return self._tables

    def observe(self, t: float, arb) -> None:
        """Look at the robots' progress now. ``arb`` is an :class:`~cpad.runtime.Arbiter` or
        anything with its ``regions`` (by id) and ``progress(robot)``."""
        now = set()
        for who, (lo, hi, ids) in self._index(arb).items():
            s = arb.progress(who)
            hit = ids[(lo < s) & (s < hi)]
            now.update((int(rid), who) for rid in hit)
        if now == self._inside:
            return
        for rid, w in sorted(now - self._inside, key=str):
            self.entries.setdefault(rid, []).append(w)
            self.occupancy.setdefault(rid, []).append([w, t, None])
        for rid, w in self._inside - now:
            for row in reversed(self.occupancy.get(rid, ())):
                if row[0] == w and row[2] is None:
                    row[2] = t
                    break
        per_region: dict = {}
        for rid, w in now:
            per_region.setdefault(rid, []).append(w)
        for rid in {r for r, _ in now - self._inside}:
            ws = per_region[rid]
            if len(ws) == 2:
                reg = arb.regions[rid]
                if not self.coord.may_share(rid):   # a convoy or following may share it
                    self.violation_log.append((t, rid, reg.a, reg.b))
        self._inside = now


@dataclass(frozen=True, slots=True)
class Contact:
    t: float
    a: RobotId
    b: RobotId
    distance: float  # [m] between centres, below r_a + r_b


@dataclass
class RunResult:
    """What :meth:`Executor.run` measured, per robot and for the checks (contacts, clearance,
    region occupancy); :meth:`outcome` is the same run as the one outcome type."""

    sim_time: float
    arrived: dict[RobotId, bool]
    arrival_time: dict[RobotId, float | None]
    waiting_time: dict[RobotId, float]
    checkpoints_held: dict[RobotId, int]
    replans: dict[RobotId, int]
    contacts: list[Contact]
    region_violations: int
    violation_log: list[tuple]
    deadlock: bool
    events: list[dict]
    min_clearance: float  # [m] smallest (distance - r_a - r_b) seen; negative means contact
    entries: dict[int, list[RobotId]] = field(default_factory=dict)  # region -> order entered
    occupancy: dict[int, list[list]] = field(default_factory=dict)  # region -> [robot, t_in, t_out]
    seed: int = 0
    held: dict[RobotId, list] = field(default_factory=dict)  # robot -> [[t, section, why], ...]
    problems: list[dict] = field(default_factory=list)       # the coordination's, as dicts

    def outcome(self, scenario: str = "executor", *, parts: Mapping | None = None) -> Outcome:
        """This run as a :class:`cpad.Outcome` (``to_dict()`` has the keys of ``cpad run
        --json``): contacts are robot-robot collisions, and events gain a ``contact`` and an
        ``arrive`` event each, as the simulator's. ``parts`` are what a runner adds (a fleet:
        ``{"fleet": ...}``); the extra fields (``min_clearance``, ``occupancy``, ...) stay here."""
        events = [dict(e) for e in self.events]
        for c in self.contacts:
            events.append({"t": round(c.t, 6), "robot": c.a, "kind": "contact", "other": c.b,
                           "contact": "robot-robot", "distance": round(c.distance, 3)})
        for r, t in self.arrival_time.items():
            if t is not None:
                events.append({"t": round(t, 6), "robot": r, "kind": "arrive"})
        events.sort(key=lambda e: (e["t"], str(e["robot"]), e["kind"]))
        return Outcome(
            scenario=scenario, seed=int(self.seed), sim_time=self.sim_time,
            robots={r: RobotOutcome(self.arrived[r], self.arrival_time[r], self.waiting_time[r],
                                    self.replans[r], self.checkpoints_held[r])
                    for r in self.arrived},
            collisions=self.collisions,  # no obstacles or people here: robot-robot only
            collisions_by_kind={"robot-robot": self.collisions, "robot-obstacle": 0,
                                "robot-person": 0},
            deadlock=self.deadlock,
            entries={str(k): list(v) for k, v in sorted(self.entries.items())},
            held={r: [list(h) for h in v] for r, v in self.held.items()},
            region_violations=self.region_violations, problems=list(self.problems),
            events=events, parts=dict(parts or {}))

    @property
    def all_arrived(self) -> bool:
        return all(self.arrived.values())

    @property
    def collisions(self) -> int:
        return len(self.contacts)

    @property
    def makespan(self) -> float | None:
        ts = [t for t in self.arrival_time.values() if t is not None]
        return max(ts) if ts and self.all_arrived else None

    @property
    def total_waiting(self) -> float:
        return float(sum(self.waiting_time.values()))


class Executor:
    """Run a coordination to completion.

    Parameters
    ----------
    coord : the coordination to execute (paths, footprints, sections)
    policy : "cpad", or the baselines "fixed" / "none"
    dt : [s] time step
    seed : seeds cruise speeds, pauses and start delays
    speed_range : cruise speed of each robot as a fraction of its nominal speed, drawn uniformly
    start_delay : [s] maximum random start delay (or a mapping robot -> delay)
    pause_rate : [1/s] rate of random pauses per robot; ``pause_duration`` (lo, hi) [s]
    fail : mapping robot -> time at which it stops dead and stops reporting
    deadlock_timeout : [s] no robot progressing (and none delayed or paused) for this long
    accel, decel : [m/s^2] vehicle limits
    """

    def __init__(self, coord: Coordination, *, policy: Policy | str = "cpad", dt: float = 0.1,
                 seed: int = 0, speed_range: tuple[float, float] = (1.0, 1.0),
                 start_delay: float | Mapping[RobotId, float] = 0.0, pause_rate: float = 0.0,
                 pause_duration: tuple[float, float] = (1.0, 5.0),
                 fail: Mapping[RobotId, float] | None = None, deadlock_timeout: float = 30.0,
                 accel: float = 1.0, decel: float = 2.0, report_timeout: float | None = None,
                 check_regions: bool = True):
        _check_options(coord, dt=dt, seed=seed, speed_range=speed_range, start_delay=start_delay,
                       pause_rate=pause_rate, pause_duration=pause_duration, fail=fail,
                       deadlock_timeout=deadlock_timeout, accel=accel, decel=decel,
                       report_timeout=report_timeout)
        self.coord = coord
        self.dt = dt
        self.rng = np.random.default_rng(seed)
        self.seed = seed
        self.deadlock_timeout = deadlock_timeout
        self.check_regions = check_regions
        robots = list(coord.paths)
        self.robots = robots
        timeout = report_timeout if report_timeout is not None else (
            5 * dt if fail else math.inf)
        self.arbiter = Arbiter(coord, policy=policy, report_timeout=timeout)
        lo, hi = speed_range
        self.vehicles: dict[RobotId, KinematicVehicle] = {}
        self.controllers: dict[RobotId, MissionController] = {}
        self.cruise: dict[RobotId, float] = {}
        for r in robots:
            v = coord.speeds[r] * float(self.rng.uniform(lo, hi))
            self.cruise[r] = v
            veh = KinematicVehicle(coord.paths[r], max_speed=max(coord.speeds[r], v),
                                   max_accel=accel, max_decel=decel, name=str(r))
            veh.set_speed(v)
            self.vehicles[r] = veh
            self.controllers[r] = MissionController(r, veh, self.arbiter, speed=v)
        if isinstance(start_delay, Mapping):
            self.delay = {r: float(start_delay.get(r, 0.0)) for r in robots}
        else:
            self.delay = {r: float(self.rng.uniform(0, start_delay)) if start_delay else 0.0
                          for r in robots}
        self.pauses: dict[RobotId, list[tuple[float, float]]] = {}
        for r in robots:
            ps, t = [], 0.0
            if pause_rate > 0:
                while True:
                    t += float(self.rng.exponential(1.0 / pause_rate))
                    if t > 10 * (coord.paths[r].length / self.cruise[r] + self.delay[r]) + 60:
                        break
                    ps.append((t, float(self.rng.uniform(*pause_duration))))
            self.pauses[r] = ps
        self.fail = dict(fail or {})
        self._radius = np.array([coord.footprints[r].radius for r in robots])

    def bound(self) -> float:
        """A time by which every robot must have arrived: robots one after another, each at its
        cruise speed with its pauses and acceleration, after the longest start delay."""
        total = 0.0
        for r in self.robots:
            v = self.cruise[r]
            total += self.coord.paths[r].length / v + 2 * v + sum(d for _, d in self.pauses[r])
            total += 2.0 * len(self.coord.sections_of(r))
        return max(self.delay.values(), default=0.0) + total + 10.0

    def run(self, t_max: float | None = None) -> RunResult:
        t_max = self.bound() * 1.5 if t_max is None else check_range(t_max, "t_max", 0.0)
        check_count(int(t_max / self.dt), MAX_SIM_STEPS, f"steps of t_max={t_max:g} s at dt={self.dt:g} s")
        arb, dt = self.arbiter, self.dt
        started: set = set()
        failed: set = set()
        contacts: list[Contact] = []
        touching: set = set()
        monitor = RegionMonitor(self.coord)
        pause_idx = {r: 0 for r in self.robots}
        last_progress_t = 0.0
        last_s = {r: 0.0 for r in self.robots}
        min_clear = math.inf
        deadlock = False
        t = 0.0
        n = len(self.robots)
        while t <= t_max:
            busy = False
            reports = []
            for r in self.robots:
                ctl = self.controllers[r]
                if r in failed:
                    continue
                if r in self.fail and t >= self.fail[r]:
                    failed.add(r)
                    self.vehicles[r].stop_dead()  # no braking: it stops where it is
                    continue
                if r not in started:
                    if t + 1e-9 >= self.delay[r]:
                        ctl.start()
                        started.add(r)
                    else:
                        busy = True
                        reports.append(None)
                ps = self.pauses[r]
                while pause_idx[r] < len(ps) and ps[pause_idx[r]][0] <= t:
                    ctl.pause(t, ps[pause_idx[r]][1])
                    pause_idx[r] += 1
                if ctl.paused(t):
                    busy = True
                ctl.report(t)
            decisions = arb.update(t)
            for r in self.robots:
                if r in started and r not in failed:
                    self.controllers[r].apply(t, decisions[r])
            # safety: geometry and region occupancy
            pos = np.array([self.vehicles[r].pose().as_array() for r in self.robots])
            if n > 1:
                pairs, g = contact_pairs(pos, self._radius)
                min_clear = min(min_clear, g)
                for p in pairs - touching:
                    a, b = p
                    contacts.append(Contact(t, self.robots[a], self.robots[b],
                                            float(np.hypot(*(pos[a] - pos[b])))))
                touching = pairs
            if self.check_regions:
                monitor.observe(t, arb)
            # termination and deadlock
            done = all(self.vehicles[r].status().state.value == "arrived" or r in failed
                       for r in self.robots)
            if done:
                break
            for r in self.robots:
                s = self.vehicles[r].progress
                if s > last_s[r] + 1e-6:
                    last_progress_t = t
                    last_s[r] = s
            if busy:
                last_progress_t = t
            if t - last_progress_t > self.deadlock_timeout:
                deadlock = True
                break
            for r in self.robots:
                if r in started and r not in failed:
                    self.vehicles[r].step(dt)
            t = round(t + dt, 9)
        arrived = {r: self.vehicles[r].status().state.value == "arrived" for r in self.robots}
        stats = {r: self.controllers[r].stats for r in self.robots}
        return RunResult(
            sim_time=t,
            arrived=arrived,
            arrival_time={r: stats[r].arrival_time for r in self.robots},
            waiting_time={r: round(stats[r].waiting_time, 6) for r in self.robots},
            checkpoints_held={r: stats[r].checkpoints_held for r in self.robots},
            replans={r: stats[r].replans for r in self.robots},
            contacts=contacts,
            region_violations=monitor.violations,
            violation_log=monitor.violation_log,
            deadlock=deadlock,
            events=[e.to_dict() for e in arb.events],
            min_clearance=min_clear,
            entries=monitor.entries,
            occupancy=monitor.occupancy,
            seed=self.seed,
            held={r: [[round(t, 3), sec, why] for t, sec, why in stats[r].held_at]
                  for r in self.robots},
            problems=[p.to_dict() for p in self.coord.problems],
        )


def contact_pairs(pos: np.ndarray, radius: np.ndarray) -> tuple[set, float]:
    """Index pairs ``(a, b)``, a < b, of discs at ``pos`` (N, 2) with ``radius`` (N,) that
    overlap now, and the smallest gap between any two seen (inf when none is near)."""
    n = len(pos)
    if n < 2:
        return set(), math.inf
    if n <= 64:
        d = np.hypot(pos[:, None, 0] - pos[None, :, 0], pos[:, None, 1] - pos[None, :, 1])
        gap = d - radius[:, None] - radius[None, :]
        iu = np.triu_indices(n, 1)
        g = gap[iu]
        close = np.flatnonzero(g < -1e-9)
        return {(int(iu[0][k]), int(iu[1][k])) for k in close}, float(g.min())
    from scipy.spatial import cKDTree

    cand = cKDTree(pos).query_pairs(2 * float(radius.max()), output_type="ndarray")
    if not len(cand):
        return set(), math.inf
    dd = np.hypot(*(pos[cand[:, 0]] - pos[cand[:, 1]]).T)
    gg = dd - radius[cand[:, 0]] - radius[cand[:, 1]]
    return {(int(a), int(b)) for (a, b), x in zip(cand, gg) if x < -1e-9}, float(gg.min())


def _check_options(coord: Coordination, *, dt, seed, speed_range, start_delay, pause_rate,
                   pause_duration, fail, deadlock_timeout, accel, decel, report_timeout) -> None:
    """The executor's options within cpad.limits, or an InputError naming the option."""
    check_range(dt, "dt", MIN_DT)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed: must be a non-negative integer (got {seed!r})")
    lo, hi = (check_range(v, "speed_range", 0.0, lo_open=True) for v in speed_range)
    if lo > hi:
        raise InputError(f"speed_range: low above high (got {tuple(speed_range)!r})")
    delays = start_delay.values() if isinstance(start_delay, Mapping) else [start_delay]
    for d in delays:
        check_range(d, "start_delay", 0.0, MAX_SIM_STEPS * dt)   # no longer than a run may be
    if isinstance(start_delay, Mapping) and set(start_delay) - set(coord.paths):
        raise InputError(f"start_delay: unknown robots {sorted(map(str, set(start_delay) - set(coord.paths)))}")
    check_range(pause_rate, "pause_rate", 0.0, 10.0)
    plo, phi = (check_range(v, "pause_duration", 0.0) for v in pause_duration)
    if plo > phi:
        raise InputError(f"pause_duration: low above high (got {tuple(pause_duration)!r})")
    for r, t in (fail or {}).items():
        if r not in coord.paths:
            raise InputError(f"fail: unknown robot {r!r}")
        check_range(t, f"fail[{r!r}]", 0.0)
    check_range(deadlock_timeout, "deadlock_timeout", 0.0, lo_open=True)
    check_range(accel, "accel", 0.0, lo_open=True)
    check_range(decel, "decel", 0.0, lo_open=True)
    if report_timeout is not None:
        check_range(report_timeout, "report_timeout", 0.0, lo_open=True)
