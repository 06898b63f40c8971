"""Interacting Multiple Model estimator: armtrack against Stone Soup, same problem, same run.

Problem: a point target sampled at dt = 1/30 s moves at constant velocity,
accelerates at 3 m/s^2 in a fixed direction for 1.5 s (steps 91-135 of 300,
t = 3.0-4.5 s), then moves at constant velocity again; its 3-D position is
measured with N(0, (2 mm)^2 I).  The IMM has two modes, CV (white-acceleration
density q = 0.002 m^2 s^-3) and CA (white-jerk density q = 5 m^2 s^-5), mode
transition matrix Pi = [[0.99, 0.01], [0.03, 0.97]] (Pi[i, j] = P(mode j at k
| mode i at k-1)), mu0 uniform, prior N(m0, P0) at t = 0, first measurement at
t = dt.  Measurements come from a seeded Generator; episode b of a batch has
its own measurement noise on the same trajectory.

Stone Soup has no Gaussian IMM.  ``stonesoup.predictor.imm`` /
``stonesoup.updater.imm`` (``IMMPredictor``, ``IMMUpdater``) do not exist in
any Stone Soup release up to 1.9.1, the latest when this was written, nor on
its main branch.  Issue dstl/Stone-Soup#129 (2019) is still open, and the IMM
branches of PRs #142 and #1257 were never merged.  The header line checks
this at run time.  Stone Soup's multiple-model classes
(``MultiModelPredictor``, ``RaoBlackwellisedMultiModelPredictor`` and their
updaters) are particle filters, so they are a different estimator.  The Stone
Soup peer is therefore the textbook IMM cycle (Bar-Shalom, Li & Kirubarajan
11.6, as armtrack's) assembled from Stone Soup's parts:

* one ``KalmanPredictor`` per mode, on a
  ``LinearGaussianTimeInvariantTransitionModel``;
* a ``KalmanUpdater`` with ``use_joseph_cov=True`` (armtrack's update is
  Joseph form too) and a ``LinearGaussian`` position model with the same R;
* ``GaussianState``, ``Detection`` and ``SingleHypothesis`` objects.

The rest is about 25 lines of float NumPy written here: the mixing weights
mu_{i|j} = Pi_ij mu_i / c_j, the moment matching (mixing, step 3, and the
combined estimate, step 7), the mode log-likelihoods log N(z; zhat_j, S_j)
from the updater's measurement prediction, and the mode-probability update.
The table shows how much of the peer's step that glue takes.  A second Stone
Soup row does the moment matching with Stone Soup's own
``gm_reduce_single``.  That function turns the weights into its
``Probability`` type (object arrays of log-domain scalars), so its step is
about 9x slower.  The float-NumPy variant is the reference, which gives the
peer its best case.

Making the setup identical:

* State space.  A Stone Soup multiple-model filter needs every mode on one
  state space.  armtrack embeds CV (6-D) in the 9-D CA layout by padding F
  and Q with zeros: the CV prediction sets the acceleration to zero with zero
  variance (see ``armtrack.estimation.imm``).  Stone Soup's
  ``MultiModelPredictor`` does the same ("parts of the state that aren't
  mapped are set to zero").  The peer gets armtrack's own padded, blocked
  ``IMMParams.F[j]`` and ``IMMParams.Q[j]`` (``[x, y, z, vx, vy, vz, ax, ay,
  az]``, not Stone Soup's usual interleaved ``[x, vx, y, vy, ...]``), so no
  permutation is needed and the models are the same to the bit.
* Pi convention.  armtrack's ``Pi[i, j]`` is P(j at k | i at k-1), so rows
  sum to 1 and ``c_j = sum_i Pi_ij mu_i``.  Stone Soup's only mode transition
  matrix (``MultiModelPredictor.transition_matrix``, also read by
  ``MultiModelParticleUpdater`` as ``[parent model, model]``) has the same
  convention: it samples the new mode from the row of the current one
  (``cumsum(axis=1)``).  Pi is passed unchanged.  A Pi^T run is in the table
  as a convention check: it gives differences of about 0.4 mm and 0.26 in
  mode probability, so the agreement check would catch a transposed matrix.
* Probability floor.  armtrack clips the mode probabilities at
  ``prob_floor = 1e-12`` before mixing, and the peer does the same.  The
  floor never binds here: the smallest mode probability is about 1e-4 (see
  the table).
* What remains is rounding.  armtrack solves with S where Stone Soup inverts
  it, and armtrack symmetrises after every operation.  The result is about
  1e-14 m in position and 1e-12 in mode probability.

Speed: median wall time per filter step (predict + update + combined
estimate), excluding the first step, after a warm-up; the B = 1 runs of
both libraries are repeated ``--repeats`` times, interleaved, and the median
of the per-run medians is quoted (the machine may be shared and noisy:
compare ratios, not absolute times).  armtrack then runs B = 100 and
B = 10000 episodes in one batched state (per episode-step: step time / B).
Stone Soup has no batch axis, so B episodes cost B times one episode.  To
check that instead of assuming it, the script times a Python loop over
``--ss-episodes`` episodes; its per-episode-step time should match the
single episode's (loop / one episode about 1).  Ratio = Stone Soup
(reference) per-episode-step time / the row's (higher = faster than Stone
Soup).  The batched armtrack runs are also checked against the looped Stone
Soup episodes, which use the same measurements.

Usage::

    python benchmarks/imm.py                          # 300 steps; B = 100, 10000
    python benchmarks/imm.py --steps 100 --batches 100,1000 --ss-episodes 10

A peer that is not installed, or fails, is printed as 'unavailable'.
"""

from __future__ import annotations

import os

# Single-threaded BLAS for every library (the batched NumPy einsum/matmul of
# armtrack and Stone Soup's small products alike).  On a loaded 2-core machine,
# multi-threaded OpenBLAS on small matrices is slower.  Set before NumPy loads.
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import datetime
import sys
import time
import warnings

import numpy as np

from armtrack.estimation import (
    IMMParams,
    InteractingMultipleModel,
    constant_acceleration,
    constant_velocity,
    mode_probabilities,
    position_measurement,
)

from _common import table

DT = 1.0 / 30.0
SIGMA = 0.002
Q_CV = 0.002
Q_CA = 5.0
PI = np.array([[0.99, 0.01], [0.03, 0.97]])
ACCEL = 3.0  # m/s^2
DIRECTION = np.array([0.6, -0.48, 0.64])  # unit vector
MANEUVER = (3.0, 4.5)  # s
P0 = np.diag([1e-4] * 3 + [1e-2] * 3 + [1e-1] * 3)
X0 = np.r_[0.4, 0.0, 0.3, 0.05, -0.02, 0.0, 0.0, 0.0, 0.0]


def make_params() -> IMMParams:
    return IMMParams(models=(constant_velocity(DT, Q_CV), constant_acceleration(DT, Q_CA)),
                     measurement=position_measurement(SIGMA, dim_x=9), Pi=PI)


def make_problem(T: int, episodes: int, seed: int = 0):
    """Truth (T, 9) for steps 1..T, measurements (episodes, T, 3), prior mean m0 (9,)."""
    k1, k2 = round(MANEUVER[0] / DT), round(MANEUVER[1] / DT)
    x = X0.copy()
    xs = np.empty((T, 9))
    for k in range(1, T + 1):
        a = ACCEL * DIRECTION if k1 < k <= k2 else np.zeros(3)  # acceleration on ((k-1) dt, k dt]
        x = np.r_[x[:3] + x[3:6] * DT + 0.5 * a * DT**2, x[3:6] + a * DT, a]
        xs[k - 1] = x
    rng = np.random.default_rng(seed)
    m0 = X0 + np.linalg.cholesky(P0) @ rng.standard_normal(9)
    zs = xs[None, :, :3] + SIGMA * rng.standard_normal((episodes, T, 3))
    return xs, zs, m0


def rmse(pos, xs):
    return float(np.sqrt(np.mean(np.sum((pos - xs[:, :3]) ** 2, axis=-1))))


# ---------------------------------------------------------------- runners
# armtrack: (times (T,), positions (B, T, 3), position covariances (B, T, 3, 3), mu (B, T, r));
# Stone Soup: (times (B, T), glue times (B, T), then the same three).


def run_armtrack(p: IMMParams, zs, m0, keep: int | None = None):
    """All B episodes in one batched state; results kept for the first ``keep`` episodes (default all)."""
    B, T, _ = zs.shape
    n = B if keep is None else min(B, keep)
    IMM = InteractingMultipleModel
    st = IMM.init(p, None, m0, P0, batch=B)
    times = np.empty(T)
    pos, pcov, mus = np.empty((n, T, 3)), np.empty((n, T, 3, 3)), np.empty((n, T, p.n_models))
    for k in range(T):
        z = zs[:, k]
        t = time.perf_counter()
        est, st = IMM.step(p, st, z)
        times[k] = time.perf_counter() - t
        pos[:, k] = est.mean[:n, :3]
        pcov[:, k] = est.cov[:n, :3, :3]
        mus[:, k] = mode_probabilities(st)[:n]
    return times, pos, pcov, mus


def stonesoup_imm_module() -> str:
    """Whether the installed Stone Soup ships an IMM (it did not up to 1.9.1)."""
    try:
        import stonesoup
    except ImportError as exc:
        return f"stonesoup unavailable ({type(exc).__name__})"
    try:
        import stonesoup.predictor.imm  # noqa: F401
        import stonesoup.updater.imm  # noqa: F401
    except ImportError:
        return f"stonesoup {stonesoup.__version__}: no stonesoup.predictor.imm / updater.imm (no IMM)"
    return f"stonesoup {stonesoup.__version__}: has stonesoup.predictor.imm (not used here; see docstring)"


def run_stonesoup(p: IMMParams, zs, m0, Pi=PI, reduce="numpy"):
    """IMM from Stone Soup's Kalman predictor/updater and types, looping over episodes.

    ``reduce``: moment matching (mixing, step 3, and the combined estimate,
    step 7) by Stone Soup's ``gm_reduce_single`` ("stonesoup") or by a few
    lines of float NumPy ("numpy").  ``gm_reduce_single`` turns the weights
    into ``Probability`` objects (log-domain scalars, object arrays), which
    makes the step ~9x slower.  Returns times, glue times (the part spent
    outside Stone Soup, in the code written here), positions, position
    covariances and mode probabilities.
    """
    from stonesoup.functions import gm_reduce_single
    from stonesoup.models.measurement.linear import LinearGaussian
    from stonesoup.models.transition.linear import LinearGaussianTimeInvariantTransitionModel
    from stonesoup.predictor.kalman import KalmanPredictor
    from stonesoup.types.array import CovarianceMatrix, StateVector, StateVectors
    from stonesoup.types.detection import Detection
    from stonesoup.types.hypothesis import SingleHypothesis
    from stonesoup.types.state import GaussianState
    from stonesoup.updater.kalman import KalmanUpdater

    if reduce == "stonesoup":
        def moments(states, w):
            return gm_reduce_single(StateVectors([s.state_vector for s in states]),
                                    np.stack([s.covar for s in states], axis=2), w)
    else:
        def moments(states, w):  # sum_j w_j x_j, sum_j w_j [P_j + (x_j - mean)(x_j - mean)^T]
            w = w.tolist()
            xs = [s.state_vector.view(np.ndarray)[:, 0] for s in states]
            mean = sum(wi * x for wi, x in zip(w, xs))
            cov = sum(wi * (s.covar.view(np.ndarray) + np.outer(x - mean, x - mean))
                      for wi, x, s in zip(w, xs, states))
            return StateVector(mean), CovarianceMatrix(cov)

    def lse(a, axis=None):
        amax = np.max(a, axis=axis)
        return amax + np.log(np.sum(np.exp(a - (amax if axis is None else np.expand_dims(amax, axis))), axis=axis))

    half_log_2pi = 0.5 * np.log(2 * np.pi)

    def logpdf(z, mp):  # log N(z; zhat, S) from the updater's measurement prediction
        S = mp.covar.view(np.ndarray)
        nu = z - mp.state_vector.view(np.ndarray)[:, 0]
        return -0.5 * (nu @ np.linalg.solve(S, nu) + np.linalg.slogdet(S)[1]) - len(z) * half_log_2pi

    r, floor = p.n_models, p.prob_floor
    predictors = [KalmanPredictor(LinearGaussianTimeInvariantTransitionModel(
        transition_matrix=np.array(p.F[j]), covariance_matrix=CovarianceMatrix(np.array(p.Q[j]))))
        for j in range(r)]
    mm = LinearGaussian(ndim_state=9, mapping=(0, 1, 2), noise_covar=CovarianceMatrix(p.measurement.R))
    updater = KalmanUpdater(mm, use_joseph_cov=True, force_symmetric_covariance=True)
    logPi = np.log(np.asarray(Pi, dtype=float))
    t0 = datetime.datetime(2026, 1, 1)
    B, T, _ = zs.shape
    times, glue = np.empty((B, T)), np.empty((B, T))
    pos, pcov, mus = np.empty((B, T, 3)), np.empty((B, T, 3, 3)), np.empty((B, T, r))
    clock = time.perf_counter
    for b in range(B):
        states = [GaussianState(StateVector(m0), CovarianceMatrix(P0), timestamp=t0) for _ in range(r)]
        mu = np.array(p.mu0, dtype=float)
        for k in range(T):
            ts = t0 + datetime.timedelta(seconds=DT * (k + 1))
            z = zs[b, k]
            t = clock()
            # steps 1-2 (glue): c_j = sum_i Pi_ij mu_i, mixing weights mu_{i|j} = Pi_ij mu_i / c_j
            mf = np.maximum(mu, floor)
            mf = mf / mf.sum()
            A = logPi + np.log(mf)[:, None]
            logc = lse(A, axis=0)
            W = np.exp(A - logc)
            c = np.exp(logc)
            c /= c.sum()
            t1 = clock()
            # step 3: mixed initial conditions (moment matching)
            mixed = [moments(states, W[:, j]) for j in range(r)]
            t2 = clock()
            mixed = [GaussianState(m, P, timestamp=states[0].timestamp) for m, P in mixed]
            # steps 4-5: mode-matched Kalman prediction and update (Stone Soup)
            det = Detection(StateVector(z), timestamp=ts, measurement_model=mm)
            preds = [predictors[j].predict(mixed[j], timestamp=ts) for j in range(r)]
            mps = [updater.predict_measurement(pr, measurement_model=mm) for pr in preds]
            states = [updater.update(SingleHypothesis(pr, det, measurement_prediction=mp))
                      for pr, mp in zip(preds, mps)]
            # step 6 (glue): mode probabilities from the mode likelihoods N(z; zhat_j, S_j)
            t3 = clock()
            a = np.log(c) + np.array([logpdf(z, mp) for mp in mps])
            mu = np.exp(a - lse(a))
            mu /= mu.sum()
            t4 = clock()
            # step 7: combined estimate (moment matching)
            mean, cov = moments(states, mu)
            t5 = clock()
            times[b, k] = t5 - t
            glue[b, k] = (t1 - t) + (t4 - t3) + (((t2 - t1) + (t5 - t4)) if reduce == "numpy" else 0.0)
            pos[b, k] = np.asarray(mean, float).ravel()[:3]
            pcov[b, k] = np.asarray(cov, float)[:3, :3]
            mus[b, k] = mu
    return times, glue, pos, pcov, mus


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300, help="filter steps per episode (manoeuvre: steps 91-135)")
    ap.add_argument("--batches", default="100,10000", help="comma-separated armtrack batch sizes B (episodes)")
    ap.add_argument("--steps-large", type=int, default=None, help="steps for B > 1000 (default: --steps)")
    ap.add_argument("--ss-episodes", type=int, default=20, help="episodes of the Stone Soup loop (scaling check)")
    ap.add_argument("--repeats", type=int, default=3, help="repeats of the B = 1 runs (median of the medians)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    batches = [int(float(s)) for s in args.batches.split(",") if s.strip()]
    T, E, R = args.steps, args.ss_episodes, max(1, args.repeats)
    warnings.filterwarnings("ignore")
    p = make_params()
    xs, zs, m0 = make_problem(T, max([1, E, *batches]), args.seed)
    ok = lambda r: not isinstance(r, Exception)  # noqa: E731
    unavailable = lambda r: f"unavailable ({type(r).__name__}: {str(r)[:60]})"  # noqa: E731
    us = lambda t: float(np.median(t)) * 1e6  # noqa: E731  median step time (us), first step excluded
    x = lambda r: "n/a" if np.isnan(r) else f"{r:.3g}x"  # noqa: E731  ratio

    def attempt(fn, *a, **kw):
        try:
            return fn(*a, **kw)
        except Exception as exc:  # a peer that is missing or breaks
            return exc

    # Warm-up (imports, first-call overheads) outside the timed runs.
    run_armtrack(p, zs[:2, :5], m0)
    attempt(run_stonesoup, p, zs[:1, :5], m0)
    attempt(run_stonesoup, p, zs[:1, :5], m0, reduce="stonesoup")

    print(f"# IMM (CV q={Q_CV} + CA q={Q_CA}, 9-D), 3-D position sigma = 2 mm, 30 Hz, {T} steps, "
          f"{ACCEL} m/s^2 manoeuvre at t = {MANEUVER[0]}-{MANEUVER[1]} s; {os.cpu_count()} CPUs; "
          f"load average {os.getloadavg()[0]:.2f}; python {sys.version.split()[0]}, numpy {np.__version__}, "
          f"BLAS threads {os.environ['OPENBLAS_NUM_THREADS']}")
    print(f"# {stonesoup_imm_module()}; peer = Stone Soup Kalman predictor/updater + IMM mixing (see docstring)")

    # ---- B = 1, episode 0: R interleaved repeats, median over repeats of the median step time
    a_runs, s_runs, g_runs = [], [], []
    for _ in range(R):
        a_runs.append(run_armtrack(p, zs[:1], m0))
        s_runs.append(attempt(run_stonesoup, p, zs[:1], m0))
        g_runs.append(attempt(run_stonesoup, p, zs[:1], m0, reduce="stonesoup"))
    _, pa, ca, ma = a_runs[0]
    us_a1 = float(np.median([us(r[0][1:]) for r in a_runs]))
    ss = next((r for r in s_runs if not ok(r)), s_runs[0])
    ss_gm = next((r for r in g_runs if not ok(r)), g_runs[0])
    ss_T = attempt(run_stonesoup, p, zs[:1], m0, Pi=PI.T)
    ss_loop = attempt(run_stonesoup, p, zs[:E], m0)

    acc = [
        ("position RMSE vs truth, armtrack (mm)", f"{rmse(pa[0], xs) * 1e3:.4f}"),
        ("position RMSE vs truth, stonesoup (mm)", f"{rmse(ss[2][0], xs) * 1e3:.4f}" if ok(ss) else unavailable(ss)),
    ]
    if T >= 165:
        acc += [
            ("position RMSE in the manoeuvre (steps 91-135) / the 30 steps after it, armtrack (mm)",
             f"{rmse(pa[0, 90:135], xs[90:135]) * 1e3:.4f} / {rmse(pa[0, 135:165], xs[135:165]) * 1e3:.4f}"),
            ("P(CA), armtrack: max before (steps 31-90) / max in / median in the manoeuvre",
             f"{ma[0, 30:90, 1].max():.3f} / {ma[0, 90:135, 1].max():.3f} / {np.median(ma[0, 90:135, 1]):.3f}"),
        ]
    binds = "binds" if ma.min() < p.prob_floor else "never binds"
    acc.append((f"smallest mode probability, P(CV) / P(CA), armtrack (the {p.prob_floor:g} floor {binds})",
                f"{ma[0, :, 0].min():.2e} / {ma[0, :, 1].min():.2e}"))
    if ok(ss):
        acc += [
            ("max |position armtrack - stonesoup| (m)", f"{np.abs(pa - ss[2]).max():.2e}"),
            ("max |position covariance armtrack - stonesoup| (m^2)", f"{np.abs(ca - ss[3]).max():.2e}"),
            ("max |mode probability armtrack - stonesoup|", f"{np.abs(ma - ss[4]).max():.2e}"),
        ]
    else:
        acc.append(("armtrack - stonesoup", unavailable(ss)))
    if ok(ss_gm):
        acc.append(("stonesoup with gm_reduce_single: max |position diff| (m) / |mode probability diff|",
                    f"{np.abs(pa - ss_gm[2]).max():.2e} / {np.abs(ma - ss_gm[4]).max():.2e}"))
    if ok(ss_T):
        acc.append(("convention check, stonesoup given Pi^T: max |position diff| (m) / |mode probability diff|",
                    f"{np.abs(pa - ss_T[2]).max():.2e} / {np.abs(ma - ss_T[4]).max():.2e}"))

    # ---- speed
    rows = []
    if ok(ss):
        us_s1 = float(np.median([us(r[0][0, 1:]) for r in s_runs]))
        us_glue = float(np.median([us(r[1][0, 1:]) for r in s_runs]))
        rows.append(("stonesoup (reference)", 1, T, f"{us_s1:.1f}", f"{us_s1:.1f}", "1x"))
    else:
        us_s1 = us_glue = float("nan")
        rows.append(("stonesoup", 1, T, unavailable(ss), "", ""))
    if ok(ss_gm):
        us_gm = float(np.median([us(r[0][0, 1:]) for r in g_runs]))
        rows.append(("stonesoup, moment matching by gm_reduce_single", 1, T, f"{us_gm:.1f}", f"{us_gm:.1f}",
                     x(us_s1 / us_gm)))
    else:
        rows.append(("stonesoup, moment matching by gm_reduce_single", 1, T, unavailable(ss_gm), "", ""))
    if ok(ss_loop):
        us_loop = us(ss_loop[0][:, 1:])
        per_ep = np.median(ss_loop[0][:, 1:], axis=1) * 1e6
        rows.append((f"stonesoup, Python loop over {E} episodes (per-episode medians {per_ep.min():.0f}-"
                     f"{per_ep.max():.0f} us; loop / one episode = {us_loop / us_s1:.2f})",
                     E, T, f"{E * us_loop:.1f} (B x median)", f"{us_loop:.1f}", x(us_s1 / us_loop)))
    else:
        rows.append((f"stonesoup, Python loop over {E} episodes", E, T, unavailable(ss_loop), "", ""))
    rows.append(("armtrack", 1, T, f"{us_a1:.1f}", f"{us_a1:.1f}", x(us_s1 / us_a1)))
    for B in batches:
        Tb = T if B <= 1000 or args.steps_large is None else min(T, args.steps_large)
        tb, pb, _, mb = run_armtrack(p, zs[:B, :Tb], m0, keep=E)
        us_b = us(tb[1:])
        rows.append(("armtrack, batched", B, Tb, f"{us_b:.1f}", f"{us_b / B:.3f}", x(us_s1 / (us_b / B))))
        if ok(ss_loop):
            n = min(B, E)
            acc.append((f"armtrack B = {B} ({Tb} steps) vs the stonesoup loop, first {n} episodes: "
                        "max |position diff| (m) / |mode probability diff|",
                        f"{np.abs(pb[:n] - ss_loop[2][:n, :Tb]).max():.2e} / "
                        f"{np.abs(mb[:n] - ss_loop[4][:n, :Tb]).max():.2e}"))
        del tb, pb, mb
    if ok(ss):
        acc.append(("stonesoup (reference) step: us in the NumPy glue written here (mixing weights, moment "
                    "matching, log-likelihoods, mode probabilities) / in Stone Soup calls (medians)",
                    f"{us_glue:.0f} / {us_s1 - us_glue:.0f}"))

    cmd = "python " + " ".join(["benchmarks/imm.py", *(sys.argv[1:] if argv is None else argv)])
    when = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    table(f"IMM agreement, episode 0 ({T} steps); `{cmd}`, {when}", ["quantity", "value"], acc)
    table(f"IMM speed: us per filter step (predict + update + combined estimate), median over steps 2..T "
          f"(B = 1: median of {R} repeats); ratio = stonesoup (reference) us per episode-step / this row's "
          f"(higher = faster); load average at the end {os.getloadavg()[0]:.2f}; `{cmd}`, {when}",
          ["library", "B", "steps", "us/step", "us/episode-step", "ratio"], rows)
    print("\nStone Soup has no IMM: its rows are the IMM cycle built from Stone Soup's KalmanPredictor / "
          "KalmanUpdater (Joseph form) and types, with moment matching in float NumPy (reference) or by Stone "
          "Soup's gm_reduce_single.  Stone Soup has no batch axis: B episodes are a Python loop costing B x one "
          "episode (the loop row checks the scaling); armtrack advances all B episodes in one vectorised step.")


if __name__ == "__main__":
    main()
