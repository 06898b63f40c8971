"""Seed 003: "Robot iterative PD optimization control algorithm" on the 3-DOF elbow arm.

``armtrack reproduce seed003 --out DIR`` -> ``DIR/seed003/{results.json, report.html, *.png}``.

What is reproduced (paper sec. 2.2 and 3.1, Table 2, Figs. 4-8), in the
principled form documented in :mod:`armtrack.control.task_pd` and
:mod:`armtrack.control.learning`:

* the helix of eq. 9 ``R = (0.5 sin t, 0.5 cos t, 0.5 + 0.05 t)`` for
  t in [0, 10] s; the arm starts *at rest* at the IK solution of R(0)
  (front shoulder, branch 0 of :func:`~armtrack.robot.ik.ik_elbow3`: the
  branch with the smallest joint-limit violation), so the path's initial
  speed of 0.5 m/s is a genuine transient;
* the plants are simulated at 1 kHz (RK4) with the controller at 1 kHz;
  "sampled at 5 Hz -> 51 points" is read as the *evaluation* grid: w_max and
  the mean error are taken over the 51 samples t = 0, 0.2, ..., 10 s (a
  5 Hz control loop cannot be stable with Kp = 440);
* kinematic plant (the paper's model): joint position servos with a
  first-order lag (``KinematicPlant`` defaults: T = 50 ms, |qd| <= 180 deg/s)
  driven by CLIK ``qd_c = J^-1 (V_d + Kp e + Td de)`` (:class:`TaskPD`);
* rigid-body plant: joint torques from computed torque on the IK'd joint
  reference (the fused Numba path of ``simulate``; the task-space
  resolved-acceleration controller :class:`ResolvedAcceleration` has the
  same closed-loop error dynamics with an exact model but only a NumPy path,
  about 15x slower), with torque limits 20/40/20 N m and a 0.5 kg tool
  payload the controller is not told about;
* "iterative PD optimisation": 90 candidate gain pairs, the best so far by
  w_max kept; candidates from the cross-entropy method in batches of 10
  (one batched simulation per batch); uniform random search and a 10 x 9
  grid are run too on the kinematic plant for comparison.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from armtrack.control.learning import (ILCFeedforwardParams, ILCParams, IterativePDParams, SearchSpace,
                                       iterative_pd, run_ilc, spatial_errors)
from armtrack.control.task_pd import TaskPDParams, TaskReference
from armtrack.experiments.reproduce.seed003_report import PAPER_TABLE2, _report
from armtrack.fileio import atomic_write_text
from armtrack.robot import kinematics as kin
from armtrack.robot.ik import ik_elbow3
from armtrack.robot.io import load_zoo

__all__ = ["run", "helix", "helix_joint", "PAPER_TABLE2", "joint_limit_report"]

IK_BRANCH = 0
DT = 1e-3
PAYLOAD_KG = 0.5
SPACES = {
    # CLIK: Kp in 1/s up to half the discrete stability bound 2/h of the 1 kHz
    # velocity integrator; Td (dimensionless) sets the damping T e'' + (1 + Td) e' + Kp e = 0.
    "kinematic": SearchSpace(kp=(10.0, 1000.0), td=(0.0, 5.0), kp_log=True, td_log=False),
    # Computed torque: e'' + Td e' + Kp e = 0 (joint space); Kp in 1/s^2, Td in 1/s (critical damping 2 sqrt(Kp) inside the box).
    "rigid_body": SearchSpace(kp=(10.0, 1.0e4), td=(1.0, 300.0), kp_log=True, td_log=True),
}


def helix(t):
    """Eq. 9 and its derivatives: (p, v, a), each (K, 3), for t (K,) in s."""
    t = np.asarray(t, float)
    z = np.zeros_like(t)
    p = np.stack([0.5 * np.sin(t), 0.5 * np.cos(t), 0.5 + 0.05 * t], -1)
    v = np.stack([0.5 * np.cos(t), -0.5 * np.sin(t), 0.05 + z], -1)
    a = np.stack([-0.5 * np.sin(t), -0.5 * np.cos(t), z], -1)
    return p, v, a


def helix_joint(robot, t, branch: int = IK_BRANCH):
    """Closed-form IK of the helix, continuous in J1: (q, qd, qdd), each (K, 3)."""
    p, v, a = helix(t)
    q = ik_elbow3(robot, p).q[:, branch].copy()
    # J1 follows atan2(y, x) = pi/2 - t (front shoulder) without 2 pi jumps.
    guess = np.pi / 2 - np.asarray(t, float) + (np.pi if branch >= 2 else 0.0)
    q[:, 0] += 2 * np.pi * np.round((guess - q[:, 0]) / (2 * np.pi))
    J = kin.jacobian(robot, q)[:, :3]
    qd = np.linalg.solve(J, v[..., None])[..., 0]
    Jd = kin.jacobian_dot(robot, q, qd)[:, :3]
    qdd = np.linalg.solve(J, (a - np.einsum("kij,kj->ki", Jd, qd))[..., None])[..., 0]
    return q, qd, qdd


def joint_limit_report(robot, t) -> dict:
    """Which joints of each IK branch leave Table 3's limits along the helix, and by how much (deg)."""
    lo, hi = np.degrees(robot.qlim)
    out = {"limits_deg": {"lo": lo.tolist(), "hi": hi.tolist()}, "branches": []}
    names = ["front, q3 > 0", "front, q3 < 0", "back, q3 > 0", "back, q3 < 0"]
    for b in range(4):
        q = np.degrees(helix_joint(robot, t, b)[0])
        over = np.maximum(q - hi, 0).max(0)
        under = np.maximum(lo - q, 0).max(0)
        out["branches"].append({
            "branch": b, "name": names[b], "min_deg": q.min(0).tolist(), "max_deg": q.max(0).tolist(),
            "excess_deg": np.maximum(over, under).tolist(),
            "fraction_outside": np.mean((q < lo) | (q > hi), axis=0).tolist(),
            "joints_outside": [f"J{j + 1}" for j in range(3) if max(over[j], under[j]) > 0]})
    return out


# ---------------------------------------------------------------------------
# Evaluators (one batched simulation per call)
# ---------------------------------------------------------------------------
def _evaluate_alive(sim, b, t_eval, t_plot, fields):
    """Metrics of ``b`` candidates from ``sim(alive) -> RunLog`` (logged every t_plot step), dropping divergers.

    ``simulate`` stops at the first diverging episode; that candidate scores
    ``w_max = inf`` and the batch is re-run without it.
    """
    from armtrack.errors import DivergenceError
    every = t_plot[1] - t_plot[0]
    ie = np.round(t_eval / every).astype(int)
    p_d = helix(t_eval)[0][:, None]
    S = len(t_plot)
    out = {"w_max": np.full(b, np.inf), "mean_abs": np.full(b, np.nan)}
    out.update({k: np.full((b, S, 3), np.nan) for k in fields})
    alive = np.arange(b)
    while len(alive):
        try:
            log = sim(alive)
        except DivergenceError as e:
            alive = np.delete(alive, int(e.state["episode"]))
            continue
        _, wm, mn = spatial_errors(p_d, log.tool_pos[ie])
        out["w_max"][alive], out["mean_abs"][alive] = wm, mn
        for k in fields:
            out[k][alive] = getattr(log, k).transpose(1, 0, 2)
        break
    return out


def _kinematic_evaluator(robot, ref, plant, q0, duration, t_eval, t_plot, fast="auto"):
    """CLIK (task_pd_clik) on the first-order position-servo plant: one batched simulate per call."""
    from armtrack.sim import simulate
    every = int(round((t_plot[1] - t_plot[0]) / DT))

    def evaluate(kp, td):
        def sim(alive):
            return simulate(robot, "task_pd_clik", TaskPDParams(Kp=kp[alive, None], Td=td[alive, None], period=DT),
                            ref, duration, q0=np.broadcast_to(q0, (len(alive), 3)), plant=plant, dt=DT,
                            log_every=every, seed=0, fast=fast)
        return _evaluate_alive(sim, len(kp), t_eval, t_plot, ("tool_pos", "q", "qd"))
    return evaluate


def _rigid_evaluator(robot, plant, q0, duration, t_eval, t_plot):
    from armtrack.control.basic import ComputedTorqueParams
    from armtrack.sim import joint_reference, simulate
    # The IK'd reference is the same for every candidate: solve it once on the
    # plant grid (the simulator samples at k * DT, the same products as here).
    grid = np.arange(int(round(duration / DT)) + 1) * DT
    table = helix_joint(robot, grid)

    def ref_fn(t):
        k = np.rint(np.asarray(t, float) / DT).astype(np.int64)
        if len(k) and k.min() >= 0 and k.max() < len(grid) and np.array_equal(grid[k], t):
            return tuple(a[k] for a in table)
        return helix_joint(robot, t)
    jref = joint_reference(fn=ref_fn)
    every = int(round((t_plot[1] - t_plot[0]) / DT))

    def evaluate(kp, td):
        g = np.ones(3)

        def sim(alive):
            return simulate(robot, "computed_torque", ComputedTorqueParams(Kp=kp[alive, None] * g,
                                                                           Kd=td[alive, None] * g),
                            jref, duration, q0=np.broadcast_to(q0, (len(alive), 3)), plant=plant, dt=DT,
                            log_every=every, seed=0, fast="auto")
        return _evaluate_alive(sim, len(kp), t_eval, t_plot, ("tool_pos", "q", "qd", "tau"))
    return evaluate


# ---------------------------------------------------------------------------
# Figures (rendering only; everything is computed before)
# ---------------------------------------------------------------------------
# ---------------------------------------------------------------------------
# The run
# ---------------------------------------------------------------------------
def _gradient_tuner(evaluate, space, t_eval, t_plot, evals):
    """Tune (Kp, Td) with batched central differences + Levenberg-Marquardt (armtrack.control.tuning).

    The tuner works in the search space's unit-box coordinates (log or
    linear per axis, as the CEM samples) and minimises the mean-square
    spatial error over the 5 Hz samples (a smooth cost; the paper's score,
    w_max, is a maximum and has no useful derivative).  Evaluation 1 is a
    batched scan of 5 Kp values at mid Td, the start; then every
    evaluation runs 5 lanes (centre and 4 differences).  Every lane's w_max
    is recorded, so the curve counts simulated candidates like the paper's
    iterations.
    """
    from armtrack.control.tuning import levenberg_marquardt
    ie = np.searchsorted(t_plot, t_eval)
    p_d = helix(t_eval)[0]
    K = len(t_eval)
    lanes_w = []

    def residuals(U):
        kp, td = space.to_gains(np.asarray(U, float))
        out = evaluate(kp, td)
        P = np.asarray(out["tool_pos"])[:, ie]
        R = ((p_d[None] - P) * 1e3 / np.sqrt(K)).reshape(len(kp), -1)      # mm: sum(R^2) = mean |e|^2
        w = np.asarray(out["w_max"], float)
        R[~np.isfinite(w)] = np.inf
        lanes_w.extend(np.where(np.isfinite(w), w, np.inf).tolist())
        return R
    t0 = time.perf_counter()
    U0 = np.stack([np.linspace(0.1, 0.9, 5), np.full(5, 0.5)], axis=1)
    R0 = residuals(U0)
    c0 = np.where(np.all(np.isfinite(R0), axis=1), np.sum(R0 * R0, axis=1), np.inf)
    res = levenberg_marquardt(residuals, U0[int(np.argmin(c0))], [0.0, 0.0], [1.0, 1.0], h=1e-3,
                              max_evals=evals - 1)
    wall = time.perf_counter() - t0
    kp, td = space.to_gains(res.z[None])
    w_best_run = np.minimum.accumulate(np.asarray(lanes_w))
    final = evaluate(kp, td)
    return {"method": "scan of 5 + Levenberg-Marquardt on the mean-square spatial error, 5 lanes per evaluation",
            "evaluations": 1 + res.evaluations, "simulated_candidates": len(lanes_w),
            "kp": float(kp[0]), "td": float(td[0]), "rms_error_mm": float(np.sqrt(res.cost)),
            "max_error_m": float(np.asarray(final["w_max"])[0]),
            "mean_abs_error_m": float(np.asarray(final["mean_abs"])[0]), "time_s": wall,
            "best_mse_mm2_per_evaluation": [float(np.min(c0))] + res.history_best.tolist(),
            "w_max_per_candidate": lanes_w, "best_w_max_per_candidate": w_best_run.tolist()}


def _row(res, it):
    r = res.best_at(it)
    r.pop("candidate")
    return r


def _ilc_demo(robot, q0, duration, t_eval, trials):
    """ILC (joint feedforward on the kinematic plant, no feedback) on the helix."""
    from armtrack.sim import KinematicPlant, joint_reference, simulate
    dt, h = 5e-3, 1e-2
    jref = joint_reference(fn=lambda t: helix_joint(robot, t))
    plant = KinematicPlant(robot)
    K = int(round(duration / h)) + 1
    p_d = helix(t_eval)[0][:, None]
    ie = np.round(t_eval / h).astype(int)
    a = float(np.exp(-h / plant.T.max()))
    out = {"plant_step_s": dt, "period_s": h, "trials": trials, "servo_pole": a}
    curves = {}
    for lab, prm in (("P-type, gamma_p = 1", ILCParams(gamma_p=1.0, dt=h, lead=1)),
                     ("PD-type, variable gains, Q 5 Hz", ILCParams(gamma_p=[1.5, 1.2, 1.0], gamma_d=0.01, dt=h,
                                                                    lead=1, q_cutoff=5.0))):
        wm = []

        def trial(u):
            log = simulate(robot, "ilc_feedforward", ILCFeedforwardParams(u=u, period=h), jref, duration,
                           q0=q0, plant=plant, dt=dt, control_rate=1 / h, log_every=int(round(h / dt)))
            wm.append(float(spatial_errors(p_d, log.tool_pos[ie])[1][0]))
            return log.error
        res = run_ilc(trial, np.zeros((K, 1, 3)), prm, trials)
        curves[lab] = (wm, res.norms.ravel().tolist())
        out[lab] = {"w_max_m": wm, "joint_rms_rad": res.norms.ravel().tolist(),
                    "gamma_p": prm.gamma_p, "gamma_d": prm.gamma_d, "q_cutoff_hz": prm.q_cutoff}
    return out, curves


def run(out_dir: Path, *, quick: bool = False, progress=None) -> dict:
    """Run the seed 003 reproduction; writes results.json, report.html and figures."""
    from armtrack.report.html import Report
    from armtrack.sim import KinematicPlant, RigidBodyPlant
    from armtrack.robot import dynamics as _dyn

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    prog = progress or (lambda *a, **k: None)
    robot = load_zoo("elbow3")
    duration = 1.0 if quick else 10.0
    iterations = 8 if quick else 90
    batch = 4 if quick else 10
    milestones = [m for m in (10, 50, 90) if m <= iterations] or [iterations]
    if quick:
        milestones = sorted({2, 4, iterations})
    t_eval = np.round(np.arange(int(round(duration * 5)) + 1) * 0.2, 12)     # 51 samples at 5 Hz
    t_plot = np.round(np.arange(int(round(duration * 50)) + 1) * 0.02, 12)   # 50 Hz for the figures
    q0 = helix_joint(robot, np.array([0.0]))[0][0]
    ref = TaskReference(helix, q_fn=lambda t: helix_joint(robot, t))
    seed = 3
    results = {"settings": {
        "robot": "elbow3", "duration_s": duration, "eval_samples": len(t_eval), "eval_rate_hz": 5,
        "plant_dt_s": DT, "control_rate_hz": 1 / DT, "iterations": iterations, "batch": batch, "seed": seed,
        "q0_rad": q0.tolist(), "ik_branch": IK_BRANCH, "quick": quick,
        "spaces": {k: {"kp": list(s.kp), "td": list(s.td), "kp_log": s.kp_log, "td_log": s.td_log}
                   for k, s in SPACES.items()}}}
    prog(0.02, 1, "joint limits")
    results["joint_limits"] = joint_limit_report(robot, np.linspace(0.0, 10.0, 51))

    # ---- kinematic plant -------------------------------------------------
    kplant = KinematicPlant(robot)
    ev = _kinematic_evaluator(robot, ref, kplant, q0, duration, t_eval, t_plot)
    t0 = time.perf_counter()
    ev(np.array([100.0, 200.0]), np.array([0.0, 1.0]))                       # JIT compile / cache load
    jit_s = time.perf_counter() - t0
    kin_runs = {}
    strategies = [("cem", dict(strategy="cem", batch=batch)),
                  ("random", dict(strategy="random", batch=iterations)),
                  ("grid", dict(strategy="grid", batch=iterations,
                                grid_shape=(10, 9) if iterations == 90 else (iterations // 2, 2)))]
    for i, (name, kw) in enumerate(strategies):
        prog(0.05 + 0.05 * i, 1, f"kinematic: {name}")
        prm = IterativePDParams(iterations=iterations, space=SPACES["kinematic"], **kw)
        kin_runs[name] = iterative_pd(ev, prm, np.random.default_rng(seed))
    kres = kin_runs["cem"]
    # Cross-check the fused loop against simulate's NumPy loop on the milestone candidates.
    sel = np.array(sorted({int(kres.best_index[m - 1]) for m in milestones}))
    prog(0.2, 1, "kinematic: cross-check with the NumPy loop")
    t0 = time.perf_counter()
    wm_np = _kinematic_evaluator(robot, ref, kplant, q0, duration, t_eval, t_plot, fast=False)(
        kres.kp[sel], kres.td[sel])["w_max"]
    numpy_s = time.perf_counter() - t0
    xcheck = float(np.max(np.abs(wm_np - kres.w_max[sel])))
    results["plants"] = {"kinematic": {
        "table2": [_row(kres, m) for m in milestones],
        "controller": "task_pd_clik: qd_c = J^-1 (V_d + Kp e + Td de), q_c integrated at 1 kHz",
        "plant": {"type": "KinematicPlant", "command": "position", "order": 1,
                  "time_constant_s": float(np.max(kplant.T)), "vlim_deg_s": np.degrees(kplant.vlim).tolist()},
        "strategy": "cem", "jit_compile_s": jit_s,
        "total_time_s": {k: float(v.time_s[-1]) for k, v in kin_runs.items()},
        "best": {k: _row(v, iterations) for k, v in kin_runs.items()},
        "w_max_per_iteration": {k: v.w_max.tolist() for k, v in kin_runs.items()},
        "best_w_max_per_iteration": {k: v.best_w_max.tolist() for k, v in kin_runs.items()},
        "kp_per_iteration": kres.kp.tolist(), "td_per_iteration": kres.td.tolist(),
        "crosscheck_simulate": {"candidates": [int(c) + 1 for c in sel], "max_abs_diff_w_max_m": xcheck,
                                "simulate_numpy_time_s": numpy_s}}}

    # ---- rigid-body plant ------------------------------------------------
    prog(0.3, 1, "rigid body: iterative PD (computed torque)")
    inr = _dyn.inertials_of(robot)
    rplant = RigidBodyPlant(robot, inertials=inr.with_payload(PAYLOAD_KG))
    rev = _rigid_evaluator(robot, rplant, q0, duration, t_eval, t_plot)
    rres = iterative_pd(rev, IterativePDParams(iterations=iterations, strategy="cem", batch=batch,
                                               space=SPACES["rigid_body"]), np.random.default_rng(seed))
    results["plants"]["rigid_body"] = {
        "table2": [_row(rres, m) for m in milestones],
        "controller": "computed_torque on the IK joint reference: tau = M (qdd_d + Td de_q + Kp e_q) + C qd + g "
                      "(nominal model; fused Numba path of simulate)",
        "plant": {"type": "RigidBodyPlant", "tlim_Nm": robot.tlim.tolist(), "payload_kg_unknown_to_controller": PAYLOAD_KG},
        "strategy": "cem", "total_time_s": float(rres.time_s[-1]),
        "w_max_per_iteration": rres.w_max.tolist(), "best_w_max_per_iteration": rres.best_w_max.tolist(),
        "kp_per_iteration": rres.kp.tolist(), "td_per_iteration": rres.td.tolist(),
        "torque_saturated_fraction_best": float(np.mean(np.abs(rres.extra["tau"][rres.best_index[-1]])
                                                        >= robot.tlim - 1e-9))}

    # ---- gradient tuner (issue 17): the same two gains in a handful of batched evaluations
    prog(0.7, 1, "gradient tuner")
    tuner_evals = 4 if quick else 10
    results["tuner"] = {"kinematic": _gradient_tuner(ev, SPACES["kinematic"], t_eval, t_plot, tuner_evals),
                        "rigid_body": _gradient_tuner(rev, SPACES["rigid_body"], t_eval, t_plot, tuner_evals)}

    # ---- ILC -------------------------------------------------------------
    prog(0.8, 1, "ILC")
    ilc, ilc_curves = _ilc_demo(robot, q0, duration, t_eval, 4 if quick else 10)
    results["ilc"] = ilc
    results["paper"] = PAPER_TABLE2

    # ---- comparison for the index ---------------------------------------
    header = ["iteration", "Kp (paper)", "Td (paper)", "max err paper (mm)", "mean err paper (mm)", "time paper (s)",
              "plant", "Kp (ours)", "Td (ours)", "max err ours (mm)", "mean err ours (mm)", "time ours (s)"]
    rows = []
    for pk in ("kinematic", "rigid_body"):
        for r in results["plants"][pk]["table2"]:
            p = next((x for x in PAPER_TABLE2 if x["iteration"] == r["iteration"]), None)
            rows.append([r["iteration"]] + ([p["kp"], p["td"], p["max_error_m"] * 1e3, p["mean_abs_error_m"] * 1e3,
                                             p["time_s"]] if p else ["—"] * 5)
                        + [pk, round(r["kp"], 3), round(r["td"], 4), r["max_error_m"] * 1e3,
                           r["mean_abs_error_m"] * 1e3, round(r["time_s"], 3)])
    k90 = results["plants"]["kinematic"]["table2"][-1]
    notes = [
        "Gains are not comparable across rows: the paper's Kp/Td multiply an undefined quantity; ours are CLIK "
        "gains (Kp in 1/s, Td dimensionless) on the kinematic plant and computed-torque outer-loop gains (1/s^2, 1/s, joint space) on "
        "the rigid-body plant. Candidates come from the cross-entropy method (batches of 10); the paper does not say "
        "how it chose its 90 pairs.",
        "Errors are over the 51 samples at 5 Hz; the plants run at 1 kHz. The arm starts at rest at the helix start, "
        "so the 0.5 m/s initial path speed is a transient that dominates w_max.",
        f"Times: ours are wall-clock seconds for all candidates so far (batched, simulate's compiled loop on "
        f"both plants; the struct-of-arrays kernel on the rigid body); the paper's are MATLAB R2018b on an i7-8750H. "
        f"Kinematic iteration {k90['iteration']}: {k90['time_s']:.3f} s.",
        "The helix is outside Table 3's joint limits on every IK branch (J3 by 28-49 deg on the front branches; see "
        "the report); the simulations, like the paper's, do not enforce position limits.",
    ]
    results["comparison"] = {"title": "Seed 003 Table 2: iterative PD optimisation on the eq. 9 helix (ours vs paper)",
                             "header": header, "rows": rows, "notes": notes}

    # ---- report ----------------------------------------------------------
    prog(0.9, 1, "report")
    _report(out_dir, results, kin_runs, rres, milestones, t_plot, t_eval, robot, ilc_curves, quick,
            helix(t_plot))
    atomic_write_text(out_dir / "results.json", json.dumps(results, indent=1, default=float, allow_nan=True))
    prog(1, 1, "done")
    return results
