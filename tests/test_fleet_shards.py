"""Sharded arbiters (cpad.fleet.shards): on the same reports, N shards decide what one arbiter
decides; bad shard maps and reports to the wrong shard are refused and counted."""

from __future__ import annotations

import random

import pytest

import cpad
from cpad.fleet import FleetKeys, decode, encode
from cpad.fleet.shards import ShardError, ShardMap, ShardService
from cpad.runtime import Arbiter, RobotMode, RobotReport


def _site(n_north: int = 6, spacing: float = 6.0):
    """Three robots east across the whole site, ``n_north`` northbound lanes crossing them
    (6 m apart: a robot's next hold point is never within a grant's reach of its last), one
    hard precedence and a pair following on one lane."""
    paths = {f"e{k}": [(-4.0, 3.0 * k), (spacing * n_north + 4.0, 3.0 * k)] for k in range(3)}
    for j in range(n_north):
        x = spacing * j + 1.0
        paths[f"n{j}"] = [(x, -6.0 - 1.5 * j), (x, 12.0)]
    return cpad.build(paths, cpad.Footprint(0.4), margin=0.2, follow=True)


def _drive(coord, shards: int, seed: int, steps: int = 350) -> int:
    rng = random.Random(seed)
    one = Arbiter(coord, report_timeout=0.45)
    m = ShardMap.partition(coord, shards)
    arbs = [Arbiter(coord, report_timeout=0.45, decides=m.sections(i)) for i in range(shards)]
    s = {r: 0.0 for r in coord.paths}
    mode = {r: RobotMode.MOVING for r in coord.paths}
    lim = {r: 0.0 for r in coord.paths}
    spanning = sum(len(m.shards_of(r)) > 1 for r in coord.paths)
    assert spanning >= 3, "the layout should have robots reporting to several shards"
    for k in range(steps):
        t = 0.1 * k
        reps = []
        for r in coord.paths:
            if rng.random() < 0.1:
                continue
            L = coord.paths[r].length
            if rng.random() < 0.02:
                mode[r] = rng.choice([RobotMode.STOPPED, RobotMode.MOVING, RobotMode.FAILED])
            elif mode[r] is not RobotMode.MOVING and rng.random() < 0.3:
                mode[r] = RobotMode.MOVING
            if mode[r] is RobotMode.MOVING:
                s[r] = min(lim[r], s[r] + rng.uniform(0.0, 0.3), L)
            md = RobotMode.ARRIVED if s[r] >= L - 1e-9 else mode[r]
            reps.append(RobotReport(r, s[r], 1.0 if md is RobotMode.MOVING else 0.0, md, t))
        ref = one.update(t, reps)
        for i, a in enumerate(arbs):
            for r in coord.paths:     # what its report lists as held from the other shards
                if i in m.shards_of(r):
                    a.hold_elsewhere(r, {sid for j, b in enumerate(arbs) if j != i
                                         for sid in b.granted(r)})
            a.update(t, [rep for rep in reps if i in m.shards_of(rep.robot)])
        for r in coord.paths:
            got = min(arbs[i].decisions[r].limit for i in m.shards_of(r))
            assert got == pytest.approx(ref[r].limit), f"step {k}: {r}"
            assert set().union(*(a.granted(r) for a in arbs)) == set(one.granted(r))
            lim[r] = got
        owners = {}
        for i, a in enumerate(arbs):
            for rid, who in a.owner.items():
                if m.region_shard.get(rid) == i:
                    owners[rid] = who
        assert owners == {rid: who for rid, who in one.owner.items() if rid in m.region_shard}
    return sum(e.kind == "grant" for e in one.events)


@pytest.mark.parametrize("shards,seed", [(2, 0), (3, 1), (2, 2)])
def test_shards_decide_what_one_arbiter_decides(shards, seed):
    assert _drive(_site(), shards, seed) > 10


def test_a_section_is_never_split_and_claims_are_checked():
    c = _site()
    m = ShardMap.partition(c, 3)
    for secs in c.sections.values():
        for sec in secs:
            assert {m.region_shard[rid] for rid in sec.regions} == {m.section_shard[sec.id]}
    sa = c.sections_of("e0")[0]
    sb = next(s for s in c.sections_of(c.region(sa.regions[0]).other("e0"))
              if sa.regions[0] in s.regions)
    claims = {0: [sa.id], 1: [sb.id]}
    rest = [s.id for secs in c.sections.values() for s in secs if s.id not in (sa.id, sb.id)]
    with pytest.raises(ShardError, match="never split"):
        ShardMap.from_claims(c, {**claims, 2: rest})
    with pytest.raises(ShardError, match="claimed by shards 0 and 1"):
        ShardMap.from_claims(c, {0: [sa.id, sb.id] + rest, 1: [sa.id]})
    with pytest.raises(ShardError, match="decided by no shard"):
        ShardMap.from_claims(c, {0: rest})
    with pytest.raises(ShardError, match="does not exist"):
        ShardMap.from_claims(c, {0: [10_000] + rest + [sa.id, sb.id]})
    with pytest.raises(ShardError, match="not in 1..64"):
        ShardMap.partition(c, 65)


def test_a_report_to_the_wrong_shard_is_refused_and_counted():
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)],
                    "c": [(100, 0), (110, 0)], "d": [(105, -5), (105, 5)]}, 0.5)
    svc = ShardService(c, shard=0, shards=2)
    k = FleetKeys()
    assert svc.accepts("a") and not svc.accepts("c")
    rep = encode("report", robot="c", session=1, seq=1, t=0.0, s=0.0, speed=0.0,
                 mode="moving", held=[], epoch=None)
    out = decode(svc.handle(k.shard_arbiter(0, "c"), rep), "refused")
    assert "wrong_shard" in out["why"] and svc.dropped["wrong_shard"] == 1
    ok = encode("report", robot="a", session=1, seq=1, t=0.0, s=0.0, speed=0.0,
                mode="moving", held=[], epoch=None)
    svc.tick(0.0)
    assert decode(svc.handle(k.shard_arbiter(0, "a"), ok), "decision")["robot"] == "a"
    with pytest.raises(ShardError):
        ShardService(c, shard=2, shards=2)


def test_a_shard_never_grants_past_a_section_another_shard_has_not_granted():
    """e0 waits at its first crossing (shard 0: n0 is inside); its second (shard 1) is within
    reach of the grant, but shard 1 grants it only once e0 holds the first: a robot waiting
    at one shard's section never holds another's further on (no hold-and-wait)."""
    c = cpad.build({"e0": [(0, 0), (12, 0)], "n0": [(3, -6), (3, 6)], "n1": [(6.2, -6), (6.2, 6)]},
                   cpad.Footprint(0.4), margin=0.2)
    s0, s1 = c.sections_of("e0")
    owner = {s.id: 0 for s in c.sections_of("n0")} | {s.id: 1 for s in c.sections_of("n1")}
    m = ShardMap(c, {**owner, s0.id: 0, s1.id: 1}, 2)
    a0 = Arbiter(c, decides=m.sections(0))
    a1 = Arbiter(c, decides=m.sections(1))
    n0_in = c.region(s0.regions[0]).interval("n0")
    hold_n0 = c.sections_of("n0")[0].hold_s
    first = [RobotReport("e0", 0.0, 0.0, "stopped", 0.0),
             RobotReport("n0", hold_n0, 0.0, "holding", 0.0),
             RobotReport("n1", 0.0, 0.0, "stopped", 0.0)]
    a0.update(0.0, first)                       # n0 is granted its crossing first
    a1.update(0.0, first)
    reps = [RobotReport("e0", s0.hold_s, 3.5, "moving", 0.0),   # fast: s1 within reach
            RobotReport("n0", 0.5 * (n0_in.lo + n0_in.hi), 1.0, "moving", 0.0),
            RobotReport("n1", 0.0, 0.0, "stopped", 0.0)]
    a0.update(0.05, reps)
    assert s0.id not in a0.granted("e0")
    reach = c.stopping_distance["e0"] + 3.5 * a1.grant_horizon
    assert s1.hold_s - s0.hold_s < reach       # within a grant's reach
    a1.update(0.05, reps)
    assert s1.id not in a1.granted("e0") and a1.decisions["e0"].limit >= s0.hold_s
    # n0 leaves: shard 0 grants e0 its first crossing; e0 holds it; then shard 1 its second
    reps[1] = RobotReport("n0", n0_in.hi + 0.5, 1.0, "moving", 0.1)
    a0.update(0.1, reps)
    assert s0.id in a0.granted("e0")
    a1.hold_elsewhere("e0", a0.granted("e0"))
    a1.update(0.1, [RobotReport("e0", s0.hold_s, 3.5, "moving", 0.1)])
    assert s1.id in a1.granted("e0")


def test_a_standby_waits_while_its_primary_lives_then_takes_over_and_recovers():
    """Over Zenoh: a second primary for a served shard is refused; a standby waits (counting
    its looks) while the primary lives and takes the shard when the primary's session dies;
    the new shard arbiter grants nothing until the robots report what they hold, then keeps
    the grant the robot reports (never a double grant)."""
    import threading
    import time

    from cpad.fleet.shards import take_shard
    from cpad.zenoh_transport import ZenohTransport, zenoh_config
    from sim2d.fleet import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = ZenohTransport(zenoh_config(mode="router", listen=[ep]))
    cfg = zenoh_config(mode="client", connect=[ep])
    primary, standby, other = (ZenohTransport(cfg) for _ in range(3))
    try:
        assert take_shard(primary, 1, fleet="t") is not None
        with pytest.raises(ShardError, match="served already"):
            take_shard(other, 1, fleet="t")
        got: list = []
        th = threading.Thread(target=lambda: got.append(
            take_shard(standby, 1, fleet="t", standby=True, poll=0.05)), daemon=True)
        th.start()
        time.sleep(0.5)
        assert not got and take_shard.refused >= 2
        primary.close()                      # the primary dies
        th.join(timeout=10)
        assert got and got[0] is not None
    finally:
        for t in (other, standby, primary, router):
            t.close()
    # the standby starts as a restarted arbiter: recovering until the robots have reported
    c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)],
                    "c": [(100, 0), (110, 0)], "d": [(105, -5), (105, 5)]}, 0.5)
    first = ShardService(c, shard=0, shards=2, recover_timeout=60.0)
    k = FleetKeys()
    sa = c.sections_of("a")[0]
    first.tick(0.0)
    rep = lambda r, seq, s, held=(): encode(  # noqa: E731
        "report", robot=r, session=1, seq=seq, t=0.0, s=s, speed=0.0, mode="holding",
        held=list(held), epoch=None)
    first.handle(k.shard_arbiter(0, "a"), rep("a", 1, sa.hold_s))
    first.handle(k.shard_arbiter(0, "b"), rep("b", 1, 0.0))
    first.tick(0.1)
    (g,) = [g for g in first.grants() if g.robot == "a"]
    second = ShardService(c, shard=0, shards=2, recover_timeout=60.0)   # after the take-over
    second.tick(0.0)
    d = decode(second.handle(k.shard_arbiter(0, "b"), rep("b", 2, 0.0)), "decision")
    assert d["recovering"] and d["offers"] == []
    second.handle(k.shard_arbiter(0, "a"), rep("a", 2, sa.hold_s + 0.1,
                                               [{"sid": sa.id, "gid": g.gid}]))
    second.tick(0.2)
    assert not second.recovering
    assert [(x.robot, x.sid, x.gid) for x in second.grants()] == [("a", sa.id, g.gid)]


def test_robots_across_two_shards_arrive_safely_in_process():
    """The east robots cross both shards' sections: their controllers report to both, ack
    each offer at its shard and drive on the least limit; everyone arrives, no two robots are
    ever inside one region, no shard saw a report it should not have."""
    from cpad.executor import RegionMonitor
    from cpad.fleet import FreeRunningNode
    from cpad.fleet.shard_client import ShardedController
    from cpad.kinematic import KinematicVehicle
    from cpad.transport import InProcessTransport

    c = _site(n_north=4)
    m = ShardMap.partition(c, 2)
    tr = InProcessTransport()
    now = [0.0]
    svcs = [ShardService(c, tr, shard=i, shards=2, shard_map=m, lease=5.0, report_timeout=60.0,
                         recover_timeout=60.0) for i in range(2)]
    for s in svcs:
        s.run_every(3600.0, clock=lambda: now[0])
    nodes = {r: FreeRunningNode(r, KinematicVehicle(c.paths[r], max_speed=2.0), c, tr,
                                rate=10.0, clock=lambda: now[0], shard_map=m)
             for r in c.paths}
    assert sum(isinstance(n.ctl, ShardedController) for n in nodes.values()) == 3

    class View:
        regions = {r.id: r for r in c.regions}

        def progress(self, r):
            return nodes[r].ctl.s

    mon = RegionMonitor(c)
    try:
        for step in range(600):
            now[0] += 0.1
            for n in nodes.values():
                n.cycle()
            mon.observe(now[0], View())
            if all(n.arrived for n in nodes.values()):
                break
        assert all(n.arrived for n in nodes.values()), {r: n.ctl.s for r, n in nodes.items()}
        assert mon.violations == 0
        assert all(not s.dropped.get("wrong_shard") for s in svcs)
        assert all(n.ctl.refused_offers == 0 for n in nodes.values()
                   if isinstance(n.ctl, ShardedController))
        for s in svcs:      # each shard granted the east robots their crossings there
            assert {g["robot"] for g in s.grant_log} >= {"e0", "e1", "e2"}
    finally:
        for n in nodes.values():
            n.close()
        for s in svcs:
            s.close()
