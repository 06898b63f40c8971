"""Compiled laws (:data:`armtrack._fused.LAW_SIG`) of the task-space families of seed 002.

Task-space computed torque (``task_space_ct``, :mod:`armtrack.control.task_space`)
and the adaptive RBF-network law (``rbf_task_space``,
:mod:`armtrack.control.rbf`), one episode per call, the same math as their
NumPy ``step``:

* Task kinematics: the tool point and its world-axes Jacobian from the DH /
  MDH frames of the controller's robot (:func:`armtrack.control._task_numba._tool_jacobian`
  over the geometry packed in ``G``: a closed-form model's packed row holds
  no geometry), and ``Jdot`` column by column as
  :func:`armtrack.robot.kinematics.jacobian_dot` has it
  (``zdot x r + z x rdot``, ``rdot = w x r + sum_{j >= i} J_j qd_j``); then
  the task rows.
* Inverse of the square task Jacobian: the exact inverse (2 x 2 adjugate as
  the NumPy fast path, Gauss-Jordan with partial pivoting otherwise) after
  the singularity test of :func:`armtrack.control.task_space.task_dynamics`
  (``sigma_min(J) < sing_tol``, with the same ``|det J| / |J|_F`` shortcut and
  a one-sided Jacobi SVD when it is inconclusive), or the damped inverse
  ``J^T (J J^T + lam^2 I)^-1`` by a Cholesky solve.
* The task-space model without matrices:
  ``Dx a + Cx b + Gx = J^-T (M J^-1 (a - Jdot J^-1 b) + C(q, qd) J^-1 b + g)``
  over the controller's model ``Pc``: a physical chain (``_phys_mass``,
  ``_phys_gravity`` and ``C(q, qd) w = (h(qd + w) - h(qd - w)) / 4``, the
  polarisation of the velocity term ``h(v) = rnea(q, v, 0)``, as in
  :mod:`armtrack.control._robust_numba`; gravity cancels) or the
  ``liu2link`` closed form (its M, C and g written out, :func:`_liu_terms`).

A singular Jacobian stops the episode: the law writes NaN into ``u`` and
``[1, q]`` into its state (the family's ``fused_error`` turns that into the
:class:`~armtrack.errors.SingularityError` the NumPy step raises).

Layouts (n joints = m task rows, n <= 3; ``K = _HDR + _STRIDE n``)::

    common block at oc:  smooth_eps (0: sign), damping (0: exact inverse),
                         sing_tol, model kind (0 chain, 1 liu2link),
                         singularity check (0/1), rows (n), tool point (3),
                         geometry (K, pack_params' physical layout)
    task_space_ct   G = [Kp, Kd, Lam, K, Ks (n each), form, common]   oc = 5n + 1
                    Z = [singular, q (n)]
    rbf_task_space  G = [Lam, K, Ks (n each), gamma_D, gamma_C, gamma_G, use_model,
                         inputs (0 task, 1 joint), H (nodes), common,
                         centres_pos (H n), centres (H 2n), width (H)]   oc = 3n + 6
                    Z = [W_D (n n H), W_C (n n H), W_G (n H), their derivatives at
                         the last tick (same sizes), the tick's features xi_D, xi_C
                         (H each, scratch), singular, q (n)]

Reference rows ``r = [x_d, xd_d, xdd_d]`` (3n, along the task rows).

Scratch ``S`` (32 n floats): [0, 12n) kinematics, then temporaries;
J and Jdot along the rows at 12n and 15n, J^-1 at 18n, M (or the damped
normal matrix, or the SVD copy) at 21n (n x n each, row-major); vectors from
24n.  The hot code indexes ``S`` and ``G`` by offset: every array view costs
a reference-count update, which is a noticeable part of a tick this small.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from armtrack.control._task_numba import _tool_jacobian
from armtrack.robot._dynamics_numba import _HDR, _STRIDE, _phys_gravity, _phys_mass, _phys_rnea

__all__ = ["task_space_ct_law", "rbf_task_space_law", "CT_COMMON", "RBF_COMMON"]

#: Offsets (in units of n, plus a constant) of the common block in G.
CT_COMMON = (5, 1)
RBF_COMMON = (3, 6)


@nb.njit(cache=True, inline="always")
def _sgn(v, eps):
    """``sign(v)``, or ``tanh(v / eps)`` when eps > 0 (:func:`armtrack.control.task_space.sgn`)."""
    if eps > 0.0:
        return np.tanh(v / eps)
    return np.sign(v)


@nb.njit(cache=True)
def _task_state(G, oc, n, mdh, q, qd, S):
    """Task position x (S[24n:25n]), velocity xd (S[25n:26n]), J (S[12n:]) and Jdot (S[15n:]) along the rows."""
    og = oc + 8 + n
    Gg = G[og:og + _HDR + _STRIDE * n]
    ptx, pty, ptz = _tool_jacobian(Gg, n, mdh, q, G[oc + 5 + n], G[oc + 6 + n], G[oc + 7 + n], S)
    # Jdot (3 x n) into S[9n:12n].
    wx = wy = wz = 0.0
    for i in range(n):
        sx = sy = sz = 0.0
        for j in range(i, n):
            sx += S[6 * n + j] * qd[j]
            sy += S[7 * n + j] * qd[j]
            sz += S[8 * n + j] * qd[j]
        zx, zy, zz = S[3 * i], S[3 * i + 1], S[3 * i + 2]
        dzx, dzy, dzz = wy * zz - wz * zy, wz * zx - wx * zz, wx * zy - wy * zx
        if Gg[_HDR + _STRIDE * i + 6] > 0.5:
            jx, jy, jz = dzx, dzy, dzz
        else:
            rx = ptx - S[3 * n + 3 * i]
            ry = pty - S[3 * n + 3 * i + 1]
            rz = ptz - S[3 * n + 3 * i + 2]
            rdx = (wy * rz - wz * ry) + sx
            rdy = (wz * rx - wx * rz) + sy
            rdz = (wx * ry - wy * rx) + sz
            jx = (dzy * rz - dzz * ry) + (zy * rdz - zz * rdy)
            jy = (dzz * rx - dzx * rz) + (zz * rdx - zx * rdz)
            jz = (dzx * ry - dzy * rx) + (zx * rdy - zy * rdx)
            wx += zx * qd[i]
            wy += zy * qd[i]
            wz += zz * qd[i]
        S[9 * n + i], S[10 * n + i], S[11 * n + i] = jx, jy, jz
    oJ, oJd, ox = 12 * n, 15 * n, 24 * n
    for k in range(n):
        rk = int(G[oc + 5 + k])
        S[ox + k] = ptx if rk == 0 else (pty if rk == 1 else ptz)
        v = 0.0
        for i in range(n):
            jv = S[(6 + rk) * n + i]
            S[oJ + k * n + i] = jv
            S[oJd + k * n + i] = S[(9 + rk) * n + i]
            v += jv * qd[i]
        S[ox + n + k] = v


@nb.njit(cache=True)
def _singular(G, oc, n, S):
    """True when sigma_min(J) < sing_tol (the test of ``task_dynamics``; NaN counts as singular)."""
    oJ, oU = 12 * n, 21 * n
    tol = G[oc + 2]
    if n == 1:
        det = S[oJ]
    elif n == 2:
        det = S[oJ] * S[oJ + 3] - S[oJ + 1] * S[oJ + 2]
    else:
        det = (S[oJ] * (S[oJ + 4] * S[oJ + 8] - S[oJ + 5] * S[oJ + 7])
               - S[oJ + 1] * (S[oJ + 3] * S[oJ + 8] - S[oJ + 5] * S[oJ + 6])
               + S[oJ + 2] * (S[oJ + 3] * S[oJ + 7] - S[oJ + 4] * S[oJ + 6]))
    fro = 0.0
    for i in range(n * n):
        fro += S[oJ + i] * S[oJ + i]
    fro = np.sqrt(fro)
    # |det| / |J|_F^(n-1) <= sigma_min: only when this bound is inconclusive is the SVD worth its cost.
    if abs(det) / max(fro ** (n - 1), 1e-300) >= tol:
        return False
    # One-sided Jacobi (Hestenes) on a copy U of J: the singular values are the column norms.
    for i in range(n * n):
        S[oU + i] = S[oJ + i]
    for _ in range(40):
        off = 0.0
        for p in range(n - 1):
            for c in range(p + 1, n):
                al = be = ga = 0.0
                for k in range(n):
                    up, uc = S[oU + k * n + p], S[oU + k * n + c]
                    al += up * up
                    be += uc * uc
                    ga += up * uc
                if ga == 0.0:
                    continue
                rel = abs(ga) / np.sqrt(al * be)
                if not rel > 1e-15:
                    continue
                off = max(off, rel)
                zeta = (be - al) / (2.0 * ga)
                tt = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
                cs = 1.0 / np.sqrt(1.0 + tt * tt)
                sn = cs * tt
                for k in range(n):
                    up, uc = S[oU + k * n + p], S[oU + k * n + c]
                    S[oU + k * n + p] = cs * up - sn * uc
                    S[oU + k * n + c] = sn * up + cs * uc
        if off <= 1e-15:
            break
    smin = np.inf
    for c in range(n):
        s2 = 0.0
        for k in range(n):
            s2 += S[oU + k * n + c] * S[oU + k * n + c]
        smin = min(smin, np.sqrt(s2))
    return not smin >= tol


@nb.njit(cache=True)
def _jinv(G, oc, n, S):
    """J^-1 (exact) or J^T (J J^T + lam^2 I)^-1 (damped) into S[18n:18n + n^2] (row-major)."""
    nn = n * n
    oJ, oI, oA = 12 * n, 18 * n, 21 * n
    lam = G[oc + 1]
    if lam == 0.0:
        if n == 2:
            det = S[oJ] * S[oJ + 3] - S[oJ + 1] * S[oJ + 2]
            S[oI], S[oI + 1], S[oI + 2], S[oI + 3] = (S[oJ + 3] / det, -S[oJ + 1] / det, -S[oJ + 2] / det,
                                                      S[oJ] / det)
            return
        # Gauss-Jordan with partial pivoting: A (a copy of J) -> I, J^-1 (from I).
        for i in range(nn):
            S[oA + i] = S[oJ + i]
            S[oI + i] = 0.0
        for i in range(n):
            S[oI + i * n + i] = 1.0
        for c in range(n):
            p = c
            for rr in range(c + 1, n):
                if abs(S[oA + rr * n + c]) > abs(S[oA + p * n + c]):
                    p = rr
            if p != c:
                for j in range(n):
                    S[oA + c * n + j], S[oA + p * n + j] = S[oA + p * n + j], S[oA + c * n + j]
                    S[oI + c * n + j], S[oI + p * n + j] = S[oI + p * n + j], S[oI + c * n + j]
            piv = S[oA + c * n + c]
            for j in range(n):
                S[oA + c * n + j] /= piv
                S[oI + c * n + j] /= piv
            for rr in range(n):
                if rr != c:
                    f = S[oA + rr * n + c]
                    for j in range(n):
                        S[oA + rr * n + j] -= f * S[oA + c * n + j]
                        S[oI + rr * n + j] -= f * S[oI + c * n + j]
        return
    # Damped: A = J J^T + lam^2 I (SPD), Cholesky in place (lower); row c of J^-1 (= column c
    # of J^-T = A^-1 J) solves A y = J[:, c].
    l2 = lam * lam
    for a in range(n):
        for b in range(n):
            v = 0.0
            for i in range(n):
                v += S[oJ + a * n + i] * S[oJ + b * n + i]
            S[oA + a * n + b] = v + (l2 if a == b else 0.0)
    for j in range(n):
        sj = S[oA + j * n + j]
        for k in range(j):
            sj -= S[oA + j * n + k] * S[oA + j * n + k]
        d = np.sqrt(sj)
        S[oA + j * n + j] = d
        for i in range(j + 1, n):
            si = S[oA + i * n + j]
            for k in range(j):
                si -= S[oA + i * n + k] * S[oA + j * n + k]
            S[oA + i * n + j] = si / d
    for c in range(n):
        oy = oI + c * n
        for i in range(n):
            v = S[oJ + i * n + c]
            for k in range(i):
                v -= S[oA + i * n + k] * S[oy + k]
            S[oy + i] = v / S[oA + i * n + i]
        for i in range(n - 1, -1, -1):
            v = S[oy + i]
            for k in range(i + 1, n):
                v -= S[oA + k * n + i] * S[oy + k]
            S[oy + i] = v / S[oA + i * n + i]


@nb.njit(cache=True, inline="always")
def _liu_terms(L, q, qd, w):
    """M (M00, M01, M11) and ``C(q, qd) w + g`` of the liu2link closed form (row of pack_params:
    p1..p5 with scale and payload, g, motor / viscous / coulomb per joint), the formulas of
    :func:`armtrack.robot.closed_form._liu_mcg` (C is its Christoffel form)."""
    p1, p2, p3, p4, p5, g = L[0], L[1], L[2], L[3], L[4], L[5]
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    c12 = np.cos(q[0] + q[1])
    M01 = p2 + p3 * c2
    cw0 = -p3 * qd[1] * s2 * w[0] - p3 * (qd[0] + qd[1]) * s2 * w[1]
    cw1 = p3 * qd[0] * s2 * w[0]
    return (p1 + p2 + 2 * p3 * c2 + L[6], M01, p2 + L[9],
            cw0 + p4 * g * np.cos(q[0]) + p5 * g * c12, cw1 + p5 * g * c12)


@nb.njit(cache=True)
def _model_force(G, oc, n, mdh, q, qd, oa, ob, oo, Pc, W, S):
    """``S[oo:oo+n] = Dx a + Cx b + Gx`` of the controller's model, a = S[oa:oa+n], b = S[ob:ob+n]
    (J^-1 in S[18n:], Jdot in S[15n:]; temporaries in S[0:10n], which a, b, out must avoid)."""
    oJd, oI, oM = 15 * n, 18 * n, 21 * n
    wb, tv, sv, y = S[0:n], 1 * n, 2 * n, 3 * n          # wb: a view (the liu2link terms take it)
    for i in range(n):
        v = 0.0
        for k in range(n):
            v += S[oI + i * n + k] * S[ob + k]
        wb[i] = v
    for k in range(n):
        v = S[oa + k]
        for i in range(n):
            v -= S[oJd + k * n + i] * wb[i]
        S[tv + k] = v
    for i in range(n):
        v = 0.0
        for k in range(n):
            v += S[oI + i * n + k] * S[tv + k]
        S[sv + i] = v
    if int(G[oc + 3]) == 1:
        M00, M01, M11, h0, h1 = _liu_terms(Pc, q, qd, wb)
        S[y] = M00 * S[sv] + M01 * S[sv + 1] + h0
        S[y + 1] = M01 * S[sv] + M11 * S[sv + 1] + h1
    else:
        # C(q, qd) w = (h(qd + w) - h(qd - w)) / 4 with h(v) = rnea(q, v, 0) (gravity cancels).
        g, vp, vm, ra, rb, zero = (S[4 * n:5 * n], S[5 * n:6 * n], S[6 * n:7 * n], S[7 * n:8 * n],
                                   S[8 * n:9 * n], S[9 * n:10 * n])
        for i in range(n):
            vp[i] = qd[i] + wb[i]
            vm[i] = qd[i] - wb[i]
            zero[i] = 0.0
        _phys_mass(Pc, n, mdh, q, W, S[oM:oM + n * n].reshape((n, n)))
        _phys_rnea(Pc, n, mdh, q, vp, zero, 0, 1.0, W, ra)
        _phys_rnea(Pc, n, mdh, q, vm, zero, 0, 1.0, W, rb)
        _phys_gravity(Pc, n, mdh, q, W, g)
        for i in range(n):
            v = 0.0
            for k in range(n):
                v += S[oM + i * n + k] * S[sv + k]
            S[y + i] = v + 0.25 * (ra[i] - rb[i]) + g[i]
    for k in range(n):
        v = 0.0
        for i in range(n):
            v += S[oI + i * n + k] * S[y + i]
        S[oo + k] = v


@nb.njit(cache=True, inline="always")
def _stop(Z, zf, q, u):
    """Flag a singular Jacobian in the state (with the measured q) and stop the episode (NaN command)."""
    n = q.shape[0]
    Z[zf] = 1.0
    for i in range(n):
        Z[zf + 1 + i] = q[i]
        u[i] = np.nan


@nb.njit(cache=True, inline="always")
def _torque(S, n, oF, u):
    """``u = J^T F`` (J along the task rows at S[12n:], F at S[oF:oF+n])."""
    for i in range(n):
        v = 0.0
        for k in range(n):
            v += S[12 * n + k * n + i] * S[oF + k]
        u[i] = v


@nb.njit(cache=True)
def task_space_ct_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """``tau = J^T F`` with F of form paper (0), linearizing (1) or passivity (2)."""
    n = q.shape[0]
    oc = CT_COMMON[0] * n + CT_COMMON[1]
    _task_state(G, oc, n, mdh, q, qd, S)
    if G[oc + 4] != 0.0 and _singular(G, oc, n, S):
        _stop(Z, 0, q, u)
        return
    _jinv(G, oc, n, S)
    ox, oxd, oe, oed, oF, oa, ob = 24 * n, 25 * n, 26 * n, 27 * n, 28 * n, 29 * n, 30 * n
    for i in range(n):
        S[oe + i] = r[i] - S[ox + i]
        S[oed + i] = r[n + i] - S[oxd + i]
    form = G[5 * n]
    if form == 0.0:                              # paper: Kp e + Kd ed + Dx xdd_d + Cx xd_d + Gx
        for i in range(n):
            S[oa + i] = r[2 * n + i]
            S[ob + i] = r[n + i]
        _model_force(G, oc, n, mdh, q, qd, oa, ob, oF, Pc, W, S)
        for i in range(n):
            S[oF + i] += G[i] * S[oe + i] + G[n + i] * S[oed + i]
    elif form == 1.0:                            # linearizing: Dx (xdd_d + Kd ed + Kp e) + Cx xd + Gx
        for i in range(n):
            S[oa + i] = r[2 * n + i] + G[n + i] * S[oed + i] + G[i] * S[oe + i]
        _model_force(G, oc, n, mdh, q, qd, oa, oxd, oF, Pc, W, S)
    else:                                        # passivity: Dx xdd_r + Cx xd_r + Gx + K r + Ks sgn(r)
        eps = G[oc]
        for i in range(n):
            lam, e, ed = G[2 * n + i], S[oe + i], S[oed + i]
            S[oa + i] = r[2 * n + i] + lam * ed
            S[ob + i] = r[n + i] + lam * e
            S[oed + i] = ed + lam * e            # the sliding variable r
        _model_force(G, oc, n, mdh, q, qd, oa, ob, oF, Pc, W, S)
        for i in range(n):
            S[oF + i] += G[3 * n + i] * S[oed + i] + G[4 * n + i] * _sgn(S[oed + i], eps)
    _torque(S, n, oF, u)


@nb.njit(cache=True)
def rbf_task_space_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """Euler step of the weights over h with the last tick's derivative, then
    ``F = D^ xdd_r + C^ xd_r + G^ + K r + Ks sgn(r)`` (networks [+ model]) and the new derivative."""
    n = q.shape[0]
    oc = RBF_COMMON[0] * n + RBF_COMMON[1]
    H = int(G[3 * n + 5])
    nW = n * n * H
    NW = 2 * nW + n * H
    for i in range(NW):
        Z[i] = Z[i] + h * Z[NW + i]
    _task_state(G, oc, n, mdh, q, qd, S)
    ox, oxd, oe, oF, orr, oxr, oxrr = 24 * n, 25 * n, 26 * n, 28 * n, 29 * n, 30 * n, 31 * n
    for i in range(n):
        lam = G[i]
        e = r[i] - S[ox + i]
        ed = r[n + i] - S[oxd + i]
        S[orr + i] = ed + lam * e
        S[oxr + i] = r[n + i] + lam * e
        S[oxrr + i] = r[2 * n + i] + lam * ed
    joint = G[3 * n + 4] != 0.0
    gD, gC, gG = G[3 * n], G[3 * n + 1], G[3 * n + 2]
    oh = oc + 8 + n + _HDR + _STRIDE * n          # centres (H n, then H 2n) and widths (H)
    oD, oC, ow = oh, oh + H * n, oh + 3 * H * n
    nn = n * n
    # Features of this tick into Z (after the weights and their derivatives): the loops below
    # then run over the nodes, contiguous in the weight layout.
    oxi = 2 * NW
    for hh in range(H):
        d2 = 0.0
        d2c = 0.0
        for d in range(n):
            zp = q[d] if joint else S[ox + d]
            df = zp - G[oD + hh * n + d]
            d2 += df * df
            dc = zp - G[oC + hh * 2 * n + d]
            d2c += dc * dc
        for d in range(n):
            zv = qd[d] if joint else S[oxd + d]
            dc = zv - G[oC + hh * 2 * n + n + d]
            d2c += dc * dc
        w2 = G[ow + hh] * G[ow + hh]
        Z[oxi + hh] = np.exp(-d2 / w2)
        Z[oxi + H + hh] = np.exp(-d2c / w2)
    # D^ (S[0:nn]), C^ (S[nn:2nn]), G^ (S[6n:7n]) and the weights' derivatives.
    oGh = 6 * n
    for k in range(n):
        rk = S[orr + k]
        for j in range(n):
            ix = (k * n + j) * H
            vD = vC = 0.0
            for hh in range(H):
                vD += Z[ix + hh] * Z[oxi + hh]
                vC += Z[nW + ix + hh] * Z[oxi + H + hh]
            S[k * n + j] = vD
            S[nn + k * n + j] = vC
            fD, fC = rk * S[oxrr + j], rk * S[oxr + j]
            for hh in range(H):
                Z[NW + ix + hh] = (gD * Z[oxi + hh]) * fD
                Z[NW + nW + ix + hh] = (gC * Z[oxi + H + hh]) * fC
        ix = 2 * nW + k * H
        vG = 0.0
        for hh in range(H):
            vG += Z[ix + hh] * Z[oxi + hh]
            Z[NW + ix + hh] = (gG * Z[oxi + hh]) * rk
        S[oGh + k] = vG
    eps = G[oc]
    for k in range(n):
        v = 0.0
        for j in range(n):
            v += S[k * n + j] * S[oxrr + j]
        for j in range(n):
            v += S[nn + k * n + j] * S[oxr + j]
        S[oF + k] = v + S[oGh + k] + G[n + k] * S[orr + k] + G[2 * n + k] * _sgn(S[orr + k], eps)
    if G[oc + 4] != 0.0 and _singular(G, oc, n, S):
        _stop(Z, 2 * NW + 2 * H, q, u)
        return
    if G[3 * n + 3] != 0.0:                      # the nominal model: F += Dx xdd_r + Cx xd_r + Gx
        _jinv(G, oc, n, S)
        _model_force(G, oc, n, mdh, q, qd, oxrr, oxr, oe, Pc, W, S)
        for k in range(n):
            S[oF + k] += S[oe + k]
    _torque(S, n, oF, u)


# The laws call kernels of robot/_dynamics_numba and control/_task_numba: recompile when they change.
from armtrack import _numba_cache  # noqa: E402
from armtrack.control import _task_numba as _dep_task  # noqa: E402
from armtrack.robot import _dynamics_numba as _dep_dyn  # noqa: E402

_numba_cache.guard(globals(), _dep_dyn, _dep_task)
