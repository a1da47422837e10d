"""A :class:`~cpad.vehicle.Vehicle` driving an ArduPilot Rover (or compatible autopilot) over MAVLink.

Open it through the registry (this module is imported only then, and imports pymavlink only
when a vehicle is opened, because importing ``pymavlink.mavutil`` sets ``MAVLINK_DIALECT`` in
``os.environ``)::

    import vehicles
    v = vehicles.open("mavlink", url="udpin:0.0.0.0:14550")   # where SITL / the radio sends
    v.follow(cpad.Path([(0, 0), (20, 0), (20, 10)]), speed=1.5)

Conventions (ArduPilot Rover, see the ArduPilot developer pages "Rover Commands in Guided Mode",
"Arming and Disarming" and "Get and Set FlightMode"):

* The driver waits for the vehicle's ``HEARTBEAT`` (type not GCS, autopilot not INVALID), locks on
  its system id and sends its own ``HEARTBEAT`` (``MAV_TYPE_GCS``) at ``heartbeat_rate``; it asks
  for the position messages at ``report_rate`` and for ``SYS_STATUS``, ``GPS_RAW_INT`` and
  ``EKF_STATUS_REPORT`` at 2 Hz with ``MAV_CMD_SET_MESSAGE_INTERVAL``.
* Start-up: a Rover just powered on is silent while it boots, then has no position until its
  EKF converges (about 40 s with a GPS) and refuses arming meanwhile ("PreArm: ..."). The
  driver opens on the first heartbeat and reports ``NOT_READY`` (``status().fault`` says why)
  until it has a position and a heading, the EKF reports a horizontal position and, while
  disarmed, ``SYS_STATUS`` shows the pre-arm checks passing. :meth:`wait_ready` waits for
  that (``MavlinkNotReady`` after its timeout).
* :meth:`follow` engages once the vehicle is ready: GUIDED with ``MAV_CMD_DO_SET_MODE``
  (falling back to the ``SET_MODE`` message when the command is unsupported), then arming with
  ``MAV_CMD_COMPONENT_ARM_DISARM``; a ``FAILED`` answer to either is retried with a doubling
  back-off (0.5 s to 4 s) until ``ready_timeout``, then it is a ``FAULT`` naming what was
  missing and the autopilot's last arming text. Every command waits for its ``COMMAND_ACK``
  (``ack_timeout``) and is re-sent up to ``retries`` times (``TEMPORARILY_REJECTED`` too,
  with the ``confirmation`` counter raised); an ACCEPTED mode or arming command is believed at
  once (ArduPilot acts before it answers) and re-sent if the heartbeats do not show it. A
  denied or unanswered command puts the driver in ``FAULT`` (never an exception from the
  background thread); :meth:`follow` or :meth:`resume` tries again.
* The speed: Rover takes ``MAV_CMD_DO_CHANGE_SPEED`` (ground speed) in GUIDED only once it
  drives to a position target, and resets it to ``WP_SPEED`` on every entry into GUIDED, so the
  driver sends it after the first target of each engagement (retried for a few seconds);
  :attr:`speed_setpoint` is what the autopilot accepted. Refused for good, the vehicle drives
  at its ``WP_SPEED`` (a warning, not a fault).
* The path is followed by streaming position targets (``SET_POSITION_TARGET_LOCAL_NED`` in
  ``MAV_FRAME_LOCAL_NED``, or ``SET_POSITION_TARGET_GLOBAL_INT`` with ``frame="global"``, type
  mask 0x0DFC = position only) at ``rate``: a carrot ``lookahead`` metres ahead of the vehicle's
  projection on the path, never beyond the hold point or the end of the path, so the autopilot
  itself slows down and stops there.
* :meth:`hold` with ``hold_style="target"`` keeps the carrot at the hold point (the vehicle stops
  on it); ``hold_style="mode"`` also switches to HOLD once the vehicle has
  stopped there. Stopping at once (``hold(None)`` or a hold point already passed) streams a
  zero-velocity target (type mask 0x0DE7), or switches to HOLD with ``hold_style="mode"``.
* :meth:`emergency_stop` sends a zero-velocity target and HOLD at once, from the caller's thread
  (optionally disarms too), and keeps streaming zero velocity while the vehicle is in GUIDED.
* Link loss: no vehicle heartbeat for ``link_timeout`` reports ``LOST`` (the mission controller
  keeps the robot's regions occupied). Meanwhile the driver sends zero-velocity targets, in case
  only the downlink is down; if nothing gets through, ArduPilot drives on to the last carrot at
  most. When heartbeats return the state is restored and the path goes on; an I/O error on the
  connection (a serial device unplugged) reopens it. The driver never overrides a mode change
  it did not ask for (a pilot's or a failsafe's): such a change is a ``FAULT`` until
  :meth:`resume`.

Frames are described in :mod:`vehicles._mavlink_frames`: NED (x north, y east, yaw clockwise from
north) on the wire, the library's ENU frame (x east, y north, yaw counter-clockwise from east)
through ``origin``, the pose of the vehicle's EKF origin (or geodetic origin) in the library frame.
"""

from __future__ import annotations

from typing import Any

from .link import MavlinkConfigError, MavlinkConnectError, MavlinkError, MavlinkNotReady
from .numbers import CONSTANTS, FORCE_ARM_MAGIC, FORCE_DISARM_MAGIC

__all__ = ["MavlinkVehicle", "MavlinkError", "MavlinkConfigError", "MavlinkConnectError",
           "MavlinkNotReady", "ROVER_MODES", "FORCE_ARM_MAGIC", "FORCE_DISARM_MAGIC"]


def __getattr__(name: str) -> Any:
    # The driver class and the MAVLink numbers load pymavlink: only when asked for.
    if name == "MavlinkVehicle":
        from .driver import MavlinkVehicle

        return MavlinkVehicle
    if name in CONSTANTS:
        from .numbers import constant

        return constant(name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
