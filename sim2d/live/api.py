"""The live view's HTTP API and WebSocket (FastAPI; its OpenAPI document is ``/openapi.json``).

Read (no token on loopback; with a token when served on another address):

* ``GET /api/robots`` — ``{"t", "seq", "robots": [{"id", "x", "y", "yaw", "mode", "s", "speed",
  "path_version", "limit", "paused", "task"}]}`` (``?seq=N``: frame N, one of the last 64);
  ``GET /api/robots/{id}`` one of them
* ``GET /api/regions`` — ``{"t", "regions": [{"id", "a", "b", "kind", "obstacle", "owner"}]}``
* ``GET /api/tasks`` — ``{"accepts_tasks", "queue" (task ids waiting), "future", "finished",
  "refused", "robots": {id: {"task", "phase", "mode", "goal"}}}``
* ``GET /api/static`` — the static document (:mod:`sim2d.live.state`); ``GET /api/health``
* ``WS /ws`` — the static document, then frames at the page's rate (``?token=`` where needed)

Control (a token always: ``Authorization: Bearer TOKEN`` or ``X-Cpad-Token: TOKEN``):

* ``POST /api/robots/{id}/pause`` and ``/resume`` — an operator's pause
  (:meth:`cpad.runtime.Arbiter.pause`: the robot stops outside every region, or at its next
  hold point)
* ``POST /api/stop`` (every robot pauses) and ``POST /api/resume`` (every robot goes on)
* ``POST /api/tasks`` — a task in the scenario's task format (``cpad.tasks.Task.from_dict``);
  a run that takes no tasks answers 409
* ``POST /api/replay`` — ``{"t": seconds, "playing": bool}`` (a replay's time slider)

Every error is JSON ``{"error": message, "field": name or null}`` with a 4xx status (a body
over :data:`MAX_BODY` bytes: 413); never a traceback.
"""

# no "from __future__ import annotations": FastAPI reads the endpoints' annotations, some local

import asyncio
import hmac
import importlib.resources
import logging
from typing import Any, Literal, Optional, Union

from cpad._deps import require

from .hub import CommandError, Hub

__all__ = ["make_app", "MAX_BODY"]

log = logging.getLogger(__name__)

#: [bytes] the largest request body taken
MAX_BODY = 64 << 10
#: [s] how long a control request waits for the run to apply it
COMMAND_TIMEOUT = 5.0


def _error(status: int, message: str, field: str | None = None):
    from fastapi.responses import JSONResponse

    return JSONResponse({"error": message, "field": field}, status_code=status)


class _BodyLimit:
    """Refuses request bodies over ``limit`` bytes (413) and bodies of unknown length (411),
    before anything reads them: memory stays bounded whatever a client sends."""

    def __init__(self, app, limit: int):
        self.app, self.limit = app, limit

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["method"] in ("POST", "PUT", "PATCH"):
            headers = dict(scope.get("headers") or ())
            n = headers.get(b"content-length")
            if n is None and b"chunked" in headers.get(b"transfer-encoding", b""):
                return await _error(411, "send the body with a Content-Length",
                                    "Content-Length")(scope, receive, send)
            try:
                size = int(n or 0)
            except ValueError:
                size = self.limit + 1
            if size > self.limit:
                return await _error(413, f"body of {n} bytes: at most {self.limit} taken",
                                    "body")(scope, receive, send)
        return await self.app(scope, receive, send)


def _models():
    from pydantic import BaseModel, ConfigDict, Field

    class ErrandIn(BaseModel):
        model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
        point: tuple[float, float] = Field(description="[m] where, on the map")
        service: float = Field(0.0, ge=0.0, le=1e6, description="[s] time spent there")
        kind: Optional[str] = Field(None, max_length=32)

    class TaskIn(BaseModel):
        """A task in the scenario's ``[[tasks]]`` format (``cpad.tasks.Task.from_dict``)."""

        model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
        id: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:-]+$")
        errands: list[Union[tuple[float, float], ErrandIn]] = Field(min_length=1, max_length=64)
        release: float = Field(0.0, ge=0.0, le=1e9)
        deadline: Optional[float] = Field(None, ge=0.0, le=1e9)
        priority: int = Field(0, ge=-1000, le=1000)
        kind: Literal["visit", "pick_and_drop", "patrol", "survey"] = "visit"

    class ReplayIn(BaseModel):
        model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
        t: Optional[float] = Field(None, ge=0.0, description="[s] jump to this time")
        playing: Optional[bool] = None
        factor: Optional[float] = Field(None, gt=0.0, le=1000.0, description="playback speed")

    return TaskIn, ReplayIn


def _field(loc) -> str:
    """``("body", "errands", 0, "tuple[float, float]", 1)`` -> ``"errands[0][1]"`` (the union
    member pydantic tried is left out)."""
    parts = [str(p) for p in loc if p not in ("body", "query", "path") and not (
        isinstance(p, str) and ("[" in p or p[:1].isupper()))]
    out = ""
    for p in parts:
        out += f"[{p}]" if p.isdigit() else (f".{p}" if out else p)
    return out or "body"


def _robots(static: dict | None, frame: dict | None) -> list[dict[str, Any]]:
    from .state import MODES

    if static is None or frame is None:
        return []
    paused = set(frame["paused"])
    tasks = frame.get("tasks", {})
    out = []
    for k, r in enumerate(static["robots"]):
        out.append({"id": r["id"], "x": frame["x"][k], "y": frame["y"][k],
                    "yaw": frame["yaw"][k], "mode": MODES[frame["mode"][k]],
                    "s": frame["s"][k], "speed": frame["speed"][k],
                    "path_version": frame["pv"][k], "limit": frame["limit"][k],
                    "paused": k in paused, "task": tasks.get(str(k))})
    return out


def _on_map(static: dict, point: tuple[float, float]) -> str | None:
    """Why ``point`` is not a place a robot can go (off the bounds, in an obstacle), or None."""
    x0, y0, x1, y1 = static["bounds"]
    x, y = point
    if not (x0 <= x <= x1 and y0 <= y <= y1):
        return f"({x:g}, {y:g}) is off the map (bounds {x0:g}..{x1:g} x {y0:g}..{y1:g})"
    import shapely

    p = shapely.Point(x, y)
    for k, poly in enumerate(static["obstacles"]):
        if len(poly) >= 3 and shapely.Polygon(poly).covers(p):
            return f"({x:g}, {y:g}) is inside obstacle {k}"
    return None


def make_app(hub: Hub, *, token: str, open_reads: bool = True, rate: float = 20.0):
    """The FastAPI app over ``hub``: the page at ``/``, the API under ``/api``, the WebSocket
    at ``/ws``. ``open_reads``: reads need no token (serving on loopback). ``rate`` [Hz]: the
    most frames a second sent to each page."""
    require("fastapi", "live")
    from fastapi import Depends, FastAPI, Query, Request, WebSocket
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import FileResponse
    from fastapi.staticfiles import StaticFiles
    from starlette.exceptions import HTTPException

    TaskIn, ReplayIn = _models()
    static_dir = importlib.resources.files("sim2d.live") / "static"
    app = FastAPI(title="cpad live", version="1",
                  description="Watch and steer a cpad run: robots, regions, tasks; pause, "
                              "resume, stop; submit tasks.")
    app.add_middleware(_BodyLimit, limit=MAX_BODY)
    app.state.closing = False    # set by the server on its way down: the WebSockets close

    def _token_ok(given: str | None) -> bool:
        return given is not None and hmac.compare_digest(given.encode(), token.encode())

    def _given(request_headers, query) -> str | None:
        auth = request_headers.get("authorization")
        if auth and auth.lower().startswith("bearer "):
            return auth[7:].strip()
        return request_headers.get("x-cpad-token") or query.get("token")

    async def control(request: Request) -> None:  # async: no thread pool hop
        given = _given(request.headers, request.query_params)
        if given is None:
            raise CommandError("missing token: send 'Authorization: Bearer TOKEN' (printed at "
                               "start, or --token-file)", status=401, field="Authorization")
        if not _token_ok(given):
            raise CommandError("wrong token", status=403, field="Authorization")

    async def read(request: Request) -> None:
        if not open_reads:
            await control(request)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request, exc):
        errs = exc.errors()
        e = errs[0] if errs else {"loc": ("body",), "msg": "invalid request"}
        if e.get("type") == "json_invalid":
            return _error(400, f"malformed JSON: {e.get('ctx', {}).get('error', e['msg'])}",
                          "body")
        field = _field(e.get("loc", ()))
        got = e.get("input")
        got = "" if isinstance(got, (dict, list)) or got is None else f" (got {got!r:.60})"
        return _error(422, f"{field}: {e['msg']}{got}", field)

    @app.exception_handler(HTTPException)
    async def _http(request, exc):
        return _error(exc.status_code, str(exc.detail))

    @app.exception_handler(CommandError)
    async def _refused(request, exc):
        return _error(exc.status, str(exc), exc.field)

    @app.exception_handler(Exception)
    async def _internal(request, exc):  # never a traceback to a client
        log.exception("live: %s %s failed", request.method, request.url.path)
        return _error(500, f"internal error ({type(exc).__name__}); see the server's log")

    async def _command(kind: str, **args: Any) -> Any:
        fut = hub.submit(kind, **args)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(fut), COMMAND_TIMEOUT)
        except asyncio.TimeoutError:
            fut.cancel()
            raise CommandError(f"the run did not apply {kind!r} within {COMMAND_TIMEOUT:g} s",
                               status=504) from None

    def _robot_index(robot: str) -> int:
        ids = [str(r) for r in hub.robot_ids()]
        if robot not in ids:
            raise CommandError(f"unknown robot {robot!r} (robots: {', '.join(ids[:20])}"
                               f"{', ...' if len(ids) > 20 else ''})", status=404, field="robot")
        return ids.index(robot)

    @app.get("/", include_in_schema=False)
    async def index():
        return FileResponse(str(static_dir / "index.html"))

    @app.get("/favicon.ico", include_in_schema=False)
    async def favicon():
        from fastapi.responses import Response

        return Response(status_code=204)

    app.mount("/static", StaticFiles(directory=str(static_dir)), name="static")

    @app.get("/api/health", dependencies=[Depends(read)])
    async def health() -> dict:
        static, _, frame, _ = hub.latest()
        return {"ok": True, "source": hub.source(), "ended": hub.ended,
                "t": None if frame is None else frame["t"],
                "robots": 0 if static is None else len(static["robots"]),
                "controls": sorted(hub.accepts)}

    @app.get("/api/static", dependencies=[Depends(read)])
    async def static_document() -> dict:
        static, _, _, _ = hub.latest()
        if static is None:
            raise CommandError("nothing published yet", status=503)
        return static

    @app.get("/api/robots", dependencies=[Depends(read)])
    async def robots(seq: Optional[int] = Query(None, ge=0, description=(
            "the frame numbered so (one of the last 64), e.g. the one a page shows"))) -> dict:
        static, _, frame, _ = hub.latest()
        if seq is not None:
            frame = hub.frame(seq)
            if frame is None:
                raise CommandError(f"frame {seq} is not kept (the last {hub.KEEP_FRAMES} are)",
                                   status=404, field="seq")
        return {"t": None if frame is None else frame["t"],
                "seq": None if frame is None else frame["seq"], "robots": _robots(static, frame)}

    @app.get("/api/robots/{robot}", dependencies=[Depends(read)])
    async def robot(robot: str) -> dict:
        k = _robot_index(robot)
        static, _, frame, _ = hub.latest()
        if frame is None:
            raise CommandError("nothing published yet", status=503)
        return {"t": frame["t"], **_robots(static, frame)[k]}

    @app.get("/api/regions", dependencies=[Depends(read)])
    async def regions() -> dict:
        static, _, frame, _ = hub.latest()
        if static is None or frame is None:
            return {"t": None, "regions": []}
        ids = [r["id"] for r in static["robots"]]
        owners = frame["owners"]
        return {"t": frame["t"], "regions": [
            {"id": g["id"], "a": g["a"], "b": g["b"], "kind": g["kind"], "obstacle": g["obstacle"],
             "owner": None if str(g["id"]) not in owners else ids[owners[str(g["id"])]]}
            for g in static["regions"]]}

    @app.get("/api/tasks", dependencies=[Depends(read)])
    async def tasks() -> dict:
        static, _, frame, _ = hub.latest()
        table = (frame or {}).get("queue") or {}
        phases = table.get("phases", {})
        rows = {}
        for k, r in enumerate(_robots(static, frame)):
            path = static["paths"][k]
            rows[str(r["id"])] = {"task": r["task"], "mode": r["mode"],
                                  "phase": phases.get(str(r["id"])),
                                  "goal": path[-1] if path else None}
        return {"accepts_tasks": bool(static and static.get("accepts_tasks")),
                "queue": table.get("queue", []), "future": table.get("future", 0),
                "finished": table.get("finished", 0), "refused": table.get("refused", 0),
                "robots": rows}

    @app.post("/api/tasks", dependencies=[Depends(control)], status_code=202)
    async def submit_task(task: TaskIn) -> dict:
        static, _, _, _ = hub.latest()
        for k, e in enumerate(task.errands):
            point = e if isinstance(e, tuple) else e.point
            why = None if static is None else _on_map(static, point)
            if why:
                raise CommandError(f"errands[{k}]: {why}", status=422, field=f"errands[{k}]")
        if static is None or not static.get("accepts_tasks"):
            raise CommandError("this run takes no tasks: it is not a lifelong run (tasks are "
                               "taken by a run with a dispatcher)", status=409, field="task")
        doc = task.model_dump(exclude_none=True)
        doc["errands"] = [list(e) if isinstance(e, tuple) else
                          {k: (list(v) if k == "point" else v) for k, v in e.items()}
                          for e in doc["errands"]]
        return {"accepted": True, "id": await _command("task", task=doc)}

    @app.post("/api/robots/{robot}/pause", dependencies=[Depends(control)])
    async def pause(robot: str) -> dict:
        _robot_index(robot)
        return {"robot": robot, "paused": await _command("pause", robot=robot)}

    @app.post("/api/robots/{robot}/resume", dependencies=[Depends(control)])
    async def resume(robot: str) -> dict:
        _robot_index(robot)
        return {"robot": robot, "paused": not await _command("resume", robot=robot)}

    @app.post("/api/stop", dependencies=[Depends(control)])
    async def stop() -> dict:
        return {"paused": await _command("stop")}

    @app.post("/api/resume", dependencies=[Depends(control)])
    async def resume_all() -> dict:
        return {"resumed": await _command("resume_all")}

    @app.post("/api/replay", dependencies=[Depends(read)])
    async def replay(body: ReplayIn) -> dict:
        return await _command("replay", **body.model_dump(exclude_none=True))

    @app.websocket("/ws")
    async def ws(websocket: WebSocket):
        if not open_reads and not _token_ok(_given(websocket.headers, websocket.query_params)):
            await websocket.close(code=1008, reason="missing or wrong token")
            return
        await websocket.accept()
        period = 1.0 / rate
        loop = asyncio.get_running_loop()
        sent_static, sent_seq, sent_at = None, None, -1.0
        try:
            while not app.state.closing:
                static, sj, frame, fj = hub.latest()
                if static is not None and static["version"] != sent_static:
                    await websocket.send_text(sj)
                    sent_static = static["version"]
                now = loop.time()
                if (frame is not None and frame["seq"] != sent_seq and sent_static is not None
                        and now - sent_at >= 0.75 * period):
                    await websocket.send_text(fj)
                    sent_seq, sent_at = frame["seq"], now
                await asyncio.sleep(period / 3)   # a new frame goes out soon after it is made
            await websocket.close(code=1001, reason="the server is going away")
        except Exception:  # noqa: BLE001 - the page went away (closed, reloaded)
            return

    return app
