"""OMPL (RRT*, 2D) against the grid search on the MovingAI maps of ../shared/data/mapf.

Each map cell is 1 m (benchmarks/_mapf.py's convention); the planners see a 0.25 m raster of it
with a 0.3 m disc footprint. Queries: the first ``--queries`` start/goal pairs of each map's
first scenario file. Figures per map: success rate, median planning time [s] (wall clock, per
query the median of ``--repeats`` runs) and median path length [m]; OMPL's cost as a ratio of
the grid optimum's on the queries both solved. Baseline: the grid search, same run.

    /work/venv/bin/python benchmarks/bench_planning.py [--queries 10] [--budget 0.5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np
from scipy import ndimage

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _data import data_dir  # noqa: E402
from _mapf import load_map, load_scenario  # noqa: E402

from cpad.planning import GridAStar, OmplPlanner  # noqa: E402


class MetricMap:
    """A MovingAI grid (1 m cells) as the planning map protocol at ``1 / up`` m resolution."""

    def __init__(self, free: np.ndarray, up: int = 4) -> None:
        self.resolution = 1.0 / up
        fine = np.kron(np.asarray(free, dtype=bool), np.ones((up, up), dtype=bool))
        self.free = fine
        h, w = fine.shape
        self.bounds = (0.0, 0.0, w * self.resolution, h * self.resolution)
        d = ndimage.distance_transform_edt(np.pad(fine, 1, constant_values=False))[1:-1, 1:-1]
        self.clear = np.maximum(d * self.resolution - 0.5 * self.resolution, 0.0)

    def is_free(self, points, radius=0.0):
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        c = np.floor(p / self.resolution).astype(int)
        h, w = self.free.shape
        ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
        out = np.zeros(len(p), dtype=bool)
        out[ok] = self.free[c[ok, 1], c[ok, 0]] & (self.clear[c[ok, 1], c[ok, 0]] >= radius)
        return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=10)
    ap.add_argument("--budget", type=float, default=0.5, help="OMPL time budget [s]")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--radius", type=float, default=0.3)
    args = ap.parse_args()
    root = data_dir() / "mapf"
    out: dict = {"budget_s": args.budget, "radius_m": args.radius, "maps": {}}
    for scen in sorted((root / "scen").glob("*.scen")):
        agents = load_scenario(scen)[:args.queries]
        if not agents:
            continue
        mname = agents[0].map_name
        if any(mname == v.get("map") for v in out["maps"].values()):
            continue
        grid = load_map(root / "maps" / mname)
        m = MetricMap(grid.free)
        astar = GridAStar(args.radius)
        ompl = OmplPlanner(args.radius)
        R = astar.raster(m)
        rows = {"grid": [], "ompl": []}
        for k, a in enumerate(agents):
            s = (a.start[0] + 0.5, a.start[1] + 0.5)
            g = (a.goal[0] + 0.5, a.goal[1] + 0.5)
            if s == g:
                continue
            for name, pl in (("grid", astar), ("ompl", ompl)):
                times, res = [], None
                for rep in range(args.repeats):
                    t0 = time.perf_counter()
                    res = pl.plan(s, g, m, time_budget=args.budget if name == "ompl" else 30.0,
                                  seed=k * 101 + rep, raster=R)
                    times.append(time.perf_counter() - t0)
                rows[name].append((bool(res), statistics.median(times),
                                   res.path.length if res else None))
        fig = {"map": mname, "queries": len(rows["grid"])}
        for name, r in rows.items():
            ok = [x for x in r if x[0]]
            fig[name] = {"success": len(ok) / max(1, len(r)),
                         "time_s_median": statistics.median(x[1] for x in r),
                         "length_m_median": statistics.median(x[2] for x in ok) if ok else None}
        both = [(o[2], gr[2]) for o, gr in zip(rows["ompl"], rows["grid"]) if o[0] and gr[0]]
        fig["ompl_over_grid_length_median"] = (statistics.median(a / b for a, b in both)
                                               if both else None)
        out["maps"][scen.stem] = fig
        print(f"{scen.stem}: {json.dumps(fig)}", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
