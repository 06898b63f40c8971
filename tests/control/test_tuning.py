"""Tuners of armtrack.control.tuning against independent references.

* The batched central differences against analytic Jacobians, and the
  derivative of a *simulated* closed-loop cost against the closed form of
  the same cost (a Lyapunov equation, solved by SciPy, for a unit mass
  under PD: independent of the simulator).
* Levenberg-Marquardt on Rosenbrock's residuals (known minimum, and a box
  that cuts it off: the KKT point on the bound), CEM on a quadratic.
* The issue's 12-gain problem, shortened: LM within 1 % of a CEM search
  with many more candidates, in <= 10 batched evaluations.
"""

import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

from armtrack.control.tuning import cross_entropy, fd_jacobian, fd_lanes, levenberg_marquardt
from armtrack.errors import InputError


def _f(Z):
    z0, z1 = Z[:, 0], Z[:, 1]
    return np.stack([np.sin(z0) * z1, z0 ** 3 - 2 * z1, np.exp(0.3 * z0 * z1)], axis=1)


def test_central_differences_of_all_parameters_in_one_batch():
    z, h = np.array([0.4, -1.3]), 1e-4
    Zl = fd_lanes(z, h)
    assert Zl.shape == (5, 2) and np.array_equal(Zl[0], z)
    r0, J = fd_jacobian(_f(Zl), h)
    z0, z1 = z
    Jx = np.array([[np.cos(z0) * z1, np.sin(z0)], [3 * z0 ** 2, -2.0],
                   [0.3 * z1 * np.exp(0.3 * z0 * z1), 0.3 * z0 * np.exp(0.3 * z0 * z1)]])
    np.testing.assert_allclose(r0, _f(z[None])[0], rtol=0, atol=0)
    np.testing.assert_allclose(J, Jx, rtol=1e-7, atol=1e-9)      # O(h^2) = 1e-8 relative
    with pytest.raises(InputError):
        fd_jacobian(np.zeros((4, 3)), h)


def _rosen(Z):
    return np.stack([10 * (Z[:, 1] - Z[:, 0] ** 2), 1 - Z[:, 0]], axis=1)


def test_levenberg_marquardt_finds_rosenbrocks_minimum_and_a_bound_kkt_point():
    res = levenberg_marquardt(_rosen, [-1.2, 1.0], [-2, -2], [2, 2], h=1e-6, max_evals=40)
    np.testing.assert_allclose(res.z, [1.0, 1.0], atol=1e-6)
    assert res.cost < 1e-12 and np.all(np.diff(res.history_best) <= 0)
    # Box z0 <= 0.5: the constrained minimum of (1 - z0)^2 + 100 (z1 - z0^2)^2 is (0.5, 0.25).
    res = levenberg_marquardt(_rosen, [-1.2, 1.0], [-2, -2], [0.5, 2], h=1e-6, max_evals=40)
    np.testing.assert_allclose(res.z, [0.5 - 1e-6, 0.25 - 1e-6], atol=1e-5)


def test_cross_entropy_finds_a_quadratic_minimum():
    c = np.array([0.3, -0.7, 1.1])
    res = cross_entropy(lambda Z: Z - c, [-2] * 3, [2] * 3, np.random.default_rng(1), candidates=600,
                        per_generation=60)
    assert np.linalg.norm(res.z - c) < 0.05
    assert res.evaluations == 10 and np.all(np.diff(res.history_best) <= 0)


def _unit_mass():
    from armtrack.robot.model import Link, Robot
    # One prismatic joint (along the base z axis) carrying 1 kg; no gravity, no friction.
    return Robot("mass", [Link(joint="prismatic", mass=1.0, qlim=[-10.0, 10.0])],
                 gravity=np.zeros(3))


def _closed_form_cost(kp, kd, e0):
    """int_0^inf e^2 dt for e'' + kd e' + kp e = 0, e(0) = e0, e'(0) = 0 (unit mass)."""
    A = np.array([[0.0, 1.0], [-kp, -kd]])
    P = solve_continuous_lyapunov(A.T, -np.diag([1.0, 0.0]))
    x0 = np.array([e0, 0.0])
    return float(x0 @ P @ x0)


def test_gradient_of_a_simulated_cost_matches_the_closed_form():
    """d/d(log K) of sum(e^2) dt from batched central differences of simulate vs the Lyapunov closed form."""
    from armtrack.control.basic import PDParams
    from armtrack.sim import RigidBodyPlant, constant_reference, simulate
    arm = _unit_mass()
    dt, T, e0 = 1e-4, 8.0, 0.1

    def evaluate(Z):
        Kp, Kd = np.exp(Z[:, :1]), np.exp(Z[:, 1:])
        log = simulate(arm, "pd", PDParams(Kp=Kp, Kd=Kd, gravity_comp=False), constant_reference([0.0]), T,
                       q0=np.full((len(Z), 1), -e0), plant=RigidBodyPlant(arm, friction=False, saturate=False),
                       dt=dt, log_every=1, log_tool=False, fast=True)
        e = log.error[:, :, 0].T                                  # (b, T)
        # Trapezoid rule: sum(r^2) = int e^2 dt to O(dt^2).
        w = np.full(e.shape[1], dt)
        w[[0, -1]] = dt / 2
        return e * np.sqrt(w)
    z = np.log([40.0, 5.0])
    h = 1e-4
    r0, J = fd_jacobian(evaluate(fd_lanes(z, h)), h)
    grad_sim = 2 * J.T @ r0
    c = lambda zz: _closed_form_cost(np.exp(zz[0]), np.exp(zz[1]), e0)
    grad_cf = np.array([(c(z + h * ei) - c(z - h * ei)) / (2 * h) for ei in np.eye(2)])
    # The controller's zero-order hold delays the command by ~dt/2: O(dt) relative
    # differences from the continuous closed form (2 % at dt = 1 ms, 0.2 % here).
    assert float(r0 @ r0) == pytest.approx(c(z), rel=5e-4)
    np.testing.assert_allclose(grad_sim, grad_cf, rtol=4e-3)


def test_twelve_gains_lm_reaches_the_cem_cost_in_ten_evaluations():
    from armtrack.experiments.tuning_runs import PDNoiseProblem
    P = PDNoiseProblem(duration=0.5)
    S = P.scan(25)                                     # evaluation 1: one batched scan
    z0 = S[int(np.argmin(P.cost(S)))]
    lm = levenberg_marquardt(P.evaluate, z0, P.lo, P.hi, h=1e-3, max_evals=9)
    ce = cross_entropy(P.evaluate, P.lo, P.hi, np.random.default_rng(0), candidates=400, per_generation=80)
    assert 1 + lm.evaluations <= 10 and lm.lanes == 25
    assert lm.cost <= 1.01 * ce.cost, (lm.cost, ce.cost)
    # A real trade-off: every stiffness lies strictly inside the stability box (some
    # damping gains go to their lower bound: see PDNoiseProblem).
    n = P.n
    assert np.all(lm.z[:n] > P.lo[:n] + 1e-2) and np.all(lm.z[:n] < P.hi[:n] - 1e-2)
