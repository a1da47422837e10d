"""The low-level control law of the CAN drive-by-wire driver, free of CAN and threads.

* progress: the arc length of the vehicle's reference point (rear-axle midpoint) on the path,
  found by projecting the pose onto a window around the previous progress (so a path that
  crosses itself does not make progress jump);
* steering: pure pursuit on the bicycle model — curvature ``k = 2 sin(alpha) / d`` towards
  the path point one lookahead ahead, road-wheel angle ``atan(wheelbase * k)``;
* speed: a profile (commanded speed, curve limit ``sqrt(a_lat / |k|)``, braking limit
  ``sqrt(2 a_dec d)`` before the stop point) followed by a PID on acceleration that is mapped
  to accelerator or brake through the vehicle's pedal calibration;
* stop points: the end of the path or a hold point; within ``stop_tolerance`` (or past it)
  the controller brakes to a stand and keeps ``hold_brake`` on.

Everything here is deterministic and unit-tested without a bus; :class:`TrackingController`
is what the driver's loop calls every period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cpad.geometry import Path
from cpad.vehicle import Pose

from ._dbw_mapping import ControlConfig, VehicleConfig

__all__ = ["bicycle_step", "lookahead_point", "pure_pursuit", "update_progress",
           "SpeedController", "Command", "TrackingController", "wrap_angle"]


def wrap_angle(a: float) -> float:
    """``a`` wrapped into ``[-pi, pi)`` [rad]."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def bicycle_step(pose: Pose, v: float, wheel_angle: float, wheelbase: float, dt: float) -> Pose:
    """Advance the rear-axle pose by ``dt`` [s] at speed ``v`` [m/s] and constant road-wheel angle.

    Exact for constant speed and steering (an arc of curvature ``tan(wheel_angle)/wheelbase``).

    >>> p = bicycle_step(Pose(0.0, 0.0, 0.0), 1.0, 0.0, 1.75, 2.0)
    >>> (round(p.x, 6), round(p.y, 6), p.yaw)
    (2.0, 0.0, 0.0)
    """
    ds = v * dt
    k = math.tan(wheel_angle) / wheelbase
    dyaw = ds * k
    if abs(dyaw) < 1e-9:
        mid = pose.yaw + 0.5 * dyaw
        return Pose(pose.x + ds * math.cos(mid), pose.y + ds * math.sin(mid), wrap_angle(pose.yaw + dyaw))
    r = 1.0 / k
    yaw1 = pose.yaw + dyaw
    return Pose(pose.x + r * (math.sin(yaw1) - math.sin(pose.yaw)),
                pose.y - r * (math.cos(yaw1) - math.cos(pose.yaw)), wrap_angle(yaw1))


def lookahead_point(path: Path, s: float, distance: float) -> np.ndarray:
    """The path point at arc length ``s + distance``; beyond the goal, the goal's tangent line."""
    t = s + distance
    if t <= path.length:
        return path.point_at(t)
    h = path.heading_at(path.length)
    return path.goal + (t - path.length) * np.array([math.cos(h), math.sin(h)])


def pure_pursuit(pose: Pose, target: np.ndarray, wheelbase: float,
                 max_wheel_angle: float) -> tuple[float, float]:
    """Road-wheel angle [rad] (clipped) and path curvature [1/m] that reach ``target``."""
    dx, dy = float(target[0]) - pose.x, float(target[1]) - pose.y
    d = math.hypot(dx, dy)
    if d < 1e-6:
        return 0.0, 0.0
    alpha = wrap_angle(math.atan2(dy, dx) - pose.yaw)
    if abs(alpha) > math.pi / 2:
        # Target behind: the arc formula would ask for a gentle turn; turn round at full lock.
        return math.copysign(max_wheel_angle, alpha), math.copysign(
            math.tan(max_wheel_angle) / wheelbase, alpha)
    k = 2.0 * math.sin(alpha) / d
    delta = math.atan(wheelbase * k)
    return max(-max_wheel_angle, min(max_wheel_angle, delta)), k


def update_progress(path: Path, pose: Pose, s_prev: float, reach: float) -> float:
    """Arc length of ``pose`` on ``path`` searched in ``[s_prev - 0.5, s_prev + reach]``.

    Never less than ``s_prev`` — a forward-only vehicle's progress does not run back when its
    reference point swings off a corner.
    """
    s = path.project((pose.x, pose.y), s_min=max(0.0, s_prev - 0.5),
                     s_max=min(path.length, s_prev + max(reach, 0.5)))
    return max(s_prev, s)


class SpeedController:
    """PID on acceleration, mapped to pedal fractions through the pedal calibration.

    ``accel_demand = a_ff + kp e + ki integral(e) + kd de/dt`` with ``e = v_ref - v``; a
    positive demand opens the accelerator (plus the speed-holding feed-forward
    ``throttle_per_speed * v_ref``), a negative one presses the brake; a demand smaller than
    ``coast_band`` presses neither (no pedal chatter). The integral is clamped to
    ``integral_limit`` and frozen while the pedal it would push is saturated.
    """

    def __init__(self, vehicle: VehicleConfig, control: ControlConfig):
        self.v = vehicle
        self.c = control
        self.integral = 0.0
        self._prev_e: float | None = None

    def reset(self) -> None:
        self.integral = 0.0
        self._prev_e = None

    def step(self, v_ref: float, v: float, dt: float, a_ff: float = 0.0) -> tuple[float, float]:
        """Pedal fractions ``(accelerator, brake)`` in ``[0, 1]``."""
        c, veh = self.c, self.v
        e = v_ref - v
        de = 0.0 if self._prev_e is None or dt <= 0 else (e - self._prev_e) / dt
        self._prev_e = e
        trial = self.integral + e * dt * c.speed_ki
        trial = max(-c.integral_limit, min(c.integral_limit, trial))
        demand = a_ff + c.speed_kp * e + trial + c.speed_kd * de
        if demand > c.coast_band or (v_ref > 0 and demand > 0):
            acc = veh.throttle_per_speed * v_ref + demand / veh.throttle_accel
            if not (acc >= c.max_accelerator and e > 0):
                self.integral = trial
            return min(max(acc, 0.0), c.max_accelerator), 0.0
        self.integral = trial
        if demand < -c.coast_band:
            brake = -demand / veh.brake_decel
            return 0.0, min(brake, c.emergency_brake)
        return 0.0, 0.0


@dataclass(frozen=True, slots=True)
class Command:
    accelerator: float      # [0..1]
    brake: float            # [0..1]
    wheel_angle: float      # [rad] road wheels, CCW positive
    v_ref: float            # [m/s] the profile's speed
    progress: float         # [m]
    at_stop: bool           # standing at (or past) the active stop point


class TrackingController:
    """Follow a path at a speed, stopping at ``stop_s`` (hold point or path end).

    Call :meth:`step` every control period with the current pose and measured speed.
    """

    def __init__(self, vehicle: VehicleConfig, control: ControlConfig):
        self.veh = vehicle
        self.c = control
        self.speed = SpeedController(vehicle, control)
        self.path: Path | None = None
        self.progress = 0.0
        self.v_ref = 0.0
        self.wheel_angle = 0.0

    def set_path(self, path: Path, pose: Pose) -> None:
        self.path = path
        self.progress = path.project((pose.x, pose.y), s_max=min(path.length, 1.0))
        self.speed.reset()

    def lookahead(self, v: float) -> float:
        c = self.c
        return min(c.lookahead_max, max(c.lookahead_min, c.lookahead_min + c.lookahead_gain * v))

    def observe(self, pose: Pose, v: float, dt: float) -> float:
        """Update and return the progress [m] without computing a command."""
        assert self.path is not None
        self.progress = update_progress(self.path, pose, self.progress, abs(v) * dt * 4.0 + 0.5)
        return self.progress

    def step(self, pose: Pose, v: float, dt: float, v_cmd: float, stop_s: float) -> Command:
        """One period: ``v_cmd`` the commanded speed [m/s], ``stop_s`` where to be stopped [m]."""
        assert self.path is not None
        veh, c, path = self.veh, self.c, self.path
        self.observe(pose, v, dt)
        ld = self.lookahead(abs(v))
        delta, k = pure_pursuit(pose, lookahead_point(path, self.progress, ld),
                                veh.wheelbase, veh.max_wheel_angle)
        # Distance to the stop point, predicted over the loop's latency (reports are up to one
        # report period old and the actuators lag): brake for where the vehicle will be.
        dist = stop_s - self.progress - max(v, 0.0) * c.latency
        if dist <= c.stop_tolerance:
            # At or past the stop point: brake to a stand, then keep the hold brake on.
            self.v_ref = 0.0
            self.speed.reset()
            if abs(v) < c.stopped_speed:
                return Command(0.0, c.hold_brake, self.wheel_angle, 0.0, self.progress, True)
            # the deceleration that still stops within the tolerance, at least the planned one
            need = max(veh.max_decel, v * v / (2.0 * c.stop_tolerance) if v > 0.3 else 0.0)
            brake = min(c.emergency_brake, max(c.hold_brake, need / veh.brake_decel))
            return Command(0.0, brake, self.wheel_angle, 0.0, self.progress, False)
        # Planned braking at 80 % of max_decel leaves margin for the loop's lag.
        a_dec = 0.8 * veh.max_decel
        v_stop = math.sqrt(2.0 * a_dec * max(dist - c.stop_tolerance * 0.5, 0.0))
        v_curve = math.sqrt(c.lateral_accel / abs(k)) if abs(k) > 1e-6 else math.inf
        target = max(0.0, min(v_cmd, veh.max_speed, v_stop, v_curve))
        # The reference ramps up at max_accel (a smooth start) and down as the profile asks;
        # the feed-forward is the profile's own acceleration (analytic, not differenced: the
        # pose only changes when a report arrives, which would make a differenced one pulse).
        up = self.v_ref + veh.max_accel * dt
        if target >= up:
            v_ref, a_ff = up, veh.max_accel
        elif v_stop <= min(v_cmd, veh.max_speed, v_curve) and v_stop < self.v_ref + 1e-9:
            # v_stop is a function of position: its rate of change is v * dv_stop/ds
            v_ref, a_ff = target, -a_dec * min(1.0, max(v, 0.0) / max(v_stop, 1e-3))
        else:
            v_ref, a_ff = target, 0.0
        self.v_ref = v_ref
        # Creep the last centimetres: never ask for less than a slow crawl before the point.
        if v_ref < 0.15:
            v_ref, a_ff = min(0.15, v_cmd), 0.0
        acc, brake = self.speed.step(v_ref, v, dt, a_ff=a_ff)
        self.wheel_angle = delta
        return Command(acc, brake, delta, v_ref, self.progress, False)
