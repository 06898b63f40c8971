"""Task-space PD tracking of a tool-point path: closed-loop inverse kinematics
(CLIK) for position-commanded plants and resolved-acceleration control (RAC)
for torque-commanded rigid-body plants.

Both act on the *task-space* position error ``e = p_d - p(q)`` and its rate
``de = v_d - J(q) qd`` and map the PD correction to the joints through the
(damped least-squares) inverse of the translational Jacobian ``J`` (3, n):

* :class:`TaskPD` (``"task_pd_clik"``, position commands) -- resolved-rate
  CLIK (Siciliano 1990; Siciliano et al., *Robotics*, sec. 3.7)::

      qd_c = J^+ (v_d + Kp e + Td de),     q_c <- q_c + h qd_c,   command q_c

  With an ideal servo (q = q_c) the error obeys ``(1 + Td) de/dt = -Kp e``
  (first order, rate ``Kp / (1 + Td)``); with a first-order servo lag T
  the loop is ``T e'' + (1 + Td) e' + Kp e = 0`` per axis, so Td is the
  damping term.  Kp is in 1/s, Td is dimensionless.

* :class:`ResolvedAcceleration` (``"task_pd_rac"``, torques) -- Luh, Walker
  & Paul (1980)::

      qdd_c = J^+ (a_d + Kp e + Td de - Jdot qd),   tau = M(q) qdd_c + C(q, qd) qd + g(q)

  With an exact model ``e'' + Td e' + Kp e = 0`` (Kp in 1/s^2, Td in 1/s).

Shapes: q, qd, commands (B, n); gains scalar, (3,) or (B, 3) (one value per
task axis, so one batched run sweeps gains across episodes).

Both laws run in the simulator's compiled loop (their ``FUSED_LAW`` laws are
in :mod:`armtrack.control._task_numba`); control/ never imports sim/.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armtrack._fused import FusedSetup
from armtrack.control import _task_numba
from armtrack.control.base import Controller, Measurement, Reference, as_gain, gain, gain_rows, register
from armtrack.reference import TaskReference  # noqa: F401 (re-exported)
from armtrack.errors import InputError
from armtrack.robot import kinematics as kin
from armtrack.robot import dynamics as _dyn

__all__ = ["TaskReference", "TaskPD", "TaskPDParams", "TaskPDState", "ResolvedAcceleration",
           "ResolvedAccelerationParams", "dls_solve"]


# ---------------------------------------------------------------------------
# Shared pieces
# ---------------------------------------------------------------------------
def dls_solve(J, v, damping: float = 0.0) -> np.ndarray:
    """Damped least-squares ``J^T (J J^T + lambda^2 I)^-1 v``.

    Parameters
    ----------
    J : (B, m, n)
    v : (B, m)
    damping : float
        lambda (units of J's entries, m/rad here); 0 gives the exact
        (right pseudo-) inverse.

    Returns
    -------
    (B, n)
    """
    m = J.shape[-2]
    A = J @ np.swapaxes(J, -1, -2) + (damping * damping) * np.eye(m)
    y = np.linalg.solve(A, v[..., None])[..., 0]
    return np.einsum("bmn,bm->bn", J, y)


def _task_rows(r: Reference, ts, B: int, with_acc: bool) -> np.ndarray:
    """Reference rows ``[p_d, v_d(, a_d)]`` (ns, B', 6 or 9) of the fused task laws."""
    X, V = r.require("x_d", "xd_d")
    ns = len(ts)

    def lead(a, tail):
        a = np.asarray(a, float)
        return a.reshape((ns, -1) + tail)
    parts = [lead(X, (4, 4))[..., :3, 3], lead(V, (6,))[..., :3]]
    if with_acc:
        parts.append(np.zeros((ns, 1, 3)) if r.xdd_d is None else lead(r.xdd_d, (6,))[..., :3])
    Br = max(p.shape[1] for p in parts)
    return np.concatenate([np.broadcast_to(p, (ns, Br, 3)) for p in parts], axis=2)


def _task_errors(robot, meas: Measurement, ref: Reference):
    X, V = ref.require("x_d", "xd_d")
    B = meas.q.shape[0]
    T, J6 = kin.fkine_jacobian(robot, meas.q)
    J = J6[:, :3]
    p = T[:, :3, 3]
    p_d = np.broadcast_to(np.asarray(X)[..., :3, 3], (B, 3))
    v_d = np.broadcast_to(np.asarray(V)[..., :3], (B, 3))
    vel = np.einsum("bmn,bn->bm", J, meas.qd)
    return J, p_d - p, v_d, v_d - vel


# ---------------------------------------------------------------------------
# CLIK (position commands)
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TaskPDParams:
    """Gains and settings of :class:`TaskPD`.

    Attributes
    ----------
    Kp : scalar, (3,) or (B, 3)
        Proportional gain on the task position error (1/s).
    Td : scalar, (3,) or (B, 3)
        Gain on the task velocity error (dimensionless).
    period : float
        Control period h (s) used to integrate the joint-rate command; must
        equal the simulator's ``1 / control_rate`` (``dt`` by default).
    damping : float
        Damped-least-squares lambda (m); 0 = exact inverse.
    feedforward : bool
        Add the desired velocity ``v_d`` (textbook CLIK); without it the
        law is a pure PD on the error.
    """

    Kp: object = gain(100.0)
    Td: object = gain(0.0)
    period: float = 1e-3
    damping: float = 1e-3
    feedforward: bool = True


@dataclass(frozen=True, eq=False)
class TaskPDState:
    """State of :class:`TaskPD` / :class:`ResolvedAcceleration`.

    Attributes
    ----------
    robot, inertials : the controller's model
    Kp, Td : (B, 3) ndarray
    q_c : (B, n) ndarray or None
        Integrated joint command (None until the first tick, which starts it
        at the measured q).
    """

    robot: object
    inertials: object
    Kp: np.ndarray
    Td: np.ndarray
    q_c: np.ndarray | None = None


@register("task_pd_clik")
class TaskPD(Controller):
    """Resolved-rate CLIK with a PD on the task error (position command)."""

    command_type = "position"
    Params = TaskPDParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of TaskPDParams.
    FUSED_LAW = _task_numba.clik_law
    FUSED_FIELDS = frozenset({"Kp", "Td", "period", "damping", "feedforward"})
    FUSED_REFERENCE = ("x_d", "xd_d")

    @staticmethod
    def fused_setup(params: TaskPDParams, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        TaskPD.init(params, robot, B, None)                  # the same checks of period and damping
        G = gain_rows(params, ("Kp", "Td"), B, 3, (float(params.period), float(params.damping),
                                                   float(bool(params.feedforward)), *robot.tool[:3, 3]))
        return FusedSetup(G, np.zeros((B, robot.n + 1)), True)

    @staticmethod
    def fused_reference(params: TaskPDParams, r: Reference, ts, B: int, n: int) -> np.ndarray:
        return _task_rows(r, ts, B, with_acc=False)

    @staticmethod
    def init(params: TaskPDParams, robot, B: int, rng, inertials=None) -> TaskPDState:
        if not (np.isfinite(params.period) and params.period > 0):
            raise InputError(f"expected a control period > 0 s, got {params.period}", path="period")
        if not (np.isfinite(params.damping) and params.damping >= 0):
            raise InputError(f"expected damping >= 0, got {params.damping}", path="damping")
        return TaskPDState(robot, None, as_gain(params.Kp, B, 3, "Kp"), as_gain(params.Td, B, 3, "Td"))

    @staticmethod
    def step(params: TaskPDParams, state: TaskPDState, t, meas: Measurement, ref: Reference):
        J, e, v_d, de = _task_errors(state.robot, meas, ref)
        v = state.Kp * e + state.Td * de
        if params.feedforward:
            v = v + v_d
        qd_c = dls_solve(J, v, params.damping)
        q_c = meas.q if state.q_c is None else state.q_c
        q_c = q_c + params.period * qd_c
        return q_c, TaskPDState(state.robot, None, state.Kp, state.Td, q_c)


# ---------------------------------------------------------------------------
# Resolved-acceleration control (torques)
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ResolvedAccelerationParams:
    """Gains of :class:`ResolvedAcceleration`.

    Attributes
    ----------
    Kp : scalar, (3,) or (B, 3)
        Task stiffness (1/s^2).
    Td : scalar, (3,) or (B, 3)
        Task damping (1/s).
    damping : float
        Damped-least-squares lambda (m).
    friction_comp : bool
        Add the model's joint friction to the torque.
    """

    Kp: object = gain(400.0)
    Td: object = gain(40.0)
    damping: float = 1e-3
    friction_comp: bool = False


@register("task_pd_rac")
class ResolvedAcceleration(Controller):
    """Task-space PD through the inverse Jacobian plus inverse dynamics (torque command)."""

    command_type = "torque"
    Params = ResolvedAccelerationParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of the Params.
    FUSED_LAW = _task_numba.rac_law
    FUSED_FIELDS = frozenset({"Kp", "Td", "damping", "friction_comp"})
    FUSED_REFERENCE = ("x_d", "xd_d", "xdd_d")

    @staticmethod
    def fused_setup(params: ResolvedAccelerationParams, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        fric = 1.0 if params.friction_comp else 0.0          # the robot kernels' viscous + sign mode
        G = gain_rows(params, ("Kp", "Td"), B, 3, (float(params.damping), fric, *robot.tool[:3, 3]))
        return FusedSetup(G, np.zeros((B, 0)), True)

    @staticmethod
    def fused_reference(params: ResolvedAccelerationParams, r: Reference, ts, B: int, n: int) -> np.ndarray:
        return _task_rows(r, ts, B, with_acc=True)

    @staticmethod
    def init(params: ResolvedAccelerationParams, robot, B: int, rng, inertials=None) -> TaskPDState:
        if inertials is None:
            inertials = _dyn.inertials_of(robot)
        return TaskPDState(robot, inertials, as_gain(params.Kp, B, 3, "Kp"), as_gain(params.Td, B, 3, "Td"))

    @staticmethod
    def step(params: ResolvedAccelerationParams, state: TaskPDState, t, meas: Measurement, ref: Reference):
        J, e, v_d, de = _task_errors(state.robot, meas, ref)
        B = meas.q.shape[0]
        a_d = np.zeros((B, 3)) if ref.xdd_d is None else np.broadcast_to(np.asarray(ref.xdd_d)[..., :3], (B, 3))
        Jd = kin.jacobian_dot(state.robot, meas.q, meas.qd)[:, :3]
        a = a_d + state.Kp * e + state.Td * de - np.einsum("bmn,bn->bm", Jd, meas.qd)
        qdd_c = dls_solve(J, a, params.damping)
        tau = _dyn.rnea(state.robot, meas.q, meas.qd, qdd_c, inertials=state.inertials,
                        friction=params.friction_comp)
        return tau, state
