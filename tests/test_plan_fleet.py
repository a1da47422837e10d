"""cpad.planning.plan_fleet: from starts and goals to a feasible coordination, or an outcome
that names why not; bad input as one InputError naming the robots and places."""

from __future__ import annotations

import time

import numpy as np
import pytest

import cpad
from cpad.executor import Executor
from cpad.planning import CellMap, FleetStatus, FreeSpace, plan_fleet
from cpad.planning.cells import Cells4

GRID = dict(margin=0.05, stopping_distance=0.25)


def walled() -> CellMap:
    free = np.ones((6, 6), dtype=bool)
    free[2, 1:5] = False  # a wall across the middle
    free[4, 2] = False
    return CellMap(free)


# 8 robots whose shortest paths cross each other's starts and goals (found by a seeded search)
CROWD_S = [(2.5, 3.5), (4.5, 0.5), (1.5, 4.5), (3.5, 3.5), (4.5, 5.5), (5.5, 4.5), (1.5, 1.5),
           (3.5, 0.5)]
CROWD_G = [(0.5, 5.5), (5.5, 3.5), (4.5, 3.5), (0.5, 4.5), (5.5, 0.5), (0.5, 2.5), (5.5, 5.5),
           (3.5, 4.5)]


def steps_without_cpu(fp):
    return [{k: v for k, v in d.items() if not k.endswith("cpu_s")} for d in fp.steps]


def shortest_build(cm):
    sp = Cells4(cm)
    paths = {f"r{i}": sp.route(np.array(s), np.array(g), 0.45, None).points
             for i, (s, g) in enumerate(zip(CROWD_S, CROWD_G))}
    return cpad.build(paths, 0.45, **GRID)


@pytest.mark.slow
def test_crowded_grid_infeasible_for_build_is_made_feasible_and_executes():
    cm = walled()
    assert not shortest_build(cm).feasible  # starts and goals on each other's paths
    fp = plan_fleet(cm, CROWD_S, CROWD_G, 0.45, fallback=False, time_limit=5, **GRID)
    assert fp and fp.status is FleetStatus.FEASIBLE and fp.coordination.feasible
    assert fp.method in ("endpoint_aware", "repair", "improve") and fp.changed
    assert fp.steps[0]["step"] == "shortest" and fp.steps[0]["blocking"] > 0
    for r, p in fp.coordination.paths.items():  # every path: its start to its goal, free
        i = int(r[1:])
        assert np.allclose(p.start, CROWD_S[i]) and np.allclose(p.goal, CROWD_G[i])
        assert cm.is_free(p.resample(0.1).points, 0.45).all()
    res = Executor(fp.coordination, dt=0.1, accel=10, decel=10, seed=3, pause_rate=0.05,
                   speed_range=(0.6, 1.0), deadlock_timeout=20).run()
    assert res.all_arrived and res.collisions == 0 and res.region_violations == 0
    assert fp.to_dict()["status"] == "feasible"


def test_same_seed_same_plan():
    cm = walled()
    kw = dict(seed=4, fallback=False, start_weights=(100.0,), use_weights=(0.0, 1.0), **GRID)
    a = plan_fleet(cm, CROWD_S, CROWD_G, 0.45, **kw)
    b = plan_fleet(cm, CROWD_S, CROWD_G, 0.45, **kw)
    assert a.method in ("repair", "improve", "endpoint_aware")
    assert a.method == b.method and a.changed == b.changed
    assert steps_without_cpu(a) == steps_without_cpu(b)
    assert all(d["cpu_s"] >= 0 for d in a.steps)
    for r in a.coordination.paths:
        assert np.array_equal(a.coordination.paths[r].points, b.coordination.paths[r].points)


def test_time_limit_is_respected_and_reported():
    # a swap in a one-cell corridor: nothing can make it feasible, repair runs to its limit
    free = np.zeros((3, 40), dtype=bool)
    free[1, :] = True
    free[0, ::5] = True  # dead-end niches
    starts = [(0.5, 1.5), (39.5, 1.5), (10.5, 1.5), (30.5, 1.5)]
    goals = [(39.5, 1.5), (0.5, 1.5), (30.5, 1.5), (10.5, 1.5)]
    t0 = time.process_time()
    fp = plan_fleet(free, starts, goals, 0.45, time_limit=0.3, fallback=False, **GRID)
    assert time.process_time() - t0 < 0.3 + 1.0  # one build or path query past the limit at most
    assert not fp and fp.status in (FleetStatus.TIMEOUT, FleetStatus.INFEASIBLE)
    assert fp.problems and all(p.blocking for p in fp.problems)
    assert "r0" in fp.why and "r1" in fp.why


@pytest.mark.slow
def test_free_space_with_polygons():
    fs = FreeSpace((0, 0, 20, 12), [[(8, 0), (12, 0), (12, 5), (8, 5)],
                                   [(8, 7), (12, 7), (12, 12), (8, 12)]], resolution=0.25)
    starts = {"a": (2, 6), "b": (18, 6), "c": (2, 2), "d": (18, 10)}
    goals = {"a": (18, 6), "b": (2, 6), "c": (18, 2), "d": (2, 10)}
    fp = plan_fleet(fs, starts, goals, 0.5, time_limit=10)
    assert fp, fp.why
    for r, p in fp.coordination.paths.items():
        assert fs.is_free(p.resample(0.1).points, 0.5 - 1e-6).all()
    res = Executor(fp.coordination, seed=1, pause_rate=0.02, speed_range=(0.7, 1.0)).run()
    assert res.all_arrived and res.collisions == 0 and res.region_violations == 0


@pytest.mark.parametrize("starts, goals, match", [
    ([(0.5, 0.5), (3.5, 0.5)], [(2.5, 2.5), (5.5, 5.5)], r"goal \(2\.5, 2\.5\) of robot 'r0' is blocked"),
    ([(0.5, 0.5), (0.5, 0.5)], [(5.5, 5.5), (0.5, 5.5)], r"robots 'r0' and 'r1' have their starts"),
    ([(0.5, 0.5), (1.5, 0.5)], [(5.5, 5.5), (5.5, 5.5)], r"robots 'r0' and 'r1' have their goals"),
    ([(0.5, 0.5), (1.5, 0.5)], [(5.5, 5.5), (9.5, 5.5)], r"goal \(9\.5, 5\.5\) of robot 'r1' is blocked or off"),
    ([(0.5, 0.5)], [(5.5, 5.5), (1.5, 1.5)], r"1 starts but 2 goals"),
    ([(0.5, float("nan"))], [(5.5, 5.5)], r"start of robot 'r0'"),
])
def test_bad_input_names_robots_and_places(starts, goals, match):
    with pytest.raises(cpad.InputError, match=match):
        plan_fleet(walled(), starts, goals, 0.45, **GRID)


def test_unreachable_goal_and_footprint_too_big():
    free = np.ones((4, 5), dtype=bool)
    free[:, 2] = False  # two rooms with no door
    with pytest.raises(cpad.InputError, match=r"robot 'r0' cannot reach its goal \(4\.5, 0\.5\)"):
        plan_fleet(free, [(0.5, 0.5)], [(4.5, 0.5)], 0.45)
    with pytest.raises(cpad.InputError, match=r"wider than a cell"):
        plan_fleet(free, [(0.5, 0.5)], [(1.5, 0.5)], 0.6)
    fs = FreeSpace((0, 0, 2, 2))
    with pytest.raises(cpad.InputError, match=r"cannot hold a footprint of radius 1\.5"):
        plan_fleet(fs, [(1, 1)], [(1.2, 1)], 1.5)


def test_ordered_prices_block_earlier_goals_and_later_starts():
    from cpad.planning.fleet import endpoint_cells, departure_order, ordered_prices

    cm = CellMap(np.ones((5, 9), dtype=bool))
    sp = Cells4(cm)
    # b's start lies on a's row: b blocks a while it waits, so b should leave first
    paths = {"a": [(0.5, 2.5), (8.5, 2.5)], "b": [(4.5, 2.5), (4.5, 0.5)],
             "c": [(0.5, 4.5), (8.5, 4.5)]}
    coord = cpad.build(paths, 0.45, **GRID)
    ends = endpoint_cells(sp, coord)
    order = departure_order(coord, ends, sp)
    assert order.index("b") < order.index("a")
    pr = ordered_prices(sp, ends, ["b", "a", "c"], 1000.0, 10.0)
    s, g = ends["b"]
    assert (pr["a"][g] == 1000.0).all()  # b went first: parked at its goal
    assert (pr["c"][g] == 1000.0).all()
    s_c, g_c = ends["c"]
    assert (pr["a"][s_c] == 1000.0).all()  # c goes after a: still at its start
    only_c_goal = np.setdiff1d(g_c, np.concatenate([s, g, s_c]))
    assert (pr["a"][only_c_goal] == 10.0).all()  # c parks after a passed: crossing is an order
    assert (pr["b"][np.setdiff1d(ends["a"][0], g)] == 1000.0).all()  # b is first: a's start


@pytest.mark.slow
def test_departure_orders_are_tried_when_no_weight_pair_is_feasible():
    cm = walled()
    kw = dict(fallback=False, start_weights=(10.0,), use_weights=(0.0,), history_weight=0.0,
              time_limit=20, **GRID)
    fp = plan_fleet(cm, CROWD_S, CROWD_G, 0.45, orders=3, **kw)
    none = plan_fleet(cm, CROWD_S, CROWD_G, 0.45, orders=0, **kw)
    assert not none and none.steps[1]["order"] is None and none.steps[1]["blocking"] > 0
    # the one weight pair leaves blocking problems; a departure order resolves them all
    step = fp.steps[1]
    assert fp and fp.method == "endpoint_aware" and step["blocking"] == 0
    assert sorted(step["order"]) == sorted(f"r{i}" for i in range(len(CROWD_S)))
    assert step["builds"] > none.steps[1]["builds"]
    res = Executor(fp.coordination, dt=0.1, accel=10, decel=10, seed=2, pause_rate=0.05,
                   speed_range=(0.6, 1.0), deadlock_timeout=20).run()
    assert res.all_arrived and res.collisions == 0 and res.region_violations == 0


def test_follow_builds_with_following_and_executes_safely():
    # two robots down one corridor, one behind the other
    free = np.zeros((3, 20), dtype=bool)
    free[1, :] = True
    starts, goals = [(0.5, 1.5), (2.5, 1.5)], [(13.5, 1.5), (19.5, 1.5)]
    off = plan_fleet(free, starts, goals, 0.45, fallback=False, **GRID)
    on = plan_fleet(free, starts, goals, 0.45, fallback=False, follow=True, **GRID)
    assert off and on and on.coordination.follow and not off.coordination.follow
    runs = [Executor(fp.coordination, dt=0.1, accel=10, decel=10, seed=1, pause_rate=0.05,
                     deadlock_timeout=20).run() for fp in (off, on)]
    for res in runs:
        assert res.all_arrived and res.collisions == 0 and res.region_violations == 0
    # r1 starts inside the shared region: r0 still waits until it has left, so following
    # changes nothing here (the same regions and problems), and must not cost anything
    assert runs[1].makespan <= runs[0].makespan
    with pytest.raises(cpad.InputError, match="follow"):
        plan_fleet(free, starts, goals, 0.45, follow="yes", **GRID)


def test_shortened_routes_stay_free_and_no_dearer_under_a_price_field():
    from cpad.planning import GridDijkstra
    from cpad.planning.cells import Raster8
    from cpad.planning.costs import CostModel

    fs = FreeSpace((0, 0, 12, 8), [[(4, 0), (5, 0), (5, 5), (4, 5)], [(7, 3), (8, 3), (8, 8), (7, 8)]],
                   resolution=0.25)
    sp = Raster8(fs, 0.4)
    extra = np.zeros(sp.n)
    extra[sp.near(np.array([[2.0, 6.0], [10.0, 6.0]]), 1.0)] = 50.0  # a dear band up top
    s, g = np.array([1.0, 1.0]), np.array([11.0, 1.0])
    cost = CostModel(1.0, sp.density(extra))
    short = GridDijkstra(0.4).plan(s, g, fs, cost, raster=sp.R)
    cells = GridDijkstra(0.4, shorten=False).plan(s, g, fs, cost, raster=sp.R)
    assert short.path is not None and cells.path is not None
    assert len(short.path.points) < len(cells.path.points)  # it did shorten
    pts = short.path.resample(0.05).points
    assert sp.R.valid(pts).all() and fs.is_free(pts, 0.4).all()
    # no dearer by the search's own per-cell prices; the cost model samples the band's cells
    # along the segments a little differently: within 5 %
    assert cost.path_cost(short.path.points) <= 1.05 * cost.path_cost(cells.path.points)
    assert short.path.length < cells.path.length


@pytest.mark.parametrize("kw", [dict(refine=-1), dict(orders=1.5), dict(fallback_share=0),
                                dict(fallback_share=True), dict(compare_timed="yes"),
                                dict(compare_timed=1), dict(compare_share=0),
                                dict(compare_share=1.5)])
def test_bad_search_options_are_one_input_error(kw):
    with pytest.raises(cpad.InputError, match=next(iter(kw))):
        plan_fleet(walled(), CROWD_S[:2], CROWD_G[:2], 0.45, **kw, **GRID)


def small_grid(blocked) -> np.ndarray:
    free = np.ones((6, 6), dtype=bool)
    for row, col in blocked:
        free[row, col] = False
    return free


# a 5-robot instance on a 6x6 grid (found by a seeded search), r = 0.35 m: steps 1-3 give a
# feasible coordination, and LaCAM's plan on trails is the faster (15.6 s against 20.3 s run);
# and two robots on rows of their own, whose shortest paths no plan beats (a tie keeps them)
TIMED_FASTER = (small_grid([(1, 0), (1, 3), (4, 4), (5, 4)]),
                [(1.5, 5.5), (3.5, 4.5), (1.5, 2.5), (3.5, 0.5), (2.5, 5.5)],
                [(3.5, 3.5), (3.5, 2.5), (2.5, 2.5), (0.5, 0.5), (0.5, 5.5)])
FIXED_FASTER = (small_grid([]), [(0.5, 0.5), (0.5, 4.5)], [(5.5, 0.5), (5.5, 4.5)])


@pytest.mark.parametrize("inst, winner", [(TIMED_FASTER, "timed"), (FIXED_FASTER, "fixed")])
def test_compare_timed_keeps_the_faster_feasible_plan(inst, winner):
    def run_time(c):  # as plan_fleet measures it: one run without pauses
        return sum(Executor(c, dt=0.1).run().arrival_time.values())

    free, starts, goals = inst
    fp = plan_fleet(free, starts, goals, 0.35, time_limit=5, timed_first=False, **GRID)
    off = plan_fleet(free, starts, goals, 0.35, time_limit=5, compare_timed=False,
                     timed_first=False, **GRID)
    assert fp and off and off.method != "timed_paths"
    assert all(d["step"] != "compare_timed" for d in off.steps)  # not tried with the option off
    (cmp,) = [d for d in fp.steps if d["step"] == "compare_timed"]
    assert cmp["timed_feasible"] and cmp["fixed"] == off.method
    fixed_s, timed_s = cmp["fixed_expected_s"], cmp["timed_expected_s"]
    assert fixed_s == pytest.approx(run_time(off.coordination), abs=1e-3)
    assert (timed_s < fixed_s) == (winner == "timed")
    assert cmp["chosen"] == fp.method == ("timed_paths" if winner == "timed" else off.method)
    assert run_time(fp.coordination) == pytest.approx(min(fixed_s, timed_s), abs=1e-3)
    res = Executor(fp.coordination, dt=0.1, accel=10, decel=10, seed=1, pause_rate=0.05,
                   deadlock_timeout=20).run()
    assert res.all_arrived and res.collisions == 0 and res.region_violations == 0


def test_compare_timed_is_deterministic_and_bounded():
    free, starts, goals = TIMED_FASTER
    runs = [plan_fleet(free, starts, goals, 0.35, seed=3, time_limit=5, **GRID) for _ in range(2)]
    assert steps_without_cpu(runs[0]) == steps_without_cpu(runs[1])
    assert runs[0].method == runs[1].method
    for r in runs[0].coordination.paths:
        assert np.array_equal(runs[0].coordination.paths[r].points,
                              runs[1].coordination.paths[r].points)
    # no time left after steps 1-3 for the solver and its builds: the comparison is skipped
    fp = plan_fleet(free, starts, goals, 0.35, time_limit=1e-4, **GRID)
    assert all(d["step"] != "compare_timed" for d in fp.steps)
    fp = plan_fleet(free, starts, goals, 0.35, time_limit=5, compare_share=1e-6, **GRID)
    assert fp and all(d["step"] != "compare_timed" for d in fp.steps)  # nor in a tiny share
    # off other maps: the option has nothing to compare with
    fs = FreeSpace((0, 0, 10, 4), resolution=0.25)
    fp = plan_fleet(fs, [(1, 1), (9, 3)], [(9, 1), (1, 3)], 0.4, compare_timed=True)
    assert fp and all(d["step"] != "compare_timed" for d in fp.steps)
