"""Closed-loop vision tracking of a moving target by a serial arm.

The pipeline, per episode (an eye-to-hand stereo rig watching the target)::

    target p(t) ──► stereo measurement (30 fps, noise, drops, latency L frames)
        ──► estimator (GSPF / SIR / UKF in pixel space, or raw triangulation)
        ──► prediction of the target at the current time (the estimator's own
            motion model propagated by the total delay)
        ──► IK (fixed tool orientation, warm-started from the previous frame's
            solution: one continuous branch)  ──► joint reference q_d(t)
        ──► controller (joint servo or a baseline law)  ──► plant (rigid body)

Timing.  Frame ``k`` is *delivered* at ``t_k = k / fps``; with latency ``L``
it was captured at ``t_k - L / fps`` (``StereoMeasurement.t_capture``).  The
estimator steps once per frame, so its estimate refers to the capture time.
With prediction on, the target position used at time ``t`` in
``[t_k, t_{k+1})`` is ``p̂(t) = H Φ(t - t_cap + extra_delay) x̂`` (constant
velocity: ``p̂ + v̂ τ``); the joint reference is the IK of ``p̂(t_k)`` plus the
joint velocity ``J⁺ [v̂; 0]`` times ``t - t_k`` (first-order hold towards the
prediction).  Without prediction the latest estimate is held (``q̇_d = 0``),
which is also how the raw-triangulation reference is formed.

The camera does not see the arm, so everything up to the joint reference
depends on the target only: :func:`run_vision` computes the whole joint
reference table of an episode first (timed frame by frame, one episode at a
time, i.e. what one real-time loop would cost), and :func:`simulate_groups`
then runs *all* methods and seeds as the episodes of one batched
:func:`armtrack.sim.simulate` call, each group of episodes with its own
controller (:class:`GroupedController`).  Position-commanded baselines reach
the torque plant through the same model-based joint servo
(:class:`PositionServo`), the way a robot controller's position interface
reaches the drives.

Shapes: frames K, episodes B, joints n; positions (K, B, 3), joint tables
(K, B, n), logged errors (T, B).

The pipeline's parts: :mod:`~armtrack.experiments.tracking_spec` (its data),
:mod:`~armtrack.experiments.tracking_vision` (the vision side) and
:mod:`~armtrack.experiments.tracking_control` (the per-tick controllers and
the batched simulation); this module gathers them and holds the metrics.
"""

from __future__ import annotations

import numpy as np

from armtrack.experiments.tracking_control import (Group, GroupedController, GroupedParams, PassThrough,
                                                   PassThroughParams, PositionServo, PositionServoParams,
                                                   simulate_groups)
from armtrack.experiments.tracking_spec import (ESTIMATOR_KINDS, MOTIONS, TOOL_DOWN, TrackerSpec, TrackingSetup,
                                                VisionTrack, concat_tracks, subset_track)
from armtrack.experiments.tracking_vision import (check_tracker, initial_configuration, predict_state,
                                                  run_vision, run_vision_episodes, target_truth)

__all__ = [
    "TOOL_DOWN", "TrackerSpec", "TrackingSetup", "VisionTrack", "target_truth", "run_vision",
    "run_vision_episodes", "concat_tracks", "predict_state", "PositionServo", "GroupedController",
    "GroupedParams", "Group", "PassThrough", "PassThroughParams", "PositionServoParams", "simulate_groups",
    "tool_target_error", "tracking_time", "episode_metrics", "initial_configuration", "ESTIMATOR_KINDS", "MOTIONS",
    "check_tracker", "subset_track",
]


# ---------------------------------------------------------------------- metrics
def tool_target_error(log, p_true):
    """``||tool(t) − target(t) − offset||``: (T, B) for p_true (T, B, 3) at the log times."""
    return np.linalg.norm(log.tool_pos - p_true, axis=-1)


def tracking_time(t, err, threshold, min_hold: float = 0.0):
    """First time after which ``err`` stays below ``threshold`` until the end: (B,).

    ``NaN`` where the error is above the threshold at the last sample, or
    where it stays below for less than ``min_hold`` s before the end of the
    run (never settled within the run).
    """
    t = np.asarray(t, float)
    err = np.asarray(err, float)
    above = ~(err < threshold)                       # (T, B); NaN counts as above
    out = np.full(err.shape[1], np.nan)
    for b in range(err.shape[1]):
        idx = np.flatnonzero(above[:, b])
        if idx.size == 0:
            out[b] = t[0]
        elif idx[-1] < len(t) - 1:
            out[b] = t[idx[-1] + 1]
        if np.isfinite(out[b]) and t[-1] - out[b] < min_hold - 1e-12:
            out[b] = np.nan
    return out


def episode_metrics(t, err, threshold, window_start, min_hold: float = 0.0):
    """Per-episode metrics: dict of (B,) arrays.

    ``rmse_m`` and ``max_error_m`` over ``t >= window_start`` (after the
    acquisition transient; NaN for a diverged episode); ``tracking_time_s``
    over the whole run, held for at least ``min_hold`` s (NaN: never settled); ``tracking_time_censored_s`` = tracking time with
    never-settled episodes counted as the run length (a lower bound).
    """
    w = t >= window_start
    e = err[w]
    tt = tracking_time(t, err, threshold, min_hold)
    return {"rmse_m": np.sqrt(np.mean(e * e, axis=0)), "max_error_m": e.max(axis=0), "tracking_time_s": tt,
            "diverged": ~np.all(np.isfinite(err), axis=0),
            "tracking_time_censored_s": np.where(np.isfinite(tt), tt, t[-1]), "settled": np.isfinite(tt)}
