"""The fused Numba SIR kernel agrees with the NumPy reference path."""

from dataclasses import replace

import numba
import numpy as np
import pytest
from _est_problem import cv_problem, simulate
from scipy import stats

import armtrack.estimation._numba as K
from armtrack.errors import InputError
from armtrack.estimation import (
    BootstrapPF,
    LinearMotion,
    LogLikelihoodMeasurement,
    PFParams,
    constant_velocity,
    position_measurement,
    run_filter,
)
from armtrack.estimation.particle import counter_normals, noise_factor
from armtrack.sensing import Imperfections, StereoPixelLikelihood, measure, stereo_rig
from armtrack.trajectory import CosineTarget


@pytest.mark.parametrize("noise", ["generator", "counter"])
def test_numba_equals_numpy_reference(noise):
    motion, meas, m0, P0 = cv_problem()
    xs, zs = simulate(motion, meas, m0, P0, 40, 3, np.random.default_rng(1))
    zs = zs.copy()
    zs[10:15, 0] = np.nan  # missing frames in one episode
    zs[20, 2] += 1000.0  # a degenerate update in another
    Rs = np.stack([meas.R * (1.0 + (k % 3)) for k in range(len(zs))])
    p = PFParams(motion, meas, n_particles=3000, ess_threshold=0.6, noise=noise)
    r_np, r_nb = np.random.default_rng(3), np.random.default_rng(3)
    a = run_filter(BootstrapPF, p, r_np, m0, P0, zs, Rs)
    b = run_filter(BootstrapPF, replace(p, backend="numba"), r_nb, m0, P0, zs, Rs)
    np.testing.assert_allclose(b[0], a[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b[1], a[1], rtol=1e-9, atol=1e-16)
    np.testing.assert_allclose(b[2].particles, a[2].particles, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b[2].logw, a[2].logw, atol=1e-9)
    for f in ("n_resampled", "n_degenerate", "degenerate"):
        np.testing.assert_array_equal(getattr(b[2], f), getattr(a[2], f))
    assert a[2].n_degenerate.tolist() == [0, 0, 1]
    # Both consumed the generator identically.
    assert r_np.random() == r_nb.random()


def test_numba_backend_restrictions():
    motion, meas, m0, P0 = cv_problem()
    p = PFParams(motion, meas, n_particles=10, backend="numba")
    st = BootstrapPF.init(p, np.random.default_rng(0), m0, P0)
    with pytest.raises(InputError, match="systematic"):
        BootstrapPF.step(replace(p, resampler="residual"), st, np.zeros(3), np.random.default_rng(0))
    with pytest.raises(InputError, match="per-episode generators"):
        BootstrapPF.step(p, st, np.zeros(3), [np.random.default_rng(0), np.random.default_rng(1)])
    ll = LogLikelihoodMeasurement(lambda x, z, R: np.zeros(x.shape[:2]), 3)
    with pytest.raises(InputError, match="GaussianMeasurement"):
        BootstrapPF.step(replace(p, measurement=ll), st, np.zeros(3), np.random.default_rng(0))
    with pytest.raises(InputError, match="noise"):
        PFParams(motion, meas, noise="philox")


def _run(p, seed, m0, P0, zs, R=None):
    return run_filter(BootstrapPF, p, np.random.default_rng(seed), m0, P0, zs, R)


def test_counter_stream_is_thread_count_independent():
    """Fixed chunks: 1 thread and 2 threads, serial and parallel drivers, bit-identical."""
    motion, meas, m0, P0 = cv_problem()
    _, zs = simulate(motion, meas, m0, P0, 12, 2, np.random.default_rng(4))
    N = 3 * K.CHUNK + 123  # several chunks, a ragged last one
    p = PFParams(motion, meas, n_particles=N, backend="numba", noise="counter")
    runs = []
    old = numba.get_num_threads(), K.PARALLEL_MIN, K.PARALLEL_MIN_THREADS
    try:
        K.PARALLEL_MIN_THREADS = 1
        for threads, pmin in ((1, 10**12), (numba.config.NUMBA_NUM_THREADS, 1), (1, 1)):
            numba.set_num_threads(threads)
            K.PARALLEL_MIN = pmin
            runs.append(_run(p, 8, m0, P0, zs))
    finally:
        numba.set_num_threads(old[0])
        K.PARALLEL_MIN, K.PARALLEL_MIN_THREADS = old[1], old[2]
    for other in runs[1:]:
        for a, b in zip(runs[0][:2], other[:2]):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(runs[0][2].particles, other[2].particles)
        np.testing.assert_array_equal(runs[0][2].logw, other[2].logw)


def test_counter_batch_equals_loop_with_per_episode_generators():
    motion, meas, m0, P0 = cv_problem()
    _, zs = simulate(motion, meas, m0, P0, 15, 3, np.random.default_rng(5))
    zs[4:7, 1] = np.nan
    for backend in ("numpy", "numba"):
        p = PFParams(motion, meas, n_particles=700, backend=backend, noise="counter")
        gens = [np.random.default_rng(100 + b) for b in range(3)]
        mb, cb, sb = run_filter(BootstrapPF, p, gens, m0, P0, zs)
        for b in range(3):
            ml, cl, sl = run_filter(BootstrapPF, p, np.random.default_rng(100 + b), m0, P0, zs[:, b : b + 1])
            np.testing.assert_allclose(mb[:, b], ml[:, 0], rtol=0, atol=1e-13)
            np.testing.assert_allclose(sb.particles[b], sl.particles[0], rtol=0, atol=1e-13)
            assert sb.n_resampled[b] == sl.n_resampled[0]


def test_counter_normals_numba_equal_numpy_and_are_standard_normal():
    keys = np.array([1, 2**63 + 12345, 2**64 - 1], dtype=np.uint64)
    ref = counter_normals(keys, 200_000)

    @numba.njit
    def gen(keys, m, out):
        for b in range(keys.shape[0]):
            k0 = K._mix(keys[b])
            for j in range(m):
                out[b, j] = K._normal(keys[b], k0, j)

    out = np.empty_like(ref)
    gen(keys, ref.shape[1], out)
    np.testing.assert_allclose(out, ref, rtol=1e-15, atol=0)
    f = ref.ravel()
    assert abs(f.mean()) < 4 / np.sqrt(f.size) and abs(f.var() - 1) < 5 * np.sqrt(2 / f.size)
    assert stats.kstest(f, "norm").pvalue > 1e-3
    # Tails (the ziggurat's base layer beyond r = 3.654) at the right rate.
    tail = (np.abs(f) > 3.6541528853610088).sum()
    expect = f.size * 2 * stats.norm.sf(3.6541528853610088)
    assert abs(tail - expect) < 5 * np.sqrt(expect)
    # Distinct keys give uncorrelated streams; lag-1 uncorrelated within a stream.
    assert abs(np.corrcoef(ref[0], ref[1])[0, 1]) < 0.015
    assert abs(np.corrcoef(ref[0, :-1], ref[0, 1:])[0, 1]) < 0.015


def test_rank_deficient_Q_draws_rank_normals():
    """Discrete white-noise acceleration: Q = G G^T q has rank 3 for the 6-D CV state."""
    dt, q = 1 / 30, 0.5
    cv = constant_velocity(dt, q)
    G = np.vstack([0.5 * dt**2 * np.eye(3), dt * np.eye(3)])
    motion = LinearMotion(cv.F, q * G @ G.T, dt)
    L = noise_factor(motion)
    assert L.shape == (6, 3)
    np.testing.assert_allclose(L @ L.T, motion.Q, rtol=0, atol=1e-14 * np.abs(motion.Q).max())
    meas = position_measurement(0.002)
    p = PFParams(motion, meas, n_particles=40_000, noise="counter", ess_threshold=0.0)
    st = BootstrapPF.init(p, np.random.default_rng(0), np.zeros(6), np.zeros((6, 6)))
    for backend in ("numpy", "numba"):
        st2 = BootstrapPF.predict(replace(p, backend=backend), st, np.random.default_rng(1)) if backend == "numpy" else \
            BootstrapPF.step(replace(p, backend=backend), st, np.full(3, np.nan), np.random.default_rng(1))[1]
        x = st2.particles[0]
        C = np.cov(x.T)
        # Each entry to 5 standard errors of a sample covariance, sqrt((Q_ij^2 + Q_ii Q_jj) / N):
        # the position variance q dt^4 / 4 = 1.5e-7 is 1/3600 of the largest entry, so
        # one tolerance for all (as before: 0.03 max|Q|) would let it be anything.
        d = np.sqrt(np.diag(motion.Q))
        se = np.sqrt((motion.Q ** 2 + np.outer(d, d) ** 2) / len(x))
        assert np.all(np.abs(C - motion.Q) <= 5 * se), np.abs(C - motion.Q) / se
        if backend == "numpy":
            ref = x
        else:
            np.testing.assert_allclose(x, ref, rtol=0, atol=1e-15)


@pytest.mark.parametrize("robust", ["gaussian", "student_t", "mixture"])
def test_stereo_pixel_pf_numba_equals_numpy(robust):
    rig = stereo_rig()
    truth = CosineTarget().sample(rig.frame_times(26))
    meas = measure(rig, truth.p[1:, None], np.random.default_rng(0), Imperfections(sigma_px=0.5, p_drop=0.1))
    lik = StereoPixelLikelihood(rig, sigma_px=0.5, robust=robust, p_outlier=0.02, dim_x=6)
    x0 = np.r_[truth.p[0], truth.v[0]]
    R = None if robust != "gaussian" else np.stack([np.diag([0.3, 0.25, 0.3, 0.2]) + 0.01] * 25)
    for noise in ("generator", "counter"):
        p = PFParams(constant_velocity(rig.dt, 0.05), lik, n_particles=5000, noise=noise)
        a = run_filter(BootstrapPF, p, np.random.default_rng(1), x0, np.eye(6) * 1e-5, meas.z, R)
        b = run_filter(BootstrapPF, replace(p, backend="numba"), np.random.default_rng(1), x0, np.eye(6) * 1e-5, meas.z, R)
        np.testing.assert_allclose(b[0], a[0], rtol=0, atol=1e-11)
        np.testing.assert_allclose(b[1], a[1], rtol=1e-8, atol=1e-18)
        np.testing.assert_allclose(b[2].particles, a[2].particles, rtol=0, atol=1e-11)
        np.testing.assert_array_equal(b[2].n_resampled, a[2].n_resampled)
        assert np.sqrt(((a[0][:, 0, :3] - truth.p[1:]) ** 2).sum(-1).mean()) < 0.005
