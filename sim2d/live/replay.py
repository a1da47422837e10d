"""A recording (:func:`sim2d.recording.read_recording`) played back on the live view, with a
time slider: ``POST /api/replay {"t": seconds}`` jumps, ``{"playing": false}`` pauses,
``{"factor": 4}`` plays four times as fast.

A recording holds the vehicles' states and progress, not the arbiter's: a robot's mode is its
vehicle's (moving, holding, arrived, failed), "inside" where its progress lies in one of its
regions, and a region's owner is the robot inside it.
"""

from __future__ import annotations

import bisect
import math
import time
from typing import Any

from .hub import CommandError, Hub
from .state import VEHICLE_MODES, frame_doc, static_doc

__all__ = ["ReplayPlayer"]


class ReplayPlayer:
    """Plays ``recording``'s frames into ``hub`` at ``realtime_factor`` times wall time."""

    def __init__(self, hub: Hub, recording, *, realtime_factor: float = 1.0, rate: float = 30.0,
                 name: str = ""):
        if not recording.frames or recording.static is None:
            raise CommandError("the recording has no frames to replay", status=409)
        self.hub, self.rec = hub, recording
        self.frames = recording.frames
        self.times = [f.t for f in self.frames]
        self.factor = float(realtime_factor)
        self.period = 1.0 / rate
        self.playing = True
        self.t = self.times[0]
        coord = recording.coordination or {}
        static = recording.static
        ids = list(static.robots)
        self.index = {r: k for k, r in enumerate(ids)}
        self.index.update({str(r): k for k, r in enumerate(ids)})
        first = {}
        for key, pts in static.paths.items():
            first.setdefault(key.rsplit("#", 1)[0], pts)
        paths = {r: (coord.get("paths") or {}).get(str(r)) or first.get(str(r), ()) for r in ids}
        self.intervals: dict[int, list[tuple[int, float, float]]] = {}
        for reg in coord.get("regions", ()):
            for who, key in (("a", "on_a"), ("b", "on_b")):
                k = self.index.get(reg[who])
                if k is not None:
                    self.intervals.setdefault(k, []).append((reg["id"], *map(float, reg[key])))
        hub.accepts = {"replay"}
        hub.set_static(static_doc(static, paths, coord, version=1, source="replay",
                                  scenario=name, replay={"duration": self.times[-1]},
                                  controls=["replay"]))
        self._shown = -1

    def _frame_at(self, t: float) -> int:
        return max(0, bisect.bisect_right(self.times, t + 1e-9) - 1)

    def _publish(self, i: int) -> None:
        fr = self.frames[i]
        modes, limits, owners = [], [], {}
        for r in fr.robots:
            k = self.index.get(r.id, self.index.get(str(r.id)))
            mode = VEHICLE_MODES.get(r.state, "moving")
            first_path = (r.path_key or "#1").endswith("#1")
            for rid, lo, hi in self.intervals.get(k, ()):
                if first_path and r.progress is not None and lo < r.progress < hi:
                    owners[rid] = k
                    if mode == "moving":
                        mode = "inside"
            modes.append(mode)
            limits.append(r.hold_s)
        self.hub.publish(frame_doc(fr, seq=0, static_version=1, modes=modes, limits=limits,
                                   owners=owners, done=i == len(self.frames) - 1))
        self._shown = i

    def _apply(self, cmd) -> dict[str, Any]:
        a = cmd.args
        if "t" in a:
            self.t = min(max(float(a["t"]), self.times[0]), self.times[-1])
        if "playing" in a:
            self.playing = bool(a["playing"])
            if self.playing and self.t >= self.times[-1]:
                self.t = self.times[0]     # play again from the start
        if "factor" in a:
            self.factor = float(a["factor"])
        self._publish(self._frame_at(self.t))
        return {"t": self.t, "playing": self.playing, "factor": self.factor}

    def run(self, *, duration: float = math.inf) -> None:
        """Play (looping on commands) for ``duration`` wall seconds, or until interrupted."""
        end = time.monotonic() + duration
        last = time.monotonic()
        self._publish(0)
        try:
            while time.monotonic() < end:
                self.hub.apply_commands(self._apply)
                now = time.monotonic()
                if self.playing:
                    self.t = min(self.t + (now - last) * self.factor, self.times[-1])
                    if self.t >= self.times[-1]:
                        self.playing = False
                last = now
                i = self._frame_at(self.t)
                if i != self._shown:
                    self._publish(i)
                time.sleep(self.period)
        except KeyboardInterrupt:
            pass
