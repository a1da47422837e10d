"""Reading the numeric text tables of the pedestrian datasets (:mod:`motion_structure.datasets`):
the whole file as UTF-8 within the size limit, then rows of whitespace-separated numbers, by
numpy's C parser where the table is plain and line by line otherwise (so a bad line is named),
and :class:`DataFormatError`, which names the file and the line."""

from __future__ import annotations

import math
import pathlib

import numpy as np

from cpad.errors import InputError

__all__ = ["DataFormatError", "read_text", "read_rows", "row_numbers", "fast_rows", "slow_rows"]


class DataFormatError(InputError):
    """A data file does not have the expected format; the message names file and line."""

    def __init__(self, path: str | pathlib.Path, line: int | None, message: str):
        where = f"{path}:{line}" if line is not None else str(path)
        super().__init__(f"{where}: {message}")
        self.path, self.line = str(path), line


def read_text(path: pathlib.Path, what: str = "") -> str:
    """The whole file as text: UTF-8, within the size limit, else DataFormatError naming the
    file (and, for a bad byte, its line); ``what`` opens each message ("homography file: ")."""
    from cpad._files import read_bytes

    data = read_bytes(path, "MAX_DATA_FILE_BYTES", what.rstrip(": ") or "data file",
                      error=lambda m: DataFormatError(path, None, m.split(": ", 1)[-1]))
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        col = e.start - data.rfind(b"\n", 0, e.start)
        raise DataFormatError(path, line, f"{what}not UTF-8 text (byte 0x{data[e.start]:02x} at "
                                          f"column {col})") from None


def row_numbers(path: pathlib.Path, n: int, parts: list[str], ncols: int, what: str,
             prefix: str = "") -> list[float]:
    """Line ``n``'s ``ncols`` fields as finite floats, or DataFormatError naming file and line."""
    s = " ".join(parts)[:60]
    if len(parts) != ncols:
        raise DataFormatError(path, n, f"{prefix}expected {ncols} columns ({what}), got "
                                       f"{len(parts)}: {s!r}")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise DataFormatError(path, n, f"{prefix}not a number in {s!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise DataFormatError(path, n, f"{prefix}non-finite value in {s!r}")
    return vals


def read_rows(path: pathlib.Path, ncols: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    """The numeric rows of a whitespace-separated file (``#`` and ``%`` lines are comments),
    and the line number of each row. Columns 0 and 1 are a frame number and an integer id
    (unique together); columns ``coords`` are checked against MAX_COORD by the caller."""
    text = read_text(path)
    fast = fast_rows(text, ncols)
    if fast is not None:
        a, ln = fast
    else:
        a, ln = slow_rows(path, text, ncols, what)
    order = np.lexsort((a[:, 1], a[:, 0]))
    same = np.flatnonzero((np.diff(a[order, 0]) == 0) & (np.diff(a[order, 1]) == 0))
    if len(same):
        first, second = sorted(ln[order[same[0]:same[0] + 2]])
        raise DataFormatError(path, int(second), f"id {a[order[same[0]], 1]:.0f} appears twice "
                                                 f"at frame {a[order[same[0]], 0]:g} (first on "
                                                 f"line {first})")
    return a, ln


def fast_rows(text: str, ncols: int) -> tuple[np.ndarray, np.ndarray] | None:
    """numpy's C parser on a plain table (no comment characters, no blank lines, ``ncols``
    finite numbers a line, integer ids): a million rows in 5 s and 116 MB more, against 28 s
    and over 270 MB line by line (on the 2-core test machine, loaded). None whenever the file
    is anything else, so :func:`slow_rows` reads it and names the line that is wrong."""
    import io
    import warnings

    if not text or "#" in text or "%" in text or other_breaks(text):
        return None
    n_lines = text.count("\n") + (not text.endswith("\n"))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            a = np.loadtxt(io.StringIO(text), dtype=float, ndmin=2)
    except (ValueError, OverflowError):
        return None
    if a.shape != (n_lines, ncols) or not np.isfinite(a).all():
        return None                                   # a blank or bad line: read it slowly
    ids = a[:, 1]
    if (ids != np.floor(ids)).any() or (np.abs(ids) > 2 ** 53).any():
        return None
    return a, np.arange(1, n_lines + 1)


def other_breaks(text: str) -> bool:
    """Whether ``text`` has line breaks other than \\n and \\r\\n (str.splitlines counts them
    too, so the fast path's line numbers would differ from the slow path's)."""
    if "\r" in text and text.count("\r") != text.count("\r\n"):
        return True
    return any(c in text for c in "\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029")


def slow_rows(path: pathlib.Path, text: str, ncols: int,
               what: str) -> tuple[np.ndarray, np.ndarray]:
    """Line by line, with ``#`` and ``%`` comment lines and blank lines; the first bad line
    raises DataFormatError naming it."""
    rows, lines = [], []
    for n, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith(("#", "%")):
            continue
        parts = s.split()
        vals = row_numbers(path, n, parts, ncols, what)
        if vals[1] != int(vals[1]) or abs(vals[1]) > 2 ** 53:
            raise DataFormatError(path, n, f"{what.split()[1]} (the id) must be an integer, got "
                                           f"{parts[1]!r}")
        rows.append(vals)
        lines.append(n)
    if not rows:
        raise DataFormatError(path, None, "no data rows")
    return np.array(rows), np.array(lines)
