"""Task-space PD: CLIK convergence rate, fused kernel == simulate(), RAC error dynamics."""

import numpy as np
import pytest

from armtrack.control.task_pd import ResolvedAccelerationParams, TaskPDParams, TaskReference, dls_solve
from armtrack.errors import InputError
from armtrack.robot import kinematics as kin
from armtrack.robot.io import load_zoo
from armtrack.sim import KinematicPlant, RigidBodyPlant, simulate


@pytest.fixture(scope="module")
def arm():
    return load_zoo("elbow3")


Q0 = np.array([0.3, -0.4, 1.6])


def static_ref(p):
    p = np.asarray(p, float)
    return TaskReference(lambda t: (np.broadcast_to(p, (len(t), 3)), np.zeros((len(t), 3)), np.zeros((len(t), 3))))


def helix(t):
    z = np.zeros_like(t)
    return (np.stack([0.5 * np.sin(t), 0.5 * np.cos(t), 0.5 + 0.05 * t], -1),
            np.stack([0.5 * np.cos(t), -0.5 * np.sin(t), 0.05 + z], -1),
            np.stack([-0.5 * np.sin(t), -0.5 * np.cos(t), z], -1))


def test_dls_solve_exact_and_damped(arm):
    J = kin.jacobian(arm, np.array([Q0, Q0 + 0.2]))[:, :3]
    v = np.array([[0.1, -0.2, 0.3], [0.0, 0.1, 0.0]])
    np.testing.assert_allclose(dls_solve(J, v, 0.0), np.linalg.solve(J, v[..., None])[..., 0], atol=1e-12)
    lam = 0.1
    ref = np.linalg.solve(np.swapaxes(J, 1, 2) @ J + lam**2 * np.eye(3), np.einsum("bmn,bm->bn", J, v)[..., None])
    np.testing.assert_allclose(dls_solve(J, v, lam), ref[..., 0], atol=1e-12)


def test_clik_converges_at_rate_kp(arm):
    # Reachable static target near Q0; servo lag T = 1 ms << 1/Kp, so e(t) ~ e0 exp(-Kp t); the exact
    # linear rate is the slow root of T s^2 + s + Kp = 0, i.e. Kp (1 + T Kp + ...).
    target = kin.fkine(arm, Q0 + np.array([0.05, -0.04, 0.03]))[:3, 3]
    plant = KinematicPlant(arm, time_constant=1e-3, vlim=np.full(3, 100.0))
    Kp = np.array([5.0, 10.0, 20.0])
    log = simulate(arm, "task_pd_clik", TaskPDParams(Kp=Kp[:, None], Td=0.0, period=1e-4, damping=0.0),
                   static_ref(target), 0.3, q0=np.broadcast_to(Q0, (3, 3)), plant=plant, dt=1e-4, log_every=100)
    e = np.linalg.norm(target - log.tool_pos, axis=-1)           # (T, B)
    for b, k in enumerate(Kp):
        # Fit the decay rate of log e over the run (the nonlinear map only bends e's direction).
        rate = -np.polyfit(log.t[5:], np.log(e[5:, b]), 1)[0]
        assert rate == pytest.approx(k, rel=0.03)
        slow = (1 - np.sqrt(1 - 4e-3 * k)) / 2e-3
        # After the servo's start-up (about T), e decays as exp(-slow t).
        np.testing.assert_allclose(e[1:, b], e[1, b] * np.exp(-slow * (log.t[1:] - log.t[1])), rtol=0.01,
                                   atol=1e-7)
    assert e[-1, 2] < 1e-2 * e[0, 2]


def test_clik_td_slows_first_order_loop(arm):
    # Ideal servo: (1 + Td) e' = -Kp e.
    target = kin.fkine(arm, Q0 + 0.03)[:3, 3]
    plant = KinematicPlant(arm, time_constant=1e-3, vlim=np.full(3, 100.0))
    log = simulate(arm, "task_pd_clik", TaskPDParams(Kp=10.0, Td=1.0, period=1e-4, damping=0.0),
                   static_ref(target), 0.3, q0=Q0, plant=plant, dt=1e-4, log_every=100)
    e = np.linalg.norm(target - log.tool_pos[:, 0], axis=-1)
    rate = -np.polyfit(log.t[5:], np.log(e[5:]), 1)[0]
    assert rate == pytest.approx(5.0, rel=0.05)


@pytest.mark.two_paths
def test_fused_equals_simulate_and_batch_equals_single(arm):
    ref = TaskReference(helix)
    plant = KinematicPlant(arm)
    from armtrack.robot.ik import ik_elbow3
    q0 = ik_elbow3(arm, helix(np.array([0.0]))[0][0]).q[0]
    kp = np.array([50.0, 300.0, 900.0])
    td = np.array([0.0, 1.0, 3.0])
    log = simulate(arm, "task_pd_clik", TaskPDParams(Kp=kp[:, None], Td=td[:, None], period=2e-3), ref, 0.4,
                   q0=np.broadcast_to(q0, (3, 3)), plant=plant, dt=1e-3, control_rate=500, log_every=20)
    kw = dict(q0=np.broadcast_to(q0, (3, 3)), plant=plant, dt=1e-3, control_rate=500, log_every=20)
    fr = simulate(arm, "task_pd_clik", TaskPDParams(Kp=kp[:, None], Td=td[:, None], period=2e-3), ref, 0.4,
                  fast=True, **kw)
    np.testing.assert_allclose(fr.tool_pos, log.tool_pos, atol=1e-12)
    np.testing.assert_allclose(fr.q, log.q, atol=1e-12)
    np.testing.assert_allclose(fr.qd, log.qd, atol=1e-9)
    for b in range(3):
        one = simulate(arm, "task_pd_clik", TaskPDParams(Kp=kp[b], Td=td[b], period=2e-3), ref, 0.4, q0=q0,
                       plant=plant, dt=1e-3, control_rate=500, log_every=20, fast=True)
        # Batched vs single episode of the fused loop: to rounding (1e-12 m on |p| ~ 0.5 m), not bit for bit.
        np.testing.assert_allclose(one.tool_pos[:, 0], fr.tool_pos[:, b], rtol=0, atol=1e-12)
        np.testing.assert_allclose(one.q[:, 0], fr.q[:, b], rtol=0, atol=1e-12)


def test_fused_loop_names_the_diverging_episode(arm):
    from armtrack.errors import DivergenceError
    ref = TaskReference(helix)
    plant = KinematicPlant(arm, time_constant=1e-3, vlim=np.full(3, np.inf))
    from armtrack.robot.ik import ik_elbow3
    q0 = ik_elbow3(arm, helix(np.array([0.0]))[0][0]).q[0]
    # Kp h = 5 >> 2: the discrete integrator is unstable.
    with pytest.raises(DivergenceError) as ei:
        simulate(arm, "task_pd_clik", TaskPDParams(Kp=np.array([[100.0], [5000.0]]), Td=0.0, period=1e-3), ref,
                 0.5, q0=np.broadcast_to(q0, (2, 3)), plant=plant, dt=1e-3, fast=True)
    assert ei.value.state["episode"] == 1


def test_rac_exact_model_error_dynamics(arm):
    # Static target, exact model, no saturation: e'' + Td e' + Kp e = 0 (critically damped, Kp = 100).
    target = kin.fkine(arm, Q0 + np.array([0.02, -0.02, 0.02]))[:3, 3]
    plant = RigidBodyPlant(arm, saturate=False, friction=False)
    log = simulate(arm, "task_pd_rac", ResolvedAccelerationParams(Kp=100.0, Td=20.0, damping=0.0),
                   static_ref(target), 0.6, q0=Q0, plant=plant, dt=1e-3, log_every=10)
    e = np.linalg.norm(target - log.tool_pos[:, 0], axis=-1)
    t = log.t
    np.testing.assert_allclose(e, e[0] * (1 + 10 * t) * np.exp(-10 * t), rtol=0.02, atol=2e-5)
