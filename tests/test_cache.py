"""The compiled-model cache: built once, kept across versions, cleaned on request,
shared safely by processes that start together."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

LOAD = (
    "import json, malinv, numpy as np; from malinv.dynamics import _compiled;"
    "r = malinv.simulate('report-typical', 3e-3, 0.4, 5.0, t=np.linspace(0, 1, 11));"
    "m = _compiled.load();"
    "print(json.dumps({'compiled': m.compiled_here, 'driver': m.driver is not None,"
    " 'x': r.x.tolist()}))"
)


def _run(cache, code=LOAD, **env):
    return subprocess.run(
        [sys.executable, "-c", code],
        env=dict(os.environ, MALINV_CACHE_DIR=str(cache), **env),
        capture_output=True,
        text=True,
        check=True,
    )


@pytest.mark.slow
def test_four_processes_on_an_empty_cache_compile_once(tmp_path):
    import json

    cache = tmp_path / "cache"
    env = dict(os.environ, MALINV_CACHE_DIR=str(cache))
    procs = [
        subprocess.Popen([sys.executable, "-c", LOAD], env=env, stdout=subprocess.PIPE, text=True)
        for _ in range(4)
    ]
    outs = [json.loads(p.communicate()[0]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert sum(o["compiled"] for o in outs) == 1 and all(o["driver"] for o in outs)
    assert all(o["x"] == outs[0]["x"] for o in outs)
    libs = sorted(cache.glob("malinv_model_*.so"))
    assert len(libs) == 1
    # A second run loads it, and another version's library is kept, not deleted.
    other = cache / "malinv_model_0123456789abcdef.so"
    other.write_bytes(b"another version")
    stamp = libs[0].stat().st_mtime_ns
    assert json.loads(_run(cache).stdout)["compiled"] is False
    assert libs[0].stat().st_mtime_ns == stamp and other.exists()
    # malinv cache clean removes the other version only; --all removes everything.
    info = _run(cache, "import malinv.cli as c; c.main(['cache', 'info'])").stdout
    assert "(this version)" in info and other.name in info
    _run(cache, "import malinv.cli as c; c.main(['cache', 'clean'])")
    assert not other.exists() and libs[0].exists()
    _run(cache, "import malinv.cli as c; c.main(['cache', 'clean', '--all'])")
    assert not list(cache.glob("malinv_model_*.so"))


def test_the_cache_command_lists_and_cleans_what_is_there(tmp_path, monkeypatch, capsys):
    """``malinv cache info``, ``clean`` and ``clean --all`` on a cache folder laid out
    by hand (no compiling): the exact lines printed and the files left."""
    from malinv.cli import main
    from malinv.dynamics import _compiled

    cache = tmp_path / "cache"
    monkeypatch.setenv("MALINV_CACHE_DIR", str(cache))
    current = _compiled.library_path()
    assert current.parent == cache
    old = cache / "malinv_model_0123456789abcdef.so"
    assert main(["cache", "info"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        f"cache: {cache}",
        f"  (this version's {current.name} is not built yet)",
    ]
    cache.mkdir()
    current.write_bytes(b"\0" * 3 * 1024)
    old.write_bytes(b"\0" * 2100)
    old.with_suffix(".lock").write_text("")
    (cache / "notes.txt").write_text("not a library")
    assert main(["cache", "info"]) == 0
    listed = sorted([f"  {current.name}  3 kB (this version)", f"  {old.name}  2 kB"])
    assert capsys.readouterr().out.splitlines() == [f"cache: {cache}", *listed]
    assert main(["cache", "clean"]) == 0
    assert capsys.readouterr().out == f"removed {old}\n"
    assert sorted(p.name for p in cache.iterdir()) == [current.name, "notes.txt"]
    assert main(["cache", "clean", "--all"]) == 0
    assert capsys.readouterr().out == f"removed {current}\n"
    assert sorted(p.name for p in cache.iterdir()) == ["notes.txt"]


def test_without_a_compiler_the_fallback_warns_and_gives_the_same_numbers(tmp_path):
    import json

    code = (
        "import json, warnings, malinv, numpy as np;"
        "warnings.simplefilter('always');"
        "caught = [];"
        "warnings.showwarning = lambda m, c, *a, **k: caught.append((c.__name__, str(m)));"
        "r = malinv.simulate('report-typical', 3e-3, 0.4, 5.0, t=np.linspace(0, 1, 11));"
        "print(json.dumps({'warnings': caught, 'x': r.x.tolist()}))"
    )
    out = json.loads(_run(tmp_path / "empty", code, CC=str(tmp_path / "no-such-cc")).stdout)
    assert [c for c, _ in out["warnings"]] == ["MalinvWarning"]
    assert "virtual machine" in out["warnings"][0][1]
    import numpy as np

    from malinv import simulate

    np.testing.assert_allclose(
        out["x"], simulate("report-typical", 3e-3, 0.4, 5.0, t=np.linspace(0, 1, 11)).x,
        rtol=0, atol=1e-15,
    )  # fmt: skip
