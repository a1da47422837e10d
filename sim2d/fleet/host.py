"""Many emulated vehicle nodes in one process, for tests and benchmarks: a thousand Python
processes do not fit a 2-core machine, a thousand :class:`~cpad.fleet.FreeRunningNode` s on a
few threads do.

:class:`NodeHost` runs one :class:`~cpad.fleet.FreeRunningNode` per robot, each with a
kinematic vehicle, its own controller session (sequence numbers, grants, leases), its own
report timer (its own phase of the rate, so the reports do not arrive in lockstep) and its own
faults (:class:`NodeFaults`: loss, delay and duplicates through its own seeded
:class:`~cpad.fleet.LossyTransport`, a link cut, a silent spell), over one shared transport
(one Zenoh session). The nodes are spread over ``workers`` threads; a worker cycles each of its
nodes when it is due, so a request that blocks on the network holds up only that worker's
other nodes, and a cycle begun more than one period after it was due counts as a **missed
deadline**. The production node stays one process per vehicle (``cpad node vehicle``).

>>> import cpad
>>> from cpad.transport import InProcessTransport
>>> from cpad.fleet import ArbiterService
>>> c = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)]}, 0.5)
>>> tr = InProcessTransport()
>>> svc = ArbiterService(c, tr, recover_timeout=5.0)
>>> svc.run_every(0.05)
>>> host = NodeHost(c, tr, rate=20.0, speed=4.0)
>>> host.run_until_arrived(timeout=30.0)
True
>>> host.close(); svc.close()
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from cpad.builder import Coordination
from cpad.errors import InputError
from cpad.fleet import FleetKeys, FreeRunningNode, LossyTransport
from cpad.kinematic import KinematicVehicle
from cpad.limits import MAX_ROBOTS, check_count, check_range
from cpad.transport import Transport
from cpad.types import RobotId

__all__ = ["NodeHost", "NodeFaults"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class NodeFaults:
    """What goes wrong for one emulated node: messages lost / delayed / duplicated (its own
    :class:`~cpad.fleet.LossyTransport`, seeded), its link cut for ``cut[1]`` seconds from
    ``cut[0]`` [s] after the start, and a silent spell ``silent = (from, to)`` [s] in which
    the node does not cycle at all (a hung or dead computer: the arbiter fails it)."""

    loss: float = 0.0
    delay: float = 0.0
    duplicate: float = 0.0
    cut: tuple[float, float] | None = None
    silent: tuple[float, float] | None = None


class _Slot:
    """One hosted node and its timer."""

    __slots__ = ("node", "lossy", "faults", "phase", "due", "cycles", "missed", "cut_done")

    def __init__(self, node: FreeRunningNode, lossy: Any, faults: NodeFaults, phase: float):
        self.node, self.lossy, self.faults, self.phase = node, lossy, faults, phase
        self.due = 0.0
        self.cycles = 0
        self.missed = 0
        self.cut_done = False


class NodeHost:
    """Many free-running vehicle nodes in one process (see the module).

    Parameters
    ----------
    coord : the coordination (every node holds it)
    transport : the one transport (session) every node talks through
    robots : which robots to host (default: all of ``coord``)
    fleet, rate, speed, timeout, attempts, push : as :class:`~cpad.fleet.FreeRunningNode`
    workers : threads cycling the nodes (default: one per 8 nodes, 2 to 128: a request
        blocks its worker for a round trip)
    faults : robot -> :class:`NodeFaults`
    seed : seeds the nodes' phases and their lossy transports
    publish_state : the nodes publish their states (``state/<robot>``; off: the host knows
        them, :meth:`progress`)
    shard_map : a :class:`cpad.fleet.shards.ShardMap`: each node asks the shards it reports
        to
    """

    def __init__(self, coord: Coordination, transport: Transport,
                 robots: Iterable[RobotId] | None = None, *, fleet: str = "default",
                 rate: float = 10.0, speed: float | None = None, timeout: float = 0.2,
                 attempts: int = 2, workers: int | None = None, push: bool = True,
                 faults: Mapping[RobotId, NodeFaults] | None = None, seed: int = 0,
                 shard_map: Any = None, publish_state: bool = False):
        robots = list(coord.paths if robots is None else robots)
        check_count(len(robots), MAX_ROBOTS, "NodeHost: robots")
        unknown = [r for r in robots if r not in coord.paths]
        if unknown:
            raise InputError(f"NodeHost: robot {unknown[0]!r} is not in the coordination")
        faults = dict(faults or {})
        bad = [r for r in faults if r not in robots]
        if bad:
            raise InputError(f"NodeHost: faults for robot {bad[0]!r}, which is not hosted")
        self.rate = check_range(rate, "NodeHost: rate", 0.1, 100.0)
        self.period = 1.0 / self.rate
        n_workers = workers if workers is not None else min(128, max(2, math.ceil(len(robots) / 8)))
        self.workers = int(check_range(n_workers, "NodeHost: workers", 1, 256))
        self.transport = transport
        self.coord = coord
        self.slots: list[_Slot] = []
        for k, r in enumerate(robots):
            f = faults.get(r, NodeFaults())
            lossy = None
            tr: Any = transport
            if f.loss or f.delay or f.duplicate or f.cut:
                lossy = tr = LossyTransport(transport, loss=f.loss, delay=f.delay,
                                            duplicate=f.duplicate, seed=seed * 100_003 + k)
            veh = KinematicVehicle(coord.paths[r], max_speed=speed or coord.speeds[r])
            node = FreeRunningNode(r, veh, coord, tr, fleet=fleet, rate=self.rate, speed=speed,
                                   timeout=timeout, attempts=attempts, push=False,
                                   shard_map=shard_map, publish_state=publish_state)
            # the nodes' phases spread over the period (golden-ratio sequence, from the seed)
            phase = ((k + seed) * 0.6180339887498949) % 1.0 * self.period
            self.slots.append(_Slot(node, lossy, f, phase))
        self.nodes = {s.node.robot: s.node for s in self.slots}
        self.errors = 0            # node cycles that raised (logged; the node cycles on)
        by_name = {str(r): n for r, n in self.nodes.items()}
        keys = FleetKeys(fleet)

        def pushed(key: str, payload: bytes) -> None:
            node = by_name.get(key.rsplit("/", 1)[-1])
            if node is not None:
                node.on_push(key, payload)

        # one subscription for every node's pushed decisions (not one thread per node)
        self._push_sub = transport.subscribe(keys.push("*"), pushed) if push else None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.t0: float | None = None

    # -- running ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start every node's mission now and cycle them on the worker threads."""
        if self.t0 is not None:
            return
        self.t0 = time.monotonic()
        for s in self.slots:
            s.node.start()
            s.due = self.t0 + s.phase
        for w in range(self.workers):
            mine = self.slots[w::self.workers]
            th = threading.Thread(target=self._work, args=(mine,), name=f"host-{w}", daemon=True)
            th.start()
            self._threads.append(th)

    def _work(self, slots: list[_Slot]) -> None:
        period, stop = self.period, self._stop
        while not stop.is_set() and slots:
            s = min(slots, key=lambda x: x.due)
            wait = s.due - time.monotonic()
            if wait > 0 and stop.wait(wait):
                return
            now = time.monotonic()
            t = now - self.t0
            f = s.faults
            if f.cut is not None and not s.cut_done and t >= f.cut[0]:
                s.lossy.cut(f.cut[1])
                s.cut_done = True
            if f.silent is None or not f.silent[0] <= t < f.silent[1]:
                if now - s.due > period:
                    s.missed += 1
                try:
                    s.node.cycle()
                except Exception:  # noqa: BLE001 - one node's failure must not stop the others
                    log.exception("%s: cycle failed", s.node.robot)
                    self.errors += 1
                s.cycles += 1
            # the next due time on this node's own timer (a late node does not catch up)
            s.due += period * max(1, math.floor((time.monotonic() - s.due) / period) + 1)

    def run_until_arrived(self, timeout: float) -> bool:
        """Start (if not yet) and wait until every node arrived or ``timeout`` [s] passed;
        whether all arrived."""
        self.start()
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if all(s.node.arrived for s in self.slots):
                return True
            time.sleep(0.05)
        return all(s.node.arrived for s in self.slots)

    # -- what happened ---------------------------------------------------------------------
    @property
    def arrived(self) -> int:
        return sum(s.node.arrived for s in self.slots)

    def counts(self) -> dict[str, int]:
        """Cycles run and missed deadlines, over every node."""
        return {"cycles": sum(s.cycles for s in self.slots),
                "missed": sum(s.missed for s in self.slots)}

    def progress(self) -> dict[RobotId, float]:
        """Each hosted robot's progress as its controller last reported it [m]."""
        return {s.node.robot: s.node.ctl.s for s in self.slots}

    def close(self) -> None:
        if self._push_sub is not None:
            self._push_sub.close()
            self._push_sub = None
        self._stop.set()
        for th in self._threads:
            th.join(timeout=5.0)
        self._threads = []
        for s in self.slots:
            s.node.close()
            s.node.vehicle.close()
