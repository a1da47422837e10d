"""A free-running fleet (``cpad fleet SCENARIO --procs --realtime --live PORT``) on the live
view, from the states the launcher already receives from every node (pose, progress, mode,
the reason a decision holds it, the regions of the grants it holds).

Read only: the arbiter is another process, and an operator's pause does not reach it over the
fleet's messages yet, so the page shows no pause buttons and the API answers 409 to them.
"""

from __future__ import annotations

import time
from typing import Any

from .hub import Hub
from .state import VEHICLE_MODES, frame_doc, static_doc

__all__ = ["FleetView"]


class FleetView:
    """Called by the fleet's launcher with its watch of the nodes' states (about 20 times a
    second); publishes a frame into ``hub`` at most ``rate`` times a second."""

    def __init__(self, hub: Hub, scn, coord, *, rate: float = 20.0):
        from ..runner import plan_picture

        paths = dict(coord.paths)
        self.static, _ = plan_picture(scn, paths)
        self.ids = list(self.static.robots)
        self.index = {str(r): k for k, r in enumerate(self.ids)}
        self.coord = coord
        self._iv = {}
        for g in coord.regions:
            self._iv[(g.id, g.a)] = (g.on_a.lo, g.on_a.hi)
            self._iv[(g.id, g.b)] = (g.on_b.lo, g.on_b.hi)
        self.period = 1.0 / rate
        self.hub = hub
        self._last = 0.0
        self._t0 = time.monotonic()
        hub.accepts = set()
        hub.set_static(static_doc(self.static, {r: p.points for r, p in paths.items()},
                                  coord.to_dict(), version=1, source="fleet", scenario=scn.name))

    def __call__(self, watch: Any) -> None:
        now = time.monotonic()
        if now - self._last < 0.75 * self.period:
            return
        self._last = now
        from ..frames import Frame, RobotFrame

        with watch.lock:
            last = {str(r): dict(m) for r, m in watch.last.items()}
            arrived = {str(r) for r in watch.arrival}
        robots, modes, owners = [], [], {}
        for r in self.ids:
            k = self.index[str(r)]
            m = last.get(str(r))
            path = self.coord.paths[r]
            if m is None:
                x, y = path.start
                robots.append(RobotFrame(r, float(x), float(y), float(path.heading_at(0.0)), 0.0,
                                         "idle", 0.0))
                modes.append("idle")
                continue
            s = min(max(float(m["s"]), 0.0), path.length)
            if m.get("pose"):
                x, y, yaw = m["pose"]
            else:
                (x, y), yaw = path.point_at(s), float(path.heading_at(s))
            robots.append(RobotFrame(r, float(x), float(y), float(yaw), float(m["speed"]),
                                     str(m["mode"]), s))
            held = list(m.get("held_regions") or ())
            for reg in held:
                owners[reg] = k
            mode = VEHICLE_MODES.get(str(m["mode"]), "moving")
            if str(r) in arrived:
                mode = "arrived"
            elif mode == "moving" and m.get("reason") and float(m["speed"]) < 1e-3:
                mode = "holding"
            elif mode == "moving" and any(
                    lo < s < hi for lo, hi in (self._iv.get((reg, r), (0.0, 0.0)) for reg in held)):
                mode = "inside"
            if not m.get("started", True) and mode not in ("failed", "arrived"):
                mode = "idle"
            modes.append(mode)
        frame = Frame(now - self._t0, 0, tuple(robots))
        self.hub.publish(frame_doc(frame, seq=0, static_version=1, modes=modes,
                                   limits=[None] * len(robots), owners=owners,
                                   done=len(arrived) == len(self.ids)))
