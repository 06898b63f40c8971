"""Particle filters: bootstrap SIR, regularized, auxiliary and Gaussian-sum.

Pure functions over frozen params and explicit states (see ``base``).
Particles are batch-first, ``(B, N, d)``; weights are kept as normalized
log-weights ``(B, N)`` (normalized with logsumexp), so a likelihood that would
underflow in the linear domain never turns into 0/0.

Degeneracy.  If, in some episode, every particle's log-likelihood is below
``params.loglik_floor`` (default: log of the smallest float64, i.e. the
likelihood underflows for all particles), or is -inf/NaN, the measurement
carries no usable information for the particle cloud.  When the measurement
model has a ``log_peak(B, R)`` method (the Gaussian one does: the log-density
at zero residual), log-likelihoods are taken relative to it, so the floor is
scale-free: for a Gaussian it means no particle within about 38.6 sigma
(Mahalanobis) of the measurement.  The filter then keeps
the prior weights for that episode, sets ``state.degenerate[b]`` and counts
it in ``state.n_degenerate[b]``; it never produces NaN.

Missing measurements (a NaN in row b of ``z``) make episode b predict only.

Process noise (``PFParams.noise``).  ``"generator"`` draws the standard normals
from the filter's generator as one C-ordered ``(B, N, d)`` block (the
historical stream).  ``"counter"`` draws one 64-bit key per episode and step
from the generator and makes normal ``j`` of episode b a pure function of
``(key_b, j)`` (:func:`counter_normals`): a counter-based stream, so the fused
Numba kernel can generate the noise inside its parallel loop, in any order and
on any number of threads, and still give the NumPy path's particles.  The
counter stream also draws only ``rank(Q)`` normals per particle.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.special import logsumexp

from armtrack._linalg import psd_sqrt

from ..errors import InputError
from .base import (
    LOG_UNDERFLOW,
    Estimate,
    GaussianMeasurement,
    broadcast_prior,
    draw_normal,
    missing_rows,
    rng_batch,
    rng_subset,
    weighted_mean_cov,
)
from .counter_noise import counter_normals, draw_keys, noise_factor  # (counter_normals, noise_factor: re-exported)
from .motion import LinearMotion
from .resampling import RESAMPLERS, get_resampler

__all__ = [
    "PFParams",
    "RegularizedPFParams",
    "GSPFParams",
    "ParticleState",
    "MixtureState",
    "BootstrapPF",
    "RegularizedPF",
    "AuxiliaryPF",
    "GaussianSumPF",
    "optimal_bandwidth",
    "psd_sqrt",
    "counter_normals",
    "noise_factor",
    "NOISE_MODES",
]

#: Process-noise streams of the bootstrap family (see the module docstring).
NOISE_MODES = ("generator", "counter")


def optimal_bandwidth(n: int, d: int) -> float:
    """AMISE-optimal Gaussian-kernel bandwidth for unit covariance.

    ``h = (4 / (N (d + 2)))^(1 / (d + 4))`` (Silverman; Musso, Oudjane &
    Le Gland 2001), to be scaled by the square root of the weighted particle
    covariance.
    """
    return (4.0 / (n * (d + 2.0))) ** (1.0 / (d + 4.0))


def _counter_sample(params, x, rng):
    """``F x + L e`` with ``e`` from the counter stream (the ``noise="counter"`` predict)."""
    motion = params.motion
    if not isinstance(motion, LinearMotion):
        raise InputError('noise="counter" needs a LinearMotion (F and Q)')
    B, N, d = x.shape
    L = noise_factor(motion)
    r = L.shape[1]
    keys = draw_keys(rng, B)
    xn = motion.propagate(x)
    if r:
        e = counter_normals(keys, N * r).reshape(B * N, r)
        xn = xn + (e @ L.T).reshape(B, N, d)
    return xn


def _sample_motion(params, x, rng):
    if getattr(params, "noise", "generator") == "counter":
        return _counter_sample(params, x, rng)
    return params.motion.sample(x, rng)


def _check_common(motion, measurement, dim_x_name="motion"):
    if not isinstance(motion, LinearMotion):
        if not (hasattr(motion, "sample") and hasattr(motion, "propagate") and hasattr(motion, "dim")):
            raise InputError("motion must be a LinearMotion or provide dim, propagate(x), sample(x, rng)")
    if not hasattr(measurement, "log_likelihood") or not hasattr(measurement, "dim_z"):
        raise InputError("measurement must provide dim_z and log_likelihood(x, z, R)")
    dx = getattr(measurement, "dim_x", None)
    if dx is not None and dx != motion.dim:
        raise InputError(f"measurement acts on a {dx}-D state but the motion model is {motion.dim}-D")


@dataclass(frozen=True, eq=False)
class PFParams:
    """Parameters of the bootstrap and auxiliary particle filters.

    Parameters
    ----------
    motion : LinearMotion
        Transition model (anything with ``dim``, ``propagate``, ``sample``).
    measurement : MeasurementModel
        Likelihood model.
    n_particles : int
        N.
    resampler : str
        One of ``armtrack.estimation.resampling.RESAMPLERS``.
    ess_threshold : float
        Resample an episode when ``ESS < ess_threshold * N`` (0: never,
        1: every step).
    loglik_floor : float
        Per-particle log-likelihood below which a particle counts as
        underflowed (see module docstring).
    backend : str
        ``"numpy"`` (reference) or ``"numba"`` (fused kernel; bootstrap SIR
        with a linear motion model, systematic resampling, and a
        :class:`GaussianMeasurement` or a
        :class:`armtrack.sensing.StereoPixelLikelihood`).
    noise : str
        Process-noise stream, ``"generator"`` (default: normals drawn from
        ``rng`` in C order of (B, N, d)) or ``"counter"`` (one key per
        episode and step from ``rng``, normals from the counter-based stream
        of :func:`counter_normals`, rank(Q) per particle).  Both backends give
        the same particles for the same choice; ``"counter"`` lets the Numba
        kernel generate the noise in parallel, and is the fast one.
    """

    motion: LinearMotion
    measurement: object
    n_particles: int = 1000
    resampler: str = "systematic"
    ess_threshold: float = 0.5
    loglik_floor: float = LOG_UNDERFLOW
    backend: str = "numpy"
    noise: str = "generator"

    def __post_init__(self):
        _check_common(self.motion, self.measurement)
        n = self.n_particles
        if isinstance(n, float) and n.is_integer():
            object.__setattr__(self, "n_particles", int(n))
        if not isinstance(self.n_particles, (int, np.integer)) or self.n_particles < 1:
            raise InputError(f"n_particles must be a positive integer, got {n!r}")
        get_resampler(self.resampler)
        if not (0.0 <= float(self.ess_threshold) <= 1.0):
            raise InputError(f"ess_threshold must lie in [0, 1], got {self.ess_threshold!r}")
        if self.backend not in ("numpy", "numba"):
            raise InputError(f"unknown backend {self.backend!r}; valid: numba, numpy")
        if self.noise not in NOISE_MODES:
            raise InputError(f"unknown noise stream {self.noise!r}; valid: {', '.join(NOISE_MODES)}")
        if self.noise == "counter" and not isinstance(self.motion, LinearMotion):
            raise InputError('noise="counter" needs a LinearMotion (F and Q)')


@dataclass(frozen=True, eq=False)
class RegularizedPFParams(PFParams):
    """:class:`PFParams` plus the kernel bandwidth scale of the regularized PF.

    Parameters
    ----------
    bandwidth_scale : float
        Multiplier on the optimal bandwidth (1 = AMISE-optimal for a Gaussian
        posterior; smaller values for multi-modal posteriors).
    """

    bandwidth_scale: float = 1.0

    def __post_init__(self):
        super().__post_init__()
        if not (np.isfinite(self.bandwidth_scale) and self.bandwidth_scale >= 0):
            raise InputError(f"bandwidth_scale must be >= 0, got {self.bandwidth_scale!r}")


@dataclass(frozen=True, eq=False)
class ParticleState:
    """Run state of a particle filter for B episodes.

    Attributes
    ----------
    particles : ndarray, shape (B, N, d)
    logw : ndarray, shape (B, N)
        Normalized log-weights (logsumexp over N is 0).
    ess : ndarray, shape (B,)
        Effective sample size after the last update (before resampling).
    degenerate : ndarray of bool, shape (B,)
        The last update was degenerate (prior weights kept).
    n_degenerate : ndarray of int, shape (B,)
        Degenerate updates so far.
    n_resampled : ndarray of int, shape (B,)
        Resampling events so far.
    k : int
        Number of steps taken.
    """

    particles: np.ndarray
    logw: np.ndarray
    ess: np.ndarray
    degenerate: np.ndarray
    n_degenerate: np.ndarray
    n_resampled: np.ndarray
    k: int = 0

    @property
    def batch(self) -> int:
        return self.particles.shape[0]


# ---------------------------------------------------------------- helpers


def _normalize_log(lw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lse = logsumexp(lw, axis=-1, keepdims=True)
    return lw - lse, lse[..., 0]


def _ess_log(lw: np.ndarray) -> np.ndarray:
    return np.exp(-logsumexp(2.0 * lw, axis=-1))


def _safe_loglik(measurement, x, z, R) -> np.ndarray:
    ll = np.asarray(measurement.log_likelihood(x, z, R), dtype=float)
    if ll.shape != x.shape[:-1]:
        raise InputError(f"log_likelihood returned shape {ll.shape}, expected {x.shape[:-1]}")
    peak = getattr(measurement, "log_peak", None)
    if peak is not None:
        # Relative to the best possible value: a per-episode constant, so the
        # weights do not change, but the degeneracy floor becomes scale-free.
        ll = ll - np.asarray(peak(x.shape[0], R), dtype=float).reshape(-1, 1)
    # NaN and +inf are a broken sensor model; treat both as "no support".
    return np.where(np.isnan(ll) | np.isposinf(ll), -np.inf, ll)


def _weight_update(logw, ll, skip, floor):
    """Add log-likelihoods to log-weights, guarding against degeneracy.

    Returns new normalized log-weights (B, N) and the degenerate mask (B,).
    Rows in ``skip`` (missing measurement) keep ``logw`` and are not degenerate.
    """
    best = ll.max(axis=1)
    degen = ~skip & ~(best >= floor)
    use = ~(skip | degen)
    new = logw + np.where(use[:, None], ll, 0.0)
    new, lse = _normalize_log(new)
    bad = use & ~np.isfinite(lse)
    if bad.any():
        degen = degen | bad
        new = np.where(bad[:, None], logw, new)
    return new, degen


def _estimate_particles(state: ParticleState) -> Estimate:
    mean, cov = weighted_mean_cov(state.particles, np.exp(state.logw))
    return Estimate(mean, cov)


def _resample_rows(params, x, logw, rows, rng):
    """Resample the episodes ``rows``; returns new (x, logw) and ancestors."""
    B, N, d = x.shape
    anc = get_resampler(params.resampler)(logw[rows], rng_subset(rng, rows), log=True)
    # np.take on flat row indices is several times faster than fancy indexing.
    flat = (anc + (rows * N)[:, None]).ravel()
    g = np.take(x.reshape(B * N, d), flat, axis=0).reshape(rows.size, N, d)
    if rows.size == B:
        return g, np.full((B, N), -np.log(N)), anc
    x = x.copy()
    logw = logw.copy()
    x[rows] = g
    logw[rows] = -np.log(N)
    return x, logw, anc


def _init_particles(params, rng, mean, cov, batch):
    d = params.motion.dim
    mean, cov = broadcast_prior(mean, cov, rng_batch(rng, batch), d)
    B, N = mean.shape[0], params.n_particles
    e = draw_normal(rng, (B, N, d))
    x = mean[:, None, :] + e @ np.swapaxes(psd_sqrt(cov), 1, 2)
    return ParticleState(
        particles=x,
        logw=np.full((B, N), -np.log(N)),
        ess=np.full(B, float(N)),
        degenerate=np.zeros(B, bool),
        n_degenerate=np.zeros(B, np.int64),
        n_resampled=np.zeros(B, np.int64),
        k=0,
    )


def _jitter(params, x_old, logw_old, x_new, rows, rng):
    """Regularization: Gaussian-kernel jitter scaled by the weighted covariance."""
    B, N, d = x_old.shape
    h = getattr(params, "bandwidth_scale", 1.0) * optimal_bandwidth(N, d)
    if h == 0:
        return x_new
    _, S = weighted_mean_cov(x_old[rows], np.exp(logw_old[rows]))
    A = psd_sqrt(S)  # (b, d, d)
    e = draw_normal(rng_subset(rng, rows), (rows.size, N, d))
    x_new[rows] += h * (e @ np.swapaxes(A, 1, 2))
    return x_new


def _sir_update(params, state, z, rng, R, regularize):
    x = state.particles
    B, N, _ = x.shape
    z, miss = missing_rows(z, B, params.measurement.dim_z)
    if miss.all():
        logw, degen = state.logw, np.zeros(B, bool)
    else:
        ll = _safe_loglik(params.measurement, x, z, R)
        logw, degen = _weight_update(state.logw, ll, miss, params.loglik_floor)
    ess = _ess_log(logw)
    new = replace(state, logw=logw, ess=ess, degenerate=degen, n_degenerate=state.n_degenerate + degen)
    est = _estimate_particles(new)
    rows = np.flatnonzero(ess < params.ess_threshold * N)
    if rows.size:
        x2, lw2, _ = _resample_rows(params, x, logw, rows, rng)
        if regularize:
            x2 = _jitter(params, x, logw, x2, rows, rng)
        n_res = state.n_resampled.copy()
        n_res[rows] += 1
        new = replace(new, particles=x2, logw=lw2, n_resampled=n_res)
    return est, new


# ---------------------------------------------------------------- SIR


class BootstrapPF:
    """Bootstrap (SIR) particle filter with ESS-adaptive resampling.

    Proposal = transition prior; weight = likelihood (Gordon, Salmond &
    Smith 1993).  The estimate is computed from the weighted particles
    before resampling.
    """

    name = "sir"
    Params = PFParams

    @staticmethod
    def init(params: PFParams, rng, mean, cov, batch: int | None = None) -> ParticleState:
        """Draw N particles per episode from the Gaussian prior.

        Parameters
        ----------
        params : PFParams
        rng : numpy.random.Generator or sequence of B Generators
        mean : array_like, shape (d,) or (B, d)
        cov : array_like, shape (d, d) or (B, d, d)
        batch : int, optional

        Returns
        -------
        ParticleState
        """
        return _init_particles(params, rng, mean, cov, batch)

    @staticmethod
    def predict(params: PFParams, state: ParticleState, rng) -> ParticleState:
        """Move every particle through the transition, ``x ~ p(x_k | x_{k-1})``."""
        x = _sample_motion(params, state.particles, rng)
        return replace(state, particles=x, k=state.k + 1)

    @staticmethod
    def update(params: PFParams, state: ParticleState, z, rng, R=None) -> tuple[Estimate, ParticleState]:
        """Weight by the likelihood of ``z``, estimate, then resample if ESS is low.

        Parameters
        ----------
        params : PFParams
        state : ParticleState
        z : array_like, shape (B, m)
            NaN rows are missing.
        rng : numpy.random.Generator or sequence of B Generators
        R : ndarray, shape (m, m) or (B, m, m), optional
            Per-step measurement covariance.

        Returns
        -------
        Estimate, ParticleState
        """
        return _sir_update(params, state, z, rng, R, regularize=False)

    @staticmethod
    def step(params: PFParams, state: ParticleState, z, rng, R=None) -> tuple[Estimate, ParticleState]:
        """Predict one step, then update with ``z`` (see :meth:`update`)."""
        if params.backend == "numba":
            from ._numba import sir_step_numba

            return sir_step_numba(params, state, z, rng, R)
        return BootstrapPF.update(params, BootstrapPF.predict(params, state, rng), z, rng, R)

    @staticmethod
    def estimate(params: PFParams, state: ParticleState) -> Estimate:
        """Weighted mean and covariance of the current particles."""
        return _estimate_particles(state)


class RegularizedPF(BootstrapPF):
    """Post-regularized particle filter (Musso, Oudjane & Le Gland 2001).

    After each resampling, every particle is jittered with a Gaussian kernel
    ``h * S^{1/2} eps``, ``eps ~ N(0, I)``, where ``S`` is the weighted
    particle covariance before resampling and ``h`` is
    ``bandwidth_scale * optimal_bandwidth(N, d)``.
    """

    name = "regularized"
    Params = RegularizedPFParams

    @staticmethod
    def update(params: RegularizedPFParams, state: ParticleState, z, rng, R=None):
        """As :meth:`BootstrapPF.update`, with kernel jitter after resampling."""
        return _sir_update(params, state, z, rng, R, regularize=True)

    @staticmethod
    def step(params, state, z, rng, R=None):
        if params.backend != "numpy":
            raise InputError("the regularized PF has only the numpy backend")
        return RegularizedPF.update(params, RegularizedPF.predict(params, state, rng), z, rng, R)


# ---------------------------------------------------------------- APF


class AuxiliaryPF:
    """Auxiliary particle filter (Pitt & Shephard 1999).

    First-stage weights ``w_{k-1} p(z_k | mu_k)`` with the point prediction
    ``mu_k = F x_{k-1}`` pick the ancestors; the descendants are drawn from
    the transition and weighted by ``p(z_k | x_k) / p(z_k | mu_k)``.  Episodes
    with a measurement resample at every step (that is the algorithm); an
    episode without one only predicts (resampling if its ESS is low).  If the
    first-stage likelihoods all underflow, that episode falls back to the
    bootstrap step.  ``update`` alone (after an explicit ``predict``) is the
    bootstrap update, since the look-ahead needs the pre-prediction cloud.
    """

    name = "auxiliary"
    Params = PFParams

    init = staticmethod(BootstrapPF.init)
    predict = staticmethod(BootstrapPF.predict)
    update = staticmethod(BootstrapPF.update)
    estimate = staticmethod(BootstrapPF.estimate)

    @staticmethod
    def step(params: PFParams, state: ParticleState, z, rng, R=None) -> tuple[Estimate, ParticleState]:
        """One auxiliary-PF step (same signature as :meth:`BootstrapPF.step`)."""
        if params.backend != "numpy":
            raise InputError("the auxiliary PF has only the numpy backend")
        x = state.particles
        B, N, d = x.shape
        z, miss = missing_rows(z, B, params.measurement.dim_z)
        floor = params.loglik_floor
        mu = params.motion.propagate(x)
        if miss.all():
            ll1 = np.zeros((B, N))
        else:
            ll1 = _safe_loglik(params.measurement, mu, z, R)
        # Rows without a measurement, or whose look-ahead underflows: no look-ahead.
        no_la = miss | ~(ll1.max(axis=1) >= floor)
        ll1 = np.where(no_la[:, None], 0.0, ll1)
        lam, _ = _normalize_log(state.logw + ll1)
        bad = ~np.all(np.isfinite(lam) | np.isneginf(lam), axis=1) | ~np.isfinite(logsumexp(lam, axis=1))
        if bad.any():
            no_la = no_la | bad
            ll1 = np.where(bad[:, None], 0.0, ll1)
            lam = np.where(bad[:, None], state.logw, lam)
        resample = ~miss | (_ess_log(state.logw) < params.ess_threshold * N)
        rows = np.flatnonzero(resample)
        base = state.logw.copy()
        xa = x
        if rows.size:
            anc = get_resampler(params.resampler)(lam[rows], rng_subset(rng, rows), log=True)
            xa = x.copy()
            xa[rows] = np.take_along_axis(x[rows], anc[:, :, None], axis=1)
            # After resampling by lambda the particles carry weight 1/lambda-adjustment.
            base[rows] = -np.take_along_axis(ll1[rows], anc, axis=1)
            base[rows], _ = _normalize_log(base[rows])
        xn = _sample_motion(params, xa, rng)
        if miss.all():
            logw, degen = base, np.zeros(B, bool)
        else:
            ll2 = _safe_loglik(params.measurement, xn, z, R)
            logw, degen = _weight_update(base, ll2, miss, floor)
        n_res = state.n_resampled.copy()
        n_res[rows] += 1
        new = ParticleState(
            particles=xn,
            logw=logw,
            ess=_ess_log(logw),
            degenerate=degen,
            n_degenerate=state.n_degenerate + degen,
            n_resampled=n_res,
            k=state.k + 1,
        )
        return _estimate_particles(new), new


# ---------------------------------------------------------------- GSPF


@dataclass(frozen=True, eq=False)
class GSPFParams:
    """Parameters of the Gaussian-sum particle filter.

    Parameters
    ----------
    motion : LinearMotion
    measurement : MeasurementModel
    n_components : int
        G, number of Gaussian components.
    n_samples : int
        M, particles drawn from each component per update / prediction.
    ess_threshold : float
        Resample components (and reset their weights to 1/G) when the
        component ESS falls below ``ess_threshold * G``; 0 disables it
        (the Kotecha & Djuric GSPF-I has no resampling).
    loglik_floor : float
        As in :class:`PFParams`.
    """

    motion: LinearMotion
    measurement: object
    n_components: int = 8
    n_samples: int = 500
    ess_threshold: float = 0.0
    loglik_floor: float = LOG_UNDERFLOW

    def __post_init__(self):
        _check_common(self.motion, self.measurement)
        for name in ("n_components", "n_samples"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise InputError(f"{name} must be a positive integer, got {v!r}")
        if self.n_samples < 2:
            raise InputError("n_samples must be >= 2 to estimate a covariance")
        if not (0.0 <= float(self.ess_threshold) <= 1.0):
            raise InputError(f"ess_threshold must lie in [0, 1], got {self.ess_threshold!r}")


@dataclass(frozen=True, eq=False)
class MixtureState:
    """Run state of the Gaussian-sum PF for B episodes.

    Attributes
    ----------
    means : ndarray, shape (B, G, d)
    covs : ndarray, shape (B, G, d, d)
    logw : ndarray, shape (B, G)
        Normalized log component weights.
    degenerate, n_degenerate, n_resampled, k
        As in :class:`ParticleState`.
    """

    means: np.ndarray
    covs: np.ndarray
    logw: np.ndarray
    degenerate: np.ndarray
    n_degenerate: np.ndarray
    n_resampled: np.ndarray
    k: int = 0

    @property
    def ess(self) -> np.ndarray:
        """Component ESS, shape (B,)."""
        return _ess_log(self.logw)


def _sample_components(rng, means, covs, M):
    B, G, d = means.shape
    e = draw_normal(rng, (B, G, M, d))
    A = psd_sqrt(covs)  # (B, G, d, d)
    return means[:, :, None, :] + e @ np.swapaxes(A, -1, -2)


class GaussianSumPF:
    """Gaussian-sum particle filter (Kotecha & Djuric 2003, GSPF-I).

    The filtering density is a Gaussian mixture ``sum_i w_i N(x; mu_i, S_i)``
    (seed 000 eq. 19/21).

    Measurement update (eqs. 20, 23-25): for each component i draw
    ``x_i^j ~ N(mu_i, S_i)`` (the predicted component is the importance
    density), weight ``w_i^j = p(z | x_i^j)``, set ``mu_i`` and ``S_i`` to the
    weighted sample mean and covariance, and update the component weight
    ``w_i <- w_i * (1/M) sum_j w_i^j`` before normalizing over i.

    Time update (eqs. 26-28): for each component draw ``x_i^j ~ N(mu_i, S_i)``,
    propagate ``x_i^j ~ p(x_k | x_i^j)``, set ``mu_i`` and ``S_i`` to the sample
    mean and covariance; weights are unchanged.
    """

    name = "gspf"
    Params = GSPFParams

    @staticmethod
    def init(params: GSPFParams, rng, mean, cov, batch: int | None = None) -> MixtureState:
        """Mixture approximation of a Gaussian prior.

        With G = 1 the single component is the prior.  With G > 1 the
        component means are drawn from the prior and shrunk towards its mean
        by ``sqrt(1 - h^2)``, each with covariance ``h^2 cov``
        (h = optimal bandwidth for G points), so the mixture has the prior's
        mean and covariance in expectation.
        """
        d = params.motion.dim
        mean, cov = broadcast_prior(mean, cov, rng_batch(rng, batch), d)
        B, G = mean.shape[0], params.n_components
        if G == 1:
            means = mean[:, None, :].copy()
            covs = cov[:, None].copy()
        else:
            h = min(1.0, optimal_bandwidth(G, d))
            e = draw_normal(rng, (B, G, d))
            dev = e @ np.swapaxes(psd_sqrt(cov), 1, 2)
            means = mean[:, None, :] + np.sqrt(1.0 - h * h) * dev
            covs = np.broadcast_to(h * h * cov[:, None], (B, G, d, d)).copy()
        return MixtureState(
            means=means,
            covs=covs,
            logw=np.full((B, G), -np.log(G)),
            degenerate=np.zeros(B, bool),
            n_degenerate=np.zeros(B, np.int64),
            n_resampled=np.zeros(B, np.int64),
            k=0,
        )

    @staticmethod
    def predict(params: GSPFParams, state: MixtureState, rng) -> MixtureState:
        """Time update, eqs. 26-28 (Monte Carlo, works for any transition)."""
        M = params.n_samples
        x = _sample_components(rng, state.means, state.covs, M)  # (B, G, M, d)
        B, G, _, d = x.shape
        xn = params.motion.sample(x.reshape(B, G * M, d), rng).reshape(B, G, M, d)
        mu = xn.mean(axis=2)
        xc = xn - mu[:, :, None, :]
        S = np.swapaxes(xc, -1, -2) @ xc / M
        return replace(state, means=mu, covs=0.5 * (S + np.swapaxes(S, -1, -2)), k=state.k + 1)

    @staticmethod
    def update(params: GSPFParams, state: MixtureState, z, rng, R=None) -> tuple[Estimate, MixtureState]:
        """Measurement update, eqs. 20, 23-25.

        Parameters
        ----------
        params : GSPFParams
        state : MixtureState
        z : array_like, shape (B, m)
        rng : numpy.random.Generator or sequence of B Generators
        R : ndarray, shape (m, m) or (B, m, m), optional

        Returns
        -------
        Estimate, MixtureState
        """
        B, G, d = state.means.shape
        M = params.n_samples
        z, miss = missing_rows(z, B, params.measurement.dim_z)
        if miss.all():
            new = replace(state, degenerate=np.zeros(B, bool))
            return GaussianSumPF.estimate(params, new), new
        # Draw only for episodes with a measurement, so that episode b's
        # generator use does not depend on the other episodes.
        obs = np.flatnonzero(~miss)
        xo = _sample_components(rng_subset(rng, obs), state.means[obs], state.covs[obs], M)  # (b, G, M, d)
        Rk = R if R is None or np.ndim(R) == 2 else np.asarray(R)[obs]
        llo = _safe_loglik(params.measurement, xo.reshape(obs.size, G * M, d), z[obs], Rk).reshape(obs.size, G, M)
        ll = np.zeros((B, G, M))
        ll[obs] = llo
        x = np.zeros((B, G, M, d))
        x[obs] = xo
        best = ll.max(axis=2)  # (B, G)
        ok = best >= params.loglik_floor  # usable components
        ok[miss] = True
        degen = ~miss & ~ok.any(axis=1)
        use = ~(miss | degen)
        lse = logsumexp(np.where(ok[:, :, None], ll, 0.0), axis=2)  # (B, G)
        wj = np.exp(np.where(ok[:, :, None], ll, 0.0) - lse[:, :, None])  # (B, G, M)
        mu = np.einsum("bgm,bgmd->bgd", wj, x)
        xc = x - mu[:, :, None, :]
        S = np.swapaxes(xc * wj[..., None], -1, -2) @ xc
        S = 0.5 * (S + np.swapaxes(S, -1, -2))
        # Unusable components keep their predicted moments and get zero weight.
        upd = use[:, None] & ok
        means = np.where(upd[:, :, None], mu, state.means)
        covs = np.where(upd[:, :, None, None], S, state.covs)
        logw_new = state.logw + np.where(ok, lse - np.log(M), -np.inf)
        logw_new, tot = _normalize_log(np.where(use[:, None], logw_new, state.logw))
        bad = use & ~np.isfinite(tot)
        if bad.any():  # pragma: no cover - all usable components had zero prior weight
            degen = degen | bad
            logw_new = np.where(bad[:, None], state.logw, logw_new)
            means = np.where(bad[:, None, None], state.means, means)
            covs = np.where(bad[:, None, None, None], state.covs, covs)
        new = replace(
            state,
            means=means,
            covs=covs,
            logw=logw_new,
            degenerate=degen,
            n_degenerate=state.n_degenerate + degen,
        )
        est = GaussianSumPF.estimate(params, new)
        if params.ess_threshold > 0:
            # Only after an actual update (an all-missing batch returns above).
            rows = np.flatnonzero(use & (_ess_log(logw_new) < params.ess_threshold * G))
            if rows.size:
                anc = RESAMPLERS["systematic"](logw_new[rows], rng_subset(rng, rows), log=True)
                means = means.copy()
                covs = covs.copy()
                lw = logw_new.copy()
                means[rows] = np.take_along_axis(means[rows], anc[:, :, None], axis=1)
                covs[rows] = np.take_along_axis(covs[rows], anc[:, :, None, None], axis=1)
                lw[rows] = -np.log(G)
                n_res = state.n_resampled.copy()
                n_res[rows] += 1
                new = replace(new, means=means, covs=covs, logw=lw, n_resampled=n_res)
        return est, new

    @staticmethod
    def step(params: GSPFParams, state: MixtureState, z, rng, R=None) -> tuple[Estimate, MixtureState]:
        """Predict (eqs. 26-28), then update (eqs. 23-25)."""
        return GaussianSumPF.update(params, GaussianSumPF.predict(params, state, rng), z, rng, R)

    @staticmethod
    def estimate(params: GSPFParams, state: MixtureState) -> Estimate:
        """Mixture mean and covariance (moment matching)."""
        w = np.exp(state.logw)
        mean = np.einsum("bg,bgd->bd", w, state.means)
        dm = state.means - mean[:, None, :]
        cov = np.einsum("bg,bgij->bij", w, state.covs) + np.einsum("bg,bgi,bgj->bij", w, dm, dm)
        return Estimate(mean, 0.5 * (cov + np.swapaxes(cov, 1, 2)))
