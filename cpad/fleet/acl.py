"""The Zenoh access-control list of a fleet's router (:func:`fleet_access_control`)."""

from __future__ import annotations

from typing import Any, Iterable, Sequence

from ..types import RobotId
from .keys import FleetKeys

__all__ = ["fleet_access_control"]


def fleet_access_control(robots: Iterable[RobotId], *, fleet: str = "default",
                         arbiter_user: str = "arbiter", clock_user: str = "clock",
                         observers: Sequence[str] = (), dispatcher_user: str = "dispatcher",
                         submitters: Sequence[str] = ("operator",)) -> dict[str, Any]:
    """Zenoh ``access_control`` for a fleet's router: everything is denied unless allowed.

    * user ``<robot>`` may ask the arbiter only on ``arbiter/req/<robot>``, serve only its own
      ``vehicle/<robot>/**`` and publish only its own state, observations and virtual paths;
    * user ``<robot>`` may also listen to the decisions pushed to it, ``arbiter/push/<robot>``;
    * user ``arbiter_user`` serves ``arbiter/**`` and pushes decisions on ``arbiter/push/*``;
    * user ``clock_user`` may tick vehicles and ask ``arbiter/ctl``;
    * ``observers`` may only subscribe to state, observations and virtual paths;
    * user ``dispatcher_user`` asks ``arbiter/dispatch`` (robots' states, joins of legs) and
      serves ``tasks/submit``; ``submitters`` may only submit tasks there.

    So a robot's credentials cannot claim a region for another robot or move another robot,
    and a node without credentials cannot open a session at all (``dictionary_file``).
    """
    root = FleetKeys(fleet).root
    q = ["query", "reply"]
    rules, subjects, policies = [], [], []

    def add(user: str, items: list[tuple]) -> None:
        ids = []
        for n, (messages, keys, *flows) in enumerate(items):
            rid = f"{user}#{n}"
            rules.append({"id": rid, "permission": "allow",
                          "flows": flows[0] if flows else ["ingress", "egress"],
                          "messages": messages, "key_exprs": keys})
            ids.append(rid)
        subjects.append({"id": f"user:{user}", "usernames": [user]})
        policies.append({"rules": ids, "subjects": [f"user:{user}"]})

    shared = [f"{root}/state/*", f"{root}/observations/*", f"{root}/virtual_paths/*"]
    # Receiving a publication is an egress "put" towards the subscriber; publishing is an
    # ingress "put" from the publisher, allowed on its own keys only.
    listen = (["declare_subscriber", "put"], shared, ["egress"])
    listen_in = (["declare_subscriber"], shared, ["ingress"])
    for r in robots:
        add(str(r), [
            (q, [f"{root}/arbiter/req/{r}", f"{root}/arbiter/shard/*/req/{r}"]),
            (["declare_queryable", *q], [f"{root}/vehicle/{r}/**"]),
            (["put"], [f"{root}/state/{r}", f"{root}/observations/{r}",
                       f"{root}/virtual_paths/{r}"], ["ingress"]),
            # the decisions pushed to it (cpad.fleet.push)
            (["declare_subscriber", "put"], [f"{root}/arbiter/push/{r}"], ["egress"]),
            (["declare_subscriber"], [f"{root}/arbiter/push/{r}"], ["ingress"]),
            listen, listen_in,
        ])
    add(arbiter_user, [(["declare_queryable", *q], [f"{root}/arbiter/**"]),
                       (["liveliness_token", "liveliness_query"],
                        [f"{root}/arbiter/shard/*/alive/*"]),
                       (["put"], [f"{root}/arbiter/push/*"], ["ingress"]), listen, listen_in])
    add(clock_user, [(q, [f"{root}/vehicle/*/tick", f"{root}/arbiter/ctl"]), listen, listen_in])
    for o in observers:
        add(o, [listen, listen_in])
    keys = FleetKeys(fleet)
    add(dispatcher_user, [(q, [keys.dispatch]), (["declare_queryable", *q], [keys.submit]),
                          listen, listen_in])
    for o in submitters:
        add(o, [(q, [keys.submit])])
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}

