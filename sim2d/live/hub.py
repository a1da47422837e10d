"""Where the run's thread and the server's thread meet: the latest documents (static and frame,
encoded once when published), and a bounded queue of an operator's commands that the run's
thread applies between steps (the simulation is single-threaded: nothing else touches it).

The run side calls :meth:`Hub.set_static`, :meth:`Hub.publish` and :meth:`Hub.apply_commands`;
the server side reads :meth:`Hub.latest` and calls :meth:`Hub.submit`, which returns a future.
Memory stays bounded whatever the clients do: one static document, the last
:data:`Hub.KEEP_FRAMES` frames, at most ``max_commands`` commands waiting (more are refused as
busy).
"""

from __future__ import annotations

import collections
import concurrent.futures
import logging
import queue
import threading
from dataclasses import dataclass, field
from typing import Any, Callable

import msgspec

from cpad.errors import Error, InputError

__all__ = ["Hub", "Command", "CommandError", "Busy"]

log = logging.getLogger(__name__)


class CommandError(Error):
    """A command the run refused; ``status`` is the HTTP status the API answers with."""

    def __init__(self, message: str, *, status: int = 409, field: str | None = None):
        super().__init__(message)
        self.status = status
        self.field = field


class Busy(CommandError):
    """Too many commands waiting for the run."""

    def __init__(self, message: str = "too many commands waiting for the run: try again"):
        super().__init__(message, status=503)


@dataclass
class Command:
    kind: str
    args: dict[str, Any] = field(default_factory=dict)
    future: concurrent.futures.Future = field(default_factory=concurrent.futures.Future)


def _refuse(cmd: Command) -> None:
    raise CommandError("the run has ended: it takes no more commands")


class Hub:
    """The latest state of one run (or replay, or fleet) and its operator's command queue."""

    #: frames kept for :meth:`frame`, the last ones (a page and an API client compare the same one)
    KEEP_FRAMES = 64

    def __init__(self, *, max_commands: int = 64):
        self._lock = threading.Lock()
        self._static: dict[str, Any] | None = None
        self._static_json = ""
        self._frame: dict[str, Any] | None = None
        self._frame_json = ""
        self._seq = 0
        self._recent: collections.deque = collections.deque(maxlen=self.KEEP_FRAMES)
        self._commands: queue.Queue[Command] = queue.Queue(maxsize=max_commands)
        self.ended = False          # the run is over: commands are refused
        self.accepts: set[str] = set()   # command kinds the run side applies
        self.outcome: dict[str, Any] | None = None

    # -- the run's side --------------------------------------------------------------------
    def set_static(self, doc: dict[str, Any]) -> None:
        text = msgspec.json.encode(doc).decode()
        with self._lock:
            self._static, self._static_json = doc, text

    def publish(self, doc: dict[str, Any]) -> None:
        """A new frame (its ``seq`` is set here)."""
        with self._lock:
            self._seq += 1
            doc["seq"] = self._seq
        text = msgspec.json.encode(doc).decode()
        with self._lock:
            if self._frame is None or doc["seq"] > self._frame["seq"]:
                self._frame, self._frame_json = doc, text
            self._recent.append(doc)

    def apply_commands(self, apply: Callable[[Command], Any]) -> int:
        """Apply every waiting command with ``apply(cmd)`` (its return value answers it; a
        :class:`CommandError` or :class:`cpad.InputError` refuses it). Returns how many."""
        n = 0
        while True:
            try:
                cmd = self._commands.get_nowait()
            except queue.Empty:
                return n
            n += 1
            if cmd.future.cancelled():
                continue
            try:
                cmd.future.set_result(apply(cmd))
            except (CommandError, InputError) as e:
                cmd.future.set_exception(e)
            except Exception as e:  # noqa: BLE001 - a bad command must not end the run
                log.exception("live: command %s failed", cmd.kind)
                cmd.future.set_exception(CommandError(f"{cmd.kind} failed: {e}", status=500))

    def end(self, outcome: dict[str, Any] | None = None) -> None:
        """The run is over: refuse the commands still waiting and those to come."""
        self.ended = True
        self.outcome = outcome
        self.apply_commands(_refuse)

    # -- the server's side -----------------------------------------------------------------
    def latest(self) -> tuple[dict | None, str, dict | None, str]:
        """(static, its JSON, frame, its JSON): the documents last published."""
        with self._lock:
            return self._static, self._static_json, self._frame, self._frame_json

    def frame(self, seq: int) -> dict[str, Any] | None:
        """The frame numbered ``seq`` if it is one of the last :data:`KEEP_FRAMES`, else None."""
        with self._lock:
            for doc in reversed(self._recent):
                if doc["seq"] == seq:
                    return doc
        return None

    def submit(self, kind: str, **args: Any) -> concurrent.futures.Future:
        """Queue a command for the run's thread; the future holds its answer."""
        if self.ended:
            raise CommandError("the run has ended: it takes no more commands")
        if kind not in self.accepts:
            raise CommandError(f"this {self.source()} takes no {kind!r} commands")
        cmd = Command(kind, args)
        try:
            self._commands.put_nowait(cmd)
        except queue.Full:
            raise Busy() from None
        if self.ended:  # ended while it was queued: nobody will apply it
            cmd.future.cancel()
            raise CommandError("the run has ended: it takes no more commands")
        return cmd.future

    def source(self) -> str:
        st = self._static
        return "run" if st is None else str(st.get("source", "run"))

    def robot_ids(self) -> list:
        st = self._static
        return [] if st is None else [r["id"] for r in st["robots"]]
