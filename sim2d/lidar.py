"""A planar lidar: vectorised ray casting against the world's edges and discs (numpy), with
one pymunk segment query per beam as the reference implementation.

The sensor sees static obstacles, other robots and people (not its own body). A beam with no
return reads exactly ``max_range``; returns get Gaussian range noise and are clipped to
``[min_range, max_range)``. Scans are taken every ``period`` seconds (rounded to whole world
steps) so a large team can afford them; robots are staggered over the steps of a period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cpad.geometry import unbounded_division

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


def cast_rays(origins: np.ndarray, angles: np.ndarray, max_range: np.ndarray, edges: np.ndarray,
              edge_owner: np.ndarray, circles: np.ndarray, circle_owner: np.ndarray,
              sensor_owner: np.ndarray) -> np.ndarray:
    """Ranges of ``L`` sensors at once [m], (B, L): beam ``b`` of sensor ``l`` starts at
    ``origins[l]`` with world bearing ``angles[b, l]`` and reads ``max_range[l]`` without a return.

    ``edges`` (E, 4) ``x0 y0 x1 y1`` are sides of closed outlines with the outside on their
    right (counter-clockwise); sides facing away from a sensor are skipped. ``circles`` (C, 3)
    ``x y r``. A sensor ignores the edges and circles whose owner equals its ``sensor_owner``
    (its own body). All (sensor, edge) and (sensor, circle) pairs within reach are cast in a
    few whole-array operations, which is what makes a team of lidars affordable in Python.
    """
    B, L = angles.shape
    ox, oy = origins[:, 0:1], origins[:, 1:2]          # (L, 1)
    R = max_range[:, None]
    best = np.full((B, L), np.inf)
    cos_a, sin_a = np.cos(angles), np.sin(angles)
    if len(edges):
        px = edges[None, :, 0] - ox                     # (L, E)
        py = edges[None, :, 1] - oy
        qx = (edges[:, 2] - edges[:, 0])[None, :]
        qy = (edges[:, 3] - edges[:, 1])[None, :]
        keep = ((px * qy - py * qx) <= 0.0) & (np.minimum(px, px + qx) <= R) & (
            np.maximum(px, px + qx) >= -R) & (np.minimum(py, py + qy) <= R) & (
            np.maximum(py, py + qy) >= -R) & (edge_owner[None, :] != sensor_owner[:, None])
        lj, ei = np.nonzero(keep)                       # sorted by sensor
        if len(lj):
            DX, DY = cos_a[:, lj], sin_a[:, lj]         # (B, P)
            PX, PY = px[lj, ei], py[lj, ei]
            QX, QY = qx[0, ei], qy[0, ei]
            with unbounded_division():
                inv = 1.0 / (DX * QY - DY * QX)
                r = (PX * QY - PY * QX) * inv
                u = (PX * DY - PY * DX) * inv
            r[~((r >= 0.0) & (u >= 0.0) & (u <= 1.0))] = np.inf
            _min_into(best, r, lj)
    if len(circles):
        wx = circles[None, :, 0] - ox                   # (L, C)
        wy = circles[None, :, 1] - oy
        cr = circles[None, :, 2]
        keep = (wx * wx + wy * wy <= (R + cr) ** 2) & (circle_owner[None, :] != sensor_owner[:, None])
        lj, ci = np.nonzero(keep)
        if len(lj):
            WX, WY, CR = wx[lj, ci], wy[lj, ci], cr[0, ci]
            b = cos_a[:, lj] * WX + sin_a[:, lj] * WY   # (B, P)
            disc = b * b - (WX * WX + WY * WY - CR * CR)
            with np.errstate(invalid="ignore"):
                r = b - np.sqrt(disc)
            r[~((disc >= 0.0) & (r >= 0.0))] = np.inf
            _min_into(best, r, lj)
    return np.minimum(best, max_range[None, :])


def _min_into(best: np.ndarray, r: np.ndarray, lj: np.ndarray) -> None:
    """best[:, l] = min(best[:, l], min of r's columns whose sensor is l); lj sorted."""
    starts = np.flatnonzero(np.concatenate(([True], lj[1:] != lj[:-1])))
    cols = lj[starts]
    best[:, cols] = np.minimum(best[:, cols], np.minimum.reduceat(r, starts, axis=1))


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

    def origin(self, x: float, y: float, yaw: float) -> tuple[float, float]:
        off = self.spec.offset
        return x + off * math.cos(yaw), y + off * math.sin(yaw)

    def scan_pymunk(self, space, robot, t: float, x: float, y: float, yaw: float) -> LidarScan:
        """One pymunk segment query per beam (the reference; slower than :meth:`scan`)."""
        spec = self.spec
        c, s = math.cos(yaw), math.sin(yaw)
        ox, oy = self.origin(x, y, yaw)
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
        return self.finish(robot, t, ox, oy, yaw, np.array(out))

    def finish(self, robot, t, ox, oy, yaw, r: np.ndarray) -> LidarScan:
        """Noise and bookkeeping on raw ranges ``r`` [m]; stores and returns the scan."""
        spec = self.spec
        R = spec.max_range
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
