"""The two bound rows of a tracking table: the true motion model and its Kalman filter.

Seed 000's table sets every tracker against two bounds run through the same
pipeline (prediction, IK, servo, plant):

* the **oracle** is fed the true target state at each frame's capture time,
  with the same latency: no estimation error, so its closed-loop error is
  what prediction, IK and control alone cost (:mod:`tracking_vision`
  handles it as ``estimator = "oracle"``);
* the **true-model Kalman filter** (``estimator = "true_kf"``) filters the
  triangulated points with the target's true, linear motion model: the best
  linear estimator for that target.

A deterministic target with a linear motion model is an affine
time-invariant system ``ẋ = A x + b`` for ``x = [p, v]``;
:func:`true_motion` gives ``(A, b)`` and :func:`affine_transition` its exact
discretisation.  Shapes: episodes B.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from armtrack.errors import InputError

__all__ = ["true_motion", "affine_transition", "TrueModelKF"]


def true_motion(target):
    """``(A (6, 6), b (6,))`` of ``d/dt [p, v] = A [p, v] + b`` for a deterministic target.

    :class:`~armtrack.trajectory.targets.CosineTarget`,
    ``p(t) = o + v t e1 + A_c cos(ω t + φ) e2``, is exactly linear: its
    acceleration ``p̈ = −ω² e2 e2ᵀ (p − o)`` (the ``e1`` sweep and the normal
    component are constant-velocity).  Other targets raise InputError.
    """
    from armtrack.trajectory.targets import CosineTarget
    if not isinstance(target, CosineTarget):
        raise InputError(f"no true linear motion model is known for {type(target).__name__} "
                         "(the true-model Kalman row needs the cosine target)", path="target")
    prm, B = target._params()
    if B is not None:
        raise InputError("the true-model row needs an unbatched cosine target", path="target")
    e2 = np.asarray(prm["e2"], float).reshape(3)
    o = np.asarray(prm["origin"], float).reshape(3)
    w = float(np.asarray(prm["omega"], float).reshape(()))
    P2 = np.outer(e2, e2) / float(e2 @ e2)
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    A[3:, :3] = -w * w * P2
    b = np.zeros(6)
    b[3:] = w * w * P2 @ o
    return A, b


def affine_transition(A, b, tau):
    """Exact ``x(t + τ) = Φ x(t) + β`` of ``ẋ = A x + b``: ``(Φ (d, d), β (d,))``."""
    d = A.shape[0]
    M = np.zeros((d + 1, d + 1))
    M[:d, :d] = A
    M[:d, d] = b
    E = scipy.linalg.expm(M * float(tau))
    return E[:d, :d], E[:d, d]


class TrueModelKF:
    """Batched linear Kalman filter on triangulated points with a known affine model.

    State ``[p, v]`` (B, 6); measurement ``z = p + n``, ``n ~ N(0, R_k)``
    with ``R_k`` the first-order triangulation covariance of the frame.  The
    true model is deterministic, so the process noise is a small floor
    ``q_floor`` (m² s⁻³ on the velocity) that keeps ``P`` positive definite.
    """

    def __init__(self, A, b, dt, q_floor: float = 1e-8):
        self.A, self.b = np.asarray(A, float), np.asarray(b, float)
        self.Phi, self.beta = affine_transition(self.A, self.b, dt)
        Q = np.zeros((6, 6))
        Q[3:, 3:] = q_floor * dt * np.eye(3)
        self.Q = Q
        self.m = None
        self.P = None

    def init_rows(self, B, rows, m0, P0):
        """Start rows ``rows`` at mean ``m0`` (b, 6), covariance ``P0`` (b, 6, 6)."""
        if self.m is None:
            self.m = np.zeros((B, 6))
            self.P = np.tile(np.eye(6), (B, 1, 1))
        self.m[rows] = m0
        self.P[rows] = P0

    def predict(self):
        self.m = self.m @ self.Phi.T + self.beta
        self.P = self.Phi @ self.P @ self.Phi.T + self.Q

    def update(self, rows, z, R):
        """Joseph-form update of rows ``rows`` with points ``z`` (b, 3), covariances ``R`` (b, 3, 3)."""
        P = self.P[rows]
        S = P[:, :3, :3] + R
        K = np.linalg.solve(S, P[:, :3, :]).transpose(0, 2, 1)          # (b, 6, 3) = P Hᵀ S⁻¹
        inn = z - self.m[rows, :3]
        self.m[rows] = self.m[rows] + np.einsum("bij,bj->bi", K, inn)
        IKH = np.tile(np.eye(6), (rows.size, 1, 1))
        IKH[:, :, :3] -= K
        Pn = IKH @ P @ IKH.transpose(0, 2, 1) + K @ R @ K.transpose(0, 2, 1)
        self.P[rows] = 0.5 * (Pn + Pn.transpose(0, 2, 1))

    def pva(self, m=None):
        """``[p, v, a]`` (B, 9) of states ``m`` (default: the filter's): ``a = (A m + b)_v``."""
        m = self.m if m is None else m
        return np.concatenate([m, m @ self.A[3:].T + self.b[3:]], axis=-1)

    def propagate(self, tau):
        """The filter's states propagated by ``τ`` s (noise-free): (B, 6)."""
        Phi, beta = affine_transition(self.A, self.b, tau)
        return self.m @ Phi.T + beta
