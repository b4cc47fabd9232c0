"""Write a generated block into a doc: the text between ``<!-- begin: NAME -->`` and
``<!-- end: NAME -->`` is replaced, the rest of the file kept."""

from __future__ import annotations

from pathlib import Path


def replace_block(path: Path, name: str, text: str) -> None:
    """Replace the block ``name`` of ``path`` with ``text`` (the markers must exist)."""
    begin, end = f"<!-- begin: {name} -->", f"<!-- end: {name} -->"
    doc = path.read_text(encoding="utf-8")
    if begin not in doc or end not in doc:
        raise SystemExit(f"{path}: no {begin} ... {end} block")
    head, _, rest = doc.partition(begin)
    _, _, tail = rest.partition(end)
    path.write_text(f"{head}{begin}\n{text}\n{end}{tail}", encoding="utf-8")


def main(argv: list[str]) -> int:
    """``python benchmarks/docblock.py DOC NAME SCRIPT [ARGS...]``: run a benchmark
    script, print its output, and write it (fenced) into the block NAME of DOC."""
    import subprocess
    import sys

    doc, name, *command = argv
    out = subprocess.run([sys.executable, *command], capture_output=True, text=True, check=True)
    print(out.stdout, end="")
    replace_block(Path(doc), name, f"```text\n{out.stdout.rstrip()}\n```")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv[1:]))
