"""Arbiter throughput: robot-updates per second with 1,000 robots.

Workload: the random walks of ``bench_builder.py`` (100 segments of 1 m, 400 m^2 per robot),
with robots whose plans the builder reports as blocking (a start or goal parked in a region that
fixed paths cannot order) replaced by fresh walks until 1,000 robots form a feasible
coordination. The robots are then driven as the executor would drive them: every step of
``--dt`` seconds each robot reports its progress, the arbiter answers with every robot's limit,
and each robot advances at its cruise speed (drawn in [0.8, 1.2] m/s) up to that limit
(holding at it, arriving at its goal). Only the arbiter's ``update(t, reports)`` call (which
takes the reports and returns all decisions) is timed.

Figures (medians over ``--repeat`` missions, each to the last arrival or ``--max-steps``
steps, by default the first, busiest 100 s of a mission whose last robot arrives after
~190 s; whole missions give ~110,000 updates/s, as arrived robots are cheap):

* ``updates_per_s``: reports processed (each answered with a decision) per second of arbiter
  CPU time (``time.process_time``), for the ``cpad`` policy; target >= 50,000;
* baselines measured in the same run on the same workload: the ``fixed`` and ``none``
  policies (cheaper decisions: no approach test / no grants), and the raw Python cost of
  constructing the ``RobotReport`` objects (reports built per second);
* the share of the cpad arbiter's time spent taking reports versus deciding (one more mission
  with the two timed apart).

    python benchmarks/bench_runtime.py [--robots 1000] [--repeat 3] [--dt 0.1]

The last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import cpad  # noqa: E402
from cpad.runtime import Arbiter, RobotMode, RobotReport  # noqa: E402

from bench_builder import MARGIN, RADIUS, random_paths  # noqa: E402
from bench_mapf import blocking_cover  # noqa: E402

TARGET = 50_000  # robot-updates per second
STOPPING_DISTANCE = 0.5  # [m]


def feasible_fleet(n: int, seed: int, *, max_rounds: int = 50):
    """``n`` random walks whose coordination has no blocking problem: robots named in blocking
    problems (a greedy cover, most-named first) are replaced by fresh walks until none is left."""
    rng_seed = seed
    pool = random_paths(n, seed=rng_seed)
    fresh = 0
    for _ in range(max_rounds):
        coord = cpad.build(pool, cpad.Footprint(RADIUS), margin=MARGIN,
                           stopping_distance=STOPPING_DISTANCE)
        drop = blocking_cover(coord)
        if not drop:
            return pool, coord
        rng_seed += 1
        # Fresh walks in the same square (random_paths' square depends on its n, so draw n walks
        # and keep as many as were dropped).
        extra = list(random_paths(n, seed=rng_seed).values())[:len(drop)]
        pool = {r: w for r, w in pool.items() if r not in drop}
        for w in extra:
            pool[f"r{n + fresh}"] = w
            fresh += 1
    raise RuntimeError(f"no feasible fleet of {n} robots after {max_rounds} rounds")


def drive(coord, policy: str, *, dt: float, seed: int, max_steps: int,
          split: bool = False) -> dict:
    """One mission to the last arrival (or 10 s without progress); times the arbiter's
    ``update(t, reports)`` calls. ``split``: call ``report`` for each robot, then ``update(t)``,
    and time the two parts apart (``report_cpu_s``)."""
    arb = Arbiter(coord, policy=policy)
    robots = list(coord.paths)
    length = [coord.paths[r].length for r in robots]
    rng = np.random.default_rng(seed)
    cruise = rng.uniform(0.8, 1.2, len(robots)).tolist()
    s = [0.0] * len(robots)
    v = [0.0] * len(robots)
    mode = [RobotMode.MOVING] * len(robots)
    arb_cpu = arb_wall = build_cpu = report_cpu = 0.0
    n_reports = steps = 0
    stalled = 0
    t = 0.0
    holding, arrived, moving = RobotMode.HOLDING, RobotMode.ARRIVED, RobotMode.MOVING
    while steps < max_steps:
        c0 = time.process_time()
        reports = [RobotReport(r, s[i], v[i], mode[i], t) for i, r in enumerate(robots)]
        c1 = time.process_time()
        w0 = time.perf_counter()
        if split:
            arb.t = t
            for rep in reports:
                arb.report(rep)
            report_cpu += time.process_time() - c1
            decisions = arb.update(t)
        else:
            decisions = arb.update(t, reports)
        w1 = time.perf_counter()
        c2 = time.process_time()
        build_cpu += c1 - c0
        arb_cpu += c2 - c1
        arb_wall += w1 - w0
        n_reports += len(reports)
        steps += 1
        progressed = False
        for i, r in enumerate(robots):
            if mode[i] is arrived:
                continue
            lim = min(decisions[r].limit, length[i])
            ds = min(cruise[i] * dt, max(0.0, lim - s[i]))
            s[i] += ds
            v[i] = ds / dt
            progressed |= ds > 0
            if s[i] >= length[i] - 1e-9:
                mode[i], v[i] = arrived, 0.0
            elif s[i] >= lim - 1e-9:
                mode[i] = holding
            else:
                mode[i] = moving
        t = round(t + dt, 9)
        if all(m is arrived for m in mode):
            break
        stalled = 0 if progressed else stalled + 1
        if stalled * dt > 10.0:
            break
    return {"reports": n_reports, "steps": steps, "sim_time_s": t,
            "arrived": sum(m is arrived for m in mode), "arbiter_cpu_s": arb_cpu,
            "arbiter_wall_s": arb_wall, "report_build_cpu_s": build_cpu, "report_cpu_s": report_cpu,
            "regions_granted_events": sum(e.kind == "grant" for e in arb.events),
            "swaps": sum(e.kind == "swap" for e in arb.events)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dt", type=float, default=0.1, help="[s]")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-steps", type=int, default=1000,
                    help="steps per mission at most (1000 x 0.1 s: the first 100 s of a mission "
                         "whose last robot arrives at ~190 s; ~40%% have arrived by then)")
    args = ap.parse_args(argv)
    load0 = round(os.getloadavg()[0], 2)
    t0 = time.process_time()
    paths, coord = feasible_fleet(args.robots, args.seed)
    setup_cpu = time.process_time() - t0
    print(f"fleet: {coord.summary()} (setup {setup_cpu:.1f} s CPU)", flush=True)
    res: dict = {"benchmark": "runtime", "robots": len(paths), "regions": len(coord.regions),
                 "max_steps": args.max_steps,
                 "sections": sum(len(v) for v in coord.sections.values()),
                 "checkpoints": len(coord.checkpoints), "dt_s": args.dt, "repeat": args.repeat,
                 "target_updates_per_s": TARGET, "policies": {}}
    build_rates = []
    for policy in ("cpad", "fixed", "none"):
        runs = []
        for k in range(args.repeat):
            runs.append(drive(coord, policy, dt=args.dt, seed=args.seed + k,
                              max_steps=args.max_steps))
            r = runs[-1]
            build_rates.append(r["reports"] / r["report_build_cpu_s"])
            print(f"{policy} run {k}: {r['reports']} reports in {r['arbiter_cpu_s']:.2f} s "
                  f"arbiter CPU -> {r['reports'] / r['arbiter_cpu_s']:.0f}/s; "
                  f"{r['arrived']}/{len(paths)} arrived at t={r['sim_time_s']:.1f} s",
                  flush=True)
        rates = [r["reports"] / r["arbiter_cpu_s"] for r in runs]
        res["policies"][policy] = {
            "updates_per_s": round(statistics.median(rates)),
            "updates_per_s_wall": round(statistics.median(
                r["reports"] / r["arbiter_wall_s"] for r in runs)),
            "us_per_update": round(1e6 / statistics.median(rates), 2),
            "reports_per_run": runs[0]["reports"],
            "arrived": min(r["arrived"] for r in runs),
            "sim_time_s_median": statistics.median(r["sim_time_s"] for r in runs),
            "truncated": any(r["arrived"] < len(paths) and r["steps"] >= args.max_steps
                             for r in runs),
            "swaps_median": statistics.median(r["swaps"] for r in runs),
        }
    cp = res["policies"]["cpad"]["updates_per_s"]
    res["report_construction_per_s"] = round(statistics.median(build_rates))
    res["cpad_overhead_vs_none"] = round(res["policies"]["none"]["updates_per_s"] / cp, 3)
    res["cpad_overhead_vs_fixed"] = round(res["policies"]["fixed"]["updates_per_s"] / cp, 3)
    sp = drive(coord, "cpad", dt=args.dt, seed=args.seed, max_steps=args.max_steps, split=True)
    res["cpad_time_share"] = {"report": round(sp["report_cpu_s"] / sp["arbiter_cpu_s"], 3),
                              "decide": round(1 - sp["report_cpu_s"] / sp["arbiter_cpu_s"], 3)}
    res["meets_target"] = cp >= TARGET
    res["load_average_1min"] = [load0, round(os.getloadavg()[0], 2)]  # [start, end]: a shared
    # machine makes wall-clock rates lower than CPU-time rates
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
