"""Joint-space references for the simulator: ``ref(t) -> Reference``.

A reference is any callable ``ref(t: float) -> Reference`` whose fields have
a leading episode axis (B, ...) or broadcast to it ((1, n) is fine).  The
helpers here also offer ``sample(ts) -> Reference`` with fields (K, B', n)
for K times at once, which the simulator uses to evaluate references in
vectorised chunks instead of one Python call per tick.
"""

from __future__ import annotations

import numpy as np

from armtrack.control.base import Reference
from armtrack.errors import InputError

__all__ = ["JointReference", "joint_reference", "constant_reference", "sample_reference"]


class JointReference:
    """A joint reference from a vectorised function or from knots.

    Parameters
    ----------
    fn : callable ts (K,) -> (q_d, qd_d, qdd_d), each (K, B', n)
        Vectorised over times; B' is 1 (shared by all episodes) or B.
    """

    def __init__(self, fn):
        self.fn = fn

    def sample(self, ts) -> Reference:
        ts = np.atleast_1d(np.asarray(ts, float))
        q, qd, qdd = self.fn(ts)
        return Reference(q_d=q, qd_d=qd, qdd_d=qdd)

    def __call__(self, t) -> Reference:
        q, qd, qdd = self.fn(np.array([float(t)]))
        return Reference(q_d=q[0], qd_d=qd[0], qdd_d=qdd[0])


def joint_reference(t_knots=None, q_knots=None, fn=None, bc_type="clamped") -> JointReference:
    """Make a joint reference.

    Either from knots (cubic spline through them, held constant outside)::

        joint_reference(t_knots (K,), q_knots (K, n) or (K, B, n))

    or from a function of time, vectorised over ``t`` (K,) and returning
    ``(q, qd, qdd)`` of shape (K, n) or (K, B, n)::

        joint_reference(fn=lambda t: (q, qd, qdd))

    Parameters
    ----------
    bc_type : str
        scipy ``CubicSpline`` boundary condition; "clamped" = zero end velocity.
    """
    if fn is not None:
        def f(ts):
            arrs = [np.asarray(a, float) for a in fn(ts)]
            arrs = [a[:, None] if a.ndim == 2 else a for a in arrs]
            shape = np.broadcast_shapes(*(a.shape for a in arrs))
            return tuple(np.broadcast_to(a, shape) for a in arrs)
        return JointReference(f)
    t_knots = np.asarray(t_knots, float)
    q_knots = np.asarray(q_knots, float)
    if t_knots.ndim != 1 or len(t_knots) < 2 or np.any(np.diff(t_knots) <= 0):
        raise InputError("expected at least 2 strictly increasing knot times", path="t_knots")
    if q_knots.ndim not in (2, 3) or q_knots.shape[0] != len(t_knots):
        raise InputError(f"expected q_knots of shape ({len(t_knots)}, n) or ({len(t_knots)}, B, n), "
                         f"got {q_knots.shape}", path="q_knots")
    if q_knots.ndim == 2:
        q_knots = q_knots[:, None]
    from scipy.interpolate import CubicSpline          # lazy: 0.5 s of imports most runs never need
    sp = CubicSpline(t_knots, q_knots, axis=0, bc_type=bc_type)
    d1, d2 = sp.derivative(1), sp.derivative(2)
    t0, t1 = t_knots[0], t_knots[-1]

    def f(ts):
        tc = np.clip(ts, t0, t1)
        inside = ((ts >= t0) & (ts <= t1))[:, None, None]
        return sp(tc), np.where(inside, d1(tc), 0.0), np.where(inside, d2(tc), 0.0)
    return JointReference(f)


def constant_reference(q_d) -> JointReference:
    """Hold ``q_d`` ((n,) or (B, n)) with zero velocity and acceleration."""
    q_d = np.asarray(q_d, float)
    q_d = q_d[None] if q_d.ndim == 1 else q_d

    def f(ts):
        q = np.broadcast_to(q_d, (len(ts),) + q_d.shape)
        return q, np.zeros_like(q), np.zeros_like(q)
    return JointReference(f)


def sample_reference(ref, ts) -> Reference:
    """Evaluate ``ref`` at times ``ts`` (K,): fields (K, B', ...) (vectorised when possible)."""
    if hasattr(ref, "sample"):
        return ref.sample(ts)
    rs = [ref(float(t)) for t in ts]
    out = {}
    for name in ("q_d", "qd_d", "qdd_d", "x_d", "xd_d", "xdd_d"):
        vals = [getattr(r, name) for r in rs]
        if all(v is not None for v in vals):
            out[name] = np.stack([np.asarray(v, float) for v in vals])
    return Reference(**out)
