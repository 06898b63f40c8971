"""Metrics of scenario runs, and the sweep entry points that simulate and measure.

:func:`error_series` is a run's tracking error (m for task references and
moving targets, rad for joint references); :func:`metrics_per_episode` and
:func:`metrics_of` reduce it to scalars.  :func:`run_metrics` (one run) and
:func:`run_metrics_batch` (runs that differ only in batchable overrides and
seed, simulated as the episodes of one batched simulation) are what a sweep
calls.
"""

from __future__ import annotations

import numpy as np

from armtrack.experiments.build import Scenario, _simulate, build, episode_overrides, simulate_kwargs, simulate_scenario
from armtrack.experiments.schema import as_spec

__all__ = ["error_series", "metrics_per_episode", "metrics_of", "run_metrics", "run_metrics_batch"]


def error_series(sc: Scenario, log) -> tuple[np.ndarray, np.ndarray, str]:
    """Tracking error norm (T, B) and the per-axis errors, in metres (task / target) or rad (joint)."""
    if sc.vision is not None:
        tr = sc.vision["truth"]
        e = tr.at(log.t) + tr.offset - log.tool_pos
        return np.linalg.norm(e, axis=-1), e, "m"
    if sc.task_ref is not None:
        pd_ = np.asarray(sc.task_ref.sample(log.t).p)               # (T, 3)
        e = pd_[:, None, :] - log.tool_pos
        return np.linalg.norm(e, axis=-1), e, "m"
    e = log.error
    return np.linalg.norm(e, axis=-1), e, "rad"


def metrics_per_episode(sc: Scenario, log) -> list[dict]:
    """Scalar metrics of each episode of a run."""
    en, _, unit = error_series(sc, log)
    t = log.t
    thr = sc.spec.metrics.threshold
    w = sc.spec.metrics.window
    steps = [e for e in sc.spec.disturbances if e.type == "payload_step"]
    out = []
    for b in range(en.shape[1]):
        e = en[:, b]
        m = {"unit": unit, "rms_error": float(np.sqrt(np.mean(e**2))), "max_error": float(e.max()),
             "final_error": float(e[-1])}
        if w:
            sel = (t >= w[0]) & (t <= w[1])
            if sel.any():
                m["rms_error_window"] = float(np.sqrt(np.mean(e[sel] ** 2)))
        above = np.flatnonzero(e >= thr)
        if above.size == 0:
            m["convergence_time"] = 0.0
        elif above[-1] == len(t) - 1:
            m["convergence_time"] = None       # never settles within the run
        else:
            m["convergence_time"] = float(t[above[-1] + 1])
        if steps:
            sel = t >= steps[0].values["t"]
            m["payload_peak_error"] = float(e[sel].max()) if sel.any() else None
        if sc.vision is not None:
            tk = sc.vision["track"]
            m["compute_ms_per_frame"] = float(1e3 * np.nanmean(tk.compute_s[:, b]))
            pe = tk.p_est[:, b]
            ok = np.all(np.isfinite(pe), axis=-1)
            if ok.any():
                truth = sc.vision["truth"].at(np.asarray(tk.t_capture)[ok])[:, b]
                m["estimator_rmse"] = float(np.sqrt(np.mean(np.sum((pe[ok] - truth) ** 2, axis=-1))))
        out.append(m)
    return out


def metrics_of(sc: Scenario, log) -> dict:
    """Scalar metrics of a run: means over its episodes (``None`` if any episode never settles)."""
    per = metrics_per_episode(sc, log)
    if len(per) == 1:
        return per[0]
    out = {"unit": per[0]["unit"]}
    for k in per[0]:
        if k == "unit":
            continue
        vals = [p[k] for p in per]
        out[k] = None if any(v is None for v in vals) else float(np.mean(vals))
    return out


def run_metrics(spec) -> dict:
    """Sweep entry point: simulate a scenario (a ScenarioSpec or a scenario dict) and return its metrics."""
    sc, log = simulate_scenario(as_spec(spec))
    return metrics_of(sc, log)


def run_metrics_batch(specs: list, overrides: list, progress=None) -> list:
    """Simulate runs that differ only in batchable overrides and seed as ONE batched simulation.

    Parameters
    ----------
    specs : list of resolved scenarios (dicts or ScenarioSpecs), identical but for ``overrides`` and ``seed``
    overrides : list of dict
        Each run's overrides (path -> value); every path is batchable
        (:func:`armtrack.experiments.build.batchable`).
    progress : callable(fraction), optional
        Passed to :func:`armtrack.sim.simulate`.

    Returns
    -------
    list of metrics dicts, one per run, equal to running each alone (the
    per-episode seeds make a batch equal to single runs).
    """
    base = as_spec(specs[0])
    if base.episodes != 1 or base.reference is None:
        return [run_metrics(s) for s in specs]
    sc = build(base, B=len(specs))
    params, events = episode_overrides(sc, overrides)
    seeds = [s.seed if hasattr(s, "seed") else s["seed"] for s in specs]
    log = _simulate(**simulate_kwargs(sc, params=params, disturbances=events, seed=seeds, progress=progress))
    return metrics_per_episode(sc, log)
