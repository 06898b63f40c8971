"""Compiled law (:data:`armtrack._fused.LAW_SIG`) of the ILC feedforward player.

``ILCFeedforward`` plays ``q_d(t) + u(j)`` with ``j = min(round(t / period),
K - 1)``; the table lookup is done in Python when the reference is packed
(``ILCFeedforward.fused_reference``), so the row is ``r = [q_d, u(j)]`` (2n)
and the law only adds.
"""

from __future__ import annotations

import numba as nb

__all__ = ["ilc_feedforward_law"]


@nb.njit(cache=True)
def ilc_feedforward_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """Position command ``q_d + u_ff``."""
    n = q.shape[0]
    for i in range(n):
        u[i] = r[i] + r[n + i]
