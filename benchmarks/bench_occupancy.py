"""Scan insertion speed of occupancy.OccupancyGrid, with OctoMap (pyoctomap) as the baseline.

1,080-beam scans, 5 cm cells, 10 m range. Two workloads:

* ``room``: a 20 m x 15 m room with boxes and people walking, the robot driving a loop (ranges
  from the analytic caster in :mod:`occupancy.testing`); every beam goes through the full update,
  including the static/moving classification and the grouping of moving cells;
* ``open``: every beam at max range (the longest rays: the worst case for ray casting).

The same rays are inserted into an OctoMap ``OcTree`` (resolution 5 cm, OctoMap's own sensor
model defaults, ``insertPointCloud`` with ``max_range``) in the same run when ``pyoctomap``
imports. Timings are medians over repeated runs. Prints one JSON object on the last line.

Usage: ``python benchmarks/bench_occupancy.py [--scans N] [--repeats K]``
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import time

import numpy as np

from occupancy import GridSpec, OccupancyGrid
from occupancy.testing import WalkingRoom

RES = 0.05  # [m]
MAX_RANGE = 10.0  # [m]
N_BEAMS = 1080


def _room_scans(n: int, seed: int):
    room = WalkingRoom(seed=seed, width=20.0, height=15.0, n_people=10, duration=n / 10.0,
                       rate=10.0, n_beams=N_BEAMS, max_range=MAX_RANGE)
    scans = [s for s, _ in room.scans()]
    spec = GridSpec.from_bounds(-1.0, -1.0, room.width + 1.0, room.height + 1.0, RES)
    return scans, spec


def _open_scans(n: int, seed: int):
    rng = np.random.default_rng(seed)
    angles = np.linspace(-math.pi, math.pi, N_BEAMS, endpoint=False)
    spec = GridSpec.from_bounds(-12.0, -12.0, 12.0, 12.0, RES)
    scans = []
    for k in range(n):
        pose = (float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)), float(rng.uniform(-3, 3)))
        scans.append((k * 0.1, pose, angles, np.full(N_BEAMS, MAX_RANGE), MAX_RANGE))
    return scans, spec


def _time_grid(scans, spec, repeats: int) -> list[float]:
    rates = []
    for _ in range(repeats):
        grid = OccupancyGrid(spec)
        t0 = time.perf_counter()
        for s in scans:
            grid.insert_scan(s)
        rates.append(len(scans) / (time.perf_counter() - t0))
    return rates


def _octomap_clouds(scans):
    """Endpoints as 3D points at z = 0; no-return beams are placed just beyond ``max_range`` so
    OctoMap clears them up to ``max_range`` without marking a hit, as the grid does."""
    out = []
    for s in scans:
        t, pose, angles, ranges, max_range = (s.t, s.pose, s.angles, s.ranges, s.max_range) \
            if hasattr(s, "pose") else s
        x, y, yaw = pose
        r = np.where(np.asarray(ranges) < max_range, ranges, max_range + 2 * RES)
        th = np.asarray(angles) + yaw
        pts = np.column_stack([x + r * np.cos(th), y + r * np.sin(th), np.zeros(len(r))])
        out.append((np.ascontiguousarray(pts), np.array([x, y, 0.0]), max_range))
    return out


def _time_octomap(pyoctomap, scans, repeats: int) -> list[float]:
    clouds = _octomap_clouds(scans)
    rates = []
    for _ in range(repeats):
        tree = pyoctomap.OcTree(RES)
        t0 = time.perf_counter()
        for pts, origin, mr in clouds:
            tree.insertPointCloud(pts, origin, max_range=mr)
        rates.append(len(clouds) / (time.perf_counter() - t0))
    return rates


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=100, help="scans per workload")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per workload (median)")
    ap.add_argument("--octomap-repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    result: dict = {"benchmark": "occupancy.insert_scan", "beams": N_BEAMS, "resolution_m": RES,
                    "max_range_m": MAX_RANGE, "scans": args.scans, "repeats": args.repeats,
                    "python": platform.python_version(), "numpy": np.__version__,
                    "target_scans_per_s": 200}
    workloads = {"room": _room_scans(args.scans, args.seed), "open": _open_scans(args.scans, args.seed)}
    try:
        import pyoctomap
        result["baseline"] = f"pyoctomap {getattr(pyoctomap, '__version__', '?')} OcTree.insertPointCloud"
    except ImportError as e:
        pyoctomap = None
        result["baseline"] = f"pyoctomap not installed ({e}); no baseline measured"
    for name, (scans, spec) in workloads.items():
        _time_grid(scans[:10], spec, 1)  # warm-up (imports, caches)
        rates = _time_grid(scans, spec, args.repeats)
        med = statistics.median(rates)
        print(f"{name}: grid {med:.1f} scans/s (runs: {', '.join(f'{r:.0f}' for r in rates)})")
        result[f"{name}_scans_per_s"] = round(med, 1)
        result[f"{name}_ms_per_scan"] = round(1000.0 / med, 3)
        if pyoctomap is not None:
            orates = _time_octomap(pyoctomap, scans, args.octomap_repeats)
            omed = statistics.median(orates)
            print(f"{name}: octomap {omed:.1f} scans/s (runs: {', '.join(f'{r:.0f}' for r in orates)})")
            result[f"{name}_octomap_scans_per_s"] = round(omed, 1)
            result[f"{name}_speedup_vs_octomap"] = round(med / omed, 2)
    result["meets_target"] = all(result[f"{n}_scans_per_s"] >= 200 for n in ("room",))
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
