"""The dispatcher, beside the arbiter: tasks arrive over time, wait in a bounded queue, are
allocated to robots that are free (through :func:`cpad.tasks.allocate`), and each errand's leg
is planned on the map from where the robot stands and joins the running coordination
(:meth:`cpad.runtime.Arbiter.join`) while the others keep moving.

A robot is, at any time, ``idle`` (parked, no task), ``join`` (parked, its next leg waiting to
join), ``drive`` (on a leg) or ``serve`` (parked at an errand for its service time). Parked
robots are obstacles: legs are planned around them, and the arbiter refuses a join that would
wait on one. A join refused for now is asked again every ``retry_every`` seconds; one that
cannot join within ``max_join_wait`` seconds, and a task whose errand no robot can reach, are
refused with the reason recorded (never dropped silently, never waited on for ever).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from ..errors import InputError
from ..limits import check_range
from ..types import RobotId
from .energy import Energy
from .hooks import allocate_tasks, certify_layout
from .paths import MapPaths
from .stream import TaskStream

__all__ = ["Dispatcher", "TaskRecord", "DispatchError"]

ALLOCATION_METHODS = ("regret", "hungarian", "greedy", "milp")


class DispatchError(InputError):
    """A dispatcher setting or a task it cannot take: the message names the field and value."""


@dataclass
class TaskRecord:
    """One task's life [s]: released, assigned to ``robot``, started (its first leg joined or
    its first errand begun), finished (the last errand's service done); ``waiting``: time its
    robot stood held by the coordination or waiting to join; ``service``: time at its errands;
    ``refused``: why it was not (or not wholly) done."""

    id: str
    kind: str
    release: float
    errands: int
    assigned: float | None = None
    robot: RobotId | None = None
    start: float | None = None
    finish: float | None = None
    waiting: float = 0.0
    service: float = 0.0
    errands_done: int = 0
    refused: str | None = None

    def to_dict(self) -> dict[str, Any]:
        r = lambda v: None if v is None else round(float(v), 3)
        return {"id": self.id, "kind": self.kind, "robot": self.robot, "release": r(self.release),
                "assignment": r(self.assigned), "start": r(self.start), "finish": r(self.finish),
                "waiting": r(self.waiting), "service": r(self.service), "errands": self.errands,
                "errands_done": self.errands_done, "refused": self.refused}


@dataclass
class _Agent:
    id: RobotId
    home: tuple[float, float]
    position: tuple[float, float]
    radius: float
    task: Any = None
    errand: int = 0
    phase: str = "idle"
    until: float = 0.0
    next_try: float = 0.0
    join_since: float | None = None
    why: str = ""
    charging: bool = False
    legs: int = 0
    errands: int = 0
    distance: float = 0.0
    extra: list = field(default_factory=list)   # errands before the task's (a charge, aside)
    aside: bool = False                          # extra[0] is a step aside
    tries: int = 0                               # the same refusal in a row
    leg_key: Any = None                          # what the cached leg was planned for
    leg: Any = None


class Dispatcher:
    """Tasks to a running fleet (see the module).

    Parameters
    ----------
    starts : robot -> where it stands at the start [m]
    map : the planning map (anything with ``is_free``: :class:`cpad.planning.CellMap`,
        :class:`cpad.planning.FreeSpace`, an occupancy grid)
    radius, speed : the robots' footprint radius [m] and nominal speed [m/s]
    allocation : ``"regret"``, ``"hungarian"``, ``"greedy"`` or ``"milp"``
    queue_limit : released tasks waiting for a robot beyond this are refused (default 4 per robot)
    retry_every, max_join_wait : [s] see the module
    yield_after : [s] a leg blocked this long by robots waiting to join (or idle) has them step
        aside to a refuge off its way
    allocate_every : [s] at most one allocation this often
    coordinate : join through the arbiter's checks (False: swap paths unchecked, the open-loop
        baseline)
    chargers, energy : charging places [m] and an :class:`Energy` model (both or neither)
    """

    def __init__(self, starts: Mapping[RobotId, Sequence[float]], *, map: Any,
                 radius: float = 0.5, speed: float = 1.0, allocation: str = "regret",
                 queue_limit: int | None = None, retry_every: float = 1.0,
                 max_join_wait: float = 120.0, allocate_every: float = 1.0,
                 yield_after: float = 3.0,
                 coordinate: bool = True, certify: bool = True, margin: float = 0.2,
                 resolution: float | None = None, chargers: Iterable[Sequence[float]] = (),
                 energy: Energy | None = None, seed: int = 0):
        if not isinstance(starts, Mapping) or not starts:
            raise DispatchError("dispatch: needs robots (a mapping robot -> start point)")
        if allocation not in ALLOCATION_METHODS:
            raise DispatchError(f"dispatch.allocation: one of {', '.join(ALLOCATION_METHODS)}, "
                                f"got {allocation!r}")
        self.radius = check_range(radius, "dispatch: radius", 0.0, lo_open=True)
        self.speed = check_range(speed, "dispatch: speed", 0.0, lo_open=True)
        for name, v in (("retry_every", retry_every), ("max_join_wait", max_join_wait),
                        ("allocate_every", allocate_every)):
            check_range(v, f"dispatch.{name}", 0.0, lo_open=True)
        self.queue_limit = int(queue_limit if queue_limit is not None else max(16, 4 * len(starts)))
        if self.queue_limit < 1:
            raise DispatchError(f"dispatch.queue_limit: at least 1, got {queue_limit!r}")
        self.map = map
        self.paths = MapPaths(map, radius, resolution=resolution, margin=margin)
        self.allocation, self.seed = allocation, int(seed)
        self.retry_every, self.max_join_wait = float(retry_every), float(max_join_wait)
        self.allocate_every = float(allocate_every)
        self.yield_after = check_range(yield_after, "dispatch.yield_after", 0.0)
        self.coordinate, self.certify = bool(coordinate), bool(certify)
        self.agents: dict[RobotId, _Agent] = {}
        for r, p in starts.items():
            p = (float(p[0]), float(p[1]))
            w = self.paths.where(p)
            if w != "ok":
                raise DispatchError(f"robots[{r!r}].start {list(p)}: "
                                    + ("off the map" if w == "off_map" else "not free on the map"))
            self.agents[r] = _Agent(r, p, p, self.radius)
        self.chargers = [(float(c[0]), float(c[1])) for c in chargers]
        self.energy = energy
        if self.energy is not None:
            self.energy.setup(self, self.chargers)
        self.records: dict[str, TaskRecord] = {}
        self.queue: dict[str, Any] = {}            # released, not yet assigned (in release order)
        self.future: list = []                     # given with a later release, by release
        self.streams: list[TaskStream] = []
        self.t = 0.0
        self._alloc_due = 0.0
        self._dirty = True
        self.events: list[dict] = []
        self._static: dict = {}
        self.phase_time: dict[str, float] = {}     # [s] robot-seconds in each phase
        self._arbiter: Any = None

    # -- tasks in --------------------------------------------------------------------------
    def submit(self, task: Any, t: float | None = None) -> str:
        """Take a task (a :class:`cpad.tasks.Task` or its ``[[tasks]]`` dict): checked on the
        map (an errand off the map or not free raises :class:`~cpad.tasks.TaskError` naming the
        task and errand); released at its ``release`` or now, whichever is later. Returns its
        id; a task no robot can reach, or one beyond the queue's bound, is recorded refused."""
        from ..tasks import Task, TaskError

        if isinstance(task, Mapping):
            task = Task.from_dict(task)
        if not isinstance(task, Task):
            raise TaskError(f"submit: expected a Task or a [[tasks]] mapping, got {task!r}")
        if task.id in self.records:
            raise TaskError(f"task {task.id!r}: id already used")
        for i, e in enumerate(task.errands):
            w = self.paths.where(e.point)
            if w != "ok":
                raise TaskError(f"task {task.id!r}: errands[{i}] {list(e.point)} is "
                                + ("off the map" if w == "off_map" else
                                   "blocked (not free for a robot's footprint)"))
        rec = self.records[task.id] = TaskRecord(task.id, task.kind, task.release, len(task.errands))
        now = self.t if t is None else t
        if not any(self.paths.reachable(a.home, task.errands[0].point) for a in self.agents.values()):
            self._refuse(rec, "unreachable: no robot's free space reaches its first errand", now)
            return task.id
        for i in range(1, len(task.errands)):
            if not self.paths.reachable(task.errands[i - 1].point, task.errands[i].point):
                self._refuse(rec, f"unreachable: errands[{i}] from errands[{i - 1}]", now)
                return task.id
        if task.release > now + 1e-9:
            self.future.append(task)
            self.future.sort(key=lambda k: (k.release, k.id))
        else:
            self._release(task, now)
        return task.id

    def add_stream(self, stream: TaskStream) -> None:
        """Take tasks from a generator as time goes on."""
        self.streams.append(stream)

    def _release(self, task: Any, t: float) -> None:
        rec = self.records[task.id]
        rec.release = max(rec.release, 0.0)
        if len(self.queue) >= self.queue_limit:
            self._refuse(rec, f"queue full ({self.queue_limit} tasks waiting for a robot)", t)
            return
        self.queue[task.id] = task
        self._dirty = True

    def _refuse(self, rec: TaskRecord, why: str, t: float) -> None:
        rec.refused = why
        self.events.append({"t": round(t, 3), "robot": rec.robot, "kind": "task_refused",
                            "task": rec.id, "detail": why})

    @property
    def revealed(self) -> int:
        """Released tasks not finished nor refused."""
        return len(self.queue) + sum(1 for a in self.agents.values() if a.task is not None)

    # -- the run ---------------------------------------------------------------------------
    def tick(self, t: float, arbiter: Any, dt: float = 0.0,
             moved: Mapping[RobotId, float] | None = None) -> list[RobotId]:
        """One step at time ``t`` [s], after the arbiter's update: errands reached and served,
        tasks released and allocated, legs joined. Returns the robots whose new leg joined
        (their controllers restart). ``moved``: metres each robot drove since the last tick."""
        self.t = t
        self._arbiter = arbiter
        while self.future and self.future[0].release <= t + 1e-9:
            self._release(self.future.pop(0), t)
        for s in self.streams:
            for task in s.due(t, self.revealed):
                self.submit(task, t)
        for a in self.agents.values():
            self.phase_time[a.phase] = self.phase_time.get(a.phase, 0.0) + dt
            if self.energy is not None:
                self.energy.drain(a, dt, (moved or {}).get(a.id, 0.0), t)
            rec = self.records.get(a.task.id) if a.task is not None else None
            if a.phase == "drive":
                if rec is not None and arbiter.waiting(a.id):
                    rec.waiting += dt
                if arbiter.parked(a.id):
                    self._arrive(a, t)
            elif a.phase == "join" and rec is not None:
                rec.waiting += dt
            if a.phase == "serve" and t >= a.until - 1e-9:
                self._served(a, t)
        if self.queue and t >= self._alloc_due and self._dirty:
            self._allocate(t)
        joined = []
        for a in self.agents.values():
            if a.phase == "join" and t >= a.next_try - 1e-9 and self._try_join(a, t, arbiter):
                joined.append(a.id)
        return joined

    def _errand(self, a: _Agent):
        return a.extra[0] if a.extra else a.task.errands[a.errand]

    def _arrive(self, a: _Agent, t: float) -> None:
        e = self._errand(a)
        a.position = e.point
        a.phase, a.until = "serve", t + e.service
        if not a.extra:
            self.records[a.task.id].service += e.service

    def _served(self, a: _Agent, t: float) -> None:
        if a.extra:
            a.extra.pop(0)
            a.aside = False
            if self.energy is not None:
                self.energy.charged(a, t)
        else:
            rec = self.records[a.task.id]
            a.errand += 1
            a.errands += 1
            rec.errands_done += 1
            if a.errand >= len(a.task.errands):
                rec.finish = t
                self.events.append({"t": round(t, 3), "robot": a.id, "kind": "task_done",
                                    "task": rec.id})
                a.task, a.errand = None, 0
        if a.task is None and not a.extra:
            a.phase = "idle"
            self._dirty = True
        else:
            self.next_leg(a, t)

    def next_leg(self, a: _Agent, t: float) -> None:
        """Make robot ``a`` (parked) ask to join with the leg to its next errand."""
        a.phase, a.next_try, a.join_since, a.why, a.tries = "join", t, t, "", 0
        if self.energy is not None and not a.extra:
            self.energy.maybe_charge(a, t)

    def _allocate(self, t: float) -> None:
        self._alloc_due = t + self.allocate_every
        self._dirty = False
        idle = {a.id: (a.position, t) for a in self.agents.values() if a.phase == "idle"}
        if not idle:
            return
        tasks = list(self.queue.values())
        seqs, unassigned = allocate_tasks(idle, tasks, method=self.allocation, map=self.map,
                                          speed=self.speed, radius=self.radius, seed=self.seed)
        for r, ids in seqs.items():
            if r not in idle or not ids or ids[0] not in self.queue:
                continue
            a, task = self.agents[r], self.queue.pop(ids[0])
            rec = self.records[task.id]
            rec.assigned, rec.robot = t, r
            a.task, a.errand = task, 0
            self.events.append({"t": round(t, 3), "robot": r, "kind": "task_assigned",
                                "task": task.id})
            self.next_leg(a, t)
        for tid, why in unassigned.items():
            if tid in self.queue and "unreachable" in str(why).lower():
                self._refuse(self.records[tid], str(why), t)
                del self.queue[tid]

    def _parked_others(self, a: _Agent) -> list[tuple[float, float, float]]:
        """Where the other robots stand or will stand (``(x, y, radius)``): parked ones, and
        for those on a leg its end (they park there) and, before they have moved off, its
        start: a leg planned through these would only be refused at the join."""
        out = []
        arb = self._arbiter
        for b in self.agents.values():
            if b.id == a.id:
                continue
            if b.phase != "drive":
                out.append((*b.position, b.radius))
                continue
            out.append((*self._errand(b).point, b.radius))
            if arb is not None and arb.progress(b.id) < 0.05:
                out.append((*b.position, b.radius))
        return out

    def _try_join(self, a: _Agent, t: float, arbiter: Any) -> bool:
        if not arbiter.parked(a.id):   # still settling at the end of its last path
            return False
        e = self._errand(a)
        avoid = self._parked_others(a)
        key = (a.position, e.point, tuple(avoid))
        if a.leg_key != key:   # the same places and parked robots: the same leg
            a.leg_key, a.leg = key, self.paths.plan(a.position, e.point, avoid)
        leg = a.leg
        if leg.status == "here":
            self._arrive(a, t)
            return False
        if leg.status in ("unreachable", "off_map", "not_free"):
            self._give_up(a, t, f"errand {list(e.point)} {leg.status.replace('_', ' ')} from "
                                f"{[round(v, 2) for v in a.position]}")
            return False
        if leg.ok:
            if self.coordinate:
                check = ((lambda c: certify_layout(c, self.map, robots=[a.id]))
                         if self.certify else None)
                res = arbiter.join(a.id, leg.path, check=check)
                ok, why, retry, blockers = res.ok, res.reason, res.retry, list(res.robots)
            else:
                arbiter.replace_path(a.id, leg.path)
                ok, why, retry, blockers = True, "", False, []
            if ok:
                a.phase, a.legs = "drive", a.legs + 1
                a.distance += leg.path.length
                if a.task is not None and self.records[a.task.id].start is None:
                    self.records[a.task.id].start = t
                return True
            if not retry:
                self._give_up(a, t, f"join refused: {why}")
                return False
        else:
            blockers = self._blockers(a, e.point)
            why = f"the leg passes only through parked robots {blockers}"
        if t - a.join_since >= self.yield_after:
            self._step_aside(a, e.point, [b for b in blockers if b in self.agents], t)
        a.tries = a.tries + 1 if why == a.why else 0
        a.why = why
        if t - a.join_since > self.max_join_wait:
            self._give_up(a, t, f"could not join for {t - a.join_since:.0f} s: {why}")
        else:   # the same refusal again: ask less often (at most 4 x retry_every)
            a.next_try = t + self.retry_every * min(4.0, 1.5 ** a.tries)
        return False

    def _static_leg(self, p, goal):
        """The leg from ``p`` to ``goal`` ignoring robots (a bounded cache)."""
        key = (tuple(p), tuple(goal))
        leg = self._static.get(key)
        if leg is None:
            if len(self._static) > 8 * len(self.agents):
                self._static.clear()
            leg = self._static[key] = self.paths.plan(p, goal)
        return leg

    def _blockers(self, a: _Agent, goal) -> list:
        """The parked robots in the way of ``a``'s leg to ``goal`` ignoring robots."""
        leg = self._static_leg(a.position, goal)
        if not leg.ok:
            return []
        out = []
        for b in self.agents.values():
            if b.id != a.id and b.phase != "drive":
                reach = self.radius + b.radius + self.paths.keep
                s = leg.path.project(b.position)
                if math.dist(leg.path.point_at(s), b.position) < reach:
                    out.append(b.id)
        return out

    def _step_aside(self, a: _Agent, goal, blockers: list, t: float) -> None:
        """Robots in ``a``'s way that are not serving (waiting to join, or idle) step aside to a
        refuge off its way, then go on with their own errands: two robots that each wait for
        the other's place (a swap of errands, a narrow aisle) would otherwise wait for ever."""
        from ..tasks import Errand

        leg = self._static_leg(a.position, goal)
        if not leg.ok:
            return
        s = np.arange(0.0, leg.path.length, 0.5)
        way = [tuple(leg.path.point_at(x)) for x in s] + [tuple(goal)]
        for bid in blockers:
            b = self.agents[bid]
            if b.phase not in ("join", "idle") or b.aside:
                continue
            spot = self.paths.refuge(b.position, self._parked_others(b), way)
            if spot is None:
                continue
            b.extra.insert(0, Errand(spot, 0.0, "visit"))
            b.aside = True
            self.events.append({"t": round(t, 3), "robot": bid, "kind": "step_aside",
                                "detail": f"for {a.id!r} to {[round(v, 2) for v in spot]}"})
            if b.phase == "idle":
                self.next_leg(b, t)
            else:
                b.next_try = t

    def _give_up(self, a: _Agent, t: float, why: str) -> None:
        if a.extra:
            a.extra.clear()
            self.events.append({"t": round(t, 3), "robot": a.id, "kind": "charge_refused",
                                "detail": why})
        if a.task is not None:
            self._refuse(self.records[a.task.id], why, t)
        a.task, a.errand, a.phase = None, 0, "idle"
        self._dirty = True

    # -- what an operator reads --------------------------------------------------------------
    def table(self) -> dict[str, Any]:
        """The task table: the queue, each robot's phase and task, and the counts."""
        robots = {}
        for a in self.agents.values():
            robots[a.id] = {"phase": a.phase, "task": None if a.task is None else a.task.id,
                            "errand": a.errand, "position": [round(v, 3) for v in a.position],
                            **({"waiting_for": a.why} if a.phase == "join" and a.why else {}),
                            **({"energy": round(self.energy.level[a.id], 3)}
                               if self.energy is not None else {})}
        done = sum(1 for r in self.records.values() if r.finish is not None)
        return {"t": round(self.t, 3), "queue": list(self.queue),
                "future": [k.id for k in self.future], "robots": robots, "finished": done,
                "refused": sum(1 for r in self.records.values() if r.refused)}

    def summary(self, horizon: float, held: Mapping[RobotId, float] | None = None
                ) -> dict[str, Any]:
        """The ``tasks`` part of an outcome: per task and the totals."""
        recs = sorted(self.records.values(), key=lambda r: (r.release, r.id))
        done = [r for r in recs if r.finish is not None]
        errands = sum(a.errands for a in self.agents.values())
        hours = max(horizon, 1e-9) / 3600.0
        out = {"tasks": [r.to_dict() for r in recs],
               "released": sum(1 for r in recs if r.release <= horizon),
               "finished": len(done), "refused": sum(1 for r in recs if r.refused),
               "throughput_per_hour": round(len(done) / hours, 3),
               "errands_per_hour": round(errands / hours, 3),
               "mean_waiting": round(sum(r.waiting for r in done) / len(done), 3) if done else None,
               "mean_completion": (round(sum(r.finish - r.release for r in done) / len(done), 3)
                                   if done else None)}
        total = sum(self.phase_time.values())
        if total > 0:
            out["phase_share"] = {k: round(v / total, 4) for k, v in sorted(self.phase_time.items())}
        if held is not None:
            out["waiting_share"] = round(sum(held.values()) / (len(self.agents) * max(horizon, 1e-9)), 4)
        if self.energy is not None:
            out["energy"] = self.energy.report()
        return out
