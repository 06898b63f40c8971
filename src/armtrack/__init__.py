"""armtrack: a workbench for trajectory tracking by serial robot manipulators.

The pipeline runs one way: robot model -> reference / target -> sensing ->
estimation -> control -> plant -> run log -> metrics, report, verification,
export.  Every numerical function takes a leading batch axis.

The stable entry points are reachable under short names::

    import armtrack as at

    robot = at.load("ur5")                           # a zoo name, a .toml or a .urdf file
    q = [0.0, -1.57, 1.57, 0.0, 0.0, 0.0]
    T = at.fkine(robot, q)                           # (4, 4) tool pose, m
    log = at.simulate(robot, "computed_torque", reference=at.constant_reference(q),
                      duration=0.5, q0=q)            # a RunLog: t (T,), q (T, B, n), ...

``armtrack.__all__`` lists them (a test pins the list).  They are imported
on first use (PEP 562), so ``import armtrack`` stays cheap: it loads neither
NumPy's companions nor Numba.  Modules whose name starts with an underscore
are private; a public name is deprecated (a :class:`DeprecationWarning` for
at least one minor release) before it is removed.
"""

__version__ = "0.1.0"

import os as _os

# Numba's OpenMP threading layer (the default where libgomp exists) keeps its
# worker threads spinning after each parallel region; on a 2-vCPU machine the
# spinning worker and the Python thread fight for the cores and every parallel
# call (a 512-step chunk of the fused loop, a particle-filter step) paid ~8 ms,
# B = 1 runs 7x slower than on one thread (measured: benchmarks/sim_families.py).
# Passive waiting costs a few microseconds per call instead.  A user's own
# setting wins; it must be set before libgomp starts, hence here.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from armtrack.errors import ArmtrackError, ModelError, SingularityError, UnreachableError  # noqa: E402,F401

#: Public name -> ``"module:attribute"`` it stands for, resolved on first access.
#: Module paths are strings (never imported here), so the package root stays a
#: foundation module that imports nothing above it (tests/test_layers.py).
_API = {
    # --- robot models
    "Link": "armtrack.robot.model:Link",
    "Robot": "armtrack.robot.model:Robot",
    "load": "armtrack.robot.io:get_model",
    "load_model": "armtrack.robot.io:load_model",
    "save_model": "armtrack.robot.io:save_model",
    "model_from_dict": "armtrack.robot.io:model_from_dict",
    "load_zoo": "armtrack.robot.io:load_zoo",
    "zoo_names": "armtrack.robot.io:zoo_names",
    "load_urdf": "armtrack.robot.urdf:load_urdf",
    "random_robot": "armtrack.robot.random_chain:random_robot",
    # --- kinematics
    "fkine": "armtrack.robot.kinematics:fkine",
    "fkine_all": "armtrack.robot.kinematics:fkine_all",
    "fkine_jacobian": "armtrack.robot.kinematics:fkine_jacobian",
    "jacobian": "armtrack.robot.kinematics:jacobian",
    "jacobian_dot": "armtrack.robot.kinematics:jacobian_dot",
    "analytic_jacobian": "armtrack.robot.kinematics:analytic_jacobian",
    "manipulability": "armtrack.robot.kinematics:manipulability",
    "condition_number": "armtrack.robot.kinematics:condition_number",
    "pose_error": "armtrack.robot.kinematics:pose_error",
    "rpy_from_R": "armtrack.robot.kinematics:rpy_from_R",
    "R_from_rpy": "armtrack.robot.kinematics:R_from_rpy",
    # --- inverse kinematics
    "IKResult": "armtrack.robot.ik:IKResult",
    "ik": "armtrack.robot.ik:ik",
    "ik_lm": "armtrack.robot.ik:ik_lm",
    "ik_analytic": "armtrack.robot.ik:ik_analytic",
    # --- dynamics
    "Inertials": "armtrack.robot.dynamics:Inertials",
    "inertials_of": "armtrack.robot.dynamics:inertials_of",
    "rnea": "armtrack.robot.dynamics:rnea",
    "mass_matrix": "armtrack.robot.dynamics:mass_matrix",
    "gravity_torque": "armtrack.robot.dynamics:gravity_torque",
    "bias_torque": "armtrack.robot.dynamics:bias_torque",
    "coriolis_matrix": "armtrack.robot.dynamics:coriolis_matrix",
    "friction_torque": "armtrack.robot.dynamics:friction_torque",
    "forward_dynamics": "armtrack.robot.dynamics:forward_dynamics",
    "task_space": "armtrack.robot.dynamics:task_space",
    # --- identification
    "regressor": "armtrack.robot.regressor:regressor",
    "base_parameters": "armtrack.robot.identification:base_parameters",
    "exciting_trajectory": "armtrack.robot.identification:exciting_trajectory",
    "identify": "armtrack.robot.identification:identify",
    "load_identify_spec": "armtrack.experiments.identify:load_identify_spec",
    "run_identification": "armtrack.experiments.identify:run_identification",
    # --- references, paths and targets
    "Reference": "armtrack.reference:Reference",
    "JointReference": "armtrack.reference:JointReference",
    "TaskReference": "armtrack.reference:TaskReference",
    "joint_reference": "armtrack.reference:joint_reference",
    "constant_reference": "armtrack.reference:constant_reference",
    "ik_reference": "armtrack.reference:ik_reference",
    "make_reference": "armtrack.trajectory:make_reference",
    "make_target": "armtrack.trajectory:make_target",
    # --- seeds and random streams
    "episode_streams": "armtrack.streams:episode_streams",
    # --- sensing
    "StereoRig": "armtrack.sensing.stereo:StereoRig",
    "stereo_rig": "armtrack.sensing.stereo:stereo_rig",
    "project_stereo": "armtrack.sensing.stereo:project_stereo",
    "triangulate": "armtrack.sensing.stereo:triangulate",
    # --- control
    "Controller": "armtrack.control.base:Controller",
    "ControllerShell": "armtrack.control.base:ControllerShell",
    "Measurement": "armtrack.control.base:Measurement",
    "gain": "armtrack.control.base:gain",
    "as_gain": "armtrack.control.base:as_gain",
    "register_controller": "armtrack.control.base:register",
    "get_controller": "armtrack.control.base:get_controller",
    "registered_controllers": "armtrack.control.base:registered_controllers",
    # --- estimation
    "ESTIMATORS": "armtrack.estimation.registry:ESTIMATORS",
    "get_estimator": "armtrack.estimation.registry:get_estimator",
    "make_estimator_params": "armtrack.estimation.registry:make_params",
    "Estimate": "armtrack.estimation.base:Estimate",
    "Estimator": "armtrack.estimation.base:Estimator",
    "run_filter": "armtrack.estimation.base:run_filter",
    "Tracker": "armtrack.estimation.tracker:Tracker",
    # --- simulation
    "simulate": "armtrack.sim.simulator:simulate",
    "EstimatorHook": "armtrack.sim.simulator:EstimatorHook",
    "RunLog": "armtrack.sim.runlog:RunLog",
    "RigidBodyPlant": "armtrack.sim.plants:RigidBodyPlant",
    "KinematicPlant": "armtrack.sim.plants:KinematicPlant",
    "PayloadStep": "armtrack.sim.disturbances:PayloadStep",
    "ForceStep": "armtrack.sim.disturbances:ForceStep",
    "ForceImpulse": "armtrack.sim.disturbances:ForceImpulse",
    "TorqueNoise": "armtrack.sim.disturbances:TorqueNoise",
    # --- scenarios, metrics, reproductions
    "ScenarioSpec": "armtrack.experiments.spec:ScenarioSpec",
    "load_scenario": "armtrack.experiments.schema:load_scenario",
    "parse_scenario": "armtrack.experiments.schema:parse_scenario",
    "scenario_to_toml": "armtrack.experiments.schema:scenario_to_toml",
    "simulate_scenario": "armtrack.experiments.build:simulate_scenario",
    "run_scenario": "armtrack.experiments.run:run_scenario",
    "metrics_of": "armtrack.experiments.metrics:metrics_of",
    "get_reproduction": "armtrack.experiments.reproduce:get",
    # --- sweeps
    "SweepSpec": "armtrack.experiments.sweep_spec:SweepSpec",
    "load_sweep": "armtrack.experiments.sweep_spec:load_sweep",
    "expand_sweep": "armtrack.experiments.sweep_spec:expand",
    "run_sweep": "armtrack.experiments.sweep:run_sweep",
    "start_engine": "armtrack.experiments.sweep:start_engine",
    # --- verification
    "Cell": "armtrack.verify.cell:Cell",
    "load_cell": "armtrack.verify.cell:load_cell",
    "JointTrajectory": "armtrack.verify.trajectory_io:JointTrajectory",
    "read_trajectory": "armtrack.verify.trajectory_io:read_trajectory",
    "Status": "armtrack.verify.checks:Status",
    "Verification": "armtrack.verify.checks:Verification",
    "verify_trajectory": "armtrack.verify.checks:verify",
    "run_verify": "armtrack.verify.commands:run_verify",
    # --- export
    "to_urscript": "armtrack.export.urscript:to_urscript",
    "to_rapid": "armtrack.export.rapid:to_rapid",
    "to_krl": "armtrack.export.krl:to_krl",
    "to_csv": "armtrack.export.csv:to_csv",
    # --- errors
    "ArmtrackError": "armtrack.errors:ArmtrackError",
    "InputError": "armtrack.errors:InputError",
    "ModelError": "armtrack.errors:ModelError",
    "NumericalError": "armtrack.errors:NumericalError",
    "SingularityError": "armtrack.errors:SingularityError",
    "UnreachableError": "armtrack.errors:UnreachableError",
    "DivergenceError": "armtrack.errors:DivergenceError",
}

#: Deprecated public name -> (its replacement, the version that removes it).
#: The replacement is a public name (a key of ``_API``) or a ``"module:attribute"``
#: path; accessing the old name warns with a DeprecationWarning and returns it.
_DEPRECATED: dict[str, tuple[str, str]] = {}

#: Subpackages and public modules reachable as attributes (``at.verify.load_cell``),
#: imported on first access like the names above.  Not in ``__all__``.
_SUBMODULES = ("control", "errors", "estimation", "experiments", "export", "fileio", "reference", "report",
               "robot", "sensing", "sim", "streams", "trajectory", "verify")

__all__ = sorted(_API)


def _resolve(target: str):
    import importlib

    module, _, attr = target.partition(":")
    obj = importlib.import_module(module)
    return getattr(obj, attr) if attr else obj


def __getattr__(name: str):
    if name in _API:
        value = _resolve(_API[name])
        globals()[name] = value            # later lookups skip this function
        return value
    if name in _DEPRECATED:
        new, removal = _DEPRECATED[name]
        import warnings

        shown = f"armtrack.{new}" if new in _API else new
        warnings.warn(f"armtrack.{name} is deprecated and will be removed in armtrack {removal}; "
                      f"use {shown} instead", DeprecationWarning, stacklevel=2)
        return __getattr__(new) if new in _API else _resolve(new)     # never cached: it warns every time
    if name in _SUBMODULES:
        return _resolve(f"armtrack.{name}")
    raise AttributeError(f"module 'armtrack' has no attribute {name!r}")


def __dir__():
    return sorted({*globals(), *_API, *_DEPRECATED, *_SUBMODULES})
