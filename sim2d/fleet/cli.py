"""``cpad fleet SCENARIO [--procs] [--kinematic] [--realtime] ...``: a scenario run as a fleet.

``add_parser(subparsers)`` and ``run(args) -> int`` for the ``cpad`` command tree; ``main(argv)``
runs it alone. The JSON written (``--json``) is the outcome of ``cpad run --json`` plus a
``fleet`` part (what the network did; ``compare`` with ``--compare``); a lifelong scenario
(``[dispatch]``, with ``--realtime``) also a ``tasks`` part, from its dispatcher node. Exit 0 for a safe,
complete run (and equal with ``--compare``), 1 otherwise, 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
from typing import Any, Sequence

from ..cli.options import seed_option

__all__ = ["add_parser", "run", "main"]

_HELP = "run a scenario as a fleet of processes over Zenoh"


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``fleet`` to a ``cpad`` subparsers object; returns the subcommand's parser."""
    p = subparsers.add_parser("fleet", help=_HELP, description=_HELP)
    _arguments(p)
    return p


def _arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("scenario", help="scenario TOML, or a Coordination JSON (kinematic only)")
    ap.add_argument("--procs", action="store_true",
                    help="one process per vehicle and for the arbiter, over Zenoh on loopback")
    ap.add_argument("--kinematic", action="store_true",
                    help="kinematic vehicles in the vehicle processes instead of the pymunk "
                         "world (compared with cpad.executor.Executor)")
    ap.add_argument("--seed", type=seed_option, default=None,
                    help="world seed (default: the scenario's; 0 with --kinematic)")
    ap.add_argument("--loss", type=float, default=0.0, help="injected message loss (0..1)")
    ap.add_argument("--delay", type=float, default=0.0, help="injected delay, max [s]")
    ap.add_argument("--no-auth", action="store_true", help="no user/password or ACL")
    ap.add_argument("--compare", action="store_true",
                    help="also run in process and compare the discrete outcomes")
    ap.add_argument("--json", help="write the outcome as JSON")
    ap.add_argument("--realtime", action="store_true",
                    help="free-running in wall-clock time (with --procs): each robot with the "
                         "driver its scenario names; sim robots in one world process")
    ap.add_argument("--no-emulate", action="store_true",
                    help="with --realtime: mavlink and can-dbw robots are real (the scenario's "
                         "url/channel), not their test doubles")
    ap.add_argument("--wall-timeout", type=float, default=600.0)
    from ..live.options import add_live_options

    add_live_options(ap, foxglove=False, factor=False)


def _check(a: argparse.Namespace) -> None:
    from cpad.errors import InputError
    from cpad.limits import MAX_INJECTED_DELAY, check_finite, check_range

    if not 0.0 <= check_finite(a.loss, "--loss") < 1.0:
        raise InputError(f"--loss: must be in [0, 1) (got {a.loss!r})")
    check_range(a.delay, "--delay", 0.0, MAX_INJECTED_DELAY)
    check_range(a.wall_timeout, "--wall-timeout", 0.0, None, lo_open=True)


def run(args: argparse.Namespace) -> int:
    """Run ``cpad fleet`` with parsed ``args``; the exit status."""
    from cpad.errors import Error

    try:
        _check(args)
        if args.realtime:
            return _run_realtime(args)
        kinematic = args.kinematic or pathlib.Path(args.scenario).suffix == ".json"
        return _run_kinematic(args) if kinematic else _run_world(args)
    except (OSError, Error, ValueError) as e:
        print(f"cpad fleet: {e}".splitlines()[0], file=sys.stderr)
        return 2


def main(argv: Sequence[str] | None = None) -> int:
    """``cpad fleet`` alone: parse ``argv`` and :func:`run`."""
    ap = argparse.ArgumentParser(prog="cpad fleet", description=_HELP)
    _arguments(ap)
    return run(ap.parse_args(argv))


def _load(path: str) -> tuple[Any, dict, str]:
    """A scenario TOML (sim2d.scenario) or a Coordination JSON file -> (coord, executor kw, name)."""

    p = pathlib.Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{path}: no such scenario file")
    if p.suffix == ".json":
        from .node_cli import read_coordination

        return read_coordination(path), {}, p.stem
    from ..runner import build_coordination
    from ..scenario import load_scenario

    scn = load_scenario(p)
    coord = build_coordination(scn)
    kw = {"dt": scn.dt, "start_delay": {r.id: r.start_delay for r in scn.robots},
          "deadlock_timeout": scn.deadlock_timeout, "policy": scn.policy}
    return coord, kw, scn.name


def _run_kinematic(a: argparse.Namespace) -> int:
    from cpad.errors import InputError
    from cpad.executor import Executor

    from .compare import discrete_outcome
    from .lockstep import run_fleet

    coord, kw, name = _load(a.scenario)
    if kw.get("policy") not in (None, "cpad"):
        raise InputError(f"{a.scenario}: policy {kw['policy']!r}: only 'cpad' runs as a fleet")
    kw.pop("policy", None)
    dt = kw.pop("dt", 0.1)
    seed = 0 if a.seed is None else a.seed
    res = run_fleet(coord, seed=seed, dt=dt, procs=a.procs, loss=a.loss, delay=a.delay,
                    auth=not a.no_auth, wall_timeout=a.wall_timeout, **kw)
    out = res.outcome(name, seed)
    fleet = out.parts["fleet"]
    fleet.update(mode="kinematic", procs=a.procs)
    ok = out.ok and not res.timed_out
    if a.compare:
        ref = Executor(coord, seed=seed, dt=dt, **kw).run()
        same = discrete_outcome(ref) == discrete_outcome(res)
        fleet["compare"] = {"equal": same, "differences": [] if same else ["discrete outcome"]}
        ok = ok and same
    return _report(a, out, ok, f"{name}: {len(coord.paths)} kinematic vehicles")


def _run_world(a: argparse.Namespace) -> int:
    from cpad.errors import InputError

    from ..scenario import load_scenario
    from .compare import compare_outcomes
    from .world import run_world_fleet

    if not pathlib.Path(a.scenario).exists():
        raise FileNotFoundError(f"{a.scenario}: no such scenario file")
    scn = load_scenario(a.scenario)
    if scn.policy not in (None, "cpad"):
        raise InputError(f"{a.scenario}: policy {scn.policy!r}: only 'cpad' runs as a fleet")
    if scn.motion_structure.get("enabled"):
        print(f"cpad fleet: {scn.name}: the [motion_structure] loop does not run over the fleet "
              "yet (no replanning; learned obstacles only from mission code, "
              "ArbiterService.add_obstacles); as with --no-motion-structure", file=sys.stderr)
    seed = scn.seed if a.seed is None else a.seed
    out = run_world_fleet(scn, seed=seed, procs=a.procs, loss=a.loss, delay=a.delay,
                          auth=not a.no_auth, wall_timeout=a.wall_timeout)
    fleet = out.parts["fleet"]
    fleet.update(mode="sim2d", procs=a.procs)
    ok = out.ok and not fleet["timed_out"]
    if a.compare:
        from ..runner import run_scenario

        ref = run_scenario(scn, seed=seed, motion_structure=False).result
        diffs = compare_outcomes(out, ref, dt=scn.dt)
        fleet["compare"] = {"equal": not diffs, "differences": diffs, "in_process": ref}
        ok = ok and not diffs
        for d in diffs:
            print(f"cpad fleet: differs: {d}", file=sys.stderr)
    return _report(a, out, ok, f"{scn.name}: {len(out.robots)} vehicles in the sim2d world")


def _run_realtime(a: argparse.Namespace) -> int:
    from cpad.errors import InputError

    from ..scenario import load_scenario
    from .free import run_scenario_free

    if not a.procs:
        raise InputError("--realtime needs --procs (every robot its own process)")
    if a.kinematic or a.compare:
        raise InputError("--realtime runs each robot's own driver: no --kinematic, no --compare")
    if not pathlib.Path(a.scenario).exists():
        raise FileNotFoundError(f"{a.scenario}: no such scenario file")
    scn = load_scenario(a.scenario)
    server, kw = None, {}
    if getattr(a, "live", None) is not None:
        from ..live.fleet import FleetView
        from ..live.hub import Hub
        from ..live.server import LiveServer, read_token
        from ..runner import build_coordination

        hub = Hub()
        kw["observe"] = FleetView(hub, scn, build_coordination(scn))
        server = LiveServer(hub, host=a.live_host, port=a.live,
                            token=read_token(a.token_file)).start()
        print(f"live view: {server.url}#token={server.token}")
    try:
        out = run_scenario_free(scn, seed=a.seed, emulate=not a.no_emulate, loss=a.loss,
                                delay=a.delay, auth=not a.no_auth,
                                wall_timeout=min(a.wall_timeout, 30.0 + (
                                    float(scn.dispatch.get("horizon", 600.0)) if scn.lifelong
                                    else scn.duration)), **kw)
        if server is not None:
            from ..live.server import wait_serving

            wait_serving(a.live_linger)
    finally:
        if server is not None:
            server.stop()
    f = out.parts["fleet"]
    f["procs"] = True
    ok = out.ok and not f["timed_out"]
    kinds = ", ".join(f"{r} {d}" + (" (emulated)" if r in f["emulated"] else "")
                      for r, d in f["drivers"].items())
    return _report(a, out, ok, f"{scn.name}: free-running ({kinds})")


def _report(a: argparse.Namespace, out: Any, ok: bool, what: str) -> int:
    """The one-line outcome of ``cpad fleet`` (and its JSON); the exit status."""
    f = out.parts["fleet"]
    arrived = sum(r.arrived for r in out.robots.values())
    print(f"{what}, sim {out.sim_time:.1f} s in {f['wall_time']:.1f} s wall, arrived "
          f"{arrived}/{len(out.robots)}, collisions {out.collisions}, region violations "
          f"{out.region_violations}, deadlock {out.deadlock}"
          + (f", equal to in-process: {f['compare']['equal']}" if "compare" in f else ""))
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(out.to_dict(), indent=1, default=str))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
