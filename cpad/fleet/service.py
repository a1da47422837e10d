"""The arbiter as a service: :class:`ArbiterService` answers the controllers' requests on
``arbiter/req/<robot>`` and the clock on ``arbiter/ctl``.

The arbiter decides by limits ("may proceed up to s"). Over a network that is made safe by a
**grant / ack / lease** protocol:

1. when the arbiter grants robot *i* a critical section it counts the section's regions owned by
   *i* from that moment (a lost message can only delay, never double-grant) and offers the grant
   with an id ``gid`` in its next decision;
2. the controller acknowledges ``gid``; the arbiter confirms with a lease [s] if the grant is
   still live; only then may the controller let its vehicle pass the section's hold point;
3. every report lists the grants the controller holds, and renews their leases. A controller
   whose lease runs out before its vehicle passed the hold point drops the grant and stops at the
   hold point; its next report no longer lists it and the arbiter returns the section. Past the
   hold point a grant is committed: kept until the robot reports having left;
4. every message of a controller carries one increasing sequence number: the arbiter answers a
   repeated one from its cache without acting on it again, and drops older ones (logged);
5. a robot that goes silent for ``report_timeout`` becomes failed and keeps its regions;
6. a restarted arbiter (new ``epoch``) grants nothing until every robot has reported what it
   holds, or ``report_timeout`` has passed; a robot still silent then is failed and blocks every
   region of its path (it could be anywhere on it).

7. obstacles added or removed while the robots run (:meth:`ArbiterService.add_obstacles`)
   change the layout (``<epoch>:<version>``, in every decision). A controller that sees a new
   layout fetches it (``sync``) before it uses a grant again, and names the layout it holds in
   its reports; until it has it, it follows the decision's limit but no further than its next
   hold point. Regions that the change released from under a confirmed grant stay the robot's
   until its controller reports the new layout (its old grant might still let it pass the old
   hold point), and then only those it can still stop before are released.

Malformed, wrong-version and unknown-robot messages are refused and logged.

Longer than 600 lines, as one module: :class:`ArbiterService` is one lock around one arbiter,
and its grant, lease, layout-change and recovery rules read each other's state.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping, Sequence

from ..builder import Coordination
from ..geometry import Path
from ..runtime import Arbiter, Decision, ObstacleState, RobotMode, RobotReport
from ..transport import Subscription, Transport
from ..types import ObstaclePath, RobotId
from .keys import FleetKeys, robot_ids
from .messages import MessageError, decode, decode_obstacles, encode, path_id

__all__ = ["ArbiterService", "Grant"]

log = logging.getLogger(__name__)

_EPS = 1e-9


@dataclass
class Grant:
    """A section granted to a robot: offered, then confirmed once acknowledged."""

    robot: RobotId
    sid: int
    gid: str
    t_offer: float                # [s] arbiter time
    confirmed: bool = False
    confirm_seq: tuple = (-1, -1)  # the controller's (session, seq) of the ack
    lease_until: float = -math.inf  # [s] arbiter time
    # timing (time.monotonic_ns, this process): what made it possible, when it was decided and
    # first put in a reply to its robot (see ArbiterService.grant_log)
    trigger: tuple | None = None    # (robot, session, seq, received_ns) of the report; None: timer
    decided_ns: int = 0
    offered_ns: int = 0
    offered_seq: tuple = (-1, -1)


@dataclass
class _Peer:
    last_seq: tuple = (-1, -1)       # (session, seq)
    cached: bytes | None = None
    report: dict | None = None     # latest report not yet fed to the arbiter
    reported: bool = False         # since this service started


def certified(coord: Coordination) -> None:
    """Refuse a layout that calls itself feasible and that the certificate
    (:func:`cpad.certify`) cannot prove safe (a layout that is not feasible says so already:
    its robots are asked to replan). Layout changes are certified where they are made
    (``replace_path``, ``add_obstacles``: :func:`cpad.build`'s own hook)."""
    from ..certificate import CertificateError, certify

    if coord.feasible and not (cert := certify(coord)):
        raise CertificateError(f"arbiter: the layout is not proven safe: {cert.why()}")


class ArbiterService:
    """The :class:`~cpad.runtime.Arbiter` behind a transport: serves controllers' requests on
    ``arbiter/req/<robot>`` and the clock on ``arbiter/ctl``.

    Reports are buffered and fed to the arbiter in robot order at each :meth:`tick`, so the
    outcome does not depend on the order messages arrived in. In a lockstep fleet the clock
    calls ``decide`` (which runs :meth:`tick`); free-running (``run_every``) the service also
    decides on receipt of a report that can make a grant possible (its robot nears the hold
    point of a section ahead, has reached the end of a region it owns, or changed mode), so
    that the grant goes back in the reply to that very report instead of waiting for the
    timer; the timer decides for the rest (timeouts, obstacles, a waiting robot's turn).

    Parameters
    ----------
    coord : the coordination (every node holds the same one, from ``Coordination.to_json``)
    transport : where to serve; None to call :meth:`handle` directly
    fleet : key namespace
    lease : [s] how long a confirmed grant stays usable without a renewing report
    offer_timeout : [s] an offered grant not acknowledged within this is returned
    report_timeout : [s] a robot silent for longer is failed (keeps its regions)
    recover_timeout : [s] how long a (re)started arbiter waits for every robot's first report
        before failing the silent ones (default ``report_timeout``)
    on_change : called with the coordination after each layout change (persist it there: a
        restarted arbiter must start from the latest layout)
    policy, **arbiter_kw : passed to :class:`~cpad.runtime.Arbiter`
    """

    def __init__(self, coord: Coordination, transport: Transport | None = None, *,
                 fleet: str = "default", lease: float = 2.0, offer_timeout: float = 2.0,
                 report_timeout: float = 1.0, policy: str = "cpad", epoch: str | None = None,
                 on_change: Callable[[Coordination], None] | None = None,
                 recover_timeout: float | None = None, **arbiter_kw: Any):
        if not (lease > 0 and offer_timeout > 0 and report_timeout > 0):
            raise ValueError("lease, offer_timeout and report_timeout must be positive, got "
                             f"{lease!r}, {offer_timeout!r}, {report_timeout!r}")
        certified(coord)
        self.coord = coord
        self.keys = FleetKeys(fleet)
        self.lease = float(lease)
        self.offer_timeout = float(offer_timeout)
        self.report_timeout = float(report_timeout)
        # how long a starting arbiter waits for every robot's first report (a fleet that is
        # still starting its nodes needs longer than a restart among running ones)
        self.recover_timeout = self.report_timeout if recover_timeout is None \
            else float(recover_timeout)
        self.arbiter = Arbiter(coord, policy=policy, report_timeout=report_timeout, **arbiter_kw)
        # A process-unique token: grant ids of an earlier arbiter never match ours.
        self.epoch = epoch or f"{os.getpid():x}-{time.time_ns():x}"
        self._ids = robot_ids(coord)
        self.version = 0                 # layout changes since start (add_obstacles)
        self.on_change = on_change       # called with the coordination after each change
        self._pinned: dict[RobotId, set[int]] = {}   # kept until the robot has the layout
        self._peers = {r: _Peer() for r in coord.paths}
        self._path = {r: path_id(p) for r, p in coord.paths.items()}   # each robot's path now
        self._grants: dict[tuple, Grant] = {}
        self._mine: dict[RobotId, dict[int, Grant]] = {r: {} for r in coord.paths}  # by robot
        self._n_grants = 0
        self._full_sync = True           # next _sync_grants looks at every robot
        self._trigger: tuple | None = None   # the report being decided on receipt
        #: confirmed grants' timing, one dict each (bounded): ``robot``, ``gid``, ``trigger``
        #: ([robot, session, seq, received_ns] of the report on whose receipt it was decided,
        #: None if the timer decided it), ``decided_ns``, ``offered_ns`` / ``offered_seq`` (the
        #: first reply to its robot that carried it), ``confirmed_ns``; all time.monotonic_ns
        self.grant_log: collections.deque = collections.deque(maxlen=100_000)
        self._decisions: dict[RobotId, Decision] = {}
        self._decided_step: int | None = None
        self._decided_cache: bytes | None = None
        self._events_out = 0
        self.recovering = True
        self._recover_t0: float | None = None
        self.t = 0.0
        self.dropped: dict[str, int] = {}
        self._lock = threading.RLock()
        self._subs: list[Subscription] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._clock: Callable[[], float] | None = None   # set by run_every
        self._obstacle_states: dict | None = None          # the world's latest (free-running)
        self.reports = 0                                   # reports handled
        self.confirm_latency: collections.deque = collections.deque(maxlen=100_000)  # [s]
        self._obstacles_seq = -1
        if transport is not None:
            # The handlers never wait on the network: served as they arrive where the
            # transport can (ZenohTransport.serve_inline), else on its worker.
            serve = getattr(transport, "serve_inline", None) or transport.serve
            self._subs.append(serve(self.keys.arbiter_all, self.handle))
            self._subs.append(serve(self.keys.control, self.handle_control))

    # -- requests from controllers -----------------------------------------------------------
    def handle(self, key: str, payload: bytes) -> bytes | None:
        """Answer one controller request; None (no reply) for a dropped message."""
        received = time.monotonic_ns()
        try:
            msg = decode(payload, "report", "ack", "poll", "sync", "replan")
        except MessageError as e:
            return self._drop("malformed", f"{key}: {e}", refuse=True)
        name = msg["robot"]
        robot = self._ids.get(name)
        if robot is None:
            return self._drop("unknown", f"unknown robot {name!r} on {key}", refuse=True)
        if key.rsplit("/", 1)[-1] != name:
            return self._drop("spoofed", f"{name!r} wrote on {key}", refuse=True)
        with self._lock:
            peer = self._peers[robot]
            # A restarted controller starts a new session (its start time): (session, seq)
            # orders every message of a robot.
            seq = (msg["session"], msg["seq"])
            if seq < peer.last_seq or (seq == peer.last_seq and peer.cached is None):
                return self._drop("out_of_order",
                                  f"{name}: seq {seq} after {peer.last_seq} (dropped)")
            if seq == peer.last_seq:
                self.dropped["duplicate"] = self.dropped.get("duplicate", 0) + 1
                log.info("%s: duplicate seq %s dropped (answered from cache)", name, seq)
                return peer.cached
            kind = msg["type"]
            try:
                if kind == "report":
                    out = self._on_report(robot, msg, received)
                elif kind == "ack":
                    out = self._on_ack(robot, msg)
                elif kind == "replan":
                    out = self._on_replan(robot, msg)
                elif kind == "sync":
                    out = encode("layout", robot=name, seq=msg["seq"], epoch=self.epoch,
                                 layout=self.layout, coord=self.coord.to_dict())
                else:
                    out = self._decision_reply(robot, msg["seq"], msg["session"])
            except (ValueError, KeyError, RuntimeError) as e:
                return self._drop("malformed" if not isinstance(e, RuntimeError) else "refused",
                                  f"{name}: {e}", refuse=True)
            peer.last_seq, peer.cached = seq, out
            return out

    def _drop(self, why: str, detail: str, *, refuse: bool = False) -> bytes | None:
        with self._lock:      # handlers may run on several of the transport's threads
            self.dropped[why] = self.dropped.get(why, 0) + 1
        log.warning("arbiter dropped a message (%s): %s", why, detail)
        return encode("refused", why=f"{why}: {detail}") if refuse else None

    def _on_report(self, robot: RobotId, msg: dict, received: int = 0) -> bytes:
        # The schema checked the types and finiteness (messages.Report); the mode's name is
        # checked here (a ValueError naming it).
        mode = RobotMode(msg["mode"])
        held = msg["held"]
        if msg["path"] and msg["path"] != self._path[robot]:
            # measured on a path it has left (a late report from before a replan): never read
            self.dropped["old_path"] = self.dropped.get("old_path", 0) + 1
            log.info("%s: report on path %s, now %s: not read", robot, msg["path"],
                     self._path[robot])
            return self._decision_reply(robot, msg["seq"], msg["session"])
        msg = dict(msg, mode=mode.value)
        if self._clock is not None:
            # Free-running: the robot's clock is not ours; its report is of now.
            msg["t"] = self._clock()
        peer = self._peers[robot]
        peer.report = msg
        peer.reported = True
        self.reports += 1
        # Renew the leases of the live grants it still holds.
        mine = self._mine[robot]
        for h in held:
            g = mine.get(h["sid"])
            if g is not None and g.gid == h["gid"] and g.confirmed:
                g.lease_until = self.t + self.lease
        if self._clock is not None and self._may_grant(robot, msg, mode):
            # Free-running: decide now, so a grant this report makes possible goes back in
            # this reply (the timer would add up to a period, the robot's next report more).
            self._trigger = (str(robot), msg["session"], msg["seq"], received)
            try:
                self.tick(max(self.t, self._clock()), self._obstacle_states)
            finally:
                self._trigger = None
        return self._decision_reply(robot, msg["seq"], msg["session"])

    def _may_grant(self, robot: RobotId, msg: dict, mode: RobotMode) -> bool:
        """Whether deciding on this report may grant something now: its robot nears the hold
        point of a section ahead (or has no decision yet), has reached the end of a region it
        owns (someone may enter behind it), or changed mode; also while recovering (the last
        missing report ends the recovery)."""
        if self.recovering:
            return True
        d = self._decisions.get(robot)
        if d is None:
            return True
        s = msg["s"]
        if d.section is not None and d.reason == "approaching":
            # the arbiter grants once the hold point is within the stopping distance plus
            # grant_horizon of travel (a metre of slack: never later than that)
            reach = (self.coord.stopping_distance[robot] + 1.0
                     + max(0.0, msg["speed"]) * self.arbiter.grant_horizon)
            if d.limit - s <= reach:
                return True
        # A robot waiting at its hold point is let in by the others' reports (they leave a
        # region, change mode) or by time (the timer), not by its own standing still.
        st = self.arbiter.state(robot)
        if mode is not st.mode:
            return True
        return any(s >= self.arbiter.interval(rid, robot)[1] - _EPS for rid in st.owned)

    def _on_replan(self, robot: RobotId, msg: dict) -> bytes:
        """Swap ``robot``'s path (it stands outside every region): a layout change (rule 7);
        reports on the old path are not read from now on."""
        path = Path(msg["points"], name=f"replan[{robot!r}]")
        if path_id(path) != msg["path"]:
            raise ValueError(f"replan.path {msg['path']!r} does not name its points")
        if msg["path"] != self._path[robot]:
            self._change(lambda: self.arbiter.replace_path(robot, path), fresh=robot)
            self._path[robot] = msg["path"]
            self._peers[robot].report = None      # measured on the old path
            self._decisions.pop(robot, None)      # the next tick decides on the new path
            log.info("%s: replanned (path %s, layout %s)", robot, msg["path"], self.layout)
        return self._decision_reply(robot, msg["seq"], msg["session"])

    def _on_ack(self, robot: RobotId, msg: dict) -> bytes:
        g = self._mine[robot].get(msg["sid"])
        ok = g is not None and g.gid == msg["gid"]
        if ok:
            if not g.confirmed:
                # from the decision that granted it to the controller holding it [s]
                now = self._clock() if self._clock is not None else self.t
                self.confirm_latency.append(max(0.0, now - g.t_offer))
                g.confirmed = True
                g.confirm_seq = (msg["session"], msg["seq"])
                self.grant_log.append({
                    "robot": str(robot), "gid": g.gid, "sid": g.sid,
                    "trigger": None if g.trigger is None else list(g.trigger),
                    "decided_ns": g.decided_ns, "offered_ns": g.offered_ns,
                    "offered_seq": list(g.offered_seq), "confirmed_ns": time.monotonic_ns()})
            g.lease_until = self.t + self.lease
        else:
            log.info("%s: ack of %s for section %d refused (not live)", robot, msg["gid"],
                     msg["sid"])
        return encode("confirm", robot=str(robot), seq=msg["seq"], epoch=self.epoch,
                      sid=msg["sid"], gid=msg["gid"], ok=ok, lease=self.lease if ok else 0.0)

    def _decision_reply(self, robot: RobotId, seq: int, session: int = -1) -> bytes:
        d = self._decisions.get(robot)
        L = self.coord.paths[robot].length
        if d is None or self.recovering:
            # Nothing decided yet: stand where your confirmed grants let you.
            d = Decision(robot, L, None, "recovering" if self.recovering else "no decision")
        offers, leases, fresh = [], {}, []
        for sid, g in self._mine[robot].items():
            # Confirmed grants are offered again so that a controller whose confirmation was
            # lost can pick them up (its ack renews them).
            offers.append({"sid": sid, "gid": g.gid})
            if g.confirmed:
                leases[g.gid] = max(0.0, g.lease_until - self.t)
            elif not g.offered_ns:
                fresh.append(g)
        out = encode("decision", robot=str(robot), seq=seq, epoch=self.epoch,
                      step=self._decided_step, limit=float(d.limit), section=d.section,
                      reason=d.reason, replan=bool(d.replan), offers=offers, leases=leases,
                      recovering=self.recovering, layout=self.layout, path=self._path[robot])
        if fresh:
            now = time.monotonic_ns()
            for g in fresh:
                g.offered_ns, g.offered_seq = now, (session, seq)
        return out

    # -- layout changes ----------------------------------------------------------------------
    @property
    def layout(self) -> str:
        """The current layout's name, ``<epoch>:<version>``."""
        return f"{self.epoch}:{self.version}"

    def add_obstacles(self, obstacles: Mapping[RobotId, ObstaclePath], *,
                      remove: Iterable[RobotId] = ()) -> None:
        """Add (and, ``remove``, drop) moving obstacles' virtual paths while the fleet runs, as
        :meth:`cpad.runtime.Arbiter.add_obstacles` does in process: robots before a new band
        hold at its checkpoint while a person is on it (pass the people's states with
        ``decide``). Controllers take the new layout on their next decision (rule 7)."""
        with self._lock:
            self._change(lambda: self.arbiter.add_obstacles(obstacles, remove=remove))

    def remove_obstacles(self, ids: Iterable[RobotId]) -> None:
        """Remove moving obstacles and their checkpoints while the fleet runs."""
        self.add_obstacles({}, remove=ids)

    def _change(self, apply: Callable[[], None], *, fresh: RobotId | None = None) -> None:
        """Apply a layout change; ``fresh``: a robot whose controller dropped every grant
        before it (a replan), so nothing of its is kept."""
        if self.recovering:
            raise RuntimeError("the arbiter is recovering after a restart: no layout change yet")
        # What each robot may use now: the regions of its confirmed grants, and what an earlier
        # change kept for it.
        usable = {r: set(rids) for r, rids in self._pinned.items()}
        for (r, sid), g in self._grants.items():
            if g.confirmed:
                usable.setdefault(r, set()).update(self.coord.section(sid).regions)
        usable.pop(fresh, None)
        self._full_sync = True
        self._pinned.pop(fresh, None)
        apply()
        arb = self.arbiter
        for r, rids in usable.items():
            lost = {rid for rid in rids if rid in arb.regions and rid not in arb.state(r).owned}
            arb.keep(r, lost)
            pins = (self._pinned.get(r, set()) | lost) & set(arb.state(r).owned)
            if pins:
                self._pinned[r] = pins
            else:
                self._pinned.pop(r, None)
        self._sync_grants(self.t)
        self.version += 1
        log.info("arbiter %s: layout %s (%d obstacles)", self.epoch, self.layout,
                 len(self.coord.obstacles))
        if self.on_change is not None:
            self.on_change(self.coord)

    # -- the clock -------------------------------------------------------------------------
    def handle_control(self, key: str, payload: bytes) -> bytes | None:
        try:
            msg = decode(payload, "decide", "status", "obstacles")
        except MessageError as e:
            return self._drop("malformed", f"{key}: {e}", refuse=True)
        with self._lock:
            if msg["type"] == "obstacles":
                return self._on_obstacles(key, msg)
            if msg["type"] == "status":
                return self._decided(self._decided_step if self._decided_step is not None else -1,
                                     [])
            step = msg["step"]
            if step == self._decided_step and self._decided_cache is not None:
                return self._decided_cache
            if self._decided_step is not None and step < self._decided_step:
                return self._drop("out_of_order", f"decide step {step} after "
                                  f"{self._decided_step}")
            try:
                obstacles = decode_obstacles(msg.get("obstacles"))
            except MessageError as e:
                return self._drop("malformed", f"{key}: {e}", refuse=True)
            events = self.tick(float(msg["t"]), obstacles)
            self._decided_step = step
            # The step number goes into later decisions so controllers know they are current.
            self._decided_cache = self._decided(step, events)
            return self._decided_cache

    def _on_obstacles(self, key: str, msg: dict) -> bytes | None:
        """Free-running: the moving obstacles' latest states (used by every tick from now
        on) and virtual paths added or removed (a layout change, rule 7)."""
        if msg["seq"] <= self._obstacles_seq:
            return self._decided(-1, [])          # a repeat or an older one: nothing to do
        try:
            states = decode_obstacles(msg["states"])
            add = {d["id"]: ObstaclePath(Path(d["path"], name=f"obstacles[{d['id']!r}]"),
                                         d["radius"], d["speed"], d["active"])
                   for d in msg["add"]}
        except ValueError as e:
            return self._drop("malformed", f"{key}: {e}", refuse=True)
        if add or msg["remove"]:
            if self.recovering:
                return self._drop("recovering", "obstacles: no layout change yet", refuse=True)
            try:
                self.add_obstacles(add, remove=msg["remove"])
            except (ValueError, KeyError) as e:
                return self._drop("malformed", f"{key}: {e}", refuse=True)
        if states is not None:
            self._obstacle_states = states
        self._obstacles_seq = msg["seq"]
        return self._decided(-1, [])

    def _decided(self, step: int, events: list) -> bytes:
        return encode("decided", step=step, epoch=self.epoch, recovering=self.recovering,
                      events=events)

    def tick(self, t: float, obstacles: Mapping[str, Sequence[ObstacleState]] | None = None
             ) -> list[dict]:
        """Feed buffered reports (robot order) and decide at time ``t`` [s] with the moving
        obstacles' states per virtual path (None: keep the last ones); return the arbiter
        events since the last tick, as dicts."""
        with self._lock:
            self.t = t
            arb = self.arbiter
            if self._recover_t0 is None:
                self._recover_t0 = t
            fed = []
            for r in self.coord.paths:
                peer = self._peers[r]
                rep, peer.report = peer.report, None
                if rep is None:
                    continue
                fed.append(r)
                report = RobotReport(r, rep["s"], rep["speed"], rep["mode"], rep["t"])
                if self.recovering:
                    self._restore(r, report, rep["held"])
                else:
                    arb.report(report)
                    self._return_dropped(r, rep)
                    if r in self._pinned and rep.get("layout") == self.layout:
                        self._pinned[r] = arb.let_go(r, self._pinned[r])
                        if not self._pinned[r]:
                            del self._pinned[r]
            if self.recovering:
                missing = [r for r, p in self._peers.items() if not p.reported]
                if not missing or t - self._recover_t0 > self.recover_timeout:
                    self._finish_recovery(missing)
            if not self.recovering:
                self._decisions = arb.update(t, obstacles=obstacles)
                new = arb.events[self._events_out:]
                # a robot's granted sections change when it is granted (an event) or passes
                # one (its report); a layout change or a restore asks for a full look
                self._sync_grants(t, None if self._full_sync else
                                  {*fed, *(e.robot for e in new if e.kind == "grant")})
            events = [e.to_dict() for e in arb.events[self._events_out:]]
            self._events_out = len(arb.events)
            return events

    def _return_dropped(self, r: RobotId, rep: dict) -> None:
        """Return grants the controller no longer holds (its lease ran out before the hold
        point) and offers nobody acknowledged in time."""
        held = {h["gid"] for h in rep["held"]}
        arb = self.arbiter
        for sid, g in list(self._mine[r].items()):
            if g.gid in held:
                continue
            dropped = g.confirmed and (rep["session"], rep["seq"]) > g.confirm_seq
            stale = not g.confirmed and self.t - g.t_offer > self.offer_timeout
            if not (dropped or stale):
                continue
            sec = self.coord.section(sid)
            st = arb.state(r)
            if st.s > sec.span.lo - _EPS or st.failed:
                continue  # it is (or may be) in there: it keeps the section
            self._revoke(r, sid, "lease dropped" if dropped else "offer not acknowledged")

    def _revoke(self, r: RobotId, sid: int, why: str) -> None:
        self.arbiter.revoke(r, sid)
        self._forget(r, sid)
        log.info("section %d of %s returned: %s", sid, r, why)

    def _add_grant(self, g: Grant) -> None:
        self._grants[(g.robot, g.sid)] = g
        self._mine[g.robot][g.sid] = g

    def _forget(self, r: RobotId, sid: int) -> None:
        del self._grants[(r, sid)]
        del self._mine[r][sid]

    def _sync_grants(self, t: float, robots: Iterable[RobotId] | None = None) -> None:
        """Give every section the arbiter granted a Grant (with a new id) and forget those it
        no longer grants, for ``robots`` (None: all)."""
        if robots is None:
            robots = self.coord.paths
            self._full_sync = False
        now = time.monotonic_ns()
        for r in robots:
            live = self.arbiter.state(r).granted
            mine = self._mine[r]
            for sid in live:
                if sid not in mine:
                    self._n_grants += 1
                    self._add_grant(Grant(r, sid, f"{self.epoch}:{self._n_grants}", t,
                                          trigger=self._trigger, decided_ns=now))
            for sid in [k for k in mine if k not in live]:
                self._forget(r, sid)

    # -- recovery after a restart ----------------------------------------------------------
    def _restore(self, r: RobotId, report: RobotReport, held: list) -> None:
        arb = self.arbiter
        arb.report(report)   # progress and mode: releases whatever a fresh arbiter assumed it left
        mine = {sec.id for sec in self.coord.sections_of(r)}
        sids = []
        for h in held:
            sid = h["sid"]
            if sid not in mine:
                known = any(sid == sec.id for secs in self.coord.sections.values()
                            for sec in secs)
                log.warning("%s holds %s section %r: ignored", r,
                            "another robot's" if known else "unknown", sid)
                continue
            for rid in self.coord.section(sid).regions:
                others = arb.owner.get(rid, set()) - {r}
                if others and not self.coord.convoy(r, next(iter(others))):
                    log.error("region %d claimed by %s and %s after restart", rid, r, others)
            sids.append(sid)
            self._add_grant(Grant(r, sid, h["gid"], self.t, confirmed=True,
                                  lease_until=self.t + self.lease))
        arb.restore(r, report.s, sids)

    def _finish_recovery(self, missing: Sequence[RobotId]) -> None:
        arb = self.arbiter
        for r in missing:
            # We do not know where it is: it blocks every region on its path.
            arb.report(RobotReport(r, arb.state(r).s, 0.0, RobotMode.FAILED, self.t))
            arb.block_path(r)
            log.warning("%s did not report after the arbiter started: failed, blocking its "
                        "path", r)
        # Anything granted by construction (starts in regions) is offered afresh.
        self.recovering = False
        self._full_sync = True
        log.info("arbiter %s: recovered (%d robots missing)", self.epoch, len(missing))

    # -- free-running ----------------------------------------------------------------------
    def run_every(self, period: float, clock: Callable[[], float] = time.monotonic) -> None:
        """Decide at least every ``period`` [s] on a thread (stopped by :meth:`close`): a
        :meth:`tick` each period in which no report was decided on receipt.

        Free-running robots have their own clocks: from now on a report counts as made when
        it arrives, on this arbiter's clock."""
        t0 = clock()
        self._clock = lambda: clock() - t0

        def loop() -> None:
            while not self._stop.wait(period):
                with self._lock:   # the clock read under the lock: reports decide too
                    now = clock() - t0
                    if now - self.t < period and self._recover_t0 is not None:
                        continue   # a report was decided on within the period: not needed
                    self.tick(max(self.t, now), self._obstacle_states)

        self._thread = threading.Thread(target=loop, name="arbiter-tick", daemon=True)
        self._thread.start()

    def grants(self) -> list[Grant]:
        with self._lock:
            return list(self._grants.values())

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for s in self._subs:
            s.close()
        self._subs = []

