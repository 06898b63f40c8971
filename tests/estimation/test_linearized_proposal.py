"""The linearised-optimal-proposal particle filter ("lpf") against independent
references: the Kalman-form proposal computed densely, the Kalman filter on a
linear-Gaussian problem, the EKF on stereo pixels; batching, missing frames,
robust likelihoods, bad input and the registry."""

import numpy as np
import pytest
from _est_problem import cv_problem, simulate
from scipy.stats import multivariate_normal as mvn

from armtrack.errors import InputError
from armtrack.estimation import (
    ESTIMATORS,
    BootstrapPF,
    KalmanFilter,
    KalmanParams,
    LinearizedProposalPF,
    LogLikelihoodMeasurement,
    LPFParams,
    PFParams,
    Tracker,
    constant_acceleration,
    constant_velocity,
    get_estimator,
    make_params,
    position_measurement,
    run_filter,
)
from armtrack.estimation.proposal import linearized_proposal
from armtrack.sensing import Imperfections, StereoPixelLikelihood, measure, stereo_rig
from armtrack.trajectory import make_target

LPF = LinearizedProposalPF
RIG = stereo_rig(frame_rate=30.0)
DT = 1.0 / 30.0


# ---------------------------------------------------------------- dense reference


def _kalman_form(xb, z, H, hx, Q, R):
    """Textbook proposal moments for one particle (explicit inverses; reference only)."""
    S = H @ Q @ H.T + R
    K = Q @ H.T @ np.linalg.inv(S)
    m = xb + K @ (z - hx)
    Sig = (np.eye(len(xb)) - K @ H) @ Q
    return m, 0.5 * (Sig + Sig.T), S


def _stereo_particles(d, B=2, N=4, seed=0, spread=(1e-3, 0.05, 0.1)):
    rng = np.random.default_rng(seed)
    x0 = np.r_[0.45, -0.25, 0.3, 0.05, 0.1, 0.0, 0.1, 0.0, 0.0][:d]
    sd = np.r_[[spread[0]] * 3, [spread[1]] * 3, [spread[2]] * 3][:d]
    return x0 + rng.standard_normal((B, N, d)) * sd, rng


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_proposal_equals_dense_kalman_form(model):
    """Draw = m_i + Sigma_i^(1/2) e_i and log-ratio = log N(x'; xb, Q) - log N(x'; m, Sigma)."""
    motion = constant_velocity(DT, 5.0) if model == "cv" else constant_acceleration(DT, 100.0)
    d = motion.dim
    lik = StereoPixelLikelihood(RIG, sigma_px=0.5, dim_x=d)
    p = LPFParams(motion, lik, n_particles=4)
    xb, rng = _stereo_particles(d)
    z = lik.h(xb[:, 0]) + 3.0 * rng.standard_normal((2, 4))
    e = rng.standard_normal(xb.shape)
    xn, lr = linearized_proposal(p, xb, z, e)
    R = 0.25 * np.eye(4)
    for b in range(2):
        for i in range(4):
            m, Sig, _ = _kalman_form(xb[b, i], z[b], lik.jacobian(xb[b, i]), lik.h(xb[b, i]), motion.Q, R)
            dv = xn[b, i] - m
            # Mahalanobis of the draw under N(m, Sigma) is |e|^2: x' = m + A e with A A^T = Sigma.
            np.testing.assert_allclose(dv @ np.linalg.solve(Sig, dv), e[b, i] @ e[b, i], rtol=1e-6)
            ref = mvn(xb[b, i], motion.Q).logpdf(xn[b, i]) - mvn(m, Sig).logpdf(xn[b, i])
            np.testing.assert_allclose(lr[b, i], ref, rtol=1e-6, atol=1e-5)


def test_proposal_moments_by_sampling():
    """Many draws from one parent: empirical mean/cov match (m, Sigma) of the Kalman form."""
    motion = constant_velocity(DT, 5.0)
    lik = StereoPixelLikelihood(RIG, sigma_px=0.5, dim_x=6)
    p = LPFParams(motion, lik, n_particles=1)
    xb, rng = _stereo_particles(6, B=1, N=1)
    z = lik.h(xb[:, 0]) + np.array([[4.0, -3.0, 5.0, -2.0]])
    M = 40_000
    xs, _ = linearized_proposal(p, np.repeat(xb, M, axis=1), z, rng.standard_normal((1, M, 6)))
    m, Sig, _ = _kalman_form(xb[0, 0], z[0], lik.jacobian(xb[0, 0]), lik.h(xb[0, 0]), motion.Q, 0.25 * np.eye(4))
    se = np.sqrt(np.diag(Sig) / M)
    assert np.all(np.abs(xs[0].mean(axis=0) - m) < 4 * se)
    sd = np.sqrt(np.diag(Sig))
    # Standardized: entries have a sampling sd of about 1 / sqrt(M) = 0.005.
    np.testing.assert_allclose((np.cov(xs[0].T) - Sig) / np.outer(sd, sd), 0.0, atol=0.03)
    # The test has power: the proposal is far from the prior N(xb, Q) at this accuracy.
    assert np.max(np.abs(m - xb[0, 0]) / se) > 50
    assert np.trace(Sig[:3, :3]) < 0.2 * np.trace(motion.Q[:3, :3])


def test_linear_gaussian_weight_is_the_predictive_likelihood():
    """Linear-Gaussian: the proposal is the exact optimal one, so the weight increment
    log p(z | x') + log-ratio is log N(z; H F x, H Q H^T + R) whatever the draw."""
    motion, meas, m0, P0 = cv_problem()
    p = LPFParams(motion, meas, n_particles=50)
    rng = np.random.default_rng(3)
    x = m0 + rng.standard_normal((2, 50, 6)) @ np.linalg.cholesky(P0).T
    xb = motion.propagate(x)
    z = np.array([[0.41, 0.0, 0.3], [0.39, 0.01, 0.29]])
    xn, lr = linearized_proposal(p, xb, z, rng.standard_normal(xb.shape))
    inc = meas.log_likelihood(xn, z) + lr
    S = meas.H @ motion.Q @ meas.H.T + meas.R
    ref = np.array([[mvn(meas.H @ xb[b, i], S).logpdf(z[b]) for i in range(50)] for b in range(2)])
    np.testing.assert_allclose(inc, ref, rtol=1e-10, atol=1e-8)


def test_robust_model_proposes_with_sigma_px_and_r_inflation():
    """The mixture / Student-t models propose with R = sigma_px^2 I (times r_inflation)."""
    motion = constant_velocity(DT, 5.0)
    xb, rng = _stereo_particles(6, B=2, N=6)
    gauss = StereoPixelLikelihood(RIG, sigma_px=0.5, dim_x=6)
    z = gauss.h(xb[:, 0]) + rng.standard_normal((2, 4))
    e = rng.standard_normal(xb.shape)
    ref = linearized_proposal(LPFParams(motion, gauss), xb, z, e)
    for robust in ("mixture", "student_t"):
        lik = StereoPixelLikelihood(RIG, sigma_px=0.5, robust=robust, dim_x=6)
        got = linearized_proposal(LPFParams(motion, lik, gate=np.inf), xb, z, e)
        np.testing.assert_allclose(got[0], ref[0], rtol=0, atol=1e-15)
        np.testing.assert_allclose(got[1], ref[1], rtol=1e-12, atol=1e-12)
    wide = StereoPixelLikelihood(RIG, sigma_px=1.0, dim_x=6)
    a = linearized_proposal(LPFParams(motion, wide), xb, z, e)
    b = linearized_proposal(LPFParams(motion, gauss, r_inflation=4.0), xb, z, e)
    np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(a[1], b[1], rtol=1e-12, atol=1e-12)


def test_gate_drops_an_outlier_camera_from_the_proposal():
    """A gross outlier in the right image: with a robust likelihood the proposal uses the
    left camera only (dense reference with H, R restricted to the left rows)."""
    motion = constant_velocity(DT, 5.0)
    lik = StereoPixelLikelihood(RIG, sigma_px=0.5, robust="mixture", dim_x=6)
    xb, rng = _stereo_particles(6, B=1, N=3, spread=(1e-4, 0.01, 0.0))
    z = lik.h(xb[:, 0]) + 0.5 * rng.standard_normal((1, 4))
    z[0, 2:] += [300.0, -200.0]  # right-camera outlier
    e = rng.standard_normal(xb.shape)
    xn, lr = linearized_proposal(LPFParams(motion, lik), xb, z, e)
    for i in range(3):
        H, hx = lik.jacobian(xb[0, i])[:2], lik.h(xb[0, i])[:2]
        m, Sig, _ = _kalman_form(xb[0, i], z[0, :2], H, hx, motion.Q, 0.25 * np.eye(2))
        dv = xn[0, i] - m
        np.testing.assert_allclose(dv @ np.linalg.solve(Sig, dv), e[0, i] @ e[0, i], rtol=1e-6)
        ref = mvn(xb[0, i], motion.Q).logpdf(xn[0, i]) - mvn(m, Sig).logpdf(xn[0, i])
        np.testing.assert_allclose(lr[0, i], ref, rtol=1e-6, atol=1e-5)
    # Without the gate the outlier drags the particles far from the truth (the left camera's
    # ray and the prediction agree to a few mm).
    xn2, _ = linearized_proposal(LPFParams(motion, lik, gate=np.inf), xb, z, e)
    moved = lambda xs: np.linalg.norm(xs[0, :, :3] - xb[0, :, :3], axis=-1)  # noqa: E731
    assert moved(xn2).min() > 5 * moved(xn).max(), (moved(xn2), moved(xn))


def test_particle_behind_a_camera_gets_the_prior_proposal():
    motion = constant_velocity(DT, 5.0)
    lik = StereoPixelLikelihood(RIG, sigma_px=0.5, dim_x=6)
    xb, rng = _stereo_particles(6, B=1, N=3)
    eye = RIG.left.center
    xb[0, 1, :3] = eye + 2.0 * (eye - np.array([0.45, -0.25, 0.3]))  # behind the rig
    z = lik.h(xb[:, 0])
    e = rng.standard_normal(xb.shape)
    xn, lr = linearized_proposal(LPFParams(motion, lik), xb, z, e)
    assert np.all(np.isfinite(xn)) and np.all(np.isfinite(lr))
    np.testing.assert_allclose(xn[0, 1], xb[0, 1] + motion.Q_sqrt @ e[0, 1], rtol=0, atol=1e-15)
    assert lr[0, 1] == 0.0


# ---------------------------------------------------------------- linear-Gaussian against the KF


def _steady_prior(motion, meas, m0, P0, steps=40):
    """The KF covariance after ``steps`` updates: a prior matched to the problem's resolution."""
    st = KalmanFilter.init(KalmanParams(motion, meas), None, m0, P0)
    z = (meas.H @ m0)[None]
    for _ in range(steps):
        _, st = KalmanFilter.step(KalmanParams(motion, meas), st, z)
    return st.cov[0]


def test_linear_gaussian_matches_kalman_filter():
    """Position measured with 2 mm noise, CV: mean over 20 independent runs (N = 4000) is
    within 4 standard errors of the KF mean at every step and component, and the
    covariance (averaged over the runs) matches the KF's to 10 %."""
    motion, meas, m0, P0 = cv_problem()
    P0 = _steady_prior(motion, meas, m0, P0)
    T, R_ = 20, 20
    _, zs = simulate(motion, meas, m0, P0, T, 1, np.random.default_rng(2024))
    kf_m, kf_c, _ = run_filter(KalmanFilter, KalmanParams(motion, meas), None, m0, P0, zs)
    p = make_params("lpf", motion, meas, n_particles=4000)
    reps = [np.random.default_rng(100 + r) for r in range(R_)]
    means, covs, st = run_filter(LPF, p, reps, m0, P0, np.repeat(zs, R_, axis=1))
    assert not st.n_degenerate.any()
    se = means.std(axis=1, ddof=1) / np.sqrt(R_)  # (T, d)
    err = means.mean(axis=1) - kf_m[:, 0]
    sd_kf = np.sqrt(np.diagonal(kf_c[:, 0], axis1=-2, axis2=-1))
    assert np.all(se < 0.1 * sd_kf)  # the check is sharp: MC error << posterior sd
    zs_ = err / se
    assert np.all(np.abs(zs_) < 4), np.abs(zs_).max()
    assert np.mean(zs_**2) < 2.0  # ~1.1 for t(19) errors; a bias would inflate it
    ratio = np.diagonal(covs.mean(axis=1), axis1=-2, axis2=-1) / sd_kf**2
    np.testing.assert_allclose(ratio, 1.0, atol=0.1)


def test_ess_far_higher_than_sir_on_a_sharp_measurement():
    """0.2 mm position noise against 0.8 mm of process noise per step: the SIR's prior
    proposal puts almost every particle where the likelihood is negligible."""
    motion, _, m0, P0 = cv_problem()
    meas = position_measurement(0.0002, dim_x=6)
    P0 = _steady_prior(motion, meas, m0, P0)
    T, B = 20, 4
    _, zs = simulate(motion, meas, m0, P0, T, B, np.random.default_rng(7))
    ess = {}
    for name in ("lpf", "sir"):
        fam, p = get_estimator(name), make_params(name, motion, meas, n_particles=2000)
        rng = [np.random.default_rng(10 + b) for b in range(B)]
        st = fam.init(p, rng, m0, P0, batch=B)
        out = []
        for k in range(T):
            _, st = fam.step(p, st, zs[k], rng)
            out.append(st.ess)
        ess[name] = np.array(out)  # (T, B), after each update, before resampling
    assert np.median(ess["lpf"]) > 5 * np.median(ess["sir"]), (np.median(ess["lpf"]), np.median(ess["sir"]))
    assert np.all(np.median(ess["lpf"], axis=1) > 2 * np.median(ess["sir"], axis=1))


# ---------------------------------------------------------------- stereo pixels


def _stereo_episode(model, q, B, T=90, p_outlier=0.0, seed0=100):
    motion = constant_velocity(DT, q) if model == "cv" else constant_acceleration(DT, q)
    d = motion.dim
    kin = make_target("cosine").sample(RIG.frame_times(T + 1))
    p = np.asarray(kin.p)
    x0 = np.concatenate([p[0], kin.v[0], kin.a[0]])[:d]
    P0 = np.diag(np.r_[[2e-3**2] * 3, [0.1**2] * 3, [0.3**2] * 3][:d])
    meas = measure(RIG, np.repeat(p[1:, None], B, axis=1), [np.random.default_rng(seed0 + b) for b in range(B)],
                   Imperfections(sigma_px=0.5, p_outlier=p_outlier))
    return motion, x0, P0, p[1:], meas.z.copy()


def _rms_mm(means, truth):
    err = np.linalg.norm(means[..., :3] - truth[:, None], axis=-1)  # (T, B)
    return 1e3 * np.sqrt(np.mean(err**2, axis=0))


def _run(name, motion, lik, x0, P0, z, N=1000, seed0=0):
    B = z.shape[1]
    opts = {} if name in ("ekf", "ukf") else dict(n_particles=N)
    p = make_params(name, motion, lik, **opts)
    rng = [np.random.default_rng(seed0 + b) for b in range(B)]
    means, _, st = run_filter(get_estimator(name), p, rng, x0, P0, z)
    return means, st


@pytest.mark.parametrize("variant", ["gaussian", "mixture_outliers", "every_other_frame_missing"])
def test_stereo_tracks_where_the_sir_breaks(variant):
    """Stereo pixels (0.5 px), cosine target, CV with q = 5 m^2/s^3 (0.8 mm of process noise
    per frame against 0.14 mm lateral resolution): the prior proposal of the SIR wastes its
    particles and loses the target; the LPF stays at the EKF's accuracy in every episode.

    Measured (these 5 episodes, N = 1000, RMS position error over 90 frames):
    Gaussian: LPF 2.1-2.4 mm, EKF 2.1-2.3 mm, SIR 14-22 mm (905 mm in one episode);
    mixture likelihood, 5 % outliers: LPF 2.5-2.9 mm, SIR 1.1-3.7 m (the EKF diverges);
    every other frame missing: LPF 3.4-4.1 mm, EKF 2.7-3.8 mm, SIR 0.2-1.8 m.
    """
    B = 5
    outl = 0.05 if variant == "mixture_outliers" else 0.0
    motion, x0, P0, truth, z = _stereo_episode("cv", 5.0, B, p_outlier=outl)
    if variant == "every_other_frame_missing":
        z[1::2] = np.nan
    robust = "mixture" if outl else "gaussian"
    lik = StereoPixelLikelihood(RIG, sigma_px=0.5, robust=robust, p_outlier=0.05, dim_x=6)
    m_lpf, st = _run("lpf", motion, lik, x0, P0, z)
    m_sir, _ = _run("sir", motion, lik, x0, P0, z)
    rms_lpf, rms_sir = _rms_mm(m_lpf, truth), _rms_mm(m_sir, truth)
    assert not st.n_degenerate.any()
    limit = 5.0 if variant == "every_other_frame_missing" else 3.0
    assert np.all(rms_lpf < limit), rms_lpf
    assert np.all(rms_sir > 3 * rms_lpf), (rms_sir, rms_lpf)
    if not outl:  # the EKF is an independent reference without outliers
        m_ekf, _ = _run("ekf", motion, StereoPixelLikelihood(RIG, sigma_px=0.5, dim_x=6), x0, P0, z)
        rms_ekf = _rms_mm(m_ekf, truth)
        assert np.all(rms_lpf < 1.35 * rms_ekf), (rms_lpf, rms_ekf)


def test_ca_q0003_proposal_is_the_prior():
    """Why the LPF does not rescue the CA model with q = 0.003 m^2/s^5: its process noise is
    2.5 um of position per frame (0.006 px) against 0.5 px of pixel noise, so the
    linearised optimal proposal is the transition prior to 1e-4 (K H ~ 1e-4): it cannot
    correct a particle whose velocity/acceleration is off.  The SIR's failure there is
    sample impoverishment in (v, a), not a blind proposal."""
    motion = constant_acceleration(DT, 0.003)
    lik = StereoPixelLikelihood(RIG, sigma_px=0.5, dim_x=9)
    x = np.r_[0.45, -0.25, 0.2, 0.05, 0.1, 0.0, 0.1, 0.0, 0.0]
    H = lik.jacobian(x)
    _, _, S = _kalman_form(x, lik.h(x), H, lik.h(x), motion.Q, 0.25 * np.eye(4))
    KH = motion.Q @ H.T @ np.linalg.solve(S, H)
    assert np.abs(np.linalg.eigvals(KH)).max() < 1e-3


@pytest.mark.xfail(strict=True, reason="CA q = 0.003 from a 2 mm / 0.1 m/s / 0.3 m/s^2 prior: the proposal "
                   "is the prior (see test_ca_q0003_proposal_is_the_prior); SIR and LPF both lose the "
                   "target (measured: both 0.16-1.14 m RMS over 90 frames, every update degenerate "
                   "from frame ~5 on; the EKF: 1.1-1.6 mm)")
def test_ca_q0003_stereo_tracks():
    motion, x0, P0, truth, z = _stereo_episode("ca", 0.003, 5)
    m_lpf, _ = _run("lpf", motion, StereoPixelLikelihood(RIG, sigma_px=0.5, dim_x=9), x0, P0, z)
    assert np.all(_rms_mm(m_lpf, truth) < 3.0)


# ---------------------------------------------------------------- batching, missing rows, degeneracy


def test_batch_equals_single_and_deterministic():
    motion, x0, P0, truth, z = _stereo_episode("cv", 5.0, 3, T=15, p_outlier=0.05)
    z[3:6, 1] = np.nan
    z[9, :] = np.nan
    lik = StereoPixelLikelihood(RIG, sigma_px=0.5, robust="mixture", p_outlier=0.05, dim_x=6)
    p = LPFParams(motion, lik, n_particles=300)
    seeds = [11, 12, 13]
    batched, bcov, bst = run_filter(LPF, p, [np.random.default_rng(s) for s in seeds], x0, P0, z)
    assert bst.n_resampled.min() > 0
    for b, s in enumerate(seeds):
        single, scov, _ = run_filter(LPF, p, np.random.default_rng(s), x0, P0, z[:, b : b + 1])
        np.testing.assert_allclose(batched[:, b : b + 1], single, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(bcov[:, b : b + 1], scov, rtol=1e-8, atol=1e-18)
    again, _, _ = run_filter(LPF, p, [np.random.default_rng(s) for s in seeds], x0, P0, z)
    np.testing.assert_array_equal(again, batched)
    other, _, _ = run_filter(LPF, p, [np.random.default_rng(s + 1) for s in seeds], x0, P0, z)
    assert not np.array_equal(other, batched)


def test_missing_measurement_is_the_sir_transition():
    """A NaN row: x' ~ N(F x, Q) with the SIR's normals, weights unchanged (bit for bit)."""
    motion, meas, m0, P0 = cv_problem()
    rng = np.random.default_rng(5)
    p_sir = PFParams(motion, meas, n_particles=200, ess_threshold=0.0)
    st = BootstrapPF.init(p_sir, rng, m0, P0, batch=2)
    _, st = BootstrapPF.step(p_sir, st, (meas.H @ m0)[None].repeat(2, 0), rng)  # non-uniform weights
    z = np.full((2, 3), np.nan)
    est_l, new_l = LPF.step(LPFParams(motion, meas, n_particles=200, ess_threshold=0.0), st, z,
                            np.random.default_rng(9))
    est_s, new_s = BootstrapPF.step(p_sir, st, z, np.random.default_rng(9))
    np.testing.assert_array_equal(new_l.particles, new_s.particles)
    np.testing.assert_array_equal(new_l.logw, new_s.logw)
    np.testing.assert_array_equal(est_l.mean, est_s.mean)
    assert np.ptp(st.logw) > 0 and np.all(new_l.ess < 200)
    # One episode observed, one missing: the missing one is still the plain transition.
    p = LPFParams(motion, meas, n_particles=200, ess_threshold=0.0)
    rng = [np.random.default_rng(1), np.random.default_rng(2)]
    st = LPF.init(p, rng, m0, P0, batch=2)
    z = np.array([[0.4, 0.0, 0.3], [np.nan] * 3])
    _, st2 = LPF.step(p, st, z, rng)
    rng_b = np.random.default_rng(2)
    BootstrapPF.init(p, rng_b, m0, P0, batch=1)  # the same draws as episode 1's init
    x_ref = motion.sample(st.particles[1:], rng_b)
    np.testing.assert_allclose(st2.particles[1:], x_ref, rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(st2.logw[1], st.logw[1])
    assert not np.allclose(st2.logw[0], st.logw[0])


def test_degenerate_measurement_is_ignored_never_nan():
    motion, meas, m0, P0 = cv_problem()
    p = LPFParams(motion, meas, n_particles=300)
    rng = np.random.default_rng(3)
    st = LPF.init(p, rng, m0, P0, batch=2)
    z = np.array([m0[:3] + 1000.0, m0[:3]])  # episode 0: 1 km away at 2 mm
    est, st2 = LPF.step(p, st, z, rng)
    assert st2.degenerate.tolist() == [True, False] and st2.n_degenerate.tolist() == [1, 0]
    assert np.all(np.isfinite(est.mean)) and np.all(np.isfinite(est.cov))
    np.testing.assert_array_equal(st2.logw[0], st.logw[0])
    # The ignored measurement: the prediction (F m0, up to the Monte Carlo error).
    se = np.sqrt(np.diag(motion.F @ P0 @ motion.F.T + motion.Q) / 300)
    assert np.all(np.abs(est.mean[0] - motion.F @ m0) < 5 * se)
    for _ in range(3):
        est, st2 = LPF.step(p, st2, z[1:].repeat(2, 0), rng)
        assert np.all(np.isfinite(est.mean))


def test_per_step_R_is_used():
    """A per-step R (B, m, m) equals a measurement model built with that R."""
    motion, meas, m0, P0 = cv_problem()
    R = np.diag([1e-6, 4e-6, 9e-6])
    _, zs = simulate(motion, meas, m0, P0, 5, 2, np.random.default_rng(0))
    p1 = LPFParams(motion, meas, n_particles=200)
    p2 = LPFParams(motion, position_measurement(np.sqrt(np.diag(R)), dim_x=6), n_particles=200)
    a, _, _ = run_filter(LPF, p1, np.random.default_rng(4), m0, P0, zs, R=np.broadcast_to(R, (5, 2, 3, 3)))
    b, _, _ = run_filter(LPF, p2, np.random.default_rng(4), m0, P0, zs)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


# ---------------------------------------------------------------- bad input


def test_bad_input_raises_input_error():
    motion, meas, m0, P0 = cv_problem()
    p = LPFParams(motion, meas, n_particles=50)
    rng = np.random.default_rng(0)
    st = LPF.init(p, rng, m0, P0, batch=2)
    z = np.zeros((2, 3))
    with pytest.raises(InputError, match="measurement must have shape"):
        LPF.step(p, st, np.zeros((2, 4)), rng)
    with pytest.raises(InputError, match="inf"):
        LPF.step(p, st, np.full((2, 3), np.inf), rng)
    with pytest.raises(InputError, match=r"R must have shape"):
        LPF.step(p, st, z, rng, R=np.eye(4))
    with pytest.raises(InputError, match=r"R must have shape"):
        LPF.step(p, st, z, rng, R=np.broadcast_to(np.eye(3), (3, 3, 3)))
    with pytest.raises(InputError, match="finite"):
        LPF.step(p, st, z, rng, R=np.diag([1e-6, np.nan, 1e-6]))
    with pytest.raises(InputError, match="positive definite"):
        LPF.step(p, st, z, rng, R=-np.eye(3))
    with pytest.raises(InputError, match="prior mean"):
        LPF.init(p, rng, np.zeros(5), P0)
    with pytest.raises(InputError, match="Generator"):
        LPF.init(p, 42, m0, P0)
    stereo = StereoPixelLikelihood(RIG, sigma_px=0.5, robust="mixture", dim_x=6)
    ps = LPFParams(constant_velocity(DT, 5.0), stereo, n_particles=20)
    sts = LPF.init(ps, rng, np.r_[0.45, -0.25, 0.2, 0, 0, 0], np.eye(6) * 1e-6, batch=2)
    with pytest.raises(InputError, match="R must be finite"):
        LPF.step(ps, sts, np.zeros((2, 4)), rng, R=np.full((4, 4), np.inf))
    with pytest.raises(InputError, match=r"R must have shape"):
        LPF.step(ps, sts, np.zeros((2, 4)), rng, R=np.eye(3))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_particles=0), "n_particles"),
        (dict(r_inflation=0.0), "r_inflation"),
        (dict(r_inflation=np.nan), "r_inflation"),
        (dict(r_inflation="big"), "r_inflation"),
        (dict(gate=-1.0), "gate"),
        (dict(gate=np.nan), "gate"),
        (dict(backend="numba"), "numpy backend"),
        (dict(noise="counter"), "generator"),
        (dict(resampler="fancy"), "valid names"),
        (dict(ess_threshold=2.0), "ess_threshold"),
    ],
)
def test_param_validation(kwargs, match):
    motion, meas, _, _ = cv_problem()
    with pytest.raises(InputError, match=match):
        LPFParams(motion, meas, **kwargs)


def test_models_the_proposal_cannot_use():
    motion, meas, _, _ = cv_problem()
    ll_only = LogLikelihoodMeasurement(lambda x, z, R: np.zeros(x.shape[:2]), 3)
    with pytest.raises(InputError, match="h\\(x\\) and jacobian"):
        LPFParams(motion, ll_only)
    with pytest.raises(InputError, match="9-D state"):
        LPFParams(motion, position_measurement(0.01, dim_x=9))

    class Duck:  # a motion model with propagate/sample but no F and Q
        dim = 6
        propagate = staticmethod(lambda x: x)
        sample = staticmethod(lambda x, rng: x)

    with pytest.raises(InputError, match="LinearMotion"):
        LPFParams(Duck(), meas)

    class BadJacobian:
        dim_z, dim_x = 3, 6
        R = meas.R
        h = staticmethod(meas.h)
        jacobian = staticmethod(lambda x: np.zeros(np.shape(x)[:-1] + (3, 5)))
        covariance = staticmethod(meas.covariance)
        log_likelihood = staticmethod(meas.log_likelihood)

    p = LPFParams(motion, BadJacobian(), n_particles=10)
    rng = np.random.default_rng(0)
    st = LPF.init(p, rng, np.zeros(6), np.eye(6) * 1e-4)
    with pytest.raises(InputError, match="jacobian"):
        LPF.step(p, st, np.zeros((1, 3)), rng)


# ---------------------------------------------------------------- registry


def test_registry():
    motion, meas, m0, P0 = cv_problem()
    assert "lpf" in ESTIMATORS and get_estimator("lpf") is LinearizedProposalPF
    p = make_params("lpf", motion, meas, n_particles=300, r_inflation=2.0, resampler="residual")
    assert isinstance(p, LPFParams) and p.n_particles == 300 and p.r_inflation == 2.0
    with pytest.raises(InputError, match="valid options") as err:
        make_params("lpf", motion, meas, n_particle=3)
    assert "r_inflation" in str(err.value) and "n_particles" in str(err.value)
    with pytest.raises(InputError, match="valid names") as err:
        get_estimator("lpff")
    assert "lpf" in str(err.value)
    tr = Tracker("lpf", p, m0, P0, seed=7)
    first = [tr.step(m0[None, :3]).mean for _ in range(3)]
    tr.reset(7)
    np.testing.assert_array_equal(np.stack(first), np.stack([tr.step(m0[None, :3]).mean for _ in range(3)]))


def test_conformance_suite(monkeypatch):
    """The registry-wide conformance checks, run on "lpf" (its SMALL options supplied here)."""
    import test_estimator_conformance as conf

    monkeypatch.setitem(conf.SMALL, "lpf", dict(n_particles=200))
    conf.test_conformance("lpf")
