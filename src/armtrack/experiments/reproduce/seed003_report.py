"""Seed 003's figures and HTML report (rendering only; everything is computed in :mod:`seed003`)."""

from __future__ import annotations

import json

import numpy as np

from armtrack.robot import kinematics as kin

__all__ = ["PAPER_TABLE2", "_report", "_fig_wmax"]

PAPER_TABLE2 = [
    {"iteration": 10, "kp": 440.0, "td": 0.7, "max_error_m": 0.09485, "mean_abs_error_m": 0.04849, "time_s": 5.03},
    {"iteration": 50, "kp": 450.0, "td": 0.5, "max_error_m": 0.01680, "mean_abs_error_m": 0.01404, "time_s": 18.37},
    {"iteration": 90, "kp": 410.0, "td": 0.1, "max_error_m": 0.00143, "mean_abs_error_m": 0.00114, "time_s": 32.22},
]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _fig_wmax(runs, title):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for name, res in runs.items():
        it = np.arange(1, len(res.w_max) + 1)
        ln, = ax.semilogy(it, res.best_w_max * 1e3, lw=2, label=f"{name}: best so far")
        ax.semilogy(it, np.where(np.isfinite(res.w_max), res.w_max, np.nan) * 1e3, ".", color=ln.get_color(),
                    alpha=0.45, ms=4, label=f"{name}: candidate")
    ax.set_xlabel("iteration (candidate)")
    ax.set_ylabel("w_max (mm)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return fig


def _fig_joints(t, q, lim, title):
    plt = _plt()
    fig, axs = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for j in range(3):
        axs[j].plot(t, np.degrees(q[:, j]), lw=1.6)
        for v in np.degrees(lim[:, j]):
            axs[j].axhline(v, color="r", ls="--", lw=1)
        axs[j].set_ylabel(f"q{j + 1} (deg)")
        axs[j].grid(alpha=0.3)
    axs[0].set_title(title + " (red dashed: Table 3 limits)")
    axs[-1].set_xlabel("t (s)")
    return fig


def _fig_speed(t, V, Vd, title):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for i, c in enumerate("xyz"):
        ln, = ax.plot(t, V[:, i], lw=1.5, label=f"V{c}")
        ax.plot(t, Vd[:, i], "--", color=ln.get_color(), lw=1, label=f"V{c} desired")
    ax.plot(t, np.linalg.norm(V, axis=1), "k", lw=1.5, label="|V|")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("end speed (m/s)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=4)
    return fig


def _fig_axes(t, p_d, sel, err: bool, title):
    plt = _plt()
    fig, axs = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for i, c in enumerate("xyz"):
        if not err:
            axs[i].plot(t, p_d[:, i], "k", lw=2.2, label="desired")
        for lab, p in sel.items():
            axs[i].plot(t, (p_d[:, i] - p[:, i]) * 1e3 if err else p[:, i], lw=1.2, label=lab)
        axs[i].set_ylabel(f"{'e' if err else ''}{c} ({'mm' if err else 'm'})")
        axs[i].grid(alpha=0.3)
    axs[0].legend(fontsize=7, ncol=4)
    axs[0].set_title(title)
    axs[-1].set_xlabel("t (s)")
    return fig


def _fig_ilc(curves, title):
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.8))
    for lab, (w, rms) in curves.items():
        axs[0].semilogy(np.arange(len(rms)), np.asarray(rms), "o-", label=lab)
        axs[1].semilogy(np.arange(len(w)), np.asarray(w) * 1e3, "o-", label=lab)
    axs[0].set_ylabel("joint RMS error (rad)")
    axs[1].set_ylabel("task w_max over the 51 samples (mm)")
    for ax in axs:
        ax.set_xlabel("ILC trial k")
        ax.grid(True, which="both", alpha=0.3)
    axs[0].legend(fontsize=8)
    axs[0].set_title(title)
    return fig


def _fig_tuner(cem, tuner, paper, title):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    it = np.arange(1, len(cem.best_w_max) + 1)
    ax.semilogy(it, cem.best_w_max * 1e3, lw=2, label="CEM (iterative PD): best so far")
    bw = np.asarray(tuner["best_w_max_per_candidate"])
    ax.semilogy(np.arange(1, len(bw) + 1), bw * 1e3, lw=2, label="gradient tuner: best w_max so far")
    ev = np.cumsum([5] * tuner["evaluations"])
    ax.semilogy(ev, np.sqrt(tuner["best_mse_mm2_per_evaluation"]), "o--", ms=4,
                label="gradient tuner: its RMS error (objective)")
    ax.semilogy([r["iteration"] for r in paper], [r["max_error_m"] * 1e3 for r in paper], "k*", ms=10,
                label="paper (Table 2)")
    ax.set_xlabel("simulated candidates (iterations)")
    ax.set_ylabel("error (mm)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return fig


def _report(out_dir, results, kin_runs, rres, milestones, t_plot, t_eval, robot, ilc_curves, quick, helix_pv):
    from armtrack.report.html import Report
    rep = Report(out_dir, "Seed 003: iterative PD optimisation of a 3-DOF arm tracking a helix")
    s = results["settings"]
    rep.paragraph("Paper: 'Robot Iterative PD Optimization Control Algorithm and Offline VR Verification'. "
                  "Reproduced: sec. 2.2 / 3.1, Table 2 and Figs. 4-8, in the principled form described below. "
                  + ("QUICK RUN (shortened): not the full experiment." if quick else ""),
                  cls="note" if quick else None)
    rep.heading("What the paper leaves undefined, and what we chose")
    for txt in [
        "Control law. Eqs. 12-20 are garbled (dq = Kp e + Td de adds a task-space error to joint angles; "
        "V = J dq; q = q_d + dq). We implement the textbook form: closed-loop inverse kinematics, "
        "qd_c = J(q)^-1 (V_d + Kp e + Td de) with e = R_d - R(q) and de = V_d - J(q) qd, integrated at 1 kHz into "
        "the joint position command (q_c plays the role of q_d + dq). With the servo lag T the loop is "
        "T e'' + (1 + Td) e' + Kp e = 0 per axis, so Td is a damping term.",
        "Plant. 'Kinematic plant' = joint position servos with a first-order lag T = 50 ms and |qd| <= 180 deg/s "
        "(the simulator's KinematicPlant defaults, not tuned). 'Rigid-body plant' = the elbow3 dynamics (aluminium "
        "tube links, torque limits 20/40/20 N m) with a 0.5 kg tool payload the controller does not know, driven by "
        "computed torque on the closed-form IK joint reference (branch 0), tau = M(q) (qdd_d + Td de_q + Kp e_q) + "
        "C qd + g with the nominal model: with an exact model its error dynamics e'' + Td e' + Kp e = 0 are those "
        "of task-space resolved-acceleration control (armtrack.control.task_pd.ResolvedAcceleration, implemented "
        "and tested, but only on the NumPy path, ~15x slower for a 90-candidate search).",
        "Sampling. '5 Hz, 51 sets of data per iteration' is the evaluation grid (t = 0, 0.2, ..., 10 s); the plant and "
        "controller run at 1 kHz (RK4). A 5 Hz loop with Kp ~ 400 would be unstable.",
        "Start. The arm starts at rest at the IK solution of R(0) (front shoulder, branch 0, the one with the "
        "smallest limit violation); the path starts at 0.5 m/s, so there is an initial transient.",
        "Iterations. One iteration = one candidate (Kp, Td) run over the whole trajectory; the best so far by w_max "
        "(eq. 17 maximised over the 51 samples) is kept, so the best-so-far curve is non-increasing. Candidates: "
        "cross-entropy method in batches of 10 (every batch is one batched simulation; the Gaussian in the "
        "log-Kp / Td box is refitted to the 30 % elite of everything seen). Random search and a shuffled 10 x 9 grid "
        "are shown for comparison on the kinematic plant. Search boxes: " + json.dumps(s["spaces"]) + ".",
        "Mean absolute error = mean over the 51 samples of the spatial error w (same quantity as w_max). "
        "Time = wall-clock seconds from the start of the search until the batch containing that iteration was "
        "evaluated (JIT compilation excluded and reported separately).",
    ]:
        rep.paragraph(txt)

    rep.heading("Table 2: ours beside the paper")
    c = results["comparison"]
    rep.table(c["header"], c["rows"], caption=c["title"])
    for n in c["notes"]:
        rep.paragraph(n, cls="note")
    k = results["plants"]["kinematic"]
    k_last = k["table2"][-1]
    ok = k_last["max_error_m"] <= 1.43e-3 and k_last["mean_abs_error_m"] <= 1.14e-3
    rep.raw(f'<p class="{"good" if ok else "bad"}">Kinematic plant, iteration {k_last["iteration"]}: max error '
            f'{k_last["max_error_m"] * 1e3:.4f} mm (paper 1.43 mm), mean {k_last["mean_abs_error_m"] * 1e3:.4f} mm '
            f'(paper 1.14 mm); all {s["iterations"]} CEM iterations took {k["total_time_s"]["cem"]:.3f} s '
            f'(random {k["total_time_s"]["random"]:.3f} s, grid {k["total_time_s"]["grid"]:.3f} s; '
            f'JIT compile/cache load {k["jit_compile_s"]:.2f} s).</p>')
    rep.paragraph(f"Cross-check: the fused Numba evaluator and the generic simulate() (NumPy) agree on w_max of the "
                  f"milestone candidates to {k['crosscheck_simulate']['max_abs_diff_w_max_m']:.2e} m; simulate() "
                  f"needed {k['crosscheck_simulate']['simulate_numpy_time_s']:.2f} s for those "
                  f"{len(k['crosscheck_simulate']['candidates'])} candidates.")
    rep.table(["strategy", "Kp", "Td", "w_max (mm)", "mean (mm)", "time (s)"],
              [[nm, b["kp"], b["td"], b["max_error_m"] * 1e3, b["mean_abs_error_m"] * 1e3, b["time_s"]]
               for nm, b in k["best"].items()], caption="Kinematic plant: best after all iterations, per strategy")

    # Figures.
    rep.heading("Fig. 4: w_max vs iteration")
    rep.figure(_fig_wmax(kin_runs, "Kinematic plant (CLIK)"), "fig4_wmax_kinematic",
               "Best-so-far w_max (lines) and each candidate's w_max (dots), three candidate strategies.")
    rep.figure(_fig_wmax({"cem": rres}, "Rigid-body plant (computed torque)"), "fig4_wmax_rigid",
               "Rigid-body plant, CEM candidates.")
    rep.heading("Tuning by gradients: the same two gains in a handful of evaluations")
    tun = results["tuner"]
    rep.paragraph("Batched central differences (5 lanes: the centre and Kp, Td up and down) and Levenberg-Marquardt "
                  "in the search box, minimising the mean-square spatial error over the 51 samples; evaluation 1 "
                  "is a batched scan of 5 Kp values. The paper's score, w_max, is a maximum over samples and has no "
                  "useful derivative, so the tuner minimises the RMS error and we report both.")
    rep.table(["plant", "method", "evaluations", "simulated candidates", "Kp", "Td", "RMS err (mm)",
               "w_max (mm)", "mean (mm)", "time (s)"],
              [[pk, "CEM (iterative PD)", "-", len(r.w_max), r.best_at(len(r.w_max))["kp"],
                r.best_at(len(r.w_max))["td"], "-", r.best_at(len(r.w_max))["max_error_m"] * 1e3,
                r.best_at(len(r.w_max))["mean_abs_error_m"] * 1e3, float(r.time_s[-1])]
               for pk, r in (("kinematic", kin_runs["cem"]), ("rigid_body", rres))]
              + [[pk, "gradient tuner", t["evaluations"], t["simulated_candidates"], t["kp"], t["td"],
                  t["rms_error_mm"], t["max_error_m"] * 1e3, t["mean_abs_error_m"] * 1e3, t["time_s"]]
                 for pk, t in tun.items()],
              caption="Iterative PD (90 candidates, the paper's budget) beside the gradient tuner")
    for pk, res in (("kinematic", kin_runs["cem"]), ("rigid_body", rres)):
        rep.figure(_fig_tuner(res, tun[pk], PAPER_TABLE2, f"{pk.replace('_', '-')} plant: convergence"),
                   f"fig_tuner_{pk}", "Best w_max so far against simulated candidates: CEM, the gradient tuner "
                   "(every lane counted) and the paper's three milestones (MATLAB, its own plant).")
    p_d_plot = helix_pv[0]
    for pk, res in (("kinematic", kin_runs["cem"]), ("rigid_body", rres)):
        last = int(res.best_index[-1])
        q = res.extra["q"][last]
        qd = res.extra["qd"][last]
        rep.heading(f"Figs. 5-8, {pk.replace('_', '-')} plant")
        rep.figure(_fig_joints(t_plot, q, robot.qlim, f"{pk}: joint angles, best after {len(res.w_max)} iterations"),
                   f"fig5_joints_{pk}", "Joint angles of the final best candidate (Fig. 5).")
        V = np.einsum("kij,kj->ki", kin.jacobian(robot, q)[:, :3], qd)
        rep.figure(_fig_speed(t_plot, V, helix_pv[1], f"{pk}: end speed V = J qd"), f"fig6_speed_{pk}",
                   "End-effector velocity of the final best candidate (Fig. 6).")
        sel = {f"iteration {m} (Kp={res.kp[res.best_index[m - 1]]:.4g}, Td={res.td[res.best_index[m - 1]]:.3g})":
               res.extra["tool_pos"][int(res.best_index[m - 1])] for m in milestones}
        rep.figure(_fig_axes(t_plot, p_d_plot, sel, False, f"{pk}: tracking per axis"), f"fig7_tracking_{pk}",
                   "Desired vs actual x, y, z for the best candidates after the milestone iterations (Fig. 7).")
        rep.figure(_fig_axes(t_plot, p_d_plot, sel, True, f"{pk}: error per axis (mm)"), f"fig8_errors_{pk}",
                   "Error R_d - R on x, y, z (Fig. 8).")
    r = results["plants"]["rigid_body"]
    rep.paragraph(f"Rigid-body plant: fraction of samples with a torque at its limit for the final best candidate: "
                  f"{r['torque_saturated_fraction_best']:.3f}. Total search time {r['total_time_s']:.1f} s "
                  "(simulate's compiled loop, the struct-of-arrays kernel: 9 sequential batches of 10).")

    rep.heading("Joint limits (Table 3) along the helix")
    jl = results["joint_limits"]
    rep.paragraph("ik_elbow3 on the 51 helix samples (J1 unwrapped to be continuous). Table 3: J1 ±360°, J2 ±75°, "
                  "J3 ±75°. Every branch leaves the limits; the front branches need |q3| between 103° and 124°. "
                  "The front-shoulder J1 turns from 90° to -483° continuously, past -360°. The paper's VR check "
                  "reports the path as reachable within these limits; with eq. 21's geometry it is not.",
                  cls="note")
    rep.table(["branch", "q min (deg)", "q max (deg)", "excess beyond limit (deg) J1/J2/J3", "joints outside"],
              [[f"{b['branch']}: {b['name']}", " / ".join(f"{v:.1f}" for v in b["min_deg"]),
                " / ".join(f"{v:.1f}" for v in b["max_deg"]), " / ".join(f"{v:.1f}" for v in b["excess_deg"]),
                ", ".join(b["joints_outside"]) or "none"] for b in jl["branches"]])

    rep.heading("Iterative learning control (PD-type, variable gains, Q-filter)")
    rep.paragraph("ILC learns a joint-position feedforward u(t) added to the IK joint reference on the kinematic plant "
                  "(no feedback): u_{k+1}(t) = Q[u_k(t) + Gp(k) e_k(t + h) + Gd(k) de_k(t + h)], e = q_d - q sampled "
                  f"every {results['ilc']['period_s'] * 1e3:.0f} ms. For this first-order servo the lifted map "
                  "satisfies ||I - G Gp|| < 1 for 0 < Gp < 2, so the P-type error decreases monotonically.")
    rep.figure(_fig_ilc(ilc_curves, "ILC on the kinematic plant (helix)"), "fig_ilc",
               "Joint RMS error (the quantity the lifted-system condition bounds; monotone) and task-space w_max "
               "(a max over 51 samples, not guaranteed monotone) per ILC trial.")
    rep.json_block(results)
    rep.write()
