"""Report and figures of ``armtrack reproduce transfer`` (rendering only: everything is computed before)."""

from __future__ import annotations

import html

import numpy as np

from armtrack.report.html import Report

LAB = {"a": "(a) feedback only", "b": "(b) ILC on the path", "c": "(c) identified model",
       "d": "(d) model + RBF residual", "o": "oracle: true-model feedforward"}
COL = {"a": "tab:gray", "b": "tab:green", "c": "tab:blue", "d": "tab:orange", "o": "k"}
FIG_PATH = "lissajous"


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _fig_error_time(t, tool_err, paths, S, name):
    plt = _plt()
    i = paths.index(name) if name in paths else 0
    fig, axs = plt.subplots(1, 2, figsize=(12, 4))
    for r in "abcdo":
        e = np.linalg.norm(tool_err[r][:, i * S:(i + 1) * S], axis=-1) * 1e3          # (K, S) mm
        ls = "--" if r == "o" else "-"
        axs[0].semilogy(t, np.maximum(e[:, 0], 1e-6), ls, color=COL[r], lw=1, label=LAB[r])
        med = np.median(e, axis=1)
        axs[1].semilogy(t, np.maximum(med, 1e-6), ls, color=COL[r], lw=1, label=LAB[r])
        if S > 1:
            axs[1].fill_between(t, np.percentile(e, 10, axis=1), np.percentile(e, 90, axis=1), color=COL[r],
                                alpha=0.15)
    axs[0].set_title(f"held-out path {paths[i]}: tool error, seed 0")
    axs[1].set_title(f"median and 10-90 % band over {S} seeds")
    for ax in axs:
        ax.set_xlabel("t (s)")
        ax.set_ylabel("|p_d - p| (mm)")
        ax.set_ylim(bottom=1e-3)
        ax.grid(True, which="both", alpha=0.3)
    axs[0].legend(fontsize=7, ncol=2)
    return fig


def _fig_bars(summ, paths):
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(13, 4.2))
    x = np.arange(len(paths))
    w = 0.16
    for k, (key, unit, sc) in enumerate((("tool_rmse_m", "tool RMSE (mm)", 1e3), ("joint_rmse_rad", "joint RMSE (mrad)",
                                                                                  1e3))):
        for j, r in enumerate("abcdo"):
            m = np.array([summ[p][r][key] for p in paths]) * sc
            sd = np.array([summ[p][r][key + "_std"] for p in paths]) * sc
            axs[k].bar(x + (j - 2) * w, m, w, yerr=sd, capsize=2, color=COL[r], label=LAB[r],
                       hatch="//" if r == "o" else None, alpha=0.85)
        axs[k].set_yscale("log")
        axs[k].set_xticks(x)
        axs[k].set_xticklabels(paths)
        axs[k].set_ylabel(unit)
        axs[k].grid(True, axis="y", which="both", alpha=0.3)
    h, lab = axs[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="lower center", ncol=5, fontsize=8)
    fig.subplots_adjust(bottom=0.2)
    fig.suptitle("each path held out in turn (mean ± std over seeds)")
    return fig


def _fig_ilc(res, paths, S):
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(12, 4))
    H = res["ilc"]["history"]
    k = np.array([h["trial"] for h in H])
    for i, p in enumerate(paths):
        for ax, key in zip(axs, ("tool_rmse", "joint_rmse")):
            v = np.array([h[key][i * S:(i + 1) * S] for h in H]) * 1e3
            ln, = ax.semilogy(k, v.mean(1), "o-", ms=3, label=p)
            row = res["summary"][p]["c"]["tool_rmse_m" if key == "tool_rmse" else "joint_rmse_rad"] * 1e3
            ax.axhline(row, color=ln.get_color(), ls=":", lw=1)
    axs[0].set_ylabel("tool RMSE (mm)")
    axs[1].set_ylabel("joint RMSE (mrad)")
    for ax in axs:
        ax.set_xlabel("ILC trial (0 = feedback only)")
        ax.grid(True, which="both", alpha=0.3)
    axs[0].legend(fontsize=7)
    axs[0].set_title("(b) ILC convergence, mean over seeds (dotted: row (c) on that path)")
    return fig


def _fig_budget(res, paths, n):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.6))
    x = np.arange(n)
    for j, (k, lab) in enumerate((("nominal", "nominal model"), ("c", "(c) identified"), ("d", "(d) + residual"))):
        v = np.mean([res["error_budget"][p]["torque_error_on_reference_Nm"][k] for p in paths], axis=0)
        ax.bar(x + (j - 1) * 0.27, v, 0.27, label=lab)
    v = np.mean([res["error_budget"][p]["ilc_table_minus_true_mismatch_Nm"] for p in paths], axis=0)
    ax.plot(x, v, "k*", ms=9, label="(b) ILC table - true mismatch")
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.set_xticklabels([f"J{j + 1}" for j in x])
    ax.set_ylabel("RMS torque error on the reference (N m)")
    ax.set_title("Feedforward torque against the true inverse dynamics along the held-out reference")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return fig


def _mm(v, sd):
    return f"{v * 1e3:.3f} ± {sd * 1e3:.3f}"


def write(out_dir, res, t, tool_err, S):
    s = res["settings"]
    paths = list(s["paths"])
    n = len(s["armature"])
    summ, tg = res["summary"], res["targets"]
    rep = Report(out_dir, "Feedforward that transfers (issue 17, part 2): AUBO i5, leave one path out")
    if s["quick"]:
        rep.paragraph("QUICK RUN (2 seeds, 4 s paths, few ILC trials): not the full study.", cls="note")
    rep.paragraph("Question: a feedforward learnt on some motions, used on a motion never seen -- how close does it "
                  "get, at its first run, to an iterative learning controller that has practised that very motion "
                  "until convergence, and how much better than feedback alone is it? Every number below is from "
                  "one run of `armtrack reproduce transfer`; nothing was tuned toward the targets.")
    rep.heading("Set-up (identical for every row)")
    f = res["folds"]
    rep.raw("<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in [
        f"Arm: zoo aubo_i5 (URDF inertias) with rotor inertia reflected through the gears added to every joint "
        f"({s['armature']} kg m^2; the URDF has none, and without it the wrist's 2e-4 kg m^2 makes friction "
        "stiff beyond what 1 kHz RK4 integrates) in both the controller's model and the plant.",
        f"Mismatch the controller does not know: link masses, first moments and inertias x {s['mass_scale']}, a "
        f"{s['payload_kg']} kg point payload {s['payload_com_m']} m from the flange, viscous {s['viscous']} N m s/rad "
        f"and Coulomb {s['coulomb']} N m joint friction (sign(qd)) in the plant only.",
        f"Paths: the defaults of armtrack.trajectory.targets (cosine, helix, figure-8, Lissajous) and a random-jerk "
        f"path (q = {s['random_jerk_q']:g} m^2/s^5 from rest at its default start, one draw per seed, draws leaving "
        f"start ± {s['random_jerk_box_m']} m rejected); {s['duration_s']:g} s each, tool pointing down, joint "
        "reference by full-pose IK on one branch with exact Jacobian rates. The arm starts on the reference.",
        f"Feedback law (every row): computed torque on the nominal model, Kp = {s['kp']:g} 1/s^2, Kd = {s['kd']:g} 1/s "
        f"(critically damped, 20 rad/s), 1 kHz, RK4 plant at {s['dt'] * 1e3:g} ms, torque limits; encoder noise "
        f"{s['sigma_q']:g} rad and velocity noise {s['sigma_qd']:.3g} rad/s (a backward difference) in the loop. "
        "Rows differ only in a feedforward torque table added to that law "
        "(armtrack.control.feedforward.ComputedTorqueFeedforward, fused Numba loop).",
        "Seeds: each of the " f"{s['seeds']} seeds draws the sensor noise of every run, the encoder and torque "
        "noise of the recorded data, the random-jerk path and the k-means start of the residual network. The "
        "evaluation runs of all rows share the seed's noise (common random numbers); one batched simulation per "
        f"row covers all {len(paths)} paths x {s['seeds']} seeds.",
        "(a) feedback only: no feedforward.",
        f"(b) ILC on the evaluated path, from trial 0 = the feedback-only run: u <- Q[u + gamma M_nom(q_d)(e'' + "
        f"Kd e' + Kp e)] (the inverse of the nominal closed loop as learning filter), gamma = {s['ilc_gamma']}, "
        f"zero-phase Butterworth Q-filter and derivative filter at {s['ilc_q_cutoff_hz']:g} Hz, from the measured "
        f"(encoder) error; stopped by: {res['ilc']['criterion']}. It ran {res['ilc']['trials']} trials "
        f"({'converged' if res['ilc']['converged'] else 'NOT converged by that criterion: it hit the trial limit'}); "
        "the last table is then replayed once with the common evaluation noise (the reported run).",
        "(c) identified model, learnt on the other paths only: the feedback-only runs of the 4 training paths "
        f"(same seed) are the data, with encoder noise and {s['sigma_tau']:g} N m torque noise added. Positions and "
        f"torques are low-passed alike at {s['id_cutoff_hz']:g} Hz (zero-phase Butterworth; parallel filtering), "
        "positions differentiated, the regressor evaluated on the filtered motion with Coulomb friction as "
        f"tanh(qd / {s['id_coulomb_eps']:g} rad/s) (in closed loop the velocity dithers at a reversal, so the "
        "friction the arm feels is smooth; filtering the regressor's columns too fitted these records 2-3 x worse); "
        f"{s['id_trim_s']:g} s trimmed at each end, "
        f"decimated x {s['id_decimate']}, rows of joints slower than {s['id_min_speed']:g} rad/s dropped. The "
        f"combinations these data identify ({min(x['n_identified'] for x in f)}-{max(x['n_identified'] for x in f)} "
        "of the 78 standard parameters' columns, QR with pivoting; the tool-down wrist joint 5 never moves), "
        "two-step weighted least squares (1/sigma_j^2 per joint), then the full parameters as the posterior mean "
        "under the nominal (CAD) model as a 100 % prior (identification.prior_fit; physical_fit's objective in "
        "closed form). Feedforward: Y(q_d, qd_d, qdd_d) pi_hat minus the law's own nominal term, Coulomb as "
        f"tanh(qd_d / {s['ff_coulomb_eps']:g} rad/s): the model's sign, smoothed only so that a joint whose reference "
        "is at rest gets no Coulomb torque (an earlier version used the fit's 0.01 rad/s here; the oracle row showed "
        "that this alone cost the slow random-jerk path a factor of about 5, since its joints move at a few "
        "hundredths of a rad/s; see the path table). A joint the data never saw moving (joint 5: no rows) keeps the "
        "nominal torque: its torque was never measured. No exciting trajectory is used: no data beyond the four "
        "paths.",
        f"(d) (c) plus a Gaussian RBF network on standardised (q, qd, qdd) with ridge regression ({s['rbf_centres']} "
        "k-means centres; the posterior mean of a squared-exponential GP in the subset-of-regressors "
        "approximation), fitted to the torque the identified model leaves in the same training records; width "
        f"({s['rbf_width_factors']} x the median centre spacing) and ridge ({s['rbf_lambdas']} per sample) by "
        "leave-one-training-path-out cross-validation, the zero network kept unless a network beats it by more "
        "than one standard error (the one-standard-error rule). No constant term: off the training data it "
        "returns to (c).",
        "Oracle (diagnostic, not a method): the true model's inverse dynamics along the reference. It shows what "
        "any feedforward evaluated on the reference can reach; the gap (c) - oracle is the identification's.",
    ]) + "</ul>")
    pi_ = res["paths"]
    rep.table(["path", "max tool speed (m/s)", "median |qd_d| J1-J4, J6 (rad/s)", "max |qd_d| (rad/s)",
               "random-jerk draws rejected"],
              [[p, f"{np.mean(pi_[p]['max_speed_m_s']):.3f}",
                " / ".join(f"{v:.3f}" for v in np.mean(pi_[p]["median_joint_speed_rad_s"], axis=0)[[0, 1, 2, 3, 5]]),
                f"{np.max(pi_[p]['max_qd_rad_s']):.3f}",
                "-" if p != "random_jerk" else " ".join(str(x) for x in pi_[p]["rejected_draws"])] for p in paths],
              caption="The paths as joint references (means over seeds; joint 5 does not move)")
    mt = res.get("max_torque_over_limit")
    if mt:
        worst = max(max(v) for v in mt.values())
        rep.paragraph(f"Torque limits (133 N m J1-J3, 13.5 N m J4-J6): the largest |tau| / limit over every row, "
                      f"joint and sample is {worst:.2f}" + (" -- no row saturates." if worst < 1 else
                                                             " -- SATURATION: the rows are not comparable."))
    clean = all(x["held_out"] not in [p for p, _, _ in x["provenance"]] for x in f)
    rep.paragraph("Provenance: every fold lists the (path, seed, episode) records it used (results.json, "
                  "folds[].provenance); none is from its held-out path "
                  f"({'checked: true' if clean else 'VIOLATED'}).")

    rep.heading("Results")
    c = res["comparison"]
    rep.table(c["header"], c["rows"], caption=c["title"])
    hdr = ["held-out path"] + [f"({r}) joint RMSE mrad" for r in "abcd"] + ["oracle", "(c)/(b)", "(d)/(b)", "(a)/(c)",
                                                                             "(a)/(d)", "target met"]
    rows = []
    for p in paths:
        sm, g = summ[p], tg["joint"][p]
        rows.append([p] + [_mm(sm[r]["joint_rmse_rad"], sm[r]["joint_rmse_rad_std"]) for r in "abcdo"]
                    + [round(g["c"]["ratio_to_ilc"], 2), round(g["d"]["ratio_to_ilc"], 2),
                       round(g["c"]["improvement_over_feedback"], 1), round(g["d"]["improvement_over_feedback"], 1),
                       "yes" if g["pass"] else "no"])
    rep.table(hdr, rows, caption="Joint RMSE (all six joints, true state) at iteration 0 on the held-out path")
    rep.table(["held-out path", "oracle tool RMSE (mm)", "(c) / oracle", "(b) / oracle"],
              [[p, _mm(summ[p]["o"]["tool_rmse_m"], summ[p]["o"]["tool_rmse_m_std"]),
                round(summ[p]["c"]["tool_rmse_m"] / summ[p]["o"]["tool_rmse_m"], 2),
                round(summ[p]["b"]["tool_rmse_m"] / summ[p]["o"]["tool_rmse_m"], 2)] for p in paths],
              caption="Against the oracle (true-model feedforward on the reference)")
    for metric in ("tool", "joint"):
        bad = [(p, x) for p in paths for x in "cd" if not tg[metric][p][x]["pass"]]
        ok = [p for p in paths if tg[metric][p]["pass"]]
        cls = "good" if len(ok) == len(paths) else "bad"
        rep.raw(f'<p class="{cls}">{metric} RMSE: target met on {len(ok)} of {len(paths)} held-out paths'
                + (f" ({', '.join(ok)})" if ok and len(ok) < len(paths) else "") + "."
                + (f" Rows missing it: {', '.join(f'({x}) on {p}' for p, x in bad)}." if bad else "") + "</p>")
    rep.figure(_fig_error_time(t, tool_err, paths, S, FIG_PATH), "fig_error_time",
               f"Tool error over time on the held-out path {FIG_PATH}, every row (the learnt rows at their first run "
               "on this path; ILC after convergence).")
    rep.figure(_fig_bars(summ, paths), "fig_rmse_bars", "RMSE per held-out path and row (mean ± std over seeds).")
    rep.figure(_fig_ilc(res, paths, S), "fig_ilc_convergence",
               "Row (b): RMSE per ILC trial (true state), mean over seeds, against row (c) on the same path.")
    lw = res["ilc"].get("last_window_change")
    if lw:
        rep.paragraph(f"Where the ILC stopped (trial {res['ilc']['trials']}): change of the mean RMSE over the last "
                      f"{s['ilc_window']} trials against the {s['ilc_window']} before -- tool "
                      + ", ".join(f"{p} {v * 100:+.1f} %" for p, v in lw["tool_rmse"].items()) + "; joint "
                      + ", ".join(f"{p} {v * 100:+.1f} %" for p, v in lw["joint_rmse"].items())
                      + "." + (" The joint RMSE (dominated by the light wrist joints) converges more slowly than "
                               "the tool RMSE and was still falling: with more trials its (b) would be lower, so the "
                               "joint-space ratios to (b) are lower bounds."
                               if min(lw["joint_rmse"].values()) < -s["ilc_tol"] else ""), cls="note")

    rep.heading("Error budget (measured)")
    rep.figure(_fig_budget(res, paths, n), "fig_torque_budget",
               "RMS difference between the feedforward torque and the true inverse dynamics along the held-out "
               "reference, mean over paths and seeds; stars: how far the converged ILC table is from that same "
               "true mismatch (ILC learns what the loop needs on this path, not the model).")
    eb = res["error_budget"]
    rep.table(["held-out path"] + [f"J{j + 1} nominal / (c) / (d) (N m)" for j in range(3)]
              + ["J4-J6 (c) max (N m)"],
              [[p] + [" / ".join(f"{eb[p]['torque_error_on_reference_Nm'][k][j]:.3f}" for k in ("nominal", "c", "d"))
                      for j in range(3)] + [f"{max(eb[p]['torque_error_on_reference_Nm']['c'][3:]):.3f}"]
               for p in paths], caption="Torque error of the feedforward on the held-out reference (mean over seeds)")
    rep.table(["held-out path"] + [f"J{j + 1}" for j in range(n)],
              [[f"{p}: {r}"] + [f"{v * 1e3:.3f}" for v in eb[p]["joint_rmse_per_joint_rad"][r]]
               for p in paths for r in "bco"],
              caption="Joint RMSE per joint (mrad) of (b), (c) and the oracle: where the error of each row sits")
    cvz = sum(x["residual_is_zero"] for x in f)
    rep.paragraph(f"Residual network: cross-validation chose the zero network in {cvz} of {len(f)} folds. The "
                  "identified model's residual on the training data is "
                  f"{np.mean([x['residual_sigma_Nm'][:3] for x in f]):.3f} N m (J1-J3, after filtering); the "
                  f"measurement noise alone, through the same filter, is {res['filtered_torque_noise_Nm']:.3f} N m. "
                  "The plant is a rigid body with viscous and Coulomb friction, the regressor's own structure, so "
                  "what remains for a network to learn is small, and what it learns on four paths does not carry "
                  "to the fifth better than the model alone.")
    _discussion(rep, res, paths)
    tm = res["timing_s"]
    rep.table(["stage", "seconds"], [[k, round(v, 2)] for k, v in tm.items()],
              caption="Wall time of the stages (results.json: wall_time_s, the whole run with this report)")
    rep.json_block({k: v for k, v in res.items() if k not in ("summary", "folds")})
    rep.write()


def _worst_joint(res, p, row):
    """Where row ``row``'s joint error on path ``p`` exceeds the oracle's most, with its torque error and excitation."""
    eb = res["error_budget"][p]
    jr = np.asarray(eb["joint_rmse_per_joint_rad"][row])
    ref = np.asarray(eb["joint_rmse_per_joint_rad"]["o" if row != "o" else "b"])
    j = int(np.argmax(jr - ref))
    txt = (f"the largest excess is J{j + 1}: {jr[j] * 1e3:.2f} mrad against {ref[j] * 1e3:.2f} mrad for "
           f"{'the oracle' if row != 'o' else 'ILC'}")
    if row != "o":
        te = eb["torque_error_on_reference_Nm"]["c"][j]
        qd = {q: float(np.max(v["max_qd_rad_s"], axis=0)[j]) for q, v in res["paths"].items()}
        train = max(v for q, v in qd.items() if q != p)
        txt += (f", from a J{j + 1} torque error of {te:.3f} N m on the reference; this path drives J{j + 1} up to "
                f"{qd[p]:.2f} rad/s, the training paths up to {train:.2f} rad/s")
    return txt


def _discussion(rep, res, paths):
    """What the targets say and why, from the measured numbers."""
    s, tg = res["summary"], res["targets"]
    rep.heading("Against the issue's targets, and why")
    for metric, key, unit in (("tool", "tool_rmse_m", "mm"), ("joint", "joint_rmse_rad", "mrad")):
        for p in paths:
            g = tg[metric][p]
            best = min("cd", key=lambda x: s[p][x][key])
            r_b, r_a = g[best]["ratio_to_ilc"], g[best]["improvement_over_feedback"]
            why = []
            if r_b > 2:
                gap_id = s[p]["c"][key] / s[p]["o"][key]
                ident = gap_id > s[p]['o'][key] / s[p]['b'][key]
                why.append(f"({best}) is {r_b:.2f} x ILC: the oracle (exact model on the reference) is "
                           f"{s[p]['o'][key] / s[p]['b'][key]:.2f} x ILC and (c) {gap_id:.2f} x the oracle, so "
                           + ("most of the gap is the identification's" if ident
                              else "most of the gap is what no feedforward on the reference removes: the exact "
                                   "model leaves it too, while ILC corrects the response to the actual motion (the "
                                   "likely cause, not isolated here: Coulomb friction at low joint speeds, where the "
                                   "loop's velocity noise dithers its sign, and at reversals)"))
                why.append(_worst_joint(res, p, "c" if ident else "o"))
            if r_a < 3:
                why.append(f"({best}) improves on feedback {r_a:.1f} x only")
            txt = (f"{metric} RMSE, {p}: best learnt row ({best}) {s[p][best][key] * 1e3:.3f} {unit} = {r_b:.2f} x (b) "
                   f"and 1/{r_a:.1f} of (a): " + ("target met." if g["pass"] else "target NOT met: " + "; ".join(why)
                                                  + "."))
            rep.paragraph(txt, cls=None if g["pass"] else "bad")
    rep.paragraph("Caveats: the plant is a rigid-body model with exactly the friction structure of the regressor, so "
                  "identification is easier than on a real arm (no gear elasticity, stiction, temperature drift or "
                  "cogging); the ILC here is limited by the measurement noise, its Q-filter and the trial budget, "
                  "not by repeatability. Joint RMSE counts the wrist, whose small inertia makes its loop soft "
                  "(computed torque scales the gains by the inertia), while the tool position does not depend on "
                  "joint 6; the tool RMSE is the task's measure.")
