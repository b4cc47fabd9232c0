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
