"""The controller side of the fleet protocol: :class:`RemoteController`, a
:class:`~cpad.mission.MissionController` whose arbiter is an :class:`ArbiterService` behind a
transport, with the grant / ack / lease rules of :mod:`cpad.fleet.service`."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

from ..builder import Coordination
from ..mission import MissionController
from ..runtime import Decision, RobotMode, RobotReport
from ..transport import Transport
from ..types import RobotId
from .keys import FleetKeys
from .messages import REPLY, MessageError, decode, encode, path_id

__all__ = ["RemoteController"]

log = logging.getLogger(__name__)

_EPS = 1e-9


@dataclass
class _Held:
    sid: int
    gid: str
    epoch: str
    expires: float     # [s] controller time; conservative (counted from when it asked)


class _ArbiterLink:
    """What :class:`~cpad.mission.MissionController` needs of an arbiter, answered locally
    from the coordination copy and the grants held, with reports sent over the transport."""

    def __init__(self, owner: "RemoteController"):
        self._o = owner

    @property
    def coord(self) -> Coordination:
        return self._o.coord     # the layout the controller holds (it changes on a sync)

    def report(self, rep: RobotReport) -> None:
        self._o._send_report(rep)

    def inside(self, robot: RobotId, rid: int) -> bool:
        reg = self.coord.region(rid)
        iv = reg.interval(robot)
        return iv.lo + _EPS < self._o.s < iv.hi - _EPS

    def state(self, robot: RobotId) -> Any:
        owned = {rid for h in self._o.held.values()
                 for rid in self.coord.section(h.sid).regions}
        return SimpleNamespace(owned=owned)

    def replace_path(self, robot: RobotId, path: Any) -> None:
        self._o.replace_path(path)


class RemoteController:
    """A mission controller talking to an :class:`ArbiterService` through a transport.

    It wraps :class:`~cpad.mission.MissionController` (same waiting/pause/hold logic) and adds
    the grant protocol: its vehicle is never let past a section's hold point unless it holds a
    confirmed grant whose lease is valid (or is already past that hold point: committed).

    Parameters
    ----------
    robot, vehicle, coord : the robot, its :class:`~cpad.vehicle.Vehicle`, the coordination
    transport : to the arbiter
    fleet : key namespace
    speed : cruise speed [m/s] passed to the vehicle
    timeout : [s] per attempt; ``attempts`` tries per request before giving up (TimeoutError)
    arbiter_key : where to ask (default ``arbiter/req/<robot>``; a robot whose sections one
        arbiter shard decides asks ``FleetKeys.shard_arbiter(shard, robot)``)
    """

    def __init__(self, robot: RobotId, vehicle: Any, coord: Coordination, transport: Transport,
                 *, fleet: str = "default", speed: float | None = None, timeout: float = 0.2,
                 attempts: int = 10, arbiter_key: str | None = None):
        if robot not in coord.paths:
            raise KeyError(f"robot {robot!r} is not in the coordination")
        self.robot = robot
        self.coord = coord
        self.transport = transport
        self.keys = FleetKeys(fleet)
        self.arbiter_key = arbiter_key or self.keys.arbiter(robot)
        self.timeout = timeout
        self.attempts = attempts
        self.vehicle = vehicle
        self.held: dict[int, _Held] = {}
        self.epoch: str | None = None
        self.s = 0.0
        self.t = 0.0
        self.decision: dict | None = None
        self.refused: list[str] = []
        self.leases_expired = 0          # grants dropped at a hold point: their lease ran out
        self.expired: dict[int, float] = {}   # section -> hold_s: lease ran out, not held again
        self.retries = 0                 # request attempts after the first (lost, unanswered)
        self.arbiter_restarts = 0        # new arbiter epochs seen after the first
        self._seq = 0
        self.session = time.time_ns()   # orders our messages after a controller restart
        self.layout: str | None = None   # None: the coordination it was given (version 0)
        self.stale = False               # the last decision is of a layout it could not take
        self.path_id = path_id(coord.paths[robot])   # the path its reports measure
        self.path_length = coord.paths[robot].length  # ... and its length [m]
        self._replanning: Any = None                  # the path of a replan under way
        self._n = ("", 0)       # (epoch, Decision.n) of the decision held: older ones are not taken
        self.pushed = 0         # pushed decisions taken
        self.joins = 0          # new paths the arbiter joined (a dispatcher's legs) taken
        self.mission = MissionController(robot, vehicle, _ArbiterLink(self), speed=speed)
        self._sections = {s.id: s for s in coord.sections_of(robot)}

    @property
    def stats(self):
        return self.mission.stats

    def held_regions(self) -> list[int]:
        """The regions of the confirmed grants held now (ids are the same in every layout)."""
        return sorted({rid for h in self.held.values()
                       for rid in self.coord.section(h.sid).regions})

    def start(self) -> None:
        self.mission.start()

    # -- messaging -------------------------------------------------------------------------
    def _call(self, kind: str, *, wait: float | None = None, key: str | None = None,
              **fields: Any) -> dict:
        """Send one request (``attempts`` tries of ``wait`` [s], default ``timeout``) to
        ``key`` (default :attr:`arbiter_key`)."""
        self._seq += 1
        payload = encode(kind, robot=str(self.robot), session=self.session, seq=self._seq,
                         **fields)
        key = key or self.arbiter_key
        last: Exception | None = None
        for attempt in range(self.attempts):
            if attempt:
                self.retries += 1
            try:
                raw = self.transport.request(key, payload, timeout=wait or self.timeout)
            except (TimeoutError, RuntimeError) as e:  # RuntimeError: the transport's error
                # reply (zenoh_transport.RemoteError: no queryable answered in time)
                last = e
                continue
            try:
                msg = decode(raw, REPLY[kind], "refused")
            except MessageError as e:
                log.warning("%s: malformed reply dropped: %s", self.robot, e)
                last = e
                continue
            if msg["type"] == "refused":
                self.refused.append(msg["why"])
                raise PermissionError(f"arbiter refused {self.robot}: {msg['why']}")
            if msg["seq"] != self._seq or msg["robot"] != str(self.robot):
                log.warning("%s: reply to seq %s, want %d: dropped", self.robot, msg["seq"],
                            self._seq)
                continue
            self._see_epoch(msg["epoch"])
            return msg
        raise TimeoutError(f"{self.robot}: no answer from the arbiter after {self.attempts} "
                           f"attempts ({last})")

    def _see_epoch(self, epoch: str) -> None:
        if epoch != self.epoch:
            if self.epoch is not None:
                log.info("%s: arbiter restarted (%s -> %s)", self.robot, self.epoch, epoch)
                self.arbiter_restarts += 1
            self.epoch = epoch

    def _send_report(self, rep: RobotReport) -> None:
        self.s = float(rep.s)
        self._expire(float(rep.t if rep.t is not None else self.t))
        held = [{"sid": h.sid, "gid": h.gid} for h in self.held.values()]
        t_sent = self.t
        msg = self._call("report", t=float(rep.t if rep.t is not None else self.t), s=self.s,
                         speed=float(rep.speed), mode=RobotMode(rep.mode).value, held=held,
                         epoch=self.epoch, layout=self.layout or "", path=self.path_id)
        self._take_decision(msg, t_sent)

    def _current(self, layout: str) -> bool:
        """Whether the controller holds ``layout`` (a fresh arbiter's version 0 is the
        coordination this controller was given, unless it took another one since)."""
        return layout == self.layout or (self.layout is None and layout.endswith(":0"))

    def sync(self) -> None:
        """Fetch the arbiter's current layout and take it: the sections of the new layout
        replace the old ones, and grants of sections that changed are dropped (the arbiter
        offers the new ones). A new path for this robot is taken only at the end of its path
        (parked: a leg the arbiter joined) or as the replan under way."""
        msg = self._call("sync", wait=max(self.timeout, 1.0), t=float(self.t))
        try:
            coord = Coordination.from_dict(msg["coord"])
        except (KeyError, TypeError, ValueError) as e:
            raise MessageError(f"{self.robot}: malformed layout {msg['layout']}: {e}") from None
        mine = coord.paths.get(self.robot)
        want = self._replanning if self._replanning is not None else self.coord.paths[self.robot]
        if set(coord.paths) != set(self.coord.paths) or mine is None:
            raise MessageError(f"{self.robot}: layout {msg['layout']} has other robots")
        # (the path its reports measure, not its copy of the coordination: in one process
        # that copy may be the arbiter's own)
        joined = self._replanning is None and path_id(mine) != self.path_id
        if (self._replanning is not None and mine.to_list() != want.to_list()) or \
                (joined and not self.parked()):
            raise MessageError(f"{self.robot}: layout {msg['layout']} has another path for this "
                               "robot" + ("" if self._replanning is not None else
                                          f", which is not parked (s={self.s:.3f})"))
        old = self._sections
        self.coord = coord
        self._sections = {x.id: x for x in coord.sections_of(self.robot)}
        for sid in list(self.held):
            new = self._sections.get(sid)
            if new is None or tuple(new.regions) != tuple(old[sid].regions) \
                    or new.hold_s != old[sid].hold_s:
                del self.held[sid]
        self.expired = {sid: self._sections[sid].hold_s for sid in self.expired
                        if sid in self._sections}
        self.layout = msg["layout"]
        if self._replanning is not None or joined:
            self.held.clear()
            self.expired.clear()
            self.path_id, self._replanning, self.s = path_id(mine), None, 0.0
            self.path_length = mine.length
        if joined:
            # the arbiter joined this parked robot's next leg (a dispatcher's,
            # cpad.fleet.join_service): drive it from its start, as after Arbiter.join
            self.joins += 1
            self.mission.restart()
        log.info("%s: took layout %s", self.robot, self.layout)

    def parked(self) -> bool:
        """Whether the robot stands at the end of its path (a new leg may join there)."""
        st = self.vehicle.status()
        return self.s >= self.path_length - 0.05 and st.speed < 1e-3

    def replace_path(self, path: Any) -> None:
        """Swap this robot's path at the arbiter (``MissionController.replan`` calls it once
        the robot stands outside every region). Its grants are dropped first and the vehicle
        stops where it is, so while the swap is under way (or its reply lost) it drives
        nowhere on the old path; raises TimeoutError / PermissionError if not done (the
        mission controller tries again next cycle)."""
        pts = path.to_list()
        self.held.clear()
        self.vehicle.hold(self.s)
        self._replanning = path
        try:
            # the arbiter rebuilds the coordination for it: give it time
            msg = self._call("replan", wait=max(self.timeout, 1.0), t=float(self.t),
                             path=path_id(pts), points=pts)
            self._take_decision(msg, self.t)
            if self._replanning is not None:
                raise TimeoutError(f"{self.robot}: the replanned layout was not taken yet")
        except BaseException:
            self._replanning = None
            raise

    def _decode_pushed(self, payload: bytes) -> dict | None:
        """A pushed decision decoded, or None (logged) if it is malformed."""
        try:
            return decode(payload, "decision")
        except MessageError as e:
            log.warning("%s: malformed pushed decision dropped: %s", self.robot, e)
            return None

    def take_pushed(self, payload: bytes) -> dict | None:
        """A decision the arbiter pushed (:mod:`cpad.fleet.push`): taken if it is of this
        arbiter and session state (it answers our latest request) and newer than the one
        held; it renews no lease. Returns it, or None if not taken."""
        msg = self._decode_pushed(payload)
        if msg is None:
            return None
        if msg["robot"] != str(self.robot) or msg["epoch"] != self.epoch \
                or msg["seq"] != self._seq or not self._newer(msg):
            return None
        self._take_decision(msg, -float("inf"))
        self.pushed += 1
        return msg

    def _newer(self, msg: dict) -> bool:
        n = msg.get("n", 0)
        return not n or msg["epoch"] != self._n[0] or n > self._n[1]

    def _take_decision(self, msg: dict, t_sent: float) -> None:
        if not self._newer(msg):
            # a push after the reply to this request came first: keep the newer decision,
            # but the reply's leases count from our request
            for gid, lease in msg["leases"].items():
                for h in self.held.values():
                    if h.gid == gid:
                        h.expires = max(h.expires, t_sent + float(lease))
            return
        self._n = (msg["epoch"], msg.get("n", 0))
        self.stale = not self._current(msg["layout"])
        if self.stale:
            try:
                self.sync()
                self.stale = False
            except (TimeoutError, MessageError) as e:
                # The decision's limit is of the new layout and safe to follow; the grants are
                # not (their sections may have changed), so none is used until the sync.
                log.warning("%s: layout %s not taken yet (%s): holding at the next hold point",
                            self.robot, msg["layout"], e)
        if msg.get("path") and msg["path"] != self.path_id:
            # measured on another path (a replan under way): nothing of it is ours; stand
            msg = dict(msg, limit=self.s, offers=[], leases={})
            self.stale = True
        for gid, lease in msg["leases"].items():
            for h in self.held.values():
                if h.gid == gid:
                    h.expires = max(h.expires, t_sent + float(lease))
        self.decision = msg

    def _expire(self, t: float) -> None:
        self.t = t
        for sid, h in list(self.held.items()):
            sec = self._sections[sid]
            if self.s >= sec.span.hi - _EPS and sec.span.hi < self.coord.paths[self.robot].length - _EPS:
                del self.held[sid]        # left it: the arbiter released it from our report
            elif t > h.expires and self.s <= sec.hold_s + _EPS:
                log.info("%s: lease of section %d ran out before its hold point: dropped",
                         self.robot, sid)
                del self.held[sid]
                self.leases_expired += 1
                self.expired[sid] = sec.hold_s

    # -- one cycle -------------------------------------------------------------------------
    def report(self, t: float) -> RobotReport:
        """Report progress to the arbiter (renewing leases); the reply is the latest decision."""
        self.t = t
        return self.mission.report(t)

    def poll(self, t: float) -> dict:
        """Ask for the current decision without reporting."""
        self.t = t
        msg = self._call("poll", t=float(t))
        self._take_decision(msg, t)
        return msg

    def apply(self, t: float, msg: dict | None = None) -> Decision:
        """Acknowledge new offers, clamp the decision to the grants held, drive the vehicle.
        Returns the decision as applied."""
        self.t = t
        msg = self.decision if msg is None else msg
        if msg is None:
            raise RuntimeError(f"{self.robot}: no decision yet (report or poll first)")
        if self.stale:
            d = Decision(self.robot, min(float(msg["limit"]), self._next_hold()), msg["section"],
                         msg["reason"], msg["replan"])
            self.mission.apply(t, d)
            return d
        for off in msg["offers"]:
            sid, gid = off["sid"], off["gid"]
            if sid not in self._sections or (sid in self.held and self.held[sid].gid == gid):
                continue
            t_sent = t
            conf = self._call("ack", t=float(t), sid=sid, gid=gid)
            if conf["ok"]:
                self.held[sid] = _Held(sid, gid, conf["epoch"], t_sent + float(conf["lease"]))
                self.expired.pop(sid, None)
        self._expire(t)
        d = Decision(self.robot, self._clamp(float(msg["limit"])), msg["section"],
                     msg["reason"], msg["replan"])
        self.mission.apply(t, d)
        return d

    def apply_offline(self, t: float) -> Decision:
        """The arbiter cannot be reached: keep to the last decision, but only as far as the
        grants whose lease is still valid allow (a section not yet entered whose lease ran out
        is dropped: the vehicle holds at its hold point)."""
        self.t = t
        self._expire(t)
        msg = self.decision
        limit = self._next_hold() if msg is None or self.stale else float(msg["limit"])
        d = Decision(self.robot, self._clamp(limit), None if msg is None else msg["section"],
                     "offline", False)
        try:
            self.mission.apply(t, d)
        except (TimeoutError, PermissionError, MessageError) as e:
            # a replan could not reach the arbiter: its vehicle stands (replace_path stopped
            # it and dropped its grants); the mission controller tries again next cycle
            log.info("%s: replan not done yet: %s", self.robot, e)
        return d

    def _next_hold(self) -> float:
        """The next hold point ahead (of a section it is not committed to), as if it held no
        grant; the path's length when there is none."""
        for sec in self.coord.sections_of(self.robot):
            if self.s <= sec.hold_s + _EPS:
                return max(sec.hold_s, 0.0)
        return self.coord.paths[self.robot].length

    def _clamp(self, limit: float) -> float:
        trailed = self.coord.trailed_regions
        for sec in self.coord.sections_of(self.robot):
            if self.s >= sec.span.hi - _EPS and sec.span.hi < self.coord.paths[self.robot].length - _EPS:
                continue  # left
            if trailed and trailed.issuperset(sec.regions):
                continue  # passed on trails: the arbiter's limit (never unsafe when stale) keeps it
            if sec.hold_s >= limit - _EPS:
                break
            h = self.held.get(sec.id)
            committed = self.s > sec.hold_s + _EPS
            if h is None or (self.t > h.expires and not committed):
                return max(sec.hold_s, 0.0) if self.s <= sec.hold_s + _EPS else self.s
        return limit

    def cycle(self, t: float) -> Decision:
        """Free-running: report, then apply the decision that came back."""
        self.report(t)
        return self.apply(t)

