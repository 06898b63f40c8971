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
    type = "rigid_body"        # or "kinematic"
    integrator = "rk4"         # "rk4", "semi_implicit_euler", "euler"
    friction = true
    saturate = true
    # kinematic only: command = "position", order = 1, time_constant = 0.05, wn = 30, zeta = 1

    [reference]
    type = "circle"            # trajectory registry: helix, circle, cosine, cubic_spline, quintic_spline, csv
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
    type = "payload_step"      # payload_step, force_step, force_impulse, torque_noise
    t = 4.0
    mass = 0.5

    [metrics]
    threshold = 0.01           # m (task) or rad (joint): convergence band
    window = [6.0, 10.0]       # RMS window, s

    [output]
    log_every = 10

Every error names the file, the TOML path and what was expected, e.g.
``controller.params.Kp: expected 2 values for planar2_liu, got 3``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import tomli_w

from armtrack.errors import ArmtrackError, InputError
from armtrack.fileio import atomic_write_text, read_toml, describe as _tname

__all__ = ["load_scenario_dict", "validate_scenario", "build", "run_metrics", "run_scenario",
           "Scenario", "MAX_DURATION", "MAX_STEPS"]

MAX_DURATION = 3600.0          # s of simulated time in one scenario
MAX_STEPS = 5_000_000          # plant steps x episodes
MAX_ABS = 1e9                  # largest magnitude of any number without a bound of its own (SI units)


# --------------------------------------------------------------- validation
class _V:
    """Validation context: the file and the current TOML path."""

    def __init__(self, file):
        self.file = file

    def err(self, path, msg):
        return InputError(msg, file=self.file, path=path)

    def table(self, d, path, allowed, required=()):
        if not isinstance(d, dict):
            raise self.err(path, f"expected a table, got {_tname(d)}")
        for k in d:
            if k not in allowed:
                p = f"{path}.{k}" if path else k
                raise self.err(p, f"unknown key (expected one of: {', '.join(sorted(allowed))})")
        for k in required:
            if k not in d:
                raise self.err(f"{path}.{k}" if path else k, "missing required field")
        return d

    def num(self, v, path, lo=None, hi=None, lo_open=False, integer=False):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(path, f"expected a number, got {_tname(v)}")
        if integer and not isinstance(v, int):
            raise self.err(path, f"expected an integer, got {v!r}")
        try:
            x = float(v)
        except OverflowError:          # a TOML integer beyond any float
            raise self.err(path, f"expected a magnitude <= {MAX_ABS:g}, got an integer of {len(str(v))} digits") \
                from None
        if not math.isfinite(x):
            raise self.err(path, f"expected a finite number, got {v}")
        if lo is not None and (x <= lo if lo_open else x < lo):
            raise self.err(path, f"expected a value {'>' if lo_open else '>='} {lo:g}, got {v}")
        if hi is not None and x > hi:
            raise self.err(path, f"expected a value <= {hi:g}, got {v}")
        if hi is None and abs(x) > MAX_ABS:
            raise self.err(path, f"expected a magnitude <= {MAX_ABS:g} (SI units), got {v}")
        return int(v) if integer else x

    def at_least(self, x, path, least, unit):
        """``x`` (a positive number) is at least ``least``: smaller values are absurd and overflow."""
        if x < least:
            raise self.err(path, f"expected a value >= {least:g} ({unit}), got {x:g}")
        return x

    def choice(self, v, path, options):
        if v not in options:
            raise self.err(path, f"expected one of {', '.join(repr(o) for o in options)}, got {_tname(v)}")
        return v

    def string(self, v, path):
        if not isinstance(v, str) or not v:
            raise self.err(path, f"expected a non-empty string, got {_tname(v)}")
        return v

    def boolean(self, v, path):
        if not isinstance(v, bool):
            raise self.err(path, f"expected true or false, got {_tname(v)}")
        return v

    def vec(self, v, path, n=None, what=""):
        if not isinstance(v, list):
            raise self.err(path, f"expected an array of numbers, got {_tname(v)}")
        if len(v) == 0:
            raise self.err(path, "expected a non-empty array")
        if n is not None and len(v) != n:
            raise self.err(path, f"expected {n} values{what}, got {len(v)}")
        return [self.num(x, f"{path}[{i}]") for i, x in enumerate(v)]


_TOP = {"name", "description", "seed", "duration", "dt", "episodes", "robot", "plant", "reference", "initial",
        "controller", "disturbances", "metrics", "output", "verify", "target", "camera", "estimator"}
_EST_KINDS = ("gspf", "sir", "regularized", "auxiliary", "ukf", "ekf", "raw")
_DIST = {
    "payload_step": ({"type", "t", "mass", "com"}, ("t", "mass")),
    "force_step": ({"type", "t_on", "t_off", "wrench"}, ("t_on", "wrench")),
    "force_impulse": ({"type", "t", "impulse"}, ("t", "impulse")),
    "torque_noise": ({"type", "std", "t_on", "t_off"}, ("std",)),
}


def _resolve_model(spec: str, base_dir: Path | None):
    from armtrack.robot.io import get_model
    if base_dir is not None and (spec.endswith(".toml") or spec.endswith(".urdf")) and not Path(spec).is_absolute():
        spec = str(base_dir / spec)
    return get_model(spec)


def validate_scenario(d: dict, file: str | None = None) -> dict:
    """Check a parsed scenario and return it with defaults filled in (a new dict).

    Raises
    ------
    InputError
        The first problem, with file and TOML path.
    """
    V = _V(file)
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
    out = {"name": V.string(d.get("name", Path(file).stem if file else "scenario"), "name")}
    if "description" in d:
        out["description"] = V.string(d["description"], "description")
    out["seed"] = V.num(d.get("seed", 0), "seed", lo=0, hi=2**63 - 1, integer=True)
    out["duration"] = V.num(d["duration"], "duration", lo=0, lo_open=True, hi=MAX_DURATION)
    # (>= 1 us: the run's log is then a valid trajectory for 'armtrack verify', whose finite
    # differences need samples at least 1e-6 s apart.)
    out["dt"] = V.at_least(V.num(d.get("dt", 1e-3), "dt", lo=0, lo_open=True, hi=0.1), "dt", 1e-6, "s")
    out["episodes"] = V.num(d.get("episodes", 1), "episodes", lo=1, hi=100_000, integer=True)
    steps = out["duration"] / out["dt"] * out["episodes"]
    if steps > MAX_STEPS:
        raise V.err("duration", f"duration / dt x episodes = {steps:.3g} plant steps exceeds the limit "
                                f"{MAX_STEPS:.3g}; shorten the run, raise dt or use fewer episodes")

    # robot
    r = V.table(d["robot"], "robot", {"model", "payload"}, required=("model",))
    model = V.string(r["model"], "robot.model")
    try:
        robot = _resolve_model(model, base_dir)
    except InputError as e:
        if e.file is None:
            raise V.err("robot.model", e.detail) from None
        raise
    out["robot"] = {"model": model, "payload": V.num(r.get("payload", 0.0), "robot.payload", lo=0)}
    n = robot.n

    # plant
    p = V.table(d.get("plant", {}), "plant", {"type", "integrator", "friction", "saturate", "command", "order",
                                              "time_constant", "wn", "zeta"})
    pt = V.choice(p.get("type", "rigid_body"), "plant.type", ("rigid_body", "kinematic"))
    plant = {"type": pt, "integrator": V.choice(p.get("integrator", "rk4"), "plant.integrator",
                                                ("rk4", "semi_implicit_euler", "euler"))}
    if pt == "rigid_body":
        for k in ("command", "order", "time_constant", "wn", "zeta"):
            if k in p:
                raise V.err(f"plant.{k}", "only for plant.type = 'kinematic'")
        if robot.closed_form is None and not robot.has_inertia:
            raise V.err("plant.type", f"model {model} has no inertial parameters; use plant.type = 'kinematic'")
        plant["friction"] = V.boolean(p.get("friction", True), "plant.friction")
        plant["saturate"] = V.boolean(p.get("saturate", True), "plant.saturate")
    else:
        for k in ("friction", "saturate"):
            if k in p:
                raise V.err(f"plant.{k}", "only for plant.type = 'rigid_body'")
        plant["command"] = V.choice(p.get("command", "position"), "plant.command", ("position", "velocity"))
        plant["order"] = V.num(p.get("order", 1), "plant.order", lo=0, hi=2, integer=True)
        orders = {"position": (1, 2), "velocity": (0, 1)}[plant["command"]]
        if plant["order"] not in orders:
            raise V.err("plant.order", f"a {plant['command']}-commanded servo has order {orders[0]} or {orders[1]}, "
                                       f"got {plant['order']}")
        plant["time_constant"] = V.num(p.get("time_constant", 0.05), "plant.time_constant", lo=0, lo_open=True)
        plant["wn"] = V.num(p.get("wn", 30.0), "plant.wn", lo=0, lo_open=True)
        plant["zeta"] = V.num(p.get("zeta", 1.0), "plant.zeta", lo=0)
    out["plant"] = plant

    # reference or moving target
    if "reference" in d:
        ref = V.table(d["reference"], "reference", {"type", "space", "params"}, required=("type",))
        from armtrack import trajectory as TR
        rtype = V.string(ref["type"], "reference.type")
        if rtype not in TR.REFERENCES:
            raise V.err("reference.type", f"unknown reference {rtype!r} (expected one of: {', '.join(sorted(TR.REFERENCES))})")
        space = V.choice(ref.get("space", "task"), "reference.space", ("task", "joint"))
        params = V.table(ref.get("params", {}), "reference.params", _init_fields(TR.REFERENCES[rtype]))
        for k, v in params.items():
            if k == "columns" and isinstance(v, list):     # csv: value column names
                for i, x in enumerate(v):
                    _check_numbers(V, x, f"reference.params.{k}[{i}]", strings=True)
                continue
            _check_numbers(V, v, f"reference.params.{k}", strings=k in ("path", "bc", "interpolation", "source"))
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
        out["reference"] = {"type": rtype, "space": space, "params": params}


    else:
        out["reference"] = None
        out.update(_validate_tracking(V, d, robot, model))
    # initial state
    ini = V.table(d.get("initial", {}), "initial", {"q0", "qd0", "x0", "ik_guess"})
    init = {}
    if "q0" in ini and "x0" in ini:
        raise V.err("initial", "give q0 or x0, not both")
    if "q0" in ini:
        init["q0"] = V.vec(ini["q0"], "initial.q0", n, f" for {model}")
    if "qd0" in ini:
        init["qd0"] = V.vec(ini["qd0"], "initial.qd0", n, f" for {model}")
    if "x0" in ini:
        init["x0"] = V.vec(ini["x0"], "initial.x0", 3)
    if "ik_guess" in ini:
        init["ik_guess"] = V.vec(ini["ik_guess"], "initial.ik_guess", n, f" for {model}")
    out["initial"] = init

    # controller
    c = V.table(d["controller"], "controller", {"type", "rate", "params", "model_scale"}, required=("type",))
    from armtrack.control.base import get_controller, registered_controllers
    ctype = V.string(c["type"], "controller.type")
    if ctype not in registered_controllers():
        raise V.err("controller.type", f"unknown controller {ctype!r} (expected one of: "
                                       f"{', '.join(registered_controllers())})")
    fam = get_controller(ctype)
    cparams = V.table(c.get("params", {}), "controller.params", {f.name for f in dataclasses.fields(fam.Params)})
    fields = {f.name: f for f in dataclasses.fields(fam.Params)}
    for k, v in cparams.items():
        _check_param(V, fields[k], v, f"controller.params.{k}", n, model)
    try:
        fam.Params(**_params_for(fam, cparams))
    except (TypeError, ValueError, InputError) as e:
        raise V.err("controller.params", str(getattr(e, "detail", e))) from None
    cmd_needed = fam.command_type
    plant_cmd = "torque" if pt == "rigid_body" else plant["command"]
    if cmd_needed != plant_cmd:
        raise V.err("controller.type", f"{ctype} commands {cmd_needed}s but a {pt} plant "
                                       f"takes {plant_cmd}s")
    ctrl = {"type": ctype, "params": cparams,
            "model_scale": V.num(c.get("model_scale", 1.0), "controller.model_scale", lo=0, lo_open=True)}
    if "rate" in c:
        rate = V.at_least(V.num(c["rate"], "controller.rate", lo=0, lo_open=True, hi=1.0 / out["dt"] + 1e-9),
                          "controller.rate", 1.0 / MAX_DURATION, "Hz")
        k = round(1.0 / (rate * out["dt"]))
        if k < 1 or abs(k * rate * out["dt"] - 1.0) > 1e-9:
            raise V.err("controller.rate", f"{rate:g} Hz does not divide the plant rate {1 / out['dt']:g} Hz "
                                           "(rates must be the plant rate / an integer)")
        ctrl["rate"] = rate
    out["controller"] = ctrl

    # disturbances
    dl = d.get("disturbances", [])
    if not isinstance(dl, list):
        raise V.err("disturbances", f"expected an array of tables [[disturbances]], got {_tname(dl)}")
    dists = []
    for i, e in enumerate(dl):
        pth = f"disturbances[{i}]"
        if not isinstance(e, dict) or "type" not in e:
            raise V.err(pth, "expected a table with a 'type'")
        typ = V.choice(e["type"], f"{pth}.type", tuple(_DIST))
        allowed, req = _DIST[typ]
        V.table(e, pth, allowed, required=req)
        dd = {"type": typ}
        for k, v in e.items():
            if k == "type":
                continue
            if k in ("wrench", "impulse"):
                dd[k] = V.vec(v, f"{pth}.{k}", 6)
            elif k == "com":
                dd[k] = V.vec(v, f"{pth}.{k}", 3)
            elif k == "std" and isinstance(v, list):
                dd[k] = V.vec(v, f"{pth}.{k}", n, f" for {model}")
                for j, x in enumerate(dd[k]):
                    if x < 0:
                        raise V.err(f"{pth}.{k}[{j}]", f"expected a value >= 0, got {x}")
            elif k == "t_off":
                dd[k] = V.num(v, f"{pth}.{k}", lo=0) if not (isinstance(v, float) and v == math.inf) else v
            else:
                dd[k] = V.num(v, f"{pth}.{k}", lo=0)
        dists.append(dd)
    out["disturbances"] = dists

    m = V.table(d.get("metrics", {}), "metrics", {"threshold", "window"})
    met = {"threshold": V.num(m.get("threshold", 0.01), "metrics.threshold", lo=0, lo_open=True)}
    if "window" in m:
        w = V.vec(m["window"], "metrics.window", 2)
        if not 0 <= w[0] < w[1]:
            raise V.err("metrics.window", f"expected 0 <= start < end, got {w}")
        met["window"] = w
    out["metrics"] = met
    o = V.table(d.get("output", {}), "output", {"log_every"})
    out["output"] = {"log_every": V.num(o.get("log_every", 10), "output.log_every", lo=1, integer=True)}
    if "verify" in d:
        vv = V.table(d["verify"], "verify", {"cell"}, required=("cell",))
        cell = V.string(vv["cell"], "verify.cell")
        _check_cell(V, cell, base_dir, n)
        out["verify"] = {"cell": cell}
    return out


def _check_numbers(V, v, path, strings=False, depth=0):
    """A reference's or target's free-form parameter: a number, or an array (of arrays) of numbers, each
    finite with a magnitude <= MAX_ABS -- or, for ``strings`` fields (file path, options), a string."""
    if isinstance(v, str):
        if not strings:
            raise V.err(path, f"expected a number or an array of numbers, got {_tname(v)}")
        if not v:
            raise V.err(path, "expected a non-empty string")
        return
    if isinstance(v, list):
        if depth >= 2:
            raise V.err(path, "expected a number, an array or an array of arrays of numbers (nested too deeply)")
        if strings:
            raise V.err(path, f"expected a string, got {_tname(v)}")
        for i, x in enumerate(v):
            _check_numbers(V, x, f"{path}[{i}]", depth=depth + 1)
        return
    if strings:
        raise V.err(path, f"expected a string, got {_tname(v)}")
    V.num(v, path)


def _check_cell(V, cell: str, base_dir, n: int) -> None:
    """The [verify] cell file exists and is a valid cell for this robot -- checked before anything runs
    (a missing, unreadable or malformed cell would otherwise fail only after the simulation)."""
    from armtrack.fileio import path_kind
    from armtrack.verify.cell import load_cell

    p = Path(cell) if base_dir is None or Path(cell).is_absolute() else Path(base_dir) / cell
    try:
        kind = path_kind(p)
    except InputError as e:
        raise V.err("verify.cell", e.detail) from None
    if kind != "file":
        from armtrack.errors import _short
        raise V.err("verify.cell", (f"cell file not found: {_short(p)}" if kind is None else
                                    f"expected a cell TOML file, got a directory or a special file: {_short(p)}"))
    load_cell(p, n_joints=n)


def _validate_tracking(V, d, robot, model) -> dict:
    """[target], [camera], [estimator] of a vision-tracking scenario."""
    from armtrack import trajectory as TR
    tg = V.table(d["target"], "target", {"type", "params", "offset"}, required=("type",))
    ttype = V.string(tg["type"], "target.type")
    if ttype not in TR.TARGETS:
        raise V.err("target.type", f"unknown target {ttype!r} (expected one of: {', '.join(sorted(TR.TARGETS))})")
    tparams = V.table(tg.get("params", {}), "target.params", _init_fields(TR.TARGETS[ttype]))
    for k, v in tparams.items():
        _check_numbers(V, v, f"target.params.{k}")
    try:
        tobj = TR.make_target(ttype, **copy.deepcopy(tparams))
        if hasattr(tobj, "sample"):
            p0 = np.asarray(tobj.sample(np.array([0.0])).p)
            if p0.shape[-1] != 3 or p0.ndim != 2:
                raise InputError(f"expected an unbatched 3-D target, got shape {p0.shape}")
    except InputError as e:
        raise V.err("target.params", e.detail) from None
    except (TypeError, ValueError) as e:
        raise V.err("target.params", str(e)) from None
    out = {"target": {"type": ttype, "params": copy.deepcopy(tparams),
                      "offset": V.vec(tg.get("offset", [0.0, 0.0, 0.0]), "target.offset", 3)}}
    cm = V.table(d.get("camera", {}), "camera", {"fps", "baseline", "sigma_px", "latency_frames", "p_drop",
                                                  "p_outlier", "quantize"})
    out["camera"] = {
        "fps": V.at_least(V.num(cm.get("fps", 30.0), "camera.fps", lo=0, lo_open=True, hi=1000.0), "camera.fps",
                          0.1, "frames per second"),
        "baseline": V.at_least(V.num(cm.get("baseline", 0.2), "camera.baseline", lo=0, lo_open=True, hi=10.0),
                               "camera.baseline", 1e-3, "m: the cameras must be apart"),
        "sigma_px": V.num(cm.get("sigma_px", 0.5), "camera.sigma_px", lo=0),
        "latency_frames": V.num(cm.get("latency_frames", 2), "camera.latency_frames", lo=0, hi=1000, integer=True),
        "p_drop": V.num(cm.get("p_drop", 0.02), "camera.p_drop", lo=0, hi=1),
        "p_outlier": V.num(cm.get("p_outlier", 0.0), "camera.p_outlier", lo=0, hi=1),
        "quantize": V.boolean(cm.get("quantize", False), "camera.quantize"),
    }
    es = V.table(d.get("estimator", {}), "estimator", {"type", "motion", "q", "predict", "extra_delay_s",
                                                        "robust", "options"})
    est = {"type": V.choice(es.get("type", "gspf"), "estimator.type", _EST_KINDS),
           "motion": V.choice(es.get("motion", "cv"), "estimator.motion", ("cv", "ca")),
           "q": V.num(es.get("q", 0.02), "estimator.q", lo=0),
           "predict": V.boolean(es.get("predict", True), "estimator.predict"),
           "extra_delay_s": V.num(es.get("extra_delay_s", 0.0), "estimator.extra_delay_s", lo=0, hi=10.0),
           "robust": V.choice(es.get("robust", "gaussian"), "estimator.robust", ("gaussian", "student_t", "mixture")),
           "options": {}}
    opts = V.table(es.get("options", {}), "estimator.options", {"n_particles", "n_components", "n_samples",
                                                                 "ess_threshold", "resampler"})
    for k, v in opts.items():
        if k == "resampler":
            est["options"][k] = V.choice(v, f"estimator.options.{k}", ("multinomial", "stratified", "systematic",
                                                                         "residual"))
        elif k == "ess_threshold":
            est["options"][k] = V.num(v, f"estimator.options.{k}", lo=0, hi=1)
        else:
            # (n_samples: a covariance needs at least two.)
            est["options"][k] = V.num(v, f"estimator.options.{k}", lo=2 if k == "n_samples" else 1, hi=1_000_000,
                                      integer=True)
    out["estimator"] = est
    return out


def _check_param(V, f, v, path, n, model):
    """Check the TOML type of one controller parameter against its Params field.

    The kind is read from the field's default and annotation: a boolean
    default takes true/false; a string default a string; a tuple default an
    array of numbers; a field with no default an array (of arrays) of numbers;
    a number -- or ``None`` for an optional number -- takes a number or, for
    fields typed ``object`` (gains), one number per joint.
    """
    d = f.default
    ann = str(f.type)
    if isinstance(d, bool):
        V.boolean(v, path)
    elif isinstance(d, str):
        V.string(v, path)
    elif isinstance(d, tuple):
        V.vec(v, path)
    elif d is dataclasses.MISSING:
        if not isinstance(v, list) or not v:
            raise V.err(path, f"expected a non-empty array of numbers, got {_tname(v)}")
        flat = v
        if isinstance(v[0], list):
            if not all(isinstance(r, list) and len(r) == len(v[0]) for r in v):
                raise V.err(path, "expected an array of equal-length arrays of numbers")
            flat = [x for r in v for x in r]
        for i, x in enumerate(flat):
            V.num(x, f"{path}[{i}]")
    elif isinstance(v, list):
        if ann != "object":
            raise V.err(path, f"expected a number, got {_tname(v)}")
        # A per-joint (or per-task-row, = n for non-redundant arms) gain.
        V.vec(v, path, n, f" for {model}")
    elif isinstance(v, bool) and d is not None and not isinstance(d, (int, float)):
        V.boolean(v, path)
    else:
        want = "a number or an array of numbers" if ann == "object" else "a number"
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise V.err(path, f"expected {want}, got {_tname(v)}")
        V.num(v, path)


def _init_fields(cls) -> set:
    if dataclasses.is_dataclass(cls):
        return {f.name for f in dataclasses.fields(cls) if f.init}
    import inspect
    return set(inspect.signature(cls).parameters) - {"self"}


def _params_for(fam, cparams: dict) -> dict:
    kw = {}
    for f in dataclasses.fields(fam.Params):
        if f.name in cparams:
            v = cparams[f.name]
            if isinstance(v, list):
                v = tuple(v) if isinstance(f.default, tuple) else np.asarray(v, float)
            kw[f.name] = v
    return kw


def load_scenario_dict(path) -> dict:
    """Read and validate a scenario file; returns the resolved dict (defaults filled, paths absolute)."""
    path = Path(path)
    raw = read_toml(path)
    sc = validate_scenario(raw, file=str(path))
    # Make relative paths absolute so the resolved scenario runs from anywhere.
    model = sc["robot"]["model"]
    if (model.endswith(".toml") or model.endswith(".urdf")) and not Path(model).is_absolute():
        sc["robot"]["model"] = str((path.parent / model).resolve())
    if "verify" in sc and not Path(sc["verify"]["cell"]).is_absolute():
        sc["verify"]["cell"] = str((path.parent / sc["verify"]["cell"]).resolve())
    return sc


# --------------------------------------------------------------- building
@dataclasses.dataclass
class Scenario:
    """A validated scenario turned into simulator inputs."""

    spec: dict
    robot: object
    family: type
    params: object
    reference: object
    task_ref: object
    q0: np.ndarray
    qd0: np.ndarray
    plant: object
    disturbances: list
    controller_inertials: object
    B: int
    vision: dict | None = None


class _Planar3:
    """A 2-D task reference lifted to 3-D (z = 0 in the base frame)."""

    def __init__(self, traj):
        self.traj = traj

    def sample(self, ts):
        from armtrack.trajectory import Kinematics
        k = self.traj.sample(ts)
        pad = [(0, 0)] * (np.ndim(k.p) - 1) + [(0, 1)]
        return Kinematics(np.pad(k.p, pad), np.pad(k.v, pad), np.pad(k.a, pad))


class _TaskReference:
    """Task-space reference with its IK image: fields for joint and task controllers.

    ``sample(ts)`` gives ``q_d, qd_d, qdd_d`` (K, 1, n) by continuous-branch IK
    and ``x_d`` (K, 1, 4, 4), ``xd_d``, ``xdd_d`` (K, 1, 6).
    """

    def __init__(self, robot, traj, q_start):
        self.robot, self.traj = robot, traj
        self.q_prev = np.asarray(q_start, float)

    def sample(self, ts):
        from armtrack.control.base import Reference
        from armtrack.robot import ik as IK
        from armtrack.robot.kinematics import fkine_jacobian, jacobian_dot

        ts = np.asarray(ts, float)
        k = self.traj.sample(ts)
        p, v, a = (np.asarray(x, float) for x in (k.p, k.v, k.a))
        K_ = len(ts)
        n = self.robot.n
        qs = _ik_path(self.robot, p, self.q_prev)
        self.q_prev = qs[-1]
        T, J = fkine_jacobian(self.robot, qs)
        Jp = J[:, :3, :]
        # Joint rates from the task rates (least squares for n != 3).
        qd = np.einsum("kij,kj->ki", np.linalg.pinv(Jp), v)
        Jd = jacobian_dot(self.robot, qs, qd)[:, :3, :]
        qdd = np.einsum("kij,kj->ki", np.linalg.pinv(Jp), a - np.einsum("kij,kj->ki", Jd, qd))
        X = np.tile(np.eye(4), (K_, 1, 1))
        X[:, :3, 3] = p
        xd = np.concatenate([v, np.zeros_like(v)], -1)
        xdd = np.concatenate([a, np.zeros_like(a)], -1)
        del IK
        return Reference(q_d=qs[:, None], qd_d=qd[:, None], qdd_d=qdd[:, None], x_d=X[:, None],
                         xd_d=xd[:, None], xdd_d=xdd[:, None])

    def __call__(self, t):
        r = self.sample(np.array([float(t)]))
        from armtrack.control.base import Reference
        return Reference(**{f.name: getattr(r, f.name)[0] for f in dataclasses.fields(r)
                            if getattr(r, f.name) is not None})


def _ik_path(robot, P, q_prev):
    """Continuous IK along positions P (K, 3) starting next to q_prev (n,).

    Closed forms are solved for all samples at once and the branch nearest
    the previous sample is kept (angles unwrapped, so the path never jumps
    by 2 pi); other chains use LM warm-started from the previous sample.
    An unreachable sample holds the previous configuration (the tracking
    error then shows it).
    """
    from armtrack.robot import ik as IK
    P = np.atleast_2d(np.asarray(P, float))
    K_ = P.shape[0]
    qs = np.empty((K_, robot.n))
    q = np.asarray(q_prev, float)
    try:
        res = IK.ik_analytic(robot, P)
    except InputError:
        res = None
    if res is not None:
        ok = res.residual < 1e-9
        for i in range(K_):
            if np.any(ok[i]):
                d = np.where(ok[i], np.abs(IK._wrap(res.q[i] - q)).max(-1), np.inf)
                q = q + IK._wrap(res.q[i, int(np.argmin(d))] - q)
            qs[i] = q
        return qs
    for i in range(K_):
        r = IK.ik_lm(robot, P[i:i + 1], q0=q[None], restarts=3, respect_limits=False)
        if r.residual[0] < 1e-6:
            q = r.q[0]
        qs[i] = q
    return qs


def _ik_near(robot, p, q_prev):
    """IK solution for position p nearest to q_prev."""
    return _ik_path(robot, np.asarray(p, float)[None], q_prev)[0]


def build(spec: dict, B: int | None = None) -> Scenario:
    """Turn a validated scenario into the simulator's inputs."""
    from armtrack import trajectory as TR
    from armtrack.control.base import get_controller
    from armtrack.sim import ForceImpulse, ForceStep, KinematicPlant, PayloadStep, RigidBodyPlant, TorqueNoise
    from armtrack.robot import dynamics as _dyn
    from armtrack.sim.reference import JointReference

    robot = _resolve_model(spec["robot"]["model"], None)
    B = spec["episodes"] if B is None else B
    fam = get_controller(spec["controller"]["type"])
    params = fam.Params(**_params_for(fam, spec["controller"]["params"]))
    r = spec["reference"]
    ini = spec["initial"]
    vision = None
    if r is None:
        reference, task_ref, q0, vision = _build_tracking(spec, robot, B)
        qd0 = np.asarray(ini.get("qd0", np.zeros(robot.n)), float)
        return _finish_build(spec, robot, fam, params, reference, task_ref, q0, qd0, B, vision)
    traj = TR.make_reference(r["type"], **r["params"])
    if r["space"] == "joint":
        def f(ts, _traj=traj):
            k = _traj.sample(ts)
            return (np.asarray(k.p)[:, None], np.asarray(k.v)[:, None], np.asarray(k.a)[:, None])
        reference = JointReference(f)
        task_ref = None
        q_ref0 = np.asarray(traj.sample(np.array([0.0])).p)[0]
    else:
        if np.asarray(traj.sample(np.array([0.0])).p).shape[-1] == 2:
            traj = _Planar3(traj)
        p0 = np.asarray(traj.sample(np.array([0.0])).p)[0]
        mid = 0.5 * (np.clip(robot.qlim[0], -np.pi, np.pi) + np.clip(robot.qlim[1], -np.pi, np.pi))
        guess = np.asarray(ini.get("ik_guess", ini.get("q0", mid)), float)
        q_ref0 = _ik_near(robot, p0, guess)
        reference = _TaskReference(robot, traj, q_ref0)
        task_ref = traj
    if "q0" in ini:
        q0 = np.asarray(ini["q0"], float)
    elif "x0" in ini:
        q0 = _ik_near(robot, np.asarray(ini["x0"], float), q_ref0)
    else:
        q0 = q_ref0
    qd0 = np.asarray(ini.get("qd0", np.zeros(robot.n)), float)
    return _finish_build(spec, robot, fam, params, reference, task_ref, q0, qd0, B, None)


def _finish_build(spec, robot, fam, params, reference, task_ref, q0, qd0, B, vision):
    from armtrack.sim import ForceImpulse, ForceStep, KinematicPlant, PayloadStep, RigidBodyPlant, TorqueNoise
    from armtrack.robot import dynamics as _dyn

    pl = spec["plant"]
    if pl["type"] == "rigid_body":
        plant = RigidBodyPlant(robot, friction=pl["friction"], saturate=pl["saturate"])
    else:
        plant = KinematicPlant(robot, command=pl["command"], order=pl["order"], time_constant=pl["time_constant"],
                               wn=pl["wn"], zeta=pl["zeta"])
    dists = []
    if spec["robot"]["payload"] > 0:
        dists.append(PayloadStep(0.0, spec["robot"]["payload"]))
    for e in spec["disturbances"]:
        t = e["type"]
        if t == "payload_step":
            dists.append(PayloadStep(e["t"], e["mass"], tuple(e.get("com", (0.0, 0.0, 0.0)))))
        elif t == "force_step":
            dists.append(ForceStep(e["t_on"], np.asarray(e["wrench"]), e.get("t_off", np.inf)))
        elif t == "force_impulse":
            dists.append(ForceImpulse(e["t"], np.asarray(e["impulse"])))
        elif t == "torque_noise":
            dists.append(TorqueNoise(np.asarray(e["std"], float), e.get("t_on", 0.0), e.get("t_off", np.inf)))
    ci = None
    scale = spec["controller"]["model_scale"]
    if scale != 1.0:
        ci = _dyn.inertials_of(robot).scaled(scale)
    return Scenario(spec, robot, fam, params, reference, task_ref, q0, qd0, plant, dists, ci, B, vision)


class _TargetTruth:
    """True target positions of each episode (T, B, 3), sampled once on a fine grid."""

    def __init__(self, spec, B):
        from armtrack import trajectory as TR
        self.obj = TR.make_target(spec["target"]["type"], **spec["target"]["params"])
        self.offset = np.asarray(spec["target"]["offset"], float)
        self.dt = spec["dt"]
        n = int(round(spec["duration"] / self.dt)) + 1
        self.t = np.arange(n) * self.dt
        if hasattr(self.obj, "sample"):
            p = np.asarray(self.obj.sample(self.t).p, float)
            self.p = np.repeat(p[:, None], B, axis=1)
        else:
            seeds = [spec["seed"] + b for b in range(B)]
            self.p = np.stack([np.asarray(self.obj.simulate(self.t, np.random.default_rng(
                np.random.SeedSequence([s, 7]))).p, float) for s in seeds], axis=1)

    def at(self, ts):
        k = np.clip(np.round(np.asarray(ts, float) / self.dt).astype(int), 0, len(self.t) - 1)
        return self.p[k]


def _build_tracking(spec, robot, B):
    """The vision side of a tracking scenario: the joint reference from the camera and estimator."""
    from armtrack.experiments.tracking import TrackerSpec, TrackingSetup, initial_configuration, run_vision_episodes
    from armtrack.sensing import Imperfections, stereo_rig

    cam, es, ini = spec["camera"], spec["estimator"], spec["initial"]
    truth = _TargetTruth(spec, B)
    offset = truth.offset
    if "q0" in ini:
        q0 = np.asarray(ini["q0"], float)
    else:
        x0 = np.asarray(ini.get("x0", truth.p[0, 0] + offset + np.array([0.0, 0.0, 0.15])), float)
        q0 = initial_configuration(robot, x0, q_seed=ini.get("ik_guess"))
    rig = stereo_rig(baseline=cam["baseline"], frame_rate=cam["fps"])
    imp = Imperfections(sigma_px=cam["sigma_px"], quantize=cam["quantize"], latency_frames=cam["latency_frames"],
                        p_drop=cam["p_drop"], p_outlier=cam["p_outlier"])
    setup = TrackingSetup(robot, rig, imp, spec["duration"], q0, offset=offset)
    tspec = TrackerSpec(name=es["type"], estimator=es["type"], motion=es["motion"], q=es["q"],
                        predict=es["predict"], extra_delay_s=es["extra_delay_s"], robust=es["robust"],
                        options=dict(es["options"]))
    p_capture = truth.at(setup.frame_times)
    track = run_vision_episodes(setup, tspec, p_capture, [spec["seed"] + b for b in range(B)])
    return track.reference(), None, q0, {"track": track, "truth": truth, "setup": setup}


def simulate_scenario(spec: dict, run_dir=None, B: int | None = None):
    """Build and simulate a validated scenario; returns (Scenario, RunLog)."""
    from armtrack.sim import simulate

    sc = build(spec, B)
    kw = {}
    if "rate" in spec["controller"]:
        kw["control_rate"] = spec["controller"]["rate"]
    log = simulate(sc.robot, sc.family, sc.params, sc.reference, spec["duration"], q0=sc.q0, qd0=sc.qd0,
                   B=sc.B, plant=sc.plant, dt=spec["dt"], integrator=spec["plant"]["integrator"],
                   disturbances=sc.disturbances, controller_inertials=sc.controller_inertials,
                   seed=spec["seed"], log_every=spec["output"]["log_every"], run_dir=run_dir, **kw)
    return sc, log


def error_series(sc: Scenario, log) -> tuple[np.ndarray, np.ndarray, str]:
    """Tracking error norm (T, B) and the per-axis errors, in metres (task / target) or rad (joint)."""
    if sc.vision is not None:
        tr = sc.vision["truth"]
        e = tr.at(log.t) + tr.offset - log.tool_pos
        return np.linalg.norm(e, axis=-1), e, "m"
    if sc.task_ref is not None:
        pd_ = np.asarray(sc.task_ref.sample(log.t).p)               # (T, 3)
        e = pd_[:, None, :] - log.tool_pos
        return np.linalg.norm(e, axis=-1), e, "m"
    e = log.error
    return np.linalg.norm(e, axis=-1), e, "rad"


def metrics_per_episode(sc: Scenario, log) -> list[dict]:
    """Scalar metrics of each episode of a run."""
    en, _, unit = error_series(sc, log)
    t = log.t
    thr = sc.spec["metrics"]["threshold"]
    w = sc.spec["metrics"].get("window")
    steps = [e for e in sc.spec["disturbances"] if e["type"] == "payload_step"]
    out = []
    for b in range(en.shape[1]):
        e = en[:, b]
        m = {"unit": unit, "rms_error": float(np.sqrt(np.mean(e**2))), "max_error": float(e.max()),
             "final_error": float(e[-1])}
        if w:
            sel = (t >= w[0]) & (t <= w[1])
            if sel.any():
                m["rms_error_window"] = float(np.sqrt(np.mean(e[sel] ** 2)))
        above = np.flatnonzero(e >= thr)
        if above.size == 0:
            m["convergence_time"] = 0.0
        elif above[-1] == len(t) - 1:
            m["convergence_time"] = None       # never settles within the run
        else:
            m["convergence_time"] = float(t[above[-1] + 1])
        if steps:
            sel = t >= steps[0]["t"]
            m["payload_peak_error"] = float(e[sel].max()) if sel.any() else None
        if sc.vision is not None:
            tk = sc.vision["track"]
            m["compute_ms_per_frame"] = float(1e3 * np.nanmean(tk.compute_s[:, b]))
            tt = np.asarray(tk.t)
            pe = tk.p_est[:, b]
            ok = np.all(np.isfinite(pe), axis=-1)
            if ok.any():
                truth = sc.vision["truth"].at(np.asarray(tk.t_capture)[ok])[:, b]
                m["estimator_rmse"] = float(np.sqrt(np.mean(np.sum((pe[ok] - truth) ** 2, axis=-1))))
            del tt
        out.append(m)
    return out


def metrics_of(sc: Scenario, log) -> dict:
    """Scalar metrics of a run: means over its episodes (``None`` if any episode never settles)."""
    per = metrics_per_episode(sc, log)
    if len(per) == 1:
        return per[0]
    out = {"unit": per[0]["unit"]}
    for k in per[0]:
        if k == "unit":
            continue
        vals = [p[k] for p in per]
        out[k] = None if any(v is None for v in vals) else float(np.mean(vals))
    return out


#: Disturbance fields that may differ between the episodes of one batched run
#: (the schedule takes a (B,) mass, a (B, n) std and (B, 6) wrenches), with
#: each episode's shape.  Times (t, t_on, t_off) are shared.
_DIST_FIELD = re.compile(r"disturbances\[(\d+)\]\.(mass|std|wrench|impulse)$")


def _batchable(path: str, value) -> bool:
    """Overrides that can vary across the episodes of one batched simulation:
    controller parameters, and payload masses, torque-noise levels and wrenches."""
    if not (path.startswith("controller.params.") or _DIST_FIELD.match(path)):
        return False
    if isinstance(value, bool):
        return False
    if isinstance(value, (int, float)):
        return True
    return isinstance(value, list) and value and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                     for x in value)


def run_metrics_batch(specs: list, overrides: list, progress=None) -> list:
    """Simulate runs that differ only in batchable overrides and seed as ONE batched simulation.

    Parameters
    ----------
    specs : list of resolved scenarios (identical but for ``overrides`` and ``seed``)
    overrides : list of dict
        Each run's overrides; every path is batchable (see :func:`_batchable`).
    progress : callable(fraction), optional
        Passed to :func:`armtrack.sim.simulate`.

    Returns
    -------
    list of metrics dicts, one per run, equal to running each alone (the
    per-episode seeds make a batch equal to single runs).
    """
    base = copy.deepcopy(specs[0])
    if base["episodes"] != 1 or base.get("reference") is None:
        return [run_metrics(s) for s in specs]
    Bn = len(specs)
    paths = sorted({p for o in overrides for p in o})
    sc = build(base, B=Bn)
    kw, dist = {}, {}
    first = len(sc.disturbances) - len(base["disturbances"])   # a robot.payload comes first
    for p in paths:
        m = _DIST_FIELD.match(p)
        if m:
            field = m.group(2)
            shape = {"mass": (), "std": (sc.robot.n,)}.get(field, (6,))
            dist.setdefault(first + int(m.group(1)), {})[field] = np.stack(
                [np.broadcast_to(np.asarray(o[p], float), shape) for o in overrides])
            continue
        field = p.split(".", 2)[2]
        vals = [np.atleast_1d(np.asarray(o[p], float)) for o in overrides]
        kw[field] = np.stack([np.broadcast_to(v, (max(len(x) for x in vals),)) for v in vals])
    params = dataclasses.replace(sc.params, **kw) if kw else sc.params
    events = [dataclasses.replace(ev, **dist[i]) if i in dist else ev for i, ev in enumerate(sc.disturbances)]
    from armtrack.sim import simulate
    ckw = {}
    if "rate" in base["controller"]:
        ckw["control_rate"] = base["controller"]["rate"]
    log = simulate(sc.robot, sc.family, params, sc.reference, base["duration"], q0=sc.q0, qd0=sc.qd0, B=Bn,
                   plant=sc.plant, dt=base["dt"], integrator=base["plant"]["integrator"],
                   disturbances=events, controller_inertials=sc.controller_inertials,
                   seed=[s["seed"] for s in specs], log_every=base["output"]["log_every"],
                   progress=progress, **ckw)
    return metrics_per_episode(sc, log)


def run_metrics(spec: dict) -> dict:
    """Sweep entry point: simulate a (resolved) scenario and return its metrics."""
    spec = validate_scenario(spec, file=None) if "plant" not in spec or "output" not in spec else spec
    sc, log = simulate_scenario(spec)
    return metrics_of(sc, log)


def scenario_to_toml(spec: dict) -> str:
    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if x is not None}
        if isinstance(v, list):
            return [clean(x) for x in v]
        if isinstance(v, float) and math.isinf(v):
            return v
        return v
    return tomli_w.dumps(clean(spec))


def run_scenario(path, out_dir, progress=None) -> dict:
    """``armtrack run``: validate, simulate, save the run, metrics, figures and report.

    Nothing is written when validation fails; the run directory appears only
    after the simulation succeeded.
    """
    from armtrack.experiments.run_report import write_run_report

    spec = load_scenario_dict(path)
    out = Path(out_dir)
    if progress:
        progress(0.1, 1.0, "simulating")
    try:
        sc, log = simulate_scenario(spec)
    except InputError as e:
        # Found only while building the run (an unreachable start, ...): still name the file.
        if e.file is None:
            raise InputError(e.detail, file=str(path), path=e.path) from None
        raise
    if progress:
        progress(0.7, 1.0, "writing")
    met = metrics_of(sc, log)
    log.save(out / "run")
    atomic_write_text(out / "scenario.resolved.toml", scenario_to_toml(spec))
    atomic_write_text(out / "metrics.json", json.dumps(met, indent=2, default=float))
    ver_doc, cellobj = None, None
    if "verify" in spec:
        if progress:
            progress(0.8, 1.0, "verifying")
        from armtrack.verify.cell import load_cell
        from armtrack.verify.commands import run_verify
        cellobj = load_cell(spec["verify"]["cell"], n_joints=sc.robot.n)
        _, ver_doc, _ = run_verify(out / "run", spec["robot"]["model"], spec["verify"]["cell"], out / "verify")
    from armtrack.report.replay import build_scene
    from armtrack.report.replay_html import write_html
    write_html(build_scene(log, sc.robot, cell=cellobj, verification=ver_doc), out / "replay.html",
               title=f"armtrack replay: {spec['name']}")
    write_run_report(out, sc, log, met, verification=ver_doc)
    if progress:
        progress(1.0, 1.0, "done")
    return met
