"""The numba kernels of :mod:`occupancy._kernels` (imported only by its ``kernels()``: this
module imports numba). Module-level functions, so that ``cache=True`` keeps their machine code
between processes."""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["mark_free", "apply"]

#: [cells] as ``occupancy._raycast._SNAP`` (checked by the tests)
_SNAP = 1e-9

jit = numba.njit(cache=True, nogil=True)


@jit
def t_last(a0, a1):
    fa0 = math.floor(a0)
    n = abs(math.floor(a1) - fa0)
    if n <= 0:
        return -1.0
    da = a1 - a0
    pos = 1.0 if da > 0 else 0.0
    step = 1.0 if da > 0 else -1.0
    return (fa0 + pos + step * (n - 1) - a0) / da


@jit
def axis(flat, a0, a1, b0, b1, drop, a_stride, b_stride):
    """The crossings of one axis (``_raycast._axis_ids``), marked in ``flat``."""
    m = a0.size
    b_max = 0.0
    for r in range(m):
        b_max = max(b_max, b0[r], b1[r])
    b_max_cell = math.floor(b_max)
    size = flat.size
    for falling in (False, True):
        snap = -_SNAP if falling else _SNAP
        start_i = 0
        for r in range(m):
            fa0 = math.floor(a0[r])
            da = a1[r] - a0[r]
            n = int(abs(math.floor(a1[r]) - fa0))
            pos = da > 0
            if n > 0:
                t0 = (fa0 + (1.0 if pos else 0.0) - a0[r]) / da
                dt = (1.0 if pos else -1.0) / da
            else:
                t0 = 0.0
                dt = 0.0
            db = dt * (b1[r] - b0[r])
            if (db < 0) != falling:
                continue
            ng = n - (1 if drop[r] else 0)
            if ng <= 0:
                continue
            b_at0 = b0[r] + t0 * (b1[r] - b0[r])
            base = b_at0 + snap - float(start_i) * db
            stg = 1 if pos else -1
            ia0 = int(fa0) + stg
            for k in range(ng):
                b = base + float(start_i + k) * db
                if falling:
                    ib = int(max(math.ceil(b), 1.0)) - 1
                else:
                    ib = int(min(b, b_max_cell))
                cid = (ia0 + stg * k) * a_stride + ib * b_stride
                if 0 <= cid < size:
                    flat[cid] = True
            start_i += ng


@jit
def mark_free(flat, width, u0, v0, u1, v1):
    m = u1.size
    drop_x = np.zeros(m, np.bool_)
    drop_y = np.zeros(m, np.bool_)
    for r in range(m):
        tlx = t_last(u0[r], u1[r])
        tly = t_last(v0[r], v1[r])
        drop_x[r] = tlx >= 0 and tlx >= tly
        drop_y[r] = tly >= 0 and tly >= tlx
        if tlx >= 0 or tly >= 0:
            cid = int(v0[r]) * width + int(u0[r])
            if 0 <= cid < flat.size:
                flat[cid] = True
    one = np.int64(1)
    axis(flat, u0, u1, v0, v1, drop_x, one, np.int64(width))
    axis(flat, v0, v1, u0, u1, drop_y, np.int64(width), one)


@jit
def apply(ls, ld, obs, free_w, kind, c):
    """Both layers of a window: ``kind`` 1 a static hit, 2 a motion hit, else free_w's
    miss or nothing; ``c`` the float32 constants (see :func:`occupancy._kernels.apply_update`)."""
    h, w = free_w.shape
    zero = np.float32(0.0)
    for i in range(h):
        for j in range(w):
            kk = kind[i * w + j]
            if kk == 1:
                ds, dd = c[2], c[3]
            elif kk == 2:
                ds = np.float32(c[10] * (1.0 if obs[i, j] else 0.0))
                dd = c[4]
            elif free_w[i, j]:
                ds, dd = c[0], c[1]
            else:
                ds, dd = zero, zero
            x = ls[i, j] + ds
            x = c[5] if x < c[5] else x
            ls[i, j] = c[6] if x > c[6] else x
            y = ld[i, j] + dd
            y = c[7] if y < c[7] else y
            ld[i, j] = c[8] if y > c[8] else y
            if kk == 1 or free_w[i, j]:
                obs[i, j] = True
