"""
Your own controller: a family, the registry, the conformance checks, a compiled step
=====================================================================================

A controller family is a class of two pure static functions over a frozen
params dataclass and an explicit state::

    state = Family.init(params, robot, B, rng, inertials=None)
    command, state = Family.step(params, state, t, meas, ref)

``meas.q``, ``meas.qd`` and the reference fields are ``(B, n)``; the command
is ``(B, n)`` in the unit of the family's ``command_type`` (here joint
torques, N m).  This example writes a *saturated PD* law,
``tau = tau_max * tanh((Kp e + Kd de) / tau_max)``: linear PD for small
errors, a smooth bound on the effort for large ones.  It registers the family
under a name, runs the checks the conformance suite runs on every shipped
family, simulates it, and gives it a compiled step so that ``simulate`` runs
it in the fused Numba loop -- then checks that both paths agree.
"""

from dataclasses import dataclass

import matplotlib.pyplot as plt
import numba
import numpy as np

import armtrack as at
from armtrack._fused import FusedSetup        # the compiled-step contract (see the how-to guide)
from armtrack.control.base import gain_rows

# %%
# The family
# ----------
# ``gain(default)`` marks a field as a gain: a scalar, one value per joint, or
# a (B, n) array with one row per episode (so one batched simulation sweeps
# gains).  ``as_gain`` broadcasts it to (B, n) once, in ``init``.


@dataclass(frozen=True, eq=False)
class SaturatedPDParams:
    """Gains (N m / rad, N m s / rad) and the effort bound (N m) per joint."""

    Kp: object = at.gain(200.0)
    Kd: object = at.gain(30.0)
    tau_max: object = at.gain(20.0)


@dataclass(frozen=True, eq=False)
class SaturatedPDState:
    Kp: np.ndarray          # (B, n)
    Kd: np.ndarray          # (B, n)
    tau_max: np.ndarray     # (B, n)


@numba.njit
def saturated_pd_law(t, h, q, qd, r, G, Z, Pc, mdh, W, S, u):
    """One episode, one tick: the same law over scalars (signature: armtrack._fused.LAW_SIG)."""
    n = q.shape[0]
    for i in range(n):
        v = G[i] * (r[i] - q[i]) + G[n + i] * (r[n + i] - qd[i])
        m = G[2 * n + i]
        u[i] = m * np.tanh(v / m)


@at.register_controller("saturated_pd")
class SaturatedPD(at.Controller):
    """``tau = tau_max tanh((Kp (q_d - q) + Kd (qd_d - qd)) / tau_max)``, no model."""

    command_type = "torque"
    Params = SaturatedPDParams

    # The compiled step: the law above, the Params fields it implements (all of
    # them, or simulate falls back to NumPy), the reference fields it reads, in
    # the order they are packed into ``r``, and how G and Z are packed.
    FUSED_LAW = saturated_pd_law
    FUSED_FIELDS = frozenset({"Kp", "Kd", "tau_max"})
    FUSED_REFERENCE = ("q_d", "qd_d")

    @staticmethod
    def fused_setup(params, robot, B, q0, qd0, inertials=None):
        G = gain_rows(params, ("Kp", "Kd", "tau_max"), B, robot.n)        # (B, 3 n)
        return FusedSetup(G=G, Z=np.zeros((B, 0)), model=False)

    @staticmethod
    def init(params, robot, B, rng, inertials=None):
        n = robot.n
        tau_max = at.as_gain(params.tau_max, B, n, "tau_max")
        if np.any(tau_max <= 0):
            raise at.InputError("expected tau_max > 0", path="controller.params.tau_max")
        return SaturatedPDState(at.as_gain(params.Kp, B, n, "Kp"), at.as_gain(params.Kd, B, n, "Kd"), tau_max)

    @staticmethod
    def step(params, state, t, meas, ref):
        (q_d,) = ref.require("q_d")                 # a clear InputError when the reference lacks it
        qd_d = ref.qd_d if ref.qd_d is not None else np.zeros_like(meas.qd)
        v = state.Kp * (q_d - meas.q) + state.Kd * (qd_d - meas.qd)
        return state.tau_max * np.tanh(v / state.tau_max), state


print("registered:", "saturated_pd" in at.registered_controllers())

# %%
# The conformance checks
# ----------------------
# ``tests/control/test_conformance.py`` runs these on every registered
# family: command shape and finiteness, a batch equal to its episodes run
# one by one, determinism under a seed, and a clear error when the
# reference lacks a field the family needs.
robot = at.load("planar2").replace(gravity=np.array([0.0, 0.0, -9.81]))   # a horizontal arm: no gravity load
fam = at.get_controller("saturated_pd")
params = fam.Params()
B, n = 3, robot.n
rng = np.random.default_rng(0)
meas = [at.Measurement(q=0.1 * rng.standard_normal((B, n)), qd=0.1 * rng.standard_normal((B, n))) for _ in range(5)]
refs = [at.Reference(q_d=np.full((B, n), 0.3), qd_d=np.zeros((B, n))) for _ in range(5)]

st = fam.init(params, robot, B, np.random.default_rng(1))
batched = []
for k in range(5):
    cmd, st = fam.step(params, st, k * 1e-3, meas[k], refs[k])
    assert cmd.shape == (B, n) and np.all(np.isfinite(cmd))
    batched.append(cmd)
for b in range(B):                                    # batch == loop
    st1 = fam.init(params, robot, 1, np.random.default_rng(1))
    for k in range(5):
        m1 = at.Measurement(q=meas[k].q[b:b + 1], qd=meas[k].qd[b:b + 1])
        c1, st1 = fam.step(params, st1, k * 1e-3, m1, refs[k].take(slice(b, b + 1)))
        np.testing.assert_allclose(c1[0], batched[k][b], rtol=1e-12, atol=1e-12)
try:                                                  # a missing reference field is a clear error
    fam.step(params, st, 0.0, meas[0], at.Reference())
except at.InputError as e:
    print("clear error:", e)

# %%
# Simulate it, on both paths
# --------------------------
# A 1.5 rad step on both joints: plain PD with these gains would ask for
# 300 N m at t = 0; the saturated law never exceeds 20 N m.  With ``fast=True``
# simulate must use the compiled step (an InputError names what is missing
# otherwise); ``fast=False`` runs ``step`` in the NumPy loop.
ref = at.constant_reference([1.5, -1.5])
kw = dict(reference=ref, duration=2.0, q0=[0.0, 0.0], seed=0)
log_np = at.simulate(robot, "saturated_pd", params, fast=False, **kw)
log_nb = at.simulate(robot, "saturated_pd", params, fast=True, **kw)
print("fused loop used:", log_np.meta["fast"], log_nb.meta["fast"])
diff = np.abs(log_nb.q - log_np.q).max()
print(f"max |q_fused - q_numpy| = {diff:.1e} rad")
assert diff < 1e-9

fig, axs = plt.subplots(1, 2, figsize=(9, 3.5))
for j in range(n):
    axs[0].plot(log_np.t, log_np.q[:, 0, j], lw=1.5, label=f"joint {j + 1}")
    axs[1].plot(log_np.t, log_np.tau[:, 0, j], lw=1.5, label=f"joint {j + 1}")
axs[0].set_ylabel("q (rad)")
axs[1].set_ylabel("torque (N m), bounded by 20")
for ax in axs:
    ax.set_xlabel("t (s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
fig.suptitle("saturated PD on a horizontal 2-link arm")
fig.tight_layout()

# %%
# In a scenario file
# ------------------
# A registered name is valid wherever a scenario names a controller, as long
# as the module that registers it is imported before the file is read:
spec = at.parse_scenario({"duration": 1.0, "robot": {"model": "planar2"},
                          "reference": {"type": "cosine", "space": "joint",
                                        "params": {"offset": [0.2, 0.4], "amplitude": 0.3}},
                          "controller": {"type": "saturated_pd", "params": {"tau_max": 30.0}}})
print(spec.controller)
