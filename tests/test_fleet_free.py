"""Free-running fleets: every node in its own wall-clock time, no lockstep clock.

In process: a lease or a link that runs out holds the robot at its hold point. Over real Zenoh
sessions on loopback (one process per robot, the arbiter deciding on its own timer): loss with
delay, clocks 0.5 s apart, a link cut for 2 s, garbage, oversized and spoofed messages, a
vehicle process killed inside a region and the arbiter killed and restarted. Invariants: never
two robots in one region, no double grant, a robot whose lease ran out at or before its hold
point, everybody alive arrives, a dead robot's region stays blocked (a stall: the run ends as
a deadlock naming who waits for whom). More faults: tests/test_fleet_faults.py.
"""

from __future__ import annotations

import time

import pytest

import cpad
from cpad import Footprint
from cpad.fleet import ArbiterService, FreeRunningNode, FramedVehicle, LossyTransport
from cpad.kinematic import KinematicVehicle
from cpad.transport import InProcessTransport
from cpad.vehicle import Pose


def crossing(speed=2.0):
    paths = {"a": [(0, 0), (12, 0)], "b": [(6, -8), (6, 8)]}
    return cpad.build(paths, {r: Footprint(0.5) for r in paths}, margin=0.2,
                      speeds={r: speed for r in paths})


def test_framed_vehicle_places_the_vehicle_frame_by_its_origin():
    path = cpad.Path([(0, 0), (4, 0)])
    inner = KinematicVehicle(path, max_speed=1.0)
    v = FramedVehicle(inner, (10.0, 5.0, 1.5707963267948966))
    v.follow(cpad.Path([(10, 5), (10, 9)]), 1.0)       # fleet frame: north from the origin
    assert inner.status().pose.x == pytest.approx(0.0) and inner.pose().y == pytest.approx(0.0)
    for _ in range(20):
        inner.step(0.1)
    p = v.pose()
    assert p.x == pytest.approx(10.0, abs=1e-9) and p.y > 5.5       # moved north in the fleet
    assert v.to_fleet(Pose(0.0, 0.0, 0.0)) == Pose(10.0, 5.0, pytest.approx(1.5707963267948966))


@pytest.mark.slow
def test_a_cut_link_holds_the_robot_at_its_hold_point_once_the_lease_runs_out():
    c = crossing(speed=1.0)
    base = InProcessTransport()
    svc = ArbiterService(c, base, lease=0.3, report_timeout=5.0)
    svc.run_every(0.02)
    link = LossyTransport(base)
    now = [0.0]
    veh = KinematicVehicle(c.paths["a"], max_speed=1.0, max_decel=4.0)
    node = FreeRunningNode("a", veh, c, link, rate=20, clock=lambda: now[0])
    other = FreeRunningNode("b", KinematicVehicle(c.paths["b"], max_speed=1.0), c, base,
                            rate=20, start_delay=1e6, clock=lambda: now[0])
    try:
        hold = c.sections_of("a")[0].hold_s
        link.cut(3600.0)                         # the link is down from the start
        for _ in range(200):
            now[0] += 0.05
            other.cycle()
            node.cycle()
            time.sleep(0.001)
        assert node.offline_cycles > 100
        assert veh.status().progress <= hold + 1e-6      # never past the hold point
        assert veh.status().progress == pytest.approx(hold, abs=0.05)
        link.cut(0.0)                            # restored: it gets its grant and goes on
        for _ in range(400):
            now[0] += 0.05
            other.cycle()
            node.cycle()
            time.sleep(0.002)
            if node.arrived:
                break
        assert node.arrived
    finally:
        svc.close()


def test_the_fleet_watch_counts_each_robots_waiting_and_holds_from_its_states():
    """A free-running robot that waits at its hold point for a slow one in the crossing: the
    fleet's outcome (the watch reading the nodes' states) has its waiting time and the hold,
    as the in-process run's controller counts them (issue 24: they were 0.0 and empty); a
    node that restarts counts from 0 again, and the watch keeps what it had."""
    from cpad.fleet import FleetKeys, encode
    from sim2d.fleet.free import _Watch

    paths = {"a": [(0, 0), (12, 0)], "b": [(6, -2), (6, 8)]}
    c = cpad.build(paths, {r: Footprint(0.5) for r in paths}, margin=0.2,
                   speeds={"a": 1.0, "b": 0.4})
    base = InProcessTransport()
    svc = ArbiterService(c, base, lease=1.0, report_timeout=5.0)
    svc.run_every(0.02)
    watch = _Watch(c, rate=20, deadlock_timeout=None)
    sub = base.subscribe(f"{FleetKeys().root}/state/*", watch.got)
    now = [0.0]
    nodes = {r: FreeRunningNode(r, KinematicVehicle(c.paths[r], max_speed=c.speeds[r]), c, base,
                                rate=20, clock=lambda: now[0]) for r in paths}
    try:
        for _ in range(800):
            now[0] += 0.05
            for n in nodes.values():
                n.cycle()
            time.sleep(0.001)
            if all(n.arrived for n in nodes.values()):
                break
        assert all(n.arrived for n in nodes.values())
        st = nodes["a"].ctl.stats
        assert st.waiting_time > 2.0 and st.checkpoints_held == 1, st
        with watch.lock:
            assert watch.waiting_time("a") == pytest.approx(st.waiting_time, abs=0.06)
            assert [h[1:] for h in watch.held["a"]] == [[s, w] for _, s, w in st.held_at]
            assert watch.waiting_time("b") == 0.0 and watch.held["b"] == []
            before = watch.waiting_time("a")
        # a's node restarted: its own count starts at 0; the watch adds, never loses
        base.publish(FleetKeys().state("a"), encode(
            "state", robot="a", t=now[0] + 0.05, s=12.0, speed=0.0, mode="arrived",
            waiting_time=0.5, checkpoints_held=1, last_hold=(0, "restarted")))
        with watch.lock:
            assert watch.waiting_time("a") == pytest.approx(before + 0.5)
            assert len(watch.held["a"]) == 1 + len(st.held_at)
    finally:
        sub.close()
        for n in nodes.values():
            n.close()
        svc.close()


# -- processes over Zenoh ---------------------------------------------------------------------

def _garbage(hub):
    """Another node's attacks through robot a's credentials: garbage, oversized, b's reports,
    and b's state (inside the crossing) on b's key (the router's ACL denies it) and on a's
    (the watch drops it): taken, either would make the watch see b inside region 0 early."""
    from cpad.fleet import FleetKeys, encode
    from cpad.zenoh_transport import ZenohTransport, zenoh_config

    keys = FleetKeys(hub.fleet)
    pw = (hub.dir / "a.pw").read_text()
    tr = ZenohTransport(zenoh_config(mode="client", connect=[hub.endpoint], user="a",
                                     password=pw))
    try:
        fake = encode("state", robot="b", t=0.0, s=7.0, speed=0.0, mode="moving")
        for key in (keys.state("b"), keys.state("a")):
            for payload in (fake, b"garbage", b"x" * (2 << 20)):
                tr.publish(key, payload)
        for payload in (b"garbage", b"{" * 10, b'{"v":1,"type":"poll","robot":"' + b"x" * (2 << 20)
                        + b'"}', encode("report", robot="b", session=1, seq=1, t=0.0, s=6.0,
                                        speed=0.0, mode="moving", held=[], epoch=None)):
            for key in (keys.arbiter("a"), keys.arbiter("b")):
                try:
                    tr.request(key, payload, timeout=0.3)
                except Exception:  # noqa: BLE001 - refusals and ACL denials both fine
                    pass
    finally:
        tr.close()


@pytest.mark.slow
def test_free_running_processes_with_loss_skew_cut_and_garbage_stay_safe_and_arrive():
    from sim2d.fleet.free import run_free_fleet

    out = run_free_fleet(crossing(), loss=0.2, delay=0.005, clock_offset={"b": 0.5},
                         cut={"a": (1.5, 2.0)}, setup=_garbage, wall_timeout=60)
    f = out.parts["fleet"]
    assert not f["timed_out"] and not out.deadlock, f
    assert out.region_violations == 0
    assert all(r.arrived for r in out.robots.values())
    assert sorted(out.entries["0"]) == ["a", "b"]
    assert f["double_grants"] == [] and f["lease_violations"] == []
    # what the nodes went through is in the outcome: lost requests retried, a's link cut
    c = f["counters"]
    assert c["a"]["link_losses"] >= 1 and c["a"]["offline_cycles"] >= 10, c
    assert f["totals"]["retries"] == c["a"]["retries"] + c["b"]["retries"] > 0


@pytest.mark.slow
def test_free_running_vehicle_killed_inside_a_region_and_arbiter_restart_stay_safe():
    from sim2d.fleet.free import run_free_fleet

    c = crossing(speed=1.0)
    reg = c.regions[0]
    # a is killed once it reported being inside the crossing; the arbiter 2 s later; b waits
    # until the stall detector ends the run (b waits for a, a is dead)
    out = run_free_fleet(c, start_delay={"b": 0.5}, kill_at_s={"a": reg.on_a.lo + 0.8},
                         restart_after_kill=2.0, wall_timeout=60.0, deadlock_timeout=8.0)
    f = out.parts["fleet"]
    assert f["dead"] == ["a"] and f["arbiter_restarts"] == 1
    assert out.deadlock and not f["timed_out"], f
    assert f["stall"]["waits"]["b"]["for"] == "a" and f["stall"]["dead"] == ["a"], f["stall"]
    assert f["double_grants"] == []
    assert out.region_violations == 0
    s_a, s_b = f["final_s"]["a"], f["final_s"]["b"]
    assert reg.on_a.lo < s_a < reg.on_a.hi                 # a died inside the crossing
    assert s_b <= reg.on_b.lo                              # b never entered it
    assert not out.robots["b"].arrived


# -- cpad node ----------------------------------------------------------------------------------

def test_cpad_node_bad_arguments_and_unreachable_router_exit_2_with_one_line(tmp_path, capsys):
    from sim2d.fleet.node_cli import main

    coord = tmp_path / "c.json"
    coord.write_text(crossing().to_json())
    cut = tmp_path / "cut.json"
    cut.write_text(crossing().to_json()[:100])
    base = ["--connect", "tcp/127.0.0.1:1"]
    cases = [
        (["arbiter", "--coord", str(tmp_path / "nope.json"), *base], "cannot read coordination file: no such file"),
        (["arbiter", "--coord", str(cut), *base], "not a Coordination JSON"),
        (["arbiter", "--coord", str(coord), *base], "cannot reach the router"),
        (["vehicle", "--coord", str(coord), "--robot", "a", "--driver", "kinematic",
          "--delay", "inf", *base], "--delay"),
        (["vehicle", "--coord", str(coord), "--robot", "a", "--driver", "kinematic",
          "--delay", "nan", *base], "--delay"),
        (["vehicle", "--coord", str(coord), "--robot", "a", *base], "--driver"),
        (["arbiter", "--coord", str(coord), "--period", "0", *base], "--period"),
    ]
    for argv, why in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and why in err[0] and err[0].startswith("cpad node"), (argv, err)


MIXED = """
format = 1
name = "mixed"
seed = 0
duration = 150.0
deadlock_timeout = 20.0
[world]
bounds = [0.0, 0.0, 40.0, 40.0]
[coordination]
margin = 0.3
[[robots]]
id = "A"
waypoints = [[2, 19], [30, 19]]
radius = 0.6
speed = 1.5
[[robots]]
id = "B"
waypoints = [[20, 8], [20, 34]]
radius = 0.6
speed = 1.5
vehicle = {kind = "diff", driver = "mavlink", url = "udpin:127.0.0.1:9", options = {origin = [20.0, 8.0, 0.0]}}
[[robots]]
id = "C"
waypoints = [[12, 30], [12, 6]]
radius = 0.8
speed = 1.2
vehicle = {kind = "bicycle", driver = "can-dbw", channel = "x", dbc = "%s"}
"""


@pytest.mark.slow
def test_cpad_fleet_realtime_runs_sim_mavlink_and_can_dbw_robots_free_running(tmp_path,
                                                                               shared_data,
                                                                               capsys):
    """One sim robot in the world process, a MAVLink rover against its emulator on its own UDP
    port, a drive-by-wire car against the ECU emulator on a virtual bus: all arrive, no region
    shared, and the JSON has cpad run --json's keys plus the fleet part."""
    import json

    from cpad.outcome import OUTCOME_KEYS
    from sim2d.cli import main

    scn = tmp_path / "mixed.toml"
    scn.write_text(MIXED % (shared_data / "dbc" / "as_pacmod_v2.0.1.dbc"))
    out = tmp_path / "out.json"
    rc = main(["fleet", str(scn), "--procs", "--realtime", "--json", str(out),
               "--wall-timeout", "180"])
    d = json.loads(out.read_text())
    f = d["fleet"]
    # on failure: each robot's last state (mode, progress, fault text, why it waits) and the
    # stall, if the run stalled
    assert rc == 0, (f["last"], f["stall"], f["timed_out"], f["dead"], f["counters"])
    assert sorted(k for k in d if k != "fleet") == sorted(OUTCOME_KEYS)
    assert d["fleet"]["drivers"] == {"A": "sim", "B": "mavlink", "C": "can-dbw"}
    # they ran against test doubles: the outcome and the summary line say so
    assert d["fleet"]["emulated"] == ["B", "C"]
    assert "B mavlink (emulated), C can-dbw (emulated)" in capsys.readouterr().out
    for r, v in d["robots"].items():   # each stop at a hold point is a held entry, and counted
        assert (v["waiting_time"] > 0) == bool(d["held"][r]) == (v["checkpoints_held"] > 0), d
    assert all(r["arrived"] for r in d["robots"].values())
    assert d["region_violations"] == 0 and d["collisions"] == 0
    assert sorted(d["entries"]["0"]) == ["A", "B"] and sorted(d["entries"]["1"]) == ["A", "C"]


@pytest.mark.slow
def test_a_vehicle_fault_emergency_stops_it_and_the_arbiter_fails_it(shared_data):
    """A drive-by-wire car (the real driver against the ECU emulator): a person presses the
    pedal mid-mission, the by-wire system reports disabled, the driver latches FAULT; the node
    emergency-stops the car and reports it failed, so the arbiter keeps its regions."""
    from vehicles.can_dbw import CanDbwVehicle
    from vehicles.testing.dbw_ecu import DbwEcu

    c = crossing(speed=1.0)
    dbc = shared_data / "dbc" / "as_pacmod_v2.0.1.dbc"
    base = InProcessTransport()
    svc = ArbiterService(c, base, lease=1.0, report_timeout=5.0)
    svc.run_every(0.02)
    channel = "test-fleet-fault"
    with DbwEcu(channel, str(dbc), x=0.0, y=0.0, yaw=0.0) as ecu:
        car = CanDbwVehicle(channel, str(dbc), interface="virtual",
                            pose_source=lambda: Pose(ecu.state()["x"], ecu.state()["y"],
                                                     ecu.state()["yaw"]))
        node = FreeRunningNode("a", car, c, base, rate=20)
        try:
            t_end = time.monotonic() + 20.0
            while time.monotonic() < t_end and car.status().progress in (None, 0.0) \
                    or (car.status().progress or 0.0) < 1.0:
                node.cycle()
                time.sleep(0.05)
            assert (car.status().progress or 0.0) >= 1.0          # it drove
            ecu.press_pedal()
            t_end = time.monotonic() + 10.0
            while time.monotonic() < t_end and not node.faulted:
                node.cycle()
                time.sleep(0.05)
            assert node.faulted
            for _ in range(10):
                node.cycle()
                time.sleep(0.05)
            assert svc.arbiter.state("a").failed
            assert any(e.kind == "failed" and e.robot == "a" for e in svc.arbiter.events)
            # (a person has the controls now: the car coasts, by-wire commands are refused)
        finally:
            car.close()
            svc.close()


# -- replanning over the fleet ------------------------------------------------------------------

def _drive(nodes, until, *, dt=0.05, steps=2000, now=None):
    for _ in range(steps):
        now[0] += dt
        for n in nodes:
            n.cycle()
        if until():
            return True
    return False


@pytest.mark.slow
def test_replan_over_a_lossy_link_swaps_the_path_and_both_arrive_untouched():
    import math

    from cpad.fleet.messages import path_id

    c = crossing(speed=1.0)
    base = InProcessTransport()
    now = [0.0]
    svc = ArbiterService(c, base, lease=1.0, report_timeout=30.0)
    svc.run_every(0.01, clock=lambda: now[0])
    va = KinematicVehicle(c.paths["a"], max_speed=1.0)
    vb = KinematicVehicle(c.paths["b"], max_speed=1.0)
    na = FreeRunningNode("a", va, c, LossyTransport(base, loss=0.2, seed=1), rate=20,
                         clock=lambda: now[0])
    nb = FreeRunningNode("b", vb, c, LossyTransport(base, loss=0.2, seed=2), rate=20,
                         clock=lambda: now[0])
    clear = [math.inf]

    def watch():
        pa, pb = va.pose(), vb.pose()
        clear[0] = min(clear[0], math.hypot(pa.x - pb.x, pa.y - pb.y) - 1.0)
        return False

    try:
        _drive([na, nb], lambda: watch() or (vb.status().progress or 0) > 2.0, now=now)
        p = vb.pose()
        detour = cpad.Path([(p.x, p.y), (9.0, -3.0), (9.0, 8.0)])
        nb.ctl.mission.replan(detour)
        assert _drive([na, nb], lambda: watch() or nb.ctl.path_id == path_id(detour), now=now)
        assert nb.ctl.stats.replans == 1 and svc.coord.paths["b"].to_list() == detour.to_list()
        assert _drive([na, nb], lambda: watch() or (na.arrived and nb.arrived), now=now,
                      steps=4000)
        assert vb.pose().x == pytest.approx(9.0, abs=0.05) and vb.pose().y == pytest.approx(8.0, abs=0.05)
        assert clear[0] > 0.0                      # they never touched
    finally:
        svc.close()


def test_the_arbiter_never_reads_a_report_measured_on_a_path_the_robot_left():
    from cpad.fleet import FleetKeys, decode, encode
    from cpad.fleet.messages import path_id

    c = crossing()
    svc = ArbiterService(c)
    k = FleetKeys()
    old = path_id(c.paths["b"])

    def report(seq, s, path):
        return encode("report", robot="b", session=1, seq=seq, t=0.0, s=s, speed=0.0,
                      mode="stopped", held=[], epoch=None, path=path)

    svc.handle(k.arbiter("a"), encode("report", robot="a", session=1, seq=1, t=0.0, s=0.0,
                                      speed=0.0, mode="stopped", held=[], epoch=None))
    svc.handle(k.arbiter("b"), report(1, 1.0, old))
    svc.tick(0.0)
    detour = cpad.Path([(6, -7), (9, -3), (9, 8)])
    d = decode(svc.handle(k.arbiter("b"), encode("replan", robot="b", session=1, seq=2, t=0.1,
                                                 path=path_id(detour), points=detour.to_list())))
    assert d["type"] == "decision" and d["path"] == path_id(detour)
    assert svc.coord.paths["b"].to_list() == detour.to_list() and svc.layout.endswith(":1")
    # the controller had not taken the swap yet: its next report still measures the old path
    assert decode(svc.handle(k.arbiter("b"), report(3, 9.0, old)))["type"] == "decision"
    svc.tick(0.2)
    assert svc.dropped["old_path"] == 1 and svc.arbiter.state("b").s == 0.0
    svc.handle(k.arbiter("b"), report(4, 0.5, path_id(detour)))
    svc.tick(0.3)
    assert svc.arbiter.state("b").s == 0.5
    # a replan whose name is not of its points is refused, nothing changes
    bad = decode(svc.handle(k.arbiter("b"), encode("replan", robot="b", session=1, seq=5,
                                                   t=0.4, path="x", points=[[0, 0], [1, 1]])))
    assert bad["type"] == "refused" and svc.layout.endswith(":1")


@pytest.mark.slow
def test_fig10_over_the_free_running_fleet_replans_a2_across_processes(tmp_path):
    """examples/fig10_moving_obstacle.toml with --realtime: the world process runs the
    motion-structure loop, A1's lidar teaches the map-watching agent the people's path across
    the corridor, A2's controller replans around it and carries the new path to the arbiter
    process; both arrive and nobody touches anybody."""
    import json
    import pathlib

    from sim2d.cli import main

    ex = pathlib.Path(__file__).resolve().parents[1] / "examples" / "fig10_moving_obstacle.toml"
    out = tmp_path / "fig10.json"
    rc = main(["fleet", str(ex), "--procs", "--realtime", "--json", str(out)])
    d = json.loads(out.read_text())
    assert rc == 0, (d["robots"], {k: v for k, v in d["fleet"].items() if k != "contacts"})
    assert d["robots"]["A2"]["replans"] == 1 and d["fleet"]["replanned"] == ["A2"]
    # the watch took the arbiter's new layout (A2's new path) and checked regions on it
    assert d["fleet"]["layouts"] >= 1 and d["region_violations"] == 0
    assert d["fleet"]["double_grants"] == [] and not d["deadlock"]
    assert any(e["kind"] == "replan_request" and e["robot"] == "A2" for e in d["events"])
    assert d["collisions"] == 0 and all(r["arrived"] for r in d["robots"].values())


@pytest.mark.slow
def test_fig10_learned_checkpoints_over_the_free_running_fleet_inserts_obstacles(tmp_path):
    """examples/fig10_learned_checkpoints.toml with --realtime: the world process's
    map-watching agent inserts the learned virtual paths at the arbiter process again and again
    (layout changes, which the watch takes from the arbiter's persisted layout and checks the
    regions on); both arrive untouched. (The world node used to fail on the second insertion:
    sim2d.watching read the obstacles of the coordination the fleet started with.)"""
    import json
    import pathlib

    from sim2d.cli import main

    ex = pathlib.Path(__file__).resolve().parents[1] / "examples" / "fig10_learned_checkpoints.toml"
    out = tmp_path / "fig10l.json"
    rc = main(["fleet", str(ex), "--procs", "--realtime", "--json", str(out)])
    d = json.loads(out.read_text())
    f = d["fleet"]
    assert rc == 0, (f["last"], f["stall"], f["timed_out"])
    assert f["layouts"] >= 2                         # inserted, then re-inserted (changed)
    assert d["collisions"] == 0 and d["region_violations"] == 0 and not d["deadlock"]
    assert f["double_grants"] == [] and all(r["arrived"] for r in d["robots"].values())
