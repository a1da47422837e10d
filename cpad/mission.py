"""Mission controllers: one per robot, executing its mission plan over a Vehicle under the
arbiter's decisions."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

from .geometry import Path
from .runtime import Arbiter, Decision, RobotMode, RobotReport
from .types import RobotId
from .vehicle import Vehicle, VehicleState

__all__ = ["MissionController", "ControllerStats"]

log = logging.getLogger(__name__)

_MODE = {
    VehicleState.MOVING: RobotMode.MOVING,
    VehicleState.HOLDING: RobotMode.HOLDING,
    VehicleState.STOPPED: RobotMode.STOPPED,
    VehicleState.IDLE: RobotMode.STOPPED,
    VehicleState.NOT_READY: RobotMode.STOPPED,  # still starting up: it has not moved
    VehicleState.ARRIVED: RobotMode.ARRIVED,
    VehicleState.LOST: RobotMode.FAILED,   # link lost: its regions stay occupied
    VehicleState.FAULT: RobotMode.FAILED,
    VehicleState.CLOSED: RobotMode.FAILED,
}


@dataclass
class ControllerStats:
    waiting_time: float = 0.0        # [s] stopped at a hold point by the arbiter
    checkpoints_held: int = 0        # stops at hold points (one per stop, however long)
    replans: int = 0
    arrival_time: float | None = None
    held_at: list = field(default_factory=list)  # (t, section, reason)


class MissionController:
    """Drives ``vehicle`` along ``robot``'s path in ``arbiter.coord``.

    Each cycle: :meth:`report` (vehicle status -> arbiter), then the arbiter's update, then
    :meth:`apply` (decision -> vehicle). ``start()`` sends the path; :meth:`replan` swaps in a new
    path as soon as the robot stands outside every region.
    """

    def __init__(self, robot: RobotId, vehicle: Vehicle, arbiter: Arbiter, *,
                 speed: float | None = None):
        self.robot = robot
        self.vehicle = vehicle
        self.arbiter = arbiter
        self.speed = speed
        self.stats = ControllerStats()
        self._limit: float | None = None
        self._held_limit: float | None = None    # the hold point it is stopped at
        self._pending: Path | None = None
        self._paused_until = -math.inf
        self._last_t: float | None = None

    @property
    def path(self) -> Path:
        return self.arbiter.coord.paths[self.robot]

    def start(self) -> None:
        self.vehicle.follow(self.path, self.speed)
        secs = self.arbiter.coord.sections_of(self.robot)
        if secs:  # until the first decision, do not pass the first hold point
            self.vehicle.hold(secs[0].hold_s)
            self._limit = secs[0].hold_s

    def restart(self) -> None:
        """Drive the robot's path from its start again: after :meth:`Arbiter.join` gave the
        parked robot a new one (the arbiter's decisions then lead it, as after :meth:`start`)."""
        self._limit = self._held_limit = None
        self._pending = None
        self.start()

    def pause(self, t: float, duration: float) -> None:
        """A random pause (an operator, a sensor glitch): stop now and stay stopped a while."""
        self._paused_until = max(self._paused_until, t + duration)
        self.vehicle.emergency_stop()

    def end_pause(self, t: float) -> None:
        """End a pause (see :meth:`pause`) at time ``t``: the robot drives on at its next cycle."""
        if self._paused_until > t:
            self._paused_until = t

    def paused(self, t: float) -> bool:
        """Whether a pause (see :meth:`pause`) holds the robot at time ``t``."""
        return t < self._paused_until

    def replan(self, path: Path | Any) -> None:
        self._pending = path if isinstance(path, Path) else Path(path, name=f"replan[{self.robot!r}]")

    # -- one cycle -------------------------------------------------------------------------
    def report(self, t: float) -> RobotReport:
        st = self.vehicle.status()
        mode = _MODE[st.state]
        if t < self._paused_until and mode is not RobotMode.FAILED:
            mode = RobotMode.STOPPED
        s = st.progress if st.progress is not None else 0.0
        rep = RobotReport(self.robot, s, st.speed, mode, t)
        self.arbiter.report(rep)
        at_goal = st.state is VehicleState.ARRIVED or (
            st.progress is not None and st.progress >= self.path.length - 1e-6 and st.speed < 1e-6)
        if at_goal and self.stats.arrival_time is None and self._pending is None:
            self.stats.arrival_time = t
        return rep

    def apply(self, t: float, d: Decision) -> None:
        dt = 0.0 if self._last_t is None else t - self._last_t
        self._last_t = t
        st = self.vehicle.status()
        if self._pending is not None and self._can_swap():
            self.arbiter.replace_path(self.robot, self._pending)
            self.vehicle.follow(self._pending, self.speed)
            self._pending = None
            self.stats.replans += 1
            self._limit = self._held_limit = None
            return
        held = d.section is not None or d.reason.startswith("trail")
        waiting = (held and d.reason != "approaching"
                   and st.speed < 1e-3 and (st.progress or 0.0) >= d.limit - 0.05)
        if self._held_limit is not None and (st.progress or 0.0) > self._held_limit + 0.05:
            self._held_limit = None                       # it drove on
        if waiting:
            self.stats.waiting_time += dt
            # One stop, one count: the section it waits for may be renumbered or rebuilt
            # under it while it stands (obstacles inserted mid-run), and that is no new stop.
            if self._held_limit is None or abs(d.limit - self._held_limit) > 0.05:
                self._held_limit = d.limit
                self.stats.checkpoints_held += 1
                self.stats.held_at.append((t, d.section, d.reason))
        if t < self._paused_until:
            return
        if t >= self._paused_until > -math.inf:
            self._paused_until = -math.inf
            self.vehicle.resume()
            self._limit = None
        L = self.path.length
        if d.limit < L - 1e-9:
            if self._limit != d.limit:
                self.vehicle.hold(d.limit)
                self._limit = d.limit
        elif self._limit is not None:
            self.vehicle.resume()
            self._limit = None

    def _can_swap(self) -> bool:
        arb = self.arbiter
        return not any(arb.inside(self.robot, rid) for rid in arb.state(self.robot).owned)
