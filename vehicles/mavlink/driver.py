"""The MAVLink driver: :class:`MavlinkVehicle` composes the link (:mod:`.link`), what the vehicle
says (:mod:`.telemetry`), the command machine (:mod:`.commands`), the wanted mode and arming
(:mod:`.engagement`) and the path follower (:mod:`.follower`) behind the
:class:`~cpad.vehicle.Vehicle` protocol. The conventions it keeps
are in the package docstring (:mod:`vehicles.mavlink`).

One link thread does all I/O and the control tick; the public methods only change the mission
state under the lock and wake it.

Longer than 600 lines on purpose: what is left here is the one class that ties the roles
together (the mission phases, the control tick, the Vehicle protocol's methods and its 30
documented and checked parameters); every role that can stand alone has its own module beside
it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any, Callable, Sequence

from cpad._deps import require
from cpad.geometry import Path
from cpad.vehicle import Pose, VehicleCapabilities, VehicleState, VehicleStatus

from .._mavlink_frames import GeoOrigin, PlanarTransform, enu_to_ned
from .commands import Command, CommandMachine
from .engagement import Engagement
from .follower import PathFollower
from .link import (MavlinkConfigError, MavlinkConnectError, MavlinkError, MavlinkLink,
                   MavlinkNotReady)
from .numbers import numbers
from .telemetry import Telemetry, finite

__all__ = ["MavlinkVehicle"]

log = logging.getLogger("vehicles.mavlink")

_MOTION = (VehicleState.MOVING, VehicleState.HOLDING, VehicleState.ARRIVED)
_WAITING = (VehicleState.IDLE, VehicleState.MOVING, VehicleState.HOLDING)
_SETTLE = 2.0        # [s] after the first heartbeat, open() waits this long at most for readiness
_SPEED_RETRY = 5.0   # [s] DO_CHANGE_SPEED refused (GUIDED not yet on a position target): retry
_STATUS_RATE = 2.0   # [Hz] SYS_STATUS, GPS_RAW_INT and EKF_STATUS_REPORT asked for


def _positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    ok = (isinstance(value, (int, float)) and not isinstance(value, bool)
          and math.isfinite(value) and (value >= 0 if allow_zero else value > 0))
    if not ok:
        kind = "a non-negative" if allow_zero else "a positive"
        raise MavlinkConfigError(f"MavlinkVehicle: {name} must be {kind} finite number, got {value!r}")
    return float(value)


class MavlinkVehicle:
    """A rover on a MAVLink link, behind the :class:`~cpad.vehicle.Vehicle` protocol.

    Parameters
    ----------
    url : str
        pymavlink connection string: ``"udpin:HOST:PORT"`` (listen, answer whoever sends),
        ``"udpout:HOST:PORT"`` (send to), ``"udp:HOST:PORT"`` (= udpin), ``"tcp:HOST:PORT"``,
        or a serial device (``"/dev/ttyUSB0"`` with ``baud``).
    system_id, component_id : int
        The vehicle to drive; ``system_id=None`` locks on the first vehicle heartbeat heard.
    source_system, source_component : int
        Our own ids (255 is the GCS id ArduPilot's GCS failsafe watches by default).
    frame : {"local", "global"}
        ``"local"``: pose from ``LOCAL_POSITION_NED`` + ``ATTITUDE``, targets
        ``SET_POSITION_TARGET_LOCAL_NED`` (EKF origin). ``"global"``: pose from
        ``GLOBAL_POSITION_INT`` (+ ``ATTITUDE``), targets ``SET_POSITION_TARGET_GLOBAL_INT``,
        around ``geo_origin`` (else the vehicle's ``GPS_GLOBAL_ORIGIN``, else its first fix).
    origin : Pose or (x, y, yaw)
        Pose of the vehicle's origin (EKF or geodetic, axes east/north) in the library frame.
    geo_origin : (lat, lon) or None
        [deg] tangent-plane origin for ``frame="global"``.
    lookahead : float
        [m] carrot distance ahead of the vehicle's projection on the path. Shorter tracks
        corners closer (cross-track grows with it, see benchmarks/bench_vehicles_mavlink.py);
        on a real Rover keep it above the braking distance at cruise speed plus ``WP_RADIUS``,
        as the autopilot slows down to stop on every target it is given. It also bounds how
        far the rover drives on if the link is lost.
    rate, report_rate, heartbeat_rate : float
        [Hz] target streaming / control tick, requested position reports, our heartbeat.
    hold_style : {"target", "mode"}
        How holds are kept: a target at the hold point (or zero velocity), or HOLD mode.
    link_timeout : float
        [s] without a vehicle heartbeat before the link counts as lost.
    ack_timeout : float
        [s] to wait for a ``COMMAND_ACK`` before re-sending; ``retries`` re-sends at most.
    connect_timeout : float
        [s] to wait at open for the vehicle's heartbeat (then up to 2 s more for its position,
        without failing: a vehicle that is still starting opens as ``NOT_READY``).
    ready_timeout : float
        [s] a :meth:`follow` or :meth:`resume` waits for the vehicle to get ready (position,
        EKF flags, pre-arm checks) and to accept arming, retried with back-off, before it is a
        ``FAULT`` naming what was missing. ArduPilot's EKF takes about 40 s after boot.
    arrive_radius : float
        [m] distance to the goal that counts as arrived (at least the rover's ``WP_RADIUS``).
    stop_speed : float
        [m/s] below which the vehicle counts as stopped (arrival, hold in HOLD mode).
    max_speed, max_accel, max_decel, min_turning_radius : float
        Declared in :attr:`capabilities` [m/s, m/s^2, m/s^2, m]; speeds are capped at max_speed.
    estop_disarm, disarm_on_close : bool
        Also disarm on :meth:`emergency_stop` / :meth:`close` (HOLD alone by default).
    baud : int
        Serial baud rate.
    dialect : str
        pymavlink dialect.
    """

    def __init__(
        self,
        url: str,
        *,
        system_id: int | None = None,
        component_id: int = 1,
        source_system: int = 255,
        source_component: int = 190,
        frame: str = "local",
        origin: Pose | Sequence[float] = (0.0, 0.0, 0.0),
        geo_origin: Sequence[float] | None = None,
        lookahead: float = 2.0,
        rate: float = 10.0,
        report_rate: float = 10.0,
        heartbeat_rate: float = 1.0,
        hold_style: str = "target",
        link_timeout: float = 3.0,
        ack_timeout: float = 0.5,
        retries: int = 3,
        connect_timeout: float = 10.0,
        ready_timeout: float = 60.0,
        arrive_radius: float = 0.5,
        stop_speed: float = 0.1,
        max_speed: float = 2.0,
        max_accel: float = 1.0,
        max_decel: float = 2.0,
        min_turning_radius: float = 0.0,
        estop_disarm: bool = False,
        disarm_on_close: bool = False,
        baud: int = 57600,
        dialect: str = "ardupilotmega",
    ):
        if not isinstance(url, str) or not url:
            raise MavlinkConfigError(f"MavlinkVehicle: url must be a pymavlink connection string, got {url!r}")
        if frame not in ("local", "global"):
            raise MavlinkConfigError(f"MavlinkVehicle: frame must be 'local' or 'global', got {frame!r}")
        if hold_style not in ("target", "mode"):
            raise MavlinkConfigError(f"MavlinkVehicle: hold_style must be 'target' or 'mode', got {hold_style!r}")
        for name, v, lo, hi in (("component_id", component_id, 0, 255),
                                ("source_system", source_system, 1, 255),
                                ("source_component", source_component, 0, 255),
                                ("retries", retries, 0, 100)):
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise MavlinkConfigError(f"MavlinkVehicle: {name} must be an integer in [{lo}, {hi}], got {v!r}")
        if system_id is not None and (isinstance(system_id, bool) or not isinstance(system_id, int)
                                      or not 1 <= system_id <= 255):
            raise MavlinkConfigError(f"MavlinkVehicle: system_id must be None or an integer in [1, 255], "
                             f"got {system_id!r}")
        if isinstance(origin, Pose):
            origin = (origin.x, origin.y, origin.yaw)
        try:
            ox, oy, oyaw = (float(c) for c in origin)
        except (TypeError, ValueError):
            raise MavlinkConfigError(
                f"MavlinkVehicle: origin must be a Pose or (x, y, yaw), got {origin!r}") from None
        if not finite(ox, oy, oyaw):
            raise MavlinkConfigError(f"MavlinkVehicle: origin must be finite, got {origin!r}")
        self._tf = PlanarTransform(ox, oy, oyaw)
        geo: GeoOrigin | None = None
        if geo_origin is not None:
            try:
                lat, lon = (float(c) for c in geo_origin)
            except (TypeError, ValueError):
                raise MavlinkConfigError(
                    f"MavlinkVehicle: geo_origin must be (lat, lon) [deg], got {geo_origin!r}") from None
            try:
                geo = GeoOrigin(lat, lon)
            except ValueError as e:   # latitude / longitude out of range or not finite
                raise MavlinkConfigError(f"MavlinkVehicle: geo_origin: {e}") from None
        self._period = 1.0 / _positive("rate", rate)
        self._report_rate = _positive("report_rate", report_rate)
        self._hb_period = 1.0 / _positive("heartbeat_rate", heartbeat_rate)
        self._link_timeout = _positive("link_timeout", link_timeout)
        ack_timeout = _positive("ack_timeout", ack_timeout)
        self._connect_timeout = _positive("connect_timeout", connect_timeout)
        self._ready_timeout = _positive("ready_timeout", ready_timeout)
        self._follower = PathFollower(lookahead=_positive("lookahead", lookahead),
                                      arrive_radius=_positive("arrive_radius", arrive_radius),
                                      stop_speed=_positive("stop_speed", stop_speed))
        self._frame = frame
        self._hold_style = hold_style
        self._estop_disarm = bool(estop_disarm)
        self._disarm_on_close = bool(disarm_on_close)
        self.capabilities = VehicleCapabilities(
            kind="mavlink-rover", max_speed=_positive("max_speed", max_speed),
            max_accel=_positive("max_accel", max_accel), max_decel=_positive("max_decel", max_decel),
            min_turning_radius=_positive("min_turning_radius", min_turning_radius, allow_zero=True),
            reverse=False, realtime=True)

        self._url = url
        self._src = (source_system, source_component)
        self._lock = threading.RLock()
        self._cv = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._stats = {"received": 0, "bad_data": 0, "foreign": 0, "rejected_values": 0,
                       "commands_sent": 0, "command_retries": 0, "commands_failed": 0,
                       "refusals_retried": 0, "acks": 0, "targets_sent": 0,
                       "heartbeats_sent": 0, "errors": 0, "reconnects": 0}

        # mission state
        self._phase = VehicleState.IDLE
        self._fault = ""
        self._hold_moded = False                 # HOLD mode requested for the current hold
        self._lost = False
        self._next_hb = 0.0
        self._next_origin_request = 0.0
        self._streams_requested = False
        self._last_target: tuple[str, float, float] | None = None  # library frame
        self._urgent = False
        self._speed_wanted: float | None = None  # [m/s] of the current follow()
        self._speed_done = False                 # DO_CHANGE_SPEED answered for this engagement
        self._speed_setpoint: float | None = None

        mavutil = require("pymavlink.mavutil", "mavlink")
        try:
            self._n = n = numbers(dialect)
        except ImportError as e:
            raise MavlinkConnectError(f"unknown MAVLink dialect {dialect!r}: {e}") from e
        self._tm = Telemetry(n, frame=frame, system_id=system_id, component_id=component_id,
                             our_system=source_system, geo=geo, stats=self._stats)
        self._link = MavlinkLink(url, baud=baud, dialect=dialect, source=self._src,
                                 stats=self._stats, mavutil=mavutil)
        self._cmd = CommandMachine(
            n, self._link, lambda: (self._tm.sysid, self._tm.compid), ack_timeout=ack_timeout,
            retries=retries, stats=self._stats, on_accepted=self._on_accepted,
            on_refused=self._on_refused, on_fail=self._on_fail,
            refusal_text=lambda: self._tm.recent_text(time.monotonic()))
        self._eng = Engagement(n, self._tm, self._cmd, ready_timeout=self._ready_timeout)
        self._thread = threading.Thread(target=self._run, name=f"mavlink-{url}", daemon=True)
        self._thread.start()
        t0 = time.monotonic()
        if not self.wait_for(lambda v: v._tm.last_hb is not None, self._connect_timeout):
            tm = self._tm
            who = "any vehicle" if tm.sysid is None else f"system {tm.sysid}"
            self._shutdown()
            raise MavlinkConnectError(
                f"MAVLink vehicle at {url!r}: no HEARTBEAT from {who} (component {tm.compid}) "
                f"after {self._connect_timeout:g} s")
        # a ready vehicle's position follows its heartbeat within a report period or two; an
        # EKF report without a position says at once that it is not coming yet
        settle = max(0.0, min(_SETTLE, self._connect_timeout - (time.monotonic() - t0)))
        self.wait_for(lambda v: not v._tm.not_ready() or v._tm.ekf_without_position(), settle)
        ready = not self._tm.not_ready()
        log.info("MAVLink vehicle %d at %s connected (mode %s, %s, %s)", self._tm.sysid, url,
                 self.mode, "armed" if self._tm.armed else "disarmed",
                 "ready" if ready else "not ready yet: " + self._tm.not_ready())

    # -- readiness -------------------------------------------------------------------------
    def wait_ready(self, timeout: float | None = None) -> None:
        """Wait until the vehicle is ready to drive (position, EKF flags, pre-arm checks);
        raises :class:`MavlinkNotReady` naming what it lacks after ``timeout`` [s] (default:
        ``ready_timeout``)."""
        limit = self._ready_timeout if timeout is None else _positive("timeout", timeout)
        if not self.wait_for(lambda v: not v._tm.not_ready(), limit):
            with self._lock:
                reason = self._tm.not_ready() or "no longer connected"
                raise MavlinkNotReady(f"MAVLink vehicle at {self._url!r}: "
                                      + self._eng.not_ready_message(reason, limit))

    # -- background thread -----------------------------------------------------------------
    def _run(self) -> None:
        link = self._link
        next_tick = time.monotonic()
        while not self._stop.is_set():
            try:
                if link.broken:
                    if link.reopen():
                        with self._lock:
                            self._streams_requested = False
                    self._stop.wait(0.05)
                elif link.wait(max(0.0, next_tick - time.monotonic())):
                    for msg in link.messages():
                        with self._cv:
                            self._on_message(msg, time.monotonic())
                            self._cv.notify_all()
                now = time.monotonic()
                scheduled = now >= next_tick
                if scheduled or self._urgent:
                    with self._cv:
                        self._urgent = False
                        self._tick(now)
                        self._cv.notify_all()
                if scheduled:
                    next_tick = max(next_tick + self._period, now - self._period)
            except Exception:  # the link thread must outlive anything a peer sends
                self._stats["errors"] += 1
                log.exception("MAVLink driver loop error (continuing)")
                self._stop.wait(0.05)

    def _poke(self) -> None:
        """Wake the link thread for a tick now (a call changed what it should send)."""
        self._urgent = True
        self._link.poke()

    def _on_message(self, msg: Any, now: float) -> None:
        event = self._tm.handle(msg, now)
        if event is None:
            return
        if event[0] == "ack":
            self._cmd.on_ack(event[1], event[2], now)
            return
        if self._lost:  # a heartbeat after a silence
            log.info("MAVLink link to system %d regained", self._tm.sysid)
            self._lost = False
            self._streams_requested = False
            self._cmd.link_regained(now)
        fault = self._eng.watch(self._phase in _MOTION)
        if fault:
            self._set_fault(fault, stop=False)

    # -- commands --------------------------------------------------------------------------
    def _on_accepted(self, c: Command) -> None:
        n, tm = self._n, self._tm
        self._urgent = True  # the next command or the first target can go at once
        # ArduPilot changes mode / arming before it answers ACCEPTED: believe it until the
        # next heartbeat says otherwise (saves up to a heartbeat period per command).
        if c.key == n.CMD_DO_SET_MODE:
            tm.mode = int(c.params[1])
        elif c.key == n.MSG_SET_MODE:
            tm.mode = int(c.params[0])
        elif c.key == n.CMD_COMPONENT_ARM_DISARM:
            tm.armed = bool(c.params[0])
        elif c.key == n.CMD_DO_CHANGE_SPEED:
            self._speed_done, self._speed_setpoint = True, float(c.params[1])

    def _on_refused(self, c: Command, text: str) -> None:
        log.info("MAVLink vehicle %s: %s refused (%s); trying again", self._tm.sysid, c.name, text)

    def _on_fail(self, c: Command, reason: str) -> None:
        if c.critical:
            self._set_fault(reason)
            return
        log.warning("MAVLink vehicle %s: %s (driving on)", self._tm.sysid, reason)
        if c.key == self._n.CMD_DO_CHANGE_SPEED:
            self._speed_done, self._speed_setpoint = True, None   # not asked again until the next engagement

    def _set_fault(self, reason: str, *, stop: bool = True) -> None:
        """Enter FAULT; with ``stop``, also ask for HOLD (not when someone else took control)."""
        n = self._n
        log.error("MAVLink vehicle %s fault: %s", self._tm.sysid, reason)
        self._phase = VehicleState.FAULT
        self._fault = reason
        self._eng.clear()
        self._cmd.drop(n.CMD_DO_CHANGE_SPEED)
        if stop and self._tm.mode not in (n.HOLD, None):  # best effort: leave the rover stopped
            self._cmd.drop(n.CMD_DO_SET_MODE, n.MSG_SET_MODE)
            self._eng.issue_mode(n.HOLD, critical=False)

    def _want(self, mode: int | None, armed: bool | None) -> None:
        """Ask for (mode, armed) (see :class:`.engagement.Engagement`)."""
        self._eng.want(mode, armed)
        if armed:
            self._speed_done = False   # entering GUIDED resets the autopilot's speed
        else:   # HOLD (a hold, a stop, a close): no taker for a speed; asked again on engaging
            self._cmd.drop(self._n.CMD_DO_CHANGE_SPEED)

    # -- control tick ----------------------------------------------------------------------
    def _tick(self, now: float) -> None:
        n, tm, link = self._n, self._tm, self._link
        if now >= self._next_hb:
            if link.send("heartbeat_send", n.MAV_TYPE_GCS, n.MAV_AUTOPILOT_INVALID, 0, 0,
                         n.MAV_STATE_ACTIVE):
                self._stats["heartbeats_sent"] += 1
            # twice a second until the vehicle is heard, so listening peers learn our address
            heard = tm.last_hb is not None
            self._next_hb = now + (self._hb_period if heard else min(self._hb_period, 0.5))
        if tm.last_hb is not None and not self._lost and now - tm.last_hb > self._link_timeout:
            self._lost = True
            log.warning("MAVLink link to system %s lost (no heartbeat for %.1f s)",
                        tm.sysid, now - tm.last_hb)
        if tm.sysid is None or tm.last_hb is None:
            return
        if not self._streams_requested and not self._lost:
            self._request_streams()
        if self._frame == "global" and tm.geo is None and now >= self._next_origin_request:
            link.send("command_long_send", tm.sysid, tm.compid, n.CMD_REQUEST_MESSAGE, 0,
                      float(n.MSG_GPS_GLOBAL_ORIGIN), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            self._next_origin_request = now + 0.3
        self._follower.update(self._xy_lib(), tm.speed(), self._period)
        if self._phase is VehicleState.CLOSED:
            self._cmd.service(now, self._lost)
            return
        self._update_phase()
        self._eng.reconcile()
        fault = self._eng.timed_out(now) if self._phase in _MOTION else None
        if fault:
            self._set_fault(fault)
        self._cmd.service(now, self._lost)
        self._stream()

    def _request_streams(self) -> None:
        n, tm = self._n, self._tm
        interval_us = 1e6 / self._report_rate
        ids = (n.MSG_LOCAL_POSITION_NED if self._frame == "local" else n.MSG_GLOBAL_POSITION_INT,
               n.MSG_ATTITUDE)
        status = tuple(m for m in (n.MSG_SYS_STATUS, n.MSG_GPS_RAW_INT, n.MSG_EKF_STATUS_REPORT)
                       if m is not None)
        for mid in ids + status:  # best effort, unacknowledged: the reports are the answer
            us = interval_us if mid in ids else 1e6 / _STATUS_RATE
            self._link.send("command_long_send", tm.sysid, tm.compid, n.CMD_SET_MESSAGE_INTERVAL,
                            0, float(mid), us, 0.0, 0.0, 0.0, 0.0, 0.0)
        # firmware without SET_MESSAGE_INTERVAL streams by group
        hz = max(1, int(round(self._report_rate)))
        for stream, rate in ((n.DATA_STREAM_POSITION, hz), (n.DATA_STREAM_EXTRA1, hz),
                             (n.DATA_STREAM_EXTENDED_STATUS, int(_STATUS_RATE)),
                             (n.DATA_STREAM_EXTRA3, int(_STATUS_RATE))):
            self._link.send("request_data_stream_send", tm.sysid, tm.compid, stream, rate, 1)
        self._streams_requested = True

    def _update_phase(self) -> None:
        f, tm = self._follower, self._tm
        if f.path is None or f.progress is None:
            return
        xy, speed = self._xy_lib(), tm.speed()
        if self._phase is VehicleState.MOVING and f.at_goal(xy, speed):
            self._phase = VehicleState.ARRIVED
            log.info("MAVLink vehicle %s arrived", tm.sysid)
        elif self._phase is VehicleState.HOLDING:
            if f.at_goal(xy, speed) and f.hold_at_goal():
                self._phase = VehicleState.ARRIVED
            elif self._hold_style == "mode" and not self._hold_moded and f.stopped_at_hold(speed):
                self._hold_moded = True
                self._want(self._n.HOLD, None)

    def _stream(self) -> None:
        n, tm, f = self._n, self._tm, self._follower
        if tm.mode != n.GUIDED or not tm.armed:
            return
        if self._lost:
            # We cannot see the vehicle, and the mission controller keeps its regions occupied:
            # ask it to stop in case only the downlink is down. Without these, ArduPilot drives
            # on to the last carrot, at most ``lookahead`` ahead of the last known progress.
            self._send_zero_velocity()
            return
        phase = self._phase
        stop = phase in (VehicleState.STOPPED, VehicleState.FAULT) or (
            phase is VehicleState.HOLDING and (f.hold_now or f.hold is None))
        if not stop and phase not in _MOTION:
            return
        if self._eng.want_mode not in (None, n.GUIDED):
            stop = True
        if not stop and (f.path is None or f.progress is None):
            return
        carrot = None if stop else f.carrot()
        if carrot is None:
            self._send_zero_velocity()
            return
        self._send_position(*carrot)
        # Rover takes DO_CHANGE_SPEED in GUIDED only once it drives to a position target (its WP
        # submode; GUIDED starts in Stop, where the command FAILs), and every entry into GUIDED
        # resets the speed to WP_SPEED: so ask now, after the first target of each engagement.
        if (self._speed_wanted is not None and not self._speed_done
                and self._eng.engaged == (n.GUIDED, True)):
            self._cmd.issue(n.CMD_DO_CHANGE_SPEED,
                            (float(n.SPEED_TYPE_GROUNDSPEED), self._speed_wanted, -1.0,
                             0.0, 0.0, 0.0, 0.0),
                            critical=False, confirm=None,
                            retry_until=time.monotonic() + _SPEED_RETRY)

    def _send_target(self, mask: int, lib_xy: tuple[float, float] | None) -> None:
        n, tm = self._n, self._tm
        north = east = 0.0
        lat_i = lon_i = 0
        if lib_xy is not None:
            e, nn = self._tf.inverse(*lib_xy)
            north, east = enu_to_ned(e, nn)
            if self._frame == "global":
                lat, lon = tm.geo.from_enu(e, nn)
                lat_i, lon_i = int(round(lat * 1e7)), int(round(lon * 1e7))
        self._stats["targets_sent"] += 1
        if self._frame == "local":
            self._link.send("set_position_target_local_ned_send", self._link.time_boot_ms(),
                            tm.sysid, tm.compid, n.FRAME_LOCAL_NED, mask, north, east, 0.0,
                            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        else:
            self._link.send("set_position_target_global_int_send", self._link.time_boot_ms(),
                            tm.sysid, tm.compid, n.FRAME_GLOBAL_RELATIVE_ALT, mask, lat_i, lon_i,
                            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _send_position(self, x: float, y: float) -> None:
        self._last_target = ("position", float(x), float(y))
        self._send_target(self._n.TYPEMASK_POSITION, (x, y))

    def _send_zero_velocity(self) -> None:
        self._last_target = ("velocity", 0.0, 0.0)
        self._send_target(self._n.TYPEMASK_VELOCITY, None)

    # -- telemetry in the library frame ----------------------------------------------------
    def _xy_lib(self) -> tuple[float, float] | None:
        xy = self._tm.xy_enu
        return None if xy is None else self._tf.apply(*xy)

    def _pose_now(self) -> Pose:
        xy = self._xy_lib() or self._tf.apply(0.0, 0.0)
        yaw = self._tm.yaw()
        return Pose(xy[0], xy[1], self._tf.yaw_to_library(0.0 if yaw is None else yaw))

    # -- the Vehicle protocol --------------------------------------------------------------
    def pose(self) -> Pose:
        """Last reported pose in the library frame (x east, y north [m], yaw CCW from east [rad])."""
        with self._lock:
            return self._pose_now()

    def speed(self) -> float:
        """Last reported ground speed [m/s]: the magnitude of the horizontal velocity, so that
        sideways or backwards motion never reads as stopped."""
        with self._lock:
            return self._tm.speed()

    def follow(self, path: Path | Sequence[Sequence[float]], speed: float | None = None) -> None:
        """Follow ``path`` (library frame) at ``speed`` [m/s] (capped at ``max_speed``; None keeps
        the vehicle's own cruise speed, Rover's WP_SPEED). Returns at once: once the vehicle is
        ready, GUIDED, arming and the speed are requested in the background; their failure, or
        no readiness within ``ready_timeout``, shows as ``FAULT`` in :meth:`status`, and the
        wait as ``NOT_READY``. Lifts a hold, but not an emergency stop (that needs
        :meth:`resume`)."""
        if not isinstance(path, Path):
            path = Path(path, name="follow path")
        if speed is not None:
            speed = min(_positive("follow speed", speed), self.capabilities.max_speed)
        n = self._n
        with self._cv:
            self._check_open("follow")
            self._follower.start(path)
            self._hold_moded = False
            self._follower.update(self._xy_lib(), self._tm.speed(), self._period)
            if self._phase is not VehicleState.STOPPED:
                self._phase, self._fault = VehicleState.MOVING, ""
                self._want(n.GUIDED, True)
            if speed != self._speed_wanted:
                self._speed_wanted, self._speed_done = speed, False
                self._cmd.drop(n.CMD_DO_CHANGE_SPEED)
            self._cv.notify_all()
        self._poke()

    def hold(self, s: float | None = None) -> None:
        """Do not pass arc length ``s`` [m] of the current path: drive on to ``s`` and stop there;
        stop as soon as possible when ``s`` is None or already passed."""
        if s is not None and not finite(s):
            raise MavlinkConfigError(f"hold point must be a finite arc length [m] or None, got {s!r}")
        n, f = self._n, self._follower
        with self._cv:
            self._check_open("hold")
            f.update(self._xy_lib(), self._tm.speed(), self._period)
            f.set_hold(s)
            self._hold_moded = False
            if self._phase in (VehicleState.MOVING, VehicleState.ARRIVED, VehicleState.IDLE):
                self._phase = VehicleState.HOLDING
            if self._phase is VehicleState.HOLDING:
                if self._hold_style == "mode" and f.hold_now:
                    self._hold_moded = True
                    self._want(n.HOLD, None)
                elif not f.hold_now and (self._eng.want_mode == n.HOLD or (
                        self._eng.want_mode is None and self._eng.engaged != (n.GUIDED, True))):
                    self._want(n.GUIDED, True)   # a hold point further on, from a HOLD-mode hold
            self._cv.notify_all()
        self._poke()

    def resume(self) -> None:
        """Lift a hold, an emergency stop or a fault: re-engage GUIDED and go on along the path."""
        with self._cv:
            self._check_open("resume")
            self._follower.lift_hold()
            self._hold_moded = False
            if self._phase in (VehicleState.HOLDING, VehicleState.STOPPED, VehicleState.FAULT):
                self._fault = ""
                if self._follower.path is None:
                    self._phase = VehicleState.IDLE
                else:
                    self._phase = VehicleState.MOVING
                    self._want(self._n.GUIDED, True)
            self._cv.notify_all()
        self._poke()

    def emergency_stop(self) -> None:
        """Stop now: zero-velocity target and HOLD sent from this thread, then kept up by the
        background thread; stays stopped until :meth:`resume`. Never raises on a lost link."""
        n = self._n
        with self._cv:
            if self._phase is VehicleState.CLOSED:
                return
            self._phase = VehicleState.STOPPED
            self._follower.hold_now = True
            self._want(n.HOLD, False if self._estop_disarm else None)
            if self._tm.sysid is not None:
                if self._tm.mode == n.GUIDED:
                    self._send_zero_velocity()
                self._eng.reconcile()
                self._cmd.transmit_engagement(time.monotonic())
            self._cv.notify_all()

    def status(self) -> VehicleStatus:
        """The state, pose, speed and progress; ``NOT_READY`` (with the reason in ``fault``)
        while the vehicle is connected but cannot drive yet (its position estimate converging,
        its pre-arm checks failing, arming refused and retried)."""
        n, tm = self._n, self._tm
        with self._lock:
            state, fault = self._phase, self._fault
            if state is not VehicleState.CLOSED:
                reason = ("" if state not in _WAITING or self._eng.engaged
                          else self._eng.not_ready_reason())
                if reason:
                    state, fault = VehicleState.NOT_READY, reason
                if self._lost:
                    state, fault = VehicleState.LOST, (
                        f"no heartbeat from system {tm.sysid} for over {self._link_timeout:g} s")
                elif state is not VehicleState.FAULT and tm.sys_status in (n.MAV_STATE_CRITICAL,
                                                                           n.MAV_STATE_EMERGENCY):
                    state = VehicleState.FAULT
                    fault = ("vehicle reports " + ("CRITICAL" if tm.sys_status == n.MAV_STATE_CRITICAL
                                                   else "EMERGENCY")
                             + (f": {tm.status_text}" if tm.status_text else ""))
            return VehicleStatus(state=state, pose=self._pose_now(), speed=tm.speed(),
                                 progress=self._follower.progress, t=tm.t_report, fault=fault)

    def close(self) -> None:
        """Leave the vehicle stopped (HOLD, if this driver ever commanded it) and stop the threads.
        Safe to call any number of times; bounded in time even with the link down."""
        n = self._n
        with self._cv:
            if self._phase is VehicleState.CLOSED:
                return
            commanded = self._eng.commanded and self._tm.sysid is not None
            self._phase = VehicleState.CLOSED
            if commanded:
                if self._tm.mode == n.GUIDED:
                    self._send_zero_velocity()
                self._want(n.HOLD, False if self._disarm_on_close else None)
                self._eng.reconcile()
                self._cmd.transmit_engagement(time.monotonic())
        if commanded and not self._lost:
            limit = min(3.0, (1 + self._cmd.retries) * self._cmd.ack_timeout + 0.5)
            if not self.wait_for(lambda v: v._closed_settled(), limit):
                log.warning("MAVLink vehicle %s: HOLD not confirmed on close", self._tm.sysid)
        self._shutdown()

    def _closed_settled(self) -> bool:
        self._eng.reconcile()
        return self._lost or (not self._eng.wanting and not self._cmd.pending)

    def _shutdown(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._link.close()

    def _check_open(self, what: str) -> None:
        if self._phase is VehicleState.CLOSED:
            raise MavlinkError(f"{what}() on a closed MavlinkVehicle ({self._url})")

    def __enter__(self) -> "MavlinkVehicle":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"MavlinkVehicle({self._url!r}, system {self._tm.sysid}, {self._phase.value}, "
                f"mode {self.mode})")

    # -- extras ----------------------------------------------------------------------------
    @property
    def mode(self) -> str | None:
        """The vehicle's mode name from its last heartbeat (``"GUIDED"``, ``"HOLD"``, ...)."""
        with self._lock:
            return None if self._tm.mode is None else self._n.mode_name(self._tm.mode)

    @property
    def armed(self) -> bool:
        with self._lock:
            return self._tm.armed

    @property
    def system_id(self) -> int | None:
        return self._tm.sysid

    @property
    def speed_setpoint(self) -> float | None:
        """[m/s] the speed the autopilot accepted (DO_CHANGE_SPEED) for this engagement, or None
        (not asked, not yet accepted, or refused: it drives at its own WP_SPEED)."""
        with self._lock:
            return self._speed_setpoint if self._speed_done else None

    @property
    def last_target(self) -> tuple[str, float, float] | None:
        """The last target streamed: ``("position", x, y)`` (library frame) or ``("velocity", 0, 0)``."""
        with self._lock:
            return self._last_target

    @property
    def thread_alive(self) -> bool:
        return self._thread.is_alive()

    def engaged(self) -> bool:
        """True when the vehicle confirmed GUIDED and armed for the current path."""
        with self._lock:
            return self._eng.is_engaged(self._n.GUIDED)

    def stats(self) -> dict[str, Any]:
        """Link counters and the recent COMMAND_ACK round trips [s]."""
        with self._lock:
            return dict(self._stats, ack_rtts=list(self._cmd.ack_rtts))

    def wait_for(self, predicate: Callable[["MavlinkVehicle"], bool], timeout: float) -> bool:
        """Wait until ``predicate(self)`` holds, re-checked after every message and tick;
        returns its last value after at most ``timeout`` [s]."""
        deadline = time.monotonic() + timeout
        with self._cv:
            while True:
                if predicate(self):
                    return True
                left = deadline - time.monotonic()
                if left <= 0 or (self._stop.is_set() and not self._thread.is_alive()):
                    return bool(predicate(self))
                self._cv.wait(min(left, 0.1))
