"""The fleet at scale, fast and in process: pushed decisions, many nodes in one process
(``sim2d.fleet.host``), a report's cost in decisions (the service steps the robots a report
can change, not the fleet)."""

from __future__ import annotations

import pytest

import cpad
from cpad.fleet import ArbiterService, FleetKeys, FreeRunningNode, decode, encode
from cpad.kinematic import KinematicVehicle
from cpad.transport import InProcessTransport


def _cross():
    return cpad.build({"a": [(0, 0), (12, 0)], "b": [(6, -8), (6, 8)]}, cpad.Footprint(0.5),
                      margin=0.2)


def _fleet(c, now, **kw):
    tr = InProcessTransport()
    svc = ArbiterService(c, tr, lease=5.0, report_timeout=60.0, recover_timeout=60.0, **kw)
    svc.run_every(3600.0, clock=lambda: now[0])          # the timer never decides here
    nodes = {r: FreeRunningNode(r, KinematicVehicle(c.paths[r], max_speed=2.0), c, tr,
                                rate=10.0, clock=lambda: now[0]) for r in c.paths}
    return tr, svc, nodes


def test_a_release_is_pushed_to_the_waiting_robot_and_acted_on_at_once():
    """b crosses first; a waits at its hold point. b's report that it left the crossing
    grants a: the decision is pushed to a, whose node acknowledges it at once (a holds the
    confirmed grant before its own next cycle), and the grant log says it was pushed."""
    c = _cross()
    sa = c.sections_of("a")[0]
    now = [0.0]
    tr, svc, nodes = _fleet(c, now)
    a, b = nodes["a"], nodes["b"]
    try:
        b.start_delay = 0.0
        a.start_delay = 1.0          # a starts late: b is granted first
        for _ in range(200):
            now[0] += 0.1
            b.cycle()
            if sa.id in svc.arbiter.granted("a"):
                break                # granted on b's report, between a's cycles
            a.cycle()
        assert sa.id in a.ctl.held, "a did not take the pushed grant at once"
        assert a.ctl.pushed >= 1 and svc.pusher.pushed >= 1
        (rec,) = [g for g in svc.grant_log if g["robot"] == "a"]
        assert rec["trigger"][0] == "b"          # b's report made it possible
        assert any(rec["gid"] in gids for _, gids in a.push_log)
    finally:
        for n in nodes.values():
            n.close()
        svc.close()


def test_without_push_the_grant_waits_for_the_grantees_next_report():
    c = _cross()
    sa = c.sections_of("a")[0]
    now = [0.0]
    tr, svc, nodes = _fleet(c, now, push=False)
    a, b = nodes["a"], nodes["b"]
    try:
        a.start_delay = 1.0
        for _ in range(200):
            now[0] += 0.1
            b.cycle()
            if sa.id in svc.arbiter.granted("a"):
                break
            a.cycle()
        assert sa.id not in a.ctl.held and a.ctl.pushed == 0
        now[0] += 0.1
        a.cycle()
        assert sa.id in a.ctl.held
    finally:
        for n in nodes.values():
            n.close()
        svc.close()


def test_an_older_decision_is_not_taken_after_a_newer_one():
    """Decisions carry the arbiter's count per robot (Decision.n): a push that arrives after
    a newer reply, or a copy of an old one, is not taken."""
    c = _cross()
    now = [0.0]
    tr, svc, nodes = _fleet(c, now)
    a = nodes["a"]
    try:
        a.cycle()
        a.cycle()
        old = svc.push_payload("a")          # n = k
        a.cycle()                             # a reply with a later n
        assert a.ctl.take_pushed(old) is None
        new = svc.push_payload("a")
        assert a.ctl.take_pushed(new) is not None        # newer than the reply: taken
        assert a.ctl.take_pushed(new) is None            # a copy of it: not again
        a.cycle()                                         # a new request: a push of the
        assert a.ctl.take_pushed(new) is None            # older sequence is not taken
    finally:
        for n in nodes.values():
            n.close()
        svc.close()


def test_a_report_beyond_its_path_is_refused_and_changes_nothing():
    c = _cross()
    svc = ArbiterService(c, report_timeout=60.0)
    k = FleetKeys()
    svc.tick(0.0)
    bad = encode("report", robot="a", session=1, seq=1, t=0.0, s=c.paths["a"].length + 5.0,
                 speed=0.0, mode="moving", held=[], epoch=None)
    out = decode(svc.handle(k.arbiter("a"), bad), "refused")
    assert "off its path" in out["why"] and svc.dropped["malformed"] == 1
    assert svc.arbiter.state("a").s == 0.0 and svc.reports == 0


@pytest.mark.slow
def test_many_nodes_in_one_process_with_their_own_faults():
    """A NodeHost of 16 nodes over one in-process transport: the lossy ones retry, the one
    silent from the start is failed by the arbiter (it keeps its regions), the others arrive
    and no two robots are ever inside one region."""
    import threading

    from cpad.executor import RegionMonitor
    from sim2d.fleet.host import NodeFaults, NodeHost

    paths = {}
    for k in range(4):
        paths[f"e{k}"] = [(-6.0, 3.0 * k), (12.0, 3.0 * k)]
        paths[f"n{k}"] = [(3.0 * k, -6.0 - k), (3.0 * k, 14.0)]
    for k in range(8):     # far away, on their own
        paths[f"f{k}"] = [(100.0 + 3 * k, 0.0), (100.0 + 3 * k, 10.0)]
    c = cpad.build(paths, cpad.Footprint(0.4), margin=0.2)
    tr = InProcessTransport()
    svc = ArbiterService(c, tr, lease=2.0, report_timeout=0.6, recover_timeout=1.0)
    svc.run_every(0.05)
    faults = {"e1": NodeFaults(loss=0.2), "n2": NodeFaults(delay=0.01, duplicate=0.1),
              "f3": NodeFaults(silent=(0.0, 1e9))}
    host = NodeHost(c, tr, rate=20.0, speed=3.0, faults=faults, seed=1, workers=4)
    mon = RegionMonitor(c)
    stop = threading.Event()

    class View:
        regions = {r.id: r for r in c.regions}

        def progress(self, r):
            return host.nodes[r].ctl.s

    def watch():
        while not stop.wait(0.01):
            mon.observe(0.0, View())

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    try:
        host.start()
        others = [r for r in c.paths if r != "f3"]
        for _ in range(400):
            if all(host.nodes[r].arrived for r in others):
                break
            stop.wait(0.1)
        assert all(host.nodes[r].arrived for r in others)
        assert svc.arbiter.state("f3").failed and not host.nodes["f3"].arrived
        assert host.nodes["e1"].ctl.retries > 0
        assert mon.violations == 0 and host.errors == 0
        assert host.counts()["cycles"] > 16
    finally:
        stop.set()
        th.join()
        host.close()
        svc.close()


def test_a_recovering_arbiter_keeps_a_trailing_robot_behind_its_leader():
    """While the arbiter recovers (not every robot has reported yet), a robot on a trail is
    told no more than its trail allows from its leader's last known progress, not its
    path's end: its controller passes trailed sections on that limit alone."""
    from cpad.planning import from_timed_paths

    tp = from_timed_paths({"a": [(x, 0) for x in range(0, 10)],
                           "b": [(x - 2, 0) for x in range(0, 10)],
                           "c": [(5, 7)] * 4 + [(5, y) for y in range(7, -3, -1)]}, 0.3)
    c = tp.coordination
    assert any(t.robot == "b" and t.leader == "a" for t in c.trails)
    svc = ArbiterService(c, report_timeout=60.0, recover_timeout=60.0)
    k = FleetKeys()
    svc.tick(0.0)
    rep = encode("report", robot="b", session=1, seq=1, t=0.0, s=0.0, speed=0.0,
                 mode="moving", held=[], epoch=None)
    svc.handle(k.arbiter("b"), rep)
    d = decode(svc.handle(k.arbiter("b"), encode("poll", robot="b", session=1, seq=2, t=0.0)),
               "decision")
    assert d["recovering"] and d["limit"] < c.paths["b"].length - 1.0
    assert d["limit"] == pytest.approx(svc.arbiter.trail_bound("b"))
