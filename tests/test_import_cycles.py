"""No import cycles in the package: the graph of which armtrack module imports which is acyclic.

Every module under src/armtrack is parsed with ``ast`` (nothing is imported).
An edge A -> B is an import of B by A, resolved as in tests/test_layers.py
(``import armtrack.x``, ``from armtrack.x import y`` -- y itself when it is a
submodule -- and relative imports).

Which imports count: **all of them**, at module level and inside functions.
A function-level ("deferred") import is the usual way a cycle is hidden: it
postpones the import until the first call, so ``import`` order stops failing,
but the two modules still need each other and neither can be understood,
tested or moved without the other.  Not counted: imports under ``if
TYPE_CHECKING:`` (they never run; they only name types for annotations) and
dynamic imports through ``importlib`` (not visible to ``ast``: the CLI's
command modules and control/'s registry of built-in families load that way,
by name, from the top down).

Importing ``armtrack.a.b`` also runs ``armtrack/a/__init__.py``, so the edge
A -> armtrack.a is added too, unless ``armtrack.a`` is a package A itself is
in (its ``__init__`` has already started when A runs).
"""

from __future__ import annotations

import ast
from pathlib import Path

import armtrack

SRC = Path(armtrack.__file__).resolve().parent


def _module(path: Path, src: Path = SRC) -> tuple[str, bool]:
    rel = path.relative_to(src).with_suffix("")
    parts = ["armtrack", *rel.parts]
    is_pkg = parts[-1] == "__init__"
    return ".".join(parts[:-1] if is_pkg else parts), is_pkg


def _exists(dotted: str, src: Path = SRC) -> bool:
    p = src.joinpath(*dotted.split(".")[1:])
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _import_nodes(tree: ast.AST):
    """Every Import / ImportFrom node, skipping the bodies of ``if TYPE_CHECKING:``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def imports_of(path: Path, source: str, src: Path = SRC) -> list[tuple[int, str]]:
    """(line, dotted module) of every armtrack module that ``source`` (the file at ``path``) imports."""
    mod, is_pkg = _module(path, src)
    package = mod.split(".") if is_pkg else mod.split(".")[:-1]
    out = []
    for node in _import_nodes(ast.parse(source, str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
            continue
        if node.level:
            target = package[:len(package) - node.level + 1] + (node.module.split(".") if node.module else [])
        else:
            target = node.module.split(".")
        if target[0] != "armtrack":
            continue
        subs = [".".join(target + [a.name]) for a in node.names if _exists(".".join(target + [a.name]), src)]
        out += [(node.lineno, t) for t in (subs or [".".join(target)])]
    return [(ln, m) for ln, m in out if m == "armtrack" or m.startswith("armtrack.")]


def import_graph(src: Path = SRC) -> dict[str, dict[str, int]]:
    """module -> {imported module: line of the first import}, every edge between existing modules."""
    graph: dict[str, dict[str, int]] = {}
    for path in sorted(src.rglob("*.py")):
        mod, _ = _module(path, src)
        edges = graph.setdefault(mod, {})
        own = {".".join(mod.split(".")[:i]) for i in range(1, mod.count(".") + 2)}   # mod and its packages
        for line, target in imports_of(path, path.read_text("utf-8"), src):
            while target.count(".") and not _exists(target, src):    # ``import armtrack.x.name``
                target = target.rsplit(".", 1)[0]
            parts = target.split(".")
            implied = [".".join(parts[:i]) for i in range(2, len(parts))]   # the packages above the target
            for t in [target, *implied]:
                if t != mod and (t == target or t not in own):
                    edges.setdefault(t, line)
    return graph


def find_cycle(graph: dict[str, dict[str, int]]) -> list[str] | None:
    """One cycle ``[a, b, ..., a]`` of the graph, or None (iterative depth-first search)."""
    WHITE, GREY, BLACK = 0, 1, 2
    color = {m: WHITE for m in graph}
    for root in sorted(graph):
        if color[root] != WHITE:
            continue
        path, its = [root], [iter(sorted(graph[root]))]
        color[root] = GREY
        while path:
            nxt = next(its[-1], None)
            if nxt is None:
                color[path.pop()] = BLACK
                its.pop()
            elif color.get(nxt, BLACK) == GREY:
                return path[path.index(nxt):] + [nxt]
            elif color.get(nxt) == WHITE:
                color[nxt] = GREY
                path.append(nxt)
                its.append(iter(sorted(graph[nxt])))
    return None


def describe(cycle: list[str], graph: dict[str, dict[str, int]]) -> str:
    return "\n".join(f"  {a} -> {b}  (line {graph[a][b]} of {a})" for a, b in zip(cycle, cycle[1:]))


def test_the_package_has_no_import_cycle():
    graph = import_graph()
    assert len(graph) > 100 and "armtrack.experiments.scenario" in graph
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle (imports inside functions count, see this file's docstring):\n" + \
        describe(cycle, graph)


def test_the_check_finds_cycles_hidden_in_functions(tmp_path):
    """The checker itself, on a small package: a function-level import closes a cycle; a
    TYPE_CHECKING import does not; importing a submodule runs its package's __init__."""
    pkg = tmp_path / "armtrack"
    (pkg / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "",
        "a.py": "from armtrack import b\n",
        "b.py": "def f():\n    from .a import x\n",
        "c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from armtrack.d import T\n",
        "d.py": "import armtrack.c\n",
        "sub/__init__.py": "from . import m\n",
        "sub/m.py": "import armtrack.e\n",
        "e.py": "from armtrack.sub.m import y\n",
    }
    for name, text in files.items():
        (pkg / name).write_text(text)
    graph = import_graph(pkg)
    assert graph["armtrack.b"] == {"armtrack.a": 2}
    assert "armtrack.d" not in graph["armtrack.c"]
    assert set(graph["armtrack.e"]) == {"armtrack.sub.m", "armtrack.sub"}     # the package's __init__ runs too
    assert "armtrack.sub" not in graph["armtrack.sub.m"]                      # its own package: already running
    cycle = find_cycle(graph)
    assert cycle is not None and cycle[0] == cycle[-1]
    assert set(cycle) in ({"armtrack.a", "armtrack.b"}, {"armtrack.e", "armtrack.sub.m"})
    assert "line" in describe(cycle, graph)
    for name in ("b.py", "sub/m.py"):
        (pkg / name).write_text("")
    assert find_cycle(import_graph(pkg)) is None
