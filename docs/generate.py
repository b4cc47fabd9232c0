"""Regenerate every command output and Python example output shown in docs/.

Run ``python docs/generate.py`` from anywhere (``--check`` only reports stale blocks
and exits 1 if there are any; ``tests/test_docs.py`` runs the check). The docs mark
what is generated:

- a line ``<!-- malinv: ARGS -->`` (one or more in a row) before a fenced block: the
  block becomes ``$ malinv ARGS`` and what the command printed (stdout, then stderr),
  with ``[exit N]`` after a non-zero exit;
- a fenced ``python`` block preceded by ``<!-- python -->`` and followed by
  ``<!-- output -->`` and a fenced block: that block becomes what the code printed.

Commands and code run in a scratch folder holding a copy of ``data/``, so relative
paths like ``data/track_5rps.csv`` work and nothing is written into the repository,
one after another in the order of the doc (a later block can read an earlier one's
file). The one exception is ``{figures}`` in a command, which stands for
``docs/figures`` when generating (the doc shows ``docs/figures``) and for a scratch
folder when checking: that is how the figures in the docs are drawn. Help texts are
rendered at 100 columns. Wall times (``"seconds": ...`` in JSON) are shown as ``…``:
they are the only thing that differs between runs.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import shutil
import sys
import tempfile
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
FENCE = re.compile(r"^```")
RUN = re.compile(r"^<!-- malinv: (.*) -->$")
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
    text = f"$ malinv {shown}\n{out.getvalue()}{err.getvalue()}"
    if code:
        text += f"[exit {code}]\n"
    return _normalise(text)


def _run_python(code: str) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            exec(compile(code, "<doc>", "exec"), {"__name__": "__doc__"})
        except Exception:  # the doc shows the error: it must be fixed, not hidden
            traceback.print_exc(file=out)
    return _normalise(out.getvalue())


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
        if "<!-- malinv:" in p.read_text(encoding="utf-8")
        or "<!-- python -->" in p.read_text(encoding="utf-8")
    )


def stale() -> list[str]:
    """Names of the docs whose generated blocks differ from what the code prints."""
    found = []
    with scratch():
        for path in documents():
            text = path.read_text(encoding="utf-8")
            if render(text) != text:
                found.append(path.name)
    return found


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
