"""Gain tuning by batched central differences against a cross-entropy search (issue 17, part 3).

Run:  python benchmarks/tuning.py [--candidates 1000] [--per-generation 100] [--evals 10]
                                  [--duration 2] [--seed 0]

The problem (:class:`armtrack.experiments.tuning_runs.PDNoiseProblem`):
puma560, PD + gravity compensation, per-joint Kp and Kd (12 log-gains),
joint-sensor noise (1e-4 rad, 2e-2 rad/s, the same in every lane), torque
limits, cost = mean (e / 1 mrad)^2 + mean (dtau / 1 N m per step)^2 over a
2 s sine on every joint (RK4, 1 kHz, fused loop).

* Levenberg-Marquardt: evaluation 1 is one batched scan of 25 critically
  damped candidates along a common natural frequency (the start), then
  ``--evals - 1`` iterations of 25 lanes each (centre + 24 central
  differences), each giving the cost and the Jacobian.
* Cross-entropy: ``--candidates`` candidates in generations of
  ``--per-generation`` (each one batched simulation), elites of all so far.

Prints the best cost of each, its two terms, the wall times and both
convergence curves (best cost after each batched evaluation).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from armtrack.control.tuning import cross_entropy, levenberg_marquardt
from armtrack.experiments.tuning_runs import PDNoiseProblem

from _common import table


def terms(P, z):
    log = P.simulate(z[None])
    e = float(np.sqrt(np.mean(log.error ** 2)))
    d = float(np.sqrt(np.mean(np.diff(log.tau, axis=0) ** 2)))
    return e, d


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--candidates", type=int, default=1000)
    ap.add_argument("--per-generation", type=int, default=100)
    ap.add_argument("--evals", type=int, default=10, help="batched evaluations of the LM tuner (incl. the scan)")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=0, help="CEM's sampling seed")
    args = ap.parse_args()
    P = PDNoiseProblem(duration=args.duration)
    P.cost(P.scan(3))                                   # compile / load the Numba cache

    t0 = time.perf_counter()
    S = P.scan(2 * P.p + 1)
    cs = P.cost(S)
    z0 = S[int(np.argmin(cs))]
    t_scan = time.perf_counter() - t0
    lm = levenberg_marquardt(P.evaluate, z0, P.lo, P.hi, h=1e-3, max_evals=args.evals - 1)
    t_lm = t_scan + float(lm.wall_s[-1])

    t0 = time.perf_counter()
    ce = cross_entropy(P.evaluate, P.lo, P.hi, np.random.default_rng(args.seed), candidates=args.candidates,
                       per_generation=args.per_generation)
    t_ce = time.perf_counter() - t0

    rows = []
    for name, res, evals, cands, wall in (
            ("Levenberg-Marquardt (scan + LM)", lm, 1 + lm.evaluations, len(S) + lm.evaluations * lm.lanes, t_lm),
            (f"cross-entropy, {args.candidates} candidates", ce, ce.evaluations, args.candidates, t_ce)):
        e, d = terms(P, res.z)
        rows.append((name, evals, cands, f"{res.cost:.4f}", f"{e * 1e3:.3f}", f"{d:.3f}", f"{wall:.1f}"))
    table(f"{P.robot}: PD + gravity compensation, 12 log-gains, sensor noise ({P.sigma_q:g} rad, "
          f"{P.sigma_qd:g} rad/s), torque limits {P.tlim} N m, {P.duration:g} s at 1 kHz",
          ["method", "batched evaluations", "simulated candidates", "best cost", "RMS error (mrad)",
           "RMS torque step (N m)", "wall (s)"], rows)
    print(f"\nLM / CEM best cost: {lm.cost / ce.cost:.3f} (target <= 1.01); wall CEM / LM: {t_ce / t_lm:.1f}x")
    print("LM best cost after each evaluation (1 = scan):",
          " ".join(f"{c:.3f}" for c in [float(np.min(cs))] + list(lm.history_best)))
    print("CEM best cost after each generation:", " ".join(f"{c:.3f}" for c in ce.history_best))
    Kp, Kd = P.gains(lm.z)
    print("LM gains  Kp:", np.array2string(Kp[0], precision=1), " Kd:", np.array2string(Kd[0], precision=2))
    wn = np.sqrt(Kp[0] / P.Mdiag)
    print("natural frequencies sqrt(Kp / M_jj) (rad/s):", np.array2string(wn, precision=1),
          " damping ratios:", np.array2string(Kd[0] / (2 * P.Mdiag * wn), precision=2))


if __name__ == "__main__":
    main()
