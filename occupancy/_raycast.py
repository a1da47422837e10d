"""Vectorised grid traversal (Amanatides & Woo's DDA, without the per-ray loop).

A segment from ``(u0, v0)`` to ``(u1, v1)`` in *cell coordinates* (cell ``(i, j)`` covers
``[i, i+1) x [j, j+1)``) passes through its start cell and then enters exactly one new cell at
every crossing of a vertical (``u`` integer) or horizontal (``v`` integer) grid line. Along one
ray those crossings form two arithmetic sequences in the segment parameter ``t``, and the cell
entered at the k-th crossing is an affine function of k. So the cells of all rays come out of flat
index arrays at once, without sorting: the grid update needs the *set* of cells of a scan, not
their order; ``t`` is returned for the callers (ray casts) that need the order.
"""

from __future__ import annotations

import numpy as np

from cpad.geometry import unbounded_division

__all__ = ["traverse", "free_cell_ids", "mark_free_cells", "exit_parameter",
           "sorted_unique"]

# [cells] A crossing this close to a grid corner is taken as exactly through it, so that rounding
# in the crossing's other coordinate cannot step into a cell the ray only grazes and miss the
# diagonal cell it really enters (a 45-degree ray from a lattice point).
_SNAP = 1e-9


class _Axis:
    """Per-ray description of the crossings of the integer lines of one axis ``a``.

    The k-th crossing (k = 0 .. n-1) enters cell ``ia = ia0 + step * k`` along ``a``; there the
    other coordinate is ``b = b_at0 + k * db_dk`` and the segment parameter ``t = t0 + k * dt``.
    """

    __slots__ = ("n", "ia0", "step", "b_at0", "db_dk", "t0", "dt", "b_lo", "b_hi")

    def __init__(self, a0, a1, b0, b1):
        fa0 = np.floor(a0)
        da = a1 - a0
        self.n = np.abs(np.floor(a1) - fa0).astype(np.int64)
        pos = da > 0
        self.step = np.where(pos, 1, -1).astype(np.int64)
        first_boundary = fa0 + pos  # fa0 + 1 going up, fa0 going down
        self.ia0 = (fa0 + np.where(pos, 1, -1)).astype(np.int64)
        with unbounded_division():
            self.t0 = np.where(self.n > 0, (first_boundary - a0) / da, 0.0)
            self.dt = np.where(self.n > 0, self.step / da, 0.0)
        db = b1 - b0
        self.b_lo = np.floor(np.minimum(b0, b1))
        self.b_hi = np.floor(np.maximum(b0, b1))
        self.b_at0 = b0 + self.t0 * db
        self.db_dk = self.dt * db

    def t_last(self) -> np.ndarray:
        """Segment parameter of the last crossing (-1 where there is none)."""
        return np.where(self.n > 0, self.t0 + (self.n - 1) * self.dt, -1.0)

    def cells(self, counts: np.ndarray):
        """(ray, k, ia, ib) for the first ``counts[ray]`` crossings of every ray."""
        total = int(counts.sum())
        ray = np.repeat(np.arange(counts.size, dtype=np.int64), counts)
        starts = np.cumsum(counts) - counts
        k = np.arange(total, dtype=np.int64) - starts[ray]
        ia = self.ia0[ray] + self.step[ray] * k
        b = self.b_at0[ray] + k * self.db_dk[ray]
        # The cell entered is the one just after the crossing: floor(b) going up, ceil(b) - 1
        # going down (they differ only when the crossing is exactly a grid corner); a crossing
        # at the very end (t = 1) enters the end cell, floor of the end point by definition.
        t = self.t0[ray] + k * self.dt[ray]
        up = self.db_dk[ray] >= 0
        after = np.where(up, np.floor(b + _SNAP), np.ceil(b - _SNAP) - 1)
        ib = np.where(t >= 1.0, np.floor(b), after)
        # Never outside the cells the segment spans along b (the snap must not push it there).
        ib = np.clip(ib, self.b_lo[ray], self.b_hi[ray]).astype(np.int64)
        return ray, k, ia, ib


def _prepare(u0, v0, u1, v1):
    u1 = np.asarray(u1, dtype=float)
    v1 = np.asarray(v1, dtype=float)
    u0 = np.broadcast_to(np.asarray(u0, dtype=float), u1.shape)
    v0 = np.broadcast_to(np.asarray(v0, dtype=float), u1.shape)
    return u0, v0, u1, v1


def traverse(u0, v0, u1, v1, *, with_start: bool = True):
    """All cells that segments ``(u0, v0) -> (u1, v1)`` pass through, in cell coordinates.

    Parameters
    ----------
    u0, v0, u1, v1 : float arrays of shape (R,) (the start may be scalars: one sensor origin)
        Segment ends in cell units (``x / resolution`` in the grid frame).
    with_start : bool
        Include each ray's start cell (``t = 0``).

    Returns
    -------
    ray, iu, iv, t : flat arrays
        For every visited cell: the ray it belongs to, its cell indices and the segment parameter
        ``t`` in [0, 1] at which the ray enters it. The end cell of each ray is included (it is
        the cell entered last). A ray through an exact grid corner lists the cell after the
        corner twice, which callers that deduplicate or take minima do not mind.
    """
    u0, v0, u1, v1 = _prepare(u0, v0, u1, v1)
    ax = _Axis(u0, u1, v0, v1)
    ay = _Axis(v0, v1, u0, u1)
    rx, kx, ixu, ixv = ax.cells(ax.n)
    ry, ky, iyv, iyu = ay.cells(ay.n)
    tx = ax.t0[rx] + kx * ax.dt[rx]
    ty = ay.t0[ry] + ky * ay.dt[ry]
    rays, us, vs, ts = [rx, ry], [ixu, iyu], [ixv, iyv], [tx, ty]
    if with_start:
        rays.insert(0, np.arange(u1.size, dtype=np.int64))
        us.insert(0, np.floor(u0).astype(np.int64))
        vs.insert(0, np.floor(v0).astype(np.int64))
        ts.insert(0, np.zeros(u1.size))
    return np.concatenate(rays), np.concatenate(us), np.concatenate(vs), np.concatenate(ts)


def _axis_ids(a0, a1, b0, b1, drop_last, a_stride: int, b_stride: int) -> list[np.ndarray]:
    """Flat ids of the cells entered at the crossings of the ``a`` axis, last one optionally left out
    (one ``int32`` array per group of rays).

    Along one ray both the ``a`` index and the ``b`` coordinate of the k-th crossing are affine in
    k, hence affine in the flat position ``g`` of that crossing in the output: the whole axis is a
    few ``np.repeat`` of per-ray coefficients and one multiply-add on a shared ``arange``.
    The cell entered is the one just after the crossing: ``floor(b)`` where ``b`` grows and
    ``ceil(b) - 1`` where it falls (they differ only at an exact grid corner, see ``_SNAP``), so
    rays are done in two groups. Coordinates are non-negative here (the caller shifts them into
    its window), so the truncating cast to int is ``floor``.
    """
    fa0 = np.floor(a0)
    da = a1 - a0
    n = np.abs(np.floor(a1) - fa0).astype(np.int64)
    has = n > 0
    pos = da > 0
    step = np.where(pos, 1.0, -1.0)
    with unbounded_division():
        t0 = np.where(has, (fa0 + pos - a0) / da, 0.0)
        dt = np.where(has, step / da, 0.0)
    n = n - drop_last
    db = dt * (b1 - b0)
    b_at0 = b0 + t0 * (b1 - b0)
    step_i = np.where(pos, 1, -1).astype(np.intp)
    ia0_i = fa0.astype(np.intp) + step_i
    down = db < 0
    b_max_cell = float(np.floor(max(b0.max(initial=0.0), b1.max(initial=0.0))))
    parts = []
    for grp, falling in ((~down, False), (down, True)):
        if not grp.any():
            continue
        ng = n[grp]
        start_i = np.cumsum(ng) - ng
        start = start_i.astype(float)
        total = int(ng.sum())
        g = np.arange(total, dtype=float)
        dbg = db[grp]
        snap = -_SNAP if falling else _SNAP
        b = np.repeat(b_at0[grp] + snap - start * dbg, ng)
        b += g * np.repeat(dbg, ng)
        # The a index is an integer affine in g: integer arithmetic gives the same ids as float
        # (int32 wraps modulo 2**32 only in intermediates; every id fits the window).
        stg = step_i[grp]
        const = (ia0_i[grp] - start_i * stg) * a_stride
        # Clamp to the coordinate range so the snap can never step outside the window (an id
        # off the window's edge would wrap into the next row).
        if falling:
            np.ceil(b, out=b)
            np.maximum(b, 1.0, out=b)
            const = const - b_stride
        else:
            np.minimum(b, b_max_cell, out=b)
        ib = b.astype(np.int32)
        if b_stride != 1:
            ib *= b_stride
        ia = np.repeat(const.astype(np.int32), ng)
        ia += np.arange(total, dtype=np.int32) * np.repeat((stg * a_stride).astype(np.int32), ng)
        ia += ib
        parts.append(ia)
    return parts


def _t_last(a0, a1) -> np.ndarray:
    """Segment parameter of the last integer-line crossing of one axis (-1 where none)."""
    fa0 = np.floor(a0)
    n = np.abs(np.floor(a1) - fa0)
    da = a1 - a0
    pos = da > 0
    with unbounded_division():
        t = (fa0 + pos + np.where(pos, 1.0, -1.0) * (n - 1) - a0) / da
    return np.where(n > 0, t, -1.0)


def _free_parts(u0, v0, u1, v1, width: int) -> list[np.ndarray]:
    """The flat ids of :func:`free_cell_ids`, as a few ``int32`` arrays (not concatenated)."""
    u0, v0, u1, v1 = _prepare(u0, v0, u1, v1)
    # The end cell is entered at the last crossing of whichever axis crosses last: drop that one.
    tlx, tly = _t_last(u0, u1), _t_last(v0, v1)
    # A tie is a corner, where both crossings enter the end cell: drop both.
    drop_x = (tlx >= 0) & (tlx >= tly)
    drop_y = (tly >= 0) & (tly >= tlx)
    keep = (tlx >= 0) | (tly >= 0)
    start = (v0[keep].astype(np.int32) * width + u0[keep].astype(np.int32)).astype(np.int32)
    return ([start] + _axis_ids(u0, u1, v0, v1, drop_x, 1, width)
            + _axis_ids(v0, v1, u0, u1, drop_y, width, 1))


def free_cell_ids(u0, v0, u1, v1, width: int) -> np.ndarray:
    """Flat ids ``iv * width + iu`` of the cells each segment passes through before its end cell.

    The start cell is included unless it is the end cell. The end cell (where a hit is recorded,
    or a max-range reading stops) is left out, as in OctoMap's ``computeRayKeys``. Coordinates
    must be non-negative (cell units inside the caller's window). Ids repeat across rays; callers
    deduplicate (the once-per-scan rule).
    """
    return np.concatenate(_free_parts(u0, v0, u1, v1, width))


def mark_free_cells(mask: np.ndarray, u0, v0, u1, v1) -> None:
    """Set, in the 2-D boolean ``mask`` (rows ``v``, columns ``u``), the cells of
    :func:`free_cell_ids` (width: ``mask.shape[1]``); no id array of the whole scan is built."""
    if mask.ndim != 2 or mask.dtype != bool or not mask.flags.c_contiguous:
        raise ValueError(f"mask must be a C-contiguous 2-D bool array, got {mask.dtype} "
                         f"{mask.shape}")
    flat = mask.reshape(-1)
    for ids in _free_parts(u0, v0, u1, v1, mask.shape[1]):
        flat[ids.astype(np.intp)] = True  # an intp index scatters faster than int32


def exit_parameter(start: np.ndarray, d: np.ndarray, width: int, height: int) -> np.ndarray:
    """Segment parameter where ``start + t d`` leaves ``[0, width) x [0, height)`` (slab test),
    pulled in slightly so the point stays inside."""
    with unbounded_division():
        tu = np.where(d[:, 0] > 0, (width - start[:, 0]) / d[:, 0],
                      np.where(d[:, 0] < 0, -start[:, 0] / d[:, 0], np.inf))
        tv = np.where(d[:, 1] > 0, (height - start[:, 1]) / d[:, 1],
                      np.where(d[:, 1] < 0, -start[:, 1] / d[:, 1], np.inf))
    return np.minimum(tu, tv) * (1.0 - 1e-9)


def sorted_unique(a: np.ndarray) -> np.ndarray:
    """``np.unique`` of a 1-D int array (sorted), by a sort (cheaper for a scan's thousand ids
    than numpy 2's hashing unique, which sorts afterwards anyway)."""
    s = np.sort(a)
    if s.size > 1:
        s = s[np.concatenate(([True], s[1:] != s[:-1]))]
    return s
