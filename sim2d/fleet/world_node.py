"""``cpad node world``: the sim2d world of a free-running fleet.

One process steps the scenario's pymunk world paced to wall time. Each of its robots has a
free-running node (:class:`cpad.fleet.FreeRunningNode`, one Zenoh session each with the
robot's own credentials) that cycles in the world's thread when its period has passed, on the
world's clock; the fleet's other robots (MAVLink, CAN, plugins) are mirrored in the world from
the poses they publish. Every step the world tells the arbiter where the people stand on the
virtual paths (an ``obstacles`` control message, as the ``clock`` user).

With the scenario's ``[motion_structure]`` on, the loop of ``sim2d.watching`` runs here as it
does in ``cpad run``: the observers' lidar feeds the map-watching agent, a robot whose path the
learned virtual paths cross replans (``MissionController.replan``, carried to the arbiter by
its controller) or gets obstacle checkpoints (sent to the arbiter as a layout change). With
``--watcher SOURCE`` the loop runs in that watcher node instead (:mod:`sim2d.fleet.watcher`):
this world publishes what its robots see and forwards the watcher's virtual paths.
"""

from __future__ import annotations

import json
import logging
import pathlib
import threading
import time
from typing import Any, Callable

from cpad.errors import InputError
from cpad.fleet import FleetKeys, FreeRunningNode, MessageError, decode, encode, encode_obstacles

from .watcher import LayoutView

__all__ = ["WorldNode"]

log = logging.getLogger(__name__)


class _ArbiterLink:
    """What ``sim2d.watching`` needs of the arbiter: obstacles added and removed go to the
    arbiter service (a layout change); the events stay here."""

    obstacle_clearance = 1.0     # cpad.runtime.Arbiter's default

    def __init__(self, node: "WorldNode"):
        self.node = node
        self.events: list = []

    def add_obstacles(self, obstacles: dict, *, remove=()) -> None:
        self.node.send_obstacles(add=obstacles, remove=list(remove))

    def remove_obstacles(self, ids) -> None:
        self.node.send_obstacles(remove=list(ids))


class WorldNode:
    """See the module docstring; ``loop()`` runs until ``stop`` is set."""

    def __init__(self, a: Any, coord: Any, stop: threading.Event, *,
                 connect: Callable[..., Any]):
        from ..runner import build_world
        from ..scenario import load_scenario

        self.scn = load_scenario(a.scenario)
        scn_ids, coord_ids = {r.id for r in self.scn.robots}, {str(r) for r in coord.paths}
        if scn_ids != coord_ids:   # the world simulates the scenario's robots on coord's paths
            raise InputError(f"--coord {a.coord}: its robots are not the scenario's "
                             f"({a.scenario}): only in the coordination "
                             f"{sorted(coord_ids - scn_ids)[:10]}, only in the scenario "
                             f"{sorted(scn_ids - coord_ids)[:10]}")
        self.coord = coord
        self.world = build_world(self.scn, seed=a.seed, paths=coord.paths)
        self.stop, self.result = stop, a.result
        self.keys = FleetKeys(a.fleet)
        names = [r for r in a.robots.split(",") if r]
        ids = {str(r): r for r in coord.paths}
        unknown = [r for r in names if r not in ids]
        if unknown:
            raise InputError(f"--robots: {', '.join(unknown)} not in {a.coord}")
        spec = {r.id: r for r in self.scn.robots}
        self.sessions: list = []
        self.nodes: dict = {}
        self.next: dict = {}

        def session(user: str) -> Any:
            pw = str(pathlib.Path(a.credentials) / f"{user}.pw") if a.credentials else None
            tr = connect(a, user=user if pw else None, password_file=pw)
            self.sessions.append(tr)
            return tr

        self.ctl = session("clock")
        for r in names:
            rid = ids[r]
            self.nodes[rid] = FreeRunningNode(
                rid, self.world.robot(rid), coord, session(r), fleet=a.fleet, rate=a.rate,
                speed=spec[rid].speed, start_delay=a.start_delay + spec[rid].start_delay,
                clock=lambda: self.world.t)
            self.next[rid] = 0.0
        self.others = {r for r in ids if ids[r] not in self.nodes}
        self.mirrored: dict = {}
        self.lock = threading.Lock()
        self.sub = self.ctl.subscribe(f"{self.keys.root}/state/*", self._mirror) \
            if self.others else None
        # obstacles messages are ordered by one number at the arbiter, whoever sends them: wall
        # microseconds, so a restarted world (or a watcher sending its own) is not read as old
        self._seq = 0
        # virtual paths, declared and learned: the arbiter is remote, so this node keeps its
        # own copy (sim2d.watching updates it with what it inserts)
        self.virtual_paths = dict(coord.obstacles)
        self.coord = LayoutView(coord, self.virtual_paths)
        self.hooks: list = []
        self.motion = None
        self.relay = None
        self.contacts: list[dict] = []     # the world's contacts, each with what moved (below)
        if self.scn.motion_structure.get("enabled"):
            if getattr(a, "watcher", None):
                self._serve_watcher(a.watcher)
            else:
                self._attach_motion_structure()

    # -- the Run-like surface sim2d.watching and sim2d.sensing use -------------------------
    @property
    def controllers(self) -> dict:
        return {r: n.ctl.mission for r, n in self.nodes.items()}

    @property
    def started(self) -> set:
        return {r for r, n in self.nodes.items() if n.started}

    def _attach_motion_structure(self) -> None:
        from ..watching import attach_motion_structure

        self.arbiter = _ArbiterLink(self)
        attach_motion_structure(self)

    def _serve_watcher(self, source: str) -> None:
        """The loop runs in the watcher node ``source``: publish what the robots see, forward
        its virtual paths to the arbiter (:mod:`sim2d.fleet.watcher`)."""
        from ..scenario import motion_structure_options
        from .watcher import WatcherRelay, WorldObservations

        o = motion_structure_options(self.scn.motion_structure, self.scn.path)
        observers = o.observers or [r.id for r in self.scn.robots if r.lidar]
        self.hooks.append(WorldObservations(self, observers, o.source))
        self.relay = WatcherRelay(self, source)
        self.hooks.append(self.relay)

    # -- the arbiter ---------------------------------------------------------------------
    def send_obstacles(self, *, add: dict | None = None, remove: list | None = None) -> bool:
        """The people's states on the virtual paths, and (``add``, ``remove``) a layout
        change; retried a few times (the states are sent again every step anyway). Whether
        the arbiter took it."""
        from cpad.geometry import Path  # noqa: F401 - ObstaclePath.path is one

        from ..runner import obstacle_states

        self._seq = max(self._seq + 1, time.time_ns() // 1000)
        items = [{"id": str(k), "path": p.path.to_list(), "radius": p.radius, "speed": p.speed,
                  "active": p.active} for k, p in (add or {}).items()]
        states = encode_obstacles((self.relay.states if self.relay is not None else
                                   obstacle_states)(self.world, self.virtual_paths))
        payload = encode("obstacles", seq=self._seq, states=states, add=items,
                         remove=[str(x) for x in (remove or [])])
        for _ in range(3 if (add or remove) else 1):
            try:
                reply = decode(self.ctl.request(self.keys.control, payload, timeout=0.2))
                if reply["type"] == "refused":
                    log.warning("world: obstacles refused: %s", reply["why"])
                return reply["type"] == "decided"
            except (TimeoutError, RuntimeError, MessageError) as e:
                log.debug("world: obstacles not sent: %s", e)
        return False

    def _mirror(self, key: str, payload: bytes) -> None:
        try:
            msg = decode(payload, "state")
        except MessageError:
            return
        if msg["robot"] in self.others and msg.get("pose") is not None \
                and key.rsplit("/", 1)[-1] == msg["robot"]:
            with self.lock:
                self.mirrored[msg["robot"]] = (msg["pose"], msg["speed"])

    def loop(self) -> None:
        from cpad.vehicle import Pose

        w, t0 = self.world, time.monotonic()
        while not self.stop.is_set():
            for r, node in self.nodes.items():
                if w.t + 1e-9 >= self.next[r]:
                    node.cycle()
                    self.next[r] = w.t + node.period
            for hook in self.hooks:
                hook(self)
            if self.virtual_paths:
                self.send_obstacles()
            with self.lock:
                for r, (pose, speed) in self.mirrored.items():
                    w.robot(r).mirror(Pose(*pose), speed)
            w.step()
            while len(self.contacts) < len(w.contacts):
                self.contacts.append(self._contact(w.contacts[len(self.contacts)]))
            lag = w.t - (time.monotonic() - t0)
            if lag > 0:
                self.stop.wait(lag)

    def _contact(self, c: Any) -> dict:
        """A contact as the outcome shows it: who, where, and what each side was doing (the
        robot's vehicle state and speed; a person's position and velocity), so a contact can
        be told apart as a robot driving into someone or someone walking into a robot."""
        st = self.world.robot(c.a).status()
        out = {"t": round(c.t, 3), "a": c.a, "b": c.b, "kind": c.kind,
               "point": [round(float(x), 3) for x in c.point],
               "robot": {"pose": [round(st.pose.x, 3), round(st.pose.y, 3)],
                         "speed": round(float(st.speed), 3), "state": st.state.value,
                         "s": round(float(st.progress or 0.0), 3)}}
        for p in self.world.people_states() if c.kind == "robot-person" else ():
            if p.id == c.b:
                out["person"] = {"position": [round(p.x, 3), round(p.y, 3)],
                                 "velocity": [round(p.vx, 3), round(p.vy, 3)]}
        return out

    def close(self) -> None:
        if self.result:
            contacts = self.contacts + [self._contact(c)
                                        for c in self.world.contacts[len(self.contacts):]]
            replans = {str(r): n.ctl.stats.replans for r, n in self.nodes.items()}
            events = [e.to_dict() for e in getattr(getattr(self, "arbiter", None), "events", [])]
            events += list(self.relay.events) if self.relay is not None else []
            pathlib.Path(self.result).write_text(json.dumps(
                {"contacts": contacts, "t": self.world.t, "replans": replans, "events": events},
                default=str))
        if self.sub is not None:
            self.sub.close()
        if self.relay is not None:
            self.relay.close()
        for tr in self.sessions:
            tr.close()
