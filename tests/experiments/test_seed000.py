"""The seed 000 reproduction (quick mode): output contract, report, determinism."""

from __future__ import annotations

import json
import math
import re

import pytest

from armtrack.experiments.reproduce import get

FIELDS = ("rmse_m", "max_error_m", "tracking_time_s", "compute_ms_per_frame")


@pytest.fixture(scope="module")
def quick_runs(tmp_path_factory):
    run = get("seed000")
    d1, d2 = tmp_path_factory.mktemp("a") / "seed000", tmp_path_factory.mktemp("b") / "seed000"
    return run(d1, quick=True), d1, run(d2, quick=True), d2


def test_results_contract(quick_runs):
    res, d, _, _ = quick_runs
    doc = json.loads((d / "results.json").read_text())
    assert doc["seeds"] == res["seeds"] >= 2
    names = [m["name"] for m in doc["methods"]]
    for key in ("GSPF", "UKF", "ILC", "joint-angle", "adaptive robust", "ADRC"):
        assert any(key in n for n in names), key
    for m in doc["methods"]:
        for k in ("name", "estimator", "controller"):
            assert isinstance(m[k], str) and m[k]
        for f in FIELDS:
            assert math.isfinite(m[f]) and m[f] >= 0, (m["name"], f)
            assert math.isfinite(m[f + "_std"]) and m[f + "_std"] >= 0
        assert m["tracking_time_s"] <= doc["settings"]["duration_s"] + 1e-9
        assert m["max_error_m"] >= m["rmse_m"]
    p = doc["paper"]["tracking_time_s"]
    assert p["ours (PF)"] == 15.0
    assert [p[k] for k in ("[8] variable-gain ILC", "[9] joint-angle compensation",
                           "[10] adaptive robust control", "[11] ADRC (time-varying gain)")] == [30.0, 28.0, 25.0, 20.0]
    c = doc["comparison"]
    assert set(c) >= {"title", "header", "rows", "notes"}
    assert all(len(r) == len(c["header"]) for r in c["rows"]) and len(c["rows"]) == len(doc["methods"])
    assert set(doc["other_targets"]) == {"helix", "figure8", "lissajous", "singer"}
    # the ILC learning curve: one entry per trial, divergence and trial rejection counted per seed
    it = doc["ilc_trials"]
    assert [t["trial"] for t in it] == list(range(1, doc["settings"]["ilc"]["trials"] + 1))
    for t in it:
        assert 0 <= t["diverged_seeds"] <= t["rejected_seeds"] <= doc["seeds"]


def test_budget_bounds_and_conditions(quick_runs):
    """The error budget adds up, the bound rows bound, every condition has every estimator."""
    _, d, _, _ = quick_runs
    doc = json.loads((d / "results.json").read_text())
    bud = doc["budget"]
    keys = {m["key"] for m in doc["methods"]}
    assert {"oracle", "true_kf", "gspf", "sir", "ukf", "imm", "rbpf", "ilc"} <= keys <= set(bud)
    for k, b in bud.items():
        parts = [b[p]["rmse_m"] for p in ("estimate", "prediction", "reference", "servo")]
        # Minkowski: the RMSE of a sum of parts is at most the sum of their RMSEs (per episode, then averaged)
        assert b["total"]["rmse_m"] <= sum(parts) * (1 + 1e-9), k
        assert b["commanded"]["rmse_m"] <= (parts[0] + parts[1]) * (1 + 1e-9), k
    by = {m["key"]: m for m in doc["methods"]}
    # the oracle has no estimation error; its residual is prediction truncation and servo error only
    assert bud["oracle"]["estimate"]["rmse_m"] == 0.0
    assert by["oracle"]["rmse_m"] < 0.5e-3
    # the true-model KF beats every tracker that must learn the motion from the pixels
    for k in ("gspf", "sir", "ukf", "imm", "rbpf"):
        assert by["true_kf"]["rmse_m"] < by[k]["rmse_m"], k
    assert set(doc["model_choice"]["chosen"]) == {"gspf", "sir", "ukf", "imm", "rbpf"}
    cond = doc["conditions"]
    assert set(cond) == {"nominal", "outliers", "occlusion", "drops", "manoeuvre", "student_t"}
    for c in cond.values():
        assert {"gspf", "sir", "ukf", "imm", "rbpf"} <= set(c)
    for k, g in doc["goals"].items():
        assert set(g["meets"]) == {"control_share <= 1.3", "rmse <= 2.5 mm",
                                   "settled < 5 mm within 3 s in >= 95% of seeds"}


def test_report_images_exist(quick_runs):
    _, d, _, _ = quick_runs
    html = (d / "report.html").read_text()
    imgs = re.findall(r'<img src="([^"]+)"', html)
    for name in ("fig6_trajectory.png", "fig7_comparison.png", "fig8_tracking_time.png", "fig_estimator_error.png",
                 "fig_other_targets.png", "fig_error_budget.png", "fig_conditions.png"):
        assert name in imgs
    for name in imgs:
        assert (d / name).is_file() and (d / name).stat().st_size > 1000


def test_deterministic_under_seed(quick_runs):
    a, _, b, _ = quick_runs
    for ma, mb in zip(a["methods"] + a["ablations"], b["methods"] + b["ablations"]):
        for f in ("rmse_m", "max_error_m", "tracking_time_s"):
            assert ma[f] == mb[f], (ma["name"], f)
    assert a["estimators"] == b["estimators"]
