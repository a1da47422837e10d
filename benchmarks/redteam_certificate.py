"""A held-out red-team check of the safety certificate (issue 24): hostile inputs to every
producer, every accepted one run in the Executor.

    python benchmarks/redteam_certificate.py [--cases 300] [--seed 0] [--timeout 60]
                                             [--family NAME] [--replay CASE_JSON]

Families (equal shares of ``--cases``): ``build`` (random paths to :func:`cpad.build`),
``timed`` (random timed plans on small grids to :func:`cpad.from_timed_paths`, trail on and
off), ``tamper`` (one field of a feasible coordination's ``to_dict()`` changed, then
:meth:`cpad.Coordination.from_dict`), ``fleet`` (:func:`cpad.plan_fleet` with given paths
through obstacles), ``runtime`` (``replace_path`` / ``add_obstacles`` on a running arbiter).

Every case is a JSON-able spec (``--replay`` runs one) and ends as one of

- ``refused_cleanly``: a :class:`cpad.Error` naming something, or ``feasible`` False;
- ``accepted_safe``: feasible, and two Executor runs (random speeds, pauses and start delays,
  seeded) have no contact (centre distance below ``r_i + r_j``) and no deadlock;
- ``accepted_collided`` / ``accepted_deadlocked``: feasible, and a run had a contact / did not
  bring every robot to its goal;
- ``traceback``: any exception not of cpad's classes (or a refusal with an empty message);
- ``hang``: over ``--timeout`` seconds (SIGALRM).

Margin violations (clearance below the margin, no contact) are counted apart
(``margin_violations``): informative, not failures (trails and following keep the footprints,
the margin is a target). Each failure is shrunk (robots dropped, points dropped) to a small
reproduction, listed under ``failures``. The last stdout line is the JSON summary. Absolute
times are distorted by the machine's load; the counts are not (everything is seeded).
"""

from __future__ import annotations

import argparse
import copy
import json
import pathlib
import signal
import sys
import time
import traceback

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import cpad  # noqa: E402
from cpad.executor import Executor  # noqa: E402

FAMILIES = ("build", "timed", "tamper", "fleet", "runtime")
OUTCOMES = ("refused_cleanly", "accepted_safe", "accepted_collided", "accepted_deadlocked",
            "traceback", "hang")


class Hang(BaseException):
    """The per-case time limit (not an Exception: nothing in the library may swallow it)."""


def _alarm(signum, frame):
    raise Hang()


from _redteam_cases import (BASE_SPECS, TAMPERS, gen_build, gen_fleet, gen_runtime,  # noqa: E402
                            gen_tamper, gen_timed, make_base, tamper)

GEN = {"build": gen_build, "timed": gen_timed, "tamper": gen_tamper, "fleet": gen_fleet,
       "runtime": gen_runtime}


# ----------------------------------------------------------------------------------------------
# running a case
# ----------------------------------------------------------------------------------------------

def produce(spec: dict):
    """The coordination a producer calls feasible, or None when it refuses / calls it not
    feasible (a cpad.Error propagates to the caller)."""
    f = spec["family"]
    if f == "build":
        convoys = [cpad.Convoy(a, b, g) for a, b, g in spec.get("convoys", ())
                   if a in spec["paths"] and b in spec["paths"]]
        radius = spec["radius"] if not isinstance(spec["radius"], dict) else \
            {r: spec["radius"][r] for r in spec["paths"]}
        c = cpad.build(spec["paths"], radius, follow=spec["follow"],
                       margin=spec["margin"], stopping_distance=spec["stopping"],
                       convoys=convoys, plan_order=spec.get("plan_order", False))
        return c if c.feasible else None
    if f == "timed":
        tp = cpad.from_timed_paths(spec["plans"], spec["radius"], margin=spec["margin"],
                                   stopping_distance=spec["stopping"], trail=spec["trail"])
        return tp.coordination if tp.ok and tp.coordination.feasible else None
    if f == "tamper":
        base = make_base(BASE_SPECS[spec["base"]]).to_dict()
        d = tamper(base, spec["op"], spec["seed"])
        c = cpad.Coordination.from_dict(json.loads(json.dumps(d)))
        return c if c.feasible else None
    if f == "fleet":
        from cpad.planning import FreeSpace
        space = FreeSpace(spec["bounds"], spec["obstacles"])
        fp = cpad.plan_fleet(space, spec["starts"], spec["goals"], spec["radius"],
                             paths=spec["paths"] or None, time_limit=3.0, seed=0)
        c = fp.coordination
        return c if bool(fp) and c is not None and c.feasible else None
    if f == "runtime":
        return produce(spec["build"])
    raise ValueError(f)


def run_once(c, spec: dict, seed: int):
    rng = np.random.default_rng(seed)
    # run-time changes: the vehicles keep the stopping distance the coordination claims (a
    # new path's hold points are not known in advance); elsewhere up to 1.8 x nominal speed
    fast = 1.4 if spec["family"] == "runtime" else 1.8
    ex = Executor(c, seed=seed, speed_range=(float(rng.uniform(0.3, 1.0)), float(rng.uniform(1.0, fast))),
                  start_delay=float(rng.uniform(0, 6)), pause_rate=float(rng.uniform(0, 0.1)),
                  pause_duration=(0.5, 4.0), deadlock_timeout=25.0, dt=0.1)
    if spec["family"] == "runtime":
        _schedule_change(ex, spec["change"])
        # the bound is the old paths'; a new path may be longer (10 m / 0.3 m/s, and more)
        return ex.run(t_max=ex.bound() * 1.5 + 200.0)
    return ex.run()


OBSTACLE_STAYS = 6.0  # [s] a moving obstacle added at run time is removed after this


def _schedule_change(ex: Executor, ch: dict) -> None:
    """From time ch['t'] on, the change on the running arbiter: the obstacle added (and
    removed OBSTACLE_STAYS s later), and the new path (from where the robot stands, at the
    first step it stands outside every region it holds) handed to its controller. A refused
    change leaves the run going on unchanged (counted in ex.refused_changes)."""
    arb = ex.arbiter
    update = arb.update
    r = ch["robot"]
    state = {"obstacle": ch["kind"] == "replace", "path": ch["kind"] == "obstacle",
             "gone": False}
    ex.refused_changes = []

    def wrapped(t, *a, **kw):
        if t >= ch["t"]:
            try:
                if not state["obstacle"]:
                    state["obstacle"] = True
                    arb.add_obstacles({"o": cpad.ObstaclePath(ch["obstacle"],
                                                               ch["obstacle_radius"])})
                elif not state["gone"] and t >= ch["t"] + OBSTACLE_STAYS \
                        and "o" in arb.coord.obstacles:   # it walks away
                    state["gone"] = True
                    arb.remove_obstacles(["o"])
            except cpad.Error as e:
                ex.refused_changes.append(str(e))
            free = not any(arb.inside(r, rid) for rid in arb.state(r).owned)
            if not state["path"] and free and r in ex.controllers:
                state["path"] = True
                pose = ex.vehicles[r].pose().as_array()[:2]
                ex.controllers[r].replan([[float(pose[0]), float(pose[1])], *ch["via"],
                                          ch["goal"]])
        out = update(t, *a, **kw)
        return out

    arb.update = wrapped


def run_case(spec: dict, timeout: float) -> dict:
    """{'outcome': ..., 'detail': ..., 'margin_violation': bool}."""
    signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        try:
            c = produce(spec)
        except cpad.Error as e:
            if not str(e).strip():
                return {"outcome": "traceback", "detail": f"{type(e).__name__} with no message"}
            return {"outcome": "refused_cleanly", "detail": f"{type(e).__name__}: {str(e)[:160]}"}
        if c is None:
            return {"outcome": "refused_cleanly", "detail": "not feasible"}
        worst, margin_bad, details = "accepted_safe", False, []
        for k in range(2):
            if k:   # a fresh one: a run-time change alters the coordination in place
                c = produce(spec)
            res = run_once(c, spec, 1000 * k + 17)
            if res.collisions:
                ct = res.contacts[0]
                worst = "accepted_collided"
                details.append(f"run {k}: contact {ct.a}-{ct.b} at t={ct.t:.1f} s, min "
                               f"clearance {res.min_clearance:.3f} m")
                break
            if res.deadlock or not res.all_arrived:
                worst = "accepted_deadlocked"
                details.append(f"run {k}: deadlock={res.deadlock}, arrived={res.arrived}")
            if res.min_clearance < c.margin - 1e-6:
                margin_bad = True
        return {"outcome": worst, "detail": "; ".join(details), "margin_violation": margin_bad}
    except Hang:
        return {"outcome": "hang", "detail": f"over {timeout:g} s"}
    except Exception as e:  # noqa: BLE001 - anything not cpad's is the failure we look for
        tb = traceback.format_exc().strip().splitlines()
        return {"outcome": "traceback", "detail": f"{type(e).__name__}: {str(e)[:160]} "
                                                  f"({tb[-3].strip() if len(tb) > 2 else ''})"}
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)


FAIL = {"accepted_collided", "accepted_deadlocked", "traceback", "hang"}


# ----------------------------------------------------------------------------------------------
# shrinking a failure: drop robots, then points, keeping the same outcome
# ----------------------------------------------------------------------------------------------

def _robot_maps(spec: dict) -> list[dict]:
    f = spec["family"]
    if f == "build" or f == "fleet":
        return [spec["paths"]]
    if f == "timed":
        return [spec["plans"]]
    if f == "runtime":
        return [spec["build"]["paths"]]
    return []


def shrink(spec: dict, outcome: str, timeout: float, budget: float) -> dict:
    t_end = time.monotonic() + budget
    best = copy.deepcopy(spec)

    def same(s):
        return time.monotonic() < t_end and run_case(s, timeout)["outcome"] == outcome

    changed = True
    while changed and time.monotonic() < t_end:
        changed = False
        for m in range(len(_robot_maps(best))):
            mp = _robot_maps(best)[m]
            for r in list(mp):
                if len(mp) <= 1 or (best["family"] == "runtime"
                                    and r == best["change"]["robot"]):
                    continue
                trial = copy.deepcopy(best)
                tm = _robot_maps(trial)[m]
                del tm[r]
                if trial["family"] == "fleet":
                    trial["starts"].pop(r, None)
                    trial["goals"].pop(r, None)
                if same(trial):
                    best, changed = trial, True
                    break
            mp = _robot_maps(best)[m]
            for r in list(mp):
                for k in range(len(mp[r]) - 1, -1, -1):
                    if len(_robot_maps(best)[m][r]) <= (1 if best["family"] == "timed" else 2):
                        break
                    trial = copy.deepcopy(best)
                    tm = _robot_maps(trial)[m]
                    if k >= len(tm[r]):
                        continue
                    del tm[r][k]
                    if same(trial):
                        best, changed = trial, True
    return best


# ----------------------------------------------------------------------------------------------

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=60.0, help="per case [s]")
    ap.add_argument("--family", choices=FAMILIES, action="append")
    ap.add_argument("--replay", help="one case spec as JSON")
    ap.add_argument("--shrink-budget", type=float, default=120.0, help="[s] per failure")
    ap.add_argument("--no-shrink", action="store_true")
    a = ap.parse_args(argv)
    if a.replay:
        spec = json.loads(a.replay)
        print(json.dumps({"spec": spec, **run_case(spec, a.timeout)}))
        return 0
    fams = a.family or list(FAMILIES)
    rng = np.random.default_rng(a.seed)
    counts = {o: 0 for o in OUTCOMES}
    per_family = {f: {o: 0 for o in OUTCOMES} for f in fams}
    margin_violations = 0
    failures = []
    t0 = time.monotonic()
    for n in range(a.cases):
        fam = fams[n % len(fams)]
        spec = GEN[fam](rng)
        res = run_case(spec, a.timeout)
        counts[res["outcome"]] += 1
        per_family[fam][res["outcome"]] += 1
        margin_violations += bool(res.get("margin_violation"))
        if res["outcome"] in FAIL:
            print(f"case {n} {fam}: {res['outcome']}: {res['detail']}\n  {json.dumps(spec)}",
                  file=sys.stderr, flush=True)
            small = spec if a.no_shrink or res["outcome"] == "hang" else \
                shrink(spec, res["outcome"], a.timeout, a.shrink_budget)
            failures.append({"case": n, "outcome": res["outcome"], "detail": res["detail"],
                             "reproduction": small})
    summary = {"cases": a.cases, "seed": a.seed, **counts,
               "margin_violations": margin_violations, "per_family": per_family,
               "wall_s": round(time.monotonic() - t0, 1),
               "note": "wall time distorted by machine load; counts are seeded",
               "failures": failures}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
