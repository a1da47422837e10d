"""Survey decomposition: viewpoints cover a polygon on the map; the coverage share it reports is
recomputed here independently (another sample grid, exact shapely lines of sight)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from cpad.planning import CellMap, FreeSpace
from cpad.tasks import Sensor, TaskError, plan_survey, survey

RECT = [(0, 0), (24, 0), (24, 14), (0, 14)]
L_SHAPE = [(0, 0), (20, 0), (20, 8), (8, 8), (8, 20), (0, 20)]


def _independent_share(plan, obstacles=(), step=0.37):
    """Share of the free area seen: own offset grid, own range/FOV test, exact sight lines."""
    poly = shapely.Polygon(plan.area)
    solid = shapely.union_all([shapely.Polygon(o) for o in obstacles]) if obstacles else None
    x0, y0, x1, y1 = poly.bounds
    gx, gy = np.meshgrid(np.arange(x0 + step / 3, x1, step), np.arange(y0 + step / 3, y1, step))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    pts = pts[shapely.contains_xy(poly, pts[:, 0], pts[:, 1])]
    if solid is not None:
        pts = pts[~shapely.contains_xy(solid, pts[:, 0], pts[:, 1])]
    seen = np.zeros(len(pts), dtype=bool)
    s = plan.sensor
    for k, v in enumerate(plan.viewpoints):
        d = pts - v
        ok = np.hypot(d[:, 0], d[:, 1]) <= s.range
        if plan.headings is not None:
            ang = np.abs((np.arctan2(d[:, 1], d[:, 0]) - plan.headings[k] + math.pi)
                         % math.tau - math.pi)
            ok &= ang <= s.fov / 2
        idx = np.flatnonzero(ok & ~seen)
        if solid is not None and len(idx):
            lines = shapely.linestrings([[tuple(v), tuple(p)] for p in pts[idx]])
            idx = idx[~shapely.intersects(lines, solid)]
        seen[idx] = True
    return seen.mean()


@pytest.mark.parametrize("area", [RECT, L_SHAPE])
def test_free_polygon_is_covered_and_the_share_is_honest(area):
    plan = plan_survey(area, Sensor(range=4.0))
    assert plan.coverage >= 0.95 and plan.coverage == pytest.approx(plan.seen.mean())
    assert _independent_share(plan) >= 0.95
    assert abs(_independent_share(plan) - plan.coverage) < 0.03
    assert len(plan.viewpoints) < shapely.Polygon(area).area / 8  # not one per sample
    tour = np.hypot(*np.diff(plan.viewpoints, axis=0).T).sum()
    assert plan.tour_length == pytest.approx(tour)


def test_obstacles_block_the_view_and_the_share_is_still_honest():
    walls = [[(6, 3), (7, 3), (7, 14), (6, 14)], [(14, 0), (15, 0), (15, 10), (14, 10)]]
    fs = FreeSpace((-4, -4, 28, 18), walls, resolution=0.25)
    plan = plan_survey(RECT, Sensor(range=5.0), map=fs, radius=0.3)
    assert plan.coverage >= 0.95
    assert abs(_independent_share(plan, walls) - plan.coverage) < 0.04
    assert fs.is_free(plan.viewpoints, 0.3).all()
    # the walls block the view: a sensor that sees the whole area from one place without them
    # needs several places with them
    far = Sensor(range=30.0)
    assert len(plan_survey(RECT, far, resolution=1.0).viewpoints) == 1
    walled = plan_survey(RECT, far, map=fs, radius=0.3, resolution=1.0)
    assert len(walled.viewpoints) >= 3 and walled.coverage >= 0.95
    assert abs(_independent_share(walled, walls) - walled.coverage) < 0.04


def test_narrow_field_of_view_chooses_headings():
    s = Sensor(range=6.0, fov=math.radians(90), headings=4)
    plan = plan_survey(RECT, s)
    assert plan.headings is not None and plan.coverage >= 0.95
    assert set(np.round(plan.headings / (math.pi / 2)).astype(int).tolist()) <= {0, 1, 2, 3}
    assert abs(_independent_share(plan) - plan.coverage) < 0.03
    t = survey("s", RECT, s, service=2.0)
    assert t.kind == "survey" and all(e.heading is not None and e.service == 2.0
                                      for e in t.errands)


def test_split_among_three_robots_keeps_every_viewpoint_once():
    plan = plan_survey(L_SHAPE, Sensor(range=3.0))
    parts = plan.tasks("area", 3, service=1.0)
    assert [t.id for t in parts] == ["area.0", "area.1", "area.2"]
    got = np.array([e.point for t in parts for e in t.errands])
    assert np.allclose(got, plan.viewpoints)
    lengths = [sum(math.dist(a, b) for a, b in zip(t.points, t.points[1:])) + len(t.points)
               for t in parts]
    assert max(lengths) < 0.6 * sum(lengths)  # no one robot gets most of it


def test_on_a_cell_map():
    free = np.ones((20, 20), dtype=bool)
    free[4:16, 9:11] = False
    cm = CellMap(free)
    plan = plan_survey([(0, 0), (20, 0), (20, 20), (0, 20)], Sensor(range=5.0), map=cm)
    assert plan.coverage >= 0.95 and cm.is_free(plan.viewpoints).all()


def test_bad_areas():
    with pytest.raises(TaskError, match="no free cell"):
        plan_survey([(5, 5), (7, 5), (7, 7), (5, 7)], Sensor(2.0),
                    map=FreeSpace((0, 0, 10, 10), [[(4, 4), (8, 4), (8, 8), (4, 8)]]))
    with pytest.raises(TaskError, match="polygon"):
        plan_survey([(0, 0), (1, 1), (0, 1), (1, 0)], Sensor(2.0))  # self-crossing
    with pytest.raises(TaskError, match="3 finite corners"):
        plan_survey([(0, 0), (1, 1)], Sensor(2.0))
    with pytest.raises(TaskError, match="too large for a 1 m sensor"):
        plan_survey([(0, 0), (1e6, 0), (1e6, 1e6)], Sensor(1.0))
    with pytest.raises(TaskError, match="range"):
        Sensor(0.0)
    with pytest.raises(TaskError, match="fov"):
        Sensor(2.0, fov=7.0)


def test_viewpoints_stay_in_the_robots_connected_region():
    # a closed room inside the area: free inside, seen only from inside, no way in
    x0, y0, x1, y1, w = 15.0, 4.0, 21.0, 10.0, 0.5
    ring = [[(x0, y0), (x1, y0), (x1, y0 + w), (x0, y0 + w)],
            [(x0, y1 - w), (x1, y1 - w), (x1, y1), (x0, y1)],
            [(x0, y0), (x0 + w, y0), (x0 + w, y1), (x0, y1)],
            [(x1 - w, y0), (x1, y0), (x1, y1), (x1 - w, y1)]]
    fs = FreeSpace((-3, -3, 27, 17), ring, resolution=0.25)
    plan = plan_survey(RECT, Sensor(range=4.0), map=fs, radius=0.3, start=(1, 1))
    inside = (plan.viewpoints[:, 0] > x0) & (plan.viewpoints[:, 0] < x1) & \
        (plan.viewpoints[:, 1] > y0) & (plan.viewpoints[:, 1] < y1)
    assert not inside.any()
    room = (x1 - x0 - 2 * w) * (y1 - y0 - 2 * w) / (24 * 14 - (x1 - x0) * (y1 - y0) + 25)
    assert plan.coverage < 1.0 - 0.5 * room  # the room is honestly not covered
    from cpad.tasks import allocate
    a = allocate({"r": (1.0, 1.0)}, plan.tasks("s", 1), map=fs, radius=0.3)
    assert not a.unassigned and a.sequences == {"r": ["s"]}
    with pytest.raises(TaskError, match="start"):
        plan_survey(RECT, Sensor(range=4.0), map=fs, radius=0.3, start=(x0 + 0.1, 5))
