"""Sensing in the simulator: lidar scans into occupancy grids, moving obstacles out as
observation batches for motion structure (and anything else that listens).

Attach to a :class:`sim2d.runner.Run` with ``Sensing.attach(run, ...)``; it runs as a hook every
step, after the runtime's decisions and before the world steps.
"""

from __future__ import annotations

from typing import Callable, Hashable, Iterable, Sequence

import numpy as np

from cpad.types import Observation

__all__ = ["Sensing", "beams_on_people"]


def beams_on_people(scan, people, tolerance: float = 0.08, *, static=None) -> np.ndarray:
    """Ground truth for a scan: which beams ended on a person (within ``tolerance`` [m] of a
    person's disc). ``people`` are the world's :class:`~sim2d.frames.PersonFrame` s.

    ``static``: the world's static part (:meth:`sim2d.world.World.static`, or a sequence of
    obstacle polygons). When given, a beam counts only if it ended more than ``tolerance`` in
    front of the static world along it: people pass through obstacles in the simulator, and a
    return from an obstacle's face next to a person inside it (or from a sliver of that person
    within ``tolerance`` of the face) is the obstacle's, not a person's.
    """
    r = np.asarray(scan.ranges, dtype=float)
    hit = r < scan.max_range
    out = np.zeros(len(r), dtype=bool)
    if not people or not hit.any():
        return out
    x, y, yaw = scan.pose
    a = np.asarray(scan.angles, dtype=float) + yaw
    pts = np.column_stack([x + r * np.cos(a), y + r * np.sin(a)])
    c = np.array([(p.x, p.y) for p in people])
    rad = np.array([p.radius for p in people])
    d = np.hypot(pts[:, None, 0] - c[None, :, 0], pts[:, None, 1] - c[None, :, 1]) - rad[None, :]
    out = hit & (d.min(axis=1) <= tolerance)
    if static is not None and out.any():
        out[out] = _static_ranges((x, y), a[out], static) > r[out] + tolerance
    return out


def _static_ranges(origin, bearings: np.ndarray, static) -> np.ndarray:
    """Range [m] along each world bearing from ``origin`` to the first obstacle side (inf: none)."""
    from occupancy.testing import ray_segment_ranges

    polys = getattr(static, "obstacles", static)
    segs = [(*p[i], *p[(i + 1) % len(p)]) for p in polys for i in range(len(p))]
    if not segs:
        return np.full(len(bearings), np.inf)
    dirs = np.column_stack([np.cos(bearings), np.sin(bearings)])
    return ray_segment_ranges(origin, dirs, np.array(segs, dtype=float)).min(axis=1)


class Sensing:
    """One shared occupancy grid fed by the lidars of ``robots`` (default: every robot with a
    lidar). Each new scan's moving objects become an observation batch, passed to every
    listener (``listen(fn)``; ``fn(batch)``) and kept in ``batches``."""

    def __init__(self, world, *, resolution: float = 0.1, robots: Iterable[Hashable] | None = None,
                 shared: bool = True):
        from occupancy import GridSpec
        from occupancy.mapper import Mapper

        xmin, ymin, xmax, ymax = world.static().bounds
        self.world = world
        self.mapper = Mapper(GridSpec.from_bounds(xmin, ymin, xmax, ymax, resolution), shared=shared)
        self.robots = None if robots is None else set(robots)
        self.batches: list[list[Observation]] = []
        self.scans = 0
        self._listeners: list[Callable[[list[Observation]], None]] = []

    @classmethod
    def attach(cls, run, **kw) -> "Sensing":
        s = cls(run.world, **kw)
        run.hooks.append(s)
        run.sensing = s
        return s

    def listen(self, fn: Callable[[Sequence[Observation]], None]) -> None:
        self._listeners.append(fn)

    @property
    def grid(self):
        return self.mapper.grid(next(iter(self.robots)) if self.robots else None)

    def __call__(self, run=None) -> None:
        world = self.world
        scans = world.new_scans()
        if not scans:
            return
        team = [(v.pose().x, v.pose().y, v.footprint_radius) for v in world.robots.values()]
        for scan in scans:
            if self.robots is not None and scan.robot not in self.robots:
                continue
            mates = [m for rid, m in zip(world.robots, team) if rid != scan.robot]
            batch = self.mapper.insert(scan.robot, scan, teammates=mates)
            self.scans += 1
            self.batches.append(batch)
            for fn in self._listeners:
                fn(batch)
