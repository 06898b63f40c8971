"""
Your own estimator: a steady-state Kalman filter beside the registered ones
============================================================================

An estimator family is a class of pure static functions over a frozen params
dataclass and an explicit state, batch-first like everything else::

    state = Family.init(params, rng, mean, cov, batch=None)   # prior: (B, d), (B, d, d)
    state = Family.predict(params, state, rng)
    est, state = Family.update(params, state, z, rng, R=None)  # z (B, m); a NaN row = no measurement
    est, state = Family.step(params, state, z, rng, R=None)    # predict, then update
    est = Family.estimate(params, state)                       # Estimate(mean (B, d), cov (B, d, d))

Here we write a *steady-state* Kalman filter: the gain is solved once, from
the discrete algebraic Riccati equation of the motion and measurement models,
and never updated, so a step costs two small matrix products.  Its
covariance is still propagated honestly (the Joseph form with the fixed
gain), so its reported uncertainty is the true one of a fixed-gain filter.
We register it next to the shipped families, run the same checks as the
estimator conformance suite, and compare it with the full Kalman filter and a
bootstrap particle filter on a target moving in 3-D.
"""

from dataclasses import dataclass

import matplotlib.pyplot as plt
import numpy as np
import scipy.linalg

import armtrack as at
from armtrack.estimation import (ESTIMATORS, LinearMotion, PFParams, constant_velocity, position_measurement)
from armtrack.estimation.base import broadcast_prior, missing_rows

# %%
# The family
# ----------


@dataclass(frozen=True, eq=False)
class SteadyStateParams:
    """The motion model (``F``, ``Q``) and a linear measurement (``H``, ``R``)."""

    motion: LinearMotion
    measurement: object

    def __post_init__(self):
        F, Q, H, R = self.motion.F, self.motion.Q, self.measurement.H, self.measurement.R
        P = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)          # prior covariance in steady state
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)                  # (d, m)
        object.__setattr__(self, "K", K)


@dataclass(frozen=True, eq=False)
class SteadyStateState:
    mean: np.ndarray   # (B, d)
    cov: np.ndarray    # (B, d, d)
    k: int = 0         # steps taken


class SteadyStateKF:
    """Kalman filter with the steady-state gain of its models (fixed; Joseph-form covariance)."""

    name = "sskf"
    Params = SteadyStateParams

    @staticmethod
    def init(params, rng, mean, cov, batch=None):
        m, P = broadcast_prior(mean, cov, batch, params.motion.dim)   # checks shapes, names the problem
        return SteadyStateState(m, P, 0)

    @staticmethod
    def predict(params, state, rng=None):
        F, Q = params.motion.F, params.motion.Q
        return SteadyStateState(state.mean @ F.T, F @ state.cov @ F.T + Q, state.k + 1)

    @staticmethod
    def update(params, state, z, rng=None, R=None):
        H, K = params.measurement.H, params.K
        B = state.mean.shape[0]
        z, miss = missing_rows(z, B, H.shape[0])                      # (B, m), (B,); checks shape and inf
        nu = np.where(miss[:, None], 0.0, z - state.mean @ H.T)       # no correction where z is missing
        mean = state.mean + nu @ K.T
        IKH = np.eye(K.shape[0]) - K @ H
        Rb = params.measurement.R if R is None else R
        cov = IKH @ state.cov @ IKH.T + K @ Rb @ K.T
        cov = np.where(miss[:, None, None], state.cov, 0.5 * (cov + np.swapaxes(cov, 1, 2)))
        new = SteadyStateState(mean, cov, state.k)
        return at.Estimate(mean, cov), new

    @staticmethod
    def step(params, state, z, rng=None, R=None):
        return SteadyStateKF.update(params, SteadyStateKF.predict(params, state, rng), z, rng, R)

    @staticmethod
    def estimate(params, state):
        return at.Estimate(state.mean, state.cov)


# Registering makes the name known to get_estimator, Tracker and make_estimator_params.
ESTIMATORS["sskf"] = SteadyStateKF
print(sorted(ESTIMATORS))

# %%
# A target and its measurements
# -----------------------------
# A figure-8 target (m, s), measured at 30 Hz with 2 mm of noise per axis and
# 10 % of the frames lost (NaN rows).  Four episodes in one batch: the same
# path, independent noise.
dt, T, B = 1 / 30, 300, 4
target = at.make_target("figure8")
t = np.arange(1, T + 1) * dt
truth = target.sample(t)                              # Kinematics: p, v, a, each (T, 3)
rng = np.random.default_rng(0)
sigma = 0.002
zs = truth.p[:, None, :] + sigma * rng.standard_normal((T, B, 3))     # (T, B, 3)
zs[rng.random((T, B)) < 0.1] = np.nan

motion = constant_velocity(dt, 0.005)                 # white-acceleration density q = 0.005 m^2/s^3
meas = position_measurement(sigma)
m0 = np.concatenate([truth.p[0], np.zeros(3)])        # start at the first position, at rest
P0 = np.diag([1e-4] * 3 + [0.05] * 3)

# %%
# The conformance checks
# ----------------------
# What ``tests/estimation/test_estimator_conformance.py`` asks of every
# registered family: shapes, finite symmetric covariances, ``estimate`` equal
# to what ``step`` returned, bit-for-bit repeatability through the
# :class:`~armtrack.estimation.tracker.Tracker` shell, and clear errors.
params = at.make_estimator_params("sskf", motion, meas)
st = SteadyStateKF.init(params, rng, m0, P0, batch=B)
for k in range(12):
    est, st = SteadyStateKF.step(params, st, zs[k], rng)
    assert est.mean.shape == (B, 6) and est.cov.shape == (B, 6, 6)
    assert np.all(np.isfinite(est.cov)) and np.allclose(est.cov, np.swapaxes(est.cov, 1, 2))
np.testing.assert_allclose(SteadyStateKF.estimate(params, st).mean, est.mean)
tr = at.Tracker("sskf", params, m0, P0, seed=7)
first = [tr.step(zs[k, :1]).mean for k in range(5)]
tr.reset(7)
assert np.array_equal(first, [tr.step(zs[k, :1]).mean for k in range(5)])
for bad in (np.zeros((B, 2)), np.full((B, 3), np.inf)):
    try:
        SteadyStateKF.step(params, st, bad, rng)
    except at.InputError as e:
        print("clear error:", e)

# %%
# Against the Kalman filter and a particle filter
# -----------------------------------------------
# :func:`~armtrack.estimation.base.run_filter` runs any family over a
# measurement sequence ``(T, B, m)`` and returns the means ``(T, B, d)`` and
# covariances ``(T, B, d, d)``.
runs = {}
for name, options in (("kf", {}), ("sskf", {}), ("sir", {"n_particles": 500})):
    fam = at.get_estimator(name)
    p = at.make_estimator_params(name, motion, meas, **options)
    means, covs, _ = at.run_filter(fam, p, np.random.default_rng(1), m0, P0, zs)
    err = np.linalg.norm(means[:, :, :3] - truth.p[:, None, :], axis=-1)      # (T, B) m
    runs[name] = (err, covs)
    print(f"{name:5s} position RMSE after 2 s: {np.sqrt(np.mean(err[t > 2] ** 2)) * 1e3:.2f} mm")

fig, ax = plt.subplots(figsize=(7, 3.5))
for name, (err, covs) in runs.items():
    ax.plot(t, err.mean(axis=1) * 1e3, lw=1.3, label=f"{name}: |p_hat - p|, mean over {B} episodes")
sd = np.sqrt(np.trace(runs["sskf"][1][:, 0, :3, :3], axis1=1, axis2=2))
ax.plot(t, sd * 1e3, "k--", lw=1, label="sskf: reported sqrt(trace P_pos)")
ax.set_xlabel("t (s)")
ax.set_ylabel("position error (mm)")
ax.set_ylim(0, 6)
ax.grid(alpha=0.3)
ax.legend(fontsize=7)
fig.tight_layout()

# %%
# After the first second the fixed gain is the Kalman gain, and the two
# filters agree; the steady-state filter is only worse during the transient,
# where the full filter's gain is larger.  ``sir`` is the bootstrap particle
# filter with the same models (500 particles): with a linear-Gaussian problem
# it can only approach the Kalman filter, which is optimal here.
