"""Shared fixtures. Real data is read from ../shared/data beside the checkout (never copied)."""

from __future__ import annotations

import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _data_dir() -> pathlib.Path:
    env = os.environ.get("CPAD_DATA")
    return pathlib.Path(env) if env else ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> pathlib.Path:
    """The shared real-data folder; tests that need it skip with the reason when it is absent."""
    d = _data_dir()
    if not (d / "README.md").is_file():
        pytest.skip(f"real data not found at {d} (set CPAD_DATA to the shared/data folder)")
    return d


def watch_clearance(run, robot) -> dict:
    """Hook ``run`` (a sim2d Run) to record ``robot``'s smallest clearance to any person [m]
    in the returned dict's ``"clear"``."""
    import math

    seen = {"clear": math.inf}
    r = run.scn.robot(robot).radius

    def watch(run):
        p = run.world.robot(robot).pose()
        for q in run.world.people_states():
            seen["clear"] = min(seen["clear"], math.hypot(p.x - q.x, p.y - q.y) - q.radius - r)

    run.hooks.append(watch)
    return seen
