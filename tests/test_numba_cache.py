"""armtrack._numba_cache.guard: a cached kernel that calls a kernel of another
file is recompiled when that file changes (Numba alone keeps the stale code)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

DEP = "import numba\n@numba.njit(cache=True)\ndef f():\n    return {value}\n"
CALLER = ("import numba\nfrom pkg import dep\n@numba.njit(cache=True)\ndef g():\n    return dep.f() + 100\n"
          "{guard}\n")


def _run(tmp_path):
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
           "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-c", "from pkg import caller; print(caller.g())"], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return int(r.stdout.split()[-1])


@pytest.mark.parametrize("guarded", [False, True])
def test_a_changed_dependency_is_recompiled_only_with_the_guard(tmp_path, guarded):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "dep.py").write_text(DEP.format(value=1))
    guard = ("from armtrack import _numba_cache\n_numba_cache.guard(globals(), dep)" if guarded else "")
    (pkg / "caller.py").write_text(CALLER.format(guard=guard))
    assert _run(tmp_path) == 101
    assert _run(tmp_path) == 101                        # from the cache
    (pkg / "dep.py").write_text(DEP.format(value=2))    # the callee changes, the caller's file does not
    got = _run(tmp_path)
    if guarded:
        assert got == 102
    else:
        # Numba's own behaviour (issue #1833): stale machine code.  If a Numba release fixes
        # this, the guard is no longer needed: this assertion says so.
        assert got == 101, "Numba now invalidates cross-file caches itself; armtrack._numba_cache may go"


def test_every_module_calling_kernels_of_another_module_guards_its_cache():
    """A module with cached kernels that imports jitted functions of another armtrack
    module must call the guard (else an edit there leaves stale machine code here)."""
    import ast
    from pathlib import Path

    import armtrack

    src = Path(armtrack.__file__).parent
    jitted = {}                                   # module -> names of its jitted functions
    trees = {}
    for f in src.rglob("*.py"):
        mod = ".".join(("armtrack",) + f.relative_to(src).with_suffix("").parts)
        tree = trees[mod] = (ast.parse(f.read_text()), f)
        jitted[mod] = {n.name for n in ast.walk(tree[0]) if isinstance(n, ast.FunctionDef)
                       and any("njit" in ast.unparse(d) or "nb.jit" in ast.unparse(d) for d in n.decorator_list)}
    missing = []
    for mod, (tree, f) in trees.items():
        if not jitted[mod]:
            continue
        deps = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                and node.module in jitted and node.module != mod
                and any(a.name in jitted[node.module] for a in node.names)}
        if deps and "_numba_cache.guard(globals()" not in f.read_text():
            missing.append(f"{mod} (calls kernels of {', '.join(sorted(deps))})")
    assert not missing, "modules without the cache guard: " + "; ".join(missing)
