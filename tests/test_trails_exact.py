"""Exact trail tables (cpad._trail_exact through cpad._trails.trail_table(s)): at a crossing the
table follows the exact bound to within its resolution and never above it, and on a LaCAM plan
(a cap that names its knots) every pair of places the two tables of a region allow is clear."""

from __future__ import annotations

import math

import numpy as np
import pytest

import cpad
from cpad import _trails as T
from cpad.planning.timed import solve_on_grid

KW = dict(margin=0.05, stopping_distance=0.25)


@pytest.mark.parametrize("angle", [90.0, 60.0, 0.0])
def test_the_table_is_the_exact_bound_to_within_its_resolution(angle):
    """The follower drives along x through the origin; the leader through the origin at
    ``angle`` (0: the same road, ahead of it). While the leader is at b, the exact bound is the
    first follower place within R of the leader's road from b on."""
    R = 0.65
    fol = cpad.geometry.Path([(-3.0, 0.0), (3.0, 0.0)])
    a = math.radians(angle)
    lead = cpad.geometry.Path([(-3 * math.cos(a), -3 * math.sin(a)),
                               (3 * math.cos(a), 3 * math.sin(a))]) if angle else \
        cpad.geometry.Path([(-1.0, 0.0), (5.0, 0.0)])
    rows = T.trail_table(fol, (0.0, fol.length), lead, (0.0, lead.length), R)
    tr = cpad.Trail("f", "l", 0, *rows)
    u = np.linspace(0.0, fol.length, 2401)
    v = np.linspace(0.0, lead.length, 2401)
    F, L = fol.point_at(u), lead.point_at(v)
    near = np.hypot(F[:, None, 0] - L[None, :, 0], F[:, None, 1] - L[None, :, 1]) < R
    last = np.where(near.any(axis=1), np.where(near, v[None, :], -1.0).max(axis=1), -1.0)
    for b in np.linspace(0.0, lead.length, 121):
        hit = last >= b           # follower places within R of the leader's road from b on
        exact = u[hit.argmax()] if hit.any() else math.inf
        got = T.trail_limit(tr, b)
        assert got <= exact + 3e-3                      # safe (up to the check's own grid)
        if math.isfinite(exact):
            assert got >= exact - T.RESOLUTION - 5e-3   # and no more than a step behind


def test_every_state_the_tables_of_a_lacam_plan_allow_is_clear():
    rng = np.random.default_rng(3)
    free = rng.random((8, 8)) > 0.15
    cells = [tuple(map(int, c)) for c in np.argwhere(free)[:, ::-1]]
    pick = rng.permutation(len(cells))
    k = 10
    S = {f"r{i}": (cells[pick[i]][0] + .5, cells[pick[i]][1] + .5) for i in range(k)}
    G = {f"r{i}": (cells[pick[k + i]][0] + .5, cells[pick[k + i]][1] + .5) for i in range(k)}
    tp = solve_on_grid(free, S, G, 0.45, seed=0, time_limit=10, speeds=1.0, **KW)
    c = tp.coordination
    assert tp.ok and c.trails
    by = {(t.robot, t.leader, t.region): t for t in c.trails}
    checked = 0
    for reg in c.regions:
        ta, tb = by.get((reg.a, reg.b, reg.id)), by.get((reg.b, reg.a, reg.id))
        if ta is None and tb is None:
            continue
        R = c.footprints[reg.a].radius + c.footprints[reg.b].radius + c.margin
        pa, pb = c.paths[reg.a], c.paths[reg.b]
        ia, ib = reg.interval(reg.a), reg.interval(reg.b)
        xa = np.linspace(max(0.0, ia.lo - 0.1), min(pa.length, ia.hi + 0.1), 120)
        xb = np.linspace(max(0.0, ib.lo - 0.1), min(pb.length, ib.hi + 0.1), 120)
        A, B = pa.point_at(xa), pb.point_at(xb)
        D = np.hypot(A[:, None, 0] - B[None, :, 0], A[:, None, 1] - B[None, :, 1])
        la = np.array([T.trail_limit(ta, v) if ta else math.inf for v in xb])
        lb = np.array([T.trail_limit(tb, x) if tb else math.inf for x in xa])
        both = (xa[:, None] <= la[None, :] + 1e-9) & (xb[None, :] <= lb[:, None] + 1e-9)
        assert not (both & (D < R - 1e-6)).any(), reg.id
        checked += 1
    assert checked >= 5
