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
