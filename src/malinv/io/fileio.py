"""Writing files safely: whole or not at all, and never over something that matters.

Every output goes to a temporary file beside its target and is moved into place only
when all of a command's outputs are complete (``os.replace``, atomic). A symlink is
followed, so its target is replaced and the link kept; a device or a pipe
(``/dev/null``, a terminal, ``/dev/stdout``) is written directly, never replaced by a
regular file. ``-`` is standard output: its content is made in a temporary file like
any other and copied out when every output is complete, after the files are in place.
An output that is a folder, an input of the same command, or another output of it is
refused before anything is written (two outputs to standard output too). Any OS
error while writing becomes one :class:`InputError` naming the file, with the
temporary files removed (also on Ctrl-C or SIGTERM, which arrive as exceptions).
"""

from __future__ import annotations

import os
import shutil
import stat
import sys
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from ..errors import InputError

STDOUT = "-"


def _fail(target: Path, problem: str) -> InputError:
    return InputError("<stdout>" if str(target) == STDOUT else str(target), None, problem)


def is_stdout(target: str | Path) -> bool:
    """Whether an output path means standard output (``-``)."""
    return os.fspath(target) == STDOUT


def _real(target: Path) -> Path:
    """The file a write to ``target`` changes (symlinks followed)."""
    return Path(os.path.realpath(target))


def _is_device(path: Path) -> bool:
    """A character or block device or a FIFO (symlinks followed: ``/dev/stdout``)."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return stat.S_ISCHR(mode) or stat.S_ISBLK(mode) or stat.S_ISFIFO(mode)


def check_targets(targets: list[str | Path], inputs: Iterable[str | Path] = ()) -> None:
    """Refuse outputs that are empty paths, folders, inputs, or each other."""
    for target in targets:
        if os.fspath(target) == "":
            raise _fail(Path(), "the output path is empty")
    if sum(is_stdout(t) for t in targets) > 1:
        raise _fail(Path(STDOUT), "two outputs to standard output: give one of them a file")
    seen: dict[Path, Path] = {}
    real_inputs = {}
    for item in inputs:
        path = Path(item)
        if not is_stdout(item) and path.exists():
            real_inputs[_real(path)] = path
    for target in (Path(t) for t in targets if not is_stdout(t)):
        if _is_device(target):
            continue  # /dev/null, /dev/stdout: written in place, replacing nothing
        real = _real(target)
        if real.is_dir():
            raise _fail(target, "is a folder (give a file name)")
        if real in real_inputs:
            raise _fail(
                target, f"is an input of this command ({real_inputs[real]}); not overwriting it"
            )
        if real in seen:
            raise _fail(target, f"is also the other output {seen[real]}; give two files")
        seen[real] = target


def _temporary(target: Path) -> Path:
    if is_stdout(target):
        directory, name = Path(tempfile.gettempdir()), "malinv-stdout"
    else:
        directory, name = (target.parent if str(target.parent) else Path(".")), target.name
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise _fail(target, f"cannot write: {exc.strerror or exc}") from None
    os.close(fd)
    return Path(tmp_name)


def write_all(
    writers: list[tuple[str | Path, Callable[[Path], None]]], inputs: Iterable[str | Path] = ()
) -> list[Path]:
    """Create several files, all or none.

    ``writers`` pairs each target with a function that writes the whole content to
    the path it is given; a target ``-`` is standard output. ``inputs`` are the
    command's input files, which no output may replace.
    """
    check_targets([t for t, _ in writers], inputs)
    targets = [Path(t) for t, _ in writers]
    temps: dict[Path, Path] = {}
    current = targets[0] if targets else Path()
    try:
        for target in targets:
            current = target
            if is_stdout(target):
                temps[target] = _temporary(target)
            elif not _is_device(target):
                temps[target] = _temporary(_real(target))
        for target, (_, write) in zip(targets, writers, strict=True):
            current = target
            write(temps.get(target, target))
        for target, tmp in temps.items():
            current = target
            if not is_stdout(target):
                os.chmod(tmp, 0o644)
                os.replace(tmp, _real(target))
        for target, tmp in temps.items():
            if is_stdout(target):
                current = target
                _copy_to_stdout(tmp)
                tmp.unlink()
    except OSError as exc:
        for tmp in temps.values():
            tmp.unlink(missing_ok=True)
        if isinstance(exc, BrokenPipeError):
            raise  # the reader went away (| head): the command line exits quietly
        raise _fail(current, f"cannot write: {exc.strerror or exc}") from None
    except BaseException:
        for tmp in temps.values():
            tmp.unlink(missing_ok=True)
        raise
    return targets


def _copy_to_stdout(path: Path) -> None:
    sys.stdout.flush()
    buffer = getattr(sys.stdout, "buffer", None)
    if buffer is None:  # a text stream put in its place (a redirect inside Python)
        try:
            sys.stdout.write(path.read_text(encoding="utf-8"))
        except UnicodeDecodeError:
            raise _fail(Path(STDOUT), "is a text stream here: binary output needs a file") from None
        return
    with open(path, "rb") as made:
        shutil.copyfileobj(made, buffer)
    buffer.flush()


def atomic_write(
    path: str | Path, write: Callable[[Path], None], inputs: Iterable[str | Path] = ()
) -> Path:
    """Create ``path`` through ``write(tmp_path)`` and move it into place atomically.

    The temporary file lives in the target's directory, so the final ``os.replace``
    never crosses file systems. If ``write`` fails, nothing is left behind and an
    existing file at ``path`` is untouched.
    """
    return write_all([(path, write)], inputs)[0]


def atomic_write_text(path: str | Path, text: str, inputs: Iterable[str | Path] = ()) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), inputs)
