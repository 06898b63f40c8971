"""
Your own arm from a DH table: kinematics checked against finite differences
============================================================================

A robot is an immutable chain of :class:`~armtrack.robot.model.Link` rows.
Here we type in a 3-DOF arm from its standard DH table, compute the tool pose
and the geometric Jacobian for a whole batch of configurations at once, and
check the Jacobian against central finite differences of the forward
kinematics -- the first test to run on any new model.

Shapes: ``q (..., n) -> T (..., 4, 4)`` and ``J (..., 6, n)``, rows
``[v; omega]`` in world axes; metres and radians throughout.
"""

# %%
# The DH table
# ------------
# Standard DH: ``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, with the joint
# value added to ``theta`` (revolute).  Lengths in m, angles in rad.
import matplotlib.pyplot as plt
import numpy as np

import armtrack as at

deg = np.pi / 180
robot = at.Robot(
    name="my_arm",
    convention="dh",
    links=[
        at.Link(a=0.0, alpha=90 * deg, d=0.40, qlim=[-170 * deg, 170 * deg], name="shoulder_pan"),
        at.Link(a=0.45, alpha=0.0, d=0.0, qlim=[-90 * deg, 90 * deg], name="shoulder_lift"),
        at.Link(a=0.35, alpha=0.0, d=0.0, qlim=[-150 * deg, 150 * deg], name="elbow"),
    ],
)
print(robot.n, "joints;", "limits (rad):\n", robot.qlim)

# %%
# One configuration, then a batch
# -------------------------------
# Every function takes a leading batch axis: the same call works for one
# configuration ``(n,)`` and for 500 of them ``(500, n)``.
q = np.array([0.3, 0.5, -0.8])
T = at.fkine(robot, q)                      # (4, 4)
print("tool position (m):", T[:3, 3].round(4))

rng = np.random.default_rng(0)
Q = robot.random_q(rng, 500)                # (500, 3) inside the limits
T_all, J_all = at.fkine_jacobian(robot, Q, backend="numpy")
print(T_all.shape, J_all.shape)

# %%
# The Jacobian against finite differences
# ---------------------------------------
# Column k of the linear rows is the derivative of the tool position along
# joint k; central differences of ``fkine`` approximate it to O(h^2).
h = 1e-6
J_fd = np.empty((len(Q), 3, robot.n))
for k in range(robot.n):
    dq = np.zeros(robot.n)
    dq[k] = h
    J_fd[:, :, k] = (at.fkine(robot, Q + dq)[:, :3, 3] - at.fkine(robot, Q - dq)[:, :3, 3]) / (2 * h)
err = np.abs(J_all[:, :3, :] - J_fd).max()
print(f"max |J_v - finite differences| over 500 configurations: {err:.1e}")
assert err < 1e-8

# %%
# Where the arm is well conditioned
# ---------------------------------
# Translational manipulability ``sqrt(det(J_v J_v^T))`` (m^3) over the
# shoulder-lift / elbow plane: it vanishes where the arm is stretched out or
# folded (q3 = 0 or q3 = pi), the singularities a task-space controller must
# avoid.
q2, q3 = np.meshgrid(np.linspace(-90, 90, 121) * deg, np.linspace(-150, 150, 151) * deg)
grid = np.stack([np.zeros_like(q2), q2, q3], axis=-1)          # (151, 121, 3)
w = at.manipulability(robot, grid, part="trans")                 # (151, 121)

fig, ax = plt.subplots(figsize=(6, 4))
im = ax.pcolormesh(q2 / deg, q3 / deg, w, shading="auto", cmap="viridis")
ax.set_xlabel("q2 (deg)")
ax.set_ylabel("q3 (deg)")
ax.set_title("translational manipulability of my_arm (m$^3$)")
fig.colorbar(im, ax=ax)
fig.tight_layout()

# %%
# Save it as a model file
# -----------------------
# ``save_model`` writes the zoo's TOML format; ``at.load("my_arm.toml")`` (or
# ``robot.model = "my_arm.toml"`` in a scenario) reads it back.
import tempfile
from pathlib import Path

path = Path(tempfile.mkdtemp()) / "my_arm.toml"
at.save_model(robot, path)
again = at.load(str(path))
assert np.allclose(at.fkine(again, Q), T_all)
print("\n".join(path.read_text().splitlines()[:8]))
