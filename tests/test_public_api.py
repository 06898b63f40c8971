"""The public API: ``import armtrack as at`` and the short names in ``at.__all__``.

The list below is the contract.  Adding a name is a deliberate change of this
file; removing or renaming one goes through ``armtrack._DEPRECATED`` first (the
old name warns with a DeprecationWarning for at least one minor release).
"""

from __future__ import annotations

import importlib
import inspect
import subprocess
import sys
import warnings

import pytest

import armtrack

EXPECTED = [
    "ArmtrackError", "Cell", "Controller", "ControllerShell", "DivergenceError", "ESTIMATORS", "Estimate",
    "Estimator", "EstimatorHook", "ForceImpulse", "ForceStep", "IKResult", "Inertials", "InputError",
    "JointReference", "JointTrajectory", "KinematicPlant", "Link", "Measurement", "ModelError",
    "NumericalError", "PayloadStep", "R_from_rpy", "Reference", "RigidBodyPlant", "Robot", "RunLog",
    "ScenarioSpec", "SingularityError", "Status", "StereoRig", "SweepSpec", "TaskReference", "TorqueNoise",
    "Tracker", "UnreachableError", "Verification", "analytic_jacobian", "as_gain", "base_parameters",
    "bias_torque", "condition_number", "constant_reference", "coriolis_matrix", "episode_streams",
    "exciting_trajectory", "expand_sweep", "fkine", "fkine_all", "fkine_jacobian", "forward_dynamics",
    "friction_torque", "gain", "get_controller", "get_estimator", "get_reproduction", "gravity_torque",
    "identify", "ik", "ik_analytic", "ik_lm", "ik_reference", "inertials_of", "jacobian", "jacobian_dot",
    "joint_reference", "load", "load_cell", "load_identify_spec", "load_model", "load_scenario", "load_sweep",
    "load_urdf", "load_zoo", "make_estimator_params", "make_reference", "make_target", "manipulability",
    "mass_matrix", "metrics_of", "model_from_dict", "parse_scenario", "pose_error", "project_stereo",
    "random_robot", "read_trajectory", "register_controller", "registered_controllers", "regressor", "rnea",
    "rpy_from_R", "run_filter", "run_identification", "run_scenario", "run_sweep", "run_verify", "save_model",
    "scenario_to_toml", "simulate", "simulate_scenario", "start_engine", "stereo_rig", "task_space", "to_csv",
    "to_krl", "to_rapid", "to_urscript", "triangulate", "verify_trajectory", "zoo_names",
]



def test_all_is_pinned():
    assert EXPECTED == sorted(EXPECTED), "keep EXPECTED sorted"
    assert armtrack.__all__ == EXPECTED, (
        f"added: {sorted(set(armtrack.__all__) - set(EXPECTED))}, "
        f"removed: {sorted(set(EXPECTED) - set(armtrack.__all__))} (deprecate before removing)")


def test_the_required_entry_points_are_public():
    """What issue 18 names: models, kinematics, IK, dynamics, the loop, registries, scenarios, verify, export, sweeps."""
    for name in ("load", "Robot", "Link", "load_urdf", "fkine", "jacobian", "ik", "ik_lm", "ik_analytic", "rnea",
                 "mass_matrix", "forward_dynamics", "simulate", "RunLog", "get_controller", "registered_controllers",
                 "register_controller", "get_estimator", "ESTIMATORS", "load_scenario", "run_scenario",
                 "verify_trajectory", "to_urscript", "load_sweep", "run_sweep", "Reference", "TaskReference",
                 "JointReference", "joint_reference", "constant_reference", "ik_reference", "episode_streams",
                 "ArmtrackError", "InputError"):
        assert name in armtrack.__all__, name


@pytest.mark.parametrize("name", EXPECTED)
def test_every_name_resolves_to_its_table_entry(name):
    obj = getattr(armtrack, name)
    module, _, attr = armtrack._API[name].partition(":")
    assert obj is getattr(importlib.import_module(module), attr)
    assert name in dir(armtrack)


@pytest.mark.parametrize("name", EXPECTED)
def test_no_name_comes_from_a_private_module(name):
    module = armtrack._API[name].partition(":")[0]
    assert not any(p.startswith("_") for p in module.split(".")), armtrack._API[name]
    obj = getattr(armtrack, name)
    home = getattr(obj, "__module__", None) if (inspect.isclass(obj) or inspect.isfunction(obj)) else None
    if home is not None:
        assert not any(p.startswith("_") for p in home.split(".")), f"{name} is defined in {home}"


def test_public_names_do_not_shadow_subpackages():
    """``import armtrack.verify`` sets the attribute ``armtrack.verify``: a public name of that spelling would be lost."""
    import pkgutil

    subs = {m.name for m in pkgutil.iter_modules(armtrack.__path__)}
    assert not subs & set(armtrack.__all__)
    assert set(armtrack._SUBMODULES) <= subs


def test_submodules_are_reachable_as_attributes():
    assert armtrack.verify.load_cell is armtrack.load_cell
    assert armtrack.sim.simulate is armtrack.simulate


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        armtrack.not_a_name  # noqa: B018
    assert not hasattr(armtrack, "fkin")


def test_import_is_cheap():
    """``import armtrack`` resolves nothing: no Numba, SciPy or Matplotlib until a name is used."""
    code = ("import sys, armtrack\n"
            "heavy = [m for m in ('numba', 'scipy', 'matplotlib', 'click', 'armtrack.robot', 'armtrack.sim')\n"
            "         if m in sys.modules]\n"
            "print(','.join(heavy))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "", f"imported eagerly: {r.stdout.strip()}"
    # Using one name loads what it needs, and only that.
    code = "import sys, armtrack as at\nat.Link\nprint('numba' in sys.modules, 'matplotlib' in sys.modules)\n"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[1] == "False"


def test_deprecated_name_warns_and_still_works(monkeypatch):
    monkeypatch.setitem(armtrack._DEPRECATED, "forward_kinematics", ("fkine", "0.3.0"))
    monkeypatch.setitem(armtrack._DEPRECATED, "old_rnea", ("armtrack.robot.dynamics:rnea", "0.3.0"))
    with pytest.warns(DeprecationWarning, match=r"armtrack.forward_kinematics is deprecated.*0\.3\.0.*armtrack.fkine"):
        f = armtrack.forward_kinematics
    assert f is armtrack.fkine
    with pytest.warns(DeprecationWarning, match="old_rnea"):
        assert armtrack.old_rnea is armtrack.rnea
    # It warns on every access (it is never cached in the module namespace).
    with pytest.warns(DeprecationWarning):
        armtrack.forward_kinematics  # noqa: B018
    assert "forward_kinematics" not in vars(armtrack)
    assert "forward_kinematics" in dir(armtrack)


def test_deprecated_names_are_not_public_and_point_somewhere():
    for old, (new, removal) in armtrack._DEPRECATED.items():
        assert old not in armtrack.__all__, old
        assert new in armtrack._API or ":" in new, (old, new)
        assert removal.count(".") == 2, (old, removal)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            getattr(armtrack, old)


def test_version_is_the_package_version():
    from importlib.metadata import version

    assert armtrack.__version__ == version("armtrack")
