"""MCAP recording of a simulated run, readable back by ``cpad replay`` and openable in Foxglove.

All channels are JSON-encoded. Foxglove schemas where one exists:

============================  ========================  =====================================
topic                         schema                    content
============================  ========================  =====================================
``/scene``                    foxglove.SceneUpdate      robots (footprint, heading, label) and
                                                        people (entities "robots", "people")
``/scene/static``             foxglove.SceneUpdate      obstacles, paths, checkpoints
``/tf``                       foxglove.FrameTransforms  ``world`` -> each robot
``/scan/<robot>``             foxglove.LaserScan        lidar scans (frame ``world``)
``/log``                      foxglove.Log              events as text
============================  ========================  =====================================

and cpad's own (schema name in brackets), which :func:`read_recording` reads:
``/cpad/static`` [cpad.WorldStatic], ``/cpad/path`` [cpad.Path] (each path given to a robot),
``/cpad/frame`` [cpad.Frame], ``/cpad/events`` [cpad.Event], ``/cpad/coordination``
[cpad.Coordination], ``/cpad/summary`` [cpad.Summary] and ``/observations``
[cpad.ObservationBatch] ``{"t": float, "observations": [Observation.to_dict(), ...]}``.

Message log times are simulated time in nanoseconds. ``mcap`` is imported on use
(``pip install 'cpad[log]'``).

With ``foxglove=True`` the recorder also writes a Foxglove layout next to the recording
(``run.mcap`` -> ``run.layout.json``, :func:`foxglove_layout`; in Foxglove: Layouts, Import
from file): the world seen from above (``/scene``, ``/scene/static``, the scans), each robot's
state over time (moving, holding, arrived), their speeds, the event log and the summary.
"""

from __future__ import annotations

import json
import math
import pathlib
from typing import Any, Callable, Hashable, Iterable, Mapping, Sequence

import numpy as np

from cpad._deps import require
from cpad.types import Observation

from .foxglove_layout import foxglove_layout, layout_path
from .frames import Frame, LidarScan, WorldStatic
from .recording_read import Recording, read_recording

__all__ = ["Recorder", "Recording", "read_recording", "FOXGLOVE_SCHEMAS", "foxglove_layout",
           "layout_path", "schema_of"]

# -- JSON schemas ------------------------------------------------------------------------------
_NUM = {"type": "number"}
_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_DURATION = {"type": "object", "title": "duration",
             "properties": {"sec": {"type": "integer"},
                            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_VEC3 = {"title": "foxglove.Vector3", "type": "object",
         "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_POINT3 = {"title": "foxglove.Point3", "type": "object",
           "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_QUAT = {"title": "foxglove.Quaternion", "type": "object",
         "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
_POSE = {"title": "foxglove.Pose", "type": "object",
         "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"title": "foxglove.Color", "type": "object",
          "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}}


def _obj(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props}


def _arr(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


_CYLINDER = _obj("foxglove.CylinderPrimitive", {
    "pose": _POSE, "size": _VEC3, "bottom_scale": _NUM, "top_scale": _NUM, "color": _COLOR})
_ARROW = _obj("foxglove.ArrowPrimitive", {
    "pose": _POSE, "shaft_length": _NUM, "shaft_diameter": _NUM, "head_length": _NUM,
    "head_diameter": _NUM, "color": _COLOR})
_SPHERE = _obj("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR})
_LINE = _obj("foxglove.LinePrimitive", {
    "type": {"title": "foxglove.LineType", "oneOf": [
        {"title": "LINE_STRIP", "const": 0}, {"title": "LINE_LOOP", "const": 1},
        {"title": "LINE_LIST", "const": 2}]},
    "pose": _POSE, "thickness": _NUM, "scale_invariant": {"type": "boolean"},
    "points": _arr(_POINT3), "color": _COLOR, "colors": _arr(_COLOR),
    "indices": _arr({"type": "integer", "minimum": 0})})
_TEXT = _obj("foxglove.TextPrimitive", {
    "pose": _POSE, "billboard": {"type": "boolean"}, "font_size": _NUM,
    "scale_invariant": {"type": "boolean"}, "color": _COLOR, "text": {"type": "string"}})
_ENTITY = _obj("foxglove.SceneEntity", {
    "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
    "lifetime": _DURATION, "frame_locked": {"type": "boolean"},
    "metadata": _arr(_obj("foxglove.KeyValuePair", {"key": {"type": "string"},
                                                    "value": {"type": "string"}})),
    "arrows": _arr(_ARROW), "cubes": _arr({"type": "object"}), "spheres": _arr(_SPHERE),
    "cylinders": _arr(_CYLINDER), "lines": _arr(_LINE), "triangles": _arr({"type": "object"}),
    "texts": _arr(_TEXT), "models": _arr({"type": "object"})})

FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.SceneUpdate": _obj("foxglove.SceneUpdate", {
        "deletions": _arr(_obj("foxglove.SceneEntityDeletion", {
            "timestamp": _TIME,
            "type": {"title": "foxglove.SceneEntityDeletionType",
                     "oneOf": [{"title": "MATCHING_ID", "const": 0}, {"title": "ALL", "const": 1}]},
            "id": {"type": "string"}})),
        "entities": _arr(_ENTITY)}),
    "foxglove.FrameTransforms": _obj("foxglove.FrameTransforms", {
        "transforms": _arr(_obj("foxglove.FrameTransform", {
            "timestamp": _TIME, "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"}, "translation": _VEC3, "rotation": _QUAT}))}),
    "foxglove.LaserScan": _obj("foxglove.LaserScan", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE,
        "start_angle": _NUM, "end_angle": _NUM, "ranges": _arr(_NUM), "intensities": _arr(_NUM)}),
    "foxglove.Log": _obj("foxglove.Log", {
        "timestamp": _TIME,
        "level": {"title": "foxglove.LogLevel", "oneOf": [
            {"title": "UNKNOWN", "const": 0}, {"title": "DEBUG", "const": 1},
            {"title": "INFO", "const": 2}, {"title": "WARNING", "const": 3},
            {"title": "ERROR", "const": 4}, {"title": "FATAL", "const": 5}]},
        "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0}}),
}

_CPAD_SCHEMAS: dict[str, dict[str, Any]] = {
    "cpad.Frame": {"title": "cpad.Frame", "type": "object", "description":
                   "sim2d.frames.Frame.to_dict(): t [s], step, robots, people, contacts"},
    "cpad.WorldStatic": {"title": "cpad.WorldStatic", "type": "object", "description":
                         "sim2d.frames.WorldStatic.to_dict(): bounds, obstacles, robots"},
    "cpad.Path": _obj("cpad.Path", {"t": _NUM, "robot": {}, "key": {"type": "string"},
                                    "points": _arr(_arr(_NUM))}),
    "cpad.Event": _obj("cpad.Event", {"t": _NUM, "robot": {}, "kind": {"type": "string"}}),
    "cpad.Coordination": {"title": "cpad.Coordination", "type": "object"},
    "cpad.Summary": {"title": "cpad.Summary", "type": "object"},
    "cpad.ObservationBatch": _obj("cpad.ObservationBatch", {
        "t": _NUM, "observations": _arr(_obj("cpad.Observation", {
            "t": _NUM, "position": _arr(_NUM), "size": _NUM, "kind": {"type": "string"},
            "track_id": {"type": ["integer", "null"]},
            "velocity": {"type": ["array", "null"], "items": _NUM}}))}),
}

def schema_of(name: str) -> dict[str, Any]:
    """The JSON schema a recording's channels of schema ``name`` carry."""
    return FOXGLOVE_SCHEMAS.get(name) or _CPAD_SCHEMAS[name]


_STATE_COLORS = {
    "moving": (0.15, 0.45, 0.85), "holding": (0.95, 0.55, 0.05), "stopped": (0.85, 0.1, 0.1),
    "arrived": (0.2, 0.65, 0.25), "idle": (0.5, 0.5, 0.5), "fault": (0.6, 0.0, 0.6),
    "lost": (0.4, 0.4, 0.4), "closed": (0.3, 0.3, 0.3),
}


def _ns(t: float) -> int:
    return max(0, int(round(t * 1e9)))


def _stamp(t: float) -> dict[str, int]:
    ns = _ns(t)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _quat(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw), "w": math.cos(0.5 * yaw)}


def _pose(x: float, y: float, yaw: float = 0.0, z: float = 0.0) -> dict[str, Any]:
    return {"position": {"x": x, "y": y, "z": z}, "orientation": _quat(yaw)}


def _color(rgb: Sequence[float], a: float = 1.0) -> dict[str, float]:
    return {"r": rgb[0], "g": rgb[1], "b": rgb[2], "a": a}


def _line(points: Iterable[Sequence[float]], rgb, *, loop: bool = False, thickness: float = 0.05,
          a: float = 1.0) -> dict[str, Any]:
    return {"type": 1 if loop else 0, "pose": _pose(0.0, 0.0), "thickness": thickness,
            "scale_invariant": False, "points": [{"x": p[0], "y": p[1], "z": 0.0} for p in points],
            "color": _color(rgb, a), "colors": [], "indices": []}


def _entity(t: float, eid: str, **prims) -> dict[str, Any]:
    e = {"timestamp": _stamp(t), "frame_id": "world", "id": eid,
         "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": []}
    for k in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        e[k] = prims.get(k, [])
    return e


def _dumps(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


#: Uncompressed bytes per MCAP chunk: a run cut short (a crash, a full disk) loses at most the
#: chunk being filled (mcap's default of 1 MiB is ~20 s of a small run; 128 KiB is a few s).
CHUNK_BYTES = 128 << 10

class Recorder:
    """Write a run to an MCAP file at ``path``.

    Use :meth:`record` once per step (or every k steps) with the world; it writes the static
    description the first time, each new path, the frame and the scans taken since. The other
    ``write_*`` methods add what the runner knows (events, coordination, observations, the
    summary). ``foxglove=False`` skips the Foxglove visual channels (smaller, faster files);
    ``scene_period`` [s] is the least sim time between two Foxglove scenes (0: every frame;
    the JSON encoding of a 50-robot scene costs several milliseconds). A context manager;
    :meth:`close` is idempotent. With ``sink``, no file: each message goes to
    ``sink(topic, schema name, log time [ns], message)`` (the live Foxglove server) and
    ``path`` is None.
    """

    def __init__(self, path: str | pathlib.Path | None, *, foxglove: bool = True,
                 scene_period: float = 0.1, compression: str = "zstd",
                 sink: Callable[[str, str, int, Any], None] | None = None):
        if isinstance(scene_period, bool) or not isinstance(scene_period, (int, float)) or not (
                math.isfinite(scene_period) and scene_period >= 0):
            raise ValueError(f"scene_period must be a non-negative number [s], got {scene_period!r}")
        self._sink = sink
        self._init_state(foxglove, scene_period)
        if sink is not None:  # the messages go to ``sink`` (a live server), no file
            self.path, self._file, self._w = None, None, None
            return
        require("mcap", "log")
        from mcap.writer import CompressionType, Writer

        if compression not in ("zstd", "lz4", "none"):
            raise ValueError(f"compression must be 'zstd', 'lz4' or 'none', got {compression!r}")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        try:
            import zstandard  # noqa: F401  (mcap needs it for ZSTD chunks)
        except ImportError:
            if comp is CompressionType.ZSTD:
                comp = CompressionType.NONE
        self.path = pathlib.Path(path)
        self._file = open(self.path, "wb")
        self._w = Writer(self._file, compression=comp, chunk_size=CHUNK_BYTES)
        self._w.start(profile="", library="cpad.sim2d")

    def _init_state(self, foxglove: bool, scene_period: float) -> None:
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._foxglove = foxglove
        self._scene_period = float(scene_period)
        self._next_scene = -math.inf
        self._static: WorldStatic | None = None
        self._paths_seen = 0
        self._frames = 0
        self._seq = 0
        self._last_t = 0.0
        self._closed = False
        self._pending_coord: tuple[float, Mapping[str, Any]] | None = None
        self.layout_path: pathlib.Path | None = None  # the Foxglove layout, once closed

    @property
    def topics(self) -> tuple[str, ...]:
        """The topics written so far."""
        return tuple(self._channels)

    # -- low level ----------------------------------------------------------------------
    def _channel(self, topic: str, schema: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(schema)
            if sid is None:
                body = FOXGLOVE_SCHEMAS.get(schema) or _CPAD_SCHEMAS[schema]
                sid = self._w.register_schema(name=schema, encoding="jsonschema", data=_dumps(body))
                self._schemas[schema] = sid
            ch = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = ch
        return ch

    def write(self, topic: str, schema: str, t: float, message: Any) -> None:
        """Write one JSON message on ``topic`` (schema by name, see the module doc) at ``t`` [s]."""
        if self._closed:
            raise RuntimeError(f"recorder {self.path} is closed")
        ns = _ns(t)
        self._seq += 1
        self._last_t = max(self._last_t, t)
        if self._sink is not None:
            self._channels.setdefault(topic, len(self._channels))
            self._sink(topic, schema, ns, message)
            return
        self._w.add_message(channel_id=self._channel(topic, schema), log_time=ns,
                            data=_dumps(message), publish_time=ns, sequence=self._seq)

    # -- what the world gives -------------------------------------------------------------
    def record(self, world) -> None:
        """Write the world's current step: static (first call), new paths, frame, new scans."""
        if self._static is None:
            self.write_static(world.static(), t=world.t)
        log = world.path_log
        for t, robot, key, path in log[self._paths_seen:]:
            self.write_path(t, robot, key, path.points)
        self._paths_seen = len(log)
        if self._pending_coord is not None:
            self._draw_checkpoints(*self._pending_coord)
        self.write_frame(world.snapshot())
        for scan in world.new_scans():
            self.write_scan(scan)

    def write_static(self, static: WorldStatic, *, t: float = 0.0) -> None:
        """The world's static description (write it once, before the first frame)."""
        d = static.to_dict()
        paths = d.pop("paths")
        self._static = WorldStatic(static.bounds, static.obstacles, static.robots, {},
                                   static.obstacle_names)
        self.write("/cpad/static", "cpad.WorldStatic", t, d)
        for key, pts in paths.items():
            robot = key.rsplit("#", 1)[0]
            self.write_path(t, robot, key, pts)
        if self._foxglove:
            ents = [_entity(t, f"obstacle/{i}", lines=[_line(poly, (0.2, 0.2, 0.2), loop=True)])
                    for i, poly in enumerate(static.obstacles)]
            x0, y0, x1, y1 = static.bounds
            ents.append(_entity(t, "bounds", lines=[_line(
                [(x0, y0), (x1, y0), (x1, y1), (x0, y1)], (0.6, 0.6, 0.6), loop=True, thickness=0.02)]))
            self.write("/scene/static", "foxglove.SceneUpdate", t,
                       {"deletions": [], "entities": ents})

    def write_path(self, t: float, robot: Hashable, key: str, points) -> None:
        """A path given to ``robot`` at ``t`` [s], under ``key`` (frames' ``path_key``)."""
        pts = np.asarray(points, dtype=float).tolist()
        if self._static is not None:
            self._static = self._static.with_path(key, pts)
        self.write("/cpad/path", "cpad.Path", t, {"t": t, "robot": robot, "key": key, "points": pts})
        if self._foxglove:
            self.write("/scene/static", "foxglove.SceneUpdate", t, {"deletions": [], "entities": [
                _entity(t, f"path/{robot}", lines=[_line(pts, (0.1, 0.3, 0.8), thickness=0.04,
                                                         a=0.6)])]})

    def write_frame(self, frame: Frame) -> None:
        """The frame on ``/cpad/frame`` (exact); the Foxglove scene and transforms at most
        every ``scene_period`` seconds, positions rounded to the millimetre."""
        t = frame.t
        self.write("/cpad/frame", "cpad.Frame", t, frame.to_dict())
        self._frames += 1
        if not self._foxglove or t < self._next_scene - 1e-9:
            return
        self._next_scene = t + self._scene_period
        infos = self._static.robots if self._static is not None else {}
        cyl, lines, arrows, texts, tfs = [], [], [], [], []
        white, black = _color((1, 1, 1)), _color((0, 0, 0))
        stamp = _stamp(t)
        for r in frame.robots:
            info = infos.get(r.id)
            radius = info.radius if info is not None else 0.5
            rgb = _STATE_COLORS.get(r.state, (0.5, 0.5, 0.5))
            x, y, yaw = round(r.x, 3), round(r.y, 3), round(r.yaw, 4)
            arrows.append({"pose": _pose(x, y, yaw, 0.3), "shaft_length": radius,
                           "shaft_diameter": 0.08, "head_length": 0.25, "head_diameter": 0.2,
                           "color": white})
            texts.append({"pose": _pose(x, y, 0.0, 1.0), "billboard": True, "font_size": 14.0,
                          "scale_invariant": True, "color": black, "text": f"{r.id} {r.state}"})
            if info is not None and info.polygon:
                c, s = math.cos(r.yaw), math.sin(r.yaw)
                pts = [(round(r.x + c * px - s * py, 3), round(r.y + s * px + c * py, 3))
                       for px, py in info.polygon]
                lines.append(_line(pts, rgb, loop=True, thickness=0.06))
            else:
                cyl.append({"pose": _pose(x, y, yaw, 0.15),
                            "size": {"x": 2 * radius, "y": 2 * radius, "z": 0.3},
                            "bottom_scale": 1.0, "top_scale": 1.0, "color": _color(rgb, 0.8)})
            tfs.append({"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": str(r.id),
                        "translation": {"x": x, "y": y, "z": 0.0}, "rotation": _quat(yaw)})
        orange = _color((0.9, 0.16, 0.54), 0.9)
        people = [{"pose": _pose(round(p.x, 3), round(p.y, 3), 0.0, 0.9),
                   "size": {"x": 2 * p.radius, "y": 2 * p.radius, "z": 1.8},
                   "bottom_scale": 1.0, "top_scale": 1.0, "color": orange} for p in frame.people]
        # one entity for all robots and one for all people: each message replaces the last
        self.write("/scene", "foxglove.SceneUpdate", t, {"deletions": [], "entities": [
            _entity(t, "robots", cylinders=cyl, lines=lines, arrows=arrows, texts=texts),
            _entity(t, "people", cylinders=people)]})
        if tfs:
            self.write("/tf", "foxglove.FrameTransforms", t, {"transforms": tfs})

    def write_scan(self, scan: LidarScan) -> None:
        x, y, yaw = scan.pose
        msg = {"timestamp": _stamp(scan.t), "frame_id": "world", "pose": _pose(x, y, yaw),
               "start_angle": float(scan.angles[0]), "end_angle": float(scan.angles[-1]),
               "ranges": scan.ranges.tolist(), "intensities": [],
               # not part of foxglove.LaserScan (ignored by Foxglove), needed to read it back
               "robot": scan.robot, "max_range": scan.max_range, "t": scan.t}
        self.write(f"/scan/{scan.robot}", "foxglove.LaserScan", scan.t, msg)

    # -- what the runner gives ------------------------------------------------------------
    def write_event(self, event: Mapping[str, Any]) -> None:
        """An event dict with at least ``t`` [s], ``robot`` and ``kind`` (the run summary's
        event format); also logged as text on ``/log``."""
        missing = [k for k in ("t", "robot", "kind") if k not in event]
        if missing:
            raise ValueError(f"event {dict(event)!r} lacks {missing}")
        t = float(event["t"])
        self.write("/cpad/events", "cpad.Event", t, dict(event))
        if self._foxglove:
            extra = " ".join(f"{k}={v}" for k, v in event.items() if k not in ("t", "robot", "kind"))
            self.write("/log", "foxglove.Log", t, {
                "timestamp": _stamp(t), "level": 2, "name": str(event["robot"]),
                "message": f"{event['kind']} {extra}".strip(), "file": "", "line": 0})

    def write_observations(self, t: float, observations: Sequence[Observation]) -> None:
        self.write("/observations", "cpad.ObservationBatch", t,
                   {"t": t, "observations": [o.to_dict() for o in observations]})

    def write_coordination(self, coordination: Mapping[str, Any], *, t: float = 0.0) -> None:
        """The coordination as a JSON dict (regions, checkpoints, ...; see :mod:`sim2d.render`
        for the keys it draws). Checkpoints are also drawn on ``/scene/static``."""
        self.write("/cpad/coordination", "cpad.Coordination", t, dict(coordination))
        if self._foxglove:
            # the checkpoints' positions need the paths: draw them once those are known
            self._pending_coord = (t, coordination)
            if self._static is not None and self._static.paths:
                self._draw_checkpoints(t, coordination)

    def _draw_checkpoints(self, t: float, coordination: Mapping[str, Any]) -> None:
        from .render import checkpoint_points

        self._pending_coord = None
        pts = checkpoint_points(coordination, self._static)
        if pts:
            self.write("/scene/static", "foxglove.SceneUpdate", t, {"deletions": [], "entities": [
                _entity(t, "checkpoints", spheres=[
                    {"pose": _pose(x, y, 0.0, 0.1), "size": {"x": 0.35, "y": 0.35, "z": 0.35},
                     "color": _color((0.95, 0.55, 0.05))} for x, y, _ in pts])]})

    def write_summary(self, summary: Mapping[str, Any], *, t: float | None = None) -> None:
        self.write("/cpad/summary", "cpad.Summary", self._last_t if t is None else t, dict(summary))

    def close(self) -> None:
        """Finish the MCAP file (and, with ``foxglove``, write its layout beside it)."""
        if self._closed:
            return
        self._closed = True
        if self._sink is not None:
            return
        try:
            self._w.finish()
        finally:
            self._file.close()
        if self._foxglove and self._static is not None:
            self.layout_path = layout_path(self.path)
            self.layout_path.write_text(json.dumps(
                foxglove_layout(self._static, self._channels), indent=1))

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
