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
from armtrack.streams import episode_streams
from armtrack.estimation.kalman import linear_measurement_problem
from armtrack.experiments.tracking_spec import (GAUSSIAN_ESTIMATORS, IMM_OPTIONS, MODE_ESTIMATORS, MOTION_DIM, MOTIONS, TOOL_DOWN, TrackerSpec, TrackingSetup, VisionTrack,
                                                concat_tracks)
from armtrack.robot import kinematics as kin
from armtrack.robot.ik import ik_lm

__all__ = ["target_truth", "predict_state", "predict_pva", "episode_rngs", "check_tracker", "run_vision", "run_vision_episodes",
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
def predict_pva(motion: str, x, tau, tau_c: float = 1.0):
    """Position, velocity and acceleration of state(s) ``x`` propagated by ``tau`` s (noise-free mean).

    ``x`` (..., 6) is ``[p, v]`` (``cv``; acceleration zero) or (..., 9)
    ``[p, v, a]`` (``ca``: constant acceleration; ``singer``: the Singer
    model's exact mean, the acceleration decaying with time constant
    ``tau_c``).  ``tau`` broadcasts against ``x[..., 0]``.
    """
    x = np.asarray(x, float)
    tau = np.asarray(tau, float)[..., None]
    p, v = x[..., :3], x[..., 3:6]
    if motion == "cv" or x.shape[-1] == 6:
        return p + v * tau, v.copy(), np.zeros_like(p)
    a = x[..., 6:9]
    if motion == "singer":
        r = tau / tau_c
        e = np.exp(-r)
        return p + v * tau + a * tau_c * tau_c * (e - 1.0 + r), v + a * tau_c * (1.0 - e), a * e
    return p + v * tau + 0.5 * a * tau * tau, v + a * tau, a.copy()


def predict_state(motion: str, x, tau, tau_c: float = 1.0):
    """Position and velocity of state(s) ``x`` propagated by ``tau`` s (:func:`predict_pva`)."""
    p, v, _ = predict_pva(motion, x, tau, tau_c)
    return p, v


def _build_filter(spec: TrackerSpec, rig, sigma_px):
    from armtrack.estimation import get_estimator, make_params
    from armtrack.sensing import StereoPixelLikelihood
    dim = MOTION_DIM[spec.motion]
    mot = MOTIONS[spec.motion](rig.dt, spec.q, spec.tau)
    robust = spec.robust if spec.estimator not in GAUSSIAN_ESTIMATORS else "gaussian"
    lik_opts = {k: spec.options[k] for k in ("nu", "p_outlier") if k in spec.options}
    lik = StereoPixelLikelihood(rig, sigma_px=sigma_px, robust=robust, dim_x=dim, **lik_opts)
    fam = get_estimator(spec.estimator)
    problem = linear_measurement_problem(fam, lik)
    if problem:
        raise InputError(problem, path="estimator")
    fam_opts = {k: v for k, v in spec.options.items() if k not in ("nu", "p_outlier", "model")}
    if spec.estimator in MODE_ESTIMATORS:
        mot, fam_opts = _mode_models(spec, rig, mot, fam_opts)
    return fam, make_params(spec.estimator, mot, lik, **fam_opts), dim


def _mode_models(spec: TrackerSpec, rig, mot, opts: dict):
    """The modes of the IMM (and RBPF) tracker: a quiet CV mode and the spec's own 9-state model.

    ``options``: ``q_cv`` (the CV mode's density, m^2/s^3, default 0.002, the
    particle filters' held-out choice), ``p_switch`` (per-frame switching
    probability of the symmetric two-mode chain, default 0.02); the rest
    (``mu0``, ``prob_floor``) go to :class:`~armtrack.estimation.IMMParams`.
    The CV mode is zero-padded to 9 states (acceleration reset to zero), so
    the mixture's mean carried by the spec's model over the latency is the
    exact mixture prediction (the CV mode contributes no acceleration).
    """
    if MOTION_DIM[spec.motion] != 9:
        raise InputError(f"the {spec.estimator.upper()} tracker pairs a CV mode with a 9-state model: motion must be "
                         f"ca or singer, got {spec.motion!r}", path="estimator.motion")
    opts = dict(opts)
    q_cv = float(opts.pop("q_cv", IMM_OPTIONS["q_cv"]))
    p = float(opts.pop("p_switch", IMM_OPTIONS["p_switch"]))
    if not (0.0 < p < 1.0) or not np.isfinite(q_cv) or q_cv < 0:
        raise InputError(f"{spec.estimator.upper()} options: expected 0 < p_switch < 1 and q_cv >= 0, got p_switch={p}, q_cv={q_cv}",
                         path="estimator.options")
    opts["Pi"] = np.array([[1.0 - p, p], [p, 1.0 - p]])
    return (MOTIONS["cv"](rig.dt, q_cv, spec.tau), mot), opts


def check_tracker(spec: TrackerSpec, rig, sigma_px: float) -> None:
    """Raise the InputError that :func:`run_vision` would raise building the filter of ``spec`` on
    ``rig`` (an estimator that cannot use stereo pixels, options the family does not take); runs nothing."""
    if spec.estimator == "true_kf" and "model" not in spec.options:
        raise InputError("the true-model Kalman row needs options['model'] = (A, b) "
                         "(armtrack.experiments.tracking_bounds.true_motion)", path="options.model")
    if spec.estimator not in _SPECIAL:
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


def _joint_rates(robot, q, v, a=None, damping=1e-3):
    """Damped least-squares joint velocity and acceleration of the tool point: ``(q̇, q̈)`` (b, n).

    ``q̇ = J⁺ [v; 0]`` and ``q̈ = J⁺ ([a; 0] − J̇(q, q̇) q̇)`` (orientation held:
    zero angular velocity and acceleration), ``J⁺ = Jᵀ (J Jᵀ + λ² I)⁻¹``.
    ``a = None`` gives ``q̈ = 0`` (a first-order hold).
    """
    J = kin.jacobian(robot, q)                                       # (b, 6, n)
    JJt = J @ np.swapaxes(J, -1, -2) + damping**2 * np.eye(6)
    z = np.zeros_like(v)

    def dls(tw):
        return np.einsum("bji,bj->bi", J, np.linalg.solve(JJt, tw[..., None])[..., 0])
    qd = dls(np.concatenate([v, z], axis=-1))
    if a is None:
        return qd, np.zeros_like(qd)
    Jd = kin.jacobian_dot(robot, q, qd)
    rhs = np.concatenate([a, z], axis=-1) - np.einsum("bij,bj->bi", Jd, qd)
    return qd, dls(rhs)


_SPECIAL = ("raw", "oracle", "true_kf")


def _predictive_loglik(mot, mean, cov, tri, rows, rig, sigma_px, d2=False):
    """Log density of this frame's triangulated point under the one-frame prediction: (B,), NaN off ``rows``.

    The previous posterior's mean and covariance (moment-matched for the
    particle filters) are propagated by the motion model, ``m⁻ = F m``,
    ``P⁻ = F P Fᵀ + Q``, and the point is scored under ``N(m⁻_p, P⁻_pp + R)``
    with ``R`` its first-order triangulation covariance.  Summed over held-out
    frames, this is the measurement likelihood by which
    :func:`armtrack.experiments.tracking_models.select_motion` picks a model.
    With ``d2`` also the point's squared Mahalanobis distance (B,) under the
    same density: the validation gate of the track management.
    """
    from armtrack.sensing import triangulation_covariance
    r = np.flatnonzero(rows)
    m = mean[r] @ mot.F.T
    P = mot.F @ cov[r] @ mot.F.T + mot.Q
    S = P[:, :3, :3] + triangulation_covariance(rig, tri[r], sigma_px)
    d = tri[r] - m[:, :3]
    L = np.linalg.cholesky(S)
    y = np.linalg.solve(L, d[..., None])[..., 0]
    out = np.full(mean.shape[0], np.nan)
    out[r] = -0.5 * np.sum(y * y, -1) - np.log(np.abs(np.diagonal(L, axis1=1, axis2=2))).sum(-1) \
        - 1.5 * np.log(2 * np.pi)
    if not d2:
        return out
    g = np.full(mean.shape[0], np.nan)
    g[r] = np.sum(y * y, -1)
    return out, g


#: Gate of the two-point track initiation: the chi-square(3) quantile at 0.999.
INIT_GATE = 16.27


def _initiation(spec, rig, sigma_px, cand, tri, t_cap, pend):
    """Which candidate rows start a track now, and their ``[p, v]`` prior ``(m0 (b, 6), C0 (b, 6, 6))``.

    ``"single"``: the first triangulated point, ``v ~ N(0, v_sigma0² I)``.
    ``"two_point"`` (M-of-N with M = N = 2): a row starts only when its point
    agrees with the previous pending one, ``dᵀ (R₁ + R₂ + (v_σ0 Δt)² I)⁻¹ d <=``
    :data:`INIT_GATE` for ``d = p₂ − p₁``, and then by two-point
    differencing, ``p = p₂``, ``v = d / Δt`` with ``C_pp = R₂``,
    ``C_pv = R₂ / Δt``, ``C_vv = (R₁ + R₂) / Δt²``.  A single wrong stereo
    match can then not seed the filter (a particle filter with an outlier
    mixture would otherwise explain every later frame's right image as an
    outlier and keep the wrong depth).  Rows that fail replace the pending
    point.
    """
    from armtrack.sensing import triangulation_covariance
    rows = np.flatnonzero(cand)
    R2 = triangulation_covariance(rig, tri[rows], sigma_px)
    if spec.initiation == "single":
        m0 = np.zeros((rows.size, 6))
        C0 = np.zeros((rows.size, 6, 6))
        m0[:, :3] = tri[rows]
        C0[:, :3, :3] = R2
        C0[:, 3:, 3:] = np.eye(3) * spec.v_sigma0 ** 2
        return cand, (m0, C0)
    dt = t_cap - pend["t"][rows]
    have = np.isfinite(dt) & (dt > 0)
    d = tri[rows] - pend["p"][rows]
    S = R2 + pend["R"][rows] + ((spec.v_sigma0 * np.nan_to_num(dt)) ** 2 + 1e-18)[:, None, None] * np.eye(3)
    g = np.einsum("bi,bi->b", np.nan_to_num(d), np.linalg.solve(S, np.nan_to_num(d)[..., None])[..., 0])
    go = have & (g <= INIT_GATE)
    wait = rows[~go]
    pend["p"][wait], pend["R"][wait], pend["t"][wait] = tri[wait], R2[~go], t_cap
    out = np.zeros_like(cand)
    out[rows[go]] = True
    h = dt[go][:, None, None]
    m0 = np.concatenate([tri[rows[go]], d[go] / h[:, 0]], axis=-1)
    C0 = np.zeros((go.sum(), 6, 6))
    C0[:, :3, :3] = R2[go]
    C0[:, :3, 3:] = C0[:, 3:, :3] = R2[go] / h
    C0[:, 3:, 3:] = (R2[go] + pend["R"][rows[go]]) / h ** 2
    return out, (m0, C0)


def run_vision(setup: TrackingSetup, spec: TrackerSpec, p_capture, rngs_meas, rngs_est, truth=None) -> VisionTrack:
    """The vision side for B episodes: measurement, estimation, prediction, IK.

    Parameters
    ----------
    setup : TrackingSetup
    spec : TrackerSpec
    p_capture : (K, B, 3) true target at the capture instants ``k / fps``, m
    rngs_meas, rngs_est : sequences of B Generators (sensor noise; filter sampling)
    truth : (K, B, 9) true ``[p, v, a]`` at the capture instants (only the
        ``"oracle"`` estimator reads it)

    Returns
    -------
    VisionTrack
        ``compute_s[k]`` is the wall time of frame k for the whole batch
        divided by B (call with B = 1 for a per-episode latency).

    Every estimator yields ``x̂ = [p̂, v̂, â]`` at the frame's capture time;
    with ``spec.predict`` it is carried over the latency (+ ``extra_delay_s``)
    by the estimator's own motion model (the true model for ``true_kf``, a
    constant-acceleration step for the oracle's true state) to the delivery
    time ``t_k``, whose IK gives ``q_ref[k]``, and ``J⁺`` the joint rates
    (:func:`_joint_rates`; ``feedforward = "vel"`` drops ``q̈``).
    """
    from armtrack.sensing import measure, triangulate, triangulation_covariance
    from armtrack.experiments.tracking_bounds import TrueModelKF
    rig, robot = setup.rig, setup.robot
    p_capture = np.asarray(p_capture, float)
    K, B, _ = p_capture.shape
    if K != setup.n_frames:
        raise InputError(f"expected {setup.n_frames} capture frames, got {K}", path="p_capture")
    kind = spec.estimator
    if kind == "oracle":
        if truth is None or np.shape(truth) != (K, B, 9):
            raise InputError(f"the oracle needs the true [p, v, a] at the capture frames, shape {(K, B, 9)}",
                             path="truth")
        truth = np.asarray(truth, float)
    if kind == "true_kf":
        check_tracker(spec, rig, 0.5)
    n = robot.n
    meas = measure(rig, p_capture, list(rngs_meas), setup.imperfections)
    z = meas.z
    sigma_px = spec.sigma_px if spec.sigma_px is not None else max(setup.imperfections.sigma_px, 0.05)
    fam = params = kf = None
    if kind not in _SPECIAL:
        fam, params, _ = _build_filter(spec, rig, sigma_px)
        mot = params.motion if hasattr(params, "motion") else MOTIONS[spec.motion](rig.dt, spec.q, spec.tau)
    elif kind == "true_kf":
        kf = TrueModelKF(*spec.options["model"], rig.dt)
    rngs_est = list(rngs_est)
    t = setup.frame_times
    lag = np.where(np.isfinite(meas.t_capture), t - meas.t_capture, 0.0)
    k_cap = np.where(np.isfinite(meas.t_capture), np.round(np.nan_to_num(meas.t_capture) * rig.frame_rate), -1
                     ).astype(int)
    q0 = np.broadcast_to(np.asarray(setup.q0, float), (B, n)).copy()
    out = {k: np.full((K, B, 3), np.nan) for k in ("p_est", "p_cmd", "v_cmd", "a_cmd", "z_tri")}
    cov_est = np.full((K, B, 3, 3), np.nan)
    q_ref = np.empty((K, B, n))
    qd_ref = np.zeros((K, B, n))
    qdd_ref = np.zeros((K, B, n))
    started = np.zeros((K, B), bool)
    ik_res = np.zeros((K, B))
    comp = np.zeros((K, B))
    state = None
    st = np.zeros(B, bool)
    x_hold = np.zeros((B, 9))
    c_hold = np.zeros((B, 3, 3))
    q_prev = q0.copy()
    pend = {"p": np.full((B, 3), np.nan), "R": np.zeros((B, 3, 3)), "t": np.full(B, np.nan)}
    last = np.full(B, -np.inf)           # capture time of the last measurement a track used
    acc = spec.feedforward == "acc"
    loglik = np.full((K, B), np.nan)
    track_lost = np.zeros((K, B), bool)
    misses = np.zeros(B, int)            # gate misses in a row of each track (frames with a measurement)
    gating = spec.gate and (kind in GAUSSIAN_ESTIMATORS or spec.robust == "gaussian")
    prev = None
    for k in range(K):
        t0 = time.perf_counter()
        zk = z[k]
        ok = np.all(np.isfinite(zk), axis=-1)
        used = ok.copy()                 # frames the track uses (ok minus gated-out ones)
        tri = np.full((B, 3), np.nan)
        if ok.any():
            tri[ok] = triangulate(rig, zk[ok, :2], zk[ok, 2:], "optimal")
        tc = meas.t_capture[k]
        if kind not in _SPECIAL[:2]:
            # track management: a track that got no measurement for longer than max_coast_s is dropped when
            # the target reappears, and starts again from two agreeing points (a particle cloud that coasted
            # would otherwise meet the target far out in its tails)
            lost = st & ok & (tc - last > spec.max_coast_s)
            if lost.any():
                st = st & ~lost
                pend["t"][lost] = np.nan
        new = ok & ~st
        init = None
        if kind not in ("raw", "oracle") and new.any():
            new, init = _initiation(spec, rig, sigma_px, new, tri, meas.t_capture[k], pend)
        if kind == "raw":
            if ok.any():
                x_hold[ok, :3] = tri[ok]
                x_hold[ok, 3:] = 0.0
                c_hold[ok] = triangulation_covariance(rig, tri[ok], sigma_px)
            st = st | ok
            x, P = x_hold, c_hold
        elif kind == "oracle":
            if k_cap[k] >= 0:
                st = np.ones(B, bool)
                x_hold = truth[k_cap[k]]
                c_hold = np.zeros((B, 3, 3))
            x, P = x_hold, c_hold
        elif kind == "true_kf":
            if kf.m is not None:
                kf.predict()
            if ok.any():
                rows_ok = np.flatnonzero(ok)
                R = triangulation_covariance(rig, tri[rows_ok], sigma_px)
                old = st[rows_ok]
                if old.any():
                    kf.update(rows_ok[old], tri[rows_ok[old]], R[old])
                if new.any():
                    kf.init_rows(B, np.flatnonzero(new), *init)
            st = st | new
            x, P = (kf.pva(), kf.P[:, :3, :3]) if kf.m is not None else (x_hold, c_hold)
        else:
            if prev is not None and (ok & st).any():
                loglik[k], d2 = _predictive_loglik(mot, *prev, tri, ok & st, rig, sigma_px, d2=True)
                seen = ok & st & np.isfinite(d2)
                misses[seen] = np.where(d2[seen] > INIT_GATE, misses[seen] + 1, 0)
                if gating:
                    # validation gate of a Gaussian-likelihood filter: a frame outside it is not used (the
                    # Gaussian counterpart of the particle filters' outlier mixture)
                    rej = seen & (d2 > INIT_GATE)
                    if rej.any():
                        zk = np.where(rej[:, None], np.nan, zk)
                        used = used & ~rej
                if spec.max_misses:
                    gone = seen & (misses >= spec.max_misses)
                    if gone.any():
                        # the measurements have disagreed with the track for max_misses frames in a row: the
                        # track went wrong (a filter with an outlier mixture would explain them all away);
                        # delete it, count it, and start again from this frame's point
                        st = st & ~gone
                        misses[gone] = 0
                        track_lost[k, gone] = True
                        pend["p"][gone] = tri[gone]
                        pend["R"][gone] = triangulation_covariance(rig, tri[gone], sigma_px)
                        pend["t"][gone] = tc
            if state is not None:
                _, state = fam.step(params, state, zk, rngs_est)
            if new.any():
                dim = MOTION_DIM[spec.motion]
                rows = np.flatnonzero(new)
                m0 = np.zeros((rows.size, dim))
                C0 = np.zeros((rows.size, dim, dim))
                m0[:, :6], C0[:, :6, :6] = init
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
                bad = st & ~np.all(np.isfinite(est.mean), axis=-1)
                if bad.any():
                    # a filter that lost the target altogether (every particle weight zero, or a numerical
                    # failure): the track is dropped, counted, and starts again from two agreeing points
                    st = st & ~bad
                    pend["t"][bad] = np.nan
                    track_lost[k, bad] = True
                prev = (est.mean, est.cov)
                x = np.zeros((B, 9))
                x[:, :est.mean.shape[1]] = est.mean
                P = est.cov[:, :3, :3]
            else:
                x, P = x_hold, c_hold
        last[used & st] = tc
        started[k] = st
        out["z_tri"][k] = tri
        if st.any():
            r = np.flatnonzero(st)
            out["p_est"][k, r] = x[r, :3]
            cov_est[k, r] = P[r]
            if spec.predict:
                tau = lag[k] + spec.extra_delay_s
                if kind == "true_kf":
                    xt = kf.pva(kf.propagate(tau))[r]
                    pc, vc, ac = xt[:, :3], xt[:, 3:6], xt[:, 6:]
                else:
                    motion = "ca" if kind == "oracle" else spec.motion
                    pc, vc, ac = predict_pva(motion, x[r], np.full(r.size, tau), spec.tau)
                if not acc:
                    ac = np.zeros_like(ac)
                coast = (tc - last[r] > spec.max_coast_s) & (k > 0)
                if coast.any():
                    # coasting past the limit: the command stops where the last one was heading, and holds
                    c, h = r[coast], 1.0 / rig.frame_rate
                    pp, vp, ap = (np.nan_to_num(out[f][k - 1, c]) for f in ("p_cmd", "v_cmd", "a_cmd"))
                    fresh = np.isfinite(out["p_cmd"][k - 1, c, 0])
                    pc[coast] = np.where(fresh[:, None], pp + (vp + 0.5 * ap * h) * h, pc[coast])
                    vc[coast] = 0.0
                    ac[coast] = 0.0
            else:
                pc, vc, ac = x[r, :3], np.zeros((r.size, 3)), np.zeros((r.size, 3))
            out["p_cmd"][k, r], out["v_cmd"][k, r], out["a_cmd"][k, r] = pc, vc, ac
            qk, res = _ik_rows(setup, pc, q_prev[r])
            q_prev[r] = qk
            ik_res[k, r] = res
            if spec.predict:
                qd_ref[k, r], qdd_ref[k, r] = _joint_rates(robot, qk, vc, ac if acc else None)
        q_ref[k] = q_prev
        comp[k] = (time.perf_counter() - t0) / B
    return VisionTrack(t=t, t_capture=meas.t_capture, fps=rig.frame_rate, q_ref=q_ref, qd_ref=qd_ref,
                       qdd_ref=qdd_ref, p_est=out["p_est"], cov_est=cov_est, p_cmd=out["p_cmd"],
                       v_cmd=out["v_cmd"], a_cmd=out["a_cmd"], started=started, valid=meas.valid,
                       z_tri=out["z_tri"], ik_residual=ik_res, compute_s=comp, q0=q0,
                       blend=np.full(B, bool(spec.blend and spec.predict)), loglik=loglik, lost=track_lost)


def rig_center_default(rig):
    """A point in front of the rig (used only to fill not-yet-started filter rows)."""
    from armtrack.sensing import DEFAULT_RIG_TARGET
    return DEFAULT_RIG_TARGET


def episode_rngs(seeds, stream: int = 0):
    """(camera, tracker) Generator lists of the episodes ``seeds``: the one seed rule of :mod:`armtrack.streams`.

    ``stream`` is the rule's ``run``: every tracker run with the same seeds
    and stream sees the same camera noise (common random numbers); streams
    separate independent runs.
    """
    g = episode_streams(list(seeds), len(seeds), ("camera", "tracker"), run=stream)
    return g["camera"], g["tracker"]


def run_vision_episodes(setup: TrackingSetup, spec: TrackerSpec, p_capture, seeds, stream: int = 0,
                        truth=None) -> VisionTrack:
    """:func:`run_vision` one episode at a time (per-episode timing), stacked.

    Episode b's camera noise and its filter's randomness are its "camera"
    and "tracker" streams (:func:`episode_rngs`), so every tracker sees the
    *same* camera noise for the same seed and stream (common random
    numbers), and a batch equals its single runs.
    """
    tracks = []
    for b, s in enumerate(seeds):
        (gm,), (ge,) = episode_rngs([s], stream)
        tracks.append(run_vision(setup, spec, p_capture[:, b:b + 1], [gm], [ge],
                                 None if truth is None else truth[:, b:b + 1]))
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
