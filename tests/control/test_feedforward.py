"""ComputedTorqueFeedforward: computed torque on the controller's model plus a feedforward table."""

import numpy as np
import pytest

from armtrack.control.basic import ComputedTorqueParams
from armtrack.control.feedforward import (ComputedTorqueFeedforward, ComputedTorqueFeedforwardParams, TorqueTable,
                                          table_index)
from armtrack.errors import InputError
from armtrack.robot import dynamics as D
from armtrack.robot.io import load_zoo
from armtrack.sim import RigidBodyPlant, joint_reference, simulate

pytestmark = pytest.mark.two_paths

Q0 = np.array([0.1, 0.4, -0.6, 0.2, 0.5, -0.3])
W = np.array([1.0, 0.8, 1.2, 1.5, 1.1, 0.9])


@pytest.fixture(scope="module")
def puma():
    return load_zoo("puma560")


def sine_ref(q0, A, w):
    return joint_reference(fn=lambda t: (q0 + A * np.sin(w * t[:, None]), A * w * np.cos(w * t[:, None]),
                                         -A * w * w * np.sin(w * t[:, None])))


def _run(robot, family, params, fast, B=2, dur=0.05):
    plant = RigidBodyPlant(robot, inertials=D.inertials_of(robot).with_payload(1.0))     # a mismatch
    return simulate(robot, family, params, sine_ref(Q0, 0.3, W), dur, q0=np.stack([Q0 + 0.02 * b for b in range(B)]),
                    qd0=np.full((B, 6), 0.1), plant=plant, fast=fast, log_tool=False, seed=0)


@pytest.mark.parametrize("fast", [False, True])
def test_zero_table_is_computed_torque(puma, fast):
    a = _run(puma, "computed_torque", ComputedTorqueParams(Kp=300.0, Kd=35.0), fast)
    b = _run(puma, ComputedTorqueFeedforward, ComputedTorqueFeedforwardParams(u=np.zeros((1, 1, 6)), Kp=300.0,
                                                                              Kd=35.0), fast)
    assert b.meta["fast"] == fast
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.tau, a.tau, rtol=0, atol=1e-9)


def test_fused_equals_numpy_and_the_table_is_added(puma):
    K = 60
    rng = np.random.default_rng(0)
    u = rng.standard_normal((K, 2, 6))
    prm = ComputedTorqueFeedforwardParams(u=TorqueTable(u), period=1e-3, Kp=200.0, Kd=30.0)
    f = _run(puma, ComputedTorqueFeedforward, prm, True)
    s = _run(puma, ComputedTorqueFeedforward, prm, False)
    np.testing.assert_allclose(f.q, s.q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(f.tau, s.tau, rtol=0, atol=1e-7)
    # The first command is the computed torque at the initial state plus row 0 of the table.
    z = _run(puma, ComputedTorqueFeedforward, ComputedTorqueFeedforwardParams(u=np.zeros((1, 1, 6)), Kp=200.0,
                                                                              Kd=30.0), True)
    np.testing.assert_allclose(f.tau[0] - z.tau[0], u[0], atol=1e-9)
    assert "TorqueTable(shape=(60, 2, 6)" in str(f.meta["params"]["u"])          # the log keeps no copy


def test_table_index_holds_the_last_row():
    assert table_index([0.0, 0.0014, 0.0016, 5.0], 1e-3, 3).tolist() == [0, 1, 2, 2]


def test_bad_tables_are_refused(puma):
    for u in (np.zeros((5, 6)), np.zeros((5, 3, 6)), np.full((5, 1, 6), np.nan)):
        with pytest.raises(InputError):
            ComputedTorqueFeedforward.init(ComputedTorqueFeedforwardParams(u=u), puma, 2, None)
