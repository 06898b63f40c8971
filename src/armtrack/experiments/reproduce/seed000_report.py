"""Seed 000's comparison table and HTML report (rendering only; everything is computed in :mod:`seed000`)."""

from __future__ import annotations

import numpy as np

from armtrack.experiments.reproduce import seed000_budget as B0

__all__ = ["_comparison", "_report"]

_PAPER_KEY = {"gspf": "ours (PF)", "ilc": "[8] variable-gain ILC", "jac": "[9] joint-angle compensation",
              "arc": "[10] adaptive robust control", "adrc": "[11] ADRC (time-varying gain)"}


def _comparison(res, S):
    thr = S["threshold_m"] * 1e3
    header = ["method", "estimator", "controller", "RMSE (mm)", "max error (mm)",
              f"tracking time < {thr:g} mm (s)", "settled", "paper tracking time (s)", "compute (ms/frame)"]
    rows = []
    for m in res["methods"]:
        pk = _PAPER_KEY.get(m["key"])
        pt = res["paper"]["tracking_time_s"].get(pk) if pk else None
        bound = "< " if m["key"] == "gspf" else "≤ "
        rows.append([m["name"], m["estimator"], m["controller"],
                     f"{m['rmse_m'] * 1e3:.2f} ± {m['rmse_m_std'] * 1e3:.2f}",
                     f"{m['max_error_m'] * 1e3:.2f} ± {m['max_error_m_std'] * 1e3:.2f}",
                     f"{m['tracking_time_s']:.2f} ± {m['tracking_time_s_std']:.2f}",
                     f"{m['settled_fraction'] * 100:.0f}%" + (f" ({m['diverged_seeds']} diverged)"
                                                               if m.get("diverged_seeds") else ""),
                     (bound + f"{pt:g}") if pt is not None else "—",
                     f"{m['compute_ms_per_frame']:.2f} ± {m['compute_ms_per_frame_std']:.2f}"])
    dur = S["duration_s"]
    notes = [
        f"Mean ± std over {res['seeds']} seeds (same camera noise for every method at a given seed). RMSE and max "
        f"of the tool-to-target distance over t >= {S['window_start_s']:g} s; tracking time = first time after "
        f"which the distance stays below {thr:g} mm until the end of the {dur:g} s run (and for at least "
        f"{S['min_hold_s']:g} s), counted as {dur:g} s when it never settles (a lower bound; 'settled' gives the fraction that did). The arm starts at rest "
        f"{np.linalg.norm(S['start_offset_m']) * 1e3:.0f} mm above the target's start.",
        "The paper's tracking times (Fig. 8: < 15 s ours; 30, 28, 25, 20 s for refs [8]-[11]) come from an "
        "experiment whose target equation, camera noise, latency, particle numbers, baseline equations and "
        "definition of 'tracking time' are not given; ours are seconds of simulated time under the stated "
        "definition, so only the ordering can be compared, not the values.",
        "Baselines get the same camera: the optimal triangulation of each frame, held between frames and over "
        "drops, with no tracking filter and no latency compensation (a control paper's view of a vision sensor). "
        "The ablation table runs the same controllers on the GSPF + prediction reference, which separates the "
        "effect of the estimator from that of the control law.",
        "RMSE and max are over the seeds that did not diverge (a diverged episode, |qd| > 1000 rad/s, is "
        "dropped from the batch and counted in 'diverged_seeds' in results.json; it counts as never settled).",
        "Compute = wall time of the vision side per frame for one episode (B = 1: triangulation or filter "
        "step, prediction, IK warm start, joint velocity), mean ± std over the timed seeds; on a shared, loaded "
        "2-core machine. The joint controllers run at 500 Hz inside the simulation and are not included.",
    ]
    it = res.get("ilc_trials") or []
    if it and any(x["rmse_m"] is not None for x in it):
        best = min((x for x in it if x["rmse_m"] is not None), key=lambda x: x["rmse_m"])
        notes.append(f"[8] ILC is reported on its last trial ({it[-1]['trial']}); its best trial was {best['trial']} "
                     f"(RMSE {best['rmse_m'] * 1e3:.2f} mm, tracking time {best['tracking_time_s']:.2f} s). ILC learns "
                     "from the capture-aligned error of earlier runs of the *same* target motion, which no other "
                     "method may use; counting the learning trials, its time to track is "
                     f"{(it[-1]['trial'] - 1) * S['duration_s']:g} s of trials plus the last trial's tracking time.")
    return {"title": "Seed 000 Figs. 7-8: tracking the cosine target with an AUBO i5 (ours vs paper)",
            "header": header, "rows": rows, "notes": notes}


# ---------------------------------------------------------------------- report
def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _report(out_dir, res, S, log, err, plan, B, tracks, pc, p_log, pcap_true, ilc_log, ilc_err, o_log, o_err,
            o_groups):
    from armtrack.report.html import Report, fmt
    plt = _plt()
    rep = Report(out_dir, "Seed 000: particle-filter tracking of a moving target by an AUBO i5")
    rep.paragraph("Paper: P. Zhao, 'Moving Trajectory Tracking Method of Multi Degree of Freedom Manipulator "
                  "Based on Particle Filter Algorithm', JJMIE 2022. Reproduced: the closed-loop vision tracking "
                  "experiment of sec. 3 (Figs. 6-8) with the Gaussian-sum particle filter of eqs. 19-28, in the "
                  "principled form described below."
                  + (" QUICK RUN (shortened, few seeds): not the full experiment." if S.get("quick") else ""),
                  cls="note" if S.get("quick") else None)
    rep.heading("Set-up (every choice the paper leaves open)")
    cam = S["camera"]
    rep.raw("<ul>" + "".join(f"<li>{x}</li>" for x in [
        "Target: " + S["target"] + f"; {S['duration_s']:g} s.",
        f"Camera: stereo_rig() (AR0330 pair, 8 mm, 0.2 m baseline, 1.5 m from the workspace), {cam['fps']:g} fps, "
        f"pixel noise {cam['sigma_px']} px, latency {cam['latency_frames']} frames "
        f"({cam['latency_frames'] / cam['fps'] * 1e3:.1f} ms capture-to-delivery), {cam['p_drop'] * 100:g}% dropped "
        f"frames, no outliers. Triangulation depth noise is about 2 mm (lateral 0.14 mm) at 0.5 px.",
        "Estimators in pixel space (StereoPixelLikelihood, Gaussian): GSPF with G = "
        f"{S['gspf']['n_components']} components x M = {S['gspf']['n_samples']} samples (eqs. 19-28, Kotecha-Djuric "
        f"GSPF-I), SIR with N = {S['sir']['n_particles']} particles, UKF, and an IMM (Blom & Bar-Shalom) of a CV "
        f"mode (q = {S['imm']['q_cv']:g} m^2/s^3) and a CA mode, {S['imm']['p_switch'] * 100:g}% switching per frame, "
        "EKF-matched; and a Rao-Blackwellised PF (Chen & Liu's mixture Kalman filter; Doucet, Gordon & "
        f"Krishnamurthy's RBPF for jump Markov linear systems) with N = {S['rbpf']['n_particles']} particles over the "
        "same two modes and the pixel likelihood's noise classes, a Kalman filter per particle, modes and classes "
        "drawn from the optimal proposal. Each filter's motion model (CV, CA or Singer; the IMM's and the RBPF's CA density) and noise level are chosen "
        "by the predictive likelihood of held-out episodes (below); the session-6 tracker (CV, q = 0.02 m^2/s^3) is "
        "kept as an ablation.",
        "Track management, the same for every filter: a track starts from two consecutive triangulated points that "
        "agree (chi-square(3) gate at 0.999, then two-point differencing); a Gaussian-likelihood filter does not use "
        "a frame outside the same gate on its one-frame prediction (the particle filters' outlier mixture, where the "
        "condition has one, sees every frame); a track whose last 3 measured frames all fall outside the gate, or "
        "whose estimate turns non-finite, is deleted, counted and started again; after 0.5 s without a measurement "
        "the command holds and a reappearing target starts a new track.",
        "Latency compensation: the filter's full state [p, v, a] at the capture time is propagated by its own "
        "motion model over the latency to the delivery time t_k; the IK of that prediction and the joint rates "
        "q' = J^+ [v; 0], q'' = J^+ ([a; 0] - J' q') give a second-order polynomial per frame, and the reference "
        "moves from the previous frame's polynomial to the new one over one frame period by a quintic smoothstep "
        "(C2: no jump, no sawtooth), whose velocity and acceleration the servo feeds forward.",
        "Bound rows: the oracle is fed the true target state at each frame's capture time (same latency, no drops, "
        "no noise) and runs the same prediction, IK and servo; the true-model KF filters the triangulated points "
        "with the cosine target's exact linear model (a harmonic oscillator across the sweep, constant velocity "
        "along it): the best linear estimator.",
        "IK: Levenberg-Marquardt (ik_lm) on the full pose, tool pointing down, warm-started from the previous frame "
        "(one continuous branch); the arm starts at rest 0.15 m above the target's start.",
        f"Plant: AUBO i5 rigid-body dynamics (RK4, {S['plant']['dt_s'] * 1e3:g} ms, torque limits), a "
        f"{S['plant']['payload_kg_unknown_to_controllers']} kg tool payload unknown to every controller. "
        "Control at 500 Hz. The PF/UKF trackers send joint references to the robot's joint servo, modelled as "
        "computed torque on the nominal model with a PID outer loop (triple pole at -20 rad/s, clamped integral); "
        "joint-angle compensation and ILC send their position commands through the same servo.",
        "Baselines (the cited papers are not available; textbook forms of armtrack.control): [8] P-type ILC with "
        f"per-trial gains max(0.3, 0.8^k), zero-phase {S['ilc']['q_cutoff_hz']} Hz Q-filter, "
        f"{S['ilc']['trials']} trials, learning from the capture-aligned joint error, with trial rejection (a seed's "
        f"trial that diverges or exceeds {S['ilc']['reject_factor']:g}x its best accepted RMSE is discarded and its "
        "gain halved); [9] joint-angle compensation "
        "q_c = q_d + 0.2 e + 2 int e (|int e| <= 0.02 rad s) through the servo; [10] adaptive robust (sliding surface s = e' + 20 e, "
        "K_D = 20 M_ii, adaptive switching gain); [11] linear ADRC (omega_c = 20, omega_o = 80 rad/s, b0 = 1/M_ii). "
        "They get the raw triangulated target, held between frames, without latency compensation.",
    ]) + "</ul>")

    # ---- main table
    rep.heading("Comparison (Figs. 7-8)")
    c = res["comparison"]
    rep.table(c["header"], c["rows"], caption=c["title"])
    for n_ in c["notes"]:
        rep.paragraph(n_, cls="note")
    rep.heading("Ablations: estimator vs controller", 3)
    rep.table(["method", "RMSE (mm)", "max (mm)", "tracking time (s)", "settled", "tracking time < 10 mm (s)"],
              [[a["name"], f"{a['rmse_m'] * 1e3:.2f} ± {a['rmse_m_std'] * 1e3:.2f}",
                f"{a['max_error_m'] * 1e3:.2f} ± {a['max_error_m_std'] * 1e3:.2f}",
                f"{a['tracking_time_s']:.2f} ± {a['tracking_time_s_std']:.2f}", f"{a['settled_fraction'] * 100:.0f}%",
                f"{a['tracking_time_10mm_s']:.2f} ± {a['tracking_time_10mm_s_std']:.2f}"] for a in res["ablations"]])
    B0.report_models(rep, res)
    B0.report_budget(rep, res, plt)
    g_rows = []
    for k, g in res["goals"].items():
        nm = next((m["name"] for m in res["methods"] if m["key"] == k), k)
        g_rows.append([nm, f"{g['rmse_m'] * 1e3:.2f}", f"{g['commanded_rmse_m'] * 1e3:.2f}",
                       f"{g['control_share']:.2f}", f"{g['settled_within_3s'] * 100:.0f}%",
                       ", ".join(("met: " if v else "NOT met: ") + c for c, v in g["meets"].items())])
    rep.table(["tracker", "closed-loop RMSE (mm)", "commanded target RMSE (mm)", "closed / commanded",
               "settled < 5 mm within 3 s", "goals"], g_rows,
              caption="The nominal goals (closed / commanded <= 1.3, RMSE <= 2.5 mm, settled within 3 s in >= 95% "
                      "of seeds), per tracker with prediction.")
    rep.paragraph(_goals_reading(res), cls="note")
    rep.table(["method", "tracking time < 10 mm (s)", "settled < 10 mm"],
              [[m["name"], f"{m['tracking_time_10mm_s']:.2f} ± {m['tracking_time_10mm_s_std']:.2f}",
                f"{m['settled_fraction_10mm'] * 100:.0f}%"] for m in res["methods"]],
              caption="The main methods at a 10 mm threshold.")

    # ---- Fig. 6: trajectory
    b0 = 0
    gi = [p[0] for p in plan].index("gspf")
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.6))
    tr = tracks["gspf"]
    ax[0].plot(p_log[:, b0, 1], p_log[:, b0, 0], "k-", lw=2, label="target (true)")
    ax[0].plot(tr.z_tri[:, b0, 1], tr.z_tri[:, b0, 0], ".", ms=3, color="0.6", label="triangulated")
    ax[0].plot(tr.p_est[:, b0, 1], tr.p_est[:, b0, 0], "-", color="tab:blue", lw=1, label="GSPF estimate")
    ax[0].plot(log.tool_pos[:, gi * B + b0, 1], log.tool_pos[:, gi * B + b0, 0], "--", color="tab:red", lw=1.2,
               label="tool (PF tracker)")
    ax[0].set_xlabel("y (m)")
    ax[0].set_ylabel("x (m)")
    ax[0].set_title("Fig. 6 equivalent: cosine target in the plane z = 0.2 m")
    ax[0].legend(fontsize=8)
    ax[0].set_aspect("equal", adjustable="datalim")
    for i_, lab in enumerate("xyz"):
        ax[1].plot(log.t, p_log[:, b0, i_], "k-", lw=1.5)
        ax[1].plot(log.t, log.tool_pos[:, gi * B + b0, i_], "--", lw=1, label=f"tool {lab}")
    ax[1].set_xlabel("t (s)")
    ax[1].set_ylabel("position (m)")
    ax[1].set_title("target (black) and tool, seed 0")
    ax[1].legend(fontsize=8)
    rep.figure(fig, "fig6_trajectory", "True target, triangulated points, GSPF estimate and tool path (seed 0).")

    # ---- Fig. 7: comparison
    main_keys = [k for k in ("gspf", "sir", "ukf", "imm", "rbpf", "jac", "arc", "adrc", "oracle") if k in {p[0] for p in plan}]
    labels = {p[0]: p[1] for p in plan}
    fig, ax = plt.subplots(1, 2, figsize=(13, 4.8))
    ax[0].plot(p_log[:, b0, 1], p_log[:, b0, 0], "k-", lw=2.5, label="target")
    for k in main_keys:
        i_ = [p[0] for p in plan].index(k)
        ax[0].plot(log.tool_pos[:, i_ * B + b0, 1], log.tool_pos[:, i_ * B + b0, 0], lw=1, label=labels[k])
    ax[0].plot(ilc_log.tool_pos[:, b0, 1], ilc_log.tool_pos[:, b0, 0], lw=1, label="[8] ILC (last trial)")
    ax[0].set_xlabel("y (m)")
    ax[0].set_ylabel("x (m)")
    ax[0].legend(fontsize=7)
    ax[0].set_title("Fig. 7 equivalent: tool paths, seed 0")
    for k in main_keys:
        i_ = [p[0] for p in plan].index(k)
        e = err[:, i_ * B:(i_ + 1) * B] * 1e3
        med = np.median(e, axis=1)
        l_, = ax[1].semilogy(log.t, med, lw=1, label=labels[k])
        ax[1].fill_between(log.t, np.percentile(e, 10, axis=1), np.percentile(e, 90, axis=1), color=l_.get_color(),
                           alpha=0.15)
    e = ilc_err * 1e3
    l_, = ax[1].semilogy(ilc_log.t, np.median(e, axis=1), lw=1, label="[8] ILC (last trial)")
    ax[1].fill_between(ilc_log.t, np.percentile(e, 10, axis=1), np.percentile(e, 90, axis=1), color=l_.get_color(),
                       alpha=0.15)
    ax[1].axhline(S["threshold_m"] * 1e3, color="k", ls=":", lw=1)
    ax[1].set_xlabel("t (s)")
    ax[1].set_ylabel("tool-to-target distance (mm)")
    ax[1].set_title(f"median and 10-90% band over {B} seeds")
    ax[1].legend(fontsize=7)
    rep.figure(fig, "fig7_comparison", "Tool paths of every method against the target (left) and the "
               "tool-to-target distance over time (right; dotted: the tracking threshold).")

    # ---- Fig. 8: tracking time bars
    fig, ax = plt.subplots(figsize=(11, 4.6))
    ms = res["methods"]
    xs = np.arange(len(ms))
    for i_, m in enumerate(ms):
        pts = [x if x is not None else S["duration_s"] for x in m["per_seed"]["tracking_time_s"]]
        ax.bar(i_ - 0.2, m["tracking_time_s"], 0.38, yerr=m["tracking_time_s_std"], capsize=3, color="tab:blue",
               alpha=0.8, label="ours (mean ± std)" if i_ == 0 else None)
        ax.plot(np.full(len(pts), i_ - 0.2) + np.linspace(-0.1, 0.1, len(pts)), pts, "k.", ms=3,
                label="per seed (never settled = run length)" if i_ == 0 else None)
        pk = _PAPER_KEY.get(m["key"])
        if pk:
            ax.bar(i_ + 0.2, res["paper"]["tracking_time_s"][pk], 0.38, color="tab:orange", alpha=0.6, hatch="//",
                   label="paper (Fig. 8)" if m["key"] == "gspf" else None)
    ax.axhline(S["duration_s"], color="0.4", ls="--", lw=1, label="our run length")
    ax.set_xticks(xs)
    ax.set_xticklabels([m["name"].replace(" + prediction", "\n+ prediction").replace(": ", ":\n") for m in ms],
                       fontsize=7)
    ax.set_ylabel("tracking time (s)")
    ax.set_title(f"Fig. 8 equivalent: time until the error stays below {S['threshold_m'] * 1e3:g} mm")
    ax.legend(fontsize=8)
    rep.figure(fig, "fig8_tracking_time", "Tracking time per method (bars: mean ± std over seeds; dots: seeds), "
               "beside the paper's reported values. Not the same experiment: compare orderings, not values.")

    # ---- estimator error with 2 sigma bands
    fig, ax = plt.subplots(3, 2, figsize=(12, 7), sharex=True)
    for j, k in enumerate(("gspf", "ukf")):
        tr = tracks[k]
        d = (tr.p_est[:, b0] - pcap_true[:, b0]) * 1e3
        sd = np.sqrt(np.einsum("kii->ki", tr.cov_est[:, b0])) * 1e3
        for i_, lab in enumerate("xyz"):
            a = ax[i_, j]
            a.fill_between(tr.t, -2 * sd[:, i_], 2 * sd[:, i_], color="tab:blue", alpha=0.2, label="±2σ")
            a.plot(tr.t, d[:, i_], "k-", lw=0.8, label="error")
            a.set_ylabel(f"{lab} error (mm)")
            a.set_ylim(-8, 8)
            if i_ == 0:
                a.set_title(f"{res['estimators'][k]['name']}: error at capture time, seed 0; "
                            f"2σ coverage {res['estimators'][k]['coverage_2sigma'] * 100:.0f}%", fontsize=9)
                a.legend(fontsize=7)
        ax[2, j].set_xlabel("delivery time (s)")
    rep.figure(fig, "fig_estimator_error", "Estimator error per axis with the filter's own ±2σ band (x is mostly "
               "the camera's depth direction).")
    rep.table(["estimator", "RMSE (mm)", "RMSE x, y, z (mm)", "2σ coverage (all seeds, t >= window)"],
              [[v["name"], v["rmse_m"] * 1e3, ", ".join(f"{x * 1e3:.2f}" for x in v["rmse_axis_m"]),
                f"{v['coverage_2sigma'] * 100:.1f}%"] for v in res["estimators"].values()],
              caption="Estimate of the target at the capture time (before prediction).")

    # ---- ILC
    fig, ax = plt.subplots(figsize=(6, 3.6))
    tri = [x for x in res["ilc_trials"] if x["rmse_m"] is not None]
    ax.errorbar([x["trial"] for x in tri], [x["rmse_m"] * 1e3 for x in tri], [x["rmse_m_std"] * 1e3 for x in tri],
                marker="o", capsize=3)
    for x in tri:
        txt = ", ".join(t for t in (f"{x['diverged_seeds']} diverged" if x.get("diverged_seeds") else "",
                                    f"{x['rejected_seeds']} rejected" if x.get("rejected_seeds") else "") if t)
        if txt:
            ax.annotate(txt, (x["trial"], x["rmse_m"] * 1e3), fontsize=7, textcoords="offset points",
                        xytext=(0, 8), ha="center")
    ax.set_xlabel("trial")
    ax.set_ylabel("RMSE (mm)")
    ax.set_title("[8] variable-gain ILC: RMSE per trial")
    rep.figure(fig, "fig_ilc_trials", "ILC learning curve (mean ± std over the seeds that did not diverge; a "
               "diverged seed is dropped from its trial and counted; a rejected trial, diverged or worse than the seed's "
               "best by the reject factor, is not learned from). The table reports the last trial; the learning "
               "trials before it are not counted in its tracking time.")

    # ---- other targets
    rep.heading("The PF tracker on other target motions")
    fig, ax = plt.subplots(1, len(list(res["other_targets"])), figsize=(15, 3.6), sharey=True)
    for j, nm in enumerate(list(res["other_targets"])):
        for g_i, g in enumerate(o_groups):
            if g.name.startswith(nm + ":"):
                e = o_err[:, np.asarray(g.rows)] * 1e3
                ax[j].semilogy(o_log.t, np.median(e, axis=1), lw=1, label=g.name.split(":")[1].upper())
        ax[j].axhline(S["threshold_m"] * 1e3, color="k", ls=":", lw=1)
        ax[j].set_title(nm)
        ax[j].set_xlabel("t (s)")
    ax[0].set_ylabel("median distance (mm)")
    ax[0].legend(fontsize=8)
    rep.figure(fig, "fig_other_targets", "GSPF and UKF trackers (with prediction, same servo) on the helix, "
               "figure-8, Lissajous and Singer (random manoeuvre, sigma_a = 0.005 m/s^2, tau = 2 s) targets; "
               "default parameters otherwise; median over seeds.")
    rows = []
    for nm, d in res["other_targets"].items():
        for k, v in d.items():
            rows.append([nm, k.upper(), f"{v['rmse_m'] * 1e3:.2f} ± {v['rmse_m_std'] * 1e3:.2f}",
                         f"{v['max_error_m'] * 1e3:.2f} ± {v['max_error_m_std'] * 1e3:.2f}",
                         f"{v['tracking_time_s']:.2f} ± {v['tracking_time_s_std']:.2f}",
                         f"{v['settled_fraction'] * 100:.0f}%"])
    rep.table(["target", "tracker", "RMSE (mm)", "max (mm)", "tracking time (s)", "settled"], rows)

    B0.report_conditions(rep, res, plt)

    rep.heading("Why our numbers differ from the paper's")
    for p_ in [
        "The paper prints no equation for its target, baselines or tracking time and no noise, latency or particle "
        "numbers; Fig. 6's axes are garbled in the text. Our target is the principled reconstruction CosineTarget, "
        "our baselines are textbook forms, and 'tracking time' has the explicit definition above. Our seconds are "
        "therefore not the paper's seconds.",
        "In this set-up the error floor is set by the camera: 0.5 px at 1.5 m with a 0.2 m baseline gives ~2 mm "
        "depth noise per frame, so a 5 mm threshold is near the noise floor; with 2 frames of latency the raw "
        "reference lags by ~80 ms, about 10 mm at the target's 0.13 m/s peak speed. Methods without a motion model "
        "and prediction cannot stay below 5 mm whatever the control law; that, not the controller, is the main "
        "difference, as the ablation table shows.",
        "All controllers are simulated on the same rigid-body AUBO i5 with an unknown 0.5 kg payload; none of them "
        "was tuned toward the paper's numbers (nominal bandwidth 20 rad/s throughout).",
    ]:
        rep.paragraph(p_)
    rep.json_block({k: v for k, v in res.items() if k not in ("methods",)})
    rep.write()


def _goals_reading(res) -> str:
    """What the budget says about the goals (written from the numbers of this run)."""
    b = res["budget"]

    def mm(k, p):
        return b[k][p]["rmse_m"] * 1e3

    pf = [k for k in ("gspf", "sir", "rbpf") if k in b]
    gauss = [k for k in ("ukf", "imm") if k in b]
    worst = max(b[k]["control_share"] for k in pf + gauss)
    est = ", ".join("%s %.2f" % (k.upper(), mm(k, "estimate")) for k in pf + gauss)
    pred = ", ".join("%s %.2f" % (k.upper(), mm(k, "prediction")) for k in pf + gauss)
    ik = max(mm(k, "reference") for k in pf)
    by = {m["key"]: m for m in res["methods"]}
    ratio = float(np.mean([by[k]["max_error_m"] / by[k]["rmse_m"] for k in pf + gauss if k in by]))
    servo = max(mm(k, "servo") for k in pf)
    return (f"Reading the budget: control adds at most {100 * (worst - 1):.0f}% to the commanded target's error "
            f"(IK and servo parts up to {ik:.2f} and {servo:.2f} mm for the particle filters). What remains is the "
            f"commanded target itself: the estimate at capture ({est} mm) and its prediction over the latency "
            f"({pred} mm). The bound rows show that this is the motion model, not control: with the true state the "
            f"same pipeline reaches {mm('oracle', 'total'):.2f} mm, and a Kalman filter that knows the target's true "
            f"motion {mm('true_kf', 'total'):.2f} mm. The GSPF and SIR filters keep a constant-velocity model (see "
            "the model choice above), which is why their prediction part exceeds the UKF's, the IMM's and the "
            "RBPF's (which carries the CA mode in its per-particle Kalman filters). Settling below 5 mm within "
            "3 s needs the maximum error over the rest of the run below 5 mm; the trackers' max / RMSE ratio is "
            f"{ratio:.1f}, so that needs an RMSE of about {5.0 / ratio:.1f} mm, below every pixel-only tracker here.")
