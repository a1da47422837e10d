"""Wiring scans from several robots into grids: one shared grid, or one per robot.

sim2d's lidar gives, per robot and step, ``(t, pose, angles, ranges, max_range)``; the mapper
routes each scan to its grid and returns the moving objects seen, with the team's own robots
taken out (a teammate is not a moving obstacle for motion structure: its path is known).
"""

from __future__ import annotations

from typing import Hashable, Iterable

import numpy as np

from cpad.types import Observation

from .grid import DynamicModel, OccupancyGrid, Scan, ScanUpdate, SensorModel
from .spec import GridSpec

__all__ = ["Mapper"]


class Mapper:
    """Occupancy grids for a team: ``shared=True`` fuses every robot's scans into one grid.

    Parameters
    ----------
    spec : GridSpec
        Extent and resolution of every grid.
    shared : bool
        One grid for all robots (default) or one per robot (created on a robot's first scan).
    sensor, dynamic : models passed to each grid.

    Examples
    --------
    >>> import numpy as np
    >>> from occupancy import GridSpec
    >>> from occupancy.mapper import Mapper
    >>> m = Mapper(GridSpec.from_bounds(0, 0, 10, 10, 0.1))
    >>> ang = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    >>> obs = m.insert("a1", (0.0, (5.0, 5.0, 0.0), ang, np.full(90, 3.0), 8.0))
    >>> obs, m.grid("a1") is m.grid("a2")
    ([], True)
    """

    def __init__(self, spec: GridSpec, *, shared: bool = True, sensor: SensorModel | None = None,
                 dynamic: DynamicModel | None = None) -> None:
        self.spec = spec
        self.shared = bool(shared)
        self._sensor, self._dynamic = sensor, dynamic
        self._grids: dict[Hashable, OccupancyGrid] = {}
        self._shared_grid = OccupancyGrid(spec, sensor, dynamic) if self.shared else None
        self.last_updates: dict[Hashable, ScanUpdate] = {}

    def grid(self, robot: Hashable | None = None) -> OccupancyGrid:
        """The grid a robot's scans go to (the shared one when ``shared``)."""
        if self._shared_grid is not None:
            return self._shared_grid
        if robot is None:
            raise ValueError("per-robot mapper: name the robot whose grid you want")
        if robot not in self._grids:
            self._grids[robot] = OccupancyGrid(self.spec, self._sensor, self._dynamic)
        return self._grids[robot]

    @property
    def robots(self) -> list:
        return list(self.last_updates)

    def insert(self, robot: Hashable, scan, *, teammates: Iterable = (),
               min_range: float = 0.0) -> list[Observation]:
        """Fuse one scan of ``robot``; return the moving objects it saw (a batch for one time).

        Parameters
        ----------
        robot : hashable
            Who scanned.
        scan : Scan or (t, pose, angles, ranges, max_range)
        teammates : iterable of (x, y, radius)
            Discs [m] of the team's robots now; observations whose disc overlaps one are left
            out (their cells still stay out of the static map).
        min_range : float
            Readings below it are dropped [m] (e.g. the robot's own body).
        """
        s = Scan.from_tuple(scan)
        up = self.grid(robot).insert_scan(s, min_range=min_range)
        self.last_updates[robot] = up
        mates = np.asarray(list(teammates), dtype=float).reshape(-1, 3)
        if len(mates) == 0 or not up.observations:
            return list(up.observations)
        keep = []
        for o in up.observations:
            d = np.hypot(mates[:, 0] - o.position[0], mates[:, 1] - o.position[1])
            if not np.any(d < mates[:, 2] + o.size / 2):
                keep.append(o)
        return keep
