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
from armtrack.estimation import ESTIMATORS, constant_acceleration, constant_velocity
from armtrack.sim.reference import JointReference

__all__ = ["TOOL_DOWN", "ESTIMATOR_KINDS", "MOTIONS", "TrackerSpec", "TrackingSetup", "VisionTrack",
           "concat_tracks", "subset_track"]

TOOL_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])

#: The estimators a tracker may use: every registered family, and ``"raw"`` (triangulation, no filter).
ESTIMATOR_KINDS = (*ESTIMATORS, "raw")

#: Motion models of the tracking filters (and of the prediction, :func:`predict_state`).
MOTIONS = {"cv": constant_velocity, "ca": constant_acceleration}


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
        if self.motion not in MOTIONS:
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


def subset_track(track: VisionTrack, keep) -> VisionTrack:
    """The episodes ``keep`` of a track (the frame times are shared)."""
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
