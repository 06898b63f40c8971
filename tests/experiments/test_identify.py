"""armtrack identify: the simulated identification experiment and its scenario file."""

import json

import numpy as np
import pytest

from armtrack.errors import InputError
from armtrack.experiments.identify import load_identify_spec, run_identification

SHORT = """
[identify]
robot = "elbow3"
seed = 2
[truth]
mass_scale = [1.0, 1.2, 1.3]
payload_kg = 0.5
friction_scale = 1.0
[excitation]
harmonics = 3
period_s = 4.0
periods = 2
[measurement]
sigma_q_rad = 2e-5
sigma_tau_Nm = 0.05
[estimation]
cutoff_hz = 5.0
trim_s = 0.7
"""


def test_identified_model_predicts_held_out_torques_and_loads_like_any_model(tmp_path):
    from armtrack.robot import identification as ID
    from armtrack.robot import regressor as RG
    from armtrack.robot.io import load_model
    from armtrack.sim import constant_reference, simulate
    f = tmp_path / "id.toml"
    f.write_text(SHORT)
    res = run_identification(load_identify_spec(f), tmp_path / "out")
    for name in ("identified.toml", "results.json", "report.html", "heldout_torque.png", "base_errors.png"):
        assert (tmp_path / "out" / name).is_file(), name
    assert json.loads((tmp_path / "out" / "results.json").read_text())["n_base"] == res["n_base"] == 22
    rm = res["heldout_torque_rmse_Nm"]
    # The CAD model misses 20-30 % of the mass and the payload: the identified model does far better.
    assert np.all(np.array(rm["identified"]) < 0.2 * np.array(rm["prior (CAD) model"]))
    model = load_model(tmp_path / "out" / "identified.toml")
    pi = RG.pi_of(model)
    assert np.all(np.linalg.eigvalsh(ID.pseudo_inertia(pi.reshape(3, 13)[:, :10]))[:, 0] >= -1e-12)
    # Individual masses are not identifiable, their base combinations are: the identified
    # model's are far closer to the true arm's than the CAD model's.
    from armtrack.robot.io import load_zoo
    bp = ID.base_parameters(load_zoo("elbow3"), np.random.default_rng(2))
    truth = np.array(res["base_parameters"]["truth"])
    err = lambda m: np.linalg.norm(bp.project(RG.pi_of(m)) - truth)
    assert err(model) < 0.1 * err(load_zoo("elbow3"))
    log = simulate(model, "computed_torque", None, constant_reference(np.zeros(3)), 0.05, q0=np.zeros(3),
                   log_tool=False)
    assert np.all(np.isfinite(log.q))


@pytest.mark.parametrize("text,path", [
    ("[identify]\nrobot = 'nope'\n", "identify.robot"),
    ("[identify]\nseed = 1\n", "identify.robot"),
    ("[identify]\nrobot = 'elbow3'\n[truth]\nmass = 2\n", "truth.mass"),
    ("[identify]\nrobot = 'elbow3'\n[excitation]\nharmonics = 'five'\n", "excitation.harmonics"),
    ("[identify]\nrobot = 'elbow3'\n[excitation]\nperiod_s = 0.1\n", "excitation.period_s"),
    ("[identify]\nrobot = 'elbow3'\n[truth]\nmass_scale = [1, 2]\n", "truth.mass_scale"),
    ("[identify]\nrobot = 'elbow3'\n[estimation]\nweighting = 'magic'\n", "estimation.weighting"),
    ("[identify]\nrobot = 'elbow3'\n[estimation]\ncutoff_hz = 900.0\n", "estimation.cutoff_hz"),
    ("[identify]\nrobot = 'elbow3'\n[plant]\nx = 1\n", "plant"),
])
def test_bad_scenarios_name_the_field(tmp_path, text, path):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(InputError) as e:
        load_identify_spec(f)
    assert e.value.path == path and str(f) in str(e.value)


def test_cli_refuses_a_run_scenario_with_exit_2_and_no_traceback(tmp_path):
    import subprocess
    import sys
    from pathlib import Path
    scen = Path(__file__).resolve().parents[2] / "scenarios" / "ur5_circle.toml"
    p = subprocess.run([sys.executable, "-m", "armtrack.cli", "identify", str(scen), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and "unknown section" in p.stderr and "ur5_circle.toml" in p.stderr
    assert not (tmp_path / "o").exists()
