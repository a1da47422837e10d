"""``cpad node arbiter|vehicle|watcher|world|dispatcher|submit ...``: one node of a Zenoh fleet.

* ``arbiter``: the :class:`cpad.fleet.ArbiterService`; with ``--period`` it decides on its own
  timer (free-running), else when the lockstep clock asks. ``--persist FILE``: the layout is
  written there after each change and a restarted arbiter starts from it.
* ``vehicle``: with ``--driver NAME`` (``kinematic``, ``mavlink``, ``can-dbw`` or a plugin,
  opened through ``vehicles.open`` with ``--option key=value``) a free-running
  :class:`cpad.fleet.FreeRunningNode` in wall-clock time, its frame placed by ``--origin
  x,y,yaw``; with ``--plan`` a lockstep :class:`cpad.fleet.VehicleNode` (kinematic, or a proxy
  of the sim2d world).
* ``watcher``: prints every robot's state messages as JSON lines; with ``--watch`` (and
  ``--scenario``) it runs the scenario's motion-structure loop on the fleet's observations
  and sends the flagged virtual paths to the arbiter (``--via-world``: publishes them for the
  world node to forward), :class:`sim2d.fleet.watcher.FleetWatcher`; ``--result FILE``: what
  it did, written at the end.
* ``world``: the sim2d pymunk world of ``--scenario`` paced to wall time, with a free-running
  node for each of its ``--robots`` (one Zenoh session each, with the credentials in
  ``--credentials DIR``: ``DIR/<robot>.pw``); the other robots are mirrored from their
  published poses. ``--result FILE``: its contacts, written at the end. ``--watcher SOURCE``:
  the scenario's motion-structure loop runs in that watcher node; the world publishes what its
  robots see and forwards the watcher's virtual paths.
* ``dispatcher`` (``--scenario`` of a lifelong scenario) and ``submit --task JSON``:
  :mod:`sim2d.fleet.dispatch_cli`.

``add_parser(subparsers)`` and ``run(args) -> int`` for the ``cpad`` tree; bad arguments, a
missing or truncated coordination file and an unreachable router give one line and exit 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import pathlib
import signal
import sys
import threading
from typing import Any, Sequence

from ..cli.options import seed_option

__all__ = ["add_parser", "run", "main"]

_HELP = "run one node of a Zenoh fleet (arbiter, vehicle, watcher, world, dispatcher; submit a task)"


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser("node", help=_HELP, description=_HELP)
    _arguments(p)
    return p


def _arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("role", choices=("arbiter", "vehicle", "watcher", "world", "dispatcher",
                                     "submit"))
    ap.add_argument("--coord", help="Coordination JSON file (every role but submit)")
    ap.add_argument("--connect", required=True, action="append", help="zenoh endpoint")
    ap.add_argument("--fleet", default="default")
    ap.add_argument("--user")
    ap.add_argument("--password-file", help="file holding the password (not on the command line)")
    ap.add_argument("--tls-ca", help="CA certificate to trust for tls/HOST:PORT endpoints")
    ap.add_argument("--robot")
    ap.add_argument("--plan", help="lockstep vehicle: JSON of dt, cruise, delay, pauses, ...")
    ap.add_argument("--driver", help="free-running vehicle: driver name (vehicles.open)")
    ap.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                    help="driver option (JSON value, or a string)")
    ap.add_argument("--origin", default="0,0,0", help="the vehicle frame in the fleet frame")
    ap.add_argument("--emulate", action="store_true",
                    help="drive the driver's public test double (mavlink: RoverEmulator on its "
                         "own UDP port; can-dbw: DbwEcu on a virtual bus) in this process")
    ap.add_argument("--rate", type=float, default=10.0, help="[Hz] reports (free-running)")
    ap.add_argument("--start-delay", type=float, default=0.0)
    ap.add_argument("--speed", type=float, help="[m/s] cruise speed (default: the coordination's)")
    ap.add_argument("--period", type=float, help="arbiter: decide every PERIOD [s]")
    ap.add_argument("--persist", help="arbiter: layout file written on change, read at start")
    ap.add_argument("--shard", metavar="I/N", help="arbiter: serve shard I of N "
                    "(cpad.fleet.shards: the sections partitioned by place); vehicle: give "
                    "--shards N instead")
    ap.add_argument("--shards", type=int, help="vehicle: the fleet's arbiter shards (it asks "
                    "the one that decides its sections)")
    ap.add_argument("--standby", action="store_true", help="arbiter --shard: wait while the "
                    "shard's primary lives, then take over from --persist")
    ap.add_argument("--stats", help="arbiter: write reports handled, CPU time and grant "
                    "confirmation latencies here as JSON at the end")
    ap.add_argument("--report-timeout", type=float, default=0.5)
    ap.add_argument("--lease", type=float, default=2.0)
    ap.add_argument("--recover-timeout", type=float,
                    help="arbiter: [s] wait this long for every robot's first report")
    ap.add_argument("--loss", type=float, default=0.0)
    ap.add_argument("--delay", type=float, default=0.0)
    ap.add_argument("--duplicate", type=float, default=0.0)
    ap.add_argument("--seed", type=seed_option, default=0)
    ap.add_argument("--clock-offset", type=float, default=0.0,
                    help="[s] added to this node's clock (tests: clocks that disagree)")
    ap.add_argument("--cut", help="AT,FOR: the link is cut FOR seconds, AT seconds after start "
                    "(tests)")
    ap.add_argument("--scenario", help="world: the scenario TOML")
    ap.add_argument("--robots", help="world: the robots it simulates, comma-separated")
    ap.add_argument("--credentials", help="world: folder of <robot>.pw password files")
    ap.add_argument("--result", help="world: write its contacts here as JSON at the end "
                    "(watcher: what it did)")
    ap.add_argument("--watch", action="store_true",
                    help="watcher: run the scenario's motion-structure loop (needs --scenario)")
    ap.add_argument("--via-world", action="store_true",
                    help="watcher --watch: publish the virtual paths for the world to forward")
    ap.add_argument("--watcher", metavar="SOURCE",
                    help="world: the motion-structure loop runs in the watcher node SOURCE")
    ap.add_argument("--horizon", type=float,
                    help="dispatcher: [s] run to here (default: the scenario's [dispatch])")
    ap.add_argument("--task", help="submit: a [[tasks]] entry as a JSON object")
    ap.add_argument("--log", default="WARNING")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cpad node", description=_HELP)
    _arguments(ap)
    return run(ap.parse_args(argv))


def read_coordination(path: str):
    """A Coordination JSON file, within cpad.limits, or an InputError naming the file."""
    from cpad._document import read_document
    from cpad.builder import Coordination
    from cpad.errors import InputError

    text = read_document(path, "coordination file")
    try:
        return Coordination.from_json(text)
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise InputError(f"{path}: not a Coordination JSON: {e}") from None


def _options(items: Sequence[str]) -> dict[str, Any]:
    from cpad.errors import InputError

    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep or not k:
            raise InputError(f"--option {it!r}: must be KEY=VALUE")
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def _check(a: argparse.Namespace) -> None:
    from cpad.errors import InputError
    from cpad.limits import MAX_FLEET_PERIOD, MAX_INJECTED_DELAY, check_finite, check_range

    for k in ("loss", "duplicate"):
        if not 0.0 <= check_finite(getattr(a, k), f"--{k}") < 1.0:
            raise InputError(f"--{k}: must be in [0, 1) (got {getattr(a, k)!r})")
    check_range(a.delay, "--delay", 0.0, MAX_INJECTED_DELAY)
    check_range(a.lease, "--lease", 0.0, MAX_FLEET_PERIOD, lo_open=True)
    check_range(a.report_timeout, "--report-timeout", 0.0, MAX_FLEET_PERIOD, lo_open=True)
    check_range(a.rate, "--rate", 1.0 / MAX_FLEET_PERIOD, 1000.0)
    check_range(a.start_delay, "--start-delay", 0.0, None)
    check_finite(a.clock_offset, "--clock-offset")
    if a.recover_timeout is not None:
        check_range(a.recover_timeout, "--recover-timeout", 0.0, 3600.0, lo_open=True)
    if a.period is not None:
        check_range(a.period, "--period", 0.0, MAX_FLEET_PERIOD, lo_open=True)
    if a.cut is not None:
        parts = a.cut.split(",")
        if len(parts) != 2:
            raise InputError(f"--cut {a.cut!r}: must be AT,FOR [s]")
        for x in parts:
            check_range(x, "--cut", 0.0, 3600.0)
    if a.role != "submit" and not a.coord:
        raise InputError(f"{a.role}: --coord is required")
    if a.role == "submit" and not a.task:
        raise InputError("submit: --task JSON is required")
    if a.role == "dispatcher" and not a.scenario:
        raise InputError("dispatcher: --scenario is required")
    if a.role == "world" and not (a.scenario and a.robots):
        raise InputError("world: --scenario and --robots are required")
    if a.role == "watcher" and a.watch and not a.scenario:
        raise InputError("watcher --watch: --scenario is required")
    if a.shard is not None:
        parts = a.shard.split("/")
        try:
            i, n = (int(x) for x in parts)
        except ValueError:
            raise InputError(f"--shard {a.shard!r}: must be I/N (two integers)") from None
        from cpad.fleet.shards import MAX_SHARDS

        if not (1 <= n <= MAX_SHARDS and 0 <= i < n):
            raise InputError(f"--shard {a.shard!r}: I must be in 0..N-1, N in 1..{MAX_SHARDS}")
        a.shard_index, a.shard_count = i, n
    if a.standby and a.shard is None:
        raise InputError("--standby: needs --shard I/N")
    if a.shards is not None:
        check_range(a.shards, "--shards", 1, 64)
    if a.role == "vehicle" and not a.robot:
        raise InputError("vehicle: --robot is required")
    if a.role == "vehicle" and bool(a.plan) == bool(a.driver):
        raise InputError("vehicle: give either --driver (free-running) or --plan (lockstep)")


def run(args: argparse.Namespace) -> int:
    from cpad.errors import Error

    try:
        _check(args)
        coord = read_coordination(args.coord) if args.coord else None
        tr = _connect(args) if args.role != "world" else None
        if args.role == "submit":
            from .dispatch_cli import submit

            try:
                return submit(args, tr)
            finally:
                tr.close()
    except (Error, ValueError, OSError) as e:
        print(f"cpad node {args.role}: {e}".splitlines()[0], file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log, format=f"%(asctime)s {args.role}[{args.robot or ''}] "
                        "%(levelname)s %(name)s: %(message)s")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        node, loop = _world(args, coord, stop) if args.role == "world" \
            else _node(args, coord, tr, stop)
    except (Error, ValueError, OSError) as e:
        if tr is not None:
            tr.close()
        print(f"cpad node {args.role}: {e}".splitlines()[0], file=sys.stderr)
        return 2
    try:
        loop()
    finally:
        node.close()
        if tr is not None:
            tr.close()
    return 0


def _connect(a: argparse.Namespace, *, user: str | None = None, password_file: str | None = None
             ) -> Any:
    from cpad.errors import DriverError
    from cpad.fleet import LossyTransport
    from cpad.zenoh_transport import ZenohTransport, zenoh_config

    user = user or a.user
    password_file = password_file or a.password_file
    password = None
    if password_file:
        from cpad._files import read_text

        password = read_text(password_file, "MAX_SECRET_BYTES", "password file").strip()
    try:
        tls = {"root_ca_certificate": a.tls_ca} if a.tls_ca else None
        tr: Any = ZenohTransport(zenoh_config(mode="client", connect=a.connect, user=user,
                                              password=password, tls=tls))
    except Exception as e:  # zenoh.ZError: no router there, or credentials refused
        if type(e).__name__ != "ZError":
            raise
        raise DriverError(f"cannot reach the router at {', '.join(a.connect)}: "
                          f"{str(e).split(' at ')[0]}") from None
    if a.loss or a.delay or a.duplicate or a.cut:
        tr = LossyTransport(tr, loss=a.loss, delay=a.delay, duplicate=a.duplicate, seed=a.seed)
    if a.cut:
        at, dur = (float(x) for x in a.cut.split(","))
        timer = threading.Timer(at, tr.cut, (dur,))
        timer.daemon = True
        timer.start()
    return tr


def _wait(stop: threading.Event):
    def loop() -> None:
        while not stop.wait(0.2):
            pass
    return loop


def _node(a: argparse.Namespace, coord: Any, tr: Any, stop: threading.Event):
    import time

    from cpad._document import read_json_object
    from cpad.errors import InputError
    from cpad.fleet import ArbiterService, FramedVehicle, FreeRunningNode, VehicleNode
    from cpad.fleet.keys import robot_ids

    if a.role == "arbiter":
        persist = pathlib.Path(a.persist) if a.persist else None
        if persist is not None and persist.exists():
            coord = read_coordination(str(persist))

        def save(c: Any) -> None:
            tmp = persist.with_suffix(".tmp")
            tmp.write_text(c.to_json())
            tmp.replace(persist)

        kw = dict(fleet=a.fleet, lease=a.lease, report_timeout=a.report_timeout,
                  recover_timeout=a.recover_timeout,
                  on_change=save if persist is not None else None)
        if a.shard is not None:
            from cpad.fleet.shards import ShardService, take_shard

            # never two arbiters on one shard: a primary found alive refuses this one; a
            # standby waits for it to go, then starts as a restarted arbiter
            if take_shard(tr, a.shard_index, fleet=a.fleet, standby=a.standby,
                          stop=stop) is None:
                from types import SimpleNamespace

                return SimpleNamespace(close=lambda: None), _wait(stop)
            if persist is not None and persist.exists():
                coord = read_coordination(str(persist))
            node: Any = ShardService(coord, tr, shard=a.shard_index, shards=a.shard_count, **kw)
        else:
            node = ArbiterService(coord, tr, **kw)
        if a.period is not None:
            node.run_every(a.period)
        if not a.stats:
            return node, _wait(stop)

        def loop() -> None:
            try:
                _wait(stop)()
            finally:
                pathlib.Path(a.stats).write_text(json.dumps({
                    "reports": node.reports, "cpu_s": time.process_time(),
                    "confirm_latency_s": list(node.confirm_latency)}))
        return node, loop
    if a.role == "dispatcher":
        from .dispatch_cli import dispatcher_node

        return dispatcher_node(a, tr, stop)
    if a.role == "watcher" and a.watch:
        from ..scenario import load_scenario
        from .watcher import FleetWatcher

        w = FleetWatcher(load_scenario(a.scenario), coord, tr, fleet=a.fleet,
                         source=a.user or "watcher", via_world=a.via_world, result=a.result)
        return w, _wait(stop)
    if a.role == "watcher":
        from cpad.fleet import FleetKeys

        def show(key: str, payload: bytes) -> None:
            print(payload.decode("utf-8", "replace"), flush=True)

        sub = tr.subscribe(f"{FleetKeys(a.fleet).root}/state/*", show)
        return sub, _wait(stop)
    ids = robot_ids(coord)
    if a.robot not in ids:
        raise InputError(f"--robot {a.robot!r} is not in {a.coord} (robots: {', '.join(ids)})")
    robot = ids[a.robot]
    if a.plan:
        plan = read_json_object(a.plan, "plan file")
        rp = plan.get("robots", {}).get(a.robot, {})
        node = VehicleNode(robot, coord, tr, fleet=a.fleet, dt=plan.get("dt", 0.1),
                           cruise=rp.get("cruise"), delay=rp.get("delay", 0.0),
                           pauses=rp.get("pauses", ()), accel=plan.get("accel", 1.0),
                           decel=plan.get("decel", 2.0), timeout=plan.get("timeout", 0.2),
                           attempts=plan.get("attempts", 5), proxy=plan.get("proxy", False))
        return node, _wait(stop)
    if a.emulate:
        from .emulate import open_emulated

        vehicle, stop_emulator = open_emulated(a.driver, coord.paths[robot], _options(a.option),
                                               name=str(robot))
    else:
        vehicle, stop_emulator = _open_vehicle(a, coord, robot), None
    origin = [float(x) for x in a.origin.split(",")]
    if len(origin) != 3:
        raise InputError(f"--origin {a.origin!r}: must be x,y,yaw")
    offset = float(a.clock_offset)
    shard_map = None
    if a.shards:
        from cpad.fleet.shards import ShardMap

        shard_map = ShardMap.partition(coord, a.shards)
    free = FreeRunningNode(robot, FramedVehicle(vehicle, origin), coord, tr, fleet=a.fleet,
                           rate=a.rate, speed=a.speed, start_delay=a.start_delay,
                           clock=lambda: time.monotonic() + offset, shard_map=shard_map)

    def loop() -> None:
        try:
            free.run(stop)
        finally:
            vehicle.close()          # leaves it stopped
            if stop_emulator is not None:
                stop_emulator()
    return free, loop


def _world(a: argparse.Namespace, coord: Any, stop: threading.Event):
    from .world_node import WorldNode

    w = WorldNode(a, coord, stop, connect=_connect)
    return w, w.loop


def _open_vehicle(a: argparse.Namespace, coord: Any, robot: Any) -> Any:
    import vehicles

    from cpad.errors import DriverError, Error

    opts = _options(a.option)
    if a.driver == "kinematic":
        opts.setdefault("path", coord.paths[robot])
        opts.setdefault("max_speed", coord.speeds[robot] if a.speed is None
                        else max(a.speed, coord.speeds[robot]))
    try:
        return vehicles.open(a.driver, **opts)
    except Error:
        raise
    except Exception as e:  # a driver that cannot open names the robot and the driver
        raise DriverError(f"{robot}: driver {a.driver!r} failed to open: {e}") from None


if __name__ == "__main__":
    raise SystemExit(main())
