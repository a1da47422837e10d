"""Path cost: length, plus a weighted integral of moving-obstacle density, plus penalties on
regions other robots use.

``cost(path) = L + weight * integral density(x(s)) ds + sum_k per_metre_k * length inside disc k``

``density`` is any callable ``(N, 2) points [m] -> (N,)`` values, e.g. motion_structure's
``VirtualPathModel.uncertainty`` (objects per square metre) or ``.density``; ``weight`` turns
its unit into metres of detour (with ``uncertainty`` in [1/m^2], ``weight`` is in [m^2]: a
path is worth lengthening by ``weight * Δ`` metres to lower the expected number of objects it
meets per metre by ``Δ``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np

__all__ = ["Penalty", "CostModel", "penalties_along"]


@dataclass(frozen=True, slots=True)
class Penalty:
    """Extra cost ``per_metre`` [m/m] for path length within ``radius`` [m] of ``center``."""

    center: tuple[float, float]
    radius: float
    per_metre: float

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in self.center)
        if len(c) != 2 or not all(math.isfinite(v) for v in c):
            raise ValueError(f"penalty center must be finite (x, y), got {self.center!r}")
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"penalty radius must be positive [m], got {self.radius!r}")
        if not (math.isfinite(self.per_metre) and self.per_metre >= 0):
            raise ValueError(f"penalty per_metre must be non-negative, got {self.per_metre!r}")
        object.__setattr__(self, "center", c)


def penalties_along(points: Any, radius: float, per_metre: float, *,
                    spacing: float | None = None) -> list[Penalty]:
    """Discs of ``radius`` [m] every ``spacing`` [m] (default ``radius``) along a polyline
    (N, 2): a penalty band over a stretch of another robot's path."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(p) == 0:
        return []
    step = float(spacing or radius)
    if len(p) > 1:
        seg = np.hypot(*np.diff(p, axis=0).T)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        n = max(2, int(math.ceil(s[-1] / step)) + 1) if s[-1] > 0 else 1
        q = np.linspace(0.0, s[-1], n)
        p = np.column_stack([np.interp(q, s, p[:, 0]), np.interp(q, s, p[:, 1])])
    return [Penalty((float(x), float(y)), radius, per_metre) for x, y in p]


@dataclass(frozen=True)
class CostModel:
    """Length + ``weight`` x density integral + region penalties (see module docstring).

    Parameters
    ----------
    weight : float
        Multiplier of the density integral; 0 ignores ``density``.
    density : callable or None
        ``density(points (N, 2)) -> (N,)`` non-negative values.
    penalties : sequence of :class:`Penalty`
    step : float
        Sampling step [m] for the integrals along a path.
    """

    weight: float = 0.0
    density: Callable[[np.ndarray], Any] | None = None
    penalties: Sequence[Penalty] = field(default_factory=tuple)
    step: float = 0.1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.weight) and self.weight >= 0):
            raise ValueError(f"cost weight must be non-negative, got {self.weight!r}")
        if self.density is not None and not callable(self.density):
            raise ValueError(f"cost density must be callable(points) -> array, got {self.density!r}")
        if not (math.isfinite(self.step) and self.step > 0):
            raise ValueError(f"cost step must be positive [m], got {self.step!r}")
        pens = tuple(self.penalties)
        for i, p in enumerate(pens):
            if not isinstance(p, Penalty):
                raise ValueError(f"penalties[{i}] must be a Penalty, got {type(p).__name__}")
        object.__setattr__(self, "penalties", pens)
        c = np.array([p.center for p in pens], dtype=float).reshape(-1, 2)
        object.__setattr__(self, "_pc", c)
        object.__setattr__(self, "_pr2", np.array([p.radius ** 2 for p in pens]))
        object.__setattr__(self, "_pw", np.array([p.per_metre for p in pens]))

    @property
    def is_length(self) -> bool:
        """True when the cost is plain length."""
        return (self.weight == 0 or self.density is None) and not any(
            p.per_metre > 0 for p in self.penalties)

    def with_penalties(self, extra: Iterable[Penalty]) -> "CostModel":
        return CostModel(self.weight, self.density, (*self.penalties, *extra), self.step)

    def extra(self, points: Any) -> np.ndarray:
        """Cost per metre above 1 at each point (N,): ``weight * density + penalties``."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.zeros(len(p))
        if self.weight > 0 and self.density is not None and len(p):
            d = np.asarray(self.density(p), dtype=float).reshape(-1)
            if d.shape != (len(p),):
                raise ValueError(f"density returned shape {d.shape} for {len(p)} points")
            if not np.isfinite(d).all() or (d < 0).any():
                raise ValueError("density returned negative or non-finite values")
            out += self.weight * d
        if len(self._pw) and len(p):
            rows = max(1, 2_000_000 // len(self._pw))
            for i in range(0, len(p), rows):
                q = p[i:i + rows]
                d2 = ((q[:, None, :] - self._pc[None, :, :]) ** 2).sum(axis=2)
                out[i:i + rows] += ((d2 <= self._pr2[None, :]) * self._pw[None, :]).sum(axis=1)
        return out

    def path_cost(self, points: Any) -> float:
        """Cost of a polyline (N, 2) [m]: length plus the integral of :meth:`extra` (trapezoid
        rule on a resampling at ``step``)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(p) < 2:
            return 0.0
        seg = np.hypot(*np.diff(p, axis=0).T)
        length = float(seg.sum())
        if self.is_length or length == 0:
            return length
        s = np.concatenate([[0.0], np.cumsum(seg)])
        n = max(2, int(math.ceil(length / self.step)) + 1)
        q = np.linspace(0.0, length, n)
        pts = np.column_stack([np.interp(q, s, p[:, 0]), np.interp(q, s, p[:, 1])])
        e = self.extra(pts)
        return length + float(np.sum(0.5 * (e[1:] + e[:-1]) * np.diff(q)))
