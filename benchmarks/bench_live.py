"""The live view under load: the page's update rate and the server's CPU with 50 and 200 robots.

For each size, a generated scenario (robots on parallel lanes, alternate directions, and four
robots crossing every lane: regions to draw and grant) is run at wall time (realtime factor 1)
three ways, each for --seconds wall seconds:

* ``baseline``: the run paced to wall time, no live view (its CPU share is the baseline);
* ``served``: with the live view and one plain WebSocket client counting frames;
* ``page``: with the live view and the page in headless Chromium (where /usr/bin/chromium is),
  reading the page's own frame rate (``window.__cpad_state.fps``).

Reported: frames per second received (target >= 10), the process CPU share [CPU s / wall s]
and its ratio to the baseline's, the server thread's CPU share, the cost of building and
encoding one frame in the run's thread [ms], and a frame's size [bytes]. The machine is shared
(2 cores, other work running): compare the ratios, not absolute figures.

    python benchmarks/bench_live.py [--robots 50 200] [--seconds 6]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import statistics
import sys
import tempfile
import threading
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def scenario_text(n: int) -> str:
    lanes = n - 4
    height = 2.0 + 1.2 * lanes
    rows = ["format = 1", f'name = "live_{n}"', "seed = 0", "duration = 600.0",
            "deadlock_timeout = 60.0", "dt = 0.05", "", "[world]",
            f"bounds = [0.0, 0.0, 80.0, {height:.1f}]", "", "[coordination]", "margin = 0.1", ""]
    for k in range(lanes):
        y = 1.0 + 1.2 * k
        a, b = (2.0, 78.0) if k % 2 == 0 else (78.0, 2.0)
        rows += ["[[robots]]", f'id = "r{k:03d}"', f"waypoints = [[{a}, {y:.2f}], [{b}, {y:.2f}]]",
                 "radius = 0.3", "speed = 0.4", 'vehicle = {kind = "diff"}', ""]
    for j, x in enumerate((15.0, 32.0, 48.0, 65.0)):
        rows += ["[[robots]]", f'id = "x{j}"', f"waypoints = [[{x}, 0.5], [{x}, {height - 0.5:.1f}]]",
                 "radius = 0.3", "speed = 0.5", 'vehicle = {kind = "diff"}', ""]
    return "\n".join(rows)


def _thread_cpu(native_id: int) -> float:
    import psutil

    for t in psutil.Process().threads():
        if t.id == native_id:
            return t.user_time + t.system_time
    return 0.0


def measure(path: str, mode: str, seconds: float) -> dict:
    import psutil

    from sim2d.live.hub import Hub
    from sim2d.live.server import LiveRun, LiveServer
    from sim2d.runner import Run
    from sim2d.scenario import load_scenario

    scn = load_scenario(path)
    run = Run(scn)
    hub = Hub()
    server = None if mode == "baseline" else LiveServer(hub, port=0).start()
    live = LiveRun(hub, run, realtime_factor=1.0)
    publish_ms = []
    if mode != "baseline":
        for _ in range(5):
            t0 = time.perf_counter()
            live.publish()
            publish_ms.append(1e3 * (time.perf_counter() - t0))
    frame_bytes = len(hub.latest()[3])
    stop = threading.Event()
    got = {"frames": 0, "fps": None}

    def ws_client():
        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{server.port}/ws", open_timeout=20, max_size=2**24) as ws:
            t_first = None
            while not stop.is_set():
                try:
                    m = ws.recv(timeout=1.0)
                except TimeoutError:
                    continue
                if '"type":"frame"' in m[:40]:
                    got["frames"] += 1
                    t_first = t_first or time.perf_counter()
            got["fps"] = (got["frames"] - 1) / (time.perf_counter() - t_first) if t_first else 0

    browser = pw = page = None
    client = None
    if mode == "served":
        client = threading.Thread(target=ws_client, daemon=True)
        client.start()
    elif mode == "page":
        from playwright.sync_api import sync_playwright

        pw = sync_playwright().start()
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=[
            "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync"])
        page = browser.new_page(viewport={"width": 1200, "height": 800})
        page.goto(server.url)
        page.wait_for_function("() => window.__cpad_state && window.__cpad_state.frames >= 1",
                               timeout=60_000)
    proc = psutil.Process()
    cpu0, wall0 = proc.cpu_times(), time.perf_counter()
    srv0 = _thread_cpu(server._thread.native_id) if server else 0.0
    steps = 0
    while time.perf_counter() - wall0 < seconds and not run.done():
        run.step()
        live(run)
        steps += 1
    wall = time.perf_counter() - wall0
    cpu1 = proc.cpu_times()
    srv = (_thread_cpu(server._thread.native_id) - srv0) if server else 0.0
    cpu = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    out = {"sim_s": round(run.t, 2), "wall_s": round(wall, 2), "cpu_share": round(cpu / wall, 3),
           "server_thread_cpu_share": round(srv / wall, 3)}
    if mode == "page":
        out["page_fps"] = round(page.evaluate("() => window.__cpad_state.fps"), 1)
        browser.close()
        pw.stop()
    stop.set()
    if client is not None:
        client.join(5)
        out["ws_fps"] = round(got["fps"] or 0.0, 1)
    if publish_ms:
        out["publish_ms"] = round(statistics.median(publish_ms), 2)
        out["frame_bytes"] = frame_bytes
    if server:
        server.stop()
    run.close()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", type=int, nargs="+", default=[50, 200])
    ap.add_argument("--seconds", type=float, default=6.0)
    args = ap.parse_args(argv)
    results = {}
    with tempfile.TemporaryDirectory() as d:
        for n in args.robots:
            p = os.path.join(d, f"live_{n}.toml")
            pathlib.Path(p).write_text(scenario_text(n))
            row = {}
            for mode in ("baseline", "served", "page"):
                if mode == "page" and not os.path.exists("/usr/bin/chromium"):
                    row[mode] = {"skipped": "no /usr/bin/chromium"}
                    continue
                row[mode] = measure(p, mode, args.seconds)
                print(f"{n} robots, {mode}: {row[mode]}", file=sys.stderr)
            base = row["baseline"]["cpu_share"]
            for mode in ("served", "page"):
                if "cpu_share" in row[mode]:
                    row[mode]["cpu_vs_baseline"] = round(row[mode]["cpu_share"] / base, 2) \
                        if base > 0 else math.inf
            results[str(n)] = row
    print(json.dumps({"benchmark": "live", "seconds": args.seconds, "results": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
