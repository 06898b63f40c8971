"""Discrete-time motion models for a point target in 3-D.

Every model here is linear-Gaussian, ``x_{k+1} = F x_k + w_k`` with
``w_k ~ N(0, Q)``, and is returned as a :class:`LinearMotion` holding ``F`` and
``Q`` for one step ``dt``.  State layouts are blocked by derivative order,
position first:

* constant velocity (CV), d = 6: ``[x, y, z, vx, vy, vz]``
* constant acceleration (CA), d = 9: ``[x, y, z, vx, vy, vz, ax, ay, az]``
* Singer, d = 9: same layout as CA, with an exponentially correlated
  acceleration (time constant ``tau``).

``Q`` is the exact discretisation of continuous white noise driving the highest
derivative (spectral density ``q``, units m^2 s^-(2k-1) for derivative order k),
computed in closed form for CV and CA and by Van Loan's method for Singer.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..errors import InputError
from .base import draw_normal

__all__ = [
    "LinearMotion",
    "constant_velocity",
    "constant_acceleration",
    "singer",
    "van_loan",
    "sample_process_noise",
    "MOTION_MODELS",
    "motion_model",
]


def _psd_sqrt(Q: np.ndarray) -> np.ndarray:
    """A matrix ``L`` with ``L @ L.T == Q`` for a symmetric PSD ``Q`` (d, d).

    Cholesky where possible; eigen-decomposition otherwise, so that singular
    process noise (e.g. zero noise on some axis) still works.
    """
    Q = 0.5 * (Q + Q.T)
    try:
        return np.linalg.cholesky(Q)
    except np.linalg.LinAlgError:
        from armtrack._linalg import psd_sqrt   # unique symmetric root (no eigenvector-sign choice)
        return psd_sqrt(Q)


@dataclass(frozen=True, eq=False)
class LinearMotion:
    """A linear-Gaussian transition ``x' = F x + w``, ``w ~ N(0, Q)``.

    Parameters
    ----------
    F : ndarray, shape (d, d)
        State transition matrix for one step.
    Q : ndarray, shape (d, d)
        Process-noise covariance for one step (symmetric PSD).
    dt : float
        Step length in seconds (informational).
    name : str
        Model family name.
    """

    F: np.ndarray
    Q: np.ndarray
    dt: float = 0.0
    name: str = "linear"
    Q_sqrt: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        F = np.asarray(self.F, dtype=float)
        Q = np.asarray(self.Q, dtype=float)
        if F.ndim != 2 or F.shape[0] != F.shape[1]:
            raise InputError(f"motion model F must be square (d, d), got shape {F.shape}")
        if Q.shape != F.shape:
            raise InputError(f"motion model Q must have shape {F.shape}, got {Q.shape}")
        if not (np.all(np.isfinite(F)) and np.all(np.isfinite(Q))):
            raise InputError("motion model F and Q must be finite")
        if np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) < -1e-12 * max(1.0, np.abs(Q).max()):
            raise InputError("motion model Q must be positive semi-definite")
        F.setflags(write=False)
        Q = 0.5 * (Q + Q.T)
        Q.setflags(write=False)
        L = _psd_sqrt(Q)
        L.setflags(write=False)
        object.__setattr__(self, "F", F)
        object.__setattr__(self, "Q", Q)
        object.__setattr__(self, "Q_sqrt", L)

    @property
    def dim(self) -> int:
        """State dimension d."""
        return self.F.shape[0]

    def propagate(self, x: np.ndarray) -> np.ndarray:
        """Noise-free transition ``F x``.

        Parameters
        ----------
        x : ndarray, shape (..., d)

        Returns
        -------
        ndarray, shape (..., d)
        """
        x = np.asarray(x, dtype=float)
        shp = x.shape
        # One 2-D matmul is several times faster than a batched (B, N, d) one.
        return (x.reshape(-1, shp[-1]) @ self.F.T).reshape(shp)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Jacobian of :meth:`propagate`, ``F`` broadcast to ``x.shape[:-1] + (d, d)``."""
        x = np.asarray(x)
        return np.broadcast_to(self.F, x.shape[:-1] + self.F.shape)

    def sample(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Draw ``x' ~ N(F x, Q)`` for every row of ``x``.

        Parameters
        ----------
        x : ndarray, shape (..., d)
        rng : numpy.random.Generator

        Returns
        -------
        ndarray, shape (..., d)
        """
        return self.propagate(x) + sample_process_noise(self, rng, np.shape(x)[:-1])


def sample_process_noise(model: LinearMotion, rng: np.random.Generator, shape) -> np.ndarray:
    """Draw process noise ``w ~ N(0, Q)``, batched.

    The standard normals are drawn as one C-ordered block of shape
    ``shape + (d,)``, so the stream is reproducible and matches the fused
    Numba kernel draw for draw.

    Parameters
    ----------
    model : LinearMotion
    rng : numpy.random.Generator or sequence of B Generators
    shape : tuple of int
        Leading shape, e.g. ``(B, N)``.

    Returns
    -------
    ndarray, shape ``shape + (d,)``
    """
    shape = tuple(shape)
    d = model.dim
    e = draw_normal(rng, shape + (d,))
    return (e.reshape(-1, d) @ model.Q_sqrt.T).reshape(shape + (d,))


def _check_pos(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"{name} must be a positive finite number, got {value!r}")
    return value


def _check_nonneg(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value < 0:
        raise InputError(f"{name} must be a non-negative finite number, got {value!r}")
    return value


def _blocked(F1: np.ndarray, Q1: np.ndarray, ndim: int) -> tuple[np.ndarray, np.ndarray]:
    """Lift per-axis (order x order) matrices to the derivative-blocked layout."""
    eye = np.eye(ndim)
    return np.kron(F1, eye), np.kron(Q1, eye)


def constant_velocity(dt: float, q: float, ndim: int = 3) -> LinearMotion:
    """Constant-velocity (white-noise acceleration) model.

    Parameters
    ----------
    dt : float
        Step in s.
    q : float
        Spectral density of the acceleration white noise, m^2 s^-3.
    ndim : int
        Spatial dimension (3 for a point in space).

    Returns
    -------
    LinearMotion
        ``F`` and ``Q`` of shape (2 ndim, 2 ndim), layout ``[p, v]``.
    """
    dt = _check_pos("dt", dt)
    q = _check_nonneg("q", q)
    F1 = np.array([[1.0, dt], [0.0, 1.0]])
    Q1 = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    F, Q = _blocked(F1, Q1, ndim)
    return LinearMotion(F, Q, dt, "cv")


def constant_acceleration(dt: float, q: float, ndim: int = 3) -> LinearMotion:
    """Constant-acceleration (white-noise jerk) model.

    Parameters
    ----------
    dt : float
        Step in s.
    q : float
        Spectral density of the jerk white noise, m^2 s^-5.
    ndim : int
        Spatial dimension.

    Returns
    -------
    LinearMotion
        ``F`` and ``Q`` of shape (3 ndim, 3 ndim), layout ``[p, v, a]``.
    """
    dt = _check_pos("dt", dt)
    q = _check_nonneg("q", q)
    F1 = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q1 = q * np.array(
        [
            [dt**5 / 20, dt**4 / 8, dt**3 / 6],
            [dt**4 / 8, dt**3 / 3, dt**2 / 2],
            [dt**3 / 6, dt**2 / 2, dt],
        ]
    )
    F, Q = _blocked(F1, Q1, ndim)
    return LinearMotion(F, Q, dt, "ca")


def van_loan(A: np.ndarray, G: np.ndarray, Qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of ``dx = A x dt + G dW``, ``E[dW dW^T] = Qc dt``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    G : ndarray, shape (n, m)
    Qc : ndarray, shape (m, m)
    dt : float

    Returns
    -------
    F : ndarray, shape (n, n)
        ``expm(A dt)``.
    Q : ndarray, shape (n, n)
        ``int_0^dt expm(A s) G Qc G^T expm(A s)^T ds``.
    """
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = G @ Qc @ G.T
    M[n:, n:] = A.T
    E = scipy.linalg.expm(M * dt)
    F = E[n:, n:].T
    Q = F @ E[:n, n:]
    return F, 0.5 * (Q + Q.T)


def singer(dt: float, tau: float, sigma_a: float, ndim: int = 3) -> LinearMotion:
    """Singer manoeuvre model: acceleration is a first-order Gauss-Markov process.

    ``da = -a / tau dt + sqrt(2 sigma_a^2 / tau) dW`` per axis, so the
    stationary acceleration standard deviation is ``sigma_a``.

    Parameters
    ----------
    dt : float
        Step in s.
    tau : float
        Manoeuvre time constant in s.
    sigma_a : float
        Stationary acceleration standard deviation, m s^-2.
    ndim : int
        Spatial dimension.

    Returns
    -------
    LinearMotion
        ``F`` and ``Q`` of shape (3 ndim, 3 ndim), layout ``[p, v, a]``.
    """
    dt = _check_pos("dt", dt)
    tau = _check_pos("tau", tau)
    sigma_a = _check_nonneg("sigma_a", sigma_a)
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tau]])
    G = np.array([[0.0], [0.0], [1.0]])
    Qc = np.array([[2.0 * sigma_a**2 / tau]])
    F1, Q1 = van_loan(A, G, Qc, dt)
    F, Q = _blocked(F1, Q1, ndim)
    return LinearMotion(F, Q, dt, "singer")


MOTION_MODELS = {
    "cv": constant_velocity,
    "ca": constant_acceleration,
    "singer": singer,
}


def motion_model(name: str, **kwargs) -> LinearMotion:
    """Build a motion model by registry name (``"cv"``, ``"ca"``, ``"singer"``)."""
    try:
        fn = MOTION_MODELS[name]
    except KeyError:
        raise InputError(
            f"unknown motion model {name!r}; valid names: {', '.join(sorted(MOTION_MODELS))}"
        ) from None
    return fn(**kwargs)
