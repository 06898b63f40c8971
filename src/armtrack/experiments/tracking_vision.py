"""The vision side of the tracking pipeline: measurement, estimation, prediction, IK.

See :mod:`armtrack.experiments.tracking` for the pipeline and its timing.
Everything here depends on the target only (the camera does not see the
arm), so :func:`run_vision` computes an episode's whole joint reference
table before any simulation.  Shapes: frames K, episodes B, joints n.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import replace

import numpy as np

from armtrack.errors import InputError
from armtrack.estimation.kalman import linear_measurement_problem
from armtrack.experiments.tracking_spec import (MOTIONS, TOOL_DOWN, TrackerSpec, TrackingSetup, VisionTrack,
                                                concat_tracks)
from armtrack.robot import kinematics as kin
from armtrack.robot.ik import ik_lm

__all__ = ["target_truth", "predict_state", "check_tracker", "run_vision", "run_vision_episodes",
           "initial_configuration"]


# ---------------------------------------------------------------------- truth
def target_truth(target, t, rng=None):
    """True target position and velocity at times ``t`` for one episode.

    Parameters
    ----------
    target : a deterministic target (``sample``) or a random one (``simulate``)
    t : (T,) strictly increasing times, s
    rng : numpy Generator (random targets only)

    Returns
    -------
    p, v : (T, 3) arrays (m, m/s)
    """
    t = np.asarray(t, float)
    if hasattr(target, "sample"):
        k = target.sample(t)
    elif hasattr(target, "simulate"):
        if rng is None:
            raise InputError("a random target needs an rng", path="target")
        k = target.simulate(t, rng)
    else:
        raise InputError("target must have sample(t) or simulate(t, rng)", path="target")
    p, v = np.asarray(k.p, float), np.asarray(k.v, float)
    if p.ndim != 2:
        raise InputError(f"expected an unbatched target ((T, 3) fields), got {p.shape}", path="target")
    return p, v


# ---------------------------------------------------------------------- estimation helpers
def predict_state(motion: str, x, tau):
    """Position and velocity of state(s) ``x`` (..., d) propagated by ``tau`` s (noise-free).

    ``cv``: ``[p, v]``; ``ca``: ``[p, v, a]``.  ``tau`` broadcasts against
    ``x[..., 0]``.
    """
    x = np.asarray(x, float)
    tau = np.asarray(tau, float)[..., None]
    p, v = x[..., :3], x[..., 3:6]
    if motion == "cv":
        return p + v * tau, v.copy()
    a = x[..., 6:9]
    return p + v * tau + 0.5 * a * tau * tau, v + a * tau


def _build_filter(spec: TrackerSpec, rig, sigma_px):
    from armtrack.estimation import get_estimator, make_params
    from armtrack.sensing import StereoPixelLikelihood
    dim = 6 if spec.motion == "cv" else 9
    mot = MOTIONS[spec.motion](rig.dt, spec.q)
    robust = spec.robust if spec.estimator not in ("ukf", "ekf", "kf") else "gaussian"
    lik = StereoPixelLikelihood(rig, sigma_px=sigma_px, robust=robust, dim_x=dim)
    fam = get_estimator(spec.estimator)
    problem = linear_measurement_problem(fam, lik)
    if problem:
        raise InputError(problem, path="estimator")
    return fam, make_params(spec.estimator, mot, lik, **spec.options), dim


def check_tracker(spec: TrackerSpec, rig, sigma_px: float) -> None:
    """Raise the InputError that :func:`run_vision` would raise building the filter of ``spec`` on
    ``rig`` (an estimator that cannot use stereo pixels, options the family does not take); runs nothing."""
    if spec.estimator != "raw":
        _build_filter(spec, rig, sigma_px)


def _merge_rows(state, sub, rows):
    """``state`` with its episode rows ``rows`` replaced by the rows of ``sub``."""
    kw = {}
    for f in dataclasses.fields(state):
        v = getattr(state, f.name)
        s = getattr(sub, f.name)
        if isinstance(v, np.ndarray) and v.ndim >= 1 and isinstance(s, np.ndarray) and s.shape[0] == len(rows):
            v = v.copy()
            v[rows] = s
            kw[f.name] = v
    return replace(state, **kw)


def _ik_rows(setup: TrackingSetup, p, q_prev):
    """IK of tool positions ``p`` (b, 3) with the fixed orientation, warm-started at ``q_prev`` (b, n)."""
    Td = np.tile(np.eye(4), (p.shape[0], 1, 1))
    Td[:, :3, :3] = setup.tool_R
    Td[:, :3, 3] = p + setup.offset
    res = ik_lm(setup.robot, Td, q0=q_prev, restarts=0, max_iter=setup.ik_iters, tol=1e-9)
    return res.q, res.residual


def _joint_velocity(robot, q, v, damping=1e-3):
    """Damped least-squares joint velocity giving tool twist ``[v; 0]``: (b, n)."""
    J = kin.jacobian(robot, q)                                       # (b, 6, n)
    tw = np.concatenate([v, np.zeros_like(v)], axis=-1)
    JJt = J @ np.swapaxes(J, -1, -2) + damping**2 * np.eye(6)
    return np.einsum("bji,bj->bi", J, np.linalg.solve(JJt, tw[..., None])[..., 0])


def run_vision(setup: TrackingSetup, spec: TrackerSpec, p_capture, rngs_meas, rngs_est) -> VisionTrack:
    """The vision side for B episodes: measurement, estimation, prediction, IK.

    Parameters
    ----------
    setup : TrackingSetup
    spec : TrackerSpec
    p_capture : (K, B, 3) true target at the capture instants ``k / fps``, m
    rngs_meas, rngs_est : sequences of B Generators (sensor noise; filter sampling)

    Returns
    -------
    VisionTrack
        ``compute_s[k]`` is the wall time of frame k for the whole batch
        divided by B (call with B = 1 for a per-episode latency).
    """
    from armtrack.sensing import measure, triangulate, triangulation_covariance
    rig, robot = setup.rig, setup.robot
    p_capture = np.asarray(p_capture, float)
    K, B, _ = p_capture.shape
    if K != setup.n_frames:
        raise InputError(f"expected {setup.n_frames} capture frames, got {K}", path="p_capture")
    n = robot.n
    meas = measure(rig, p_capture, list(rngs_meas), setup.imperfections)
    z = meas.z
    sigma_px = spec.sigma_px if spec.sigma_px is not None else max(setup.imperfections.sigma_px, 0.05)
    if spec.estimator != "raw":
        fam, params, dim = _build_filter(spec, rig, sigma_px)
    else:
        fam = params = None
        dim = 6
    rngs_est = list(rngs_est)
    t = setup.frame_times
    lag = np.where(np.isfinite(meas.t_capture), t - meas.t_capture, 0.0)
    q0 = np.broadcast_to(np.asarray(setup.q0, float), (B, n)).copy()
    out = {k: np.full((K, B, 3), np.nan) for k in ("p_est", "p_cmd", "v_cmd", "z_tri")}
    cov_est = np.full((K, B, 3, 3), np.nan)
    q_ref = np.empty((K, B, n))
    qd_ref = np.zeros((K, B, n))
    started = np.zeros((K, B), bool)
    ik_res = np.zeros((K, B))
    comp = np.zeros((K, B))
    state = None
    st = np.zeros(B, bool)
    x_hold = np.zeros((B, dim))
    c_hold = np.zeros((B, 3, 3))
    q_prev = q0.copy()
    for k in range(K):
        t0 = time.perf_counter()
        zk = z[k]
        ok = np.all(np.isfinite(zk), axis=-1)
        tri = np.full((B, 3), np.nan)
        if ok.any():
            tri[ok] = triangulate(rig, zk[ok, :2], zk[ok, 2:], "optimal")
        new = ok & ~st
        if fam is None:
            if ok.any():
                x_hold[ok, :3] = tri[ok]
                x_hold[ok, 3:] = 0.0
                c_hold[ok] = triangulation_covariance(rig, tri[ok], sigma_px)
            st = st | ok
            x, P = x_hold, c_hold
        else:
            if state is not None:
                _, state = fam.step(params, state, zk, rngs_est)
            if new.any():
                rows = np.flatnonzero(new)
                m0 = np.zeros((rows.size, dim))
                m0[:, :3] = tri[rows]
                C0 = np.zeros((rows.size, dim, dim))
                C0[:, :3, :3] = triangulation_covariance(rig, tri[rows], sigma_px)
                C0[:, 3:6, 3:6] = np.eye(3) * spec.v_sigma0**2
                if dim == 9:
                    C0[:, 6:, 6:] = np.eye(3) * 0.5**2
                if state is None:
                    mf = np.zeros((B, dim))
                    mf[:, :3] = np.asarray(rig_center_default(rig))
                    Cf = np.broadcast_to(np.eye(dim) * 1e-2, (B, dim, dim))
                    state = fam.init(params, rngs_est, mf, Cf, batch=B)
                sub = fam.init(params, [rngs_est[i] for i in rows], m0, C0, batch=rows.size)
                state = _merge_rows(state, sub, rows)
            st = st | new
            if state is not None:
                est = fam.estimate(params, state)
                x, P = est.mean, est.cov[:, :3, :3]
            else:
                x, P = x_hold, c_hold
        started[k] = st
        out["z_tri"][k] = tri
        if st.any():
            r = np.flatnonzero(st)
            out["p_est"][k, r] = x[r, :3]
            cov_est[k, r] = P[r]
            if spec.predict:
                tau = lag[k] + spec.extra_delay_s
                pc, vc = predict_state(spec.motion, x[r], np.full(r.size, tau))
            else:
                pc, vc = x[r, :3], np.zeros((r.size, 3))
            out["p_cmd"][k, r], out["v_cmd"][k, r] = pc, vc
            qk, res = _ik_rows(setup, pc, q_prev[r])
            q_prev[r] = qk
            ik_res[k, r] = res
            if spec.predict:
                qd_ref[k, r] = _joint_velocity(robot, qk, vc)
        q_ref[k] = q_prev
        comp[k] = (time.perf_counter() - t0) / B
    return VisionTrack(t=t, t_capture=meas.t_capture, fps=rig.frame_rate, q_ref=q_ref, qd_ref=qd_ref,
                       p_est=out["p_est"], cov_est=cov_est, p_cmd=out["p_cmd"], v_cmd=out["v_cmd"],
                       started=started, valid=meas.valid, z_tri=out["z_tri"], ik_residual=ik_res,
                       compute_s=comp, q0=q0)


def rig_center_default(rig):
    """A point in front of the rig (used only to fill not-yet-started filter rows)."""
    from armtrack.sensing import DEFAULT_RIG_TARGET
    return DEFAULT_RIG_TARGET


def run_vision_episodes(setup: TrackingSetup, spec: TrackerSpec, p_capture, seeds, stream: int = 0) -> VisionTrack:
    """:func:`run_vision` one episode at a time (per-episode timing), stacked.

    Episode b's sensor noise comes from ``SeedSequence([seeds[b], stream, 0])``
    and its filter's randomness from ``SeedSequence([seeds[b], stream, 1])``,
    so every tracker sees the *same* camera noise for the same seed and
    stream (common random numbers).
    """
    tracks = []
    for b, s in enumerate(seeds):
        gm = np.random.default_rng(np.random.SeedSequence([int(s), int(stream), 0]))
        ge = np.random.default_rng(np.random.SeedSequence([int(s), int(stream), 1]))
        tracks.append(run_vision(setup, spec, p_capture[:, b:b + 1], [gm], [ge]))
    return concat_tracks(tracks)


def initial_configuration(robot, p_tool, tool_R=TOOL_DOWN, q_seed=None):
    """IK of a tool position with the fixed orientation from a chosen seed configuration: (n,)."""
    Td = np.eye(4)
    Td[:3, :3] = tool_R
    Td[:3, 3] = p_tool
    if q_seed is None:
        # Elbow-up, wrist-down ready posture of a 6R arm in front of its base.
        q_seed = np.array([0.0, -0.4, 1.7, 0.5, 1.57, 0.0])[:robot.n]
    res = ik_lm(robot, Td[None], q0=np.asarray(q_seed)[None], restarts=50, rng=np.random.default_rng(0))
    if not bool(res.success[0]):
        raise InputError(f"tool position {np.asarray(p_tool).tolist()} is not reachable with the tool "
                         "orientation", path="q0")
    return res.q[0]
