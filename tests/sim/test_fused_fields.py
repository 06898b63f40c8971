"""``fast`` never drops a Params field.

For every registered controller family and every field of its Params: either
the family runs on the fused Numba loop and the fused result moves when the
field changes (and still equals the NumPy path), or ``simulate(fast=True)``
refuses it with an InputError naming the family (and, for a family with a
fused kernel, the fields that kernel lacks).
"""

import dataclasses

import numpy as np
import pytest

from armtrack.control.base import get_controller, registered_controllers
from armtrack.control.basic import PD, PDParams
from armtrack.control.task_pd import TaskReference
from armtrack.control.task_space import task_reference
from armtrack.robot.io import load_zoo
from armtrack.robot.kinematics import fkine
from armtrack.errors import InputError
from armtrack.sim import KinematicPlant, RigidBodyPlant, simulate
from armtrack.sim import _numba

from conftest import sine_ref

pytestmark = pytest.mark.two_paths          # fused loop against the NumPy path

Q0P = np.array([0.1, 0.4, -0.6, 0.2, 0.5, -0.3])
W = np.array([1.0, 0.8, 1.2, 1.5, 1.1, 0.9])
FIELDS = ("q", "qd", "qdd", "tau")

#: Families expected on the fused loop.  If one drops out (a new Params field
#: its compiled law does not implement), implement the field in the law or
#: take the family out of this set knowingly.
EXPECTED_FUSED = {"pd", "computed_torque", "pid", "sliding_mode", "adaptive_robust", "adrc",
                  "adrc_velocity", "joint_angle_compensation", "ilc_feedforward", "task_pd_clik",
                  "task_pd_rac", "task_space_ct", "rbf_task_space"}

#: Families of seed 002, run on its arm planar2_liu (closed-form dynamics, square
#: 2 x 2 task Jacobian) instead of puma560.
CLOSED_FORM = {"task_space_ct", "rbf_task_space"}

#: Perturbed values for fields whose generic perturbation (x 1.5 + 1) has no
#: effect in this 30 ms run: an infinite or never-reached limit, a None default.
PERTURB = {("pid", "i_limit"): 1e-5, ("adaptive_robust", "rho_max"): 1e-4,
           ("adaptive_robust", "rho0"): 3.0, ("adrc", "b0"): 0.5, ("adrc_velocity", "b0"): 0.5,
           ("task_pd_clik", "period"): 2e-3, ("ilc_feedforward", "period"): 2e-3,
           ("joint_angle_compensation", "i_limit"): 1e-5,
           ("task_space_ct", "form"): "linearizing", ("task_space_ct", "smooth_eps"): 0.05,
           ("task_space_ct", "rows"): (1, 0), ("task_space_ct", "damping"): 0.05,
           ("rbf_task_space", "smooth_eps"): 0.05, ("rbf_task_space", "inputs"): "joint",
           ("rbf_task_space", "rows"): (1, 0), ("rbf_task_space", "damping"): 0.05}

#: Base parameters for fields that the default parameters do not read: the passivity
#: form's gains (task_space_ct's default form is "paper"), the damping of the nominal
#: model (rbf_task_space uses none by default), the task rows (swapping them changes
#: the result only when the two axes' gains differ).
BASE = {**{("task_space_ct", f): dict(form="passivity", Ks=0.5) for f in ("Lam", "K", "Ks", "smooth_eps")},
        ("task_space_ct", "rows"): dict(Kp=[30.0, 45.0]), ("rbf_task_space", "rows"): dict(K=[30.0, 45.0]),
        ("rbf_task_space", "damping"): dict(use_model=True)}

#: Values for Params fields without a default.
REQUIRED = {("ilc_feedforward", "u"): np.linspace(0.0, 0.02, 10)[:, None, None] * np.ones((1, 1, 6))}


def _params(name, family):
    kw = {}
    for f in dataclasses.fields(family.Params):
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            assert (name, f.name) in REQUIRED, f"add a value for {name}.{f.name} to REQUIRED"
            kw[f.name] = REQUIRED[(name, f.name)]
    return family.Params(**kw)


def _plant(puma, family):
    if family.command_type == "torque":
        return RigidBodyPlant(puma)                 # puma560: friction, no torque limits
    return KinematicPlant(puma, command=family.command_type)


def _perturbed(value):
    if isinstance(value, (bool, np.bool_)):
        return not value
    return np.asarray(value, float) * 1.5 + 1.0


def _task_ref(puma):
    """A tool-point circle of 3 cm around the tool position at Q0P."""
    p0 = fkine(puma, Q0P)[:3, 3]
    w = 2.0

    def fn(t):
        c, s_ = np.cos(w * t)[:, None], np.sin(w * t)[:, None]
        e1, e2 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
        r = 0.03
        return (p0 + r * (c - 1) * e1 + r * s_ * e2, r * w * (-s_ * e1 + c * e2),
                r * w * w * (-c * e1 - s_ * e2))
    return TaskReference(fn)


def _liu_run(family, params, fast):
    """planar2_liu: a 3 cm circle in the x-y plane, the two episodes starting off it and moving."""
    robot = load_zoo("planar2_liu")
    q0 = np.array([0.3, 1.2])
    p0 = fkine(robot, q0)[:2, 3]
    w, r = 2.0, 0.03

    def fn(t):
        c, s_ = np.cos(w * t)[:, None], np.sin(w * t)[:, None]
        return (p0 + r * np.hstack([c - 1, s_]), r * w * np.hstack([-s_, c]), r * w * w * np.hstack([-c, -s_]))
    return simulate(robot, family, params, task_reference(fn), 0.03, q0=np.stack([q0 + 0.05, q0 - 0.03]),
                    qd0=np.stack([[0.2, -0.1], [-0.15, 0.3]]), fast=fast, log_every=3, log_tool=False)


def _run(puma, family, params, fast):
    if getattr(family, "name", "") in CLOSED_FORM:
        return _liu_run(family, params, fast)
    task = family.__dict__.get("FUSED_REFERENCE", ("q_d",))[0] == "x_d"
    ref = _task_ref(puma) if task else sine_ref(Q0P, 0.3, W)
    # The joints start moving (qd0 != 0): puma560's Coulomb friction is sign(qd), and
    # a joint resting at qd ~ 1e-17 would make the two paths' rounding pick opposite
    # signs (a discrete decision, not a difference of the laws).
    return simulate(puma, family, params, ref, 0.03, q0=np.stack([Q0P + 0.05, Q0P - 0.03]),
                    qd0=np.stack([np.full(6, 0.2), np.full(6, -0.15)]),
                    plant=_plant(puma, family), fast=fast, log_every=3, log_tool=False)


@pytest.mark.parametrize("name", registered_controllers())
def test_every_params_field_is_fused_or_the_family_refuses_fast(puma, name):
    family = get_controller(name)
    base = _params(name, family)
    try:
        fused = _run(puma, family, base, True)
    except InputError as e:
        msg = str(e)
        assert name not in EXPECTED_FUSED, f"{name} no longer runs fused: {msg}"
        assert "fast=True" in msg and family.__name__ in msg and repr(name) in msg, msg
        declared = family.__dict__.get("FUSED_FIELDS")
        if declared is not None:
            for f in dataclasses.fields(base):
                if f.name not in declared:
                    assert f.name in msg, msg
        return
    assert name in EXPECTED_FUSED, f"{name} runs fused: add it to EXPECTED_FUSED"
    assert fused.meta["fast"]
    assert family.FUSED_FIELDS == {f.name for f in dataclasses.fields(base)}
    ref = _run(puma, family, base, False)
    for k in FIELDS:
        np.testing.assert_allclose(getattr(fused, k), getattr(ref, k), rtol=0, atol=1e-9)
    for f in dataclasses.fields(base):
        start = dataclasses.replace(base, **BASE.get((name, f.name), {}))
        value = PERTURB.get((name, f.name), None)
        value = _perturbed(getattr(start, f.name)) if value is None else value
        p = dataclasses.replace(start, **{f.name: value})
        ref0 = fused if start is base else _run(puma, family, start, True)
        a, b = _run(puma, family, p, True), _run(puma, family, p, False)
        assert a.meta["fast"] and not b.meta["fast"]
        for k in FIELDS:
            np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=0, atol=1e-9,
                                       err_msg=f"{name}.{f.name}: {k}")
        moved = max(float(np.abs(getattr(a, k) - getattr(ref0, k)).max()) for k in ("q", "tau"))
        assert moved > 1e-6, f"changing {name}.{f.name} did not change the fused result"


@dataclasses.dataclass(frozen=True, eq=False)
class _PDiParams(PDParams):
    Ki: float = 5.0


class _PDi(PD):
    """PD plus a field the fused law does not implement (re-declares the fused fields)."""

    Params = _PDiParams
    FUSED_LAW = PD.FUSED_LAW
    FUSED_FIELDS = PD.FUSED_FIELDS
    FUSED_REFERENCE = PD.FUSED_REFERENCE
    fused_setup = PD.__dict__["fused_setup"]


class _PDInherited(PD):
    """A subclass inherits no fused declaration (it may change step)."""


def test_new_params_field_is_never_dropped(puma):
    with pytest.raises(InputError, match=r"_PDi.*Ki"):
        _run(puma, _PDi, _PDiParams(), True)
    log = _run(puma, _PDi, _PDiParams(), "auto")
    assert not log.meta["fast"]                    # falls back to the NumPy path
    with pytest.raises(InputError, match="_PDInherited.*no fused kernel"):
        _run(puma, _PDInherited, PDParams(), True)
    assert not _run(puma, _PDInherited, PDParams(), "auto").meta["fast"]


def test_declared_fields_are_what_the_kernel_reads():
    for name in registered_controllers():
        family = get_controller(name)
        law = family.__dict__.get("FUSED_LAW")
        if law is not None:
            assert _numba.fused_law(family, _params(name, family)) == (law, None), name
            soa = family.__dict__.get("FUSED_SOA")
            if soa is not None:                   # the SIMD kernel reads exactly these fields
                assert family.__dict__["FUSED_FIELDS"] == _numba.SOA_KERNELS[soa], name


@pytest.mark.parametrize("command,order", [("position", 1), ("position", 2), ("velocity", 0), ("velocity", 1)])
def test_every_kinematic_servo_matches_numpy(puma, command, order):
    """The fused kinematic plant (all four servo models, with velocity limits that bind) equals NumPy."""
    name = "joint_angle_compensation" if command == "position" else "adrc_velocity"
    family = get_controller(name)
    plant = KinematicPlant(puma, command=command, order=order, time_constant=np.linspace(0.02, 0.07, 6),
                           wn=25.0, zeta=0.8, vlim=np.full(6, 0.6))
    ref = sine_ref(Q0P, 0.4, 3 * W)
    q0 = np.stack([Q0P + 0.2, Q0P - 0.1, Q0P])
    runs = [simulate(puma, family, family.Params(), ref, 0.2, q0=q0, plant=plant, fast=f, log_every=7,
                     log_tool=False) for f in (True, False)]
    assert runs[0].meta["fast"] and not runs[1].meta["fast"]
    assert 0.59 < np.max(np.abs(runs[1].qd)) <= 0.6 + 1e-12        # the limit binds
    for k in FIELDS:
        np.testing.assert_allclose(getattr(runs[0], k), getattr(runs[1], k), rtol=0, atol=1e-10, err_msg=k)


@pytest.mark.parametrize("name,kc,ks", [("pid", 4, 1), ("adrc", 2, 3), ("task_pd_rac", 5, 5),
                                        ("joint_angle_compensation", 3, 2)])
def test_control_and_sensor_rates_below_the_plant_rate_match_numpy(puma, name, kc, ks):
    """Multi-rate: command held for kc plant steps, measurement for ks (chunks of 512
    steps end mid-period: the held values carry across)."""
    family = get_controller(name)
    task = family.__dict__["FUSED_REFERENCE"][0] == "x_d"
    ref = _task_ref(puma) if task else sine_ref(Q0P, 0.3, W)
    kw = dict(q0=np.stack([Q0P + 0.05, Q0P - 0.03]), qd0=np.stack([np.full(6, 0.2), np.full(6, -0.15)]),
              plant=_plant(puma, family), log_every=5, log_tool=False, dt=1e-3,
              control_rate=1e3 / kc, sensor_rate=1e3 / ks)
    a = simulate(puma, family, _params(name, family), ref, 0.6, fast=True, **kw)
    b = simulate(puma, family, _params(name, family), ref, 0.6, fast=False, **kw)
    assert a.meta["fast"] and not b.meta["fast"]
    for k in FIELDS:
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=0, atol=1e-8, err_msg=k)


@pytest.mark.parametrize("name,ks", [("pd", 1), ("adrc", 3), ("joint_angle_compensation", 5)])
def test_sensor_noise_is_the_same_on_both_paths_and_common_with_equal_seeds(puma, name, ks):
    family = get_controller(name)
    kw = dict(q0=np.stack([Q0P, Q0P, Q0P + 0.01]), plant=_plant(puma, family), log_every=4, log_tool=False,
              sensor_rate=1e3 / ks, sensor_noise=(1e-3, np.linspace(0.01, 0.06, 6)), seed=[7, 7, 8])
    a = simulate(puma, family, family.Params(), sine_ref(Q0P, 0.3, W), 1.2, fast=True, **kw)
    b = simulate(puma, family, family.Params(), sine_ref(Q0P, 0.3, W), 1.2, fast=False, **kw)
    assert a.meta["fast"] and not b.meta["fast"]
    for k in FIELDS:
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=0, atol=1e-9, err_msg=k)
    # Equal seeds and initial states: the same noise, the same run, bit for bit (same path).
    np.testing.assert_array_equal(a.tau[:, 0], a.tau[:, 1])
    quiet = simulate(puma, family, family.Params(), sine_ref(Q0P, 0.3, W), 1.2, fast=True,
                     **{**kw, "sensor_noise": None})
    assert np.abs(quiet.tau[:, 0] - a.tau[:, 0]).max() > 1e-3      # the controller did see noise
