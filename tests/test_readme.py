"""README.md's code stays true: its "Learning where people go" block runs as written."""

from __future__ import annotations

import pathlib
import re

import cpad

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def _block(title: str) -> str:
    text = README.read_text()
    section = text.split(f"## {title}", 1)[1].split("\n## ", 1)[0]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_learning_where_people_go_runs_and_flags_the_crossing():
    ns: dict = {"cpad": cpad}
    exec(compile(_block("Learning where people go"), "README.md", "exec"), ns)
    report, coord = ns["report"], ns["coord"]
    assert len(report.stretches) == 1
    assert report.stretches[0].interval.lo < 5.0 < report.stretches[0].interval.hi
    assert any(c.kind is cpad.CheckpointKind.OBSTACLE for c in coord.checkpoints)
