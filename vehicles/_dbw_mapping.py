"""Role mapping for CAN drive-by-wire: which DBC message and signal carries each role.

A mapping is a TOML file (``vehicles/pacmod2.toml`` and ``vehicles/pacmod3.toml`` are shipped
for AutonomouStuff PACMod v2 and PACMod 3, found by their names) that names, for every *role*
the driver needs, the DBC message and signal that carry it, plus the vehicle's geometry, pedal
calibration, control gains and watchdog times.
Another drive-by-wire DBC is therefore configuration, not code.

Roles
-----
Commands (sent by the driver every control period):
  ``enable`` (on/off values), ``accelerator`` (pedal fraction 0..1), ``brake`` (0..1),
  ``steering`` (steering-wheel angle [rad], optional ``rate_signal`` for its speed limit),
  ``gear`` (choice names for ``forward``/``neutral``/``park``/``reverse``), optional
  ``clear_override``.
Reports (received): ``speed`` [m/s] (optional validity: ``valid_signal``, a signal of the
  frame that reads 0 when the value is unusable, or ``invalid_values``, names in the signal's
  own DBC value table that mark it unusable, as PACMod 3 (DBC 14) marks ``VEHICLE_SPEED``
  ``ERROR`` / ``NOT_AVAIL`` / ``RESERVED``; the names are resolved to raw values with the
  DBC, never written as numbers here), ``steering``
  (steering-wheel angle [rad]), ``enabled`` (1 when the by-wire system has control);
  any other named report role (``brake``, ``gear``, ...) is decoded and exposed as is.
Faults: ``[[faults]]`` entries naming a report signal that is non-zero while the fault is
  active, with the text to surface in :attr:`VehicleStatus.fault`; ``timeout = true`` marks a
  communication timeout (the kit stopped hearing our commands), which the driver recovers
  from on its own (``watchdog.max_recoveries``) rather than latching FAULT.
Protocol fields (PACMod 3 and other kits without one global enable):
  ``[command_frames.<MESSAGE>]`` names a command message's ``enable`` (per-system enables;
  then ``commands.enable`` may be left out), ``clear_override``, ``clear_faults``, a rolling
  ``counter`` (+1 modulo 2**bits in every frame) and its ``complement`` (bitwise); a message
  named here is sent every period even when no role drives it (PACMod 3's ``GLOBAL_CMD``).
  ``[report_frames.<MESSAGE>]`` names a report message's ``enabled`` signal (a required
  report role ``enabled.<MESSAGE>``: the vehicle is enabled when all of them are 1), its
  ``override`` (a fault the driver does not fight), ``faults = {SIGNAL = "text"}`` and
  ``timeouts = [SIGNAL, ...]``: which of those faults are communication timeouts.

Signals of a command message that no role drives are sent as the ``[constants.<MESSAGE>]``
value, or 0 (clipped into the signal's DBC range) when none is given.

The file is checked against a msgspec schema (types, ranges, unknown keys) and then for the
rules that span keys; every error is a :class:`DbwConfigError` naming the file, the key and the
value. Names are checked against the DBC by :class:`vehicles._dbw_codec.DbwCodec`.
"""

from __future__ import annotations

import difflib
import math
import pathlib
import re
from dataclasses import dataclass, field
from importlib import resources
from typing import Annotated, Any, Mapping, Union, get_args, get_origin, get_type_hints

import msgspec

from cpad._deps import require
from cpad._files import read_text
from cpad.errors import InputError

__all__ = [
    "DbwConfigError", "DbwFileNotFound", "VehicleConfig", "ControlConfig", "WatchdogConfig",
    "CommandRole", "ReportRole", "FaultRole", "CommandFrame", "ReportFrame", "DbwMapping",
    "load_mapping", "default_mapping_path", "shipped_mappings", "mapping_path",
]

FORMAT = 1
REQUIRED_COMMANDS = ("accelerator", "brake", "steering", "gear")
OPTIONAL_COMMANDS = ("enable", "clear_override")   # enable: or command_frames.<M>.enable
REQUIRED_REPORTS = ("speed", "steering")   # and "enabled", or report_frames with enabled
GEARS = ("forward", "neutral", "park", "reverse")


class DbwConfigError(InputError):
    """A DBC or a role mapping that the driver cannot use; the message names file, key, value."""


class DbwFileNotFound(DbwConfigError, FileNotFoundError):
    """A DBC or mapping file that does not exist (also a :class:`FileNotFoundError`)."""


def default_mapping_path() -> pathlib.Path:
    """The PACMod v2 mapping shipped with the driver (package data ``vehicles/pacmod2.toml``)."""
    return pathlib.Path(str(resources.files("vehicles").joinpath("pacmod2.toml")))


def shipped_mappings() -> dict[str, pathlib.Path]:
    """The mappings shipped with the driver, by name (``pacmod2``, ``pacmod3``)."""
    root = pathlib.Path(str(resources.files("vehicles")))
    return {p.stem: p for p in sorted(root.glob("*.toml"))}


def mapping_path(mapping: str | pathlib.Path | None) -> pathlib.Path:
    """The file of ``mapping``: ``None`` (PACMod v2), a shipped name (``"pacmod3"``) or a path."""
    if mapping is None:
        return default_mapping_path()
    if isinstance(mapping, str) and "/" not in mapping and "\\" not in mapping \
            and not mapping.endswith(".toml"):
        shipped = shipped_mappings()
        if mapping in shipped:
            return shipped[mapping]
        if not pathlib.Path(mapping).is_file():
            raise DbwFileNotFound(f"drive-by-wire mapping {mapping!r} is neither a shipped "
                                    f"mapping ({', '.join(shipped)}) nor a file")
    return pathlib.Path(mapping)


# ------------------------------------------------------------------------------------------
# Value types. The three tables of numbers are msgspec Structs: the schema of their TOML
# tables is the type itself (ranges in the annotations, unknown keys refused).
# ------------------------------------------------------------------------------------------
_BIG = 1e6
Positive = Annotated[float, msgspec.Meta(gt=0.0, le=_BIG)]
NonNeg = Annotated[float, msgspec.Meta(ge=0.0, le=_BIG)]
Unit = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Finite = Annotated[float, msgspec.Meta(ge=-_BIG, le=_BIG)]
Name = Annotated[str, msgspec.Meta(min_length=1, max_length=256)]


class _Table(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    pass


class VehicleConfig(_Table, kw_only=True):
    kind: Name = "drive-by-wire"
    wheelbase: Positive = 1.75            # [m] rear axle to front axle
    max_wheel_angle: Annotated[float, msgspec.Meta(gt=0.0, lt=math.pi / 2)] = 0.61  # [rad]
    steering_ratio: Positive = 18.0       # [-] steering-wheel angle per road-wheel angle
    steering_sign: Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)] = 1.0  # +1: positive = left
    max_steering_rate: Positive = 6.0     # [rad/s] steering-wheel speed limit
    max_speed: Positive = 4.0             # [m/s]
    max_accel: Positive = 1.0             # [m/s^2]
    max_decel: Positive = 2.5             # [m/s^2] planned braking
    throttle_accel: Positive = 2.0        # [m/s^2] acceleration at full accelerator, flat ground
    throttle_per_speed: NonNeg = 0.05     # [1/(m/s)] pedal fraction that holds 1 m/s vs drag
    brake_decel: Positive = 5.0           # [m/s^2] deceleration at full brake
    park_on_close: bool = False           # shift to park before disabling in close()

    @property
    def min_turning_radius(self) -> float:
        """[m] radius of the rear-axle midpoint at full lock (bicycle model)."""
        return self.wheelbase / math.tan(self.max_wheel_angle)


class ControlConfig(_Table, kw_only=True):
    period: Positive = 0.02               # [s] low-level loop period (50 Hz)
    lookahead_min: Positive = 1.5         # [m] pure-pursuit lookahead at standstill
    lookahead_gain: NonNeg = 0.8          # [s] lookahead added per m/s
    lookahead_max: Positive = 8.0         # [m]
    speed_kp: NonNeg = 1.2                # [(m/s^2)/(m/s)]
    speed_ki: NonNeg = 0.4                # [(m/s^2)/m]
    speed_kd: NonNeg = 0.0                # [(m/s^2)/(m/s^2)]
    integral_limit: Positive = 1.0        # [m/s^2] anti-windup clamp of the integral term
    coast_band: NonNeg = 0.15             # [m/s^2] |demand| below which no pedal is pressed
    lateral_accel: Positive = 1.5         # [m/s^2] curve speed limit
    stop_tolerance: Positive = 0.05       # [m] distance to a stop point counted as "there"
    latency: NonNeg = 0.06                # [s] report age + actuator lag, predicted over
    hold_brake: Unit = 0.4                # [0..1] brake while standing
    emergency_brake: Unit = 1.0           # [0..1]
    max_accelerator: Unit = 0.8           # [0..1] accelerator ceiling
    stopped_speed: Positive = 0.05        # [m/s] below this the vehicle counts as stopped
    frame_gap: Annotated[float, msgspec.Meta(ge=0.0, le=0.002)] = 0.0
    # [s] pause between the command frames of one period (PACMod 3: at least 500 us)


class WatchdogConfig(_Table, kw_only=True):
    mission_timeout: Positive = 0.2       # [s] mission side silent this long while moving -> stop
    report_timeout: Positive = 0.2        # [s] a required report missing this long -> stop, LOST
    connect_timeout: Positive = 2.0       # [s] wait for the first reports when opening
    enable_timeout: Positive = 1.0        # [s] wait for the ECU to report enabled
    enable_after: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.1
    # [s] "disable" sent this long before "enable" when opening and clearing faults: ECUs that
    # enable on the 0 -> 1 edge (PACMod 3) see one, after valid counters were received
    max_recoveries: Annotated[int, msgspec.Meta(ge=0, le=1000)] = 3
    # automatic re-engagements after communication timeouts (the kit's command timeouts, stale
    # reports) within recovery_window; the next one latches FAULT (0: every one latches FAULT)
    recovery_window: Positive = 60.0      # [s]
    recovery_backoff: NonNeg = 0.5        # [s] standstill after the first re-engagement before
    #                     driving on, doubled for each further one in the window (at most 16x)
    recovery_timeout: Positive = 2.0      # [s] a re-engagement not enabled within this -> FAULT


@dataclass(frozen=True, slots=True)
class CommandRole:
    role: str
    message: str
    signal: str
    scale: float = 1.0                 # signal units per driver unit
    rate_signal: str | None = None     # steering: speed-limit signal
    values: Mapping[str, float] = field(default_factory=dict)  # enable on/off, gear choices


@dataclass(frozen=True, slots=True)
class ReportRole:
    role: str
    message: str
    signal: str
    scale: float = 1.0                 # driver units per signal unit
    valid_signal: str | None = None    # frame dropped for this role when this signal is 0
    range: tuple[float, float] | None = None  # driver units; outside -> dropped as corrupt
    invalid_values: tuple[str, ...] = ()  # value-table names of ``signal`` that mark it unusable


@dataclass(frozen=True, slots=True)
class FaultRole:
    message: str
    signal: str
    text: str
    override: bool = False             # cleared by the clear_override command
    timeout: bool = False              # a communication timeout: recovered from automatically


class CommandFrame(_Table, kw_only=True):
    """Protocol fields of one command message (``[command_frames.<MESSAGE>]``).

    ``enable``: set to 1 while the driver commands by-wire control, else 0 (PACMod 3 enables
    each system by its own command message); ``clear_override`` / ``clear_faults``: 1 while
    :meth:`~vehicles.can_dbw.CanDbwVehicle.clear_faults` clears; ``counter``: a rolling
    counter, +1 modulo ``2**bits`` in every frame sent; ``complement``: the bitwise complement
    of that frame's counter (in the complement signal's bits).
    """

    message: str = ""
    enable: Name | None = None
    clear_override: Name | None = None
    clear_faults: Name | None = None
    counter: Name | None = None
    complement: Name | None = None


class ReportFrame(_Table, kw_only=True):
    """Status fields of one report message (``[report_frames.<MESSAGE>]``).

    ``enabled``: 1 while this system is under by-wire control (a required report: every one
    must be fresh and all must be 1 once enabled); ``override``: 1 while a person's input is
    latched (an override fault: the driver stops commanding rather than fight the person);
    ``faults``: ``{signal: text}``, each non-zero while that fault is active; ``timeouts``: the
    signals of ``faults`` that are communication timeouts (the driver re-engages after them).
    """

    message: str = ""
    enabled: Name | None = None
    override: Name | None = None
    faults: dict[Name, Name] = msgspec.field(default_factory=dict)
    timeouts: list[Name] = msgspec.field(default_factory=list)


@dataclass(frozen=True, slots=True)
class DbwMapping:
    source: str
    name: str
    vehicle: VehicleConfig
    control: ControlConfig
    watchdog: WatchdogConfig
    commands: Mapping[str, CommandRole]
    reports: Mapping[str, ReportRole]
    faults: tuple[FaultRole, ...]
    constants: Mapping[str, Mapping[str, float]]
    command_frames: Mapping[str, CommandFrame] = field(default_factory=dict)
    report_frames: Mapping[str, ReportFrame] = field(default_factory=dict)

    @property
    def enabled_roles(self) -> tuple[str, ...]:
        """The report roles that say "by-wire enabled" (``enabled`` and one per report frame
        with an ``enabled`` signal); the vehicle is enabled when all of them are non-zero."""
        return tuple(r for r in self.reports if r == "enabled" or r.startswith("enabled."))

    @property
    def required_reports(self) -> tuple[str, ...]:
        """Report roles that must stay fresh (``watchdog.report_timeout``) while open."""
        return ("speed", "steering") + self.enabled_roles


# ------------------------------------------------------------------------------------------
# The file's schema (the tables that name DBC messages and signals)
# ------------------------------------------------------------------------------------------
class _Command(_Table, kw_only=True):
    message: Name
    signal: Name
    scale: Finite = 1.0


class _Enable(_Command, kw_only=True):
    on: Finite = 1.0
    off: Finite = 0.0


class _Steering(_Command, kw_only=True):
    rate_signal: Name | None = None


Gear = Union[Name, Annotated[int, msgspec.Meta(ge=0, le=1 << 32)]]


class _Gear(_Command, kw_only=True):
    forward: Gear
    neutral: Gear | None = None
    park: Gear | None = None
    reverse: Gear | None = None


class _Commands(_Table, kw_only=True):
    enable: _Enable | None = None
    accelerator: _Command
    brake: _Command
    steering: _Steering
    gear: _Gear
    clear_override: _Command | None = None


class _Report(_Table, kw_only=True):
    message: Name
    signal: Name
    scale: Finite = 1.0
    valid_signal: Name | None = None
    range: tuple[Finite, Finite] | None = None
    invalid_values: list[Name] = msgspec.field(default_factory=list)


class _Fault(_Table, kw_only=True):
    message: Name
    signal: Name
    text: Name
    override: bool = False
    timeout: bool = False


class _Document(_Table, kw_only=True):
    format: int
    name: Name | None = None
    description: str = ""
    vehicle: VehicleConfig = VehicleConfig()
    control: ControlConfig = ControlConfig()
    watchdog: WatchdogConfig = WatchdogConfig()
    commands: _Commands
    # tables keyed by role or message name: each entry is converted on its own (below), so
    # that an error names its key
    reports: dict[str, dict] = msgspec.field(default_factory=dict)
    faults: list[_Fault] = msgspec.field(default_factory=list)
    constants: dict[str, dict] = msgspec.field(default_factory=dict)
    command_frames: dict[str, dict] = msgspec.field(default_factory=dict)
    report_frames: dict[str, dict] = msgspec.field(default_factory=dict)


def _toml():
    try:
        import tomllib  # Python >= 3.11
        return tomllib
    except ImportError:  # pragma: no cover - Python 3.10
        return require("tomli", "can")


_WORDS = (("float", "a number"), ("int", "an integer"), ("str", "a string"),
          ("bool", "true or false"), ("object", "a table"), ("array", "an array"),
          ("int | str", "a choice name or an integer"), ("str | null", "a string"))
_AT = re.compile(r"^(.*) - at `\$(.*)`$", re.S)


def _schema_type(cls: Any, parts: list[str]) -> Any:
    """The Struct type at ``parts`` below ``cls`` (for "did you mean" hints), or None."""
    for part in parts:
        while get_origin(cls) in (Union, Annotated) or type(cls).__name__ == "UnionType":
            args = [a for a in get_args(cls) if a is not type(None)]
            cls = args[0] if get_origin(cls) is not Annotated else get_args(cls)[0]
        if isinstance(cls, type) and issubclass(cls, msgspec.Struct):
            cls = get_type_hints(cls, include_extras=True).get(part)
        elif get_origin(cls) in (dict, list):
            cls = get_args(cls)[-1]
        else:
            return None
    while get_origin(cls) in (Union, Annotated) or type(cls).__name__ == "UnionType":
        cls = [a for a in get_args(cls) if a is not type(None)][0] if \
            get_origin(cls) is not Annotated else get_args(cls)[0]
    return cls if isinstance(cls, type) and issubclass(cls, msgspec.Struct) else None


def _convert(value: Any, cls: Any, source: str, where: str, root: Any = None) -> Any:
    """``msgspec.convert`` with its error rewritten as ``file: key: what, got value``."""
    try:
        return msgspec.convert(value, cls)
    except msgspec.ValidationError as e:
        m = _AT.match(str(e))
        what, at = (m.group(1), m.group(2)) if m else (str(e), "")
        key = (where + at) if where else at.lstrip(".")
        key = key.lstrip(".")
        parts = [p for p in re.split(r"\.|\[(\d+)\]", at) if p]
        unknown = re.match(r"Object contains unknown field `(.+)`", what)
        missing = re.match(r"Object missing required field `(.+)`", what)
        if unknown:
            known = sorted(getattr(_schema_type(cls, parts), "__struct_fields__", ()))
            hint = difflib.get_close_matches(unknown.group(1), known, n=1)
            raise DbwConfigError(f"{source}: {_join(key, unknown.group(1))}: unknown key"
                                 + (f" (did you mean {hint[0]!r}?)" if hint else "")) from None
        if missing:
            raise DbwConfigError(f"{source}: {_join(key, missing.group(1))}: missing") from None
        bad: Any = value
        try:
            for p in parts:
                bad = bad[int(p)] if p.isdigit() else bad[p]
            what = re.sub(r", got `[^`]*`$", "", what)      # the value itself, not its type
            got = f", got {bad!r}"
        except (KeyError, IndexError, TypeError, ValueError):
            got = ""
        for typ, words in _WORDS:
            what = what.replace(f"Expected `{typ}`", f"must be {words}")
        if "got" in what:
            got = ""
        raise DbwConfigError(f"{source}: {key or '<top>'}: {what}{got}") from None


def _join(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


def load_mapping(path: str | pathlib.Path | None = None) -> DbwMapping:
    """Read and type-check a role mapping TOML file (``None``: the shipped PACMod v2 mapping;
    a shipped mapping's name, e.g. ``"pacmod3"``, or a path).

    Raises
    ------
    DbwFileNotFound
        ``path`` does not exist (a :class:`DbwConfigError` and a :class:`FileNotFoundError`).
    DbwConfigError
        Bad TOML, a missing or mistyped key; the message names the file and the key.
    """
    p = mapping_path(path)
    if not p.exists():
        raise DbwFileNotFound(f"drive-by-wire mapping not found: {p}")
    source = str(p)
    text = read_text(p, "MAX_CONFIG_BYTES", "drive-by-wire mapping", error=DbwConfigError)
    try:
        raw = _toml().loads(text)
    except (UnicodeDecodeError, ValueError) as e:  # tomllib.TOMLDecodeError is a ValueError
        raise DbwConfigError(f"{source}: not valid TOML: {e}") from None

    def err(key: str, msg: str) -> DbwConfigError:
        return DbwConfigError(f"{source}: {key}: {msg}")

    if raw.get("format") != FORMAT:
        raise err("format", f"must be {FORMAT}, got {raw.get('format')!r}")
    doc = _convert(raw, _Document, source, "")
    veh, ctl = doc.vehicle, doc.control
    if veh.steering_sign not in (-1.0, 1.0):
        raise err("vehicle.steering_sign", f"must be 1 or -1, got {veh.steering_sign}")
    if ctl.lookahead_max < ctl.lookahead_min:
        raise err("control.lookahead_max",
                  f"{ctl.lookahead_max} is below lookahead_min {ctl.lookahead_min}")

    commands: dict[str, CommandRole] = {}
    for role in ("enable",) + REQUIRED_COMMANDS + OPTIONAL_COMMANDS[1:]:  # the order sent
        c = getattr(doc.commands, role)
        if c is None:
            continue
        values: dict[str, Any] = {}
        if isinstance(c, _Enable):
            values = {"on": c.on, "off": c.off}
        elif isinstance(c, _Gear):
            values = {g: getattr(c, g) for g in GEARS if getattr(c, g) is not None}
        commands[role] = CommandRole(role, c.message, c.signal, c.scale,
                                     getattr(c, "rate_signal", None), values)

    reports: dict[str, ReportRole] = {}
    for role in REQUIRED_REPORTS:
        if role not in doc.reports:
            raise err(f"reports.{role}", "missing table (a required report role)")
    for role, t in doc.reports.items():
        key = f"reports.{role}"
        if role.startswith("enabled."):
            raise err(key, "report roles 'enabled.<MESSAGE>' come from "
                      "[report_frames.<MESSAGE>] enabled = ...")
        rp = _convert(t, _Report, source, key)
        if rp.range is not None and not rp.range[0] < rp.range[1]:
            raise err(f"{key}.range", f"must be [low, high] with low < high, got {list(rp.range)}")
        if len(set(rp.invalid_values)) != len(rp.invalid_values):
            raise err(f"{key}.invalid_values", f"names a value twice: {rp.invalid_values}")
        reports[role] = ReportRole(role, rp.message, rp.signal, rp.scale, rp.valid_signal,
                                   rp.range, tuple(rp.invalid_values))
    for i, f in enumerate(doc.faults):
        if f.override and f.timeout:
            raise err(f"faults[{i}].timeout", "an override is not a communication timeout "
                      "(a person took control: it stays latched)")
    faults = [FaultRole(f.message, f.signal, f.text, f.override, f.timeout) for f in doc.faults]
    constants = {msg: {sig: _convert(v, Finite, source, f"constants.{msg}.{sig}")
                       for sig, v in t.items()} for msg, t in doc.constants.items()}

    cframes: dict[str, CommandFrame] = {}
    for msg, t in doc.command_frames.items():
        cf = msgspec.structs.replace(
            _convert(t, CommandFrame, source, f"command_frames.{msg}"), message=msg)
        if cf.complement and not cf.counter:
            raise err(f"command_frames.{msg}.complement", "needs a counter in the same message")
        cframes[msg] = cf
    rframes: dict[str, ReportFrame] = {}
    for msg, t in doc.report_frames.items():
        key = f"report_frames.{msg}"
        ft = _convert(t.get("faults", {}), dict, source, f"{key}.faults")
        texts = {sig: _convert(v, Name, source, f"{key}.faults.{sig}") for sig, v in ft.items()}
        rf = msgspec.structs.replace(_convert(t, ReportFrame, source, key), message=msg,
                                     faults=texts)
        rframes[msg] = rf
        # lowered into report roles and faults, which the codec decodes like any other
        if rf.enabled:
            reports[f"enabled.{msg}"] = ReportRole(f"enabled.{msg}", msg, rf.enabled)
        if rf.override:
            faults.append(FaultRole(msg, rf.override,
                                    f"override on {msg}: a person took manual control", True))
        for sig in rf.timeouts:
            if sig not in texts:
                raise err(f"{key}.timeouts", f"{sig!r} is not one of its faults "
                          f"({', '.join(texts) or 'none'})")
        faults.extend(FaultRole(msg, sig, text, timeout=sig in rf.timeouts)
                      for sig, text in texts.items())
    if "enable" not in commands and not any(c.enable for c in cframes.values()):
        raise err("commands.enable", "missing table (a required command role), and no "
                  "[command_frames.<MESSAGE>] has an enable signal")
    if "enabled" not in reports and not any(f.enabled for f in rframes.values()):
        raise err("reports.enabled", "missing table (a required report role), and no "
                  "[report_frames.<MESSAGE>] has an enabled signal")
    return DbwMapping(source, doc.name or p.stem, veh, ctl, doc.watchdog, commands, reports,
                      tuple(faults), constants, cframes, rframes)
