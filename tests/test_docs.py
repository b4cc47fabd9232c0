"""The docs show what the code prints now: every generated block is current."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).parents[1]


def _generator():
    spec = importlib.util.spec_from_file_location("docs_generate", ROOT / "docs" / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_generated_block_in_the_docs_is_current():
    gen = _generator()
    assert gen.documents(), "no doc has generated blocks"
    assert gen.stale() == [], "run: python docs/generate.py"


def test_a_stale_example_fails_the_check():
    gen = _generator()
    doc = "Text.\n<!-- malinv: --version -->\n```text\n$ malinv --version\nmalinv 0.0.1\n```\n"
    with gen.scratch():
        fresh = gen.render(doc)
    assert fresh != doc and "malinv 0.0.1" not in fresh
    with gen.scratch():
        assert gen.render(fresh) == fresh
    code = "<!-- python -->\n```python\nprint(6 * 7)\n```\n<!-- output -->\n```text\n41\n```\n"
    with gen.scratch():
        assert "42" in gen.render(code)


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
    gen = _generator()
    text = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    block = text.split("<!-- modules -->", 1)[1].split("```")[1]
    assert block.strip() == gen.module_map()  # current (the stale check says so too)
    for path in sorted((ROOT / "src" / "malinv").rglob("*.py")):
        if path.name != "__init__.py":
            assert f" {path.name} " in block, path


def test_the_layers_import_one_way():
    graph = _generator().module_imports()
    fit, flt = "estimation.fitting", "estimation.filtering"
    assert fit not in _below(graph, flt) and flt not in _below(graph, fit)
    for module in ("presentation.reports", "presentation.plots"):
        assert not any(d.startswith(("estimation", "planning", "batch")) for d in graph[module])
    importers = {m for m, deps in graph.items() if "cli" in deps}
    assert importers == {"_entry"}  # the command line is imported by the script's start alone
