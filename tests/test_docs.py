"""The docs show what the code prints now: every generated block is current.

Each doc is checked block by block in a scratch folder of its own (``docs/generate.py``
renders the blocks in the doc's order, so a block may read a file an earlier one
wrote). The blocks that run a Monte Carlo (``malinv study --runs N``) take most of the
time: they are checked by the slow test, the rest by default.
"""

from __future__ import annotations

import difflib
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


def _generator():
    spec = importlib.util.spec_from_file_location("docs_generate", ROOT / "docs" / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


GEN = _generator()
DOCS = GEN.documents()


def _closing_fence(lines: list[str], start: int) -> int:
    return next(j for j in range(start + 1, len(lines)) if GEN.FENCE.match(lines[j]))


def segments(text: str) -> list[str]:
    """The generated blocks of a doc, each with its marker lines, in order."""
    lines = text.split("\n")
    out, i = [], 0
    while i < len(lines):
        if GEN.RUN.match(lines[i]):
            j = i
            while GEN.RUN.match(lines[j]):
                j += 1
            end = _closing_fence(lines, j)
        elif lines[i].strip() == "<!-- modules -->":
            end = _closing_fence(lines, i + 1)
        elif lines[i].strip() == "<!-- python -->":
            code_end = _closing_fence(lines, i + 1)
            marker = next(
                k for k in range(code_end, len(lines)) if lines[k].strip() == "<!-- output -->"
            )
            end = _closing_fence(lines, marker + 1)
        else:
            i += 1
            continue
        out.append("\n".join(lines[i : end + 1]))
        i = end + 1
    return out


def is_monte_carlo(segment: str) -> bool:
    """Whether a block runs ``malinv study`` with a number of runs."""
    commands = [m.group(1) for m in map(GEN.RUN.match, segment.split("\n")) if m]
    return any(c.startswith("study ") and "--runs" in c for c in commands)


def _check(doc: Path, monte_carlo: bool) -> None:
    chosen = [
        s for s in segments(doc.read_text(encoding="utf-8")) if is_monte_carlo(s) is monte_carlo
    ]
    if not chosen:
        pytest.skip(f"{doc.name} has no such block")
    text = "\n\n".join(chosen)
    with GEN.scratch():
        fresh = GEN.render(text)
    diff = difflib.unified_diff(text.split("\n"), fresh.split("\n"), "doc", "code", lineterm="")
    assert GEN.same_up_to_rounding(text, fresh), (
        f"{doc.name} is stale (python docs/generate.py):\n" + "\n".join(list(diff)[:30])
    )


@pytest.mark.parametrize(
    "doc, code, same",
    [
        ("alpha 2.99981 +/- 0.00212 mrad", "alpha 2.99981 +/- 0.00212 mrad", True),
        ("alpha 2.99981 +/- 0.00212 mrad", "alpha 2.99982 +/- 0.00211 mrad", True),
        ('"lower95": 0.002996314753030521', '"lower95": 0.0029963147530305666', True),
        ("+/- 2.12206490892025e-06", "+/- 2.1220649088995767e-06", True),
        ("+/- 2.12206490892025e-06", "+/- 2.1220651e-06", False),
        ("0.002999806589837995", "0.002999809589837995", False),
        ("phase 0.00404 rad", "phase 0.00397 rad", False),
        ("38 model evaluations", "48 model evaluations", False),
        ("1.5e-07 in", "1.6e-07 in", True),
        ("1.5e-07 in", "1.8e-07 in", False),
        ("converged (1 local fit)", "converged (2 local fits)", False),
        ("p < 0.05", "p > 0.05", False),
    ],
)
def test_a_doc_matches_up_to_the_last_digit_of_its_numbers(doc, code, same):
    assert GEN.same_up_to_rounding(doc, code) is same


def test_every_generated_block_of_every_doc_is_checked():
    """The split finds each marked block once (a run of ``<!-- malinv: -->`` lines is
    one block; ``<!-- python -->`` and ``<!-- modules -->`` one each), and each is
    checked by one of the two tests below."""
    assert DOCS, "no doc has generated blocks"
    for doc in DOCS:
        lines = doc.read_text(encoding="utf-8").split("\n")
        runs = sum(
            1 for k, line in enumerate(lines)
            if GEN.RUN.match(line) and not (k and GEN.RUN.match(lines[k - 1]))
        )  # fmt: skip
        marked = sum(line.strip() in ("<!-- python -->", "<!-- modules -->") for line in lines)
        assert len(segments("\n".join(lines))) == runs + marked > 0, doc.name


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_the_blocks_of_a_doc_are_current(doc):
    _check(doc, monte_carlo=False)


@pytest.mark.slow
@pytest.mark.parametrize(
    "doc", [d for d in DOCS if any(map(is_monte_carlo, segments(d.read_text())))],
    ids=lambda p: p.name,
)  # fmt: skip
def test_the_monte_carlo_blocks_of_a_doc_are_current(doc):
    _check(doc, monte_carlo=True)


def test_a_stale_example_fails_the_check():
    doc = "Text.\n<!-- malinv: --version -->\n```text\n$ malinv --version\nmalinv 0.0.1\n```\n"
    with GEN.scratch():
        fresh = GEN.render(doc)
    assert fresh != doc and "malinv 0.0.1" not in fresh
    with GEN.scratch():
        assert GEN.render(fresh) == fresh
    code = "<!-- python -->\n```python\nprint(6 * 7)\n```\n<!-- output -->\n```text\n41\n```\n"
    with GEN.scratch():
        assert "42" in GEN.render(code)


def _below(graph: dict[str, set[str]], module: str) -> set[str]:
    """Every malinv module that ``module`` imports, directly or through others."""
    seen: set[str] = set()
    todo = [module]
    while todo:
        for dep in graph[todo.pop()] - seen:
            seen.add(dep)
            todo.append(dep)
    return seen


def test_the_module_map_in_design_md_names_every_module():
    text = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    block = text.split("<!-- modules -->", 1)[1].split("```")[1]
    assert block.strip() == GEN.module_map()  # current (the stale check says so too)
    for path in sorted((ROOT / "src" / "malinv").rglob("*.py")):
        if path.name != "__init__.py":
            assert f" {path.name} " in block, path


def test_the_layers_import_one_way():
    graph = GEN.module_imports()
    fit, flt = "estimation.fitting", "estimation.filtering"
    assert fit not in _below(graph, flt) and flt not in _below(graph, fit)
    for module in ("presentation.reports", "presentation.plots"):
        assert not any(d.startswith(("estimation", "planning", "batch")) for d in graph[module])
    importers = {m for m, deps in graph.items() if "cli" in deps}
    assert importers == {"_entry"}  # the command line is imported by the script's start alone
