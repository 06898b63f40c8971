"""Imperfections: noise, quantization, latency, drops, outliers, FOV exit."""

import numpy as np
import pytest

from armtrack.errors import InputError
from armtrack.sensing import Imperfections, measure, project, stereo_rig, visibility
from armtrack.trajectory import CosineTarget

RIG = stereo_rig()


def _truth(T=300, B=8):
    t = np.arange(T) / RIG.frame_rate
    X = CosineTarget(speed=0.02, phase=np.linspace(0, 2, B)).sample(t).p  # (T, B, 3)
    assert all(visibility(c, X).all() for c in RIG.cameras)  # always in view
    return X


def _binomial_ok(k, n, p, z=5.0):
    return abs(k - n * p) <= z * np.sqrt(n * p * (1 - p)) + 1


def test_noise_free_measurement_is_the_projection():
    X = _truth(50, 3)
    m = measure(RIG, X, np.random.default_rng(0), Imperfections(sigma_px=0.0))
    # Bit for bit: measure() projects with the same function on the same array, then adds 0 * noise.
    np.testing.assert_array_equal(m.uv_left, project(RIG.left, X))
    np.testing.assert_array_equal(m.uv_right, project(RIG.right, X))
    assert m.valid.all() and not m.dropped.any() and not m.outlier.any() and not m.out_of_view.any()
    np.testing.assert_allclose(m.t_capture, np.arange(50) / 30.0, atol=1e-15)
    assert m.z.shape == (50, 3, 4)


def test_noise_statistics():
    X = _truth(400, 10)
    sigma = 0.7
    m = measure(RIG, X, np.random.default_rng(1), Imperfections(sigma_px=sigma))
    r = np.concatenate([m.uv_left - project(RIG.left, X), m.uv_right - project(RIG.right, X)], -1).reshape(-1)
    n = r.size
    assert abs(r.mean()) < 5 * sigma / np.sqrt(n)
    assert abs(r.std() / sigma - 1) < 5 * np.sqrt(0.5 / n)


def test_quantization_rounds_to_pixel_centres():
    X = _truth(40, 2)
    m = measure(RIG, X, np.random.default_rng(2), Imperfections(sigma_px=0.3, quantize=True))
    m0 = measure(RIG, X, np.random.default_rng(2), Imperfections(sigma_px=0.3))
    np.testing.assert_array_equal(m.uv_left, np.round(m0.uv_left))
    assert np.all(m.uv_right == np.round(m.uv_right))


def test_drop_rate_matches_probability():
    X = _truth(500, 20)
    p = 0.15
    m = measure(RIG, X, np.random.default_rng(3), Imperfections(p_drop=p))
    k, n = int(m.dropped.sum()), m.dropped.size
    assert _binomial_ok(k, n, p)
    # a dropped frame is NaN in both images and not valid; others are valid here
    assert np.all(np.isnan(m.uv_left[m.dropped])) and np.all(np.isnan(m.uv_right[m.dropped]))
    np.testing.assert_array_equal(m.valid, ~m.dropped)
    assert np.all(np.isnan(m.z[m.dropped]))


def test_outlier_rate_matches_probability_and_outliers_are_uniform():
    X = _truth(500, 20)
    p = 0.08
    m = measure(RIG, X, np.random.default_rng(4), Imperfections(sigma_px=0.5, p_outlier=p))
    k, n = int(m.outlier.sum()), m.outlier.size
    assert _binomial_ok(k, n, p)
    # outliers are far from the truth and spread over the whole image
    uvl = m.uv_left[m.outlier[..., 0]]
    W, H = RIG.left.resolution
    assert np.all((uvl >= -0.5) & (uvl < [W - 0.5, H - 0.5]))
    mean = uvl.mean(0)
    sd_mean = np.array([W, H]) / np.sqrt(12 * len(uvl))  # sd of the mean of a uniform
    assert np.all(np.abs(mean - [(W - 1) / 2, (H - 1) / 2]) < 5 * sd_mean)
    inl = ~m.outlier[..., 0]
    res = np.abs(m.uv_left[inl] - project(RIG.left, X)[inl])
    assert res.max() < 6 * 0.5


def test_latency_shifts_by_exactly_k_frames():
    X = _truth(60, 4)
    base = Imperfections(sigma_px=0.5, p_drop=0.1, p_outlier=0.05)
    m0 = measure(RIG, X, np.random.default_rng(5), base)
    for L in (1, 3, 7):
        mL = measure(RIG, X, np.random.default_rng(5), Imperfections(sigma_px=0.5, p_drop=0.1, p_outlier=0.05, latency_frames=L))
        np.testing.assert_array_equal(mL.uv_left[L:], m0.uv_left[:-L])
        np.testing.assert_array_equal(mL.uv_right[L:], m0.uv_right[:-L])
        np.testing.assert_array_equal(mL.valid[L:], m0.valid[:-L])
        np.testing.assert_array_equal(mL.outlier[L:], m0.outlier[:-L])
        assert np.all(np.isnan(mL.uv_left[:L])) and not mL.valid[:L].any()
        np.testing.assert_allclose(mL.t_capture[L:], mL.t_delivery[L:] - L / 30.0, atol=1e-12)
        assert np.all(np.isnan(mL.t_capture[:L]))


def test_fov_exit_gives_nan_and_flag():
    T = 90
    t = np.arange(T) / 30.0
    # sweep sideways fast enough to leave the field of view
    X = CosineTarget(origin=(0.45, -0.2, 0.3), speed=0.6, amplitude=0.0).sample(t).p[:, None, :]
    m = measure(RIG, X, np.random.default_rng(6), Imperfections(sigma_px=0.2))
    for i, cam in enumerate(RIG.cameras):
        vis = visibility(cam, X)
        assert vis.any() and (~vis).any()  # the test really leaves the view
        np.testing.assert_array_equal(m.out_of_view[..., i], ~vis)
    uv = (m.uv_left, m.uv_right)
    for i in range(2):
        assert np.all(np.isnan(uv[i][m.out_of_view[..., i]]))
        assert np.all(np.isfinite(uv[i][~m.out_of_view[..., i]]))
    np.testing.assert_array_equal(m.valid, ~m.out_of_view.any(-1))
    # behind the camera also counts as out of view
    Xb = np.array([[[3.0, 0.0, 0.7]]])
    mb = measure(RIG, Xb, np.random.default_rng(0), Imperfections())
    assert mb.out_of_view.all() and not mb.valid.any()


def test_common_random_numbers_across_parameters():
    X = _truth(100, 3)
    a = measure(RIG, X, np.random.default_rng(7), Imperfections(sigma_px=0.5, p_drop=0.1))
    b = measure(RIG, X, np.random.default_rng(7), Imperfections(sigma_px=1.0, p_drop=0.1))
    np.testing.assert_array_equal(a.dropped, b.dropped)
    ok = a.valid
    ra = a.uv_left[ok] - project(RIG.left, X)[ok]
    rb = b.uv_left[ok] - project(RIG.left, X)[ok]
    np.testing.assert_allclose(rb, 2 * ra, rtol=1e-9, atol=1e-9)


@pytest.mark.two_paths
@pytest.mark.parametrize("quantize", [False, True])
def test_batch_equals_loop_with_per_episode_generators(quantize):
    X = _truth(40, 3)
    prm = Imperfections(sigma_px=0.5, p_drop=0.2, p_outlier=0.1, quantize=quantize, latency_frames=2)
    mb = measure(RIG, X, [np.random.default_rng(s) for s in (10, 11, 12)], prm)
    for b, s in enumerate((10, 11, 12)):
        m1 = measure(RIG, X[:, b], np.random.default_rng(s), prm)
        # Batched vs single episode: the projection runs over other array shapes, so pixels
        # agree to rounding (|uv| < 2000 px: ~1e-12 px), not bit for bit; NaN (dropped,
        # latency) where the other is NaN.  Quantized pixels are whole numbers that would only
        # differ if a rounding error straddled a half pixel (odds ~1e-13 per value).
        np.testing.assert_allclose(mb.uv_left[:, b], m1.uv_left[:, 0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(mb.uv_right[:, b], m1.uv_right[:, 0], rtol=0, atol=1e-9)
        # Which frames are dropped or outliers is drawn from the episode's own stream: exact.
        np.testing.assert_array_equal(mb.outlier[:, b], m1.outlier[:, 0])
        np.testing.assert_array_equal(mb.valid[:, b], m1.valid[:, 0])


def test_deterministic_under_seed():
    X = _truth(30, 2)
    prm = Imperfections(sigma_px=0.5, p_drop=0.2, p_outlier=0.1)
    a = measure(RIG, X, np.random.default_rng(9), prm)
    b = measure(RIG, X, np.random.default_rng(9), prm)
    np.testing.assert_array_equal(a.z, b.z)


@pytest.mark.parametrize(
    "kw",
    [{"sigma_px": -1}, {"p_drop": 1.5}, {"p_outlier": -0.1}, {"latency_frames": -1}, {"latency_frames": 1.5}, {"quantize": "yes"}],
)
def test_invalid_parameters(kw):
    with pytest.raises(InputError):
        Imperfections(**kw)


def test_invalid_inputs():
    with pytest.raises(InputError, match="shape"):
        measure(RIG, np.zeros((5, 2, 2)), np.random.default_rng(0))
    with pytest.raises(InputError, match="Generator"):
        measure(RIG, _truth(5, 1), 123)
    with pytest.raises(InputError, match="finite"):
        measure(RIG, np.full((2, 1, 3), np.nan), np.random.default_rng(0))
