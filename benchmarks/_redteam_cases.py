"""The hostile cases of benchmarks/redteam_certificate.py: generators (each returns a
JSON-able spec from a numpy Generator) and the one-field tampering of documents."""

from __future__ import annotations

import copy
import math

import numpy as np

import cpad

def _pt(rng, lo=0.0, hi=10.0):
    return [round(float(rng.uniform(lo, hi)), 3), round(float(rng.uniform(lo, hi)), 3)]


def gen_build(rng) -> dict:
    n = int(rng.integers(2, 5))
    paths = {}
    style = str(rng.choice(["random", "cross", "parallel", "same", "endpoint", "degenerate",
                            "identical"]))
    for k in range(n):
        m = int(rng.integers(2, 5))
        if style == "parallel":
            y = round(float(rng.uniform(0, 2)), 3)
            dy = round(float(rng.uniform(-0.3, 0.3)), 3)
            p = [[0.0, y], [10.0, y + dy]] if rng.random() < 0.7 else [[10.0, y + dy], [0.0, y]]
        elif style == "same":
            y = round(float(rng.uniform(-0.5, 0.5)), 3)
            x0 = round(float(rng.uniform(-3, 3)), 3)
            p = [[x0, y], [x0 + 8, y], [x0 + 10, y + float(rng.choice([-3, 0, 3]))]]
        elif style == "cross":
            a = float(rng.uniform(0, math.pi))
            c = _pt(rng, 3, 7)
            L = float(rng.uniform(3, 8))
            p = [[round(c[0] - L * math.cos(a), 3), round(c[1] - L * math.sin(a), 3)],
                 [round(c[0] + L * math.cos(a), 3), round(c[1] + L * math.sin(a), 3)]]
        else:
            p = [_pt(rng) for _ in range(m)]
        if style == "endpoint" and k > 0 and paths:
            other = paths[f"r{int(rng.integers(0, k))}"]
            q = other[int(rng.integers(0, len(other)))] if rng.random() < 0.5 else \
                [(other[0][0] + other[-1][0]) / 2, (other[0][1] + other[-1][1]) / 2]
            if rng.random() < 0.5:
                p[0] = list(q)
            else:
                p[-1] = list(q)
        if style == "identical" and k > 0:
            p = copy.deepcopy(paths["r0"])
            if rng.random() < 0.5:
                p.reverse()
            p = [[x + float(rng.choice([0.0, 0.1, 0.5])), y] for x, y in p]
        if style == "degenerate":
            j = int(rng.integers(0, len(p)))
            p.insert(j, list(p[j]))                     # a repeated point: zero-length segment
        paths[f"r{k}"] = p
    radius = float(rng.choice([0.01, 0.05, 0.3, 0.5, 1.0, 3.0]))
    if rng.random() < 0.3:   # footprints of their own
        radius = {r: float(rng.choice([0.05, 0.3, 0.5, 1.0])) for r in paths}
    robots = list(paths)
    convoys = [[robots[0], robots[1], float(rng.choice([0.0, 0.3, 1.0]))]] \
        if style == "same" and rng.random() < 0.5 else []
    return {"family": "build", "paths": paths, "radius": radius, "convoys": convoys,
            "plan_order": bool(rng.random() < 0.2),
            "follow": bool(rng.random() < 0.3), "margin": float(rng.choice([0.0, 0.2, 0.5])),
            "stopping": float(rng.choice([0.0, 0.5, 2.0]))}


def gen_timed(rng) -> dict:
    n = int(rng.integers(2, 5))
    G = int(rng.integers(3, 6))
    plans = {}
    moves = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)]
    kind = str(rng.choice(["walk", "chain", "swap", "parked", "rotate"]))
    for k in range(n):
        if kind == "chain":   # a following chain along a row
            x, y = k, 0
            pts = [(x, y)]
            for _ in range(int(rng.integers(2, 6))):
                x = min(x + 1, G + n)
                pts.append((x, y))
            pts = [(px, py) for px, py in pts]
        elif kind == "rotate" and n >= 2:  # robots rotating around a 2x2 block
            cyc = [(0, 0), (1, 0), (1, 1), (0, 1)]
            start = k % 4
            steps = int(rng.integers(1, 5))
            pts = [cyc[(start + t) % 4] for t in range(steps + 1)]
        else:
            x, y = int(rng.integers(0, G)), int(rng.integers(0, G))
            pts = [(x, y)]
            if not (kind == "parked" and k == 0):
                for _ in range(int(rng.integers(0, 8))):
                    r = rng.random()
                    dx, dy = (2, 0) if r < 0.07 else (0, 2) if r < 0.1 else \
                        (1, 1) if r < 0.13 else moves[int(rng.integers(0, 5))]
                    x, y = min(max(x + dx, 0), G - 1), min(max(y + dy, 0), G - 1)
                    pts.append((x, y))
        if kind == "swap" and k == 1:
            pts = list(reversed(plans["r0"]))
        pts = [[float(px), float(py)] for px, py in pts]
        if rng.random() < 0.2:    # off its cell centre
            off = float(rng.choice([0.05, 0.1, 0.2, 0.3]))
            ax = int(rng.integers(0, 2))
            for p in pts:
                p[ax] += off
        plans[f"r{k}"] = pts
    cell = float(rng.choice([1.0, 1.0, 0.5, 2.0]))
    if cell != 1.0:
        plans = {r: [[x * cell, y * cell] for x, y in p] for r, p in plans.items()}
    return {"family": "timed", "plans": plans,
            "radius": float(rng.choice([0.2, 0.3, 0.45, 0.5])) * cell,
            "trail": bool(rng.random() < 0.5), "margin": float(rng.choice([0.0, 0.05, 0.2])),
            "stopping": float(rng.choice([0.0, 0.25, 0.5]))}


BASE_SPECS = [
    {"kind": "build", "paths": {"a": [[0, 0], [10, 0]], "b": [[5, -5], [5, 5]],
                                "c": [[0, 2], [10, 2]]}, "radius": 0.5},
    {"kind": "timed", "plans": {"a": [[0, 0], [1, 0], [2, 0]],
                                "b": [[1, -1], [1, -1], [1, -1], [1, 0], [1, 1]]}, "radius": 0.3},
    {"kind": "convoy", "paths": {"L": [[0, 0], [20, 0], [24, 4]],
                                 "F": [[-1.1, 0.05], [20, 0.05], [24, -4]]}, "radius": 0.5},
    {"kind": "build", "paths": {"a": [[0, 0], [5, 0.3]], "b": [[5, -6], [5, 6]]}, "radius": 0.5},
    {"kind": "follow", "paths": {"a": [[0, 0], [10, 0]], "b": [[-3, 0.1], [12, 0.1]],
                                 "c": [[4, -5], [4, 5]]}, "radius": 0.4},
    {"kind": "timed", "plans": {"a": [[0, 0], [1, 0], [2, 0], [3, 0]],
                                "b": [[0, 1], [0, 1], [1, 1], [1, 0], [2, 0], [3, 0], [4, 0]],
                                "c": [[2, 2], [2, 1], [2, 1], [2, 1], [2, 1], [2, 0], [2, -1]]},
     "radius": 0.3},
    {"kind": "nonx", "paths": {"a": [[0, 0], [10, 0]], "b": [[0, 5], [10, 5]]}, "radius": 0.5},
    {"kind": "timed", "plans": {"a": [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0]],
                                "b": [[1, 0], [2, 0], [3, 0], [4, 0], [5, 0]]}, "radius": 0.3},
    {"kind": "timed", "plans": {"a": [[0, 0], [1, 0], [1, 1]], "b": [[1, 0], [1, 1], [0, 1]],
                                "c": [[1, 1], [0, 1], [0, 0]], "d": [[0, 1], [0, 0], [1, 0]]},
     "radius": 0.3},
    {"kind": "build", "paths": {"a": [[0, 0], [10, 0]], "b": [[10, 0.2], [0, 0.2]],
                                "c": [[5, -5], [5, 5]]}, "radius": 0.5},
]


def make_base(spec: dict):
    k = spec["kind"]
    if k == "timed":
        return cpad.from_timed_paths(spec["plans"], spec["radius"]).coordination
    if k == "convoy":
        return cpad.build(spec["paths"], spec["radius"], convoys=[cpad.Convoy("L", "F")])
    if k == "follow":
        return cpad.build(spec["paths"], spec["radius"], follow=True)
    return cpad.build(spec["paths"], spec["radius"])


TAMPERS = ("drop_region", "shrink_region", "move_hold", "raise_bound", "lower_leader_s",
           "swap_trail", "edit_path", "reverse_path", "move_vertex", "grow_radius", "speed",
           "stopping", "margin", "drop_section", "priority", "initial", "convoy_gap",
           "swap_convoy", "drop_forced", "region_kind", "cross_path", "add_trail",
           "trail_region", "dup_region", "region_pair", "widen_region", "follow",
           "follow_gap", "hold_inside", "section_span", "repeat_point", "initial_convoy",
           "drop_trail", "tiny_radius", "trail_rows")


def gen_tamper(rng) -> dict:
    return {"family": "tamper", "base": int(rng.integers(0, len(BASE_SPECS))),
            "op": str(rng.choice(TAMPERS)), "seed": int(rng.integers(0, 2**31))}



def drop_region(d: dict, gone: int) -> None:
    """Remove region ``gone`` (already taken out of ``d["regions"]``) from every place a
    coordination document refers to it: sections (an emptied one goes), checkpoints,
    priorities, trails, precedences, initial owners."""
    for secs in d["sections"].values():
        for s in secs:
            s["regions"] = [x for x in s["regions"] if x != gone]
    d["sections"] = {q: [s for s in v if s["regions"]] for q, v in d["sections"].items()}
    live = {s["id"] for v in d["sections"].values() for s in v}
    d["checkpoints"] = [c for c in d["checkpoints"] if c["section"] in live]
    for c in d["checkpoints"]:
        c["regions"] = [x for x in c["regions"] if x != gone]
    d["priority"].pop(str(gone), None)
    d["trails"] = [t for t in d.get("trails", []) if t["region"] != gone]
    d["hard"] = [h for h in d["hard"] if h["region"] != gone]
    d["forced"] = [h for h in d["forced"] if h["region"] != gone]
    d["initial_owner"].pop(str(gone), None)
    d["initial_convoy"].pop(str(gone), None)

def tamper(d: dict, op: str, seed: int) -> dict:
    """Change ONE field of document ``d`` (a copy) as ``op`` says, the values from ``seed``."""
    rng = np.random.default_rng(seed)
    d = copy.deepcopy(d)
    robots = list(d["robots"])
    r = robots[int(rng.integers(0, len(robots)))]
    if op == "drop_region" and d["regions"]:
        drop_region(d, d["regions"].pop(int(rng.integers(0, len(d["regions"]))))["id"])
        d.pop("plans", None)
    elif op == "shrink_region" and d["regions"]:
        g = d["regions"][int(rng.integers(0, len(d["regions"])))]
        side = "on_a" if rng.random() < 0.5 else "on_b"
        lo, hi = g[side]
        cut = float(rng.uniform(0.05, 0.9)) * (hi - lo)
        g[side] = [lo + cut, hi] if rng.random() < 0.5 else [lo, hi - cut]
    elif op == "move_hold" and d["sections"].get(r):
        s = d["sections"][r][int(rng.integers(0, len(d["sections"][r])))]
        s["hold_s"] = max(0.0, s["hold_s"] + float(rng.uniform(-1.0, 3.0)))
    elif op in ("raise_bound", "lower_leader_s", "swap_trail") and d.get("trails"):
        t = d["trails"][int(rng.integers(0, len(d["trails"])))]
        if op == "raise_bound":
            k = int(rng.integers(0, len(t["bound"])))
            up = float(rng.uniform(0.05, 3.0))
            t["bound"] = [b + up if j >= k else b for j, b in enumerate(t["bound"])]
        elif op == "lower_leader_s":
            down = float(rng.uniform(0.05, 1.0))
            t["leader_s"] = [s - down for s in t["leader_s"]]
        else:
            t["robot"], t["leader"] = t["leader"], t["robot"]
    elif op in ("edit_path", "reverse_path", "move_vertex", "cross_path"):
        path = d["robots"][r]["path"]
        if op == "reverse_path":
            path.reverse()
        elif op == "move_vertex":
            k = int(rng.integers(0, len(path)))
            a = float(rng.uniform(0, 2 * math.pi))
            m = float(rng.uniform(0.1, 2.0))
            path[k] = [path[k][0] + m * math.cos(a), path[k][1] + m * math.sin(a)]
        elif op == "cross_path":    # through another robot's path's middle
            o = d["robots"][robots[(robots.index(r) + 1) % len(robots)]]["path"]
            mid = [(o[0][0] + o[-1][0]) / 2, (o[0][1] + o[-1][1]) / 2]
            d["robots"][r]["path"] = [[mid[0] - 5, mid[1] - 5], [mid[0] + 5, mid[1] + 5]]
        else:
            k = int(rng.integers(0, len(path) + 1))
            path.insert(k, [float(rng.uniform(-2, 12)), float(rng.uniform(-5, 5))])
    elif op == "grow_radius":
        d["robots"][r]["radius"] += float(rng.uniform(0.05, 1.0))
    elif op == "speed":
        d["robots"][r]["speed"] = float(rng.choice([0.05, 0.3, 3.0, 10.0]))
    elif op == "stopping":
        d["robots"][r]["stopping_distance"] = float(rng.uniform(0.0, 4.0))
    elif op == "margin":
        d["margin"] = float(rng.choice([0.0, d["margin"] * 0.5, d["margin"] + 0.5, 2.0]))
    elif op == "drop_section" and d["sections"].get(r):
        k = int(rng.integers(0, len(d["sections"][r])))
        d["sections"][r] = d["sections"][r][:k] + d["sections"][r][k + 1:]
    elif op == "priority" and d["priority"]:
        for k in d["priority"]:
            g = next((x for x in d["regions"] if str(x["id"]) == k), None)
            if g is not None:
                d["priority"][k] = g["b"] if d["priority"][k] == g["a"] else g["a"]
    elif op == "initial":
        if d["initial_owner"] and rng.random() < 0.5:
            k = next(iter(d["initial_owner"]))
            g = next((x for x in d["regions"] if str(x["id"]) == k), None)
            if g is not None:
                d["initial_owner"][k] = g["b"] if d["initial_owner"][k] == g["a"] else g["a"]
        elif d["regions"]:
            g = d["regions"][int(rng.integers(0, len(d["regions"])))]
            d["initial_owner"][str(g["id"])] = g["a"] if rng.random() < 0.5 else g["b"]
    elif op == "convoy_gap" and d["convoys"]:
        d["convoys"][0]["gap"] = float(rng.choice([0.0, 0.1, -0.5, 0.5]))
    elif op == "swap_convoy" and d["convoys"]:
        c = d["convoys"][0]
        c["leader"], c["follower"] = c["follower"], c["leader"]
    elif op == "drop_forced":
        d["forced"], d["hard"] = [], []
    elif op == "region_kind" and d["regions"]:
        g = d["regions"][int(rng.integers(0, len(d["regions"])))]
        g["kind"] = str(rng.choice(["same_direction", "crossing", "opposite"]))
    elif op == "follow":
        d["follow"] = not d.get("follow", False)
    elif op == "follow_gap":
        d["follow_gap"] = float(rng.choice([0.0, 0.05, -1.0, 0.3]))
    elif op == "add_trail" and d["regions"]:   # an exclusive region claimed trailed
        g = d["regions"][int(rng.integers(0, len(d["regions"])))]
        a, b = (g["a"], g["b"]) if rng.random() < 0.5 else (g["b"], g["a"])
        if a in d["robots"] and b in d["robots"]:
            L = _doc_length(d["robots"][b]["path"])
            lo, hi = (g["on_b"] if b == g["b"] else g["on_a"])
            ls = sorted({round(float(x), 3) for x in rng.uniform(0, hi, 3)}) or [hi]
            bound = sorted(float(x) for x in rng.uniform(0, L, len(ls)))
            d.setdefault("trails", []).append({"robot": a, "leader": b, "region": g["id"],
                                               "leader_s": ls, "bound": bound})
    elif op == "trail_region" and d.get("trails") and len(d["regions"]) > 1:
        t = d["trails"][0]
        others = [g["id"] for g in d["regions"] if g["id"] != t["region"]]
        t["region"] = others[int(rng.integers(0, len(others)))]
    elif op == "trail_rows" and d.get("trails"):   # rows dropped: a coarser table
        t = d["trails"][0]
        keep = sorted(set(int(x) for x in rng.integers(0, len(t["bound"]), 2)))
        t["leader_s"] = [t["leader_s"][k] for k in keep]
        t["bound"] = [t["bound"][k] for k in keep]
    elif op == "drop_trail" and d.get("trails"):
        d["trails"].pop(int(rng.integers(0, len(d["trails"]))))
    elif op == "dup_region" and d["regions"]:
        g = copy.deepcopy(d["regions"][int(rng.integers(0, len(d["regions"])))])
        g["id"] = max(x["id"] for x in d["regions"]) + 1
        sh = float(rng.uniform(-1, 1))
        g["on_a"] = [max(0.0, g["on_a"][0] + sh), max(0.0, g["on_a"][1] + sh)]
        d["regions"].append(g)
    elif op == "region_pair" and d["regions"] and len(robots) > 2:
        g = d["regions"][int(rng.integers(0, len(d["regions"])))]
        g["b"] = next(x for x in robots if x not in (g["a"], g["b"]))
    elif op == "widen_region" and d["regions"]:
        g = d["regions"][int(rng.integers(0, len(d["regions"])))]
        side = "on_a" if rng.random() < 0.5 else "on_b"
        who = g["a"] if side == "on_a" else g["b"]
        if who in d["robots"]:
            g[side] = [0.0, _doc_length(d["robots"][who]["path"])]
    elif op == "hold_inside" and d["sections"].get(r):
        sec = d["sections"][r][int(rng.integers(0, len(d["sections"][r])))]
        sec["hold_s"] = (sec["span"][0] + sec["span"][1]) / 2
    elif op == "section_span" and d["sections"].get(r):
        sec = d["sections"][r][int(rng.integers(0, len(d["sections"][r])))]
        lo, hi = sec["span"]
        sec["span"] = [lo + 0.4 * (hi - lo), hi] if rng.random() < 0.5 else [lo, hi - 0.4 * (hi - lo)]
    elif op == "repeat_point":
        path = d["robots"][r]["path"]
        k = int(rng.integers(0, len(path)))
        path.insert(k, list(path[k]))
    elif op == "initial_convoy" and d["regions"]:
        g = d["regions"][int(rng.integers(0, len(d["regions"])))]
        d["initial_convoy"][str(g["id"])] = g["a"] if rng.random() < 0.5 else g["b"]
    elif op == "tiny_radius":
        d["robots"][r]["radius"] = float(rng.choice([1e-9, 0.001]))
    return d


def _doc_length(path) -> float:
    p = np.asarray(path, dtype=float)
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


def gen_fleet(rng) -> dict:
    n = int(rng.integers(1, 4))
    obst = []
    for _ in range(int(rng.integers(1, 3))):
        cx, cy = float(rng.uniform(4, 16)), float(rng.uniform(3, 9))
        w, h = float(rng.uniform(0.5, 3)), float(rng.uniform(0.5, 3))
        obst.append([[round(cx - w, 2), round(cy - h, 2)], [round(cx + w, 2), round(cy - h, 2)],
                     [round(cx + w, 2), round(cy + h, 2)], [round(cx - w, 2), round(cy + h, 2)]])
    starts, goals, paths = {}, {}, {}
    for k in range(n):
        s = [round(float(rng.uniform(0.8, 2)), 2), round(float(rng.uniform(1, 11)), 2)]
        g = [round(float(rng.uniform(18, 19.2)), 2), round(float(rng.uniform(1, 11)), 2)]
        starts[f"r{k}"], goals[f"r{k}"] = s, g
        if rng.random() < 0.8:
            mid = [[round(float(rng.uniform(3, 17)), 2), round(float(rng.uniform(1, 11)), 2)]
                   for _ in range(int(rng.integers(0, 3)))]
            paths[f"r{k}"] = [s, *mid, g]
    return {"family": "fleet", "bounds": [0, 0, 20, 12], "obstacles": obst, "starts": starts,
            "goals": goals, "paths": paths, "radius": float(rng.choice([0.3, 0.5]))}


def gen_runtime(rng) -> dict:
    b = gen_build(rng)
    b["radius"] = float(rng.choice([0.3, 0.5]))
    b["follow"] = False
    b["stopping"] = float(rng.choice([0.5, 2.0]))   # >= what the Executor's vehicles need
    robots = list(b["paths"])
    change = {"kind": str(rng.choice(["replace", "obstacle", "both"])),
              "robot": robots[int(rng.integers(0, len(robots)))],
              "t": round(float(rng.uniform(0.5, 8)), 1),
              "via": [_pt(rng) for _ in range(int(rng.integers(0, 3)))],
              "goal": _pt(rng),
              "obstacle": [_pt(rng), _pt(rng)], "obstacle_radius": float(rng.choice([0.2, 0.6]))}
    return {"family": "runtime", "build": b, "change": change}


