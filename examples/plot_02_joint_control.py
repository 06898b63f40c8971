"""
PD against computed torque on a 2-link arm, with a payload the controller is not told about
============================================================================================

:func:`~armtrack.sim.simulator.simulate` closes the loop: a reference, a
controller family from the registry, the rigid-body plant (RK4, 1 kHz) and a
:class:`~armtrack.sim.runlog.RunLog` with every logged signal.  Both
computed-torque runs below are one call with two episodes: the gains are
per-episode arrays ``(B, n)``.

A 0.5 kg payload appears at the tool at t = 1 s (a
:class:`~armtrack.sim.disturbances.PayloadStep`); the controllers keep their
nominal model.  Before it, computed torque cancels the arm's own dynamics and
tracks a hundred times better than PD with gravity compensation.  After it,
the roles turn: the stiffness of computed torque's outer loop is
``M(q) Kp``, and with link inertias below 1 kg m^2 that is *softer* than PD's
``Kp`` against the unmodelled load.
"""

import matplotlib.pyplot as plt
import numpy as np

import armtrack as at

robot = at.load("planar2")          # two 1 m links of 1 kg, gravity along -y (zoo model)

# %%
# The reference: a smooth joint trajectory
# ----------------------------------------
# ``joint_reference(fn=...)`` takes a function vectorised over the times
# ``ts`` (K,) returning ``(q, qd, qdd)``, each (K, n) (or (K, B, n) for one
# trajectory per episode).
w = 2 * np.pi / 4.0                                  # 0.25 Hz
amp = np.array([0.6, 0.8])                           # rad
q_mid = np.array([-0.4, 1.2])


def path(ts):
    s, c = np.sin(w * ts)[:, None], np.cos(w * ts)[:, None]
    return q_mid + amp * s, amp * w * c, -amp * w**2 * s


ref = at.joint_reference(fn=path)
print("reference at t = 0.25 s:", ref(0.25).q_d.round(3))

# %%
# Two controllers; two gain sets in one batch
# -------------------------------------------
# The same reference, plant, seed and disturbance for both families.
# Computed torque runs two gain sets at once: gains may be scalars, (n,) or
# (B, n) arrays, and ``B = 2`` episodes share one set of arrays.
# ``fast=False`` runs the NumPy loop (nothing to compile), which for 3 s of
# simulated time at 1 kHz takes about a second.
payload = [at.PayloadStep(t=1.0, mass=0.5)]
qd0 = amp * w                                        # start on the reference: no initial transient
common = dict(reference=ref, duration=3.0, disturbances=payload, seed=0, fast=False)

pd = at.get_controller("pd")
ct = at.get_controller("computed_torque")
log_pd = at.simulate(robot, pd, pd.Params(Kp=400.0, Kd=40.0), q0=q_mid, qd0=qd0, **common)
Kp = np.array([[100.0, 100.0], [400.0, 400.0]])          # (B, n): episode b gets row b
log_ct = at.simulate(robot, ct, ct.Params(Kp=Kp, Kd=2 * np.sqrt(Kp)), q0=np.tile(q_mid, (2, 1)),
                     qd0=np.tile(qd0, (2, 1)), **common)

print(log_ct.t.shape, log_ct.q.shape, log_ct.tau.shape)       # (T,), (T, B, n), (T, B, n)
print("controller:", log_ct.meta["controller"], "| fused loop used:", log_ct.meta["fast"])

# %%
# What the run log holds
# ----------------------
# ``log.error`` is ``q_d - q`` (T, B, n) in rad, ``log.tau`` the applied
# torques (N m, after saturation), ``log.extra["payload"]`` the payload mass
# the plant carried at each sample.
runs = (("PD + gravity, Kp = 400", log_pd, 0, "tab:orange"), ("computed torque, Kp = 100", log_ct, 0, "tab:green"),
        ("computed torque, Kp = 400", log_ct, 1, "tab:blue"))
for name, log, b, _ in runs:
    e = np.abs(log.error[:, b, :]).max(axis=1)              # (T,) worst joint, rad
    before, after = e[log.t < 1.0].max(), e[log.t > 2.0].max()
    print(f"{name:26s} max |e| before the payload {before * 1e3:6.2f} mrad, after 2 s {after * 1e3:6.2f} mrad")

fig, axs = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
for name, log, b, c in runs:
    for j, ls in ((0, "-"), (1, "--")):
        axs[0].plot(log.t, log.error[:, b, j] * 1e3, ls, color=c, lw=1.1, label=f"{name}, joint {j + 1}")
        axs[1].plot(log.t, log.tau[:, b, j], ls, color=c, lw=1.1)
for ax in axs:
    ax.axvline(1.0, color="k", lw=0.8, alpha=0.5)
    ax.grid(alpha=0.3)
axs[0].set_ylabel("q_d - q (mrad)")
axs[0].set_yscale("symlog", linthresh=1.0)
axs[1].set_ylabel("torque (N m)")
axs[1].set_xlabel("t (s); payload of 0.5 kg from t = 1 s")
axs[0].legend(fontsize=6, ncol=2)
fig.tight_layout()

# %%
# Why computed torque suffers more from the payload
# -------------------------------------------------
# The unknown tip mass adds a gravity torque ``J^T [0, -m g, 0]`` that the
# controllers' models lack.  Computed torque answers an error ``e`` with
# ``M(q) Kp e``, so its quasi-static error is about ``(M Kp)^-1 tau_payload``,
# PD's about ``Kp^-1 tau_payload``.  The reference keeps moving, so the
# simulated error is of that order, not equal to it.
q_end = log_ct.q[-1, 1]
J = at.jacobian(robot, q_end)[:3]                                    # (3, 2) linear rows, world axes
tau_payload = J.T @ np.array([0.0, -9.81 * 0.5, 0.0])                # N m
M = at.mass_matrix(robot, q_end)                                     # (2, 2) kg m^2
print("M(q) =", M.round(3))
print("computed torque, quasi-static error (mrad):", (-np.linalg.solve(M * 400.0, tau_payload) * 1e3).round(1))
print("PD, quasi-static error (mrad):             ", (-tau_payload / 400.0 * 1e3).round(1))
print("computed torque, simulated at the end (mrad):", (log_ct.error[-1, 1] * 1e3).round(1))
