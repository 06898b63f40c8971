"""Clearance between the robot and its cell, and between the robot's own links.

Robot links are *bodies*: by default a capsule per link, fitted between the
origins of consecutive DH frames (``fkine_all``: link ``i`` runs from frame
``i-1`` to frame ``i``), plus a ``tool`` capsule from the flange to the TCP;
a link may instead carry a mesh fixed in its DH frame.  Segments of zero
length (coincident frame origins) are dropped.

Exact signed distances come from coal (``coal.distance`` with a
``DistanceRequest``/``DistanceResult``; negative means penetration for
primitive pairs; a triangle mesh reports 0 when touching or interpenetrating).
Only a few pairs per sample are queried: a NumPy broad phase bounds every
pair's distance from below (point-to-segment distance to the solid's bounding
sphere for link-vs-cell pairs, bounding spheres for link-vs-link pairs), and
pairs are refined in order of increasing bound until no remaining bound is
below the best exact distance found.  The per-sample minimum and its pair are
therefore exact, yet most samples cost one or two coal queries.

Self-collision skips adjacent bodies (they share a joint), pairs listed in
``allowed_contacts``, and pairs that overlap by construction: two capsules
separated along the chain by less than the sum of their radii always touch
(the "always in collision" pairs that MoveIt's setup assistant disables).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armtrack.errors import InputError
from armtrack.robot.model import Robot
from armtrack.verify.cell import Cell, LinkGeometry, Solid

__all__ = ["DEFAULT_LINK_RADIUS", "RobotBodies", "ClearanceResult", "coal_geometry", "pipe_mesh", "robot_bodies",
           "body_poses", "clearances", "capsule_rotation"]

DEFAULT_LINK_RADIUS = 0.05  # m


def _coal():
    import coal
    return coal


def coal_geometry(solid: Solid):
    """The coal collision geometry of a solid, in its own frame."""
    coal = _coal()
    s = solid.shape
    if s == "cylinder":
        return coal.Cylinder(solid.radius, solid.length)
    if s == "box":
        return coal.Box(*map(float, solid.size))
    if s == "sphere":
        return coal.Sphere(solid.radius)
    if s == "capsule":
        return coal.Capsule(solid.radius, solid.length)
    if s == "pipe":
        return _bvh(*pipe_mesh(solid.inner_radius, solid.radius, solid.length))
    if s == "mesh":
        if solid.convex:
            from scipy.spatial import ConvexHull
            v = np.asarray(solid.vertices, float)
            return _convex(v[ConvexHull(v).vertices])
        return _bvh(np.asarray(solid.vertices, float), np.asarray(solid.faces, np.int64))
    raise InputError(f"unknown shape {s!r}", path="shape")


def pipe_mesh(r_in: float, r_out: float, length: float, sections: int = 128):
    """Closed triangle mesh of a tube (axis z, centred): vertices (4S, 3), faces (8S, 3), outward normals.

    The faceted walls are inscribed in the true cylinders; with 128 sections
    the radial error is below 0.03 % of the radius.
    """
    S = sections
    a = 2 * np.pi * np.arange(S) / S
    c, s = np.cos(a), np.sin(a)
    h = length / 2
    ring = lambda r, z: np.stack([r * c, r * s, np.full(S, z)], axis=1)  # noqa: E731
    v = np.concatenate([ring(r_out, -h), ring(r_out, h), ring(r_in, -h), ring(r_in, h)])
    i = np.arange(S)
    j = (i + 1) % S
    ob, ot, ib, it = i, S + i, 2 * S + i, 3 * S + i
    obj, otj, ibj, itj = j, S + j, 2 * S + j, 3 * S + j
    f = np.concatenate([
        np.stack([ob, obj, otj], 1), np.stack([ob, otj, ot], 1),     # outer wall, normals out
        np.stack([ib, itj, ibj], 1), np.stack([ib, it, itj], 1),     # inner wall, normals to the axis
        np.stack([ot, otj, itj], 1), np.stack([ot, itj, it], 1),     # top ring
        np.stack([ob, ibj, obj], 1), np.stack([ob, ib, ibj], 1),     # bottom ring
    ])
    return v, f.astype(np.int64)


def _convex(points: np.ndarray):
    """coal.Convex hull of a small point set (hull facets from SciPy's Qhull)."""
    from scipy.spatial import ConvexHull, QhullError
    coal = _coal()
    try:
        h = ConvexHull(points)
    except QhullError:
        # Nearly flat parts (a thin pipe sector far from the axis) defeat Qhull's precision
        # checks; joggling the input still gives a valid (simplicial) hull of the same points.
        h = ConvexHull(points, qhull_options="QJ")
    pts = coal.StdVec_Vec3s()
    for p in points:
        pts.append(np.asarray(p, float))
    tris = coal.StdVec_Triangle()
    for a, b, c in h.simplices:
        tris.append(coal.Triangle(int(a), int(b), int(c)))
    return coal.Convex(pts, tris)


PIPE_SECTORS = 96
PIPE_TOL = 1e-3   # m, largest deviation of a pipe's flat sector faces from its true radius


def solid_parts(solid: Solid) -> list:
    """Convex parts of a solid for the distance queries.

    Most solids are one part.  A ``pipe`` is split into ``PIPE_SECTORS``
    convex sectors (flat-faced wedges between the inner and outer radius), so
    the broad phase can skip the far side of the tube and each exact query is
    a cheap convex one; a robot inside a tube is otherwise equidistant from
    most of a mesh's triangles, the worst case of a BVH query.  The flat inner
    faces stand ``r_in (1 - cos(pi / S))`` (0.08 %) inside the true bore, so
    the tube is modelled slightly thicker towards the axis (conservative).

    Returns
    -------
    list of (geometry, pose (4, 4) world, centre (3,) world, radius)
    """
    if solid.shape != "pipe":
        c, r = solid.bounding_sphere()
        return [(coal_geometry(solid), solid.pose, c, r)]
    r_in, r_out = solid.inner_radius, solid.radius
    # Sectors so the flat faces deviate from the true radius by <= PIPE_TOL,
    # and axial pieces about as long as a sector is wide.
    S = int(min(PIPE_SECTORS, max(12, np.ceil(np.pi / np.arccos(1.0 - min(PIPE_TOL / r_out, 0.5))))))
    Z = int(min(16, max(1, np.ceil(solid.length / (2 * np.pi * r_out / S)))))
    ro = r_out / np.cos(np.pi / S)   # outer faces tangent to the true outer cylinder (conservative)
    out = []
    for k in range(S):
        a0, a1 = 2 * np.pi * k / S, 2 * np.pi * (k + 1) / S
        for m in range(Z):
            z0 = -solid.length / 2 + solid.length * m / Z
            z1 = z0 + solid.length / Z
            pts = np.array([[r * np.cos(a), r * np.sin(a), z] for r in (r_in, ro)
                            for a in (a0, a1) for z in (z0, z1)])
            cen = pts.mean(axis=0)
            rad = float(np.max(np.linalg.norm(pts - cen, axis=1)))
            local = np.eye(4)
            local[:3, 3] = cen
            pose = solid.pose @ local
            out.append((_convex(pts - cen), pose, pose[:3, 3].copy(), rad))
    return out


def _solid_lower_bound(solid: Solid, c: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Lower bound of the distance from spheres (centres c (..., 3), radii r (...)) to a solid.

    Exact point-to-solid distances for boxes, cylinders and pipes (a 2-D
    rectangle distance in the (radius, height) plane of a solid of
    revolution), minus r; other shapes give -inf (no extra bound).
    """
    Rw, pw = solid.pose[:3, :3], solid.pose[:3, 3]
    cl = (c - pw) @ Rw                      # centres in the solid's frame
    if solid.shape == "box":
        e = np.maximum(np.abs(cl) - solid.size / 2, 0.0)
        return np.linalg.norm(e, axis=-1) - r
    if solid.shape in ("cylinder", "pipe"):
        rho = np.hypot(cl[..., 0], cl[..., 1])
        r_in = solid.inner_radius if solid.shape == "pipe" else 0.0
        dr = np.maximum(np.maximum(r_in - rho, rho - solid.radius), 0.0)
        dz = np.maximum(np.abs(cl[..., 2]) - solid.length / 2, 0.0)
        return np.hypot(dr, dz) - r
    return np.full(np.shape(r), -np.inf)


def _bvh(v, f):
    coal = _coal()
    m = coal.BVHModelOBBRSS()
    m.beginModel(len(f), len(v))
    m.addVertices(v)
    m.addTriangles(f)
    m.endModel()
    return m


def distance_request():
    """coal DistanceRequest with GJK/EPA tolerances of 1e-9 (default 1e-6 leaves ~1e-7 m errors)."""
    coal = _coal()
    req = coal.DistanceRequest()
    req.gjk_tolerance = 1e-9
    req.epa_tolerance = 1e-9
    return req


def capsule_rotation(u: np.ndarray) -> np.ndarray:
    """Rotations whose z axis is the unit vector ``u``.

    Parameters
    ----------
    u : (..., 3) unit vectors

    Returns
    -------
    (..., 3, 3) ndarray
    """
    u = np.asarray(u, float)
    # Helper axis: world x unless u is nearly parallel to it.
    h = np.zeros_like(u)
    use_y = np.abs(u[..., 0]) > 0.9
    h[..., 0] = ~use_y
    h[..., 1] = use_y
    x = np.cross(h, u)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(u, x)
    return np.stack([x, y, u], axis=-1)


@dataclass(frozen=True, eq=False)
class RobotBodies:
    """The collision bodies of one robot.

    Attributes
    ----------
    names : tuple of str
        ``link1`` .. ``linkn`` and ``tool`` (dropped ones excluded).
    segment : (B,) int
        For capsules, the segment index k (frames k -> k+1 of
        ``fkine_all(..., include_tool=True)``); for meshes, -1.
    frame : (B,) int
        For meshes, the frame index the mesh is fixed to; -1 for capsules.
    radius : (B,) float
        Capsule radius, or the mesh's bounding-sphere radius (m).
    solids : tuple of (Solid or None)
        Mesh solids (pose = mesh pose in its link frame), ``None`` for capsules.
    self_pairs : (P, 2) int
        Body index pairs checked for self-collision.
    excluded_self : tuple of (str, str, str)
        Pairs not checked and why ("adjacent", "allowed", "always touching").
    """

    names: tuple
    segment: np.ndarray
    frame: np.ndarray
    radius: np.ndarray
    solids: tuple
    self_pairs: np.ndarray
    excluded_self: tuple


def robot_bodies(robot: Robot, links: LinkGeometry | None = None, q_ref=None) -> RobotBodies:
    """Build the collision bodies of ``robot``.

    Parameters
    ----------
    robot : Robot
    links : LinkGeometry, optional
        Radii, meshes, allowed contacts; defaults give 0.05 m capsules.
    q_ref : (n,) array_like, optional
        Configuration used to measure segment lengths (default zeros); for
        revolute chains the lengths do not depend on it.
    """
    from armtrack.robot.kinematics import fkine_all

    links = links or LinkGeometry()
    n = robot.n
    if links.link_radius is None:
        lr = np.full(n, DEFAULT_LINK_RADIUS)
    else:
        lr = np.asarray(links.link_radius, float)
        if lr.size == 1:
            lr = np.full(n, float(lr.ravel()[0]))
        if lr.shape != (n,):
            raise InputError(f"expected {n} link radii for {robot.name}, got {lr.size}", path="robot.link_radius")
    tr = float(links.tool_radius) if links.tool_radius is not None else float(lr[-1])
    q_ref = np.zeros(n) if q_ref is None else np.asarray(q_ref, float)
    F = fkine_all(robot, q_ref, include_tool=True)
    org = F[:, :3, 3]
    seglen = np.linalg.norm(np.diff(org, axis=0), axis=1)  # (n+1,)
    any_prismatic = bool(np.any(robot.prismatic))

    names, seg, frame, rad, solids, lengths = [], [], [], [], [], []
    for k in range(n + 1):
        nm = f"link{k + 1}" if k < n else "tool"
        if nm in links.link_meshes:
            s = links.link_meshes[nm]
            c, r = s.local_bounding_sphere()
            names.append(nm)
            seg.append(-1)
            frame.append(k + 1)
            rad.append(r)
            solids.append(s)
            lengths.append(np.nan)
            continue
        if seglen[k] < 1e-9 and not (any_prismatic and k < n and robot.prismatic[k]):
            continue
        names.append(nm)
        seg.append(k)
        frame.append(-1)
        rad.append(lr[k] if k < n else tr)
        solids.append(None)
        lengths.append(seglen[k])
    B = len(names)
    excluded, pairs = [], []
    allowed = {frozenset(p) for p in links.allowed_contacts}
    for i in range(B):
        for j in range(i + 1, B):
            why = None
            if j == i + 1:
                why = "adjacent"
            elif frozenset((names[i], names[j])) in allowed:
                why = "allowed"
            elif seg[i] >= 0 and seg[j] >= 0 and not any_prismatic:
                between = sum(lengths[m] for m in range(i + 1, j))
                if between < rad[i] + rad[j]:
                    why = "always touching"
            if why is None:
                pairs.append((i, j))
            else:
                excluded.append((names[i], names[j], why))
    if not links.self_collision:
        excluded += [(names[i], names[j], "self_collision = false") for i, j in pairs]
        pairs = []
    return RobotBodies(names=tuple(names), segment=np.array(seg, int), frame=np.array(frame, int),
                       radius=np.array(rad, float), solids=tuple(solids),
                       self_pairs=np.array(pairs, int).reshape(-1, 2), excluded_self=tuple(excluded))


def body_poses(bodies: RobotBodies, frames: np.ndarray):
    """World poses and swept segments of every body at every sample.

    Parameters
    ----------
    bodies : RobotBodies
    frames : (T, n+2, 4, 4)
        ``fkine_all(robot, q, include_tool=True)``.

    Returns
    -------
    R : (T, B, 3, 3)   body rotations (capsule z along its segment)
    p : (T, B, 3)      body origins (capsule centre)
    a, b : (T, B, 3)   swept-sphere segment ends (a == b == bounding centre for meshes)
    half : (T, B)      capsule half lengths (0 for meshes)
    """
    T = frames.shape[0]
    B = len(bodies.names)
    R = np.empty((T, B, 3, 3))
    p = np.empty((T, B, 3))
    a = np.empty((T, B, 3))
    b = np.empty((T, B, 3))
    half = np.zeros((T, B))
    org = frames[:, :, :3, 3]
    for j in range(B):
        k = bodies.segment[j]
        if k >= 0:
            a[:, j], b[:, j] = org[:, k], org[:, k + 1]
            d = b[:, j] - a[:, j]
            L = np.linalg.norm(d, axis=-1)
            u = np.where(L[:, None] > 1e-12, d / np.where(L > 1e-12, L, 1.0)[:, None], [0.0, 0.0, 1.0])
            R[:, j] = capsule_rotation(u)
            p[:, j] = (a[:, j] + b[:, j]) / 2
            half[:, j] = L / 2
        else:
            s = bodies.solids[j]
            W = frames[:, bodies.frame[j]] @ s.pose
            R[:, j] = W[:, :3, :3]
            p[:, j] = W[:, :3, 3]
            c, _ = s.local_bounding_sphere()
            a[:, j] = b[:, j] = W[:, :3, :3] @ c + W[:, :3, 3]
    return R, p, a, b, half


def _point_segment_distance(c, a, b):
    """|c - closest point of segment ab|; broadcasting (..., 3) -> (...)."""
    d = b - a
    dd = np.einsum("...i,...i->...", d, d)
    s = np.einsum("...i,...i->...", c - a, d) / np.where(dd > 0, dd, 1.0)
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(a + s[..., None] * d - c, axis=-1)


@dataclass(frozen=True, eq=False)
class ClearanceResult:
    """Per-sample minimum distances (m).

    Attributes
    ----------
    env : (T,) float
        Minimum signed distance between any robot body and any cell solid
        (``inf`` with no solids).
    env_pair : (T, 2) int
        (body index, solid index) of that minimum (-1 when none).
    self : (T,) float
        Minimum distance over the checked link pairs (``inf`` when none).
    self_pair : (T, 2) int
        (body index, body index).
    body_names, solid_names : tuple of str
    env_queries, self_queries : int
        Exact coal distance queries made.
    env_pairs_total, self_pairs_total : int
        Pairs per sample before the broad phase (a pipe counts once per sector).
    """

    env: np.ndarray
    env_pair: np.ndarray
    self: np.ndarray
    self_pair: np.ndarray
    body_names: tuple
    solid_names: tuple
    env_queries: int
    self_queries: int
    env_pairs_total: int
    self_pairs_total: int

    def env_pair_names(self, t: int) -> tuple[str, str] | None:
        i, j = self.env_pair[t]
        return None if i < 0 else (self.body_names[i], self.solid_names[j])

    def self_pair_names(self, t: int) -> tuple[str, str] | None:
        i, j = self.self_pair[t]
        return None if i < 0 else (self.body_names[i], self.body_names[j])


def _refine(lb: np.ndarray, query):
    """Exact per-row minimum of pair distances, given lower bounds.

    Parameters
    ----------
    lb : (T, P) lower bounds of each pair's distance
    query : callable (t, pair) -> exact distance

    Returns
    -------
    best (T,), arg (T,) pair index (-1 if P == 0), number of queries.
    """
    T, P = lb.shape
    best = np.full(T, np.inf)
    arg = np.full(T, -1, int)
    if P == 0 or T == 0:
        return best, arg, 0
    order = np.argsort(lb, axis=1)
    rows = np.arange(T)
    nq = 0
    for r in range(P):
        pr = order[:, r]
        need = np.flatnonzero(lb[rows, pr] < best)
        if need.size == 0:
            break
        nq += need.size
        for t in need.tolist():
            k = int(pr[t])
            d = query(t, k)
            if d < best[t]:
                best[t] = d
                arg[t] = k
    return best, arg, nq


def clearances(robot: Robot, frames: np.ndarray, cell: Cell, bodies: RobotBodies | None = None,
               self_collision: bool = True) -> ClearanceResult:
    """Minimum robot-cell and link-link distances at every sample.

    Parameters
    ----------
    robot : Robot
    frames : (T, n+2, 4, 4)
        ``fkine_all(robot, q, include_tool=True)`` for the T samples.
    cell : Cell
    bodies : RobotBodies, optional
        Default ``robot_bodies(robot, cell.links)``.
    self_collision : bool

    Returns
    -------
    ClearanceResult
    """
    coal = _coal()
    frames = np.asarray(frames, float)
    if frames.ndim != 4 or frames.shape[1:] != (robot.n + 2, 4, 4):
        raise InputError(f"expected frames of shape (T, {robot.n + 2}, 4, 4), got {frames.shape}",
                         path="frames")
    bodies = bodies or robot_bodies(robot, cell.links)
    T = frames.shape[0]
    R, p, a, b, half = body_poses(bodies, frames)
    B = len(bodies.names)
    geoms = []
    for j in range(B):
        if bodies.segment[j] >= 0:
            geoms.append(coal.Capsule(float(bodies.radius[j]), float(2 * half[0, j])))
        else:
            geoms.append(coal_geometry(bodies.solids[j]))
    varying = [bodies.segment[j] >= 0 and np.ptp(half[:, j]) > 1e-12 for j in range(B)]
    req = distance_request()
    res = coal.DistanceResult()
    tf_a, tf_b = coal.Transform3s(), coal.Transform3s()

    def set_body(tf, t, j):
        if varying[j]:
            geoms[j].halfLength = float(half[t, j])
        tf.setRotation(R[t, j])
        tf.setTranslation(p[t, j])

    # ---- robot vs cell
    solids = cell.solids
    allowed = {frozenset(x) for x in cell.links.allowed_contacts}
    env_pairs = [(j, o) for j in range(B) for o in range(len(solids))
                 if frozenset((bodies.names[j], solids[o].name)) not in allowed]
    sparts = [solid_parts(s_) for s_ in solids]
    sgeom = [[g for g, _, _, _ in ps] for ps in sparts]
    stf = [[coal.Transform3s(np.ascontiguousarray(P[:3, :3]), np.ascontiguousarray(P[:3, 3]))
            for _, P, _, _ in ps] for ps in sparts]
    pcen = [np.array([c for _, _, c, _ in ps]) for ps in sparts]
    prad = [np.array([r for _, _, _, r in ps]) for ps in sparts]
    n_parts = 0
    if env_pairs:
        jj = np.array([e[0] for e in env_pairs])
        oo = np.array([e[1] for e in env_pairs])
        spheres = [s_.bounding_sphere() for s_ in solids]
        C = np.array([c for c, _ in spheres])[oo]          # (P, 3)
        Rs = np.array([r for _, r in spheres])[oo]         # (P,)
        lb = _point_segment_distance(C[None], a[:, jj], b[:, jj]) - bodies.radius[jj] - Rs
        # A second, often tighter bound from each body's bounding sphere to the whole solid.
        mid = (a + b) / 2
        brad = bodies.radius[None] + np.linalg.norm(b - a, axis=-1) / 2
        sl = np.stack([_solid_lower_bound(s_, mid, brad) for s_ in solids], axis=-1)   # (T, B, O)
        lb = np.maximum(lb, sl[:, jj, oo])
        count = [0]

        def q_env(t, k):
            j, o = env_pairs[k]
            set_body(tf_a, t, j)
            if len(sgeom[o]) == 1:
                res.clear()
                count[0] += 1
                return coal.distance(geoms[j], tf_a, sgeom[o][0], stf[o][0], req, res)
            # A solid made of many convex parts (a pipe): refine over its parts the same way.
            plb = _point_segment_distance(pcen[o], a[t, j], b[t, j]) - bodies.radius[j] - prad[o]
            best = np.inf
            for m in np.argsort(plb):
                if plb[m] >= best:
                    break
                res.clear()
                count[0] += 1
                best = min(best, coal.distance(geoms[j], tf_a, sgeom[o][m], stf[o][m], req, res))
            return best

        env, earg, _ = _refine(lb, q_env)
        env_q = count[0]
        env_pair = np.array(env_pairs + [(-1, -1)])[earg]
        n_parts = sum(len(sgeom[o]) for _, o in env_pairs)
    else:
        env, env_q = np.full(T, np.inf), 0
        env_pair = np.full((T, 2), -1)

    # ---- link vs link
    sp = bodies.self_pairs if self_collision else np.zeros((0, 2), int)
    if len(sp):
        mid = (a + b) / 2
        brad = bodies.radius[None] + np.linalg.norm(b - a, axis=-1) / 2     # (T, B)
        i0, i1 = sp[:, 0], sp[:, 1]
        lb = np.linalg.norm(mid[:, i0] - mid[:, i1], axis=-1) - brad[:, i0] - brad[:, i1]

        def q_self(t, k):
            i, j = sp[k]
            set_body(tf_a, t, i)
            set_body(tf_b, t, j)
            res.clear()
            return coal.distance(geoms[i], tf_a, geoms[j], tf_b, req, res)

        slf, sarg, self_q = _refine(lb, q_self)
        self_pair = np.where(sarg[:, None] >= 0, np.vstack([sp, [[-1, -1]]])[sarg], -1)
    else:
        slf, self_q = np.full(T, np.inf), 0
        self_pair = np.full((T, 2), -1)
    return ClearanceResult(env=env, env_pair=env_pair, self=slf, self_pair=self_pair,
                           body_names=bodies.names, solid_names=tuple(s.name for s in solids),
                           env_queries=int(env_q), self_queries=int(self_q),
                           env_pairs_total=n_parts, self_pairs_total=len(sp))
