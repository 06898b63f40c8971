"""ILC (convergence condition, Q-filter, arm) and iterative PD optimisation (best-so-far, batch == loop, seeds)."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from armtrack.control.learning import (ILCFeedforwardParams, ILCGuard, ILCParams, IterativePDParams, SearchSpace,
                                       ilc_contraction, ilc_guarded_update, ilc_update, iterative_pd, lifted_matrix,
                                       q_filter, run_ilc)
from armtrack.experiments.learning_runs import simulate_evaluator
from armtrack.control.task_pd import TaskPDParams, TaskReference
from armtrack.errors import InputError
from armtrack.robot.io import load_zoo
from armtrack.sim import KinematicPlant, joint_reference, simulate

K = 120
T_REF = np.arange(K) * 0.01
Y_D = np.sin(2 * np.pi * 0.8 * T_REF) + 0.3 * T_REF


def first_order(a):
    # y[j+1] = a y[j] + (1 - a) u[j]: with lead 1 the lifted map has Markov parameters (1 - a) a^i.
    return lifted_matrix((1 - a) * a ** np.arange(K))


def linear_trial(G):
    return lambda u: (Y_D - G @ u[:, 0, 0])[:, None, None] * np.ones((1, 1, 1))


@pytest.mark.parametrize("gamma", [0.5, 1.0, 1.6])
def test_ilc_monotone_under_contraction(gamma):
    G = first_order(0.8)
    assert ilc_contraction(G, gamma) < 1
    res = run_ilc(linear_trial(G), np.zeros((K, 1, 1)), ILCParams(gamma_p=gamma, dt=0.01, lead=0), 25)
    n = res.norms[:, 0]
    assert np.all(np.diff(n) < 0)
    assert n[-1] < 0.2 * n[0]


def test_ilc_lifted_error_map():
    # e_{k+1} = (I - G gamma) e_k exactly for the P-type law on a linear plant.
    G = first_order(0.7)
    res = run_ilc(linear_trial(G), np.zeros((K, 1, 1)), ILCParams(gamma_p=0.9, dt=0.01, lead=0), 3)
    M = np.eye(K) - 0.9 * G
    np.testing.assert_allclose(res.errors[1][:, 0, 0], M @ res.errors[0][:, 0, 0], atol=1e-12)
    np.testing.assert_allclose(res.errors[2][:, 0, 0], M @ M @ res.errors[0][:, 0, 0], atol=1e-12)


def test_ilc_diverges_without_q_filter_and_q_filter_bounds_it():
    # A plant with a non-minimum-phase-like sign flip at high frequency: y = G u with G = g0 (I + 0.9 S)
    # where S shifts by one sample; |1 - gamma G| > 1 near Nyquist for gamma = 1.2, so plain ILC grows there.
    S = np.eye(K, k=-1)
    G = np.eye(K) - 0.9 * S
    assert ilc_contraction(G, 1.2) > 1
    rng = np.random.default_rng(0)
    y_d = Y_D + 1e-3 * rng.standard_normal(K)
    trial = lambda u: (y_d - G @ u[:, 0, 0])[:, None, None]  # noqa: E731
    plain = run_ilc(trial, np.zeros((K, 1, 1)), ILCParams(gamma_p=1.2, dt=0.01, lead=0), 40)
    filt = run_ilc(trial, np.zeros((K, 1, 1)), ILCParams(gamma_p=1.2, dt=0.01, lead=0, q_cutoff=5.0), 40)
    assert plain.max_abs[-1, 0] > 10 * plain.max_abs[0, 0]
    assert np.all(filt.max_abs[:, 0] < 2 * filt.max_abs[0, 0])
    assert filt.norms[-1, 0] < 0.5 * filt.norms[0, 0]


def test_guarded_ilc_rejects_growing_trials_per_episode():
    """Two episodes: a contracting plant (every trial accepted: exactly plain ILC) and the plant of the test
    above at a gain where plain ILC grows (the guard rejects, halves the gain and converges)."""
    Sh = np.eye(K, k=-1)
    G_bad = np.eye(K) - 0.9 * Sh
    G_good = first_order(0.8)
    assert ilc_contraction(G_bad, 1.2) > 1 > ilc_contraction(G_good, 1.2)
    assert ilc_contraction(G_bad, 0.6) < 1
    prm = ILCParams(gamma_p=1.2, dt=0.01, lead=0)

    def trial(u):
        return np.stack([Y_D - G_good @ u[:, 0, 0], Y_D - G_bad @ u[:, 1, 0]], axis=1)[..., None]
    u = np.zeros((K, 2, 1))
    guard = ILCGuard.start(u)
    plain = np.zeros((K, 2, 1))
    norms, rejected = [], []
    for k in range(30):
        e = trial(u)
        score = np.sqrt(np.mean(e[..., 0] ** 2, axis=0))
        norms.append(score)
        u, guard, acc = ilc_guarded_update(prm, guard, u, e, score, np.ones(2, bool), k)
        rejected.append(~acc)
        ep = trial(plain)
        plain = ilc_update(prm, plain, ep, k)
        # the contracting episode never rejects and is plain ILC (another call path: a tolerance, not bits)
        assert acc[0]
        np.testing.assert_allclose(u[:, 0], plain[:, 0], rtol=0, atol=1e-12)
    norms, rejected = np.array(norms), np.array(rejected)
    assert rejected[:, 1].any() and guard.scale[1] < 1 and guard.scale[0] == 1
    # an accepted trial never exceeds 1.2 x the best before it; the last error is far below the first
    best = np.minimum.accumulate(np.where(rejected[:, 1], np.inf, norms[:, 1]))
    assert np.all(norms[1:, 1][~rejected[1:, 1]] <= 1.2 * best[:-1][~rejected[1:, 1]] + 1e-15)
    assert guard.best[1] < 0.2 * norms[0, 1]
    # plain ILC on the same plant ends worse than it started (it grows near Nyquist)
    plain_end = np.sqrt(np.mean((Y_D - G_bad @ plain[:, 1, 0]) ** 2))
    assert plain_end > norms[0, 1] and plain_end > 5 * guard.best[1]


def test_guarded_ilc_failed_trial_restarts_from_the_last_accepted_one():
    prm = ILCParams(gamma_p=0.8, dt=0.01, lead=1, q_cutoff=5.0)
    rng = np.random.default_rng(3)
    u0, e0, e1 = (rng.standard_normal((K, 3, 2)) for _ in range(3))
    g = ILCGuard.start(u0)
    u1, g, acc = ilc_guarded_update(prm, g, u0, e0, np.array([1.0, 1.0, 1.0]), np.ones(3, bool), 0)
    assert acc.all()
    np.testing.assert_allclose(u1, ilc_update(prm, u0, e0, 0), rtol=0, atol=1e-12)
    # trial 1: episode 0 fine, episode 1 failed (diverged), episode 2 grew by 1.5x > 1.2x
    u2, g, acc = ilc_guarded_update(prm, g, u1, e1, np.array([0.9, np.nan, 1.5]), np.array([True, False, True]), 1)
    assert acc.tolist() == [True, False, False]
    np.testing.assert_allclose(u2[:, 0], ilc_update(prm, u1, e1, 1)[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(u2[:, 1:], ilc_update(prm, u0, 0.5 * e0, 1)[:, 1:], rtol=0, atol=1e-12)
    assert g.scale.tolist() == [1.0, 0.5, 0.5] and g.best.tolist() == [0.9, 1.0, 1.0]
    with pytest.raises(InputError, match="reject_factor"):
        ilc_guarded_update(prm, g, u1, e1, np.ones(3), np.ones(3, bool), 1, reject_factor=0.5)
    with pytest.raises(InputError, match="score and ok"):
        ilc_guarded_update(prm, g, u1, e1, np.ones(2), np.ones(3, bool), 1)


def test_ilc_update_variable_gains_and_pd_term():
    e = np.linspace(0, 1, 11)[:, None, None] * np.ones((1, 2, 3))
    u = np.zeros_like(e)
    p = ILCParams(gamma_p=[2.0, 0.5], gamma_d=0.1, dt=0.1, lead=0)
    np.testing.assert_allclose(ilc_update(p, u, e, 0), 2.0 * e + 0.1 * 1.0, atol=1e-12)
    np.testing.assert_allclose(ilc_update(p, u, e, 5), 0.5 * e + 0.1 * 1.0, atol=1e-12)
    p2 = ILCParams(gamma_p=lambda k: 1.0 / (k + 1), dt=0.1, lead=1)
    out = ilc_update(p2, u, e, 1)
    np.testing.assert_allclose(out[:-1], 0.5 * e[1:], atol=1e-12)
    with pytest.raises(InputError):
        ilc_update(p, u, e[:5], 0)


def test_q_filter_passes_low_and_cuts_high():
    t = np.arange(1000) * 1e-3
    low, high = np.sin(2 * np.pi * 1 * t), np.sin(2 * np.pi * 200 * t)
    out = q_filter(np.stack([low, high], 1), 1e-3, 20.0)
    assert np.max(np.abs(out[100:-100, 0] - low[100:-100])) < 1e-3
    assert np.max(np.abs(out[100:-100, 1])) < 1e-3


def test_ilc_on_kinematic_arm_monotone():
    arm = load_zoo("elbow3")
    q0 = np.array([0.2, -0.3, 1.5])
    A = np.array([0.3, 0.2, -0.2])
    jref = joint_reference(fn=lambda t: (q0 + A * np.sin(2 * t[:, None]), 2 * A * np.cos(2 * t[:, None]),
                                         -4 * A * np.sin(2 * t[:, None])))
    plant = KinematicPlant(arm, time_constant=0.05)
    h, dt, dur = 0.01, 0.005, 1.5
    Kt = int(round(dur / h)) + 1
    a = np.exp(-h / 0.05)
    # Per joint the sampled servo is first order with pole a: ||I - G gamma|| < 1 for 0 < gamma < 2.
    assert ilc_contraction(first_order(a)[:Kt, :Kt], 1.0) < 1

    def trial(u):
        log = simulate(arm, "ilc_feedforward", ILCFeedforwardParams(u=u, period=h), jref, dur, q0=q0, plant=plant,
                       dt=dt, control_rate=1 / h, log_every=int(round(h / dt)))
        return log.error
    res = run_ilc(trial, np.zeros((Kt, 1, 3)), ILCParams(gamma_p=1.0, dt=h, lead=1), 6)
    n = res.norms[:, 0]
    assert np.all(np.diff(n) < 0), n
    assert n[-1] < 0.05 * n[0]


# ---------------------------------------------------------------------------
# iterative PD
# ---------------------------------------------------------------------------
def quad_eval(kp, td):
    w = (np.log(kp) - np.log(300.0)) ** 2 + (td - 1.0) ** 2
    return {"w_max": w, "mean_abs": 0.5 * w, "tag": np.stack([kp, td], 1)}


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), strategy=st.sampled_from(["cem", "random", "grid"]),
       batch=st.integers(1, 30))
def test_best_so_far_non_increasing_and_deterministic(seed, strategy, batch):
    prm = IterativePDParams(iterations=30, strategy=strategy, batch=batch, grid_shape=(6, 5),
                            space=SearchSpace(kp=(10.0, 1000.0), td=(0.0, 3.0)))
    r1 = iterative_pd(quad_eval, prm, np.random.default_rng(seed))
    r2 = iterative_pd(quad_eval, prm, np.random.default_rng(seed))
    assert np.all(np.diff(r1.best_w_max) <= 0)
    assert r1.best_w_max[-1] == r1.w_max.min()
    np.testing.assert_array_equal(r1.kp, r2.kp)
    np.testing.assert_array_equal(r1.td, r2.td)
    assert np.all((r1.kp >= 10 - 1e-9) & (r1.kp <= 1000 + 1e-9) & (r1.td >= 0) & (r1.td <= 3))
    np.testing.assert_array_equal(r1.extra["tag"][:, 0], r1.kp)
    assert np.all(np.diff(r1.time_s) >= 0)


def test_grid_covers_box_and_cem_improves_on_random():
    prm = IterativePDParams(iterations=30, strategy="grid", batch=30, grid_shape=(6, 5), grid_order="raster",
                            space=SearchSpace(kp=(10.0, 1000.0), td=(0.0, 3.0)))
    r = iterative_pd(quad_eval, prm, np.random.default_rng(0))
    assert set(np.round(r.td, 9)) == set(np.round(np.linspace(0, 3, 5), 9))
    np.testing.assert_allclose(sorted(set(np.round(r.kp, 6))), np.geomspace(10, 1000, 6), rtol=1e-6)
    wins = 0
    for s in range(10):
        c = iterative_pd(quad_eval, IterativePDParams(iterations=60, strategy="cem"), np.random.default_rng(s))
        u = iterative_pd(quad_eval, IterativePDParams(iterations=60, strategy="random"), np.random.default_rng(s))
        wins += c.best_w_max[-1] < u.best_w_max[-1]
    assert wins >= 7


def test_bad_settings_raise():
    with pytest.raises(InputError):
        iterative_pd(quad_eval, IterativePDParams(strategy="annealing"), np.random.default_rng(0))
    with pytest.raises(InputError):
        iterative_pd(quad_eval, IterativePDParams(strategy="grid", iterations=10), np.random.default_rng(0))
    with pytest.raises(InputError):
        iterative_pd(quad_eval, IterativePDParams(space=SearchSpace(kp=(0.0, 10.0))), np.random.default_rng(0))


def helix(t):
    z = np.zeros_like(t)
    return (np.stack([0.5 * np.sin(t), 0.5 * np.cos(t), 0.5 + 0.05 * t], -1),
            np.stack([0.5 * np.cos(t), -0.5 * np.sin(t), 0.05 + z], -1),
            np.stack([-0.5 * np.sin(t), -0.5 * np.cos(t), z], -1))


def test_batched_candidates_equal_one_by_one_on_arm():
    arm = load_zoo("elbow3")
    from armtrack.robot.ik import ik_elbow3
    q0 = ik_elbow3(arm, helix(np.array([0.0]))[0][0]).q[0]
    ev = simulate_evaluator(arm, "task_pd_clik", lambda kp, td: TaskPDParams(Kp=kp[:, None], Td=td[:, None],
                                                                             period=2e-3),
                            TaskReference(helix), 0.4, q0=q0, sample_times=np.arange(5) * 0.1,
                            plant=KinematicPlant(arm, time_constant=2e-3, vlim=np.full(3, np.inf)), dt=1e-3,
                            control_rate=500)
    kp, td = np.array([20.0, 200.0, 600.0, 5000.0]), np.array([0.0, 1.0, 2.0, 0.0])
    batch = ev(kp, td)
    # Kp h = 10 >> 2: the last candidate diverges and is marked, the others are unaffected.
    assert np.isinf(batch["w_max"][3])
    for i in range(3):
        one = ev(kp[i:i + 1], td[i:i + 1])
        assert one["w_max"][0] == pytest.approx(batch["w_max"][i], rel=1e-12, abs=1e-15)
        assert one["mean_abs"][0] == pytest.approx(batch["mean_abs"][i], rel=1e-12, abs=1e-15)
    # The NumPy loop gives the same numbers (the evaluator runs the fused loop).
    ev_np = simulate_evaluator(arm, "task_pd_clik", lambda kp, td: TaskPDParams(Kp=kp[:, None], Td=td[:, None],
                                                                                period=2e-3),
                               TaskReference(helix), 0.4, q0=q0, sample_times=np.arange(5) * 0.1,
                               plant=KinematicPlant(arm, time_constant=2e-3, vlim=np.full(3, np.inf)), dt=1e-3,
                               control_rate=500, fast=False)
    np.testing.assert_allclose(ev_np(kp[:3], td[:3])["w_max"], batch["w_max"][:3], rtol=1e-10)
