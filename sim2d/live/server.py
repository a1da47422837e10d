"""Serving the live view: :class:`LiveServer` (uvicorn in a background thread, on loopback
unless told otherwise, with the operator's token), and :class:`LiveRun`, the per-step observer
(:func:`sim2d.runner.run_scenario`'s ``observe``) that paces a run to wall time, applies the
operator's commands between steps and publishes what the page shows.

>>> from sim2d.live.server import serve_scenario            # doctest: +SKIP
>>> serve_scenario("examples/four_way.toml", port=8000)     # doctest: +SKIP
live view: http://127.0.0.1:8000/#token=...
"""

from __future__ import annotations

import logging
import math
import os
import pathlib
import secrets
import threading
import time
from typing import Any, Callable

from cpad._deps import require
from cpad.errors import InputError

from .hub import CommandError, Hub
from .state import RunView

__all__ = ["LiveServer", "LiveRun", "serve_run", "serve_replay", "wait_serving", "read_token", "live_options", "LOOPBACK"]

log = logging.getLogger(__name__)

LOOPBACK = ("127.0.0.1", "localhost", "::1")


def read_token(path: str | pathlib.Path | None) -> str:
    """The operator's token: read from ``path`` (one line), or, where ``path`` does not exist
    yet, a new one written there (readable by its owner only); a new one when ``path`` is
    None."""
    if path is None:
        return secrets.token_urlsafe(18)
    p = pathlib.Path(path)
    if not p.exists():
        tok = secrets.token_urlsafe(18)
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(tok + "\n")
        return tok
    text = p.read_text().strip()
    if len(text) < 8 or any(c.isspace() for c in text):
        raise InputError(f"{p}: a token is one word of at least 8 characters")
    return text


class LiveServer:
    """The page, the API and the WebSocket over ``hub``, served by uvicorn in a daemon thread.

    ``port`` 0 picks a free one (:attr:`port` tells which, once started). A ``host`` other than
    loopback serves everything behind the token (reads too).
    """

    def __init__(self, hub: Hub, *, host: str = "127.0.0.1", port: int = 0,
                 token: str | None = None, rate: float = 20.0):
        require("uvicorn", "live")
        import uvicorn

        from .api import make_app

        self.hub = hub
        self.host = host
        self.token = token or read_token(None)
        self.app = make_app(hub, token=self.token, open_reads=host in LOOPBACK, rate=rate)
        config = uvicorn.Config(self.app, host=host, port=port, log_level="warning",
                                access_log=False, lifespan="off", ws_ping_interval=10.0,
                                limit_concurrency=256,   # more at once: 503, memory bounded
                                timeout_graceful_shutdown=1)
        self._server = uvicorn.Server(config)
        self._thread: threading.Thread | None = None
        self.port = port

    def start(self, timeout: float = 10.0) -> "LiveServer":
        self._thread = threading.Thread(target=self._server.run, name="cpad-live", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise OSError(f"live view: could not serve on {self.host}:{self.port} "
                              "(port in use?)")
            time.sleep(0.01)
        self.port = self._server.servers[0].sockets[0].getsockname()[1]
        return self

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def stop(self) -> None:
        """Stop serving (idempotent)."""
        if self._thread is not None and not self.app.state.closing:
            self.app.state.closing = True
            time.sleep(0.2)        # the WebSocket loops see it and close their connections
        self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def __enter__(self) -> "LiveServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class LiveRun:
    """The observer of a :class:`sim2d.runner.Run` for the live view (called between steps).

    It applies the operator's commands queued in ``hub`` (pause, resume, stop, tasks where the
    run takes them), keeps sim time at ``realtime_factor`` times wall time (inf: as fast as it
    goes), and publishes a frame at most ``rate`` times a wall second (and the static
    document again whenever the layout changes). ``sinks`` are called with the run after each
    publication (the Foxglove server). ``tasks``: what takes tasks (a
    :class:`sim2d.lifelong.LifelongRun`: ``submit_task(dict)``, ``task_table()``), if anything. An operator's pause is no deadlock: while a robot is
    paused the run's deadlock clock does not run.
    """

    def __init__(self, hub: Hub, run, *, realtime_factor: float = 1.0, rate: float = 20.0,
                 sinks: tuple[Callable[[Any], None], ...] = (), tasks: Any = None):
        if not (realtime_factor > 0):
            raise InputError(f"realtime_factor must be > 0 (inf: as fast as it goes), got "
                             f"{realtime_factor!r}")
        self.hub, self.run = hub, run
        self.tasks = tasks
        self.view = RunView(run, tasks=tasks)
        self.factor = float(realtime_factor)
        self.period = 1.0 / rate
        self.sinks = sinks
        self.applied = 0
        hub.accepts = set(self.view.controls())
        self._ids = {str(r): r for r in self.view.ids}
        self._wall0: float | None = None
        self._sim0 = 0.0
        self._last_pub = -math.inf
        self.publish()

    def publish(self) -> None:
        st = self.view.static()
        if st is not None:
            self.hub.set_static(st)
        self.hub.publish(self.view.frame(0))
        self._last_pub = time.perf_counter()
        for sink in self.sinks:
            sink(self.run)

    def __call__(self, run) -> None:
        self.applied += self.hub.apply_commands(self._apply)
        if run.arbiter.paused:
            run.last_progress_t = run.t   # an operator's pause is no deadlock
        now = time.perf_counter()
        if self._wall0 is None:
            self._wall0, self._sim0 = now, run.t
        if math.isfinite(self.factor):
            ahead = self._wall0 + (run.t - self._sim0) / self.factor - now
            if ahead > 0:
                time.sleep(min(ahead, 1.0))
                now = time.perf_counter()
            elif ahead < -1.0:   # far behind (a slow step, a big fleet): do not race to catch up
                self._wall0 -= ahead + 1.0
        if now - self._last_pub >= 0.75 * self.period:   # slack: steps come at their own pace
            self.publish()

    def _robot(self, name: str):
        r = self._ids.get(str(name))
        if r is None:
            raise CommandError(f"unknown robot {name!r}", status=404, field="robot")
        return r

    def _apply(self, cmd) -> Any:
        arb = self.run.arbiter
        if cmd.kind == "pause":
            arb.pause(self._robot(cmd.args["robot"]))
            return True
        if cmd.kind == "resume":
            arb.resume(self._robot(cmd.args["robot"]))
            return True
        if cmd.kind == "stop":
            for r in self.view.ids:
                arb.pause(r)
            return [str(r) for r in self.view.ids]
        if cmd.kind == "resume_all":
            was = sorted(map(str, arb.paused))
            for r in self.view.ids:
                arb.resume(r)
            return was
        if cmd.kind == "task":
            return self._task(cmd.args["task"])
        raise CommandError(f"unknown command {cmd.kind!r}", status=400)

    def _task(self, doc: dict) -> Any:
        if self.tasks is None:
            raise CommandError("this run takes no tasks", status=409, field="task")
        from cpad.tasks import TaskError

        try:
            return self.tasks.submit_task(doc)
        except TaskError as e:   # names the field; a refusal the dispatcher recorded
            raise CommandError(str(e), status=422, field=getattr(e, "field", None)) from None

    def finish(self, outcome: dict | None = None) -> None:
        """The run is over: the last frame, and no more commands."""
        self.publish()
        self.hub.end(outcome)


def serve_replay(recording, *, host: str = "127.0.0.1", port: int = 0,
                 token: str | None = None, realtime_factor: float = 1.0,
                 linger: float = math.inf, name: str = "",
                 announce: Callable[[str], None] = print, **_: Any) -> None:
    """Play ``recording`` (:class:`sim2d.recording.Recording`) on the live view with its time
    slider, for ``linger`` wall seconds (inf: until interrupted)."""
    from .replay import ReplayPlayer

    hub = Hub()
    player = ReplayPlayer(hub, recording, realtime_factor=realtime_factor, name=name)
    with LiveServer(hub, host=host, port=port, token=token) as server:
        announce(f"live replay: {server.url}#token={server.token}")
        player.run(duration=linger)


def serve_run(scn, *, host: str = "127.0.0.1", port: int = 0, token: str | None = None,
              realtime_factor: float = 1.0, linger: float = math.inf, foxglove: int | None = None,
              announce: Callable[[str], None] = print, **run_kwargs):
    """Run ``scn`` (a :class:`sim2d.scenario.Scenario`) with the live view on ``host:port``
    (and Foxglove's live protocol on port ``foxglove``); after the run, keep serving the last
    state for ``linger`` wall seconds (inf: until interrupted). Returns the :class:`RunOutcome`."""
    from ..runner import run_scenario

    hub = Hub()
    server = None if port is None else LiveServer(hub, host=host, port=port, token=token).start()
    fox = None
    live: dict[str, LiveRun] = {}
    try:
        if foxglove is not None:
            from .foxglove import FoxgloveLive

            fox = FoxgloveLive(host=host, port=foxglove)
            announce(f"foxglove live: ws://{host}:{fox.port} (Foxglove: Open connection, Foxglove WebSocket)")
        if server is not None:
            announce(f"live view: {server.url}#token={server.token}")
            announce(f"  control token: {server.token}  (API: {server.url}docs)")

        def setup(run):   # a Run, or a LifelongRun (its tasks: submit_task, task_table)
            tasks = run if scn.lifelong else None
            run = run.run if scn.lifelong else run
            live["run"] = LiveRun(hub, run, realtime_factor=realtime_factor, tasks=tasks,
                                  sinks=(fox.sink(),) if fox is not None else ())
            if fox is not None:
                fox.attach(run)

        def observe(run):
            live["run"](run.run if scn.lifelong else run)

        if scn.lifelong:
            from ..lifelong import run_lifelong

            out = run_lifelong(scn, setup=setup, observe=observe, **run_kwargs)
        else:
            out = run_scenario(scn, setup=setup, observe=observe, **run_kwargs)
        if "run" in live:
            live["run"].finish(out.outcome.to_dict())
        if fox is not None:
            fox.finish(out.outcome.to_dict())
        wait_serving(linger)
        return out
    finally:
        if server is not None:
            server.stop()
        if fox is not None:
            fox.stop()


def live_options(args) -> dict[str, Any]:
    """:func:`serve_run`'s keywords from the command line (:mod:`sim2d.live.options`)."""
    factor = getattr(args, "realtime_factor", None)
    return {"host": args.live_host, "port": args.live, "token": read_token(args.token_file),
            "realtime_factor": 1.0 if factor is None else factor, "linger": args.live_linger,
            "foxglove": getattr(args, "foxglove", None)}


def wait_serving(seconds: float) -> None:
    """Wait ``seconds`` (inf: until Ctrl-C), serving meanwhile."""
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            time.sleep(min(0.2, max(0.0, end - time.monotonic())))
    except KeyboardInterrupt:
        pass
