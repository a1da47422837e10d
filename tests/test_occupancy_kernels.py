"""The compiled scan update (numba, occupancy._kernels) gives bit for bit the grids of the numpy
code, and the numpy code is used when numba is missing."""

from __future__ import annotations

import importlib.util
import math
import sys

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from occupancy import GridSpec, OccupancyGrid
from occupancy import _kernels, _raycast

needs_numba = pytest.mark.skipif(importlib.util.find_spec("numba") is None,
                                 reason="numba not installed")


@pytest.fixture(autouse=True, scope="module")
def _kernels_from_the_first_scan():
    saved = _kernels.START_AFTER
    _kernels.START_AFTER = 0
    yield
    _kernels.START_AFTER = saved


def test_a_short_run_does_not_import_numba():
    import subprocess

    code = ("import sys, numpy as np; from occupancy import GridSpec, OccupancyGrid; "
            "g = OccupancyGrid(GridSpec(0.05, 100, 100, (0.0, 0.0, 0.0))); "
            "a = np.linspace(-3.1, 3.1, 90); "
            "[g.insert_scan((2.5, 2.5, 0.0), a, np.full(90, 1.0), 4.0) for _ in range(5)]; "
            "print('numba' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def _rays(rng, n, size):
    """Rays from random starts, from lattice points and along 45 degrees (exact corners),
    short ones inside one cell too, in cell units inside a size x size window."""
    u0 = rng.uniform(0, size, n)
    v0 = rng.uniform(0, size, n)
    lattice = rng.random(n) < 0.3
    u0[lattice], v0[lattice] = np.floor(u0[lattice]), np.floor(v0[lattice])
    ang = rng.uniform(-math.pi, math.pi, n)
    diag = rng.random(n) < 0.3
    ang[diag] = rng.integers(0, 8, int(diag.sum())) * (math.pi / 4)
    length = np.where(rng.random(n) < 0.1, rng.uniform(0, 1, n), rng.uniform(0, size, n))
    u1 = np.clip(u0 + length * np.cos(ang), 0, np.nextafter(size, 0))
    v1 = np.clip(v0 + length * np.sin(ang), 0, np.nextafter(size, 0))
    return u0, v0, u1, v1


@needs_numba
@settings(max_examples=15, deadline=None, derandomize=True)
@given(st.integers(0, 2**32 - 1), st.integers(1, 300))
def test_compiled_traversal_marks_the_cells_of_the_numpy_one(seed, n):
    rng = np.random.default_rng(seed)
    u0, v0, u1, v1 = _rays(rng, n, 64)
    a = np.zeros((64, 64), bool)
    b = np.zeros((64, 64), bool)
    _raycast.mark_free_cells(a, u0, v0, u1, v1)
    _kernels.mark_free_cells(b, u0, v0, u1, v1)
    assert np.array_equal(a, b)
    one = np.zeros((64, 64), bool)   # one sensor origin (scalars) as the grid passes it
    _kernels.mark_free_cells(one, u0[0], v0[0], u1, v1)
    ref = np.zeros((64, 64), bool)
    _raycast.mark_free_cells(ref, u0[0], v0[0], u1, v1)
    assert np.array_equal(one, ref)


@needs_numba
@settings(max_examples=6, deadline=None, derandomize=True)
@given(st.integers(0, 2**32 - 1), st.booleans(), st.booleans())
def test_compiled_grid_is_the_numpy_grid(seed, open_space, odd_layers):
    """Whole scan updates (hits, misses, motion hits, clamping; starting layers outside the
    clamping bounds too): the same layers, cells and moving cells either way."""
    rng = np.random.default_rng(seed)
    spec = GridSpec(0.05, 240, 200, (0.0, 0.0, 0.0))
    layers = None
    if odd_layers:
        layers = (rng.uniform(-6, 6, spec.shape), rng.uniform(-6, 6, spec.shape),
                  rng.random(spec.shape) < 0.5)
    fast = OccupancyGrid(spec, layers=layers)
    plain = OccupancyGrid(spec, layers=layers)
    plain.compiled = False
    n = 720
    ang = np.linspace(-math.pi, math.pi, n, endpoint=False)
    for k in range(4):
        pose = (rng.uniform(2, 10), rng.uniform(2, 8), rng.uniform(-3, 3))
        r = np.full(n, 10.0) if open_space else rng.uniform(0.5, 12.0, n)
        if k == 3:   # something moving: returns inside the space seen free before
            r[:40] = rng.uniform(0.5, 2.0, 40)
        a = fast.insert_scan(pose, ang, r, 10.0, t=float(k))
        b = plain.insert_scan(pose, ang, r, 10.0, t=float(k))
        assert np.array_equal(a.free_cells, b.free_cells)
        assert np.array_equal(a.hit_cells, b.hit_cells)
        assert np.array_equal(a.moving_cells, b.moving_cells)
    assert np.array_equal(fast.logodds, plain.logodds)
    assert np.array_equal(fast.dynamic_logodds, plain.dynamic_logodds)
    assert np.array_equal(fast.observed, plain.observed)


@needs_numba
def test_snap_is_the_numpy_codes():
    from occupancy import _kernels_nb

    assert _kernels_nb._SNAP == _raycast._SNAP


def test_without_numba_the_numpy_code_runs(monkeypatch):
    monkeypatch.setitem(sys.modules, "numba", None)   # `import numba` raises ImportError
    monkeypatch.setitem(sys.modules, "occupancy._kernels_nb", None)
    monkeypatch.setattr(_kernels, "_compiled", {})
    assert _kernels.kernels() is None
    spec = GridSpec(0.05, 200, 200, (0.0, 0.0, 0.0))
    grid, ref = OccupancyGrid(spec), OccupancyGrid(spec)
    ref.compiled = False
    ang = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    for g in (grid, ref):
        g.insert_scan((5.0, 5.0, 0.0), ang, np.full(360, 3.0), 10.0)
    assert np.array_equal(grid.logodds, ref.logodds) and (grid.logodds < 0).any()
    assert bool(grid.is_free([(6.0, 5.0)])[0]) and not bool(grid.is_free([(8.0, 5.0)])[0])


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(1, 40), st.lists(st.tuples(st.integers(0, 39), st.integers(0, 39)),
                                    max_size=60))
def test_moving_cell_components_are_numbered_by_their_smallest_cell(n, edges):
    from occupancy.moving_cells import connected_components

    pairs = np.array([(a, b) for a, b in edges if a < n and b < n and a != b],
                     dtype=np.int64).reshape(-1, 2)
    root = list(range(n))

    def find(x):
        while root[x] != x:
            x = root[x]
        return x

    for a, b in pairs.tolist():
        ra, rb = find(a), find(b)
        root[max(ra, rb)] = min(ra, rb)
    firsts = sorted({find(x) for x in range(n)})
    want = [firsts.index(find(x)) for x in range(n)]
    assert connected_components(n, pairs).tolist() == want
    assert connected_components(n, pairs, compiled=False).tolist() == want
