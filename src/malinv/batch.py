"""Batch estimation: many tracks or logs, serially, on local processes or on Dask.

:func:`fit_many` runs :func:`malinv.fit` (or :func:`malinv.filter`) over many tracks and
returns one row per track, in input order: a track that fails is an error row naming
the file, the line and the problem, never an exception that stops the batch. The rows
are what a plain loop over ``malinv.fit`` gives, value for value (``row_of``).

With ``output``, every finished row is appended to a CSV at once, in one write and
flushed to disk (no half row, even after ``kill -9``), and the file is rewritten in
input order at the end. ``resume`` skips the tracks whose row is already there: a
track is identified by its name and content (the file's path and bytes, or a
``Track``'s source and arrays), the options and malinv's version, so a changed file
or option is redone. Ctrl-C stops,
keeps what is done, and re-raises.

Workers run at one BLAS thread and build the model once (the first track loads the
compiled library, which one process compiles while the others wait). ``workers=N``
makes a local process pool; ``executor`` takes anything with ``submit`` (a
``concurrent.futures`` executor, or a Dask ``Client.get_executor()``).
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import glob
import hashlib
import io
import json
import math
import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import ComputationError, InputError
from .parameters import PARAMETERS

ESTIMATORS = ("fit", "filter")
HEAD = ("track", "status", "error")
TAIL = ("noise_sigma", "converged", "detected", "seconds", "warnings", "key")
HAC = tuple(f"{name}_stderr_hac" for name in PARAMETERS)  # Newey-West, after the contract's
COLUMNS = HEAD + tuple(c for name in PARAMETERS for c in (name, f"{name}_stderr")) + TAIL + HAC
IN_FLIGHT_PER_WORKER = 4
OUTSIDE_CAPACITY = 64  # workers assumed behind an outside executor (Dask)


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
        return json.dumps(options, sort_keys=True)

    def run(self, track):
        """The estimate of one track (raises as the estimator does)."""
        kwargs = {
            "missile": self.missile, "free": self.free, "fixed": dict(self.fixed),
            "thrust": self.thrust, "noise": self.noise, "spin_range": self.spin_range,
        }  # fmt: skip
        if self.estimator == "filter":
            from .estimation.filtering import filter as run_filter

            return run_filter(track, **kwargs)
        from .estimation.fitting import fit

        return fit(track, loss=self.loss, units=self.units,
                   inertia_rate_terms=self.inertia_rate_terms, **kwargs)  # fmt: skip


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


def key_of(item, settings: Settings) -> str:
    """A track's identity: its name, its content, the options and malinv's version."""
    h = hashlib.sha256(settings.identity().encode())
    h.update(label_of(item).encode() + b"\0")
    if isinstance(item, str | Path):
        try:
            h.update(Path(item).read_bytes())
        except OSError as exc:
            h.update(f"unreadable:{item}:{exc.strerror}".encode())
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
    result's units: rad, rev/s, s, the track's length unit, 1)."""
    row = {"track": label, "status": "ok", "error": ""}
    for name in PARAMETERS:
        est = result.parameters[name]
        row[name] = _number(est.value)
        row[f"{name}_stderr"] = _number(est.stderr)
        row[f"{name}_stderr_hac"] = _number(est.stderr_hac)
    det = result.detection
    row.update({
        "noise_sigma": _number(result.noise_sigma),
        "converged": "true" if result.converged else "false",
        "detected": "" if det is None else ("true" if det.detected else "false"),
        "seconds": f"{result.seconds:.4f}",
        "warnings": " | ".join(result.warnings),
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


def _worker_init() -> None:
    """A local pool worker: one BLAS thread, the model loaded before the first track."""
    from .dynamics import _compiled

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
    except (InputError, ComputationError) as exc:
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
        track = item if isinstance(item, Track) else read_track(item)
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
                elif name in ("converged", "detected"):
                    rec[name] = text == "true"
                elif name in ("track", "status", "error", "warnings", "key"):
                    rec[name] = text
                else:
                    rec[name] = float(text)
            out.append(rec)
        return out

    def to_pandas(self):
        """A pandas DataFrame of :meth:`to_records` (pandas must be installed)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("to_pandas needs pandas: pip install pandas") from None
        return pd.DataFrame.from_records(self.to_records(), columns=list(COLUMNS))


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
    """The results CSV of a batch: rows appended as they finish, durably."""

    def __init__(self, path: str | Path, resume: bool) -> None:
        self.path = Path(path)
        self.done: dict[str, dict[str, str]] = {}
        self.rows_read: list[dict[str, str]] = []
        exists = self.path.exists() and self.path.stat().st_size > 0
        if exists and not resume:
            raise InputError(
                str(self.path), None, "exists: --resume continues it (resume=True), or remove it"
            )
        if exists:
            self._read()
        else:
            from .io.fileio import atomic_write_text

            atomic_write_text(self.path, format_rows([]))
        self.fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)

    def _read(self) -> None:
        """The rows already there; a last line cut by a kill is dropped (the file is
        rewritten without it before anything is appended)."""
        from .io.fileio import atomic_write_text

        data = self.path.read_bytes()
        complete = data[: data.rfind(b"\n") + 1]
        text = complete.decode("utf-8", errors="replace")
        reader = csv.reader(io.StringIO(text))
        header = next(reader, None)
        if header is not None and tuple(header[: len(HEAD)]) == HEAD and tuple(header) != COLUMNS:
            why = "has the columns of another malinv version: write to a new file (it is kept)"
            raise InputError(str(self.path), "line 1", why)
        if header is None or tuple(header) != COLUMNS:
            raise InputError(str(self.path), "line 1", "is not a malinv batch results file")
        rows = []
        for cells in reader:
            if len(cells) == len(COLUMNS):
                rows.append(dict(zip(COLUMNS, cells, strict=True)))
        for row in rows:
            self.done.setdefault(row["key"], row)
        if complete != data:
            atomic_write_text(self.path, format_rows(rows))
        self.rows_read = rows

    def append(self, row: dict[str, str]) -> None:
        """One row, in one write, flushed to the disk."""
        os.write(self.fd, _line(row))
        os.fsync(self.fd)

    def finish(self, rows: list[dict[str, str]], keys: list[str]) -> None:
        """Rewrite in input order; rows of other tracks already there are kept after."""
        from .io.fileio import atomic_write_text

        os.close(self.fd)
        mine = set(keys)
        others = [r for r in self.rows_read if r["key"] not in mine]
        atomic_write_text(self.path, format_rows([*rows, *others]))


def _progress_bar(total: int, progress) -> Callable[[dict[str, str]], None] | None:
    if progress is None or progress is False:
        return None
    if callable(progress):
        count = {"n": 0}

        def call(row: dict[str, str]) -> None:
            count["n"] += 1
            progress(row, count["n"], total)

        return call
    from tqdm import tqdm

    bar = tqdm(total=total, file=sys.stderr, unit="track", dynamic_ncols=True, leave=True)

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
        None (quiet), True (a tqdm bar on stderr), or a callable ``(row, done, total)``.
    output
        A CSV to append each finished row to (see the module docstring).
    resume
        Skip the tracks whose row ``output`` already holds.
    tracks_per_task
        Tracks sent to a worker at once (more: fewer round trips on a cluster).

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

    if missile is not None:
        missile = load_missile(missile)
    settings = Settings(
        estimator, missile, tuple(free), tuple(sorted((fixed or {}).items())), loss, thrust,
        noise, tuple(spin_range) if spin_range is not None else None, units, inertia_rate_terms,
    )  # fmt: skip
    _check(settings)
    items = list(tracks)
    keys = [key_of(item, settings) for item in items]
    out = Output(output, resume) if output is not None else None
    rows: list[dict[str, str] | None] = [None] * len(items)
    if out is not None:
        for i, key in enumerate(keys):
            if key in out.done:
                rows[i] = dict(out.done[key], track=label_of(items[i]))
    todo = [i for i in range(len(items)) if rows[i] is None]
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
            out.finish([r for r in rows if r is not None], keys)
    return BatchResult([r for r in rows if r is not None])


def _parallel(items, keys, todo, settings, workers, executor, per_task, finished) -> None:
    """Submit the tracks in chunks, a bounded number in flight; rows as they finish."""
    own = executor is None
    if own:
        methods = multiprocessing.get_all_start_methods()
        context = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
        executor = cf.ProcessPoolExecutor(workers, mp_context=context, initializer=_worker_init)
        capacity = workers
    else:  # an outside executor's size is unknown: keep a cluster's worth in flight
        capacity = max(workers, OUTSIDE_CAPACITY)
    chunks = [todo[k : k + max(1, per_task)] for k in range(0, len(todo), max(1, per_task))]
    pending: dict[cf.Future, list[int]] = {}
    queue = iter(chunks)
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
        for future in pending:
            future.cancel()
        raise
    finally:
        if own:
            executor.shutdown(wait=True, cancel_futures=True)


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
