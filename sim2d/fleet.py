"""``cpad fleet SCENARIO --procs``: the CPAD runtime as a fleet of processes over Zenoh.

This process is the Zenoh router (user/password authentication and an access-control list)
and the world clock; there is one arbiter process and one process per vehicle, all on
127.0.0.1. Two worlds:

* **the sim2d pymunk world** (the default for a scenario TOML, :func:`run_world_fleet`): this
  process owns ``sim2d.world.World`` and steps it in lockstep, mirroring
  :class:`sim2d.runner.Run`. Each step it sends every vehicle process its vehicle's status;
  the vehicle's mission controller (:class:`cpad.fleet.RemoteController` over a
  :class:`cpad.fleet.VehicleProxy`) starts after its start delay, reports to the arbiter and,
  once the arbiter decided (with the people's states on the virtual paths, sent with the
  decide call), answers with its commands (follow / hold / resume / emergency stop), which
  this process applies to the real ``SimVehicle`` before ``world.step()``. The discrete
  outcomes (entries per region, holds, arrivals) equal
  ``run_scenario(scn, seed=..., motion_structure=False)``;
* **kinematic vehicles** (``--kinematic``, :func:`run_fleet`): each vehicle process moves its
  own :class:`cpad.kinematic.KinematicVehicle`; the outcomes equal
  :class:`cpad.executor.Executor` on the same coordination and seed.

Lost, delayed or duplicated messages are retried until answered, so in lockstep they cost
wall time only.

>>> from sim2d.fleet import run_world_fleet, compare_outcomes          # doctest: +SKIP
>>> res = run_world_fleet("examples/intersection.toml", loss=0.2)     # doctest: +SKIP
>>> res["region_violations"], res["collisions"]                        # doctest: +SKIP
(0, 0)
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import pathlib
import secrets
import socket
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from cpad.builder import Coordination
from cpad.executor import Contact, Executor, RegionMonitor, RunResult
from cpad.fleet import (ArbiterService, FleetKeys, LossyTransport, MessageError, VehicleNode,
                        apply_command, decode, encode, encode_obstacles, fleet_access_control,
                        status_to_dict)
from cpad.transport import InProcessTransport
from cpad.types import RobotId

__all__ = ["run_fleet", "FleetResult", "discrete_outcome", "main", "free_port",
           "run_world_fleet", "world_outcome", "compare_outcomes"]

log = logging.getLogger(__name__)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class FleetResult(RunResult):
    """The outcome of a fleet run: :class:`cpad.executor.RunResult`'s fields, plus what the
    network did."""

    dead: list = field(default_factory=list)          # vehicle processes that died or were killed
    steps: int = 0
    wall_time: float = 0.0                            # [s] of the run, after startup
    startup_time: float = 0.0                         # [s] until every node answered
    retries: int = 0                                   # clock requests repeated
    arbiter_restarts: int = 0
    timed_out: bool = False                            # the wall-clock budget ran out


def discrete_outcome(res: Any) -> dict:
    """What must be equal between a fleet run and an in-process run: entries per region,
    the arbiter's events, arrivals (rounded), holds and the final time."""
    return {
        "entries": {int(k): list(v) for k, v in res.entries.items()},
        "events": [dict(e) for e in res.events],
        "arrived": dict(res.arrived),
        "arrival_time": {r: None if t is None else round(t, 6) for r, t in res.arrival_time.items()},
        "checkpoints_held": dict(res.checkpoints_held),
        "waiting_time": {r: round(w, 3) for r, w in res.waiting_time.items()},
        "sim_time": round(res.sim_time, 6),
        "collisions": res.collisions,
        "region_violations": res.region_violations,
    }


# ---------------------------------------------------------------------------------------------
# nodes: in this process or as processes
# ---------------------------------------------------------------------------------------------

class _Hub:
    """The transport of the clock, and the nodes it started."""

    def __init__(self, coord: Coordination, plan: dict, *, procs: bool, fleet: str,
                 loss: float, delay: float, duplicate: float, seed: int, auth: bool,
                 report_timeout: float, lease: float, log_level: str):
        self.coord, self.plan, self.procs, self.fleet = coord, plan, procs, fleet
        self.fault = dict(loss=loss, delay=delay, duplicate=duplicate)
        self.seed, self.auth = seed, auth
        self.report_timeout, self.lease, self.log_level = report_timeout, lease, log_level
        self.robots = list(coord.paths)
        self.procs_by_name: dict[str, subprocess.Popen] = {}
        self.arbiter_restarts = 0
        self._tmp = tempfile.TemporaryDirectory(prefix="cpad-fleet-")
        self.dir = pathlib.Path(self._tmp.name)
        self._inproc: dict[str, Any] = {}
        if procs:
            self._start_router()
            for r in self.robots:
                self.start_vehicle(r)
            self.start_arbiter()
        else:
            self.base = InProcessTransport()
            self.transport = self._lossy(self.base, seed)
            for k, r in enumerate(self.robots):
                self._inproc[f"vehicle-{r}"] = VehicleNode(
                    r, coord, self._lossy(self.base, seed + 1 + k), fleet=fleet, **self._vkw(r))
            self.start_arbiter()

    def _vkw(self, r: RobotId) -> dict:
        rp = self.plan["robots"][str(r)]
        return dict(dt=self.plan["dt"], cruise=rp["cruise"], delay=rp["delay"],
                    pauses=rp["pauses"], accel=self.plan["accel"], decel=self.plan["decel"],
                    timeout=self.plan["timeout"], attempts=self.plan["attempts"],
                    proxy=self.plan.get("proxy", False))

    def _lossy(self, tr: Any, seed: int) -> Any:
        if any(self.fault.values()):
            return LossyTransport(tr, seed=seed, **self.fault)
        return tr

    # -- processes -------------------------------------------------------------------------
    def _start_router(self) -> None:
        from cpad.zenoh_transport import ZenohTransport, zenoh_config

        self.coord_file = self.dir / "coord.json"
        self.coord_file.write_text(self.coord.to_json())
        self.plan_file = self.dir / "plan.json"
        self.plan_file.write_text(json.dumps(self.plan))
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.passwords = {u: secrets.token_hex(12)
                          for u in [*map(str, self.robots), "arbiter", "clock"]}
        kw: dict[str, Any] = {}
        if self.auth:
            creds = self.dir / "credentials.txt"
            creds.write_text("".join(f"{u}:{p}\n" for u, p in self.passwords.items()))
            os.chmod(creds, 0o600)
            for u, p in self.passwords.items():
                pf = self.dir / f"{u}.pw"
                pf.write_text(p)
                os.chmod(pf, 0o600)
            kw = dict(user="router", password=secrets.token_hex(12), dictionary_file=creds,
                      access_control=fleet_access_control(self.robots, fleet=self.fleet))
        self.base = ZenohTransport(zenoh_config(mode="router", listen=[self.endpoint], **kw))
        self.transport = self._lossy(self.base, self.seed)

    def _spawn(self, name: str, args: list[str], user: str, seed: int) -> None:
        cmd = [sys.executable, "-m", "cpad.fleet", *args, "--coord", str(self.coord_file),
               "--connect", self.endpoint, "--fleet", self.fleet, "--seed", str(seed),
               "--log", self.log_level]
        if self.auth:
            cmd += ["--user", user, "--password-file", str(self.dir / f"{user}.pw")]
        for k, v in self.fault.items():
            if v:
                cmd += [f"--{k}", repr(v)]
        err = open(self.dir / f"{name}.log", "ab")
        self.procs_by_name[name] = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
        err.close()

    def start_vehicle(self, r: RobotId) -> None:
        k = self.robots.index(r)
        self._spawn(f"vehicle-{r}", ["vehicle", "--robot", str(r), "--plan", str(self.plan_file)],
                    str(r), self.seed + 1 + k)

    def start_arbiter(self) -> None:
        if self.procs:
            self._spawn("arbiter", ["arbiter", "--report-timeout", repr(self.report_timeout),
                                    "--lease", repr(self.lease)], "arbiter",
                        self.seed + 1000 + self.arbiter_restarts)
        else:
            self._inproc["arbiter"] = ArbiterService(
                self.coord, self._lossy(self.base, self.seed + 1000 + self.arbiter_restarts),
                fleet=self.fleet, report_timeout=self.report_timeout, lease=self.lease,
                epoch=f"inproc-{self.arbiter_restarts}")

    def kill(self, name: str) -> None:
        """Kill a node abruptly (SIGKILL for a process; in process: it stops answering)."""
        if self.procs:
            p = self.procs_by_name.get(name)
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=5)
        else:
            node = self._inproc.pop(name, None)
            if node is not None:
                node.close()

    def restart_arbiter(self) -> None:
        self.kill("arbiter")
        self.arbiter_restarts += 1
        self.start_arbiter()

    def alive(self, name: str) -> bool:
        if self.procs:
            p = self.procs_by_name.get(name)
            return p is not None and p.poll() is None
        return name in self._inproc

    def logs(self) -> str:
        out = []
        for f in sorted(self.dir.glob("*.log")):
            txt = f.read_text(errors="replace").strip()
            if txt:
                out.append(f"--- {f.name}\n{txt[-3000:]}")
        return "\n".join(out)

    def close(self) -> None:
        for name, p in self.procs_by_name.items():
            if p.poll() is None:
                p.terminate()
        for p in self.procs_by_name.values():
            try:
                p.wait(timeout=3)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=3)
        for node in self._inproc.values():
            node.close()
        self._inproc.clear()
        try:
            self.base.close()
        finally:
            self._tmp.cleanup()


# ---------------------------------------------------------------------------------------------
# the lockstep clock
# ---------------------------------------------------------------------------------------------

def _plan(ex: Executor, *, timeout: float, attempts: int, accel: float, decel: float) -> dict:
    return {"dt": ex.dt, "accel": accel, "decel": decel, "timeout": timeout, "attempts": attempts,
            "robots": {str(r): {"cruise": ex.cruise[r], "delay": ex.delay[r],
                                "pauses": [list(p) for p in ex.pauses[r]]} for r in ex.robots}}


def run_fleet(coord: Coordination, *, seed: int = 0, dt: float = 0.1, procs: bool = True,
              loss: float = 0.0, delay: float = 0.0, duplicate: float = 0.0,
              kill: Mapping[RobotId, float] | None = None,
              restart_arbiter: Sequence[float] = (), auth: bool = True,
              fleet: str | None = None, t_max: float | None = None, wall_timeout: float = 120.0,
              vehicle_timeout: float = 3.0, arbiter_timeout: float = 30.0,
              report_timeout: float | None = None, lease: float = 2.0,
              request_timeout: float = 0.25, attempts: int = 5, accel: float = 1.0,
              decel: float = 2.0, log_level: str = "WARNING", **executor_kw: Any) -> FleetResult:
    """Run ``coord`` as a fleet in lockstep; see the module docstring.

    Parameters
    ----------
    coord : the coordination; cruise speeds, start delays and pauses are drawn exactly as
        ``Executor(coord, seed=seed, dt=dt, **executor_kw)`` draws them
    procs : one OS process per vehicle and for the arbiter, over Zenoh on 127.0.0.1 (False:
        the same nodes in this process over :class:`~cpad.transport.InProcessTransport`)
    loss, delay, duplicate : injected faults on every node's requests (see
        :class:`~cpad.fleet.LossyTransport`)
    kill : robot -> sim time [s] at which its vehicle process is killed (SIGKILL)
    restart_arbiter : sim times [s] at which the arbiter process is killed and started again
    auth : user/password authentication and the access-control list on the router
    wall_timeout : [s] the run stops (``timed_out``) after this much wall-clock time
    vehicle_timeout : [s] wall time a vehicle may not answer before it counts as dead
    report_timeout : [s] sim time after which the arbiter fails a silent robot (default 5 dt)
    """
    ex = Executor(coord, seed=seed, dt=dt, accel=accel, decel=decel, **executor_kw)
    plan = _plan(ex, timeout=request_timeout, attempts=attempts, accel=accel, decel=decel)
    fleet = fleet or f"run{os.getpid()}x{secrets.token_hex(3)}"
    report_timeout = 5 * dt if report_timeout is None else report_timeout
    t_max = ex.bound() * 1.5 if t_max is None else t_max
    kill = dict(kill or {})
    restarts = sorted(restart_arbiter)
    hub = _Hub(coord, plan, procs=procs, fleet=fleet, loss=loss, delay=delay,
               duplicate=duplicate, seed=seed, auth=auth, report_timeout=report_timeout,
               lease=lease, log_level=log_level)
    try:
        return _Clock(hub, ex, dt, t_max, wall_timeout, vehicle_timeout, arbiter_timeout,
                      request_timeout, kill, restarts).run()
    except Exception as e:
        raise RuntimeError(f"fleet run failed: {e}\n{hub.logs()}") from e
    finally:
        hub.close()


class _Clock:
    def __init__(self, hub: _Hub, ex: Executor, dt: float, t_max: float, wall_timeout: float,
                 vehicle_timeout: float, arbiter_timeout: float, request_timeout: float,
                 kill: dict, restarts: list):
        self.hub, self.ex, self.dt, self.t_max = hub, ex, dt, t_max
        self.coord = hub.coord
        self.keys = FleetKeys(hub.fleet)
        self.robots = hub.robots
        self.wall_deadline = time.monotonic() + wall_timeout
        self.vehicle_timeout, self.arbiter_timeout = vehicle_timeout, arbiter_timeout
        self.request_timeout = request_timeout
        self.kill, self.restarts = kill, restarts
        self.dead: list = []
        self.retries = 0
        self.status: dict[RobotId, dict] = {}
        self.pool = ThreadPoolExecutor(max_workers=min(32, max(2, len(self.robots))))
        self._radius = np.array([self.coord.footprints[r].radius for r in self.robots])

    def _inject_faults(self, t: float) -> None:
        """Kill the vehicles and restart the arbiter whose scheduled times have come."""
        for r, tk in list(self.kill.items()):
            if t >= tk:
                self.hub.kill(f"vehicle-{r}")
                del self.kill[r]
        while self.restarts and t >= self.restarts[0]:
            self.restarts.pop(0)
            self.hub.restart_arbiter()

    # -- requests --------------------------------------------------------------------------
    def _ask(self, key: str, payload: bytes) -> bytes | None:
        try:
            return self.hub.transport.request(key, payload, timeout=self.request_timeout)
        except (TimeoutError, RuntimeError) as e:
            log.debug("clock: %s: %s", key, e)
            return None

    def _wait_ready(self) -> None:
        """Until the arbiter and every vehicle answer (processes take a moment to start)."""
        deadline = time.monotonic() + 60.0
        pending = set(self.robots)
        ping = encode("tick", step=-1, t=0.0, phase="ping")
        while time.monotonic() < deadline:
            for r in list(pending):
                if self._ask(self.keys.tick(r), ping) is not None:
                    pending.discard(r)
            arb = self._ask(self.keys.control, encode("status"))
            if not pending and arb is not None:
                return
            for name, p in self.hub.procs_by_name.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{name} exited with {p.returncode} while starting")
            time.sleep(0.05)
        raise TimeoutError(f"fleet nodes not answering after 60 s: {sorted(map(str, pending))}")

    def _phase(self, step: int, t: float, phase: str,
               payloads: Mapping[RobotId, bytes] | None = None) -> dict[RobotId, dict]:
        """Tick every live vehicle (those of ``payloads``, each with its own tick, when given)
        until each answered ok; vehicles silent for ``vehicle_timeout`` are dead. Returns the
        not-ok answers that name a stale decision."""
        payload: Any = encode("tick", step=step, t=t, phase=phase) if payloads is None \
            else payloads
        todo = [r for r in (self.robots if payloads is None else payloads)
                if r not in self.dead]
        started = time.monotonic()
        last_ok = {r: started for r in todo}
        stale: dict[RobotId, dict] = {}
        first = True
        while todo:
            if time.monotonic() > self.wall_deadline:
                raise _WallTimeout()
            if not first:
                self.retries += len(todo)
            first = False
            answers = self._tick_all(todo, payload, first)
            nxt = []
            for r, raw in answers:
                msg = None
                if raw is not None:
                    try:
                        msg = decode(raw, "vstatus")
                    except MessageError as e:
                        log.warning("clock: bad answer from %s dropped: %s", r, e)
                if msg is not None and msg["step"] == step and msg["phase"] == phase:
                    last_ok[r] = time.monotonic()
                    self.status[r] = msg
                    if msg["ok"]:
                        self._on_ok(r, msg)
                        continue
                    if phase == "apply" and msg.get("why", "").startswith("decision of step"):
                        stale[r] = msg
                        continue
                # No answer, or the vehicle could not reach the arbiter.
                limit = self.arbiter_timeout if msg is not None else self.vehicle_timeout
                name = f"vehicle-{r}"
                if not self.hub.alive(name) or time.monotonic() - last_ok[r] > limit:
                    log.warning("clock: vehicle %s is dead (step %d)", r, step)
                    self.dead.append(r)
                    self._on_dead(r)
                    continue
                nxt.append(r)
            todo = nxt
        return stale

    def _on_ok(self, r: RobotId, msg: dict) -> None:
        """A vehicle's first ok answer of a step and phase (the world applies its commands)."""

    def _on_dead(self, r: RobotId) -> None:
        """A vehicle was declared dead."""

    def _tick_all(self, todo: list, payload: bytes | Mapping[RobotId, bytes],
                  first: bool) -> list[tuple]:
        """One wildcard query reaching every vehicle when the transport can (Zenoh) and all get
        the same tick, else one request per vehicle on a thread pool; missing answers come back
        as None."""
        tr = self.hub.transport
        if not isinstance(payload, bytes):
            return list(self.pool.map(lambda r: (r, self._ask(self.keys.tick(r), payload[r])),
                                      todo))
        if first and hasattr(tr, "request_all"):
            by_key = {self.keys.tick(r): r for r in todo}
            got: dict = {}
            try:
                for key, raw in tr.request_all(f"{self.keys.root}/vehicle/*/tick", payload,
                                               timeout=self.request_timeout):
                    if key in by_key:
                        got[by_key[key]] = raw
            except (TimeoutError, RuntimeError) as e:
                log.debug("clock: wildcard tick: %s", e)
            return [(r, got.get(r)) for r in todo]
        return list(self.pool.map(lambda r: (r, self._ask(self.keys.tick(r), payload)), todo))

    def _decide(self, step: int, t: float, obstacles: dict | None = None) -> list[dict]:
        extra = {} if obstacles is None else {"obstacles": obstacles}
        payload = encode("decide", step=step, t=t, **extra)
        t0 = time.monotonic()
        while True:
            if time.monotonic() > self.wall_deadline:
                raise _WallTimeout()
            raw = self._ask(self.keys.control, payload)
            if raw is not None:
                try:
                    msg = decode(raw, "decided")
                    if msg["step"] == step:
                        return msg["events"]
                except MessageError as e:
                    log.warning("clock: bad decision reply dropped: %s", e)
            self.retries += 1
            if time.monotonic() - t0 > self.arbiter_timeout:
                raise TimeoutError(f"the arbiter did not decide step {step} within "
                                   f"{self.arbiter_timeout} s")

    # -- the loop (mirrors cpad.executor.Executor.run) --------------------------------------
    def run(self) -> FleetResult:
        wall0 = time.monotonic()
        self._wait_ready()
        self.startup_time = time.monotonic() - wall0
        wall0 = time.monotonic()
        coord, dt, robots, n = self.coord, self.dt, self.robots, len(self.robots)
        events: list[dict] = []
        contacts: list[Contact] = []
        touching: set = set()
        violations: list[tuple] = []
        entries: dict[int, list] = {}
        occupancy: dict[int, list] = {}
        inside_prev: dict[int, set] = {}
        min_clear = math.inf
        last_progress_t = 0.0
        last_s = {r: 0.0 for r in robots}
        deadlock = timed_out = False
        t, step = 0.0, 0
        try:
            while t <= self.t_max:
                self._inject_faults(t)
                self._phase(step, t, "report")
                while True:
                    step_events = self._decide(step, t)
                    stale = self._phase(step, t, "apply")
                    if not stale:
                        break
                    log.info("clock: arbiter lost step %d; deciding again", step)
                events.extend(step_events)
                st = self.status
                pos = np.array([[st[r]["x"], st[r]["y"]] for r in robots])
                if n > 1:
                    d = np.hypot(pos[:, None, 0] - pos[None, :, 0], pos[:, None, 1] - pos[None, :, 1])
                    gap = d - self._radius[:, None] - self._radius[None, :]
                    iu = np.triu_indices(n, 1)
                    g = gap[iu]
                    min_clear = min(min_clear, float(g.min()))
                    pairs = {(int(iu[0][k]), int(iu[1][k])) for k in np.flatnonzero(g < -1e-9)}
                    for a, b in pairs - touching:
                        contacts.append(Contact(t, robots[a], robots[b],
                                                float(np.hypot(*(pos[a] - pos[b])))))
                    touching = pairs
                for reg in coord.regions:
                    if reg.obstacle:
                        continue
                    ins = set()
                    for w in (reg.a, reg.b):
                        iv = reg.interval(w)
                        if iv.lo + 1e-9 < st[w]["s"] < iv.hi - 1e-9:
                            ins.add(w)
                    prev = inside_prev.get(reg.id, set())
                    for w in sorted(ins - prev, key=robots.index):
                        entries.setdefault(reg.id, []).append(w)
                        occupancy.setdefault(reg.id, []).append([w, t, None])
                    for w in prev - ins:
                        for row in reversed(occupancy[reg.id]):
                            if row[0] == w and row[2] is None:
                                row[2] = t
                                break
                    inside_prev[reg.id] = ins
                    if len(ins) == 2 and coord.convoy(reg.a, reg.b) is None:
                        violations.append((t, reg.id, reg.a, reg.b))
                if all(st[r]["state"] == "arrived" or r in self.dead for r in robots):
                    break
                busy = False
                for r in robots:
                    if st[r]["s"] > last_s[r] + 1e-6:
                        last_progress_t = t
                        last_s[r] = st[r]["s"]
                    busy = busy or (st[r]["busy"] and r not in self.dead)
                if busy:
                    last_progress_t = t
                if t - last_progress_t > self.ex.deadlock_timeout:
                    deadlock = True
                    break
                t = round(t + dt, 9)
                step += 1
        except _WallTimeout:
            timed_out = True
        finally:
            self.pool.shutdown(wait=False)
        st = self.status
        return FleetResult(
            sim_time=t,
            arrived={r: st[r]["state"] == "arrived" for r in robots},
            arrival_time={r: st[r]["arrival_time"] for r in robots},
            waiting_time={r: round(st[r]["waiting_time"], 6) for r in robots},
            checkpoints_held={r: st[r]["checkpoints_held"] for r in robots},
            replans={r: st[r]["replans"] for r in robots},
            contacts=contacts, region_violations=len(violations), violation_log=violations,
            deadlock=deadlock, events=events, min_clearance=min_clear, entries=entries,
            occupancy=occupancy, dead=list(self.dead), steps=step + 1,
            wall_time=time.monotonic() - wall0, startup_time=self.startup_time,
            retries=self.retries,
            arbiter_restarts=self.hub.arbiter_restarts, timed_out=timed_out)


class _WallTimeout(Exception):
    pass


# ---------------------------------------------------------------------------------------------
# the simulated world as the fleet's world
# ---------------------------------------------------------------------------------------------

class _Reported:
    """What :class:`cpad.executor.RegionMonitor` needs of an arbiter, from the progress the
    vehicles reported this step (clamped like the arbiter clamps it)."""

    def __init__(self, coord: Coordination):
        self._regions = {r.id: r for r in coord.regions}
        self.length = {r: p.length for r, p in coord.paths.items()}
        self.s = {r: 0.0 for r in coord.paths}

    def report(self, r: RobotId, s: float) -> None:
        self.s[r] = min(max(s, self.s[r]), self.length[r])

    @property
    def regions(self) -> dict:
        return self._regions

    def progress(self, robot: RobotId) -> float:
        return self.s[robot]


class _WorldClock(_Clock):
    """The world process: owns the pymunk world and steps it in lockstep with the fleet,
    mirroring ``sim2d.runner.Run.step``: start (follow + first hold), report (the world's
    vehicle status -> each vehicle process -> the arbiter), decide (with the people's states
    on the virtual paths), apply (decisions -> commands back here -> the real vehicles),
    then ``world.step()``."""

    def __init__(self, hub: _Hub, scn: Any, world: Any, coord: Coordination, *,
                 wall_timeout: float, vehicle_timeout: float, arbiter_timeout: float,
                 request_timeout: float, kill: dict, restarts: list):
        super().__init__(hub, None, scn.dt, scn.duration, wall_timeout, vehicle_timeout,
                         arbiter_timeout, request_timeout, kill, restarts)
        self.scn, self.world, self.wcoord = scn, world, coord
        self.delay = {r.id: r.start_delay for r in scn.robots}
        self._applied: set = set()
        self.bad_commands = 0

    def _on_ok(self, r: RobotId, msg: dict) -> None:
        key = (r, msg["step"], msg["phase"])
        if key in self._applied:
            return
        self._applied.add(key)
        veh = self.world.robot(r)
        for cmd in msg.get("commands", ()):
            try:
                apply_command(veh, cmd)
            except (MessageError, ValueError) as e:
                self.bad_commands += 1
                log.warning("world: command %r of %s refused: %s", cmd, r, e)

    def _on_dead(self, r: RobotId) -> None:
        # Its controller is gone: the vehicle's own watchdog stops it.
        self.world.robot(r).emergency_stop()

    def _ticks(self, step: int, t: float, phase: str, robots: Sequence[RobotId]) -> dict:
        return {r: encode("tick", step=step, t=t, phase=phase,
                          status=status_to_dict(self.world.robot(r).status()))
                for r in robots if r not in self.dead}

    def run_world(self) -> dict:
        from .runner import obstacle_states as vp_states

        wall0 = time.monotonic()
        self._wait_ready()
        self.startup_time = time.monotonic() - wall0
        wall0 = time.monotonic()
        world, scn, robots = self.world, self.scn, self.robots
        monitor = RegionMonitor(self.wcoord)
        rep = _Reported(self.wcoord)
        started: set = set()
        events: list[dict] = []
        last_s = {r: 0.0 for r in robots}
        last_progress_t = 0.0
        deadlock = timed_out = False
        step = 0

        def done() -> bool:
            return all(r in self.status and self.status[r]["arrival_time"] is not None
                       for r in robots)

        try:
            while world.t < scn.duration and not done() and not deadlock:
                t = world.t
                self._inject_faults(t)
                due = [r for r in robots if r not in started and t + 1e-9 >= self.delay[r]]
                if due:
                    self._phase(step, t, "start", self._ticks(step, t, "start", due))
                    started.update(due)
                self._phase(step, t, "report", self._ticks(step, t, "report", robots))
                for r in robots:
                    p = world.robot(r).status().progress if r in started else None
                    rep.report(r, p if p is not None else 0.0)
                obstacles = encode_obstacles(vp_states(self.world, self.wcoord.obstacles))
                while True:
                    step_events = self._decide(step, t, obstacles)
                    stale = self._phase(step, t, "apply", self._ticks(step, t, "apply", robots))
                    if not stale:
                        break
                    log.info("clock: arbiter lost step %d; deciding again", step)
                events.extend(step_events)
                monitor.observe(t, rep)
                moved = len(started) < len(robots)
                for r in robots:
                    s = world.robot(r).status().progress or 0.0
                    if s > last_s[r] + 1e-3:
                        last_s[r] = s
                        moved = True
                if moved:
                    last_progress_t = t
                elif t - last_progress_t > scn.deadlock_timeout and not done():
                    deadlock = True
                world.step()
                step += 1
        except _WallTimeout:
            timed_out = True
        finally:
            self.pool.shutdown(wait=False)
        return self._result(events, monitor, deadlock, timed_out, step,
                            time.monotonic() - wall0)

    def _result(self, arb_events: list, monitor: RegionMonitor, deadlock: bool,
                timed_out: bool, steps: int, wall: float) -> dict:
        """The shape of ``sim2d.runner.Run.result()``, plus what the network did."""
        world, st = self.world, self.status
        contacts = list(world.contacts)
        events = [dict(e) for e in arb_events]
        for c in contacts:
            events.append({"t": round(c.t, 6), "robot": c.a, "kind": "contact",
                           "other": c.b, "contact": c.kind,
                           "where": [round(v, 3) for v in c.point]})
        robots = {}
        for r in self.robots:
            m = st.get(r, {})
            at = m.get("arrival_time")
            if at is not None:
                events.append({"t": round(at, 6), "robot": r, "kind": "arrive"})
            robots[r] = {"arrived": at is not None,
                         "arrival_time": None if at is None else round(at, 3),
                         "waiting_time": round(m.get("waiting_time", 0.0), 3),
                         "replans": m.get("replans", 0),
                         "checkpoints_held": m.get("checkpoints_held", 0)}
        events.sort(key=lambda e: (e["t"], str(e["robot"]), e["kind"]))
        return {
            "scenario": self.scn.name,
            "seed": int(world.seed),
            "sim_time": round(world.t, 6),
            "collisions": len(contacts),
            "collisions_by_kind": {k: sum(1 for c in contacts if c.kind == k)
                                   for k in ("robot-robot", "robot-obstacle", "robot-person")},
            "deadlock": bool(deadlock),
            "robots": robots,
            "entries": {str(k): v for k, v in sorted(monitor.entries.items())},
            "held": {r: [[round(t, 3), sec, why]
                         for t, sec, why in st.get(r, {}).get("held_at", [])]
                     for r in self.robots},
            "region_violations": monitor.violations,
            "problems": [p.to_dict() for p in self.wcoord.problems],
            "events": events,
            "fleet": {"dead": list(self.dead), "steps": steps, "wall_time": wall,
                      "startup_time": self.startup_time, "retries": self.retries,
                      "bad_commands": self.bad_commands,
                      "arbiter_restarts": self.hub.arbiter_restarts, "timed_out": timed_out},
        }


def run_world_fleet(scenario: Any, *, seed: int | None = None, procs: bool = True,
                    loss: float = 0.0, delay: float = 0.0, duplicate: float = 0.0,
                    auth: bool = True, fleet: str | None = None, wall_timeout: float = 120.0,
                    vehicle_timeout: float = 3.0, arbiter_timeout: float = 30.0,
                    lease: float = 2.0, request_timeout: float = 0.25, attempts: int = 5,
                    kill: Mapping[RobotId, float] | None = None,
                    restart_arbiter: Sequence[float] = (),
                    log_level: str = "WARNING") -> dict:
    """Run a sim2d scenario as a fleet: this process is the router and owns the pymunk world
    (``sim2d.runner.build_world(scn, seed=seed)``), stepped in lockstep; every vehicle's
    mission controller runs in its own process over a :class:`cpad.fleet.VehicleProxy`, the
    arbiter in another (``procs=False``: the same nodes in this process).

    The scenario's ``[motion_structure]`` loop is not run (no replanning over the fleet, and the
    world does not insert learned obstacles: ``ArbiterService.add_obstacles`` is for mission
    code): the outcome is comparable with ``run_scenario(scn, seed=seed, motion_structure=False)``
    (:func:`world_outcome`). Returns the dict of ``sim2d.runner.Run.result()`` plus
    ``"fleet"`` (dead nodes, steps, wall and startup time [s], retries, arbiter restarts,
    timed_out). ``kill`` (robot -> sim time [s]: its vehicle process is killed; the world
    emergency-stops its vehicle once it stops answering) and ``restart_arbiter`` (sim times
    [s]) inject node failures as in :func:`run_fleet`.
    """
    from .runner import build_coordination, build_world
    from .scenario import Scenario, load_scenario

    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if scn.policy not in (None, "cpad"):
        raise ValueError(f"{scn.name}: policy {scn.policy!r}: only 'cpad' runs as a fleet")
    seed = scn.seed if seed is None else int(seed)
    coord = build_coordination(scn)
    world = build_world(scn, seed=seed)
    plan = {"dt": scn.dt, "proxy": True, "accel": 1.0, "decel": 2.0, "timeout": request_timeout,
            "attempts": attempts,
            "robots": {str(r.id): {"cruise": r.speed, "delay": r.start_delay, "pauses": []}
                       for r in scn.robots}}
    fleet = fleet or f"world{os.getpid()}x{secrets.token_hex(3)}"
    # The same arbiter settings as sim2d.runner.Run.
    hub = _Hub(coord, plan, procs=procs, fleet=fleet, loss=loss, delay=delay,
               duplicate=duplicate, seed=seed, auth=auth,
               report_timeout=max(1.0, 10 * scn.dt), lease=lease, log_level=log_level)
    try:
        return _WorldClock(hub, scn, world, coord, wall_timeout=wall_timeout,
                           vehicle_timeout=vehicle_timeout, arbiter_timeout=arbiter_timeout,
                           request_timeout=request_timeout, kill=dict(kill or {}),
                           restarts=sorted(restart_arbiter)).run_world()
    except Exception as e:
        raise RuntimeError(f"fleet run failed: {e}\n{hub.logs()}") from e
    finally:
        hub.close()


def world_outcome(result: Mapping[str, Any]) -> dict:
    """The discrete outcomes of a scenario run (``Run.result()`` or :func:`run_world_fleet`):
    entries per region in order, where each robot held and why, who arrived."""
    return {"entries": {str(k): list(v) for k, v in result["entries"].items()},
            "held": {str(r): [[sec, why] for _, sec, why in v]
                     for r, v in result["held"].items()},
            "arrived": {str(r): v["arrived"] for r, v in result["robots"].items()}}


def compare_outcomes(fleet: Mapping[str, Any], ref: Mapping[str, Any], *, dt: float) -> list[str]:
    """The differences between a fleet run's and an in-process run's discrete outcomes
    (:func:`world_outcome`, and every hold and arrival within one step ``dt`` [s]); empty when
    they agree."""
    diffs = []
    a, b = world_outcome(fleet), world_outcome(ref)
    for k in a:
        if a[k] != b[k]:
            diffs.append(f"{k}: fleet {a[k]} != in-process {b[k]}")
    tol = dt + 1e-6
    for r, rows in ref["held"].items():
        for x, y in zip(fleet["held"].get(r, []), rows):
            if abs(x[0] - y[0]) > tol:
                diffs.append(f"held {r} at section {y[1]}: t {x[0]} != {y[0]}")
    for r, v in ref["robots"].items():
        fa, ra = fleet["robots"][r]["arrival_time"], v["arrival_time"]
        if (fa is None) != (ra is None) or (fa is not None and abs(fa - ra) > tol):
            diffs.append(f"arrival of {r}: fleet {fa} != in-process {ra}")
    return diffs


# ---------------------------------------------------------------------------------------------
# the CLI
# ---------------------------------------------------------------------------------------------

def _load(path: str) -> tuple[Coordination, dict, str]:
    """A scenario TOML (sim2d.scenario) or a Coordination JSON file -> (coord, executor kw, name)."""
    p = pathlib.Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{path}: no such scenario file")
    if p.suffix == ".json":
        try:
            return Coordination.from_json(p.read_text()), {}, p.stem
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{path}: not a Coordination JSON: {e}") from None
    from .runner import build_coordination
    from .scenario import load_scenario

    scn = load_scenario(p)
    coord = build_coordination(scn)
    kw = {"dt": scn.dt, "start_delay": {r.id: r.start_delay for r in scn.robots},
          "deadlock_timeout": scn.deadlock_timeout, "policy": scn.policy}
    return coord, kw, scn.name


def _summary(res: Any) -> dict:
    d = discrete_outcome(res)
    d["events"] = len(res.events)
    d["deadlock"] = res.deadlock
    for k in ("dead", "wall_time", "startup_time", "retries", "arbiter_restarts", "timed_out"):
        if hasattr(res, k):
            d[k] = getattr(res, k)
    return d


def main(argv: Sequence[str] | None = None) -> int:
    """``cpad fleet SCENARIO [--procs] ...``; returns 0 when the run was safe and complete
    (and, with ``--compare``, equal to the in-process run), 1 when not, 2 on bad input."""
    ap = argparse.ArgumentParser(prog="cpad fleet", description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", help="scenario TOML, or a Coordination JSON (kinematic only)")
    ap.add_argument("--procs", action="store_true",
                    help="one process per vehicle and for the arbiter, over Zenoh on loopback")
    ap.add_argument("--kinematic", action="store_true",
                    help="kinematic vehicles in the vehicle processes instead of the pymunk "
                         "world (compared with cpad.executor.Executor)")
    ap.add_argument("--seed", type=int, default=None,
                    help="world seed (default: the scenario's; 0 with --kinematic)")
    ap.add_argument("--loss", type=float, default=0.0, help="injected message loss (0..1)")
    ap.add_argument("--delay", type=float, default=0.0, help="injected delay, max [s]")
    ap.add_argument("--no-auth", action="store_true", help="no user/password or ACL")
    ap.add_argument("--compare", action="store_true",
                    help="also run in process and compare the discrete outcomes")
    ap.add_argument("--json", help="write the outcome as JSON")
    ap.add_argument("--wall-timeout", type=float, default=600.0)
    a = ap.parse_args(argv)
    if not 0.0 <= a.loss < 1.0 or a.delay < 0:
        print(f"cpad fleet: --loss must be in [0, 1) and --delay >= 0, got {a.loss}, {a.delay}",
              file=sys.stderr)
        return 2
    kinematic = a.kinematic or pathlib.Path(a.scenario).suffix == ".json"
    if not kinematic:
        return _main_world(a)
    try:
        coord, kw, name = _load(a.scenario)
    except (OSError, ValueError) as e:
        print(f"cpad fleet: {e}", file=sys.stderr)
        return 2
    if kw.get("policy") not in (None, "cpad"):
        print(f"cpad fleet: {a.scenario}: policy {kw['policy']!r}: only 'cpad' runs as a fleet",
              file=sys.stderr)
        return 2
    kw.pop("policy", None)
    dt = kw.pop("dt", 0.1)
    seed = 0 if a.seed is None else a.seed
    res = run_fleet(coord, seed=seed, dt=dt, procs=a.procs, loss=a.loss, delay=a.delay,
                    auth=not a.no_auth, wall_timeout=a.wall_timeout, **kw)
    out = {"scenario": name, "seed": seed, "procs": a.procs, "world": "kinematic",
           "fleet": _summary(res)}
    ok = (res.all_arrived and not res.deadlock and res.region_violations == 0
          and res.collisions == 0 and not res.timed_out)
    if a.compare:
        ref = Executor(coord, seed=seed, dt=dt, **kw).run()
        same = discrete_outcome(ref) == discrete_outcome(res)
        out["in_process"] = _summary(ref)
        out["equal"] = same
        ok = ok and same
    return _report(a, out, ok, f"{name}: {len(coord.paths)} kinematic vehicles", res.sim_time,
                   res.wall_time, sum(res.arrived.values()), len(res.arrived), res.collisions,
                   res.region_violations, res.deadlock)


def _main_world(a: argparse.Namespace) -> int:
    from .scenario import ScenarioError, load_scenario

    try:
        if not pathlib.Path(a.scenario).exists():
            raise FileNotFoundError(f"{a.scenario}: no such scenario file")
        scn = load_scenario(a.scenario)
        if scn.policy not in (None, "cpad"):
            raise ValueError(f"{a.scenario}: policy {scn.policy!r}: only 'cpad' runs as a fleet")
    except (OSError, ValueError, ScenarioError) as e:
        print(f"cpad fleet: {e}", file=sys.stderr)
        return 2
    if scn.motion_structure.get("enabled"):
        print(f"cpad fleet: {scn.name}: the [motion_structure] loop does not run over the fleet "
              "yet (no replanning; learned obstacles only from mission code, "
              "ArbiterService.add_obstacles); as with --no-motion-structure", file=sys.stderr)
    seed = scn.seed if a.seed is None else a.seed
    res = run_world_fleet(scn, seed=seed, procs=a.procs, loss=a.loss, delay=a.delay,
                          auth=not a.no_auth, wall_timeout=a.wall_timeout)
    f = res["fleet"]
    arrived = sum(v["arrived"] for v in res["robots"].values())
    ok = (arrived == len(res["robots"]) and not res["deadlock"]
          and res["region_violations"] == 0 and res["collisions"] == 0 and not f["timed_out"])
    out = {"scenario": scn.name, "seed": seed, "procs": a.procs, "world": "sim2d",
           "fleet": res}
    if a.compare:
        from .runner import run_scenario

        ref = run_scenario(scn, seed=seed, motion_structure=False).result
        diffs = compare_outcomes(res, ref, dt=scn.dt)
        out["in_process"] = ref
        out["equal"] = not diffs
        out["differences"] = diffs
        ok = ok and not diffs
        for d in diffs:
            print(f"cpad fleet: differs: {d}", file=sys.stderr)
    return _report(a, out, ok, f"{scn.name}: {len(res['robots'])} vehicles in the sim2d world",
                   res["sim_time"], f["wall_time"], arrived, len(res["robots"]), res["collisions"],
                   res["region_violations"], res["deadlock"])


def _report(a: argparse.Namespace, out: dict, ok: bool, what: str, sim: float, wall: float,
            arrived: int, n: int, collisions: int, violations: int, deadlock: bool) -> int:
    """The one-line outcome of ``cpad fleet`` (and its JSON); the exit status."""
    print(f"{what}, sim {sim:.1f} s in {wall:.1f} s wall, arrived {arrived}/{n}, "
          f"collisions {collisions}, region violations {violations}, deadlock {deadlock}"
          + (f", equal to in-process: {out['equal']}" if a.compare else ""))
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(out, indent=1, default=str))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
