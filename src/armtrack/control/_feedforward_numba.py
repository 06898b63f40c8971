"""Compiled law (:data:`armtrack._fused.LAW_SIG`) of computed torque plus a feedforward torque table.

``ComputedTorqueFeedforward`` (:mod:`armtrack.control.feedforward`) commands
``rnea(q, qd, qdd_d + Kd (qd_d - qd) + Kp (q_d - q)) + u_ff(j)`` over the
controller's model; the table lookup is done in Python when the reference is
packed (``ComputedTorqueFeedforward.fused_reference``), so the row is
``r = [q_d, qd_d, qdd_d, u_ff(j)]`` (4n) and ``G = [Kp (n), Kd (n), 0]`` (the
computed-torque layout, friction mode 0: no model friction).
"""

from __future__ import annotations

import numba as nb

from armtrack.control._basic_numba import computed_torque_law

__all__ = ["computed_torque_ff_law"]


@nb.njit(cache=True)
def computed_torque_ff_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """``u = rnea(q, qd, qdd_d + Kd (qd_d - qd) + Kp (q_d - q)) + u_ff``: the computed-torque law plus the table."""
    n = q.shape[0]
    computed_torque_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u)
    for i in range(n):
        u[i] += r[3 * n + i]


# The law calls control/_basic_numba's law (and through it the robot kernels): recompile when they change.
from armtrack import _numba_cache  # noqa: E402
from armtrack.control import _basic_numba as _dep_basic  # noqa: E402
from armtrack.robot import _dynamics_numba as _dep_dyn  # noqa: E402

_numba_cache.guard(globals(), _dep_basic, _dep_dyn)
