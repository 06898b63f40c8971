"""Compiled laws (:data:`armtrack._fused.LAW_SIG`) of the tool-point task-space controllers.

Resolved-rate CLIK (``task_pd_clik``, position command) and resolved
acceleration (``task_pd_rac``, torque) of :mod:`armtrack.control.task_pd`,
one episode per call.  Forward kinematics comes from the one DH/MDH frame
update of the robot kernels (:func:`armtrack.robot._dynamics_numba._dh_frame`)
over the controller's packed model; the tool offset, which that packing does
not hold, travels in ``G``.

* Tool-point Jacobian (3 x n, world axes): ``z_i x (p - o_i)`` for a
  revolute joint, ``z_i`` for a prismatic one (``z_i`` the joint axis, ``o_i``
  a point on it).
* ``J̇ q̇`` without a matrix: with ``ω_i`` the angular velocity of the link
  that carries axis i and ``ȯ_i`` the velocity of the point ``o_i`` on it,
  ``d/dt J_i = (ω_i x z_i) x (p - o_i) + z_i x (ṗ - ȯ_i)`` (revolute) or
  ``ω_i x z_i`` (prismatic).
* Damped least squares ``J^T (J J^T + λ² I)^-1 v`` with a scalar 3 x 3
  Cholesky solve (the matrix is symmetric positive definite).

Layouts: ``G = [Kp (3), Td (3), period, damping, feedforward, tool (3)]`` for
CLIK and ``[Kp (3), Td (3), damping, friction mode, tool (3)]`` for RAC;
``Z = [q_c (n), started]`` for CLIK (none for RAC); reference rows
``[p_d, v_d]`` (CLIK) and ``[p_d, v_d, a_d]`` (RAC).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from armtrack.robot._dynamics_numba import _HDR, _STRIDE, _dh_frame, _phys_rnea

__all__ = ["clik_law", "rac_law"]


@nb.njit(cache=True)
def _tool_jacobian(Pc, n, mdh, q, tx, ty, tz, S):
    """Axes z (S[0:3n]), axis points o (S[3n:6n]) and J (S[6n:9n], row-major 3 x n); returns the tool point."""
    R00, R01, R02 = Pc[0], Pc[1], Pc[2]
    R10, R11, R12 = Pc[3], Pc[4], Pc[5]
    R20, R21, R22 = Pc[6], Pc[7], Pc[8]
    px, py, pz = Pc[9], Pc[10], Pc[11]
    for i in range(n):
        o = _HDR + _STRIDE * i
        (R00, R01, R02, R10, R11, R12, R20, R21, R22, px, py, pz,
         zx, zy, zz, ox, oy, oz) = _dh_frame(mdh, Pc[o + 6] > 0.5, q[i], Pc[o], Pc[o + 1], Pc[o + 2],
                                             Pc[o + 3], Pc[o + 4], Pc[o + 5], R00, R01, R02, R10, R11,
                                             R12, R20, R21, R22, px, py, pz)
        S[3 * i], S[3 * i + 1], S[3 * i + 2] = zx, zy, zz
        S[3 * n + 3 * i], S[3 * n + 3 * i + 1], S[3 * n + 3 * i + 2] = ox, oy, oz
    ptx = px + R00 * tx + R01 * ty + R02 * tz
    pty = py + R10 * tx + R11 * ty + R12 * tz
    ptz = pz + R20 * tx + R21 * ty + R22 * tz
    for i in range(n):
        zx, zy, zz = S[3 * i], S[3 * i + 1], S[3 * i + 2]
        if Pc[_HDR + _STRIDE * i + 6] > 0.5:
            jx, jy, jz = zx, zy, zz
        else:
            dx = ptx - S[3 * n + 3 * i]
            dy = pty - S[3 * n + 3 * i + 1]
            dz = ptz - S[3 * n + 3 * i + 2]
            jx, jy, jz = zy * dz - zz * dy, zz * dx - zx * dz, zx * dy - zy * dx
        S[6 * n + i], S[7 * n + i], S[8 * n + i] = jx, jy, jz
    return ptx, pty, ptz


@nb.njit(cache=True)
def _dls(S, n, lam, v0, v1, v2, out):
    """``out = J^T (J J^T + lam^2 I)^-1 v`` with J in S[6n:9n] (row-major).

    ``J J^T + lam^2 I`` is symmetric positive definite (lam > 0, or J of full
    row rank): a scalar 3 x 3 Cholesky solve, no allocation.  A singular
    matrix gives NaN, which the loop reports as divergence.
    """
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    for i in range(n):
        j0, j1, j2 = S[6 * n + i], S[7 * n + i], S[8 * n + i]
        a00 += j0 * j0
        a01 += j0 * j1
        a02 += j0 * j2
        a11 += j1 * j1
        a12 += j1 * j2
        a22 += j2 * j2
    l2 = lam * lam
    a00 += l2
    a11 += l2
    a22 += l2
    l00 = np.sqrt(a00)
    l10 = a01 / l00
    l20 = a02 / l00
    l11 = np.sqrt(a11 - l10 * l10)
    l21 = (a12 - l20 * l10) / l11
    l22 = np.sqrt(a22 - l20 * l20 - l21 * l21)
    w0 = v0 / l00
    w1 = (v1 - l10 * w0) / l11
    w2 = (v2 - l20 * w0 - l21 * w1) / l22
    y2 = w2 / l22
    y1 = (w1 - l21 * y2) / l11
    y0 = (w0 - l10 * y1 - l20 * y2) / l00
    for i in range(n):
        out[i] = S[6 * n + i] * y0 + S[7 * n + i] * y1 + S[8 * n + i] * y2


@nb.njit(cache=True)
def _tool_velocity(S, n, qd):
    vx = vy = vz = 0.0
    for i in range(n):
        vx += S[6 * n + i] * qd[i]
        vy += S[7 * n + i] * qd[i]
        vz += S[8 * n + i] * qd[i]
    return vx, vy, vz


@nb.njit(cache=True)
def clik_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """``q_c += period * DLS(J, Kp e + Td de [+ v_d])``, q_c starting at the first measured q."""
    n = q.shape[0]
    ptx, pty, ptz = _tool_jacobian(Pc, n, mdh, q, G[9], G[10], G[11], S)
    vx, vy, vz = _tool_velocity(S, n, qd)
    v0 = G[0] * (r[0] - ptx) + G[3] * (r[3] - vx)
    v1 = G[1] * (r[1] - pty) + G[4] * (r[4] - vy)
    v2 = G[2] * (r[2] - ptz) + G[5] * (r[5] - vz)
    if G[8] != 0.0:
        v0, v1, v2 = v0 + r[3], v1 + r[4], v2 + r[5]
    qdc = S[9 * n:10 * n]
    _dls(S, n, G[7], v0, v1, v2, qdc)
    if Z[n] == 0.0:
        for i in range(n):
            Z[i] = q[i]
        Z[n] = 1.0
    for i in range(n):
        Z[i] = Z[i] + G[6] * qdc[i]
        u[i] = Z[i]


@nb.njit(cache=True)
def rac_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """``tau = rnea(q, qd, DLS(J, a_d + Kp e + Td de - J̇ q̇))`` (+ the model's friction)."""
    n = q.shape[0]
    ptx, pty, ptz = _tool_jacobian(Pc, n, mdh, q, G[8], G[9], G[10], S)
    vx, vy, vz = _tool_velocity(S, n, qd)
    # J̇ q̇ at the tool point.
    ax = ay = az = 0.0
    wx = wy = wz = 0.0                       # angular velocity of the link carrying axis i
    for i in range(n):
        zx, zy, zz = S[3 * i], S[3 * i + 1], S[3 * i + 2]
        oix, oiy, oiz = S[3 * n + 3 * i], S[3 * n + 3 * i + 1], S[3 * n + 3 * i + 2]
        # ż_i = ω x z_i
        dzx, dzy, dzz = wy * zz - wz * zy, wz * zx - wx * zz, wx * zy - wy * zx
        if Pc[_HDR + _STRIDE * i + 6] > 0.5:
            cx, cy, cz = dzx, dzy, dzz
        else:
            # velocity of o_i as a point of that link
            odx = ody = odz = 0.0
            for j in range(i):
                zjx, zjy, zjz = S[3 * j], S[3 * j + 1], S[3 * j + 2]
                if Pc[_HDR + _STRIDE * j + 6] > 0.5:
                    odx += zjx * qd[j]
                    ody += zjy * qd[j]
                    odz += zjz * qd[j]
                else:
                    rx = oix - S[3 * n + 3 * j]
                    ry = oiy - S[3 * n + 3 * j + 1]
                    rz = oiz - S[3 * n + 3 * j + 2]
                    odx += (zjy * rz - zjz * ry) * qd[j]
                    ody += (zjz * rx - zjx * rz) * qd[j]
                    odz += (zjx * ry - zjy * rx) * qd[j]
            dx, dy, dz = ptx - oix, pty - oiy, ptz - oiz
            ux, uy, uz = vx - odx, vy - ody, vz - odz
            cx = (dzy * dz - dzz * dy) + (zy * uz - zz * uy)
            cy = (dzz * dx - dzx * dz) + (zz * ux - zx * uz)
            cz = (dzx * dy - dzy * dx) + (zx * uy - zy * ux)
            wx += zx * qd[i]
            wy += zy * qd[i]
            wz += zz * qd[i]
        ax += cx * qd[i]
        ay += cy * qd[i]
        az += cz * qd[i]
    a0 = r[6] + G[0] * (r[0] - ptx) + G[3] * (r[3] - vx) - ax
    a1 = r[7] + G[1] * (r[1] - pty) + G[4] * (r[4] - vy) - ay
    a2 = r[8] + G[2] * (r[2] - ptz) + G[5] * (r[5] - vz) - az
    qddc = S[9 * n:10 * n]
    _dls(S, n, G[6], a0, a1, a2, qddc)
    _phys_rnea(Pc, n, mdh, q, qd, qddc, int(G[7]), 1.0, W, u)


# The laws call robot/_dynamics_numba's kernels: recompile when that file changes.
from armtrack import _numba_cache  # noqa: E402
from armtrack.robot import _dynamics_numba as _dep_dyn  # noqa: E402

_numba_cache.guard(globals(), _dep_dyn)
