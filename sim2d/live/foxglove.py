"""A run on Foxglove's live WebSocket protocol (``foxglove.websocket.v1``), with the
``foxglove-sdk`` package: the same topics, schemas and messages as a recording (the messages are
made by :class:`sim2d.recording.Recorder` itself, writing to the server instead of a file), so
the layout a recording carries (:func:`sim2d.foxglove_layout.foxglove_layout`) shows the live
run too. In Foxglove: Open connection, Foxglove WebSocket, ``ws://127.0.0.1:PORT``.

What is written once (the world, the paths, the coordination, the static scene) is sent again
to each client that subscribes later, so a client that connects mid-run sees the whole map.
"""

from __future__ import annotations

import json
import logging
import threading
from typing import Any

from cpad._deps import require

__all__ = ["FoxgloveLive", "LATCHED_TOPICS"]

log = logging.getLogger(__name__)

#: topics whose messages describe what does not move: kept, and sent again on a subscription
LATCHED_TOPICS = ("/cpad/static", "/cpad/coordination", "/cpad/path", "/scene/static")


def _key(topic: str, message: Any) -> Any:
    if topic == "/cpad/path":
        return message.get("key")
    if topic == "/scene/static":
        return tuple(e.get("id") for e in message.get("entities", ()))
    return None


class FoxgloveLive:
    """A Foxglove WebSocket server on ``host:port`` (0: a free port, see :attr:`port`) fed by a
    run: :meth:`attach` once with the run, then the :meth:`sink` after each publication."""

    def __init__(self, *, host: str = "127.0.0.1", port: int = 0, scene_period: float = 0.1):
        require("foxglove", "live")
        import foxglove

        from ..recording import Recorder

        self._fg = foxglove
        self._ctx = foxglove.Context()
        self._lock = threading.Lock()
        self._channels: dict[str, Any] = {}
        self._latched: dict[tuple[str, Any], tuple[bytes, int]] = {}
        self._resend: set[str] = set()
        self.server = foxglove.start_server(name="cpad", host=host, port=port,
                                            context=self._ctx, server_listener=self)
        self.port = self.server.port
        self.recorder = Recorder(None, foxglove=True, scene_period=scene_period, sink=self._write)
        self._events = 0
        self._run = None
        self._wake = threading.Event()
        self._resender = threading.Thread(target=self._resend_loop, name="cpad-foxglove",
                                          daemon=True)
        self._resender.start()

    # -- foxglove's server listener (called from its own threads) -----------------------------
    def on_subscribe(self, client, channel) -> None:
        if channel.topic in LATCHED_TOPICS:
            with self._lock:
                self._resend.add(channel.topic)
            self._wake.set()

    def _resend_loop(self) -> None:
        """Send the latched messages of the topics just subscribed to (in this thread, not in
        the server's callback)."""
        while self.server is not None:
            self._wake.wait(0.5)
            self._wake.clear()
            with self._lock:
                again, self._resend = self._resend, set()
                latched = [(t, d, ns) for (t, _), (d, ns) in self._latched.items() if t in again]
                channels = dict(self._channels)
            for topic, data, ns in latched:
                channels[topic].log(data, log_time=ns)

    def on_unsubscribe(self, client, channel) -> None:
        return None

    # -- the recorder's sink -----------------------------------------------------------------
    def _channel(self, topic: str, schema: str):
        ch = self._channels.get(topic)
        if ch is None:
            from ..recording import schema_of

            ch = self._fg.Channel(topic, message_encoding="json", context=self._ctx,
                                  schema=self._fg.Schema(name=schema, encoding="jsonschema",
                                                         data=json.dumps(schema_of(schema)).encode()))
            with self._lock:
                self._channels[topic] = ch
        return ch

    def _write(self, topic: str, schema: str, ns: int, message: Any) -> None:
        data = json.dumps(message, separators=(",", ":")).encode()
        if topic in LATCHED_TOPICS:
            with self._lock:
                self._latched[(topic, _key(topic, message))] = (data, ns)
        self._channel(topic, schema).log(data, log_time=ns)

    @property
    def topics(self) -> tuple[str, ...]:
        """The topics advertised so far."""
        return tuple(self._channels)

    # -- the run's side ----------------------------------------------------------------------
    def attach(self, run) -> None:
        """Start on ``run``: its coordination (as ``cpad run --record`` writes it) and world."""
        self._run = run
        cd = run.coord.to_dict()
        cd["paths"] = {r: p.to_list() for r, p in run.coord.paths.items()}
        self.recorder.write_coordination(cd)
        self.recorder.record(run.world)

    def sink(self):
        """The callable :class:`sim2d.live.server.LiveRun` calls after each publication."""
        return self.publish

    def publish(self, run) -> None:
        """The world now and the events since the last call."""
        self.recorder.record(run.world)
        events = run.arbiter.events
        for e in events[self._events:]:
            self.recorder.write_event(e.to_dict())
        self._events = len(events)

    def finish(self, summary: dict | None = None) -> None:
        if summary is not None:
            self.recorder.write_summary({k: v for k, v in summary.items() if k != "events"})

    def layout(self) -> dict:
        """The Foxglove layout of this run's topics (the one a recording carries)."""
        from ..foxglove_layout import foxglove_layout

        return foxglove_layout(self._run.world.static(), self.topics)

    def stop(self) -> None:
        """Stop serving (idempotent)."""
        srv, self.server = self.server, None
        if srv is not None:
            self._wake.set()
            srv.stop()
            self._resender.join(timeout=2.0)
