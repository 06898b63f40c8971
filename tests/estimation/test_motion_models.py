"""Motion models: closed forms against Van Loan, Singer limits, noise sampling."""

import numpy as np
import pytest

from armtrack.errors import InputError
from armtrack.estimation.motion import (
    LinearMotion,
    constant_acceleration,
    constant_velocity,
    motion_model,
    sample_process_noise,
    singer,
    van_loan,
)


def _chain(order, q):
    A = np.diag(np.ones(order - 1), 1)
    G = np.zeros((order, 1))
    G[-1, 0] = 1.0
    return A, G, np.array([[q]])


@pytest.mark.parametrize("dt", [1 / 30, 0.2, 1.0])
def test_cv_ca_closed_forms_equal_van_loan(dt):
    q = 0.7
    for order, fn in ((2, constant_velocity), (3, constant_acceleration)):
        F1, Q1 = van_loan(*_chain(order, q), dt)
        m = fn(dt, q)
        np.testing.assert_allclose(m.F, np.kron(F1, np.eye(3)), atol=1e-12)
        np.testing.assert_allclose(m.Q, np.kron(Q1, np.eye(3)), rtol=1e-10, atol=1e-15)
        assert m.dim == 3 * order


def test_cv_layout():
    m = constant_velocity(0.1, 1.0)
    x = np.array([1.0, 2.0, 3.0, 10.0, 20.0, 30.0])
    np.testing.assert_allclose(m.propagate(x), [2.0, 4.0, 6.0, 10.0, 20.0, 30.0])


def test_singer_transition_closed_form_and_ca_limit():
    dt, tau, sa = 0.05, 0.8, 3.0
    m = singer(dt, tau, sa)
    a = 1 / tau
    e = np.exp(-a * dt)
    F1 = np.array([[1, dt, (a * dt - 1 + e) / a**2], [0, 1, (1 - e) / a], [0, 0, e]])
    np.testing.assert_allclose(m.F, np.kron(F1, np.eye(3)), atol=1e-12)
    assert np.min(np.linalg.eigvalsh(m.Q)) > -1e-18
    # Stationary acceleration variance: e^2 sa^2 + Q_aa = sa^2.
    np.testing.assert_allclose(e**2 * sa**2 + m.Q[6, 6], sa**2, rtol=1e-10)
    # tau -> infinity with 2 sa^2 / tau = q fixed is the CA model.
    q, tau = 2.0, 1e7
    s = singer(dt, tau, np.sqrt(q * tau / 2))
    ca = constant_acceleration(dt, q)
    np.testing.assert_allclose(s.F, ca.F, atol=1e-8)
    np.testing.assert_allclose(s.Q, ca.Q, rtol=1e-5, atol=1e-14)


def _moments_match(w, Q, z=5.0):
    """Per entry: does the sample covariance of zero-mean draws w (N, d) match Q?

    The estimate C = w^T w / N of a Gaussian has standard error
    sqrt((Q_ij^2 + Q_ii Q_jj) / N) (sqrt(2 / N) Q_ii on the diagonal), so each entry
    is held to z of its own standard errors: the tolerance scales with that
    entry, not with the largest one (the position variance is 300x below the
    velocity variance for CV at dt = 0.1).  The mean is held to z sqrt(Q_ii / N).
    """
    N = w.shape[0]
    d = np.sqrt(np.diag(Q))
    C = w.T @ w / N
    se = np.sqrt((Q ** 2 + np.outer(d, d) ** 2) / N)
    return np.abs(C - Q) <= z * se, np.abs(w.mean(0)) <= z * d / np.sqrt(N)


@pytest.mark.parametrize("make", [lambda: constant_velocity(0.1, 2.0), lambda: constant_acceleration(0.1, 2.0),
                                  lambda: singer(0.1, 0.8, 3.0)], ids=["cv", "ca", "singer"])
def test_process_noise_covariance(make):
    m = make()
    d = m.dim
    w = sample_process_noise(m, np.random.default_rng(0), (4, 100_000))
    assert w.shape == (4, 100_000, d)
    w = w.reshape(-1, d)
    cov_ok, mean_ok = _moments_match(w, m.Q)
    assert cov_ok.all(), np.argwhere(~cov_ok)
    assert mean_ok.all()
    # The tolerance is far below the signal: the position variance (the smallest entry,
    # q dt^3 / 3 = 6.7e-4 for CV) is held to 5 sqrt(2 / N) = 1.1 % of itself.
    C = w.T @ w / len(w)
    np.testing.assert_allclose(np.diag(C)[:3], np.diag(m.Q)[:3], rtol=5 * np.sqrt(2 / len(w)))
    # So a sampler without position noise fails, and so does one that draws position
    # and velocity noise independently with the right variances (Q_pv = q dt^2 / 2
    # correlates them, rho = 0.87 for CV).
    no_pos = w.copy()
    no_pos[:, :3] = 0.0
    assert not np.diag(_moments_match(no_pos, m.Q)[0])[:3].any()
    rng = np.random.default_rng(1)
    indep = rng.standard_normal(w.shape) * np.sqrt(np.diag(m.Q))
    ok = _moments_match(indep, m.Q)[0]
    assert np.diag(ok).all() and not np.diag(ok[:3, 3:6]).any()       # the x-vx, y-vy, z-vz terms


def test_sample_adds_process_noise_to_the_propagated_state():
    m = constant_velocity(0.1, 2.0)
    x = np.tile([1.0, 2.0, 3.0, 0.5, -0.5, 0.1], (200_000, 1))
    r = m.sample(x, np.random.default_rng(3)) - m.propagate(x)
    cov_ok, mean_ok = _moments_match(r, m.Q)
    assert cov_ok.all() and mean_ok.all()


def test_singular_q_is_fine():
    m = constant_velocity(0.1, 0.0)
    x = np.ones((2, 3, 6))
    np.testing.assert_allclose(m.sample(x, np.random.default_rng(0)), m.propagate(x))


def test_validation():
    with pytest.raises(InputError, match="valid names: ca, cv, singer"):
        motion_model("nope", dt=0.1)
    assert motion_model("cv", dt=0.1, q=1.0).dim == 6
    with pytest.raises(InputError, match="dt"):
        constant_velocity(0.0, 1.0)
    with pytest.raises(InputError, match="q"):
        constant_velocity(0.1, -1.0)
    with pytest.raises(InputError, match="square"):
        LinearMotion(np.ones((2, 3)), np.eye(2))
    with pytest.raises(InputError, match="semi-definite"):
        LinearMotion(np.eye(2), -np.eye(2))
