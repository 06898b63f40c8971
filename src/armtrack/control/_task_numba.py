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
* Damped least squares ``J^T (J J^T + λ² I)^-1 v`` with a 3 x 3 LU solve
  (partial pivoting, as ``numpy.linalg.solve``).

Layouts: ``G = [Kp (3), Td (3), period, damping, feedforward, tool (3)]`` for
CLIK and ``[Kp (3), Td (3), damping, friction mode, tool (3)]`` for RAC;
``Z = [q_c (n), started]`` for CLIK (none for RAC); reference rows
``[p_d, v_d]`` (CLIK) and ``[p_d, v_d, a_d]`` (RAC).
"""

from __future__ import annotations

import numba as nb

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
    """``out = J^T (J J^T + lam^2 I)^-1 v`` with J in S[6n:9n] (row-major)."""
    A = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    for r in range(3):
        for c in range(3):
            s = 0.0
            for i in range(n):
                s += S[(6 + r) * n + i] * S[(6 + c) * n + i]
            A[r][c] = s
        A[r][r] += lam * lam
    b = [v0, v1, v2]
    # LU with partial pivoting (3 x 3).
    for k in range(3):
        p = k
        for r in range(k + 1, 3):
            if abs(A[r][k]) > abs(A[p][k]):
                p = r
        if p != k:
            A[k], A[p] = A[p], A[k]
            b[k], b[p] = b[p], b[k]
        for r in range(k + 1, 3):
            f = A[r][k] / A[k][k]
            for c in range(k, 3):
                A[r][c] -= f * A[k][c]
            b[r] -= f * b[k]
    y2 = b[2] / A[2][2]
    y1 = (b[1] - A[1][2] * y2) / A[1][1]
    y0 = (b[0] - A[0][1] * y1 - A[0][2] * y2) / A[0][0]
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
    e = (r[0] - ptx, r[1] - pty, r[2] - ptz)
    de = (r[3] - vx, r[4] - vy, r[5] - vz)
    ff = G[8] != 0.0
    v = [0.0, 0.0, 0.0]
    for k in range(3):
        v[k] = G[k] * e[k] + G[3 + k] * de[k]
        if ff:
            v[k] = v[k] + r[3 + k]
    qdc = S[9 * n:10 * n]
    _dls(S, n, G[7], v[0], v[1], v[2], qdc)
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
    a = [0.0, 0.0, 0.0]
    e = (r[0] - ptx, r[1] - pty, r[2] - ptz)
    de = (r[3] - vx, r[4] - vy, r[5] - vz)
    jdqd = (ax, ay, az)
    for k in range(3):
        a[k] = r[6 + k] + G[k] * e[k] + G[3 + k] * de[k] - jdqd[k]
    qddc = S[9 * n:10 * n]
    _dls(S, n, G[6], a[0], a[1], a[2], qddc)
    _phys_rnea(Pc, n, mdh, q, qd, qddc, int(G[7]), 1.0, W, u)


# The laws call robot/_dynamics_numba's kernels: recompile when that file changes.
from armtrack import _numba_cache  # noqa: E402
from armtrack.robot import _dynamics_numba as _dep_dyn  # noqa: E402

_numba_cache.guard(globals(), _dep_dyn)
