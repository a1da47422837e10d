"""``cpad node dispatcher`` and ``cpad node submit``: the dispatcher node of a fleet running a
lifelong scenario, and a task submitted to it from the command line.

* ``dispatcher --scenario FILE``: the scenario's :class:`cpad.dispatch.Dispatcher` (its map,
  robots at their starts, ``[[tasks]]`` and generator: :func:`sim2d.lifelong.make_dispatcher`)
  as a :class:`cpad.fleet.dispatch_node.DispatcherNode`: it asks the arbiter service to join
  each leg and takes tasks on ``tasks/submit`` while it runs, to ``--horizon`` [s] (default the
  scenario's); ``--result FILE``: the ``tasks`` part, written at the end.
* ``submit --task JSON``: one ``[[tasks]]`` entry (a JSON object) to the fleet's dispatcher;
  prints its answer as JSON; exit 0 if accepted, 1 if refused, 2 for bad input or no answer.
"""

from __future__ import annotations

import json
import pathlib
import threading
from typing import Any

__all__ = ["dispatcher_node", "submit"]


def lifelong_coordination(scn: Any, dispatcher: Any) -> Any:
    """The fleet's starting layout of a lifelong scenario: each robot parked where it stands
    (:func:`cpad.dispatch.stand_paths`), as :class:`sim2d.lifelong.LifelongRun` starts."""
    from cpad.dispatch import stand_paths

    from ..runner import build_coordination

    return build_coordination(scn, paths=stand_paths(dispatcher), obstacles={})


def dispatcher_node(a: Any, tr: Any, stop: threading.Event):
    """The node and its loop (``cpad node dispatcher``)."""
    from cpad.errors import InputError
    from cpad.fleet.dispatch_node import DispatcherNode
    from cpad.limits import check_range

    from ..lifelong import make_dispatcher
    from ..scenario import load_scenario

    if not a.scenario:
        raise InputError("dispatcher: --scenario is required")
    scn = load_scenario(a.scenario)
    if not scn.lifelong:
        raise InputError(f"{a.scenario}: not a lifelong scenario (no [dispatch])")
    d = make_dispatcher(scn, seed=a.seed)
    horizon = float(scn.dispatch.get("horizon", 600.0)) if a.horizon is None \
        else check_range(a.horizon, "--horizon", 0.0, 1e6, lo_open=True)
    node = DispatcherNode(d, tr, fleet=a.fleet, period=a.period or 0.2,
                          deadlock_timeout=scn.deadlock_timeout)

    def loop() -> None:
        try:
            node.run(horizon, stop)
        finally:
            if a.result:
                tmp = pathlib.Path(a.result + ".tmp")
                tmp.write_text(json.dumps(node.summary(), default=str))
                tmp.replace(a.result)
    return node, loop


def submit(a: Any, tr: Any) -> int:
    """``cpad node submit --task JSON``: the exit status."""
    from cpad.errors import InputError
    from cpad.fleet import MessageError
    from cpad.fleet.dispatch_node import submit_task

    try:
        task = json.loads(a.task or "")
    except ValueError as e:
        raise InputError(f"--task: not JSON ({e})") from None
    if not isinstance(task, dict):
        raise InputError("--task: a [[tasks]] entry is a JSON object")
    try:
        ans = submit_task(tr, task, fleet=a.fleet)
    except (TimeoutError, RuntimeError, MessageError) as e:
        raise InputError(f"submit: no answer from the dispatcher node ({e})") from None
    print(json.dumps(ans))
    return 0 if ans["status"] == "accepted" else 1
