"""The certificate's promise, fuzzed (hypothesis, derandomized, bounded): whatever is accepted
runs without a contact. Random paths built, random timed plans (parked robots, jumps, vertex
and swap conflicts, robots off their cells) and random tampering of documents (every field):
each is either refused with one of cpad's errors, or called not feasible, or run by the
Executor with random speeds, pauses and start delays with zero contacts."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

import cpad  # noqa: E402
from cpad import Convoy  # noqa: E402
from benchmarks._redteam_cases import drop_region  # noqa: E402
from cpad.executor import Executor  # noqa: E402

FUZZ = settings(derandomize=True, max_examples=25, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def run_safe(c, seed: int) -> None:
    """A feasible coordination runs with no contact under random speeds, pauses, delays."""
    assert cpad.certify(c).ok
    res = Executor(c, seed=seed, speed_range=(0.4, 1.6), start_delay=4.0, pause_rate=0.05,
                   pause_duration=(0.5, 3.0), deadlock_timeout=20.0).run()
    assert res.collisions == 0, (res.contacts[:3], res.min_clearance)


points = st.tuples(st.integers(0, 12), st.integers(0, 12)).map(lambda p: (p[0] * 0.5,
                                                                          p[1] * 0.5))


@pytest.mark.slow
@FUZZ
@given(st.lists(st.lists(points, min_size=2, max_size=4, unique=True), min_size=2, max_size=3),
       st.sampled_from([0.2, 0.35, 0.5]), st.booleans(), st.integers(0, 99))
def test_random_paths_built_are_safe(paths, radius, follow, seed):
    try:
        c = cpad.build({f"r{k}": p for k, p in enumerate(paths)}, radius, follow=follow)
    except cpad.InputError:
        return
    if c.feasible:
        run_safe(c, seed)


@st.composite
def timed_plans(draw):
    """2-3 robots on a 5 x 5 grid of unit cells: random 4-connected walks with waits, now and
    then a jump of two cells, a robot that never moves, or one standing off its cell."""
    n = draw(st.integers(2, 3))
    plans = {}
    for k in range(n):
        x, y = draw(st.integers(0, 4)), draw(st.integers(0, 4))
        pts = [(float(x), float(y))]
        for _ in range(draw(st.integers(0, 6))):
            dx, dy = draw(st.sampled_from([(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (2, 0)]))
            x, y = min(max(x + dx, 0), 4), min(max(y + dy, 0), 4)
            pts.append((float(x), float(y)))
        if draw(st.integers(0, 4)) == 0:  # standing off its cell
            off = draw(st.sampled_from([0.05, 0.1, 0.2, 0.3]))
            pts = [(px, py + off) for px, py in pts]
        plans[f"r{k}"] = pts
    return plans


@pytest.mark.slow
@FUZZ
@given(timed_plans(), st.sampled_from([0.3, 0.45]), st.booleans(), st.integers(0, 99))
def test_random_timed_plans_are_refused_or_safe(plan, radius, trail, seed):
    try:
        tp = cpad.from_timed_paths(plan, radius, margin=0.05, stopping_distance=0.25,
                                   trail=trail)
    except cpad.InputError:
        return
    if tp.ok:
        run_safe(tp.coordination, seed)


def _bases() -> list[dict]:
    cross = cpad.build({"a": [(0, 0), (10, 0)], "b": [(5, -5), (5, 5)],
                        "c": [(0, 2), (10, 2)]}, 0.5)
    trailed = cpad.from_timed_paths({"a": [(0, 0), (1, 0), (2, 0)],
                                     "b": [(1, -1), (1, -1), (1, -1), (1, 0), (1, 1)]},
                                    0.3).coordination
    convoy = cpad.build({"L": [(0, 0), (20, 0), (24, 4)], "F": [(-1.1, 0.05), (20, 0.05),
                                                                 (24, -4)]},
                        0.5, convoys=[Convoy("L", "F")])
    parked = cpad.build({"a": [(0, 0), (5, 0.3)], "b": [(5, -6), (5, 6)]}, 0.5)
    out = [c.to_dict() for c in (cross, trailed, convoy, parked)]
    assert all(c["problems"] == [] or not any(p["blocking"] for p in c["problems"])
               for c in out)
    return out


BASES = _bases()


def _tamper(d: dict, data) -> dict:
    d = copy.deepcopy(d)
    robots = list(d["robots"])
    what = data.draw(st.sampled_from([
        "drop_region", "shrink_region", "raise_bound", "lower_leader_s", "swap_trail",
        "move_hold", "move_vertex", "reverse_path", "edit_path", "grow_radius", "speed",
        "drop_section", "drop_forced", "drop_initial", "swap_convoy", "stopping"]))
    r = data.draw(st.sampled_from(robots))
    if what == "drop_region" and d["regions"]:
        k = data.draw(st.integers(0, len(d["regions"]) - 1))
        drop_region(d, d["regions"].pop(k)["id"])   # and every reference to it
    elif what == "shrink_region" and d["regions"]:
        g = data.draw(st.sampled_from(d["regions"]))
        side = data.draw(st.sampled_from(["on_a", "on_b"]))
        lo, hi = g[side]
        cut = data.draw(st.floats(0.05, 0.9)) * (hi - lo)
        g[side] = [lo + cut, hi] if data.draw(st.booleans()) else [lo, hi - cut]
    elif what in ("raise_bound", "lower_leader_s", "swap_trail") and d.get("trails"):
        t = data.draw(st.sampled_from(d["trails"]))
        if what == "raise_bound":
            t["bound"] = [b + data.draw(st.floats(0.05, 3.0)) for b in t["bound"]]
        elif what == "lower_leader_s":
            t["leader_s"] = [s - data.draw(st.floats(0.05, 1.0)) for s in t["leader_s"]]
        else:
            t["robot"], t["leader"] = t["leader"], t["robot"]
    elif what == "move_hold" and d["sections"].get(r):
        s = data.draw(st.sampled_from(d["sections"][r]))
        s["hold_s"] = max(0.0, s["hold_s"] + data.draw(st.floats(-1.0, 2.0)))
    elif what in ("move_vertex", "reverse_path", "edit_path"):
        path = d["robots"][r]["path"]
        if what == "reverse_path":
            path.reverse()
        elif what == "move_vertex":
            k = data.draw(st.integers(0, len(path) - 1))
            path[k] = [path[k][0] + data.draw(st.floats(-1.5, 1.5)),
                       path[k][1] + data.draw(st.floats(-1.5, 1.5))]
        else:
            d["robots"][r]["path"] = [[5.0, 5.0], [5.0, -5.0]]
    elif what == "grow_radius":
        d["robots"][r]["radius"] += data.draw(st.floats(0.2, 1.0))
    elif what == "speed":
        d["robots"][r]["speed"] = data.draw(st.sampled_from([0.1, 3.0]))
    elif what == "stopping":
        d["robots"][r]["stopping_distance"] = data.draw(st.floats(0.0, 3.0))
    elif what == "drop_section" and d["sections"].get(r):
        d["sections"][r] = d["sections"][r][1:]
    elif what == "drop_forced":
        d["forced"] = []
    elif what == "drop_initial":
        d["initial_owner"], d["initial_convoy"] = {}, {}
    elif what == "swap_convoy" and d["convoys"]:
        c = d["convoys"][0]
        c["leader"], c["follower"] = c["follower"], c["leader"]
    return d


@pytest.mark.slow
@FUZZ
@given(st.sampled_from(range(len(BASES))), st.data(), st.integers(0, 99))
def test_tampered_documents_are_refused_or_safe(base, data, seed):
    d = _tamper(BASES[base], data)
    try:
        c = cpad.Coordination.from_json(json.dumps(d))
    except cpad.InputError as e:   # refused, naming what
        assert str(e)
        return
    if c.feasible:
        run_safe(c, seed)


def test_the_bases_run_safe():
    for d in BASES:
        c = cpad.Coordination.from_dict(d)
        assert np.isfinite(c.margin) and c.feasible
        run_safe(c, 0)


@pytest.mark.slow
@FUZZ
@given(timed_plans())
def test_what_the_certificate_calls_live_explore_finds_live(plan):
    """On the orders route (no trails, which explore does not model), every interleaving of a
    certified coordination reaches the end: the liveness rule misses no stuck state."""
    from cpad.verify import explore

    try:
        tp = cpad.from_timed_paths(plan, 0.3, margin=0.05, stopping_distance=0.25, trail=False)
    except cpad.InputError:
        return
    if tp.ok:
        e = explore(tp.coordination, max_states=200_000)
        assert e.ok, (e.stuck[:1], e.unsafe[:1])
