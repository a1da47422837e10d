"""cpad.planning.lacam: LaCAM + PIBT on grids, and the vectorised plan checker."""

from __future__ import annotations

import numpy as np
import pytest

from cpad.errors import InputError
from cpad.planning.lacam import MapfSolution, check, solve


def grid(*rows: str) -> np.ndarray:
    """'.' free, '#' blocked; rows are y, columns x."""
    return np.array([[c == "." for c in r] for r in rows], dtype=bool)


def assert_plan(free, starts, goals, sol: MapfSolution) -> None:
    assert sol.solved, sol.reason
    assert sol.reason == ""
    assert check(free, sol.paths) is None
    lens = {len(p) for p in sol.paths}
    assert lens == {sol.makespan + 1}
    for p, s, g in zip(sol.paths, starts, goals):
        assert p[0] == tuple(s) and p[-1] == tuple(g)
    soc = 0
    for p, g in zip(sol.paths, goals):
        t = len(p)
        while t > 0 and p[t - 1] == tuple(g):
            t -= 1
        soc += t
    assert sol.sum_of_costs == soc


# ---------------------------------------------------------------------------------- tiny cases

def test_corridor_swap_with_one_pocket_needs_the_search():
    free = grid(".......",
                "#####.#")
    starts, goals = [(2, 0), (4, 0)], [(4, 0), (2, 0)]
    for seed in range(3):
        sol = solve(free, starts, goals, seed=seed)
        assert_plan(free, starts, goals, sol)
        # One greedy PIBT rollout would create exactly makespan + 1 nodes; more means LaCAM's
        # constraint search had to leave PIBT's choices.
        assert sol.expanded > sol.makespan + 1


def test_two_by_two_rotation_in_one_step():
    free = grid("..", "..")
    starts = [(0, 0), (1, 0), (1, 1), (0, 1)]
    goals = starts[1:] + starts[:1]
    sol = solve(free, starts, goals, rotations=True)
    assert_plan(free, starts, goals, sol)
    assert sol.makespan == 1 and sol.sum_of_costs == 4
    # by default no rotation: with no free cell the agents cannot move at all
    none = solve(free, starts, goals, time_limit=2)
    assert not none.solved and none.reason.startswith("no solution")


def test_agents_already_at_their_goals():
    free = grid("...", "...")
    cells = [(0, 0), (2, 1), (1, 0)]
    sol = solve(free, cells, cells)
    assert_plan(free, cells, cells, sol)
    assert sol.sum_of_costs == 0 and sol.makespan == 0
    assert sol.paths == [[c] for c in cells]


def test_no_agents():
    sol = solve(grid("..."), [], [])
    assert sol.solved and sol.paths == [] and sol.sum_of_costs == 0


def test_swap_in_dead_end_corridor_is_unsolvable():
    free = grid(".....")
    sol = solve(free, [(0, 0), (4, 0)], [(4, 0), (0, 0)], time_limit=5.0)
    assert not sol.solved and not sol
    assert sol.paths is None
    assert "no solution" in sol.reason
    assert sol.cpu_s < 5.0


def test_time_limit_is_an_outcome():
    rng = np.random.default_rng(3)
    free = np.ones((12, 12), dtype=bool)
    cells = [(int(c % 12), int(c // 12)) for c in rng.choice(144, size=120, replace=False)]
    sol = solve(free, cells[:60], cells[60:], time_limit=0.0)
    assert not sol.solved and sol.reason == "time limit"


def test_unreachable_goal_names_the_agent():
    free = grid("..#..",
                "..#..")
    starts, goals = [(0, 0), (1, 1)], [(1, 0), (4, 1)]
    sol = solve(free, starts, goals, time_limit=5.0)
    assert not sol.solved
    assert "agent 1" in sol.reason and "(4, 1)" in sol.reason and "(1, 1)" in sol.reason
    assert sol.expanded == 0


# ------------------------------------------------------------------------------------- checker

def test_check_vertex_conflict():
    free = grid("...", "...")
    paths = [[(0, 0), (1, 0), (2, 0)], [(1, 1), (1, 1), (2, 1)], [(2, 1), (1, 1), (1, 0)]]
    msg = check(free, paths)
    assert msg is not None and "vertex" in msg
    assert "agents 1 and 2" in msg and "time 1" in msg and "(1, 1)" in msg


def test_check_swap_conflict():
    free = grid("....")
    paths = [[(0, 0), (1, 0), (2, 0)], [(3, 0), (2, 0), (1, 0)]]
    msg = check(free, paths)
    assert msg is not None and "swap" in msg
    assert "agents 0 and 1" in msg and "time 1 to 2" in msg


def test_check_jump_and_blocked_cell():
    free = grid("...", ".#.")
    jump = [[(0, 0), (2, 0)], [(0, 1), (0, 1)]]
    msg = check(free, jump)
    assert msg is not None and "illegal move" in msg and "agent 0" in msg and "time 0 to 1" in msg
    diagonal = [[(1, 0), (2, 1)]]
    assert "illegal move" in check(free, diagonal)
    blocked = [[(0, 0), (0, 1)], [(2, 1), (1, 1)]]
    msg = check(free, blocked)
    assert msg is not None and "blocked" in msg and "agent 1" in msg and "time 1" in msg
    off = [[(2, 0), (3, 0)]]
    assert "off the" in check(free, off)


def test_check_reports_the_earliest_fault_and_pads_short_paths():
    free = grid("....")
    # agent 1 stays at (1, 0) after its path ends; agent 0 runs into it at time 2
    paths = [[(3, 0), (2, 0), (1, 0)], [(0, 0), (1, 0)]]
    msg = check(free, paths)
    assert "vertex" in msg and "time 2" in msg
    assert check(free, [[(0, 0), (1, 0)], [(3, 0)]]) is None


# ------------------------------------------------------------------------- larger / properties

def random_instance(seed: int, size: int = 16, k: int = 30, density: float = 0.2):
    rng = np.random.default_rng(seed)
    free = rng.random((size, size)) >= density
    # keep the largest 4-connected component so that every goal is reachable
    from scipy.ndimage import label
    lab, _ = label(free)
    sizes = np.bincount(lab.ravel())[1:]
    comp = lab == (1 + int(np.argmax(sizes)))
    ys, xs = np.nonzero(comp)
    pick = rng.choice(xs.size, size=2 * k, replace=False)
    cells = [(int(xs[p]), int(ys[p])) for p in pick]
    return free, cells[:k], cells[k:]


@pytest.mark.parametrize("seed", range(5))
def test_random_16x16_k30(seed):
    free, starts, goals = random_instance(seed)
    sol = solve(free, starts, goals, seed=seed, time_limit=10.0)
    assert_plan(free, starts, goals, sol)


def test_same_seed_same_plan():
    free, starts, goals = random_instance(7)
    a = solve(free, starts, goals, seed=11)
    b = solve(free, starts, goals, seed=11)
    assert a.solved and a.paths == b.paths and a.expanded == b.expanded
    c = solve(free, starts, goals, seed=12)
    assert c.solved and check(free, c.paths) is None


def test_free_may_be_an_int_array():
    free = grid("...", "...").astype(int)
    sol = solve(free, [(0, 0)], [(2, 1)])
    assert sol.solved and sol.sum_of_costs == 3


# ---------------------------------------------------------------------------------- bad inputs

@pytest.mark.parametrize("starts, goals, words", [
    ([(0, 0), (5, 0)], [(1, 0), (2, 0)], ["agent 1", "start", "(5, 0)", "off"]),
    ([(0, 0), (1, 1)], [(1, 0), (2, 0)], ["agent 1", "start", "(1, 1)", "blocked"]),
    ([(0, 0), (1, 0)], [(2, 0), (1, 1)], ["agent 1", "goal", "(1, 1)", "blocked"]),
    ([(0, 0), (0, 0)], [(1, 0), (2, 0)], ["agent 1", "start", "(0, 0)", "agent 0"]),
    ([(0, 0), (1, 0)], [(2, 0), (2, 0)], ["agent 1", "goal", "(2, 0)", "agent 0"]),
    ([(0, 0), (1, 0)], [(2, 0)], ["2 starts", "1 goals"]),
    ([(0, 0), (1.5, 0)], [(1, 0), (2, 0)], ["agent 1", "start", "1.5"]),
    ([(0, 0), (1, 0, 0)], [(1, 0), (2, 0)], ["agent 1", "start", "(1, 0, 0)"]),
    ([(0, 0), "a"], [(1, 0), (2, 0)], ["agent 1", "start"]),
    ([(0, 0), (True, 0)], [(1, 0), (2, 0)], ["agent 1", "start"]),
    ([(0, -1)], [(1, 0)], ["agent 0", "start", "(0, -1)", "off"]),
])
def test_bad_inputs_name_agent_and_cell(starts, goals, words):
    free = grid("...", ".#.")
    with pytest.raises(InputError) as e:
        solve(free, starts, goals)
    for w in words:
        assert w in str(e.value)


def test_bad_free_and_time_limit():
    with pytest.raises(InputError, match="2-D"):
        solve(np.ones(4, dtype=bool), [(0, 0)], [(1, 0)])
    with pytest.raises(InputError, match="time_limit"):
        solve(grid(".."), [(0, 0)], [(1, 0)], time_limit=-1)
    assert solve(grid(".."), [np.array([0, 0])], [(np.int64(1), np.int32(0))]).solved


# --------------------------------------------------------------------------------------- data

def test_movingai_k50(shared_data):
    from cpad.planning.movingai import instance, load_map, load_scenario

    mapf = shared_data / "mapf"
    if not (mapf / "maps" / "random-32-32-20.map").is_file():
        pytest.skip(f"MovingAI files not found under {mapf}")
    g = load_map(mapf / "maps" / "random-32-32-20.map")
    agents = instance(g, load_scenario(mapf / "scen" / "random-32-32-20-random-1.scen"), 50)
    starts, goals = [a.start for a in agents], [a.goal for a in agents]
    sol = solve(g.free, starts, goals, time_limit=10.0)
    assert_plan(g.free, starts, goals, sol)


def test_long_priority_inheritance_chain():
    # a full ring of 1200 agents, each one cell on: one PIBT chain of 1200 pushes (deeper than
    # Python's default recursion limit), solved in one step
    n = 600
    free = np.ones((2, n), dtype=bool)
    ring = [(x, 0) for x in range(n)] + [(x, 1) for x in range(n - 1, -1, -1)]
    goals = ring[1:] + ring[:1]
    sol = solve(free, ring, goals, rotations=True)
    assert_plan(free, ring, goals, sol)
    assert sol.makespan == 1 and sol.sum_of_costs == 2 * n


def test_bad_seed():
    with pytest.raises(InputError, match="seed"):
        solve(grid(".."), [(0, 0)], [(1, 0)], seed=-3)


def test_check_refuses_non_integer_cells():
    free = grid("...")
    assert "agent 1" in check(free, [[(0, 0)], [(1.5, 0)]])
    assert "agent 0" in check(free, [[(0, 0, 1)], [(1, 0)]])
    assert "agent 1" in check(free, [[(0, 0), (1, 0)], ["ab"]])
    assert check(free, [[(0.0, 0.0)], [(2, 0)]]) is None


@pytest.mark.parametrize("scen", ["empty-32-32-even-10", "random-32-32-20-even-10",
                                  "random-32-32-20-random-1", "room-32-32-4-even-10"])
def test_movingai_k100(shared_data, scen):
    from cpad.planning.movingai import instance, load_map, load_scenario

    mapf = shared_data / "mapf"
    map_file = mapf / "maps" / f"{scen.rsplit('-', 2)[0]}.map"
    if not map_file.is_file():
        pytest.skip(f"MovingAI files not found under {mapf}")
    g = load_map(map_file)
    agents = instance(g, load_scenario(mapf / "scen" / f"{scen}.scen"), 100)
    starts, goals = [a.start for a in agents], [a.goal for a in agents]
    sol = solve(g.free, starts, goals, time_limit=10.0)
    assert_plan(g.free, starts, goals, sol)


def rotates(q, r) -> bool:
    """Whether the joint move q -> r has a cycle of agents each entering the next one's cell."""
    at = {c: i for i, c in enumerate(q)}
    for i0 in range(len(q)):
        i, seen = i0, set()
        while i is not None and i not in seen:
            seen.add(i)
            i = at.get(r[i]) if r[i] != q[i] else None
        if i is not None and i == i0:
            return True
    return False


def brute_force_solvable(free: np.ndarray, starts, goals, rotations: bool = True) -> bool:
    """Breadth-first search over joint configurations (tiny instances only)."""
    from itertools import product

    h, w = free.shape

    def moves(c):
        x, y = c
        out = [c]
        for dx, dy in ((1, 0), (0, 1), (-1, 0), (0, -1)):
            if 0 <= x + dx < w and 0 <= y + dy < h and free[y + dy, x + dx]:
                out.append((x + dx, y + dy))
        return out

    start, goal = tuple(starts), tuple(goals)
    seen, frontier = {start}, [start]
    while frontier:
        nxt = []
        for q in frontier:
            if q == goal:
                return True
            for r in product(*(moves(c) for c in q)):
                if len(set(r)) < len(r) or r in seen:
                    continue
                if any(r[i] == q[j] and r[j] == q[i] for i in range(len(q))
                       for j in range(i + 1, len(q))):
                    continue
                if not rotations and rotates(q, r):
                    continue
                seen.add(r)
                nxt.append(r)
        frontier = nxt
    return False


def test_complete_on_tiny_instances_against_brute_force():
    rng = np.random.default_rng(5)
    unsolvable = 0
    for trial in range(60):
        free = np.ones((3, 3), dtype=bool)
        free.ravel()[rng.choice(9, size=int(rng.integers(0, 4)), replace=False)] = False
        cells = [(int(c % 3), int(c // 3)) for c in np.flatnonzero(free.ravel())]
        k = int(rng.integers(2, min(4, len(cells)) + 1))
        pick = rng.permutation(len(cells))
        starts = [cells[p] for p in pick[:k]]
        goals = [cells[p] for p in rng.permutation(len(cells))[:k]]
        rot = bool(trial % 2)  # with and without rotations, each against its own search
        sol = solve(free, starts, goals, seed=trial, time_limit=10.0, rotations=rot)
        if "unreachable" in sol.reason:
            continue
        expected = brute_force_solvable(free, starts, goals, rotations=rot)
        assert sol.solved == expected, (free, starts, goals, rot, sol.reason)
        if sol.solved:
            assert_plan(free, starts, goals, sol)
            if not rot:
                assert not any(rotates(tuple(p[t] for p in sol.paths),
                                       tuple(p[t + 1] for p in sol.paths))
                               for t in range(sol.makespan))
        else:
            unsolvable += 1
            assert "no solution" in sol.reason
    assert unsolvable > 0  # the comparison saw both outcomes


def test_both_distance_fields_agree():
    # the numpy layered BFS (small problems) and scipy's (large ones) give the same distances
    from cpad.planning import lacam

    for seed in range(3):
        free, _, goals = random_instance(seed, size=20, k=40, density=0.3)
        cell_of, where, nbrs = lacam._graph(free)
        g = [int(cell_of[y * free.shape[1] + x]) for x, y in goals]
        a = lacam._distances_layered(free, where, g)
        b, unreachable = lacam._distances_csgraph(nbrs, g)
        assert unreachable == len(nbrs) and b.dtype == np.uint16   # 2 bytes a distance
        assert np.array_equal(a, b)
        assert (a == len(nbrs)).any()  # unreachable cells (other components) are marked V


def test_compact_distances_keep_every_order():
    """Above 65,535 cells "unreachable" becomes 65,535 in 16 bits (every real distance is
    below it), so the distances' order, which is all the search reads, is kept."""
    from cpad.planning import lacam

    d = np.array([[0, 5, 70_000, 12], [70_000, 0, 3, 70_000]])
    c, unreachable = lacam._compact(d, 70_000)
    assert c.dtype == np.uint16 and unreachable == 0xFFFF
    assert np.array_equal(np.argsort(c, axis=1, kind="stable"),
                          np.argsort(d, axis=1, kind="stable"))
    big = np.array([[0, 66_000, 70_000]])
    c, unreachable = lacam._compact(big, 70_000)       # a real distance too long for 16 bits
    assert c.dtype == np.uint32 and unreachable == 70_000 and np.array_equal(c, big)


def test_distance_tables_are_bounded(monkeypatch):
    from cpad import limits

    monkeypatch.setattr(limits, "MAX_MAPF_DISTANCES", 100)
    free = np.ones((10, 10), dtype=bool)
    with pytest.raises(InputError, match="MAX_MAPF_DISTANCES"):
        solve(free, [(0, 0), (1, 0)], [(9, 9), (8, 9)])
