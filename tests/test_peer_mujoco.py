"""MuJoCo as a peer: the MJCF of ``armtrack.peers.to_mujoco`` against armtrack's own dynamics.

The references are independent: MuJoCo compiles the model from the DH rows
and inertias and computes M(q) (CRB), bias forces (RNE) and site poses with
its own code.  Two closed loops are compared with armtrack's ``simulate``:

* ``actuator="motor"`` stepped by a Python controller that sets ``ctrl``
  before each ``mj_step``: the same discretisation as armtrack (RK4, the PD
  torque computed from the state at the start of the step and held over it),
  so the end states agree to round-off;
* ``actuator="pd"`` / ``"pid"`` (+ ``gravity_comp``) run by ``mujoco.rollout``:
  MuJoCo evaluates the control force and the gravity compensation at every
  RK4 stage (continuous-time control), armtrack holds the torque over the
  1 ms step.  These are the controller families MuJoCo's actuators can
  express (PD with and without gravity compensation, PID).
  Both converge to the same continuous-time closed loop; the difference is
  first order in dt and is checked as such (size, halving, Richardson).

mujoco is part of the ``test`` extra: these tests never skip.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from mujoco import rollout

from armtrack.control.basic import PDParams
from armtrack.control.robust import PIDParams
from armtrack.errors import InputError
from armtrack.peers import MUJOCO_MIN_INERTIA, mujoco_joint_state, mujoco_model, mujoco_state, to_mujoco
from armtrack.robot import dynamics as dyn
from armtrack.robot import kinematics as kin
from armtrack.robot.io import load_zoo
from armtrack.robot.random_chain import random_robot
from armtrack.sim import simulate
from armtrack.sim.plants import RigidBodyPlant
from armtrack.reference import constant_reference

# The zoo has no modified-DH robot: the MDH case is a random chain (prismatic joints, base and
# tool transforms), as in tests/robot/test_dynamics.py.
ROBOTS = {
    "ur5": lambda: load_zoo("ur5"),
    "puma560": lambda: load_zoo("puma560"),          # massless link 1, motor inertias (armature)
    "planar2": lambda: load_zoo("planar2"),          # slender rods: semi-definite inertias
    "random_mdh": lambda: random_robot(np.random.default_rng(7), n=6, convention="mdh", prismatic_prob=0.4),
    "random_dh": lambda: random_robot(np.random.default_rng(8), n=5, convention="dh", prismatic_prob=0.4),
}

Q0 = np.array([0.0, -1.2, 1.0, -1.0, -1.5, 0.3])     # ur5 start of every episode
WN = 10.0                                            # closed-loop bandwidth (rad/s), critically damped


def _full_M(m, d):
    M = np.zeros((m.nv, m.nv))
    try:
        mujoco.mj_fullM(m, d, M)                     # the signature of mujoco 4.1 (tested)
    except TypeError:
        mujoco.mj_fullM(m, M, d.qM)                  # older releases: (m, dst, qM)
    return M


def _forward(m, d, q, qd):
    d.qpos[:] = q
    d.qvel[:] = qd
    d.ctrl[:] = 0.0
    mujoco.mj_forward(m, d)


def _ur5_gains(robot):
    """PD gains for a critically damped ``WN`` at the inertias of Q0 (N m / rad, N m s / rad)."""
    Mref = np.diag(dyn.mass_matrix(robot, Q0))
    return WN ** 2 * Mref, 2.0 * WN * Mref


#: Controller families MuJoCo's actuators express: (armtrack family, Params, to_mujoco arguments).
#: Computed torque and the model-based families need M(q), C(q, qd) in the law: no actuator has them.
KI_FACTOR, IMAX = 2.0, 0.2                           # PID: Ki = 2 Kp (1/s), integral limit (rad s)


def _family(robot, name, imax=IMAX):
    Kp, Kd = _ur5_gains(robot)
    if name == "pid_g":
        return ("pid", PIDParams(Kp=Kp, Ki=KI_FACTOR * Kp, Kd=Kd, i_limit=imax, gravity_comp=True),
                dict(actuator="pid", kp=Kp, kv=Kd, ki=KI_FACTOR * Kp, imax=imax, gravity_comp=True))
    g = name == "pd_g"
    return "pd", PDParams(Kp=Kp, Kd=Kd, gravity_comp=g), dict(actuator="pd", kp=Kp, kv=Kd, gravity_comp=g)


# ---------------------------------------------------------------------------
# The model: mass matrix, bias forces, kinematics
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(ROBOTS))
def test_dynamics_and_kinematics_match(name):
    robot = ROBOTS[name]()
    m = mujoco_model(robot, actuator=None)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = robot.random_q(rng)
        qd = rng.uniform(-2, 2, robot.n)
        _forward(m, d, q, np.zeros(robot.n))
        M = dyn.mass_matrix(robot, q)
        np.testing.assert_allclose(_full_M(m, d), M, rtol=0, atol=1e-9 * np.abs(M).max())
        g = dyn.gravity_torque(robot, q)
        np.testing.assert_allclose(d.qfrc_bias, g, rtol=0, atol=1e-9 * max(np.abs(g).max(), 1.0))
        frames = kin.fkine_all(robot, q, include_tool=True)          # base, links 1..n, tool
        sites = ["base"] + [f"link{i + 1}" for i in range(robot.n)] + ["tool"]
        for T, s in zip(frames, sites):
            np.testing.assert_allclose(d.site(s).xpos, T[:3, 3], rtol=0, atol=1e-12)
            np.testing.assert_allclose(d.site(s).xmat.reshape(3, 3), T[:3, :3], rtol=0, atol=1e-12)
        _forward(m, d, q, qd)
        b = dyn.rnea(robot, q, qd, np.zeros(robot.n))                 # C(q, qd) qd + g(q), no friction
        np.testing.assert_allclose(d.qfrc_bias, b, rtol=0, atol=1e-9 * np.abs(b).max())
        # Forward dynamics of the unactuated arm (qacc = M^-1 (tau - bias), armature included).
        tau = rng.uniform(-5, 5, robot.n)
        d.qfrc_applied[:] = tau
        mujoco.mj_forward(m, d)
        qdd = dyn.forward_dynamics(robot, q, qd, tau)
        np.testing.assert_allclose(d.qacc, qdd, rtol=0, atol=1e-8 * max(np.abs(qdd).max(), 1.0))
        d.qfrc_applied[:] = 0.0


def test_armature_and_bounds():
    """Motor inertia becomes armature; MuJoCo's mass bound on massless links is negligible."""
    robot = load_zoo("puma560")
    m = mujoco_model(robot, actuator=None)
    np.testing.assert_array_equal(m.dof_armature, [ln.motor_inertia for ln in robot.links])
    assert robot.links[0].mass == 0.0 and m.body_mass[1] == MUJOCO_MIN_INERTIA
    np.testing.assert_allclose(m.body_mass[2:], robot.masses[1:], rtol=1e-15)
    assert np.all(m.jnt_limited == 0) and m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    np.testing.assert_array_equal(m.opt.gravity, robot.gravity)


def test_payload_inertials():
    robot = load_zoo("ur5")
    inr = dyn.inertials_of(robot).with_payload(2.5, com=(0.01, -0.02, 0.06),
                                               inertia=np.diag([0.004, 0.005, 0.003]))
    m = mujoco_model(robot, inr, actuator=None)
    d = mujoco.MjData(m)
    q = robot.random_q(np.random.default_rng(3))
    _forward(m, d, q, np.zeros(6))
    M = dyn.mass_matrix(robot, q, inertials=inr)
    np.testing.assert_allclose(_full_M(m, d), M, rtol=0, atol=1e-9 * np.abs(M).max())
    np.testing.assert_allclose(d.qfrc_bias, dyn.gravity_torque(robot, q, inertials=inr), rtol=0, atol=1e-8)
    with pytest.raises(InputError, match="unbatched"):
        to_mujoco(robot, dyn.inertials_of(robot).scaled(np.ones((3, 6))))


def test_gravity_compensation_and_saturation_are_actuator_forces():
    """gravcomp + actuatorgravcomp adds g(q) to qfrc_actuator; actuatorfrcrange clips the total."""
    robot = load_zoo("ur5")
    Kp, Kd = _ur5_gains(robot)
    rng = np.random.default_rng(4)
    q = robot.random_q(rng)
    g = dyn.gravity_torque(robot, q)
    m = mujoco_model(robot, actuator="pd", kp=Kp, kv=Kd, gravity_comp=True)
    d = mujoco.MjData(m)
    _forward(m, d, q, np.zeros(6))
    d.ctrl[:] = q                                     # on the set-point: the PD part is zero
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qfrc_actuator, g, rtol=0, atol=1e-9 * np.abs(g).max())
    np.testing.assert_allclose(d.qacc, 0.0, atol=1e-8)                # the arm holds still
    # PD part: Kp (q_d - q) - Kd qd, plus g.
    qd = rng.uniform(-1, 1, 6)
    qdes = q + rng.uniform(-0.1, 0.1, 6)
    _forward(m, d, q, qd)
    d.ctrl[:] = qdes
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qfrc_actuator, Kp * (qdes - q) - Kd * qd + g, rtol=0, atol=1e-9)
    # A low limit on joint 2 clips PD + gravity together, as RigidBodyPlant clips the command.
    low = robot.replace(links=tuple(ln.replace(tlim=0.3 * abs(g[1])) if i == 1 else ln
                                    for i, ln in enumerate(robot.links)))
    m2 = mujoco_model(low, actuator="pd", kp=Kp, kv=Kd, gravity_comp=True)
    d2 = mujoco.MjData(m2)
    _forward(m2, d2, q, np.zeros(6))
    d2.ctrl[:] = q
    mujoco.mj_forward(m2, d2)
    np.testing.assert_allclose(d2.qfrc_actuator, RigidBodyPlant(low).applied(g[None])[0], rtol=0, atol=1e-9)


def test_viscous_friction_only():
    puma = load_zoo("puma560")
    with pytest.raises(InputError, match="coulomb"):
        to_mujoco(puma, friction=True)
    robot = puma.replace(links=tuple(ln.replace(coulomb=0.0) for ln in puma.links))
    m = mujoco_model(robot, actuator=None, friction=True)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(5)
    q, qd = robot.random_q(rng), rng.uniform(-2, 2, 6)
    _forward(m, d, q, qd)
    np.testing.assert_allclose(d.qfrc_passive, -dyn.friction_torque(robot, qd), rtol=1e-12, atol=1e-12)
    m0 = mujoco_model(puma, actuator=None)                            # default: no friction at all
    assert np.all(m0.dof_damping == 0) and np.all(m0.dof_frictionloss == 0)


def test_rejected_inputs():
    with pytest.raises(InputError, match="closed-form"):
        to_mujoco(load_zoo("planar2_liu"))
    ur5 = load_zoo("ur5")
    with pytest.raises(InputError, match="kp"):
        to_mujoco(ur5, actuator="pd")
    with pytest.raises(InputError, match="ki"):
        to_mujoco(ur5, actuator="pid", kp=1.0, kv=1.0)
    with pytest.raises(InputError, match="imax"):
        to_mujoco(ur5, actuator="pid", kp=1.0, kv=1.0, ki=1.0, imax=0.0)
    with pytest.raises(InputError, match="per-episode"):
        to_mujoco(ur5, actuator="pd", kp=np.ones((2, 6)), kv=1.0)
    with pytest.raises(InputError, match="integrator"):
        to_mujoco(ur5, integrator="rk4")


def test_state_helpers_and_chunked_rollout():
    """mujoco_state / mujoco_joint_state round-trip; a rollout continued from its last state
    equals one long rollout bit for bit (the benchmark runs 10 s in chunks)."""
    robot = load_zoo("ur5")
    rng = np.random.default_rng(6)
    q0, qd0 = robot.random_q(rng, 3), rng.uniform(-1, 1, (3, 6))
    for family in ("pd_g", "pid_g"):                                # pid: the state holds the integrals
        m = mujoco_model(robot, **_family(robot, family)[2])
        x0 = mujoco_state(m, q0, qd0)
        q, qd = mujoco_joint_state(m, x0)
        np.testing.assert_array_equal(q, q0)
        np.testing.assert_array_equal(qd, qd0)
        ctrl = np.repeat((q0 + 0.2)[:, None, :], 100, axis=1)
        data = [mujoco.MjData(m), mujoco.MjData(m)]
        whole, _ = rollout.rollout(m, data, x0, ctrl)
        half, _ = rollout.rollout(m, data, x0, ctrl[:, :50])
        rest, _ = rollout.rollout(m, data, half[:, -1], ctrl[:, 50:])
        np.testing.assert_array_equal(rest[:, -1], whole[:, -1])
        assert whole[0, -1, 0] == pytest.approx(100 * m.opt.timestep)  # the state starts with time


# ---------------------------------------------------------------------------
# Closed loop: ur5, PD / PID (+ gravity compensation), constant set-points, RK4 at 1 kHz
# ---------------------------------------------------------------------------
B, DURATION, DT = 4, 1.0, 1e-3


def _setpoints(spread, seed=0):
    return Q0 + np.random.default_rng(seed).uniform(-spread, spread, (B, 6))


def _armtrack(robot, qdes, dt, duration=DURATION, family="pd_g", imax=IMAX):
    fam, params, _ = _family(robot, family, imax)
    N = int(round(duration / dt))
    log = simulate(robot, fam, params=params, reference=constant_reference(qdes), duration=duration, q0=Q0,
                   B=len(qdes), dt=dt, integrator="rk4", plant=RigidBodyPlant(robot, friction=False),
                   fast=True, log_every=1, log_tool=False)
    assert log.meta["fast"] and log.q.shape[0] == N + 1
    return log


def _mujoco_rollout(robot, qdes, dt, duration=DURATION, saturate=True, family="pd_g", imax=IMAX,
                    states=False):
    m = mujoco_model(robot, timestep=dt, saturate=saturate, **_family(robot, family, imax)[2])
    N = int(round(duration / dt))
    x0 = mujoco_state(m, np.broadcast_to(Q0, qdes.shape))
    state, _ = rollout.rollout(m, [mujoco.MjData(m), mujoco.MjData(m)], x0, qdes[:, None, :], nstep=N)
    q, qd = mujoco_joint_state(m, state[:, -1])
    end = np.concatenate([q, qd], axis=1)
    return (end, m, state) if states else end


def _end(log):
    return np.concatenate([log.q[-1], log.qd[-1]], axis=1)


def test_zero_order_hold_loop_matches_to_roundoff():
    """MuJoCo motor actuators + a controller holding its torque over each mj_step is armtrack's
    discretisation exactly (RK4, same ODE, same dt): only round-off separates the end states."""
    robot = load_zoo("ur5")
    qdes = _setpoints(0.3)
    Kp, Kd = _ur5_gains(robot)
    log = _armtrack(robot, qdes, DT)
    assert np.all(np.abs(log.tau).max(axis=(0, 1)) < robot.tlim)    # no saturation in this run
    m = mujoco_model(robot, timestep=DT, actuator="motor")
    d, dg = mujoco.MjData(m), mujoco.MjData(m)
    end = []
    for b in range(B):
        mujoco.mj_resetData(m, d)
        d.qpos[:] = Q0
        for _ in range(int(round(DURATION / DT))):
            _forward(m, dg, d.qpos, np.zeros(6))                       # MuJoCo's own g(q)
            tau = Kp * (qdes[b] - d.qpos) - Kd * d.qvel + dg.qfrc_bias
            d.ctrl[:] = np.clip(tau, -robot.tlim, robot.tlim)
            mujoco.mj_step(m, d)
        end.append(np.concatenate([d.qpos, d.qvel]))
    # ~1e-15 measured; 1e-9 leaves room for other BLAS / CPU paths, still far below any model error.
    np.testing.assert_allclose(np.array(end), _end(log), rtol=0, atol=1e-9)


@pytest.mark.parametrize("family", ["pd_g", "pd", "pid_g"])
def test_rollout_converges_to_armtrack(family):
    """``mujoco.rollout`` (continuous PD / PID, gravcomp) against armtrack's sampled law.

    Holding the torque over a step acts like a delay of about dt / 2, which moves the state by
    about (dt / 2) |qd|: the bound below is dt max|qd| (q) and dt max|qdd| (qd).  The difference
    must then halve with dt (first order) and vanish under Richardson extrapolation of armtrack's
    two runs (measured: 0.7 % of the 1 ms difference for PD, 1.1 % for PID, whose integral
    armtrack sums as ``e dt`` at its ticks), while MuJoCo's own RK4 error is orders of magnitude
    smaller.  The PID's integral limit is not reached here (see the next test).
    """
    robot = load_zoo("ur5")
    qdes = _setpoints(0.3)
    log1 = _armtrack(robot, qdes, DT, family=family)
    log2 = _armtrack(robot, qdes, DT / 2, family=family)
    assert np.all(np.abs(log1.tau).max(axis=(0, 1)) < robot.tlim)   # no saturation: limits inactive
    x_mj = _mujoco_rollout(robot, qdes, DT, family=family)
    x_mj_fine = _mujoco_rollout(robot, qdes, DT / 4, family=family)
    d1 = np.abs(x_mj - _end(log1))                                  # (B, 12)
    d2 = np.abs(x_mj - _end(log2))
    bound_q = DT * np.abs(log1.qd).max()
    bound_qd = DT * np.abs(log1.qdd).max()
    assert d1[:, :6].max() <= bound_q and d1[:, 6:].max() <= bound_qd
    ratio = d2.max(axis=0) / d1.max(axis=0)
    np.testing.assert_allclose(ratio, 0.5, atol=0.1)                # first order in dt
    rich = np.abs(2 * _end(log2) - _end(log1) - x_mj)
    assert np.all(rich.max(axis=0) <= 0.05 * d1.max(axis=0))
    assert np.abs(x_mj - x_mj_fine).max() <= 1e-2 * d1.max()        # MuJoCo's RK4 error is negligible


def test_rollout_pid_integral_limit():
    """With imax reached, MuJoCo's pid stops integrating beyond +-imax and armtrack clips its
    integral there: still first order in dt.  The clamp is an event, so MuJoCo's own RK4 error is
    no longer negligible (2e-4 measured) and Richardson is not checked."""
    robot = load_zoo("ur5")
    qdes = _setpoints(0.3)
    imax = 0.05
    log1 = _armtrack(robot, qdes, DT, family="pid_g", imax=imax)
    log2 = _armtrack(robot, qdes, DT / 2, family="pid_g", imax=imax)
    x_mj, m, state = _mujoco_rollout(robot, qdes, DT, family="pid_g", imax=imax, states=True)
    i_act = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_TIME | mujoco.mjtState.mjSTATE_QPOS
                                | mujoco.mjtState.mjSTATE_QVEL)
    z = state[:, :, i_act:i_act + m.na]                             # the integrals (rad s)
    # MuJoCo stops accumulating once |z| > imax (it can overshoot by one step, |e| dt); armtrack
    # clips to exactly +-imax: a difference of order dt too.
    assert m.na == 6 and imax <= np.abs(z).max() <= imax + DT * np.abs(qdes - Q0).max()
    d1 = np.abs(x_mj - _end(log1))
    d2 = np.abs(x_mj - _end(log2))
    assert d1[:, :6].max() <= DT * np.abs(log1.qd).max() and d1[:, 6:].max() <= DT * np.abs(log1.qdd).max()
    np.testing.assert_allclose(d2.max(axis=0) / d1.max(axis=0), 0.5, atol=0.1)
    unlimited = _mujoco_rollout(robot, qdes, DT, family="pid_g", imax=np.inf)
    assert np.abs(unlimited - _end(log1)).max() > 5 * d1.max()     # the limit is what makes them agree


def test_rollout_with_saturation_converges_to_armtrack():
    """A ur5 whose shoulder and elbow are limited to 60 N m, driven to far set-points, saturates
    for much of the run: MuJoCo's actuatorfrcrange (PD and gravity compensation clamped together)
    and RigidBodyPlant's clip of the command are the same limit (first order in dt again)."""
    ur5 = load_zoo("ur5")
    robot = ur5.replace(links=tuple(ln.replace(tlim=60.0) if i in (1, 2) else ln
                                    for i, ln in enumerate(ur5.links)))
    qdes = _setpoints(1.0, seed=1)
    log1 = _armtrack(robot, qdes, DT)
    log2 = _armtrack(robot, qdes, DT / 2)
    sat = np.abs(log1.tau) >= robot.tlim * (1 - 1e-12)
    assert sat[:, :, 1].sum() > 0.1 * sat[:, :, 1].size             # the shoulder sits on its limit
    x_mj = _mujoco_rollout(robot, qdes, DT)
    d1 = np.abs(x_mj - _end(log1))
    d2 = np.abs(x_mj - _end(log2))
    assert d1[:, :6].max() <= DT * np.abs(log1.qd).max() and d1[:, 6:].max() <= DT * np.abs(log1.qdd).max()
    np.testing.assert_allclose(d2.max() / d1.max(), 0.5, atol=0.1)
    unsat = np.abs(_mujoco_rollout(robot, qdes, DT, saturate=False) - _end(log1)).max()
    assert unsat > 20 * d1.max()                                    # the limit is what makes them agree
