"""Interface of the control layer: references, measurements, the controller
protocol, a registry, and a thin stateful shell.

Every controller family (``PD``, ``ComputedTorque``, ...) is a class of
static, pure functions over a frozen params dataclass and an explicit state
(DESIGN.md convention 2)::

    state = Family.init(params, robot, B, rng, inertials=None)
    command, state = Family.step(params, state, t, meas, ref)

* ``robot`` / ``inertials`` are the *controller's* model: they may differ
  from the plant's (model mismatch is the simulator's business, not the
  controller's).
* ``meas`` is a :class:`Measurement` with ``q``, ``qd`` of shape (B, n).
* ``ref`` is a :class:`Reference`; joint-space controllers read ``q_d``,
  ``qd_d``, ``qdd_d`` (B, n); task-space controllers read ``x_d`` etc.
* ``command`` is a (B, n) array whose meaning is the family's
  ``command_type``: joint torques (N m / N), joint positions (rad / m) or
  joint velocities.

Gains in params may be scalars, (n,) or (B, n) arrays, so one batched run
sweeps gains across episodes (convention 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Literal

import numpy as np

from armtrack.errors import InputError
from armtrack.reference import Reference  # the data type lives low (armtrack.reference); re-exported here

__all__ = [
    "Reference", "Measurement", "Controller", "ControllerShell", "CommandType",
    "register", "get_controller", "registered_controllers", "as_gain", "gain_rows", "gain",
]

CommandType = Literal["torque", "position", "velocity"]


@dataclass(frozen=True, eq=False)
class Measurement:
    """What a controller sees (possibly delayed, held or estimated).

    Attributes
    ----------
    q, qd : (B, n) ndarray
        Joint positions and velocities.
    extra : dict of str -> ndarray
        Anything else a sensor or estimator provides (e.g. tool position).
    """

    q: np.ndarray
    qd: np.ndarray
    extra: dict = field(default_factory=dict)


def as_gain(value, B: int, n: int, name: str = "gain") -> np.ndarray:
    """Broadcast a gain (scalar, (n,) or (B, n)) to a (B, n) float array."""
    g = np.asarray(value, dtype=float)
    try:
        out = np.broadcast_to(g, (B, n)).copy()
    except ValueError:
        raise InputError(f"expected a scalar, ({n},) or ({B}, {n}) array, got shape {g.shape}",
                         path=name) from None
    if not np.all(np.isfinite(out)):
        raise InputError("expected finite numbers", path=name)
    return out


def gain(default):
    """A Params field that is a gain: a scalar, one value per joint (or task row), or (B, n).

    ``Kp: object = gain(100.0)`` declares it (field metadata ``{"gain": True}``):
    scenario files then accept a number or an array for it, and a sweep may
    give every episode of one batched simulation its own value.
    """
    return field(default=default, metadata={"gain": True})


def gain_rows(params, names, B: int, n: int, scalars=()) -> np.ndarray:
    """Per-episode rows of a compiled law's parameters (``G`` of :mod:`armtrack._fused`).

    Parameters
    ----------
    params : Params dataclass
    names : sequence of str
        Gain fields, each broadcast by :func:`as_gain` to (B, n), in order.
    scalars : sequence of float
        Values appended to every row (limits, flags as 0.0 / 1.0).

    Returns
    -------
    (B, len(names) n + len(scalars)) float64 ndarray
    """
    cols = [as_gain(getattr(params, nm), B, n, nm) for nm in names]
    cols.append(np.broadcast_to(np.asarray(scalars, dtype=float), (B, len(scalars))))
    return np.ascontiguousarray(np.concatenate(cols, axis=1))


class Controller:
    """Base of every controller family.  Subclasses set ``command_type`` and
    ``Params`` and implement the two static methods below.

    A family that the simulator's fused Numba loop (:mod:`armtrack.sim._numba`)
    can run provides its own compiled step, declared on its own class
    (declarations are not inherited: a subclass may change ``step``):
    ``FUSED_LAW`` (a Numba function of signature
    :data:`armtrack._fused.LAW_SIG`), ``FUSED_FIELDS`` (the Params fields
    that law implements), ``FUSED_REFERENCE`` (the reference fields it reads)
    and a static ``fused_setup``; the contract is in :mod:`armtrack._fused`.
    ``simulate(fast=...)`` uses the fused loop only when every field of the
    params dataclass is listed, so adding a Params field without
    implementing it in the law makes ``fast="auto"`` fall back to the NumPy
    path (and ``fast=True`` raise) instead of ignoring the field.
    ``FUSED_SOA`` optionally names the struct-of-arrays SIMD kernel that
    also implements the family (PD and computed torque);
    ``FUSED_CLOSED_FORMS`` the closed-form models the law reads (the
    task-space families: ``liu2link``); ``fused_error`` the error a law that
    stops an episode on purpose stands for (a singular Jacobian).
    """

    command_type: ClassVar[CommandType] = "torque"
    Params: ClassVar[type] = object
    name: ClassVar[str] = ""
    FUSED_LAW: ClassVar[object] = None
    FUSED_FIELDS: ClassVar[frozenset] = frozenset()
    FUSED_REFERENCE: ClassVar[tuple] = ()
    FUSED_SOA: ClassVar[str | None] = None

    @staticmethod
    def init(params, robot, B: int, rng: np.random.Generator, inertials=None) -> Any:
        """Initial controller state for B episodes."""
        raise NotImplementedError

    @staticmethod
    def step(params, state, t: float, meas: Measurement, ref: Reference):
        """One control tick.  Returns ``(command (B, n), new_state)``."""
        raise NotImplementedError


_REGISTRY: dict[str, type] = {}


def register(name: str):
    """Class decorator: make a controller family available as ``name`` in scenario files."""
    def deco(cls):
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise InputError(f"controller name {name!r} is already registered to "
                             f"{_REGISTRY[name].__name__}")
        if getattr(cls, "command_type", None) not in ("torque", "position", "velocity"):
            raise InputError(f"{cls.__name__}.command_type must be 'torque', 'position' or "
                             f"'velocity', got {getattr(cls, 'command_type', None)!r}")
        _REGISTRY[name] = cls
        cls.name = name
        return cls
    return deco


def registered_controllers() -> list[str]:
    """Sorted names of the registered controller families."""
    _load_builtin()
    return sorted(_REGISTRY)


def get_controller(name: str) -> type:
    """The controller family registered as ``name`` (raises InputError listing valid names)."""
    _load_builtin()
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown controller {name!r}; valid names: {', '.join(sorted(_REGISTRY))}",
                         path="controller") from None


_BUILTIN_MODULES = ("basic", "robust", "task_space", "rbf", "task_pd", "learning")


def _load_builtin():
    # Import the shipped families so their @register decorators have run.
    import importlib

    for m in _BUILTIN_MODULES:
        name = f"armtrack.control.{m}"
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name != name:
                raise


class ControllerShell:
    """Stateful convenience wrapper: ``reset(seed)`` then ``__call__(t, meas, ref)``.

    Parameters
    ----------
    family : Controller subclass
    params : the family's Params
    robot, inertials : the controller's model
    B : int
        Number of episodes.
    """

    def __init__(self, family, params, robot, B: int = 1, inertials=None):
        self.family, self.params, self.robot, self.B, self.inertials = family, params, robot, B, inertials
        self.state = None

    @property
    def command_type(self) -> str:
        return self.family.command_type

    def reset(self, seed=None):
        rng = np.random.default_rng(seed)
        self.state = self.family.init(self.params, self.robot, self.B, rng, inertials=self.inertials)
        return self.state

    def __call__(self, t: float, meas: Measurement, ref: Reference) -> np.ndarray:
        if self.state is None:
            raise InputError("call reset(seed) before stepping the controller")
        cmd, self.state = self.family.step(self.params, self.state, t, meas, ref)
        return cmd
