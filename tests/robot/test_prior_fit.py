"""identification.prior_fit: the closed-form Gaussian-prior counterpart of physical_fit."""

import numpy as np

from armtrack.robot import identification as ID
from armtrack.robot import regressor as RG
from armtrack.robot.io import load_zoo


def _data(robot, rng, T=400, scale=1.1):
    q = robot.random_q(rng, T)
    qd, qdd = rng.standard_normal(q.shape), 3 * rng.standard_normal(q.shape)
    truth = RG.pi_of(robot) * scale
    W = RG.regressor(robot, q, qd, qdd, friction=True)
    tau = W @ truth + 1e-3 * rng.standard_normal(q.shape)
    return W, tau, truth


def test_a_weak_prior_reproduces_the_estimated_combinations():
    robot = load_zoo("elbow3")
    rng = np.random.default_rng(0)
    W, tau, truth = _data(robot, rng)
    bp = ID.base_parameters_from(W.reshape(-1, W.shape[-1]))
    est = ID.estimate(bp.reduce(W), tau)
    pi = ID.prior_fit(bp, est, RG.pi_of(robot), prior_weight=1e-6)
    np.testing.assert_allclose(bp.K @ pi, est.pi_base, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(bp.K @ pi, bp.K @ truth, rtol=1e-2, atol=1e-3)


def test_what_the_data_do_not_see_stays_at_the_prior():
    robot = load_zoo("elbow3")
    rng = np.random.default_rng(1)
    W, _, truth = _data(robot, rng)
    W[..., 12] = 0.0                                   # joint 1's Coulomb column: not excited
    tau = W @ truth
    bp = ID.base_parameters_from(W.reshape(-1, W.shape[-1]))
    assert np.all(bp.K[:, 12] == 0)
    est = ID.estimate(bp.reduce(W), tau + 1e-3 * rng.standard_normal(tau.shape))
    prior = RG.pi_of(robot)
    prior[12] = 0.37
    pi = ID.prior_fit(bp, est, prior)
    assert abs(pi[12] - 0.37) < 1e-9
