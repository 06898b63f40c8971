"""Reproduction of seed 002 (task-space computed torque with RBF compensation, §4.1)
and of the textbook example it follows (Liu's RBF adaptive control in task space).

Setup (seed 002 §4.1): planar 2-link arm with Liu's lumped closed-form dynamics
(zoo model ``planar2_liu``, l1 = l2 = 1 m, P = [1.66, 0.42, 0.63, 3.75, 1.25]),
tip payload 0 -> 0.5 kg at t = 4 s (the controllers are not told), plant RK4
at 1 kHz, control at 1 kHz, 10 s.

Reference and start.  Eq. 22 (x = cos t, y = sin t) is a unit circle about the
*origin*; the text calls it "a circle with radius 1.0 and centre (1.0 1.0)"
and starts the tool "at the centre of the circle (1.0, 1.0)".  The circle of
the text leaves the workspace (|x| up to 1 + sqrt 2 > l1 + l2 = 2), and the
centre of eq. 22's circle is the singular configuration q2 = pi, so the only
reading that can be simulated is: **reference eq. 22, start at (1, 1)**
(which is the centre of the textbook's circle x = 1 + 0.2 cos pi t, where the
phrase comes from).  Both other readings are checked and reported.

Cases (paper task):

1. ``ct_exact``: eq. 15 computed torque, exact model, Kp = Kd = 30 (eq. 23);
2. ``ct_wrong``: the same with the controller's model scaled by 0.8
   (every P_i x 0.8: the 20 % *under*-estimate; 1.2 is a supplementary row);
3. ``rbf_wrong``: RBF compensation (rbf_task_space with the wrong model as
   nominal part), K = Kd = 30 and Lam = Kd^-1 Kp = 1 so that
   ``K r = Kd ed + Kp e`` is eq. 23's PD action, Ks = 0.5;
   ``sl_fixed_wrong``: the same law with adaptation off (ablation: what the
   network adds).

(The textbook gains Lam = 15, K = 30 on the paper task diverge: with the
1 m initial error, K r = 450 N swings the arm through joint speeds above
1000 rad/s within 20 ms, at 1 kHz and at 200 Hz alike, so that row is not run.)

Textbook case ``textbook_rbf``: x_d = 1 + 0.2 cos pi t, y_d = 1 + 0.2 sin pi t,
start (1, 1), Lam = 15, K = 30, Ks = 0.5, no model, 7 nodes, centres
0.25:0.25:1.75 / -1.5:0.5:1.5, b = 10, weights from 0.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from armtrack.control.rbf import RBFTaskSpace, RBFTaskSpaceParams
from armtrack.control.task_space import TaskSpaceCT, TaskSpaceCTParams, task_kinematics, task_reference
from armtrack.fileio import atomic_write_text
from armtrack.robot import dynamics as D
from armtrack.robot.ik import ik_planar2
from armtrack.robot.io import get_model
from armtrack.sim.disturbances import PayloadStep
from armtrack.sim.runlog import RunLog
from armtrack.sim.simulator import simulate

__all__ = ["run", "circle", "tracking_metrics", "CASE_NAMES"]

DURATION = 10.0
DT = 1e-3
T_PAYLOAD = 4.0
PAYLOAD = 0.5
TOL = 0.01
START = (1.0, 1.0)
KP = KD = 30.0                     # eq. 23
WRONG = 0.8                        # controller's P = 0.8 * true P
PAPER_REF = dict(center=(0.0, 0.0), radius=1.0, omega=1.0)                 # eq. 22
TEXTBOOK_REF = dict(center=(1.0, 1.0), radius=0.2, omega=np.pi)

# name, controller, description
CASE_NAMES = {
    "ct_exact": ("task_space_ct", "(1) computed torque eq. 15, exact model"),
    "ct_wrong": ("task_space_ct", f"(2) computed torque eq. 15, model x{WRONG}"),
    "rbf_wrong": ("rbf_task_space", f"(3) RBF compensation, model x{WRONG}"),
    "ct_wrong_1.2": ("task_space_ct", "(2') computed torque eq. 15, model x1.2"),
    "ct_exact_no_payload": ("task_space_ct", "(1') computed torque eq. 15, exact model, no payload step"),
    "rbf_wrong_1.2": ("rbf_task_space", "(3') RBF compensation, model x1.2"),
    "sl_fixed_wrong": ("rbf_task_space", f"(3-ablation) same law, adaptation off, model x{WRONG}"),
    "textbook_rbf": ("rbf_task_space", "textbook: RBF, no model, circle 1+0.2(cos, sin)(pi t)"),
}


def circle(center, radius, omega):
    """``t -> (x, xd, xdd)`` (K, 2) of ``center + radius (cos wt, sin wt)``."""
    c = np.asarray(center, float)

    def fn(ts):
        ts = np.asarray(ts, float)[:, None]
        cs = np.concatenate([np.cos(omega * ts), np.sin(omega * ts)], axis=1)
        sn = np.concatenate([-np.sin(omega * ts), np.cos(omega * ts)], axis=1)
        return c + radius * cs, radius * omega * sn, -radius * omega ** 2 * cs
    return fn


def _stack(fns):
    """One reference function per episode -> (K, B, m) arrays."""
    def fn(ts):
        outs = [f(ts) for f in fns]
        return tuple(np.stack([o[i] for o in outs], axis=1) for i in range(3))
    return fn


def tracking_metrics(t, err, t_payload=T_PAYLOAD, tol=TOL) -> dict:
    """Contract metrics of one episode from ``err`` = |e(t)| (T,) in metres."""
    t = np.asarray(t, float)
    err = np.asarray(err, float)

    def settle(mask):
        tt, ee = t[mask], err[mask]
        above = np.nonzero(ee >= tol)[0]
        if len(above) == 0:
            return float(tt[0])
        if above[-1] == len(ee) - 1:
            return None
        return float(tt[above[-1] + 1])

    def at(ts):
        return float(np.interp(ts, t, err)) if t[0] <= ts <= t[-1] else None
    late = (t >= 6.0 - 1e-9) & (t <= 10.0 + 1e-9)
    after = t >= t_payload - 1e-9
    return {
        "error_at_2s_m": at(2.0),
        "convergence_time_s": settle(np.ones_like(t, bool)),
        "convergence_time_before_payload_s": settle(t < t_payload - 1e-9) if t[-1] >= t_payload else None,
        "payload_peak_error_m": float(err[after].max()) if after.any() else None,
        "error_at_payload_m": at(t_payload),
        "rms_error_6_10_m": float(np.sqrt(np.mean(err[late] ** 2))) if late.sum() > 1 and t[-1] >= 10 - 1e-9
        else None,
        "max_error_m": float(err.max()),
    }


def _readings(robot) -> dict:
    """The three readings of the reference / start of §4.1, checked."""
    th = np.linspace(0, 2 * np.pi, 3601)
    text_circle = np.stack([1 + np.cos(th), 1 + np.sin(th), 0 * th], axis=1)
    ok_text = ik_planar2(robot, text_circle).success.any(axis=-1)
    centre_eq22 = ik_planar2(robot, np.array([0.0, 0.0, 0.0]))
    q_c = centre_eq22.q[0]
    detJ = robot.links[0].a * robot.links[1].a * np.sin(q_c[1])
    return {
        "adopted": "eq. 22 reference (unit circle about the origin), start at (1, 1)",
        "A_eq22_start_1_1": {"feasible": True, "initial_error_m": float(np.hypot(1 - 1, 1 - 0)),
                             "note": "(1, 1) is the centre of the textbook circle 1 + 0.2 (cos, sin)(pi t)"},
        "B_text_circle_centre_1_1_radius_1": {
            "feasible": False, "fraction_of_circle_unreachable": float(1 - ok_text.mean()),
            "max_distance_from_base_m": float(1 + np.sqrt(2)), "reach_m": 2.0},
        "C_start_at_centre_of_eq22_circle": {
            "feasible": False, "q2_rad": float(q_c[1]), "det_J": float(detJ),
            "note": "the origin is the folded-arm singularity (q2 = pi, det J = 0); x -> F -> tau is undefined"},
    }


def _q0(robot, starts):
    # Elbow branch q2 >= 0: seed 002 eq. 5 with q2 = arccos(...) >= 0 (as in the textbook code).
    res = ik_planar2(robot, np.array([[s[0], s[1], 0.0] for s in starts]))
    if not np.all(res.success[:, 0]):
        raise RuntimeError("start position unreachable")
    return res.q[:, 0, :]


def _post(log, robot, ref_fns):
    """Task-space signals of a run: dict of (T, B, ...) arrays."""
    T, B, n = log.q.shape
    q, qd = log.q.reshape(-1, n), log.qd.reshape(-1, n)
    x, xd, J, _ = task_kinematics(robot, q, qd, (0, 1))
    F = np.linalg.solve(np.swapaxes(J, -1, -2), log.tau.reshape(-1, n)[..., None])[..., 0]
    xr = np.stack([np.stack(f(log.t)[:2], axis=0) for f in ref_fns], axis=2)   # (2, T, B, m)
    x, xd, F = x.reshape(T, B, 2), xd.reshape(T, B, 2), F.reshape(T, B, 2)
    e = xr[0] - x
    return {"x": x, "xd": xd, "x_d": xr[0], "xd_d": xr[1], "e": e, "en": np.linalg.norm(e, axis=-1),
            "F": F, "tau": log.tau}


def _cases():
    """(name, reference fn, model factor, family, params) per episode group."""
    paper = circle(**PAPER_REF)
    textbook = circle(**TEXTBOOK_REF)
    ct = [("ct_exact", paper, 1.0), ("ct_wrong", paper, WRONG), ("ct_wrong_1.2", paper, 1.2),
          ("ct_exact_no_payload", paper, 1.0)]
    lam_pd = KP / KD                      # K r = Kd ed + Kp e  <=>  K = Kd, Lam = Kd^-1 Kp
    rbf = [  # name, ref, factor, use_model, Lam, K, Ks, adaptive
        ("rbf_wrong", paper, WRONG, True, lam_pd, KD, 0.5, True),
        ("sl_fixed_wrong", paper, WRONG, True, lam_pd, KD, 0.5, False),
        ("rbf_wrong_1.2", paper, 1.2, True, lam_pd, KD, 0.5, True),
        ("textbook_rbf", textbook, 1.0, False, 15.0, 30.0, 0.5, True),
    ]
    return ct, rbf


def _simulate(quick: bool, progress):
    robot = get_model("planar2_liu")
    dt = 2e-3 if quick else DT
    base = D.inertials_of(robot)
    ct, rbf = _cases()
    nct = len(ct)
    ct_params = TaskSpaceCTParams(Kp=KP, Kd=KD, form="paper")
    ct_inr = base.scaled(np.array([[c[2]] * 2 for c in ct]))
    col = lambda i: np.array([c[i] for c in rbf], float)  # noqa: E731
    adapt = col(7)
    p0 = RBFTaskSpaceParams()
    rbf_params = RBFTaskSpaceParams(Lam=col(4)[:, None], K=col(5)[:, None], Ks=col(6)[:, None],
                                    gamma_D=p0.gamma_D * adapt, gamma_C=p0.gamma_C * adapt,
                                    gamma_G=p0.gamma_G * adapt, use_model=col(3).astype(bool))
    rbf_inr = base.scaled(np.repeat(col(2)[:, None], 2, axis=1))
    B = nct + len(rbf)
    payload = np.array([0.0 if c[0].endswith("no_payload") else PAYLOAD for c in ct + rbf])
    refs = [c[1] for c in ct] + [c[1] for c in rbf]
    t0 = time.perf_counter()
    # one call per family (each runs in the simulator's compiled loop; the episodes are independent)
    logs = []
    for fam, prm, rows, inr in ((TaskSpaceCT, ct_params, np.arange(nct), ct_inr),
                                (RBFTaskSpace, rbf_params, np.arange(nct, B), rbf_inr)):
        logs.append(simulate(robot, fam, prm, task_reference(_stack([refs[i] for i in rows])), DURATION,
                             q0=_q0(robot, [START] * rows.size), dt=dt, controller_inertials=inr,
                             disturbances=[PayloadStep(T_PAYLOAD, payload[rows])], seed=0))
    log = RunLog(t=logs[0].t, **{k: np.concatenate([getattr(lg, k) for lg in logs], axis=1)
                                 for k in ("q", "qd", "qdd", "tau")}, meta=logs[0].meta)
    seconds = time.perf_counter() - t0
    if progress:
        progress(0.8, 1.0, "simulated")
    sig = _post(log, robot, refs)
    out = {}
    for b, c in enumerate(ct):
        out[c[0]] = dict(t=log.t, b=b, sig=sig, factor=c[2])
    for j, c in enumerate(rbf):
        out[c[0]] = dict(t=log.t, b=nct + j, sig=sig, factor=c[2], Lam=c[4], K=c[5], Ks=c[6],
                         adaptive=c[7], use_model=c[3])
    return robot, dt, out, seconds


def _ep(res, key):
    return res["sig"][key][:, res["b"]]


def _figures(rep, out):
    from matplotlib.figure import Figure

    paper_cases = ["ct_exact", "ct_wrong", "rbf_wrong"]
    colors = {"ct_exact": "tab:blue", "ct_wrong": "tab:orange", "rbf_wrong": "tab:green",
              "textbook_rbf": "tab:purple", "sl_fixed_wrong": "tab:gray", "ct_wrong_1.2": "tab:brown",
              "rbf_wrong_1.2": "tab:olive", "ct_exact_no_payload": "tab:red"}

    def tracking(key_act, key_des, ylabel, name, caption):
        fig = Figure(figsize=(11, 6))
        ax = fig.subplots(2, 2, sharex=True)
        for j, lab in enumerate(("x", "y")):
            a = ax[j, 0]
            r0 = out["ct_exact"]
            a.plot(r0["t"], _ep(r0, key_des)[:, j], "r--", lw=1.5, label="desired (eq. 22)")
            for nm in paper_cases:
                a.plot(out[nm]["t"], _ep(out[nm], key_act)[:, j], color=colors[nm], lw=1, label=nm)
            a.set_ylabel(f"{ylabel} {lab}")
            tb = out["textbook_rbf"]
            b = ax[j, 1]
            b.plot(tb["t"], _ep(tb, key_des)[:, j], "r--", lw=1.5, label="desired (textbook)")
            b.plot(tb["t"], _ep(tb, key_act)[:, j], color=colors["textbook_rbf"], lw=1, label="textbook_rbf")
            for a_ in (a, b):
                a_.axvline(T_PAYLOAD, color="k", lw=0.5, ls=":")
                a_.grid(alpha=0.3)
        ax[0, 0].set_title("paper task (eq. 22)")
        ax[0, 1].set_title("textbook task")
        ax[0, 0].legend(fontsize=7)
        ax[0, 1].legend(fontsize=7)
        ax[1, 0].set_xlabel("t (s)")
        ax[1, 1].set_xlabel("t (s)")
        rep.figure(fig, name, caption)

    tracking("x", "x_d", "position (m)", "position_tracking",
             "Position tracking (cf. paper Fig. 3). Dotted line: payload 0 -> 0.5 kg at t = 4 s.")
    tracking("xd", "xd_d", "velocity (m/s)", "velocity_tracking", "Velocity tracking (cf. paper Fig. 4).")

    fig = Figure(figsize=(11, 6))
    ax = fig.subplots(2, 2, sharex=True)
    for c, nm in enumerate(("rbf_wrong", "textbook_rbf")):
        r = out[nm]
        for j, col in enumerate(("r", "b")):
            ax[0, c].plot(r["t"], _ep(r, "F")[:, j], col, lw=1, label=f"F_x{j + 1}")
            ax[1, c].plot(r["t"], _ep(r, "tau")[:, j], col, lw=1, label=f"tau_{j + 1}")
        ax[0, c].set_title(nm)
        ax[0, c].set_ylabel("F_x (N)")
        ax[1, c].set_ylabel("tau (N m)")
        ax[1, c].set_xlabel("t (s)")
        for a in ax[:, c]:
            a.legend(fontsize=7)
            a.grid(alpha=0.3)
    rep.figure(fig, "control_inputs", "Control inputs F_x and tau = J^T F_x (cf. paper Fig. 5); red: axis/joint 1, "
               "blue: axis/joint 2. The initial spike comes from the 1 m initial error (paper task).")

    fig = Figure(figsize=(11, 5))
    ax = fig.subplots(1, 2)
    r0 = out["ct_exact"]
    ax[0].plot(*_ep(r0, "x_d").T, "r--", lw=1.5, label="desired (eq. 22)")
    for nm in paper_cases:
        ax[0].plot(*_ep(out[nm], "x").T, color=colors[nm], lw=1, label=nm)
    ax[0].plot(*START, "ko", label="start (1, 1)")
    tb = out["textbook_rbf"]
    ax[1].plot(*_ep(tb, "x_d").T, "r--", lw=1.5, label="desired (textbook)")
    ax[1].plot(*_ep(tb, "x").T, color=colors["textbook_rbf"], lw=1, label="textbook_rbf")
    ax[1].plot(*START, "ko", label="start (1, 1)")
    for a in ax:
        a.set_aspect("equal")
        a.set_xlabel("x (m)")
        a.set_ylabel("y (m)")
        a.legend(fontsize=7)
        a.grid(alpha=0.3)
    rep.figure(fig, "xy_path", "Path in the x-y plane (cf. paper Fig. 6).")

    fig = Figure(figsize=(11, 4.5))
    a = fig.subplots()
    for nm, r in out.items():
        a.semilogy(r["t"], np.maximum(_ep(r, "en"), 1e-6), color=colors[nm], lw=1,
                   ls="-" if nm in paper_cases or nm == "textbook_rbf" else "--", label=nm)
    a.axhline(TOL, color="k", lw=0.8, ls=":", label="1 cm")
    a.axvline(T_PAYLOAD, color="k", lw=0.5, ls=":")
    a.set_xlabel("t (s)")
    a.set_ylabel("|e| (m)")
    a.set_ylim(1e-5, 2)
    a.grid(alpha=0.3, which="both")
    a.legend(fontsize=7, ncol=3)
    rep.figure(fig, "error_norm", "Task-space error norm |x_d - x| of every case (log scale).")


def _f(v, unit=""):
    return "never" if v is None else f"{v:.3g}{unit}"


def run(out_dir: Path, *, quick: bool = False, progress=None) -> dict:
    """Reproduce seed 002 §4.1 and the textbook case; write results.json, report.html, PNGs.

    Parameters
    ----------
    out_dir : Path
    quick : bool
        2 ms plant / control step instead of 1 ms (same 10 s), for tests.
    progress : callable(done, total, text), optional

    Returns
    -------
    dict
        The content of results.json.
    """
    from armtrack.report.html import Report

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    if progress:
        progress(0.0, 1.0, "simulating")
    robot, dt, out, sim_seconds = _simulate(quick, progress)
    cases = []
    for nm, r in out.items():
        m = tracking_metrics(r["t"], _ep(r, "en"))
        row = {"name": nm, "controller": CASE_NAMES[nm][0], "description": CASE_NAMES[nm][1],
               "model_factor": r["factor"], **m}
        for k in ("Lam", "K", "Ks", "adaptive", "use_model"):
            if k in r:
                row[k] = r[k]
        cases.append(row)
    by = {c["name"]: c for c in cases}
    tb, rw, ce, cw = by["textbook_rbf"], by["rbf_wrong"], by["ct_exact"], by["ct_wrong"]

    readings = _readings(robot)
    frac = 100 * readings["B_text_circle_centre_1_1_radius_1"]["fraction_of_circle_unreachable"]
    paper = {"claim": "the end effector tracks the ideal position and velocity 'in less than 2 seconds' "
                      "(§4.1, Figs. 3-4, read off the figures; no number is tabulated)",
             "convergence_time_s_upper": 2.0, "controller": "RBF compensation (Fig. 3 'neural network model')",
             "textbook_rerun": {"convergence_time_s": 1.8, "payload_bump_m": 0.006,
                                "source": "independent re-run of the textbook code (given in the brief)"}}
    notes = [
        f"Reading of §4.1: eq. 22 is a unit circle about the origin, the text's circle (centre (1, 1), radius 1) "
        f"leaves the 2 m workspace on {frac:.0f} % of its length, and the centre of eq. 22's circle is the "
        "folded-arm "
        "singularity; so we track eq. 22 from the start (1, 1), an initial error of 1 m (the textbook starts "
        "0.2 m from its circle).",
        "With Kp = Kd = 30 (eq. 23) the error dynamics of eq. 17 are heavily over-damped: the slow pole is near "
        "Kp/Kd = 1 1/s, so a 1 m initial error needs about ln(100) = 4.6 s to fall to 1 cm (ours, exact model "
        f"without the payload step: {_f(by['ct_exact_no_payload']['convergence_time_s'], ' s')}). The paper's "
        "'< 2 s' cannot hold for 1 cm with these gains and this start; it is consistent only with a much "
        "coarser reading of its figures (error at 2 s is given in the table).",
        "The payload step (0 -> 0.5 kg at 4 s) is not known to any controller. A tip point mass m adds exactly "
        "J^T [0, m g] to the joint gravity, i.e. a constant 0.5 * 9.8 = 4.9 N downward task force; eq. 15 resists "
        f"it with Kp = {KP:g} N/m only, a quasi-static error of 4.9 / 30 = 0.16 m (ours: "
        f"{ce['rms_error_6_10_m']:.3g} m RMS over 6-10 s with the exact model). The paper's figures show no "
        "such offset; it does not say how its load enters.",
        "Eq. 15 prints a double-dotted G_x (read as G_x), and eq. 20 ends in 'ed^T Kp e <= 0'; with eq. 17 the "
        "Kp terms cancel and Vdot = -ed^T Kd ed <= 0 (for tracking too, by the skew symmetry of Dx_dot - 2 Cx) "
        "-- what tests/control/test_task_space.py checks.",
        f"Wrong model: every P_i scaled by {WRONG} (controller under-estimates inertia and gravity); "
        "the 1.2 factor is a supplementary row.",
        "RBF on the paper task uses K = Kd = 30 and Lam = Kp/Kd = 1, so that K r equals eq. 23's PD action; "
        "the paper gives no Lam, K, Ks or adaptation gains. Ks = 0.5 and the network layout are the textbook's; "
        "adaptation gains Gamma_D = 2, Gamma_C = 0.5, Gamma_G = 5 follow a public port of the textbook code "
        "(the brief does not give them).",
        "The textbook gains (Lam = 15, K = 30) applied to the paper task diverge (K r = 450 N on a 1 m "
        "error drives joint speeds past 1000 rad/s within 20 ms), so the paper task uses the eq. 23 mapping above.",
        "Textbook case: compared, not tuned: our convergence time and payload bump are what the stated "
        "parameters give in our simulator (1 kHz RK4 plant, 1 kHz zero-order-hold control, Euler weight "
        "update at the control rate, discontinuous sgn). Candidate causes of the gap to ~1.8 s, none tuned: "
        "the adaptation gains (not given), continuous (ODE-state) vs per-tick weight integration, the Gaussian "
        "convention exp(-|z-c|^2 / b^2) vs / (2 b^2), and network inputs x vs q. With b = 10 and inputs within "
        "3 of the centres every basis function is between 0.91 and 1, so each network is nearly one adaptive "
        "constant, which limits how well position-dependent terms (gravity) are learned.",
    ]
    if quick:
        notes.append("QUICK RUN: 2 ms step instead of 1 ms; numbers differ slightly from the full run.")
    comparison = {
        "title": "Seed 002: task-space computed torque / RBF compensation vs paper and textbook",
        "header": ["quantity", "paper / textbook", "ours"],
        "rows": [
            ["paper task, RBF + wrong model: time to |e| < 1 cm (stays)", "< 2 s (visual)",
             _f(rw["convergence_time_s"], " s")],
            ["paper task, RBF + wrong model: |e| at 2 s", "~0 (visual)", _f(rw["error_at_2s_m"], " m")],
            ["paper task, CT exact model: time to |e| < 1 cm", "< 2 s (visual)", _f(ce["convergence_time_s"], " s")],
            ["paper task, CT exact model: |e| at 2 s", "~0 (visual)", _f(ce["error_at_2s_m"], " m")],
            ["paper task, CT exact model, no payload: time to |e| < 1 cm", "< 2 s (visual)",
             _f(by["ct_exact_no_payload"]["convergence_time_s"], " s")],
            ["paper task, CT wrong model: RMS |e| 6-10 s", "not reported", _f(cw["rms_error_6_10_m"], " m")],
            ["paper task, RBF + wrong model: RMS |e| 6-10 s", "not reported", _f(rw["rms_error_6_10_m"], " m")],
            ["textbook: time to |e| < 1 cm (before payload)", "~1.8 s", _f(tb["convergence_time_before_payload_s"], " s")],
            ["textbook: peak |e| after payload step", "~6 mm", _f(tb["payload_peak_error_m"], " m")],
        ],
        "notes": notes,
    }
    results = {
        "seed": "002",
        "quick": bool(quick),
        "setup": {"robot": robot.name, "P": list(robot.closed_form.params["P"]), "l1": 1.0, "l2": 1.0,
                  "dt_s": dt, "duration_s": DURATION, "integrator": "rk4", "payload": [T_PAYLOAD, PAYLOAD],
                  "start_xy": list(START), "Kp": KP, "Kd": KD, "wrong_model_factor": WRONG,
                  "reference_paper": "x = cos t, y = sin t (eq. 22)",
                  "reference_textbook": "x = 1 + 0.2 cos(pi t), y = 1 + 0.2 sin(pi t)",
                  "rbf": {"nodes": 7, "centers_pos": list(RBFTaskSpaceParams().centers_pos),
                          "centers_vel": list(RBFTaskSpaceParams().centers_vel), "width": 10.0,
                          "gamma_D": 2.0, "gamma_C": 0.5, "gamma_G": 5.0, "inputs": "task (x, xd)"}},
        "readings": readings,
        "paper": paper,
        "cases": cases,
        "comparison": comparison,
    }

    rep = Report(out_dir, "Seed 002 reproduction: task-space computed torque and RBF compensation")
    rep.paragraph("Planar 2-link arm with Liu's closed-form dynamics (planar2_liu), payload 0 -> 0.5 kg at "
                  f"t = 4 s, plant RK4 at {1 / dt:g} Hz, control at the same rate, 10 s. "
                  "Command: armtrack reproduce seed002 --out DIR.")
    rep.heading("Results vs paper / textbook")
    rep.table(comparison["header"], comparison["rows"], caption=comparison["title"])
    rep.heading("All cases")
    hdr = ["case", "controller", "model x", "|e| at 2 s (m)", "t(|e|<1 cm, stays) (s)",
           "t(<1 cm before 4 s) (s)", "peak |e| after 4 s (m)", "RMS |e| 6-10 s (m)"]
    rep.table(hdr, [[c["description"], c["controller"], c["model_factor"], c["error_at_2s_m"],
                     _f(c["convergence_time_s"]), _f(c["convergence_time_before_payload_s"]),
                     c["payload_peak_error_m"], c["rms_error_6_10_m"]] for c in cases])
    rep.heading("Differences from the paper and why")
    for nt in notes:
        rep.paragraph(nt, cls="note")
    rep.heading("Readings of the reference and start (§4.1)")
    rep.json_block(results["readings"], "checked readings")
    rep.heading("Figures")
    if progress:
        progress(0.9, 1.0, "figures")
    _figures(rep, out)
    results["figures"] = list(rep.figures)
    results["seconds"] = time.perf_counter() - t_start
    results["simulation_seconds"] = sim_seconds
    rep.json_block(results)
    atomic_write_text(out_dir / "results.json", json.dumps(results, indent=1, allow_nan=False))
    rep.write()
    if progress:
        progress(1.0, 1.0, "done")
    return results
