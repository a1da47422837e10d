"""Frame conventions between MAVLink and cpad's local frame (pure functions, no pymavlink).

Three frames meet in the MAVLink driver:

* **MAVLink local NED** (``LOCAL_POSITION_NED``, ``SET_POSITION_TARGET_LOCAL_NED`` with
  ``MAV_FRAME_LOCAL_NED``): x north, y east, z down [m], origin at the autopilot's EKF origin.
  Yaw (``ATTITUDE.yaw``, ``GLOBAL_POSITION_INT.hdg``) turns about the down axis: 0 is north and
  positive is clockwise seen from above (north towards east) [rad].
* **Vehicle ENU**: the same origin with x east, y north [m] and yaw counter-clockwise from east.
  ``x_enu = y_ned``, ``y_enu = x_ned``, ``yaw_enu = pi/2 - yaw_ned``.
* **Library frame** (cpad's local ENU frame, :mod:`cpad.vehicle`): the vehicle ENU frame placed by
  ``origin``, the pose of the EKF origin in the library frame, so that several vehicles with
  their own EKF origins share one frame: ``p_lib = origin.xy + R(origin.yaw) @ p_enu`` and
  ``yaw_lib = yaw_enu + origin.yaw``.

Geodetic positions (``GLOBAL_POSITION_INT``, ``SET_POSITION_TARGET_GLOBAL_INT``: latitude and
longitude in degrees * 1e7) map to vehicle ENU on the local tangent plane at a geodetic origin,
with the WGS84 radii of curvature at the origin's latitude (north = dlat * M, east =
dlon * N * cos(lat0)); the error of this flat-earth step stays below a few centimetres within
a kilometre of the origin, which is the scale of a ground-vehicle mission.

>>> ned_to_enu(1.0, 2.0)
(2.0, 1.0)
>>> round(yaw_ned_to_enu(0.0), 6)  # facing north
1.570796
"""

from __future__ import annotations

import math
from typing import NamedTuple

__all__ = [
    "wrap_angle", "ned_to_enu", "enu_to_ned", "yaw_ned_to_enu", "yaw_enu_to_ned",
    "PlanarTransform", "GeoOrigin", "hdg_cdeg_to_yaw_ned",
]

_WGS84_A = 6378137.0                     # [m] semi-major axis
_WGS84_F = 1.0 / 298.257223563
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)  # first eccentricity squared


def wrap_angle(a: float) -> float:
    """``a`` wrapped to ``[-pi, pi)`` [rad]."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def ned_to_enu(north: float, east: float) -> tuple[float, float]:
    """A horizontal NED vector (north, east) as ENU (east, north) [m or m/s]."""
    return east, north


def enu_to_ned(x_east: float, y_north: float) -> tuple[float, float]:
    """A horizontal ENU vector (east, north) as NED (north, east) [m or m/s]."""
    return y_north, x_east


def yaw_ned_to_enu(yaw_ned: float) -> float:
    """Heading clockwise from north (NED) to counter-clockwise from east (ENU) [rad].

    ``yaw_ned_to_enu(yaw_enu_to_ned(a)) == wrap_angle(a)``; the map is its own inverse.
    """
    return wrap_angle(math.pi / 2.0 - yaw_ned)


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """Heading counter-clockwise from east (ENU) to clockwise from north (NED) [rad]."""
    return wrap_angle(math.pi / 2.0 - yaw_enu)


def hdg_cdeg_to_yaw_ned(hdg: int) -> float | None:
    """``GLOBAL_POSITION_INT.hdg`` (centidegrees, 0..35999, 65535 unknown) as NED yaw [rad]."""
    if hdg is None or hdg < 0 or hdg >= 36000:
        return None
    return wrap_angle(math.radians(hdg / 100.0))


class PlanarTransform(NamedTuple):
    """The pose of the vehicle ENU frame in the library frame: ``(x, y, yaw)`` [m, m, rad].

    >>> t = PlanarTransform(10.0, 0.0, math.pi / 2)
    >>> [round(c, 9) for c in t.apply(1.0, 0.0)]
    [10.0, 1.0]
    >>> [round(c, 9) for c in t.inverse(*t.apply(3.0, -2.0))]
    [3.0, -2.0]
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def apply(self, x: float, y: float) -> tuple[float, float]:
        """Vehicle ENU point -> library point."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return self.x + c * x - s * y, self.y + s * x + c * y

    def inverse(self, x: float, y: float) -> tuple[float, float]:
        """Library point -> vehicle ENU point."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = x - self.x, y - self.y
        return c * dx + s * dy, -s * dx + c * dy

    def rotate(self, vx: float, vy: float) -> tuple[float, float]:
        """Vehicle ENU vector -> library vector (no translation)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return c * vx - s * vy, s * vx + c * vy

    def yaw_to_library(self, yaw_enu: float) -> float:
        return wrap_angle(yaw_enu + self.yaw)

    def yaw_from_library(self, yaw_lib: float) -> float:
        return wrap_angle(yaw_lib - self.yaw)


class GeoOrigin:
    """A geodetic origin and the local tangent plane (ENU) around it.

    Parameters
    ----------
    lat, lon : float
        Origin latitude and longitude [deg]; latitude in ``[-89, 89]`` (the flat-earth step
        degrades at the poles), longitude in ``[-180, 180]``.

    >>> g = GeoOrigin(47.0, 8.0)
    >>> e, n = g.to_enu(*g.from_enu(12.5, -30.0))
    >>> round(e, 6), round(n, 6)
    (12.5, -30.0)
    """

    __slots__ = ("lat", "lon", "_m", "_n_cos")

    def __init__(self, lat: float, lon: float):
        if not (isinstance(lat, (int, float)) and math.isfinite(lat) and -89.0 <= lat <= 89.0):
            raise ValueError(f"geo origin latitude must be in [-89, 89] deg, got {lat!r}")
        if not (isinstance(lon, (int, float)) and math.isfinite(lon) and -180.0 <= lon <= 180.0):
            raise ValueError(f"geo origin longitude must be in [-180, 180] deg, got {lon!r}")
        self.lat = float(lat)
        self.lon = float(lon)
        phi = math.radians(self.lat)
        w = 1.0 - _WGS84_E2 * math.sin(phi) ** 2
        self._m = _WGS84_A * (1.0 - _WGS84_E2) / w ** 1.5        # meridional radius [m]
        self._n_cos = _WGS84_A / math.sqrt(w) * math.cos(phi)    # prime vertical * cos(lat) [m]

    def __repr__(self) -> str:
        return f"GeoOrigin(lat={self.lat:.7f}, lon={self.lon:.7f})"

    def to_enu(self, lat: float, lon: float) -> tuple[float, float]:
        """Geodetic [deg] -> (east, north) [m] on the tangent plane."""
        dlon = (lon - self.lon + 180.0) % 360.0 - 180.0  # across the antimeridian
        return math.radians(dlon) * self._n_cos, math.radians(lat - self.lat) * self._m

    def from_enu(self, east: float, north: float) -> tuple[float, float]:
        """(east, north) [m] on the tangent plane -> geodetic (lat, lon) [deg]."""
        lat = self.lat + math.degrees(north / self._m)
        lon = self.lon + math.degrees(east / self._n_cos)
        return lat, (lon + 180.0) % 360.0 - 180.0
