"""Geometric value types: :class:`Path`, :class:`Footprint`, :class:`Interval`.

Units are SI throughout: metres, seconds, radians.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from .errors import InputError
from . import limits

__all__ = ["Path", "Footprint", "Interval", "as_points", "unbounded_division"]


def unbounded_division():
    """``with unbounded_division():`` around divisions whose infinite results are right: a ray
    parallel to a line or a boundary, a zero or subnormal step that never reaches the next
    cell. Division by zero, 0/0 and overflow (a subnormal divisor) raise no warning there."""
    return np.errstate(divide="ignore", invalid="ignore", over="ignore")


def as_points(value, what: str, *, single: bool = False, copy: bool = False) -> np.ndarray:
    """``value`` as an (N, 2) float array of finite points, or an :class:`~cpad.InputError` that
    names ``what``, the bad shape or the first non-finite row. ``single``: one point (2,)
    is taken as (1, 2); an empty input is (0, 2).

    >>> as_points([1, 2], "goal", single=True).tolist()
    [[1.0, 2.0]]
    >>> as_points([(0, 0), (float("nan"), 1)], "points")
    Traceback (most recent call last):
    ...
    cpad.errors.InputError: points: row 1 is not finite: [nan, 1.0]
    """
    try:
        pts = np.array(value, dtype=float) if copy else np.asarray(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise InputError(f"{what} must be an (N, 2) array of numbers: {e}") from None
    if single and pts.shape == (2,):
        pts = pts[None, :]
    elif pts.size == 0:
        return np.zeros((0, 2))
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InputError(f"{what} must have shape (N, 2), got {pts.shape}")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"{what}: row {i} is not finite: {pts[i].tolist()}")
    return pts


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class Path:
    """A polyline parametrised by arc length ``s`` in ``[0, length]`` [m].

    Consecutive duplicate waypoints are dropped; fewer than two distinct points, any
    non-finite coordinate, a coordinate beyond ``cpad.limits.MAX_COORD`` or more than
    ``cpad.limits.MAX_WAYPOINTS`` waypoints raise :class:`~cpad.InputError` (a ValueError).

    >>> p = Path([(0, 0), (3, 0), (3, 4)])
    >>> p.length
    7.0
    >>> p.point_at(5.0).tolist()
    [3.0, 2.0]
    """

    __slots__ = ("_pts", "_s", "_seg_len", "_dirs", "_s_list", "_headings")

    def __init__(self, waypoints: Iterable[Sequence[float]] | np.ndarray, *, name: str = "path"):
        n = len(waypoints) if hasattr(waypoints, "__len__") else None
        if n is not None and n > limits.MAX_WAYPOINTS:
            raise InputError(f"{name}: {n} waypoints is over the limit of {limits.MAX_WAYPOINTS} "
                             "(cpad.limits.MAX_WAYPOINTS)")
        pts = as_points(waypoints, f"{name}: waypoints", copy=True)
        if len(pts) > limits.MAX_WAYPOINTS:
            raise InputError(f"{name}: {len(pts)} waypoints is over the limit of {limits.MAX_WAYPOINTS} "
                             "(cpad.limits.MAX_WAYPOINTS)")
        far = np.abs(pts) > limits.MAX_COORD
        if far.any():
            i = int(np.flatnonzero(far.any(axis=1))[0])
            raise InputError(f"{name}: waypoint {i} {pts[i].tolist()} is beyond "
                             f"|x|, |y| <= {limits.MAX_COORD:g} m (cpad.limits.MAX_COORD)")
        d = np.diff(pts, axis=0)
        moved = (d[:, 0] != 0.0) | (d[:, 1] != 0.0)
        if not moved.all():   # repeated waypoints dropped
            pts = pts[np.concatenate([[True], moved])]
            d = np.diff(pts, axis=0)
        if len(pts) < 2:
            raise InputError(f"{name}: needs at least two distinct waypoints, got {len(pts)}")
        seg = np.hypot(d[:, 0], d[:, 1])
        self._pts = _readonly(pts)
        self._seg_len = _readonly(seg)
        s = np.empty(len(pts))
        s[0] = 0.0
        np.cumsum(seg, out=s[1:])
        self._s = _readonly(s)
        self._dirs = _readonly(d / seg[:, None])
        self._s_list = self._s.tolist()
        self._headings = np.arctan2(self._dirs[:, 1], self._dirs[:, 0]).tolist()

    # -- basic properties -------------------------------------------------------------
    @property
    def points(self) -> np.ndarray:
        """Waypoints, read-only (N, 2) [m]."""
        return self._pts

    @property
    def s(self) -> np.ndarray:
        """Arc length at each waypoint, read-only (N,) [m]."""
        return self._s

    @property
    def length(self) -> float:
        return float(self._s[-1])

    @property
    def start(self) -> np.ndarray:
        return self._pts[0]

    @property
    def goal(self) -> np.ndarray:
        return self._pts[-1]

    def __len__(self) -> int:
        return len(self._pts)

    def as_array(self) -> np.ndarray:
        return self._pts.copy()

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Path) and np.array_equal(self._pts, other._pts)

    def __hash__(self) -> int:
        return hash(self._pts.tobytes())

    def __repr__(self) -> str:
        return f"Path({len(self._pts)} points, length={self.length:.3f} m)"

    # -- queries ------------------------------------------------------------------------
    def _segment(self, s: np.ndarray) -> np.ndarray:
        i = np.searchsorted(self._s, s, side="right") - 1
        return np.clip(i, 0, len(self._seg_len) - 1)

    def _scalar_segment(self, s: float) -> tuple[int, float]:
        """Segment index and clamped arc length for one float (no numpy overhead)."""
        L = self._s[-1]
        s = 0.0 if s < 0.0 else (L if s > L else s)
        i = bisect.bisect_right(self._s_list, s) - 1
        return (0 if i < 0 else min(i, len(self._seg_len) - 1)), s

    def point_at(self, s: float | np.ndarray) -> np.ndarray:
        """Point(s) at arc length ``s`` (clamped to ``[0, length]``): (2,) or (M, 2) [m]."""
        if isinstance(s, (float, int)):
            i, s = self._scalar_segment(float(s))
            return self._pts[i] + self._dirs[i] * (s - self._s_list[i])
        sa = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        i = self._segment(sa)
        p = self._pts[i] + self._dirs[i] * (sa - self._s[i])[..., None]
        return p

    def heading_at(self, s: float | np.ndarray) -> np.ndarray | float:
        """Heading [rad] (atan2 of the travel direction) at arc length ``s``."""
        if isinstance(s, (float, int)):
            i, _ = self._scalar_segment(float(s))
            return self._headings[i]
        sa = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        d = self._dirs[self._segment(sa)]
        h = np.arctan2(d[..., 1], d[..., 0])
        return float(h) if np.ndim(h) == 0 else h

    def project(self, point: Sequence[float], *, s_min: float = 0.0, s_max: float | None = None) -> float:
        """Arc length of the closest point of the path to ``point``, searched in ``[s_min, s_max]``."""
        q = np.asarray(point, dtype=float)
        s_max = self.length if s_max is None else s_max
        a = self._pts[:-1]
        t = np.einsum("ij,ij->i", q - a, self._dirs)
        t = np.clip(t, 0.0, self._seg_len)
        s = np.clip(self._s[:-1] + t, s_min, s_max)
        foot = self.point_at(s)
        k = int(np.argmin(np.hypot(*(foot - q).T)))
        return float(s[k])

    def resample(self, step: float) -> "Path":
        """A path through points at most ``step`` apart, keeping every original vertex."""
        if not (step > 0 and math.isfinite(step)):
            raise InputError(f"step must be a positive finite number, got {step}")
        out = [self._pts[:1]]
        for i, L in enumerate(self._seg_len):
            n = max(1, int(math.ceil(L / step)))
            t = np.arange(1, n + 1) / n
            out.append(self._pts[i] + np.outer(t, self._pts[i + 1] - self._pts[i]))
        return Path(np.vstack(out))

    def sample(self, step: float) -> tuple[np.ndarray, np.ndarray]:
        """Arc lengths and points every ``step`` metres, both ends included."""
        n = max(1, int(math.ceil(self.length / step)))
        s = np.linspace(0.0, self.length, n + 1)
        return s, self.point_at(s)

    def slice(self, s0: float, s1: float) -> "Path":
        """The part of the path between arc lengths ``s0 < s1``."""
        s0, s1 = max(0.0, s0), min(self.length, s1)
        if not s1 > s0:
            raise InputError(f"empty slice [{s0}, {s1}] of a path of length {self.length}")
        inner = self._pts[(self._s > s0) & (self._s < s1)]
        return Path(np.vstack([self.point_at(s0), inner, self.point_at(s1)]))

    def rounded(self, radius: float, *, step: float = 0.2) -> "Path":
        """The path with every corner replaced by a circular arc of ``radius`` [m] tangent to
        both segments (smaller where a segment is too short), so that a car-like vehicle with
        that turning radius can follow it. Arcs are sampled every ``step`` metres."""
        if not (radius >= 0 and math.isfinite(radius)):
            raise InputError(f"radius must be a non-negative finite number, got {radius}")
        if radius == 0 or len(self._pts) < 3:
            return self
        out = [self._pts[0]]
        n = len(self._pts)
        for i in range(1, n - 1):
            d_in, d_out = self._dirs[i - 1], self._dirs[i]
            cross = d_in[0] * d_out[1] - d_in[1] * d_out[0]
            turn = math.atan2(cross, float(d_in @ d_out))  # signed turn angle
            if abs(turn) < 1e-6:
                out.append(self._pts[i])
                continue
            # the tangent length may use at most half of each adjacent segment
            half = 0.5 * min(self._seg_len[i - 1], self._seg_len[i])
            t = min(radius * math.tan(abs(turn) / 2), half)
            r = t / math.tan(abs(turn) / 2)
            a = self._pts[i] - d_in * t
            normal = np.array([-d_in[1], d_in[0]]) * math.copysign(1.0, turn)
            centre = a + normal * r
            k = max(2, int(math.ceil(abs(turn) * r / step)) + 1)
            phi0 = math.atan2(a[1] - centre[1], a[0] - centre[0])
            phis = phi0 + np.linspace(0.0, turn, k)
            out.extend(centre + r * np.stack([np.cos(phis), np.sin(phis)], axis=1))
        out.append(self._pts[-1])
        return Path(np.vstack(out))

    def reversed(self) -> "Path":
        return Path(self._pts[::-1])

    def to_list(self) -> list[list[float]]:
        return self._pts.tolist()


@dataclass(frozen=True, slots=True)
class Footprint:
    """A robot's footprint: a disc of ``radius`` [m], or a polygon (robot frame, x forward)
    bounded by a disc whose radius is used for conflicts."""

    radius: float
    polygon: tuple[tuple[float, float], ...] | None = None

    def __post_init__(self) -> None:
        r = self.radius
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r <= 0:
            raise InputError(f"footprint radius must be a positive finite number [m], got {r!r}")
        if self.polygon is not None:
            poly = tuple((float(x), float(y)) for x, y in self.polygon)
            if len(poly) < 3 or not all(math.isfinite(c) for p in poly for c in p):
                raise InputError(f"footprint polygon needs 3+ finite vertices, got {self.polygon!r}")
            reach = max(math.hypot(x, y) for x, y in poly)
            if reach > r + 1e-9:
                raise InputError(
                    f"footprint polygon reaches {reach:.3f} m from the centre, beyond radius {r}")
            object.__setattr__(self, "polygon", poly)

    @classmethod
    def from_polygon(cls, polygon: Sequence[Sequence[float]]) -> "Footprint":
        """The polygon with its bounding disc (centred on the robot's reference point)."""
        reach = max(math.hypot(float(x), float(y)) for x, y in polygon)
        return cls(reach, tuple((float(x), float(y)) for x, y in polygon))


@dataclass(frozen=True, slots=True)
class Interval:
    """A closed arc-length interval ``[lo, hi]`` on a path [m]."""

    lo: float
    hi: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lo) and math.isfinite(self.hi)) or self.hi < self.lo:
            raise InputError(f"invalid interval [{self.lo}, {self.hi}]")

    @property
    def length(self) -> float:
        return self.hi - self.lo

    def contains(self, s: float) -> bool:
        return self.lo <= s <= self.hi

    def overlaps(self, other: "Interval") -> bool:
        return self.lo <= other.hi and other.lo <= self.hi

    def hull(self, other: "Interval") -> "Interval":
        return Interval(min(self.lo, other.lo), max(self.hi, other.hi))
