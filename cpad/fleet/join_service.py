"""The arbiter service's side of the dispatcher (:mod:`cpad.fleet.dispatch_node`): a mixin of
:class:`~cpad.fleet.service.ArbiterService` answering on ``arbiter/dispatch``.

* ``robots`` -> ``fleet``: every robot's progress on its path, whether it is parked (at the end
  of its path: :meth:`Arbiter.parked`) and held (:meth:`Arbiter.waiting`). A robot that just
  joined is not parked until its node has reported on the new path (the arbiter still holds
  the mode of its last report, made at the old path's end).
* ``join`` -> ``joined``: parked ``robot``'s next leg joins the running coordination through
  :meth:`Arbiter.join` with the certificate (:func:`cpad.dispatch.hooks.certify_layout`) as
  its check: ``accepted`` (a layout change, rule 7 of :mod:`cpad.fleet.service`: the robot's
  path version bumps, its node takes the new layout and path on its next decision), ``retry``
  (refused for now: the robots in the way, the service recovering, the robot not yet parked)
  or ``refused`` with the reason (a path that does not start where it stands, an unknown
  robot). A malformed message is refused and counted (``dropped``), never raised.

The service stays the one authority for layouts: the dispatcher decides who goes where and
plans the leg; whether and when it joins is the arbiter's.
"""

from __future__ import annotations

import logging
from typing import Any

from ..errors import InputError
from ..geometry import Path
from . import messages as m
from .messages import MessageError, decode_msg, encode_msg, path_id

__all__ = ["JoinService"]

log = logging.getLogger(__name__)


class _Refused(Exception):
    def __init__(self, res: Any):
        self.res = res


class JoinService:
    """``arbiter/dispatch`` of :class:`~cpad.fleet.service.ArbiterService` (see the module)."""

    #: robot -> the arbiter's time of its join: parked only after a later report
    _joined_at: dict

    def handle_dispatch(self, key: str, payload: bytes) -> bytes | None:
        """Answer the dispatcher's ``robots`` or ``join`` request."""
        try:
            msg = decode_msg(payload, "robots", "join")
        except MessageError as e:
            return self._drop("malformed", f"{key}: {e}", refuse=True)
        with self._lock:
            if type(msg) is m.Robots:
                return self._fleet_now(msg.seq)
            return self._on_join(msg)

    def _fleet_now(self, seq: int) -> bytes:
        arb = self.arbiter
        joined = getattr(self, "_joined_at", {})
        robots = {}
        for name, r in self._ids.items():
            st = arb.state(r)
            fresh = r not in joined or st.t > joined[r]
            robots[name] = m.RobotNow(s=float(st.s), length=float(arb.coord.paths[r].length),
                                      parked=bool(fresh and arb.parked(r)),
                                      waiting=bool(arb.waiting(r)), path=self._path[r])
        return encode_msg(m.Fleet(v=m.SCHEMA_VERSION, seq=seq, epoch=self.epoch,
                                  recovering=self.recovering, robots=robots))

    def _joined(self, msg: Any, status: str, reason: str = "", robots: Any = ()) -> bytes:
        return encode_msg(m.Joined(v=m.SCHEMA_VERSION, robot=msg.robot, seq=msg.seq,
                                   status=status, reason=reason,
                                   robots=[str(x) for x in robots], layout=self.layout,
                                   path=self._path.get(self._ids.get(msg.robot), "")))

    def _on_join(self, msg: Any) -> bytes | None:
        from ..dispatch.hooks import certify_layout

        robot = self._ids.get(msg.robot)
        if robot is None or not self.accepts(robot):
            return self._drop("unknown", f"join: unknown robot {msg.robot!r}", refuse=True)
        if self.recovering:
            return self._joined(msg, "retry", "the arbiter is recovering after a restart")
        try:
            path = Path(msg.points, name=f"join[{msg.robot!r}]")
        except (ValueError, TypeError) as e:
            self.dropped["malformed"] = self.dropped.get("malformed", 0) + 1
            return self._joined(msg, "refused", f"join.points: {e}")
        if path_id(path) != msg.path:
            self.dropped["malformed"] = self.dropped.get("malformed", 0) + 1
            return self._joined(msg, "refused", f"join.path {msg.path!r} does not name its points")
        if msg.path == self._path[robot]:
            return self._joined(msg, "accepted", "already its path")   # a repeated request
        if not self.arbiter.parked(robot):
            return self._joined(msg, "retry", f"{msg.robot!r} is not parked yet")

        def apply() -> None:
            res = self.arbiter.join(robot, path, check=lambda c: certify_layout(c, None, [robot]))
            if not res.ok:
                raise _Refused(res)

        pins = self._pinned.get(robot)
        try:
            self._change(apply, fresh=robot)
        except _Refused as e:
            if pins:
                self._pinned[robot] = pins
            res = e.res
            return self._joined(msg, "retry" if res.retry else "refused", res.reason, res.robots)
        except (InputError, ValueError, RuntimeError) as e:   # a start elsewhere; a replan refused
            if pins:
                self._pinned[robot] = pins
            return self._joined(msg, "refused", str(e).splitlines()[0])
        if not hasattr(self, "_joined_at"):
            self._joined_at = {}
        self._joined_at[robot] = self.arbiter.state(robot).t
        self._path[robot] = msg.path
        self._peers[robot].report = None      # measured on the old path
        self._decisions.pop(robot, None)      # the next step decides on the new path
        log.info("%s: joined with a %.2f m leg (path %s, layout %s)", robot, path.length,
                 msg.path, self.layout)
        return self._joined(msg, "accepted")
