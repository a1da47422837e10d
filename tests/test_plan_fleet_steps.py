"""plan_fleet as named steps gives the plans it gave as one function: fingerprints (method,
changed robots, a digest of the paths, feasibility, the regions and trails counts, the steps
taken) of small seeded instances from benchmarks/bench_dense.py's families and README's
FreeSpace case, recorded from the code before the split (tests/data/plan_fleet_fingerprints.json).

The time limits are generous, so that no step is cut short by the CPU clock under load: what
is compared is what each step decides, not how long it takes.

    python tests/test_plan_fleet_steps.py --record   # rewrite the data file (review the diff)
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import pathlib
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "plan_fleet_fingerprints.json"
GRID = dict(margin=0.05, stopping_distance=0.25, speeds=1.0)   # bench_dense's grid settings
LIMIT = 60.0   # [s] CPU: never the binding constraint on these instances


def _bench_dense():
    if "cpad_bench_dense" in sys.modules:
        return sys.modules["cpad_bench_dense"]
    spec = importlib.util.spec_from_file_location("cpad_bench_dense",
                                                  ROOT / "benchmarks" / "bench_dense.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _movingai(data: pathlib.Path, scen: str, k: int):
    from cpad.planning import movingai as MA

    agents = MA.load_scenario(data / "mapf" / "scen" / f"{scen}.scen")
    grid = MA.load_map(data / "mapf" / "maps" / agents[0].map_name)
    inst = MA.instance(grid, agents, k, source=scen)
    return (grid.free, [(a.start[0] + .5, a.start[1] + .5) for a in inst],
            [(a.goal[0] + .5, a.goal[1] + .5) for a in inst])


def _crowd():
    """test_plan_fleet's 8 robots on a walled 6x6 grid: the repair steps run."""
    free = np.ones((6, 6), dtype=bool)
    free[2, 1:5] = False
    free[4, 2] = False
    s = [(2.5, 3.5), (4.5, 0.5), (1.5, 4.5), (3.5, 3.5), (4.5, 5.5), (5.5, 4.5), (1.5, 1.5),
         (3.5, 0.5)]
    g = [(0.5, 5.5), (5.5, 3.5), (4.5, 3.5), (0.5, 4.5), (5.5, 0.5), (0.5, 2.5), (5.5, 5.5),
         (3.5, 4.5)]
    return free, s, g


def instances(data: pathlib.Path | None):
    """name -> a function running plan_fleet on it (MovingAI ones only with the data)."""
    from cpad.planning import FreeSpace, plan_fleet

    bd = _bench_dense()
    out = {}

    def grid(free, s, g, **kw):
        return lambda: plan_fleet(free, s, g, 0.45, time_limit=LIMIT, seed=0, **GRID, **kw)

    if data is not None:
        for scen, k in (("empty-32-32-even-10", 10), ("random-32-32-20-even-10", 10),
                        ("random-32-32-20-random-1", 25), ("room-32-32-4-even-10", 10)):
            out[f"{scen}-k{k}"] = grid(*_movingai(data, scen, k))
    out["maze-15-k10"] = grid(bd.maze(15, 0), *bd.random_endpoints(bd.maze(15, 0), 10, seed=10))
    out["rooms-4x7-k10"] = grid(bd.rooms(), *bd.random_endpoints(bd.rooms(), 10, seed=10))
    out["crowd-default"] = grid(*_crowd())
    out["crowd-repair"] = grid(*_crowd(), timed_first=False, compare_timed=False)
    out["crowd-no-fallback"] = grid(*_crowd(), fallback=False, follow=True)
    out["crowd-negotiated"] = grid(*_crowd(), start_weights=(), timed_first=False)
    out["crowd-improve"] = grid(*_crowd(), start_weights=(), history_weight=0.0,
                                timed_first=False, compare_timed=False)
    out["crowd-improve-then-timed"] = grid(*_crowd(), start_weights=(), history_weight=0.0,
                                           timed_first=False, improve_penalty=0.0)
    out["crowd-repair-only"] = grid(*_crowd(), start_weights=(), fallback=False)
    out["crowd-improve-only"] = grid(*_crowd(), start_weights=(), history_weight=0.0,
                                     fallback=False)
    for n, seed in ((6, 1), (10, 3)):
        fs, robots, r, margin = bd.continuous_robots(n, seed)
        out[f"continuous-{seed}-n{n}"] = (
            lambda fs=fs, robots=robots, r=r, margin=margin, seed=seed: plan_fleet(
                fs, {q: p[0] for q, p in robots.items()}, {q: p[-1] for q, p in robots.items()},
                r, margin=margin, paths=robots, time_limit=LIMIT, seed=seed))
    space = FreeSpace((0, 0, 20, 12), [[(8, 4), (12, 4), (12, 8), (8, 8)]])
    out["readme-freespace"] = lambda: plan_fleet(
        space, {"a": (1, 6), "b": (19, 5), "c": (10, 1)},
        {"a": (19, 7), "b": (1, 6), "c": (10, 11)}, 0.5, seed=0, time_limit=LIMIT)
    return out


def fingerprint(fp) -> dict:
    c = fp.coordination
    h = hashlib.sha256()
    for r in sorted(c.paths, key=str):
        h.update(str(r).encode())
        h.update((np.round(c.paths[r].points, 6) + 0.0).tobytes())
    return {"feasible": bool(fp), "status": fp.status.value, "method": fp.method,
            "changed": {str(r): m for r, m in sorted(fp.changed.items(), key=lambda x: str(x[0]))},
            "paths": h.hexdigest()[:16], "regions": len(c.regions), "trails": len(c.trails),
            "steps": [{k: d[k] for k in ("step", "blocking_before", "blocking", "chosen", "rounds",
                                         "builds", "changes") if k in d} for d in fp.steps]}


def _data_or_none() -> pathlib.Path | None:
    from conftest import _data_dir

    d = _data_dir()
    return d if (d / "mapf" / "scen").is_dir() else None


def _expected() -> dict:
    return json.loads(DATA.read_text()) if DATA.is_file() else {}


def test_the_fingerprints_are_recorded():
    assert len(_expected()) >= 10


@pytest.mark.parametrize("name", sorted(_expected()))
def test_plan_fleet_gives_the_recorded_plan(name):
    runs = instances(_data_or_none())
    if name not in runs:
        pytest.skip(f"{name}: the MovingAI data is not here (set CPAD_DATA)")
    assert fingerprint(runs[name]()) == _expected()[name]


if __name__ == "__main__" and sys.argv[1:] == ["--record"]:
    sys.path.insert(0, str(ROOT / "tests"))
    runs = instances(_data_or_none())
    DATA.write_text(json.dumps({k: fingerprint(f()) for k, f in runs.items()}, indent=1) + "\n")
    print(f"wrote {DATA} ({len(runs)} instances)")
