"""A planar lidar: one pymunk segment query per beam.

The sensor sees static obstacles, other robots and people (not its own body). A beam with no
return reads exactly ``max_range``; returns get Gaussian range noise and are clipped to
``[min_range, max_range)``. Scans are taken every ``period`` seconds (rounded to whole world
steps) so a large team can afford them; robots are staggered over the steps of a period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .frames import LidarScan

__all__ = ["LidarSpec", "LidarScan", "beam_angles"]


@dataclass(frozen=True, slots=True)
class LidarSpec:
    """A 2D lidar's parameters.

    ``beams`` rays spread over ``fov`` [rad] centred on the heading (``fov >= 2*pi``: a full
    circle without a duplicated end beam), ``max_range`` / ``min_range`` [m], ``noise`` the
    standard deviation of range noise [m], ``period`` time between scans [s] and ``offset`` the
    sensor's position ahead of the robot's reference point [m].
    """

    beams: int = 181
    fov: float = math.radians(270.0)   # [rad]
    max_range: float = 12.0            # [m]
    min_range: float = 0.05            # [m]
    noise: float = 0.01                # [m] standard deviation
    period: float = 0.2                # [s]
    offset: float = 0.0                # [m] along the robot's x axis

    def __post_init__(self) -> None:
        if isinstance(self.beams, bool) or not isinstance(self.beams, int) or self.beams < 1:
            raise ValueError(f"lidar beams must be a positive integer, got {self.beams!r}")
        for name in ("fov", "max_range", "period"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"lidar {name} must be a positive finite number, got {v!r}")
        for name in ("min_range", "noise", "offset"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"lidar {name} must be a non-negative finite number, got {v!r}")
        if self.min_range >= self.max_range:
            raise ValueError(f"lidar min_range {self.min_range} must be below max_range {self.max_range}")

    @classmethod
    def from_dict(cls, d: dict) -> "LidarSpec":
        """From a scenario table; ``fov`` may be given in degrees as ``fov_deg``."""
        d = dict(d)
        if "fov_deg" in d:
            d["fov"] = math.radians(float(d.pop("fov_deg")))
        unknown = set(d) - set(cls.__slots__)
        if unknown:
            raise ValueError(f"unknown lidar keys {sorted(unknown)}; known: {sorted(cls.__slots__)}")
        return cls(**d)


def beam_angles(spec: LidarSpec) -> np.ndarray:
    """Beam bearings relative to the heading [rad], read-only."""
    if spec.beams == 1:
        a = np.zeros(1)
    elif spec.fov >= 2.0 * math.pi - 1e-9:
        a = -math.pi + np.arange(spec.beams) * (2.0 * math.pi / spec.beams)
    else:
        a = np.linspace(-0.5 * spec.fov, 0.5 * spec.fov, spec.beams)
    a.setflags(write=False)
    return a


class Lidar:
    """A mounted lidar: takes scans in a pymunk space (used by :class:`sim2d.world.World`)."""

    __slots__ = ("spec", "angles", "_cos", "_sin", "_filter", "_rng", "latest", "phase", "every")

    def __init__(self, spec: LidarSpec, shape_filter, rng: np.random.Generator, *, every: int,
                 phase: int):
        self.spec = spec
        self.angles = beam_angles(spec)
        self._cos = np.cos(self.angles).tolist()
        self._sin = np.sin(self.angles).tolist()
        self._filter = shape_filter
        self._rng = rng
        self.latest: LidarScan | None = None
        self.every = every
        self.phase = phase

    def scan(self, space, robot, t: float, x: float, y: float, yaw: float) -> LidarScan:
        spec = self.spec
        c, s = math.cos(yaw), math.sin(yaw)
        ox, oy = x + spec.offset * c, y + spec.offset * s
        R = spec.max_range
        query = space.segment_query_first
        flt = self._filter
        out = [R] * spec.beams
        for i, (ca, sa) in enumerate(zip(self._cos, self._sin)):
            dx = (c * ca - s * sa) * R
            dy = (s * ca + c * sa) * R
            hit = query((ox, oy), (ox + dx, oy + dy), 0.0, flt)
            if hit is not None:
                out[i] = hit.alpha * R
        r = np.array(out)
        hit = r < R
        if spec.noise > 0.0 and hit.any():
            r[hit] += self._rng.normal(0.0, spec.noise, int(hit.sum()))
            # a noisy return stays a return: never at or beyond max_range
            r[hit] = np.clip(r[hit], spec.min_range, math.nextafter(R, 0.0))
        elif hit.any():
            r[hit] = np.maximum(r[hit], spec.min_range)
        r.setflags(write=False)
        self.latest = LidarScan(robot, t, (ox, oy, yaw), self.angles, r, R)
        return self.latest
