"""Documented limits of what the library accepts.

Everything inside these limits finishes in bounded time and memory; anything outside is refused
at the boundary (scenario file, JSON document, CLI option, public call, fleet message) with an
:class:`cpad.InputError` naming the field, the value and the limit. They are generous for real
fleets: raise them here, in one place, if a real use needs more.
"""

from __future__ import annotations

import math

from .errors import InputError

MAX_ROBOTS = 1000                 # robots (and obstacle paths) in one coordination
MAX_WAYPOINTS = 1_000_000         # waypoints in one path
MAX_TOTAL_WAYPOINTS = 2_000_000   # waypoints over all paths of one coordination
MAX_OBSTACLES = 10_000            # static obstacle polygons in one scenario
MAX_COORD = 1.0e6                 # [m] |x|, |y| of any point (a 2000 km square)
MIN_DT = 1.0e-4                   # [s] smallest simulation or control step
MAX_SIM_STEPS = 5_000_000         # duration / dt of one run
MAX_LIDAR_BEAMS = 16_384          # beams of one simulated range sensor
MAX_PEOPLE = 10_000               # simulated people in one scenario
MAX_MESSAGE_BYTES = 1 << 20       # one fleet message (report, decision, observation batch)
MAX_DOCUMENT_BYTES = 256 << 20    # one JSON document read (a coordination, a layout)


def check_finite(value: object, what: str) -> float:
    """``value`` as a finite float, or an :class:`InputError` naming ``what``."""
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{what}: must be a number (got {value!r})") from None
    if isinstance(value, bool) or not math.isfinite(x):
        raise InputError(f"{what}: must be a finite number (got {value!r})")
    return x


def check_range(value: object, what: str, lo: float | None = None, hi: float | None = None, *,
                lo_open: bool = False) -> float:
    """``value`` as a finite float within [lo, hi] (``lo_open``: (lo, hi]), or an InputError."""
    x = check_finite(value, what)
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise InputError(f"{what}: must be {'>' if lo_open else '>='} {lo:g} (got {value!r})")
    if hi is not None and x > hi:
        raise InputError(f"{what}: must be <= {hi:g} (got {value!r})")
    return x


def check_count(n: int, limit: int, what: str) -> int:
    """``n`` if it is at most ``limit``, else an InputError naming the limit."""
    if n > limit:
        raise InputError(f"{what}: {n} is over the limit of {limit} (cpad.limits)")
    return n

# Scenario files (sim2d.scenario): the file itself, motion limits, and the size of the grids a
# scenario makes the simulator allocate (its ROS map, the known map and the sensing grid).
MAX_SCENARIO_BYTES = 64 << 20     # one scenario file (2M waypoints as TOML are about 30 MB)
MAX_SPEED = 100.0                 # [m/s] a robot's or a person's speed
MAX_ACCEL = 100.0                 # [m/s²] a robot's acceleration or deceleration (10 g)
MAX_YAW_RATE = 100.0              # [rad/s] a robot's turn rate
MAX_GRID_CELLS = 25_000_000       # cells of one occupancy grid (5000 x 5000)
# agents x free cells of one MAPF solve: its distance tables, 2 bytes a distance (16-bit, lists
# of Python ints only up to 10 M). Measured here (2 shared cores, load 13): 2,500 agents on a
# 500 x 140 warehouse grid (33,920 free cells, 85 M distances) build their tables in 16 s of
# CPU and 170 MB (319 MB peak RSS with the search running; the search itself did not finish
# within 15 minutes of wall time here: it is bounded by its time_limit); the limit is 400 MB.
MAX_MAPF_DISTANCES = 200_000_000

# The command line (sim2d.cli): how much one invocation may ask for.
MAX_SWEEP_SEEDS = 100_000         # seeds of one `cpad sweep`
MAX_JOBS = 256                    # worker processes of one `cpad sweep`
MAX_SEED = 2**32 - 1              # a seed given on the command line

# Recorded data read whole by the pedestrian loaders (motion_structure.datasets) and their
# clock: a file is refused above MAX_DATA_FILE_BYTES, and a recording whose regular clock
# (its span over its frame period) would have more than MAX_FRAMES frames, so that a stray
# frame number of 1e300 cannot make the frame list unbounded. A day of the Edinburgh forum at
# 9 fps is 0.8 M frames in 2-40 MB.
MAX_DATA_FILE_BYTES = 256 << 20
MAX_FRAMES = 10_000_000

# -- the fleet (cpad.fleet) -------------------------------------------------------------------
MAX_INJECTED_DELAY = 10.0         # [s] largest delay LossyTransport / cpad fleet --delay injects
MAX_FLEET_PERIOD = 60.0           # [s] largest report / decision period of a free-running node


#: every limit above, and the checks
__all__ = sorted(n for n in list(globals()) if n.startswith(("MAX_", "MIN_"))) + [
    "check_count", "check_finite", "check_range"]
