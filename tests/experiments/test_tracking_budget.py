"""The seed-000 tracker's parts against independent references.

The error budget (exact decomposition; the oracle's residual bounded by the
Taylor remainder of a cosine), the true-model Kalman filter (against the
generic Kalman filter of armtrack.estimation), the C² reference hold (finite
differences), the Singer prediction (the motion model's transition matrix),
the joint rates (the Jacobian relations and finite differences of the tool
position), the two-point initiation, the predictive likelihood (scipy) and
the model choice (a constant-velocity target against an accelerating one).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from armtrack.estimation import get_estimator, make_params, position_measurement, singer
from armtrack.estimation.motion import LinearMotion
from armtrack.experiments.reproduce.seed000 import episode_rngs
from armtrack.experiments.tracking import (Group, PassThrough, PassThroughParams, TrackerSpec, TrackingSetup,
                                           initial_configuration, run_vision, simulate_groups)
from armtrack.experiments.tracking_bounds import TrueModelKF, affine_transition, true_motion
from armtrack.experiments.tracking_budget import BUDGET_PARTS, budget_summary, error_budget
from armtrack.experiments.tracking_models import select_motion
from armtrack.experiments.tracking_spec import VisionTrack
from armtrack.experiments.tracking_vision import INIT_GATE, _initiation, _joint_rates, _predictive_loglik, predict_pva
from armtrack.robot import kinematics as kin
from armtrack.robot.io import load_zoo
from armtrack.sensing import Imperfections, stereo_rig, triangulation_covariance
from armtrack.trajectory import make_target


@pytest.fixture(scope="module")
def aubo():
    return load_zoo("aubo_i5")


@pytest.fixture(scope="module")
def rig():
    return stereo_rig(frame_rate=30.0)


def _setup(robot, rig, target, imp, duration):
    q0 = initial_configuration(robot, target.sample([0.0]).p[0] + np.array([0.0, 0.0, 0.05]))
    return TrackingSetup(robot, rig, imp, duration, q0)


def test_oracle_budget_is_exact_and_bounded_by_the_taylor_remainder(aubo, rig):
    """Oracle fed the true state: estimate part 0, prediction part <= j tau^3 / 6, parts sum to the error."""
    tg = make_target("cosine")
    setup = _setup(aubo, rig, tg, Imperfections(sigma_px=0.5, latency_frames=2), 2.0)
    tf = setup.frame_times
    k = tg.sample(tf)
    truth = np.concatenate([k.p, k.v, k.a], -1)[:, None]
    gm, ge = episode_rngs([0])
    tr = run_vision(setup, TrackerSpec("oracle", "oracle"), k.p[:, None], gm, ge, truth=truth)
    g = Group("o", PassThrough, PassThroughParams(), np.arange(1))
    log, _, _ = simulate_groups(setup, tr, [g], dt=2e-3, log_every=5)
    p_log = tg.sample(log.t).p[:, None]
    parts = error_budget(aubo, tr, log.t, log.tool_pos, p_log, k.p[:, None])
    w = log.t >= 0.2
    summed = sum(parts[p] for p in BUDGET_PARTS)
    np.testing.assert_allclose(summed[w], parts["total"][w], atol=1e-14)
    assert np.all(parts["estimate"][w] == 0.0)
    jerk = 0.1 * (2 * np.pi / 5) ** 3                       # |p'''| of the default cosine target
    # longest horizon: latency (2 frames) + the blend from the previous frame's polynomial (< 2 frames)
    tau = 4.0 / 30.0
    assert np.abs(parts["prediction"][w]).max() <= 1.05 * jerk * tau ** 3 / 6
    s = budget_summary(parts, log.t, 1.0)
    assert s["servo"]["rmse_m"] < 1e-4                        # a C2 reference, exact model, no payload
    assert s["total"]["rmse_m"] <= s["sum_of_parts_m"] * (1 + 1e-12)


def test_true_motion_is_the_cosine_targets_exact_model():
    tg = make_target("cosine")
    A, b = true_motion(tg)
    k = tg.sample(np.array([0.7, 1.9]))
    Phi, beta = affine_transition(A, b, 1.2)
    np.testing.assert_allclose(Phi @ np.r_[k.p[0], k.v[0]] + beta, np.r_[k.p[1], k.v[1]], atol=1e-13)
    np.testing.assert_allclose((A @ np.r_[k.p[0], k.v[0]] + b)[3:], k.a[0], atol=1e-13)
    with pytest.raises(Exception, match="true linear motion"):
        true_motion(make_target("helix"))


def test_true_model_kf_equals_the_generic_kalman_filter():
    """With b = 0 the affine filter is a plain linear KF: compare with armtrack's KalmanFilter."""
    tg = make_target("cosine", origin=(0.0, -0.25, 0.2))     # e2 = x, origin x = 0: b = 0
    A, b = true_motion(tg)
    assert np.allclose(b, 0.0)
    dt, T, B = 1 / 30, 40, 3
    rng = np.random.default_rng(4)
    kf = TrueModelKF(A, b, dt, q_floor=1e-6)
    z = tg.sample(np.arange(T) * dt).p[:, None] + 2e-3 * rng.standard_normal((T, B, 3))
    R = np.tile(np.diag([4e-6, 1e-6, 2e-6]), (T, B, 1, 1))
    m0 = np.zeros((B, 6))
    m0[:, :3] = z[0]
    P0 = np.tile(np.diag([4e-6, 1e-6, 2e-6, 0.02, 0.02, 0.02]), (B, 1, 1))
    kf.init_rows(B, np.arange(B), m0, P0)
    fam = get_estimator("kf")
    prm = make_params("kf", LinearMotion(kf.Phi, kf.Q, dt), position_measurement(np.sqrt([4e-6, 1e-6, 2e-6]),
                                                                                 dim_x=6))
    st = fam.init(prm, None, m0, P0, batch=B)
    for k in range(1, T):
        kf.predict()
        kf.update(np.arange(B), z[k], R[k])
        est, st = fam.step(prm, st, z[k], None, R[k])
        np.testing.assert_allclose(kf.m, est.mean, rtol=0, atol=1e-12)
        np.testing.assert_allclose(kf.P, est.cov, rtol=1e-9, atol=1e-15)


def _track(K, B, n, rng, blend):
    z = lambda *s: rng.standard_normal(s)
    return VisionTrack(t=np.arange(K) / 30.0, t_capture=np.arange(K) / 30.0, fps=30.0, q_ref=z(K, B, n),
                       qd_ref=z(K, B, n), qdd_ref=z(K, B, n), p_est=z(K, B, 3), cov_est=np.zeros((K, B, 3, 3)),
                       p_cmd=z(K, B, 3), v_cmd=z(K, B, 3), a_cmd=z(K, B, 3), started=np.ones((K, B), bool),
                       valid=np.ones((K, B), bool), z_tri=z(K, B, 3), ik_residual=np.zeros((K, B)),
                       compute_s=np.zeros((K, B)), q0=z(B, n), blend=np.full(B, blend),
                       loglik=np.zeros((K, B)))


def test_blended_hold_is_twice_continuously_differentiable():
    tr = _track(6, 2, 3, np.random.default_rng(0), True)
    f = tr.reference().fn
    for k in range(1, 5):
        tk = k / 30.0
        a, b = f(np.array([tk - 1e-12])), f(np.array([tk + 1e-12]))      # s'' ~ 60 u / h^2: steep but continuous
        for x, y in zip(a, b):
            np.testing.assert_allclose(x, y, atol=1e-5)
    # the derivatives are those of the reference itself (central differences inside the frames)
    # inside the frames (the random tables jump by O(1) per frame, so the third derivative is steep at the edges)
    ts = (np.arange(1, 5)[:, None] / 30.0 + np.linspace(0.003, 0.030, 10)[None]).ravel()
    h = 1e-7
    q, qd, qdd = f(ts)
    qp, qdp, _ = f(ts + h)
    qm, qdm, _ = f(ts - h)
    np.testing.assert_allclose((qp - qm) / (2 * h), qd, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose((qdp - qdm) / (2 * h), qdd, rtol=1e-5, atol=1e-3)
    # without blending the last frame's polynomial is held (a jump at every frame)
    tj = _track(6, 2, 3, np.random.default_rng(0), False)
    a, b = tj.reference().fn(np.array([2 / 30 - 1e-9])), tj.reference().fn(np.array([2 / 30 + 1e-9]))
    assert np.abs(a[0] - b[0]).max() > 1e-3


def test_singer_prediction_matches_the_motion_models_transition():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((5, 9))
    for tau in (0.01, 0.1, 0.7):
        F = singer(tau, 1.5, 0.0).F
        p, v, a = predict_pva("singer", x, np.full(5, tau), 1.5)
        np.testing.assert_allclose(np.concatenate([p, v, a], -1), x @ F.T, atol=1e-13)
        from armtrack.estimation import constant_acceleration
        p, v, a = predict_pva("ca", x, np.full(5, tau))
        np.testing.assert_allclose(np.concatenate([p, v, a], -1), x @ constant_acceleration(tau, 0.0).F.T,
                                   atol=1e-13)


def test_joint_rates_give_the_tool_velocity_and_acceleration(aubo):
    q = np.array([[0.1, -0.4, 1.6, 0.4, 1.5, 0.2]])
    v = np.array([[0.05, -0.12, 0.03]])
    a = np.array([[0.3, 0.1, -0.2]])
    qd, qdd = _joint_rates(aubo, q, v, a, damping=1e-6)
    J = kin.jacobian(aubo, q)[0]
    np.testing.assert_allclose(J @ qd[0], np.r_[v[0], 0, 0, 0], atol=1e-9)
    Jd = kin.jacobian_dot(aubo, q, qd)[0]
    np.testing.assert_allclose(J @ qdd[0] + Jd @ qd[0], np.r_[a[0], 0, 0, 0], atol=1e-8)
    # finite differences of the tool position along q(t) = q + qd t + qdd t^2 / 2
    h = 1e-4
    pos = [kin.fkine(aubo, q + qd * t + 0.5 * qdd * t * t)[0, :3, 3] for t in (-h, 0.0, h)]
    np.testing.assert_allclose((pos[2] - pos[0]) / (2 * h), v[0], atol=1e-7)
    np.testing.assert_allclose((pos[2] - 2 * pos[1] + pos[0]) / h ** 2, a[0], atol=1e-4)


def test_two_point_initiation_rejects_a_wrong_first_match(rig):
    spec = TrackerSpec("t", "ukf")
    p_true = np.array([[0.45, -0.2, 0.2]])
    pend = {"p": np.full((1, 3), np.nan), "R": np.zeros((1, 3, 3)), "t": np.full(1, np.nan)}
    cand = np.ones(1, bool)
    # frame 1: a wrong stereo match, 30 mm off in depth; nothing to compare with: wait
    bad = p_true + np.array([[0.03, 0.0, 0.0]])
    go, _ = _initiation(spec, rig, 0.5, cand, bad, 0.0, pend)
    assert not go.any()
    # frame 2: a good point; it disagrees with the pending one beyond the gate: wait again
    good = p_true + np.array([[0.0, 0.002, 0.0]])
    go, _ = _initiation(spec, rig, 0.5, cand, p_true, 1 / 30, pend)
    assert not go.any()
    # frame 3: agrees with frame 2: start with the two-point difference
    go, (m0, C0) = _initiation(spec, rig, 0.5, cand, good, 2 / 30, pend)
    assert go.all()
    np.testing.assert_allclose(m0[0, :3], good[0])
    np.testing.assert_allclose(m0[0, 3:], (good[0] - p_true[0]) * 30, rtol=1e-12)
    R = triangulation_covariance(rig, good, 0.5)[0]
    np.testing.assert_allclose(C0[0, :3, 3:], R * 30, rtol=1e-12)
    assert INIT_GATE == pytest.approx(16.27, abs=0.01)
    # "single" starts at once from whatever it gets
    go, (m0, _) = _initiation(TrackerSpec("t", "ukf", initiation="single"), rig, 0.5, cand, bad, 0.0, pend)
    assert go.all() and np.allclose(m0[0, :3], bad[0])


def test_predictive_loglik_is_the_gaussian_density(rig):
    from armtrack.estimation import constant_velocity
    mot = constant_velocity(1 / 30, 0.01)
    rng = np.random.default_rng(3)
    mean = np.concatenate([np.tile([0.45, -0.2, 0.2], (3, 1)), 0.05 * rng.standard_normal((3, 3))], -1)
    A = rng.standard_normal((3, 6, 6)) * 1e-3
    cov = A @ A.transpose(0, 2, 1) + 1e-8 * np.eye(6)
    tri = mean[:, :3] + 1e-3 * rng.standard_normal((3, 3))
    rows = np.array([True, False, True])
    ll = _predictive_loglik(mot, mean, cov, tri, rows, rig, 0.5)
    assert np.isnan(ll[1])
    R = triangulation_covariance(rig, tri, 0.5)
    for b in (0, 2):
        m = mot.F @ mean[b]
        P = mot.F @ cov[b] @ mot.F.T + mot.Q
        ref = multivariate_normal(m[:3], P[:3, :3] + R[b]).logpdf(tri[b])
        assert ll[b] == pytest.approx(ref, rel=1e-10)


def test_model_choice_follows_the_motion(aubo, rig):
    """Held-out likelihood prefers CV for a straight sweep and CA for a strongly accelerating target."""
    grid = (("cv", 0.002, 1.0), ("ca", 0.3, 1.0))
    imp = Imperfections(sigma_px=0.5, latency_frames=0)
    for amp, want in ((0.0, "cv"), (0.1, "ca")):
        tg = make_target("cosine", amplitude=amp, omega=2 * np.pi / 1.5)
        setup = _setup(aubo, rig, tg, imp, 3.0)
        pc = np.repeat(tg.sample(setup.frame_times).p[:, None], 2, 1)
        best, tab = select_motion(setup, TrackerSpec("u", "ukf"), pc, [11, 12], grid, window_start=0.5)
        assert best.motion == want, tab


def test_track_management_holds_then_restarts_after_an_occlusion(aubo, rig):
    from armtrack.sensing import measure
    tg = make_target("cosine")
    imp = Imperfections(sigma_px=0.5, latency_frames=2, occlusion_rate=0.25, occlusion_s=1.0)
    setup = _setup(aubo, rig, tg, imp, 8.0)
    pc = tg.sample(setup.frame_times).p[:, None]
    seed = next(s for s in range(50) if measure(rig, pc, episode_rngs([s])[0], imp).occluded[40:200, 0].any())
    valid = measure(rig, pc, episode_rngs([seed])[0], imp).valid[:, 0]
    tr = run_vision(setup, TrackerSpec("u", "ukf", max_coast_s=0.5), pc, *episode_rngs([seed]))
    gaps = np.flatnonzero(np.diff(np.flatnonzero(valid)) > 16)          # > 0.5 s without a measurement
    assert gaps.size
    idx = np.flatnonzero(valid)
    for g in gaps:
        k0, k1 = idx[g], idx[g + 1]                                     # last frame before, first after
        hold = np.arange(k0 + 17, k1)
        assert np.allclose(tr.p_cmd[hold, 0], tr.p_cmd[hold[0], 0], atol=1e-12)   # the command holds
        assert np.all(tr.v_cmd[hold, 0] == 0.0)
        assert not tr.started[k1, 0] and tr.started[k1:k1 + 6, 0].any()      # a new track from two points
    # with an unlimited coast the track is never dropped
    tr2 = run_vision(setup, TrackerSpec("u", "ukf", max_coast_s=float("inf")), pc, *episode_rngs([seed]))
    first = np.flatnonzero(tr2.started[:, 0])[0]
    assert tr2.started[first:, 0].all()


def test_joint_servo_compiled_equals_the_grouped_numpy_servo(aubo, rig):
    """The trackers' servo in the compiled loop vs the same servo through GroupedController in NumPy."""
    from armtrack.experiments.tracking import GroupedParams, GroupedController, PositionServoParams
    from armtrack.experiments.tracking_control import JointServo
    from armtrack.robot import dynamics as _dyn
    from armtrack.sim import RigidBodyPlant, simulate
    tg = make_target("cosine")
    setup = _setup(aubo, rig, tg, Imperfections(sigma_px=0.5, latency_frames=2), 1.5)
    pc = np.repeat(tg.sample(setup.frame_times).p[:, None], 3, 1)
    tr = run_vision(setup, TrackerSpec("u", "ukf", motion="ca", q=0.003), pc, *episode_rngs([0, 1, 2]))
    plant = RigidBodyPlant(aubo, inertials=_dyn.inertials_of(aubo).with_payload(0.5))
    servo = PositionServoParams(omega=25.0, i_limit=0.01)
    kw = dict(q0=tr.q0, B=3, plant=plant, dt=2e-3, log_every=5)
    fused = simulate(aubo, JointServo, servo, tr.reference(), 1.5, fast=True, **kw)
    grouped = simulate(aubo, GroupedController, GroupedParams((Group("g", PassThrough, PassThroughParams(),
                                                                       np.arange(3), servo=servo),)),
                       tr.reference(), 1.5, fast=False, **kw)
    # two code paths (compiled scalar loop vs NumPy batch): rounding differences only
    np.testing.assert_allclose(fused.q, grouped.q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fused.tau, grouped.tau, rtol=1e-9, atol=1e-6)
    # and simulate_groups routes PassThrough groups to the compiled servo
    log, times, ticks = simulate_groups(setup, tr, [Group("g", PassThrough, PassThroughParams(), np.arange(3),
                                                          servo=servo)], dt=2e-3, log_every=5, plant=plant)
    np.testing.assert_allclose(log.q, fused.q, rtol=0, atol=1e-12)
    assert ticks == 751 and times[0] > 0
