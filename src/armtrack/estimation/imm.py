"""Interacting Multiple Model (IMM) estimator, batched over B.

The textbook IMM of Blom & Bar-Shalom (1988), in the form of Bar-Shalom, Li &
Kirubarajan, *Estimation with Applications to Tracking and Navigation* (2001),
ch. 11.6: r linear-Gaussian motion models ("modes") switch according to a
Markov chain with transition matrix ``Pi``; one Kalman filter per mode, whose
initial conditions are re-mixed at every step.  One cycle, with ``mu_i`` the
mode probabilities after the last update:

1. mode prediction: ``c_j = sum_i Pi_ij mu_i``;
2. mixing probabilities: ``mu_{i|j} = Pi_ij mu_i / c_j``;
3. mixed initial conditions: ``x0_j = sum_i mu_{i|j} x_i``,
   ``P0_j = sum_i mu_{i|j} [P_i + (x_i - x0_j)(x_i - x0_j)^T]``;
4. mode-matched prediction: ``x_j^- = F_j x0_j``, ``P_j^- = F_j P0_j F_j^T + Q_j``;
5. mode-matched update with ``z`` (Joseph form, as :class:`KalmanFilter`),
   likelihood ``L_j = N(z; zhat_j, S_j)``;
6. mode probability update: ``mu_j' = c_j L_j / sum_k c_k L_k``;
7. combination (moment matching): ``x = sum_j mu_j' x_j``,
   ``P = sum_j mu_j' [P_j + (x_j - x)(x_j - x)^T]``.

Steps 1-4 are :meth:`InteractingMultipleModel.predict` (after it the state
holds the predicted mixture: per-mode predictions with weights ``c``), steps
5-6 are :meth:`~InteractingMultipleModel.update`, and step 7 is
:meth:`~InteractingMultipleModel.estimate` (what ``update`` returns).  Same
pure interface as the Kalman family (``init``, ``predict``, ``update``,
``step``, ``estimate``; the ``rng`` argument is accepted and ignored).  A NaN
row of ``z`` is a missing measurement: that episode only predicts, its mode
probabilities propagate by the Markov chain alone (``mu' = c``) and its
log-likelihood for the step is 0.

Models of different dimensions
------------------------------
The motion models of :mod:`~armtrack.estimation.motion` are blocked by
derivative, position first (CV ``[p, v]``, d = 6; CA and Singer
``[p, v, a]``, d = 9), so a smaller model's state is the leading block of a
larger one's.  The IMM works in the largest layout, ``d = max_j d_j``; a model
with ``d_j < d`` is embedded by padding its ``F`` and ``Q`` with zeros::

    F_j^pad = [[F_j, 0], [0, 0]],   Q_j^pad = [[Q_j, 0], [0, 0]]

i.e. its prediction *resets the extra derivatives to zero with zero
variance*: the CV mode asserts "no acceleration".  Effects: (i) the mixing is
done in the common d-dimensional space: the CA mode's mixed initial condition
takes the fraction ``mu_{CV|CA}`` of its acceleration from the CV mode, i.e.
zero, plus the spread-of-means term in its acceleration variance, so a
dormant CA mode's acceleration stays near zero while the target does not
manoeuvre; (ii) the CV mode's predicted acceleration is exactly zero, and so
is its updated one (zero covariance rows give zero gain rows), so for r = 2
the combined acceleration estimate is ``mu_CA a_CA`` with covariance
``mu_CA P_aa + mu_CV mu_CA a_CA a_CA^T``: shrunk towards zero while the CV
mode dominates; (iii) the CV mode's covariance is singular (zero
acceleration rows): only the innovation covariance ``S = H P H^T + R`` is
inverted, and it is positive definite since ``R`` is; (iv) with all models of
the same dimension nothing is padded.  The alternative of carrying the extra
derivatives through the smaller model unchanged (identity block, no noise) is
*not* used: the CV mode would then hold, and mix back into the CA mode, an
acceleration it does not model.

Numerics
--------
* Mixing uses the mode probabilities clipped to ``>= prob_floor`` (default
  ``1e-12``) and renormalised, so that a mode whose probability underflowed
  can be re-entered and ``mu_{i|j}`` is never 0/0.  Consequence: a mode's
  predicted probability is at least about ``prob_floor * Pi_jj``, so its
  posterior never falls much below that times one step's likelihood ratio,
  and with ``Pi = I`` the IMM is the exact Bayes model posterior only up to
  an absolute error of order ``prob_floor`` (the floor has no effect while
  every probability is above it).
* Mixing weights, the predicted mode probabilities and the mode-probability
  update are computed in the log domain (log-sum-exp), so a very unlikely
  mode gives a probability of (nearly) 0, never NaN.  A column of ``Pi`` that
  is all zero (a mode that can never be entered) gets ``c_j = 0``; its mixed
  initial condition is then the overall mixture.
* If no mode explains ``z`` at all (every mode's log-likelihood is -inf,
  e.g. a residual beyond 1e150 sigma), the predicted mode probabilities are
  kept and the step's log-likelihood is ``-inf``.
* Covariances are symmetrised after every operation; the update is the
  Joseph form, as in :class:`~armtrack.estimation.KalmanFilter`.

Measurement models: any model the KF / EKF accept.  If the model exposes
``jacobian`` (:class:`~armtrack.estimation.GaussianMeasurement`,
:class:`~armtrack.sensing.StereoPixelLikelihood`) each mode's update is the
EKF update linearised at that mode's predicted mean (for a linear model this
is exactly the KF update); a model with only ``H`` is used linearly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, NumericalError
from .base import Estimate, broadcast_prior, missing_rows

__all__ = [
    "IMMParams",
    "IMMState",
    "InteractingMultipleModel",
    "mode_probabilities",
    "imm_loglik",
    "DEFAULT_PROB_FLOOR",
]

_LOG_2PI = float(np.log(2.0 * np.pi))

#: Default floor of the mode probabilities used for mixing (see the module docstring).
DEFAULT_PROB_FLOOR = 1e-12

_BUILD_HINT = ("IMM params are built with IMMParams(models=(cv, ca), measurement=..., Pi=...), "
               "or make_params('imm', (cv, ca), measurement, Pi=...)")


def _T(a: np.ndarray) -> np.ndarray:
    return np.swapaxes(a, -1, -2)


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + _T(a))


def _log(a: np.ndarray) -> np.ndarray:
    """Natural log with ``log 0 = -inf`` and no warning."""
    with np.errstate(divide="ignore"):
        return np.log(a)


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    """``log sum exp a`` along ``axis``; ``-inf`` where every entry is ``-inf``."""
    amax = np.max(a, axis=axis, keepdims=True)
    shift = np.where(np.isfinite(amax), amax, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - shift), axis=axis, keepdims=True)) + shift
    return np.squeeze(out, axis=axis)


def _check_probabilities(name: str, a, shape: tuple[int, ...], what: str) -> np.ndarray:
    a = np.array(a, dtype=float)
    if a.shape != shape:
        raise InputError(f"{name} must have shape {shape} ({what}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be finite")
    if np.any(a < 0):
        raise InputError(f"{name} must be non-negative, got min {a.min():g}")
    sums = a.sum(axis=-1)
    if np.any(np.abs(sums - 1.0) > 1e-9):
        rows = "rows" if a.ndim == 2 else "entries"
        raise InputError(f"{name} {rows} must sum to 1 (within 1e-9), got sums {np.round(sums, 12).tolist()}")
    a.setflags(write=False)
    return a


def check_gaussian_measurement(meas, d: int, who: str) -> None:
    """Raise an InputError unless ``meas`` is a Gaussian measurement model on a ``d``-D state.

    ``dim_z``, ``covariance(B, R)`` and either ``h`` and ``jacobian``
    (linearised update) or a matrix ``H``, as the Kalman filters need.
    """
    missing = [n for n in ("dim_z", "covariance") if not hasattr(meas, n)]
    if not (hasattr(meas, "jacobian") and hasattr(meas, "h")) and not hasattr(meas, "H"):
        missing.append("h and jacobian (or H)")
    if missing:
        raise InputError(
            f"measurement lacks {', '.join(missing)}: {who} needs a Gaussian measurement model, as the "
            "Kalman filters do (use a particle filter for a likelihood-only model)"
        )
    dx = getattr(meas, "dim_x", None)
    if dx is not None and dx != d:
        raise InputError(
            f"measurement acts on a {dx}-D state but {who}'s common layout (its largest model) is {d}-D"
        )


def embed_models(models, ndim: int = 3, what: str = "the IMM's modes"):
    """Validate r motion models and embed them in the largest layout by zero padding.

    Shared by the IMM and :class:`~armtrack.estimation.rbpf.RaoBlackwellPF`
    (module docstring, "Models of different dimensions").

    Returns
    -------
    models : tuple of LinearMotion
    F, Q : ndarray, shape (r, d, d)
        Zero-padded transition matrices and process-noise covariances (read-only).
    dims : tuple of int
        Each model's own dimension.
    """
    if hasattr(models, "F") or not isinstance(models, (tuple, list)):
        raise InputError(
            f"models must be a tuple of r LinearMotion models ({what}), got "
            f"{type(models).__name__}: {_BUILD_HINT}"
        )
    models = tuple(models)
    if not models:
        raise InputError(f"models must hold at least one LinearMotion: {_BUILD_HINT}")
    for j, mdl in enumerate(models):
        if not (hasattr(mdl, "F") and hasattr(mdl, "Q") and hasattr(mdl, "dim")):
            raise InputError(f"models[{j}] must be a LinearMotion (with F, Q and dim), got {type(mdl).__name__}")
    if not isinstance(ndim, (int, np.integer)) or isinstance(ndim, bool) or ndim < 1:
        raise InputError(f"ndim must be a positive integer (spatial dimension), got {ndim!r}")
    ndim = int(ndim)
    dims = tuple(int(m.dim) for m in models)
    for j, dj in enumerate(dims):
        if dj % ndim:
            raise InputError(
                f"models[{j}] has dimension {dj}, not a multiple of ndim = {ndim}: the filter needs "
                f"derivative-blocked layouts, position first (d = {ndim} k)"
            )
    r, d = len(models), max(dims)
    F = np.zeros((r, d, d))
    Q = np.zeros((r, d, d))
    for j, mdl in enumerate(models):
        F[j, : dims[j], : dims[j]] = mdl.F
        Q[j, : dims[j], : dims[j]] = 0.5 * (mdl.Q + mdl.Q.T)
    F.setflags(write=False)
    Q.setflags(write=False)
    return models, F, Q, dims


class ModeParams:
    """``dim`` and ``n_models`` of a params class holding r zero-padded modes ``F`` (r, d, d) (IMM, RBPF)."""

    @property
    def dim(self) -> int:
        """Common state dimension d (the largest model's)."""
        return self.F.shape[-1]

    @property
    def n_models(self) -> int:
        """Number of modes r."""
        return self.F.shape[0]


@dataclass(frozen=True, eq=False)
class IMMParams(ModeParams):
    """Parameters of the IMM.

    Parameters
    ----------
    models : tuple of LinearMotion, length r
        The mode-matched motion models (``F``, ``Q``), possibly of different
        dimensions ``d_j = ndim * k_j`` (derivative-blocked, position first);
        the smaller ones are embedded in the largest layout by zero padding
        (module docstring).  ``r = 1`` reduces to the Kalman filter.
    measurement : GaussianMeasurement or StereoPixelLikelihood
        A Gaussian measurement model, as for the KF / EKF: ``dim_z``,
        ``covariance(B, R)`` and either ``h`` and ``jacobian`` (linearised
        update) or a matrix ``H``.  It acts on the common d-dim state.
    Pi : array_like, shape (r, r)
        Markov transition matrix, ``Pi[i, j] = P(mode j at k | mode i at k-1)``
        per step: non-negative, rows summing to 1 (within 1e-9).  Required
        (the ``None`` default only gives a clear error message).
    mu0 : array_like, shape (r,), optional
        Mode probabilities at time 0 (default uniform).
    ndim : int
        Spatial dimension (3 for a point in space); every model's dimension
        must be a multiple of it.
    prob_floor : float
        Floor of the mode probabilities used for mixing, in (0, 1/r)
        (default :data:`DEFAULT_PROB_FLOOR`).

    Attributes
    ----------
    F : ndarray, shape (r, d, d)
        The models' transition matrices in the common layout (zero padded).
    Q : ndarray, shape (r, d, d)
        Their process-noise covariances (zero padded).
    dims : tuple of int
        Each model's own dimension ``d_j``.
    """

    models: tuple
    measurement: object
    Pi: np.ndarray | None = None
    mu0: np.ndarray | None = None
    ndim: int = 3
    prob_floor: float = DEFAULT_PROB_FLOOR
    F: np.ndarray = field(init=False, repr=False)
    Q: np.ndarray = field(init=False, repr=False)
    dims: tuple = field(init=False, repr=False)

    def __post_init__(self):
        models, F, Q, dims = embed_models(self.models, self.ndim)
        ndim, r, d = int(self.ndim), len(models), F.shape[-1]
        if self.Pi is None:
            raise InputError(f"Pi is required: the ({r}, {r}) Markov transition matrix of the modes; {_BUILD_HINT}")
        Pi = _check_probabilities("Pi", self.Pi, (r, r), "one row and column per model")
        if self.mu0 is None:
            mu0 = np.full(r, 1.0 / r)
            mu0.setflags(write=False)
        else:
            mu0 = _check_probabilities("mu0", self.mu0, (r,), "one probability per model")
        floor = float(self.prob_floor)
        if not (np.isfinite(floor) and 0.0 < floor < 1.0 / r):
            raise InputError(f"prob_floor must lie in (0, 1/r) = (0, {1.0 / r:g}), got {self.prob_floor!r}")
        check_gaussian_measurement(self.measurement, d, "the IMM")
        object.__setattr__(self, "models", models)
        object.__setattr__(self, "Pi", Pi)
        object.__setattr__(self, "mu0", mu0)
        object.__setattr__(self, "ndim", ndim)
        object.__setattr__(self, "prob_floor", floor)
        object.__setattr__(self, "F", F)
        object.__setattr__(self, "Q", Q)
        object.__setattr__(self, "dims", dims)


@dataclass(frozen=True, eq=False)
class IMMState:
    """Run state of the IMM for B episodes and r modes.

    Attributes
    ----------
    means : ndarray, shape (B, r, d)
        Mode-matched means (after :meth:`~InteractingMultipleModel.predict`:
        predictions; after an update: posteriors), SI units of the state.
    covs : ndarray, shape (B, r, d, d)
        Mode-matched covariances.
    mu : ndarray, shape (B, r)
        Mode probabilities (after ``predict``: the Markov-chain predictions
        ``c_j``; after an update: the posteriors).
    loglik : ndarray, shape (B,)
        Measurement log-likelihood of the step's update,
        ``log sum_j c_j N(z; zhat_j, S_j)`` (``log p(z_k | z_{1:k-1})``, z in
        the measurement's units); 0 for a missing measurement and before the
        step's update, so summing over steps gives the log marginal likelihood.
    k : int
        Steps taken.
    """

    means: np.ndarray
    covs: np.ndarray
    mu: np.ndarray
    loglik: np.ndarray
    k: int = 0


def mode_probabilities(state: IMMState) -> np.ndarray:
    """Mode probabilities of an IMM state.

    Parameters
    ----------
    state : IMMState
        A state from :class:`InteractingMultipleModel`.

    Returns
    -------
    ndarray, shape (B, r)
        ``P(mode j | z_{1:k})`` after an update (the Markov-chain prediction
        after :meth:`InteractingMultipleModel.predict`); rows sum to 1.
    """
    return state.mu


def imm_loglik(state: IMMState) -> np.ndarray:
    """Measurement log-likelihood of the step's update.

    Parameters
    ----------
    state : IMMState
        A state from :class:`InteractingMultipleModel`.

    Returns
    -------
    ndarray, shape (B,)
        ``log sum_j c_j N(z; zhat_j, S_j)`` (:attr:`IMMState.loglik`): 0 for a
        missing measurement, ``-inf`` if no mode explains ``z`` at all.
    """
    return state.loglik


def _combine(mu: np.ndarray, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Moment-matched mixture: mu (B, r), x (B, r, d), P (B, r, d, d) -> (B, d), (B, d, d)."""
    mean = np.einsum("bj,bjd->bd", mu, x)
    dx = x - mean[:, None, :]
    cov = np.einsum("bj,bjde->bde", mu, P) + np.einsum("bjd,bje->bde", mu[:, :, None] * dx, dx)
    return mean, _sym(cov)


class InteractingMultipleModel:
    """Interacting Multiple Model estimator (Blom & Bar-Shalom 1988).

    r Kalman filters, one per motion model, re-mixed every step according to
    a Markov chain ``Pi`` over the modes; see the module docstring for the
    equations, the embedding of models of different dimensions and the
    numerics.  The estimate is the moment-matched Gaussian mixture; the mode
    probabilities are :func:`mode_probabilities` and the measurement
    log-likelihood :func:`imm_loglik`.

    Examples
    --------
    >>> import numpy as np
    >>> from armtrack.estimation import (IMMParams, InteractingMultipleModel, constant_acceleration,
    ...                                  constant_velocity, position_measurement, run_filter)
    >>> dt = 1 / 30
    >>> p = IMMParams(models=(constant_velocity(dt, 0.01), constant_acceleration(dt, 50.0)),
    ...               measurement=position_measurement(0.002, dim_x=9), Pi=[[0.99, 0.01], [0.03, 0.97]])
    >>> means, covs, st = run_filter(InteractingMultipleModel, p, None, np.zeros(9), np.eye(9) * 1e-2,
    ...                              np.zeros((5, 2, 3)))
    >>> means.shape, st.mu.shape
    ((5, 2, 9), (2, 2))
    """

    name = "imm"
    Params = IMMParams

    @staticmethod
    def init(params: IMMParams, rng, mean, cov, batch: int | None = None) -> IMMState:
        """Prior at time 0, the same for every mode.

        Parameters
        ----------
        params : IMMParams
            Models, measurement, ``Pi`` and ``mu0``.
        rng : object
            Ignored (accepted for the common interface).
        mean : array_like, shape (d,) or (B, d)
            Prior mean in the common layout.
        cov : array_like, shape (d, d) or (B, d, d)
            Prior covariance.
        batch : int, optional
            B (inferred from ``mean`` / ``cov`` when omitted).

        Returns
        -------
        IMMState
            ``means`` (B, r, d), ``covs`` (B, r, d, d), ``mu`` = ``mu0`` (B, r).
        """
        m, P = broadcast_prior(mean, cov, batch, params.dim)
        B, r = m.shape[0], params.n_models
        means = np.repeat(m[:, None, :], r, axis=1)
        covs = np.repeat(P[:, None, :, :], r, axis=1)
        mu = np.broadcast_to(params.mu0, (B, r)).copy()
        return IMMState(means, covs, mu, np.zeros(B), 0)

    @staticmethod
    def predict(params: IMMParams, state: IMMState, rng=None) -> IMMState:
        """Interaction (mixing) and mode-matched prediction (steps 1-4).

        Parameters
        ----------
        params : IMMParams
            Models, measurement, ``Pi`` and ``mu0``.
        state : IMMState
            State after the previous update (or :meth:`init`).
        rng : object, optional
            Ignored.

        Returns
        -------
        IMMState
            Per-mode predictions ``F_j x0_j`` (B, r, d), ``F_j P0_j F_j^T + Q_j``
            (B, r, d, d); ``mu`` the predicted mode probabilities ``c`` (B, r);
            ``loglik`` zero; ``k + 1``.
        """
        B, r, d = state.means.shape
        mu = np.maximum(state.mu, params.prob_floor)
        mu = mu / mu.sum(axis=1, keepdims=True)
        # log(Pi_ij mu_i), (B, i, j); the mixing weights mu_{i|j} normalise each column.
        A = _log(params.Pi)[None, :, :] + np.log(mu)[:, :, None]
        logc = _logsumexp(A, axis=1)  # (B, j)
        entered = np.isfinite(logc)
        W = np.exp(A - np.where(entered, logc, 0.0)[:, None, :])
        if not entered.all():  # a mode that cannot be entered: mix it from the overall mixture
            W = np.where(entered[:, None, :], W, mu[:, :, None])
        c = np.exp(logc)
        c = c / c.sum(axis=1, keepdims=True)
        x, P = state.means, state.covs
        x0 = np.einsum("bij,bid->bjd", W, x)
        dx = x[:, :, None, :] - x0[:, None, :, :]  # (B, i, j, d)
        P0 = np.einsum("bij,bide->bjde", W, P) + np.einsum("bijd,bije->bjde", W[..., None] * dx, dx)
        P0 = _sym(P0)
        F, Q = params.F, params.Q
        xp = np.einsum("jde,bje->bjd", F, x0)
        Pp = _sym(F[None] @ P0 @ _T(F)[None] + Q[None])
        return IMMState(xp, Pp, c, np.zeros(B), state.k + 1)

    @staticmethod
    def update(params: IMMParams, state: IMMState, z, rng=None, R=None) -> tuple[Estimate, IMMState]:
        """Mode-matched Joseph-form updates and mode-probability update (steps 5-6).

        Parameters
        ----------
        params : IMMParams
            Models, measurement, ``Pi`` and ``mu0``.
        state : IMMState
            Predicted state (after :meth:`predict`).
        z : ndarray, shape (B, m)
            Measurement (units of the measurement model); NaN rows are missing.
        rng : object, optional
            Ignored.
        R : ndarray, shape (m, m) or (B, m, m), optional
            Noise covariance for this step.

        Returns
        -------
        Estimate
            The combined (moment-matched) posterior, mean (B, d), cov (B, d, d).
        IMMState
            Posterior per-mode means / covariances, mode probabilities and the
            step's log-likelihood.
        """
        meas = params.measurement
        B, r, d = state.means.shape
        z, miss = missing_rows(z, B, meas.dim_z)
        if miss.all():
            new = IMMState(state.means, state.covs, state.mu, np.zeros(B), state.k)
            return InteractingMultipleModel.estimate(params, new), new
        x, P = state.means, state.covs
        if hasattr(meas, "jacobian") and hasattr(meas, "h"):
            Hx = np.asarray(meas.jacobian(x), dtype=float)  # (B, r, m, d)
            zhat = np.asarray(meas.h(x), dtype=float)  # (B, r, m)
        else:
            H = np.asarray(meas.H, dtype=float)
            Hx = np.broadcast_to(H, (B, r) + H.shape)
            zhat = x @ H.T
        m = meas.dim_z
        Rb = np.asarray(meas.covariance(B, R), dtype=float)[:, None]  # (B, 1, m, m)
        HP = Hx @ P  # (B, r, m, d)
        S = _sym(HP @ _T(Hx) + Rb)
        try:
            K = _T(np.linalg.solve(S, HP))  # (B, r, d, m)
            L = np.linalg.cholesky(S)
        except np.linalg.LinAlgError:
            raise NumericalError("innovation covariance is singular") from None
        nu = z[:, None, :] - zhat  # (B, r, m)
        xn = x + np.einsum("brij,brj->bri", K, nu)
        I_KH = np.eye(d) - K @ Hx
        Pn = _sym(I_KH @ P @ _T(I_KH) + K @ Rb @ _T(K))
        # Mode likelihoods N(nu; 0, S) and the mode-probability update, in the log domain.
        y = np.linalg.solve(L, nu[..., None])[..., 0]
        logdet = 2.0 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(-1)
        ll = -0.5 * (np.einsum("brm,brm->br", y, y) + logdet + m * _LOG_2PI)  # (B, r)
        a = _log(state.mu) + ll
        a = np.where(np.isnan(a), -np.inf, a)
        loglik = _logsumexp(a, axis=1)  # (B,)
        informative = np.isfinite(loglik)  # else no mode explains z at all: keep the prior probabilities
        mu = np.exp(a - np.where(informative, loglik, 0.0)[:, None])
        mu = np.where(informative[:, None], mu, state.mu)
        mu = mu / mu.sum(axis=1, keepdims=True)
        if miss.any():
            xn = np.where(miss[:, None, None], x, xn)
            Pn = np.where(miss[:, None, None, None], P, Pn)
            mu = np.where(miss[:, None], state.mu, mu)
            loglik = np.where(miss, 0.0, loglik)
        new = IMMState(xn, Pn, mu, loglik, state.k)
        return InteractingMultipleModel.estimate(params, new), new

    @staticmethod
    def step(params: IMMParams, state: IMMState, z, rng=None, R=None) -> tuple[Estimate, IMMState]:
        """Predict, then update: one full IMM cycle.

        Parameters
        ----------
        params : IMMParams
            Models, measurement, ``Pi`` and ``mu0``.
        state : IMMState
            State after the previous update (or :meth:`init`).
        z : ndarray, shape (B, m)
            Measurement; NaN rows are missing (predict only).
        rng : object, optional
            Ignored.
        R : ndarray, shape (m, m) or (B, m, m), optional
            Noise covariance for this step.

        Returns
        -------
        Estimate
            Combined posterior, mean (B, d), cov (B, d, d).
        IMMState
            Posterior state.
        """
        P = InteractingMultipleModel
        return P.update(params, P.predict(params, state, rng), z, rng, R)

    @staticmethod
    def estimate(params, state: IMMState) -> Estimate:
        """Combined estimate: the moment-matched Gaussian mixture (step 7).

        Parameters
        ----------
        params : IMMParams
            Unused.
        state : IMMState
            Per-mode means, covariances and mode probabilities.

        Returns
        -------
        Estimate
            ``mean = sum_j mu_j x_j`` (B, d) and
            ``cov = sum_j mu_j [P_j + (x_j - mean)(x_j - mean)^T]`` (B, d, d).
        """
        mean, cov = _combine(state.mu, state.means, state.covs)
        return Estimate(mean, cov)
