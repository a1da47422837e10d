"""A scenario run with the live view, in a background thread, for the live-view tests."""

from __future__ import annotations

import math
import threading
import time

import pytest

pytest.importorskip("fastapi", reason="the live view needs pip install 'cpad[live]'")
pytest.importorskip("uvicorn", reason="the live view needs pip install 'cpad[live]'")


class LiveHarness:
    """``scenario`` run at ``factor`` times wall time with a :class:`LiveRun` (and a server on
    127.0.0.1 with ``serve``); :meth:`finish` joins it and returns the outcome."""

    def __init__(self, scenario: str = "examples/four_way.toml", *, factor: float = 3.0,
                 serve: bool = False, sinks=(), setup=None):
        from sim2d.live.hub import Hub
        from sim2d.live.server import LiveRun, LiveServer
        from sim2d.runner import run_scenario

        from sim2d.live.api import make_app

        self.hub = Hub()
        self.token = "test-token-123"
        self.server = LiveServer(self.hub, port=0, token=self.token).start() if serve else None
        self.app = self.server.app if serve else make_app(self.hub, token=self.token)
        self.live = None
        self.outcome = None
        self.error = None
        ready = threading.Event()

        from sim2d.scenario import load_scenario

        scn = load_scenario(scenario)

        def _setup(run):   # a Run, or for a lifelong scenario a LifelongRun
            if setup is not None:
                setup(run.run if scn.lifelong else run)
            self.live = LiveRun(self.hub, run.run if scn.lifelong else run,
                                realtime_factor=factor, sinks=sinks,
                                tasks=run if scn.lifelong else None)
            ready.set()

        def _go():
            try:
                if scn.lifelong:
                    from sim2d.lifelong import run_lifelong

                    out = run_lifelong(scn, setup=_setup, observe=lambda lr: self.live(lr.run))
                else:
                    out = run_scenario(scn, setup=_setup, observe=lambda run: self.live(run))
                self.outcome = out.outcome
                self.live.finish(out.outcome.to_dict())
            except BaseException as e:  # noqa: BLE001 - reported by finish()
                self.error = e
                ready.set()

        self.thread = threading.Thread(target=_go, daemon=True)
        self.thread.start()
        assert ready.wait(60), "the run did not start"
        if self.error is not None:
            raise self.error

    def finish(self, timeout: float = 60.0):
        """Let the run go on as fast as it can to its end; its outcome."""
        if self.live is not None:
            self.live.factor = math.inf
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "the run did not end"
        if self.error is not None:
            raise self.error
        if self.server is not None:
            self.server.stop()
        return self.outcome


LIFELONG = """format = 1
name = "live_tasks"
seed = 0
dt = 0.05
deadlock_timeout = 30.0

[world]
bounds = [0.0, 0.0, 20.0, 14.0]
obstacles = [{polygon = [[8, 5], [12, 5], [12, 9], [8, 9]], name = "block"}]

[dispatch]
horizon = 120.0

[[tasks]]               # a lifelong run needs one; the tests post theirs
id = "later"
errands = [[3.0, 7.0]]
release = 110.0

[[robots]]
id = "r1"
start = [2.0, 2.0]
radius = 0.4
speed = 1.5
vehicle = {kind = "diff"}

[[robots]]
id = "r2"
start = [2.0, 12.0]
radius = 0.4
speed = 1.5
vehicle = {kind = "diff"}
"""


def wait_until(pred, timeout: float = 10.0, what: str = "condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


async def asgi_request(app, method: str, path: str, *, headers=(), body: bytes = b"",
                       query: bytes = b"") -> tuple[int, dict, bytes]:
    """One request straight into the ASGI ``app`` (no client library: a burst of thousands in a
    few seconds): (status, headers, body)."""
    import asyncio

    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1",
             "method": method, "scheme": "http", "path": path, "raw_path": path.encode(),
             "query_string": query, "root_path": "", "client": ("127.0.0.1", 50000),
             "server": ("127.0.0.1", 80),
             "headers": [(b"host", b"127.0.0.1"), (b"content-length", str(len(body)).encode()),
                         *((k.lower().encode(), v.encode()) for k, v in headers)]}
    sent = False

    async def receive():
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        await asyncio.sleep(3600)       # the client does not go away

    out: dict = {"body": b""}

    async def send(msg):
        if msg["type"] == "http.response.start":
            out["status"] = msg["status"]
            out["headers"] = {k.decode(): v.decode() for k, v in msg["headers"]}
        elif msg["type"] == "http.response.body":
            out["body"] += msg.get("body", b"")

    await app(scope, receive, send)
    return out["status"], out["headers"], out["body"]
