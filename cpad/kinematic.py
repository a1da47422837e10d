"""A kinematic vehicle that moves along its path at a commanded speed with acceleration limits:
the reference :class:`~cpad.vehicle.Vehicle` for tests, benchmarks and the executor."""

from __future__ import annotations

import math

from .geometry import Path
from .vehicle import Pose, VehicleCapabilities, VehicleState, VehicleStatus

__all__ = ["KinematicVehicle"]


class KinematicVehicle:
    """Moves along a path by arc length; time passes only through :meth:`step`.

    It never passes a hold point that it was given while it could still stop before it: its
    speed is capped by ``sqrt(2 * max_decel * distance_to_hold)``; a hold behind it stops it at
    ``max_decel``.
    """

    def __init__(self, path: Path | None = None, *, pose: tuple[float, float, float] | None = None,
                 max_speed: float = 1.0, max_accel: float = 1.0, max_decel: float = 2.0,
                 name: str = "kinematic"):
        for k, v in (("max_speed", max_speed), ("max_accel", max_accel), ("max_decel", max_decel)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be a positive finite number, got {v!r}")
        self.capabilities = VehicleCapabilities(kind="kinematic", max_speed=max_speed,
                                                max_accel=max_accel, max_decel=max_decel)
        self.name = name
        self._path = path
        self._pose0 = Pose(*(pose or ((*path.start, path.heading_at(0.0)) if path else (0, 0, 0))))
        self._s = 0.0
        self._v = 0.0
        self._v_cmd = max_speed
        self._hold: float | None = None
        self._estop = False
        self._closed = False
        self._t = 0.0
        # (path, s, pose): the cached pose, one tuple so that a reader on another thread never
        # sees one step's pose under another step's key
        self._pose_cached: tuple = (None, math.nan, None)

    # -- Vehicle protocol ------------------------------------------------------------------
    def pose(self) -> Pose:
        if self._path is None:
            return self._pose0
        # executors ask for the pose several times a step, and a holding vehicle does not move
        path, s = self._path, self._s
        cached = self._pose_cached
        if cached[0] is not path or cached[1] != s:
            x, y = path.point_at(s)
            cached = (path, s, Pose(float(x), float(y), path.heading_at(s)))
            self._pose_cached = cached
        return cached[2]

    def speed(self) -> float:
        return self._v

    def follow(self, path: Path, speed: float | None = None) -> None:
        self._check_open()
        self._path = path
        self._s = 0.0
        self._hold = None
        self._estop = False
        if speed is not None:
            self.set_speed(speed)

    def set_speed(self, speed: float) -> None:
        if not (math.isfinite(speed) and speed >= 0):
            raise ValueError(f"speed must be a non-negative finite number, got {speed!r}")
        self._v_cmd = min(speed, self.capabilities.max_speed)

    def hold(self, s: float | None = None) -> None:
        self._check_open()
        self._hold = self._s if s is None else float(s)

    def resume(self) -> None:
        self._check_open()
        self._hold = None
        self._estop = False

    def emergency_stop(self) -> None:
        self._estop = True

    def stop_dead(self) -> None:
        """Stop where it is, now, without braking (a failed vehicle in a test or the executor);
        it stays stopped as after :meth:`emergency_stop` until :meth:`resume`."""
        self._estop = True
        self._v = 0.0

    def status(self) -> VehicleStatus:
        return VehicleStatus(self._state(), self.pose(), self._v,
                             None if self._path is None else self._s, self._t)

    def close(self) -> None:
        self._estop = True
        self._v = 0.0
        self._closed = True

    # -- simulation ------------------------------------------------------------------------
    @property
    def progress(self) -> float:
        return self._s

    @property
    def path(self) -> Path | None:
        return self._path

    def step(self, dt: float) -> None:
        self._t += dt
        if self._path is None or self._closed:
            self._v = 0.0
            return
        caps = self.capabilities
        L = self._path.length
        limit = L if self._hold is None else min(self._hold, L)
        if self._estop or limit < self._s:
            v_new = max(0.0, self._v - caps.max_decel * dt)
        else:
            v_allow = math.sqrt(2.0 * caps.max_decel * max(limit - self._s, 0.0))
            v_new = min(self._v + caps.max_accel * dt, self._v_cmd, v_allow)
            v_new = max(v_new, self._v - caps.max_decel * dt, 0.0)
        ds = 0.5 * (self._v + v_new) * dt
        s_new = self._s + ds
        if not self._estop and self._s <= limit and s_new >= limit:
            s_new, v_new = limit, 0.0
        self._s = min(s_new, L)
        self._v = v_new if self._s < L else 0.0

    def _state(self) -> VehicleState:
        if self._closed:
            return VehicleState.CLOSED
        if self._path is None:
            return VehicleState.IDLE
        if self._estop:
            return VehicleState.STOPPED
        if self._s >= self._path.length - 1e-9 and self._v == 0.0:
            return VehicleState.ARRIVED
        if self._hold is not None and self._v == 0.0:
            return VehicleState.HOLDING
        return VehicleState.MOVING

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"vehicle {self.name!r} is closed")
