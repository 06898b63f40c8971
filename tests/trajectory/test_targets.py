"""Moving targets: derivatives vs central differences, batching, seed 000 cosine, random targets."""

import math

import numpy as np
import pytest

from armtrack.errors import InputError
from armtrack.trajectory import (
    TARGETS,
    CosineTarget,
    Figure8Target,
    HelixTarget,
    LissajousTarget,
    RandomJerkTarget,
    SingerTarget,
    get_target,
    make_target,
    van_loan,
)

T = np.linspace(0.0, 12.0, 121)

DETERMINISTIC = [
    CosineTarget(),
    CosineTarget(speed=[0.05, 0.1], amplitude=[0.1, 0.05], origin=[[0.4, -0.2, 0.2], [0.5, -0.1, 0.25]]),
    HelixTarget(),
    HelixTarget(radius=[0.1, 0.2, 0.05], omega=2.0),
    Figure8Target(),
    Figure8Target(amplitude=[0.1, 0.2], e1=[[0, 1, 0], [1, 0, 0]], e2=[[0, 0, 1], [0, 1, 0]]),
    LissajousTarget(),
    LissajousTarget(omega=[[0.5, 1.0, 1.5], [1.0, 2.0, 3.0]]),
]


@pytest.mark.parametrize("tg", DETERMINISTIC, ids=lambda x: type(x).__name__)
def test_derivatives_equal_central_differences(tg):
    h = 1e-5
    k, kp, km = tg.sample(T), tg.sample(T + h), tg.sample(T - h)
    np.testing.assert_allclose(k.v, (kp.p - km.p) / (2 * h), atol=1e-9)
    np.testing.assert_allclose(k.a, (kp.v - km.v) / (2 * h), atol=1e-9)


@pytest.mark.two_paths
@pytest.mark.parametrize("tg", DETERMINISTIC, ids=lambda x: type(x).__name__)
def test_batched_parameters_equal_a_loop(tg):
    k = tg.sample(T)
    if k.p.ndim == 2:
        assert k.p.shape == (T.size, 3)
        return
    B = k.p.shape[1]
    import dataclasses

    for b in range(B):
        kw = {}
        for f in dataclasses.fields(tg):
            a = np.asarray(getattr(tg, f.name), float)
            vector = f.name in ("origin", "center", "e1", "e2") or (type(tg) is LissajousTarget)
            batched = a.ndim == (2 if vector else 1)
            kw[f.name] = a[b] if batched else a
        kb = type(tg)(**kw).sample(T)
        # Batched vs one target: the same closed forms over other array shapes (NumPy's
        # SIMD sin/cos may round differently per path): |p| <~ 1 m, |v| <~ 1 m/s, so a
        # few eps, far below any parameter mix-up between episodes (>= 1e-3).
        np.testing.assert_allclose(k.p[:, b], kb.p, rtol=0, atol=1e-13)
        np.testing.assert_allclose(k.v[:, b], kb.v, rtol=0, atol=1e-13)


def test_seed000_cosine_is_a_planar_cosine():
    tg = CosineTarget()
    k = tg.sample(T)
    np.testing.assert_allclose(k.p[:, 2], 0.2, atol=1e-15)  # a plane of the base frame
    np.testing.assert_allclose(k.p[:, 1], -0.25 + 0.05 * T, atol=1e-15)
    np.testing.assert_allclose(k.p[:, 0], 0.45 + 0.1 * np.cos(2 * np.pi * T / 5), atol=1e-15)
    # as a curve in the plane: x = 0.45 + 0.1 cos(2 pi (y + 0.25) / (0.05 * 5))
    y = k.p[:, 1]
    np.testing.assert_allclose(k.p[:, 0], 0.45 + 0.1 * np.cos(2 * np.pi * (y + 0.25) / 0.25), atol=1e-12)


def test_invalid_target_parameters():
    with pytest.raises(InputError, match="orthogonal"):
        CosineTarget(e1=(1, 0, 0), e2=(1, 0, 0))
    with pytest.raises(InputError, match="unit"):
        CosineTarget(e1=(2, 0, 0))
    with pytest.raises(InputError, match="disagree on B"):
        CosineTarget(speed=[1, 2], amplitude=[1, 2, 3]).sample(T)
    with pytest.raises(InputError, match="shape"):
        HelixTarget(center=(1, 2))
    with pytest.raises(InputError, match="finite"):
        HelixTarget(radius=np.nan)


def test_registry():
    assert set(TARGETS) == {"cosine", "helix", "figure8", "lissajous", "manoeuvre", "singer", "random_jerk"}
    assert get_target("figure8") is Figure8Target
    with pytest.raises(InputError, match="cosine, figure8, helix, lissajous, manoeuvre, random_jerk, singer"):
        get_target("spiral")
    assert make_target("helix", radius=0.2).radius == 0.2


# ---------------------------------------------------------------- random targets


def test_van_loan_singer_transition_closed_form():
    tau, dt = 1.7, 0.1
    al = 1 / tau
    A = np.array([[0, 1, 0], [0, 0, 1], [0, 0, -al]])
    F, Q = van_loan(A, np.array([0, 0, 1.0]), 1.0, dt)
    e = math.exp(-al * dt)
    F_ref = np.array([[1, dt, (al * dt - 1 + e) / al**2], [0, 1, (1 - e) / al], [0, 0, e]])
    np.testing.assert_allclose(F, F_ref, atol=1e-13)
    # white-noise-jerk Q (Bar-Shalom): q [[dt^5/20, dt^4/8, dt^3/6], [.., dt^3/3, dt^2/2], [.., .., dt]]
    F, Q = van_loan(np.array([[0, 1, 0], [0, 0, 1], [0, 0, 0.0]]), np.array([0, 0, 1.0]), 2.0, dt)
    Q_ref = 2.0 * np.array(
        [[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2], [dt**3 / 6, dt**2 / 2, dt]]
    )
    np.testing.assert_allclose(Q, Q_ref, rtol=1e-10, atol=1e-18)


@pytest.mark.two_paths
@pytest.mark.parametrize("tg", [SingerTarget(), RandomJerkTarget()], ids=lambda x: type(x).__name__)
def test_random_targets_deterministic_and_batch_equals_loop(tg):
    t = np.arange(50) / 30.0
    a = tg.simulate(t, np.random.default_rng(3), batch=4)
    b = tg.simulate(t, np.random.default_rng(3), batch=4)
    assert a.p.shape == (50, 4, 3)
    np.testing.assert_array_equal(a.p, b.p)                  # a repeat under the same seed: bit for bit
    gens = [np.random.default_rng(s) for s in (1, 2)]
    kb = tg.simulate(t, gens)
    for i, s in enumerate((1, 2)):
        k1 = tg.simulate(t, np.random.default_rng(s))
        assert k1.p.shape == (50, 3)
        # Batched vs single episode: the same draws through a 50-step linear recursion over
        # other array shapes; rounding accumulates to ~50 eps |p| (|p| < 0.5 m), while
        # another episode's stream differs by ~0.1 m.
        np.testing.assert_allclose(kb.p[:, i], k1.p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.p[0], np.broadcast_to(tg.p0, (4, 3)))


def test_singer_stationary_acceleration_variance():
    sigma_a, tau = 0.3, 0.5
    tg = SingerTarget(tau=tau, sigma_a=sigma_a, a0=(0, 0, 0))
    t = np.linspace(0, 5.0, 51)  # 10 time constants: stationary at the end
    k = tg.simulate(t, np.random.default_rng(0), batch=4000)
    s = k.a[-1].reshape(-1)
    n = s.size
    assert abs(s.var() / sigma_a**2 - 1) < 5 * math.sqrt(2 / n)
    # velocity is the integral of acceleration (trapezoid, fine grid)
    kf = tg.simulate(np.linspace(0, 1.0, 2001), np.random.default_rng(1), batch=2)
    dv = np.diff(kf.v, axis=0)
    trap = 0.5 * (kf.a[1:] + kf.a[:-1]) * (1.0 / 2000)
    assert np.abs(dv - trap).max() < 1e-5


def test_random_jerk_position_variance_matches_closed_form():
    q, Tend = 0.5, 2.0
    tg = RandomJerkTarget(q=q, p0=(0, 0, 0))
    # uneven grid exercises the per-step discretisation
    t = np.concatenate([np.linspace(0, 1, 7), np.linspace(1.1, Tend, 4)])
    k = tg.simulate(t, np.random.default_rng(2), batch=5000)
    s = k.p[-1].reshape(-1)
    var_ref = q * Tend**5 / 20
    assert abs(s.var() / var_ref - 1) < 5 * math.sqrt(2 / s.size)


def test_random_target_errors():
    with pytest.raises(InputError, match="tau"):
        SingerTarget(tau=0)
    with pytest.raises(InputError, match="increase"):
        SingerTarget().simulate([0.0, 0.0], np.random.default_rng(0))
    with pytest.raises(InputError, match="Generator"):
        RandomJerkTarget().simulate([0.0, 1.0], 7)
    with pytest.raises(InputError, match="batch"):
        RandomJerkTarget(p0=np.zeros((3, 3))).simulate([0.0, 1.0], np.random.default_rng(0), batch=2)
