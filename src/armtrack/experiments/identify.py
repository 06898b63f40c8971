"""``armtrack identify SCENARIO --out DIR``: a dynamic identification experiment in simulation.

The experiment a lab would run, end to end:

1. **The arm.** The scenario names a zoo model (the CAD model, the
   *prior*); the simulated arm is that model with what the CAD does not
   know (``[truth]``: scaled link masses and inertias, a payload, scaled
   friction).
2. **Excitation.** A finite-Fourier trajectory optimised for the condition
   number of the stacked base regressor within the joint limits
   (:func:`armtrack.robot.identification.exciting_trajectory`), tracked in
   closed loop (computed torque on the *prior* model, 1 kHz, RK4, encoder
   noise in the loop) on the true arm.
3. **Measurement.** Joint positions with encoder noise and the applied
   torques with current-sensor noise, sampled at the plant rate.
4. **Estimation.** Filtered derivatives, weighted least squares of the base
   parameters with their covariance, then physically consistent full
   parameters (:func:`armtrack.robot.identification.physical_fit`, the
   prior as a weak CAD prior).
5. **Validation.** A second exciting trajectory (another seed) run the same
   way: the torque predicted by the identified model from the measured
   motion against the measured torque, beside the prior model's prediction.

Writes ``DIR/identified.toml`` (zoo format: ``armtrack run`` loads it like
any model), ``DIR/results.json`` and ``DIR/report.html`` with figures.

Scenario file (every key optional except ``identify.robot``)::

    [identify]
    robot = "puma560"         # zoo model: geometry and the prior inertias
    name = "puma560_identified"
    seed = 1
    [truth]
    mass_scale = 1.15         # scalar or one per link: mass, first and second moments
    payload_kg = 1.0          # at the tool point
    friction_scale = 1.5      # viscous and Coulomb
    [excitation]
    harmonics = 5
    period_s = 10.0
    periods = 2               # duration = periods * period
    vlim_rad_s = 1.5          # velocity and acceleration bounds of the excitation
    alim_rad_s2 = 6.0         #   (the robot's own limits where tighter)
    [measurement]
    sigma_q_rad = 2e-5        # encoder noise
    sigma_tau_Nm = 0.2        # scalar or one per joint
    [estimation]
    derivatives = "butter"    # butter | savgol | fourier
    cutoff_hz = 5.0
    weighting = "joint"       # ols | joint
    trim_s = 1.0              # filter start-up dropped at each end
    min_speed_rad_s = 0.1     # rows of slower joints left out (Coulomb friction reversals)
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from armtrack.errors import InputError

__all__ = ["IdentifySpec", "load_identify_spec", "run_identification"]

DT = 1e-3

_SCHEMA = {
    "identify": {"robot": str, "name": str, "seed": int},
    "truth": {"mass_scale": "vec", "payload_kg": float, "friction_scale": float},
    "excitation": {"harmonics": int, "period_s": float, "periods": int, "vlim_rad_s": float,
                   "alim_rad_s2": float},
    "measurement": {"sigma_q_rad": float, "sigma_tau_Nm": "vec"},
    "estimation": {"derivatives": str, "cutoff_hz": float, "weighting": str, "trim_s": float,
                   "min_speed_rad_s": float},
}


@dataclasses.dataclass(frozen=True)
class IdentifySpec:
    """A validated identification scenario (see the module docstring for the fields)."""

    robot: str
    name: str = ""
    seed: int = 1
    mass_scale: tuple = (1.15,)
    payload_kg: float = 1.0
    friction_scale: float = 1.5
    harmonics: int = 5
    period_s: float = 10.0
    periods: int = 2
    vlim_rad_s: float = 1.5
    alim_rad_s2: float = 6.0
    sigma_q_rad: float = 2e-5
    sigma_tau_Nm: tuple = (0.2,)
    derivatives: str = "butter"
    cutoff_hz: float = 5.0
    weighting: str = "joint"
    trim_s: float = 1.0
    min_speed_rad_s: float = 0.1


def _field(v, kind, path, file):
    if kind == "vec":
        vals = v if isinstance(v, list) else [v]
        if not vals or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in vals):
            raise InputError("expected a number or a list of numbers", path=path, file=file)
        vals = tuple(float(x) for x in vals)
        if not all(np.isfinite(x) and 0 <= abs(x) < 1e9 for x in vals):
            raise InputError("expected finite numbers", path=path, file=file)
        return vals
    if kind is float:
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v) or abs(v) > 1e9:
            raise InputError("expected a finite number", path=path, file=file)
        return float(v)
    if kind is int:
        if not isinstance(v, int) or isinstance(v, bool) or abs(v) > 10**6:
            raise InputError("expected an integer", path=path, file=file)
        return int(v)
    if not isinstance(v, str):
        raise InputError("expected a string", path=path, file=file)
    return v


def load_identify_spec(path) -> IdentifySpec:
    """Read and validate an identification scenario; errors name the file and the TOML path."""
    from armtrack.fileio import read_toml
    file = str(path)
    data = read_toml(path)
    unknown = sorted(set(data) - set(_SCHEMA))
    if unknown:
        raise InputError(f"unknown section {unknown[0]!r}; valid sections: {', '.join(_SCHEMA)}",
                         path=unknown[0], file=file)
    kw = {}
    for sec, fields in _SCHEMA.items():
        tab = data.get(sec, {})
        if not isinstance(tab, dict):
            raise InputError("expected a table", path=sec, file=file)
        for k, v in tab.items():
            if k not in fields:
                raise InputError(f"unknown key {k!r}; valid keys: {', '.join(fields)}", path=f"{sec}.{k}", file=file)
            kw[k] = _field(v, fields[k], f"{sec}.{k}", file)
    if "robot" not in kw:
        raise InputError("required: the zoo model to identify", path="identify.robot", file=file)
    spec = IdentifySpec(**kw)
    checks = [("excitation.harmonics", 1 <= spec.harmonics <= 20, "an integer in 1..20"),
              ("excitation.period_s", 0.5 <= spec.period_s <= 600, "a period in [0.5, 600] s"),
              ("excitation.periods", 1 <= spec.periods <= 20, "an integer in 1..20"),
              ("excitation.vlim_rad_s", spec.vlim_rad_s > 0, "> 0"),
              ("excitation.alim_rad_s2", spec.alim_rad_s2 > 0, "> 0"),
              ("truth.payload_kg", spec.payload_kg >= 0, ">= 0"),
              ("truth.friction_scale", spec.friction_scale >= 0, ">= 0"),
              ("truth.mass_scale", all(s > 0 for s in spec.mass_scale), "positive scales"),
              ("measurement.sigma_q_rad", spec.sigma_q_rad >= 0, ">= 0"),
              ("measurement.sigma_tau_Nm", all(s >= 0 for s in spec.sigma_tau_Nm), ">= 0"),
              ("estimation.derivatives", spec.derivatives in ("butter", "savgol", "fourier"),
               "'butter', 'savgol' or 'fourier'"),
              ("estimation.weighting", spec.weighting in ("ols", "joint"), "'ols' or 'joint'"),
              ("estimation.cutoff_hz", 0 < spec.cutoff_hz < 0.5 / DT, f"in (0, {0.5 / DT:g}) Hz"),
              ("estimation.min_speed_rad_s", spec.min_speed_rad_s >= 0, ">= 0"),
              ("estimation.trim_s", 0 <= spec.trim_s < 0.5 * spec.periods * spec.period_s,
               "shorter than half the duration")]
    for p, ok, what in checks:
        if not ok:
            raise InputError(f"expected {what}", path=p, file=file)
    from armtrack.robot.io import load_zoo, zoo_names
    if spec.robot not in zoo_names():
        raise InputError(f"unknown zoo model {spec.robot!r}; valid: {', '.join(zoo_names())}",
                         path="identify.robot", file=file)
    n = load_zoo(spec.robot).n
    for p, v in (("truth.mass_scale", spec.mass_scale), ("measurement.sigma_tau_Nm", spec.sigma_tau_Nm)):
        if len(v) not in (1, n):
            raise InputError(f"expected one value or {n} (one per joint), got {len(v)}", path=p, file=file)
    return spec


def _truth(robot, spec):
    """True inertials: the prior's, scaled, with the payload and scaled friction."""
    from armtrack.robot.dynamics import inertials_of
    inr = inertials_of(robot)
    s = np.broadcast_to(np.asarray(spec.mass_scale, float), (robot.n,))
    inr = inr._replace(mass=inr.mass * s, h=inr.h * s[:, None], I_o=inr.I_o * s[:, None, None],
                       viscous=inr.viscous * spec.friction_scale, coulomb=inr.coulomb * spec.friction_scale)
    return inr.with_payload(spec.payload_kg) if spec.payload_kg > 0 else inr


def _experiment(robot, truth, ex, spec, seed):
    """Closed-loop run of one exciting trajectory: (q_meas, tau_meas) (T, n) and the true motion."""
    from armtrack.control.basic import ComputedTorqueParams
    from armtrack.sim import RigidBodyPlant, joint_reference, simulate
    T = int(round(spec.periods * ex.period / DT))
    ref = joint_reference(fn=lambda t: tuple(a[:, None] for a in ex.sample(t)))
    q0, qd0, _ = ex.sample(np.array([0.0]))
    sq = spec.sigma_q_rad
    log = simulate(robot, "computed_torque", ComputedTorqueParams(Kp=400.0, Kd=40.0), ref, (T - 1) * DT,
                   q0=q0, qd0=qd0, plant=RigidBodyPlant(robot, inertials=truth, saturate=False), dt=DT,
                   log_every=1, log_tool=False, seed=seed, sensor_noise=(sq, np.sqrt(2) * sq / DT))
    g = np.random.default_rng([seed, 1])
    st = np.broadcast_to(np.asarray(spec.sigma_tau_Nm, float), (robot.n,))
    q, tau = log.q[:, 0], log.tau[:, 0]
    return q + sq * g.standard_normal(q.shape), tau + st * g.standard_normal(tau.shape), log


def _identified_robot(robot, pi, name):
    """The model with the links' inertial and friction parameters replaced by ``pi``."""
    links = []
    P = np.asarray(pi).reshape(robot.n, 13)
    for ln, p in zip(robot.links, P):
        m = float(p[0])
        c = p[1:4] / m
        xx, xy, xz, yy, yz, zz = p[4:10]
        Io = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        Ic = Io - m * (c @ c * np.eye(3) - np.outer(c, c))
        links.append(dataclasses.replace(ln, mass=m, com=c, inertia=0.5 * (Ic + Ic.T),
                                         motor_inertia=float(p[10]), viscous=float(p[11]), coulomb=float(p[12])))
    src = (f"Identified by armtrack identify from the zoo model {robot.name!r} (geometry and prior); "
           f"inertial and friction parameters: physically consistent least-squares fit.")
    return dataclasses.replace(robot, name=name, links=links, source=src, notes="")


def run_identification(spec: IdentifySpec, out_dir, progress=None) -> dict:
    """Run the experiment; write identified.toml, results.json, report.html; return the results."""
    from armtrack.fileio import atomic_write_text
    from armtrack.robot import identification as ID
    from armtrack.robot import regressor as RG
    from armtrack.robot.io import load_model, load_zoo, save_model
    prog = progress or (lambda *a, **k: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    robot = load_zoo(spec.robot)
    n = robot.n
    truth = _truth(robot, spec)
    prog(0.05, 1, "base parameters")
    bp = ID.base_parameters(robot, np.random.default_rng(spec.seed))
    prog(0.1, 1, "exciting trajectories")
    kw = dict(n_harmonics=spec.harmonics, period=spec.period_s, maxiter=60,
              vlim=np.minimum(robot.vlim, spec.vlim_rad_s), alim=np.minimum(robot.alim, spec.alim_rad_s2))
    ex = ID.exciting_trajectory(robot, bp, np.random.default_rng([spec.seed, 2]), **kw)
    ex_val = ID.exciting_trajectory(robot, bp, np.random.default_rng([spec.seed, 3]), **kw)
    prog(0.4, 1, "closed-loop experiment")
    qm, taum, _ = _experiment(robot, truth, ex, spec, spec.seed)
    trim = int(round(spec.trim_s / DT))
    est = ID.identify(robot, bp, qm, taum, DT, method=spec.derivatives, cutoff=spec.cutoff_hz, trim=trim,
                      weighting=spec.weighting, filter_torque=True, min_speed=spec.min_speed_rad_s)
    prog(0.6, 1, "physically consistent fit")
    prior_pi = RG.pi_of(robot)
    fit = ID.physical_fit(bp, est, prior_pi)
    name = spec.name or f"{robot.name}_identified"
    ident = _identified_robot(robot, fit.pi, name)
    save_model(ident, out / "identified.toml")
    reloaded = load_model(out / "identified.toml")           # it loads like any model
    prog(0.75, 1, "validation on a held-out trajectory")
    qv, tauv, _ = _experiment(robot, truth, ex_val, spec, spec.seed + 1)
    qf, qdf, qddf = ID.joint_derivatives(qv, DT, method=spec.derivatives, cutoff=spec.cutoff_hz)
    tauv = ID.joint_derivatives(tauv, DT, method=spec.derivatives, cutoff=spec.cutoff_hz)[0]
    sl = slice(trim, len(qv) - trim)
    from armtrack.robot import dynamics as D
    pred = {"identified": D.rnea(reloaded, qf[sl], qdf[sl], qddf[sl], friction=True),
            "prior (CAD) model": D.rnea(robot, qf[sl], qdf[sl], qddf[sl], friction=True),
            "least squares (base)": ID.predict_torque(robot, bp, est.pi_base, qf[sl], qdf[sl], qddf[sl])}
    meas = tauv[sl]
    # Scored on the rows the fit uses: joints moving at least min_speed (at a reversal the
    # simulated arm's Coulomb friction chatters, which no model of sign(qd) predicts).
    use = np.abs(qdf[sl]) >= spec.min_speed_rad_s
    rmse = {k: np.sqrt(np.sum(((v - meas) ** 2) * use, axis=0) / np.maximum(use.sum(0), 1)).tolist()
            for k, v in pred.items()}
    rmse_all = {k: np.sqrt(np.mean((v - meas) ** 2, axis=0)).tolist() for k, v in pred.items()}
    pb_true = bp.project(RG.pi_of(robot, truth))
    err = est.pi_base - pb_true
    st = np.broadcast_to(np.asarray(spec.sigma_tau_Nm, float), (n,))
    results = {
        "spec": dataclasses.asdict(spec),
        "robot": robot.name, "identified_model": "identified.toml", "n_base": bp.n_base,
        "base_names": list(bp.names),
        "condition_number": {"excitation_optimised": float(ex.cond), "initial": float(ex.cond_initial),
                             "stacked_weighted": float(est.cond)},
        "excitation": {"harmonics": spec.harmonics, "period_s": spec.period_s, "success": bool(ex.success)},
        "base_parameters": {"estimate": est.pi_base.tolist(), "std": est.std.tolist(), "truth": pb_true.tolist(),
                            "error": err.tolist(), "z": (err / est.std).tolist(),
                            "chi2": float(err @ np.linalg.solve(est.cov, err)), "dof": bp.n_base},
        "physical_fit": {"success": fit.success, "mahalanobis": fit.mahalanobis, "min_pseudo_eig": fit.min_eig.tolist(),
                         "message": fit.message},
        "residual_sigma_Nm": est.joint_sigma.tolist(), "noise_sigma_tau_Nm": st.tolist(),
        "heldout_torque_rmse_Nm": rmse, "heldout_torque_rmse_all_samples_Nm": rmse_all,
        "masses_kg": {"prior": [ln.mass for ln in robot.links], "truth": np.asarray(truth.mass).tolist(),
                      "identified": [ln.mass for ln in ident.links]},
        "wall_s": time.perf_counter() - t_start,
    }
    atomic_write_text(out / "results.json", json.dumps(results, indent=1, default=float, allow_nan=True))
    prog(0.9, 1, "report")
    _report(out, results, np.arange(sl.start, sl.stop) * DT, meas, pred, bp, n)
    prog(1.0, 1, "done")
    return results


def _report(out, res, t, meas, pred, bp, n):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from armtrack.report.html import Report
    rep = Report(out, f"Dynamic identification of {res['robot']} (simulated experiment)")
    s = res["spec"]
    rep.paragraph(f"True arm: the zoo model with masses and inertias x {s['mass_scale']}, a {s['payload_kg']} kg "
                  f"payload and friction x {s['friction_scale']}; encoder noise {s['sigma_q_rad']:g} rad, torque "
                  f"noise {s['sigma_tau_Nm']} N m; {s['periods']} periods of a {s['harmonics']}-harmonic "
                  f"Fourier excitation of {s['period_s']:g} s tracked in closed loop at 1 kHz.")
    c = res["condition_number"]
    rep.table(["quantity", "value"], [
        ["base parameters", res["n_base"]],
        ["condition number of the stacked base regressor (optimised / initial)",
         f"{c['excitation_optimised']:.1f} / {c['initial']:.1f}"],
        ["chi^2 of the base-parameter error (dof)", f"{res['base_parameters']['chi2']:.1f} ({res['n_base']})"],
        ["physically consistent fit: Mahalanobis distance to the estimate", f"{res['physical_fit']['mahalanobis']:.2f}"],
        ["identified model", res["identified_model"]]], caption="Summary")
    rep.heading("Torque prediction on a held-out trajectory")
    rows = [[k] + [f"{x:.3f}" for x in v] for k, v in res["heldout_torque_rmse_Nm"].items()]
    rows.append(["measurement noise"] + [f"{x:.3f}" for x in res["noise_sigma_tau_Nm"]])
    rep.table(["model"] + [f"J{j + 1} RMSE (N m)" for j in range(n)], rows,
              caption=f"Predicted from the measured (filtered) motion against the measured (filtered) torque, "
                      f"samples of joints moving at >= {s['min_speed_rad_s']:g} rad/s (as in the fit); with "
                      f"every sample: {', '.join(f'{k} {max(v):.2f}' for k, v in res['heldout_torque_rmse_all_samples_Nm'].items())} N m "
                      f"(worst joint): the simulated arm's Coulomb friction chatters at velocity reversals")
    fig, axs = plt.subplots(n, 1, figsize=(8, 1.6 * n + 1), sharex=True)
    axs = np.atleast_1d(axs)
    for j in range(n):
        axs[j].plot(t, meas[:, j], color="0.6", lw=1, label="measured")
        for k, v in pred.items():
            if k != "least squares (base)":
                axs[j].plot(t, v[:, j], lw=1.2, label=k)
        axs[j].set_ylabel(f"tau{j + 1} (N m)")
        axs[j].grid(alpha=0.3)
    axs[0].legend(fontsize=7, ncol=3)
    axs[-1].set_xlabel("t (s)")
    rep.figure(fig, "heldout_torque", "Held-out trajectory: measured torque, identified model, prior model.")
    rep.heading("Base parameters")
    b = res["base_parameters"]
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.bar(np.arange(res["n_base"]), np.abs(b["z"]))
    ax.axhline(2, color="r", ls="--", lw=1)
    ax.set_xlabel("base parameter")
    ax.set_ylabel("|error| / std")
    ax.set_title("Estimation error in units of the reported standard deviation")
    rep.figure(fig, "base_errors", "Each base parameter's error over its standard deviation (2 sigma dashed).")
    rep.table(["base parameter", "truth", "estimate", "std", "z"],
              [[nm, f"{tr:.5g}", f"{e:.5g}", f"{sd:.2g}", f"{z:.2f}"]
               for nm, tr, e, sd, z in zip(res["base_names"], b["truth"], b["estimate"], b["std"], b["z"])])
    rep.json_block(res)
    rep.write()
