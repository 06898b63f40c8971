"""Seed 000's analysis of the trackers: model choice, error budget, goals and the conditions table.

Used by :mod:`armtrack.experiments.reproduce.seed000`:

* :func:`choose_models` picks each filter's motion model by the predictive
  likelihood of held-out episodes (:mod:`armtrack.experiments.tracking_models`);
* :func:`budgets` splits every method's error into the four parts of
  :mod:`armtrack.experiments.tracking_budget`;
* :func:`goals` checks the issue's nominal goals for the PF trackers;
* :func:`run_conditions` runs every estimator under the conditions where a
  particle filter should win (outliers, occlusions, drops, a manoeuvre,
  heavy-tailed noise), closed loop, common random numbers across estimators;
* ``report_*`` add their sections to the HTML report.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from armtrack.experiments.tracking import (Group, PassThrough, PassThroughParams, TrackerSpec, TrackingSetup,
                                           concat_tracks, episode_metrics, initial_configuration, run_vision,
                                           simulate_groups, tool_target_error)
from armtrack.experiments.tracking_budget import BUDGET_PARTS, budget_summary, error_budget
from armtrack.experiments.tracking_models import MOTION_GRID, QUICK_GRID, select_motion
from armtrack.experiments.tracking_spec import GAUSSIAN_ESTIMATORS

__all__ = ["choose_models", "budgets", "goals", "condition_goals", "CONDITIONS", "run_conditions", "report_models", "report_budget",
           "report_conditions"]

#: Seeds of the held-out episodes used only to choose the motion models.
HELDOUT_SEEDS = (1000, 1001, 1002, 1003, 1004)


#: Candidates of the IMM's CA mode (m^2/s^5).
IMM_GRID = tuple(("ca", q, 1.0) for q in (0.003, 0.01, 0.03, 0.1, 0.3, 1.0))
IMM_QUICK_GRID = (("ca", 0.03, 1.0), ("ca", 0.3, 1.0))


def choose_models(setup, base_specs, p_capture, *, quick=False, progress=None):
    """Each filter's ``(motion, q, tau)`` by held-out predictive likelihood.

    The UKF scores the whole grid (cheap); each particle filter scores the
    constant-velocity sub-grid and the UKF's best model (the constant-
    acceleration and Singer models starve their samples of diversity in
    velocity and acceleration, see the report).
    Returns ``(specs, tables)``.
    """
    grid = QUICK_GRID if quick else MOTION_GRID
    seeds = list(HELDOUT_SEEDS[:2] if quick else HELDOUT_SEEDS)
    pc = p_capture[:, :1].repeat(len(seeds), axis=1)
    out, tables = {}, {}
    best_ukf, tables["ukf"] = select_motion(setup, base_specs["ukf"], pc, seeds, grid, progress=progress)
    out["ukf"] = best_ukf
    pf_grid = [g for g in grid if g[0] == "cv"] + [(best_ukf.motion, best_ukf.q, best_ukf.tau)]
    for k in ("gspf", "sir"):
        out[k], tables[k] = select_motion(setup, base_specs[k], pc, seeds, tuple(dict.fromkeys(pf_grid)),
                                          progress=progress)
    # The IMM's CV mode is fixed (options q_cv); its CA mode's density is chosen on a CA grid that reaches
    # manoeuvre levels (the mode only has to explain the frames the CV mode cannot).
    out["imm"], tables["imm"] = select_motion(setup, base_specs["imm"], pc, seeds,
                                              IMM_QUICK_GRID if quick else IMM_GRID, progress=progress)
    # The Rao-Blackwellised PF has the IMM's modes; its CA density is chosen on the same grid, by its own
    # likelihood (a Kalman filter per particle: the CA mode costs it no sample diversity).
    out["rbpf"], tables["rbpf"] = select_motion(setup, base_specs["rbpf"], pc, seeds,
                                                IMM_QUICK_GRID if quick else IMM_GRID, progress=progress)
    return out, {"heldout_seeds": seeds, "tables": tables,
                 "chosen": {k: {"motion": v.motion, "q": v.q, "tau": v.tau} for k, v in out.items()}}


def budgets(robot, track, log, p_log_all, p_frames_all, plan, B, S):
    """Per method of ``plan`` the :func:`~armtrack.experiments.tracking_budget.budget_summary` (m)."""
    parts = error_budget(robot, track, log.t, log.tool_pos, p_log_all, p_frames_all)
    return {key: budget_summary(parts, log.t, S["window_start_s"], rows=np.arange(B) + i * B)
            for i, (key, *_rest) in enumerate(plan)}


def goals(methods, budget, S):
    """The nominal goals for the PF trackers (and, for reference, every tracker with prediction)."""
    out = {}
    for m in methods:
        k = m["key"]
        if k not in budget or k in ("jac", "arc", "adrc", "ilc"):
            continue
        tt = [x for x in m["per_seed"]["tracking_time_s"]]
        within = float(np.mean([x is not None and x <= 3.0 for x in tt]))
        b = budget[k]
        out[k] = {"rmse_m": m["rmse_m"], "commanded_rmse_m": b["commanded"]["rmse_m"],
                  "control_share": b["control_share"], "settled_within_3s": within,
                  "meets": {"control_share <= 1.3": b["control_share"] <= 1.3,
                            "rmse <= 2.5 mm": m["rmse_m"] <= 2.5e-3,
                            "settled < 5 mm within 3 s in >= 95% of seeds": within >= 0.95}}
    return out


#: The conditions table: what changes from the nominal camera / target, and the particle filters'
#: likelihood for it (the UKF stays Gaussian; under Student-t noise it is told the noise's true std).
CONDITIONS = {
    "nominal": {"label": "nominal (0.5 px Gaussian, 2% drops)", "imp": {}, "robust": "gaussian"},
    "outliers": {"label": "5% wrong stereo matches (3-12 px disparity error: 10-40 mm in depth)",
                 "imp": {"p_mismatch": 0.05, "mismatch_px": (3.0, 12.0)}, "robust": "mixture",
                 "lik": {"p_outlier": 0.05}},
    "occlusion": {"label": "1 s occlusion bursts (0.2 per s)", "imp": {"occlusion_rate": 0.2, "occlusion_s": 1.0},
                  "robust": "gaussian"},
    "drops": {"label": "50% random frame drops", "imp": {"p_drop": 0.5}, "robust": "gaussian"},
    "manoeuvre": {"label": "manoeuvring target (90° turn at 3.5 s, dead stop at 6.5 s)", "imp": {},
                  "robust": "gaussian", "target": "manoeuvre"},
    "student_t": {"label": "Student-t pixel noise (nu = 3, scale 0.5 px)", "imp": {"noise": "student_t", "nu": 3.0},
                  "robust": "student_t", "lik": {"nu": 3.0}},
}


def _condition_spec(spec: TrackerSpec, cond, sigma_px):
    if spec.estimator in GAUSSIAN_ESTIMATORS:
        if cond.get("imp", {}).get("noise") == "student_t":
            nu = cond["imp"]["nu"]
            return replace(spec, sigma_px=sigma_px * float(np.sqrt(nu / (nu - 2.0))))
        return spec
    return replace(spec, robust=cond["robust"], options={**spec.options, **cond.get("lik", {})})


def run_conditions(setup, specs, target_truth_fn, seeds, S, plant, *, dt, log_every, progress=None):
    """Every estimator of ``specs`` under every :data:`CONDITIONS` entry, closed loop.

    ``target_truth_fn(name) -> (p_frames (K, B, 3), p_log (T, B, 3))``.  All
    estimators of a condition see the same camera noise (stream 3).
    Returns ``{condition: {estimator: metrics + commanded/estimate RMSE}}``.
    """
    from armtrack.experiments.tracking_vision import episode_rngs
    from armtrack.sensing import Imperfections
    from armtrack.trajectory import make_target
    from armtrack.experiments.tracking_budget import error_budget as _eb
    B = len(seeds)
    base = setup.imperfections
    parts, groups, truths, frames, names = [], [], [], [], []
    for ci, (cname, cond) in enumerate(CONDITIONS.items()):
        kw = {f: getattr(base, f) for f in ("sigma_px", "quantize", "latency_frames", "p_drop", "p_outlier")}
        imp = Imperfections(**{**kw, **cond["imp"]})
        tname = cond.get("target", "cosine")
        pcf, plg = target_truth_fn(tname)
        q0 = setup.q0 if tname == "cosine" else initial_configuration(
            setup.robot, pcf[0, 0] + np.asarray(S["start_offset_m"]), q_seed=setup.q0)
        st = TrackingSetup(setup.robot, setup.rig, imp, setup.duration, q0)
        for ek, sp in specs.items():
            if progress:
                progress(ci * len(specs) + len(parts) % len(specs), len(CONDITIONS) * len(specs),
                         f"conditions: {cname} / {ek}")
            gm, ge = episode_rngs(seeds, stream=3)
            parts.append(run_vision(st, _condition_spec(sp, cond, base.sigma_px), pcf, gm, ge))
            groups.append(Group(f"{cname}:{ek}", PassThrough, PassThroughParams(), np.arange(B) + len(groups) * B))
            truths.append(plg)
            frames.append(pcf)
            names.append((cname, ek))
    big = concat_tracks(parts)
    log, _, _ = simulate_groups(setup, big, groups, dt=dt, log_every=log_every, plant=plant)
    p_all = np.concatenate(truths, axis=1)
    err = tool_target_error(log, p_all)
    bud = _eb(setup.robot, big, log.t, log.tool_pos, p_all, np.concatenate(frames, axis=1))
    w = log.t >= S["window_start_s"]
    out = {}
    for gi, (cname, ek) in enumerate(names):
        rows = np.arange(B) + gi * B
        m = episode_metrics(log.t, err[:, rows], S["threshold_m"], S["window_start_s"], S["min_hold_s"])
        ok = np.isfinite(m["rmse_m"])
        com = np.sqrt(np.nanmean(np.sum(bud["commanded"][w][:, rows] ** 2, -1), 0))
        est = np.sqrt(np.nanmean(np.sum(bud["estimate"][w][:, rows] ** 2, -1), 0))
        out.setdefault(cname, {"label": CONDITIONS[cname]["label"]})[ek] = {
            "rmse_m": float(np.mean(m["rmse_m"][ok])) if ok.any() else None,
            "rmse_m_std": float(np.std(m["rmse_m"][ok])) if ok.any() else None,
            "max_error_m": float(np.mean(m["max_error_m"][ok])) if ok.any() else None,
            "settled_fraction": float(np.mean(m["settled"])), "diverged_seeds": int((~ok).sum()),
            "commanded_rmse_m": float(np.nanmean(com)), "estimate_rmse_m": float(np.nanmean(est)),
            "track_losses": int(parts[gi].lost.sum()) if parts[gi].lost is not None else 0,
        }
    return out


#: The particle-filter trackers and the Gaussian ones, as the conditions' reading compares them.
PF_TRACKERS = ("gspf", "sir", "rbpf")
GAUSSIAN_TRACKERS = ("ukf", "imm")


def condition_goals(conditions):
    """The conditions' reading: each PF's ratio to its own nominal RMSE under outliers and drops (goal: < 2),
    and per condition the best particle filter against the best Gaussian filter."""
    nom = conditions["nominal"]
    out = {"ratio_to_nominal": {}, "best": {}}
    for k in PF_TRACKERS:
        if k not in nom or nom[k]["rmse_m"] is None:
            continue
        r = {}
        for c in ("outliers", "drops"):
            v = conditions[c][k]["rmse_m"]
            r[c] = None if v is None else v / nom[k]["rmse_m"]
        r["meets"] = all(x is not None and x < 2.0 for x in r.values())
        out["ratio_to_nominal"][k] = r
    for c, d in conditions.items():
        def best(keys):
            ok = [(d[k]["rmse_m"], k) for k in keys if k in d and d[k]["rmse_m"] is not None]
            return min(ok) if ok else (None, None)
        (pv, pk), (gv, gk) = best(PF_TRACKERS), best(GAUSSIAN_TRACKERS)
        out["best"][c] = {"pf": pk, "pf_rmse_m": pv, "gaussian": gk, "gaussian_rmse_m": gv,
                          "pf_over_gaussian": None if pv is None or gv is None else pv / gv}
    return out


# ---------------------------------------------------------------------- report sections
def report_models(rep, res):
    mc = res["model_choice"]
    rep.heading("Motion models chosen by held-out likelihood", 3)
    rep.paragraph(f"Each filter's motion model and noise level is the candidate with the highest summed one-frame "
                  f"predictive log-likelihood of the triangulated measurements on held-out episodes (seeds "
                  f"{', '.join(map(str, mc['heldout_seeds']))}, never used in any table), not the closed-loop "
                  "metric. Chosen: " + "; ".join(f"{k.upper()}: {v['motion']} q = {v['q']:g}"
                                                 + (f", tau = {v['tau']:g} s" if v["motion"] == "singer" else "")
                                                 for k, v in mc["chosen"].items()) + ".")
    rows = []
    for k, tab in mc["tables"].items():
        for r in tab[:6]:
            rows.append([k.upper(), r["motion"], f"{r['q']:g}", f"{r['tau']:g}" if r["motion"] == "singer" else "—",
                         f"{r['loglik']:.1f} ± {r['loglik_std']:.1f}" if np.isfinite(r["loglik"]) else "diverged"])
    rep.table(["filter", "model", "q", "tau (s)", "held-out log-likelihood (nats per episode)"], rows,
              caption="Best candidates per filter (the full grid is in results.json).")
    rep.paragraph("The GSPF (4 x 250 samples) and the SIR filter (1,000 particles) cannot use the constant-"
                  "acceleration or Singer model the UKF prefers: they diverge in some seeds and their held-out "
                  "likelihood collapses (table). The cause, measured on a linear test (position measured with 2 mm "
                  "noise, CA model): the bootstrap proposal moves the particles blind to the measurement, the "
                  "sharp stereo likelihood keeps only a cloud of 0.3-2 mm, and a cloud whose velocity or "
                  "acceleration is wrong drifts away faster than selection can move it (about one cloud width per "
                  "frame), with the ESS looking healthy; even q = 1 m^2/s^5 does not save it. The GSPF works with "
                  "1,000 samples per component at 4x the cost, the regularized PF in some seeds only. So the GSPF "
                  "and SIR keep their best constant-velocity model, and the budget shows what that costs them: the "
                  "prediction part. The principled remedy is the Rao-Blackwellised PF (RBPF row): its particles "
                  "sample only the discrete sequences a Kalman filter cannot carry (which motion mode holds, CV or "
                  "CA, and which measurement-noise class: inlier or outlier per camera, or the scale of a "
                  "heavy-tailed noise), each particle carries a Kalman filter of the kinematics, and each step draws "
                  "the mode and class from the optimal proposal. The CA mode then costs no sample diversity, and "
                  "100 particles suffice.",
                  cls="note")


def report_budget(rep, res, plt):
    bud = res["budget"]
    names = {m["key"]: m["name"] for m in res["methods"] + res["ablations"]}
    keys = [k for k in bud if k in names]
    rep.heading("Error budget: where each method's error comes from", 3)
    rows = []
    for k in keys:
        b = bud[k]
        rows.append([names[k]] + [f"{b[p]['rmse_m'] * 1e3:.2f}" for p in BUDGET_PARTS]
                    + [f"{b['commanded']['rmse_m'] * 1e3:.2f}", f"{b['total']['rmse_m'] * 1e3:.2f}",
                       f"{b['sum_of_parts_m'] * 1e3:.2f}", f"{b['control_share']:.2f}"])
    rep.table(["method"] + [f"{v} (mm)" for v in BUDGET_PARTS.values()]
              + ["commanded target (mm)", "closed loop (mm)", "sum of parts (mm)", "closed / commanded"], rows,
              caption="RMSE of each part of the tool-to-target error over t >= the window start, mean over seeds. "
                      "The parts add up exactly as vectors; their RMSEs add up to at least the closed-loop RMSE "
                      "(they partly cancel: a servo that does not follow a jittery reference removes some of its "
                      "noise).")
    fig, ax = plt.subplots(figsize=(11, 0.42 * len(keys) + 1.4))
    y = np.arange(len(keys))[::-1]
    left = np.zeros(len(keys))
    for p, lab in BUDGET_PARTS.items():
        v = np.array([bud[k][p]["rmse_m"] * 1e3 for k in keys])
        ax.barh(y, v, 0.7, left=left, label=lab)
        left += v
    ax.plot([bud[k]["total"]["rmse_m"] * 1e3 for k in keys], y, "k|", ms=16, mew=2.5, label="closed-loop RMSE")
    ax.set_yticks(y)
    ax.set_yticklabels([names[k] if len(names[k]) <= 58 else names[k][:56] + "…" for k in keys], fontsize=7)
    ax.set_xlabel("RMSE (mm), stacked parts")
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_title("Error budget per method (black: the closed-loop RMSE)")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    rep.figure(fig, "fig_error_budget", "Error budget: estimate at capture, prediction to the tick, IK/reference, "
               "servo. The oracle and true-model KF rows bound what control and estimation can reach.")


def report_conditions(rep, res, plt):
    cond = res["conditions"]
    ests = [k for k in next(iter(cond.values())) if k != "label"]
    rep.heading("Conditions where a particle filter should win", 3)
    rows = []
    for cname, d in cond.items():
        for ek in ests:
            v = d[ek]
            rmse = "diverged" if v["rmse_m"] is None else f"{v['rmse_m'] * 1e3:.2f} ± {v['rmse_m_std'] * 1e3:.2f}"
            rows.append([d["label"], ek.upper(), rmse, f"{v['commanded_rmse_m'] * 1e3:.2f}",
                         f"{v['estimate_rmse_m'] * 1e3:.2f}", f"{v['settled_fraction'] * 100:.0f}%",
                         str(v.get("track_losses", 0))])
    rep.table(["condition", "tracker", "closed-loop RMSE (mm)", "commanded target RMSE (mm)",
               "estimate at capture RMSE (mm)", "settled < 5 mm", "tracks lost (restarted)"], rows,
              caption="Every estimator (with its held-out-chosen motion model and the servo of the main table) under "
                      "each condition; the particle filters' pixel likelihood models the condition (outlier mixture "
                      "for wrong matches, Student-t for heavy tails; the RBPF's noise classes are that likelihood's "
                      "components: inlier / outlier per camera, or a 4-class scale mixture per camera), the UKF and "
                      "the IMM stay Gaussian and gate. Mean ± std over seeds; "
                      "all estimators see the same camera noise. A filter whose estimate becomes non-finite (every "
                      "particle weight zero) loses its track; it is counted and the track starts again.")
    cg = res.get("condition_goals")
    if cg:
        rows = [[k.upper()] + [("—" if r[c] is None else f"{r[c]:.2f}x") for c in ("outliers", "drops")]
                + ["yes" if r["meets"] else "no"] for k, r in cg["ratio_to_nominal"].items()]
        rep.table(["particle filter", "5% wrong matches / nominal", "50% drops / nominal", "both < 2x"], rows,
                  caption="The goal: under outliers and drops a PF tracker's closed-loop RMSE stays below twice its "
                          "own nominal RMSE.")
        rows = [[cond[c]["label"], (b["pf"] or "—").upper(), _mm(b["pf_rmse_m"]), (b["gaussian"] or "—").upper(),
                 _mm(b["gaussian_rmse_m"]),
                 "—" if b["pf_over_gaussian"] is None else f"{b['pf_over_gaussian']:.2f}"]
                for c, b in cg["best"].items()]
        rep.table(["condition", "best PF", "RMSE (mm)", "best Gaussian filter", "RMSE (mm)", "PF / Gaussian"], rows,
                  caption="Where a particle filter wins (ratio < 1) and where it does not. A ratio near 1 means the "
                          "Gaussian filter with a validation gate already handles the condition; see the report's "
                          "reading below the table.")
        rep.paragraph(_conditions_reading(cg), cls="note")
    fig, ax = plt.subplots(figsize=(11, 4))
    cn = list(cond)
    x = np.arange(len(cn))
    for j, ek in enumerate(ests):
        v = [cond[c][ek]["rmse_m"] * 1e3 if cond[c][ek]["rmse_m"] is not None else np.nan for c in cn]
        s = [cond[c][ek]["rmse_m_std"] * 1e3 if cond[c][ek]["rmse_m_std"] is not None else 0 for c in cn]
        wd = 0.8 / len(ests)
        ax.bar(x + (j - (len(ests) - 1) / 2) * wd, v, wd * 0.95, yerr=s, capsize=2, label=ek.upper())
    ax.set_xticks(x)
    ax.set_xticklabels(cn, fontsize=8)
    ax.set_ylabel("closed-loop RMSE (mm)")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_title("Trackers under the conditions (mean ± std over seeds)")
    rep.figure(fig, "fig_conditions", "Closed-loop RMSE of each tracker under each condition.")


def _mm(v):
    return "—" if v is None else f"{v * 1e3:.2f}"


def _conditions_reading(cg) -> str:
    """Which conditions the particle filter wins, from this run's numbers, and why the others are ties."""
    win = [c for c, b in cg["best"].items() if b["pf_over_gaussian"] is not None and b["pf_over_gaussian"] < 0.97]
    tie = [c for c, b in cg["best"].items() if b["pf_over_gaussian"] is not None and 0.97 <= b["pf_over_gaussian"]
           <= 1.03]
    lose = [c for c, b in cg["best"].items() if b["pf_over_gaussian"] is not None and b["pf_over_gaussian"] > 1.03]
    txt = (f"The best particle filter beats the best Gaussian filter by more than 3% under: {', '.join(win) or 'none'}; "
           f"within 3% (a tie) under: {', '.join(tie) or 'none'}; it loses under: {', '.join(lose) or 'none'}. ")
    return txt + ("Why: heavy-tailed noise is where a Gaussian filter is mis-specified whatever its gate (a "
                  "Student-t residual of 3-5 sigma is common, and is either used at full weight or thrown away), "
                  "while the RBPF's scale classes weigh each camera's residual by its posterior scale. Wrong stereo "
                  "matches are gross (10-40 mm): the Gaussian filters' validation gate rejects them almost always, "
                  "so the outlier mixture has little left to win. Drops and occlusions remove information that no "
                  "likelihood model can restore: there the motion model decides, and the RBPF has the IMM's. The "
                  "GSPF and SIR lose wherever their constant-velocity model does (drops above all).")
