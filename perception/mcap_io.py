"""Observation batches in MCAP: topic ``/observations``, JSON messages, schema
``cpad.ObservationBatch`` (jsonschema) ``{"t": float, "observations": [Observation.to_dict()]}``.

The simulator's recorder uses the same topic and schema, so ``cpad replay`` reads either.
"""

from __future__ import annotations

import json
import os
from typing import Iterable, Iterator

from cpad import Observation
from cpad._deps import require

__all__ = ["TOPIC", "SCHEMA_NAME", "OBSERVATION_BATCH_SCHEMA", "McapObservationWriter",
           "write_observations", "read_observations", "McapSource"]

TOPIC = "/observations"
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
        """Append one batch at time ``t`` [s] (log time = t in ns)."""
        data = json.dumps({"t": float(t), "observations": [o.to_dict() for o in batch]}).encode()
        ns = int(round(float(t) * 1e9))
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


def read_observations(path: str | os.PathLike) -> Iterator[tuple[float, list[Observation]]]:
    """``(t, batch)`` pairs from the ``/observations`` topic of an MCAP file."""
    reader_mod = require("mcap.reader", "log")
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise FileNotFoundError(f"MCAP file not found: {p}")
    with open(p, "rb") as f:
        try:
            for schema, channel, msg in reader_mod.make_reader(f).iter_messages(topics=[TOPIC]):
                d = json.loads(msg.data)
                yield float(d["t"]), [Observation.from_dict(o) for o in d["observations"]]
        except (ValueError, KeyError) as e:
            raise ValueError(f"{p}: not a cpad observation log: {e}") from e
        except Exception as e:  # mcap raises its own error types on a corrupt file
            if type(e).__module__.startswith("mcap"):
                raise ValueError(f"{p}: corrupt MCAP file: {e}") from e
            raise


class McapSource:
    """Observation source (plugin name ``"mcap"``) replaying a recorded log."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = os.fspath(path)
        if not os.path.isfile(self.path):
            raise FileNotFoundError(f"MCAP file not found: {self.path}")
        self._closed = False

    def __iter__(self) -> Iterator[list[Observation]]:
        for _, batch in read_observations(self.path):
            if self._closed:
                return
            yield batch

    def close(self) -> None:
        self._closed = True
