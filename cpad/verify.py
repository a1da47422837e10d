"""Exhaustive check of every interleaving of moves for small coordinations.

Each robot's progress is abstracted to a position per critical section ``k``:
``FREE`` (driving, far from the section), ``APPROACH`` (driving, at its hold point's doorstep, so
"approaching" for the soft-priority rule), ``HOLD`` (waiting at the hold point), ``IN`` (just
inside the section, owning its regions) and ``DEEP`` (at the far end of the section: past every
event a hard precedence may name inside it); then ``DONE``. Moves only go forward:

* FREE -> APPROACH and APPROACH -> HOLD always (a robot may always slow down and stop);
* APPROACH -> IN and HOLD -> IN when the real :class:`~cpad.runtime.Arbiter` grants the section;
* IN -> DEEP and DEEP -> FREE of the next section (or DONE): a robot inside a section never
  waits at a hold point. A follower (a convoy's, or following in a same-direction region) is
  the one exception: it stays behind its leader, so while its leader still owns a region the two
  share, the follower does not move on.

A robot DONE at a goal that lies inside regions keeps owning those regions forever.

Plan-ordered steps (:attr:`cpad.types.CriticalSection.step`): a step's hold point lies inside the
sections before it, so there DEEP stops at the next step's hold point, and the robot waits at
HOLD of the step still owning the regions of the earlier sections it has not left (its state is
derived from its arc length: :func:`_stepped_state`); a follower still behind its leader in a
region of an earlier section does not move on either.

A state is *stuck* when some robot is not done and no move is enabled, *unsafe* when two robots
own one region, unless one follows the other in a same-direction region they may share (a
convoy, or following on: :attr:`Coordination.follow`). Because positions
only advance, the state graph is acyclic and a search without stuck states proves every
interleaving reaches the end (no deadlock, no livelock).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from .builder import Coordination
from .certificate import Certificate, certify
from .errors import InputError
from .runtime import Arbiter, RobotMode, RobotState

__all__ = ["explore", "Exploration", "certify", "Certificate"]

FREE, APPROACH, HOLD, IN, DEEP = range(5)
_PHASES = 5
_NAMES = {FREE: "free", APPROACH: "approach", HOLD: "hold", IN: "in", DEEP: "deep"}


@dataclass
class Exploration:
    states: int
    stuck: list = field(default_factory=list)    # example stuck states (readable)
    unsafe: list = field(default_factory=list)   # example unsafe states (readable)
    terminal: int = 0
    shared: int = 0     # states where a convoy shares a region (both own it)

    @property
    def ok(self) -> bool:
        return not self.stuck and not self.unsafe


def explore(coord: Coordination, *, policy: str = "cpad", max_states: int = 2_000_000,
            keep: int = 5) -> Exploration:
    """Visit every reachable abstract state of ``coord`` under ``policy``.

    A coordination with trails (:attr:`~cpad.Coordination.trails`) is refused: a trail's bound
    moves with the leader's progress, which these abstract states do not have; its proof is
    exact elsewhere (``cpad._trails``: the tables on the geometry, the fixed point for
    liveness, checked when such a coordination is built or read)."""
    if coord.trails:
        raise InputError("explore: this coordination has trails, which the abstract states do "
                         "not model; their liveness is the fixed point cpad._trails.reachable "
                         "checked when it was built or read")
    arb = Arbiter(coord, policy=policy)
    robots = list(coord.paths)
    secs = {r: coord.sections_of(r) for r in robots}
    region_ids = sorted(arb.priority)
    # Position encoding per robot: _PHASES * k + phase, or _PHASES * len(sections) for DONE.
    start = []
    for r in robots:
        st = arb.state(r)
        start.append(IN if secs[r] and secs[r][0].id in st.granted else (FREE if secs[r] else 0))
    start_prio = tuple(arb.priority[k] for k in region_ids)
    init = (tuple(start), start_prio, _following(arb, robots))
    seen = {init}
    queue = deque([init])
    res = Exploration(0)
    done_pos = {r: _PHASES * len(secs[r]) for r in robots}
    stepped = {r for r in robots if any(x.step for x in secs[r])}

    while queue:
        state = queue.popleft()
        res.states += 1
        if res.states > max_states:
            raise RuntimeError(f"more than {max_states} states")
        pos, prio, follow = state
        _load(arb, coord, robots, secs, pos, prio, region_ids, follow)
        # safety
        sharing = False
        for rid, holders in arb.owner.items():
            if len(holders) > 1:
                if _shared(arb, rid, holders):
                    sharing = True
                elif len(res.unsafe) < keep:
                    res.unsafe.append(_describe(robots, secs, pos))
        res.shared += sharing
        finished = all(p == done_pos[r] for r, p in zip(robots, pos))
        if finished:
            res.terminal += 1
            continue
        # followers kept behind a leader, from the state as loaded (before any trial grant)
        held_back = {r for r, p in zip(robots, pos) if p != done_pos[r]
                     and (p % _PHASES in (IN, DEEP) or r in stepped)
                     and _behind_leader(coord, arb, r, secs[r][p // _PHASES])}
        moves = []
        for idx, r in enumerate(robots):
            p = pos[idx]
            if p == done_pos[r]:
                continue
            k, phase = divmod(p, _PHASES)
            if phase == FREE:
                moves.append((idx, _PHASES * k + APPROACH, None))
            elif phase == APPROACH:
                moves.append((idx, _PHASES * k + HOLD, None))
            elif phase in (IN, DEEP) and r not in held_back:
                nxt = _PHASES * k + DEEP if phase == IN else (
                    _PHASES * (k + 1) if k + 1 < len(secs[r]) else done_pos[r])
                moves.append((idx, nxt, None))
            if phase in (APPROACH, HOLD):
                _load(arb, coord, robots, secs, pos, prio, region_ids, follow)
                if arb.try_grant(r, secs[r][k].id):
                    new_prio = tuple(arb.priority[x] for x in region_ids)
                    moves.append((idx, _PHASES * k + IN, (new_prio, _following(arb, robots))))
        if not moves:
            if len(res.stuck) < keep:
                res.stuck.append(_describe(robots, secs, pos))
            continue
        for idx, newp, granted in moves:
            npos = pos[:idx] + (newp,) + pos[idx + 1:]
            if granted is None:  # a robot moved on: who follows whom in what it left goes
                left = robots[idx]
                nfollow = follow if newp % _PHASES != FREE and newp != done_pos[left] else \
                    frozenset(x for x in follow if left not in x[1:])
                nxt = (npos, prio, nfollow)
            else:
                nxt = (npos, *granted)
            if nxt not in seen:
                seen.add(nxt)
                queue.append(nxt)
    return res


def _shared(arb: Arbiter, rid: int, holders) -> bool:
    """Whether the robots holding ``rid`` may: two, one following the other in a region the
    coordination lets them share (a convoy's, or any same-direction one with following on)."""
    if len(holders) != 2 or not arb.coord.may_share(rid):
        return False
    a, b = holders
    return arb.leader_of(a, rid) == b or arb.leader_of(b, rid) == a


def _behind_leader(coord: Coordination, arb: Arbiter, robot, sec) -> bool:
    """Whether ``robot`` shares a region it owns with a convoy leader that still owns it
    (the follower keeps its gap behind the leader until the leader has left it): a region of
    ``sec``, or, with steps, of an earlier section it still owns."""
    return any(arb.leader_of(robot, rid) is not None
               for rid in (*sec.regions, *arb.state(robot).owned))


def _describe(robots, secs, pos):
    out = {}
    for r, p in zip(robots, pos):
        k, phase = divmod(p, _PHASES)
        out[r] = "done" if k >= len(secs[r]) else f"{_NAMES[phase]} section {secs[r][k].id}"
    return out


def _following(arb: Arbiter, robots) -> frozenset:
    """Who follows whom now: (region, follower, leader) triples."""
    return frozenset((rid, r, L) for r in robots for rid, L in arb.state(r).leaders)


def _load(arb: Arbiter, coord: Coordination, robots, secs, pos, prio, region_ids,
          follow=frozenset()) -> None:
    """Put the arbiter in the concrete state that the abstract one stands for."""
    leaders: dict = {}
    for rid, f, L in follow:
        leaders.setdefault(f, set()).add((rid, L))
    states = []
    for r, p in zip(robots, pos):
        k, phase = divmod(p, _PHASES)
        ss = secs[r]
        if any(x.step for x in ss):
            states.append(_stepped_state(arb, coord, r, ss, k, phase, leaders.get(r, ())))
            continue
        if k >= len(ss):
            L = coord.paths[r].length
            # parked at a goal inside regions: it keeps them
            owned = [rid for rid in (ss[-1].regions if ss else ())
                     if arb.interval(rid, r)[1] >= L - 1e-9]
            states.append(RobotState(r, L, 0.0, RobotMode.ARRIVED, next_section=k,
                                     owned=frozenset(owned), leaders=frozenset(leaders.get(r, ()))))
            continue
        sec = ss[k]
        prev_end = ss[k - 1].span.hi if k > 0 else 0.0
        if phase == FREE:
            s = min(prev_end, sec.hold_s)  # far from the section if there is room, else at it
            states.append(RobotState(r, s, 0.0, RobotMode.MOVING, next_section=k))
        elif phase in (APPROACH, HOLD):
            mode = RobotMode.MOVING if phase == APPROACH else RobotMode.HOLDING
            states.append(RobotState(r, sec.hold_s, 0.0, mode, next_section=k))
        else:
            s = sec.span.lo + 1e-6 if phase == IN else max(sec.span.lo, sec.span.hi - 1e-6)
            states.append(RobotState(r, s, 0.0, RobotMode.MOVING, next_section=k,
                                     granted=frozenset({sec.id}), owned=frozenset(sec.regions),
                                     leaders=frozenset(leaders.get(r, ()))))
    arb.set_state(states, dict(zip(region_ids, prio)))


def _stepped_position(coord: Coordination, ss, k: int, phase: int) -> float:
    """Arc length [m] of abstract position (k, phase) of a robot with step sections: at the
    hold point (free, approach, hold), just inside (in), or at the far end of section ``k``
    but not past the next step's hold point, which may lie inside it (deep); never behind the
    position before it."""
    s = 0.0
    for j in range(k + 1):
        sec = ss[j]
        last = DEEP if j < k else phase
        for ph in range(last + 1):
            if ph in (FREE, APPROACH, HOLD):
                x = sec.hold_s
            elif ph == IN:
                x = sec.span.lo + 1e-6
            else:
                x = sec.span.hi - 1e-6
                if j + 1 < len(ss) and ss[j + 1].step:
                    x = min(x, ss[j + 1].hold_s)
            s = max(s, x)
    return s


def _stepped_state(arb: Arbiter, coord: Coordination, r, ss, k: int, phase: int, leaders
                   ) -> RobotState:
    """The concrete state of a robot with step sections at (k, phase): it holds every section
    up to ``k`` whose hold point it has passed (``k`` itself once in it) and not yet left, and
    owns their regions it has not left (a region reaching its goal is kept)."""
    L = coord.paths[r].length
    if k >= len(ss):
        s, mode, upto = L, RobotMode.ARRIVED, len(ss)
    else:
        s = _stepped_position(coord, ss, k, phase)
        mode = RobotMode.HOLDING if phase == HOLD else RobotMode.MOVING
        upto = k + 1 if phase in (IN, DEEP) else k
    nxt = 0
    while nxt < len(ss) and s >= ss[nxt].span.hi - 1e-9 and ss[nxt].span.hi < L - 1e-9:
        nxt += 1
    granted, owned = set(), set()
    for sec in ss[nxt:upto]:
        granted.add(sec.id)
        for rid in sec.regions:
            hi = arb.interval(rid, r)[1]
            if s < hi - 1e-9 or hi >= L - 1e-9:
                owned.add(rid)
    if mode is RobotMode.ARRIVED:
        granted = set()
    return RobotState(r, s, 0.0, mode, next_section=min(nxt, len(ss)) if k < len(ss) else k,
                      granted=frozenset(granted), owned=frozenset(owned),
                      leaders=frozenset(leaders))
