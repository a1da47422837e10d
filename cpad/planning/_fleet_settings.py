"""The settings of :func:`cpad.planning.plan_fleet` (:class:`FleetSettings`) and the one rule by
which its steps share the time limit (:class:`Budget`)."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from ..errors import InputError
from ..types import RobotId

__all__ = ["FleetSettings", "Budget", "SIMULATE_UP_TO"]

SIMULATE_UP_TO = 30   # robots: compare_timed runs both plans up to this many, else estimates


@dataclass(frozen=True)
class FleetSettings:
    """Everything :func:`~cpad.planning.plan_fleet` takes besides the map, the robots and their
    first paths; every field has its default, and ``plan_fleet(..., name=value)`` sets one.

    The call
        ``seed``: seeds the MAPF fallback and ``improve``'s planner calls. ``time_limit``: CPU
        seconds for the whole call, checked between path queries and builds; a step that needs
        a build starts only when one more build (timed on the first) fits (:class:`Budget`).
        ``margin``, ``stopping_distance``, ``speeds``: as :func:`cpad.build` (``None``: the
        builder's defaults). ``follow``: build with following in same-direction regions
        (:func:`cpad.build`'s ``follow``): the same blocking problems, less waiting where
        robots share a road in one direction.

    Step 1, endpoint-aware paths
        ``goal_weight``, ``start_weights``, ``use_weights``, ``use_passes``: its prices [m].
        ``candidate_share``: the share of ``time_limit`` it may spend on weight pairs (one at
        least; up to ``repair_share`` while no pair gave a feasible build); the fewest blocking
        problems, then the lowest expected fleet time, wins. ``refine``: after the first pair
        that gives a feasible build, at most this many more (for a lower expected fleet
        time). ``orders``: when no start weight alone (use weight 0) gives a feasible build,
        up to this many departure orders before the congestion prices
        (:func:`~cpad.planning.fleet.departure_order`, then permutations drawn from ``seed``):
        each robot priced ``goal_weight`` near the goals of the robots before it and the
        starts of those after it (:func:`~cpad.planning.fleet.ordered_prices`).

    Step 2, negotiated repair
        ``history_weight``: its price increment per round [m] (0 skips it); ``repair_share``:
        the share of ``time_limit`` after which it gives way to step 3; ``stall_rounds``: it
        stops after this many rounds without fewer blocking problems.

    Step 3, improve
        ``improve_penalty``: ``improve``'s extra cost inside a contested region [m/m].

    Step 4 and the MAPF solver (grid maps only)
        ``fallback``: the solver when repair leaves blocking problems. ``fallback_share``: with
        it, step 3 stops at this share of ``time_limit`` so that the solver and its build get
        the rest. ``timed_first``: when the shortest paths are not feasible, try the solver's
        plan (executed on trails: :func:`~cpad.planning.from_timed_paths`) before steps 1-3,
        within ``fallback_share``, and keep it when it is feasible; on crowded grids repair
        rarely matches the solver's sum of costs and spends the budget finding out.
        ``compare_timed``: when steps 1-3 give a feasible coordination, also run the solver
        and keep the feasible one with the lower summed time, both figures in the
        ``compare_timed`` step: each run once without pauses by
        :class:`cpad.executor.Executor` up to ``SIMULATE_UP_TO`` robots, else
        :func:`~cpad.planning.expected_times` (which counts no trail's waits); tried only while
        ``compare_share`` of ``time_limit`` (and the time left) covers three builds and step
        1's CPU time. ``timed_first`` and ``compare_timed`` ``None`` (the default): on for grid
        maps, no effect on other maps.
    """

    seed: int = 0
    time_limit: float = 10.0
    margin: float | None = None
    stopping_distance: float | Mapping | None = None
    speeds: float | Mapping[RobotId, float] | None = None
    follow: bool = False
    goal_weight: float = 1000.0
    start_weights: Sequence[float] = (10.0, 100.0, 1000.0)
    use_weights: Sequence[float] = (0.0, 1.0, 3.0)
    use_passes: int = 2
    candidate_share: float = 0.4
    refine: int = 2
    orders: int = 4
    history_weight: float = 20.0
    repair_share: float = 0.6
    stall_rounds: int = 4
    improve_penalty: float = 20.0
    fallback: bool = True
    fallback_share: float = 0.5
    timed_first: bool | None = None
    compare_timed: bool | None = None
    compare_share: float = 0.25

    @classmethod
    def of(cls, settings: "FleetSettings | None", changes: Mapping[str, Any]) -> "FleetSettings":
        """``settings`` (default: the defaults) with ``changes`` (plan_fleet's keyword
        arguments), checked: an InputError names an unknown setting or a bad value."""
        if settings is not None and not isinstance(settings, FleetSettings):
            raise InputError(f"plan_fleet: settings must be a FleetSettings, got "
                             f"{type(settings).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise InputError(f"plan_fleet: unknown setting(s) {unknown}; the settings are "
                             f"{sorted(names)} (cpad.planning.FleetSettings)")
        out = dataclasses.replace(settings or cls(), **changes)
        out.check()
        return out

    def check(self) -> None:
        """An InputError naming the first bad value."""
        t = self.time_limit
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) \
                or t <= 0:
            raise InputError(f"plan_fleet: time_limit must be a positive number of seconds, "
                             f"got {t!r}")
        m = self.margin
        if m is not None and (isinstance(m, bool) or not isinstance(m, (int, float))
                              or not math.isfinite(m) or m < 0):
            raise InputError(f"plan_fleet: margin must be a non-negative number [m], got {m!r}")
        if not isinstance(self.follow, bool):
            raise InputError(f"plan_fleet: follow must be True or False, got {self.follow!r}")
        if self.compare_timed is not None and not isinstance(self.compare_timed, bool):
            raise InputError(f"plan_fleet: compare_timed must be True, False or None, got "
                             f"{self.compare_timed!r}")
        for name in ("refine", "orders"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise InputError(f"plan_fleet: {name} must be a non-negative integer, got {v!r}")
        if not _share(self.fallback_share):
            raise InputError(f"plan_fleet: fallback_share must be in (0, 1], got "
                             f"{self.fallback_share!r}")
        if self.timed_first is not None and not isinstance(self.timed_first, bool):
            raise InputError(f"plan_fleet: timed_first must be True, False or None, got "
                             f"{self.timed_first!r}")
        if not _share(self.compare_share):
            raise InputError(f"plan_fleet: compare_share must be in (0, 1], got "
                             f"{self.compare_share!r}")


def _share(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and 0 < v <= 1


class Budget:
    """The time limit, in process CPU time [s], and the one rule its steps share: a step runs
    until its end (``at(share)``: that share of the limit after the call began, never past the
    deadline), and a step that needs builds starts only while that many fit before its end
    (a build cannot be interrupted; ``t_build`` is the first build's time)."""

    def __init__(self, time_limit: float, t0: float | None = None) -> None:
        self.t0 = time.process_time() if t0 is None else t0
        self.limit = float(time_limit)
        self.deadline = self.t0 + self.limit
        self.t_build = 0.0

    @staticmethod
    def now() -> float:
        return time.process_time()

    def at(self, share: float) -> float:
        """The CPU time by which ``share`` of the limit is spent."""
        return self.t0 + share * self.limit

    def within(self, share: float) -> float:
        """The end of a step that may take ``share`` of the limit from now (not past the
        deadline)."""
        return min(self.deadline, self.now() + share * self.limit)

    def over(self, until: float | None = None) -> bool:
        return self.now() > (self.deadline if until is None else until)

    def fits(self, seconds: float, until: float | None = None) -> bool:
        """``seconds`` more CPU fit before ``until`` (default: the deadline)."""
        return self.now() + seconds <= (self.deadline if until is None else until)

    def affords(self, builds: int, until: float | None = None) -> bool:
        """That many builds fit before ``until`` (default: the deadline)."""
        return self.fits(builds * self.t_build, until)

    def left(self, until: float | None = None) -> float:
        return (self.deadline if until is None else until) - self.now()
