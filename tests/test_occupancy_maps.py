"""occupancy: static-map queries for planners (free space, clearance, inflation, ray casts) and
map I/O (map_server PGM + YAML, nav_msgs/OccupancyGrid int8), picture."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from occupancy import GridSpec, OccupancyGrid, StaticMap
from occupancy.io import (MapFileError, OccupancyGridMsg, from_occupancy_grid, read_map, read_pgm,
                          to_occupancy_grid, write_map, write_pgm)


def _box_map(res=0.1) -> StaticMap:
    """A 10 m x 8 m map, all observed free, with a 1 m x 1 m block at [4, 5] x [3, 4] and an
    unknown strip at x > 9 m."""
    spec = GridSpec(res, int(10 / res), int(8 / res), (-1.0, -2.0, 0.0))
    p = np.zeros(spec.shape, dtype=np.float32)
    obs = np.ones(spec.shape, dtype=bool)
    x = spec.cell_to_world(np.column_stack([np.arange(spec.width), np.zeros(spec.width, int)]))[:, 0]
    y = spec.cell_to_world(np.column_stack([np.zeros(spec.height, int), np.arange(spec.height)]))[:, 1]
    X, Y = np.meshgrid(x, y)
    p[(X > 4) & (X < 5) & (Y > 3) & (Y < 4)] = 0.9
    obs[X > 8] = False
    return StaticMap(spec, p, obs)


def test_world_cell_round_trip_and_ros_origin():
    spec = GridSpec(0.05, 100, 80, (2.0, -1.0, 0.0))
    assert spec.world_to_cell([(2.0, -1.0)]).tolist() == [[0, 0]]  # origin is cell (0,0)'s corner
    assert spec.world_to_cell([(2.049, -0.951)]).tolist() == [[0, 0]]
    assert spec.world_to_cell([(2.051, -1.001)]).tolist() == [[1, -1]]
    c = np.array([[0, 0], [99, 79], [13, 7]])
    assert np.array_equal(spec.world_to_cell(spec.cell_to_world(c)), c)
    assert spec.cell_to_world([(0, 0)])[0].tolist() == pytest.approx([2.025, -0.975])
    rot = GridSpec(0.1, 50, 50, (1.0, 1.0, math.pi / 2))  # grid x axis along world y
    assert rot.world_to_cell([(0.95, 1.05)]).tolist() == [[0, 0]]
    assert rot.contains([(1.05, 1.05)]).tolist() == [False]
    with pytest.raises(ValueError, match="points"):
        spec.world_to_cell([(np.nan, 0.0)])


def test_free_clearance_and_inflation():
    sm = _box_map()
    pts = np.array([(4.5, 3.5), (3.0, 3.5), (2.0, 0.0), (8.5, 0.0), (20.0, 0.0)])
    assert sm.is_free(pts).tolist() == [False, True, True, False, False]
    assert sm.is_free(pts, unknown_is_free=True).tolist() == [False, True, True, True, False]
    c = sm.clearance(pts)
    # (3.05, 3.55) cell centre to the block's nearest cell centre (4.05, 3.55): 1.0 m, less half
    # a cell.
    assert c[1] == pytest.approx(0.95, abs=1e-9)
    assert c[0] == 0.0 and c[4] == 0.0
    # Unknown counts as blocked by default (x > 8 m, and beyond the map's edge).
    assert sm.clearance([(7.55, -1.45)])[0] == pytest.approx(0.45, abs=1e-9)
    assert sm.clearance([(7.55, -1.45)], unknown_is_free=True)[0] > 2.0
    free_r = sm.inflated_free(0.5)
    assert free_r.sum() < sm.free.sum()
    # The identity from the docstring: is_free(p, r) == clearance(p) >= r on free cells.
    rng = np.random.default_rng(0)
    q = np.column_stack([rng.uniform(-1, 9, 500), rng.uniform(-2, 6, 500)])
    for r in (0.2, 0.5, 1.0):
        expect = sm.is_free(q) & (sm.clearance(q) >= r)
        assert np.array_equal(sm.is_free(q, r), expect)
    with pytest.raises(ValueError, match="radius"):
        sm.is_free(q, -1.0)


def test_cast_rays_against_block():
    sm = _box_map()
    r = sm.cast_rays((2.05, 3.55), [0.0, math.pi, math.pi / 2], 10.0)
    assert r[0] == pytest.approx(4.0 - 2.05, abs=1e-9)  # enters the block's first cell at x = 4.0
    assert r[1] == pytest.approx(10.0)  # leaves the map: no return
    assert r[2] == pytest.approx(10.0)
    assert sm.cast_rays((4.55, 3.55), [0.0], 5.0)[0] == 0.0  # starts inside
    ru = sm.cast_rays((2.05, 3.55), [math.pi / 2 - 1.2], 10.0, unknown_is_occupied=True)
    assert ru[0] < 10.0
    with pytest.raises(ValueError, match="differ in length"):
        sm.cast_rays(np.zeros((3, 2)), [0.0, 1.0], 5.0)


@settings(max_examples=15, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(0.5, 3.5), st.floats(0.5, 2.5))
def test_cast_rays_matches_a_mapped_scan(theta, x, y):
    """Scan a room, then cast the same rays into the map: the ranges agree to about a cell
    (rays that graze a wall may see it a little later, where grazing beams cleared its cells)."""
    g = OccupancyGrid(GridSpec(0.05, 120, 100, (0.0, 0.0, 0.0)))
    ang = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    # Walls: a rectangle [0.21, 5.79] x [0.21, 4.79] (off the cell edges: a wall exactly on an
    # edge rounds into either row).
    from occupancy.testing import cast_scan

    walls = np.array([[0.21, 0.21, 5.79, 0.21], [5.79, 0.21, 5.79, 4.79],
                      [5.79, 4.79, 0.21, 4.79], [0.21, 4.79, 0.21, 0.21]])
    for _ in range(3):
        rr, _ = cast_scan((x, y, theta), ang, 8.0, walls)
        g.insert_scan((x, y, theta), ang, rr, 8.0)
    cast = g.cast_rays((x, y), ang + theta, 8.0)
    # A cast stops where the ray enters the first occupied cell: never beyond the true range (to
    # rounding); short of it by up to the ray's path across the wall's row of cells, which grows
    # as the ray gets more oblique (res / sin(incidence)).
    err = rr - cast
    assert err.min() >= -1e-9
    assert np.median(err) <= 0.05 and np.mean(err <= 0.05 * math.sqrt(2)) >= 0.8
    assert err.max() < 0.5


# --- I/O ----------------------------------------------------------------------------------------
def test_pgm_yaml_round_trip(tmp_path):
    sm = _box_map(res=0.05)
    img = write_map(sm, tmp_path / "lab.yaml")
    assert img.name == "lab.pgm" and img.read_bytes().startswith(b"P5")
    back = read_map(tmp_path / "lab.yaml")
    assert back.spec == sm.spec
    assert np.array_equal(back.occupied, sm.occupied)
    assert np.array_equal(back.free, sm.free)
    assert np.array_equal(back.unknown, sm.unknown)
    # Picture orientation: the image's top row is the map's highest y.
    raw = read_pgm(img)
    assert raw.shape == sm.spec.shape
    expect_top = np.where(sm.occupied[-1], 0, np.where(sm.free[-1], 254, 205))
    assert np.array_equal(raw[0], expect_top)
    # The block sits at y in [3, 4] of [-2, 6]: pixel rows counted from the top.
    block_rows = np.flatnonzero((raw == 0).any(axis=1))
    y_of_row = sm.spec.origin[1] + (sm.spec.height - 0.5 - block_rows) * sm.spec.resolution
    assert y_of_row.min() > 3.0 and y_of_row.max() < 4.0


def test_read_map_server_variants(tmp_path):
    # A 3 x 2 map: values chosen around the thresholds; negate and modes.
    img = np.array([[0, 100, 254], [205, 128, 255]], dtype=np.uint8)
    write_pgm(tmp_path / "m.pgm", img)
    (tmp_path / "t.yaml").write_text(
        "image: m.pgm  # comment\nresolution: 0.5\norigin: [1.0, 2.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    m = read_map(tmp_path / "t.yaml")
    assert m.spec == GridSpec(0.5, 3, 2, (1.0, 2.0, 0.0))
    # Bottom image row is map row 0.
    assert m.occupied.tolist() == [[False, False, False], [True, False, False]]
    assert m.free.tolist() == [[False, False, True], [False, False, True]]
    (tmp_path / "n.yaml").write_text(
        "image: m.pgm\nresolution: 0.5\norigin: [0, 0, 0]\nnegate: 1\noccupied_thresh: 0.65\n"
        "free_thresh: 0.196\n")
    n = read_map(tmp_path / "n.yaml")
    assert n.occupied.tolist() == [[True, False, True], [False, False, True]]
    (tmp_path / "r.yaml").write_text(
        "image: m.pgm\nresolution: 0.5\norigin: [0, 0, 0]\nmode: raw\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    r = read_map(tmp_path / "r.yaml")
    assert r.observed.tolist() == [[False, False, False], [True, True, False]]
    assert float(r.probability[1, 1]) == pytest.approx(1.0)
    assert float(r.probability[1, 0]) == pytest.approx(0.0)


@pytest.mark.parametrize("text, match", [
    ("resolution: 0.1\norigin: [0, 0, 0]\n", "missing key 'image'"),
    ("image: m.pgm\norigin: [0, 0, 0]\n", "missing key 'resolution'"),
    ("image: m.pgm\nresolution: -1\norigin: [0, 0, 0]\n", "'resolution' must be positive"),
    ("image: m.pgm\nresolution: 0.1\norigin: [0, 0]\n", "'origin'"),
    ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nmode: fancy\n", "'mode'"),
    ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 2\n", "'negate'"),
    ("image: nope.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n", "not found"),
    ("image: m.pgm\nresolution: abc\norigin: [0, 0, 0]\n", "'resolution' must be a finite number"),
    ("image m.pgm\n", "expected 'key: value'"),
])
def test_bad_map_files_name_the_problem(tmp_path, text, match):
    write_pgm(tmp_path / "m.pgm", np.zeros((2, 2), dtype=np.uint8))
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(MapFileError, match=match) as e:
        read_map(tmp_path / "bad.yaml")
    assert "bad.yaml" in str(e.value)


def test_bad_pgm(tmp_path):
    (tmp_path / "x.pgm").write_bytes(b"P6\n2 2\n255\n" + bytes(12))
    with pytest.raises(MapFileError, match="not a PGM"):
        read_pgm(tmp_path / "x.pgm")
    (tmp_path / "y.pgm").write_bytes(b"P5\n4 4\n255\n" + bytes(3))
    with pytest.raises(MapFileError, match="too short"):
        read_pgm(tmp_path / "y.pgm")
    (tmp_path / "z.pgm").write_bytes(b"P2\n# c\n2 1\n15\n15 0\n")
    assert read_pgm(tmp_path / "z.pgm").tolist() == [[255, 0]]


def test_occupancy_grid_int8_round_trip():
    g = OccupancyGrid(GridSpec(0.05, 80, 60, (0.5, -0.5, 0.3)))
    ang = np.linspace(-math.pi, math.pi, 400, endpoint=False)
    g.insert_scan((2.0, 1.0, 0.0), ang, np.full(400, 1.2), 3.0)
    msg = to_occupancy_grid(g)
    assert msg.data.dtype == np.int8 and msg.data.size == 80 * 60
    assert set(np.unique(msg.data).tolist()) <= set(range(-1, 101))
    assert (msg.data == -1).sum() == (~g.observed).sum()
    back = from_occupancy_grid(msg)
    assert np.array_equal(to_occupancy_grid(back).data, msg.data)  # int8 -> map -> int8 exact
    assert np.abs(back.probability - g.probability())[g.observed].max() <= 0.005 + 1e-6
    assert np.array_equal(back.observed, g.observed)
    d = msg.to_dict()
    again = from_occupancy_grid(d)
    assert again.spec.origin == pytest.approx(g.spec.origin)
    assert np.array_equal(to_occupancy_grid(again).data, msg.data)
    bad = OccupancyGridMsg(0.05, 2, 1, (0, 0, 0), np.array([0, 101], dtype=np.int16))
    with pytest.raises(ValueError, match=r"data\[1\] = 101"):
        from_occupancy_grid(bad)
    with pytest.raises(ValueError, match="width\\*height"):
        from_occupancy_grid(OccupancyGridMsg(0.05, 3, 1, (0, 0, 0), np.zeros(2, np.int8)))


def test_grid_from_map_keeps_the_map_and_snapshot_is_a_copy():
    sm = _box_map()
    g = OccupancyGrid.from_map(sm)
    assert np.array_equal(g.static_map().occupied, sm.occupied)
    assert np.array_equal(g.observed, sm.observed)
    snap = g.static_map()
    g.insert_scan((0.0, 0.0, 0.0), [0.0], [2.0], 5.0)
    assert g.static_map() is not snap
    assert np.array_equal(snap.occupied, sm.occupied)  # the old snapshot did not change
    with pytest.raises(ValueError):
        snap.probability[0, 0] = 1.0
    c = g.copy()
    c.insert_scan((0.0, 0.0, 0.0), [1.0], [2.0], 5.0)
    assert not np.array_equal(c.logodds, g.logodds)


def test_plot_map_writes_a_picture(tmp_path):
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    from cpad import Observation
    from occupancy.plot import plot_map

    ax = plot_map(_box_map(), observations=[Observation(0.0, (2.0, 2.0), 0.5)],
                  path=tmp_path / "m.png", title="box")
    assert (tmp_path / "m.png").stat().st_size > 1000
    assert ax.get_title() == "box" and len(ax.patches) == 1
    import matplotlib.pyplot as plt

    plt.close("all")
