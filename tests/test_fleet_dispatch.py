"""The dispatcher over a fleet (cpad.fleet.dispatch_node, cpad.fleet.join_service): the
arbiter service joins the dispatcher's legs and the robots' nodes follow the new paths; tasks
submitted on the tasks key; bad messages refused and counted; and one short real
``cpad fleet --procs --realtime --json`` of a lifelong scenario."""

from __future__ import annotations

import json

import pytest

from cpad.builder import Coordination
from cpad.dispatch import Dispatcher, stand_paths
from cpad.executor import RegionMonitor
from cpad.fleet import ArbiterService, FleetKeys, RemoteController, decode, encode
from cpad.fleet.dispatch_node import DispatcherNode, submit_task
from cpad.fleet.messages import path_id
from cpad.kinematic import KinematicVehicle
from cpad.planning import FreeSpace
from cpad.transport import InProcessTransport

ROOM = FreeSpace((0, 0, 20, 10), [[(8, 3), (12, 3), (12, 7), (8, 7)]])


class _Fleet:
    """An arbiter service, a dispatcher node and a remote controller per robot over the
    in-process transport, in lockstep on one virtual clock."""

    def __init__(self, **dkw):
        import cpad

        self.tr = InProcessTransport()
        self.d = Dispatcher({"a": (2, 2), "b": (2, 8)}, map=ROOM, radius=0.4, **dkw)
        coord = cpad.build(stand_paths(self.d), self.d.radius, margin=self.d.paths.margin,
                           speeds=self.d.speed)
        self.svc = ArbiterService(coord, self.tr, report_timeout=5.0)
        self.t = 0.0
        self.node = DispatcherNode(self.d, self.tr, clock=lambda: self.t)
        self.veh, self.ctl = {}, {}
        for r in ("a", "b"):
            self.veh[r] = KinematicVehicle(coord.paths[r], max_speed=1.0, name=r)
            own = Coordination.from_dict(coord.to_dict())   # each node its own copy
            self.ctl[r] = RemoteController(r, self.veh[r], own, self.tr, speed=1.0)
            self.ctl[r].start()
        self.monitor = RegionMonitor(self.svc.coord)
        self._regions = (-1, {})
        self.step = 0

    @property
    def regions(self):   # what the region monitor reads (a new dict on each layout change)
        if self._regions[0] != self.svc.version:
            self._regions = (self.svc.version, {x.id: x for x in self.svc.coord.regions})
        return self._regions[1]

    def progress(self, r):
        # on the service's path of r (a node that has not taken its new one stands at its start)
        c = self.ctl[r]
        return c.s if c.path_id == path_id(self.svc.coord.paths[r]) else 0.0

    def run(self, seconds, dt=0.1):
        for _ in range(int(round(seconds / dt))):
            for c in self.ctl.values():
                c.report(self.t)
            self.svc.handle_control("", encode("decide", step=self.step, t=self.t))
            self.node.cycle()
            for c in self.ctl.values():
                c.poll(self.t)
                c.apply(self.t)
            self.monitor.coord = self.svc.coord
            self.monitor.observe(self.t, self)
            for v in self.veh.values():
                v.step(dt)
            self.step += 1
            self.t = round(self.t + dt, 9)


def test_submitted_tasks_are_finished_by_remote_controllers_with_no_region_violation():
    f = _Fleet()
    k = FleetKeys()
    ans = submit_task(f.tr, {"id": "t1", "errands": [[16, 8], [16, 2]], "service": 1.0})
    assert ans["status"] == "accepted" and ans["id"] == "t1"
    assert submit_task(f.tr, {"id": "t2", "errands": [[6, 5]]})["status"] == "accepted"
    f.run(25.0)
    ans = submit_task(f.tr, {"id": "t3", "errands": [[17, 5]]})   # while it runs
    assert ans["status"] == "accepted"
    f.run(30.0)
    s = f.node.summary()
    assert s["finished"] == 3, s
    rows = {t["id"]: t for t in s["tasks"]}
    assert rows["t3"]["release"] == pytest.approx(25.0, abs=0.15)   # the node's time
    assert rows["t1"]["service"] == pytest.approx(2.0)
    assert f.monitor.violations == 0
    # the legs joined at the arbiter: its paths are the legs, the nodes drove them
    assert s["node"]["joins"]["accepted"] >= 4
    assert sum(c.joins for c in f.ctl.values()) >= 4
    assert f.svc.version >= 4
    for r, c in f.ctl.items():
        assert c.path_id == path_id(f.svc.coord.paths[r])
    # what the dispatcher reads of the fleet, from the service
    st = decode(f.tr.request(k.dispatch, encode("robots", seq=7)), "fleet")
    assert st["seq"] == 7 and set(st["robots"]) == {"a", "b"}
    assert all(x["parked"] for x in st["robots"].values())


def test_bad_submissions_and_bad_join_requests_are_refused_and_counted():
    f = _Fleet(queue_limit=1)
    k = FleetKeys()
    bad = [
        (b"not json", "malformed"),
        (encode("submit", task={"id": "x", "errands": [[16, 8]], "release": "soon"}), "release"),
        (encode("submit", task={"id": "y", "errands": [[10, 5]]}), "blocked"),
        (encode("submit", task={"id": "z", "errands": [[40, 5]]}), "off the map"),
        (encode("submit", task={"errands": [[16, 8]]}), "id"),
    ]
    for payload, why in bad:
        ans = decode(f.tr.request(k.submit, payload), "submitted")
        assert ans["status"] == "refused" and why in ans["why"], (why, ans)
    assert sum(f.node.refused.values()) == len(bad)
    f.run(0.3)   # the service has recovered (its first step)
    # the arbiter's side: malformed, unknown robot, a path not naming its points, a robot
    # not parked, a path that does not start where it stands
    assert decode(f.tr.request(k.dispatch, b"{}"), "refused")
    ans = decode(f.tr.request(k.dispatch, encode("join", robot="zz", seq=1, path="p",
                                                 points=[(0, 0), (1, 0)])), "refused")
    assert "unknown robot" in ans["why"]
    pts = [(2.0, 2.0), (5.0, 2.0)]
    ans = decode(f.tr.request(k.dispatch, encode("join", robot="a", seq=2, path="nope",
                                                 points=pts)), "joined")
    assert ans["status"] == "refused" and "does not name" in ans["reason"]
    far = [(6.0, 2.0), (7.0, 2.0)]
    ans = decode(f.tr.request(k.dispatch, encode("join", robot="a", seq=3, path=path_id(far),
                                                 points=far)), "joined")
    assert ans["status"] == "refused" and "starts" in ans["reason"]
    assert f.svc.dropped.get("malformed", 0) >= 2 and f.svc.dropped.get("unknown", 0) == 1
    assert sum(f.node.refused.values()) == len(bad)
    assert submit_task(f.tr, {"id": "q1", "errands": [[16, 8]]})["status"] == "accepted"
    ans = submit_task(f.tr, {"id": "q2", "errands": [[16, 2]]})   # the queue holds one
    assert ans["status"] == "refused" and "queue full" in ans["why"]
    assert submit_task(f.tr, {"id": "q1", "errands": [[16, 8]]})["status"] == "refused"
    f.run(3.0)
    r = f.d.records["q1"].robot   # on its leg: a join for it must wait
    here = [(float(x), float(y)) for x in [f.veh[r].pose().x] for y in [f.veh[r].pose().y]]
    leg = here + [(here[0][0] + 1.0, here[0][1])]
    ans = decode(f.tr.request(k.dispatch, encode("join", robot=r, seq=4, path=path_id(leg),
                                                 points=leg)), "joined")
    assert ans["status"] == "retry" and "not parked" in ans["reason"]
    f.run(17.0)   # the node goes on
    assert f.node.summary()["finished"] == 1


TINY = """
format = 1
name = "tiny_fleet_tasks"
seed = 1
dt = 0.05

[world]
bounds = [0.0, 0.0, 20.0, 10.0]
obstacles = [{polygon = [[8, 3], [12, 3], [12, 7], [8, 7]], name = "shelf"}]

[dispatch]
horizon = 14.0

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
errands = [[6, 8]]
service = 1.0

[[tasks]]
id = "t2"
errands = [[6, 2]]

[[tasks]]
id = "t3"
errands = [[3.5, 5]]
release = 3.0
"""


@pytest.mark.slow
def test_cpad_fleet_realtime_of_a_lifelong_scenario_writes_the_tasks_part(tmp_path):
    pytest.importorskip("zenoh")
    from sim2d.cli import main

    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    out = tmp_path / "o.json"
    code = main(["fleet", str(p), "--procs", "--realtime", "--json", str(out)])
    doc = json.loads(out.read_text())
    assert code == 0, doc.get("fleet")
    assert doc["region_violations"] == 0 and not doc["deadlock"]
    tasks = doc["tasks"]
    assert tasks["finished"] == 3, tasks
    assert {t["id"] for t in tasks["tasks"] if t["finish"] is not None} == {"t1", "t2", "t3"}
    assert tasks["node"]["joins"]["accepted"] >= 3
    # every robot drove legs the arbiter joined (the watcher read them from its layout file)
    assert doc["fleet"]["replanned"] == ["a", "b"] and doc["fleet"]["layouts"] >= 2


@pytest.mark.parametrize("args, why", [
    (["submit", "--connect", "tcp/127.0.0.1:1"], "--task JSON is required"),
    (["dispatcher", "--connect", "tcp/127.0.0.1:1"], "--coord is required"),
    (["dispatcher", "--connect", "tcp/127.0.0.1:1", "--coord", "c.json"], "--scenario is required"),
])
def test_cpad_node_dispatcher_and_submit_bad_arguments_exit_2_with_one_line(args, why, capsys):
    from sim2d.fleet.node_cli import main

    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert why in err and len(err.splitlines()) == 1
