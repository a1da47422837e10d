"""The fleet over Zenoh on 127.0.0.1: grant latency, the cost of a free-running fleet, mixed
fleets of real drivers against their emulators.

Every time below is ``time.monotonic_ns`` on this one machine (one clock for every process),
taken in the processes and joined afterwards by (robot, session, seq): the messages carry no
send times of their own. Percentiles are p50 / p95 / p99; the 1-minute load average is
reported with every figure (the machine has 2 cores, shared).

* **Free-running fleet** (``--free 20``): 20 kinematic vehicle processes
  (``FreeRunningNode``: its own 10 Hz cycle, ``vehicles.open("kinematic")``) and the arbiter
  process (``ArbiterService.run_every``: a 50 ms timer, and decisions on receipt of a report
  that can make a grant possible), on a crossing grid, behind the fleet's authenticated router
  and access-control list. Each process traces its transport (a wrapper: the time every
  request was sent and its reply received; on the arbiter, when each request reached the
  process (``zenoh_transport.arrival_ns``), when its handler started and when the reply was
  handed to Zenoh) and the arbiter writes ``ArbiterService.grant_log`` (the report on whose
  receipt each grant was decided, when it was decided, first offered, confirmed).

  - **grant latency at the arbiter** (``grant_arbiter_*``): from the arbiter process receiving
    the report that makes a grant possible to the reply carrying the grant being handed to
    Zenoh. When the report is the grantee's own (it reached its hold point with the regions
    free: ``self``) that is one request's arrival-to-reply; when it is another robot's (it
    left the region the grantee waits for: ``other``) it is the time to the decision plus the
    arbiter's handling of the grantee's next request from then, without the wait for that
    request (the grantee's controller cycle, up to 1 / rate: ``other_wait_*``, apart).
  - **end to end** (``grant_e2e_*``): on the vehicle, from sending the request whose reply
    carries the grant (for ``self`` grants, the report that made it possible) to receiving
    the confirmation of its ack: the grant usable (two round trips).
  - **baseline** (``raw_query_*``, ``raw_put_*``): during the same run, this process queries
    an echo queryable in another process and puts to a subscriber there that puts back (a
    round trip), through a second router in this process (no authentication), 20 times a
    second each; the echo answers in Zenoh's callbacks (plain Zenoh, not this transport).
  - ``report_rtt_*``: a vehicle's report round trip (sent to its reply received), beside the
    baseline: what the vehicle processes add (their Python, their share of the CPU).
  - **arbiter CPU per report**: the arbiter process's CPU time over the run / reports handled
    (its Zenoh threads, the timer and the decisions included); ``arbiter_handler_*``: the
    handler's own time per report, ``arbiter_queue_*``: from Zenoh's callback to the
    handler (about nothing: the arbiter serves on Zenoh's thread, ``serve_inline``).
  - vehicles: CPU, peak RSS, reports per second and **missed report deadlines** (a report
    sent more than one period after it was due: the node cycles at ``t0 + k / rate``).
  - safety: region violations (this process watches every published state) and arrivals.

* **50 processes** (``--many 50``): the same with 50 vehicle processes (a 25 x 25 grid).
* **Mixed fleets** (``--mixed intersection,fig9_corridor``): ``examples/<name>.toml`` with robots
  added to make five, two simulated (in the world process), two ``mavlink`` (each against its
  rover emulator on its own UDP port) and one ``can-dbw`` (the ECU emulator on a virtual bus,
  PACMod v2's DBC from the data folder: ``$CPAD_DATA`` or ``../shared/data``), written by this
  benchmark to a temporary folder and run with ``cpad fleet FILE --procs --realtime``: all
  arrive, region violations, wall time; beside ``cpad run`` (in process, as fast as it
  goes) of the same scenario with every robot simulated (the baseline: ``cpad run`` cannot
  drive emulators), its wall time and its simulated time to the last arrival.
* **Lockstep** (``--lockstep``): the single-grant round trip (a controller at its hold point
  polls, acks; the clock decides), decisions per second of 20 lockstep vehicle processes
  beside the in-process executor, and the sim2d world over processes (``--world``) beside
  ``run_scenario``: the figures of the earlier version of this benchmark.

    python benchmarks/bench_fleet.py                 # free 20, many 50, mixed (about 8 min)
    python benchmarks/bench_fleet.py --quick         # free 20 for 15 s, raw baseline (< 2 min)
    python benchmarks/bench_fleet.py --lockstep      # adds the lockstep figures

The last line of stdout is one JSON object. (Over 600 lines: one benchmark whose sections
share the grid, the traced processes and the report; the processes are this file run with
``--node``.)
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import cpad  # noqa: E402
from cpad.executor import Executor  # noqa: E402
from cpad.fleet import FleetKeys, decode, encode, fleet_access_control  # noqa: E402
from cpad.zenoh_transport import ZenohTransport, zenoh_config  # noqa: E402
from sim2d.fleet import discrete_outcome, free_port, run_fleet  # noqa: E402

ECHO = r"""
import sys, time, threading
from cpad.zenoh_transport import ZenohTransport, zenoh_config
t = ZenohTransport(zenoh_config(mode="client", connect=[sys.argv[1]], user="arbiter",
                                password=sys.argv[2]))
t.serve(sys.argv[3], lambda k, d: d)
threading.Event().wait(float(sys.argv[4]))
"""


def pct(xs, q):
    return float(np.percentile(np.asarray(xs) * 1e3, q))


def _ask(tr, key, payload, tries=50):
    for _ in range(tries):
        try:
            return tr.request(key, payload, timeout=0.5)
        except TimeoutError:
            time.sleep(0.05)
    raise TimeoutError(key)


def latency(samples: int) -> dict:
    """Raw Zenoh query round trip and the grant round trips, through one router."""
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -8), (5, 8)]},
                   {r: cpad.Footprint(0.5) for r in "ab"}, margin=0.2)
    keys = FleetKeys("bench")
    tmp = tempfile.TemporaryDirectory()
    d = tmp.name
    pw = {u: os.urandom(6).hex() for u in ("a", "b", "arbiter", "clock")}
    with open(f"{d}/creds", "w") as f:
        f.write("".join(f"{u}:{p}\n" for u, p in pw.items()))
    for u, p in pw.items():
        with open(f"{d}/{u}.pw", "w") as f:
            f.write(p)
    with open(f"{d}/coord.json", "w") as f:
        f.write(c.to_json())
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = ZenohTransport(zenoh_config(mode="router", listen=[ep], user="router",
                                         password="r", dictionary_file=f"{d}/creds",
                                         access_control=fleet_access_control(["a", "b"],
                                                                             fleet="bench")))
    procs = [
        subprocess.Popen([sys.executable, "-c", ECHO, ep, pw["arbiter"],
                          f"{keys.root}/arbiter/echo", "600"]),
        subprocess.Popen([sys.executable, "-m", "sim2d.fleet.node_cli", "arbiter", "--coord",
                          f"{d}/coord.json", "--connect", ep, "--fleet", "bench", "--user",
                          "arbiter", "--password-file", f"{d}/arbiter.pw",
                          "--report-timeout", "60", "--lease", "60"]),
    ]
    a = ZenohTransport(zenoh_config(mode="client", connect=[ep], user="a", password=pw["a"]))
    clock = ZenohTransport(zenoh_config(mode="client", connect=[ep], user="clock",
                                        password=pw["clock"]))
    try:
        # raw: a's credentials may query arbiter/req/a only, so the echo is queried by the clock
        echo = f"{keys.root}/arbiter/echo"
        _ask(router, echo, b"x")
        raw = []
        for _ in range(samples):
            t0 = time.perf_counter()
            router.request(echo, b"x" * 64, timeout=1.0)
            raw.append(time.perf_counter() - t0)
        sec_a = c.sections_of("a")[0]
        seq = [0]
        step = [0]

        def call(kind, **kw):
            seq[0] += 1
            return decode(a.request(keys.arbiter("a"),
                                    encode(kind, robot="a", session=1, seq=seq[0], **kw), timeout=1.0))

        def report(held):
            return call("report", t=0.0, s=sec_a.hold_s, speed=0.0, mode="holding", held=held,
                        epoch=None)

        def decide():
            step[0] += 1
            clock.request(keys.control, encode("decide", step=step[0], t=0.0), timeout=1.0)

        _ask(a, keys.arbiter("a"), encode("poll", robot="a", session=1, seq=0, t=0.0))
        # b reports once, far away and stopped: never in a's way
        b = ZenohTransport(zenoh_config(mode="client", connect=[ep], user="b", password=pw["b"]))
        b.request(keys.arbiter("b"), encode("report", robot="b", session=1, seq=1, t=0.0, s=0.0, speed=0.0,
                                            mode="stopped", held=[], epoch=None), timeout=1.0)
        b.close()
        report([])
        decide()
        grant, ack, rep_rtt = [], [], []
        for _ in range(samples):
            t0 = time.perf_counter()
            d_msg = call("poll", t=0.0)
            off = [o for o in d_msg["offers"] if o["sid"] == sec_a.id]
            if not off:
                raise RuntimeError(f"no offer: {d_msg}")
            t1 = time.perf_counter()
            conf = call("ack", t=0.0, sid=sec_a.id, gid=off[0]["gid"])
            t2 = time.perf_counter()
            assert conf["ok"], conf
            grant.append(t2 - t0)
            ack.append(t2 - t1)
            # drop it before the hold point: the next decide returns and re-grants it
            t3 = time.perf_counter()
            report([])
            rep_rtt.append(time.perf_counter() - t3)
            decide()
            decide()
        return {"raw_zenoh_p50_ms": pct(raw, 50), "raw_zenoh_p99_ms": pct(raw, 99),
                "grant_p50_ms": pct(grant, 50), "grant_p99_ms": pct(grant, 99),
                "ack_p50_ms": pct(ack, 50), "ack_p99_ms": pct(ack, 99),
                "report_p50_ms": pct(rep_rtt, 50), "report_p99_ms": pct(rep_rtt, 99)}
    finally:
        for p in procs:
            p.kill()
            p.wait()
        a.close()
        clock.close()
        router.close()
        tmp.cleanup()


def grid(n_side: int = 10, spacing: float = 4.0, length: float = 50.0, speed: float = 1.0):
    """n_side robots going east on parallel lanes and n_side going north: n_side^2 crossings
    when ``length`` exceeds the grid's width by a few metres (then no robot starts or ends
    inside a region: ``free_length``)."""
    paths = {}
    off = -spacing * (n_side - 1) / 2
    for k in range(n_side):
        y = off + k * spacing
        paths[f"e{k}"] = [(-length / 2, y), (length / 2, y)]
        paths[f"n{k}"] = [(y + 1.0, -length / 2 - 3 * k), (y + 1.0, length / 2)]
    return cpad.build(paths, {r: cpad.Footprint(0.5) for r in paths}, margin=0.2,
                      speeds=speed)


def free_length(n_side: int, spacing: float = 4.0) -> float:
    """The shortest lane of :func:`grid` whose starts and goals lie outside every region."""
    return spacing * n_side + 2.0


def throughput(repeat: int, sim_time: float) -> dict:
    c = grid()
    ex_rates, fl_rates, equal = [], [], []
    for k in range(repeat):
        t0 = time.perf_counter()
        ref = Executor(c, seed=k).run(t_max=sim_time)
        wall = time.perf_counter() - t0
        steps = round(ref.sim_time / 0.1) + 1
        ex_rates.append(steps * len(c.paths) / wall)
        res = run_fleet(c, seed=k, procs=True, t_max=sim_time, wall_timeout=300)
        fl_rates.append(res.steps * len(c.paths) / res.wall_time)
        equal.append(discrete_outcome(res) == discrete_outcome(ref) and not res.timed_out)
    return {"vehicles": len(c.paths), "regions": len(c.regions), "sim_time_s": sim_time,
            "fleet_decisions_per_s": statistics.median(fl_rates),
            "inprocess_decisions_per_s": statistics.median(ex_rates),
            "fleet_steps_per_s": statistics.median(fl_rates) / len(c.paths),
            "equal_to_inprocess": all(equal)}


def stats_ms(xs_ns, prefix: str) -> dict:
    """p50 / p95 / p99 [ms] of durations in ns (None when there are none), and their count."""
    if not len(xs_ns):
        return {f"{prefix}_n": 0, f"{prefix}_p50_ms": None, f"{prefix}_p95_ms": None,
                f"{prefix}_p99_ms": None}
    a = np.asarray(xs_ns, dtype=float) / 1e6
    return {f"{prefix}_n": len(a), **{f"{prefix}_p{q}_ms": round(float(np.percentile(a, q)), 3)
                                      for q in (50, 95, 99)}}


# -- the processes of a traced free-running fleet -----------------------------------------------

class Traced:
    """A transport that notes the time of every request it makes (``sent``: sent ns, reply
    ns or None, request, reply) and serves (``served``: arrival ns, handler start ns, reply
    ns, request, reply); the rest passes through."""

    def __init__(self, inner):
        self.inner = inner
        self.sent: list[tuple] = []
        self.served: list[tuple] = []

    def request(self, key, payload, *, timeout=1.0):
        t0 = time.monotonic_ns()
        try:
            out = self.inner.request(key, payload, timeout=timeout)
        except Exception:
            self.sent.append((t0, None, bytes(payload), None))
            raise
        self.sent.append((t0, time.monotonic_ns(), bytes(payload), out))
        return out

    def _traced(self, responder):
        from cpad.zenoh_transport import arrival_ns

        def traced(k, data):
            arrived, t0 = arrival_ns(), time.monotonic_ns()
            out = responder(k, data)
            self.served.append((arrived or t0, t0, time.monotonic_ns(), bytes(data), out))
            return out
        return traced

    def serve(self, key, responder):
        return self.inner.serve(key, self._traced(responder))

    def serve_inline(self, key, responder):
        return self.inner.serve_inline(key, self._traced(responder))

    def publish(self, key, payload):
        self.inner.publish(key, payload)

    def subscribe(self, key, cb):
        return self.inner.subscribe(key, cb)

    def close(self):
        self.inner.close()


def _rss_kb(pid="self", field="VmRSS:") -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(field):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def _txt(b):
    return None if b is None else b.decode()


def node_main(cfg: dict) -> None:
    """One process of the traced fleet (``--node JSON``): ``vehicle``, ``arbiter`` or ``echo``;
    once set up it writes the file ``cfg["ready"]`` (a vehicle then waits for ``cfg["go"]``,
    so that every node starts at once), runs until SIGTERM, then writes its trace to
    ``cfg["out"]``."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    ready = pathlib.Path(cfg["ready"])
    pw = pathlib.Path(cfg["password_file"]).read_text().strip() if cfg.get("password_file") \
        else None
    tr = ZenohTransport(zenoh_config(mode="client", connect=[cfg["connect"]],
                                     user=cfg.get("user"), password=pw))
    out: dict = {}
    if cfg["role"] == "echo":
        # raw Zenoh: answered and put back in Zenoh's own callbacks
        ses = tr.session
        pong = ses.declare_publisher(cfg["key"] + "/pong")
        q = ses.declare_queryable(cfg["key"] + "/q",
                                  lambda query: query.reply(query.key_expr, query.payload))
        s = ses.declare_subscriber(cfg["key"] + "/ping", lambda sample: pong.put(sample.payload))
        ready.touch()
        stop.wait()
        for e in (q, s, pong):
            e.undeclare()
    else:
        from cpad.builder import Coordination

        coord = Coordination.from_json(pathlib.Path(cfg["coord"]).read_text())
        traced = Traced(tr)
        if cfg["role"] == "arbiter":
            from cpad.fleet import ArbiterService

            svc = ArbiterService(coord, traced, fleet=cfg["fleet"], lease=1.0,
                                 report_timeout=1.0, recover_timeout=cfg["recover"])
            svc.run_every(cfg["period"])
            ready.touch()
            stop.wait()
            svc.close()
            out = {"reports": svc.reports, "grant_log": list(svc.grant_log),
                   "served": [(a, b, c, _txt(q), _txt(r)) for a, b, c, q, r in traced.served]}
        else:
            import vehicles
            from cpad.fleet import FreeRunningNode

            r = {str(x): x for x in coord.paths}[cfg["robot"]]
            veh = vehicles.open("kinematic", path=coord.paths[r], max_speed=coord.speeds[r])
            node = FreeRunningNode(r, veh, coord, traced, fleet=cfg["fleet"], rate=cfg["rate"],
                                   start_delay=cfg["start_delay"])
            ready.touch()
            go = pathlib.Path(cfg["go"])
            while not go.exists() and not stop.wait(0.02):
                pass
            node.run(stop)
            out = {"offline_cycles": node.offline_cycles, "arrived": node.arrived,
                   "sent": [(a, b, _txt(q), _txt(r)) for a, b, q, r in traced.sent]}
    out.update(cpu_s=time.process_time(), rss_max_kb=_rss_kb(field="VmHWM:"))
    tr.close()
    pathlib.Path(cfg["out"]).write_text(json.dumps(out))


class _StateWatch:
    """This process's view of the fleet: every robot's published progress, the region
    monitor looking at each new state, and arrival times."""

    def __init__(self, coord):
        from cpad.executor import RegionMonitor

        self.coord, self.monitor = coord, RegionMonitor(coord)
        self.ids = {str(r): r for r in coord.paths}
        self.s = {r: 0.0 for r in coord.paths}
        self.arrived: dict = {}
        self.lock = threading.Lock()
        self.t0 = time.monotonic()
        self.regions = {r.id: r for r in coord.regions}    # (one dict: the monitor caches by it)

    def progress(self, robot):
        return self.s[robot]

    def got(self, key, payload):
        try:
            m = decode(payload, "state")
        except ValueError:
            return
        r = self.ids.get(m["robot"])
        if r is None:
            return
        with self.lock:
            self.s[r] = max(self.s[r], m["s"])
            if m["mode"] == "arrived":
                self.arrived.setdefault(r, time.monotonic() - self.t0)
            self.monitor.observe(time.monotonic() - self.t0, self)


def _baseline(stop: threading.Event, key: str, endpoint: str, out: dict) -> None:
    """Raw Zenoh round trips through ``endpoint`` until ``stop``: a query to the echo process
    and a put it puts back, 20 times a second each (plain Zenoh calls, callbacks)."""
    cli = ZenohTransport(zenoh_config(mode="client", connect=[endpoint]))
    ses = cli.session
    got = threading.Event()
    sub = ses.declare_subscriber(key + "/pong", lambda sample: got.set())
    ping = ses.declare_publisher(key + "/ping")
    q, p = out.setdefault("query", []), out.setdefault("put", [])

    def query() -> bool:
        for reply in ses.get(key + "/q", payload=b"x" * 64, timeout=1.0):
            return reply.ok is not None
        return False

    try:
        while not query() and not stop.wait(0.1):
            pass
        while not stop.wait(0.05):
            t0 = time.monotonic_ns()
            if query():
                q.append(time.monotonic_ns() - t0)
            got.clear()
            t0 = time.monotonic_ns()
            ping.put(b"x" * 64)
            if got.wait(1.0):
                p.append(time.monotonic_ns() - t0)
    finally:
        sub.undeclare()
        ping.undeclare()
        cli.close()


def _proc_cpu_s(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/stat") as f:
            parts = f.read().rsplit(")", 1)[1].split()
        return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def free_running(n: int, wall: float, rate: float = 10.0, period: float = 0.05,
                 speed: float = 2.0, prefix: str = "free", keep: str | None = None,
                 nice: int = 0) -> dict:
    """``n`` (even) free-running kinematic vehicle processes and the arbiter process, traced,
    for ``wall`` seconds (see the module docstring); the figures under ``prefix``. ``nice``:
    the vehicle processes' niceness (the arbiter's stays 0): on one 2-core machine the
    vehicles stand in for computers of their own, and at 0 they preempt the arbiter."""
    from sim2d.fleet.procs import Hub

    c = grid(n // 2, length=free_length(n // 2), speed=speed)
    if c.problems:      # a robot starting or parking in a region would share it from the start
        p = next((p for p in c.problems if p.blocking), c.problems[0])
        raise RuntimeError(f"grid({n // 2}): {p.to_dict()['message']}")
    fleet = f"bench{os.getpid()}{prefix}"
    hub = Hub(c, {"robots": {}}, procs=True, fleet=fleet, loss=0.0, delay=0.0, duplicate=0.0,
              seed=0, auth=True, report_timeout=1.0, lease=1.0, log_level="WARNING",
              start=False)
    d = hub.dir
    raw_ep = f"tcp/127.0.0.1:{free_port()}"
    raw_router = ZenohTransport(zenoh_config(mode="router", listen=[raw_ep]))
    procs: dict[str, subprocess.Popen] = {}
    logs = []

    def spawn(name, niceness=0, **cfg):
        cfg.update(out=str(d / f"{name}.trace.json"), ready=str(d / f"{name}.ready"),
                   go=str(d / "go"))
        f = open(d / f"{name}.err", "wb")
        logs.append(f)
        procs[name] = subprocess.Popen([sys.executable, __file__, "--node", json.dumps(cfg)],
                                       stdout=subprocess.DEVNULL, stderr=f,
                                       preexec_fn=(lambda: os.nice(niceness)) if niceness
                                       else None)

    common = dict(connect=hub.endpoint, coord=str(hub.coord_file), fleet=fleet)
    watch = _StateWatch(c)
    sub = hub.base.subscribe(f"{FleetKeys(fleet).root}/state/*", watch.got)
    raw: dict = {}
    load, rss, stop = [], [], threading.Event()
    t_start = time.monotonic()
    try:
        spawn("echo", role="echo", connect=raw_ep, key=f"raw{os.getpid()}")
        spawn("arbiter", role="arbiter", user="arbiter", password_file=str(d / "arbiter.pw"),
              period=period, recover=60.0, **common)
        for r in c.paths:
            # every node starts its mission at "go" (see node_main)
            spawn(f"vehicle-{r}", niceness=nice, role="vehicle", robot=str(r), user=str(r),
                  password_file=str(d / f"{r}.pw"), rate=rate, start_delay=0.0, **common)
        def check():
            for k, p in procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{k} exited with {p.returncode}: "
                                       f"{(d / f'{k}.err').read_text()[-2000:]}")

        up_by = time.monotonic() + 60.0 + 3.0 * len(procs)    # they import cpad and zenoh
        while not all((d / f"{k}.ready").exists() for k in procs):
            check()
            if time.monotonic() > up_by:
                raise RuntimeError("the nodes did not come up in time")
            time.sleep(0.2)
        startup = time.monotonic() - t_start
        base = threading.Thread(target=_baseline, args=(stop, f"raw{os.getpid()}", raw_ep, raw),
                                daemon=True)
        base.start()
        (d / "go").touch()
        t_go = time.monotonic()
        deadline = t_go + wall
        cpu = {}
        while time.monotonic() < deadline:
            time.sleep(1.0)
            load.append(os.getloadavg()[0])
            rss.append({k: _rss_kb(p.pid) for k, p in procs.items()})
            check()
            with watch.lock:
                if len(watch.arrived) == len(c.paths):
                    break
        cpu = {k: _proc_cpu_s(p.pid) for k, p in procs.items()}
        stop.set()
        base.join(timeout=5)
        wall_run = time.monotonic() - t_go
        sub.close()
    finally:
        stop.set()
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
        for p in procs.values():
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for f in logs:
            f.close()
        raw_router.close()
        hub.close(keep=True)
    if keep:
        import shutil

        dest = pathlib.Path(keep) / prefix
        dest.mkdir(parents=True, exist_ok=True)
        for f in [*d.glob("*.trace.json"), *d.glob("*.err"), hub.coord_file]:
            shutil.copy(f, dest / f.name)
    try:
        traces = {k: json.loads((d / f"{k}.trace.json").read_text()) for k in procs}
    except (OSError, ValueError) as e:
        errs = {k: (d / f"{k}.err").read_text()[-1000:] for k in procs}
        raise RuntimeError(f"a node left no trace ({e}): {errs}") from None
    finally:
        hub.cleanup()
    out = _analyse(traces, c, rate, prefix)
    with watch.lock:
        out.update({f"{prefix}_vehicles": len(c.paths), f"{prefix}_regions": len(c.regions),
                    f"{prefix}_rate_hz": rate, f"{prefix}_wall_s": round(wall_run, 2),
                    f"{prefix}_startup_s": round(startup, 2),
                    f"{prefix}_arrived": len(watch.arrived),
                    f"{prefix}_region_violations": watch.monitor.violations,
                    f"{prefix}_region_violation_detail": [
                        list(map(str, v)) for v in watch.monitor.violation_log[:5]]})
    out.update(stats_ms(raw.get("query", []), f"{prefix}_raw_query"))
    out.update(stats_ms(raw.get("put", []), f"{prefix}_raw_put"))
    veh = [k for k in procs if k.startswith("vehicle-")]
    last = rss[-1] if rss else {}
    out.update({
        f"{prefix}_arbiter_cpu_s": round(cpu.get("arbiter", float("nan")), 2),
        f"{prefix}_arbiter_cpu_per_report_ms": round(
            1e3 * cpu.get("arbiter", float("nan")) / max(1, traces["arbiter"]["reports"]), 3),
        f"{prefix}_arbiter_rss_mb": round(traces["arbiter"]["rss_max_kb"] / 1024, 1),
        f"{prefix}_vehicle_cpu_s_mean": round(statistics.mean(cpu[k] for k in veh), 2),
        f"{prefix}_vehicle_cpu_share": round(sum(cpu[k] for k in veh) / wall_run, 2),
        f"{prefix}_vehicle_rss_mb_mean": round(statistics.mean(
            traces[k]["rss_max_kb"] for k in veh) / 1024, 1),
        f"{prefix}_all_rss_mb": round(sum(last.values()) / 1024, 1),
        f"{prefix}_load_1min_mean": round(statistics.mean(load), 2) if load else None,
        f"{prefix}_load_1min_max": round(max(load), 2) if load else None,
        f"{prefix}_offline_cycles": sum(traces[k]["offline_cycles"] for k in veh)})
    return out


def _shared_regions(traces: dict, c) -> list:
    """Two robots inside one region at once, from the vehicles' own reports (the progress each
    sent, when it sent it: no delivery lag). A kinematic vehicle moves only when its node
    steps it, at the start of a cycle, just before the report: its progress is the reported
    one until its next report, so a robot is inside a region from a report inside it to its
    next report. (region, robot, robot, ms)."""
    path = {}
    for k, t in traces.items():
        if k.startswith("vehicle-"):
            rows = [(t0, m["s"]) for t0, _, q, _ in t["sent"]
                    for m in [json.loads(q)] if m["type"] == "report"]
            path[k.removeprefix("vehicle-")] = sorted(rows)

    def inside(robot, iv):
        rows = path.get(str(robot), [])
        if not rows:
            return []
        return [(t0, t1) for (t0, s0), (t1, _) in zip(rows, rows[1:] + [(rows[-1][0], 0)])
                if iv.lo + 1e-9 < s0 < iv.hi - 1e-9]

    found = []
    for reg in c.regions:
        if reg.obstacle or c.may_share(reg.id):
            continue
        ia, ib = inside(reg.a, reg.on_a), inside(reg.b, reg.on_b)
        both = sum(max(0, min(a1, b1) - max(a0, b0)) for a0, a1 in ia for b0, b1 in ib)
        if both > 0:
            found.append((reg.id, str(reg.a), str(reg.b), round(both / 1e6, 1)))
    return found


def _analyse(traces: dict, c, rate: float, prefix: str) -> dict:
    """Join the vehicles' and the arbiter's traces by (robot, session, seq)."""
    arb = traces["arbiter"]
    served = {}
    handler, queue = [], []
    for a, b, e, q, rep in arb["served"]:
        m = json.loads(q)
        if m.get("type") in ("report", "ack", "poll"):
            # a repeated message (a retry, answered from the cache): the first one counts
            served.setdefault((m["robot"], m["session"], m["seq"]), (a, b, e))
            if m["type"] == "report":
                handler.append(e - b)
                queue.append(b - a)
    sent, confirmed = {}, {}
    period_ns = 1e9 / rate
    missed = reports = 0
    rtt = []            # a vehicle's report round trip (sent to reply received)
    for k, t in traces.items():
        if not k.startswith("vehicle-"):
            continue
        rep_times = []
        for t0, t1, q, rep in t["sent"]:
            m = json.loads(q)
            key = (m["robot"], m["session"], m["seq"])
            if key in sent:          # a retry of the same message: the first send counts
                continue
            sent[key] = (t0, t1)
            if m["type"] == "report":
                rep_times.append(t0)
                if t1 is not None:
                    rtt.append(t1 - t0)
            elif m["type"] == "ack" and rep is not None:
                r = json.loads(rep)
                if r.get("ok"):
                    confirmed[(m["robot"], m["gid"])] = t1
        # the node cycles at t0 + k / rate (FreeRunningNode.run catches up after a late one)
        due = rep_times[0] + period_ns * np.arange(len(rep_times))
        late = np.asarray(rep_times) - due
        missed += int(np.sum(late > period_ns))
        reports += len(rep_times)
    arb_self, arb_other, wait_other, e2e_self, e2e_other, timer = [], [], [], [], [], 0
    self_queue, self_handler = [], []
    for g in arb["grant_log"]:
        if g["trigger"] is None:
            timer += 1
            continue
        tr_robot, session, seq, _received = g["trigger"]
        trig = served.get((tr_robot, session, seq))
        deliver_key = (g["robot"], *g["offered_seq"])
        deliver = served.get(deliver_key)
        if trig is None or deliver is None:
            continue
        conf = confirmed.get((g["robot"], g["gid"]))
        sent_deliver = sent.get(deliver_key)
        if tr_robot == g["robot"] and deliver_key == (tr_robot, session, seq):
            arb_self.append(trig[2] - trig[0])
            self_queue.append(trig[1] - trig[0])
            self_handler.append(trig[2] - trig[1])
            if conf is not None and sent_deliver is not None:
                e2e_self.append(conf - sent_deliver[0])
        else:
            # to the decision, then from the grantee's next request (or the decision, if that
            # request was already waiting) to its reply: the wait between is its cycle's
            arb_other.append((g["decided_ns"] - trig[0])
                             + (deliver[2] - max(deliver[0], g["decided_ns"])))
            wait_other.append(max(0, deliver[0] - g["decided_ns"]))
            if conf is not None and sent_deliver is not None:
                e2e_other.append(conf - sent_deliver[0])
    shared = _shared_regions(traces, c)
    out = {f"{prefix}_reports": arb["reports"], f"{prefix}_grants": len(arb["grant_log"]),
           f"{prefix}_regions_shared_by_reports": len(shared),
           f"{prefix}_regions_shared_detail": shared[:5],
           f"{prefix}_grants_by_timer": timer,
           f"{prefix}_missed_report_deadlines": missed,
           f"{prefix}_missed_report_deadline_share": round(missed / max(1, reports), 4)}
    out.update(stats_ms(arb_self + arb_other, f"{prefix}_grant_arbiter"))
    out.update(stats_ms(arb_self, f"{prefix}_grant_arbiter_self"))
    out.update(stats_ms(self_queue, f"{prefix}_grant_arbiter_self_queue"))
    out.update(stats_ms(self_handler, f"{prefix}_grant_arbiter_self_handler"))
    out.update(stats_ms(arb_other, f"{prefix}_grant_arbiter_other"))
    out.update(stats_ms(wait_other, f"{prefix}_other_wait"))
    out.update(stats_ms(e2e_self + e2e_other, f"{prefix}_grant_e2e"))
    out.update(stats_ms(e2e_self, f"{prefix}_grant_e2e_self"))
    out.update(stats_ms(rtt, f"{prefix}_report_rtt"))
    out.update(stats_ms(handler, f"{prefix}_arbiter_handler"))
    out.update(stats_ms(queue, f"{prefix}_arbiter_queue"))
    return out
# -- mixed fleets: real drivers against their emulators ------------------------------------------

# Robots added to each example to make five, and the driver of every robot: two simulated, two
# mavlink rovers, one can-dbw car. New robots cross the example's paths where there is room
# (never ending on another robot's path: a robot parks on its goal).
MIXED = {
    "intersection": {
        "add": '''
[[robots]]
id = "D"
waypoints = [[2, 23], [38, 23]]
radius = 0.6
speed = 1.5

[[robots]]
id = "E"
waypoints = [[14, 38], [14, 21]]
radius = 0.6
speed = 1.2
''',
        "drivers": {"A": "sim", "C": "sim", "B": "mavlink", "D": "mavlink", "E": "can-dbw"},
    },
    "fig9_corridor": {
        "add": '''
[[robots]]
id = "C1"
waypoints = [[34, 22], [34, 2]]
radius = 0.6
speed = 1.2

[[robots]]
id = "C2"
waypoints = [[44, 2], [44, 22]]
radius = 0.6
speed = 1.2

[[robots]]
id = "C3"
waypoints = [[2, 1], [11, 1]]
radius = 0.6
speed = 1.0
''',
        "drivers": {"A1": "sim", "A2": "sim", "C1": "mavlink", "C2": "mavlink", "C3": "can-dbw"},
    },
}


def _vehicle_line(driver: str, start, dbc: pathlib.Path) -> str:
    if driver == "mavlink":
        return ('vehicle = {kind = "diff", driver = "mavlink", url = "udpin:127.0.0.1:9", '
                f'options = {{origin = [{float(start[0])}, {float(start[1])}, 0.0]}}}}')
    return f'vehicle = {{kind = "bicycle", driver = "can-dbw", channel = "x", dbc = "{dbc}"}}'


def mixed_scenarios(name: str, folder: pathlib.Path, dbc: pathlib.Path) -> tuple:
    """Write ``<name>_sim.toml`` (``examples/<name>.toml`` with the robots of :data:`MIXED`
    added, all simulated) and ``<name>_mixed.toml`` (the same with the drivers of
    :data:`MIXED`) into ``folder``; returns both paths."""
    import re

    spec = MIXED[name]
    text = (ROOT / "examples" / f"{name}.toml").read_text()
    head = f"# generated by benchmarks/bench_fleet.py from examples/{name}.toml\n"
    sim = head + text.rstrip() + "\n" + spec["add"]
    blocks = sim.split("[[robots]]")
    out = [blocks[0]]
    for b in blocks[1:]:
        rid = re.search(r'^id = "([^"]+)"', b, re.M).group(1)
        driver = spec["drivers"][rid]
        if driver != "sim":
            start = json.loads(re.search(r"^waypoints = (\[.*\])$", b, re.M).group(1))[0]
            b = re.sub(r"^vehicle = .*\n", "", b, flags=re.M).rstrip() + "\n" \
                + _vehicle_line(driver, start, dbc) + "\n\n"
        out.append(b)
    sim_file, mixed_file = folder / f"{name}_sim.toml", folder / f"{name}_mixed.toml"
    sim_file.write_text(sim)
    mixed_file.write_text("[[robots]]".join(out))
    return sim_file, mixed_file


def _cli(args: list, timeout: float) -> tuple[float, int, str]:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "sim2d.cli", *args], capture_output=True,
                       text=True, timeout=timeout)
    return time.perf_counter() - t0, p.returncode, (p.stderr or "")[-1500:]


def mixed(names: list[str]) -> dict:
    """Each mixed fleet free-running over processes beside ``cpad run`` of its all-simulated
    twin (see the module docstring)."""
    from _data import data_dir

    dbc = data_dir() / "dbc" / "as_pacmod_v2.0.1.dbc"
    res = {}
    with tempfile.TemporaryDirectory(prefix="bench-fleet-mixed-") as tmp:
        folder = pathlib.Path(tmp)
        for name in names:
            sim_file, mixed_file = mixed_scenarios(name, folder, dbc)
            ref_json, fl_json = folder / f"{name}_run.json", folder / f"{name}_fleet.json"
            load0 = os.getloadavg()[0]
            ref_wall, ref_rc, ref_err = _cli(["run", str(sim_file), "--json", str(ref_json)], 600)
            load1 = os.getloadavg()[0]
            fl_wall, fl_rc, fl_err = _cli(["fleet", str(mixed_file), "--procs", "--realtime",
                                           "--json", str(fl_json), "--wall-timeout", "300"], 400)
            load2 = os.getloadavg()[0]
            row = {"robots": len(MIXED[name]["drivers"]),
                   "drivers": MIXED[name]["drivers"],
                   "inprocess_rc": ref_rc, "fleet_rc": fl_rc,
                   "inprocess_cli_wall_s": round(ref_wall, 2),
                   "fleet_cli_wall_s": round(fl_wall, 2),
                   "load_1min": [round(load0, 2), round(load1, 2), round(load2, 2)]}
            try:
                ref = json.loads(ref_json.read_text())
                row.update(inprocess_arrived=sum(r["arrived"] for r in ref["robots"].values()),
                           inprocess_sim_time_s=round(ref["sim_time"], 2),
                           inprocess_last_arrival_s=round(max(
                               (r["arrival_time"] or 0.0) for r in ref["robots"].values()), 2),
                           inprocess_region_violations=ref["region_violations"])
            except (OSError, ValueError, KeyError) as e:
                row["inprocess_error"] = f"{e}: {ref_err}"
            try:
                fl = json.loads(fl_json.read_text())
                f = fl["fleet"]
                row.update(fleet_arrived=sum(r["arrived"] for r in fl["robots"].values()),
                           fleet_region_violations=fl["region_violations"],
                           fleet_collisions=fl["collisions"],
                           fleet_wall_s=round(f["wall_time"], 2),
                           fleet_last_arrival_s=round(max(
                               (r["arrival_time"] or 0.0) for r in fl["robots"].values()), 2),
                           fleet_drivers=f["drivers"], fleet_timed_out=f["timed_out"],
                           fleet_dead=f["dead"])
                row["fleet_wall_over_inprocess_cli"] = round(fl_wall / ref_wall, 2)
                # in real time against simulated time: what the processes and drivers cost
                row["fleet_last_arrival_over_inprocess"] = round(
                    row["fleet_last_arrival_s"] / max(1e-9, row["inprocess_last_arrival_s"]), 3)
            except (OSError, ValueError, KeyError) as e:
                row["fleet_error"] = f"{e}: {fl_err}"
            res[name] = row
    return {"mixed": res}
def world(repeat: int, names: list[str]) -> dict:
    """The sim2d pymunk world as the fleet's world (``cpad fleet SCENARIO --procs``): wall
    time and realtime factor of the lockstep fleet over processes beside the in-process
    ``run_scenario`` (the baseline), and whether the discrete outcomes are equal."""
    import pathlib

    from sim2d.fleet import compare_outcomes, run_world_fleet
    from sim2d.runner import run_scenario
    from sim2d.scenario import load_scenario

    root = pathlib.Path(__file__).resolve().parents[1] / "examples"
    out = {}
    for name in names:
        scn = load_scenario(root / f"{name}.toml")
        ref_wall, fl_wall, fl_startup, equal = [], [], [], []
        for _ in range(repeat):
            t0 = time.perf_counter()
            ref = run_scenario(scn, seed=scn.seed, motion_structure=False).result
            ref_wall.append(time.perf_counter() - t0)
            res = run_world_fleet(scn, seed=scn.seed, procs=True, wall_timeout=300)
            fl_wall.append(res.parts["fleet"]["wall_time"])
            fl_startup.append(res.parts["fleet"]["startup_time"])
            equal.append(not compare_outcomes(res, ref, dt=scn.dt)
                         and not res.parts["fleet"]["timed_out"])
        sim = ref["sim_time"]
        out[name] = {"robots": len(scn.robots), "sim_time_s": sim,
                     "fleet_wall_s": statistics.median(fl_wall),
                     "fleet_startup_s": statistics.median(fl_startup),
                     "fleet_realtime_factor": sim / statistics.median(fl_wall),
                     "inprocess_wall_s": statistics.median(ref_wall),
                     "inprocess_realtime_factor": sim / statistics.median(ref_wall),
                     "equal_to_inprocess": all(equal)}
    return {"world": out}


def main() -> None:
    ap = argparse.ArgumentParser(
        description="Fleet over Zenoh on 127.0.0.1: grant latency of a free-running fleet "
                    "beside raw Zenoh round trips, 50 processes, mixed fleets of real drivers "
                    "against their emulators (see the module docstring for the definitions). "
                    "The last stdout line is one JSON object.")
    ap.add_argument("--quick", action="store_true",
                    help="free-running 20 vehicles for 15 s and the raw baseline only (< 2 min)")
    ap.add_argument("--free", type=int, default=20,
                    help="free-running vehicle processes, even (0: skip; default 20)")
    ap.add_argument("--free-wall", type=float, default=60.0,
                    help="[s] at most this long (the run ends when all arrived)")
    ap.add_argument("--many", type=int, default=50,
                    help="vehicle processes of the second free-running run (0: skip)")
    ap.add_argument("--many-wall", type=float, default=40.0)
    ap.add_argument("--rate", type=float, default=10.0, help="[Hz] vehicle reports")
    ap.add_argument("--nice", type=int, default=10, choices=range(0, 20), metavar="0..19",
                    help="also run the free-running fleet with the vehicle processes at this "
                         "niceness (as if on computers of their own; 0: not)")
    ap.add_argument("--mixed", default="intersection,fig9_corridor",
                    help="examples made mixed fleets of 5 (2 sim, 2 mavlink, 1 can-dbw); '' "
                         "to skip")
    ap.add_argument("--lockstep", action="store_true",
                    help="also the lockstep figures (single-grant round trip, decisions per "
                         "second, the sim2d world over processes)")
    ap.add_argument("--samples", type=int, default=400, help="lockstep: grant round trips")
    ap.add_argument("--repeat", type=int, default=3, help="lockstep: runs per figure")
    ap.add_argument("--sim-time", type=float, default=20.0, help="lockstep: [s] simulated")
    ap.add_argument("--world", default="intersection,four_way",
                    help="lockstep: scenarios for the sim2d-world fleet; '' to skip")
    ap.add_argument("--keep", metavar="DIR", help="copy the free-running runs' traces, node "
                    "logs and coordination to DIR/free, DIR/many")
    ap.add_argument("--scale", metavar="N[,N...]",
                    help="only the warehouse-sized runs (bench_fleet_scale.py): N robots at "
                         "--rate on --shards arbiter processes, one run per N; the last line's "
                         "JSON has a 'scale' list")
    ap.add_argument("--shards", type=int, default=1, help="--scale: arbiter shards")
    ap.add_argument("--scale-wall", type=float, default=25.0, help="--scale: [s] per run")
    ap.add_argument("--node", help=argparse.SUPPRESS)   # a process of the traced fleet
    ap.add_argument("--scale-node", help=argparse.SUPPRESS)   # a process of a scale run
    a = ap.parse_args()
    if a.node:
        node_main(json.loads(a.node))
        return
    if a.scale_node or a.scale:
        import bench_fleet_scale

        if a.scale_node:
            bench_fleet_scale.node_main(json.loads(a.scale_node))
            return
        try:
            sizes = [int(x) for x in a.scale.split(",")]
        except ValueError:
            ap.error(f"--scale: robots must be integers, got {a.scale!r}")
        if any(not 4 <= x <= cpad.limits.MAX_ROBOTS for x in sizes) or not 1 <= a.shards <= 64:
            ap.error(f"--scale: 4 to {cpad.limits.MAX_ROBOTS} robots, --shards 1 to 64")
        runs = []
        for n in sizes:
            r = bench_fleet_scale.run_scale(n, a.shards, wall=a.scale_wall, rate=a.rate)
            print("scale:", r, flush=True)
            runs.append(r)
        print(json.dumps({"command": " ".join(sys.argv[1:]), "scale": runs}))
        return
    if a.free % 2 or a.many % 2:
        ap.error("--free and --many must be even (a grid of two directions)")
    if a.quick:
        a.free_wall, a.many, a.mixed, a.lockstep = 15.0, 0, "", False
    out: dict = {"command": " ".join(sys.argv[1:]) or "(defaults)",
                 "load_1min_start": os.getloadavg()[0]}
    if a.free:
        fr = free_running(a.free, a.free_wall, a.rate, prefix="free", keep=a.keep)
        print("free-running:", fr, flush=True)
        out.update(fr)
        if a.nice:
            fn = free_running(a.free, a.free_wall, a.rate, prefix="free_nice", keep=a.keep,
                              nice=a.nice)
            print(f"free-running, vehicles at nice {a.nice}:", fn, flush=True)
            out.update(fn)
    if a.many:
        many = free_running(a.many, a.many_wall, a.rate, prefix="many", keep=a.keep)
        print(f"{a.many} processes:", many, flush=True)
        out.update(many)
    if a.mixed:
        mx = mixed(a.mixed.split(","))
        print("mixed:", mx, flush=True)
        out.update(mx)
    if a.lockstep:
        lat = [latency(a.samples) for _ in range(a.repeat)]
        out["lockstep"] = {k: statistics.median(x[k] for x in lat) for k in lat[0]}
        out["lockstep"].update(throughput(a.repeat, a.sim_time))
        if a.world:
            out["lockstep"].update(world(a.repeat, a.world.split(",")))
        print("lockstep:", out["lockstep"], flush=True)
    out["grant_p99_target_ms"] = 5.0
    out["load_1min_end"] = os.getloadavg()[0]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
