"""The fleet's messages: typed schemas (msgspec Structs), their codec and the value
conversions that travel in them (vehicle status, obstacle states).

A message is a UTF-8 JSON object ``{"v": 1, "type": KIND, ...}``. :func:`decode` parses it
strictly against the schema of its type (no int for a string, no bool for an int, finite
numbers, at most :data:`cpad.limits.MAX_MESSAGE_BYTES`) and raises :class:`MessageError`
naming the message type and the field (``decide.step: Expected `int`, got `str```); extra
fields are ignored (forward compatible within a version). It returns the message as plain
Python values (a dict), so the receivers read it as before.

>>> decode(encode("decide", step=3, t=0.3), "decide")["step"]
3
"""

from __future__ import annotations

import hashlib
import math
import re
from typing import Annotated, Any, Mapping, Sequence, Union

import msgspec

from ..errors import InputError
from ..limits import MAX_DOCUMENT_BYTES, MAX_MESSAGE_BYTES
from ..runtime import ObstacleState
from ..types import Observation
from ..vehicle import Pose, VehicleState, VehicleStatus

__all__ = ["SCHEMA_VERSION", "MessageError", "encode", "decode", "decode_msg", "encode_msg",
           "encode_obstacles",
           "decode_obstacles", "decode_observations", "status_to_dict", "status_from_dict", "REPLY", "MESSAGE_TYPES",
           "path_id"]

SCHEMA_VERSION = 1


class MessageError(InputError):
    """A message that fails validation; the receiver logs it and drops it."""


# A finite float: JSON has no NaN, and 1e999 parses as inf, which the bounds refuse.
Num = Annotated[float, msgspec.Meta(ge=-1e300, le=1e300)]
OptNum = Union[Num, None]


class _Msg(msgspec.Struct, tag_field="type", kw_only=True):
    v: int


class _FromController(_Msg):
    robot: str
    session: int
    seq: int
    t: Num


class HeldGrant(msgspec.Struct):
    sid: int
    gid: str


class Report(_FromController, tag="report"):
    s: Num
    speed: Num
    mode: str
    held: list[HeldGrant]
    epoch: Union[str, None]
    layout: str = ""
    path: str = ""         # path_id of the path ``s`` is measured on ("": not said)


class Ack(_FromController, tag="ack"):
    sid: int
    gid: str


class Poll(_FromController, tag="poll"):
    pass


class Sync(_FromController, tag="sync"):
    pass


class Replan(_FromController, tag="replan"):
    """The controller swaps its robot's path (it stands outside every region)."""
    path: str                          # path_id of the new path
    points: list[tuple[Num, Num]]


class Decide(_Msg, tag="decide"):
    step: int
    t: Num
    # {path id: [[s, speed], ...]}, checked per path by decode_obstacles (naming the path)
    obstacles: Union[dict[str, Any], None] = None


class Status(_Msg, tag="status"):
    pass


class Obstacles(_Msg, tag="obstacles"):
    """From the world (or a watcher) to a free-running arbiter: where the moving obstacles
    are on their virtual paths now (``states``, as in ``decide``), and virtual paths to add or
    remove (a layout change)."""
    seq: int
    states: Union[dict[str, Any], None] = None
    add: list["VirtualPath"] = []
    remove: list[str] = []


class Offer(msgspec.Struct):
    sid: int
    gid: str


class Decision(_Msg, tag="decision"):
    robot: str
    seq: int               # the controller's request it answers (a push: the latest seen)
    epoch: str
    step: Union[int, None]
    limit: Num
    section: Union[int, None]
    reason: str
    replan: bool
    offers: list[Offer]
    leases: dict[str, Num]
    recovering: bool
    layout: str
    path: str = ""         # path_id of the robot's path the limit is measured on
    n: int = 0             # the arbiter's count of decisions sent to this robot (an older one
    #                        arriving late is not taken)
    pushed: bool = False   # published at once (another robot's report made it possible)


class Layout(_Msg, tag="layout"):
    robot: str
    seq: int
    epoch: str
    layout: str
    coord: dict[str, Any]


class Confirm(_Msg, tag="confirm"):
    robot: str
    seq: int
    epoch: str
    sid: int
    gid: str
    ok: bool
    lease: Num


class Decided(_Msg, tag="decided"):
    step: int
    epoch: str
    recovering: bool
    events: list[dict[str, Any]]


class Refused(_Msg, tag="refused"):
    why: str


class Tick(_Msg, tag="tick"):
    step: int
    t: Num
    phase: str
    status: Union[dict[str, Any], None] = None


class VStatus(_Msg, tag="vstatus"):
    robot: str
    step: int
    phase: str
    ok: bool
    why: str = ""
    x: Num = 0.0
    y: Num = 0.0
    s: Num = 0.0
    speed: Num = 0.0
    state: str = "idle"
    busy: bool = False
    held: list[int] = []
    waiting_time: Num = 0.0
    checkpoints_held: int = 0
    arrival_time: OptNum = None
    replans: int = 0
    held_at: list[tuple[Num, Union[int, None], str]] = []
    started: bool = False
    leases_expired: int = 0
    reason: str = ""
    replan: bool = False
    commands: Union[list[dict[str, Any]], None] = None


class ObservationItem(msgspec.Struct):
    """One :class:`~cpad.types.Observation` as ``Observation.to_dict()`` writes it."""
    t: Num
    position: tuple[Num, Num]
    size: Annotated[float, msgspec.Meta(ge=0.0, le=1e300)] = 0.5
    kind: str = "unknown"
    track_id: Union[int, str, None] = None
    velocity: Union[tuple[Num, Num], None] = None


class Observations(_Msg, tag="observations"):
    """What a robot's sensors see (moving objects from its occupancy grid, people, ...): the
    one observation format of a fleet (``FleetBus.share_observations``; read by the
    map-watching agent and the watcher node)."""
    source: str
    items: list[dict[str, Any]]      # Observation.to_dict() each: decode_observations
    t: OptNum = None                 # [s] the batch's time (an empty batch: nobody seen)


class VirtualPath(msgspec.Struct):
    id: str
    path: list[tuple[Num, Num]]
    radius: Num
    speed: Num
    active: bool = True


class VirtualPaths(_Msg, tag="virtual_paths"):
    source: str
    items: list[VirtualPath]


class NodeCounters(msgspec.Struct, kw_only=True):
    """What a free-running node went through so far (running totals, so the last one that
    arrived is the node's account even if its process died)."""
    leases_expired: int = 0      # grants dropped before their hold point: the lease ran out
    retries: int = 0             # requests to the arbiter sent again (lost or unanswered)
    offline_cycles: int = 0      # cycles without an answer from the arbiter
    link_losses: int = 0         # times the arbiter became unreachable
    link_restorations: int = 0   # ... and reachable again
    arbiter_restarts: int = 0    # new arbiter epochs seen
    recoveries: int = 0          # driver re-engagements (the driver's own count)


class State(_Msg, tag="state"):
    robot: str
    t: Num
    s: Num
    speed: Num
    mode: str
    pose: Union[tuple[Num, Num, Num], None] = None    # (x, y, yaw) in the fleet frame
    path: str = ""                                     # path_id of the path ``s`` measures
    # -- free-running nodes (additive): what the fleet's outcome is assembled from
    started: bool = False              # its mission started (after its start delay)
    layout: str = ""                   # the layout its controller holds ("": the first)
    reason: str = ""                   # why its last decision holds it ("": it does not)
    waiting_for: str = ""              # the robot or obstacle that reason names
    held_regions: list[int] = []       # regions of the confirmed grants it holds
    expired: list[tuple[int, Num]] = []   # (section, hold_s): lease ran out, not held again
    fault: str = ""                    # the vehicle's fault text, if any
    counters: Union[NodeCounters, None] = None
    # its mission's own account (cpad.mission.MissionStats), as the in-process run reports it
    waiting_time: Num = 0.0            # [s] stopped at hold points so far
    checkpoints_held: int = 0          # stops at hold points so far
    last_hold: Union[tuple[Union[int, None], str], None] = None   # (section, why) of the last


# -- the dispatcher (cpad.fleet.dispatch_node): on ``arbiter/dispatch`` and ``tasks/submit`` --
class Join(_Msg, tag="join"):
    """From the dispatcher: parked ``robot``'s next leg, to join the running coordination."""
    robot: str
    seq: int
    path: str                          # path_id of the points
    points: list[tuple[Num, Num]]


class Joined(_Msg, tag="joined"):
    """The arbiter's answer to a ``join``: ``status`` accepted, retry (later may do: the
    robots in the way) or refused, with the reason; the layout and path it made."""
    robot: str
    seq: int
    status: str
    reason: str = ""
    robots: list[str] = []
    layout: str = ""
    path: str = ""


class Robots(_Msg, tag="robots"):
    """From the dispatcher: where every robot stands now."""
    seq: int


class RobotNow(msgspec.Struct):
    s: Num
    length: Num
    parked: bool
    waiting: bool
    path: str


class Fleet(_Msg, tag="fleet"):
    """The arbiter's answer to ``robots``."""
    seq: int
    epoch: str
    recovering: bool
    robots: dict[str, RobotNow]


class Submit(_Msg, tag="submit"):
    """A task for the dispatcher, as a scenario's ``[[tasks]]`` entry
    (:meth:`cpad.tasks.Task.from_dict`)."""
    task: dict[str, Any]


class Submitted(_Msg, tag="submitted"):
    """The dispatcher's answer to ``submit``: ``status`` accepted or refused, and why."""
    status: str
    id: str = ""
    why: str = ""


_TYPES = (Report, Ack, Poll, Sync, Replan, Decide, Status, Obstacles, Decision, Layout, Confirm, Decided,
          Refused, Tick, VStatus, Observations, VirtualPaths, State, Join, Joined, Robots, Fleet,
          Submit, Submitted)
#: message type name -> its schema (a msgspec Struct)
MESSAGE_TYPES: dict[str, type] = {t.__struct_config__.tag: t for t in _TYPES}

#: what the arbiter answers to each of a controller's requests
REPLY = {"report": "decision", "poll": "decision", "ack": "confirm", "sync": "layout",
         "replan": "decision"}

_decoder = msgspec.json.Decoder(Union[_TYPES], strict=True)


class _Head(msgspec.Struct):
    """Just enough of a message to name it in an error."""
    v: Any = None
    type: Any = None


_head = msgspec.json.Decoder(_Head)
_AT = re.compile(r"^(.*?)(?: - at `\$(.*)`)?$", re.S)
_MISSING = re.compile(r"Object missing required field `(\w+)`")


def _limit(kind: object) -> int:
    return MAX_DOCUMENT_BYTES if kind == "layout" else MAX_MESSAGE_BYTES


def _error(kind: str, e: msgspec.ValidationError) -> MessageError:
    text = str(e)
    miss = _MISSING.search(text)
    m = _AT.match(text)
    where = m.group(2) if m else None
    if miss:
        return MessageError(f"{kind}{where or ''} message lacks field {miss.group(1)!r}")
    what = m.group(1) if m else text
    if "out of range" in what:
        what += " (numbers must be finite)"
    return MessageError(f"{kind}{where or ''}: {what}")


def encode(kind: str, **fields: Any) -> bytes:
    """A message as UTF-8 JSON with the schema version, ``{"v": 1, "type": kind, ...}``,
    checked against the schema of ``kind`` (a bad field raises :class:`MessageError` here, at
    the sender, naming it)."""
    typ = MESSAGE_TYPES.get(kind)
    if typ is None:
        raise MessageError(f"unknown message type {kind!r}")
    try:
        msg = msgspec.convert({**fields, "v": SCHEMA_VERSION, "type": kind}, typ, strict=True)
    except msgspec.ValidationError as e:
        raise _error(kind, e) from None
    out = msgspec.json.encode(msg)
    if len(out) > _limit(kind):
        raise MessageError(f"{kind} message of {len(out)} bytes is over the limit of "
                           f"{_limit(kind)} (cpad.limits.MAX_MESSAGE_BYTES)")
    return out


def decode(payload: bytes, *expected: str) -> dict[str, Any]:
    """Parse and validate a message (of one of the ``expected`` types, if given); raise
    :class:`MessageError` naming what is wrong.

    >>> decode(b'{"v": 1, "type": "decide", "step": "3", "t": 0}')
    Traceback (most recent call last):
    ...
    cpad.fleet.messages.MessageError: decide.step: Expected `int`, got `str`
    """
    return msgspec.to_builtins(decode_msg(payload, *expected))


def decode_msg(payload: bytes, *expected: str) -> Any:
    """:func:`decode`, returning the message as its schema's Struct (``Report``,
    ``Decision``, ...): what a receiver on the hot path reads, without a dict in between."""
    try:
        raw = bytes(payload)
    except TypeError:
        raise MessageError(f"message must be bytes, got {type(payload).__name__}") from None
    if len(raw) <= MAX_MESSAGE_BYTES:
        # the common case: one parse; the slow path below names what is wrong
        try:
            msg = _decoder.decode(raw)
        except (msgspec.ValidationError, msgspec.DecodeError, RecursionError):
            pass
        else:
            if msg.v == SCHEMA_VERSION and (not expected or msg.__struct_config__.tag in expected):
                return msg
    if len(raw) > MAX_DOCUMENT_BYTES:
        raise MessageError(f"message of {len(raw)} bytes is over the limit of "
                           f"{MAX_DOCUMENT_BYTES} (cpad.limits.MAX_DOCUMENT_BYTES)")
    try:
        head = _head.decode(raw)
    except msgspec.ValidationError:
        raise MessageError("message must be a JSON object") from None
    except msgspec.DecodeError as e:
        raise MessageError(f"not a JSON message: {e}") from None
    except RecursionError:
        raise MessageError("not a JSON message: nested too deep to read") from None
    if head.v != SCHEMA_VERSION or isinstance(head.v, bool):
        raise MessageError(f"schema version {head.v!r} is not {SCHEMA_VERSION}")
    kind = head.type
    if not isinstance(kind, str) or kind not in MESSAGE_TYPES or (expected and kind not in expected):
        raise MessageError(f"unexpected message type {kind!r}"
                           + (f" (want {', '.join(expected)})" if expected else ""))
    if len(raw) > _limit(kind):
        raise MessageError(f"{kind} message of {len(raw)} bytes is over the limit of "
                           f"{_limit(kind)} (cpad.limits.MAX_MESSAGE_BYTES)")
    try:
        return _decoder.decode(raw)
    except msgspec.ValidationError as e:
        raise _error(kind, e) from None
    except msgspec.DecodeError as e:
        raise MessageError(f"not a JSON message: {e}") from None
    except RecursionError:
        raise MessageError(f"{kind}: nested too deep to read") from None


_encoder = msgspec.json.Encoder()


def encode_msg(msg: Any) -> bytes:
    """A message Struct built by its sender (its fields typed by construction) as JSON;
    :func:`encode` checks a dict of fields against the schema instead."""
    return _encoder.encode(msg)


_States = list[tuple[OptNum, Num]]


def encode_obstacles(states: Mapping[str, Sequence[ObstacleState]]) -> dict[str, list]:
    """Moving obstacles per virtual path as JSON: ``{path id: [[s, speed], ...]}`` (the
    ``obstacles`` field of a ``decide`` message)."""
    return {str(k): [[None if st.s is None else float(st.s), float(st.speed)] for st in v]
            for k, v in states.items()}


def decode_obstacles(d: Any) -> dict[str, list[ObstacleState]] | None:
    """The inverse of :func:`encode_obstacles`; None stays None ("keep the last states")."""
    if d is None:
        return None
    if not isinstance(d, dict):
        raise MessageError(f"decide.obstacles must be an object, got {type(d).__name__}")
    out = {}
    for k, items in d.items():
        try:
            checked = msgspec.convert(items, _States, strict=True)
        except msgspec.ValidationError as e:
            raise _error(f"decide.obstacles[{k!r}]", e) from None
        out[str(k)] = [ObstacleState(s, speed) for s, speed in checked]
    return out


def decode_observations(items: Any) -> list[Observation]:
    """The ``items`` of an ``observations`` message as :class:`~cpad.types.Observation` s,
    each checked strictly against :class:`ObservationItem` (a string for a number, a position
    of three numbers or a non-finite one raise :class:`MessageError` naming the item)."""
    try:
        checked = msgspec.convert(items, list[ObservationItem], strict=True)
    except msgspec.ValidationError as e:
        raise _error("observations.items", e) from None
    try:
        return [Observation(o.t, o.position, o.size, o.kind, o.track_id, o.velocity)
                for o in checked]
    except ValueError as e:
        raise MessageError(f"observations.items: {e}") from None


class _StatusMsg(msgspec.Struct):
    state: VehicleState
    x: Num
    y: Num
    yaw: Num
    speed: Num
    progress: OptNum
    t: Num
    fault: str = ""


def status_to_dict(st: VehicleStatus) -> dict[str, Any]:
    """A :class:`~cpad.vehicle.VehicleStatus` as JSON (floats round-trip exactly)."""
    return {"state": st.state.value, "x": float(st.pose.x), "y": float(st.pose.y),
            "yaw": float(st.pose.yaw), "speed": float(st.speed),
            "progress": None if st.progress is None else float(st.progress), "t": float(st.t),
            "fault": st.fault}


def status_from_dict(d: Any) -> VehicleStatus:
    """The inverse of :func:`status_to_dict`; raises :class:`MessageError` naming the field."""
    try:
        m = msgspec.convert(d, _StatusMsg, strict=True)
    except msgspec.ValidationError as e:
        raise _error("status", e) from None
    return VehicleStatus(m.state, Pose(m.x, m.y, m.yaw), m.speed, m.progress, m.t, m.fault)


def path_id(path: Any) -> str:
    """A short name of a path's geometry: reports and decisions name the path they measure,
    so a late report on an old path is never read on a new one (the same on every node and
    after an arbiter restart from the persisted layout)."""
    pts = path.to_list() if hasattr(path, "to_list") else path
    return hashlib.blake2s(msgspec.json.encode(pts), digest_size=6).hexdigest()


def finite(where: str, v: Any) -> float:
    """``v`` as a finite float, or a :class:`MessageError` naming ``where``."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise MessageError(f"{where} = {v!r} must be a finite number")
    return float(v)
