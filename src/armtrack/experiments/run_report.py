"""``report.html`` of one scenario run: metrics table and the standard figures."""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from armtrack.experiments.metrics import error_series
from armtrack.report.html import Report


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def write_run_report(out: Path, sc, log, met: dict, episode: int = 0, verification: dict | None = None) -> Path:
    """Figures: per-axis tracking, error norm, joint angles, velocities and commands.

    Parameters
    ----------
    out : the run folder
    sc : Scenario (:func:`armtrack.experiments.build.build`)
    log : RunLog
    met : dict of the run's metrics
    episode : int
        The episode drawn.
    verification : dict, optional
        ``verification.json`` of the run.
    """
    plt = _plt()
    spec = sc.spec
    rep = Report(out, f"armtrack run: {spec.name}")
    if spec.reference is not None:
        what = f"reference {spec.reference.type} ({spec.reference.space} space)"
    else:
        cam = spec.camera
        what = (f"moving target {spec.target.type} seen by a stereo camera ({cam.fps:g} fps, "
                f"{cam.sigma_px:g} px noise, {cam.latency_frames} frames latency) · estimator "
                f"{spec.estimator.type}" + (" + prediction" if spec.estimator.predict else ""))
    rep.paragraph(f"robot {spec.robot.model} · plant {spec.plant.type} · controller "
                  f"{spec.controller.type} · {what} · {spec.duration:g} s at dt = {spec.dt:g} s · "
                  f"{sc.B} episode(s) · seed {spec.seed}")
    rows = [[k, v] for k, v in met.items()]
    rep.heading("Metrics")
    rep.table(["metric", "value"], rows, caption=f"error unit: {met.get('unit')}; means over episodes")
    t = log.t
    en, e, unit = error_series(sc, log)
    b = min(episode, log.B - 1)
    if sc.task_ref is not None:
        pd_ = np.asarray(sc.task_ref.sample(t).p)
        fig, ax = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
        for i, nm in enumerate("xyz"):
            ax[i].plot(t, pd_[:, i], "r-", label="reference")
            ax[i].plot(t, log.tool_pos[:, b, i], "b--", label="tool")
            ax[i].set_ylabel(f"{nm} [m]")
        ax[0].legend(loc="upper right")
        ax[-1].set_xlabel("t [s]")
        rep.figure(fig, "tracking", "Per-axis tracking of the tool (episode %d)" % b)
    if sc.vision is not None:
        tr, tk = sc.vision["truth"], sc.vision["track"]
        pt = tr.at(t)[:, b] + tr.offset
        fig, ax = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
        for i, nm in enumerate("xyz"):
            ax[i].plot(t, pt[:, i], "r-", label="target (+ offset)")
            ax[i].plot(t, log.tool_pos[:, b, i], "b--", label="tool")
            ax[i].set_ylabel(f"{nm} [m]")
        ax[0].legend(loc="upper right")
        ax[-1].set_xlabel("t [s]")
        rep.figure(fig, "tracking", "Tool following the moving target, per axis (episode %d)" % b)
        ok = np.all(np.isfinite(tk.p_est[:, b]), axis=-1)
        if ok.any():
            tc = np.asarray(tk.t_capture)[ok]
            err = tk.p_est[ok, b] - tr.at(tc)[:, b]
            sd = np.sqrt(np.maximum(np.einsum("kii->ki", tk.cov_est[ok, b]), 0.0))
            fig, ax = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
            for i, nm in enumerate("xyz"):
                ax[i].fill_between(tc, -2e3 * sd[:, i], 2e3 * sd[:, i], color="0.8", label="±2σ (filter)")
                ax[i].plot(tc, 1e3 * err[:, i], "k-", lw=0.8, label="estimate − truth")
                ax[i].set_ylabel(f"{nm} [mm]")
            ax[0].legend(loc="upper right", fontsize=8)
            ax[-1].set_xlabel("capture time [s]")
            inside = float(np.mean(np.abs(err) <= 2 * sd))
            rep.figure(fig, "estimator_error", f"Estimator error with its ±2σ band ({100 * inside:.0f} % of "
                                               f"samples inside; {spec.estimator.type})")
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.semilogy(t, np.maximum(en[:, b], 1e-12))
    ax.axhline(spec.metrics.threshold, color="k", ls=":", label="threshold")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"|e| [{unit}]")
    ax.legend()
    rep.figure(fig, "error_norm", "Tracking error norm")
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for j in range(log.n):
        ax[0].plot(t, log.q[:, b, j], label=f"q{j + 1}")
        ax[1].plot(t, log.qd[:, b, j])
        ax[2].plot(t, log.tau[:, b, j])
    ax[0].set_ylabel("q [rad]")
    ax[1].set_ylabel("qd [rad/s]")
    kind = log.meta.get("command_type", "command")
    ax[2].set_ylabel({"torque": "tau [N m]", "position": "q_cmd [rad]", "velocity": "qd_cmd [rad/s]"}.get(kind, kind))
    ax[2].set_xlabel("t [s]")
    ax[0].legend(ncol=min(6, log.n), fontsize=8)
    rep.figure(fig, "joints", "Joint angles, velocities and commands")
    if verification is not None:
        rep.heading("Offline verification")
        ok = verification.get("feasible")
        rep.raw(f'<p class="{"good" if ok else "bad"}">{"feasible" if ok else "NOT feasible"}: valid ratio '
                f'{100 * float(verification.get("valid_ratio", 0.0)):.2f} % of samples</p>')
        fv = verification.get("first_violation")
        if fv:
            rep.paragraph(f"first violation: {json.dumps(fv, default=str)}")
        counts = verification.get("counts") or {}
        if counts:
            rep.table(["check", "samples flagged"], [[k, v] for k, v in counts.items()])
        rep.raw('<p>Full result: <a href="verify/verification.txt">verification.txt</a>, '
                '<a href="verify/verification.json">verification.json</a>.</p>')
    rep.heading("3-D replay")
    rep.raw('<p><a href="replay.html">Open the replay</a> (self-contained; play, pause, scrub; '
            'violations highlighted on the timeline).</p>'
            '<iframe src="replay.html" title="3-D replay" style="width:100%;height:560px;border:1px solid #ccd">'
            '</iframe>')
    rep.raw(f"<p>Resolved scenario: <code>{html.escape('scenario.resolved.toml')}</code>; run log: "
            f"<code>run/</code>.</p>")
    return rep.write()
