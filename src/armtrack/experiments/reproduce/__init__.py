"""Reproductions of the seed papers' experiments.

Each entry of :data:`REPRODUCTIONS` names a module with a function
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

REPRODUCTIONS = {
    "seed000": "armtrack.experiments.reproduce.seed000",
    "seed002": "armtrack.experiments.reproduce.seed002",
    "seed003": "armtrack.experiments.reproduce.seed003",
}


def available() -> list[str]:
    """Names whose module exists in this installation."""
    out = []
    for k, mod in REPRODUCTIONS.items():
        if importlib.util.find_spec(mod) is not None:
            out.append(k)
    return out


def get(name: str):
    """The ``run`` function of a reproduction (unknown name lists the valid ones)."""
    if name not in REPRODUCTIONS:
        raise InputError(f"unknown reproduction {name!r} (expected one of: {', '.join(REPRODUCTIONS)}, all)",
                         path="name")
    try:
        mod = importlib.import_module(REPRODUCTIONS[name])
    except ModuleNotFoundError as e:
        if e.name == REPRODUCTIONS[name]:
            raise InputError(f"reproduction {name!r} is not implemented yet", path="name") from None
        raise
    return mod.run
