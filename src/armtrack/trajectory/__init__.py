"""armtrack.trajectory: references (helix, circle, cosine, splines, CSV) and moving targets.

Everything is vectorised over times ``t`` (T,) and returns a
:class:`Kinematics` (position, velocity, acceleration).  Registries map the
names used in scenario files to classes; an unknown name lists the valid
ones::

    >>> from armtrack.trajectory import make_reference, make_target
    >>> make_reference("helix").sample([0.0]).p.tolist()   # seed 003 eq. 9
    [[0.0, 0.5, 0.5]]
    >>> make_target("cosine").sample([0.0, 1.0]).p.shape
    (2, 3)
"""

from __future__ import annotations

from ..errors import InputError
from .references import (
    Circle,
    Cosine,
    CsvReference,
    CubicSplineReference,
    Helix,
    Kinematics,
    QuinticSplineReference,
    as_times,
    load_csv,
)
from .targets import (
    CosineTarget,
    Figure8Target,
    HelixTarget,
    LissajousTarget,
    ManoeuvreTarget,
    RandomJerkTarget,
    SingerTarget,
    van_loan,
)

__all__ = [
    "Kinematics",
    "Helix",
    "Circle",
    "Cosine",
    "CubicSplineReference",
    "QuinticSplineReference",
    "CsvReference",
    "load_csv",
    "as_times",
    "CosineTarget",
    "HelixTarget",
    "Figure8Target",
    "LissajousTarget",
    "ManoeuvreTarget",
    "SingerTarget",
    "RandomJerkTarget",
    "van_loan",
    "REFERENCES",
    "TARGETS",
    "PRESETS",
    "get_reference",
    "get_target",
    "make_reference",
    "make_target",
    "make_preset",
]

#: Task/joint references by scenario name.
REFERENCES = {
    "helix": Helix,
    "circle": Circle,
    "cosine": Cosine,
    "cubic_spline": CubicSplineReference,
    "quintic_spline": QuinticSplineReference,
    "csv": CsvReference,
}

#: Moving targets by scenario name (``singer`` and ``random_jerk`` are random:
#: they have ``simulate(t, rng, batch)`` instead of ``sample(t)``).
TARGETS = {
    "cosine": CosineTarget,
    "helix": HelixTarget,
    "figure8": Figure8Target,
    "lissajous": LissajousTarget,
    "manoeuvre": ManoeuvreTarget,
    "singer": SingerTarget,
    "random_jerk": RandomJerkTarget,
}

#: The seeds' own trajectories, by name.
PRESETS = {
    "seed003_helix": Helix,  # defaults are seed 003 eq. 9
    "seed002_circle": Circle.seed002,
    "liu_circle": Circle.liu,
    "seed000_cosine": CosineTarget,  # principled reconstruction, see targets.py
}


def _lookup(table: dict, kind: str, name: str):
    try:
        return table[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown {kind} {name!r}; valid: {', '.join(sorted(table))}") from None


def get_reference(name: str):
    """The reference class registered as ``name``."""
    return _lookup(REFERENCES, "reference", name)


def get_target(name: str):
    """The target class registered as ``name``."""
    return _lookup(TARGETS, "target", name)


def _build(cls, kind, name, kwargs):
    try:
        return cls(**kwargs)
    except TypeError as e:
        raise InputError(f"bad options for {kind} {name!r}: {e}") from None


def make_reference(name: str, **kwargs):
    """Build a reference by name; ``make_reference("csv", path=...)`` loads a file."""
    cls = get_reference(name)
    if cls is CsvReference and "path" in kwargs:
        kwargs = dict(kwargs)
        return load_csv(kwargs.pop("path"), **kwargs)
    return _build(cls, "reference", name, kwargs)


def make_target(name: str, **kwargs):
    """Build a target by name with keyword parameters."""
    return _build(get_target(name), "target", name, kwargs)


def make_preset(name: str):
    """One of the seeds' trajectories (see :data:`PRESETS`)."""
    return _lookup(PRESETS, "preset", name)()
