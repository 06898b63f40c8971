"""Import a serial chain from a URDF file as an equivalent standard-DH robot.

The file is parsed by yourdfpy.  The chain from ``base_link`` (default: the
tree's root) to ``tip_link`` (default: the end of the only branch that holds
movable joints) is converted as follows.

1. At the zero configuration every movable joint ``i`` gives an axis *line*
   in the base-link frame: the joint frame's origin and its ``axis`` vector.
   A prismatic joint's line is taken through its joint frame origin; any
   parallel line gives the same motion.
2. Standard DH frames are placed on those lines (frame ``i-1`` has ``z``
   along joint ``i``'s axis, pointing the way the URDF axis points, so
   ``q_dh = q_urdf`` with no sign change):

   * skew axes: ``x_i`` is the common normal from axis ``i`` to ``i+1``;
   * intersecting axes: ``x_i = ±(z_{i-1} × z_i)``, the sign closest to
     ``x_{i-1}``; the origin is the intersection;
   * parallel axes: the normal through ``o_{i-1}`` (so ``d_i = 0``); for
     coincident axes ``x_i = x_{i-1}``.

   Frame 0 sits on axis 1 at the foot of the perpendicular from the base-link
   origin (so a base height shows up as ``d_1``) with ``x_0 = x_1`` at zero;
   frame ``n`` is frame ``n-1`` moved by the last joint (``a_n = alpha_n = 0``).
   ``theta``/``d`` at zero become joint offsets; the ``base`` and ``tool``
   transforms carry the rest, so FK equals the URDF's at every configuration.
3. Inertials of every URDF link rigidly attached to a DH link (fixed-joint
   children, fixed side branches and everything after the tip) are merged
   (parallel-axis theorem) and expressed in that DH link's frame.  Links
   rigid with the base are dropped (they do not change joint torques).
4. Limits: position (``lower``/``upper``; continuous joints get
   ``[-inf, inf]``), ``velocity`` and ``effort`` (0 or missing means unknown,
   i.e. ``inf``); ``<dynamics damping friction>`` become viscous and Coulomb
   friction.

Nearly parallel axes (a URDF that writes pi as 3.1416, say) have a common
normal far away: the DH rows then hold huge ``d`` values of opposite sign.
FK stays exact up to round-off (about 1e-16 times those values), but such a
table is better replaced by exact numbers.

Side branches that hold movable joints are allowed only when ``tip_link`` is
given; they are then frozen at their zero position and merged as rigid
bodies.  Floating, planar and mimic joints are rejected.  Every failure is a
:class:`armtrack.errors.ModelError` naming the file and the element.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from armtrack.errors import InputError, ModelError
from armtrack.robot.model import MAX_ABS, Link, Robot

__all__ = ["load_urdf", "urdf_link_poses"]

_MOVABLE = ("revolute", "continuous", "prismatic")
_TOL = 1e-9


def _float(v, file: str, path: str, inf_ok: bool = False):
    """A number of the URDF (yourdfpy leaves some as strings): finite (or inf where allowed), |x| <= MAX_ABS."""
    if v is None:
        return None
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ModelError(f"expected a number, got {str(v)[:40]!r}", file=file, path=path) from None
    if np.isnan(x) or (np.isinf(x) and not inf_ok):
        raise ModelError(f"expected a finite number, got {x}", file=file, path=path)
    if np.isfinite(x) and abs(x) > MAX_ABS:
        raise ModelError(f"expected a magnitude <= {MAX_ABS:g} (SI units), got {x:g}", file=file, path=path)
    return x


def _check_array(a, shape, file: str, path: str) -> None:
    try:
        arr = np.asarray(a, float)
    except (TypeError, ValueError):
        raise ModelError("expected numbers", file=file, path=path) from None
    if arr.shape != shape:
        raise ModelError(f"expected shape {shape}, got {arr.shape}", file=file, path=path)
    if not np.all(np.isfinite(arr)):
        raise ModelError("expected finite numbers", file=file, path=path)
    if np.abs(arr).max() > MAX_ABS:
        raise ModelError(f"expected a magnitude <= {MAX_ABS:g} (SI units), got {np.abs(arr).max():g}", file=file,
                         path=path)


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about a unit axis (Rodrigues)."""
    x, y, z = axis
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def _motion(joint, q: float) -> np.ndarray:
    T = np.eye(4)
    if joint.type in ("revolute", "continuous"):
        T[:3, :3] = _rot(_unit_axis(joint), q)
    elif joint.type == "prismatic":
        T[:3, 3] = _unit_axis(joint) * q
    return T


def _unit_axis(joint) -> np.ndarray:
    a = np.asarray(joint.axis if joint.axis is not None else [1.0, 0.0, 0.0], float)
    return a / np.linalg.norm(a)


def _origin(joint) -> np.ndarray:
    return np.eye(4) if joint.origin is None else np.asarray(joint.origin, float)


def _inv(T: np.ndarray) -> np.ndarray:
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def _load(path: Path):
    import yourdfpy
    from armtrack.fileio import path_kind
    try:
        kind = path_kind(path)          # a name the OS refuses (too long, NUL) is an InputError
    except InputError as e:
        raise ModelError(e.detail, file=str(path)) from None
    if kind is None:
        raise ModelError("file not found", file=str(path))
    if kind != "file":
        raise ModelError("expected a URDF file, got a directory or a special file", file=str(path))
    # yourdfpy logs (then retries) on XML syntax errors; we report one ModelError instead.
    log = logging.getLogger("yourdfpy")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        u = yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False,
                               build_collision_scene_graph=False, load_collision_meshes=False)
    except Exception as e:  # yourdfpy raises lxml, KeyError, AttributeError, ValueError ...
        msg = str(e).strip() or type(e).__name__
        raise ModelError(f"cannot parse as URDF ({type(e).__name__}: {msg})", file=str(path)) from None
    finally:
        log.setLevel(level)
    if u.robot is None or not u.robot.links:
        raise ModelError("not a URDF: expected a <robot> with at least one <link>", file=str(path))
    return u


class _Tree:
    """Parent/child maps of a URDF, checked for being a tree."""

    def __init__(self, robot, file: str):
        self.file = file
        self.links = {}
        for ln in robot.links:
            if ln.name in self.links:
                raise ModelError("duplicate link name", file=file, path=f"link[{ln.name}]")
            self.links[ln.name] = ln
            inl = ln.inertial
            if inl is not None:
                where = f"link[{ln.name}].inertial"
                _float(inl.mass, file, f"{where}.mass")
                if inl.origin is not None:
                    _check_array(inl.origin, (4, 4), file, f"{where}.origin")
                if inl.inertia is not None:
                    _check_array(inl.inertia, (3, 3), file, f"{where}.inertia")
        self.parent_joint = {}
        self.children = {name: [] for name in self.links}
        names = set()
        for j in robot.joints:
            where = f"joint[{j.name}]"
            if j.name in names:
                raise ModelError("duplicate joint name", file=file, path=where)
            names.add(j.name)
            for end in ("parent", "child"):
                ln = getattr(j, end)
                if ln not in self.links:
                    raise ModelError(f"{end} link {ln!r} is not defined", file=file, path=where)
            if j.child in self.parent_joint:
                raise ModelError(f"link {j.child!r} has two parent joints (not a tree)",
                                 file=file, path=where)
            if j.type not in _MOVABLE + ("fixed",):
                raise ModelError(f"unsupported joint type {j.type!r} (expected revolute, continuous, "
                                 "prismatic or fixed)", file=file, path=where)
            if j.type in _MOVABLE:
                if j.mimic is not None:
                    raise ModelError("mimic joints are not supported", file=file, path=where)
                ax = np.asarray(j.axis if j.axis is not None else [1, 0, 0], float)
                if (ax.shape != (3,) or not np.all(np.isfinite(ax)) or np.abs(ax).max() > MAX_ABS
                        or np.linalg.norm(ax) < 1e-12):
                    raise ModelError(f"expected a non-zero finite axis, got {ax}", file=file,
                                     path=f"{where}.axis")
            if j.origin is not None:
                _check_array(j.origin, (4, 4), file, f"{where}.origin")
            if j.limit is not None:
                for k in ("lower", "upper", "effort", "velocity"):
                    _float(getattr(j.limit, k, None), file, f"{where}.limit.{k}", inf_ok=True)
            if j.dynamics is not None:
                for k in ("damping", "friction"):
                    _float(getattr(j.dynamics, k, None), file, f"{where}.dynamics.{k}")
            self.parent_joint[j.child] = j
            self.children[j.parent].append(j)
        roots = [n for n in self.links if n not in self.parent_joint]
        if len(roots) != 1:
            raise ModelError(f"expected one root link, found {len(roots)}: {', '.join(roots) or 'none (a cycle)'}",
                             file=file)
        self.root = roots[0]
        # Detect cycles not touching the root.
        seen, stack = set(), [self.root]
        while stack:
            n = stack.pop()
            seen.add(n)
            stack.extend(j.child for j in self.children[n])
        if len(seen) != len(self.links):
            raise ModelError("the joints do not form a tree (unreachable links)", file=file)

    def has_movable(self, link: str) -> bool:
        """True when the subtree below ``link`` holds a movable joint."""
        return any(j.type in _MOVABLE or self.has_movable(j.child) for j in self.children[link])

    def path(self, base: str, tip: str) -> list:
        """Joints from base to tip."""
        out, n = [], tip
        while n != base:
            if n not in self.parent_joint:
                raise ModelError(f"tip_link {tip!r} is not below base_link {base!r}", file=self.file,
                                 path="tip_link")
            j = self.parent_joint[n]
            out.append(j)
            n = j.parent
        return out[::-1]

    def default_tip(self, base: str) -> str:
        n = base
        while True:
            kids = self.children[n]
            if not kids:
                return n
            mov = [j for j in kids if j.type in _MOVABLE or self.has_movable(j.child)]
            if len(mov) > 1:
                raise ModelError(f"link {n!r} branches into {len(mov)} chains with movable joints; "
                                 "give tip_link", file=self.file, path=f"link[{n}]")
            if len(mov) == 1:
                n = mov[0].child
                continue
            # Only fixed links remain: follow them while the chain is unbranched.
            if len(kids) == 1:
                n = kids[0].child
                continue
            return n


def urdf_link_poses(tree: _Tree, base: str, q_of_joint: dict) -> dict:
    """Pose (4, 4) of every link below ``base`` in the base frame; joints missing from
    ``q_of_joint`` are held at zero."""
    poses = {base: np.eye(4)}
    stack = [base]
    while stack:
        n = stack.pop()
        for j in tree.children[n]:
            poses[j.child] = poses[n] @ _origin(j) @ _motion(j, q_of_joint.get(j.name, 0.0))
            stack.append(j.child)
    return poses


def _frame(x, z, o) -> np.ndarray:
    T = np.eye(4)
    T[:3, 0] = x
    T[:3, 1] = np.cross(z, x)
    T[:3, 2] = z
    T[:3, 3] = o
    return T


def _perp(z: np.ndarray) -> np.ndarray:
    """Some unit vector perpendicular to z."""
    e = np.eye(3)[np.argmin(np.abs(z))]
    v = e - np.dot(e, z) * z
    return v / np.linalg.norm(v)


def _dh_frames(points: list, dirs: list, base_origin: np.ndarray):
    """DH frames 0..n-1 (4x4, base-link coordinates) from joint axis lines.

    Frame n is not built here (it follows from joint n's motion).
    """
    n = len(points)
    origins, xs = [None] * n, [None] * n
    zs = list(dirs)
    # Origin of frame 0: foot of the perpendicular from the base-link origin onto axis 1.
    z0 = zs[0]
    origins[0] = points[0] + np.dot(base_origin - points[0], z0) * z0
    for i in range(1, n):
        za, zb = zs[i - 1], zs[i]
        oa = origins[i - 1]
        pb = points[i]
        cr = np.cross(za, zb)
        s = np.linalg.norm(cr)
        if s < _TOL:
            # Parallel (or coincident): the normal through o_{i-1}.
            ob = pb + np.dot(oa - pb, zb) * zb
            v = ob - oa
            dist = np.linalg.norm(v)
            xs[i] = v / dist if dist > _TOL else None
            origins[i] = ob
        else:
            # Skew or intersecting.  The normal's direction is n = za x zb; the foot on axis a is
            # oa + t za with t = ((pb - oa) x zb) . n / |n|^2.  Cross products keep the error
            # O(eps/|n|); the textbook 1 - (za.zb)^2 denominator loses O(eps/|n|^2) and breaks
            # FK for nearly parallel axes (e.g. URDFs with pi rounded to 3.1416).
            xn = cr / s
            w = pb - oa
            t = np.dot(np.cross(w, zb), cr) / (s * s)
            ca = oa + t * za
            dist = np.dot(w, xn)
            if abs(dist) > _TOL:
                xs[i] = xn if dist > 0 else -xn
            else:
                # Intersecting: the sign of x_i is chosen below (closest to x_{i-1}).
                xs[i] = ("intersect", xn)
            # o_i: the foot on axis i+1, ca + a xn (sign-free), exactly on the normal.
            origins[i] = ca + np.dot(pb - ca, xn) * xn

    # x_0 = x_1 (both are perpendicular to z_0) so that joint 1 has no offset.
    if n > 1 and isinstance(xs[1], tuple):
        xs[0] = xs[1][1]
    elif n > 1 and xs[1] is not None:
        xs[0] = xs[1]
    else:
        xs[0] = _perp(zs[0])
    for i in range(1, n):
        if xs[i] is None:
            xs[i] = xs[i - 1] - np.dot(xs[i - 1], zs[i]) * zs[i]
            xs[i] /= np.linalg.norm(xs[i])
        elif isinstance(xs[i], tuple):
            v = xs[i][1]
            xs[i] = v if np.dot(v, xs[i - 1]) >= 0 else -v
    return [_frame(xs[i], zs[i], origins[i]) for i in range(n)]


def _dh_row(Fa: np.ndarray, Fb: np.ndarray):
    """(theta, d, a, alpha) with Fb = Fa Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    xa, za, oa = Fa[:3, 0], Fa[:3, 2], Fa[:3, 3]
    xb, zb, ob = Fb[:3, 0], Fb[:3, 2], Fb[:3, 3]
    theta = np.arctan2(np.dot(np.cross(xa, xb), za), np.dot(xa, xb))
    alpha = np.arctan2(np.dot(np.cross(za, zb), xb), np.dot(za, zb))
    v = ob - oa
    return float(theta), float(np.dot(v, za)), float(np.dot(v, xb)), float(alpha)


def _merge(items):
    """Combine rigid bodies [(mass, com (3,), inertia about com (3,3))] -> one."""
    m = sum(it[0] for it in items)
    if m <= 0:
        I = sum((it[2] for it in items), np.zeros((3, 3)))
        return 0.0, np.zeros(3), 0.5 * (I + I.T)
    c = sum(it[0] * it[1] for it in items) / m
    I = np.zeros((3, 3))
    for mk, ck, Ik in items:
        r = ck - c
        I += Ik + mk * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
    return float(m), c, 0.5 * (I + I.T)


def load_urdf(path, base_link: str | None = None, tip_link: str | None = None) -> Robot:
    """Load the serial chain of a URDF as a standard-DH :class:`Robot`.

    Parameters
    ----------
    path : str or Path
        URDF file (meshes are not loaded).
    base_link : str, optional
        Link whose frame becomes the world frame; default the tree's root.
    tip_link : str, optional
        Link whose frame becomes the tool frame; default the end of the only
        branch holding movable joints (fixed links after the last movable
        joint included when they form an unbranched chain).

    Returns
    -------
    Robot
        ``convention = "dh"``; ``fkine(robot, q)`` equals the URDF pose of
        ``tip_link`` relative to ``base_link`` for every q (joint order from
        base to tip, same sign and zero as the URDF).

    Raises
    ------
    ModelError
        For a file that is not a URDF, a non-tree, a branching tree without
        ``tip_link``, floating/planar/mimic joints, a chain without movable
        joints, or invalid limits or inertias.
    """
    path = Path(path)
    file = str(path)
    u = _load(path)
    tree = _Tree(u.robot, file)
    base = tree.root if base_link is None else base_link
    if base not in tree.links:
        raise ModelError(f"unknown link {base!r}", file=file, path="base_link")
    if tip_link is None:
        tip = tree.default_tip(base)
    else:
        if tip_link not in tree.links:
            raise ModelError(f"unknown link {tip_link!r}", file=file, path="tip_link")
        tip = tip_link
    chain = tree.path(base, tip)
    movable = [j for j in chain if j.type in _MOVABLE]
    if not movable:
        raise ModelError(f"no movable joint between {base!r} and {tip!r}", file=file)
    n = len(movable)

    # Zero-configuration poses (base-link frame) of every link below base.
    P0 = urdf_link_poses(tree, base, {})
    points, dirs = [], []
    for j in movable:
        Tj = P0[j.parent] @ _origin(j)     # joint frame at zero
        points.append(Tj[:3, 3].copy())
        dirs.append(Tj[:3, :3] @ _unit_axis(j))
    F = _dh_frames(points, dirs, np.zeros(3))
    # Frame n at zero: frame n-1 (joint n's motion is about/along its z).
    F.append(F[-1].copy())

    # Which DH body (0 = base, i = after movable joint i) each link belongs to.
    body_of = {base: 0}
    stack = [base]
    idx = {j.name: k + 1 for k, j in enumerate(movable)}
    while stack:
        nm = stack.pop()
        for j in tree.children[nm]:
            body_of[j.child] = idx.get(j.name, body_of[nm])
            stack.append(j.child)

    links = []
    for i, j in enumerate(movable, start=1):
        theta, d, a, alpha = _dh_row(F[i - 1], F[i])
        where = f"joint[{j.name}]"
        lim = j.limit
        if j.type == "continuous":
            qlim = [-np.inf, np.inf]
        else:
            if lim is None or lim.lower is None or lim.upper is None:
                raise ModelError("a revolute or prismatic joint needs <limit lower upper>",
                                 file=file, path=f"{where}.limit")
            qlim = [float(lim.lower), float(lim.upper)]
        vel = (_float(lim.velocity, file, f"{where}.limit.velocity", inf_ok=True) if lim is not None else 0) or np.inf
        eff = (_float(lim.effort, file, f"{where}.limit.effort", inf_ok=True) if lim is not None else 0) or np.inf
        dyn = j.dynamics
        visc = (_float(dyn.damping, file, f"{where}.dynamics.damping") if dyn is not None else 0) or 0.0
        coul = (_float(dyn.friction, file, f"{where}.dynamics.friction") if dyn is not None else 0) or 0.0
        # Inertials of every URDF link in body i, in DH frame i at zero configuration.
        Fi_inv = _inv(F[i])
        items = []
        for lname, b in body_of.items():
            if b != i:
                continue
            inl = tree.links[lname].inertial
            if inl is None or not inl.mass:
                continue
            To = np.eye(4) if inl.origin is None else np.asarray(inl.origin, float)
            Tc = Fi_inv @ P0[lname] @ To
            Ic = np.eye(3) if inl.inertia is None else np.asarray(inl.inertia, float)
            R = Tc[:3, :3]
            items.append((float(inl.mass), Tc[:3, 3].copy(), R @ Ic @ R.T))
        m, c, I = _merge(items) if items else (0.0, np.zeros(3), np.zeros((3, 3)))
        kw = dict(a=a, alpha=alpha, name=j.name, qlim=qlim, vlim=vel, tlim=eff, mass=m, com=c,
                  inertia=I, viscous=visc, coulomb=coul)
        if j.type == "prismatic":
            kw.update(joint="prismatic", theta=theta, d=0.0, offset=d)
        else:
            kw.update(joint="revolute", theta=0.0, d=d, offset=theta)
        try:
            links.append(Link(**kw))
        except ModelError as e:
            raise ModelError(e.detail, file=file, path=f"{where}.{e.path}" if e.path else where) from None

    tool = _inv(F[n]) @ P0[tip]
    base_T = F[0]
    for T in (tool, base_T):
        # Re-orthonormalise against round-off so the Robot's rigidity check passes.
        U, _, Vt = np.linalg.svd(T[:3, :3])
        T[:3, :3] = U @ Vt
    name = u.robot.name or path.stem
    try:
        return Robot(name=name, links=tuple(links), convention="dh", base=base_T, tool=tool,
                     source=f"URDF {path.name} ({base} -> {tip}), converted to standard DH by "
                            "armtrack.robot.urdf")
    except ModelError as e:
        raise ModelError(e.detail, file=file, path=e.path) from None
