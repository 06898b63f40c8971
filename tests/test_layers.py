"""Layering of the package: no module imports a layer above its own.

Every module under src/armtrack is parsed with ``ast`` (nothing is imported);
every ``import armtrack.X``, ``from armtrack.X import ...`` and relative
import, at module level or inside a function, is resolved to the top-level
layer it reaches.  The table below is what the package does (checked by
hand on the import graph), written as ranks: a layer may import the
foundation modules, itself, and layers of strictly lower rank.  Layers of
equal rank are siblings and must not import each other (control/ and sim/
in particular: the simulator takes a controller family as an argument, and
the runners that close a loop through ``simulate`` live in experiments/).
"""

from __future__ import annotations

import ast
from pathlib import Path

import armtrack

SRC = Path(armtrack.__file__).resolve().parent

#: Modules anyone may import; they import only each other (and the package root).
FOUNDATION = {"armtrack", "errors", "fileio", "_linalg", "_optional", "_numba_cache", "_fused", "streams"}

#: Rank of each top-level layer (subpackage or module) of armtrack.
RANK = {
    "robot": 1,            # models, kinematics, dynamics (+ their Numba kernels)
    "trajectory": 1,       # references and targets
    "sensing": 1,          # cameras, stereo, likelihoods
    "reference": 2,        # the Reference data type, joint / task references, their IK image
    "control": 3,          # control laws and learning laws (pure; no simulation)
    "estimation": 3,       # filters (use sensing likelihoods)
    "sim": 3,              # plants, integrators, the closed loop, RunLog
    "verify": 4,           # checks of trajectories / run logs
    "report": 5,           # HTML reports, replays
    "export": 5,           # robot-language export
    "experiments": 6,      # scenarios, sweeps, reproductions, learning runners
    "peers": 6,            # comparisons with peer libraries
    "cli": 7,
}

#: (importing layer, imported module) pairs allowed across the rule, each with its reason.
KNOWN_EXCEPTIONS = {
    # sim/ uses control/'s interface module only: the registry lookup get_controller
    # (simulate accepts a family name), the gain helper as_gain and the Measurement
    # the controller protocol takes.  (Reference lives in armtrack.reference.)
    # No other control module may be imported from sim/.
    ("sim", "armtrack.control.base"),
}


def _module_name(path: Path) -> tuple[list[str], bool]:
    rel = path.relative_to(SRC).with_suffix("")
    parts = ["armtrack", *rel.parts]
    is_pkg = parts[-1] == "__init__"
    return (parts[:-1] if is_pkg else parts), is_pkg


def _exists(parts: list[str]) -> bool:
    p = SRC.joinpath(*parts[1:])
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def imports_of(path: Path, source: str) -> list[tuple[int, str]]:
    """(line, dotted module) of every armtrack module imported by ``source`` (a file at ``path``)."""
    mod, is_pkg = _module_name(path)
    package = mod if is_pkg else mod[:-1]
    out = []
    for node in ast.walk(ast.parse(source, str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                target = base + (node.module.split(".") if node.module else [])
            else:
                target = node.module.split(".")
            if target[0] != "armtrack":
                continue
            # ``from armtrack.x import y``: y may be a submodule (then that is the target).
            subs = [target + [a.name] for a in node.names if _exists(target + [a.name])]
            out += [(node.lineno, ".".join(t)) for t in (subs or [target])]
    return sorted((ln, m) for ln, m in out if m == "armtrack" or m.startswith("armtrack."))


def _layer(dotted: str) -> str:
    parts = dotted.split(".")
    return "armtrack" if len(parts) == 1 else parts[1]


def violations(path: Path, source: str) -> list[str]:
    mod, _ = _module_name(path)
    src_layer = _layer(".".join(mod))
    bad = []
    for line, target in imports_of(path, source):
        dst = _layer(target)
        if dst == src_layer or (src_layer, target) in KNOWN_EXCEPTIONS:
            continue
        if src_layer in FOUNDATION:
            ok = dst in FOUNDATION
        else:
            ok = dst in FOUNDATION or (dst in RANK and RANK[dst] < RANK[src_layer])
        if not ok:
            bad.append(f"{path.relative_to(SRC.parent)}:{line}: {src_layer} imports {target}")
    return bad


def _modules():
    return sorted(SRC.rglob("*.py"))


def test_every_layer_is_ranked():
    tops = {p.stem if p.is_file() else p.name for p in SRC.iterdir()
            if (p.is_file() and p.suffix == ".py") or (p / "__init__.py").is_file()}
    tops = {("armtrack" if t == "__init__" else t) for t in tops}
    assert not tops - FOUNDATION - set(RANK), f"place these in RANK or FOUNDATION: {tops - FOUNDATION - set(RANK)}"


def test_no_module_imports_a_layer_above_its_own():
    bad = [v for p in _modules() for v in violations(p, p.read_text())]
    assert not bad, "upward / sibling imports:\n" + "\n".join(bad)


def test_known_exceptions_are_still_needed():
    used = {(_layer(".".join(_module_name(p)[0])), t) for p in _modules()
            for _, t in imports_of(p, p.read_text())}
    stale = KNOWN_EXCEPTIONS - used
    assert not stale, f"remove these fixed exceptions: {stale}"


def test_the_check_catches_upward_imports():
    """The checker itself: absolute, relative, in-function and ``from armtrack import x`` forms."""
    ctrl = SRC / "control" / "example.py"
    src = ("import numpy\n"
           "from armtrack.robot import dynamics\n"
           "from armtrack.control.base import Reference\n"
           "def f():\n"
           "    from armtrack.sim import simulate\n"
           "    import armtrack.experiments.sweep\n"
           "from ..report import html\n"
           "from armtrack import sim\n")
    got = violations(ctrl, src)
    assert [g.split(": ", 1)[1] for g in got] == [
        "control imports armtrack.sim", "control imports armtrack.experiments.sweep",
        "control imports armtrack.report.html", "control imports armtrack.sim"], got
    sim = SRC / "sim" / "example.py"
    assert violations(sim, "from armtrack.control.base import Reference\n") == []
    assert len(violations(sim, "from armtrack.control.basic import PD\n")) == 1
    assert len(violations(SRC / "robot" / "example.py", "from armtrack.trajectory import targets\n")) == 1
    assert violations(SRC / "errors.py", "from armtrack.robot import model\n") != []
