"""Incremental decisions (``Arbiter.step``) decide what deciding every robot at every update
decides (``Arbiter(incremental=False)``, the specification), on random drives of crossings,
following, trails and hard precedences, with pauses, faults and silent robots."""

from __future__ import annotations

import random

import pytest

import cpad
from cpad.planning import from_timed_paths
from cpad.runtime import Arbiter, RobotMode, RobotReport


def _grid(n: int = 3, follow: bool = False):
    paths = {}
    for k in range(n):
        paths[f"e{k}"] = [(-9.0, 3.0 * k), (9.0, 3.0 * k)]
        paths[f"n{k}"] = [(3.0 * k - 3.0 + 0.5, -6.0 - 2 * k), (3.0 * k - 3.0 + 0.5, 12.0)]
    if follow:   # two robots on one lane: following
        paths["f0"] = [(-14.0, 0.0), (9.0, 0.0)]
    return cpad.build(paths, cpad.Footprint(0.4), margin=0.2, follow=follow)


def _trails():
    tp = from_timed_paths({"a": [(x, 0) for x in range(0, 10)],
                           "b": [(x - 2, 0) for x in range(0, 10)],
                           "c": [(5, -5)] * 3 + [(5, y) for y in range(-5, 6)],
                           "d": [(2, y) for y in range(6, -5, -1)]}, 0.3)
    assert tp.coordination is not None and tp.coordination.trails, tp.disagreements
    return tp.coordination


def _drive(coord, seed: int, steps: int = 400, policy: str = "cpad") -> int:
    rng = random.Random(seed)
    fast = Arbiter(coord, policy=policy, report_timeout=0.35)
    ref = Arbiter(coord, policy=policy, report_timeout=0.35, incremental=False)
    s = {r: 0.0 for r in coord.paths}
    dec = {}
    mode = {r: RobotMode.MOVING for r in coord.paths}
    grants = 0
    for k in range(steps):
        t = 0.1 * k
        reps = []
        for r in coord.paths:
            if rng.random() < 0.15:
                continue                      # silent this step (sometimes long enough to fail)
            L = coord.paths[r].length
            lim = dec[r].limit if r in dec else 0.0
            if rng.random() < 0.02:
                mode[r] = rng.choice([RobotMode.STOPPED, RobotMode.FAILED, RobotMode.MOVING])
            elif mode[r] is not RobotMode.MOVING and rng.random() < 0.2:
                mode[r] = RobotMode.MOVING
            if mode[r] is RobotMode.MOVING:
                s[r] = min(lim, s[r] + rng.uniform(0.0, 0.25), L)
            m = RobotMode.ARRIVED if s[r] >= L - 1e-9 else mode[r]
            if m is RobotMode.MOVING and s[r] >= lim - 1e-9 and lim < L:
                m = RobotMode.HOLDING
            reps.append(RobotReport(r, s[r], 1.0 if m is RobotMode.MOVING else 0.0, m, t))
        a = fast.update(t, reps)
        b = ref.update(t, reps)
        assert a == b, f"step {k}: decisions differ"
        assert fast.owner == ref.owner and fast.priority == ref.priority
        assert [e.to_dict() for e in fast.events] == [e.to_dict() for e in ref.events]
        dec = a
    grants = sum(e.kind == "grant" for e in ref.events)
    return grants


@pytest.mark.parametrize("seed", range(4))
def test_incremental_equals_full_on_crossings(seed):
    assert _drive(_grid(3, follow=seed % 2 == 1), seed) > 5


def test_incremental_equals_full_on_trails_and_fixed_policy():
    _drive(_trails(), 7)
    assert _drive(_grid(2), 3, policy="fixed") > 2


def test_step_decides_only_what_a_report_can_change():
    c = _grid(3)
    arb = Arbiter(c)
    arb.update(0.0, [RobotReport(r, 0.0, 0.0, "holding", 0.0) for r in c.paths])
    # one robot moves a little, far from its hold point: only it is decided again
    out = arb.step(0.1, [RobotReport("e0", 0.2, 1.0, "moving", 0.1)])
    assert set(out) == {"e0"}
    assert arb.decisions["e0"] is out["e0"] and len(arb.decisions) == len(c.paths)
