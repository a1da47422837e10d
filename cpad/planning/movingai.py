"""MovingAI benchmark files (Sturtevant 2012; Stern et al. 2019): octile maps and scenarios.

Formats (https://movingai.com/benchmarks/formats.html):

* map: ``type octile``, ``height H``, ``width W``, ``map``, then H rows of W characters;
  ``.`` and ``G`` are passable, ``@ O T`` blocked (``S`` swamp and ``W`` water are passable
  only for some units in the original benchmark; here they count as blocked, as in the MAPF
  benchmark of Stern et al. 2019);
* scenario: ``version 1``, then one agent a line, tab-separated: ``bucket map width height
  start_x start_y goal_x goal_y optimal_length`` (x = column, y = row, 0-based). The first k
  lines form the k-agent instance. ``optimal_length`` is the octile (8-connected) length.

Grid to metres (as :class:`cpad.planning.CellMap` reads a :class:`GridMap`): one cell is 1 m;
the centre of cell (x, y) is the point (x + 0.5, y + 0.5) [m].

Every malformed file raises :class:`MapfFormatError` (an :class:`cpad.InputError`) naming the
file, the line and the value.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

import numpy as np

from .. import limits
from .._files import read_bytes
from ..errors import InputError

__all__ = ["MapfFormatError", "GridMap", "ScenarioAgent", "load_map", "load_scenario",
           "instance"]

Cell = tuple[int, int]  # (x, y) = (column, row)

_FREE = frozenset(".G")
_BLOCKED = frozenset("@OTSW")
# Neighbour order for deterministic tie-breaking: east, south, west, north (x right, y down).
_MOVES: tuple[Cell, ...] = ((1, 0), (0, 1), (-1, 0), (0, -1))


class MapfFormatError(InputError):
    """A MovingAI map or scenario file that does not follow the format."""


@dataclass(frozen=True)
class GridMap:
    """An occupancy grid read from a MovingAI ``.map`` file.

    ``free[y, x]`` is True where the cell at column ``x``, row ``y`` is passable (read-only).
    """

    name: str
    free: np.ndarray

    @property
    def height(self) -> int:
        return int(self.free.shape[0])

    @property
    def width(self) -> int:
        return int(self.free.shape[1])

    def is_free(self, cell: Cell) -> bool:
        x, y = cell
        return 0 <= x < self.width and 0 <= y < self.height and bool(self.free[y, x])

    def neighbours(self, cell: Cell) -> list[Cell]:
        """Free 4-connected neighbours of ``cell``, in the fixed order east, south, west, north."""
        x, y = cell
        return [(x + dx, y + dy) for dx, dy in _MOVES if self.is_free((x + dx, y + dy))]


@dataclass(frozen=True)
class ScenarioAgent:
    """One line of a ``.scen`` file."""

    bucket: int
    map_name: str
    width: int
    height: int
    start: Cell
    goal: Cell
    optimal_length: float  # [cells] octile length given by the file
    line: int              # 1-based line number in the file


def _lines(path: pathlib.Path, what: str) -> list[str]:
    """The file's lines: UTF-8 text within ``cpad.limits.MAX_DATA_FILE_BYTES``, read by cpad's
    bounded reader, else a MapfFormatError naming the file (and the line of a binary byte)."""
    raw = read_bytes(path, "MAX_DATA_FILE_BYTES", what, error=MapfFormatError)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise MapfFormatError(f"{path}: line {line}: not a text {what} (byte "
                              f"{raw[e.start]:#04x} at offset {e.start})") from None
    if "\x00" in text:
        line = text.count("\n", 0, text.index("\x00")) + 1
        raise MapfFormatError(f"{path}: line {line}: not a text {what} (a NUL byte)")
    return text.splitlines()


def _header(lines: list[str], k: int, key: str, path: pathlib.Path) -> str:
    if k >= len(lines):
        raise MapfFormatError(f"{path}: line {k + 1}: expected '{key} ...', file ends")
    parts = lines[k].split()
    if not parts or parts[0].lower() != key:
        raise MapfFormatError(f"{path}: line {k + 1}: expected '{key} ...', got {lines[k]!r}")
    return parts[1] if len(parts) > 1 else ""


def _positive_int(text: str, path: pathlib.Path, line: int, field: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise MapfFormatError(f"{path}: line {line}: {field} must be an integer, "
                              f"got {text!r}") from None
    if v <= 0:
        raise MapfFormatError(f"{path}: line {line}: {field} must be positive, got {v}")
    return v


def load_map(path: str | pathlib.Path) -> GridMap:
    """Read a MovingAI octile map.

    Raises
    ------
    MapfFormatError
        On a missing or wrong header, a row of the wrong width, too few rows, or an unknown
        terrain character (the message names the file, line and column).
    """
    path = pathlib.Path(path)
    lines = _lines(path, "map file")
    kind = _header(lines, 0, "type", path)
    if kind != "octile":
        raise MapfFormatError(f"{path}: line 1: map type must be 'octile', got {kind!r}")
    h = _positive_int(_header(lines, 1, "height", path), path, 2, "height")
    w = _positive_int(_header(lines, 2, "width", path), path, 3, "width")
    _header(lines, 3, "map", path)
    if h * w > limits.MAX_GRID_CELLS:   # before the grid is allocated
        raise MapfFormatError(f"{path}: line 3: a map of {w} x {h} cells is over the limit of "
                              f"{limits.MAX_GRID_CELLS} (cpad.limits.MAX_GRID_CELLS)")
    rows = lines[4:4 + h]
    if len(rows) < h:
        raise MapfFormatError(f"{path}: height {h} but only {len(rows)} map rows")
    free = np.zeros((h, w), dtype=bool)
    for y, row in enumerate(rows):
        if len(row) != w:
            raise MapfFormatError(f"{path}: line {y + 5}: map row has {len(row)} characters, "
                                  f"width is {w}")
        for x, ch in enumerate(row):
            if ch in _FREE:
                free[y, x] = True
            elif ch not in _BLOCKED:
                raise MapfFormatError(f"{path}: line {y + 5}, column {x + 1}: unknown terrain "
                                      f"character {ch!r}")
    extra = [ln for ln in lines[4 + h:] if ln.strip()]
    if extra:
        raise MapfFormatError(f"{path}: line {4 + h + 1}: text after the {h} map rows")
    free.setflags(write=False)
    return GridMap(path.stem, free)


def load_scenario(path: str | pathlib.Path) -> list[ScenarioAgent]:
    """Read a MovingAI ``.scen`` file (version 1): one :class:`ScenarioAgent` per line.

    Raises
    ------
    MapfFormatError
        On a missing ``version 1`` header, a line without 9 fields, or a field that is not a
        number (the message names the file, line and field).
    """
    path = pathlib.Path(path)
    lines = _lines(path, "scenario file")
    version = _header(lines, 0, "version", path)
    if version not in ("1", "1.0"):
        raise MapfFormatError(f"{path}: line 1: unsupported scenario version {version!r}")
    names = ("bucket", "map", "width", "height", "start_x", "start_y", "goal_x", "goal_y",
             "optimal_length")
    out = []
    for k, text in enumerate(lines[1:], start=2):
        if not text.strip():
            continue
        parts = text.split("\t") if "\t" in text else text.split()
        if len(parts) != 9:
            raise MapfFormatError(f"{path}: line {k}: expected 9 fields ({' '.join(names)}), "
                                  f"got {len(parts)}")
        vals: list[int] = []
        for name, p in zip(names, parts):
            if name in ("map", "optimal_length"):
                continue
            try:
                vals.append(int(p))
            except ValueError:
                raise MapfFormatError(f"{path}: line {k}: {name} must be an integer, "
                                      f"got {p!r}") from None
        try:
            opt = float(parts[8])
        except ValueError:
            raise MapfFormatError(f"{path}: line {k}: optimal_length must be a number, "
                                  f"got {parts[8]!r}") from None
        bucket, width, height, sx, sy, gx, gy = vals
        out.append(ScenarioAgent(bucket, parts[1].strip(), width, height, (sx, sy), (gx, gy),
                                 opt, k))
    if not out:
        raise MapfFormatError(f"{path}: no agents")
    return out


def instance(grid: GridMap, agents: list[ScenarioAgent], k: int, *,
             source: str = "scenario") -> list[ScenarioAgent]:
    """The k-agent instance: the first ``k`` agents, checked against ``grid``.

    Raises
    ------
    InputError
        If there are fewer than ``k`` agents, a line's map size differs from the grid's, a start
        or goal is blocked or off the map, or two agents share a start or a goal.
    """
    if not 1 <= k <= len(agents):
        raise InputError(f"{source}: asked for {k} agents, it has {len(agents)}")
    chosen = agents[:k]
    starts: dict[Cell, int] = {}
    goals: dict[Cell, int] = {}
    for a in chosen:
        if (a.width, a.height) != (grid.width, grid.height):
            raise InputError(f"{source}: line {a.line}: map size {a.width}x{a.height} differs "
                             f"from {grid.name}'s {grid.width}x{grid.height}")
        for what, cell, seen in (("start", a.start, starts), ("goal", a.goal, goals)):
            if not grid.is_free(cell):
                raise InputError(f"{source}: line {a.line}: {what} {cell} is blocked or off "
                                 f"map {grid.name}")
            if cell in seen:
                raise InputError(f"{source}: line {a.line}: {what} {cell} is also the {what} "
                                 f"of line {seen[cell]}")
            seen[cell] = a.line
    return chosen
