"""The data of the vision tracking pipeline (:mod:`armtrack.experiments.tracking`).

:class:`TrackerSpec` (how pixels become a target estimate), :class:`TrackingSetup`
(robot, rig, imperfections, start) and :class:`VisionTrack` (the vision side's
output for B episodes: frames K, joints n; positions (K, B, 3), joint tables
(K, B, n)); and the names a tracker accepts (:data:`ESTIMATOR_KINDS`,
:data:`MOTIONS`), read from the estimator registry.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from armtrack.errors import InputError
from armtrack.estimation import ESTIMATORS, constant_acceleration, constant_velocity, singer
from armtrack.reference import JointReference

__all__ = ["TOOL_DOWN", "ESTIMATOR_KINDS", "GAUSSIAN_ESTIMATORS", "MODE_ESTIMATORS", "IMM_OPTIONS", "MOTIONS", "MOTION_DIM", "FEEDFORWARD", "TrackerSpec", "TrackingSetup", "VisionTrack",
           "concat_tracks", "subset_track"]

TOOL_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])

#: The estimators a tracker may use: every registered family; ``"raw"`` (triangulation, no filter);
#: and the two bounds of seed 000's table: ``"oracle"`` (the true target state at the capture time: no
#: estimation error) and ``"true_kf"`` (a Kalman filter on the triangulated points with the target's true
#: motion model, :func:`armtrack.experiments.tracking_bounds.true_motion`: the best linear estimator).
ESTIMATOR_KINDS = (*ESTIMATORS, "raw", "oracle", "true_kf")

#: The Kalman-family estimators: Gaussian pixel likelihood only (no robust model), validation-gated by the
#: tracker, and told a condition's true noise level rather than given its likelihood.
GAUSSIAN_ESTIMATORS = ("kf", "ekf", "ukf", "imm")

#: Estimators whose tracker pairs a quiet CV mode with the spec's 9-state model
#: (``tracking_vision._mode_models``).
MODE_ESTIMATORS = ("imm", "rbpf")
#: Those trackers' own options (``estimator.options`` of a scenario) and their defaults.
IMM_OPTIONS = {"q_cv": 0.002, "p_switch": 0.02}

#: Motion models of the tracking filters (and of the prediction, :func:`predict_state`), as
#: ``builder(dt, q, tau) -> LinearMotion``.  ``q``: CV, the acceleration white noise's spectral density
#: (m^2 s^-3); CA, the jerk's (m^2 s^-5); Singer, the stationary acceleration variance sigma_a^2 (m^2 s^-4)
#: with manoeuvre time constant ``tau`` (s).
MOTIONS = {"cv": lambda dt, q, tau: constant_velocity(dt, q),
           "ca": lambda dt, q, tau: constant_acceleration(dt, q),
           "singer": lambda dt, q, tau: singer(dt, tau, float(np.sqrt(q)))}

#: State dimension of each motion model (layout ``[p, v]`` or ``[p, v, a]``).
MOTION_DIM = {"cv": 6, "ca": 9, "singer": 9}

#: Joint feedforward a tracker's reference carries: ``"vel"`` (``q̇_d = J⁺ v̂``, ``q̈_d = 0``: a
#: first-order hold between frames) or ``"acc"`` (also ``q̈_d = J⁺([â; 0] − J̇ q̇_d)``: a second-order
#: hold, i.e. the prediction carried to each control tick, and acceleration feedforward in the servo).
FEEDFORWARD = ("vel", "acc")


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
    motion : {"cv", "ca", "singer"}
        Motion model of the filter (and of the prediction).
    q : float
        Spectral density of the motion model's white noise (m^2 s^-3 for CV,
        m^2 s^-5 for CA); for Singer the stationary acceleration variance
        (m^2 s^-4).
    tau : float
        Singer manoeuvre time constant, s (other models ignore it).
    feedforward : {"vel", "acc"}
        What the joint reference carries between frames (:data:`FEEDFORWARD`).
    initiation : {"two_point", "single"}
        How a filter starts (:func:`~armtrack.experiments.tracking_vision._initiation`):
        from two consecutive points that agree (a gated two-point
        difference) or from the first point.
    max_coast_s : float
        Track management: after this long without a measurement the
        command stops extrapolating (it holds where it was heading), and a
        reappearing target starts a new track (``inf``: coast for ever).
    gate : bool
        Validation gating of Gaussian-likelihood filters (the Kalman family,
        and particle filters with ``robust="gaussian"``): a frame whose
        triangulated point falls outside the gate is not used for the update.
        Robust likelihoods (outlier mixture, Student-t) see every frame.
        A track whose measurements are gated out frame after frame is ended
        by ``max_misses`` (with ``max_misses = 0`` it would coast for ever).
    max_misses : int
        Track management (filters): a track whose last ``max_misses``
        measured frames all fall outside its validation gate (the one-frame
        predictive of the triangulated point, chi-square(3) at 0.999) is
        deleted and starts again (``VisionTrack.lost``); 0: never.  With a
        robust (outlier-mixture) likelihood a track that went wrong would
        otherwise explain every later frame as an outlier and never recover.
    blend : bool
        With ``predict``, spread each frame's correction over one frame
        period (a C² reference, :meth:`VisionTrack._hold`) instead of jumping.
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
    tau: float = 1.0
    feedforward: str = "acc"
    blend: bool = True
    initiation: str = "two_point"
    max_coast_s: float = 0.5
    gate: bool = True
    max_misses: int = 3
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
        if self.motion not in MOTIONS:
            raise InputError(f"expected motion one of {', '.join(MOTIONS)}, got {self.motion!r}", path="motion")
        if not (np.isfinite(self.q) and self.q >= 0):
            raise InputError("expected q >= 0", path="q")
        if not (np.isfinite(self.tau) and self.tau > 0):
            raise InputError("expected tau > 0 s", path="tau")
        if not (self.max_coast_s > 0):
            raise InputError("expected max_coast_s > 0 s (inf: never)", path="max_coast_s")
        if isinstance(self.max_misses, bool) or int(self.max_misses) != self.max_misses or self.max_misses < 0:
            raise InputError("expected max_misses an integer >= 0 (0: never delete)", path="max_misses")
        if self.initiation not in ("two_point", "single"):
            raise InputError(f"expected initiation 'two_point' or 'single', got {self.initiation!r}",
                             path="initiation")
        if self.feedforward not in FEEDFORWARD:
            raise InputError(f"expected feedforward 'vel' or 'acc', got {self.feedforward!r}", path="feedforward")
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
    q_ref, qd_ref, qdd_ref : (K, B, n) joint reference at t_k and its first two derivatives
    p_est : (K, B, 3) estimate at the capture time (NaN before the first)
    cov_est : (K, B, 3, 3) its covariance (raw: first-order triangulation covariance)
    p_cmd : (K, B, 3) target position commanded at t_k (after prediction)
    v_cmd, a_cmd : (K, B, 3) its velocity and acceleration
    started : (K, B) an estimate exists
    valid : (K, B) a usable stereo pair was delivered
    z_tri : (K, B, 3) raw triangulation of the delivered frame (NaN if none)
    ik_residual : (K, B) m
    compute_s : (K, B) wall time of the frame's vision processing, s
    q0 : (B, n)
    loglik : (K, B) predictive log-likelihood of each frame's triangulated point (filters only; NaN elsewhere)
    blend : (B,) bool, the episode's reference blends consecutive frames' predictions (:meth:`_hold`)
    lost : (K, B) bool, the filter lost the target at frame k (non-finite estimate, or ``max_misses``
        gate misses in a row): the track was deleted and starts again (filters only; all False elsewhere)
    """

    t: np.ndarray
    t_capture: np.ndarray
    fps: float
    q_ref: np.ndarray
    qd_ref: np.ndarray
    qdd_ref: np.ndarray
    p_est: np.ndarray
    cov_est: np.ndarray
    p_cmd: np.ndarray
    v_cmd: np.ndarray
    a_cmd: np.ndarray
    started: np.ndarray
    valid: np.ndarray
    z_tri: np.ndarray
    ik_residual: np.ndarray
    compute_s: np.ndarray
    q0: np.ndarray
    blend: np.ndarray | None = None
    loglik: np.ndarray | None = None
    lost: np.ndarray | None = None

    @property
    def B(self) -> int:
        return self.q_ref.shape[1]

    def _hold(self, ts, tables):
        """The frame polynomials ``y_k(t) = y[k] + ẏ[k] τ + ÿ[k] τ²/2`` (τ = t − t_k) at ``ts``, blended.

        Returns ``(y, ẏ, ÿ)`` (T, B, d) for ``tables = (y, ẏ, ÿ)`` (K, B, d).
        With ``blend`` the reference moves from the previous frame's
        polynomial to frame k's over ``[t_k, t_k + 1/fps]`` by the quintic
        smoothstep ``s(u) = 10u³ − 15u⁴ + 6u⁵`` (``s, s', s''`` are 0 and 1, 0,
        0 at the ends), so the reference is twice continuously
        differentiable: a new frame's correction is spread over one frame
        period instead of jumping, and the derivatives fed forward are those
        of the reference itself.  Without it, the polynomial of the last
        frame is held.
        """
        y, yd, ydd = tables
        ts = np.asarray(ts, float)
        K, h = len(self.t), 1.0 / self.fps
        k = np.clip(np.floor(ts * self.fps + 1e-9).astype(int), 0, K - 1)

        def poly(j):
            tau = (ts - j * h)[:, None, None]
            return y[j] + (yd[j] + 0.5 * ydd[j] * tau) * tau, yd[j] + ydd[j] * tau, ydd[j] + 0.0 * tau

        p1, v1, a1 = poly(k)
        bl = np.zeros(y.shape[1], bool) if self.blend is None else np.asarray(self.blend, bool)
        if not bl.any():
            return p1, v1, a1
        p0, v0, a0 = poly(np.maximum(k - 1, 0))
        u = np.where(bl[None, :, None], np.clip((ts - k * h) / h, 0.0, 1.0)[:, None, None], 1.0)
        s = u ** 3 * (10 + u * (-15 + 6 * u))
        s1 = 30 * u * u * (1 - u) ** 2 / h
        s2 = 60 * u * (1 - u) * (1 - 2 * u) / (h * h)
        dp, dv, da = p1 - p0, v1 - v0, a1 - a0
        return (p0 + s * dp, v0 + s * dv + s1 * dp, a0 + s * da + 2 * s1 * dv + s2 * dp)

    def reference(self) -> JointReference:
        """Joint reference for :func:`armtrack.sim.simulate`: fields (K', B, n).

        ``q_d(t) = q_ref[k] + q̇_ref[k] τ + q̈_ref[k] τ² / 2`` with ``τ = t − t_k``
        for the last delivered frame ``k`` (its derivatives alongside): the
        frame's prediction carried to every control tick; with ``blend``,
        the C² transition of :meth:`_hold` from the previous frame's.  Before
        the first estimate ``q_ref`` is ``q0`` and the slopes are zero.
        """
        tables = (self.q_ref, self.qd_ref, self.qdd_ref)

        def fn(ts):
            return self._hold(ts, tables)
        return JointReference(fn)

    def commanded_target(self, ts) -> np.ndarray:
        """The target position the tracker commands at times ``ts``: (T, B, 3).

        The same hold as :meth:`reference`, in task space, on
        ``(p_cmd, v_cmd, a_cmd)`` (NaN before the first estimate).
        """
        return self._hold(ts, (self.p_cmd, self.v_cmd, self.a_cmd))[0]


def concat_tracks(tracks) -> VisionTrack:
    """Stack tracks along the episode axis (same frame times)."""
    tracks = list(tracks)
    f0 = tracks[0]
    kw = {}
    for f in dataclasses.fields(VisionTrack):
        v = getattr(f0, f.name)
        if v is None or any(getattr(tr, f.name) is None for tr in tracks):
            kw[f.name] = None
        elif f.name in ("t", "t_capture", "fps"):
            kw[f.name] = v
        elif f.name in ("q0", "blend"):
            kw[f.name] = np.concatenate([getattr(tr, f.name) for tr in tracks], axis=0)
        else:
            kw[f.name] = np.concatenate([getattr(tr, f.name) for tr in tracks], axis=1)
    return VisionTrack(**kw)


def subset_track(track: VisionTrack, keep) -> VisionTrack:
    """The episodes ``keep`` of a track (the frame times are shared)."""
    kw = {}
    for f in dataclasses.fields(VisionTrack):
        v = getattr(track, f.name)
        if v is None:
            kw[f.name] = None
        elif f.name in ("t", "t_capture", "fps"):
            kw[f.name] = v
        elif f.name in ("q0", "blend"):
            kw[f.name] = v[keep]
        else:
            kw[f.name] = v[:, keep]
    return VisionTrack(**kw)
