"""Checked option types and progress bars shared by the subcommands.

Each type is an argparse ``type=`` callable: a bad value becomes argparse's one-line error
naming the option and the value (``argument --seeds: must be an integer >= 1, got '0'``) and
exit code 2, before any work starts. Files are checked where the command line names them: an
input must be a readable file (text inputs: UTF-8), an output's folder must exist, so a run is
never lost to a typo in the name of the file it would have been written to.
"""

from __future__ import annotations

import argparse
import codecs
import math
import pathlib
from typing import Callable

__all__ = ["integer", "seed_option", "number", "input_file", "output_file", "picture_file", "progress", "ticker"]


def integer(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """An integer option within [lo, hi]."""
    rng = " and ".join(filter(None, [None if lo is None else f">= {lo}",
                                     None if hi is None else f"<= {hi}"]))

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be an integer{' ' + rng if rng else ''}, got {text!r}") from None
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be an integer {rng}, got {text!r}")
        return v

    parse.__name__ = "integer"  # argparse names the type in some messages
    return parse


def seed_option(text: str) -> int:
    """The one seed option of every subcommand (``cpad run``, ``sweep``, ``fleet``, ``node``):
    an integer in [0, cpad.limits.MAX_SEED]."""
    from cpad.limits import MAX_SEED

    return integer(0, MAX_SEED)(text)


def number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
           hi_open: bool = False) -> Callable[[str], float]:
    """A finite number option within [lo, hi] (``lo_open``/``hi_open``: the end excluded)."""
    rng = " and ".join(filter(None, [
        None if lo is None else f"{'>' if lo_open else '>='} {lo:g}",
        None if hi is None else f"{'<' if hi_open else '<='} {hi:g}"]))
    want = f"a finite number{' ' + rng if rng else ''}"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}") from None
        if (not math.isfinite(v) or (lo is not None and (v < lo or (lo_open and v == lo)))
                or (hi is not None and (v > hi or (hi_open and v == hi)))):
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}")
        return v

    parse.__name__ = "number"
    return parse


def _check_utf8(p: pathlib.Path) -> None:
    dec = codecs.getincrementaldecoder("utf-8")()
    offset = 0
    with p.open("rb") as f:
        while chunk := f.read(1 << 20):
            try:
                dec.decode(chunk)
            except UnicodeDecodeError as e:
                raise argparse.ArgumentTypeError(
                    f"{p}: not UTF-8 text (byte {offset + e.start})") from None
            offset += len(chunk)
        try:
            dec.decode(b"", final=True)
        except UnicodeDecodeError:
            raise argparse.ArgumentTypeError(f"{p}: not UTF-8 text (truncated at the end)") from None


def input_file(*, text: bool = False, binary_suffixes: tuple[str, ...] = ()) -> Callable[[str], pathlib.Path]:
    """A file to read: it exists, is a regular file and opens; ``text``: it is UTF-8 (except
    names ending in one of ``binary_suffixes``, e.g. ``.mcap``)."""

    def parse(name: str) -> pathlib.Path:
        p = pathlib.Path(name)
        if not p.exists():
            raise argparse.ArgumentTypeError(f"{name}: no such file")
        if not p.is_file():
            raise argparse.ArgumentTypeError(f"{name}: not a file")
        try:
            with p.open("rb"):
                pass
        except OSError as e:
            raise argparse.ArgumentTypeError(f"{name}: cannot be read ({e.strerror})") from None
        if text and p.suffix.lower() not in binary_suffixes:
            _check_utf8(p)
        return p

    parse.__name__ = "file"
    return parse


def output_file(name: str) -> pathlib.Path:
    """A file to write: its folder exists and it is not a folder itself."""
    p = pathlib.Path(name)
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{name}: is a folder, not a file")
    if not p.parent.is_dir():
        raise argparse.ArgumentTypeError(f"{name}: folder {str(p.parent)!r} does not exist")
    return p


#: what matplotlib's savefig writes, by file suffix (a picture option is checked before the run)
PICTURE_SUFFIXES = (".png", ".pdf", ".svg", ".svgz", ".jpg", ".jpeg", ".tif", ".tiff", ".webp",
                    ".eps", ".ps")


def picture_file(name: str) -> pathlib.Path:
    """A picture to write (``--png``): an :func:`output_file` whose suffix matplotlib writes,
    so that a run is not lost to a name it cannot save at the end."""
    p = output_file(name)
    if p.suffix.lower() not in PICTURE_SUFFIXES:
        raise argparse.ArgumentTypeError(f"{name}: unknown picture type {p.suffix or '(none)'!r} "
                                         f"(one of {', '.join(PICTURE_SUFFIXES)})")
    return p


def progress(args: argparse.Namespace, *, total: float | None, desc: str, unit: str = "it",
             **kw):
    """:func:`sim2d.progress.bar` for a subcommand: off with its ``--quiet`` too."""
    from ..progress import bar

    return bar(total=total, desc=desc, unit=unit, quiet=bool(getattr(args, "quiet", False)), **kw)


def ticker(bar) -> Callable[[float, float], None]:
    """``bar`` as the library's ``progress(done, total)`` callback (pictures drawn, simulated
    seconds run, ...)."""

    def tick(done: float, total: float) -> None:
        if bar.total != total:
            bar.total = total
        bar.update(done - bar.n)

    return tick
