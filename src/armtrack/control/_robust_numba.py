"""Compiled laws (:data:`armtrack._fused.LAW_SIG`) of the joint-space baselines.

One episode, one tick; the same math as the ``step`` of each family in
:mod:`armtrack.control.robust` (tested equal to rounding through the fused
loop).  The reference row is ``r = [q_d, qd_d, qdd_d]`` (3n).

The model part of sliding mode and adaptive robust control,
``M(q) qdd_r + C(q, qd) qd_r + g(q)`` with the Christoffel ``C``, takes three
Newton-Euler passes and no matrix: ``rnea(q, 0, qdd_r)`` gives
``M qdd_r + g``, and because the velocity term ``h(v) = rnea(q, v, 0) - g`` is
the quadratic form whose polarisation is ``C(q, a) b``,
``C(q, qd) qd_r = (h(qd + qd_r) - h(qd - qd_r)) / 4`` (gravity cancels).

``G`` / ``Z`` layouts (per episode, n joints):

=================  ==========================================  ===============
family             G                                           Z
=================  ==========================================  ===============
pid                Kp, Ki, Kd (n each), i_limit, gravity_comp  integral (n)
sliding_mode       Lambda, KD, K (n each), phi                 --
adaptive_robust    Lambda, KD, gamma (n each), sigma, phi,     rho (n)
                   rho_max
adrc               omega_c, omega_o, b0 (n each), b0 from the  z1, z2, z3,
                   model (flag)                                u_prev, b0 (n
                                                               each), started
adrc_velocity      omega_c, omega_o, b0 (n each)               z1, z2,
                                                               u_prev (n each),
                                                               started
joint_angle_comp.  Kc, Ki, Tv (n each), i_limit                integral (n)
=================  ==========================================  ===============
"""

from __future__ import annotations

import numba as nb
import numpy as np

from armtrack.robot._dynamics_numba import _phys_gravity, _phys_mass, _phys_rnea

__all__ = ["pid_law", "sliding_mode_law", "adaptive_robust_law", "adrc_law", "adrc_velocity_law",
           "joint_angle_compensation_law"]


@nb.njit(cache=True, inline="always")
def _clamped_integral(Z, i, e, h, lim):
    """Advance the integral of joint i by ``e h`` and clamp it to ``±lim`` (anti-windup); return it."""
    Z[i] = min(max(Z[i] + e * h, -lim), lim)
    return Z[i]


@nb.njit(cache=True)
def pid_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """``u = Kp e + Ki clip(∫e) + Kd ė [+ g(q)]``, the integral advanced by ``h`` first."""
    n = q.shape[0]
    for i in range(n):
        e = r[i] - q[i]
        u[i] = G[i] * e + G[n + i] * _clamped_integral(Z, i, e, h, G[3 * n]) + G[2 * n + i] * (r[n + i] - qd[i])
    if G[3 * n + 1] != 0.0:
        g = S[0:n]
        _phys_gravity(Pc, n, mdh, q, W, g)
        for i in range(n):
            u[i] += g[i]


@nb.njit(cache=True)
def _slotine_li(q, qd, r, lam, Pc, mdh, W, S, tau0):
    """Sliding variable ``s`` (returned, a view of S) and ``tau0 = M qdd_r + C qd_r + g``."""
    n = q.shape[0]
    s, qd_r, qdd_r = S[0:n], S[n:2 * n], S[2 * n:3 * n]
    vp, vm, zero, a, b = S[3 * n:4 * n], S[4 * n:5 * n], S[5 * n:6 * n], S[6 * n:7 * n], S[7 * n:8 * n]
    for i in range(n):
        e = r[i] - q[i]
        ed = r[n + i] - qd[i]
        s[i] = ed + lam[i] * e
        qd_r[i] = r[n + i] + lam[i] * e
        qdd_r[i] = r[2 * n + i] + lam[i] * ed
        vp[i] = qd[i] + qd_r[i]
        vm[i] = qd[i] - qd_r[i]
        zero[i] = 0.0
    _phys_rnea(Pc, n, mdh, q, zero, qdd_r, 0, 1.0, W, tau0)
    _phys_rnea(Pc, n, mdh, q, vp, zero, 0, 1.0, W, a)
    _phys_rnea(Pc, n, mdh, q, vm, zero, 0, 1.0, W, b)
    for i in range(n):
        tau0[i] += 0.25 * (a[i] - b[i])
    return s


@nb.njit(cache=True)
def sliding_mode_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """Slotine-Li: ``u = M qdd_r + C qd_r + g + KD s + K sat(s / phi)`` (``sign`` if phi <= 0)."""
    n = q.shape[0]
    phi = G[3 * n]
    s = _slotine_li(q, qd, r, G[0:n], Pc, mdh, W, S, u)
    for i in range(n):
        sw = np.sign(s[i]) if phi <= 0.0 else min(max(s[i] / phi, -1.0), 1.0)
        u[i] += G[n + i] * s[i] + G[2 * n + i] * sw


@nb.njit(cache=True)
def adaptive_robust_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """Sliding mode with ``rho' = gamma (|s| - sigma rho)``, rho clipped to [0, rho_max]."""
    n = q.shape[0]
    sigma, phi, rho_max = G[3 * n], G[3 * n + 1], G[3 * n + 2]
    s = _slotine_li(q, qd, r, G[0:n], Pc, mdh, W, S, u)
    for i in range(n):
        rho = Z[i] + h * G[2 * n + i] * (abs(s[i]) - sigma * Z[i])
        rho = min(max(rho, 0.0), rho_max)
        Z[i] = rho
        u[i] += G[n + i] * s[i] + rho * min(max(s[i] / phi, -1.0), 1.0)


@nb.njit(cache=True)
def adrc_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """Linear ADRC: forward-Euler ESO over ``h`` driven by the previous command, then the law.

    At the first tick (``Z[5n]`` flags it) the observer starts at the
    measurement and, when ``G[3n]`` asks for it, ``b0 = 1 / diag M(q)`` of the
    model is taken there, as ``step`` does.
    """
    n = q.shape[0]
    if Z[5 * n] == 0.0:
        Z[5 * n] = 1.0
        if G[3 * n] != 0.0:
            M = S[0:n * n].reshape((n, n))
            _phys_mass(Pc, n, mdh, q, W, M)
            for i in range(n):
                Z[4 * n + i] = 1.0 / M[i, i]
        else:
            for i in range(n):
                Z[4 * n + i] = G[2 * n + i]
        for i in range(n):
            Z[i], Z[n + i], Z[2 * n + i], Z[3 * n + i] = q[i], qd[i], 0.0, 0.0
    else:
        for i in range(n):
            wo, b0 = G[n + i], Z[4 * n + i]
            z1, z2, z3 = Z[i], Z[n + i], Z[2 * n + i]
            ey = q[i] - z1
            Z[i] = z1 + h * (z2 + 3 * wo * ey)
            Z[n + i] = z2 + h * (z3 + b0 * Z[3 * n + i] + 3 * wo ** 2 * ey)
            Z[2 * n + i] = z3 + h * (wo ** 3 * ey)
    for i in range(n):
        wc = G[i]
        ui = (wc ** 2 * (r[i] - Z[i]) + 2 * wc * (r[n + i] - Z[n + i]) + r[2 * n + i] - Z[2 * n + i]) / Z[4 * n + i]
        Z[3 * n + i] = ui
        u[i] = ui


@nb.njit(cache=True)
def adrc_velocity_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """First-order ADRC (velocity command): ESO on (q, f), then ``u = (wc (q_d - z1) + qd_d - z2) / b0``.

    The observer starts at the first measured q (``Z[3n]`` flags it).
    """
    n = q.shape[0]
    start = Z[3 * n] == 0.0
    Z[3 * n] = 1.0
    for i in range(n):
        wc, wo, b0 = G[i], G[n + i], G[2 * n + i]
        if start:
            Z[i], Z[n + i], Z[2 * n + i] = q[i], 0.0, 0.0
        else:
            z1, z2 = Z[i], Z[n + i]
            ey = q[i] - z1
            Z[i] = z1 + h * (z2 + b0 * Z[2 * n + i] + 2 * wo * ey)
            Z[n + i] = z2 + h * (wo ** 2 * ey)
        ui = (wc * (r[i] - Z[i]) + r[n + i] - Z[n + i]) / b0
        Z[2 * n + i] = ui
        u[i] = ui


@nb.njit(cache=True)
def joint_angle_compensation_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """Position command ``q_d + Kc e + Ki clip(∫e) + Tv qd_d``."""
    n = q.shape[0]
    for i in range(n):
        e = r[i] - q[i]
        u[i] = r[i] + G[i] * e + G[n + i] * _clamped_integral(Z, i, e, h, G[3 * n]) + G[2 * n + i] * r[n + i]


# The laws call robot/_dynamics_numba's kernels: recompile when that file changes.
from armtrack import _numba_cache  # noqa: E402
from armtrack.robot import _dynamics_numba as _dep_dyn  # noqa: E402

_numba_cache.guard(globals(), _dep_dyn)
