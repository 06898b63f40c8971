"""Rao-Blackwellised particle filter for jump Markov linear systems, batched over B.

The particles sample only what a Kalman filter cannot carry: a discrete
sequence of *modes* (which motion model holds, switching by a Markov chain
``Pi``, as in the IMM) and of *measurement-noise classes* (inlier or outlier
per camera; or the scale of a heavy-tailed pixel noise).  Conditioned on that
sequence the target's kinematics are linear-Gaussian, so each particle
carries a Kalman filter (mean ``x_i``, covariance ``P_i``) instead of a point:
the mixture Kalman filter of Chen & Liu (2000), the RBPF for jump Markov
linear systems of Doucet, Gordon & Krishnamurthy (2001).  The continuous
state is integrated out exactly (up to the EKF linearisation of a pixel
measurement), so a 9-state constant-acceleration model costs no more
particles than a 6-state one: the sample starvation that keeps a plain
particle filter on a constant-velocity model does not arise.

One cycle, for particle i with mode ``s_i``, weight ``w_i``, and every mode
j and noise class c (the cross product of the per-block classes):

1. mode-matched Kalman prediction ``x_ij = F_j x_i``,
   ``P_ij = F_j P_i F_j^T + Q_j`` (:meth:`RaoBlackwellPF.predict`);
2. the class-matched predictive density of ``z``:
   ``l_ijc = pi_c N(z_c; h(x_ij), H P_ij H^T + R_c) prod_{outlier blocks} u_b``
   with ``R_c = D_c R D_c`` (``D_c`` the per-row noise scale of class c) on
   the blocks class c calls inliers, and the outlier density ``u_b`` (uniform
   over the image) on the others;
3. weight update by the predictive likelihood, marginal over (j, c):
   ``w_i <- w_i sum_jc Pi[s_i, j] l_ijc``; the step's log-likelihood is
   ``log sum_i w_i sum_jc Pi[s_i, j] l_ijc`` (``log p(z_k | z_{1:k-1})``);
4. resampling (systematic by default) when ``ESS < ess_threshold N``;
5. (j, c) drawn for each particle from the *optimal proposal*
   ``p(j, c | s_i, z) ∝ Pi[s_i, j] l_ijc``, then the Kalman update of
   ``x_ij, P_ij`` with class c (Joseph form; outlier blocks unused).

Steps 2-5 are :meth:`RaoBlackwellPF.update`.  Since the weight of step 3 does
not depend on the draw of step 5, resampling before drawing is the
lower-variance order.  The estimate is the moment-matched mixture over
particles, ``mean = sum_i w_i x_i``, ``cov = sum_i w_i [P_i + (x_i - mean)
(x_i - mean)^T]``.  With one mode and one Gaussian noise class every
particle carries the same Kalman filter, and the estimate *is* the Kalman
filter's (the test reference).

Noise classes
-------------
Read from the measurement model's ``robust`` attribute (a model without one
is Gaussian), per noise block: each camera of a
:class:`~armtrack.sensing.StereoPixelLikelihood` (``noise_blocks``), the whole
vector otherwise.

* ``"gaussian"``: one class, ``R``.
* ``"mixture"``: inlier ``R`` with probability ``1 - p_outlier``, outlier
  (the block carries no information about the state; density
  ``exp(outlier_logpdf)``, uniform over the image) with ``p_outlier``: the
  likelihood of the particle filters' outlier mixture, exactly.
* ``"student_t"``: the Student-t is the Gaussian scale mixture
  ``int N(0, R / lam) Gamma(lam; nu/2, rate nu/2) dlam``; it is discretised
  into ``scale_classes`` classes of equal prior probability, the Gamma's
  quantile bins, each with its bin's conditional mean of ``lam``
  (:func:`student_t_scales`).  With 4 classes a bivariate t with ``nu = 3``
  is matched to 0.1 nats out to 5 sigma; beyond that the finite mixture's
  tail is Gaussian with variance ``R / lam_min``.

Per-block classes combine as a cross product (the cameras' classes are
independent a priori), so the stereo mixture has 4 classes and the
Student-t one ``scale_classes**2``.

Interface: the pure ``init`` / ``predict`` / ``update`` / ``step`` /
``estimate`` of the other families; ``rng`` a Generator or one per episode
(episode b draws only from generator b, so a batch equals its single runs).
A NaN row of ``z`` is a missing measurement: those episodes draw each
particle's mode from ``Pi`` and keep its prediction; their log-likelihood is
0.  An episode whose measurement no particle can explain (every ``l_ijc``
zero, e.g. behind a camera under a Gaussian model) keeps its weights and
predictions like a missing frame and reports ``loglik = -inf``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import product

import numpy as np
from scipy.special import logsumexp
from scipy.stats import gamma as _gamma

from ..errors import InputError, NumericalError
from .base import Estimate, broadcast_prior, draw_uniform, missing_rows, rng_batch, rng_subset
from .imm import ModeParams, _check_probabilities, _combine, _sym, _T, check_gaussian_measurement, embed_models
from .resampling import get_resampler

__all__ = ["RBPFParams", "RBPFState", "RaoBlackwellPF", "NoiseClasses", "noise_classes", "student_t_scales",
           "rbpf_mode_probabilities"]

_LOG_2PI = float(np.log(2.0 * np.pi))


def _cholesky_small(S: np.ndarray) -> np.ndarray:
    """Lower Cholesky factors of a stack of small SPD matrices (..., m, m), column by column.

    A loop over the m columns with whole-stack operations: for the m <= 6 of
    a measurement this is several times faster than ``np.linalg.cholesky`` on
    a stack of thousands.  A non-positive pivot raises ``LinAlgError``.
    """
    m = S.shape[-1]
    L = np.zeros_like(S)
    for j in range(m):
        piv = S[..., j, j] - np.einsum("...k,...k->...", L[..., j, :j], L[..., j, :j])
        if not np.all(piv > 0):
            raise np.linalg.LinAlgError("not positive definite")
        L[..., j, j] = np.sqrt(piv)
        for i in range(j + 1, m):
            L[..., i, j] = (S[..., i, j] - np.einsum("...k,...k->...", L[..., i, :j], L[..., j, :j])) / L[..., j, j]
    return L


def _forward_sub(L: np.ndarray, Bm: np.ndarray) -> np.ndarray:
    """``X = L^-1 Bm`` for lower-triangular L (..., m, m) and Bm (..., m, k), row by row."""
    X = np.empty(np.broadcast_shapes(L.shape[:-1], Bm.shape[:-1]) + Bm.shape[-1:])
    for i in range(L.shape[-1]):
        X[..., i, :] = (Bm[..., i, :] - np.einsum("...k,...kj->...j", L[..., i, :i], X[..., :i, :])) \
            / L[..., i, i][..., None]
    return X


def student_t_scales(nu: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Precision scales ``lam`` and prior log-probabilities of an n-class Student-t scale mixture.

    ``lam ~ Gamma(nu/2, rate nu/2)`` is cut into n bins of equal
    probability at its quantiles; class s has probability 1/n and ``lam_s``
    the conditional mean of its bin, ``E[lam | bin s] = n (nu/2)/(nu/2)
    [G_{a+1}(e_{s+1}) - G_{a+1}(e_s)]`` with ``G_{a+1}`` the Gamma(a + 1)
    CDF (so the mean of lam, 1, is kept exactly).

    Returns
    -------
    lam : ndarray, shape (n,)
        Increasing precision scales (the noise covariance of class s is ``R / lam_s``).
    logp : ndarray, shape (n,)
        ``log(1 / n)``.
    """
    nu = float(nu)
    if not (np.isfinite(nu) and nu > 0):
        raise InputError(f"nu must be positive, got {nu!r}")
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise InputError(f"scale_classes must be a positive integer, got {n!r}")
    a = b = nu / 2.0
    edges = _gamma.ppf(np.arange(n + 1) / n, a, scale=1.0 / b)
    cdf1 = _gamma.cdf(edges, a + 1.0, scale=1.0 / b)
    lam = n * (a / b) * np.diff(cdf1)
    return lam, np.full(n, -np.log(n))


@dataclass(frozen=True, eq=False)
class NoiseClasses:
    """The measurement-noise classes of an RBPF (cross product over noise blocks).

    Attributes
    ----------
    mask : ndarray, shape (C, m)
        1 on the rows class c uses (inliers), 0 on its outlier blocks.
    scale : ndarray, shape (C, m)
        Per-row noise standard-deviation factor ``sqrt(1 / lam)`` (1 for a
        Gaussian inlier); ``R_c = diag(scale) R diag(scale)`` on the used rows.
    logprior : ndarray, shape (C,)
        Log prior probability of each class (sums to 1 in probability).
    logout : ndarray, shape (C,)
        Sum of the outlier blocks' log-densities (0 if none).
    labels : tuple of str
        One per class, e.g. ``"inlier|outlier"``.
    """

    mask: np.ndarray
    scale: np.ndarray
    logprior: np.ndarray
    logout: np.ndarray
    labels: tuple

    @property
    def n(self) -> int:
        return self.mask.shape[0]


def noise_classes(measurement, scale_classes: int = 4) -> NoiseClasses:
    """The noise classes implied by a measurement model (module docstring, "Noise classes")."""
    m = int(measurement.dim_z)
    robust = getattr(measurement, "robust", "gaussian")
    blocks = tuple(tuple(int(i) for i in b) for b in getattr(measurement, "noise_blocks", (tuple(range(m)),)))
    if sorted(i for b in blocks for i in b) != list(range(m)):
        raise InputError(f"noise_blocks {blocks} must partition the {m} measurement rows")
    if robust == "gaussian":
        per = [[("inlier", 1.0, 0.0, None)] for _ in blocks]
    elif robust == "mixture":
        eps = float(getattr(measurement, "p_outlier"))
        logu = getattr(measurement, "outlier_logpdf", None)
        if logu is None:
            raise InputError(f"{type(measurement).__name__} has robust='mixture' but no outlier_logpdf: the RBPF "
                             "needs the outlier density of each noise block")
        logu = tuple(float(v) for v in logu())
        if eps <= 0:
            per = [[("inlier", 1.0, 0.0, None)] for _ in blocks]
        else:
            per = [[("inlier", 1.0, np.log1p(-eps), None), ("outlier", 0.0, np.log(eps), logu[bi])]
                   for bi in range(len(blocks))]
    elif robust == "student_t":
        lam, logp = student_t_scales(getattr(measurement, "nu"), scale_classes)
        per = [[(f"lam={lv:.3g}", 1.0 / np.sqrt(lv), lp, None) for lv, lp in zip(lam, logp)] for _ in blocks]
    else:
        raise InputError(f"the RBPF has no noise classes for robust={robust!r}; valid: gaussian, mixture, "
                         "student_t")
    rows = []
    for combo in product(*per):
        mask, scale = np.ones(m), np.ones(m)
        lp = lo = 0.0
        for blk, (name, sc, lpi, lu) in zip(blocks, combo):
            idx = list(blk)
            lp += lpi
            if lu is None:
                scale[idx] = sc
            else:
                mask[idx] = 0.0
                lo += lu
        rows.append((mask, scale, lp, lo, "|".join(c[0] for c in combo)))
    arr = [np.array([r[i] for r in rows], float) for i in range(4)]
    for a in arr:
        a.setflags(write=False)
    return NoiseClasses(*arr, tuple(r[4] for r in rows))


@dataclass(frozen=True, eq=False)
class RBPFParams(ModeParams):
    """Parameters of the Rao-Blackwellised particle filter.

    Parameters
    ----------
    models : LinearMotion or tuple of LinearMotion, length r
        The modes' motion models, embedded in the largest layout by zero
        padding as in :class:`~armtrack.estimation.IMMParams`.  One model
        (r = 1) needs no ``Pi``.
    measurement : GaussianMeasurement or StereoPixelLikelihood
        A model with ``dim_z``, ``covariance``, ``h`` and ``jacobian`` (or
        ``H``); its ``robust`` attribute gives the noise classes.
    Pi : array_like, shape (r, r)
        Mode transition matrix per step (rows sum to 1); required for r > 1.
    mu0 : array_like, shape (r,), optional
        Initial mode probabilities (default uniform).
    n_particles : int
        N (default 100: the particles carry discrete sequences only).
    resampler : str
        One of ``armtrack.estimation.resampling.RESAMPLERS``.
    ess_threshold : float
        Resample an episode when ``ESS < ess_threshold * N``.
    scale_classes : int
        Classes of the Student-t scale mixture per noise block (``robust =
        "student_t"`` only).
    ndim : int
        Spatial dimension of the derivative-blocked layout.
    """

    models: object
    measurement: object
    Pi: np.ndarray | None = None
    mu0: np.ndarray | None = None
    n_particles: int = 100
    resampler: str = "systematic"
    ess_threshold: float = 0.5
    scale_classes: int = 4
    ndim: int = 3
    F: np.ndarray = field(init=False, repr=False)
    Q: np.ndarray = field(init=False, repr=False)
    logPi: np.ndarray = field(init=False, repr=False)
    noise: NoiseClasses = field(init=False, repr=False)

    def __post_init__(self):
        models = (self.models,) if hasattr(self.models, "F") else self.models
        models, F, Q, _ = embed_models(models, self.ndim, "the RBPF's modes")
        r, d = len(models), F.shape[-1]
        if self.Pi is None:
            if r > 1:
                raise InputError(f"Pi is required for r = {r} modes: the ({r}, {r}) Markov transition matrix")
            Pi = np.ones((1, 1))
        else:
            Pi = _check_probabilities("Pi", self.Pi, (r, r), "one row and column per model")
        mu0 = (np.full(r, 1.0 / r) if self.mu0 is None
               else _check_probabilities("mu0", self.mu0, (r,), "one probability per model"))
        n = self.n_particles
        if isinstance(n, float) and float(n).is_integer():
            n = int(n)
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
            raise InputError(f"n_particles must be a positive integer, got {self.n_particles!r}")
        get_resampler(self.resampler)
        if not (0.0 <= float(self.ess_threshold) <= 1.0):
            raise InputError(f"ess_threshold must lie in [0, 1], got {self.ess_threshold!r}")
        check_gaussian_measurement(self.measurement, d, "the RBPF")
        with np.errstate(divide="ignore"):
            logPi = np.log(Pi)
        logPi.setflags(write=False)
        object.__setattr__(self, "models", models)
        object.__setattr__(self, "Pi", Pi)
        object.__setattr__(self, "mu0", mu0)
        object.__setattr__(self, "n_particles", int(n))
        object.__setattr__(self, "F", F)
        object.__setattr__(self, "Q", Q)
        object.__setattr__(self, "logPi", logPi)
        object.__setattr__(self, "noise", noise_classes(self.measurement, self.scale_classes))


@dataclass(frozen=True, eq=False)
class RBPFState:
    """Run state of the RBPF for B episodes and N particles.

    Attributes
    ----------
    means : ndarray, shape (B, N, d)
        Each particle's Kalman mean (after ``predict``: the previous posterior).
    covs : ndarray, shape (B, N, d, d)
        Each particle's Kalman covariance.
    modes : ndarray of int, shape (B, N)
        Each particle's current mode.
    logw : ndarray, shape (B, N)
        Normalised log-weights.
    loglik : ndarray, shape (B,)
        The step's measurement log-likelihood ``log p(z_k | z_{1:k-1})`` (0
        when missing or before the update).
    pred_means : ndarray, shape (B, N, r, d), or None
        After :meth:`RaoBlackwellPF.predict`: the mode-matched predictions.
    pred_covs : ndarray, shape (B, N, r, d, d), or None
    k : int
        Steps taken.
    """

    means: np.ndarray
    covs: np.ndarray
    modes: np.ndarray
    logw: np.ndarray
    loglik: np.ndarray
    pred_means: np.ndarray | None = None
    pred_covs: np.ndarray | None = None
    k: int = 0


def rbpf_mode_probabilities(params: RBPFParams, state: RBPFState) -> np.ndarray:
    """Posterior mode probabilities ``sum_i w_i [s_i = j]``, shape (B, r)."""
    w = np.exp(state.logw)
    onehot = state.modes[..., None] == np.arange(params.n_models)
    return np.einsum("bn,bnj->bj", w, onehot)


def _categorical(logp: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Inverse-CDF draws from rows of unnormalised log-probabilities ``logp`` (..., K) with uniforms ``u`` (...)."""
    top = np.max(logp, axis=-1, keepdims=True)
    p = np.exp(logp - np.where(np.isfinite(top), top, 0.0))
    c = np.cumsum(p, axis=-1)
    idx = np.sum(c < (u * c[..., -1])[..., None], axis=-1)
    return np.minimum(idx, logp.shape[-1] - 1)


class RaoBlackwellPF:
    """Rao-Blackwellised particle filter over modes and noise classes (module docstring).

    Examples
    --------
    >>> import numpy as np
    >>> from armtrack.estimation import (RaoBlackwellPF, RBPFParams, constant_acceleration, constant_velocity,
    ...                                  position_measurement, run_filter)
    >>> dt = 1 / 30
    >>> p = RBPFParams((constant_velocity(dt, 0.01), constant_acceleration(dt, 1.0)),
    ...                position_measurement(0.002, dim_x=9), Pi=[[0.98, 0.02], [0.02, 0.98]], n_particles=50)
    >>> zs = np.zeros((5, 2, 3))
    >>> means, covs, st = run_filter(RaoBlackwellPF, p, [np.random.default_rng(i) for i in range(2)],
    ...                              np.zeros(9), np.eye(9) * 1e-2, zs)
    >>> means.shape, st.modes.shape
    ((5, 2, 9), (2, 50))
    """

    name = "rbpf"
    Params = RBPFParams

    @staticmethod
    def init(params: RBPFParams, rng, mean, cov, batch: int | None = None) -> RBPFState:
        """Every particle carries the prior ``N(mean, cov)``; modes drawn from ``mu0``.

        Parameters
        ----------
        params : RBPFParams
        rng : Generator or sequence of B Generators
        mean : array_like, shape (d,) or (B, d)
        cov : array_like, shape (d, d) or (B, d, d)
        batch : int, optional
        """
        m, P = broadcast_prior(mean, cov, rng_batch(rng, batch), params.dim)
        B, N = m.shape[0], params.n_particles
        u = draw_uniform(rng, (B, N))
        modes = _categorical(np.log(np.maximum(params.mu0, 1e-300)) + np.zeros((B, N, 1)), u)
        return RBPFState(np.repeat(m[:, None], N, axis=1), np.repeat(P[:, None], N, axis=1), modes,
                         np.full((B, N), -np.log(N)), np.zeros(B), None, None, 0)

    @staticmethod
    def predict(params: RBPFParams, state: RBPFState, rng=None) -> RBPFState:
        """Mode-matched Kalman predictions of every particle (step 1): ``pred_means`` (B, N, r, d)."""
        F, Q = params.F, params.Q
        B, N, d = state.means.shape
        r = F.shape[0]
        xp = np.empty((B, N, r, d))
        Pp = np.empty((B, N, r, d, d))
        P2 = state.covs.reshape(B * N * d, d)
        for j in range(r):            # r modes, each one 2-D matmul over every particle (not a batched one)
            xp[:, :, j] = state.means @ F[j].T
            PFt = (P2 @ F[j].T).reshape(B * N, d, d)                     # P F^T
            FPFt = (np.ascontiguousarray(_T(PFt)).reshape(B * N * d, d) @ F[j].T).reshape(B, N, d, d)
            Pp[:, :, j] = _sym(FPFt) + Q[j]
        return RBPFState(state.means, state.covs, state.modes, state.logw, np.zeros(state.logw.shape[0]), xp, Pp,
                         state.k + 1)

    @staticmethod
    def update(params: RBPFParams, state: RBPFState, z, rng, R=None) -> tuple[Estimate, RBPFState]:
        """Weights by the marginal predictive likelihood, resampling, optimal (mode, class) draw, Kalman update.

        Parameters
        ----------
        params : RBPFParams
        state : RBPFState
            After :meth:`predict`.
        z : ndarray, shape (B, m)
            Measurement; NaN rows are missing.
        rng : Generator or sequence of B Generators
        R : ndarray, shape (m, m) or (B, m, m), optional
            This step's noise covariance (before the classes' scaling).

        Returns
        -------
        Estimate
            Moment-matched mixture over particles, mean (B, d), cov (B, d, d).
        RBPFState
            Posterior.
        """
        if state.pred_means is None:
            raise InputError("RaoBlackwellPF.update needs a predicted state: call predict first (or step)")
        meas, nc = params.measurement, params.noise
        xp, Pp = state.pred_means, state.pred_covs            # (B, N, r, d), (B, N, r, d, d)
        B, N, r, d = xp.shape
        m, C = meas.dim_z, nc.n
        z, miss = missing_rows(z, B, m)
        prior = params.logPi[state.modes]                     # (B, N, r): log Pi[s_i, j]
        seen = ~miss
        a = np.full((B, N, r, C), -np.inf)
        HP_all = np.zeros((B, N, r, m, d))
        L_all = np.broadcast_to(np.eye(m), (B, N, r, C, m, m)).copy()
        y_all = np.zeros((B, N, r, C, m))
        if seen.any():
            b = np.flatnonzero(seen)
            if hasattr(meas, "jacobian") and hasattr(meas, "h"):
                H = np.asarray(meas.jacobian(xp[b]), float)   # (b, N, r, m, d)
                zhat = np.asarray(meas.h(xp[b]), float)        # (b, N, r, m)
            else:
                H = np.broadcast_to(np.asarray(meas.H, float), (b.size, N, r, m, d))
                zhat = xp[b] @ np.asarray(meas.H, float).T
            off = np.isnan(zhat)                               # behind a camera
            zhat = np.where(off, 0.0, zhat)
            H = np.where(off[..., None], 0.0, H)
            Rb = np.asarray(meas.covariance(B, R), float)[b]   # (b, m, m)
            Rc = nc.scale[None, :, :, None] * Rb[:, None] * nc.scale[None, :, None, :]  # (b, C, m, m)
            HP = H @ Pp[b]                                     # (b, N, r, m, d)
            HPHt = _sym(HP @ _T(H))                            # (b, N, r, m, m)
            mm = nc.mask[:, :, None] * nc.mask[:, None, :]     # (C, m, m)
            S = mm * (HPHt[:, :, :, None] + Rc[:, None, None]) + np.eye(m) * (1.0 - nc.mask)[:, None, :]
            nu = (z[b][:, None, None, :] - zhat)[:, :, :, None, :] * nc.mask   # (b, N, r, C, m)
            # a class that uses a block the particle cannot be seen in has no support
            blind = np.any(off[:, :, :, None, :] & (nc.mask > 0), axis=-1)    # (b, N, r, C)
            try:
                L = _cholesky_small(S)
            except np.linalg.LinAlgError:
                raise NumericalError(f"RBPF step {state.k}: an innovation covariance is not positive definite "
                                     f"(episodes {b.tolist()})") from None
            y = _forward_sub(L, nu[..., None])[..., 0]
            logdet = 2.0 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(-1)
            used = nc.mask.sum(-1)                             # (C,)
            ll = -0.5 * (np.einsum("...m,...m->...", y, y) + logdet + used * _LOG_2PI) + nc.logout + nc.logprior
            ll = np.where(blind | np.isnan(ll), -np.inf, ll)
            a[b] = prior[b][..., None] + ll
            HP_all[b], L_all[b], y_all[b] = HP, L, np.where(np.isfinite(y), y, 0.0)
        lse = logsumexp(a.reshape(B, N, r * C), axis=-1)      # (B, N)
        tot = logsumexp(state.logw + lse, axis=-1)            # (B,): log p(z_k | z_{1:k-1})
        informative = seen & np.isfinite(tot)
        logw = state.logw.copy()
        if informative.any():
            logw[informative] = state.logw[informative] + lse[informative] - tot[informative, None]
        loglik = np.where(seen, tot, 0.0)
        # draw categories: informative rows from the optimal proposal, the others from the chain alone
        logq = np.where(informative[:, None, None, None], a,
                        np.concatenate([prior[..., None], np.full((B, N, r, C - 1), -np.inf)], axis=-1)
                        if C > 1 else prior[..., None])
        # resampling (ancestors; identity where not needed), then the category draws
        ess = np.exp(-logsumexp(2.0 * logw, axis=-1))
        rows = np.flatnonzero(informative & (ess < params.ess_threshold * N))
        anc = np.broadcast_to(np.arange(N), (B, N)).copy()
        if rows.size:
            anc[rows] = get_resampler(params.resampler)(logw[rows], rng_subset(rng, rows), log=True)
            logw[rows] = -np.log(N)
        u = draw_uniform(rng, (B, N))
        bi = np.arange(B)[:, None]
        logq = logq[bi, anc].reshape(B, N, r * C)
        pick = _categorical(logq, u)
        # a particle of weight zero (no class explains z) only predicts
        live = informative[:, None] & np.isfinite(np.max(logq, axis=-1))
        j, c = pick // C, pick % C
        xj = xp[bi, anc, j]                                   # (B, N, d)
        Pj = Pp[bi, anc, j]                                   # (B, N, d, d)
        xn, Pn = xj.copy(), Pj.copy()
        if live.any():
            # the Kalman update with the drawn (mode, class), from the factors of step 2: with L the Cholesky
            # factor of the class's innovation covariance and y = L^-1 nu, W^T = L^-1 H P gives
            # x+ = x + W y and P+ = P - W W^T (masked rows: identity in L, zero in H and y)
            g = np.flatnonzero(live.any(axis=1))
            bg = g[:, None]
            ag, jg, cg = anc[g], j[g], c[g]
            HmP = HP_all[bg, ag, jg] * nc.mask[cg][..., None]               # (g, N, m, d): H P, used rows
            Lg, yg = L_all[bg, ag, jg, cg], y_all[bg, ag, jg, cg]
            Wt = _forward_sub(Lg, HmP)                                       # (g, N, m, d) = L^-1 H P
            lv = live[g][..., None]
            xn[g] = np.where(lv, xj[g] + np.einsum("gnmd,gnm->gnd", Wt, yg), xj[g])
            Pn[g] = np.where(lv[..., None], _sym(Pj[g] - _T(Wt) @ Wt), Pj[g])
        new = RBPFState(xn, Pn, j.astype(np.int64), logw, loglik, None, None, state.k)
        return RaoBlackwellPF.estimate(params, new), new

    @staticmethod
    def step(params: RBPFParams, state: RBPFState, z, rng, R=None) -> tuple[Estimate, RBPFState]:
        """Predict, then update: one full cycle."""
        P = RaoBlackwellPF
        return P.update(params, P.predict(params, state, rng), z, rng, R)

    @staticmethod
    def estimate(params, state: RBPFState) -> Estimate:
        """Moment-matched mixture over particles (over particles and modes after ``predict``)."""
        if state.pred_means is not None:
            w = np.exp(state.logw[..., None] + params.logPi[state.modes])        # (B, N, r)
            B, N, r, d = state.pred_means.shape
            x = state.pred_means.reshape(B, N * r, d)
            P = state.pred_covs.reshape(B, N * r, d, d)
            w = w.reshape(B, N * r)
        else:
            w, x, P = np.exp(state.logw), state.means, state.covs
        return Estimate(*_combine(w / w.sum(axis=1, keepdims=True), x, P))
