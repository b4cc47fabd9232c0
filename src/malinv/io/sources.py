"""Opening an input: a regular file, or standard input (``-``), never more than a limit.

A path is opened without blocking (``O_NONBLOCK``: a FIFO with no writer would hang an
ordinary ``open``) and checked on the open descriptor, so that what is checked is
what is read: a folder, a FIFO, a device or a socket is refused in one line naming
it, and so is a file over the size limit. Reading stops at the limit too (a file
that grows while it is read). ``-`` and ``/dev/stdin`` read standard input, under
the same limit.
"""

from __future__ import annotations

import io
import os
import stat
import sys
from pathlib import Path
from typing import BinaryIO

from ..errors import InputError

STDIN_NAMES = ("-", "/dev/stdin", "/dev/fd/0", "/proc/self/fd/0")
STDIN_SOURCE = "<stdin>"


def is_stdin(path: str | Path) -> bool:
    """Whether ``path`` names standard input (``-``, ``/dev/stdin``)."""
    return isinstance(path, str | Path) and os.fspath(path) in STDIN_NAMES


def source_name(path: str | Path) -> str:
    """The name errors and results give an input: its path, or ``<stdin>`` for ``-``."""
    return STDIN_SOURCE if os.fspath(path) == "-" else str(path)


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "is a folder, not a file"
    if stat.S_ISFIFO(mode):
        return "is a FIFO (a named pipe), not a regular file"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "is a device, not a regular file"
    if stat.S_ISSOCK(mode):
        return "is a socket, not a regular file"
    return "is not a regular file"


def _too_large(source: str, size: int, limit: int, what: str) -> InputError:
    shown = f"{size / 2**30:.1f} GiB" if limit >= 2**30 else f"{size} bytes"
    return InputError(source, None, f"is {shown}: too large for {what} (limit {_size(limit)})")


def _size(limit: int) -> str:
    return f"{limit / 2**30:g} GiB" if limit >= 2**30 else f"{limit / 2**10:g} KiB"


class _Limited(io.RawIOBase):
    """A binary stream that refuses to deliver more than ``limit`` bytes."""

    def __init__(self, raw: BinaryIO, limit: int, source: str, what: str) -> None:
        super().__init__()
        self.raw, self.limit, self.source, self.what = raw, limit, source, what
        self.count = 0

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        data = self.raw.read(min(len(buffer), self.limit + 1 - self.count))
        self.count += len(data)
        if self.count > self.limit:
            raise _too_large(self.source, self.count, self.limit, self.what)
        buffer[: len(data)] = data
        return len(data)


def open_input(path: str | Path, limit: int, what: str = "a track") -> tuple[BinaryIO, bool]:
    """A buffered binary stream over ``path`` (or standard input), and whether it can
    seek (a regular file can; a pipe on stdin cannot).

    The caller closes the stream (closing it leaves standard input open).

    Raises
    ------
    InputError
        Naming the path: missing or unreadable, not a regular file, over ``limit``
        bytes.
    """
    source = source_name(path)
    if is_stdin(path):
        raw = sys.stdin.buffer
        try:
            seekable = raw.seekable() and stat.S_ISREG(os.fstat(raw.fileno()).st_mode)
        except (OSError, ValueError, io.UnsupportedOperation):
            seekable = False
        if seekable:
            size = os.fstat(raw.fileno()).st_size
            if size > limit:
                raise _too_large(source, size, limit, what)
            return raw, True
        return io.BufferedReader(_Limited(raw, limit, source, what)), False
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise InputError(source, None, f"cannot read: {exc.strerror or exc}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise InputError(source, None, _kind(info.st_mode))
        if info.st_size > limit:
            raise _too_large(source, info.st_size, limit, what)
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        stream = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    return stream, True


def read_bytes(path: str | Path, limit: int, what: str = "a file") -> bytes:
    """All of ``path`` (or standard input), at most ``limit`` bytes (see
    :func:`open_input`)."""
    stream, _ = open_input(path, limit, what)
    try:
        data = stream.read(limit + 1)
    except OSError as exc:
        raise InputError(source_name(path), None, f"cannot read: {exc.strerror or exc}") from None
    finally:
        if not is_stdin(path):
            stream.close()
    if len(data) > limit:
        raise _too_large(source_name(path), len(data), limit, what)
    return data
