"""Joint-space baselines: PID, sliding mode, linear ADRC, adaptive robust
control and joint-angle compensation.

These are the controller families that seed 000 compares against (ADRC after
ref. [14], adaptive robust control after ref. [13], joint-angle compensation
after ref. [12]) plus the textbook PID and sliding mode.  Each is written in
its principled textbook form; where a cited paper is not available, the
docstring says which standard formulation is used.

Shapes: q, qd, references and commands (B, n); gains scalar, (n,) or (B, n).
Controllers that integrate (PID, ADRC's observer, adaptive laws) take the
tick length from successive ``t`` values, so they run at whatever rate the
simulator calls them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from armtrack._fused import FusedSetup
from armtrack.control import _robust_numba
from armtrack.control.base import Controller, Measurement, Reference, as_gain, gain, gain_rows, register
from armtrack.robot import dynamics as _dyn

__all__ = ["PID", "PIDParams", "SlidingMode", "SlidingModeParams", "ADRC", "ADRCParams",
           "ADRCVelocity", "AdaptiveRobust", "AdaptiveRobustParams", "JointAngleCompensation",
           "JointAngleCompensationParams"]


def _refs(meas: Measurement, ref: Reference):
    (q_d,) = ref.require("q_d")
    qd_d = ref.qd_d if ref.qd_d is not None else np.zeros_like(meas.qd)
    qdd_d = ref.qdd_d if ref.qdd_d is not None else np.zeros_like(meas.qd)
    return np.asarray(q_d, float), np.asarray(qd_d, float), np.asarray(qdd_d, float)


def _dt(state_t, t):
    """Tick length since the previous call (0 on the first call)."""
    return 0.0 if state_t is None else max(float(t) - float(state_t), 0.0)


def _sat(x):
    return np.clip(x, -1.0, 1.0)


@dataclass(frozen=True, eq=False)
class _JointState:
    robot: object
    inertials: object
    gains: dict
    t: float | None = None
    integ: np.ndarray | None = None     # PID integral / ADRC observer / adaptive estimate
    extra: np.ndarray | None = None


# ---------------------------------------------------------------------- PID
@dataclass(frozen=True, eq=False)
class PIDParams:
    """``tau = Kp e + Ki ∫e + Kd ė [+ g(q)]``; the integral is clamped to ±i_limit (anti-windup)."""

    Kp: object = gain(100.0)
    Ki: object = gain(10.0)
    Kd: object = gain(20.0)
    i_limit: float = np.inf
    gravity_comp: bool = True


@register("pid")
class PID(Controller):
    """Joint PID with optional gravity compensation and a clamped integral."""

    command_type = "torque"
    Params = PIDParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of PIDParams.
    FUSED_LAW = _robust_numba.pid_law
    FUSED_FIELDS = frozenset({"Kp", "Ki", "Kd", "i_limit", "gravity_comp"})
    FUSED_REFERENCE = ("q_d", "qd_d", "qdd_d")

    @staticmethod
    def fused_setup(params: PIDParams, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        g = float(bool(params.gravity_comp))
        G = gain_rows(params, ("Kp", "Ki", "Kd"), B, robot.n, (float(params.i_limit), g))
        return FusedSetup(G, np.zeros((B, robot.n)), bool(g))

    @staticmethod
    def init(params: PIDParams, robot, B, rng, inertials=None):
        if params.gravity_comp and inertials is None and (robot.closed_form is not None or robot.has_inertia):
            inertials = _dyn.inertials_of(robot)
        n = robot.n
        g = {k: as_gain(getattr(params, k), B, n, k) for k in ("Kp", "Ki", "Kd")}
        return _JointState(robot, inertials, g, None, np.zeros((B, n)))

    @staticmethod
    def step(params: PIDParams, state: _JointState, t, meas, ref):
        q_d, qd_d, _ = _refs(meas, ref)
        e, ed = q_d - meas.q, qd_d - meas.qd
        integ = np.clip(state.integ + e * _dt(state.t, t), -params.i_limit, params.i_limit)
        g = state.gains
        tau = g["Kp"] * e + g["Ki"] * integ + g["Kd"] * ed
        if params.gravity_comp and state.inertials is not None:
            tau = tau + _dyn.gravity_torque(state.robot, meas.q, inertials=state.inertials)
        return tau, replace(state, t=float(t), integ=integ)


# -------------------------------------------------------------- sliding mode
@dataclass(frozen=True, eq=False)
class SlidingModeParams:
    """Sliding surface ``s = ė + Λ e``; ``tau = M q̈_r + C q̇_r + g + K_D s + K sat(s / φ)``.

    ``phi`` is the boundary-layer width (rad/s); ``phi = 0`` gives the
    discontinuous ``sign(s)``.
    """

    Lambda: object = gain(10.0)
    KD: object = gain(20.0)
    K: object = gain(5.0)
    phi: float = 0.05


@register("sliding_mode")
class SlidingMode(Controller):
    """Slotine–Li sliding-mode tracking controller on the controller's model.

    With ``q̇_r = q̇_d + Λ e`` and ``q̈_r = q̈_d + Λ ė`` the model-based part
    cancels the nominal dynamics; ``K`` must exceed the bound on the model
    error (projected through M⁻¹) for the surface to be reached in finite
    time, and the boundary layer trades the chattering of ``sign`` for a
    tracking error of order ``φ / Λ``.
    """

    command_type = "torque"
    Params = SlidingModeParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of SlidingModeParams.
    FUSED_LAW = _robust_numba.sliding_mode_law
    FUSED_FIELDS = frozenset({"Lambda", "KD", "K", "phi"})
    FUSED_REFERENCE = ("q_d", "qd_d", "qdd_d")

    @staticmethod
    def fused_setup(params: SlidingModeParams, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        G = gain_rows(params, ("Lambda", "KD", "K"), B, robot.n, (float(params.phi),))
        return FusedSetup(G, np.zeros((B, 0)), True)

    @staticmethod
    def init(params: SlidingModeParams, robot, B, rng, inertials=None):
        if inertials is None:
            inertials = _dyn.inertials_of(robot)
        n = robot.n
        g = {k: as_gain(getattr(params, k), B, n, k) for k in ("Lambda", "KD", "K")}
        return _JointState(robot, inertials, g)

    @staticmethod
    def _model_part(state, meas, q_d, qd_d, qdd_d):
        g = state.gains
        e, ed = q_d - meas.q, qd_d - meas.qd
        s = ed + g["Lambda"] * e
        qd_r = qd_d + g["Lambda"] * e
        qdd_r = qdd_d + g["Lambda"] * ed
        M = _dyn.mass_matrix(state.robot, meas.q, inertials=state.inertials)
        C = _dyn.coriolis_matrix(state.robot, meas.q, meas.qd, inertials=state.inertials)
        G = _dyn.gravity_torque(state.robot, meas.q, inertials=state.inertials)
        tau0 = (np.einsum("bij,bj->bi", M, qdd_r) + np.einsum("bij,bj->bi", C, qd_r) + G)
        return s, tau0

    @staticmethod
    def step(params: SlidingModeParams, state: _JointState, t, meas, ref):
        q_d, qd_d, qdd_d = _refs(meas, ref)
        s, tau0 = SlidingMode._model_part(state, meas, q_d, qd_d, qdd_d)
        sw = np.sign(s) if params.phi <= 0 else _sat(s / params.phi)
        g = state.gains
        return tau0 + g["KD"] * s + g["K"] * sw, replace(state, t=float(t))


# ---------------------------------------------------------- adaptive robust
@dataclass(frozen=True, eq=False)
class AdaptiveRobustParams:
    """Sliding-mode structure whose switching gain ``ρ̂`` adapts: ``ρ̂̇ = γ (|s| − σ ρ̂)``.

    ``rho0`` is the initial bound estimate, ``gamma`` the adaptation rate,
    ``sigma`` a leakage (σ-modification) that keeps ρ̂ bounded under noise,
    ``phi`` the boundary layer.
    """

    Lambda: object = gain(10.0)
    KD: object = gain(20.0)
    rho0: object = gain(0.0)
    gamma: object = gain(50.0)
    sigma: float = 0.01
    phi: float = 0.05
    rho_max: float = 1e3


@register("adaptive_robust")
class AdaptiveRobust(Controller):
    """Adaptive robust control: model-based sliding mode with an adaptive bound.

    The uncertainty bound that a sliding-mode controller must know in
    advance is estimated online from ``|s|`` (adaptive sliding mode, e.g.
    Slotine & Li ch. 8 with bound adaptation; the general scheme of ref. [13]
    of seed 000, whose text is not available here).  Per joint,
    ``tau_i = [M q̈_r + C q̇_r + g]_i + K_D s_i + ρ̂_i sat(s_i / φ)``.
    """

    command_type = "torque"
    Params = AdaptiveRobustParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of AdaptiveRobustParams.
    FUSED_LAW = _robust_numba.adaptive_robust_law
    FUSED_FIELDS = frozenset({"Lambda", "KD", "rho0", "gamma", "sigma", "phi", "rho_max"})
    FUSED_REFERENCE = ("q_d", "qd_d", "qdd_d")

    @staticmethod
    def fused_setup(params: AdaptiveRobustParams, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        G = gain_rows(params, ("Lambda", "KD", "gamma"), B, robot.n,
                      (float(params.sigma), float(params.phi), float(params.rho_max)))
        return FusedSetup(G, as_gain(params.rho0, B, robot.n, "rho0"), True)

    @staticmethod
    def init(params: AdaptiveRobustParams, robot, B, rng, inertials=None):
        if inertials is None:
            inertials = _dyn.inertials_of(robot)
        n = robot.n
        g = {k: as_gain(getattr(params, k), B, n, k) for k in ("Lambda", "KD", "gamma")}
        rho = as_gain(params.rho0, B, n, "rho0")
        return _JointState(robot, inertials, g, None, rho)

    @staticmethod
    def step(params: AdaptiveRobustParams, state: _JointState, t, meas, ref):
        q_d, qd_d, qdd_d = _refs(meas, ref)
        s, tau0 = SlidingMode._model_part(state, meas, q_d, qd_d, qdd_d)
        g = state.gains
        dt = _dt(state.t, t)
        rho = state.integ + dt * g["gamma"] * (np.abs(s) - params.sigma * state.integ)
        rho = np.clip(rho, 0.0, params.rho_max)
        tau = tau0 + g["KD"] * s + rho * _sat(s / params.phi)
        return tau, replace(state, t=float(t), integ=rho)


# ---------------------------------------------------------------------- ADRC
@dataclass(frozen=True, eq=False)
class ADRCParams:
    """Linear ADRC per joint, tuned by bandwidth (Gao 2003).

    Plant seen by each joint: ``q̈ = b0 u + f`` with ``f`` the total
    disturbance.  The extended state observer (ESO) tracks ``z = (q, q̇, f)``
    with gains ``L = [3 ω_o, 3 ω_o², ω_o³]``; the control law is
    ``u = (K_p (q_d − z1) + K_d (q̇_d − z2) + q̈_d − z3) / b0`` with
    ``K_p = ω_c²``, ``K_d = 2 ω_c``.

    ``b0`` (1 / (kg m²)) defaults to the inverse diagonal of the controller
    model's mass matrix at the first sample when ``None``.
    """

    omega_c: object = gain(20.0)
    omega_o: object = gain(80.0)
    b0: object = gain(None)


@register("adrc")
class ADRC(Controller):
    """Linear active disturbance rejection control (torque command)."""

    command_type = "torque"
    Params = ADRCParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of ADRCParams.
    FUSED_LAW = _robust_numba.adrc_law
    FUSED_FIELDS = frozenset({"omega_c", "omega_o", "b0"})
    FUSED_REFERENCE = ("q_d", "qd_d", "qdd_d")

    @staticmethod
    def fused_setup(params: ADRCParams, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        # b0 given, or 1 / diag M(q) of the model at the first (measured) sample, taken
        # inside the law as step() does; the observer starts there too.
        n = robot.n
        auto = params.b0 is None
        b0 = np.zeros((B, n)) if auto else as_gain(params.b0, B, n, "b0")
        G = np.concatenate([gain_rows(params, ("omega_c", "omega_o"), B, n), b0, np.full((B, 1), float(auto))],
                           axis=1)
        return FusedSetup(G, np.zeros((B, 5 * n + 1)), auto)

    @staticmethod
    def init(params: ADRCParams, robot, B, rng, inertials=None):
        n = robot.n
        g = {"wc": as_gain(params.omega_c, B, n, "omega_c"), "wo": as_gain(params.omega_o, B, n, "omega_o")}
        if params.b0 is not None:
            g["b0"] = as_gain(params.b0, B, n, "b0")
        elif inertials is None and (robot.closed_form is not None or robot.has_inertia):
            inertials = _dyn.inertials_of(robot)
        z = None  # observer state (B, n, 3), initialised from the first measurement
        return _JointState(robot, inertials, g, None, z, None)

    @staticmethod
    def step(params: ADRCParams, state: _JointState, t, meas, ref):
        q_d, qd_d, qdd_d = _refs(meas, ref)
        g = dict(state.gains)
        if "b0" not in g:
            M = _dyn.mass_matrix(state.robot, meas.q, inertials=state.inertials)
            g["b0"] = 1.0 / np.einsum("bii->bi", M)
        b0, wc, wo = g["b0"], g["wc"], g["wo"]
        z = state.integ
        u_prev = state.extra
        if z is None:
            z = np.stack([meas.q, meas.qd, np.zeros_like(meas.q)], axis=-1)
            u_prev = np.zeros_like(meas.q)
        else:
            # Discretised ESO (forward Euler over the tick) driven by the
            # measured position and the previous control.
            dt = _dt(state.t, t)
            l1, l2, l3 = 3 * wo, 3 * wo**2, wo**3
            ey = meas.q - z[..., 0]
            z1 = z[..., 0] + dt * (z[..., 1] + l1 * ey)
            z2 = z[..., 1] + dt * (z[..., 2] + b0 * u_prev + l2 * ey)
            z3 = z[..., 2] + dt * (l3 * ey)
            z = np.stack([z1, z2, z3], axis=-1)
        u = (wc**2 * (q_d - z[..., 0]) + 2 * wc * (qd_d - z[..., 1]) + qdd_d - z[..., 2]) / b0
        return u, replace(state, t=float(t), integ=z, extra=u, gains=g)


@register("adrc_velocity")
class ADRCVelocity(Controller):
    """First-order linear ADRC for velocity-commanded (kinematic) plants.

    Each joint: ``q̇ = b0 u + f``; ESO on ``(q, f)`` with ``L = [2 ω_o, ω_o²]``;
    ``u = (ω_c (q_d − z1) + q̇_d − z2) / b0``.  ``b0`` defaults to 1 (the
    command is a joint velocity).
    """

    command_type = "velocity"
    Params = ADRCParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of ADRCParams.
    FUSED_LAW = _robust_numba.adrc_velocity_law
    FUSED_FIELDS = frozenset({"omega_c", "omega_o", "b0"})
    FUSED_REFERENCE = ("q_d", "qd_d", "qdd_d")

    @staticmethod
    def fused_setup(params: ADRCParams, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        n = robot.n
        G = np.concatenate([gain_rows(params, ("omega_c", "omega_o"), B, n),
                            as_gain(1.0 if params.b0 is None else params.b0, B, n, "b0")], axis=1)
        return FusedSetup(G, np.zeros((B, 3 * n + 1)), False)   # the observer starts in the law

    @staticmethod
    def init(params: ADRCParams, robot, B, rng, inertials=None):
        n = robot.n
        g = {"wc": as_gain(params.omega_c, B, n, "omega_c"), "wo": as_gain(params.omega_o, B, n, "omega_o"),
             "b0": as_gain(1.0 if params.b0 is None else params.b0, B, n, "b0")}
        return _JointState(robot, None, g, None, None, None)

    @staticmethod
    def step(params: ADRCParams, state: _JointState, t, meas, ref):
        q_d, qd_d, _ = _refs(meas, ref)
        g = state.gains
        b0, wc, wo = g["b0"], g["wc"], g["wo"]
        z, u_prev = state.integ, state.extra
        if z is None:
            z = np.stack([meas.q, np.zeros_like(meas.q)], axis=-1)
            u_prev = np.zeros_like(meas.q)
        else:
            dt = _dt(state.t, t)
            ey = meas.q - z[..., 0]
            z1 = z[..., 0] + dt * (z[..., 1] + b0 * u_prev + 2 * wo * ey)
            z2 = z[..., 1] + dt * (wo**2 * ey)
            z = np.stack([z1, z2], axis=-1)
        u = (wc * (q_d - z[..., 0]) + qd_d - z[..., 1]) / b0
        return u, replace(state, t=float(t), integ=z, extra=u)


# -------------------------------------------------- joint-angle compensation
@dataclass(frozen=True, eq=False)
class JointAngleCompensationParams:
    """Position command ``q_cmd = q_d + K_c (q_d − q) + K_i ∫(q_d − q) dt + T_v q̇_d``.

    ``T_v`` (s) is a velocity lead that offsets a first-order servo lag of
    the same time constant.
    """

    Kc: object = gain(1.0)
    Ki: object = gain(2.0)
    Tv: object = gain(0.0)
    i_limit: float = 0.5


@register("joint_angle_compensation")
class JointAngleCompensation(Controller):
    """Joint-angle compensation for position-controlled arms (after ref. [12] of seed 000).

    The measured joint-angle error is added back onto the commanded angles
    (proportional plus clamped integral), the usual way an outer loop
    corrects the steady lag of an industrial position servo.
    """

    command_type = "position"
    Params = JointAngleCompensationParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of the Params.
    FUSED_LAW = _robust_numba.joint_angle_compensation_law
    FUSED_FIELDS = frozenset({"Kc", "Ki", "Tv", "i_limit"})
    FUSED_REFERENCE = ("q_d", "qd_d", "qdd_d")

    @staticmethod
    def fused_setup(params: JointAngleCompensationParams, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        G = gain_rows(params, ("Kc", "Ki", "Tv"), B, robot.n, (float(params.i_limit),))
        return FusedSetup(G, np.zeros((B, robot.n)), False)

    @staticmethod
    def init(params: JointAngleCompensationParams, robot, B, rng, inertials=None):
        n = robot.n
        g = {k: as_gain(getattr(params, k), B, n, k) for k in ("Kc", "Ki", "Tv")}
        return _JointState(robot, None, g, None, np.zeros((B, n)))

    @staticmethod
    def step(params: JointAngleCompensationParams, state: _JointState, t, meas, ref):
        q_d, qd_d, _ = _refs(meas, ref)
        e = q_d - meas.q
        integ = np.clip(state.integ + e * _dt(state.t, t), -params.i_limit, params.i_limit)
        g = state.gains
        q_cmd = q_d + g["Kc"] * e + g["Ki"] * integ + g["Tv"] * qd_d
        return q_cmd, replace(state, t=float(t), integ=integ)
