"""The contract between compiled control laws and the simulator's fused loop.

A controller family that can run inside the fused Numba loop of
:mod:`armtrack.sim._numba` provides, on its own class (declarations are not
inherited: a subclass may change ``step``):

``FUSED_LAW``
    A Numba function compiled with the signature :data:`LAW_SIG`: the
    family's ``step`` for **one episode at one tick**, written with scalar
    loops and the robot kernels of :mod:`armtrack.robot._dynamics_numba`::

        law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u)

    ====== ===================================================================
    t      time of the tick (s)
    h      time since the previous tick (s); 0.0 at the first tick (as the
           NumPy ``step`` sees ``state.t is None``)
    q, qd  (n,) measured joint positions and velocities
    r      (nr,) the reference at t, packed as ``FUSED_REFERENCE`` (or
           ``fused_reference``) says
    G      (ng,) the episode's constant parameters (gains, flags), packed by
           ``fused_setup``
    Z      (nz,) the episode's controller state, updated in place
    Pc     (K,) the controller's model packed by
           :func:`armtrack.robot._dynamics_numba.pack_params` (a dummy row
           when the family needs no model)
    mdh    1 for modified DH, 0 for standard DH
    W      workspace of the robot kernels (``work_size(n)`` floats)
    S      scratch of ``SCRATCH_PER_JOINT * n`` floats for the law itself
    u      (n,) output: the command (its meaning is the family's
           ``command_type``)
    ====== ===================================================================

``FUSED_FIELDS``
    The Params fields the law implements.  The loop runs a family only when
    every field of its Params dataclass is listed, so adding a field
    without implementing it makes ``fast="auto"`` fall back to NumPy (and
    ``fast=True`` raise), never silently ignore it.

``FUSED_REFERENCE``
    Names of :class:`armtrack.control.base.Reference` fields packed, in
    order, into ``r`` (each ``n`` wide); the first is required, missing
    later ones are zeros (as the NumPy steps default ``qd_d``, ``qdd_d``).

``fused_reference(params, r, ts, B, n) -> (ns, B', nr)`` (optional)
    Packs the sampled :class:`~armtrack.control.base.Reference` ``r`` at
    times ``ts`` itself, instead of ``FUSED_REFERENCE``'s joint fields: the
    task-space laws take ``[p_d, v_d, a_d]`` from ``x_d`` / ``xd_d`` /
    ``xdd_d``, the ILC player adds its table row.

``fused_setup(params, robot, B, q0, qd0, inertials) -> FusedSetup``
    A static method run once in Python: the (B, ng) parameters, the (B, nz)
    initial state (it may use the initial measurement ``q0``, ``qd0``,
    which is what the first tick sees, the fused loop having no sensor
    delay) and whether the law reads the model ``Pc``.

``FUSED_CLOSED_FORMS`` (optional)
    The closed forms (``robot.closed_form.kind``, e.g. ``"liu2link"``) the
    law reads in ``Pc`` (then packed in that closed form's layout of
    :func:`~armtrack.robot._dynamics_numba.pack_params`; ``fused_setup``
    tells the law which layout it gets, through ``G``).  Without it a
    closed-form controller model makes ``fast="auto"`` fall back to NumPy.

``fused_error(params, robot, Z, b, t) -> Exception | None`` (optional)
    A law stops its episode on purpose by writing NaN into ``u`` (the loop
    reports a non-finite derivative at that tick), leaving the cause in its
    state.  When episode ``b`` stopped at time ``t``, the simulator calls
    this with the episode's final state row ``Z`` and the controller's
    ``robot``; an exception returned is raised instead of the
    :class:`~armtrack.errors.DivergenceError` -- the error the NumPy
    ``step`` raises there (e.g. a singular task Jacobian).

Laws are called through a function pointer (Numba's first-class
``FunctionType``), so the loop is compiled once, cached on disk, and does
not recompile for a new family; a call costs a few nanoseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import types

__all__ = ["LAW_SIG", "LAW_TYPE", "SCRATCH_PER_JOINT", "FusedSetup"]

_V = types.float64[::1]

#: Signature every ``FUSED_LAW`` is compiled with (see the module docstring).
LAW_SIG = types.void(types.float64, types.float64, _V, _V, _V, _V, _V, _V, types.int64, _V, _V, _V)

#: The first-class function type of a law, as the fused loop receives it.
LAW_TYPE = types.FunctionType(LAW_SIG)

#: Scratch floats per joint given to a law (``S``).
SCRATCH_PER_JOINT = 32


@dataclass(frozen=True, eq=False)
class FusedSetup:
    """What ``fused_setup`` returns.

    Attributes
    ----------
    G : (B, ng) float64 ndarray
        Per-episode constant parameters of the law.
    Z : (B, nz) float64 ndarray
        Initial controller state (``nz`` may be 0).
    model : bool
        True when the law reads the controller's model (``Pc``).
    """

    G: np.ndarray
    Z: np.ndarray
    model: bool

    def __post_init__(self):
        for nm in ("G", "Z"):
            a = np.ascontiguousarray(getattr(self, nm), dtype=np.float64)
            if a.ndim != 2:
                raise ValueError(f"FusedSetup.{nm} must be 2-D (B, k), got shape {a.shape}")
            object.__setattr__(self, nm, a)
