"""Closed-loop vision tracking of a moving target by a serial arm.

The pipeline, per episode (an eye-to-hand stereo rig watching the target)::

    target p(t) ──► stereo measurement (30 fps, noise, drops, latency L frames)
        ──► estimator (GSPF / SIR / UKF in pixel space, or raw triangulation)
        ──► prediction of the target at the current time (the estimator's own
            motion model propagated by the total delay)
        ──► IK (fixed tool orientation, warm-started from the previous frame's
            solution: one continuous branch)  ──► joint reference q_d(t)
        ──► controller (joint servo or a baseline law)  ──► plant (rigid body)

Timing.  Frame ``k`` is *delivered* at ``t_k = k / fps``; with latency ``L``
it was captured at ``t_k - L / fps`` (``StereoMeasurement.t_capture``).  The
estimator steps once per frame, so its estimate refers to the capture time.
With prediction on, the target position used at time ``t`` in
``[t_k, t_{k+1})`` is ``p̂(t) = H Φ(t - t_cap + extra_delay) x̂`` (constant
velocity: ``p̂ + v̂ τ``); the joint reference is the IK of ``p̂(t_k)`` plus the
joint velocity ``J⁺ [v̂; 0]`` times ``t - t_k`` (first-order hold towards the
prediction).  Without prediction the latest estimate is held (``q̇_d = 0``),
which is also how the raw-triangulation reference is formed.

The camera does not see the arm, so everything up to the joint reference
depends on the target only: :func:`run_vision` computes the whole joint
reference table of an episode first (timed frame by frame, one episode at a
time, i.e. what one real-time loop would cost), and :func:`simulate_groups`
then runs *all* methods and seeds as the episodes of one batched
:func:`armtrack.sim.simulate` call, each group of episodes with its own
controller (:class:`GroupedController`).  Position-commanded baselines reach
the torque plant through the same model-based joint servo
(:class:`PositionServo`), the way a robot controller's position interface
reaches the drives.

Shapes: frames K, episodes B, joints n; positions (K, B, 3), joint tables
(K, B, n), logged errors (T, B).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field, replace

import numpy as np

from armtrack.control.base import Controller, Measurement, Reference, get_controller
from armtrack.errors import InputError
from armtrack.robot import kinematics as kin
from armtrack.robot.ik import ik_lm
from armtrack.sim.reference import JointReference

__all__ = [
    "TOOL_DOWN", "TrackerSpec", "TrackingSetup", "VisionTrack", "target_truth", "run_vision",
    "run_vision_episodes", "concat_tracks", "predict_state", "PositionServo", "GroupedController",
    "GroupedParams", "Group", "PassThrough", "PositionServoParams", "simulate_groups", "tool_target_error", "tracking_time", "episode_metrics",
    "initial_configuration",
]

#: Tool orientation used for the IK: tool z axis pointing down (-z of the base), x along base +x.
TOOL_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])

ESTIMATOR_KINDS = ("gspf", "sir", "regularized", "auxiliary", "ukf", "ekf", "raw")


@dataclass(frozen=True)
class TrackerSpec:
    """How the vision side turns pixels into a target estimate.

    Attributes
    ----------
    name : str
        Label.
    estimator : str
        A registered estimator (``"gspf"``, ``"sir"``, ``"ukf"``, ...) in
        pixel space, or ``"raw"``: optimal (ML) triangulation of each frame,
        no filter, the last valid point held over dropped frames.
    motion : {"cv", "ca"}
        Motion model of the filter (and of the prediction).
    q : float
        Spectral density of the motion model's white noise (m^2 s^-3 for CV,
        m^2 s^-5 for CA).
    predict : bool
        Compensate latency by propagating the estimate to the current time
        (and beyond by ``extra_delay_s``); False holds the latest estimate.
    extra_delay_s : float
        Further lead added to the camera latency (processing, servo), s.
    robust : str
        Pixel likelihood of the particle filters (``"gaussian"``,
        ``"student_t"``, ``"mixture"``); Kalman filters are Gaussian.
    sigma_px : float or None
        Pixel noise the filter assumes (None: the sensor's own).
    v_sigma0 : float
        Prior velocity standard deviation at initialisation, m/s.
    options : dict
        Family options (``n_components``, ``n_samples``, ``n_particles``, ...).
    """

    name: str
    estimator: str = "gspf"
    motion: str = "cv"
    q: float = 0.05
    predict: bool = True
    extra_delay_s: float = 0.0
    robust: str = "gaussian"
    sigma_px: float | None = None
    v_sigma0: float = 0.15
    options: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.estimator not in ESTIMATOR_KINDS:
            raise InputError(f"unknown estimator {self.estimator!r}; valid: {', '.join(ESTIMATOR_KINDS)}",
                             path="estimator")
        if self.motion not in ("cv", "ca"):
            raise InputError(f"expected motion 'cv' or 'ca', got {self.motion!r}", path="motion")
        if not (np.isfinite(self.q) and self.q >= 0):
            raise InputError("expected q >= 0", path="q")
        if not (np.isfinite(self.extra_delay_s) and self.extra_delay_s >= 0):
            raise InputError("expected extra_delay_s >= 0", path="extra_delay_s")


@dataclass(frozen=True, eq=False)
class TrackingSetup:
    """The fixed parts of a tracking experiment.

    Attributes
    ----------
    robot : Robot
    rig : StereoRig
    imperfections : Imperfections
    duration : float
        s; delivery frames ``k = 0 .. floor(duration * fps)``.
    q0 : (n,) array
        Initial joint configuration (at rest); also the joint reference until
        the first estimate exists.
    tool_R : (3, 3) array
        Tool orientation held during tracking.
    offset : (3,) array
        Tool point = target + offset (a stand-off), m.
    ik_iters : int
        LM iterations per frame (warm start).
    """

    robot: object
    rig: object
    imperfections: object
    duration: float
    q0: np.ndarray
    tool_R: np.ndarray = field(default_factory=lambda: TOOL_DOWN.copy())
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ik_iters: int = 30

    @property
    def n_frames(self) -> int:
        return int(np.floor(self.duration * self.rig.frame_rate + 1e-9)) + 1

    @property
    def frame_times(self) -> np.ndarray:
        return self.rig.frame_times(self.n_frames)


@dataclass(eq=False)
class VisionTrack:
    """The vision side's output for B episodes.

    Attributes
    ----------
    t : (K,) delivery times, s
    t_capture : (K,) capture time of the frame delivered at k (NaN early), s
    fps : float
    q_ref, qd_ref : (K, B, n) joint reference at t_k and its slope
    p_est : (K, B, 3) estimate at the capture time (NaN before the first)
    cov_est : (K, B, 3, 3) its covariance (raw: first-order triangulation covariance)
    p_cmd : (K, B, 3) target position commanded at t_k (after prediction)
    v_cmd : (K, B, 3) its velocity
    started : (K, B) an estimate exists
    valid : (K, B) a usable stereo pair was delivered
    z_tri : (K, B, 3) raw triangulation of the delivered frame (NaN if none)
    ik_residual : (K, B) m
    compute_s : (K, B) wall time of the frame's vision processing, s
    q0 : (B, n)
    """

    t: np.ndarray
    t_capture: np.ndarray
    fps: float
    q_ref: np.ndarray
    qd_ref: np.ndarray
    p_est: np.ndarray
    cov_est: np.ndarray
    p_cmd: np.ndarray
    v_cmd: np.ndarray
    started: np.ndarray
    valid: np.ndarray
    z_tri: np.ndarray
    ik_residual: np.ndarray
    compute_s: np.ndarray
    q0: np.ndarray

    @property
    def B(self) -> int:
        return self.q_ref.shape[1]

    def reference(self) -> JointReference:
        """Joint reference for :func:`armtrack.sim.simulate`: fields (K', B, n).

        ``q_d(t) = q_ref[k] + qd_ref[k] (t - t_k)`` for the last delivered
        frame ``k``, ``q̈_d = 0``; before the first estimate ``q_ref`` is ``q0``.
        """
        q_ref, qd_ref, fps, K = self.q_ref, self.qd_ref, self.fps, len(self.t)

        def fn(ts):
            ts = np.asarray(ts, float)
            k = np.clip(np.floor(ts * fps + 1e-9).astype(int), 0, K - 1)
            dtk = (ts - k / fps)[:, None, None]
            q = q_ref[k] + qd_ref[k] * dtk
            qd = qd_ref[k]
            return q, qd, np.zeros_like(q)
        return JointReference(fn)


def concat_tracks(tracks) -> VisionTrack:
    """Stack tracks along the episode axis (same frame times)."""
    tracks = list(tracks)
    f0 = tracks[0]
    kw = {}
    for f in dataclasses.fields(VisionTrack):
        v = getattr(f0, f.name)
        if f.name in ("t", "t_capture", "fps"):
            kw[f.name] = v
        elif f.name == "q0":
            kw[f.name] = np.concatenate([getattr(tr, f.name) for tr in tracks], axis=0)
        else:
            kw[f.name] = np.concatenate([getattr(tr, f.name) for tr in tracks], axis=1)
    return VisionTrack(**kw)


# ---------------------------------------------------------------------- truth
def target_truth(target, t, rng=None):
    """True target position and velocity at times ``t`` for one episode.

    Parameters
    ----------
    target : a deterministic target (``sample``) or a random one (``simulate``)
    t : (T,) strictly increasing times, s
    rng : numpy Generator (random targets only)

    Returns
    -------
    p, v : (T, 3) arrays (m, m/s)
    """
    t = np.asarray(t, float)
    if hasattr(target, "sample"):
        k = target.sample(t)
    elif hasattr(target, "simulate"):
        if rng is None:
            raise InputError("a random target needs an rng", path="target")
        k = target.simulate(t, rng)
    else:
        raise InputError("target must have sample(t) or simulate(t, rng)", path="target")
    p, v = np.asarray(k.p, float), np.asarray(k.v, float)
    if p.ndim != 2:
        raise InputError(f"expected an unbatched target ((T, 3) fields), got {p.shape}", path="target")
    return p, v


# ---------------------------------------------------------------------- estimation helpers
def predict_state(motion: str, x, tau):
    """Position and velocity of state(s) ``x`` (..., d) propagated by ``tau`` s (noise-free).

    ``cv``: ``[p, v]``; ``ca``: ``[p, v, a]``.  ``tau`` broadcasts against
    ``x[..., 0]``.
    """
    x = np.asarray(x, float)
    tau = np.asarray(tau, float)[..., None]
    p, v = x[..., :3], x[..., 3:6]
    if motion == "cv":
        return p + v * tau, v.copy()
    a = x[..., 6:9]
    return p + v * tau + 0.5 * a * tau * tau, v + a * tau


def _build_filter(spec: TrackerSpec, rig, sigma_px):
    from armtrack.estimation import constant_acceleration, constant_velocity, get_estimator, make_params
    from armtrack.sensing import StereoPixelLikelihood
    dim = 6 if spec.motion == "cv" else 9
    mot = (constant_velocity if spec.motion == "cv" else constant_acceleration)(rig.dt, spec.q)
    robust = spec.robust if spec.estimator not in ("ukf", "ekf", "kf") else "gaussian"
    lik = StereoPixelLikelihood(rig, sigma_px=sigma_px, robust=robust, dim_x=dim)
    fam = get_estimator(spec.estimator)
    return fam, make_params(spec.estimator, mot, lik, **spec.options), dim


def _merge_rows(state, sub, rows):
    """``state`` with its episode rows ``rows`` replaced by the rows of ``sub``."""
    kw = {}
    for f in dataclasses.fields(state):
        v = getattr(state, f.name)
        s = getattr(sub, f.name)
        if isinstance(v, np.ndarray) and v.ndim >= 1 and isinstance(s, np.ndarray) and s.shape[0] == len(rows):
            v = v.copy()
            v[rows] = s
            kw[f.name] = v
    return replace(state, **kw)


def _ik_rows(setup: TrackingSetup, p, q_prev):
    """IK of tool positions ``p`` (b, 3) with the fixed orientation, warm-started at ``q_prev`` (b, n)."""
    Td = np.tile(np.eye(4), (p.shape[0], 1, 1))
    Td[:, :3, :3] = setup.tool_R
    Td[:, :3, 3] = p + setup.offset
    res = ik_lm(setup.robot, Td, q0=q_prev, restarts=0, max_iter=setup.ik_iters, tol=1e-9)
    return res.q, res.residual


def _joint_velocity(robot, q, v, damping=1e-3):
    """Damped least-squares joint velocity giving tool twist ``[v; 0]``: (b, n)."""
    J = kin.jacobian(robot, q)                                       # (b, 6, n)
    tw = np.concatenate([v, np.zeros_like(v)], axis=-1)
    JJt = J @ np.swapaxes(J, -1, -2) + damping**2 * np.eye(6)
    return np.einsum("bji,bj->bi", J, np.linalg.solve(JJt, tw[..., None])[..., 0])


def run_vision(setup: TrackingSetup, spec: TrackerSpec, p_capture, rngs_meas, rngs_est) -> VisionTrack:
    """The vision side for B episodes: measurement, estimation, prediction, IK.

    Parameters
    ----------
    setup : TrackingSetup
    spec : TrackerSpec
    p_capture : (K, B, 3) true target at the capture instants ``k / fps``, m
    rngs_meas, rngs_est : sequences of B Generators (sensor noise; filter sampling)

    Returns
    -------
    VisionTrack
        ``compute_s[k]`` is the wall time of frame k for the whole batch
        divided by B (call with B = 1 for a per-episode latency).
    """
    from armtrack.sensing import measure, triangulate, triangulation_covariance
    rig, robot = setup.rig, setup.robot
    p_capture = np.asarray(p_capture, float)
    K, B, _ = p_capture.shape
    if K != setup.n_frames:
        raise InputError(f"expected {setup.n_frames} capture frames, got {K}", path="p_capture")
    n = robot.n
    meas = measure(rig, p_capture, list(rngs_meas), setup.imperfections)
    z = meas.z
    sigma_px = spec.sigma_px if spec.sigma_px is not None else max(setup.imperfections.sigma_px, 0.05)
    if spec.estimator != "raw":
        fam, params, dim = _build_filter(spec, rig, sigma_px)
    else:
        fam = params = None
        dim = 6
    rngs_est = list(rngs_est)
    t = setup.frame_times
    lag = np.where(np.isfinite(meas.t_capture), t - meas.t_capture, 0.0)
    q0 = np.broadcast_to(np.asarray(setup.q0, float), (B, n)).copy()
    out = {k: np.full((K, B, 3), np.nan) for k in ("p_est", "p_cmd", "v_cmd", "z_tri")}
    cov_est = np.full((K, B, 3, 3), np.nan)
    q_ref = np.empty((K, B, n))
    qd_ref = np.zeros((K, B, n))
    started = np.zeros((K, B), bool)
    ik_res = np.zeros((K, B))
    comp = np.zeros((K, B))
    state = None
    st = np.zeros(B, bool)
    x_hold = np.zeros((B, dim))
    c_hold = np.zeros((B, 3, 3))
    q_prev = q0.copy()
    for k in range(K):
        t0 = time.perf_counter()
        zk = z[k]
        ok = np.all(np.isfinite(zk), axis=-1)
        tri = np.full((B, 3), np.nan)
        if ok.any():
            tri[ok] = triangulate(rig, zk[ok, :2], zk[ok, 2:], "optimal")
        new = ok & ~st
        if fam is None:
            if ok.any():
                x_hold[ok, :3] = tri[ok]
                x_hold[ok, 3:] = 0.0
                c_hold[ok] = triangulation_covariance(rig, tri[ok], sigma_px)
            st = st | ok
            x, P = x_hold, c_hold
        else:
            if state is not None:
                _, state = fam.step(params, state, zk, rngs_est)
            if new.any():
                rows = np.flatnonzero(new)
                m0 = np.zeros((rows.size, dim))
                m0[:, :3] = tri[rows]
                C0 = np.zeros((rows.size, dim, dim))
                C0[:, :3, :3] = triangulation_covariance(rig, tri[rows], sigma_px)
                C0[:, 3:6, 3:6] = np.eye(3) * spec.v_sigma0**2
                if dim == 9:
                    C0[:, 6:, 6:] = np.eye(3) * 0.5**2
                if state is None:
                    mf = np.zeros((B, dim))
                    mf[:, :3] = np.asarray(rig_center_default(rig))
                    Cf = np.broadcast_to(np.eye(dim) * 1e-2, (B, dim, dim))
                    state = fam.init(params, rngs_est, mf, Cf, batch=B)
                sub = fam.init(params, [rngs_est[i] for i in rows], m0, C0, batch=rows.size)
                state = _merge_rows(state, sub, rows)
            st = st | new
            if state is not None:
                est = fam.estimate(params, state)
                x, P = est.mean, est.cov[:, :3, :3]
            else:
                x, P = x_hold, c_hold
        started[k] = st
        out["z_tri"][k] = tri
        if st.any():
            r = np.flatnonzero(st)
            out["p_est"][k, r] = x[r, :3]
            cov_est[k, r] = P[r]
            if spec.predict:
                tau = lag[k] + spec.extra_delay_s
                pc, vc = predict_state(spec.motion, x[r], np.full(r.size, tau))
            else:
                pc, vc = x[r, :3], np.zeros((r.size, 3))
            out["p_cmd"][k, r], out["v_cmd"][k, r] = pc, vc
            qk, res = _ik_rows(setup, pc, q_prev[r])
            q_prev[r] = qk
            ik_res[k, r] = res
            if spec.predict:
                qd_ref[k, r] = _joint_velocity(robot, qk, vc)
        q_ref[k] = q_prev
        comp[k] = (time.perf_counter() - t0) / B
    return VisionTrack(t=t, t_capture=meas.t_capture, fps=rig.frame_rate, q_ref=q_ref, qd_ref=qd_ref,
                       p_est=out["p_est"], cov_est=cov_est, p_cmd=out["p_cmd"], v_cmd=out["v_cmd"],
                       started=started, valid=meas.valid, z_tri=out["z_tri"], ik_residual=ik_res,
                       compute_s=comp, q0=q0)


def rig_center_default(rig):
    """A point in front of the rig (used only to fill not-yet-started filter rows)."""
    from armtrack.sensing import DEFAULT_RIG_TARGET
    return DEFAULT_RIG_TARGET


def run_vision_episodes(setup: TrackingSetup, spec: TrackerSpec, p_capture, seeds, stream: int = 0) -> VisionTrack:
    """:func:`run_vision` one episode at a time (per-episode timing), stacked.

    Episode b's sensor noise comes from ``SeedSequence([seeds[b], stream, 0])``
    and its filter's randomness from ``SeedSequence([seeds[b], stream, 1])``,
    so every tracker sees the *same* camera noise for the same seed and
    stream (common random numbers).
    """
    tracks = []
    for b, s in enumerate(seeds):
        gm = np.random.default_rng(np.random.SeedSequence([int(s), int(stream), 0]))
        ge = np.random.default_rng(np.random.SeedSequence([int(s), int(stream), 1]))
        tracks.append(run_vision(setup, spec, p_capture[:, b:b + 1], [gm], [ge]))
    return concat_tracks(tracks)


def initial_configuration(robot, p_tool, tool_R=TOOL_DOWN, q_seed=None):
    """IK of a tool position with the fixed orientation from a chosen seed configuration: (n,)."""
    Td = np.eye(4)
    Td[:3, :3] = tool_R
    Td[:3, 3] = p_tool
    if q_seed is None:
        # Elbow-up, wrist-down ready posture of a 6R arm in front of its base.
        q_seed = np.array([0.0, -0.4, 1.7, 0.5, 1.57, 0.0])[:robot.n]
    res = ik_lm(robot, Td[None], q0=np.asarray(q_seed)[None], restarts=50, rng=np.random.default_rng(0))
    if not bool(res.success[0]):
        raise InputError(f"tool position {np.asarray(p_tool).tolist()} is not reachable with the tool "
                         "orientation", path="q0")
    return res.q[0]


# ---------------------------------------------------------------------- control
@dataclass(frozen=True, eq=False)
class PositionServoParams:
    """Model-based joint position servo of the robot controller (PID outer loop on computed torque).

    ``tau = M̂(q) (K_p e + K_d ė + K_i ∫e) + Ĉ q̇ + ĝ`` with ``e = q_c − q`` and
    ``ė = q̇_c − q̇``; ``K_p = 3 ω²``, ``K_d = 3 ω``, ``K_i = ω³`` (a triple pole at
    ``−ω`` with the exact model).  The integral (clamped to ``±i_limit``, rad s)
    removes the steady error of an unmodelled payload, as the integral action
    of an industrial drive does.
    """

    omega: float = 20.0
    integral: bool = True
    i_limit: float = 0.02


class PositionServo:
    """Torque for a position command through :class:`PositionServoParams` (pure helper)."""

    @staticmethod
    def torque(params: PositionServoParams, robot, inertials, meas: Measurement, q_c, qd_c, integ, dt):
        """Returns ``(tau (b, n), new_integ (b, n))``."""
        from armtrack.robot import dynamics as _dyn
        w = params.omega
        e = q_c - meas.q
        integ = np.clip(integ + e * dt, -params.i_limit, params.i_limit) if params.integral else integ
        v = 3 * w * w * e + 3 * w * (qd_c - meas.qd) + (w ** 3 * integ if params.integral else 0.0)
        tau = _dyn.rnea(robot, meas.q, meas.qd, v, inertials=inertials, friction=False)
        return tau, integ


@dataclass(frozen=True, eq=False)
class PassThroughParams:
    """No parameters: the joint reference is the position command."""


class PassThrough(Controller):
    """Position command = the joint reference (the tracker talks to the robot's servo directly)."""

    command_type = "position"
    Params = PassThroughParams
    name = "servo"

    @staticmethod
    def init(params, robot, B, rng, inertials=None):
        return None

    @staticmethod
    def step(params, state, t, meas, ref):
        (q_d,) = ref.require("q_d")
        return np.array(q_d, dtype=float, copy=True), state


@dataclass(frozen=True, eq=False)
class Group:
    """One controller applied to a subset of the episodes.

    Attributes
    ----------
    name : str
    family : Controller subclass or registered name
    params : the family's Params (gains sized for ``len(rows)`` episodes)
    rows : (b,) int array of episode indices
    servo : PositionServoParams (used when the family commands positions)
    """

    name: str
    family: object
    params: object
    rows: np.ndarray
    servo: PositionServoParams = field(default_factory=PositionServoParams)


@dataclass(frozen=True, eq=False)
class GroupedParams:
    groups: tuple


class GroupedController(Controller):
    """Several controller families in one batched simulation (torque command).

    Group g's family sees only its rows of the measurement and reference.
    Position-commanded families (:class:`PassThrough` for the trackers,
    joint-angle compensation, ILC) are followed by the same
    :class:`PositionServo` (with the reference velocity as ``q̇_c``); torque
    families act directly.
    Wall time per group is accumulated in the state (``state["time_s"]``).
    """

    command_type = "torque"
    Params = GroupedParams
    name = "grouped"

    @staticmethod
    def init(params: GroupedParams, robot, B, rng, inertials=None):
        from armtrack.robot import dynamics as _dyn
        inertials = inertials if inertials is not None else _dyn.inertials_of(robot)
        seen = np.zeros(B, int)
        states, fams = [], []
        for g in params.groups:
            fam = get_controller(g.family) if isinstance(g.family, str) else g.family
            rows = np.asarray(g.rows, int)
            seen[rows] += 1
            fams.append(fam)
            states.append(fam.init(g.params if g.params is not None else fam.Params(), robot, rows.size, rng,
                                   inertials=inertials))
        if np.any(seen != 1):
            raise InputError("every episode must belong to exactly one group", path="groups")
        return {"fams": fams, "states": states, "robot": robot, "inertials": inertials, "B": B,
                "servo": [np.zeros((len(g.rows), robot.n)) for g in params.groups], "t": None,
                "time_s": np.zeros(len(params.groups)), "ticks": 0}

    @staticmethod
    def step(params: GroupedParams, state, t, meas: Measurement, ref: Reference):
        B, n = meas.q.shape
        tau = np.zeros((B, n))
        new_states, new_servo = [], []
        times = state["time_s"].copy()
        dt = 0.0 if state["t"] is None else max(float(t) - float(state["t"]), 0.0)
        for i, (g, fam, st) in enumerate(zip(params.groups, state["fams"], state["states"])):
            t0 = time.perf_counter()
            rows = np.asarray(g.rows, int)
            m = Measurement(q=meas.q[rows], qd=meas.qd[rows])
            r = ref.take(rows)
            cmd, st = fam.step(g.params if g.params is not None else fam.Params(), st, t, m, r)
            if fam.command_type == "position":
                qd_c = r.qd_d if r.qd_d is not None else np.zeros_like(cmd)
                cmd, integ = PositionServo.torque(g.servo, state["robot"], state["inertials"], m, cmd, qd_c,
                                                  state["servo"][i], dt)
            elif fam.command_type == "torque":
                integ = state["servo"][i]
            else:
                raise InputError(f"group {g.name!r}: velocity-commanded families are not supported here",
                                 path="groups")
            tau[rows] = cmd
            new_states.append(st)
            new_servo.append(integ)
            times[i] += time.perf_counter() - t0
        return tau, {**state, "states": new_states, "servo": new_servo, "t": float(t), "time_s": times,
                     "ticks": state["ticks"] + 1}


def _subset_track(track: VisionTrack, keep) -> VisionTrack:
    kw = {}
    for f in dataclasses.fields(VisionTrack):
        v = getattr(track, f.name)
        if f.name in ("t", "t_capture", "fps"):
            kw[f.name] = v
        elif f.name == "q0":
            kw[f.name] = v[keep]
        else:
            kw[f.name] = v[:, keep]
    return VisionTrack(**kw)


def simulate_groups(setup: TrackingSetup, track: VisionTrack, groups, *, dt=2e-3, log_every=5, plant=None,
                    seed=0):
    """Simulate all episodes of ``track`` with per-group controllers in one batch.

    An episode that diverges (:class:`~armtrack.errors.DivergenceError`) is
    removed and the batch re-run without it; its logged ``q`` and
    ``tool_pos`` are NaN and its index is listed in ``log.meta["diverged"]``.

    Returns
    -------
    log : RunLog (all B episodes)
    ctrl_time_s : (G,) wall time spent in each group's controller
    ticks : int, controller ticks of the successful run
    """
    from armtrack.errors import DivergenceError
    from armtrack.sim import RigidBodyPlant, simulate
    robot = setup.robot
    plant = RigidBodyPlant(robot) if plant is None else plant
    B = track.B
    alive = np.arange(B)
    diverged = []
    timing = {}

    class _Timed(GroupedController):
        @staticmethod
        def step(params, state, t, meas, ref):
            cmd, st = GroupedController.step(params, state, t, meas, ref)
            timing["state"] = st
            return cmd, st

    while True:
        pos = {int(e): i for i, e in enumerate(alive)}
        gs = []
        for g in groups:
            rows = np.array([pos[int(r)] for r in np.asarray(g.rows) if int(r) in pos], int)
            if rows.size:
                gs.append(replace(g, rows=rows, params=_take_params(g.params, np.asarray(g.rows), rows, alive)))
        sub = _subset_track(track, alive)
        try:
            log = simulate(robot, _Timed, GroupedParams(tuple(gs)), sub.reference(), setup.duration, q0=sub.q0,
                           B=sub.B, plant=plant, dt=dt, log_every=log_every, seed=seed, fast=False)
            break
        except DivergenceError as e:
            bad = int(e.state["episode"]) if getattr(e, "state", None) else 0
            diverged.append(int(alive[bad]))
            alive = np.delete(alive, bad)
            if alive.size == 0:
                raise
    if diverged:
        T = log.T
        for nm in ("q", "qd", "tool_pos"):
            full = np.full((T, B) + getattr(log, nm).shape[2:], np.nan)
            full[:, alive] = getattr(log, nm)
            setattr(log, nm, full)
    log.meta["diverged"] = sorted(diverged)
    st = timing.get("state")
    return log, (st["time_s"] if st else np.zeros(len(groups))), (st["ticks"] if st else 0)


def _take_params(params, old_rows, new_rows, alive):
    """Params whose (b, n) gain arrays follow the group's surviving episodes."""
    if params is None or not dataclasses.is_dataclass(params):
        return params
    keep = np.isin(old_rows, alive)
    if keep.all():
        return params
    kw = {}
    for f in dataclasses.fields(params):
        v = getattr(params, f.name)
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == len(old_rows) and len(old_rows) > 1:
            kw[f.name] = v[keep]
        elif isinstance(v, np.ndarray) and v.ndim == 3 and v.shape[1] == len(old_rows):
            kw[f.name] = v[:, keep]                      # ILC tables (K, b, n)
    return replace(params, **kw) if kw else params


# ---------------------------------------------------------------------- metrics
def tool_target_error(log, p_true):
    """``||tool(t) − target(t) − offset||``: (T, B) for p_true (T, B, 3) at the log times."""
    return np.linalg.norm(log.tool_pos - p_true, axis=-1)


def tracking_time(t, err, threshold, min_hold: float = 0.0):
    """First time after which ``err`` stays below ``threshold`` until the end: (B,).

    ``NaN`` where the error is above the threshold at the last sample, or
    where it stays below for less than ``min_hold`` s before the end of the
    run (never settled within the run).
    """
    t = np.asarray(t, float)
    err = np.asarray(err, float)
    above = ~(err < threshold)                       # (T, B); NaN counts as above
    out = np.full(err.shape[1], np.nan)
    for b in range(err.shape[1]):
        idx = np.flatnonzero(above[:, b])
        if idx.size == 0:
            out[b] = t[0]
        elif idx[-1] < len(t) - 1:
            out[b] = t[idx[-1] + 1]
        if np.isfinite(out[b]) and t[-1] - out[b] < min_hold - 1e-12:
            out[b] = np.nan
    return out


def episode_metrics(t, err, threshold, window_start, min_hold: float = 0.0):
    """Per-episode metrics: dict of (B,) arrays.

    ``rmse_m`` and ``max_error_m`` over ``t >= window_start`` (after the
    acquisition transient; NaN for a diverged episode); ``tracking_time_s``
    over the whole run, held for at least ``min_hold`` s (NaN: never settled); ``tracking_time_censored_s`` = tracking time with
    never-settled episodes counted as the run length (a lower bound).
    """
    w = t >= window_start
    e = err[w]
    tt = tracking_time(t, err, threshold, min_hold)
    return {"rmse_m": np.sqrt(np.mean(e * e, axis=0)), "max_error_m": e.max(axis=0), "tracking_time_s": tt,
            "diverged": ~np.all(np.isfinite(err), axis=0),
            "tracking_time_censored_s": np.where(np.isfinite(tt), tt, t[-1]), "settled": np.isfinite(tt)}
