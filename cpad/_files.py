"""One bounded reader for every file a user names (scenario, document, map, DBC, password, ...).

:func:`read_bytes` opens the file without blocking (``O_NONBLOCK``: a FIFO without a writer
does not hang the open), refuses a directory or a device (``/dev/zero``, ``/dev/random``: they
have no end), refuses a regular file whose size is over the limit before reading it, and reads
at most ``limit + 1`` bytes of anything else (a pipe, a ``/proc`` file that reports size 0), so
memory stays bounded whatever the path names. A pipe that stays silent for
:data:`cpad.limits.MAX_PIPE_WAIT` seconds is refused rather than waited on forever. Errors are
``error(message)`` (an :class:`~cpad.InputError` unless the caller names its own class) and
the message names the file and what it was meant to be.
"""

from __future__ import annotations

import os
import select
import stat
import time
from typing import Callable

from . import limits
from .errors import InputError

__all__ = ["read_bytes", "read_text", "check_readable"]

_KINDS = ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a directory"))


def _kind(mode: int) -> str | None:
    """What a non-readable file is ('a character device', ...), or None for a file or a pipe."""
    for test, name in _KINDS:
        if test(mode):
            return name
    return None


def check_readable(path: str | os.PathLike, what: str = "file", *,
                   error: Callable[[str], Exception] = InputError) -> None:
    """Refuse a path that is missing, a directory or a device, for readers that must stream a
    file themselves (a video, a recording); :func:`read_bytes` does this and more."""
    name = os.fspath(path)
    try:
        st = os.stat(name)
    except FileNotFoundError:
        raise error(f"{name}: cannot read {what}: no such file") from None
    except OSError as e:
        raise error(f"{name}: cannot read {what}: {e.strerror or e}") from None
    kind = _kind(st.st_mode)
    if kind is not None or stat.S_ISFIFO(st.st_mode):
        raise error(f"{name}: cannot read {what}: is {kind or 'a pipe'}, not a regular file")


def read_bytes(path: str | os.PathLike, limit: int | str, what: str = "file", *,
               error: Callable[[str], Exception] = InputError,
               wait: float | None = None) -> bytes:
    """The bytes of ``path``, at most ``limit`` of them, or ``error(message)`` naming the file.
    ``limit`` is a number of bytes or the name of one in :mod:`cpad.limits` (looked up at the
    call, and named in the message).

    >>> read_bytes("/dev/zero", 10, "map file")
    Traceback (most recent call last):
    ...
    cpad.errors.InputError: /dev/zero: cannot read map file: is a character device, not a regular file
    """
    name = os.fspath(path)
    where = "cpad.limits"
    if isinstance(limit, str):
        where, limit = f"cpad.limits.{limit}", int(getattr(limits, limit))
    wait = limits.MAX_PIPE_WAIT if wait is None else wait
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(name, flags)
    except FileNotFoundError:
        raise error(f"{name}: cannot read {what}: no such file") from None
    except IsADirectoryError:
        raise error(f"{name}: cannot read {what}: is a directory") from None
    except OSError as e:
        raise error(f"{name}: cannot read {what}: {e.strerror or e}") from None
    try:
        st = os.fstat(fd)
        kind = _kind(st.st_mode)
        if kind is not None:
            raise error(f"{name}: cannot read {what}: is {kind}, not a regular file")
        if stat.S_ISREG(st.st_mode) and st.st_size > limit:
            raise error(f"{name}: {st.st_size} bytes is over the limit of {limit} ({where})")
        chunks: list[bytes] = []
        total = 0
        deadline = time.monotonic() + wait
        while True:
            try:
                b = os.read(fd, min(1 << 20, limit + 1 - total))
            except BlockingIOError:   # a pipe whose writer has not written yet
                left = deadline - time.monotonic()
                if left <= 0:
                    raise error(f"{name}: no data from the pipe for {wait:g} s "
                                "(cpad.limits.MAX_PIPE_WAIT)") from None
                select.select([fd], [], [], left)
                continue
            except OSError as e:
                raise error(f"{name}: cannot read {what}: {e.strerror or e}") from None
            if not b:
                return b"".join(chunks)
            total += len(b)
            if total > limit:
                raise error(f"{name}: more than {limit} bytes is over the limit of {limit} "
                            f"({where})")
            chunks.append(b)
            deadline = time.monotonic() + wait
    finally:
        os.close(fd)


def read_text(path: str | os.PathLike, limit: int | str, what: str = "file", *,
              error: Callable[[str], Exception] = InputError) -> str:
    """:func:`read_bytes` decoded as UTF-8 (a byte-order mark dropped), or ``error`` naming
    the line and offset of the first byte that is not UTF-8."""
    raw = read_bytes(path, limit, what, error=error)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise error(f"{os.fspath(path)}:{line}: not UTF-8 text (byte "
                    f"{raw[e.start]:#04x} at offset {e.start})") from None
