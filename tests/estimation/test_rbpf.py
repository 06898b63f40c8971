"""The Rao-Blackwellised particle filter against exact references.

* one mode, Gaussian noise: every particle carries the same Kalman filter, so
  the RBPF *is* the Kalman filter (estimate) and the IMM with r = 1 (log-likelihood);
* two modes that never switch, no resampling: the exact posterior is the bank
  of two Kalman filters weighted by their marginal likelihoods;
* two switching modes over 4 steps: the exact posterior is the mixture of the
  2^4 mode sequences' Kalman filters (enumerated); the RBPF converges to it;
* the noise classes' one-step likelihood at a (nearly) known state is the
  particle filters' pixel likelihood (outlier mixture exactly; Student-t to
  its discretisation error).
"""

import itertools

import numpy as np
import pytest
from _est_problem import cv_problem, simulate
from scipy.special import gammaln, logsumexp

from armtrack.errors import InputError
from armtrack.estimation import (IMMParams, InteractingMultipleModel, KalmanFilter, RaoBlackwellPF, RBPFParams,
                                 constant_acceleration, constant_velocity, make_params, noise_classes,
                                 position_measurement, rbpf_mode_probabilities, run_filter, student_t_scales)
from armtrack.sensing import StereoPixelLikelihood, project_stereo, stereo_rig

DT = 1.0 / 30.0


def _rngs(B, seed=0):
    return [np.random.default_rng(seed + b) for b in range(B)]


def test_one_gaussian_mode_is_the_kalman_filter():
    motion, meas, m0, P0 = cv_problem()
    _, zs = simulate(motion, meas, m0, P0, 25, 3, np.random.default_rng(4))
    zs[5, 1] = np.nan
    zs[6:9, 2] = np.nan
    p = RBPFParams(motion, meas, n_particles=7)
    kf = make_params("kf", motion, meas)
    imm = IMMParams(models=(motion,), measurement=meas, Pi=[[1.0]])
    rng = _rngs(3)
    st = RaoBlackwellPF.init(p, rng, m0, P0, batch=3)
    sk = KalmanFilter.init(kf, None, m0, P0, batch=3)
    si = InteractingMultipleModel.init(imm, None, m0, P0, batch=3)
    for k in range(25):
        e, st = RaoBlackwellPF.step(p, st, zs[k], rng)
        ek, sk = KalmanFilter.step(kf, sk, zs[k])
        _, si = InteractingMultipleModel.step(imm, si, zs[k])
        np.testing.assert_allclose(e.mean, ek.mean, rtol=0, atol=1e-12)
        np.testing.assert_allclose(e.cov, ek.cov, rtol=1e-9, atol=1e-16)
        np.testing.assert_allclose(st.loglik, si.loglik, rtol=1e-10, atol=1e-10)
    assert np.all(st.loglik[[0]] != 0)


def _kf_bank(models, meas, m0, P0, zs):
    """Exact filter of each model alone: (T, r, d) means, (T, r, d, d) covs, (T, r) cumulative log-likelihoods."""
    out_m, out_P, out_l = [], [], []
    for mot in models:
        imm = IMMParams(models=(mot,), measurement=meas, Pi=[[1.0]])
        st = InteractingMultipleModel.init(imm, None, m0, P0, batch=1)
        ms, Ps, ls, tot = [], [], [], 0.0
        for z in zs:
            e, st = InteractingMultipleModel.step(imm, st, z[None])
            tot += float(st.loglik[0])
            ms.append(e.mean[0])
            Ps.append(e.cov[0])
            ls.append(tot)
        out_m.append(ms)
        out_P.append(Ps)
        out_l.append(ls)
    return np.swapaxes(np.array(out_m), 0, 1), np.swapaxes(np.array(out_P), 0, 1), np.array(out_l).T


def test_modes_that_never_switch_are_the_bank_of_kalman_filters():
    cv, ca = constant_velocity(DT, 0.01), constant_acceleration(DT, 5.0)
    meas = position_measurement(0.002, dim_x=9)
    m0 = np.zeros(9)
    P0 = np.eye(9) * 1e-2
    t = np.arange(1, 31) * DT
    zs = np.stack([0.1 * t, 0.2 * t**2, np.sin(3 * t)], -1) + 0.002 * np.random.default_rng(0).standard_normal((30, 3))
    p = RBPFParams((cv, ca), meas, Pi=np.eye(2), n_particles=64, ess_threshold=0.0)
    rng = np.random.default_rng(3)
    st = RaoBlackwellPF.init(p, rng, m0, P0, batch=1)
    f = np.array([(st.modes[0] == j).mean() for j in range(2)])     # realised prior mode fractions
    assert 0 < f[0] < 1
    from armtrack.estimation import LinearMotion
    from armtrack.estimation.imm import embed_models
    _, F, Q, _ = embed_models((cv, ca))          # the CV mode in the 9-state layout (acceleration reset to 0)
    bm, bP, bl = _kf_bank([LinearMotion(F[j], Q[j], DT) for j in range(2)], meas, m0, P0, zs)
    tot = 0.0
    for k in range(30):
        e, st = RaoBlackwellPF.step(p, st, zs[k][None], rng)
        tot += float(st.loglik[0])
        lw = np.log(f) + bl[k]
        w = np.exp(lw - logsumexp(lw))
        mean = w @ bm[k]
        dx = bm[k] - mean
        cov = np.einsum("j,jde->de", w, bP[k]) + np.einsum("j,jd,je->de", w, dx, dx)
        np.testing.assert_allclose(e.mean[0], mean, rtol=0, atol=1e-10)
        np.testing.assert_allclose(e.cov[0], cov, rtol=1e-7, atol=1e-14)
        np.testing.assert_allclose(rbpf_mode_probabilities(p, st)[0], w, atol=1e-10)
        assert tot == pytest.approx(logsumexp(lw), abs=1e-8)


def test_switching_modes_converge_to_the_enumerated_posterior():
    """2^4 mode sequences, each its own Kalman filter: the exact JMLS posterior after 4 steps."""
    cv, ca = constant_velocity(DT, 0.01), constant_acceleration(DT, 50.0)
    meas = position_measurement(0.003, dim_x=9)
    Pi = np.array([[0.8, 0.2], [0.3, 0.7]])
    mu0 = np.array([0.6, 0.4])
    m0 = np.r_[0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0]
    P0 = np.diag([1e-5] * 3 + [1e-3] * 3 + [1.0] * 3)
    zs = np.array([[0.004, 0.001, 0.0], [0.009, 0.004, -0.002], [0.011, 0.012, -0.001], [0.014, 0.025, 0.0]])
    imp = IMMParams(models=(cv, ca), measurement=meas, Pi=Pi)  # for the zero-padded F, Q
    comps = []
    for seq in itertools.product(range(2), repeat=4):
        x, P, lw = m0.copy(), P0.copy(), np.log(mu0[seq[0]])
        for k, j in enumerate(seq):
            if k:
                lw += np.log(Pi[seq[k - 1], j])
            x, P = imp.F[j] @ x, imp.F[j] @ P @ imp.F[j].T + imp.Q[j]
            S = P[:3, :3] + meas.R
            nu = zs[k] - x[:3]
            lw += -0.5 * (nu @ np.linalg.solve(S, nu) + np.linalg.slogdet(2 * np.pi * S)[1])
            K = P[:, :3] @ np.linalg.inv(S)
            x, P = x + K @ nu, P - K @ S @ K.T
        comps.append((lw, x, P))
    lws = np.array([c[0] for c in comps])
    w = np.exp(lws - logsumexp(lws))
    xs = np.array([c[1] for c in comps])
    mean = np.einsum("c,cd->d", w, xs)
    cov = np.einsum("c,cde->de", w, np.array([c[2] for c in comps])) + np.einsum("c,cd,ce->de", w, xs - mean,
                                                                                   xs - mean)
    # The RBPF's first mode is drawn from mu0 and then switched by Pi before the first update; the
    # enumeration above uses mu0 for the mode *at* step 1, so give the RBPF mu0 @ inv(Pi) as its prior.
    mu_prior = np.linalg.solve(Pi.T, mu0)
    assert np.all(mu_prior > 0)
    B, N = 8, 4000
    p = RBPFParams((cv, ca), meas, Pi=Pi, mu0=mu_prior / mu_prior.sum(), n_particles=N)
    rng = _rngs(B, 10)
    st = RaoBlackwellPF.init(p, rng, m0, P0, batch=B)
    tot = np.zeros(B)
    for k in range(4):
        e, st = RaoBlackwellPF.step(p, st, np.broadcast_to(zs[k], (B, 3)), rng)
        tot += st.loglik
    # B independent runs of N particles: their spread sets the Monte Carlo tolerance.
    err = e.mean - mean
    sd = e.mean.std(axis=0, ddof=1) + 1e-12
    assert np.all(np.abs(err.mean(axis=0)) <= 5 * sd / np.sqrt(B) + 1e-9)
    # and each run is within a tenth of a posterior standard deviation of the exact mean
    assert np.all(np.abs(err) < 0.1 * np.sqrt(np.diag(cov)))
    np.testing.assert_allclose(e.cov.mean(axis=0)[:6, :6], cov[:6, :6], rtol=0.05, atol=1e-9)
    # the marginal likelihood estimate is unbiased: log of its mean over runs is the exact one
    assert logsumexp(tot) - np.log(B) == pytest.approx(logsumexp(lws), abs=0.05)


def _stereo_case(robust, **kw):
    rig = stereo_rig()
    lik = StereoPixelLikelihood(rig, sigma_px=0.5, robust=robust, dim_x=6, **kw)
    x = np.array([0.45, 0.0, 0.2, 0.0, 0.0, 0.0])
    return rig, lik, x


@pytest.mark.parametrize("robust,kw", [("gaussian", {}), ("mixture", {"p_outlier": 0.05}),
                                       ("mixture", {"p_outlier": 0.3})])
def test_classes_at_a_known_state_give_the_particle_likelihood(robust, kw):
    """With a prior of (almost) zero covariance the predictive density of z is p(z | x): the PF's likelihood."""
    rig, lik, x = _stereo_case(robust, **kw)
    z0 = project_stereo(rig, x[None, :3])[0]
    zs = np.stack([z0 + [0.3, -0.2, 0.1, 0.4], z0 + [0.0, 0.0, 9.0, 0.0], z0 + [25.0, 3.0, -0.5, 0.2]])
    motion = constant_velocity(DT, 0.0)
    p = RBPFParams(motion, lik, n_particles=5)
    st = RaoBlackwellPF.init(p, _rngs(3), np.r_[x[:3] - x[3:] * DT, x[3:]], np.eye(6) * 1e-16, batch=3)
    _, st = RaoBlackwellPF.step(p, st, zs, _rngs(3))
    ref = lik.log_likelihood(np.broadcast_to(x, (3, 1, 6)), zs)[:, 0]
    np.testing.assert_allclose(st.loglik, ref, rtol=1e-6)


def test_student_t_classes():
    lam, logp = student_t_scales(3.0, 4)
    assert np.all(np.diff(lam) > 0) and np.exp(logp).sum() == pytest.approx(1.0)
    assert np.exp(logp) @ lam == pytest.approx(1.0, rel=1e-12)          # E[lam] = 1 exactly
    # bivariate t (nu = 3, unit scale) vs the 4-class mixture: 0.1 nats out to 5 sigma
    m = np.linspace(0.0, 25.0, 26)
    exact = gammaln(2.5) - gammaln(1.5) - np.log(3 * np.pi) - 2.5 * np.log1p(m / 3)
    mix = logsumexp(logp[:, None] + np.log(lam[:, None] / (2 * np.pi)) - 0.5 * lam[:, None] * m, axis=0)
    assert np.max(np.abs(mix - exact)) < 0.1
    rig, lik, _ = _stereo_case("student_t", nu=3.0)
    nc = noise_classes(lik, 4)
    assert nc.n == 16 and np.all(nc.mask == 1)
    assert np.exp(nc.logprior).sum() == pytest.approx(1.0)
    assert set(np.round(nc.scale[:, 0] ** -2, 12)) == set(np.round(lam, 12))
    nm = noise_classes(StereoPixelLikelihood(rig, sigma_px=0.5, robust="mixture", p_outlier=0.1), 4)
    assert nm.n == 4 and nm.labels == ("inlier|inlier", "inlier|outlier", "outlier|inlier", "outlier|outlier")
    np.testing.assert_allclose(np.exp(nm.logprior), [0.81, 0.09, 0.09, 0.01])


def test_outlier_classes_reject_a_wrong_stereo_match():
    """A 10 px disparity error (one camera) moves an EKF by centimetres, the RBPF (outlier mixture) by < 1 mm."""
    from armtrack.estimation import ExtendedKalmanFilter
    rig, lik, x = _stereo_case("mixture", p_outlier=0.05)
    motion = constant_velocity(DT, 0.01)
    P0 = np.diag([1e-6] * 3 + [1e-4] * 3)
    z = project_stereo(rig, (x[:3] + x[3:] * DT)[None])[0] + [0.0, 0.0, 10.0, 0.0]
    p = RBPFParams(motion, lik, n_particles=50)
    e, st = RaoBlackwellPF.step(p, RaoBlackwellPF.init(p, _rngs(1), x, P0, batch=1), z[None], _rngs(1))
    ke = make_params("ekf", motion, lik)
    ek, _ = ExtendedKalmanFilter.step(ke, ExtendedKalmanFilter.init(ke, None, x, P0, batch=1), z[None])
    truth = x[:3] + x[3:] * DT
    assert np.linalg.norm(ek.mean[0, :3] - truth) > 5e-3
    assert np.linalg.norm(e.mean[0, :3] - truth) < 1e-3


def test_batch_equals_single_runs():
    cv, ca = constant_velocity(DT, 0.01), constant_acceleration(DT, 5.0)
    rig, lik, x = _stereo_case("mixture", p_outlier=0.05)
    lik = StereoPixelLikelihood(rig, sigma_px=0.5, robust="mixture", p_outlier=0.05, dim_x=9)
    p = RBPFParams((cv, ca), lik, Pi=[[0.97, 0.03], [0.03, 0.97]], n_particles=40)
    t = np.arange(1, 16) * DT
    pts = np.stack([0.45 + 0.05 * t, 0.1 * np.sin(2 * t), 0.2 + 0 * t], -1)
    rng0 = np.random.default_rng(5)
    zs = np.stack([project_stereo(rig, pts) + 0.5 * rng0.standard_normal((15, 4)) for _ in range(3)], 1)
    zs[4, 1] = np.nan
    x0 = np.r_[pts[0] - [0.05 * DT, 0, 0], 0.05, 0, 0, 0, 0, 0]
    P0 = np.diag([1e-6] * 3 + [1e-3] * 3 + [0.25] * 3)
    mb, _, _ = run_filter(RaoBlackwellPF, p, _rngs(3, 20), x0, P0, zs)
    for b in range(3):
        ms, _, _ = run_filter(RaoBlackwellPF, p, [np.random.default_rng(20 + b)], x0, P0, zs[:, b:b + 1])
        np.testing.assert_allclose(ms[:, 0], mb[:, b], rtol=0, atol=1e-9)


def test_bad_input():
    cv, ca = constant_velocity(DT, 0.01), constant_acceleration(DT, 5.0)
    meas = position_measurement(0.002, dim_x=9)
    with pytest.raises(InputError, match="Pi is required for r = 2"):
        RBPFParams((cv, ca), meas)
    with pytest.raises(InputError, match="rows must sum to 1"):
        RBPFParams((cv, ca), meas, Pi=[[0.5, 0.4], [0.5, 0.5]])
    with pytest.raises(InputError, match="n_particles"):
        RBPFParams((cv, ca), meas, Pi=np.eye(2), n_particles=0)
    with pytest.raises(InputError, match="6-D state but the RBPF's common layout"):
        RBPFParams((cv, ca), position_measurement(0.002, dim_x=6), Pi=np.eye(2))
    with pytest.raises(InputError, match="scale_classes"):
        RBPFParams(cv, StereoPixelLikelihood(stereo_rig(), robust="student_t"), scale_classes=0)
    p = RBPFParams((cv, ca), meas, Pi=np.eye(2), n_particles=4)
    st = RaoBlackwellPF.init(p, np.random.default_rng(0), np.zeros(9), np.eye(9), batch=2)
    with pytest.raises(InputError, match="call predict first"):
        RaoBlackwellPF.update(p, st, np.zeros((2, 3)), np.random.default_rng(0))
    with pytest.raises(InputError, match="measurement must have shape"):
        RaoBlackwellPF.step(p, st, np.zeros((2, 4)), np.random.default_rng(0))
    with pytest.raises(InputError, match="2 Generators|per-episode generators"):
        RaoBlackwellPF.step(p, st, np.zeros((2, 3)), [np.random.default_rng(0)])
