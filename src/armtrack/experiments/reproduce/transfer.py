"""Issue 17, part 2: feedforward that transfers to a path never used for learning.

``armtrack reproduce transfer --out DIR`` -> ``DIR/transfer/{results.json, report.html, *.png}``.
Not part of ``armtrack reproduce all`` (the seed papers only): run it by name.

Set-up (issue 17): the AUBO i5 with a model mismatch the controller does not
know -- link masses x 1.3, a 2 kg payload, viscous + Coulomb joint friction
-- tracks the five target paths of :mod:`armtrack.trajectory.targets`
(cosine, helix, figure-8, Lissajous, random jerk) as tool-down joint
references.  Rows, all with the same feedback law (computed torque on the
nominal model) and differing only in a feedforward torque table:

(a) feedback only;  (b) ILC converged on that very path (the reference);
(c) the model identified on the other four paths, ``Y(q_d, qd_d, qdd_d) pi_hat``;
(d) (c) plus an RBF residual network learnt on the other four paths.

Leave-one-path-out over the five paths, 10 seeds each (the seed draws the
measurement noise, the random-jerk path and the k-means start).  The
machinery is :mod:`armtrack.experiments.transfer_runs`; every number is in
:class:`~armtrack.experiments.transfer_runs.TransferConfig`.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from armtrack.experiments import transfer_runs as TR
from armtrack.fileio import atomic_write_text

__all__ = ["run", "ROWS", "QUICK", "TARGETS", "evaluate_targets"]

ROWS = {"a": "feedback only", "b": "ILC on the path (reference)", "c": "identified model (other paths)",
        "d": "identified model + RBF residual (other paths)", "o": "true-model feedforward (oracle, diagnostic)"}
#: The issue's targets: (c) or (d) <= 2 x (b) and (a) >= 3 x (c) or (d), at iteration 0 on the held-out path.
TARGETS = {"max_ratio_to_ilc": 2.0, "min_improvement_over_feedback": 3.0}
SEEDS = 10
QUICK = {"duration_s": 4.0, "id_trim_s": 0.7, "ilc_max_trials": 6, "ilc_min_trials": 2, "ilc_window": 2,
         "rbf_centres": 60, "seeds": 2}


def evaluate_targets(rm: dict) -> dict:
    """Pass/fail of each learnt row X in (c, d) on one path from mean RMSEs ``rm[row]``."""
    out = {}
    for x in ("c", "d"):
        r_b, r_a = rm[x] / rm["b"], rm["a"] / rm[x]
        out[x] = {"ratio_to_ilc": r_b, "improvement_over_feedback": r_a,
                  "within_2x_ilc": bool(r_b <= TARGETS["max_ratio_to_ilc"]),
                  "3x_better_than_feedback": bool(r_a >= TARGETS["min_improvement_over_feedback"])}
        out[x]["pass"] = out[x]["within_2x_ilc"] and out[x]["3x_better_than_feedback"]
    out["pass"] = out["c"]["pass"] or out["d"]["pass"]
    return out


def _tables(arm, cfg, seeds, prog):
    """Tool paths and their joint references for every (path, seed): (K, B, .) arrays, episode = p S + s."""
    t = np.arange(cfg.steps + 1) * cfg.dt
    P, Q, QD, QDD, info = [], [], [], [], {}
    for i, nm in enumerate(cfg.paths):
        prog(0.02 + 0.08 * i / len(cfg.paths), 1, f"IK: {nm}")
        cache = None
        for s in seeds:
            if nm != "random_jerk" and cache is not None:
                pva, rej, jq = cache
            else:
                pva, rej = TR.task_path(nm, t, s, cfg)
                jq = TR.joint_path(arm.nominal, *pva)
                cache = (pva, rej, jq)
            P.append(pva[0])
            for lst, x in zip((Q, QD, QDD), jq):
                lst.append(x)
            d = info.setdefault(nm, {"rejected_draws": [], "max_speed_m_s": [], "max_qd_rad_s": [],
                                     "max_qdd_rad_s2": []})
            d["rejected_draws"].append(int(rej))
            d["max_speed_m_s"].append(float(np.linalg.norm(pva[1], axis=1).max()))
            d["max_qd_rad_s"].append(np.abs(jq[1]).max(0).tolist())
            d["max_qdd_rad_s2"].append(np.abs(jq[2]).max(0).tolist())
            d.setdefault("median_joint_speed_rad_s", []).append(np.median(np.abs(jq[1]), axis=0).tolist())
    return t, *(np.stack(x, axis=1) for x in (P, Q, QD, QDD)), info


def _summary(err_j, err_t, rows_runs, paths, S):
    """Per path and row: mean and std over seeds of joint and tool RMSE, per-joint RMSE."""
    out = {}
    for i, nm in enumerate(paths):
        sl = slice(i * S, (i + 1) * S)
        out[nm] = {}
        for r in rows_runs:
            j, tl = err_j[r][sl], err_t[r][sl]
            out[nm][r] = {"joint_rmse_rad": float(j.mean()), "joint_rmse_rad_std": float(j.std()),
                          "tool_rmse_m": float(tl.mean()), "tool_rmse_m_std": float(tl.std()),
                          "per_seed_joint": j.tolist(), "per_seed_tool": tl.tolist()}
    return out


def run(out_dir: Path, *, quick: bool = False, progress=None) -> dict:
    """Run the study; writes results.json, report.html and figures into ``out_dir``."""
    from armtrack.robot import dynamics as D
    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    prog = progress or (lambda *a, **k: None)
    over = dict(QUICK) if quick else {}
    S = over.pop("seeds", SEEDS)
    cfg = TR.TransferConfig(**over)
    seeds = list(range(S))
    arm = TR.make_arm(cfg)
    n, paths = arm.nominal.n, list(cfg.paths)
    P_, S_idx = len(paths), range(len(paths))
    t, Pd, Qd, QDd, QDDd, path_info = _tables(arm, cfg, seeds, prog)
    K, B = Qd.shape[:2]
    ref = TR.table_reference(Qd, QDd, QDDd, cfg.dt)
    eval_seeds = TR.episode_seeds(cfg, 0, S_idx, seeds)          # common to every row's evaluation run
    timing, runs = {}, {}

    def timed(key, fn):
        t0 = time.perf_counter()
        v = fn()
        timing[key] = time.perf_counter() - t0
        return v

    prog(0.1, 1, "(a) feedback only")
    runs["a"] = timed("row_a_s", lambda: TR.run_rows(arm, cfg, ref, np.zeros((1, 1, n)), eval_seeds))

    # ---- records: the feedback-only runs, measured (encoder and torque noise, stream 1)
    prog(0.2, 1, "identification (leave one path out)")
    mrng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 1]))
    records = []
    for b in range(B):
        p, s = divmod(b, S)
        records.append(TR.Record(paths[p], seeds[s], b,
                                 runs["a"].q[:, b] + cfg.sigma_q * mrng.standard_normal((K, n)),
                                 runs["a"].tau[:, b] + cfg.sigma_tau * mrng.standard_normal((K, n))))
    t0 = time.perf_counter()
    samples = {id(r): TR.identification_samples(r, cfg) for r in records}
    u_c, u_d = np.zeros((K, B, n)), np.zeros((K, B, n))
    folds, tau_err = [], {k: np.zeros((B, n)) for k in ("nominal", "c", "d")}
    tau_true = D.rnea(arm.true, Qd, QDd, QDDd, inertials=arm.true_inertials, friction=True,
                      smooth_eps=cfg.ff_coulomb_eps)
    tau_nom = D.rnea(arm.nominal, Qd, QDd, QDDd)
    for b in range(B):
        p, s = divmod(b, S)
        fm = TR.identify_fold(records, paths[p], seeds[s], arm, cfg, samples=samples)
        args = (Qd[:, b], QDd[:, b], QDDd[:, b])
        u_c[:, b] = TR.model_feedforward(arm, cfg, fm.pi, *args, observed=fm.observed)
        u_d[:, b] = TR.model_feedforward(arm, cfg, fm.pi, *args, residual=fm.residual, observed=fm.observed)
        for k, u in (("nominal", 0.0), ("c", u_c[:, b]), ("d", u_d[:, b])):
            tau_err[k][b] = np.sqrt(np.mean((tau_nom[:, b] + u - tau_true[:, b]) ** 2, axis=0))
        cv = fm.residual.cv["chosen"] if fm.residual is not None else None
        folds.append({"held_out": paths[p], "seed": seeds[s], "episode": b, "provenance": fm.provenance,
                      "n_identified": fm.n_identified, "cond": fm.cond, "rows_per_joint": fm.samples.tolist(),
                      "observed_joints": fm.observed.tolist(),
                      "residual_cv": cv, "residual_is_zero": bool(fm.residual is None or fm.residual.is_zero),
                      "residual_sigma_Nm": fm.joint_sigma.tolist()})
        prog(0.2 + 0.2 * (b + 1) / B, 1, f"identification: fold {paths[p]}, seed {seeds[s]}")
    timing["identification_s"] = time.perf_counter() - t0
    u_o = tau_true - tau_nom

    prog(0.4, 1, "(c), (d) and the oracle")
    for k, u in (("c", u_c), ("d", u_d), ("o", u_o)):
        runs[k] = timed(f"row_{k}_s", lambda u=u: TR.run_rows(arm, cfg, ref, u, eval_seeds))

    # ---- (b): ILC on each path itself, then the converged table replayed with the common noise
    t0 = time.perf_counter()
    u_b, hist, trials, converged = TR.run_ilc(
        arm, cfg, ref, Qd, Pd, runs["a"], np.repeat(np.arange(P_), S),
        seeds_of=lambda k: TR.episode_seeds(cfg, 100 + k, S_idx, seeds),
        meas_rng_of=lambda k: np.random.default_rng(np.random.SeedSequence([cfg.seed, 200 + k])),
        progress=lambda k, m: prog(0.5 + 0.4 * k / m, 1, f"(b) ILC trial {k}"))
    runs["b"] = TR.run_rows(arm, cfg, ref, u_b, eval_seeds)
    timing["ilc_s"] = time.perf_counter() - t0
    ilc_u_err = np.sqrt(np.mean((u_b - u_o) ** 2, axis=0))                 # (B, n) N m

    # ---- metrics
    err_j = {k: TR.rmse(Qd - r.q) for k, r in runs.items()}
    err_t = {k: TR.rmse(Pd - r.tool) for k, r in runs.items()}
    summ = _summary(err_j, err_t, list(ROWS), paths, S)
    targets = {m: {nm: evaluate_targets({r: summ[nm][r][key] for r in ROWS}) for nm in paths}
               for m, key in (("tool", "tool_rmse_m"), ("joint", "joint_rmse_rad"))}
    budget = {}
    for i, nm in enumerate(paths):
        sl = slice(i * S, (i + 1) * S)
        budget[nm] = {"torque_error_on_reference_Nm": {k: v[sl].mean(0).tolist() for k, v in tau_err.items()},
                      "ilc_table_minus_true_mismatch_Nm": ilc_u_err[sl].mean(0).tolist(),
                      "joint_rmse_per_joint_rad": {r: np.sqrt(np.mean((Qd[:, sl] - runs[r].q[:, sl]) ** 2,
                                                                      axis=0)).mean(0).tolist() for r in ROWS}}
    cfg_d = dataclasses.asdict(cfg)
    cfg_d.update(seeds=S, sigma_qd=cfg.sigma_qd, quick=quick)
    res = {"settings": cfg_d, "rows": ROWS, "targets_definition": TARGETS, "paths": path_info,
           "summary": summ, "targets": targets, "error_budget": budget, "folds": folds,
           "ilc": {"trials": trials, "converged": converged, "history": hist,
                   "criterion": f"for every path, the mean over seeds of the tool RMSE seen by the encoders "
                                f"(forward kinematics of the measured joints) of the last "
                                f"{cfg.ilc_window} trials is within {cfg.ilc_tol:.0%} of the {cfg.ilc_window} trials "
                                f"before, after >= {cfg.ilc_min_trials} trials (at most {cfg.ilc_max_trials})"},
           "fused_loop": {k: r.fast for k, r in runs.items()}, "timing_s": timing,
           "max_torque_over_limit": {k: (np.abs(r.tau).max(axis=(0, 1)) / arm.true.tlim).tolist()
                                     for k, r in runs.items()}}
    w = cfg.ilc_window
    if len(hist) >= 2 * w:                      # where the ILC stopped: change over the last window, per path
        res["ilc"]["last_window_change"] = {
            key: {nm: float(np.mean([h[key][i * S:(i + 1) * S] for h in hist[-w:]])
                            / np.mean([h[key][i * S:(i + 1) * S] for h in hist[-2 * w:-w]]) - 1.0)
                  for i, nm in enumerate(paths)} for key in ("tool_rmse", "joint_rmse")}
    from armtrack.robot.identification import joint_derivatives
    white = np.random.default_rng(0).standard_normal((K, 1))        # the torque noise through the id. filter
    res["filtered_torque_noise_Nm"] = float(cfg.sigma_tau * joint_derivatives(
        white, cfg.dt, method="butter", cutoff=cfg.id_cutoff_hz)[0][K // 10:-K // 10].std())
    res["comparison"] = _comparison(res, paths)
    timing["compute_s"] = time.perf_counter() - t_start
    prog(0.92, 1, "report")
    from armtrack.experiments.reproduce import _transfer_report
    _transfer_report.write(out_dir, res, t, {k: (Pd - r.tool) for k, r in runs.items()}, S)
    res["wall_time_s"] = time.perf_counter() - t_start
    atomic_write_text(out_dir / "results.json", json.dumps(res, indent=1, default=float, allow_nan=True))
    prog(1, 1, "done")
    return res


def _comparison(res, paths):
    """The headline table: tool RMSE (mm) mean +- std per path and row, ratios, pass/fail."""
    header = ["held-out path"] + [f"({r}) tool RMSE mm" for r in "abcd"] + ["(c)/(b)", "(d)/(b)", "(a)/(c)",
                                                                           "(a)/(d)", "target met"]
    rows = []
    for nm in paths:
        s, tg = res["summary"][nm], res["targets"]["tool"][nm]
        rows.append([nm] + [f"{s[r]['tool_rmse_m'] * 1e3:.3f} ± {s[r]['tool_rmse_m_std'] * 1e3:.3f}" for r in "abcd"]
                    + [round(tg["c"]["ratio_to_ilc"], 2), round(tg["d"]["ratio_to_ilc"], 2),
                       round(tg["c"]["improvement_over_feedback"], 1), round(tg["d"]["improvement_over_feedback"], 1),
                       "yes" if tg["pass"] else "no"])
    return {"title": "Feedforward that transfers: tool RMSE at iteration 0 on the held-out path (mean ± std over "
                     f"{res['settings']['seeds']} seeds)", "header": header, "rows": rows,
            "notes": ["Targets: (c) or (d) <= 2 x (b) and >= 3 x lower than (a)."]}
