"""Baseline spatial densities for judging the virtual-path model: a regular histogram and a
binned Gaussian kernel density estimate, both normalised over the same map rectangle."""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

__all__ = ["HistogramDensity", "GaussianKDE"]


def _bounds(bounds: Sequence[float]) -> tuple[float, float, float, float]:
    b = tuple(float(v) for v in bounds)
    if len(b) != 4 or not (b[2] > b[0] and b[3] > b[1]) or not all(map(math.isfinite, b)):
        raise ValueError(f"bounds must be finite (xmin, ymin, xmax, ymax), got {bounds!r}")
    return b  # type: ignore[return-value]


class HistogramDensity:
    """Counts on square cells of ``cell`` [m] over the map plus ``alpha`` pseudo-counts per
    cell, divided by cell area (cells on the edge are clipped to the map) [1/m^2].

    >>> h = HistogramDensity((0, 0, 2, 1), cell=1.0, alpha=0.0).fit([[0.5, 0.5]])
    >>> h.density([[0.5, 0.5], [1.5, 0.5]]).tolist()
    [1.0, 0.0]
    """

    def __init__(self, bounds: Sequence[float], *, cell: float = 1.0, alpha: float = 0.5):
        self.bounds = _bounds(bounds)
        if not cell > 0 or alpha < 0:
            raise ValueError(f"cell must be > 0 and alpha >= 0, got {cell!r}, {alpha!r}")
        self.cell, self.alpha = float(cell), float(alpha)
        x0, y0, x1, y1 = self.bounds
        self.nx, self.ny = int(math.ceil((x1 - x0) / cell)), int(math.ceil((y1 - y0) / cell))
        wx = np.minimum(cell, x1 - (x0 + cell * np.arange(self.nx)))
        wy = np.minimum(cell, y1 - (y0 + cell * np.arange(self.ny)))
        self.area = np.outer(wy, wx)
        self.counts = np.zeros((self.ny, self.nx))
        self.table = np.zeros((self.ny, self.nx))

    def _index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x0, y0, _, _ = self.bounds
        ix = np.clip(((xy[:, 0] - x0) / self.cell).astype(np.int64), 0, self.nx - 1)
        iy = np.clip(((xy[:, 1] - y0) / self.cell).astype(np.int64), 0, self.ny - 1)
        return iy, ix

    def _inside(self, xy: np.ndarray) -> np.ndarray:
        x0, y0, x1, y1 = self.bounds
        return (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)

    def fit(self, xy: Any) -> "HistogramDensity":
        self.counts = np.zeros((self.ny, self.nx))
        return self.add(xy)

    def add(self, xy: Any) -> "HistogramDensity":
        """Count more points (online use: the same as fitting on all of them at once)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        xy = xy[self._inside(xy)]
        np.add.at(self.counts, self._index(xy), 1.0)
        c = self.counts + self.alpha
        self.table = c / (c.sum() * self.area)
        return self

    def density(self, xy: Any) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return np.where(self._inside(xy), self.table[self._index(xy)], 0.0)


class GaussianKDE:
    """Isotropic Gaussian KDE of bandwidth ``bandwidth`` [m], binned: points are counted on
    a grid of ``grid`` [m] (<= bandwidth / 4), smoothed with a Gaussian filter, read back by
    bilinear interpolation, and normalised by the estimate's mass inside the map (so each
    Gaussian is truncated to the map) [1/m^2]."""

    def __init__(self, bounds: Sequence[float], *, bandwidth: float = 0.5, grid: float | None = None):
        self.bounds = _bounds(bounds)
        if not bandwidth > 0:
            raise ValueError(f"bandwidth must be > 0, got {bandwidth!r}")
        self.bandwidth = float(bandwidth)
        self.grid = float(grid) if grid else min(0.05, self.bandwidth / 4.0)
        x0, y0, x1, y1 = self.bounds
        self.nx = int(math.ceil((x1 - x0) / self.grid)) + 1
        self.ny = int(math.ceil((y1 - y0) / self.grid)) + 1
        self.table = np.zeros((self.ny, self.nx))

    def fit(self, xy: Any) -> "GaussianKDE":
        from scipy import ndimage

        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        x0, y0, x1, y1 = self.bounds
        inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
        xy = xy[inside]
        # Linear binning: each point spreads over its four nearest nodes.
        fx, fy = (xy[:, 0] - x0) / self.grid, (xy[:, 1] - y0) / self.grid
        ix, iy = np.minimum(fx.astype(np.int64), self.nx - 2), np.minimum(fy.astype(np.int64), self.ny - 2)
        tx, ty = fx - ix, fy - iy
        c = np.zeros((self.ny, self.nx))
        for dy, dx, w in ((0, 0, (1 - tx) * (1 - ty)), (0, 1, tx * (1 - ty)),
                          (1, 0, (1 - tx) * ty), (1, 1, tx * ty)):
            np.add.at(c, (iy + dy, ix + dx), w)
        s = ndimage.gaussian_filter(c, self.bandwidth / self.grid, mode="constant", truncate=5.0)
        # Node masses inside the map: trapezoid weights (half on the edges).
        wx, wy = np.ones(self.nx), np.ones(self.ny)
        wx[[0, -1]] = 0.5
        wy[[0, -1]] = 0.5
        mass = float((s * np.outer(wy, wx)).sum()) * self.grid ** 2
        self.table = s / max(mass, 1e-300)
        return self

    def density(self, xy: Any) -> np.ndarray:
        from scipy import ndimage

        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        x0, y0, x1, y1 = self.bounds
        inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
        c = np.stack([(xy[:, 1] - y0) / self.grid, (xy[:, 0] - x0) / self.grid])
        v = ndimage.map_coordinates(self.table, c, order=1, mode="nearest")
        return np.where(inside, np.maximum(v, 0.0), 0.0)
