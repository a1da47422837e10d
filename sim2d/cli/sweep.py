"""``cpad sweep SCENARIO --seeds N [--jobs J]``: run many seeds (in parallel) and tabulate.

Exit code 0 when no seed collided or deadlocked, 1 otherwise.
"""

from __future__ import annotations

import argparse

from cpad.errors import InputError
from cpad.limits import MAX_JOBS, MAX_SEED, MAX_SWEEP_SEEDS

from .options import input_file, integer, output_file, picture_file, progress, seed_option

HELP = "run many seeds in parallel and tabulate"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("sweep", help=HELP, description=HELP)
    p.add_argument("scenario", type=input_file(text=True), help="scenario TOML")
    p.add_argument("--seeds", type=integer(1, MAX_SWEEP_SEEDS), default=8,
                   help="how many seeds (default 8)")
    p.add_argument("--first-seed", type=seed_option, default=0)
    p.add_argument("--jobs", type=integer(1, MAX_JOBS), default=2,
                   help="worker processes (default 2)")
    p.add_argument("--policy", choices=("cpad", "fixed", "none"))
    p.add_argument("--csv", type=output_file, help="the table (default: NAME_sweep.csv)")
    p.add_argument("--png", type=picture_file, help="draw the distributions of arrival and "
                   "waiting time per robot")
    return p


def sweep_one(job: tuple) -> tuple[dict, dict]:
    """One seed (a worker process runs it): its row of the table, and per robot its
    ``(arrival_time or None, waiting_time)`` [s]."""
    from ..runner import run_scenario

    scenario, seed, policy = job
    o = run_scenario(scenario, seed=seed, policy=policy).outcome
    waits = [r.waiting_time for r in o.robots.values()]
    row = {"seed": seed, "collisions": o.collisions, "deadlock": o.deadlock,
           "arrived": sum(r.arrived for r in o.robots.values()), "robots": len(o.robots),
           "makespan": None if o.makespan is None else round(o.makespan, 3),
           "mean_wait": round(sum(waits) / len(waits), 6), "max_wait": round(max(waits), 3),
           "sim_time": round(o.sim_time, 6)}
    return row, {rid: (r.arrival_time, r.waiting_time) for rid, r in o.robots.items()}


def _rows(args: argparse.Namespace, jobs: list[tuple]) -> list[tuple[dict, dict]]:
    with progress(args, total=len(jobs), desc="seeds", unit="seed") as bar:
        if args.jobs == 1 or len(jobs) == 1:
            rows = []
            for j in jobs:
                rows.append(sweep_one(j))
                bar.update(1)
            return rows
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=min(args.jobs, len(jobs))) as ex:
            futs = [ex.submit(sweep_one, j) for j in jobs]
            for _ in as_completed(futs):
                bar.update(1)
            return [f.result() for f in futs]


def run(args: argparse.Namespace) -> int:
    import csv
    import pathlib

    from ..scenario import load_scenario

    if args.first_seed + args.seeds - 1 > MAX_SEED:
        raise InputError(f"--first-seed {args.first_seed} + --seeds {args.seeds}: the last seed "
                         f"would be over {MAX_SEED}")
    scn = load_scenario(args.scenario)  # fail early on a bad file
    jobs = [(str(args.scenario), args.first_seed + k, args.policy) for k in range(args.seeds)]
    results = _rows(args, jobs)
    rows = [row for row, _ in results]
    print(f"{scn.name}: {len(rows)} seeds")
    print(f"  {'seed':>5} {'arrived':>8} {'makespan':>9} {'mean wait':>10} {'max wait':>9} "
          f"{'coll':>5} {'deadlock':>9}")
    for r in rows:
        ms = "-" if r["makespan"] is None else f"{r['makespan']:.1f}"
        print(f"  {r['seed']:>5} {r['arrived']:>4}/{r['robots']:<3} {ms:>9} {r['mean_wait']:>10.1f} "
              f"{r['max_wait']:>9.1f} {r['collisions']:>5} {str(r['deadlock']):>9}")
    ms = [r["makespan"] for r in rows if r["makespan"] is not None]
    print(f"  mean wait {sum(r['mean_wait'] for r in rows) / len(rows):.2f} s, worst wait "
          f"{max(r['max_wait'] for r in rows):.2f} s, mean makespan "
          f"{(sum(ms) / len(ms)) if ms else float('nan'):.1f} s, collisions "
          f"{sum(r['collisions'] for r in rows)}, deadlocks {sum(r['deadlock'] for r in rows)}")
    out = pathlib.Path(args.csv or f"{scn.name}_sweep.csv")
    with out.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"  wrote {out}")
    if args.png:
        from ..pictures import sweep_png

        per_robot = {rid: {"arrival": [r[rid][0] for _, r in results],
                           "waiting": [r[rid][1] for _, r in results]}
                     for rid in results[0][1]}
        sweep_png(args.png, per_robot, title=f"{scn.name}: {len(rows)} seeds from "
                  f"{args.first_seed}, arrival and waiting time per robot")
        print(f"  wrote {args.png}")
    return 0 if all(r["collisions"] == 0 and not r["deadlock"] for r in rows) else 1
