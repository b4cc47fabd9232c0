"""The one description of the compiled parts' interface.

The driver's entry points take one struct each (:class:`RunArgs`, :class:`UkfArgs`),
defined here as ``ctypes.Structure`` classes. The C text of those structs, of the
tables of generated functions and of the integration scheme's tableau is written
from these definitions (:func:`header`) and compiled in front of ``_driver.c``, so
the two sides cannot drift apart; the library also reports its structs' sizes and
field offsets, and :func:`check` compares them with these when it is loaded.

Tables of generated functions (in the order of the C tables):

- :data:`STEPS`: monolithic CasADi steps (the state, and the sensitivities along
  fixed directions), for the stands of :data:`malinv.dynamics.model.STANDS`;
- :data:`TANGENTS`: for the driver's own loop of the scheme's stages (any set of
  directions), the right-hand side with its derivative along 1, 2, 4 or 8 directions
  (:data:`CHUNKS`), per stand;
- :data:`RHS`: the right-hand side alone, per stand (derived outputs).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

from . import _tableau, model

PREFIX = "malinv_"
STAND_ORDER = tuple(model.STANDS)  # balanced, undamped, general
LOOP_STANDS = ("undamped", "general")  # the stands the stage loop serves
CHUNKS = (8, 4, 2, 1)  # directions per tangent call, largest first
MAX_DIR = model.N_SENS


@dataclass(frozen=True)
class Step:
    """A monolithic step function: its name, stand and sensitivity directions."""

    name: str
    stand: str
    directions: tuple[str, ...]


STEPS = (
    Step("step_balanced", "balanced", ()),
    Step("step_undamped", "undamped", ()),
    Step("step", "general", ()),
    Step("sens2_balanced", "balanced", ("alpha", "spin")),
    Step("sens4_balanced", "balanced", ("alpha", "spin", "ignition_time", "thrust_scale")),
)


def tangent_name(stand: str, k: int) -> str:
    """Name of the right-hand side with ``k`` tangents on ``stand``."""
    return f"tangent{k}_{stand}"


TANGENTS = tuple((tangent_name(s, k), s, k) for s in LOOP_STANDS for k in CHUNKS)
RHS = tuple((f"rhs_{s}", s) for s in STAND_ORDER)
START = "start"  # model.start_function: the start models' algebra


def function_names() -> list[str]:
    """Every generated function of the library, unprefixed."""
    return [s.name for s in STEPS] + [n for n, *_ in TANGENTS] + [n for n, _ in RHS] + [START]


# --------------------------------------------------------------------------- structs

_PTR = ctypes.c_void_p
_I64 = ctypes.c_longlong
_INT = ctypes.c_int
_F64 = ctypes.c_double

# (field, ctypes type, C declaration); pointers are void* to ctypes and typed in C.
RUN_FIELDS = (
    ("step", _INT, "int"),  # index in STEPS, or -1: the stage loop on `stand`
    ("stand", _INT, "int"),  # index in LOOP_STANDS (the loop only)
    ("n_dir", _INT, "int"),  # sensitivity directions
    ("dir_param", _PTR, "const int *"),  # (n_dir) parameter each direction seeds, -1: none
    ("n_sets", _INT, "int"),
    ("n_const", _INT, "int"),
    ("z0", _PTR, "const double *"),  # (n_sets, 7 (1 + n_dir)) state, then S column-major
    ("p", _PTR, "const double *"),  # (n_sets, N_PARAM)
    ("c", _PTR, "const double *"),  # (n_sets, n_const)
    ("panel_offset", _PTR, "const long long *"),  # (n_sets + 1)
    ("panels", _PTR, "const double *"),  # (n_panels, N_STEP_DATA)
    ("sample_offset", _PTR, "const long long *"),  # (n_panels + 1)
    ("sample_f", _PTR, "const double *"),  # fraction of its panel
    ("sample_df", _PTR, "const double *"),  # d(fraction)/d(ignition time)
    ("mode", _INT, "int"),  # 0: nozzle X, Y; 1: the state
    ("ign_col", _INT, "int"),  # the ignition time's direction, or -1
    ("nozzle_z", _F64, "double"),
    ("max_turn", _F64, "double"),  # rad a substep
    ("max_rate", _F64, "double"),  # rad/s: a faster body has diverged
    ("max_steps", _I64, "long long"),  # substeps allowed in the whole call
    ("out", _PTR, "double *"),
    ("z_end", _PTR, "double *"),  # (n_sets, nz) or NULL
    ("cancel", _PTR, "volatile int *"),  # nonzero: stop (status CANCELLED)
    ("watch", _INT, "int"),  # nonzero: SIGINT and SIGTERM set *cancel during the call
    ("n_steps", _I64, "long long"),  # out: substeps taken
)

UKF_FIELDS = (
    ("step", _INT, "int"),  # a plain step of STEPS
    ("n", _INT, "int"),  # state dimension
    ("n_samples", _INT, "int"),
    ("n_const", _INT, "int"),
    ("n_knots", _INT, "int"),
    ("t", _PTR, "const double *"),  # (N) s
    ("meas", _PTR, "const double *"),  # (N, 2) m; NaN: a dropout
    ("t_start", _F64, "double"),  # time of the prior
    ("x0", _PTR, "const double *"),
    ("P0", _PTR, "const double *"),
    ("q_ref0", _PTR, "const double *"),
    ("q_rate", _PTR, "const double *"),  # (n, n) process noise per second
    ("q_floor", _PTR, "const double *"),  # (n) process noise per step
    ("R", _PTR, "const double *"),  # (2, 2) m^2
    ("layout", _PTR, "const int *"),  # (N_LAYOUT) state index of a, b, extras; -1: fixed
    ("fixed", _PTR, "const double *"),  # (N_EXTRAS) values of the extras not in the state
    ("c", _PTR, "const double *"),
    ("knots", _PTR, "const double *"),
    ("coeffs", _PTR, "const double *"),  # (n_knots + 1, N_STEP_DATA - 4)
    ("h_max", _F64, "double"),
    ("nozzle_z", _F64, "double"),
    ("max_turn", _F64, "double"),
    ("max_rate", _F64, "double"),
    ("max_steps", _I64, "long long"),  # substeps allowed in the whole call
    ("max_panels", _I64, "long long"),  # panels allowed between two samples
    ("ut", _PTR, "const double *"),  # Merwe's alpha, beta, kappa
    ("x_hist", _PTR, "double *"),  # (N, n)
    ("n_kept", _INT, "int"),  # elements of P kept per sample
    ("kept", _PTR, "const int *"),  # (n_kept) their row-major indices r n + c in P
    ("P_kept", _PTR, "double *"),  # (N, n_kept) those elements after each sample
    ("innov", _PTR, "double *"),
    ("S_hist", _PTR, "double *"),
    ("nis", _PTR, "double *"),
    ("x_end", _PTR, "double *"),
    ("P_end", _PTR, "double *"),
    ("q_end", _PTR, "double *"),
    ("cancel", _PTR, "volatile int *"),
    ("watch", _INT, "int"),
    ("fail", _INT, "int"),  # out: the sample of a failure
    ("n_steps", _I64, "long long"),  # out
)

# The filter's optional parameters, in the order of the layout codes after a, b.
UKF_EXTRAS = ("ignition_time", "thrust_scale", "offset_x", "offset_y", *model.UNBALANCE)
N_LAYOUT = 2 + len(UKF_EXTRAS)
UKF_MAX_STATE = 20


# The driver's helpers that have Python twins (the tests compare them): name, argument
# types, result type.
HELPERS = (
    ("malinv_qmul", (_PTR, _PTR, _PTR), None),  # (a, b, out): the Hamilton product
    ("malinv_qexp", (_PTR, _PTR), None),  # (e, q): the quaternion of a rotation vector
    ("malinv_qlog", (_PTR, _PTR), None),  # (q, e): its rotation vector
    ("malinv_xy", (_PTR, _PTR, _INT, _F64, _PTR), None),  # (x, S, n_dir, L, out)
    # (t0, t1, t_ign, knots, n_knots, coeffs, h_max, out, max_panels) -> count or -1
    ("malinv_make_panels", (_F64, _F64, _F64, _PTR, _INT, _PTR, _F64, _PTR, _I64), _I64),
    ("malinv_watch", (_PTR,), _INT),  # (flag): route SIGINT and SIGTERM to it
    ("malinv_unwatch", (), None),  # and back
)


class RunArgs(ctypes.Structure):
    """Arguments of ``malinv_run`` (fields: :data:`RUN_FIELDS`)."""

    _fields_ = [(name, kind) for name, kind, _ in RUN_FIELDS]


class UkfArgs(ctypes.Structure):
    """Arguments of ``malinv_ukf`` (fields: :data:`UKF_FIELDS`)."""

    _fields_ = [(name, kind) for name, kind, _ in UKF_FIELDS]


STRUCTS = (("malinv_run_args", RunArgs, RUN_FIELDS), ("malinv_ukf_args", UkfArgs, UKF_FIELDS))

# Status codes of the entry points: C name, code, meaning.
STATUS = (
    ("OK", 0, "ok"),
    ("NOT_FINITE", 1, "a state became non-finite"),
    ("TOO_MANY_STEPS", 2, "more substeps than the call allows"),
    ("EVAL_FAILED", 3, "a step failed to evaluate"),
    ("BAD_ARGUMENTS", 4, "bad arguments"),
    ("NOT_POSITIVE_DEFINITE", 5, "the covariance lost positive definiteness"),
    ("SINGULAR_INNOVATION", 6, "the innovation covariance is singular"),
    ("CANCELLED", 7, "cancelled"),
    ("NO_MEMORY", 8, "out of memory"),
    ("TOO_FAST", 9, "the body turns faster than the step control allows"),
    ("TOO_MANY_PANELS", 10, "too many panels between two samples"),
)
CODE = {name: code for name, code, _ in STATUS}


def _c_array(kind: str, name: str, values: list) -> str:
    body = ", ".join(repr(float(v)) if kind == "double" else str(int(v)) for v in values)
    return f"static const {kind} {name}[{max(len(values), 1)}] = {{{body or '0'}}};"


def _tableau_text() -> str:
    """The scheme's stages as sparse rows: stages 0-11, f(x_next) (row B), 13-15."""
    rows = [*_tableau.A, tuple((j, b) for j, b in enumerate(_tableau.B) if b), *_tableau.A_EXTRA]
    nodes = [*_tableau.C, 1.0, *_tableau.C_EXTRA]
    start = [0]
    for row in rows:
        start.append(start[-1] + len(row))
    lines = [
        f"#define MALINV_NSTAGE {len(rows)}",
        f"#define MALINV_NEXT_STAGE {len(_tableau.A)}  /* f at the end of the step */",
        _c_array("double", "MALINV_TC", nodes),
        _c_array("int", "MALINV_TA_START", start),
        _c_array("int", "MALINV_TA_J", [j for row in rows for j, _ in row]),
        _c_array("double", "MALINV_TA_V", [v for row in rows for _, v in row]),
        f"#define MALINV_ND_ROWS {len(_tableau.D)}",
        f"#define MALINV_ND_TERMS {len(_tableau.D[0])}",
        _c_array("int", "MALINV_TD_J", [j for row in _tableau.D for j, _ in row]),
        _c_array("double", "MALINV_TD_V", [v for row in _tableau.D for _, v in row]),
    ]
    return "\n".join(lines)


def _struct_text(c_name: str, fields: tuple) -> str:
    body = "\n".join(
        f"    {decl}{'' if decl.endswith('*') else ' '}{name};" for name, _, decl in fields
    )
    return f"typedef struct {{\n{body}\n}} {c_name};"


def _layout_text() -> str:
    """``malinv_abi_layout(k, out, n)``: struct k's size, then each field's offset."""
    cases = []
    for k, (c_name, _, fields) in enumerate(STRUCTS):
        items = [f"sizeof({c_name})"] + [f"offsetof({c_name}, {f})" for f, *_ in fields]
        body = " ".join(f"if (n > {i}) out[{i}] = (long long){v};" for i, v in enumerate(items))
        cases.append(f"    if (which == {k}) {{ {body} return {len(items)}; }}")
    return (
        "int malinv_abi_layout(int which, long long *out, int n) {\n"
        + "\n".join(cases)
        + "\n    return -1;\n}"
    )


def _prototype(name: str) -> str:
    return (
        f"int {PREFIX}{name}(const casadi_real **arg, casadi_real **res, casadi_int *iw, "
        f"casadi_real *w, int mem);\n"
        f"int {PREFIX}{name}_work(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw, "
        "casadi_int *sz_w);"
    )


def header() -> str:
    """The C text compiled in front of ``_driver.c``: sizes, the tableau, the structs,
    the layout report and the tables of generated functions."""
    steps = ",\n".join(
        f"    {{{PREFIX}{s.name}, {PREFIX}{s.name}_work, {len(s.directions)}}}" for s in STEPS
    )
    loop = []
    for stand in LOOP_STANDS:
        names = [PREFIX + tangent_name(stand, k) for k in CHUNKS]
        loop.append(
            "    {{" + ", ".join(names) + "}, {" + ", ".join(n + "_work" for n in names) + "}}"
        )
    codes = "\n".join(f"#define MALINV_{name} {code}" for name, code, _ in STATUS)
    parts = [
        "/* Written by malinv.dynamics._abi from its definitions: do not edit. */",
        "#include <stddef.h>",
        "#define casadi_real double",
        "#define casadi_int long long int",
        f"#define MALINV_NX {model.N_STATE}",
        f"#define MALINV_NPARAM {model.N_PARAM}",
        f"#define MALINV_NDATA {model.N_STEP_DATA}",
        "#define MALINV_NDENSE 7",
        f"#define MALINV_MAX_DIR {MAX_DIR}",
        f"#define MALINV_NCHUNK {len(CHUNKS)}",
        f"#define MALINV_N_LAYOUT {N_LAYOUT}",
        f"#define MALINV_N_EXTRAS {len(UKF_EXTRAS)}",
        f"#define MALINV_UKF_MAX {UKF_MAX_STATE}",
        _c_array("int", "MALINV_CHUNKS", list(CHUNKS)),
        codes,
        _tableau_text(),
        *(_struct_text(c_name, fields) for c_name, _, fields in STRUCTS),
        _layout_text(),
        *(_prototype(name) for name in function_names()),
        "typedef int (*malinv_eval_t)(const casadi_real **, casadi_real **, casadi_int *, "
        "casadi_real *, int);",
        "typedef int (*malinv_work_t)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);",
        "static const struct { malinv_eval_t eval; malinv_work_t work; int n_dir; } "
        f"MALINV_STEPS[] = {{\n{steps}\n}};",
        f"#define MALINV_N_STEPS {len(STEPS)}",
        "static const struct { malinv_eval_t eval[MALINV_NCHUNK]; "
        "malinv_work_t work[MALINV_NCHUNK]; } MALINV_LOOP[] = {\n" + ",\n".join(loop) + "\n};",
        f"#define MALINV_N_LOOP {len(LOOP_STANDS)}",
        f"int malinv_n_step_functions(void) {{ return {len(STEPS)}; }}",
    ]
    return "\n\n".join(parts) + "\n"


def declare(lib: ctypes.CDLL) -> None:
    """Give the library's entry points and helpers their ctypes signatures."""
    for name, cls in (("malinv_run", RunArgs), ("malinv_ukf", UkfArgs)):
        fn = getattr(lib, name)
        fn.argtypes = [ctypes.POINTER(cls)]
        fn.restype = ctypes.c_int
    for name, args, result in HELPERS:
        fn = getattr(lib, name)
        fn.argtypes = list(args)
        fn.restype = result


def check(lib: ctypes.CDLL, source: str) -> None:
    """Compare the library's struct layouts and step table with these definitions.

    Raises
    ------
    OSError
        Naming ``source`` (the library) and the first difference.
    """
    report = lib.malinv_abi_layout
    report.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_longlong), ctypes.c_int]
    report.restype = ctypes.c_int
    for k, (c_name, cls, fields) in enumerate(STRUCTS):
        buf = (ctypes.c_longlong * (len(fields) + 1))()
        count = report(k, buf, len(buf))
        want = [ctypes.sizeof(cls)] + [getattr(cls, name).offset for name, *_ in fields]
        if count != len(want) or list(buf) != want:
            raise OSError(f"{source}: the compiled {c_name} does not match malinv's ({list(buf)})")
    if lib.malinv_n_step_functions() != len(STEPS):
        raise OSError(f"{source}: the driver's step table does not match malinv's")
