"""Episode-innermost (struct-of-arrays) Numba kernel of the fused loop, for large B.

Same math, step by step, as the per-episode fused loop in
:mod:`armtrack.sim._numba`, which runs the shared scalar kernels of
:mod:`armtrack.robot._dynamics_numba` (world-frame Newton-Euler bias torque,
composite rigid-body mass matrix, Cholesky solve, RK4 with the torque held,
joint computed torque / PD with clipping): only the memory layout differs.
This is the one layout-specific copy of the rigid-body physics; it takes its
parameters from the shared flat packing (:func:`from_packed`) and is checked
against the shared kernels and the NumPy path in ``tests/sim/test_fast_soa.py``.  Every
quantity holds ``L = LANES`` episodes of one block, and every innermost loop
runs over those lanes, so LLVM vectorises the arithmetic (AVX2 / AVX-512)
across episodes.

Layout: one flat work buffer per block, joint-major records with the field
offsets as compile-time constants (see :func:`layout`; one compiled driver
per joint count, built by :func:`_make`).  That is what lets LLVM vectorise
the Newton-Euler, composite-inertia and frame loops at all: with one array per
quantity it needed more runtime alias checks than it allows and left them
scalar.  Blocks are split over Numba's thread count by Python threads (the
driver releases the GIL).

Sharing: the controller runs inside RK4 stage 0, which evaluates at the
measured (= true) state, so the link frames and world COMs / inertias are
computed once per step.  When the controller's inertials are the plant's, its
inverse dynamics is ``bias + M v`` from the plant's stage-0 bias torque and
mass matrix (the identity ``RNEA(q, qd, v) = RNEA(q, qd, 0) + M(q) v``; equal to
rounding).

``sin`` / ``cos`` are a vectorisable fdlibm-style pair (Cody-Waite reduction
by pi/2 with a three-part constant, the FreeBSD ``k_sin`` / ``k_cos``
polynomials, < 1 ulp on ``|x| < 1e5``); libm's scalar calls would block
vectorisation.  Beyond ``1e5`` rad the kernel falls back to ``np.sin`` /
``np.cos`` for that lane (never hit for joint angles in practice).
"""

from __future__ import annotations

import os
from collections import namedtuple
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import numba as nb

__all__ = ["LANES", "Layout", "layout", "run_blocks", "sincos_soa", "from_packed"]

#: Episodes per block (lanes of the innermost loops).  A block's work buffer is
#: 146 fields x 8 records x 64 lanes (584 kB for n = 6), inside a 1 MB L2;
#: 64 lanes measured 1.2x faster than 32.
LANES = 64

_CT, _PD_G, _PD = 0, 1, 2
_FM = {"contract"}          # FMA contraction only (results change < 1e-15 relative)

_P1 = 1.57079632673412561417e+00       # first 33 bits of pi/2
_P2 = 6.07710050630396597660e-11       # next 33 bits
_P3 = 2.02226624879595063154e-21       # pi/2 - _P1 - _P2
_TWO_OVER_PI = 6.36619772367581382433e-01
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


def from_packed(P2, n: int):
    """This kernel's inputs from the shared flat packing of :mod:`armtrack.robot._dynamics_numba`.

    Parameters
    ----------
    P2 : (Bp, K) float64
        Rows from :func:`armtrack.robot._dynamics_numba.pack_params` (one
        shared row or one per episode; the geometry is read from row 0).
    n : int
        Number of links.

    Returns
    -------
    geo : (n, 7) [a, cos alpha, sin alpha, d, theta, offset, prismatic]
    base : (4, 4) base pose
    gravity : (3,) world gravity (m/s^2)
    inertials : tuple
        mass (Bp, n) kg, com (Bp, n, 3) m (link frame), Icom (Bp, n, 3, 3)
        kg m^2 (about the COM, link axes), motor, viscous, coulomb (Bp, n).
    """
    from armtrack.robot._dynamics_numba import _HDR, _STRIDE
    P2 = np.asarray(P2, dtype=float)
    Bp = P2.shape[0]
    links = P2[:, _HDR:_HDR + _STRIDE * n].reshape(Bp, n, _STRIDE)
    geo = np.ascontiguousarray(links[0, :, 0:7])
    base = np.eye(4)
    base[:3, :3] = P2[0, 0:9].reshape(3, 3)
    base[:3, 3] = P2[0, 9:12]
    grav = np.ascontiguousarray(P2[0, 12:15])
    m = np.ascontiguousarray(links[:, :, 7])
    h = links[:, :, 8:11]
    Io = links[:, :, 11:20].reshape(Bp, n, 3, 3)
    mm = m[..., None]
    c = np.where(mm > 0, h / np.where(mm > 0, mm, 1.0), 0.0)
    cc = np.sum(c * c, axis=-1)[..., None, None]
    Ic = Io - m[..., None, None] * (cc * np.eye(3) - c[..., :, None] * c[..., None, :])
    return geo, base, grav, (m, np.ascontiguousarray(c), np.ascontiguousarray(Ic),
                             np.ascontiguousarray(links[:, :, 20]), np.ascontiguousarray(links[:, :, 21]),
                             np.ascontiguousarray(links[:, :, 22]))


@nb.njit(inline="always", fastmath=_FM, error_model="numpy")
def _sincos(x):
    k = np.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - k * _P1) - k * _P2) - k * _P3
    z = r * r
    w = z * z
    rs = _S2 + z * (_S3 + z * _S4) + z * w * (_S5 + z * _S6)
    s = r + z * r * (_S1 + z * rs)
    rc = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    om = 1.0 - hz
    c = om + (((1.0 - om) - hz) + z * rc)
    qd = k - 4.0 * np.floor(k * 0.25)            # quadrant 0..3
    s1 = c if qd == 1.0 else (-s if qd == 2.0 else (-c if qd == 3.0 else s))
    c1 = -s if qd == 1.0 else (-c if qd == 2.0 else (s if qd == 3.0 else c))
    return s1, c1


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def sincos_soa(x, s, c):
    """Elementwise (sin x, cos x) of a 1-D array with the kernel's routine (for tests)."""
    for e in range(x.shape[0]):
        if abs(x[e]) < 1e5:
            s[e], c[e] = _sincos(x[e])
        else:
            s[e], c[e] = np.sin(x[e]), np.cos(x[e])


@nb.njit(inline="always", error_model="numpy")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


# ---------------------------------------------------------------------------
# Work buffer: one flat float64 array per block, joint-major records.
#
# Record r (r = 0 .. n + 1) holds LANES values of every field; joint i lives in
# record i + 1, record 0 holds the base frame and the base's motion, record
# n + 1 stays zero (the "link beyond the tip": no force, no composite inertia).
# Every array index inside a lane loop is then ``(i + c) * SL + FIELD + e`` with
# compile-time SL, FIELD (the factory's closure constants): LLVM sees a single
# object with constant distances between all accesses, proves them independent
# and vectorises across lanes without runtime alias checks.  (Separate work
# arrays needed so many runtime checks that LLVM left the Newton-Euler and
# composite-inertia loops scalar: "too many memory checks needed".)
# ---------------------------------------------------------------------------
_FIELDS = (("R", 9), ("P", 3), ("Z", 3), ("O", 3), ("EZ", 3),
           ("C", 3), ("IW", 6), ("CC", 3), ("IWC", 6),
           ("WV", 3), ("AL", 3), ("AP", 3), ("FF", 3), ("NN", 3), ("FO", 6),
           ("CMP", 10), ("HL", 6), ("M", -1), ("LM", -1), ("DI", 1),
           ("PM", 1), ("PCOM", 3), ("PI", 9), ("PMOT", 1), ("PVIS", 1), ("PCOU", 1),
           ("CM", 1), ("CCOM", 3), ("CI", 9), ("CMOT", 1), ("CVIS", 1), ("CCOU", 1),
           ("KP", 1), ("KD", 1), ("Q", 1), ("QD", 1), ("YQ", 1), ("YV", 1),
           ("TAU", 1), ("RHS", 1), ("V", 1), ("BIAS", 1),
           ("K1", 1), ("K2", 1), ("K3", 1), ("KS", 1), ("VQ", 1), ("TC", 1), ("K2Q", 1), ("K3Q", 1),
           ("RQ", 1), ("RQD", 1), ("RQDD", 1), ("ZERO", 1), ("CT", 1), ("ST", 1), ("DD", 1))

Layout = namedtuple("Layout", ["n", "L", "SL", "NR"] + [f for f, _ in _FIELDS])


def layout(n: int, lanes: int = LANES) -> Layout:
    """Field offsets (in float64 elements) of the work buffer for n joints."""
    off, t = {}, 0
    for f, k in _FIELDS:
        off[f] = t * lanes
        t += n if k < 0 else k
    return Layout(n=n, L=lanes, SL=t * lanes, NR=n + 2, **off)


@nb.njit(inline="always", fastmath=_FM, error_model="numpy")
def _kin(W, geo, mdh, Y):
    """Link frames (records 1..n) from the base (record 0) at the joint values in field YQ."""
    L, SL = Y.L, Y.SL
    for i in range(Y.n):
        a, ca, sa, d0, th0, off, pr = (geo[i, 0], geo[i, 1], geo[i, 2], geo[i, 3], geo[i, 4],
                                       geo[i, 5], geo[i, 6])
        b0, b1 = i * SL, (i + 1) * SL
        if pr > 0.5:
            c0, s0 = np.cos(th0), np.sin(th0)
            for e in range(L):
                W[b1 + Y.CT + e] = c0
                W[b1 + Y.ST + e] = s0
                W[b1 + Y.DD + e] = W[b1 + Y.YQ + e] + off
        else:
            nbig = 0
            for e in range(L):
                th = W[b1 + Y.YQ + e] + off
                nbig += 0 if abs(th) < 1e5 else 1
                s_, c_ = _sincos(th)
                W[b1 + Y.ST + e] = s_
                W[b1 + Y.CT + e] = c_
                W[b1 + Y.DD + e] = d0
            if nbig > 0:
                for e in range(L):
                    th = W[b1 + Y.YQ + e] + off
                    if not abs(th) < 1e5:
                        W[b1 + Y.ST + e], W[b1 + Y.CT + e] = np.sin(th), np.cos(th)
        Rp, Pp, Ro, Po = b0 + Y.R, b0 + Y.P, b1 + Y.R, b1 + Y.P
        Zi, Oi, Ei = b1 + Y.Z, b1 + Y.O, b1 + Y.EZ
        if mdh == 0:
            for e in range(L):
                c_, s_, d_ = W[b1 + Y.CT + e], W[b1 + Y.ST + e], W[b1 + Y.DD + e]
                for r in range(3):
                    r0 = W[Rp + (3 * r) * L + e]
                    r1 = W[Rp + (3 * r + 1) * L + e]
                    r2 = W[Rp + (3 * r + 2) * L + e]
                    pp = W[Pp + r * L + e]
                    W[Zi + r * L + e] = r2
                    W[Oi + r * L + e] = pp
                    u0 = c_ * r0 + s_ * r1
                    u1 = c_ * r1 - s_ * r0
                    W[Ro + (3 * r) * L + e] = u0
                    W[Ro + (3 * r + 1) * L + e] = ca * u1 + sa * r2
                    W[Ro + (3 * r + 2) * L + e] = ca * r2 - sa * u1
                    W[Po + r * L + e] = pp + d_ * r2 + a * u0
        else:
            for e in range(L):
                c_, s_, d_ = W[b1 + Y.CT + e], W[b1 + Y.ST + e], W[b1 + Y.DD + e]
                for r in range(3):
                    r0 = W[Rp + (3 * r) * L + e]
                    r1 = W[Rp + (3 * r + 1) * L + e]
                    r2 = W[Rp + (3 * r + 2) * L + e]
                    v1 = ca * r1 + sa * r2
                    v2 = ca * r2 - sa * r1
                    pa = W[Pp + r * L + e] + a * r0
                    W[Zi + r * L + e] = v2
                    W[Oi + r * L + e] = pa
                    W[Ro + (3 * r) * L + e] = c_ * r0 + s_ * v1
                    W[Ro + (3 * r + 1) * L + e] = c_ * v1 - s_ * r0
                    W[Ro + (3 * r + 2) * L + e] = v2
                    W[Po + r * L + e] = pa + d_ * v2
        for e in range(L):
            e0, e1, e2 = _cross(W[Oi + e], W[Oi + L + e], W[Oi + 2 * L + e],
                                W[Zi + e], W[Zi + L + e], W[Zi + 2 * L + e])
            W[Ei + e] = e0
            W[Ei + L + e] = e1
            W[Ei + 2 * L + e] = e2


@nb.njit(inline="always", fastmath=_FM, error_model="numpy")
def _bodies(W, Y, fcom, fI, fc, fIw):
    """World COMs (field fc) and world COM inertias (fIw: xx, xy, xz, yy, yz, zz)."""
    L, SL = Y.L, Y.SL
    for i in range(Y.n):
        b = (i + 1) * SL
        Ri, Pi, ci, Ii, cc, Ic = b + Y.R, b + Y.P, b + fcom, b + fI, b + fc, b + fIw
        for e in range(L):
            R0, R1, R2 = W[Ri + e], W[Ri + L + e], W[Ri + 2 * L + e]
            R3, R4, R5 = W[Ri + 3 * L + e], W[Ri + 4 * L + e], W[Ri + 5 * L + e]
            R6, R7, R8 = W[Ri + 6 * L + e], W[Ri + 7 * L + e], W[Ri + 8 * L + e]
            k0, k1, k2 = W[ci + e], W[ci + L + e], W[ci + 2 * L + e]
            W[cc + e] = W[Pi + e] + R0 * k0 + R1 * k1 + R2 * k2
            W[cc + L + e] = W[Pi + L + e] + R3 * k0 + R4 * k1 + R5 * k2
            W[cc + 2 * L + e] = W[Pi + 2 * L + e] + R6 * k0 + R7 * k1 + R8 * k2
            I0, I1, I2 = W[Ii + e], W[Ii + L + e], W[Ii + 2 * L + e]
            I3, I4, I5 = W[Ii + 3 * L + e], W[Ii + 4 * L + e], W[Ii + 5 * L + e]
            I6, I7, I8 = W[Ii + 6 * L + e], W[Ii + 7 * L + e], W[Ii + 8 * L + e]
            # T = R Icom, Iw = T R^T
            t00 = R0 * I0 + R1 * I3 + R2 * I6
            t01 = R0 * I1 + R1 * I4 + R2 * I7
            t02 = R0 * I2 + R1 * I5 + R2 * I8
            t10 = R3 * I0 + R4 * I3 + R5 * I6
            t11 = R3 * I1 + R4 * I4 + R5 * I7
            t12 = R3 * I2 + R4 * I5 + R5 * I8
            t20 = R6 * I0 + R7 * I3 + R8 * I6
            t21 = R6 * I1 + R7 * I4 + R8 * I7
            t22 = R6 * I2 + R7 * I5 + R8 * I8
            W[Ic + e] = t00 * R0 + t01 * R1 + t02 * R2
            W[Ic + L + e] = t00 * R3 + t01 * R4 + t02 * R5
            W[Ic + 2 * L + e] = t00 * R6 + t01 * R7 + t02 * R8
            W[Ic + 3 * L + e] = t10 * R3 + t11 * R4 + t12 * R5
            W[Ic + 4 * L + e] = t10 * R6 + t11 * R7 + t12 * R8
            W[Ic + 5 * L + e] = t20 * R6 + t21 * R7 + t22 * R8


@nb.njit(inline="always", fastmath=_FM, error_model="numpy")
def _rnea(W, geo, gravity, Y, fc, fIw, fm, fqd, fqdd, fout):
    """Newton-Euler with gravity (no motor inertia / friction) into field fout."""
    L, SL, n = Y.L, Y.SL, Y.n
    g0, g1, g2 = -gravity[0], -gravity[1], -gravity[2]
    for e in range(L):
        for r in range(3):
            W[Y.WV + r * L + e] = 0.0
            W[Y.AL + r * L + e] = 0.0
        W[Y.AP + e] = g0
        W[Y.AP + L + e] = g1
        W[Y.AP + 2 * L + e] = g2
    for i in range(n):
        b0, b1 = i * SL, (i + 1) * SL
        pw = 1.0 if geo[i, 6] > 0.5 else 0.0
        rv = 1.0 - pw
        for e in range(L):
            zx, zy, zz = W[b1 + Y.Z + e], W[b1 + Y.Z + L + e], W[b1 + Y.Z + 2 * L + e]
            w0, w1, w2 = W[b0 + Y.WV + e], W[b0 + Y.WV + L + e], W[b0 + Y.WV + 2 * L + e]
            a0, a1, a2 = W[b0 + Y.AL + e], W[b0 + Y.AL + L + e], W[b0 + Y.AL + 2 * L + e]
            qv, qa = W[b1 + fqd + e], W[b1 + fqdd + e]
            ox, oy, oz = W[b1 + Y.O + e], W[b1 + Y.O + L + e], W[b1 + Y.O + 2 * L + e]
            r1x = ox - W[b0 + Y.P + e]
            r1y = oy - W[b0 + Y.P + L + e]
            r1z = oz - W[b0 + Y.P + 2 * L + e]
            t0, t1, t2 = _cross(w0, w1, w2, r1x, r1y, r1z)
            u0, u1, u2 = _cross(w0, w1, w2, t0, t1, t2)
            v0, v1, v2 = _cross(a0, a1, a2, r1x, r1y, r1z)
            aox = W[b0 + Y.AP + e] + v0 + u0
            aoy = W[b0 + Y.AP + L + e] + v1 + u1
            aoz = W[b0 + Y.AP + 2 * L + e] + v2 + u2
            px, py, pz = W[b1 + Y.P + e], W[b1 + Y.P + L + e], W[b1 + Y.P + 2 * L + e]
            r2x, r2y, r2z = px - ox, py - oy, pz - oz
            cz0, cz1, cz2 = _cross(w0, w1, w2, zx * qv, zy * qv, zz * qv)
            # Joint type by exact 0/1 weights rv / pw instead of a branch (vectorisable);
            # the skipped terms are multiplied by 0 and added as +-0.
            a0 += rv * (zx * qa + cz0)
            a1 += rv * (zy * qa + cz1)
            a2 += rv * (zz * qa + cz2)
            w0 += rv * (zx * qv)
            w1 += rv * (zy * qv)
            w2 += rv * (zz * qv)
            t0, t1, t2 = _cross(w0, w1, w2, r2x, r2y, r2z)
            u0, u1, u2 = _cross(w0, w1, w2, t0, t1, t2)
            v0, v1, v2 = _cross(a0, a1, a2, r2x, r2y, r2z)
            c0 = aox + v0 + u0 + pw * (2.0 * cz0 + zx * qa)
            c1 = aoy + v1 + u1 + pw * (2.0 * cz1 + zy * qa)
            c2 = aoz + v2 + u2 + pw * (2.0 * cz2 + zz * qa)
            W[b1 + Y.WV + e], W[b1 + Y.WV + L + e], W[b1 + Y.WV + 2 * L + e] = w0, w1, w2
            W[b1 + Y.AL + e], W[b1 + Y.AL + L + e], W[b1 + Y.AL + 2 * L + e] = a0, a1, a2
            W[b1 + Y.AP + e], W[b1 + Y.AP + L + e], W[b1 + Y.AP + 2 * L + e] = c0, c1, c2
            rcx = W[b1 + fc + e] - px
            rcy = W[b1 + fc + L + e] - py
            rcz = W[b1 + fc + 2 * L + e] - pz
            t0, t1, t2 = _cross(w0, w1, w2, rcx, rcy, rcz)
            u0, u1, u2 = _cross(w0, w1, w2, t0, t1, t2)
            v0, v1, v2 = _cross(a0, a1, a2, rcx, rcy, rcz)
            mm = W[b1 + fm + e]
            W[b1 + Y.FF + e] = mm * (c0 + v0 + u0)
            W[b1 + Y.FF + L + e] = mm * (c1 + v1 + u1)
            W[b1 + Y.FF + 2 * L + e] = mm * (c2 + v2 + u2)
            Ib = b1 + fIw
            Ixx, Ixy, Ixz = W[Ib + e], W[Ib + L + e], W[Ib + 2 * L + e]
            Iyy, Iyz, Izz = W[Ib + 3 * L + e], W[Ib + 4 * L + e], W[Ib + 5 * L + e]
            h0 = Ixx * w0 + Ixy * w1 + Ixz * w2
            h1 = Ixy * w0 + Iyy * w1 + Iyz * w2
            h2 = Ixz * w0 + Iyz * w1 + Izz * w2
            k0, k1, k2 = _cross(w0, w1, w2, h0, h1, h2)
            W[b1 + Y.NN + e] = Ixx * a0 + Ixy * a1 + Ixz * a2 + k0
            W[b1 + Y.NN + L + e] = Ixy * a0 + Iyy * a1 + Iyz * a2 + k1
            W[b1 + Y.NN + 2 * L + e] = Ixz * a0 + Iyz * a1 + Izz * a2 + k2
    for i in range(n - 1, -1, -1):
        b1, b2 = (i + 1) * SL, (i + 2) * SL       # record n + 1: zero force, zero origin
        prism = geo[i, 6] > 0.5
        for e in range(L):
            fx, fy, fz = W[b2 + Y.FO + e], W[b2 + Y.FO + L + e], W[b2 + Y.FO + 2 * L + e]
            nx, ny, nz = W[b2 + Y.FO + 3 * L + e], W[b2 + Y.FO + 4 * L + e], W[b2 + Y.FO + 5 * L + e]
            ox, oy, oz = W[b1 + Y.O + e], W[b1 + Y.O + L + e], W[b1 + Y.O + 2 * L + e]
            # For the last link f = 0, so the term is exactly zero (no branch: vectorises).
            t0, t1, t2 = _cross(W[b2 + Y.O + e] - ox, W[b2 + Y.O + L + e] - oy,
                                W[b2 + Y.O + 2 * L + e] - oz, fx, fy, fz)
            nx += t0
            ny += t1
            nz += t2
            F0, F1, F2 = W[b1 + Y.FF + e], W[b1 + Y.FF + L + e], W[b1 + Y.FF + 2 * L + e]
            t0, t1, t2 = _cross(W[b1 + fc + e] - ox, W[b1 + fc + L + e] - oy,
                                W[b1 + fc + 2 * L + e] - oz, F0, F1, F2)
            nx += W[b1 + Y.NN + e] + t0
            ny += W[b1 + Y.NN + L + e] + t1
            nz += W[b1 + Y.NN + 2 * L + e] + t2
            fx += F0
            fy += F1
            fz += F2
            W[b1 + Y.FO + e], W[b1 + Y.FO + L + e], W[b1 + Y.FO + 2 * L + e] = fx, fy, fz
            W[b1 + Y.FO + 3 * L + e], W[b1 + Y.FO + 4 * L + e], W[b1 + Y.FO + 5 * L + e] = nx, ny, nz
            zx, zy, zz = W[b1 + Y.Z + e], W[b1 + Y.Z + L + e], W[b1 + Y.Z + 2 * L + e]
            if prism:
                W[b1 + fout + e] = zx * fx + zy * fy + zz * fz
            else:
                W[b1 + fout + e] = zx * nx + zy * ny + zz * nz


@nb.njit(inline="always", fastmath=_FM, error_model="numpy")
def _crba(W, geo, Y, fc, fIw, fm, fmot):
    """Lower triangle of M (field M, row i in record i + 1) by composite rigid bodies."""
    L, SL, n = Y.L, Y.SL, Y.n
    for i in range(n - 1, -1, -1):
        b1, b2 = (i + 1) * SL, (i + 2) * SL       # record n + 1: zero composite
        pw = 1.0 if geo[i, 6] > 0.5 else 0.0
        rv = 1.0 - pw
        K1, K2, H = b1 + Y.CMP, b2 + Y.CMP, b1 + Y.HL
        for e in range(L):
            mm = W[b1 + fm + e]
            cx, cy, cz = W[b1 + fc + e], W[b1 + fc + L + e], W[b1 + fc + 2 * L + e]
            Ib = b1 + fIw
            cc = cx * cx + cy * cy + cz * cz
            cm = W[K2 + e] + mm
            h0 = W[K2 + L + e] + mm * cx
            h1 = W[K2 + 2 * L + e] + mm * cy
            h2 = W[K2 + 3 * L + e] + mm * cz
            Ixx = W[K2 + 4 * L + e] + (W[Ib + e] + mm * (cc - cx * cx))
            Ixy = W[K2 + 5 * L + e] + (W[Ib + L + e] + mm * (0.0 - cx * cy))
            Ixz = W[K2 + 6 * L + e] + (W[Ib + 2 * L + e] + mm * (0.0 - cx * cz))
            Iyy = W[K2 + 7 * L + e] + (W[Ib + 3 * L + e] + mm * (cc - cy * cy))
            Iyz = W[K2 + 8 * L + e] + (W[Ib + 4 * L + e] + mm * (0.0 - cy * cz))
            Izz = W[K2 + 9 * L + e] + (W[Ib + 5 * L + e] + mm * (cc - cz * cz))
            W[K1 + e], W[K1 + L + e], W[K1 + 2 * L + e], W[K1 + 3 * L + e] = cm, h0, h1, h2
            W[K1 + 4 * L + e], W[K1 + 5 * L + e], W[K1 + 6 * L + e] = Ixx, Ixy, Ixz
            W[K1 + 7 * L + e], W[K1 + 8 * L + e], W[K1 + 9 * L + e] = Iyy, Iyz, Izz
            # Joint type by exact 0/1 weights, not a branch (vectorisable).
            z0, z1, z2 = W[b1 + Y.Z + e], W[b1 + Y.Z + L + e], W[b1 + Y.Z + 2 * L + e]
            e0, e1, e2 = W[b1 + Y.EZ + e], W[b1 + Y.EZ + L + e], W[b1 + Y.EZ + 2 * L + e]
            s0, s1, s2 = z0 * rv, z1 * rv, z2 * rv
            v0, v1, v2 = z0 * pw + e0 * rv, z1 * pw + e1 * rv, z2 * pw + e2 * rv
            a0, a1, a2 = _cross(h0, h1, h2, v0, v1, v2)
            W[H + e] = Ixx * s0 + Ixy * s1 + Ixz * s2 + a0
            W[H + L + e] = Ixy * s0 + Iyy * s1 + Iyz * s2 + a1
            W[H + 2 * L + e] = Ixz * s0 + Iyz * s1 + Izz * s2 + a2
            b0_, b1_, b2_ = _cross(h0, h1, h2, s0, s1, s2)
            W[H + 3 * L + e] = cm * v0 - b0_
            W[H + 4 * L + e] = cm * v1 - b1_
            W[H + 5 * L + e] = cm * v2 - b2_
        for j in range(i + 1):
            bj = (j + 1) * SL
            Mij = b1 + Y.M + j * L
            if geo[j, 6] > 0.5:
                for e in range(L):
                    W[Mij + e] = (W[bj + Y.Z + e] * W[H + 3 * L + e] + W[bj + Y.Z + L + e] * W[H + 4 * L + e]
                                  + W[bj + Y.Z + 2 * L + e] * W[H + 5 * L + e])
            else:
                for e in range(L):
                    W[Mij + e] = (W[bj + Y.Z + e] * W[H + e] + W[bj + Y.Z + L + e] * W[H + L + e]
                                  + W[bj + Y.Z + 2 * L + e] * W[H + 2 * L + e]
                                  + W[bj + Y.EZ + e] * W[H + 3 * L + e]
                                  + W[bj + Y.EZ + L + e] * W[H + 4 * L + e]
                                  + W[bj + Y.EZ + 2 * L + e] * W[H + 5 * L + e])
        Mii = b1 + Y.M + i * L
        for e in range(L):
            W[Mii + e] += W[b1 + fmot + e]


@nb.njit(inline="always", fastmath=_FM, error_model="numpy")
def _chol_solve(W, Y, fb, fx):
    """Solve M x = b per lane (M lower triangle, field M); non-SPD lanes give NaN.

    The factor goes to field LM, its reciprocal diagonal to DI (one division per
    column, not per element).  Sums accumulate in the output element itself, so
    every loop reads and writes records only.
    """
    L, SL, n = Y.L, Y.SL, Y.n
    for j in range(n):
        bj = (j + 1) * SL
        Ljj = bj + Y.LM + j * L
        for e in range(L):
            W[Ljj + e] = W[bj + Y.M + j * L + e]
        for k in range(j):
            Ljk = bj + Y.LM + k * L
            for e in range(L):
                W[Ljj + e] -= W[Ljk + e] * W[Ljk + e]
        for e in range(L):
            v = W[Ljj + e]
            W[bj + Y.DI + e] = 1.0 / np.sqrt(v) if v > 0.0 else np.nan
        for i in range(j + 1, n):
            bi = (i + 1) * SL
            Lij = bi + Y.LM + j * L
            for e in range(L):
                W[Lij + e] = W[bi + Y.M + j * L + e]
            for k in range(j):
                for e in range(L):
                    W[Lij + e] -= W[bi + Y.LM + k * L + e] * W[bj + Y.LM + k * L + e]
            for e in range(L):
                W[Lij + e] *= W[bj + Y.DI + e]
    for i in range(n):                          # forward
        bi = (i + 1) * SL
        for e in range(L):
            W[bi + fx + e] = W[bi + fb + e]
        for k in range(i):
            bk = (k + 1) * SL
            for e in range(L):
                W[bi + fx + e] -= W[bi + Y.LM + k * L + e] * W[bk + fx + e]
        for e in range(L):
            W[bi + fx + e] *= W[bi + Y.DI + e]
    for i in range(n - 1, -1, -1):              # backward
        bi = (i + 1) * SL
        for k in range(i + 1, n):
            bk = (k + 1) * SL
            for e in range(L):
                W[bi + fx + e] -= W[bk + Y.LM + i * L + e] * W[bk + fx + e]
        for e in range(L):
            W[bi + fx + e] *= W[bi + Y.DI + e]


@nb.njit(inline="always", fastmath=_FM, error_model="numpy")
def _sign(v):
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


@nb.njit(inline="always", fastmath=_FM, error_model="numpy")
def _control(W, geo, gravity, Y, share, fcomp, ctype, tlim):
    """Joint computed torque / PD (+ gravity) at the measured state into field TAU, clipped.

    Runs after the plant's stage-0 dynamics: when the controller's inertials are
    the plant's, computed torque is ``BIAS + M v`` (RNEA(q, qd, v) = RNEA(q, qd, 0)
    + M(q) v, motor inertia on M's diagonal) with no second Newton-Euler pass.
    """
    n, L, SL = Y.n, Y.L, Y.SL
    pre = share and ctype == _CT
    for i in range(n):
        bi = (i + 1) * SL
        for e in range(L):
            if ctype == _CT:
                W[bi + Y.V + e] = W[bi + Y.RQDD + e] \
                    + W[bi + Y.KD + e] * (W[bi + Y.RQD + e] - W[bi + Y.QD + e]) \
                    + W[bi + Y.KP + e] * (W[bi + Y.RQ + e] - W[bi + Y.Q + e])
                W[bi + Y.VQ + e] = W[bi + Y.QD + e]
            else:
                W[bi + Y.V + e] = 0.0
                W[bi + Y.VQ + e] = 0.0
    if pre:
        for i in range(n):
            bi = (i + 1) * SL
            for e in range(L):
                W[bi + Y.TC + e] = W[bi + Y.BIAS + e]
            for j in range(i + 1):
                bj = (j + 1) * SL
                for e in range(L):
                    W[bi + Y.TC + e] += W[bi + Y.M + j * L + e] * W[bj + Y.V + e]
            for j in range(i + 1, n):
                bj = (j + 1) * SL
                for e in range(L):
                    W[bi + Y.TC + e] += W[bj + Y.M + i * L + e] * W[bj + Y.V + e]
    elif ctype != _PD:
        # The controller's own model: computed torque RNEA(q, qd, v) or gravity RNEA(q, 0, 0).
        _bodies(W, Y, Y.CCOM, Y.CI, Y.CC, Y.IWC)
        _rnea(W, geo, gravity, Y, Y.CC, Y.IWC, Y.CM, Y.VQ, Y.V, Y.TC)
    for i in range(n):
        bi = (i + 1) * SL
        tl = tlim[i]
        for e in range(L):
            if ctype == _CT:
                t_ = W[bi + Y.TC + e]
                if not pre:
                    t_ += W[bi + Y.CMOT + e] * W[bi + Y.V + e]
                if fcomp:
                    qd_ = W[bi + Y.QD + e]
                    t_ += W[bi + Y.CVIS + e] * qd_ + W[bi + Y.CCOU + e] * _sign(qd_)
            else:
                t_ = W[bi + Y.KP + e] * (W[bi + Y.RQ + e] - W[bi + Y.Q + e]) \
                    + W[bi + Y.KD + e] * (W[bi + Y.RQD + e] - W[bi + Y.QD + e])
                if ctype == _PD_G:
                    t_ += W[bi + Y.TC + e]
            W[bi + Y.TAU + e] = tl if t_ > tl else (-tl if t_ < -tl else t_)


# ---------------------------------------------------------------------------
# One block of LANES episodes over nsteps plant steps
# ---------------------------------------------------------------------------
@nb.njit(inline="always", fastmath=_FM, error_model="numpy")
def _block(W, eb, alive, fl, Y, b0, k0, nsteps, N, x, geo, mdh, gravity, pin, pfric, cin,
           share, fcomp, ctype, Kp, Kd, tlim, refs, dt, log_every, qd_bound, logs, status):
    # (At most 30 arguments: CPython passes more as *args, which Numba cannot inline.)
    n, L, SL = Y.n, Y.L, Y.SL
    pm, pcom, pIc, pmot, pvis, pcou = pin
    cm, ccom, cIc, cmot, cvis, ccou = cin
    rq, rqd, rqdd = refs
    Lq, Lqd, Lqdd, Ltau = logs
    B = x.shape[0]
    Bp, Bc, Br = pm.shape[0], cm.shape[0], rq.shape[1]
    # -- per-lane parameters (lanes past B repeat the block's last episode)
    for l in range(L):
        eb[l] = min(b0 + l, B - 1)
    nv = min(L, B - b0)
    for l in range(L):
        b = eb[l]
        ip, ic = min(b, Bp - 1), min(b, Bc - 1)
        for i in range(n):
            r = (i + 1) * SL + l
            W[r + Y.PM], W[r + Y.PMOT], W[r + Y.PVIS], W[r + Y.PCOU] = pm[ip, i], pmot[ip, i], pvis[ip, i], pcou[ip, i]
            W[r + Y.CM], W[r + Y.CMOT], W[r + Y.CVIS], W[r + Y.CCOU] = cm[ic, i], cmot[ic, i], cvis[ic, i], ccou[ic, i]
            W[r + Y.KP], W[r + Y.KD] = Kp[b, i], Kd[b, i]
            for a in range(3):
                W[r + Y.PCOM + a * L] = pcom[ip, i, a]
                W[r + Y.CCOM + a * L] = ccom[ic, i, a]
                for s_ in range(3):
                    W[r + Y.PI + (3 * a + s_) * L] = pIc[ip, i, a, s_]
                    W[r + Y.CI + (3 * a + s_) * L] = cIc[ic, i, a, s_]
            W[r + Y.Q] = x[b, i]
            W[r + Y.QD] = x[b, n + i]
        alive[l] = l < nv and status[b] < 0
    h2 = 0.5 * dt
    h6 = dt / 6.0
    for s in range(nsteps):
        k = k0 + s
        if k > N:
            break
        # -- divergence checks (per lane; a diverged lane is frozen)
        # Lane flags in vector loops first (x - x == 0 exactly when x is finite).
        for e in range(L):
            fl[0, e] = 0.0                 # max |qd|
            fl[1, e] = 1.0                 # 1: all finite
        for i in range(n):
            bi = (i + 1) * SL
            for e in range(L):
                a_, b_ = W[bi + Y.Q + e], W[bi + Y.QD + e]
                fin = (a_ - a_ == 0.0) & (b_ - b_ == 0.0)
                fl[1, e] = fl[1, e] if fin else 0.0
                ab = abs(b_)
                fl[0, e] = ab if ab > fl[0, e] else fl[0, e]
        nalive = 0
        for l in range(L):
            if alive[l]:
                bad = fl[1, l] == 0.0
                b = eb[l]
                if bad or fl[0, l] > qd_bound:
                    status[b] = 2 * k + (0 if bad else 1)
                    alive[l] = False
                    for i in range(n):
                        x[b, i] = W[(i + 1) * SL + Y.Q + l]
                        x[b, n + i] = W[(i + 1) * SL + Y.QD + l]
                else:
                    nalive += 1
        if nalive == 0:
            break
        # -- reference for this step
        for l in range(L):
            ir = min(eb[l], Br - 1)
            for i in range(n):
                r = (i + 1) * SL + l
                W[r + Y.RQ] = rq[s, ir, i]
                W[r + Y.RQD] = rqd[s, ir, i]
                W[r + Y.RQDD] = rqdd[s, ir, i]
        for i in range(n):
            bi = (i + 1) * SL
            for e in range(L):
                W[bi + Y.YQ + e] = W[bi + Y.Q + e]
                W[bi + Y.YV + e] = W[bi + Y.QD + e]
        # -- RK4: four forward dynamics with the torque held; stage input in YQ / YV.
        # Stage 0 is at the measured (= true) state, so the controller runs inside it,
        # after the plant's frames, bias torque and mass matrix, and may reuse them.
        for stage in range(4):
            _kin(W, geo, mdh, Y)
            _bodies(W, Y, Y.PCOM, Y.PI, Y.C, Y.IW)
            _rnea(W, geo, gravity, Y, Y.C, Y.IW, Y.PM, Y.YV, Y.ZERO, Y.BIAS)
            _crba(W, geo, Y, Y.C, Y.IW, Y.PM, Y.PMOT)
            if stage == 0:
                _control(W, geo, gravity, Y, share, fcomp, ctype, tlim)
            for i in range(n):
                bi = (i + 1) * SL
                for e in range(L):
                    t_ = W[bi + Y.TAU + e] - W[bi + Y.BIAS + e]
                    if pfric:
                        sv = W[bi + Y.YV + e]
                        t_ -= W[bi + Y.PVIS + e] * sv + W[bi + Y.PCOU + e] * _sign(sv)
                    W[bi + Y.RHS + e] = t_
            _chol_solve(W, Y, Y.RHS, Y.KS)
            if stage == 0:
                for e in range(L):
                    fl[1, e] = 1.0
                for i in range(n):
                    bi = (i + 1) * SL
                    for e in range(L):
                        a_ = W[bi + Y.KS + e]
                        W[bi + Y.K1 + e] = a_
                        fl[1, e] = fl[1, e] if a_ - a_ == 0.0 else 0.0
                for l in range(L):
                    if alive[l]:
                        if fl[1, l] == 0.0:
                            b = eb[l]
                            status[b] = 2 * k
                            alive[l] = False
                            for i in range(n):
                                x[b, i] = W[(i + 1) * SL + Y.Q + l]
                                x[b, n + i] = W[(i + 1) * SL + Y.QD + l]
                if k % log_every == 0:
                    li = k // log_every
                    for l in range(nv):
                        if alive[l]:
                            b = eb[l]
                            for i in range(n):
                                r = (i + 1) * SL + l
                                Lq[li, b, i] = W[r + Y.Q]
                                Lqd[li, b, i] = W[r + Y.QD]
                                Lqdd[li, b, i] = W[r + Y.K1]
                                Ltau[li, b, i] = W[r + Y.TAU]
                if k == N:
                    break
                for i in range(n):
                    bi = (i + 1) * SL
                    for e in range(L):
                        W[bi + Y.YQ + e] = W[bi + Y.Q + e] + h2 * W[bi + Y.QD + e]
                        W[bi + Y.YV + e] = W[bi + Y.QD + e] + h2 * W[bi + Y.K1 + e]
            elif stage == 1:
                for i in range(n):
                    bi = (i + 1) * SL
                    for e in range(L):
                        yv = W[bi + Y.YV + e]
                        k_ = W[bi + Y.KS + e]
                        W[bi + Y.K2 + e] = k_
                        W[bi + Y.K2Q + e] = yv
                        W[bi + Y.YQ + e] = W[bi + Y.Q + e] + h2 * yv
                        W[bi + Y.YV + e] = W[bi + Y.QD + e] + h2 * k_
            elif stage == 2:
                for i in range(n):
                    bi = (i + 1) * SL
                    for e in range(L):
                        yv = W[bi + Y.YV + e]
                        k_ = W[bi + Y.KS + e]
                        W[bi + Y.K3 + e] = k_
                        W[bi + Y.K3Q + e] = yv
                        W[bi + Y.YQ + e] = W[bi + Y.Q + e] + dt * yv
                        W[bi + Y.YV + e] = W[bi + Y.QD + e] + dt * k_
            else:
                for i in range(n):
                    bi = (i + 1) * SL
                    for e in range(L):
                        a_ = alive[e]
                        q0_, qd0_ = W[bi + Y.Q + e], W[bi + Y.QD + e]
                        q1_ = q0_ + h6 * (qd0_ + 2.0 * W[bi + Y.K2Q + e] + 2.0 * W[bi + Y.K3Q + e]
                                          + W[bi + Y.YV + e])
                        qd1_ = qd0_ + h6 * (W[bi + Y.K1 + e] + 2.0 * W[bi + Y.K2 + e]
                                            + 2.0 * W[bi + Y.K3 + e] + W[bi + Y.KS + e])
                        W[bi + Y.Q + e] = q1_ if a_ else q0_
                        W[bi + Y.QD + e] = qd1_ if a_ else qd0_
        if k == N:
            break
    for l in range(nv):
        if alive[l]:
            b = eb[l]
            for i in range(n):
                x[b, i] = W[(i + 1) * SL + Y.Q + l]
                x[b, n + i] = W[(i + 1) * SL + Y.QD + l]


def _make(n: int):
    """The compiled driver for n joints: layout constants are closure constants."""
    Y = layout(n)
    size = Y.NR * Y.SL

    @nb.njit(cache=True, nogil=True, fastmath=_FM, error_model="numpy")
    def blocks(j0, j1, k0, nsteps, N, x, geo, mdh, base, gravity, pin, pfric, cin, share, fcomp,
               ctype, Kp, Kd, tlim, refs, dt, log_every, qd_bound, logs, status):
        L = Y.L
        W = np.zeros(size)          # record n + 1 (and the unused fields) stay zero
        for l in range(L):
            for r in range(3):
                W[Y.P + r * L + l] = base[r, 3]
                for s_ in range(3):
                    W[Y.R + (3 * r + s_) * L + l] = base[r, s_]
        eb = np.empty(L, np.int64)
        alive = np.empty(L, np.bool_)
        fl = np.empty((2, L))
        for j in range(j0, j1):
            _block(W, eb, alive, fl, Y, j * L, k0, nsteps, N, x, geo, mdh, gravity, pin, pfric,
                   cin, share, fcomp, ctype, Kp, Kd, tlim, refs, dt, log_every, qd_bound, logs,
                   status)

    return blocks


_KERNELS: dict = {}
_POOLS: dict = {}            # thread count -> ThreadPoolExecutor
# A forked child has none of the parent's pool threads: drop the pools there (a
# stale executor would queue work that no thread ever runs).
os.register_at_fork(after_in_child=_POOLS.clear)


def _kernel(n: int):
    k = _KERNELS.get(n)
    if k is None:
        k = _KERNELS[n] = _make(n)
    return k


def _pool(nt: int) -> ThreadPoolExecutor:
    p = _POOLS.get(nt)
    if p is None:
        p = _POOLS[nt] = ThreadPoolExecutor(nt, thread_name_prefix="armtrack-soa")
    return p


def run_blocks(k0, nsteps, N, x, geo, mdh, base, gravity, pin, pfric, cin, share, fcomp, ctype,
               Kp, Kd, tlim, rq, rqd, rqdd, dt, log_every, qd_bound, Lq, Lqd, Lqdd, Ltau, status):
    """One chunk of steps for all episodes, blocks of LANES, split over Numba's thread count.

    ``geo`` is (n, 7) [a, cos alpha, sin alpha, d, theta, offset, prismatic];
    the rest as in :func:`armtrack.sim._numba._chunk`
    (parameters from :func:`from_packed`).  Each thread runs a
    contiguous range of blocks (the compiled driver releases the GIL); threads
    write disjoint episodes of ``x``, ``status`` and the logs.
    """
    kern = _kernel(geo.shape[0])
    B = x.shape[0]
    nblk = (B + LANES - 1) // LANES
    nt = max(1, min(nb.get_num_threads(), nblk))
    args = (k0, nsteps, N, x, geo, mdh, base, gravity, tuple(pin), pfric, tuple(cin), share, fcomp,
            ctype, Kp, Kd, tlim, (rq, rqd, rqdd), dt, log_every, qd_bound, (Lq, Lqd, Lqdd, Ltau),
            status)
    if nt == 1:
        kern(0, nblk, *args)
        return
    cuts = [nblk * t // nt for t in range(nt + 1)]
    futs = [_pool(nt).submit(kern, cuts[t], cuts[t + 1], *args) for t in range(nt)]
    for f in futs:
        f.result()
