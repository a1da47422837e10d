"""``cpad replay RUN.mcap``: print a recorded run's summary and draw it again."""

from __future__ import annotations

import argparse
import sys

from .options import input_file
from .output import add_picture_options, print_summary, wants_pictures, write_pictures

HELP = "re-render a recorded run"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("replay", help=HELP, description=HELP)
    p.add_argument("recording", type=input_file(), help="an MCAP log of 'cpad run --record'")
    add_picture_options(p)
    p.add_argument("--summary", action="store_true", help="print the outcome (the default "
                   "without pictures)")
    from ..live.options import add_live_options

    add_live_options(p, foxglove=False)
    return p


def run(args: argparse.Namespace) -> int:
    from ..recording import read_recording

    rec = read_recording(args.recording, scans=False)
    if rec.truncated_at is not None:
        print(f"cpad replay: warning: {args.recording}: truncated at byte {rec.truncated_at} "
              f"(cut short: a crash or a full disk?); replaying the {len(rec.frames)} frames "
              "before the cut", file=sys.stderr)
    if not rec.frames:
        print(f"cpad replay: {args.recording}: no frames recorded", file=sys.stderr)
        return 2
    if args.summary or not (wants_pictures(args) or args.live is not None):
        if rec.summary:
            print_summary({**rec.summary, "problems": rec.summary.get("problems", [])})
        else:
            print(f"{args.recording}: {len(rec.frames)} frames, no summary (run interrupted?)")
    if wants_pictures(args):
        outcome = {**rec.summary, "events": rec.events} if rec.summary else None
        write_pictures(args, rec.frames, rec.static, rec.coordination, outcome)
    if args.live is not None:
        from ..live.server import live_options, serve_replay

        serve_replay(rec, name=args.recording.stem, **live_options(args))
    return 0
