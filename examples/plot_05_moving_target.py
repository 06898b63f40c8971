"""
A moving target seen by a stereo camera: particle filters against outliers, then the closed loop
================================================================================================

Two levels of the same study.  First the estimation layer alone: a target
moves on a Lissajous curve in front of the robot, a pair of AR0330 cameras
(30 fps) sees it with pixel noise and 5 % gross outliers per image, and
three estimators filter the stereo pixels -- a UKF with a Gaussian
likelihood, and two particle filters whose pixel likelihood is a
Gaussian/uniform mixture.  Then the whole loop, from a shipped scenario
file: camera, estimator, latency-compensating prediction, inverse kinematics
and a joint servo on the AUBO i5's rigid-body dynamics.

Units: positions in m, pixels in px, times in s.  Shapes: frames T, episodes
B; true positions ``(T, B, 3)``, stereo pixels ``(T, B, 4)`` =
``[u_L, v_L, u_R, v_R]``, estimates ``(T, B, d)``.
"""

import matplotlib.pyplot as plt
import numpy as np

import armtrack as at
from armtrack.estimation import GSPFParams, PFParams, UKFParams, constant_velocity
from armtrack.sensing import Imperfections, StereoPixelLikelihood, measure

# %%
# Target, camera, measurements
# ----------------------------
rig = at.stereo_rig()                                  # 8 mm lenses, 0.2 m baseline, 1.5 m away, 30 fps
T, B = 150, 5                                          # 5 s of frames, 5 episodes
target = at.make_target("lissajous")
t = rig.frame_times(T + 1)                             # (T + 1,) s
truth = target.sample(t)                               # p, v, a: (T + 1, 3)
X = np.broadcast_to(truth.p[1:, None, :], (T, B, 3))   # the same path in every episode
imp = Imperfections(sigma_px=0.5, p_outlier=0.05, latency_frames=0)
rng = [np.random.default_rng(s) for s in range(B)]     # one generator per episode
z = measure(rig, X, rng, imp)                          # a StereoMeasurement
print("pixels:", z.z.shape, "| outlier frames:", int(z.outlier.any(axis=-1).sum()), "of", T * B)

# Raw triangulation of every frame: what a vision front end gives without a filter.
raw = at.triangulate(rig, z.z[..., :2], z.z[..., 2:])  # (T, B, 3)

# %%
# Three filters on the stereo pixels
# ----------------------------------
# The motion model is constant velocity with white-acceleration density
# ``q`` (m^2/s^3); the measurement model maps a state's position to both
# images.  The mixture likelihood gives an outlier a bounded weight instead of
# a Gaussian's vanishing one, so a single wild pixel cannot drag the estimate.
motion = constant_velocity(rig.dt, 0.05)
gauss = StereoPixelLikelihood(rig, sigma_px=0.5, robust="gaussian", dim_x=6)
mixture = StereoPixelLikelihood(rig, sigma_px=0.5, robust="mixture", p_outlier=0.05, dim_x=6)
m0 = np.r_[truth.p[0], truth.v[0]]
P0 = np.diag([1e-6] * 3 + [1e-3] * 3)
filters = {
    "UKF, Gaussian likelihood": ("ukf", UKFParams(motion, gauss)),
    "SIR PF, mixture likelihood": ("sir", PFParams(motion, mixture, n_particles=500)),
    "GSPF, mixture likelihood": ("gspf", GSPFParams(motion, mixture, n_components=4, n_samples=200)),
}
errors = {"raw triangulation": np.linalg.norm(raw - X, axis=-1)}
for label, (name, params) in filters.items():
    means, _, _ = at.run_filter(at.get_estimator(name), params, np.random.default_rng(1), m0, P0, z.z)
    errors[label] = np.linalg.norm(means[..., :3] - X, axis=-1)           # (T, B) m

for label, e in errors.items():
    e = e[np.isfinite(e)]
    print(f"{label:28s} RMSE {np.sqrt(np.mean(e ** 2)) * 1e3:7.2f} mm   99th percentile {np.percentile(e, 99) * 1e3:7.2f} mm")

fig, ax = plt.subplots(figsize=(7, 3.6))
for label, e in errors.items():
    ax.semilogy(t[1:], np.nanmedian(e, axis=1) * 1e3, lw=1.2, label=label)
ax.set_xlabel("t (s)")
ax.set_ylabel("position error (mm), median of 5")
ax.set_title("5 % outliers per image, 0.5 px noise")
ax.set_ylim(0.1, 1e4)
ax.grid(alpha=0.3, which="both")
ax.legend(fontsize=7)
fig.tight_layout()

# %%
# The UKF trusts every pixel: a single outlier pulls its estimate metres away
# and it never recovers.  Raw triangulation recovers at the next good frame
# but jumps with every outlier.  The particle filters with the mixture
# likelihood give an outlier a bounded weight and stay at the noise floor
# (about 2 mm in depth at 1.5 m with a 0.2 m baseline).
#
# The closed loop, from a scenario file
# -------------------------------------
# ``scenarios/aubo_i5_figure8_target.toml`` puts the same camera in front of
# an AUBO i5 that must keep its tool on a figure-8 target.  A scenario is
# data: read it as a dictionary, change a field, and check it again -- here
# the estimator, and a shorter run.
import tomllib
from pathlib import Path

# The checkout's scenarios/ folder (the gallery runs this script from examples/).
root = next(p for p in (Path.cwd(), *Path.cwd().parents) if (p / "scenarios").is_dir())
path = root / "scenarios" / "aubo_i5_figure8_target.toml"
base = tomllib.loads(path.read_text())
from armtrack.experiments.metrics import error_series

errs = {}
for est in ("gspf", "ukf", "raw"):
    d = {**base, "duration": 5.0, "estimator": {**base["estimator"], "type": est}}
    if est != "gspf":
        d["estimator"].pop("options", None)          # particle counts are the GSPF's options
    spec = at.parse_scenario(d, file=str(path))
    sc, log = at.simulate_scenario(spec)             # (Scenario, RunLog)
    m = at.metrics_of(sc, log)
    errs[est] = (log.t, error_series(sc, log)[0][:, 0])      # |target + offset - tool| (T,), m
    print(f"{est:5s} tool-to-target RMS over the window: {m['rms_error_window'] * 1e3:5.2f} mm, "
          f"vision side {m['compute_ms_per_frame']:.1f} ms per frame")

fig, ax = plt.subplots(figsize=(7, 3.6))
for est, (tt, e) in errs.items():
    ax.plot(tt, e * 1e3, lw=1.1, label=est)
ax.set_ylim(0, 30)
ax.set_xlabel("t (s)")
ax.set_ylabel("|tool - target| (mm)")
ax.set_title("AUBO i5 tracking a figure-8 target (camera latency 2 frames)")
ax.grid(alpha=0.3)
ax.legend()
fig.tight_layout()
