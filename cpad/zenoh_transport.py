"""A :class:`~cpad.transport.Transport` over Eclipse Zenoh (PyPI ``eclipse-zenoh`` 1.x).

Publish/subscribe maps to Zenoh ``put`` / subscribers, request/reply to ``get`` / queryables.
Each subscriber and queryable gets its own worker thread fed by Zenoh's FIFO channel, so a
handler may itself block on a request (a vehicle answering its clock by asking the arbiter)
without stalling Zenoh's network threads. A responder that never waits on the network (the
arbiter's) can be served on Zenoh's own thread instead (:meth:`ZenohTransport.serve_inline`):
one thread hand-over less per request, which is most of a request's time on a loaded machine.
A responder of many requests at once (:meth:`ZenohTransport.serve_batch`) is handed every query
waiting each time its thread wakes: under load one wake-up serves many.

:func:`arrival_ns` tells a handler when the message it is handling reached this process (the
Zenoh callback), so a server can count the time its messages waited for their worker.

Configuration goes through :func:`zenoh_config`, which always disables multicast and gossip
scouting (so tests and fleets never find strangers on the LAN) and can add user/password
authentication and an access-control list; see ``docs/fleet.md``.

>>> from cpad.zenoh_transport import zenoh_config
>>> zenoh_config(mode="client", connect=["tcp/127.0.0.1:7447"])["connect"]
{'endpoints': ['tcp/127.0.0.1:7447']}
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time
from typing import Any, Mapping, Sequence

from ._deps import require
from .errors import Error
from .transport import Handler, Responder

__all__ = ["ZenohTransport", "RemoteError", "zenoh_config", "arrival_ns"]

log = logging.getLogger(__name__)

_handling = threading.local()


def arrival_ns() -> int | None:
    """``time.monotonic_ns()`` at which the message now handled on this thread (by a
    subscriber or a responder of :class:`ZenohTransport`) reached this process; None outside
    a handler."""
    return getattr(_handling, "arrival_ns", None)


class RemoteError(Error, RuntimeError):
    """The responder answered with an error (Zenoh ``reply_err``)."""


def zenoh_config(*, mode: str = "peer", listen: Sequence[str] = (), connect: Sequence[str] = (),
                 user: str | None = None, password: str | None = None,
                 dictionary_file: str | os.PathLike | None = None,
                 access_control: Mapping[str, Any] | None = None,
                 tls: Mapping[str, Any] | None = None,
                 extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """A Zenoh configuration as a plain dict (JSON5-compatible).

    Parameters
    ----------
    mode : "router", "peer" or "client"
    listen, connect : endpoints such as ``"tcp/127.0.0.1:7447"``
    user, password : credentials this node presents (``transport.auth.usrpwd``)
    dictionary_file : file of ``user:password`` lines this node accepts; with it, a node
        without valid credentials cannot open a session to this one
    access_control : Zenoh's ``access_control`` section (rules, subjects, policies)
    tls : Zenoh's ``transport.link.tls`` section for ``tls/HOST:PORT`` endpoints, e.g.
        ``{"root_ca_certificate": "ca.pem"}`` on a client, ``{"listen_certificate":
        "server.pem", "listen_private_key": "server.key"}`` on the router (paths are made
        absolute strings); with user/password, TLS encrypts what usrpwd only authenticates
    extra : merged last, at the top level
    """
    if mode not in ("router", "peer", "client"):
        raise ValueError(f"zenoh mode must be router, peer or client, got {mode!r}")
    if password is not None and user is None:
        raise ValueError("a zenoh password needs a user")
    cfg: dict[str, Any] = {
        "mode": mode,
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    if listen:
        cfg["listen"] = {"endpoints": list(listen)}
    if connect:
        cfg["connect"] = {"endpoints": list(connect)}
    if user is not None or dictionary_file is not None:
        usrpwd: dict[str, Any] = {}
        if user is not None:
            usrpwd["user"] = user
            usrpwd["password"] = password or ""
        if dictionary_file is not None:
            usrpwd["dictionary_file"] = os.fspath(dictionary_file)
        cfg["transport"] = {"auth": {"usrpwd": usrpwd}}
    if tls:
        known = {"root_ca_certificate", "listen_private_key", "listen_certificate",
                 "enable_mtls", "connect_private_key", "connect_certificate",
                 "verify_name_on_connect"}
        bad = sorted(set(tls) - known)
        if bad:
            raise ValueError(f"zenoh tls: unknown key {bad[0]!r} (expected one of: "
                             f"{', '.join(sorted(known))})")
        link = {k: (os.fspath(os.path.abspath(v)) if isinstance(v, (str, os.PathLike)) else v)
                for k, v in tls.items()}
        cfg.setdefault("transport", {})["link"] = {"tls": link}
    if access_control is not None:
        cfg["access_control"] = dict(access_control)
    if extra:
        cfg.update(extra)
    return cfg


class _Worker:
    """Runs ``fn`` on one thread for each item a Zenoh callback hands over.

    Zenoh calls ``put`` on its own threads; ``put`` only enqueues, so a slow or blocking
    handler never stalls Zenoh, and items of one subscription stay in order.
    """

    _STOP = object()

    def __init__(self, fn, name: str):
        self._fn = fn
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._closed = threading.Event()
        self.entity: Any = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def put(self, item: Any) -> None:
        if not self._closed.is_set():
            self._queue.put((time.monotonic_ns(), item))

    def _run(self) -> None:
        while True:
            entry = self._queue.get()
            if entry is self._STOP:
                return
            _handling.arrival_ns = entry[0]
            try:
                self._fn(entry[1])
            except Exception:  # noqa: BLE001 - one bad message must not stop the worker
                log.exception("zenoh handler %s failed", self._thread.name)
            finally:
                _handling.arrival_ns = None

    def close(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        try:
            if self.entity is not None:
                self.entity.undeclare()
        except Exception:  # noqa: BLE001 - already gone with its session
            pass
        self._queue.put(self._STOP)
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)


class _Batcher(_Worker):
    """Answers the queries a Zenoh callback hands over in batches on one thread: each time
    it wakes it takes every query waiting, calls ``fn([(key, payload, arrival_ns), ...])``
    once and sends the replies it returns (None: no reply). Under load the batches grow, so
    one wake-up and one call of ``fn`` serve many queries. (A :class:`_Worker` but for how
    its thread takes the queue.)"""

    def __init__(self, fn, reply_key: str | None, name: str):
        self._reply_key = reply_key
        self.batches = 0
        self.served = 0
        super().__init__(fn, name)

    def _run(self) -> None:
        q = self._queue
        while True:
            batch = [q.get()]
            while True:
                try:
                    batch.append(q.get_nowait())
                except queue.Empty:
                    break
            stop = any(e is self._STOP for e in batch)
            batch = [e for e in batch if e is not self._STOP]
            if batch:
                self._serve(batch)
            if stop:
                return

    def _serve(self, batch: list) -> None:
        items = []
        for arrived, query in batch:
            data = query.payload.to_bytes() if query.payload is not None else b""
            items.append((str(query.key_expr), data, arrived))
        try:
            outs = self._fn(items)
        except Exception as e:  # noqa: BLE001 - the queriers get the error, we go on
            log.exception("zenoh batch responder failed")
            outs = [e] * len(batch)
        self.batches += 1
        self.served += len(batch)
        for (_, query), out in zip(batch, outs):
            try:
                with query:   # dropping the query tells the querier no more replies follow
                    if isinstance(out, Exception):
                        query.reply_err(f"{type(out).__name__}: {out}".encode())
                    elif out is not None:
                        query.reply(self._reply_key or query.key_expr, bytes(out))
            except Exception:  # noqa: BLE001 - a querier gone meanwhile
                log.debug("reply on %s not sent", query.key_expr, exc_info=True)


class _Declared:
    """A queryable served inline: closing it undeclares it."""

    def __init__(self, entity: Any):
        self.entity = entity
        self._closed = False

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self.entity.undeclare()
            except Exception:  # noqa: BLE001 - already gone with its session
                pass


class ZenohTransport:
    """The :class:`~cpad.transport.Transport` protocol over one Zenoh session.

    Parameters
    ----------
    config : a dict from :func:`zenoh_config`, a JSON5 string, a ``zenoh.Config``, or None
        (a peer with scouting off and no endpoints: only useful inside one process)

    Examples
    --------
    A router and a client on loopback (ports must be free)::

        hub = ZenohTransport(zenoh_config(mode="router", listen=["tcp/127.0.0.1:7447"]))
        cli = ZenohTransport(zenoh_config(mode="client", connect=["tcp/127.0.0.1:7447"]))
        hub.serve("demo/echo", lambda key, data: data)
        cli.request("demo/echo", b"hi")   # b'hi'
    """

    def __init__(self, config: Any = None):
        zenoh = require("zenoh", "dist")
        self._zenoh = zenoh
        if config is None:
            config = zenoh_config()
        if isinstance(config, Mapping):
            config = zenoh.Config.from_json5(json.dumps(config))
        elif isinstance(config, str):
            config = zenoh.Config.from_json5(config)
        self.session = zenoh.open(config)
        self._workers: list[Any] = []     # _Worker, _Declared
        self._publishers: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._closed = False

    # -- Transport -------------------------------------------------------------------------
    def publish(self, key: str, payload: bytes) -> None:
        self._check_open()
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self.session.declare_publisher(key)
                self._publishers[key] = pub
        pub.put(bytes(payload))

    def subscribe(self, key_expr: str, callback: Handler) -> _Worker:
        self._check_open()

        def on_sample(sample: Any) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        w = _Worker(on_sample, f"zenoh-sub[{key_expr}]")
        w.entity = self.session.declare_subscriber(key_expr, w.put)
        return self._add(w)

    def serve(self, key_expr: str, responder: Responder) -> _Worker:
        return self._serve(key_expr, responder, inline=False)

    def serve_inline(self, key_expr: str, responder: Responder) -> Any:
        """Like :meth:`serve`, but ``responder`` runs on Zenoh's thread as each query arrives:
        for responders that never block on a request of their own (they would stall Zenoh's
        network thread) and return quickly. Queries may then be answered concurrently from
        Zenoh's threads: the responder must be thread-safe."""
        return self._serve(key_expr, responder, inline=True)

    def serve_batch(self, key_expr: str, responder: Any) -> _Batcher:
        """Like :meth:`serve`, for a responder of many queries at once: ``responder(items)``
        gets the queries waiting, ``(key, payload, arrival_ns)`` each, and returns one reply
        (bytes, or None for none) per item, in order (see :class:`_Batcher`)."""
        self._check_open()
        b = _Batcher(responder, key_expr if "*" not in key_expr else None,
                     f"zenoh-batch[{key_expr}]")
        b.entity = self.session.declare_queryable(key_expr, b.put)
        return self._add(b)

    def _serve(self, key_expr: str, responder: Responder, *, inline: bool) -> Any:
        self._check_open()
        # Reply under the served key when it is a plain key, so that a wildcard query
        # (request_all) tells the replies apart.
        reply_key = key_expr if "*" not in key_expr else None

        def on_query(query: Any) -> None:
            with query:  # dropping the query tells the querier no more replies follow
                key = str(query.key_expr)
                data = query.payload.to_bytes() if query.payload is not None else b""
                try:
                    out = responder(key, data)
                except Exception as e:  # noqa: BLE001 - the querier gets the error, we go on
                    log.warning("responder on %s failed: %s", key, e)
                    query.reply_err(f"{type(e).__name__}: {e}".encode())
                    return
                if out is not None:
                    query.reply(reply_key or query.key_expr, bytes(out))

        if inline:
            def now(query: Any) -> None:
                _handling.arrival_ns = time.monotonic_ns()
                try:
                    on_query(query)
                except Exception:  # noqa: BLE001 - never raise into Zenoh's thread
                    log.exception("zenoh responder on %s failed", key_expr)
                finally:
                    _handling.arrival_ns = None

            return self._add(_Declared(self.session.declare_queryable(key_expr, now)))
        w = _Worker(on_query, f"zenoh-serve[{key_expr}]")
        w.entity = self.session.declare_queryable(key_expr, w.put)
        return self._add(w)

    def request(self, key: str, payload: bytes, *, timeout: float = 1.0) -> bytes:
        """The first reply to a query on ``key``.

        Raises
        ------
        TimeoutError : no reply within ``timeout`` [s] (also: nobody serves ``key``)
        RemoteError : the responder answered with an error
        """
        self._check_open()
        err = None
        for reply in self.session.get(key, payload=bytes(payload), timeout=float(timeout)):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            err = reply.err.payload.to_bytes().decode(errors="replace")
        if err is not None:
            raise RemoteError(f"{key}: {err}")
        raise TimeoutError(f"no reply on {key!r} within {timeout} s")

    def declare_alive(self, key: str) -> Any:
        """A Zenoh liveliness token on ``key``: :meth:`alive` sees it on every session until
        it is closed or this session ends (a killed process's token goes with its session)."""
        self._check_open()
        return self._add(_Declared(self.session.liveliness().declare_token(key)))

    def alive(self, key_expr: str, *, timeout: float = 0.5) -> list[str]:
        """The keys of the liveliness tokens alive on ``key_expr``."""
        self._check_open()
        return [str(r.ok.key_expr) for r in
                self.session.liveliness().get(key_expr, timeout=float(timeout))
                if r.ok is not None]

    def request_all(self, key_expr: str, payload: bytes, *,
                    timeout: float = 1.0) -> list[tuple[str, bytes]]:
        """Every successful reply to one query on ``key_expr`` (which may match many
        responders), as ``(key, payload)`` pairs; errors are logged and skipped."""
        self._check_open()
        zenoh = self._zenoh
        out = []
        replies = self.session.get(key_expr, payload=bytes(payload), timeout=float(timeout),
                                   consolidation=zenoh.ConsolidationMode.NONE)
        for reply in replies:
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
            else:
                log.warning("error reply on %s: %s", key_expr,
                            reply.err.payload.to_bytes().decode(errors="replace"))
        return out

    def close(self) -> None:
        """Undeclare everything and close the session; safe to call twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            workers, self._workers = self._workers, []
            pubs, self._publishers = list(self._publishers.values()), {}
        for w in workers:
            w.close()
        for p in pubs:
            try:
                p.undeclare()
            except Exception:  # noqa: BLE001
                pass
        try:
            self.session.close()
        except Exception:  # noqa: BLE001 - closing a dead session is not an error here
            pass

    def __enter__(self) -> "ZenohTransport":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- helpers ---------------------------------------------------------------------------
    def _add(self, w: Any) -> Any:
        with self._lock:
            self._workers.append(w)
        return w

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("the zenoh transport is closed")

