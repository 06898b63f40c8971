"""Compiled laws (:data:`armtrack._fused.LAW_SIG`) of the basic joint controllers.

One episode, one tick, scalar loops over the joints; the same math as
``PD.step`` and ``ComputedTorque.step`` of :mod:`armtrack.control.basic`
(tested equal to rounding through the fused loop).  The reference row is
``r = [q_d, qd_d, qdd_d]`` (3n); the model terms come from the robot kernels
of :mod:`armtrack.robot._dynamics_numba` over the controller's packed model.

``G`` layouts (per episode):

* PD: ``[Kp (n), Kd (n), gravity_comp]``
* computed torque: ``[Kp (n), Kd (n), friction mode]`` (0 none, 1 viscous +
  Coulomb ``sign``, the robot kernels' mode numbers)
* joint servo (PID on computed torque, the tracking pipeline's
  :class:`~armtrack.experiments.tracking_control.JointServo`):
  ``[omega, integral, i_limit, acc_ff]``; ``Z`` = the clamped integral (n)
"""

from __future__ import annotations

import numba as nb

from armtrack.robot._dynamics_numba import _phys_gravity, _phys_rnea

__all__ = ["pd_law", "computed_torque_law", "servo_law"]


@nb.njit(cache=True)
def pd_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """``u = Kp (q_d - q) + Kd (qd_d - qd) [+ g(q)]``."""
    n = q.shape[0]
    for i in range(n):
        u[i] = G[i] * (r[i] - q[i]) + G[n + i] * (r[n + i] - qd[i])
    if G[2 * n] != 0.0:
        g = S[0:n]
        _phys_gravity(Pc, n, mdh, q, W, g)
        for i in range(n):
            u[i] += g[i]


@nb.njit(cache=True)
def computed_torque_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """``u = rnea(q, qd, qdd_d + Kd (qd_d - qd) + Kp (q_d - q))`` (+ the model's friction)."""
    n = q.shape[0]
    v = S[0:n]
    for i in range(n):
        v[i] = r[2 * n + i] + G[n + i] * (r[n + i] - qd[i]) + G[i] * (r[i] - q[i])
    _phys_rnea(Pc, n, mdh, q, qd, v, int(G[2 * n]), 1.0, W, u)


@nb.njit(cache=True)
def servo_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """``u = rnea(q, qd, [qdd_d] + 3w² e + 3w ė + w³ clip(∫e))``, no friction; the integral advanced by h first."""
    n = q.shape[0]
    w, use_i, lim, ff = G[0], G[1] != 0.0, G[2], G[3] != 0.0
    v = S[0:n]
    for i in range(n):
        e = r[i] - q[i]
        vi = 3.0 * w * w * e + 3.0 * w * (r[n + i] - qd[i])
        if use_i:
            Z[i] = min(max(Z[i] + e * h, -lim), lim)
            vi += w * w * w * Z[i]
        if ff:
            vi += r[2 * n + i]
        v[i] = vi
    _phys_rnea(Pc, n, mdh, q, qd, v, 0, 1.0, W, u)


# The laws call robot/_dynamics_numba's kernels: recompile when that file changes.
from armtrack import _numba_cache  # noqa: E402
from armtrack.robot import _dynamics_numba as _dep_dyn  # noqa: E402

_numba_cache.guard(globals(), _dep_dyn)
