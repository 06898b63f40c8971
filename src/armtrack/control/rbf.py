"""RBF neural-network adaptive control in task space (Ge, Hang & Woon 1997; Liu's
textbook form; seed 002 eqs. 9-14).

With e = x_d - x, ``xd_r = xd_d + Lam e``, ``xdd_r = xdd_d + Lam ed`` and
``r = ed + Lam e`` (seed 002 eqs. 12-14), the control law is::

    F = D^ xdd_r + C^ xd_r + G^ + K r + Ks sgn(r),        tau = J^T F

where every element of D^, C^ (m x m) and G^ (m) is a Gaussian RBF network
(seed 002 eqs. 9-11)::

    D^_kj = theta_kj . xi(z_D),   C^_kj = alpha_kj . xi(z_C),   G^_k = beta_k . eta(z_D)
    xi_h(z) = exp(-|z - c_h|^2 / b_h^2)

(``z_D`` = task position x, ``z_C`` = (x, xd) by default -- Liu's choice; or
the joint state with ``inputs="joint"``), optionally added to a nominal model
(``use_model``: D^ = Dx_model + network, ...), so the networks learn the
model error only.  The weights follow the Lyapunov-derived laws (with
``V = 1/2 r^T Dx r + 1/2 sum theta~^T Gamma^-1 theta~ + ...``)::

    theta_kj' = Gamma_D xi(z_D) xdd_rj r_k
    alpha_kj' = Gamma_C xi(z_C) xd_rj r_k
    beta_k'   = Gamma_G eta(z_D) r_k

which give ``Vdot = -r^T K r - Ks |r|_1 + (approximation error) r``.

The weights are the controller state (shapes (B, m, m, H), (B, m, m, H),
(B, m, H)); they are integrated by explicit Euler over the control period:
at tick k the derivative computed at tick k-1 is applied over
``t_k - t_{k-1}``, then the command uses the updated weights.  Everything is
batched over B episodes and deterministic (no randomness is used).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from armtrack._fused import FusedSetup
from armtrack.control import _task_space_numba
from armtrack.control.base import Controller, Measurement, Reference, as_gain, gain, register
from armtrack.control.task_space import (_check_rows, _jt, _mv, check_damping, fused_common, fused_task_rows,
                                         reference_task, sgn, singularity_error, task_dynamics,
                                         task_kinematics)
from armtrack.errors import InputError
from armtrack.robot import dynamics as _D

__all__ = ["RBFTaskSpace", "RBFTaskSpaceParams", "RBFState", "gaussian_features", "LIU_POS_CENTERS",
           "LIU_VEL_CENTERS"]

LIU_POS_CENTERS = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75)
LIU_VEL_CENTERS = (-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5)


def gaussian_features(z, centers, width):
    """Gaussian RBF outputs ``exp(-|z - c_h|^2 / b_h^2)``.

    Parameters
    ----------
    z : (B, d)
    centers : (H, d)
    width : scalar or (H,)

    Returns
    -------
    (B, H)
    """
    d2 = np.sum((z[:, None, :] - centers[None]) ** 2, axis=-1)
    return np.exp(-d2 / np.square(width))


def _centers(c, d, name):
    c = np.asarray(c, float)
    if c.ndim == 1:
        c = np.repeat(c[:, None], d, axis=1)          # the same value on every input axis (Liu)
    if c.ndim != 2 or c.shape[1] != d or c.shape[0] < 1 or not np.all(np.isfinite(c)):
        raise InputError(f"expected centres of shape (H,) or (H, {d}), got {np.shape(c)}", path=name)
    return c


def _per_episode(v, B, name, positive=False):
    a = np.asarray(v, float)
    if a.ndim == 0:
        a = np.full(B, float(a))
    if a.shape != (B,) or not np.all(np.isfinite(a)) or np.any(a < 0) or (positive and np.any(a <= 0)):
        raise InputError(f"expected a {'positive' if positive else 'non-negative'} scalar or ({B},) array, "
                         f"got {np.shape(v)}", path=name)
    return a


@dataclass(frozen=True, eq=False)
class RBFTaskSpaceParams:
    """Parameters of :class:`RBFTaskSpace` (defaults: Liu's textbook example).

    Attributes
    ----------
    Lam, K, Ks : scalar, (m,) or (B, m)
        Slope of r (1/s), gain on r (N s/m) and robust gain (N).
    smooth_eps : float, optional
        Replace ``sgn(r)`` by ``tanh(r / smooth_eps)`` (m/s).
    gamma_D, gamma_C, gamma_G : scalar or (B,)
        Adaptation gains of the D, C and G networks (0 freezes a network).
    centers_pos : (H,) or (H, m)
        Centres of the D and G networks over their input (a 1-D list is used
        on every input axis).  Default 0.25:0.25:1.75.
    centers_vel : (H,) or (H, m)
        Velocity part of the C network's centres (its input is (pos, vel));
        default -1.5:0.5:1.5.  Must have as many nodes as ``centers_pos``.
    width : scalar or (H,)
        Gaussian width b (default 10).
    inputs : {"task", "joint"}
        Network inputs: task (x, xd) or joint (q, qd) coordinates.
    use_model : bool or (B,) bool
        Add the controller's model (Dx, Cx, Gx) to the networks' output.
    rows : tuple of int
        Task axes; len(rows) == n.
    damping : float, optional
        Damped inverse of J in the nominal model.
    """

    Lam: object = gain(15.0)
    K: object = gain(30.0)
    Ks: object = gain(0.5)
    smooth_eps: float | None = None
    gamma_D: object = 2.0
    gamma_C: object = 0.5
    gamma_G: object = 5.0
    centers_pos: object = LIU_POS_CENTERS
    centers_vel: object = LIU_VEL_CENTERS
    width: object = 10.0
    inputs: str = "task"
    use_model: object = False
    rows: tuple = (0, 1)
    damping: float | None = None


@dataclass(frozen=True, eq=False)
class RBFState:
    """Controller state.

    Attributes
    ----------
    robot, inertials : the controller's model
    rows : tuple
    Lam, K, Ks : (B, m)
    gD, gC, gG : (B,)  adaptation gains
    cD : (H, m), cC : (H, 2m) centres; width : (H,)
    use_model : (B,) bool
    WD, WC : (B, m, m, H);  WG : (B, m, H)   network weights
    dW : tuple of the three weight derivatives of the last tick (or None)
    t_prev : float or None   time of the last tick
    """

    robot: object
    inertials: object
    rows: tuple
    Lam: np.ndarray
    K: np.ndarray
    Ks: np.ndarray
    gD: np.ndarray
    gC: np.ndarray
    gG: np.ndarray
    cD: np.ndarray
    cC: np.ndarray
    width: np.ndarray
    use_model: np.ndarray
    WD: np.ndarray
    WC: np.ndarray
    WG: np.ndarray
    dW: tuple | None = None
    t_prev: float | None = None


@register("rbf_task_space")
class RBFTaskSpace(Controller):
    """Adaptive RBF-network task-space controller (see module docstring)."""

    command_type = "torque"
    Params = RBFTaskSpaceParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of RBFTaskSpaceParams
    #: (the weights and their last derivative are the law's state Z, integrated as ``step`` does),
    #: on a physical-chain or liu2link model, the singularity error included (fused_error).
    FUSED_LAW = _task_space_numba.rbf_task_space_law
    FUSED_FIELDS = frozenset({"Lam", "K", "Ks", "smooth_eps", "gamma_D", "gamma_C", "gamma_G", "centers_pos",
                              "centers_vel", "width", "inputs", "use_model", "rows", "damping"})
    FUSED_REFERENCE = ("x_d", "xd_d", "xdd_d")
    FUSED_CLOSED_FORMS = frozenset({"liu2link"})

    @staticmethod
    def fused_setup(params: RBFTaskSpaceParams, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        st = RBFTaskSpace.init(params, robot, B, None, inertials)    # the same checks
        use = st.use_model.any()
        if use:
            check_damping(params.damping)          # as task_dynamics, called only with a model
        n, H = robot.n, st.cD.shape[0]
        # ``step`` tests the Jacobian of every episode when any episode uses the model.
        common = fused_common(robot, st.rows, params.smooth_eps, params.damping, use and params.damping is None)
        tail = np.concatenate([common, st.cD.reshape(-1), st.cC.reshape(-1), st.width])
        head = np.stack([st.gD, st.gC, st.gG, st.use_model.astype(float),
                         np.full(B, 1.0 if params.inputs == "joint" else 0.0), np.full(B, float(H))], axis=1)
        G = np.concatenate([st.Lam, st.K, st.Ks, head, np.broadcast_to(tail, (B, len(tail)))], axis=1)
        NW = 2 * n * n * H + n * H                 # weights; then their derivatives, features, flag, q
        return FusedSetup(G, np.zeros((B, 2 * NW + 2 * H + 1 + n)), use)

    @staticmethod
    def fused_reference(params: RBFTaskSpaceParams, r: Reference, ts, B: int, n: int) -> np.ndarray:
        return fused_task_rows(r, _check_rows(params.rows), ts, B)

    @staticmethod
    def fused_error(params: RBFTaskSpaceParams, robot, Z, b: int, t: float):
        """The SingularityError of ``step`` when the law stopped episode b on a singular Jacobian."""
        n = robot.n
        f = len(Z) - 1 - n
        return singularity_error(robot, b, Z[f + 1:f + 1 + n]) if Z[f] != 0.0 else None

    @staticmethod
    def init(params: RBFTaskSpaceParams, robot, B: int, rng, inertials=None) -> RBFState:
        rows = _check_rows(params.rows)
        m = len(rows)
        if m != robot.n:
            raise InputError(f"{robot.name} has {robot.n} joints but the task has {m} rows {rows}", path="rows")
        if params.inputs not in ("task", "joint"):
            raise InputError(f"expected inputs 'task' or 'joint', got {params.inputs!r}", path="inputs")
        if params.smooth_eps is not None and not params.smooth_eps > 0:
            raise InputError("expected smooth_eps > 0", path="smooth_eps")
        cD = _centers(params.centers_pos, m, "centers_pos")
        cV = _centers(params.centers_vel, m, "centers_vel")
        H = cD.shape[0]
        if cV.shape[0] != H:
            raise InputError(f"centers_vel has {cV.shape[0]} nodes, centers_pos {H}", path="centers_vel")
        width = np.broadcast_to(np.asarray(params.width, float), (H,)).copy()
        if not np.all(np.isfinite(width)) or np.any(width <= 0):
            raise InputError("expected positive widths", path="width")
        use = np.broadcast_to(np.asarray(params.use_model, bool), (B,)).copy()
        if use.any() and inertials is None:
            inertials = _D.inertials_of(robot)
        g = {nm: as_gain(getattr(params, nm), B, m, nm) for nm in ("Lam", "K", "Ks")}
        return RBFState(robot=robot, inertials=inertials, rows=rows, **g,
                        gD=_per_episode(params.gamma_D, B, "gamma_D"),
                        gC=_per_episode(params.gamma_C, B, "gamma_C"),
                        gG=_per_episode(params.gamma_G, B, "gamma_G"),
                        cD=cD, cC=np.concatenate([cD, cV], axis=1), width=width, use_model=use,
                        WD=np.zeros((B, m, m, H)), WC=np.zeros((B, m, m, H)), WG=np.zeros((B, m, H)))

    @staticmethod
    def estimates(params: RBFTaskSpaceParams, state: RBFState, meas: Measurement):
        """The networks' D^, C^ (B, m, m) and G^ (B, m) at ``meas`` (nominal model not included)."""
        x, xd, _, _ = task_kinematics(state.robot, meas.q, meas.qd, state.rows)
        xiD, xiC = RBFTaskSpace._features(params, state, meas, x, xd)
        return (np.einsum("bkjh,bh->bkj", state.WD, xiD), np.einsum("bkjh,bh->bkj", state.WC, xiC),
                np.einsum("bkh,bh->bk", state.WG, xiD))

    @staticmethod
    def _features(params, state, meas, x, xd):
        if params.inputs == "task":
            zp, zv = x, xd
        else:
            zp, zv = meas.q, meas.qd
        return (gaussian_features(zp, state.cD, state.width),
                gaussian_features(np.concatenate([zp, zv], axis=1), state.cC, state.width))

    @staticmethod
    def step(params: RBFTaskSpaceParams, state: RBFState, t, meas: Measurement, ref: Reference):
        B = meas.q.shape[0]
        WD, WC, WG = state.WD, state.WC, state.WG
        if state.dW is not None:
            h = float(t) - state.t_prev
            if h < 0:
                raise InputError(f"time went backwards ({state.t_prev} -> {t})", path="t")
            WD, WC, WG = WD + h * state.dW[0], WC + h * state.dW[1], WG + h * state.dW[2]
        x, xd, J, Jd = task_kinematics(state.robot, meas.q, meas.qd, state.rows)
        x_d, xd_d, xdd_d = reference_task(ref, state.rows, B)
        e, ed = x_d - x, xd_d - xd
        r = ed + state.Lam * e
        xr_d = xd_d + state.Lam * e
        xr_dd = xdd_d + state.Lam * ed
        xiD, xiC = RBFTaskSpace._features(params, state, meas, x, xd)
        Dh = np.einsum("bkjh,bh->bkj", WD, xiD)
        Ch = np.einsum("bkjh,bh->bkj", WC, xiC)
        Gh = np.einsum("bkh,bh->bk", WG, xiD)
        if state.use_model.any():
            Dx, Cx, Gx = task_dynamics(state.robot, state.inertials, meas.q, meas.qd, J, Jd, params.damping)
            u = state.use_model.astype(float)
            Dh = Dh + u[:, None, None] * Dx
            Ch = Ch + u[:, None, None] * Cx
            Gh = Gh + u[:, None] * Gx
        F = _mv(Dh, xr_dd) + _mv(Ch, xr_d) + Gh + state.K * r + state.Ks * sgn(r, params.smooth_eps)
        dWD = state.gD[:, None, None, None] * xiD[:, None, None, :] * (r[:, :, None] * xr_dd[:, None, :])[..., None]
        dWC = state.gC[:, None, None, None] * xiC[:, None, None, :] * (r[:, :, None] * xr_d[:, None, :])[..., None]
        dWG = state.gG[:, None, None] * xiD[:, None, :] * r[:, :, None]
        new = replace(state, WD=WD, WC=WC, WG=WG, dW=(dWD, dWC, dWG), t_prev=float(t))
        return _jt(J, F), new
