"""Writing files safely: whole or not at all."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from .errors import InputError


def _temporary(target: Path) -> Path:
    directory = target.parent if str(target.parent) else Path(".")
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise InputError(str(target), None, f"cannot write: {exc.strerror or exc}") from None
    os.close(fd)
    return Path(tmp_name)


def write_all(writers: dict[Path, Callable[[Path], None]]) -> list[Path]:
    """Create several files, all or none.

    A temporary file is made next to each target first (so a bad directory fails
    before anything is written), each ``write(tmp)`` fills its own, and only when
    all have succeeded are they moved into place.
    """
    temps: dict[Path, Path] = {}
    try:
        for target in writers:
            temps[Path(target)] = _temporary(Path(target))
        for target, write in writers.items():
            write(temps[Path(target)])
        for target, tmp in temps.items():
            os.chmod(tmp, 0o644)
            os.replace(tmp, target)
    except BaseException:
        for tmp in temps.values():
            tmp.unlink(missing_ok=True)
        raise
    return list(temps)


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Create ``path`` through ``write(tmp_path)`` and move it into place atomically.

    The temporary file lives in the target's directory, so the final ``os.replace``
    never crosses file systems. If ``write`` fails, nothing is left behind and an
    existing file at ``path`` is untouched.
    """
    return write_all({Path(path): write})[0]


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
