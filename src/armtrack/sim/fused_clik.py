"""CLIK (:class:`armtrack.control.task_pd.TaskPD`) on a first-order position servo, fused in Numba.

:func:`clik_kinematic_fused` runs resolved-rate CLIK on a first-order
position-servo :class:`~armtrack.sim.plants.KinematicPlant` in one Numba
kernel (the same arithmetic as ``simulate(..., "task_pd_clik",
plant=KinematicPlant(...))``, tested equal to ~1e-12); it is what makes a
90-candidate gain search take a fraction of a second.  Episodes run in
parallel (``prange``).

It lives in sim/ because it integrates a plant (control/ holds the control
laws and never imports sim/); it needs from control/ only ``as_gain`` of the
interface module :mod:`armtrack.control.base`.  The reference is any object
with ``positions(ts) -> (p_d (K, B', 3), v_d, a_d)``, e.g.
:class:`armtrack.control.task_pd.TaskReference`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from armtrack.control.base import as_gain
from armtrack.errors import InputError
from armtrack.robot._kin_numba import _fk_jac_work, robot_arrays
from armtrack.sim.plants import KinematicPlant

__all__ = ["clik_kinematic_fused", "FusedResult"]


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


def clik_kinematic_fused(robot, reference, plant, q0, Kp, Td, duration: float, *,
                         dt: float = 1e-3, control_rate=None, sample_times=None, damping: float = 1e-3,
                         feedforward: bool = True, qd_bound: float = 1e3,
                         threads: int | None = None) -> FusedResult:
    """CLIK (:class:`~armtrack.control.task_pd.TaskPD`) on a first-order position-servo plant, B episodes in one kernel.

    Mirrors ``simulate(robot, "task_pd_clik", TaskPDParams(Kp, Td, period=h, damping,
    feedforward), reference, duration, q0=q0, plant=plant, dt=dt, control_rate=...)``
    step for step (RK4, sensor every step, no delays).  Unlike ``simulate``
    a diverging episode does not stop the others: it is flagged.

    Parameters
    ----------
    reference : TaskReference (or anything with ``positions(ts)``)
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


# The kernels above call robot/_kin_numba's (which call _dynamics_numba's).
from armtrack import _numba_cache  # noqa: E402
from armtrack.robot import _dynamics_numba as _dep_dyn, _kin_numba as _dep_kin  # noqa: E402

_numba_cache.guard(globals(), _dep_kin, _dep_dyn)
