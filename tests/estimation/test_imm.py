"""Interacting Multiple Model estimator: against the KF, an exact Bayes model
posterior, a hand-rolled textbook reference, a manoeuvring target, bad input,
batch against loop, and the estimator conformance suite."""

import numpy as np
import pytest
from _est_problem import DT, SIGMA, cv_problem, simulate
from scipy.stats import multivariate_normal as mvn

from armtrack.errors import InputError
from armtrack.estimation import (
    ESTIMATORS,
    ExtendedKalmanFilter,
    IMMParams,
    IMMState,
    InteractingMultipleModel,
    KalmanFilter,
    KalmanParams,
    LinearMotion,
    constant_acceleration,
    constant_velocity,
    get_estimator,
    imm_loglik,
    make_params,
    mode_probabilities,
    position_measurement,
    run_filter,
)
from armtrack.estimation.base import GaussianMeasurement

IMM = InteractingMultipleModel


def _run_imm(p, m0, P0, zs, Rs=None, batch=None):
    """Per-step combined estimates, mode probabilities and log-likelihoods, each (T, B, ...)."""
    st = IMM.init(p, None, m0, P0, batch=batch if batch is not None else zs.shape[1])
    means, covs, mus, lls, states = [], [], [], [], []
    for k in range(zs.shape[0]):
        est, st = IMM.step(p, st, zs[k], None, None if Rs is None else Rs[k])
        means.append(est.mean)
        covs.append(est.cov)
        mus.append(mode_probabilities(st))
        lls.append(imm_loglik(st))
        states.append(st)
    return np.stack(means), np.stack(covs), np.stack(mus), np.stack(lls), states


def _kf_innovation_loglik(params, pred, z):
    """log N(z; H m^-, H P^- H^T + R) per episode from a KF prediction; 0 for a NaN row (scipy, not the IMM)."""
    H, R = params.measurement.H, params.measurement.R
    out = np.zeros(len(z))
    for b in range(len(z)):
        if np.isnan(z[b]).any():
            continue
        out[b] = mvn(H @ pred.mean[b], H @ pred.cov[b] @ H.T + R).logpdf(z[b])
    return out


def _gapped_cv_data(T=80, B=3, seed=0):
    motion, meas, m0, P0 = cv_problem()
    xs, zs = simulate(motion, meas, m0, P0, T, B, np.random.default_rng(seed))
    zs = zs.copy()
    zs[10:16, 1] = np.nan  # a gap in one episode
    zs[40] = np.nan  # a gap in all
    zs[55, 2] = np.nan
    return motion, meas, m0, P0, xs, zs


# ---------------------------------------------------------------- 1. identical models = KF


@pytest.mark.two_paths
def test_identical_models_equal_the_kalman_filter():
    motion, meas, m0, P0, xs, zs = _gapped_cv_data()
    B = zs.shape[1]
    kp = KalmanParams(motion, meas)
    Pi = np.array([[0.7, 0.3], [0.45, 0.55]])
    mu0 = np.array([0.2, 0.8])
    p = IMMParams(models=(motion, motion), measurement=meas, Pi=Pi, mu0=mu0)
    means, covs, mus, lls, _ = _run_imm(p, m0, P0, zs)
    st = KalmanFilter.init(kp, None, m0, P0, batch=B)
    mu_chain = mu0.copy()
    for k in range(zs.shape[0]):
        pred = KalmanFilter.predict(kp, st)
        ll_ref = _kf_innovation_loglik(kp, pred, zs[k])
        est, st = KalmanFilter.update(kp, pred, zs[k])
        np.testing.assert_allclose(means[k], est.mean, rtol=0, atol=1e-10)
        np.testing.assert_allclose(covs[k], est.cov, rtol=1e-10, atol=1e-18)
        # Identical likelihoods cancel: the mode probabilities follow the Markov chain alone.
        mu_chain = mu_chain @ Pi
        np.testing.assert_allclose(mus[k], np.broadcast_to(mu_chain, (B, 2)), rtol=0, atol=1e-12)
        np.testing.assert_allclose(lls[k], ll_ref, rtol=1e-10, atol=1e-9)
    assert np.all(lls[40] == 0.0) and lls[12, 1] == 0.0 and lls[12, 0] != 0.0


def test_identical_models_equal_the_ekf_on_stereo_pixels():
    """The linearised (EKF-style) update with a nonlinear measurement exposing ``jacobian``."""
    from armtrack.sensing import Imperfections, StereoPixelLikelihood, measure, stereo_rig
    from armtrack.trajectory import make_target

    rig = stereo_rig(frame_rate=30.0)
    kin = make_target("cosine").sample(rig.frame_times(41))
    p = np.asarray(kin.p)
    B = 2
    z = measure(rig, np.repeat(p[1:, None], B, axis=1), [np.random.default_rng(5 + b) for b in range(B)],
                Imperfections(sigma_px=0.5)).z.copy()
    z[7:10, 0] = np.nan
    motion = constant_velocity(rig.dt, 0.5)
    lik = StereoPixelLikelihood(rig, sigma_px=0.5, dim_x=6)
    x0 = np.concatenate([p[0], kin.v[0]])
    P0 = np.diag([2e-3**2] * 3 + [0.1**2] * 3)
    ekf = run_filter(ExtendedKalmanFilter, KalmanParams(motion, lik), None, x0, P0, z)
    ip = IMMParams(models=(motion, motion), measurement=lik, Pi=[[0.9, 0.1], [0.2, 0.8]])
    imm = run_filter(IMM, ip, None, x0, P0, z)
    np.testing.assert_allclose(imm[0], ekf[0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(imm[1], ekf[1], rtol=1e-9, atol=1e-16)


# ---------------------------------------------------------------- 2. Pi = I: Bayes model posterior


def test_no_switching_gives_the_bayes_model_posterior():
    """Pi = I: two independent KFs (CV in its own 6-D space, CA in 9-D); posterior from their likelihoods."""
    T, B = 60, 4
    sigma = 0.01  # a noisy sensor, so that the posterior stays undecided for a while
    truth_motion = constant_velocity(DT, 0.5)
    meas6 = position_measurement(sigma, dim_x=6)
    meas9 = position_measurement(sigma, dim_x=9)
    m0 = np.array([0.4, 0.0, 0.3, 0.05, -0.02, 0.0])
    P0_6 = np.diag([1e-4] * 3 + [1e-3] * 3)
    xs, zs = simulate(truth_motion, meas6, m0, P0_6, T, B, np.random.default_rng(3))
    zs[20:24, 2] = np.nan
    cv, ca = constant_velocity(DT, 0.5), constant_acceleration(DT, 20.0)
    m0_9 = np.r_[m0, 0.0, 0.0, 0.0]
    P0_9 = np.diag([1e-4] * 3 + [1e-3] * 3 + [0.5] * 3)
    P0_9[0, 6] = P0_9[6, 0] = 1e-4  # a cross term, dropped by the CV mode's embedding at its first prediction
    mu0 = np.array([0.3, 0.7])
    p = IMMParams(models=(cv, ca), measurement=meas9, Pi=np.eye(2), mu0=mu0)
    means, covs, mus, lls, _ = _run_imm(p, m0_9, P0_9, zs)

    kps = (KalmanParams(cv, meas6), KalmanParams(ca, meas9))
    sts = [KalmanFilter.init(kps[0], None, m0_9[:6], P0_9[:6, :6], batch=B),
           KalmanFilter.init(kps[1], None, m0_9, P0_9, batch=B)]
    cum = np.log(mu0)[None, :].repeat(B, axis=0)  # (B, 2) log prior + accumulated log-likelihoods
    undecided = 0
    for k in range(T):
        kf_means, kf_covs, step_ll = [], [], []
        for j in range(2):
            pred = KalmanFilter.predict(kps[j], sts[j])
            step_ll.append(_kf_innovation_loglik(kps[j], pred, zs[k]))
            est, sts[j] = KalmanFilter.update(kps[j], pred, zs[k])
            pad = 9 - est.mean.shape[1]
            kf_means.append(np.pad(est.mean, ((0, 0), (0, pad))))
            kf_covs.append(np.pad(est.cov, ((0, 0), (0, pad), (0, pad))))
        step_ll = np.stack(step_ll, axis=1)
        prior = cum - np.logaddexp(cum[:, 0], cum[:, 1])[:, None]
        cum = cum + step_ll
        post = np.exp(cum - np.logaddexp(cum[:, 0], cum[:, 1])[:, None])
        np.testing.assert_allclose(mus[k], post, rtol=0, atol=1e-8)
        undecided += np.sum((post[:, 1] > 1e-3) & (post[:, 1] < 1 - 1e-3))
        # log p(z_k | z_{1:k-1}) = log sum_j P(j | z_{1:k-1}) N_j(z_k)
        ll_ref = np.logaddexp(prior[:, 0] + step_ll[:, 0], prior[:, 1] + step_ll[:, 1])
        np.testing.assert_allclose(lls[k], ll_ref, rtol=1e-9, atol=1e-8)
        # Combined estimate = the posterior-weighted mixture of the two KFs.
        mix = post[:, 0, None] * kf_means[0] + post[:, 1, None] * kf_means[1]
        np.testing.assert_allclose(means[k], mix, rtol=0, atol=1e-9)
        spread = sum(post[:, j, None, None] * (kf_covs[j] + np.einsum("bi,bj->bij", kf_means[j] - mix,
                                                                       kf_means[j] - mix)) for j in range(2))
        np.testing.assert_allclose(covs[k], spread, rtol=1e-7, atol=1e-12)
    assert undecided >= 10, "the posterior saturated at once: the comparison would test only the floor"
    # The CV-generated data end up favouring the CV mode.
    assert np.all(mus[-1, :, 0] > 0.9)


# ---------------------------------------------------------------- 3. hand-rolled textbook reference


def _textbook_imm_step(models, Pi, H, R, means, covs, mu, z):
    """One IMM cycle for one episode, straight from Bar-Shalom, Li & Kirubarajan (2001), sec. 11.6.6.

    models: list of (F, Q) in the common layout; means (r, d); covs (r, d, d); mu (r,); z (m,) or NaN.
    Returns the posterior per-model means, covs, mode probabilities, log-likelihood, combined mean, cov.
    """
    r = len(models)
    d = means.shape[1]
    # 1. predicted mode probabilities c_j and mixing probabilities mu_{i|j}
    c = [sum(Pi[i, j] * mu[i] for i in range(r)) for j in range(r)]
    w = [[Pi[i, j] * mu[i] / c[j] for j in range(r)] for i in range(r)]
    # 2. mixed initial conditions
    x0, P0 = [], []
    for j in range(r):
        xj = np.zeros(d)
        for i in range(r):
            xj = xj + w[i][j] * means[i]
        Pj = np.zeros((d, d))
        for i in range(r):
            dxi = means[i] - xj
            Pj = Pj + w[i][j] * (covs[i] + np.outer(dxi, dxi))
        x0.append(xj)
        P0.append(Pj)
    # 3. mode-matched filtering
    xs, Ps, lik = [], [], []
    for j in range(r):
        F, Q = models[j]
        xp = F @ x0[j]
        Pp = F @ P0[j] @ F.T + Q
        if np.isnan(z).any():
            xs.append(xp)
            Ps.append(Pp)
            lik.append(1.0)
            continue
        S = H @ Pp @ H.T + R
        K = Pp @ H.T @ np.linalg.inv(S)
        nu = z - H @ xp
        xs.append(xp + K @ nu)
        Ps.append((np.eye(d) - K @ H) @ Pp)
        lik.append(float(np.exp(-0.5 * nu @ np.linalg.solve(S, nu)) / np.sqrt(np.linalg.det(2 * np.pi * S))))
    # 4. mode probability update
    norm = sum(lik[j] * c[j] for j in range(r))
    mu_new = np.array([lik[j] * c[j] / norm for j in range(r)])
    loglik = 0.0 if np.isnan(z).any() else float(np.log(norm))
    # 5. combination
    x = sum(mu_new[j] * xs[j] for j in range(r))
    P = sum(mu_new[j] * (Ps[j] + np.outer(xs[j] - x, xs[j] - x)) for j in range(r))
    return np.array(xs), np.array(Ps), mu_new, loglik, x, P


def _random_spd(rng, d, scale):
    A = rng.standard_normal((d, d))
    return scale * (A @ A.T / d + 0.1 * np.eye(d))


@pytest.mark.parametrize("with_missing", [False, True])
def test_single_step_matches_a_handrolled_textbook_imm(with_missing):
    """Scalar position (ndim = 1): CV (d = 2), CA (d = 3) and a high-noise CV, r = 3, B = 4 random states."""
    rng = np.random.default_rng(42)
    dt = 0.1
    F_cv = np.array([[1.0, dt], [0.0, 1.0]])
    Q_cv = 0.3 * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    F_ca = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q_ca = 2.0 * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                           [dt**3 / 6, dt**2 / 2, dt]])
    models = (LinearMotion(F_cv, Q_cv), LinearMotion(F_ca, Q_ca), LinearMotion(F_cv, 25.0 * Q_cv))
    H = np.array([[1.0, 0.0, 0.0]])
    R = np.array([[0.04]])
    Pi = rng.dirichlet([4.0, 1.0, 1.0], size=3)
    Pi = Pi / Pi.sum(axis=1, keepdims=True)
    p = IMMParams(models=models, measurement=GaussianMeasurement(H, R), Pi=Pi, ndim=1)
    # The common layout by hand: the CV models' acceleration is reset to zero.
    pad = lambda A: np.pad(A, ((0, 3 - A.shape[0]), (0, 3 - A.shape[1])))  # noqa: E731
    ref_models = [(pad(F_cv), pad(Q_cv)), (F_ca, Q_ca), (pad(F_cv), pad(25.0 * Q_cv))]
    np.testing.assert_array_equal(p.F, np.stack([F for F, _ in ref_models]))

    B, r, d = 4, 3, 3
    means = rng.standard_normal((B, r, d))
    covs = np.stack([np.stack([_random_spd(rng, d, 0.2) for _ in range(r)]) for _ in range(B)])
    mu = rng.dirichlet(np.ones(r), size=B)
    z = rng.standard_normal((B, 1))
    if with_missing:
        z[2] = np.nan
    st = IMMState(means, covs, mu, np.zeros(B), 5)
    est, new = IMM.step(p, st, z)
    assert new.k == 6
    for b in range(B):
        xs, Ps, mu_ref, ll_ref, x_ref, P_ref = _textbook_imm_step(ref_models, Pi, H, R, means[b], covs[b],
                                                                 mu[b], z[b])
        np.testing.assert_allclose(new.means[b], xs, rtol=0, atol=1e-10)
        np.testing.assert_allclose(new.covs[b], Ps, rtol=0, atol=1e-10)
        np.testing.assert_allclose(new.mu[b], mu_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(new.loglik[b], ll_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(est.mean[b], x_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(est.cov[b], P_ref, rtol=0, atol=1e-10)
    e2 = IMM.estimate(p, new)
    np.testing.assert_array_equal(e2.mean, est.mean)
    if with_missing:  # predict only: the Markov chain alone moves the mode probabilities
        np.testing.assert_allclose(new.mu[2], mu[2] @ Pi, atol=1e-14)


# ---------------------------------------------------------------- 4. manoeuvring target

DT_M = 1.0 / 30.0
T_M = 300  # 10 s
ON, OFF = 90, 135  # acceleration on over steps [ON, OFF): 1.5 s
A_MAG = 3.0  # m s^-2
Q_TRUE = 0.002  # CV process noise of the truth, m^2 s^-3
SIGMA_M = 0.002  # m
SEEDS = tuple(range(100, 124))  # 24 episodes, one seed each
Q_GRID = (0.002, 0.005, 0.02, 0.05, 0.2, 0.5, 2.0, 5.0, 20.0, 50.0, 200.0)


def _manoeuvring_target():
    """Truth (T, B, 6) and position measurements (T, B, 3): CV, constant acceleration (random direction), CV."""
    B = len(SEEDS)
    cv = constant_velocity(DT_M, Q_TRUE)
    x = np.zeros((B, 6))
    acc = np.zeros((B, 3))
    w = np.zeros((T_M, B, 6))
    v = np.zeros((T_M, B, 3))
    for b, s in enumerate(SEEDS):
        g = np.random.default_rng(s)
        x[b] = np.r_[[0.5, 0.0, 0.4] + g.uniform(-0.1, 0.1, 3), g.normal(0.0, 0.1, 3)]
        u = g.standard_normal(3)
        acc[b] = A_MAG * u / np.linalg.norm(u)
        w[:, b] = g.standard_normal((T_M, 6))
        v[:, b] = g.standard_normal((T_M, 3))
    xs, zs = [], []
    for k in range(T_M):
        a = acc if ON <= k < OFF else 0.0 * acc
        x = x @ cv.F.T + w[k] @ cv.Q_sqrt.T
        x[:, :3] += 0.5 * a * DT_M**2
        x[:, 3:] += a * DT_M
        xs.append(x.copy())
        zs.append(x[:, :3] + SIGMA_M * v[k])
    return np.stack(xs), np.stack(zs)


def _prior(d, B):
    m = np.zeros((B, d))
    m[:, :3] = [0.5, 0.0, 0.4]
    P = np.diag([0.1**2] * 3 + [0.3**2] * 3 + [1.0] * (d - 6))
    return m, P


def _pos_rmse(means, xs, window):
    e = means[window, :, :3] - xs[window, :, :3]
    return float(np.sqrt(np.mean(np.sum(e**2, axis=-1))))


def manoeuvre_rmse():
    """Position RMSEs (m) and the IMM's CA-mode probability in windows (also used to report the numbers).

    Returns a dict: ``imm`` and ``cv[q]`` are (RMSE in the manoeuvre window, RMSE over steps 30..T);
    ``mu_ca`` the mean CA probability (before, during, 0.5 s after the manoeuvre), ``mu_ca_episode`` the same
    per episode.
    """
    xs, zs = _manoeuvring_target()
    B = zs.shape[1]
    man, quiet_before, after, settled = slice(ON, OFF), slice(30, ON), slice(OFF + 15, T_M), slice(30, T_M)
    cv_rmse = {}
    for q in Q_GRID:
        m, P = _prior(6, B)
        means, _, _ = run_filter(KalmanFilter, KalmanParams(constant_velocity(DT_M, q),
                                                            position_measurement(SIGMA_M)), None, m, P, zs)
        cv_rmse[q] = (_pos_rmse(means, xs, man), _pos_rmse(means, xs, settled))
    p = IMMParams(models=(constant_velocity(DT_M, Q_TRUE), constant_acceleration(DT_M, 5.0)),
                  measurement=position_measurement(SIGMA_M, dim_x=9), Pi=[[0.99, 0.01], [0.03, 0.97]])
    m, P = _prior(9, B)
    means, _, mus, _, _ = _run_imm(p, m, P, zs)
    ca = mus[..., 1]
    return dict(
        imm=(_pos_rmse(means, xs, man), _pos_rmse(means, xs, settled)),
        cv=cv_rmse,
        mu_ca=(float(ca[quiet_before].mean()), float(ca[man].mean()), float(ca[after].mean())),
        mu_ca_episode=(ca[quiet_before].mean(0), ca[man].mean(0), ca[after].mean(0)),
    )


def test_imm_tracks_a_manoeuvring_target():
    r = manoeuvre_rmse()
    imm_man, imm_all = r["imm"]
    cv_low_man = r["cv"][Q_TRUE][0]
    best_man = min(v[0] for v in r["cv"].values())
    # Manoeuvre window: far better than the matched-to-quiet CV, and as good as the best CV of the grid
    # (which is tuned, in hindsight, for the manoeuvre).
    assert imm_man < 0.5 * cv_low_man, (imm_man, cv_low_man)
    assert imm_man <= 1.1 * best_man, (imm_man, best_man)
    # Over the whole run (transient excluded) it beats every single CV filter.
    assert imm_all < min(v[1] for v in r["cv"].values()), (imm_all, r["cv"])
    # The CA mode probability rises during the manoeuvre and falls after it, in every episode.
    before, during, after = r["mu_ca"]
    assert before < 0.15 and after < 0.15 and during > 0.7, r["mu_ca"]
    b_ep, d_ep, a_ep = r["mu_ca_episode"]
    assert np.all(d_ep > b_ep + 0.4) and np.all(d_ep > a_ep + 0.4), r["mu_ca_episode"]


# ---------------------------------------------------------------- 5. bad input


def _two_models():
    return constant_velocity(DT, 0.05), constant_acceleration(DT, 5.0)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(Pi=np.eye(3)), r"Pi must have shape \(2, 2\)"),
        (dict(Pi=np.ones(2)), r"Pi must have shape \(2, 2\)"),
        (dict(Pi=[[0.9, 0.2], [0.1, 0.9]]), "Pi rows must sum to 1"),
        (dict(Pi=[[0.9, 0.1 + 2e-9], [0.1, 0.9]]), "Pi rows must sum to 1"),
        (dict(Pi=[[1.2, -0.2], [0.1, 0.9]]), "Pi must be non-negative"),
        (dict(Pi=[[np.nan, 1.0], [0.1, 0.9]]), "Pi must be finite"),
        (dict(Pi=None), "Pi is required"),
        (dict(mu0=[1.0]), r"mu0 must have shape \(2,\)"),
        (dict(mu0=[0.2, 0.3, 0.5]), r"mu0 must have shape \(2,\)"),
        (dict(mu0=[0.5, 0.6]), "mu0 entries must sum to 1"),
        (dict(mu0=[-0.5, 1.5]), "mu0 must be non-negative"),
        (dict(prob_floor=0.0), "prob_floor"),
        (dict(prob_floor=0.6), "prob_floor"),
        (dict(ndim=0), "ndim"),
    ],
)
def test_bad_params_name_the_field(kw, match):
    cv, ca = _two_models()
    args = dict(models=(cv, ca), measurement=position_measurement(0.01, dim_x=9), Pi=[[0.95, 0.05], [0.1, 0.9]])
    args.update(kw)
    with pytest.raises(InputError, match=match):
        IMMParams(**args)


def test_bad_models_and_measurement():
    cv, ca = _two_models()
    meas9 = position_measurement(0.01, dim_x=9)
    Pi = [[0.95, 0.05], [0.1, 0.9]]
    odd = LinearMotion(np.eye(5), 0.01 * np.eye(5))
    with pytest.raises(InputError, match=r"models\[1\] has dimension 5, not a multiple of ndim = 3"):
        IMMParams(models=(cv, odd), measurement=meas9, Pi=Pi)
    with pytest.raises(InputError, match=r"models\[0\] must be a LinearMotion"):
        IMMParams(models=(np.eye(6), ca), measurement=meas9, Pi=Pi)
    with pytest.raises(InputError, match="models must hold at least one"):
        IMMParams(models=(), measurement=meas9, Pi=np.zeros((0, 0)))
    with pytest.raises(InputError, match=r"models must be a tuple.*IMMParams\(models="):
        IMMParams(models=cv, measurement=meas9, Pi=Pi)
    # The measurement must act on the common (largest) layout.
    with pytest.raises(InputError, match="6-D state but the IMM's common layout .* is 9-D"):
        IMMParams(models=(cv, ca), measurement=position_measurement(0.01, dim_x=6), Pi=Pi)
    from armtrack.estimation import LogLikelihoodMeasurement

    ll = LogLikelihoodMeasurement(lambda x, z, R: np.zeros(x.shape[:-1]), 3)
    with pytest.raises(InputError, match="Gaussian measurement"):
        IMMParams(models=(cv, ca), measurement=ll, Pi=Pi)


def test_make_params():
    cv, ca = _two_models()
    meas9 = position_measurement(0.01, dim_x=9)
    # The registry builds IMM params from a tuple of models in the motion slot ...
    p = make_params("imm", (cv, ca), meas9, Pi=[[0.95, 0.05], [0.1, 0.9]], mu0=[0.9, 0.1])
    assert isinstance(p, IMMParams) and p.dim == 9 and p.dims == (6, 9) and p.n_models == 2
    assert get_estimator("imm") is IMM and ESTIMATORS["imm"] is IMM
    # ... and explains how when given a single motion model (what a scenario's [estimator] passes).
    with pytest.raises(InputError, match=r"IMMParams\(models=\(cv, ca\), measurement=\.\.\., Pi=\.\.\.\)"):
        make_params("imm", cv, meas9)
    with pytest.raises(InputError, match="valid options: models, Pi, mu0, ndim, prob_floor"):
        make_params("imm", (cv, ca), meas9, Pi=np.eye(2), n_particles=10)


def test_runtime_errors_and_underflow():
    cv, ca = _two_models()
    meas9 = position_measurement(0.002, dim_x=9)
    p = IMMParams(models=(cv, ca), measurement=meas9, Pi=np.eye(2))
    m0 = np.r_[0.4, 0.0, 0.3, np.zeros(6)]
    P0 = np.diag([1e-4] * 3 + [1e-3] * 3 + [1.0] * 3)
    st = IMM.init(p, None, m0, P0, batch=2)
    with pytest.raises(InputError, match="prior mean"):
        IMM.init(p, None, np.zeros(6), P0)
    with pytest.raises(InputError, match="measurement must have shape"):
        IMM.step(p, st, np.zeros((2, 2)))
    with pytest.raises(InputError, match="inf"):
        IMM.step(p, st, np.full((2, 3), np.inf))
    # A mode that is astronomically unlikely (its mean 1 m off, sigma 2 mm: log-likelihood ~ -1e5)
    # gets probability ~0, not NaN; the floor keeps the next mixing finite.
    means = st.means.copy()
    means[:, 1, :3] += 1.0
    st = IMMState(means, st.covs, st.mu, st.loglik, 0)
    z = np.array([[0.4, 0.0, 0.3]] * 2)
    est, st = IMM.step(p, st, z)
    assert np.all(np.isfinite(est.mean)) and np.all(np.isfinite(st.mu)) and np.all(np.isfinite(st.loglik))
    assert np.all(st.mu[:, 1] < 1e-300) and np.allclose(st.mu.sum(1), 1.0)
    est, st = IMM.step(p, st, z)
    assert np.all(np.isfinite(est.cov)) and np.all(np.isfinite(st.mu))
    # A measurement that no mode explains at all (every mode likelihood underflows to -inf) keeps the
    # predicted mode probabilities and reports -inf, still without NaN.
    est, st2 = IMM.step(p, st, np.full((2, 3), 1e160))
    assert np.all(st2.loglik == -np.inf) and np.all(np.isfinite(st2.mu))


# ---------------------------------------------------------------- 6. batch = loop


@pytest.mark.two_paths
def test_batch_equals_single_episodes():
    cv, ca = _two_models()
    meas = position_measurement(SIGMA, dim_x=9)
    p = IMMParams(models=(cv, ca), measurement=meas, Pi=[[0.97, 0.03], [0.05, 0.95]], mu0=[0.6, 0.4])
    B, T = 5, 50
    rng = np.random.default_rng(8)
    motion6, meas6, m0, P0 = cv_problem()
    _, zs = simulate(motion6, meas6, m0, P0, T, B, rng)
    zs[10:14, 1] = np.nan
    zs[30] = np.nan
    m0s = np.concatenate([m0 + 0.01 * rng.standard_normal((B, 6)), 0.1 * rng.standard_normal((B, 3))], axis=1)
    P0_9 = np.diag([1e-4] * 3 + [1e-3] * 3 + [0.5] * 3)
    Rs = meas.R * (1.0 + 0.5 * rng.random((T, B, 1, 1)))  # per-step, per-episode noise covariance
    batched = _run_imm(p, m0s, P0_9, zs, Rs)
    for b in range(B):
        single = _run_imm(p, m0s[b], P0_9, zs[:, b:b + 1], Rs[:, b], batch=1)
        for got, want in zip(batched[:4], single[:4]):
            np.testing.assert_allclose(got[:, b:b + 1], want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
        np.testing.assert_allclose(batched[4][-1].covs[b], single[4][-1].covs[0], rtol=1e-12, atol=1e-20)


# (the registry's conformance suite, tests/estimation/test_estimator_conformance.py, runs "imm" too)
