"""What the red-team check (benchmarks/redteam_certificate.py) found getting past the
certificate, each shrunk to a small case: run-time changes on a running arbiter (a section
granted whole over a region another robot holds, a region of a robot's own start released, a
replanned robot standing in a new region it does not hold, a path from elsewhere), and the
Executor's region monitor reading a stale table."""

from __future__ import annotations

import pytest

import cpad
from cpad.executor import Executor
from cpad.runtime import Arbiter, ReplanRefused, RobotReport

# a crossing of r0 and r2 (region 0; r2 goes first) and an obstacle's band over r0's start,
# which merges r0's stretch up to region 0 into one section whose hold point is s = 0
CROSS = {"r0": [(3.603, 0.936), (5.995, 2.604)],
         "r2": [(6.065, 0.34), (4.295, 6.852), (1.563, 3.857)]}
PERSON = {"o": cpad.ObstaclePath([(3.392, 8.744), (4.188, 0.82)], 0.6)}


def _owners(arb):
    return {rid: set(who) for rid, who in arb.owner.items() if who}


def exclusive_owned_once(arb) -> None:
    for rid, who in _owners(arb).items():
        if not arb.coord.may_share(rid):
            assert len(who) <= 1, (rid, who)


def test_a_section_that_grows_under_a_robot_is_not_granted_over_a_held_region():
    c = cpad.build(CROSS, 0.5, margin=0.0, stopping_distance=0.5)
    arb = Arbiter(c)
    arb.update(0.0, [RobotReport("r0", 0.0, 0.0), RobotReport("r2", 0.0, 0.0)])
    assert 0 in arb.state("r2").owned           # r2 holds the crossing
    arb.update(0.1, [RobotReport("r0", 0.08, 1.0), RobotReport("r2", 0.0, 0.0)])
    arb.add_obstacles(PERSON)                  # r0 is past its new section's hold point
    exclusive_owned_once(arb)
    assert 0 not in arb.state("r0").owned
    d = arb.update(0.2, [RobotReport("r0", 0.1, 1.0), RobotReport("r2", 0.0, 0.0)])
    assert d["r0"].limit < c.paths["r0"].length   # it is held, not sent through
    exclusive_owned_once(arb)


def test_a_robot_standing_at_its_start_in_a_region_keeps_it_through_a_change():
    # r1 starts inside region 0 (its initial owner) and has not moved; an obstacle added
    # elsewhere on its path must not take the region from it while r0 waits for it
    c = cpad.build({"r0": [(-1.402, 0.206), (6.598, 0.206)],
                    "r1": [(1.214, -0.099), (9.214, -0.099)]}, 0.3, margin=0.0,
                   stopping_distance=2.0)
    arb = Arbiter(c)
    arb.update(0.0, [RobotReport("r0", 0.0, 0.0), RobotReport("r1", 0.0, 0.0)])
    assert arb.state("r1").owned == {0}
    arb.add_obstacles({"o": cpad.ObstaclePath([(9.513, 0.118), (3.444, 4.384)], 0.6)})
    assert 0 in arb.state("r1").owned
    d = arb.update(0.1, [RobotReport("r0", 0.0, 0.0), RobotReport("r1", 0.0, 0.0)])
    assert 0 not in arb.state("r0").owned and d["r0"].limit < 2.1


def test_a_replanned_robot_holds_the_regions_it_starts_in():
    # r1 stands on r0's lane (the initial owner of their region) and replans from there
    # across it: the new region it starts in is its own, r0 is not let in
    c = cpad.build({"r0": [(0, 0), (10, 0)], "r1": [(3, 0.5), (3, 5)]}, 0.3, margin=0.0)
    arb = Arbiter(c)
    arb.update(0.0, [RobotReport("r0", 0.0, 0.0), RobotReport("r1", 0.0, 0.0)])
    arb.replace_path("r1", [(3, 0.5), (3, -5)])
    mine = [g.id for g in arb.coord.regions if g.interval("r1").lo <= 1e-9]
    assert mine and set(mine) <= arb.state("r1").owned
    d = arb.update(0.1, [RobotReport("r0", 0.0, 1.0), RobotReport("r1", 0.0, 0.0)])
    exclusive_owned_once(arb)
    assert d["r0"].limit < 3.0


def test_a_replan_from_elsewhere_is_refused_naming_the_robot():
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]}, 0.5)
    arb = Arbiter(c)
    arb.update(0.0, [RobotReport("a", 0.0, 0.0), RobotReport("b", 0.0, 0.0)])
    with pytest.raises(ReplanRefused, match=r"replace_path\['a'\].*starts 3\.000 m from"):
        arb.replace_path("a", [(0, 3), (10, 3)])
    assert c.paths["a"].to_list() == [[0.0, 0.0], [10.0, 0.0]]   # nothing changed


def test_the_region_monitor_follows_a_changed_layout():
    # the arbiter builds a new region table at each change; a new dict may reuse a freed
    # one's id (and have its size): the monitor must read the new one, not a stale copy
    from cpad.executor import RegionMonitor

    c = cpad.build(CROSS, 0.5, margin=0.0, stopping_distance=0.5)
    reg = c.regions[0]

    class View:
        regions = {reg.id: reg}

        @staticmethod
        def progress(robot):
            return 1.5

    mon = RegionMonitor(c)
    for k in range(50):
        mon.observe(float(k), View)
        View.regions = None                          # freed, then a new one of one region
        View.regions = {reg.id + k + 1: type(reg)(reg.id + k + 1, reg.a, reg.b, reg.on_a,
                                                   reg.on_b, reg.kind, reg.obstacle)}
        c.regions = list(View.regions.values())
        c.forget_lookups()
    mon.observe(50.0, View)
    assert max(mon.entries) == reg.id + 50


def test_an_emergency_stop_never_ends_past_the_hold_point_it_was_braking_for():
    from cpad.kinematic import KinematicVehicle

    v = KinematicVehicle(cpad.Path([(0, 0), (10, 0)]), max_speed=1.0, max_decel=2.0)
    v.set_speed(1.0)
    v.follow(cpad.Path([(0, 0), (10, 0)]), 1.0)
    v.hold(2.0)
    while v.progress < 1.95:
        v.step(0.1)
    v.emergency_stop()              # a pause just before the hold point
    for _ in range(20):
        v.step(0.1)
    assert v.progress <= 2.0 + 1e-12


def test_a_paused_robot_at_its_trail_bound_does_not_overshoot_into_its_leader():
    # three robots rotating round a 2 x 2 block (a timed plan, trails on): a pause right
    # before a trail's bound used to carry r2 0.09 m past it, into r0
    plan = {"r0": [(0, 0), (1, 0), (1, 1), (0, 1)], "r1": [(1, 0), (1, 1), (0, 1), (0, 0)],
            "r2": [(1, 1), (0, 1), (0, 0), (1, 0)]}
    tp = cpad.from_timed_paths(plan, 0.45, margin=0.05, stopping_distance=0.25, trail=True)
    assert tp.ok
    res = Executor(tp.coordination, seed=17, speed_range=(0.8915523549585311, 1.1287784729352857),
                   start_delay=3.3464672841941527, pause_rate=0.036807994166427126,
                   pause_duration=(0.5, 4.0), deadlock_timeout=25.0).run()
    assert res.collisions == 0, (res.contacts, res.min_clearance)


def test_a_moving_robot_may_not_replan_onto_a_hold_point_it_cannot_stop_for():
    # c parks 1 m beside a's road; a, at 1 m/s, turns towards c's path: the new region
    # begins 0.4 m ahead, less than a's stopping distance
    c = cpad.build({"a": [(0, 0), (10, 0)], "c": [(1.5, 6), (1.5, 1.0)]}, 0.3,
                   stopping_distance=0.5)
    arb = Arbiter(c)
    arb.update(0.0, [RobotReport("a", 0.0, 0.0), RobotReport("c", 0.0, 0.0)])
    arb.update(0.1, [RobotReport("a", 1.0, 1.0), RobotReport("c", 0.0, 0.0)])
    new = [(1, 0), (1, 2), (5, 2)]
    with pytest.raises(ReplanRefused, match=r"moves at 1\.00 m/s.*stopping distance"):
        arb.replace_path("a", new)
    assert c.paths["a"].to_list() == [[0.0, 0.0], [10.0, 0.0]]
    arb.update(0.2, [RobotReport("a", 1.0, 0.0, "stopped"), RobotReport("c", 0.0, 0.0)])
    arb.replace_path("a", new)                 # standing, it may
    assert c.paths["a"].to_list()[0] == [1.0, 0.0]


def _replan_run(paths, change, seed, radius=0.3, stopping=2.0, **kw):
    """An Executor run with an obstacle added at change['t'] (removed 6 s later) and the
    robot's new path handed to its controller from where it stands, once it is outside every
    region it holds (as benchmarks/redteam_certificate.py does)."""
    c = cpad.build(paths, radius, margin=0.0, stopping_distance=stopping)
    ex = Executor(c, seed=seed, **kw)
    arb, update, r = ex.arbiter, ex.arbiter.update, change["robot"]
    st = {"o": False, "gone": False, "path": False}

    def wrapped(t, *a, **k):
        if t >= change["t"]:
            if not st["o"]:
                st["o"] = True
                arb.add_obstacles({"o": cpad.ObstaclePath(change["obstacle"],
                                                           change.get("radius", 0.6))})
            elif not st["gone"] and t >= change["t"] + 6.0:
                st["gone"] = True
                arb.remove_obstacles(["o"])
            if not st["path"] and not any(arb.inside(r, g) for g in arb.state(r).owned):
                st["path"] = True
                x, y = ex.vehicles[r].pose().as_array()[:2]
                ex.controllers[r].replan([(float(x), float(y)), *change["via"],
                                          change["goal"]])
        return update(t, *a, **k)

    arb.update = wrapped
    return ex.run(t_max=ex.bound() * 1.5 + 200.0)


def test_a_robot_that_replans_while_moving_stops_at_its_new_hold_point():
    # r0 replans at 1 m/s on the way; its new path crosses r1's: it used to drive on for a
    # cycle with no hold point and overshoot into the region r1 had been granted
    res = _replan_run({"r0": [(9.559, 4.826), (1.348, 9.581), (0.313, 3.127)],
                       "r1": [(3.554, 2.017), (8.6, 8.521), (1.37, 6.537)]},
                      {"robot": "r0", "t": 5.7, "via": [(6.371, 4.938), (1.914, 6.022)],
                       "goal": (7.348, 1.311), "obstacle": [(1.359, 3.486), (9.073, 5.48)]},
                      17, speed_range=(0.6, 1.4), start_delay=2.0, pause_rate=0.03,
                      pause_duration=(0.5, 4.0), deadlock_timeout=25.0)
    assert res.collisions == 0, (res.contacts, res.min_clearance)


def test_a_robot_standing_where_a_new_path_puts_a_region_owns_it():
    # a waits at s = 4.5 for the crossing b holds; c replans across a's road right where a
    # stands: the new region is a's (it is in it), c waits, and a still waits for b
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(6, -1.5), (6, 5)],
                    "c": [(4.9, -3), (4.9, -2.5)]}, 0.3, stopping_distance=0.5)
    arb = Arbiter(c)
    stand = lambda t, sa: [RobotReport("a", sa, 0.0, "stopped"), RobotReport("b", 0.0, 0.0),
                           RobotReport("c", 0.0, 0.0, "stopped")]
    arb.update(0.0, stand(0.0, 0.0))
    (ab,) = [g.id for g in c.regions if {g.a, g.b} == {"a", "b"}]
    assert ab in arb.state("b").owned
    arb.update(0.1, stand(0.1, 4.5))
    arb.replace_path("c", [(4.9, -3), (4.9, 3)])
    (ac,) = [g.id for g in arb.coord.regions if {g.a, g.b} == {"a", "c"}]
    assert arb.coord.region(ac).interval("a").lo < 4.5 < arb.coord.region(ac).interval("a").hi
    d = arb.update(0.2, stand(0.2, 4.5))
    assert ac in arb.state("a").owned and ac not in arb.state("c").owned
    assert d["c"].limit < arb.coord.region(ac).interval("c").lo
    exclusive_owned_once(arb)


def test_a_replan_that_leaves_others_without_a_live_order_is_refused():
    # r2's new path renumbers the regions of r1 and r3, whose goals park in each other's:
    # accepted, the layout was no longer live and r3 waited for ever; now refused, r2 drives
    # on with its old path and everyone arrives
    res = _replan_run(
        {"r0": [(9.81, 7.294), (4.032, 1.889)],
         "r1": [(9.525, 1.189), (2.436, 0.769), (7.238, 9.509), (5.568, 2.977)],
         "r2": [(9.638, 5.871), (9.601, 3.731), (1.456, 0.699)],
         "r3": [(4.333, 7.635), (4.689, 2.693), (9.005, 5.769), (6.027, 8.201)]},
        {"robot": "r2", "t": 4.9, "via": [(7.023, 0.994)], "goal": (4.751, 9.47),
         "obstacle": [(8.959, 6.038), (7.932, 6.632)], "radius": 0.2},
        17, radius=0.5, stopping=0.5, speed_range=(0.8915523549585311, 1.0643892364676428),
        start_delay=3.3464672841941527, pause_rate=0.036807994166427126,
        pause_duration=(0.5, 4.0), deadlock_timeout=25.0)
    assert res.collisions == 0 and not res.deadlock and res.all_arrived, res.arrived
