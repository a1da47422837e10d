"""The dispatcher over a fleet: a :class:`cpad.dispatch.Dispatcher` (the one in-process design:
allocation, legs planned on the map, retries, step-asides, energy) whose arbiter is the
:class:`~cpad.fleet.service.ArbiterService` behind a transport.

* :class:`RemoteArbiter` is what the dispatcher reads of an arbiter (``parked``, ``waiting``,
  ``progress``, ``join``), answered from the service's ``fleet`` reply (one ``robots`` request
  per cycle on ``arbiter/dispatch``) and its ``join`` answers (:mod:`cpad.fleet.join_service`).
  The service stays the one authority for layouts: it joins the leg (or says retry / refused),
  certifies the layout, bumps the robot's path and its node takes it on its next decision.
* :class:`DispatcherNode` runs the dispatcher on its own clock and takes tasks on
  ``tasks/submit`` (a ``submit`` message carrying a ``[[tasks]]`` entry), answering
  ``submitted`` accepted or refused with the reason (the field, the errand off the map, the
  id used, the queue full), checked at once; the next cycle hands it to the dispatcher. Bad messages are refused and counted (:attr:`DispatcherNode.refused`), never
  raised; the tasks it holds are bounded (``max_tasks``) as the dispatcher's queue is.

>>> from cpad.fleet.dispatch_node import submit_task
>>> callable(submit_task)
True
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable, Mapping

from ..errors import InputError
from ..limits import check_range
from ..types import RobotId
from .keys import FleetKeys
from .messages import MessageError, decode, encode, path_id

__all__ = ["RemoteArbiter", "DispatcherNode", "submit_task"]

log = logging.getLogger(__name__)

MAX_TASKS = 100_000   # tasks a dispatcher node holds records of (accepted or refused)


class RemoteArbiter:
    """The arbiter as the :class:`~cpad.dispatch.Dispatcher` reads it, over a transport: the
    robots' states of the latest :meth:`refresh`, and :meth:`join` asked of the service."""

    def __init__(self, transport: Any, robots: Mapping[str, RobotId], *, fleet: str = "default",
                 timeout: float = 1.0, join_timeout: float = 5.0):
        self.transport, self.keys, self.timeout = transport, FleetKeys(fleet), float(timeout)
        self.join_timeout = float(join_timeout)   # a join rebuilds and certifies the layout
        self.ids = dict(robots)
        self.now: dict[RobotId, dict] = {}
        self.epoch: str | None = None
        self.recovering = True
        self._seq = 0
        self.joins = {"accepted": 0, "retry": 0, "refused": 0, "unanswered": 0}
        self.failed_refreshes = 0

    def _ask(self, kind: str, reply: str, *, timeout: float | None = None, **fields: Any) -> dict:
        self._seq += 1
        raw = self.transport.request(self.keys.dispatch, encode(kind, seq=self._seq, **fields),
                                     timeout=timeout or self.timeout)
        msg = decode(raw, reply, "refused")
        if msg["type"] == "refused":
            raise PermissionError(f"arbiter refused the dispatcher: {msg['why']}")
        if msg["seq"] != self._seq:
            raise MessageError(f"{reply}: answers seq {msg['seq']}, want {self._seq}")
        return msg

    def refresh(self) -> bool:
        """Ask the service where every robot stands; False (the last states kept) if it did
        not answer."""
        try:
            msg = self._ask("robots", "fleet")
        except (TimeoutError, RuntimeError, MessageError, PermissionError) as e:
            self.failed_refreshes += 1
            log.info("dispatcher: no robots' states this cycle (%s)", e)
            return False
        self.epoch, self.recovering = msg["epoch"], msg["recovering"]
        for name, st in msg["robots"].items():
            r = self.ids.get(name)
            if r is not None:
                self.now[r] = st
        return True

    def _st(self, robot: RobotId) -> dict:
        return self.now.get(robot) or {"s": 0.0, "length": 0.0, "parked": False,
                                       "waiting": False, "path": ""}

    def parked(self, robot: RobotId) -> bool:
        return bool(self._st(robot)["parked"]) and not self.recovering

    def waiting(self, robot: RobotId) -> bool:
        return bool(self._st(robot)["waiting"])

    def progress(self, robot: RobotId) -> float:
        return float(self._st(robot)["s"])

    def join(self, robot: RobotId, path: Any, *, check: Any = None) -> Any:
        """Ask the service to join parked ``robot``'s ``path`` (the service certifies it; a
        ``check`` given here is the dispatcher's in-process one and is not sent): a
        :class:`cpad.runtime.JoinResult`; no answer is a retry."""
        from .._arbiter_join import JoinResult

        pts = path.to_list()
        try:
            msg = self._ask("join", "joined", timeout=self.join_timeout, robot=str(robot),
                            path=path_id(pts), points=pts)
        except (TimeoutError, RuntimeError, MessageError, PermissionError) as e:
            self.joins["unanswered"] += 1
            return JoinResult(False, f"the arbiter did not answer the join ({e})", True)
        self.joins[msg["status"]] = self.joins.get(msg["status"], 0) + 1
        if msg["status"] == "accepted":
            # on a leg now: not parked until the service says so
            self.now[robot] = {"s": 0.0, "length": path.length, "parked": False,
                               "waiting": False, "path": msg["path"]}
            return JoinResult(True)
        who = tuple(self.ids.get(x, x) for x in msg["robots"])
        return JoinResult(False, msg["reason"], msg["status"] == "retry", who)

    def replace_path(self, robot: RobotId, path: Any) -> None:
        raise InputError("over a fleet the dispatcher joins through the arbiter service "
                         "(dispatch coordinate=False is the in-process open-loop baseline)")


class DispatcherNode:
    """A :class:`~cpad.dispatch.Dispatcher` over a fleet (see the module).

    Parameters
    ----------
    dispatcher : the tasks, the map and the robots (its starts are where the fleet's robots
        stand: the coordination's stand paths, :func:`cpad.dispatch.stand_paths`)
    transport : to the arbiter service and for the tasks key
    period : [s] a dispatcher cycle (a ``robots`` request and :meth:`Dispatcher.tick`)
    serve_tasks : take tasks on ``tasks/submit``
    max_tasks : tasks accepted in all, beyond which a submission is refused
    deadlock_timeout : [s] robots on legs, none of them progressing this long: a deadlock (the
        lifelong rule of :class:`cpad.dispatch.LifelongExecutor`); :meth:`run` ends there
    """

    def __init__(self, dispatcher: Any, transport: Any, *, fleet: str = "default",
                 period: float = 0.2, timeout: float = 1.0, serve_tasks: bool = True,
                 max_tasks: int = MAX_TASKS, deadlock_timeout: float = 60.0,
                 clock: Callable[[], float] = time.monotonic):
        if dispatcher.coordinate is False:
            raise InputError("dispatcher node: coordinate=False is not for a fleet")
        self.d = dispatcher
        self.period = check_range(period, "period", 0.01, 60.0)
        self.keys = FleetKeys(fleet)
        self.arbiter = RemoteArbiter(transport, {str(r): r for r in dispatcher.agents},
                                     fleet=fleet, timeout=timeout)
        self.max_tasks = int(max_tasks)
        self.clock = clock
        self.t0: float | None = None
        self.t = 0.0
        self.refused: dict[str, int] = {}      # submissions refused, by why (its first word)
        self.accepted = 0
        self.cycles = 0
        self.deadlock_timeout = check_range(deadlock_timeout, "deadlock_timeout", 0.0,
                                            lo_open=True)
        self.deadlock: float | None = None     # [s] when the deadlock rule fired
        self._last_progress = 0.0
        self._lock = threading.Lock()          # a cycle and a summary never interleave
        self._inbox_lock = threading.RLock()   # _refuse counts under it too
        self._inbox: list = []                 # tasks checked, for the next cycle
        self._inbox_ids: set = set()
        self._last_s: dict[RobotId, float] = {}
        self._sub = transport.serve(self.keys.submit, self.handle_submit) if serve_tasks else None
        self._stop = threading.Event()

    # -- tasks in ------------------------------------------------------------------------------
    def handle_submit(self, key: str, payload: bytes) -> bytes:
        """A ``submit`` request: the task checked at once (its fields, its errands on the map,
        its id new, room in the queue) and put in the inbox, which the next cycle hands to the
        dispatcher (a cycle planning legs does not hold the answer up); or refused naming why.
        Never raises. What the dispatcher refuses later (no robot reaches it, the queue filled
        meanwhile) is recorded in its task row."""
        try:
            msg = decode(payload, "submit")
        except MessageError as e:
            return self._refuse("malformed", str(e))
        return self.submit(msg["task"])

    def submit(self, task: Mapping[str, Any]) -> bytes:
        """Check one ``[[tasks]]`` entry and put it in the inbox; the ``submitted`` reply."""
        from ..tasks import Task

        d = self.d
        try:
            t = Task.from_dict({"release": self.t, **task}, map=d.map)
        except InputError as e:   # a TaskError naming the field
            return self._refuse("task", str(e))
        for i, e in enumerate(t.errands):
            w = d.paths.where(e.point)
            if w != "ok":
                return self._refuse("task", f"task {t.id!r}: errands[{i}] {list(e.point)} is "
                                    + ("off the map" if w == "off_map" else
                                       "blocked (not free for a robot's footprint)"), t.id)
        with self._inbox_lock:
            if t.id in d.records or t.id in self._inbox_ids:
                return self._refuse("task", f"task {t.id!r}: id already used", t.id)
            if len(d.records) + len(self._inbox) >= self.max_tasks:
                return self._refuse("full", f"the dispatcher holds {self.max_tasks} tasks")
            if t.release <= self.t + 1e-9 and \
                    len(d.queue) + len(self._inbox) >= d.queue_limit:
                return self._refuse("full", f"task {t.id!r}: queue full ({d.queue_limit} tasks "
                                    "waiting for a robot)", t.id)
            self._inbox.append(t)
            self._inbox_ids.add(t.id)
        self.accepted += 1
        return encode("submitted", status="accepted", id=str(t.id))

    def _take_inbox(self, t: float) -> None:
        with self._inbox_lock:
            tasks, self._inbox = self._inbox, []
            self._inbox_ids.clear()
        for task in tasks:
            try:
                self.d.submit(task, t)
            except InputError as e:   # checked already; the map or the ids changed meanwhile
                self._refuse("task", str(e), task.id)

    def _refuse(self, kind: str, why: str, tid: str = "") -> bytes:
        with self._inbox_lock:
            self.refused[kind] = self.refused.get(kind, 0) + 1
        log.warning("dispatcher: task refused (%s): %s", kind, why)
        return encode("submitted", status="refused", id=tid, why=why[:500])

    # -- the loop ------------------------------------------------------------------------------
    def start(self) -> None:
        self.t0 = self.clock()

    def cycle(self) -> list[RobotId]:
        """One cycle: the robots' states, then :meth:`Dispatcher.tick`; the robots joined."""
        if self.t0 is None:
            self.start()
        t = max(self.t, self.clock() - self.t0)
        dt, self.t = t - self.t, t
        arb = self.arbiter
        if not arb.refresh() or arb.recovering:
            return []
        moved = {}
        for r in self.d.agents:
            s = arb.progress(r)
            moved[r] = max(0.0, s - self._last_s.get(r, 0.0))
            self._last_s[r] = s
        with self._lock:
            self._take_inbox(t)
            joined = self.d.tick(t, arb, dt, moved)
        for r in joined:
            self._last_s[r] = 0.0
        on_legs = [r for r, a in self.d.agents.items() if a.phase == "drive"]
        if joined or not on_legs or any(moved[r] > 1e-3 for r in on_legs):
            self._last_progress = t
        elif t - self._last_progress > self.deadlock_timeout and self.deadlock is None:
            self.deadlock = t
            log.error("dispatcher: robots %s on legs made no progress for %.0f s: deadlock",
                      on_legs, t - self._last_progress)
        self.cycles += 1
        return joined

    def run(self, horizon: float | None = None, stop: threading.Event | None = None) -> None:
        """Cycle every ``period`` until ``horizon`` [s] of its clock or ``stop``."""
        stop = stop or self._stop
        if self.t0 is None:
            self.start()
        nxt = self.clock()
        while not stop.is_set() and (horizon is None or self.t < horizon) \
                and self.deadlock is None:
            try:
                self.cycle()
            except Exception:   # noqa: BLE001 - a failing cycle is logged, the node goes on
                log.exception("dispatcher: cycle failed")
            nxt += self.period
            stop.wait(max(0.0, nxt - self.clock()))

    def summary(self) -> dict:
        """The ``tasks`` part of the fleet's outcome, with what the node refused and joined."""
        with self._lock:
            out = self.d.summary(max(self.t, 1e-9))
        out["node"] = {"submissions_accepted": self.accepted, "submissions_refused":
                       dict(self.refused), "joins": dict(self.arbiter.joins),
                       "cycles": self.cycles, "failed_refreshes": self.arbiter.failed_refreshes,
                       "deadlock": self.deadlock}
        return out

    def close(self) -> None:
        self._stop.set()
        if self._sub is not None:
            self._sub.close()
            self._sub = None


def submit_task(transport: Any, task: Mapping[str, Any], *, fleet: str = "default",
                timeout: float = 2.0) -> dict:
    """Submit one ``[[tasks]]`` entry to a fleet's dispatcher node; its ``submitted`` answer
    (``status`` accepted or refused, ``id``, ``why``)."""
    raw = transport.request(FleetKeys(fleet).submit, encode("submit", task=dict(task)),
                            timeout=timeout)
    return decode(raw, "submitted")
