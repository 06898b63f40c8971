"""A learnt non-parametric torque residual: Gaussian RBF network with ridge regression.

What a rigid-body model identified on a few motions gets wrong is a smooth
function of the state; :func:`fit_rbf_ridge` learns it from samples
``(x_i, r_i)`` (e.g. ``x = (q, qd, qdd)``, ``r`` the measured torque minus
the identified model's) as

    r^(x) = sum_h w_h exp(-|z(x) - c_h|^2 / b^2),        z(x) = (x - mean) / std

* inputs standardised per dimension on the training data (a dimension that
  does not vary there is dropped: nothing can be learnt along it);
* ``H`` centres ``c_h`` by k-means (k-means++ start, seeded) on the
  standardised training inputs; the width ``b`` is a factor times the median
  distance between neighbouring centres;
* weights by ridge regression, ``(Phi^T Phi + lam N I) W = Phi^T R``, with
  ``lam`` per sample so it does not scale with the amount of data;
* no constant term: far from the training data every feature vanishes and
  the prediction returns to zero, i.e. to the parametric model.  That is the
  behaviour wanted when the model is used on a motion it has not seen.

With ``groups`` (e.g. which training motion a sample comes from) the width
factor and ``lam`` are chosen by leave-one-group-out cross-validation, so the
choice rewards transfer to an unseen motion rather than interpolation along a
seen one; the candidate "no network" (the zero function) is always included,
and wins unless a network transfers better than it by more than one standard
error of the cross-validation score (the one-standard-error rule).

This is the posterior mean of a Gaussian process with a squared-exponential
kernel in the subset-of-regressors approximation (inducing points = the
centres, noise-to-prior variance ratio = ``lam N``): the same predictor,
computed in O(N H^2).

Pure NumPy / SciPy.  The features equal
:func:`armtrack.control.rbf.gaussian_features`, computed through
``|z|^2 + |c|^2 - 2 z.c`` so that no (N, H, d) array is formed.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from armtrack.errors import InputError

__all__ = ["RBFRidge", "fit_rbf_ridge"]


@dataclass(frozen=True, eq=False)
class RBFRidge:
    """A fitted Gaussian RBF network (see the module docstring).

    Attributes
    ----------
    mean, std : (d,) input standardisation (``std = inf`` for a dropped dimension)
    centres : (H, d) in standardised coordinates
    width : float
        ``b`` of ``exp(-|z - c|^2 / b^2)``.
    weights : (H, m)
        Output weights (all zero for the zero network).
    lam : float
        Ridge parameter per sample (inf for the zero network).
    cv : dict
        Cross-validation record: candidates and scores (empty without groups).
    """

    mean: np.ndarray
    std: np.ndarray
    centres: np.ndarray
    width: float
    weights: np.ndarray
    lam: float
    cv: dict = field(default_factory=dict)

    @property
    def is_zero(self) -> bool:
        return not np.any(self.weights)

    def features(self, X) -> np.ndarray:
        """(N, H) Gaussian features of inputs (N, d)."""
        Z = (np.asarray(X, float) - self.mean) / self.std
        return gaussian_features(Z, self.centres, self.width)

    def predict(self, X) -> np.ndarray:
        """(N, m) predicted residual at inputs (N, d)."""
        X = np.asarray(X, float)
        if X.ndim != 2 or X.shape[1] != self.mean.size:
            raise InputError(f"expected inputs of shape (N, {self.mean.size}), got {X.shape}", path="X")
        if self.is_zero:
            return np.zeros((X.shape[0], self.weights.shape[1]))
        out = np.empty((X.shape[0], self.weights.shape[1]))
        for i in range(0, X.shape[0], 4096):                       # bounded (chunk, H) feature blocks
            out[i:i + 4096] = self.features(X[i:i + 4096]) @ self.weights
        return out


def gaussian_features(Z, C, width) -> np.ndarray:
    """``exp(-|z_i - c_h|^2 / width^2)``: (N, H) for Z (N, d), C (H, d)."""
    d2 = np.sum(Z * Z, axis=1)[:, None] + np.sum(C * C, axis=1)[None, :] - 2.0 * (Z @ C.T)
    return np.exp(-np.maximum(d2, 0.0) / (width * width))


def _kmeanspp(Z, H, rng):
    """k-means++ seeding (Arthur & Vassilvitskii 2007) with running nearest-centre distances: (H, d)."""
    N = Z.shape[0]
    idx = [int(rng.integers(N))]
    d2 = np.sum((Z - Z[idx[0]]) ** 2, axis=1)
    for _ in range(1, H):
        tot = d2.sum()
        i = int(rng.choice(N, p=d2 / tot)) if tot > 0 else int(rng.integers(N))
        idx.append(i)
        d2 = np.minimum(d2, np.sum((Z - Z[i]) ** 2, axis=1))
    return Z[idx].copy()


def _ridge(Phi, R, lam):
    H = Phi.shape[1]
    A = Phi.T @ Phi + lam * Phi.shape[0] * np.eye(H)
    return np.linalg.solve(A, Phi.T @ R)


def fit_rbf_ridge(X, R, *, n_centres: int = 200, width_factors=(0.5, 1.0, 2.0),
                  lambdas=(1e-4, 1e-3, 1e-2, 1e-1, 1.0), groups=None,
                  rng: np.random.Generator | None = None, min_std: float = 1e-9) -> RBFRidge:
    """Fit a Gaussian RBF network to residuals ``R`` at inputs ``X``.

    Parameters
    ----------
    X : (N, d) inputs; R : (N, m) targets
    n_centres : int
        ``H`` (at most N).
    width_factors, lambdas : sequences
        Candidates: width = factor x the median nearest-centre distance;
        ridge parameter per sample.  Without ``groups`` the first of each
        is used.
    groups : (N,) labels, optional
        Leave-one-group-out cross-validation over the candidates and the
        zero network; the score is the mean over left-out groups of the
        squared error divided by the group's mean squared target (per
        output, then averaged), so every group and output counts equally.
        The zero network is kept unless the best network's score is lower
        by more than its standard error over the groups.
    rng : numpy Generator
        Seeds the k-means++ start (default ``default_rng(0)``).

    Returns
    -------
    RBFRidge
    """
    from scipy.cluster.vq import kmeans2
    X = np.asarray(X, float)
    R = np.asarray(R, float)
    if R.ndim == 1:
        R = R[:, None]
    if X.ndim != 2 or R.ndim != 2 or X.shape[0] != R.shape[0] or X.shape[0] < 2:
        raise InputError(f"expected X (N, d) and R (N, m) with N >= 2, got {X.shape} and {R.shape}", path="X")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(R))):
        raise InputError("expected finite numbers", path="X")
    N = X.shape[0]
    H = int(min(n_centres, N))
    if H < 1:
        raise InputError(f"expected n_centres >= 1, got {n_centres}", path="n_centres")
    rng = np.random.default_rng(0) if rng is None else rng
    mean = X.mean(axis=0)
    sd = X.std(axis=0)
    std = np.where(sd > min_std * max(1.0, float(np.abs(X).max())), sd, np.inf)   # constant: dropped
    Z = (X - mean) / std
    with warnings.catch_warnings():            # an emptied cluster keeps its centre: harmless here
        warnings.simplefilter("ignore", UserWarning)
        C, _ = kmeans2(Z, _kmeanspp(Z, H, rng), minit="matrix", iter=20)
    d2 = np.sum((C[:, None] - C[None]) ** 2, axis=-1)
    np.fill_diagonal(d2, np.inf)
    nn = np.sqrt(d2.min(axis=1))
    base_w = float(np.median(nn[np.isfinite(nn)])) if np.isfinite(nn).any() else 1.0
    base_w = base_w if base_w > 0 else 1.0
    m = R.shape[1]
    zero = np.zeros((H, m))
    wf, lams = list(width_factors), list(lambdas)
    if groups is None:
        b = wf[0] * base_w
        return RBFRidge(mean, std, C, b, _ridge(gaussian_features(Z, C, b), R, lams[0]), float(lams[0]))
    groups = np.asarray(groups)
    if groups.shape != (N,):
        raise InputError(f"expected groups of shape ({N},), got {groups.shape}", path="groups")
    labels = np.unique(groups)
    if labels.size < 2:
        raise InputError("cross-validation needs at least 2 groups", path="groups")
    masks = [groups == g for g in labels]
    denom = [np.maximum(np.mean(R[mk] ** 2, axis=0), 1e-300) for mk in masks]
    per = {("zero", None): [float(np.mean(np.mean(R[mk] ** 2, axis=0) / dn)) for mk, dn in zip(masks, denom)]}
    for f in wf:
        Phi = gaussian_features(Z, C, f * base_w)
        G = [Phi[mk].T @ Phi[mk] for mk in masks]                 # per-group Gram matrices: each
        c = [Phi[mk].T @ R[mk] for mk in masks]                   # training set is the total minus one
        Gt, ct = sum(G), sum(c)
        s = {float(lam): [] for lam in lams}
        for g, (mk, dn) in enumerate(zip(masks, denom)):
            ev, V = np.linalg.eigh(Gt - G[g])
            Vc = V.T @ (ct - c[g])
            PV = Phi[mk] @ V
            n_tr = N - int(mk.sum())
            for lam in lams:
                err = PV @ (Vc / (np.maximum(ev, 0.0) + lam * n_tr)[:, None]) - R[mk]
                s[float(lam)].append(np.mean(np.mean(err ** 2, axis=0) / dn))
        for lam, v in s.items():
            per[(float(f), lam)] = [float(x) for x in v]
    scores = {k: float(np.mean(v)) for k, v in per.items()}
    best = min(scores, key=scores.get)
    # One-standard-error rule (Breiman et al. 1984): the zero network unless a network beats it by more
    # than the standard error of the best score over the left-out groups.
    se = float(np.std(per[best], ddof=1) / np.sqrt(len(per[best])))
    if scores[("zero", None)] <= scores[best] + se:
        best = ("zero", None)
    cv = {"candidates": [{"width_factor": k[0], "lambda": k[1], "score": v} for k, v in scores.items()],
          "chosen": {"width_factor": best[0], "lambda": best[1], "score": scores[best]},
          "best_network_score": min(v for k, v in scores.items() if k[0] != "zero"), "standard_error": se,
          "base_width": base_w, "groups": [str(g) for g in labels]}
    if best[0] == "zero":
        return RBFRidge(mean, std, C, base_w, zero, float("inf"), cv)
    b = best[0] * base_w
    return RBFRidge(mean, std, C, b, _ridge(gaussian_features(Z, C, b), R, best[1]), best[1], cv)
