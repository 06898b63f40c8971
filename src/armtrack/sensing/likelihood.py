"""Pixel-space stereo likelihood for particle filters (and EKF/UKF).

The measurement is ``z = [u_L, v_L, u_R, v_R]`` (px) and the state's first
three entries are the target position in the base frame (m), as in every
motion model of :mod:`armtrack.estimation.motion` (layout ``[p, v, ...]``).
The predicted measurement is ``h(x) = [pi_L(p), pi_R(p)]``.

Noise models (``robust=``):

``"gaussian"``
    ``z ~ N(h(x), R)``, ``R = sigma_px^2 I`` unless a step passes ``R``
    (4x4, cross-camera terms allowed).
``"student_t"``
    Per camera, a bivariate Student-t with scale ``sigma_px^2 I_2`` (or the
    camera's 2x2 block of ``R``) and ``nu`` degrees of freedom; cameras
    independent.  Heavy tails make the weights insensitive to occasional
    gross errors.
``"mixture"``
    Per camera, ``(1 - eps) N(z_c; h_c(x), sigma^2 I) + eps / (W H)``: an
    inlier Gaussian plus an outlier uniform over the image (the generative
    model of :func:`armtrack.sensing.imperfections.measure` with
    ``p_outlier = eps``).

A particle behind a camera has no inlier support there: ``-inf`` for the
Gaussian and Student-t models, the outlier floor for the mixture.

The object satisfies the estimation layer's ``MeasurementModel`` protocol
(``dim_z``, ``log_likelihood(x, z, R)``) and its optional ``log_peak(B, R)``
(log-density at zero residual, which makes the particle filters' degeneracy
floor scale-free).  For the Kalman family it also offers ``h``, ``jacobian``
and ``covariance``; those always use the Gaussian model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import gammaln

from ..errors import InputError
from .stereo import StereoRig, project_stereo, stereo_jacobian

__all__ = ["StereoPixelLikelihood", "stereo_log_likelihood", "ROBUST_MODELS"]

_LOG_2PI = float(np.log(2.0 * np.pi))
ROBUST_MODELS = ("gaussian", "student_t", "mixture")


def _blocks(R: np.ndarray):
    """Per-camera 2x2 blocks of a (.., 4, 4) covariance as (a, b, c) with [[a, b], [b, c]]."""
    out = []
    for c in (0, 2):
        out.append((R[..., c, c], 0.5 * (R[..., c, c + 1] + R[..., c + 1, c]), R[..., c + 1, c + 1]))
    return out


@dataclass(frozen=True, eq=False)
class StereoPixelLikelihood:
    """Likelihood of particle positions given a stereo pixel measurement.

    Parameters
    ----------
    rig : StereoRig
    sigma_px : float
        Pixel noise standard deviation per coordinate, px.
    robust : str
        ``"gaussian"``, ``"student_t"`` or ``"mixture"`` (see module docs).
    nu : float
        Degrees of freedom of the Student-t model (> 0).
    p_outlier : float
        Outlier probability per camera of the mixture model, in [0, 1).
    dim_x : int, optional
        State dimension; when given, the filters check it against the motion
        model.  Any ``d >= 3`` works when omitted.

    Attributes
    ----------
    dim_z : int
        4.

    Examples
    --------
    >>> import numpy as np
    >>> from armtrack.estimation import BootstrapPF, PFParams, constant_velocity, run_filter
    >>> from armtrack.sensing import Imperfections, StereoPixelLikelihood, measure, stereo_rig
    >>> from armtrack.trajectory import CosineTarget
    >>> rig = stereo_rig()
    >>> truth = CosineTarget().sample(rig.frame_times(31))
    >>> meas = measure(rig, truth.p[1:, None], np.random.default_rng(0), Imperfections(sigma_px=0.5))
    >>> lik = StereoPixelLikelihood(rig, sigma_px=0.5, robust="mixture", p_outlier=0.01, dim_x=6)
    >>> params = PFParams(constant_velocity(rig.dt, 0.05), lik, n_particles=500)
    >>> x0 = np.r_[truth.p[0], truth.v[0]]
    >>> means, covs, _ = run_filter(BootstrapPF, params, np.random.default_rng(1), x0, np.eye(6) * 1e-5, meas.z)
    >>> means.shape
    (30, 1, 6)
    """

    rig: StereoRig
    sigma_px: float = 1.0
    robust: str = "gaussian"
    nu: float = 4.0
    p_outlier: float = 0.05
    dim_x: int | None = None
    dim_z: int = field(default=4, init=False)

    def __post_init__(self):
        if not isinstance(self.rig, StereoRig):
            raise InputError(f"rig must be a StereoRig, got {type(self.rig).__name__}")
        s = float(self.sigma_px)
        if not (np.isfinite(s) and s > 0):
            raise InputError(f"sigma_px must be positive (px), got {self.sigma_px!r}")
        object.__setattr__(self, "sigma_px", s)
        if self.robust not in ROBUST_MODELS:
            raise InputError(f"unknown robust model {self.robust!r}; valid: {', '.join(ROBUST_MODELS)}")
        if not (np.isfinite(self.nu) and self.nu > 0):
            raise InputError(f"nu must be positive, got {self.nu!r}")
        if not (0.0 <= float(self.p_outlier) < 1.0):
            raise InputError(f"p_outlier must lie in [0, 1), got {self.p_outlier!r}")
        if self.dim_x is not None and (not isinstance(self.dim_x, (int, np.integer)) or self.dim_x < 3):
            raise InputError(f"dim_x must be an integer >= 3 (position first), got {self.dim_x!r}")

    # ------------------------------------------------------------ Gaussian interface
    def h(self, x) -> np.ndarray:
        """Noise-free measurement of states ``x`` (..., d) -> (..., 4), px."""
        x = np.asarray(x, dtype=float)
        return project_stereo(self.rig, x[..., :3])

    def jacobian(self, x) -> np.ndarray:
        """Jacobian of :meth:`h`, shape (..., 4, d), px / m (zero beyond position)."""
        x = np.asarray(x, dtype=float)
        J = np.zeros(x.shape[:-1] + (4, x.shape[-1]))
        J[..., :3] = stereo_jacobian(self.rig, x[..., :3])
        return J

    def covariance(self, batch: int, R=None) -> np.ndarray:
        """Pixel noise covariance for a step, shape (B, 4, 4), px^2."""
        if R is None:
            return np.broadcast_to(self.sigma_px**2 * np.eye(4), (batch, 4, 4))
        return np.broadcast_to(self._check_R(R), (batch, 4, 4))

    @staticmethod
    def _check_R(R) -> np.ndarray:
        R = np.asarray(R, dtype=float)
        if R.shape[-2:] != (4, 4) or R.ndim not in (2, 3):
            raise InputError(f"R must have shape (4, 4) or (B, 4, 4), got {R.shape}")
        if not np.all(np.isfinite(R)):
            raise InputError("R must be finite")
        return 0.5 * (R + np.swapaxes(R, -1, -2))

    # ------------------------------------------------------------ pieces
    def _cam_terms(self, R, batch):
        """Per-camera (a, b, c, det) of the 2x2 noise blocks, shapes (B, 1) or scalars."""
        if R is None:
            s2 = self.sigma_px**2
            return [(s2, 0.0, s2, s2 * s2)] * 2
        Rb = np.broadcast_to(self._check_R(R), (batch, 4, 4))
        out = []
        for a, b, c in _blocks(Rb):
            det = a * c - b * b
            if np.any(~(det > 0)) or np.any(~(a > 0)):
                raise InputError("R must be symmetric positive definite")
            out.append((a[:, None], b[:, None], c[:, None], det[:, None]))
        return out

    def _areas(self):
        return (self.rig.left.image_area, self.rig.right.image_area)

    # ------------------------------------------------------------ noise structure (Rao-Blackwellised PF)
    @property
    def noise_blocks(self) -> tuple:
        """Rows of ``z`` whose noise class is shared: one block per camera, ``((0, 1), (2, 3))``."""
        return ((0, 1), (2, 3))

    def outlier_logpdf(self) -> tuple:
        """Log-density of an outlier in each block (uniform over that camera's image), 1/px^2."""
        return tuple(-float(np.log(a)) for a in self._areas())

    # ------------------------------------------------------------ protocol
    def log_peak(self, batch: int, R=None) -> np.ndarray:
        """Log-likelihood at zero residual, shape (B,) (an upper bound of it)."""
        if self.robust == "gaussian":
            if R is None:
                logdet = 4.0 * np.log(self.sigma_px**2)
                return np.full(batch, -0.5 * (logdet + 4 * _LOG_2PI))
            Rb = self.covariance(batch, R)
            sign, logdet = np.linalg.slogdet(Rb)
            if np.any(sign <= 0):
                raise InputError("R must be symmetric positive definite")
            return -0.5 * (logdet + 4 * _LOG_2PI)
        tot = np.zeros(batch)
        for (a, b, c, det), area in zip(self._cam_terms(R, batch), self._areas()):
            tot = tot + np.reshape(self._cam_peak(np.log(det), area), -1)
        return tot

    def _cam_peak(self, logdet2, area):
        if self.robust == "student_t":
            nu = float(self.nu)
            return gammaln((nu + 2) / 2) - gammaln(nu / 2) - np.log(nu * np.pi) - 0.5 * logdet2
        g = -_LOG_2PI - 0.5 * logdet2
        eps = float(self.p_outlier)
        return g if eps == 0 else np.logaddexp(np.log1p(-eps) + g, np.log(eps) - np.log(area))

    def log_likelihood(self, x, z, R=None) -> np.ndarray:
        """``log p(z | x)`` for particles.

        Parameters
        ----------
        x : ndarray, shape (B, N, d)
            Particles; ``x[..., :3]`` is the position in the base frame, m.
        z : ndarray, shape (B, 4)
            Stereo measurement ``[u_L, v_L, u_R, v_R]``, px (NaN-free).
        R : ndarray, shape (4, 4) or (B, 4, 4), optional
            Per-step pixel covariance, px^2 (robust models use its per-camera
            2x2 blocks).

        Returns
        -------
        ndarray, shape (B, N)
        """
        x = np.asarray(x, dtype=float)
        z = np.asarray(z, dtype=float)
        if x.ndim != 3 or x.shape[-1] < 3:
            raise InputError(f"particles must have shape (B, N, d >= 3), got {x.shape}")
        if z.ndim == 1:
            z = z[None]
        if z.ndim != 2 or z.shape[-1] != 4 or z.shape[0] not in (1, x.shape[0]):
            raise InputError(f"z must have shape (B, 4) with B = {x.shape[0]}, got {z.shape}")
        B = x.shape[0]
        r = z[:, None, :] - project_stereo(self.rig, x[..., :3])  # (B, N, 4), NaN behind a camera
        if self.robust == "gaussian" and R is not None:
            Rb = self.covariance(B, R)
            try:
                L = np.linalg.cholesky(Rb)
            except np.linalg.LinAlgError:
                raise InputError("R must be symmetric positive definite") from None
            y = np.linalg.solve(L[:, None], r[..., None])[..., 0]
            maha = np.einsum("bni,bni->bn", y, y)
            logdet = 2.0 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(-1)[:, None]
            ll = -0.5 * (maha + logdet + 4 * _LOG_2PI)
            return np.where(np.isnan(ll), -np.inf, ll)
        ll = np.zeros(r.shape[:2])
        for i, ((a, b, c, det), area) in enumerate(zip(self._cam_terms(R, B), self._areas())):
            r0, r1 = r[..., 2 * i], r[..., 2 * i + 1]
            m = (c * r0 * r0 - 2.0 * b * r0 * r1 + a * r1 * r1) / det  # Mahalanobis^2, (B, N)
            logdet2 = np.log(det)
            if self.robust == "student_t":
                nu = float(self.nu)
                lc = (
                    gammaln((nu + 2) / 2) - gammaln(nu / 2) - np.log(nu * np.pi) - 0.5 * logdet2
                    - 0.5 * (nu + 2) * np.log1p(m / nu)
                )
                lc = np.where(np.isnan(lc), -np.inf, lc)
            else:
                lc = -_LOG_2PI - 0.5 * logdet2 - 0.5 * m
                lc = np.where(np.isnan(lc), -np.inf, lc)
                eps = float(self.p_outlier) if self.robust == "mixture" else 0.0
                if eps > 0:
                    lc = np.logaddexp(np.log1p(-eps) + lc, np.log(eps) - np.log(area))
            ll = ll + lc
        return ll


def stereo_log_likelihood(
    rig: StereoRig, x, z, sigma_px: float, robust: str = "gaussian", nu: float = 4.0, p_outlier: float = 0.05
) -> np.ndarray:
    """Functional form of :meth:`StereoPixelLikelihood.log_likelihood`.

    Parameters
    ----------
    rig : StereoRig
    x : ndarray, shape (B, N, d)
        Particles (position first), m.
    z : ndarray, shape (B, 4)
        ``[u_L, v_L, u_R, v_R]``, px.
    sigma_px : float
        px.
    robust, nu, p_outlier
        See :class:`StereoPixelLikelihood`.

    Returns
    -------
    ndarray, shape (B, N)
    """
    return StereoPixelLikelihood(rig, sigma_px, robust, nu, p_outlier).log_likelihood(x, z)
