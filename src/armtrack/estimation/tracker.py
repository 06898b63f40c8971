"""A thin stateful shell around a pure estimator family, for interactive use."""

from __future__ import annotations

import numpy as np

from .base import Estimate
from .registry import get_estimator

__all__ = ["Tracker"]


class Tracker:
    """Stateful shell around a pure estimator, for interactive use.

    Parameters
    ----------
    estimator : Estimator or str
        A family class or a registry name (``"sir"``, ``"kf"``, ...).
    params : dataclass
        The family's params.
    mean : array_like, shape (d,) or (B, d)
        Prior mean at time 0.
    cov : array_like, shape (d, d) or (B, d, d)
        Prior covariance.
    seed : int, optional
        Seed for :meth:`reset`.

    Examples
    --------
    >>> from armtrack.estimation import Tracker, PFParams, constant_velocity, position_measurement
    >>> import numpy as np
    >>> p = PFParams(constant_velocity(1 / 30, 1.0), position_measurement(0.002), n_particles=100)
    >>> tr = Tracker("sir", p, np.zeros(6), np.eye(6) * 1e-4, seed=1)
    >>> tr.step(np.zeros(3)).mean.shape
    (1, 6)
    """

    def __init__(self, estimator, params, mean, cov, seed: int | None = None):
        if isinstance(estimator, str):
            estimator = get_estimator(estimator)
        self.estimator = estimator
        self.params = params
        self._mean = mean
        self._cov = cov
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """Restart from the prior with a fresh generator seeded by ``seed``."""
        self.rng = np.random.default_rng(seed)
        self.state = self.estimator.init(self.params, self.rng, self._mean, self._cov)

    def step(self, z: np.ndarray, R: np.ndarray | None = None) -> Estimate:
        """Predict one step and update with ``z`` (B, m) (NaN rows: predict only)."""
        est, self.state = self.estimator.step(self.params, self.state, z, self.rng, R)
        return est
