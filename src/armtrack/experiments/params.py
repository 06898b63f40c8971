"""Controller parameters in scenario files: which fields are gains, how each is checked and built.

A controller family's ``Params`` dataclass is the schema of ``[controller]
params``.  A field is a **gain** when it says so, ``field(metadata={"gain":
True})``: a gain takes a number or one number per joint, and a sweep may
give every episode of one batched simulation its own value.  A Params class
that declares ``"gain"`` on none of its fields is read the old way: a field
typed ``object`` whose default is a number (or ``None``) is a gain.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from armtrack.fileio import describe as _tname

__all__ = ["is_gain", "gain_fields", "check_param", "params_kwargs", "field_kind"]


def _declares_gains(P) -> bool:
    return any("gain" in f.metadata for f in dataclasses.fields(P))


def _guessed_gain(f) -> bool:
    """The rule before gains were declared: typed ``object``, with a number or ``None`` default."""
    d = f.default
    return str(f.type) == "object" and (d is None or (isinstance(d, (int, float)) and not isinstance(d, bool)))


def is_gain(P, name: str) -> bool:
    """Whether field ``name`` of the Params dataclass ``P`` is a gain (per joint, batchable in sweeps)."""
    f = {f.name: f for f in dataclasses.fields(P)}.get(name)
    if f is None:
        return False
    if _declares_gains(P):
        return bool(f.metadata.get("gain", False))
    return _guessed_gain(f)


def gain_fields(P) -> tuple:
    """Names of the gain fields of ``P``, in declaration order."""
    return tuple(f.name for f in dataclasses.fields(P) if is_gain(P, f.name))


def field_kind(P, f) -> str:
    """What the TOML value of Params field ``f`` is: ``"bool"``, ``"string"``, ``"numbers"`` (an array
    of any length), ``"table"`` (an array, or array of equal-length arrays, of numbers; required),
    ``"gain"`` (a number or one per joint) or ``"number"``."""
    d = f.default
    if isinstance(d, bool):
        return "bool"
    if isinstance(d, str):
        return "string"
    if isinstance(d, tuple):
        return "numbers"
    if d is dataclasses.MISSING:
        return "table"
    if is_gain(P, f.name):
        return "gain"
    return "number"


def check_param(V, P, f, v, path, n, model):
    """Check the TOML type of one controller parameter against its Params field.

    The kind is read from the field's default and whether it is a gain (see
    :func:`is_gain`): a boolean default takes true/false; a string default a
    string; a tuple default an array of numbers; a field with no default an
    array (of arrays) of numbers; a gain a number or one number per joint
    (or per task row, = n for non-redundant arms); any other field a number
    (or true/false when its default is neither a number nor None).
    """
    d = f.default
    kind = field_kind(P, f)
    if kind == "bool":
        V.boolean(v, path)
    elif kind == "string":
        V.string(v, path)
    elif kind == "numbers":
        V.vec(v, path)
    elif kind == "table":
        if not isinstance(v, list) or not v:
            raise V.err(path, f"expected a non-empty array of numbers, got {_tname(v)}")
        flat = v
        if isinstance(v[0], list):
            if not all(isinstance(r, list) and len(r) == len(v[0]) for r in v):
                raise V.err(path, "expected an array of equal-length arrays of numbers")
            flat = [x for r in v for x in r]
        for i, x in enumerate(flat):
            V.num(x, f"{path}[{i}]")
    elif isinstance(v, list):
        if kind != "gain":
            raise V.err(path, f"expected a number, got {_tname(v)}")
        V.vec(v, path, n, f" for {model}")
    elif isinstance(v, bool) and d is not None and not isinstance(d, (int, float)):
        V.boolean(v, path)
    else:
        want = "a number or an array of numbers" if kind == "gain" else "a number"
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise V.err(path, f"expected {want}, got {_tname(v)}")
        V.num(v, path)


def params_kwargs(P, cparams) -> dict:
    """Keyword arguments of ``P(...)`` from the TOML values ``cparams`` (a mapping of the given fields):
    arrays become tuples for tuple-default fields and float arrays otherwise."""
    kw = {}
    for f in dataclasses.fields(P):
        if f.name in cparams:
            v = cparams[f.name]
            if isinstance(v, (list, tuple)):
                v = tuple(v) if isinstance(f.default, tuple) else np.asarray(v, float)
            kw[f.name] = v
    return kw
