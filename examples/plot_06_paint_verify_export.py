"""
Verifying and exporting a painting path
=======================================

Seed 003 sprays the inner wall of a water pipe with the 3-DOF ``elbow3`` arm
along the helix ``R(t) = (0.5 sin t, 0.5 cos t, 0.5 + 0.05 t)``, t in
[0, 10] s, and reports the path as verified in its offline VR cell.  Here
the same path is checked offline, sample by sample: reachability and inverse
kinematics within the joint limits, joint steps, velocities and torques,
singularities, collisions with the pipe and the floor (capsules against
meshes, with coal), and the paint film the spray cone deposits on the wall.

A path that fails any check is not exported: ``armtrack export`` refuses it
(exit status 1) unless ``--force`` is given.
"""

import dataclasses
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from click.testing import CliRunner

import armtrack as at
from armtrack.cli import cli
from armtrack.verify.checks import events

# The checkout's scenarios/ folder (the gallery runs this script from examples/).
root = next(p for p in (Path.cwd(), *Path.cwd().parents) if (p / "scenarios").is_dir())
helix_csv = root / "scenarios" / "seed003_helix.csv"      # t, x, y, z (s, m): tool positions
cell_toml = root / "scenarios" / "seed003_cell.toml"      # pipe, floor, link radii, thresholds, paint

# %%
# The path against the paper's robot
# ----------------------------------
# ``read_trajectory`` solves the closed-form IK of every sample on one
# branch (here 1: elbow up), unwrapping J1 so that the path is continuous.
robot = at.load("elbow3")
cell = at.load_cell(cell_toml, n_joints=robot.n)
traj = at.read_trajectory(helix_csv, robot, branch=1)      # JointTrajectory: t (T,), q (T, n) rad
v = at.verify_trajectory(robot, traj, cell)
print("feasible:", v.feasible)
print({k: n for k, n in v.counts().items() if n})
for e in events(v):
    print(f"{e['check']:12s} samples {e['start']}..{e['end']}: {e['worst']['text']}")

# %%
# Every sample is out: J3 must bend 103-124 degrees where Table 3 allows 75,
# and J1 winds past -360 degrees.  What limits would the path need?  Give the
# model wider limits (a different arm, as far as the check is concerned) and
# verify again.
deg = np.pi / 180
wide = [(-540, 540), (-80, 80), (-130, 130)]
arm = robot.replace(name="elbow3_wide",
                    links=tuple(dataclasses.replace(ln, qlim=np.array(lim) * deg) for ln, lim in zip(robot.links, wide)))
traj2 = at.read_trajectory(helix_csv, arm, branch=1)
v2 = at.verify_trajectory(arm, traj2, cell)
print("feasible with wider limits:", v2.feasible)
paint = v2.paint
print(f"paint: {paint.coverage:.1%} of the wall above the coverage threshold, "
      f"mean film {paint.mean_covered * 1e6:.1f} um where covered, transfer efficiency {paint.transfer_efficiency:.0%}")

fig, axs = plt.subplots(1, 2, figsize=(10, 3.8), gridspec_kw={"width_ratios": [1.2, 1]})
lo, hi = robot.qlim
for j in range(3):
    ln, = axs[0].plot(traj2.t, traj2.q[:, j] / deg, lw=1.4, label=f"J{j + 1}")
    axs[0].axhline(lo[j] / deg, color=ln.get_color(), ls=":", lw=1)
    axs[0].axhline(hi[j] / deg, color=ln.get_color(), ls=":", lw=1)
axs[0].set_xlabel("t (s)")
axs[0].set_ylabel("joint angle (deg); dotted: Table 3 limits")
axs[0].legend(fontsize=8)
axs[0].grid(alpha=0.3)
film = paint.thickness.reshape(paint.surface.shape) * 1e6          # (around, along) um
im = axs[1].imshow(film.T, origin="lower", aspect="auto", cmap="magma",
                   extent=[0, 360, cell.workpiece.pose[2, 3] - 0.4, cell.workpiece.pose[2, 3] + 0.4])
axs[1].set_xlabel("around the pipe (deg)")
axs[1].set_ylabel("height (m)")
axs[1].set_title("film thickness on the inner wall (um)")
fig.colorbar(im, ax=axs[1])
fig.tight_layout()

# %%
# Export, and the refusal
# -----------------------
# ``armtrack verify`` writes ``verification.json`` and the verified joint
# trajectory; ``armtrack export`` turns a verified folder into a robot
# program and refuses one with violations.  The same steps from Python:
# :func:`~armtrack.verify.commands.run_verify`, then the command itself.
work = Path(tempfile.mkdtemp())
at.save_model(arm, work / "elbow3_wide.toml")
runner = CliRunner()
for model in ("elbow3", str(work / "elbow3_wide.toml")):
    out = work / Path(model).stem
    _, doc, _ = at.run_verify(helix_csv, model, cell_toml, out, branch=1)
    r = runner.invoke(cli, ["export", str(out), "-f", "rapid", "-o", str(out / "paint.mod")],
                      prog_name="armtrack")
    print(f"{Path(model).stem:12s} feasible={doc['feasible']!s:5s} export exit status {r.exit_code}: "
          f"{(r.stderr or r.stdout).strip().splitlines()[-1]}")
print("\n".join((work / "elbow3_wide" / "paint.mod").read_text().splitlines()[:14]))

# %%
# The exporters are plain functions of ``(robot, t (T,), q (T, n))``, in each
# language's own units: URScript radians (6-axis arms only), RAPID and KRL
# degrees (missing axes filled with 0), CSV radians.
print(at.to_csv(arm, traj2.t[:3], traj2.q[:3]))
