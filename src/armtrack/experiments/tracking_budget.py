"""Where a vision tracker's error comes from: the error budget of seed 000.

The tool-to-target error at time ``t`` splits *exactly* into four parts,
each a (T, B, 3) vector series over the logged times::

    tool(t) − offset − p(t) =   [p̂_k − p(t_cap,k)]                       estimate at capture
                              + [(p̂(t) − p̂_k) − (p(t) − p(t_cap,k))]     prediction to t
                              + [FK(q_d(t)) − offset − p̂(t)]              IK and reference
                              + [tool(t) − FK(q_d(t))]                    servo (control)

with ``k`` the last frame delivered by ``t``, ``p̂_k`` its estimate of the
target at its capture time ``t_cap,k``, ``p̂(t)`` the commanded target
(:meth:`VisionTrack.commanded_target`: the prediction carried to the tick)
and ``q_d`` the joint reference.  The first two sum to the error of the
commanded target, ``p̂(t) − p(t)``.  Each part's RMSE is taken per episode
over ``t >= window_start`` and then averaged over episodes; by Minkowski's
inequality the parts' RMSEs sum to at least the total RMSE, with equality
only when the parts are aligned, so the table also gives the root of the
sum of their squares (the total if the parts were uncorrelated).
"""

from __future__ import annotations

import numpy as np

__all__ = ["BUDGET_PARTS", "error_budget", "budget_summary"]

#: The parts, in order, with their labels.
BUDGET_PARTS = {
    "estimate": "estimate at capture time",
    "prediction": "prediction to the tick (latency + hold)",
    "reference": "IK and reference generation",
    "servo": "servo / control",
}


def error_budget(robot, track, t_log, tool_pos, p_true_log, p_true_frames, offset=None):
    """The four parts of the tool-to-target error (see the module docstring).

    Parameters
    ----------
    robot : Robot
    track : VisionTrack (B episodes)
    t_log : (T,) logged times, s
    tool_pos : (T, B, 3) logged tool positions, m
    p_true_log : (T, B, 3) true target at ``t_log``
    p_true_frames : (K, B, 3) true target at the frame instants ``k / fps``
    offset : (3,) tool stand-off (tool = target + offset), default zero

    Returns
    -------
    dict of (T, B, 3) arrays: the parts of :data:`BUDGET_PARTS`, ``"commanded"``
    (their first two summed: ``p̂(t) − p(t)``) and ``"total"``.
    """
    from armtrack.robot import kinematics as kin
    from armtrack.reference import sample_reference
    t_log = np.asarray(t_log, float)
    off = np.zeros(3) if offset is None else np.asarray(offset, float)
    K = len(track.t)
    k = np.clip(np.floor(t_log * track.fps + 1e-9).astype(int), 0, K - 1)
    tc = track.t_capture[k]
    kc = np.where(np.isfinite(tc), np.round(np.nan_to_num(tc) * track.fps), 0).astype(int)
    p_cap = np.where(np.isfinite(tc)[:, None, None], p_true_frames[kc], np.nan)
    p_est = track.p_est[k]
    p_hat = track.commanded_target(t_log)
    q_d = sample_reference(track.reference(), t_log).q_d                     # (T, B, n)
    fk_d = kin.fkine(robot, q_d)[..., :3, 3]
    parts = {
        "estimate": p_est - p_cap,
        "prediction": (p_hat - p_est) - (p_true_log - p_cap),
        "reference": fk_d - off - p_hat,
        "servo": tool_pos - fk_d,
    }
    parts["commanded"] = p_hat - p_true_log
    parts["total"] = tool_pos - off - p_true_log
    return parts


def _rmse(e, w):
    """Per-episode RMSE of a (T, B, 3) series over the rows ``w``: (B,)."""
    return np.sqrt(np.nanmean(np.sum(e[w] ** 2, axis=-1), axis=0))


def budget_summary(parts, t_log, window_start, rows=None):
    """RMSE of every part (mean and std over the episodes ``rows``), in m.

    Returns a dict ``{part: {"rmse_m", "rmse_m_std"}}`` for the parts,
    ``"commanded"`` and ``"total"``, plus ``"sum_of_parts_m"`` and
    ``"rss_of_parts_m"`` (sum and root-sum-square of the parts' mean RMSEs)
    and ``"control_share"``: total / commanded RMSE (1.0: control adds nothing).
    """
    w = np.asarray(t_log) >= window_start
    out = {}
    for name, e in parts.items():
        e = e if rows is None else e[:, rows]
        r = _rmse(e, w)
        out[name] = {"rmse_m": float(np.nanmean(r)), "rmse_m_std": float(np.nanstd(r))}
    pr = [out[p]["rmse_m"] for p in BUDGET_PARTS]
    out["sum_of_parts_m"] = float(np.sum(pr))
    out["rss_of_parts_m"] = float(np.sqrt(np.sum(np.square(pr))))
    out["control_share"] = float(out["total"]["rmse_m"] / max(out["commanded"]["rmse_m"], 1e-15))
    return out
