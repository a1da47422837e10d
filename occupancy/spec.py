"""Grid geometry: resolution, size and the ROS-style origin, with world <-> cell conversions."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cpad.geometry import as_points as _as_points

__all__ = ["GridSpec", "as_points"]


def as_points(points, name: str = "points") -> np.ndarray:
    """``points`` as a float (N, 2) array; a single ``(x, y)`` becomes (1, 2)
    (:func:`cpad.geometry.as_points`: a ``ValueError`` names ``name``, the shape or the row)."""
    return _as_points(points, name, single=True)


@dataclass(frozen=True, slots=True)
class GridSpec:
    """Where a grid lies in the world.

    Cell ``(ix, iy)`` covers ``[ix, ix+1) x [iy, iy+1)`` resolutions in the grid frame, whose pose
    in the world is ``origin = (x, y, yaw)``: the corner of cell (0, 0), as in ROS map_server and
    ``nav_msgs/MapMetaData``. Arrays over the grid are indexed ``[iy, ix]`` (row = y), so their
    row-major flattening is the ``nav_msgs/OccupancyGrid`` data order.

    Parameters
    ----------
    resolution : float
        Cell edge [m].
    width, height : int
        Number of cells along the grid's x and y axes.
    origin : (float, float, float)
        Pose of cell (0, 0)'s corner [m, m, rad].
    """

    resolution: float
    width: int
    height: int
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not (isinstance(self.resolution, (int, float)) and math.isfinite(self.resolution)
                and self.resolution > 0):
            raise ValueError(f"resolution must be a positive finite number [m], got {self.resolution!r}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer number of cells, got {v!r}")
            object.__setattr__(self, name, int(v))
        o = tuple(float(v) for v in self.origin)
        if len(o) == 2:
            o = (*o, 0.0)
        if len(o) != 3 or not all(math.isfinite(v) for v in o):
            raise ValueError(f"origin must be (x, y, yaw) finite numbers, got {self.origin!r}")
        object.__setattr__(self, "resolution", float(self.resolution))
        object.__setattr__(self, "origin", o)

    @classmethod
    def from_bounds(cls, xmin: float, ymin: float, xmax: float, ymax: float,
                    resolution: float) -> "GridSpec":
        """An axis-aligned grid covering ``[xmin, xmax] x [ymin, ymax]`` [m] (rounded up)."""
        if not (xmax > xmin and ymax > ymin):
            raise ValueError(f"bounds must have xmax > xmin and ymax > ymin, got "
                             f"({xmin}, {ymin}, {xmax}, {ymax})")
        if not (math.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution must be a positive finite number [m], got {resolution!r}")
        w = int(math.ceil((xmax - xmin) / resolution - 1e-9))
        h = int(math.ceil((ymax - ymin) / resolution - 1e-9))
        return cls(resolution, w, h, (float(xmin), float(ymin), 0.0))

    @property
    def shape(self) -> tuple[int, int]:
        """Array shape ``(height, width)``."""
        return (self.height, self.width)

    @property
    def size(self) -> int:
        return self.width * self.height

    # --- frames -------------------------------------------------------------------------------
    def to_grid_frame(self, points) -> np.ndarray:
        """World points (N, 2) [m] -> grid-frame points [m] (relative to the origin pose)."""
        p = as_points(points)
        ox, oy, yaw = self.origin
        d = p - (ox, oy)
        if yaw == 0.0:
            return d
        c, s = math.cos(yaw), math.sin(yaw)
        return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])

    def from_grid_frame(self, points) -> np.ndarray:
        """Grid-frame points (N, 2) [m] -> world points [m]."""
        p = as_points(points)
        ox, oy, yaw = self.origin
        if yaw == 0.0:
            return p + (ox, oy)
        c, s = math.cos(yaw), math.sin(yaw)
        return np.column_stack([ox + c * p[:, 0] - s * p[:, 1], oy + s * p[:, 0] + c * p[:, 1]])

    def world_to_cell(self, points) -> np.ndarray:
        """Cell indices ``(ix, iy)`` (N, 2) int of world points; may lie outside the grid
        (see :meth:`contains_cells`)."""
        g = self.to_grid_frame(points) / self.resolution
        return np.floor(g).astype(np.int64)

    def cell_to_world(self, cells) -> np.ndarray:
        """World coordinates (N, 2) [m] of the centres of cells ``(ix, iy)`` (N, 2)."""
        c = np.asarray(cells, dtype=float)
        if c.ndim == 1:
            c = c[None, :]
        if c.ndim != 2 or c.shape[1] != 2:
            raise ValueError(f"cells must be (ix, iy) or an (N, 2) array, got shape {c.shape}")
        return self.from_grid_frame((c + 0.5) * self.resolution)

    def contains_cells(self, cells) -> np.ndarray:
        """Whether each ``(ix, iy)`` (N, 2) is a cell of the grid."""
        c = np.asarray(cells).reshape(-1, 2)
        return (c[:, 0] >= 0) & (c[:, 0] < self.width) & (c[:, 1] >= 0) & (c[:, 1] < self.height)

    def contains(self, points) -> np.ndarray:
        """Whether each world point (N, 2) lies inside the grid."""
        return self.contains_cells(self.world_to_cell(points))

    def flat_ids(self, cells) -> np.ndarray:
        """Row-major ids ``iy * width + ix`` of cells (N, 2) (cells must be inside)."""
        c = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        return c[:, 1] * self.width + c[:, 0]

    def cells_of_ids(self, ids) -> np.ndarray:
        """Cells ``(ix, iy)`` (N, 2) of row-major ids."""
        ids = np.asarray(ids, dtype=np.int64).ravel()
        return np.column_stack([ids % self.width, ids // self.width])

    def to_dict(self) -> dict:
        return {"resolution": self.resolution, "width": self.width, "height": self.height,
                "origin": list(self.origin)}
