"""Vehicle drivers behind cpad's :class:`~cpad.vehicle.Vehicle` protocol, found by name.

>>> import vehicles
>>> "mavlink" in vehicles.available()
True

Drivers are ``"module:Class"`` strings, merged with the entry-point group ``cpad.vehicles``;
a driver's module is imported only when it is opened, and a failed import is an error naming
the driver and the extra that brings it.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any

from cpad._deps import MissingDependency

__all__ = ["available", "open", "register", "UnknownDriver"]

_BUILTIN: dict[str, tuple[str, str]] = {
    # name: ("module:Class", extra)
    "kinematic": ("cpad.kinematic:KinematicVehicle", "core"),
    "sim": ("sim2d.vehicle:SimVehicle", "sim"),
    "mavlink": ("vehicles.mavlink:MavlinkVehicle", "mavlink"),
    "can-dbw": ("vehicles.can_dbw:CanDbwVehicle", "can"),
}
_extra: dict[str, tuple[str, str]] = {}


class UnknownDriver(KeyError):
    pass


def _table() -> dict[str, tuple[str, str]]:
    table = dict(_BUILTIN)
    for ep in entry_points(group="cpad.vehicles"):
        table.setdefault(ep.name, (ep.value, "?"))
    table.update(_extra)
    return table


def available() -> list[str]:
    """Names of every known driver (built in, registered, or from entry points)."""
    return sorted(_table())


def register(name: str, target: str, extra: str = "?") -> None:
    """Register ``"module:Class"`` under ``name`` (overrides a built-in of the same name)."""
    if ":" not in target:
        raise ValueError(f"driver target must be 'module:Class', got {target!r}")
    _extra[name] = (target, extra)


def open(name: str, **kwargs: Any) -> Any:  # noqa: A001 - mirrors can.Bus / gym.make naming
    """Open the driver ``name`` with its keyword arguments; imports its module now."""
    table = _table()
    if name not in table:
        raise UnknownDriver(f"unknown vehicle driver {name!r}; available: {', '.join(sorted(table))}")
    target, extra = table[name]
    module, _, cls = target.partition(":")
    try:
        mod = importlib.import_module(module)
    except MissingDependency:
        raise
    except ImportError as e:
        raise MissingDependency(
            f"vehicle driver {name!r} ({target}) could not be imported: {e}; "
            f"pip install 'cpad[{extra}]'") from e
    return getattr(mod, cls)(**kwargs)
