"""A timed plan's own steps, checked before :func:`cpad.planning.from_timed_paths` turns it into
a coordination: a plan whose robots collide in the plan itself is not a plan.

Within a step a robot moves in a straight line. Two robots collide in the plan when, at a
time step, their footprints overlap (a vertex conflict, or a robot standing less than the two
radii off the cell another is on); when one stands still during a step and the other's move
passes its footprint (a robot passing through a parked one); or when both move in opposed
directions and pass through each other (a swap). Two robots moving one behind the other
(a grid's right-angle following, a rotation) are not a collision: the runtime keeps them apart
whatever the timing. On a grid (``places`` of integer cells) a step moves at most to a
neighbouring cell; elsewhere no step may be longer than 1.5 times the plan's shortest step
(its pitch): a jump.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import InputError

__all__ = ["check_steps", "TimedPlanError"]


class TimedPlanError(InputError):
    """A timed plan whose own steps collide or jump: ``step`` and ``robots`` name it."""

    step: int = -1
    robots: tuple = ()


def _fail(k: int, robots: tuple, msg: str) -> TimedPlanError:
    e = TimedPlanError(f"from_timed_paths: step {k} -> {k + 1}: {msg}")
    e.step, e.robots = k, robots
    return e


def check_steps(raw: Mapping[Any, np.ndarray], radius: Mapping[Any, float],
                places: Mapping[Any, Sequence[Any]] | None = None) -> None:
    """Raise :class:`TimedPlanError` at the first step (time order, then robots) where two
    robots' footprints touch, or a robot jumps (module docstring)."""
    robots = list(raw)
    T = max(len(x) for x in raw.values())
    P = np.stack([np.vstack([x, np.repeat(x[-1:], T - len(x), axis=0)]) for x in raw.values()])
    rad = np.array([float(radius[r]) for r in robots])
    if T < 2:
        return
    step = np.hypot(*np.diff(P, axis=1).transpose(2, 0, 1))      # (n, T-1)
    if places is not None:
        _grid_jumps(robots, places)
    else:
        moved = step[step > 1e-9]
        if moved.size:
            pitch = float(moved.min())
            if (step > 1.5 * pitch + 1e-9).any():
                i, k = (int(v) for v in np.argwhere(step > 1.5 * pitch + 1e-9)[np.argmin(
                    np.argwhere(step > 1.5 * pitch + 1e-9)[:, 1])])
                raise _fail(k, (robots[i],), f"robot {robots[i]!r} jumps {step[i, k]:g} m, more "
                            f"than one step of the plan's pitch {pitch:g} m")
    # pairs that can meet at all (boxes of their whole plans), then every step of each pair
    lo, hi = P.min(axis=1) - rad[:, None], P.max(axis=1) + rad[:, None]
    a, b = np.triu_indices(len(robots), 1)
    meet = np.all((lo[a] <= hi[b]) & (lo[b] <= hi[a]), axis=1)
    a, b = a[meet], b[meet]
    batch = max(1, 2_000_000 // T)
    for x in range(0, len(a), batch):
        aa, bb = a[x:x + batch], b[x:x + batch]
        R = (rad[aa] + rad[bb])[:, None]
        start = np.hypot(*(P[aa, 0] - P[bb, 0]).T) < R[:, 0] - 1e-9
        if start.any():
            i, j = int(aa[start][0]), int(bb[start][0])
            raise InputError(f"from_timed_paths: robots {robots[i]!r} and {robots[j]!r} start "
                             f"with their footprints overlapping ({P[i, 0, 0]:g}, "
                             f"{P[i, 0, 1]:g}) and ({P[j, 0, 0]:g}, {P[j, 0, 1]:g})")
        hit = _touch(P[aa], P[bb], R)   # (pairs, T-1)
        if hit.any():
            q, k = np.argwhere(hit).T
            w = int(np.lexsort((aa[q], k))[0])
            i, j, k = int(aa[q[w]]), int(bb[q[w]]), int(k[w])
            raise _fail(k, (robots[i], robots[j]), f"robots {robots[i]!r} and {robots[j]!r} "
                        f"touch (footprints {rad[i]:g} m and {rad[j]:g} m): ({P[i, k, 0]:g}, "
                        f"{P[i, k, 1]:g}) -> ({P[i, k + 1, 0]:g}, {P[i, k + 1, 1]:g}) and "
                        f"({P[j, k, 0]:g}, {P[j, k, 1]:g}) -> ({P[j, k + 1, 0]:g}, "
                        f"{P[j, k + 1, 1]:g})")


def _touch(A: np.ndarray, B: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(pairs, T-1): the two collide in the step (module docstring)."""
    d = A - B
    d0, e = d[:, :-1], d[:, 1:] - d[:, :-1]
    ee = np.einsum("pkj,pkj->pk", e, e)
    t = np.clip(-np.einsum("pkj,pkj->pk", d0, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    m = np.hypot(*(d0 + e * t[..., None]).transpose(2, 0, 1))
    ma, mb = np.diff(A, axis=1), np.diff(B, axis=1)
    still = ~np.any(ma != 0, axis=2) | ~np.any(mb != 0, axis=2)
    opposed = np.einsum("pkj,pkj->pk", ma, mb) < 0
    at_step = np.hypot(*d[:, 1:].transpose(2, 0, 1)) < R - 1e-9
    return at_step | ((still | opposed) & (m < R - 1e-9))


def _grid_jumps(robots: list, places: Mapping[Any, Sequence[Any]]) -> None:
    for r in robots:
        seq = list(places[r])
        try:
            c = np.asarray(seq, dtype=float)
        except (TypeError, ValueError):
            return  # graph nodes, not cells: adjacency is the graph's
        if c.ndim != 2 or c.shape[1] != 2 or not np.all(c == np.round(c)) or len(c) < 2:
            return
        jump = np.abs(np.diff(c, axis=0)).max(axis=1) > 1
        if jump.any():
            k = int(np.flatnonzero(jump)[0])
            raise _fail(k, (r,), f"robot {r!r} jumps from cell {tuple(int(v) for v in c[k])} "
                        f"to {tuple(int(v) for v in c[k + 1])}, not a neighbouring cell")
