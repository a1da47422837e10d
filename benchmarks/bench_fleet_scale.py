"""A warehouse-sized fleet over Zenoh: N robots at 10 Hz on K arbiter shards
(``python benchmarks/bench_fleet.py --scale N[,N...] [--shards K]``, which runs this).

The load: clusters of four robots, a quarter of them crossing (two lanes east, two north: four
crossings decided by soft priority, grants and their acks), a quarter following (two robots on
one lane, one behind the other, across two northbound lanes), and half MAPF-style clusters from
:func:`cpad.planning.from_timed_paths` (a robot trailing another along a corridor, two crossing
it later: trails and plan-ordered grants), copied and moved apart so the clusters never meet.
Every robot drives a kinematic vehicle at 1 m/s.

Processes: the Zenoh router in this process; one arbiter process per shard
(``ArbiterService.run_every``, serving in batches; ``cpad.fleet.shards`` for K > 1); one host
process with every vehicle node (``sim2d.fleet.host.NodeHost``: one Zenoh session, each node
with its own session, timer and 10 Hz cycle); an echo process for the raw Zenoh baseline. Times
are ``time.monotonic_ns`` on this one machine, joined across processes by grant id.

Per run (one entry of ``scale``):

* ``reports_per_s``: reports the arbiters took per second of the run;
* ``cpu_per_report_us``: the arbiter processes' CPU (Zenoh threads included) / reports;
* ``decide_us_per_report``: the service's decision step alone, per report (thread CPU);
* ``grant_p50_ms`` / ``grant_p99_ms``: the report that made a grant possible reaching the
  arbiter process → the reply (or push) carrying the grant built;
* ``pushed_wait_p50_ms`` / ``pushed_wait_p99_ms``: for grants another robot's report made
  possible, that report reaching the arbiter → the grantee's node receiving the push;
* ``missed_deadline_share``: node cycles begun more than a period late / cycles;
* ``rss_mb_per_robot``: the host's and the arbiters' peak RSS / robots;
* ``collisions`` (footprints overlapping, from the vehicles' poses every 50 ms) and
  ``region_violations`` (two robots inside one exclusive region, from the controllers'
  progress), watched in the host process;
* ``raw_query_p50_ms`` / ``raw_query_p99_ms``: plain Zenoh query round trips to the echo
  process through the same router, 20 a second during the run: the baseline;
* ``load_1min``: the machine's load average (shared with other jobs: absolute figures move
  with it, the ratios to the baseline less).
"""

from __future__ import annotations

import copy
import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]

import cpad  # noqa: E402
from cpad.builder import Coordination  # noqa: E402

_CELL = 40.0    # [m] between cluster origins


def _crossing():
    return cpad.build({"e0": [(-8, 0), (8, 0)], "e1": [(-8, 4), (8, 4)],
                       "n0": [(-2, -8), (-2, 12)], "n1": [(2, -8), (2, 12)]},
                      cpad.Footprint(0.5), margin=0.2, speeds=1.0).to_dict()


def _following():
    return cpad.build({"l0": [(-8, 0), (14, 0)], "l1": [(-12, 0), (10, 0)],
                       "n0": [(-2, -8), (-2, 8)], "n1": [(4, -10), (4, 8)]},
                      cpad.Footprint(0.5), margin=0.2, speeds=1.0, follow=True).to_dict()


def _trailed():
    from cpad.planning import from_timed_paths

    tp = from_timed_paths({"a": [(x, 0) for x in range(0, 14)],
                           "b": [(x - 2, 0) for x in range(0, 14)],
                           "c": [(5, -6)] * 3 + [(5, y) for y in range(-6, 7)],
                           "d": [(9, 7)] * 6 + [(9, y) for y in range(7, -7, -1)]}, 0.3)
    if tp.coordination is None:
        raise RuntimeError(f"trail cluster: {tp.disagreements}")
    return tp.coordination.to_dict()


def _shift(doc: dict, k: int, dx: float, dy: float, ro: int, so: int) -> dict:
    """``doc`` with its robots renamed ``<name>_<k>``, moved by (dx, dy), and its region and
    section ids shifted by ``ro`` and ``so``."""
    d = copy.deepcopy(doc)
    nm = lambda r: f"{r}_{k}"  # noqa: E731
    d["robots"] = {nm(r): {**v, "path": [[x + dx, y + dy] for x, y in v["path"]]}
                   for r, v in d["robots"].items()}
    for reg in d["regions"]:
        reg["id"] += ro
        reg["a"], reg["b"] = nm(reg["a"]), nm(reg["b"])
    d["sections"] = {nm(r): [{**s, "id": s["id"] + so, "robot": nm(r),
                              "regions": [x + ro for x in s["regions"]]} for s in secs]
                     for r, secs in d["sections"].items()}
    for c in d["checkpoints"]:
        c.update(robot=nm(c["robot"]), section=c["section"] + so,
                 regions=[x + ro for x in c["regions"]])
    d["priority"] = {str(int(k2) + ro): nm(v) for k2, v in d["priority"].items()}
    for h in (*d["hard"], *d["forced"]):
        h.update(before=nm(h["before"]), after=nm(h["after"]), region=h["region"] + ro)
    for p in d["problems"]:
        p["robots"] = [nm(r) for r in p["robots"]]
        if p.get("region") is not None:
            p["region"] += ro
    d["initial_owner"] = {str(int(k2) + ro): nm(v) for k2, v in d["initial_owner"].items()}
    d["initial_convoy"] = {str(int(k2) + ro): nm(v) for k2, v in d["initial_convoy"].items()}
    d["plans"] = {nm(r): {**p, "robot": nm(r), "actions": [
        {**a, "section": None if a["section"] is None else a["section"] + so}
        for a in p["actions"]]} for r, p in d["plans"].items()}
    for t in d.get("trails", []):
        t.update(robot=nm(t["robot"]), leader=nm(t["leader"]), region=t["region"] + ro)
    return d


def scale_layout(n: int) -> Coordination:
    """``n`` robots (a multiple of 4) in clusters of four (see the module)."""
    kinds = [_crossing(), _following(), _trailed(), _trailed()]
    side = math.ceil(math.sqrt(n / 4))
    out: dict = {}
    ro = so = 0
    for k in range(n // 4):
        doc = kinds[k % 4]
        d = _shift(doc, k, (k % side) * _CELL, (k // side) * _CELL, ro, so)
        ro += len(doc["regions"])
        so += sum(len(v) for v in doc["sections"].values())
        if not out:
            out = d
            continue
        for key in ("robots", "sections", "priority", "initial_owner", "initial_convoy",
                    "plans"):
            out[key].update(d[key])
        for key in ("regions", "checkpoints", "hard", "forced", "convoys", "problems"):
            out[key].extend(d[key])
        out.setdefault("trails", []).extend(d.get("trails", []))
        out["follow"] = out["follow"] or d["follow"]
        out["plan_order"] = out.get("plan_order", False) or d.get("plan_order", False)
    return Coordination.from_dict(out)


# -- the processes ------------------------------------------------------------------------------

def _rss_kb(field: str = "VmHWM:") -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field):
                return int(line.split()[1])
    return 0


def _arbiter(cfg: dict, stop: threading.Event, tr) -> dict:
    from cpad.fleet import ArbiterService

    coord = Coordination.from_json(pathlib.Path(cfg["coord"]).read_text())
    kw = dict(fleet=cfg["fleet"], lease=2.0, report_timeout=2.0, recover_timeout=60.0)
    if cfg.get("shards", 1) > 1:
        from cpad.fleet.shards import ShardService

        svc = ShardService(coord, tr, shard=cfg["shard"], shards=cfg["shards"], **kw)
    else:
        svc = ArbiterService(coord, tr, **kw)
    svc.run_every(0.05)
    pathlib.Path(cfg["ready"]).touch()
    go = pathlib.Path(cfg["go"])
    while not go.exists() and not stop.wait(0.02):
        pass
    cpu0, busy0, rep0 = time.process_time(), svc.busy_ns, svc.reports
    stop.wait()
    cpu = time.process_time() - cpu0
    svc.close()
    return {"reports": svc.reports - rep0, "grant_log": list(svc.grant_log), "run_cpu_s": cpu,
            "handler_cpu_ns": svc.busy_ns - busy0, "pushed": svc.pusher.pushed if svc.pusher else 0,
            "dropped": svc.dropped}


def _host(cfg: dict, stop: threading.Event, tr) -> dict:
    from cpad.executor import RegionMonitor
    from sim2d.fleet.host import NodeHost

    coord = Coordination.from_json(pathlib.Path(cfg["coord"]).read_text())
    shard_map = None
    if cfg.get("shards", 1) > 1:
        from cpad.fleet.shards import ShardMap

        shard_map = ShardMap.partition(coord, cfg["shards"])
    host = NodeHost(coord, tr, fleet=cfg["fleet"], rate=cfg["rate"], speed=1.0,
                    timeout=0.25, attempts=2, seed=0, shard_map=shard_map)
    pathlib.Path(cfg["ready"]).touch()
    go = pathlib.Path(cfg["go"])
    while not go.exists() and not stop.wait(0.02):
        pass
    host.start()
    cpu0 = time.process_time()
    monitor = RegionMonitor(coord)
    trailed = coord.trailed_regions
    regions = {r.id: r for r in coord.regions if r.id not in trailed}
    ids = list(coord.paths)
    radius = np.array([coord.footprints[r].radius for r in ids])

    class View:
        def __init__(self):
            self.regions = regions
            self.p = {}

        def progress(self, r):
            return self.p[r]

    view = View()
    collisions: set = set()
    first: list = []
    nodes = [host.nodes[r] for r in ids]
    t0 = time.monotonic()
    while not stop.wait(0.2):
        view.p = host.progress()
        monitor.observe(time.monotonic() - t0, view)
        xy = np.array([coord.paths[nd.robot].point_at(nd.vehicle.progress) for nd in nodes])
        # pairs closer than their radii: robots in 4 m columns (twice, the columns offset by
        # 2 m, so a close pair shares one) sorted by y, each against the next few
        for off in (0.0, 2.0):
            order = np.lexsort((xy[:, 1], np.floor((xy[:, 0] + off) / 4.0)))
            sx, rr = xy[order], radius[order]
            for lag in range(1, 9):
                d = np.hypot(*(sx[lag:] - sx[:-lag]).T)
                for k in np.flatnonzero(d < rr[lag:] + rr[:-lag] - 1e-6).tolist():
                    pair = tuple(sorted((ids[order[k]], ids[order[k + lag]])))
                    if pair not in collisions and len(collisions) < 5:
                        first.append([*map(str, pair), round(float(d[k]), 3),
                                      [round(view.p[x], 2) for x in pair]])
                    collisions.add(pair)
        if host.arrived == len(ids):
            break
    counts = host.counts()
    push_log = {gid: ns for nd in host.nodes.values() for ns, gids in nd.push_log
                for gid in gids}
    out = {"arrived": host.arrived, "cycles": counts["cycles"], "missed": counts["missed"],
           "errors": host.errors, "collision_pairs": first,
           "violations": monitor.violations, "collisions": len(collisions),
           "push_log": push_log, "wall": time.monotonic() - t0,
           "run_cpu_s": time.process_time() - cpu0}
    host.close()
    return out


def node_main(cfg: dict) -> None:
    """One process of a scale run (``--scale-node JSON``): ``arbiter``, ``host`` or ``echo``."""
    from cpad.zenoh_transport import ZenohTransport, zenoh_config

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    tr = ZenohTransport(zenoh_config(mode="client", connect=[cfg["connect"]]))
    if cfg["role"] == "echo":
        q = tr.session.declare_queryable(cfg["key"], lambda query: query.reply(query.key_expr,
                                                                              query.payload))
        pathlib.Path(cfg["ready"]).touch()
        stop.wait()
        q.undeclare()
        out: dict = {}
    elif cfg["role"] == "arbiter":
        out = _arbiter(cfg, stop, tr)
    else:
        out = _host(cfg, stop, tr)
    out.update(cpu_s=time.process_time(), rss_max_kb=_rss_kb())
    tr.close()
    pathlib.Path(cfg["out"]).write_text(json.dumps(out))


def _pct(xs, q):
    return round(float(np.percentile(np.asarray(xs, dtype=float) / 1e6, q)), 3) if len(xs) \
        else None


def run_scale(n: int, shards: int = 1, wall: float = 25.0, rate: float = 10.0) -> dict:
    """One run: ``n`` robots on ``shards`` arbiter processes for at most ``wall`` seconds."""
    from cpad.zenoh_transport import ZenohTransport, zenoh_config
    from sim2d.fleet import free_port

    n -= n % 4
    t_build = time.perf_counter()
    coord = scale_layout(n)
    build_s = time.perf_counter() - t_build
    tmp = tempfile.TemporaryDirectory()
    d = pathlib.Path(tmp.name)
    (d / "coord.json").write_text(coord.to_json())
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = ZenohTransport(zenoh_config(mode="router", listen=[ep]))
    fleet = f"scale{os.getpid()}x{n}"
    procs: dict[str, subprocess.Popen] = {}

    def spawn(name: str, **cfg) -> None:
        cfg.update(connect=ep, fleet=fleet, coord=str(d / "coord.json"), rate=rate,
                   out=str(d / f"{name}.json"), ready=str(d / f"{name}.ready"), go=str(d / "go"))
        procs[name] = subprocess.Popen(
            [sys.executable, str(ROOT / "benchmarks" / "bench_fleet.py"), "--scale-node",
             json.dumps(cfg)], stderr=open(d / f"{name}.err", "wb"), stdout=subprocess.DEVNULL)

    raw: list[int] = []
    stop = threading.Event()
    load = []
    try:
        spawn("echo", role="echo", key=f"raw{os.getpid()}/q")
        for i in range(shards):
            spawn(f"arbiter{i}", role="arbiter", shard=i, shards=shards)
        spawn("host", role="host", shards=shards)
        up_by = time.monotonic() + 120.0 + 0.05 * n
        while not all((d / f"{k}.ready").exists() for k in procs):
            for k, p in procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{k} exited: {(d / f'{k}.err').read_text()[-2000:]}")
            if time.monotonic() > up_by:
                raise RuntimeError("the processes did not come up in time")
            time.sleep(0.1)

        def baseline() -> None:
            ses = router.session
            while not stop.wait(0.05):
                t0 = time.monotonic_ns()
                for reply in ses.get(f"raw{os.getpid()}/q", payload=b"x" * 200, timeout=1.0):
                    if reply.ok is not None:
                        raw.append(time.monotonic_ns() - t0)
                    break

        base = threading.Thread(target=baseline, daemon=True)
        base.start()
        (d / "go").touch()
        t_go = time.monotonic()
        while time.monotonic() - t_go < wall and procs["host"].poll() is None:
            time.sleep(0.5)
            load.append(os.getloadavg()[0])
        run_wall = time.monotonic() - t_go
        stop.set()
        base.join(timeout=3)
    finally:
        stop.set()
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()
        router.close()
    try:
        res = {k: json.loads((d / f"{k}.json").read_text()) for k in procs}
    except OSError:
        raise RuntimeError({k: (d / f"{k}.err").read_text()[-3000:] for k in procs}) from None
    tmp.cleanup()
    arbs = [res[f"arbiter{i}"] for i in range(shards)]
    host = res["host"]
    reports = sum(a["reports"] for a in arbs)
    grant, pushed_wait = [], []
    for a in arbs:
        for g in a["grant_log"]:
            if g["trigger"] is None or not g["offered_ns"]:
                continue
            grant.append(g["offered_ns"] - g["trigger"][3])
            got = host["push_log"].get(g["gid"])
            if g["trigger"][0] != g["robot"] and got is not None:
                pushed_wait.append(got - g["trigger"][3])
    return {
        "robots": n, "shards": shards, "regions": len(coord.regions),
        "trails": len(coord.trails), "build_s": round(build_s, 2),
        "wall_s": round(run_wall, 2), "reports": reports,
        "reports_per_s": round(reports / run_wall, 1),
        "cpu_per_report_us": round(1e6 * sum(a["run_cpu_s"] for a in arbs) / max(1, reports),
                                   1),
        "decide_us_per_report": round(sum(a["handler_cpu_ns"] for a in arbs) / 1e3
                                      / max(1, reports), 1),
        "grants": len(grant), "grant_p50_ms": _pct(grant, 50), "grant_p99_ms": _pct(grant, 99),
        "pushed": sum(a["pushed"] for a in arbs), "pushed_grants": len(pushed_wait),
        "pushed_wait_p50_ms": _pct(pushed_wait, 50), "pushed_wait_p99_ms": _pct(pushed_wait, 99),
        "missed_deadline_share": round(host["missed"] / max(1, host["cycles"]), 4),
        "rss_mb_per_robot": round((host["rss_max_kb"] + sum(a["rss_max_kb"] for a in arbs))
                                  / 1024 / n, 3),
        "host_cpu_per_cycle_us": round(1e6 * host["run_cpu_s"] / max(1, host["cycles"]), 1),
        "arrived": host["arrived"], "host_errors": host["errors"],
        "collisions": host["collisions"], "collision_pairs": host["collision_pairs"],
        "region_violations": host["violations"],
        "dropped": {k: v for a in arbs for k, v in a["dropped"].items()},
        "raw_query_p50_ms": _pct(raw, 50), "raw_query_p99_ms": _pct(raw, 99),
        "load_1min": round(float(np.mean(load)), 2) if load else None,
    }
