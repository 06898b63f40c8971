"""The task-space families of seed 002 (task_space_ct, rbf_task_space) on the fused loop.

Fused loop against the NumPy path on planar2_liu (closed-form plant and
model), several episodes with their own parameters, the seed's payload step,
the singularity error, physical-chain models and the fallbacks.  Tolerances:
the two paths sum in different orders (the NumPy path forms Dx and Cx, the
compiled law applies J^-1 to vectors), so they agree to rounding, amplified
by the closed loop over the run; 1e-9 rad / rad/s and 1e-7 N m (|tau| up to
~1e2 N m) leave four orders of magnitude of margin over what is measured.
"""

import dataclasses

import numpy as np
import pytest

from armtrack.control.basic import PD, PDParams
from armtrack.control.rbf import RBFTaskSpace, RBFTaskSpaceParams
from armtrack.control.task_space import TaskSpaceCT, TaskSpaceCTParams, geometry_row, task_reference
from armtrack.errors import InputError, SingularityError
from armtrack.robot import _dynamics_numba as DN
from armtrack.robot import dynamics as D
from armtrack.robot.closed_form import validate_params
from armtrack.robot.ik import ik_planar2
from armtrack.robot.io import load_zoo
from armtrack.robot.kinematics import fkine
from armtrack.robot.model import ClosedFormDynamics, Link, Robot
from armtrack.robot.random_chain import random_robot
from armtrack.sim import PayloadStep, RigidBodyPlant, TorqueNoise, constant_reference, simulate

pytestmark = pytest.mark.two_paths          # fused loop against the NumPy path

ATOL = {"q": 1e-9, "qd": 1e-9, "qdd": 1e-7, "tau": 1e-7}


@pytest.fixture(scope="module")
def liu():
    return load_zoo("planar2_liu")


@pytest.fixture(scope="module")
def liu_friction():
    """planar2_liu with motor inertia and viscous + Coulomb joint friction (the closed form's own terms)."""
    cf = ClosedFormDynamics("liu2link", validate_params("liu2link", {"P": [1.66, 0.42, 0.63, 3.75, 1.25]}, 2))
    links = (Link(a=1.0, motor_inertia=0.05, viscous=0.4, coulomb=0.3),
             Link(a=1.0, motor_inertia=0.02, viscous=0.2, coulomb=0.1))
    return Robot("liu2link_friction", links, closed_form=cf, gravity=np.array([0.0, -9.8, 0.0]))


def circle(center, radius, omega):
    """``t -> (x, xd, xdd)`` (K, 2) of ``center + radius (cos wt, sin wt)`` (as seed002.circle)."""
    c = np.asarray(center, float)

    def fn(ts):
        ts = np.asarray(ts, float)[:, None]
        cs = np.hstack([np.cos(omega * ts), np.sin(omega * ts)])
        sn = np.hstack([-np.sin(omega * ts), np.cos(omega * ts)])
        return c + radius * cs, radius * omega * sn, -radius * omega ** 2 * cs
    return fn


def _both(robot, family, params, ref, duration, **kw):
    a = simulate(robot, family, params, ref, duration, fast=True, log_tool=False, **kw)
    b = simulate(robot, family, params, ref, duration, fast=False, log_tool=False, **kw)
    assert a.meta["fast"] and not b.meta["fast"]
    return a, b


def _agree(a, b, what=""):
    for k, tol in ATOL.items():
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=0, atol=tol, err_msg=f"{what} {k}")


# ---------------------------------------------------------------- batches of episodes
def _batch_case(robot, family):
    """Three episodes, each with its own gains / adaptation / model flag and start."""
    q0 = np.array([[0.3, 1.2], [0.5, 0.9], [0.1, 1.5]])
    ci = D.inertials_of(robot).scaled(np.array([[1.0, 1.0], [0.8, 0.8], [1.2, 1.2]]))
    if family is TaskSpaceCT:
        params = [TaskSpaceCTParams(Kp=np.array([[30.0, 40.0], [60.0, 20.0], [100.0, 100.0]]), Kd=[25.0, 35.0]),
                  TaskSpaceCTParams(form="linearizing", Kp=np.array([[100.0, 80.0], [50.0, 50.0], [200.0, 150.0]]),
                                    Kd=np.array([[20.0, 18.0], [14.0, 14.0], [28.0, 24.0]]), damping=0.02),
                  TaskSpaceCTParams(form="passivity", Lam=np.array([[5.0, 7.0], [10.0, 10.0], [3.0, 4.0]]),
                                    K=[30.0, 20.0], Ks=np.array([[0.5, 0.5], [0.0, 0.0], [1.0, 0.2]]),
                                    smooth_eps=0.02)]
    else:
        params = [RBFTaskSpaceParams(Lam=np.array([[15.0, 10.0], [5.0, 5.0], [8.0, 12.0]]), K=30.0, Ks=0.5,
                                     gamma_D=np.array([2.0, 0.0, 6.0]), gamma_C=np.array([0.5, 1.0, 0.0]),
                                     gamma_G=np.array([5.0, 10.0, 1.0])),
                  RBFTaskSpaceParams(Lam=1.0, K=[30.0, 40.0], Ks=0.5, use_model=np.array([True, False, True]),
                                     smooth_eps=0.05, width=np.linspace(0.5, 3.0, 7)),
                  RBFTaskSpaceParams(Lam=5.0, inputs="joint", use_model=True, damping=0.05,
                                     centers_pos=np.linspace(-1, 2, 5),
                                     centers_vel=np.stack([np.linspace(-2, 2, 5), np.linspace(-1, 1, 5)], 1))]
    return q0, ci, params


@pytest.mark.parametrize("family", [TaskSpaceCT, RBFTaskSpace])
def test_batches_with_per_episode_parameters_match_numpy(liu_friction, family):
    """3 episodes x 3 parameter sets, 2 s: closed-form plant with motor inertia, friction and
    binding torque limits, a per-episode wrong model (x 0.8, x 1.2)."""
    robot = liu_friction
    q0, ci, params = _batch_case(robot, family)
    p0 = fkine(robot, q0[0])[:2, 3]
    ref = task_reference(circle(p0 - [0.1, 0.0], 0.1, 2.0))
    tlim = np.array([45.0, 8.0])                   # binds in the initial transient, not after
    plant = RigidBodyPlant(robot, tlim=tlim)
    assert plant.has_friction and plant.saturate
    for p in params:
        a, b = _both(robot, family, p, ref, 2.0, q0=q0, qd0=np.full((3, 2), 0.1), plant=plant,
                     controller_inertials=ci, log_every=5)
        _agree(a, b, repr(p))
        assert np.any(np.abs(b.tau) == tlim) and np.ptp(b.q) > 0.05


def test_every_form_and_the_default_rbf_over_three_seconds(liu):
    """One episode per law for 3 s (the benchmark's problem): agreement does not drift."""
    q0 = np.array([0.3, 1.2])
    ref = task_reference(circle(fkine(liu, q0)[:2, 3] - [0.03, 0.0], 0.03, 2.0))
    for fam, p in ((TaskSpaceCT, TaskSpaceCTParams()), (TaskSpaceCT, TaskSpaceCTParams(form="linearizing")),
                   (TaskSpaceCT, TaskSpaceCTParams(form="passivity", Ks=0.5)), (RBFTaskSpace, RBFTaskSpaceParams())):
        a, b = _both(liu, fam, p, ref, 3.0, q0=q0 + 0.02, log_every=10)
        _agree(a, b, f"{fam.__name__} {p}")


# ---------------------------------------------------------------- seed 002: payload step
T_PAYLOAD, PAYLOAD = 4.0, 0.5                # seed002.py: tip payload 0 -> 0.5 kg at t = 4 s


def _stack(fns):
    """One reference function per episode -> (K, B, m) arrays (as seed002._stack)."""
    def fn(ts):
        outs = [f(ts) for f in fns]
        return tuple(np.stack([o[i] for o in outs], axis=1) for i in range(3))
    return fn


@pytest.mark.parametrize("family", [TaskSpaceCT, RBFTaskSpace])
def test_seed002_payload_step_matches_numpy(liu, family):
    """The cases of seed002._simulate, each family in its own batch: eq. 22's circle (and the
    textbook circle) from (1, 1), models exact / x 0.8 / x 1.2, the payload step 0 -> 0.5 kg at
    4 s (not in every episode); at the seed's quick step (2 ms), 5 s (one second past the step)."""
    paper, textbook = circle((0.0, 0.0), 1.0, 1.0), circle((1.0, 1.0), 0.2, np.pi)
    if family is TaskSpaceCT:                 # ct_exact, ct_wrong, ct_wrong_1.2, ct_exact_no_payload
        factor, mass, refs = [1.0, 0.8, 1.2, 1.0], [PAYLOAD] * 3 + [0.0], [paper] * 4
        params = TaskSpaceCTParams(Kp=30.0, Kd=30.0, form="paper")
    else:                                     # rbf_wrong, sl_fixed_wrong, rbf_wrong_1.2, textbook_rbf
        factor, mass, refs = [0.8, 0.8, 1.2, 1.0], [PAYLOAD] * 4, [paper] * 3 + [textbook]
        p0 = RBFTaskSpaceParams()
        adapt = np.array([1.0, 0.0, 1.0, 1.0])
        params = RBFTaskSpaceParams(Lam=np.array([[1.0], [1.0], [1.0], [15.0]]), K=30.0, Ks=0.5,
                                    gamma_D=p0.gamma_D * adapt, gamma_C=p0.gamma_C * adapt,
                                    gamma_G=p0.gamma_G * adapt, use_model=np.array([True, True, True, False]))
    B = len(refs)
    q0 = ik_planar2(liu, np.array([[1.0, 1.0, 0.0]] * B)).q[:, 0, :]
    ci = D.inertials_of(liu).scaled(np.repeat(np.array(factor)[:, None], 2, axis=1))
    ref = task_reference(_stack(refs))
    kw = dict(q0=q0, dt=2e-3, controller_inertials=ci, log_every=5)
    a, b = _both(liu, family, params, ref, 5.0, disturbances=[PayloadStep(T_PAYLOAD, np.array(mass))], **kw)
    _agree(a, b)
    np.testing.assert_array_equal(a.extra["payload"], b.extra["payload"])
    k = int(round(T_PAYLOAD / 2e-3)) // 5
    assert np.all(a.extra["payload"][:k] == 0) and np.all(a.extra["payload"][k:] == mass)
    # The step reaches the plant: the run departs at t = 4 s from the one without it.
    c = simulate(liu, family, params, ref, 5.0, fast=True, log_tool=False, **kw)
    np.testing.assert_array_equal(a.q[:k + 1], c.q[:k + 1])
    loaded = np.array(mass) > 0
    assert np.all(np.abs(a.q[-1] - c.q[-1]).max(axis=1)[loaded] > 1e-3)
    np.testing.assert_array_equal(a.q[:, ~loaded], c.q[:, ~loaded])


def test_payload_step_at_zero_and_twice(liu):
    """Payload events at t = 0 and later (replacing each other), at chunk-boundary and odd steps."""
    q0 = np.array([[0.3, 1.2], [0.4, 1.0]])
    ref = task_reference(circle(fkine(liu, q0[0])[:2, 3] - [0.05, 0.0], 0.05, 1.5))
    ev = [PayloadStep(0.0, 0.2), PayloadStep(0.512, np.array([1.0, 0.3])), PayloadStep(0.7777, 0.0)]
    a, b = _both(liu, TaskSpaceCT, TaskSpaceCTParams(), ref, 1.0, q0=q0, disturbances=ev, log_every=3)
    _agree(a, b)
    np.testing.assert_array_equal(a.extra["payload"], b.extra["payload"])


# ---------------------------------------------------------------- singularity
SING_REF = task_reference(lambda ts: (np.ones((len(ts), 2)), np.zeros((len(ts), 2)), np.zeros((len(ts), 2))))


@pytest.mark.parametrize("family,params", [
    (TaskSpaceCT, TaskSpaceCTParams()), (TaskSpaceCT, TaskSpaceCTParams(form="passivity")),
    (RBFTaskSpace, RBFTaskSpaceParams(use_model=np.array([False, True, False]))),
    (RBFTaskSpace, RBFTaskSpaceParams(use_model=np.array([True, False, False])))])
def test_singular_jacobian_raises_the_same_error_on_both_paths(liu, family, params):
    """Episode 2 starts stretched out (q2 = 0, det J = 0): the NumPy step raises SingularityError
    (rbf_task_space: when any episode uses the model); so does the fused path, with the same message."""
    q0 = np.array([[0.3, 0.5], [0.2, 0.4], [0.2, 0.0]])
    errs = []
    for fast in (True, False):
        with pytest.raises(SingularityError) as ei:
            simulate(liu, family, params, SING_REF, 0.1, q0=q0, fast=fast)
        errs.append(ei.value)
    assert str(errs[0]) == str(errs[1]) and "episode 2" in str(errs[0])
    np.testing.assert_array_equal(errs[0].state, errs[1].state)


@pytest.mark.parametrize("family,params", [
    (TaskSpaceCT, TaskSpaceCTParams(damping=0.05)), (RBFTaskSpace, RBFTaskSpaceParams(Lam=1.0, K=10.0)),
    (RBFTaskSpace, RBFTaskSpaceParams(Lam=1.0, K=10.0, use_model=True, damping=0.05))])
def test_damping_or_no_model_runs_through_the_singularity(liu, family, params):
    q0 = np.array([[0.3, 0.5], [0.2, 0.0]])
    a, b = _both(liu, family, params, SING_REF, 0.2, q0=q0)
    _agree(a, b)


def test_singularity_reached_during_the_run_stops_at_the_same_tick(liu):
    """A target beyond reach stretches the arm: both paths raise the SingularityError at the
    same tick (the exact-SVD branch of the test: |det J| / |J|_F is inconclusive there)."""
    far = task_reference(lambda ts: (np.tile([3.0, 0.0], (len(ts), 1)), np.zeros((len(ts), 2)),
                                     np.zeros((len(ts), 2))))
    errs = []
    for fast in (True, False):
        with pytest.raises(SingularityError) as ei:
            simulate(liu, TaskSpaceCT, TaskSpaceCTParams(Kp=50.0, Kd=20.0), far, 5.0, q0=[0.1, 0.3], fast=fast)
        errs.append(ei.value)
    assert str(errs[0]).split(" at q")[0] == str(errs[1]).split(" at q")[0]
    np.testing.assert_allclose(errs[0].state, errs[1].state, rtol=0, atol=1e-9)
    assert abs(errs[0].state[1]) < 1e-5                            # stretched out: q2 ~ 0


# ---------------------------------------------------------------- rates, physical chains
@pytest.mark.parametrize("family", [TaskSpaceCT, RBFTaskSpace])
def test_control_rate_below_the_plant_rate(liu, family):
    """Controller at 250 Hz, sensor at 500 Hz: the weight update integrates over 4 ms ticks.

    (Both episodes start off the reference: with Ks > 0 and no boundary layer, sgn(r) of an
    r that is zero up to rounding is a discrete decision that the two paths may take apart.)"""
    q0 = np.array([[0.32, 1.18], [0.5, 1.0]])
    ref = task_reference(circle(fkine(liu, q0[0])[:2, 3] - [0.05, 0.0], 0.05, 2.0))
    p = TaskSpaceCTParams(form="passivity", Ks=0.5) if family is TaskSpaceCT else RBFTaskSpaceParams(Lam=5.0)
    a, b = _both(liu, family, p, ref, 1.0, q0=q0, control_rate=250.0, sensor_rate=500.0, log_every=2)
    _agree(a, b)
    blocks = a.tau[:500, 0].reshape(250, 2, 2)                    # logged every 2 steps, ticks every 4
    assert np.all(blocks == blocks[:, :1])                         # held between controller ticks


@pytest.mark.parametrize("conv,prismatic,n,rows", [("dh", 0.0, 3, (0, 1, 2)), ("mdh", 0.0, 3, (2, 0, 1)),
                                                   ("dh", 0.5, 3, (0, 1, 2)), ("mdh", 0.5, 2, (0, 2)),
                                                   ("dh", 0.0, 1, (1,))])
def test_physical_chain_models_match_numpy(conv, prismatic, n, rows):
    """Random chains (base and tool transforms, DH / MDH, prismatic joints, n = 1..3): the
    generic kinematics, Jdot, exact (Gauss-Jordan) and damped inverses and the chain's model."""
    robot = random_robot(np.random.default_rng(5 + n), n, convention=conv, prismatic_prob=prismatic)
    q0 = np.random.default_rng(n).uniform(-0.2, 0.2, n)
    p0 = fkine(robot, q0)[:3, 3][list(rows)]
    e1, e2 = np.eye(n)[0], np.eye(n)[-1]

    def fn(t):
        c, s = np.cos(2 * t)[:, None], np.sin(2 * t)[:, None]
        return p0 + 0.02 * ((c - 1) * e1 + s * e2), 0.04 * (-s * e1 + c * e2), 0.08 * (-c * e1 - s * e2)
    ref = task_reference(fn, rows)
    kw = dict(q0=np.stack([q0, q0 + 0.01]), qd0=np.stack([np.full(n, 0.1), np.full(n, -0.2)]),
              plant=RigidBodyPlant(robot, friction=False), controller_inertials=D.inertials_of(robot).scaled(0.9))
    for fam, p in ((TaskSpaceCT, TaskSpaceCTParams(rows=rows)),
                   (TaskSpaceCT, TaskSpaceCTParams(rows=rows, form="linearizing", damping=0.1)),
                   (RBFTaskSpace, RBFTaskSpaceParams(rows=rows, use_model=True, inputs="joint",
                                                     centers_pos=np.linspace(-1, 1, 4),
                                                     centers_vel=np.linspace(-1, 1, 4)))):
        a, b = _both(robot, fam, p, ref, 0.05, **kw)
        _agree(a, b, f"{fam.__name__} {p}")


def test_geometry_row_is_the_physical_packing():
    robot = random_robot(np.random.default_rng(3), 3, convention="mdh", prismatic_prob=0.5)
    _, P = DN.pack_params(robot, D.inertials_of(robot))
    g = geometry_row(robot)
    geo = np.r_[0:15, [DN._HDR + DN._STRIDE * i + j for i in range(3) for j in range(7)]]
    np.testing.assert_array_equal(g[geo], P[0, geo])


# ---------------------------------------------------------------- fallbacks
def test_what_the_fused_loop_lacks_falls_back(liu):
    """fast="auto" falls back (and fast=True names the cause) for what the fused loop does not express."""
    q0 = np.array([0.3, 1.2])
    ref = task_reference(circle(fkine(liu, q0)[:2, 3], 0.03, 2.0))
    # Torque noise: only payload steps are fused.
    kw = dict(q0=q0, disturbances=[TorqueNoise(0.1)], log_tool=False)
    assert not simulate(liu, TaskSpaceCT, None, ref, 0.01, **kw).meta["fast"]
    with pytest.raises(InputError, match="torque-noise"):
        simulate(liu, TaskSpaceCT, None, ref, 0.01, fast=True, **kw)
    # A family whose law reads physical chains only, on a closed-form model.
    hold = constant_reference(q0)
    assert not simulate(liu, PD, PDParams(), hold, 0.01, q0=q0).meta["fast"]
    with pytest.raises(InputError, match="closed-form controller model.*FUSED_CLOSED_FORMS"):
        simulate(liu, PD, PDParams(), hold, 0.01, q0=q0, fast=True)

    class _Sub(TaskSpaceCT):
        """A subclass inherits no fused declaration (it may change step)."""
    assert not simulate(liu, _Sub, None, ref, 0.01, q0=q0, log_tool=False).meta["fast"]


def test_bad_parameters_raise_the_numpy_errors_on_the_fused_path(liu):
    q0 = np.array([0.3, 1.2])
    ref = task_reference(circle(fkine(liu, q0)[:2, 3], 0.03, 2.0))
    bad = [(TaskSpaceCT, TaskSpaceCTParams(damping=0.0), "damping"),
           (TaskSpaceCT, TaskSpaceCTParams(form="nope"), "form"),
           (TaskSpaceCT, TaskSpaceCTParams(rows=(0, 0)), "rows"),
           (RBFTaskSpace, RBFTaskSpaceParams(use_model=True, damping=-1.0), "damping"),
           (RBFTaskSpace, RBFTaskSpaceParams(width=0.0), "width"),
           (RBFTaskSpace, RBFTaskSpaceParams(centers_vel=(0.0, 1.0)), "centers_vel")]
    for fam, p, what in bad:
        for fast in (True, False):
            with pytest.raises(InputError, match=what):
                simulate(liu, fam, p, ref, 0.01, q0=q0, fast=fast)


def test_divergence_reports_the_earliest_episode(liu):
    """Two episodes diverge; both paths report the one that diverged first (here the second)."""
    q0 = np.array([[0.3, 1.2], [0.3, 1.2]])
    ref = task_reference(circle((1.0, 0.0), 0.5, 1.0))
    p = TaskSpaceCTParams(form="linearizing", Kp=np.array([[1e5, 1e5], [1e9, 1e9]]), Kd=0.0)
    errs = []
    for fast in (True, False):
        with pytest.raises(Exception) as ei:
            simulate(liu, TaskSpaceCT, p, ref, 1.0, q0=q0, fast=fast)
        errs.append(ei.value)
    assert type(errs[0]) is type(errs[1]) and "episode 1" in str(errs[0]) and "episode 1" in str(errs[1])
    assert errs[0].t == errs[1].t == pytest.approx(1e-3)         # episode 0 diverges too, at 7 ms


def test_fields_are_declared_exactly():
    for fam in (TaskSpaceCT, RBFTaskSpace):
        assert fam.FUSED_FIELDS == {f.name for f in dataclasses.fields(fam.Params)}
        assert fam.__dict__["FUSED_CLOSED_FORMS"] == {"liu2link"}
