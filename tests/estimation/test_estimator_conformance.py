"""Conformance suite run over every registered estimator: shapes, no NaN,
determinism, Tracker shell, clear errors on invalid input."""

import numpy as np
import pytest
from _est_problem import cv_problem, simulate

from armtrack.errors import InputError
from armtrack.estimation import ESTIMATORS, Tracker, get_estimator, make_params

SMALL = {
    "sir": dict(n_particles=200),
    "regularized": dict(n_particles=200),
    "auxiliary": dict(n_particles=200),
    "gspf": dict(n_components=3, n_samples=100),
    "lpf": dict(n_particles=200),
    "kf": {},
    "ekf": {},
    "ukf": {},
    "imm": dict(Pi=[[0.95, 0.05], [0.1, 0.9]]),
    "rbpf": dict(Pi=[[0.95, 0.05], [0.1, 0.9]], n_particles=50),
}


def _motion_for(name, motion):
    """The IMM and the RBPF take a tuple of modes: the problem's model and a 100x noisier copy of it."""
    if name not in ("imm", "rbpf"):
        return motion
    from armtrack.estimation.motion import LinearMotion
    return (motion, LinearMotion(motion.F, 100 * motion.Q, motion.dt))


def test_registry_names():
    assert sorted(ESTIMATORS) == sorted(SMALL)
    with pytest.raises(InputError) as err:
        get_estimator("kalman")
    for name in ESTIMATORS:
        assert name in str(err.value)
    with pytest.raises(InputError, match="valid options"):
        motion, meas, _, _ = cv_problem()
        make_params("sir", motion, meas, n_particle=3)


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_conformance(name):
    motion, meas, m0, P0 = cv_problem()
    xs, zs = simulate(motion, meas, m0, P0, 12, 4, np.random.default_rng(0))
    zs[3, 1] = np.nan
    est_cls = get_estimator(name)
    p = make_params(name, _motion_for(name, motion), meas, **SMALL[name])
    rng = np.random.default_rng(1)
    st = est_cls.init(p, rng, m0, P0, batch=4)
    for k in range(12):
        before = st
        est, st = est_cls.step(p, st, zs[k], rng)
        assert est.mean.shape == (4, 6) and est.cov.shape == (4, 6, 6)
        assert np.all(np.isfinite(est.mean)) and np.all(np.isfinite(est.cov))
        np.testing.assert_allclose(est.cov, np.swapaxes(est.cov, 1, 2), atol=1e-18)
    assert st.k == 12
    # The pure estimate() accessor after an update gives the estimate step() returned:
    # the same posterior's moments (tight tolerance: another call, possibly another
    # summation; mean ~0.5 m, cov ~1e-3).  A particle filter reports the weighted
    # particles *before* resampling (BootstrapPF's contract), so an episode that
    # resampled in the last step only agrees to the resampling's Monte Carlo error.
    e2 = est_cls.estimate(p, st)
    assert e2.mean.shape == (4, 6) and e2.cov.shape == (4, 6, 6)
    resampled = (st.n_resampled > before.n_resampled) if hasattr(st, "n_resampled") else np.zeros(4, bool)
    same = ~resampled
    np.testing.assert_allclose(e2.mean[same], est.mean[same], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(e2.cov[same], est.cov[same], rtol=1e-12, atol=1e-18)
    if resampled.any():
        # Resampling N particles moves their mean by ~ sqrt(var / N) (and the regularized
        # PF's jitter, h < 1, by as much again): 5 such standard errors.
        N = st.particles.shape[1]
        se = np.sqrt(2 * np.diagonal(est.cov[resampled], axis1=1, axis2=2) / N)
        assert np.all(np.abs(e2.mean[resampled] - est.mean[resampled]) <= 5 * se)
    # Tracker shell: reset(seed) reproduces bit for bit.
    tr = Tracker(name, p, m0, P0, seed=7)
    first = [tr.step(zs[k, :1]).mean for k in range(5)]
    tr.reset(7)
    again = [tr.step(zs[k, :1]).mean for k in range(5)]
    np.testing.assert_array_equal(np.stack(first), np.stack(again))
    # Invalid input: a clear error, not a traceback from deep inside.
    with pytest.raises(InputError, match="measurement must have shape"):
        est_cls.step(p, st, np.zeros((4, 2)), rng)
    with pytest.raises(InputError, match="inf"):
        est_cls.step(p, st, np.full((4, 3), np.inf), rng)
    with pytest.raises(InputError, match="prior mean"):
        est_cls.init(p, rng, np.zeros(5), P0)


@pytest.mark.parametrize("name", ["sir", "regularized", "auxiliary", "gspf"])
def test_randomness_must_be_passed_in(name):
    motion, meas, m0, P0 = cv_problem()
    est_cls = get_estimator(name)
    p = make_params(name, motion, meas, **SMALL[name])
    with pytest.raises(InputError, match="Generator"):
        est_cls.init(p, 42, m0, P0)


def test_param_validation():
    motion, meas, _, _ = cv_problem()
    with pytest.raises(InputError, match="n_particles"):
        make_params("sir", motion, meas, n_particles=0)
    with pytest.raises(InputError, match="valid names"):
        make_params("sir", motion, meas, resampler="fancy")
    with pytest.raises(InputError, match="ess_threshold"):
        make_params("sir", motion, meas, ess_threshold=2.0)
    from armtrack.estimation import position_measurement

    with pytest.raises(InputError, match="9-D state"):
        make_params("kf", motion, position_measurement(0.01, dim_x=9))
