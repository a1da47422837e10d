"""Seeded synthetic walkers for tests, examples and demos: people walking along known lanes."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .datasets import Trajectories

__all__ = ["lane_walkers"]


def lane_walkers(lanes: Sequence[Sequence[Sequence[float]]], *, duration: float = 120.0,
                 dt: float = 0.4, rate: float = 0.1, speed: float = 1.2,
                 speed_sd: float = 0.1, lateral_sd: float = 0.1, size: float = 0.5,
                 seed: int | np.random.Generator = 0) -> Trajectories:
    """People entering each lane (a polyline, walked from its first to its last point) as a
    Poisson process of ``rate`` [1/s], walking at ``speed`` [m/s] (per-person spread
    ``speed_sd``) with a per-person lateral offset of sd ``lateral_sd`` [m], sampled every
    ``dt`` [s] for ``duration`` [s].

    >>> tr = lane_walkers([[(0, 0), (10, 0)]], duration=30, seed=1)
    >>> bool(abs(tr.xy[:, 1]).max() < 1.0)
    True
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    times = np.arange(0.0, duration + 1e-9, dt)
    rows_t, rows_id, rows_xy = [], [], []
    pid = 0
    for lane in lanes:
        pts = np.asarray(lane, dtype=float)
        seg = np.diff(pts, axis=0)
        seglen = np.hypot(seg[:, 0], seg[:, 1])
        s_at = np.concatenate([[0.0], np.cumsum(seglen)])
        length = s_at[-1]
        t = rng.exponential(1.0 / rate)
        while t < duration:
            v = max(0.2, rng.normal(speed, speed_sd))
            off = rng.normal(0.0, lateral_sd)
            tt = times[(times >= t) & (times <= t + length / v)]
            s = (tt - t) * v
            k = np.clip(np.searchsorted(s_at, s, side="right") - 1, 0, len(seglen) - 1)
            u = seg[k] / seglen[k, None]
            p = pts[k] + u * (s - s_at[k])[:, None] + off * np.column_stack([-u[:, 1], u[:, 0]])
            rows_t.append(tt)
            rows_id.append(np.full(len(tt), pid))
            rows_xy.append(p)
            pid += 1
            t += rng.exponential(1.0 / rate)
    if not rows_t:
        return Trajectories(np.zeros(0), np.zeros(0, int), np.zeros((0, 2)), size=size,
                            source="synthetic", period=dt)
    return Trajectories(np.concatenate(rows_t), np.concatenate(rows_id), np.vstack(rows_xy),
                        size=size, source="synthetic", period=dt)
