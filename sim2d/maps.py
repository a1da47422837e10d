"""The map a scout is given: the scenario's static obstacles rasterised, with the planner's map
protocol (``bounds``, ``resolution``, ``is_free(points, radius)``, ``clearance(points)``)."""

from __future__ import annotations

import numpy as np

__all__ = ["KnownMap"]


class KnownMap:
    """Static obstacles (polygons, walls, the world's boundary) on a grid of ``resolution`` [m];
    queries are exact to one cell."""

    def __init__(self, scn, resolution: float = 0.1):
        import shapely
        from scipy.ndimage import distance_transform_edt

        xmin, ymin, xmax, ymax = scn.bounds
        self.bounds = (xmin, ymin, xmax, ymax)
        self.resolution = float(resolution)
        nx = int(np.ceil((xmax - xmin) / resolution))
        ny = int(np.ceil((ymax - ymin) / resolution))
        xs = xmin + (np.arange(nx) + 0.5) * resolution
        ys = ymin + (np.arange(ny) + 0.5) * resolution
        gx, gy = np.meshgrid(xs, ys)
        solids = [shapely.Polygon(o["polygon"]) for o in scn.obstacles]
        solids += [shapely.LineString([w["from"], w["to"]]).buffer(w["thickness"] / 2)
                   for w in scn.walls]
        occ = np.zeros((ny, nx), dtype=bool)
        if solids:
            occ = shapely.contains_xy(shapely.union_all(solids), gx, gy)
            occ |= shapely.intersects_xy(shapely.union_all(solids).boundary.buffer(resolution / 2),
                                         gx, gy)
        if scn.boundary:
            occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
        self.occupied = occ
        # distance from each cell centre to the nearest occupied cell centre [m]
        self._dist = distance_transform_edt(~occ) * resolution

    def _cells(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p = np.atleast_2d(np.asarray(points, dtype=float))
        xmin, ymin, _, _ = self.bounds
        ix = np.floor((p[:, 0] - xmin) / self.resolution).astype(int)
        iy = np.floor((p[:, 1] - ymin) / self.resolution).astype(int)
        inside = (ix >= 0) & (iy >= 0) & (ix < self.occupied.shape[1]) & (iy < self.occupied.shape[0])
        return ix.clip(0, self.occupied.shape[1] - 1), iy.clip(0, self.occupied.shape[0] - 1), inside

    def clearance(self, points) -> np.ndarray:
        """Distance to the nearest obstacle [m] (0 outside the map)."""
        ix, iy, inside = self._cells(points)
        return np.where(inside, self._dist[iy, ix], 0.0)

    def is_free(self, points, radius: float = 0.0, **_: object) -> np.ndarray:
        """Whether a disc of ``radius`` [m] at each point touches no obstacle."""
        return self.clearance(points) > radius + 0.5 * self.resolution
