"""Interface of the estimation layer: estimates, measurement models, the
estimator protocol and :func:`run_filter` (the stateful shell :class:`Tracker`, which
resolves registry names, is in :mod:`armtrack.estimation.tracker`).

Every estimator family (``BootstrapPF``, ``KalmanFilter``, ...) is a class of
static, pure functions over a frozen params dataclass and an explicit state::

    state = Family.init(params, rng, mean, cov)            # prior at time 0
    state = Family.predict(params, state, rng)             # time update
    est, state = Family.update(params, state, z, rng, R)   # measurement update
    est, state = Family.step(params, state, z, rng, R)     # predict, then update

All arrays are batch-first: ``B`` independent episodes are filtered in one set
of arrays.  A measurement row containing NaN means "no measurement in that
episode at this step": the filter only predicts there.

Measurement models give a log-likelihood of particles ``(B, N, d)`` given
``z`` ``(B, m)``.  Gaussian models additionally expose ``h(x)``, its Jacobian
and ``R`` so that the Kalman family can use them.  A pixel-space stereo model
plugs in by implementing :class:`MeasurementModel` (and, for EKF/UKF, the
three extra methods of :class:`GaussianMeasurement`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence, runtime_checkable

import numpy as np

from ..errors import InputError

__all__ = [
    "Estimate",
    "MeasurementModel",
    "GaussianMeasurement",
    "LogLikelihoodMeasurement",
    "position_measurement",
    "Estimator",
    "run_filter",
    "weighted_mean_cov",
    "missing_rows",
    "broadcast_prior",
    "LOG_UNDERFLOW",
    "RandomSource",
    "draw_normal",
    "draw_uniform",
    "rng_subset",
]

_LOG_2PI = float(np.log(2.0 * np.pi))

#: log of the smallest positive float64 (subnormal).  A likelihood below this
#: underflows to zero in the linear domain; the filters treat a row whose best
#: particle is below it as degenerate.
LOG_UNDERFLOW = float(np.log(np.nextafter(0.0, 1.0)))


#: One generator for the whole batch, or one generator per episode (a
#: sequence of length B).  With per-episode generators, episode b's draws come
#: only from generator b, so a batched run equals B single runs draw for draw.
RandomSource = np.random.Generator | Sequence[np.random.Generator]


def _check_rng(rng, batch: int):
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (list, tuple)) and all(isinstance(g, np.random.Generator) for g in rng):
        if len(rng) != batch:
            raise InputError(f"got {len(rng)} per-episode generators for a batch of {batch}")
        return rng
    raise InputError(
        "rng must be a numpy.random.Generator or a list of B Generators "
        f"(got {type(rng).__name__}); the global np.random is never used"
    )


def draw_normal(rng: RandomSource, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normals of ``shape`` (leading axis B), C-ordered per generator."""
    rng = _check_rng(rng, shape[0])
    if isinstance(rng, np.random.Generator):
        return rng.standard_normal(shape)
    return np.stack([g.standard_normal(shape[1:]) for g in rng])


def draw_uniform(rng: RandomSource, shape: tuple[int, ...]) -> np.ndarray:
    """Uniforms on [0, 1) of ``shape`` (leading axis B)."""
    rng = _check_rng(rng, shape[0])
    if isinstance(rng, np.random.Generator):
        return rng.random(shape)
    return np.stack([g.random(shape[1:]) for g in rng])


def rng_batch(rng, batch: int | None) -> int | None:
    """The batch size implied by a per-episode generator list (else ``batch``)."""
    if batch is None and isinstance(rng, (list, tuple)):
        return len(rng)
    return batch


def rng_subset(rng: RandomSource, rows: np.ndarray) -> RandomSource:
    """The random source for a subset of episodes ``rows`` (int indices)."""
    if isinstance(rng, np.random.Generator):
        return rng
    return [rng[int(i)] for i in rows]


@dataclass(frozen=True, eq=False)
class Estimate:
    """A filtered estimate for B episodes.

    Attributes
    ----------
    mean : ndarray, shape (B, d)
        Posterior mean (SI units of the state).
    cov : ndarray, shape (B, d, d)
        Posterior covariance.
    """

    mean: np.ndarray
    cov: np.ndarray


@runtime_checkable
class MeasurementModel(Protocol):
    """What a particle filter needs from a sensor model.

    Attributes
    ----------
    dim_z : int
        Measurement dimension m.
    """

    dim_z: int

    def log_likelihood(self, x: np.ndarray, z: np.ndarray, R: np.ndarray | None = None) -> np.ndarray:
        """``log p(z | x)`` for particles ``x`` (B, N, d), ``z`` (B, m) -> (B, N).

        ``z`` never contains NaN here (missing rows are filtered out before).
        ``R`` optionally overrides the noise covariance for this step,
        shape (m, m) or (B, m, m).  May return ``-inf``; NaN is treated as
        ``-inf`` by the filters.
        """
        ...


def _check_cov(R: np.ndarray, m: int, name: str = "R") -> np.ndarray:
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (m, m) or R.ndim not in (2, 3):
        raise InputError(f"{name} must have shape ({m}, {m}) or (B, {m}, {m}), got {R.shape}")
    if not np.all(np.isfinite(R)):
        raise InputError(f"{name} must be finite")
    return 0.5 * (R + np.swapaxes(R, -1, -2))


def _chol(R: np.ndarray, name: str = "R") -> np.ndarray:
    try:
        return np.linalg.cholesky(R)
    except np.linalg.LinAlgError:
        raise InputError(f"{name} must be symmetric positive definite") from None


@dataclass(frozen=True, eq=False)
class GaussianMeasurement:
    """Linear-Gaussian measurement ``z = H x + v``, ``v ~ N(0, R)``.

    Parameters
    ----------
    H : ndarray, shape (m, d)
        Measurement matrix.
    R : ndarray, shape (m, m)
        Default noise covariance (SPD); a step may override it.
    """

    H: np.ndarray
    R: np.ndarray
    _L: np.ndarray = field(init=False, repr=False)
    _Linv: np.ndarray = field(init=False, repr=False)
    _logdet: float = field(init=False, repr=False)

    def __post_init__(self):
        H = np.asarray(self.H, dtype=float)
        if H.ndim != 2:
            raise InputError(f"H must have shape (m, d), got {H.shape}")
        R = _check_cov(self.R, H.shape[0])
        if R.ndim != 2:
            raise InputError("the default R must have shape (m, m)")
        L = _chol(R)
        Linv = np.linalg.inv(L)
        for a in (H, R, L, Linv):
            a.setflags(write=False)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "_L", L)
        object.__setattr__(self, "_Linv", Linv)
        object.__setattr__(self, "_logdet", float(2.0 * np.log(np.diag(L)).sum()))

    @property
    def dim_z(self) -> int:
        return self.H.shape[0]

    @property
    def dim_x(self) -> int:
        return self.H.shape[1]

    def h(self, x: np.ndarray) -> np.ndarray:
        """Noise-free measurement ``H x``, (..., d) -> (..., m)."""
        x = np.asarray(x, dtype=float)
        return (x.reshape(-1, x.shape[-1]) @ self.H.T).reshape(x.shape[:-1] + (self.dim_z,))

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Jacobian of :meth:`h`, shape ``x.shape[:-1] + (m, d)``."""
        return np.broadcast_to(self.H, np.shape(x)[:-1] + self.H.shape)

    def covariance(self, batch: int, R: np.ndarray | None = None) -> np.ndarray:
        """Noise covariance for this step, shape (B, m, m)."""
        if R is None:
            return np.broadcast_to(self.R, (batch, self.dim_z, self.dim_z))
        R = _check_cov(R, self.dim_z)
        return np.broadcast_to(R, (batch, self.dim_z, self.dim_z))

    def log_peak(self, batch: int, R: np.ndarray | None = None) -> np.ndarray:
        """Log-density at zero residual, ``-(log det 2 pi R) / 2``, shape (B,)."""
        m = self.dim_z
        if R is None:
            return np.full(batch, -0.5 * (self._logdet + m * _LOG_2PI))
        Rb = self.covariance(batch, R)
        _, logdet = np.linalg.slogdet(Rb)
        return -0.5 * (logdet + m * _LOG_2PI)

    def log_likelihood(self, x: np.ndarray, z: np.ndarray, R: np.ndarray | None = None) -> np.ndarray:
        """Gaussian log-density ``log N(z; H x, R)``.

        Parameters
        ----------
        x : ndarray, shape (B, N, d)
        z : ndarray, shape (B, m)
        R : ndarray, shape (m, m) or (B, m, m), optional

        Returns
        -------
        ndarray, shape (B, N)
        """
        m = self.dim_z
        r = z[:, None, :] - self.h(x)  # (B, N, m)
        if R is None:
            y = (r.reshape(-1, m) @ self._Linv.T).reshape(r.shape)
            logdet = self._logdet
        else:
            R = _check_cov(R, m)
            L = _chol(R)
            Linv = np.linalg.inv(L)
            if Linv.ndim == 2:
                y = (r.reshape(-1, m) @ Linv.T).reshape(r.shape)
                logdet = 2.0 * np.log(np.diag(L)).sum()
            else:
                y = r @ np.swapaxes(Linv, -1, -2)
                logdet = (2.0 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(-1))[:, None]
        maha = np.einsum("bnm,bnm->bn", y, y)
        return -0.5 * (maha + logdet + m * _LOG_2PI)


def position_measurement(sigma: float | np.ndarray, dim_x: int = 6, ndim: int = 3) -> GaussianMeasurement:
    """Direct measurement of the position block ``x[:ndim]``.

    Parameters
    ----------
    sigma : float or ndarray, shape (ndim,)
        Standard deviation per axis, m.
    dim_x : int
        State dimension d (6 for CV, 9 for CA/Singer).
    ndim : int
        Spatial dimension.
    """
    sigma = np.broadcast_to(np.asarray(sigma, dtype=float), (ndim,))
    if np.any(~np.isfinite(sigma)) or np.any(sigma <= 0):
        raise InputError(f"measurement sigma must be positive, got {sigma}")
    if dim_x < ndim:
        raise InputError(f"state dimension {dim_x} is smaller than position dimension {ndim}")
    H = np.zeros((ndim, dim_x))
    H[np.arange(ndim), np.arange(ndim)] = 1.0
    return GaussianMeasurement(H, np.diag(sigma**2))


@dataclass(frozen=True, eq=False)
class LogLikelihoodMeasurement:
    """A measurement model given by a log-likelihood function only.

    This is the plug-in point for non-Gaussian or nonlinear sensors (e.g. a
    pixel-space stereo likelihood).  Only particle filters can use it.

    Parameters
    ----------
    fn : callable
        ``fn(x, z, R) -> loglik`` with ``x`` (B, N, d), ``z`` (B, m),
        ``R`` None or a per-step override; returns (B, N).
    dim_z : int
        Measurement dimension m.
    """

    fn: Callable[[np.ndarray, np.ndarray, np.ndarray | None], np.ndarray]
    dim_z: int

    def log_likelihood(self, x, z, R=None):
        return np.asarray(self.fn(x, z, R), dtype=float)


class Estimator(Protocol):
    """A family of pure filter functions (see module docstring)."""

    name: str

    @staticmethod
    def init(params, rng: np.random.Generator, mean: np.ndarray, cov: np.ndarray, batch: int | None = None): ...

    @staticmethod
    def predict(params, state, rng: np.random.Generator): ...

    @staticmethod
    def update(params, state, z: np.ndarray, rng: np.random.Generator, R: np.ndarray | None = None): ...

    @staticmethod
    def step(params, state, z: np.ndarray, rng: np.random.Generator, R: np.ndarray | None = None): ...

    @staticmethod
    def estimate(params, state) -> Estimate: ...


def broadcast_prior(mean, cov, batch: int | None, d: int) -> tuple[np.ndarray, np.ndarray]:
    """Broadcast a prior to batch shape.

    Parameters
    ----------
    mean : array_like, shape (d,) or (B, d)
    cov : array_like, shape (d, d) or (B, d, d)
    batch : int, optional
        B; inferred from ``mean``/``cov`` when omitted (1 if both unbatched).
    d : int
        Expected state dimension.

    Returns
    -------
    mean : ndarray, shape (B, d)
    cov : ndarray, shape (B, d, d)
    """
    mean = np.asarray(mean, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if mean.shape[-1:] != (d,) or mean.ndim > 2:
        raise InputError(f"prior mean must have shape ({d},) or (B, {d}), got {mean.shape}")
    if cov.shape[-2:] != (d, d) or cov.ndim > 3:
        raise InputError(f"prior cov must have shape ({d}, {d}) or (B, {d}, {d}), got {cov.shape}")
    if batch is None:
        batch = max(mean.shape[0] if mean.ndim == 2 else 1, cov.shape[0] if cov.ndim == 3 else 1)
    batch = int(batch)
    if batch < 1:
        raise InputError(f"batch size must be >= 1, got {batch}")
    try:
        mean = np.broadcast_to(mean, (batch, d)).copy()
        cov = np.broadcast_to(cov, (batch, d, d)).copy()
    except ValueError:
        raise InputError(f"prior mean/cov do not broadcast to batch size {batch}") from None
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        raise InputError("prior mean and cov must be finite")
    return mean, 0.5 * (cov + np.swapaxes(cov, -1, -2))


def missing_rows(z: np.ndarray, batch: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Split a measurement into a NaN-free copy and a per-row missing mask.

    Parameters
    ----------
    z : array_like, shape (B, m) or (m,)
    batch, m : int

    Returns
    -------
    z : ndarray, shape (B, m)
        With missing rows set to zero.
    missing : ndarray of bool, shape (B,)
    """
    z = np.asarray(z, dtype=float)
    if z.ndim == 1:
        z = z[None, :]
    if z.shape[-1] != m or z.ndim != 2 or z.shape[0] not in (1, batch):
        raise InputError(f"measurement must have shape ({batch}, {m}), got {z.shape}")
    z = np.broadcast_to(z, (batch, m))
    if np.isinf(z).any():
        raise InputError("measurement contains inf (use NaN for a missing measurement)")
    miss = np.isnan(z).any(axis=1)
    if miss.any():
        z = np.where(miss[:, None], 0.0, z)
    return z, miss


def weighted_mean_cov(x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean and covariance of particles.

    Parameters
    ----------
    x : ndarray, shape (B, N, d)
    w : ndarray, shape (B, N)
        Normalized weights.

    Returns
    -------
    mean : ndarray, shape (B, d)
    cov : ndarray, shape (B, d, d)
    """
    mean = np.einsum("bn,bnd->bd", w, x)
    xc = x - mean[:, None, :]
    cov = np.swapaxes(xc * w[:, :, None], 1, 2) @ xc
    return mean, 0.5 * (cov + np.swapaxes(cov, 1, 2))


def run_filter(estimator, params, rng: np.random.Generator, mean, cov, zs: np.ndarray, R=None):
    """Filter a whole measurement sequence.

    Parameters
    ----------
    estimator : Estimator
    params : dataclass
    rng : numpy.random.Generator
    mean : array_like, shape (d,) or (B, d)
    cov : array_like, shape (d, d) or (B, d, d)
    zs : ndarray, shape (T, B, m)
        Measurements at steps 1..T (NaN rows missing).
    R : ndarray, shape (T, m, m) or (T, B, m, m), optional
        Per-step noise covariance.

    Returns
    -------
    means : ndarray, shape (T, B, d)
    covs : ndarray, shape (T, B, d, d)
    state
        Final filter state.
    """
    zs = np.asarray(zs, dtype=float)
    if zs.ndim == 2:
        zs = zs[:, None, :]
    B = zs.shape[1]
    state = estimator.init(params, rng, mean, cov, batch=B)
    means, covs = [], []
    for k in range(zs.shape[0]):
        est, state = estimator.step(params, state, zs[k], rng, None if R is None else R[k])
        means.append(est.mean)
        covs.append(est.cov)
    return np.stack(means), np.stack(covs), state
