"""Rao-Blackwellised particle filter: armtrack against Stone Soup, same problem, same run.

Problem: the one of ``benchmarks/imm.py``, imported from it, so truth,
measurements, prior and models are the same objects.  A point target sampled
at dt = 1/30 s moves at constant velocity, accelerates at 3 m/s^2 in a fixed
direction for 1.5 s (steps 91-135 of 300, t = 3.0-4.5 s), then moves at
constant velocity again.  Its 3-D position is measured with N(0, (2 mm)^2 I).
There are two modes, CV (white-acceleration density q = 0.002 m^2 s^-3) and CA
(white-jerk density q = 5 m^2 s^-5), switching by the Markov chain
Pi = [[0.99, 0.01], [0.03, 0.97]] (Pi[i, j] = P(mode j at k | mode i at
k-1)).  The initial mode probabilities are uniform, the prior is N(m0, P0) at
t = 0, and the first measurement is at t = dt.  Episode b of a batch has its
own measurement noise on the same trajectory.

The estimators:

* armtrack ``RaoBlackwellPF`` (``armtrack.estimation.rbpf``, the mixture
  Kalman filter of Chen & Liu 2000).  Each particle samples the *mode
  sequence* and carries a Kalman filter (mean, covariance) for the 9-D
  kinematics, so the continuous state is integrated out exactly.  The mode is
  drawn from the optimal proposal p(j | s_i, z_k) ∝ Pi[s_i, j] N(z_k; ...),
  and the weight is the predictive likelihood marginalised over j (fully
  adapted).  It resamples systematically when ESS < N/2, before the draw.
* Stone Soup ``RaoBlackwellisedMultiModelPredictor`` +
  ``RaoBlackwellisedParticleUpdater``.  This is the opposite factorisation.
  Each particle samples the 9-D *state* and carries the probabilities of the
  *model index*, p(m_k | x_{0:k}).  The predictor draws a model from those
  probabilities and moves the particle by that model's transition with its
  process noise (a bootstrap proposal).  The updater multiplies the weight by
  p(z_k | x_k) and recomputes the model probabilities from the transition
  densities p(x_k | x_{k-1}, m).  ``ESSResampler`` (systematic when
  ESS < N/2, the default) resamples after the weight update.
* Stone Soup ``MultiModelPredictor`` + ``MultiModelParticleUpdater``, a plain
  switching PF.  Each particle samples the state and one model index.  The
  predictor moves a particle by its current model and draws the next model
  from that model's row of ``transition_matrix``.  It resamples the same way.
* armtrack ``InteractingMultipleModel`` (Bar-Shalom's IMM; ``benchmarks/imm.py``
  checks it against Stone Soup's Kalman parts to ~1e-14 m), the deterministic
  reference row.

All four target the same posterior, but as different estimators, so they are
compared on the same truth and measurements by position and velocity RMSE
against the truth and by wall time per step.  There is no exact posterior to
compare against (it is a mixture of 2^k Gaussians).  The differences, read
from the Stone Soup 1.9.1 source, are these:

* Models.  All four get armtrack's own padded, blocked ``IMMParams.F[j]`` and
  ``IMMParams.Q[j]`` (``[x, y, z, vx, vy, vz, ax, ay, az]``).  The header
  asserts that ``RBPFParams`` builds the same arrays, bit for bit.  In the
  padded 9-D form the CV covariance is zero on the acceleration, and the RB
  updater's ``transition_model.pdf`` (``multivariate_normal.logpdf``, not
  singular-tolerant) raises ``LinAlgError`` on it (the header shows this at
  run time).  Stone Soup therefore gets CV as its 6-D (position, velocity)
  block with ``model_mappings = (0..5)``.  Its predictor sets the unmapped
  acceleration to zero, so the 9-D map is again ``F[0]``, ``Q[0]`` (the
  script asserts the re-padded block equals them).  CA is the full 9-D
  ``F[1]``, ``Q[1]``.
* Model probabilities.  The RB updater computes a CV weight from a 6-D
  density and a CA weight from a 9-D one.  This is Stone Soup's documented use
  of ``model_mappings`` (its own test mixes 4-D CV with 6-D CA), but the two
  densities have different units, so their ratio changes if the unit of
  acceleration does.  (At their peaks CA is 6.7 nats above CV per step; the
  value is printed.)  armtrack's filter never evaluates a state transition
  density: its mode weights are predictive likelihoods of z, and those share
  one space.
* Pi index convention.  The RB updater's ``calculate_model_probabilities``
  computes p(m_k) ∝ p(x_k | x_{k-1}, m_k) sum_j T[m_k, j] p(m_{k-1} = j),
  i.e. it reads ``transition_matrix`` T as ``[new, old]``.  The RB predictor does not read it at all.  For the same
  chain it gets Pi^T (a run with Pi as given is a check row).
  ``MultiModelPredictor`` draws from rows (``cumsum(axis=1)``), i.e. it reads
  ``[old, new]``, so it gets Pi unchanged.
* Proposal corrections.  The RB predictor draws the model that moves a
  particle from p(m_{k-1} | ...), not from the chain-predicted
  Pi^T p(m_{k-1}), and the weight does not correct for this.
  ``MultiModelParticleUpdater`` multiplies the weight by
  ``Pi[parent model, new model]`` after the predictor has already drawn the
  new model from that same row.  Switching is then counted twice (about
  Pi_ij^2), which makes switching to CA at the manoeuvre rarer.  These are
  Stone Soup's algorithms as shipped.  Nothing in them is changed here.
* Prior.  Stone Soup's particles are N samples of N(m0, P0), while every
  armtrack particle carries N(m0, P0) itself.
* Estimate.  Both PFs report the weighted particle mean (Stone Soup
  ``ParticleState.mean``; armtrack the moment-matched mixture of the
  particles' Kalman filters).

What the full run shows (numbers in the tables): both Stone Soup PFs lose the
target, i.e. the position error exceeds 10 mm and then grows to metres, and
they do not recover.  The "first step > 10 mm" column shows when.  With
N = 100 it is often within the first steps: against a 1 cm-per-axis prior and
2 mm measurements, few samples survive the first updates.  Otherwise it is at
the manoeuvre onset, where the sampled accelerations cannot follow 3 m/s^2,
or somewhere in between.  This points to the state-sampling bootstrap
proposal on a triple integrator measured in position only, not to the way
Stone Soup is driven here.  armtrack's own ``BootstrapPF``, which samples the
state the same way, also loses the target on the CA model alone (a check row).
The RBPF and the IMM never exceed 10 mm.  On speed, per particle the RBPF does r = 2 Kalman
predictions and a 9x9 Joseph update, while Stone Soup moves a 9-vector.  The
RBPF is therefore faster at N = 100 and slower at N = 1000 (see the ratios).
Batching B episodes saves the Python overhead at small N.

Accuracy: per-episode RMSE over all steps, median over the episodes a row
ran.  The B = 1 rows run ``--repeats`` times, repeat r on episode r with its
own seed.  The batched rows run the first B episodes once.  armtrack's
generator for episode e is the same in both, so episode r of the batch must
equal the single run r (a check row).  Stone Soup draws from NumPy's global
state, which is seeded before each run.

Speed: median wall time per filter step (predict + update + estimate),
excluding the first step, after a warm-up.  The B = 1 runs of all estimators
are interleaved, and the median over the repeats of the per-run medians is
quoted.  Compare ratios, not absolute times: the machine may be shared and
noisy.  armtrack's batched rows advance B episodes in one vectorised step
(ms per episode-step = step time / B).  Stone Soup has no batch axis, so B
episodes cost B x one episode.  Ratio = Stone Soup RB (B = 1, same N) ms per
episode-step / this row's (higher = faster than Stone Soup); the IMM rows
use the smallest N.

Usage::

    python benchmarks/rbpf.py            # 300 steps, N = 100, 1000; B = 1 and B = 20
    python benchmarks/rbpf.py --quick    # 165 steps (manoeuvre + 30 steps), B = 5, 2 repeats
    python benchmarks/rbpf.py --sizes 100 --steps 200 --batch 10

A peer that is not installed, or fails, is printed as 'unavailable'.
"""

from __future__ import annotations

import os

# Single-threaded BLAS for every library (armtrack's batched small matmuls and
# Stone Soup's alike): on a loaded 2-core machine, multi-threaded OpenBLAS on
# 9x9 matrices is slower.  Set before NumPy loads.
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import datetime
import sys
import time
import warnings

import numpy as np

import armtrack
from armtrack.estimation import (
    InteractingMultipleModel,
    RaoBlackwellPF,
    RBPFParams,
    mode_probabilities,
    rbpf_mode_probabilities,
)

from _common import table
from imm import ACCEL, DT, MANEUVER, P0, PI, Q_CA, Q_CV, make_params, make_problem

CLOCK = time.perf_counter
T0 = datetime.datetime(2026, 1, 1)


def rbpf_params(p, N: int) -> RBPFParams:
    """armtrack's RBPF on the IMM benchmark's models (the same LinearMotion objects, the same padding)."""
    return RBPFParams(models=p.models, measurement=p.measurement, Pi=p.Pi, mu0=p.mu0, n_particles=N,
                      resampler="systematic", ess_threshold=0.5)


# ---------------------------------------------------------------- runners
# Each returns (times (T,), positions (B, T, 3), velocities (B, T, 3), P(CA) (B, T)).


def _run_batched(family, params, zs, m0, rng, mode_prob):
    """One armtrack family over all B episodes in one batched state: (times, positions, velocities, P(CA))."""
    B, T, _ = zs.shape
    st = family.init(params, rng, m0, P0, batch=B)
    times, pos, vel, pca = np.empty(T), np.empty((B, T, 3)), np.empty((B, T, 3)), np.empty((B, T))
    for k in range(T):
        z = zs[:, k]
        t = CLOCK()
        est, st = family.step(params, st, z, rng)
        times[k] = CLOCK() - t
        pos[:, k], vel[:, k] = est.mean[:, :3], est.mean[:, 3:6]
        pca[:, k] = mode_prob(st)[:, 1]
    return times, pos, vel, pca


def run_rbpf(rp: RBPFParams, zs, m0, seeds):
    """armtrack RBPF, all B = len(seeds) episodes in one batched state; episode b draws from Generator(seeds[b])."""
    rng = [np.random.default_rng(s) for s in seeds]
    return _run_batched(RaoBlackwellPF, rp, zs, m0, rng, lambda st: rbpf_mode_probabilities(rp, st))


def run_imm(p, zs, m0, seeds=None):
    """armtrack IMM, all B episodes in one batched state (deterministic: ``seeds`` unused)."""
    return _run_batched(InteractingMultipleModel, p, zs, m0, None, mode_probabilities)


def stonesoup_models(p, padded: bool = False):
    """Stone Soup transition models and ``model_mappings`` holding exactly ``IMMParams.F[j]``, ``Q[j]``.

    Each mode gets the block of the state it touches (CV: position and
    velocity, 0..5; CA: all 9), which Stone Soup's predictor re-pads with
    zeros.  The assertion checks that the re-padded block is ``F[j]``,
    ``Q[j]`` to the bit.  ``padded=True`` passes the padded 9-D arrays
    unchanged (the RB updater rejects CV's singular Q; a header check).
    """
    from stonesoup.models.transition.linear import LinearGaussianTimeInvariantTransitionModel
    from stonesoup.types.array import CovarianceMatrix

    models, maps = [], []
    for j in range(p.n_models):
        F, Q = np.array(p.F[j]), np.array(p.Q[j])
        used = np.any(F != 0, axis=0) | np.any(F != 0, axis=1) | np.any(Q != 0, axis=0)
        keep = np.arange(F.shape[0]) if padded else np.flatnonzero(used)
        Fb, Qb = F[np.ix_(keep, keep)], Q[np.ix_(keep, keep)]
        Fp, Qp = np.zeros_like(F), np.zeros_like(Q)
        Fp[np.ix_(keep, keep)], Qp[np.ix_(keep, keep)] = Fb, Qb
        assert np.array_equal(Fp, F) and np.array_equal(Qp, Q), f"mode {j}: the mapped block is not F[j], Q[j]"
        models.append(LinearGaussianTimeInvariantTransitionModel(transition_matrix=Fb,
                                                                  covariance_matrix=CovarianceMatrix(Qb)))
        maps.append(tuple(int(i) for i in keep))
    return models, maps


def _stonesoup_common(p, z, m0, N, seed):
    from stonesoup.models.measurement.linear import LinearGaussian
    from stonesoup.types.array import CovarianceMatrix, StateVectors

    np.random.seed(seed)  # Stone Soup's predictors, noise and resamplers draw from NumPy's global state
    mm = LinearGaussian(ndim_state=p.dim, mapping=(0, 1, 2), noise_covar=CovarianceMatrix(p.measurement.R))
    particles = StateVectors(m0[:, None] + np.linalg.cholesky(P0) @ np.random.standard_normal((p.dim, N)))
    return mm, particles


def _stonesoup_loop(predictor, updater, mm, st, z, mode_prob):
    from stonesoup.types.array import StateVector
    from stonesoup.types.detection import Detection
    from stonesoup.types.hypothesis import SingleHypothesis

    T = z.shape[0]
    times, pos, vel, pca = np.empty(T), np.empty((1, T, 3)), np.empty((1, T, 3)), np.empty((1, T))
    for k in range(T):
        ts = T0 + datetime.timedelta(seconds=DT * (k + 1))
        t = CLOCK()
        pred = predictor.predict(st, timestamp=ts)
        det = Detection(StateVector(z[k]), timestamp=ts, measurement_model=mm)
        st = updater.update(SingleHypothesis(pred, det))
        mean = st.mean
        times[k] = CLOCK() - t
        mean = np.asarray(mean, float).ravel()
        pos[0, k], vel[0, k] = mean[:3], mean[3:6]
        pca[0, k] = mode_prob(st)
    return times, pos, vel, pca


def run_ss_rb(p, z, m0, N, seed, transition_matrix=None, padded=False):
    """Stone Soup Rao-Blackwellised multi-model PF, one episode ``z`` (T, 3).

    ``transition_matrix`` defaults to Pi^T, which its updater reads as
    ``[new, old]`` (module docstring).
    """
    from stonesoup.predictor.particle import RaoBlackwellisedMultiModelPredictor
    from stonesoup.resampler.particle import ESSResampler
    from stonesoup.types.state import RaoBlackwellisedParticleState
    from stonesoup.updater.particle import RaoBlackwellisedParticleUpdater

    TM = np.array(p.Pi).T if transition_matrix is None else np.asarray(transition_matrix, float)
    models, maps = stonesoup_models(p, padded)
    predictor = RaoBlackwellisedMultiModelPredictor(transition_models=models, transition_matrix=TM,
                                                    model_mappings=maps)
    mm, particles = _stonesoup_common(p, z, m0, N, seed)
    updater = RaoBlackwellisedParticleUpdater(measurement_model=mm, predictor=predictor,
                                              resampler=ESSResampler())  # systematic when ESS < N/2
    st = RaoBlackwellisedParticleState(particles, log_weight=np.full(N, -np.log(N)),
                                       model_probabilities=np.tile(np.asarray(p.mu0, float)[:, None], (1, N)),
                                       timestamp=T0)

    def p_ca(s):  # sum_i w_i p_i(CA)
        w = np.exp(np.asarray(s.log_weight, float))
        return float(w @ np.asarray(s.model_probabilities, float)[1] / w.sum())

    return _stonesoup_loop(predictor, updater, mm, st, z, p_ca)


def run_ss_mm(p, z, m0, N, seed):
    """Stone Soup multi-model (switching) PF, one episode ``z`` (T, 3); ``transition_matrix`` = Pi ([old, new])."""
    from stonesoup.predictor.particle import MultiModelPredictor
    from stonesoup.resampler.particle import ESSResampler
    from stonesoup.types.state import MultiModelParticleState
    from stonesoup.updater.particle import MultiModelParticleUpdater

    models, maps = stonesoup_models(p)
    predictor = MultiModelPredictor(transition_models=models, transition_matrix=np.array(p.Pi), model_mappings=maps)
    mm, particles = _stonesoup_common(p, z, m0, N, seed)
    updater = MultiModelParticleUpdater(measurement_model=mm, predictor=predictor, resampler=ESSResampler())
    modes = np.searchsorted(np.cumsum(p.mu0), np.random.random(N) * np.sum(p.mu0)).clip(0, p.n_models - 1)
    st = MultiModelParticleState(particles, log_weight=np.full(N, -np.log(N)), dynamic_model=modes, timestamp=T0)

    def p_ca(s):  # weight of the particles that CA moved in this step (the parent's model index)
        w = np.exp(np.asarray(s.log_weight, float))
        return float(w[np.asarray(s.parent.dynamic_model) == 1].sum() / w.sum())

    return _stonesoup_loop(predictor, updater, mm, st, z, p_ca)


def run_bootstrap_ca(p, z, m0, N, seed):
    """armtrack's bootstrap PF on the CA mode alone, one episode: positions (T, 3) (a check, not timed)."""
    from armtrack.estimation import BootstrapPF, PFParams

    bp = PFParams(p.models[1], p.measurement, n_particles=N, resampler="systematic", ess_threshold=0.5)
    assert np.array_equal(bp.motion.F, p.F[1]) and np.array_equal(bp.motion.Q, p.Q[1])
    rng = np.random.default_rng(seed)
    st = BootstrapPF.init(bp, rng, m0, P0, batch=1)
    pos = np.empty((z.shape[0], 3))
    for k in range(z.shape[0]):
        est, st = BootstrapPF.step(bp, st, z[None, k], rng)
        pos[k] = est.mean[0, :3]
    return pos


# ---------------------------------------------------------------- main


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="165 steps, B = 5, 2 repeats (under ~30 s)")
    ap.add_argument("--steps", type=int, default=None, help="filter steps per episode (default 300; quick 165)")
    ap.add_argument("--sizes", default="100,1000", help="comma-separated particle counts N")
    ap.add_argument("--batch", type=int, default=None, help="armtrack batch size B (default 20; quick 5)")
    ap.add_argument("--repeats", type=int, default=None,
                    help="repeats of the B = 1 runs, repeat r on episode r (default 3; quick 2)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    T = args.steps or (165 if args.quick else 300)
    B = args.batch or (5 if args.quick else 20)
    R = max(1, args.repeats or (2 if args.quick else 3))
    sizes = [int(float(s)) for s in args.sizes.split(",") if s.strip()]
    warnings.filterwarnings("ignore")  # Stone Soup's log(0) of vanished model probabilities, etc.
    p = make_params()
    xs, zs, m0 = make_problem(T, max(B, R), args.seed)
    seed_a = lambda e: (args.seed, 1, e)  # noqa: E731  armtrack Generator of episode e
    seed_s = lambda e, N: [args.seed, 2, e, N]  # noqa: E731  Stone Soup global seed, run on episode e
    ok = lambda r: not isinstance(r, Exception)  # noqa: E731
    unavailable = lambda r: f"unavailable ({type(r).__name__}: {str(r)[:60]})"  # noqa: E731

    def attempt(fn, *a, **kw):
        try:
            return fn(*a, **kw)
        except Exception as exc:  # a peer that is missing or breaks
            return exc

    try:
        import stonesoup
        ss_version = f"stonesoup {stonesoup.__version__}"
    except ImportError as exc:
        ss_version = f"stonesoup unavailable ({type(exc).__name__})"
    import scipy

    rps = {N: rbpf_params(p, N) for N in sizes}
    same = all(np.array_equal(rp.F, p.F) and np.array_equal(rp.Q, p.Q) and np.array_equal(rp.Pi, p.Pi)
               for rp in rps.values())
    assert same, "RBPFParams and IMMParams built different models"

    # Warm-up (imports, first-call overheads) outside the timed runs.
    for N in sizes:
        run_rbpf(rps[N], zs[:2, :5], m0, [seed_a(0), seed_a(1)])
        attempt(run_ss_rb, p, zs[0, :5], m0, N, 0)
        attempt(run_ss_mm, p, zs[0, :5], m0, N, 0)
    run_imm(p, zs[:2, :5], m0)
    padded = attempt(run_ss_rb, p, zs[0, :3], m0, 10, 0, padded=True)
    padded_msg = ("runs" if ok(padded) else f"raises {type(padded).__name__}") if "unavailable" not in ss_version \
        else "n/a"

    print(f"# RBPF (modes CV q={Q_CV} + CA q={Q_CA}, 9-D, Pi = {PI.tolist()}), 3-D position sigma = 2 mm, 30 Hz, "
          f"{T} steps, {ACCEL} m/s^2 manoeuvre at t = {MANEUVER[0]}-{MANEUVER[1]} s; {os.cpu_count()} CPUs; load "
          f"average {os.getloadavg()[0]:.2f}; python {sys.version.split()[0]}, numpy {np.__version__}, scipy "
          f"{scipy.__version__}, armtrack {armtrack.__version__}, {ss_version}; BLAS threads "
          f"{os.environ['OPENBLAS_NUM_THREADS']}")
    print(f"# models: RBPFParams.F/Q/Pi == IMMParams.F/Q/Pi bitwise: {same}; Stone Soup gets CV as its 6-D "
          f"(position, velocity) block with model_mappings 0..5 (re-padded == IMMParams.F[0], Q[0], asserted) and CA "
          f"as the 9-D F[1], Q[1]; the RB updater given the padded 9-D CV (zero acceleration noise) {padded_msg}")

    # ---- rows: key -> dict(name, N, B, runs=[(times, pos, vel, pca)], episodes=[...])
    rows = {}

    def add(key, name, N, nb, res, episodes):
        r = rows.setdefault(key, dict(name=name, N=N, B=nb, runs=[], episodes=[], error=None))
        if ok(res):
            r["runs"].append(res)
            r["episodes"] += list(episodes)
        elif r["error"] is None:
            r["error"] = res

    A_NAME = "armtrack RBPF (samples modes, Kalman filter per particle)"
    RB_NAME = "stonesoup RB multi-model PF (samples states, model probabilities per particle)"
    MM_NAME = "stonesoup multi-model PF (samples states and model indices)"
    I_NAME = "armtrack IMM (deterministic reference)"
    # B = 1, interleaved repeats: repeat r runs episode r
    for r in range(R):
        for N in sizes:
            add(("a", N, 1), A_NAME, N, 1, run_rbpf(rps[N], zs[r:r + 1], m0, [seed_a(r)]), [r])
            add(("rb", N, 1), RB_NAME, N, 1, attempt(run_ss_rb, p, zs[r], m0, N, seed_s(r, N)), [r])
            add(("mm", N, 1), MM_NAME, N, 1, attempt(run_ss_mm, p, zs[r], m0, N, seed_s(r, N)), [r])
        add(("imm", None, 1), I_NAME, "-", 1, run_imm(p, zs[r:r + 1], m0), [r])
    # batched (armtrack only: Stone Soup has no batch axis)
    if B > 1:
        for N in sizes:
            add(("a", N, B), A_NAME + ", batched", N, B, run_rbpf(rps[N], zs[:B], m0, [seed_a(e) for e in range(B)]),
                range(B))
        add(("imm", None, B), I_NAME + ", batched", "-", B, run_imm(p, zs[:B], m0), range(B))

    # ---- statistics
    def per_episode(r, f):
        """f(pos (T, 3), vel (T, 3), pca (T,), episode) for every episode the row ran."""
        out, i = [], 0
        for times, pos, vel, pca in r["runs"]:
            for b in range(pos.shape[0]):
                out.append(f(pos[b], vel[b], pca[b], r["episodes"][i]))
                i += 1
        return np.array(out, float)

    def err(pos, sl=slice(None)):  # position error (T,) against the truth (the same in every episode)
        return np.linalg.norm(pos[sl] - xs[sl, :3], axis=-1)

    def rms(a):
        return float(np.sqrt(np.mean(a ** 2)))

    def ms_per_episode_step(r):
        return float(np.median([np.median(run[0][1:]) for run in r["runs"]])) * 1e3 / r["B"]

    def mm_fmt(v):
        return f"{v:.2f}" if v < 10 else f"{v:.1f}" if v < 1000 else f"{v:.0f}"

    ref = {N: rows[("rb", N, 1)] for N in sizes}
    main_rows = []
    order = ([("imm", None, 1)] + [k for N in sizes for k in (("rb", N, 1), ("mm", N, 1), ("a", N, 1))]
             + ([k for N in sizes for k in [("a", N, B)]] + [("imm", None, B)] if B > 1 else []))
    for key in order:
        r = rows[key]
        if not r["runs"]:
            main_rows.append((r["name"], r["N"], r["B"], unavailable(r["error"]), "", "", "", ""))
            continue
        prm = np.median(per_episode(r, lambda pos, vel, pc, e: rms(err(pos)))) * 1e3
        vrm = np.median(per_episode(r, lambda pos, vel, pc, e: rms(np.linalg.norm(vel - xs[:, 3:6], axis=-1)))) * 1e3
        ms = ms_per_episode_step(r)
        rN = ref[r["N"] if r["N"] in ref else min(sizes)]
        ratio = f"{ms_per_episode_step(rN) / ms:.3g}x" if rN["runs"] else "n/a"
        main_rows.append((r["name"], r["N"], r["B"], mm_fmt(prm), mm_fmt(vrm), f"{ms * r['B']:.3f}", f"{ms:.4g}",
                          ratio))

    k1, k2 = round(MANEUVER[0] / DT), round(MANEUVER[1] / DT)  # manoeuvre: steps k1+1..k2 (0-based k1..k2-1)
    diag = []
    for key in order:
        r = rows[key]
        if not r["runs"]:
            continue
        pre = per_episode(r, lambda pos, vel, pc, e: np.median(pc[30:k1]) if T > 30 else np.nan)
        man = per_episode(r, lambda pos, vel, pc, e: np.median(pc[k1:min(k2, T)]) if T > k1 else np.nan)
        rm_man = per_episode(r, lambda pos, vel, pc, e: rms(err(pos, slice(k1, min(k2 + 30, T)))) * 1e3
                             if T > k1 else np.nan)
        lost = per_episode(r, lambda pos, vel, pc, e: np.sum(err(pos) > 0.01))
        first = per_episode(r, lambda pos, vel, pc, e: np.argmax(err(pos) > 0.01) + 1 if np.any(err(pos) > 0.01)
                            else 0)
        if len(first) <= 5:
            first_s = ", ".join(f"{v:.0f}" if v else "never" for v in first)
        else:
            first_s = f"{np.count_nonzero(first)} of {len(first)} episodes ever"
        na = lambda v, f: "n/a" if np.isnan(v) else f(v)  # noqa: E731  (run too short for the range)
        diag.append((r["name"], r["N"], r["B"], na(np.median(pre), lambda v: f"{v:.3f}"),
                     na(np.median(man), lambda v: f"{v:.3f}"), na(np.median(rm_man), mm_fmt),
                     f"{np.median(lost):.0f} / {T}", first_s, len(r["episodes"])))

    checks = []
    qcv, qca = p.Q[0][:6, :6], p.Q[1]
    checks.append(("peak log-density of one transition, CV over its 6-D block / CA over 9-D (nats; Stone Soup's RB "
                   "model probabilities compare these)",
                   f"{-0.5 * np.linalg.slogdet(2 * np.pi * qcv)[1]:.2f} / "
                   f"{-0.5 * np.linalg.slogdet(2 * np.pi * qca)[1]:.2f}"))
    for N in sizes:
        if B > 1 and rows[("a", N, 1)]["runs"]:
            n = min(R, B)
            pb = rows[("a", N, B)]["runs"][0][1][:n]
            p1 = np.concatenate([run[1] for run in rows[("a", N, 1)]["runs"]])[:n]
            checks.append((f"armtrack RBPF N = {N}: batched B = {B} episodes 0..{n - 1} vs the single runs with the "
                           "same Generators, max |position diff| (m)", f"{np.abs(pb - p1).max():.2e}"))
    n0 = min(sizes)
    conv = attempt(run_ss_rb, p, zs[0], m0, n0, seed_s(0, n0), transition_matrix=p.Pi)
    rb0 = rows[("rb", n0, 1)]
    if ok(conv) and rb0["runs"]:
        c_rm = rms(err(conv[1][0])) * 1e3
        b_rm = rms(err(rb0["runs"][0][1][0])) * 1e3
        checks.append((f"convention check, stonesoup RB N = {n0} episode 0 given Pi as is (not Pi^T): position RMSE "
                       "(mm) / median P(CA) over all steps (with Pi^T, the table's row)",
                       f"{mm_fmt(c_rm)} / {np.median(conv[3]):.3f} (with Pi^T: {mm_fmt(b_rm)} / "
                       f"{np.median(rb0['runs'][0][3]):.3f})"))
    elif not ok(conv):
        checks.append(("convention check, stonesoup RB given Pi as is", unavailable(conv)))

    nb = max(sizes)
    boot = attempt(run_bootstrap_ca, p, zs[0], m0, nb, seed_a(0))
    checks.append((f"armtrack BootstrapPF on the CA model alone (F[1], Q[1]; state sampled, bootstrap proposal, as "
                   f"Stone Soup's PFs), N = {nb}, episode 0: position RMSE (mm) / steps > 10 mm",
                   f"{mm_fmt(rms(err(boot)) * 1e3)} / {np.sum(err(boot) > 0.01)} of {T}" if ok(boot)
                   else unavailable(boot)))

    cmd = "python " + " ".join(["benchmarks/rbpf.py", *(sys.argv[1:] if argv is None else argv)])
    when = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    table(f"RBPF accuracy and speed, {T} steps: RMSE over all steps, median over episodes (B = 1: {R} repeats, repeat "
          f"r on episode r; batched: the B episodes); ms per filter step (predict + update + estimate), median over "
          f"steps 2..T (B = 1: median of {R} repeats); ratio = stonesoup RB (B = 1, same N; IMM rows: N = "
          f"{min(sizes)}) ms per episode-step / this row's (higher = faster); load average at the end "
          f"{os.getloadavg()[0]:.2f}; `{cmd}`, {when}",
          ["estimator", "N", "B", "position RMSE (mm)", "velocity RMSE (mm/s)", "ms/step", "ms/episode-step",
           "ratio"], main_rows)
    table(f"RBPF diagnostics (medians over episodes): P(CA) while the truth is CV (steps 31-{k1}) and in the "
          f"manoeuvre (steps {k1 + 1}-{k2}); position RMSE over the manoeuvre and the 30 steps after it (steps "
          f"{k1 + 1}-{k2 + 30}); steps with position error > 10 mm, and the first such step per episode (B = 1 "
          f"rows: episodes 0..{R - 1}).  After a filter has lost the target its P(CA) means nothing",
          ["estimator", "N", "B", f"P(CA) steps 31-{k1}", f"P(CA) steps {k1 + 1}-{k2}",
           f"position RMSE steps {k1 + 1}-{k2 + 30} (mm)", "steps > 10 mm", "first step > 10 mm", "episodes"], diag)
    table("RBPF checks", ["quantity", "value"], checks)
    print("\nThe estimators factorise the same posterior in opposite ways.  armtrack's RBPF samples the mode sequence "
          "and integrates the kinematics out with a Kalman filter per particle.  Stone Soup's RB PF samples the 9-D "
          "state (bootstrap proposal) and integrates the model index out.  Its model probabilities compare a 6-D CV "
          "density with a 9-D CA one (see the docstring and the checks).  Stone Soup has no batch axis: B episodes "
          "cost B x one episode.  armtrack advances all B episodes in one vectorised step.")


if __name__ == "__main__":
    main()
