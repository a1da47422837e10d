"""The reference for bench_occupancy.py: a plain compiled traversal of the same rays.

A short C function (Amanatides & Woo's DDA, one ray after the other: each cell before the end
gets the miss log-odds, the end cell the hit's, clamped, in a float32 grid), compiled with gcc
into a temporary directory when the benchmark runs and called through ctypes. It does none of
the rest of the scan update (no once-per-scan rule, no static/moving classification, no moving
objects): it is the floor of what one core does with these rays.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import tempfile

import numpy as np

__all__ = ["compile_dda", "scan_rays"]

C_SOURCE = r"""
#include <math.h>
#include <stdint.h>

static inline void add(float *ls, long id, float d, float lo, float hi) {
    float x = ls[id] + d;
    ls[id] = x < lo ? lo : (x > hi ? hi : x);
}

void dda(long n, const double *u0, const double *v0, const double *u1, const double *v1,
         const uint8_t *hit, long width, long height, float *ls,
         float l_miss, float l_hit, float lo, float hi) {
    for (long r = 0; r < n; r++) {
        double x = u0[r], y = v0[r], dx = u1[r] - x, dy = v1[r] - y;
        long ix = (long)floor(x), iy = (long)floor(y);
        long ex = (long)floor(u1[r]), ey = (long)floor(v1[r]);
        long sx = dx > 0 ? 1 : -1, sy = dy > 0 ? 1 : -1;
        double tdx = dx != 0 ? fabs(1.0 / dx) : INFINITY;
        double tdy = dy != 0 ? fabs(1.0 / dy) : INFINITY;
        double tmx = dx > 0 ? (ix + 1 - x) * tdx : (dx < 0 ? (x - ix) * tdx : INFINITY);
        double tmy = dy > 0 ? (iy + 1 - y) * tdy : (dy < 0 ? (y - iy) * tdy : INFINITY);
        long steps = labs(ex - ix) + labs(ey - iy);
        for (long k = 0; k < steps; k++) {
            if (ix >= 0 && ix < width && iy >= 0 && iy < height)
                add(ls, iy * width + ix, l_miss, lo, hi);
            if (tmx < tmy) { tmx += tdx; ix += sx; } else { tmy += tdy; iy += sy; }
        }
        if (ex >= 0 && ex < width && ey >= 0 && ey < height)
            add(ls, ey * width + ex, hit[r] ? l_hit : l_miss, lo, hi);
    }
}
"""


def compile_dda():
    """``(dda, why)``: the compiled C function (ctypes), or None and the reason (no gcc, or
    gcc failed)."""
    gcc = shutil.which("gcc")
    if gcc is None:
        return None, "gcc not found"
    tmp = tempfile.mkdtemp(prefix="cpad_dda_")
    src, lib = os.path.join(tmp, "dda.c"), os.path.join(tmp, "dda.so")
    with open(src, "w") as f:
        f.write(C_SOURCE)
    r = subprocess.run([gcc, "-O2", "-shared", "-fPIC", "-o", lib, src, "-lm"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        return None, f"gcc failed: {r.stderr.strip()[:200]}"
    fn = ctypes.CDLL(lib).dda
    dp = ctypes.POINTER(ctypes.c_double)
    fn.argtypes = [ctypes.c_long, dp, dp, dp, dp, ctypes.POINTER(ctypes.c_uint8), ctypes.c_long,
                   ctypes.c_long, ctypes.POINTER(ctypes.c_float), ctypes.c_float,
                   ctypes.c_float, ctypes.c_float, ctypes.c_float]
    fn.restype = None

    def dda(rays, width: int, height: int, ls: np.ndarray, sensor) -> None:
        u0, v0, u1, v1, hit = rays
        p = [np.ascontiguousarray(a, dtype=float) for a in (u0, v0, u1, v1)]
        h = np.ascontiguousarray(hit, dtype=np.uint8)
        fn(len(h), *(a.ctypes.data_as(dp) for a in p), h.ctypes.data_as(ctypes.POINTER(
            ctypes.c_uint8)), width, height, ls.ctypes.data_as(ctypes.POINTER(ctypes.c_float)),
           sensor.l_miss, sensor.l_hit, sensor.l_min, sensor.l_max)
    return dda, ""


def scan_rays(spec, scan) -> tuple[np.ndarray, ...]:
    """The rays the grid casts for one scan, in cell units: starts, ends (cut at the grid's
    edge, as OccupancyGrid.insert_scan cuts them) and whether each ends in a hit."""
    from occupancy._raycast import exit_parameter

    t, pose, angles, ranges, max_range = (scan.t, scan.pose, scan.angles, scan.ranges,
                                          scan.max_range) if hasattr(scan, "pose") else scan
    x, y, yaw = pose
    res = spec.resolution
    su, sv = spec.to_grid_frame([(x, y)])[0] / res
    rng = np.asarray(ranges, dtype=float)
    keep = ~np.isnan(rng) & (rng >= 0)
    rng, ang = rng[keep], np.asarray(angles, dtype=float)[keep]
    is_hit = rng < max_range
    length = np.where(is_hit, rng, max_range) / res
    theta = ang + (yaw - spec.origin[2])
    d = np.column_stack([np.cos(theta) * length, np.sin(theta) * length])
    t_exit = exit_parameter(np.array([[su, sv]]), d, spec.width, spec.height)
    is_hit &= t_exit >= 1.0
    scale = np.minimum(t_exit, 1.0)
    n = len(rng)
    return (np.full(n, su), np.full(n, sv), su + d[:, 0] * scale, sv + d[:, 1] * scale,
            is_hit)
