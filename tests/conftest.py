"""Shared fixtures. Real data is read from ../shared/data beside the checkout (never copied)."""

from __future__ import annotations

import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _data_dir() -> pathlib.Path:
    env = os.environ.get("CPAD_DATA")
    return pathlib.Path(env) if env else ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> pathlib.Path:
    """The shared real-data folder; tests that need it skip with the reason when it is absent."""
    d = _data_dir()
    if not (d / "README.md").is_file():
        pytest.skip(f"real data not found at {d} (set CPAD_DATA to the shared/data folder)")
    return d
