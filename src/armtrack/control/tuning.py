"""Gain tuning over a batched closed-loop evaluator: derivatives, Levenberg-Marquardt, CEM.

The tuners here never simulate: they call an ``evaluate(Z)`` that runs
``b`` parameter vectors ``Z`` (b, p) in one batched simulation and returns
their residuals (b, m) (the cost of a row is ``sum(r**2)``; a non-finite
row is a diverged candidate).  Runners that build such evaluators from
``simulate`` live in :mod:`armtrack.experiments.tuning_runs`.

* :func:`fd_lanes` / :func:`fd_jacobian`: all ``p`` central differences of
  the residuals in one batched call of ``2 p + 1`` lanes (the centre and
  ``z ± h_i e_i``).  With common random numbers (equal seeds in every lane,
  so equal sensor noise) the residuals are a smooth function of the gains
  and the differences are accurate to ``O(h^2)``.
* :func:`levenberg_marquardt`: Gauss-Newton with Marquardt's diagonal
  damping inside box bounds; one batched evaluation per iteration gives the
  cost *and* the Jacobian at the trial point, and a rejected step is
  re-solved from the last accepted Jacobian without a new evaluation.
* :func:`cross_entropy`: a Gaussian cross-entropy search in the box, the
  derivative-free baseline (the search of seed 003 in p dimensions).

Parameters are in whatever coordinates the caller chooses; gains spanning
decades are best tuned in log coordinates (``z = log K``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from armtrack.errors import InputError

__all__ = ["fd_lanes", "fd_jacobian", "levenberg_marquardt", "cross_entropy", "TuneResult"]


def _box(lo, hi, p=None):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    if p is not None:
        lo, hi = np.broadcast_to(lo, (p,)), np.broadcast_to(hi, (p,))
    if lo.shape != hi.shape or lo.ndim != 1 or not np.all(np.isfinite(lo)) or not np.all(hi > lo):
        raise InputError(f"expected finite bounds lo < hi of one shape (p,), got {lo} and {hi}", path="bounds")
    return lo.copy(), hi.copy()


def fd_lanes(z, h) -> np.ndarray:
    """The ``2 p + 1`` parameter vectors of one central-difference evaluation.

    Parameters
    ----------
    z : (p,) centre
    h : scalar or (p,) steps

    Returns
    -------
    (2p + 1, p) ndarray
        Row 0 is ``z``, rows ``1 .. p`` are ``z + h_i e_i``, rows
        ``p + 1 .. 2p`` are ``z - h_i e_i``.
    """
    z = np.asarray(z, float)
    p = z.shape[0]
    H = np.diag(np.broadcast_to(np.asarray(h, float), (p,)))
    return np.concatenate([z[None], z[None] + H, z[None] - H], axis=0)


def fd_jacobian(R, h):
    """Residuals at the centre and their Jacobian from :func:`fd_lanes` rows.

    Parameters
    ----------
    R : (2p + 1, m) residuals of the lanes of :func:`fd_lanes`
    h : scalar or (p,) the steps used

    Returns
    -------
    r0 : (m,) residuals at the centre
    J : (m, p) central differences ``(r(z + h e_i) - r(z - h e_i)) / (2 h_i)``
    """
    R = np.asarray(R, float)
    p = (R.shape[0] - 1) // 2
    if R.ndim != 2 or R.shape[0] != 2 * p + 1:
        raise InputError(f"expected (2p + 1, m) lane residuals, got shape {R.shape}", path="R")
    hh = np.broadcast_to(np.asarray(h, float), (p,))
    return R[0], ((R[1:p + 1] - R[p + 1:]) / (2.0 * hh[:, None])).T


@dataclass(eq=False)
class TuneResult:
    """Record of a tuning run.

    Attributes
    ----------
    z : (p,) best parameters found
    cost : float, their cost ``sum(r**2)``
    history_cost : (E,) cost of the point evaluated at each evaluation (inf if diverged)
    history_best : (E,) best cost so far after each evaluation
    history_z : (E, p) the point of each evaluation (the centre, for LM)
    wall_s : (E,) wall time from the start to the end of each evaluation (s)
    lanes : int, simulated candidates per evaluation
    extra : dict, method-specific details
    """

    z: np.ndarray
    cost: float
    history_cost: np.ndarray
    history_best: np.ndarray
    history_z: np.ndarray
    wall_s: np.ndarray
    lanes: int
    extra: dict = field(default_factory=dict)

    @property
    def evaluations(self) -> int:
        return len(self.history_cost)


def _cost(R):
    R = np.asarray(R, float)
    c = np.sum(R * R, axis=-1)
    return np.where(np.all(np.isfinite(R), axis=-1), c, np.inf)


def levenberg_marquardt(evaluate, z0, lo, hi, h=1e-3, max_evals: int = 10, mu0: float = 1e-3,
                        rtol: float = 1e-6) -> TuneResult:
    """Minimise ``sum(r(z)**2)`` in the box ``[lo, hi]`` with batched central differences.

    Parameters
    ----------
    evaluate : callable (b, p) -> (b, m)
        Residuals of b parameter vectors in one batched evaluation.
    z0 : (p,) start (clipped into the box)
    lo, hi : (p,) bounds
    h : scalar or (p,) difference steps (parameter units)
    max_evals : int
        Batched evaluations allowed (each: ``2 p + 1`` lanes, one cost and one Jacobian).
    mu0 : float
        Initial damping relative to ``diag(J^T J)``; then adapted by the gain
        ratio of each step (Nielsen's rule).
    rtol : float
        Stop when an accepted step lowers the cost by less than this fraction.

    Returns
    -------
    TuneResult
        ``extra`` holds ``mu`` per evaluation and ``accepted`` flags.
    """
    z = np.asarray(z0, float).copy()
    p = z.shape[0]
    lo, hi = _box(lo, hi, p)
    z = np.clip(z, lo, hi)
    hh = np.broadcast_to(np.asarray(h, float), (p,))
    if not np.all(hh > 0) or np.any(2 * hh >= hi - lo):
        raise InputError("expected 0 < h < (hi - lo) / 2", path="h")
    t0 = time.perf_counter()
    best = None                           # (cost, z, r0, J)
    mu, nu, pred = float(mu0), 2.0, None
    hc, hb, hz, hw, hmu, hacc = [], [], [], [], [], []
    for _ in range(int(max_evals)):
        # Keep the lanes inside the box: the centre is moved in by h where needed.
        zc = np.clip(z, lo + hh, hi - hh)
        r0, J = fd_jacobian(evaluate(fd_lanes(zc, hh)), hh)
        c = float(_cost(r0[None])[0]) if np.all(np.isfinite(J)) else np.inf
        if best is None:
            accepted, gain = np.isfinite(c), np.inf
        else:
            # Gain ratio of the step (actual / predicted decrease of F = cost / 2):
            # Nielsen's damping update (Madsen, Nielsen & Tingleff 2004, sec. 3.2).
            rho = (best[0] - c) / (2.0 * pred) if pred and pred > 0 and np.isfinite(c) else -1.0
            accepted = rho > 0
            gain = (best[0] - c) / max(best[0], 1e-300)
            if accepted:
                mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
            else:
                mu *= nu
                nu *= 2.0
        if best is None and not accepted:
            raise InputError("the start point diverged (non-finite residuals)", path="z0")
        if accepted:
            best = (c, zc.copy(), r0, J)
        hc.append(c)
        hb.append(best[0])
        hz.append(zc.copy())
        hw.append(time.perf_counter() - t0)
        hmu.append(mu)
        hacc.append(bool(accepted))
        if accepted and gain < rtol:
            break
        c_b, z_b, r_b, J_b = best
        z, pred = _bounded_step(J_b, r_b, z_b, lo + hh, hi - hh, mu)
    c_b, z_b = best[0], best[1]
    return TuneResult(z=z_b, cost=c_b, history_cost=np.array(hc), history_best=np.array(hb),
                      history_z=np.array(hz), wall_s=np.array(hw), lanes=2 * p + 1,
                      extra={"mu": np.array(hmu), "accepted": np.array(hacc)})


def _bounded_step(J, r, z, lo, hi, mu):
    """The damped Gauss-Newton point from z and its predicted decrease of ``F = |r|^2 / 2``.

    Variables at a bound that the step would push outwards are held there
    (active set) and the rest re-solved; Marquardt's scaling ``D = diag(J^T J)``.
    """
    A = J.T @ J
    g = J.T @ r
    d = np.maximum(np.diag(A), 1e-12 * max(float(np.max(np.diag(A))), 1e-300))
    free = np.ones(len(z), bool)
    for _ in range(len(z) + 1):
        step = np.zeros(len(z))
        if free.any():
            Af = A[np.ix_(free, free)] + mu * np.diag(d[free])
            step[free] = np.linalg.solve(Af, -g[free])
        out = free & (((z <= lo) & (step < 0)) | ((z >= hi) & (step > 0)))
        if not out.any():
            break
        free &= ~out
    znew = np.clip(z + step, lo, hi)
    dz = znew - z
    return znew, float(-(g @ dz) - 0.5 * dz @ A @ dz)


def cross_entropy(evaluate, lo, hi, rng: np.random.Generator, candidates: int = 1000,
                  per_generation: int = 100, elite_frac: float = 0.1, smoothing: float = 0.7,
                  min_std: float = 0.02) -> TuneResult:
    """Gaussian cross-entropy search of ``sum(r(z)**2)`` in the box ``[lo, hi]``.

    Generation 0 is uniform in the box; later ones are Gaussian around the
    elites of everything evaluated so far (in box-normalised coordinates,
    standard deviation floored at ``min_std``), clipped to the box.

    Parameters
    ----------
    evaluate : callable (b, p) -> (b, m)
    candidates : int, total candidates
    per_generation : int, candidates per batched evaluation

    Returns
    -------
    TuneResult
        One history entry per generation (``lanes = per_generation``).
    """
    lo, hi = _box(lo, hi)
    p = lo.shape[0]
    if candidates < 1 or per_generation < 2:
        raise InputError("expected candidates >= 1 and per_generation >= 2", path="candidates")
    t0 = time.perf_counter()
    Us, Cs = [], []
    mu = sd = None
    hc, hb, hz, hw = [], [], [], []
    done = 0
    while done < candidates:
        b = min(per_generation, candidates - done)
        U = rng.uniform(size=(b, p)) if mu is None else np.clip(mu + sd * rng.standard_normal((b, p)), 0, 1)
        c = _cost(evaluate(lo + U * (hi - lo)))
        Us.append(U)
        Cs.append(c)
        done += b
        Ua, Ca = np.concatenate(Us), np.concatenate(Cs)
        n_el = max(2, int(np.ceil(elite_frac * b)))
        el = Ua[np.argsort(Ca, kind="stable")[:n_el]]
        new_mu, new_sd = el.mean(0), np.maximum(el.std(0), min_std)
        mu = new_mu if mu is None else smoothing * new_mu + (1 - smoothing) * mu
        sd = new_sd if sd is None else smoothing * new_sd + (1 - smoothing) * sd
        j = int(np.argmin(Ca))
        hc.append(float(np.min(c)))
        hb.append(float(Ca[j]))
        hz.append(lo + Ua[j] * (hi - lo))
        hw.append(time.perf_counter() - t0)
    Ua, Ca = np.concatenate(Us), np.concatenate(Cs)
    j = int(np.argmin(Ca))
    return TuneResult(z=lo + Ua[j] * (hi - lo), cost=float(Ca[j]), history_cost=np.array(hc),
                      history_best=np.array(hb), history_z=np.array(hz), wall_s=np.array(hw),
                      lanes=per_generation, extra={"all_costs": Ca})
