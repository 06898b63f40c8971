"""Task-space computed torque (seed 002, eq. 15) and its relatives.

The task is the tool *position* along selected world axes (``rows``, default
``(0, 1)`` = x, y of a planar arm); the task Jacobian ``J`` is the matching
rows of the geometric Jacobian and must be square (m = n).  With the
task-space model (seed 002 eq. 8)::

    Dx(q) xdd + Cx(q, qd) xd + Gx(q) = F,    tau = J(q)^T F

:class:`TaskSpaceCT` offers three laws (``form``), all batched over B
episodes, e = x_d - x, ed = xd_d - xd:

``"paper"`` (seed 002 eq. 15, PD plus model feed-forward)
    ``F = Kp e + Kd ed + Dx xdd_d + Cx xd_d + Gx``.  With the exact model the
    closed loop is ``Dx edd + (Cx + Kd) ed + Kp e = 0`` (eq. 17) and
    ``V = 1/2 ed^T Dx ed + 1/2 e^T Kp e`` (eq. 18) has
    ``Vdot = -ed^T Kd ed <= 0`` -- for tracking as well as regulation,
    because ``Dx_dot - 2 Cx`` is skew-symmetric.  (Eq. 20 of the paper prints
    ``ed^T Kp e``; the ``Kp`` terms actually cancel.)
``"linearizing"`` (exact feedback linearisation)
    ``F = Dx (xdd_d + Kd ed + Kp e) + Cx xd + Gx``: closed loop
    ``edd + Kd ed + Kp e = 0`` per axis.
``"passivity"`` (Slotine-Li form; the fixed-model core of the RBF law)
    ``r = ed + Lam e``, ``xd_r = xd_d + Lam e``, ``xdd_r = xdd_d + Lam ed``,
    ``F = Dx xdd_r + Cx xd_r + Gx + K r + Ks sgn(r)`` (``sgn`` replaced by
    ``tanh(r / smooth_eps)`` when ``smooth_eps`` is given).

References carry the desired tool position as a pose ``x_d`` (B, 4, 4) and
its twist ``xd_d``/``xdd_d`` (B, 6) (see :class:`armtrack.control.base.Reference`);
compact task coordinates (B, m) are accepted too.  :func:`task_reference`
builds a vectorised reference from a function of time.

Shapes: q, qd (B, n); gains scalar, (m,) or (B, m) (diagonal); command
``tau`` (B, n) joint torques (N m).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from armtrack._fused import FusedSetup
from armtrack.control import _task_space_numba
from armtrack.control.base import Controller, Measurement, Reference, as_gain, gain, register
from armtrack.reference import TaskReference, _check_rows, task_reference  # noqa: F401 (re-exported)
from armtrack.errors import InputError, NumericalError, SingularityError
from armtrack.robot import dynamics as _D
from armtrack.robot import kinematics as _kin

__all__ = ["TaskSpaceCT", "TaskSpaceCTParams", "TaskSpaceState", "TaskReference", "task_reference",
           "task_kinematics", "task_dynamics", "reference_task", "sgn", "singularity_error", "geometry_row",
           "FORMS", "SING_TOL"]

FORMS = ("paper", "linearizing", "passivity")

#: Smallest singular value of the task Jacobian below which :func:`task_dynamics`
#: (without damping) raises :class:`~armtrack.errors.SingularityError`.
SING_TOL = 1e-6


def reference_task(ref: Reference, rows, B: int):
    """Desired task position, velocity, acceleration (B, m) each from a Reference.

    ``x_d`` may be poses (B, 4, 4) or task coordinates (B, m); ``xd_d`` /
    ``xdd_d`` twists (B, 6) or (B, m); missing velocity / acceleration are 0.
    """
    (x_d,) = ref.require("x_d")
    m = len(rows)
    x_d = np.asarray(x_d, float)
    if x_d.shape[-2:] == (4, 4):
        x = x_d[..., :3, 3][..., list(rows)]
    elif x_d.shape[-1] == m:
        x = x_d
    else:
        raise InputError(f"expected x_d of shape (B, 4, 4) or (B, {m}), got {x_d.shape}", path="reference.x_d")

    def vel(v, name):
        if v is None:
            return np.zeros((B, m))
        v = np.asarray(v, float)
        if v.shape[-1] == 6:
            v = v[..., list(rows)]
        elif v.shape[-1] != m:
            raise InputError(f"expected {name} of shape (B, 6) or (B, {m}), got {v.shape}",
                             path=f"reference.{name}")
        return np.broadcast_to(v, (B, m))
    return np.broadcast_to(x, (B, m)), vel(ref.xd_d, "xd_d"), vel(ref.xdd_d, "xdd_d")


# ---------------------------------------------------------------------------
# Task-space model: a planar-2R fast path and the generic one
# ---------------------------------------------------------------------------
_PLANAR: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _is_planar2(robot, rows) -> bool:
    if tuple(rows) != (0, 1):
        return False
    try:
        return _PLANAR[robot]
    except (KeyError, TypeError):
        pass
    out = _planar2_geometry(robot)
    try:
        _PLANAR[robot] = out
    except TypeError:
        pass
    return out


def _planar2_geometry(robot) -> bool:
    if robot.n != 2 or robot.convention != "dh":
        return False
    if any(ln.is_prismatic or ln.alpha != 0.0 for ln in robot.links):
        return False
    return bool(np.array_equal(robot.base, np.eye(4)) and np.array_equal(robot.tool, np.eye(4)))


def _inv2(J):
    """Inverse of (B, 2, 2) matrices and their determinants."""
    det = J[..., 0, 0] * J[..., 1, 1] - J[..., 0, 1] * J[..., 1, 0]
    inv = np.empty_like(J)
    inv[..., 0, 0] = J[..., 1, 1]
    inv[..., 0, 1] = -J[..., 0, 1]
    inv[..., 1, 0] = -J[..., 1, 0]
    inv[..., 1, 1] = J[..., 0, 0]
    with np.errstate(divide="ignore", invalid="ignore"):    # singular J is reported by the caller
        return inv / det[..., None, None], det


def task_kinematics(robot, q, qd, rows=(0, 1)):
    """Task position, velocity, Jacobian and its derivative.

    Parameters
    ----------
    robot : Robot
    q, qd : (B, n)
    rows : position axes (m = n of them)

    Returns
    -------
    x, xd : (B, m)        tool position (m) and velocity (m/s) along ``rows``
    J, Jdot : (B, m, n)   rows of the world-axes geometric Jacobian
    """
    rows = _check_rows(rows)
    q = np.asarray(q, float)
    qd = np.asarray(qd, float)
    if len(rows) != robot.n:
        raise InputError(f"a square task Jacobian needs {robot.n} task rows, got {rows}", path="rows")
    if _is_planar2(robot, rows):
        a1, a2 = robot.links[0].a, robot.links[1].a
        t1 = q[..., 0] + robot.links[0].offset
        t12 = t1 + q[..., 1] + robot.links[1].offset
        c1, s1, c12, s12 = np.cos(t1), np.sin(t1), np.cos(t12), np.sin(t12)
        w1, w12 = qd[..., 0], qd[..., 0] + qd[..., 1]
        x = np.stack([a1 * c1 + a2 * c12, a1 * s1 + a2 * s12], axis=-1)
        J = np.empty(q.shape[:-1] + (2, 2))
        J[..., 0, 0] = -a1 * s1 - a2 * s12
        J[..., 0, 1] = -a2 * s12
        J[..., 1, 0] = a1 * c1 + a2 * c12
        J[..., 1, 1] = a2 * c12
        Jd = np.empty_like(J)
        Jd[..., 0, 0] = -a1 * c1 * w1 - a2 * c12 * w12
        Jd[..., 0, 1] = -a2 * c12 * w12
        Jd[..., 1, 0] = -a1 * s1 * w1 - a2 * s12 * w12
        Jd[..., 1, 1] = -a2 * s12 * w12
    else:
        T, J6 = _kin.fkine_jacobian(robot, q)
        x = T[..., :3, 3][..., list(rows)]
        J = J6[..., list(rows), :]
        Jd = _kin.jacobian_dot(robot, q, qd)[..., list(rows), :]
    xd = np.einsum("...ij,...j->...i", J, qd)
    return x, xd, J, Jd


def _joint_mcg(robot, inertials, q, qd):
    if robot.closed_form is not None:
        from armtrack.robot.closed_form import closed_form_mcg
        inr = inertials if inertials is not None else _D.inertials_of(robot)
        s = np.asarray(inr.closed_form_scale, float)
        if np.any(np.isnan(s)):
            raise InputError("a closed-form model cannot take different scale factors per link",
                             path="inertials.closed_form_scale")
        M, C, g = closed_form_mcg(robot, q, qd, payload=inr.payload_mass)
        M = M * s[..., None, None] + inr.motor[..., :, None] * np.eye(robot.n)
        return M, C * s[..., None, None], g * s[..., None]
    return (_D.mass_matrix(robot, q, inertials), _D.coriolis_matrix(robot, q, qd, inertials),
            _D.gravity_torque(robot, q, inertials))


def singularity_error(robot, b: int, q, sing_tol: float = SING_TOL) -> SingularityError:
    """The error of a singular task Jacobian in episode ``b`` at joint position ``q`` (n,)."""
    q = np.array(q, dtype=float)
    return SingularityError(f"task Jacobian of {robot.name} is singular in episode {b} "
                            f"(sigma_min < {sing_tol:g}) at q = {q}", state=q.copy())


def task_dynamics(robot, inertials, q, qd, J, Jd, damping=None, sing_tol: float = SING_TOL):
    """Task-space ``Dx, Cx (B, m, m)`` and ``Gx (B, m)`` (seed 002 eq. 8).

    ``Dx = J^-T M J^-1``, ``Cx = J^-T (C - M J^-1 Jdot) J^-1``, ``Gx = J^-T g``
    -- the same definitions as :func:`armtrack.robot.dynamics.task_space`
    (which is the reference this is tested against), computed from the
    given ``J, Jdot`` so kinematics are evaluated once per control tick.

    Raises
    ------
    SingularityError
        Smallest singular value of J below ``sing_tol`` (without damping).
    """
    n = J.shape[-1]
    if damping is None:
        if n == 2:
            Jinv, det = _inv2(J)
            # |det| / |J|_F is a lower bound of sigma_min (= |det| / sigma_max); only
            # when the bound is inconclusive is the SVD worth its cost.
            smin = np.abs(det) / np.maximum(np.linalg.norm(J, axis=(-2, -1)), 1e-300)
            if np.any(smin < sing_tol):
                smin = np.linalg.svd(J, compute_uv=False)[..., -1]
        else:
            smin = np.linalg.svd(J, compute_uv=False)[..., -1]
            Jinv = None
        bad = ~(smin >= sing_tol)
        if np.any(bad):
            b = int(np.argmax(bad.reshape(-1)))
            raise singularity_error(robot, b, np.asarray(q).reshape(-1, n)[b], sing_tol)
        if Jinv is None:
            Jinv = np.linalg.inv(J)
    else:
        lam = float(damping)
        if not lam > 0:
            raise InputError(f"expected damping > 0, got {damping}", path="damping")
        JT = np.swapaxes(J, -1, -2)
        Jinv = JT @ np.linalg.inv(J @ JT + lam * lam * np.eye(J.shape[-2]))
    M, C, g = _joint_mcg(robot, inertials, q, qd)
    JinvT = np.swapaxes(Jinv, -1, -2)
    MJi = M @ Jinv
    Dx = JinvT @ MJi
    Dx = 0.5 * (Dx + np.swapaxes(Dx, -1, -2))
    Cx = JinvT @ (C - MJi @ Jd) @ Jinv
    Gx = np.einsum("...ji,...j->...i", Jinv, g)
    if not (np.all(np.isfinite(Dx)) and np.all(np.isfinite(Cx)) and np.all(np.isfinite(Gx))):
        raise NumericalError(f"task-space model of {robot.name} is not finite")
    return Dx, Cx, Gx


def sgn(r, smooth_eps=None):
    """``sign(r)``, or ``tanh(r / smooth_eps)`` when ``smooth_eps`` is given (boundary layer)."""
    if smooth_eps is None:
        return np.sign(r)
    return np.tanh(r / smooth_eps)


def _mv(A, v):
    return np.einsum("...ij,...j->...i", A, v)


def _jt(J, F):
    return np.einsum("...ji,...j->...i", J, F)


# ---------------------------------------------------------------------------
# Fused-loop packing (armtrack._fused), shared with rbf_task_space
# ---------------------------------------------------------------------------
def geometry_row(robot) -> np.ndarray:
    """The geometry entries of the physical-chain packing of
    :func:`armtrack.robot._dynamics_numba.pack_params` (base, gravity, DH
    links; inertial entries 0), for the compiled task kinematics: a
    closed-form model's packed row carries no geometry."""
    from armtrack.robot._dynamics_numba import _HDR, _STRIDE
    g = np.zeros(_HDR + _STRIDE * robot.n)
    g[0:9] = robot.base[:3, :3].reshape(-1)
    g[9:12] = robot.base[:3, 3]
    g[12:15] = robot.gravity
    for i, ln in enumerate(robot.links):
        o = _HDR + _STRIDE * i
        g[o:o + 7] = [ln.a, np.cos(ln.alpha), np.sin(ln.alpha), ln.d, ln.theta, ln.offset,
                      float(ln.is_prismatic)]
    return g


def fused_common(robot, rows, smooth_eps, damping, check: bool) -> np.ndarray:
    """The common block of the task-space laws' ``G`` (layout in :mod:`armtrack.control._task_space_numba`)."""
    cf = robot.closed_form
    if cf is not None and cf.kind != "liu2link":
        raise InputError(f"the fused task-space laws read the liu2link closed form, not {cf.kind!r}",
                         path="controller_robot")
    head = [0.0 if smooth_eps is None else float(smooth_eps), 0.0 if damping is None else float(damping),
            SING_TOL, 0.0 if cf is None else 1.0, 1.0 if check else 0.0]
    return np.concatenate([head, np.asarray(rows, float), robot.tool[:3, 3], geometry_row(robot)])


def check_damping(damping):
    """The check ``task_dynamics`` makes of ``damping`` (None, or > 0)."""
    if damping is not None and not float(damping) > 0:
        raise InputError(f"expected damping > 0, got {damping}", path="damping")


def fused_task_rows(r: Reference, rows, ts, B: int) -> np.ndarray:
    """Reference rows ``[x_d, xd_d, xdd_d]`` along ``rows`` (ns, B', 3m), as :func:`reference_task` reads them."""
    (x_d,) = r.require("x_d")
    rows = list(rows)
    m, ns = len(rows), len(ts)
    X = np.asarray(x_d, float)
    if X.shape[-2:] == (4, 4):
        pos = X[..., :3, 3][..., rows]
    elif X.shape[-1] == m:
        pos = X
    else:
        raise InputError(f"expected x_d of shape (B, 4, 4) or (B, {m}), got {X.shape[1:]}", path="reference.x_d")

    def vel(v, name):
        if v is None:
            return np.zeros((ns, 1, m))
        v = np.asarray(v, float)
        if v.shape[-1] == 6:
            v = v[..., rows]
        elif v.shape[-1] != m:
            raise InputError(f"expected {name} of shape (B, 6) or (B, {m}), got {v.shape[1:]}",
                             path=f"reference.{name}")
        return v.reshape(ns, -1, m)
    parts = [pos.reshape(ns, -1, m), vel(r.xd_d, "xd_d"), vel(r.xdd_d, "xdd_d")]
    Br = max(p.shape[1] for p in parts)
    if Br not in (1, B) or any(p.shape[1] not in (1, Br) for p in parts):
        raise InputError(f"reference has {Br} episodes, the run {B}", path="reference")
    return np.concatenate([np.broadcast_to(p, (ns, Br, m)) for p in parts], axis=2)


# ---------------------------------------------------------------------------
# The controller
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TaskSpaceCTParams:
    """Parameters of :class:`TaskSpaceCT`.

    Attributes
    ----------
    Kp, Kd : scalar, (m,) or (B, m)
        Diagonal PD gains (N/m, N s/m) of forms ``"paper"`` and
        ``"linearizing"`` (for the latter: 1/s^2 and 1/s).  Seed 002 eq. 23:
        30 and 30.
    form : {"paper", "linearizing", "passivity"}
        See the module docstring.
    Lam, K, Ks : scalar, (m,) or (B, m)
        Form ``"passivity"``: sliding-variable slope (1/s), gain on r
        (N s/m) and robust gain (N).
    smooth_eps : float, optional
        Boundary layer (m/s) replacing ``sgn(r)`` by ``tanh(r / eps)``.
    rows : tuple of int
        Task axes (0, 1, 2 = world x, y, z); len(rows) == n.
    damping : float, optional
        Damped least-squares inverse of J instead of a singularity error.
    """

    Kp: object = gain(30.0)
    Kd: object = gain(30.0)
    form: str = "paper"
    Lam: object = gain(15.0)
    K: object = gain(30.0)
    Ks: object = gain(0.0)
    smooth_eps: float | None = None
    rows: tuple = (0, 1)
    damping: float | None = None


@dataclass(frozen=True, eq=False)
class TaskSpaceState:
    """Memoryless controller state: the model and the broadcast gains (B, m)."""

    robot: object
    inertials: object
    rows: tuple
    Kp: np.ndarray
    Kd: np.ndarray
    Lam: np.ndarray
    K: np.ndarray
    Ks: np.ndarray


@register("task_space_ct")
class TaskSpaceCT(Controller):
    """Task-space computed torque, ``tau = J^T F`` (seed 002 eq. 15 and relatives).

    The controller's ``robot`` / ``inertials`` are its model (possibly wrong);
    a payload carried by the plant is not known to it.
    """

    command_type = "torque"
    Params = TaskSpaceCTParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of TaskSpaceCTParams,
    #: on a physical-chain or liu2link model, the singularity error included (fused_error).
    FUSED_LAW = _task_space_numba.task_space_ct_law
    FUSED_FIELDS = frozenset({"Kp", "Kd", "form", "Lam", "K", "Ks", "smooth_eps", "rows", "damping"})
    FUSED_REFERENCE = ("x_d", "xd_d", "xdd_d")
    FUSED_CLOSED_FORMS = frozenset({"liu2link"})

    @staticmethod
    def fused_setup(params: TaskSpaceCTParams, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        st = TaskSpaceCT.init(params, robot, B, None, inertials)      # the same checks
        check_damping(params.damping)
        common = fused_common(robot, st.rows, params.smooth_eps, params.damping, params.damping is None)
        G = np.concatenate([st.Kp, st.Kd, st.Lam, st.K, st.Ks, np.full((B, 1), float(FORMS.index(params.form))),
                            np.broadcast_to(common, (B, len(common)))], axis=1)
        return FusedSetup(G, np.zeros((B, 1 + robot.n)), True)

    @staticmethod
    def fused_reference(params: TaskSpaceCTParams, r: Reference, ts, B: int, n: int) -> np.ndarray:
        return fused_task_rows(r, _check_rows(params.rows), ts, B)

    @staticmethod
    def fused_error(params: TaskSpaceCTParams, robot, Z, b: int, t: float):
        """The SingularityError of ``step`` when the law stopped episode b on a singular Jacobian."""
        return singularity_error(robot, b, Z[1:1 + robot.n]) if Z[0] != 0.0 else None

    @staticmethod
    def init(params: TaskSpaceCTParams, robot, B: int, rng, inertials=None) -> TaskSpaceState:
        if params.form not in FORMS:
            raise InputError(f"unknown form {params.form!r}; valid forms: {', '.join(FORMS)}", path="form")
        rows = _check_rows(params.rows)
        m = len(rows)
        if m != robot.n:
            raise InputError(f"{robot.name} has {robot.n} joints but the task has {m} rows {rows} "
                             "(a square task Jacobian is needed)", path="rows")
        if params.smooth_eps is not None and not params.smooth_eps > 0:
            raise InputError("expected smooth_eps > 0", path="smooth_eps")
        if inertials is None:
            inertials = _D.inertials_of(robot)
        g = {nm: as_gain(getattr(params, nm), B, m, nm) for nm in ("Kp", "Kd", "Lam", "K", "Ks")}
        return TaskSpaceState(robot=robot, inertials=inertials, rows=rows, **g)

    @staticmethod
    def step(params: TaskSpaceCTParams, state: TaskSpaceState, t, meas: Measurement, ref: Reference):
        B = meas.q.shape[0]
        x, xd, J, Jd = task_kinematics(state.robot, meas.q, meas.qd, state.rows)
        Dx, Cx, Gx = task_dynamics(state.robot, state.inertials, meas.q, meas.qd, J, Jd, params.damping)
        x_d, xd_d, xdd_d = reference_task(ref, state.rows, B)
        e, ed = x_d - x, xd_d - xd
        if params.form == "paper":
            F = state.Kp * e + state.Kd * ed + _mv(Dx, xdd_d) + _mv(Cx, xd_d) + Gx
        elif params.form == "linearizing":
            F = _mv(Dx, xdd_d + state.Kd * ed + state.Kp * e) + _mv(Cx, xd) + Gx
        else:
            r = ed + state.Lam * e
            F = (_mv(Dx, xdd_d + state.Lam * ed) + _mv(Cx, xd_d + state.Lam * e) + Gx + state.K * r
                 + state.Ks * sgn(r, params.smooth_eps))
        return _jt(J, F), state
