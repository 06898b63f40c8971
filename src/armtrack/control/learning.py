"""Learning across repeated trials: PD-type iterative learning control (ILC)
and the "iterative PD optimisation" of seed 003 (a search over PD gains in
which every candidate runs the whole trajectory).

ILC
---
For trials k = 0, 1, ... of the same finite-horizon task, with the error
``e_k(t)`` of trial k sampled every ``dt`` (time axis first, (K, B, n)),

    u_{k+1}(t) = Q[ u_k(t) + Gamma_p(k) e_k(t + lead) + Gamma_d(k) de_k(t + lead) ]

(Arimoto's PD-type law with per-iteration ("variable") gains, as in seed
000 ref. [10]; ``Q`` an optional zero-phase low-pass Q-filter, Norrlöf &
Gunnarsson 2002; Bristow, Tharayil & Alleyne, *IEEE CSM* 2006).  For a
linear plant with lifted (lower-triangular Toeplitz) matrix ``G`` the
error of the P-type law obeys ``e_{k+1} = (I - G Gamma_p) e_k``; it decays
monotonically in the 2-norm when ``||I - G Gamma_p||_2 < 1``
(:func:`ilc_contraction`).  With ``Q`` the iteration converges (to a
non-zero error) whenever ``||Q (I - G Gamma)|| < 1``, which keeps it
bounded even where the unfiltered law would not be monotone.

* :func:`ilc_update` -- one update (pure function).
* :func:`run_ilc` -- repeat ``trial(u) -> e`` and the update.
* :func:`ilc_guarded_update` -- the update with trial rejection, per
  episode: a trial that failed (diverged) or whose error grew beyond a
  factor of the best accepted one is discarded, and learning restarts from
  the last accepted trial with the gain halved (a backtracking step on the
  learning gain; the safeguard of an ILC on a real robot).
* :class:`ILCFeedforward` (``"ilc_feedforward"``) -- a controller that plays
  a learnt joint-position table ``q_d(t) + u(t)`` on a position-commanded
  plant, so a trial is one ``simulate`` call.

Iterative PD optimisation
-------------------------
:func:`iterative_pd` evaluates candidate gain pairs ``(Kp, Td)`` in batches
(one batched simulation per batch: every candidate is an episode) and keeps
the best so far by the maximum spatial error ``w_max``.  Candidates come
from a full-factorial ``"grid"``, seeded uniform ``"random"`` sampling, or
the cross-entropy method ``"cem"`` (Rubinstein 1999; de Boer et al. 2005):
a Gaussian over the (optionally log-scaled) box is refitted to the elite
fraction of each batch.  The paper says only that "each iteration
corresponds to a new set of PD parameters"; these are our documented
choices.

Everything here is a pure learning law or search over callables: this module
runs no simulation (control/ never imports sim/).  Evaluators that run
:func:`armtrack.sim.simulate` live in :mod:`armtrack.experiments.learning_runs`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from armtrack._fused import FusedSetup
from armtrack.control import _learning_numba
from armtrack.control.base import Controller, Measurement, Reference, register
from armtrack.errors import InputError

__all__ = ["ILCParams", "ilc_gain", "ilc_update", "ilc_guarded_update", "ILCGuard", "run_ilc", "ILCResult", "q_filter", "lifted_matrix",
           "ilc_contraction", "ILCFeedforward", "ILCFeedforwardParams", "SearchSpace", "IterativePDParams",
           "IterativePDResult", "iterative_pd", "grid_candidates", "spatial_errors"]


# ---------------------------------------------------------------------------
# ILC
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ILCParams:
    """Settings of the PD-type ILC law.

    Attributes
    ----------
    gamma_p, gamma_d : gain schedule
        Scalar, (n,) or (n, n) array (the same every iteration), a sequence
        of those (entry k for iteration k, the last one repeated), or a
        callable ``k -> gain``.  ``gamma_d`` multiplies the time derivative
        of the error (units of gamma_p times s).
    dt : float
        Sample period of u and e (s).
    lead : int
        Samples by which the error leads the input (1 for a plant whose
        input acts on the next sample, the usual causal choice).
    q_cutoff : float or None
        Cut-off (Hz) of a zero-phase Butterworth Q-filter (forward-backward,
        :func:`scipy.signal.filtfilt`); None = no filter.
    q_order : int
        Butterworth order (the forward-backward pass doubles it).
    """

    gamma_p: object = 1.0
    gamma_d: object = 0.0
    dt: float = 1e-3
    lead: int = 1
    q_cutoff: float | None = None
    q_order: int = 2


def ilc_gain(schedule, k: int):
    """The gain of iteration ``k`` from a schedule (see :class:`ILCParams`)."""
    if callable(schedule):
        return np.asarray(schedule(k), float)
    if isinstance(schedule, (list, tuple)):
        return np.asarray(schedule[min(k, len(schedule) - 1)], float)
    return np.asarray(schedule, float)


def _apply_gain(g, e):
    if g.ndim == 2:
        return np.einsum("ij,...j->...i", g, e)
    return g * e


def q_filter(x, dt: float, cutoff: float | None, order: int = 2):
    """Zero-phase low-pass along axis 0 (time); identity when ``cutoff`` is None.

    Parameters
    ----------
    x : (K, ...) array
    dt : float (s); cutoff : float (Hz), below the Nyquist frequency.
    """
    if cutoff is None:
        return x
    from scipy.signal import butter, filtfilt
    nyq = 0.5 / dt
    if not (0 < cutoff < nyq):
        raise InputError(f"expected 0 < q_cutoff < {nyq:g} Hz (Nyquist), got {cutoff}", path="q_cutoff")
    b, a = butter(order, cutoff / nyq)
    padlen = min(3 * max(len(a), len(b)), x.shape[0] - 1)
    return filtfilt(b, a, x, axis=0, padlen=padlen)


def _lead(e, lead):
    if lead == 0:
        return e
    return np.concatenate([e[lead:], np.repeat(e[-1:], lead, axis=0)], axis=0)


def ilc_update(params: ILCParams, u, e, k: int = 0) -> np.ndarray:
    """One PD-type ILC update ``Q[u + Gp e(t+lead) + Gd de(t+lead)]``.

    Parameters
    ----------
    u, e : (K, ...) arrays, time first (e.g. (K, B, n))
    k : int
        Iteration index (selects the scheduled gains).

    Returns
    -------
    (K, ...) the input of trial k + 1.
    """
    u = np.asarray(u, float)
    e = np.asarray(e, float)
    if u.shape != e.shape:
        raise InputError(f"u {u.shape} and e {e.shape} must have the same shape", path="e")
    if params.lead < 0 or int(params.lead) != params.lead:
        raise InputError("expected an integer lead >= 0", path="lead")
    el = _lead(e, int(params.lead))
    gp, gd = ilc_gain(params.gamma_p, k), ilc_gain(params.gamma_d, k)
    out = u + _apply_gain(gp, el)
    if np.any(gd != 0):
        de = np.gradient(el, params.dt, axis=0) if e.shape[0] > 1 else np.zeros_like(el)
        out = out + _apply_gain(gd, de)
    return q_filter(out, params.dt, params.q_cutoff, params.q_order)


@dataclass(frozen=True, eq=False)
class ILCGuard:
    """State of :func:`ilc_guarded_update` for B episodes.

    Attributes
    ----------
    u_ok, e_ok : (K, B, ...) the last accepted trial's input and error per episode
    best : (B,) the best accepted trial score (inf before the first)
    scale : (B,) the learning-gain factor (halved at each rejection)
    """

    u_ok: np.ndarray
    e_ok: np.ndarray
    best: np.ndarray
    scale: np.ndarray

    @classmethod
    def start(cls, u0) -> "ILCGuard":
        """The guard before trial 0, whose input is ``u0`` (K, B, ...)."""
        u0 = np.asarray(u0, float)
        if u0.ndim < 2:
            raise InputError(f"u0 must be (K, B, ...), got shape {u0.shape}", path="u0")
        B = u0.shape[1]
        return cls(u0.copy(), np.zeros_like(u0), np.full(B, np.inf), np.ones(B))


def ilc_guarded_update(params: ILCParams, guard: ILCGuard, u, e, score, ok, k: int = 0,
                       reject_factor: float = 1.2):
    """:func:`ilc_update` with trial rejection, per episode.

    Trial k (input ``u``, error ``e``, both (K, B, ...)) is *accepted* for
    episode b when ``ok[b]`` (it did not fail) and ``score[b] <=
    reject_factor * best[b]`` (its error, e.g. the RMSE, grew by at most that
    factor over the best accepted trial).  An accepted trial becomes the
    base; a rejected one is discarded and the episode's gain is halved.  The
    next input is ``ilc_update`` of the base input with the base error times
    the episode's gain factor (P/D-type learning is linear in the error), so
    with every trial accepted this is exactly :func:`ilc_update`.

    Returns
    -------
    u_next : (K, B, ...) the input of trial k + 1
    guard : ILCGuard
    accepted : (B,) bool
    """
    u = np.asarray(u, float)
    e = np.asarray(e, float)
    score = np.asarray(score, float)
    ok = np.asarray(ok, bool)
    if not (np.isfinite(reject_factor) and reject_factor >= 1.0):
        raise InputError(f"reject_factor must be >= 1, got {reject_factor!r}", path="reject_factor")
    if u.shape != guard.u_ok.shape or e.shape != u.shape:
        raise InputError(f"u {u.shape} and e {e.shape} must have the guard's shape {guard.u_ok.shape}", path="u")
    B = u.shape[1]
    if score.shape != (B,) or ok.shape != (B,):
        raise InputError(f"score and ok must have shape ({B},), got {score.shape}, {ok.shape}", path="score")
    acc = ok & np.isfinite(score) & (score <= reject_factor * guard.best)
    u_ok, e_ok = guard.u_ok.copy(), guard.e_ok.copy()
    u_ok[:, acc], e_ok[:, acc] = u[:, acc], np.nan_to_num(e[:, acc])
    best = np.where(acc, np.fmin(guard.best, score), guard.best)
    scale = np.where(acc, guard.scale, 0.5 * guard.scale)
    s = scale.reshape((1, B) + (1,) * (u.ndim - 2))
    return ilc_update(params, u_ok, e_ok * s, k), ILCGuard(u_ok, e_ok, best, scale), acc


@dataclass(eq=False)
class ILCResult:
    """History of :func:`run_ilc`.

    Attributes
    ----------
    u : (K, ...) input of the last trial run
    errors : list of (K, ...) error of every trial (trial 0 first)
    norms : (trials, B) or (trials,) RMS error over time and the last axis
    max_abs : same shape, max |e| over time and the last axis
    """

    u: np.ndarray
    errors: list
    norms: np.ndarray
    max_abs: np.ndarray


def run_ilc(trial, u0, params: ILCParams, trials: int) -> ILCResult:
    """Run ``trials`` trials of ``trial(u) -> e`` with ILC updates between them.

    Parameters
    ----------
    trial : callable (K, ...) -> (K, ...)
        Runs the whole task with input table u and returns the error table
        (same shape, same sample times).
    u0 : (K, ...) input of trial 0
    """
    u = np.asarray(u0, float)
    errors, norms, mx = [], [], []
    for k in range(int(trials)):
        e = np.asarray(trial(u), float)
        errors.append(e)
        norms.append(np.sqrt(np.mean(e * e, axis=(0, -1)) if e.ndim > 1 else np.mean(e * e)))
        mx.append(np.max(np.abs(e), axis=(0, -1)) if e.ndim > 1 else np.max(np.abs(e)))
        if k < trials - 1:
            u = ilc_update(params, u, e, k)
    return ILCResult(u=u, errors=errors, norms=np.array(norms), max_abs=np.array(mx))


def lifted_matrix(markov) -> np.ndarray:
    """Lower-triangular Toeplitz matrix (K, K) of a SISO impulse response (K,).

    ``y = G u`` for ``y[j] = sum_{i <= j} markov[j - i] u[i]``; with the
    plant's one-sample delay removed (``lead = 1``) ``markov[0]`` is its
    first Markov parameter.
    """
    h = np.asarray(markov, float)
    K = len(h)
    idx = np.arange(K)[:, None] - np.arange(K)[None, :]
    return np.where(idx >= 0, h[np.clip(idx, 0, K - 1)], 0.0)


def ilc_contraction(G, gamma_p, Q=None) -> float:
    """Spectral norm ``||Q (I - G gamma_p)||_2`` of the lifted error map (< 1: monotone)."""
    G = np.asarray(G, float)
    M = np.eye(G.shape[0]) - G * float(gamma_p)
    if Q is not None:
        M = np.asarray(Q, float) @ M
    return float(np.linalg.norm(M, 2))


@dataclass(frozen=True, eq=False)
class ILCFeedforwardParams:
    """A learnt feedforward table for :class:`ILCFeedforward`.

    Attributes
    ----------
    u : (K, B, n) or (K, 1, n) array
        Correction added to the reference joint position at sample j
        (t = j * period); held beyond the table's end.
    period : float
        Sample period of the table (s), normally the control period.
    """

    u: np.ndarray
    period: float = 1e-3


@register("ilc_feedforward")
class ILCFeedforward(Controller):
    """Play ``q_d(t) + u(t)`` to a position-commanded plant (one ILC trial)."""

    command_type = "position"
    Params = ILCFeedforwardParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of ILCFeedforwardParams.
    FUSED_LAW = _learning_numba.ilc_feedforward_law
    FUSED_FIELDS = frozenset({"u", "period"})
    FUSED_REFERENCE = ("q_d",)

    @staticmethod
    def fused_setup(params: ILCFeedforwardParams, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        ILCFeedforward.init(params, robot, B, None)          # the same checks of u and period
        return FusedSetup(np.zeros((B, 1)), np.zeros((B, 0)), False)

    @staticmethod
    def fused_reference(params: ILCFeedforwardParams, r: Reference, ts, B: int, n: int) -> np.ndarray:
        """Rows ``[q_d, u(j)]`` (ns, B' , 2n) with the table index of :meth:`step`."""
        (q_d,) = r.require("q_d")
        u = np.asarray(params.u, float)
        j = np.minimum(np.rint(np.asarray(ts) / params.period).astype(np.int64), u.shape[0] - 1)
        q_d = np.asarray(q_d, float)
        q_d = q_d.reshape(len(ts), -1, n)
        Br = max(q_d.shape[1], u.shape[1])
        out = np.empty((len(ts), Br, 2 * n))
        out[:, :, :n] = q_d
        out[:, :, n:] = u[j]
        return out

    @staticmethod
    def init(params: ILCFeedforwardParams, robot, B: int, rng, inertials=None):
        u = np.asarray(params.u, float)
        if u.ndim != 3 or u.shape[2] != robot.n or u.shape[1] not in (1, B):
            raise InputError(f"expected u of shape (K, {B} or 1, {robot.n}), got {u.shape}", path="u")
        if not (params.period > 0):
            raise InputError("expected a period > 0", path="period")
        return {"u": u, "B": B}

    @staticmethod
    def step(params: ILCFeedforwardParams, state, t, meas: Measurement, ref: Reference):
        (q_d,) = ref.require("q_d")
        u = state["u"]
        j = min(int(round(t / params.period)), u.shape[0] - 1)
        return np.broadcast_to(q_d + u[j], (state["B"], u.shape[2])).copy(), state


# ---------------------------------------------------------------------------
# Iterative PD optimisation
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class SearchSpace:
    """The box of candidate gains.

    Attributes
    ----------
    kp : (lo, hi); td : (lo, hi)
    kp_log, td_log : bool
        Sample / grid the axis uniformly in log scale (needs lo > 0).
    """

    kp: tuple = (10.0, 1000.0)
    td: tuple = (0.0, 5.0)
    kp_log: bool = True
    td_log: bool = False

    def check(self):
        for nm, (lo, hi), lg in (("kp", self.kp, self.kp_log), ("td", self.td, self.td_log)):
            if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo) or (lg and lo <= 0):
                raise InputError(f"expected a finite range lo < hi{' with lo > 0 (log axis)' if lg else ''}, "
                                 f"got {(lo, hi)}", path=f"space.{nm}")

    def to_gains(self, z):
        """Unit-box coordinates (b, 2) in [0, 1] -> (kp (b,), td (b,))."""
        out = []
        for col, (lo, hi), lg in ((0, self.kp, self.kp_log), (1, self.td, self.td_log)):
            s = np.clip(z[:, col], 0.0, 1.0)
            out.append(np.exp(np.log(lo) + s * (np.log(hi) - np.log(lo))) if lg else lo + s * (hi - lo))
        return out[0], out[1]


@dataclass(frozen=True)
class IterativePDParams:
    """Settings of :func:`iterative_pd`.

    Attributes
    ----------
    iterations : int
        Number of candidates (the paper: 90).
    strategy : {"cem", "random", "grid"}
    batch : int
        Candidates per batched evaluation (CEM: per generation).  ``grid``
        and ``random`` may use ``batch = iterations`` (one simulation).
    space : SearchSpace
    grid_shape : (n_kp, n_td) with product = iterations (grid only)
    grid_order : {"shuffled", "raster"}
    elite_frac : float (CEM)
    smoothing : float in (0, 1] (CEM: weight of the new mean / std)
    min_std : float (CEM: floor of the std in unit-box coordinates)
    """

    iterations: int = 90
    strategy: str = "cem"
    batch: int = 10
    space: SearchSpace = field(default_factory=SearchSpace)
    grid_shape: tuple = (10, 9)
    grid_order: str = "shuffled"
    elite_frac: float = 0.3
    smoothing: float = 0.8
    min_std: float = 0.1


def grid_candidates(params: IterativePDParams, rng: np.random.Generator) -> np.ndarray:
    """Full-factorial grid (n_kp * n_td, 2) in unit-box coordinates (ends included).

    ``grid_order="shuffled"`` permutes it with ``rng`` so that the
    best-so-far curve is not an artefact of the raster order.
    """
    nk, nt = params.grid_shape
    ax = [np.linspace(0.0, 1.0, m) if m > 1 else np.array([0.5]) for m in (nk, nt)]
    g = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 2)
    if params.grid_order == "shuffled":
        g = g[rng.permutation(len(g))]
    elif params.grid_order != "raster":
        raise InputError(f"expected grid_order 'shuffled' or 'raster', got {params.grid_order!r}",
                         path="grid_order")
    return g


@dataclass(eq=False)
class IterativePDResult:
    """Record of an iterative PD optimisation: arrays over iterations i = 1..I, in evaluation order.

    Attributes
    ----------
    kp, td : (I,) candidate gains
    w_max : (I,) the candidate's max spatial error (inf if it diverged)
    mean_abs : (I,) its mean spatial error
    best_index : (I,) index of the best candidate among the first i
    best_w_max : (I,) non-increasing best-so-far w_max
    time_s : (I,) wall time from the start until the batch holding
        candidate i was evaluated (s)
    batch_of : (I,) batch number of each candidate
    extra : dict of (I, ...) arrays returned by the evaluator
    """

    kp: np.ndarray
    td: np.ndarray
    w_max: np.ndarray
    mean_abs: np.ndarray
    best_index: np.ndarray
    best_w_max: np.ndarray
    time_s: np.ndarray
    batch_of: np.ndarray
    extra: dict

    def best_at(self, iteration: int) -> dict:
        """The best-so-far candidate after ``iteration`` (1-based) candidates."""
        i = int(iteration) - 1
        j = int(self.best_index[i])
        return {"iteration": int(iteration), "kp": float(self.kp[j]), "td": float(self.td[j]),
                "max_error_m": float(self.w_max[j]), "mean_abs_error_m": float(self.mean_abs[j]),
                "time_s": float(self.time_s[i]), "candidate": j + 1}


def iterative_pd(evaluate, params: IterativePDParams, rng: np.random.Generator) -> IterativePDResult:
    """Search PD gains; every candidate runs the whole trajectory.

    Parameters
    ----------
    evaluate : callable (kp (b,), td (b,)) -> dict
        One batched evaluation; returns at least ``"w_max"`` (b,) and
        ``"mean_abs"`` (b,) (non-finite = diverged), optionally more (b, ...)
        arrays kept in ``extra``.
    params : IterativePDParams
    rng : numpy Generator (the only randomness)

    Returns
    -------
    IterativePDResult
    """
    params.space.check()
    I = int(params.iterations)
    if I < 1 or params.batch < 1:
        raise InputError("expected iterations >= 1 and batch >= 1", path="iterations")
    if params.strategy == "grid" and int(np.prod(params.grid_shape)) != I:
        raise InputError(f"grid_shape {params.grid_shape} does not hold {I} candidates", path="grid_shape")
    if params.strategy not in ("cem", "random", "grid"):
        raise InputError(f"unknown strategy {params.strategy!r}; valid: cem, random, grid", path="strategy")
    t0 = time.perf_counter()
    zs, ws, ms, ts, bo, extra = [], [], [], [], [], {}
    grid = None
    mu = sd = None
    done, nb_ = 0, 0
    while done < I:
        b = min(params.batch, I - done)
        if params.strategy == "grid":
            if grid is None:
                grid = grid_candidates(params, rng)
            z = grid[done:done + b]
        elif params.strategy == "random" or (params.strategy == "cem" and mu is None):
            z = rng.uniform(size=(b, 2))
        else:
            z = np.clip(mu + sd * rng.standard_normal((b, 2)), 0.0, 1.0)
        kp, td = params.space.to_gains(z)
        res = evaluate(kp, td)
        w = np.asarray(res["w_max"], float).reshape(b)
        m = np.asarray(res["mean_abs"], float).reshape(b)
        w = np.where(np.isfinite(w), w, np.inf)
        for k, v in res.items():
            if k not in ("w_max", "mean_abs"):
                extra.setdefault(k, []).append(np.asarray(v))
        zs.append(z)
        ws.append(w)
        ms.append(m)
        ts.append(np.full(b, time.perf_counter() - t0))
        bo.append(np.full(b, nb_))
        if params.strategy == "cem":
            n_el = max(2, int(np.ceil(params.elite_frac * b)))
            Zall, Wall = np.concatenate(zs), np.concatenate(ws)
            # Elites among everything seen so far: the best candidates are never forgotten.
            el = Zall[np.argsort(Wall, kind="stable")[:n_el]]
            new_mu, new_sd = el.mean(0), np.maximum(el.std(0), params.min_std)
            a = params.smoothing
            if mu is None:
                mu, sd = new_mu, new_sd
            else:
                mu, sd = a * new_mu + (1 - a) * mu, a * new_sd + (1 - a) * sd
        done += b
        nb_ += 1
    Z = np.concatenate(zs)
    W = np.concatenate(ws)
    kp, td = params.space.to_gains(Z)
    best_idx = np.empty(I, int)
    best_w = np.empty(I)
    j = 0
    for i in range(I):
        if W[i] < W[j]:
            j = i
        best_idx[i], best_w[i] = j, W[j]
    return IterativePDResult(kp=kp, td=td, w_max=W, mean_abs=np.concatenate(ms), best_index=best_idx,
                             best_w_max=best_w, time_s=np.concatenate(ts), batch_of=np.concatenate(bo),
                             extra={k: np.concatenate(v) for k, v in extra.items()})


def spatial_errors(p_d, p) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``w = ||p_d - p||`` over samples: (w (S, B), w_max (B,), mean (B,)) for p_d (S, B', 3), p (S, B, 3)."""
    w = np.linalg.norm(np.asarray(p_d) - np.asarray(p), axis=-1)
    return w, w.max(axis=0), w.mean(axis=0)
