"""Sharded arbiters: the critical sections partitioned by place over N arbiter processes.

:class:`ShardMap` partitions a coordination's sections: a critical section is never split (its
regions, and every section sharing one of them, form one *unit* that one shard decides), and
the units are cut into ``n`` groups by place (their centres sorted along the longer side of the
site, cut where each group has its share of regions). Each robot reports to the shards that
decide its sections and to those whose decisions read its progress (a hard precedence after it,
a trail behind it): :meth:`ShardMap.shards_of`.

A shard is an :class:`~cpad.runtime.Arbiter` that decides only its own sections
(``Arbiter(coord, decides=...)``): at another shard's section that its robot does not hold yet
it stops looking further (it never grants a later section to a robot that may still wait at an
earlier one: no hold-and-wait across shards), and a section the robot holds from another shard
(its report lists the grant) counts as granted. :class:`ShardService` is the
:class:`~cpad.fleet.ArbiterService` of one shard on ``arbiter/shard/<i>/req/<robot>``; it refuses
(and counts, ``dropped["wrong_shard"]``) a robot that has nothing to do with it.

Bad input is refused with :class:`ShardError`: a shard index out of range, an ownership that
splits a section, two shards claiming one section, a section nobody claims.

>>> import cpad
>>> c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)],
...                 "c": [(100, 0), (110, 0)], "d": [(105, -5), (105, 5)]}, 0.5)
>>> m = ShardMap.partition(c, 2)
>>> sorted(m.shards_of("a")), sorted(m.shards_of("c"))
([0], [1])
"""

from __future__ import annotations

import logging
from typing import Any, Iterable, Mapping

from ..builder import Coordination
from ..errors import InputError
from ..types import RobotId
from .keys import FleetKeys
from .service import ArbiterService

__all__ = ["ShardMap", "ShardService", "ShardError", "MAX_SHARDS", "take_shard"]

log = logging.getLogger(__name__)

#: arbiter shards of one fleet (each a process; 64 cover 10,000 robots at 160 each)
MAX_SHARDS = 64


class ShardError(InputError):
    """A shard map or a shard's claim that cannot be right (names the section or shard)."""


class ShardMap:
    """Which shard decides each section (see the module)."""

    def __init__(self, coord: Coordination, owner: Mapping[int, int], n: int):
        if not 1 <= n <= MAX_SHARDS:
            raise ShardError(f"shards: {n} is not in 1..{MAX_SHARDS} (cpad.fleet.shards.MAX_SHARDS)")
        self.coord, self.n = coord, int(n)
        sections = {s.id: s for secs in coord.sections.values() for s in secs}
        for sid, i in owner.items():
            if sid not in sections:
                raise ShardError(f"shard {i} claims section {sid}, which does not exist")
            if not 0 <= i < n:
                raise ShardError(f"section {sid}: shard {i} is not in 0..{n - 1}")
        missing = sorted(set(sections) - set(owner))
        if missing:
            raise ShardError(f"section {missing[0]} is decided by no shard")
        region_shard: dict[int, int] = {}
        for sid, sec in sections.items():
            for rid in sec.regions:
                j = region_shard.setdefault(rid, owner[sid])
                if j != owner[sid]:
                    raise ShardError(f"region {rid} would be decided by shards {j} and "
                                     f"{owner[sid]} (section {sid}): a critical section is "
                                     "never split")
        self.section_shard = dict(owner)
        self.region_shard = region_shard
        readers: dict[RobotId, set[int]] = {r: set() for r in coord.paths}
        for r, secs in coord.sections.items():
            readers[r].update(owner[s.id] for s in secs)
        for h in (*coord.hard, *coord.forced):
            if h.before in readers and h.region in region_shard:
                readers[h.before].add(region_shard[h.region])
        for tr in coord.trails:
            if tr.region in region_shard:
                readers[tr.leader].add(region_shard[tr.region])
                readers[tr.robot].add(region_shard[tr.region])
        self._readers = readers

    @classmethod
    def from_claims(cls, coord: Coordination, claims: Mapping[int, Iterable[int]]) -> "ShardMap":
        """The map from each shard's claimed sections (``{shard: [section, ...]}``); two
        shards claiming one section raise :class:`ShardError` naming both."""
        owner: dict[int, int] = {}
        n = max(claims, default=-1) + 1
        for i, sids in claims.items():
            for sid in sids:
                if sid in owner and owner[sid] != i:
                    raise ShardError(f"section {sid} claimed by shards {owner[sid]} and {i}")
                owner[sid] = i
        return cls(coord, owner, max(n, 1))

    @classmethod
    def partition(cls, coord: Coordination, n: int) -> "ShardMap":
        """``n`` shards by place (see the module)."""
        if not (isinstance(n, int) and 1 <= n <= MAX_SHARDS):
            raise ShardError(f"shards: {n!r} is not in 1..{MAX_SHARDS}")
        sections = [s for secs in coord.sections.values() for s in secs]
        parent: dict[int, int] = {}

        def find(x: int) -> int:
            while parent.setdefault(x, x) != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        for sec in sections:
            for rid in sec.regions[1:]:
                parent[find(rid)] = find(sec.regions[0])
        regions = {r.id: r for r in coord.regions}
        units: dict[int, list[int]] = {}
        for rid in regions:
            units.setdefault(find(rid), []).append(rid)
        centres = {}
        for root, rids in units.items():
            pts = [coord.paths[regions[rid].a].point_at(0.5 * (regions[rid].on_a.lo
                                                               + regions[rid].on_a.hi))
                   for rid in rids]
            centres[root] = (sum(p[0] for p in pts) / len(pts), sum(p[1] for p in pts) / len(pts))
        xs = [c[0] for c in centres.values()] or [0.0]
        ys = [c[1] for c in centres.values()] or [0.0]
        axis = 0 if max(xs) - min(xs) >= max(ys) - min(ys) else 1
        order = sorted(units, key=lambda u: (centres[u][axis], centres[u][1 - axis], u))
        # cut where each shard has its share of regions, moved to the widest gap between
        # neighbouring units within a quarter share of it (streets, not mid-crossing)
        size = [len(units[u]) for u in order]
        cum = [0]
        for x in size:
            cum.append(cum[-1] + x)
        total = max(1, cum[-1])
        pos = [centres[u][axis] for u in order]
        cuts = []
        for j in range(1, n):
            want = total * j / n
            best = min(range(1, len(order)), key=lambda i: abs(cum[i] - want), default=0)
            lo, hi = cum[best] - total / (4 * n), cum[best] + total / (4 * n)
            near = [i for i in range(1, len(order)) if lo <= cum[i] <= hi] or [best]
            cuts.append(max(near, key=lambda i: (pos[i] - pos[i - 1], -abs(cum[i] - want))))
        unit_shard, shard = {}, 0
        cuts = sorted(set(cuts))
        for i, u in enumerate(order):
            while shard < len(cuts) and i >= cuts[shard]:
                shard += 1
            unit_shard[u] = min(shard, n - 1)
        owner = {sec.id: unit_shard[find(sec.regions[0])] if sec.regions else 0
                 for sec in sections}
        return cls(coord, owner, n)

    def shards_of(self, robot: RobotId) -> set[int]:
        """The shards ``robot`` reports to (those deciding its sections or reading its
        progress); a robot with no section reports to shard 0."""
        return set(self._readers.get(robot) or {0})

    def sections(self, shard: int) -> set[int]:
        """The sections ``shard`` decides."""
        return {sid for sid, i in self.section_shard.items() if i == shard}

    def to_dict(self) -> dict[str, Any]:
        return {"shards": self.n, "sections": {str(k): v for k, v in self.section_shard.items()}}


class ShardService(ArbiterService):
    """The :class:`~cpad.fleet.ArbiterService` of shard ``shard`` of ``shards`` (see the
    module): it decides the sections :meth:`ShardMap.partition` gives it, serves
    ``arbiter/shard/<shard>/req/<robot>`` and refuses robots that do not report to it."""

    def __init__(self, coord: Coordination, transport: Any = None, *, shard: int, shards: int,
                 shard_map: ShardMap | None = None, **kw: Any):
        if not (isinstance(shard, int) and 0 <= shard < shards):
            raise ShardError(f"shard {shard!r} is not in 0..{shards - 1}")
        self.shard_map = shard_map or ShardMap.partition(coord, shards)
        if self.shard_map.n != shards:
            raise ShardError(f"the shard map has {self.shard_map.n} shards, not {shards}")
        self.shard = shard
        self.mine = self.shard_map.sections(shard)
        self.members = {r for r in coord.paths if shard in self.shard_map.shards_of(r)}
        fleet = kw.get("fleet", "default")
        self.shard_keys = FleetKeys(fleet)
        super().__init__(coord, transport, decides=self.mine, serve_keys=(
            self.shard_keys.shard_arbiter_all(shard), self.shard_keys.shard_control(shard)),
            **kw)

    def accepts(self, robot: RobotId) -> bool:
        return robot in self.members


def take_shard(transport: Any, shard: int, *, fleet: str = "default", standby: bool = False,
               poll: float = 0.2, stop: Any = None) -> Any:
    """Become the serving arbiter of ``shard`` (a Zenoh liveliness token under
    :meth:`FleetKeys.shard_alive`), so that two arbiters never serve one shard at once.

    A primary (``standby=False``) that finds the shard served already is refused
    (:class:`ShardError`). A standby waits while the primary lives, counting each look
    (``take_shard.refused``), and takes the shard once the primary's token is gone (its
    process died, or its link did); it then starts as a restarted arbiter: from the persisted
    layout, granting nothing until the robots have reported what they hold. Two that declare
    at once both see two tokens: the older stays, the younger gives way. Returns the token
    (close it to give the shard up); None if ``stop`` was set first."""
    import os
    import time

    base = FleetKeys(fleet).shard_alive(shard)
    me = f"{time.time_ns():020d}-{os.getpid():x}"
    while True:
        token = None
        if not transport.alive(f"{base}/*"):
            token = transport.declare_alive(f"{base}/{me}")
            others = sorted(k.rsplit("/", 1)[-1] for k in transport.alive(f"{base}/*"))
            if not others or others[0] == me:
                return token
            token.close()
        take_shard.refused += 1
        if not standby:
            raise ShardError(f"shard {shard} is served already (a live arbiter holds "
                             f"{base}/*): start this one with --standby")
        log.info("shard %d: primary alive, standing by", shard)
        if stop is not None:
            if stop.wait(poll):
                return None
        else:
            time.sleep(poll)


take_shard.refused = 0   # type: ignore[attr-defined]
