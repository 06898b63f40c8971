"""Scene data of a 3-D replay: what the viewers draw, computed once.

:func:`build_scene` turns a :class:`~armtrack.sim.runlog.RunLog` (one
episode), its robot, and optionally a work cell and a verification result,
into a :class:`Scene` of plain arrays: the frames at every shown sample, the
link segments between consecutive frame origins (the same capsules the
collision checker uses), the tool, reference and target paths, the robot's
colour at each sample (red where a violation bit is set, orange for a
near-miss warning), timeline events, and the cell's solids tessellated into
coloured triangles (the workpiece coloured by paint thickness when the
verification has it).  :mod:`armtrack.report.replay_html` writes a
self-contained HTML viewer from it; :func:`serve` shows it live with viser.

Nothing here draws (DESIGN.md convention 7); the viewers only draw.

Verification input
------------------
``verification`` may be a :class:`armtrack.verify.checks.Verification`, a
dict, or a path to ``verification.json``.  From a file or dict these keys
are read, each optional but at least one of ``status`` / ``paint`` needed::

    t          [T']       times of the verified samples (s)
    status     [T']       per-sample Status bitmask (uint32; see verify.checks)
    events     [...]      {"check", "start", "end", "t_start", "t_end"} runs
    paint      {"thickness": [M] (m), "grid": [around, along]}

``status`` and ``t`` may also sit under ``per_sample`` (as ``armtrack verify``
writes them) or ``samples``, and
``paint.thickness_um`` (micrometres) is accepted.  When ``t`` is given and
differs from the log's, each shown sample takes the status of the nearest
verified time; without ``t`` the lengths must match.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from armtrack.errors import InputError

__all__ = ["Scene", "Mesh", "build_scene", "load_verification", "scene_to_dict", "tessellate_solid",
           "STATUS_BITS", "VIOLATION_MASK", "WARNING_MASK", "COLORS", "serve"]

# The bits of armtrack.verify.checks.Status, named here so the viewer needs
# nothing from verify (tests check the two agree).
STATUS_BITS = {
    "OUT_OF_REACH": 1, "NO_VALID_IK": 2, "DISCONTINUITY": 4, "JOINT_LIMIT": 8, "VELOCITY": 16,
    "ACCELERATION": 32, "TORQUE": 64, "SINGULARITY": 128, "COLLISION": 256, "SELF_COLLISION": 512,
    "NEAR_MISS": 1024, "SELF_NEAR_MISS": 2048,
}
WARNING_MASK = STATUS_BITS["NEAR_MISS"] | STATUS_BITS["SELF_NEAR_MISS"]
VIOLATION_MASK = sum(STATUS_BITS.values()) & ~WARNING_MASK

#: RGB colours in 0..1 used by both viewers.
COLORS = {
    "robot": (0.18, 0.42, 0.80),      # links in a fine sample
    "violation": (0.85, 0.10, 0.10),  # links at a violating sample
    "warning": (0.96, 0.58, 0.05),    # links at a near-miss sample
    "joint": (0.12, 0.14, 0.20),
    "tool_path": (0.10, 0.55, 0.25),
    "reference": (0.70, 0.20, 0.70),
    "target": (0.95, 0.45, 0.00),
    "workpiece": (0.72, 0.72, 0.68),
    "obstacle": (0.55, 0.60, 0.66),
}

DEFAULT_LINK_RADIUS = 0.05  # m, as armtrack.verify.collision


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh in world coordinates.

    Attributes
    ----------
    name : str
    role : {"workpiece", "obstacle"}
    vertices : (V, 3) float, m
    faces : (F, 3) int
    face_colors : (F, 3) float in 0..1
    """

    name: str
    role: str
    vertices: np.ndarray
    faces: np.ndarray
    face_colors: np.ndarray


@dataclass(frozen=True, eq=False)
class Scene:
    """Everything a replay shows, at K shown samples.

    Attributes
    ----------
    robot_name : str
    t : (K,) float                 time of each shown sample (s)
    index : (K,) int               the log sample each shown sample is
    frames : (K, F, 4, 4)          ``fkine_all(robot, q, include_tool=True)``, F = n + 2
    segments : (S, 2) int          frame-index pairs joined by a link capsule
    link_radius : (S,) float       capsule radii (m)
    joint_radius : float           radius of the joint spheres (m)
    tool_path : (K, 3)             tool position (m)
    ref_path : (K, 3) or None      reference tool position (FK of ``ref["q_d"]`` or ``ref["x_d"]``)
    target_path : (K, 3) or None   a moving target logged in ``extra`` (``target`` / ``target_pos``)
    status : (K,) uint32 or None   Status bits; a shown sample ORs the bits of the samples it stands for
    robot_color : (K, 3) float     link colour per shown sample
    events : list of dict          ``{"check", "severity", "start", "end", "t_start", "t_end"}``
                                   (indices into the shown samples)
    meshes : tuple of Mesh         cell solids
    paint : dict or None           ``{"solid", "min", "max", "mean", "unit", "colormap"}`` of the
                                   thickness colouring (µm)
    notes : list of str            what could not be shown and why
    """

    robot_name: str
    t: np.ndarray
    index: np.ndarray
    frames: np.ndarray
    segments: np.ndarray
    link_radius: np.ndarray
    joint_radius: float
    tool_path: np.ndarray
    ref_path: np.ndarray | None
    target_path: np.ndarray | None
    status: np.ndarray | None
    robot_color: np.ndarray
    events: list = field(default_factory=list)
    meshes: tuple = ()
    paint: dict | None = None
    notes: list = field(default_factory=list)

    @property
    def K(self) -> int:
        return len(self.t)

    def segment_points(self) -> np.ndarray:
        """(K, S, 2, 3) link segment end points (frame origins)."""
        org = self.frames[:, :, :3, 3]
        return np.stack([org[:, self.segments[:, 0]], org[:, self.segments[:, 1]]], axis=2)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (lo, hi) of everything drawn (m)."""
        pts = [self.frames[:, :, :3, 3].reshape(-1, 3), self.tool_path]
        pts += [p for p in (self.ref_path, self.target_path) if p is not None]
        pts += [m.vertices for m in self.meshes]
        P = np.concatenate([p[np.all(np.isfinite(p), axis=1)] for p in pts])
        return P.min(axis=0), P.max(axis=0)


# ---------------------------------------------------------------- verification
def _status_from_dict(d: dict, file: str | None):
    src = d
    for k in ("per_sample", "samples"):     # armtrack verify writes per_sample.{t, status}
        if isinstance(d.get(k), dict) and "status" in d[k]:
            src = d[k]
            break
    st, t = src.get("status"), src.get("t")
    if st is None:
        return None, None
    try:
        st = np.asarray(st, dtype=np.int64)
    except (TypeError, ValueError, OverflowError):
        raise InputError("expected a list of integer status codes", file=file, path="status") from None
    if st.ndim != 1 or np.any(st < 0) or np.any(st >= 2**32):
        raise InputError("expected a flat list of status codes in 0 .. 2**32 - 1", file=file, path="status")
    if t is not None:
        try:
            t = np.asarray(t, float)
        except (TypeError, ValueError):
            raise InputError("expected a list of times", file=file, path="t") from None
        if t.shape != st.shape or not np.all(np.isfinite(t)):
            raise InputError(f"expected {len(st)} finite times (one per status), got shape {t.shape}",
                             file=file, path="t")
    return st.astype(np.uint32), t


def load_verification(v, file: str | None = None) -> dict:
    """Normalise a verification result to ``{"status", "t", "events", "thickness", "grid", "metrics"}``.

    Parameters
    ----------
    v : Verification, dict, str or Path
        See the module docstring for the accepted JSON keys.

    Returns
    -------
    dict
        ``status`` (T',) uint32 or None, ``t`` (T',) or None, ``events`` list,
        ``thickness`` (M,) float (m) or None, ``grid`` (int, int) or None, ``metrics`` dict.
    """
    if isinstance(v, (str, Path)):
        from armtrack.fileio import path_kind
        p = Path(v)
        if path_kind(p) != "file":          # (a name the OS refuses is an InputError too)
            raise InputError("verification file not found", file=str(p))
        try:
            v = json.loads(p.read_text("utf-8"))
        except ValueError as e:      # JSONDecodeError, UnicodeDecodeError, an integer of > 4300 digits
            raise InputError(f"invalid JSON: {e}", file=str(p)) from None
        except RecursionError:
            raise InputError("invalid JSON: arrays or objects nested too deeply", file=str(p)) from None
        file = str(p)
    if hasattr(v, "status") and hasattr(v, "traj"):  # an armtrack.verify Verification
        out = {"status": np.asarray(v.status, np.uint32), "t": np.asarray(v.traj.t, float), "events": [],
               "thickness": None, "grid": None, "metrics": {}}
        try:
            from armtrack.verify.checks import events
            out["events"] = events(v)
        except Exception:  # noqa: BLE001 - events are a nicety; the bitmask is what matters
            pass
        if getattr(v, "paint", None) is not None:
            out["thickness"] = np.asarray(v.paint.thickness, float)
            out["grid"] = tuple(int(x) for x in v.paint.surface.shape)
            out["metrics"] = v.paint.metrics()
        return out
    if not isinstance(v, dict):
        raise InputError(f"expected a JSON object, got {type(v).__name__}", file=file)
    status, t = _status_from_dict(v, file)
    ev = v.get("events", [])
    if not isinstance(ev, list):
        raise InputError("expected a list of events", file=file, path="events")
    thick = grid = None
    metrics = {}
    pd = v.get("paint")
    if isinstance(pd, dict):
        if "thickness" in pd or "thickness_um" in pd:
            k = "thickness" if "thickness" in pd else "thickness_um"
            try:
                thick = np.asarray(pd[k], float).ravel() * (1e-6 if k == "thickness_um" else 1.0)
            except (TypeError, ValueError):
                raise InputError("expected a list of numbers", file=file, path=f"paint.{k}") from None
            g = pd.get("grid", pd.get("shape"))
            if g is not None:
                if not (isinstance(g, list) and len(g) == 2 and all(isinstance(x, int) for x in g)
                        and g[0] * g[1] == thick.size):
                    raise InputError(f"expected [around, along] with product {thick.size}", file=file,
                                     path="paint.grid")
                grid = (int(g[0]), int(g[1]))
        metrics = pd.get("metrics", {k: pd[k] for k in ("coverage", "mean", "min", "max", "cv") if k in pd})
        if thick is None:
            metrics = dict(metrics, _no_thickness=True)
    if status is None and thick is None:
        raise InputError("expected a per-sample 'status' list or a 'paint.thickness' list", file=file)
    return {"status": status, "t": t, "events": ev, "thickness": thick, "grid": grid, "metrics": metrics}


def _map_status(ver: dict, t_log: np.ndarray, file) -> np.ndarray | None:
    st, tv = ver["status"], ver["t"]
    if st is None:
        return None
    if tv is None:
        if len(st) != len(t_log):
            raise InputError(f"the verification has {len(st)} samples, the run {len(t_log)}; "
                             "give 't' in the verification to match them by time", file=file, path="status")
        return st.astype(np.uint32)
    if len(tv) == len(t_log) and np.allclose(tv, t_log, rtol=0, atol=1e-9):
        return st.astype(np.uint32)
    j = np.clip(np.searchsorted(tv, t_log), 1, len(tv) - 1) if len(tv) > 1 else np.zeros(len(t_log), int)
    if len(tv) > 1:
        j = np.where(np.abs(t_log - tv[j - 1]) <= np.abs(tv[j] - t_log), j - 1, j)
    return st[j].astype(np.uint32)


def _own_limit_status(robot, q: np.ndarray, qd: np.ndarray | None) -> np.ndarray:
    """JOINT_LIMIT and VELOCITY bits from the model's own limits (used without a verification)."""
    st = np.zeros(len(q), np.uint32)
    lo, hi = robot.qlim
    st[np.any((q < lo) | (q > hi), axis=1)] |= STATUS_BITS["JOINT_LIMIT"]
    if qd is not None:
        vl = np.asarray(robot.vlim, float)
        st[np.any(np.abs(qd) > vl, axis=1)] |= STATUS_BITS["VELOCITY"]
    return st


def _events(status: np.ndarray, t: np.ndarray) -> list[dict]:
    out = []
    for name, bit in STATUS_BITS.items():
        on = (status & bit) != 0
        if not on.any():
            continue
        d = np.diff(np.concatenate([[0], on.astype(np.int8), [0]]))
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1):
            out.append({"check": name, "severity": "warning" if bit & WARNING_MASK else "violation",
                        "start": int(a), "end": int(b), "t_start": float(t[a]), "t_end": float(t[b])})
    out.sort(key=lambda e: (e["start"], e["check"]))
    return out


# ---------------------------------------------------------------- tessellation
def _cyl_side(r, z0, z1, n, outward=True, n_along=8):
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    c, s = np.cos(th), np.sin(th)
    zs = np.linspace(z0, z1, n_along + 1)
    v = np.concatenate([np.stack([r * c, r * s, np.full(n, z)], 1) for z in zs])
    i = np.arange(n)
    j = (i + 1) % n
    f = np.concatenate([np.concatenate([np.stack([k * n + i, k * n + j, (k + 1) * n + j], 1),
                                        np.stack([k * n + i, (k + 1) * n + j, (k + 1) * n + i], 1)])
                        for k in range(n_along)])
    return v, f if outward else f[:, ::-1]


def _disk(r, z, n, up=True, r_in=0.0):
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    c, s = np.cos(th), np.sin(th)
    i = np.arange(n)
    j = (i + 1) % n
    if r_in <= 0:
        v = np.concatenate([[[0.0, 0.0, z]], np.stack([r * c, r * s, np.full(n, z)], 1)])
        f = np.stack([np.zeros(n, int), 1 + i, 1 + j], 1)
    else:
        v = np.concatenate([np.stack([r_in * c, r_in * s, np.full(n, z)], 1),
                            np.stack([r * c, r * s, np.full(n, z)], 1)])
        f = np.concatenate([np.stack([i, n + i, n + j], 1), np.stack([i, n + j, j], 1)])
    return v, f if up else f[:, ::-1]


def _merge(parts):
    vs, fs, off = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def _uv_sphere(r, n_lon=24, n_lat=12, stretch=0.0):
    """A sphere (or, with ``stretch`` > 0, a capsule of straight length ``stretch`` along z)."""
    lat = np.linspace(0, np.pi, n_lat + 1)
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    LA, LO = np.meshgrid(lat, lon, indexing="ij")
    v = np.stack([r * np.sin(LA) * np.cos(LO), r * np.sin(LA) * np.sin(LO), r * np.cos(LA)], -1)
    v[..., 2] += np.where(LA < np.pi / 2, stretch / 2, -stretch / 2)
    v = v.reshape(-1, 3)
    f = []
    for a in range(n_lat):
        for b in range(n_lon):
            p00, p01 = a * n_lon + b, a * n_lon + (b + 1) % n_lon
            p10, p11 = p00 + n_lon, p01 + n_lon
            f += [(p00, p10, p11), (p00, p11, p01)]
    return v, np.array(f, int)


def _box(size, n=6, skip_top=False):
    """A box with each face split into n x n quads (so depth sorting works near it)."""
    h = np.asarray(size, float) / 2
    g = np.linspace(-1, 1, n + 1)
    A, Bm = np.meshgrid(g, g, indexing="ij")
    parts = []
    for ax in range(3):
        for sgn in (1.0, -1.0):
            if skip_top and ax == 2 and sgn > 0:
                continue
            u, w = (ax + 1) % 3, (ax + 2) % 3          # (u, w, ax) is right-handed
            P = np.zeros(A.shape + (3,))
            P[..., ax] = sgn
            P[..., u], P[..., w] = (A, Bm) if sgn > 0 else (Bm, A)
            v = (P * h).reshape(-1, 3)
            idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
            a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
            f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
            parts.append((v, f))
    return _merge(parts)


def tessellate_solid(solid, n_around: int = 32, skip: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of a cell solid in world coordinates: ``vertices (V, 3)``, ``faces (F, 3)``.

    Faces wind counter-clockwise seen from outside.  ``skip`` leaves out the
    surface drawn by the paint overlay: ``"outer"`` / ``"inner"`` (cylinder or
    pipe side) or ``"top"`` (a box's +z face).
    """
    s = solid.shape
    L = float(solid.length)
    if s == "cylinder":
        parts = [_disk(solid.radius, L / 2, n_around), _disk(solid.radius, -L / 2, n_around, up=False)]
        if skip != "outer":
            parts.append(_cyl_side(solid.radius, -L / 2, L / 2, n_around))
        v, f = _merge(parts)
    elif s == "pipe":
        parts = [_disk(solid.radius, L / 2, n_around, r_in=solid.inner_radius),
                 _disk(solid.radius, -L / 2, n_around, up=False, r_in=solid.inner_radius)]
        if skip != "outer":
            parts.append(_cyl_side(solid.radius, -L / 2, L / 2, n_around))
        if skip != "inner":
            parts.append(_cyl_side(solid.inner_radius, -L / 2, L / 2, n_around, outward=False))
        v, f = _merge(parts)
    elif s == "box":
        v, f = _box(solid.size, skip_top=skip == "top")
    elif s == "sphere":
        v, f = _uv_sphere(solid.radius)
    elif s == "capsule":
        v, f = _uv_sphere(solid.radius, stretch=L)
    elif s == "mesh":
        v, f = np.asarray(solid.vertices, float), np.asarray(solid.faces, int)
    else:
        raise InputError(f"cannot draw a solid of shape {s!r}", path=f"{solid.name}.shape")
    P = np.asarray(solid.pose, float)
    return v @ P[:3, :3].T + P[:3, 3], f


def _painted_side(solid, paint_cfg) -> str | None:
    if solid.shape in ("cylinder", "pipe"):
        return "inner" if solid.shape == "pipe" and paint_cfg is not None and paint_cfg.surface == "inner" \
            else "outer"
    return "top" if solid.shape == "box" else None


def _colormap(x: np.ndarray) -> np.ndarray:
    """Viridis RGB (0..1) of ``x`` in 0..1 (matplotlib's table)."""
    import matplotlib
    return np.asarray(matplotlib.colormaps["viridis"](np.clip(x, 0, 1))[..., :3], float)


def _block_mean(th: np.ndarray, grid, max_grid) -> tuple[np.ndarray, tuple]:
    """Thickness (nu, nv) averaged onto at most ``max_grid`` cells per direction."""
    nu, nv = grid
    du, dv = min(nu, max_grid[0]), min(nv, max_grid[1])
    T = th.reshape(nu, nv)
    iu = np.arange(nu) * du // nu
    iv = np.arange(nv) * dv // nv
    acc = np.zeros((du, dv))
    cnt = np.zeros((du, dv))
    np.add.at(acc, (iu[:, None], iv[None, :]), T)
    np.add.at(cnt, (iu[:, None], iv[None, :]), 1)
    return acc / cnt, (du, dv)


def _painted_surface(solid, paint_cfg, thickness, grid, vmin, vmax, max_grid=(96, 32)) -> Mesh | None:
    """The painted surface as quads coloured by thickness, following verify.paint's grid layout."""
    th, (du, dv) = _block_mean(thickness, grid, max_grid)
    P = np.asarray(solid.pose, float)
    if solid.shape in ("cylinder", "pipe"):
        inner = solid.shape == "pipe" and paint_cfg is not None and paint_cfg.surface == "inner"
        r = solid.inner_radius if inner else solid.radius
        th_ang = np.linspace(0, 2 * np.pi, du + 1)
        z = np.linspace(-solid.length / 2, solid.length / 2, dv + 1)
        A, Z = np.meshgrid(th_ang, z, indexing="ij")
        V = np.stack([r * np.cos(A), r * np.sin(A), Z], -1)
        outward = not inner
    elif solid.shape == "box":
        sx, sy, sz = solid.size
        u = np.linspace(-sx / 2, sx / 2, du + 1)
        w = np.linspace(-sy / 2, sy / 2, dv + 1)
        U, W = np.meshgrid(u, w, indexing="ij")
        V = np.stack([U, W, np.full_like(U, sz / 2)], -1)
        outward = True
    else:
        return None
    V = V.reshape(-1, 3)
    idx = lambda i, j: i * (dv + 1) + j  # noqa: E731
    f, cols = [], []
    span = vmax - vmin if vmax > vmin else 1.0
    C = _colormap((th - vmin) / span)
    for i in range(du):
        for j in range(dv):
            a, b, c, d = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
            tri = [(a, b, c), (a, c, d)] if outward else [(a, c, b), (a, d, c)]
            f += tri
            cols += [C[i, j], C[i, j]]
    return Mesh(name=f"{solid.name} (paint)", role="paint", vertices=V @ P[:3, :3].T + P[:3, 3],
                faces=np.array(f, int), face_colors=np.array(cols, float))


# ---------------------------------------------------------------- the scene
def _pick(T: int, max_samples: int) -> np.ndarray:
    if T <= max_samples:
        return np.arange(T)
    return np.unique(np.round(np.linspace(0, T - 1, max_samples)).astype(int))


def _positions(a) -> np.ndarray | None:
    if a is None:
        return None
    a = np.asarray(a, float)
    if a.shape[-2:] == (4, 4):
        return a[..., :3, 3]
    if a.shape[-1] == 3:
        return a
    return None


def build_scene(log, robot, *, episode: int = 0, cell=None, verification=None, max_samples: int = 2500,
                verification_file: str | None = None) -> Scene:
    """Build the replay scene of one episode.

    Parameters
    ----------
    log : RunLog
        ``q`` (T, B, n); ``ref["q_d"]`` (T, B, n) or ``ref["x_d"]`` (T, B, 4, 4) / (T, B, 3) gives the
        reference path; ``extra["target"]`` or ``extra["target_pos"]`` ((T, B, 3) or (T, B, 4, 4)) a target.
    robot : Robot
    episode : int
    cell : armtrack.verify.cell.Cell, optional
        Solids to draw and link radii (``cell.links.link_radius`` / ``tool_radius``).
    verification : Verification, dict or path, optional
        See the module docstring.  Without one, joint position and velocity
        limits are checked against the model so limit violations still show.
    max_samples : int
        At most this many shown samples (evenly spaced, first and last kept);
        a shown sample carries the OR of the status bits of the samples it stands for.

    Returns
    -------
    Scene
    """
    from armtrack.robot.kinematics import fkine_all

    q_all = np.asarray(log.q, float)
    if q_all.ndim != 3:
        raise InputError(f"expected q of shape (T, B, n), got {q_all.shape}", path="q")
    T, B, n = q_all.shape
    if n != robot.n:
        raise InputError(f"the run has {n} joints but the model {robot.name} has {robot.n}", path="q")
    if not 0 <= episode < B:
        raise InputError(f"expected an episode in 0 .. {B - 1}, got {episode}", path="episode")
    if T < 1:
        raise InputError("the run has no samples", path="t")
    if max_samples < 2:
        raise InputError(f"expected max_samples >= 2, got {max_samples}", path="max_samples")
    notes = []
    t_log = np.asarray(log.t, float)
    q = q_all[:, episode]
    qd = None if log.qd is None else np.asarray(log.qd, float)[:, episode]

    # Per-sample status at full resolution, then ORed into the shown samples.
    ver = None
    if verification is not None:
        ver = load_verification(verification, file=verification_file)
        status_full = _map_status(ver, t_log, verification_file)
        if status_full is None:
            notes.append("the verification has no per-sample status; limits checked against the model only")
            status_full = _own_limit_status(robot, q, qd)
    else:
        status_full = _own_limit_status(robot, q, qd)
        notes.append("no verification given: joint position and velocity limits checked against the model; "
                     "collisions not checked")

    idx = _pick(T, max_samples)
    K = len(idx)
    # Bucket b covers log samples [edge_b, edge_{b+1}).
    edges = np.concatenate([[0], (idx[1:] + idx[:-1] + 1) // 2, [T]])
    status = np.bitwise_or.reduceat(status_full, edges[:-1]).astype(np.uint32) if K < T else status_full.copy()

    qs = q[idx]
    if not np.all(np.isfinite(qs)):
        raise InputError("the run's joint positions contain NaN or inf", path="q")
    frames = fkine_all(robot, qs, include_tool=True)           # (K, n+2, 4, 4)
    org = frames[:, :, :3, 3]
    seglen = np.linalg.norm(np.diff(org, axis=1), axis=2)       # (K, n+1)
    keep = np.flatnonzero(seglen.max(axis=0) > 1e-9)
    segments = np.stack([keep, keep + 1], axis=1)

    lr = np.full(n, DEFAULT_LINK_RADIUS)
    tr = None
    if cell is not None and cell.links.link_radius is not None:
        r = np.asarray(cell.links.link_radius, float).ravel()
        lr = np.full(n, r[0]) if r.size == 1 else (r if r.size == n else lr)
    if cell is not None and cell.links.tool_radius is not None:
        tr = float(cell.links.tool_radius)
    rad_all = np.concatenate([lr, [tr if tr is not None else lr[-1]]])
    link_radius = rad_all[keep]

    tool_path = org[:, -1].copy()
    ref_path = None
    if "x_d" in log.ref:
        ref_path = _positions(np.asarray(log.ref["x_d"])[idx, episode])
    elif "q_d" in log.ref:
        qdes = np.asarray(log.ref["q_d"], float)[idx, episode]
        if np.all(np.isfinite(qdes)):
            ref_path = fkine_all(robot, qdes, include_tool=True)[:, -1, :3, 3]
    target_path = None
    for k in ("target", "target_pos", "est.target"):
        if k in log.extra:
            a = np.asarray(log.extra[k])
            if a.ndim >= 3 and a.shape[0] == T and a.shape[1] == B:
                target_path = _positions(a[idx, episode])
            if target_path is not None:
                break

    colors = np.tile(np.array(COLORS["robot"]), (K, 1))
    colors[(status & WARNING_MASK) != 0] = COLORS["warning"]
    colors[(status & VIOLATION_MASK) != 0] = COLORS["violation"]

    # Cell solids; the workpiece coloured by film thickness when there is one.
    meshes, paint = [], None
    thick = None if ver is None else ver["thickness"]
    if cell is not None:
        wp = cell.workpiece
        paint_mesh = None
        if thick is not None and wp is not None:
            grid = ver["grid"] or (tuple(cell.paint.grid) if cell.paint is not None else None)
            if grid is None or grid[0] * grid[1] != thick.size:
                notes.append(f"paint thickness has {thick.size} cells, which does not match the cell's grid "
                             f"{grid}; not shown")
            elif _painted_side(wp, cell.paint) is None:
                notes.append(f"paint on a {wp.shape} workpiece is not drawn")
            else:
                um = thick * 1e6
                vmin, vmax = float(np.nanmin(um)), float(np.nanmax(um))
                paint_mesh = _painted_surface(wp, cell.paint, um, grid, vmin, vmax)
                paint = {"solid": wp.name, "min": vmin, "max": vmax, "mean": float(np.nanmean(um)),
                         "unit": "um", "colormap": _colormap(np.linspace(0, 1, 11)).tolist(),
                         "metrics": ver.get("metrics", {})}
        for s in cell.solids:
            skip = _painted_side(s, cell.paint) if (paint_mesh is not None and s is wp) else None
            if s.shape == "mesh" and len(s.faces) > 20000:
                notes.append(f"{s.name}: mesh of {len(s.faces)} faces drawn as its bounding box")
                lo, hi = s.vertices.min(0), s.vertices.max(0)
                P = np.asarray(s.pose, float)
                v, f = _box(hi - lo)
                v = (v + (lo + hi) / 2) @ P[:3, :3].T + P[:3, 3]
            else:
                v, f = tessellate_solid(s, skip=skip)
            col = COLORS["workpiece" if s.role == "workpiece" else "obstacle"]
            meshes.append(Mesh(s.name, s.role, v, f, np.tile(np.array(col), (len(f), 1))))
        if paint_mesh is not None:
            meshes.append(paint_mesh)
    elif thick is not None:
        notes.append("the verification has paint thickness; give the cell file to place it on the workpiece")
    if ver is not None and thick is None and ver["metrics"].get("_no_thickness"):
        notes.append("the verification has paint metrics but no per-cell thickness (paint.thickness); "
                     "the workpiece is not coloured")

    return Scene(robot_name=robot.name, t=t_log[idx], index=idx, frames=frames, segments=segments,
                 link_radius=link_radius, joint_radius=float(1.15 * link_radius.max()) if len(keep) else 0.05,
                 tool_path=tool_path, ref_path=ref_path, target_path=target_path, status=status,
                 robot_color=colors, events=_events(status, t_log[idx]), meshes=tuple(meshes), paint=paint,
                 notes=notes)


def _r(a, nd=5):
    return np.round(np.asarray(a, float), nd).tolist()


def scene_to_dict(scene: Scene) -> dict:
    """JSON-ready form of a scene (what the HTML viewer embeds)."""
    lo, hi = scene.bounds()
    st = scene.status
    return {
        "format": "armtrack.replay/1",
        "robot": scene.robot_name,
        "t": _r(scene.t, 6),
        "origins": _r(scene.frames[:, :, :3, 3]),
        "tool_axes": _r(scene.frames[:, -1, :3, :3]),
        "segments": scene.segments.tolist(),
        "link_radius": _r(scene.link_radius),
        "joint_radius": float(scene.joint_radius),
        "tool_path": _r(scene.tool_path),
        "ref_path": None if scene.ref_path is None else _r(scene.ref_path),
        "target_path": None if scene.target_path is None else _r(scene.target_path),
        "status": None if st is None else st.astype(int).tolist(),
        "bits": STATUS_BITS,
        "violation_mask": VIOLATION_MASK,
        "warning_mask": WARNING_MASK,
        "robot_color": _r(scene.robot_color, 3),
        "colors": {k: list(v) for k, v in COLORS.items()},
        "events": scene.events,
        "meshes": [{"name": m.name, "role": m.role, "vertices": _r(m.vertices), "faces": m.faces.tolist(),
                    "colors": _r(m.face_colors, 3)} for m in scene.meshes],
        "paint": scene.paint,
        "bounds": [_r(lo), _r(hi)],
        "notes": scene.notes,
    }


# ---------------------------------------------------------------- live viewer (viser)
def _rgb255(c):
    return tuple(int(round(255 * x)) for x in c)


def serve(scene: Scene, *, host: str = "127.0.0.1", port: int = 8080, block: bool = True, fps: float = 30.0):
    """Show ``scene`` in a live viser viewer bound to ``host`` (loopback by default).

    Parameters
    ----------
    host : str
        Must be a loopback address; anything else is refused (the viewer has
        no authentication).
    block : bool
        Run the playback loop until interrupted; with False, return the
        ``(server, stop)`` pair after starting a playback thread (``stop()``
        ends the thread and the server).
    """
    import ipaddress
    import threading
    import time

    try:
        if not ipaddress.ip_address(host).is_loopback:
            raise ValueError
    except ValueError:
        raise InputError(f"the live viewer binds to a loopback address only, got {host!r}", path="host") from None
    try:
        import viser
    except ImportError:
        raise InputError("the live viewer needs viser (pip install viser); use --html for an offline file",
                         path="viser") from None

    server = viser.ViserServer(host=host, port=port, verbose=False)
    sc = server.scene
    sc.set_up_direction("+z")
    for k, m in enumerate(scene.meshes):
        col = np.mean(m.face_colors, axis=0)
        if m.role == "paint":
            # Vertex colours are not in add_mesh_simple; bake the colour map as a point cloud overlay.
            cen = m.vertices[m.faces].mean(axis=1)
            sc.add_point_cloud(f"/cell/paint{k}", cen.astype(np.float32),
                               (255 * m.face_colors).astype(np.uint8), point_size=0.01)
        else:
            sc.add_mesh_simple(f"/cell/{k}_{m.role}", m.vertices.astype(np.float32), m.faces.astype(np.uint32),
                               color=_rgb255(col), side="double")
    sc.add_line_segments("/paths/tool", np.stack([scene.tool_path[:-1], scene.tool_path[1:]], 1),
                         _rgb255(COLORS["tool_path"]), thickness=0.004)
    if scene.ref_path is not None:
        sc.add_line_segments("/paths/reference", np.stack([scene.ref_path[:-1], scene.ref_path[1:]], 1),
                             _rgb255(COLORS["reference"]), thickness=0.003)
    seg = scene.segment_points()
    widths = 2 * scene.link_radius
    links = [sc.add_line_segments(f"/robot/link{s}", seg[0, s:s + 1], _rgb255(scene.robot_color[0]),
                                  thickness=float(widths[s])) for s in range(len(scene.segments))]
    joints = sc.add_point_cloud("/robot/joints", scene.frames[0, :, :3, 3].astype(np.float32),
                                _rgb255(COLORS["joint"]), point_size=float(2 * scene.joint_radius),
                                point_shape="circle")
    target = None
    if scene.target_path is not None:
        target = sc.add_icosphere("/target", radius=0.02, color=_rgb255(COLORS["target"]),
                                  position=scene.target_path[0])

    gui = server.gui
    playing = gui.add_checkbox("Play", initial_value=False)
    slider = gui.add_slider("Sample", min=0, max=max(scene.K - 1, 1), step=1, initial_value=0)
    label = gui.add_markdown("")

    def show(i: int):
        i = int(np.clip(i, 0, scene.K - 1))
        c = np.tile(np.array(_rgb255(scene.robot_color[i]), np.uint8), (1, 2, 1))
        with server.atomic():
            for s, h in enumerate(links):
                h.points = seg[i, s:s + 1]
                h.colors = c
            joints.points = scene.frames[i, :, :3, 3].astype(np.float32)
            if target is not None:
                target.position = scene.target_path[i]
        bits = [nm for nm, b in STATUS_BITS.items() if scene.status is not None and scene.status[i] & b]
        label.content = f"t = {scene.t[i]:.3f} s" + (f" — **{', '.join(bits)}**" if bits else "")

    slider.on_update(lambda _e: show(slider.value))
    show(0)
    stop_ev = threading.Event()

    def loop():
        t0, i0 = time.monotonic(), 0
        while not stop_ev.is_set():
            if playing.value and scene.K > 1:
                dt = time.monotonic() - t0
                i = int(np.searchsorted(scene.t, scene.t[i0] + dt))
                if i >= scene.K:
                    i0, t0, i = 0, time.monotonic(), 0
                slider.value = i
            else:
                t0, i0 = time.monotonic(), int(slider.value)
            stop_ev.wait(1.0 / fps)

    def stop():
        stop_ev.set()
        th.join(timeout=2.0)
        server.stop()

    if block:
        th = threading.current_thread()
        try:
            loop()
        except KeyboardInterrupt:
            pass
        finally:
            stop_ev.set()
            server.stop()
        return None
    th = threading.Thread(target=loop, name="armtrack-replay", daemon=True)
    th.start()
    return server, stop
