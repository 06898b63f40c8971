"""Kalman-family baselines, batched over B: KF, EKF and UKF.

Same pure interface as the particle filters (``init``, ``predict``,
``update``, ``step``, ``estimate``), so a scenario can swap them by registry
name; the ``rng`` argument is accepted and ignored.  Covariance updates use
the Joseph form (KF, EKF) or an explicit symmetrization (UKF).  NaN rows of
``z`` are missing measurements: those episodes only predict.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError, NumericalError
from .base import Estimate, broadcast_prior, missing_rows
from .motion import LinearMotion
from .particle import psd_sqrt

__all__ = [
    "KalmanParams",
    "UKFParams",
    "GaussianState",
    "KalmanFilter",
    "ExtendedKalmanFilter",
    "UnscentedKalmanFilter",
    "merwe_weights",
    "linear_measurement_problem",
]


def _T(a: np.ndarray) -> np.ndarray:
    return np.swapaxes(a, -1, -2)


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + _T(a))


def _check_gaussian(motion, measurement, need=("h", "jacobian", "covariance")):
    if not (hasattr(motion, "propagate") and hasattr(motion, "Q") and hasattr(motion, "dim")):
        raise InputError("Kalman filters need a motion model with dim, propagate(x), jacobian(x) and Q")
    missing = [n for n in need if not hasattr(measurement, n)]
    if missing:
        raise InputError(
            f"this measurement model lacks {', '.join(missing)}; Kalman-family filters need a "
            "Gaussian measurement model (use a particle filter for a likelihood-only model)"
        )
    dx = getattr(measurement, "dim_x", None)
    if dx is not None and dx != motion.dim:
        raise InputError(f"measurement acts on a {dx}-D state but the motion model is {motion.dim}-D")


@dataclass(frozen=True, eq=False)
class KalmanParams:
    """Parameters of the KF and EKF.

    Parameters
    ----------
    motion : LinearMotion
        Transition (``propagate``, ``jacobian``, ``Q``).
    measurement : GaussianMeasurement
        Measurement (``h``, ``jacobian``, ``covariance``).
    """

    motion: LinearMotion
    measurement: object

    def __post_init__(self):
        _check_gaussian(self.motion, self.measurement)


@dataclass(frozen=True, eq=False)
class UKFParams:
    """Parameters of the UKF (scaled sigma points of van der Merwe).

    Parameters
    ----------
    motion, measurement
        As :class:`KalmanParams`.
    alpha, beta, kappa : float
        Sigma-point spread, prior-knowledge and secondary scaling.  The
        defaults (1, 2, 0) give the symmetric 2d-point set with a zero-weight
        centre, which is well conditioned.
    """

    motion: LinearMotion
    measurement: object
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0

    def __post_init__(self):
        _check_gaussian(self.motion, self.measurement, need=("h", "covariance"))
        d = self.motion.dim
        if not (self.alpha > 0 and np.isfinite(self.alpha)):
            raise InputError(f"alpha must be > 0, got {self.alpha!r}")
        if self.alpha**2 * (d + self.kappa) <= 0:
            raise InputError("alpha^2 (d + kappa) must be positive")


@dataclass(frozen=True, eq=False)
class GaussianState:
    """Run state of a Kalman-family filter.

    Attributes
    ----------
    mean : ndarray, shape (B, d)
    cov : ndarray, shape (B, d, d)
    k : int
        Steps taken.
    """

    mean: np.ndarray
    cov: np.ndarray
    k: int = 0


def _init(params, rng, mean, cov, batch=None) -> GaussianState:
    m, P = broadcast_prior(mean, cov, batch, params.motion.dim)
    return GaussianState(m, P, 0)


def _gain_update(m, P, zhat, Hx, Rb, z, miss, joseph: bool):
    """Shared linearized update.  Hx is the (B, m, d) measurement Jacobian."""
    HP = Hx @ P  # (B, m, d)
    S = _sym(HP @ _T(Hx) + Rb)
    try:
        K = _T(np.linalg.solve(S, HP))  # (B, d, m)
    except np.linalg.LinAlgError:
        raise NumericalError("innovation covariance is singular") from None
    nu = z - zhat
    m_new = m + np.einsum("bij,bj->bi", K, nu)
    if joseph:
        I_KH = np.eye(P.shape[-1]) - K @ Hx
        P_new = I_KH @ P @ _T(I_KH) + K @ Rb @ _T(K)
    else:
        P_new = P - K @ S @ _T(K)
    P_new = _sym(P_new)
    m_new = np.where(miss[:, None], m, m_new)
    P_new = np.where(miss[:, None, None], P, P_new)
    return m_new, P_new


class KalmanFilter:
    """Linear Kalman filter (F, Q from the motion model; H, R from the sensor).

    It needs a *linear* measurement ``z = H x + v`` (a model with an ``H``
    matrix, e.g. :class:`~armtrack.estimation.GaussianMeasurement`); for a
    nonlinear one (stereo pixels) use the EKF or the UKF.
    """

    name = "kf"
    Params = KalmanParams
    #: The measurement model must be linear (have ``H``): see :func:`linear_measurement_problem`.
    needs_linear_measurement = True

    @staticmethod
    def init(params: KalmanParams, rng, mean, cov, batch: int | None = None) -> GaussianState:
        """Prior at time 0: mean (d,) or (B, d), cov (d, d) or (B, d, d)."""
        return _init(params, rng, mean, cov, batch)

    @staticmethod
    def predict(params: KalmanParams, state: GaussianState, rng=None) -> GaussianState:
        """``m <- F m``, ``P <- F P F^T + Q``."""
        F = params.motion.F
        m = state.mean @ F.T
        P = _sym(F @ state.cov @ F.T + params.motion.Q)
        return GaussianState(m, P, state.k + 1)

    @staticmethod
    def update(params: KalmanParams, state: GaussianState, z, rng=None, R=None) -> tuple[Estimate, GaussianState]:
        """Joseph-form update with ``z`` (B, m); NaN rows are skipped."""
        meas = params.measurement
        B = state.mean.shape[0]
        z, miss = missing_rows(z, B, meas.dim_z)
        if miss.all():
            return Estimate(state.mean, state.cov), state
        H = np.broadcast_to(meas.H, (B,) + meas.H.shape)
        zhat = state.mean @ meas.H.T
        m, P = _gain_update(state.mean, state.cov, zhat, H, meas.covariance(B, R), z, miss, True)
        new = GaussianState(m, P, state.k)
        return Estimate(m, P), new

    @staticmethod
    def step(params: KalmanParams, state: GaussianState, z, rng=None, R=None) -> tuple[Estimate, GaussianState]:
        """Predict, then update."""
        return KalmanFilter.update(params, KalmanFilter.predict(params, state, rng), z, rng, R)

    @staticmethod
    def estimate(params, state: GaussianState) -> Estimate:
        return Estimate(state.mean, state.cov)


def linear_measurement_problem(family, measurement) -> str | None:
    """Why ``family`` cannot use ``measurement`` (None if it can).

    A family with ``needs_linear_measurement`` (the linear KF) needs a model
    with an ``H`` matrix; the others take any model their params accept.
    """
    if not getattr(family, "needs_linear_measurement", False) or hasattr(measurement, "H"):
        return None
    return (f"the linear Kalman filter '{getattr(family, 'name', family)}' needs a linear measurement z = H x + v, "
            f"and {type(measurement).__name__} is not linear in the state; use 'ekf' (linearized) or "
            "'ukf' (unscented) instead")


class ExtendedKalmanFilter:
    """Extended Kalman filter: linearizes ``propagate`` and ``h`` at the mean."""

    name = "ekf"
    Params = KalmanParams
    init = staticmethod(KalmanFilter.init)
    estimate = staticmethod(KalmanFilter.estimate)

    @staticmethod
    def predict(params: KalmanParams, state: GaussianState, rng=None) -> GaussianState:
        """``m <- f(m)``, ``P <- J P J^T + Q`` with ``J = df/dx(m)``."""
        J = params.motion.jacobian(state.mean)
        m = params.motion.propagate(state.mean)
        P = _sym(J @ state.cov @ _T(J) + params.motion.Q)
        return GaussianState(m, P, state.k + 1)

    @staticmethod
    def update(params: KalmanParams, state: GaussianState, z, rng=None, R=None) -> tuple[Estimate, GaussianState]:
        """Joseph-form update linearized at the predicted mean."""
        meas = params.measurement
        B = state.mean.shape[0]
        z, miss = missing_rows(z, B, meas.dim_z)
        if miss.all():
            return Estimate(state.mean, state.cov), state
        Hx = meas.jacobian(state.mean)
        zhat = meas.h(state.mean)
        m, P = _gain_update(state.mean, state.cov, zhat, Hx, meas.covariance(B, R), z, miss, True)
        return Estimate(m, P), GaussianState(m, P, state.k)

    @staticmethod
    def step(params, state, z, rng=None, R=None):
        """Predict, then update."""
        return ExtendedKalmanFilter.update(params, ExtendedKalmanFilter.predict(params, state, rng), z, rng, R)


def merwe_weights(d: int, alpha: float, beta: float, kappa: float):
    """Scaled sigma-point weights.

    Returns
    -------
    lam : float
    Wm : ndarray, shape (2d + 1,)
    Wc : ndarray, shape (2d + 1,)
    """
    lam = alpha**2 * (d + kappa) - d
    Wm = np.full(2 * d + 1, 1.0 / (2.0 * (d + lam)))
    Wc = Wm.copy()
    Wm[0] = lam / (d + lam)
    Wc[0] = Wm[0] + (1.0 - alpha**2 + beta)
    return lam, Wm, Wc


def _sigma_points(m, P, lam):
    d = m.shape[-1]
    try:
        A = np.linalg.cholesky(_sym(P) * (d + lam))
    except np.linalg.LinAlgError:
        A = psd_sqrt(P * (d + lam))
    cols = _T(A)  # rows are the columns of A: (B, d, d)
    return np.concatenate([m[:, None, :], m[:, None, :] + cols, m[:, None, :] - cols], axis=1)


class UnscentedKalmanFilter:
    """Unscented Kalman filter with scaled sigma points (2d + 1 per episode)."""

    name = "ukf"
    Params = UKFParams
    init = staticmethod(KalmanFilter.init)
    estimate = staticmethod(KalmanFilter.estimate)

    @staticmethod
    def predict(params: UKFParams, state: GaussianState, rng=None) -> GaussianState:
        """Unscented transform of the sigma points through ``propagate``."""
        d = params.motion.dim
        lam, Wm, Wc = merwe_weights(d, params.alpha, params.beta, params.kappa)
        X = _sigma_points(state.mean, state.cov, lam)
        Y = params.motion.propagate(X)
        m = np.einsum("s,bsd->bd", Wm, Y)
        dY = Y - m[:, None, :]
        P = _sym(np.swapaxes(dY * Wc[None, :, None], 1, 2) @ dY + params.motion.Q)
        return GaussianState(m, P, state.k + 1)

    @staticmethod
    def update(params: UKFParams, state: GaussianState, z, rng=None, R=None) -> tuple[Estimate, GaussianState]:
        """Unscented measurement update; covariance symmetrized."""
        meas = params.measurement
        B, d = state.mean.shape
        z, miss = missing_rows(z, B, meas.dim_z)
        if miss.all():
            return Estimate(state.mean, state.cov), state
        lam, Wm, Wc = merwe_weights(d, params.alpha, params.beta, params.kappa)
        X = _sigma_points(state.mean, state.cov, lam)
        Z = meas.h(X)  # (B, 2d+1, m)
        zhat = np.einsum("s,bsm->bm", Wm, Z)
        dZ = Z - zhat[:, None, :]
        dX = X - state.mean[:, None, :]
        S = _sym(np.swapaxes(dZ * Wc[None, :, None], 1, 2) @ dZ + meas.covariance(B, R))
        Pxz = np.swapaxes(dX * Wc[None, :, None], 1, 2) @ dZ  # (B, d, m)
        try:
            K = _T(np.linalg.solve(S, _T(Pxz)))
        except np.linalg.LinAlgError:
            raise NumericalError("innovation covariance is singular") from None
        m = state.mean + np.einsum("bij,bj->bi", K, z - zhat)
        P = _sym(state.cov - K @ S @ _T(K))
        m = np.where(miss[:, None], state.mean, m)
        P = np.where(miss[:, None, None], state.cov, P)
        return Estimate(m, P), GaussianState(m, P, state.k)

    @staticmethod
    def step(params, state, z, rng=None, R=None):
        """Predict, then update."""
        return UnscentedKalmanFilter.update(params, UnscentedKalmanFilter.predict(params, state, rng), z, rng, R)
