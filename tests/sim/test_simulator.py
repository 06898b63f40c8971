"""Closed-loop properties of the simulator (no snapshots)."""

import numpy as np
import pytest
import scipy.linalg

from armtrack.control.base import Controller, Measurement, Reference
from armtrack.control.basic import PD, ComputedTorque, ComputedTorqueParams, PDParams
from armtrack.errors import DivergenceError, InputError
from armtrack.robot import dynamics as D
from armtrack.robot import kinematics as kin
from armtrack.sim import (ForceImpulse, ForceStep, KinematicPlant, PayloadStep, RigidBodyPlant,
                          RunLog, TorqueNoise, constant_reference, joint_reference,
                          mechanical_energy, simulate)

from conftest import sine_ref

Q0P = np.array([0.1, 0.4, -0.6, 0.2, 0.5, -0.3])


# ---------------------------------------------------------------- energy
def _energy_drift(robot, dt, duration, q0, qd0, fast):
    """Undamped, unforced arm (zero torque, no friction), RK4: (max |E - E0|, ptp KE, log)."""
    plant = RigidBodyPlant(robot, friction=False)
    log = simulate(robot, PD, PDParams(Kp=0.0, Kd=0.0, gravity_comp=False), constant_reference(q0), duration,
                   q0=q0, qd0=qd0, plant=plant, dt=dt, log_every=max(1, int(round(0.01 / dt))), log_tool=False,
                   fast=fast)
    assert log.meta["fast"] == fast and np.all(log.tau == 0)
    E = mechanical_energy(robot, log.q[:, 0], log.qd[:, 0])
    ke = 0.5 * np.einsum("ti,tij,tj->t", log.qd[:, 0], D.mass_matrix(robot, log.q[:, 0]), log.qd[:, 0])
    return np.max(np.abs(E - E[0])), np.ptp(ke), log


def _check_rk4_energy(drift, exchanged, bound):
    # RK4's global error is O(dt^4): halving dt divides the energy drift by 2^4 = 16
    # (measured 16.0; 12..20 is order 3.6..4.3; roundoff, ~1e-13 J here, is far below).
    # A bug in the integrator's stage weights drops the order and fails this first.
    np.testing.assert_allclose(drift[2e-3] / drift[1e-3], 16.0, rtol=0.25)
    # And the drift itself, relative to the energy moved between kinetic and potential
    # (so an arbitrary zero of the potential does not hide it).
    assert drift[1e-3] / exchanged < bound, drift[1e-3] / exchanged
    assert exchanged > 1.0             # energy really was exchanged between KE and PE


def test_energy_conservation_puma_rk4(puma):
    """Zero torque, no friction, fused loop, 10 s: drift ~ dt^4, 4e-12 of the exchanged energy at 1 kHz."""
    qd0 = np.array([0.5, -0.4, 0.3, 0.8, -0.6, 0.7])
    drift, ex = {}, {}
    for dt in (2e-3, 1e-3):
        drift[dt], ex[dt], _ = _energy_drift(puma, dt, 10.0, Q0P, qd0, fast=True)
    _check_rk4_energy(drift, ex[1e-3], 1e-10)


def test_energy_conservation_numpy_path_random_chain():
    """The same on the NumPy path (random 4-link chain, 0.3 s): measured 7e-12 of the exchanged energy.

    (This replaces a check ``drift / ptp(E) < 1e-6 or ...`` whose first clause could
    never hold: drift = max |E - E0| is at least half of ptp(E), so the ratio is >= 0.5.)
    """
    from armtrack.robot.random_chain import random_robot
    r = random_robot(np.random.default_rng(7), 4)
    drift, ex = {}, {}
    for dt in (2e-3, 1e-3):
        drift[dt], ex[dt], _ = _energy_drift(r, dt, 0.3, np.full(4, 0.3), np.full(4, 0.5), fast=False)
    _check_rk4_energy(drift, ex[1e-3], 1e-10)


# ---------------------------------------------------------------- fast == numpy
def test_fused_numba_loop_equals_numpy_path(puma):
    ref = sine_ref(Q0P, 0.3, np.array([1.0, 0.8, 1.2, 1.5, 1.1, 0.9]))
    Kp = np.array([[100.0] * 6, [60.0] * 6])
    kw = dict(q0=np.stack([Q0P + 0.05, Q0P - 0.03]), duration=0.1, log_every=3)
    for fam, p in ((ComputedTorque, ComputedTorqueParams(Kp=Kp, Kd=20.0, friction_comp=True)),
                   (PD, PDParams(Kp=Kp, Kd=10.0, gravity_comp=True))):
        a = simulate(puma, fam, p, ref, fast=False, **kw)
        b = simulate(puma, fam, p, ref, fast=True, **kw)
        assert b.meta["fast"] and not a.meta["fast"]
        for k in ("q", "qd", "qdd", "tau"):
            np.testing.assert_allclose(getattr(b, k), getattr(a, k), rtol=0, atol=1e-10)


@pytest.mark.parametrize("fam", ["computed_torque", "pd"])
def test_fused_step_is_the_reference_dynamics(puma, fam):
    """Every logged fused step against the NumPy reference of robot.dynamics (backend="numpy").

    Per-episode plant inertials (payloads), a per-episode controller model and
    friction in the plant (sign model, ``plant.has_friction``) and in computed
    torque's compensation: the logged qdd is the plant's forward dynamics at the
    logged (q, qd, tau), the logged tau is the controller law on its own model.
    Tolerance: ~1e-12 relative to |qdd| ~ 1e2 rad/s^2 and |tau| ~ 1e2 N m, summed
    in a different order by the NumPy path.
    """
    ref = sine_ref(Q0P, 0.3, np.array([1.0, 0.8, 1.2, 1.5, 1.1, 0.9]))
    B = 3
    p_in = D.inertials_of(puma).with_payload(np.array([0.0, 1.5, 3.0]), com=(0.0, 0.0, 0.05))
    c_in = D.inertials_of(puma).scaled(np.array([[1.0] * 6, [1.1] * 6, [0.9, 1.0, 1.2, 1.0, 0.8, 1.0]]))
    plant = RigidBodyPlant(puma, inertials=p_in)
    assert plant.has_friction
    Kp = np.array([[100.0] * 6, [60.0] * 6, [150.0] * 6])
    p = (ComputedTorqueParams(Kp=Kp, Kd=20.0, friction_comp=True) if fam == "computed_torque"
         else PDParams(Kp=Kp, Kd=10.0, gravity_comp=True))
    log = simulate(puma, fam, p, ref, 0.05, q0=np.stack([Q0P + 0.05, Q0P - 0.03, Q0P]), plant=plant,
                   controller_inertials=c_in, fast=True, log_every=5, log_tool=False)
    assert log.meta["fast"] and log.q.shape == (11, B, 6)
    q, qd, tau = log.q, log.qd, log.tau
    qdd = D.forward_dynamics(puma, q, qd, tau, inertials=p_in, friction=True, backend="numpy")
    np.testing.assert_allclose(log.qdd, qdd, rtol=0, atol=1e-9)
    e, ed = log.ref["q_d"] - q, log.ref["qd_d"] - qd
    if fam == "computed_torque":
        v = log.ref["qdd_d"] + 20.0 * ed + Kp * e
        expect = D.rnea(puma, q, qd, v, inertials=c_in, friction=True, backend="numpy")
    else:
        expect = Kp * e + 10.0 * ed + D.gravity_torque(puma, q, inertials=c_in, backend="numpy")
    np.testing.assert_allclose(tau, expect, rtol=0, atol=1e-9)


# ---------------------------------------------------------------- computed torque
def _linear_error(e0, ed0, Kp, Kd, t):
    A = np.array([[0.0, 1.0], [-Kp, -Kd]])
    return np.array([(scipy.linalg.expm(A * ti) @ np.array([e0, ed0]))[0] for ti in t])


@pytest.mark.parametrize("Kp,Kd", [(100.0, 20.0), (400.0, 10.0)])
def test_computed_torque_exact_model_follows_linear_error_ode(puma, Kp, Kd):
    """e'' + Kd e' + Kp e = 0 per joint; the torque ZOH perturbs it by O(dt) (checked: 10x per decade)."""
    w = np.array([1.0, 0.8, 1.2, 1.5, 1.1, 0.9])
    A = 0.3
    ref = sine_ref(Q0P, A, w)
    e0 = np.array([0.05, -0.04, 0.03, 0.06, -0.05, 0.02])
    ed0 = A * w                                       # starts at rest: e' = qd_d(0) - 0
    plant = RigidBodyPlant(puma, friction=False)      # Coulomb friction is not smooth enough for RK4
    dev = {}
    for dt in (1e-3, 1e-4):
        log = simulate(puma, ComputedTorque, ComputedTorqueParams(Kp=Kp, Kd=Kd), ref, 0.5, plant=plant,
                       q0=Q0P - e0, dt=dt, log_every=int(round(0.01 / dt)), log_tool=False)
        dev[dt] = np.array([np.max(np.abs(log.error[:, 0, j] - _linear_error(e0[j], ed0[j], Kp, Kd, log.t)))
                            / np.max(np.abs(_linear_error(e0[j], ed0[j], Kp, Kd, log.t))) for j in range(6)])
    assert np.all(dev[1e-4] < 2e-3)
    np.testing.assert_allclose(dev[1e-3] / dev[1e-4], 10.0, rtol=0.1)


def test_computed_torque_closed_form_liu_linear_error(liu):
    ref = sine_ref([0.3, 0.5], [0.4, 0.3], [1.0, 1.3])
    e0 = np.array([0.1, -0.08])
    log = simulate(liu, "computed_torque", ComputedTorqueParams(Kp=100.0, Kd=20.0), ref, 0.5,
                   q0=np.array([0.3, 0.5]) - e0, dt=2e-4, log_every=25, log_tool=False)
    for j, ed0 in enumerate([0.4, 0.39]):
        ea = _linear_error(e0[j], ed0, 100.0, 20.0, log.t)
        assert np.max(np.abs(log.error[:, 0, j] - ea)) < 2e-3 * np.max(np.abs(ea))


# ---------------------------------------------------------------- batch, seeds, logs
def _liu_run(liu, seed, B, Kp, mass, **kw):
    return simulate(liu, PD, PDParams(Kp=Kp, Kd=15.0), constant_reference([0.5, 0.2]), 0.3,
                    q0=np.array([0.2, 0.1]), B=B, seed=seed,
                    disturbances=[TorqueNoise(0.5), PayloadStep(0.1, mass)], **kw)


def test_batch_equals_loop_of_single_runs(liu):
    seeds = [11, 12, 13]
    Kp = np.array([[50.0, 40.0], [80.0, 60.0], [120.0, 90.0]])
    mass = np.array([0.0, 0.5, 1.0])
    batch = _liu_run(liu, seeds, 3, Kp, mass)
    for b in range(3):
        one = _liu_run(liu, seeds[b], 1, Kp[b], mass[b])
        for k in ("q", "qd", "qdd", "tau", "tool_pos", "error"):
            np.testing.assert_allclose(getattr(batch, k)[:, b], getattr(one, k)[:, 0], rtol=0, atol=1e-12)
        # The noise is the same per-episode stream scaled by std, but batch and single run
        # are two paths (other array shapes): agreement to rounding, |tau_dist| ~ 1 N m.
        np.testing.assert_allclose(batch.extra["tau_dist"][:, b], one.extra["tau_dist"][:, 0], rtol=0, atol=1e-13)


def test_batch_equals_loop_fused(puma):
    ref = sine_ref(Q0P, 0.2, 1.0)
    q0 = np.stack([Q0P + 0.02, Q0P - 0.04])
    Kp = np.array([[100.0] * 6, [30.0] * 6])
    batch = simulate(puma, ComputedTorque, ComputedTorqueParams(Kp=Kp, Kd=12.0), ref, 0.2, q0=q0)
    for b in range(2):
        one = simulate(puma, ComputedTorque, ComputedTorqueParams(Kp=Kp[b], Kd=12.0), ref, 0.2, q0=q0[b])
        np.testing.assert_allclose(batch.q[:, b], one.q[:, 0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.tau[:, b], one.tau[:, 0], rtol=0, atol=1e-9)


def test_seeded_noise_reproduces_bit_for_bit(liu):
    a = _liu_run(liu, 5, 2, 50.0, 0.5)
    b = _liu_run(liu, 5, 2, 50.0, 0.5)
    c = _liu_run(liu, 6, 2, 50.0, 0.5)
    assert a.equals(b)
    assert not np.array_equal(a.q, c.q)
    assert not np.array_equal(a.q[:, 0], a.q[:, 1])      # episodes get their own streams
    assert np.std(a.extra["tau_dist"]) == pytest.approx(0.5, rel=0.1)


def test_runlog_save_load_roundtrip(liu, tmp_path):
    log = _liu_run(liu, 3, 2, 50.0, np.array([0.2, 0.4]), log_every=7, run_dir=tmp_path / "run")
    assert (tmp_path / "run" / "runlog.npz").is_file() and (tmp_path / "run" / "runlog.json").is_file()
    back = RunLog.load(tmp_path / "run")
    assert back.equals(log)
    assert back.meta == log.meta and back.meta["log_every"] == 7
    np.testing.assert_array_equal(back.t, np.arange(len(back.t)) * 7e-3)
    np.testing.assert_allclose(back.tool_T()[..., :3, 3], log.tool_pos)
    Tk = kin.fkine(liu, log.q[-1])
    np.testing.assert_allclose(back.tool_T()[-1], Tk, atol=1e-12)


def test_decimated_log_is_a_subsample(liu):
    full = _liu_run(liu, 3, 1, 50.0, 0.0)
    dec = _liu_run(liu, 3, 1, 50.0, 0.0, log_every=10)
    np.testing.assert_array_equal(dec.q, full.q[::10])
    np.testing.assert_array_equal(dec.tau, full.tau[::10])


def test_progress_reports_fractions_of_the_run(puma):
    ref = sine_ref(Q0P, 0.3, np.array([1.0, 0.8, 1.2, 1.5, 1.1, 0.9]))
    p = PDParams(Kp=100.0, Kd=10.0, gravity_comp=True)
    for fast in (False, True):
        seen = []
        a = simulate(puma, PD, p, ref, q0=Q0P[None], duration=0.2, fast=fast, progress=seen.append)
        b = simulate(puma, PD, p, ref, q0=Q0P[None], duration=0.2, fast=fast)
        np.testing.assert_array_equal(a.q, b.q)                    # reporting changes nothing
        assert seen == sorted(seen) and seen[-1] == 1.0
        if fast:
            assert seen == [1.0]                                   # the fused loop: its end only
        else:
            assert 100 <= len(seen) <= 103 and seen[0] == 0.0      # about every 1 % of 200 steps


# ---------------------------------------------------------------- divergence
def test_huge_gain_diverges_and_writes_nothing(liu, tmp_path):
    with pytest.raises(DivergenceError) as ei:
        simulate(liu, PD, PDParams(Kp=1e9, Kd=0.0), constant_reference([1.0, 1.0]), 1.0, q0=[0.0, 0.0],
                 run_dir=tmp_path / "run")
    err = ei.value
    assert err.t is not None and 0 < err.t < 1.0
    assert err.state["episode"] == 0 and err.state["q"].shape == (2,)
    assert "episode 0" in str(err) and "t =" in str(err)
    assert not (tmp_path / "run").exists()




def test_nan_injected_reports_episode_and_time(liu):
    class NaNCtrl(Controller):
        command_type = "torque"

        @staticmethod
        def init(params, robot, B, rng, inertials=None):
            return None

        @staticmethod
        def step(params, state, t, meas, ref):
            tau = np.zeros_like(meas.q)
            if t >= 0.05:
                tau[1, 0] = np.nan
            return tau, state

    with pytest.raises(DivergenceError) as ei:
        simulate(liu, NaNCtrl, object(), constant_reference([0, 0]), 0.2, q0=np.zeros((3, 2)))
    assert ei.value.state["episode"] == 1
    assert ei.value.t == pytest.approx(0.05, abs=1.5e-3)


def test_fused_path_divergence(puma):
    with pytest.raises(DivergenceError) as ei:
        simulate(puma, PD, PDParams(Kp=1e8, Kd=0.0, gravity_comp=False), constant_reference(Q0P + 1),
                 1.0, q0=np.stack([Q0P, Q0P + 1]), fast=True)
    assert ei.value.state["episode"] == 0 and 0 < ei.value.t < 1.0


# ---------------------------------------------------------------- disturbances
def test_payload_step_changes_dynamics_at_scheduled_time(liu):
    ref = constant_reference([0.5, 0.2])
    kw = dict(q0=[0.5, 0.2], duration=0.4)
    base = simulate(liu, PD, PDParams(Kp=50.0, Kd=10.0), ref, **kw)
    pay = simulate(liu, PD, PDParams(Kp=50.0, Kd=10.0), ref, disturbances=[PayloadStep(0.2, 0.5)], **kw)
    k = 200
    # Bit for bit: before the step both runs take the same path with the same inertials.
    np.testing.assert_array_equal(pay.q[:k + 1], base.q[:k + 1])      # identical up to the step
    np.testing.assert_array_equal(pay.qdd[:k], base.qdd[:k])
    assert np.all(pay.extra["payload"][:k] == 0) and np.all(pay.extra["payload"][k:] == 0.5)
    # At the step the plant accelerates with the payload model, the controller does not know it.
    inr = D.inertials_of(liu).with_payload(0.5)
    qdd = D.forward_dynamics(liu, pay.q[k], pay.qd[k], pay.tau[k], inertials=inr)
    np.testing.assert_allclose(pay.qdd[k], qdd, atol=1e-12)
    assert np.abs(pay.qdd[k] - base.qdd[k]).max() > 0.1
    assert np.abs(pay.q[-1] - base.q[-1]).max() > 1e-3                 # gravity comp now wrong


def test_force_step_and_impulse_enter_as_J_transpose(puma):
    w = np.array([0.0, 0.0, -20.0, 1.0, 0.0, 0.0])
    log = simulate(puma, PD, PDParams(Kp=200.0, Kd=30.0), constant_reference(Q0P), 0.1, q0=Q0P,
                   disturbances=[ForceStep(0.05, w), ForceImpulse(0.02, 10 * w)])
    J = kin.jacobian(puma, log.q[:, 0])
    expect = np.einsum("tij,i->tj", J, w)
    td = log.extra["tau_dist"][:, 0]
    np.testing.assert_allclose(td[50:], expect[50:], atol=1e-12)
    assert np.all(td[:20] == 0) and np.all(td[21:50] == 0)
    np.testing.assert_allclose(td[20] * 1e-3, 10 * expect[20], atol=1e-12)   # impulse / dt for one step


def test_model_mismatch_controller_gets_its_own_model(puma):
    ref = sine_ref(Q0P, 0.2, 1.0)
    p = ComputedTorqueParams(Kp=100.0, Kd=20.0, friction_comp=True)
    exact = simulate(puma, ComputedTorque, p, ref, 1.0, q0=Q0P)
    wrong = simulate(puma, ComputedTorque, p, ref, 1.0, q0=Q0P,
                     controller_inertials=D.inertials_of(puma).scaled(1.2))
    assert wrong.meta["model_mismatch"]
    assert np.abs(wrong.error[800:]).max() > 10 * np.abs(exact.error[800:]).max()


# ---------------------------------------------------------------- rates and delays
class _Echo(Controller):
    """Velocity command = measured q (to observe what the controller saw)."""
    command_type = "velocity"

    @staticmethod
    def init(params, robot, B, rng, inertials=None):
        return 0

    @staticmethod
    def step(params, state, t, meas, ref):
        return np.array(meas.q), state + 1


def test_multirate_zoh_holds_command_between_controller_ticks(liu):
    log = simulate(liu, PD, PDParams(Kp=50.0, Kd=5.0), sine_ref([0, 0], 0.5, 3.0), 0.3, q0=[0.1, 0.0],
                   control_rate=100.0)
    tau = log.tau[:, 0]
    blocks = tau[:300].reshape(30, 10, 2)
    assert np.all(blocks == blocks[:, :1])                   # held within each 10 ms block
    assert np.all(np.any(blocks[1:, 0] != blocks[:-1, 0], axis=-1))   # and updated at each tick
    with pytest.raises(InputError, match="divide"):
        simulate(liu, PD, None, constant_reference([0, 0]), 0.1, q0=[0, 0], control_rate=300.0)


def test_sensor_latency_and_actuator_delay(liu):
    plant = KinematicPlant(liu, command="velocity", order=0)
    ref = constant_reference([0, 0])
    kw = dict(q0=[0.3, -0.2], qd0=[0, 0], plant=plant, duration=0.1)
    a = simulate(liu, _Echo, None, ref, sensor_delay=3, **kw)
    q, u = a.q[:, 0], a.tau[:, 0]
    np.testing.assert_array_equal(u[3:], q[:-3])             # command at k saw q at k - 3
    b = simulate(liu, _Echo, None, ref, actuator_delay=4, sensor_rate=500.0, **kw)
    q, u = b.q[:, 0], b.tau[:, 0]
    np.testing.assert_array_equal(u[:4], 0.0)
    held = q[(np.arange(len(q)) // 2) * 2]                   # sensor at 500 Hz holds q for 2 steps
    np.testing.assert_array_equal(u[4:], held[:-4])


# ---------------------------------------------------------------- kinematic plant
def test_first_order_position_lag_step_response(liu):
    T = 0.05
    plant = KinematicPlant(liu, command="position", order=1, time_constant=T)
    from armtrack.control.base import Controller as C

    class Step(C):
        command_type = "position"

        @staticmethod
        def init(params, robot, B, rng, inertials=None):
            return None

        @staticmethod
        def step(params, state, t, meas, ref):
            return np.broadcast_to(ref.q_d, meas.q.shape).copy(), state

    target = np.array([1.0, -0.5])
    log = simulate(liu, Step, None, constant_reference(target), 0.3, q0=[0.0, 0.0], plant=plant)
    expect = target * (1 - np.exp(-log.t / T))[:, None]
    np.testing.assert_allclose(log.q[:, 0], expect, atol=1e-9)
    # Velocity limit respected, and the response is then a ramp.
    plant = KinematicPlant(liu, command="position", order=1, time_constant=T, vlim=[2.0, 2.0])
    log = simulate(liu, Step, None, constant_reference(target), 0.3, q0=[0.0, 0.0], plant=plant)
    assert np.abs(log.qd).max() <= 2.0
    assert np.abs(np.diff(log.q[:, 0], axis=0)).max() <= 2.0 * 1e-3 * (1 + 1e-12)
    np.testing.assert_allclose(log.q[10, 0, 0], 2.0 * 0.01, atol=1e-12)
    # Second-order servo with damping and velocity limit.
    plant = KinematicPlant(liu, command="position", order=2, wn=40.0, zeta=0.7, vlim=[3.0, 3.0])
    log = simulate(liu, Step, None, constant_reference(target), 1.0, q0=[0.0, 0.0], plant=plant)
    assert np.abs(log.qd).max() <= 3.0
    assert np.abs(np.diff(log.q[:, 0], axis=0)).max() <= 3.0e-3 * (1 + 1e-12)
    np.testing.assert_allclose(log.q[-1, 0], target, atol=1e-6)


def test_second_order_servo_matches_linear_response_without_limits(liu):
    wn, z = 20.0, 0.5
    plant = KinematicPlant(liu, command="position", order=2, wn=wn, zeta=z)

    class Hold(Controller):
        command_type = "position"

        @staticmethod
        def init(params, robot, B, rng, inertials=None):
            return None

        @staticmethod
        def step(params, state, t, meas, ref):
            return np.ones_like(meas.q), state

    log = simulate(liu, Hold, None, constant_reference([1, 1]), 0.5, q0=[0, 0], plant=plant)
    wd = wn * np.sqrt(1 - z * z)
    t = log.t
    expect = 1 - np.exp(-z * wn * t) * (np.cos(wd * t) + z / np.sqrt(1 - z * z) * np.sin(wd * t))
    np.testing.assert_allclose(log.q[:, 0, 0], expect, atol=1e-9)


def test_velocity_plant_first_order(liu):
    plant = KinematicPlant(liu, command="velocity", order=1, time_constant=0.02, vlim=[1.0, 1.0])

    class V(Controller):
        command_type = "velocity"

        @staticmethod
        def init(params, robot, B, rng, inertials=None):
            return None

        @staticmethod
        def step(params, state, t, meas, ref):
            return np.full_like(meas.q, 5.0), state

    log = simulate(liu, V, None, constant_reference([0, 0]), 0.2, q0=[0, 0], plant=plant)
    np.testing.assert_array_equal(log.tau, 1.0)                       # saturated command
    np.testing.assert_allclose(log.qd[:, 0, 0], 1 - np.exp(-log.t / 0.02), atol=1e-9)
    assert log.qd.max() <= 1.0


# ---------------------------------------------------------------- input errors
def test_input_errors(liu):
    ref = constant_reference([0, 0])
    with pytest.raises(InputError, match="unknown controller"):
        simulate(liu, "nope", None, ref, 0.1, q0=[0, 0])
    with pytest.raises(InputError, match="commands torque"):
        simulate(liu, PD, None, ref, 0.1, q0=[0, 0], plant=KinematicPlant(liu))
    with pytest.raises(InputError, match="seeds"):
        simulate(liu, PD, None, ref, 0.1, q0=np.zeros((2, 2)), seed=[1, 2, 3])
    with pytest.raises(InputError):
        simulate(liu, PD, None, ref, 0.1, q0=[0, 0, 0])
    with pytest.raises(InputError, match="integrator"):
        simulate(liu, PD, None, ref, 0.1, q0=[0, 0], integrator="rk45")
    with pytest.raises(InputError, match="fast"):
        simulate(liu, PD, None, ref, 0.1, q0=[0, 0], fast=True)


def test_semi_implicit_euler_runs_and_is_close(liu):
    ref = sine_ref([0.3, 0.5], 0.2, 1.0)
    a = simulate(liu, PD, PDParams(Kp=100.0, Kd=20.0), ref, 0.3, q0=[0.3, 0.5])
    b = simulate(liu, PD, PDParams(Kp=100.0, Kd=20.0), ref, 0.3, q0=[0.3, 0.5], integrator="semi_implicit_euler")
    assert np.abs(a.q - b.q).max() < 1e-3
