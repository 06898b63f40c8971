"""References: what a controller is asked to follow, in one place.

A **reference** is any object with ``sample(ts) -> Reference``, vectorised
over the times ``ts`` (K,), whose fields have shape (K, B', ...) with B' = 1
(shared by every episode) or B (one per episode).  ``ref(t)`` is the same at
one instant, fields (B', ...).  :func:`sample_reference` evaluates either
kind (a plain callable ``ref(t) -> Reference`` is sampled tick by tick).

=================  =======================  ==========================================
field              shape at one instant     meaning (units)
=================  =======================  ==========================================
``q_d``            (B, n)                   joint positions (rad / m)
``qd_d``           (B, n)                   joint velocities (rad/s / m/s)
``qdd_d``          (B, n)                   joint accelerations
``x_d``            (B, 4, 4)                tool pose in world coordinates (m)
``xd_d``           (B, 6)                   tool twist ``[v; omega]`` (m/s, rad/s)
``xdd_d``          (B, 6)                   its derivative
=================  =======================  ==========================================

Three kinds ship here:

* :class:`JointReference` (:func:`joint_reference` from knots or a function,
  :func:`constant_reference`): joint fields only.
* :class:`TaskReference` ``(fn, rows=None, q_fn=None)``: a tool-position path
  along world axes ``rows``, with an optional joint image ``q_fn`` for the
  joint fields (joint controllers read those, task-space controllers ignore
  them).
* :func:`ik_reference`: the joint image of a task reference by inverse
  kinematics, solved **once** on a time grid, warm-started and
  branch-continuous.  It is a pure function: sampling never changes the
  reference, so the reference that is logged after a run is exactly the one
  the controller saw.

The path generators of :mod:`armtrack.trajectory` (``Helix``, ``Circle``,
splines, ...) are not references: they return
:class:`~armtrack.trajectory.Kinematics` ``(p, v, a)``, and
:func:`task_reference_of` makes a :class:`TaskReference` of one.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from armtrack.errors import InputError

__all__ = ["Reference", "JointReference", "TaskReference", "joint_reference", "constant_reference",
           "task_reference", "task_reference_of", "ik_reference", "ik_path", "sample_reference"]

_FIELDS = ("q_d", "qd_d", "qdd_d", "x_d", "xd_d", "xdd_d")


@dataclass(frozen=True, eq=False)
class Reference:
    """Desired motion at one instant (fields (B, ...)) or at K instants ((K, B, ...)); every field optional.

    Attributes
    ----------
    q_d, qd_d, qdd_d : (B, n) ndarray or None
        Joint position (rad / m), velocity and acceleration.
    x_d : (B, 4, 4) ndarray or None
        Tool pose in world coordinates.
    xd_d, xdd_d : (B, 6) ndarray or None
        Tool twist ``[v; omega]`` and its derivative (world axes).
    """

    q_d: np.ndarray | None = None
    qd_d: np.ndarray | None = None
    qdd_d: np.ndarray | None = None
    x_d: np.ndarray | None = None
    xd_d: np.ndarray | None = None
    xdd_d: np.ndarray | None = None

    def require(self, *names: str) -> tuple:
        """The named fields, raising :class:`~armtrack.errors.InputError` if one is missing."""
        out = []
        for nm in names:
            v = getattr(self, nm)
            if v is None:
                raise InputError(f"this controller needs reference field {nm!r}", path=f"reference.{nm}")
            out.append(v)
        return tuple(out)

    def take(self, rows) -> "Reference":
        """The reference restricted to ``rows`` of its first axis (episodes, or times when sampled)."""
        return Reference(**{f.name: (None if getattr(self, f.name) is None
                                     else np.asarray(getattr(self, f.name))[rows])
                            for f in fields(self)})


def sample_reference(ref, ts) -> Reference:
    """Evaluate ``ref`` at times ``ts`` (K,): fields (K, B', ...).

    Uses ``ref.sample`` when the reference has it (one vectorised call);
    otherwise calls ``ref(t)`` at every time and stacks the fields that every
    call returned.
    """
    if hasattr(ref, "sample"):
        return ref.sample(ts)
    rs = [ref(float(t)) for t in np.atleast_1d(np.asarray(ts, float))]
    out = {}
    for name in _FIELDS:
        vals = [getattr(r, name) for r in rs]
        if all(v is not None for v in vals):
            out[name] = np.stack([np.asarray(v, float) for v in vals])
    return Reference(**out)


def _times(ts) -> np.ndarray:
    return np.atleast_1d(np.asarray(ts, float))


def _kbm(a, K: int, m: int | None, what: str) -> np.ndarray:
    """An array (K, m) or (K, B', m) as (K, B', m), with a clear error otherwise."""
    a = np.asarray(a, float)
    if a.ndim == 2:
        a = a[:, None]
    if a.ndim != 3 or a.shape[0] != K or (m is not None and a.shape[-1] != m):
        want = "m" if m is None else str(m)
        raise InputError(f"{what} must return arrays of shape (K, {want}) or (K, B, {want}) for K = {K} "
                         f"times, got {a.shape}", path="reference")
    return a


def _joint_sample(fn, ts) -> tuple:
    ts = _times(ts)
    arrs = [_kbm(a, len(ts), None, "a joint reference function") for a in fn(ts)]
    shape = np.broadcast_shapes(*(a.shape for a in arrs))
    return tuple(np.broadcast_to(a, shape) for a in arrs)


# ---------------------------------------------------------------------------
# Joint references
# ---------------------------------------------------------------------------
class JointReference:
    """A joint reference from a function vectorised over time.

    Parameters
    ----------
    fn : callable ts (K,) -> (q_d, qd_d, qdd_d)
        Each (K, n) or (K, B', n); B' is 1 (shared by all episodes) or B.
    """

    def __init__(self, fn):
        self.fn = fn

    def sample(self, ts) -> Reference:
        """Fields ``q_d``, ``qd_d``, ``qdd_d`` (K, B', n) at times ``ts`` (K,)."""
        q, qd, qdd = _joint_sample(self.fn, ts)
        return Reference(q_d=q, qd_d=qd, qdd_d=qdd)

    def __call__(self, t) -> Reference:
        return self.sample(np.array([float(t)])).take(0)


def joint_reference(t_knots=None, q_knots=None, fn=None, bc_type="clamped") -> JointReference:
    """Make a joint reference, from knots or from a function of time.

    From knots, a cubic spline through them, held constant outside their
    range: ``joint_reference(t_knots (K,), q_knots (K, n) or (K, B, n))``.
    From a function vectorised over ``t`` (K,) returning ``(q, qd, qdd)``
    of shape (K, n) or (K, B, n): ``joint_reference(fn=...)``.

    Parameters
    ----------
    t_knots : (K,) array_like, optional
        Strictly increasing knot times (s).
    q_knots : (K, n) or (K, B, n) array_like, optional
        Joint positions at the knots.
    fn : callable, optional
        ``fn(ts) -> (q, qd, qdd)`` instead of knots.
    bc_type : str
        scipy ``CubicSpline`` boundary condition; "clamped" = zero end velocity.
    """
    if fn is not None:
        return JointReference(fn)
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


# ---------------------------------------------------------------------------
# Task references
# ---------------------------------------------------------------------------
def _check_rows(rows) -> tuple:
    rows = tuple(int(r) for r in rows)
    if not rows or len(set(rows)) != len(rows) or any(r < 0 or r > 2 for r in rows):
        raise InputError(f"task rows must be distinct position axes in 0..2, got {rows}", path="rows")
    return rows


class TaskReference:
    """A tool-position reference along world axes, with an optional joint image.

    Parameters
    ----------
    fn : callable ts (K,) -> (x, xd, xdd)
        Desired tool coordinates (m), velocities (m/s) and accelerations
        (m/s^2) along ``rows``, each (K, m) or (K, B', m).
    rows : sequence of int, optional
        The world axes (0, 1, 2 = x, y, z) the m coordinates stand for.
        Default: ``(0, 1)`` when m = 2 and ``(0, 1, 2)`` when m = 3.
    q_fn : callable ts (K,) -> (q, qd, qdd), optional
        A joint reference for the same path (closed-form IK, or
        :func:`ik_reference`), each (K, n) or (K, B', n).  It fills the joint
        fields so that joint controllers can follow the path and the run log
        has joint errors too; task-space controllers ignore it.

    Notes
    -----
    ``sample(ts)`` returns a :class:`Reference` with ``x_d`` (K, B', 4, 4)
    (identity rotation, the desired position in the translation, axes not
    in ``rows`` 0), ``xd_d`` and ``xdd_d`` (K, B', 6) (``[v; 0]``) and, with
    ``q_fn``, ``q_d``, ``qd_d``, ``qdd_d`` (K, B', n).
    """

    def __init__(self, fn, rows=None, q_fn=None):
        self.fn, self.q_fn = fn, q_fn
        self.rows = None if rows is None else _check_rows(rows)

    def _rows_for(self, m: int) -> tuple:
        if self.rows is not None:
            return self.rows
        if m not in (2, 3):
            raise InputError(f"a task reference with {m} coordinates needs explicit rows (which world axes)",
                             path="rows")
        return tuple(range(m))

    def task(self, ts) -> tuple:
        """``(x, xd, xdd)``, each (K, B', m), at times ``ts`` (K,)."""
        ts = _times(ts)
        m = None if self.rows is None else len(self.rows)
        out = tuple(_kbm(a, len(ts), m, "a task reference function") for a in self.fn(ts))
        self._rows_for(out[0].shape[-1])
        return out

    def sample(self, ts) -> Reference:
        """All fields at times ``ts`` (K,): see the class notes for their shapes."""
        ts = _times(ts)
        x, xd, xdd = self.task(ts)
        rows = list(self._rows_for(x.shape[-1]))
        K, Bp, _ = x.shape
        T = np.zeros((K, Bp, 4, 4))
        T[..., 0, 0] = T[..., 1, 1] = T[..., 2, 2] = T[..., 3, 3] = 1.0
        V = np.zeros((K, Bp, 6))
        A = np.zeros((K, Bp, 6))
        T[..., rows, 3] = x
        V[..., rows] = xd
        A[..., rows] = xdd
        kw = {}
        if self.q_fn is not None:
            kw = dict(zip(("q_d", "qd_d", "qdd_d"), _joint_sample(self.q_fn, ts)))
        return Reference(x_d=T, xd_d=V, xdd_d=A, **kw)

    def __call__(self, t) -> Reference:
        return self.sample(np.array([float(t)])).take(0)


def task_reference(fn, rows=None, q_fn=None) -> TaskReference:
    """Make a :class:`TaskReference` from ``fn(ts) -> (x, xd, xdd)`` ((K, m) or (K, B, m))."""
    return TaskReference(fn, rows, q_fn)


def task_reference_of(path, rows=None, q_fn=None) -> TaskReference:
    """A :class:`TaskReference` from a path generator with ``sample(ts) -> Kinematics`` (e.g. ``Helix``)."""
    def fn(ts):
        k = path.sample(ts)
        return k.p, k.v, k.a
    return TaskReference(fn, rows, q_fn)


def ik_path(robot, P, q_prev) -> np.ndarray:
    """Branch-continuous IK along tool positions ``P`` (K, 3), starting next to ``q_prev`` (n,): (K, n).

    Chains with a closed form (planar 2R, 3R elbow) are solved for all
    samples at once, and at each sample the branch nearest the previous
    sample is kept, angles unwrapped so that the path never jumps by 2 pi.
    Other (redundant) chains continue the previous sample's solution by
    Gauss-Newton steps with the minimum-norm inverse of the position
    Jacobian, so that the path's derivative is ``J+ v``, the same joint
    rates :func:`ik_reference` feeds forward (an IK solver that re-solves
    each sample from scratch drifts in the null space and leaves ``q`` and
    ``qd`` inconsistent).  A sample the steps cannot reach falls back to
    Levenberg-Marquardt with restarts; an unreachable sample holds the
    previous configuration (the tracking error then shows it;
    :func:`ik_reference` reports it).
    """
    from armtrack.robot import ik as IK
    from armtrack.robot.kinematics import fkine_jacobian
    P = np.atleast_2d(np.asarray(P, float))
    K = P.shape[0]
    qs = np.empty((K, robot.n))
    q = np.asarray(q_prev, float)
    try:
        res = IK.ik_analytic(robot, P)
    except InputError:
        res = None
    if res is not None:
        ok = res.residual < 1e-9
        for i in range(K):                       # the branch choice is sequential by nature
            if np.any(ok[i]):
                d = np.where(ok[i], np.abs(IK._wrap(res.q[i] - q)).max(-1), np.inf)
                q = q + IK._wrap(res.q[i, int(np.argmin(d))] - q)
            qs[i] = q
        return qs
    for i in range(K):                           # continuation along the path: sequential by nature
        qt = q.copy()
        for _ in range(8):
            T, J = fkine_jacobian(robot, qt, backend="numba")      # ~25 us a call against ~400 us
            e = P[i] - T[:3, 3]
            if np.linalg.norm(e) < 1e-12:
                break
            Jp = J[:3]
            qt = qt + Jp.T @ np.linalg.solve(Jp @ Jp.T + 1e-12 * np.eye(3), e)
        if np.linalg.norm(e) < 1e-10 and np.abs(qt - q).max() < 0.5:
            q = qt
        else:
            r = IK.ik_lm(robot, P[i:i + 1], q0=q[None], restarts=3, respect_limits=False)
            if r.residual[0] < 1e-6:
                q = r.q[0]
        qs[i] = q
    return qs


def ik_reference(robot, task: TaskReference, ts, q_start, tol: float = 1e-6) -> TaskReference:
    """The task reference ``task`` with its joint image, by IK solved once on the time grid ``ts``.

    Parameters
    ----------
    robot : Robot
        The chain whose tool follows the path (positions only).
    task : TaskReference
        A path shared by all episodes (B' = 1), with 3 rows or 2 rows in the
        base plane (z = 0).
    ts : (K,) array_like
        Increasing times at which the IK is solved (the simulation ticks).
    q_start : (n,) array_like
        The configuration the first sample's branch is chosen next to.
    tol : float
        Largest tool-position residual (m) accepted; a larger one raises.

    Returns
    -------
    TaskReference
        The same path, with ``q_fn`` giving ``q_d`` from the IK solutions,
        ``qd_d = J+ v`` and ``qdd_d = d(J+ v)/dt = J+ (a - Jdot qd)`` plus,
        for a redundant chain, the null-space part
        ``(I - J+ J) Jdot^T (J J^T)^-1 v`` (J the position rows of the
        geometric Jacobian), so that ``qd_d`` and ``qdd_d`` are the
        derivatives of ``q_d``.  At the grid times these are exact; between
        them ``q`` is the cubic Hermite interpolant of ``(q, qd)`` and
        ``qd``, ``qdd`` are linear.  Outside the grid the end values are
        held.  Sampling has no side effect.

    Raises
    ------
    UnreachableError
        When the IK misses a grid point by more than ``tol``: the first such
        time, the position asked for and the residual.
    """
    from armtrack.errors import UnreachableError
    from armtrack.robot.kinematics import fkine_jacobian, jacobian_dot
    ts = np.asarray(ts, float)
    if ts.ndim != 1 or len(ts) < 1 or np.any(np.diff(ts) <= 0):
        raise InputError("expected increasing IK grid times (K,)", path="ts")
    x, xd, xdd = task.task(ts)
    if x.shape[1] != 1:
        raise InputError("ik_reference needs a path shared by all episodes (B' = 1)", path="reference")
    rows = task._rows_for(x.shape[-1])
    K = len(ts)
    p, v, a = (np.zeros((K, 3)) for _ in range(3))
    p[:, rows], v[:, rows], a[:, rows] = x[:, 0], xd[:, 0], xdd[:, 0]
    q = ik_path(robot, p, np.asarray(q_start, float))
    T, J = fkine_jacobian(robot, q)
    res = np.linalg.norm(T[:, :3, 3] - p, axis=-1)
    if np.any(res > tol):
        i = int(np.argmax(res > tol))
        raise UnreachableError(f"the task reference is out of reach at t = {ts[i]:.4g} s: position "
                               f"{np.round(p[i], 6).tolist()} m, IK residual {res[i]:.3g} m",
                               t=float(ts[i]), state=q[i])
    Jv = J[:, :3, :]
    Jp = np.linalg.pinv(Jv)
    qd = np.einsum("kij,kj->ki", Jp, v)
    Jd = jacobian_dot(robot, q, qd)[:, :3, :]
    qdd = np.einsum("kij,kj->ki", Jp, a - np.einsum("kij,kj->ki", Jd, qd))
    if robot.n > 3:
        # d/dt (J+ v) has a null-space part for a redundant chain: (I - J+ J) Jdot^T (J J^T)^-1 v.
        w = np.einsum("kji,kj->ki", Jp, qd)                   # (J J^T)^-1 v = J+^T J+ v
        u = np.einsum("kji,kj->ki", Jd, w)
        qdd = qdd + u - np.einsum("kij,kj->ki", Jp, np.einsum("kij,kj->ki", Jv, u))
    for arr in (q, qd, qdd):
        arr.setflags(write=False)

    def q_fn(t):
        t = _times(t)
        k = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, max(K - 2, 0))
        if K == 1:
            return (np.broadcast_to(q[0], (len(t), robot.n)), np.broadcast_to(qd[0], (len(t), robot.n)),
                    np.broadcast_to(qdd[0], (len(t), robot.n)))
        h = (ts[k + 1] - ts[k])[:, None]
        s = np.clip((t[:, None] - ts[k][:, None]) / h, 0.0, 1.0)
        on = np.isclose(s, 0.0, atol=1e-9) | np.isclose(s, 1.0, atol=1e-9)
        j = np.where(s[:, 0] > 0.5, k + 1, k)
        h00, h10, h01, h11 = (2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2)
        qi = h00 * q[k] + h10 * h * qd[k] + h01 * q[k + 1] + h11 * h * qd[k + 1]
        lin = lambda y: (1 - s) * y[k] + s * y[k + 1]                       # noqa: E731
        return (np.where(on, q[j], qi), np.where(on, qd[j], lin(qd)), np.where(on, qdd[j], lin(qdd)))

    out = TaskReference(task.fn, task.rows, q_fn)
    out.ik_times, out.ik_q = ts, q
    return out
