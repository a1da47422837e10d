"""The two calls the dispatcher makes into other rooms, each in one place so that it can be
switched: allocation (:func:`cpad.tasks.allocate`) and the certificate of every new layout
(:func:`cpad.verify.certify`)."""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from ..types import RobotId

__all__ = ["allocate_tasks", "certify_layout"]


def allocate_tasks(robots: Mapping[RobotId, tuple[tuple[float, float], float]],
                   tasks: Sequence[Any], *, method: str, map: Any, speed: float, radius: float,
                   seed: int) -> tuple[dict[RobotId, list[str]], dict[str, str]]:
    """Task ids in order per robot, and the unassigned ones with a reason: the dispatcher's one
    call into allocation. ``robots``: robot -> (position [m], time it is free [s])."""
    try:
        from ..tasks import RobotSlot, allocate
    except (ImportError, AttributeError):   # cpad.tasks.allocate not there yet
        return _nearest_first(robots, tasks)
    slots = {r: RobotSlot(p, available_at=t) for r, (p, t) in robots.items()}
    alloc = allocate(slots, list(tasks), map=map, method=method, speed=speed, radius=radius,
                     seed=seed)
    return {r: list(v) for r, v in alloc.sequences.items()}, dict(alloc.unassigned)


def _nearest_first(robots, tasks):
    """Stand-in until :func:`cpad.tasks.allocate` is merged (not an allocator to keep): tasks
    by (priority, release), each to the free robot nearest its first errand in a straight
    line, one task per robot."""
    free = dict(robots)
    out: dict = {}
    for task in sorted(tasks, key=lambda k: (-k.priority, k.release, k.id)):
        if not free:
            break
        x, y = task.errands[0].point
        r = min(free, key=lambda q: (math.hypot(free[q][0][0] - x, free[q][0][1] - y), str(q)))
        out[r] = [task.id]
        del free[r]
    return out, {}


def certify_layout(coord: Any, map: Any = None, robots: Any = None) -> str | None:
    """Why the layout ``coord`` is not certified (None: it is): the one call site of the
    certificate (:func:`cpad.verify.certify`) for every layout a lifelong run makes (a join
    is refused on a reason). ``robots``: the robots whose paths just changed (the conflicts
    checked are theirs; liveness is checked for all). The starting layout is certified whole
    (``robots=None``, every rule)."""
    from ..verify import certify

    # "starts" is the rule for t = 0 (every path read from s = 0): at run time the robots are
    # elsewhere, and Arbiter.join checks the run-time form itself (the joining robot's start
    # regions granted at the join, nobody standing unprotected where the new path runs)
    skip = frozenset() if robots is None else frozenset({"starts"})
    cert = certify(coord, map=map, robots=robots, skip=skip)
    return None if cert.ok else f"certificate: {cert.why()}"
