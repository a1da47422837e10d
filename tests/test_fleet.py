"""The fleet protocol in one process: messages, the arbiter service's grant/ack/lease rules,
and lockstep fleets over the in-process transport with injected faults."""

from __future__ import annotations

import json

import pytest

import cpad
from cpad import Footprint
from cpad.executor import Executor
from cpad.fleet import (ArbiterService, FleetBus, FleetKeys, LossyTransport, MessageError,
                        RemoteController, decode, encode, fleet_access_control)
from cpad.kinematic import KinematicVehicle
from cpad.transport import InProcessTransport
from sim2d.fleet import discrete_outcome, run_fleet

MARGIN = 0.2


def fp(ids, r=0.5):
    return {i: Footprint(r) for i in ids}


def crossing(priorities=None):
    paths = {"a": [(0, 0), (10, 0)], "b": [(5, -8), (5, 8)]}
    return cpad.build(paths, fp(paths), margin=MARGIN, priorities=priorities)


def four_way():
    from test_runtime import four_way as fw

    paths = fw()
    return cpad.build(paths, fp(paths), margin=MARGIN)


def report(robot, seq, s, *, held=(), mode="moving", t=0.0, speed=1.0, epoch=None):
    return encode("report", robot=robot, session=1, seq=seq, t=t, s=s, speed=speed, mode=mode,
                  held=list(held), epoch=epoch)


def decide(svc, step, t):
    return decode(svc.handle_control("", encode("decide", step=step, t=t)), "decided")


# -- messages ----------------------------------------------------------------------------------

@pytest.mark.parametrize("payload, why", [
    (b"\xff\x00", "not a JSON"),
    (b"[1, 2]", "JSON object"),
    (json.dumps({"v": 2, "type": "decide", "step": 1, "t": 0}).encode(), "schema version 2"),
    (json.dumps({"v": 1, "type": "decide", "t": 0}).encode(), "lacks field 'step'"),
    (json.dumps({"v": 1, "type": "decide", "step": "1", "t": 0}).encode(), "decide.step"),
    (json.dumps({"v": 1, "type": "decide", "step": True, "t": 0}).encode(), "decide.step"),
    (b'{"v": 1, "type": "decide", "step": 1, "t": NaN}', "finite"),
    (json.dumps({"v": 1, "type": "launch"}).encode(), "unexpected message type"),
])
def test_malformed_messages_are_rejected_naming_the_problem(payload, why):
    with pytest.raises(MessageError, match=why):
        decode(payload, "decide")


def test_message_round_trip_and_keys():
    msg = decode(encode("decide", step=4, t=0.4), "decide")
    assert (msg["v"], msg["step"], msg["t"]) == (1, 4, 0.4)
    k = FleetKeys("f1")
    assert k.arbiter("a") == "cpad/fleet/f1/arbiter/req/a"
    assert cpad.transport.key_matches(k.arbiter_all, k.arbiter("a"))
    with pytest.raises(ValueError, match="fleet name"):
        FleetKeys("a/b")


def test_access_control_allows_a_robot_only_its_own_keys():
    acl = fleet_access_control(["a", "b"], fleet="f")
    rules = {r["id"]: r for r in acl["rules"]}
    mine = [k for rid, r in rules.items() if rid.startswith("a#") for k in r["key_exprs"]]
    assert "cpad/fleet/f/arbiter/req/a" in mine and "cpad/fleet/f/arbiter/req/b" not in mine
    assert not any("vehicle/b" in k for k in mine)
    assert acl["default_permission"] == "deny"


# -- the arbiter service -----------------------------------------------------------------------

def test_unknown_spoofed_duplicate_and_out_of_order_are_dropped():
    c = crossing()
    svc = ArbiterService(c)
    k = FleetKeys()
    assert decode(svc.handle(k.arbiter("zz"), report("zz", 1, 0.0)), "refused")["why"] \
        .startswith("unknown")
    assert decode(svc.handle(k.arbiter("b"), report("a", 1, 0.0)), "refused")["why"] \
        .startswith("spoofed")
    assert decode(svc.handle(k.arbiter("a"), b"garbage"), "refused")["why"].startswith("malformed")
    assert decode(svc.handle(k.arbiter("a"), report("a", 1, 0.0, mode="flying")), "refused")
    first = svc.handle(k.arbiter("a"), report("a", 5, 1.0))
    assert svc.handle(k.arbiter("a"), report("a", 5, 1.0)) == first      # retry: cached answer
    assert svc.handle(k.arbiter("a"), report("a", 4, 9.0)) is None       # older: dropped
    assert svc.dropped["duplicate"] == 1 and svc.dropped["out_of_order"] == 1
    assert svc.dropped["unknown"] == 1 and svc.dropped["spoofed"] == 1
    # a restarted controller (a later session) starts its numbers again: accepted
    assert decode(svc.handle(k.arbiter("a"), encode("poll", robot="a", session=2, seq=1, t=0.0)),
                  "decision")
    # ... and a late message of its earlier session is dropped
    assert svc.handle(k.arbiter("a"), report("a", 6, 1.0)) is None


def _to_hold(svc, c, robot, seq, t=0.0):
    sec = c.sections_of(robot)[0]
    svc.handle(FleetKeys().arbiter(robot), report(robot, seq, sec.hold_s, mode="holding",
                                                  speed=0.0, t=t))
    return sec


def test_grant_needs_ack_and_a_lost_ack_never_double_grants():
    c = crossing()
    svc = ArbiterService(c, offer_timeout=1.0)
    k = FleetKeys()
    sa = _to_hold(svc, c, "a", 1)
    sb = _to_hold(svc, c, "b", 1)
    decide(svc, 0, 0.0)
    d = decode(svc.handle(k.arbiter("a"), encode("poll", robot="a", session=1, seq=2, t=0.0)), "decision")
    assert [o["sid"] for o in d["offers"]] == [sa.id]
    # b is held: the region counts as a's from the moment of the offer, acked or not
    db = decode(svc.handle(k.arbiter("b"), encode("poll", robot="b", session=1, seq=2, t=0.0)), "decision")
    assert db["offers"] == [] and db["limit"] == pytest.approx(sb.hold_s)
    # a wrong or stale gid is refused
    bad = decode(svc.handle(k.arbiter("a"), encode("ack", robot="a", session=1, seq=3, t=0.0, sid=sa.id,
                                                    gid="old:1")), "confirm")
    assert not bad["ok"]
    # a never acknowledges (ack lost); after the offer timeout the section goes back ...
    for step in range(1, 15):
        t = 0.1 * step
        _to_hold(svc, c, "a", 3 + step, t)
        _to_hold(svc, c, "b", 3 + step, t)
        decide(svc, step, t)
    assert all(g.robot == "b" for g in svc.grants())
    # ... and a's late ack of the old grant is refused: only b may enter now
    late = decode(svc.handle(k.arbiter("a"), encode("ack", robot="a", session=1, seq=99, t=2.0, sid=sa.id,
                                                     gid=d["offers"][0]["gid"])), "confirm")
    assert not late["ok"]


def test_a_lease_dropped_before_the_hold_point_returns_the_section():
    c = crossing()
    svc = ArbiterService(c)
    k = FleetKeys()
    sa = _to_hold(svc, c, "a", 1)
    _to_hold(svc, c, "b", 1)
    decide(svc, 0, 0.0)
    gid = decode(svc.handle(k.arbiter("a"), encode("poll", robot="a", session=1, seq=2, t=0.0)),
                 "decision")["offers"][0]["gid"]
    assert decode(svc.handle(k.arbiter("a"), encode("ack", robot="a", session=1, seq=3, t=0.0, sid=sa.id,
                                                     gid=gid)), "confirm")["ok"]
    # still held in the next report: kept
    svc.handle(k.arbiter("a"), report("a", 4, sa.hold_s, held=[{"sid": sa.id, "gid": gid}],
                                      mode="holding", speed=0.0, t=0.1))
    decide(svc, 1, 0.1)
    assert {g.robot for g in svc.grants()} == {"a"}
    # the controller dropped it (lease ran out) and stands before the region: returned
    svc.handle(k.arbiter("a"), report("a", 5, sa.hold_s, mode="stopped", speed=0.0, t=0.2))
    _to_hold(svc, c, "b", 6, 0.2)
    decide(svc, 2, 0.2)
    decide(svc, 3, 0.3)
    assert {g.robot for g in svc.grants()} == {"b"}


def test_remote_controller_never_passes_a_hold_point_without_a_confirmed_grant():
    c = crossing()
    base = InProcessTransport()
    svc = ArbiterService(c, base)

    class NoAcks:
        """Loses every acknowledgement's reply."""

        def __getattr__(self, name):
            return getattr(base, name)

        def request(self, key, payload, *, timeout=1.0):
            out = base.request(key, payload, timeout=timeout)
            if b'"ack"' in payload:
                raise TimeoutError("lost")
            return out

    veh = KinematicVehicle(c.paths["a"], max_speed=1.0)
    ctl = RemoteController("a", veh, c, NoAcks(), attempts=2)
    ctl.start()
    hold = c.sections_of("a")[0].hold_s
    t, lost = 0.0, 0
    for step in range(150):
        ctl.report(t)
        svc.handle(FleetKeys().arbiter("b"), report("b", step + 1, 0.0, mode="stopped",
                                                    speed=0.0, t=t))
        decide(svc, step, t)
        try:
            ctl.apply(t)
        except TimeoutError:
            lost += 1
        veh.step(0.1)
        t = round(t + 0.1, 9)
    assert lost > 100   # it kept trying to acknowledge ...
    assert veh.progress <= hold + 1e-9 and veh.progress > hold - 0.05   # ... and waited
    assert "a" in {g.robot for g in svc.grants()}   # the arbiter thinks it may; it holds anyway


def test_fleet_bus_shares_observations_and_drops_bad_batches():
    tr = InProcessTransport()
    got = []
    FleetBus(tr, source="b").on_observations(lambda src, batch: got.append((src, batch)))
    FleetBus(tr, source="a").share_observations([cpad.Observation(1.0, (2.0, 3.0), 0.6, "person")])
    tr.publish("cpad/fleet/default/observations/x",
               encode("observations", source="x", items=[{"t": 1.0, "position": [1.0]}]))
    assert len(got) == 1 and got[0][0] == "a" and got[0][1][0].position == (2.0, 3.0)


# -- lockstep fleets in one process ------------------------------------------------------------

def test_inprocess_fleet_equals_the_executor():
    c = four_way()
    ref = Executor(c, seed=2, speed_range=(0.7, 1.0), pause_rate=0.05).run()
    res = run_fleet(c, seed=2, procs=False, speed_range=(0.7, 1.0), pause_rate=0.05)
    assert discrete_outcome(res) == discrete_outcome(ref)
    assert res.all_arrived and res.region_violations == 0


def test_inprocess_fleet_with_loss_delay_and_duplicates_is_safe_live_and_unchanged():
    c = four_way()
    ref = Executor(c, seed=1).run()
    res = run_fleet(c, seed=1, procs=False, loss=0.2, delay=0.001, duplicate=0.1,
                    wall_timeout=60)
    assert res.retries > 0 and not res.timed_out
    assert res.region_violations == 0 and res.collisions == 0 and res.all_arrived
    assert discrete_outcome(res) == discrete_outcome(ref)


def test_inprocess_kill_inside_a_region_blocks_it():
    c = crossing(priorities=["b", "a"])
    res = run_fleet(c, seed=0, procs=False, kill={"b": 8.5}, start_delay={"a": 3.0},
                    deadlock_timeout=5.0, vehicle_timeout=0.5)
    assert res.dead == ["b"]
    # b entered the crossing and never left it
    assert [row[0] for row in res.occupancy[c.regions[0].id] if row[2] is None] == ["b"]
    assert "a" not in res.entries.get(c.regions[0].id, [])
    assert res.region_violations == 0 and not res.arrived["a"]
    assert any(e["kind"] == "failed" and e["robot"] == "b" for e in res.events)


def test_inprocess_arbiter_restart_recovers_without_double_grant():
    c = four_way()
    res = run_fleet(c, seed=3, procs=False, restart_arbiter=[3.0, 5.5], loss=0.1)
    assert res.arbiter_restarts == 2
    assert res.region_violations == 0 and res.collisions == 0 and res.all_arrived
    for rid, rows in res.occupancy.items():   # one robot inside at a time, in every region
        rows = sorted(rows, key=lambda x: x[1])
        for prev, nxt in zip(rows, rows[1:]):
            assert prev[2] is not None and nxt[1] >= prev[2], (rid, prev, nxt)


def test_inprocess_arbiter_restart_while_one_robot_waits_for_another_inside():
    """b is inside the crossing and a waits for it when the arbiter restarts: the new arbiter
    learns from b's report that b holds the section, so a keeps waiting (without the
    restore, a would be let in: see the regression check below)."""
    c = crossing(priorities=["b", "a"])
    rid = c.regions[0].id
    res = run_fleet(c, seed=0, procs=False, restart_arbiter=[8.0], start_delay={"a": 3.0})
    assert res.region_violations == 0 and res.all_arrived
    assert [row[0] for row in res.occupancy[rid]] == ["b", "a"]
    holds = [e for e in res.events if e["kind"] == "hold" and e["robot"] == "a"]
    assert any(e["t"] >= 8.0 and "owned by b" in e["detail"] for e in holds)


def test_regress_restart_without_restored_grants_would_double_grant(monkeypatch):
    """The restart check above can fail: an arbiter that ignores what controllers hold
    lets a into the crossing while b is inside."""
    c = crossing(priorities=["b", "a"])
    orig = ArbiterService._restore
    monkeypatch.setattr(ArbiterService, "_restore",
                        lambda self, r, report, held: orig(self, r, report, []))
    res = run_fleet(c, seed=0, procs=False, restart_arbiter=[8.0], start_delay={"a": 3.0})
    assert res.region_violations > 0



# -- the CLI -----------------------------------------------------------------------------------

def test_cpad_fleet_cli_compares_with_the_in_process_run(tmp_path):
    import pathlib

    from sim2d.cli import main

    ex = pathlib.Path(__file__).resolve().parents[1] / "examples" / "fig9_corridor.toml"
    if not ex.exists():
        pytest.skip("examples/fig9_corridor.toml is not in this checkout")
    out = tmp_path / "fleet.json"
    assert main(["fleet", str(ex), "--compare", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["equal"] is True and d["fleet"]["region_violations"] == 0
    assert main(["fleet", str(tmp_path / "nope.toml")]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["fleet", str(bad)]) == 2


def test_zenoh_config_refuses_bad_settings():
    from cpad.zenoh_transport import zenoh_config

    with pytest.raises(ValueError, match="mode"):
        zenoh_config(mode="broker")
    with pytest.raises(ValueError, match="password needs a user"):
        zenoh_config(password="x")
    cfg = zenoh_config(mode="client", connect=["tcp/127.0.0.1:1"], user="a", password="p")
    assert cfg["scouting"]["multicast"]["enabled"] is False
    assert cfg["transport"]["auth"]["usrpwd"] == {"user": "a", "password": "p"}


# -- free-running ------------------------------------------------------------------------------

def test_free_running_controllers_and_a_ticking_arbiter_stay_safe():
    """No lockstep: the arbiter decides on its own timer, controllers report and apply at their
    own pace through a lossy transport; time runs 10x faster than the wall clock."""
    import threading
    import time

    c = crossing()
    base = InProcessTransport()
    t0 = time.monotonic()

    def clock():
        return 10.0 * (time.monotonic() - t0)

    svc = ArbiterService(c, LossyTransport(base, loss=0.2, seed=1), report_timeout=5.0)
    svc.run_every(0.005, clock)
    vehicles = {r: KinematicVehicle(c.paths[r], max_speed=1.0) for r in c.paths}
    ctls = {r: RemoteController(r, vehicles[r], c, LossyTransport(base, loss=0.2, seed=2 + k),
                                attempts=20, timeout=0.05)
            for k, r in enumerate(c.paths)}
    reg = c.regions[0]
    both_inside = 0
    try:
        for ctl in ctls.values():
            ctl.start()
        last = clock()
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            t = clock()
            for r, ctl in ctls.items():
                ctl.cycle(t)
            for v in vehicles.values():
                v.step(t - last)
            last = t
            ins = [r for r in c.paths if reg.interval(r).lo < vehicles[r].progress
                   < reg.interval(r).hi]
            both_inside += len(ins) == 2
            if all(v.status().state.value == "arrived" for v in vehicles.values()):
                break
            time.sleep(0.002)
    finally:
        svc.close()
        threading.Event().wait(0.01)
    assert both_inside == 0
    assert all(v.status().state.value == "arrived" for v in vehicles.values())
