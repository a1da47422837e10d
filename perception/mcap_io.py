"""Observation batches in MCAP: topic ``/observations``, JSON messages, schema
``cpad.ObservationBatch`` (jsonschema) ``{"t": float, "observations": [Observation.to_dict()]}``.

The simulator's recorder uses the same topic and schema, so ``cpad replay`` reads either.

Reading is strict, so that a bad log ends in one clear error and never in a traceback, a hang
or unbounded memory: a missing file raises :class:`LogNotFound`; a truncated or corrupt file
(bad magic, records cut short or longer than the file, chunk CRCs that do not match), an
``/observations`` channel of another schema or encoding, or a message that is not a valid
batch (checked with msgspec against the schema above, then as :class:`cpad.Observation`)
raises :class:`LogFormatError` naming the file (and the message's log time). Batches read
before the fault have been yielded already.
"""

from __future__ import annotations

import json
import os
import struct
from typing import Iterable, Iterator

import msgspec

from cpad import Observation
from cpad._deps import require
from cpad._files import check_readable
from cpad.errors import InputError
from cpad.limits import check_range

__all__ = ["TOPIC", "SCHEMA_NAME", "OBSERVATION_BATCH_SCHEMA", "McapObservationWriter",
           "write_observations", "read_observations", "McapSource", "LogFormatError",
           "LogNotFound", "MAX_LOG_TIME"]


class LogFormatError(InputError):
    """An observation log that cannot be read as one: truncated, corrupt, or of another
    schema. The message names the file."""


class LogNotFound(LogFormatError, FileNotFoundError):
    """No observation log at that path (also a FileNotFoundError)."""

TOPIC = "/observations"
MAX_LOG_TIME = 1.8e10   # [s] MCAP log times are unsigned 64-bit nanoseconds (5.8e2 years)
SCHEMA_NAME = "cpad.ObservationBatch"
OBSERVATION_BATCH_SCHEMA = {
    "type": "object",
    "title": SCHEMA_NAME,
    "properties": {
        "t": {"type": "number", "description": "batch time [s]"},
        "observations": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "t": {"type": "number"},
                    "position": {"type": "array", "items": {"type": "number"},
                                 "minItems": 2, "maxItems": 2},
                    "size": {"type": "number"},
                    "kind": {"type": "string"},
                    "track_id": {"type": ["integer", "null"]},
                    "velocity": {"type": ["array", "null"], "items": {"type": "number"}},
                },
                "required": ["t", "position"],
            },
        },
    },
    "required": ["t", "observations"],
}


class McapObservationWriter:
    """Writes observation batches to an MCAP file; use as a context manager.

    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "o.mcap"
    >>> with McapObservationWriter(p) as w:
    ...     w.write(0.1, [Observation(0.1, (1.0, 2.0))])
    >>> [len(b) for _, b in read_observations(p)]
    [1]
    """

    def __init__(self, path: str | os.PathLike) -> None:
        writer_mod = require("mcap.writer", "log")
        self.path = os.fspath(path)
        self._f = open(self.path, "wb")
        self._w = writer_mod.Writer(self._f)
        self._w.start(profile="", library="cpad.perception")
        sid = self._w.register_schema(name=SCHEMA_NAME, encoding="jsonschema",
                                      data=json.dumps(OBSERVATION_BATCH_SCHEMA).encode())
        self._ch = self._w.register_channel(topic=TOPIC, message_encoding="json", schema_id=sid)
        self._seq = 0
        self._closed = False

    def write(self, t: float, batch: Iterable[Observation]) -> None:
        """Append one batch at time ``t`` [s] (log time = t in ns, so 0 <= t <= MAX_LOG_TIME).
        A bad time or a batch item that is not a :class:`cpad.Observation` raises InputError
        and writes nothing: what is recorded so far stays readable."""
        t = check_range(t, f"{self.path}: batch time t [s]", 0.0, MAX_LOG_TIME)
        items = list(batch)
        for i, o in enumerate(items):
            if not isinstance(o, Observation):
                raise InputError(f"{self.path}: batch item {i} must be a cpad.Observation, got "
                                 f"{type(o).__name__}")
        data = json.dumps({"t": t, "observations": [o.to_dict() for o in items]}).encode()
        ns = int(round(t * 1e9))
        self._w.add_message(self._ch, log_time=ns, data=data, publish_time=ns,
                            sequence=self._seq)
        self._seq += 1

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._w.finish()
            self._f.close()

    def __enter__(self) -> "McapObservationWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_observations(path: str | os.PathLike,
                       batches: Iterable[tuple[float, Iterable[Observation]]]) -> int:
    """Write ``(t, batch)`` pairs; returns the number of batches written."""
    n = 0
    with McapObservationWriter(path) as w:
        for t, batch in batches:
            w.write(t, batch)
            n += 1
    return n


class _BatchMsg(msgspec.Struct):
    """The schema above; msgspec builds (and so validates) each cpad.Observation."""

    t: float
    observations: list[Observation]


_BATCH = msgspec.json.Decoder(_BatchMsg)
_MAGIC = b"\x89MCAP0\r\n"   # opens and closes every MCAP file

# What the mcap reader raises on a truncated or corrupt file (its own McapError, and the
# low-level errors of parsing bytes that are not what they claim to be).
# OSError: a seek to a corrupt offset; RuntimeError: lz4's decompression errors.
_CORRUPT = (struct.error, EOFError, IndexError, KeyError, TypeError, ValueError, OverflowError,
            MemoryError, UnicodeDecodeError, OSError, RuntimeError)


def _corrupt_errors() -> tuple[type[BaseException], ...]:
    """_CORRUPT, and zstandard's error class when it is installed (mcap decompresses with it)."""
    try:
        import zstandard
    except ImportError:
        return _CORRUPT
    return (*_CORRUPT, zstandard.ZstdError)


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _decode_batch(path: str, msg) -> tuple[float, list[Observation]]:
    try:
        b = _BATCH.decode(msg.data)
        return float(b.t), b.observations
    except msgspec.DecodeError as e:
        raise LogFormatError(f"{path}: message at log time {msg.log_time} ns on {TOPIC}: not an "
                             f"observation batch: {' '.join(str(e).split())}") from None


def read_observations(path: str | os.PathLike) -> Iterator[tuple[float, list[Observation]]]:
    """``(t, batch)`` pairs from the ``/observations`` topic of an MCAP file (module
    docstring: what a bad file raises)."""
    reader_mod = require("mcap.reader", "log")
    from mcap.exceptions import McapError

    p = os.fspath(path)
    if os.path.exists(p):   # a device or a pipe has no end to seek to
        check_readable(p, "MCAP file", error=LogFormatError)
    try:
        f = open(p, "rb")
    except FileNotFoundError:
        raise LogNotFound(f"{p}: MCAP file not found") from None
    except OSError as e:
        raise LogFormatError(f"{p}: cannot read: {e.strerror or e}") from None
    with f:
        size = os.fstat(f.fileno()).st_size
        f.seek(max(size - len(_MAGIC), 0))
        complete = size >= 2 * len(_MAGIC) and f.read(len(_MAGIC)) == _MAGIC
        f.seek(0)
        # A file without its closing magic was cut short (a recorder that crashed): read it
        # as a stream from the start, so that every batch before the cut is yielded, then
        # say where it ends. No record may be longer than the file holds.
        make = reader_mod.SeekingReader if complete else reader_mod.NonSeekingReader
        n = 0
        try:
            reader = make(f, validate_crcs=True, record_size_limit=max(size, 1))
            for schema, channel, msg in reader.iter_messages(topics=[TOPIC],
                                                             log_time_order=complete):
                if (schema is None or schema.name != SCHEMA_NAME
                        or channel.message_encoding != "json"):
                    got = "no schema" if schema is None else f"schema {schema.name!r}"
                    raise LogFormatError(f"{p}: channel {TOPIC} has {got} in "
                                         f"{channel.message_encoding!r} encoding; expected "
                                         f"{SCHEMA_NAME!r} in 'json'")
                yield _decode_batch(p, msg)
                n += 1
        except LogFormatError:
            raise
        except (McapError, *_corrupt_errors()) as e:
            what = "corrupt" if complete else "truncated or corrupt"
            raise LogFormatError(f"{p}: {what} MCAP file, {n} batch(es) read before the fault "
                                 f"({_one_line(e)})") from None
        if not complete:
            raise LogFormatError(f"{p}: truncated MCAP file: {n} batch(es) read, then it ends "
                                 f"without the closing magic")


class McapSource:
    """Observation source (plugin name ``"mcap"``) replaying a recorded log."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = os.fspath(path)
        if not os.path.isfile(self.path):
            raise LogNotFound(f"{self.path}: MCAP file not found")
        self._closed = False

    def __iter__(self) -> Iterator[list[Observation]]:
        for _, batch in read_observations(self.path):
            if self._closed:
                return
            yield batch

    def close(self) -> None:
        self._closed = True
