"""Batch estimation: many tracks or logs, serially, on local processes or on Dask.

:func:`fit_many` runs :func:`malinv.fit` (or :func:`malinv.filter`) over many tracks and
returns one row per track, in input order: a track that fails is an error row naming
the file, the line and the problem, never an exception that stops the batch. The rows
are what a plain loop over ``malinv.fit`` gives, value for value (``row_of``).

With ``output``, every finished row is appended to a CSV at once, whole and flushed to
disk (no half row, even after ``kill -9``; a write the disk cannot take completely is
undone and raised as an error, the rows before it kept), and the file is rewritten in
input order at the end. A batch holds an exclusive lock on its results file from start
to end: a second batch on the same file waits for it (with a warning saying so), then
reads what the first wrote, so two ``--resume`` runs on one file lose nothing.
``resume`` skips the tracks whose row is already there: a track is identified by its
name and content (the file's path and bytes, or a ``Track``'s source and arrays), the
options and malinv's version, so a changed file or option is redone. Only regular
files are read (a FIFO or a device is an error row, never opened). Ctrl-C stops,
keeps what is done, and re-raises; local workers ignore it (their parent stops them)
and exit when their parent dies, even after ``kill -9``.

Workers run at one BLAS thread and build the model once (the first track loads the
compiled library, which one process compiles while the others wait). ``workers=N``
makes a local process pool of at most N processes, and never more than the tracks to
do or the machine's cores; ``executor`` takes anything with ``submit`` (a
``concurrent.futures`` executor, or a Dask ``Client.get_executor()``).
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import fcntl
import glob
import hashlib
import io
import json
import math
import multiprocessing
import os
import signal
import stat
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import InputError, MalinvError, MalinvWarning
from .io.columns import ColumnMap, as_column_map
from .io.fileio import is_stdout
from .parameters import PARAMETERS

if TYPE_CHECKING:
    import pandas

ESTIMATORS = ("fit", "filter")
HEAD = ("track", "status", "error")
TAIL = (
    "noise_sigma", "converged", "detected", "seconds", "warnings", "measurement",
    "not_a_measurement", "length_unit", "alpha_lower95", "alpha_upper95", "spec", "acceptance",
    "key",
)  # fmt: skip
HAC = tuple(f"{name}_stderr_hac" for name in PARAMETERS)  # Newey-West, after the contract's
COLUMNS = HEAD + tuple(c for name in PARAMETERS for c in (name, f"{name}_stderr")) + TAIL + HAC
FLAG_COLUMNS = ("converged", "detected", "measurement")
TEXT_COLUMNS = (
    "track", "status", "error", "warnings", "not_a_measurement", "length_unit", "acceptance", "key",
)  # fmt: skip
IN_FLIGHT_PER_WORKER = 4
OUTSIDE_CAPACITY = 64  # workers assumed behind an outside executor (Dask)
MAX_TRACK_BYTES = 1 << 30  # as the track reader's limit: larger files are not read
PARENT_POLL_S = 0.5  # how often a local worker checks that its parent lives


@dataclass(frozen=True)
class Settings:
    """The estimator and its options, the same for every track of a batch."""

    estimator: str = "fit"
    missile: object = None
    free: tuple[str, ...] = ()
    fixed: tuple[tuple[str, float], ...] = ()
    loss: str = "linear"
    thrust: str = "auto"
    noise: float | None = None
    spin_range: tuple[float, float] | None = None
    units: str = "consistent"
    inertia_rate_terms: bool = False
    columns: ColumnMap | None = None
    spec: float | None = None

    def identity(self) -> str:
        """The options as text, for a track's key (a missile by its contents)."""
        from ._version import __version__

        missile = self.missile
        if missile is not None and not isinstance(missile, str):
            missile = f"missile:{missile_digest(missile)}"
        elif isinstance(missile, str) and Path(missile).is_file():
            missile = f"file:{_digest(Path(missile).read_bytes())}"
        options = {
            "estimator": self.estimator, "missile": missile, "free": list(self.free),
            "fixed": [list(p) for p in self.fixed], "loss": self.loss, "thrust": self.thrust,
            "noise": self.noise, "spin_range": self.spin_range, "units": self.units,
            "inertia_rate_terms": self.inertia_rate_terms, "malinv": __version__,
        }  # fmt: skip
        if self.columns is not None:  # absent without a map: earlier results keep their keys
            options["columns"] = self.columns.text()
        if self.spec is not None:  # as the map: absent without a spec
            options["spec"] = self.spec
        return json.dumps(options, sort_keys=True)

    def run(self, track):
        """The estimate of one track (raises as the estimator does)."""
        kwargs = {
            "missile": self.missile, "free": self.free, "fixed": dict(self.fixed),
            "thrust": self.thrust, "noise": self.noise, "spin_range": self.spin_range,
        }  # fmt: skip
        if self.columns is not None and isinstance(track, str | Path):
            kwargs["columns"] = self.columns
        if self.estimator == "filter":
            from .estimation.filtering import filter as run_filter

            return run_filter(track, **kwargs).with_spec(self.spec)
        from .estimation.fitting import fit

        result = fit(track, loss=self.loss, units=self.units,
                     inertia_rate_terms=self.inertia_rate_terms, **kwargs)  # fmt: skip
        return result.with_spec(self.spec)


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:20]


def missile_digest(missile) -> str:
    """A digest of a missile's contents, the same in every process (``hash`` is
    salted per process)."""
    from dataclasses import fields as dc_fields

    from .dynamics.missile import Table

    h = hashlib.sha256()
    for f in dc_fields(missile):
        if not f.compare:
            continue
        value = getattr(missile, f.name)
        h.update(f.name.encode())
        if isinstance(value, Table):
            h.update(value.time_s.tobytes() + value.value.tobytes() + bytes([value.hold]))
        else:
            h.update(repr(value).encode())
    return h.hexdigest()[:20]


def label_of(item) -> str:
    """The ``track`` column of an input: its path, or a Track's source."""
    return str(item) if isinstance(item, str | Path) else str(getattr(item, "source", item))


def _hash_file(h, path: str | Path) -> None:
    """Add a file's bytes to ``h``, a megabyte at a time; a file that is not regular
    (a FIFO, a device) or larger than the track reader takes is not opened (its row
    will be the reader's error), and an unreadable one is hashed as such."""
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode) or info.st_size > MAX_TRACK_BYTES:
            h.update(f"unread:{stat.S_IFMT(info.st_mode)}:{info.st_size}".encode())
            return
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError as exc:
        h.update(f"unreadable:{path}:{exc.strerror}".encode())


def key_of(item, settings: Settings) -> str:
    """A track's identity: its name, its content, the options and malinv's version."""
    h = hashlib.sha256(settings.identity().encode())
    h.update(label_of(item).encode() + b"\0")
    if isinstance(item, str | Path):
        _hash_file(h, item)
    else:
        for array in (item.t, item.x, item.y):
            h.update(np.ascontiguousarray(array, float).tobytes())
        h.update(json.dumps([item.length_unit, dict(item.metadata)], sort_keys=True).encode())
        for name, ch in sorted(item.channels.items()):
            h.update(name.encode() + np.ascontiguousarray(ch.values, float).tobytes())
    return h.hexdigest()[:20]


def _number(value: float | None) -> str:
    return "" if value is None or not math.isfinite(value) else repr(float(value))


def row_of(label: str, result, key: str = "") -> dict[str, str]:
    """The batch row of a finished estimate (values and standard errors in the
    result's units: rad, rev/s, s, the track's length unit (``length_unit``), 1).
    ``alpha_lower95`` and ``alpha_upper95`` are alpha's one-sided 95% limits
    (:func:`malinv.estimation.acceptance.alpha_limits`), empty when the result gives
    none; ``spec`` and ``acceptance`` the verdict against a spec, empty without one."""
    from .estimation.acceptance import alpha_limits

    row = {"track": label, "status": "ok", "error": ""}
    for name in PARAMETERS:
        est = result.parameters[name]
        row[name] = _number(est.value)
        row[f"{name}_stderr"] = _number(est.stderr)
        row[f"{name}_stderr_hac"] = _number(est.stderr_hac)
    det = result.detection
    limits = alpha_limits(result)
    lower, upper = (None, None) if isinstance(limits, str) else limits
    verdict = result.acceptance
    row.update({
        "noise_sigma": _number(result.noise_sigma),
        "converged": "true" if result.converged else "false",
        "detected": "" if det is None else ("true" if det.detected else "false"),
        "seconds": f"{result.seconds:.4f}",
        "warnings": " | ".join(result.warnings),
        "measurement": "true" if result.measurement else "false",
        "not_a_measurement": " | ".join(result.not_a_measurement),
        "length_unit": result.length_unit,
        "alpha_lower95": _number(lower),
        "alpha_upper95": _number(upper),
        "spec": "" if verdict is None else _number(verdict.spec),
        "acceptance": "" if verdict is None else verdict.verdict,
        "key": key,
    })  # fmt: skip
    return row


def error_row(label: str, message: str, seconds: float = 0.0, key: str = "") -> dict[str, str]:
    """The batch row of a track that failed."""
    row = dict.fromkeys(COLUMNS, "")
    row.update(track=label, status="error", error=message, seconds=f"{seconds:.4f}", key=key)
    return row


_WORKER = {"ready": False}


def _single_thread() -> None:
    """One BLAS thread in this process (a worker's small matrix products lose time to
    thread hand-offs), set once."""
    if _WORKER["ready"]:
        return
    _WORKER["ready"] = True
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:  # pragma: no cover - a declared dependency
        pass


_POOL = {"spawning": False}


def _child_after_fork() -> None:
    """In a worker just forked by a batch's pool: Ctrl-C and SIGTERM are the parent's
    to handle (before the initializer runs, so none reaches a worker's startup)."""
    if _POOL["spawning"]:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


os.register_at_fork(after_in_child=_child_after_fork)


def _exit_with_parent(parent: int) -> None:
    """End this worker when its parent is gone (it was killed, even with SIGKILL)."""
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent:
            os._exit(1)


def _worker_init(parent: int) -> None:
    """A local pool worker: interrupts left to the parent, gone with the parent, one
    BLAS thread, the model loaded before the first track."""
    from .dynamics import _compiled

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()
    _single_thread()
    _compiled.load()


def run_one(
    item, settings: Settings, key: str = "", worker: bool = True, label: str | None = None
) -> dict[str, str]:
    """One track's row; never raises for a bad track or a failed estimate."""
    if worker:
        _single_thread()
    label = label_of(item) if label is None else label
    started = time.perf_counter()
    try:
        result = settings.run(str(item) if isinstance(item, Path) else item)
    except MalinvError as exc:
        return error_row(label, str(exc), time.perf_counter() - started, key)
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as exc:  # a bug must not lose the batch: say it in the row
        text = f"internal error: {type(exc).__name__}: {exc}"
        return error_row(label, text, time.perf_counter() - started, key)
    return row_of(label, result, key)


def _run_many(payloads: list, settings: Settings) -> list[dict[str, str]]:
    """Several tracks in one task (fewer round trips on a cluster): each a row already
    (read where the batch runs, and bad), or (label, track or path, key, missile)."""
    rows = []
    for payload in payloads:
        if isinstance(payload, dict):
            rows.append(payload)
            continue
        label, item, key, missile = payload
        mine = settings if missile is None else replace(settings, missile=missile)
        rows.append(run_one(item, mine, key, label=label))
    return rows


def _shipped(item, key: str, settings: Settings):
    """A track read here, for a worker that may not see this filesystem: the Track
    and a log's own missile file, or the error row of a track that cannot be read."""
    from .dynamics.missile import load_missile
    from .estimation.logs import log_missile
    from .io.track import Track, read_track

    label = label_of(item)
    started = time.perf_counter()
    try:
        track = item if isinstance(item, Track) else read_track(item, columns=settings.columns)
        missile = None
        if settings.missile is None:  # a log's own missile, maybe a file beside it
            named = log_missile(track, None)
            missile = None if named == "report-typical" else load_missile(named)
    except InputError as exc:
        return error_row(label, str(exc), time.perf_counter() - started, key)
    return (label, track, key, missile)


@dataclass
class BatchResult:
    """The rows of a batch, in input order.

    Attributes
    ----------
    rows
        One dict per track, the CSV's columns (:data:`COLUMNS`) as text.
    """

    rows: list[dict[str, str]] = field(default_factory=list)

    @property
    def ok(self) -> list[dict[str, str]]:
        """The rows of the tracks that succeeded."""
        return [r for r in self.rows if r["status"] == "ok"]

    @property
    def failed(self) -> list[dict[str, str]]:
        """The rows of the tracks that failed (their ``error`` says why)."""
        return [r for r in self.rows if r["status"] != "ok"]

    def report(self, output: str | Path | None = None) -> str:
        """One line: the tracks, how many succeeded and failed, and where the rows are
        (``output``; :func:`malinv.presentation.reports.batch_report`)."""
        from .presentation.reports import batch_report

        return batch_report(self, None if output is None else str(output))

    def to_csv(self, path: str | Path | None = None) -> str:
        """The CSV text (written atomically to ``path`` too, when given)."""
        text = format_rows(self.rows)
        if path is not None:
            from .io.fileio import atomic_write_text

            atomic_write_text(path, text)
        return text

    def to_records(self) -> list[dict[str, object]]:
        """The rows with numbers as floats, flags as bools, empty cells as None."""
        out = []
        for row in self.rows:
            rec: dict[str, object] = {}
            for name, text in row.items():
                if text == "":
                    rec[name] = None
                elif name in FLAG_COLUMNS:
                    rec[name] = text == "true"
                elif name in TEXT_COLUMNS:
                    rec[name] = text
                else:
                    rec[name] = float(text)
            out.append(rec)
        return out

    def to_pandas(self) -> pandas.DataFrame:
        """The rows as a pandas DataFrame, one typed column per CSV column: numbers
        ``float64`` (NaN where empty), flags nullable ``boolean``, text ``string``
        (``<NA>`` where empty).

        Raises
        ------
        InputError
            If pandas is not installed (``pip install 'malinv[pandas]'``).
        """
        try:
            import pandas as pd
        except ImportError:
            raise InputError(
                "to_pandas", None, "needs pandas: pip install 'malinv[pandas]'"
            ) from None
        records = self.to_records()
        names = list(dict.fromkeys([*COLUMNS, *(name for row in self.rows for name in row)]))
        data = {}
        for name in names:
            values = [rec.get(name) for rec in records]
            if name in FLAG_COLUMNS:
                data[name] = pd.array(values, dtype="boolean")
            elif name in TEXT_COLUMNS:
                data[name] = pd.array(values, dtype="string")
            else:
                data[name] = np.array([math.nan if v is None else v for v in values], float)
        return pd.DataFrame(data, columns=names)


def format_rows(rows: Iterable[dict[str, str]]) -> str:
    """CSV text: the header, then the rows."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(COLUMNS)
    for row in rows:
        writer.writerow([row.get(c, "") for c in COLUMNS])
    return out.getvalue()


def _line(row: dict[str, str]) -> bytes:
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerow([row.get(c, "") for c in COLUMNS])
    return out.getvalue().encode("utf-8")


class Output:
    """The results CSV of a batch: locked for the batch, rows appended as they finish.

    Opening takes an exclusive lock on the file (waiting, with a warning, while another
    batch holds it) and reads the rows already there; :meth:`append` adds one row
    durably; :meth:`finish` rewrites the file in input order and releases the lock.
    """

    def __init__(self, path: str | Path, resume: bool) -> None:
        self.path = Path(path)
        self.done: dict[str, dict[str, str]] = {}
        self.fd = self._lock()
        try:
            size = os.fstat(self.fd).st_size
            if size > 0 and not resume:
                raise InputError(
                    str(self.path), None,
                    "exists: --resume continues it (resume=True), or remove it",
                )  # fmt: skip
            if size == 0:
                self._write(format_rows([]).encode("utf-8"))
            else:
                for row in self._rows(repair=True):
                    self.done.setdefault(row["key"], row)
        except BaseException:
            os.close(self.fd)
            raise

    def _fail(self, problem: str) -> InputError:
        return InputError(str(self.path), None, problem)

    def _lock(self) -> int:
        """An open descriptor of the results file, exclusively locked. A batch that
        finishes replaces the file (a new inode): a lock won on the old one is retried
        on the new."""
        waited = False
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
            except OSError as exc:
                raise self._fail(f"cannot write: {exc.strerror or exc}") from None
            try:
                if not stat.S_ISREG(os.fstat(fd).st_mode):
                    raise self._fail("is not a regular file (a batch's results must be one)")
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    if not waited:
                        warnings.warn(
                            f"{self.path} is being written by another batch: waiting for it "
                            "to finish (Ctrl-C stops)",
                            MalinvWarning,
                            stacklevel=4,
                        )
                        waited = True
                    fcntl.flock(fd, fcntl.LOCK_EX)
                if os.path.samestat(os.fstat(fd), os.stat(self.path)):
                    return fd
            except FileNotFoundError:
                pass  # the other batch replaced the file as we took the lock: again
            except BaseException:
                os.close(fd)
                raise
            os.close(fd)

    def _rows(self, repair: bool = False) -> list[dict[str, str]]:
        """The rows in the file. A last line cut by a kill is dropped; with ``repair``
        it is also cut off the file (under the lock, before anything is appended)."""
        size = os.fstat(self.fd).st_size
        data = os.pread(self.fd, size, 0) if size else b""
        end = data.rfind(b"\n") + 1
        text = data[:end].decode("utf-8", errors="replace")
        reader = csv.reader(io.StringIO(text))
        header = next(reader, None)
        if header is not None and tuple(header[: len(HEAD)]) == HEAD and tuple(header) != COLUMNS:
            why = "has the columns of another malinv version: write to a new file (it is kept)"
            raise InputError(str(self.path), "line 1", why)
        if header is None or tuple(header) != COLUMNS:
            raise InputError(str(self.path), "line 1", "is not a malinv batch results file")
        rows = [dict(zip(COLUMNS, c, strict=True)) for c in reader if len(c) == len(COLUMNS)]
        if repair and end != len(data):
            os.ftruncate(self.fd, end)
            os.fsync(self.fd)
        return rows

    def _write(self, data: bytes) -> None:
        """``data`` appended whole and on the disk, or not at all: a write the disk
        cannot complete (full, quota) is cut off again and raised."""
        start = os.fstat(self.fd).st_size
        written = 0
        try:
            while written < len(data):
                n = os.write(self.fd, data[written:])
                if n <= 0:
                    raise OSError(0, "the disk took no more bytes")
                written += n
            os.fsync(self.fd)
        except OSError as exc:
            try:
                os.ftruncate(self.fd, start)
            except OSError:
                pass
            raise self._fail(
                f"cannot write a row ({exc.strerror or exc}); the rows before it are kept: "
                "make room and run again with --resume"
            ) from None

    def append(self, row: dict[str, str]) -> None:
        """One row, whole, flushed to the disk."""
        self._write(_line(row))

    def finish(self, keys: list[str]) -> None:
        """Rewrite the file, this batch's rows in input order (``keys``) and then the
        rows of other tracks already there, and release the lock."""
        from .io.fileio import atomic_write_text

        try:
            rows = self._rows()
            first: dict[str, dict[str, str]] = {}
            for row in rows:
                first.setdefault(row["key"], row)
            mine = set(keys)
            ordered = [first[k] for k in dict.fromkeys(keys) if k in first]
            others = [r for r in rows if r["key"] not in mine]
            atomic_write_text(self.path, format_rows([*ordered, *others]))
        finally:
            os.close(self.fd)  # after the replace: a waiting batch then sees the new file


def _progress_bar(total: int, progress) -> Callable[[dict[str, str]], None] | None:
    if progress is None or progress is False:
        return None
    if callable(progress):
        count = {"n": 0}

        def call(row: dict[str, str]) -> None:
            count["n"] += 1
            progress(row, count["n"], total)

        return call
    from ._progress import bar as progress_bar

    label = progress if isinstance(progress, str) else "malinv batch"
    bar = progress_bar(total, label, "track", show=True, leave=True)

    def tick(row: dict[str, str]) -> None:
        bar.update(1)
        if bar.n >= total:
            bar.close()

    tick.close = bar.close  # type: ignore[attr-defined]
    return tick


def _check(settings: Settings) -> None:
    """Bad options fail once, before the batch (not as an error row per track)."""
    from .estimation.fitting import LOSSES
    from .estimation.logs import THRUST_MODES
    from .parameters import check_value, expand_names

    if settings.estimator not in ESTIMATORS:
        raise InputError(
            "batch", "estimator", f"expected fit or filter, got {settings.estimator!r}"
        )
    if settings.loss not in LOSSES:
        raise InputError("batch", "loss", f"expected one of {', '.join(LOSSES)}")
    if settings.thrust not in THRUST_MODES:
        raise InputError("batch", "thrust", f"expected one of {', '.join(THRUST_MODES)}")
    expand_names(list(settings.free), "batch", "free")
    for name, value in settings.fixed:
        for n in expand_names([name], "batch", "fixed"):
            check_value(n, value, "batch", f"fixed {n}")


def _inputs(tracks) -> list:
    """The batch's inputs as a list of paths and Tracks. One path (a file, a folder, a
    glob) is taken as the command line takes it, not as a sequence of characters."""
    from .io.track import Track

    if isinstance(tracks, str | Path):
        return list(expand_inputs([os.fspath(tracks)]))
    if isinstance(tracks, Track):
        return [tracks]
    try:
        items = list(tracks)
    except TypeError:
        raise InputError(
            "fit_many", "tracks", f"expected paths or Tracks, got {type(tracks).__name__}"
        ) from None
    for k, item in enumerate(items):
        if not isinstance(item, str | Path | Track):
            raise InputError(
                "fit_many", f"tracks[{k}]", f"expected a path or a Track, got {item!r:.60}"
            )
    return items


def _count(name: str, value) -> int:
    """A whole number >= 1 (not a bool, not a string)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise InputError("fit_many", name, f"expected a whole number >= 1, got {value!r:.40}")
    return int(value)


def _names(free) -> tuple[str, ...]:
    """Parameter names: a string or a sequence of strings."""
    names = (free,) if isinstance(free, str) else free
    if not isinstance(names, list | tuple) or not all(isinstance(n, str) for n in names):
        raise InputError("fit_many", "free", f"expected parameter names, got {free!r:.40}")
    return tuple(names)


def _fixed(fixed) -> tuple[tuple[str, float], ...]:
    """``{name: value}`` as sorted pairs of a name and a finite number."""
    if fixed is None:
        return ()
    if not isinstance(fixed, dict):
        raise InputError("fit_many", "fixed", f"expected a dict of values, got {fixed!r:.40}")
    out = []
    for name, value in fixed.items():
        if not isinstance(name, str):
            raise InputError("fit_many", "fixed", f"expected parameter names, got {name!r:.40}")
        if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
            raise InputError("fit_many", f"fixed {name}", f"expected a number, got {value!r:.40}")
        out.append((name, float(value)))
    return tuple(sorted(out))


def _range(spin_range) -> tuple[float, float] | None:
    """``(low, high)`` rev/s, two finite numbers, or None."""
    if spin_range is None:
        return None
    try:
        lo, hi = (float(v) for v in spin_range)
    except (TypeError, ValueError):
        raise InputError(
            "fit_many", "spin_range", f"expected (low, high) in rev/s, got {spin_range!r:.40}"
        ) from None
    return (lo, hi)


def fit_many(
    tracks: Iterable,
    *,
    missile=None,
    free: tuple[str, ...] | list[str] = (),
    fixed: dict[str, float] | None = None,
    loss: str = "linear",
    estimator: str = "fit",
    thrust: str = "auto",
    noise: float | None = None,
    spin_range: tuple[float, float] | None = None,
    units: str = "consistent",
    inertia_rate_terms: bool = False,
    workers: int = 1,
    executor=None,
    progress=None,
    output: str | Path | None = None,
    resume: bool = False,
    tracks_per_task: int = 1,
    columns: ColumnMap | Mapping[str, str] | str | None = None,
    spec: str | float | None = None,
) -> BatchResult:
    """Estimate many tracks or logs: one row each, in input order.

    Parameters
    ----------
    tracks
        Paths (str or Path) and :class:`~malinv.io.track.Track` objects, mixed as you like.
    missile, free, fixed, loss, thrust, noise, spin_range, units, inertia_rate_terms
        As for :func:`malinv.fit` (the filter ignores ``loss``, ``units`` and
        ``inertia_rate_terms``). A missile given by name or path is loaded once here.
    estimator
        ``"fit"`` or ``"filter"``.
    workers
        Local processes (1: in this process).
    executor
        Anything with ``submit`` (a ``concurrent.futures`` executor, or a Dask
        ``Client.get_executor()``); overrides ``workers``.
    progress
        None (quiet), True (a tqdm bar on stderr), a label (such a bar, so labelled), or
        a callable ``(row, done, total)``.
    output
        A CSV to append each finished row to (see the module docstring); ``-``
        writes the CSV to standard output when the batch is done (no resume).
    resume
        Skip the tracks whose row ``output`` already holds.
    tracks_per_task
        Tracks sent to a worker at once (more: fewer round trips on a cluster).
    columns
        A column map for files with other column names (as for :func:`malinv.fit`);
        it is part of each track's key.
    spec
        A limit on alpha (rad, or text with an angle unit: ``"0.5mrad"``): each row's
        ``acceptance`` verdict (:mod:`malinv.estimation.acceptance`); part of the key.

    Returns
    -------
    BatchResult
        ``.rows``, ``.ok``, ``.failed``, ``.to_csv()``, ``.to_records()``, ``.to_pandas()``.

    Raises
    ------
    InputError
        Bad options, an unknown missile, or an ``output`` that exists without ``resume``.
    KeyboardInterrupt
        After Ctrl-C, with every finished row kept in ``output``.
    """
    from .dynamics.missile import load_missile

    items = _inputs(tracks)
    workers = _count("workers", workers)
    tracks_per_task = _count("tracks_per_task", tracks_per_task)
    if executor is not None and not callable(getattr(executor, "submit", None)):
        raise InputError("fit_many", "executor", f"has no submit method: {executor!r}")
    if not (progress is None or isinstance(progress, bool | str) or callable(progress)):
        raise InputError(
            "fit_many", "progress", "expected None, True, False, a label or a callable"
        )
    if output is not None and not isinstance(output, str | Path):
        raise InputError("fit_many", "output", f"expected a path, got {type(output).__name__}")
    if missile is not None:
        missile = load_missile(missile)
    if spec is not None:
        from .estimation.acceptance import parse_spec

        spec = parse_spec(spec, "fit_many", "spec")
    settings = Settings(
        estimator, missile, _names(free), _fixed(fixed), loss, thrust, noise,
        _range(spin_range), units, inertia_rate_terms, as_column_map(columns), spec,
    )  # fmt: skip
    _check(settings)
    keys = [key_of(item, settings) for item in items]
    to_stdout = output is not None and is_stdout(output)
    if to_stdout and resume:
        raise InputError("<stdout>", None, "resume needs a results file, not standard output")
    out = Output(output, resume) if output is not None and not to_stdout else None
    rows: list[dict[str, str] | None] = [None] * len(items)
    if out is not None:
        for i, key in enumerate(keys):
            if key in out.done:
                rows[i] = dict(out.done[key], track=label_of(items[i]))
    todo = [i for i in range(len(items)) if rows[i] is None]
    workers = min(workers, max(len(todo), 1), os.cpu_count() or 1)
    tick = _progress_bar(len(todo), progress)

    def finished(i: int, row: dict[str, str]) -> None:
        rows[i] = row
        if out is not None:
            out.append(row)
        if tick is not None:
            tick(row)

    try:
        if executor is None and workers <= 1:
            for i in todo:
                finished(i, run_one(items[i], settings, keys[i], worker=False))
        else:
            _parallel(items, keys, todo, settings, workers, executor, tracks_per_task, finished)
    finally:
        if tick is not None and hasattr(tick, "close"):
            tick.close()
        if out is not None:
            out.finish(keys)
    result = BatchResult([r for r in rows if r is not None])
    if to_stdout:
        result.to_csv(output)
    return result


def _parallel(items, keys, todo, settings, workers, executor, per_task, finished) -> None:
    """Submit the tracks in chunks, a bounded number in flight; rows as they finish."""
    own = executor is None
    before: set = set()
    if own:
        methods = multiprocessing.get_all_start_methods()
        context = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
        before = set(multiprocessing.active_children())
        _POOL["spawning"] = True
        executor = cf.ProcessPoolExecutor(
            workers, mp_context=context, initializer=_worker_init, initargs=(os.getpid(),)
        )
        capacity = workers
    else:  # an outside executor's size is unknown: keep a cluster's worth in flight
        capacity = max(workers, OUTSIDE_CAPACITY)
    chunks = [todo[k : k + max(1, per_task)] for k in range(0, len(todo), max(1, per_task))]
    pending: dict[cf.Future, list[int]] = {}
    queue = iter(chunks)
    interrupted = False
    try:
        while True:
            while len(pending) < IN_FLIGHT_PER_WORKER * capacity:
                chunk = next(queue, None)
                if chunk is None:
                    break
                if own:  # local processes see the files
                    payloads = [(label_of(items[i]), items[i], keys[i], None) for i in chunk]
                else:  # a cluster may not: read here, send the tracks
                    payloads = [_shipped(items[i], keys[i], settings) for i in chunk]
                future = executor.submit(_run_many, payloads, settings)
                pending[future] = chunk
            if not pending:
                break
            done, _ = cf.wait(list(pending), return_when=cf.FIRST_COMPLETED)
            for future in done:
                chunk = pending.pop(future)
                try:
                    results = future.result()
                except Exception as exc:  # the worker itself died: the chunk's rows say so
                    results = [error_row(label_of(items[i]), f"worker failed: {exc}", 0.0,
                                         keys[i]) for i in chunk]  # fmt: skip
                for i, row in zip(chunk, results, strict=True):
                    finished(i, row)
    except BaseException:
        interrupted = True
        for future in pending:
            future.cancel()
        raise
    finally:
        if own:
            _POOL["spawning"] = False
            if interrupted:  # the tracks under way are not waited for: stop the workers
                executor.shutdown(wait=False, cancel_futures=True)
                workers_left = set(multiprocessing.active_children()) - before
                for process in workers_left:
                    process.terminate()
                for process in workers_left:
                    process.join(timeout=5)
            else:
                executor.shutdown(wait=True)


def expand_inputs(args: list[str], exclude: tuple[str | Path, ...] = ()) -> list[str]:
    """Files, folders (their ``*.csv`` in name order) and globs, as paths; the
    ``exclude`` files (the output) left out of what folders and globs find."""
    skip = {os.path.realpath(p) for p in exclude}
    out: list[str] = []
    for arg in args:
        if os.path.isdir(arg):
            found = sorted(glob.glob(os.path.join(arg, "*.csv")))
        elif any(c in arg for c in "*?[") and not os.path.exists(arg):
            found = sorted(glob.glob(arg))
            if not found:
                raise InputError("command line", arg, "matches no file")
        else:
            out.append(arg)  # named: kept (an output named as an input is refused later)
            continue
        out += [p for p in found if os.path.realpath(p) not in skip]
    if not out:
        raise InputError("command line", "tracks", "no track to estimate")
    return out
