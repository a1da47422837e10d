"""Batteries for a lifelong run: each robot drains per metre and per second; chargers are places
on the map; before each leg a robot is sent to charge when, after the leg and the errand, it
could no longer reach the nearest charger with a margin (the reserve: distance on the map to
the nearest charger x drain + margin). A robot that has charged and has no task drives home, so
that no charger stays occupied by an idle robot."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..limits import check_range

__all__ = ["Energy"]


@dataclass
class Energy:
    """The battery model: ``capacity`` (units), drain ``per_metre`` and ``per_second``,
    ``margin`` (units kept in reserve), ``charge_rate`` (units per second at a charger),
    ``initial`` (a share of the capacity, 1.0: full)."""

    capacity: float = 100.0
    per_metre: float = 0.1
    per_second: float = 0.01
    margin: float = 5.0
    charge_rate: float = 1.0
    initial: float = 1.0
    level: dict = field(default_factory=dict)
    stranded: list = field(default_factory=list)
    charges: int = 0
    lowest: float = math.inf

    def __post_init__(self) -> None:
        check_range(self.capacity, "energy.capacity", 0.0, lo_open=True)
        for k in ("per_metre", "per_second", "margin"):
            check_range(getattr(self, k), f"energy.{k}", 0.0)
        check_range(self.charge_rate, "energy.charge_rate", 0.0, lo_open=True)
        check_range(self.initial, "energy.initial", 0.0, 1.0, lo_open=True)

    # -- set up ----------------------------------------------------------------------------
    def setup(self, dispatcher: Any, chargers: Sequence[tuple[float, float]]) -> None:
        """Check the chargers on the dispatcher's map (each free, each reached by some robot)
        and precompute every cell's distance to the nearest charger."""
        from scipy.sparse.csgraph import dijkstra

        from .dispatcher import DispatchError

        if not chargers:
            raise DispatchError("energy: needs [[chargers]] (places on the map)")
        mp = dispatcher.paths
        for i, c in enumerate(chargers):
            w = mp.where(c)
            if w != "ok":
                raise DispatchError(f"chargers[{i}] {list(c)}: "
                                    + ("off the map" if w == "off_map" else "not free"))
            if not any(mp.reachable(a.home, c) for a in dispatcher.agents.values()):
                raise DispatchError(f"chargers[{i}] {list(c)}: no robot can reach it")
        for a in dispatcher.agents.values():
            if not any(mp.reachable(a.home, c) for c in chargers):
                raise DispatchError(f"energy: robot {a.id!r} can reach no charger")
        self.d = dispatcher
        self.chargers = list(chargers)
        T, perm, rr, cc, base = mp.raster.graph8()
        G = T.copy()
        G.data = base[perm]
        self._to_charger = dijkstra(G, directed=False, min_only=True,
                                    indices=[mp.cell_id(c) for c in chargers])
        self.level = {a: self.capacity * self.initial for a in dispatcher.agents}

    def to_charger(self, p: Sequence[float]) -> float:
        """[m] on the map from ``p`` to the nearest charger."""
        cid = self.d.paths.cell_id(p)
        return math.inf if cid is None else float(self._to_charger[cid])

    def cost(self, metres: float, seconds: float = 0.0) -> float:
        return metres * self.per_metre + (metres / self.d.speed + seconds) * self.per_second

    def reserve(self, p: Sequence[float]) -> float:
        return self.cost(self.to_charger(p)) + self.margin

    # -- during the run --------------------------------------------------------------------
    def drain(self, a: Any, dt: float, moved: float, t: float) -> None:
        lv = self.level[a.id]
        if a.phase == "serve" and a.extra and a.extra[0].kind == "charge":
            lv = min(self.capacity, lv + self.charge_rate * dt)
        else:
            lv -= self.per_second * dt + self.per_metre * moved
        self.level[a.id] = lv
        self.lowest = min(self.lowest, lv)
        if lv <= 0.0 and a.id not in {s["robot"] for s in self.stranded}:
            self.stranded.append({"robot": a.id, "t": round(t, 3)})
        if a.phase == "idle" and lv < self.reserve(a.position) + self.per_second * 30.0:
            self._send(a, t)
            self.d.next_leg(a, t)

    def maybe_charge(self, a: Any, t: float) -> None:
        """Before a task's next leg: charge first unless, after it and its errand, the robot
        still has its reserve."""
        e = a.task.errands[a.errand]
        leg = float(self.d.paths.distance(a.position, [e.point])[0])
        need = self.cost(leg, e.service) + self.reserve(e.point)
        if self.level[a.id] < need:
            self._send(a, t)

    def _send(self, a: Any, t: float) -> None:
        from ..tasks import Errand

        dist = self.d.paths.distance(a.position, self.chargers)
        k = int(np.argmin(dist))
        arrive = self.level[a.id] - self.cost(float(dist[k]))
        a.extra.insert(0, Errand(self.chargers[k], max(1.0, (self.capacity - arrive) / self.charge_rate),
                                 "charge"))
        self.charges += 1
        self.d.events.append({"t": round(t, 3), "robot": a.id, "kind": "charge",
                              "detail": f"level {self.level[a.id]:.1f} to charger {k}"})

    def charged(self, a: Any, t: float) -> None:
        from ..tasks import Errand

        if a.task is None and not a.extra and math.dist(a.position, a.home) > 1e-6:
            a.extra.append(Errand(a.home, 0.0, "visit"))   # free the charger

    def report(self) -> dict:
        return {"charges": self.charges, "stranded": list(self.stranded),
                "lowest": round(self.lowest, 3) if math.isfinite(self.lowest) else None,
                "levels": {str(k): round(v, 3) for k, v in self.level.items()}}
