"""Pushed decisions: a decision that another robot's report made possible (it left the region
the grantee waits for, a leader moved on along a trail) is published at once to its robot on
``arbiter/push/<robot>`` (:meth:`cpad.fleet.keys.FleetKeys.push`), instead of waiting for the
grantee's next report.

A pushed decision is the reply the grantee would get to a poll now: the same offers, limit,
path and layout, with the grantee's latest sequence number and the arbiter's count of
decisions sent to it (``Decision.n``), so a controller takes it only if it is newer than what it
holds, and takes no lease from it (a lease counts from a request the controller sent: its ack
of the offer confirms one). Nothing is pushed to a robot whose own report is being answered in
the same step (its reply carries the decision), nor while the arbiter recovers.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any, Iterable, Mapping

from ..runtime import Decision
from ..types import RobotId

if TYPE_CHECKING:   # pragma: no cover
    from .service import ArbiterService

__all__ = ["Pusher"]

log = logging.getLogger(__name__)

_EPS = 1e-6


class Pusher:
    """Publishes a service's decisions that another robot's report made possible (see the
    module); ``pushed`` counts them."""

    def __init__(self, service: "ArbiterService", transport: Any):
        self.service = service
        self.transport = transport
        self.pushed = 0
        self._last: dict[RobotId, Decision] = {}
        self._out: list[tuple[str, bytes]] = []

    def decided(self, decided: Mapping[RobotId, Decision], fed: Iterable[RobotId],
                granted: Iterable[RobotId]) -> None:
        """After a step (under the service's lock): ``decided`` its decisions, ``fed`` the
        robots whose reports it took (answered in their replies), ``granted`` the robots
        granted a section in it."""
        svc = self.service
        last = self._last
        if not svc.free_running or svc.recovering:   # nothing is pushed: only remember
            last.update(decided)
            return
        fed = set(fed)
        granted = set(granted)
        for r, d in decided.items():
            old = last.get(r)
            last[r] = d
            if r in fed:
                continue
            # made possible by someone else: a grant, or a limit raised for a robot held
            if r in granted or (old is not None and old.reason not in ("", "approaching")
                                and d.limit > old.limit + _EPS):
                payload = svc.push_payload(r)
                if payload is None:
                    continue          # it never asked: it has no session to take it in
                self._out.append((svc.keys.push(r), payload))

    def take(self) -> list[tuple[str, bytes]]:
        """The pushes decided so far, to :meth:`send` (taken under the service's lock)."""
        out, self._out = self._out, []
        return out

    def send(self, out: list[tuple[str, bytes]]) -> None:
        """Publish pushes (outside the service's lock: an in-process subscriber may ask the
        service at once)."""
        for key, payload in out:
            try:
                self.transport.publish(key, payload)
                self.pushed += 1
            except Exception as e:  # noqa: BLE001 - a push is a shortcut, never needed
                log.debug("push on %s failed: %s", key, e)
