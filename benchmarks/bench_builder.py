"""Builder scaling: n robots with 100-segment paths at constant density, and a recorded track.

Prints one JSON object on the last line: median build times per fleet size, the spatial-index
pair search alone (the floor), the naive baseline (every pair of paths: one path clipped by the
other's buffer with shapely, pieces projected back to arc length) up to 1,000 robots, the ratio,
and the exponent of a log-log fit of build time against n.

``track``: a recorded track (a noisy random walk of ``--track`` waypoints, 100,000 by default)
beside the fig9 example's two robots, each build in a fresh subprocess: its time (imports
warm) and its peak memory (the subprocess's peak RSS, and above the warmed-up process);
and the same at ``--track-baseline`` waypoints with the old broad phase (which paired the
track's pieces with each other too) and the current one, for the ratio.

    python benchmarks/bench_builder.py [--sizes 100 300 1000 3000] [--repeat 3] [--track 100000]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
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


def recorded_track(n: int, seed: int = 0) -> np.ndarray:
    """A noisy random walk of ``n`` waypoints (0.2 m steps) folded into the fig9 world."""
    rng = np.random.default_rng(seed)
    pts = np.abs(np.cumsum(rng.normal(0, 0.2, (n, 2)), axis=0) + (23.0, 12.0))
    pts[:, 0] = 46.0 - np.abs(46.0 - pts[:, 0] % 92.0)   # reflect into [0, 46] x [0, 24]
    pts[:, 1] = 24.0 - np.abs(24.0 - pts[:, 1] % 48.0)
    return pts


FIG9 = {"A1": [[2, 20], [6, 12], [32, 12], [42, 20]], "A2": [[5, 6], [9, 12], [32, 12], [38, 5]]}


def peak_rss_mb() -> float:
    """This process's peak resident memory [MB]: VmHWM (reset by exec, unlike ru_maxrss, which
    a child inherits from its parent), ru_maxrss where /proc is missing."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def track_child(n: int, broad: str) -> dict:
    """In this (fresh) process: build the fig9 robots beside a track of ``n`` waypoints."""
    if broad == "old":
        K.candidate_pairs = old_candidate_pairs
    cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]}, 0.5)   # imports warm
    paths = {**FIG9, "track": recorded_track(n)}
    base = peak_rss_mb()
    t0 = time.perf_counter()
    c = cpad.build(paths, 0.55, margin=0.25)
    dt = time.perf_counter() - t0
    peak = peak_rss_mb()
    return {"waypoints": n, "broad_phase": broad, "build_s": round(dt, 3),
            "peak_mb": round(peak, 1), "peak_above_start_mb": round(peak - base, 1),
            "regions": len(c.regions)}


def run_track(n: int, broad: str) -> dict:
    out = subprocess.run([sys.executable, __file__, "--track-child", str(n), broad],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def old_candidate_pairs(seg: K.SegmentTable, margin: float, *,
                    allowed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The broad phase before the recorded-track fix, kept here as the baseline: it paired
    every two pieces in neighbouring cells, pieces of one owner too, and filtered afterwards,
    so a track folding on itself made ~N^2 pairs (same results, see tests/test_builder.py).

    Broad phase on a uniform grid in numpy: segments are cut into pieces no longer than the
    reach, each piece is filed under the cell of its midpoint, and pieces in the same or
    neighbouring cells are paired; the narrow phase is the exact segment distance.
    """
    if len(seg) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    reach = 2.0 * float(seg.radius.max()) + margin
    piece = max(reach, 1e-6)
    # cut long segments so that the grid's cells stay small
    n_cut = np.maximum(1, np.ceil(seg.length / piece).astype(np.int64))
    owner_row = np.repeat(np.arange(len(seg)), n_cut)
    k = np.arange(len(owner_row)) - np.repeat(np.cumsum(n_cut) - n_cut, n_cut)
    frac = (k + 0.5) / np.repeat(n_cut, n_cut)
    mid = seg.p0[owner_row] + (seg.p1 - seg.p0)[owner_row] * frac[:, None]
    half = 0.5 * seg.length[owner_row] / np.repeat(n_cut, n_cut)
    # two pieces closer than `reach` have midpoints closer than reach + both half lengths
    h = reach + 2.0 * float(half.max())
    cell = np.floor((mid - mid.min(axis=0)) / h).astype(np.int64)
    ny = int(cell[:, 1].max()) + 3
    key = (cell[:, 0] + 1) * ny + (cell[:, 1] + 1)
    order = np.argsort(key, kind="stable")
    skey = key[order]
    rows_i, rows_j = [], []
    for dx, dy in ((0, 0), (1, -1), (1, 0), (1, 1), (0, 1)):
        target = key + dx * ny + dy
        lo = np.searchsorted(skey, target, side="left")
        hi = np.searchsorted(skey, target, side="right")
        if dx == 0 and dy == 0:
            # same cell: only partners after me in the sorted order
            pos = np.empty_like(order)
            pos[order] = np.arange(len(order))
            lo = pos + 1
        cnt = np.maximum(hi - lo, 0)
        total = int(cnt.sum())
        if total == 0:
            continue
        src = np.repeat(np.arange(len(key)), cnt)
        start = np.repeat(lo - (np.cumsum(cnt) - cnt), cnt)
        dst = order[start + np.arange(total)]
        rows_i.append(owner_row[src])
        rows_j.append(owner_row[dst])
    if not rows_i:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    i = np.concatenate(rows_i)
    j = np.concatenate(rows_j)
    oi, oj = seg.owner[i], seg.owner[j]
    swap = oi > oj
    i, j = np.where(swap, j, i), np.where(swap, i, j)
    oi, oj = seg.owner[i], seg.owner[j]
    keep = oi != oj
    if allowed is not None:
        keep &= allowed[oi, oj]
    i, j = i[keep], j[keep]
    # pieces of a segment that was cut may pair with the same segment more than once
    multi = (n_cut[i] > 1) | (n_cut[j] > 1)
    if multi.any():
        uniq = np.unique(i[multi] * len(seg) + j[multi])
        i = np.concatenate([i[~multi], uniq // len(seg)])
        j = np.concatenate([j[~multi], uniq % len(seg)])
    R = seg.radius[i] + seg.radius[j] + margin
    # cheap box test first, then the exact distance
    lo = np.minimum(seg.p0, seg.p1)
    hi = np.maximum(seg.p0, seg.p1)
    near = ((lo[i] <= hi[j] + R[:, None]) & (lo[j] <= hi[i] + R[:, None])).all(axis=1)
    i, j, R = i[near], j[near], R[near]
    d = K.segment_distance(seg.p0[i], seg.p1[i], seg.unit[i], seg.length[i],
                         seg.p0[j], seg.p1[j], seg.unit[j], seg.length[j])
    close = d < R
    return i[close], j[close]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 300, 1000, 3000])
    ap.add_argument("--naive-max", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--track", type=int, default=100_000)
    ap.add_argument("--track-baseline", type=int, default=6_000)
    ap.add_argument("--track-child", nargs=2, metavar=("N", "BROAD"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.track_child:
        print(json.dumps(track_child(int(args.track_child[0]), args.track_child[1])))
        return 0
    res = {"segments_per_path": SEGMENTS, "area_per_robot_m2": AREA_PER_ROBOT, "sizes": {}}
    for n in args.sizes:
        paths = random_paths(n, seed=n)
        foot = cpad.Footprint(RADIUS)
        c = cpad.build(paths, foot, margin=MARGIN)
        t_build = median_time(lambda: cpad.build(paths, foot, margin=MARGIN), args.repeat)
        t_pairs = median_time(lambda: pair_search_only(paths), args.repeat)
        t_cert = median_time(lambda: cpad.certify(c), args.repeat)
        row = {"build_s": round(t_build, 4), "pair_search_s": round(t_pairs, 4),
               "regions": len(c.regions), "checkpoints": len(c.checkpoints),
               # the safety certificate of the same coordination, measured in the same run
               "certify_s": round(t_cert, 4), "certify_over_build": round(t_cert / t_build, 4)}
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
    if args.track:
        old, new = run_track(args.track_baseline, "old"), run_track(args.track_baseline, "new")
        big = run_track(args.track, "new")
        assert old["regions"] == new["regions"], (old, new)
        res["track"] = {
            "baseline": {"old": old, "new": new,
                         "time_ratio_old_over_new": round(old["build_s"] / new["build_s"], 2),
                         # above the warmed-up process, floored at 1 MB (maxrss resolution)
                         "memory_ratio_old_over_new": round(
                             max(old["peak_above_start_mb"], 1.0)
                             / max(new["peak_above_start_mb"], 1.0), 1)},
            "large": big, "target_met": big["build_s"] < 3.0 and big["peak_mb"] < 1024.0}
        print(f"track: {res['track']}", flush=True)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
