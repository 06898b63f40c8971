"""Imperfect stereo measurements: noise, mismatches, outliers, occlusions, drops, FOV.

``measure(rig, X_true, rng, params)`` turns true target positions at the
frame instants into what a vision front end would deliver.  Per capture
frame ``k`` and episode ``b`` the pipeline is:

1. project ``X_true[k, b]`` into both cameras; a camera that does not see the
   point (behind it or outside the image) gives NaN and ``out_of_view``;
2. add i.i.d. pixel noise per coordinate: Gaussian ``N(0, sigma_px^2)``, or
   (``noise="student_t"``) Student-t with ``nu`` degrees of freedom and scale
   ``sigma_px``, ``sigma_px * Z / sqrt(V / nu)`` with ``Z ~ N(0, 1)`` and
   ``V ~ chi2(nu)``;
3. with probability ``p_mismatch`` per stereo frame in which both cameras see
   the target, the stereo matcher picks the wrong feature in the right image:
   ``u_R`` is shifted by ``+-U(lo, hi)`` px (random sign), a disparity error
   and hence a depth error (about 3.3 mm per px for the default rig at
   1.5 m), ``mismatch``;
4. with probability ``p_outlier`` per camera, replace a visible measurement by
   a gross outlier drawn uniformly over that image (an outlier in the right
   image supersedes a mismatch);
5. optionally round to the pixel grid (integers are pixel centres);
6. occlusion bursts: a burst starts at a capture frame with probability
   ``occlusion_rate / fps`` (a Bernoulli process, clipped to 1) and hides the
   target from both cameras for ``max(1, round(occlusion_s * fps))`` frames
   from its start (NaN, ``occluded``); overlapping bursts merge into one
   longer occlusion;
7. with probability ``p_drop`` per stereo frame, drop the frame (both images,
   NaN, ``dropped``);
8. deliver the result ``latency_frames`` frames later: the measurement
   available at frame ``k`` was captured at frame ``k - L``; the first ``L``
   frames carry nothing (NaN, ``valid = False``).

Visibility is decided on the true projection; a noisy measurement near the
border can therefore lie slightly outside the image.

Common random numbers.  The random draws have a fixed shape that does not
depend on the parameters (noise, drop, outlier and outlier-position draws,
then the chi-square, mismatch-flag, mismatch-size, mismatch-sign and
burst-start draws are always made, per capture frame, in that order), so two
runs with the same generator and different parameters differ only by the
effect of the parameter that changed: the same frames are dropped, the noise
has the same realisation scaled by ``sigma_px``, a latency of ``L`` frames
shifts the output by exactly ``L`` frames, and the Student-t noise reuses the
Gaussian draw ``Z`` with a chi-square obtained from a fixed uniform by the
inverse CDF, so changing ``nu`` moves the tails but barely the core.  The
draws added for mismatches, Student-t noise and occlusions come after the
original four, so runs with the default values of the new parameters are
bit-identical to runs made before they existed.  With a sequence of B
generators, episode ``b`` draws only from generator ``b`` (a batched run
equals B single runs).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import InputError
from .stereo import StereoRig
from .camera import project_visible

__all__ = ["Imperfections", "NOISE_MODELS", "StereoMeasurement", "measure", "stacked"]


#: Pixel-noise models of :class:`Imperfections`.
NOISE_MODELS = ("gaussian", "student_t")


def _finite(name, x, what):
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be {what}, got {x!r}") from None
    if not np.isfinite(v):
        raise InputError(f"{name} must be {what}, got {x!r}")
    return v


@dataclass(frozen=True)
class Imperfections:
    """Sensor imperfection parameters (see the module docstring for the pipeline).

    Parameters
    ----------
    sigma_px : float
        Scale of the pixel noise per coordinate, px: the standard deviation
        of the Gaussian noise, the scale of the Student-t noise.
    quantize : bool
        Round measured pixels to the pixel grid.
    latency_frames : int
        Delivery delay in frames (>= 0).
    p_drop : float
        Probability that a stereo frame is lost (both images).
    p_outlier : float
        Probability, per camera and frame, that a visible detection is a
        gross outlier, uniform over the image.
    noise : {"gaussian", "student_t"}
        Pixel-noise distribution.  ``"student_t"`` is heavy-tailed
        (``sigma_px * t_nu`` per coordinate): its core is close to the
        Gaussian's, its tails decay like ``|e|^-(nu + 1)``; its standard
        deviation is ``sigma_px * sqrt(nu / (nu - 2))`` for ``nu > 2``
        (infinite otherwise).
    nu : float
        Degrees of freedom of the Student-t noise (> 0; ignored for Gaussian
        noise).  Smaller is heavier-tailed; ``nu -> inf`` is Gaussian.
    p_mismatch : float
        Probability, per stereo frame in which both cameras see the target,
        of a wrong stereo match: ``u_R`` is shifted by ``+-U(lo, hi)`` px.
    mismatch_px : tuple of float
        ``(lo, hi)``, range of the magnitude of a mismatch shift, px
        (``0 <= lo <= hi``).  At the default rig's 1.5 m, 1 px of disparity
        is about 3.3 mm of depth, so the default (2, 8) px gives about
        6.5-26 mm.
    occlusion_rate : float
        Rate of occlusion-burst starts, 1/s (>= 0); the per-frame start
        probability is ``occlusion_rate / fps``, clipped to 1.
    occlusion_s : float
        Duration of one occlusion burst, s (> 0); a burst hides
        ``max(1, round(occlusion_s * fps))`` capture frames.
    """

    sigma_px: float = 0.5
    quantize: bool = False
    latency_frames: int = 0
    p_drop: float = 0.0
    p_outlier: float = 0.0
    noise: str = "gaussian"
    nu: float = 3.0
    p_mismatch: float = 0.0
    mismatch_px: tuple = (2.0, 8.0)
    occlusion_rate: float = 0.0
    occlusion_s: float = 1.0

    def __post_init__(self):
        s = float(self.sigma_px)
        if not (np.isfinite(s) and s >= 0):
            raise InputError(f"sigma_px must be >= 0 px, got {self.sigma_px!r}")
        L = self.latency_frames
        if isinstance(L, float) and L.is_integer():
            L = int(L)
        if not isinstance(L, (int, np.integer)) or isinstance(L, bool) or L < 0:
            raise InputError(f"latency_frames must be a non-negative integer, got {self.latency_frames!r}")
        for name in ("p_drop", "p_outlier", "p_mismatch"):
            p = _finite(name, getattr(self, name), "a probability in [0, 1]")
            if not (0.0 <= p <= 1.0):
                raise InputError(f"{name} must be a probability in [0, 1], got {getattr(self, name)!r}")
            object.__setattr__(self, name, p)
        if not isinstance(self.quantize, (bool, np.bool_)):
            raise InputError(f"quantize must be true or false, got {self.quantize!r}")
        if not isinstance(self.noise, str) or self.noise not in NOISE_MODELS:
            raise InputError(f"noise must be one of {', '.join(map(repr, NOISE_MODELS))}, got {self.noise!r}")
        nu = _finite("nu", self.nu, "a positive number of degrees of freedom")
        if not nu > 0:
            raise InputError(f"nu must be a positive number of degrees of freedom, got {self.nu!r}")
        mm = self.mismatch_px
        if isinstance(mm, (str, bytes)) or np.ndim(mm) != 1 or len(mm) != 2:
            raise InputError(f"mismatch_px must be a pair (lo, hi) of pixel shifts, got {mm!r}")
        lo, hi = (_finite("mismatch_px", x, "a pair (lo, hi) of finite pixel shifts") for x in mm)
        if not (0.0 <= lo <= hi):
            raise InputError(f"mismatch_px must satisfy 0 <= lo <= hi px, got {mm!r}")
        rate = _finite("occlusion_rate", self.occlusion_rate, "a rate >= 0 bursts/s")
        if rate < 0:
            raise InputError(f"occlusion_rate must be a rate >= 0 bursts/s, got {self.occlusion_rate!r}")
        dur = _finite("occlusion_s", self.occlusion_s, "a duration > 0 s")
        if not dur > 0:
            raise InputError(f"occlusion_s must be a duration > 0 s, got {self.occlusion_s!r}")
        object.__setattr__(self, "sigma_px", s)
        object.__setattr__(self, "latency_frames", int(L))
        object.__setattr__(self, "quantize", bool(self.quantize))
        object.__setattr__(self, "nu", nu)
        object.__setattr__(self, "mismatch_px", (lo, hi))
        object.__setattr__(self, "occlusion_rate", rate)
        object.__setattr__(self, "occlusion_s", dur)


@dataclass(frozen=True, eq=False)
class StereoMeasurement:
    """What the stereo front end delivers, frame by frame.

    Index ``k`` is the delivery frame (time ``t0 + k / fps``).

    Attributes
    ----------
    uv_left, uv_right : ndarray, shape (T, B, 2)
        Measured pixels, px; NaN where nothing was delivered.
    valid : ndarray of bool, shape (T, B)
        Both images delivered a finite measurement (a usable stereo pair;
        it may still be an outlier or a mismatch).
    t_capture : ndarray, shape (T,)
        Capture time of the frame delivered at ``k``, s (NaN while the
        latency pipeline is still empty).
    t_delivery : ndarray, shape (T,)
        Delivery time ``t0 + k / fps``, s.
    dropped : ndarray of bool, shape (T, B)
        The delivered frame was dropped.
    out_of_view : ndarray of bool, shape (T, B, 2)
        The target was not visible in the (left, right) camera at capture.
    outlier : ndarray of bool, shape (T, B, 2)
        The (left, right) detection is a gross outlier.
    mismatch : ndarray of bool, shape (T, B)
        The delivered stereo pair is a wrong match: its ``u_R`` is shifted
        (a disparity error; never set together with a right-image outlier).
        Default: all False.
    occluded : ndarray of bool, shape (T, B)
        The frame was captured during an occlusion burst (nothing
        delivered).  Default: all False.
    """

    uv_left: np.ndarray
    uv_right: np.ndarray
    valid: np.ndarray
    t_capture: np.ndarray
    t_delivery: np.ndarray
    dropped: np.ndarray
    out_of_view: np.ndarray
    outlier: np.ndarray
    mismatch: np.ndarray | None = None
    occluded: np.ndarray | None = None

    def __post_init__(self):
        for name in ("mismatch", "occluded"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.zeros(np.shape(self.valid), bool))

    @property
    def z(self) -> np.ndarray:
        """Stacked measurement ``[u_L, v_L, u_R, v_R]``, shape (T, B, 4).

        Rows that are not :attr:`valid` are all NaN, which the estimation
        layer reads as "no measurement in this episode at this step".
        """
        return stacked(self)


def stacked(meas: StereoMeasurement) -> np.ndarray:
    """``[u_L, v_L, u_R, v_R]`` per frame and episode, NaN rows where invalid.

    Returns
    -------
    ndarray, shape (T, B, 4)
        px.
    """
    z = np.concatenate([meas.uv_left, meas.uv_right], axis=-1)
    return np.where(meas.valid[..., None], z, np.nan)


def _draws(rng, T: int, B: int):
    """All random numbers of one run, fixed shapes (see module docstring)."""

    def one(g: np.random.Generator, shape):
        return (
            g.standard_normal(shape + (2, 2)),  # noise (cam, uv)
            g.random(shape),  # drop
            g.random(shape + (2,)),  # outlier flag per cam
            g.random(shape + (2, 2)),  # outlier position (cam, uv)
            # Appended later; never reorder (common random numbers, bit-identical old runs).
            g.random(shape + (2, 2)),  # chi-square quantile of the Student-t noise (cam, uv)
            g.random(shape),  # mismatch flag
            g.random(shape),  # mismatch magnitude
            g.random(shape),  # mismatch sign
            g.random(shape),  # occlusion-burst start
        )

    if isinstance(rng, np.random.Generator):
        return one(rng, (T, B))
    if isinstance(rng, (list, tuple)) and all(isinstance(g, np.random.Generator) for g in rng):
        if len(rng) != B:
            raise InputError(f"got {len(rng)} per-episode generators for a batch of {B}")
        parts = [one(g, (T,)) for g in rng]
        return tuple(np.stack([p[i] for p in parts], axis=1) for i in range(len(parts[0])))
    raise InputError(
        "rng must be a numpy.random.Generator or a list of B Generators "
        f"(got {type(rng).__name__}); the global np.random is never used"
    )


def _student_t_scale(u: np.ndarray, nu: float) -> np.ndarray:
    """``sqrt(nu / V)`` with ``V = F^-1_chi2(nu)(1 - u)``, ``u`` uniform on [0, 1).

    ``Z * sqrt(nu / V)`` is Student-t with ``nu`` degrees of freedom for a
    standard normal ``Z``.  The quantile argument ``1 - u`` lies in (0, 1], so
    ``V > 0`` (``V = inf``, scale 0, only for ``u = 0``).
    """
    from scipy.special import gammaincinv  # lazy (import cost)

    V = 2.0 * gammaincinv(0.5 * nu, 1.0 - u)
    with np.errstate(divide="ignore"):
        return np.sqrt(nu / V)


def _bursts(start: np.ndarray, n: int) -> np.ndarray:
    """Frames covered by bursts of ``n`` frames beginning where ``start`` is set.

    Parameters
    ----------
    start : ndarray of bool, shape (T, ...)
        Burst starts per frame (axis 0 is time).
    n : int
        Burst length, frames (>= 1).

    Returns
    -------
    ndarray of bool, shape (T, ...)
        ``True`` at frame ``k`` if a burst started in ``k - n + 1 .. k``
        (overlapping bursts merge; a burst is cut at the end of the run).
    """
    c = np.cumsum(start, axis=0, dtype=np.int64)
    before = np.zeros_like(c)
    before[n:] = c[:-n] if n < c.shape[0] else c[:0]
    return c - before > 0


def _shift(a: np.ndarray, L: int, fill) -> np.ndarray:
    if L == 0:
        return a
    out = np.empty_like(a)
    out[:L] = fill
    out[L:] = a[:-L] if L < a.shape[0] else a[:0]
    return out


def measure(
    rig: StereoRig,
    X_true,
    rng: np.random.Generator | Sequence[np.random.Generator],
    params: Imperfections = Imperfections(),
    t0: float = 0.0,
) -> StereoMeasurement:
    """Simulate stereo measurements of true target positions.

    Parameters
    ----------
    rig : StereoRig
        Cameras and frame rate.
    X_true : array_like, shape (T, B, 3) or (T, 3)
        True target position in the base frame at capture frames
        ``t0 + k / fps``, m.  A (T, 3) input is treated as B = 1.
    rng : numpy.random.Generator or sequence of B Generators
        Source of all randomness.
    params : Imperfections
    t0 : float
        Time of frame 0, s.

    Returns
    -------
    StereoMeasurement
        Arrays of shape (T, B, ...).
    """
    if not isinstance(rig, StereoRig):
        raise InputError(f"rig must be a StereoRig, got {type(rig).__name__}")
    if not isinstance(params, Imperfections):
        raise InputError(f"params must be an Imperfections, got {type(params).__name__}")
    X = np.asarray(X_true, dtype=float)
    if X.ndim == 2:
        X = X[:, None, :]
    if X.ndim != 3 or X.shape[-1] != 3 or X.shape[0] < 1:
        raise InputError(f"X_true must have shape (T, B, 3), got {np.shape(X_true)}")
    if not np.all(np.isfinite(X)):
        raise InputError("X_true must be finite")
    T, B, _ = X.shape
    cams = rig.cameras
    W = np.array([c.width for c in cams], float)
    H = np.array([c.height for c in cams], float)
    noise, u_drop, u_out, u_pos, u_chi, u_mis, u_mag, u_sgn, u_occ = _draws(rng, T, B)

    uv = np.empty((T, B, 2, 2))
    vis = np.empty((T, B, 2), bool)
    for i, cam in enumerate(cams):
        uv[:, :, i], vis[:, :, i] = project_visible(cam, X)
    if params.noise == "student_t":
        noise = noise * _student_t_scale(u_chi, params.nu)
    uv = uv + params.sigma_px * noise
    lo_px, hi_px = params.mismatch_px
    mismatch = vis.all(axis=-1) & (u_mis < params.p_mismatch)
    shift = np.where(u_sgn < 0.5, -1.0, 1.0) * (lo_px + (hi_px - lo_px) * u_mag)
    uv[:, :, 1, 0] = np.where(mismatch, uv[:, :, 1, 0] + shift, uv[:, :, 1, 0])
    outlier = vis & (u_out < params.p_outlier)
    lo = -0.5
    pos = lo + u_pos * np.stack([W, H], axis=-1)  # (T, B, cam, uv), uniform over each image
    uv = np.where(outlier[..., None], pos, uv)
    if params.quantize:
        uv = np.round(uv)
    n_occ = max(1, int(round(params.occlusion_s * rig.frame_rate)))
    occluded = _bursts(u_occ < min(params.occlusion_rate / rig.frame_rate, 1.0), n_occ)
    dropped = u_drop < params.p_drop
    keep = vis & ~(dropped | occluded)[..., None]
    outlier &= keep
    uv = np.where(keep[..., None], uv, np.nan)
    valid = keep.all(axis=-1)
    mismatch &= valid & ~outlier[..., 1]

    L = params.latency_frames
    k = np.arange(T, dtype=float)
    t_delivery = t0 + k / rig.frame_rate
    t_capture = np.where(k >= L, t0 + (k - L) / rig.frame_rate, np.nan)
    uv = _shift(uv, L, np.nan)
    return StereoMeasurement(
        uv_left=uv[:, :, 0].copy(),
        uv_right=uv[:, :, 1].copy(),
        valid=_shift(valid, L, False),
        t_capture=t_capture,
        t_delivery=t_delivery,
        dropped=_shift(dropped, L, False),
        out_of_view=_shift(~vis, L, False),
        outlier=_shift(outlier, L, False),
        mismatch=_shift(mismatch, L, False),
        occluded=_shift(occluded, L, False),
    )
