"""Reading back a recording of :class:`sim2d.recording.Recorder` (``cpad replay``): the
:class:`Recording` value and :func:`read_recording`, which also recovers a recording cut short
(a crash, a full disk) up to the cut. The topics and schemas are in :mod:`sim2d.recording`."""

from __future__ import annotations

import json
import math
import pathlib
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cpad._deps import require
from cpad._files import check_readable
from cpad.errors import InputError
from cpad.types import Observation

from .frames import Frame, LidarScan, WorldStatic

__all__ = ["Recording", "read_recording"]

#: Opens and closes every complete MCAP file.
_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class Recording:
    """A run read back by :func:`read_recording`."""

    static: WorldStatic | None
    frames: list[Frame]
    coordination: dict[str, Any] | None = None
    summary: dict[str, Any] | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    observations: list[tuple[float, list[Observation]]] = field(default_factory=list)
    scans: list[LidarScan] = field(default_factory=list)
    paths: list[dict[str, Any]] = field(default_factory=list)
    #: the file's size [bytes] when it was cut short (no closing magic: a crash, a full disk):
    #: what it holds up to the cut was read; None for a complete file
    truncated_at: int | None = None

    @property
    def duration(self) -> float:
        return self.frames[-1].t if self.frames else 0.0


class _Bounded:
    """A file that refuses a read running past its end: a corrupt record length (a flipped
    bit in a chunk header) is an error at once, not a huge allocation (mcap reads a record
    by its declared length). Not an ``io.RawIOBase``: mcap would put a buffer in front."""

    def __init__(self, f, size: int):
        self._f, self._size = f, size

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._f.tell()

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._f.seek(offset, whence)

    def read(self, n: int = -1) -> bytes:
        if n is not None and n > self._size - self._f.tell():
            raise EOFError(f"a record of {n} bytes runs past the end of the file")
        return self._f.read(n)


def _why(e: Exception) -> str:
    """One line for what broke in a file: an end of file met early (mcap's EndOfFile, a seek
    past the end) reads "truncated or empty"."""
    if isinstance(e, FileNotFoundError):
        return "no such file"
    if type(e).__name__ == "EndOfFile" or isinstance(e, EOFError) or (
            isinstance(e, OSError) and e.errno == 22):
        return "truncated or empty file"
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def read_recording(path: str | pathlib.Path, *, scans: bool = True) -> Recording:
    """Read a file written by :class:`Recorder`. A file that is not MCAP, or lacks the
    ``/cpad/frame`` channel, raises :class:`cpad.InputError` (a ``ValueError``) naming it.

    A recording cut short (it opens as MCAP but lacks the closing magic: the recorder crashed
    or the disk filled) is read as a stream up to the cut: every chunk written before it
    comes back, and :attr:`Recording.truncated_at` says where the file ends."""
    require("mcap", "log")
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, make_reader

    path = pathlib.Path(path)
    frames: list[Frame] = []
    rec = Recording(None, frames)
    static_d: dict[str, Any] | None = None
    paths: dict[str, Any] = {}
    events: list[tuple[int, dict]] = []
    read_errors = (McapError, OSError, EOFError, MemoryError, ArithmeticError, KeyError,
                   IndexError, TypeError, AttributeError, struct.error, ValueError,
                   *_decompression_errors())
    if path.exists():   # a device or a pipe has no end to seek to
        check_readable(path, "cpad recording")
    try:
        with open(path, "rb") as raw:
            size = path.stat().st_size
            head = raw.read(len(_MAGIC))
            raw.seek(max(size - len(_MAGIC), 0))
            cut = head == _MAGIC and (size < 2 * len(_MAGIC) or raw.read() != _MAGIC)
            fault: Exception | None = None    # what stopped the reading of a cut file
            raw.seek(0)
            topics = ["/cpad/static", "/cpad/path", "/cpad/frame", "/cpad/events",
                      "/cpad/coordination", "/cpad/summary", "/observations"]
            if cut:   # file order, no summary to look in; no record longer than the file
                reader = NonSeekingReader(raw, validate_crcs=True, record_size_limit=max(size, 1))
                messages = reader.iter_messages(topics=None if scans else topics,
                                                log_time_order=False)
            else:
                reader = make_reader(_Bounded(raw, size))
                if scans:
                    topics += [c.topic for c in reader.get_summary().channels.values()
                               if c.topic.startswith("/scan/")] if reader.get_summary() else []
                messages = reader.iter_messages(topics=topics)
            while True:
                try:
                    _, channel, msg = next(messages)
                except StopIteration:
                    break
                except read_errors as e:
                    if not cut:
                        raise
                    fault = e
                    break     # the cut: what came before it is kept
                d = json.loads(msg.data)
                topic = channel.topic
                if topic == "/cpad/frame":
                    frames.append(Frame.from_dict(d))
                elif topic == "/cpad/path":
                    paths[d["key"]] = d["points"]
                    rec.paths.append(d)
                elif topic == "/cpad/events":
                    events.append((msg.sequence, d))
                elif topic == "/observations":
                    rec.observations.append(
                        (float(d["t"]), [Observation.from_dict(o) for o in d["observations"]]))
                elif topic == "/cpad/static":
                    static_d = d
                elif topic == "/cpad/coordination":
                    rec.coordination = d
                elif topic == "/cpad/summary":
                    rec.summary = d
                elif scans and topic.startswith("/scan/"):
                    rec.scans.append(_scan(topic, d))
    except (*read_errors, json.JSONDecodeError) as e:
        raise InputError(f"{path}: not a readable cpad recording: {_why(e)}") from None
    if cut:
        rec.truncated_at = size
    if static_d is None and not frames:
        if cut:   # what stopped the reading, unless it was the end of the file
            why = "" if fault is None or _why(fault) == _why(EOFError()) else f" ({_why(fault)})"
            raise InputError(f"{path}: truncated at byte {size}, before the first chunk of the "
                             f"recording was complete: nothing to replay{why}")
        raise InputError(f"{path}: no /cpad/frame or /cpad/static channel: not a cpad recording")
    if static_d is not None:
        static_d = dict(static_d)
        static_d["paths"] = paths
        rec.static = WorldStatic.from_dict(static_d)
    rec.events = [d for _, d in sorted(events, key=lambda e: e[0])]
    frames.sort(key=lambda fr: fr.step)
    return rec


def _scan(topic: str, d: dict[str, Any]) -> LidarScan:
    """A ``/scan/<robot>`` message (foxglove.LaserScan) as the world's scan."""
    n = len(d["ranges"])
    ang = np.linspace(d["start_angle"], d["end_angle"], n) if n > 1 else np.array(
        [d["start_angle"]])
    p = d["pose"]
    yaw = 2.0 * math.atan2(p["orientation"]["z"], p["orientation"]["w"])
    return LidarScan.from_dict({
        "robot": d.get("robot", topic[len("/scan/"):]), "t": d.get("t", 0.0),
        "pose": [p["position"]["x"], p["position"]["y"], yaw], "angles": ang,
        "ranges": d["ranges"], "max_range": d.get("max_range", math.inf)})


def _decompression_errors() -> tuple[type[BaseException], ...]:
    """The decompressors' own errors on a corrupt chunk (zstandard's, lz4's RuntimeError)."""
    out: list[type[BaseException]] = [RuntimeError]
    try:
        import zstandard
        out.append(zstandard.ZstdError)
    except ImportError:
        pass
    return tuple(out)
