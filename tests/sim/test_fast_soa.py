"""The struct-of-arrays fused kernel (large B) against the NumPy path and the per-episode kernel."""

import numpy as np
import pytest

from armtrack.control.basic import PD, ComputedTorque, ComputedTorqueParams, PDParams
from armtrack.errors import DivergenceError
from armtrack.robot import dynamics as D
from armtrack.sim import RigidBodyPlant, constant_reference, simulate
from armtrack.sim import _numba, _numba_soa
from armtrack.sim.simulator import FAST_AUTO_MAX_B

from conftest import sine_ref

Q0P = np.array([0.1, 0.4, -0.6, 0.2, 0.5, -0.3])
W = np.array([1.0, 0.8, 1.2, 1.5, 1.1, 0.9])
FIELDS = ("q", "qd", "qdd", "tau")


@pytest.fixture
def layout(monkeypatch):
    """Force the kernel: layout("soa") or layout("episode")."""
    def force(name):
        monkeypatch.setattr(_numba, "SOA_MIN_B", 1 if name == "soa" else 10 ** 9)
    return force


def _batch(rng, B, n, q0):
    return q0 + 0.05 * rng.standard_normal((B, n)), rng.uniform(60.0, 120.0, (B, n))


def test_sincos_matches_libm():
    x = np.concatenate([np.linspace(-60.0, 60.0, 200001), np.arange(-40, 41) * (np.pi / 4),
                        [0.0, -0.0, 1e-300, 5e-9, 3e4, -9.9e4, 2e5, -1e7]])
    s, c = np.empty_like(x), np.empty_like(x)
    _numba_soa.sincos_soa(x, s, c)
    assert np.abs(s - np.sin(x)).max() < 3e-16 * max(1.0, 1.0)
    assert np.abs(c - np.cos(x)).max() < 3e-16


@pytest.mark.parametrize("fam,params", [
    (ComputedTorque, dict(Kd=20.0, friction_comp=True)),
    (PD, dict(Kd=10.0, gravity_comp=True)),
    (PD, dict(Kd=10.0, gravity_comp=False))])
def test_soa_equals_numpy_path(puma, layout, fam, params):
    """B = 70: two blocks, the second padded; per-episode gains and initial states."""
    rng = np.random.default_rng(1)
    q0, Kp = _batch(rng, 70, 6, Q0P)
    P = (ComputedTorqueParams if fam is ComputedTorque else PDParams)(Kp=Kp, **params)
    kw = dict(q0=q0, duration=0.05, log_every=3, log_tool=False)
    ref = sine_ref(Q0P, 0.3, W)
    a = simulate(puma, fam, P, ref, fast=False, **kw)
    layout("soa")
    b = simulate(puma, fam, P, ref, fast=True, **kw)
    assert b.meta["fast"] and not a.meta["fast"]
    for k in FIELDS:
        np.testing.assert_allclose(getattr(b, k), getattr(a, k), rtol=0, atol=1e-10)


def test_soa_equals_episode_kernel_long_run(puma, layout):
    rng = np.random.default_rng(2)
    q0, Kp = _batch(rng, 40, 6, Q0P)
    P = ComputedTorqueParams(Kp=Kp, Kd=20.0, friction_comp=True)
    kw = dict(q0=q0, qd0=0.1 * rng.standard_normal((40, 6)), duration=1.0, log_every=7, log_tool=False)
    ref = sine_ref(Q0P, 0.5, W)
    layout("episode")
    a = simulate(puma, ComputedTorque, P, ref, fast=True, **kw)
    layout("soa")
    b = simulate(puma, ComputedTorque, P, ref, fast=True, **kw)
    for k in FIELDS:
        np.testing.assert_allclose(getattr(b, k), getattr(a, k), rtol=0, atol=1e-10)


def test_soa_model_mismatch_and_saturation(puma, layout):
    """Controller inertials differ from the plant's (no sharing of M); torques saturate."""
    rng = np.random.default_rng(3)
    q0, Kp = _batch(rng, 20, 6, Q0P)
    P = ComputedTorqueParams(Kp=50 * Kp, Kd=60.0, friction_comp=True)
    tlim = np.array([40.0, 60.0, 30.0, 5.0, 5.0, 5.0])
    kw = dict(q0=q0 + 0.3, duration=0.05, log_tool=False, plant=RigidBodyPlant(puma, tlim=tlim),
              controller_inertials=D.inertials_of(puma).scaled(1.2))
    ref = sine_ref(Q0P, 0.3, W)
    a = simulate(puma, ComputedTorque, P, ref, fast=False, **kw)
    layout("soa")
    b = simulate(puma, ComputedTorque, P, ref, fast=True, **kw)
    assert np.any(np.abs(b.tau) == tlim)            # saturation really happened
    for k in FIELDS:
        np.testing.assert_allclose(getattr(b, k), getattr(a, k), rtol=0, atol=1e-10)


@pytest.mark.parametrize("kernel", ["episode", "soa"])
@pytest.mark.parametrize("fam,params", [
    (ComputedTorque, dict(Kd=20.0, friction_comp=True)),
    (ComputedTorque, dict(Kd=20.0, friction_comp=False)),
    (PD, dict(Kd=10.0, gravity_comp=True))])
def test_batched_plant_and_controller_inertials_equal_numpy_path(puma, layout, kernel, fam, params):
    """Per-episode payloads in the plant, a per-episode controller model (pack_params, one row per
    episode for each) and plant friction: both fused kernels equal the NumPy path."""
    rng = np.random.default_rng(5)
    B = 20
    q0, Kp = _batch(rng, B, 6, Q0P)
    p_in = D.inertials_of(puma).with_payload(rng.uniform(0.0, 3.0, B), com=(0.0, 0.0, 0.05))
    c_in = D.inertials_of(puma).scaled(rng.uniform(0.8, 1.2, (B, 6)))
    P = (ComputedTorqueParams if fam is ComputedTorque else PDParams)(Kp=Kp, **params)
    kw = dict(q0=q0, duration=0.05, log_every=4, log_tool=False, plant=RigidBodyPlant(puma, inertials=p_in),
              controller_inertials=c_in)
    ref = sine_ref(Q0P, 0.3, W)
    a = simulate(puma, fam, P, ref, fast=False, **kw)
    layout(kernel)
    b = simulate(puma, fam, P, ref, fast=True, **kw)
    assert b.meta["fast"] and not a.meta["fast"]
    for k in FIELDS:
        np.testing.assert_allclose(getattr(b, k), getattr(a, k), rtol=0, atol=1e-10)


@pytest.mark.parametrize("kernel", ["episode", "soa"])
@pytest.mark.parametrize("fam,params", [(ComputedTorque, dict(Kd=20.0, friction_comp=True)),
                                        (PD, dict(Kd=10.0, gravity_comp=True))])
def test_payload_steps_equal_numpy_path(puma, layout, kernel, fam, params):
    """Payload steps (per-episode mass, one replacing the other, one mid-chunk): the fused loop
    swaps the plant's rows at the step, both kernels equal the NumPy path; the log gets the payload."""
    from armtrack.sim import PayloadStep
    rng = np.random.default_rng(6)
    B = 20
    q0, Kp = _batch(rng, B, 6, Q0P)
    P = (ComputedTorqueParams if fam is ComputedTorque else PDParams)(Kp=Kp, **params)
    ev = [PayloadStep(0.0123, rng.uniform(0.0, 3.0, B), com=(0.0, 0.0, 0.05)), PayloadStep(0.04, 1.0)]
    kw = dict(q0=q0, duration=0.06, log_every=4, log_tool=False, disturbances=ev)
    ref = sine_ref(Q0P, 0.3, W)
    a = simulate(puma, fam, P, ref, fast=False, **kw)
    layout(kernel)
    b = simulate(puma, fam, P, ref, fast=True, **kw)
    assert b.meta["fast"] and not a.meta["fast"]
    for k in FIELDS:
        np.testing.assert_allclose(getattr(b, k), getattr(a, k), rtol=0, atol=1e-10)
    np.testing.assert_array_equal(b.extra["payload"], a.extra["payload"])
    c = simulate(puma, fam, P, ref, fast=True, **{**kw, "disturbances": ()})
    assert np.abs(c.qdd[4] - b.qdd[4]).max() > 1e-3                   # from step 13 on: the payload acts
    np.testing.assert_array_equal(c.q[:4], b.q[:4])


def test_from_packed_matches_the_shared_packing(puma):
    """The SoA kernel's inputs are read from the shared flat packing of robot._dynamics_numba."""
    from armtrack.robot import _dynamics_numba as NB
    inr = D.inertials_of(puma).with_payload(np.array([0.0, 2.0]), com=(0.0, 0.01, 0.05))
    _, P2 = NB.pack_params(puma, inr, (2,), 2)
    geo, base, grav, (m, com, Ic, mot, vis, cou) = _numba_soa.from_packed(P2, puma.n)
    np.testing.assert_array_equal(base, puma.base)
    np.testing.assert_array_equal(grav, puma.gravity)
    np.testing.assert_array_equal(geo[:, 1], np.cos([ln.alpha for ln in puma.links]))
    np.testing.assert_array_equal(m, inr.mass)
    np.testing.assert_allclose(com, inr.com, rtol=0, atol=1e-15)
    cc = np.sum(com * com, -1)[..., None, None]
    Io = Ic + m[..., None, None] * (cc * np.eye(3) - com[..., :, None] * com[..., None, :])
    np.testing.assert_allclose(Io, inr.I_o, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(mot, np.broadcast_to(inr.motor, (2, 6)))
    np.testing.assert_array_equal(vis, np.broadcast_to(inr.viscous, (2, 6)))
    np.testing.assert_array_equal(cou, np.broadcast_to(inr.coulomb, (2, 6)))


@pytest.mark.parametrize("conv,pp", [("dh", 0.4), ("mdh", 0.4), ("mdh", 0.0)])
def test_soa_random_chains_prismatic(layout, conv, pp):
    from armtrack.robot.random_chain import random_robot
    rng = np.random.default_rng(11)
    r = random_robot(rng, 5, convention=conv, prismatic_prob=pp)
    q0, Kp = _batch(rng, 9, r.n, np.zeros(r.n))
    P = ComputedTorqueParams(Kp=Kp, Kd=15.0, friction_comp=True)
    ref = sine_ref(np.zeros(r.n), 0.1, np.linspace(0.5, 1.5, r.n))
    kw = dict(q0=q0, duration=0.03, log_tool=False)
    a = simulate(r, ComputedTorque, P, ref, fast=False, **kw)
    layout("soa")
    b = simulate(r, ComputedTorque, P, ref, fast=True, **kw)
    for k in FIELDS:
        np.testing.assert_allclose(getattr(b, k), getattr(a, k), rtol=0, atol=1e-10)


def test_soa_divergence_reports_like_episode_kernel(puma, layout):
    q0 = np.tile(Q0P, (67, 1))
    q0[65] += 1.0                     # in the second block
    Kp = np.full((67, 6), 100.0)
    Kp[65] = 1e8
    P = PDParams(Kp=Kp, Kd=0.0, gravity_comp=False)
    out = {}
    for name in ("episode", "soa"):
        layout(name)
        with pytest.raises(DivergenceError) as ei:
            simulate(puma, PD, P, constant_reference(Q0P), 1.0, q0=q0, fast=True, log_tool=False)
        out[name] = ei.value
    a, b = out["episode"], out["soa"]
    assert b.state["episode"] == a.state["episode"] == 65
    assert b.t == a.t and 0 < b.t < 1.0
    np.testing.assert_allclose(b.state["q"], a.state["q"], rtol=1e-12)


def test_auto_routes_large_batches_to_the_soa_kernel(puma, monkeypatch):
    assert FAST_AUTO_MAX_B is None or FAST_AUTO_MAX_B >= 100
    B = max(_numba.SOA_MIN_B, 100)
    called = []
    real = _numba_soa.run_blocks
    monkeypatch.setattr(_numba_soa, "run_blocks", lambda *a, **k: (called.append(1), real(*a, **k))[1])
    log = simulate(puma, ComputedTorque, ComputedTorqueParams(Kp=100.0, Kd=20.0),
                   sine_ref(Q0P, 0.2, W), 0.01, q0=np.tile(Q0P, (B, 1)), log_tool=False)
    assert log.meta["fast"] and called


def test_soa_threads_split_blocks_bit_for_bit(puma, layout):
    """Blocks split over threads give exactly the single-thread result (disjoint episodes)."""
    import numba
    rng = np.random.default_rng(4)
    q0, Kp = _batch(rng, 3 * _numba_soa.LANES + 5, 6, Q0P)
    P = ComputedTorqueParams(Kp=Kp, Kd=20.0, friction_comp=True)
    kw = dict(q0=q0, duration=0.02, log_tool=False)
    layout("soa")
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        a = simulate(puma, ComputedTorque, P, sine_ref(Q0P, 0.3, W), fast=True, **kw)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        b = simulate(puma, ComputedTorque, P, sine_ref(Q0P, 0.3, W), fast=True, **kw)
    finally:
        numba.set_num_threads(old)
    for k in FIELDS:
        np.testing.assert_array_equal(getattr(b, k), getattr(a, k))


def test_soa_layout_fields_are_disjoint():
    for n in (1, 2, 6, 7):
        Y = _numba_soa.layout(n)
        offs = sorted((getattr(Y, f), k if k > 0 else n) for f, k in _numba_soa._FIELDS)
        for (o1, k1), (o2, _) in zip(offs, offs[1:]):
            assert o1 + k1 * Y.L == o2          # back to back, no overlap, no gap
        assert offs[-1][0] + offs[-1][1] * Y.L == Y.SL and Y.NR == n + 2


def test_soa_pool_survives_fork(puma, layout):
    """simulate in a forked child after the parent used the thread pool (no hang)."""
    import multiprocessing as mp
    import numba
    if numba.get_num_threads() < 2 or "fork" not in mp.get_all_start_methods():
        pytest.skip("needs 2 threads and fork")
    layout("soa")
    q0 = np.tile(Q0P, (2 * _numba_soa.LANES, 1))
    args = (puma, ComputedTorque, ComputedTorqueParams(Kp=100.0, Kd=20.0), sine_ref(Q0P, 0.2, W), 0.005)
    a = simulate(*args, q0=q0, log_tool=False)             # creates the pool here
    ctx = mp.get_context("fork")
    with ctx.Pool(1) as p:
        q_child = p.apply_async(_child_sim, (q0,)).get(timeout=120)
    np.testing.assert_array_equal(q_child, a.q)


def _child_sim(q0):
    from armtrack.robot.io import load_zoo
    from armtrack.sim import _numba
    _numba.SOA_MIN_B = 1
    puma = load_zoo("puma560")
    log = simulate(puma, ComputedTorque, ComputedTorqueParams(Kp=100.0, Kd=20.0), sine_ref(Q0P, 0.2, W),
                   0.005, q0=q0, log_tool=False)
    return log.q
