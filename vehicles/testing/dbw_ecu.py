"""Simulated PACMod v2 and PACMod 3 drive-by-wire ECUs on a python-can virtual bus, with
vehicle kinematics (:class:`DbwEcu` for v2, :class:`Pacmod3Ecu` for 3).

Written for the tests (and the CAN benchmark) straight from the DBC: it decodes the command
messages and encodes the report messages with cantools by their PACMod names, independently
of the driver's role mapping, so a mapping bug cannot cancel out against the emulator.

Behaviour modelled (after PACMod v2's documented semantics):

* ``GLOBAL_CMD.PACMOD_ENABLE`` enables by-wire control unless an override or a user CAN
  timeout is latched; a person's input (:meth:`DbwEcu.press_pedal`) latches ``OVERRIDE_STATUS``
  and disables until a ``CLEAR_OVERRIDE``; no ``GLOBAL_CMD`` for ``user_timeout`` disables
  and latches ``USR_CAN_TIMEOUT`` until a ``CLEAR_OVERRIDE`` (v2's one clear bit), so
  re-enabling after a timeout takes the sequence clear, then enable;
* while enabled the accelerator and brake outputs follow their commands through first-order
  lags, the steering wheel moves towards its command at ``min(SPEED_LIMIT, actuator rate)``;
  while disabled the pedals are released (manual inputs 0);
* longitudinal dynamics ``a = a_t u_acc - a_b u_brk sgn(v) - c_d v - c_r sgn(v)`` (FORWARD
  gear drives, NEUTRAL does not, PARK locks), bicycle-model kinematics on the rear axle;
* reports (GLOBAL, VEHICLE_SPEED, STEERING_1, ACCEL, BRAKE, SHIFT) at ``report_rate``.

Fault injection: :meth:`silence`, :meth:`press_pedal`, :meth:`set_flag`, :meth:`send_raw`.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass

import can
import numpy as np

from vehicles._dbw_codec import load_dbc


@dataclass
class EcuParams:
    wheelbase: float = 1.75          # [m]
    steering_ratio: float = 18.0     # steering-wheel rad per road-wheel rad
    max_wheel_angle: float = 0.61    # [rad]
    actuator_rate: float = 8.0       # [rad/s] steering-wheel actuator limit
    throttle_accel: float = 2.2      # [m/s^2] at full accelerator
    brake_decel: float = 5.5         # [m/s^2] at full brake
    drag: float = 0.10               # [1/s]
    rolling: float = 0.05            # [m/s^2]
    accel_tau: float = 0.05          # [s] pedal actuator lag
    brake_tau: float = 0.08          # [s]


class DbwEcu:
    """Simulated PACMod v2 on ``can.Bus(interface="virtual", channel=channel)``.

    Parameters
    ----------
    channel : virtual bus channel (unique per test).
    dbc : path of as_pacmod_v2.0.1.dbc.
    x, y, yaw : true initial pose of the rear axle [m, m, rad].
    report_rate : [Hz] report period of every report message.
    physics_rate : [Hz] integration rate.
    speed_noise : [m/s] standard deviation of the reported speed's noise (``rng`` needed).
    """

    def __init__(self, channel: str, dbc, *, x: float = 0.0, y: float = 0.0, yaw: float = 0.0,
                 report_rate: float = 30.0, physics_rate: float = 200.0,
                 params: EcuParams | None = None, speed_noise: float = 0.0,
                 rng: np.random.Generator | None = None, user_timeout: float = 0.25):
        self.db = load_dbc(dbc)
        self.p = params or EcuParams()
        self.report_dt = 1.0 / report_rate
        self.physics_dt = 1.0 / physics_rate
        self.speed_noise = speed_noise
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.user_timeout = user_timeout
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.lock = threading.Lock()
        # true state
        self.x, self.y, self.yaw, self.v = x, y, yaw, 0.0
        self.wheel = 0.0                  # steering-wheel angle [rad]
        self.acc_out = 0.0
        self.brk_out = 0.0
        self.gear = 2                     # NEUTRAL
        # command state
        self.cmd_enable = False
        self.cmd_acc = 0.0
        self.cmd_brk = 0.0
        self.cmd_wheel = 0.0
        self.cmd_rate = 0.0
        self.cmd_gear = 2
        self.last_global_cmd: float | None = None
        # status
        self.enabled = False
        self.override = False
        self.flags = {"VEH_CAN_TIMEOUT": 0, "STR_CAN_TIMEOUT": 0, "BRK_CAN_TIMEOUT": 0,
                      "USR_CAN_TIMEOUT": 0}
        self.silent = False
        self.command_log: collections.deque = collections.deque(maxlen=5000)
        self.trace: collections.deque = collections.deque(maxlen=200000)  # (t, x, y, yaw, v)
        self.frames_rx = 0
        self._names = {m.frame_id: m for m in self.db.messages}
        self._setup()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"dbw-ecu-{channel}", daemon=True)
        self._thread.start()

    def _setup(self) -> None:
        """Protocol state of a subclass (called before the ECU thread starts)."""

    # -- protocol hooks (PACMod v2 here; Pacmod3Ecu overrides them) ----------------------
    def _on(self, system: str) -> bool:
        """Is ``system`` (accel, brake, steer, shift) under by-wire control?"""
        return self.enabled

    def _any_enabled(self) -> bool:
        return self.enabled

    def _command(self, name: str, d: dict, t: float) -> None:
        """Apply one decoded command frame (under the lock)."""
        if name == "GLOBAL_CMD":
            self.last_global_cmd = t
            if d["CLEAR_OVERRIDE"]:
                self.override = False
                self.flags["USR_CAN_TIMEOUT"] = 0
            self.cmd_enable = bool(d["PACMOD_ENABLE"])
            self.enabled = (self.cmd_enable and not self.override
                            and not self.flags["USR_CAN_TIMEOUT"])
        else:
            self._take(name, d)

    STEER = ("POSITION_VALUE", "SPEED_LIMIT")   # STEERING_CMD's position and rate signals

    def _take(self, name: str, d: dict) -> None:
        """The commanded value of a system command message."""
        if name == "ACCEL_CMD":
            self.cmd_acc = float(d["ACCEL_CMD"])
        elif name == "BRAKE_CMD":
            self.cmd_brk = float(d["BRAKE_CMD"])
        elif name == "STEERING_CMD":
            self.cmd_wheel = float(d[self.STEER[0]])
            self.cmd_rate = float(d[self.STEER[1]])
        elif name == "SHIFT_CMD":
            self.cmd_gear = int(d["SHIFT_CMD"])

    def _watch(self, t: float) -> None:
        """Command timeouts, once per physics step (under the lock)."""
        if self.enabled and self.last_global_cmd is not None and \
                t - self.last_global_cmd > self.user_timeout:
            self.enabled = False
            self.flags["USR_CAN_TIMEOUT"] = 1

    def _reports(self, v_rep: float) -> list:
        """The report frames of one report period (under the lock)."""
        return [
            self._encode("GLOBAL_RPT", {"PACMOD_STATUS": int(self.enabled),
                                        "OVERRIDE_STATUS": int(self.override), **self.flags}),
            self._encode("VEHICLE_SPEED_RPT", {"VEHICLE_SPEED": v_rep, "VEHICLE_SPEED_VALID": 1}),
            self._encode("STEERING_RPT_1", {"MANUAL_INPUT": 0.0, "COMMANDED_VALUE": self.cmd_wheel,
                                            "OUTPUT_VALUE": self.wheel}),
            self._encode("ACCEL_RPT", {"MANUAL_INPUT": 0.0, "COMMANDED_VALUE": self.cmd_acc,
                                       "OUTPUT_VALUE": self.acc_out}),
            self._encode("BRAKE_RPT", {"MANUAL_INPUT": 0.0, "COMMANDED_VALUE": self.cmd_brk,
                                       "OUTPUT_VALUE": self.brk_out,
                                       "BRAKE_ON_OFF": int(self.brk_out > 0.01)}),
            self._encode("SHIFT_RPT", {"MANUAL_INPUT": 3, "COMMANDED_VALUE": self.cmd_gear,
                                       "OUTPUT_VALUE": self.gear}),
        ]

    # -- context -----------------------------------------------------------------------
    def __enter__(self) -> "DbwEcu":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def stop(self) -> None:
        """Stop the ECU thread and close its bus (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        self.bus.shutdown()

    # -- fault injection ---------------------------------------------------------------
    def silence(self, on: bool = True) -> None:
        """Stop (or restart) sending every report."""
        with self.lock:
            self.silent = on

    def press_pedal(self) -> None:
        """A person presses a pedal: override latched, by-wire control disabled."""
        with self.lock:
            self.override = True
            self.enabled = False

    def set_flag(self, name: str, value: int = 1) -> None:
        with self.lock:
            if name not in self.flags:
                raise KeyError(name)
            self.flags[name] = value

    def send_raw(self, arbitration_id: int, data: bytes, *, extended: bool = False,
                 remote: bool = False) -> None:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data,
                                  is_extended_id=extended, is_remote_frame=remote,
                                  dlc=len(data)))

    # -- observation -------------------------------------------------------------------
    def state(self) -> dict:
        with self.lock:
            return {"x": self.x, "y": self.y, "yaw": self.yaw, "v": self.v,
                    "wheel": self.wheel, "enabled": self._any_enabled(),
                    "override": self.override,
                    "acc": self.acc_out, "brake": self.brk_out, "gear": self.gear,
                    "cmd_brake": self.cmd_brk, "cmd_acc": self.cmd_acc}

    def wait_for(self, pred, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred(self.state()):
                return True
            time.sleep(0.01)
        return pred(self.state())

    # -- loop ----------------------------------------------------------------------------
    def _run(self) -> None:
        now = time.monotonic()
        next_phys = now + self.physics_dt
        next_rep = now
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = max(0.0, min(next_phys, next_rep) - now)
            msg = self.bus.recv(timeout=timeout)
            if msg is not None:
                self._on_frame(msg)
                continue
            now = time.monotonic()
            if now >= next_phys:
                # catch up in fixed steps so the physics stays deterministic in dt
                while next_phys <= now:
                    self._physics(self.physics_dt, next_phys)
                    next_phys += self.physics_dt
            if now >= next_rep:
                self._report()
                next_rep += self.report_dt
                if next_rep < now:
                    next_rep = now + self.report_dt

    def _on_frame(self, msg: can.Message) -> None:
        m = self._names.get(msg.arbitration_id)
        if m is None or m.senders != ["CUSTOMER_ECU"] or len(msg.data) != m.length:
            return
        try:
            d = m.decode(bytes(msg.data), decode_choices=False)
        except Exception:
            return
        t = time.monotonic()
        with self.lock:
            self.frames_rx += 1
            self.command_log.append((t, m.name, d))
            self._command(m.name, d, t)

    def _physics(self, dt: float, t: float) -> None:
        p = self.p
        with self.lock:
            self._watch(t)
            if self._on("steer"):
                rate = min(self.cmd_rate if self.cmd_rate > 0 else p.actuator_rate, p.actuator_rate)
                dw = self.cmd_wheel - self.wheel
                self.wheel += max(-rate * dt, min(rate * dt, dw))
            if self._on("shift") and abs(self.v) < 0.1:
                self.gear = self.cmd_gear
            acc_cmd = self.cmd_acc if self._on("accel") else 0.0
            brk_cmd = self.cmd_brk if self._on("brake") else 0.0
            self.acc_out += (acc_cmd - self.acc_out) * min(1.0, dt / p.accel_tau)
            self.brk_out += (brk_cmd - self.brk_out) * min(1.0, dt / p.brake_tau)
            drive = p.throttle_accel * self.acc_out if self.gear == 3 else 0.0
            resist = p.brake_decel * self.brk_out + p.rolling + (1e3 if self.gear == 0 else 0.0)
            v = self.v
            if v == 0.0 and drive <= resist:
                a = 0.0
            else:
                a = drive - resist * math.copysign(1.0, v if v != 0 else 1.0) - p.drag * v
            v1 = v + a * dt
            if v > 0 and v1 < 0 or (v == 0 and v1 < 0):
                v1 = 0.0
            self.v = v1
            delta = max(-p.max_wheel_angle, min(p.max_wheel_angle, self.wheel / p.steering_ratio))
            vm = 0.5 * (v + v1)
            ds = vm * dt
            dyaw = ds * math.tan(delta) / p.wheelbase
            mid = self.yaw + 0.5 * dyaw
            self.x += ds * math.cos(mid)
            self.y += ds * math.sin(mid)
            self.yaw = (self.yaw + dyaw + math.pi) % (2 * math.pi) - math.pi
            self.trace.append((t, self.x, self.y, self.yaw, self.v))

    def _encode(self, name: str, values: dict) -> can.Message:
        m = self.db.get_message_by_name(name)
        full = {s.name: values.get(s.name, 0) for s in m.signals}
        return can.Message(arbitration_id=m.frame_id, data=m.encode(full, strict=False),
                           is_extended_id=False)

    def _report(self) -> None:
        with self.lock:
            if self.silent:
                return
            v_rep = self.v + (self.rng.normal(0.0, self.speed_noise) if self.speed_noise else 0.0)
            msgs = self._reports(v_rep)
        for m in msgs:
            try:
                self.bus.send(m)
            except can.CanError:  # pragma: no cover - virtual bus closing
                return


class Pacmod3Ecu(DbwEcu):
    """Simulated PACMod 3 (DBC 14.x layout) on a virtual bus; same physics as :class:`DbwEcu`.

    Behaviour modelled (after AutonomouStuff's User CAN protocol):

    * **per-system enable**: ACCEL, BRAKE, SHIFT and STEERING each enable on a 0 -> 1 edge of
      their own ``ENABLE`` (a 1 seen first is not an edge) while the system is ready (no
      ``DISABLE_ALL``, no latched override or system fault), and disable on ``ENABLE`` = 0;
    * **rolling counter**: with ``SANITY_CHECK_REQUIRED``, a ``GLOBAL_CMD`` whose ``COUNTER``
      is not the previous one + 1 (mod 16), or whose ``COMPLEMENT`` is not ``~COUNTER & 0xF``,
      is rejected (:attr:`counter_rejected`): every system disables, a system fault latches
      (``PACMOD_FAULT``, ``PACMOD_SYSTEM_FAULT_ACTIVE``) if one was enabled, and three
      consecutive good ``GLOBAL_CMD`` are needed before a new enable edge is accepted;
    * **command timeouts**: a system whose command stops for ``command_timeout`` disables and
      reports ``COMMAND_TIMEOUT`` until its commands return; no ``GLOBAL_CMD`` for that long
      disables all and latches ``USR_CAN_TIMEOUT`` (no system enables while it is set) until
      ``CLEAR_FAULTS``: re-enabling takes ``CLEAR_FAULTS``, three good ``GLOBAL_CMD`` and a new
      ``ENABLE`` edge. The kit's timeout is 3 report periods (100 ms); the default here is
      0.25 s so that a loaded test machine does not trip it;
    * **speed not available**: the first ``speed_unavailable`` VEHICLE_SPEED_RPTs carry
      ``NOT_AVAIL`` (the DBC's value for it), as the kit does before the vehicle reports a
      speed; setting :attr:`speed_unavailable` later sends that many more;
    * **override latching**: :meth:`press_pedal` latches ``OVERRIDE_ACTIVE`` on that system
      (unless its last command set ``IGNORE_OVERRIDES``) and disables every system until the
      system's ``CLEAR_OVERRIDE``; ``CLEAR_FAULTS`` clears the system fault and timeouts.
    """

    SYSTEMS = {"ACCEL_CMD": "accel", "BRAKE_CMD": "brake", "SHIFT_CMD": "shift",
               "STEERING_CMD": "steer"}
    STEER = ("POSITION", "ROTATION_RATE")
    REPORTS = {"accel": "ACCEL_RPT", "brake": "BRAKE_RPT", "shift": "SHIFT_RPT",
               "steer": "STEERING_RPT"}

    def __init__(self, channel: str, dbc, *, command_timeout: float = 0.25,
                 speed_unavailable: int = 3, **kw):
        self.command_timeout = command_timeout
        self.speed_unavailable = speed_unavailable
        super().__init__(channel, dbc, **kw)

    def _setup(self) -> None:
        # DBC 14.1 marks a speed it does not have by value (VEHICLE_SPEED's table): the first
        # ``speed_unavailable`` reports (and as many as a test sets later) say NOT_AVAIL, as the
        # kit does until the vehicle's own bus gives it a speed. Older layouts: VALID = 0.
        sd = self.db.get_message_by_name("VEHICLE_SPEED_RPT").get_signal_by_name("VEHICLE_SPEED")
        na = [int(k) for k, n in (sd.choices or {}).items() if str(n) == "NOT_AVAIL"]
        self._not_avail = na[0] * sd.scale + sd.offset if na else 0.0
        self.flags = {"USR_CAN_TIMEOUT": 0, "STR_CAN_TIMEOUT": 0, "BRK_CAN_TIMEOUT": 0,
                      "VEH_CAN_TIMEOUT": 0}
        self.sys = {s: {"enabled": False, "override": False, "timeout": False, "last": None,
                        "prev_enable": True, "ignore": False} for s in self.SYSTEMS.values()}
        self.disable_all = True
        self.system_fault = False
        self.valid_streak = 0
        self.last_counter: int | None = None
        self.counter_rejected = 0
        self.enable_edges = 0

    def _on(self, system: str) -> bool:
        return self.sys[system]["enabled"]

    def _any_enabled(self) -> bool:
        return any(s["enabled"] for s in self.sys.values())

    def _ready(self) -> bool:
        return not (self.disable_all or self.system_fault or self.flags["USR_CAN_TIMEOUT"]
                    or any(s["override"] for s in self.sys.values()))

    def _disable_all(self) -> None:
        for s in self.sys.values():
            s["enabled"] = False

    def press_pedal(self, system: str = "brake") -> None:
        """A person uses the ``system`` control (accel, brake, shift, steer): override."""
        with self.lock:
            s = self.sys[system]
            if not s["ignore"]:
                s["override"] = True
                self.override = True
                self._disable_all()

    def state(self) -> dict:
        out = super().state()
        with self.lock:
            out["systems"] = {k: s["enabled"] for k, s in self.sys.items()}
            out["overrides"] = {k: s["override"] for k, s in self.sys.items()}
            out["system_fault"] = self.system_fault
            out["counter_rejected"] = self.counter_rejected
        return out

    def _command(self, name: str, d: dict, t: float) -> None:
        if name == "GLOBAL_CMD":
            self.last_global_cmd = t
            c, x = int(d["COUNTER"]), int(d["COMPLEMENT"])
            valid = x == (~c & 0xF) and (self.last_counter is None
                                         or c == (self.last_counter + 1) & 0xF)
            self.last_counter = c
            if d["CLEAR_FAULTS"]:
                self.system_fault = False
                self.flags["USR_CAN_TIMEOUT"] = 0
                for s in self.sys.values():
                    s["timeout"] = False
            if not d["SANITY_CHECK_REQUIRED"]:
                self.disable_all = False
            elif valid:
                self.valid_streak += 1
                if self.valid_streak >= 3:
                    self.disable_all = False
            else:
                self.counter_rejected += 1
                self.valid_streak = 0
                if self._any_enabled():
                    self.system_fault = True
                self.disable_all = True
                self._disable_all()
            return
        system = self.SYSTEMS.get(name)
        if system is None:
            return
        s = self.sys[system]
        s["last"] = t
        s["timeout"] = False
        s["ignore"] = bool(d["IGNORE_OVERRIDES"])
        if d["CLEAR_OVERRIDE"]:
            s["override"] = False
            self.override = any(q["override"] for q in self.sys.values())
        en = bool(d["ENABLE"])
        if not en:
            s["enabled"] = False
        elif not s["prev_enable"] and self._ready() and not s["enabled"]:
            s["enabled"] = True
            self.enable_edges += 1
        s["prev_enable"] = en
        self._take(name, d)

    def _watch(self, t: float) -> None:
        if self.last_global_cmd is not None and t - self.last_global_cmd > self.command_timeout:
            if self._any_enabled():
                self.flags["USR_CAN_TIMEOUT"] = 1
            self.disable_all = True
            self.valid_streak = 0
            self._disable_all()
        for s in self.sys.values():
            if s["enabled"] and s["last"] is not None and t - s["last"] > self.command_timeout:
                s["enabled"] = False
                s["timeout"] = True

    def _reports(self, v_rep: float) -> list:
        values = {"accel": (self.cmd_acc, self.acc_out), "brake": (self.cmd_brk, self.brk_out),
                  "shift": (self.cmd_gear, self.gear), "steer": (self.cmd_wheel, self.wheel)}
        out = [self._encode("GLOBAL_RPT", {
            "PACMOD_SYSTEM_ENABLED": int(self._any_enabled()),
            "PACMOD_SYSTEM_OVERRIDE_ACTIVE": int(any(s["override"] for s in self.sys.values())),
            "PACMOD_SYSTEM_FAULT_ACTIVE": int(self.system_fault), **self.flags})]
        for system, rpt in self.REPORTS.items():
            s = self.sys[system]
            cmd, output = values[system]
            out.append(self._encode(rpt, {
                "ENABLED": int(s["enabled"]), "OVERRIDE_ACTIVE": int(s["override"]),
                "COMMAND_TIMEOUT": int(s["timeout"]), "PACMOD_FAULT": int(self.system_fault),
                "MANUAL_INPUT": 3 if system == "shift" else 0.0,
                "COMMANDED_VALUE": cmd, "OUTPUT_VALUE": output}))
        if self.speed_unavailable > 0:   # the kit has no speed from the vehicle yet
            self.speed_unavailable -= 1
            speed = {"VEHICLE_SPEED": self._not_avail, "VEHICLE_SPEED_VALID": 0}
        else:
            speed = {"VEHICLE_SPEED": v_rep, "VEHICLE_SPEED_VALID": 1}
        out.append(self._encode("VEHICLE_SPEED_RPT", speed))
        return out


# -- helpers shared by the tests and benchmarks/bench_vehicles_can.py -----------------------
def poll(car, pred, timeout: float, dt: float = 0.02) -> bool:
    """Call ``car.status()`` every ``dt`` [s] (the mission-side keep-alive) until
    ``pred(status)`` is true or ``timeout`` [s] passes; returns the last ``pred``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred(car.status()):
            return True
        time.sleep(dt)
    return bool(pred(car.status()))


def l_route(straight1: float = 30.0, straight2: float = 20.0, radius: float = 5.0):
    """``straight1`` m east from the origin, a quarter-circle corner of ``radius`` [m], then
    north to ``straight2 + radius`` m (a :class:`cpad.Path`)."""
    from cpad.geometry import Path
    a = np.linspace(-math.pi / 2, 0.0, 12)
    arc = np.c_[straight1 - radius + radius * np.cos(a), radius + radius * np.sin(a)]
    return Path(np.vstack([[0.0, 0.0], arc, [straight1, straight2 + radius]]))
