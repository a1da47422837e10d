"""The examples run as they are; golden discrete outcomes; the paper's figures; bad files; CLI."""

from __future__ import annotations

import json
import runpy
import subprocess
import sys

import pytest

from sim2d.cli import main
from sim2d.runner import Run, run_scenario
from sim2d.scenario import ScenarioError, load_scenario, parse_scenario

from conftest import EXAMPLES, ROOT

pytest.importorskip("pymunk")

EXAMPLE_FILES = ["intersection", "fig9_corridor", "fig10_moving_obstacle", "four_way", "convoy",
                 "warehouse_50", "ros_map"]
SLOW_EXAMPLES = {"warehouse_50", "fig10_moving_obstacle", "ros_map"}   # 5-40 s each


def _ok(res):
    assert res["collisions"] == 0, [e for e in res["events"] if e["kind"] == "contact"]
    assert not res["deadlock"]
    assert res["region_violations"] == 0
    assert all(r["arrived"] for r in res["robots"].values()), res["robots"]


class _Outcomes(dict):
    """Each example's outcome, run on first use (so a test of one example runs only it)."""

    def __missing__(self, name):
        self[name] = run_scenario(EXAMPLES / f"{name}.toml").result
        return self[name]


@pytest.fixture(scope="module")
def outcomes():
    return _Outcomes()


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_EXAMPLES
                                  else n for n in EXAMPLE_FILES])
def test_example_runs_to_completion_safely(outcomes, name):
    res = outcomes[name]
    _ok(res)
    for key in ("scenario", "seed", "sim_time", "collisions", "deadlock", "robots", "events"):
        assert key in res
    for r in res["robots"].values():
        assert set(r) >= {"arrived", "arrival_time", "waiting_time", "replans", "checkpoints_held"}


# Golden discrete outcomes: who entered each region first, who held where (and why).
GOLDEN = {
    "intersection": {"entries": {"0": ["A", "B"], "1": ["A", "C"]},
                     "held": {"A": [], "B": [], "C": ["owned by A"]}},
    "fig9_corridor": {"entries": {"0": ["A1", "A2"]},
                      "held": {"A1": [], "A2": ["hard: A1 to pass s=16.00"]}},
    "four_way": {"entries": {"0": ["north", "east"], "1": ["north", "west"],
                             "2": ["south", "east"], "3": ["south", "west"]},
                 "held": {"north": [], "south": [], "east": ["owned by south"],
                          "west": ["owned by north"]}},
}


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_golden_discrete_outcomes(outcomes, name):
    res = outcomes[name]
    assert res["entries"] == GOLDEN[name]["entries"]
    assert {r: [h[2] for h in v] for r, v in res["held"].items()} == GOLDEN[name]["held"]


def test_intersection_swap_event(outcomes):
    res = outcomes["intersection"]
    swaps = [e for e in res["events"] if e["kind"] == "swap"]
    assert [(e["robot"], e["other"], e["region"]) for e in swaps] == [("A", "B", 0)]


def test_fig9_a2_holds_at_the_hard_checkpoint_until_a1_is_inside():
    scn = load_scenario(EXAMPLES / "fig9_corridor.toml")
    seen = {}

    def watch(run: Run):
        for e in run.arbiter.events[len(seen.get("n", [])):]:
            if e.kind == "grant" and e.robot == "A2" and "a1_at_grant" not in seen:
                seen["a1_at_grant"] = run.arbiter.state("A1").s
                seen["a2_at_grant"] = run.arbiter.state("A2").s
        seen["n"] = list(run.arbiter.events)

    out = run_scenario(scn, setup=lambda run: run.hooks.append(watch))
    _ok(out.result)
    coord = out.coordination
    corridor = coord.regions[0]
    a2_cp = [cp for cp in coord.checkpoints if cp.robot == "A2"][0]
    assert a2_cp.kind.value == "hard"
    # A1 was inside the corridor, past s = 16 m, when A2 was let go
    assert seen["a1_at_grant"] >= 16.0 and corridor.on_a.contains(seen["a1_at_grant"])
    # and A2 had been waiting at its checkpoint
    assert abs(seen["a2_at_grant"] - a2_cp.s) < 0.1
    assert out.result["robots"]["A2"]["waiting_time"] > 1.0


def test_uncoordinated_baseline_collides_on_intersection():
    res = run_scenario(EXAMPLES / "intersection.toml", policy="none").result
    assert res["collisions_by_kind"]["robot-robot"] > 0


def test_same_seed_same_outcome():
    a = run_scenario(EXAMPLES / "fig10_moving_obstacle.toml", seed=3).result
    b = run_scenario(EXAMPLES / "fig10_moving_obstacle.toml", seed=3).result
    assert a == b


def test_mission_script_runs(capsys):
    out = runpy.run_path(str(EXAMPLES / "mission.py"))["main"]()
    assert out["collisions"] == 0
    assert all(out[r]["arrival_time"] is not None for r in ("scout1", "scout2", "scout3"))


# -- recording and replay ----------------------------------------------------------------------

def test_record_then_replay_gives_the_same_frames_and_summary(tmp_path):
    pytest.importorskip("mcap")
    from sim2d.recording import read_recording

    rec = tmp_path / "run.mcap"
    out = run_scenario(EXAMPLES / "intersection.toml", record=rec, keep_frames=0.05)
    back = read_recording(rec)
    assert back.summary["robots"] == out.result["robots"]
    assert back.summary["entries"] == out.result["entries"]
    assert len(back.frames) == len(out.frames) - 1  # the runner adds the final frame once more
    assert back.frames == out.frames[:-1]
    assert main(["replay", str(rec), "--summary", "--png", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").stat().st_size > 10_000


# -- bad scenario files ------------------------------------------------------------------------

BASE = """
format = 1
[world]
bounds = [0, 0, 20, 20]
obstacles = [{name = "wall", polygon = [[9, 0], [11, 0], [11, 12], [9, 12]]}]
[[robots]]
id = "a"
waypoints = [[1, 15], [19, 15]]
"""


def _write(tmp_path, text):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("edit, needles", [
    (lambda s: s.replace("format = 1", ""), ["format", "missing"]),
    (lambda s: s.replace("format = 1", "format = 2"), ["format", "2"]),
    (lambda s: s.replace('id = "a"', 'id = "a"\nradius = "big"'), ["robots[0].radius", "'big'"]),
    (lambda s: s.replace('id = "a"', 'id = "a"\nradius = -1'), ["robots[0].radius", "-1"]),
    (lambda s: s.replace('id = "a"', 'id = "a"\nspeeed = 1'), ["robots[0].speeed", "unknown key"]),
    (lambda s: s.replace("[world]", "[world]\ncolour = 1"), ["world.colour", "unknown key"]),
    (lambda s: s.replace("[[1, 15], [19, 15]]", "[[1, 5], [19, 5]]"),
     ["robots[0].waypoints", "wall", "through"]),
    (lambda s: s.replace("[[1, 15], [19, 15]]", "[[10, 5], [19, 15]]"),
     ["robots[0].waypoints[0]", "starts inside", "wall"]),
    (lambda s: s.replace("[[1, 15], [19, 15]]", "[[1, 15], [190, 15]]"),
     ["robots[0].waypoints[1]", "outside"]),
    (lambda s: s.replace("[[1, 15], [19, 15]]", "[[1, 15], [nan, 15]]"), ["waypoints[1]", "finite"]),
    (lambda s: s + "[coordination]\nhard = [{before = 'a', after = 'zz'}]\n",
     ["coordination.hard[0].after", "zz"]),
    (lambda s: s + "[coordination]\npolicy = 'yolo'\n", ["coordination.policy", "yolo"]),
    (lambda s: s.replace("bounds = [0, 0, 20, 20]", "bounds = [0, 0, 20]"), ["world.bounds"]),
    (lambda s: s + "[[people]]\nspeed = 1\n", ["people[0]", "route or file"]),
    (lambda s: s + "this is not toml", ["not valid TOML"]),
])
def test_bad_scenarios_give_one_line_errors(tmp_path, edit, needles):
    refused_in_one_line(_write(tmp_path, edit(BASE)), needles)


def refused_in_one_line(p, needles) -> None:
    """Loading ``p`` raises a ScenarioError of one line naming the file and each needle."""
    with pytest.raises(ScenarioError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg
    for n in needles:
        assert n in msg, msg


def test_cli_reports_bad_scenario_with_exit_2(tmp_path, capsys):
    p = _write(tmp_path, BASE.replace('id = "a"', 'id = "a"\nspeeed = 1'))
    assert main(["run", str(p)]) == 2
    err = capsys.readouterr().err
    assert "speeed" in err and str(p) in err and err.count("\n") == 1


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.toml")


def test_valid_base_parses():
    scn = parse_scenario(__import__("tomllib").loads(BASE), path="x.toml")
    assert scn.robots[0].id == "a" and scn.bounds == (0.0, 0.0, 20.0, 20.0)


# -- CLI ---------------------------------------------------------------------------------------

def test_cli_run_writes_design_json(tmp_path):
    out = tmp_path / "r.json"
    assert main(["run", str(EXAMPLES / "four_way.toml"), "--json", str(out), "--png",
                 str(tmp_path / "end.png"), "-q"]) == 0
    res = json.loads(out.read_text())
    assert res["scenario"] == "four_way" and res["seed"] == 0
    assert isinstance(res["events"], list) and all({"t", "robot", "kind"} <= set(e) for e in res["events"])
    assert (tmp_path / "end.png").exists()


def test_cli_plan_png_and_json(tmp_path):
    assert main(["plan", str(EXAMPLES / "fig9_corridor.toml"), "--png", str(tmp_path / "p.png"),
                 "--json", str(tmp_path / "c.json")]) == 0
    import cpad

    c = cpad.Coordination.from_json((tmp_path / "c.json").read_text())
    assert len(c.regions) == 1 and c.hard


def test_cli_sweep(tmp_path):
    csv = tmp_path / "s.csv"
    assert main(["sweep", str(EXAMPLES / "four_way.toml"), "--seeds", "2", "--jobs", "2",
                 "--csv", str(csv)]) == 0
    assert len(csv.read_text().strip().splitlines()) == 3


def test_console_script_help():
    r = subprocess.run([sys.executable, "-m", "sim2d.cli", "--help"], capture_output=True,
                       text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0 and "run" in r.stdout and "replay" in r.stdout


# -- the schema: every example as before, and the published JSON Schema ----------------------

def _as_before(scn) -> dict:
    """The scenario as the golden file holds it (written by the hand-written validator this
    package replaced): dataclass fields as JSON, less the fields added since."""
    import dataclasses

    d = dataclasses.asdict(scn)
    d["path"] = scn.path.name
    for p in d["people"]:
        p["file"] = None if p["file"] is None else str(p["file"])
    for r in d["robots"]:
        del r["start"], r["goal"]
    del d["map"], d["follow"], d["follow_gap"], d["dispatch"], d["tasks"], d["chargers"]
    return json.loads(json.dumps(d))


def test_every_example_parses_as_before_the_schema_library():
    golden = json.loads((ROOT / "tests" / "data" / "scenario_golden.json").read_text())
    files = sorted(EXAMPLES.glob("*.toml"))
    assert {p.name for p in files} >= set(golden)
    for p in files:
        if p.name in golden:
            assert _as_before(load_scenario(p)) == golden[p.name], p.name


def test_every_example_validates_against_the_json_schema():
    import tomllib

    from jsonschema_lite import validate
    from sim2d.scenario import scenario_json_schema

    schema = scenario_json_schema()
    json.dumps(schema)   # plain JSON
    assert schema["$schema"].endswith("2020-12/schema") and "format" in schema["$defs"][
        "ScenarioFile"]["required"]
    for p in sorted(EXAMPLES.glob("*.toml")):
        assert validate(tomllib.loads(p.read_text()), schema) == [], p.name


@pytest.mark.parametrize("edit, where", [
    (lambda d: d["robots"][0].update(speeed=1), "unknown key speeed"),
    (lambda d: d["robots"][0].update(radius=-1), "exclusiveMinimum"),
    (lambda d: d.update(dt=1e-9), "minimum"),
    (lambda d: d["robots"][0].update(lidar={"beams": 10**8}), "maximum"),
    (lambda d: d.update(format=2), "not one of"),
    (lambda d: d["world"].update(bounds=[0, 0, 1]), "minItems"),
    (lambda d: d.update(planning={"repiar": True}), "unknown key repiar"),
    (lambda d: d.update(occupancy={"x": 1}), "unknown key x"),
])
def test_json_schema_refuses_what_the_loader_refuses(tmp_path, edit, where):
    import tomllib

    from jsonschema_lite import validate
    from sim2d.scenario import scenario_json_schema

    d = tomllib.loads(BASE)
    edit(d)
    errs = validate(d, scenario_json_schema())
    assert errs
    try:
        import jsonschema  # noqa: F401 - its messages are its own
    except ImportError:
        assert any(where in e for e in errs), errs
    with pytest.raises(ScenarioError):
        parse_scenario(d, path="x.toml")


# -- ROS maps as static obstacles ------------------------------------------------------------

@pytest.mark.slow
def test_blocked_rectangles_cover_the_blocked_cells_exactly():
    from hypothesis import given, settings, strategies as st
    import numpy as np

    from sim2d.maps import blocked_rectangles

    @settings(derandomize=True, max_examples=100, deadline=None, database=None)
    @given(st.integers(1, 12), st.integers(1, 12), st.integers(0, 2**32 - 1),
           st.floats(0.0, 1.0))
    def check(h, w, seed, density):
        b = np.random.default_rng(seed).random((h, w)) < density
        rects = blocked_rectangles(b)
        cover = np.zeros((h, w), dtype=int)
        for x0, y0, x1, y1 in rects:
            assert 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h
            cover[y0:y1, x0:x1] += 1
        assert (cover == b).all()          # every blocked cell once, no free cell
        assert len(rects) <= b.sum()

    check()


def test_blocked_rectangles_stop_at_the_limit():
    import numpy as np

    import cpad
    from sim2d.maps import blocked_rectangles

    checker = (np.indices((200, 200)).sum(axis=0) % 2).astype(bool)   # 20000 lone cells
    with pytest.raises(cpad.InputError, match="MAX_OBSTACLES"):
        blocked_rectangles(checker)
    assert len(blocked_rectangles(np.ones((200, 200), dtype=bool))) == 1


def _write_map(tmp_path, occupied, *, origin=(-2.0, 1.0, 0.0), res=0.5, unknown=None):
    import numpy as np

    from occupancy import GridSpec
    from occupancy.io import write_map
    from occupancy.static_map import StaticMap

    occupied = np.asarray(occupied, dtype=bool)
    observed = np.ones_like(occupied) if unknown is None else ~np.asarray(unknown, dtype=bool)
    spec = GridSpec(res, occupied.shape[1], occupied.shape[0], origin)
    write_map(StaticMap(spec, occupied.astype(float), observed), tmp_path / "m.yaml")
    return tmp_path / "m.yaml"


@pytest.mark.slow
def test_map_obstacles_are_the_occupied_cells_in_the_world_frame(tmp_path):
    import numpy as np
    import shapely

    from occupancy.io import read_map
    from sim2d.maps import map_obstacles

    rng = np.random.default_rng(4)
    occ = rng.random((30, 40)) < 0.3
    unknown = np.zeros_like(occ)
    unknown[:5, :5] = True
    occ &= ~unknown
    for origin in [(-2.0, 1.0, 0.0), (3.0, -1.0, 0.7)]:
        path = _write_map(tmp_path, occ, origin=origin, unknown=unknown)
        sm = read_map(path)
        for free_unknown in (False, True):
            m = map_obstacles(path, unknown_is_free=free_unknown)
            solid = shapely.union_all([shapely.Polygon(o["polygon"]) for o in m.obstacles])
            iy, ix = np.indices(occ.shape)
            centres = sm.spec.cell_to_world(np.column_stack([ix.ravel(), iy.ravel()]))
            inside = shapely.contains_xy(solid, centres[:, 0], centres[:, 1]).reshape(occ.shape)
            want = occ | (unknown & (not free_unknown))
            assert (inside == want).all()
            assert abs(solid.area - want.sum() * 0.25) < 1e-6   # no overlap, nothing more
            assert len(m.obstacles) < want.sum()
        x0, y0, x1, y1 = m.bounds
        assert (x0, y0) <= (origin[0], origin[1]) and x1 > x0 and y1 > y0


def test_scenario_with_a_ros_map(tmp_path):
    import numpy as np

    occ = np.zeros((40, 60), dtype=bool)
    occ[:, :2] = occ[:, -2:] = occ[:2, :] = occ[-2:, :] = True   # walls
    occ[10:30, 28:32] = True                                       # a block in the middle
    _write_map(tmp_path, occ, origin=(0.0, 0.0, 0.0))
    text = ("format = 1\n[world]\nmap = 'm.yaml'\nboundary = false\n"
            "[[robots]]\nid = 'a'\nwaypoints = [[3, 3], [27, 3], [27, 17]]\n")
    p = tmp_path / "s.toml"
    p.write_text(text)
    scn = load_scenario(p)
    assert scn.map == tmp_path / "m.yaml"
    assert scn.bounds == (0.0, 0.0, 30.0, 20.0)   # the map's extent
    assert [o["name"] for o in scn.obstacles][:1] == ["map0"] and len(scn.obstacles) <= 6
    # the physics world and the pictures get them as static obstacles
    from sim2d.runner import build_world

    assert len(build_world(scn).static().obstacles) == len(scn.obstacles)
    # a path through the block is refused, naming the map's obstacle
    p.write_text(text.replace("[[3, 3], [27, 3], [27, 17]]", "[[3, 10], [27, 10]]"))
    with pytest.raises(ScenarioError, match=r"robots\[0\]\.waypoints: path of robot 'a' runs "
                       r"through obstacle 'map\d+'"):
        load_scenario(p)


def test_plan_png_draws_the_ros_map(tmp_path):
    assert main(["plan", str(EXAMPLES / "ros_map.toml"), "--png", str(tmp_path / "p.png")]) == 0
    import matplotlib.image

    img = matplotlib.image.imread(tmp_path / "p.png")
    # the depot's top-right unknown corner is an obstacle: dark where the map says so
    scn = load_scenario(EXAMPLES / "ros_map.toml")
    assert any(o["name"].startswith("map") for o in scn.obstacles) and len(scn.obstacles) == 16
    assert img.shape[0] > 100 and (img[..., :3].mean(axis=2) < 0.4).mean() > 0.05


# -- robots given as start and goal (for cpad.planning.plan_fleet) ----------------------------

def test_robots_given_as_start_and_goal():
    scn = load_scenario(EXAMPLES / "depot_start_goal.toml")
    assert [r.id for r in scn.to_plan] == ["A", "B", "C"] and scn.needs_planning
    a = scn.robot("A")
    assert a.waypoints is None and a.start == (2.0, 2.0) and a.goal == (25.0, 14.0)
    assert scn.planning == {"repair": True, "time_limit": 5.0}
    # robots with paths: start and goal are the path's ends, nothing to plan
    fig9 = load_scenario(EXAMPLES / "fig9_corridor.toml")
    assert not fig9.to_plan and not fig9.needs_planning
    assert all(r.start == r.waypoints[0] and r.goal == r.waypoints[-1] for r in fig9.robots)


def test_mixed_robots_and_repair(tmp_path):
    p = tmp_path / "mixed.toml"
    p.write_text(BASE + "[[robots]]\nid = 'b'\nstart = [1, 18]\ngoal = [19, 18]\n"
                 "[planning]\nrepair = false\n")
    scn = load_scenario(p)
    assert [r.id for r in scn.to_plan] == ["b"] and scn.robot("a").waypoints is not None
    p.write_text(BASE + "[planning]\nrepair = true\n")
    assert load_scenario(p).needs_planning


def test_json_schema_describes_the_keys_users_set_most():
    from sim2d.scenario import scenario_json_schema

    defs = scenario_json_schema()["$defs"]
    robot = defs["Robot"]["properties"]
    assert "[m]" in robot["radius"]["description"] and "start" in robot["waypoints"]["description"]
    assert "map_server" in defs["World"]["properties"]["map"]["description"]
    assert defs["Robot"]["additionalProperties"] is False


def test_motion_structure_options_are_checked_as_at_load():
    from sim2d.scenario import motion_structure_options

    ms = motion_structure_options({"enabled": True, "horizon": 12.0}, "f.toml")
    assert ms.enabled and ms.horizon == 12.0 and ms.period is None and ms.source == "lidar"
    with pytest.raises(ScenarioError, match=r"^f.toml: motion_structure.horizon: must be positive"):
        motion_structure_options({"horizon": -1}, "f.toml")
    with pytest.raises(ScenarioError, match=r"motion_structure.horizn: unknown key \(did you mean"):
        motion_structure_options({"horizn": 1}, "f.toml")


# -- [coordination] follow, follow_gap ---------------------------------------------------------

FOLLOW_CORRIDOR = """
format = 1
name = "follow_corridor"
duration = 90.0
deadlock_timeout = 20.0
[world]
bounds = [0.0, 0.0, 46.0, 24.0]
[coordination]
margin = 0.25
FOLLOW
[[robots]]
id = "lead"
waypoints = [[2, 20], [8, 12], [32, 12], [42, 20]]
[[robots]]
id = "back"
waypoints = [[2, 4], [8, 12], [32, 12], [42, 4]]
start_delay = 2.0
"""


@pytest.mark.parametrize("text, needles", [
    ("follow = 'yes'", ["coordination.follow", "'yes'"]),
    ("follow = 1", ["coordination.follow", "1"]),
    ("follow = true\nfollow_gap = -1.0", ["coordination.follow_gap", "-1"]),
    ("follow = true\nfollow_gap = nan", ["coordination.follow_gap", "nan"]),
    ("follow = true\nfollow_gap = 1e9", ["coordination.follow_gap", "MAX_COORD"]),
    ("follow = true\nfollow_gap = 'far'", ["coordination.follow_gap", "'far'"]),
    ("folow = true", ["coordination.folow", "unknown key"]),
])
def test_bad_follow_keys_give_one_line_errors(tmp_path, text, needles):
    refused_in_one_line(_write(tmp_path, FOLLOW_CORRIDOR.replace("FOLLOW", text)), needles)


def test_follow_keys_reach_the_builder_and_the_schema(tmp_path):
    from sim2d.runner import build_coordination
    from sim2d.scenario import scenario_json_schema

    off = load_scenario(_write(tmp_path, FOLLOW_CORRIDOR.replace("FOLLOW", "")))
    assert (off.follow, off.follow_gap) == (False, 1.0)
    on = load_scenario(_write(tmp_path, FOLLOW_CORRIDOR.replace(
        "FOLLOW", "follow = true\nfollow_gap = 0.7")))
    assert (on.follow, on.follow_gap) == (True, 0.7)
    c_on, c_off = build_coordination(on), build_coordination(off)
    assert c_on.follow and c_on.follow_gap == 0.7 and not c_off.follow
    shared = [r.id for r in c_on.regions if c_on.may_share(r.id)]
    assert shared and not any(c_off.may_share(r.id) for r in c_off.regions)
    props = scenario_json_schema()["$defs"]["Coordination"]["properties"]
    assert props["follow"]["type"] == "boolean" and props["follow"]["default"] is False
    assert props["follow_gap"]["minimum"] == 0 and "[m]" in props["follow_gap"]["description"]


def _release(res, robot, region):
    return next(e["t"] for e in res["events"]
                if e["kind"] == "release" and e["robot"] == robot and e["region"] == region)


def _grant(res, robot):
    return next(e["t"] for e in res["events"] if e["kind"] == "grant" and e["robot"] == robot)


@pytest.mark.slow
def test_follow_lets_the_robot_behind_into_the_corridor_while_the_leader_is_inside(tmp_path):
    """``cpad run --json`` of a corridor both robots drive in the same direction: with
    ``follow = true`` the one behind is granted the corridor while the leader is in it and
    leaves it less than its own crossing time after the leader (so both were inside at once),
    never held; with ``follow = false`` it is held ("owned by lead") until the leader has
    left, and the region is never shared."""
    runs = {}
    for follow in ("true", "false"):
        scn = _write(tmp_path, FOLLOW_CORRIDOR.replace("FOLLOW", f"follow = {follow}"))
        out, coord = tmp_path / f"{follow}.json", tmp_path / f"{follow}.coord.json"
        assert main(["-q", "plan", str(scn), "--json", str(coord)]) == 0
        assert main(["-q", "run", str(scn), "--json", str(out)]) == 0
        res, c = json.loads(out.read_text()), json.loads(coord.read_text())
        _ok(res)
        (reg,) = [r for r in c["regions"] if r["kind"] == "same_direction"]
        assert res["entries"][str(reg["id"])] == ["lead", "back"]
        on_back = reg["on_a"] if reg["a"] == "back" else reg["on_b"]
        crossing = (on_back[1] - on_back[0]) / 1.0        # [s] at its top speed, 1 m/s
        runs[follow] = res, reg["id"], crossing
    res, rid, crossing = runs["true"]
    lead_out, back_out = _release(res, "lead", rid), _release(res, "back", rid)
    assert crossing > 15.0
    assert _grant(res, "back") < lead_out                  # let in with the leader inside
    assert back_out - crossing < lead_out                  # so it was inside before lead left
    assert res["held"]["back"] == [] and res["robots"]["back"]["waiting_time"] == 0.0
    res_off, rid, _ = runs["false"]
    assert [h[2] for h in res_off["held"]["back"]] == ["owned by lead"]
    assert _grant(res_off, "back") >= _release(res_off, "lead", rid)
    assert res_off["robots"]["back"]["waiting_time"] > 10.0
    assert (res["robots"]["back"]["arrival_time"]
            < res_off["robots"]["back"]["arrival_time"] - 10.0)
