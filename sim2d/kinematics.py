"""Vehicle kinematics and path following, in plain Python (no numpy in the per-step loop).

- :class:`BicycleModel`: car-like steering, curvature bounded by the minimum turning radius,
  optional steering-rate limit; :class:`DiffDriveModel`: turns on the spot, yaw-rate limit.
- :class:`TrackedPath`: a polyline prepared for fast per-step queries (local projection, point
  at arc length) and a speed profile that slows down for curvature and stops at the end.
- :class:`PathFollower`: pure pursuit with a speed-scaled lookahead and a speed controller that
  respects acceleration and deceleration limits and stops exactly at a stop point.

The stop profile is exact for the discrete controller: :func:`stop_speed` is the highest speed
from which braking by ``d*dt`` per step (step ``dt``, deceleration ``d``) covers at most the
remaining distance (about ``sqrt(2*d*r)`` far from the stop, ``r/dt`` in the last step).
Following it never needs more than ``d`` and never passes the stop point.

Reference: R. C. Coulter, "Implementation of the Pure Pursuit Path Tracking Algorithm",
CMU-RI-TR-92-01 (1992) — curvature ``2 sin(alpha) / L_d`` towards a point ``L_d`` ahead.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

from cpad.geometry import Path

__all__ = [
    "BicycleModel", "DiffDriveModel", "TrackedPath", "PathFollower", "FollowerParams",
    "stop_speed", "wrap_angle",
]

_TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """``a`` wrapped to ``[-pi, pi)`` [rad]."""
    return (a + math.pi) % _TWO_PI - math.pi


def stop_speed(remaining: float, decel: float, dt: float) -> float:
    """Highest speed [m/s] from which the discrete controller (step ``dt`` [s], braking
    ``decel`` [m/s^2]) stops within ``remaining`` [m]; 0 when ``remaining <= 0``."""
    if remaining <= 0.0:
        return 0.0
    # braking from v covers dt * sum_k max(v - k*a, 0) with a = decel*dt; with n full
    # decrements that is dt * ((n+1) v - a n (n+1) / 2). Invert it for the largest v.
    a = decel * dt
    q = remaining / dt
    n = int((math.sqrt(1.0 + 8.0 * q / a) - 1.0) * 0.5)
    # guard the integer part against rounding at the breakpoints
    while n > 0 and a * n * (n + 1) * 0.5 > q:
        n -= 1
    while a * (n + 1) * (n + 2) * 0.5 <= q:
        n += 1
    return q / (n + 1) + 0.5 * a * n


def _check_positive(name: str, v: float, *, allow_inf: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{name} must be a number, got {v!r}")
    v = float(v)
    if not (v > 0.0) or (math.isinf(v) and not allow_inf) or math.isnan(v):
        raise ValueError(f"{name} must be positive{'' if allow_inf else ' and finite'}, got {v!r}")
    return v


@dataclass(frozen=True, slots=True)
class BicycleModel:
    """Car-like (Ackermann) kinematics about the rear axle.

    Curvature ``kappa = tan(delta) / wheelbase`` with ``|kappa| <= 1 / min_turning_radius``;
    ``max_steer_rate`` [rad/s] limits how fast the steering angle ``delta`` can change
    (``inf``: instantaneous).
    """

    wheelbase: float = 1.5            # [m]
    min_turning_radius: float = 3.0   # [m]
    max_steer_rate: float = math.inf  # [rad/s]

    def __post_init__(self) -> None:
        _check_positive("wheelbase", self.wheelbase)
        _check_positive("min_turning_radius", self.min_turning_radius)
        _check_positive("max_steer_rate", self.max_steer_rate, allow_inf=True)

    @property
    def kind(self) -> str:
        return "bicycle"

    @property
    def max_curvature(self) -> float:
        return 1.0 / self.min_turning_radius  # [1/m]

    @property
    def max_steer(self) -> float:
        return math.atan(self.wheelbase / self.min_turning_radius)  # [rad]

    def command(self, v: float, kappa: float, steer: float, dt: float) -> tuple[float, float, float]:
        """Speed, yaw rate [rad/s] and new steering angle for a wanted curvature ``kappa``."""
        kmax = 1.0 / self.min_turning_radius
        kappa = kmax if kappa > kmax else (-kmax if kappa < -kmax else kappa)
        want = math.atan(self.wheelbase * kappa)
        if self.max_steer_rate != math.inf:
            dmax = self.max_steer_rate * dt
            want = steer + max(-dmax, min(dmax, want - steer))
        return v, v * math.tan(want) / self.wheelbase, want


@dataclass(frozen=True, slots=True)
class DiffDriveModel:
    """Differential drive: any curvature, yaw rate bounded by ``max_yaw_rate`` [rad/s]; turns on
    the spot when the heading error exceeds ``turn_in_place`` [rad]."""

    max_yaw_rate: float = 1.5         # [rad/s]
    turn_in_place: float = math.radians(60.0)  # [rad]

    def __post_init__(self) -> None:
        _check_positive("max_yaw_rate", self.max_yaw_rate)
        _check_positive("turn_in_place", self.turn_in_place)

    @property
    def kind(self) -> str:
        return "diff"

    @property
    def max_curvature(self) -> float:
        return math.inf

    @property
    def min_turning_radius(self) -> float:
        return 0.0

    def command(self, v: float, kappa: float, steer: float, dt: float) -> tuple[float, float, float]:
        w = v * kappa
        wmax = self.max_yaw_rate
        if w > wmax or w < -wmax:
            # keep the curvature, give up speed: the path is what matters
            w = math.copysign(wmax, w)
            v = wmax / abs(kappa)
        return v, w, 0.0


class TrackedPath:
    """A :class:`cpad.geometry.Path` prepared for per-step queries in plain Python.

    ``speed_cap(s)`` is the highest speed [m/s] at arc length ``s`` that still allows slowing
    for every corner ahead (lateral acceleration ``max_lat_accel``) and stopping at the end,
    with deceleration ``decel``. Vertex curvature is estimated as turn angle over the shorter
    of the neighbouring segments' mean length and ``2 * corner_scale`` (a lookahead-sized
    chord: pure pursuit cuts a sharp corner over about that distance).
    """

    __slots__ = ("path", "length", "_x", "_y", "_s", "_ux", "_uy", "_len", "_n", "_cap_v",
                 "_corner", "decel", "corner_scale")

    def __init__(self, path: Path, *, decel: float, max_lat_accel: float, corner_scale: float = 1.0):
        self.path = path
        pts = path.points
        self._x = pts[:, 0].tolist()
        self._y = pts[:, 1].tolist()
        self._s = path.s.tolist()
        n = len(self._x) - 1
        self._n = n
        self._len = [self._s[i + 1] - self._s[i] for i in range(n)]
        self._ux = [(self._x[i + 1] - self._x[i]) / self._len[i] for i in range(n)]
        self._uy = [(self._y[i + 1] - self._y[i]) / self._len[i] for i in range(n)]
        self.length = self._s[-1]
        self.decel = decel
        self.corner_scale = corner_scale
        # curvature speed cap at each vertex (inf where straight), then a backward pass so that
        # each vertex's cap is reachable by braking at `decel` from the previous one.
        corner = [math.inf] * (n + 1)
        for i in range(1, n):
            h0 = math.atan2(self._uy[i - 1], self._ux[i - 1])
            h1 = math.atan2(self._uy[i], self._ux[i])
            turn = abs(wrap_angle(h1 - h0))
            if turn > 1e-6:
                chord = min(0.5 * (self._len[i - 1] + self._len[i]), 2.0 * corner_scale)
                corner[i] = math.sqrt(max_lat_accel * chord / turn)
        self._corner = corner
        cap = corner[:]
        cap[n] = 0.0
        for i in range(n - 1, -1, -1):
            cap[i] = min(cap[i], math.sqrt(cap[i + 1] ** 2 + 2.0 * decel * self._len[i]))
        self._cap_v = cap

    def segment(self, s: float) -> int:
        i = bisect_right(self._s, s) - 1
        return 0 if i < 0 else (self._n - 1 if i >= self._n else i)

    def point_at(self, s: float) -> tuple[float, float]:
        if s <= 0.0:
            return self._x[0], self._y[0]
        if s >= self.length:
            return self._x[-1], self._y[-1]
        i = self.segment(s)
        d = s - self._s[i]
        return self._x[i] + self._ux[i] * d, self._y[i] + self._uy[i] * d

    def heading_at(self, s: float) -> float:
        i = self.segment(min(max(s, 0.0), self.length))
        return math.atan2(self._uy[i], self._ux[i])

    def project(self, x: float, y: float, s_lo: float, s_hi: float) -> tuple[float, float]:
        """Arc length in ``[s_lo, s_hi]`` of the point of the path nearest to ``(x, y)``, and
        the squared distance to it. Only the segments that overlap the window are searched, so
        a self-crossing path is never projected onto its other branch."""
        s_lo = max(0.0, s_lo)
        s_hi = min(self.length, s_hi)
        i0 = self.segment(s_lo)
        i1 = self.segment(s_hi)
        best_s, best_d = s_lo, math.inf
        xs, ys, ss, ux, uy, ln = self._x, self._y, self._s, self._ux, self._uy, self._len
        for i in range(i0, i1 + 1):
            dx = x - xs[i]
            dy = y - ys[i]
            t = dx * ux[i] + dy * uy[i]
            t = 0.0 if t < 0.0 else (ln[i] if t > ln[i] else t)
            s = ss[i] + t
            if s < s_lo:
                s, t = s_lo, s_lo - ss[i]
            elif s > s_hi:
                s, t = s_hi, s_hi - ss[i]
            ex = dx - ux[i] * t
            ey = dy - uy[i] * t
            d = ex * ex + ey * ey
            if d < best_d:
                best_s, best_d = s, d
        return best_s, best_d

    def project_global(self, x: float, y: float, slack: float = 0.25) -> float:
        """The smallest arc length whose distance to ``(x, y)`` is within ``slack`` [m] of the
        global minimum: the start of a self-crossing path wins over its later branch."""
        d2 = []
        for i in range(self._n):
            s, d = self.project(x, y, self._s[i], self._s[i + 1])
            d2.append((s, d))
        dmin = math.sqrt(min(d for _, d in d2))
        lim = (dmin + slack) ** 2
        return min(s for s, d in d2 if d <= lim)

    def speed_cap(self, s: float) -> float:
        """Curvature-and-end speed cap at arc length ``s`` [m/s] (see class doc)."""
        if s >= self.length:
            return 0.0
        i = self.segment(s)
        v = math.sqrt(self._cap_v[i + 1] ** 2 + 2.0 * self.decel * (self._s[i + 1] - s))
        # still within a corner just passed
        if s - self._s[i] < self.corner_scale:
            c = self._corner[i]
            if c < v:
                v = c
        return v


@dataclass(frozen=True, slots=True)
class FollowerParams:
    """Pure-pursuit and speed-control knobs.

    Lookahead ``L_d = clamp(lookahead_min + lookahead_gain * v, lookahead_min, lookahead_max)``
    [m]; ``max_lat_accel`` [m/s^2] sets corner speeds; ``arrive_tolerance`` [m] is how close to
    the end of the path counts as arrived once stopped.
    """

    lookahead_min: float = 0.8    # [m]
    lookahead_gain: float = 0.7   # [s]
    lookahead_max: float = 5.0    # [m]
    max_lat_accel: float = 1.0    # [m/s^2]
    arrive_tolerance: float = 0.1  # [m]
    progress_window: float = 1.5  # [m] beyond the distance of one step, for the local projection

    def __post_init__(self) -> None:
        for name in ("lookahead_min", "lookahead_max", "max_lat_accel", "arrive_tolerance",
                     "progress_window"):
            _check_positive(name, getattr(self, name))
        if not (self.lookahead_gain >= 0 and math.isfinite(self.lookahead_gain)):
            raise ValueError(f"lookahead_gain must be >= 0 and finite, got {self.lookahead_gain!r}")
        if self.lookahead_max < self.lookahead_min:
            raise ValueError(f"lookahead_max {self.lookahead_max} < lookahead_min {self.lookahead_min}")


class PathFollower:
    """Pure pursuit plus a speed controller over one :class:`TrackedPath`.

    Call :meth:`update_progress` after the vehicle moved, then :meth:`command` to get the next
    speed and yaw rate. ``progress`` never decreases: it is the projection of the vehicle onto
    the path within a window just ahead of the previous progress.
    """

    __slots__ = ("track", "params", "model", "max_speed", "max_accel", "max_decel", "progress",
                 "lateral_error", "_turning")

    def __init__(self, track: TrackedPath, model: BicycleModel | DiffDriveModel,
                 params: FollowerParams, *, max_speed: float, max_accel: float, max_decel: float,
                 x: float, y: float):
        self.track = track
        self.params = params
        self.model = model
        self.max_speed = max_speed
        self.max_accel = max_accel
        self.max_decel = max_decel
        self.progress = track.project_global(x, y)
        self.lateral_error = 0.0
        self._turning = False

    def update_progress(self, x: float, y: float, step_distance: float) -> float:
        s = self.progress
        s_new, d2 = self.track.project(x, y, s, s + step_distance + self.params.progress_window)
        self.lateral_error = math.sqrt(d2)
        if s_new > s:
            self.progress = s_new
        return self.progress

    def remaining(self) -> float:
        return self.track.length - self.progress

    def command(self, x: float, y: float, yaw: float, v: float, steer: float, dt: float,
                v_req: float, stop_s: float | None) -> tuple[float, float, float]:
        """Next (speed [m/s], yaw rate [rad/s], steering angle [rad]).

        ``v_req`` is the wanted cruise speed; ``stop_s`` an arc length not to pass (a hold
        point; the path's end always is one). ``stop_s < progress`` brakes at once.
        """
        p = self.params
        track = self.track
        s = self.progress
        # speed target: cruise, corners and end, stop point
        target = v_req if v_req < self.max_speed else self.max_speed
        cap = track.speed_cap(s)
        if cap < target:
            target = cap
        end = track.length
        if stop_s is not None and stop_s < end:
            end = stop_s
        vs = stop_speed(end - s, self.max_decel, dt)
        if vs < target:
            target = vs
        # pure pursuit towards the point L_d ahead along the path
        ld = p.lookahead_min + p.lookahead_gain * v
        if ld > p.lookahead_max:
            ld = p.lookahead_max
        tx, ty = track.point_at(s + ld)
        dx, dy = tx - x, ty - y
        dist = math.hypot(dx, dy)
        if dist < 1e-6:
            alpha, kappa = 0.0, 0.0
        else:
            alpha = wrap_angle(math.atan2(dy, dx) - yaw)
            kappa = 2.0 * math.sin(alpha) / max(dist, 1e-3)
        if isinstance(self.model, DiffDriveModel):
            # turn on the spot when far off heading (hysteresis: resume below half the limit)
            lim = self.model.turn_in_place
            if abs(alpha) > lim or (self._turning and abs(alpha) > 0.5 * lim):
                self._turning = True
            else:
                self._turning = False
            if self._turning and target > 0.0:
                v_new = max(0.0, v - self.max_decel * dt)
                if v_new <= 1e-9:
                    w = max(-self.model.max_yaw_rate,
                            min(self.model.max_yaw_rate, 2.0 * alpha / max(dt, 0.2)))
                    return 0.0, w, 0.0
                v_new, w, _ = self.model.command(v_new, kappa, steer, dt)
                return v_new, w, 0.0
        # rate limits (the stop profile is built to need at most max_decel)
        v_new = target
        if v_new > v + self.max_accel * dt:
            v_new = v + self.max_accel * dt
        elif v_new < v - self.max_decel * dt:
            v_new = v - self.max_decel * dt
        if v_new < 1e-9:
            v_new = 0.0
        return self.model.command(v_new, kappa, steer, dt)
