"""Fused Numba loop: rigid-body plant + joint computed torque / PD + RK4.

The same math as the NumPy path of :func:`armtrack.sim.simulate` (tested
equal to ~1e-12): per plant step, check divergence, compute the controller
torque from the true state and the reference, clip to ``±tlim``, evaluate
forward dynamics (``M qdd = tau - C qd - g - friction``) and take one RK4 step
with the torque held.  Used only when the configuration has nothing the fused
loop lacks (single-rate, no delays, no disturbances, no estimator); see
:func:`can_use`.

Dynamics here are self-contained (they do not call
:mod:`armtrack.robot.dynamics`): world-frame recursive Newton-Euler for the
bias torque and inverse dynamics, composite rigid-body algorithm (spatial
inertias about the world origin) for ``M``, Cholesky solve.  Episodes run in
parallel (``prange``); each episode's steps are sequential.  For large batches
(``B >= SOA_MIN_B``) :func:`run` uses the struct-of-arrays kernel of
:mod:`armtrack.sim._numba_soa` instead: the same math with episodes in SIMD
lanes (about 11x faster per episode-step at B = 1000).
"""

from __future__ import annotations

import numpy as np
import numba as nb

from armtrack.errors import DivergenceError, InputError
from armtrack.robot._dynamics_numba import _chol_solve

__all__ = ["can_use", "run", "pack_geometry", "pack_inertials", "rnea_nb", "mass_matrix_nb",
           "forward_dynamics_nb"]

_CT, _PD_G, _PD = 0, 1, 2


# ---------------------------------------------------------------------------
# Packing
# ---------------------------------------------------------------------------
def pack_geometry(robot):
    """(geo (n, 6) [a, alpha, d, theta, offset, prismatic], mdh, base (4, 4), gravity (3,))."""
    geo = np.array([[ln.a, ln.alpha, ln.d, ln.theta, ln.offset, 1.0 if ln.is_prismatic else 0.0]
                    for ln in robot.links])
    return geo, int(robot.convention == "mdh"), np.ascontiguousarray(robot.base), \
        np.ascontiguousarray(robot.gravity, dtype=float)


def pack_inertials(robot, inertials=None, B: int = 1):
    """Per-episode link arrays from an Inertials (or the robot's links).

    Returns
    -------
    mass (Bi, n), com (Bi, n, 3), Icom (Bi, n, 3, 3) (about the COM, link axes),
    motor, viscous, coulomb (Bi, n); Bi is 1 or B.
    """
    if inertials is None:
        from armtrack.robot import dynamics as _dyn
        inertials = _dyn.inertials_of(robot)
    n = robot.n
    bs = tuple(inertials.batch_shape)
    Bi = 1 if bs == () else B
    m = np.broadcast_to(inertials.mass, (Bi, n)).copy()
    h = np.broadcast_to(inertials.h, (Bi, n, 3))
    Io = np.broadcast_to(inertials.I_o, (Bi, n, 3, 3))
    c = np.where(m[..., None] > 0, h / np.where(m[..., None] > 0, m[..., None], 1.0), 0.0)
    cc = np.sum(c * c, axis=-1)[..., None, None]
    Ic = Io - m[..., None, None] * (cc * np.eye(3) - c[..., :, None] * c[..., None, :])
    return (m, np.ascontiguousarray(c), np.ascontiguousarray(Ic),
            np.broadcast_to(inertials.motor, (Bi, n)).copy(),
            np.broadcast_to(inertials.viscous, (Bi, n)).copy(),
            np.broadcast_to(inertials.coulomb, (Bi, n)).copy())


# ---------------------------------------------------------------------------
# Kernels (one state)
# ---------------------------------------------------------------------------
@nb.njit(cache=True, fastmath=False)
def _kin(q, geo, mdh, base, R, p, z, o):
    """Link frames R (n,3,3) (columns = axes), origins p (n,3), joint axes z, axis points o."""
    n = q.shape[0]
    Rp = np.empty((3, 3))
    pp = np.empty(3)
    for r in range(3):
        pp[r] = base[r, 3]
        for c in range(3):
            Rp[r, c] = base[r, c]
    for i in range(n):
        a, al, d, th, off, pr = geo[i, 0], geo[i, 1], geo[i, 2], geo[i, 3], geo[i, 4], geo[i, 5]
        if pr > 0.5:
            d = q[i] + off
        else:
            th = q[i] + off
        ct, st = np.cos(th), np.sin(th)
        ca, sa = np.cos(al), np.sin(al)
        if mdh == 0:
            for r in range(3):
                r0, r1, r2 = Rp[r, 0], Rp[r, 1], Rp[r, 2]
                z[i, r] = r2
                o[i, r] = pp[r]
                u0 = ct * r0 + st * r1
                u1 = ct * r1 - st * r0
                R[i, r, 0] = u0
                R[i, r, 1] = ca * u1 + sa * r2
                R[i, r, 2] = ca * r2 - sa * u1
                p[i, r] = pp[r] + d * r2 + a * u0
        else:
            for r in range(3):
                r0, r1, r2 = Rp[r, 0], Rp[r, 1], Rp[r, 2]
                v1 = ca * r1 + sa * r2
                v2 = ca * r2 - sa * r1
                pa = pp[r] + a * r0
                z[i, r] = v2
                o[i, r] = pa
                R[i, r, 0] = ct * r0 + st * v1
                R[i, r, 1] = ct * v1 - st * r0
                R[i, r, 2] = v2
                p[i, r] = pa + d * v2
        for r in range(3):
            pp[r] = p[i, r]
            for c in range(3):
                Rp[r, c] = R[i, r, c]


@nb.njit(cache=True, inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@nb.njit(cache=True)
def _bodies(R, p, m, com, Icom, c, Iw):
    """World COMs c (n,3) and COM inertias in world axes Iw (n,3,3)."""
    n = p.shape[0]
    for i in range(n):
        for r in range(3):
            s = p[i, r]
            for k in range(3):
                s += R[i, r, k] * com[i, k]
            c[i, r] = s
        # Iw = R Icom R^T
        for r in range(3):
            for s_ in range(3):
                acc = 0.0
                for k in range(3):
                    rk = R[i, r, k]
                    for l in range(3):
                        acc += rk * Icom[i, k, l] * R[i, s_, l]
                Iw[i, r, s_] = acc


@nb.njit(cache=True)
def _rnea_k(geo, base, gravity, p, z, o, c, Iw, m, q, qd, qdd, use_gravity, out):
    """Recursive Newton-Euler with precomputed kinematics (no motor / friction terms)."""
    n = q.shape[0]
    w = np.zeros(3)
    al = np.zeros(3)
    ap = np.empty(3)
    pprev = np.empty(3)
    for r in range(3):
        ap[r] = -gravity[r] if use_gravity else 0.0
        pprev[r] = base[r, 3]
    F = np.empty((n, 3))
    Nn = np.empty((n, 3))
    for i in range(n):
        zx, zy, zz = z[i, 0], z[i, 1], z[i, 2]
        # acceleration of o_i as a point of link i-1
        r1x, r1y, r1z = o[i, 0] - pprev[0], o[i, 1] - pprev[1], o[i, 2] - pprev[2]
        t0, t1, t2 = _cross(w[0], w[1], w[2], r1x, r1y, r1z)
        u0, u1, u2 = _cross(w[0], w[1], w[2], t0, t1, t2)
        v0, v1, v2 = _cross(al[0], al[1], al[2], r1x, r1y, r1z)
        aox, aoy, aoz = ap[0] + v0 + u0, ap[1] + v1 + u1, ap[2] + v2 + u2
        r2x, r2y, r2z = p[i, 0] - o[i, 0], p[i, 1] - o[i, 1], p[i, 2] - o[i, 2]
        if geo[i, 5] > 0.5:
            # prismatic: omega, alpha unchanged; sliding + Coriolis terms
            cz0, cz1, cz2 = _cross(w[0], w[1], w[2], zx * qd[i], zy * qd[i], zz * qd[i])
            t0, t1, t2 = _cross(w[0], w[1], w[2], r2x, r2y, r2z)
            u0, u1, u2 = _cross(w[0], w[1], w[2], t0, t1, t2)
            v0, v1, v2 = _cross(al[0], al[1], al[2], r2x, r2y, r2z)
            ap[0] = aox + v0 + u0 + 2.0 * cz0 + zx * qdd[i]
            ap[1] = aoy + v1 + u1 + 2.0 * cz1 + zy * qdd[i]
            ap[2] = aoz + v2 + u2 + 2.0 * cz2 + zz * qdd[i]
        else:
            cz0, cz1, cz2 = _cross(w[0], w[1], w[2], zx * qd[i], zy * qd[i], zz * qd[i])
            al[0] += zx * qdd[i] + cz0
            al[1] += zy * qdd[i] + cz1
            al[2] += zz * qdd[i] + cz2
            w[0] += zx * qd[i]
            w[1] += zy * qd[i]
            w[2] += zz * qd[i]
            t0, t1, t2 = _cross(w[0], w[1], w[2], r2x, r2y, r2z)
            u0, u1, u2 = _cross(w[0], w[1], w[2], t0, t1, t2)
            v0, v1, v2 = _cross(al[0], al[1], al[2], r2x, r2y, r2z)
            ap[0] = aox + v0 + u0
            ap[1] = aoy + v1 + u1
            ap[2] = aoz + v2 + u2
        for r in range(3):
            pprev[r] = p[i, r]
        rcx, rcy, rcz = c[i, 0] - p[i, 0], c[i, 1] - p[i, 1], c[i, 2] - p[i, 2]
        t0, t1, t2 = _cross(w[0], w[1], w[2], rcx, rcy, rcz)
        u0, u1, u2 = _cross(w[0], w[1], w[2], t0, t1, t2)
        v0, v1, v2 = _cross(al[0], al[1], al[2], rcx, rcy, rcz)
        mi = m[i]
        F[i, 0] = mi * (ap[0] + v0 + u0)
        F[i, 1] = mi * (ap[1] + v1 + u1)
        F[i, 2] = mi * (ap[2] + v2 + u2)
        Iw0 = Iw[i, 0, 0] * w[0] + Iw[i, 0, 1] * w[1] + Iw[i, 0, 2] * w[2]
        Iw1 = Iw[i, 1, 0] * w[0] + Iw[i, 1, 1] * w[1] + Iw[i, 1, 2] * w[2]
        Iw2 = Iw[i, 2, 0] * w[0] + Iw[i, 2, 1] * w[1] + Iw[i, 2, 2] * w[2]
        g0, g1, g2 = _cross(w[0], w[1], w[2], Iw0, Iw1, Iw2)
        Nn[i, 0] = Iw[i, 0, 0] * al[0] + Iw[i, 0, 1] * al[1] + Iw[i, 0, 2] * al[2] + g0
        Nn[i, 1] = Iw[i, 1, 0] * al[0] + Iw[i, 1, 1] * al[1] + Iw[i, 1, 2] * al[2] + g1
        Nn[i, 2] = Iw[i, 2, 0] * al[0] + Iw[i, 2, 1] * al[1] + Iw[i, 2, 2] * al[2] + g2
    fx = fy = fz = 0.0
    nx = ny = nz = 0.0          # moment about o_{i+1}
    for i in range(n - 1, -1, -1):
        if i < n - 1:
            dx, dy, dz = o[i + 1, 0] - o[i, 0], o[i + 1, 1] - o[i, 1], o[i + 1, 2] - o[i, 2]
            t0, t1, t2 = _cross(dx, dy, dz, fx, fy, fz)
            nx += t0
            ny += t1
            nz += t2
        rcx, rcy, rcz = c[i, 0] - o[i, 0], c[i, 1] - o[i, 1], c[i, 2] - o[i, 2]
        t0, t1, t2 = _cross(rcx, rcy, rcz, F[i, 0], F[i, 1], F[i, 2])
        nx += Nn[i, 0] + t0
        ny += Nn[i, 1] + t1
        nz += Nn[i, 2] + t2
        fx += F[i, 0]
        fy += F[i, 1]
        fz += F[i, 2]
        if geo[i, 5] > 0.5:
            out[i] = z[i, 0] * fx + z[i, 1] * fy + z[i, 2] * fz
        else:
            out[i] = z[i, 0] * nx + z[i, 1] * ny + z[i, 2] * nz


@nb.njit(cache=True)
def _crba_k(geo, z, o, c, Iw, m, motor, M):
    """Mass matrix by composite rigid bodies with spatial inertias about the world origin."""
    n = m.shape[0]
    cm = 0.0
    h = np.zeros(3)
    Ib = np.zeros((3, 3))
    for i in range(n - 1, -1, -1):
        mi = m[i]
        cx, cy, cz = c[i, 0], c[i, 1], c[i, 2]
        cc = cx * cx + cy * cy + cz * cz
        cv = (cx, cy, cz)
        cm += mi
        for r in range(3):
            h[r] += mi * cv[r]
            for s in range(3):
                Ib[r, s] += Iw[i, r, s] + mi * ((cc if r == s else 0.0) - cv[r] * cv[s])
        # motion subspace of joint i: [w; v_O]
        if geo[i, 5] > 0.5:
            s0, s1, s2 = 0.0, 0.0, 0.0
            v0, v1, v2 = z[i, 0], z[i, 1], z[i, 2]
        else:
            s0, s1, s2 = z[i, 0], z[i, 1], z[i, 2]
            v0, v1, v2 = _cross(o[i, 0], o[i, 1], o[i, 2], s0, s1, s2)
        # force = Ic S: H = Ib w + h x v ; L = m v - h x w
        a0, a1, a2 = _cross(h[0], h[1], h[2], v0, v1, v2)
        H0 = Ib[0, 0] * s0 + Ib[0, 1] * s1 + Ib[0, 2] * s2 + a0
        H1 = Ib[1, 0] * s0 + Ib[1, 1] * s1 + Ib[1, 2] * s2 + a1
        H2 = Ib[2, 0] * s0 + Ib[2, 1] * s1 + Ib[2, 2] * s2 + a2
        b0, b1, b2 = _cross(h[0], h[1], h[2], s0, s1, s2)
        L0, L1, L2 = cm * v0 - b0, cm * v1 - b1, cm * v2 - b2
        for j in range(i + 1):
            if geo[j, 5] > 0.5:
                val = z[j, 0] * L0 + z[j, 1] * L1 + z[j, 2] * L2
            else:
                e0, e1, e2 = _cross(o[j, 0], o[j, 1], o[j, 2], z[j, 0], z[j, 1], z[j, 2])
                val = (z[j, 0] * H0 + z[j, 1] * H1 + z[j, 2] * H2
                       + e0 * L0 + e1 * L1 + e2 * L2)
            M[i, j] = val
            M[j, i] = val
        M[i, i] += motor[i]


@nb.njit(cache=True)
def _fd(geo, mdh, base, gravity, m, com, Icom, motor, visc, coul, friction, q, qd, tau, qdd,
        R, p, z, o, c, Iw, M, tmp):
    n = q.shape[0]
    _kin(q, geo, mdh, base, R, p, z, o)
    _bodies(R, p, m, com, Icom, c, Iw)
    zero = np.zeros(n)
    _rnea_k(geo, base, gravity, p, z, o, c, Iw, m, q, qd, zero, True, tmp)
    for i in range(n):
        tmp[i] = tau[i] - tmp[i]
        if friction:
            tmp[i] -= visc[i] * qd[i] + coul[i] * np.sign(qd[i])
    _crba_k(geo, z, o, c, Iw, m, motor, M)
    for i in range(n):
        qdd[i] = tmp[i]
    if not _chol_solve(M, qdd, n):          # M (a workspace) is factored in place
        for i in range(n):
            qdd[i] = np.nan                 # not PD: reported as divergence


# ---------------------------------------------------------------------------
# Public single-state wrappers (for tests and other kernels)
# ---------------------------------------------------------------------------
def _work(n):
    return (np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)),
            np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, n)), np.empty(n))


def rnea_nb(robot, q, qd, qdd, inertials=None, friction=False):
    """Inverse dynamics of one state (n,) with the fused kernels (motor and friction included)."""
    geo, mdh, base, g = pack_geometry(robot)
    m, com, Ic, mot, vi, co = pack_inertials(robot, inertials)
    q, qd, qdd = (np.ascontiguousarray(a, dtype=float) for a in (q, qd, qdd))
    R, p, z, o, c, Iw, M, tmp = _work(robot.n)
    _kin(q, geo, mdh, base, R, p, z, o)
    _bodies(R, p, m[0], com[0], Ic[0], c, Iw)
    out = np.empty(robot.n)
    _rnea_k(geo, base, g, p, z, o, c, Iw, m[0], q, qd, qdd, True, out)
    out += mot[0] * qdd
    if friction:
        out += vi[0] * qd + co[0] * np.sign(qd)
    return out


def mass_matrix_nb(robot, q, inertials=None):
    geo, mdh, base, g = pack_geometry(robot)
    m, com, Ic, mot, vi, co = pack_inertials(robot, inertials)
    R, p, z, o, c, Iw, M, tmp = _work(robot.n)
    _kin(np.ascontiguousarray(q, dtype=float), geo, mdh, base, R, p, z, o)
    _bodies(R, p, m[0], com[0], Ic[0], c, Iw)
    _crba_k(geo, z, o, c, Iw, m[0], mot[0], M)
    return M


def forward_dynamics_nb(robot, q, qd, tau, inertials=None, friction=False):
    geo, mdh, base, g = pack_geometry(robot)
    m, com, Ic, mot, vi, co = pack_inertials(robot, inertials)
    R, p, z, o, c, Iw, M, tmp = _work(robot.n)
    out = np.empty(robot.n)
    _fd(geo, mdh, base, g, m[0], com[0], Ic[0], mot[0], vi[0], co[0], friction,
        *(np.ascontiguousarray(a, dtype=float) for a in (q, qd, tau)), out, R, p, z, o, c, Iw, M, tmp)
    return out


# ---------------------------------------------------------------------------
# The fused loop
# ---------------------------------------------------------------------------
@nb.njit(cache=True)
def _control(ctype, geo, mdh, base, gravity, m, com, Icom, motor, visc, coul, fcomp,
             q, qd, rq, rqd, rqdd, Kp, Kd, tau, R, p, z, o, c, Iw, tmp):
    n = q.shape[0]
    if ctype == _CT:
        v = np.empty(n)
        for i in range(n):
            v[i] = rqdd[i] + Kd[i] * (rqd[i] - qd[i]) + Kp[i] * (rq[i] - q[i])
        _kin(q, geo, mdh, base, R, p, z, o)
        _bodies(R, p, m, com, Icom, c, Iw)
        _rnea_k(geo, base, gravity, p, z, o, c, Iw, m, q, qd, v, True, tau)
        for i in range(n):
            tau[i] += motor[i] * v[i]
            if fcomp:
                tau[i] += visc[i] * qd[i] + coul[i] * np.sign(qd[i])
    else:
        for i in range(n):
            tau[i] = Kp[i] * (rq[i] - q[i]) + Kd[i] * (rqd[i] - qd[i])
        if ctype == _PD_G:
            _kin(q, geo, mdh, base, R, p, z, o)
            _bodies(R, p, m, com, Icom, c, Iw)
            zero = np.zeros(n)
            _rnea_k(geo, base, gravity, p, z, o, c, Iw, m, q, zero, zero, True, tmp)
            for i in range(n):
                tau[i] += tmp[i]


@nb.njit(cache=True, parallel=True)
def _chunk(k0, nsteps, N, x, geo, mdh, base, gravity,
           pm, pcom, pIc, pmot, pvis, pcou, pfric,
           cm, ccom, cIc, cmot, cvis, ccou, fcomp, ctype, Kp, Kd, tlim,
           rq, rqd, rqdd, dt, log_every, qd_bound, Lq, Lqd, Lqdd, Ltau, status):
    B = x.shape[0]
    for bb in nb.prange(B):
        # The episode body is a separate function so that no per-episode
        # scratch allocation can be hoisted out of the parallel loop.
        _episode(np.int64(bb), k0, nsteps, N, x, geo, mdh, base, gravity,
                 pm, pcom, pIc, pmot, pvis, pcou, pfric,
                 cm, ccom, cIc, cmot, cvis, ccou, fcomp, ctype, Kp, Kd, tlim,
                 rq, rqd, rqdd, dt, log_every, qd_bound, Lq, Lqd, Lqdd, Ltau, status)


@nb.njit(cache=True)
def _episode(b, k0, nsteps, N, x, geo, mdh, base, gravity,
             pm, pcom, pIc, pmot, pvis, pcou, pfric,
             cm, ccom, cIc, cmot, cvis, ccou, fcomp, ctype, Kp, Kd, tlim,
             rq, rqd, rqdd, dt, log_every, qd_bound, Lq, Lqd, Lqdd, Ltau, status):
    n = geo.shape[0]
    Bp, Bc, Br = pm.shape[0], cm.shape[0], rq.shape[1]
    if status[b] >= 0:
        return
    R, p, z, o = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    c, Iw, M, tmp = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, n)), np.empty(n)
    q, qd = np.empty(n), np.empty(n)
    tau = np.empty(n)
    k1q, k1v = np.empty(n), np.empty(n)
    k2q, k2v = np.empty(n), np.empty(n)
    k3q, k3v = np.empty(n), np.empty(n)
    k4q, k4v = np.empty(n), np.empty(n)
    yq, yv = np.empty(n), np.empty(n)
    ip, ic, ir = min(b, Bp - 1), min(b, Bc - 1), min(b, Br - 1)   # Bx is 1 or B
    for i in range(n):
        q[i] = x[b, i]
        qd[i] = x[b, n + i]
    for s in range(nsteps):
        k = k0 + s
        if k > N:
            break
        bad = False
        for i in range(n):
            if not (np.isfinite(q[i]) and np.isfinite(qd[i])):
                bad = True
        if bad:
            status[b] = 2 * k
            break
        vmax = 0.0
        for i in range(n):
            vmax = max(vmax, abs(qd[i]))
        if vmax > qd_bound:
            status[b] = 2 * k + 1
            break
        _control(ctype, geo, mdh, base, gravity, cm[ic], ccom[ic], cIc[ic], cmot[ic], cvis[ic],
                 ccou[ic], fcomp, q, qd, rq[s, ir], rqd[s, ir], rqdd[s, ir], Kp[b], Kd[b], tau,
                 R, p, z, o, c, Iw, tmp)
        for i in range(n):
            if tau[i] > tlim[i]:
                tau[i] = tlim[i]
            elif tau[i] < -tlim[i]:
                tau[i] = -tlim[i]
        _fd(geo, mdh, base, gravity, pm[ip], pcom[ip], pIc[ip], pmot[ip], pvis[ip], pcou[ip], pfric,
            q, qd, tau, k1v, R, p, z, o, c, Iw, M, tmp)
        bad = False
        for i in range(n):
            if not np.isfinite(k1v[i]):
                bad = True
        if bad:
            status[b] = 2 * k
            break
        if k % log_every == 0:
            li = k // log_every
            for i in range(n):
                Lq[li, b, i] = q[i]
                Lqd[li, b, i] = qd[i]
                Lqdd[li, b, i] = k1v[i]
                Ltau[li, b, i] = tau[i]
        if k == N:
            break
        h2 = 0.5 * dt
        for i in range(n):
            k1q[i] = qd[i]
            yq[i] = q[i] + h2 * k1q[i]
            yv[i] = qd[i] + h2 * k1v[i]
        _fd(geo, mdh, base, gravity, pm[ip], pcom[ip], pIc[ip], pmot[ip], pvis[ip], pcou[ip], pfric,
            yq, yv, tau, k2v, R, p, z, o, c, Iw, M, tmp)
        for i in range(n):
            k2q[i] = yv[i]
        for i in range(n):
            yq[i] = q[i] + h2 * k2q[i]
            yv[i] = qd[i] + h2 * k2v[i]
        _fd(geo, mdh, base, gravity, pm[ip], pcom[ip], pIc[ip], pmot[ip], pvis[ip], pcou[ip], pfric,
            yq, yv, tau, k3v, R, p, z, o, c, Iw, M, tmp)
        for i in range(n):
            k3q[i] = yv[i]
        for i in range(n):
            yq[i] = q[i] + dt * k3q[i]
            yv[i] = qd[i] + dt * k3v[i]
        _fd(geo, mdh, base, gravity, pm[ip], pcom[ip], pIc[ip], pmot[ip], pvis[ip], pcou[ip], pfric,
            yq, yv, tau, k4v, R, p, z, o, c, Iw, M, tmp)
        for i in range(n):
            k4q[i] = yv[i]
        for i in range(n):
            q[i] = q[i] + (dt / 6.0) * (k1q[i] + 2.0 * k2q[i] + 2.0 * k3q[i] + k4q[i])
            qd[i] = qd[i] + (dt / 6.0) * (k1v[i] + 2.0 * k2v[i] + 2.0 * k3v[i] + k4v[i])
    for i in range(n):
        x[b, i] = q[i]
        x[b, n + i] = qd[i]


def can_use(robot, family, params, plant, integrator, estimator, sched, controller_robot,
            controller_inertials, kc, ks, sensor_delay, actuator_delay, reference, energy_bound) -> bool:
    """True when the fused loop implements exactly this configuration."""
    from armtrack.control.basic import PD, ComputedTorque
    from armtrack.sim.plants import RigidBodyPlant
    if type(plant) is not RigidBodyPlant or integrator != "rk4" or estimator is not None:
        return False
    if family not in (PD, ComputedTorque) or sched.active or energy_bound is not None:
        return False
    if kc != 1 or ks != 1 or sensor_delay or actuator_delay or not hasattr(reference, "sample"):
        return False
    if robot.closed_form is not None:
        return False
    c_robot = robot if controller_robot is None else controller_robot
    if c_robot.closed_form is not None or c_robot.n != robot.n:
        return False
    if not (np.array_equal(pack_geometry(c_robot)[0], pack_geometry(robot)[0])
            and c_robot.convention == robot.convention and np.array_equal(c_robot.base, robot.base)
            and np.array_equal(c_robot.gravity, robot.gravity)):
        return False
    return True


#: Smallest batch for which ``run(layout="auto")`` uses the struct-of-arrays kernel
#: (:mod:`armtrack.sim._numba_soa`); below it the per-episode loop is as fast.
SOA_MIN_B = 16


def run(robot, family, params, reference, plant, q0, qd0, B, N, dt, log_every, qd_bound, meta,
        controller_robot=None, controller_inertials=None, layout="auto"):
    """Run the fused loop and return a RunLog (without reference / tool columns).

    ``layout`` picks the kernel: "episode" (one episode per thread, scalar
    code), "soa" (episodes innermost, SIMD across episodes, see
    :mod:`armtrack.sim._numba_soa`) or "auto" ("soa" when ``B >= SOA_MIN_B``).
    Both compute the same thing to rounding.
    """
    if layout not in ("auto", "episode", "soa"):
        raise InputError(f"expected layout 'auto', 'episode' or 'soa', got {layout!r}", path="layout")
    use_soa = layout == "soa" or (layout == "auto" and B >= SOA_MIN_B)
    from armtrack.control.base import as_gain
    from armtrack.control.basic import PD, ComputedTorque
    from armtrack.sim.reference import sample_reference
    from armtrack.sim.runlog import RunLog
    n = robot.n
    geo, mdh, base, grav = pack_geometry(robot)
    pin = pack_inertials(robot, plant.inertials, B)
    c_robot = robot if controller_robot is None else controller_robot
    need_model = family is ComputedTorque or (family is PD and params.gravity_comp)
    if need_model:
        cin = pack_inertials(c_robot, controller_inertials, B)
    else:
        cin = pack_inertials(robot, plant.inertials, B)
    cgeo, cmdh, cbase, cgrav = pack_geometry(c_robot)
    if not (np.array_equal(cgeo, geo) and cmdh == mdh and np.array_equal(cbase, base)
            and np.array_equal(cgrav, grav)):
        raise NotImplementedError("fused loop needs the controller's geometry equal to the plant's")
    if family is ComputedTorque:
        ctype, fcomp = _CT, bool(params.friction_comp)
    else:
        ctype, fcomp = (_PD_G if params.gravity_comp else _PD), False
    Kp = as_gain(params.Kp, B, n, "Kp")
    Kd = as_gain(params.Kd, B, n, "Kd")
    tlim = plant.tlim if plant.saturate else np.full(n, np.inf)
    tlim = np.ascontiguousarray(np.broadcast_to(tlim, (n,)) if np.ndim(tlim) <= 1 else tlim[0], float)
    T = N // log_every + 1
    Lq, Lqd, Lqdd, Ltau = (np.empty((T, B, n)) for _ in range(4))
    x = np.ascontiguousarray(np.concatenate([q0, qd0], axis=1))
    status = np.full(B, -1, dtype=np.int64)
    if use_soa:
        from armtrack.sim import _numba_soa
        geo7 = np.ascontiguousarray(np.column_stack([geo[:, 0], np.cos(geo[:, 1]), np.sin(geo[:, 1]),
                                                     geo[:, 2], geo[:, 3], geo[:, 4], geo[:, 5]]))
        share = all(np.array_equal(a, b) for a, b in zip(pin, cin))
    CH = 512
    for k0 in range(0, N + 1, CH):
        ns = min(CH, N + 1 - k0)
        r = sample_reference(reference, (k0 + np.arange(ns)) * dt)
        fields = [np.asarray(v, float) for v in (r.q_d, r.qd_d, r.qdd_d) if v is not None]
        Br = max(f.shape[1] if f.ndim == 3 else 1 for f in fields)
        if Br not in (1, B):
            raise InputError(f"reference has {Br} episodes, the run {B}", path="reference")

        def full(v):
            # Exact (ns, Br, n) layout: the kernel indexes without bounds checks.
            v = np.zeros((ns, Br, n)) if v is None else np.asarray(v, float)
            v = v.reshape(ns, -1, v.shape[-1]) if v.ndim == 3 else v.reshape(ns, 1, -1)
            return np.ascontiguousarray(np.broadcast_to(v, (ns, Br, n)))
        rq, rqd, rqdd = full(r.q_d), full(r.qd_d), full(r.qdd_d)
        if use_soa:
            _numba_soa.run_blocks(k0, ns, N, x, geo7, mdh, base, grav, pin, plant.has_friction, cin,
                                  share, fcomp, ctype, Kp, Kd, tlim, rq, rqd, rqdd, dt, log_every,
                                  qd_bound, Lq, Lqd, Lqdd, Ltau, status)
        else:
            _chunk(k0, ns, N, x, geo, mdh, base, grav, *pin, plant.has_friction, *cin, fcomp, ctype,
                   Kp, Kd, tlim, rq, rqd, rqdd, dt, log_every, qd_bound, Lq, Lqd, Lqdd, Ltau, status)
        if np.any(status >= 0):
            b = int(np.argmax(status >= 0))
            k, kind = divmod(int(status[b]), 2)
            what = f"|qd| exceeded {qd_bound:g}" if kind else "state became NaN/inf"
            raise DivergenceError(f"{what} in episode {b}", t=k * dt,
                                  state={"episode": b, "q": x[b, :n].copy(), "qd": x[b, n:].copy()})
    return RunLog(t=np.arange(T) * (log_every * dt), q=Lq, qd=Lqd, qdd=Lqdd, tau=Ltau, meta=meta)
