"""Scoring the static/moving separation against a simulator's ground truth.

The ground truth of a scan is the set of cells holding the endpoints of the beams whose return
came from a moving object (what the lidar could see of it); the prediction is the set of cells the
grid reported as moving in that scan (``ScanUpdate.moving_cells``). Scores are micro-averaged over
scans: true positives, false positives and false negatives are summed first.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from .grid import OccupancyGrid, Scan
from .spec import GridSpec

__all__ = ["MovingCellScores", "moving_cell_scores", "true_moving_cells", "evaluate_scans",
           "static_false_cells"]


@dataclass(frozen=True, slots=True)
class MovingCellScores:
    """Summed counts over scans and the scores from them (1.0 when the denominator is 0)."""

    tp: int
    fp: int
    fn: int
    n_scans: int

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 1.0

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 1.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r else 0.0

    def to_dict(self) -> dict:
        return {"tp": self.tp, "fp": self.fp, "fn": self.fn, "n_scans": self.n_scans,
                "precision": self.precision, "recall": self.recall, "f1": self.f1}


def moving_cell_scores(predicted: Iterable, truth: Iterable) -> MovingCellScores:
    """Precision and recall of moving cells, summed over scans.

    Parameters
    ----------
    predicted, truth : iterables of equal length of int arrays
        Per scan, the row-major ids of the cells predicted moving / truly moving.
    """
    tp = fp = fn = n = 0
    pred_l, true_l = list(predicted), list(truth)
    if len(pred_l) != len(true_l):
        raise ValueError(f"predicted ({len(pred_l)}) and truth ({len(true_l)}) scans differ in number")
    for p, t in zip(pred_l, true_l):
        p = np.unique(np.asarray(p, dtype=np.int64))
        t = np.unique(np.asarray(t, dtype=np.int64))
        inter = np.intersect1d(p, t, assume_unique=True).size
        tp += inter
        fp += p.size - inter
        fn += t.size - inter
        n += 1
    return MovingCellScores(tp, fp, fn, n)


def true_moving_cells(spec: GridSpec, scan, moving_beam) -> np.ndarray:
    """Row-major ids of the cells where beams that hit a moving object end.

    ``scan`` is a :class:`~occupancy.grid.Scan` or ``(t, pose, angles, ranges, max_range)``;
    ``moving_beam`` a bool (N,) mask from the simulator. Beams at or beyond ``max_range``, with
    non-finite ranges or ending outside the grid are ignored.
    """
    s = Scan.from_tuple(scan)
    mb = np.asarray(moving_beam, dtype=bool)
    r = np.asarray(s.ranges, dtype=float)
    if mb.shape != r.shape:
        raise ValueError(f"moving_beam ({mb.shape}) and ranges ({r.shape}) differ in shape")
    with np.errstate(invalid="ignore"):
        ok = mb & np.isfinite(r) & (r >= 0) & (r < s.max_range)
    x, y, yaw = (float(v) for v in s.pose)
    th = np.asarray(s.angles, dtype=float)[ok] + yaw
    pts = np.column_stack([x + r[ok] * np.cos(th), y + r[ok] * np.sin(th)])
    if len(pts) == 0:
        return np.zeros(0, dtype=np.int64)
    cells = spec.world_to_cell(pts)
    cells = cells[spec.contains_cells(cells)]
    return np.unique(spec.flat_ids(cells))


def static_false_cells(grid: OccupancyGrid, segments, tolerance: float) -> np.ndarray:
    """Ids of static-occupied cells whose centre is farther than ``tolerance`` [m] from every
    segment (S, 4) of the true static world: moving objects that leaked into the static map."""
    occ = np.flatnonzero(grid.static_map().occupied.ravel())
    if occ.size == 0:
        return occ
    c = grid.spec.cell_to_world(grid.spec.cells_of_ids(occ))
    seg = np.asarray(segments, dtype=float).reshape(-1, 4)
    p, q = seg[:, :2], seg[:, 2:]
    e = q - p
    ll = np.maximum((e * e).sum(axis=1), 1e-18)
    s = np.clip(((c[:, None, :] - p) * e).sum(axis=2) / ll, 0, 1)
    d = np.linalg.norm(c[:, None, :] - (p + s[..., None] * e), axis=2).min(axis=1)
    return occ[d > tolerance]


def evaluate_scans(grid: OccupancyGrid, scans_with_truth, *, warmup: int = 0,
                   min_range: float = 0.0) -> tuple[MovingCellScores, list]:
    """Insert every scan into ``grid`` and score its moving cells against the truth.

    Parameters
    ----------
    grid : OccupancyGrid
    scans_with_truth : iterable of ``(scan, moving_beam)``
        A scan (``Scan`` or tuple) and the simulator's bool (N,) mask of beams that hit a moving
        object (e.g. :meth:`occupancy.testing.WalkingRoom.scans`, or sim2d's lidar).
    warmup : int
        Scans inserted but not scored (the map of free space is still being built).

    Returns
    -------
    (scores, observations): the scores, and per scan the list of observations.
    """
    if int(warmup) != warmup or warmup < 0:
        raise ValueError(f"warmup must be a non-negative integer, got {warmup!r}")
    preds, truths, batches = [], [], []
    for k, (scan, moving_beam) in enumerate(scans_with_truth):
        s = Scan.from_tuple(scan)
        up = grid.insert_scan(s, min_range=min_range)
        batches.append(up.observations)
        if k >= warmup:
            preds.append(up.moving_cells)
            truths.append(true_moving_cells(grid.spec, s, moving_beam))
    return moving_cell_scores(preds, truths), batches


