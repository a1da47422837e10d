"""Where benchmarks find ../shared/data (or $CPAD_DATA)."""

from __future__ import annotations

import os
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def data_dir() -> pathlib.Path:
    env = os.environ.get("CPAD_DATA")
    d = pathlib.Path(env) if env else ROOT.parent / "shared" / "data"
    if not (d / "README.md").is_file():
        sys.exit(f"real data not found at {d} (set CPAD_DATA to the shared/data folder)")
    return d
