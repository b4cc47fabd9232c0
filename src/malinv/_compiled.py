"""Build the CasADi model once, compile it to C once, and cache the result on disk.

The generated C does not depend on the missile or the track (those arrive as data),
so one shared library serves every call. It is keyed by a hash of the generated
source and kept in ``$MALINV_CACHE_DIR`` (default ``~/.cache/malinv``). Without a C
compiler malinv falls back to CasADi's virtual machine: the same numbers, slower.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from functools import lru_cache
from pathlib import Path

import casadi as ca

from . import model

CHUNK = 128  # integrator steps per call of a compiled chunk function
BASE_NAMES = ("chunk", "chunk_sens", "rhs")
NAMES = BASE_NAMES + tuple(f"{name}_ideal" for name in BASE_NAMES)
_FLAGS = ("-O1", "-fPIC", "-shared")


def cache_dir() -> Path:
    """Directory holding compiled model libraries."""
    env = os.environ.get("MALINV_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "malinv"


def _symbolic() -> dict[str, ca.Function]:
    out: dict[str, ca.Function] = {}
    for suffix, ideal in (("", False), ("_ideal", True)):
        step, step_sens, rhs = model.build_functions(ideal)
        out["chunk" + suffix] = step.mapaccum("chunk" + suffix, CHUNK)
        out["chunk_sens" + suffix] = step_sens.mapaccum("chunk_sens" + suffix, CHUNK)
        out["rhs" + suffix] = ca.Function(
            "rhs" + suffix, rhs.sx_in(), rhs.call(rhs.sx_in()), rhs.name_in(), rhs.name_out()
        )
    return out


def _library_path() -> Path:
    """Cache path of the compiled model, keyed by everything the C code depends on."""
    here = Path(__file__).parent
    digest = hashlib.sha256()
    for module in ("model.py", "_tableau.py", "_compiled.py"):
        digest.update((here / module).read_bytes())
    digest.update(f"{ca.__version__} {CHUNK} {_FLAGS} {sys.platform}".encode())
    return cache_dir() / f"malinv_model_{digest.hexdigest()[:16]}.so"


def _compile(target: Path, compiler: str) -> None:
    gen = ca.CodeGenerator("malinv_model.c", {"with_header": False})
    for fn in _symbolic().values():
        gen.add(fn)
    source = gen.dump()
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        c_file = Path(tmp) / "malinv_model.c"
        c_file.write_text(source)
        built = Path(tmp) / target.name
        subprocess.run(
            [compiler, *_FLAGS, str(c_file), "-o", str(built), "-lm"],
            check=True,
            capture_output=True,
        )
        os.replace(built, target)  # atomic: concurrent builders agree on the result
    for old in target.parent.glob("malinv_model_*.so"):
        if old != target:  # libraries of other malinv versions (loaded copies stay valid)
            old.unlink(missing_ok=True)


@lru_cache(maxsize=1)
def functions() -> dict[str, ca.Function]:
    """The model's functions, compiled when a C compiler is available.

    Returns
    -------
    dict
        ``chunk``: ``(x0, p, c, D) -> X`` over ``CHUNK`` steps;
        ``chunk_sens``: the same with sensitivities; ``rhs``: ``(x, t, p, c, d)``;
        and each with the suffix ``_ideal`` for constants that pass
        :func:`malinv.model.is_ideal`.
    """
    if os.environ.get("MALINV_NO_COMPILE"):
        return _symbolic()
    library = _library_path()
    if not library.is_file():
        compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
        if not compiler:
            return _symbolic()
        try:
            _compile(library, compiler)
        except (OSError, subprocess.CalledProcessError) as exc:
            warnings.warn(
                f"malinv: compiling the model failed ({exc}); using CasADi's virtual machine",
                RuntimeWarning,
                stacklevel=2,
            )
            return _symbolic()
    return {name: ca.external(name, str(library)) for name in NAMES}
