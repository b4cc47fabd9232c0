"""The README's Python snippet runs from the repository's root, and again."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

ROOT = Path(__file__).parents[1]


def test_the_readme_snippet_runs_twice(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    code = re.search(r"From Python, for batch work:\n\n```python\n(.*?)```", text, re.S).group(1)
    (tmp_path / "data").symlink_to(ROOT / "data")
    monkeypatch.chdir(tmp_path)
    for _ in range(2):  # the second run resumes lot.csv (it used to fail: lot.csv exists)
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            exec(compile(code, "README.md", "exec"), {"__name__": "__readme__"})
        assert "malalignment DETECTED" in out.getvalue() and out.getvalue().endswith("PASS\n")
    rows = (tmp_path / "lot.csv").read_text().splitlines()
    assert len(rows) == 3 and all(",ok," in r for r in rows[1:])


def test_no_doc_cites_a_file_outside_the_repository():
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        assert "REPORT-NOTES" not in path.read_text(encoding="utf-8"), path.name
