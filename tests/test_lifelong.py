"""Missions that never end (cpad.dispatch, Arbiter.join, sim2d.lifelong): joins while others
move, parked robots as obstacles, a lifelong run under delays, chargers, bad input."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

import cpad
from cpad.dispatch import Dispatcher, DispatchError, Energy, LifelongExecutor, TaskStream
from cpad.planning import FreeSpace
from cpad.runtime import Arbiter, RobotMode, RobotReport
from cpad.tasks import Task, TaskError, visit

ROOM = FreeSpace((0, 0, 20, 10), [[(8, 3), (12, 3), (12, 7), (8, 7)]])


def _arrived(arb, t, **where):
    return arb.update(t, [RobotReport(r, s, 0.0, "arrived") for r, s in where.items()])


# -- the join -----------------------------------------------------------------------------------

def test_a_parked_robot_joins_while_another_drives_and_the_mover_keeps_its_grant():
    c = cpad.build({"a": [(0, 0), (4, 0)], "b": [(8, -6), (8, 6)]}, 0.5)
    arb = Arbiter(c)
    arb.update(0.0, [RobotReport("a", 4.0, 0.0, "arrived"), RobotReport("b", 5.0, 1.0, "moving")])
    res = arb.join("a", [(4, 0), (14, 0)])           # crosses b's path ahead of b
    assert res.ok, res.reason
    (reg,) = [r for r in arb.coord.regions_of("a")]
    assert reg.other("a") == "b" and arb.progress("a") == 0.0
    d = arb.update(0.1, [RobotReport("a", 0.0, 0.0, "holding"), RobotReport("b", 5.2, 1.0, "moving")])
    # exactly one of them may be inside the crossing; b, moving and first there, goes on
    assert d["b"].limit == pytest.approx(arb.coord.paths["b"].length)
    assert d["a"].limit <= reg.on_a.lo + 1e-9
    assert [e.kind for e in arb.events].count("join") == 1


def test_a_join_through_a_parked_robot_is_refused_and_changes_nothing():
    c = cpad.build({"a": [(0, 0), (5, 0)], "b": [(-3, 6), (0, 6)]}, 0.5)
    arb = Arbiter(c)
    _arrived(arb, 0.0, a=5.0, b=3.0)
    before, n_events = json.dumps(arb.coord.to_dict(), sort_keys=True), len(arb.events)
    res = arb.join("b", [(0, 6), (5, 6), (5, -6)])   # straight through where a stands
    assert not res.ok and res.retry and "'a', parked there" in res.reason
    assert json.dumps(arb.coord.to_dict(), sort_keys=True) == before
    assert arb.progress("b") == pytest.approx(3.0)
    assert [e.kind for e in arb.events[n_events:]] == ["join_refused"]
    # around it instead: the dispatcher's planner keeps clear of the parked robot
    from cpad.dispatch import MapPaths

    leg = MapPaths(FreeSpace((-5, -8, 12, 8)), 0.5).plan((0, 6), (5, -6), avoid=[(5, 0, 0.8)])
    assert leg.ok
    assert min(math.dist(leg.path.point_at(s), (5, 0))
               for s in [k * 0.05 for k in range(int(leg.path.length / 0.05))]) >= 1.3
    assert arb.join("b", leg.path.points.tolist()).ok


def test_a_robot_starting_inside_a_region_someone_holds_waits_to_be_granted():
    c = cpad.build({"a": [(0, 0), (5, 0)], "b": [(5, -6), (5, 6)]}, 0.5)
    arb = Arbiter(c)
    # b drives through a's stand point: a (parked, forced to let b pass first) is not there yet
    arb.update(0.0, [RobotReport("a", 3.0, 0.0, "holding"), RobotReport("b", 5.5, 1.0, "moving")])
    assert "b" in arb.owner.get(c.regions[0].id, set())
    with pytest.raises(cpad.InputError, match="not parked"):
        arb.join("a", [(3, 0), (3, -5)])
    c2 = cpad.build({"a": [(0, 0), (4.9, 0)], "b": [(5, -6), (5, 6)]}, 0.5)
    arb2 = Arbiter(c2)
    arb2.update(0.0, [RobotReport("a", 0.0, 0.0, "holding"), RobotReport("b", 5.5, 1.0, "moving")])
    arb2.set_state([dataclasses.replace(arb2.state("a"), s=4.9, mode=RobotMode.ARRIVED)])
    res = arb2.join("a", [(4.9, 0), (0, 0)])         # starts in b's band, b inside it
    assert not res.ok and res.retry and "owned by ['b']" in res.reason
    arb2.update(1.0, [RobotReport("b", 12.0, 0.0, "arrived")])   # b has left
    assert arb2.join("a", [(4.9, 0), (0, 0)]).ok


# -- a lifelong run ------------------------------------------------------------------------------

def _four_in_a_room(**kw):
    starts = {"a": (2, 2), "b": (2, 8), "c": (18, 2), "d": (18, 8)}
    d = Dispatcher(starts, map=ROOM, radius=0.4, resolution=0.25, **kw)
    d.add_stream(TaskStream(rate=0.3, points=[(6, 1.5), (14, 1.5), (6, 8.5), (14, 8.5), (10, 9),
                                               (10, 1)], errands=2, service=(0.5, 2.0),
                            limit=12, seed=4))
    d.submit(visit("early", [(10, 8.5)], service=1.0))
    return d


@pytest.mark.slow
def test_a_lifelong_run_under_delays_has_no_contact_no_deadlock_and_accounts_for_every_task():
    d = _four_in_a_room()
    res = LifelongExecutor(d, seed=3, speed_range=(0.7, 1.0), pause_rate=0.02).run(horizon=150.0)
    assert res.collisions == 0 and res.region_violations == 0 and not res.deadlock
    tasks = res.tasks
    assert tasks["released"] == 13
    on = {v["task"] for v in d.table()["robots"].values()}
    for t in tasks["tasks"]:   # done, refused with a reason, or being done at the horizon
        assert t["finish"] is not None or t["refused"] or t["id"] in on, t
        assert t["finish"] is not None or t["refused"] or t["release"] > 60.0, t
        if t["finish"] is not None:
            assert t["release"] <= t["assignment"] <= t["start"] <= t["finish"]
            assert t["service"] > 0 and t["waiting"] >= 0
    assert tasks["finished"] >= 10
    assert tasks["throughput_per_hour"] == pytest.approx(tasks["finished"] / 150.0 * 3600, rel=1e-6)
    out = res.outcome("room").to_dict()
    assert out["tasks"]["finished"] == tasks["finished"] and out["collisions"] == 0


def test_a_standstill_is_a_deadlock_though_parked_robots_step_aside_meanwhile(monkeypatch):
    # The arbiter as it was after the redteam merge (a robot kept waiting for a region it has
    # passed, merged by another robot's join into the section it stands in, held by a robot
    # parked there; the join not refused for it): robots on their errands stand still for good
    # while a parked one is sent between two refuges (unstall) every ~22 s, which is no progress.
    def held(self, o, sec):
        return any(self.owner.get(rid, set()) - {o.id} for rid in sec.regions
                   if rid not in o.owned)
    monkeypatch.setattr(Arbiter, "_held_by_others", held)
    monkeypatch.setattr(Arbiter, "_held_regions", lambda self, o, sec: [])
    d = _four_in_a_room()
    ex = LifelongExecutor(d, seed=3, speed_range=(0.7, 1.0), pause_rate=0.02)
    res = ex.run(horizon=150.0)
    assert res.deadlock and res.sim_time < 150.0
    assert any(e["kind"] == "step_aside" and "unstall" in e.get("detail", "")
               for e in d.events)


def test_an_open_loop_lifelong_run_is_not_refused_its_legs_for_the_layout():
    # the baseline without coordination: its arbiter grants everything, so a leg's layout
    # problems (two robots starting in one region) do not refuse the replan
    d = _four_in_a_room(coordinate=False)
    res = LifelongExecutor(d, seed=3, policy="none", check_regions=False).run(horizon=40.0)
    assert sum(d.agents[r].legs for r in d.agents) >= 4 and res.tasks["finished"] >= 1


@pytest.mark.slow
def test_a_robot_low_on_energy_charges_before_its_next_leg_and_none_runs_out():
    d = Dispatcher({"a": (2, 2), "b": (2, 8)}, map=ROOM, radius=0.4, resolution=0.25,
                   chargers=[(1, 5)], energy=Energy(capacity=12.0, per_metre=0.3, per_second=0.01,
                                                    margin=1.0, charge_rate=4.0))
    for k in range(6):
        d.submit(visit(f"t{k}", [(17, 1.5 + 7 * (k % 2))], release=4.0 * k))
    res = LifelongExecutor(d, seed=1).run(horizon=150.0)
    e = res.tasks["energy"]
    assert e["charges"] >= 1 and e["stranded"] == [] and e["lowest"] > 0
    assert res.collisions == 0 and not res.deadlock and res.tasks["finished"] == 6


# -- bad input -----------------------------------------------------------------------------------

def test_bad_tasks_and_settings_are_named_or_refused_with_a_reason():
    d = Dispatcher({"a": (2, 2)}, map=ROOM, radius=0.4, queue_limit=2, resolution=0.25)
    with pytest.raises(TaskError, match=r"'off'.*errands\[0\].*off the map"):
        d.submit(visit("off", [(30, 5)]))
    with pytest.raises(TaskError, match=r"'wall'.*errands\[0\].*blocked"):
        d.submit(visit("wall", [(10, 5)]))
    for bad in (math.nan, -1.0):
        with pytest.raises(TaskError, match="release"):
            d.submit({"id": "r", "errands": [[3, 3]], "release": bad})
    d.submit(visit("ok", [(3, 3)]))
    with pytest.raises(TaskError, match="already used"):
        d.submit(visit("ok", [(4, 4)]))
    walled = FreeSpace((0, 0, 20, 10), [[(14, 0), (15, 0), (15, 10), (14, 10)]])
    d2 = Dispatcher({"a": (2, 2)}, map=walled, radius=0.4, resolution=0.25)
    d2.submit(visit("behind", [(18, 5)]))
    assert "unreachable" in d2.records["behind"].refused
    for k in range(4):                       # a stream faster than the fleet: a bounded queue
        d.submit(visit(f"q{k}", [(3 + k, 8)]))
    refused = [r.id for r in d.records.values() if r.refused]
    assert refused == ["q1", "q2", "q3"] and "queue full" in d.records["q3"].refused
    with pytest.raises(DispatchError, match=r"chargers\[0\].*no robot can reach"):
        Dispatcher({"a": (2, 2)}, map=walled, radius=0.4, chargers=[(18, 5)], energy=Energy())
    with pytest.raises(DispatchError, match="off the map"):
        Dispatcher({"a": (25, 2)}, map=ROOM, radius=0.4)
    with pytest.raises(DispatchError, match="allocation"):
        Dispatcher({"a": (2, 2)}, map=ROOM, allocation="best")
    with pytest.raises(cpad.InputError, match="backlog"):
        TaskStream(points=[(1, 1), (2, 2)])
    with pytest.raises(TaskError):
        Task.from_dict({"id": "s", "kind": "survey", "area": [[8.5, 3.5], [11.5, 3.5], [11.5, 6.5]],
                        "sensor": {"range": 2.0}}, map=ROOM)


# -- where a user meets it -----------------------------------------------------------------------

TINY = """
format = 1
name = "tiny_tasks"
seed = 1
dt = 0.05

[world]
bounds = [0.0, 0.0, 20.0, 10.0]
obstacles = [{polygon = [[8, 3], [12, 3], [12, 7], [8, 7]], name = "shelf"}]

[dispatch]
horizon = 40.0

[[robots]]
id = "a"
start = [2.0, 2.0]
radius = 0.4
vehicle = {kind = "diff"}

[[robots]]
id = "b"
start = [2.0, 8.0]
radius = 0.4
vehicle = {kind = "diff"}

[[tasks]]
id = "t1"
errands = [[16, 8], [16, 2]]
kind = "pick_and_drop"
service = 1.0

[[tasks]]
id = "t2"
errands = [{point = [6, 5], service = 1.0}]
release = 5.0
"""


def test_cpad_run_of_a_lifelong_scenario_writes_the_tasks_part(tmp_path):
    from sim2d.cli import main

    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    out = tmp_path / "o.json"
    assert main(["run", str(p), "--json", str(out), "-q"]) == 0
    doc = json.loads(out.read_text())
    assert doc["collisions"] == 0 and not doc["deadlock"] and doc["sim_time"] == pytest.approx(40.0, abs=0.1)
    rows = {t["id"]: t for t in doc["tasks"]["tasks"]}
    assert doc["tasks"]["finished"] == 2 and rows["t2"]["release"] == 5.0
    assert rows["t1"]["service"] == pytest.approx(2.0) and rows["t1"]["robot"] in ("a", "b")


@pytest.mark.parametrize("change, key", [
    (lambda t: t.replace('id = "a"\n', 'id = "a"\ngoal = [5.0, 5.0]\n'), "robots[0].goal"),
    (lambda t: t.split("[[tasks]]")[0], "tasks"),
    (lambda t: t.replace("horizon = 40.0\n", "horizon = 40.0\nenergy = {capacity = 10.0}\n"),
     "chargers"),
    (lambda t: t.replace("release = 5.0", "release = nan"), "tasks[1].release"),
    (lambda t: t.replace("[[16, 8]", "[[26, 8]"), "tasks"),
    (lambda t: t.replace("horizon = 40.0", "horizon = 40.0\ngenerator = {rate = 1.0, backlog = 2}"),
     "dispatch.generator"),
])
def test_bad_lifelong_scenarios_name_the_key(tmp_path, change, key):
    from sim2d.lifelong import make_dispatcher
    from sim2d.scenario import ScenarioError, load_scenario

    p = tmp_path / "bad.toml"
    p.write_text(change(TINY))
    with pytest.raises(ScenarioError, match=key.replace("[", r"\[").replace("]", r"\]")):
        make_dispatcher(load_scenario(p))


@pytest.mark.slow
def test_the_readme_block_runs_as_written():
    import pathlib
    import re

    text = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("## Missions that never end", 1)[1].split("\n## ", 1)[0]
    ns: dict = {}
    exec(compile(re.search(r"```python\n(.*?)```", section, re.S).group(1), "README.md", "exec"), ns)
    res = ns["res"]
    assert res.collisions == 0 and not res.deadlock and res.tasks["finished"] >= 3
