"""Launching a fleet's nodes: the Zenoh router (user/password authentication and the
access-control list) in this process, and the arbiter and vehicle nodes as processes on
127.0.0.1 (or the same nodes in this process over the in-process transport)."""

from __future__ import annotations

import json
import os
import pathlib
import secrets
import socket
import subprocess
import sys
import tempfile
from typing import Any

from cpad.builder import Coordination
from cpad.fleet import ArbiterService, LossyTransport, VehicleNode, fleet_access_control
from cpad.transport import InProcessTransport
from cpad.types import RobotId

__all__ = ["Hub", "free_port"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Hub:
    """The transport of the clock (the router, with ``procs``), and the nodes it started: one
    arbiter and one vehicle node per robot, as processes or in this process."""

    def __init__(self, coord: Coordination, plan: dict, *, procs: bool, fleet: str,
                 loss: float, delay: float, duplicate: float, seed: int, auth: bool,
                 report_timeout: float, lease: float, log_level: str, start: bool = True):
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
            if not start:  # the caller spawns the nodes it wants
                return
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
                          for u in [*map(str, self.robots), "arbiter", "clock", "watcher",
                                    "dispatcher", "operator"]}
        kw: dict[str, Any] = {}
        if self.auth:
            creds = self.dir / "credentials.txt"
            creds.write_text("".join(f"{u}:{p}\n" for u, p in self.passwords.items()))
            os.chmod(creds, 0o600)
            for u, p in self.passwords.items():
                pf = self.dir / f"{u}.pw"
                pf.write_text(p)
                os.chmod(pf, 0o600)
            from .watcher import watcher_access

            acl = watcher_access(fleet_access_control(self.robots, fleet=self.fleet), self.fleet)
            kw = dict(user="router", password=secrets.token_hex(12), dictionary_file=creds,
                      access_control=acl)
        self.base = ZenohTransport(zenoh_config(mode="router", listen=[self.endpoint], **kw))
        self.transport = self._lossy(self.base, self.seed)

    def spawn(self, name: str, args: list[str], user: str | None, seed: int) -> None:
        """Start ``cpad node ARGS`` as the process ``name``, connected as ``user`` (None: the
        node brings its own credentials)."""
        cmd = [sys.executable, "-m", "sim2d.fleet.node_cli", *args, "--coord", str(self.coord_file),
               "--connect", self.endpoint, "--fleet", self.fleet, "--seed", str(seed),
               "--log", self.log_level]
        if self.auth and user is not None:
            cmd += ["--user", user, "--password-file", str(self.dir / f"{user}.pw")]
        for k, v in self.fault.items():
            if v:
                cmd += [f"--{k}", repr(v)]
        err = open(self.dir / f"{name}.log", "ab")
        self.procs_by_name[name] = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
        err.close()

    def start_vehicle(self, r: RobotId) -> None:
        k = self.robots.index(r)
        self.spawn(f"vehicle-{r}", ["vehicle", "--robot", str(r), "--plan", str(self.plan_file)],
                    str(r), self.seed + 1 + k)

    def start_arbiter(self) -> None:
        if self.procs:
            self.spawn("arbiter", ["arbiter", "--report-timeout", repr(self.report_timeout),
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

    def close(self, *, keep: bool = False) -> None:
        """Stop every node and the router; ``keep``: leave the temporary folder (the nodes'
        logs and results) until :meth:`cleanup`."""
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
            if not keep:
                self._tmp.cleanup()

    def cleanup(self) -> None:
        self._tmp.cleanup()


