"""The MAVLink link of one driver: the pymavlink connection, sending, receiving and reopening.

The link owns no vehicle state. Everything it reads goes back to the driver one message at a
time; an I/O error on the connection (a serial device unplugged, a socket closed under it)
marks it broken, and the link thread reopens it (at most once a second) instead of raising.
"""

from __future__ import annotations

import importlib
import logging
import select
import socket
import time
from typing import Any, Iterator

from cpad.errors import DriverError, InputError

__all__ = ["MavlinkLink", "MavlinkError", "MavlinkConnectError", "MavlinkNotReady"]

log = logging.getLogger("vehicles.mavlink")

# A burst of input is read at most this many messages at a time, so that the control tick keeps
# its rate under a flood.
MAX_MESSAGES_PER_READ = 500


class MavlinkError(DriverError):
    """Base class of the MAVLink driver's errors."""


class MavlinkConfigError(InputError):
    """An option of the MAVLink driver that it refuses (the message names the option and the
    value); an :class:`~cpad.InputError`, so also a ValueError."""


class MavlinkConnectError(MavlinkError):
    """The link could not be opened, or the vehicle did not show itself in time."""


class MavlinkNotReady(MavlinkError):
    """The vehicle did not get ready to drive in time (its message names what it lacked and the
    autopilot's last arming text)."""


class MavlinkLink:
    """One pymavlink connection with our own MAVLink 2 codec, a wake-up pipe and reopening.

    Parameters
    ----------
    url, baud : connection string and serial baud rate (see :class:`MavlinkVehicle`).
    dialect : pymavlink dialect module name.
    source : (system, component) ids we send with.
    stats : the driver's counters; the link adds ``bad_data`` and ``reconnects``.
    """

    def __init__(self, url: str, *, baud: int, dialect: str, source: tuple[int, int],
                 stats: dict[str, int], mavutil: Any):
        self.url, self._baud, self._dialect, self._src = url, baud, dialect, source
        self._stats = stats
        self._mavutil = mavutil
        self.broken = False
        self._next_reopen = 0.0
        self._t0 = time.monotonic()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        try:
            self.conn = self._open()
        except MavlinkConnectError:
            self._close_wake()
            raise

    def _open(self) -> Any:
        try:
            codec = importlib.import_module(f"pymavlink.dialects.v20.{self._dialect}")
        except ImportError as e:
            raise MavlinkConnectError(f"unknown MAVLink dialect {self._dialect!r}: {e}") from e
        try:
            conn = self._mavutil.mavlink_connection(
                self.url, baud=self._baud, source_system=self._src[0],
                source_component=self._src[1], robust_parsing=True)
        except Exception as e:  # pymavlink raises many kinds for a bad device string
            raise MavlinkConnectError(f"cannot open MAVLink connection {self.url!r}: {e}") from e
        # Our own MAVLink 2 codec (it parses MAVLink 1 too). pymavlink would otherwise switch
        # protocol on the first MAVLink 2 byte by setting MAVLINK20 in os.environ and changing
        # its process-wide dialect, which would reach every other connection in the process.
        conn.mav = codec.MAVLink(conn, srcSystem=self._src[0], srcComponent=self._src[1])
        conn.mav.robust_parsing = True
        conn.first_byte = False
        conn.WIRE_PROTOCOL_VERSION = "2.0"
        return conn

    def time_boot_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000.0) & 0xFFFFFFFF

    def send(self, fn: str, *args: Any) -> bool:
        """Send one message (``conn.mav.<fn>(*args)``); an I/O error marks the link broken."""
        if self.broken:
            return False
        try:
            getattr(self.conn.mav, fn)(*args)
            return True
        except OSError as e:
            log.warning("MAVLink send failed (%s); reopening %s", e, self.url)
            self.broken = True
            return False

    def reopen(self) -> bool:
        """Try to reopen a broken link (at most once a second); True when it is open again."""
        now = time.monotonic()
        if now < self._next_reopen:
            return False
        self._next_reopen = now + 1.0
        try:
            self.conn.close()
        except Exception:
            pass
        try:
            self.conn = self._open()
        except MavlinkConnectError as e:
            log.warning("%s; retrying in 1 s", e)
            return False
        self.broken = False
        self._stats["reconnects"] += 1
        log.info("MAVLink connection %s reopened", self.url)
        return True

    def poke(self) -> None:
        """Wake :meth:`wait` now (a caller changed what the link thread should send)."""
        try:
            self._wake_w.send(b"\0")
        except OSError:  # full (a wake-up is pending anyway) or closed
            pass

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` [s] for input or a :meth:`poke`; True when input is there."""
        try:
            fd = getattr(self.conn, "fd", None)
            if fd is None:  # a connection without a selectable descriptor
                return bool(self.conn.select(timeout))
            readable, _, _ = select.select([fd, self._wake_r], [], [], timeout)
        except (OSError, ValueError):
            self.broken = True
            return False
        if self._wake_r in readable:
            try:
                while self._wake_r.recv(4096):
                    pass
            except OSError:
                pass
        return fd in readable

    def messages(self) -> Iterator[Any]:
        """The messages waiting now (at most :data:`MAX_MESSAGES_PER_READ`); a parser error on
        hostile input is counted in ``bad_data`` and skipped, an I/O error breaks the link."""
        conn = self.conn
        for _ in range(MAX_MESSAGES_PER_READ):
            try:
                msg = conn.recv_msg()
            except OSError as e:
                log.warning("MAVLink receive failed (%s); reopening %s", e, self.url)
                self.broken = True
                return
            except Exception as e:  # a parser error on hostile input: count it, keep going
                self._stats["bad_data"] += 1
                log.debug("MAVLink parse error: %s", e)
                continue
            if msg is None:
                return
            yield msg

    def _close_wake(self) -> None:
        for s in (self._wake_r, self._wake_w):
            try:
                s.close()
            except OSError:
                pass

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:
            pass
        self._close_wake()
