"""Free-running vehicle nodes: one :class:`~cpad.vehicle.Vehicle` and its
:class:`~cpad.fleet.client.RemoteController` in wall-clock time, no common clock.

:class:`FreeRunningNode` reports at its own rate and applies the decision that comes back; it
uses a grant only within its lease (the controller counts the lease from when it asked), so
when the lease or the link runs out its vehicle holds at its next hold point (or drives on
through a section it is already committed to); on a vehicle fault it emergency-stops the
vehicle, and its reports say ``failed`` (the arbiter keeps its regions). The arbiter decides on
its own timer (:meth:`ArbiterService.run_every`). Each state it publishes carries its running
:attr:`FreeRunningNode.counters` (leases expired, retries, offline cycles, link losses and
restorations, arbiter restarts seen, the driver's ``recoveries``), the regions its confirmed
grants cover, the sections whose lease ran out and why (and for whom) it waits, so whoever
assembles the fleet's outcome has the last known account even of a node that died.

:class:`FramedVehicle` places a vehicle's own frame (where its driver's poses and path points
live) in the fleet's frame by its ``origin`` ``(x, y, yaw)``: the fleet-frame path is sent in
the vehicle's frame, and the vehicle's poses come back in the fleet's.
"""

from __future__ import annotations

import collections
import logging
import math
import re
import threading
import time
from typing import Any, Callable, Sequence

from ..builder import Coordination
from ..geometry import Path
from ..limits import MAX_FLEET_PERIOD, check_range
from ..transport import Transport
from ..types import RobotId
from ..vehicle import Pose, VehicleState, VehicleStatus
from .client import RemoteController
from .keys import FleetKeys
from .messages import MessageError, encode

__all__ = ["FreeRunningNode", "FramedVehicle"]

log = logging.getLogger(__name__)

# whom a decision's reason names (cpad.runtime.Arbiter's reasons: "owned by b", "hard: b to
# pass s=...", "priority: b approaching", "fixed priority: b first", "obstacle p1")
_BLOCKER = re.compile(r"(?:owned by|hard:|priority:|obstacle) (\S+)")


class FramedVehicle:
    """``vehicle`` whose own frame sits at ``origin = (x, y, yaw)`` [m, m, rad] of the fleet's
    frame. Arc lengths (progress, hold points) are the same in both frames."""

    def __init__(self, vehicle: Any, origin: Sequence[float] = (0.0, 0.0, 0.0)):
        x, y, yaw = (check_range(v, f"origin[{i}]", -1e6, 1e6) for i, v in enumerate(origin))
        self.inner = vehicle
        self.origin = (x, y, yaw)
        self._c, self._s = math.cos(yaw), math.sin(yaw)
        self.capabilities = vehicle.capabilities
        self.name = getattr(vehicle, "name", "vehicle")

    def to_vehicle(self, x: float, y: float) -> tuple[float, float]:
        dx, dy = x - self.origin[0], y - self.origin[1]
        return self._c * dx + self._s * dy, -self._s * dx + self._c * dy

    def to_fleet(self, pose: Pose) -> Pose:
        x = self.origin[0] + self._c * pose.x - self._s * pose.y
        y = self.origin[1] + self._s * pose.x + self._c * pose.y
        return Pose(x, y, math.remainder(pose.yaw + self.origin[2], math.tau))

    def pose(self) -> Pose:
        return self.to_fleet(self.inner.pose())

    def speed(self) -> float:
        return self.inner.speed()

    def status(self) -> VehicleStatus:
        st = self.inner.status()
        return VehicleStatus(st.state, self.to_fleet(st.pose), st.speed, st.progress, st.t,
                             st.fault)

    def follow(self, path: Path, speed: float | None = None) -> None:
        pts = [self.to_vehicle(float(p[0]), float(p[1])) for p in path.to_list()]
        self.inner.follow(Path(pts, name=getattr(path, "name", None) or "path"), speed)

    def hold(self, s: float | None = None) -> None:
        self.inner.hold(s)

    def resume(self) -> None:
        self.inner.resume()

    def emergency_stop(self) -> None:
        self.inner.emergency_stop()

    def close(self) -> None:
        self.inner.close()


class FreeRunningNode:
    """One robot of a free-running fleet (see the module docstring).

    Parameters
    ----------
    robot, vehicle, coord, transport : the robot, its vehicle (a :class:`FramedVehicle` if its
        frame is not the fleet's), the coordination, the transport to the arbiter
    rate : [Hz] reports per second
    start_delay : [s] wall time after :meth:`start` before the mission starts
    timeout, attempts : per request to the arbiter (kept short: a cycle must not stall)
    clock : wall clock [s]; each node has its own (they need not agree)
    push : listen to the decisions the arbiter pushes (:mod:`cpad.fleet.push`) and act on
        them at once
    arbiter_key : where its controller asks (:class:`~cpad.fleet.client.RemoteController`)
    publish_state : publish its state each cycle (``state/<robot>``)
    shard_map : the fleet's arbiter shards (:class:`cpad.fleet.shards.ShardMap`): it asks the
        shard that decides its sections, or, reporting to several, every one of them
        (:class:`cpad.fleet.shard_client.ShardedController`)
    """

    def __init__(self, robot: RobotId, vehicle: Any, coord: Coordination, transport: Transport,
                 *, fleet: str = "default", rate: float = 10.0, speed: float | None = None,
                 start_delay: float = 0.0, timeout: float = 0.1, attempts: int = 2,
                 clock: Callable[[], float] = time.monotonic, push: bool = True,
                 arbiter_key: str | None = None, publish_state: bool = True,
                 shard_map: Any = None):
        self.period = 1.0 / check_range(rate, "rate", 1.0 / MAX_FLEET_PERIOD, 1000.0)
        self.robot, self.vehicle, self.transport = robot, vehicle, transport
        self.keys = FleetKeys(fleet)
        ckw = dict(fleet=fleet, speed=speed, timeout=timeout, attempts=attempts)
        shards = shard_map.shards_of(robot) if shard_map is not None else ()
        if len(shards) > 1:
            from .shard_client import ShardedController

            self.ctl: RemoteController = ShardedController(robot, vehicle, coord, transport,
                                                           shard_map=shard_map, **ckw)
        else:
            if shards:
                arbiter_key = self.keys.shard_arbiter(next(iter(shards)), robot)
            self.ctl = RemoteController(robot, vehicle, coord, transport,
                                        arbiter_key=arbiter_key, **ckw)
        self.start_delay = check_range(start_delay, "start_delay", 0.0, None)
        self.clock = clock
        self.t0: float | None = None
        self.started = False
        self.faulted = False
        self.offline_cycles = 0          # cycles in which the arbiter could not be reached
        self.link_losses = 0             # online -> offline transitions
        self.link_restorations = 0       # offline -> online transitions
        self.online = True
        self.decision: Any = None        # the last decision applied (a runtime.Decision)
        self._last: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()    # a cycle and a pushed decision never interleave
        #: (time.monotonic_ns, offered grant ids) of each pushed decision taken (bounded)
        self.push_log: collections.deque = collections.deque(maxlen=10_000)
        self._push_sub = transport.subscribe(self.keys.push(robot), self.on_push) \
            if push else None
        self.publish_state = publish_state

    def on_push(self, key: str, payload: bytes) -> None:
        """A decision another robot's report made possible: acted on at once (its offers
        acknowledged, the vehicle let on), not at the next cycle. (Subscribed to with
        ``push``; a host of many nodes subscribes once and hands each its own.)"""
        received = time.monotonic_ns()
        with self._lock:
            if not self.started or self.faulted:
                return
            msg = self.ctl.take_pushed(payload)
            if msg is None:
                return
            self.push_log.append((received, [o["gid"] for o in msg["offers"]]))
            try:
                self.decision = self.ctl.apply(self.t)
            except (TimeoutError, PermissionError, MessageError) as e:
                log.info("%s: pushed decision not applied (%s)", self.robot, e)

    @property
    def t(self) -> float:
        """[s] this node's time since :meth:`start` (its own clock)."""
        return 0.0 if self.t0 is None else self.clock() - self.t0

    @property
    def arrived(self) -> bool:
        return self.ctl.stats.arrival_time is not None

    def start(self) -> None:
        self.t0 = self.clock()

    def cycle(self) -> None:
        """One report / apply cycle now; a cycle without the arbiter holds on the leases."""
        with self._lock:
            self._cycle()

    def _cycle(self) -> None:
        if self.t0 is None:
            self.start()
        t = self.t
        base = getattr(self.vehicle, "inner", self.vehicle)   # under a FramedVehicle
        step = getattr(base, "step", None)
        if step is not None and not getattr(base.capabilities, "realtime", True):
            # a vehicle whose time passes only when stepped (kinematic): wall time here
            if self._last is not None and self.started:
                step(max(0.0, t - self._last))
        self._last = t
        st = self.vehicle.status()
        if st.state is VehicleState.FAULT and not self.faulted:
            log.error("%s: vehicle fault (%s): emergency stop", self.robot, st.fault)
            self.vehicle.emergency_stop()
            self.faulted = True
        if not self.started and t + 1e-9 >= self.start_delay:
            self.ctl.start()
            self.started = True
        try:
            if self.started:
                self.decision = self.ctl.cycle(t)
            else:
                self.ctl.report(t)
            if not self.online:
                self.online = True
                self.link_restorations += 1
                log.info("%s: the arbiter answers again", self.robot)
        except (TimeoutError, PermissionError, MessageError) as e:
            self.offline_cycles += 1
            if self.online:
                self.online = False
                self.link_losses += 1
            log.info("%s: no arbiter this cycle (%s): holding on the leases", self.robot, e)
            if self.started:
                self.decision = self.ctl.apply_offline(t)
        self._publish_state(t)

    @property
    def counters(self) -> dict[str, int]:
        """Running totals of what this node went through (leases expired, retries, link
        losses and restorations, arbiter restarts seen, driver re-engagements)."""
        base = getattr(self.vehicle, "inner", self.vehicle)   # under a FramedVehicle
        return {"leases_expired": self.ctl.leases_expired, "retries": self.ctl.retries,
                "offline_cycles": self.offline_cycles, "link_losses": self.link_losses,
                "link_restorations": self.link_restorations,
                "arbiter_restarts": self.ctl.arbiter_restarts,
                "recoveries": int(getattr(base, "recoveries", 0) or 0)}

    def waiting(self) -> tuple[str, str]:
        """(why, for whom) its last decision holds it before a section; ("", "") if not."""
        d = self.decision
        if d is None or d.section is None or d.reason in ("", "approaching"):
            return "", ""
        if d.reason == "offline":
            return d.reason, "arbiter"
        m = _BLOCKER.search(d.reason)
        return d.reason, (m.group(1) if m else "")

    def _publish_state(self, t: float) -> None:
        if not self.publish_state:
            return
        st = self.vehicle.status()
        why, whom = self.waiting()
        ms = self.ctl.stats
        last = ms.held_at[-1] if ms.held_at else None
        try:
            self.transport.publish(self.keys.state(self.robot), encode(
                "state", robot=str(self.robot), t=t, s=self.ctl.s, speed=float(st.speed),
                mode=st.state.value, pose=(st.pose.x, st.pose.y, st.pose.yaw),
                path=self.ctl.path_id, started=self.started, layout=self.ctl.layout or "",
                reason=why, waiting_for=whom, held_regions=self.ctl.held_regions(),
                expired=sorted(self.ctl.expired.items()), fault=str(st.fault or "")[:200],
                counters=self.counters, waiting_time=float(ms.waiting_time),
                checkpoints_held=int(ms.checkpoints_held),
                last_hold=None if last is None else (last[1], str(last[2])[:200])))
        except Exception as e:  # noqa: BLE001 - state is best effort
            log.debug("%s: state not published: %s", self.robot, e)

    def run(self, stop: threading.Event | None = None, *, until_arrived: bool = False) -> None:
        """Cycle every ``period`` until ``stop`` is set (or, ``until_arrived``, it arrived)."""
        stop = stop or self._stop
        if self.t0 is None:
            self.start()
        nxt = self.clock()
        while not stop.is_set():
            self.cycle()
            if until_arrived and self.arrived:
                return
            nxt += self.period
            stop.wait(max(0.0, nxt - self.clock()))

    def run_in_thread(self) -> None:
        self._thread = threading.Thread(target=self.run, name=f"node-{self.robot}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._push_sub is not None:
            self._push_sub.close()
            self._push_sub = None
