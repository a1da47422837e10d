"""JSON files for the package's saved objects."""

from __future__ import annotations

import json
import pathlib
from typing import Any


def read_json(path: str | pathlib.Path) -> dict[str, Any]:
    """The JSON object in ``path``; errors name the file (and line)."""
    path = pathlib.Path(path)
    try:
        d = json.loads(path.read_text())
    except OSError as e:
        raise ValueError(f"{path}: cannot read: {e.strerror or e}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: line {e.lineno}: not JSON: {e.msg}") from None
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(d).__name__}")
    return d


def write_json(path: str | pathlib.Path, d: dict[str, Any]) -> None:
    pathlib.Path(path).write_text(json.dumps(d))
