"""Scenario files: one TOML describes a whole experiment.

::

    name = "planar2 computed torque"
    seed = 0
    duration = 10.0            # s
    dt = 0.001                 # plant step, s
    episodes = 1               # B episodes simulated together

    [robot]
    model = "planar2_liu"      # zoo name, or a .toml / .urdf path relative to this file
    payload = 0.0              # kg at the tool from t = 0

    [plant]
    type = "rigid_body"        # or "kinematic" (armtrack.sim.PLANTS)
    integrator = "rk4"         # armtrack.sim.INTEGRATORS: "rk4", "semi_implicit_euler", "euler"
    friction = true
    saturate = true
    # kinematic only: command = "position", order = 1, time_constant = 0.05, wn = 30, zeta = 1

    [reference]
    type = "circle"            # armtrack.trajectory.REFERENCES: helix, circle, cosine, cubic_spline, ...
    space = "task"             # "task" (tool position, solved by IK for joint controllers) or "joint"
    params = { radius = 1.0, center = [0.0, 0.0], omega = 1.0 }

    [initial]                  # optional
    q0 = [0.0, 1.57]           # start configuration, or
    x0 = [1.0, 1.0, 0.0]       # a start tool position (IK, branch nearest to the reference's)
    ik_guess = [0.0, 1.0]      # task references: the IK branch nearest this is followed

    [controller]
    type = "task_space_ct"     # any registered controller
    rate = 1000.0              # Hz (default: every plant step)
    model_scale = 1.0          # controller's model = true masses x this (model mismatch)
    params = { Kp = [30.0, 30.0], Kd = [30.0, 30.0] }

    [[disturbances]]
    type = "payload_step"      # armtrack.sim.DISTURBANCES: payload_step, force_step, force_impulse, torque_noise
    t = 4.0
    mass = 0.5

    [metrics]
    threshold = 0.01           # m (task) or rad (joint): convergence band
    window = [6.0, 10.0]       # RMS window, s

    [output]
    log_every = 10

A vision-tracking scenario has ``[target]``, ``[camera]`` and ``[estimator]``
instead of ``[reference]`` (:mod:`armtrack.experiments.schema_tracking`).
Every valid name is read from the registry that resolves it; ``armtrack
schema`` prints every section, field, type, unit, default and valid name.

:func:`parse_scenario` turns the parsed TOML into a frozen, typed
:class:`~armtrack.experiments.spec.ScenarioSpec`; every error names the file,
the TOML path and what was expected, e.g. ``controller.params.Kp: expected 2
values for planar2_liu, got 3``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import numpy as np
import tomli_w

from armtrack.control.base import get_controller
from armtrack.errors import InputError
from armtrack.experiments.params import check_param, params_kwargs
from armtrack.experiments.schema_checks import (MAX_ABS, MAX_DURATION, MAX_STEPS, Checker, check_numbers, freeze,
                                                init_fields)
from armtrack.experiments.schema_tracking import parse_tracking
from armtrack.experiments.spec import (ControllerSpec, DisturbanceSpec, InitialSpec, MetricsSpec, OutputSpec,
                                       PlantSpec, ReferenceSpec, RobotSpec, ScenarioSpec, VerifySpec, names,
                                       toml_default)
from armtrack.fileio import describe as _tname
from armtrack.fileio import read_toml
from armtrack.sim.disturbances import DISTURBANCES
from armtrack.sim.plants import KinematicPlant

__all__ = ["parse_scenario", "validate_scenario", "load_scenario", "load_scenario_dict", "as_spec",
           "scenario_to_toml", "resolve_model", "ScenarioSpec", "MAX_DURATION", "MAX_STEPS", "MAX_ABS"]

#: Top-level keys of a scenario file.
_TOP = {f.name for f in dataclasses.fields(ScenarioSpec) if f.compare}


def _keys(cls) -> set:
    return {f.name for f in dataclasses.fields(cls)}


def resolve_model(spec: str, base_dir: Path | None):
    """The robot of ``[robot] model``: a zoo name, or a .toml / .urdf file relative to ``base_dir``."""
    from armtrack.robot.io import get_model
    if base_dir is not None and (spec.endswith(".toml") or spec.endswith(".urdf")) and not Path(spec).is_absolute():
        spec = str(base_dir / spec)
    return get_model(spec)


def parse_scenario(d: dict, file: str | None = None) -> ScenarioSpec:
    """Check a parsed scenario and return it typed, with defaults filled in.

    Parameters
    ----------
    d : dict
        The TOML data (not modified).
    file : str, optional
        The file it came from: named in errors; relative paths are relative to its folder.

    Raises
    ------
    InputError
        The first problem, with file and TOML path.
    """
    V = Checker(file)
    base_dir = Path(file).parent if file else None
    d = copy.deepcopy(d)
    V.table(d, "", _TOP, required=("robot", "controller", "duration"))
    if d.get("reference") is None:
        d.pop("reference", None)
    if ("reference" in d) == ("target" in d):
        raise V.err("reference", "give exactly one of [reference] (a trajectory to follow) or [target] "
                                 "(a moving target seen by the camera)")
    for k in ("camera", "estimator"):
        if k in d and "target" not in d:
            raise V.err(k, "only with a [target] (vision tracking)")
    top = {"name": V.string(d.get("name", Path(file).stem if file else "scenario"), "name")}
    if "description" in d:
        top["description"] = V.string(d["description"], "description")
    top["seed"] = V.num(d.get("seed", toml_default(ScenarioSpec, "seed")), "seed", lo=0, hi=2**63 - 1, integer=True)
    top["duration"] = V.num(d["duration"], "duration", lo=0, lo_open=True, hi=MAX_DURATION)
    # (>= 1 us: the run's log is then a valid trajectory for 'armtrack verify', whose finite
    # differences need samples at least 1e-6 s apart.)
    dt = V.at_least(V.num(d.get("dt", toml_default(ScenarioSpec, "dt")), "dt", lo=0, lo_open=True, hi=0.1), "dt",
                    1e-6, "s")
    top["dt"] = dt
    top["episodes"] = V.num(d.get("episodes", toml_default(ScenarioSpec, "episodes")), "episodes", lo=1,
                            hi=100_000, integer=True)
    steps = top["duration"] / dt * top["episodes"]
    if steps > MAX_STEPS:
        raise V.err("duration", f"duration / dt x episodes = {steps:.3g} plant steps exceeds the limit "
                                f"{MAX_STEPS:.3g}; shorten the run, raise dt or use fewer episodes")

    robot_spec, robot = _robot(V, d["robot"], base_dir)
    model, n = robot_spec.model, robot.n
    plant = _plant(V, d.get("plant", {}), robot, model)
    tracking = {}
    if "reference" in d:
        reference = _reference(V, d["reference"], base_dir, n, model)
    else:
        reference = None
        tracking = parse_tracking(V, d, robot)
    initial = _initial(V, d.get("initial", {}), n, model)
    controller = _controller(V, d["controller"], plant, dt, n, model)
    disturbances = _disturbances(V, d.get("disturbances", []), n, model)

    m = V.table(d.get("metrics", {}), "metrics", _keys(MetricsSpec))
    met = {"threshold": V.num(m.get("threshold", toml_default(MetricsSpec, "threshold")), "metrics.threshold",
                              lo=0, lo_open=True)}
    if "window" in m:
        w = V.vec(m["window"], "metrics.window", 2)
        if not 0 <= w[0] < w[1]:
            raise V.err("metrics.window", f"expected 0 <= start < end, got {w}")
        met["window"] = tuple(w)
    o = V.table(d.get("output", {}), "output", _keys(OutputSpec))
    output = OutputSpec(log_every=V.num(o.get("log_every", toml_default(OutputSpec, "log_every")),
                                        "output.log_every", lo=1, integer=True))
    verify = None
    if "verify" in d:
        vv = V.table(d["verify"], "verify", _keys(VerifySpec), required=("cell",))
        cell = V.string(vv["cell"], "verify.cell")
        _check_cell(V, cell, base_dir, n)
        verify = VerifySpec(cell=cell)
    return ScenarioSpec(**top, robot=robot_spec, plant=plant, reference=reference, **tracking, initial=initial,
                        controller=controller, disturbances=disturbances, metrics=MetricsSpec(**met),
                        output=output, verify=verify, file=file, robot_model=robot)


def _robot(V, r, base_dir):
    r = V.table(r, "robot", _keys(RobotSpec), required=("model",))
    model = V.string(r["model"], "robot.model")
    try:
        robot = resolve_model(model, base_dir)
    except InputError as e:
        if e.file is None:
            raise V.err("robot.model", e.detail) from None
        raise
    payload = V.num(r.get("payload", toml_default(RobotSpec, "payload")), "robot.payload", lo=0)
    return RobotSpec(model=model, payload=payload), robot


def _plant(V, p, robot, model) -> PlantSpec:
    p = V.table(p, "plant", _keys(PlantSpec))
    D = lambda k: p.get(k, toml_default(PlantSpec, k))   # noqa: E731
    pt = V.choice(D("type"), "plant.type", names("plant"))
    out = {"type": pt, "integrator": V.choice(D("integrator"), "plant.integrator", names("integrator"))}
    if pt == "rigid_body":
        for k in ("command", "order", "time_constant", "wn", "zeta"):
            if k in p:
                raise V.err(f"plant.{k}", "only for plant.type = 'kinematic'")
        if robot.closed_form is None and not robot.has_inertia:
            raise V.err("plant.type", f"model {model} has no inertial parameters; use plant.type = 'kinematic'")
        out["friction"] = V.boolean(D("friction"), "plant.friction")
        out["saturate"] = V.boolean(D("saturate"), "plant.saturate")
    else:
        for k in ("friction", "saturate"):
            if k in p:
                raise V.err(f"plant.{k}", "only for plant.type = 'rigid_body'")
        out["command"] = V.choice(D("command"), "plant.command", names("command"))
        out["order"] = V.num(D("order"), "plant.order", lo=0, hi=2, integer=True)
        orders = KinematicPlant.ORDERS[out["command"]]
        if out["order"] not in orders:
            raise V.err("plant.order", f"a {out['command']}-commanded servo has order {orders[0]} or {orders[1]}, "
                                       f"got {out['order']}")
        out["time_constant"] = V.num(D("time_constant"), "plant.time_constant", lo=0, lo_open=True)
        out["wn"] = V.num(D("wn"), "plant.wn", lo=0, lo_open=True)
        out["zeta"] = V.num(D("zeta"), "plant.zeta", lo=0)
    return PlantSpec(**out)


def _reference(V, ref, base_dir, n, model) -> ReferenceSpec:
    from armtrack import trajectory as TR
    ref = V.table(ref, "reference", _keys(ReferenceSpec), required=("type",))
    rtype = V.string(ref["type"], "reference.type")
    if rtype not in TR.REFERENCES:
        raise V.err("reference.type", f"unknown reference {rtype!r} (expected one of: {', '.join(names('reference'))})")
    space = V.choice(ref.get("space", toml_default(ReferenceSpec, "space")), "reference.space", names("space"))
    params = V.table(ref.get("params", {}), "reference.params", init_fields(TR.REFERENCES[rtype]))
    for k, v in params.items():
        if k == "columns" and isinstance(v, list):     # csv: value column names
            for i, x in enumerate(v):
                check_numbers(V, x, f"reference.params.{k}[{i}]", strings=True)
            continue
        check_numbers(V, v, f"reference.params.{k}", strings=k in ("path", "bc", "interpolation", "source"))
    params = copy.deepcopy(params)
    if "path" in params and base_dir is not None and not Path(params["path"]).is_absolute():
        params["path"] = str(base_dir / params["path"])
    try:
        obj = TR.make_reference(rtype, **params)
        k0 = obj.sample(np.array([0.0]))
    except InputError as e:
        raise V.err("reference.params", e.detail) from None
    except (TypeError, ValueError) as e:
        raise V.err("reference.params", str(e)) from None
    dim = np.asarray(k0.p).shape[-1]
    ok = dim in (2, 3) if space == "task" else dim == n
    if not ok:
        want = "2 (x, y in the base plane) or 3" if space == "task" else str(n)
        raise V.err("reference.params", f"a {space}-space reference for {model} needs {want} coordinates, "
                                        f"this one has {dim}")
    return ReferenceSpec(type=rtype, space=space, params=freeze(params))


def _initial(V, ini, n, model) -> InitialSpec:
    ini = V.table(ini, "initial", _keys(InitialSpec))
    out = {}
    if "q0" in ini and "x0" in ini:
        raise V.err("initial", "give q0 or x0, not both")
    if "q0" in ini:
        out["q0"] = V.vec(ini["q0"], "initial.q0", n, f" for {model}")
    if "qd0" in ini:
        out["qd0"] = V.vec(ini["qd0"], "initial.qd0", n, f" for {model}")
    if "x0" in ini:
        out["x0"] = V.vec(ini["x0"], "initial.x0", 3)
    if "ik_guess" in ini:
        out["ik_guess"] = V.vec(ini["ik_guess"], "initial.ik_guess", n, f" for {model}")
    return InitialSpec(**{k: tuple(v) for k, v in out.items()})


def _controller(V, c, plant: PlantSpec, dt, n, model) -> ControllerSpec:
    c = V.table(c, "controller", _keys(ControllerSpec), required=("type",))
    ctype = V.string(c["type"], "controller.type")
    if ctype not in names("controller"):
        raise V.err("controller.type", f"unknown controller {ctype!r} (expected one of: "
                                       f"{', '.join(names('controller'))})")
    fam = get_controller(ctype)
    P = fam.Params
    cparams = V.table(c.get("params", {}), "controller.params", {f.name for f in dataclasses.fields(P)})
    fields = {f.name: f for f in dataclasses.fields(P)}
    for k, v in cparams.items():
        check_param(V, P, fields[k], v, f"controller.params.{k}", n, model)
    try:
        P(**params_kwargs(P, cparams))
    except (TypeError, ValueError, InputError) as e:
        raise V.err("controller.params", str(getattr(e, "detail", e))) from None
    cmd_needed = fam.command_type
    plant_cmd = "torque" if plant.type == "rigid_body" else plant.command
    if cmd_needed != plant_cmd:
        raise V.err("controller.type", f"{ctype} commands {cmd_needed}s but a {plant.type} plant "
                                       f"takes {plant_cmd}s")
    out = {"type": ctype, "params": freeze(cparams),
           "model_scale": V.num(c.get("model_scale", toml_default(ControllerSpec, "model_scale")),
                                "controller.model_scale", lo=0, lo_open=True)}
    if "rate" in c:
        rate = V.at_least(V.num(c["rate"], "controller.rate", lo=0, lo_open=True, hi=1.0 / dt + 1e-9),
                          "controller.rate", 1.0 / MAX_DURATION, "Hz")
        k = round(1.0 / (rate * dt))
        if k < 1 or abs(k * rate * dt - 1.0) > 1e-9:
            raise V.err("controller.rate", f"{rate:g} Hz does not divide the plant rate {1 / dt:g} Hz "
                                           "(rates must be the plant rate / an integer)")
        out["rate"] = rate
    return ControllerSpec(**out)


def _disturbance_value(V, f, v, path, n, model):
    """One field of a disturbance, checked by its kind in :data:`armtrack.sim.DISTURBANCES`."""
    if f.kind == "wrench":
        return V.vec(v, path, 6)
    if f.kind == "vector3":
        return V.vec(v, path, 3)
    if f.kind == "per_joint" and isinstance(v, list):
        out = V.vec(v, path, n, f" for {model}")
        for j, x in enumerate(out):
            if x < 0:
                raise V.err(f"{path}[{j}]", f"expected a value >= 0, got {x}")
        return out
    if f.kind == "time_or_inf" and isinstance(v, float) and v == math.inf:
        return v
    return V.num(v, path, lo=0)


def _disturbances(V, dl, n, model) -> tuple:
    if not isinstance(dl, list):
        raise V.err("disturbances", f"expected an array of tables [[disturbances]], got {_tname(dl)}")
    out = []
    for i, e in enumerate(dl):
        pth = f"disturbances[{i}]"
        if not isinstance(e, dict) or "type" not in e:
            raise V.err(pth, "expected a table with a 'type'")
        kind = DISTURBANCES[V.choice(e["type"], f"{pth}.type", names("disturbance"))]
        V.table(e, pth, {"type", *(f.name for f in kind.fields)}, required=kind.required)
        vals = {k: _disturbance_value(V, kind.field(k), v, f"{pth}.{k}", n, model) for k, v in e.items()
                if k != "type"}
        out.append(DisturbanceSpec(type=kind.name, values=freeze(vals)))
    return tuple(out)


def _check_cell(V, cell: str, base_dir, n: int) -> None:
    """The [verify] cell file exists and is a valid cell for this robot -- checked before anything runs
    (a missing, unreadable or malformed cell would otherwise fail only after the simulation)."""
    from armtrack.errors import _short
    from armtrack.fileio import path_kind
    from armtrack.verify.cell import load_cell

    p = Path(cell) if base_dir is None or Path(cell).is_absolute() else Path(base_dir) / cell
    try:
        kind = path_kind(p)
    except InputError as e:
        raise V.err("verify.cell", e.detail) from None
    if kind != "file":
        raise V.err("verify.cell", (f"cell file not found: {_short(p)}" if kind is None else
                                    f"expected a cell TOML file, got a directory or a special file: {_short(p)}"))
    load_cell(p, n_joints=n)


# --------------------------------------------------------------- entry points
def validate_scenario(d: dict, file: str | None = None) -> dict:
    """Check a parsed scenario and return it with defaults filled in, as TOML data (a new dict).

    The dict form of :func:`parse_scenario` (``parse_scenario(d, file).to_dict()``): what
    ``scenario.resolved.toml`` holds and what sweeps override by dotted path.
    """
    return parse_scenario(d, file).to_dict()


def _absolute(sc: ScenarioSpec, path: Path) -> ScenarioSpec:
    """Relative model and cell paths made absolute, so the resolved scenario runs from anywhere."""
    model = sc.robot.model
    if (model.endswith(".toml") or model.endswith(".urdf")) and not Path(model).is_absolute():
        sc = dataclasses.replace(sc, robot=dataclasses.replace(sc.robot, model=str((path.parent / model).resolve())))
    if sc.verify is not None and not Path(sc.verify.cell).is_absolute():
        sc = dataclasses.replace(sc, verify=VerifySpec(cell=str((path.parent / sc.verify.cell).resolve())))
    return sc


def load_scenario(path) -> ScenarioSpec:
    """Read and check a scenario file: the typed scenario (defaults filled, paths absolute)."""
    path = Path(path)
    return _absolute(parse_scenario(read_toml(path), file=str(path)), path)


def load_scenario_dict(path) -> dict:
    """Read and validate a scenario file; returns the resolved dict (defaults filled, paths absolute)."""
    return load_scenario(path).to_dict()


def as_spec(spec) -> ScenarioSpec:
    """A ScenarioSpec as it is, or a scenario dict (resolved or not) checked into one."""
    if isinstance(spec, ScenarioSpec):
        return spec
    return parse_scenario(spec, file=None)


def scenario_to_toml(spec) -> str:
    """The resolved scenario as TOML text (``scenario.resolved.toml``)."""
    d = spec.to_dict() if isinstance(spec, ScenarioSpec) else spec

    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if x is not None}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v
    return tomli_w.dumps(clean(d))
