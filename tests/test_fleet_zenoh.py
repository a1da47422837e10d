"""The fleet over Zenoh on 127.0.0.1: the transport, authentication and access control, and
multi-process fleets (lockstep equality, injected loss, a killed vehicle, arbiter restarts).

Every test picks free ports, has a wall-clock deadline and closes what it opened."""

from __future__ import annotations

import json
import pathlib
import time

import pytest

import cpad
from cpad import Footprint
from cpad.executor import Executor
from cpad.fleet import (ArbiterService, FleetBus, FleetKeys, RemoteController, decode, encode,
                        fleet_access_control)
from cpad.kinematic import KinematicVehicle
from sim2d.fleet import compare_outcomes, discrete_outcome, free_port, run_fleet, run_world_fleet

zenoh = pytest.importorskip("zenoh")

from cpad.zenoh_transport import RemoteError, ZenohTransport, zenoh_config  # noqa: E402

MARGIN = 0.2


def fp(ids, r=0.5):
    return {i: Footprint(r) for i in ids}


def four_way():
    from test_runtime import four_way as fw

    paths = fw()
    return cpad.build(paths, fp(paths), margin=MARGIN)


def wait_for(fn, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if fn():
            return True
        time.sleep(0.02)
    return False


@pytest.fixture
def hub_and_clients():
    opened = []
    ep = f"tcp/127.0.0.1:{free_port()}"

    def make(**kw):
        t = ZenohTransport(zenoh_config(**kw))
        opened.append(t)
        return t

    try:
        yield ep, make
    finally:
        for t in opened:
            t.close()


def test_zenoh_transport_pubsub_request_errors_and_close(hub_and_clients):
    ep, make = hub_and_clients
    hub = make(mode="router", listen=[ep])
    a = make(mode="client", connect=[ep])
    got = []
    hub.subscribe("t/pub/*", lambda k, d: got.append((k, d)))
    hub.serve("t/echo", lambda k, d: b"echo:" + d)
    a.serve("t/nested", lambda k, d: a.request("t/echo", d))  # a handler may block on a request
    hub.serve("t/bad", lambda k, d: 1 / 0)
    assert wait_for(lambda: _ok(a, "t/echo"))
    assert a.request("t/nested", b"x") == b"echo:x"
    with pytest.raises(RemoteError, match="ZeroDivisionError"):
        a.request("t/bad", b"")
    with pytest.raises(TimeoutError):
        a.request("t/nobody", b"", timeout=0.2)
    assert wait_for(lambda: (a.publish("t/pub/1", b"p"), got)[1])
    assert got[0] == ("t/pub/1", b"p")
    a.close()
    a.close()
    with pytest.raises(RuntimeError, match="closed"):
        a.publish("t/pub/1", b"")


def _ok(t, key):
    try:
        t.request(key, b"", timeout=0.2)
        return True
    except (TimeoutError, RemoteError):
        return False


def test_without_credentials_no_claim_and_no_move(hub_and_clients, tmp_path):
    """The router takes user/password and the fleet's ACL: a node without credentials cannot
    connect; robot a's credentials cannot claim for b nor tick b's vehicle; an unknown robot
    id is refused by the arbiter."""
    ep, make = hub_and_clients
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -8), (5, 8)]}, fp("ab"), margin=MARGIN)
    creds = tmp_path / "creds.txt"
    creds.write_text("a:pa\nb:pb\narbiter:px\nclock:pc\n")
    make(mode="router", listen=[ep], user="router", password="pr", dictionary_file=creds,
         access_control=fleet_access_control(["a", "b"], fleet="sec"))
    arb_tr = make(mode="client", connect=[ep], user="arbiter", password="px")
    svc = ArbiterService(c, arb_tr, fleet="sec")
    keys = FleetKeys("sec")
    ticked = []
    veh_b = make(mode="client", connect=[ep], user="b", password="pb")
    veh_b.serve(keys.tick("b"), lambda k, d: (ticked.append(d), b"moved")[1])
    a = make(mode="client", connect=[ep], user="a", password="pa")
    assert wait_for(lambda: _ok(a, keys.arbiter("a")))
    # no credentials, or wrong ones: no session at all
    for kw in ({}, {"user": "a", "password": "wrong"}):
        with pytest.raises(zenoh.ZError):
            make(mode="client", connect=[ep], **kw)
    # a's credentials: its own requests pass, b's key is not reachable
    ctl = RemoteController("a", KinematicVehicle(c.paths["a"]), c, a, fleet="sec", attempts=1,
                           timeout=0.3)
    ctl.report(0.0)
    assert ctl.decision is not None
    with pytest.raises(TimeoutError):
        a.request(keys.arbiter("b"), encode("report", robot="b", session=1, seq=1, t=0.0, s=3.0, speed=0.0,
                                            mode="holding", held=[], epoch=None), timeout=0.3)
    with pytest.raises(TimeoutError):
        a.request(keys.tick("b"), encode("tick", step=0, t=0.0, phase="apply"), timeout=0.3)
    assert ticked == []
    assert svc._peers["b"].report is None and not svc._peers["b"].reported
    # the clock may tick b
    clock = make(mode="client", connect=[ep], user="clock", password="pc")
    assert wait_for(lambda: _ok(clock, keys.tick("b")))
    # observations: b may share its own, not pose as a
    seen = []
    FleetBus(clock, fleet="sec", source="clock").on_observations(
        lambda src, batch: seen.append(src))
    time.sleep(0.3)
    obs = [cpad.Observation(0.0, (1.0, 1.0))]
    FleetBus(veh_b, fleet="sec", source="a").share_observations(obs)
    FleetBus(veh_b, fleet="sec", source="b").share_observations(obs)
    assert wait_for(lambda: "b" in seen)
    time.sleep(0.2)
    assert seen == ["b"]
    # an unknown robot id, on its own key: refused by the arbiter (the ACL lets nobody in)
    raw = arb_tr.request(keys.arbiter("zz"), encode("poll", robot="zz", session=1, seq=1, t=0.0))
    assert decode(raw, "refused")["why"].startswith("unknown")
    svc.close()


@pytest.mark.slow
def test_processes_equal_the_in_process_run():
    """Kinematic vehicles (``cpad fleet --kinematic``) over processes equal the executor."""
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -8), (5, 8)]}, fp("ab"), margin=MARGIN)
    ref = Executor(c, seed=1, start_delay={"a": 1.0}).run()
    res = run_fleet(c, seed=1, procs=True, wall_timeout=90, start_delay={"a": 1.0})
    assert not res.timed_out and res.dead == []
    assert any(e["kind"] == "hold" for e in ref.events)
    assert discrete_outcome(res) == discrete_outcome(ref)


@pytest.mark.slow
def test_process_killed_inside_a_region_blocks_it():
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -8), (5, 8)]}, fp("ab"), margin=MARGIN,
                   priorities=["b", "a"])
    rid = c.regions[0].id
    res = run_fleet(c, seed=0, procs=True, kill={"b": 8.5}, start_delay={"a": 3.0},
                    deadlock_timeout=4.0, vehicle_timeout=1.0, wall_timeout=60)
    assert res.dead == ["b"] and not res.timed_out
    assert [row[0] for row in res.occupancy[rid] if row[2] is None] == ["b"]  # inside, for good
    assert "a" not in res.entries[rid] and not res.arrived["a"]
    assert res.region_violations == 0 and res.collisions == 0
    assert any(e["kind"] == "failed" and e["robot"] == "b" for e in res.events)


@pytest.mark.slow
def test_arbiter_process_restarted_mid_run_recovers_without_double_grant():
    c = four_way()
    res = run_fleet(c, seed=3, procs=True, restart_arbiter=[3.0], wall_timeout=90)
    assert res.arbiter_restarts == 1 and not res.timed_out
    assert res.region_violations == 0 and res.collisions == 0 and res.all_arrived
    for rid, rows in res.occupancy.items():
        rows = sorted(rows, key=lambda x: x[1])
        for prev, nxt in zip(rows, rows[1:]):
            assert prev[2] is not None and nxt[1] >= prev[2], (rid, prev, nxt)


@pytest.mark.slow
def test_arbiter_process_restarted_while_a_robot_waits_for_one_inside():
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -8), (5, 8)]}, fp("ab"), margin=MARGIN,
                   priorities=["b", "a"])
    rid = c.regions[0].id
    res = run_fleet(c, seed=0, procs=True, restart_arbiter=[8.0], start_delay={"a": 3.0},
                    wall_timeout=60)
    assert res.arbiter_restarts == 1 and not res.timed_out
    assert res.region_violations == 0 and res.collisions == 0 and res.all_arrived
    assert [row[0] for row in res.occupancy[rid]] == ["b", "a"]



# -- the sim2d world as the fleet's world ------------------------------------------------------

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


def scenario(name):
    from sim2d.scenario import load_scenario

    p = EXAMPLES / f"{name}.toml"
    if not p.exists():
        pytest.skip(f"examples/{name}.toml is not in this checkout")
    return load_scenario(p)


@pytest.mark.slow
def test_cpad_fleet_procs_steps_the_pymunk_world_equal_to_run_scenario(tmp_path):
    """intersection.toml: A enters the first crossing before the late B (the swap), C waits
    for A at the second; over processes the outcomes equal sim2d.runner.run_scenario's."""
    from sim2d.cli import main

    scenario("intersection")
    out = tmp_path / "fleet.json"
    assert main(["fleet", str(EXAMPLES / "intersection.toml"), "--procs", "--compare",
                 "--json", str(out), "--wall-timeout", "60"]) == 0
    d = json.loads(out.read_text())
    res, ref = d, d["fleet"]["compare"]["in_process"]
    assert d["fleet"]["mode"] == "sim2d" and d["fleet"]["compare"]["equal"] is True
    assert d["fleet"]["compare"]["differences"] == []
    assert sorted(k for k in d if k != "fleet") == sorted(ref)     # cpad run --json's keys
    assert res["fleet"]["dead"] == [] and not res["fleet"]["timed_out"]
    assert res["entries"] == ref["entries"] == {"0": ["A", "B"], "1": ["A", "C"]}
    assert [h[1:] for h in res["held"]["C"]] == [h[1:] for h in ref["held"]["C"]] != []
    assert res["held"]["C"][0][0] == ref["held"]["C"][0][0]
    assert res["robots"] == ref["robots"] and res["sim_time"] == ref["sim_time"]
    assert res["collisions"] == 0 and res["region_violations"] == 0


@pytest.mark.slow
def test_four_way_world_over_processes_equals_run_scenario():
    from sim2d.runner import run_scenario

    scn = scenario("four_way")
    res = run_world_fleet(scn, seed=0, procs=True, wall_timeout=60).to_dict()
    ref = run_scenario(scn, seed=0, motion_structure=False).result
    assert not res["fleet"]["timed_out"] and res["fleet"]["dead"] == []
    assert compare_outcomes(res, ref, dt=scn.dt) == []
    assert res["entries"] == ref["entries"] and len(res["entries"]) == 4
    assert sum(len(v) for v in res["held"].values()) >= 2      # the standoff: some robots wait
    assert res["events"] == ref["events"]                        # grants, swaps, holds, arrivals


@pytest.mark.slow
def test_world_over_processes_with_20_percent_loss_and_delay_stays_safe_and_live():
    scn = scenario("intersection")
    res = run_world_fleet(scn, seed=0, procs=True, loss=0.2, delay=0.002, request_timeout=0.1,
                          wall_timeout=80).to_dict()
    f = res["fleet"]
    assert not f["timed_out"] and f["dead"] == [] and f["retries"] > 0
    assert res["collisions"] == 0 and res["region_violations"] == 0 and not res["deadlock"]
    assert all(r["arrived"] for r in res["robots"].values())


# -- decide on receipt (free-running) and timing hooks -----------------------------------------

def _report(robot, seq, s, *, held=(), speed=0.0, mode="holding"):
    return encode("report", robot=robot, session=1, seq=seq, t=0.0, s=float(s), speed=speed,
                  mode=mode, held=list(held), epoch=None)


def test_free_running_arbiter_decides_on_receipt_and_logs_what_made_the_grant():
    """Free-running (the timer set far off, so it never decides here): the report that brings
    a robot to its hold point with the regions free gets the offer in its own reply; the
    grant log names that report; a report far from any hold point decides nothing; and b's
    report that leaves the crossing grants a, waiting behind it, on receipt."""
    c = cpad.build({"a": [(0, 0), (12, 0)], "b": [(6, -8), (6, 8)]}, fp("ab"), margin=MARGIN)
    k = FleetKeys()
    svc = ArbiterService(c, lease=5.0, report_timeout=60.0)
    now = [0.0]
    svc.run_every(3600.0, clock=lambda: now[0])
    try:
        sa, sb = c.sections_of("a")[0], c.sections_of("b")[0]
        # both report where they start: first reports end the recovery, on receipt
        for r, seq in (("a", 1), ("b", 1)):
            svc.handle(k.arbiter(r), _report(r, seq, 0.0, mode="moving"))
        assert not svc.recovering
        now[0] = 0.5
        far = decode(svc.handle(k.arbiter("a"), _report("a", 2, 0.1, speed=0.1,
                                                         mode="moving")), "decision")
        assert far["offers"] == [] and not svc.grants()               # nothing to grant
        # b reaches its hold point first: granted in the reply to that report
        now[0] = 1.0
        db = decode(svc.handle(k.arbiter("b"), _report("b", 2, sb.hold_s)), "decision")
        assert [o["sid"] for o in db["offers"]] == [sb.id]
        conf = decode(svc.handle(k.arbiter("b"), encode(
            "ack", robot="b", session=1, seq=3, t=0.0, sid=sb.id,
            gid=db["offers"][0]["gid"])), "confirm")
        assert conf["ok"]
        (rec,) = svc.grant_log
        assert rec["robot"] == "b" and rec["trigger"][:3] == ["b", 1, 2]
        assert rec["trigger"][3] <= rec["decided_ns"] <= rec["offered_ns"] <= rec["confirmed_ns"]
        assert rec["offered_seq"] == [1, 2]
        # a at its hold point waits behind b ...
        now[0] = 1.5
        held_b = [{"sid": sb.id, "gid": db["offers"][0]["gid"]}]
        da = decode(svc.handle(k.arbiter("a"), _report("a", 3, sa.hold_s)), "decision")
        assert da["offers"] == [] and da["limit"] == pytest.approx(sa.hold_s)
        # ... until b's report that it left the region, which grants a on receipt
        now[0] = 2.0
        svc.handle(k.arbiter("b"), _report("b", 4, sb.span.hi + 0.5, held=held_b,
                                           speed=1.0, mode="moving"))
        g = {x.robot: x for x in svc.grants()}["a"]
        assert g.trigger[:3] == ("b", 1, 4) and not g.offered_ns
        da = decode(svc.handle(k.arbiter("a"), encode("poll", robot="a", session=1, seq=4,
                                                      t=0.0)), "decision")
        assert [o["sid"] for o in da["offers"]] == [sa.id] and g.offered_seq == (1, 4)
    finally:
        svc.close()


def test_lockstep_arbiter_still_decides_only_when_the_clock_asks():
    """Without run_every (lockstep) a report is buffered, never decided on receipt: the
    outcome does not depend on the order the reports arrived in."""
    c = cpad.build({"a": [(0, 0), (12, 0)], "b": [(6, -8), (6, 8)]}, fp("ab"), margin=MARGIN)
    k = FleetKeys()
    svc = ArbiterService(c)
    sb = c.sections_of("b")[0]
    svc.handle(k.arbiter("a"), _report("a", 1, 0.0))
    d = decode(svc.handle(k.arbiter("b"), _report("b", 1, sb.hold_s)), "decision")
    assert d["offers"] == [] and svc.grants() == [] and svc.recovering
    svc.handle_control(k.control, encode("decide", step=0, t=0.0))
    assert [g.robot for g in svc.grants()] == ["b"]


def test_zenoh_handlers_see_when_their_message_arrived(hub_and_clients):
    """arrival_ns: inside a responder or subscriber, the monotonic time its message reached
    the process (before it waited for the worker); None outside a handler."""
    from cpad.zenoh_transport import arrival_ns

    ep, make = hub_and_clients
    hub = make(mode="router", listen=[ep])
    cli = make(mode="client", connect=[ep])
    seen, probed = [], []

    def slow(key, data):
        if data == b"probe":
            probed.append(data)
            return
        seen.append((data, arrival_ns(), time.monotonic_ns()))
        time.sleep(0.15)

    hub.subscribe("t/slow", slow)
    hub.serve("t/echo", lambda k, d: repr(arrival_ns() is not None).encode())
    assert wait_for(lambda: _ok(cli, "t/echo"))
    assert cli.request("t/echo", b"") == b"True"
    assert wait_for(lambda: (cli.publish("t/slow", b"probe"), probed)[1])
    for k in range(3):                 # published at once: the later ones wait for the first
        cli.publish("t/slow", b"%d" % k)
    assert wait_for(lambda: len(seen) == 3, timeout=10.0)
    assert [d for d, _, _ in seen] == [b"0", b"1", b"2"]
    assert all(a is not None and a <= t for _, a, t in seen)
    assert seen[2][2] - seen[2][1] > 0.25e9       # behind two handlers of 0.15 s
    assert arrival_ns() is None


def test_an_inline_responder_answers_on_zenohs_thread_and_closes(hub_and_clients):
    """serve_inline: answered without a worker (arrival_ns is its start), errors reach the
    querier, and a closed one no longer answers; the arbiter serves itself that way."""
    import threading

    from cpad.zenoh_transport import arrival_ns

    ep, make = hub_and_clients
    hub = make(mode="router", listen=[ep])
    cli = make(mode="client", connect=[ep])
    threads = []

    def echo(key, data):
        threads.append(threading.current_thread().name)
        assert arrival_ns() is not None
        return b"in:" + data

    sub = hub.serve_inline("t/inline", echo)
    hub.serve_inline("t/inline_bad", lambda k, d: 1 / 0)
    assert wait_for(lambda: _ok(cli, "t/inline"))
    assert cli.request("t/inline", b"x") == b"in:x"
    assert not any(n.startswith("zenoh-serve") for n in threads)     # no worker thread
    with pytest.raises(RemoteError, match="ZeroDivisionError"):
        cli.request("t/inline_bad", b"")
    sub.close()
    sub.close()
    with pytest.raises(TimeoutError):
        cli.request("t/inline", b"x", timeout=0.3)
    c = cpad.build({"a": [(0, 0), (12, 0)], "b": [(6, -8), (6, 8)]}, fp("ab"), margin=MARGIN)
    svc = ArbiterService(c, hub, fleet="inl")
    try:
        raw = cli.request(FleetKeys("inl").arbiter("a"), _report("a", 1, 0.0), timeout=2.0)
        assert decode(raw, "decision")["robot"] == "a"
        assert not any(t.name.startswith("zenoh-serve[cpad/fleet/inl")
                       for t in threading.enumerate())
    finally:
        svc.close()


def test_the_timer_still_decides_when_no_report_comes():
    """run_every skips a period only when a report was decided on within it: with nobody
    reporting any more, the timer's ticks fail the silent robots after report_timeout."""
    c = cpad.build({"a": [(0, 0), (12, 0)], "b": [(6, -8), (6, 8)]}, fp("ab"), margin=MARGIN)
    k = FleetKeys()
    svc = ArbiterService(c, lease=1.0, report_timeout=0.3)
    svc.run_every(0.02)
    try:
        for r in "ab":
            svc.handle(k.arbiter(r), _report(r, 1, 0.0, mode="moving"))
        assert wait_for(lambda: {e.robot for e in svc.arbiter.events
                                 if e.kind == "failed"} == {"a", "b"}, timeout=10.0)
    finally:
        svc.close()
