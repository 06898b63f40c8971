"""The dynamic regressor Y(q, qd, qdd) (tau = Y @ pi) against independent references:
armtrack's RNEA (world-frame spatial algebra, itself checked against Pinocchio),
Pinocchio's own joint-torque regressor (joint-frame parameters), and the NumPy
reference path against the Numba kernel."""

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings, strategies as st

from armtrack.errors import InputError, ModelError
from armtrack.peers import to_pinocchio
from armtrack.robot import dynamics as D
from armtrack.robot import regressor as RG
from armtrack.robot.io import load_zoo
from armtrack.robot.random_chain import random_robot

pytestmark = pytest.mark.two_paths   # Numba against NumPy (see tests/conftest.py)

CHAINS = [("dh", 0.0), ("mdh", 0.0), ("dh", 0.4), ("mdh", 0.4)]
ZOO = ["ur5", "puma560", "aubo_i5", "elbow3", "planar2"]


def _with_friction(robot, rng):
    links = tuple(ln.replace(viscous=float(rng.uniform(0.1, 2.0)), coulomb=float(rng.uniform(0.1, 2.0)),
                             motor_inertia=float(rng.uniform(0.0, 0.1))) for ln in robot.links)
    return robot.replace(links=links)


def _states(robot, rng, shape):
    shape = (shape,) if np.isscalar(shape) else tuple(shape)
    q = robot.random_q(rng, shape)
    qd = rng.normal(scale=1.5, size=q.shape)
    qdd = rng.normal(scale=3.0, size=q.shape)
    return q, qd, qdd


def _close(a, b, rtol=1e-10):
    """|a - b| <= rtol * max|b| (torques of very different joints share one scale)."""
    scale = max(1.0, float(np.abs(b).max()))
    np.testing.assert_allclose(a, b, rtol=0, atol=rtol * scale)


# --- Y @ pi equals RNEA -----------------------------------------------------
@pytest.mark.parametrize("conv,pp", CHAINS)
@pytest.mark.parametrize("seed", [0, 1])
def test_regressor_times_pi_is_rnea_random_chains(conv, pp, seed):
    rng = np.random.default_rng(200 + seed)
    robot = _with_friction(random_robot(rng, n=int(rng.integers(2, 8)), convention=conv,
                                        prismatic_prob=pp), rng)
    q, qd, qdd = _states(robot, rng, (3, 7))
    pi = RG.pi_of(robot)
    for be in ("numpy", "numba"):
        Y = RG.regressor(robot, q, qd, qdd, backend=be)
        assert Y.shape == (3, 7, robot.n, 13 * robot.n)
        _close(Y @ pi, D.rnea(robot, q, qd, qdd, friction=True))
        Y0 = RG.regressor(robot, q, qd, qdd, friction=False, backend=be)
        _close(Y0 @ pi, D.rnea(robot, q, qd, qdd, friction=False))
        Ys = RG.regressor(robot, q, qd, qdd, smooth_eps=0.05, backend=be)
        _close(Ys @ pi, D.rnea(robot, q, qd, qdd, friction=True, smooth_eps=0.05))
        # Lower block triangle: link i never loads joint j > i.
        for i in range(robot.n):
            assert np.all(Y[..., i + 1:, 13 * i:13 * i + 13] == 0)


@pytest.mark.parametrize("name", ZOO)
def test_regressor_times_pi_is_rnea_zoo(name):
    rng = np.random.default_rng(7)
    robot = _with_friction(load_zoo(name), rng)
    q, qd, qdd = _states(robot, rng, 40)
    qd[:3, 0] = 0.0                                   # sign(0) = 0 in both
    pi = RG.pi_of(robot)
    tau = D.rnea(robot, q, qd, qdd, friction=True)
    for be in ("numpy", "numba"):
        _close(RG.regressor(robot, q, qd, qdd, backend=be) @ pi, tau)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 7), conv=st.sampled_from(["dh", "mdh"]),
       pp=st.sampled_from([0.0, 0.5]))
def test_property_regressor_is_rnea(seed, n, conv, pp):
    rng = np.random.default_rng(seed)
    robot = _with_friction(random_robot(rng, n=n, convention=conv, prismatic_prob=pp), rng)
    q, qd, qdd = _states(robot, rng, 4)
    _close(RG.regressor(robot, q, qd, qdd) @ RG.pi_of(robot), D.rnea(robot, q, qd, qdd, friction=True))


def test_batched_inertials_payload():
    """pi_of on batched inertials (one payload per episode) still gives RNEA's torques."""
    rng = np.random.default_rng(3)
    robot = _with_friction(random_robot(rng, n=5, convention="mdh"), rng)
    pl = np.array([0.0, 0.5, 2.0])
    inr = D.inertials_of(robot).with_payload(pl, com=(0.01, 0.02, 0.05))
    pis = RG.pi_of(robot, inr)
    assert pis.shape == (3, 65)
    q, qd, qdd = _states(robot, rng, 3)
    tau = D.rnea(robot, q, qd, qdd, inr, friction=True)
    _close(np.einsum("bjp,bp->bj", RG.regressor(robot, q, qd, qdd), pis), tau)
    # Only the last link's 10 inertial parameters change.
    d = pis[2] - pis[0]
    assert np.all(d[:-13] == 0) and np.all(d[-3:] == 0) and d[-13] == pytest.approx(2.0, rel=1e-14)


def test_pi_round_trip():
    rng = np.random.default_rng(4)
    robot = _with_friction(random_robot(rng, n=4), rng)
    inr = D.inertials_of(robot)
    back = RG.inertials_from_pi(RG.pi_of(robot), tool=robot.tool)
    for f in ("mass", "h", "I_o", "motor", "viscous", "coulomb", "tool"):
        np.testing.assert_array_equal(getattr(back, f), getattr(inr, f))
    q, qd, qdd = _states(robot, rng, 5)
    np.testing.assert_allclose(D.rnea(robot, q, qd, qdd, back, friction=True),
                               D.rnea(robot, q, qd, qdd, friction=True), atol=1e-12)
    names = RG.parameter_names(2)
    assert names[:13] == ["m1", "mx1", "my1", "mz1", "xx1", "xy1", "xz1", "yy1", "yz1", "zz1",
                          "ia1", "fv1", "fc1"] and names[13] == "m2"
    np.testing.assert_array_equal(RG.inertial_columns(2), list(range(10)) + list(range(13, 23)))
    bad = RG.pi_of(robot).copy()
    bad[0] = -1.0
    with pytest.raises(ModelError):
        RG.inertials_from_pi(bad)


# --- Numba kernel against the NumPy reference ----------------------------------
@pytest.mark.parametrize("conv,pp", CHAINS)
def test_numba_matches_numpy(conv, pp):
    rng = np.random.default_rng(31)
    robot = random_robot(rng, n=6, convention=conv, prismatic_prob=pp)
    q, qd, qdd = _states(robot, rng, 257)
    ref = RG.regressor(robot, q, qd, qdd, backend="numpy")
    scale = np.abs(ref).max()
    for par in (False, True):
        got = RG.regressor(robot, q, qd, qdd, backend="numba", parallel=par)
        # Same formulas, different operation order: agreement to round-off of the largest entry.
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * scale)
    one = RG.regressor(robot, q[0], qd[0], qdd[0])
    assert one.shape == (6, 78)
    np.testing.assert_allclose(one, ref[0], rtol=0, atol=1e-12 * scale)
    # Broadcasting: one q against many velocities.
    b = RG.regressor(robot, q[0], qd[:4], qdd[:4])
    np.testing.assert_allclose(b, RG.regressor(robot, np.broadcast_to(q[0], (4, 6)), qd[:4], qdd[:4]))
    assert RG.regressor(robot, q[:0], qd[:0], qdd[:0]).shape == (0, 6, 78)


# --- Pinocchio's joint-torque regressor ------------------------------------------
def _pin_regressor(robot, q, qd, qdd):
    model = to_pinocchio(robot)[0]
    data = model.createData()
    Y = np.array([pin.computeJointTorqueRegressor(model, data, q[k], qd[k], qdd[k]).copy()
                  for k in range(q.shape[0])])
    pi = np.concatenate([model.inertias[i].toDynamicParameters() for i in range(1, model.njoints)])
    return Y, pi


def _rank(M):
    s = np.linalg.svd(M, compute_uv=False)
    return int(np.sum(s > 1e-9 * s[0]))


@pytest.mark.parametrize("seed,robot_id", list(enumerate(["dh", "mdh", "dh-prismatic", "mdh-prismatic",
                                                           "puma560", "ur5"])))
def test_against_pinocchio_regressor(seed, robot_id):
    """Torques agree; the column spaces agree (parameters live in different frames:
    Pinocchio's in joint frames, ours in link frames, related by a fixed invertible
    map per body, so the spans of the inertial columns must coincide)."""
    rng = np.random.default_rng(300 + seed)
    if robot_id in ("puma560", "ur5"):
        robot = load_zoo(robot_id)
    else:
        conv, *pr = robot_id.split("-")
        robot = random_robot(rng, n=5, convention=conv, prismatic_prob=0.5 if pr else 0.0)
    n = robot.n
    q, qd, qdd = _states(robot, rng, 60)
    Yp, pip = _pin_regressor(robot, q, qd, qdd)
    Y = RG.regressor(robot, q, qd, qdd, friction=False)
    ic = RG.inertial_columns(n)
    Yi = Y[..., ic]
    pi = RG.pi_of(robot)
    _close(Yi @ pi[ic], Yp @ pip)
    # Armature (not in Pinocchio's regressor) is the rest of RNEA.
    _close(Yi @ pi[ic] + qdd * pi[10::13], D.rnea(robot, q, qd, qdd))
    A, B = Yi.reshape(-1, 10 * n), Yp.reshape(-1, 10 * n)
    ra, rb, rab = _rank(A), _rank(B), _rank(np.hstack([A, B]))
    assert ra == rb == rab, (ra, rb, rab)
    assert ra < 10 * n                                      # not trivially full
    # And every Pinocchio column is reproduced by ours (least-squares residual at round-off).
    X = np.linalg.lstsq(A, B, rcond=None)[0]
    np.testing.assert_allclose(A @ X, B, rtol=0, atol=1e-9 * np.abs(B).max())


# --- errors ---------------------------------------------------------------------------
def test_input_errors():
    robot = load_zoo("planar2")
    q = np.zeros(2)
    with pytest.raises(InputError, match="qd"):
        RG.regressor(robot, q, np.zeros(3), q)
    with pytest.raises(InputError, match="q"):
        RG.regressor(robot, [np.nan, 0.0], q, q)
    with pytest.raises(InputError, match="backend"):
        RG.regressor(robot, q, q, q, backend="cuda")
    with pytest.raises(InputError, match="smooth_eps"):
        RG.regressor(robot, q, q, q, smooth_eps=0.0)
    with pytest.raises(InputError, match="batch shapes"):
        RG.regressor(robot, np.zeros((3, 2)), np.zeros((4, 2)), q)
    with pytest.raises(InputError, match="closed_form"):
        RG.regressor(load_zoo("planar2_liu"), q, q, q)
    with pytest.raises(InputError, match="pi"):
        RG.inertials_from_pi(np.zeros(14))
    with pytest.raises(InputError, match="inertials"):
        RG.pi_of(robot, D.inertials_of(load_zoo("elbow3")))
