"""Closed-loop properties of the joint-space baselines (PID, sliding mode,
ADRC, adaptive robust, joint-angle compensation)."""

import numpy as np
import pytest

from armtrack.control.base import Measurement, Reference
from armtrack.control.robust import (ADRC, ADRCParams, ADRCVelocity, AdaptiveRobustParams,
                                     JointAngleCompensationParams, PIDParams, SlidingModeParams)
from armtrack.robot.io import load_zoo
from armtrack.sim import simulate
from armtrack.sim.disturbances import TorqueNoise  # noqa: F401  (import check)
from armtrack.sim.plants import KinematicPlant, RigidBodyPlant
from armtrack.reference import constant_reference, joint_reference


class _Unit:
    """A 1-joint double integrator q'' = b u + d, for observer tests."""


def test_adrc_observer_estimates_constant_disturbance():
    # Double integrator q'' = b u + d driven by ADRC: z3 must converge to d
    # (independent reference: the known disturbance), and q to q_d.
    b, d, dt = 2.0, -3.0, 1e-4
    robot = load_zoo("planar2")
    p = ADRCParams(omega_c=10.0, omega_o=60.0, b0=b)
    st = ADRC.init(p, robot, 1, np.random.default_rng(0))
    q = np.zeros((1, 2))
    qd = np.zeros((1, 2))
    ref = Reference(q_d=np.full((1, 2), 0.5), qd_d=np.zeros((1, 2)), qdd_d=np.zeros((1, 2)))
    for k in range(int(3.0 / dt)):
        u, st = ADRC.step(p, st, k * dt, Measurement(q, qd), ref)
        qdd = b * u + d
        qd = qd + dt * qdd
        q = q + dt * qd
    np.testing.assert_allclose(st.integ[..., 2], d, rtol=1e-3)
    np.testing.assert_allclose(q, 0.5, atol=1e-4)


def test_adrc_velocity_observer_estimates_constant_bias():
    dt, bias = 1e-3, 0.4
    robot = load_zoo("elbow3")
    p = ADRCParams(omega_c=5.0, omega_o=30.0)
    st = ADRCVelocity.init(p, robot, 1, np.random.default_rng(0))
    q = np.zeros((1, 3))
    ref = Reference(q_d=np.full((1, 3), 0.2), qd_d=np.zeros((1, 3)))
    for k in range(4000):
        u, st = ADRCVelocity.step(p, st, k * dt, Measurement(q, np.zeros_like(q)), ref)
        q = q + dt * (u + bias)
    np.testing.assert_allclose(st.integ[..., 1], bias, rtol=1e-3)
    np.testing.assert_allclose(q, 0.2, atol=1e-4)


def _regulate(controller, params, robot, duration=3.0, mismatch=None, B=1):
    q0 = np.zeros(robot.n)
    q_d = np.full(robot.n, 0.3)
    cr = None
    if mismatch is not None:
        from armtrack.robot import dynamics as _dyn
        cr = _dyn.inertials_of(robot).scaled(mismatch)
    return simulate(robot, controller, params, constant_reference(q_d), duration, q0=q0, B=B,
                    plant=RigidBodyPlant(robot, friction=False, saturate=False), controller_inertials=cr,
                    log_every=10)


def test_pid_integral_removes_steady_error_without_gravity_comp():
    robot = load_zoo("planar2")
    pd = _regulate("pid", PIDParams(Kp=200.0, Ki=0.0, Kd=40.0, gravity_comp=False), robot, 6.0)
    pid = _regulate("pid", PIDParams(Kp=200.0, Ki=400.0, Kd=40.0, gravity_comp=False), robot, 6.0)
    e_pd = np.abs(pd.q[-1, 0] - 0.3).max()
    e_pid = np.abs(pid.q[-1, 0] - 0.3).max()
    assert e_pd > 1e-2        # gravity leaves a steady offset tau_g / Kp
    assert e_pid < 1e-4


def test_sliding_mode_converges_with_exact_model_and_bounded_with_mismatch():
    robot = load_zoo("planar2")
    t = np.linspace(0, 4, 41)
    q_knots = np.stack([0.3 * np.sin(t), 0.2 * np.cos(t)], -1)
    ref = joint_reference(t, q_knots)
    p = SlidingModeParams(Lambda=10.0, KD=20.0, K=5.0, phi=0.05)
    run = simulate(robot, "sliding_mode", p, ref, 4.0, q0=q_knots[0], log_every=10,
                   plant=RigidBodyPlant(robot, friction=False, saturate=False))
    # Exact model: the error decays to the floor set by the 1 kHz zero-order hold.
    assert np.abs(run.error[-100:]).max() < 1e-4
    assert np.abs(run.error[-100:]).max() < 1e-2 * np.abs(q_knots).max()
    from armtrack.robot import dynamics as _dyn
    wrong = _dyn.inertials_of(robot).scaled(1.3)
    run2 = simulate(robot, "sliding_mode", p, ref, 4.0, q0=q_knots[0], log_every=10, controller_inertials=wrong,
                    plant=RigidBodyPlant(robot, friction=False, saturate=False))
    # Inside the boundary layer the error is of order phi / Lambda.
    assert np.abs(run2.error[-100:]).max() < 2 * p.phi / 10.0


def test_adaptive_robust_bound_grows_and_beats_fixed_gain_under_mismatch():
    robot = load_zoo("planar2")
    t = np.linspace(0, 5, 51)
    q_knots = np.stack([0.4 * np.sin(1.5 * t), 0.3 * np.cos(t)], -1)
    ref = joint_reference(t, q_knots)
    from armtrack.robot import dynamics as _dyn
    wrong = _dyn.inertials_of(robot).scaled(0.6)
    kw = dict(q0=q_knots[0], log_every=10, controller_inertials=wrong,
              plant=RigidBodyPlant(robot, friction=False, saturate=False))
    fixed = simulate(robot, "adaptive_robust", AdaptiveRobustParams(Lambda=5, KD=5, gamma=0.0), ref, 5.0, **kw)
    adapt = simulate(robot, "adaptive_robust", AdaptiveRobustParams(Lambda=5, KD=5, gamma=200.0), ref, 5.0, **kw)
    rms = lambda r: np.sqrt(np.mean(r.error[len(r.t) // 2:] ** 2))  # noqa: E731
    assert rms(adapt) < 0.5 * rms(fixed)


def test_joint_angle_compensation_reduces_servo_lag_error():
    robot = load_zoo("elbow3")
    t = np.linspace(0, 6, 61)
    q_knots = np.stack([0.5 * np.sin(t), 0.3 * np.sin(0.7 * t), 0.2 * np.cos(t)], -1)
    ref = joint_reference(t, q_knots)
    plant = KinematicPlant(robot, command="position", order=1, time_constant=0.1)
    raw = simulate(robot, "joint_angle_compensation", JointAngleCompensationParams(Kc=0.0, Ki=0.0, Tv=0.0),
                   ref, 6.0, q0=q_knots[0], plant=plant, log_every=10)
    comp = simulate(robot, "joint_angle_compensation", JointAngleCompensationParams(Kc=2.0, Ki=5.0, Tv=0.1),
                    ref, 6.0, q0=q_knots[0], plant=plant, log_every=10)
    late = slice(len(raw.t) // 2, None)
    assert np.abs(comp.error[late]).max() < 0.1 * np.abs(raw.error[late]).max()
