"""Sphinx directives that read armtrack's own code, so these pages cannot go stale.

``.. armtrack-schema:: fields`` / ``parameters``
    The scenario-file tables, from :mod:`armtrack.experiments.schema_doc` (the
    generator behind ``armtrack schema`` and the README's schema section).

``.. armtrack-api::``
    The short names of ``import armtrack as at``, read from ``armtrack._API``,
    grouped by the module that defines them, each linked to its reference entry.

``.. armtrack-errors::``
    Real error messages: each case in :data:`ERROR_CASES` is run at build time
    and its exception class, message and (for CLI cases) exit status shown.

A ``missing-reference`` handler also resolves ``armtrack.NAME`` for every
public short name to the object it stands for (``:func:`armtrack.load```
links to :func:`armtrack.robot.io.get_model`).
"""

from __future__ import annotations

import inspect
import re

from docutils import nodes
from sphinx.util.docutils import SphinxDirective


# ----------------------------------------------------------------- helpers
def _table(header, rows, widths=None, literal_cols=(0,), classes=("armtrack-table",)):
    """A docutils table; cells are plain text (no markup is interpreted), literal in ``literal_cols``."""
    ncol = len(header)
    table = nodes.table(classes=[*classes, "colwidths-given"])
    tgroup = nodes.tgroup(cols=ncol)
    table += tgroup
    for w in widths or [1] * ncol:
        tgroup += nodes.colspec(colwidth=w)

    def row(cells, head=False):
        r = nodes.row()
        for i, c in enumerate(cells):
            entry = nodes.entry()
            if isinstance(c, (nodes.Node, list)):
                para = nodes.paragraph()       # a reference must sit in a text element
                para += c
                entry += para
            else:
                text = str(c)
                para = nodes.paragraph()
                if text and i in literal_cols and not head:
                    para += nodes.literal(text, text)
                else:
                    para += nodes.Text(text)
                entry += para
            r += entry
        return r

    thead = nodes.thead()
    thead += row(header, head=True)
    tgroup += thead
    tbody = nodes.tbody()
    for cells in rows:
        tbody += row(cells)
    tgroup += tbody
    return table


def _xref(env, target: str, text: str, role: str = "obj"):
    """A pending cross-reference to the Python object ``target`` shown as literal ``text``."""
    from sphinx.addnodes import pending_xref

    ref = pending_xref("", refdomain="py", reftype=role, reftarget=target, refexplicit=True,
                       refwarn=True, **{"py:module": None, "py:class": None})
    ref += nodes.literal(text, text, classes=["xref", "py", f"py-{role}"])
    ref["refdoc"] = env.docname
    return ref


def _first_line(obj, target: str | None = None) -> str:
    """The first paragraph of ``obj``'s docstring; for data, of its ``#:`` comment in ``target``'s module."""
    if inspect.isclass(obj) or inspect.isroutine(obj) or inspect.ismodule(obj):
        doc = inspect.getdoc(obj) or ""
    else:
        from sphinx.pycode import ModuleAnalyzer

        module, _, attr = (target or "").rpartition(".")
        try:
            doc = "\n".join(ModuleAnalyzer.for_module(module).find_attr_docs().get(("", attr), []))
        except Exception:                         # noqa: BLE001 - no source: no summary
            doc = ""
    return doc.strip().split("\n\n")[0].replace("\n", " ")


# ----------------------------------------------------------------- schema
class SchemaDirective(SphinxDirective):
    """The scenario schema tables, generated from the code that checks scenario files."""

    required_arguments = 1

    def run(self):
        from armtrack.experiments import schema_doc

        which = self.arguments[0]
        if which == "fields":
            return [_table(schema_doc.FIELD_HEADER, schema_doc.field_rows(), widths=[18, 10, 8, 10, 18, 36])]
        if which == "parameters":
            return [_table(schema_doc.PARAMETER_HEADER, schema_doc.parameter_rows(), widths=[15, 15, 70],
                           literal_cols=(0, 1))]
        raise self.error(f"armtrack-schema: expected 'fields' or 'parameters', got {which!r}")


# ----------------------------------------------------------------- public API
#: Headings of the groups of ``at.*`` names, by defining module (in this order).
API_GROUPS = [
    ("Robot models", ("armtrack.robot.model", "armtrack.robot.io", "armtrack.robot.urdf",
                      "armtrack.robot.random_chain")),
    ("Kinematics and inverse kinematics", ("armtrack.robot.kinematics", "armtrack.robot.ik")),
    ("Dynamics", ("armtrack.robot.dynamics",)),
    ("Identification", ("armtrack.robot.regressor", "armtrack.robot.identification",
                        "armtrack.experiments.identify")),
    ("References, paths and targets", ("armtrack.reference", "armtrack.trajectory")),
    ("Seeds and random streams", ("armtrack.streams",)),
    ("Sensing", ("armtrack.sensing.stereo",)),
    ("Control", ("armtrack.control.base",)),
    ("Estimation", ("armtrack.estimation.registry", "armtrack.estimation.base", "armtrack.estimation.tracker")),
    ("Simulation", ("armtrack.sim.simulator", "armtrack.sim.runlog", "armtrack.sim.plants",
                    "armtrack.sim.disturbances")),
    ("Scenarios, metrics and reproductions", ("armtrack.experiments.spec", "armtrack.experiments.schema",
                                              "armtrack.experiments.build", "armtrack.experiments.run",
                                              "armtrack.experiments.metrics", "armtrack.experiments.reproduce")),
    ("Sweeps", ("armtrack.experiments.sweep_spec", "armtrack.experiments.sweep")),
    ("Verification", ("armtrack.verify.cell", "armtrack.verify.trajectory_io", "armtrack.verify.checks",
                      "armtrack.verify.commands")),
    ("Export", ("armtrack.export.urscript", "armtrack.export.rapid", "armtrack.export.krl", "armtrack.export.csv")),
    ("Errors", ("armtrack.errors",)),
]


def canonical(name: str) -> str | None:
    """``armtrack.robot.io.get_model`` for the public short name ``load``."""
    import armtrack

    target = armtrack._API.get(name)
    return None if target is None else target.replace(":", ".")


class ApiDirective(SphinxDirective):
    """Tables of ``at.NAME`` -> the object, its one-line summary, where it is defined."""

    def run(self):
        import armtrack

        by_module: dict[str, list[str]] = {}
        for name, target in armtrack._API.items():
            by_module.setdefault(target.partition(":")[0], []).append(name)
        grouped = {m for _, mods in API_GROUPS for m in mods}
        missing = sorted(set(by_module) - grouped)
        if missing:
            raise self.error(f"armtrack-api: add these modules to API_GROUPS in {__file__}: {missing}")
        out = []
        for title, mods in API_GROUPS:
            names = [n for m in mods for n in by_module.get(m, [])]
            if not names:
                continue
            section = nodes.section(ids=[nodes.make_id(f"api-{title}")])
            section += nodes.title(title, title)
            rows = []
            for n in names:
                obj = getattr(armtrack, n)
                target = canonical(n)
                role = "class" if inspect.isclass(obj) else ("func" if callable(obj) else "data")
                summary, _ = self.state.inline_text(_first_line(obj, target), self.lineno)
                rows.append([_xref(self.env, target, f"at.{n}", role), summary,
                             _xref(self.env, target, target, role)])
            section += _table(("name", "what", "defined as"), rows, widths=[20, 50, 30])
            out.append(section)
        return out


def _import_path(target: str):
    """The object named by the dotted path ``target`` (``armtrack.sim.simulate``), or None."""
    import importlib

    parts = target.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        try:
            for p in parts[k:]:
                obj = getattr(obj, p)
        except AttributeError:
            return None
        return obj
    return None


def _where_documented(domain, obj, attr: str) -> list[str]:
    """Documented names of ``obj``: its defining module and qualname, or the modules holding it as ``attr``."""
    import sys

    if inspect.ismodule(obj):
        names = [obj.__name__]
    elif getattr(obj, "__qualname__", None) and getattr(obj, "__module__", None):
        names = [f"{obj.__module__}.{obj.__qualname__}"]
    else:                                   # data: the module-level constants that are this very object
        names = [f"{m}.{attr}" for m, mod in list(sys.modules.items())
                 if m.startswith("armtrack") and getattr(mod, attr, None) is obj]
    return [n for n in names if n in domain.objects and not domain.objects[n].aliased]


def _resolve_reexport(app, env, node, contnode):
    """A name re-exported by a package (``armtrack.sim.simulate``, ``armtrack.load``) -> where it is documented.

    The path is imported, so this resolves exactly what Python would: the
    public short names of ``import armtrack as at`` and the names a
    subpackage's ``__init__`` re-exports.
    """
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "").lstrip(".~")
    if not target.startswith("armtrack."):
        return None
    domain = env.get_domain("py")
    if target in domain.objects:
        return None
    obj = _import_path(target)
    if obj is None:
        return None
    found = _where_documented(domain, obj, target.rsplit(".", 1)[-1])
    if len(found) != 1:
        return None
    return domain.resolve_xref(env, node["refdoc"], app.builder, node["reftype"], found[0], node, contnode)


def _resolve_unique_suffix(app, env, node, contnode):
    """A short name in a docstring (``:class:`InputError```) -> the one documented object it can mean.

    Docstrings name objects the way their module's code does (``InputError``,
    ``Robot``, ``PFParams``); Sphinx resolves only names relative to the
    current module and class.  When exactly one documented armtrack object has
    that name as its last dotted part(s), link to it; an ambiguous or unknown
    name stays a warning (a broken reference).
    """
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "").lstrip(".~")
    if not target or target.startswith("_") or "._" in target:
        return None
    domain = env.get_domain("py")
    matches = [name for name in domain.objects if name == target or name.endswith("." + target)]
    types = set(domain.objtypes_for_role(node["reftype"]) or ())
    matches = [m for m in matches if not domain.objects[m].aliased and (not types or domain.objects[m].objtype in types)]
    if len(matches) != 1:
        return None
    return domain.resolve_xref(env, node["refdoc"], app.builder, node["reftype"], matches[0], node, contnode)


def _public_bases(app, name, obj, options, bases):
    """Show a class's public bases: a private base (``_Path``) is replaced by its own bases."""
    out = []
    stack = list(bases)
    while stack:
        b = stack.pop(0)
        if getattr(b, "__name__", "").startswith("_") and isinstance(b, type):
            stack[:0] = [x for x in b.__bases__ if x is not object]
        elif b not in out:
            out.append(b)
    bases[:] = out or [object]


_CODE = re.compile(r"(``.*?``|`[^`]*`)")
_LITERAL = re.compile(r"``[^`]+``")


def _close_literals(line: str) -> str:
    """Insert an escaped space after each inline literal directly followed by a letter or digit."""
    out, pos = [], 0
    for m in _LITERAL.finditer(line):          # literal spans, left to right, as RST pairs them
        out.append(line[pos:m.end()])
        pos = m.end()
        if pos < len(line) and line[pos].isalnum():
            out.append("\\ ")
    out.append(line[pos:])
    return "".join(out)
_BORDER = re.compile(r"^\s*=+( +=+)+\s*$")


def _docstring_habits(app, what, name, obj, options, lines):
    """Two docstring habits RST reads otherwise: ``|qd|`` (an absolute value, not a substitution)
    and an inline literal directly followed by a letter (a plural: the literal FUSED_LAW, then "s").

    armtrack's docstrings use no substitutions; bars inside inline code,
    literal blocks, doctests and simple tables are left alone.
    """
    literal_indent, doctest, table = None, False, False
    for i, line in enumerate(lines):
        stripped = line.lstrip()
        indent = len(line) - len(stripped)
        if literal_indent is not None:
            if stripped and indent <= literal_indent:
                literal_indent = None
            else:
                continue
        if _BORDER.match(line):                 # a simple table: its columns must keep their widths
            nxt = lines[i + 1].strip() if i + 1 < len(lines) else ""
            table = not (table and not nxt)
            continue
        if table:
            continue
        if stripped.startswith(">>>"):
            doctest = True
        elif not stripped:
            doctest = False
        if not doctest and "|" in line and not stripped.startswith(("| ", "+-", "+=")):
            parts = _CODE.split(line)
            lines[i] = "".join(p if k % 2 else p.replace("\\|", "|").replace("|", "\\|")
                               for k, p in enumerate(parts))
        if not doctest:
            # ``FUSED_LAW``s: an inline literal directly followed by a letter is not closed in RST;
            # an escaped space ends it and renders as nothing.
            lines[i] = _close_literals(lines[i])
        if line.rstrip().endswith("::") and not stripped.startswith(".."):
            literal_indent = indent


def _factory_defaults(app, what, name, obj, options, signature, return_annotation):
    """A dataclass field's ``default_factory`` shows as ``<factory>``, which no signature parser reads:
    write ``dict()``, ``numpy.eye()``-style calls of the factory instead (``...`` for a lambda)."""
    import dataclasses

    if not signature or "<factory>" not in signature or not dataclasses.is_dataclass(obj):
        return None
    for f in dataclasses.fields(obj):
        if f.init and f.default_factory is not dataclasses.MISSING:
            fn = getattr(f.default_factory, "__name__", "")
            shown = f"{fn}()" if fn.isidentifier() else "..."
            signature = signature.replace("<factory>", shown, 1)
    return signature.replace("<factory>", "..."), return_annotation


def _builtin_types_exact(app, doctree):
    """``-> type`` in a signature is the builtin, not any attribute named ``type`` (fuzzy search).

    Type annotations are resolved in Sphinx's "specific" mode, which also
    matches ``SomeClass.type``; for the names of builtins that gives a false
    ambiguity.  Resolved exactly instead, they are left to Sphinx's builtin
    resolver (no link, no warning).
    """
    import builtins

    from sphinx.addnodes import pending_xref

    for node in doctree.findall(pending_xref):
        if node.get("refdomain") == "py" and "refspecific" in node and hasattr(builtins, node.get("reftarget", "")):
            del node["refspecific"]           # Sphinx tests the attribute's presence, not its value


# ----------------------------------------------------------------- error messages
def _case_model():
    from armtrack.robot.io import model_from_dict
    model_from_dict({"name": "two", "convention": "dh", "links": [{"a": 0.5, "alpha": 0.0, "d": 0.0, "qlim": [-3, 3], "mass": -1.0}]},
                    file="two.toml")


def _case_scenario_missing():
    from armtrack.experiments.schema import parse_scenario
    parse_scenario({"robot": {"model": "planar2"}, "reference": {"type": "circle"},
                    "controller": {"type": "pd"}}, file="my.toml")


def _case_scenario_name():
    from armtrack.experiments.schema import parse_scenario
    parse_scenario({"duration": 2.0, "robot": {"model": "planar2"}, "reference": {"type": "circle"},
                    "controller": {"type": "computed_torqe"}}, file="my.toml")


def _case_scenario_gain():
    from armtrack.experiments.schema import parse_scenario
    parse_scenario({"duration": 2.0, "robot": {"model": "planar2"}, "reference": {"type": "circle"},
                    "controller": {"type": "pd", "params": {"Kp": [1.0, 2.0, 3.0]}}}, file="my.toml")


def _case_rate():
    import armtrack as at
    robot = at.load("planar2")
    at.simulate(robot, "pd", reference=at.constant_reference([0.1, 0.2]), duration=0.01, q0=[0.0, 0.0],
                control_rate=300.0)


def _case_command():
    import armtrack as at
    robot = at.load("planar2")
    at.simulate(robot, "task_pd_clik", reference=at.constant_reference([0.1, 0.2]), duration=0.01,
                q0=[0.0, 0.0])


def _case_divergence():
    import armtrack as at
    robot = at.load("planar2")
    at.simulate(robot, "pd", at.get_controller("pd").Params(Kp=1e9, Kd=0.0), at.constant_reference([1.0, 1.0]),
                duration=0.2, q0=[0.0, 0.0], fast=False)


def _case_estimator():
    import armtrack as at
    at.get_estimator("pf")


#: (what the user did, as shown; a callable that does it, or CLI arguments).
ERROR_CASES = [
    ('at.load("ur6")', lambda: __import__("armtrack").load("ur6")),
    ("model_from_dict({... a link with mass = -1.0 ...}, file=\"two.toml\")", _case_model),
    ("a scenario without duration", _case_scenario_missing),
    ('a scenario with controller.type = "computed_torqe"', _case_scenario_name),
    ("a 3-joint gain on the 2-joint planar2", _case_scenario_gain),
    ("simulate(..., control_rate=300.0) with dt = 1 ms", _case_rate),
    ("a position-commanding controller (task_pd_clik) on the default torque plant", _case_command),
    ("simulate with Kp = 1e9 (an unstable loop)", _case_divergence),
    ('at.get_estimator("pf")', _case_estimator),
    ("armtrack fk ur5 0 0 0", ["fk", "ur5", "0", "0", "0"]),
    ("armtrack run missing.toml --out runs/x", ["run", "missing.toml", "--out", "runs/x"]),
    ("armtrack ik elbow3 5 5 5", ["ik", "elbow3", "5", "5", "5"]),
]


def _run_case(how):
    """(exception class or 'exit N', message) of one case."""
    if isinstance(how, list):
        from click.testing import CliRunner

        from armtrack.cli import cli

        r = CliRunner().invoke(cli, how, prog_name="armtrack")
        text = (r.stderr or "").strip() or (r.stdout or "").strip().splitlines()[0]
        return f"exit status {r.exit_code}", text
    try:
        how()
    except Exception as e:                              # noqa: BLE001 - showing what is raised is the point
        return type(e).__name__, str(e)
    raise RuntimeError(f"error case {how} raised nothing: update ERROR_CASES in {__file__}")


class ErrorsDirective(SphinxDirective):
    """Each case of :data:`ERROR_CASES`, run now: what you did, what is raised, the message."""

    def run(self):
        rows = []
        for what, how in ERROR_CASES:
            kind, msg = _run_case(how)
            code = what.startswith(("at.", "armtrack ", "model_from_dict(", "simulate("))
            rows.append([nodes.literal(what, what) if code else what, kind, msg])
        return [_table(("what was done", "raised", "message"), rows, widths=[28, 14, 58], literal_cols=(2,))]


# ----------------------------------------------------------------- README commands
class ReadmeCommandDirective(SphinxDirective):
    """The N-th ``bash`` block of the README, verbatim (the README is what tests/test_readme.py runs)."""

    required_arguments = 1

    def run(self):
        from pathlib import Path

        readme = Path(self.env.srcdir).parent / "README.md"
        self.env.note_dependency(str(readme))
        blocks = re.findall(r"```bash\n(.*?)```", readme.read_text("utf-8"), flags=re.S)
        k = int(self.arguments[0])
        if k >= len(blocks):
            raise self.error(f"README.md has {len(blocks)} bash blocks, not {k + 1}")
        code = blocks[k].rstrip("\n")
        node = nodes.literal_block(code, code, language="bash")
        return [node]


# ----------------------------------------------------------------- setup
def setup(app):
    app.add_directive("armtrack-schema", SchemaDirective)
    app.add_directive("armtrack-api", ApiDirective)
    app.add_directive("armtrack-errors", ErrorsDirective)
    app.add_directive("armtrack-readme-command", ReadmeCommandDirective)
    app.connect("missing-reference", _resolve_reexport)
    app.connect("missing-reference", _resolve_unique_suffix)
    app.connect("autodoc-process-bases", _public_bases)
    app.connect("autodoc-process-docstring", _docstring_habits)
    app.connect("autodoc-process-signature", _factory_defaults)
    app.connect("doctree-read", _builtin_types_exact)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}


__all__ = ["setup", "canonical", "ERROR_CASES", "API_GROUPS"]
