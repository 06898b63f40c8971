"""The dynamic regressor of DH / MDH serial chains: ``tau = Y(q, qd, qdd) @ pi``.

The joint torques of a rigid serial chain are linear in its inertial and
friction parameters.  This module builds the matrix ``Y`` of that linear map,
batched over states, with a NumPy reference path and a Numba kernel that
agree to round-off (tests hold them to 1e-10 relative).

Parameter vector
----------------
``pi`` has 13 entries per link, link-major (``pi[13 i : 13 i + 13]`` is link
``i + 1``)::

    0  m       mass (kg)
    1  m cx    first moment m c, c the COM in the link frame (kg m)
    2  m cy
    3  m cz
    4  Ixx     entries of the inertia tensor about the link-frame ORIGIN, in
    5  Ixy     link-frame axes (kg m^2): the tensor entries I_o[0, 0], I_o[0, 1],
    6  Ixz     I_o[0, 2], I_o[1, 1], I_o[1, 2], I_o[2, 2], so ``Ixy`` is the
    7  Iyy     tensor entry (minus the product of inertia int x y dm);
    8  Iyz     I_o = I_com + m (|c|^2 1 - c c^T), as in
    9  Izz     :attr:`armtrack.robot.dynamics.Inertials.I_o`
    10 Ia      motor (rotor) inertia reflected to the joint: tau_i += Ia_i qdd_i
    11 fv      viscous friction: tau_i += fv_i qd_i
    12 fc      Coulomb friction: tau_i += fc_i sign(qd_i)

The link frame is the one of :mod:`armtrack.robot.model`: frame ``i`` at the
distal joint for standard DH, at the proximal joint for modified DH.
``sign(0) = 0`` (NumPy's ``sign``, as in
:func:`armtrack.robot.dynamics.friction_torque`); with ``smooth_eps`` the
Coulomb column is ``tanh(qd / smooth_eps)`` instead.

Formulation
-----------
For every link ``i`` the kinematic pass gives, in link-frame axes, the angular
velocity ``w``, angular acceleration ``dw`` and the classical acceleration
``a`` of the frame origin minus gravity.  The Newton-Euler wrench the link
needs, about its frame origin, is linear in ``phi_i = pi[13 i : 13 i + 10]``::

    f = m a + (dw x + w x w x) h                      = A_f(w, dw, a) phi_i
    n = I_o dw + w x (I_o w) + h x a                  = A_n(w, dw, a) phi_i

and joint ``j <= i`` carries its projection on the joint's motion axis: with
``z_j``, ``o_j`` the world axis and a point on it, ``R_i``, ``p_i`` the link
frame's world rotation and origin,

* revolute ``j``:  ``Y[j, block i] = (R_i^T z_j) . A_n + (R_i^T ((o_j - p_i) x z_j)) . A_f``
* prismatic ``j``: ``Y[j, block i] = (R_i^T z_j) . A_f``.

Motor inertia and friction add ``qdd_j``, ``qd_j`` and ``sign(qd_j)`` to the
diagonal blocks.  So ``Y @ pi_of(robot)`` equals
``dynamics.rnea(robot, q, qd, qdd, friction=True)``.

Backends: ``regressor(..., backend="auto" | "numpy" | "numba")``.  "auto" runs
the Numba kernel (a loop over the batch in compiled code; ``prange`` over
chunks of the batch for batches of at least
``_dynamics_numba.PARALLEL_MIN`` states when Numba has at least
``PARALLEL_MIN_THREADS`` threads); "numpy" is the vectorised reference (the
only Python loops are over the links).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from armtrack.errors import InputError
from armtrack.robot._dynamics_numba import _dh_frame, _joint_motion
from armtrack.robot.dynamics import Inertials, inertials_of
from armtrack.robot.kinematics import _chain
from armtrack.robot.model import Robot

__all__ = ["N_PER_LINK", "PARAM_NAMES", "parameter_names", "regressor", "pi_of",
           "inertials_from_pi", "inertial_columns"]

#: Parameters per link in ``pi``.
N_PER_LINK = 13
#: Short names of the 13 per-link parameters, in order (link number appended by :func:`parameter_names`).
PARAM_NAMES = ("m", "mx", "my", "mz", "xx", "xy", "xz", "yy", "yz", "zz", "ia", "fv", "fc")
_BACKENDS = ("auto", "numpy", "numba")


def parameter_names(n: int) -> list[str]:
    """Names of the ``13 n`` entries of ``pi``: ``["m1", "mx1", ..., "fc1", "m2", ...]``."""
    return [f"{p}{i + 1}" for i in range(n) for p in PARAM_NAMES]


def inertial_columns(n: int) -> np.ndarray:
    """(10 n,) int: the indices of the rigid-body (inertial) parameters in ``pi``.

    The remaining ``3 n`` are motor inertia, viscous and Coulomb friction.
    """
    return (np.arange(n)[:, None] * N_PER_LINK + np.arange(10)[None]).reshape(-1)


# ---------------------------------------------------------------------------
# Parameter vectors
# ---------------------------------------------------------------------------
def pi_of(robot: Robot, inertials: Inertials | None = None) -> np.ndarray:
    """The parameter vector ``pi`` of a robot (ordering in the module docstring).

    Parameters
    ----------
    robot : Robot
        A physical model (``closed_form`` unset).
    inertials : Inertials, optional
        Defaults to ``inertials_of(robot)``; may be batched.

    Returns
    -------
    (..., 13 n) ndarray
        ``...`` the inertials' batch shape.  Units: kg, kg m, kg m^2, kg m^2
        (or kg for a prismatic joint), N m s/rad, N m.
    """
    _check_physical(robot)
    inr = inertials_of(robot) if inertials is None else inertials
    if not isinstance(inr, Inertials):
        raise InputError(f"expected Inertials, got {type(inr).__name__}", path="inertials")
    n = robot.n
    if inr.n != n:
        raise InputError(f"expected inertials for {n} links, got {inr.n}", path="inertials")
    bs = inr.batch_shape

    def b(a, tail):
        return np.broadcast_to(a, bs + (n,) + tail)

    I = b(inr.I_o, (3, 3))
    cols = [b(inr.mass, ())[..., None], b(inr.h, (3,)),
            I[..., 0, 0:3], I[..., 1, 1:3], I[..., 2, 2:3],
            b(inr.motor, ())[..., None], b(inr.viscous, ())[..., None], b(inr.coulomb, ())[..., None]]
    return np.concatenate(cols, axis=-1).reshape(bs + (N_PER_LINK * n,))


def inertials_from_pi(pi, tool=None) -> Inertials:
    """The :class:`~armtrack.robot.dynamics.Inertials` of a parameter vector (inverse of :func:`pi_of`).

    Parameters
    ----------
    pi : (..., 13 n) array_like
    tool : (4, 4) array_like, optional
        Link-n frame <- tool frame (used only to place payloads), default identity.

    Returns
    -------
    Inertials
        Raises :class:`~armtrack.errors.ModelError` (from ``Inertials``) when
        a mass, motor inertia or friction coefficient is negative, as an
        unconstrained estimate may be.  The inertia tensor is not checked for
        physical consistency here.
    """
    pi = np.asarray(pi, dtype=float)
    if pi.ndim == 0 or pi.shape[-1] % N_PER_LINK or pi.shape[-1] == 0:
        raise InputError(f"expected pi of shape (..., 13 n), got {pi.shape}", path="pi")
    n = pi.shape[-1] // N_PER_LINK
    P = pi.reshape(pi.shape[:-1] + (n, N_PER_LINK))
    xx, xy, xz, yy, yz, zz = (P[..., k] for k in range(4, 10))
    I = np.stack([np.stack([xx, xy, xz], -1), np.stack([xy, yy, yz], -1),
                  np.stack([xz, yz, zz], -1)], -2)
    kw = {} if tool is None else {"tool": np.asarray(tool, dtype=float)}
    return Inertials(mass=P[..., 0], h=P[..., 1:4], I_o=I, motor=P[..., 10], viscous=P[..., 11],
                     coulomb=P[..., 12], **kw)


def _check_physical(robot: Robot):
    if not isinstance(robot, Robot):
        raise InputError(f"expected a Robot, got {type(robot).__name__}", path="robot")
    if robot.closed_form is not None:
        raise InputError(f"{robot.name} has closed-form dynamics ({robot.closed_form.kind}); the "
                         "regressor needs link inertias", path="closed_form")


# ---------------------------------------------------------------------------
# NumPy reference
# ---------------------------------------------------------------------------
def _cross(a, b):
    """Cross product along the last axis of (..., 3) arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def _link_A(w, dw, a):
    """Newton-Euler wrench map of one link: (N, 3) x 3 -> (N, 6, 10), rows [n; f], about the frame origin."""
    N = w.shape[0]
    A = np.zeros((N, 6, 10))
    wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
    dx, dy, dz = dw[:, 0], dw[:, 1], dw[:, 2]
    ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
    # f = m a + (dw x + w x w x) h;  w x w x = w w^T - |w|^2 1
    A[:, 3:, 0] = a
    ww = wx * wx + wy * wy + wz * wz
    A[:, 3, 1] = wx * wx - ww
    A[:, 3, 2] = wx * wy - dz
    A[:, 3, 3] = wx * wz + dy
    A[:, 4, 1] = wy * wx + dz
    A[:, 4, 2] = wy * wy - ww
    A[:, 4, 3] = wy * wz - dx
    A[:, 5, 1] = wz * wx - dy
    A[:, 5, 2] = wz * wy + dx
    A[:, 5, 3] = wz * wz - ww
    # n = h x a = -a x h
    A[:, 0, 2] = az
    A[:, 0, 3] = -ay
    A[:, 1, 1] = -az
    A[:, 1, 3] = ax
    A[:, 2, 1] = ay
    A[:, 2, 2] = -ax
    # n += I dw + w x (I w), I w = L(w) [xx, xy, xz, yy, yz, zz]
    #   L(w) = [[wx, wy, wz, 0, 0, 0], [0, wx, 0, wy, wz, 0], [0, 0, wx, 0, wy, wz]]
    # w x (L(w) phi): rows  (wy L2 - wz L1), (wz L0 - wx L2), (wx L1 - wy L0)
    z = np.zeros(N)
    L0 = (wx, wy, wz, z, z, z)
    L1 = (z, wx, z, wy, wz, z)
    L2 = (z, z, wx, z, wy, wz)
    D0 = (dx, dy, dz, z, z, z)
    D1 = (z, dx, z, dy, dz, z)
    D2 = (z, z, dx, z, dy, dz)
    for k in range(6):
        A[:, 0, 4 + k] = D0[k] + wy * L2[k] - wz * L1[k]
        A[:, 1, 4 + k] = D1[k] + wz * L0[k] - wx * L2[k]
        A[:, 2, 4 + k] = D2[k] + wx * L1[k] - wy * L0[k]
    return A


def _regressor_numpy(robot: Robot, q2, qd2, qdd2, fric: int, eps: float) -> np.ndarray:
    """(N, n) x 3 -> (N, n, 13 n) by the link-frame Newton-Euler maps (the reference path)."""
    N, n = q2.shape
    Rs, ps, zs, os_ = _chain(robot, q2)
    Rs = [R.transpose(2, 0, 1) for R in Rs]                 # (N, 3, 3)
    ps = [p.T for p in ps]                                  # (N, 3)
    zs = [z.T for z in zs]
    os_ = [o.T for o in os_]
    pr = robot.prismatic
    Y = np.zeros((N, n, N_PER_LINK * n))
    w = np.zeros((N, 3))
    v = np.zeros((N, 3))                                    # velocity of the point at the world origin
    dw = np.zeros((N, 3))
    dv = np.broadcast_to(-robot.gravity, (N, 3))            # spatial acceleration, gravity as -g
    for i in range(n):
        z = zs[i]
        qdi, qddi = qd2[:, i:i + 1], qdd2[:, i:i + 1]
        if pr[i]:
            Svq = z * qdi
            dv = dv + z * qddi + _cross(w, Svq)
            v = v + Svq
        else:
            Sv = _cross(os_[i], z)
            Swq, Svq = z * qdi, Sv * qdi
            dw = dw + z * qddi + _cross(w, Swq)
            dv = dv + Sv * qddi + _cross(w, Svq) + _cross(v, Swq)
            w = w + Swq
            v = v + Svq
        R, p = Rs[i + 1], ps[i + 1]
        vp = v + _cross(w, p)                               # velocity of the frame origin
        ap = dv + _cross(dw, p) + _cross(w, vp)             # its classical acceleration minus g
        RT = R.transpose(0, 2, 1)
        A = _link_A(np.einsum("nij,nj->ni", RT, w), np.einsum("nij,nj->ni", RT, dw),
                    np.einsum("nij,nj->ni", RT, ap))
        # Motion axes of joints 0..i, in link-i axes, as (N, i+1, 6) rows [u; vv].
        U = np.zeros((N, i + 1, 6))
        for j in range(i + 1):
            if pr[j]:
                U[:, j, 3:] = np.einsum("nij,nj->ni", RT, zs[j])
            else:
                U[:, j, :3] = np.einsum("nij,nj->ni", RT, zs[j])
                U[:, j, 3:] = np.einsum("nij,nj->ni", RT, _cross(os_[j] - p, zs[j]))
        Y[:, :i + 1, N_PER_LINK * i:N_PER_LINK * i + 10] = U @ A
    idx = np.arange(n)
    base = N_PER_LINK * idx
    Y[:, idx, base + 10] = qdd2
    if fric:
        Y[:, idx, base + 11] = qd2
        Y[:, idx, base + 12] = np.sign(qd2) if fric == 1 else np.tanh(qd2 / eps)
    return Y


# ---------------------------------------------------------------------------
# Numba kernel
# ---------------------------------------------------------------------------
_HDR = 15
_STRIDE = 7


def pack_geometry(robot: Robot) -> np.ndarray:
    """Flat float64 geometry for the regressor kernel.

    Layout: ``[0:9]`` base rotation (row-major), ``[9:12]`` base origin,
    ``[12:15]`` gravity, then 7 numbers per link from ``15 + 7 k``:
    ``a, cos(alpha), sin(alpha), d, theta, offset, prismatic (0/1)``.
    """
    G = np.empty(_HDR + _STRIDE * robot.n)
    G[0:9] = robot.base[:3, :3].reshape(-1)
    G[9:12] = robot.base[:3, 3]
    G[12:15] = robot.gravity
    for i, ln in enumerate(robot.links):
        o = _HDR + _STRIDE * i
        G[o:o + 7] = [ln.a, np.cos(ln.alpha), np.sin(ln.alpha), ln.d, ln.theta, ln.offset,
                      float(ln.is_prismatic)]
    return G


@njit(cache=True)
def _reg_one(G, n, mdh, q, qd, qdd, fric, eps, RS, PS, ZS, OS, A, out):
    """Regressor at one state into ``out`` (n, 13 n); RS (n, 3, 3), PS/ZS/OS (n, 3), A (6, 10) scratch."""
    # --- frames: R_i, p_i (world), joint axes z_i through o_i
    R00, R01, R02 = G[0], G[1], G[2]
    R10, R11, R12 = G[3], G[4], G[5]
    R20, R21, R22 = G[6], G[7], G[8]
    px, py, pz = G[9], G[10], G[11]
    for i in range(n):
        o = _HDR + _STRIDE * i
        (R00, R01, R02, R10, R11, R12, R20, R21, R22, px, py, pz,
         zx, zy, zz, ox, oy, oz) = _dh_frame(mdh, G[o + 6] > 0.5, q[i], G[o], G[o + 1], G[o + 2], G[o + 3],
                                             G[o + 4], G[o + 5], R00, R01, R02, R10, R11, R12,
                                             R20, R21, R22, px, py, pz)
        ZS[i, 0], ZS[i, 1], ZS[i, 2] = zx, zy, zz
        OS[i, 0], OS[i, 1], OS[i, 2] = ox, oy, oz
        RS[i, 0, 0], RS[i, 0, 1], RS[i, 0, 2] = R00, R01, R02
        RS[i, 1, 0], RS[i, 1, 1], RS[i, 1, 2] = R10, R11, R12
        RS[i, 2, 0], RS[i, 2, 1], RS[i, 2, 2] = R20, R21, R22
        PS[i, 0], PS[i, 1], PS[i, 2] = px, py, pz
    # --- velocities and accelerations (world, spatial about the world origin), then the maps
    for r in range(n):
        for c in range(N_PER_LINK * n):
            out[r, c] = 0.0
    wx = wy = wz = 0.0
    vx = vy = vz = 0.0
    awx = awy = awz = 0.0
    avx, avy, avz = -G[12], -G[13], -G[14]
    for i in range(n):
        pr = G[_HDR + _STRIDE * i + 6] > 0.5
        zx, zy, zz = ZS[i, 0], ZS[i, 1], ZS[i, 2]
        ox, oy, oz = OS[i, 0], OS[i, 1], OS[i, 2]
        sx = oy * zz - oz * zy          # o x z (used for a revolute joint only)
        sy = oz * zx - ox * zz
        sz = ox * zy - oy * zx
        (wx, wy, wz, vx, vy, vz,
         awx, awy, awz, avx, avy, avz) = _joint_motion(pr, zx, zy, zz, sx, sy, sz, qd[i], qdd[i],
                                                       wx, wy, wz, vx, vy, vz, awx, awy, awz, avx, avy, avz)
        px, py, pz = PS[i, 0], PS[i, 1], PS[i, 2]
        # velocity of the frame origin, and its classical acceleration (minus g)
        vpx = vx + (wy * pz - wz * py)
        vpy = vy + (wz * px - wx * pz)
        vpz = vz + (wx * py - wy * px)
        apx = avx + (awy * pz - awz * py) + (wy * vpz - wz * vpy)
        apy = avy + (awz * px - awx * pz) + (wz * vpx - wx * vpz)
        apz = avz + (awx * py - awy * px) + (wx * vpy - wy * vpx)
        # to link axes: x_l = R^T x
        lwx = RS[i, 0, 0] * wx + RS[i, 1, 0] * wy + RS[i, 2, 0] * wz
        lwy = RS[i, 0, 1] * wx + RS[i, 1, 1] * wy + RS[i, 2, 1] * wz
        lwz = RS[i, 0, 2] * wx + RS[i, 1, 2] * wy + RS[i, 2, 2] * wz
        ldx = RS[i, 0, 0] * awx + RS[i, 1, 0] * awy + RS[i, 2, 0] * awz
        ldy = RS[i, 0, 1] * awx + RS[i, 1, 1] * awy + RS[i, 2, 1] * awz
        ldz = RS[i, 0, 2] * awx + RS[i, 1, 2] * awy + RS[i, 2, 2] * awz
        lax = RS[i, 0, 0] * apx + RS[i, 1, 0] * apy + RS[i, 2, 0] * apz
        lay = RS[i, 0, 1] * apx + RS[i, 1, 1] * apy + RS[i, 2, 1] * apz
        laz = RS[i, 0, 2] * apx + RS[i, 1, 2] * apy + RS[i, 2, 2] * apz
        for r in range(6):
            for c in range(10):
                A[r, c] = 0.0
        A[3, 0], A[4, 0], A[5, 0] = lax, lay, laz
        ww = lwx * lwx + lwy * lwy + lwz * lwz
        A[3, 1] = lwx * lwx - ww
        A[3, 2] = lwx * lwy - ldz
        A[3, 3] = lwx * lwz + ldy
        A[4, 1] = lwy * lwx + ldz
        A[4, 2] = lwy * lwy - ww
        A[4, 3] = lwy * lwz - ldx
        A[5, 1] = lwz * lwx - ldy
        A[5, 2] = lwz * lwy + ldx
        A[5, 3] = lwz * lwz - ww
        A[0, 2] = laz
        A[0, 3] = -lay
        A[1, 1] = -laz
        A[1, 3] = lax
        A[2, 1] = lay
        A[2, 2] = -lax
        # I dw + w x (I w), columns xx, xy, xz, yy, yz, zz
        A[0, 4] = ldx
        A[0, 5] = ldy - lwz * lwx
        A[0, 6] = ldz + lwy * lwx
        A[0, 7] = -lwz * lwy
        A[0, 8] = lwy * lwy - lwz * lwz
        A[0, 9] = lwy * lwz
        A[1, 4] = lwz * lwx
        A[1, 5] = ldx + lwz * lwy
        A[1, 6] = lwz * lwz - lwx * lwx
        A[1, 7] = ldy
        A[1, 8] = ldz - lwx * lwy
        A[1, 9] = -lwx * lwz
        A[2, 4] = -lwy * lwx
        A[2, 5] = lwx * lwx - lwy * lwy
        A[2, 6] = ldx - lwy * lwz
        A[2, 7] = lwx * lwy
        A[2, 8] = ldy + lwx * lwz
        A[2, 9] = ldz
        col = N_PER_LINK * i
        for j in range(i + 1):
            zx, zy, zz = ZS[j, 0], ZS[j, 1], ZS[j, 2]
            uz0 = RS[i, 0, 0] * zx + RS[i, 1, 0] * zy + RS[i, 2, 0] * zz
            uz1 = RS[i, 0, 1] * zx + RS[i, 1, 1] * zy + RS[i, 2, 1] * zz
            uz2 = RS[i, 0, 2] * zx + RS[i, 1, 2] * zy + RS[i, 2, 2] * zz
            if G[_HDR + _STRIDE * j + 6] > 0.5:
                for c in range(10):
                    out[j, col + c] = uz0 * A[3, c] + uz1 * A[4, c] + uz2 * A[5, c]
            else:
                rx, ry, rz = OS[j, 0] - px, OS[j, 1] - py, OS[j, 2] - pz
                cx = ry * zz - rz * zy
                cy = rz * zx - rx * zz
                cz = rx * zy - ry * zx
                v0 = RS[i, 0, 0] * cx + RS[i, 1, 0] * cy + RS[i, 2, 0] * cz
                v1 = RS[i, 0, 1] * cx + RS[i, 1, 1] * cy + RS[i, 2, 1] * cz
                v2 = RS[i, 0, 2] * cx + RS[i, 1, 2] * cy + RS[i, 2, 2] * cz
                for c in range(10):
                    out[j, col + c] = (uz0 * A[0, c] + uz1 * A[1, c] + uz2 * A[2, c]
                                       + v0 * A[3, c] + v1 * A[4, c] + v2 * A[5, c])
        out[i, col + 10] = qdd[i]
        if fric == 1:
            out[i, col + 11] = qd[i]
            s = 0.0
            if qd[i] > 0:
                s = 1.0
            elif qd[i] < 0:
                s = -1.0
            out[i, col + 12] = s
        elif fric == 2:
            out[i, col + 11] = qd[i]
            out[i, col + 12] = np.tanh(qd[i] / eps)


@njit(cache=True)
def _reg_range(G, n, mdh, Q, QD, QDD, fric, eps, out, lo, hi):
    RS = np.empty((n, 3, 3))
    PS = np.empty((n, 3))
    ZS = np.empty((n, 3))
    OS = np.empty((n, 3))
    A = np.empty((6, 10))
    for b in range(lo, hi):
        _reg_one(G, n, mdh, Q[b], QD[b], QDD[b], fric, eps, RS, PS, ZS, OS, A, out[b])


@njit(cache=True, parallel=True)
def _reg_par(G, n, mdh, Q, QD, QDD, fric, eps, out, nch):
    B = Q.shape[0]
    for c in prange(nch):
        _reg_range(G, n, mdh, Q, QD, QDD, fric, eps, out, c * B // nch, (c + 1) * B // nch)


def _regressor_numba(robot: Robot, q2, qd2, qdd2, fric: int, eps: float, parallel=None) -> np.ndarray:
    from armtrack.robot._dynamics_numba import _default_parallel

    N, n = q2.shape
    G = pack_geometry(robot)
    out = np.empty((N, n, N_PER_LINK * n))
    if N == 0:
        return out
    arrs = [np.ascontiguousarray(a, dtype=np.float64) for a in (q2, qd2, qdd2)]
    par = _default_parallel(N) if parallel is None else bool(parallel)
    mdh = int(robot.convention == "mdh")
    if par:
        _reg_par(G, n, mdh, *arrs, fric, eps, out, min(N, 64))
    else:
        _reg_range(G, n, mdh, *arrs, fric, eps, out, 0, N)
    return out


# ---------------------------------------------------------------------------
# Public entry point
# ---------------------------------------------------------------------------
def _prep(robot: Robot, names, arrays):
    n = robot.n
    arrs = []
    for name, a in zip(names, arrays):
        a = np.asarray(a, dtype=float)
        if a.ndim == 0 or a.shape[-1] != n:
            raise InputError(f"expected {name} with last axis {n} for {robot.name}, got shape {a.shape}",
                             path=name)
        if not np.all(np.isfinite(a)):
            raise InputError("expected finite numbers, got NaN or inf", path=name)
        arrs.append(a)
    try:
        batch = np.broadcast_shapes(*(a.shape[:-1] for a in arrs))
    except ValueError:
        shapes = ", ".join(f"{nm} {a.shape}" for nm, a in zip(names, arrs))
        raise InputError(f"batch shapes do not broadcast: {shapes}", path=names[0]) from None
    N = math.prod(batch)
    flat = [np.broadcast_to(a, batch + (n,)).reshape(N, n) for a in arrs]
    return batch, flat


def _fric_mode(friction: bool, smooth_eps):
    if not friction:
        return 0, 1.0
    if smooth_eps is None:
        return 1, 1.0
    if not (np.isfinite(smooth_eps) and smooth_eps > 0):
        raise InputError(f"expected smooth_eps > 0, got {smooth_eps}", path="smooth_eps")
    return 2, float(smooth_eps)


def regressor(robot: Robot, q, qd, qdd, friction: bool = True, smooth_eps: float | None = None,
              backend: str = "auto", parallel: bool | None = None) -> np.ndarray:
    """The joint-torque regressor ``Y`` with ``tau = Y @ pi``.

    Parameters
    ----------
    robot : Robot
        A physical DH or MDH chain (no ``closed_form``).  Only its geometry,
        base and gravity enter ``Y``; the parameters enter through ``pi``.
    q, qd, qdd : (..., n) array_like
        Joint positions (rad or m), velocities, accelerations; batch shapes broadcast.
    friction : bool
        Fill the viscous (``qd``) and Coulomb (``sign(qd)``) columns; when
        False they are zero, so ``Y @ pi`` matches ``rnea(..., friction=False)``.
        Motor-inertia columns (``qdd``) are always filled, as ``rnea``
        always includes the armature term.
    smooth_eps : float, optional
        Coulomb column ``tanh(qd / smooth_eps)`` instead of ``sign(qd)``
        (matches ``rnea(..., smooth_eps=...)``).
    backend : {"auto", "numpy", "numba"}
        "auto" and "numba" run the compiled kernel; "numpy" the vectorised
        reference.  Both agree to round-off.
    parallel : bool, optional
        Numba only: force the ``prange`` driver on or off (default: on for
        large batches with enough threads, as the dynamics kernels).

    Returns
    -------
    (..., n, 13 n) ndarray
        ``Y[..., j, 13 i + k]`` is the torque (N m) or force (N) at joint
        ``j`` per unit of parameter ``k`` of link ``i`` (ordering in the
        module docstring).  Zero for ``i < j``.
    """
    _check_physical(robot)
    if backend not in _BACKENDS:
        raise InputError(f"expected backend one of {', '.join(_BACKENDS)}, got {backend!r}", path="backend")
    fm, eps = _fric_mode(friction, smooth_eps)
    batch, (q2, qd2, qdd2) = _prep(robot, ("q", "qd", "qdd"), (q, qd, qdd))
    if backend == "numpy":
        Y = _regressor_numpy(robot, q2, qd2, qdd2, fm, eps)
    else:
        Y = _regressor_numba(robot, q2, qd2, qdd2, fm, eps, parallel)
    return Y.reshape(batch + Y.shape[1:])


# The kernels above call robot/_dynamics_numba's: recompile when that file changes.
from armtrack import _numba_cache  # noqa: E402
from armtrack.robot import _dynamics_numba as _dep_dyn  # noqa: E402

_numba_cache.guard(globals(), _dep_dyn)
