"""Tasks: what a fleet is asked to do, as values.

A :class:`Task` is an ordered list of :class:`Errand` s (a point and the time spent there), a
release time (the task is not known, or cannot start, before it), optionally a deadline, and a
priority. The constructors build the kinds people use: :func:`visit` (points in order),
:func:`pick_and_drop` (a pick-up, then a drop-off), :func:`patrol` (a loop, ``laps`` times, back to
its first point) and, in :mod:`cpad.tasks.surveying`, ``survey`` (an area decomposed into
viewpoints). (The modules are ``surveying`` and ``allocation`` so that ``cpad.tasks.survey`` and
``cpad.tasks.allocate`` stay the functions once the modules are loaded.)

``Task.to_dict`` / ``Task.from_dict`` are the scenario's ``[[tasks]]`` format::

    {"id": "t1", "errands": [[12, 4], {"point": [30, 18], "service": 5.0}],
     "release": 0.0, "deadline": null, "priority": 0, "kind": "visit"}

A survey task may instead give ``"area"`` (the polygon) and ``"sensor"`` (``{"range": 5.0,
"fov": 6.283, "headings": 8}``, radians) and no errands: :func:`load_tasks` decomposes it on the
map, splitting it into ``"robots"`` tasks when asked. Bad input raises :class:`TaskError` (an
:class:`cpad.InputError`) naming the task, the field and the value.

>>> t = visit("t1", [(12, 4), (30, 18)], service=5.0, release=2.0)
>>> Task.from_dict(t.to_dict()) == t
True
>>> [e.point for e in pick_and_drop("t2", (0, 0), (5, 5)).errands]
[(0.0, 0.0), (5.0, 5.0)]
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

from ..errors import InputError

__all__ = ["TaskError", "Errand", "Task", "ERRAND_KINDS", "TASK_KINDS", "visit", "pick_and_drop",
           "patrol", "load_tasks"]

ERRAND_KINDS = ("visit", "pick", "drop", "view", "charge")
TASK_KINDS = ("visit", "pick_and_drop", "patrol", "survey")
_TASK_KEYS = {"id", "errands", "release", "deadline", "priority", "kind", "area", "sensor",
              "robots", "laps", "service"}
_ERRAND_KEYS = {"point", "service", "kind", "heading"}


class TaskError(InputError):
    """A task, errand or task list the library refuses; the message names the field and value."""


def _where(tid: Any) -> str:
    return f"task {tid!r}" if tid is not None else "task"


def _finite(v: Any, what: str, tid: Any, *, lo: float | None = None) -> float:
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise TaskError(f"{_where(tid)}: {what} must be a number, got {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise TaskError(f"{_where(tid)}: {what} must be finite, got {v!r}")
    if lo is not None and f < lo:
        raise TaskError(f"{_where(tid)}: {what} must be >= {lo:g}, got {v!r}")
    return f


def _point(p: Any, what: str, tid: Any) -> tuple[float, float]:
    if isinstance(p, (str, bytes)) or not isinstance(p, Iterable):
        raise TaskError(f"{_where(tid)}: {what} must be a point [x, y] [m], got {p!r}")
    q = list(p)
    if len(q) != 2:
        raise TaskError(f"{_where(tid)}: {what} must be a point [x, y] [m], got {p!r}")
    return (_finite(q[0], f"{what}[0]", tid), _finite(q[1], f"{what}[1]", tid))


@dataclass(frozen=True)
class Errand:
    """One stop of a task: drive to ``point`` [m], spend ``service`` [s] there.

    ``kind`` says what happens there (``"visit"``, ``"pick"``, ``"drop"``, ``"view"``,
    ``"charge"``); it does not change the cost.
    """

    point: tuple[float, float]  # [m]
    service: float = 0.0  # [s]
    kind: str = "visit"
    heading: float | None = None  # [rad] where a sensor should face there (survey viewpoints)

    def __post_init__(self) -> None:
        if self.heading is not None:
            object.__setattr__(self, "heading", _finite(self.heading, "errand heading", None))
        object.__setattr__(self, "point", _point(self.point, "errand point", None))
        object.__setattr__(self, "service", _finite(self.service, "errand service", None, lo=0.0))
        if self.kind not in ERRAND_KINDS:
            raise TaskError(f"errand kind must be one of {', '.join(ERRAND_KINDS)}, "
                            f"got {self.kind!r}")

    def to_dict(self) -> dict[str, Any]:
        d = {"point": [self.point[0], self.point[1]], "service": self.service, "kind": self.kind}
        if self.heading is not None:
            d["heading"] = self.heading
        return d


@dataclass(frozen=True)
class Task:
    """An ordered list of errands with a release time, optional deadline, a priority.

    Attributes
    ----------
    id : str
    errands : tuple of Errand
        Visited in this order.
    release : float
        [s] the task is not known, or cannot start, before this time (>= 0).
    deadline : float or None
        [s] when it should be finished (recorded and reported, not enforced by allocation).
    priority : int
        Higher first when it matters.
    kind : str
        ``"visit"``, ``"pick_and_drop"``, ``"patrol"`` or ``"survey"``.
    area : tuple of points or None
        A survey's polygon [m] (kept for records and pictures).
    """

    id: str
    errands: tuple[Errand, ...]
    release: float = 0.0
    deadline: float | None = None
    priority: int = 0
    kind: str = "visit"
    area: tuple[tuple[float, float], ...] | None = field(default=None, compare=True)

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not self.id:
            raise TaskError(f"task id must be a non-empty string, got {self.id!r}")
        tid = self.id
        errs = tuple(self.errands) if isinstance(self.errands, Iterable) else None
        if not errs:
            raise TaskError(f"{_where(tid)}: errands must be a non-empty list, got "
                            f"{self.errands!r}")
        for i, e in enumerate(errs):
            if not isinstance(e, Errand):
                raise TaskError(f"{_where(tid)}: errands[{i}] must be an Errand, got {e!r}")
        object.__setattr__(self, "errands", errs)
        object.__setattr__(self, "release", _finite(self.release, "release", tid, lo=0.0))
        if self.deadline is not None:
            d = _finite(self.deadline, "deadline", tid)
            if d < self.release:
                raise TaskError(f"{_where(tid)}: deadline {d!r} is before release "
                                f"{self.release!r}")
            object.__setattr__(self, "deadline", d)
        if isinstance(self.priority, bool) or not isinstance(self.priority, int):
            if isinstance(self.priority, float) and self.priority.is_integer():
                object.__setattr__(self, "priority", int(self.priority))
            else:
                raise TaskError(f"{_where(tid)}: priority must be an integer, got "
                                f"{self.priority!r}")
        if self.kind not in TASK_KINDS:
            raise TaskError(f"{_where(tid)}: kind must be one of {', '.join(TASK_KINDS)}, got "
                            f"{self.kind!r}")
        if self.area is not None:
            pts = tuple(_point(p, f"area[{i}]", tid) for i, p in enumerate(self.area))
            if len(pts) < 3:
                raise TaskError(f"{_where(tid)}: area must have at least 3 corners, got "
                                f"{len(pts)}")
            object.__setattr__(self, "area", pts)

    @property
    def points(self) -> list[tuple[float, float]]:
        """The errands' points [m], in order."""
        return [e.point for e in self.errands]

    @property
    def service(self) -> float:
        """Total service time [s] over the errands."""
        return float(sum(e.service for e in self.errands))

    def to_dict(self) -> dict[str, Any]:
        """The scenario's ``[[tasks]]`` entry (JSON/TOML-ready; ``from_dict`` inverts it)."""
        d: dict[str, Any] = {"id": self.id, "errands": [e.to_dict() for e in self.errands],
                             "release": self.release, "deadline": self.deadline,
                             "priority": self.priority, "kind": self.kind}
        if self.area is not None:
            d["area"] = [[x, y] for x, y in self.area]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, map: Any = None) -> "Task":
        """A task from its ``[[tasks]]`` entry; raises :class:`TaskError` naming field and value.

        A survey entry with ``area`` and ``sensor`` but no ``errands`` is decomposed on ``map``
        (free space inside the polygon if None) into one task; use :func:`load_tasks` to split
        it among ``robots``.
        """
        out = _from_dict(d, map=map, split=False)
        return out[0]


def _errand_from(e: Any, i: int, tid: Any, default_kind: str) -> Errand:
    what = f"errands[{i}]"
    if isinstance(e, Mapping):
        bad = set(e) - _ERRAND_KEYS
        if bad:
            raise TaskError(f"{_where(tid)}: {what} has unknown field(s) {sorted(bad)} "
                            f"(known: {sorted(_ERRAND_KEYS)})")
        if "point" not in e:
            raise TaskError(f"{_where(tid)}: {what} needs a point")
        kind = e.get("kind", default_kind)
        if kind not in ERRAND_KINDS:
            raise TaskError(f"{_where(tid)}: {what}.kind must be one of "
                            f"{', '.join(ERRAND_KINDS)}, got {kind!r}")
        h = e.get("heading")
        return Errand(_point(e["point"], f"{what}.point", tid),
                      _finite(e.get("service", 0.0), f"{what}.service", tid, lo=0.0), kind,
                      None if h is None else _finite(h, f"{what}.heading", tid))
    return Errand(_point(e, what, tid), 0.0, default_kind)


def _from_dict(d: Any, *, map: Any, split: bool) -> list[Task]:
    if not isinstance(d, Mapping):
        raise TaskError(f"a task must be a table/dict, got {d!r}")
    tid = d.get("id")
    if not isinstance(tid, str) or not tid:
        raise TaskError(f"task id must be a non-empty string, got {tid!r}")
    bad = set(d) - _TASK_KEYS
    if bad:
        raise TaskError(f"{_where(tid)}: unknown field(s) {sorted(bad)} (known: "
                        f"{sorted(_TASK_KEYS)})")
    kind = d.get("kind", "visit")
    if kind not in TASK_KINDS:
        raise TaskError(f"{_where(tid)}: kind must be one of {', '.join(TASK_KINDS)}, got "
                        f"{kind!r}")
    common = dict(release=d.get("release", 0.0), deadline=d.get("deadline"),
                  priority=d.get("priority", 0))
    if common["release"] is None:
        common["release"] = 0.0
    if "errands" not in d:
        if kind == "survey" and "area" in d:
            return _survey_from_dict(d, tid, common, map=map, split=split)
        raise TaskError(f"{_where(tid)}: errands missing (a list of points [x, y] or "
                        f"{{point, service}} tables)")
    errs = d["errands"]
    if isinstance(errs, (str, bytes, Mapping)) or not isinstance(errs, Iterable):
        raise TaskError(f"{_where(tid)}: errands must be a list, got {errs!r}")
    default_kind = {"survey": "view"}.get(kind, "visit")
    errands = [_errand_from(e, i, tid, default_kind) for i, e in enumerate(errs)]
    if "service" in d:  # one service time for every errand given as a bare point
        s = _finite(d["service"], "service", tid, lo=0.0)
        errands = [Errand(e.point, s, e.kind, e.heading) if not isinstance(errs[i], Mapping) else e
                   for i, e in enumerate(errands)]
    if kind == "pick_and_drop" and len(errands) != 2:
        raise TaskError(f"{_where(tid)}: a pick_and_drop task has exactly 2 errands (pick, drop),"
                        f" got {len(errands)}")
    if "laps" in d and kind != "patrol":
        raise TaskError(f"{_where(tid)}: laps is for patrol tasks, kind is {kind!r}")
    area = d.get("area")
    if kind == "patrol" and "laps" in d:
        t = patrol(tid, [e.point for e in errands], laps=d["laps"],
                   service=[e.service for e in errands], **common)
        return [t]
    return [Task(tid, tuple(errands), kind=kind, area=area, **common)]


def _survey_from_dict(d: Mapping[str, Any], tid: str, common: dict, *, map: Any,
                      split: bool) -> list[Task]:
    from .surveying import Sensor, plan_survey

    s = d.get("sensor")
    if not isinstance(s, Mapping) or "range" not in s:
        raise TaskError(f"{_where(tid)}: sensor must be a table with range [m] (and optionally "
                        f"fov [rad], headings), got {s!r}")
    bad = set(s) - {"range", "fov", "headings"}
    if bad:
        raise TaskError(f"{_where(tid)}: sensor has unknown field(s) {sorted(bad)}")
    sensor = Sensor(_finite(s["range"], "sensor.range", tid, lo=0.0),
                    _finite(s.get("fov", math.tau), "sensor.fov", tid, lo=0.0),
                    s.get("headings"))
    robots = d.get("robots", 1)
    if isinstance(robots, bool) or not isinstance(robots, int) or robots < 1:
        raise TaskError(f"{_where(tid)}: robots must be a positive integer, got {robots!r}")
    service = _finite(d.get("service", 0.0), "service", tid, lo=0.0)
    plan = plan_survey(d["area"], sensor, map=map, task_id=tid)
    return plan.tasks(tid, robots if split else 1, service=service, **common)


def load_tasks(items: Iterable[Mapping[str, Any]], *, map: Any = None) -> list[Task]:
    """Tasks from a list of ``[[tasks]]`` entries; a survey with ``robots = k`` becomes k tasks
    ``<id>.0`` ... ``<id>.<k-1>``. Task ids must be unique.
    """
    if isinstance(items, (str, bytes, Mapping)) or not isinstance(items, Iterable):
        raise TaskError(f"tasks must be a list of tables, got {items!r}")
    out: list[Task] = []
    seen: set[str] = set()
    for d in items:
        for t in _from_dict(d, map=map, split=True):
            if t.id in seen:
                raise TaskError(f"task id {t.id!r} appears twice")
            seen.add(t.id)
            out.append(t)
    return out


def _services(service: float | Sequence[float], n: int, tid: str) -> list[float]:
    if isinstance(service, (int, float)) and not isinstance(service, bool):
        return [_finite(service, "service", tid, lo=0.0)] * n
    s = list(service)
    if len(s) != n:
        raise TaskError(f"{_where(tid)}: service has {len(s)} values for {n} points")
    return [_finite(v, f"service[{i}]", tid, lo=0.0) for i, v in enumerate(s)]


def visit(id: str, points: Iterable[Sequence[float]], *, service: float | Sequence[float] = 0.0,
          release: float = 0.0, deadline: float | None = None, priority: int = 0) -> Task:
    """Visit ``points`` [m] in order, ``service`` [s] at each (one value or one per point)."""
    pts = [_point(p, f"points[{i}]", id) for i, p in enumerate(points)]
    sv = _services(service, len(pts), id)
    return Task(id, tuple(Errand(p, s) for p, s in zip(pts, sv)), release, deadline, priority,
                "visit")


def pick_and_drop(id: str, pick: Sequence[float], drop: Sequence[float], *,
                  pick_service: float = 0.0, drop_service: float = 0.0, release: float = 0.0,
                  deadline: float | None = None, priority: int = 0) -> Task:
    """Pick up at ``pick`` [m] (``pick_service`` [s]), then drop off at ``drop``."""
    return Task(id, (Errand(_point(pick, "pick", id), pick_service, "pick"),
                     Errand(_point(drop, "drop", id), drop_service, "drop")),
                release, deadline, priority, "pick_and_drop")


def patrol(id: str, loop: Iterable[Sequence[float]], *, laps: int = 1,
           service: float | Sequence[float] = 0.0, release: float = 0.0,
           deadline: float | None = None, priority: int = 0) -> Task:
    """Drive the closed ``loop`` (>= 2 points) ``laps`` times, ending back at its first point."""
    pts = [_point(p, f"loop[{i}]", id) for i, p in enumerate(loop)]
    if len(pts) < 2:
        raise TaskError(f"{_where(id)}: a patrol loop needs at least 2 points, got {len(pts)}")
    if isinstance(laps, bool) or not isinstance(laps, int) or laps < 1:
        raise TaskError(f"{_where(id)}: laps must be a positive integer, got {laps!r}")
    sv = _services(service, len(pts), id)
    lap = [Errand(p, s) for p, s in zip(pts, sv)]
    return Task(id, tuple(lap * laps + [Errand(pts[0], 0.0)]), release, deadline, priority,
                "patrol")
