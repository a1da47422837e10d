"""cpad.dispatch — missions that never end (DESIGN.md §10): a dispatcher beside the arbiter.

- :class:`Dispatcher`: tasks in (``submit``, scenario tasks with release times, a seeded
  :class:`TaskStream`), a bounded queue, allocation (:func:`cpad.tasks.allocate`) when tasks are
  released and robots free up, each errand's leg planned on the map from where the robot
  stands (:class:`MapPaths`, around parked robots) and joined to the running coordination
  (:meth:`cpad.runtime.Arbiter.join`), per-task records (:class:`TaskRecord`); batteries and
  chargers (:class:`Energy`), optional.
- :class:`LifelongExecutor`: a seeded run to a horizon with random speeds and pauses, counting
  contacts and deadlocks (:class:`LifelongResult`, :meth:`LifelongResult.outcome` with a
  ``tasks`` part).

``import cpad.dispatch`` loads neither scipy nor the planners until a dispatcher is made.
"""

from __future__ import annotations

from .dispatcher import Dispatcher, DispatchError, TaskRecord
from .energy import Energy
from .paths import Leg, MapPaths
from .run import LifelongExecutor, LifelongResult, stand_paths
from .stream import TaskStream

__all__ = ["Dispatcher", "DispatchError", "TaskRecord", "Energy", "MapPaths", "Leg",
           "LifelongExecutor", "LifelongResult", "TaskStream", "stand_paths"]
