"""A free-running fleet of processes: the router in this process, the arbiter deciding on
its own timer and one ``cpad node vehicle --driver ...`` process per robot, each in its own
wall-clock time. This process only watches: it listens to every robot's published state and
checks, as the states arrive, that no two robots are ever inside one region (outside a
convoy; on the layout the arbiter persisted last, so obstacles added and replans count), that
no region is held by two robots' confirmed grants at once, and that a robot whose lease ran
out stays at or before its hold point. When nobody who has not arrived made progress for
``deadlock_timeout`` (wall clock) the run ends as a deadlock, saying who waits for whom and
who went silent. The nodes' counters (leases expired, retries, link losses, arbiter restarts
seen, driver re-engagements) come in their states: the outcome has the last known ones even
of a node that died. Faults are injected by killing, freezing, restarting or cutting nodes at
wall times or once a robot got so far.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from cpad.builder import Coordination
from cpad.executor import RegionMonitor
from cpad.fleet import FleetKeys, MessageError, decode
from cpad.fleet.messages import path_id
from cpad.outcome import Outcome, RobotOutcome
from cpad.types import RobotId

from .procs import Hub

__all__ = ["run_free_fleet", "run_scenario_free", "RobotDriver", "EMULATED"]

#: drivers that ``emulate`` runs against their public test doubles (sim2d.fleet.emulate)
EMULATED = ("mavlink", "can-dbw")

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RobotDriver:
    """How one robot's node opens its vehicle: ``vehicles.open(driver, **options)``, its frame
    at ``origin`` of the fleet's."""

    driver: str = "kinematic"
    options: Mapping[str, Any] = field(default_factory=dict)
    origin: tuple = (0.0, 0.0, 0.0)


class _Watch:
    """Every robot's latest reported state, checked as it arrives: the region monitor (on the
    current layout), no double grant, a robot whose lease ran out stays at or before its hold
    point, and who made progress when (for the stall detector, :meth:`stall`)."""

    def __init__(self, coord: Coordination, *, layout_file: Any = None, rate: float = 10.0,
                 deadlock_timeout: float | None = 30.0, hold_tolerance: float = 0.05):
        self.coord = coord
        self.regions = {r.id: r for r in coord.regions}
        self.s = {r: 0.0 for r in coord.paths}
        self.length = {r: p.length for r, p in coord.paths.items()}
        self.mode = {r: "idle" for r in coord.paths}
        self.monitor = RegionMonitor(coord)
        self.lock = threading.Lock()
        self.t0 = time.monotonic()
        self.ids = {str(r): r for r in coord.paths}
        self.arrival: dict[RobotId, float] = {}
        self.path = {r: path_id(p) for r, p in coord.paths.items()}
        self.replanned: set = set()   # robots whose path changed (a replan)
        self.layout_file = layout_file
        self._layout_stat: tuple | None = None
        self.layouts = 0              # layout changes taken (read from the arbiter's file)
        self.gap = 3.0 / rate         # [s] node time between two states: a gap beyond it
        self.deadlock_timeout = deadlock_timeout
        self.hold_tolerance = hold_tolerance
        self.last: dict[RobotId, dict] = {}         # the latest state of each robot
        self.heard: dict[RobotId, float] = {}       # [s] when its latest state arrived
        self.moved: dict[RobotId, float] = {}       # [s] when it last made progress
        self.counters: dict[RobotId, dict] = {r: {} for r in coord.paths}
        self._n = 0                                 # states read
        self._run: dict[tuple, list] = {}           # (robot, region) -> [first, last] state no.
        self.double_grants: list[dict] = []
        self.lease_violations: list[dict] = []
        # each robot's waiting at hold points, from its mission's own account in its states
        # (a restarted node counts from 0 again: what it had is kept in the base)
        self.waited: dict[RobotId, tuple[float, float]] = {r: (0.0, 0.0) for r in coord.paths}
        self.holds: dict[RobotId, tuple[int, int]] = {r: (0, 0) for r in coord.paths}
        self.held: dict[RobotId, list] = {r: [] for r in coord.paths}   # [t, section, why]

    def progress(self, robot: RobotId) -> float:
        return self.s[robot]

    def now(self) -> float:
        return time.monotonic() - self.t0

    # -- the layout -------------------------------------------------------------------------
    def reload(self) -> bool:
        """Take the arbiter's current layout (the file it persists after each change) if it
        changed; robots whose path changed stand at 0 on their new one (a replan starts where
        the robot stands). Call with the lock held."""
        from .node_cli import read_coordination

        f = self.layout_file
        try:
            st = f.stat() if f is not None else None
        except OSError:
            return False
        key = None if st is None else (st.st_mtime_ns, st.st_size, st.st_ino)
        if key is None or key == self._layout_stat:
            return False
        try:
            coord = read_coordination(str(f))
        except Exception as e:  # noqa: BLE001 - keep watching on the layout it has
            log.warning("watch: layout %s not read: %s", f, e)
            return False
        if set(coord.paths) != set(self.coord.paths):
            log.warning("watch: layout %s has other robots: ignored", f)
            return False
        self._layout_stat = key
        for r, p in coord.paths.items():
            pid = path_id(p)
            if pid != self.path[r]:
                self.path[r], self.length[r], self.s[r] = pid, p.length, 0.0
                self.replanned.add(r)
        self.coord = coord
        self.regions = {x.id: x for x in coord.regions}   # a new object: the monitor re-indexes
        self.monitor.coord = coord
        self.layouts += 1
        return True

    # -- states -----------------------------------------------------------------------------
    def got(self, key: str, payload: bytes) -> None:
        try:
            msg = decode(payload, "state")
        except MessageError as e:
            log.warning("watch: %s dropped: %s", key, e)
            return
        r = self.ids.get(msg["robot"])
        if r is None or key.rsplit("/", 1)[-1] != msg["robot"]:
            return
        with self.lock:
            now = self.now()
            if msg["path"] and msg["path"] != self.path[r]:
                self.reload()          # a replan: the arbiter wrote its layout before replying
            prev = self.last.get(r)
            gap = prev is None or not (0.0 <= msg["t"] - prev["t"] <= self.gap)
            self.last[r], self.heard[r] = msg, now
            if msg.get("counters"):
                self.counters[r] = msg["counters"]
            self.mode[r] = msg["mode"]
            self._holds(r, msg, now)
            on_path = not msg["path"] or msg["path"] == self.path[r]
            if on_path:
                s = min(max(msg["s"], 0.0), self.length[r])
                if s > self.s[r] + 1e-3 or not msg["started"] or msg["mode"] == "not_ready" \
                        or r not in self.moved:
                    self.moved[r] = now
                self.s[r] = max(self.s[r], s)
                self._check_grants(r, msg, gap, now)
                for sid, hold in msg["expired"]:
                    if msg["s"] > hold + self.hold_tolerance:
                        self.lease_violations.append({"t": round(now, 3), "robot": str(r),
                                                      "section": sid, "hold_s": hold,
                                                      "s": msg["s"]})
            if msg["mode"] == "arrived" and r not in self.arrival:
                self.arrival[r] = now
            self.monitor.observe(now, self)

    def _check_grants(self, r: RobotId, msg: dict, gap: bool, now: float) -> None:
        """No region held (a confirmed grant) by two robots at once, outside a convoy: in the
        order the states arrived, a robot's holding runs from the first state listing a region
        to the last one (a gap in its states ends it, so a lost message never joins two)."""
        self._n += 1
        held = set(msg["held_regions"])
        for k in [k for k in self._run if k[0] == r and (gap or k[1] not in held)]:
            del self._run[k]
        for rid in held:
            run = self._run.setdefault((r, rid), [self._n, self._n])
            run[1] = self._n
            reg = self.regions.get(rid)
            if reg is None or reg.obstacle or r not in (reg.a, reg.b) or self.coord.may_share(rid):
                continue
            other = self._run.get((reg.other(r), rid))
            if other is not None and other[1] >= run[0]:
                self.double_grants.append({"t": round(now, 3), "region": rid,
                                           "robots": sorted(map(str, (r, reg.other(r))))})

    # -- stalls -----------------------------------------------------------------------------
    def stall(self, dead: Sequence[str]) -> dict | None:
        """A deadlock (as ``sim2d.runner`` calls it: nobody who has not arrived made progress
        for ``deadlock_timeout``), with who waits for whom; None while somebody moves (or
        starts up: a robot not heard from yet is starting). Call with the lock held."""
        if self.deadlock_timeout is None:
            return None
        now = self.now()
        live = [r for r in self.coord.paths if str(r) not in dead and r not in self.arrival]
        if not live or any(r not in self.moved for r in live) or \
                any(now - self.moved[r] <= self.deadlock_timeout for r in live):
            return None
        waits, silent, parts = {}, {}, []
        for r in live:
            m = self.last[r]
            age = now - self.heard[r]
            inside = sorted(rid for rid, reg in self.regions.items()
                            if not reg.obstacle and r in (reg.a, reg.b)
                            and reg.interval(r).lo < self.s[r] < reg.interval(r).hi)
            if age > min(self.deadlock_timeout, max(1.0, 2 * self.gap)):
                silent[str(r)] = {"for_s": round(age, 2), "s": round(self.s[r], 3),
                                  "inside": inside}
                parts.append(f"{r} silent for {age:.1f} s at s={self.s[r]:.2f}"
                             + (f" inside region {', '.join(map(str, inside))}" if inside else ""))
            elif m["reason"]:
                waits[str(r)] = {"for": m["waiting_for"], "why": m["reason"],
                                 "s": round(self.s[r], 3)}
                parts.append(f"{r} waits for {m['waiting_for'] or '?'} ({m['reason']}) "
                             f"at s={self.s[r]:.2f}")
            else:
                parts.append(f"{r} stands ({m['mode']}{': ' + m['fault'] if m['fault'] else ''})"
                             f" at s={self.s[r]:.2f}")
        for r in dead:
            parts.append(f"{r} dead")
        return {"t": round(now, 3), "for_s": self.deadlock_timeout, "waits": waits,
                "silent": silent, "dead": list(dead), "summary": "; ".join(parts)}

    def _holds(self, r: RobotId, msg: dict, now: float) -> None:
        """Waiting time and hold stops from the robot's state (call with the lock held): a
        stop the node counted since its last state is a ``held`` entry at the watcher's time
        (the fleet's clock, as arrivals are); states lost in between lose only the entry."""
        (base, last), (hbase, hlast) = self.waited[r], self.holds[r]
        w, n = float(msg["waiting_time"]), int(msg["checkpoints_held"])
        if w + 1e-9 < last or n < hlast:   # its node restarted: its counts start again
            base, hbase, last, hlast = base + last, hbase + hlast, 0.0, 0
        if n > hlast and msg["last_hold"] is not None:
            sec, why = msg["last_hold"]
            self.held[r].append([round(now, 3), sec, why])
        self.waited[r], self.holds[r] = (base, w), (hbase, n)

    def waiting_time(self, r: RobotId) -> float:
        return sum(self.waited[r])

    def report(self) -> dict:
        """Each robot's latest state, counters and the totals (call with the lock held)."""
        now = self.now()
        last = {}
        for r in self.coord.paths:
            m = self.last.get(r)
            last[str(r)] = None if m is None else {
                "mode": m["mode"], "s": round(m["s"], 3), "fault": m["fault"],
                "reason": m["reason"], "age_s": round(now - self.heard[r], 3)}
        totals: dict[str, int] = {}
        for c in self.counters.values():
            for k, v in c.items():
                totals[k] = totals.get(k, 0) + int(v)
        return {"last": last, "counters": {str(r): dict(c) for r, c in self.counters.items()},
                "totals": totals}


def run_free_fleet(coord: Coordination, *, name: str = "fleet", drivers: Mapping[RobotId, RobotDriver] | None = None,
                   rate: float = 10.0, period: float = 0.05, lease: float = 1.0,
                   report_timeout: float = 1.0, start_delay: Mapping[RobotId, float] | None = None,
                   loss: float = 0.0, delay: float = 0.0, auth: bool = True,
                   kill: Mapping[RobotId, float] | None = None,
                   kill_at_s: Mapping[RobotId, float] | None = None,
                   restart_after_kill: float | None = None,
                   cut: Mapping[RobotId, tuple[float, float]] | None = None,
                   clock_offset: Mapping[RobotId, float] | None = None,
                   restart_arbiter: Sequence[float] = (), wall_timeout: float = 60.0,
                   fleet: str | None = None, seed: int = 0, setup: Any = None,
                   emulate: bool = False, world: tuple[str, Sequence[RobotId]] | None = None,
                   freeze_at_s: Mapping[RobotId, float] | None = None,
                   restart_arbiter_at_s: Mapping[RobotId, float] | None = None,
                   deadlock_timeout: float | None = 30.0,
                   watcher: str | None = None, dispatcher: str | None = None,
                   log_level: str = "WARNING", observe: Any = None) -> Outcome:
    """Run ``coord`` free-running, one process per robot (see the module docstring).

    ``observe(watch)``, where given, is called about 20 times a second with the launcher's
    watch of the nodes' states (``watch.lock``, ``watch.last``, ``watch.arrival``): the live view.

    ``kill``: robot -> wall time [s] its process is killed (SIGKILL); ``kill_at_s``: robot ->
    progress [m]: killed once it reported that far; ``restart_after_kill``: [s] the arbiter is
    restarted that long after the first kill; ``cut``: robot -> (at,
    for) [s] its link is cut; ``clock_offset``: robot -> [s] its clock is off by;
    ``restart_arbiter``: wall times [s] the arbiter is killed and started again (from the
    persisted layout). ``freeze_at_s``: robot -> progress [m]: its process is stopped
    (SIGSTOP) once it reported that far: alive, but silent and standing;
    ``restart_arbiter_at_s``: robot -> progress [m]: the arbiter is restarted once it reported
    that far. ``deadlock_timeout``:
    [s] of wall time in which nobody who has not arrived made progress: the run ends there
    with ``deadlock`` and the fleet part's ``stall`` says who waits for whom (None: never). ``world = (scenario file, robots)``: those robots are simulated in one world process
    (``cpad node world``, paced to wall time) instead of vehicle processes. ``emulate``:
    ``mavlink`` and ``can-dbw`` robots drive their public test
    doubles (:mod:`sim2d.fleet.emulate`). ``watcher``: a scenario file whose motion-structure loop
    runs in a watcher node (:mod:`sim2d.fleet.watcher`; if it dies the fleet goes on, and the
    ``fleet`` part says so). ``dispatcher``: a lifelong scenario file whose dispatcher runs in
    a ``cpad node dispatcher`` process: the run ends when it has run to its horizon (not when
    the robots arrive: their paths are the stand paths of :func:`cpad.dispatch.stand_paths`,
    and each leg the arbiter joins), and the outcome gains its ``tasks`` part. ``setup(hub)``
    runs once every node is up (tests inject there). Returns
    an :class:`~cpad.outcome.Outcome` (arrival times are wall times) whose ``fleet`` part says
    what happened.
    """
    drivers = {r: (drivers or {}).get(r, RobotDriver()) for r in coord.paths}
    start_delay = dict(start_delay or {})
    kill, cut, offsets = dict(kill or {}), dict(cut or {}), dict(clock_offset or {})
    kill_at_s = dict(kill_at_s or {})
    freeze_at_s = dict(freeze_at_s or {})
    restart_at_s = dict(restart_arbiter_at_s or {})
    frozen: list[str] = []
    stall = None
    restarts = sorted(restart_arbiter)
    fleet = fleet or f"free{os.getpid()}x{secrets.token_hex(3)}"
    hub = Hub(coord, {"robots": {}}, procs=True, fleet=fleet, loss=loss, delay=delay,
              duplicate=0.0, seed=seed, auth=auth, report_timeout=report_timeout, lease=lease,
              log_level=log_level, start=False)
    watch = _Watch(coord, layout_file=hub.dir / "layout.json", rate=rate,
                   deadlock_timeout=deadlock_timeout)
    dead: list[str] = []
    in_world: set = set()
    timed_out = False
    watcher_died = None
    t_start = time.monotonic()
    try:
        sub = hub.base.subscribe(f"{FleetKeys(fleet).root}/state/*", watch.got)
        persist = hub.dir / "layout.json"

        def arbiter() -> None:
            # a first start waits for every node to come up; a restart only for a report
            wait = wall_timeout if hub.arbiter_restarts == 0 else 3 * report_timeout
            stats = hub.dir / f"arbiter-stats-{hub.arbiter_restarts}.json"
            hub.spawn("arbiter", ["arbiter", "--period", repr(period), "--persist", str(persist),
                                  "--stats", str(stats),
                                  "--recover-timeout", repr(wait),
                                  "--report-timeout", repr(report_timeout), "--lease", repr(lease)],
                      "arbiter", seed + 1000 + hub.arbiter_restarts)

        in_world = {str(r) for r in (world[1] if world else ())}
        if watcher:      # first: it listens from the world's first step on
            hub.spawn("watcher", ["watcher", "--watch", "--scenario", str(watcher), "--result",
                                  str(hub.dir / "watcher.json")]
                      + (["--via-world"] if in_world else []), "watcher", seed + 2000)
        arbiter()
        tasks_file = hub.dir / "tasks.json"
        if dispatcher:
            hub.spawn("dispatcher", ["dispatcher", "--scenario", str(dispatcher), "--result",
                                     str(tasks_file)], "dispatcher", seed + 3000)
        result = hub.dir / "world.json"
        if in_world:
            hub.spawn("world", ["world", "--scenario", str(world[0]), "--robots",
                                ",".join(sorted(in_world)), "--rate", repr(rate),
                                "--start-delay", "1.0", "--result", str(result)]
                      + (["--credentials", str(hub.dir)] if auth else [])
                      + (["--watcher", "watcher"] if watcher else []), None, seed)
        for k, r in enumerate(coord.paths):
            if str(r) in in_world:
                continue
            d = drivers[r]
            args = ["vehicle", "--robot", str(r), "--driver", d.driver, "--rate", repr(rate),
                    "--origin", ",".join(map(repr, d.origin)),
                    "--start-delay", repr(float(start_delay.get(r, 0.0)) + 1.0),
                    "--clock-offset", repr(float(offsets.get(r, 0.0)))]
            for ok, ov in d.options.items():
                args += ["--option", f"{ok}={json.dumps(ov)}"]
            if emulate and d.driver in EMULATED:
                args.append("--emulate")
            if r in cut:
                args += ["--cut", f"{cut[r][0]!r},{cut[r][1]!r}"]
            hub.spawn(f"vehicle-{r}", args, str(r), seed + 1 + k)
        if setup is not None:
            setup(hub)
        deadline = t_start + wall_timeout
        while True:
            now = time.monotonic() - t_start
            with watch.lock:
                due = [r for r, sk in kill_at_s.items() if watch.s[r] >= sk]
                freeze = [r for r, sk in freeze_at_s.items() if watch.s[r] >= sk]
                for r in [r for r, sk in restart_at_s.items() if watch.s[r] >= sk]:
                    restarts.insert(0, now)
                    del restart_at_s[r]
            for r in due:
                kill[r] = now
                del kill_at_s[r]
            for r in freeze:
                p = hub.procs_by_name.get(f"vehicle-{r}")
                if p is not None and p.poll() is None:
                    p.send_signal(signal.SIGSTOP)
                    frozen.append(str(r))
                del freeze_at_s[r]
            for r, tk in list(kill.items()):
                if now >= tk:
                    hub.kill(f"vehicle-{r}")
                    dead.append(str(r))
                    del kill[r]
                    if restart_after_kill is not None and len(dead) == 1:
                        restarts.append(now + restart_after_kill)
            while restarts and now >= restarts[0]:
                restarts.pop(0)
                hub.kill("arbiter")
                hub.arbiter_restarts += 1
                arbiter()
            w = hub.procs_by_name.get("watcher")
            if w is not None and w.poll() is not None and watcher_died is None:
                watcher_died = round(now, 3)
                log.warning("the watcher exited with %s at %.1f s: no more learned "
                            "checkpoints; the fleet goes on", w.returncode, now)
            for n, p in hub.procs_by_name.items():
                if p.poll() not in (None, -9) and n.removeprefix("vehicle-") not in dead \
                        and n != "watcher" \
                        and not (n == "dispatcher" and p.returncode == 0):
                    # the fleet goes on without its watcher; a dispatcher ends at its horizon
                    raise RuntimeError(f"{n} exited with {p.returncode}")
            if dispatcher and hub.procs_by_name["dispatcher"].poll() == 0:
                break
            with watch.lock:
                watch.reload()
                live = [r for r in coord.paths if str(r) not in dead]
                if all(r in watch.arrival for r in live) and not kill and not kill_at_s \
                        and not dispatcher:
                    break
                stall = watch.stall(dead)
            if stall is not None:
                log.warning("free-running fleet %s: deadlock: %s", name, stall["summary"])
                break
            if time.monotonic() > deadline:
                timed_out = True
                break
            if observe is not None:
                observe(watch)
            time.sleep(0.05)
        sub.close()
    except Exception as e:
        raise RuntimeError(f"free-running fleet failed: {e}\n{hub.logs()}") from e
    finally:
        for r in frozen:
            hub.kill(f"vehicle-{r}")       # SIGKILL ends a stopped process too
        hub.close(keep=True)
    wall = time.monotonic() - t_start
    contacts, replans, events = [], {}, []
    try:
        if world and in_world:
            res = json.loads(result.read_text())
            contacts, replans, events = res["contacts"], res["replans"], res["events"]
    except (OSError, ValueError, KeyError) as e:
        log.warning("no world result: %s", e)
    arbiter_stats = []
    for f in sorted(hub.dir.glob("arbiter-stats-*.json")):
        try:
            st = json.loads(f.read_text())
            lat = sorted(st.pop("confirm_latency_s"))
            st["grants_confirmed"] = len(lat)
            for q in (50, 99):
                st[f"confirm_latency_p{q}_ms"] = \
                    round(1e3 * lat[min(len(lat) - 1, int(q / 100 * len(lat)))], 3) if lat else None
            arbiter_stats.append(st)
        except (OSError, ValueError) as e:
            log.warning("no arbiter stats in %s: %s", f.name, e)
    watched = _watcher_part(hub, watcher_died) if watcher else None
    tasks = None
    if dispatcher:
        try:
            tasks = json.loads(tasks_file.read_text())
        except (OSError, ValueError) as e:
            log.warning("no tasks from the dispatcher node: %s", e)
            tasks = {"finished": 0, "tasks": [], "error": f"no result from the dispatcher: {e}"}
        if (tasks.get("node") or {}).get("deadlock") is not None and stall is None:
            stall = {"t": tasks["node"]["deadlock"], "summary": "the dispatcher's robots on "
                     "legs made no progress (its deadlock rule)"}
    hub.cleanup()
    robots = {str(r): RobotOutcome(r in watch.arrival, watch.arrival.get(r),
                                   waiting_time=watch.waiting_time(r),
                                   replans=int(replans.get(str(r), 0)),
                                   checkpoints_held=sum(watch.holds[r])) for r in coord.paths}
    emulated = sorted(str(r) for r in coord.paths if emulate and str(r) not in in_world
                      and drivers[r].driver in EMULATED)
    mon = watch.monitor
    kinds = ("robot-robot", "robot-obstacle", "robot-person")
    with watch.lock:
        nodes = watch.report()
    return Outcome(name, seed=seed, sim_time=wall, robots=robots, collisions=len(contacts),
                   collisions_by_kind={k: sum(c["kind"] == k for c in contacts) for k in kinds},
                   deadlock=stall is not None, entries={str(k): [str(x) for x in v]
                                                        for k, v in sorted(mon.entries.items())},
                   region_violations=mon.violations, events=events,
                   held={str(r): list(v) for r, v in watch.held.items()},
                   problems=[p.to_dict() for p in coord.problems],
                   parts={"fleet": {"mode": "free-running", "dead": dead, "frozen": frozen,
                                    "timed_out": timed_out, "stall": stall,
                                    "wall_time": wall, "arbiter_restarts": hub.arbiter_restarts,
                                    "contacts": contacts, "arbiter": arbiter_stats,
                                    "drivers": {str(r): ("sim" if str(r) in in_world else
                                                         drivers[r].driver) for r in coord.paths},
                                    # robots that drove their driver's test double, not a vehicle
                                    "emulated": emulated,
                                    "final_s": {str(r): round(s, 3) for r, s in watch.s.items()},
                                    "replanned": sorted(map(str, watch.replanned)),
                                    "layouts": watch.layouts,
                                    "double_grants": watch.double_grants,
                                    "lease_violations": watch.lease_violations,
                                    # as a lockstep run's fleet part names them (totals)
                                    "leases_expired": nodes["totals"].get("leases_expired", 0),
                                    "retries": nodes["totals"].get("retries", 0),
                                    "counters": nodes["counters"], "totals": nodes["totals"],
                                    "last": nodes["last"],
                                    "modes": {str(r): m for r, m in watch.mode.items()},
                                    **({"watcher": watched} if watched else {})},
                          **({"tasks": tasks} if tasks is not None else {})})


def _watcher_part(hub: Hub, died: float | None) -> dict:
    """The watcher node's summary; ``died``: the wall time [s] it exited during the run."""
    p = hub.procs_by_name.get("watcher")
    try:
        part = json.loads((hub.dir / "watcher.json").read_text())
    except (OSError, ValueError):
        part = {}
    part.update(alive=died is None, died_at=died, exit=None if p is None else p.returncode)
    return part


def run_scenario_free(scenario: Any, *, seed: int | None = None, emulate: bool = True,
                      wall_timeout: float | None = None, **kw: Any) -> Outcome:
    """``cpad fleet SCENARIO --procs --realtime``: the scenario free-running, each robot with
    the driver the scenario names: ``sim`` robots in one world process paced to wall time,
    the others in a vehicle process each (``emulate``: against their test doubles)."""
    from ..runner import build_coordination
    from ..scenario import Scenario, load_scenario

    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if scn.policy not in (None, "cpad"):
        raise ValueError(f"{scn.name}: policy {scn.policy!r}: only 'cpad' runs as a fleet")
    if scn.lifelong:
        return _run_lifelong_free(scn, seed=seed, emulate=emulate, wall_timeout=wall_timeout,
                                  **kw)
    coord = build_coordination(scn)
    drivers = {r.id: RobotDriver(r.driver, dict(r.driver_options)) for r in scn.robots}
    sim = [r.id for r in scn.robots if r.driver == "sim"]
    ms = scn.motion_structure
    # the loop in a watcher node; replans need the robots' controllers: in the world process
    watcher = str(scn.path) if ms.get("enabled") and ms.get("max_replans") == 0 else None
    return run_free_fleet(coord, name=scn.name, drivers=drivers, world=(str(scn.path), sim),
                          watcher=watcher,
                          start_delay={r.id: r.start_delay for r in scn.robots if r.driver != "sim"},
                          seed=scn.seed if seed is None else int(seed), emulate=emulate,
                          wall_timeout=wall_timeout or scn.duration + 30.0,
                          **{"deadlock_timeout": scn.deadlock_timeout, **kw})


def _run_lifelong_free(scn: Any, *, seed: int | None, emulate: bool,
                       wall_timeout: float | None, **kw: Any) -> Outcome:
    """A lifelong scenario free-running: the robots parked at their starts, a dispatcher node
    (``cpad node dispatcher``) handing them legs through the arbiter to the horizon. Every
    robot runs in a vehicle process (``sim`` robots as kinematic vehicles: the world process
    does not follow joined paths yet)."""
    from ..lifelong import make_dispatcher
    from .dispatch_cli import lifelong_coordination

    if scn.path is None:
        raise ValueError(f"{scn.name}: a lifelong fleet run needs the scenario's file")
    coord = lifelong_coordination(scn, make_dispatcher(scn, seed=seed))
    drivers = {r.id: RobotDriver("kinematic" if r.driver == "sim" else r.driver,
                                 {} if r.driver == "sim" else dict(r.driver_options))
               for r in scn.robots}
    horizon = float(scn.dispatch.get("horizon", 600.0))
    out = run_free_fleet(coord, name=scn.name, drivers=drivers, dispatcher=str(scn.path),
                         seed=scn.seed if seed is None else int(seed), emulate=emulate,
                         wall_timeout=wall_timeout or horizon + 30.0,
                         **{"deadlock_timeout": None, **kw})
    tasks = out.parts.get("tasks") or {}
    stranded = {str(x["robot"]) for x in (tasks.get("energy") or {}).get("stranded", ())}
    for r, ro in out.robots.items():   # no final goal: arrived unless it ran out of energy
        ro.arrived = r not in stranded
    return out
