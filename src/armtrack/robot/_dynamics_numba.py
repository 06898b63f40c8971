"""Numba kernels for rigid-body dynamics at one state (and loops over a batch).

At B = 1 a NumPy RNEA is hundreds of tiny array calls; a simulation at 1 kHz
with RK4 needs four forward-dynamics calls per step.  These kernels run the
same world-frame algorithms as :mod:`armtrack.robot.dynamics` (which is the
reference path, tested to agree to 1e-12) on scalars, from one flat float64
parameter array built once per robot by :func:`pack`.

Flat layout (``NumbaDynamics.params``), physical models (``kind = 0``)::

    [0:9]   base rotation (row-major)   [9:12] base origin   [12:15] gravity
    then per link k, 23 numbers from 15 + 23 k:
    a, cos(alpha), sin(alpha), d, theta, offset, prismatic(0/1), mass, h(3),
    I_o(9 row-major), motor, viscous, coulomb

Closed form ``liu2link`` (``kind = 1``)::

    p1..p5 (scale and payload applied), g, then per link motor, viscous, coulomb

Usage::

    nd = pack(robot, inertials)          # or dynamics.numba_dynamics(robot)
    qdd = forward_dynamics_nb(nd, q, qd, tau)
    fd = nd.fd_function(friction=False)  # bound fast path: fd(q, qd, tau) -> qdd

Batches: :func:`batch_call` runs a kernel over (B, n) arrays with parameters
from :func:`pack_params` (one shared row, or one row per state for batched
inertials); batches of at least ``PARALLEL_MIN`` states run in parallel
(``prange``) when at least ``PARALLEL_MIN_THREADS`` threads are available.  :mod:`armtrack.robot.dynamics` uses these for ``backend="numba"``.

Kernels are compiled on first use and cached on disk (``cache=True``): the
first run in a fresh environment spends some 10-20 s of CPU compiling.

These are the one set of compiled rigid-body kernels: the simulator's fused
closed loop (:mod:`armtrack.sim._numba`) calls ``_phys_fd``, ``_phys_rnea`` and
``_phys_gravity`` directly on rows of :func:`pack_params`.  Two scalar helpers
hold physics that other kernels share: :func:`_dh_frame` (the DH / MDH link
frame update, also used by the regressor kernel of
:mod:`armtrack.robot.regressor` and the FK / Jacobian kernels of
:mod:`armtrack.robot._kin_numba`) and :func:`_joint_motion` (one joint's step
of the velocity / acceleration recursion, also used by the regressor); both
are inlined (``inline="always"``) into their callers.  (Numba's cache does not
see edits here from the callers' caches; those modules end with
``_numba_cache.guard``.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from armtrack.errors import InputError

__all__ = ["NumbaDynamics", "pack", "rnea_nb", "forward_dynamics_nb", "mass_matrix_nb",
           "gravity_torque_nb", "rnea_batch_nb", "forward_dynamics_batch_nb"]

_HDR = 15
_STRIDE = 23
_KIND_PHYS = 0
_KIND_LIU = 1


# ---------------------------------------------------------------------------
# Physical chains
# ---------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _dh_frame(mdh, prismatic, qi, a, ca, sa, d, theta, off,
              R00, R01, R02, R10, R11, R12, R20, R21, R22, px, py, pz):
    """One link of the DH / MDH forward kinematics, on scalars.

    From the world rotation ``R`` (row-major ``R00 .. R22``) and origin ``p`` of
    frame ``i - 1`` and the joint value ``qi`` of link ``i`` (``a``, ``cos alpha``,
    ``sin alpha``, ``d``, ``theta``, ``offset`` as in the flat layout; ``mdh``
    true for modified DH), returns the 18 scalars

        R00, R01, R02, R10, R11, R12, R20, R21, R22, px, py, pz, zx, zy, zz, ox, oy, oz

    the rotation and origin of frame ``i``, and the world axis ``z`` of joint
    ``i`` with the point ``o`` on it (``z_{i-1}``, ``p_{i-1}`` for DH).  The one
    copy of this update: the dynamics (:func:`_bodies`), the regressor kernel
    and the kinematics kernels (``_kin_numba``) call it.
    """
    if prismatic:
        th = theta
        d = qi + off
    else:
        th = qi + off
    ct, st = np.cos(th), np.sin(th)
    if not mdh:
        # Axis z_{i-1} through p_{i-1}.
        zx, zy, zz = R02, R12, R22
        ox, oy, oz = px, py, pz
        u0x = ct * R00 + st * R01
        u0y = ct * R10 + st * R11
        u0z = ct * R20 + st * R21
        u1x = ct * R01 - st * R00
        u1y = ct * R11 - st * R10
        u1z = ct * R21 - st * R20
        n0x, n0y, n0z = u0x, u0y, u0z
        n1x = ca * u1x + sa * R02
        n1y = ca * u1y + sa * R12
        n1z = ca * u1z + sa * R22
        n2x = ca * R02 - sa * u1x
        n2y = ca * R12 - sa * u1y
        n2z = ca * R22 - sa * u1z
        px = px + d * R02 + a * u0x
        py = py + d * R12 + a * u0y
        pz = pz + d * R22 + a * u0z
    else:
        v1x = ca * R01 + sa * R02
        v1y = ca * R11 + sa * R12
        v1z = ca * R21 + sa * R22
        v2x = ca * R02 - sa * R01
        v2y = ca * R12 - sa * R11
        v2z = ca * R22 - sa * R21
        ox = px + a * R00
        oy = py + a * R10
        oz = pz + a * R20
        zx, zy, zz = v2x, v2y, v2z
        n0x = ct * R00 + st * v1x
        n0y = ct * R10 + st * v1y
        n0z = ct * R20 + st * v1z
        n1x = ct * v1x - st * R00
        n1y = ct * v1y - st * R10
        n1z = ct * v1z - st * R20
        n2x, n2y, n2z = v2x, v2y, v2z
        px = ox + d * v2x
        py = oy + d * v2y
        pz = oz + d * v2z
    return (n0x, n1x, n2x, n0y, n1y, n2y, n0z, n1z, n2z, px, py, pz, zx, zy, zz, ox, oy, oz)


@njit(cache=True, inline="always")
def _joint_motion(prismatic, zx, zy, zz, sx, sy, sz, qd, qdd,
                  wx, wy, wz, vx, vy, vz, awx, awy, awz, avx, avy, avz):
    """One joint's step of the forward recursion of spatial velocity and acceleration, on scalars.

    World frame, about the world origin: ``w``, ``v`` the angular velocity and
    the velocity of the body point at the origin, ``aw``, ``av`` their
    derivatives (``av`` starts at ``-g``).  The joint moves along the axis
    ``z``; ``s = o x z`` (``o`` a point on the axis) enters for a revolute
    joint only.  Returns the 12 updated scalars

        wx, wy, wz, vx, vy, vz, awx, awy, awz, avx, avy, avz

    The one copy of this step: :func:`_rnea_core` and the regressor kernel call it.
    """
    if not prismatic:
        a1x, a1y, a1z = zx * qd, zy * qd, zz * qd
        b1x, b1y, b1z = sx * qd, sy * qd, sz * qd
        awx = awx + (zx * qdd + (wy * a1z - wz * a1y))
        awy = awy + (zy * qdd + (wz * a1x - wx * a1z))
        awz = awz + (zz * qdd + (wx * a1y - wy * a1x))
        avx = avx + (sx * qdd + (wy * b1z - wz * b1y) + (vy * a1z - vz * a1y))
        avy = avy + (sy * qdd + (wz * b1x - wx * b1z) + (vz * a1x - vx * a1z))
        avz = avz + (sz * qdd + (wx * b1y - wy * b1x) + (vx * a1y - vy * a1x))
        wx = wx + a1x
        wy = wy + a1y
        wz = wz + a1z
    else:
        b1x, b1y, b1z = zx * qd, zy * qd, zz * qd
        avx = avx + (zx * qdd + (wy * b1z - wz * b1y))
        avy = avy + (zy * qdd + (wz * b1x - wx * b1z))
        avz = avz + (zz * qdd + (wx * b1y - wy * b1x))
    vx = vx + b1x
    vy = vy + b1y
    vz = vz + b1z
    return wx, wy, wz, vx, vy, vz, awx, awy, awz, avx, avy, avz


@njit(cache=True)
def _bodies(P, n, mdh, q, Z, OZ, H, MS, IB, need_I):
    """World joint axes Z, o x z (OZ), first moments H, masses MS, inertias IB about the world origin."""
    R00, R01, R02 = P[0], P[1], P[2]
    R10, R11, R12 = P[3], P[4], P[5]
    R20, R21, R22 = P[6], P[7], P[8]
    px, py, pz = P[9], P[10], P[11]
    for i in range(n):
        o = _HDR + _STRIDE * i
        pr = P[o + 6]
        (R00, R01, R02, R10, R11, R12, R20, R21, R22, px, py, pz,
         zx, zy, zz, ox, oy, oz) = _dh_frame(mdh, pr > 0.5, q[i], P[o], P[o + 1], P[o + 2], P[o + 3],
                                             P[o + 4], P[o + 5], R00, R01, R02, R10, R11, R12,
                                             R20, R21, R22, px, py, pz)
        Z[i, 0], Z[i, 1], Z[i, 2] = zx, zy, zz
        if pr > 0.5:
            OZ[i, 0] = 0.0
            OZ[i, 1] = 0.0
            OZ[i, 2] = 0.0
        else:
            OZ[i, 0] = oy * zz - oz * zy
            OZ[i, 1] = oz * zx - ox * zz
            OZ[i, 2] = ox * zy - oy * zx
        m = P[o + 7]
        hlx, hly, hlz = P[o + 8], P[o + 9], P[o + 10]
        hrx = R00 * hlx + R01 * hly + R02 * hlz
        hry = R10 * hlx + R11 * hly + R12 * hlz
        hrz = R20 * hlx + R21 * hly + R22 * hlz
        MS[i] = m
        H[i, 0] = m * px + hrx
        H[i, 1] = m * py + hry
        H[i, 2] = m * pz + hrz
        if need_I:
            # R I R^T
            for r in range(3):
                if r == 0:
                    a0, a1, a2 = R00, R01, R02
                elif r == 1:
                    a0, a1, a2 = R10, R11, R12
                else:
                    a0, a1, a2 = R20, R21, R22
                # row r of R I: sum_k R[r,k] I[k,j]
                b0 = a0 * P[o + 11] + a1 * P[o + 14] + a2 * P[o + 17]
                b1 = a0 * P[o + 12] + a1 * P[o + 15] + a2 * P[o + 18]
                b2 = a0 * P[o + 13] + a1 * P[o + 16] + a2 * P[o + 19]
                IB[i, r, 0] = b0 * R00 + b1 * R01 + b2 * R02
                IB[i, r, 1] = b0 * R10 + b1 * R11 + b2 * R12
                IB[i, r, 2] = b0 * R20 + b1 * R21 + b2 * R22
            s = m * (px * px + py * py + pz * pz) + 2.0 * (px * hrx + py * hry + pz * hrz)
            mpx, mpy, mpz = m * px + hrx, m * py + hry, m * pz + hrz
            pp = (px, py, pz)
            hh = (hrx, hry, hrz)
            mm = (mpx, mpy, mpz)
            for r in range(3):
                for c in range(3):
                    IB[i, r, c] += -mm[r] * pp[c] - pp[r] * hh[c]
                IB[i, r, r] += s


@njit(cache=True)
def _rnea_core(P, n, Z, OZ, H, MS, IB, qd, qdd, gx, gy, gz, tau, FN, FF):
    wx = wy = wz = 0.0
    vx = vy = vz = 0.0
    awx = awy = awz = 0.0
    avx, avy, avz = -gx, -gy, -gz
    for i in range(n):
        pr = P[_HDR + _STRIDE * i + 6] > 0.5
        (wx, wy, wz, vx, vy, vz,
         awx, awy, awz, avx, avy, avz) = _joint_motion(pr, Z[i, 0], Z[i, 1], Z[i, 2], OZ[i, 0], OZ[i, 1],
                                                       OZ[i, 2], qd[i], qdd[i], wx, wy, wz, vx, vy, vz,
                                                       awx, awy, awz, avx, avy, avz)
        m = MS[i]
        hx, hy, hz = H[i, 0], H[i, 1], H[i, 2]
        # I a
        nax = IB[i, 0, 0] * awx + IB[i, 0, 1] * awy + IB[i, 0, 2] * awz + (hy * avz - hz * avy)
        nay = IB[i, 1, 0] * awx + IB[i, 1, 1] * awy + IB[i, 1, 2] * awz + (hz * avx - hx * avz)
        naz = IB[i, 2, 0] * awx + IB[i, 2, 1] * awy + IB[i, 2, 2] * awz + (hx * avy - hy * avx)
        fax = m * avx - (hy * awz - hz * awy)
        fay = m * avy - (hz * awx - hx * awz)
        faz = m * avz - (hx * awy - hy * awx)
        # I v
        nvx = IB[i, 0, 0] * wx + IB[i, 0, 1] * wy + IB[i, 0, 2] * wz + (hy * vz - hz * vy)
        nvy = IB[i, 1, 0] * wx + IB[i, 1, 1] * wy + IB[i, 1, 2] * wz + (hz * vx - hx * vz)
        nvz = IB[i, 2, 0] * wx + IB[i, 2, 1] * wy + IB[i, 2, 2] * wz + (hx * vy - hy * vx)
        fvx = m * vx - (hy * wz - hz * wy)
        fvy = m * vy - (hz * wx - hx * wz)
        fvz = m * vz - (hx * wy - hy * wx)
        FN[i, 0] = nax + (wy * nvz - wz * nvy) + (vy * fvz - vz * fvy)
        FN[i, 1] = nay + (wz * nvx - wx * nvz) + (vz * fvx - vx * fvz)
        FN[i, 2] = naz + (wx * nvy - wy * nvx) + (vx * fvy - vy * fvx)
        FF[i, 0] = fax + (wy * fvz - wz * fvy)
        FF[i, 1] = fay + (wz * fvx - wx * fvz)
        FF[i, 2] = faz + (wx * fvy - wy * fvx)
    Nx = Ny = Nz = 0.0
    Fx = Fy = Fz = 0.0
    for i in range(n - 1, -1, -1):
        Nx += FN[i, 0]
        Ny += FN[i, 1]
        Nz += FN[i, 2]
        Fx += FF[i, 0]
        Fy += FF[i, 1]
        Fz += FF[i, 2]
        o = _HDR + _STRIDE * i
        t = Z[i, 0] * Fx + Z[i, 1] * Fy + Z[i, 2] * Fz
        if P[o + 6] <= 0.5:
            t = Z[i, 0] * Nx + Z[i, 1] * Ny + Z[i, 2] * Nz + OZ[i, 0] * Fx + OZ[i, 1] * Fy + OZ[i, 2] * Fz
        tau[i] = t + P[o + 20] * qdd[i]


@njit(cache=True)
def _crba_core(P, n, Z, OZ, H, MS, IB, M):
    mc = 0.0
    hx = hy = hz = 0.0
    I00 = I01 = I02 = I10 = I11 = I12 = I20 = I21 = I22 = 0.0
    for j in range(n - 1, -1, -1):
        mc += MS[j]
        hx += H[j, 0]
        hy += H[j, 1]
        hz += H[j, 2]
        I00 += IB[j, 0, 0]
        I01 += IB[j, 0, 1]
        I02 += IB[j, 0, 2]
        I10 += IB[j, 1, 0]
        I11 += IB[j, 1, 1]
        I12 += IB[j, 1, 2]
        I20 += IB[j, 2, 0]
        I21 += IB[j, 2, 1]
        I22 += IB[j, 2, 2]
        oj = _HDR + _STRIDE * j
        if P[oj + 6] > 0.5:
            wx = wy = wz = 0.0
            vx, vy, vz = Z[j, 0], Z[j, 1], Z[j, 2]
        else:
            wx, wy, wz = Z[j, 0], Z[j, 1], Z[j, 2]
            vx, vy, vz = OZ[j, 0], OZ[j, 1], OZ[j, 2]
        Fnx = I00 * wx + I01 * wy + I02 * wz + (hy * vz - hz * vy)
        Fny = I10 * wx + I11 * wy + I12 * wz + (hz * vx - hx * vz)
        Fnz = I20 * wx + I21 * wy + I22 * wz + (hx * vy - hy * vx)
        Ffx = mc * vx - (hy * wz - hz * wy)
        Ffy = mc * vy - (hz * wx - hx * wz)
        Ffz = mc * vz - (hx * wy - hy * wx)
        for k in range(j + 1):
            ok = _HDR + _STRIDE * k
            v = Z[k, 0] * Ffx + Z[k, 1] * Ffy + Z[k, 2] * Ffz
            if P[ok + 6] <= 0.5:
                v = (Z[k, 0] * Fnx + Z[k, 1] * Fny + Z[k, 2] * Fnz
                     + OZ[k, 0] * Ffx + OZ[k, 1] * Ffy + OZ[k, 2] * Ffz)
            M[j, k] = v
            M[k, j] = v
        M[j, j] += P[oj + 20]


@njit(cache=True, inline="always")
def _friction(vis, cou, qd, mode, eps):
    if mode == 0:
        return 0.0
    if mode == 1:
        s = 0.0
        if qd > 0:
            s = 1.0
        elif qd < 0:
            s = -1.0
        return vis * qd + cou * s
    return vis * qd + cou * np.tanh(qd / eps)


@njit(cache=True)
def _chol_solve(M, b, n):
    """Solve M x = b in place (b <- x) by Cholesky; returns False if M is not PD."""
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= M[j, k] * M[j, k]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        M[j, j] = d
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s -= M[i, k] * M[j, k]
            M[i, j] = s / d
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= M[i, k] * b[k]
        b[i] = s / M[i, i]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= M[k, i] * b[k]
        b[i] = s / M[i, i]
    return True


def work_size(n: int) -> int:
    """Length of the float64 workspace the physical kernels need for n links."""
    return 26 * n + n * n


@njit(cache=True, inline="always")
def _views(W, n):
    Z = W[0:3 * n].reshape((n, 3))
    OZ = W[3 * n:6 * n].reshape((n, 3))
    H = W[6 * n:9 * n].reshape((n, 3))
    FN = W[9 * n:12 * n].reshape((n, 3))
    FF = W[12 * n:15 * n].reshape((n, 3))
    MS = W[15 * n:16 * n]
    IB = W[16 * n:25 * n].reshape((n, 3, 3))
    zero = W[25 * n:26 * n]
    zero[:] = 0.0
    M = W[26 * n:26 * n + n * n].reshape((n, n))
    return Z, OZ, H, MS, IB, FN, FF, M, zero


@njit(cache=True)
def _phys_rnea(P, n, mdh, q, qd, qdd, fric, eps, W, out):
    Z, OZ, H, MS, IB, FN, FF, M, zero = _views(W, n)
    _bodies(P, n, mdh, q, Z, OZ, H, MS, IB, True)
    _rnea_core(P, n, Z, OZ, H, MS, IB, qd, qdd, P[12], P[13], P[14], out, FN, FF)
    for i in range(n):
        o = _HDR + _STRIDE * i
        out[i] += _friction(P[o + 21], P[o + 22], qd[i], fric, eps)


@njit(cache=True)
def _phys_fd(P, n, mdh, q, qd, tau, fric, eps, W, out):
    Z, OZ, H, MS, IB, FN, FF, M, zero = _views(W, n)
    _bodies(P, n, mdh, q, Z, OZ, H, MS, IB, True)
    _rnea_core(P, n, Z, OZ, H, MS, IB, qd, zero, P[12], P[13], P[14], out, FN, FF)
    _crba_core(P, n, Z, OZ, H, MS, IB, M)
    for i in range(n):
        o = _HDR + _STRIDE * i
        out[i] = tau[i] - out[i] - _friction(P[o + 21], P[o + 22], qd[i], fric, eps)
    return _chol_solve(M, out, n)


@njit(cache=True)
def _phys_mass(P, n, mdh, q, W, M):
    Z, OZ, H, MS, IB, FN, FF, _, zero = _views(W, n)
    _bodies(P, n, mdh, q, Z, OZ, H, MS, IB, True)
    _crba_core(P, n, Z, OZ, H, MS, IB, M)


@njit(cache=True)
def _phys_gravity(P, n, mdh, q, W, out):
    Z, OZ, H, MS, IB, FN, FF, M, zero = _views(W, n)
    _bodies(P, n, mdh, q, Z, OZ, H, MS, IB, False)
    gx, gy, gz = P[12], P[13], P[14]
    mc = 0.0
    hx = hy = hz = 0.0
    for i in range(n - 1, -1, -1):
        mc += MS[i]
        hx += H[i, 0]
        hy += H[i, 1]
        hz += H[i, 2]
        Fnx = -(hy * gz - hz * gy)
        Fny = -(hz * gx - hx * gz)
        Fnz = -(hx * gy - hy * gx)
        t = -mc * (Z[i, 0] * gx + Z[i, 1] * gy + Z[i, 2] * gz)
        if P[_HDR + _STRIDE * i + 6] <= 0.5:
            t = (Z[i, 0] * Fnx + Z[i, 1] * Fny + Z[i, 2] * Fnz
                 - mc * (OZ[i, 0] * gx + OZ[i, 1] * gy + OZ[i, 2] * gz))
        out[i] = t


# Batch kernels: a serial kernel over states [lo, hi) and a parallel driver
# that splits the batch into chunks.  P2 is (1, K) (shared parameters) or
# (B, K) (one row per state).
@njit(cache=True)
def _phys_rnea_range(P2, n, mdh, Q, QD, QDD, fric, eps, out, lo, hi):
    per = P2.shape[0] > 1
    W = np.empty(26 * n + n * n)
    for b in range(lo, hi):
        P = P2[b] if per else P2[0]
        _phys_rnea(P, n, mdh, Q[b], QD[b], QDD[b], fric, eps, W, out[b])


@njit(cache=True)
def _phys_fd_range(P2, n, mdh, Q, QD, TAU, fric, eps, out, ok, lo, hi):
    per = P2.shape[0] > 1
    W = np.empty(26 * n + n * n)
    for b in range(lo, hi):
        P = P2[b] if per else P2[0]
        ok[b] = _phys_fd(P, n, mdh, Q[b], QD[b], TAU[b], fric, eps, W, out[b])


@njit(cache=True)
def _phys_mass_range(P2, n, mdh, Q, out, lo, hi):
    per = P2.shape[0] > 1
    W = np.empty(26 * n + n * n)
    for b in range(lo, hi):
        P = P2[b] if per else P2[0]
        _phys_mass(P, n, mdh, Q[b], W, out[b])


@njit(cache=True)
def _phys_gravity_range(P2, n, mdh, Q, out, lo, hi):
    per = P2.shape[0] > 1
    W = np.empty(26 * n + n * n)
    for b in range(lo, hi):
        P = P2[b] if per else P2[0]
        _phys_gravity(P, n, mdh, Q[b], W, out[b])


@njit(cache=True, parallel=True)
def _phys_rnea_par(P2, n, mdh, Q, QD, QDD, fric, eps, out, nch):
    B = Q.shape[0]
    for c in prange(nch):
        _phys_rnea_range(P2, n, mdh, Q, QD, QDD, fric, eps, out, c * B // nch, (c + 1) * B // nch)


@njit(cache=True, parallel=True)
def _phys_fd_par(P2, n, mdh, Q, QD, TAU, fric, eps, out, ok, nch):
    B = Q.shape[0]
    for c in prange(nch):
        _phys_fd_range(P2, n, mdh, Q, QD, TAU, fric, eps, out, ok, c * B // nch, (c + 1) * B // nch)


@njit(cache=True, parallel=True)
def _phys_mass_par(P2, n, mdh, Q, out, nch):
    B = Q.shape[0]
    for c in prange(nch):
        _phys_mass_range(P2, n, mdh, Q, out, c * B // nch, (c + 1) * B // nch)


@njit(cache=True, parallel=True)
def _phys_gravity_par(P2, n, mdh, Q, out, nch):
    B = Q.shape[0]
    for c in prange(nch):
        _phys_gravity_range(P2, n, mdh, Q, out, c * B // nch, (c + 1) * B // nch)


# ---------------------------------------------------------------------------
# Closed form liu2link
# ---------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _liu_mcg(L, q, qd):
    p1, p2, p3, p4, p5, g = L[0], L[1], L[2], L[3], L[4], L[5]
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    c12 = np.cos(q[0] + q[1])
    M00 = p1 + p2 + 2 * p3 * c2 + L[6]
    M01 = p2 + p3 * c2
    M11 = p2 + L[9]
    h0 = -p3 * qd[1] * s2 * qd[0] - p3 * (qd[0] + qd[1]) * s2 * qd[1]
    h1 = p3 * qd[0] * s2 * qd[0]
    g0 = p4 * g * np.cos(q[0]) + p5 * g * c12
    g1 = p5 * g * c12
    return M00, M01, M11, h0 + g0, h1 + g1


@njit(cache=True)
def _liu_rnea(L, q, qd, qdd, fric, eps, out):
    M00, M01, M11, b0, b1 = _liu_mcg(L, q, qd)
    out[0] = M00 * qdd[0] + M01 * qdd[1] + b0 + _friction(L[7], L[8], qd[0], fric, eps)
    out[1] = M01 * qdd[0] + M11 * qdd[1] + b1 + _friction(L[10], L[11], qd[1], fric, eps)


@njit(cache=True)
def _liu_fd(L, q, qd, tau, fric, eps, out):
    M00, M01, M11, b0, b1 = _liu_mcg(L, q, qd)
    r0 = tau[0] - b0 - _friction(L[7], L[8], qd[0], fric, eps)
    r1 = tau[1] - b1 - _friction(L[10], L[11], qd[1], fric, eps)
    det = M00 * M11 - M01 * M01
    if not det > 0.0:
        return False
    out[0] = (M11 * r0 - M01 * r1) / det
    out[1] = (M00 * r1 - M01 * r0) / det
    return True


@njit(cache=True)
def _liu_rnea_range(L2, Q, QD, QDD, fric, eps, out, lo, hi):
    per = L2.shape[0] > 1
    for b in range(lo, hi):
        L = L2[b] if per else L2[0]
        _liu_rnea(L, Q[b], QD[b], QDD[b], fric, eps, out[b])


@njit(cache=True)
def _liu_fd_range(L2, Q, QD, TAU, fric, eps, out, ok, lo, hi):
    per = L2.shape[0] > 1
    for b in range(lo, hi):
        L = L2[b] if per else L2[0]
        ok[b] = _liu_fd(L, Q[b], QD[b], TAU[b], fric, eps, out[b])


@njit(cache=True, parallel=True)
def _liu_rnea_par(L2, Q, QD, QDD, fric, eps, out, nch):
    B = Q.shape[0]
    for c in prange(nch):
        _liu_rnea_range(L2, Q, QD, QDD, fric, eps, out, c * B // nch, (c + 1) * B // nch)


@njit(cache=True, parallel=True)
def _liu_fd_par(L2, Q, QD, TAU, fric, eps, out, ok, nch):
    B = Q.shape[0]
    for c in prange(nch):
        _liu_fd_range(L2, Q, QD, TAU, fric, eps, out, ok, c * B // nch, (c + 1) * B // nch)


#: Batches at least this large run the parallel (prange) drivers when Numba has
#: at least ``PARALLEL_MIN_THREADS`` threads; otherwise kernels run serially
#: (thread start-up costs tens of microseconds, and on a 2-core shared machine
#: the parallel driver measured slower than the serial loop).
PARALLEL_MIN = 4096
PARALLEL_MIN_THREADS = 4


def _default_parallel(B: int) -> bool:
    if B < PARALLEL_MIN:
        return False
    import numba
    return numba.get_num_threads() >= PARALLEL_MIN_THREADS


def batch_call(what: str, kind: int, P2, n: int, mdh: int, arrays, fric: int = 0, eps: float = 1.0,
               parallel: bool | None = None):
    """Run a batch kernel over contiguous (B, n) float64 arrays.

    Parameters
    ----------
    what : {"rnea", "fd", "mass", "gravity"}
    kind, P2 : from :func:`pack_params`
    arrays : tuple of (B, n) arrays   (q,) or (q, qd, qdd / tau)
    parallel : bool, optional
        Default: parallel when ``B >= PARALLEL_MIN`` and Numba has at least
        ``PARALLEL_MIN_THREADS`` threads.

    Returns
    -------
    out : (B, n) or (B, n, n) ndarray
    ok : (B,) bool ndarray or None   False where the mass matrix was not PD (fd only)
    """
    B = arrays[0].shape[0]
    par = _default_parallel(B) if parallel is None else bool(parallel)
    nch = min(B, 64)
    ok = None
    if what == "mass":
        out = np.empty((B, n, n))
    else:
        out = np.empty((B, n))
    if what == "fd":
        ok = np.ones(B, dtype=np.bool_)
    if kind == _KIND_LIU:
        if what == "rnea":
            _liu_rnea_par(P2, *arrays, fric, eps, out, nch) if par else \
                _liu_rnea_range(P2, *arrays, fric, eps, out, 0, B)
        elif what == "fd":
            _liu_fd_par(P2, *arrays, fric, eps, out, ok, nch) if par else \
                _liu_fd_range(P2, *arrays, fric, eps, out, ok, 0, B)
        else:
            raise InputError(f"no Numba kernel for {what} of a closed form", path="backend")
    elif what == "rnea":
        _phys_rnea_par(P2, n, mdh, *arrays, fric, eps, out, nch) if par else \
            _phys_rnea_range(P2, n, mdh, *arrays, fric, eps, out, 0, B)
    elif what == "fd":
        _phys_fd_par(P2, n, mdh, *arrays, fric, eps, out, ok, nch) if par else \
            _phys_fd_range(P2, n, mdh, *arrays, fric, eps, out, ok, 0, B)
    elif what == "mass":
        _phys_mass_par(P2, n, mdh, arrays[0], out, nch) if par else \
            _phys_mass_range(P2, n, mdh, arrays[0], out, 0, B)
    elif what == "gravity":
        _phys_gravity_par(P2, n, mdh, arrays[0], out, nch) if par else \
            _phys_gravity_range(P2, n, mdh, arrays[0], out, 0, B)
    else:
        raise InputError(f"unknown kernel {what!r}", path="what")
    return out, ok


# ---------------------------------------------------------------------------
# Python side
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class NumbaDynamics:
    """A robot packed for the Numba kernels (unbatched inertials).

    Attributes
    ----------
    name : str
    n : int
    kind : int         0 = link inertias, 1 = closed form liu2link
    mdh : int          1 for modified DH
    params : (K,) float64  flat parameters (layout in the module docstring)
    """

    name: str
    n: int
    kind: int
    mdh: int
    params: np.ndarray

    def fd_function(self, friction: bool = False, smooth_eps: float | None = None):
        """A bound single-state forward dynamics ``fd(q, qd, tau) -> qdd (n,)``.

        The fastest entry point for a B = 1 simulator: no argument checking
        (q, qd, tau must be contiguous float64 arrays of shape (n,)).  Each
        returned function owns a scratch buffer, so use one per thread.
        """
        P, n, mdh = self.params, self.n, self.mdh
        fr, eps = _fric_mode(friction, smooth_eps)
        name = self.name
        if self.kind == _KIND_LIU:
            def fd(q, qd, tau):
                out = np.empty(2)
                if not _liu_fd(P, q, qd, tau, fr, eps, out):
                    _singular(name, q)
                return out
        else:
            W = np.empty(work_size(n))

            def fd(q, qd, tau):
                out = np.empty(n)
                if not _phys_fd(P, n, mdh, q, qd, tau, fr, eps, W, out):
                    _singular(name, q)
                return out
        return fd


def _singular(name, q):
    from armtrack.errors import NumericalError
    raise NumericalError(f"mass matrix of {name} is not positive definite at q = {np.asarray(q)}")


def _fric_mode(friction, smooth_eps):
    if friction is False:
        return 0, 1.0
    if not friction:
        return 0, 1.0
    if smooth_eps is None:
        return 1, 1.0
    if not smooth_eps > 0:
        raise InputError(f"expected smooth_eps > 0, got {smooth_eps}", path="smooth_eps")
    return 2, float(smooth_eps)


def pack_params(robot, inertials, batch: tuple = (), N: int = 1):
    """Flat kernel parameters for ``robot`` with (possibly batched) ``inertials``.

    Parameters
    ----------
    batch, N : tuple, int
        The broadcast batch shape of the call and its size; used only when
        ``inertials`` is batched.

    Returns
    -------
    kind : int
        0 = link inertias, 1 = closed form liu2link.
    P2 : (Bp, K) float64
        ``Bp = 1`` for unbatched inertials (shared), else ``N`` rows, one per state.
    """
    n = robot.n
    batched = inertials.batch_shape != ()
    Bp = N if batched else 1

    def col(a, tail=()):
        a = np.asarray(a, dtype=float)
        if batched:
            return np.broadcast_to(a, batch + (n,) + tail).reshape((N, n) + tail)
        return a[None]

    if robot.closed_form is not None:
        cf = robot.closed_form
        if cf.kind != "liu2link":
            raise InputError(f"no Numba kernel for closed form {cf.kind!r}", path="closed_form")
        s = np.asarray(inertials.closed_form_scale, dtype=float)
        if np.any(np.isnan(s)):
            raise InputError("a closed-form model cannot take different scale factors per link",
                             path="inertials.closed_form_scale")
        pr = cf.params
        l1, l2 = pr["l1"], pr["l2"]
        Lv = np.array([l1 * l1, l2 * l2, l1 * l2, l1, l2])
        pl = np.asarray(inertials.payload_mass, dtype=float)
        if batched:
            s = np.broadcast_to(s, batch).reshape(N)
            pl = np.broadcast_to(pl, batch).reshape(N)
        else:
            s, pl = s.reshape(1), pl.reshape(1)
        L2 = np.empty((Bp, 12))
        L2[:, 0:5] = s[:, None] * (np.asarray(pr["P"])[None] + pl[:, None] * Lv[None])
        L2[:, 5] = pr["g"]
        mot, vis, cou = col(inertials.motor), col(inertials.viscous), col(inertials.coulomb)
        for i in range(2):
            L2[:, 6 + 3 * i] = mot[:, i]
            L2[:, 7 + 3 * i] = vis[:, i]
            L2[:, 8 + 3 * i] = cou[:, i]
        return _KIND_LIU, L2
    P2 = np.empty((Bp, _HDR + _STRIDE * n))
    P2[:, 0:9] = robot.base[:3, :3].reshape(-1)
    P2[:, 9:12] = robot.base[:3, 3]
    P2[:, 12:15] = robot.gravity
    m, h, I = col(inertials.mass), col(inertials.h, (3,)), col(inertials.I_o, (3, 3))
    mot, vis, cou = col(inertials.motor), col(inertials.viscous), col(inertials.coulomb)
    for i, ln in enumerate(robot.links):
        o = _HDR + _STRIDE * i
        P2[:, o:o + 7] = [ln.a, np.cos(ln.alpha), np.sin(ln.alpha), ln.d, ln.theta, ln.offset,
                          float(ln.is_prismatic)]
        P2[:, o + 7] = m[:, i]
        P2[:, o + 8:o + 11] = h[:, i]
        P2[:, o + 11:o + 20] = I[:, i].reshape(Bp, 9)
        P2[:, o + 20] = mot[:, i]
        P2[:, o + 21] = vis[:, i]
        P2[:, o + 22] = cou[:, i]
    return _KIND_PHYS, P2


def pack(robot, inertials) -> NumbaDynamics:
    """Flatten ``robot`` and unbatched ``inertials`` for the single-state kernels.

    Parameters
    ----------
    robot : Robot
    inertials : Inertials
        Must be unbatched (``batch_shape == ()``); batched inertials go through
        :func:`armtrack.robot.dynamics.rnea` and friends (``backend="numba"``).
    """
    if inertials.batch_shape != ():
        raise InputError(f"the single-state kernels take unbatched inertials, got batch shape "
                         f"{inertials.batch_shape}", path="inertials")
    kind, P2 = pack_params(robot, inertials)
    return NumbaDynamics(robot.name, robot.n, kind, int(robot.convention == "mdh"),
                         np.ascontiguousarray(P2[0]))


def _vec(nd, a, name):
    if type(a) is np.ndarray and a.dtype == np.float64 and a.shape == (nd.n,) and a.flags.c_contiguous:
        return a
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.shape != (nd.n,):
        raise InputError(f"expected {name} of shape ({nd.n},), got {a.shape}", path=name)
    return a


def _mat(nd, a, name, B=None):
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != nd.n or (B is not None and a.shape[0] != B):
        raise InputError(f"expected {name} of shape (B, {nd.n}), got {a.shape}", path=name)
    return a


def rnea_nb(nd: NumbaDynamics, q, qd, qdd, friction: bool = False,
            smooth_eps: float | None = None) -> np.ndarray:
    """Inverse dynamics at one state: q, qd, qdd (n,) -> tau (n,)."""
    q, qd, qdd = _vec(nd, q, "q"), _vec(nd, qd, "qd"), _vec(nd, qdd, "qdd")
    fr, eps = _fric_mode(friction, smooth_eps)
    out = np.empty(nd.n)
    if nd.kind == _KIND_LIU:
        _liu_rnea(nd.params, q, qd, qdd, fr, eps, out)
    else:
        _phys_rnea(nd.params, nd.n, nd.mdh, q, qd, qdd, fr, eps, np.empty(work_size(nd.n)), out)
    return out


def forward_dynamics_nb(nd: NumbaDynamics, q, qd, tau, friction: bool = False,
                        smooth_eps: float | None = None) -> np.ndarray:
    """Forward dynamics at one state: q, qd, tau (n,) -> qdd (n,) (Cholesky solve)."""
    q, qd, tau = _vec(nd, q, "q"), _vec(nd, qd, "qd"), _vec(nd, tau, "tau")
    fr, eps = _fric_mode(friction, smooth_eps)
    out = np.empty(nd.n)
    if nd.kind == _KIND_LIU:
        ok = _liu_fd(nd.params, q, qd, tau, fr, eps, out)
    else:
        ok = _phys_fd(nd.params, nd.n, nd.mdh, q, qd, tau, fr, eps, np.empty(work_size(nd.n)), out)
    if not ok:
        _singular(nd.name, q)
    return out


def mass_matrix_nb(nd: NumbaDynamics, q) -> np.ndarray:
    """Mass matrix at one state: q (n,) -> (n, n)."""
    q = _vec(nd, q, "q")
    if nd.kind == _KIND_LIU:
        M00, M01, M11, _, _ = _liu_mcg(nd.params, q, np.zeros(2))
        return np.array([[M00, M01], [M01, M11]])
    M = np.empty((nd.n, nd.n))
    _phys_mass(nd.params, nd.n, nd.mdh, q, np.empty(work_size(nd.n)), M)
    return M


def gravity_torque_nb(nd: NumbaDynamics, q) -> np.ndarray:
    """Gravity torque at one state: q (n,) -> (n,)."""
    q = _vec(nd, q, "q")
    if nd.kind == _KIND_LIU:
        _, _, _, g0, g1 = _liu_mcg(nd.params, q, np.zeros(2))
        return np.array([g0, g1])
    out = np.empty(nd.n)
    _phys_gravity(nd.params, nd.n, nd.mdh, q, np.empty(work_size(nd.n)), out)
    return out


def rnea_batch_nb(nd: NumbaDynamics, q, qd, qdd, friction: bool = False,
                  smooth_eps: float | None = None, parallel: bool | None = None) -> np.ndarray:
    """Inverse dynamics over a batch (loop inside Numba): (B, n) -> (B, n)."""
    q = _mat(nd, q, "q")
    qd, qdd = _mat(nd, qd, "qd", q.shape[0]), _mat(nd, qdd, "qdd", q.shape[0])
    fr, eps = _fric_mode(friction, smooth_eps)
    return batch_call("rnea", nd.kind, nd.params[None], nd.n, nd.mdh, (q, qd, qdd), fr, eps, parallel)[0]


def forward_dynamics_batch_nb(nd: NumbaDynamics, q, qd, tau, friction: bool = False,
                              smooth_eps: float | None = None, parallel: bool | None = None) -> np.ndarray:
    """Forward dynamics over a batch (loop inside Numba): (B, n) -> (B, n)."""
    q = _mat(nd, q, "q")
    qd, tau = _mat(nd, qd, "qd", q.shape[0]), _mat(nd, tau, "tau", q.shape[0])
    fr, eps = _fric_mode(friction, smooth_eps)
    out, ok = batch_call("fd", nd.kind, nd.params[None], nd.n, nd.mdh, (q, qd, tau), fr, eps, parallel)
    if not np.all(ok):
        _singular(nd.name, q[int(np.argmin(ok))])
    return out
