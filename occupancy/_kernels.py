"""Compiled (numba) versions of the scan update's two inner loops, with the numpy code of
:mod:`occupancy._raycast` and :meth:`occupancy.OccupancyGrid._apply` as the fallback.

:func:`mark_free_cells` marks the cells of :func:`occupancy._raycast.free_cell_ids` and
:func:`apply_update` adds one scan's log-odds to both layers. Each repeats the numpy code's
floating-point operations one by one, in the same order, so the grids come out bit for bit
the same (``tests/test_occupancy_kernels.py`` runs both): along one axis of one ray the k-th
crossing's other coordinate is ``base + g * db`` where ``g`` is the crossing's place in the
numpy code's flat output (rays that rise along the other axis first, then the falling ones, in
ray order) and ``base = b_at0 + snap - start * db``; the numpy code's int32 ids wrap only in
intermediates, so exact int64 arithmetic gives the same ids.

numba is optional (the ``fast`` extra): :func:`kernels` imports it on first use (never when
``occupancy`` is imported), compiles with ``cache=True`` (the machine code is kept beside
this file, so later processes load it in a fraction of a second) and returns None when numba
is missing or fails to compile.
"""

from __future__ import annotations

import logging
import math

import numpy as np

__all__ = ["kernels", "active", "START_AFTER", "mark_free_cells", "apply_update", "close_pairs", "neighbourhood",
           "not_seen_through", "fill_disc", "components",
           "beam_ends", "widest_gap"]

log = logging.getLogger(__name__)

_compiled: dict = {}

#: scans of this process (with ``compiled`` asked for) before the kernels are used: a short
#: run (a test, a few seconds of simulation) never imports numba nor loads its machine code
#: (about 0.5 s), a long one uses them from there on (the results are the same either way)
START_AFTER = 30
_asked = [0]


def active(compiled: bool) -> bool:
    """Whether this scan runs the compiled kernels: ``compiled`` asked, numba there, and
    :data:`START_AFTER` scans asked for them before in this process."""
    if not compiled:
        return False
    _asked[0] += 1
    return _asked[0] > START_AFTER and kernels() is not None


def kernels():
    """The module of compiled kernels (:mod:`occupancy._kernels_nb`), or None without numba."""
    if "k" not in _compiled:
        try:
            _compiled["k"] = _compile()
        except Exception as e:  # ImportError, or a numba that cannot compile here
            log.info("occupancy: compiled kernels unavailable (%s); using numpy", e)
            _compiled["k"] = None
    return _compiled["k"]


def _compile():
    """The kernels' module, each kernel run once on a tiny problem (with the argument types
    of the real calls), so that a numba that cannot compile here fails now, inside
    :func:`kernels`, and the numpy code takes over."""
    import importlib

    nb = importlib.import_module(f"{__package__}._kernels_nb")   # imports numba
    f64, i64, f32 = np.float64, np.int64, np.float32
    one = np.ones(1, f64)
    grid = np.zeros((2, 2), f32)
    seen = np.zeros((2, 2), bool)
    nb.mark_free(seen.reshape(-1), 2, one * 0.5, one * 0.5, one * 1.5, one * 1.5)
    nb.apply(grid.reshape(-1), grid.copy().reshape(-1), seen.reshape(-1), 2, 0, 0, seen,
             np.zeros(0, i64), np.zeros(0, i64), np.zeros(11, f32))
    nb.neighbourhood(np.zeros(1, i64), grid.reshape(-1), seen.reshape(-1), 2, 2, 1)
    nb.close_pairs(one, one, 1.0)
    nb.components(2, np.zeros((0, 2), i64))
    nb.fill_disc(seen, 1.0, 1.0, 0.5)
    nb.beam_ends(0.5, 0.5, one, one, 2, 2)
    nb.widest_gap(np.zeros(2, f64))
    nb.not_seen_through(one, one, one, one, grid.reshape(-1), seen.reshape(-1), 2, 2, 1, f32(0))
    return nb


def beam_ends(su: float, sv: float, du: np.ndarray, dv: np.ndarray, width: int, height: int):
    """``(t_exit, eu, ev)``: where the beams from ``(su, sv)`` along ``(du, dv)`` [cells] leave
    the ``width`` x ``height`` grid (``occupancy._raycast.exit_parameter``) and their ends cut
    there, ``su + du * min(t_exit, 1)``; compiled, None without numba."""
    k = kernels()
    if k is None:
        return None
    return k.beam_ends(float(su), float(sv), np.ascontiguousarray(du, dtype=float),
                       np.ascontiguousarray(dv, dtype=float), int(width), int(height))


def widest_gap(a: np.ndarray) -> float | None:
    """The widest gap between neighbouring angles of ``a`` (in [0, 2 pi), the gap across 2 pi
    included), compiled; None without numba."""
    k = kernels()
    if k is None:
        return None
    return float(k.widest_gap(np.ascontiguousarray(a, dtype=float)))


def mark_free_cells(mask: np.ndarray, u0, v0, u1, v1) -> None:
    """:func:`occupancy._raycast.mark_free_cells`, compiled (numpy without numba)."""
    k = kernels()
    if k is None:
        from ._raycast import mark_free_cells as numpy_mark

        numpy_mark(mask, u0, v0, u1, v1)
        return
    if mask.ndim != 2 or mask.dtype != bool or not mask.flags.c_contiguous:
        raise ValueError(f"mask must be a C-contiguous 2-D bool array, got {mask.dtype} "
                         f"{mask.shape}")
    u1 = np.ascontiguousarray(u1, dtype=float)
    v1 = np.ascontiguousarray(v1, dtype=float)
    u0 = np.ascontiguousarray(np.broadcast_to(np.asarray(u0, dtype=float), u1.shape))
    v0 = np.ascontiguousarray(np.broadcast_to(np.asarray(v0, dtype=float), u1.shape))
    k.mark_free(mask.reshape(-1), mask.shape[1], u0, v0, u1, v1)


def apply_update(ls, ld, obs, window, free_w, static_l, moving_l, consts) -> bool:
    """Add a scan to the ``window`` (row and column slices) of the C-contiguous grids ``ls``,
    ``ld`` (float32) and ``obs`` (bool) in place, as ``OccupancyGrid._apply`` does; False
    (nothing done) without numba. ``consts`` (float32): l_miss, d_miss, l_hit, d_static_hit,
    d_moving_hit, l_min, l_max, d_min, d_max, unused, absorb * l_hit."""
    k = kernels()
    if k is None:
        return False
    k.apply(ls.reshape(-1), ld.reshape(-1), obs.reshape(-1), ls.shape[1], window[0].start,
            window[1].start, free_w, np.ascontiguousarray(static_l, dtype=np.int64),
            np.ascontiguousarray(moving_l, dtype=np.int64), consts)
    return True


#: at most this many moving cells are paired by testing every pair (else a KD-tree)
PAIR_ALL_MAX = 4096


def close_pairs(cells: np.ndarray, r: float, compiled: bool = True) -> np.ndarray:
    """Pairs (i < j) of the integer ``cells`` (N, 2) at most ``r`` apart, (M, 2) int64 in
    no particular order: every pair tested (compiled) for a few thousand cells, else (or
    ``compiled=False``) scipy's KD-tree (the same set)."""
    k = kernels() if compiled else None
    if k is None or len(cells) > PAIR_ALL_MAX:
        from scipy.spatial import cKDTree

        return cKDTree(cells).query_pairs(r, output_type="ndarray")
    c = np.asarray(cells, dtype=float)
    return k.close_pairs(np.ascontiguousarray(c[:, 0]), np.ascontiguousarray(c[:, 1]),
                         float(r))


def neighbourhood(hit_g: np.ndarray, ls: np.ndarray, obs: np.ndarray, m: int):
    """``(neigh, seen)`` of ``OccupancyGrid._classify_hits``, compiled; None without numba."""
    k = kernels()
    if k is None:
        return None
    h, w = ls.shape
    return k.neighbourhood(np.ascontiguousarray(hit_g, dtype=np.int64), ls.reshape(-1),
                           obs.reshape(-1), w, h, m)


def not_seen_through(eu, ev, ch, sh, ls: np.ndarray, obs: np.ndarray, behind: int,
                     l_free: float) -> np.ndarray | None:
    """The "seen through before" test of ``OccupancyGrid.insert_scan`` per hit beam
    (ends ``eu``, ``ev`` [cells], directions ``ch``, ``sh``), compiled; None without numba."""
    k = kernels()
    if k is None:
        return None
    h, w = ls.shape
    return k.not_seen_through(*(np.ascontiguousarray(a, dtype=float) for a in (eu, ev, ch, sh)),
                              ls.reshape(-1), obs.reshape(-1), w, h, int(behind),
                              np.float32(l_free))


def fill_disc(mask: np.ndarray, u0: float, v0: float, rho: float,
              compiled: bool = True) -> None:
    """Set the cells of ``mask`` whose nearest point lies within ``rho`` of ``(u0, v0)``
    (compiled, or numpy without numba or with ``compiled=False``: the same cells)."""
    k = kernels() if compiled else None
    if k is not None:
        k.fill_disc(mask, float(u0), float(v0), float(rho))
        return
    h, w = mask.shape
    x0, x1 = max(int(math.floor(u0 - rho)), 0), min(int(math.floor(u0 + rho)), w - 1)
    y0, y1 = max(int(math.floor(v0 - rho)), 0), min(int(math.floor(v0 + rho)), h - 1)
    xs = np.arange(x0, x1 + 1, dtype=float)
    ys = np.arange(y0, y1 + 1, dtype=float)
    dx = np.maximum(np.maximum(xs - u0, u0 - (xs + 1.0)), 0.0)
    dy = np.maximum(np.maximum(ys - v0, v0 - (ys + 1.0)), 0.0)
    mask[y0:y1 + 1, x0:x1 + 1] |= (dy * dy)[:, None] + (dx * dx)[None, :] < rho * rho


def components(n: int, pairs: np.ndarray) -> np.ndarray | None:
    """Component labels numbered by each component's smallest node, compiled; None without
    numba."""
    k = kernels()
    if k is None:
        return None
    return k.components(n, np.ascontiguousarray(pairs, dtype=np.int64).reshape(-1, 2))
