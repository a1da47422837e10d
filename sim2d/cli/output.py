"""What the run-like subcommands print and write: the outcome table, JSON and pictures."""

from __future__ import annotations

import argparse
import json
import pathlib
from typing import Any, Mapping

__all__ = ["print_summary", "write_json", "add_picture_options", "wants_pictures", "write_pictures"]


def print_summary(res: Mapping[str, Any], wall: float | None = None) -> None:
    """The outcome (``Outcome.to_dict()``) as a table, one robot a row."""
    print(f"scenario {res['scenario']}  seed {res['seed']}  sim time {res['sim_time']:.1f} s"
          + (f"  ({res['sim_time'] / wall:.0f}x real time)" if wall else ""))
    print(f"  {'robot':<10} {'arrived':>8} {'arrival [s]':>12} {'waiting [s]':>12} "
          f"{'held':>5} {'replans':>8}")
    for rid, r in res["robots"].items():
        at = "-" if r["arrival_time"] is None else f"{r['arrival_time']:.1f}"
        print(f"  {rid:<10} {('yes' if r['arrived'] else 'NO'):>8} {at:>12} "
              f"{r['waiting_time']:>12.1f} {r['checkpoints_held']:>5} {r['replans']:>8}")
    print(f"  collisions: {res['collisions']}   deadlock: {'YES' if res['deadlock'] else 'no'}")
    tasks = res.get("tasks")
    if tasks:
        print(f"  tasks: {tasks['finished']} finished of {tasks['released']} released, "
              f"{tasks['refused']} refused, {tasks['throughput_per_hour']:.1f} per hour")
        for t in tasks["tasks"]:
            if t["refused"]:
                print(f"  refused {t['id']}: {t['refused']}")
    for p in res.get("problems", []):
        if p.get("blocking"):
            print(f"  problem: {p['message']}")


def write_json(path: pathlib.Path, doc: Any) -> None:
    pathlib.Path(path).write_text(json.dumps(doc, indent=1))
    print(f"  wrote {path}")


def add_picture_options(p: argparse.ArgumentParser) -> None:
    from .options import number, output_file, picture_file

    p.add_argument("--png", type=picture_file, help="draw the run: driven traces, where robots "
                   "held and why, swaps, contacts")
    p.add_argument("--gif", type=output_file, help="an animation (pillow)")
    p.add_argument("--mp4", type=output_file, help="a video (imageio-ffmpeg)")
    p.add_argument("--speed", type=number(0.01, 1000.0), default=2.0,
                   help="playback speed of the GIF/MP4 (default 2)")


def wants_pictures(args: argparse.Namespace) -> bool:
    return bool(args.png or args.gif or args.mp4)


def write_pictures(args: argparse.Namespace, frames, static, coord: Mapping[str, Any],
                   outcome: Mapping[str, Any] | None = None, *, title: str | None = None) -> None:
    """``--png`` (the run's history: traces, holds, swaps, when ``outcome`` is known; else the
    last frame), ``--gif`` and ``--mp4`` (every kept frame, with a progress bar)."""
    from .. import render
    from .options import progress, ticker

    if args.png:
        if outcome is not None:
            from ..pictures import run_png

            run_png(args.png, frames, static, coord, outcome, title=title)
        else:
            render.render_png(args.png, frames[-1], static, coord, title=title)
        print(f"  wrote {args.png}")
    for kind, write, fps in (("gif", render.render_gif, 10), ("mp4", render.render_mp4, 20)):
        out = getattr(args, kind)
        if out:
            with progress(args, total=None, desc=f"{kind} frames", unit="frame") as bar:
                write(out, frames, static, coord, fps=fps, speed=args.speed, progress=ticker(bar))
            print(f"  wrote {out}")
