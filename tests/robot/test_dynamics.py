"""Dynamics against independent references: Pinocchio built from the same
parameters, textbook closed forms, central finite differences, and the
identities the control laws rely on (skew-symmetry of Mdot - 2C)."""

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings, strategies as st

from armtrack.errors import InputError, ModelError, SingularityError
from armtrack.peers import to_pinocchio
from armtrack.robot import dynamics as D
from armtrack.robot.closed_form import closed_form_mcg, validate_params
from armtrack.robot.io import load_zoo, zoo_names
from armtrack.robot.model import ClosedFormDynamics, Link, Robot
from armtrack.robot.random_chain import random_inertia, random_robot

CHAINS = [("dh", 0.0), ("mdh", 0.0), ("dh", 0.35), ("mdh", 0.35)]
ZOO = ["ur5", "puma560", "aubo_i5"]


def _pin_all(robot, q, qd, qdd, pmodel=None):
    model = pmodel if pmodel is not None else to_pinocchio(robot)[0]
    data = model.createData()
    out = {k: [] for k in ("tau", "M", "C", "g")}
    for k in range(q.shape[0]):
        out["tau"].append(pin.rnea(model, data, q[k], qd[k], qdd[k]).copy())
        M = pin.crba(model, data, q[k]).copy()
        out["M"].append(np.triu(M) + np.triu(M, 1).T)
        out["C"].append(pin.computeCoriolisMatrix(model, data, q[k], qd[k]).copy())
        out["g"].append(pin.computeGeneralizedGravity(model, data, q[k]).copy())
    return {k: np.array(v) for k, v in out.items()}


def _check_vs_pin(robot, rng, B=8, inertials=None, pmodel=None):
    q = robot.random_q(rng, B)
    qd = rng.normal(scale=1.5, size=(B, robot.n))
    qdd = rng.normal(scale=3.0, size=(B, robot.n))
    ref = _pin_all(robot, q, qd, qdd, pmodel)
    tol = dict(atol=1e-9, rtol=1e-10)
    for be in ("numpy", "numba"):
        np.testing.assert_allclose(D.rnea(robot, q, qd, qdd, inertials, backend=be), ref["tau"], **tol)
        np.testing.assert_allclose(D.mass_matrix(robot, q, inertials, backend=be), ref["M"], **tol)
        np.testing.assert_allclose(D.coriolis_matrix(robot, q, qd, inertials, backend=be), ref["C"], **tol)
        np.testing.assert_allclose(D.gravity_torque(robot, q, inertials, backend=be), ref["g"], **tol)


@pytest.mark.parametrize("conv,pp", CHAINS)
@pytest.mark.parametrize("seed", [0, 1])
def test_match_pinocchio_random_chains(conv, pp, seed):
    rng = np.random.default_rng(100 + seed)
    robot = random_robot(rng, n=int(rng.integers(2, 8)), convention=conv, prismatic_prob=pp)
    _check_vs_pin(robot, rng)


@pytest.mark.parametrize("name", ZOO)
def test_match_pinocchio_zoo(name):
    if name not in zoo_names():
        pytest.skip(f"zoo model {name} not present yet")
    robot = load_zoo(name)
    _check_vs_pin(robot, np.random.default_rng(5))


# --- textbook planar 2-link -------------------------------------------------
def _planar2(m1=1.3, m2=0.9, l1=0.8, l2=0.6, lc1=0.35, lc2=0.25, g=9.81):
    def rod(m, l):
        return np.diag([0.0, m * l * l / 12, m * l * l / 12])
    # DH frame i sits at the distal joint, x along the link: COM at -(l - lc).
    links = (Link(a=l1, mass=m1, com=[-(l1 - lc1), 0, 0], inertia=rod(m1, l1)),
             Link(a=l2, mass=m2, com=[-(l2 - lc2), 0, 0], inertia=rod(m2, l2)))
    return Robot("planar2", links, gravity=[0.0, -g, 0.0])


def test_planar2_textbook():
    m1, m2, l1, l2, lc1, lc2, g = 1.3, 0.9, 0.8, 0.6, 0.35, 0.25, 9.81
    I1, I2 = m1 * l1**2 / 12, m2 * l2**2 / 12
    robot = _planar2(m1, m2, l1, l2, lc1, lc2, g)
    rng = np.random.default_rng(3)
    q = rng.uniform(-np.pi, np.pi, (20, 2))
    qd = rng.normal(size=(20, 2))
    c1, c2, s2, c12 = np.cos(q[:, 0]), np.cos(q[:, 1]), np.sin(q[:, 1]), np.cos(q.sum(1))
    Mref = np.empty((20, 2, 2))
    Mref[:, 0, 0] = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I1 + I2
    Mref[:, 0, 1] = Mref[:, 1, 0] = m2 * (lc2**2 + l1 * lc2 * c2) + I2
    Mref[:, 1, 1] = m2 * lc2**2 + I2
    h = -m2 * l1 * lc2 * s2
    Cref = np.zeros((20, 2, 2))
    Cref[:, 0, 0] = h * qd[:, 1]
    Cref[:, 0, 1] = h * (qd[:, 0] + qd[:, 1])
    Cref[:, 1, 0] = -h * qd[:, 0]
    Gref = np.stack([(m1 * lc1 + m2 * l1) * g * c1 + m2 * lc2 * g * c12, m2 * lc2 * g * c12], -1)
    np.testing.assert_allclose(D.mass_matrix(robot, q), Mref, atol=1e-12)
    np.testing.assert_allclose(D.coriolis_matrix(robot, q, qd), Cref, atol=1e-12)
    np.testing.assert_allclose(D.gravity_torque(robot, q), Gref, atol=1e-12)


# --- identities ---------------------------------------------------------------
@pytest.mark.parametrize("conv,pp", CHAINS)
def test_skew_symmetry_and_coriolis_identity(conv, pp):
    rng = np.random.default_rng(11)
    robot = random_robot(rng, n=6, convention=conv, prismatic_prob=pp)
    q = robot.random_q(rng, 6)
    qd = rng.normal(size=(6, 6))
    eps = 1e-6
    Mdot = (D.mass_matrix(robot, q + eps * qd) - D.mass_matrix(robot, q - eps * qd)) / (2 * eps)
    C = D.coriolis_matrix(robot, q, qd)
    S = Mdot - 2 * C
    np.testing.assert_allclose(S, -np.swapaxes(S, -1, -2), atol=1e-6)
    np.testing.assert_allclose(Mdot, C + np.swapaxes(C, -1, -2), atol=1e-6)
    Cqd = (C @ qd[..., None])[..., 0]
    np.testing.assert_allclose(Cqd, D.rnea(robot, q, qd, 0 * qd) - D.gravity_torque(robot, q), atol=1e-10)
    np.testing.assert_allclose(D.bias_torque(robot, q, qd), D.rnea(robot, q, qd, 0 * qd), atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 7), conv=st.sampled_from(["dh", "mdh"]),
       pp=st.sampled_from([0.0, 0.5]))
def test_property_rnea_equals_M_C_g(seed, n, conv, pp):
    rng = np.random.default_rng(seed)
    robot = random_robot(rng, n=n, convention=conv, prismatic_prob=pp)
    q = robot.random_q(rng, 3)
    qd, qdd = rng.normal(size=(2, 3, n))
    M = D.mass_matrix(robot, q)
    C = D.coriolis_matrix(robot, q, qd)
    g = D.gravity_torque(robot, q)
    tau = D.rnea(robot, q, qd, qdd)
    np.testing.assert_allclose(tau, (M @ qdd[..., None] + C @ qd[..., None])[..., 0] + g, atol=1e-9)
    np.testing.assert_allclose(tau, D.rnea(robot, q, qd, qdd, backend="numpy"), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(M, np.swapaxes(M, -1, -2), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(M) > 0)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("friction", [False, True])
def test_forward_inverse_round_trip(friction, backend):
    rng = np.random.default_rng(12)
    robot = random_robot(rng, n=6, convention="mdh", prismatic_prob=0.3)
    links = tuple(ln.replace(viscous=float(rng.uniform(0, 1)), coulomb=float(rng.uniform(0, 2)))
                  for ln in robot.links)
    robot = robot.replace(links=links)
    q = robot.random_q(rng, (3, 4))
    qd = rng.normal(size=(3, 4, 6))
    qdd = rng.normal(size=(3, 4, 6))
    tau = D.rnea(robot, q, qd, qdd, friction=friction, smooth_eps=0.01, backend=backend)
    back = D.forward_dynamics(robot, q, qd, tau, friction=friction, smooth_eps=0.01, backend=backend)
    assert back.shape == (3, 4, 6)
    np.testing.assert_allclose(back, qdd, atol=1e-9)
    if friction:
        f0 = D.rnea(robot, q, qd, qdd, backend=backend)
        np.testing.assert_allclose(tau - f0, D.friction_torque(robot, qd, 0.01), atol=1e-12)
        inr = D.inertials_of(robot)
        np.testing.assert_allclose(D.friction_torque(robot, qd), inr.viscous * qd + inr.coulomb * np.sign(qd))


def test_batched_equals_loop_and_broadcasting():
    rng = np.random.default_rng(13)
    robot = random_robot(rng, n=5, convention="dh", prismatic_prob=0.3)
    q = robot.random_q(rng, (2, 3))
    qd = rng.normal(size=(2, 3, 5))
    qdd = rng.normal(size=(5,))                      # broadcasts against (2, 3)
    tau = D.rnea(robot, q, qd, qdd)
    M = D.mass_matrix(robot, q)
    C = D.coriolis_matrix(robot, q, qd)
    assert tau.shape == (2, 3, 5) and M.shape == C.shape == (2, 3, 5, 5)
    for idx in np.ndindex(2, 3):
        np.testing.assert_allclose(tau[idx], D.rnea(robot, q[idx], qd[idx], qdd), atol=1e-12)
        np.testing.assert_allclose(M[idx], D.mass_matrix(robot, q[idx]), atol=1e-12)
        np.testing.assert_allclose(C[idx], D.coriolis_matrix(robot, q[idx], qd[idx]), atol=1e-12)
    assert D.rnea(robot, q[0, 0], qd[0, 0], qdd).shape == (5,)
    assert D.gravity_torque(robot, q[0, 0]).shape == (5,)


# --- payloads and scaling --------------------------------------------------------
def test_payload_matches_pinocchio_and_robot_with_payload():
    rng = np.random.default_rng(14)
    robot = random_robot(rng, n=6, convention="mdh", prismatic_prob=0.2)
    mp, com, Ip = 2.5, np.array([0.05, -0.02, 0.1]), random_inertia(rng, 2.5)
    inr = D.inertials_of(robot).with_payload(mp, com, Ip)
    model, fid = to_pinocchio(robot)
    fr = model.frames[fid]
    model.inertias[fr.parentJoint] = model.inertias[fr.parentJoint] + fr.placement.act(
        pin.Inertia(mp, com.copy(), Ip.copy()))
    _check_vs_pin(robot, rng, inertials=inr, pmodel=model)
    # Independent second route: Robot.with_payload (COM-inertia merge).
    rp = robot.with_payload(mp, com, Ip)
    q = robot.random_q(rng, 4)
    qd, qdd = rng.normal(size=(2, 4, 6))
    np.testing.assert_allclose(D.rnea(robot, q, qd, qdd, inr), D.rnea(rp, q, qd, qdd), atol=1e-10)
    assert float(inr.payload_mass) == mp


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_batched_payload_per_episode(backend):
    rng = np.random.default_rng(15)
    robot = random_robot(rng, n=4, convention="dh")
    masses = np.array([0.0, 1.0, 3.0])
    inr = D.inertials_of(robot).with_payload(masses, com=[0.0, 0.0, 0.1])
    assert inr.batch_shape == (3,)
    q = robot.random_q(rng, 3)
    qd, qdd = rng.normal(size=(2, 3, 4))
    tau = D.rnea(robot, q, qd, qdd, inr, backend=backend)
    M = D.mass_matrix(robot, q, inr, backend=backend)
    C = D.coriolis_matrix(robot, q, qd, inr, backend=backend)
    qddf = D.forward_dynamics(robot, q, qd, tau, inr, backend=backend)
    np.testing.assert_allclose(qddf, qdd, atol=1e-9)
    for b, m in enumerate(masses):
        one = D.inertials_of(robot).with_payload(m, com=[0.0, 0.0, 0.1])
        np.testing.assert_allclose(tau[b], D.rnea(robot, q[b], qd[b], qdd[b], one, backend="numpy"), atol=1e-12)
        np.testing.assert_allclose(M[b], D.mass_matrix(robot, q[b], one, backend="numpy"), atol=1e-12)
        np.testing.assert_allclose(C[b], D.coriolis_matrix(robot, q[b], qd[b], one, backend="numpy"),
                                   atol=1e-11)
    # One configuration, three payloads: the batch comes from the inertials.
    g = D.gravity_torque(robot, q[0], inr, backend=backend)
    assert g.shape == (3, 4)
    np.testing.assert_allclose(g[2], D.gravity_torque(robot, q[0], inr.scaled(1.0), backend="numpy")[2])


def test_scaled():
    rng = np.random.default_rng(16)
    robot = random_robot(rng, n=5, convention="mdh", prismatic_prob=0.2)
    f = rng.uniform(0.8, 1.2, 5)
    links = tuple(ln.replace(mass=ln.mass * fi, inertia=ln.inertia * fi) for ln, fi in zip(robot.links, f))
    ref = robot.replace(links=links)
    inr = D.inertials_of(robot).scaled(f)
    q = robot.random_q(rng, 4)
    qd, qdd = rng.normal(size=(2, 4, 5))
    np.testing.assert_allclose(D.rnea(robot, q, qd, qdd, inr), D.rnea(ref, q, qd, qdd), atol=1e-10)
    # Batched factors (B, n).
    F = rng.uniform(0.8, 1.2, (4, 5))
    inrB = D.inertials_of(robot).scaled(F)
    MB = D.mass_matrix(robot, q, inrB)
    for b in range(4):
        np.testing.assert_allclose(MB[b], D.mass_matrix(robot, q[b], D.inertials_of(robot).scaled(F[b])),
                                   atol=1e-12)
    with pytest.raises(ModelError):
        D.inertials_of(robot).scaled(-1.0)


# --- closed forms ---------------------------------------------------------------
P_LIU = [1.66, 0.42, 0.63, 3.75, 1.25]


def _liu():
    cf = ClosedFormDynamics("liu2link", validate_params("liu2link", {"P": P_LIU}, 2))
    return Robot("planar2_liu", (Link(a=1.0), Link(a=1.0)), gravity=[0.0, -9.8, 0.0], closed_form=cf)


def test_closed_form_dispatch_and_payload():
    robot = _liu()
    rng = np.random.default_rng(17)
    q = rng.uniform(-np.pi, np.pi, (6, 2))
    qd, qdd = rng.normal(size=(2, 6, 2))
    M, C, G = closed_form_mcg(robot, q, qd)
    tau = D.rnea(robot, q, qd, qdd)
    np.testing.assert_allclose(tau, (M @ qdd[..., None])[..., 0] + (C @ qd[..., None])[..., 0] + G, atol=1e-12)
    np.testing.assert_allclose(D.mass_matrix(robot, q), M, atol=1e-12)
    np.testing.assert_allclose(D.coriolis_matrix(robot, q, qd), C, atol=1e-12)
    np.testing.assert_allclose(D.gravity_torque(robot, q), G, atol=1e-12)
    np.testing.assert_allclose(D.forward_dynamics(robot, q, qd, tau), qdd, atol=1e-10)
    np.testing.assert_allclose(D.gravity_torque(robot, q, gravity=np.zeros(3)), 0.0)
    # Payload: per-episode tip masses.
    pl = np.linspace(0, 2, 6)
    inr = D.inertials_of(robot).with_payload(pl)
    Mp, Cp, Gp = closed_form_mcg(robot, q, qd, payload=pl)
    np.testing.assert_allclose(D.rnea(robot, q, qd, qdd, inr),
                               (Mp @ qdd[..., None])[..., 0] + (Cp @ qd[..., None])[..., 0] + Gp, atol=1e-12)
    # Uniform scaling scales the whole closed form; per-link factors are rejected.
    np.testing.assert_allclose(D.mass_matrix(robot, q, inr.scaled(1.2)), 1.2 * Mp, atol=1e-12)
    with pytest.raises(InputError):
        D.mass_matrix(robot, q, D.inertials_of(robot).scaled([1.0, 1.2]))
    with pytest.raises(InputError):
        D.gravity_torque(robot, q, gravity=[0, 0, -9.81])
    # Skew-symmetry of the closed form too.
    eps = 1e-6
    Md = (D.mass_matrix(robot, q + eps * qd) - D.mass_matrix(robot, q - eps * qd)) / (2 * eps)
    S = Md - 2 * D.coriolis_matrix(robot, q, qd)
    np.testing.assert_allclose(S, -np.swapaxes(S, -1, -2), atol=1e-7)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_liu_form_equals_a_physical_two_link_rnea_at_random_q(seed):
    """Independent reference: a physical planar 2-link arm (random masses, COMs
    along the links, inertias) simulated by RNEA, and the Liu form with its
    lumped parameters p1 = m1 lc1^2 + I1 + m2 l1^2, p2 = m2 lc2^2 + I2,
    p3 = m2 l1 lc2, p4 = m1 lc1 + m2 l1, p5 = m2 lc2 -- at random q, qd, qdd,
    with and without a tip payload (p += m L)."""
    rng = np.random.default_rng(100 + seed)
    l1, l2 = rng.uniform(0.4, 1.5, 2)
    m1, m2 = rng.uniform(0.5, 5.0, 2)
    lc1, lc2 = rng.uniform(0.1, 0.9) * l1, rng.uniform(0.1, 0.9) * l2
    I1, I2 = rng.uniform(0.01, 0.3, 2)
    g = 9.8
    links = (Link(a=l1, mass=m1, com=(lc1 - l1, 0.0, 0.0), inertia=np.diag([I1, I1, I1])),
             Link(a=l2, mass=m2, com=(lc2 - l2, 0.0, 0.0), inertia=np.diag([I2, I2, I2])))
    phys = Robot("phys2", links, gravity=[0.0, -g, 0.0])
    P = [m1 * lc1 ** 2 + I1 + m2 * l1 ** 2, m2 * lc2 ** 2 + I2, m2 * l1 * lc2, m1 * lc1 + m2 * l1, m2 * lc2]
    cf = ClosedFormDynamics("liu2link", validate_params("liu2link", {"P": P, "l1": l1, "l2": l2, "g": g}, 2))
    liu = Robot("liu", (Link(a=l1), Link(a=l2)), gravity=[0.0, -g, 0.0], closed_form=cf)
    q = rng.uniform(-np.pi, np.pi, (16, 2))
    qd, qdd = rng.normal(scale=2.0, size=(2, 16, 2))
    np.testing.assert_allclose(D.rnea(liu, q, qd, qdd), D.rnea(phys, q, qd, qdd), rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(D.mass_matrix(liu, q), D.mass_matrix(phys, q), rtol=1e-11, atol=1e-12)
    pl = rng.uniform(0.0, 2.0, 16)
    np.testing.assert_allclose(D.rnea(liu, q, qd, qdd, D.inertials_of(liu).with_payload(pl)),
                               D.rnea(phys, q, qd, qdd, D.inertials_of(phys).with_payload(pl)),
                               rtol=1e-11, atol=1e-11)


def test_liu_rejects_parameters_whose_mass_matrix_is_indefinite_somewhere():
    # p1 p2 = 0.4 < p3^2 = 0.49: D(q = 0) has a negative eigenvalue (-0.016).
    P = [4.0, 0.1, 0.7, 1.0, 1.0]
    c = 1.0
    D0 = np.array([[P[0] + P[1] + 2 * P[2] * c, P[1] + P[2] * c], [P[1] + P[2] * c, P[1]]])
    assert np.linalg.eigvalsh(D0)[0] < 0
    with pytest.raises(ModelError, match="positive definite"):
        validate_params("liu2link", {"P": P}, 2)
    # On the boundary's good side it is accepted, and D(q) is PD at every q.
    P_ok = [4.0, 0.1, 0.63, 1.0, 1.0]
    validate_params("liu2link", {"P": P_ok}, 2)
    for q2 in np.linspace(-np.pi, np.pi, 73):
        c = np.cos(q2)
        Dq = np.array([[P_ok[0] + P_ok[1] + 2 * P_ok[2] * c, P_ok[1] + P_ok[2] * c], [P_ok[1] + P_ok[2] * c, P_ok[1]]])
        assert np.linalg.eigvalsh(Dq)[0] > 0


# --- task space (seed 002 eqs. 6-8) ---------------------------------------------
@pytest.mark.parametrize("which", ["physical", "liu"])
def test_task_space(which):
    robot = _planar2() if which == "physical" else _liu()
    rng = np.random.default_rng(18)
    q = np.stack([rng.uniform(-np.pi, np.pi, 8), rng.uniform(0.3, 2.8, 8)], -1)
    qd, qdd = rng.normal(size=(2, 8, 2))
    ts = D.task_space(robot, q, qd, rows=[0, 1])
    assert ts.Dx.shape == (8, 2, 2) and ts.Gx.shape == (8, 2) and ts.J.shape == (8, 2, 2)
    # F = Dx xdd + Cx xd + Gx equals J^-T tau with xdd = J qdd + Jdot qd.
    xd = (ts.J @ qd[..., None])[..., 0]
    xdd = (ts.J @ qdd[..., None] + ts.Jdot @ qd[..., None])[..., 0]
    F = (ts.Dx @ xdd[..., None] + ts.Cx @ xd[..., None])[..., 0] + ts.Gx
    tau = D.rnea(robot, q, qd, qdd)
    np.testing.assert_allclose((np.swapaxes(ts.J, -1, -2) @ F[..., None])[..., 0], tau, atol=1e-9)
    # Dx_dot - 2 Cx is skew (central differences along the motion).
    eps = 1e-6
    Dp = D.task_space(robot, q + eps * qd, qd, rows=[0, 1]).Dx
    Dm = D.task_space(robot, q - eps * qd, qd, rows=[0, 1]).Dx
    S = (Dp - Dm) / (2 * eps) - 2 * ts.Cx
    np.testing.assert_allclose(S, -np.swapaxes(S, -1, -2), atol=1e-5)


def test_task_space_singularity():
    robot = _liu()
    q = np.array([[0.3, 0.5], [0.2, 0.0]])         # second state stretched out
    qd = np.ones((2, 2))
    with pytest.raises(SingularityError) as e:
        D.task_space(robot, q, qd, rows=[0, 1])
    assert "batch index (1,)" in str(e.value)
    ts = D.task_space(robot, q, qd, rows=[0, 1], damping=0.05)
    for a in (ts.Dx, ts.Cx, ts.Gx):
        assert np.all(np.isfinite(a))
    with pytest.raises(InputError):
        D.task_space(robot, q, qd, rows=[0, 1, 2])


def test_input_errors():
    robot = _planar2()
    with pytest.raises(InputError):
        D.rnea(robot, np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(InputError):
        D.rnea(robot, np.zeros((4, 2)), np.zeros((3, 2)), np.zeros(2))
    with pytest.raises(InputError):
        D.rnea(robot, np.zeros(2), np.zeros(2), np.zeros(2), gravity=[0, 1])
    with pytest.raises(ModelError):
        D.inertials_of(robot).with_payload(-1.0)


# --- Numba path agrees with the NumPy reference -------------------------------------
@pytest.mark.parametrize("conv,pp", CHAINS)
def test_numba_matches_numpy(conv, pp):
    from armtrack.robot import _dynamics_numba as NB
    rng = np.random.default_rng(19)
    robot = random_robot(rng, n=6, convention=conv, prismatic_prob=pp)
    links = tuple(ln.replace(viscous=float(rng.uniform(0, 1)), coulomb=float(rng.uniform(0, 2)))
                  for ln in robot.links)
    robot = robot.replace(links=links)
    inr = D.inertials_of(robot).with_payload(1.5, [0.0, 0.02, 0.05])
    nd = D.numba_dynamics(robot, inr)
    B = 16
    q = robot.random_q(rng, B)
    qd, qdd = rng.normal(size=(2, B, 6))
    tol = dict(rtol=1e-12, atol=1e-12)
    for fr, eps in ((False, None), (True, None), (True, 0.05)):
        tau = D.rnea(robot, q, qd, qdd, inr, friction=fr, smooth_eps=eps, backend="numpy")
        qddf = D.forward_dynamics(robot, q, qd, tau + 1.0, inr, friction=fr, smooth_eps=eps,
                                  backend="numpy")
        np.testing.assert_allclose(D.rnea(robot, q, qd, qdd, inr, friction=fr, smooth_eps=eps), tau, **tol)
        for par in (False, True):
            np.testing.assert_allclose(NB.rnea_batch_nb(nd, q, qd, qdd, fr, eps, parallel=par), tau, **tol)
            np.testing.assert_allclose(NB.forward_dynamics_batch_nb(nd, q, qd, tau + 1.0, fr, eps, parallel=par),
                                       qddf, **tol)
        fd = nd.fd_function(friction=fr, smooth_eps=eps)
        for b in range(3):
            np.testing.assert_allclose(NB.rnea_nb(nd, q[b], qd[b], qdd[b], fr, eps), tau[b], **tol)
            np.testing.assert_allclose(NB.forward_dynamics_nb(nd, q[b], qd[b], tau[b] + 1.0, fr, eps),
                                       qddf[b], **tol)
            np.testing.assert_allclose(fd(q[b], qd[b], tau[b] + 1.0), qddf[b], **tol)
            # Single-state fast path of the general functions.
            np.testing.assert_allclose(D.forward_dynamics(robot, q[b], qd[b], tau[b] + 1.0, inr, fr, eps,
                                                          backend="numba"), qddf[b], **tol)
            np.testing.assert_allclose(D.rnea(robot, q[b], qd[b], qdd[b], inr, friction=fr, smooth_eps=eps,
                                              backend="numba"), tau[b], **tol)
    M = D.mass_matrix(robot, q, inr, backend="numpy")
    g = D.gravity_torque(robot, q, inr, backend="numpy")
    kind, P2 = NB.pack_params(robot, inr)
    np.testing.assert_allclose(NB.batch_call("mass", kind, P2, 6, nd.mdh, (q,), parallel=True)[0], M, **tol)
    np.testing.assert_allclose(NB.batch_call("gravity", kind, P2, 6, nd.mdh, (q,), parallel=True)[0], g, **tol)
    np.testing.assert_allclose(D.mass_matrix(robot, q, inr, backend="numba"), M, **tol)
    np.testing.assert_allclose(D.gravity_torque(robot, q, inr, backend="numba"), g, **tol)
    for b in range(3):
        np.testing.assert_allclose(D.mass_matrix(robot, q[b], inr, backend="numba"), M[b], **tol)
        np.testing.assert_allclose(D.gravity_torque(robot, q[b], inr, backend="numba"), g[b], **tol)
        np.testing.assert_allclose(NB.mass_matrix_nb(nd, q[b]), M[b], **tol)
        np.testing.assert_allclose(NB.gravity_torque_nb(nd, q[b]), g[b], **tol)
    with pytest.raises(InputError):
        D.numba_dynamics(robot, D.inertials_of(robot).scaled(np.ones((2, 6))))
    with pytest.raises(InputError):
        NB.rnea_nb(nd, q[0, :3], qd[0], qdd[0])


def test_numba_closed_form():
    from armtrack.robot import _dynamics_numba as NB
    robot = _liu()
    inr = D.inertials_of(robot).with_payload(0.7).scaled(1.1)
    nd = D.numba_dynamics(robot, inr)
    rng = np.random.default_rng(20)
    q = rng.uniform(-np.pi, np.pi, (8, 2))
    qd, qdd = rng.normal(size=(2, 8, 2))
    tau = D.rnea(robot, q, qd, qdd, inr, backend="numpy")
    tol = dict(rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(NB.rnea_batch_nb(nd, q, qd, qdd), tau, **tol)
    np.testing.assert_allclose(D.rnea(robot, q, qd, qdd, inr, backend="numba"), tau, **tol)
    np.testing.assert_allclose(NB.forward_dynamics_batch_nb(nd, q, qd, tau), qdd, atol=1e-10)
    np.testing.assert_allclose(NB.rnea_batch_nb(nd, q, qd, qdd, parallel=True), tau, **tol)
    np.testing.assert_allclose(NB.forward_dynamics_batch_nb(nd, q, qd, tau, parallel=True), qdd, atol=1e-10)
    # Per-episode payloads through the batched kernels (one parameter row per state).
    inrB = D.inertials_of(robot).with_payload(np.linspace(0, 2, 8))
    np.testing.assert_allclose(D.rnea(robot, q, qd, qdd, inrB, backend="numba"),
                               D.rnea(robot, q, qd, qdd, inrB, backend="numpy"), **tol)
    fd = nd.fd_function()
    for b in range(3):
        np.testing.assert_allclose(NB.rnea_nb(nd, q[b], qd[b], qdd[b]), tau[b], **tol)
        np.testing.assert_allclose(fd(q[b], qd[b], tau[b]), qdd[b], atol=1e-10)
        np.testing.assert_allclose(D.forward_dynamics(robot, q[b], qd[b], tau[b], inr, backend="numba"),
                                   qdd[b], atol=1e-10)
        np.testing.assert_allclose(D.rnea(robot, q[b], qd[b], qdd[b], inr, backend="numba"), tau[b], **tol)
        np.testing.assert_allclose(NB.mass_matrix_nb(nd, q[b]), D.mass_matrix(robot, q[b], inr), **tol)
        np.testing.assert_allclose(NB.gravity_torque_nb(nd, q[b]), D.gravity_torque(robot, q[b], inr), **tol)
