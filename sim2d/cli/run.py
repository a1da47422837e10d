"""``cpad run SCENARIO``: run a scenario in the simulator, print and write its outcome.

Robots given as a start and a goal (and every robot under ``[planning] repair = true``) are
planned first (``cpad.planning.plan_fleet``); what it planned and changed is printed and is the
outcome's ``"planning"`` part. Exit code 0 when every robot arrived without a collision or a
deadlock, 1 otherwise, 2 when the planner could not coordinate the robots (one line naming the
robots and places).
"""

from __future__ import annotations

import argparse

from ..live.options import wants_live
from .options import input_file, output_file, progress, seed_option, ticker
from .output import add_picture_options, print_summary, wants_pictures, write_json, write_pictures

HELP = "run a scenario in the simulator"
POLICIES = ("cpad", "fixed", "none")


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("run", help=HELP, description=HELP)
    p.add_argument("scenario", type=input_file(text=True), help="scenario TOML")
    p.add_argument("--seed", type=seed_option, help="world seed (default: the file's)")
    p.add_argument("--policy", choices=POLICIES, help="coordination policy (default: the file's)")
    p.add_argument("--record", type=output_file, help="write an MCAP log (opens in Foxglove)")
    p.add_argument("--json", type=output_file, help="write the outcome as JSON")
    add_picture_options(p)
    p.add_argument("--motion-structure", dest="motion_structure", action="store_true",
                   default=None, help="learn virtual paths and replan (scenario's [motion_structure])")
    p.add_argument("--no-motion-structure", dest="motion_structure", action="store_false")
    from ..live.options import add_live_options

    add_live_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    from ..runner import run_scenario
    from ..scenario import load_scenario

    scn = load_scenario(args.scenario)
    pics = wants_pictures(args)
    keep = (0.1 if (args.gif or args.mp4) else 0.25) if pics else None
    total = scn.dispatch.get("horizon", 600.0) if scn.lifelong else scn.duration
    kw = {"seed": args.seed, "policy": args.policy, "keep_frames": keep}
    if scn.lifelong:   # [dispatch]: tasks to the horizon (sim2d.lifelong)
        if args.record or args.motion_structure:
            print("  --record and --motion-structure are not available for a lifelong "
                  "run ([dispatch]) yet")
            return 2
    else:
        kw.update(record=args.record, motion_structure=args.motion_structure)
    with progress(args, total=total, desc=scn.name, unit="s",
                  bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s sim [{elapsed}<{remaining}]") as bar:
        kw["progress"] = ticker(bar)
        if wants_live(args):   # the operator's window (sim2d.live), lifelong runs included
            from ..live.server import live_options, serve_run

            out = serve_run(scn, **live_options(args), **kw)
        elif scn.lifelong:
            from ..lifelong import run_lifelong

            out = run_lifelong(scn, **kw)
        else:
            out = run_scenario(scn, **kw)
    res = out.outcome.to_dict()
    if not args.quiet:
        for line in out.plan.report() if out.plan is not None else ():
            print(line)
        print_summary(res, out.wall_time)
    if args.record:
        from ..recording import layout_path

        lp = layout_path(args.record)
        print(f"  recorded {args.record}" + (f" (Foxglove layout {lp})" if lp.exists() else ""))
    if args.json:
        write_json(args.json, res)
    if pics:
        cd = out.coordination.to_dict()
        cd["paths"] = {r: p.to_list() for r, p in out.coordination.paths.items()}
        write_pictures(args, out.frames, out.static, cd, res)
    o = out.outcome
    return 0 if o.all_arrived and o.collisions == 0 and not o.deadlock else 1
