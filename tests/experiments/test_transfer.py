"""armtrack reproduce transfer (issue 17, part 2): the quick run through the CLI, the
leave-one-path-out provenance, the identified feedforward against the true inverse
dynamics, and the residual learner on a known function."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from armtrack.experiments import transfer_runs as TR

ENV = {**os.environ, "MPLBACKEND": "Agg"}


def _cli(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "armtrack.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=ENV)


@pytest.fixture(scope="module")
def quick_cli(tmp_path_factory):
    out = tmp_path_factory.mktemp("transfer")
    r = _cli("reproduce", "transfer", "--quick", "--out", out, "-q")
    return out / "transfer", r


def test_cli_quick_run_writes_results_report_and_figures(quick_cli):
    out, r = quick_cli
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Traceback" not in r.stderr
    doc = json.loads((out / "results.json").read_text())
    paths = doc["settings"]["paths"]
    assert paths == ["cosine", "helix", "figure8", "lissajous", "random_jerk"]
    S = doc["settings"]["seeds"]
    for p in paths:
        for row in "abcdo":
            s = doc["summary"][p][row]
            assert len(s["per_seed_tool"]) == S and np.all(np.isfinite(s["per_seed_tool"]))
            # mean and std are of the per-seed values
            assert np.isclose(s["tool_rmse_m"], np.mean(s["per_seed_tool"]))
            assert np.isclose(s["tool_rmse_m_std"], np.std(s["per_seed_tool"]))
        t = doc["targets"]["tool"][p]
        sm = doc["summary"][p]
        assert np.isclose(t["c"]["ratio_to_ilc"], sm["c"]["tool_rmse_m"] / sm["b"]["tool_rmse_m"])
        assert t["pass"] == (t["c"]["pass"] or t["d"]["pass"])
    assert doc["wall_time_s"] > 0 and doc["settings"]["quick"] is True
    assert all(doc["fused_loop"].values())
    html = (out / "report.html").read_text()
    imgs = re.findall(r'<img src="([^"]+)"', html)
    for name in ("fig_error_time.png", "fig_rmse_bars.png", "fig_ilc_convergence.png"):
        assert name in imgs
    for name in imgs:
        assert (out / name).is_file() and (out / name).stat().st_size > 1000


def test_no_fold_used_data_of_its_held_out_path(quick_cli):
    out, _ = quick_cli
    doc = json.loads((out / "results.json").read_text())
    S = doc["settings"]["seeds"]
    paths = doc["settings"]["paths"]
    assert len(doc["folds"]) == len(paths) * S
    for f in doc["folds"]:
        used = {(p, s) for p, s, _ in f["provenance"]}
        # exactly the other four paths, same seed, and their episodes (path-major layout)
        assert used == {(p, f["seed"]) for p in paths if p != f["held_out"]}
        assert {e for _, _, e in f["provenance"]} == {paths.index(p) * S + f["seed"] for p, _ in used}


def test_bad_reproduction_names_exit_2_and_all_is_the_seed_papers_only():
    from armtrack.experiments import reproduce as R
    r = _cli("reproduce", "nope", "--quick", "--out", "x")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert R.available() == ["seed000", "seed002", "seed003"]          # what `reproduce all` runs
    assert "transfer" in R.names() and "transfer" not in R.REPRODUCTIONS
    assert callable(R.get("transfer"))
    h = _cli("reproduce", "--help")
    assert h.returncode == 0 and "transfer" in h.stdout and "not part of `all`" in " ".join(h.stdout.split())


# ---------------------------------------------------------------------------
# Identification and provenance on short closed-loop records without measurement noise
# ---------------------------------------------------------------------------
CFG = TR.TransferConfig(duration_s=4.0, id_trim_s=0.7, sigma_q=0.0, rbf_centres=40, rbf_width_factors=(1.0,),
                        rbf_lambdas=(1e-2,))


@pytest.fixture(scope="module")
def closed_loop():
    """Joint references of the five paths (4 s, seed 0); feedback-only records on the mismatched arm and on
    an arm equal to the controller's model."""
    from armtrack.robot import dynamics as D
    arm = TR.make_arm(CFG)
    free = TR.Arm(arm.nominal, arm.nominal, D.inertials_of(arm.nominal))
    t = np.arange(CFG.steps + 1) * CFG.dt
    paths = {nm: TR.joint_path(arm.nominal, *TR.task_path(nm, t, 0, CFG)[0]) for nm in CFG.paths}
    ref = TR.table_reference(*(np.stack([paths[nm][i] for nm in CFG.paths], 1) for i in range(3)), CFG.dt)
    records = {}
    for key, a in (("mismatch", arm), ("free", free)):
        run = TR.run_rows(a, CFG, ref, np.zeros((1, 1, 6)), TR.episode_seeds(CFG, 0, range(5), [0]))
        records[key] = [TR.Record(nm, 0, i, run.q[:, i], run.tau[:, i]) for i, nm in enumerate(CFG.paths)]
    return {"mismatch": arm, "free": free}, paths, records


def test_a_fold_never_reads_its_held_out_path(closed_loop):
    arms, _, records = closed_loop
    arm, recs = arms["mismatch"], records["mismatch"]
    held = "helix"
    fm = TR.identify_fold(recs, held, 0, arm, CFG)
    assert held not in {p for p, _, _ in fm.provenance} and len(fm.provenance) == 4
    # Poisoning the held-out path's data changes nothing; removing it changes nothing either.
    bad = [dataclasses.replace(r, tau_meas=np.full_like(r.tau_meas, np.nan)) if r.path == held else r for r in recs]
    fm_bad = TR.identify_fold(bad, held, 0, arm, CFG)
    fm_without = TR.identify_fold([r for r in recs if r.path != held], held, 0, arm, CFG)
    assert np.array_equal(fm_bad.pi, fm.pi) and np.array_equal(fm_without.pi, fm.pi)
    # Records of another seed are never mixed in either.
    other = [dataclasses.replace(r, seed=1, tau_meas=np.full_like(r.tau_meas, np.nan)) for r in recs]
    assert np.array_equal(TR.identify_fold(recs + other, held, 0, arm, CFG).pi, fm.pi)


def _torques(arm, fm, q, qd, qdd):
    from armtrack.robot import dynamics as D
    u = TR.model_feedforward(arm, CFG, fm.pi, q, qd, qdd, observed=fm.observed)
    tau_nom = D.rnea(arm.nominal, q, qd, qdd)
    tau_true = D.rnea(arm.true, q, qd, qdd, inertials=arm.true_inertials, friction=True, smooth_eps=CFG.ff_coulomb_eps)
    return u, u + tau_nom, tau_true, tau_nom


@pytest.mark.parametrize("held", ["cosine", "lissajous", "random_jerk"])
def test_identified_feedforward_reproduces_the_true_inverse_dynamics(closed_loop, held):
    """Feedback-only records of the other four paths, signals as recorded (no measurement noise): on the
    held-out reference Y pi_hat equals rnea of the true arm (masses x 1.3, payload, friction) to within a
    few per cent of what the nominal model gets wrong."""
    arms, paths, records = closed_loop
    arm = arms["mismatch"]
    fm = TR.identify_fold(records["mismatch"], held, 0, arm, CFG, residual=False)
    u, tau_id, tau_true, tau_nom = _torques(arm, fm, *paths[held])
    sl = slice(700, -700)                            # the identification trims the filter ends too
    err = np.sqrt(np.mean((tau_id - tau_true)[sl] ** 2, axis=0))
    err_nom = np.sqrt(np.mean((tau_nom - tau_true)[sl] ** 2, axis=0))
    scale = np.sqrt(np.mean(tau_true[sl] ** 2, axis=0))
    assert np.all(err[:4] < 0.1 * err_nom[:4]), (err, err_nom)
    assert np.all(err[1:3] < 0.01 * scale[1:3]), (err, scale)
    # joint 5 never moves: its torque was never measured, and the feedforward leaves it to the nominal model
    assert not fm.observed[4] and fm.observed[[0, 1, 2, 3, 5]].all() and np.all(u[:, 4] == 0.0)


def test_feedforward_vanishes_on_a_mismatch_free_plant(closed_loop):
    """A plant equal to the controller's model: the identified correction to the nominal law is ~0 and
    Y pi_hat is the true (= nominal) inverse dynamics."""
    arms, paths, records = closed_loop
    arm = arms["free"]
    for held in ("figure8", "helix"):
        fm = TR.identify_fold(records["free"], held, 0, arm, CFG, residual=False)
        u, tau_id, tau_true, _ = _torques(arm, fm, *paths[held])
        assert np.max(np.abs(u[700:-700])) < 1e-3 * np.max(np.abs(tau_true))
        np.testing.assert_allclose(tau_id[700:-700], tau_true[700:-700], rtol=0, atol=1e-3 * np.abs(tau_true).max())


# ---------------------------------------------------------------------------
# The residual learner
# ---------------------------------------------------------------------------
def _f(X):
    return np.stack([np.sin(2 * X[:, 0]) + X[:, 1] * X[:, 2], np.cos(X[:, 0]) - 0.5 * X[:, 2]], axis=1)


def test_rbf_ridge_fits_a_known_function_and_vanishes_far_from_its_data():
    from armtrack.control.residual import fit_rbf_ridge
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, (3000, 3))
    R = _f(X) + 0.01 * rng.standard_normal((3000, 2))
    m = fit_rbf_ridge(X, R, n_centres=150, groups=rng.integers(0, 4, 3000), rng=np.random.default_rng(0))
    assert not m.is_zero
    Xt = rng.uniform(-0.9, 0.9, (2000, 3))
    err = m.predict(Xt) - _f(Xt)
    assert np.sqrt(np.mean(err ** 2)) < 0.05 * np.std(_f(Xt))
    far = np.full((5, 3), 25.0)
    assert np.max(np.abs(m.predict(far))) < 1e-8


def test_rbf_ridge_learns_next_to_nothing_from_pure_noise():
    """Cross-validation across spatially separated groups: on pure noise the chosen network is the zero
    function or one so damped that its output is a small fraction of the noise."""
    from armtrack.control.residual import fit_rbf_ridge
    rng = np.random.default_rng(4)
    X = rng.uniform(-1, 1, (1500, 4))
    groups = (X[:, 0] > 0).astype(int) + 2 * (X[:, 1] > 0)
    m = fit_rbf_ridge(X, rng.standard_normal((1500, 2)), n_centres=80, groups=groups,
                      rng=np.random.default_rng(0))
    assert np.sqrt(np.mean(m.predict(X) ** 2)) < 0.05
    zero = [c for c in m.cv["candidates"] if c["width_factor"] == "zero"][0]
    assert zero["score"] == 1.0                      # predicting nothing leaves exactly the targets' energy
