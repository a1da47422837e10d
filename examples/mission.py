"""Mission code as a user writes it: plan paths, build the CPAD, drive simulated vehicles.

    python examples/mission.py

Three robots in a small yard: two cross, one drives head-on through a shared lane. The same
MissionController would drive a MAVLink rover or a CAN drive-by-wire vehicle: only the Vehicle
objects change (see vehicles.open).
"""

from __future__ import annotations

import cpad
from cpad.mission import MissionController
from cpad.runtime import Arbiter
from sim2d.world import World


def main() -> dict:
    # 1. Each robot's own plan (from any planner), in metres.
    paths = {
        "scout1": cpad.Path([(2, 10), (28, 10)]),
        "scout2": cpad.Path([(15, 2), (15, 28)]),
        "scout3": cpad.Path([(28, 16), (20, 10.4), (6, 10.4), (2, 4)]).rounded(1.0),
    }
    footprints = {r: cpad.Footprint(0.5) for r in paths}

    # 2. The CPAD builder: conflict regions, checkpoints, priorities, mission plans.
    coord = cpad.build(paths, footprints, margin=0.3, stopping_distance=0.8, speeds=1.2)
    print(coord.summary())
    for p in coord.problems:
        print("  problem:", p.message)

    # 3. Vehicles: here simulated; mission controllers drive them through the Vehicle protocol.
    world = World((0, 0, 30, 30), dt=0.05, seed=1)
    arbiter = Arbiter(coord)
    controllers = {}
    for rid, path in paths.items():
        veh = world.add_robot(rid, (*path.start, path.heading_at(0.0)), 0.5, kind="diff",
                              max_speed=1.2)
        controllers[rid] = MissionController(rid, veh, arbiter, speed=1.2)
        controllers[rid].start()

    # 4. Run: report, decide, command, step.
    while world.t < 120 and not all(c.stats.arrival_time is not None for c in controllers.values()):
        for c in controllers.values():
            c.report(world.t)
        decisions = arbiter.update(world.t)
        for rid, c in controllers.items():
            c.apply(world.t, decisions[rid])
        world.step()

    # 5. The outcome.
    outcome = {rid: {"arrival_time": c.stats.arrival_time, "waiting_time": round(c.stats.waiting_time, 2),
                     "checkpoints_held": c.stats.checkpoints_held}
               for rid, c in controllers.items()}
    outcome["collisions"] = world.collisions()
    for rid, o in outcome.items():
        print(rid, o)
    return outcome


if __name__ == "__main__":
    main()
