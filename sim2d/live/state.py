"""What the live view shows, as JSON-ready documents: a **static** document (sent once, and again
when the layout changes: a replan, a learned virtual path) and a compact **frame** (sent at the
page's rate: arrays in the static document's robot order, not a document per robot).

Static: ``{"type": "static", "version", "source": "run"|"replay"|"fleet", "scenario", "bounds",
"obstacles": [[[x, y], ...], ...], "robots": [{"id", "radius", "polygon", "kind", "color"}],
"paths": [[[x, y], ...] per robot], "regions": [{"id", "a", "b", "kind", "obstacle",
"stretches": [[[x, y], ...], ...]}], "holds": [[x, y, robot index, section], ...],
"virtual": [{"id", "points", "radius"}], "replay": {"duration"} | null, "accepts_tasks",
"controls": [the commands the source takes]}``.

Frame: ``{"type": "frame", "seq", "t", "sv" (static version), "x", "y", "yaw", "s", "speed",
"mode" (codes into :data:`MODES`), "pv" (path versions), "limit" (the s it may drive to, null:
none), "owners": {region: robot index}, "people": [x, y, radius, ...], "paused": [robot
indices], "tasks": {robot index: task id}, "done": bool}``.

No pymunk, FastAPI or numpy work per robot here beyond what the run already holds: the sim
thread builds these between steps (:class:`RunView`), the server only sends them.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

import numpy as np

from cpad.geometry import Path

__all__ = ["MODES", "COLORS", "robot_color", "static_doc", "RunView", "frame_doc"]

#: robot modes shown, by code (a frame's ``mode`` array holds these indices)
MODES = ("idle", "moving", "holding", "inside", "paused", "failed", "arrived")
#: a vehicle's own state (its status, or a recording's) -> the page's mode ("moving" if other)
VEHICLE_MODES = {"moving": "moving", "holding": "holding", "arrived": "arrived",
                 "stopped": "paused", "fault": "failed", "lost": "failed", "closed": "failed",
                 "idle": "idle", "not_ready": "idle"}
_CODE = {m: k for k, m in enumerate(MODES)}

#: robots' fill colours (the page and the screenshot test share them), by robot index
COLORS = ("#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#17becf", "#bcbd22", "#393b79",
          "#637939", "#843c39", "#7b4173", "#3182bd", "#31a354")


def robot_color(index: int) -> str:
    return COLORS[index % len(COLORS)]


def _r(v: float, nd: int = 3) -> float:
    return round(float(v), nd)


def _pts(points: Iterable) -> list[list[float]]:
    return [[_r(p[0]), _r(p[1])] for p in points]


def _stretch(path: Path, lo: float, hi: float) -> list[list[float]]:
    if hi - lo < 1e-6:
        x, y = path.point_at(lo)
        return [[_r(x), _r(y)]]
    return _pts(path.slice(lo, hi).points)


def static_doc(static, paths: Mapping[Any, Any], coord: Mapping[str, Any] | None, *,
               version: int, source: str, scenario: str = "", replay: dict | None = None,
               accepts_tasks: bool = False, controls: Iterable[str] = ()) -> dict[str, Any]:
    """The static document of a world (``static``: :class:`sim2d.frames.WorldStatic`), the
    robots' current ``paths`` (robot -> points) and a coordination dict
    (``Coordination.to_dict()``, or a recording's) whose arc lengths refer to ``paths``."""
    ids = list(static.robots)
    index = {r: k for k, r in enumerate(ids)}
    index.update({str(r): k for k, r in enumerate(ids)})
    polys = {r: Path(p) for r, p in paths.items() if len(p) >= 2}
    robots = [{"id": r, "radius": info.radius, "kind": info.kind,
               "polygon": [list(q) for q in info.polygon] if info.polygon else None,
               "color": robot_color(k)} for k, (r, info) in enumerate(static.robots.items())]
    regions, holds, virtual = [], [], []
    coord = coord or {}
    obst = coord.get("obstacles") or {}
    opaths = {str(o): Path(d["path"]) for o, d in obst.items()}
    for reg in coord.get("regions", ()):
        stretches = []
        for who, key in (("a", "on_a"), ("b", "on_b")):
            p = polys.get(reg[who]) or (opaths.get(str(reg[who])) if reg.get("obstacle") else None)
            if p is not None:
                lo, hi = (min(max(float(v), 0.0), p.length) for v in reg[key])
                stretches.append(_stretch(p, lo, hi))
        regions.append({"id": reg["id"], "a": reg["a"], "b": reg["b"], "kind": reg.get("kind"),
                        "obstacle": bool(reg.get("obstacle")), "stretches": stretches})
    for rid, secs in (coord.get("sections") or {}).items():
        p = polys.get(rid)
        k = index.get(rid)
        if p is None or k is None:
            continue
        for sec in secs:
            x, y = p.point_at(min(float(sec["hold_s"]), p.length))
            holds.append([_r(x), _r(y), k, sec["id"]])
    for o, d in obst.items():
        virtual.append({"id": o, "points": _pts(d["path"]), "radius": float(d.get("radius", 0.5))})
    return {"type": "static", "version": version, "source": source, "scenario": scenario,
            "bounds": list(static.bounds), "obstacles": [_pts(p) for p in static.obstacles],
            "robots": robots, "paths": [_pts(paths.get(r, ())) for r in ids],
            "regions": regions, "holds": holds, "virtual": virtual, "replay": replay,
            "accepts_tasks": accepts_tasks, "controls": sorted(controls)}


def _rounded(values, nd: int) -> list:
    return np.round(np.asarray(values, dtype=float), nd).tolist()


def frame_doc(frame, *, seq: int, static_version: int, modes: list[str],
              limits: list[float | None], owners: Mapping[int, int], paused: Iterable[int] = (),
              tasks: Mapping[int, Any] | None = None, done: bool = False) -> dict[str, Any]:
    """A frame document from a :class:`sim2d.frames.Frame` (robots in the static order)."""
    rs = frame.robots
    people = []
    for p in frame.people:
        people += [p.x, p.y, p.radius]
    pv = []
    for r in rs:
        key = r.path_key or ""
        head, _, tail = key.rpartition("#")
        pv.append(int(tail) if head and tail.isdigit() else 1)
    lim = [math.nan if v is None else v for v in limits]
    lim = [None if not math.isfinite(v) else v for v in _rounded(lim, 3)]
    return {"type": "frame", "seq": seq, "t": round(frame.t, 4), "sv": static_version,
            "x": _rounded([r.x for r in rs], 3), "y": _rounded([r.y for r in rs], 3),
            "yaw": _rounded([r.yaw for r in rs], 3),
            "s": _rounded([r.progress or 0.0 for r in rs], 3),
            "speed": _rounded([r.speed for r in rs], 2), "mode": [_CODE[m] for m in modes],
            "pv": pv, "limit": lim, "owners": {str(k): v for k, v in owners.items()},
            "people": _rounded(people, 3), "paused": sorted(paused),
            "tasks": {str(k): v for k, v in (tasks or {}).items()}, "done": bool(done)}


#: vehicle states shown as failed
_FAILED = ("fault", "lost", "closed")


class RunView:
    """Builds the documents of a running :class:`sim2d.runner.Run` (in the run's thread)."""

    def __init__(self, run, *, source: str = "run", tasks=None):
        self.run = run
        self.tasks = tasks    # a LifelongRun (submit_task, task_table), or None
        self.source = source
        self.ids = list(run.world.static().robots)
        self.index = {r: k for k, r in enumerate(self.ids)}
        self._key: tuple | None = None
        self.version = 0
        self._failed: set = set()     # robots the arbiter marked failed (its events)
        self._seen_events = 0

    def layout_key(self) -> tuple:
        c = self.run.coord
        return (tuple(id(p) for p in c.paths.values()), tuple(c.obstacles), len(c.regions))

    def accepts_tasks(self) -> bool:
        return self.tasks is not None

    def controls(self) -> list[str]:
        """The commands the run takes (:class:`sim2d.live.server.LiveRun` applies them)."""
        return ["pause", "resume", "stop", "resume_all"] + (["task"] if self.accepts_tasks() else [])

    def static(self) -> dict[str, Any] | None:
        """A new static document when the layout changed since the last call, else None."""
        key = self.layout_key()
        if key == self._key:
            return None
        self._key = key
        self.version += 1
        c = self.run.coord
        cd = c.to_dict()
        paths = {r: p.points for r, p in c.paths.items()}
        return static_doc(self.run.world.static(), paths, cd, version=self.version,
                          source=self.source, scenario=self.run.scn.name,
                          accepts_tasks=self.accepts_tasks(), controls=self.controls())

    def frame(self, seq: int) -> dict[str, Any]:
        run, arb = self.run, self.run.arbiter
        snap = run.world.snapshot()
        for e in arb.events[self._seen_events:]:
            if e.kind == "failed":
                self._failed.add(e.robot)
            elif e.kind == "recovered":
                self._failed.discard(e.robot)
        self._seen_events = len(arb.events)
        owners, inside = {}, set()
        for reg, who in arb.owner.items():
            for w in who:
                k = self.index.get(w)
                if k is not None:
                    owners[reg] = k
                    if w not in inside and arb.inside(w, reg):
                        inside.add(w)
        paused = arb.paused
        modes, limits = [], []
        for r in snap.robots:
            rid, vs = r.id, r.state
            limits.append(r.hold_s)
            if rid in self._failed or vs in _FAILED:
                m = "failed"
            elif run.controllers[rid].stats.arrival_time is not None:
                m = "arrived"
            elif rid not in run.started:
                m = "idle"
            elif rid in paused and r.speed < 1e-3:
                m = "paused"
            elif vs == "holding" and r.speed < 1e-3:
                m = "holding"
            elif rid in inside:
                m = "inside"
            else:
                m = "moving"
            modes.append(m)
        tasks, queue = {}, None
        if self.tasks is not None:
            table = self.tasks.task_table()
            for r, row in table["robots"].items():
                k = self.index.get(r)
                if k is not None and row.get("task") is not None:
                    tasks[k] = row["task"]
            queue = {"queue": list(table["queue"])[:200], "future": len(table["future"]),
                     "finished": table["finished"], "refused": table["refused"],
                     "phases": {str(r): row["phase"] for r, row in table["robots"].items()}}
        doc = frame_doc(snap, seq=seq, static_version=self.version, modes=modes,
                         limits=limits, owners=owners,
                         paused=[self.index[r] for r in paused if r in self.index], tasks=tasks,
                         done=run.done() or run.deadlock)
        if queue is not None:
            doc["queue"] = queue
        return doc
