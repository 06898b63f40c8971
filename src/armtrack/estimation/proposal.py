"""Particle filter with the locally linearised optimal proposal ("lpf").

The bootstrap SIR (:class:`~armtrack.estimation.particle.BootstrapPF`) moves
every particle with the transition prior, blind to the measurement; when the
process noise is wide compared with the likelihood (stereo pixels at 0.5 px
resolve 0.14 mm laterally) most particles land where the likelihood is
negligible.  The optimal importance density ``p(x_k | x_{k-1}, z_k)`` uses
the measurement when the particles are moved; this family samples from its
Gaussian approximation obtained by linearising the measurement function at
each particle's predicted point (Doucet, Godsill & Andrieu 2000, sec. II.D.2
"local linearisation"; Arulampalam et al. 2002).

What it cannot do: it only re-draws the last step's process noise, so it
helps as much as ``H Q H^T`` exceeds ``R``.  With a small ``Q`` (e.g. the CA
model with q = 0.003 m^2/s^5: 2.5 um of position noise per frame, 0.006 px)
the proposal is the transition prior to 1e-4 and cannot correct a particle
whose velocity or acceleration is off; a cloud impoverished in those
components fails as the SIR's does.

Per particle i, with ``x_i`` its previous value, ``xb_i = F x_i``,
``H_i = dh/dx(xb_i)`` and the Gaussian approximation ``z = h(x) + n``,
``n ~ N(0, R)``::

    S_i     = H_i Q H_i^T + R
    K_i     = Q H_i^T S_i^-1
    m_i     = xb_i + K_i (z - h(xb_i))
    Sigma_i = (I - K_i H_i) Q
    x'_i    ~ N(m_i, Sigma_i)
    log w'_i = log w_i + log p(z | x'_i) + log N(x'_i; xb_i, Q) - log N(x'_i; m_i, Sigma_i)

``p(z | x)`` is the measurement model's own (possibly robust) likelihood:
the Gaussian approximation is only the proposal, so the weights stay exact.

Numerics.  Everything is done in the whitened coordinates of the process
noise, ``x' = xb + L_Q eta`` with ``L_Q L_Q^T = Q`` (``motion.Q_sqrt``), so
neither ``Q^-1`` nor ``Sigma^-1`` is formed (``Q`` may be near-singular or
singular).  With ``L_R`` the Cholesky factor of ``R``, ``B = L_R^-1 H L_Q``
(m x d), ``y = L_R^-1 (z - h(xb))`` and ``N = I_m + B B^T = L L^T`` (SPD with
eigenvalues >= 1, so its Cholesky factor always exists and is well
conditioned), the proposal in ``eta`` is ``N(mu, (I_d + B^T B)^-1)`` with
``mu = B^T N^-1 y``, and

    eta = mu + C e,   C = I_d - B^T L^-T (L + I)^-1 B,   e ~ N(0, I_d)

is an exact draw (``C C^T = (I_d + B^T B)^-1``, a Potter-type square root
that needs only m x m triangular solves), so that ``Sigma^(1/2) = L_Q C``.
The density ratio is then ``log N(x'; xb, Q) - log N(x'; m, Sigma)
= (|e|^2 - |eta|^2) / 2 - sum(log diag L)`` (the ``log det L_Q`` terms
cancel).  Each particle uses the same d standard normals per step as the
bootstrap SIR (one C-ordered ``(B, N, d)`` block from the generator), so with
a missing measurement (a NaN row of ``z``) the step is exactly the SIR's
plain transition, weights unchanged.  A particle at which ``h`` or its
Jacobian is not finite (behind a camera) gets the prior proposal.

Only the state components ``h`` depends on (the columns of the Jacobian that
are not all zero: the position, for the stereo model) enter the m x m
algebra, which is written out entry by entry over all (B, N) at once.

``R`` of the proposal is ``measurement.covariance(B, R)`` (for the stereo
likelihood ``sigma_px^2 I`` unless a step passes ``R``, also for its robust
``"student_t"`` / ``"mixture"`` models), times ``LPFParams.r_inflation``.
With a robust likelihood an outlier gate (``LPFParams.gate``) leaves a
camera whose innovation is implausible out of that particle's proposal;
otherwise one gross outlier would drag every particle towards it.

Degeneracy, resampling and the estimate follow the SIR (see
:mod:`armtrack.estimation.particle`): if no particle's likelihood is above
``loglik_floor`` the episode is treated as having no measurement (plain
transition, prior weights kept, ``degenerate`` set); the estimate is the
weighted mean/cov before resampling; episodes whose ESS falls below
``ess_threshold * N`` are resampled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from ..errors import InputError
from .base import Estimate, draw_normal, missing_rows
from .motion import LinearMotion
from .particle import (
    BootstrapPF,
    ParticleState,
    PFParams,
    _ess_log,
    _estimate_particles,
    _init_particles,
    _normalize_log,
    _resample_rows,
    _safe_loglik,
)

__all__ = ["LPFParams", "LinearizedProposalPF", "linearized_proposal"]

#: Largest ``|L_R^-1 H L_Q|_F^2`` (measurement precision over process noise)
#: for which a particle gets the linearised proposal; beyond it (a particle
#: next to a camera centre, say) ``I + B B^T`` would lose too many digits and
#: that particle gets the prior proposal instead.
_MAX_GAIN2 = 1e10

#: Tail probability of the default outlier gate of a robust likelihood.
_GATE_TAIL = 1e-6


# ---------------------------------------------------------------- small linear algebra
#
# NumPy's batched LAPACK/matmul gufuncs cost ~0.4 us per 4x4 matrix (call
# overhead), more than the whole likelihood for B N = 2e4 particles.  The
# m x m algebra here (m = dim z, 4 for stereo) is written out entry by entry
# instead: vectors are lists of arrays, matrices nested lists, each entry an
# array over all (B, N) (or (B, 1), broadcast); the Python loops run over the
# matrix dimensions only, never over particles or episodes.


def _lower_solve(L, b):
    """``L^-1 b``, L lower triangular (nested list, entries [i][j] with j <= i; None: zero)."""
    x = []
    for i in range(len(b)):
        s = b[i]
        for j in range(i):
            if L[i][j] is not None:
                s = s - L[i][j] * x[j]
        x.append(s / L[i][i])
    return x


def _lower_t_solve(L, b):
    """``L^-T b``, L lower triangular (nested list)."""
    m = len(b)
    x = [None] * m
    for i in range(m - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, m):
            s = s - L[j][i] * x[j]
        x[i] = s / L[i][i]
    return x


def _chol_unit_plus(G):
    """Lower Cholesky factor of ``I + G``, G symmetric PSD (nested list, entries [i][j], j <= i).

    Every pivot of ``I + G`` is >= 1 (its Schur complements are ``I + PSD``);
    the computed pivots are clamped to 1 so that rounding can never produce a
    zero or NaN factor.
    """
    m = len(G)
    L = [[None] * m for _ in range(m)]
    for j in range(m):
        s = 1.0 + G[j][j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        L[j][j] = np.sqrt(np.maximum(s, 1.0))
        for i in range(j + 1, m):
            s = G[i][j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s / L[j][j]
    return L


def _gram(A, Qpp):
    """Lower triangle of ``A Qpp A^T`` for A (nested list m x k of arrays), Qpp (k, k) constants."""
    m, k = len(A), len(A[0])
    AQ = [[sum(A[i][l] * Qpp[l, c] for l in range(k)) for c in range(k)] for i in range(m)]
    return [[sum(AQ[i][c] * A[j][c] for c in range(k)) for j in range(i + 1)] for i in range(m)]


# ---------------------------------------------------------------- params


def _proposal_chol_R(measurement, batch: int, R, inflation: float) -> np.ndarray:
    """Cholesky factor of the proposal's measurement covariance, shape (B, m, m)."""
    m = measurement.dim_z
    cov = getattr(measurement, "covariance", None)
    if cov is not None:
        Rb = np.asarray(cov(batch, R), dtype=float)
    else:  # a pixel model without covariance(): sigma_px^2 I (or the step's R)
        Rb = np.asarray(measurement.sigma_px**2 * np.eye(m) if R is None else R, dtype=float)
    if Rb.ndim == 2:
        Rb = Rb[None]
    if Rb.ndim != 3 or Rb.shape[-2:] != (m, m) or Rb.shape[0] not in (1, batch):
        raise InputError(f"R must have shape ({m}, {m}) or ({batch}, {m}, {m}), got {np.shape(R)}")
    if not np.all(np.isfinite(Rb)):
        raise InputError("R must be finite")
    Rb = np.broadcast_to(0.5 * (Rb + np.swapaxes(Rb, -1, -2)) * inflation, (batch, m, m))
    try:
        return np.linalg.cholesky(Rb)
    except np.linalg.LinAlgError:
        raise InputError("R must be symmetric positive definite (the proposal needs its Cholesky factor)") from None


def _blocks(measurement) -> tuple[tuple[int, int], ...]:
    """Measurement blocks for the outlier gate: the two cameras of a stereo model, else one."""
    m = measurement.dim_z
    if getattr(measurement, "rig", None) is not None and m == 4:
        return ((0, 2), (2, 4))
    return ((0, m),)


def _gated(params) -> bool:
    """Is the outlier gate on (see :class:`LPFParams`)?"""
    if params.gate is None:
        return getattr(params.measurement, "robust", "gaussian") != "gaussian"
    return not np.isinf(params.gate)


def _gate_value(params, dof: int) -> float:
    """The gate for a block of ``dof`` measurements."""
    return float(chi2.isf(_GATE_TAIL, dof)) if params.gate is None else params.gate


@dataclass(frozen=True, eq=False)
class LPFParams(PFParams):
    """:class:`PFParams` of the linearised-proposal particle filter.

    Parameters
    ----------
    motion : LinearMotion
        Needs ``F`` and ``Q`` (``Q_sqrt``).
    measurement : MeasurementModel
        Needs ``h(x)``, ``jacobian(x)`` and ``log_likelihood(x, z, R)``, and
        ``covariance(B, R)`` (or ``sigma_px``) for the proposal's Gaussian
        approximation; e.g. :class:`~armtrack.estimation.GaussianMeasurement`
        or :class:`armtrack.sensing.StereoPixelLikelihood` (any ``robust``).
    n_particles, resampler, ess_threshold, loglik_floor
        As in :class:`PFParams`.
    backend : str
        ``"numpy"`` only.
    noise : str
        ``"generator"`` only.
    r_inflation : float
        Factor (> 0) on the proposal's measurement covariance only (the
        weights always use the model's exact likelihood).  Values above 1
        make the proposal broader than the linearised posterior, a hedge
        against a strongly nonlinear ``h``.
    gate : float or None
        Outlier gate of the proposal (the weights are not affected).  A
        measurement block (for the stereo likelihood: one camera's two
        pixels; otherwise the whole measurement) whose whitened innovation at
        a particle's predicted point, ``y_c^T (I + B_c B_c^T)^-1 y_c`` (a
        chi-square variable with dim(block) degrees of freedom under the
        linearised model), exceeds ``gate`` is left out of that particle's
        proposal.  Without it a gross outlier drags every particle towards
        the outlier's pixels, far from where a robust likelihood puts the
        posterior.  ``None`` (default): the chi-square 1 - 1e-6 quantile for
        a robust likelihood (one with ``robust != "gaussian"``), no gate for
        a Gaussian one; ``inf``: never gate.
    """

    r_inflation: float = 1.0
    gate: float | None = None

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.motion, LinearMotion):
            raise InputError("the linearized-proposal PF needs a LinearMotion (F and Q)")
        missing = [n for n in ("h", "jacobian") if not callable(getattr(self.measurement, n, None))]
        if missing:
            raise InputError(
                f"the linearized-proposal PF needs a measurement model with h(x) and jacobian(x); "
                f"{type(self.measurement).__name__} lacks {', '.join(missing)} (use 'sir' for a "
                "likelihood-only model)"
            )
        if not (hasattr(self.measurement, "covariance") or hasattr(self.measurement, "sigma_px")):
            raise InputError("the linearized-proposal PF needs a measurement model with covariance(B, R) or sigma_px")
        r = self.r_inflation
        if isinstance(r, bool) or not isinstance(r, (int, float, np.integer, np.floating)) or not (
            np.isfinite(r) and r > 0
        ):
            raise InputError(f"r_inflation must be a positive finite number, got {r!r}")
        object.__setattr__(self, "r_inflation", float(r))
        g = self.gate
        if g is not None:
            if isinstance(g, bool) or not isinstance(g, (int, float, np.integer, np.floating)) or not (
                g > 0 and not np.isnan(g)
            ):
                raise InputError(f"gate must be None or a positive number (inf: no gate), got {g!r}")
            object.__setattr__(self, "gate", float(g))
        if self.backend != "numpy":
            raise InputError(f"the linearized-proposal PF has only the numpy backend, got {self.backend!r}")
        if self.noise != "generator":
            raise InputError(f'the linearized-proposal PF supports only noise="generator", got {self.noise!r}')


# ---------------------------------------------------------------- the proposal


def linearized_proposal(params: LPFParams, xb: np.ndarray, z: np.ndarray, e: np.ndarray, R=None):
    """Draw from the linearised optimal proposal, given standard normals.

    Parameters
    ----------
    params : LPFParams
    xb : ndarray, shape (B, N, d)
        Predicted points ``F x`` of the particles.
    z : ndarray, shape (B, m)
        Measurements (NaN-free).
    e : ndarray, shape (B, N, d)
        Standard normals.
    R : ndarray, shape (m, m) or (B, m, m), optional
        Per-step measurement covariance.

    Returns
    -------
    x_new : ndarray, shape (B, N, d)
        ``m_i + Sigma_i^(1/2) e_i`` (see the module docstring for the factor).
    log_ratio : ndarray, shape (B, N)
        ``log N(x_new; xb, Q) - log N(x_new; m, Sigma)``.
    """
    meas, motion = params.measurement, params.motion
    B, N, d = xb.shape
    m = meas.dim_z
    LQ = motion.Q_sqrt
    LR = _proposal_chol_R(meas, B, R, params.r_inflation)  # (B, m, m)
    hx = np.asarray(meas.h(xb), dtype=float)
    J = np.asarray(meas.jacobian(xb), dtype=float)
    if hx.shape != (B, N, m):
        raise InputError(f"measurement h(x) returned shape {hx.shape}, expected {(B, N, m)}")
    if J.ndim != 4 or J.shape[-2:] != (m, d) or J.shape[0] != B or J.shape[1] not in (1, N):
        raise InputError(f"measurement jacobian(x) returned shape {J.shape}, expected {(B, N, m, d)}")
    if hasattr(meas, "H") and J.shape[1] == N:
        J = J[:, :1]  # a linear model: one Jacobian per episode, broadcast over the particles
    x_prior = xb + (e.reshape(-1, d) @ LQ.T).reshape(B, N, d)
    # Only the state components h depends on (position, for the stereo model)
    # enter the m x m algebra: with p those columns, B_i = A_i L_Q[p, :] where
    # A_i = L_R^-1 H_i[:, p], and everything is computed with A (m x k).
    n = J.shape[1]
    Jt = np.ascontiguousarray(J.reshape(-1, m * d).T).reshape(m, d, B, n)  # entry-major, contiguous rows
    cols = np.flatnonzero(Jt.reshape(m, d, -1).any(axis=(0, 2)))  # NaN counts as non-zero
    k = cols.size
    if k == 0:  # h does not depend on the state: the prior is the optimal proposal
        return x_prior, np.zeros((B, N))
    LQp = LQ[cols]  # (k, d)
    Qpp = LQp @ LQp.T  # Q[p, p], consistent with L_Q
    Qxp = LQ @ LQp.T  # Q[:, p]
    diag_R = not np.any(np.tril(LR, -1))
    Lr = [[None if (diag_R and j < i) else LR[:, i, j, None] for j in range(i + 1)] for i in range(m)]
    # A = L_R^-1 H[:, p], column by column
    Acols = [_lower_solve(Lr, [Jt[i, c] for i in range(m)]) for c in cols]
    A = [[Acols[c][i] for c in range(k)] for i in range(m)]
    G = _gram(A, Qpp)  # B B^T = A Q_pp A^T
    # Behind a camera (NaN h or Jacobian), or a gain so large that I + B B^T
    # would lose too many digits (a particle next to a camera centre): the
    # prior proposal for that particle.  Any proposal is valid, the weights
    # use the matching density ratio.
    okB = sum(G[i][i] for i in range(m)) <= _MAX_GAIN2  # |B|_F^2; False for NaN
    if not okB.all():
        A = [[np.where(okB, Aic, 0.0) for Aic in Ai] for Ai in A]
        G = _gram(A, Qpp)
    r = np.ascontiguousarray(np.moveaxis(z[:, None, :] - hx, 2, 0))  # (m, B, N)
    ok = np.isfinite(r).all(axis=0) & okB
    y = _lower_solve(Lr, [np.where(ok, r[i], 0.0) for i in range(m)])  # L_R^-1 r
    if _gated(params):
        gated = False
        for a, b in _blocks(meas):
            # Whitened innovation of block [a, b) under its own S: y_c^T (I + B_c B_c^T)^-1 y_c.
            Lc = _chol_unit_plus([row[a : i + 1] for i, row in enumerate(G[a:b], start=a)])
            stat = sum(t * t for t in _lower_solve(Lc, y[a:b]))
            passed = stat <= _gate_value(params, b - a)
            if not passed.all():
                y[a:b] = [np.where(passed, yi, 0.0) for yi in y[a:b]]
                A[a:b] = [[np.where(passed, Aic, 0.0) for Aic in Ai] for Ai in A[a:b]]
                gated = True
        if gated:
            G = _gram(A, Qpp)
    L = _chol_unit_plus(G)  # N = I + B B^T = L L^T, diag(L) >= 1
    Lp = [[Lij + 1.0 if j == i else Lij for j, Lij in enumerate(Li)] for i, Li in enumerate(L)]
    w = _lower_t_solve(L, _lower_solve(L, y))  # N^-1 y, so mu = B^T w
    ep = (e.reshape(-1, d) @ LQp.T).reshape(B, N, k)  # L_Q[p, :] e
    epc = [ep[..., c] for c in range(k)]
    Be = [sum(A[i][c] * epc[c] for c in range(k)) for i in range(m)]
    u = _lower_t_solve(L, _lower_solve(Lp, Be))  # C e = e - B^T u
    # eta = mu + C e = e + L_Q[p, :]^T s with s = A^T (w - u)
    s = [sum(A[i][c] * (w[i] - u[i]) for i in range(m)) for c in range(k)]
    s = [np.broadcast_to(sc, (B, N)) for sc in s]
    S = np.stack(s, axis=-1)  # (B, N, k)
    x_new = x_prior + (S.reshape(-1, k) @ Qxp.T).reshape(B, N, d)
    # (|e|^2 - |eta|^2) / 2 - log det L, |eta|^2 = |e|^2 + 2 ep.s + s^T Q_pp s
    eps_ = sum(epc[c] * s[c] for c in range(k))
    sQs = sum(s[c] * sum(Qpp[c, l] * s[l] for l in range(k)) for c in range(k))
    logdet = sum(np.log(L[i][i]) for i in range(m))
    log_ratio = -eps_ - 0.5 * sQs - logdet
    return x_new, np.broadcast_to(log_ratio, (B, N)).copy()


def _rows_R(R, B, rows):
    if R is None:
        return None
    R = np.asarray(R, dtype=float)
    if R.ndim == 3:
        if R.shape[0] not in (1, B):
            raise InputError(f"R must have shape (m, m) or ({B}, m, m), got {R.shape}")
        return np.broadcast_to(R, (B,) + R.shape[1:])[rows]
    return R


class LinearizedProposalPF:
    """Particle filter with the locally linearised optimal proposal.

    Doucet, Godsill & Andrieu (2000): each particle is moved by the Gaussian
    approximation of ``p(x_k | x_{k-1}, z_k)`` obtained by linearising ``h`` at
    ``F x_{k-1}``, and weighted by ``p(z | x') p(x' | x) / q(x' | x, z)`` with
    the model's exact likelihood (see the module docstring).  Missing
    measurements, degeneracy, ESS-adaptive resampling and the estimate
    (weighted particles before resampling) follow :class:`BootstrapPF`.

    ``step`` is the algorithm.  ``predict`` and ``update`` alone are the
    bootstrap ones (the proposal needs the cloud before the prediction and
    the measurement together), as for :class:`AuxiliaryPF`.
    """

    name = "lpf"
    Params = LPFParams

    predict = staticmethod(BootstrapPF.predict)
    update = staticmethod(BootstrapPF.update)
    estimate = staticmethod(BootstrapPF.estimate)

    @staticmethod
    def init(params: LPFParams, rng, mean, cov, batch: int | None = None) -> ParticleState:
        """Draw N particles per episode from the Gaussian prior (as :meth:`BootstrapPF.init`)."""
        return _init_particles(params, rng, mean, cov, batch)

    @staticmethod
    def step(params: LPFParams, state: ParticleState, z, rng, R=None) -> tuple[Estimate, ParticleState]:
        """Propose from the linearised optimal proposal, weight, estimate, resample if ESS is low.

        Parameters
        ----------
        params : LPFParams
        state : ParticleState
        z : array_like, shape (B, m)
            NaN rows are missing (plain transition there).
        rng : numpy.random.Generator or sequence of B Generators
        R : ndarray, shape (m, m) or (B, m, m), optional
            Per-step measurement covariance.

        Returns
        -------
        Estimate, ParticleState
        """
        x = state.particles
        B, N, d = x.shape
        motion = params.motion
        z, miss = missing_rows(z, B, params.measurement.dim_z)
        xb = motion.propagate(x)
        e = draw_normal(rng, (B, N, d))
        # The plain transition, as BootstrapPF.predict draws it (same normals).
        x_new = xb + (e.reshape(-1, d) @ motion.Q_sqrt.T).reshape(B, N, d)
        logw = state.logw
        degen = np.zeros(B, bool)
        obs = np.flatnonzero(~miss)
        if obs.size:
            Ro = _rows_R(R, B, obs)
            xo, lr = linearized_proposal(params, xb[obs], z[obs], e[obs], Ro)
            ll = _safe_loglik(params.measurement, xo, z[obs], Ro)
            use = ll.max(axis=1) >= params.loglik_floor
            lw, lse = _normalize_log(state.logw[obs] + ll + lr)
            use &= np.isfinite(lse)
            # A degenerate episode ignores its measurement: plain transition, prior weights.
            degen[obs] = ~use
            good = obs[use]
            if good.size:
                x_new[good] = xo[use]
                logw = state.logw.copy()
                logw[good] = lw[use]
        ess = _ess_log(logw)
        new = ParticleState(
            particles=x_new,
            logw=logw,
            ess=ess,
            degenerate=degen,
            n_degenerate=state.n_degenerate + degen,
            n_resampled=state.n_resampled,
            k=state.k + 1,
        )
        est = _estimate_particles(new)
        rows = np.flatnonzero(ess < params.ess_threshold * N)
        if rows.size:
            x2, lw2, _ = _resample_rows(params, x_new, logw, rows, rng)
            n_res = state.n_resampled.copy()
            n_res[rows] += 1
            new = ParticleState(x2, lw2, ess, degen, new.n_degenerate, n_res, new.k)
        return est, new
