"""Compiled plants of the fused loop: what :mod:`armtrack.sim._numba` integrates.

Each plant is five small functions over one episode, passed to the loop as
function pointers (so the loop is compiled once for every plant), with the
same math as the NumPy methods of :mod:`armtrack.sim.plants`
(``rhs``, ``outputs``, ``measured``, ``applied``, ``project``)::

    rhs(P, mdh, x, u, W, xdot)         state derivative under the held command u
    outputs(P, x, u, xdot, q, qd, qdd)  the logged joint quantities
    measured(P, x, u_prev, q, qd)       what the controller sees
    applied(P, u)                       saturation, in place
    project(P, x)                       state constraints, in place

``P`` is the episode's packed row (:func:`armtrack.sim._numba.fused_plant`
builds it); ``x`` has ``m = 2n`` or ``n`` entries; ``u`` and the outputs ``n``.

Rows
----
rigid body
    ``[robot kernel row (K), friction mode, tlim (n)]`` with the layout of
    :func:`armtrack.robot._dynamics_numba.pack_params`, ``K = work offsets``
    (:func:`rigid_row_size`).  ``xdot = [qd, M^-1 (u - C qd - g - f)]``; a
    mass matrix that is not positive definite gives NaN (reported as
    divergence).
closed-form rigid body (``liu2link``)
    ``[closed-form row (12), friction mode, tlim (2)]``: the same plant with
    the closed form's M, C, g (scale and payload applied by
    :func:`~armtrack.robot._dynamics_numba.pack_params`) and its joint
    friction, integrated by ``_liu_fd`` -- the kernel the NumPy plant calls
    too (``forward_dynamics`` dispatches closed forms to it).
kinematic
    ``[mode, T (n), wn (n), zeta (n), vlim (n)]``, mode 0 = position first
    order, 1 = position second order, 2 = velocity order 0, 3 = velocity
    first order (see :class:`armtrack.sim.plants.KinematicPlant`).
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba import types

from armtrack.robot._dynamics_numba import _HDR, _STRIDE, _liu_fd, _phys_fd

__all__ = ["RHS_SIG", "OUT_SIG", "MEAS_SIG", "APPLY_SIG", "PROJ_SIG", "RIGID", "KINEMATIC", "LIU",
           "CLOSED_FORM_PLANTS", "rigid_row_size", "LIU_ROW", "KIN_MODES"]

_V = types.float64[::1]
RHS_SIG = types.void(_V, types.int64, _V, _V, _V, _V)
OUT_SIG = types.void(_V, _V, _V, _V, _V, _V, _V)
MEAS_SIG = types.void(_V, _V, _V, _V, _V)
APPLY_SIG = types.void(_V, _V)
PROJ_SIG = types.void(_V, _V)
SIGS = (RHS_SIG, OUT_SIG, MEAS_SIG, APPLY_SIG, PROJ_SIG)

#: Kinematic servo modes by (command, order).
KIN_MODES = {("position", 1): 0, ("position", 2): 1, ("velocity", 0): 2, ("velocity", 1): 3}


def rigid_row_size(n: int) -> int:
    """Length of the robot-kernel part of a rigid-body row."""
    return _HDR + _STRIDE * n


#: Length of the closed-form part of a ``liu2link`` row (pack_params' closed-form layout).
LIU_ROW = 12


# ---------------------------------------------------------------------------
# Rigid body
# ---------------------------------------------------------------------------
@nb.njit(cache=True)
def rigid_rhs(P, mdh, x, u, W, xdot):
    n = u.shape[0]
    K = _HDR + _STRIDE * n
    q, qd = x[0:n], x[n:2 * n]
    acc = xdot[n:2 * n]
    if not _phys_fd(P, n, mdh, q, qd, u, int(P[K]), 1.0, W, acc):
        for i in range(n):
            acc[i] = np.nan
    for i in range(n):
        xdot[i] = qd[i]


@nb.njit(cache=True)
def rigid_outputs(P, x, u, xdot, q, qd, qdd):
    n = u.shape[0]
    for i in range(n):
        q[i] = x[i]
        qd[i] = x[n + i]
        qdd[i] = xdot[n + i]


@nb.njit(cache=True)
def rigid_measured(P, x, u, q, qd):
    n = u.shape[0]
    for i in range(n):
        q[i] = x[i]
        qd[i] = x[n + i]


@nb.njit(cache=True)
def rigid_applied(P, u):
    n = u.shape[0]
    o = _HDR + _STRIDE * n + 1
    for i in range(n):
        lim = P[o + i]
        if u[i] > lim:
            u[i] = lim
        elif u[i] < -lim:
            u[i] = -lim


@nb.njit(cache=True)
def rigid_project(P, x):
    pass


# ---------------------------------------------------------------------------
# Closed-form rigid body (liu2link)
# ---------------------------------------------------------------------------
@nb.njit(cache=True)
def liu_rhs(P, mdh, x, u, W, xdot):
    n = u.shape[0]
    q, qd = x[0:n], x[n:2 * n]
    acc = xdot[n:2 * n]
    if not _liu_fd(P, q, qd, u, int(P[LIU_ROW]), 1.0, acc):
        for i in range(n):
            acc[i] = np.nan
    for i in range(n):
        xdot[i] = qd[i]


@nb.njit(cache=True)
def liu_applied(P, u):
    n = u.shape[0]
    o = LIU_ROW + 1
    for i in range(n):
        lim = P[o + i]
        if u[i] > lim:
            u[i] = lim
        elif u[i] < -lim:
            u[i] = -lim


# ---------------------------------------------------------------------------
# Kinematic servo
# ---------------------------------------------------------------------------
@nb.njit(cache=True, inline="always")
def _kin_joint(P, x, u, n, i):
    """(qd_i, qdd_i) of the servo at state x under command u (KinematicPlant._qd_qdd)."""
    mode = int(P[0])
    T, vl = P[1 + i], P[1 + 3 * n + i]
    if mode == 0:
        raw = (u[i] - x[i]) / T
        v = min(max(raw, -vl), vl)
        return v, (-v / T if abs(raw) < vl else 0.0)
    if mode == 2:
        return u[i], 0.0
    v = x[n + i]
    if mode == 3:
        return v, (u[i] - v) / T
    wn, zeta = P[1 + n + i], P[1 + 2 * n + i]
    acc = wn * wn * (u[i] - x[i]) - 2.0 * zeta * wn * v
    if (v >= vl and acc > 0) or (v <= -vl and acc < 0):
        acc = 0.0                    # at the velocity limit the servo cannot accelerate outwards
    return min(max(v, -vl), vl), acc


@nb.njit(cache=True)
def kin_rhs(P, mdh, x, u, W, xdot):
    n = u.shape[0]
    two = x.shape[0] > n
    for i in range(n):
        v, a = _kin_joint(P, x, u, n, i)
        xdot[i] = v
        if two:
            xdot[n + i] = a


@nb.njit(cache=True)
def kin_outputs(P, x, u, xdot, q, qd, qdd):
    n = u.shape[0]
    for i in range(n):
        q[i] = x[i]
        qd[i], qdd[i] = _kin_joint(P, x, u, n, i)


@nb.njit(cache=True)
def kin_measured(P, x, u, q, qd):
    n = u.shape[0]
    for i in range(n):
        q[i] = x[i]
        qd[i] = _kin_joint(P, x, u, n, i)[0]


@nb.njit(cache=True)
def kin_applied(P, u):
    mode = int(P[0])
    if mode >= 2:                                  # velocity commands saturate at vlim
        n = u.shape[0]
        for i in range(n):
            vl = P[1 + 3 * n + i]
            u[i] = min(max(u[i], -vl), vl)


@nb.njit(cache=True)
def kin_project(P, x):
    if int(P[0]) in (1, 3):
        n = x.shape[0] // 2
        for i in range(n):
            vl = P[1 + 3 * n + i]
            x[n + i] = min(max(x[n + i], -vl), vl)


RIGID = (rigid_rhs, rigid_outputs, rigid_measured, rigid_applied, rigid_project)
LIU = (liu_rhs, rigid_outputs, rigid_measured, liu_applied, rigid_project)
KINEMATIC = (kin_rhs, kin_outputs, kin_measured, kin_applied, kin_project)

#: Rigid-body plants of closed-form robots, by ``robot.closed_form.kind``.
CLOSED_FORM_PLANTS = {"liu2link": LIU}


# The rigid plant calls robot/_dynamics_numba's kernels: recompile when that file changes.
from armtrack import _numba_cache  # noqa: E402
from armtrack.robot import _dynamics_numba as _dep_dyn  # noqa: E402

_numba_cache.guard(globals(), _dep_dyn)
