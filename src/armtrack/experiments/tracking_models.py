"""Choosing a tracker's motion model by the measurement likelihood on held-out data.

A tracking filter's motion model (constant velocity, constant acceleration,
Singer) and its noise level decide how much it smooths and how far it can
be extrapolated over the camera latency.  They are chosen here the way a
statistician would, not by the closed-loop metric: every candidate filters
the measurements of *held-out* episodes (seeds never used for evaluation),
and the candidate whose one-frame predictions give the measurements the
highest total log-likelihood wins
(:func:`~armtrack.experiments.tracking_vision._predictive_loglik`).  The
likelihood rewards a model that predicts the next frame sharply *and*
correctly, which is what latency compensation needs.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

__all__ = ["MOTION_GRID", "QUICK_GRID", "heldout_loglik", "select_motion"]

#: Candidates ``(motion, q, tau)``: q on a log grid per model (CV: m² s⁻³; CA: m² s⁻⁵; Singer: σ_a² in
#: m² s⁻⁴ with time constant tau, s).
MOTION_GRID = (
    *[("cv", q, 1.0) for q in (0.002, 0.005, 0.02, 0.05, 0.2)],
    *[("ca", q, 1.0) for q in (0.001, 0.003, 0.01, 0.03, 0.1)],
    *[("singer", s2, tau) for s2 in (0.005, 0.02, 0.08) for tau in (0.5, 2.0, 8.0)],
)

#: A smaller grid for quick runs.
QUICK_GRID = (("cv", 0.005, 1.0), ("cv", 0.02, 1.0), ("ca", 0.003, 1.0), ("ca", 0.01, 1.0),
              ("singer", 0.02, 2.0))


def heldout_loglik(setup, spec, p_capture, seeds, *, window_start=1.0, stream=0):
    """Mean over episodes of the summed predictive log-likelihood of frames with ``t >= window_start``.

    Returns ``(mean, std, n_frames)``: per-episode sums averaged over the
    held-out ``seeds`` (and their spread), and the frames scored per episode.
    """
    from armtrack.experiments.tracking_vision import episode_rngs, run_vision
    gm, ge = episode_rngs(seeds, stream)
    tr = run_vision(setup, replace(spec, predict=False), p_capture, gm, ge)
    w = tr.t >= window_start
    ll = tr.loglik[w]
    per = np.nansum(ll, axis=0)
    return float(per.mean()), float(per.std()), int(np.isfinite(ll).sum(axis=0).mean())


def select_motion(setup, spec, p_capture, seeds, grid=MOTION_GRID, *, window_start=1.0, progress=None):
    """The candidate of ``grid`` with the highest held-out log-likelihood for the filter of ``spec``.

    Returns ``(best_spec, table)``; ``table`` lists every candidate with its
    mean and std log-likelihood (nats per episode), sorted best first.  A
    candidate whose filter fails numerically scores ``-inf``.
    """
    rows = []
    for i, (motion, q, tau) in enumerate(grid):
        if progress:
            progress(i, len(grid), f"{spec.name}: {motion} q={q:g}")
        cand = replace(spec, motion=motion, q=float(q), tau=float(tau))
        with np.errstate(all="ignore"):
            try:
                m, sd, nf = heldout_loglik(setup, cand, p_capture, seeds, window_start=window_start)
            except np.linalg.LinAlgError:
                m, sd, nf = -np.inf, 0.0, 0
        if not np.isfinite(m):
            m = -np.inf
        rows.append({"motion": motion, "q": float(q), "tau": float(tau), "loglik": m, "loglik_std": sd,
                     "frames": nf})
    rows.sort(key=lambda r: -r["loglik"])
    best = rows[0]
    return replace(spec, motion=best["motion"], q=best["q"], tau=best["tau"]), rows
