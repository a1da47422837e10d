"""The controller of a robot that reports to several arbiter shards
(:mod:`cpad.fleet.shards`): :class:`ShardedController`, a
:class:`~cpad.fleet.client.RemoteController` that sends each report to every shard the robot
reports to, acknowledges each offer at the shard that decides its section, and drives on the
least of the shards' limits (each shard's limit is safe on its own; their minimum is safe for
all). An offer of a section its shard does not decide is refused and counted
(``refused_offers``). Layout changes (new obstacles, replans) are not taken across shards: a
sharded fleet runs on the layout it started with."""

from __future__ import annotations

import logging
from typing import Any

from .client import RemoteController
from .messages import MessageError

__all__ = ["ShardedController"]

log = logging.getLogger(__name__)


class ShardedController(RemoteController):
    """See the module; ``shard_map`` is the fleet's :class:`~cpad.fleet.shards.ShardMap`."""

    def __init__(self, robot: Any, vehicle: Any, coord: Any, transport: Any, *,
                 shard_map: Any, **kw: Any):
        super().__init__(robot, vehicle, coord, transport, **kw)
        self.shard_map = shard_map
        self.shards = sorted(shard_map.shards_of(robot))
        self._shard_keys = {i: self.keys.shard_arbiter(i, robot) for i in self.shards}
        self._last: dict[int, dict] = {}       # each shard's latest decision
        self._seq_of: dict[int, int] = {}      # our latest request to each shard
        self._epochs: dict[int, str] = {}
        self._shard_of_epoch: dict[str, int] = {}
        self.refused_offers = 0

    def _ask(self, shard: int, kind: str, wait: float | None, fields: dict) -> dict:
        msg = super()._call(kind, wait=wait, key=self._shard_keys[shard], **fields)
        self._seq_of[shard] = self._seq
        old = self._epochs.get(shard)
        if old != msg["epoch"]:
            if old is not None:
                self.arbiter_restarts += 1
                log.info("%s: shard %d restarted (%s -> %s)", self.robot, shard, old,
                         msg["epoch"])
            self._epochs[shard] = msg["epoch"]
            self._shard_of_epoch[msg["epoch"]] = shard
        return msg

    def _see_epoch(self, epoch: str) -> None:
        self.epoch = epoch      # per shard in _ask; the base's count would see every switch

    def _call(self, kind: str, *, wait: float | None = None, key: str | None = None,
              **fields: Any) -> dict:
        if kind == "ack":
            return self._ask(self.shard_map.section_shard[fields["sid"]], kind, wait, fields)
        if kind in ("sync", "replan"):
            raise MessageError(f"{self.robot}: layout changes are not taken across shards")
        for i in self.shards:
            msg = self._ask(i, kind, wait, fields)
            old = self._last.get(i)
            if old is None or old["epoch"] != msg["epoch"] or msg["n"] > old["n"]:
                self._last[i] = msg
        return self._combined()

    def _combined(self) -> dict:
        """The shards' latest decisions as one: the least limit (and its section and reason),
        every shard's offers of the sections it decides, every lease."""
        ds = [self._last[i] for i in self.shards if i in self._last]
        low = min(ds, key=lambda d: d["limit"])
        offers, leases = [], {}
        for i in self.shards:
            d = self._last.get(i)
            if d is None:
                continue
            for o in d["offers"]:
                if self.shard_map.section_shard.get(o["sid"]) == i:
                    offers.append(o)
                else:
                    self.refused_offers += 1
                    log.warning("%s: shard %d offered section %s, which it does not decide: "
                                "refused", self.robot, i, o["sid"])
            leases.update(d["leases"])
        zero = all(d["layout"].endswith(":0") for d in ds)
        layout = low["layout"] if zero else next(d["layout"] for d in ds
                                                 if not d["layout"].endswith(":0"))
        return {**low, "seq": self._seq, "offers": offers, "leases": leases, "layout": layout,
                "replan": any(d["replan"] for d in ds),
                "recovering": any(d["recovering"] for d in ds), "n": 0}

    def take_pushed(self, payload: bytes) -> dict | None:
        msg = self._decode_pushed(payload)
        if msg is None:
            return None
        i = self._shard_of_epoch.get(msg["epoch"])
        old = self._last.get(i) if i is not None else None
        if msg["robot"] != str(self.robot) or i is None or msg["seq"] != self._seq_of.get(i) \
                or (old is not None and old["epoch"] == msg["epoch"] and msg["n"] <= old["n"]):
            return None
        self._last[i] = msg
        out = self._combined()
        self._take_decision(out, -float("inf"))
        self.pushed += 1
        return out
