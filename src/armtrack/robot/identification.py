"""Dynamic identification: base parameters, exciting trajectories, least-squares estimation.

The pipeline of a real identification experiment, on the regressor of
:mod:`armtrack.robot.regressor` (``tau = Y(q, qd, qdd) @ pi``, 13 parameters
per link):

1. :func:`base_parameters` finds the identifiable combinations: QR with
   column pivoting of the (column-scaled) regressor stacked over random
   states gives the rank ``b`` (tolerance ``rtol |R_00|``, default 1e-8); the
   leading columns are then picked in a textbook-like preference order
   (:data:`PREFERENCE`), giving the independent columns ``indep`` and the
   matrix ``K`` with
   ``pi_base = K @ pi = pi[indep] + beta @ pi[dep]`` and
   ``Y @ pi == Y[..., indep] @ (K @ pi)`` for every ``pi``.
2. :func:`exciting_trajectory` optimises a finite Fourier series per joint
   (Swevers et al., 1997) so that the base regressor stacked along it is well
   conditioned, within joint position, velocity and acceleration limits.
3. :func:`joint_derivatives` turns measured (noisy) joint positions into
   positions, velocities and accelerations as a robot controller would:
   a zero-phase Butterworth low-pass (``scipy.signal.filtfilt``) and central
   differences, a Savitzky-Golay derivative filter, or, for periodic
   excitation over whole periods, an ideal low-pass in the frequency domain.
4. :func:`estimate` solves ordinary or weighted least squares for the base
   parameters and reports their covariance ``sigma^2 (W^T S W)^-1``;
   :func:`identify` chains 3 and 4.

Everything is batched over samples (no Python loop over time); the regressor
runs in its Numba kernel.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.signal

from armtrack.errors import InputError, NumericalError
from armtrack.robot.model import Robot
from armtrack.robot.regressor import N_PER_LINK, parameter_names, regressor

__all__ = ["BaseParameters", "base_parameters", "base_parameters_from", "PREFERENCE", "base_regressor",
           "fourier_trajectory",
           "ExcitingTrajectory", "exciting_trajectory", "joint_derivatives", "Estimate",
           "estimate", "identify", "predict_torque", "prior_fit"]


# ---------------------------------------------------------------------------
# Base parameters
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class BaseParameters:
    """The identifiable (base) parameter combinations of a chain.

    Attributes
    ----------
    indep : (b,) int
        Indices in ``pi`` of the independent regressor columns (the base
        parameters' leading terms), increasing.
    dep : (p - b,) int
        Indices of the other columns (each a combination of ``indep`` columns,
        or zero), increasing.
    beta : (b, p - b) float
        ``Y[..., dep] = Y[..., indep] @ beta``.
    K : (b, p) float
        ``pi_base = K @ pi``: ``K[:, indep] = 1``, ``K[:, dep] = beta``.
    rank_tol : float
        The rank threshold applied to the |R_ii| of the column-scaled QR.
    r_diag : (p,) float
        |R_ii| of that QR, in pivot order (zeros past the stacked rows), the
        evidence for the rank: ``r_diag[b - 1]`` is the smallest kept,
        ``r_diag[b]`` the largest dropped.
    names : tuple of str
        A readable expression of each base parameter, e.g. ``"zz2 + 0.18 m3 + ia2"``.
    friction : bool
        Whether friction columns were part of the analysis.
    """

    indep: np.ndarray
    dep: np.ndarray
    beta: np.ndarray
    K: np.ndarray
    rank_tol: float
    r_diag: np.ndarray
    names: tuple = field(default=())
    friction: bool = True

    @property
    def n_base(self) -> int:
        """Number of base parameters ``b``."""
        return int(self.indep.size)

    @property
    def n_params(self) -> int:
        """Number of standard parameters ``p = 13 n``."""
        return int(self.K.shape[1])

    def project(self, pi) -> np.ndarray:
        """``pi_base = K @ pi``: (..., p) -> (..., b)."""
        pi = np.asarray(pi, dtype=float)
        if pi.ndim == 0 or pi.shape[-1] != self.n_params:
            raise InputError(f"expected pi of shape (..., {self.n_params}), got {pi.shape}", path="pi")
        return pi @ self.K.T

    def reduce(self, Y) -> np.ndarray:
        """The base regressor ``Y[..., indep]``: (..., n, p) -> (..., n, b)."""
        Y = np.asarray(Y)
        if Y.ndim < 2 or Y.shape[-1] != self.n_params:
            raise InputError(f"expected a regressor of shape (..., n, {self.n_params}), got {Y.shape}",
                             path="Y")
        return Y[..., self.indep]


def _expressions(indep, dep, beta, names, tol=1e-10):
    out = []
    for r, i in enumerate(indep):
        terms = [names[i]]
        for c, j in enumerate(dep):
            v = beta[r, c]
            if abs(v) > tol:
                if abs(v - 1.0) <= tol:
                    terms.append(f"+ {names[j]}")
                elif abs(v + 1.0) <= tol:
                    terms.append(f"- {names[j]}")
                else:
                    terms.append(f"{'+' if v > 0 else '-'} {abs(v):.6g} {names[j]}")
        out.append(" ".join(terms))
    return tuple(out)


def base_parameters(robot: Robot, rng: np.random.Generator, n_samples: int = 200,
                    rtol: float = 1e-8, friction: bool = True, qd_scale: float = 2.0,
                    qdd_scale: float = 5.0) -> BaseParameters:
    """Base parameters by QR with column pivoting of a stacked random regressor.

    Parameters
    ----------
    robot : Robot
        Its geometry, base and gravity decide the groupings (not its inertias).
    rng : np.random.Generator
        Draws the states: ``q`` uniform within the limits (infinite limits
        clipped to +-pi), ``qd ~ N(0, qd_scale^2)``, ``qdd ~ N(0, qdd_scale^2)``.
    n_samples : int
        States stacked; the stacked matrix has ``n_samples * n`` rows and must
        have at least as many as the ``13 n`` columns.
    rtol : float
        Rank tolerance.  Every column of the stacked regressor is first scaled
        to unit norm (so units - kg against kg m^2, N m against N - do not
        decide the rank; a column below 1e-4 of the largest is amplified at
        most 1e4 times, so that pure round-off such as ``cos(pi / 2)`` terms
        stays negligible), then a pivot of the column-pivoted QR is kept while
        ``|R_ii| > rtol * |R_00|`` (``|R_00| = 1`` after scaling; the scaling
        already carries the ``sqrt(rows)`` growth of the column norms).
        Structural dependencies leave ``|R_ii| ~ 1e-15``; for the zoo arms the
        smallest kept is 0.4-0.6, so 1e-8 sits in a wide gap (``r_diag``
        shows it).
    friction : bool
        Include the viscous and Coulomb columns (else they are zero and drop out).

    Returns
    -------
    BaseParameters
    """
    n = robot.n
    p = N_PER_LINK * n
    if int(n_samples) * n < p:
        raise InputError(f"expected n_samples >= {int(np.ceil(p / n))} (13 rows per joint), got {n_samples}",
                         path="n_samples")
    if not (0 < rtol < 1):
        raise InputError(f"expected 0 < rtol < 1, got {rtol}", path="rtol")
    q = robot.random_q(rng, int(n_samples))
    qd = qd_scale * rng.standard_normal(q.shape)
    qdd = qdd_scale * rng.standard_normal(q.shape)
    W = regressor(robot, q, qd, qdd, friction=friction).reshape(-1, p)
    return base_parameters_from(W, rtol=rtol, names=parameter_names(n), friction=friction)


#: Default preference when choosing which columns of a dependent group lead the base
#: parameters: parameter types in this order (all links of a type, proximal link first);
#: masses last, so that they are grouped into first moments and moments of inertia as in
#: the textbook groupings (e.g. planar 2R: zz1, mx1, my1, zz2, mx2, my2 with the masses
#: grouped in).
PREFERENCE = ("zz", "xx", "xy", "xz", "yz", "mx", "my", "yy", "mz", "ia", "fv", "fc", "m")


def _preferred_order(n: int, prefer) -> np.ndarray:
    from armtrack.robot.regressor import PARAM_NAMES
    if prefer is None:
        prefer = PREFERENCE
    rank = {t: k for k, t in enumerate(prefer)}
    if sorted(rank) != sorted(PARAM_NAMES):
        raise InputError(f"expected a permutation of {', '.join(PARAM_NAMES)}, got {list(prefer)}",
                         path="prefer")
    keys = [(rank[PARAM_NAMES[c % N_PER_LINK]], c // N_PER_LINK) for c in range(N_PER_LINK * n)]
    return np.array(sorted(range(N_PER_LINK * n), key=lambda c: keys[c]))


def base_parameters_from(W, rtol: float = 1e-8, names=None, friction: bool = True,
                         prefer="default") -> BaseParameters:
    """:func:`base_parameters` of a given stacked regressor ``W`` (rows, p).

    The rank ``b`` is that of the pivoted QR of the column-scaled ``W``
    (``scipy.linalg.qr(..., pivoting=True)``).  Which ``b`` columns lead is
    then chosen greedily in the ``prefer`` order (a column is kept when its
    residual against the kept ones exceeds the same tolerance), falling back
    to the pivot order if that does not give ``b`` columns; ``prefer=None``
    uses the pivot order directly.
    """
    W = np.asarray(W, dtype=float)
    if W.ndim != 2 or W.shape[0] < W.shape[1]:
        raise InputError(f"expected a stacked regressor (rows >= columns), got shape {W.shape}", path="W")
    if not np.all(np.isfinite(W)):
        raise InputError("expected finite numbers, got NaN or inf", path="W")
    p = W.shape[1]
    norms = np.linalg.norm(W, axis=0)
    top = norms.max()
    if not top > 0:
        raise NumericalError("the regressor is zero: no parameter is identifiable")
    # Unit columns, but a column far below the largest is amplified at most 1e4 times: a
    # column that is pure round-off (e.g. cos(pi/2) = 6e-17 terms) must stay negligible.
    scale = np.maximum(norms, 1e-4 * top)
    Ws = W / scale
    _, R, piv = scipy.linalg.qr(Ws, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    r_diag = np.zeros(p)
    r_diag[:d.size] = d
    tol = rtol * d[0]
    b = int(np.sum(d > tol))
    ind = None
    if prefer is not None and p % N_PER_LINK == 0:
        order = _preferred_order(p // N_PER_LINK, None if prefer == "default" else prefer)
        Qb = np.zeros((Ws.shape[0], b))
        keep = []
        for c in order:
            v = Ws[:, c].copy()
            k = len(keep)
            for _ in range(2):                       # Gram-Schmidt with re-orthogonalisation
                v -= Qb[:, :k] @ (Qb[:, :k].T @ v)
            nv = np.linalg.norm(v)
            if nv > tol:
                if k == b:
                    break                            # more than b: the order disagrees with the rank
                keep.append(c)
                Qb[:, k] = v / nv
        if len(keep) == b:
            ind = np.sort(np.array(keep, dtype=int))
    if ind is None:
        ind = np.sort(piv[:b])
    dp = np.setdiff1d(np.arange(p), ind)
    # beta_s: Ws[:, dep] = Ws[:, ind] beta_s (least squares; exact up to round-off)
    beta_s = np.linalg.lstsq(Ws[:, ind], Ws[:, dp], rcond=None)[0] if dp.size else np.zeros((b, 0))
    beta = beta_s * (scale[dp][None, :] / scale[ind][:, None])
    beta[:, norms[dp] <= 1e-13 * top] = 0.0           # columns that are zero up to round-off
    K = np.zeros((b, p))
    K[np.arange(b), ind] = 1.0
    K[:, dp] = beta
    names = list(names) if names is not None else [f"p{k}" for k in range(p)]
    return BaseParameters(indep=ind, dep=dp, beta=beta, K=K, rank_tol=float(tol), r_diag=r_diag,
                          names=_expressions(ind, dp, beta, names), friction=friction)


def base_regressor(robot: Robot, base: BaseParameters, q, qd, qdd, **kw) -> np.ndarray:
    """``regressor(robot, q, qd, qdd)[..., base.indep]``: (..., n) x 3 -> (..., n, b).

    Keyword arguments go to :func:`~armtrack.robot.regressor.regressor`
    (``friction`` defaults to ``base.friction``).
    """
    kw.setdefault("friction", base.friction)
    return base.reduce(regressor(robot, q, qd, qdd, **kw))


# ---------------------------------------------------------------------------
# Exciting trajectories
# ---------------------------------------------------------------------------
def fourier_trajectory(t, q0, a, b, wf: float):
    """A finite Fourier series per joint and its derivatives.

    ``q_i(t) = q0_i + sum_{l=1..L} a_il / (wf l) sin(wf l t) - b_il / (wf l) cos(wf l t)``

    Parameters
    ----------
    t : (...,) array_like
        Times (s).
    q0 : (n,) array_like
        Offsets (rad or m).
    a, b : (n, L) array_like
        Coefficients (rad/s or m/s): ``qd_i = sum_l a_il cos(wf l t) + b_il sin(wf l t)``.
    wf : float
        Fundamental angular frequency (rad/s); the period is ``2 pi / wf``.

    Returns
    -------
    q, qd, qdd : (..., n) ndarray
    """
    t = np.asarray(t, dtype=float)
    q0, a, b = np.asarray(q0, float), np.asarray(a, float), np.asarray(b, float)
    L = a.shape[-1]
    wl = wf * np.arange(1, L + 1)                              # (L,)
    ph = t[..., None] * wl                                     # (..., L)
    s, c = np.sin(ph), np.cos(ph)
    q = q0 + (s / wl) @ a.T - (c / wl) @ b.T
    qd = c @ a.T + s @ b.T
    qdd = (-s * wl) @ a.T + (c * wl) @ b.T
    return q, qd, qdd


def _fourier_basis(t, L: int, wf: float):
    """Linear maps from x = [q0 (n), a (n L), b (n L)] (joint-major) to q, qd, qdd of one joint: (K, 1 + 2L) each."""
    wl = wf * np.arange(1, L + 1)
    ph = np.asarray(t, float)[:, None] * wl
    s, c = np.sin(ph), np.cos(ph)
    one, zero = np.ones((t.size, 1)), np.zeros((t.size, 1))
    Bq = np.hstack([one, s / wl, -c / wl])
    Bv = np.hstack([zero, c, s])
    Ba = np.hstack([zero, -s * wl, c * wl])
    return Bq, Bv, Ba


@dataclass(frozen=True, eq=False)
class ExcitingTrajectory:
    """An optimised periodic excitation (finite Fourier series per joint).

    Attributes
    ----------
    wf : float
        Fundamental angular frequency (rad/s).
    q0 : (n,) float
    a, b : (n, L) float
        Coefficients of :func:`fourier_trajectory`.
    cond : float
        Condition number (2-norm) of the base regressor stacked on the
        optimisation grid, at the optimum.
    cond_initial : float
        The same for the initial guess.
    t_grid : (K,) float
        The optimisation grid (s), one period.
    success : bool
    message : str
        From the optimiser.
    """

    wf: float
    q0: np.ndarray
    a: np.ndarray
    b: np.ndarray
    cond: float
    cond_initial: float
    t_grid: np.ndarray
    success: bool = True
    message: str = ""

    @property
    def period(self) -> float:
        """Period ``2 pi / wf`` (s)."""
        return 2 * np.pi / self.wf

    @property
    def n_harmonics(self) -> int:
        return int(self.a.shape[1])

    def sample(self, t):
        """``q, qd, qdd`` (..., n) at times ``t`` (...,) (s)."""
        return fourier_trajectory(t, self.q0, self.a, self.b, self.wf)


def _limits(robot: Robot, qlim, vlim, alim, margin):
    n = robot.n
    ql = np.clip(robot.qlim, -np.pi, np.pi) if qlim is None else np.asarray(qlim, float)
    if ql.shape != (2, n) or not np.all(np.isfinite(ql)) or np.any(ql[0] >= ql[1]):
        raise InputError(f"expected finite qlim of shape (2, {n}) with lower < upper, got {ql.shape}",
                         path="qlim")
    out = []
    for name, v, own in (("vlim", vlim, robot.vlim), ("alim", alim, robot.alim)):
        v = own if v is None else np.broadcast_to(np.asarray(v, float), (n,))
        if v.shape != (n,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise InputError(f"expected finite positive {name} for every joint (the robot's are "
                             f"{np.array2string(own)}; pass {name}=...)", path=name)
        out.append(v.astype(float))
    if not 0 <= margin < 0.5:
        raise InputError(f"expected 0 <= margin < 0.5, got {margin}", path="margin")
    mid, half = ql.mean(0), 0.5 * (ql[1] - ql[0]) * (1 - 2 * margin)
    return mid - half, mid + half, out[0] * (1 - margin), out[1] * (1 - margin)


def exciting_trajectory(robot: Robot, base: BaseParameters, rng: np.random.Generator,
                        n_harmonics: int = 5, period: float = 10.0, n_grid: int | None = None,
                        n_constraint: int | None = None, qlim=None, vlim=None, alim=None,
                        margin: float = 0.02, maxiter: int = 100, method: str = "SLSQP",
                        x0=None) -> ExcitingTrajectory:
    """Optimise a Fourier-series excitation for a well-conditioned base regressor.

    Minimises ``log cond(W)``, ``W`` the base regressor stacked over ``n_grid``
    samples of one period, over the offsets ``q0`` and coefficients ``a, b``
    (``n (2 L + 1)`` unknowns), subject to the joint limits on a grid of
    ``n_constraint`` samples: ``qlim`` for ``q``, ``|qd| <= vlim``,
    ``|qdd| <= alim``, each tightened by ``margin`` (a fraction of the half
    range / of the limit) so that the limits also hold between the grid
    points.  ``q, qd, qdd`` are linear in the unknowns, so the constraints are
    linear with exact Jacobians; the objective's gradient is by finite
    differences.

    Parameters
    ----------
    robot : Robot
    base : BaseParameters
        From :func:`base_parameters` for the same robot.
    rng : np.random.Generator
        Draws the initial guess (random coefficients decaying as ``1 / l``,
        scaled into the limits).
    n_harmonics : int
        ``L``.
    period : float
        ``2 pi / wf`` (s).  Also the length of the excitation repeated in an experiment.
    n_grid, n_constraint : int, optional
        Samples per period for the objective (default ``max(4 p / n, 10 L)``
        rounded, so the stacked base regressor is tall) and for the
        constraints (default ``40 L``).
    qlim : (2, n) array_like, optional
        Default the robot's (infinite limits clipped to +-pi).
    vlim, alim : float or (n,) array_like, optional
        Default the robot's; required when those are infinite.
    margin : float
        Fraction by which every limit is tightened.
    maxiter : int
    method : {"SLSQP", "trust-constr"}
        SLSQP (default) handles the thousands of linear constraints far faster
        (planar 2R, L = 3: 0.15 s against 39 s for trust-constr, which also
        ran out of evaluations).
    x0 : (n (2 L + 1),) array_like, optional
        Initial ``[q0, a (n, L), b (n, L)]`` flattened joint-major; default random.

    Returns
    -------
    ExcitingTrajectory
        The optimum, or the best feasible point found (``success`` False when
        the optimiser did not converge; the limits hold either way, having
        been enforced by the constraints and checked on the constraint grid).
    """
    n = robot.n
    L = int(n_harmonics)
    if L < 1:
        raise InputError(f"expected n_harmonics >= 1, got {n_harmonics}", path="n_harmonics")
    if not (np.isfinite(period) and period > 0):
        raise InputError(f"expected period > 0 s, got {period}", path="period")
    if method not in ("SLSQP", "trust-constr"):
        raise InputError(f"expected method 'SLSQP' or 'trust-constr', got {method!r}", path="method")
    lo, hi, vmax, amax = _limits(robot, qlim, vlim, alim, margin)
    wf = 2 * np.pi / period
    b_n = base.n_base
    K = int(n_grid) if n_grid is not None else max(int(np.ceil(4 * b_n / n)), 10 * L)
    Kc = int(n_constraint) if n_constraint is not None else 40 * L
    t_obj = np.arange(K) * (period / K)
    t_con = np.arange(Kc) * (period / Kc)
    Bq, Bv, Ba = _fourier_basis(t_obj, L, wf)
    Cq, Cv, Ca = _fourier_basis(t_con, L, wf)
    nv = 1 + 2 * L

    def unpack(x):
        x = x.reshape(n, nv)
        return x[:, 0], x[:, 1:1 + L], x[:, 1 + L:]

    def pack(q0, a, b):
        return np.concatenate([np.asarray(q0)[:, None], a, b], axis=1).reshape(-1)

    def states(x, B3):
        X = x.reshape(n, nv)
        return tuple(Bm @ X.T for Bm in B3)                      # (K, n) each

    def log_cond(x, exact=False):
        q, qd, qdd = states(x, (Bq, Bv, Ba))
        W = base_regressor(robot, base, q, qd, qdd).reshape(-1, b_n)
        if not exact:
            # Eigenvalues of the Gram matrix (4x faster than an SVD of W); accurate to
            # ~eps cond^2 relative, so only used while cond < 1e4.
            ev = np.linalg.eigvalsh(W.T @ W)
            if ev[0] > 1e-8 * ev[-1]:
                return float(0.5 * np.log(ev[-1] / ev[0]))
        s = np.linalg.svd(W, compute_uv=False)
        if not s[-1] > 0:
            return 50.0
        return float(np.log(s[0] / s[-1]))

    # Linear constraints G x <= h on the constraint grid, per joint (block-diagonal).
    blocks, rhs = [], []
    for B, lim_lo, lim_hi in ((Cq, lo, hi), (Cv, -vmax, vmax), (Ca, -amax, amax)):
        Gj = np.zeros((2 * Kc * n, n * nv))
        hj = np.zeros(2 * Kc * n)
        for j in range(n):
            r = slice(2 * Kc * j, 2 * Kc * (j + 1))
            Gj[r, j * nv:(j + 1) * nv] = np.vstack([B, -B])
            hj[r] = np.concatenate([np.full(Kc, lim_hi[j]), np.full(Kc, -lim_lo[j])])
        blocks.append(Gj)
        rhs.append(hj)
    G, h = np.vstack(blocks), np.concatenate(rhs)

    def feasible_scale(q0, a, b):
        """Largest s <= 1 with q0 + s (q - q0), s qd, s qdd inside the limits on the grid."""
        x = pack(q0, a, b)
        qq, vv, aa = states(x, (Cq, Cv, Ca))
        dq = qq - q0
        with np.errstate(divide="ignore", invalid="ignore"):
            sq = np.where(dq > 0, (hi - q0) / dq, np.where(dq < 0, (lo - q0) / dq, np.inf)).min()
            sv = (vmax / np.abs(vv).max(0)).min()
            sa = (amax / np.abs(aa).max(0)).min()
        return min(1.0, sq, sv, sa)

    if x0 is None:
        q0 = 0.5 * (lo + hi)
        decay = 1.0 / np.arange(1, L + 1)
        a = rng.standard_normal((n, L)) * decay
        b = rng.standard_normal((n, L)) * decay
        s = feasible_scale(q0, a, b)
        x_init = pack(q0, 0.9 * s * a, 0.9 * s * b)
    else:
        x_init = np.asarray(x0, dtype=float).reshape(-1)
        if x_init.size != n * nv:
            raise InputError(f"expected x0 of {n * nv} numbers, got {x_init.size}", path="x0")
        if np.any(G @ x_init > h + 1e-9):
            raise InputError("the initial guess violates the limits", path="x0")
    htol = 1e-9 * max(1.0, float(np.abs(h).max()))

    def feasible(x):
        return bool(np.max(G @ x - h) <= htol)

    from threadpoolctl import threadpool_limits

    # Small dense linear algebra: BLAS threads only contend here (SVDs measured 4x slower
    # with 2 threads than with 1 on a shared 2-core machine).
    with threadpool_limits(1):
        f0 = log_cond(x_init, True)
        if method == "SLSQP":
            res = scipy.optimize.minimize(
                log_cond, x_init, method="SLSQP",
                constraints=[{"type": "ineq", "fun": lambda x: h - G @ x, "jac": lambda x: -G}],
                options={"maxiter": int(maxiter), "ftol": 1e-6})
        else:
            res = scipy.optimize.minimize(
                log_cond, x_init, method="trust-constr",
                constraints=[scipy.optimize.LinearConstraint(G, -np.inf, h)],
                options={"maxiter": int(maxiter)})
        x = res.x
        if not feasible(x):
            # SLSQP may end marginally outside the linear constraints: scale back inside.
            q0_, a_, b_ = unpack(x)
            s = feasible_scale(q0_, a_, b_)
            x = pack(q0_, s * a_, s * b_)
        f = log_cond(x, True) if np.all(np.isfinite(x)) else np.inf
        if not (f <= f0 and feasible(x)):
            x, f = x_init, f0                      # keep the (feasible) initial guess
    q0, a, b = unpack(x)
    return ExcitingTrajectory(wf=wf, q0=q0.copy(), a=a.copy(), b=b.copy(), cond=float(np.exp(f)),
                              cond_initial=float(np.exp(f0)), t_grid=t_obj, success=bool(res.success),
                              message=str(res.message))


# ---------------------------------------------------------------------------
# Derivatives of measured positions
# ---------------------------------------------------------------------------
def joint_derivatives(q, dt: float, method: str = "butter", cutoff: float | None = None,
                      order: int = 4, window: int | None = None, polyorder: int = 4):
    """Filtered positions, velocities and accelerations from sampled positions.

    Parameters
    ----------
    q : (T, n) array_like
        Measured joint positions at uniform times ``k dt`` (rad or m).
    dt : float
        Sample time (s).
    method : {"butter", "savgol", "fourier"}
        * ``"butter"``: zero-phase Butterworth low-pass of ``order`` at
          ``cutoff`` Hz (``scipy.signal.filtfilt``, so the gain is the square
          of the filter's and there is no delay), then second-order central
          differences (``np.gradient``, one-sided at the ends).
        * ``"savgol"``: Savitzky-Golay smoothing and derivative filters of
          ``polyorder`` over ``window`` samples.
        * ``"fourier"``: for a periodic record covering a whole number of
          periods: an ideal low-pass at ``cutoff`` Hz and exact
          differentiation in the frequency domain.  Exact (to round-off) for
          noise-free band-limited signals such as :func:`fourier_trajectory`.
    cutoff : float
        Hz; required for "butter" and "fourier".  Choose it above the
        excitation's highest harmonic and well below the Nyquist frequency.
    window : int, optional
        Odd window length for "savgol" (default about ``0.05 s``).

    Returns
    -------
    q_f, qd, qdd : (T, n) ndarray
        End samples are less accurate for "butter" (about ``3 / cutoff`` seconds
        at each end) and "savgol" (half a window): trim them.
    """
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[0] < 8:
        raise InputError(f"expected q of shape (T, n) with T >= 8, got {q.shape}", path="q")
    if not (np.isfinite(dt) and dt > 0):
        raise InputError(f"expected dt > 0 s, got {dt}", path="dt")
    T = q.shape[0]
    nyq = 0.5 / dt
    if method in ("butter", "fourier"):
        if cutoff is None or not (0 < cutoff < nyq):
            raise InputError(f"expected 0 < cutoff < {nyq:g} Hz (Nyquist), got {cutoff}", path="cutoff")
    if method == "butter":
        bb, aa = scipy.signal.butter(int(order), cutoff / nyq)
        # Odd extension over ~3 filter time constants (3 / cutoff s): SciPy's default
        # (3 * order samples) leaves start-up transients far into the record.
        pad = min(T - 1, max(3 * len(aa), int(np.ceil(3.0 / (cutoff * dt)))))
        qf = scipy.signal.filtfilt(bb, aa, q, axis=0, padtype="odd", padlen=pad)
        qd = np.gradient(qf, dt, axis=0)
        qdd = np.gradient(qd, dt, axis=0)
        # second differences directly (less smoothing than gradient of gradient) in the interior
        qdd[1:-1] = (qf[2:] - 2 * qf[1:-1] + qf[:-2]) / (dt * dt)
        return qf, qd, qdd
    if method == "savgol":
        w = int(window) if window is not None else max(polyorder + 3, int(round(0.05 / dt)) | 1)
        if w % 2 == 0 or w <= polyorder or w > T:
            raise InputError(f"expected an odd window > polyorder ({polyorder}) and <= {T}, got {w}",
                             path="window")
        kw = dict(window_length=w, polyorder=int(polyorder), delta=dt, axis=0, mode="interp")
        return (scipy.signal.savgol_filter(q, deriv=0, **kw), scipy.signal.savgol_filter(q, deriv=1, **kw),
                scipy.signal.savgol_filter(q, deriv=2, **kw))
    if method == "fourier":
        F = np.fft.rfft(q, axis=0)
        f = np.fft.rfftfreq(T, dt)
        F[f > cutoff] = 0.0
        jw = 2j * np.pi * f[:, None]
        if T % 2 == 0:
            jw[-1] = 0.0                      # the Nyquist bin has no well-defined derivative
        return (np.fft.irfft(F, T, axis=0), np.fft.irfft(jw * F, T, axis=0),
                np.fft.irfft(jw * jw * F, T, axis=0))
    raise InputError(f"expected method 'butter', 'savgol' or 'fourier', got {method!r}", path="method")


# ---------------------------------------------------------------------------
# Least squares
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Estimate:
    """A least-squares estimate of the base parameters.

    Attributes
    ----------
    pi_base : (b,) float
        Estimated base parameters.
    cov : (b, b) float
        Their covariance ``sigma^2 (W^T S W)^-1`` (``S`` the row weights).
    sigma2 : float
        Weighted residual variance ``r^T S r / (rows - b)`` (1 expected for
        weights that are the inverse noise variances).
    joint_sigma : (n,) float
        Residual standard deviation per joint (N m or N), unweighted.
    weights : (n,) float
        The per-joint weights used (ones for ordinary least squares).
    cond : float
        Condition number of the weighted stacked regressor.
    dof : int
        Rows minus ``b``.
    """

    pi_base: np.ndarray
    cov: np.ndarray
    sigma2: float
    joint_sigma: np.ndarray
    weights: np.ndarray
    cond: float
    dof: int

    @property
    def std(self) -> np.ndarray:
        """(b,) standard deviations of the base parameters."""
        return np.sqrt(np.diag(self.cov))

    @property
    def relative_std(self) -> np.ndarray:
        """(b,) ``std / |pi_base|`` (inf where the estimate is zero)."""
        with np.errstate(divide="ignore"):
            return self.std / np.abs(self.pi_base)


def _tall_qr_r(M, chunk: int = 2048):
    """R factor of a tall matrix by a one-level TSQR: QR of row blocks, then of their stacked R's.

    Same R as one Householder QR up to row signs; measured 2-5x faster for (60000, 53)
    (the blocks stay in cache), single-threaded BLAS being the fastest for these shapes.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        if M.shape[0] <= 2 * chunk:
            return np.linalg.qr(M, mode="r")
        Rs = [np.linalg.qr(M[i:i + chunk], mode="r") for i in range(0, M.shape[0], chunk)]
        return np.linalg.qr(np.vstack(Rs), mode="r")


def _wls(Wb, tau, w, mask=None):
    """Weighted LS of stacked (T, n, b), (T, n) with per-joint weights w (n,) and a row mask (T, n).

    One Householder QR of the augmented ``[A | y]`` (R factor only, no Q formed):
    ``R_aug = [[R, c], [0, rho]]`` gives ``x = R^-1 c`` and the residual norm ``|rho|``.
    Masked-out rows (0) are zeroed, which removes them from the fit.
    """
    T, n, b = Wb.shape
    keep = np.ones((T, n)) if mask is None else np.asarray(mask, float)
    rows = int(keep.sum())
    dof = rows - b
    if dof <= 0:
        raise InputError(f"expected more rows ({rows}) than base parameters ({b})", path="tau")
    sw = np.sqrt(w)[None, :] * keep
    M = np.empty((T, n, b + 1))
    M[..., :b] = Wb * sw[..., None]
    M[..., b] = tau * sw
    Ra = _tall_qr_r(M.reshape(-1, b + 1))
    R, c = Ra[:b, :b], Ra[:b, b]
    s = np.linalg.svd(R, compute_uv=False)
    if not s[-1] > s[0] * 1e-13:
        raise NumericalError(f"the stacked base regressor is rank deficient (condition number "
                             f"{s[0] / max(s[-1], 1e-300):.3g}): the trajectory does not excite "
                             "every base parameter")
    x = scipy.linalg.solve_triangular(R, c)
    sigma2 = float(Ra[b, b] ** 2 / dof)
    Rinv = scipy.linalg.solve_triangular(R, np.eye(b))
    cov = sigma2 * (Rinv @ Rinv.T)
    res = (tau - Wb @ x) * keep
    kept = np.maximum(keep.sum(axis=0), 1.0)
    js = np.sqrt(np.sum(res * res, axis=0) / np.maximum(kept - b / n, 1.0))
    return x, cov, sigma2, js, float(s[0] / s[-1]), dof


def estimate(Wb, tau, weighting: str | None = None, weights=None, mask=None) -> Estimate:
    """Ordinary or weighted least squares of the base parameters.

    Parameters
    ----------
    Wb : (T, n, b) array_like
        The base regressor at ``T`` samples.
    tau : (T, n) array_like
        Measured joint torques (N m or N).
    weighting : {None, "ols", "joint"}
        ``None`` / ``"ols"``: ordinary least squares (unless ``weights`` is
        given).  ``"joint"``: two-step weighted least squares (Gautier): an
        ordinary fit, then weights ``1 / sigma_j^2`` from each joint's
        residual variance, and the weighted fit.
    weights : (n,) array_like, optional
        Fixed per-joint weights, e.g. ``1 / sigma_j^2`` when the torque noise is known.
    mask : (T, n) bool array_like, optional
        Rows to use (default all).

    Returns
    -------
    Estimate
        With ``cov = sigma^2 (W^T S W)^-1``, ``sigma^2`` from the weighted residuals.
    """
    Wb = np.asarray(Wb, dtype=float)
    tau = np.asarray(tau, dtype=float)
    if Wb.ndim != 3 or tau.shape != Wb.shape[:2]:
        raise InputError(f"expected Wb (T, n, b) and tau (T, n), got {Wb.shape} and {tau.shape}", path="tau")
    if not (np.all(np.isfinite(Wb)) and np.all(np.isfinite(tau))):
        raise InputError("expected finite numbers, got NaN or inf", path="tau")
    n = Wb.shape[1]
    if weights is not None:
        w = np.broadcast_to(np.asarray(weights, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise InputError("expected positive finite weights", path="weights")
    elif weighting in (None, "ols"):
        w = np.ones(n)
    elif weighting == "joint":
        js = _wls(Wb, tau, np.ones(n), mask)[3]
        if np.any(js <= 0):
            raise NumericalError("a joint's residual is zero: weights 1 / sigma^2 undefined (noise-free data?)")
        w = 1.0 / js**2
    else:
        raise InputError(f"expected weighting None, 'ols' or 'joint', got {weighting!r}", path="weighting")
    x, cov, s2, js, cond, dof = _wls(Wb, tau, w, mask)
    return Estimate(pi_base=x, cov=cov, sigma2=s2, joint_sigma=js, weights=w, cond=cond, dof=dof)


def identify(robot: Robot, base: BaseParameters, q_meas, tau_meas, dt: float, method: str = "butter",
             cutoff: float | None = None, trim: int = 0, weighting: str | None = "joint",
             filter_torque: bool = False, min_speed: float = 0.0, **filt):
    """Estimate base parameters from measured positions and torques.

    Positions are filtered and differentiated by :func:`joint_derivatives`,
    the base regressor is evaluated at the filtered states, ``trim`` samples
    are dropped at each end (filter start-up), and :func:`estimate` fits.

    Parameters
    ----------
    robot : Robot
        The kinematic model (its inertias are not used).
    base : BaseParameters
    q_meas, tau_meas : (T, n) array_like
        Measured positions (rad or m) and torques (N m or N) at times ``k dt``.
    dt : float
        Sample time (s).
    method, cutoff, **filt
        Passed to :func:`joint_derivatives`.
    trim : int
        Samples dropped at each end.
    weighting : {None, "ols", "joint"}
    filter_torque : bool
        Pass the torques through the same low-pass as the positions
        ("parallel filtering", Gautier 1997).  Needed for closed-loop data:
        the applied torque then carries the feedback's response to sensor
        noise, high-frequency content whose accelerations the position
        filter removes, which would bias the fit.

    Returns
    -------
    Estimate
    """
    q_meas = np.asarray(q_meas, dtype=float)
    tau_meas = np.asarray(tau_meas, dtype=float)
    if q_meas.shape != tau_meas.shape:
        raise InputError(f"expected q_meas and tau_meas of the same shape, got {q_meas.shape} and "
                         f"{tau_meas.shape}", path="tau_meas")
    q, qd, qdd = joint_derivatives(q_meas, dt, method=method, cutoff=cutoff, **filt)
    if filter_torque:
        tau_meas = joint_derivatives(tau_meas, dt, method=method, cutoff=cutoff, **filt)[0]
    trim = int(trim)
    if trim < 0 or 2 * trim >= q.shape[0]:
        raise InputError(f"expected 0 <= trim < {q.shape[0] // 2}, got {trim}", path="trim")
    sl = slice(trim, q.shape[0] - trim)
    Wb = base_regressor(robot, base, q[sl], qd[sl], qdd[sl])
    if not (np.isfinite(min_speed) and min_speed >= 0):
        raise InputError(f"expected min_speed >= 0, got {min_speed}", path="min_speed")
    mask = np.abs(qd[sl]) >= min_speed if min_speed > 0 else None
    return estimate(Wb, tau_meas[sl], weighting=weighting, mask=mask)


def predict_torque(robot: Robot, base: BaseParameters, pi_base, q, qd, qdd) -> np.ndarray:
    """Torques ``Y_base(q, qd, qdd) @ pi_base``: (..., n) x 3 -> (..., n) (N m or N)."""
    pi_base = np.asarray(pi_base, dtype=float)
    if pi_base.shape != (base.n_base,):
        raise InputError(f"expected pi_base of shape ({base.n_base},), got {pi_base.shape}", path="pi_base")
    return base_regressor(robot, base, q, qd, qdd) @ pi_base


# ---------------------------------------------------------------------------
# Physically consistent full parameters
# ---------------------------------------------------------------------------
def pseudo_inertia(phi) -> np.ndarray:
    """The 4 x 4 pseudo-inertia ``J = [[Sigma, h], [h^T, m]]`` of link parameters.

    Parameters
    ----------
    phi : (..., 10) array_like
        ``[m, h (3), Ixx, Ixy, Ixz, Iyy, Iyz, Izz]`` about the link-frame
        origin (the first 10 of a link's 13 regressor parameters).

    Returns
    -------
    (..., 4, 4) ndarray
        ``Sigma = tr(I_o) / 2 * 1 - I_o`` (the second moment of the mass
        distribution).  A link is physically consistent (positive mass, a
        positive-definite inertia about the COM satisfying the triangle
        inequalities) exactly when ``J`` is positive definite (Wensing, Kim &
        Slotine 2017).
    """
    phi = np.asarray(phi, dtype=float)
    m, h = phi[..., 0], phi[..., 1:4]
    xx, xy, xz, yy, yz, zz = (phi[..., k] for k in range(4, 10))
    I = np.stack([np.stack([xx, xy, xz], -1), np.stack([xy, yy, yz], -1), np.stack([xz, yz, zz], -1)], -2)
    S = 0.5 * np.trace(I, axis1=-2, axis2=-1)[..., None, None] * np.eye(3) - I
    J = np.zeros(phi.shape[:-1] + (4, 4))
    J[..., :3, :3] = S
    J[..., :3, 3] = h
    J[..., 3, :3] = h
    J[..., 3, 3] = m
    return J


def _phi_of_J(J):
    S, h, m = J[..., :3, :3], J[..., :3, 3], J[..., 3, 3]
    I = np.trace(S, axis1=-2, axis2=-1)[..., None, None] * np.eye(3) - S
    return np.concatenate([m[..., None], h, I[..., 0, 0:3], I[..., 1, 1:3], I[..., 2, 2:3]], axis=-1)


_TRIU = np.triu_indices(4, 1)


def _log_cholesky(J):
    """theta (n, 10): J = U U^T, U upper triangular, diag(U) = exp(theta[:4]), theta[4:] the rest."""
    P = np.eye(4)[::-1]
    L = np.linalg.cholesky(P @ J @ P)                  # P J P = L L^T  =>  J = (P L P)(P L P)^T
    U = P @ L @ P
    d = np.log(np.diagonal(U, axis1=-2, axis2=-1))
    return np.concatenate([d, U[..., _TRIU[0], _TRIU[1]]], axis=-1)


def _J_of_theta(th):
    U = np.zeros(th.shape[:-1] + (4, 4))
    i = np.arange(4)
    U[..., i, i] = np.exp(th[..., :4])
    U[..., _TRIU[0], _TRIU[1]] = th[..., 4:]
    return U @ np.swapaxes(U, -1, -2)


@dataclass(eq=False)
class PhysicalFit:
    """A physically consistent full parameter vector matching an estimate.

    Attributes
    ----------
    pi : (13 n,) float
        Standard parameters (ordering of :mod:`armtrack.robot.regressor`);
        every link's pseudo-inertia positive definite, motor inertia and
        friction non-negative.
    mahalanobis : float
        ``sqrt((K pi - pi_hat)^T cov^-1 (K pi - pi_hat))``: how far the
        consistent parameters are from the unconstrained estimate in its own
        standard deviations (about ``sqrt(b)`` is what noise alone gives).
    min_eig : (n,) float
        Smallest eigenvalue of each link's pseudo-inertia.
    success : bool
    message : str
    """

    pi: np.ndarray
    mahalanobis: float
    min_eig: np.ndarray
    success: bool
    message: str


def _prior_scale(prior) -> np.ndarray:
    """Prior standard deviation per parameter at ``prior_weight = 1``: ``|prior|``, floored at 1e-3 of the largest."""
    return np.maximum(np.abs(prior), 1e-3 * max(float(np.max(np.abs(prior))), 1e-12))


def prior_fit(base: BaseParameters, est: Estimate, prior_pi, prior_weight: float = 1.0) -> np.ndarray:
    """Full parameters from an estimate of (some) base combinations and a Gaussian prior, in closed form.

    The objective of :func:`physical_fit` without its consistency constraint::

        |C^-1 (K pi - pi_hat)|^2 + prior_weight^2 |(pi - pi_prior) / scale|^2

    (``C C^T`` the estimate's covariance, ``scale`` = ``|pi_prior|`` floored at
    1e-3 of its largest entry), i.e. the posterior mean of ``pi`` under the
    prior ``N(pi_prior, diag(scale / prior_weight)^2)`` and the estimate as a
    Gaussian measurement of ``K pi``.  Linear least squares, so it always
    converges and costs one small QR.  Useful when ``base`` comes from
    :func:`base_parameters_from` on data that excite only some combinations
    (the prior then fixes the others) and many fits are needed.

    Parameters
    ----------
    base : BaseParameters
        Its ``K`` maps ``pi`` to the estimated combinations.
    est : Estimate
        From :func:`estimate` with that ``base``.
    prior_pi : (13 n,) array_like
    prior_weight : float
        Inverse relative standard deviation of the prior (> 0).

    Returns
    -------
    (13 n,) ndarray
        Standard parameters; not necessarily physically consistent.
    """
    p = base.n_params
    prior = np.asarray(prior_pi, dtype=float)
    if prior.shape != (p,):
        raise InputError(f"expected prior_pi of shape ({p},), got {prior.shape}", path="prior_pi")
    if not (np.isfinite(prior_weight) and prior_weight > 0):
        raise InputError(f"expected prior_weight > 0, got {prior_weight}", path="prior_weight")
    if est.pi_base.shape != (base.n_base,):
        raise InputError(f"the estimate has {est.pi_base.size} parameters, the base {base.n_base}", path="est")
    Cinv = np.linalg.inv(np.linalg.cholesky(est.cov + 1e-300 * np.eye(base.n_base)))
    w = prior_weight / _prior_scale(prior)
    A = np.vstack([Cinv @ base.K, np.diag(w)])
    y = np.concatenate([Cinv @ est.pi_base, w * prior])
    return np.linalg.lstsq(A, y, rcond=None)[0]


def physical_fit(base: BaseParameters, est: Estimate, prior_pi, prior_weight: float = 1.0,
                 min_pseudo: float = 1e-10, max_nfev: int = 400) -> PhysicalFit:
    """Physically consistent parameters closest to an estimate (log-Cholesky least squares).

    Minimises, over full parameters ``pi`` with every link's pseudo-inertia
    ``J = U U^T`` (U upper triangular with positive diagonal: the
    log-Cholesky parameters of Rucker & Wensing 2022, so consistency holds by
    construction and no constrained solver is needed) and motor inertia and
    friction >= 0::

        |C^-1 (K pi - pi_hat)|^2 + prior_weight^2 |(pi - pi_prior) / scale|^2

    ``C C^T`` the estimate's covariance: the first term is the data misfit
    (equal, up to a constant, to the weighted least-squares residual), the
    second a weak Gaussian prior (a CAD model) with relative standard
    deviation ``1 / prior_weight`` on every parameter (100 % by default): it
    fixes the combinations the data cannot see and barely moves the ones it
    can, whose standard deviations are orders of magnitude smaller.  (A much
    smaller weight makes the problem ill-conditioned without changing the
    identified combinations.)

    Parameters
    ----------
    base : BaseParameters
    est : Estimate
    prior_pi : (13 n,) array_like
        The starting / prior parameters (e.g. ``pi_of`` of the nominal model);
        a link whose prior pseudo-inertia is not positive definite starts from
        it plus ``min_pseudo`` times the identity.
    prior_weight : float
        Inverse relative standard deviation of the prior.
    min_pseudo : float
        Floor of the squared diagonal of U relative to the largest eigenvalue
        of the link's prior pseudo-inertia: every fitted link is strictly
        consistent, with a margin this small.
    """
    p = base.n_params
    prior = np.asarray(prior_pi, dtype=float)
    if prior.shape != (p,):
        raise InputError(f"expected prior_pi of shape ({p},), got {prior.shape}", path="prior_pi")
    n = p // N_PER_LINK
    P = prior.reshape(n, N_PER_LINK)
    J0 = pseudo_inertia(P[:, :10])
    ev = np.linalg.eigvalsh(J0)[:, 0]
    J0 = J0 + np.maximum(min_pseudo - ev, 0.0)[:, None, None] * np.eye(4)
    th0 = _log_cholesky(J0)
    # The log-diagonal of U is bounded below (a link may sit on the boundary of
    # consistency, e.g. a prior that must lose inertia about one axis; without a
    # floor the optimiser crawls towards exp(-inf)).
    dmin = 0.5 * np.log(min_pseudo * np.linalg.eigvalsh(J0)[:, -1])
    th0[:, :4] = np.maximum(th0[:, :4], dmin[:, None] + 1e-6)
    x0 = np.concatenate([th0.reshape(-1), np.maximum(P[:, 10:], 0.0).reshape(-1)])
    Cinv = np.linalg.inv(np.linalg.cholesky(est.cov + 1e-300 * np.eye(len(est.pi_base))))
    scale = _prior_scale(prior)
    A = np.vstack([Cinv @ base.K, prior_weight * np.diag(1.0 / scale)])
    iu = np.arange(4)

    def full(x):
        J = _J_of_theta(x[:10 * n].reshape(n, 10))
        out = np.empty((n, N_PER_LINK))
        out[:, :10] = _phi_of_J(J)
        out[:, 10:] = x[10 * n:].reshape(n, 3)
        return out.reshape(-1)

    def resid(x):
        pi = full(x)
        return np.concatenate([Cinv @ (base.K @ pi - est.pi_base), prior_weight * (pi - prior) / scale])

    def jac(x):
        # d pi / d x: per link, dJ = dU U^T + U dU^T for each of the 10 entries of U
        # (times exp on the diagonal), mapped linearly to phi; friction and motor terms
        # enter directly.
        th = x[:10 * n].reshape(n, 10)
        U = np.zeros((n, 4, 4))
        U[:, iu, iu] = np.exp(th[:, :4])
        U[:, _TRIU[0], _TRIU[1]] = th[:, 4:]
        dU = np.zeros((n, 10, 4, 4))
        dU[:, iu, iu, iu] = np.exp(th[:, :4])
        dU[:, 4 + np.arange(6), _TRIU[0], _TRIU[1]] = 1.0
        dJ = dU @ np.swapaxes(U, -1, -2)[:, None] + U[:, None] @ np.swapaxes(dU, -1, -2)
        dphi = _phi_of_J(dJ)                                    # (n, 10 params, 10 phi)
        D = np.zeros((n * N_PER_LINK, len(x)))
        for i in range(n):                                      # n blocks (links), not a hot path
            D[N_PER_LINK * i:N_PER_LINK * i + 10, 10 * i:10 * i + 10] = dphi[i].T
            D[N_PER_LINK * i + 10 + np.arange(3), 10 * n + 3 * i + np.arange(3)] = 1.0
        return A @ D
    lo = np.concatenate([np.column_stack([np.repeat(dmin[:, None], 4, 1), np.full((n, 6), -np.inf)]).reshape(-1),
                         np.zeros(3 * n)])
    with np.errstate(over="ignore", invalid="ignore"):       # trial steps may overflow exp: rejected
        sol = scipy.optimize.least_squares(resid, x0, jac=jac, bounds=(lo, np.full(len(x0), np.inf)),
                                           method="trf", x_scale="jac", max_nfev=max_nfev)
    pi = full(sol.x)
    d = Cinv @ (base.K @ pi - est.pi_base)
    return PhysicalFit(pi=pi, mahalanobis=float(np.linalg.norm(d)),
                       min_eig=np.linalg.eigvalsh(pseudo_inertia(pi.reshape(n, N_PER_LINK)[:, :10]))[:, 0],
                       success=bool(sol.success), message=str(sol.message))
