"""Imperfections added later: Student-t noise, stereo mismatches, occlusion bursts.

Also pins the promise that the new draws come after the original four, so
runs with the new parameters at their defaults are bit-identical to the
original pipeline.
"""

import numpy as np
import pytest
import scipy.stats

from armtrack.errors import InputError
from armtrack.sensing import Imperfections, measure, project, project_visible, stereo_rig, triangulate, visibility
from armtrack.sensing.imperfections import _bursts
from armtrack.trajectory import CosineTarget

RIG = stereo_rig()
FPS = RIG.frame_rate


def _truth(T=300, B=8):
    t = np.arange(T) / FPS
    # no sweep (long runs would leave the view): an oscillation about the workspace centre
    X = CosineTarget(origin=(0.45, 0.0, 0.25), speed=0.0, phase=np.linspace(0, 2, max(B, 2))[:B]).sample(t).p
    assert all(visibility(c, X).all() for c in RIG.cameras)  # always in view
    return X


def _binomial_ok(k, n, p, z=5.0):
    return abs(k - n * p) <= z * np.sqrt(n * p * (1 - p)) + 1


def _residuals(m, X):
    """(T, B, 2, 2) measured minus true pixels (cam, uv)."""
    uv = np.stack([m.uv_left, m.uv_right], axis=2)
    true = np.stack([project(RIG.left, X), project(RIG.right, X)], axis=2)
    return uv - true


def _runs(mask):
    """(start, length) of the maximal True runs of a 1-D bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return starts, ends - starts


# ---------------------------------------------------------------- unchanged defaults


def _legacy_measure(X, g, prm):
    """The pipeline as it was before mismatches, Student-t noise and occlusions (reference copy)."""
    T, B, _ = X.shape
    noise = g.standard_normal((T, B, 2, 2))
    u_drop = g.random((T, B))
    u_out = g.random((T, B, 2))
    u_pos = g.random((T, B, 2, 2))
    W = np.array([c.width for c in RIG.cameras], float)
    H = np.array([c.height for c in RIG.cameras], float)
    uv = np.empty((T, B, 2, 2))
    vis = np.empty((T, B, 2), bool)
    for i, cam in enumerate(RIG.cameras):
        uv[:, :, i], vis[:, :, i] = project_visible(cam, X)
    uv = uv + prm["sigma_px"] * noise
    outlier = vis & (u_out < prm["p_outlier"])
    uv = np.where(outlier[..., None], -0.5 + u_pos * np.stack([W, H], axis=-1), uv)
    if prm["quantize"]:
        uv = np.round(uv)
    dropped = u_drop < prm["p_drop"]
    keep = vis & ~dropped[..., None]
    outlier &= keep
    uv = np.where(keep[..., None], uv, np.nan)
    return uv, keep.all(axis=-1), dropped, outlier


@pytest.mark.parametrize("quantize", [False, True])
def test_defaults_reproduce_the_original_pipeline_bit_for_bit(quantize):
    # Leaves the view part of the time, so visibility, drops and outliers all matter.
    t = np.arange(120) / FPS
    X = CosineTarget(origin=(0.45, -0.2, 0.3), speed=0.3, phase=[0.0, 1.0, 2.0]).sample(t).p
    kw = dict(sigma_px=0.7, p_drop=0.1, p_outlier=0.05, quantize=quantize)
    m = measure(RIG, X, np.random.default_rng(21), Imperfections(**kw))
    uv, valid, dropped, outlier = _legacy_measure(X, np.random.default_rng(21), kw)
    np.testing.assert_array_equal(m.uv_left, uv[:, :, 0])
    np.testing.assert_array_equal(m.uv_right, uv[:, :, 1])
    np.testing.assert_array_equal(m.valid, valid)
    np.testing.assert_array_equal(m.dropped, dropped)
    np.testing.assert_array_equal(m.outlier, outlier)
    assert not m.mismatch.any() and not m.occluded.any()
    assert m.mismatch.shape == m.occluded.shape == (120, 3)


def test_inactive_new_parameters_change_nothing():
    # Same generator, same path: the values of parameters that are switched off do not matter.
    X = _truth(80, 3)
    base = dict(sigma_px=0.5, p_drop=0.1, p_outlier=0.05, latency_frames=2)
    a = measure(RIG, X, np.random.default_rng(22), Imperfections(**base))
    b = measure(
        RIG,
        X,
        np.random.default_rng(22),
        Imperfections(**base, noise="gaussian", nu=0.7, p_mismatch=0.0, mismatch_px=(0.0, 50.0),
                      occlusion_rate=0.0, occlusion_s=0.1),
    )
    for f in ("uv_left", "uv_right", "valid", "dropped", "outlier", "out_of_view", "mismatch", "occluded"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


# ---------------------------------------------------------------- Student-t


def test_student_t_tail_probability():
    nu, sigma = 3.0, 1.0
    X = _truth(1250, 20)  # 1250 * 20 * 4 = 1e5 pixel coordinates
    m = measure(RIG, X, np.random.default_rng(23), Imperfections(sigma_px=sigma, noise="student_t", nu=nu))
    e = _residuals(m, X).reshape(-1) / sigma
    n = e.size
    assert n == 100_000
    for c in (2.0, 4.0, 8.0):
        p = 2 * scipy.stats.t.sf(c, nu)
        assert _binomial_ok(int(np.sum(np.abs(e) > c)), n, p), c
    # a Gaussian would have almost no mass beyond 4 sigma (6e-5); Student-t has ~2.8 %
    assert np.mean(np.abs(e) > 4) > 100 * 2 * scipy.stats.norm.sf(4)
    # Kolmogorov-Smirnov against t(nu) on all samples
    assert scipy.stats.kstest(e, scipy.stats.t(nu).cdf).pvalue > 1e-4


def test_student_t_reuses_the_gaussian_draw():
    # Common random numbers: e_t = sigma Z sqrt(nu / V(u)); the Gaussian run gives sigma Z.
    X = _truth(200, 10)
    rng = lambda: np.random.default_rng(24)  # noqa: E731
    eg = _residuals(measure(RIG, X, rng(), Imperfections(sigma_px=1.0)), X)
    e3 = _residuals(measure(RIG, X, rng(), Imperfections(sigma_px=1.0, noise="student_t", nu=3.0)), X)
    e10 = _residuals(measure(RIG, X, rng(), Imperfections(sigma_px=1.0, noise="student_t", nu=10.0)), X)
    big = np.abs(eg) > 0.2  # ratios of tiny residuals are dominated by rounding of |uv| ~ 1e3 px
    s3, s10 = e3[big] / eg[big], e10[big] / eg[big]  # sqrt(nu / V), one per coordinate
    assert np.all(s3 > 0) and np.all(s10 > 0)  # same sign as the Gaussian draw
    # samples whose chi-square ratio V / nu is ~1 for nu = 3 are nearly unchanged for nu = 10
    core = np.abs(s3 - 1) < 0.05
    assert core.sum() > 100
    assert np.all(np.abs(s10[core] - 1) < 0.1)
    assert np.all(np.abs(e10[big][core] - eg[big][core]) <= 0.1 * np.abs(eg[big][core]) + 1e-9)
    # the same uniform drives both chi-squares: the scale factors are in the same order
    assert scipy.stats.spearmanr(s3, s10).statistic > 0.999


# ---------------------------------------------------------------- mismatch


def test_mismatch_rate_and_only_u_right_shifts():
    X = _truth(500, 20)
    p, (lo, hi) = 0.1, (2.0, 8.0)
    kw = dict(sigma_px=0.5)
    m0 = measure(RIG, X, np.random.default_rng(25), Imperfections(**kw))
    m = measure(RIG, X, np.random.default_rng(25), Imperfections(**kw, p_mismatch=p, mismatch_px=(lo, hi)))
    k, n = int(m.mismatch.sum()), m.mismatch.size
    assert _binomial_ok(k, n, p)
    np.testing.assert_array_equal(m.uv_left, m0.uv_left)
    np.testing.assert_array_equal(m.uv_right[..., 1], m0.uv_right[..., 1])
    du = m.uv_right[..., 0] - m0.uv_right[..., 0]
    assert np.all(du[~m.mismatch] == 0)
    mag = np.abs(du[m.mismatch])
    assert np.all((mag >= lo - 1e-9) & (mag <= hi + 1e-9))
    # magnitude uniform on [lo, hi], random sign
    assert abs(mag.mean() - (lo + hi) / 2) < 5 * (hi - lo) / np.sqrt(12 * k)
    assert _binomial_ok(int(np.sum(du[m.mismatch] > 0)), k, 0.5)
    np.testing.assert_array_equal(m.valid, m0.valid)


def test_mismatch_needs_both_views_and_loses_to_right_outliers():
    t = np.arange(150) / FPS
    X = CosineTarget(origin=(0.45, -0.2, 0.3), speed=0.6, amplitude=0.0).sample(t).p[:, None, :]
    m = measure(RIG, X, np.random.default_rng(26), Imperfections(p_mismatch=0.5, p_outlier=0.2, p_drop=0.1))
    assert m.mismatch.any()
    assert not np.any(m.mismatch & m.out_of_view.any(-1))
    assert not np.any(m.mismatch & ~m.valid)
    assert not np.any(m.mismatch & m.outlier[..., 1])


def test_mismatch_is_a_depth_error_of_millimetres_to_tens_of_mm():
    X = _truth(300, 4)
    lo, hi = 2.0, 8.0
    m0 = measure(RIG, X, np.random.default_rng(27), Imperfections(sigma_px=0.0))
    m = measure(RIG, X, np.random.default_rng(27), Imperfections(sigma_px=0.0, p_mismatch=0.3, mismatch_px=(lo, hi)))
    mis = m.mismatch
    Y = triangulate(RIG, m.uv_left[mis], m.uv_right[mis])
    np.testing.assert_allclose(triangulate(RIG, m0.uv_left[mis], m0.uv_right[mis]), X[mis], atol=1e-9)
    # depth along the rig's optical axis
    axis = RIG.left.R[:, 2]
    origin = 0.5 * (RIG.left.center + RIG.right.center)
    Z = (X[mis] - origin) @ axis
    dZ = (Y - X[mis]) @ axis
    d = m.uv_right[mis][:, 0] - m0.uv_right[mis][:, 0]  # disparity change, px
    f = RIG.left.K[0, 0]
    pred = Z**2 * np.abs(d) / (f * RIG.baseline)  # first order: dZ = Z^2 dd / (f b)
    np.testing.assert_allclose(np.abs(dZ), pred, rtol=0.05)
    err_mm = 1e3 * np.linalg.norm(Y - X[mis], axis=-1)
    assert err_mm.min() > 5.0 and err_mm.max() < 30.0  # 2-8 px at ~1.5 m: ~6-27 mm
    assert err_mm.max() > 20.0


# ---------------------------------------------------------------- occlusion


def test_bursts_helper():
    s = np.zeros(20, bool)
    s[[2, 9, 11, 18]] = True
    occ = _bursts(s, 4)
    expect = np.zeros(20, bool)
    expect[2:6] = True  # isolated burst: exactly 4 frames
    expect[9:15] = True  # 9..12 and 11..14 overlap: merged
    expect[18:] = True  # cut at the end
    np.testing.assert_array_equal(occ, expect)
    np.testing.assert_array_equal(_bursts(s, 1), s)
    assert _bursts(s, 50)[2:].all() and not _bursts(s, 50)[:2].any()
    # batched along trailing axes
    np.testing.assert_array_equal(_bursts(np.stack([s, s[::-1]], 1), 4), np.stack([occ, _bursts(s[::-1], 4)], 1))


def test_occlusion_bursts_count_length_and_masking():
    T, B = 3000, 20  # 100 s per episode
    rate, dur = 0.1, 0.4
    n = round(dur * FPS)
    p = rate / FPS
    X = _truth(T, B)
    m0 = measure(RIG, X, np.random.default_rng(28), Imperfections())
    m = measure(RIG, X, np.random.default_rng(28), Imperfections(occlusion_rate=rate, occlusion_s=dur))
    occ = m.occluded
    assert occ.any()
    # occluded frames deliver nothing; other frames are untouched
    assert np.all(np.isnan(m.uv_left[occ])) and np.all(np.isnan(m.uv_right[occ])) and not m.valid[occ].any()
    np.testing.assert_array_equal(m.uv_left[~occ], m0.uv_left[~occ])
    np.testing.assert_array_equal(m.valid, ~occ)
    assert not m.out_of_view.any()
    n_runs, n_exact = 0, 0
    for b in range(B):
        starts, lengths = _runs(occ[:, b])
        full = starts + lengths < T  # not cut by the end of the run
        assert np.all(lengths[full] >= n)  # a burst lasts n frames; overlaps only lengthen it
        assert np.all(lengths[~full] == T - starts[~full])
        n_runs += len(starts)
        n_exact += int(np.sum(lengths[full] == n))
    # a run starts at k iff a burst starts at k and none in the n frames before: exact mean
    k = np.arange(T)
    mean_runs = B * np.sum(p * (1 - p) ** np.minimum(k, n))
    assert _binomial_ok(n_runs, B * T, mean_runs / (B * T))
    # which is rate x duration up to the rare merges
    assert abs(mean_runs / (rate * B * T / FPS) - 1) < 0.05
    assert n_exact > 0.9 * n_runs


def test_occlusion_fraction_and_latency():
    rate, dur = 1.0, 0.5  # frequent, overlapping bursts
    n, p = round(dur * FPS), rate / FPS
    X = _truth(6000, 20)
    m = measure(RIG, X, np.random.default_rng(29), Imperfections(occlusion_rate=rate, occlusion_s=dur))
    frac_expect = 1 - (1 - p) ** n  # P(a burst started in the last n frames), ~0.40
    assert abs(m.occluded[n:].mean() - frac_expect) < 0.025  # ~5 sd (sd ~0.005, by simulation)
    mL = measure(RIG, X, np.random.default_rng(29), Imperfections(occlusion_rate=rate, occlusion_s=dur, latency_frames=3))
    np.testing.assert_array_equal(mL.occluded[3:], m.occluded[:-3])
    assert not mL.occluded[:3].any()
    # rate >= fps: every frame starts a burst
    assert measure(RIG, X[:50], np.random.default_rng(0), Imperfections(occlusion_rate=100.0)).occluded.all()
    # a burst shorter than one frame still hides its start frame
    m1 = measure(RIG, X[:300], np.random.default_rng(1), Imperfections(occlusion_rate=3.0, occlusion_s=1e-3))
    assert m1.occluded.any() and m1.occluded.mean() < 0.3


@pytest.mark.two_paths
def test_batch_equals_single_runs_with_all_new_imperfections():
    X = _truth(300, 3)
    prm = Imperfections(sigma_px=0.5, noise="student_t", nu=4.0, p_mismatch=0.1, occlusion_rate=0.5,
                        occlusion_s=0.3, p_drop=0.05, p_outlier=0.02, latency_frames=1)
    seeds = (30, 31, 32)
    mb = measure(RIG, X, [np.random.default_rng(s) for s in seeds], prm)
    assert mb.occluded.any() and mb.mismatch.any()
    for b, s in enumerate(seeds):
        m1 = measure(RIG, X[:, b], np.random.default_rng(s), prm)
        # pixels agree to rounding (other array shapes in the projection), flags exactly
        np.testing.assert_allclose(mb.uv_left[:, b], m1.uv_left[:, 0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(mb.uv_right[:, b], m1.uv_right[:, 0], rtol=0, atol=1e-9)
        for f in ("valid", "occluded", "mismatch", "outlier", "dropped"):
            np.testing.assert_array_equal(getattr(mb, f)[:, b], getattr(m1, f)[:, 0], err_msg=f)


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"noise": "cauchy"}, "noise"),
        ({"noise": None}, "noise"),
        ({"nu": 0.0}, "nu"),
        ({"nu": -2}, "nu"),
        ({"nu": float("inf")}, "nu"),
        ({"nu": "three"}, "nu"),
        ({"p_mismatch": 1.5}, "p_mismatch"),
        ({"p_mismatch": -0.1}, "p_mismatch"),
        ({"p_mismatch": float("nan")}, "p_mismatch"),
        ({"mismatch_px": (8.0, 2.0)}, "mismatch_px"),
        ({"mismatch_px": (-1.0, 2.0)}, "mismatch_px"),
        ({"mismatch_px": (1.0, float("inf"))}, "mismatch_px"),
        ({"mismatch_px": 3.0}, "mismatch_px"),
        ({"mismatch_px": (1.0, 2.0, 3.0)}, "mismatch_px"),
        ({"mismatch_px": "ab"}, "mismatch_px"),
        ({"occlusion_rate": -1.0}, "occlusion_rate"),
        ({"occlusion_rate": float("nan")}, "occlusion_rate"),
        ({"occlusion_s": 0.0}, "occlusion_s"),
        ({"occlusion_s": -1.0}, "occlusion_s"),
        ({"occlusion_s": None}, "occlusion_s"),
    ],
)
def test_invalid_new_parameters_name_the_field(kw, field):
    with pytest.raises(InputError, match=field):
        Imperfections(**kw)


def test_new_parameters_are_normalised():
    imp = Imperfections(mismatch_px=[1, 3], nu=5, occlusion_rate=2, occlusion_s=1, p_mismatch=0)
    assert imp.mismatch_px == (1.0, 3.0) and isinstance(imp.mismatch_px, tuple)
    assert hash(imp) == hash(Imperfections(mismatch_px=(1.0, 3.0), nu=5.0, occlusion_rate=2.0))
    assert Imperfections(mismatch_px=(2.0, 2.0)).mismatch_px == (2.0, 2.0)
