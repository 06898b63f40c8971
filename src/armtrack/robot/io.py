"""Robot model files (TOML) and the zoo.

A model file::

    name = "ur5"
    convention = "dh"                 # or "mdh" (Craig)
    source = "where the numbers come from"
    angle_unit = "deg"                # optional; default "rad".  Applies to
                                      # alpha, theta, offset, revolute qlim,
                                      # vlim and alim, and base/tool rpy.
    gravity = [0.0, 0.0, -9.81]       # optional

    [base]                            # optional, same for [tool]
    xyz = [0, 0, 0]
    rpy = [0, 0, 0]                   # R = Rz(yaw) Ry(pitch) Rx(roll)
    # or: matrix = [[...4 numbers...], x4]   (exact; what save_model writes)

    [[links]]
    a = 0.0
    alpha = 90.0
    d = 0.089159
    joint = "revolute"                # optional, default revolute
    offset = 0.0                      # optional
    qlim = [-360, 360]
    vlim = 180.0                      # optional, default inf
    alim = ...                        # optional
    tlim = 150.0                      # optional (N m or N)
    mass = 3.7                        # optional, default 0
    com = [0, -0.02561, 0.00193]      # optional (m)
    inertia = [Ixx, Iyy, Izz, Ixy, Ixz, Iyz]   # or a 3x3 table, about the COM
    motor_inertia = 0.0
    viscous = 0.0
    coulomb = 0.0

    [dynamics]                        # optional closed form
    kind = "liu2link"
    P = [1.66, 0.42, 0.63, 3.75, 1.25]

Every error names the file, the TOML path and what was expected.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np
import tomli_w

from armtrack.errors import InputError, ModelError
from armtrack.fileio import atomic_write_text, read_toml, describe as _tname
from armtrack.robot.model import MAX_ABS, ClosedFormDynamics, Link, Robot

__all__ = ["load_model", "save_model", "model_from_dict", "model_to_dict", "zoo_names", "load_zoo",
           "get_model"]

_TOP_KEYS = {"name", "convention", "source", "angle_unit", "gravity", "base", "tool", "links",
             "dynamics", "notes"}
_LINK_KEYS = {"name", "a", "alpha", "d", "theta", "joint", "offset", "qlim", "vlim", "alim", "tlim",
              "mass", "com", "inertia", "motor_inertia", "viscous", "coulomb"}
_LINK_REQUIRED = ("a", "alpha", "d", "qlim")
_XFORM_KEYS = {"xyz", "rpy", "matrix"}
_NUM = (int, float)


def _num(v, path, file):
    if isinstance(v, bool) or not isinstance(v, _NUM):
        raise ModelError(f"expected a number, got {_tname(v)}", file=file, path=path)
    try:
        v = float(v)
    except OverflowError:              # a TOML integer beyond any float
        raise ModelError(f"expected a magnitude <= {MAX_ABS:g}, got an integer of {len(str(v))} digits",
                         file=file, path=path) from None
    if math.isnan(v):
        raise ModelError("expected a number, got NaN", file=file, path=path)
    if math.isfinite(v) and abs(v) > MAX_ABS:
        raise ModelError(f"expected a magnitude <= {MAX_ABS:g} (SI units), got {v:g}", file=file, path=path)
    return v


def _vec(v, k, path, file):
    if not isinstance(v, list) or len(v) != k:
        raise ModelError(f"expected an array of {k} numbers, got {_tname(v)}", file=file, path=path)
    return np.array([_num(x, f"{path}[{i}]", file) for i, x in enumerate(v)])


def _inertia(v, path, file):
    if isinstance(v, list) and len(v) == 6 and not any(isinstance(x, list) for x in v):
        ixx, iyy, izz, ixy, ixz, iyz = _vec(v, 6, path, file)
        return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    if isinstance(v, list) and len(v) == 3 and all(isinstance(r, list) for r in v):
        return np.array([_vec(r, 3, f"{path}[{i}]", file) for i, r in enumerate(v)])
    raise ModelError("expected [Ixx, Iyy, Izz, Ixy, Ixz, Iyz] or a 3x3 array", file=file, path=path)


def _check_keys(d: dict, allowed: set, path: str, file):
    for k in d:
        if k not in allowed:
            where = f"{path}.{k}" if path else k
            raise ModelError(f"unknown key (expected one of: {', '.join(sorted(allowed))})",
                             file=file, path=where)


def _xform(d, path, file, deg: bool) -> np.ndarray:
    if not isinstance(d, dict):
        raise ModelError(f"expected a table with xyz and rpy, got {_tname(d)}", file=file, path=path)
    _check_keys(d, _XFORM_KEYS, path, file)
    from armtrack.robot.kinematics import R_from_rpy
    if "matrix" in d:
        if "xyz" in d or "rpy" in d:
            raise ModelError("give either matrix or xyz/rpy, not both", file=file, path=path)
        m = d["matrix"]
        if not isinstance(m, list) or len(m) != 4 or not all(isinstance(r, list) for r in m):
            raise ModelError("expected a 4x4 array", file=file, path=f"{path}.matrix")
        return np.array([_vec(r, 4, f"{path}.matrix[{i}]", file) for i, r in enumerate(m)])
    xyz = _vec(d.get("xyz", [0, 0, 0]), 3, f"{path}.xyz", file)
    rpy = _vec(d.get("rpy", [0, 0, 0]), 3, f"{path}.rpy", file)
    if deg:
        rpy = np.deg2rad(rpy)
    T = np.eye(4)
    T[:3, :3] = R_from_rpy(rpy)
    T[:3, 3] = xyz
    return T


def model_from_dict(data: dict, file: str | None = None) -> Robot:
    """Validate a parsed model table and build a :class:`Robot`.

    Raises
    ------
    ModelError
        With ``file`` and the TOML ``path`` of the first problem.
    """
    if not isinstance(data, dict):
        raise ModelError("expected a table", file=file)
    _check_keys(data, _TOP_KEYS, "", file)
    for k in ("name", "convention", "links"):
        if k not in data:
            raise ModelError("missing required field", file=file, path=k)
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise ModelError(f"expected a non-empty string, got {_tname(name)}", file=file, path="name")
    conv = data["convention"]
    if conv not in ("dh", "mdh"):
        raise ModelError(f"expected 'dh' or 'mdh', got {_tname(conv)}", file=file, path="convention")
    unit = data.get("angle_unit", "rad")
    if unit not in ("rad", "deg"):
        raise ModelError(f"expected 'rad' or 'deg', got {_tname(unit)}", file=file, path="angle_unit")
    deg = unit == "deg"
    source = data.get("source", "")
    if not isinstance(source, str):
        raise ModelError(f"expected a string, got {_tname(source)}", file=file, path="source")
    notes = data.get("notes", "")
    if not isinstance(notes, str):
        raise ModelError(f"expected a string, got {_tname(notes)}", file=file, path="notes")
    links_raw = data["links"]
    if not isinstance(links_raw, list) or not links_raw:
        raise ModelError("expected a non-empty array of [[links]] tables", file=file, path="links")
    links = []
    for i, lr in enumerate(links_raw):
        lp = f"links[{i}]"
        if not isinstance(lr, dict):
            raise ModelError(f"expected a table, got {_tname(lr)}", file=file, path=lp)
        _check_keys(lr, _LINK_KEYS, lp, file)
        for k in _LINK_REQUIRED:
            if k not in lr:
                raise ModelError("missing required field", file=file, path=f"{lp}.{k}")
        joint = lr.get("joint", "revolute")
        if joint not in ("revolute", "prismatic"):
            raise ModelError(f"expected 'revolute' or 'prismatic', got {_tname(joint)}",
                             file=file, path=f"{lp}.joint")
        kw = {"joint": joint}
        lname = lr.get("name", f"link{i + 1}")
        if not isinstance(lname, str):
            raise ModelError(f"expected a string, got {_tname(lname)}", file=file, path=f"{lp}.name")
        kw["name"] = lname
        ang = (lambda x: math.radians(x)) if deg else (lambda x: x)
        rev = joint == "revolute"
        for k in ("a", "d", "alpha", "theta", "offset", "vlim", "alim", "tlim", "mass",
                  "motor_inertia", "viscous", "coulomb"):
            if k in lr:
                v = _num(lr[k], f"{lp}.{k}", file)
                if k in ("alpha", "theta") or (k == "offset" and rev) or (k in ("vlim", "alim") and rev):
                    v = ang(v)
                kw[k] = v
        ql = _vec(lr["qlim"], 2, f"{lp}.qlim", file)
        kw["qlim"] = np.deg2rad(ql) if (deg and rev) else ql
        if "com" in lr:
            kw["com"] = _vec(lr["com"], 3, f"{lp}.com", file)
        if "inertia" in lr:
            kw["inertia"] = _inertia(lr["inertia"], f"{lp}.inertia", file)
        try:
            links.append(Link(**kw))
        except ModelError as e:
            raise ModelError(e.detail, file=file, path=f"{lp}.{e.path}" if e.path else lp) from None
    kw = {"name": name, "links": tuple(links), "convention": conv, "source": source, "notes": notes}
    for k in ("base", "tool"):
        if k in data:
            kw[k] = _xform(data[k], k, file, deg)
    if "gravity" in data:
        kw["gravity"] = _vec(data["gravity"], 3, "gravity", file)
    if "dynamics" in data:
        dyn = data["dynamics"]
        if not isinstance(dyn, dict) or "kind" not in dyn:
            raise ModelError("expected a table with a 'kind'", file=file, path="dynamics")
        from armtrack.robot.closed_form import CLOSED_FORMS, validate_params
        kind = dyn["kind"]
        if not isinstance(kind, str) or kind not in CLOSED_FORMS:
            raise ModelError(f"unknown closed form {_tname(kind)} (expected one of: {', '.join(sorted(CLOSED_FORMS))})",
                             file=file, path="dynamics.kind")
        params = {k: v for k, v in dyn.items() if k != "kind"}
        try:
            params = validate_params(kind, params, len(links))
        except ModelError as e:
            raise ModelError(e.detail, file=file, path=f"dynamics.{e.path}" if e.path else "dynamics") from None
        kw["closed_form"] = ClosedFormDynamics(kind=kind, params=params)
    try:
        return Robot(**kw)
    except ModelError as e:
        raise ModelError(e.detail, file=file, path=e.path) from None


def load_model(path) -> Robot:
    """Load a model file.  Errors are :class:`ModelError` naming the file and field."""
    data = read_toml(path)
    try:
        return model_from_dict(data, file=str(path))
    except InputError as e:
        if e.file is None:
            raise InputError(e.detail, file=str(path), path=e.path) from None
        raise


def model_to_dict(robot: Robot) -> dict:
    """The TOML table of a robot, in radians (exact float round trip)."""
    out = {"name": robot.name, "convention": robot.convention, "source": robot.source,
           "angle_unit": "rad", "gravity": [float(x) for x in robot.gravity]}
    if robot.notes:
        out["notes"] = robot.notes
    for k in ("base", "tool"):
        T = getattr(robot, k)
        if not np.array_equal(T, np.eye(4)):
            # The matrix itself: xyz + rpy would not round-trip to the last bit.
            out[k] = {"matrix": [[float(x) for x in row] for row in T]}
    links = []
    for ln in robot.links:
        d = {"name": ln.name, "a": ln.a, "alpha": ln.alpha, "d": ln.d, "theta": ln.theta,
             "joint": ln.joint, "offset": ln.offset, "qlim": [float(x) for x in ln.qlim],
             "vlim": ln.vlim, "alim": ln.alim, "tlim": ln.tlim, "mass": ln.mass,
             "com": [float(x) for x in ln.com],
             "inertia": [[float(x) for x in row] for row in ln.inertia],
             "motor_inertia": ln.motor_inertia, "viscous": ln.viscous, "coulomb": ln.coulomb}
        links.append(d)
    out["links"] = links
    if robot.closed_form is not None:
        dyn = {"kind": robot.closed_form.kind}
        for k, v in robot.closed_form.params.items():
            dyn[k] = list(v) if isinstance(v, (tuple, list, np.ndarray)) else v
        out["dynamics"] = dyn
    return out


def save_model(robot: Robot, path) -> Path:
    """Write ``robot`` to a TOML file atomically."""
    return atomic_write_text(path, tomli_w.dumps(model_to_dict(robot)))


def _zoo_dir():
    return resources.files("armtrack.robot") / "zoo"


def zoo_names() -> list[str]:
    """Names of the models shipped in the zoo."""
    return sorted(p.name[:-5] for p in _zoo_dir().iterdir() if p.name.endswith(".toml"))


def load_zoo(name: str) -> Robot:
    """Load a zoo model by name; an unknown name lists the valid ones."""
    names = zoo_names()
    if name not in names:
        raise InputError(f"unknown model {name!r} (expected one of: {', '.join(names)})", path="model")
    f = _zoo_dir() / f"{name}.toml"
    with resources.as_file(f) as p:
        return load_model(p)


def get_model(spec) -> Robot:
    """A Robot from a Robot, a zoo name, a .toml file or a .urdf file."""
    if isinstance(spec, Robot):
        return spec
    s = str(spec)
    if s.endswith(".urdf"):
        from armtrack.robot.urdf import load_urdf
        return load_urdf(s)
    if s.endswith(".toml") or "/" in s:
        return load_model(s)
    return load_zoo(s)
