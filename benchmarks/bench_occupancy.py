"""Scan insertion speed of occupancy.OccupancyGrid, with OctoMap (pyoctomap) as the baseline.

1,080-beam scans, 5 cm cells, 10 m range. Two workloads:

* ``room``: a 20 m x 15 m room with boxes and people walking, the robot driving a loop (ranges
  from the analytic caster in :mod:`occupancy.testing`); every beam goes through the full update,
  including the static/moving classification and the grouping of moving cells;
* ``open``: every beam at max range (the longest rays: the worst case for ray casting).

The room run also reports precision and recall of the moving cells against the caster's ground
truth (``room_moving_cells``).

A plain compiled traversal of the same rays (:mod:`_plain_c_dda`: a C DDA built with gcc at
run time, called through ctypes; skipped, with the reason, without gcc) is timed in the same
run, and the grid's ratio to it reported (``*_ratio_to_plain_c``); so is the numpy code alone
(``*_numpy_scans_per_s``: what runs without numba).

The same rays are inserted into an OctoMap ``OcTree`` (resolution 5 cm, OctoMap's own sensor
model defaults, ``insertPointCloud`` with ``max_range``) in the same run when ``pyoctomap``
imports. Timings are medians over repeated runs. Prints one JSON object on the last line.

Usage: ``python benchmarks/bench_occupancy.py [--scans N] [--repeats K]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time

import numpy as np

from _plain_c_dda import compile_dda, scan_rays
from occupancy import GridSpec, OccupancyGrid
from occupancy import _kernels
from occupancy._kernels import kernels
from occupancy.testing import WalkingRoom

RES = 0.05  # [m]
MAX_RANGE = 10.0  # [m]
N_BEAMS = 1080


def _room(n: int, seed: int):
    room = WalkingRoom(seed=seed, width=20.0, height=15.0, n_people=10, duration=n / 10.0,
                       rate=10.0, n_beams=N_BEAMS, max_range=MAX_RANGE)
    pairs = list(room.scans())
    spec = GridSpec.from_bounds(-1.0, -1.0, room.width + 1.0, room.height + 1.0, RES)
    return pairs, spec


def _room_scans(n: int, seed: int):
    pairs, spec = _room(n, seed)
    return [s for s, _ in pairs], spec


def _open_scans(n: int, seed: int):
    rng = np.random.default_rng(seed)
    angles = np.linspace(-math.pi, math.pi, N_BEAMS, endpoint=False)
    spec = GridSpec.from_bounds(-12.0, -12.0, 12.0, 12.0, RES)
    scans = []
    for k in range(n):
        pose = (float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)), float(rng.uniform(-3, 3)))
        scans.append((k * 0.1, pose, angles, np.full(N_BEAMS, MAX_RANGE), MAX_RANGE))
    return scans, spec


def _timed(run, n: int, repeats: int) -> tuple[list[float], list[float]]:
    """Scans per wall-clock second and per CPU second of this process, one figure per run (the
    machine is shared: CPU time is the steadier figure when others load it)."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        run()
        wall.append(n / (time.perf_counter() - t0))
        cpu.append(n / max(time.process_time() - c0, 1e-9))
    return wall, cpu


def _time_grid(scans, spec, repeats: int, compiled: bool = True):
    def run():
        grid = OccupancyGrid(spec)
        grid.compiled = compiled
        for s in scans:
            grid.insert_scan(s)
    return _timed(run, len(scans), repeats)


def _time_plain_c(dda, scans, spec, repeats: int):
    """The plain C traversal of the same rays (rays computed before the clock starts)."""
    from occupancy import SensorModel

    rays = [scan_rays(spec, s) for s in scans]
    sensor = SensorModel()

    def run():
        ls = np.zeros(spec.shape, dtype=np.float32)
        for r in rays:
            dda(r, spec.width, spec.height, ls, sensor)
    return _timed(run, len(rays), repeats)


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


def _time_octomap(pyoctomap, scans, repeats: int):
    clouds = _octomap_clouds(scans)

    def run():
        tree = pyoctomap.OcTree(RES)
        for pts, origin, mr in clouds:
            tree.insertPointCloud(pts, origin, max_range=mr)
    return _timed(run, len(clouds), repeats)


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
                    "target_scans_per_s": 1000}
    room_pairs, room_spec = _room(args.scans, args.seed)
    workloads = {"room": ([sc for sc, _ in room_pairs], room_spec),
                 "open": _open_scans(args.scans, args.seed)}
    # Quality on the same room scans: moving cells against the caster's ground truth.
    from occupancy.evaluate import evaluate_scans

    scores, _ = evaluate_scans(OccupancyGrid(room_spec), room_pairs)
    result["room_moving_cells"] = {k: (round(v, 4) if isinstance(v, float) else v)
                                   for k, v in scores.to_dict().items()}
    try:
        import pyoctomap
        result["baseline"] = f"pyoctomap {getattr(pyoctomap, '__version__', '?')} OcTree.insertPointCloud"
    except ImportError as e:
        pyoctomap = None
        result["baseline"] = f"pyoctomap not installed ({e}); no baseline measured"
    result["compiled_kernels"] = kernels() is not None   # numba (the fast extra) installed
    _kernels.START_AFTER = 0   # steady state: the kernels from the first scan (not the 31st)
    dda, why = compile_dda()
    result["plain_c"] = ("C DDA of the same rays, gcc -O2, via ctypes (benchmarks/_plain_c_dda.py)"
                         if dda else f"not measured: {why}")
    for name, (scans, spec) in workloads.items():
        _time_grid(scans[:10], spec, 1)  # warm-up (imports, caches, the kernels' JIT cache)
        wall, cpu = _time_grid(scans, spec, args.repeats)
        med, cmed = statistics.median(wall), statistics.median(cpu)
        print(f"{name}: grid {med:.1f} scans/s wall, {cmed:.1f} per CPU s "
              f"(runs: {', '.join(f'{r:.0f}' for r in wall)})")
        result[f"{name}_scans_per_s"] = round(med, 1)
        result[f"{name}_scans_per_cpu_s"] = round(cmed, 1)
        result[f"{name}_best_scans_per_s"] = round(max(wall), 1)   # the least disturbed run
        result[f"{name}_ms_per_scan"] = round(1000.0 / med, 3)
        # the numpy code alone (what runs without numba), in the same run
        nwall, ncpu = _time_grid(scans, spec, args.repeats, compiled=False)
        result[f"{name}_numpy_scans_per_s"] = round(statistics.median(nwall), 1)
        result[f"{name}_numpy_scans_per_cpu_s"] = round(statistics.median(ncpu), 1)
        print(f"{name}: numpy path {statistics.median(nwall):.1f} scans/s wall")
        if dda is not None:
            cwall, ccpu = _time_plain_c(dda, scans, spec, args.repeats)
            c_med, c_cmed = statistics.median(cwall), statistics.median(ccpu)
            result[f"{name}_plain_c_scans_per_s"] = round(c_med, 1)
            result[f"{name}_plain_c_scans_per_cpu_s"] = round(c_cmed, 1)
            result[f"{name}_plain_c_best_scans_per_s"] = round(max(cwall), 1)
            result[f"{name}_best_ratio_to_plain_c"] = round(max(wall) / max(cwall), 3)
            result[f"{name}_ratio_to_plain_c"] = round(med / c_med, 3)
            result[f"{name}_cpu_ratio_to_plain_c"] = round(cmed / c_cmed, 3)
            print(f"{name}: plain C {c_med:.1f} scans/s wall; grid / C = {med / c_med:.3f}")
        if pyoctomap is not None:
            owall, ocpu = _time_octomap(pyoctomap, scans, args.octomap_repeats)
            omed, ocmed = statistics.median(owall), statistics.median(ocpu)
            print(f"{name}: octomap {omed:.1f} scans/s wall, {ocmed:.1f} per CPU s")
            result[f"{name}_octomap_scans_per_s"] = round(omed, 1)
            result[f"{name}_octomap_scans_per_cpu_s"] = round(ocmed, 1)
            result[f"{name}_speedup_vs_octomap"] = round(med / omed, 2)
    result["load_average_1min"] = round(os.getloadavg()[0], 2)
    result["meets_target"] = {n: result[f"{n}_scans_per_s"] >= 1000 for n in workloads}
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
