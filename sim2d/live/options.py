"""The command-line options of the live view (``--live PORT`` and its companions), shared by
``cpad run``, ``cpad replay`` and ``cpad fleet``. Light: argparse only."""

from __future__ import annotations

import argparse
import math

__all__ = ["add_live_options", "wants_live"]


def _seconds(*, zero: bool):
    """A number > 0 (>= 0 with ``zero``), or ``inf``."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if math.isnan(v) or v < 0 or (v == 0 and not zero):
            raise argparse.ArgumentTypeError(
                f"must be a number {'>=' if zero else '>'} 0 or 'inf', got {text!r}")
        return v

    parse.__name__ = "number"
    return parse


def add_live_options(p: argparse.ArgumentParser, *, foxglove: bool = True,
                     factor: bool = True) -> None:
    from sim2d.cli.options import integer

    g = p.add_argument_group("live view (pip install 'cpad[live]')")
    g.add_argument("--live", type=integer(0, 65535), metavar="PORT",
                   help="serve a live web page and an HTTP API (OpenAPI at /openapi.json) on "
                        "this port (0: any free port)")
    g.add_argument("--live-host", default="127.0.0.1", metavar="HOST",
                   help="address to serve on (default 127.0.0.1; any other needs the token for "
                        "every request)")
    g.add_argument("--token-file", metavar="FILE",
                   help="the operator's token: read from FILE, or written there when FILE does "
                        "not exist (default: a new token, printed)")
    if foxglove:
        g.add_argument("--foxglove", type=integer(0, 65535), metavar="PORT",
                       help="serve the run on Foxglove's WebSocket protocol on this port")
    if factor:
        g.add_argument("--realtime-factor", type=_seconds(zero=False),
                       default=None, metavar="X",
                       help="sim seconds per wall second with --live or --foxglove (default 1; "
                            "inf: as fast as it goes)")
    g.add_argument("--live-linger", type=_seconds(zero=True), default=math.inf, metavar="S",
                   help="keep serving this many seconds after the end (default: until Ctrl-C)")


def wants_live(args: argparse.Namespace) -> bool:
    return getattr(args, "live", None) is not None or getattr(args, "foxglove", None) is not None
