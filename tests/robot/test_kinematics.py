"""Kinematics against independent references: Pinocchio and Robotics Toolbox
built from the same DH tables, and central finite differences."""

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings, strategies as st

from armtrack.errors import InputError
from armtrack.peers import to_pinocchio, to_rtb
from armtrack.robot import kinematics as K
from armtrack.robot.random_chain import random_robot

CHAINS = [("dh", 0.0), ("mdh", 0.0), ("dh", 0.3), ("mdh", 0.3)]


def _pin_fk_jac(robot, q):
    model, fid = to_pinocchio(robot)
    data = model.createData()
    T = np.empty(q.shape[:-1] + (4, 4))
    J = np.empty(q.shape[:-1] + (6, robot.n))
    for idx in np.ndindex(q.shape[:-1]):
        pin.framesForwardKinematics(model, data, q[idx])
        T[idx] = data.oMf[fid].homogeneous
        pin.computeJointJacobians(model, data, q[idx])
        J[idx] = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
    return T, J


@pytest.mark.parametrize("conv,pp", CHAINS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fk_jacobian_match_pinocchio(conv, pp, seed):
    rng = np.random.default_rng(seed)
    robot = random_robot(rng, n=int(rng.integers(2, 8)), convention=conv, prismatic_prob=pp)
    q = robot.random_q(rng, 20)
    T_ref, J_ref = _pin_fk_jac(robot, q)
    T, J = K.fkine_jacobian(robot, q)
    np.testing.assert_allclose(T, T_ref, atol=1e-10, rtol=0)
    np.testing.assert_allclose(J, J_ref, atol=1e-10, rtol=0)
    np.testing.assert_allclose(K.fkine(robot, q), T_ref, atol=1e-10, rtol=0)
    # Tool-frame Jacobian == pin LOCAL.
    model, fid = to_pinocchio(robot)
    data = model.createData()
    Jt = K.jacobian(robot, q, frame="tool")
    for k in range(3):
        pin.computeJointJacobians(model, data, q[k])
        pin.framesForwardKinematics(model, data, q[k])
        np.testing.assert_allclose(Jt[k], pin.getFrameJacobian(model, data, fid, pin.LOCAL), atol=1e-10)


@pytest.mark.parametrize("conv", ["dh", "mdh"])
def test_fk_matches_rtb(conv):
    rng = np.random.default_rng(7)
    robot = random_robot(rng, n=6, convention=conv, prismatic_prob=0.25)
    r = to_rtb(robot)
    q = robot.random_q(rng, 10)
    T = K.fkine(robot, q)
    for k in range(10):
        np.testing.assert_allclose(T[k], r.fkine(q[k]).A, atol=1e-10)
        np.testing.assert_allclose(K.jacobian(robot, q[k]), r.jacob0(q[k]), atol=1e-10)


def test_fkine_all_frames_match_pinocchio_links():
    rng = np.random.default_rng(3)
    for conv in ("dh", "mdh"):
        robot = random_robot(rng, n=5, convention=conv, prismatic_prob=0.3)
        model, _ = to_pinocchio(robot)
        data = model.createData()
        q = robot.random_q(rng, 4)
        F = K.fkine_all(robot, q, include_tool=True)
        assert F.shape == (4, robot.n + 2, 4, 4)
        np.testing.assert_allclose(F[:, 0], np.broadcast_to(robot.base, (4, 4, 4)), atol=1e-14)
        for k in range(4):
            pin.framesForwardKinematics(model, data, q[k])
            for i in range(robot.n):
                fid = model.getFrameId(f"link{i + 1}")
                np.testing.assert_allclose(F[k, i + 1], data.oMf[fid].homogeneous, atol=1e-10)


@pytest.mark.parametrize("conv,pp", CHAINS)
def test_jacobian_equals_central_differences(conv, pp):
    rng = np.random.default_rng(11)
    robot = random_robot(rng, n=6, convention=conv, prismatic_prob=pp)
    q = robot.random_q(rng, 5)
    J = K.jacobian(robot, q)
    h = 1e-6
    T0 = K.fkine(robot, q)
    for i in range(robot.n):
        dq = np.zeros(robot.n)
        dq[i] = h
        Tp, Tm = K.fkine(robot, q + dq), K.fkine(robot, q - dq)
        v = (Tp[..., :3, 3] - Tm[..., :3, 3]) / (2 * h)
        dR = (Tp[..., :3, :3] - Tm[..., :3, :3]) / (2 * h)
        W = dR @ np.swapaxes(T0[..., :3, :3], -1, -2)        # [w]x
        w = np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)
        np.testing.assert_allclose(J[..., :3, i], v, atol=1e-8)
        np.testing.assert_allclose(J[..., 3:, i], w, atol=1e-8)


@pytest.mark.parametrize("conv,pp", CHAINS)
@pytest.mark.parametrize("frame", ["world", "tool"])
def test_jacobian_dot_equals_finite_difference_along_path(conv, pp, frame):
    rng = np.random.default_rng(5)
    robot = random_robot(rng, n=6, convention=conv, prismatic_prob=pp)
    q0 = robot.random_q(rng, 4)
    qd = rng.normal(size=(4, robot.n))
    h = 1e-6
    Jd = K.jacobian_dot(robot, q0, qd, frame=frame)
    fd = (K.jacobian(robot, q0 + h * qd, frame=frame) - K.jacobian(robot, q0 - h * qd, frame=frame)) / (2 * h)
    np.testing.assert_allclose(Jd, fd, atol=1e-7)


def test_jacobian_dot_matches_pinocchio():
    rng = np.random.default_rng(9)
    robot = random_robot(rng, n=6, convention="mdh", prismatic_prob=0.2)
    model, fid = to_pinocchio(robot)
    data = model.createData()
    q = robot.random_q(rng, 3)
    qd = rng.normal(size=(3, 6))
    Jd = K.jacobian_dot(robot, q, qd)
    for k in range(3):
        pin.computeJointJacobiansTimeVariation(model, data, q[k], qd[k])
        pin.updateFramePlacements(model, data)
        ref = pin.getFrameJacobianTimeVariation(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(Jd[k], ref, atol=1e-10)


def test_analytic_jacobian_equals_rpy_rates():
    rng = np.random.default_rng(2)
    robot = random_robot(rng, n=6)
    q = robot.random_q(rng, 5)
    qd = rng.normal(size=(5, 6))
    h = 1e-6
    Ja = K.analytic_jacobian(robot, q)
    Tp, Tm = K.fkine(robot, q + h * qd), K.fkine(robot, q - h * qd)
    drpy = (K.rpy_from_R(Tp[..., :3, :3]) - K.rpy_from_R(Tm[..., :3, :3])) / (2 * h)
    np.testing.assert_allclose(np.einsum("bij,bj->bi", Ja[:, 3:], qd), drpy, atol=1e-6)


def test_rpy_roundtrip_and_rotvec():
    rng = np.random.default_rng(0)
    rpy = rng.uniform([-np.pi, -np.pi / 2 + 0.01, -np.pi], [np.pi, np.pi / 2 - 0.01, np.pi], (100, 3))
    R = K.R_from_rpy(rpy)
    np.testing.assert_allclose(K.rpy_from_R(R), rpy, atol=1e-12)
    from scipy.spatial.transform import Rotation
    rv = K.rotvec(R)
    np.testing.assert_allclose(rv, Rotation.from_matrix(R).as_rotvec(), atol=1e-10)
    # Exactly pi about an axis.
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    Rpi = Rotation.from_rotvec(np.pi * axis).as_matrix()
    out = K.rotvec(Rpi[None])[0]
    assert np.isclose(np.linalg.norm(out), np.pi)
    assert np.allclose(np.abs(out / np.pi), np.abs(axis), atol=1e-8)


def test_manipulability_and_condition_number():
    rng = np.random.default_rng(4)
    robot = random_robot(rng, n=6)
    q = robot.random_q(rng, 6)
    J = K.jacobian(robot, q)
    ref = np.sqrt(np.linalg.det(J @ np.swapaxes(J, -1, -2)))
    np.testing.assert_allclose(K.manipulability(robot, q), ref, rtol=1e-9)
    np.testing.assert_allclose(K.condition_number(robot, q), np.linalg.cond(J), rtol=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), shape=st.lists(st.integers(1, 3), min_size=0, max_size=3),
       conv=st.sampled_from(["dh", "mdh"]))
def test_shapes_and_batch_equals_loop(seed, shape, conv):
    rng = np.random.default_rng(seed)
    robot = random_robot(rng, n=int(rng.integers(1, 7)), convention=conv, prismatic_prob=0.3)
    shape = tuple(shape)
    q = robot.random_q(rng, shape)
    qd = rng.normal(size=shape + (robot.n,))
    T, J = K.fkine_jacobian(robot, q)
    Jd = K.jacobian_dot(robot, q, qd)
    F = K.fkine_all(robot, q)
    assert T.shape == shape + (4, 4)
    assert J.shape == Jd.shape == shape + (6, robot.n)
    assert F.shape == shape + (robot.n + 1, 4, 4)
    # Batch vs one configuration at a time (and fkine / jacobian vs fkine_jacobian) are
    # different array shapes through NumPy's SIMD loops, so they may round apart: a
    # tolerance of a few hundred eps per link times the reach (|p| <~ 3 m here), far
    # below any kinematic error (a wrong sign or axis is O(0.1)).
    tol = 100 * robot.n * np.finfo(float).eps * max(1.0, float(np.abs(T[..., :3, 3]).max(initial=0.0)))
    for idx in np.ndindex(shape):
        np.testing.assert_allclose(K.fkine(robot, q[idx]), T[idx], rtol=0, atol=tol)
        np.testing.assert_allclose(K.jacobian(robot, q[idx]), J[idx], rtol=0, atol=tol)
        np.testing.assert_allclose(K.jacobian_dot(robot, q[idx], qd[idx]), Jd[idx], rtol=0,
                                   atol=tol * max(1.0, float(np.abs(qd).max(initial=0.0))))


# ---------------------------------------------------------------- Numba backend
# fkine_jacobian(backend="auto") switches to the compiled kernel at NUMBA_MIN_BATCH
# (256) configurations; both paths are checked on both sides of the switch against
# the NumPy reference and against Pinocchio.
SIZES = [1, 7, 255, 256, 1000]


def _backend_tol(robot, T):
    # Numba vs NumPy: the same formulas evaluated in a different order (scalar loop vs
    # (3, N) array expressions), measured ~4e-16 apart for n = 7; allow ~100 eps per
    # link times the reach, still 1e9 x below a real error.
    return 100 * robot.n * np.finfo(float).eps * max(1.0, float(np.abs(T[..., :3, 3]).max()))


@pytest.fixture
def numba_calls(monkeypatch):
    """Counts calls of the Numba FK/Jacobian kernel (fkine_jacobian imports it per call)."""
    from armtrack.robot import _kin_numba
    calls = []
    real = _kin_numba.fk_jac_batch

    def counting(*a):
        calls.append(a[9].shape[0])          # q (N, n)
        return real(*a)

    monkeypatch.setattr(_kin_numba, "fk_jac_batch", counting)
    return calls


@pytest.mark.parametrize("conv,pp", CHAINS)
@pytest.mark.parametrize("N", SIZES)
def test_fk_jacobian_both_backends_match_numpy_and_pinocchio(conv, pp, N, numba_calls):
    rng = np.random.default_rng(1000 + N)
    robot = random_robot(rng, n=7, convention=conv, prismatic_prob=pp)
    q = robot.random_q(rng, N)
    T_pin, J_pin = _pin_fk_jac(robot, q)
    T_np, J_np = K.fkine_jacobian(robot, q, backend="numpy")
    assert numba_calls == []
    T_nb, J_nb = K.fkine_jacobian(robot, q, backend="numba")
    assert numba_calls == [N]
    assert T_nb.shape == (N, 4, 4) and J_nb.shape == (N, 6, 7)
    for T, J in ((T_np, J_np), (T_nb, J_nb)):
        np.testing.assert_allclose(T, T_pin, atol=1e-10, rtol=0)      # independent reference
        np.testing.assert_allclose(J, J_pin, atol=1e-10, rtol=0)
    tol = _backend_tol(robot, T_np)
    np.testing.assert_allclose(T_nb, T_np, atol=tol, rtol=0)
    np.testing.assert_allclose(J_nb, J_np, atol=tol, rtol=0)
    # "auto" takes the kernel from 256 configurations on, and is then that path exactly.
    del numba_calls[:]
    T_a, J_a = K.fkine_jacobian(robot, q)
    assert numba_calls == ([N] if N >= K.NUMBA_MIN_BATCH else [])
    T_ref, J_ref = (T_nb, J_nb) if N >= K.NUMBA_MIN_BATCH else (T_np, J_np)
    np.testing.assert_array_equal(T_a, T_ref)                 # same code, same input: bit equal
    np.testing.assert_array_equal(J_a, J_ref)


@pytest.mark.parametrize("shape", [(2, 128), (4, 250), (3, 1, 5)])
def test_numba_backend_keeps_the_batch_shape(shape, numba_calls):
    rng = np.random.default_rng(17)
    robot = random_robot(rng, n=5, convention="mdh", prismatic_prob=0.3)
    q = robot.random_q(rng, shape)
    T_nb, J_nb = K.fkine_jacobian(robot, q, backend="numba")
    assert T_nb.shape == shape + (4, 4) and J_nb.shape == shape + (6, 5)
    T_pin, J_pin = _pin_fk_jac(robot, q)
    np.testing.assert_allclose(T_nb, T_pin, atol=1e-10, rtol=0)
    np.testing.assert_allclose(J_nb, J_pin, atol=1e-10, rtol=0)
    del numba_calls[:]
    K.fkine_jacobian(robot, q)
    assert numba_calls == ([int(np.prod(shape))] if np.prod(shape) >= 256 else [])


def test_numba_threshold_is_a_module_setting(monkeypatch, numba_calls):
    rng = np.random.default_rng(23)
    robot = random_robot(rng, n=4)
    q = robot.random_q(rng, 3)
    monkeypatch.setattr(K, "NUMBA_MIN_BATCH", 1)          # force the kernel for tiny batches
    T, J = K.fkine_jacobian(robot, q)
    assert numba_calls == [3]
    T_pin, J_pin = _pin_fk_jac(robot, q)
    np.testing.assert_allclose(T, T_pin, atol=1e-10, rtol=0)
    np.testing.assert_allclose(J, J_pin, atol=1e-10, rtol=0)
    monkeypatch.setattr(K, "NUMBA_MIN_BATCH", 10 ** 9)    # and the reference for big ones
    K.fkine_jacobian(robot, robot.random_q(rng, 1000))
    assert numba_calls == [3]
    with pytest.raises(InputError, match="backend"):
        K.fkine_jacobian(robot, q, backend="cuda")


def test_bad_shapes_raise_clear_errors():
    robot = random_robot(np.random.default_rng(0), n=3)
    with pytest.raises(InputError, match="expected q with last axis 3"):
        K.fkine(robot, np.zeros(4))
    with pytest.raises(InputError, match="frame"):
        K.jacobian(robot, np.zeros(3), frame="flange")


def test_rpy_at_gimbal_lock_reconstructs_R():
    for pitch in (np.pi / 2, -np.pi / 2):
        R = K.R_from_rpy(np.array([0.3, pitch, 0.5]))
        np.testing.assert_allclose(K.R_from_rpy(K.rpy_from_R(R)), R, atol=1e-12)
