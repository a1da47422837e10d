"""Where a lifelong run's tasks come from: a seeded generator, at a rate (Poisson releases) or
keeping a backlog revealed (about ``backlog`` tasks known and unfinished, as lifelong MAPF
benchmarks do), with errands drawn from given points or from the map's free space.

>>> g = TaskStream(rate=0.5, points=[(1, 1), (5, 5), (9, 1)], errands=2, seed=3)
>>> [t.id for t in g.due(4.0, revealed=0)]
['g0', 'g1', 'g2', 'g3', 'g4']
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from ..errors import InputError
from ..limits import check_range

__all__ = ["TaskStream"]


class TaskStream:
    """A seeded source of tasks.

    Parameters
    ----------
    rate : [1/s] Poisson release rate (or None with ``backlog``)
    backlog : keep this many released, unfinished tasks (released at once when below)
    points : candidate errand points [m]; or ``sample(rng) -> (x, y)`` via ``sampler``
    errands : errands per task (2: a pick then a drop, kind ``"pick_and_drop"``)
    service : (lo, hi) [s] service time per errand, drawn uniformly
    limit : at most this many tasks in all
    """

    def __init__(self, *, rate: float | None = None, backlog: float | None = None,
                 points: Sequence[Sequence[float]] | None = None, sampler: Any = None,
                 errands: int = 1, service: tuple[float, float] = (0.0, 0.0),
                 limit: int = 100_000, seed: int = 0, prefix: str = "g"):
        if (rate is None) == (backlog is None):
            raise InputError("dispatch.generator: give exactly one of rate [1/s] and backlog")
        if rate is not None:
            check_range(rate, "dispatch.generator.rate", 0.0, 1000.0, lo_open=True)
        if backlog is not None:
            check_range(backlog, "dispatch.generator.backlog", 0.0, 100_000.0, lo_open=True)
        if isinstance(errands, bool) or not isinstance(errands, int) or not 1 <= errands <= 16:
            raise InputError(f"dispatch.generator.errands: 1 to 16 errands per task, got {errands!r}")
        lo, hi = (check_range(v, "dispatch.generator.service", 0.0, 3600.0) for v in service)
        if lo > hi:
            raise InputError(f"dispatch.generator.service: low above high, got {tuple(service)!r}")
        if points is None and sampler is None:
            raise InputError("dispatch.generator: needs points or a map to draw errands from")
        if points is not None and len(points) < 2:
            raise InputError("dispatch.generator.points: at least two points")
        self.rate, self.backlog = rate, backlog
        self.points = None if points is None else [tuple(map(float, p[:2])) for p in points]
        self.sampler = sampler
        self.errands, self.service, self.limit = errands, (lo, hi), int(limit)
        self.rng = np.random.default_rng(seed)
        self.prefix = prefix
        self.made = 0
        self._next = 0.0 if rate is None else float(self.rng.exponential(1.0 / rate))

    def _point(self) -> tuple[float, float]:
        if self.points is not None:
            return self.points[int(self.rng.integers(len(self.points)))]
        return tuple(map(float, self.sampler(self.rng)))

    def _task(self, release: float):
        from ..tasks import Errand, Task

        pts: list = []
        while len(pts) < self.errands:
            p = self._point()
            if not pts or math.dist(p, pts[-1]) > 1e-6:
                pts.append(p)
        kinds = ("pick", "drop") if self.errands == 2 else ("visit",) * self.errands
        errs = tuple(Errand(p, float(self.rng.uniform(*self.service)), kinds[i])
                     for i, p in enumerate(pts))
        task = Task(f"{self.prefix}{self.made}", errs, release=round(release, 6),
                    kind="pick_and_drop" if self.errands == 2 else "visit")
        self.made += 1
        return task

    def due(self, t: float, revealed: int) -> list:
        """The tasks released by time ``t`` [s] not yet given; ``revealed``: how many released
        tasks are unfinished now (for the backlog)."""
        out = []
        if self.rate is not None:
            while self._next <= t and self.made < self.limit:
                out.append(self._task(self._next))
                self._next += float(self.rng.exponential(1.0 / self.rate))
        else:
            while revealed + len(out) < self.backlog and self.made < self.limit:
                out.append(self._task(t))
        return out
