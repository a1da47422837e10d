"""The map-watching agent: flags the stretch of a robot's path that a learned person route
crosses, asks for replans, talks over a Transport, and feeds cpad.build obstacle paths."""

from __future__ import annotations

import json

import numpy as np
import pytest

import cpad
from cpad import InProcessTransport, Observation, Path
from motion_structure import (CheckpointNetwork, MapWatchingAgent, ObstacleReport,
                              VirtualPathModel, crossing_labels, lane_walkers)

# A person walks the route (5, -10) -> (5, 10) over and over; the robot drives y = 0.
ROUTE = [(5.0, -10.0), (5.0, 10.0)]
ROBOT_PATH = Path([(0.0, 0.0), (12.0, 0.0)])
CROSS_S = 5.0     # where the route crosses the robot's path [m]
BOUNDS = (-2.0, -11.0, 14.0, 11.0)


@pytest.fixture(scope="module")
def walks():
    return lane_walkers([ROUTE], duration=400.0, rate=0.15, seed=4)


def _feed(agent, walks):
    for t, batch in walks.timed_batches():
        agent.observe(batch, t=t)
    agent.flush()


@pytest.fixture(scope="module")
def agent(walks):
    ag = MapWatchingAgent(VirtualPathModel(bounds=BOUNDS), assess_every=50)
    ag.watch("a1", ROBOT_PATH)
    _feed(ag, walks)
    ag.model.finalize()
    return ag


def test_flags_the_crossing_stretch(agent):
    rep = agent.assess("a1")
    assert len(rep.stretches) == 1
    st = rep.stretches[0]
    assert st.interval.lo < CROSS_S < st.interval.hi
    assert st.interval.length < 6.0
    assert 0.5 < st.risk <= 1.0
    # ~0.15 walkers per second, each crossing once: about 1.5 in 10 s.
    assert 0.7 < st.expected_crossings < 2.5
    assert not rep.replan


def test_obstacle_paths_cross_the_robot_path(agent):
    from shapely.geometry import LineString

    st = agent.assess("a1").stretches[0]
    assert st.obstacles
    robot = LineString(ROBOT_PATH.points)
    for o in st.obstacles:
        assert isinstance(o, cpad.ObstaclePath)
        line = LineString(o.path.points)
        assert line.distance(robot) <= o.radius
        d = o.path.points[-1] - o.path.points[0]
        assert d[1] > 0                           # along the walkers' direction (north)
        assert 0.8 < o.speed < 1.6 and 0.1 < o.radius < 1.0


def test_quiet_path_is_not_flagged(agent):
    agent.watch("a2", Path([(0.0, 8.0), (3.0, 8.0)]))
    try:
        assert agent.assess("a2").stretches == ()
    finally:
        agent.unwatch("a2")


def test_progress_past_the_crossing_clears_it(agent):
    agent.progress("a1", 8.0)
    try:
        assert agent.assess("a1").stretches == ()
    finally:
        agent.progress("a1", 0.0)


def test_replan_when_crossings_exceed_the_bound(walks):
    ag = MapWatchingAgent(VirtualPathModel(bounds=BOUNDS), replan_crossings=0.5, assess_every=50)
    got = []
    ag.on_report = got.append
    ag.watch("a1", ROBOT_PATH)
    _feed(ag, walks)
    assert got[0].stretches == ()                 # nothing learned when watching began
    assert got[-1].replan and got[-1].stretches
    assert ag.reports()["a1"].replan


def test_reports_only_on_change(walks):
    got = []
    ag = MapWatchingAgent(VirtualPathModel(bounds=BOUNDS), assess_every=10, on_report=got.append)
    ag.watch("a1", ROBOT_PATH)
    _feed(ag, walks)
    # One report on watch, one when the stretch first appears, few afterwards.
    assert 2 <= len(got) <= 6


def test_with_a_trained_network(walks, agent):
    rng = np.random.default_rng(1)
    net = CheckpointNetwork()
    c = rng.uniform(BOUNDS[:2], BOUNDS[2:], (600, 2))
    th = rng.uniform(0, np.pi, 600)
    u = np.column_stack([np.cos(th), np.sin(th)])
    p0, p1 = c - u, c + u
    y = crossing_labels(*walks.segments(), p0, p1, rng.uniform(0, 390, 600), 10.0)
    X = net.stretch_features(agent.model, p0, p1)
    net.fit(X[:400], y[:400])
    net.choose_threshold(X[400:], y[400:])
    ag = MapWatchingAgent(agent.model, net)
    rep = ag.watch("a1", ROBOT_PATH)
    assert rep.stretches and all(s.interval.lo < CROSS_S + 2 and s.interval.hi > CROSS_S - 2
                                 for s in rep.stretches)


def test_over_a_transport(walks):
    bus = InProcessTransport()
    ag = MapWatchingAgent(VirtualPathModel(bounds=BOUNDS), assess_every=50)
    ag.attach(bus)
    seen = []
    bus.subscribe("fleet/*/obstacle_report", lambda k, p: seen.append((k, json.loads(p))))
    ag.watch("a1", ROBOT_PATH)
    for t, batch in walks.timed_batches():
        if batch:
            bus.publish("fleet/a3/observations", json.dumps([o.to_dict() for o in batch]).encode())
        else:   # sim2d's ObservationBatch form carries the time of an empty frame
            bus.publish("fleet/a3/observations", json.dumps({"t": t, "observations": []}).encode())
    bus.publish("fleet/a3/observations", b"not json")          # dropped, counted
    ag.flush()
    rep = ag.assess("a1")
    assert rep.stretches and ag.dropped == 1
    assert ag.model.observed_time == pytest.approx(walks.frame_times()[-1] - walks.t[0], rel=0.01)
    assert seen and seen[0][0] == "fleet/a1/obstacle_report"
    last = ObstacleReport.from_dict(seen[-1][1])
    assert last.robot == "a1" and last.stretches
    assert last.stretches[0].obstacles[0].path.length > 1.0
    ag.close()
    ag.close()


def test_same_time_batches_join_and_old_ones_drop():
    ag = MapWatchingAgent(VirtualPathModel(), assess_every=1)
    ag.observe([Observation(0.0, (0, 0))])
    ag.observe([Observation(0.0, (5, 0))])              # another source, same time
    ag.observe([Observation(0.4, (0.4, 0)), Observation(0.4, (5.4, 0))])
    ag.observe([Observation(0.2, (1, 1))])              # late: dropped
    ag.flush()
    assert ag.model.n_pairs == 2 and ag.dropped == 1


def test_builder_puts_an_obstacle_checkpoint_before_the_stretch(agent):
    rep = agent.assess("a1")
    st = rep.stretches[0]
    coord = cpad.build({"a1": ROBOT_PATH}, {"a1": cpad.Footprint(0.5)},
                       obstacles=rep.obstacle_map())
    obstacle_regions = [r for r in coord.regions if r.obstacle]
    assert obstacle_regions
    on_robot = [r.interval("a1") for r in obstacle_regions]
    assert any(iv.lo < CROSS_S < iv.hi for iv in on_robot)
    cps = [c for c in coord.checkpoints if c.robot == "a1"
           and c.kind is cpad.CheckpointKind.OBSTACLE]
    assert cps, coord.checkpoints
    first = min(iv.lo for iv in on_robot)
    assert any(c.s <= first and c.s <= st.interval.hi for c in cps)
    # Obstacles keep the right of way.
    for r in obstacle_regions:
        assert coord.priority[r.id] != "a1"


def test_sim2d_person_route_end_to_end():
    """In the sim2d world a person walks one route back and forth for five minutes; the agent,
    fed the world's observations at 2.5 Hz, flags the crossing stretch of the robot's path
    and cpad.build puts an obstacle checkpoint before it."""
    pytest.importorskip("pymunk")
    from sim2d.world import World

    w = World(BOUNDS, dt=0.1, seed=3)
    w.add_person(ROUTE, at_end="reverse", speed=1.2)
    w.add_robot("a1", (0.0, 0.0, 0.0), 0.5, kind="diff", max_speed=1.0)
    # One walker crosses y = 0 about every 17 s: P(a crossing within 10 s) is about 0.45, so
    # this (cautious) mission flags stretches from risk 0.3.
    ag = MapWatchingAgent(VirtualPathModel(bounds=BOUNDS), assess_every=100, risk_threshold=0.3)
    ag.watch("a1", ROBOT_PATH)
    for step in range(3000):
        w.step()
        if step % 4 == 3:
            ag.observe(w.observations(), t=round(w.t, 6))
    ag.flush()
    ag.model.finalize()
    rep = ag.assess("a1")
    assert len(rep.stretches) == 1
    assert rep.stretches[0].interval.lo < CROSS_S < rep.stretches[0].interval.hi
    coord = cpad.build({"a1": ROBOT_PATH}, {"a1": cpad.Footprint(0.5)},
                       obstacles=rep.obstacle_map())
    cps = [c for c in coord.checkpoints if c.robot == "a1" and c.kind is cpad.CheckpointKind.OBSTACLE]
    assert cps and min(c.s for c in cps) < CROSS_S
