"""``import cpad`` (and the light package roots) load none of the heavy or hardware modules."""

from __future__ import annotations

import subprocess
import sys

import pytest

HEAVY = ["numba", "pymunk", "ompl", "matplotlib", "cv2", "pymavlink", "can", "cantools", "zenoh",
         "mcap", "fastapi", "starlette", "uvicorn", "pydantic", "foxglove", "websockets",
         "playwright"]


@pytest.mark.parametrize("stmt", [
    "import cpad; cpad.build({'a': [(0, 0), (1, 0)]}, 0.5)",
    "import cpad.runtime, cpad.executor, cpad.mission",
    "import occupancy, motion_structure, perception, vehicles, sim2d",
    "import sim2d.scenario, sim2d.cli",
    "import sim2d.cli; sim2d.cli.build_parser()",
    "import sim2d.live, sim2d.live.options, sim2d.live.state, sim2d.live.hub",
])
def test_light_imports(stmt):
    code = (f"import sys; {stmt}; "
            f"bad = [m for m in {HEAVY!r} if m in sys.modules]; print(','.join(bad))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "", f"{stmt} loaded {r.stdout.strip()}"


def test_pymavlink_dialect_env_untouched_by_vehicles_import():
    import os

    code = "import os, vehicles; vehicles.available(); print(os.environ.get('MAVLINK_DIALECT', ''))"
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK_DIALECT"}  # set by other tests
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       env=env)
    assert r.returncode == 0 and r.stdout.strip() == ""
