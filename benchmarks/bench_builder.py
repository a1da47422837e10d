"""Builder scaling: n robots with 100-segment paths at constant density.

Prints one JSON object on the last line: median build times per fleet size, the spatial-index
pair search alone (the floor), the naive baseline (every pair of paths: one path clipped by the
other's buffer with shapely, pieces projected back to arc length) up to 1,000 robots, the ratio,
and the exponent of a log-log fit of build time against n.

    python benchmarks/bench_builder.py [--sizes 100 300 1000 3000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import shapely

import cpad
from cpad import _conflicts as K

RADIUS = 0.5
MARGIN = 0.2
SEGMENTS = 100
STEP = 1.0           # [m] segment length
AREA_PER_ROBOT = 400.0  # [m^2]: constant density


def random_paths(n: int, seed: int) -> dict[str, np.ndarray]:
    """Smooth random walks of SEGMENTS segments inside a square that grows with n."""
    rng = np.random.default_rng(seed)
    side = float(np.sqrt(n * AREA_PER_ROBOT))
    out = {}
    for k in range(n):
        p = rng.uniform(0, side, 2)
        h = rng.uniform(-np.pi, np.pi)
        turns = np.cumsum(rng.normal(0, 0.25, SEGMENTS))
        heads = h + turns
        steps = STEP * np.stack([np.cos(heads), np.sin(heads)], axis=1)
        pts = np.vstack([p, p + np.cumsum(steps, axis=0)])
        out[f"r{k}"] = np.clip(pts, 0, side)
    return out


def naive(paths: dict[str, np.ndarray]) -> int:
    """What a user would first write: every pair, clip by buffer, project pieces back."""
    lines = {k: shapely.LineString(v) for k, v in paths.items()}
    R = 2 * RADIUS + MARGIN
    bufs = {k: g.buffer(R) for k, g in lines.items()}
    ids = list(paths)
    count = 0
    for x, a in enumerate(ids):
        for b in ids[x + 1:]:
            # each path clipped by the other's buffer, the pieces projected back to arc length
            for me, other in ((a, b), (b, a)):
                line = lines[me]
                piece = line.intersection(bufs[other])
                if piece.is_empty:
                    continue
                for g in getattr(piece, "geoms", [piece]):
                    if g.geom_type == "LineString" and g.length > 0:
                        c = g.coords
                        line.project(shapely.Point(c[0]))
                        line.project(shapely.Point(c[-1]))
                        count += 1
    return count


def median_time(fn, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def pair_search_only(paths) -> None:
    P = [cpad.Path(v) for v in paths.values()]
    seg = K.SegmentTable([p.points for p in P], [p.s for p in P], np.full(len(P), RADIUS))
    K.candidate_pairs(seg, MARGIN)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 300, 1000, 3000])
    ap.add_argument("--naive-max", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    res = {"segments_per_path": SEGMENTS, "area_per_robot_m2": AREA_PER_ROBOT, "sizes": {}}
    for n in args.sizes:
        paths = random_paths(n, seed=n)
        foot = cpad.Footprint(RADIUS)
        c = cpad.build(paths, foot, margin=MARGIN)
        t_build = median_time(lambda: cpad.build(paths, foot, margin=MARGIN), args.repeat)
        t_pairs = median_time(lambda: pair_search_only(paths), args.repeat)
        row = {"build_s": round(t_build, 4), "pair_search_s": round(t_pairs, 4),
               "regions": len(c.regions), "checkpoints": len(c.checkpoints)}
        if n <= args.naive_max:
            t_naive = median_time(lambda: naive(paths), 1 if n >= 1000 else args.repeat)
            row["naive_s"] = round(t_naive, 4)
            row["speedup_vs_naive"] = round(t_naive / t_build, 2)
        res["sizes"][str(n)] = row
        print(f"n={n}: {row}", flush=True)
    ns = np.array([int(k) for k in res["sizes"]], dtype=float)
    ts = np.array([v["build_s"] for v in res["sizes"].values()])
    if len(ns) >= 2:
        res["loglog_exponent"] = round(float(np.polyfit(np.log(ns), np.log(ts), 1)[0]), 3)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
