"""The :class:`Transport` protocol — publish/subscribe and request/reply over key expressions —
and the in-process implementation used by default.

Key expressions follow Zenoh's: ``/``-separated chunks, ``*`` matches one chunk, ``**`` any
number of chunks (including none).
"""

from __future__ import annotations

import threading
from typing import Callable, Protocol, runtime_checkable

__all__ = ["Transport", "Subscription", "InProcessTransport", "key_matches"]

Handler = Callable[[str, bytes], None]
Responder = Callable[[str, bytes], bytes]


class Subscription(Protocol):
    def close(self) -> None: ...


@runtime_checkable
class Transport(Protocol):
    def publish(self, key: str, payload: bytes) -> None: ...
    def subscribe(self, key_expr: str, callback: Handler) -> Subscription: ...
    def serve(self, key_expr: str, responder: Responder) -> Subscription: ...
    def request(self, key: str, payload: bytes, *, timeout: float = 1.0) -> bytes: ...
    def close(self) -> None: ...


def key_matches(expr: str, key: str) -> bool:
    """Whether ``key`` matches the key expression ``expr``.

    >>> key_matches("fleet/*/state", "fleet/a1/state"), key_matches("fleet/**", "fleet/a/b")
    (True, True)
    """
    e, k = expr.split("/"), key.split("/")

    def go(i: int, j: int) -> bool:
        if i == len(e):
            return j == len(k)
        if e[i] == "**":
            return any(go(i + 1, jj) for jj in range(j, len(k) + 1))
        if j == len(k):
            return False
        return (e[i] == "*" or e[i] == k[j]) and go(i + 1, j + 1)

    return go(0, 0)


class _Handle:
    def __init__(self, registry: list, item: tuple, lock: threading.Lock):
        self._registry, self._item, self._lock = registry, item, lock

    def close(self) -> None:
        with self._lock:
            if self._item in self._registry:
                self._registry.remove(self._item)


class InProcessTransport:
    """Synchronous delivery inside one process: ``publish`` calls matching subscribers in
    order; ``request`` calls the first matching responder. A subscriber that raises is logged
    and skipped, so one bad handler cannot break the others."""

    def __init__(self) -> None:
        self._subs: list[tuple[str, Handler]] = []
        self._servers: list[tuple[str, Responder]] = []
        self._lock = threading.Lock()
        self._closed = False

    def publish(self, key: str, payload: bytes) -> None:
        with self._lock:
            subs = [cb for ex, cb in self._subs if key_matches(ex, key)]
        for cb in subs:
            try:
                cb(key, payload)
            except Exception:  # noqa: BLE001 - isolate subscribers from each other
                import logging

                logging.getLogger(__name__).exception("subscriber on %s failed", key)

    def subscribe(self, key_expr: str, callback: Handler) -> Subscription:
        item = (key_expr, callback)
        with self._lock:
            self._subs.append(item)
        return _Handle(self._subs, item, self._lock)

    def serve(self, key_expr: str, responder: Responder) -> Subscription:
        item = (key_expr, responder)
        with self._lock:
            self._servers.append(item)
        return _Handle(self._servers, item, self._lock)

    def request(self, key: str, payload: bytes, *, timeout: float = 1.0) -> bytes:
        with self._lock:
            for ex, responder in self._servers:
                if key_matches(ex, key):
                    break
            else:
                raise TimeoutError(f"no responder for {key!r}")
        return responder(key, payload)

    def close(self) -> None:
        with self._lock:
            self._subs.clear()
            self._servers.clear()
            self._closed = True
