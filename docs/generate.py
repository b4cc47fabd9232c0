"""Regenerate every command output and Python example output shown in docs/.

Run ``python docs/generate.py`` from anywhere (``--check`` only reports stale blocks
and exits 1 if there are any, a block being stale when its words or its numbers beyond
their last written digit differ, :func:`same_up_to_rounding`; ``tests/test_docs.py``
runs the check). The docs mark
what is generated:

- a line ``<!-- malinv: ARGS -->`` (one or more in a row) before a fenced block: the
  block becomes ``$ malinv ARGS`` and what the command printed (stdout, then stderr),
  with ``[exit N]`` after a non-zero exit;
- a fenced ``python`` block preceded by ``<!-- python -->`` and followed by
  ``<!-- output -->`` and a fenced block: that block becomes what the code printed;
- a line ``<!-- modules -->`` before a fenced block: the block becomes the module map
  of ``src/malinv`` drawn from the code's imports (:func:`module_map`).

Commands and code run in a scratch folder holding a copy of ``data/``, so relative
paths like ``data/track_5rps.csv`` work and nothing is written into the repository,
one after another in the order of the doc (a later block can read an earlier one's
file). The one exception is ``{figures}`` in a command, which stands for
``docs/figures`` when generating (the doc shows ``docs/figures``, in the command and in
what it prints) and for a scratch folder when checking: that is how the figures in the
docs are drawn. Help texts are
rendered at 100 columns. Wall times (``"seconds": ...`` in JSON) are shown as ``…``:
they are the only thing that differs between runs.
"""

from __future__ import annotations

import ast
import contextlib
import io
import os
import re
import shlex
import shutil
import sys
import tempfile
from pathlib import Path

# One BLAS thread, as in the tests (tests/conftest.py), set before numpy loads: the last
# digits of a full-precision float depend on the BLAS's summation order, which depends
# on its thread count, and the check must see the digits the doc shows.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_name] = "1"

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
FENCE = re.compile(r"^```")
RUN = re.compile(r"^<!-- malinv: (.*) -->$")
SRC = ROOT / "src" / "malinv"
FOUNDATION = "foundation"  # the top-level modules every layer may use
VOLATILE = [(re.compile(r'("seconds": )[-0-9.e+]+'), r"\1…")]


def _normalise(text: str) -> str:
    for pattern, repl in VOLATILE:
        text = pattern.sub(repl, text)
    return "\n".join(line.rstrip() for line in text.strip("\n").splitlines())


FIGURES = {"dir": None}


def _run_cli(args: str) -> str:
    from malinv.cli import main

    out, err = io.StringIO(), io.StringIO()
    target = FIGURES["dir"] or Path.cwd() / "figures"
    target.mkdir(parents=True, exist_ok=True)
    argv = [a.replace("{figures}", str(target)) for a in shlex.split(args)]
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # --help, --version
            code = exc.code or 0
    shown = args.replace("{figures}", "docs/figures")
    printed = (out.getvalue() + err.getvalue()).replace(str(target), "docs/figures")
    text = f"$ malinv {shown}\n{printed}"
    if code:
        text += f"[exit {code}]\n"
    return _normalise(text)


def _run_python(code: str) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            exec(compile(code, "<doc>", "exec"), {"__name__": "__doc__"})
        except Exception as exc:  # never written into a doc: the block must be fixed
            raise RuntimeError(
                f"a Python block failed ({type(exc).__name__}: {exc}):\n{code}"
            ) from exc
    return _normalise(out.getvalue())


def module_imports() -> dict[str, set[str]]:
    """Every module of ``src/malinv`` (dotted, without ``malinv.``) and the malinv
    modules it imports: at the top, inside functions or for type checkers alike."""
    modules = {}
    for path in sorted(SRC.rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        package = parts[:-1]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts) or "__init__"] = (path, package)
    graph = {}
    for name, (path, package) in modules.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            targets = []
            if isinstance(node, ast.ImportFrom) and node.level:
                base = package[: len(package) - node.level + 1]
                stem = ".".join([*base, *([node.module] if node.module else [])])
                targets = [f"{stem}.{a.name}" if stem else a.name for a in node.names]
                targets = [t if t in modules else stem for t in targets]
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("malinv."):
                stem = node.module.removeprefix("malinv.")
                targets = [f"{stem}.{a.name}" if f"{stem}.{a.name}" in modules else stem
                           for a in node.names]  # fmt: skip
            elif isinstance(node, ast.Import):
                targets = [a.name.removeprefix("malinv.") for a in node.names]
            found.update(t for t in targets if t in modules and t != name)
        graph[name] = found
    return graph


def module_map() -> str:
    """The layers (packages, and the top-level modules batch and cli) from the command
    line down, each with the layers it imports, then every module with the malinv
    modules it imports. A layer's floor is one above the highest it imports, so every
    arrow points down the page (an import cycle between layers is an error); the
    facade (``__init__``, which imports its names on first use) and the packages'
    ``__init__`` files are left out."""
    every = module_imports()
    inits = {m for m in every if any(o.startswith(m + ".") for o in every)} | {"__init__"}
    graph = {m: d - inits for m, d in every.items() if m not in inits}

    def below(module: str) -> set[str]:
        deps = set(graph[module])
        for d in graph[module]:
            deps |= below(d)
        return deps

    # A top-level module that uses only top-level modules is the foundation; another
    # (batch, the command line) is a layer of its own.
    top = {m for m in graph if "." not in m}
    found = {m for m in top if below(m) <= top}

    def _layer(module: str) -> str:
        return FOUNDATION if module in found else module.split(".")[0]

    packages = {_layer(m) for m in graph}
    arrows = {p: set() for p in packages}
    for module, deps in graph.items():
        arrows[_layer(module)].update(_layer(d) for d in deps if _layer(d) != _layer(module))
    floor: dict[str, int] = {}

    def height(p: str, seen: tuple = ()) -> int:
        if p in seen:
            raise ValueError(f"import cycle between the packages {' -> '.join([*seen, p])}")
        if p not in floor:
            floor[p] = 1 + max((height(q, (*seen, p)) for q in arrows[p]), default=-1)
        return floor[p]

    order = sorted(packages, key=lambda p: (-height(p), p))

    def label(p: str) -> str:
        return p if p == FOUNDATION else p + ("/" if (SRC / p).is_dir() else ".py")

    def wrapped(text: str, indent: int) -> list[str]:
        out = []
        while len(text) > 96:
            cut = text.rindex(", ", 0, 96) + 1
            out.append(text[:cut])
            text = " " * indent + text[cut + 1 :]
        return [*out, text]

    lines = ["layer          floor  imports"]
    for p in order:
        below = ", ".join(label(q) for q in sorted(arrows[p], key=lambda q: (-floor[q], q)))
        lines += wrapped(f"{label(p):<14} {floor[p]:>5}  {below or '-'}", 22)
    for p in order:
        members = sorted(m for m in graph if _layer(m) == p)
        lines.append("")
        if members != [p]:
            lines.append(label(p) + (" (top-level modules)" if p == FOUNDATION else ""))
        for module in members:
            name = module.split(".", 1)[-1] + ".py"
            lines += wrapped(f"  {name:<15} -> {', '.join(sorted(graph[module])) or '-'}", 21)
    return "\n".join(lines)


def _block_end(lines: list[str], start: int) -> int:
    """Index of the closing fence of the block that opens at ``start``."""
    for j in range(start + 1, len(lines)):
        if FENCE.match(lines[j]):
            return j
    raise ValueError(f"unclosed code block at line {start + 1}")


def render(text: str) -> str:
    """The doc ``text`` with every generated block recomputed."""
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    while i < len(lines):
        commands = []
        while i < len(lines) and RUN.match(lines[i]):
            commands.append(RUN.match(lines[i]).group(1))
            out.append(lines[i])
            i += 1
        if commands:
            if i >= len(lines) or not FENCE.match(lines[i]):
                raise ValueError(f"line {i + 1}: a '<!-- malinv: -->' must precede a code block")
            end = _block_end(lines, i)
            body = "\n".join(_run_cli(c) for c in commands)
            out += [lines[i], *body.split("\n"), lines[end]]
            i = end + 1
            continue
        if lines[i].strip() == "<!-- modules -->":
            out.append(lines[i])
            end = _block_end(lines, i + 1)
            out += [lines[i + 1], *module_map().split("\n"), lines[end]]
            i = end + 1
            continue
        if lines[i].strip() == "<!-- python -->":
            out.append(lines[i])
            start = i + 1
            end = _block_end(lines, start)
            code = "\n".join(lines[start + 1 : end])
            out += lines[start : end + 1]
            i = end + 1
            while i < len(lines) and lines[i].strip() != "<!-- output -->":
                out.append(lines[i])
                i += 1
            out.append(lines[i])
            start = i + 1
            end = _block_end(lines, start)
            out += [lines[start], *_run_python(code).split("\n"), lines[end]]
            i = end + 1
            continue
        out.append(lines[i])
        i += 1
    return "\n".join(out)


@contextlib.contextmanager
def scratch():
    """Run in a scratch folder with a copy of data/, help at 100 columns."""
    old_cwd, old_cols = os.getcwd(), os.environ.get("COLUMNS")
    with tempfile.TemporaryDirectory() as tmp:
        shutil.copytree(ROOT / "data", Path(tmp) / "data")
        os.chdir(tmp)
        os.environ["COLUMNS"] = "100"
        try:
            yield Path(tmp)
        finally:
            os.chdir(old_cwd)
            if old_cols is None:
                os.environ.pop("COLUMNS", None)
            else:
                os.environ["COLUMNS"] = old_cols


def documents() -> list[Path]:
    """The docs with generated blocks."""
    return sorted(
        p
        for p in [*DOCS.glob("*.md"), ROOT / "README.md"]
        if any(
            mark in p.read_text(encoding="utf-8")
            for mark in ("<!-- malinv:", "<!-- python -->", "<!-- modules -->")
        )
    )


def stale() -> list[str]:
    """Names of the docs whose generated blocks differ from what the code prints."""
    found = []
    with scratch():
        for path in documents():
            text = path.read_text(encoding="utf-8")
            if not same_up_to_rounding(text, render(text)):
                found.append(path.name)
    return found


NUMBER = re.compile(r"(\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)")


def _last_place(number: str) -> float:
    """The value of one unit in the last digit written (``"0.00404"``: 1e-5)."""
    mantissa, _, exponent = number.lower().partition("e")
    decimals = len(mantissa.partition(".")[2])
    return 10.0 ** (int(exponent or 0) - decimals)


def _significant(number: str) -> int:
    """How many significant digits ``number`` is written with."""
    digits = number.lower().partition("e")[0].replace(".", "").lstrip("0")
    return len(digits)


FULL_PRECISION = 12  # significant digits from which a number is a float printed in full
FULL_RELATIVE = 1e-9


def same_up_to_rounding(doc: str, code: str) -> bool:
    """Whether the code prints the doc's text, up to the last digit of its numbers.

    The words must be the same; each number may differ from the doc's by one unit in
    its last written digit, and a float printed in full (12 significant digits or more)
    by 1e-9 relative: the last digits of a floating-point result depend on the BLAS's
    kernels and the CPU (a sum's order; a standard error through a pseudo-inverse of
    condition 1e5 moves at 1e-11), and a value that rounds near a half may print
    either way. A count (38 against 48) or a digit further up is a difference."""
    if doc == code:
        return True
    a, b = NUMBER.split(doc), NUMBER.split(code)
    if len(a) != len(b):
        return False
    for k, (x, y) in enumerate(zip(a, b, strict=True)):
        if x == y:
            continue
        if k % 2 == 0:  # the text between numbers
            return False
        fx, fy = float(x), float(y)
        tolerance = 1.5 * max(_last_place(x), _last_place(y))
        if min(_significant(x), _significant(y)) >= FULL_PRECISION:
            tolerance = max(tolerance, FULL_RELATIVE * abs(fx))
        if abs(fx - fy) > tolerance:
            return False
    return True


def main(argv: list[str]) -> int:
    if "--check" in argv:
        bad = stale()
        for name in bad:
            print(f"stale: {name}")
        return 1 if bad else 0
    FIGURES["dir"] = DOCS / "figures"
    try:
        with scratch():
            for path in documents():
                text = path.read_text(encoding="utf-8")
                new = render(text)
                if new != text:
                    path.write_text(new, encoding="utf-8")
                    print(f"updated {path.relative_to(ROOT)}")
    finally:
        FIGURES["dir"] = None
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
