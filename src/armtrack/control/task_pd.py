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

:func:`clik_kinematic_fused` runs CLIK on a first-order position-servo
:class:`~armtrack.sim.plants.KinematicPlant` in one Numba kernel (the same
arithmetic as ``simulate(..., "task_pd_clik", plant=KinematicPlant(...))``,
tested equal to ~1e-12); it is what makes a 90-candidate gain search take a
fraction of a second.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from armtrack.control.base import Controller, Measurement, Reference, as_gain, register
from armtrack.errors import InputError
from armtrack.robot import kinematics as kin
from armtrack.robot._kin_numba import _fk_jac_work, robot_arrays
from armtrack.robot import dynamics as _dyn

__all__ = ["TaskReference", "TaskPD", "TaskPDParams", "TaskPDState", "ResolvedAcceleration",
           "ResolvedAccelerationParams", "dls_solve", "clik_kinematic_fused", "FusedResult"]


# ---------------------------------------------------------------------------
# Reference
# ---------------------------------------------------------------------------
class TaskReference:
    """A tool-point reference from a vectorised function of time.

    Parameters
    ----------
    fn : callable ts (K,) -> (p, v, a)
        Position (m), velocity (m/s), acceleration (m/s^2), each (K, 3) or
        (K, B', 3).
    q_fn : callable ts (K,) -> (q, qd, qdd), optional
        A joint reference for the same path (e.g. closed-form IK), each
        (K, n) or (K, B', n); it fills ``q_d`` etc. so that the run log has
        joint errors too.  Task-space controllers ignore it.

    ``sample(ts)`` gives a :class:`Reference` with ``x_d`` (K, B', 4, 4)
    (identity rotation: position-only task), ``xd_d``/``xdd_d`` (K, B', 6)
    (angular parts zero) and, with ``q_fn``, ``q_d``/``qd_d``/``qdd_d``.
    """

    def __init__(self, fn, q_fn=None):
        self.fn, self.q_fn = fn, q_fn

    @staticmethod
    def _b(a):
        a = np.asarray(a, float)
        return a[:, None] if a.ndim == 2 else a

    def sample(self, ts) -> Reference:
        ts = np.atleast_1d(np.asarray(ts, float))
        p, v, a = (self._b(x) for x in self.fn(ts))
        K, Bp = p.shape[:2]
        X = np.zeros((K, Bp, 4, 4))
        X[..., :3, :3] = np.eye(3)
        X[..., :3, 3] = p
        X[..., 3, 3] = 1.0
        V = np.zeros((K, Bp, 6))
        A = np.zeros((K, Bp, 6))
        V[..., :3], A[..., :3] = v, a
        kw = {}
        if self.q_fn is not None:
            kw = dict(zip(("q_d", "qd_d", "qdd_d"), (self._b(x) for x in self.q_fn(ts))))
        return Reference(x_d=X, xd_d=V, xdd_d=A, **kw)

    def positions(self, ts):
        """(p, v, a), each (K, B', 3), at times ``ts`` (K,)."""
        return tuple(self._b(x) for x in self.fn(np.atleast_1d(np.asarray(ts, float))))

    def __call__(self, t) -> Reference:
        r = self.sample(np.array([float(t)]))
        return r.take(0)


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

    Kp: object = 100.0
    Td: object = 0.0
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

    Kp: object = 400.0
    Td: object = 40.0
    damping: float = 1e-3
    friction_comp: bool = False


@register("task_pd_rac")
class ResolvedAcceleration(Controller):
    """Task-space PD through the inverse Jacobian plus inverse dynamics (torque command)."""

    command_type = "torque"
    Params = ResolvedAccelerationParams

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


# ---------------------------------------------------------------------------
# Fused CLIK + first-order position servo (Numba)
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FusedResult:
    """Samples of a fused CLIK run.

    Attributes
    ----------
    t : (S,) sample times (s)
    q : (S, B, n) joint positions
    qd : (S, B, n) joint velocities (servo output under the command of that step, as ``RunLog.qd``)
    tool_pos : (S, B, 3) tool positions (m)
    diverged : (B,) bool -- NaN/inf or |qd| > qd_bound (samples after it are NaN)
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tool_pos: np.ndarray
    diverged: np.ndarray


@nb.njit(cache=True)
def _servo(u, y, Tc, vl, out):
    for i in range(y.shape[0]):
        r = (u[i] - y[i]) / Tc[i]
        if r > vl[i]:
            r = vl[i]
        elif r < -vl[i]:
            r = -vl[i]
        out[i] = r


@nb.njit(cache=True, parallel=True)
def _clik_kernel(a, alpha, d, theta, offset, prism, mdh, base, tool, q0, kp, td, ff, lam, h,
                 pd, vd, Tc, vl, N, dt, kc, sample_steps, qd_bound, out_q, out_qd, out_p, diverged):
    B, n = q0.shape
    S = sample_steps.shape[0]
    bstride = 1 if pd.shape[1] > 1 else 0
    for b in nb.prange(B):
        x = q0[b].copy()
        u_prev = q0[b].copy()
        qc = q0[b].copy()
        cmd = q0[b].copy()
        qd = np.empty(n)
        T = np.empty((4, 4))
        J = np.empty((6, n))
        k1 = np.empty(n)
        k2 = np.empty(n)
        k3 = np.empty(n)
        k4 = np.empty(n)
        y = np.empty(n)
        A = np.empty((3, 3))
        v = np.empty(3)
        R = np.empty((3, 3))
        pw = np.empty(3)
        zs = np.empty((n, 3))
        os = np.empty((n, 3))
        Rn = np.empty((3, 3))
        Tcb = Tc[b]
        vlb = vl[b]
        s = 0
        bb = b * bstride
        for k in range(N + 1):
            _servo(u_prev, x, Tcb, vlb, qd)
            bad = False
            for i in range(n):
                if not (np.isfinite(x[i]) and np.isfinite(qd[i])) or abs(qd[i]) > qd_bound:
                    bad = True
            if bad:
                diverged[b] = True
                break
            if k % kc == 0:
                j = k // kc
                _fk_jac_work(a, alpha, d, theta, offset, prism, mdh, base, tool, x, T, J, True, R, pw, zs, os, Rn)
                for r in range(3):
                    vel = 0.0
                    for i in range(n):
                        vel += J[r, i] * qd[i]
                    e = pd[j, bb, r] - T[r, 3]
                    de = vd[j, bb, r] - vel
                    v[r] = kp[b, r] * e + td[b, r] * de
                    if ff:
                        v[r] += vd[j, bb, r]
                for r in range(3):
                    for c in range(3):
                        acc = 0.0
                        for i in range(n):
                            acc += J[r, i] * J[c, i]
                        A[r, c] = acc
                    A[r, r] += lam * lam
                # Cholesky solve A w = v (A is SPD).
                L00 = np.sqrt(A[0, 0])
                L10 = A[1, 0] / L00
                L20 = A[2, 0] / L00
                L11 = np.sqrt(A[1, 1] - L10 * L10)
                L21 = (A[2, 1] - L20 * L10) / L11
                L22 = np.sqrt(A[2, 2] - L20 * L20 - L21 * L21)
                w0 = v[0] / L00
                w1 = (v[1] - L10 * w0) / L11
                w2 = (v[2] - L20 * w0 - L21 * w1) / L22
                w2 = w2 / L22
                w1 = (w1 - L21 * w2) / L11
                w0 = (w0 - L10 * w1 - L20 * w2) / L00
                for i in range(n):
                    qc[i] = qc[i] + h * (J[0, i] * w0 + J[1, i] * w1 + J[2, i] * w2)
                    cmd[i] = qc[i]
            if s < S and k == sample_steps[s]:
                _fk_jac_work(a, alpha, d, theta, offset, prism, mdh, base, tool, x, T, J, False, R, pw, zs, os, Rn)
                _servo(cmd, x, Tcb, vlb, k1)      # logged velocity: under this step's command
                for i in range(n):
                    out_q[s, b, i] = x[i]
                    out_qd[s, b, i] = k1[i]
                for r in range(3):
                    out_p[s, b, r] = T[r, 3]
                s += 1
            if k < N:
                _servo(cmd, x, Tcb, vlb, k1)
                for i in range(n):
                    y[i] = x[i] + 0.5 * dt * k1[i]
                _servo(cmd, y, Tcb, vlb, k2)
                for i in range(n):
                    y[i] = x[i] + 0.5 * dt * k2[i]
                _servo(cmd, y, Tcb, vlb, k3)
                for i in range(n):
                    y[i] = x[i] + dt * k3[i]
                _servo(cmd, y, Tcb, vlb, k4)
                for i in range(n):
                    x[i] = x[i] + (dt / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            for i in range(n):
                u_prev[i] = cmd[i]


def clik_kinematic_fused(robot, reference: TaskReference, plant, q0, Kp, Td, duration: float, *,
                         dt: float = 1e-3, control_rate=None, sample_times=None, damping: float = 1e-3,
                         feedforward: bool = True, qd_bound: float = 1e3,
                         threads: int | None = None) -> FusedResult:
    """CLIK (:class:`TaskPD`) on a first-order position-servo plant, B episodes in one kernel.

    Mirrors ``simulate(robot, "task_pd_clik", TaskPDParams(Kp, Td, period=h, damping,
    feedforward), reference, duration, q0=q0, plant=plant, dt=dt, control_rate=...)``
    step for step (RK4, sensor every step, no delays).  Unlike ``simulate``
    a diverging episode does not stop the others: it is flagged.

    Parameters
    ----------
    reference : TaskReference
    plant : KinematicPlant with ``command="position"``, ``order=1``
    q0 : (n,) or (B, n)
    Kp, Td : scalar, (3,) or (B, 3)
    duration, dt : float (s)
    control_rate : float, optional (Hz; default every plant step)
    sample_times : (S,) times (s) to sample, each a multiple of dt
        (default every control tick).
    threads : int, optional
        Numba threads for this call (episodes run in parallel); default
        Numba's setting.  The result does not depend on it.

    Returns
    -------
    FusedResult
    """
    from armtrack.sim.plants import KinematicPlant
    if not isinstance(plant, KinematicPlant) or plant.command_type != "position" or plant.order != 1:
        raise InputError("the fused CLIK kernel needs KinematicPlant(command='position', order=1)",
                         path="plant")
    n = robot.n
    q0 = np.asarray(q0, float)
    B = max(q0.shape[0] if q0.ndim == 2 else 1, *(np.shape(g)[0] if np.ndim(g) == 2 else 1 for g in (Kp, Td)))
    q0 = np.ascontiguousarray(np.broadcast_to(q0, (B, n)))
    kp, td = as_gain(Kp, B, 3, "Kp"), as_gain(Td, B, 3, "Td")
    N = int(round(duration / dt))
    kc = 1 if control_rate is None else int(round(1.0 / (control_rate * dt)))
    if kc < 1 or (control_rate is not None and abs(kc * control_rate * dt - 1) > 1e-9):
        raise InputError("control_rate must be the plant rate / integer", path="control_rate")
    ticks = np.arange(N // kc + 1) * kc * dt
    pd, vd, _ = reference.positions(ticks)
    if sample_times is None:
        steps = np.arange(0, N + 1, kc)
    else:
        st = np.asarray(sample_times, float)
        steps = np.round(st / dt).astype(np.int64)
        if np.any(np.abs(steps * dt - st) > 1e-9) or np.any(np.diff(steps) <= 0) or steps[0] < 0 \
                or steps[-1] > N:
            raise InputError("sample times must be increasing multiples of dt within the run",
                             path="sample_times")
    S = len(steps)
    Tc = np.ascontiguousarray(np.broadcast_to(plant.T, (B, n)), dtype=float)
    vl = np.ascontiguousarray(np.broadcast_to(plant.vlim, (B, n)), dtype=float)
    out_q = np.full((S, B, n), np.nan)
    out_qd = np.full((S, B, n), np.nan)
    out_p = np.full((S, B, 3), np.nan)
    div = np.zeros(B, dtype=np.bool_)
    old = nb.get_num_threads()
    if threads is not None:
        nb.set_num_threads(max(1, min(int(threads), nb.config.NUMBA_NUM_THREADS)))
    try:
        _clik_kernel(*robot_arrays(robot), q0, kp, td, bool(feedforward), float(damping), float(kc * dt),
                     np.ascontiguousarray(pd), np.ascontiguousarray(vd), Tc, vl, N, float(dt), kc,
                     np.ascontiguousarray(steps, dtype=np.int64), float(qd_bound), out_q, out_qd, out_p, div)
    finally:
        nb.set_num_threads(old)
    return FusedResult(t=steps * dt, q=out_q, qd=out_qd, tool_pos=out_p, diverged=div)
