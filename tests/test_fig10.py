"""The paper's Fig. 10 end to end: motion structure learns the person's path across A2's
corridor and A2 replans around it; switched off, A2 holds at the obstacle checkpoint instead."""

from __future__ import annotations

import pytest

pytest.importorskip("pymunk")

from sim2d.runner import run_scenario

from conftest import EXAMPLES, watch_clearance


def _run(flag: bool):
    seen = {}

    def setup(run):
        seen.update(watch=watch_clearance(run, "A2"))

    out = run_scenario(EXAMPLES / "fig10_moving_obstacle.toml", motion_structure=flag, setup=setup)
    return out, seen["watch"]["clear"]


@pytest.fixture(scope="module")
def both():
    return _run(True), _run(False)


def test_a2_replans_around_the_corridor_and_keeps_away_from_people(both):
    (on, clear_on), _ = both
    res = on.result
    assert res["collisions"] == 0 and not res["deadlock"]
    assert all(r["arrived"] for r in res["robots"].values())
    assert res["robots"]["A2"]["replans"] >= 1
    assert any(e["kind"] == "replan_request" and e["robot"] == "A2" for e in res["events"])
    assert clear_on >= 1.0, f"A2 came within {clear_on:.2f} m of a person"
    # the new path goes around the blocks, not through the corridor (y = 16 between x 14..30)
    path = on.coordination.paths["A2"]
    pts = path.resample(0.5).points
    mid = pts[(pts[:, 0] > 15) & (pts[:, 0] < 29)]
    assert len(mid) and (abs(mid[:, 1] - 16.0) > 5.0).all()


def test_without_motion_structure_a2_holds_at_the_obstacle_checkpoint_and_waits_longer(both):
    (on, _), (off, _) = both
    res = off.result
    assert res["collisions"] == 0 and not res["deadlock"]
    assert res["robots"]["A2"]["replans"] == 0
    holds = [e for e in res["events"] if e["kind"] == "hold" and e["robot"] == "A2"]
    assert holds and all(h["detail"].startswith("obstacle") for h in holds)
    cp = [c for c in off.coordination.checkpoints if c.robot == "A2"]
    assert cp and cp[0].kind.value == "obstacle"
    assert res["robots"]["A2"]["waiting_time"] > on.result["robots"]["A2"]["waiting_time"] + 5.0
    assert res["robots"]["A2"]["arrival_time"] > on.result["robots"]["A2"]["arrival_time"]
