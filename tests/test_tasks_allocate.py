"""cpad.allocate: exact methods against brute force, regret against greedy, map costs, waiting
prices, carried tasks and bad input."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

import cpad
from cpad.planning import CellMap, FreeSpace
from cpad.tasks import RobotSlot, TaskError, allocate, visit


def _instance(m, n, seed, *, legs=1):
    rng = np.random.default_rng(seed)
    robots = {f"r{i}": tuple(rng.uniform(0, 30, 2).tolist()) for i in range(m)}
    tasks = [visit(f"t{j}", [tuple(rng.uniform(0, 30, 2).tolist()) for _ in range(legs)],
                   service=float(rng.uniform(0, 4)), release=float(rng.uniform(0, 25)))
             for j in range(n)]
    return robots, tasks


def _finishes(start, seq, speed=1.0):
    """Independent timing: drive straight, wait for the release at the first errand, serve."""
    t, pos, out = 0.0, np.asarray(start, float), []
    for task in seq:
        pts = [np.asarray(p, float) for p in task.points]
        t = max(t + np.hypot(*(pts[0] - pos)) / speed, task.release)
        for a, b in zip(pts, pts[1:]):
            t += np.hypot(*(b - a)) / speed
        t += task.service
        pos = pts[-1]
        out.append(t)
    return out


def _value(robots, routes, objective):
    fins = [f for r, seq in routes.items() for f in _finishes(robots[r], seq)]
    return max(fins, default=0.0) if objective == "makespan" else sum(fins)


def _check(a, robots, tasks, objective):
    by = {t.id: t for t in tasks}
    v = _value(robots, {r: [by[i] for i in s] for r, s in a.sequences.items()}, objective)
    assert v == pytest.approx(a.makespan if objective == "makespan" else a.sum_completion)
    return v


@pytest.mark.parametrize("objective", ["makespan", "sum"])
@pytest.mark.parametrize("m, n", [(3, 3), (4, 2)])
def test_hungarian_equals_brute_force_one_task_each(objective, m, n):
    for seed in range(4):
        robots, tasks = _instance(m, n, seed)
        names = list(robots)
        best = min(_value(robots, {names[i]: [t] for i, t in zip(perm, tasks)}, objective)
                   for perm in itertools.permutations(range(m), n))
        a = allocate(robots, tasks, method="hungarian", objective=objective)
        assert all(len(s) <= 1 for s in a.sequences.values()) and not a.unassigned
        assert _check(a, robots, tasks, objective) == pytest.approx(best)


def _all_routes(names, tasks):
    m = len(names)
    for perm in itertools.permutations(tasks):
        for cuts in itertools.combinations_with_replacement(range(len(tasks) + 1), m - 1):
            b = (0,) + cuts + (len(tasks),)
            yield {names[i]: list(perm[b[i]:b[i + 1]]) for i in range(m)}


@pytest.mark.parametrize("objective", ["makespan", "sum"])
def test_milp_equals_brute_force(objective):
    for seed, (m, n) in enumerate([(2, 4), (3, 4), (2, 5)]):
        robots, tasks = _instance(m, n, 10 + seed, legs=2)
        best = min(_value(robots, r, objective) for r in _all_routes(list(robots), tasks))
        a = allocate(robots, tasks, method="milp", objective=objective)
        assert a.optimal is True and not a.unassigned
        assert _check(a, robots, tasks, objective) == pytest.approx(best, rel=1e-4)
        # the heuristics are never better than the optimum
        for meth in ("regret", "greedy", "hungarian"):
            h = allocate(robots, tasks, method=meth, objective=objective)
            assert _check(h, robots, tasks, objective) >= best * (1 - 1e-9)


def test_regret_no_worse_than_greedy_on_a_seeded_set():
    gains = []
    for seed in range(6):
        robots, tasks = _instance(6, 18, 100 + seed)
        g = allocate(robots, tasks, method="greedy")
        r = allocate(robots, tasks, method="regret")
        assert sorted(t for s in r.sequences.values() for t in s) == sorted(t.id for t in tasks)
        assert _check(r, robots, tasks, "makespan") <= g.makespan + 1e-9
        gains.append(1 - r.makespan / g.makespan)
    assert np.median(gains) > 0.05


def test_map_costs_are_path_lengths_around_a_wall():
    free = np.ones((10, 10), dtype=bool)
    free[0:8, 5] = False  # a wall from the bottom up to y = 8
    robots, task = {"r": (2.5, 0.5)}, visit("t", [(7.5, 0.5)])
    straight = allocate(robots, [task])
    around = allocate(robots, [task], map=CellMap(free))
    assert straight.makespan == pytest.approx(5.0)
    assert around.makespan == pytest.approx(21.0)  # 4-connected: up 8, across 5, down 8
    fs = FreeSpace((0, 0, 10, 10), [[(4.8, 0), (5.2, 0), (5.2, 8), (4.8, 8)]], resolution=0.25)
    a = allocate(robots, [task], map=fs, radius=0.3, speed=2.0)
    detour = 2 * math.hypot(2.5, 8.3)  # the shortest way over the wall's end, roughly
    assert detour / 2 <= a.makespan <= 1.15 * detour / 2


def test_map_changes_who_goes():
    free = np.ones((10, 12), dtype=bool)
    free[0:9, 6] = False  # a wall between r1 and the task, open at the top row
    robots = {"r1": (5.5, 0.5), "r2": (5.5, 9.5)}
    t = visit("t", [(7.5, 0.5)])
    assert allocate(robots, [t], method="hungarian").sequences == {"r1": ["t"], "r2": []}
    a = allocate(robots, [t], map=CellMap(free), method="hungarian")
    assert a.sequences == {"r1": [], "r2": ["t"]}
    assert a.finish["t"] == pytest.approx(11.0)  # across 2, down 9 (r1 would need 9 + 2 + 9)


def test_unreachable_blocked_and_off_map_errands_are_unassigned_with_reasons():
    free = np.ones((6, 10), dtype=bool)
    free[:, 5] = False  # two halves
    robots = {"a": (0.5, 0.5)}
    tasks = [visit("ok", [(3.5, 3.5)]), visit("blocked", [(5.5, 2.5)]),
             visit("off", [(40, 2)]), visit("far", [(8.5, 2.5)]),
             visit("split", [(1.5, 1.5), (8.5, 1.5)])]
    for method in ("regret", "hungarian", "greedy", "milp"):
        a = allocate(robots, tasks, map=CellMap(free), method=method)
        assert a.sequences == {"a": ["ok"]}
        assert set(a.unassigned) == {"blocked", "off", "far", "split"}
        assert "blocked or off the map" in a.unassigned["blocked"]
        assert "(40, 2)" in a.unassigned["off"]
        assert "reach" in a.unassigned["far"] and "errand 1" in a.unassigned["split"]


def test_carried_tasks_come_first_and_shift_the_start():
    t1, t2, t3 = visit("t1", [(10, 0)]), visit("t2", [(20, 0)]), visit("t3", [(0, 5)])
    robots = {"a": RobotSlot((0, 0), available_at=3.0, carrying=("t1",)), "b": (0, 10)}
    a = allocate(robots, [t1, t2, t3])
    assert a.sequences["a"][0] == "t1" and a.finish["t1"] == pytest.approx(13.0)
    assert a.assigned["t2"] == "a" and a.finish["t2"] == pytest.approx(23.0)
    assert a.sequences["b"] == ["t3"]
    with pytest.raises(TaskError, match="'nope'"):
        allocate({"a": RobotSlot((0, 0), carrying=("nope",))}, [t1])


def test_release_and_service_times_count():
    a = allocate({"a": (0, 0)}, [visit("t", [(3, 4), (3, 8)], service=[2.0, 1.0], release=9.0,
                                       deadline=15.0)])
    assert a.start["t"] == pytest.approx(9.0) and a.finish["t"] == pytest.approx(9 + 4 + 3)
    assert a.late == {"t": pytest.approx(1.0)}


def test_waiting_price_changes_the_allocation():
    robots = {"a": (0, 0), "b": (4, 0)}
    tasks = [visit("t1", [(0, 10)]), visit("t2", [(4, 10)])]
    # robot c drives up x = -0.5: a's straight way to t1 runs beside it most of the way, a's
    # way to t2 veers off at once, b's way to t1 meets it only at the end
    running = {"c": [(-0.5, 2), (-0.5, 12)]}
    plain = allocate(robots, tasks, objective="sum", radius=0.5)
    assert plain.sequences == {"a": ["t1"], "b": ["t2"]}
    priced = allocate(robots, tasks, objective="sum", radius=0.5, coordination=running,
                      wait_weight=1.0)
    assert priced.sequences == {"a": ["t2"], "b": ["t1"]}
    # a Coordination gives the same (its footprints and speeds are used)
    coord = cpad.build({"c": running["c"]}, 0.5)
    via = allocate(robots, tasks, objective="sum", radius=0.5, coordination=coord,
                   wait_weight=1.0)
    assert via.sequences == priced.sequences


@pytest.mark.parametrize("kwargs, words", [
    (dict(method="auction"), ["method", "'auction'"]),
    (dict(objective="fastest"), ["objective", "'fastest'"]),
    (dict(speed=0.0), ["speed", "0.0"]),
    (dict(speed=math.nan), ["speed", "nan"]),
    (dict(method="milp", wait_weight=1.0), ["milp", "waiting"]),
])
def test_bad_arguments(kwargs, words):
    with pytest.raises(TaskError) as e:
        allocate({"a": (0, 0)}, [visit("t", [(1, 1)])], **kwargs)
    for w in words:
        assert w in str(e.value)


def test_bad_robots_and_tasks():
    t = visit("t", [(1, 1)])
    with pytest.raises(TaskError, match="robot 'a'.*nan"):
        allocate({"a": (math.nan, 0)}, [t])
    with pytest.raises(TaskError, match="robot 'a'.*available_at"):
        allocate({"a": RobotSlot((0, 0), available_at=-1.0)}, [t])
    with pytest.raises(TaskError, match="'t' appears twice"):
        allocate({"a": (0, 0)}, [t, t])
    with pytest.raises(TaskError, match=r"tasks\[0\]"):
        allocate({"a": (0, 0)}, [{"id": "t"}])
    free = np.ones((4, 4), dtype=bool)
    free[0, 0] = False
    with pytest.raises(TaskError, match="robot 'a'.*blocked"):
        allocate({"a": (0.5, 0.5)}, [t], map=CellMap(free))


def test_cpad_allocate_is_the_same_function():
    assert cpad.allocate is allocate
    a = cpad.allocate({}, [visit("t", [(1, 1)])])
    assert a.sequences == {} and "t" in a.unassigned
