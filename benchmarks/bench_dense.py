"""Dense fleets: cpad.planning.plan_fleet on crowded maps, beside pymapf's LaCAM in the same run.

Families:

* MovingAI 32x32 maps and scenarios (``../shared/data/mapf``, through ``_data.data_dir``; the
  family is skipped with its reason when the folder is absent), the first k agents;
* generated maps with one-cell corridors: a maze (seeded depth-first carving) and rooms with
  one-cell doors, random distinct starts and goals (seeded);
* random continuous instances: each robot a random 2-5 segment polyline in a 15-40 m square
  (free space, no obstacles), starts and goals at least 2 radii + margin apart; plan_fleet keeps
  the polylines where it can and replans the rest.

Grid settings: one cell = 1 m, footprint radius ``--radius`` (0.45 m, as bench_mapf), margin
0.05 m, stopping distance 0.25 m, 1 m/s, accelerations 10 m/s^2, executor step 0.1 s. The
radius matters to cpad: around a shared cell a region reaches ``2 radius + margin`` along each
path, and regions closer than the stopping distance share one critical section; at 0.45 m two
shared cells two apart already merge, at 0.35 m they do not.

Per instance: ``success`` (plan_fleet feasible, then executed by cpad's Executor with no
contact, no region violation, no deadlock, all arrived), ``soc_ratio`` (sum of arrival times
over the sum of individual 4-connected shortest path lengths), ``makespan`` [s], ``plan_cpu_s``;
LaCAM's ``solved`` and ``soc_ratio`` (first solution, same lower bound); the **delay test**:
random pauses (rate 0.02/s, 1-5 s each) executed (a) by cpad's Executor on plan_fleet's
coordination and (b) open loop: each robot following LaCAM's timed plan on its own clock
(paused time shifts only its own plan), collisions counted at the executor's step when two
footprints overlap.

    python benchmarks/bench_dense.py [--quick] [--time-limit 10] [--no-lacam] [--radius 0.45]
                                     [--no-compare-timed]
                                     [--families movingai generated continuous]
                                     [--continuous-instances N] [--ks K ...]

``--quick``: one MovingAI scenario at k = 10, 25, the maze at k = 10 and 10 continuous instances
(a few minutes); the full set: 4 scenarios at k = 10, 25, 50, 100, 200, maze and rooms at the
same k, 60 continuous instances of 2-30 robots. The last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import statistics
import sys
import time
from typing import Any

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from cpad.executor import Executor  # noqa: E402
from cpad.planning import FreeSpace, plan_fleet  # noqa: E402
from cpad.planning import movingai as MA  # noqa: E402

import _mapf as M  # noqa: E402
from _data import data_root  # noqa: E402

SCENARIOS = ("empty-32-32-even-10", "random-32-32-20-even-10", "random-32-32-20-random-1",
             "room-32-32-4-even-10")
MARGIN, STOP = 0.05, 0.25
EXEC = dict(dt=0.1, accel=10.0, decel=10.0, deadlock_timeout=15.0)


def maze(n: int, seed: int) -> np.ndarray:
    """A (2n+1)^2 maze of one-cell corridors (depth-first carving), a few walls knocked out so
    that it has loops."""
    rng = np.random.default_rng(seed)
    free = np.zeros((2 * n + 1, 2 * n + 1), dtype=bool)
    seen = np.zeros((n, n), dtype=bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    free[1, 1] = True
    while stack:
        x, y = stack[-1]
        nb = [(x + dx, y + dy) for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
              if 0 <= x + dx < n and 0 <= y + dy < n and not seen[y + dy, x + dx]]
        if not nb:
            stack.pop()
            continue
        nx, ny = nb[int(rng.integers(len(nb)))]
        seen[ny, nx] = True
        free[2 * ny + 1, 2 * nx + 1] = free[y + ny + 1, x + nx + 1] = True
        stack.append((nx, ny))
    walls = np.argwhere(~free[1:-1, 1:-1]) + 1
    for y, x in walls[rng.choice(len(walls), len(walls) // 10, replace=False)]:
        free[y, x] = True
    return free


def rooms(n_rooms: int = 4, size: int = 7) -> np.ndarray:
    """n x n rooms of ``size`` cells, walls one cell thick, one-cell doors in every wall."""
    W = n_rooms * (size + 1) + 1
    free = np.ones((W, W), dtype=bool)
    free[::size + 1, :] = False
    free[:, ::size + 1] = False
    for i in range(n_rooms):
        for j in range(1, n_rooms):
            c = i * (size + 1) + 1 + size // 2
            free[j * (size + 1), c] = True
            free[c, j * (size + 1)] = True
    return free


def random_endpoints(free: np.ndarray, k: int, seed: int) -> tuple[list, list] | None:
    cells = np.argwhere(free)[:, ::-1]
    if 2 * k > len(cells):
        return None
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(cells), 2 * k, replace=False)
    pts = cells[idx] + 0.5
    return [tuple(p) for p in pts[:k]], [tuple(p) for p in pts[k:]]


def lower_bound(free: np.ndarray, starts, goals) -> int:
    g = MA.GridMap("g", free)
    return sum(int(M.distance_field(g, (int(b[0]), int(b[1])))[int(a[1]), int(a[0])])
               for a, b in zip(starts, goals))


def figures(res, lb: float) -> dict:
    ok = res.all_arrived and not res.collisions and not res.region_violations and not res.deadlock
    out = {"success": bool(ok), "collisions": res.collisions}
    if res.all_arrived and lb:
        out["soc_ratio"] = round(sum(res.arrival_time.values()) / lb, 4)
        out["makespan"] = round(float(res.makespan), 2)
    return out


def open_loop(tp, pauses: dict, radius: float, dt: float = 0.1) -> dict:
    """Each robot follows its timed plan on its own clock (paused time shifts its plan)."""
    robots = list(tp.schedule)
    horizon = tp.makespan + max(sum(d for _, d in pauses.get(r, ())) for r in robots) + 5
    hits = set()
    for t in np.arange(0.0, horizon, dt):
        pos = []
        for r in robots:
            own = t - sum(min(d, max(0.0, t - t0)) for t0, d in pauses.get(r, ()))
            pos.append(tp.position(r, own))
        P = np.array(pos)
        d = np.hypot(*(P[:, None, :] - P[None, :, :]).transpose(2, 0, 1))
        i, j = np.nonzero(np.triu(d < 2 * radius, 1))
        hits.update(zip(i.tolist(), j.tolist()))
    return {"collisions": len(hits), "success": not hits}


@contextlib.contextmanager
def certify_clock():
    """CPU time [s] spent in cpad.certificate.certify while the block runs (a one-item list)."""
    import cpad.certificate as CE

    real, spent = CE.certify, [0.0]

    def timed(*a, **kw):
        t = time.process_time()
        try:
            return real(*a, **kw)
        finally:
            spent[0] += time.process_time() - t

    CE.certify = timed
    try:
        yield spent
    finally:
        CE.certify = real


def grid_instance(name: str, free: np.ndarray, starts, goals, args, pymapf) -> dict:
    from cpad.planning.timed import solve_on_grid

    R = args.radius
    k = len(starts)
    lb = lower_bound(free, starts, goals)
    row: dict[str, Any] = {"instance": name, "k": k, "lower_bound": lb}
    t0 = time.process_time()
    with certify_clock() as cert_cpu:
        fp = plan_fleet(free, starts, goals, R, margin=MARGIN, stopping_distance=STOP,
                        speeds=1.0, time_limit=args.time_limit, seed=0,
                        compare_timed=not args.no_compare_timed,
                        timed_first=not args.no_timed_first)
    row["plan_cpu_s"] = round(time.process_time() - t0, 3)
    # the safety certificate's share of it (every build and timed plan is certified)
    row["certify_cpu_s"] = round(cert_cpu[0], 4)
    row["certify_share"] = round(cert_cpu[0] / max(row["plan_cpu_s"], 1e-9), 4)
    row["feasible"], row["method"] = bool(fp), fp.method
    row["blocking_left"] = len(fp.problems)
    mapf = next((d for d in fp.steps if d["step"] in ("timed_first", "timed_paths")
                 and d.get("solver_solved")), None)
    if mapf is not None and lb:  # cpad's own LaCAM plan, before execution
        row["cpad_mapf_soc_ratio"] = round(mapf["solver_sum_of_costs"] / lb, 4)
    cmp = next((d for d in fp.steps if d["step"] == "compare_timed"), None)
    if cmp is not None:  # plan_fleet's choice between its fixed paths and LaCAM's plan
        row["compare_timed"] = {k: cmp[k] for k in ("chosen", "fixed_expected_s",
                                                    "timed_expected_s", "timed_feasible")}
    if fp:
        row["cpad"] = figures(Executor(fp.coordination, **EXEC).run(), lb)
        ex = Executor(fp.coordination, seed=1, pause_rate=0.02, pause_duration=(1.0, 5.0), **EXEC)
        pauses = ex.pauses
        row["delay_cpad"] = figures(ex.run(), lb)
    else:
        row["cpad"] = {"success": False}
        pauses = None
    if pymapf is not None:
        S = {f"r{i}": s for i, s in enumerate(starts)}
        G = {f"r{i}": g for i, g in enumerate(goals)}
        t0 = time.process_time()
        tp = solve_on_grid(free, S, G, R, seed=0, time_limit=args.time_limit, margin=MARGIN,
                           stopping_distance=STOP, speeds=1.0, solver="pymapf")
        lac = {"solved": bool(tp.extra.get("solver_solved")),
               "cpu_s": round(tp.extra.get("solver_cpu_s", time.process_time() - t0), 3)}
        if lac["solved"]:
            lac["soc_ratio"] = round(tp.extra["solver_sum_of_costs"] / lb, 4) if lb else None
            lac["makespan"] = tp.extra["solver_makespan"]
            if pauses is not None:
                # the same pauses as cpad's run (both name robots r0, r1, ...)
                lac["delay_open_loop"] = open_loop(tp, pauses, R)
        row["lacam"] = lac
    return row


def continuous_instance(n: int, seed: int, args) -> dict:
    rng = np.random.default_rng(seed)
    side = float(rng.uniform(15, 40))
    fs = FreeSpace((0, 0, side, side), resolution=0.25)
    r, margin = 0.5, 0.2
    lines, tries = [], 0
    while len(lines) < n and tries < 2000:
        tries += 1
        m = int(rng.integers(2, 6))
        pts = rng.uniform(1.0, side - 1.0, size=(m + 1, 2))
        ends = [ln[0] for ln in lines] + [ln[-1] for ln in lines]
        if all(np.hypot(*(pts[0] - e)) > 2 * r + margin + 0.1 and
               np.hypot(*(pts[-1] - e)) > 2 * r + margin + 0.1 for e in ends):
            lines.append(pts)
    robots = {f"r{i}": ln for i, ln in enumerate(lines)}
    t0 = time.process_time()
    fp = plan_fleet(fs, {q: p[0] for q, p in robots.items()}, {q: p[-1] for q, p in robots.items()},
                    r, margin=margin, paths=robots, time_limit=args.time_limit, seed=seed)
    row = {"instance": f"continuous-{seed}", "k": len(robots), "side_m": round(side, 1),
           "plan_cpu_s": round(time.process_time() - t0, 3), "feasible": bool(fp),
           "method": fp.method, "changed": len(fp.changed)}
    if fp:
        res = Executor(fp.coordination, seed=seed, speed_range=(0.5, 1.0), pause_rate=0.02,
                       start_delay=5.0, deadlock_timeout=30.0).run()
        row["success"] = bool(res.all_arrived and not res.collisions and not res.deadlock
                              and not res.region_violations)
        row["collisions"] = res.collisions
    else:
        row["success"] = False
    return row


def _median(xs):
    xs = [x for x in xs if x is not None]
    return round(statistics.median(xs), 4) if xs else None


def summarise(rows: list[dict]) -> dict:
    out: dict[str, Any] = {}
    for k in sorted({r["k"] for r in rows}):
        g = [r for r in rows if r["k"] == k]
        lac = [r["lacam"] for r in g if "lacam" in r]
        solved_by_lacam = [r for r in g if r.get("lacam", {}).get("solved")]
        out[str(k)] = {
            "instances": len(g),
            "success": round(sum(r["cpad"]["success"] for r in g) / len(g), 4),
            "success_where_lacam_solved": round(sum(r["cpad"]["success"] for r in solved_by_lacam)
                                                / len(solved_by_lacam), 4) if solved_by_lacam else None,
            "soc_ratio_median": _median([r["cpad"].get("soc_ratio") for r in g]),
            "makespan_median": _median([r["cpad"].get("makespan") for r in g]),
            "plan_cpu_s_median": _median([r["plan_cpu_s"] for r in g]),
            "certify_share_median": _median([r.get("certify_share") for r in g]),
            "certify_share_max": max((r.get("certify_share", 0.0) for r in g), default=None),
            "methods": {m: sum(r["method"] == m for r in g) for m in sorted({r["method"] for r in g})},
            "compared_with_timed": sum("compare_timed" in r for r in g),
            "lacam_solved": round(sum(x["solved"] for x in lac) / len(lac), 4) if lac else None,
            "lacam_soc_ratio_median": _median([x.get("soc_ratio") for x in lac]),
            "cpad_mapf_soc_ratio_median": _median([r.get("cpad_mapf_soc_ratio") for r in g]),
            # per instance both solved: cpad's soc_ratio over LaCAM's (target <= 1.05)
            "soc_ratio_over_lacam_median": _median([
                r["cpad"]["soc_ratio"] / r["lacam"]["soc_ratio"] for r in g
                if r["cpad"].get("soc_ratio") and r.get("lacam", {}).get("soc_ratio")]),
            "lacam_makespan_median": _median([x.get("makespan") for x in lac]),
            "lacam_cpu_s_median": _median([x.get("cpu_s") for x in lac]),
            "delay_cpad_collisions": sum(r.get("delay_cpad", {}).get("collisions", 0) for r in g),
            "delay_cpad_success": round(sum(r.get("delay_cpad", {}).get("success", False) for r in g)
                                        / len(g), 4),
            "delay_open_loop_collisions": sum(x.get("delay_open_loop", {}).get("collisions", 0)
                                              for x in lac),
            "delay_open_loop_runs": sum("delay_open_loop" in x for x in lac),
        }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--time-limit", type=float, default=10.0, help="[s] CPU per plan_fleet call")
    ap.add_argument("--no-lacam", action="store_true")
    ap.add_argument("--no-compare-timed", action="store_true",
                    help="plan_fleet(compare_timed=False): keep a feasible fixed-path plan "
                         "without trying the MAPF solver's (the before figures)")
    ap.add_argument("--no-timed-first", action="store_true",
                    help="plan_fleet(timed_first=False): repair fixed paths before trying the "
                         "MAPF solver's plan (the before figures)")
    ap.add_argument("--ks", type=int, nargs="+", default=None,
                    help="numbers of agents on the grid maps (default 10 25 50 100 200, "
                         "--quick 10 25)")
    ap.add_argument("--continuous-instances", type=int, default=None,
                    help="random continuous instances, 2-30 robots spread evenly over them, "
                         "seeds 0.. (default 60, --quick 10)")
    ap.add_argument("--families", nargs="+", default=["movingai", "generated", "continuous"],
                    choices=["movingai", "generated", "continuous"])
    ap.add_argument("--radius", type=float, default=0.45,
                    help="[m] grid footprint radius (with the 0.05 m margin at most 0.475: "
                         "robots on neighbouring cells must not conflict)")
    args = ap.parse_args(argv)
    if 2 * args.radius + MARGIN > 1.0 + 1e-9:
        ap.error("2 * radius + margin must be at most 1 m")
    ks = args.ks or ([10, 25] if args.quick else [10, 25, 50, 100, 200])
    scens = SCENARIOS[1:2] if args.quick else SCENARIOS
    pymapf, note = None, "disabled (--no-lacam)"
    if not args.no_lacam:
        try:
            import pymapf  # noqa: F401
            note = f"pymapf {pymapf.__version__}: LaCAM, first solution, seed 0"
        except ImportError as e:
            note = f"not installed: {e}"
    t_start = time.perf_counter()
    # planning CPU excludes importing the modules plan_fleet loads on first use (a mission
    # pays it once): a three-robot grid instance first
    warm = np.ones((4, 4), dtype=bool)
    plan_fleet(warm, [(0.5, 0.5), (3.5, 0.5), (0.5, 3.5)], [(3.5, 3.5), (0.5, 3.5), (3.5, 0.5)],
               0.3, margin=MARGIN, stopping_distance=STOP, speeds=1.0, time_limit=5.0)
    grid_rows, skipped = [], {}
    data = data_root() / "mapf"
    if "movingai" not in args.families:
        scens = ()
    elif not data.is_dir():
        skipped["movingai"] = f"no MovingAI data at {data} (set CPAD_DATA)"
        scens = ()
    for scen in scens:
        agents = MA.load_scenario(data / "scen" / f"{scen}.scen")
        grid = MA.load_map(data / "maps" / agents[0].map_name)
        for k in ks:
            if k > len(agents):
                continue
            inst = MA.instance(grid, agents, k, source=scen)
            row = grid_instance(scen, grid.free, [(a.start[0] + .5, a.start[1] + .5) for a in inst],
                                [(a.goal[0] + .5, a.goal[1] + .5) for a in inst], args, pymapf)
            grid_rows.append(row)
            print(json.dumps(row), flush=True)
    gen = [("maze-15", maze(15, 0))] + ([] if args.quick else [("rooms-4x7", rooms())])
    gen = gen if "generated" in args.families else []
    gen_rows = []
    for name, free in gen:
        for k in ks[:1] if args.quick else ks:
            ends = random_endpoints(free, k, seed=k)
            if ends is None:
                continue
            row = grid_instance(name, free, *ends, args, pymapf)
            gen_rows.append(row)
            print(json.dumps(row), flush=True)
    cont = []
    n_inst = 0 if "continuous" not in args.families else args.continuous_instances or (
        10 if args.quick else 60)
    for i in range(n_inst):
        n = 2 + (i * (8 if args.quick else 28)) // max(1, n_inst - 1)
        row = continuous_instance(n, seed=i, args=args)
        cont.append(row)
        print(json.dumps(row), flush=True)
    result = {
        "benchmark": "dense", "quick": args.quick, "pymapf": note, "skipped": skipped,
        "settings": {"radius_m": args.radius, "margin_m": MARGIN, "stopping_distance_m": STOP,
                     "time_limit_cpu_s": args.time_limit,
                     "compare_timed": not args.no_compare_timed, "pause_rate_per_s": 0.02,
                     "pause_s": [1, 5]},
        "movingai_by_k": summarise(grid_rows),
        "generated_by_k": summarise(gen_rows),
        "continuous": {"instances": len(cont),
                       "solved": round(sum(r["success"] for r in cont) / len(cont), 4)
                       if cont else None,
                       "feasible": round(sum(r["feasible"] for r in cont) / len(cont), 4)
                       if cont else None,
                       "solved_by_robots": {f"{lo}-{lo + 4}": round(statistics.mean(
                           r["success"] for r in cont if lo <= r["k"] <= lo + 4), 4)
                           for lo in range(2, 31, 5)
                           if any(lo <= r["k"] <= lo + 4 for r in cont)},
                       "plan_cpu_s_median": _median([r["plan_cpu_s"] for r in cont]),
                       "collisions": sum(r.get("collisions", 0) for r in cont)},
        "wall_s": round(time.perf_counter() - t_start, 1),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
