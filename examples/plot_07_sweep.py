"""
A sweep: gains against torque noise, Monte Carlo over seeds
============================================================

A sweep file names a base scenario, the TOML paths to vary and the seeds;
every combination is one run, stored in an SQLite registry as it finishes
(so a killed sweep resumes where it stopped) and tabulated in
``results.csv``.  Runs that differ only in gains, payloads, noise levels or
seed are simulated together as the episodes of one batched simulation.

The question here: how does the tracking error of computed torque on a
2-link arm with a 10 % model error depend on the outer-loop stiffness, when
the joints also receive white torque noise?  Stiffer gains reject the model
error, but do they also pass more of the noise into the motion?
"""

import csv
import tempfile
import textwrap
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import armtrack as at

work = Path(tempfile.mkdtemp())

# %%
# The base scenario and the sweep file
# ------------------------------------
# Units: s, rad, N m.  ``controller.model_scale = 0.9``: the controller's
# masses are 90 % of the true ones.  ``torque_noise``: white Gaussian torque
# on every joint, std in N m, drawn from each episode's own noise stream.
(work / "cosine_ct.toml").write_text(textwrap.dedent("""
    name = "planar2 joint cosine, computed torque, 10 % model error"
    duration = 2.0
    dt = 0.001

    [robot]
    model = "planar2"

    [reference]
    type = "cosine"
    space = "joint"
    params = { offset = [-0.5, 1.0], amplitude = 0.5, omega = 3.0 }

    [controller]
    type = "computed_torque"
    params = { Kp = 100.0, Kd = 40.0 }
    model_scale = 0.9

    [[disturbances]]
    type = "torque_noise"
    std = 0.0

    [metrics]
    threshold = 0.002
    window = [0.5, 2.0]
"""))
(work / "sweep.toml").write_text(textwrap.dedent("""
    scenario = "cosine_ct.toml"
    seeds = 4
    mode = "grid"

    [grid]
    "controller.params.Kp" = [25.0, 100.0, 400.0, 1600.0]
    "disturbances[0].std" = [0.0, 0.5, 2.0]
"""))
spec = at.load_sweep(work / "sweep.toml")
runs = at.expand_sweep(spec)                      # 4 gains x 3 noise levels x 4 seeds
print(len(runs), "runs; the first:", runs[0].overrides, "seed", runs[0].seed)

# %%
# ``Kd`` stays at 40 1/s, so the damping ratio ``Kd / (2 sqrt(Kp))`` goes from
# 4 to 0.5 across the grid.  (A path may also hold a whole table, e.g.
# ``"controller.params" = [{ Kp = 25.0, Kd = 10.0 }, ...]`` to move pairs
# together; such runs are then simulated one by one instead of batched.)

# %%
# Run it
# ------
# ``workers=1`` runs in this process; ``workers=N`` starts N local worker
# processes and ``scheduler="tcp://HOST:8786"`` uses a Dask cluster (see the
# how-to guide).  The rows come back from the registry.
rows = at.run_sweep(spec, work / "out", workers=1)
print(rows[0]["status"], sorted(rows[0]["metrics"]))
print((work / "out" / "results.csv").read_text().splitlines()[0])

# %%
# The answer
# ----------
table = {}
for r in rows:
    kp = r["overrides"]["controller.params.Kp"]
    std = r["overrides"]["disturbances[0].std"]
    table.setdefault((std, kp), []).append(r["metrics"]["rms_error_window"])

fig, ax = plt.subplots(figsize=(6.5, 3.8))
for std in sorted({s for s, _ in table}):
    kps = sorted(k for s, k in table if s == std)
    m = np.array([np.mean(table[std, k]) for k in kps]) * 1e3
    sd = np.array([np.std(table[std, k]) for k in kps]) * 1e3
    ax.errorbar(kps, m, yerr=sd, marker="o", capsize=3, label=f"torque noise {std:g} N m")
ax.set_xscale("log")
ax.set_yscale("log")
ax.set_xlabel("Kp (1/s$^2$), Kd = 40 1/s")
ax.set_ylabel("RMS joint error, 0.5-2 s (mrad)")
ax.set_title("mean ± std over 4 seeds")
ax.grid(alpha=0.3, which="both")
ax.legend(fontsize=8)
fig.tight_layout()

# %%
# With an exact model and no noise the error would be zero at any gain.  The
# 10 % model error leaves a residual that falls roughly as ``1 / Kp``; the
# torque noise is white and the arm's inertia filters most of it, so here
# stiffer gains keep paying off.  Noise that enters through the *measurement*
# behaves differently, since ``Kd`` amplifies it: try
# ``simulate(..., sensor_noise=(sigma_q, sigma_qd))``.
with open(work / "out" / "results.csv") as f:
    print(sum(1 for _ in csv.reader(f)) - 1, "rows in results.csv")
