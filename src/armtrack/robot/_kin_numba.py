"""Numba kernels for the kinematics hot paths.

The plain NumPy functions in :mod:`armtrack.robot.kinematics` and
:mod:`armtrack.robot.ik` are the reference; tests check that these kernels
agree with them.  Each kernel loops over the batch inside compiled code, which
avoids the memory traffic of the struct-of-arrays NumPy path for large
batches (every intermediate there is a full (3, N) array).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from armtrack.robot._dynamics_numba import _chol_solve, _dh_frame

__all__ = ["robot_arrays", "fk_jac_batch", "ik_lm_batch"]


def robot_arrays(robot):
    """Flat float64 parameter arrays of a Robot for the kernels."""
    return (np.ascontiguousarray(robot._a), np.ascontiguousarray(robot._alpha),
            np.ascontiguousarray(robot._d), np.ascontiguousarray(robot._theta),
            np.ascontiguousarray(robot._offset), np.ascontiguousarray(robot.prismatic.astype(np.bool_)),
            robot.convention == "mdh", np.ascontiguousarray(robot.base), np.ascontiguousarray(robot.tool))


@njit(cache=True, fastmath=False)
def _fk_jac_one(a, alpha, d, theta, offset, prism, mdh, base, tool, q, T, J, want_j):
    n = a.shape[0]
    _fk_jac_work(a, alpha, d, theta, offset, prism, mdh, base, tool, q, T, J, want_j,
                 np.empty((3, 3)), np.empty(3), np.empty((n, 3)), np.empty((n, 3)), np.empty((3, 3)))


@njit(cache=True, fastmath=False)
def _fk_jac_work(a, alpha, d, theta, offset, prism, mdh, base, tool, q, T, J, want_j, R, p, zs, os, Rn):
    """FK + Jacobian of one configuration with caller-owned work buffers
    R (3, 3), p (3,), zs (n, 3), os (n, 3), Rn (3, 3): no allocation, for
    kernels that call it in a tight loop.  The link frames come from
    ``_dynamics_numba._dh_frame`` (the one copy of the DH / MDH update); Rn is
    no longer used (kept so that callers need not change)."""
    n = a.shape[0]
    R00, R01, R02, px = base[0, 0], base[0, 1], base[0, 2], base[0, 3]
    R10, R11, R12, py = base[1, 0], base[1, 1], base[1, 2], base[1, 3]
    R20, R21, R22, pz = base[2, 0], base[2, 1], base[2, 2], base[2, 3]
    for k in range(n):
        (R00, R01, R02, R10, R11, R12, R20, R21, R22, px, py, pz,
         zs[k, 0], zs[k, 1], zs[k, 2], os[k, 0], os[k, 1], os[k, 2]) = _dh_frame(
            mdh, prism[k], q[k], a[k], np.cos(alpha[k]), np.sin(alpha[k]), d[k], theta[k], offset[k],
            R00, R01, R02, R10, R11, R12, R20, R21, R22, px, py, pz)
    R[0, 0], R[0, 1], R[0, 2], p[0] = R00, R01, R02, px
    R[1, 0], R[1, 1], R[1, 2], p[1] = R10, R11, R12, py
    R[2, 0], R[2, 1], R[2, 2], p[2] = R20, R21, R22, pz
    # Tool.
    for i in range(3):
        acc = p[i]
        for j in range(3):
            acc += R[i, j] * tool[j, 3]
        T[i, 3] = acc
        for j in range(3):
            s = 0.0
            for m in range(3):
                s += R[i, m] * tool[m, j]
            T[i, j] = s
    T[3, 0] = 0.0
    T[3, 1] = 0.0
    T[3, 2] = 0.0
    T[3, 3] = 1.0
    if want_j:
        px, py, pz = T[0, 3], T[1, 3], T[2, 3]
        for k in range(n):
            zx, zy, zz = zs[k, 0], zs[k, 1], zs[k, 2]
            if prism[k]:
                J[0, k] = zx
                J[1, k] = zy
                J[2, k] = zz
                J[3, k] = 0.0
                J[4, k] = 0.0
                J[5, k] = 0.0
            else:
                rx, ry, rz = px - os[k, 0], py - os[k, 1], pz - os[k, 2]
                J[0, k] = zy * rz - zz * ry
                J[1, k] = zz * rx - zx * rz
                J[2, k] = zx * ry - zy * rx
                J[3, k] = zx
                J[4, k] = zy
                J[5, k] = zz


@njit(cache=True)
def fk_jac_batch(a, alpha, d, theta, offset, prism, mdh, base, tool, q, T, J, want_j):
    """Fill T (N, 4, 4) and (if want_j) J (N, 6, n) for q (N, n)."""
    for b in range(q.shape[0]):
        _fk_jac_one(a, alpha, d, theta, offset, prism, mdh, base, tool, q[b], T[b], J[b], want_j)


@njit(cache=True)
def _rotvec(M, out):
    """Rotation vector of the 3x3 rotation M into out[0:3]."""
    wx = M[2, 1] - M[1, 2]
    wy = M[0, 2] - M[2, 0]
    wz = M[1, 0] - M[0, 1]
    s = 0.5 * np.sqrt(wx * wx + wy * wy + wz * wz)
    c = 0.5 * (M[0, 0] + M[1, 1] + M[2, 2] - 1.0)
    if c > 1.0:
        c = 1.0
    elif c < -1.0:
        c = -1.0
    ang = np.arctan2(s, c)
    if s < 1e-8:
        if c > 0:
            f = 0.5 + ang * ang / 12.0
            out[0] = wx * f
            out[1] = wy * f
            out[2] = wz * f
        else:
            # Near pi: axis from the largest diagonal of (M + I) / 2.
            k = 0
            best = -1.0
            for i in range(3):
                v = 0.5 * (M[i, i] + 1.0)
                if v > best:
                    best = v
                    k = i
            ax = np.empty(3)
            for i in range(3):
                ax[i] = 0.5 * (M[i, k] + (1.0 if i == k else 0.0))
            nrm = np.sqrt(ax[0] ** 2 + ax[1] ** 2 + ax[2] ** 2)
            sg = ax[0] * wx + ax[1] * wy + ax[2] * wz
            sgn = -1.0 if sg < 0 else 1.0
            for i in range(3):
                out[i] = ax[i] / nrm * ang * sgn
    else:
        f = ang / (2.0 * s)
        out[0] = wx * f
        out[1] = wy * f
        out[2] = wz * f


@njit(cache=True)
def _pose_err(T, Td, e, position_only):
    for i in range(3):
        e[i] = Td[i, 3] - T[i, 3]
    if not position_only:
        M = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                s = 0.0
                for k in range(3):
                    s += Td[i, k] * T[j, k]
                M[i, j] = s
        rv = np.empty(3)
        _rotvec(M, rv)
        e[3] = rv[0]
        e[4] = rv[1]
        e[5] = rv[2]


@njit(cache=True)
def ik_lm_batch(a, alpha, d, theta, offset, prism, mdh, base, tool, Td, q0, starts, lo, hi, tol,
                max_iter, position_only, respect_limits, lam0, wrap, q_out, res_out, ok_out, it_out):
    """Levenberg–Marquardt IK per target; same algorithm as ``ik.ik_lm``.

    Td (M, 4, 4), q0 (M, n), starts (R, M, n) restart configurations.
    """
    M = Td.shape[0]
    n = a.shape[0]
    m = 3 if position_only else 6
    T = np.empty((4, 4))
    J = np.empty((6, n))
    Tn = np.empty((4, 4))
    Jn = np.empty((6, n))
    e = np.empty(6)
    en = np.empty(6)
    A = np.empty((n, n))
    g = np.empty(n)
    dq = np.empty(n)
    q = np.empty(n)
    qn = np.empty(n)
    R = starts.shape[0]
    for b in range(M):
        best_r = np.inf
        it = 0
        solved = False
        for att in range(R + 1):
            for k in range(n):
                q[k] = q0[b, k] if att == 0 else starts[att - 1, b, k]
                if respect_limits:
                    q[k] = min(max(q[k], lo[k]), hi[k])
            _fk_jac_one(a, alpha, d, theta, offset, prism, mdh, base, tool, q, T, J, True)
            _pose_err(T, Td[b], e, position_only)
            cost = 0.0
            for i in range(m):
                cost += e[i] * e[i]
            lam = lam0
            conv = False
            for _ in range(max_iter + 1):
                rp = np.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
                rr = 0.0 if position_only else np.sqrt(e[3] ** 2 + e[4] ** 2 + e[5] ** 2)
                if rp <= tol and rr <= tol:
                    conv = True
                    break
                if _ >= max_iter:
                    break
                for i in range(n):
                    s = 0.0
                    for k in range(m):
                        s += J[k, i] * e[k]
                    g[i] = s
                    for j in range(i + 1):
                        s = 0.0
                        for k in range(m):
                            s += J[k, i] * J[k, j]
                        A[i, j] = s
                        A[j, i] = s
                for i in range(n):
                    A[i, i] += lam * (1.0 + A[i, i])
                for k in range(n):
                    dq[k] = g[k]
                if not _chol_solve(A, dq, n):
                    lam = min(lam * 4.0, 1e8)
                    it += 1
                    continue
                for k in range(n):
                    qn[k] = q[k] + dq[k]
                    if respect_limits:
                        if wrap[k] and (qn[k] < lo[k] or qn[k] > hi[k]):
                            # A full turn of range: the same joint angle modulo 2 pi.
                            qn[k] = lo[k] + (qn[k] - lo[k]) % (2.0 * np.pi)
                        qn[k] = min(max(qn[k], lo[k]), hi[k])
                _fk_jac_one(a, alpha, d, theta, offset, prism, mdh, base, tool, qn, Tn, Jn, True)
                _pose_err(Tn, Td[b], en, position_only)
                cn = 0.0
                for i in range(m):
                    cn += en[i] * en[i]
                if cn < cost:
                    cost = cn
                    for k in range(n):
                        q[k] = qn[k]
                    for i in range(6):
                        e[i] = en[i]
                        for k in range(n):
                            J[i, k] = Jn[i, k]
                    lam = max(lam / 3.0, 1e-12)
                else:
                    lam = min(lam * 4.0, 1e8)
                it += 1
            rp = np.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
            rr = 0.0 if position_only else np.sqrt(e[3] ** 2 + e[4] ** 2 + e[5] ** 2)
            r = max(rp, rr)
            if r < best_r:
                best_r = r
                for k in range(n):
                    q_out[b, k] = q[k]
            if conv:
                solved = True
                break
        res_out[b] = best_r
        ok_out[b] = solved
        it_out[b] = it


# The kernels above call _dynamics_numba._chol_solve and _dh_frame: recompile when that file changes.
from armtrack import _numba_cache  # noqa: E402
from armtrack.robot import _dynamics_numba as _dep_dyn  # noqa: E402

_numba_cache.guard(globals(), _dep_dyn)
