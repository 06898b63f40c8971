"""Dynamic identification benchmark: regressor speed, base-parameter counts, and a
simulated identification experiment, all in one run.

    python benchmarks/identification.py [--n 10000] [--repeats 5] [--sections regressor,base,experiment]

Sections:

``regressor``
    The joint-torque regressor ``Y (N, 6, 78)`` of the zoo ``ur5`` at N random
    states: armtrack's Numba kernel (serial and ``prange`` drivers) and NumPy
    reference, against ``pinocchio.computeJointTorqueRegressor`` in a Python
    loop (on a subset, reported per state).  All built from the same model.
``base``
    Base-parameter counts of every physical zoo arm (all 13 n columns; without
    friction; rigid-body columns only) and the rank gap of the QR diagonal.
``experiment``
    ``puma560`` with viscous/Coulomb friction added: an exciting trajectory
    optimised (time, condition number before/after), torques simulated along
    two periods at 500 Hz with torque noise (0.5 .. 0.1 N m) and encoder noise
    (2e-5 rad), a Butterworth + central-difference pipeline, weighted least
    squares; the normalised errors and the held-out RMSE on a second
    trajectory.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from armtrack.robot import dynamics as D
from armtrack.robot import identification as ID
from armtrack.robot import regressor as RG
from armtrack.robot.io import load_zoo, zoo_names

from _common import median_time, table


def section_regressor(args):
    import pinocchio as pin

    from armtrack.peers import to_pinocchio

    robot = load_zoo("ur5")
    rng = np.random.default_rng(0)
    N = args.n
    q = robot.random_q(rng, N)
    qd, qdd = rng.normal(size=(2, N, robot.n))
    RG.regressor(robot, q[:2], qd[:2], qdd[:2])                     # compile / load the cache
    rows = []
    for label, kw in (("armtrack numba (serial)", dict(parallel=False)),
                      ("armtrack numba (prange)", dict(parallel=True)),
                      ("armtrack numpy reference", dict(backend="numpy"))):
        t = median_time(lambda: RG.regressor(robot, q, qd, qdd, **kw), args.repeats)
        rows.append((label, N, 1e6 * t / N))
    model = to_pinocchio(robot)[0]
    data = model.createData()
    M = min(N, 2000)

    def pin_loop():
        for k in range(M):
            pin.computeJointTorqueRegressor(model, data, q[k], qd[k], qdd[k])
    rows.append(("pinocchio computeJointTorqueRegressor (loop)", M, 1e6 * median_time(pin_loop, args.repeats) / M))
    ref = rows[0][2]
    table(f"Regressor, ur5, us per state (median of {args.repeats})", ("method", "states", "us/state", "x armtrack"),
          [(m, s, f"{us:.3f}", f"{us / ref:.2f}") for m, s, us in rows])


def section_base(args):
    rows = []
    for name in zoo_names():
        robot = load_zoo(name)
        if robot.closed_form is not None:
            continue
        t0 = time.perf_counter()
        bp = ID.base_parameters(robot, np.random.default_rng(0))
        t = time.perf_counter() - t0
        b0 = ID.base_parameters(robot, np.random.default_rng(0), friction=False)
        rng = np.random.default_rng(1)
        q = robot.random_q(rng, 300)
        qd, qdd = rng.normal(size=(2, 300, robot.n))
        W = RG.regressor(robot, q, qd, qdd).reshape(-1, 13 * robot.n)
        br = ID.base_parameters_from(W[:, RG.inertial_columns(robot.n)])
        gap = f"{bp.r_diag[bp.n_base - 1]:.2g} / {bp.r_diag[bp.n_base]:.2g}"
        rows.append((name, 13 * robot.n, bp.n_base, b0.n_base, br.n_base, gap, f"{1e3 * t:.0f}"))
    table("Base parameters (QR with column pivoting, rtol 1e-8 on unit columns)",
          ("arm", "standard", "base", "base, no friction", "rigid-body only", "|R_bb| kept / dropped", "ms"), rows)


def section_experiment(args):
    rng = np.random.default_rng(3)
    robot = load_zoo("puma560")
    robot = robot.replace(links=tuple(ln.replace(viscous=float(rng.uniform(0.5, 2.0)),
                                                 coulomb=float(rng.uniform(0.5, 2.0))) for ln in robot.links))
    bp = ID.base_parameters(robot, np.random.default_rng(0))
    kw = dict(n_harmonics=5, period=10.0, vlim=2.0, alim=8.0, maxiter=100)
    t0 = time.perf_counter()
    ex1 = ID.exciting_trajectory(robot, bp, np.random.default_rng(1), **kw)
    t_opt = time.perf_counter() - t0
    ex2 = ID.exciting_trajectory(robot, bp, np.random.default_rng(2), **kw)
    dt, sig_q = 0.002, 2e-5
    sig_tau = np.linspace(0.5, 0.1, robot.n)
    t = np.arange(int(round(2 * ex1.period / dt))) * dt

    def measure(ex, seed):
        q, qd, qdd = ex.sample(t)
        tau = D.rnea(robot, q, qd, qdd, friction=True)
        g = np.random.default_rng(seed)
        return q + sig_q * g.standard_normal(q.shape), tau + sig_tau * g.standard_normal(tau.shape), tau

    qm, taum, _ = measure(ex1, 10)
    pi_b = bp.project(RG.pi_of(robot))
    rows = []
    for wt in ("ols", "joint"):
        t0 = time.perf_counter()
        est = ID.identify(robot, bp, qm, taum, dt, method="butter", cutoff=5.0, trim=300, weighting=wt)
        t_est = time.perf_counter() - t0
        e = est.pi_base - pi_b
        z = e / est.std
        chi2 = float(e @ np.linalg.solve(est.cov, e))
        qm2, taum2, _ = measure(ex2, 11)
        qf, qdf, qddf = ID.joint_derivatives(qm2, dt, method="butter", cutoff=5.0)
        sl = slice(300, -300)
        pred = ID.predict_torque(robot, bp, est.pi_base, qf[sl], qdf[sl], qddf[sl])
        rmse = np.sqrt(np.mean((pred - taum2[sl]) ** 2, axis=0)) / sig_tau
        rows.append((wt, f"{np.mean(np.abs(z) < 4):.2f}", f"{np.abs(z).max():.2f}",
                     f"{chi2 / bp.n_base:.2f}", " ".join(f"{r:.3f}" for r in rmse), f"{1e3 * t_est:.0f}"))
    print(f"\npuma560: {bp.n_base} base parameters; exciting trajectory (L = 5, 10 s): cond "
          f"{ex1.cond_initial:.0f} -> {ex1.cond:.1f} in {t_opt:.1f} s ({ex1.message}); "
          f"{t.size} samples at {1 / dt:.0f} Hz")
    table("Identification, puma560 (Butterworth 5 Hz + central differences)",
          ("weighting", "frac |z| < 4", "max |z|", "chi2 / b", "held-out RMSE / noise per joint", "ms"), rows)


SECTIONS = {"regressor": section_regressor, "base": section_base, "experiment": section_experiment}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sections", default=",".join(SECTIONS))
    args = ap.parse_args()
    for s in args.sections.split(","):
        SECTIONS[s.strip()](args)


if __name__ == "__main__":
    main()
