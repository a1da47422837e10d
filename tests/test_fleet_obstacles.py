"""Obstacles added to a running fleet (learned virtual paths over the fleet protocol): the
controllers take the new layout, robots hold at the new checkpoints while a person is on the
band, and a grant the change regrouped is never handed to another robot before its holder
has the new layout."""

from __future__ import annotations

import pytest

import cpad
from cpad import Footprint, ObstaclePath
from cpad.fleet import ArbiterService, LossyTransport, MessageError, RemoteController
from cpad.kinematic import KinematicVehicle
from cpad.runtime import ObstacleState
from cpad.transport import InProcessTransport

PATHS = {"a": [(0, 0), (20, 0)], "b": [(10, -10), (10, 10)]}
# Crosses a at x = 8.2, just before the a-b region: a's band and that region become one section.
PERSON = {"p": ObstaclePath([(8.2, -8), (8.2, 8)], radius=0.4, speed=1.2)}
# Crosses a just after the a-b region: the region and the band become one section, whose hold
# point is the region's.
BEYOND = {"p": ObstaclePath([(11.8, -8), (11.8, 8)], radius=0.4, speed=1.2)}
ON_BAND = {"p": [ObstacleState(8.0, 0.0)]}           # standing where the band crosses a
AWAY = {"p": [ObstacleState(15.9, 1.2)]}              # walked off the far end


def build():
    return cpad.build(PATHS, {k: Footprint(0.5) for k in PATHS}, margin=0.2)


class Fleet:
    """Two remote controllers with kinematic vehicles and an arbiter service, stepped by hand."""

    def __init__(self, transport=None, *, b_delay: float = 0.0, **svc_kw):
        self.base = InProcessTransport()
        self.svc = ArbiterService(build(), self.base, **svc_kw)
        tr = transport(self.base) if transport else self.base
        self.veh, self.ctl = {}, {}
        for r in PATHS:
            c = build()          # every node holds its own copy, as from Coordination.to_json
            self.veh[r] = KinematicVehicle(c.paths[r], max_speed=1.0, max_decel=2.0)
            self.ctl[r] = RemoteController(r, self.veh[r], c, tr, attempts=2, timeout=0.05)
        self.t, self.step_no, self.b_delay = 0.0, 0, b_delay
        self.inside_both = 0
        self.ctl["a"].start()

    def step(self, obstacles=None, dt: float = 0.1) -> None:
        if self.step_no == round(self.b_delay / dt):
            self.ctl["b"].start()
        for c in self.ctl.values():
            try:
                c.report(self.t)
            except TimeoutError:
                pass
        self.svc.tick(self.t, obstacles)
        for r, c in self.ctl.items():
            try:
                c.poll(self.t)
                c.apply(self.t)
            except TimeoutError:
                pass
            self.veh[r].step(dt)
        reg = next(g for g in self.svc.coord.regions if not g.obstacle)
        if all(reg.interval(r).lo < self.veh[r].progress < reg.interval(r).hi for r in PATHS):
            self.inside_both += 1
        self.t = round(self.t + dt, 9)
        self.step_no += 1

    def band(self):
        reg = next(g for g in self.svc.coord.regions if g.obstacle)
        return reg, next(s for s in self.svc.coord.sections_of("a") if reg.id in s.regions)


def test_a_band_added_mid_run_holds_the_robot_until_the_person_has_gone():
    saved = []                             # each layout, as a restarted arbiter would need it
    f = Fleet(b_delay=100.0, on_change=lambda c: saved.append(c.to_json()))   # b stays put
    for _ in range(10):
        f.step()
    f.svc.add_obstacles(PERSON)
    reg, sec = f.band()
    for _ in range(80):
        f.step(ON_BAND)
        assert f.veh["a"].progress <= sec.hold_s + 1e-9
    assert f.ctl["a"].layout == f.svc.layout and not f.ctl["a"].stale
    assert f.veh["a"].progress == pytest.approx(sec.hold_s, abs=0.02)    # it waits there ...
    assert f.ctl["a"].decision["reason"] == "obstacle p"
    for _ in range(200):
        f.step(AWAY)
    assert f.veh["a"].progress == pytest.approx(20.0)                   # ... then goes on
    # Removing it mid-run is a layout change too.
    f.svc.remove_obstacles(["p"])
    f.step()
    assert f.ctl["a"].layout == f.svc.layout and f.svc.version == 2
    assert [len(cpad.Coordination.from_json(j).obstacles) for j in saved] == [1, 0]


def test_a_regrouped_grant_stays_its_holders_until_it_has_the_new_layout():
    lost = {"on": False}

    def drop_a_syncs(base):
        class T:
            def __getattr__(self, name):
                return getattr(base, name)

            def request(self, key, payload, *, timeout=1.0):
                if lost["on"] and b'"sync"' in payload and key.endswith("/a"):
                    raise TimeoutError("lost")
                return base.request(key, payload, timeout=timeout)
        return T()

    f = Fleet(drop_a_syncs, b_delay=0.5)
    while not f.ctl["a"].held:             # a gets the a-b section, b waits at its hold point
        f.step()
    region = next(g.id for g in f.svc.coord.regions if not g.obstacle)
    assert f.svc.arbiter.owner[region] == {"a"}
    b_hold = f.ctl["b"].coord.sections_of("b")[0].hold_s
    lost["on"] = True
    f.svc.add_obstacles(BEYOND)
    reg, sec = f.band()
    for _ in range(30):
        f.step(ON_BAND)
        # a cannot take the layout: it uses no grant meanwhile and stops at the next hold
        # point ...
        assert f.ctl["a"].stale
        assert f.veh["a"].progress <= sec.hold_s + 1e-9
        # ... and the arbiter keeps the region it had for it: b may not have it yet
        assert f.svc.arbiter.owner.get(region) == {"a"}
        assert f.veh["b"].progress <= b_hold + 1e-9
    lost["on"] = False
    for _ in range(40):
        f.step(ON_BAND)
    assert f.ctl["a"].layout == f.svc.layout and not f.ctl["a"].stale
    assert "a" not in f.svc.arbiter.owner.get(region, set())   # let go: a stops before it
    assert f.veh["b"].progress > b_hold + 1.0                   # so b went
    for _ in range(300):
        f.step(AWAY)
    assert f.veh["a"].progress == pytest.approx(20.0) and f.veh["b"].progress == pytest.approx(20.0)
    assert f.inside_both == 0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_changes_over_a_lossy_transport_stay_safe_and_live(seed):
    f = Fleet(lambda base: LossyTransport(base, loss=0.2, seed=seed), b_delay=0.3)
    on_band, committed = 0, False
    for k in range(600):
        if k in (30, 200):
            f.svc.add_obstacles(PERSON)
            _, sec = f.band()
            committed = f.veh["a"].progress > sec.span.lo    # already on it: drives on
        if k == 150:
            f.svc.remove_obstacles(["p"])
        person_there = 30 <= k < 100 or 200 <= k < 260
        f.step(ON_BAND if person_there else AWAY)
        if person_there and not committed:
            iv = f.band()[0].interval("a")
            on_band += iv.lo < f.veh["a"].progress < iv.hi
    assert f.inside_both == 0 and on_band == 0
    assert sum(c.stale for c in f.ctl.values()) == 0
    assert all(v.progress == pytest.approx(20.0) for v in f.veh.values())
    assert f.ctl["a"].layout == f.svc.layout


def test_a_layout_with_another_path_is_refused():
    f = Fleet()
    other = cpad.build({"a": [(0, 1), (20, 1)], "b": PATHS["b"]},
                       {k: Footprint(0.5) for k in PATHS}, margin=0.2)
    f.svc.coord.paths["a"] = other.paths["a"]          # a broken arbiter
    f.svc.version += 1
    # (refused by the certificate first when the other path runs into an uncovered conflict)
    with pytest.raises(MessageError, match="another path|not safe as it claims"):
        f.ctl["a"].sync()
    assert f.ctl["a"].layout is None
    with pytest.raises(RuntimeError, match="recovering"):
        ArbiterService(build(), epoch="x").add_obstacles(PERSON)
