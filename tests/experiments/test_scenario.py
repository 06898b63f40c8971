"""Scenario files: validation with one clear message, resolved-scenario round trip,
`armtrack run` outputs, nothing written on error; hypothesis fuzzing of bad files."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings, strategies as st

from armtrack.errors import InputError
from armtrack.experiments.scenario import load_scenario_dict, run_scenario, validate_scenario

ROOT = Path(__file__).resolve().parents[2]

BASE = {
    "name": "t",
    "duration": 0.4,
    "robot": {"model": "planar2"},
    "reference": {"type": "circle", "space": "task", "params": {"center": [1.0, 0.5], "radius": 0.3}},
    "controller": {"type": "computed_torque", "params": {"Kp": [100.0, 100.0], "Kd": [20.0, 20.0]}},
    "output": {"log_every": 20},
}


def _write(tmp_path, d, name="s.toml"):
    f = tmp_path / name
    f.write_text(tomli_w.dumps(d))
    return f


def _mod(path, value):
    import copy
    d = copy.deepcopy(BASE)
    cur = d
    keys = path.split(".")
    for k in keys[:-1]:
        cur = cur.setdefault(k, {})
    if value is None:
        cur.pop(keys[-1], None)
    else:
        cur[keys[-1]] = value
    return d


BAD = [
    ("controller.params.Kp", [1.0, 2.0, 3.0], "controller.params.Kp", "expected 2 values for planar2, got 3"),
    ("controller.params.Kq", 3.0, "controller.params.Kq", "unknown key"),
    ("controller.type", "nope", "controller.type", "unknown controller"),
    ("robot.model", "nope", "robot.model", "unknown model"),
    ("duration", -1.0, "duration", "> 0"),
    ("duration", math.nan, "duration", "finite"),
    ("duration", 1e9, "duration", "<= 3600"),
    ("dt", "fast", "dt", "expected a number"),
    ("reference.type", "spiral", "reference.type", "unknown reference"),
    ("reference.params.radius", -1.0, "reference.params", "radius"),
    ("plant.type", "kinematic", "controller.type", "commands torques"),
    ("bogus", 1, "bogus", "unknown key"),
    ("controller", None, "controller", "missing required field"),
    ("controller.rate", -5.0, "controller.rate", "> 0"),
    ("episodes", 0, "episodes", ">= 1"),
    ("metrics.window", [5.0, 1.0], "metrics.window", "start < end"),
    ("initial.q0", [], "initial.q0", "non-empty"),
]


@pytest.mark.parametrize("path,value,where,msg", BAD)
def test_bad_scenario_one_clear_error(tmp_path, path, value, where, msg):
    f = _write(tmp_path, _mod(path, value))
    with pytest.raises(InputError) as ei:
        load_scenario_dict(f)
    s = str(ei.value)
    assert str(f) in s and where in s and msg in s, s


def test_run_writes_everything_and_resolved_scenario_reruns_identically(tmp_path):
    f = _write(tmp_path, BASE)
    out = tmp_path / "run1"
    m1 = run_scenario(f, out)
    for name in ("report.html", "metrics.json", "scenario.resolved.toml", "run/runlog.npz", "run/runlog.json"):
        assert (out / name).exists(), name
    assert json.loads((out / "metrics.json").read_text())["max_error"] == pytest.approx(m1["max_error"])
    # The resolved scenario validates to itself and reproduces the run bit for bit.
    r1 = load_scenario_dict(out / "scenario.resolved.toml")
    assert r1 == load_scenario_dict(f)
    m2 = run_scenario(out / "scenario.resolved.toml", tmp_path / "run2")
    assert m1 == m2
    a = np.load(out / "run/runlog.npz")
    b = np.load(tmp_path / "run2/run/runlog.npz")
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k])


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "armtrack.cli", *args], capture_output=True, text=True,
                          timeout=300, cwd=ROOT)


def test_cli_run_bad_file_exits_2_and_writes_nothing(tmp_path):
    f = _write(tmp_path, _mod("controller.params.Kp", [1.0, 2.0, 3.0]))
    out = tmp_path / "out"
    r = _cli("run", str(f), "--out", str(out), "-q")
    assert r.returncode == 2
    assert "controller.params.Kp: expected 2 values for planar2, got 3" in r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists()


def test_cli_run_missing_and_truncated_files(tmp_path):
    r = _cli("run", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o"), "-q")
    assert r.returncode == 2 and "file not found" in r.stderr
    f = tmp_path / "trunc.toml"
    f.write_text(tomli_w.dumps(BASE)[:57])
    r = _cli("run", str(f), "--out", str(tmp_path / "o"), "-q")
    assert r.returncode == 2 and "invalid TOML" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


def test_shipped_scenarios_validate():
    for f in sorted((ROOT / "scenarios").glob("*.toml")):
        if f.name.endswith("_cell.toml") or f.name.startswith("sweep_"):
            continue
        try:
            load_scenario_dict(f)
        except InputError as e:  # a shipped file must always be valid
            pytest.fail(f"{f.name}: {e}")


_values = st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=4), st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
                    st.just([]), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))
_paths = st.sampled_from(["name", "seed", "duration", "dt", "episodes", "robot.model", "robot.payload",
                          "plant.type", "plant.integrator", "plant.friction", "reference.type",
                          "reference.space", "reference.params.radius", "reference.params.center",
                          "controller.type", "controller.rate", "controller.model_scale",
                          "controller.params.Kp", "controller.params.Kd", "metrics.threshold",
                          "metrics.window", "output.log_every", "initial.q0", "initial.x0", "disturbances"])


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(path=_paths, value=_values)
def test_fuzzed_scenarios_are_valid_or_one_clear_error(path, value):
    try:
        d = _mod(path, value)
    except (TypeError, AttributeError):
        return
    try:
        validate_scenario(d, file="fuzz.toml")
    except InputError as e:
        assert "fuzz.toml" in str(e)


TRACK = {
    "name": "track", "duration": 1.0, "dt": 0.002,
    "robot": {"model": "aubo_i5"},
    "target": {"type": "figure8"},
    "camera": {"sigma_px": 0.0, "latency_frames": 0, "p_drop": 0.0},
    "estimator": {"type": "ukf", "q": 0.02},
    "controller": {"type": "computed_torque", "params": {"Kp": 400.0, "Kd": 40.0}},
    "output": {"log_every": 5},
}


def test_tracking_scenario_runs_and_round_trips(tmp_path):
    f = _write(tmp_path, TRACK)
    out = tmp_path / "run"
    m = run_scenario(f, out)
    assert m["estimator_rmse"] < 2e-3          # noise-free camera: the UKF recovers the target
    assert m["final_error"] < 0.05
    assert (out / "estimator_error.png").exists()
    r = load_scenario_dict(out / "scenario.resolved.toml")
    assert r == load_scenario_dict(f)
    m2 = run_scenario(out / "scenario.resolved.toml", tmp_path / "again")
    timing = {"compute_ms_per_frame"}                 # wall clock, not a result
    assert {k: v for k, v in m2.items() if k not in timing} == {k: v for k, v in m.items() if k not in timing}


def test_tracking_scenario_with_the_conditions_fields(tmp_path):
    """A scenario sets the new camera conditions and tracker fields, and they reach the run."""
    import copy
    d = copy.deepcopy(TRACK)
    d["camera"] = {"sigma_px": 0.5, "latency_frames": 1, "p_drop": 0.0, "noise": "student_t", "nu": 4.0,
                   "p_mismatch": 0.2, "mismatch_px": [3.0, 6.0], "occlusion_rate": 0.5, "occlusion_s": 0.2}
    d["estimator"] = {"type": "ukf", "motion": "singer", "q": 0.02, "tau": 2.0, "feedforward": "vel",
                      "blend": False, "initiation": "single"}
    from armtrack.experiments.build import build
    sc = build(load_scenario_dict(_write(tmp_path, d)), B=2)
    imp = sc.vision["setup"].imperfections
    assert (imp.noise, imp.nu, imp.p_mismatch, imp.mismatch_px) == ("student_t", 4.0, 0.2, (3.0, 6.0))
    assert (imp.occlusion_rate, imp.occlusion_s) == (0.5, 0.2)
    tr = sc.vision["track"]
    assert not tr.blend.any() and np.all(tr.qdd_ref == 0.0)          # blend off, first-order hold


@pytest.mark.parametrize("mod,where,msg", [
    ({"reference": {"type": "helix"}}, "reference", "exactly one"),
    ({"target": {"type": "spiral"}}, "target.type", "unknown target"),
    ({"estimator": {"type": "magic"}}, "estimator.type", "expected one of"),
    ({"camera": {"fps": -1.0}}, "camera.fps", "> 0"),
    ({"camera": {"p_drop": 2.0}}, "camera.p_drop", "<= 1"),
    ({"estimator": {"options": {"n_particles": 0}}}, "estimator.options.n_particles", ">= 1"),
    ({"camera": {"mismatch_px": [8.0, 2.0]}}, "camera.mismatch_px", "lo <= hi"),
    ({"camera": {"noise": "cauchy"}}, "camera.noise", "expected one of"),
    ({"camera": {"occlusion_s": 0.0}}, "camera.occlusion_s", "> 0"),
    ({"estimator": {"feedforward": "jerk"}}, "estimator.feedforward", "expected one of"),
    ({"estimator": {"type": "oracle"}}, "estimator.type", "expected one of"),
])
def test_bad_tracking_scenarios(tmp_path, mod, where, msg):
    import copy
    d = copy.deepcopy(TRACK)
    d.update(mod)
    f = _write(tmp_path, d)
    with pytest.raises(InputError) as ei:
        load_scenario_dict(f)
    assert where in str(ei.value) and msg in str(ei.value), str(ei.value)
