"""Replanning on against off, in the same run.

* warehouse_50.toml: the builder's replanning (``cpad.planning.improve``: robots whose expected
  wait exceeds a bound get a new path with penalties on their contested regions, kept only if the
  expected total time drops) before the run, against the fixed paths: makespan, total waiting.
* fig10_moving_obstacle.toml: motion structure and replanning on against off: A2's arrival and
  waiting time.

JSON on the last line.  python benchmarks/bench_replanning.py [--bound 0.3]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

from cpad.planning import improve
from sim2d.maps import KnownMap
from sim2d.runner import build_coordination, run_scenario
from sim2d.scenario import load_scenario

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


def figures(res: dict) -> dict:
    arr = [r["arrival_time"] for r in res["robots"].values()]
    return {"makespan_s": max(a for a in arr if a is not None) if all(a is not None for a in arr) else None,
            "total_waiting_s": round(sum(r["waiting_time"] for r in res["robots"].values()), 2),
            "collisions": res["collisions"], "deadlock": res["deadlock"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bound", type=float, default=0.3, help="expected wait [s] that triggers a replan")
    args = ap.parse_args(argv)
    out = {}
    scn = load_scenario(EXAMPLES / "warehouse_50.toml")
    off = run_scenario(scn).result
    coord = build_coordination(scn)
    t0 = time.perf_counter()
    rep = improve(coord, None, KnownMap(scn, 0.25), bound=args.bound, max_rounds=2)
    t_plan = time.perf_counter() - t0
    on = run_scenario(scn, coordination=coord).result
    out["warehouse_50"] = {"off": figures(off), "on": figures(on), "replanned_robots": len(rep.changes),
                           "over_bound": len(rep.over_bound), "replanning_time_s": round(t_plan, 3)}
    print("warehouse_50", out["warehouse_50"], flush=True)
    f10 = {}
    for flag in (False, True):
        res = run_scenario(EXAMPLES / "fig10_moving_obstacle.toml", motion_structure=flag).result
        a2 = res["robots"]["A2"]
        f10["on" if flag else "off"] = {"A2_arrival_s": a2["arrival_time"], "A2_waiting_s": a2["waiting_time"],
                                        "A2_replans": a2["replans"], "collisions": res["collisions"]}
    out["fig10_moving_obstacle"] = f10
    print("fig10", f10, flush=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
