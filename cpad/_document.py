"""Reading a coordination document (the JSON of :meth:`Coordination.to_dict`), checked.

The shape is checked by msgspec against the structs below (its messages name the key path, e.g.
``at `$.regions[0].on_a```); then what the shape cannot say: finite numbers, known robots and
regions, intervals on the paths, every region guarded by a section of each of its robots, hold
points outside regions, complete priorities, and hard precedences and convoys that an execution
can keep. A document that passes is one the runtime can execute without a collision between
robots or a deadlock, as a built one.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
from typing import Any, Mapping, Optional, Union

import msgspec

from . import limits
from .coordination import CoordinationFormatError
from .errors import InputError
from .geometry import Footprint, Interval, Path
from .types import (Trail, Action, ActionKind, Checkpoint, CheckpointKind, ConflictRegion, Convoy,
                    CriticalSection, HardPrecedence, MissionPlan, ObstaclePath, Problem,
                    ProblemKind, RegionKind)

__all__ = ["coordination_from_document", "load_json", "parse_json", "read_document",
           "read_json_object"]

_Id = Union[str, int]
_Pair = tuple[float, float]
_TOL = 1e-6  # [m] slack on intervals read back from a document (rounding in other writers)


class _RobotDoc(msgspec.Struct):
    path: list[_Pair]
    radius: float
    speed: float
    stopping_distance: float


class _ObstacleDoc(msgspec.Struct):
    path: list[_Pair]
    radius: float
    speed: float = 1.3
    active: bool = True


class _RegionDoc(msgspec.Struct):
    id: int
    a: _Id
    b: _Id
    on_a: _Pair
    on_b: _Pair
    kind: RegionKind
    obstacle: bool = False


class _SectionDoc(msgspec.Struct):
    id: int
    robot: _Id
    span: _Pair
    regions: list[int]
    hold_s: float
    step: bool = False


class _CheckpointDoc(msgspec.Struct):
    robot: _Id
    s: float
    section: int
    regions: list[int]
    kind: CheckpointKind = CheckpointKind.SOFT


class _HardDoc(msgspec.Struct):
    before: _Id
    after: _Id
    region: Optional[int] = None
    s: Optional[float] = None


class _ConvoyDoc(msgspec.Struct):
    leader: _Id
    follower: _Id
    gap: float = 1.0


class _ProblemDoc(msgspec.Struct):
    kind: ProblemKind
    robots: list[_Id]
    message: str
    region: Optional[int] = None
    where: Optional[_Pair] = None
    blocking: bool = False


class _TrailDoc(msgspec.Struct):
    robot: _Id
    leader: _Id
    region: int
    leader_s: list[float]
    bound: list[float]


class _ActionDoc(msgspec.Struct):
    kind: ActionKind
    s: float
    section: Optional[int] = None
    detail: str = ""


class _PlanDoc(msgspec.Struct):
    robot: _Id
    actions: list[_ActionDoc]


class _Doc(msgspec.Struct):
    format: int
    margin: float
    robots: dict[str, Any]              # each a _RobotDoc (converted one by one, to name it)
    regions: list[_RegionDoc]
    sections: dict[str, Any]            # each a list of _SectionDoc
    checkpoints: list[_CheckpointDoc]
    priority: dict[int, _Id]
    hard: list[_HardDoc]
    convoys: list[_ConvoyDoc]
    problems: list[_ProblemDoc]
    plans: dict[str, Any]               # each a _PlanDoc
    forced: list[_HardDoc] = []
    obstacles: dict[str, Any] = {}      # each an _ObstacleDoc
    initial_owner: dict[int, _Id] = {}
    initial_convoy: dict[int, _Id] = {}
    follow: bool = False
    follow_gap: float = 1.0
    plan_order: bool = False
    trails: list[_TrailDoc] = []


def _trails(docs: list, paths: dict, by_id: dict) -> list:
    """The trails of a document, checked: robots and regions that exist and match, rows a
    :class:`~cpad.types.Trail` takes, and no robot stuck whatever the timing (the fixed point
    of :mod:`cpad._trails` from the starts)."""
    from . import _trails as T

    out = []
    for k, x in enumerate(docs):
        reg = by_id.get(x.region)
        if reg is None or reg.obstacle or {x.robot, x.leader} != {reg.a, reg.b}:
            raise _bad(f"trails[{k}]: region {x.region} is not a region of robots {x.robot!r} "
                       f"and {x.leader!r}")
        try:
            out.append(Trail(x.robot, x.leader, x.region, tuple(x.leader_s), tuple(x.bound)))
        except InputError as e:
            raise _bad(f"trails[{k}]: {e}") from None
    if out:
        # a robot that waits on a trail may be inside a region it shares: only regions with a
        # robot that never trails (a replanned one) may be exclusive, or it waits owning one
        trailing = {t.robot for t in out} | {t.leader for t in out}
        done = {t.region for t in out}
        for reg in by_id.values():
            if not reg.obstacle and reg.id not in done and {reg.a, reg.b} <= trailing:
                raise _bad(f"trails: region {reg.id} of {reg.a!r} and {reg.b!r} has no trail "
                           f"though both pass others on trails (it could be waited for by "
                           f"one waiting inside it)")
        bad, stuck = T.deadlocks({r: p.length for r, p in paths.items()}, out)
        if bad:
            raise _bad(f"trails: {bad[0].robot!r} starts where {bad[0].leader!r} has still to "
                       f"drive (region {bad[0].region})")
        for r, s, t in stuck:
            raise _bad(f"trails: {r!r} can never pass s={s:.2f} (behind {t.leader!r} in region "
                       f"{t.region}): the trails deadlock")
    return out


def _bad(msg: str) -> CoordinationFormatError:
    return CoordinationFormatError(f"coordination: {msg}")


def parse_json(text: str | bytes, what: str, *, error: type[Exception] = InputError) -> Any:
    """The JSON value of ``text``, or ``error`` with a one-line message opening with ``what``
    (a file name, "coordination", ...): not text, not UTF-8, not JSON (the parser's line and
    column), or nested deeper than the parser goes (its RecursionError, e.g. a hundred
    thousand ``[``: never raised as such); over ``cpad.limits.MAX_DOCUMENT_BYTES``: an
    :class:`~cpad.InputError` naming the limit."""
    if not isinstance(text, (str, bytes, bytearray)):
        raise error(f"{what}: expected JSON text, got {type(text).__name__}")
    limits.check_count(len(text), limits.MAX_DOCUMENT_BYTES, f"{what}: document bytes")
    try:
        return json.loads(text)
    except RecursionError:
        raise error(f"{what}: not JSON: nested too deep to read (RecursionError)") from None
    except ValueError as e:  # JSONDecodeError (names line and column), bad UTF-8
        raise error(f"{what}: not JSON: {str(e).splitlines()[0] if str(e) else type(e).__name__}"
                    ) from None


def read_document(path: str | os.PathLike, what: str = "file") -> bytes:
    """The bytes of the file ``path``, or an :class:`~cpad.InputError` naming it: no such
    ``what``, over ``cpad.limits.MAX_DOCUMENT_BYTES`` (refused before reading), or it cannot
    be read."""
    p = pathlib.Path(path)
    try:
        size = p.stat().st_size
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what}") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read: {e.strerror or e}") from None
    if size > limits.MAX_DOCUMENT_BYTES:
        raise InputError(f"{path}: {size} bytes is over the limit of "
                         f"{limits.MAX_DOCUMENT_BYTES} (cpad.limits.MAX_DOCUMENT_BYTES)")
    try:
        return p.read_bytes()
    except OSError as e:
        raise InputError(f"{path}: cannot read: {e.strerror or e}") from None


def read_json_object(path: str | os.PathLike, what: str = "file") -> dict[str, Any]:
    """The JSON object in the file ``path`` (:func:`read_document`, :func:`parse_json`), or an
    :class:`~cpad.InputError` naming the file, also when the document is not an object."""
    d = parse_json(read_document(path, what), str(path))
    if not isinstance(d, dict):
        raise InputError(f"{path}: expected a JSON object, got {type(d).__name__}")
    return d


def load_json(text: str | bytes) -> Any:
    """The JSON value of ``text``, or a :class:`CoordinationFormatError` (not text, too large,
    not JSON): :func:`parse_json` of a coordination."""
    return parse_json(text, "coordination", error=CoordinationFormatError)


def _finite(x: float, where: str, lo: float | None = None, *, positive: bool = False) -> float:
    if not math.isfinite(x) or (lo is not None and x < lo) or (positive and x <= 0):
        need = "a positive" if positive else "a non-negative" if lo is not None else "a"
        raise _bad(f"{where} must be {need} finite number, got {x!r}")
    return float(x)


def _interval(pair: tuple[float, float], where: str, length: float) -> Interval:
    lo, hi = pair
    if not (math.isfinite(lo) and math.isfinite(hi)) or not (-_TOL <= lo <= hi <= length + _TOL):
        raise _bad(f"{where} = [{lo!r}, {hi!r}] is not an interval on the path [0, {length:.6g}]")
    return Interval(max(lo, 0.0), min(hi, length))


def _path(points: list, where: str) -> Path:
    limits.check_count(len(points), limits.MAX_WAYPOINTS, f"coordination: {where} waypoints")
    try:
        return Path(points, name=where)
    except ValueError as e:
        raise _bad(str(e)) from None


def coordination_from_document(cls, d: Mapping[str, Any]):
    """``cls`` (a :class:`~cpad.coordination.Coordination`) from a checked document."""
    if not isinstance(d, Mapping):
        raise _bad(f"expected a JSON object, got {type(d).__name__}")
    if d.get("format") != 1:
        raise _bad(f"format {d.get('format')!r} is not supported (expected 1)")
    try:
        doc = msgspec.convert(d, _Doc, str_keys=True)
    except msgspec.ValidationError as e:
        raise _bad(str(e)) from None
    for name, typ in (("robots", _RobotDoc), ("obstacles", _ObstacleDoc),
                      ("sections", list[_SectionDoc]), ("plans", _PlanDoc)):
        table = getattr(doc, name)
        for k, v in table.items():
            try:
                table[k] = msgspec.convert(v, typ, str_keys=True)
            except msgspec.ValidationError as e:
                raise _bad(f"{name}[{k!r}]: {e}".replace("`$", f"`{name}[{k!r}]")) from None
    limits.check_count(len(doc.robots) + len(doc.obstacles), limits.MAX_ROBOTS,
                       "coordination: robots and obstacles")
    limits.check_count(sum(len(v.path) for v in (*doc.robots.values(), *doc.obstacles.values())),
                       limits.MAX_TOTAL_WAYPOINTS, "coordination: waypoints over all paths")
    margin = _finite(doc.margin, "margin", 0.0)
    paths, footprints, speeds, stops = {}, {}, {}, {}
    for r, v in doc.robots.items():
        w = f"robots[{r!r}]"
        paths[r] = _path(v.path, f"{w}.path")
        if not (math.isfinite(v.radius) and v.radius > 0):
            raise _bad(f"{w}.radius must be a positive finite number [m], got {v.radius!r}")
        footprints[r] = Footprint(v.radius)
        speeds[r] = _finite(v.speed, f"{w}.speed", positive=True)
        stops[r] = _finite(v.stopping_distance, f"{w}.stopping_distance", 0.0)
    obstacles = {}
    for o, v in doc.obstacles.items():
        w = f"obstacles[{o!r}]"
        if o in paths:
            raise _bad(f"{w}: id {o!r} is also a robot id")
        p = _path(v.path, f"{w}.path")
        obstacles[o] = ObstaclePath(p, _finite(v.radius, f"{w}.radius", positive=True),
                                    _finite(v.speed, f"{w}.speed"), v.active)
    length = {**{r: p.length for r, p in paths.items()},
              **{o: op.path.length for o, op in obstacles.items()}}

    regions, by_id = [], {}
    for k, x in enumerate(doc.regions):
        w = f"regions[{k}]"
        if x.id in by_id or x.id < 0:
            raise _bad(f"{w}.id = {x.id} is negative or given twice")
        if x.a not in paths:
            raise _bad(f"{w}.a = {x.a!r} is not a robot")
        if x.b not in length or x.b == x.a:
            raise _bad(f"{w}.b = {x.b!r} is not another robot or an obstacle")
        if x.obstacle != (x.b in obstacles):
            raise _bad(f"{w}.obstacle = {x.obstacle} but {x.b!r} is "
                       f"{'an obstacle' if x.b in obstacles else 'a robot'}")
        reg = ConflictRegion(x.id, x.a, x.b, _interval(x.on_a, f"{w}.on_a", length[x.a]),
                             _interval(x.on_b, f"{w}.on_b", length[x.b]), x.kind, x.obstacle)
        regions.append(reg)
        by_id[x.id] = reg

    sections = _sections(doc, paths, by_id)
    priority = {}
    for reg in regions:
        w = doc.priority.get(reg.id)
        if w not in (reg.a, reg.b) or (reg.obstacle and w != reg.b):
            raise _bad(f"priority[{reg.id}] = {w!r} is not "
                       + (f"the obstacle {reg.b!r}" if reg.obstacle else
                          f"one of the region's robots {reg.a!r}, {reg.b!r}"))
        priority[reg.id] = w
    extra = sorted(set(doc.priority) - set(by_id))
    if extra:
        raise _bad(f"priority names regions {extra} that do not exist")

    sec_by_id = {s.id: s for v in sections.values() for s in v}
    checkpoints = []
    for k, x in enumerate(doc.checkpoints):
        sec = sec_by_id.get(x.section)
        if sec is None or sec.robot != x.robot:
            raise _bad(f"checkpoints[{k}]: section {x.section} is not a section of {x.robot!r}")
        checkpoints.append(Checkpoint(x.robot, _finite(x.s, f"checkpoints[{k}].s", 0.0),
                                      x.section, tuple(x.regions), x.kind))
    hard = [_hard(h, f"hard[{k}]", paths, by_id) for k, h in enumerate(doc.hard)]
    forced = [_hard(h, f"forced[{k}]", paths, by_id) for k, h in enumerate(doc.forced)]
    convoys = []
    for k, x in enumerate(doc.convoys):
        if not (math.isfinite(x.gap) and x.gap >= 0):
            raise _bad(f"convoys[{k}].gap must be a non-negative finite number, got {x.gap!r}")
        convoys.append(Convoy(x.leader, x.follower, x.gap))
    trails = _trails(doc.trails, paths, by_id)
    problems = [Problem(x.kind, tuple(x.robots), x.region, x.where, x.message, x.blocking)
                for x in doc.problems]
    initial_owner = _initial(doc.initial_owner, "initial_owner", by_id, sections)
    initial_convoy = _initial(doc.initial_convoy, "initial_convoy", by_id, sections)
    plans = {}
    for r, x in doc.plans.items():
        if r not in paths or x.robot != r:
            raise _bad(f"plans[{r!r}] is not the plan of a robot (robot {x.robot!r})")
        plans[r] = MissionPlan(r, tuple(Action(a.kind, _finite(a.s, f"plans[{r!r}] action s"),
                                               a.section, a.detail) for a in x.actions))

    coord = cls(paths=paths, footprints=footprints, speeds=speeds, stopping_distance=stops,
                margin=margin, regions=regions, sections=sections, checkpoints=checkpoints,
                priority=priority, hard=hard, forced=forced, convoys=convoys,
                obstacles=obstacles, problems=problems, initial_owner=initial_owner,
                initial_convoy=initial_convoy, plans=plans, follow=doc.follow,
                follow_gap=_finite(doc.follow_gap, "follow_gap", 0.0), plan_order=doc.plan_order,
                trails=trails)
    _check_steps(sections, by_id, hard + forced)
    # What no execution could keep: convoys in a cycle, hard precedences in a cycle with path
    # order (the builder's own checks).
    from . import _orders

    _orders.check_convoy_names(convoys, paths)
    cyc = _orders.precedence_cycle(coord, hard + forced)
    if cyc:
        from .coordination import HardCycleError

        raise HardCycleError("coordination: hard precedences form a cycle with path order: "
                             + ", ".join(f"{h.before!r} before {h.after!r} in region {h.region}"
                                         for h in cyc))
    coord.removed_id_floor = max(by_id, default=-1)
    _certified(coord)
    return coord


def _certified(coord) -> None:
    """A document's claims are never trusted: its conflicts are found again from its paths and
    footprints and each must be covered (:func:`cpad.certify`). A document that calls itself
    feasible and is not proven so is refused, naming the field and the conflict; one that says
    it is not feasible (blocking problems: its robots are asked to replan) is read as it is, as
    :func:`cpad.build` leaves it."""
    from .certificate import certify

    if coord.feasible and not (cert := certify(coord)):
        raise _bad(f"the document is not safe as it claims: {cert.why()}")


def _sections(doc: _Doc, paths: Mapping, by_id: Mapping) -> dict:
    """Sections per robot, checked: each of a robot's regions lies in exactly one of its
    sections, the sections are in path order, and hold points lie outside every region."""
    seen: set = set()
    out = {}
    for r, secs in doc.sections.items():
        if r not in paths:
            raise _bad(f"sections[{r!r}]: no such robot")
        L = paths[r].length
        row, prev_hi, prev_lo = [], 0.0, 0.0
        for k, x in enumerate(secs):
            w = f"sections[{r!r}][{k}]"
            if x.id in seen:
                raise _bad(f"{w}.id = {x.id} is given twice")
            seen.add(x.id)
            if x.robot != r:
                raise _bad(f"{w}.robot = {x.robot!r} is not {r!r}")
            span = _interval(x.span, f"{w}.span", L)
            hold = _finite(x.hold_s, f"{w}.hold_s", 0.0)
            if x.step and not (doc.plan_order and row):
                raise _bad(f"{w}.step: only a plan-ordered coordination (plan_order) has steps, "
                           "and never as a robot's first section")
            if x.step and not (prev_lo - _TOL <= hold <= span.lo + _TOL):
                raise _bad(f"{w}.hold_s = {hold!r} is not between the previous section's start "
                           f"{prev_lo:.6g} and the step's start {span.lo:.6g}")
            if not x.step and not (prev_hi - _TOL <= hold <= span.lo + _TOL):
                raise _bad(f"{w}.hold_s = {hold!r} is not between the previous section's end "
                           f"{prev_hi:.6g} and the section's start {span.lo:.6g}")
            for rid in x.regions:
                reg = by_id.get(rid)
                if reg is None or r not in (reg.a, reg.b):
                    raise _bad(f"{w}.regions: {rid!r} is not a region of {r!r}")
                iv = reg.interval(r)
                if not (span.lo - _TOL <= iv.lo and iv.hi <= span.hi + _TOL):
                    raise _bad(f"{w}: region {rid} [{iv.lo:.6g}, {iv.hi:.6g}] is not inside the "
                               f"span [{span.lo:.6g}, {span.hi:.6g}]")
            row.append(CriticalSection(x.id, r, span, tuple(x.regions), hold, bool(x.step)))
            prev_hi, prev_lo = max(prev_hi, span.hi), span.lo
        out[r] = row
    for r in paths:
        out.setdefault(r, [])
    covered: dict = {}
    for r, row in out.items():
        for s in row:
            for rid in s.regions:
                if (rid, r) in covered:
                    raise _bad(f"sections[{r!r}]: region {rid} is in two sections")
                covered[(rid, r)] = s
        holds = [s.hold_s for s in row if not s.step]  # a step waits inside (checked below)
        for reg in by_id.values():
            if r not in (reg.a, reg.b):
                continue
            if (reg.id, r) not in covered:
                raise _bad(f"sections[{r!r}]: region {reg.id} is in no section of {r!r}")
            iv = reg.interval(r)
            inside = [h for h in holds if iv.lo + _TOL < h < iv.hi - _TOL]
            if inside:
                raise _bad(f"sections[{r!r}]: hold point s={inside[0]:.6g} lies inside region "
                           f"{reg.id} [{iv.lo:.6g}, {iv.hi:.6g}]")
    return out


def _hard(x: _HardDoc, where: str, paths: Mapping, by_id: Mapping) -> HardPrecedence:
    for who in (x.before, x.after):
        if who not in paths:
            raise _bad(f"{where}: unknown robot {who!r}")
    reg = by_id.get(x.region)
    if reg is None or {reg.a, reg.b} != {x.before, x.after}:
        raise _bad(f"{where}.region = {x.region!r} is not a region of {x.before!r} and {x.after!r}")
    if x.s is None:
        raise _bad(f"{where}.s is missing")
    s = _finite(x.s, f"{where}.s", 0.0)
    if s > paths[x.before].length + _TOL:
        raise _bad(f"{where}.s = {s!r} is beyond {x.before!r}'s path "
                   f"(length {paths[x.before].length:.6g})")
    return HardPrecedence(x.before, x.after, x.region, s)


def _initial(d: Mapping, where: str, by_id: Mapping, sections: Mapping) -> dict:
    """Regions robots hold from the start: each in the robot's first section, which must start
    where the robot does (the robot owns that whole section from the start)."""
    out = {}
    for rid, who in d.items():
        reg = by_id.get(rid)
        first = (sections.get(who) or [None])[0]
        if reg is None or who not in (reg.a, reg.b) or first is None \
                or first.span.lo > _TOL or rid not in first.regions:
            raise _bad(f"{where}[{rid}] = {who!r}: not a robot whose first section starts "
                       f"where it does and holds region {rid}")
        out[rid] = who
    return out


def _check_steps(sections: Mapping, by_id: Mapping, precs: list) -> None:
    """A step's robot waits inside the regions it owns: those regions and the step's own must
    be ordered by precedences (the waits are then checked for cycles with the others)."""
    ordered = {(h.region, who) for h in precs for who in (h.before, h.after)}
    for r, row in sections.items():
        for s in row:
            if not s.step:
                continue
            inside = [rid for x in row for rid in x.regions
                      if by_id[rid].interval(r).lo - _TOL <= s.hold_s < by_id[rid].interval(r).hi]
            for rid in (*s.regions, *inside):
                if (rid, r) not in ordered:
                    raise _bad(f"sections[{r!r}]: step {s.id} waits at s={s.hold_s:.6g} with "
                               f"region {rid}, which no precedence orders")
