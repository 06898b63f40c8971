"""The basic CLI: version, models, fk, ik, and clean exit-2 errors."""

import subprocess
import sys

import numpy as np
import pytest

from armtrack.robot.io import load_zoo, zoo_names
from armtrack.robot.kinematics import fkine


def run(*args):
    return subprocess.run([sys.executable, "-m", "armtrack.cli", *args], capture_output=True, text=True,
                          timeout=120)


def test_version():
    r = run("--version")
    assert r.returncode == 0 and "0.1.0" in r.stdout


def test_models_lists_every_zoo_model():
    r = run("models")
    assert r.returncode == 0
    for name in zoo_names():
        assert name in r.stdout


def test_fk_prints_the_tool_pose():
    r = run("fk", "elbow3", "0.3", "0.2", "0.1")
    assert r.returncode == 0
    T = fkine(load_zoo("elbow3"), np.array([0.3, 0.2, 0.1]))
    line = next(x for x in r.stdout.splitlines() if x.startswith("position"))
    np.testing.assert_allclose([float(v) for v in line.split(":")[1].split()], T[:3, 3], atol=1e-9)


def test_ik_prints_every_closed_form_branch():
    r = run("ik", "planar2", "1.2", "0.5", "0")
    assert r.returncode == 0
    assert r.stdout.count("valid") >= 2 and "2 solution(s)" in r.stdout


def test_ik_numerical_six_dof_finds_several_solutions():
    r = run("ik", "ur5", "0.4", "0.1", "0.5", "3.14159", "0", "0", "--starts", "60")
    assert r.returncode == 0
    n = int(r.stdout.split(":")[1].split()[0])
    assert n >= 2


@pytest.mark.parametrize("args,needle", [
    (("fk", "no_such_model", "1"), "unknown model"),
    (("fk", "ur5", "1", "2"), "expected 6 joint values"),
    (("fk", "/tmp/does/not/exist.toml", "1"), "file not found"),
    (("ik", "ur5", "1", "2"), "expected 3"),
])
def test_bad_input_exits_2_without_traceback(args, needle):
    r = run(*args)
    assert r.returncode == 2
    assert needle in r.stderr
    assert "Traceback" not in r.stderr + r.stdout


def test_bad_model_file_names_file_and_field(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('name = "x"\nconvention = "dh"\n[[links]]\na = 1\nalpha = 0\nd = 0\nqlim = [1, -1]\n')
    r = run("fk", str(f), "0")
    assert r.returncode == 2
    assert "bad.toml" in r.stderr and "links[0].qlim" in r.stderr
    assert "Traceback" not in r.stderr
