"""Soft priorities of the builder: which robot of each region has right of way, by default
whoever gets there first at nominal speed, or as the caller ranks or names them."""

from __future__ import annotations

import math
from typing import Mapping, Sequence

from .coordination import Coordination
from .errors import InputError
from .types import ConflictRegion, RobotId

__all__ = ["check_priority_names", "assign_priorities"]


def check_priority_names(coord: Coordination, priorities) -> None:
    """Priorities that name robots or regions the coordination does not have."""
    if isinstance(priorities, (str, bytes)) or not isinstance(priorities, (Mapping, Sequence,
                                                                            type(None))):
        raise InputError(f"priorities must be a ranking of robots or a mapping, got "
                         f"{priorities!r}")
    if priorities is None:
        return
    if not isinstance(priorities, Mapping):   # a ranking: each robot once, every one known
        seen: set = set()
        for who in priorities:
            if who not in coord.paths:
                raise InputError(f"priorities: unknown robot {who!r} in the ranking")
            if who in seen:
                raise InputError(f"priorities: robot {who!r} is ranked twice")
            seen.add(who)
        return
    ids = {r.id for r in coord.regions}
    for key, winner in priorities.items():
        if isinstance(key, int) and not isinstance(key, bool):
            if key not in ids:
                raise InputError(f"priorities[{key!r}]: there is no region {key}")
            continue
        for who in (key if isinstance(key, tuple) else ()):
            if who not in coord.paths:
                raise InputError(f"priorities[{key!r}]: unknown robot {who!r}")


def assign_priorities(coord: Coordination, regions: list[ConflictRegion], priorities,
                       progress: Mapping[RobotId, float] | None) -> None:
    order = {r: k for k, r in enumerate(coord.paths)}
    rank = None
    pair: dict = {}
    per_region: dict = {}
    if priorities is not None:
        if isinstance(priorities, Mapping):
            for key, winner in priorities.items():
                if isinstance(key, int):
                    per_region[key] = winner
                else:
                    try:
                        i, j = key
                    except (TypeError, ValueError):
                        raise InputError(f"priorities: key {key!r} must be a region id or a pair "
                                         "(i, j)") from None
                    if winner not in (i, j):
                        raise InputError(f"priorities[{key!r}] = {winner!r} is not one of the pair")
                    pair[frozenset((i, j))] = winner
        else:
            rank = {r: k for k, r in enumerate(priorities)}
            unknown = [r for r in rank if r not in coord.paths]
            if unknown:
                raise InputError(f"priorities: unknown robots {unknown!r}")
    prog = progress or {}
    speeds = coord.speeds
    for reg in regions:
        if reg.obstacle:
            if per_region.get(reg.id, reg.b) != reg.b:
                raise InputError(f"priorities[{reg.id}]: region {reg.id} lies on moving obstacle "
                                 f"{reg.b!r}'s virtual path; its top priority cannot be lowered")
            coord.priority[reg.id] = reg.b
            continue
        if reg.id in per_region:
            w = per_region[reg.id]
            if w not in (reg.a, reg.b):
                raise InputError(f"priorities[{reg.id}] = {w!r} is not a robot of that region")
        elif frozenset((reg.a, reg.b)) in pair:
            w = pair[frozenset((reg.a, reg.b))]
        elif rank is not None and (reg.a in rank or reg.b in rank):
            w = min((reg.a, reg.b), key=lambda r: rank.get(r, math.inf))
        else:   # who gets there first at nominal speed (to 1e-9 s), then who is listed first
            a, b = reg.a, reg.b
            ka = (round(max(0.0, reg.on_a.lo - prog.get(a, 0.0)) / speeds[a], 9), order[a])
            kb = (round(max(0.0, reg.on_b.lo - prog.get(b, 0.0)) / speeds[b], 9), order[b])
            w = a if ka <= kb else b
        coord.priority[reg.id] = w
