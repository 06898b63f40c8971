"""The work cell file: workpiece, obstacles, link geometry and check settings.

A cell file is TOML.  Every section but ``workpiece``/``obstacles`` is
optional and has documented defaults; every problem is reported as one
:class:`~armtrack.errors.InputError` naming the file, the TOML path and what
was expected (DESIGN.md convention 8).

Example (``scenarios/seed003_cell.toml`` is a complete one)::

    name = "demo"

    [workpiece]                       # optional; the object being painted
    name = "pipe"
    shape = "cylinder"                # cylinder | pipe | box | sphere | capsule | mesh
    radius = 0.3
    length = 1.0
    pose = { xyz = [0.8, 0.0, 0.5], rpy_deg = [0, 0, 0] }

    [[obstacles]]
    name = "table"
    shape = "box"
    size = [1.0, 0.6, 0.05]           # full edge lengths (m)
    pose = { xyz = [0.6, 0.0, -0.03] }

    [[obstacles]]
    name = "fixture"
    shape = "mesh"
    file = "fixture.stl"              # relative to the cell file
    scale = 0.001                     # mm -> m
    convex = false                    # true: convex hull (faster, conservative)

    [robot]                           # link geometry (all optional)
    link_radius = 0.05                # m, a number or one per link
    tool_radius = 0.03                # m, the flange -> TCP segment
    allowed_contacts = [["link1", "table"]]   # pairs never checked
    self_collision = true

    [checks]                          # thresholds (all optional)
    joint_margin_deg = 0.0            # or joint_margin (rad); number or per joint
    max_joint_step_deg = 20.0         # a bigger step between samples is a jump
    manipulability_min = 1e-4
    condition_max = 1e3
    min_clearance = 0.0               # m; closer is a collision
    near_miss = 0.02                  # m; closer is a near-miss warning
    torque = true

    [paint]                           # spray model (needs a workpiece)
    flow_rate = 2e-6                  # m^3/s of paint that forms the film
    standoff = 0.2                    # m, nominal nozzle-surface distance
    half_angle_deg = 20.0
    beta = 2.0
    surface = "outer"                 # outer | inner (pipe / cylinder side)
    grid = [180, 60]                  # cells around, cells along
    coverage_threshold_um = 5.0
    nozzle = { xyz = [0, 0, 0], rpy_deg = [0, 0, 0] }   # nozzle frame in the tool frame

Shapes (local frame at ``pose``; axes of cylinders, pipes and capsules along
local z, centred): ``cylinder`` (radius, length), ``pipe`` (radius,
inner_radius, length: a hollow tube), ``box`` (size = full edges), ``sphere``
(radius), ``capsule`` (radius, length of the straight part), ``mesh`` (file,
scale, convex).  Poses are ``{xyz = [...], rpy = [...]}`` (rad) or
``rpy_deg``; roll-pitch-yaw is ZYX (``R = Rz(yaw) Ry(pitch) Rx(roll)``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from armtrack.errors import InputError
from armtrack.fileio import read_toml

__all__ = ["Solid", "LinkGeometry", "CheckConfig", "PaintConfig", "Cell", "load_cell", "cell_from_dict",
           "SHAPES"]

#: The ``shape`` names a solid of a cell file may have.
SHAPES = ("cylinder", "pipe", "box", "sphere", "capsule", "mesh")

#: Largest magnitude of a number without a bound of its own (m, m^3/s, ...): finite but
#: absurd values (1e308) would overflow the collision and paint arithmetic.
MAX_ABS = 1e9
#: Smallest size of a solid, a link capsule, the spray standoff (m): thinner solids have no
#: numerically sound convex hull.
MIN_LEN = 1e-6


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Solid:
    """A rigid object of the cell.

    Attributes
    ----------
    name : str
    shape : str
        One of :data:`SHAPES`.
    pose : (4, 4) ndarray
        World <- object frame.
    radius, inner_radius, length : float
        m (meaning depends on the shape, see the module docstring).
    size : (3,) ndarray
        Box edge lengths (m).
    vertices : (V, 3) ndarray or None
        Mesh vertices in the object frame (already scaled), m.
    faces : (F, 3) int ndarray or None
    convex : bool
        Use the convex hull of the mesh.
    role : {"workpiece", "obstacle"}
    """

    name: str
    shape: str
    pose: np.ndarray
    radius: float = 0.0
    inner_radius: float = 0.0
    length: float = 0.0
    size: np.ndarray = field(default_factory=lambda: _ro(np.zeros(3)))
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    convex: bool = False
    role: str = "obstacle"

    def local_bounding_sphere(self) -> tuple[np.ndarray, float]:
        """Centre (object frame, (3,)) and radius (m) of a sphere enclosing the solid."""
        s = self.shape
        if s in ("cylinder", "pipe"):
            return np.zeros(3), float(np.hypot(self.radius, self.length / 2))
        if s == "box":
            return np.zeros(3), float(np.linalg.norm(self.size) / 2)
        if s == "sphere":
            return np.zeros(3), float(self.radius)
        if s == "capsule":
            return np.zeros(3), float(self.radius + self.length / 2)
        lo, hi = self.vertices.min(axis=0), self.vertices.max(axis=0)
        c = (lo + hi) / 2
        return c, float(np.max(np.linalg.norm(self.vertices - c, axis=1)))

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        """Centre (world, (3,)) and radius (m) of a sphere enclosing the solid."""
        c, r = self.local_bounding_sphere()
        return self.pose[:3, :3] @ c + self.pose[:3, 3], r


@dataclass(frozen=True, eq=False)
class LinkGeometry:
    """How the robot's links are represented for collision checks.

    Attributes
    ----------
    link_radius : (n,) ndarray or None
        Capsule radius per link (m); ``None`` means the default 0.05 m.
    tool_radius : float or None
        Radius of the flange -> TCP capsule (m); default: the last link's.
    allowed_contacts : tuple of (str, str)
        Pairs (link or solid names) that are never checked, e.g. the base
        link and the floor it stands on.
    self_collision : bool
    link_meshes : dict[str, Solid]
        Optional meshes replacing a link's capsule; each ``Solid.pose`` is
        the mesh pose in that link's DH frame.
    """

    link_radius: np.ndarray | None = None
    tool_radius: float | None = None
    allowed_contacts: tuple = ()
    self_collision: bool = True
    link_meshes: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class CheckConfig:
    """Thresholds of the per-sample checks (SI units, rad).

    Attributes
    ----------
    joint_margin : float or (n,) ndarray
        Required distance from each joint limit (rad or m); a sample closer
        than this violates the position limit.
    max_joint_step : float
        Largest joint change between consecutive samples (rad) before it is
        reported as a jump (``DISCONTINUITY``).
    manipulability_min, condition_max : float
        Singularity thresholds on Yoshikawa's measure and on the Jacobian's
        condition number.
    singularity_part : {"auto", "all", "trans", "rot"}
        Jacobian rows used; ``auto`` = all six for n >= 6, translational
        rows otherwise.
    min_clearance : float
        Closer than this (m) is a collision.
    near_miss : float
        Closer than this (m) but not colliding is a near-miss warning.
    velocity, acceleration, torque, singularity, collision : bool
        Turn a check on or off.
    ik_tolerance : float
        IK position residual (m) accepted as a solution.
    """

    joint_margin: float | np.ndarray = 0.0
    max_joint_step: float = np.radians(20.0)
    manipulability_min: float = 1e-4
    condition_max: float = 1e3
    singularity_part: str = "auto"
    min_clearance: float = 0.0
    near_miss: float = 0.02
    velocity: bool = True
    acceleration: bool = True
    torque: bool = True
    singularity: bool = True
    collision: bool = True
    ik_tolerance: float = 1e-6


@dataclass(frozen=True, eq=False)
class PaintConfig:
    """Spray gun and film evaluation settings (see :mod:`armtrack.verify.paint`).

    Attributes
    ----------
    flow_rate : float
        Volume of film-forming paint leaving the gun (m^3/s).
    standoff : float
        Nominal nozzle-to-surface distance where the profile is defined (m).
    half_angle : float
        Spray cone half angle (rad); the footprint radius at the standoff is
        ``R = standoff * tan(half_angle)``.
    beta : float
        Beta-profile exponent (> 0); 1 is a flat top, larger is more peaked.
    surface : {"outer", "inner"}
        Side of a cylinder / pipe workpiece that is painted.
    grid : (int, int)
        Surface cells around and along the workpiece.
    coverage_threshold : float
        Film thickness (m) counted as covered.
    nozzle : (4, 4) ndarray
        Nozzle frame in the tool frame; the spray leaves along its +z axis.
    max_step : float or None
        Largest nozzle travel between deposition sub-steps (m); default
        ``R / 8``.
    enabled : bool
    """

    flow_rate: float = 2e-6
    standoff: float = 0.2
    half_angle: float = np.radians(20.0)
    beta: float = 2.0
    surface: str = "outer"
    grid: tuple = (180, 60)
    coverage_threshold: float = 5e-6
    nozzle: np.ndarray = field(default_factory=lambda: _ro(np.eye(4)))
    max_step: float | None = None
    enabled: bool = True


@dataclass(frozen=True, eq=False)
class Cell:
    """A parsed cell file.

    Attributes
    ----------
    name : str
    workpiece : Solid or None
    obstacles : tuple of Solid
    links : LinkGeometry
    checks : CheckConfig
    paint : PaintConfig or None
        ``None`` when the file has no ``[paint]`` table or no workpiece.
    file : str or None
    """

    name: str = "cell"
    workpiece: Solid | None = None
    obstacles: tuple = ()
    links: LinkGeometry = field(default_factory=LinkGeometry)
    checks: CheckConfig = field(default_factory=CheckConfig)
    paint: PaintConfig | None = None
    file: str | None = None

    @property
    def solids(self) -> tuple:
        """Every solid the robot must not touch: the workpiece first, then the obstacles."""
        return ((self.workpiece,) if self.workpiece is not None else ()) + tuple(self.obstacles)


# ---------------------------------------------------------------- validation
class _V:
    """Validation helpers bound to one file, so each error names it."""

    def __init__(self, file):
        self.file = file

    def err(self, path, msg):
        return InputError(msg, file=self.file, path=path)

    def table(self, v, path):
        if not isinstance(v, dict):
            raise self.err(path, f"expected a table, got {_tname(v)}")
        return v

    def keys(self, d, allowed, path):
        extra = sorted(set(d) - set(allowed))
        if extra:
            raise self.err(f"{path}.{extra[0]}" if path else extra[0],
                           f"unknown key (expected one of: {', '.join(sorted(allowed))})")

    def num(self, v, path, *, pos=False, nonneg=False, lo=None, hi=None):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(path, f"expected a number, got {_tname(v)}")
        try:
            v = float(v)
        except OverflowError:          # a TOML integer beyond any float
            raise self.err(path, f"expected a magnitude <= {MAX_ABS:g}, got an integer of {len(str(v))} digits") \
                from None
        if not np.isfinite(v):
            raise self.err(path, f"expected a finite number, got {v}")
        if pos and v <= 0:
            raise self.err(path, f"expected a positive number, got {v:g}")
        if nonneg and v < 0:
            raise self.err(path, f"expected a number >= 0, got {v:g}")
        if lo is not None and v < lo:
            raise self.err(path, f"expected a number >= {lo:g}, got {v:g}")
        if hi is not None and v > hi:
            raise self.err(path, f"expected a number <= {hi:g}, got {v:g}")
        if hi is None and abs(v) > MAX_ABS:
            raise self.err(path, f"expected a magnitude <= {MAX_ABS:g} (SI units), got {v:g}")
        return v

    def vec(self, v, k, path, **kw):
        if not isinstance(v, list) or len(v) != k:
            raise self.err(path, f"expected a list of {k} numbers, got {_tname(v)}"
                           + (f" of length {len(v)}" if isinstance(v, list) else ""))
        return np.array([self.num(x, f"{path}[{i}]", **kw) for i, x in enumerate(v)])

    def boolean(self, v, path):
        if not isinstance(v, bool):
            raise self.err(path, f"expected true or false, got {_tname(v)}")
        return v

    def string(self, v, path, choices=None):
        if not isinstance(v, str) or not v:
            raise self.err(path, f"expected a non-empty string, got {_tname(v)}")
        if choices is not None and v not in choices:
            raise self.err(path, f"expected one of {', '.join(map(repr, choices))}, got {v!r}")
        return v

    def pose(self, v, path):
        d = self.table(v, path)
        self.keys(d, {"xyz", "rpy", "rpy_deg"}, path)
        if "rpy" in d and "rpy_deg" in d:
            raise self.err(path, "give either rpy (rad) or rpy_deg, not both")
        xyz = self.vec(d.get("xyz", [0.0, 0.0, 0.0]), 3, f"{path}.xyz")
        if "rpy_deg" in d:
            rpy = np.radians(self.vec(d["rpy_deg"], 3, f"{path}.rpy_deg"))
        else:
            rpy = self.vec(d.get("rpy", [0.0, 0.0, 0.0]), 3, f"{path}.rpy")
        from armtrack.robot.kinematics import R_from_rpy
        T = np.eye(4)
        T[:3, :3] = R_from_rpy(rpy)
        T[:3, 3] = xyz
        return T


def _tname(v) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, (int, float)):
        return f"the number {v!r}"
    if isinstance(v, str):
        return f"the string {v!r}"
    if isinstance(v, list):
        return "a list"
    if isinstance(v, dict):
        return "a table"
    return type(v).__name__


_SHAPE_KEYS = {
    "cylinder": {"radius", "length"},
    "pipe": {"radius", "inner_radius", "length"},
    "box": {"size"},
    "sphere": {"radius"},
    "capsule": {"radius", "length"},
    "mesh": {"file", "scale", "convex"},
}


def _solid(V: _V, d, path, role, base_dir) -> Solid:
    d = V.table(d, path)
    if "shape" not in d:
        raise V.err(f"{path}.shape", f"missing key (expected one of: {', '.join(SHAPES)})")
    shape = V.string(d["shape"], f"{path}.shape", SHAPES)
    V.keys(d, {"name", "shape", "pose"} | _SHAPE_KEYS[shape], path)
    name = V.string(d.get("name", path), f"{path}.name")
    pose = V.pose(d.get("pose", {}), f"{path}.pose")
    for k in sorted(_SHAPE_KEYS[shape] - {"scale", "convex"}):
        if k not in d:
            raise V.err(f"{path}.{k}", f"missing key (a {shape} needs {', '.join(sorted(_SHAPE_KEYS[shape]))})")
    kw = {}
    if shape in ("cylinder", "pipe", "capsule", "sphere"):
        kw["radius"] = V.num(d["radius"], f"{path}.radius", pos=True, lo=MIN_LEN)
    if shape in ("cylinder", "pipe"):
        kw["length"] = V.num(d["length"], f"{path}.length", pos=True, lo=MIN_LEN)
    if shape == "capsule":
        kw["length"] = V.num(d["length"], f"{path}.length", nonneg=True)
        if 0 < kw["length"] < MIN_LEN:
            raise V.err(f"{path}.length", f"expected 0 or a length >= {MIN_LEN:g} m, got {kw['length']:g}")
    if shape == "pipe":
        ri = V.num(d["inner_radius"], f"{path}.inner_radius", pos=True, lo=MIN_LEN)
        if ri >= kw["radius"]:
            raise V.err(f"{path}.inner_radius",
                        f"expected an inner radius below the outer radius {kw['radius']:g}, got {ri:g}")
        kw["inner_radius"] = ri
    if shape == "box":
        kw["size"] = _ro(V.vec(d["size"], 3, f"{path}.size", pos=True, lo=MIN_LEN))
    if shape == "mesh":
        fname = V.string(d["file"], f"{path}.file")
        scale = d.get("scale", 1.0)
        scale = V.vec(scale, 3, f"{path}.scale", pos=True, lo=1e-9) if isinstance(scale, list) else \
            np.full(3, V.num(scale, f"{path}.scale", pos=True, lo=1e-9))
        kw["convex"] = V.boolean(d.get("convex", False), f"{path}.convex")
        p = Path(fname)
        if not p.is_absolute():
            p = Path(base_dir) / p
        kw["vertices"], kw["faces"] = _load_mesh(V, p, f"{path}.file", scale, kw["convex"])
    return Solid(name=name, shape=shape, pose=_ro(pose), role=role, **kw)


def _load_mesh(V: _V, p: Path, path, scale, convex=False):
    from armtrack.fileio import path_kind
    try:
        kind = path_kind(p)
    except InputError as e:
        raise V.err(path, e.detail) from None
    if kind != "file":
        raise V.err(path, f"mesh file not found: {p}")
    if p.suffix.lower() not in (".stl", ".obj", ".ply", ".off", ".glb", ".gltf"):
        raise V.err(path, f"expected an STL, OBJ, PLY, OFF or glTF mesh, got {p.name!r}")
    try:
        import trimesh
        m = trimesh.load(str(p), force="mesh")
    except Exception as e:  # trimesh raises many kinds on a bad file
        raise V.err(path, f"cannot read mesh {p.name!r}: {e}") from None
    if not hasattr(m, "faces") or len(m.faces) == 0:
        raise V.err(path, f"mesh {p.name!r} has no triangles")
    with np.errstate(over="ignore", invalid="ignore"):   # overflow shows as inf, refused below
        v = np.asarray(m.vertices, float) * scale
    if not np.all(np.isfinite(v)):
        raise V.err(path, f"mesh {p.name!r} has non-finite vertices")
    if np.abs(v).max() > MAX_ABS:
        raise V.err(path, f"mesh {p.name!r} (scaled) has coordinates beyond {MAX_ABS:g} m")
    if convex:
        c = v - v.mean(axis=0)
        if len(v) < 4 or np.linalg.matrix_rank(c, tol=1e-9 * max(np.abs(c).max(), 1e-300)) < 3:
            raise V.err(path, f"mesh {p.name!r} is flat (no volume), so it has no convex hull; "
                              "give convex = false")
    return _ro(v), np.asarray(m.faces, np.int64)


def _per_joint(V: _V, v, n, path, deg=False):
    if isinstance(v, list):
        a = V.vec(v, n, path, nonneg=True)
    else:
        a = np.full(n, V.num(v, path, nonneg=True))
    return np.radians(a) if deg else a


def cell_from_dict(data: dict, file: str | None = None, n_joints: int | None = None,
                   base_dir=None) -> Cell:
    """Validate a parsed cell file into a :class:`Cell`.

    Parameters
    ----------
    data : dict
        The TOML document.
    file : str, optional
        Named in error messages; mesh paths are relative to its folder.
    n_joints : int, optional
        The robot's joint count, to check per-joint lists.
    base_dir : path, optional
        Folder for relative mesh paths (default: the file's folder or ".").
    """
    V = _V(file)
    if base_dir is None:
        base_dir = Path(file).parent if file else Path(".")
    V.table(data, "")
    V.keys(data, {"name", "workpiece", "obstacles", "robot", "checks", "paint"}, "")
    name = V.string(data.get("name", Path(file).stem if file else "cell"), "name")
    wp = _solid(V, data["workpiece"], "workpiece", "workpiece", base_dir) if "workpiece" in data else None
    obs_raw = data.get("obstacles", [])
    if not isinstance(obs_raw, list):
        raise V.err("obstacles", f"expected an array of tables ([[obstacles]]), got {_tname(obs_raw)}")
    obstacles = tuple(_solid(V, o, f"obstacles[{i}]", "obstacle", base_dir) for i, o in enumerate(obs_raw))
    names = [s.name for s in ((wp,) if wp else ()) + obstacles]
    for i, nm in enumerate(names):
        if nm in names[:i]:
            where = "workpiece" if (wp and i == 0) else f"obstacles[{i - (1 if wp else 0)}]"
            raise V.err(f"{where}.name", f"duplicate name {nm!r} (names must be unique)")

    links = _links(V, data.get("robot", {}), n_joints, base_dir)
    checks = _checks(V, data.get("checks", {}), n_joints)
    paint = None
    if "paint" in data:
        paint = _paint(V, data["paint"])
        if wp is None:
            raise V.err("paint", "a [paint] table needs a [workpiece] to paint")
        if wp.shape not in ("cylinder", "pipe", "box"):
            raise V.err("workpiece.shape",
                        f"painting is modelled on a cylinder, pipe or box workpiece, got {wp.shape!r}")
        if paint.surface == "inner" and wp.shape != "pipe":
            raise V.err("paint.surface", f"surface 'inner' needs a pipe workpiece, got a {wp.shape}")
    return Cell(name=name, workpiece=wp, obstacles=obstacles, links=links, checks=checks, paint=paint,
                file=file)


def _links(V: _V, d, n, base_dir) -> LinkGeometry:
    d = V.table(d, "robot")
    V.keys(d, {"link_radius", "tool_radius", "allowed_contacts", "self_collision", "link_meshes"}, "robot")
    lr = None
    if "link_radius" in d:
        v = d["link_radius"]
        if isinstance(v, list):
            if n is not None and len(v) != n:
                raise V.err("robot.link_radius", f"expected {n} radii (one per link), got {len(v)}")
            lr = _ro(V.vec(v, len(v), "robot.link_radius", pos=True, lo=MIN_LEN))
        else:
            lr = V.num(v, "robot.link_radius", pos=True, lo=MIN_LEN)
            lr = _ro(np.full(n, lr)) if n is not None else _ro([lr])
    tr = V.num(d["tool_radius"], "robot.tool_radius", pos=True, lo=MIN_LEN) if "tool_radius" in d else None
    ac = d.get("allowed_contacts", [])
    if not isinstance(ac, list):
        raise V.err("robot.allowed_contacts", f"expected a list of [name, name] pairs, got {_tname(ac)}")
    pairs = []
    for i, p in enumerate(ac):
        if not (isinstance(p, list) and len(p) == 2 and all(isinstance(x, str) for x in p)):
            raise V.err(f"robot.allowed_contacts[{i}]", f"expected a pair of names [\"a\", \"b\"], got {_tname(p)}")
        pairs.append((p[0], p[1]))
    sc = V.boolean(d.get("self_collision", True), "robot.self_collision")
    meshes = {}
    lm = V.table(d.get("link_meshes", {}), "robot.link_meshes")
    for k, v in lm.items():
        path = f"robot.link_meshes.{k}"
        if not (k.startswith("link") and k[4:].isdigit() and int(k[4:]) >= 1
                and (n is None or int(k[4:]) <= n)):
            raise V.err(path, f"expected a key link1 .. link{n if n else 'n'}")
        vv = dict(V.table(v, path))
        vv.setdefault("shape", "mesh")
        vv.setdefault("name", k)
        meshes[k] = _solid(V, vv, path, "link", base_dir)
    return LinkGeometry(link_radius=lr, tool_radius=tr, allowed_contacts=tuple(pairs), self_collision=sc,
                        link_meshes=meshes)


_CHECK_KEYS = {"joint_margin", "joint_margin_deg", "max_joint_step", "max_joint_step_deg",
               "manipulability_min", "condition_max", "singularity_part", "min_clearance", "near_miss",
               "velocity", "acceleration", "torque", "singularity", "collision", "ik_tolerance"}


def _checks(V: _V, d, n) -> CheckConfig:
    d = V.table(d, "checks")
    V.keys(d, _CHECK_KEYS, "checks")
    kw = {}
    for a, b in (("joint_margin", "joint_margin_deg"), ("max_joint_step", "max_joint_step_deg")):
        if a in d and b in d:
            raise V.err(f"checks.{b}", f"give either {a} (rad) or {b}, not both")
    if "joint_margin" in d or "joint_margin_deg" in d:
        k = "joint_margin" if "joint_margin" in d else "joint_margin_deg"
        v = d[k]
        if isinstance(v, list):
            if n is not None and len(v) != n:
                raise V.err(f"checks.{k}", f"expected {n} margins (one per joint), got {len(v)}")
            m = V.vec(v, len(v), f"checks.{k}", nonneg=True)
        else:
            m = V.num(v, f"checks.{k}", nonneg=True)
        kw["joint_margin"] = np.radians(m) if k.endswith("_deg") else m
    if "max_joint_step" in d:
        kw["max_joint_step"] = V.num(d["max_joint_step"], "checks.max_joint_step", pos=True)
    if "max_joint_step_deg" in d:
        kw["max_joint_step"] = np.radians(V.num(d["max_joint_step_deg"], "checks.max_joint_step_deg", pos=True))
    for k in ("manipulability_min", "near_miss"):
        if k in d:
            kw[k] = V.num(d[k], f"checks.{k}", nonneg=True)
    if "condition_max" in d:
        kw["condition_max"] = V.num(d["condition_max"], "checks.condition_max", lo=1.0)
    if "ik_tolerance" in d:
        kw["ik_tolerance"] = V.num(d["ik_tolerance"], "checks.ik_tolerance", pos=True)
    if "min_clearance" in d:
        kw["min_clearance"] = V.num(d["min_clearance"], "checks.min_clearance")
    if "singularity_part" in d:
        kw["singularity_part"] = V.string(d["singularity_part"], "checks.singularity_part",
                                          ("auto", "all", "trans", "rot"))
    for k in ("velocity", "acceleration", "torque", "singularity", "collision"):
        if k in d:
            kw[k] = V.boolean(d[k], f"checks.{k}")
    cfg = CheckConfig(**kw)
    if cfg.near_miss < cfg.min_clearance:
        raise V.err("checks.near_miss",
                    f"expected near_miss >= min_clearance ({cfg.min_clearance:g}), got {cfg.near_miss:g}")
    return cfg


_PAINT_KEYS = {"flow_rate", "standoff", "half_angle", "half_angle_deg", "beta", "surface", "grid",
               "coverage_threshold", "coverage_threshold_um", "nozzle", "max_step", "enabled"}


def _paint(V: _V, d) -> PaintConfig:
    d = V.table(d, "paint")
    V.keys(d, _PAINT_KEYS, "paint")
    kw = {}
    for k in ("flow_rate", "standoff", "beta", "max_step"):
        if k in d:
            kw[k] = V.num(d[k], f"paint.{k}", pos=True, lo=MIN_LEN if k in ("standoff", "max_step") else None)
    if "half_angle" in d and "half_angle_deg" in d:
        raise V.err("paint.half_angle_deg", "give either half_angle (rad) or half_angle_deg, not both")
    if "half_angle" in d:
        kw["half_angle"] = V.num(d["half_angle"], "paint.half_angle", lo=np.radians(0.1), hi=np.radians(80))
    if "half_angle_deg" in d:
        kw["half_angle"] = np.radians(V.num(d["half_angle_deg"], "paint.half_angle_deg", lo=0.1, hi=80))
    if "surface" in d:
        kw["surface"] = V.string(d["surface"], "paint.surface", ("outer", "inner"))
    if "grid" in d:
        g = d["grid"]
        if not (isinstance(g, list) and len(g) == 2 and all(isinstance(x, int) and not isinstance(x, bool)
                                                            and 4 <= x <= 4000 for x in g)):
            raise V.err("paint.grid", f"expected two integers in 4..4000 [around, along], got {_tname(g)}")
        kw["grid"] = (int(g[0]), int(g[1]))
    if "coverage_threshold" in d and "coverage_threshold_um" in d:
        raise V.err("paint.coverage_threshold_um", "give either coverage_threshold (m) or coverage_threshold_um")
    if "coverage_threshold" in d:
        kw["coverage_threshold"] = V.num(d["coverage_threshold"], "paint.coverage_threshold", pos=True)
    if "coverage_threshold_um" in d:
        kw["coverage_threshold"] = 1e-6 * V.num(d["coverage_threshold_um"], "paint.coverage_threshold_um",
                                                pos=True)
    if "nozzle" in d:
        kw["nozzle"] = _ro(V.pose(d["nozzle"], "paint.nozzle"))
    if "enabled" in d:
        kw["enabled"] = V.boolean(d["enabled"], "paint.enabled")
    return PaintConfig(**kw)


def load_cell(path, n_joints: int | None = None) -> Cell:
    """Read and validate a cell TOML file (see the module docstring for the format)."""
    data = read_toml(path)
    return cell_from_dict(data, file=str(path), n_joints=n_joints)
