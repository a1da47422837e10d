"""The live page in a real headless Chromium (Debian's package, driven by Playwright; no browser
download): robots drawn where the run says they are, pause and resume from the page, an
operator's stop, errors shown, a screenshot with every robot's colour at its place."""

import os
import shutil

import pytest

from _live import LiveHarness, wait_until

sync_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright (the "
                               "Python package; the browser is Debian's chromium)")
httpx = pytest.importorskip("httpx")

CHROMIUM = os.environ.get("CPAD_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
if not os.path.exists(CHROMIUM):
    pytest.skip("no chromium: apt-get install chromium chromium-driver (.ci/run does)",
                allow_module_level=True)

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def browser():
    """One headless Chromium for the module."""
    pw = sync_api.sync_playwright().start()
    b = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, timeout=60_000)
    try:
        yield b
    finally:
        b.close()
        pw.stop()


def test_the_page_of_a_running_scenario(browser, tmp_path):
    """four_way at twice wall time, its page: every robot drawn where the run says; a robot
    paused and resumed from the page; errors shown; a task refused (the run takes none); an
    operator's stop, then a screenshot with every robot's colour at its place. One test, steps
    in order: one page, one run (pytest-xdist would give separate tests separate browsers)."""
    page = browser.new_page(viewport={"width": 1000, "height": 700})
    h = LiveHarness("examples/four_way.toml", factor=2.0, serve=True)
    api = httpx.Client(base_url=h.server.url, timeout=10.0)
    page.goto(f"{h.server.url}#token={h.token}")
    page.wait_for_function("() => window.__cpad_state && window.__cpad_state.frames >= 3 "
                           "&& window.__cpad_state.robots.length === 4", timeout=20_000)
    try:
        _drawn_where_the_run_says(h, page, api)
        _pause_and_resume_from_the_page(h, page, api)
        _errors_shown_on_the_page(h, page, api)
        _a_task_refused_where_the_run_takes_none(h, page, api)
        _stop_then_a_screenshot_shows_every_robot_in_its_colour(h, page, api, tmp_path)
    finally:
        api.close()
        page.close()
        out = h.finish()
    assert out.collisions == 0 and out.region_violations == 0 and out.all_arrived


def _state(page):
    return page.evaluate("() => JSON.parse(JSON.stringify(window.__cpad_state))")


def _drawn_where_the_run_says(h, page, api):
    st = _state(page)
    doc = api.get("/api/robots", params={"seq": st["seq"]}).json()   # the frame the page shows
    assert doc["seq"] == st["seq"] and doc["t"] == st["t"]
    run = {r["id"]: r for r in doc["robots"]}
    drawn = {r["id"]: r for r in st["robots"]}
    assert set(drawn) == set(run) == {"north", "south", "east", "west"}
    for rid, r in drawn.items():
        assert (r["x"], r["y"], r["mode"]) == (run[rid]["x"], run[rid]["y"], run[rid]["mode"])
    # one scale for the whole map, x to the right and y up
    k = st["scale"]
    ids = sorted(drawn)
    for a in ids:
        for b in ids:
            A, B = drawn[a], drawn[b]
            assert A["px"] - B["px"] == pytest.approx(k * (A["x"] - B["x"]), abs=0.01)
            assert A["py"] - B["py"] == pytest.approx(-k * (A["y"] - B["y"]), abs=0.01)
    assert st["fps"] >= 8 or st["frames"] < 20    # 20 frames/s sent, allowing for load


def _pause_and_resume_from_the_page(h, page, api):
    page.click('button[data-act="pause"][data-robot="north"]')
    wait_until(lambda: api.get("/api/robots/north").json()["paused"], what="north paused")
    page.wait_for_function("() => window.__cpad_state.robots.find(r => r.id === 'north')"
                           ".mode === 'paused'", timeout=15_000)
    north = api.get("/api/robots/north").json()
    assert north["speed"] == 0.0
    owners = {g["owner"] for g in api.get("/api/regions").json()["regions"]}
    assert "north" not in owners                   # it stopped outside every region
    page.click('button[data-act="resume"][data-robot="north"]')
    wait_until(lambda: not api.get("/api/robots/north").json()["paused"], what="north resumed")
    page.wait_for_function("() => window.__cpad_state.robots.find(r => r.id === 'north')"
                           ".mode !== 'paused'", timeout=15_000)


def _errors_shown_on_the_page(h, page, api):
    page.fill("#token", "")
    page.dispatch_event("#token", "change")
    page.click('button[data-act="pause"][data-robot="south"]')
    page.wait_for_selector("#error:not([hidden])", timeout=5_000)
    text = page.inner_text("#error")
    assert "401" in text and "missing token" in text and "Authorization" in text
    assert not api.get("/api/robots/south").json()["paused"]
    page.fill("#token", h.token)
    page.dispatch_event("#token", "change")


def _a_task_refused_where_the_run_takes_none(h, page, api):
    """Where the run takes no tasks (not a lifelong run), the page says so and shows the API's
    refusal, and a task off the map is refused naming the errand."""
    assert api.get("/api/tasks").json()["accepts_tasks"] is False
    page.wait_for_function("() => document.getElementById('queue').innerText.includes("
                           "'takes no tasks')", timeout=5_000)
    page.fill("#task", '{"id": "t1", "errands": [[20, 20]]}')
    page.click("#task-form button[type=submit]")
    page.wait_for_function("() => document.getElementById('error').innerText.includes('409')",
                           timeout=5_000)
    assert "takes no tasks" in page.inner_text("#error")
    page.fill("#task", '{"id": "t2", "errands": [[500, 20]]}')     # off the map: named
    page.click("#task-form button[type=submit]")
    page.wait_for_function("() => document.getElementById('error').innerText.includes('422')",
                           timeout=5_000)
    assert "off the map" in page.inner_text("#error") and "errands[0]" in page.inner_text("#error")


def test_a_task_submitted_from_the_page_is_finished_in_the_outcome(browser, tmp_path):
    """A lifelong run (sim2d.lifelong): the task typed into the page's form is dispatched,
    driven and finished; the page counts it; the run's outcome records it."""
    from _live import LIFELONG

    f = tmp_path / "tasks.toml"
    f.write_text(LIFELONG)
    h = LiveHarness(str(f), factor=6.0, serve=True)
    page = browser.new_page(viewport={"width": 900, "height": 600})
    try:
        page.goto(f"{h.server.url}#token={h.token}")
        page.wait_for_function("() => window.__cpad_state && window.__cpad_state.frames >= 1",
                               timeout=20_000)
        page.fill("#task", '{"id": "from-page", "errands": [{"point": [6, 3], "service": 1}]}')
        page.click("#task-form button[type=submit]")
        page.wait_for_function("() => document.getElementById('task-result').innerText"
                               ".includes('accepted from-page')", timeout=10_000)
        page.wait_for_function("() => document.getElementById('queue').innerText"
                               ".includes('finished 1')", timeout=90_000)   # a loaded machine
    finally:
        page.close()
        out = h.finish()
    rec = {t["id"]: t for t in out.parts["tasks"]["tasks"]}["from-page"]
    assert rec["finish"] is not None and out.collisions == 0


def _stop_then_a_screenshot_shows_every_robot_in_its_colour(h, page, api, tmp_path):
    import io

    from PIL import Image

    page.click("#stop")
    wait_until(lambda: all(r["mode"] in ("paused", "arrived") and r["speed"] == 0.0
                           for r in api.get("/api/robots").json()["robots"]),
               timeout=15.0, what="every robot stopped")
    page.wait_for_function("() => window.__cpad_state.robots.every(r => "
                           "r.mode === 'paused' || r.mode === 'arrived')", timeout=10_000)
    st = _state(page)
    shot = page.locator("#map").screenshot()
    (tmp_path / "live.png").write_bytes(shot)
    img = Image.open(io.BytesIO(shot)).convert("RGB")
    dpr = img.width / page.evaluate("() => document.getElementById('map').clientWidth")
    colors = {}
    for r in st["robots"]:
        rgb = tuple(int(r["color"][i:i + 2], 16) for i in (1, 3, 5))
        colors[r["id"]] = rgb
        cx, cy, rad = r["px"] * dpr, r["py"] * dpr, max(2.0, 0.7 * r["radius_px"] * dpr)
        near = [img.getpixel((int(cx + dx), int(cy + dy)))
                for dx in range(-int(rad), int(rad) + 1) for dy in range(-int(rad), int(rad) + 1)
                if dx * dx + dy * dy <= rad * rad]
        hits = sum(all(abs(p[i] - rgb[i]) <= 24 for i in range(3)) for p in near)
        assert hits >= 0.4 * len(near), (r["id"], hits, len(near))
    # and not where no robot is: the map's empty corner in none of their colours
    corner = [img.getpixel((x, y)) for x in range(2, 30) for y in range(2, 30)]
    assert not any(all(abs(p[i] - c[i]) <= 24 for i in range(3))
                   for p in corner for c in colors.values())
    page.click("#resume-all")
    wait_until(lambda: not any(r["paused"] for r in api.get("/api/robots").json()["robots"]),
               what="every robot resumed")
