"""Build the CasADi model once, compile it to C once, and cache the result on disk.

The generated C does not depend on the missile or the track (those arrive as data),
so one shared library serves every call. It holds the model's step functions, the
integration driver (``_driver.c``) that loops them, and the right-hand side. It is
keyed by a hash of everything the C code depends on and kept in
``$MALINV_CACHE_DIR`` (default ``~/.cache/malinv``). Libraries of other malinv
versions stay (``malinv cache clean`` removes them); a lock file makes concurrent
processes compile once while the others wait, and the finished library is moved into
place atomically, so a reader never sees half of one.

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
from . import model

# The step functions, in the order of the driver's table (``MALINV_STEPS``): name,
# whether built for the ideal stand, sensitivity variant (None for the plain step).
STEP_FUNCTIONS = (
    ("step", False, None),
    ("step_ideal", True, None),
    ("sens5", False, "sens5"),
    ("sens5_ideal", True, "sens5"),
    ("sens2_ideal", True, "sens2"),
)
RHS_FUNCTIONS = (("rhs", False), ("rhs_ideal", True))
PREFIX = "malinv_"
_FLAGS = ("-O1", "-fPIC", "-shared")
LIBRARY_GLOB = "malinv_model_*.so"


def variant_of(name: str) -> str | None:
    """The sensitivity variant (``"sens5"``, ``"sens2"``) of a step function, or None."""
    return next(v for n, _, v in STEP_FUNCTIONS if n == name)


def cache_dir() -> Path:
    """Directory holding compiled model libraries."""
    env = os.environ.get("MALINV_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "malinv"


@lru_cache(maxsize=1)
def symbolic() -> dict[str, ca.Function]:
    """The model's CasADi functions by driver name (built once per process)."""
    built = {ideal: model.build_functions(ideal) for ideal in (False, True)}
    out: dict[str, ca.Function] = {}
    for name, ideal, variant in STEP_FUNCTIONS:
        out[name] = built[ideal][variant or "step"]
    for name, ideal in RHS_FUNCTIONS:
        out[name] = built[ideal]["rhs"]
    return out


def _driver_source() -> str:
    return resources.files("malinv.dynamics").joinpath("_driver.c").read_text(encoding="utf-8")


def library_path() -> Path:
    """Cache path of the compiled model, keyed by everything the C code depends on."""
    here = Path(__file__).parent
    digest = hashlib.sha256()
    for module in ("model.py", "_tableau.py", "_compiled.py", "_driver.c"):
        digest.update((here / module).read_bytes())
    digest.update(f"{ca.__version__} {_FLAGS} {sys.platform}".encode())
    return cache_dir() / f"malinv_model_{digest.hexdigest()[:16]}.so"


def _source() -> str:
    gen = ca.CodeGenerator("malinv_model.c", {"with_header": False})
    for name, fn in symbolic().items():
        gen.add(
            ca.Function(PREFIX + name, fn.sx_in(), fn.call(fn.sx_in()), fn.name_in(), fn.name_out())
        )
    return gen.dump() + "\n" + _driver_source()


def _compile(target: Path, compiler: str) -> bool:
    """Compile into ``target``, atomically, unless another process already has.

    Returns whether this process compiled it.
    """
    import fcntl

    target.parent.mkdir(parents=True, exist_ok=True)
    with open(target.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one builder; the others wait, then load
        if target.is_file():
            return False
        with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
            c_file = Path(tmp) / "malinv_model.c"
            c_file.write_text(_source())
            built = Path(tmp) / target.name
            subprocess.run(
                [compiler, *_FLAGS, str(c_file), "-o", str(built), "-lm"],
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
    """The loaded model: the C driver (or None) and the CasADi functions.

    ``driver`` is the library's ``malinv_run`` and ``ukf`` its ``malinv_ukf`` (ctypes)
    when compiled; ``functions``
    maps each name of ``STEP_FUNCTIONS`` and ``RHS_FUNCTIONS`` to a callable CasADi
    function (compiled, or the virtual machine's).
    """

    driver: object | None
    functions: dict[str, ca.Function]
    library: Path | None
    compiled_here: bool = False
    ukf: object | None = None


def _load(library: Path, compiled_here: bool = False) -> Model:
    lib = ctypes.CDLL(str(library))
    run = lib.malinv_run
    ptr, i64p = ctypes.c_void_p, ctypes.POINTER(ctypes.c_longlong)
    run.argtypes = [
        ctypes.c_int, ctypes.c_int, ptr, ptr, ptr, ctypes.c_int, ptr, ptr, ptr, ptr, ptr,
        ctypes.c_int, ctypes.c_int, ctypes.c_double, ctypes.c_double, ctypes.c_longlong,
        ptr, ptr, i64p,
    ]  # fmt: skip
    run.restype = ctypes.c_int
    ukf = lib.malinv_ukf
    i32, f64, i32p = ctypes.c_int, ctypes.c_double, ctypes.POINTER(ctypes.c_int)
    ukf.argtypes = [
        i32, i32, i32, ptr, ptr, f64, ptr, ptr, ptr, ptr, ptr, ptr, ptr, ptr, ptr, i32, ptr,
        ptr, f64, f64, f64, ctypes.c_longlong, ptr, ptr, ptr, ptr, ptr, ptr, ptr, ptr, ptr,
        i32p, i64p,
    ]  # fmt: skip
    ukf.restype = ctypes.c_int
    if lib.malinv_n_step_functions() != len(STEP_FUNCTIONS):
        raise OSError(f"{library}: the driver's step table does not match")
    names = [name for name, *_ in STEP_FUNCTIONS] + [name for name, _ in RHS_FUNCTIONS]
    fns = {name: ca.external(PREFIX + name, str(library)) for name in names}
    return Model(run, fns, library, compiled_here, ukf)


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
