"""A role mapping bound to a DBC: frames encoded from role values, report frames decoded.

:func:`load_dbc` reads the DBC with cantools; :class:`DbwCodec` checks every message, signal and
choice name of a :class:`~vehicles._dbw_mapping.DbwMapping` against it (errors name the mapping
file, the key and the DBC), encodes the command messages of one control period (rolling
counters and complements included) and decodes report frames by the drop rules of
:meth:`DbwCodec.decode`. Only this module imports ``cantools`` (when a DBC is loaded).
"""

from __future__ import annotations

import difflib
import math
import pathlib
from dataclasses import dataclass
from typing import Any, Mapping

from cpad._deps import require
from cpad._files import read_bytes

from ._dbw_mapping import DbwConfigError, DbwFileNotFound, DbwMapping, ReportRole

__all__ = ["load_dbc", "DropReason", "DecodedFrame", "DbwCodec"]


def load_dbc(path: str | pathlib.Path):
    """Load a DBC with cantools; a file cantools refuses raises :class:`DbwConfigError`.

    >>> load_dbc("missing.dbc")
    Traceback (most recent call last):
    ...
    vehicles._dbw_mapping.DbwFileNotFound: DBC file not found: missing.dbc
    """
    p = pathlib.Path(path)
    if not p.exists():
        raise DbwFileNotFound(f"DBC file not found: {p}")
    cantools = require("cantools", "can")
    raw = read_bytes(p, "MAX_CONFIG_BYTES", "DBC file", error=DbwConfigError)
    try:
        text = raw.decode("cp1252")   # what cantools assumes for a DBC file
        return cantools.database.load_string(text, database_format="dbc", strict=True)
    except cantools.database.UnsupportedDatabaseFormatError as e:
        raise DbwConfigError(f"{p}: cantools cannot load this DBC: {e}") from None
    except (cantools.database.Error, UnicodeDecodeError, ValueError, KeyError) as e:
        raise DbwConfigError(
            f"{p}: cantools cannot load this DBC: {type(e).__name__}: {e}") from None


# ------------------------------------------------------------------------------------------
# Codec: the mapping bound to a DBC
# ------------------------------------------------------------------------------------------
class DropReason:
    """Why a received frame was dropped (keys of :meth:`DbwCodec.decode`'s drop counts)."""

    UNMAPPED = "unmapped id"          # no report role or fault lives in this frame id
    REMOTE_OR_ERROR = "remote or error frame"
    ID_FORMAT = "extended-id flag differs from the DBC"
    DLC = "wrong DLC"
    UNDECODABLE = "undecodable"
    OUT_OF_RANGE = "signal out of range"
    INVALID = "validity signal says invalid"


@dataclass(frozen=True, slots=True)
class DecodedFrame:
    """The roles one received frame carries (after the drop rules), in driver units."""

    message: str
    values: Mapping[str, float]        # report role -> value
    faults: Mapping[int, bool]         # index into mapping.faults -> active
    invalid: tuple[str, ...] = ()      # report roles in this frame dropped by their rule


class DbwCodec:
    """Encode command roles into frames and decode report frames, for one DBC + mapping.

    Construction checks every message, signal and choice name of the mapping against the DBC
    and raises :class:`DbwConfigError` naming the mapping file, the key and the bad value (with
    the closest DBC names).
    """

    def __init__(self, db: Any, mapping: DbwMapping, dbc_name: str = "DBC"):
        self.db = db
        self.mapping = mapping
        self._dbc = dbc_name
        self._by_name = {m.name: m for m in db.messages}
        src = mapping.source
        for role, c in mapping.commands.items():
            m = self._message(c.message, f"commands.{role}.message")
            self._signal(m, c.signal, f"commands.{role}.signal")
            if c.rate_signal:
                self._signal(m, c.rate_signal, f"commands.{role}.rate_signal")
        for msg, cf in mapping.command_frames.items():
            m = self._message(msg, f"command_frames.{msg}")
            for k in ("enable", "clear_override", "clear_faults", "counter", "complement"):
                sig = getattr(cf, k)
                if sig:
                    sd = self._signal(m, sig, f"command_frames.{msg}.{k}")
                    if k in ("counter", "complement") and (
                            sd.scale != 1 or sd.offset != 0 or sd.is_signed or sd.length > 32
                            or sd.is_float):
                        raise DbwConfigError(
                            f"{src}: command_frames.{msg}.{k}: signal {sig} of {self._dbc} is "
                            f"not an unsigned integer of at most 32 bits (scale {sd.scale}, "
                            f"offset {sd.offset}, {sd.length} bits)")
        for msg, rf in mapping.report_frames.items():
            m = self._message(msg, f"report_frames.{msg}")
            for k, sig in (("enabled", rf.enabled), ("override", rf.override)):
                if sig:
                    self._signal(m, sig, f"report_frames.{msg}.{k}")
            for sig in rf.faults:
                self._signal(m, sig, f"report_frames.{msg}.faults.{sig}")
        # (the roles and faults lowered from report_frames are checked above)
        for role, rp in mapping.reports.items():
            m = self._message(rp.message, f"reports.{role}.message")
            self._signal(m, rp.signal, f"reports.{role}.signal")
            if rp.valid_signal:
                self._signal(m, rp.valid_signal, f"reports.{role}.valid_signal")
        self._invalid_raw = self._invalid_values(mapping)
        for i, f in enumerate(mapping.faults):
            m = self._message(f.message, f"faults[{i}].message")
            self._signal(m, f.signal, f"faults[{i}].signal")
        for msg, sigs in mapping.constants.items():
            m = self._message(msg, f"constants.{msg}")
            for s in sigs:
                self._signal(m, s, f"constants.{msg}.{s}")
        # gear / enable values: resolve choice names to raw numbers
        gear = mapping.commands["gear"]
        gsig = self._by_name[gear.message].get_signal_by_name(gear.signal)
        self.gear_values: dict[str, float] = {}
        for g, v in gear.values.items():
            if isinstance(v, str):
                names = {str(n): int(k) for k, n in (gsig.choices or {}).items()}
                if v not in names:
                    raise DbwConfigError(
                        f"{src}: commands.gear.{g}: {v!r} is not a value of {gear.message}."
                        f"{gear.signal} in {self._dbc} (values: {', '.join(names) or 'none'})")
                self.gear_values[g] = float(names[v])
            else:
                self.gear_values[g] = float(v)
        # command messages in a fixed order, each with its default signal values
        self.command_messages: list[str] = list(mapping.command_frames)
        for c in mapping.commands.values():
            if c.message not in self.command_messages:
                self.command_messages.append(c.message)
        # rolling counters: the value sent last per message (the first frame sends 0)
        self._counters: dict[str, int] = {}
        self._masks: dict[str, tuple[int, int]] = {}
        for msg, cf in mapping.command_frames.items():
            if cf.counter:
                m = self._by_name[msg]
                n_c = m.get_signal_by_name(cf.counter).length
                n_x = m.get_signal_by_name(cf.complement).length if cf.complement else n_c
                self._masks[msg] = ((1 << n_c) - 1, (1 << n_x) - 1)
                self._counters[msg] = (1 << n_c) - 1
        self._defaults: dict[str, dict[str, float]] = {}
        for name in self.command_messages:
            m = self._by_name[name]
            d = {s.name: self._clip(s, 0.0) for s in m.signals}
            for s, v in mapping.constants.get(name, {}).items():
                d[s] = v
            self._defaults[name] = d
        # report frame ids -> roles
        self._rx: dict[int, tuple[Any, list[ReportRole], list[int]]] = {}
        for rp in mapping.reports.values():
            m = self._by_name[rp.message]
            self._rx.setdefault(m.frame_id, (m, [], []))[1].append(rp)
        for i, f in enumerate(mapping.faults):
            m = self._by_name[f.message]
            self._rx.setdefault(m.frame_id, (m, [], []))[2].append(i)
        self._enum_ok = {}
        for m, roles, faults in self._rx.values():
            for rp in roles:
                s = m.get_signal_by_name(rp.signal)
                # a value table that only marks unusable readings of a number (invalid_values)
                # does not make the signal an enumeration
                if s.choices and (m.name, s.name) not in self._invalid_raw:
                    self._enum_ok[(m.name, s.name)] = {int(k) for k in s.choices}

    def _invalid_values(self, mapping: DbwMapping) -> dict[tuple[str, str], frozenset[int]]:
        """(message, signal) -> the raw values its role's ``invalid_values`` name, from the
        signal's DBC value table (every raw value of a name: PACMod 3 has three RESERVED)."""
        out: dict[tuple[str, str], frozenset[int]] = {}
        for role, rp in mapping.reports.items():
            if not rp.invalid_values:
                continue
            key = f"reports.{role}.invalid_values"
            sd = self._by_name[rp.message].get_signal_by_name(rp.signal)
            table: dict[str, set[int]] = {}
            for raw, name in (sd.choices or {}).items():
                table.setdefault(str(name), set()).add(int(raw))
            if not table or sd.scale == 0:
                raise DbwConfigError(f"{mapping.source}: {key}: signal {rp.signal} of "
                                     f"{rp.message} has no value table (or a zero scale) in "
                                     f"{self._dbc}")
            raws: set[int] = set()
            for name in rp.invalid_values:
                if name not in table:
                    hint = difflib.get_close_matches(name, list(table), n=3)
                    raise DbwConfigError(
                        f"{mapping.source}: {key}: {name!r} is not a value of {rp.message}."
                        f"{rp.signal} in {self._dbc} (its values: "
                        f"{', '.join(hint or sorted(table)[:8])})")
                raws |= table[name]
            out[(rp.message, rp.signal)] = frozenset(raws)
        return out

    # -- checks --------------------------------------------------------------------------
    def _message(self, name: str, key: str):
        if name not in self._by_name:
            hint = difflib.get_close_matches(name, list(self._by_name), n=3)
            raise DbwConfigError(
                f"{self.mapping.source}: {key}: message {name!r} is not in {self._dbc}"
                + (f" (closest: {', '.join(hint)})" if hint else
                   f" ({len(self._by_name)} messages, e.g. {', '.join(list(self._by_name)[:5])})"))
        return self._by_name[name]

    def _signal(self, m: Any, name: str, key: str):
        names = [s.name for s in m.signals]
        if name not in names:
            raise DbwConfigError(
                f"{self.mapping.source}: {key}: signal {name!r} is not in message {m.name} of "
                f"{self._dbc} (signals: {', '.join(names) or 'none'})")
        return m.get_signal_by_name(name)

    @staticmethod
    def _clip(sig: Any, v: float) -> float:
        lo = sig.minimum if sig.minimum is not None else -math.inf
        hi = sig.maximum if sig.maximum is not None else math.inf
        return min(max(v, lo), hi)

    # -- encoding ------------------------------------------------------------------------
    def frame_id(self, message: str) -> int:
        return self._by_name[message].frame_id

    def is_extended(self, message: str) -> bool:
        return bool(self._by_name[message].is_extended_frame)

    def signal_range(self, role: str) -> tuple[float, float]:
        """A command role's DBC range in signal units."""
        c = self.mapping.commands[role]
        s = self._by_name[c.message].get_signal_by_name(c.signal)
        return (s.minimum if s.minimum is not None else -math.inf,
                s.maximum if s.maximum is not None else math.inf)

    def encode(self, roles: Mapping[str, float]) -> list[tuple[int, bool, bytes]]:
        """Frames ``(id, extended, data)`` for every command message, from role values.

        ``roles``: ``enable``, ``clear_override``, ``clear_faults`` (bool-like),
        ``accelerator`` and ``brake`` (0..1), ``steering`` (signal units), ``steering_rate``
        (signal units), ``gear`` (raw value). Values are clipped into the DBC range of their
        signals. Every call advances the rolling counters: call it once per period, in the
        order the frames go out, from one thread at a time.
        """
        values = {name: dict(d) for name, d in self._defaults.items()}
        cmds = self.mapping.commands
        for msg, cf in self.mapping.command_frames.items():
            vals = values[msg]
            for k in ("enable", "clear_override", "clear_faults"):
                sig = getattr(cf, k)
                if sig:
                    vals[sig] = 1.0 if roles.get(k) else 0.0
            if cf.counter:
                mask_c, mask_x = self._masks[msg]
                c = (self._counters[msg] + 1) & mask_c
                self._counters[msg] = c
                vals[cf.counter] = float(c)
                if cf.complement:
                    vals[cf.complement] = float(~c & mask_x)
        for role, v in roles.items():
            if role == "steering_rate":
                c = cmds["steering"]
                if not c.rate_signal:
                    continue
                sig = c.rate_signal
            else:
                c = cmds.get(role)
                if c is None:
                    continue
                sig = c.signal
            if role == "enable":
                v = c.values["on"] if v else c.values["off"]
            elif role in ("clear_override", "clear_faults"):
                v = 1.0 if v else 0.0
            elif role != "gear":
                v = v * c.scale
            values[c.message][sig] = v
        out = []
        for name in self.command_messages:
            m = self._by_name[name]
            vals = {s.name: self._clip(s, values[name][s.name]) for s in m.signals}
            out.append((m.frame_id, bool(m.is_extended_frame), m.encode(vals, strict=False)))
        return out

    # -- decoding ------------------------------------------------------------------------
    def decode(self, frame_id: int, extended: bool, data: bytes,
               remote_or_error: bool = False) -> DecodedFrame | str:
        """Decode a received frame into report roles and faults, or return the drop reason.

        Drop rules (the frame changes nothing and refreshes no watchdog):

        1. ``UNMAPPED``: no report role or fault of the mapping lives in ``frame_id``;
        2. ``REMOTE_OR_ERROR``: a remote-request or error frame;
        3. ``ID_FORMAT``: the extended-id flag differs from the DBC message's;
        4. ``DLC``: the data length is not the DBC message's length (exactly);
        5. ``UNDECODABLE``: cantools cannot decode the payload;
        6. ``OUT_OF_RANGE``: a mapped signal is not finite, lies outside its DBC
           ``[minimum, maximum]`` or the role's ``range``, or is an enumerated value the DBC
           does not define.

        A role whose ``valid_signal`` reads 0, or whose signal reads one of its
        ``invalid_values`` (a DBC value-table entry such as PACMod 3's ``NOT_AVAIL``), is left
        out of ``values`` and listed in ``invalid`` (the rest of the frame is used).
        """
        entry = self._rx.get(frame_id)
        if entry is None:
            return DropReason.UNMAPPED
        m, roles, faults = entry
        if remote_or_error:
            return DropReason.REMOTE_OR_ERROR
        if bool(extended) != bool(m.is_extended_frame):
            return DropReason.ID_FORMAT
        if len(data) != m.length:
            return DropReason.DLC
        try:
            raw = m.decode(bytes(data), decode_choices=False, scaling=True)
        except Exception:  # cantools raises several types for bad payloads
            return DropReason.UNDECODABLE
        sigs = {rp.signal for rp in roles} | {self.mapping.faults[i].signal for i in faults}
        num: dict[str, float] = {}
        unusable: set[str] = set()     # signals reading one of their invalid_values
        for s in sigs:
            v = raw.get(s)
            sd = m.get_signal_by_name(s)
            if not isinstance(v, (int, float)):
                return DropReason.OUT_OF_RANGE
            try:
                v = float(v)          # an integral DBC factor can scale into a huge int
            except OverflowError:
                return DropReason.OUT_OF_RANGE
            if not math.isfinite(v):
                return DropReason.OUT_OF_RANGE
            num[s] = v
            marks = self._invalid_raw.get((m.name, s))
            if marks is not None and round((v - sd.offset) / sd.scale) in marks:
                unusable.add(s)       # a marker, not a reading: no range applies to it
                continue
            if (sd.minimum is not None and v < sd.minimum - 1e-9) or \
               (sd.maximum is not None and v > sd.maximum + 1e-9):
                return DropReason.OUT_OF_RANGE
            ok = self._enum_ok.get((m.name, s))
            if ok is not None and int(v) not in ok:
                return DropReason.OUT_OF_RANGE
        values: dict[str, float] = {}
        invalid: list[str] = []
        for rp in roles:
            if rp.signal in unusable:
                invalid.append(rp.role)
                continue
            v = num[rp.signal] * rp.scale
            if not math.isfinite(v) or (rp.range is not None
                                        and not rp.range[0] <= v <= rp.range[1]):
                return DropReason.OUT_OF_RANGE
            if rp.valid_signal is not None and not raw.get(rp.valid_signal):
                invalid.append(rp.role)
                continue
            values[rp.role] = v
        fl = {i: bool(raw[self.mapping.faults[i].signal]) for i in faults}
        return DecodedFrame(m.name, values, fl, tuple(invalid))

    @property
    def report_ids(self) -> frozenset[int]:
        return frozenset(self._rx)
