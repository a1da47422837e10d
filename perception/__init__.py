"""perception — the CyberScout camera pipeline as an observation-source plugin.

Frames become :class:`cpad.Observation` batches in world coordinates: a multimodal grayscale
background model with classifier feedback (:mod:`perception.detector`), a background mosaic for
panning/tilting cameras (:mod:`perception.mosaic`), a 20x20 silhouette classifier with rejection
and a sequence classifier (:mod:`perception.classifier`), appearance-based correspondence
(:mod:`perception.tracker`) and ground projection (:mod:`perception.ground`).

Observation sources are found by name and imported only when opened:

>>> import perception
>>> "camera" in perception.available()
True

A source is iterable, yielding ``list[cpad.Observation]`` batches, and has ``close()``.
Names map to ``"module:Object"`` strings, merged with the entry-point group
``cpad.perception``; importing this package does not import OpenCV.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any, Iterator, Protocol, runtime_checkable

from cpad import Observation
from cpad._deps import MissingDependency

__all__ = ["ObservationSource", "available", "open_source", "register", "UnknownSource"]

_BUILTIN: dict[str, tuple[str, str]] = {
    # name: ("module:Object", extra)
    "camera": ("perception.pipeline:VideoSource", "vision"),
    "mcap": ("perception.mcap_io:McapSource", "log"),
}
_extra: dict[str, tuple[str, str]] = {}


@runtime_checkable
class ObservationSource(Protocol):
    """Anything that yields batches of observations (one batch per sensor cycle)."""

    def __iter__(self) -> Iterator[list[Observation]]: ...

    def close(self) -> None: ...


class UnknownSource(KeyError):
    """No observation source of that name."""


def _table() -> dict[str, tuple[str, str]]:
    table = dict(_BUILTIN)
    for ep in entry_points(group="cpad.perception"):
        table.setdefault(ep.name, (ep.value, "?"))
    table.update(_extra)
    return table


def available() -> list[str]:
    """Names of every known observation source (built in, registered, or entry points)."""
    return sorted(_table())


def register(name: str, target: str, extra: str = "?") -> None:
    """Register ``"module:Object"`` under ``name`` (overrides a built-in of the same name)."""
    if ":" not in target:
        raise ValueError(f"source target must be 'module:Object', got {target!r}")
    _extra[name] = (target, extra)


def open_source(name: str, **kwargs: Any) -> ObservationSource:
    """Open the observation source ``name`` with its keyword arguments (imports it now).

    >>> open_source("nope")
    Traceback (most recent call last):
    ...
    perception.UnknownSource: "unknown observation source 'nope'; available: camera, mcap"
    """
    table = _table()
    if name not in table:
        raise UnknownSource(f"unknown observation source {name!r}; available: "
                            f"{', '.join(sorted(table))}")
    target, extra = table[name]
    module, _, obj = target.partition(":")
    try:
        mod = importlib.import_module(module)
    except MissingDependency:
        raise
    except ImportError as e:
        raise MissingDependency(f"observation source {name!r} ({target}) could not be imported: "
                                f"{e}; pip install 'cpad[{extra}]'") from e
    try:
        factory = getattr(mod, obj)
    except AttributeError as e:
        raise UnknownSource(f"observation source {name!r}: {module} has no {obj!r}") from e
    return factory(**kwargs)
