"""Reproductions of the seed papers' experiments, and studies written up the same way.

:data:`REPRODUCTIONS` are the seed papers: ``armtrack reproduce all`` runs
exactly these (the main job, with its time budget) and indexes them.
:data:`STUDIES` are reproduction-style reports of the project's own issues
(``transfer``: issue 17, part 2), run only by name, never by ``all``.
Each entry of either names a module with a function
``run(out_dir: Path, *, quick: bool = False, progress=None) -> dict`` that
writes ``results.json``, ``report.html`` and PNG figures into ``out_dir``
(``DIR/NAME`` of ``armtrack reproduce NAME --out DIR``) and returns the
results.  ``quick`` shrinks the work (fewer seeds / iterations) for tests;
``progress`` is an optional callable ``progress(done: float, total: float,
text: str)`` for progress bars.
"""

from __future__ import annotations

import importlib.util

from armtrack.errors import InputError

#: The seed papers: what ``armtrack reproduce all`` runs.
REPRODUCTIONS = {
    "seed000": "armtrack.experiments.reproduce.seed000",
    "seed002": "armtrack.experiments.reproduce.seed002",
    "seed003": "armtrack.experiments.reproduce.seed003",
}

#: Studies of the project's issues, in the same format; runnable by name only (not part of ``all``).
STUDIES = {
    "transfer": "armtrack.experiments.reproduce.transfer",
}


def names() -> list[str]:
    """Every runnable name: the seed papers, then the studies."""
    return [*REPRODUCTIONS, *STUDIES]


def available() -> list[str]:
    """Seed papers whose module exists in this installation (what ``all`` runs)."""
    out = []
    for k, mod in REPRODUCTIONS.items():
        if importlib.util.find_spec(mod) is not None:
            out.append(k)
    return out


def get(name: str):
    """The ``run`` function of a reproduction or study (unknown name lists the valid ones)."""
    mods = {**REPRODUCTIONS, **STUDIES}
    if name not in mods:
        raise InputError(f"unknown reproduction {name!r} (expected one of: {', '.join(mods)}, all)",
                         path="name")
    try:
        mod = importlib.import_module(mods[name])
    except ModuleNotFoundError as e:
        if e.name == mods[name]:
            raise InputError(f"reproduction {name!r} is not implemented yet", path="name") from None
        raise
    return mod.run
