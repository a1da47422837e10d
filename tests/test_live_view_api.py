"""The live view's HTTP API on a running scenario: what it reads matches the run, control needs
the token, bad requests get a 4xx JSON error naming the field (never a 500), a burst of 10,000
requests leaves the run as it would have been and memory bounded; pause, resume and stop."""

import asyncio
import json

import pytest

from _live import LiveHarness, asgi_request, finite, wait_until

httpx = pytest.importorskip("httpx")

SCENARIO = "examples/four_way.toml"


def _client(h):
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=h.app), base_url="http://live")


def _call(h, *requests):
    """Send ``(method, path, kwargs)`` requests through the app; the responses."""
    async def go():
        async with _client(h) as c:
            return [await c.request(m, p, **kw) for m, p, kw in requests]
    return asyncio.run(go())


@pytest.fixture(scope="module")
def baseline():
    from sim2d.runner import run_scenario

    return run_scenario(SCENARIO).outcome.to_dict()


def test_reads_match_the_run_and_bad_requests_are_clear_errors(baseline):
    """Reads without a token on loopback; every refusal a 4xx JSON error naming the field; the
    run, steered by nobody, ends as the same run without the live view."""
    h = LiveHarness(SCENARIO, factor=2.0)
    wait_until(lambda: h.hub.latest()[2] is not None, what="a first frame")
    auth = {"Authorization": f"Bearer {h.token}"}
    r_robots, r_regions, r_tasks, r_api = _call(
        h, ("GET", "/api/robots", {}), ("GET", "/api/regions", {}), ("GET", "/api/tasks", {}),
        ("GET", "/openapi.json", {}))
    doc = r_robots.json()
    assert r_robots.status_code == 200
    assert [r["id"] for r in doc["robots"]] == list(baseline["robots"])
    for r in doc["robots"]:
        assert r["mode"] in ("idle", "moving", "holding", "inside", "paused", "arrived")
        assert all(finite(r[k]) for k in ("x", "y", "yaw", "s")) and r["path_version"] == 1
    assert {g["id"] for g in r_regions.json()["regions"]} == {0, 1, 2, 3}
    tasks = r_tasks.json()
    assert tasks["accepts_tasks"] is False and set(tasks["robots"]) == set(baseline["robots"])
    paths = r_api.json()["paths"]
    for p in ("/api/robots", "/api/regions", "/api/tasks", "/api/stop",
              "/api/robots/{robot}/pause", "/api/robots/{robot}/resume"):
        assert p in paths
    assert "post" in paths["/api/tasks"]

    bad = [  # (request, status, field named)
        (("POST", "/api/robots/north/pause", {}), 401, "Authorization"),
        (("POST", "/api/stop", {"headers": {"Authorization": "Bearer nope-nope"}}), 403,
         "Authorization"),
        (("POST", "/api/robots/nobody/pause", {"headers": auth}), 404, "robot"),
        (("POST", "/api/tasks", {"headers": {**auth, "Content-Type": "application/json"},
                                 "content": b'{"id": "t1", "errands": [[1, 2]'}), 400, "body"),
        (("POST", "/api/tasks", {"headers": auth, "json": {"id": "t1", "errands": [[500, 5]]}}),
         422, "errands[0]"),
        (("POST", "/api/tasks", {"headers": auth, "json": {"id": "t1", "errands": [[5, 5]]}}),
         422, "errands[0]"),                                        # inside obstacle "sw"
        (("POST", "/api/tasks", {"headers": auth, "json": {"errands": [[20, 20]]}}), 422, "id"),
        (("POST", "/api/tasks", {"headers": auth, "json": {"id": "t", "errands": [[20, "x"]]}}),
         422, "errands[0][1]"),
        (("POST", "/api/tasks", {"headers": auth, "json": {"id": "t", "errands": [],
                                                           "colour": 1}}), 422, "errands"),
        (("POST", "/api/tasks", {"headers": {**auth, "Content-Type": "application/json"},
                                 "content": b'{"id":"t","errands":[[1e999, 1]]}'}), 422,
         "errands[0][0]"),
        (("POST", "/api/tasks", {"headers": {**auth, "Content-Type": "application/json"},
                                 "content": b" " * (70 << 10)}), 413, "body"),
        (("GET", "/api/robots", {"params": {"seq": "-3"}}), 422, "seq"),
        (("GET", "/api/robots", {"params": {"seq": "999999"}}), 404, "seq"),
        (("POST", "/api/replay", {"json": {"t": 3}}), 409, None),   # a run has no slider
        (("GET", "/api/nothing", {}), 404, None),
    ]
    responses = _call(h, *(req for req, _, _ in bad))
    for (req, status, field), res in zip(bad, responses):
        doc = res.json()
        assert (res.status_code, doc.get("field")) == (status, field), (req, doc)
        assert isinstance(doc["error"], str) and doc["error"] and "Traceback" not in doc["error"]
    # a task in the right format, on the map: this run takes no tasks (no lifelong run)
    (res,) = _call(h, ("POST", "/api/tasks", {"headers": auth,
                                              "json": {"id": "t1", "errands": [[20, 20]]}}))
    assert res.status_code == 409 and "takes no tasks" in res.json()["error"]
    out = h.finish()
    assert out.to_dict() == baseline      # nothing above changed the run


@pytest.mark.slow
def test_a_burst_of_10000_requests_leaves_the_run_unharmed_and_memory_bounded(baseline):
    psutil = pytest.importorskip("psutil")
    h = LiveHarness(SCENARIO, factor=1.0)   # the burst lands while the run goes on
    wait_until(lambda: h.hub.latest()[2] is not None, what="a first frame")
    auth = (("Authorization", f"Bearer {h.token}"), ("Content-Type", "application/json"))
    kinds = [("GET", "/api/robots", {}),
             ("POST", "/api/tasks", {"headers": auth, "body": b"{not json"}),
             ("POST", "/api/robots/north/pause", {}),
             ("POST", "/api/robots/ghost/resume", {"headers": auth}),
             ("POST", "/api/tasks", {"headers": auth, "body": json.dumps(
                 {"id": "far", "errands": [[-50, 3]]}).encode()})]
    proc = psutil.Process()
    statuses: dict[int, int] = {}

    async def burst(n):     # 200 at a time, straight into the app (see asgi_request)
        for k in range(0, n, 200):
            rs = await asyncio.gather(*(asgi_request(h.app, m, p, **kw) for m, p, kw in
                                        (kinds[(k + i) % len(kinds)] for i in range(200))))
            for status, headers, body in rs:
                statuses[status] = statuses.get(status, 0) + 1
                assert headers["content-type"].startswith("application/json")
                assert "error" in json.loads(body) or status == 200

    asyncio.run(burst(1000))          # warm up (imports, caches) before measuring memory
    rss0 = proc.memory_info().rss
    asyncio.run(burst(9000))
    grown = (proc.memory_info().rss - rss0) / 2**20
    assert sum(statuses.values()) == 10000
    assert set(statuses) <= {200, 400, 401, 404, 422}, statuses
    assert grown < 40, f"memory grew {grown:.0f} MiB over 9000 requests"
    assert not h.hub.ended, "the run ended before the burst did: no test of 'during the run'"
    out = h.finish()
    assert out.to_dict() == baseline


def test_pause_resume_and_stop_through_the_api():
    """A robot paused through the API stops outside every region and says so; resumed, it
    drives on; stop pauses all; after the run, commands are refused."""
    h = LiveHarness(SCENARIO, factor=4.0)
    auth = {"Authorization": f"Bearer {h.token}"}
    wait_until(lambda: (h.hub.latest()[2] or {}).get("t", 0) > 1.0, what="t > 1 s")
    (r,) = _call(h, ("POST", "/api/robots/north/pause", {"headers": auth}))
    assert r.status_code == 200 and r.json() == {"robot": "north", "paused": True}

    def north():
        (r,) = _call(h, ("GET", "/api/robots/north", {}))
        return r.json()

    stopped = wait_until(lambda: (lambda d: d if d["mode"] == "paused" else None)(north()),
                         what="north paused")
    assert stopped["paused"] and stopped["speed"] == 0.0
    (regions,) = _call(h, ("GET", "/api/regions", {}))
    assert all(g["owner"] != "north" for g in regions.json()["regions"])
    s0 = stopped["s"]
    (r,) = _call(h, ("POST", "/api/robots/north/resume", {"headers": auth}))
    assert r.status_code == 200 and r.json()["paused"] is False
    wait_until(lambda: north()["s"] > s0 + 0.5, what="north moving again")
    (r,) = _call(h, ("POST", "/api/stop", {"headers": auth}))
    assert r.status_code == 200 and sorted(r.json()["paused"]) == sorted(
        ["north", "south", "east", "west"])
    wait_until(lambda: all(x["mode"] in ("paused", "arrived") for x in
                           _call(h, ("GET", "/api/robots", {}))[0].json()["robots"]),
               what="every robot paused")
    (r,) = _call(h, ("POST", "/api/resume", {"headers": auth}))
    assert r.status_code == 200 and len(r.json()["resumed"]) == 4
    out = h.finish()
    assert out.all_arrived and out.collisions == 0 and out.region_violations == 0
    (r,) = _call(h, ("POST", "/api/stop", {"headers": auth}))
    assert r.status_code == 409 and "ended" in r.json()["error"]


def test_the_command_queue_is_bounded():
    from sim2d.live.hub import Busy, Hub

    hub = Hub(max_commands=8)
    hub.accepts = {"pause"}
    futures = [hub.submit("pause", robot="a") for _ in range(8)]
    with pytest.raises(Busy):
        hub.submit("pause", robot="a")
    assert hub.apply_commands(lambda cmd: cmd.args["robot"]) == 8
    assert [f.result(0) for f in futures] == ["a"] * 8
    hub.end()
    with pytest.raises(Exception, match="ended"):
        hub.submit("pause", robot="a")


def test_token_file_and_open_address(tmp_path):
    from cpad.errors import InputError
    from sim2d.live.api import make_app
    from sim2d.live.hub import Hub
    from sim2d.live.server import read_token

    f = tmp_path / "token"
    tok = read_token(f)                       # written where absent
    assert read_token(f) == tok and (f.stat().st_mode & 0o077) == 0
    (tmp_path / "short").write_text("abc\n")
    with pytest.raises(InputError, match="short"):
        read_token(tmp_path / "short")
    hub = Hub()
    app = make_app(hub, token=tok, open_reads=False)   # served beyond loopback

    async def go():
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                     base_url="http://x") as c:
            return (await c.get("/api/robots"),
                    await c.get("/api/robots", headers={"X-Cpad-Token": tok}))
    no, yes = asyncio.run(go())
    assert no.status_code == 401 and no.json()["field"] == "Authorization"
    assert yes.status_code == 200 and yes.json()["robots"] == []


@pytest.mark.slow
def test_cli_run_and_replay_with_the_live_view(tmp_path, capsys):
    from sim2d.cli import main

    rec = tmp_path / "run.mcap"
    code = main(["run", SCENARIO, "-q", "--live", "0", "--live-linger", "0",
                 "--realtime-factor", "inf", "--record", str(rec), "--token-file",
                 str(tmp_path / "tok")])
    out = capsys.readouterr().out
    token = (tmp_path / "tok").read_text().strip()
    assert code == 0 and f"#token={token}" in out and "live view: http://127.0.0.1:" in out
    assert main(["replay", str(rec), "--live", "0", "--live-linger", "0.5"]) == 0
    assert "live replay: http://127.0.0.1:" in capsys.readouterr().out
    assert main(["run", SCENARIO, "--live", "0", "--realtime-factor", "0"]) == 2
    assert "--realtime-factor: must be a number > 0 or 'inf', got '0'" in capsys.readouterr().err
    from _live import LIFELONG

    (tmp_path / "tasks.toml").write_text(LIFELONG)      # a lifelong run, served
    code = main(["run", str(tmp_path / "tasks.toml"), "-q", "--live", "0", "--live-linger", "0",
                 "--realtime-factor", "inf", "--json", str(tmp_path / "out.json")])
    assert code in (0, 1) and "live view: http://127.0.0.1:" in capsys.readouterr().out
    assert "tasks" in json.loads((tmp_path / "out.json").read_text())


def test_replay_player_slider_and_modes(tmp_path):
    from sim2d.live.hub import Hub
    from sim2d.live.replay import ReplayPlayer
    from sim2d.recording import read_recording
    from sim2d.runner import run_scenario

    run_scenario(SCENARIO, record=tmp_path / "r.mcap")
    rec = read_recording(tmp_path / "r.mcap", scans=False)
    hub = Hub()
    player = ReplayPlayer(hub, rec, realtime_factor=100.0)
    assert hub.latest()[0]["replay"]["duration"] == rec.frames[-1].t
    fut = hub.submit("replay", t=12.0, playing=False)
    player.run(duration=0.3)
    assert fut.result(0) == {"t": 12.0, "playing": False, "factor": 100.0}
    frame = hub.latest()[2]
    assert abs(frame["t"] - 12.0) < 0.06
    want = {r.id: r for r in min(rec.frames, key=lambda f: abs(f.t - 12.0)).robots}
    ids = [r["id"] for r in hub.latest()[0]["robots"]]
    assert [want[i].x for i in ids] == pytest.approx(frame["x"], abs=1e-3)
    # someone waits at the crossing at 12 s, or is inside it
    from sim2d.live.state import MODES
    assert {MODES[m] for m in frame["mode"]} & {"holding", "inside"}
    with pytest.raises(Exception, match="no 'pause' commands"):
        hub.submit("pause", robot="north")


def test_fleet_view_from_the_nodes_states():
    """The free-running fleet's launcher hands the view its watch of the nodes' states."""
    import threading

    from sim2d.live.fleet import FleetView
    from sim2d.live.hub import Hub
    from sim2d.runner import build_coordination
    from sim2d.scenario import load_scenario

    scn = load_scenario(SCENARIO)
    coord = build_coordination(scn)
    reg = coord.regions[0]
    lo = reg.on_a.lo

    class Watch:  # what sim2d.fleet.free's watch holds
        lock = threading.Lock()
        arrival = {"west": 26.0}
        last = {reg.a: {"s": lo + 0.1, "speed": 1.5, "mode": "moving", "pose": [18.8, 21.0, -1.57],
                        "held_regions": [reg.id], "reason": "", "started": True},
                reg.b: {"s": 3.0, "speed": 0.0, "mode": "holding", "pose": None,
                        "held_regions": [], "reason": f"owned by {reg.a}", "started": True},
                "west": {"s": 38.0, "speed": 0.0, "mode": "arrived", "pose": [39.0, 18.8, 0.0],
                         "held_regions": [], "reason": "", "started": True}}

    hub = Hub()
    FleetView(hub, scn, coord)(Watch())
    static, _, frame, _ = hub.latest()
    assert static["source"] == "fleet" and static["controls"] == []
    ids = [r["id"] for r in static["robots"]]
    from sim2d.live.state import MODES

    mode = {i: MODES[m] for i, m in zip(ids, frame["mode"])}
    assert mode[reg.a] == "inside" and mode[reg.b] == "holding" and mode["west"] == "arrived"
    assert frame["owners"] == {str(reg.id): ids.index(reg.a)}
    k = ids.index(reg.b)
    x, y = coord.paths[reg.b].point_at(3.0)
    assert (frame["x"][k], frame["y"][k]) == pytest.approx((x, y), abs=1e-3)
    with pytest.raises(Exception, match="no 'pause' commands"):
        hub.submit("pause", robot=reg.a)


def test_a_task_posted_to_a_lifelong_run_is_finished_in_its_outcome(tmp_path):
    from _live import LIFELONG

    f = tmp_path / "tasks.toml"
    f.write_text(LIFELONG)
    h = LiveHarness(str(f), factor=8.0)
    auth = {"Authorization": f"Bearer {h.token}"}
    wait_until(lambda: h.hub.latest()[2] is not None, what="a first frame")
    (tasks,) = _call(h, ("GET", "/api/tasks", {}))
    assert tasks.json()["accepts_tasks"] is True
    bad, ok = _call(h, ("POST", "/api/tasks", {"headers": auth, "json": {
        "id": "in-block", "errands": [[10, 7]]}}),
        ("POST", "/api/tasks", {"headers": auth, "json": {
            "id": "t1", "errands": [{"point": [6, 3], "service": 1.0}]}}))
    assert bad.status_code == 422 and bad.json()["field"] == "errands[0]"
    assert ok.status_code == 202 and ok.json() == {"accepted": True, "id": "t1"}
    wait_until(lambda: _call(h, ("GET", "/api/tasks", {}))[0].json()["finished"] == 1,
               timeout=30, what="t1 finished")
    out = h.finish()
    done = {t["id"]: t for t in out.parts["tasks"]["tasks"]}
    assert done["t1"]["finish"] is not None and out.collisions == 0
