"""Dynamic identification: base parameters (counts, textbook groupings, exact
reconstruction), exciting trajectories (better conditioned, within limits),
derivative filters, and least-squares estimation in a simulated experiment
with noisy torques and noisy positions."""

import numpy as np
import pytest
import scipy.stats

from armtrack.errors import InputError
from armtrack.robot import dynamics as D
from armtrack.robot import identification as ID
from armtrack.robot import regressor as RG
from armtrack.robot.io import load_zoo
from armtrack.robot.model import Link, Robot
from armtrack.robot.random_chain import random_inertia, random_robot

#: Base-parameter counts (all 13 n columns, friction on; without friction; rigid-body
#: columns only).  planar 2R, gravity in the plane: zz1R, mx1R, my1, zz2R, mx2R, my2 (6)
#: + ia2 + 4 friction = 11 (ia1 adds to zz1R).  The 6R arms: 36 rigid-body base parameters
#: (the PUMA 560 literature value), ia1 grouped with link 1's moment about the vertical
#: axis and ia2 with link 2's moment about joint 2's axis (joint 2 is perpendicular to the
#: fixed joint 1, so that moment's regressor column is qdd2 on joint 2 only), ia3..ia6
#: identifiable: 36 + 4 = 40, + 12 friction = 52.
COUNTS = {"planar2": (11, 7, 6), "elbow3": (22, 16, 15), "puma560": (52, 40, 36),
          "ur5": (52, 40, 36), "aubo_i5": (52, 40, 36)}


def _generic(robot, rng):
    """The same geometry with generic inertial parameters, rotor inertias and friction
    (so that no base parameter is zero by symmetry)."""
    links = []
    for ln in robot.links:
        m = float(rng.uniform(0.5, 4.0))
        links.append(ln.replace(mass=m, com=rng.uniform(-0.15, 0.15, 3), inertia=random_inertia(rng, m),
                                motor_inertia=float(rng.uniform(0.01, 0.1)),
                                viscous=float(rng.uniform(0.2, 2.0)), coulomb=float(rng.uniform(0.2, 2.0))))
    return robot.replace(links=tuple(links))


# --- base parameters -----------------------------------------------------------
@pytest.mark.parametrize("name", list(COUNTS))
def test_base_parameter_counts_zoo(name):
    robot = load_zoo(name)
    full, nofric, rigid = COUNTS[name]
    bp = ID.base_parameters(robot, np.random.default_rng(0))
    b0 = ID.base_parameters(robot, np.random.default_rng(1), friction=False)
    q, qd, qdd = robot.random_q(np.random.default_rng(2), 300), *np.random.default_rng(3).normal(
        size=(2, 300, robot.n))
    W = RG.regressor(robot, q, qd, qdd).reshape(-1, 13 * robot.n)
    br = ID.base_parameters_from(W[:, RG.inertial_columns(robot.n)])
    print(f"\n{name}: {bp.n_base} base parameters ({b0.n_base} without friction, "
          f"{br.n_base} rigid-body only) of {13 * robot.n}")
    assert (bp.n_base, b0.n_base, br.n_base) == (full, nofric, rigid)
    # The rank decision sits in a wide gap of the column-scaled QR diagonal.
    assert bp.r_diag[bp.n_base - 1] > 1e-3 and bp.r_diag[bp.n_base] < 1e-12
    # Friction columns are each independent.
    assert set(range(11, 13 * robot.n, 13)) | set(range(12, 13 * robot.n, 13)) <= set(bp.indep)


def test_planar2_textbook_groupings():
    """Planar 2R (DH, frames at the distal joints, gravity in the plane), l1 = 0.8, l2 = 0.6:
    mx1 + l1 (m1 + m2), my1, zz1 + ia1 - l1^2 (m1 + m2), mx2 + l2 m2, my2, zz2 - l2^2 m2, ia2."""
    l1, l2 = 0.8, 0.6
    robot = Robot("p2", (Link(a=l1), Link(a=l2)), gravity=[0.0, -9.81, 0.0])
    bp = ID.base_parameters(robot, np.random.default_rng(0))
    names = RG.parameter_names(2)
    ix = {nm: k for k, nm in enumerate(names)}
    want = {"mx1": {"m1": l1, "m2": l1}, "my1": {}, "zz1": {"ia1": 1.0, "m1": -l1**2, "m2": -l1**2},
            "mx2": {"m2": l2}, "my2": {}, "zz2": {"m2": -l2**2}, "ia2": {},
            "fv1": {}, "fc1": {}, "fv2": {}, "fc2": {}}
    assert sorted(names[i] for i in bp.indep) == sorted(want)
    for r, i in enumerate(bp.indep):
        row = np.zeros(26)
        row[i] = 1.0
        for nm, v in want[names[i]].items():
            row[ix[nm]] = v
        np.testing.assert_allclose(bp.K[r], row, atol=1e-10, err_msg=bp.names[r])


@pytest.mark.parametrize("case", ["ur5", "puma560", "dh", "mdh-prismatic"])
def test_base_regressor_reproduces_the_full_one(case):
    """Y @ pi == Y_base @ (K @ pi) for arbitrary pi, on states not used to find the base."""
    rng = np.random.default_rng(11)
    if case in ("ur5", "puma560"):
        robot = load_zoo(case)
    else:
        conv, *pr = case.split("-")
        robot = random_robot(rng, n=5, convention=conv, prismatic_prob=0.6 if pr else 0.0)
    bp = ID.base_parameters(robot, np.random.default_rng(0))
    q = robot.random_q(rng, 50)
    qd, qdd = rng.normal(scale=2.0, size=(2, 50, robot.n))
    Y = RG.regressor(robot, q, qd, qdd)
    Yb = ID.base_regressor(robot, bp, q, qd, qdd)
    assert Yb.shape == (50, robot.n, bp.n_base)
    np.testing.assert_array_equal(Yb, bp.reduce(Y))
    P = rng.normal(size=(20, 13 * robot.n)) * np.abs(RG.pi_of(robot)).max()
    ref = np.einsum("tjp,kp->ktj", Y, P)
    got = np.einsum("tjb,kb->ktj", Yb, bp.project(P))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
    K = bp.K
    np.testing.assert_array_equal(K[:, bp.indep], np.eye(bp.n_base))
    np.testing.assert_array_equal(K[:, bp.dep], bp.beta)


# --- exciting trajectories -------------------------------------------------------
def test_fourier_trajectory_derivatives_and_period():
    rng = np.random.default_rng(5)
    q0, a, b = rng.normal(size=3), rng.normal(size=(3, 4)), rng.normal(size=(3, 4))
    wf = 2 * np.pi / 7.0
    t = np.linspace(0, 7.0, 101)
    q, qd, qdd = ID.fourier_trajectory(t, q0, a, b, wf)
    h = 1e-5
    qp, qdp, _ = ID.fourier_trajectory(t + h, q0, a, b, wf)
    qm, qdm, _ = ID.fourier_trajectory(t - h, q0, a, b, wf)
    np.testing.assert_allclose((qp - qm) / (2 * h), qd, atol=1e-8)
    np.testing.assert_allclose((qdp - qdm) / (2 * h), qdd, atol=1e-7)
    np.testing.assert_allclose(q[0], q[-1], atol=1e-12)
    assert ID.fourier_trajectory(np.zeros((2, 5)), q0, a, b, wf)[0].shape == (2, 5, 3)


def test_exciting_trajectory_improves_conditioning_within_limits():
    robot = load_zoo("elbow3")
    bp = ID.base_parameters(robot, np.random.default_rng(0))
    amax = np.array([6.0, 5.0, 8.0])
    ex = ID.exciting_trajectory(robot, bp, np.random.default_rng(1), n_harmonics=4, period=8.0,
                                alim=amax, maxiter=60)
    assert ex.cond < 0.5 * ex.cond_initial, (ex.cond, ex.cond_initial)
    t = np.linspace(0.0, ex.period, 20001)            # 25x denser than the constraint grid
    q, qd, qdd = ex.sample(t)
    assert np.all(robot.within_limits(q))
    assert np.all(np.abs(qd) <= robot.vlim) and np.all(np.abs(qdd) <= amax)
    # The reported condition number is that of the base regressor on the optimisation grid.
    W = ID.base_regressor(robot, bp, *ex.sample(ex.t_grid)).reshape(-1, bp.n_base)
    assert np.linalg.cond(W) == pytest.approx(ex.cond, rel=1e-8)
    with pytest.raises(InputError, match="alim"):
        ID.exciting_trajectory(robot, bp, np.random.default_rng(1))      # the zoo arm has no alim
    with pytest.raises(InputError, match="qlim"):
        ID.exciting_trajectory(robot, bp, np.random.default_rng(1), alim=5.0, qlim=np.zeros((2, 3)))


# --- derivative filters ------------------------------------------------------------
def test_joint_derivatives():
    rng = np.random.default_rng(6)
    q0, a, b = rng.normal(size=2), 0.5 * rng.normal(size=(2, 3)), 0.5 * rng.normal(size=(2, 3))
    wf, dt = 2 * np.pi / 5.0, 0.002
    t = np.arange(5000) * dt                           # two whole periods
    q, qd, qdd = ID.fourier_trajectory(t, q0, a, b, wf)
    f = ID.joint_derivatives(q, dt, method="fourier", cutoff=5.0)
    for got, ref in zip(f, (q, qd, qdd)):
        np.testing.assert_allclose(got, ref, atol=1e-9)
    # Away from the ends (3 / cutoff s for the Butterworth filter, half a window for
    # Savitzky-Golay), both are accurate to the bias of a 5 Hz low-pass on a 0.6 Hz signal.
    for method, kw, sl in (("butter", {"cutoff": 5.0}, slice(300, -300)),
                           ("savgol", {"window": 51}, slice(25, -25))):
        qf, qdf, qddf = ID.joint_derivatives(q, dt, method=method, **kw)
        np.testing.assert_allclose(qdf[sl], qd[sl], atol=1e-4 * np.abs(qd).max())
        np.testing.assert_allclose(qddf[sl], qdd[sl], atol=1e-3 * np.abs(qdd).max())
    with pytest.raises(InputError, match="cutoff"):
        ID.joint_derivatives(q, dt, method="butter", cutoff=300.0)
    with pytest.raises(InputError, match="method"):
        ID.joint_derivatives(q, dt, method="spline", cutoff=5.0)
    with pytest.raises(InputError, match="window"):
        ID.joint_derivatives(q, dt, method="savgol", window=50)


# --- estimation in a simulated experiment -----------------------------------------------
@pytest.fixture(scope="module")
def experiment():
    """True robot: elbow3 geometry with generic parameters; two different exciting trajectories."""
    rng = np.random.default_rng(21)
    robot = _generic(load_zoo("elbow3"), rng)
    bp = ID.base_parameters(robot, np.random.default_rng(0))
    kw = dict(n_harmonics=4, period=8.0, alim=8.0, maxiter=40)
    ex1 = ID.exciting_trajectory(robot, bp, np.random.default_rng(1), **kw)
    ex2 = ID.exciting_trajectory(robot, bp, np.random.default_rng(2), **kw)
    return robot, bp, ex1, ex2


DT = 0.002
SIGMA_TAU = np.array([0.5, 0.3, 0.1])                 # N m, per joint
SIGMA_Q = 2e-5                                         # rad (encoder noise)
TRIM = 300                                             # samples dropped at each end: 3 / cutoff s


def _measure(robot, ex, seed, sigma_q, sigma_tau, periods=2):
    t = np.arange(int(round(periods * ex.period / DT))) * DT
    q, qd, qdd = ex.sample(t)
    tau = D.rnea(robot, q, qd, qdd, friction=True)     # the trajectory is prescribed
    g = np.random.default_rng(seed)
    return (q, qd, qdd, tau, q + sigma_q * g.standard_normal(q.shape),
            tau + sigma_tau * g.standard_normal(tau.shape))


def test_noise_free_recovery(experiment):
    robot, bp, ex1, _ = experiment
    pi_b = bp.project(RG.pi_of(robot))
    assert np.all(np.abs(pi_b) > 1e-6 * np.abs(pi_b).max())   # generic: no zero base parameter
    q, qd, qdd, tau, _, _ = _measure(robot, ex1, 0, 0.0, 0.0)
    exact = ID.estimate(ID.base_regressor(robot, bp, q, qd, qdd), tau)
    np.testing.assert_allclose(exact.pi_base, pi_b, rtol=1e-8)
    # Through the measurement pipeline: whole periods, frequency-domain derivatives.
    est = ID.identify(robot, bp, q, tau, DT, method="fourier", cutoff=5.0, weighting="ols")
    np.testing.assert_allclose(est.pi_base, pi_b, rtol=1e-8)
    # Butterworth + central differences, no noise: a small bias, ~2e-4 of the largest base
    # parameter, mostly from sign(qd) taken on the wrong side of a velocity zero crossing at
    # one sample (interior qdd errors are ~2e-6 relative; the filter's start-up transient is
    # trimmed).
    est = ID.identify(robot, bp, q, tau, DT, method="butter", cutoff=5.0, trim=TRIM, weighting="ols")
    np.testing.assert_allclose(est.pi_base, pi_b, rtol=0, atol=1e-3 * np.abs(pi_b).max())


@pytest.mark.parametrize("weighting", ["ols", "joint"])
def test_noisy_estimate_within_reported_uncertainty(experiment, weighting):
    robot, bp, ex1, ex2 = experiment
    pi_b = bp.project(RG.pi_of(robot))
    _, _, _, _, qm, taum = _measure(robot, ex1, 1, SIGMA_Q, SIGMA_TAU)
    est = ID.identify(robot, bp, qm, taum, DT, method="butter", cutoff=5.0, trim=TRIM, weighting=weighting)
    e = est.pi_base - pi_b
    z = e / est.std
    chi2 = float(e @ np.linalg.solve(est.cov, e))
    p_value = scipy.stats.chi2.sf(chi2, bp.n_base)
    print(f"\n{weighting}: cond {est.cond:.1f}, sigma^2 {est.sigma2:.3g}, max |z| {np.abs(z).max():.2f}, "
          f"chi2 {chi2:.1f} for {bp.n_base} parameters (p = {p_value:.2f}), "
          f"joint sigma {np.round(est.joint_sigma, 3)}")
    assert np.mean(np.abs(z) < 4) >= 0.95
    np.testing.assert_allclose(est.joint_sigma, SIGMA_TAU, rtol=0.1)
    if weighting == "joint":
        # The weighted fit's noise model is right (per-joint variances), so the whole error
        # vector is chi-square with b degrees of freedom.  (Over 30 noise seeds: mean chi2 / b
        # 1.01, smallest p 0.02.  The ordinary fit pools unequal joint noises into one sigma^2,
        # its covariance is mis-specified: mean 1.10, smallest p 0.003; only the per-parameter
        # test applies to it.)
        assert p_value > 1e-3
        np.testing.assert_allclose(est.weights, 1 / est.joint_sigma**2, rtol=0.02)
        assert est.sigma2 == pytest.approx(1.0, rel=0.05)
    # Held-out: a different exciting trajectory, new noise, the same filtering.
    q2, _, _, tau2, qm2, taum2 = _measure(robot, ex2, 2, SIGMA_Q, SIGMA_TAU)
    qf, qdf, qddf = ID.joint_derivatives(qm2, DT, method="butter", cutoff=5.0)
    sl = slice(TRIM, -TRIM)
    pred = ID.predict_torque(robot, bp, est.pi_base, qf[sl], qdf[sl], qddf[sl])
    rmse = np.sqrt(np.mean((pred - taum2[sl]) ** 2, axis=0))
    print(f"held-out RMSE / noise: {np.round(rmse / SIGMA_TAU, 3)}")
    assert np.all(rmse / SIGMA_TAU < 1.2) and np.all(rmse / SIGMA_TAU > 0.9)


def test_estimate_errors():
    Wb = np.random.default_rng(0).normal(size=(10, 2, 3))
    with pytest.raises(InputError, match="tau"):
        ID.estimate(Wb, np.zeros((10, 3)))
    with pytest.raises(InputError, match="weighting"):
        ID.estimate(Wb, np.zeros((10, 2)), weighting="huber")
    with pytest.raises(InputError, match="weights"):
        ID.estimate(Wb, np.zeros((10, 2)), weights=[1.0, -1.0])
    from armtrack.errors import NumericalError
    with pytest.raises(NumericalError, match="rank deficient"):
        ID.estimate(np.concatenate([Wb[..., :2], Wb[..., :1]], axis=-1), np.zeros((10, 2)))


def test_pseudo_inertia_is_positive_definite_exactly_for_physical_links():
    # A solid box (a, b, c) of mass m about its centre, shifted: J > 0.  A "rod" violating the
    # triangle inequality (Ixx > Iyy + Izz) has an indefinite J even with positive eigenvalues of I.
    m, a, b, c = 2.0, 0.3, 0.2, 0.1
    Ic = m / 12 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    com = np.array([0.1, -0.2, 0.05])
    Io = Ic + m * (com @ com * np.eye(3) - np.outer(com, com))
    phi = np.r_[m, m * com, Io[0, 0], Io[0, 1], Io[0, 2], Io[1, 1], Io[1, 2], Io[2, 2]]
    J = ID.pseudo_inertia(phi)
    # Sigma = int x x^T dm about the origin: for the box, m/12 diag(a^2, b^2, c^2) + m com com^T.
    np.testing.assert_allclose(J[:3, :3], m / 12 * np.diag([a * a, b * b, c * c]) + m * np.outer(com, com),
                               rtol=1e-12, atol=1e-15)
    assert np.linalg.eigvalsh(J)[0] > 0
    bad = phi.copy()
    bad[4:10] = [1.0, 0, 0, 0.3, 0, 0.3]              # Ixx = 1 > Iyy + Izz = 0.6, at com = 0
    bad[1:4] = 0.0
    assert np.all(np.linalg.eigvalsh(bad[[4, 7, 9]] * np.eye(3)) > 0)
    assert np.linalg.eigvalsh(ID.pseudo_inertia(bad))[0] < 0


def test_physical_fit_is_consistent_and_fits_the_data_as_well(experiment):
    robot, bp, ex1, ex2 = experiment
    _, _, _, _, qm, taum = _measure(robot, ex1, 1, SIGMA_Q, SIGMA_TAU)
    est = ID.identify(robot, bp, qm, taum, DT, method="butter", cutoff=5.0, trim=TRIM, weighting="joint")
    # Prior: a CAD model 30 % off in every mass (the truth is not known to the fit).
    prior = RG.pi_of(robot).reshape(3, 13).copy()
    prior[:, :10] *= 1.3
    fit = ID.physical_fit(bp, est, prior.reshape(-1))
    assert fit.success and np.all(fit.min_eig > 0)
    n = robot.n
    P = fit.pi.reshape(n, 13)
    assert np.all(P[:, 0] > 0) and np.all(P[:, 10:] >= 0)
    # The truth is physical, so the constraint costs nothing the noise does not: the
    # consistent parameters stay within the estimate's own uncertainty ...
    assert fit.mahalanobis < 3 * np.sqrt(bp.n_base)
    # ... and predict held-out torques as well as the unconstrained estimate.
    q2, _, _, tau2, qm2, taum2 = _measure(robot, ex2, 2, SIGMA_Q, SIGMA_TAU)
    qf, qdf, qddf = ID.joint_derivatives(qm2, DT, method="butter", cutoff=5.0)
    sl = slice(TRIM, -TRIM)
    rm = lambda pb: np.sqrt(np.mean((ID.predict_torque(robot, bp, pb, qf[sl], qdf[sl], qddf[sl]) - taum2[sl]) ** 2, 0))
    np.testing.assert_allclose(rm(bp.project(fit.pi)), rm(est.pi_base), rtol=0.02)
