"""Small numerical helpers shared by several layers (no armtrack imports)."""

from __future__ import annotations

import numpy as np

__all__ = ["psd_sqrt"]


def psd_sqrt(S: np.ndarray) -> np.ndarray:
    """Batched symmetric square root ``A = V sqrt(L) V^T`` (``A A^T = S``) of symmetric PSD matrices.

    Eigen-decomposition based, so rank-deficient covariances (a collapsed
    particle cloud, zero noise on an axis) are fine.  The *symmetric* root is
    returned on purpose: it is unique and continuous in ``S``.  ``V sqrt(L)``
    alone also satisfies ``A A^T = S``, but the sign of each eigenvector (and
    the basis of a near-repeated eigenvalue) is a knife-edge choice of
    LAPACK; a last-bit change of ``S`` (another CPU, another batch size) then
    flips the direction in which a standard-normal draw is mapped, and sample
    paths part although their distribution is the same.

    Parameters
    ----------
    S : ndarray, shape (..., d, d)

    Returns
    -------
    ndarray, shape (..., d, d)
    """
    S = np.asarray(S, float)
    S = 0.5 * (S + np.swapaxes(S, -1, -2))
    lam, V = np.linalg.eigh(S)
    return (V * np.sqrt(np.clip(lam, 0.0, None))[..., None, :]) @ np.swapaxes(V, -1, -2)
