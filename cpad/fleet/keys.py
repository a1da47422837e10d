"""The key expressions of a fleet: everything lives under ``cpad/fleet/<fleet>/``.

=====================================  ==============================================  =========
key                                    what                                            kind
=====================================  ==============================================  =========
``arbiter/req/<robot>``                a controller's report, ack, poll, layout sync   request
``arbiter/ctl``                        the clock: decide at step k; recovery status     request
``arbiter/push/<robot>``               a decision another robot's report made possible  publish
``arbiter/dispatch``                   the dispatcher: robots' states, joins of legs   request
``tasks/submit``                       a task for the dispatcher node                  request
``arbiter/shard/<i>/req/<robot>``      as ``arbiter/req``, to arbiter shard i           request
``arbiter/shard/<i>/ctl``              as ``arbiter/ctl``, of shard i                   request
``arbiter/shard/<i>/alive/<id>``       shard i's serving arbiter                        liveliness
``vehicle/<robot>/tick``               lockstep clock -> vehicle node                   request
``state/<robot>``                      progress and mode, for anybody listening         publish
``observations/<source>``              :class:`~cpad.types.Observation` batches         publish
``virtual_paths/<source>``             :class:`~cpad.types.ObstaclePath` updates        publish
=====================================  ==============================================  =========
"""

from __future__ import annotations

from dataclasses import dataclass

from ..builder import Coordination
from ..errors import InputError
from ..types import RobotId

__all__ = ["FleetKeys", "robot_ids"]


@dataclass(frozen=True, slots=True)
class FleetKeys:
    """The key expressions of one fleet, ``cpad/fleet/<name>/...``."""

    fleet: str = "default"

    def __post_init__(self) -> None:
        if not self.fleet or any(c in self.fleet for c in "/*$?#"):
            raise InputError(f"fleet name {self.fleet!r} must be one key chunk (no / * $ ? #)")

    @property
    def root(self) -> str:
        return f"cpad/fleet/{self.fleet}"

    def arbiter(self, robot: RobotId) -> str:
        return f"{self.root}/arbiter/req/{robot}"

    @property
    def arbiter_all(self) -> str:
        return f"{self.root}/arbiter/req/*"

    def shard_arbiter(self, shard: int, robot: RobotId) -> str:
        """Where ``robot`` asks arbiter shard ``shard`` (:mod:`cpad.fleet.shards`)."""
        return f"{self.root}/arbiter/shard/{int(shard)}/req/{robot}"

    def shard_arbiter_all(self, shard: int) -> str:
        return f"{self.root}/arbiter/shard/{int(shard)}/req/*"

    def shard_control(self, shard: int) -> str:
        return f"{self.root}/arbiter/shard/{int(shard)}/ctl"

    def shard_alive(self, shard: int) -> str:
        """The liveliness token of shard ``shard``'s serving arbiter (its standby waits)."""
        return f"{self.root}/arbiter/shard/{int(shard)}/alive"

    @property
    def dispatch(self) -> str:
        """Where the dispatcher asks the arbiter (:mod:`cpad.fleet.dispatch_node`)."""
        return f"{self.root}/arbiter/dispatch"

    @property
    def submit(self) -> str:
        """Where tasks are submitted to the dispatcher node."""
        return f"{self.root}/tasks/submit"

    def push(self, robot: RobotId) -> str:
        return f"{self.root}/arbiter/push/{robot}"

    @property
    def control(self) -> str:
        return f"{self.root}/arbiter/ctl"

    def tick(self, robot: RobotId) -> str:
        return f"{self.root}/vehicle/{robot}/tick"

    def state(self, robot: RobotId) -> str:
        return f"{self.root}/state/{robot}"

    def observations(self, source: str) -> str:
        return f"{self.root}/observations/{source}"

    def virtual_paths(self, source: str) -> str:
        return f"{self.root}/virtual_paths/{source}"


def robot_ids(coord: Coordination) -> dict[str, RobotId]:
    """The coordination's robots by name; each name must be one key chunk."""
    ids = {str(r): r for r in coord.paths}
    for r in ids:
        if any(c in r for c in "/*$?#") or not r:
            raise InputError(f"robot id {r!r} cannot be a key chunk (no / * $ ? #)")
    return ids

