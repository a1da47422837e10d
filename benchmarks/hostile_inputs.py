"""Bad inputs, as a hostile but realistic user would give them: does each get a clean error?

    python benchmarks/hostile_inputs.py [--timeout 30] [--jobs 2] [--only SUBSTRING]

Every case runs in its own subprocess (``--case NAME``) with a wall-clock timeout and a memory
cap (``RLIMIT_AS`` 4 GB) and is classified as

- ``clean``: refused with exit code 2 (a CLI) or an error of cpad's classes (the Python API),
  one line on stderr, no traceback; ``cpad plan`` exiting 3 (a blocking problem reported) is a
  clean refusal too;
- ``traceback``: any other exception, a crash or a memory error;
- ``hang``: still running at the timeout;
- ``accepted``: it ran. Each case says whether accepting it is right (``ok``) or nonsense
  (``nonsense``: a failure). An accepted scenario is then run (``cpad run``, with the same
  timeout): ``deadlock`` when the run ends in one, ``hang`` when it does not end.

The last stdout line is one JSON object: the counts, the failures by name, and as the
baseline the same counts for the cases expected to be refused.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import resource
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor

ROOT = pathlib.Path(__file__).resolve().parents[1]
MEM_CAP = 4 << 30

# ----------------------------------------------------------------------------------------------
# TOML writing (inline tables only: enough for any scenario, and NaN/inf are plain floats)
# ----------------------------------------------------------------------------------------------


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def toml(doc: dict) -> str:
    return "".join(f"{json.dumps(k)} = {toml_value(v)}\n" for k, v in doc.items())


def base() -> dict:
    """examples/fig9_corridor.toml as a dict (shortened to 90 s)."""
    return {
        "format": 1, "name": "fig9", "seed": 0, "duration": 90.0, "deadlock_timeout": 15.0,
        "world": {"bounds": [0.0, 0.0, 46.0, 24.0],
                  "walls": [{"name": "corridor_north", "from": [12, 13.4], "to": [30, 13.4],
                             "thickness": 0.4},
                            {"name": "corridor_south", "from": [12, 10.6], "to": [30, 10.6],
                             "thickness": 0.4}],
                  "obstacles": [{"name": "hill_north",
                                 "polygon": [[12, 13.6], [30, 13.6], [30, 22], [12, 22]]},
                                {"name": "hill_south",
                                 "polygon": [[12, 2], [30, 2], [30, 10.4], [12, 10.4]]}]},
        "coordination": {"margin": 0.25, "hard": [{"before": "A1", "after": "A2", "s": 16.0}],
                         "convoys": [{"leader": "A1", "follower": "A2", "gap": 1.5}]},
        "robots": [
            {"id": "A1", "waypoints": [[2, 20], [6, 12], [32, 12], [42, 20]], "radius": 0.55,
             "speed": 1.5, "vehicle": {"kind": "bicycle", "wheelbase": 0.9,
                                       "min_turning_radius": 1.6}},
            {"id": "A2", "waypoints": [[5, 6], [9, 12], [32, 12], [38, 5]], "radius": 0.55,
             "speed": 1.5, "vehicle": {"kind": "bicycle", "wheelbase": 0.9,
                                       "min_turning_radius": 1.6}}],
    }


def open_world() -> dict:
    """Two robots crossing in an empty 40 x 40 m world (fast to run)."""
    return {"format": 1, "name": "open", "duration": 80.0, "deadlock_timeout": 15.0,
            "world": {"bounds": [0.0, 0.0, 40.0, 40.0]},
            "robots": [{"id": "A", "waypoints": [[5, 20], [35, 20]], "radius": 0.5},
                       {"id": "B", "waypoints": [[20, 5], [20, 35]], "radius": 0.5}]}


def edit(doc: dict, path: str, value) -> dict:
    """``doc`` with ``path`` ("robots[0].vehicle.kind") set to ``value`` (DEL: removed)."""
    import copy
    import re

    d = copy.deepcopy(doc)
    parts = [int(m[1]) if m[1] else m[2] for m in re.finditer(r"\[(\d+)\]|([^.\[\]]+)", path)]
    node = d
    for p in parts[:-1]:
        if isinstance(p, str) and p not in node:
            node[p] = {}
        node = node[p]
    if value is DEL:
        del node[parts[-1]]
    else:
        node[parts[-1]] = value
    return d


DEL = object()

# ----------------------------------------------------------------------------------------------
# the cases: (name, kind, payload, expect); kind "cli" (argv, with {T} the case folder and
# {F} the scenario file), "scn" (a scenario dict or text: `cpad plan`, then `cpad run` when
# accepted), "py" (Python source run in the child; {T} the folder)
# ----------------------------------------------------------------------------------------------

CASES: list[tuple[str, str, object, str]] = []


#: inputs that look odd but mean something (judged after the first run): accepting them is right
#: so long as they run without a deadlock
REASONABLE = {"convoy/gap-huge", "robot/vehicle.min_turning_radius=1e-09",
              "robot/lidar={'max_range': 1000000.0}", "world/map-resolution-tiny",
              "people/rate=1e-09", "plan/utf8-bom",
              # a person standing still is a real observation; frame numbers are only an order
              "paths-learn/ucy-all-same-point", "paths-learn/ucy-negative-frames",
              # a recording cut short (a crash, a full disk) replays up to the cut, with a warning
              "replay/truncated"}


def case(name: str, kind: str, payload, expect: str = "nonsense", files: dict | None = None):
    expect = "ok" if name in REASONABLE else expect
    CASES.append((name, kind, {"payload": payload, "files": files or {}}, expect))


EX = str(ROOT / "examples" / "fig9_corridor.toml")
FOUR = str(ROOT / "examples" / "four_way.toml")
UCY_OK = "".join(f"{f} {p} {1.0 + 0.05 * f + p} {2.0 + 0.01 * f}\n" for f in range(0, 400, 10)
                 for p in (1, 2))


def _cli_cases() -> None:
    c = lambda name, argv, expect="nonsense", files=None: case(name, "cli", argv, expect, files)  # noqa: E731
    # files given where a scenario is expected
    c("plan/missing", ["plan", "{T}/nope.toml"])
    # files without an end (issue 24) and seeds no subcommand takes
    c("fleet/dev-zero", ["fleet", "/dev/zero"])
    c("fleet/seed-negative", ["fleet", EX, "--seed", "-1"])
    c("fleet/seed-1e23", ["fleet", EX, "--seed", str(10**23)])
    c("node/coord-dev-zero", ["node", "arbiter", "--coord", "/dev/zero", "--connect",
                              "tcp/127.0.0.1:9"])
    c("plan/directory", ["plan", "{T}"])
    c("plan/empty", ["plan", "{T}/e.toml"], files={"e.toml": b""})
    c("plan/binary", ["plan", "{T}/b.toml"], files={"b.toml": bytes(range(256)) * 8})
    c("plan/latin1", ["plan", "{T}/l.toml"], files={"l.toml": 'format = 1\nname = "caf\xe9"\n'
                                                   .encode("latin-1")})
    c("plan/truncated", ["plan", "{T}/t.toml"],
      files={"t.toml": pathlib.Path(EX).read_bytes()[:700]})
    c("plan/json-doc", ["plan", "{T}/x.json"], files={"x.json": b'{"robots": {}, "regions": []}'})
    c("plan/utf8-bom", ["plan", "{T}/bom.toml"],
      files={"bom.toml": b"\xef\xbb\xbf" + pathlib.Path(EX).read_bytes()})
    c("plan/png-missing-dir", ["plan", EX, "--png", "{T}/no/dir/x.png"])
    c("plan/png-is-dir", ["plan", EX, "--png", "{T}"])
    c("plan/png-bad-suffix", ["plan", EX, "--png", "{T}/x.docx"])
    c("plan/json-unwritable", ["plan", EX, "--json", "/proc/cpad_hostile.json"])
    c("plan/unknown-option", ["plan", EX, "--frobnicate"])
    c("plan/no-arg", ["plan"])
    c("cpad/no-command", [])
    c("cpad/unknown-command", ["explode"])
    for v in ("-1", "nan", "1.5", "99999999999999", "", "0x10"):
        c(f"run/seed={v!r}", ["run", EX, "--seed", v])
    c("run/policy-bogus", ["run", EX, "--policy", "chaos"])
    for v in ("0", "nan", "inf", "-2", "1e9"):
        c(f"run/speed={v}", ["run", EX, "--gif", "{T}/x.gif", "--speed", v])
    c("run/record-dir", ["run", EX, "--record", "{T}"])
    c("run/record-missing-dir", ["run", EX, "--record", "{T}/a/b.mcap"])
    c("run/json-missing-dir", ["run", EX, "--json", "{T}/a/b.json"])
    c("run/mp4-missing-dir", ["run", EX, "--mp4", "{T}/a/b.mp4"])
    for v in ("0", "-1", "nan", "1e9", "10000000"):
        c(f"sweep/seeds={v}", ["sweep", EX, "--seeds", v])
    for v in ("0", "-1", "1000", "two"):
        c(f"sweep/jobs={v}", ["sweep", EX, "--jobs", v])
    c("sweep/first-seed=-5", ["sweep", EX, "--first-seed", "-5"])
    c("sweep/first-seed-huge", ["sweep", EX, "--first-seed", str(2**40)])
    c("sweep/csv-dir", ["sweep", EX, "--csv", "{T}"])
    c("sweep/png-missing-dir", ["sweep", EX, "--png", "{T}/x/y.png"])
    # replay
    c("replay/missing", ["replay", "{T}/none.mcap"])
    c("replay/directory", ["replay", "{T}"])
    c("replay/empty", ["replay", "{T}/e.mcap"], files={"e.mcap": b""})
    c("replay/random", ["replay", "{T}/r.mcap"], files={"r.mcap": os.urandom(5000)})
    c("replay/text", ["replay", "{T}/t.mcap"], files={"t.mcap": b"hello world\n" * 100})
    c("replay/magic-only", ["replay", "{T}/m.mcap"], files={"m.mcap": b"\x89MCAP0\r\n"})
    c("replay/magic-garbage", ["replay", "{T}/g.mcap"],
      files={"g.mcap": b"\x89MCAP0\r\n" + os.urandom(3000)})
    c("replay/truncated", ["replay", "{T}/rec.mcap"], files={"rec.mcap": "RECORDING:0.5"})
    c("replay/truncated-tiny", ["replay", "{T}/rec.mcap"], files={"rec.mcap": "RECORDING:0.05"})
    c("replay/bitflips", ["replay", "{T}/rec.mcap"], files={"rec.mcap": "RECORDING:flip"})
    c("replay/png-missing-dir", ["replay", "{T}/rec.mcap", "--png", "{T}/q/x.png"],
      files={"rec.mcap": "RECORDING:1"})
    c("replay/speed-nan", ["replay", "{T}/rec.mcap", "--gif", "{T}/x.gif", "--speed", "nan"],
      files={"rec.mcap": "RECORDING:1"})
    c("replay/observation-log", ["replay", "{T}/obs.mcap"], files={"obs.mcap": "OBSLOG"})
    # schema
    c("schema/bogus", ["schema", "coordination-xml"])
    c("schema/out-dir", ["schema", "scenario", "--out", "{T}"])
    # paths learn: pedestrian files broken every way
    ucy = {
        "3-columns": "0 1 2.0\n10 1 2.5\n",
        "5-columns": "0 1 2.0 3.0 4.0\n",
        "nan": "0 1 nan 2\n10 1 1 2\n",
        "inf": "0 1 inf 2\n10 1 1 2\n",
        "words": "frame ped x y\n0 1 1 2\n",
        "duplicate": "0 1 1 2\n0 1 1 2\n",
        "huge-coord": "0 1 1e300 2\n10 1 1 2\n",
        "float-id": "0 1.5 1 2\n10 1.5 1 2\n",
        "empty": "",
        "blank-lines": "\n\n   \n",
        "one-sample-each": "0 1 1 2\n0 2 3 4\n",
        "all-same-point": "".join(f"{f} 1 1.0 1.0\n" for f in range(0, 400, 10)),
        "frame-huge": "1e15 1 1 2\n2e15 1 2 2\n",
        "negative-frames": "-10 1 1 2\n-20 1 2 2\n",
    }
    for k, v in ucy.items():
        c(f"paths-learn/ucy-{k}", ["paths", "learn", "{T}/crowds.txt", "--out", "{T}/m.json"],
          files={"crowds.txt": v.encode()})
    c("paths-learn/ucy-latin1", ["paths", "learn", "{T}/crowds.txt", "--out", "{T}/m.json"],
      files={"crowds.txt": "0 1 1 2 # caf\xe9\n".encode("latin-1")})
    c("paths-learn/ucy-binary", ["paths", "learn", "{T}/crowds.txt", "--out", "{T}/m.json"],
      files={"crowds.txt": bytes(range(1, 256))})
    c("paths-learn/ucy-truncated-utf8", ["paths", "learn", "{T}/crowds.txt", "--out",
                                         "{T}/m.json"], files={"crowds.txt": b"0 1 1 2 \xe2\x82"})
    obsmat = {
        "short-row": "1 1 2 3\n",
        "nan": "1 1 nan 0 2 0 0 0\n2 1 1 0 2 0 0 0\n",
        "text": "a b c d e f g h\n",
        "empty": "",
        "huge": "1 1 1e200 0 2 0 0 0\n2 1 1 0 2 0 0 0\n",
    }
    for k, v in obsmat.items():
        c(f"paths-learn/obsmat-{k}", ["paths", "learn", "{T}/obsmat.txt", "--out", "{T}/m.json"],
          files={"obsmat.txt": v.encode()})
    edin = {
        "no-bracket": "TRACK.R1=[[1 2 3];[4 5 6];\n",
        "two-numbers": "TRACK.R1=[[1 2];[4 5]];\n",
        "nan": "TRACK.R1=[[nan 2 3];[4 5 6]];\n",
        "garbage": "hello\nworld\n",
        "empty": "",
        "negative-frames": "TRACK.R1=[" + ";".join(f"[{100 + i} 100 {-i}]" for i in range(30)) + "];\n",
        "huge-px": "TRACK.R1=[" + ";".join(f"[{1e300} 100 {i}]" for i in range(30)) + "];\n",
    }
    for k, v in edin.items():
        c(f"paths-learn/edinburgh-{k}", ["paths", "learn", "{T}/tracks.24Aug.txt", "--out",
                                         "{T}/m.json"], files={"tracks.24Aug.txt": v.encode()})
    learn = ["paths", "learn", "{T}/crowds.txt", "--out", "{T}/m.json"]
    ok = {"crowds.txt": UCY_OK.encode()}
    for opt, v in (("--bounds", "1,2,3"), ("--bounds", "nan,0,1,1"), ("--bounds", "5,5,1,1"),
                   ("--bounds", "0,0,1e300,1e300"), ("--pad", "-1"), ("--pad", "inf"),
                   ("--scale", "0"), ("--merge-threshold", "1"), ("--max-dt", "inf"),
                   ("--min-width", "1e-300"), ("--max-extent", "1e300"), ("--forget-time", "nan"),
                   ("--pad", "1e300")):
        c(f"paths-learn/{opt}={v}", learn + [f"{opt}={v}"], files=ok)
    c("paths-learn/out-dir", ["paths", "learn", "{T}/crowds.txt", "--out", "{T}"], files=ok)
    c("paths-learn/kinds-on-ucy", learn + ["--kinds", "robot"], files=ok)
    c("paths-learn/many-inputs-one-bad", ["paths", "learn", "{T}/crowds.txt", "{T}/bad.txt",
                                          "--out", "{T}/m.json"],
      files={**ok, "bad.txt": b"0 1 x y\n"})
    # paths show / check: models and networks broken
    models = {"not-json": b"{{{", "list": b"[1, 2, 3]", "empty-object": b"{}",
              "null": b"null", "wrong-types": b'{"bounds": "everywhere", "kernels": 5}',
              "deep": b"[" * 100000 + b"]" * 100000}
    for k, v in models.items():
        c(f"paths-show/model-{k}", ["paths", "show", "{T}/m.json"], files={"m.json": v})
    c("paths-show/lanes=-1", ["paths", "show", "{T}/m.json", "--lanes", "-1"],
      files={"m.json": b"{}"})
    for k, v in (("one-point", "1,2"), ("words", "a,b c,d"), ("nan", "nan,0 1,1"),
                 ("zero-length", "0,0 0,0"), ("huge", "0,0 1e300,0"), ("three-coords", "0,0,0 1,1,1")):
        c(f"paths-check/path-{k}", ["paths", "check", "{T}/m.json", "--path", v],
          files={"m.json": "MODEL"})
    c("paths-check/horizon=0", ["paths", "check", "{T}/m.json", "--path", "0,0 5,0",
                                "--horizon", "0"], files={"m.json": "MODEL"})
    c("paths-check/stride-tiny", ["paths", "check", "{T}/m.json", "--path", "0,0 900000,0",
                                  "--stride", "1e-6"], files={"m.json": "MODEL"})
    c("paths-check/network-bad", ["paths", "check", "{T}/m.json", "--path", "0,0 5,0",
                                  "--network", "{T}/n.json"],
      files={"m.json": "MODEL", "n.json": b'{"weights": "x"}'})
    # perceive
    c("perceive/missing-video", ["perceive", "{T}/v.mp4", "--homography", "{T}/H.txt", "--out",
                                 "{T}/o.mcap"], files={"H.txt": b"1 0 0\n0 1 0\n0 0 1\n"})
    for k, v in (("two-rows", b"1 0 0\n0 1 0\n"), ("singular", b"0 0 0\n0 0 0\n0 0 0\n"),
                 ("nan", b"nan 0 0\n0 1 0\n0 0 1\n"), ("words", b"a b c\nd e f\ng h i\n")):
        c(f"perceive/homography-{k}", ["perceive", "{T}/v.mp4", "--homography", "{T}/H.txt",
                                       "--out", "{T}/o.mcap"],
          files={"H.txt": v, "v.mp4": b"not a video" * 100})
    c("perceive/not-a-video", ["perceive", "{T}/v.mp4", "--homography", "{T}/H.txt", "--out",
                               "{T}/o.mcap"],
      files={"H.txt": b"1 0 0\n0 1 0\n0 0 1\n", "v.mp4": os.urandom(4096)})
    c("perceive/fps=nan", ["perceive", "{T}/v.mp4", "--homography", "{T}/H.txt", "--out",
                           "{T}/o.mcap", "--fps", "nan"],
      files={"H.txt": b"1 0 0\n0 1 0\n0 0 1\n", "v.mp4": b"x"})
    # fleet (Coordination JSON read by the CLI)
    for k, v in (("list", b"[1, 2]"), ("empty-object", b"{}"), ("no-regions", b'{"robots": {}}'),
                 ("not-json", b"{"), ("latin1", '{"a": "caf\xe9"}'.encode("latin-1"))):
        c(f"fleet/coordination-{k}", ["fleet", "{T}/c.json", "--kinematic"], files={"c.json": v})
    c("fleet/delay=inf", ["fleet", EX, "--kinematic", "--delay", "inf"])
    c("fleet/delay=nan", ["fleet", EX, "--kinematic", "--delay", "nan"])
    c("fleet/loss=2", ["fleet", EX, "--kinematic", "--loss", "2"])
    c("fleet/wall-timeout=-1", ["fleet", EX, "--kinematic", "--wall-timeout", "-1"])


def _scenario_cases() -> None:
    s = lambda name, doc, expect="nonsense", files=None: case(name, "scn", doc, expect, files)  # noqa: E731
    B = base()
    s("fig9/as-given", B, "ok")
    # convoys and hard precedences: cycles, self-references, contradictions
    s("convoy/cycle", edit(B, "coordination.convoys", [{"leader": "A2", "follower": "A1"},
                                                       {"leader": "A1", "follower": "A2"}]))
    s("convoy/cycle-no-hard", edit(edit(B, "coordination.hard", []), "coordination.convoys",
                                   [{"leader": "A2", "follower": "A1"},
                                    {"leader": "A1", "follower": "A2"}]))
    s("convoy/self", edit(B, "coordination.convoys", [{"leader": "A1", "follower": "A1"}]))
    s("convoy/unknown", edit(B, "coordination.convoys", [{"leader": "A9", "follower": "A1"}]))
    s("convoy/duplicate", edit(B, "coordination.convoys", [{"leader": "A1", "follower": "A2"}] * 2))
    s("convoy/gap-nan", edit(B, "coordination.convoys[0].gap", math.nan))
    s("convoy/gap-huge", edit(B, "coordination.convoys[0].gap", 1e6))
    s("convoy/against-hard", edit(B, "coordination.convoys", [{"leader": "A2", "follower": "A1"}]))
    s("convoy/reversed-no-hard", edit(edit(B, "coordination.hard", []), "coordination.convoys",
                                      [{"leader": "A2", "follower": "A1"}]), "ok")
    s("convoy/two-followers-one-leader", edit(
        edit(B, "robots", B["robots"] + [dict(B["robots"][1], id="A3",
                                              waypoints=[[3, 4], [9, 12], [32, 12], [40, 4]])]),
        "coordination.convoys", [{"leader": "A1", "follower": "A2"},
                                 {"leader": "A1", "follower": "A3"}]), "ok")
    s("hard/self", edit(B, "coordination.hard", [{"before": "A1", "after": "A1"}]))
    s("hard/cycle", edit(B, "coordination.hard", [{"before": "A1", "after": "A2"},
                                                  {"before": "A2", "after": "A1"}]))
    s("hard/unknown", edit(B, "coordination.hard", [{"before": "A1", "after": "Z"}]))
    s("hard/s-negative", edit(B, "coordination.hard[0].s", -1.0))
    s("hard/s-beyond-path", edit(B, "coordination.hard[0].s", 10000.0))
    s("hard/s-nan", edit(B, "coordination.hard[0].s", math.nan))
    s("priorities/unknown", edit(B, "coordination.priorities", ["A1", "Q"]))
    s("priorities/twice", edit(B, "coordination.priorities", ["A1", "A1"]))
    s("priorities/not-list", edit(B, "coordination.priorities", "A1"))
    s("priorities/against-hard", edit(B, "coordination.priorities", ["A2", "A1"]), "ok")
    s("coordination/margin-nan", edit(B, "coordination.margin", math.nan))
    s("coordination/margin-negative", edit(B, "coordination.margin", -0.5))
    s("coordination/margin-huge", edit(B, "coordination.margin", 1e5))
    s("coordination/stopping-inf", edit(B, "coordination.stopping_distance", math.inf))
    s("coordination/policy-bogus", edit(B, "coordination.policy", "chaos"))
    s("coordination/unknown-key", edit(B, "coordination.marign", 0.3))
    # robots
    s("robots/share-start", edit(B, "robots[1].waypoints", [[2, 20], [6, 12], [32, 12], [38, 5]]))
    s("robots/share-goal", edit(B, "robots[1].waypoints", [[5, 6], [9, 12], [32, 12], [42, 20]]))
    s("robots/start-overlap", edit(B, "robots[1].waypoints", [[2.5, 20], [6, 12], [32, 12], [38, 5]]))
    s("robots/goal-in-obstacle", edit(edit(B, "robots[0].waypoints", DEL), "robots[0]",
                                      {"id": "A1", "start": [2, 20], "goal": [20, 18]}))
    s("robots/start-goal-same", edit(B, "robots[0]", {"id": "A1", "start": [2, 20], "goal": [2, 20]}))
    s("robots/waypoint-in-obstacle", edit(B, "robots[0].waypoints", [[2, 20], [20, 18], [42, 20]]))
    s("robots/zero-length", edit(B, "robots[0].waypoints", [[2, 20], [2, 20]]))
    s("robots/one-point", edit(B, "robots[0].waypoints", [[2, 20]]))
    s("robots/three-coords", edit(B, "robots[0].waypoints", [[2, 20, 0], [6, 12, 0]]))
    s("robots/waypoint-strings", edit(B, "robots[0].waypoints", [["2", "20"], ["6", "12"]]))
    s("robots/outside-bounds", edit(B, "robots[0].waypoints", [[2, 20], [60, 20]]))
    s("robots/100k-waypoints", edit(B, "robots", B["robots"] + [
        {"id": "T", "waypoints": [[38.0 + 4.0 * math.cos(k * 1e-3), 5.0 + 1.0 * math.sin(k * 1e-3)]
                                  for k in range(100_000)], "radius": 0.3}]), "ok")
    s("robots/duplicate-id", edit(B, "robots[1].id", "A1"))
    s("robots/empty-id", edit(B, "robots[1].id", ""))
    s("robots/int-id", edit(B, "robots[1].id", 5))
    s("robots/none", edit(B, "robots", []))
    s("robots/missing", edit(B, "robots", DEL))
    for key, v in (("radius", 0.0), ("radius", math.nan), ("radius", 50.0), ("speed", 0.0),
                   ("speed", 1e9), ("speed", "fast"), ("speed", -1.5), ("start_delay", 1e12),
                   ("start_delay", 1e6), ("start_delay", -3.0),
                   ("vehicle.kind", "tank"), ("vehicle.wheelbase", -1.0),
                   ("vehicle.max_accel", 0.0), ("vehicle.max_decel", math.inf),
                   ("vehicle.min_turning_radius", 1e-9), ("vehicle.min_turning_radius", 1e5),
                   ("vehicle.driver", "warp"), ("vehicle.url", "udp:1.2.3.4:1"),
                   ("vehicle.options", {"x": math.nan}), ("vehicle.wheelbse", 1.0),
                   ("colour", "red"),
                   ("lidar", {"beams": 100_000_000}), ("lidar", {"beams": 0}),
                   ("lidar", {"beams": 1.5}), ("lidar", {"fov_deg": 0.0}),
                   ("lidar", {"fov_deg": 720.0}), ("lidar", {"period": 1e-9}),
                   ("lidar", {"max_range": 1e6}), ("lidar", {"min_range": 20.0}),
                   ("lidar", {"noise": math.nan}), ("lidar", {"beam": 10})):
        s(f"robot/{key}={v!r}"[:60], edit(B, f"robots[0].{key}", v))
    s("robot/max_range-huge-beams-max", edit(B, "robots[0].lidar",
                                             {"beams": 16384, "max_range": 1e6, "period": 1e-4}))
    # time
    for key, v in (("dt", 1e-9), ("dt", 0.0), ("dt", math.nan), ("dt", 5.0), ("duration", 1e12),
                   ("duration", math.nan), ("duration", -1.0), ("duration", 0.0),
                   ("deadlock_timeout", 0.0), ("deadlock_timeout", math.inf),
                   ("seed", -1), ("seed", 2**64), ("seed", 1.5), ("format", 2),
                   ("format", "1"), ("format", DEL), ("name", 5), ("nmae", "x"),
                   ("description", ["a"])):
        s(f"top/{key}={v if v is not DEL else 'missing'!r}"[:60], edit(B, key, v))
    s("top/duration-1e6-dt-1e-4", edit(edit(B, "duration", 1e6), "dt", 1e-4))
    s("top/deadlock-timeout-over-duration", edit(B, "deadlock_timeout", 1e5), "ok")
    # world
    for key, v in (("bounds", [46.0, 24.0, 0.0, 0.0]), ("bounds", [0.0, 0.0, math.nan, 1.0]),
                   ("bounds", [0, 0, 1e300, 1e300]), ("bounds", [0, 0, 46]),
                   ("bounds", DEL), ("boundary", "yes"),
                   ("obstacles[0].polygon", [[12, 13.6], [30, 13.6]]),
                   ("obstacles[0].polygon", [[12, 14], [30, 22], [30, 14], [12, 22]]),
                   ("obstacles[0].polygon", [[12, 14], [12, 14], [12, 14]]),
                   ("walls[0].to", [12, 13.4]), ("walls[0].thickness", 0.0),
                   ("walls[0].thickness", 1e9), ("map", "nothing.yaml"), ("map", "../../etc"),
                   ("map_unknown", "maybe"), ("obstacle", [])):
        s(f"world/{key}={v if v is not DEL else 'missing'!r}"[:60], edit(B, f"world.{key}", v))
    s("world/map-not-yaml", edit(B, "world.map", "m.yaml"), files={"m.yaml": b"\x00\x01garbage"})
    s("world/map-dev-zero", edit(B, "world.map", "/dev/zero"))
    s("robots/footprint-across-the-edge", edit(B, "robots[0].waypoints",
                                               [[0.2, 20], [6, 12], [32, 12], [42, 20]]))
    s("world/map-image-missing", edit(B, "world.map", "m.yaml"),
      files={"m.yaml": b"image: none.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n"
                       b"occupied_thresh: 0.65\nfree_thresh: 0.2\nnegate: 0\n"})
    s("world/map-resolution-tiny", edit(B, "world.map", "m.yaml"),
      files={"m.yaml": b"image: m.pgm\nresolution: 1e-9\norigin: [0, 0, 0]\n"
                       b"occupied_thresh: 0.65\nfree_thresh: 0.2\nnegate: 0\n",
             "m.pgm": b"P5\n2 2\n255\n\x00\xff\xff\x00"})
    # tables never read elsewhere
    s("occupancy/unknown", edit(B, "occupancy", {"resolution": 0.1}))
    s("planning/unknown", edit(B, "planning", {"planer": "rrt"}))
    s("planning/time-limit-nan", edit(B, "planning", {"time_limit": math.nan}))
    s("planning/time-limit-huge", edit(B, "planning", {"time_limit": 1e12}))
    s("motion_structure/unknown", edit(B, "motion_structure", {"enable": True}))
    s("motion_structure/observer-unknown", edit(B, "motion_structure",
                                                {"enabled": True, "observers": ["Z"]}))
    s("motion_structure/period-tiny", edit(B, "motion_structure",
                                           {"enabled": True, "period": 1e-9}))
    s("motion_structure/resolution-tiny", edit(B, "motion_structure",
                                               {"enabled": True, "resolution": 0.01,
                                                "source": "truth"}), "ok")
    # people
    P = {"route": [[2, 2], [40, 2]]}
    for key, v in (("route", [[2, 2]]), ("route", [[2, 2], [2, 2]]), ("rate", 1e9),
                   ("speed", 0.0), ("at_end", "explode"), ("stop_time", -1.0),
                   ("file", "nobody.txt"), ("route", [[2, 2], [1e7, 2]]), ("walk", True),
                   ("rate", 1e-9)):
        s(f"people/{key}={v!r}"[:60], edit(B, "people", [dict(P, **{key: v})]))
    s("people/route-and-file", edit(B, "people", [dict(P, file="x.txt")]))
    s("people/stop-before-start", edit(B, "people", [dict(P, rate=0.5, start_time=10.0,
                                                          stop_time=5.0)]))
    for k, v in (("latin1", "0 1 1 2 caf\xe9\n".encode("latin-1")), ("3-columns", b"0 1 2\n"),
                 ("nan", b"0 1 nan 2\n10 1 1 2\n"), ("empty", b""), ("binary", os.urandom(300))):
        s(f"people/file-{k}", edit(B, "people", [{"file": "crowds.txt"}]),
          files={"crowds.txt": v})
    s("people/file-is-dir", edit(B, "people", [{"file": "."}]))
    # raw text
    s("text/duplicate-key", "format = 1\nformat = 1\n")
    s("text/deep-nesting", "format = 1\nx = " + "[" * 50000 + "]" * 50000 + "\n")
    s("text/huge-string", "format = 1\nname = \"" + "x" * 1000 + "\"\n" + toml(edit(B, "name", DEL)))
    # deadlocks from inputs the builder may accept
    O = open_world()
    s("deadlock/park-on-path", edit(O, "robots[1].waypoints", [[20, 5], [20, 20]]), "ok")
    s("deadlock/head-on-corridor", edit(B, "robots[1].waypoints", [[42, 20], [32, 12], [6, 12],
                                                                    [2, 20]]), "ok")
    s("deadlock/head-on-with-convoy", edit(
        edit(B, "robots[1].waypoints", [[42, 20], [32, 12], [6, 12], [2, 20]]),
        "coordination.hard", []), "ok")
    s("deadlock/swap-positions", edit(O, "robots[1].waypoints", [[35, 20], [5, 20]]), "ok")
    s("deadlock/three-way-cycle", {**O, "robots": [
        {"id": "A", "waypoints": [[5, 20], [35, 20]], "radius": 0.5},
        {"id": "B", "waypoints": [[20, 5], [20, 35]], "radius": 0.5},
        {"id": "C", "waypoints": [[30, 30], [10, 10]], "radius": 0.5}],
        "coordination": {"priorities": ["C", "B", "A"]}}, "ok")
    s("deadlock/start-on-other-path", edit(O, "robots[1].waypoints", [[5, 20.4], [5, 35]]), "ok")
    s("deadlock/convoy-crossing", edit(O, "coordination", {"convoys": [
        {"leader": "A", "follower": "B"}]}), "ok")


def _py_cases() -> None:
    p = lambda name, src, expect="nonsense": case(name, "py", src, expect)  # noqa: E731
    pre = ("import math, cpad\nfrom cpad import Footprint as F\n"
           "P = {'a': [(0, 0), (10, 0)], 'b': [(5, -5), (5, 5)]}\n")
    build = pre + "c = cpad.build(P, {'a': F(0.5), 'b': F(0.5)})\n"
    for k, v in (("margin", "math.nan"), ("margin", "-1"), ("margin", "math.inf"),
                 ("stopping_distance", "math.nan"), ("stopping_distance", "{'a': -1.0, 'b': 1.0}"),
                 ("speeds", "{'a': math.nan, 'b': 1.0}"), ("speeds", "0.0"),
                 ("priorities", "['a', 'zz']"), ("priorities", "['a', 'a']"),
                 ("priorities", "{(0, 1): 'zz'}"), ("priorities", "{99: 'a'}"),
                 ("hard", "[cpad.HardPrecedence('a', 'zz')]"),
                 ("hard", "[cpad.HardPrecedence('a', 'a')]"),
                 ("hard", "[cpad.HardPrecedence('a', 'b'), cpad.HardPrecedence('b', 'a')]"),
                 ("convoys", "[cpad.Convoy('a', 'zz')]"), ("convoys", "[cpad.Convoy('a', 'a')]"),
                 ("convoys", "[cpad.Convoy('a', 'b'), cpad.Convoy('b', 'a')]")):
        p(f"build/{k}={v}"[:60], pre + f"cpad.build(P, {{'a': F(0.5), 'b': F(0.5)}}, {k}={v})\n")
    p("build/path-nan", pre + "cpad.build({'a': [(0, 0), (math.nan, 1)]}, 0.5)\n")
    p("build/path-one-point", pre + "cpad.build({'a': [(0, 0)], 'b': [(1, 1), (2, 2)]}, 0.5)\n")
    p("build/path-zero-length", pre + "cpad.build({'a': [(0, 0), (0, 0)], 'b': [(1, 1), (2, 2)]}, 0.5)\n")
    p("build/path-strings", pre + "cpad.build({'a': 'abc'}, 0.5)\n")
    p("build/footprint-nan", pre + "cpad.build(P, math.nan)\n")
    p("build/footprint-negative", pre + "cpad.build(P, -0.5)\n")
    p("build/footprint-missing", pre + "cpad.build(P, {'a': 0.5})\n")
    p("build/no-robots", pre + "cpad.build({}, 0.5)\n", "ok")
    p("build/paths-not-mapping", pre + "cpad.build([[(0, 0), (1, 1)]], 0.5)\n")
    for k, v in (("list", "'[1,2]'"), ("empty", "'{}'"), ("no-regions", "'{\"robots\": {}}'"),
                 ("not-json", "'{'"), ("null", "'null'"), ("number", "'5'"),
                 ("region-unknown-robot", "DOC.replace('\"b\"', '\"zz\"', 1)"),
                 ("margin-nan", "DOC.replace('\"margin\": ', '\"margin\": NaN, \"_x\": ', 1)"),
                 ("bytes", "b'\\xff\\xfe'"), ("deep", "'[' * 100000 + ']' * 100000")):
        p(f"from_json/{k}", build + "DOC = c.to_json()\nfrom cpad.builder import Coordination\n"
          f"Coordination.from_json({v})\n")
    p("from_json/roundtrip", build + "from cpad.builder import Coordination\n"
      "assert Coordination.from_json(c.to_json()).to_json() == c.to_json()\n", "ok")
    # issue 24: allocations bounded before they happen, arguments checked by every function
    pl = ("import numpy as np\nfrom cpad.planning import FreeSpace, from_timed_paths, "
          "plan_fleet, solve_on_grid\nG = np.ones((6, 6), bool)\n"
          "A = ({'a': (0.5, 0.5)}, {'a': (5.5, 5.5)})\n")
    for k, v in (("freespace-1e6", "plan_fleet(FreeSpace((0, 0, 1e6, 1e6)), {'a': (1, 1)}, "
                                   "{'a': (5, 5)}, 0.5)"),
                 ("seed-str", "plan_fleet(G, *A, 0.3, seed='7')"),
                 ("seed-negative", "plan_fleet(G, *A, 0.3, seed=-1)"),
                 ("solve-time-limit-str", "solve_on_grid(G, *A, 0.3, time_limit='fast')"),
                 ("solve-goal-without-start", "solve_on_grid(G, A[0], {**A[1], 'b': (2.5, 2.5)}, 0.3)"),
                 ("solve-start-without-goal", "solve_on_grid(G, {**A[0], 'b': (2.5, 2.5)}, A[1], 0.3)"),
                 ("timed-places-short", "from_timed_paths({'a': [(0, 0), (1, 0)]}, 0.3, "
                                        "places={'a': [(0, 0)]})"),
                 ("timed-3M-steps", "from_timed_paths({'a': [(0, 0)] * 3_000_000 + [(1, 0)], "
                                    "'b': [(5, 5), (6, 5)]}, 0.3)")):
        p(f"planning/{k}", pl + v + "\n")
    for k, ids in (("none", "None, 'b'"), ("float", "1.5, 'b'"), ("int-and-str", "1, '1'")):
        p(f"build/robot-id-{k}", pre + f"cpad.build(dict(zip(({ids}), [[(0, 0), (5, 0)], "
          "[(2, -2), (2, 2)]])), 0.5)\n")
    mai = ("import pathlib, tempfile\nfrom cpad.planning.movingai import load_map\n"
           "f = pathlib.Path(tempfile.mkdtemp()) / 'x.map'\n")
    p("movingai/width-1e12", mai + "f.write_text('type octile\\nheight 1\\nwidth "
      "1000000000000\\nmap\\n.\\n')\nload_map(f)\n")
    p("movingai/binary", mai + "f.write_bytes(b'type octile\\nheight 1\\n\\xff\\xfe')\nload_map(f)\n")
    for k, v in (("connect_timeout", "math.nan"), ("origin", "(math.nan, 0.0, 0.0)")):
        p(f"mavlink/{k}-nan", f"import math, vehicles\nvehicles.open('mavlink', "
          f"url='udpin:127.0.0.1:9', {k}={v})\n")
    p("from_json/speed-1e308", build + "import json\nfrom cpad.builder import Coordination\n"
      "from cpad.executor import Executor\nd = json.loads(c.to_json())\n"
      "d['robots']['a']['speed'] = 1e308\nExecutor(Coordination.from_json(json.dumps(d))).run()\n")
    arb = build + ("from cpad.runtime import Arbiter, RobotReport as R\n"
                   "a = Arbiter(c)\na.update(0.0, [R('a', 0.0, 0.0), R('b', 0.0, 0.0)])\n")
    for k, v in (("t-nan", "a.update(math.nan, [R('a', 1.0, 1.0)])"),
                 ("t-inf", "a.update(math.inf, [R('a', 1.0, 1.0)])"),
                 ("t-backwards", "a.update(5.0, []); a.update(1.0, [R('a', 1.0, 1.0)])"),
                 ("progress-negative", "a.update(1.0, [R('a', -50.0, 1.0)])"),
                 ("progress-huge", "a.update(1.0, [R('a', 1e9, 1.0)])"),
                 ("progress-nan", "a.update(1.0, [R('a', math.nan, 1.0)])"),
                 ("speed-nan", "a.update(1.0, [R('a', 1.0, math.nan)])"),
                 ("unknown-robot", "a.update(1.0, [R('zz', 1.0, 1.0)])"),
                 ("mode-bogus", "a.update(1.0, [R('a', 1.0, 1.0, mode='flying')])"),
                 ("report-t-nan", "a.update(1.0, [R('a', 1.0, 1.0, t=math.nan)])"),
                 ("not-a-report", "a.update(1.0, [('a', 1.0)])")):
        p(f"arbiter/{k}", arb + v + "\n")
    p("arbiter/policy-bogus", build + "from cpad.runtime import Arbiter\nArbiter(c, policy='chaos')\n")
    ex = build + "from cpad.executor import Executor\n"
    for k, v in (("dt", "0"), ("dt", "math.nan"), ("dt", "-0.1"), ("dt", "1e-9"),
                 ("deadlock_timeout", "math.nan"), ("deadlock_timeout", "-1"),
                 ("speed_range", "(2.0, 1.0)"), ("speed_range", "(0.0, 0.0)"),
                 ("start_delay", "{'a': math.nan}"), ("start_delay", "1e12"),
                 ("pause_rate", "-1"), ("pause_duration", "(5.0, 1.0)"),
                 ("fail", "{'zz': 1.0}"), ("accel", "0"), ("decel", "math.inf"),
                 ("policy", "'chaos'"), ("seed", "-1")):
        p(f"executor/{k}={v}"[:60], ex + f"Executor(c, {k}={v}).run()\n")


_cli_cases()
_scenario_cases()
_py_cases()

# ----------------------------------------------------------------------------------------------
# the child: one case
# ----------------------------------------------------------------------------------------------


def _materialise(tmp: pathlib.Path, files: dict) -> None:
    for name, content in files.items():
        target = tmp / name
        if isinstance(content, str) and content.startswith("RECORDING:"):
            _recording(target, content.split(":", 1)[1])
        elif content == "MODEL":
            target.write_bytes(_model_bytes(tmp))
        elif content == "OBSLOG":
            from perception.mcap_io import McapObservationWriter

            with McapObservationWriter(target) as w:
                w.write(0.0, [])
        else:
            target.write_bytes(content if isinstance(content, bytes) else content.encode())


def _recording(target: pathlib.Path, how: str) -> None:
    """A real recording of a short run, cut to a fraction of its bytes, or with bits flipped."""
    from sim2d.runner import run_scenario
    from sim2d.scenario import parse_scenario

    doc = edit(open_world(), "duration", 6.0)
    src = target.with_suffix(".full.mcap")
    run_scenario(parse_scenario(doc, path=target.with_suffix(".toml")), record=src)
    data = src.read_bytes()
    if how == "flip":
        import random

        rnd = random.Random(0)
        b = bytearray(data)
        for _ in range(200):
            b[rnd.randrange(len(b))] ^= 0xFF
        data = bytes(b)
    else:
        data = data[:int(len(data) * float(how))]
    target.write_bytes(data)


def _model_bytes(tmp: pathlib.Path) -> bytes:
    from motion_structure import VirtualPathModel, load_pedestrians

    f = tmp / "_ucy.txt"
    f.write_text(UCY_OK)
    tr = load_pedestrians(f)
    m = VirtualPathModel(bounds=(0.0, 0.0, 40.0, 10.0))
    m.fit_arrays(tr.t, tr.xy, [tr.size] * len(tr), frame_times=tr.frame_times())
    out = tmp / "_model.json"
    m.save(out)
    return out.read_bytes()


def child(index: int, tmp: pathlib.Path, mode: str) -> int:
    resource.setrlimit(resource.RLIMIT_AS, (MEM_CAP, MEM_CAP))
    name, kind, spec, _ = CASES[index]
    payload = spec["payload"]
    if kind == "py":
        import cpad

        try:
            exec(compile(payload.replace("{T}", str(tmp)), name, "exec"), {})
        except cpad.Error as e:
            print(f"{type(e).__name__}: {' '.join(str(e).split())}", file=sys.stderr)
            return 2
        return 0
    from sim2d.cli import main

    if kind == "scn":
        f = tmp / "scenario.toml"
        argv = [mode, str(f)] + (["-q"] if mode == "run" else [])
    else:
        argv = [a.replace("{T}", str(tmp)) for a in payload]
    return main(argv)


def prepare(index: int, tmp: pathlib.Path) -> None:
    name, kind, spec, _ = CASES[index]
    if kind == "scn":
        p = spec["payload"]
        (tmp / "scenario.toml").write_text(p if isinstance(p, str) else toml(p))
    _materialise(tmp, spec["files"])


# ----------------------------------------------------------------------------------------------
# the parent
# ----------------------------------------------------------------------------------------------


def _spawn(index: int, tmp: pathlib.Path, mode: str, timeout: float) -> tuple[str, int, str, str, float]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), COLUMNS="200")
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, __file__, "--case", str(index), "--tmp", str(tmp),
                            "--mode", mode], capture_output=True, text=True, timeout=timeout,
                           env=env, cwd=tmp, errors="replace")
    except subprocess.TimeoutExpired:
        return "hang", -1, "", "", time.perf_counter() - t0
    wall = time.perf_counter() - t0
    err = p.stderr
    if "Traceback (most recent call last)" in err or p.returncode < 0 or "MemoryError" in err:
        return "traceback", p.returncode, p.stdout, err, wall
    if p.returncode == 2 or (mode == "plan" and p.returncode == 3):
        return "clean", p.returncode, p.stdout, err, wall
    return "accepted", p.returncode, p.stdout, err, wall


def run_case(index: int, timeout: float) -> dict:
    name, kind, spec, expect = CASES[index]
    with tempfile.TemporaryDirectory(prefix="hostile_") as d:
        tmp = pathlib.Path(d)
        try:
            prep = subprocess.run([sys.executable, __file__, "--prepare", str(index), "--tmp", d],
                                  capture_output=True, text=True, timeout=300,
                                  env=dict(os.environ, PYTHONPATH=str(ROOT)))
            if prep.returncode:
                return {"name": name, "result": "setup-failed", "detail": prep.stderr[-300:]}
        except subprocess.TimeoutExpired:
            return {"name": name, "result": "setup-failed", "detail": "setup timed out"}
        mode = "plan" if kind == "scn" else "-"
        res, rc, out, err, wall = _spawn(index, tmp, mode, timeout)
        detail = (err.strip().splitlines() or [""])[-1] if res != "accepted" else ""
        if res == "clean" and rc == 3:
            detail = next((ln.strip() for ln in out.splitlines() if "BLOCKING" in ln), "exit 3")
        if res == "accepted" and kind == "scn":   # run what the builder accepted
            res2, rc2, out2, err2, wall2 = _spawn(index, tmp, "run", timeout * 3)
            wall += wall2
            if res2 == "accepted" and "deadlock: YES" in out2:
                res, detail = "deadlock", "cpad run: deadlock"
            elif res2 == "hang":
                res, detail = "hang", "cpad run did not end"
            elif res2 == "traceback":
                res, detail = "traceback", "cpad run: " + (err2.strip().splitlines() or [""])[-1]
            elif res2 == "clean":   # refused at run time only: clean, but late
                res, detail = "clean", "cpad run: " + (err2.strip().splitlines() or [""])[-1]
            else:
                detail = f"cpad run exit {rc2}"
        if res == "accepted" and expect == "nonsense":
            res = "silent"
        return {"name": name, "kind": kind, "expect": expect, "result": res, "rc": rc,
                "wall_s": round(wall, 2), "detail": detail[:160]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timeout", type=float, default=40.0, help="per case [s]")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", default=None, help="cases whose name contains this")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--case", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--prepare", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--tmp", help=argparse.SUPPRESS)
    ap.add_argument("--mode", default="-", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.prepare is not None:
        prepare(a.prepare, pathlib.Path(a.tmp))
        return 0
    if a.case is not None:
        return child(a.case, pathlib.Path(a.tmp), a.mode)
    idx = [i for i, c in enumerate(CASES) if a.only is None or a.only in c[0]]
    if a.list:
        for i in idx:
            print(i, CASES[i][0], CASES[i][1], CASES[i][3])
        return 0
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=max(1, a.jobs)) as ex:
        rows = list(ex.map(lambda i: run_case(i, a.timeout), idx))
    bad = ("traceback", "hang", "silent", "deadlock", "setup-failed")
    print(f"{'case':<52} {'result':<10} {'wall':>6}  detail")
    for r in rows:
        mark = "!!" if r["result"] in bad else "  "
        print(f"{mark}{r['name']:<50} {r['result']:<10} {r.get('wall_s', 0):>6.1f}  {r['detail']}")
    counts = {k: sum(r["result"] == k for r in rows)
              for k in ("clean", "accepted", "traceback", "hang", "silent", "deadlock",
                        "setup-failed")}
    nonsense = [r for r in rows if r["expect"] == "nonsense"]
    summary = {"cases": len(rows), **counts,
               "failures": {r["name"]: r["result"] for r in rows if r["result"] in bad},
               "refused_ratio": round(sum(r["result"] == "clean" for r in nonsense)
                                      / max(1, len(nonsense)), 3),
               "wall_s": round(time.perf_counter() - t0, 1)}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
