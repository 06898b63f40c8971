"""Compiled law (:data:`armtrack._fused.LAW_SIG`) of computed torque plus a feedforward torque table.

``ComputedTorqueFeedforward`` (:mod:`armtrack.control.feedforward`) commands
``rnea(q, qd, qdd_d + Kd (qd_d - qd) + Kp (q_d - q)) + u_ff(j)`` over the
controller's model; the table lookup is done in Python when the reference is
packed (``ComputedTorqueFeedforward.fused_reference``), so the row is
``r = [q_d, qd_d, qdd_d, u_ff(j)]`` (4n) and ``G = [Kp (n), Kd (n)]``.
"""

from __future__ import annotations

import numba as nb

from armtrack.robot._dynamics_numba import _phys_rnea

__all__ = ["computed_torque_ff_law"]


@nb.njit(cache=True)
def computed_torque_ff_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """``u = rnea(q, qd, qdd_d + Kd (qd_d - qd) + Kp (q_d - q)) + u_ff`` (no model friction)."""
    n = q.shape[0]
    v = S[0:n]
    for i in range(n):
        v[i] = r[2 * n + i] + G[n + i] * (r[n + i] - qd[i]) + G[i] * (r[i] - q[i])
    _phys_rnea(Pc, n, mdh, q, qd, v, 0, 1.0, W, u)
    for i in range(n):
        u[i] += r[3 * n + i]


# The law calls robot/_dynamics_numba's kernels: recompile when that file changes.
from armtrack import _numba_cache  # noqa: E402
from armtrack.robot import _dynamics_numba as _dep_dyn  # noqa: E402

_numba_cache.guard(globals(), _dep_dyn)
