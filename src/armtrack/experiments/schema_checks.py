"""Value checks of the scenario schema: one clear error per problem.

:class:`Checker` carries the file being read; each method checks one TOML
value at one TOML path and raises :class:`~armtrack.errors.InputError`
naming both, e.g. ``s.toml: controller.params.Kp: expected 2 values for
planar2, got 3``.  The schema (:mod:`armtrack.experiments.schema`) calls
these; they know nothing of scenarios.

Also here: :class:`FrozenMap` and :func:`freeze` / :func:`thaw`, which make
the free-form parameter tables of a scenario (controller, reference and
target parameters, disturbance fields) immutable inside the frozen
:class:`~armtrack.experiments.schema.ScenarioSpec` and give back plain
TOML-shaped values (dicts and lists) where they are used.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from collections.abc import Mapping

from armtrack.errors import InputError
from armtrack.fileio import describe as _tname

__all__ = ["Checker", "FrozenMap", "freeze", "thaw", "check_numbers", "init_fields", "MAX_DURATION", "MAX_STEPS",
           "MAX_ABS"]

MAX_DURATION = 3600.0          # s of simulated time in one scenario
MAX_STEPS = 5_000_000          # plant steps x episodes
MAX_ABS = 1e9                  # largest magnitude of any number without a bound of its own (SI units)


class Checker:
    """Validation context: the file and the current TOML path.

    Parameters
    ----------
    file : str or None
        Named in every error (None: a dict that came from no file).
    """

    def __init__(self, file):
        self.file = file

    def err(self, path, msg):
        return InputError(msg, file=self.file, path=path)

    def table(self, d, path, allowed, required=()):
        if not isinstance(d, dict):
            raise self.err(path, f"expected a table, got {_tname(d)}")
        for k in d:
            if k not in allowed:
                p = f"{path}.{k}" if path else k
                raise self.err(p, f"unknown key (expected one of: {', '.join(sorted(allowed))})")
        for k in required:
            if k not in d:
                raise self.err(f"{path}.{k}" if path else k, "missing required field")
        return d

    def num(self, v, path, lo=None, hi=None, lo_open=False, integer=False):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(path, f"expected a number, got {_tname(v)}")
        if integer and not isinstance(v, int):
            raise self.err(path, f"expected an integer, got {v!r}")
        try:
            x = float(v)
        except OverflowError:          # a TOML integer beyond any float
            raise self.err(path, f"expected a magnitude <= {MAX_ABS:g}, got an integer of {len(str(v))} digits") \
                from None
        if not math.isfinite(x):
            raise self.err(path, f"expected a finite number, got {v}")
        if lo is not None and (x <= lo if lo_open else x < lo):
            raise self.err(path, f"expected a value {'>' if lo_open else '>='} {lo:g}, got {v}")
        if hi is not None and x > hi:
            raise self.err(path, f"expected a value <= {hi:g}, got {v}")
        if hi is None and abs(x) > MAX_ABS:
            raise self.err(path, f"expected a magnitude <= {MAX_ABS:g} (SI units), got {v}")
        return int(v) if integer else x

    def at_least(self, x, path, least, unit):
        """``x`` (a positive number) is at least ``least``: smaller values are absurd and overflow."""
        if x < least:
            raise self.err(path, f"expected a value >= {least:g} ({unit}), got {x:g}")
        return x

    def choice(self, v, path, options):
        if v not in options:
            raise self.err(path, f"expected one of {', '.join(repr(o) for o in options)}, got {_tname(v)}")
        return v

    def string(self, v, path):
        if not isinstance(v, str) or not v:
            raise self.err(path, f"expected a non-empty string, got {_tname(v)}")
        return v

    def boolean(self, v, path):
        if not isinstance(v, bool):
            raise self.err(path, f"expected true or false, got {_tname(v)}")
        return v

    def vec(self, v, path, n=None, what=""):
        if not isinstance(v, list):
            raise self.err(path, f"expected an array of numbers, got {_tname(v)}")
        if len(v) == 0:
            raise self.err(path, "expected a non-empty array")
        if n is not None and len(v) != n:
            raise self.err(path, f"expected {n} values{what}, got {len(v)}")
        return [self.num(x, f"{path}[{i}]") for i, x in enumerate(v)]


def check_numbers(V: Checker, v, path, strings=False, depth=0):
    """A reference's or target's free-form parameter: a number, or an array (of arrays) of numbers, each
    finite with a magnitude <= MAX_ABS -- or, for ``strings`` fields (file path, options), a string."""
    if isinstance(v, str):
        if not strings:
            raise V.err(path, f"expected a number or an array of numbers, got {_tname(v)}")
        if not v:
            raise V.err(path, "expected a non-empty string")
        return
    if isinstance(v, list):
        if depth >= 2:
            raise V.err(path, "expected a number, an array or an array of arrays of numbers (nested too deeply)")
        if strings:
            raise V.err(path, f"expected a string, got {_tname(v)}")
        for i, x in enumerate(v):
            check_numbers(V, x, f"{path}[{i}]", depth=depth + 1)
        return
    if strings:
        raise V.err(path, f"expected a string, got {_tname(v)}")
    V.num(v, path)


def init_fields(cls) -> dict:
    """The constructor parameters of a registered class: name -> default (``inspect.Parameter.empty``
    when required), in declaration order."""
    if dataclasses.is_dataclass(cls):
        out = {}
        for f in dataclasses.fields(cls):
            if f.init:
                out[f.name] = (f.default if f.default is not dataclasses.MISSING else
                               f.default_factory() if f.default_factory is not dataclasses.MISSING else
                               inspect.Parameter.empty)
        return out
    return {k: p.default for k, p in inspect.signature(cls).parameters.items() if k != "self"}


class FrozenMap(Mapping):
    """A read-only mapping (the free-form tables of a frozen scenario spec); picklable, hashable
    when its values are."""

    __slots__ = ("_d",)

    def __init__(self, d=()):
        object.__setattr__(self, "_d", dict(d))

    def __getitem__(self, k):
        return self._d[k]

    def __iter__(self):
        return iter(self._d)

    def __len__(self):
        return len(self._d)

    def __setattr__(self, k, v):
        raise AttributeError("FrozenMap is read-only")

    def __hash__(self):
        return hash(tuple(self._d.items()))

    def __eq__(self, other):
        return isinstance(other, Mapping) and dict(self._d) == dict(other)

    def __repr__(self):
        return f"FrozenMap({self._d!r})"

    def __reduce__(self):
        return (FrozenMap, (self._d,))


def freeze(v):
    """TOML-shaped data made immutable: tables -> :class:`FrozenMap`, arrays -> tuples (recursively)."""
    if isinstance(v, Mapping):
        return FrozenMap({k: freeze(x) for k, x in v.items()})
    if isinstance(v, (list, tuple)):
        return tuple(freeze(x) for x in v)
    return v


def thaw(v):
    """The inverse of :func:`freeze`: plain dicts and lists (new objects, safe to hand on)."""
    if isinstance(v, Mapping):
        return {k: thaw(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [thaw(x) for x in v]
    return v
