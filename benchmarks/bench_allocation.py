"""Allocation and survey figures for issue 25: cpad.allocate against the exact MILP and the greedy
baseline, and survey coverage.

Instances: a warehouse grid of 1 m cells (``--width`` x ``--height``, shelf rows with aisles, a
cross aisle; a CellMap, so costs are 4-connected path lengths from the distance fields), robots
on random free cells, pick-and-drop tasks between random free cells with service times 0-5 s at
each end and release times 0-``--release`` s, speed 1 m/s; all seeded.

* **(e) against the optimum**: on small instances (2x4 ... 8x12 robots x tasks) every method's
  makespan over the MILP's (``scipy.optimize.milp``, HiGHS; ``optimal`` says it proved it;
  its CPU includes the regret run that bounds it);
  target: regret's median ratio <= 1.05. The sum-of-completion objective likewise on the smaller
  sizes (its program is much harder for HiGHS: ``--sum-max-tasks``).
* **(d) greedy nearest-first against cpad's allocation** at 20 robots x 60 tasks: the
  makespan reduction ``1 - regret / greedy`` (target: median >= 0.10), and the sum objective's.
* **CPU** of each method per size (process time, cost fields included; the machine is shared,
  so read ratios between methods, not absolute figures).
* **Survey**: coverage of a free polygon and of one with obstacles (FreeSpace walls) by
  ``plan_survey`` (target >= 0.95), viewpoints, tour length, CPU; and the paper's three ATVs:
  the survey split in three and allocated (makespan).

    python benchmarks/bench_allocation.py [--quick] [--seeds 5] [--milp-time-limit 60]

``--quick``: 3 seeds and sizes up to 6x10 (about a minute). The last line of stdout is one JSON
object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from cpad.planning import CellMap, FreeSpace
from cpad.tasks import Sensor, allocate, pick_and_drop, plan_survey

SMALL = [(2, 4), (3, 6), (4, 8), (6, 10), (8, 12)]
METHODS = ("regret", "hungarian", "greedy")


def warehouse(width: int, height: int) -> CellMap:
    """Shelf rows two cells deep every fourth row, broken by a cross aisle in the middle."""
    free = np.ones((height, width), dtype=bool)
    for y in range(2, height - 2, 4):
        free[y:y + 2, 2:width - 2] = False
    free[:, width // 2 - 1:width // 2 + 1] = True
    return CellMap(free)


def instance(cm: CellMap, m: int, n: int, seed: int, release: float):
    rng = np.random.default_rng(seed)
    cells = np.argwhere(cm.free)[:, ::-1] + 0.5  # (x, y) centres

    def pick():
        return tuple(cells[rng.integers(len(cells))].tolist())

    robots = {f"r{i}": pick() for i in range(m)}
    tasks = [pick_and_drop(f"t{j}", pick(), pick(), pick_service=float(rng.uniform(0, 5)),
                           drop_service=float(rng.uniform(0, 5)),
                           release=float(rng.uniform(0, release))) for j in range(n)]
    return robots, tasks


def _value(a, objective):
    return a.makespan if objective == "makespan" else a.sum_completion


def against_milp(cm, sizes, seeds, objective, release, time_limit):
    rows = []
    for m, n in sizes:
        ratios = {k: [] for k in METHODS}
        cpu = {k: [] for k in METHODS + ("milp",)}
        proved = 0
        for s in range(seeds):
            robots, tasks = instance(cm, m, n, 1000 * m + n + s, release)
            ref = allocate(robots, tasks, map=cm, method="milp", objective=objective,
                           time_limit=time_limit)
            proved += bool(ref.optimal)
            cpu["milp"].append(ref.cpu)
            for k in METHODS:
                a = allocate(robots, tasks, map=cm, method=k, objective=objective)
                ratios[k].append(_value(a, objective) / _value(ref, objective))
                cpu[k].append(a.cpu)
        rows.append({"robots": m, "tasks": n, "seeds": seeds, "milp_proved_optimal": proved,
                     "median_ratio_to_milp": {k: round(statistics.median(v), 4)
                                              for k, v in ratios.items()},
                     "worst_ratio_to_milp": {k: round(max(v), 4) for k, v in ratios.items()},
                     "median_cpu_s": {k: round(statistics.median(v), 4) for k, v in cpu.items()}})
        print(f"[{objective}] {m}x{n}: {rows[-1]['median_ratio_to_milp']}  milp cpu "
              f"{rows[-1]['median_cpu_s']['milp']} s, proved {proved}/{seeds}", flush=True)
    return rows


def greedy_vs_cpad(cm, m, n, seeds, release):
    out = {}
    for objective in ("makespan", "sum"):
        gain = {k: [] for k in ("regret", "hungarian")}
        cpu = {k: [] for k in METHODS}
        for s in range(seeds):
            robots, tasks = instance(cm, m, n, 7000 + s, release)
            g = allocate(robots, tasks, map=cm, method="greedy", objective=objective)
            cpu["greedy"].append(g.cpu)
            for k in gain:
                a = allocate(robots, tasks, map=cm, method=k, objective=objective)
                assert not a.unassigned, a.unassigned
                gain[k].append(1 - _value(a, objective) / _value(g, objective))
                cpu[k].append(a.cpu)
        out[objective] = {"median_reduction_vs_greedy": {k: round(statistics.median(v), 4)
                                                         for k, v in gain.items()},
                          "min_reduction_vs_greedy": {k: round(min(v), 4)
                                                      for k, v in gain.items()},
                          "median_cpu_s": {k: round(statistics.median(v), 4)
                                           for k, v in cpu.items()}}
        print(f"(d) {m}x{n} {objective}: {out[objective]}", flush=True)
    return out


def surveys():
    area = [(0, 0), (40, 0), (40, 30), (0, 30)]
    walls = [[(10, 5), (12, 5), (12, 25), (10, 25)], [(22, 0), (24, 0), (24, 18), (22, 18)],
             [(30, 20), (36, 20), (36, 22), (30, 22)]]
    res = {}
    for name, fmap in (("free", None), ("obstacles", FreeSpace((-5, -5, 45, 35), walls))):
        for sname, sensor in (("all_round_5m", Sensor(5.0)),
                              ("fov90_8m", Sensor(8.0, fov=np.pi / 2, headings=8))):
            t = time.process_time()
            plan = plan_survey(area, sensor, map=fmap, radius=0.5)
            cpu = time.process_time() - t
            res[f"{name}/{sname}"] = {"coverage": round(plan.coverage, 4),
                                      "viewpoints": len(plan.viewpoints),
                                      "tour_length_m": round(plan.tour_length, 1),
                                      "cpu_s": round(cpu, 3)}
            print(f"survey {name}/{sname}: {res[f'{name}/{sname}']}", flush=True)
    # the paper's three ATVs: one area, split in three, allocated from one corner
    fmap = FreeSpace((-5, -5, 45, 35), walls)
    plan = plan_survey(area, Sensor(5.0), map=fmap, radius=0.5)
    parts = plan.tasks("area", 3, service=2.0)
    robots = {f"atv{i}": (-3.0 + 1.5 * i, -3.0) for i in range(3)}
    one = allocate(robots, plan.tasks("area", 1, service=2.0), map=fmap, radius=0.5)
    three = allocate(robots, parts, map=fmap, radius=0.5)
    res["three_atvs"] = {"makespan_one_robot_s": round(one.makespan, 1),
                         "makespan_three_robots_s": round(three.makespan, 1),
                         "speedup": round(one.makespan / three.makespan, 2),
                         "sequences": three.sequences}
    print(f"three ATVs: {res['three_atvs']}", flush=True)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--milp-time-limit", type=float, default=60.0)
    ap.add_argument("--sum-max-tasks", type=int, default=8)
    ap.add_argument("--release", type=float, default=30.0)
    ap.add_argument("--width", type=int, default=30)
    ap.add_argument("--height", type=int, default=22)
    args = ap.parse_args(argv)
    seeds = 3 if args.quick else args.seeds
    sizes = SMALL[:4] if args.quick else SMALL
    cm = warehouse(args.width, args.height)
    t0 = time.perf_counter()
    e_mk = against_milp(cm, sizes, seeds, "makespan", args.release, args.milp_time_limit)
    e_sum = against_milp(cm, [s for s in sizes if s[1] <= args.sum_max_tasks], seeds, "sum",
                         args.release, args.milp_time_limit)
    big = warehouse(2 * args.width, 2 * args.height)
    d = greedy_vs_cpad(big, 20, 60, seeds, 2 * args.release)
    sv = surveys()
    worst_e = max(r["median_ratio_to_milp"]["regret"] for r in e_mk)
    out = {"bench": "allocation", "quick": args.quick, "seeds": seeds,
           "map": f"warehouse {args.width}x{args.height} cells (20x60: "
                  f"{2 * args.width}x{2 * args.height})",
           "e_makespan_vs_milp": e_mk, "e_sum_vs_milp": e_sum, "d_greedy_vs_cpad_20x60": d,
           "survey": sv,
           "targets": {
               "regret_median_within_5pc_of_milp": worst_e <= 1.05,
               "regret_10pc_below_greedy_makespan_20x60":
                   d["makespan"]["median_reduction_vs_greedy"]["regret"] >= 0.10,
               "survey_coverage_95pc": all(v["coverage"] >= 0.95 for k, v in sv.items()
                                           if k != "three_atvs")},
           "note": "CPU is process time on a shared 2-core machine: compare methods, not runs",
           "wall_s": round(time.perf_counter() - t0, 1)}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
