"""Build the CasADi model once, compile it to C once, and cache the result on disk.

The generated C does not depend on the missile or the track (those arrive as data),
so one shared library serves every call. It holds the model's functions (the tables
of :mod:`malinv.dynamics._abi`), the integration driver (``_driver.c``) that loops
them, and the start models' algebra. It is keyed by a hash of everything the C code
depends on and kept in ``$MALINV_CACHE_DIR`` (default ``~/.cache/malinv``).
Libraries of other malinv versions stay (``malinv cache clean`` removes them); a lock
file makes concurrent processes compile once while the others wait, and the finished
library is moved into place atomically, so a reader never sees half of one. The code
is compiled in several translation units at once (one per core, up to four), then
linked. A build says so on stderr first, with how long it should take
(:mod:`._notice`).

Without a C compiler malinv falls back to CasADi's virtual machine: the same numbers,
much slower, with a warning.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import casadi as ca

from ..errors import MalinvWarning
from . import _abi, _notice, model

PREFIX = _abi.PREFIX
_FLAGS = ("-O1", "-fPIC")
_DRIVER_FLAGS = ("-O2", "-fPIC")
LIBRARY_GLOB = "malinv_model_*.so"
MAX_UNITS = 4


def cache_dir() -> Path:
    """Directory holding compiled model libraries."""
    env = os.environ.get("MALINV_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "malinv"


def _tangent_function(name: str, stand: str, k: int) -> ca.Function:
    """The right-hand side and its derivative along ``k`` directions (the stage loop):
    ``(x, tau, p, c, seg, dx, dtau, dp) -> (f, df)``."""
    st = model.STANDS[stand]
    x, p_in, c_in, _, p, c = model._inputs(st)
    tau = ca.SX.sym("tau")
    seg = ca.SX.sym("seg", model.N_STEP_DATA - 4)
    f = model.rhs(x, tau, p, c, seg, model.body(p))
    dx = ca.SX.sym("dx", model.N_STATE, k)
    dtau = ca.SX.sym("dtau", 1, k)
    dp = ca.SX.sym("dp", model.N_PARAM, k)
    df = ca.jtimes(f, ca.vertcat(x, tau, p_in), ca.vertcat(dx, dtau, dp))
    return ca.Function(
        name, [x, tau, p_in, c_in, seg, dx, dtau, dp], [f, df],
        ["x", "tau", "p", "c", "seg", "dx", "dtau", "dp"], ["f", "df"],
    )  # fmt: skip


@lru_cache(maxsize=1)
def symbolic() -> dict[str, ca.Function]:
    """The library's CasADi functions by name (built once per process)."""
    out: dict[str, ca.Function] = {}
    for s in _abi.STEPS:
        stand = model.STANDS[s.stand]
        out[s.name] = (
            model.sensitivity_function(s.name, stand, s.directions)
            if s.directions
            else model.step_function(s.name, stand)
        )
    for name, stand, k in _abi.TANGENTS:
        out[name] = _tangent_function(name, stand, k)
    for name, stand in _abi.RHS:
        out[name] = model.rhs_function(name, model.STANDS[stand])
    out[_abi.START] = model.start_function(_abi.START)
    return out


@lru_cache(maxsize=16)
def sensitivity_step(stand: str, directions: tuple[str, ...]) -> ca.Function:
    """A monolithic step along any ``directions`` on ``stand`` (CasADi's virtual
    machine: the fallback's, and the tests' reference for the compiled stage loop)."""
    name = "sens_" + stand + "_" + "_".join(directions)
    st = model.STANDS[stand]
    if not directions:
        return model.step_function(name, st)
    return model.sensitivity_function(name, st, directions)


def _driver_source() -> str:
    return resources.files("malinv.dynamics").joinpath("_driver.c").read_text(encoding="utf-8")


def library_path() -> Path:
    """Cache path of the compiled model, keyed by everything the C code depends on."""
    here = Path(__file__).parent
    digest = hashlib.sha256()
    for module in ("model.py", "_tableau.py", "_abi.py", "_compiled.py", "_driver.c"):
        digest.update((here / module).read_bytes())
    digest.update(f"{ca.__version__} {_FLAGS} {_DRIVER_FLAGS} {sys.platform}".encode())
    return cache_dir() / f"malinv_model_{digest.hexdigest()[:16]}.so"


def _units(count: int) -> list[list[ca.Function]]:
    """The generated functions in ``count`` groups of about equal size."""
    functions = sorted(symbolic().values(), key=lambda f: -f.n_instructions())
    groups: list[list[ca.Function]] = [[] for _ in range(count)]
    sizes = [0] * count
    for fn in functions:
        k = sizes.index(min(sizes))
        groups[k].append(fn)
        sizes[k] += fn.n_instructions()
    return [g for g in groups if g]


def _generated_source(functions: list[ca.Function], name: str) -> str:
    gen = ca.CodeGenerator(name, {"with_header": False})
    for fn in functions:
        gen.add(
            ca.Function(
                PREFIX + fn.name(), fn.sx_in(), fn.call(fn.sx_in()), fn.name_in(), fn.name_out()
            )
        )
    return gen.dump()


def _unit_count() -> int:
    return max(1, min(MAX_UNITS, os.cpu_count() or 1))


def sources() -> dict[str, str]:
    """The library's C translation units by file name: the generated model code, in
    groups, and the driver behind the header written from :mod:`._abi`."""
    count = _unit_count()
    out = {
        f"model_{k}.c": _generated_source(group, f"model_{k}.c")
        for k, group in enumerate(_units(count))
    }
    out["driver.c"] = _abi.header() + "\n" + _driver_source()
    return out


def _compile(target: Path, compiler: str) -> bool:
    """Compile into ``target``, atomically, unless another process already has.

    Returns whether this process compiled it.
    """
    import fcntl

    target.parent.mkdir(parents=True, exist_ok=True)
    with open(target.with_suffix(".lock"), "w") as lock:
        try:  # one builder; the others say so, wait, then load
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            with _notice.Build(target.parent, _unit_count(), waiting=True):
                fcntl.flock(lock, fcntl.LOCK_EX)
        if target.is_file():
            return False
        with (
            _notice.Build(target.parent, _unit_count()),
            tempfile.TemporaryDirectory(dir=target.parent) as tmp,
        ):
            objects, jobs = [], []
            units = sources()
            for name in ["driver.c", *(n for n in units if n != "driver.c")]:
                c_file = Path(tmp) / name
                c_file.write_text(units[name])
                obj = c_file.with_suffix(".o")
                flags = _DRIVER_FLAGS if name == "driver.c" else _FLAGS
                jobs.append(
                    subprocess.Popen(
                        [compiler, *flags, "-c", str(c_file), "-o", str(obj)],
                        stdout=subprocess.PIPE,
                        stderr=subprocess.PIPE,
                    )
                )
                objects.append(str(obj))
            try:
                for job in jobs:  # the driver first: it fails fastest
                    _, err = job.communicate()
                    if job.returncode:
                        raise subprocess.CalledProcessError(job.returncode, job.args, stderr=err)
            finally:
                for job in jobs:
                    if job.poll() is None:
                        job.kill()
                        job.wait()
            built = Path(tmp) / target.name
            subprocess.run(
                [compiler, "-shared", *objects, "-o", str(built), "-lm"],
                check=True,
                capture_output=True,
            )
            os.replace(built, target)
        return True


def clean_cache(keep_current: bool = True) -> list[Path]:
    """Delete compiled libraries of other malinv versions (or all of them).

    Returns the deleted paths. A process that has a library loaded keeps using it.
    """
    current = library_path()
    removed = []
    for path in sorted(cache_dir().glob(LIBRARY_GLOB)):
        if keep_current and path == current:
            continue
        path.unlink(missing_ok=True)
        path.with_suffix(".lock").unlink(missing_ok=True)
        removed.append(path)
    return removed


@dataclass(frozen=True)
class Model:
    """The loaded model: the C entry points (or None) and the CasADi functions.

    ``run`` is the library's ``malinv_run`` and ``ukf`` its ``malinv_ukf`` (ctypes,
    each taking a pointer to its :mod:`._abi` struct) when compiled; ``lib`` the
    library itself (for the helpers the tests call); ``functions`` maps each name of
    :func:`malinv.dynamics._abi.function_names` to a callable CasADi function
    (compiled, or the virtual machine's).
    """

    run: object | None
    functions: dict[str, ca.Function]
    library: Path | None
    compiled_here: bool = False
    ukf: object | None = None
    lib: ctypes.CDLL | None = None

    @property
    def driver(self) -> object | None:
        """The compiled integration driver (None in the virtual machine)."""
        return self.run


def _load(library: Path, compiled_here: bool = False) -> Model:
    lib = ctypes.CDLL(str(library))
    _abi.check(lib, str(library))
    _abi.declare(lib)
    run, ukf = lib.malinv_run, lib.malinv_ukf
    fns = {name: ca.external(PREFIX + name, str(library)) for name in _abi.function_names()}
    return Model(run, fns, library, compiled_here, ukf, lib)


def _fallback(reason: str) -> Model:
    warnings.warn(
        f"{reason}; running the model in CasADi's virtual machine (the same numbers, "
        "about 50 times slower). Install a C compiler (cc or gcc) for full speed.",
        MalinvWarning,
        stacklevel=3,
    )
    return Model(None, symbolic(), None)


@lru_cache(maxsize=1)
def load() -> Model:
    """The model, compiled when a C compiler is available (once per process)."""
    if os.environ.get("MALINV_NO_COMPILE"):
        return Model(None, symbolic(), None)
    library = library_path()
    compiled = False
    if not library.is_file():
        compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
        if not compiler:
            return _fallback("no C compiler found")
        try:
            compiled = _compile(library, compiler)
        except (OSError, subprocess.CalledProcessError) as exc:
            return _fallback(f"compiling the model failed ({exc})")
    try:
        return _load(library, compiled)
    except OSError as exc:
        return _fallback(f"loading the compiled model failed ({exc})")
