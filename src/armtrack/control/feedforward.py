"""Computed torque on the controller's (nominal) model plus a learnt feedforward torque table.

::

    tau(t) = M^(q) (qdd_d + Kd (qd_d - qd) + Kp (q_d - q)) + C^(q, qd) qd + g^(q) + u_ff(t)

``M^, C^, g^`` are the controller's model (which may differ from the plant:
model mismatch is the simulator's business), ``u_ff`` a table of joint
torques sampled every ``period`` seconds, one row per episode or shared,
held beyond its end (the index is ``j = min(round(t / period), K - 1)``, as
:class:`~armtrack.control.learning.ILCFeedforward`).  With ``u_ff = 0`` this
is :class:`~armtrack.control.basic.ComputedTorque` without model friction.
Whatever produced the table -- an ILC law, an identified model evaluated
along the reference, a learnt residual -- the feedback law stays the same,
so rows of an experiment that differ only in ``u_ff`` are comparable.

The family is a library class, not a scenario-file name (it is not
registered): pass the class itself to :func:`armtrack.sim.simulate`.  It runs
on the fused Numba loop (its compiled law is in
:mod:`armtrack.control._feedforward_numba`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armtrack._fused import FusedSetup
from armtrack.control import _feedforward_numba
from armtrack.control.base import Controller, Measurement, Reference, as_gain, gain, gain_rows
from armtrack.errors import InputError
from armtrack.robot import dynamics as _dyn

__all__ = ["ComputedTorqueFeedforward", "ComputedTorqueFeedforwardParams", "TorqueTable", "table_index"]


class TorqueTable:
    """A feedforward table (K, B or 1, n) that describes itself by its shape.

    Use it as ``ComputedTorqueFeedforwardParams.u`` for long tables: a run log
    records its controller parameters, and a raw array would be written into
    that record value by value (millions of numbers for 10 s x 50 episodes).
    ``np.asarray(table)`` is the array.
    """

    def __init__(self, values):
        self.values = np.asarray(values, dtype=float)

    def __array__(self, dtype=None, copy=None):
        return self.values if dtype is None else self.values.astype(dtype, copy=False)

    def __repr__(self):
        v = self.values
        rms = float(np.sqrt(np.mean(v * v))) if v.size else 0.0
        return f"TorqueTable(shape={v.shape}, rms={rms:.4g})"


@dataclass(frozen=True, eq=False)
class ComputedTorqueFeedforwardParams:
    """Outer-loop gains (1/s^2, 1/s) and the feedforward torque table.

    Attributes
    ----------
    u : (K, B or 1, n) array or TorqueTable
        Feedforward joint torques (N m or N) at ``t = j * period``.
    period : float
        Sample period of the table (s).
    Kp, Kd : gains
        Scalar, (n,) or (B, n).
    """

    u: object
    period: float = 1e-3
    Kp: object = gain(100.0)
    Kd: object = gain(20.0)


def table_index(t, period: float, K: int) -> np.ndarray:
    """Row of a table sampled every ``period`` used at times ``t``: ``min(round(t / period), K - 1)``."""
    return np.minimum(np.rint(np.asarray(t, float) / period).astype(np.int64), K - 1)


def _check(params, B, n):
    u = np.asarray(params.u, float)
    if u.ndim != 3 or u.shape[2] != n or u.shape[1] not in (1, B) or u.shape[0] < 1:
        raise InputError(f"expected u of shape (K, {B} or 1, {n}), got {u.shape}", path="u")
    if not np.all(np.isfinite(u)):
        raise InputError("expected finite feedforward torques", path="u")
    if not (np.isfinite(params.period) and params.period > 0):
        raise InputError("expected a period > 0", path="period")
    return u


class ComputedTorqueFeedforward(Controller):
    """Computed torque on the controller's model plus ``u_ff(t)`` (see the module docstring)."""

    command_type = "torque"
    Params = ComputedTorqueFeedforwardParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of the Params.
    FUSED_LAW = _feedforward_numba.computed_torque_ff_law
    FUSED_FIELDS = frozenset({"u", "period", "Kp", "Kd"})
    FUSED_REFERENCE = ("q_d", "qd_d", "qdd_d")

    @staticmethod
    def fused_setup(params, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        _check(params, B, robot.n)
        # the computed-torque law's G layout, friction mode 0 (the model has no friction terms)
        return FusedSetup(gain_rows(params, ("Kp", "Kd"), B, robot.n, (0.0,)), np.zeros((B, 0)), True)

    @staticmethod
    def fused_reference(params, r: Reference, ts, B: int, n: int) -> np.ndarray:
        """Rows ``[q_d, qd_d, qdd_d, u_ff(j)]`` (ns, B', 4n) with the table index of :meth:`step`."""
        (q_d,) = r.require("q_d")
        u = np.asarray(params.u, float)
        j = table_index(ts, params.period, u.shape[0])
        ns = len(ts)
        parts = [np.asarray(q_d, float).reshape(ns, -1, n)]
        for v in (r.qd_d, r.qdd_d):
            parts.append(np.zeros((ns, 1, n)) if v is None else np.asarray(v, float).reshape(ns, -1, n))
        parts.append(u[j])
        Br = max(p.shape[1] for p in parts)
        out = np.empty((ns, Br, 4 * n))
        for k, p in enumerate(parts):
            out[:, :, k * n:(k + 1) * n] = p
        return out

    @staticmethod
    def init(params, robot, B: int, rng, inertials=None):
        u = _check(params, B, robot.n)
        if inertials is None:
            inertials = _dyn.inertials_of(robot)
        return {"robot": robot, "inertials": inertials, "u": u, "B": B,
                "Kp": as_gain(params.Kp, B, robot.n, "Kp"), "Kd": as_gain(params.Kd, B, robot.n, "Kd")}

    @staticmethod
    def step(params, state, t, meas: Measurement, ref: Reference):
        (q_d,) = ref.require("q_d")
        qd_d = ref.qd_d if ref.qd_d is not None else np.zeros_like(meas.qd)
        qdd_d = ref.qdd_d if ref.qdd_d is not None else 0.0
        v = qdd_d + state["Kd"] * (qd_d - meas.qd) + state["Kp"] * (q_d - meas.q)
        tau = _dyn.rnea(state["robot"], meas.q, meas.qd, v, inertials=state["inertials"], friction=False)
        u = state["u"]
        j = int(table_index(t, params.period, u.shape[0]))
        return np.broadcast_to(tau + u[j], (state["B"], u.shape[2])).copy(), state
