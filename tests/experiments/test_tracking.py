"""Tests of the closed-loop vision tracking pipeline (armtrack.experiments.tracking)."""

from __future__ import annotations

import numpy as np
import pytest

from armtrack.experiments.tracking import (Group, PassThrough, PassThroughParams, TrackerSpec, TrackingSetup,
                                           concat_tracks, episode_metrics, initial_configuration, predict_state,
                                           run_vision, simulate_groups, target_truth, tool_target_error,
                                           tracking_time)
from armtrack.robot.io import load_zoo
from armtrack.sensing import Imperfections, stereo_rig
from armtrack.trajectory import CosineTarget


@pytest.fixture(scope="module")
def robot():
    return load_zoo("aubo_i5")


@pytest.fixture(scope="module")
def rig():
    return stereo_rig()


def _rngs(B, stream):
    return ([np.random.default_rng([b, stream, 0]) for b in range(B)],
            [np.random.default_rng([b, stream, 1]) for b in range(B)])


def _truth(target, setup, t_log, B):
    pf = np.stack([target_truth(target, setup.frame_times)[0]] * B, 1)
    pl = np.stack([target_truth(target, t_log)[0]] * B, 1)
    return pf, pl


def _run(robot, rig, target, spec, imp, duration, start_offset, B=1, stream=0):
    p0 = target_truth(target, np.array([0.0, 1e-3]))[0][0]
    q0 = initial_configuration(robot, p0 + np.asarray(start_offset))
    setup = TrackingSetup(robot, rig, imp, duration, q0)
    t_log = np.round(np.arange(int(round(duration / 0.01)) + 1) * 0.01, 12)
    pf, pl = _truth(target, setup, t_log, B)
    tr = run_vision(setup, spec, pf, *_rngs(B, stream))
    log, _, _ = simulate_groups(setup, tr, [Group("servo", PassThrough, PassThroughParams(), np.arange(B))])
    return setup, tr, log, tool_target_error(log, pl)


def test_predict_state_closed_forms():
    x = np.array([[1.0, 2.0, 3.0, 0.1, -0.2, 0.3, 0.01, 0.02, -0.03]])
    p, v = predict_state("cv", x[:, :6], 0.5)
    np.testing.assert_allclose(p, [[1.05, 1.9, 3.15]], atol=1e-15)
    np.testing.assert_allclose(v, x[:, 3:6])
    p, v = predict_state("ca", x, 2.0)
    np.testing.assert_allclose(p, x[:, :3] + 2.0 * x[:, 3:6] + 2.0 * x[:, 6:9], atol=1e-15)
    np.testing.assert_allclose(v, x[:, 3:6] + 2.0 * x[:, 6:9], atol=1e-15)


def test_tracking_time_definition():
    t = np.arange(6.0)
    err = np.array([[9, 9], [1, 1], [9, 1], [1, 1], [1, 1], [1, 9.0]])
    tt = tracking_time(t, err, 5.0)
    assert tt[0] == 3.0 and np.isnan(tt[1])
    m = episode_metrics(t, err, 5.0, window_start=1.0)
    assert m["tracking_time_censored_s"][1] == 5.0 and list(m["settled"]) == [True, False]
    np.testing.assert_allclose(m["max_error_m"], [9.0, 9.0])
    assert np.isnan(tracking_time(t, err, 5.0, min_hold=2.5)[0])     # held for only 2 s before the end
    assert tracking_time(t, err, 5.0, min_hold=2.0)[0] == 3.0


def test_static_target_zero_noise_converges(robot, rig):
    """Zero noise, zero latency, static target: the tool ends on the target (error -> 0)."""
    target = CosineTarget(speed=0.0, amplitude=0.0)
    imp = Imperfections(sigma_px=0.0, latency_frames=0, p_drop=0.0)
    for est in ("raw", "ukf"):
        spec = TrackerSpec(est, est, predict=est != "raw", sigma_px=0.05, q=1e-6)
        _, tr, log, err = _run(robot, rig, target, spec, imp, 2.0, (0.03, -0.02, 0.08))
        assert err[0, 0] > 0.05                              # starts 9 cm away
        assert err[-1, 0] < 2e-4, (est, err[-1, 0])          # converged to the target
        assert np.all(err[log.t > 1.0, 0] < 1e-3)
        assert np.nanmax(tr.ik_residual) < 1e-7


def test_prediction_compensates_latency(robot, rig):
    """Constant-velocity target, 3 frames of latency: prediction cuts the lag error by far."""
    target = CosineTarget(speed=0.08, amplitude=0.0)          # straight line at 8 cm/s
    imp = Imperfections(sigma_px=0.2, latency_frames=3, p_drop=0.0)
    out = {}
    for pred in (True, False):
        spec = TrackerSpec("ukf", "ukf", predict=pred, q=0.002)
        _, _, log, err = _run(robot, rig, target, spec, imp, 3.0, (0.0, 0.0, 0.0))
        out[pred] = np.sqrt(np.mean(err[log.t >= 1.5, 0] ** 2))
    lag = 0.08 * (3 / 30)                                     # 8 mm of pure latency
    assert out[False] > 0.7 * lag
    assert out[True] < 0.4 * out[False], out


def test_pf_and_ukf_comparable_on_linear_gaussian_like_setting(robot, rig):
    """Small pixel noise and a slow target: the pixel model is nearly linear-Gaussian, so GSPF ~ UKF."""
    target = CosineTarget(speed=0.03, amplitude=0.0)
    imp = Imperfections(sigma_px=0.5, latency_frames=1, p_drop=0.0)
    setup = TrackingSetup(robot, rig, imp, 2.0, initial_configuration(robot, (0.45, -0.25, 0.2)))
    pf = np.stack([target_truth(target, setup.frame_times)[0]] * 4, 1)
    errs = {}
    for est, opts in (("gspf", dict(n_components=2, n_samples=300)), ("ukf", {})):
        tr = run_vision(setup, TrackerSpec(est, est, q=0.005, options=opts), pf, *_rngs(4, 0))
        k = np.round(np.nan_to_num(tr.t_capture) * rig.frame_rate).astype(int)
        e = np.linalg.norm(tr.p_est - pf[k], axis=-1)[tr.t >= 0.5]
        errs[est] = np.sqrt(np.mean(e ** 2))
    assert errs["gspf"] < 1.5 * errs["ukf"] and errs["ukf"] < 1.5 * errs["gspf"], errs
    assert errs["ukf"] < 2e-3


def test_determinism_and_batch_equals_single(robot, rig):
    target = CosineTarget()
    imp = Imperfections(sigma_px=0.5, latency_frames=2, p_drop=0.1)
    setup = TrackingSetup(robot, rig, imp, 0.5, initial_configuration(robot, (0.55, -0.25, 0.3)))
    pf = np.stack([target_truth(target, setup.frame_times)[0]] * 2, 1)
    spec = TrackerSpec("g", "gspf", options=dict(n_components=2, n_samples=50))
    a = run_vision(setup, spec, pf, *_rngs(2, 0))
    b = run_vision(setup, spec, pf, *_rngs(2, 0))
    np.testing.assert_array_equal(a.q_ref, b.q_ref)
    np.testing.assert_array_equal(a.p_est, b.p_est)
    single = concat_tracks([run_vision(setup, spec, pf[:, i:i + 1], [g1], [g2])
                            for i, (g1, g2) in enumerate(zip(*_rngs(2, 0)))])
    # Batch against single episodes is another code path (other BLAS / SIMD
    # sums), so last bits differ.  With the unique symmetric covariance root
    # no discrete choice remains, but a 50-sample importance update still
    # expands a difference about 2-3x per frame (measured: 1e-15 at frame 2,
    # 5e-8 rad at frame 15).  1e-6 rad (about 1 um at the tool) is far below
    # the estimator's own error (mm) and far above that growth.
    np.testing.assert_allclose(single.q_ref, a.q_ref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(single.p_est, a.p_est, rtol=0, atol=1e-6)
    c = run_vision(setup, spec, pf, *_rngs(2, 1))
    assert not np.allclose(np.nan_to_num(c.p_est), np.nan_to_num(a.p_est))


def test_unknown_estimator_lists_valid_names():
    from armtrack.errors import InputError
    with pytest.raises(InputError, match="valid"):
        TrackerSpec("x", "kalmanish")


@pytest.mark.parametrize("kind,opts", [("imm", {"p_switch": 0.3}), ("rbpf", {"p_switch": 0.3, "n_particles": 8})])
def test_mode_trackers_with_two_identical_modes_are_the_ekf_tracker(robot, rig, monkeypatch, kind, opts):
    """With both modes the same model the IMM's machinery (mixing, mode probabilities, combination) is exact,
    and every RBPF particle carries the same Kalman filter (Gaussian noise: one class): each must then equal
    the EKF tracker on the same pixels, step for step (other code paths), whatever the RBPF's draws."""
    target = CosineTarget()
    imp = Imperfections(sigma_px=0.5, latency_frames=2, p_drop=0.2)
    setup = TrackingSetup(robot, rig, imp, 1.0, initial_configuration(robot, (0.55, -0.25, 0.3)))
    pf = np.stack([target_truth(target, setup.frame_times)[0]] * 2, 1)
    from armtrack.estimation import constant_acceleration
    from armtrack.experiments import tracking_vision as TV
    ekf = run_vision(setup, TrackerSpec("e", "ekf", motion="ca", q=0.01), pf, *_rngs(2, 0))
    orig = TV._mode_models

    def same_modes(spec, rig_, mot, opts_):
        models, o = orig(spec, rig_, mot, opts_)
        return (constant_acceleration(rig_.dt, spec.q), models[1]), o
    monkeypatch.setattr(TV, "_mode_models", same_modes)
    two = run_vision(setup, TrackerSpec("m", kind, motion="ca", q=0.01, options=opts), pf, *_rngs(2, 0))
    np.testing.assert_allclose(two.p_est, ekf.p_est, rtol=0, atol=1e-9)
    np.testing.assert_allclose(two.q_ref, ekf.q_ref, rtol=0, atol=1e-8)


def test_imm_tracker_options_are_checked(robot, rig):
    from armtrack.errors import InputError
    from armtrack.experiments.tracking_vision import check_tracker
    with pytest.raises(InputError, match="motion must be ca or singer"):
        check_tracker(TrackerSpec("i", "imm", motion="cv"), rig, 0.5)
    with pytest.raises(InputError, match="p_switch"):
        check_tracker(TrackerSpec("i", "imm", motion="ca", options={"p_switch": 1.5}), rig, 0.5)
    with pytest.raises(InputError, match="RBPF tracker pairs a CV mode"):
        check_tracker(TrackerSpec("r", "rbpf", motion="cv"), rig, 0.5)
    with pytest.raises(InputError, match="valid options"):
        check_tracker(TrackerSpec("r", "rbpf", motion="ca", options={"n_components": 3}), rig, 0.5)


def test_a_filter_that_loses_the_target_restarts_its_track(robot, rig, monkeypatch):
    """A non-finite estimate (every particle weight zero) must not become NaN commands: the track is dropped,
    counted in ``lost``, and started again from two agreeing points."""
    import dataclasses as dc

    from armtrack.estimation import BootstrapPF
    target = CosineTarget()
    imp = Imperfections(sigma_px=0.5, latency_frames=2, p_drop=0.0)
    setup = TrackingSetup(robot, rig, imp, 3.0, initial_configuration(robot, (0.55, -0.25, 0.3)))
    pf = np.stack([target_truth(target, setup.frame_times)[0]] * 2, 1)
    real, calls = BootstrapPF.estimate, {"n": 0}

    def flaky(params, state):
        e = real(params, state)
        calls["n"] += 1
        if calls["n"] == 15:                     # episode 0 loses its target once
            mean = e.mean.copy()
            mean[0] = np.nan
            return dc.replace(e, mean=mean)
        return e
    monkeypatch.setattr(BootstrapPF, "estimate", staticmethod(flaky))
    tr = run_vision(setup, TrackerSpec("s", "sir", gate=False, max_misses=0, options=dict(n_particles=200)), pf,
                    *_rngs(2, 0))
    (k_lost,) = np.flatnonzero(tr.lost[:, 0])
    assert not tr.lost[:, 1].any()
    assert not tr.started[k_lost, 0] and tr.started[k_lost - 1, 0]
    again = k_lost + np.flatnonzero(tr.started[k_lost:, 0])[0]
    assert again - k_lost <= 3                       # two agreeing points, then running again
    assert np.all(np.isfinite(tr.p_cmd[again:, 0])) and np.all(np.isfinite(tr.q_ref))
    # a second after the restart, episode 0 tracks as well as episode 1, which never lost its target
    j = again + 30
    k = np.round(tr.t_capture[j:] * rig.frame_rate).astype(int)
    e = np.linalg.norm(tr.p_est[j:] - pf[k], axis=-1)
    rmse = np.sqrt(np.mean(e ** 2, axis=0))
    assert rmse[0] < 1.5 * rmse[1] + 1e-3, rmse


def test_a_track_the_measurements_keep_contradicting_is_deleted_and_restarted(robot, rig):
    """The target jumps 8 cm at frame 45 (a track gone wrong looks the same to the filter).  A particle filter
    with an outlier-mixture likelihood explains every later frame as an outlier and never recovers; with the
    gate-miss deletion (max_misses = 3) the track is deleted within 3 frames and restarts on the target."""
    target = CosineTarget()
    imp = Imperfections(sigma_px=0.5, latency_frames=2, p_drop=0.0)
    setup = TrackingSetup(robot, rig, imp, 3.0, initial_configuration(robot, (0.55, -0.25, 0.3)))
    pf = np.stack([target_truth(target, setup.frame_times)[0]] * 2, 1)
    pf[45:] += np.array([0.0, 0.08, 0.0])
    err = {}
    for m in (0, 3):
        spec = TrackerSpec("g", "gspf", q=0.002, robust="mixture", max_misses=m,
                           options=dict(n_components=3, n_samples=150, p_outlier=0.05))
        tr = run_vision(setup, spec, pf, *_rngs(2, 0))
        k = np.round(np.nan_to_num(tr.t_capture) * rig.frame_rate).astype(int)
        e = np.linalg.norm(tr.p_est - pf[k], axis=-1)[tr.t >= 2.0]
        err[m] = (np.sqrt(np.nanmean(e ** 2, axis=0)), tr)
    assert np.all(err[0][0] > 0.03), err[0][0]          # stuck: the jump is "an outlier" for ever
    assert np.all(err[3][0] < 0.005), err[3][0]         # deleted, restarted, tracking again
    lost = err[3][1].lost
    assert np.all((lost.sum(axis=0) >= 1) & (lost.sum(axis=0) <= 2)), lost.sum(axis=0)   # (a restart may need a retry)
    k_del = np.flatnonzero(lost[:, 0])[0]
    d_first = np.flatnonzero(np.isfinite(err[3][1].t_capture) & (np.round(np.nan_to_num(err[3][1].t_capture)
                                                                           * rig.frame_rate) >= 45))[0]
    assert 0 <= k_del - d_first <= 2                    # the third contradicting frame
    assert not err[0][1].lost.any()


def test_validation_gate_keeps_wrong_stereo_matches_out_of_a_gaussian_filter(robot, rig):
    """The UKF has no outlier model: under 5 % wrong stereo matches its validation gate (frames outside the
    chi-square(3) 0.999 gate are not used) must remove most of the damage, and cost nothing without outliers."""
    target = CosineTarget()
    setup0 = TrackingSetup(robot, rig, Imperfections(sigma_px=0.5, latency_frames=2), 4.0,
                           initial_configuration(robot, (0.55, -0.25, 0.3)))
    pf = np.stack([target_truth(target, setup0.frame_times)[0]] * 6, 1)
    rmse = {}
    for cond, imp in (("clean", Imperfections(sigma_px=0.5, latency_frames=2)),
                      ("outliers", Imperfections(sigma_px=0.5, latency_frames=2, p_mismatch=0.05,
                                                 mismatch_px=(4.0, 12.0)))):
        setup = TrackingSetup(robot, rig, imp, 4.0, setup0.q0)
        for gate in (False, True):
            tr = run_vision(setup, TrackerSpec("u", "ukf", motion="ca", q=0.003, gate=gate, max_misses=0), pf,
                            *_rngs(6, 0))
            k = np.round(np.nan_to_num(tr.t_capture) * rig.frame_rate).astype(int)
            e = np.linalg.norm(tr.p_est - pf[k], axis=-1)[tr.t >= 1.0]
            rmse[cond, gate] = float(np.sqrt(np.nanmean(e ** 2)))
    assert rmse["outliers", True] < 0.6 * rmse["outliers", False], rmse
    assert abs(rmse["clean", True] - rmse["clean", False]) < 0.05 * rmse["clean", False], rmse


def _figure8_with(estimator):
    from pathlib import Path

    from armtrack.experiments.schema import load_scenario_dict
    base = load_scenario_dict(Path(__file__).resolve().parents[2] / "scenarios" / "aubo_i5_figure8_target.toml")
    base["estimator"] = estimator
    return base


def _options_rejected(base, cases):
    """Each ``(options, error path, message)`` of ``cases`` is refused with that path and message."""
    import copy

    from armtrack.errors import InputError
    from armtrack.experiments.schema import validate_scenario
    for opts, where, msg in cases:
        d = copy.deepcopy(base)
        d["estimator"]["options"] = opts
        with pytest.raises(InputError, match=msg) as e:
            validate_scenario(d)
        assert e.value.path == where, (opts, e.value.path)


def test_imm_scenario_options_are_validated_with_the_file_path():
    import copy

    from armtrack.errors import InputError
    from armtrack.experiments.schema import validate_scenario
    base = _figure8_with({"type": "imm", "motion": "ca", "q": 0.01, "options": {"q_cv": 0.005, "p_switch": 0.05}})
    ok = validate_scenario(copy.deepcopy(base))
    assert ok["estimator"]["options"] == {"q_cv": 0.005, "p_switch": 0.05}
    _options_rejected(base, [({"p_switch": 0.0}, "estimator.options", "p_switch"),
                             ({"q_cv": -1.0}, "estimator.options.q_cv", ">= 0"),
                             ({"p_switch": 2.0}, "estimator.options.p_switch", "<= 1")])
    d = copy.deepcopy(base)
    d["estimator"] = {"type": "gspf", "options": {"q_cv": 0.005}}
    with pytest.raises(InputError, match="q_cv"):
        validate_scenario(d)


def test_rbpf_scenario_options_are_validated_with_the_file_path():
    import copy

    from armtrack.errors import InputError
    from armtrack.experiments.schema import validate_scenario
    base = _figure8_with({"type": "rbpf", "motion": "ca", "q": 0.01, "robust": "student_t",
                          "options": {"n_particles": 50, "scale_classes": 3, "p_switch": 0.05}})
    ok = validate_scenario(copy.deepcopy(base))
    assert ok["estimator"]["options"] == {"n_particles": 50, "scale_classes": 3, "p_switch": 0.05}
    _options_rejected(base, [({"n_particles": 0}, "estimator.options.n_particles", ">= 1"),
                             ({"scale_classes": 0}, "estimator.options.scale_classes", ">= 1"),
                             ({"p_switch": 0.0}, "estimator.options", "p_switch"),
                             ({"n_components": 3}, "estimator.options", "n_components")])
    d = copy.deepcopy(base)
    d["estimator"]["motion"] = "cv"
    with pytest.raises(InputError, match="RBPF tracker pairs a CV mode"):
        validate_scenario(d)
