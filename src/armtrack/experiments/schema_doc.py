"""``armtrack schema``: every scenario section and field, generated from the schema code.

Two tables, both read from the code that checks a file, never written out
by hand: the fields of every section (:data:`armtrack.experiments.spec.SECTIONS`:
type, unit, default, valid values -- names from the registries -- and what
the field does), and the parameters of every registered name (controller
params with their gains marked, reference and target params, disturbance
fields, estimator options).  The README's schema table is
``armtrack schema --format markdown``; a test keeps the two equal.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from collections.abc import Mapping

from armtrack.experiments.spec import ABSENT, REQUIRED, SECTIONS, names

__all__ = ["field_rows", "parameter_rows", "markdown", "FIELD_HEADER", "PARAMETER_HEADER"]

#: Columns of :func:`field_rows` (one row per field of every section).
FIELD_HEADER = ("field", "type", "unit", "default", "valid values", "description")
#: Columns of :func:`parameter_rows` (one row per registered name).
PARAMETER_HEADER = ("table", "for", "fields (default; * = gain: a number or one per joint, per episode in sweeps)")


def fmt(v) -> str:
    """A default as a scenario file would write it (short)."""
    if v is REQUIRED or v is inspect.Parameter.empty or v is dataclasses.MISSING:
        return "required"
    if v is ABSENT:
        return "optional"
    if v is None:
        return "none"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return v if v == "file stem" else f'"{v}"'
    if isinstance(v, float):
        return "inf" if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, Mapping):
        return "{}" if not v else "{" + ", ".join(f"{k} = {fmt(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (tuple, list)):
        items = [fmt(float(x)) if isinstance(x, float) else fmt(x) for x in v]
        return "[" + ", ".join(items if len(items) <= 4 else items[:3] + [f"... ({len(items)} values)"]) + "]"
    return type(v).__name__


def _valid(valid) -> str:
    if valid is None:
        return ""
    try:
        return ", ".join(names(valid))
    except KeyError:
        return valid


def field_rows() -> list[tuple]:
    """One row per field of every section: :data:`FIELD_HEADER`."""
    rows = []
    for section, cls in SECTIONS:
        for f in dataclasses.fields(cls):
            if not f.compare:
                continue
            md = f.metadata
            if not section and md["type"] in ("table", "array of tables"):
                continue                        # a section of its own
            if section == "disturbances":
                path = "disturbances[].type" if f.name == "type" else "disturbances[].<field>"
            else:
                path = f"{section}.{f.name}" if section else f.name
            if md["type"] in ("table", "by type"):
                default, valid = "{}", "see the parameters by type"
            else:
                default, valid = fmt(md["toml"]), _valid(md["valid"])
            rows.append((path, md["type"], md["unit"], default, valid, md["doc"]))
    return rows


def _fields_text(items) -> str:
    return ", ".join(items) if items else "(none)"


def parameter_rows() -> list[tuple]:
    """The parameters of every registered name: :data:`PARAMETER_HEADER`."""
    from armtrack import trajectory as TR
    from armtrack.control.base import get_controller
    from armtrack.estimation import ESTIMATORS
    from armtrack.experiments.params import is_gain
    from armtrack.experiments.tracking_spec import IMM_OPTIONS, MODE_ESTIMATORS
    from armtrack.experiments.schema_checks import init_fields
    from armtrack.experiments.schema_tracking import estimator_options
    from armtrack.sim.disturbances import DISTURBANCES

    rows = []
    for name in names("controller"):
        P = get_controller(name).Params
        rows.append(("controller.params", name, _fields_text(
            [f"{f.name}{'*' if is_gain(P, f.name) else ''} = {fmt(f.default)}" for f in dataclasses.fields(P)
             if f.init])))
    for table, registry, kind in (("reference.params", TR.REFERENCES, "reference"),
                                  ("target.params", TR.TARGETS, "target")):
        for name in names(kind):
            fields = init_fields(registry[name])
            rows.append((table, name, _fields_text([f"{k} = {fmt(d)}" for k, d in fields.items()])))
    for name, kind in DISTURBANCES.items():
        rows.append(("disturbances[]", name, _fields_text(
            [f"{f.name} ({', '.join(x for x in (f.unit, 'per episode' if f.episode_shape is not None else '') if x)})"
             f" = {fmt(REQUIRED if f.required else f.default)}" for f in kind.fields])))
    for name in names("estimator"):
        opts = estimator_options(name)
        defaults = {f.name: f.default for f in dataclasses.fields(ESTIMATORS[name].Params)} if opts else {}
        if name in MODE_ESTIMATORS:
            defaults.update(IMM_OPTIONS)
        valid = {"resampler": f" ({', '.join(names('resampler'))})"}
        rows.append(("estimator.options", name, _fields_text(
            [f"{k} = {fmt(defaults[k])}{valid.get(k, '')}" for k in opts])))
    return rows


def _md_table(header, rows) -> list[str]:
    esc = lambda s: str(s).replace("|", "\\|")   # noqa: E731
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(esc(c) for c in r) + " |" for r in rows]
    return out


def markdown() -> str:
    """Both tables in Markdown (the README's schema section)."""
    lines = ["Fields of every section (`[section]` in the file; `disturbances[]` is one `[[disturbances]]` "
             "entry):", "", *_md_table(FIELD_HEADER, field_rows()), "",
             "Parameters by type (the tables `controller.params`, `reference.params`, `target.params`, "
             "`estimator.options` and the fields of a `[[disturbances]]` entry):", "",
             *_md_table(PARAMETER_HEADER, parameter_rows())]
    return "\n".join(lines) + "\n"
