"""Seed 002 reproduction: the contract of results.json / report.html, and its machinery."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from armtrack.experiments.reproduce import seed002 as S

CASE_FIELDS = ("name", "controller", "error_at_2s_m", "convergence_time_s", "payload_peak_error_m",
               "rms_error_6_10_m")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("seed002")
    calls = []
    res = S.run(out, quick=True, progress=lambda d, t, txt: calls.append((d, t, txt)))
    return out, res, calls


def test_results_json_contract(quick_run):
    out, res, calls = quick_run
    doc = json.loads((out / "results.json").read_text())
    assert doc["cases"] == json.loads(json.dumps(res["cases"]))
    names = {c["name"] for c in doc["cases"]}
    assert {"ct_exact", "ct_wrong", "rbf_wrong", "textbook_rbf"} <= names
    for c in doc["cases"]:
        for f in CASE_FIELDS:
            assert f in c
        assert c["controller"] in ("task_space_ct", "rbf_task_space")
        for f in ("error_at_2s_m", "payload_peak_error_m", "rms_error_6_10_m"):
            assert isinstance(c[f], float) and np.isfinite(c[f]) and c[f] >= 0
        assert c["convergence_time_s"] is None or 0 <= c["convergence_time_s"] <= 10
    assert "2 seconds" in doc["paper"]["claim"]
    comp = doc["comparison"]
    assert set(comp) >= {"title", "header", "rows", "notes"}
    assert all(len(r) == len(comp["header"]) for r in comp["rows"]) and comp["notes"]
    assert calls and calls[-1][0] == calls[-1][1] and all(d <= t for d, t, _ in calls)


def test_report_html_and_figures(quick_run):
    out, res, _ = quick_run
    html = (out / "report.html").read_text()
    imgs = re.findall(r'<img src="([^"]+)"', html)
    assert len(imgs) >= 5
    for name in imgs:
        assert (out / name).is_file() and (out / name).stat().st_size > 1000
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for stem in ("position_tracking", "velocity_tracking", "control_inputs", "xy_path", "error_norm"):
        assert f"{stem}.png" in imgs


def test_physics_of_the_results(quick_run):
    _, res, _ = quick_run
    c = {r["name"]: r for r in res["cases"]}
    # The unknown 0.5 kg tip load is a 4.9 N vertical force against Kp = 30 N/m.
    assert c["ct_exact"]["rms_error_6_10_m"] == pytest.approx(0.5 * 9.8 / 30, rel=0.15)
    # Adaptation removes most of the wrong-model error; the same law without it does not.
    assert c["rbf_wrong"]["rms_error_6_10_m"] < 0.3 * c["ct_wrong"]["rms_error_6_10_m"]
    assert c["rbf_wrong"]["rms_error_6_10_m"] < 0.3 * c["sl_fixed_wrong"]["rms_error_6_10_m"]


def test_readings_of_the_start_and_circle():
    from armtrack.robot.io import get_model
    rd = S._readings(get_model("planar2_liu"))
    # circle about (1, 1), radius 1: |x| > 2 where cos + sin > 1/2
    frac = (np.pi - 2 * np.arcsin(0.5 / np.sqrt(2))) / (2 * np.pi)
    assert rd["B_text_circle_centre_1_1_radius_1"]["fraction_of_circle_unreachable"] == pytest.approx(frac, abs=1e-3)
    assert abs(rd["C_start_at_centre_of_eq22_circle"]["det_J"]) < 1e-12


def test_tracking_metrics_on_a_known_signal():
    t = np.linspace(0, 10, 10001)
    err = np.exp(-t)                       # below 1 cm from ln 100 on
    err[(t >= 4) & (t < 5)] += 0.02        # a bump after the payload step
    m = S.tracking_metrics(t, err)
    assert m["convergence_time_s"] == pytest.approx(5.0, abs=1e-3)
    assert m["convergence_time_before_payload_s"] is None          # ln 100 = 4.6 s > 4 s
    assert m["error_at_2s_m"] == pytest.approx(np.exp(-2), rel=1e-6)
    assert m["payload_peak_error_m"] == pytest.approx(np.exp(-4) + 0.02, rel=1e-6)
    m2 = S.tracking_metrics(t, 0.5 * np.exp(-3 * t))
    assert m2["convergence_time_before_payload_s"] == pytest.approx(np.log(50) / 3, abs=1e-3)
    assert S.tracking_metrics(t, np.full_like(t, 0.02))["convergence_time_s"] is None


def test_stacked_references_and_per_episode_models_equal_separate_runs():
    """Seed 002 runs each family once over its episodes (stacked references, one model per episode)."""
    from armtrack.control.rbf import RBFTaskSpace, RBFTaskSpaceParams
    from armtrack.control.task_space import TaskSpaceCT, TaskSpaceCTParams, task_reference
    from armtrack.robot import dynamics as D
    from armtrack.robot.io import get_model
    from armtrack.sim.simulator import simulate
    robot = get_model("planar2_liu")
    fns = [S.circle(**S.PAPER_REF), S.circle(**S.TEXTBOOK_REF)]
    q0 = S._q0(robot, [S.START, S.START])
    base = D.inertials_of(robot)
    inr2 = base.scaled(np.array([[0.8, 0.8], [1.2, 1.2]]))
    for fam, prm in ((TaskSpaceCT, TaskSpaceCTParams()), (RBFTaskSpace, RBFTaskSpaceParams(Lam=1.0, use_model=True))):
        both = simulate(robot, fam, prm, task_reference(S._stack(fns)), 0.3, q0=q0, controller_inertials=inr2)
        for b, f in enumerate((0.8, 1.2)):
            one = simulate(robot, fam, prm, task_reference(fns[b]), 0.3, q0=q0[b], controller_inertials=base.scaled(f))
            # batched vs single episodes may take different code paths: rounding only
            np.testing.assert_allclose(both.q[:, b], one.q[:, 0], rtol=0, atol=1e-10)
