"""Lifelong execution (cpad.dispatch): errands per hour while tasks keep arriving and robots are
delayed at random, against the same planner's plan executed open loop.

Maps: a warehouse-like floor (shelf blocks, 3 m aisles, sized to the fleet) and MovingAI maps
(``$CPAD_DATA/mapf/maps``, cells scaled to ``--cell`` metres). A seeded stream keeps about
``--backlog`` (1.5) tasks per robot revealed: pick-and-drop errands at random free places. For
each map and fleet size, in the same run:

(a) ``open_ideal``: the same dispatcher and planner, legs swapped in unchecked and driven open
    loop (no arbiter), no delays: the timing's upper bound (robots pass through each other);
(b) ``open_delays``: open loop with random delays (rate 0.01 per robot per second, 1-4 s each):
    its collisions;
(c) ``cpad``: legs joined through the arbiter (Arbiter.join), with those delays: collisions,
    deadlocks, throughput, its ratio to (a), planning CPU per join (leg planned on the map,
    joined, certified: process time of the dispatcher's step that joined, divided by its joins),
    waiting share (time held by the coordination over robots x horizon).

Energy (``--energy-hours``): a fleet with batteries and chargers for that many simulated hours;
no robot may run out.

    python benchmarks/bench_lifelong.py [--quick] [--robots 50 100 200] [--horizon 600]
                                        [--maps warehouse random-32-32-20 room-32-32-4]

Figures are from a shared 2-core machine: CPU times are inflated by load; the ratios (c)/(a)
come from the same run. The last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from cpad.dispatch import Dispatcher, Energy, LifelongExecutor, TaskStream  # noqa: E402
from cpad.planning import CellMap, FreeSpace  # noqa: E402

from _data import data_root  # noqa: E402

RADIUS = 0.4
SPEED = 1.0
DELAY_RATE, DELAY = 0.01, (1.0, 4.0)


def warehouse(n: int):
    """A floor with 2 m x 6 m shelf blocks on a 5 m x 9 m pitch (3 m aisles), about 30 m²
    of floor per robot; robots start on a 2.5 m lattice in the aisles."""
    cols = max(3, int(np.ceil(np.sqrt(n * 30 / 45.0 * 1.5))))
    rows = max(2, int(np.ceil(n * 30 / (45.0 * cols))))
    W, H = 3.0 + 5.0 * cols, 3.0 + 9.0 * rows
    shelves = [[(x, y), (x + 2, y), (x + 2, y + 6), (x, y + 6)]
               for i in range(cols) for j in range(rows)
               for x, y in [(3.0 + 5.0 * i, 3.0 + 9.0 * j)]]
    return FreeSpace((0, 0, W, H), shelves), f"warehouse-{W:.0f}x{H:.0f}"


def movingai(name: str, cell: float):
    from cpad.planning import movingai as MA

    path = data_root() / "mapf" / "maps" / f"{name}.map"
    if not path.is_file():
        return None, None
    g = MA.load_map(path)
    return CellMap(g.free, cell=cell, resolution=cell / 4), f"{name}@{cell:g}m"


def starts_on(mp, n: int, seed: int, spacing: float = 2.5):
    """``n`` start points on free cells, ``spacing`` apart (a seeded shuffle of a lattice)."""
    from cpad.dispatch import MapPaths

    paths = MapPaths(mp, RADIUS + 0.2)
    x0, y0, x1, y1 = paths.raster.bounds
    xs = np.arange(x0 + spacing / 2, x1, spacing)
    ys = np.arange(y0 + spacing / 2, y1, spacing)
    pts = [(float(x), float(y)) for y in ys for x in xs if paths.where((x, y)) == "ok"]
    rng = np.random.default_rng(seed)
    rng.shuffle(pts)
    out = [p for p in pts if paths.reachable(pts[0], p)][:n]
    return {f"r{i}": p for i, p in enumerate(out)}


def one(mp, starts, args, *, coordinate: bool, delays: bool, seed: int = 0) -> dict:
    d = Dispatcher(starts, map=mp, radius=RADIUS, speed=SPEED, allocation=args.allocation,
                   coordinate=coordinate, allocate_every=2.0, seed=seed)
    d.add_stream(TaskStream(backlog=args.backlog * len(starts),
                            sampler=d.paths.sampler(list(starts.values())), errands=2,
                            service=(1.0, 3.0), seed=seed + 1))
    ex = LifelongExecutor(d, seed=seed, speed_range=(0.8, 1.0), policy="cpad" if coordinate else "none",
                          pause_rate=DELAY_RATE if delays else 0.0, pause_duration=DELAY,
                          check_regions=coordinate, follow=args.follow,
                          grant_horizon=args.grant_horizon)
    t0 = time.perf_counter()
    res = ex.run(args.horizon)
    wall = time.perf_counter() - t0
    per_join = [c / n for c, n in res.plan_cpu if n]
    s = res.tasks
    return {"robots": len(starts), "finished": s["finished"], "refused": s["refused"],
            "errands_per_hour": s["errands_per_hour"], "throughput_per_hour": s["throughput_per_hour"],
            "waiting_share": s.get("waiting_share"), "phase_share": s.get("phase_share"),
            "collisions": res.collisions,
            "deadlock": res.deadlock, "region_violations": res.region_violations,
            "joins": sum(n for _, n in res.plan_cpu),
            "plan_cpu_per_join_median": round(statistics.median(per_join), 4) if per_join else None,
            "plan_cpu_per_join_p95": round(float(np.percentile(per_join, 95)), 4) if per_join else None,
            "wall": round(wall, 1)}


def energy_run(args) -> dict:
    mp, name = warehouse(10)
    starts = starts_on(mp, 10, 7)
    x0, y0, x1, y1 = mp.bounds
    chargers = [(1.5, 1.5), (x1 - 1.5, y1 - 1.5), (1.5, y1 - 1.5)]
    energy = Energy(capacity=60.0, per_metre=0.05, per_second=0.005, margin=2.0, charge_rate=0.5)
    d = Dispatcher(starts, map=mp, radius=RADIUS, speed=SPEED, chargers=chargers, energy=energy,
                   allocation=args.allocation, seed=3)
    d.add_stream(TaskStream(backlog=15, sampler=d.paths.sampler(list(starts.values())),
                            errands=2, service=(1.0, 3.0), seed=4))
    horizon = args.energy_hours * 3600.0
    res = LifelongExecutor(d, seed=3, pause_rate=DELAY_RATE, pause_duration=DELAY).run(horizon)
    e = res.tasks["energy"]
    return {"map": name, "robots": 10, "hours": args.energy_hours, "charges": e["charges"],
            "stranded": len(e["stranded"]), "lowest_level": e["lowest"],
            "finished": res.tasks["finished"], "collisions": res.collisions,
            "deadlock": res.deadlock}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a small run (10-20 robots, 120 s)")
    ap.add_argument("--robots", type=int, nargs="+", default=[50, 100, 200])
    ap.add_argument("--horizon", type=float, default=600.0)
    ap.add_argument("--maps", nargs="+", default=["warehouse", "random-32-32-20", "room-32-32-4"])
    ap.add_argument("--cell", type=float, default=3.0, help="[m] of a MovingAI cell")
    ap.add_argument("--backlog", type=float, default=1.5, help="tasks revealed per robot")
    ap.add_argument("--allocation", default="greedy")
    ap.add_argument("--energy-hours", type=float, default=2.0)
    ap.add_argument("--follow", action="store_true", help="following in same-direction regions")
    ap.add_argument("--grant-horizon", type=float, default=1.0, help="[s] the arbiter's")
    args = ap.parse_args(argv)
    if args.quick:
        args.robots, args.horizon, args.energy_hours = [10, 20], 120.0, 0.25
        args.maps = args.maps[:2]
    rows = []
    for m in args.maps:
        for n in args.robots:
            mp, name = warehouse(n) if m == "warehouse" else movingai(m, args.cell)
            if mp is None:
                print(f"{m}: not found under {data_root()}, skipped", flush=True)
                continue
            starts = starts_on(mp, n, seed=n)
            if len(starts) < n:
                print(f"{name}: room for {len(starts)} robots only, skipped {n}", flush=True)
                continue
            row = {"map": name}
            for key, coord, delays in (("open_ideal", False, False), ("open_delays", False, True),
                                       ("cpad", True, True)):
                row[key] = one(mp, starts, args, coordinate=coord, delays=delays)
                print(name, n, key, json.dumps(row[key]), flush=True)
            a, c = row["open_ideal"], row["cpad"]
            row["throughput_ratio"] = (round(c["errands_per_hour"] / a["errands_per_hour"], 3)
                                       if a["errands_per_hour"] else None)
            rows.append(row)
    energy = energy_run(args) if args.energy_hours > 0 else None
    if energy:
        print("energy", json.dumps(energy), flush=True)
    out = {"benchmark": "lifelong", "horizon": args.horizon, "backlog_per_robot": args.backlog,
           "delay_rate": DELAY_RATE, "delay_s": list(DELAY), "runs": rows, "energy": energy,
           "targets": {"collisions_under_delays": 0, "deadlocks": 0, "throughput_ratio_min": 0.85,
                       "plan_cpu_per_join_s_max_at_200": 0.5, "stranded": 0}}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
