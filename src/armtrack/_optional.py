"""Optional dependencies: one place that imports them and says what to install.

A command that needs an extra (``pip install 'armtrack[cluster]'`` for Dask,
``[bench]`` for the peer libraries) raises :class:`MissingDependency`, an
:class:`~armtrack.errors.InputError`: the CLI prints one line with the pip
command and exits with status 2, never an ``ImportError`` traceback.
"""

from __future__ import annotations

import importlib

from armtrack.errors import InputError

__all__ = ["EXTRAS", "MissingDependency", "require"]

#: module -> (distribution on PyPI, armtrack extra that installs it)
EXTRAS = {
    "distributed": ("dask[distributed]", "cluster"),
    "dask": ("dask[distributed]", "cluster"),
    "pinocchio": ("pin", "bench"),
    "roboticstoolbox": ("roboticstoolbox-python", "bench"),
    "spatialmath": ("roboticstoolbox-python", "bench"),
    "mujoco": ("mujoco", "bench"),
}


class MissingDependency(InputError):
    """An optional package a command needs is not installed."""


def require(module: str, purpose: str):
    """Import and return ``module``, or raise :class:`MissingDependency` naming the pip command.

    Parameters
    ----------
    module : str
        Top-level module name, e.g. ``"distributed"``.
    purpose : str
        What needs it, for the message ("sweeps on a Dask scheduler").
    """
    try:
        return importlib.import_module(module)
    except ImportError as e:
        if e.name is not None and e.name.split(".")[0] != module.split(".")[0]:
            raise  # the package is there but broken: not a missing extra
        dist, extra = EXTRAS.get(module.split(".")[0], (module, None))
        how = f"pip install 'armtrack[{extra}]' (or pip install '{dist}')" if extra else f"pip install '{dist}'"
        raise MissingDependency(f"{purpose} needs the Python package {dist!r}, which is not installed: {how}",
                                path=module) from None
