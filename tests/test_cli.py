"""The ``cpad`` command tree: one parser, global options anywhere, plugins by entry point,
light to build, printing only in the CLI layer."""

from __future__ import annotations

import ast
import importlib
import json
import pathlib
import subprocess
import sys

import pytest

import sim2d.cli as cli
from sim2d.cli import build_parser, main

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def test_every_command_is_a_module_with_add_parser_and_run():
    for name, target in cli.COMMANDS.items():
        mod = importlib.import_module(target)
        assert callable(mod.add_parser) and callable(mod.run), name
    ap = build_parser()
    help_text = ap.format_help()
    for name in cli.COMMANDS:
        assert name in help_text


@pytest.mark.parametrize("argv", [["-v", "paths", "--help"], ["paths", "-v", "--help"],
                                  ["-q", "run", "--help"], ["--verbose", "sweep", "--help"]])
def test_global_options_before_and_after_the_subcommand(argv, capsys):
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: cpad {argv[1] if argv[0].startswith('-') else argv[0]}")


def test_global_options_reach_nested_subcommands(tmp_path):
    model = tmp_path / "m.json"
    model.write_text("{}")
    ap = build_parser()
    a = ap.parse_args(["paths", "show", str(model), "-vv", "-q"])
    assert a.verbose == 2 and a.quiet is True and a.command == "paths"
    a = ap.parse_args(["-v", "paths", "show", str(model)])
    assert a.verbose == 1 and a.quiet is False
    a = ap.parse_args(["paths", "show", str(model)])
    assert a.verbose == 0 and a.quiet is False


def test_verbose_before_fleet_reaches_the_fleet_parser(tmp_path, capsys):
    # regression: "cpad -v fleet X" was "unrecognized arguments" (argv was intercepted)
    assert main(["-v", "fleet", str(tmp_path / "nope.toml")]) == 2
    err = capsys.readouterr().err
    assert "nope.toml" in err and "unrecognized" not in err
    assert main(["fleet", "--help"]) == 0
    assert "usage: cpad fleet" in capsys.readouterr().out


def test_no_command_and_unknown_command_are_one_line_errors(capsys):
    assert main([]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "COMMAND" in err
    assert main(["frobnicate"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "frobnicate" in err


def _plugin(tmp_path, monkeypatch, eps: dict[str, str]):
    """A distribution on sys.path whose entry points of group cpad.cli are ``eps``, found by
    importlib.metadata as an installed one would be."""
    (tmp_path / "cpad_hello_plugin.py").write_text(
        "def add_parser(sub):\n"
        "    p = sub.add_parser('hello', help='say hello')\n"
        "    p.add_argument('who')\n"
        "    return p\n"
        "def run(args):\n"
        "    print(f'hello {args.who} (verbose {args.verbose})')\n"
        "    return 0\n")
    info = tmp_path / "cpad_hello_plugin-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: cpad-hello-plugin\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        f"[{cli.ENTRY_POINT_GROUP}]\n" + "".join(f"{n} = {v}\n" for n, v in eps.items()))
    monkeypatch.syspath_prepend(str(tmp_path))


def test_a_plugin_adds_a_subcommand_through_the_entry_point_group(tmp_path, monkeypatch, capsys):
    _plugin(tmp_path, monkeypatch, {"hello": "cpad_hello_plugin"})
    assert main(["-v", "hello", "world"]) == 0
    assert capsys.readouterr().out == "hello world (verbose 1)\n"


def test_a_broken_or_clashing_plugin_leaves_the_other_commands_working(tmp_path, monkeypatch,
                                                                        caplog, capsys):
    (tmp_path / "cpad_bad_parser.py").write_text(
        "def add_parser(sub):\n"
        "    p = sub.add_parser('clash')\n"
        "    p.add_argument('-v')       # taken by the global --verbose\n"
        "    return p\n"
        "def run(args):\n"
        "    return 0\n")
    _plugin(tmp_path, monkeypatch, {"broken": "cpad_no_such_plugin", "run": "cpad_hello_plugin",
                                    "clash": "cpad_bad_parser"})
    ap = build_parser()
    assert "no_such_plugin" in caplog.text and "'run'" in caplog.text
    assert "cpad_bad_parser.add_parser failed" in caplog.text
    assert "broken" not in ap.format_help()
    assert main(["run", "--help"]) == 0
    assert "usage: cpad run" in capsys.readouterr().out
    assert main(["clash"]) == 2
    assert "failed to load" in capsys.readouterr().err


def test_building_the_tree_loads_no_heavy_module():
    heavy = ["pymunk", "ompl", "matplotlib", "cv2", "pymavlink", "can", "cantools", "zenoh",
             "mcap", "shapely", "tqdm"]
    code = ("import sys; from sim2d.cli import build_parser; build_parser(); "
            f"print(','.join(m for m in {heavy!r} if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""


def test_schema_scenario_names_the_missing_function_or_prints_json(monkeypatch, capsys):
    import sim2d.scenario

    if not hasattr(sim2d.scenario, "scenario_json_schema"):
        assert main(["schema", "scenario"]) == 2
        assert "scenario_json_schema" in capsys.readouterr().err
    doc = {"$schema": "https://json-schema.org/draft/2020-12/schema", "type": "object"}
    monkeypatch.setattr(sim2d.scenario, "scenario_json_schema", lambda: doc, raising=False)
    assert main(["schema", "scenario"]) == 0
    assert json.loads(capsys.readouterr().out) == doc


# Modules that may print: the command line. sim2d/fleet.py holds the fleet's CLI until it
# moves to sim2d/fleet/cli.py.
_MAY_PRINT = ("sim2d/cli/", "sim2d/fleet/cli.py", "sim2d/fleet/node_cli.py",
              "sim2d/fleet/dispatch_cli.py", "sim2d/fleet.py")


def test_only_the_cli_layer_prints():
    offenders = []
    for pkg in ("cpad", "occupancy", "motion_structure", "perception", "vehicles", "sim2d"):
        for f in (ROOT / pkg).rglob("*.py"):
            rel = f.relative_to(ROOT).as_posix()
            if rel.startswith(_MAY_PRINT) or rel in _MAY_PRINT:
                continue
            for node in ast.walk(ast.parse(f.read_text(), rel)):
                if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                        and node.func.id == "print"):
                    offenders.append(f"{rel}:{node.lineno}")
    assert offenders == []


def test_console_script_module_runs():
    r = subprocess.run([sys.executable, "-m", "sim2d.cli", "-v", "paths", "--help"],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0 and "learn" in r.stdout


# -- one outcome type --------------------------------------------------------------------------

def test_cpad_run_json_is_the_outcome_of_run_scenario(tmp_path):
    from cpad.outcome import OUTCOME_KEYS, Outcome
    from sim2d.runner import run_scenario

    out = tmp_path / "r.json"
    assert main(["-q", "run", str(EXAMPLES / "intersection.toml"), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert tuple(doc) == OUTCOME_KEYS
    ref = run_scenario(EXAMPLES / "intersection.toml").outcome
    assert isinstance(ref, Outcome) and ref.ok
    assert doc == json.loads(json.dumps(ref.to_dict()))
    assert Outcome.from_dict(doc).to_dict() == doc
    assert doc["entries"] == {"0": ["A", "B"], "1": ["A", "C"]}


def test_executor_result_is_an_outcome_and_keeps_its_extra_fields():
    import cpad
    from cpad.executor import Executor
    from cpad.outcome import OUTCOME_KEYS

    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]}, 0.5)
    res = Executor(c, seed=3, start_delay=2.0).run()
    o = res.outcome("cross", parts={"note": "x"})
    d = o.to_dict()
    assert tuple(d)[:len(OUTCOME_KEYS)] == OUTCOME_KEYS and d["note"] == "x"
    assert o.ok and o.seed == 3 and o.makespan == res.makespan
    assert d["collisions_by_kind"] == {"robot-robot": 0, "robot-obstacle": 0, "robot-person": 0}
    assert {r: v.arrived for r, v in o.robots.items()} == res.arrived
    assert sum(v.checkpoints_held for v in o.robots.values()) == sum(len(h) for h in o.held.values()) >= 1
    assert [e["kind"] for e in d["events"]].count("arrive") == 2
    assert res.min_clearance > 0 and res.occupancy          # still there beside the outcome


def test_a_failed_kinematic_vehicle_stops_dead_where_it_is():
    import cpad
    from cpad.executor import Executor
    from cpad.kinematic import KinematicVehicle

    moving = []
    for stop in ("emergency_stop", "stop_dead"):
        v = KinematicVehicle(cpad.Path([(0, 0), (20, 0)]), max_speed=2.0)
        v.follow(v.path, 2.0)
        for _ in range(30):
            v.step(0.1)
        s = v.progress
        getattr(v, stop)()
        v.step(0.1)
        moving.append(v.progress - s)
        assert v.status().state.value == "stopped"
    assert moving[0] > 0.05 and moving[1] == 0.0           # braking rolls on; a failure does not
    c = cpad.build({"a": [(0, 0), (20, 0)], "b": [(10, -10), (10, 10)]}, 0.5)
    ex = Executor(c, seed=0, fail={"a": 3.0}, deadlock_timeout=5.0)
    res = ex.run(t_max=30.0)
    assert ex.vehicles["a"].speed() == 0.0 and not res.arrived["a"]


# -- progress ----------------------------------------------------------------------------------

class _Terminal:
    """A stderr that says it is a terminal (tqdm draws on it)."""

    def __init__(self):
        self.text = ""

    def isatty(self):
        return True

    def write(self, s):
        self.text += s

    def flush(self):
        pass


def test_progress_draws_on_a_terminal_only_and_never_with_quiet(monkeypatch):
    import argparse

    from sim2d.cli.options import progress, ticker

    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    with progress(argparse.Namespace(quiet=False), total=None, desc="sim", unit="s") as bar:
        tick = ticker(bar)
        for t in (1.0, 2.5, 10.0):
            tick(t, 10.0)
        assert not bar.disable and bar.total == 10.0 and bar.n == 10.0
    assert "sim" in term.text
    term.text = ""
    with progress(argparse.Namespace(quiet=True), total=3, desc="quiet") as bar:
        bar.update(3)
        assert bar.disable
    assert term.text == ""
    monkeypatch.undo()
    with progress(argparse.Namespace(quiet=False), total=3, desc="pipe") as bar:
        assert bar.disable                              # pytest's stderr is no terminal


def test_sweep_on_a_pipe_prints_the_table_and_no_bar(tmp_path, capsys):
    csv = tmp_path / "s.csv"
    assert main(["sweep", str(EXAMPLES / "intersection.toml"), "--seeds", "2", "--jobs", "1",
                 "--csv", str(csv)]) == 0
    out, err = capsys.readouterr()
    assert err == "" and "2 seeds" in out
    rows = csv.read_text().splitlines()
    assert rows[0].startswith("seed,") and [r.split(",")[0] for r in rows[1:]] == ["0", "1"]


def test_learning_in_chunks_for_the_bar_learns_the_same_model(tmp_path):
    import numpy as np

    from motion_structure import VirtualPathModel, lane_walkers
    from sim2d.cli.paths import _Input

    tr = lane_walkers([[(0, 5), (20, 5)], [(10, 0), (10, 10)]], duration=120.0, dt=0.4,
                      rate=0.15, seed=1)
    path = tmp_path / "walkers.txt"
    inp = _Input.__new__(_Input)
    inp.path, inp.t, inp.xy = path, tr.t, tr.xy
    inp.size, inp.frames = np.full(len(tr), tr.size), tr.frame_times()

    def learn(chunk):
        m = VirtualPathModel(bounds=(-1, -1, 21, 11))
        if chunk is None:
            m.fit_arrays(inp.t, inp.xy, inp.size, frame_times=inp.frames, finalize=False)
        else:
            for t, xy, size, frames in inp.chunks(chunk):
                m.fit_arrays(t, xy, size, frame_times=frames, finalize=False)
        m.finalize()
        m.save(tmp_path / "m.json")
        return (tmp_path / "m.json").read_text()

    whole = learn(None)
    assert len(whole) > 1000
    assert learn(1) == learn(7) == learn(10_000) == whole


def test_verbose_and_quiet_set_the_log_level_for_the_command_only(tmp_path, monkeypatch):
    import logging

    import sim2d.cli.schema as schema

    seen = []
    monkeypatch.setattr(schema, "run", lambda args: seen.append(logging.getLogger().level) or 0)
    before = logging.getLogger().level
    assert main(["-vv", "schema", "scenario"]) == 0
    assert main(["schema", "scenario", "-q"]) == 0
    assert main(["schema", "scenario"]) == 0
    assert seen == [logging.DEBUG, logging.ERROR, logging.WARNING]
    assert logging.getLogger().level == before
