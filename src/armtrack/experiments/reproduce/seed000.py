"""Seed 000: particle-filter tracking of a moving target by a 6-DOF AUBO i5 with a stereo camera.

``armtrack reproduce seed000 --out DIR`` -> ``DIR/seed000/{results.json, report.html, *.png}``.

Zhao (2022) tracks a target moving on a "cosine curve" with an AUBO i5 and a
30 fps binocular camera, filters the stereo measurements with a Gaussian-sum
particle filter (eqs. 19-28), solves the inverse kinematics and sends the
joint commands to the robot controller; Figs. 6-8 show the trajectory, a
comparison with four baselines (refs. [8]-[11] of sec. 3: variable-gain
ILC, joint-angle compensation, adaptive robust control, time-varying-gain
ADRC) and the tracking time (< 15 s for the paper's method vs 30, 28, 25 and
20 s).  The paper gives no equation for the target, the baselines, the
particle numbers, the noise or the meaning of "tracking time", so every one
of those is a documented choice here (see ``SETTINGS`` and the report), and
nothing is tuned towards the paper's numbers.

The pipeline is :mod:`armtrack.experiments.tracking`; all methods and seeds
are episodes of one batched simulation (ILC: one batched simulation per
trial).
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from armtrack.control.learning import (ILCFeedforward, ILCFeedforwardParams, ILCGuard, ILCParams,
                                      ilc_guarded_update)
from armtrack.control.robust import (ADRC, AdaptiveRobust, AdaptiveRobustParams, ADRCParams, JointAngleCompensation,
                                     JointAngleCompensationParams)
from armtrack.experiments.reproduce import seed000_budget as B0
from armtrack.experiments.reproduce.seed000_report import _comparison, _report
from armtrack.experiments.tracking import (Group, PassThrough, PassThroughParams, PositionServoParams, TrackerSpec, TrackingSetup, concat_tracks, episode_metrics,
                                           initial_configuration, run_vision, run_vision_episodes,
                                           simulate_groups, target_truth, tool_target_error)
from armtrack.experiments.tracking_vision import episode_rngs
from armtrack.fileio import atomic_write_text
from armtrack.streams import episode_streams

__all__ = ["run", "PAPER", "SETTINGS", "episode_rngs"]

#: The paper's Fig. 8 / sec. 3 text: "the proposed method takes less than 15 s ..., while the tracking
#: time of the reference [8], [9], [10] and [11] method ... is within 30 s, 28 s, 25 s and 20 s".
#: Sec. 3 numbers the baselines [8]-[11]; the introduction (and the reference list) calls the same
#: methods [10], [12], [13], [14].
PAPER = {
    "tracking_time_s": {"ours (PF)": 15.0, "[8] variable-gain ILC": 30.0, "[9] joint-angle compensation": 28.0,
                        "[10] adaptive robust control": 25.0, "[11] ADRC (time-varying gain)": 20.0},
    "bound": {"ours (PF)": "less than", "others": "within"},
    "source": "sec. 3 text under Fig. 8; no RMSE or max error is printed (Fig. 7 is a plot, 'close to 100%')",
    "baseline_refs_in_introduction": {"[8]": "[10]", "[9]": "[12]", "[10]": "[13]", "[11]": "[14]"},
}

SETTINGS = {
    "robot": "aubo_i5",
    "target": "cosine (CosineTarget defaults: plane z = 0.2 m, sweep +y from -0.25 m at 0.05 m/s, "
              "x = 0.45 + 0.1 cos(2 pi t / 5) m)",
    "duration_s": 10.0,
    "start_offset_m": [0.0, 0.0, 0.15],
    "tool_orientation": "tool z axis down (-z of base), held by the IK",
    "camera": {"fps": 30.0, "sigma_px": 0.5, "latency_frames": 2, "p_drop": 0.02, "p_outlier": 0.0,
               "rig": "stereo_rig() default: AR0330 pair, 0.2 m baseline, 1.5 m in front of the workspace"},
    "plant": {"type": "RigidBodyPlant (AUBO i5 inertia, torque limits 133/13.5 N m)", "dt_s": 2e-3,
              "integrator": "rk4", "control_rate_hz": 500.0, "payload_kg_unknown_to_controllers": 0.5},
    "threshold_m": 0.005,
    "threshold2_m": 0.010,
    "window_start_s": 2.0,
    "min_hold_s": 1.0,
    "motion_model": {"name": "chosen per filter by held-out predictive likelihood (seed000_budget.choose_models)",
                     "session6_cv_q_m2_s3": 0.02},
    "tracker": {"feedforward": "acc (J+ [a; 0] - Jdot qd)", "blend": "C2 quintic over one frame period",
                "servo_acceleration_feedforward": True},
    "gspf": {"n_components": 4, "n_samples": 250},
    "sir": {"n_particles": 1000, "resampler": "systematic", "ess_threshold": 0.5},
    # IMM: a quiet CV mode (the particle filters' held-out choice) and a CA mode whose q is chosen by held-out
    # likelihood; symmetric switching, 2 % per frame (a manoeuvre lasting ~1.7 s at 30 fps)
    "imm": {"q_cv": 0.002, "p_switch": 0.02},
    # Rao-Blackwellised PF: the IMM's two modes, particles over the mode and noise-class sequences, a Kalman
    # filter per particle (N = 100: the particles carry discrete sequences only)
    "rbpf": {"n_particles": 100, "q_cv": 0.002, "p_switch": 0.02},
    "servo": {"omega_rad_s": 20.0, "law": "M(q)(3w^2 e + 3w e' + w^3 int e) + C qd + g, nominal model, "
              "|int e| <= 0.02 rad s"},
    "ilc": {"trials": 8, "gamma_p": "max(0.3, 0.8^k) at trial k", "q_cutoff_hz": 2.0, "period_s": 0.01,
            "lead_samples": 1,
            # trial rejection: a seed whose trial diverged or whose RMSE exceeds reject_factor x its best accepted
            # trial's goes back to its last accepted input and error, with its learning gain halved
            "reject_factor": 1.2},
    "seeds": 20,
    "timing_seeds": 5,
    "log_every": 5,
}

QUICK = {"duration_s": 3.0, "seeds": 3, "timing_seeds": 1, "ilc_trials": 2, "window_start_s": 1.0, "min_hold_s": 0.5}

#: Options of the other targets: the Singer default (sigma_a = 0.05 m/s^2) leaves the camera's view and the
#: arm's reach within seconds, so the manoeuvre is scaled to the cosine target's speeds.
OTHER_TARGET_OPTIONS = {"singer": {"sigma_a": 0.005, "tau": 2.0}}

OTHER_TARGETS = ("helix", "figure8", "lissajous", "singer")


def _specs(S, chosen=None, target=None):
    """The trackers; ``chosen`` ({estimator: TrackerSpec}) carries the held-out-chosen motion models."""
    from armtrack.experiments.tracking_bounds import true_motion
    q = S["motion_model"]["session6_cv_q_m2_s3"]
    sp = {
        "gspf": TrackerSpec("GSPF + prediction", "gspf", q=q, options=dict(S["gspf"])),
        "sir": TrackerSpec("SIR + prediction", "sir", q=q, options=dict(S["sir"])),
        "ukf": TrackerSpec("UKF + prediction", "ukf", q=q),
        "imm": TrackerSpec("IMM (CV + CA) + prediction", "imm", motion="ca", q=0.03, options=dict(S["imm"])),
        "rbpf": TrackerSpec("RBPF (CV + CA modes) + prediction", "rbpf", motion="ca", q=0.03,
                            options=dict(S["rbpf"])),
    }
    if chosen:
        sp = {k: replace(v, motion=chosen[k].motion, q=chosen[k].q, tau=chosen[k].tau) for k, v in sp.items()}
    sp["raw"] = TrackerSpec("raw triangulation (held)", "raw", predict=False)
    sp["gspf_nopred"] = replace(sp["gspf"], name="GSPF, no prediction (held)", predict=False)
    sp["gspf_s6"] = TrackerSpec("GSPF, session-6 tracker (CV q = 0.02, first-order hold, jumps)", "gspf", q=q,
                                initiation="single", max_coast_s=float("inf"),
                                feedforward="vel", blend=False, options=dict(S["gspf"]))
    sp["oracle"] = TrackerSpec("oracle: true target state at capture", "oracle")
    if target is not None:
        sp["true_kf"] = TrackerSpec("KF with the true motion model", "true_kf", options={"model": true_motion(target)})
    return sp


def _controllers(robot, q0):
    """Baseline controller params (same nominal bandwidth 20 rad/s where the law has one)."""
    from armtrack.robot import dynamics as _dyn
    Mii = np.einsum("ii->i", _dyn.mass_matrix(robot, q0[None])[0])
    w = 20.0
    return {
        "ct": (PassThrough, PassThroughParams()),
        "jac": (JointAngleCompensation, JointAngleCompensationParams(Kc=0.2, Ki=2.0, Tv=0.0, i_limit=0.02)),
        # sliding surface s = e' + 20 e, s-pole KD/M = 20 rad/s per joint, adaptive switching gain
        "arc": (AdaptiveRobust, AdaptiveRobustParams(Lambda=w, KD=w * Mii, rho0=0.0, gamma=10.0 * Mii,
                                                        sigma=0.01, phi=0.05)),
        "adrc": (ADRC, ADRCParams(omega_c=w, omega_o=4 * w, b0=None)),
    }


CTRL_LABEL = {"ct": "robot joint servo (PID computed torque)",
              "ct_s6": "robot joint servo without acceleration feedforward", "jac": "joint_angle_compensation -> servo",
              "arc": "adaptive_robust", "adrc": "adrc (linear, ESO)", "ilc": "ilc_feedforward -> servo"}


def _plant(robot, payload):
    from armtrack.robot import dynamics as _dyn
    from armtrack.sim import RigidBodyPlant
    return RigidBodyPlant(robot, inertials=_dyn.inertials_of(robot).with_payload(payload))


def _episode_truth(target, t_frames, t_log, seeds, full=False):
    """Per-episode truth at frame and log times: (K, B, 3), (T, B, 3) [, (K, B, 9) ``[p, v, a]`` at frames]."""
    tu = np.union1d(t_frames, t_log)
    i_f = np.searchsorted(tu, t_frames)
    i_l = np.searchsorted(tu, t_log)
    pf, pl, xf = [], [], []
    for rng in episode_streams(list(seeds), len(seeds), ["target"])["target"]:      # the one seed rule
        p, _ = target_truth(target, tu, rng)
        pf.append(p[i_f])
        pl.append(p[i_l])
        if full:
            k = target.sample(t_frames)
            xf.append(np.concatenate([k.p, k.v, k.a], axis=-1))
    if full:
        return np.stack(pf, 1), np.stack(pl, 1), np.stack(xf, 1)
    return np.stack(pf, 1), np.stack(pl, 1)


def _summ(m, rows):
    out = {}
    for k in ("rmse_m", "max_error_m", "tracking_time_censored_s"):
        v = m[k][rows]
        out[k] = float(np.mean(v))
        out[k + "_std"] = float(np.std(v))
    return out


def _metrics_block(t, err, rows, S):
    m5 = episode_metrics(t, err[:, rows], S["threshold_m"], S["window_start_s"], S["min_hold_s"])
    m10 = episode_metrics(t, err[:, rows], S["threshold2_m"], S["window_start_s"], S["min_hold_s"])
    ok = ~m5["diverged"]
    if not ok.any():
        ok[:] = True                                   # all diverged: report inf-free placeholders below
    r = {"rmse_m": float(np.nanmean(m5["rmse_m"][ok])) if np.isfinite(m5["rmse_m"][ok]).any() else 1.0,
         "rmse_m_std": float(np.nanstd(m5["rmse_m"][ok])) if np.isfinite(m5["rmse_m"][ok]).any() else 0.0,
         "max_error_m": float(np.nanmean(m5["max_error_m"][ok])) if np.isfinite(m5["max_error_m"][ok]).any() else 1.0,
         "max_error_m_std": float(np.nanstd(m5["max_error_m"][ok])) if np.isfinite(m5["max_error_m"][ok]).any() else 0.0,
         "diverged_seeds": int(m5["diverged"].sum()),
         "tracking_time_s": float(np.mean(m5["tracking_time_censored_s"])),
         "tracking_time_s_std": float(np.std(m5["tracking_time_censored_s"])),
         "settled_fraction": float(np.mean(m5["settled"])),
         "tracking_time_10mm_s": float(np.mean(m10["tracking_time_censored_s"])),
         "tracking_time_10mm_s_std": float(np.std(m10["tracking_time_censored_s"])),
         "settled_fraction_10mm": float(np.mean(m10["settled"])),
         "per_seed": {"rmse_m": [None if not np.isfinite(x) else float(x) for x in m5["rmse_m"]],
                      "max_error_m": [None if not np.isfinite(x) else float(x) for x in m5["max_error_m"]],
                      "tracking_time_s": [None if not np.isfinite(x) else float(x) for x in m5["tracking_time_s"]],
                      "tracking_time_10mm_s": [None if not np.isfinite(x) else float(x)
                                               for x in m10["tracking_time_s"]]}}
    return r


def _timing(setup, spec, pc, seeds, n):
    """Per-episode (B = 1) vision compute time per frame: mean and std over the first n seeds (ms)."""
    tr = run_vision_episodes(setup, spec, pc[:, :n], seeds[:n])
    per = tr.compute_s[1:].mean(axis=0) * 1e3          # frame 0 may include one-off set-up
    return float(per.mean()), float(per.std()), per.tolist()


def _run_ilc(setup, S, robot, plant, pc, p_log, seeds, trials, dt, log_every, prog):
    """Variable-gain P-type ILC across repeated trials on the raw-triangulation reference.

    Trial j's camera noise is stream ``trials - 1 - j``, so the last (reported)
    trial sees the same noise as every other method (stream 0).  The learning
    error is the capture-aligned joint error ``q_meas(t) - q(t)``, with
    ``q_meas(t)`` the IK of the triangulated point captured at ``t`` (the raw
    reference read ``L`` frames later): ILC is non-causal within a trial, so
    it may use the delayed measurement.

    Trial rejection, per seed: a trial that diverged, or whose RMSE exceeds
    ``reject_factor`` times the seed's best accepted trial, is discarded; the
    next input is learned again from the last accepted trial's input and
    error with the seed's learning gain halved (P-type learning is linear in
    the error).  A real ILC installation guards its robot the same way.
    """
    from armtrack.reference import sample_reference
    spec = _specs(S)["raw"]
    h = S["ilc"]["period_s"]
    lat = setup.imperfections.latency_frames / setup.rig.frame_rate
    B = len(seeds)
    K = int(round(setup.duration / h)) + 1
    t_tab = np.arange(K) * h
    u = np.zeros((K, B, robot.n))
    gam = [max(0.3, 0.8 ** k) for k in range(trials)]
    prm = ILCParams(gamma_p=gam, dt=h, lead=S["ilc"]["lead_samples"], q_cutoff=S["ilc"]["q_cutoff_hz"])
    per_trial, last = [], None
    guard = ILCGuard.start(u)         # trial rejection, per seed (ilc_guarded_update)
    for j in range(trials):
        prog(j, trials, f"ILC trial {j + 1}/{trials}")
        gm, ge = episode_rngs(seeds, stream=trials - 1 - j)
        tr = run_vision(setup, spec, pc, gm, ge)
        g = Group("ilc", ILCFeedforward, ILCFeedforwardParams(u=u.copy(), period=h), np.arange(B))
        log, ctime, ticks = simulate_groups(setup, tr, [g], dt=dt, log_every=log_every, plant=plant)
        err = tool_target_error(log, p_log)
        m = episode_metrics(log.t, err, S["threshold_m"], S["window_start_s"], S["min_hold_s"])
        ok = ~m["diverged"]          # a diverged seed (dropped from the run) is counted, not averaged as NaN
        rm = np.where(ok, m["rmse_m"], np.inf)
        # error on the ILC table grid (log is every log_every * dt = h)
        ii = np.round(t_tab / (log_every * dt)).astype(int)
        q_meas = sample_reference(tr.reference(), t_tab + lat).q_d          # (K, B, n)
        started = np.isfinite(tr.p_est[np.clip(np.floor((t_tab + lat) * tr.fps + 1e-9).astype(int), 0,
                                                len(tr.t) - 1)]).all(-1)
        e = np.where(started[..., None], q_meas - log.q[ii], 0.0)
        u_next, guard, accepted = ilc_guarded_update(prm, guard, u, e, rm, ok, j, S["ilc"]["reject_factor"])
        per_trial.append({"trial": j + 1, "rmse_m": float(m["rmse_m"][ok].mean()) if ok.any() else None,
                          "rmse_m_std": float(m["rmse_m"][ok].std()) if ok.any() else None,
                          "max_error_m": float(m["max_error_m"][ok].mean()) if ok.any() else None,
                          "tracking_time_s": float(m["tracking_time_censored_s"].mean()),
                          "settled_fraction": float(m["settled"].mean()), "gamma_p": gam[j],
                          "diverged_seeds": int((~ok).sum()), "rejected_seeds": int((~accepted).sum())})
        last = (tr, log, err, ctime, ticks)
        u = u_next
    return per_trial, last


def run(out_dir: Path, *, quick: bool = False, progress=None) -> dict:
    """Run the seed 000 reproduction; writes results.json, report.html and figures into ``out_dir``."""
    from armtrack.robot.io import load_zoo
    from armtrack.sensing import Imperfections, stereo_rig
    from armtrack.trajectory import make_target

    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    prog = progress or (lambda *a, **k: None)
    S = json.loads(json.dumps(SETTINGS))
    if quick:
        S["duration_s"] = QUICK["duration_s"]
        S["seeds"] = QUICK["seeds"]
        S["timing_seeds"] = QUICK["timing_seeds"]
        S["ilc"]["trials"] = QUICK["ilc_trials"]
        S["window_start_s"] = QUICK["window_start_s"]
        S["min_hold_s"] = QUICK["min_hold_s"]
    S["quick"] = quick
    robot = load_zoo("aubo_i5")
    cam = S["camera"]
    rig = stereo_rig(frame_rate=cam["fps"])
    imp = Imperfections(sigma_px=cam["sigma_px"], latency_frames=cam["latency_frames"], p_drop=cam["p_drop"],
                        p_outlier=cam["p_outlier"])
    target = make_target("cosine")
    p_start = target.sample([0.0]).p[0]
    q0 = initial_configuration(robot, p_start + np.asarray(S["start_offset_m"]))
    S["q0_rad"] = q0.tolist()
    setup = TrackingSetup(robot, rig, imp, S["duration_s"], q0)
    dt, le = S["plant"]["dt_s"], S["log_every"]
    seeds = list(range(S["seeds"]))
    B = len(seeds)
    t_log = np.round(np.arange(int(round(S["duration_s"] / (dt * le))) + 1) * dt * le, 12)
    pc, p_log, x_cap = _episode_truth(target, setup.frame_times, t_log, seeds, full=True)
    ctrls = _controllers(robot, q0)
    plant = _plant(robot, S["plant"]["payload_kg_unknown_to_controllers"])

    # ---- motion models by held-out likelihood (seeds never used below) -----------------------------
    t0 = time.perf_counter()
    chosen, model_choice = B0.choose_models(setup, _specs(S), pc, quick=quick,
                                            progress=lambda d, tot, txt: prog(0.01 + 0.05 * d / max(tot, 1), 1, txt))
    model_s = time.perf_counter() - t0
    specs = _specs(S, chosen, target)

    # ---- vision side (batched over seeds; common camera noise, stream 0) --------------------------
    tracks = {}
    for i, (k, sp) in enumerate(specs.items()):
        prog(0.06 + 0.025 * i, 1, f"vision: {sp.name}")
        gm, ge = episode_rngs(seeds)
        tracks[k] = run_vision(setup, sp, pc, gm, ge, truth=x_cap)
    timing = {}
    for i, k in enumerate(("gspf", "sir", "ukf", "imm", "rbpf", "raw")):
        prog(0.3 + 0.02 * i, 1, f"timing (B = 1): {specs[k].name}")
        timing[k] = _timing(setup, specs[k], pc, seeds, S["timing_seeds"])

    # ---- one batched simulation: methods x seeds -----------------------------------------------
    plan = [  # (key, label, tracker, controller, in main table?)
        ("gspf", "PF tracker: GSPF (paper eqs. 19-28) + prediction", "gspf", "ct", True),
        ("sir", "PF tracker: SIR + prediction", "sir", "ct", True),
        ("ukf", "UKF tracker + prediction", "ukf", "ct", True),
        ("imm", "IMM tracker (CV + CA modes, EKF-matched) + prediction", "imm", "ct", True),
        ("rbpf", "PF tracker: Rao-Blackwellised PF (CV + CA modes, Kalman per particle) + prediction", "rbpf", "ct",
         True),
        ("jac", "[9] joint-angle compensation", "raw", "jac", True),
        ("arc", "[10] adaptive robust control", "raw", "arc", True),
        ("adrc", "[11] ADRC", "raw", "adrc", True),
        ("oracle", "bound: oracle (true target state at capture, same latency) + prediction", "oracle", "ct", True),
        ("true_kf", "bound: Kalman filter with the true motion model + prediction", "true_kf", "ct", True),
        ("gspf_s6", "ablation: session-6 PF tracker (GSPF CV q = 0.02, first-order hold, no acc. feedforward)",
         "gspf_s6", "ct_s6", False),
        ("gspf_nopred", "ablation: GSPF, no prediction", "gspf_nopred", "ct", False),
        ("raw_ct", "ablation: raw triangulation + servo", "raw", "ct", False),
        ("jac_pf", "ablation: joint-angle compensation on GSPF + prediction", "gspf", "jac", False),
        ("arc_pf", "ablation: adaptive robust on GSPF + prediction", "gspf", "arc", False),
        ("adrc_pf", "ablation: ADRC on GSPF + prediction", "gspf", "adrc", False),
    ]
    groups, parts = [], []
    for i, (key, label, trk, ck, _) in enumerate(plan):
        fam, prm = ctrls["ct" if ck == "ct_s6" else ck]
        servo = PositionServoParams(acc_ff=False) if ck == "ct_s6" else PositionServoParams()
        groups.append(Group(key, fam, prm, np.arange(B) + i * B, servo=servo))
        parts.append(tracks[trk])
    big = concat_tracks(parts)
    prog(0.4, 1, f"simulation: {len(plan)} methods x {B} seeds")
    t0 = time.perf_counter()
    log, ctime, ticks = simulate_groups(setup, big, groups, dt=dt, log_every=le, plant=plant)
    sim_s = time.perf_counter() - t0
    p_all = np.concatenate([p_log] * len(plan), axis=1)
    err = tool_target_error(log, p_all)
    budget = B0.budgets(robot, big, log, p_all, np.concatenate([pc] * len(plan), axis=1), plan, B, S)

    # ---- ILC across trials ---------------------------------------------------------------------
    prog(0.6, 1, "ILC trials")
    t0 = time.perf_counter()
    ilc_trials, (ilc_tr, ilc_log, ilc_err, ilc_ct, ilc_ticks) = _run_ilc(
        setup, S, robot, plant, pc, p_log, seeds, S["ilc"]["trials"], dt, le,
        lambda d, tot, txt: prog(0.6 + 0.15 * d / max(tot, 1), 1, txt))
    ilc_s = time.perf_counter() - t0

    # ---- metrics --------------------------------------------------------------------------------
    est_kind = {"gspf": "gspf", "sir": "sir", "ukf": "ukf", "imm": "imm", "rbpf": "rbpf", "raw": "raw", "gspf_nopred": "gspf", "gspf_s6": "gspf",
                "oracle": "raw", "true_kf": "raw"}     # the bounds are timed as what they replace (no filter)
    methods, ablations = [], []
    for i, (key, label, trk, ck, main) in enumerate(plan):
        rows = np.arange(B) + i * B
        r = {"name": label, "key": key, "estimator": specs[trk].name, "controller": CTRL_LABEL[ck]}
        r.update(_metrics_block(log.t, err, rows, S))
        tk = trk if trk in timing else est_kind[trk]
        tm = timing.get(tk, timing.get(est_kind[trk]))
        r["compute_ms_per_frame"], r["compute_ms_per_frame_std"] = tm[0], tm[1]
        r["controller_us_per_tick_batched"] = float(ctime[i] / max(ticks, 1) / B * 1e6)
        (methods if main else ablations).append(r)
    budget.update(B0.budgets(robot, ilc_tr, ilc_log, p_log, pc, [("ilc",)], B, S))
    r = {"name": f"[8] variable-gain ILC (trial {S['ilc']['trials']} of {S['ilc']['trials']})", "key": "ilc",
         "estimator": specs["raw"].name, "controller": CTRL_LABEL["ilc"]}
    r.update(_metrics_block(ilc_log.t, ilc_err, np.arange(B), S))
    r["compute_ms_per_frame"], r["compute_ms_per_frame_std"] = timing["raw"][0], timing["raw"][1]
    r["controller_us_per_tick_batched"] = float(ilc_ct[0] / max(ilc_ticks, 1) / B * 1e6)
    methods.insert(5, r)                      # after the five trackers

    # ---- estimator accuracy (capture-time error, 2-sigma coverage) ------------------------------
    t_cap = tracks["gspf"].t_capture
    okc = np.isfinite(t_cap)
    pcap_true = np.full_like(tracks["gspf"].p_est, np.nan)
    kk = np.round(np.nan_to_num(t_cap) * rig.frame_rate).astype(int)
    pcap_true[okc] = pc[kk[okc]]
    est = {}
    for k in ("gspf", "sir", "ukf", "imm", "rbpf", "raw"):
        tr = tracks[k]
        d = tr.p_est - pcap_true
        sd = np.sqrt(np.einsum("kbii->kbi", tr.cov_est))
        w = tr.t >= S["window_start_s"]
        e = np.linalg.norm(d[w], axis=-1)
        cover = np.abs(d[w]) <= 2 * sd[w]
        est[k] = {"name": specs[k].name, "rmse_m": float(np.sqrt(np.nanmean(e ** 2))),
                  "rmse_axis_m": np.sqrt(np.nanmean(d[w] ** 2, axis=(0, 1))).tolist(),
                  "coverage_2sigma": float(np.nanmean(cover)),
                  "coverage_2sigma_axis": np.nanmean(cover, axis=(0, 1)).tolist(),
                  "track_losses": int(tr.lost.sum()) if tr.lost is not None else 0}

    # ---- the PF tracker on other target motions -------------------------------------------------
    prog(0.78, 1, "other targets")
    t0 = time.perf_counter()
    other, o_groups, o_parts, o_truth = {}, [], [], []
    for j, nm in enumerate(OTHER_TARGETS):
        tg = make_target(nm, **OTHER_TARGET_OPTIONS.get(nm, {}))
        pcj, plj = _episode_truth(tg, setup.frame_times, t_log, seeds)
        # the arm starts at rest 0.15 m above this target's own start point (seed 0's for a random target)
        q0j = initial_configuration(robot, pcj[0, 0] + np.asarray(S["start_offset_m"]), q_seed=q0)
        setup_j = TrackingSetup(robot, rig, imp, S["duration_s"], q0j)
        for kk2 in ("gspf", "ukf"):
            gm, ge = episode_rngs(seeds)
            o_parts.append(run_vision(setup_j, specs[kk2], pcj, gm, ge))
            o_groups.append(Group(f"{nm}:{kk2}", *ctrls["ct"], np.arange(B) + len(o_groups) * B))
            o_truth.append(plj)
    otrack = concat_tracks(o_parts)
    o_log, _, _ = simulate_groups(setup, otrack, o_groups, dt=dt, log_every=le, plant=plant)
    o_err = tool_target_error(o_log, np.concatenate(o_truth, axis=1))
    for g_i, g in enumerate(o_groups):
        nm, kk2 = g.name.split(":")
        blk = _metrics_block(o_log.t, o_err, np.asarray(g.rows), S)
        blk.pop("per_seed")
        other.setdefault(nm, {})[kk2] = blk
    other_s = time.perf_counter() - t0

    # ---- conditions where a particle filter should win ------------------------------------------
    t0 = time.perf_counter()

    def _truth_of(name):
        return _episode_truth(target if name == "cosine" else make_target(name), setup.frame_times, t_log, seeds)
    conditions = B0.run_conditions(setup, {k: specs[k] for k in ("gspf", "sir", "ukf", "imm", "rbpf")}, _truth_of, seeds, S, plant,
                                   dt=dt, log_every=le,
                                   progress=lambda d, tot, txt: prog(0.8 + 0.08 * d / max(tot, 1), 1, txt))
    conditions_s = time.perf_counter() - t0

    results = {
        "seeds": B,
        "settings": S,
        "methods": [{k: v for k, v in m.items() if k != "per_seed"} | {"per_seed": m["per_seed"]} for m in methods],
        "ablations": ablations,
        "ilc_trials": ilc_trials,
        "estimators": est,
        "other_targets": other,
        "model_choice": model_choice,
        "budget": budget,
        "goals": B0.goals(methods, budget, S),
        "conditions": conditions,
        "condition_goals": B0.condition_goals(conditions),
        "timing_s": {"model_choice": model_s, "simulation_main": sim_s, "ilc": ilc_s, "other_targets": other_s,
                     "conditions": conditions_s, "total": time.perf_counter() - t_start},
        "paper": PAPER,
    }
    results["comparison"] = _comparison(results, S)
    prog(0.9, 1, "report")
    _report(out_dir, results, S, log, err, plan, B, tracks, pc, p_log, pcap_true, ilc_log, ilc_err, o_log, o_err,
            o_groups)
    results["timing_s"]["total"] = time.perf_counter() - t_start
    atomic_write_text(out_dir / "results.json", json.dumps(results, indent=1, default=_json_default,
                                                           allow_nan=False))
    prog(1, 1, "done")
    return results


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
