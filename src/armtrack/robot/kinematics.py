"""Batched forward kinematics and Jacobians of DH / MDH chains.

Every function takes configurations ``q`` of shape ``(..., n)`` with any
leading batch shape and is vectorised over it: the only Python loop is over
the (few) links.

Internally frames are kept as a struct of arrays: a rotation is an array of
shape ``(3, 3, N)`` and a position ``(3, N)``, so each update is a handful of
long element-wise NumPy operations rather than many tiny 4x4 products
(DESIGN.md measured the latter about 4x slower).

Jacobians are *geometric*, rows ``[v; omega]`` (linear velocity of the tool
point, then angular velocity), expressed in the world (base) axes unless
``frame="tool"``: the same convention as Pinocchio's ``LOCAL_WORLD_ALIGNED``
and Robotics Toolbox's ``jacob0``.
"""

from __future__ import annotations

import numpy as np

from armtrack.errors import InputError
from armtrack.robot.model import Robot

__all__ = [
    "fkine", "fkine_all", "jacobian", "jacobian_dot", "analytic_jacobian",
    "manipulability", "condition_number", "rpy_from_R", "R_from_rpy", "pose_error",
]


def _as_q(robot: Robot, q) -> tuple[np.ndarray, tuple]:
    q = np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != robot.n:
        raise InputError(f"expected q with last axis {robot.n} for {robot.name}, got shape {q.shape}",
                         path="q")
    batch = q.shape[:-1]
    return q.reshape(-1, robot.n), batch


def _chain(robot: Robot, q2: np.ndarray):
    """Walk the chain for q2 (N, n).

    Returns
    -------
    Rs : list of n+1 arrays (3, 3, N)   frame rotations, frame 0 .. n (world axes)
    ps : list of n+1 arrays (3, N)      frame origins
    zs : list of n arrays (3, N)        joint axes in world axes
    os : list of n arrays (3, N)        a point on each joint axis
    """
    N = q2.shape[0]
    R = np.repeat(robot.base[:3, :3][:, :, None], N, axis=2)
    p = np.repeat(robot.base[:3, 3][:, None], N, axis=1)
    Rs, ps, zs, os_ = [R], [p], [], []
    mdh = robot.convention == "mdh"
    for i, ln in enumerate(robot.links):
        qi = q2[:, i]
        if ln.is_prismatic:
            th = np.full(N, ln.theta)
            d = qi + ln.offset
        else:
            th = qi + ln.offset
            d = ln.d
        ct, st = np.cos(th), np.sin(th)
        ca, sa = np.cos(ln.alpha), np.sin(ln.alpha)
        r0, r1, r2 = R[:, 0], R[:, 1], R[:, 2]
        Rn = np.empty_like(R)
        if not mdh:
            # Joint axis is z_{i-1}, through origin p_{i-1}.
            zs.append(r2)
            os_.append(p)
            u0 = ct * r0 + st * r1
            u1 = ct * r1 - st * r0
            Rn[:, 0] = u0
            Rn[:, 1] = ca * u1 + sa * r2
            Rn[:, 2] = ca * r2 - sa * u1
            p = p + d * r2 + ln.a * u0
        else:
            v1 = ca * r1 + sa * r2
            v2 = ca * r2 - sa * r1
            pa = p + ln.a * r0
            zs.append(v2)
            os_.append(pa)
            Rn[:, 0] = ct * r0 + st * v1
            Rn[:, 1] = ct * v1 - st * r0
            Rn[:, 2] = v2
            p = pa + d * v2
        R = Rn
        Rs.append(R)
        ps.append(p)
    return Rs, ps, zs, os_


def _tool(robot: Robot, R: np.ndarray, p: np.ndarray):
    Rt, pt = robot.tool[:3, :3], robot.tool[:3, 3]
    Re = np.einsum("ijN,jk->ikN", R, Rt)
    pe = p + np.einsum("ijN,j->iN", R, pt)
    return Re, pe


def _to_T(R: np.ndarray, p: np.ndarray, batch: tuple) -> np.ndarray:
    N = p.shape[1]
    T = np.zeros((N, 4, 4))
    T[:, :3, :3] = R.transpose(2, 0, 1)
    T[:, :3, 3] = p.T
    T[:, 3, 3] = 1.0
    return T.reshape(batch + (4, 4))


def fkine(robot: Robot, q) -> np.ndarray:
    """Tool pose.

    Parameters
    ----------
    robot : Robot
    q : (..., n) array_like
        Joint positions (rad or m).

    Returns
    -------
    (..., 4, 4) ndarray
        ``base @ A_1(q_1) ... A_n(q_n) @ tool``.
    """
    q2, batch = _as_q(robot, q)
    Rs, ps, _, _ = _chain(robot, q2)
    Re, pe = _tool(robot, Rs[-1], ps[-1])
    return _to_T(Re, pe, batch)


def fkine_all(robot: Robot, q, include_tool: bool = False) -> np.ndarray:
    """Every link frame.

    Returns
    -------
    (..., n+1, 4, 4) ndarray
        Frames 0 (base) to n, in world coordinates; with ``include_tool``,
        (..., n+2, 4, 4) with the tool frame appended.
    """
    q2, batch = _as_q(robot, q)
    Rs, ps, _, _ = _chain(robot, q2)
    if include_tool:
        Re, pe = _tool(robot, Rs[-1], ps[-1])
        Rs, ps = Rs + [Re], ps + [pe]
    out = np.stack([_to_T(R, p, (q2.shape[0],)) for R, p in zip(Rs, ps)], axis=1)
    return out.reshape(batch + (len(Rs), 4, 4))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of (3, ...) arrays along axis 0 (faster than np.cross here)."""
    return np.stack((a[1] * b[2] - a[2] * b[1],
                     a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]))


def _jac_soa(robot: Robot, q2: np.ndarray):
    Rs, ps, zs, os_ = _chain(robot, q2)
    Re, pe = _tool(robot, Rs[-1], ps[-1])
    N = q2.shape[0]
    J = np.zeros((6, robot.n, N))
    for i in range(robot.n):
        z = zs[i]
        if robot.prismatic[i]:
            J[:3, i] = z
        else:
            J[:3, i] = _cross(z, pe - os_[i])
            J[3:, i] = z
    return J, Re, pe, zs, os_


def _rotate_rows(J: np.ndarray, Re: np.ndarray) -> np.ndarray:
    """World-axes Jacobian (6, n, N) -> tool axes: rows multiplied by R_e^T."""
    Jt = np.empty_like(J)
    Jt[:3] = np.einsum("jiN,jkN->ikN", Re, J[:3])
    Jt[3:] = np.einsum("jiN,jkN->ikN", Re, J[3:])
    return Jt


def jacobian(robot: Robot, q, frame: str = "world") -> np.ndarray:
    """Geometric Jacobian of the tool point.

    Parameters
    ----------
    q : (..., n)
    frame : {"world", "base", "tool"}
        Axes of the result.  "world" and "base" are the same: the robot's
        ``base`` transform is part of the chain, so both mean the fixed frame.

    Returns
    -------
    (..., 6, n) ndarray
        Rows ``[v; omega]``: ``[v; omega] = J @ qd``.
    """
    q2, batch = _as_q(robot, q)
    J, Re, _, _, _ = _jac_soa(robot, q2)
    if frame == "tool":
        J = _rotate_rows(J, Re)
    elif frame not in ("world", "base"):
        raise InputError(f"expected frame 'world' or 'tool', got {frame!r}", path="frame")
    return J.transpose(2, 0, 1).reshape(batch + (6, robot.n))


#: ``fkine_jacobian(..., backend="auto")`` uses the Numba kernel for batches of
#: at least this many configurations and the NumPy reference path below it.
#: Module-level so that tests (or a caller tuning for a machine) can move the
#: switch, e.g. ``monkeypatch.setattr(kinematics, "NUMBA_MIN_BATCH", 1)``;
#: ``backend="numpy"`` / ``"numba"`` force a path at any size.
NUMBA_MIN_BATCH = 256


def fkine_jacobian(robot: Robot, q, backend: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """Tool pose and world-axes geometric Jacobian in one pass.

    Parameters
    ----------
    q : (..., n)
    backend : {"auto", "numpy", "numba"}
        "numpy" is the reference path; "numba" loops over the batch in
        compiled code (faster for large batches); "auto" picks numba for
        batches of :data:`NUMBA_MIN_BATCH` (256) or more.

    Returns
    -------
    T : (..., 4, 4)
    J : (..., 6, n)
    """
    q2, batch = _as_q(robot, q)
    if backend == "auto":
        backend = "numba" if q2.shape[0] >= NUMBA_MIN_BATCH else "numpy"
    if backend == "numba":
        from armtrack.robot._kin_numba import fk_jac_batch, robot_arrays
        N = q2.shape[0]
        T = np.empty((N, 4, 4))
        J = np.empty((N, 6, robot.n))
        fk_jac_batch(*robot_arrays(robot), np.ascontiguousarray(q2), T, J, True)
        return T.reshape(batch + (4, 4)), J.reshape(batch + (6, robot.n))
    if backend != "numpy":
        raise InputError(f"expected backend 'auto', 'numpy' or 'numba', got {backend!r}", path="backend")
    J, Re, pe, _, _ = _jac_soa(robot, q2)
    return _to_T(Re, pe, batch), J.transpose(2, 0, 1).reshape(batch + (6, robot.n))


def jacobian_dot(robot: Robot, q, qd, frame: str = "world") -> np.ndarray:
    """Time derivative of the geometric Jacobian along (q, qd).

    Uses the analytic expression: for a revolute column
    ``d/dt [z x (p_e - o)] = zdot x (p_e - o) + z x (pdot_e - odot)`` with
    ``zdot = w_{<i} x z`` where ``w_{<i}`` is the angular velocity of the
    frames before joint ``i``.

    Parameters
    ----------
    q, qd : (..., n)

    Returns
    -------
    (..., 6, n) ndarray
        ``Jdot`` such that ``[a; alpha] = J qdd + Jdot qd``.
    """
    q2, batch = _as_q(robot, q)
    qd2 = np.asarray(qd, dtype=float)
    if qd2.shape != q2.reshape(batch + (robot.n,)).shape:
        raise InputError(f"expected qd of shape {batch + (robot.n,)}, got {qd2.shape}", path="qd")
    qd2 = qd2.reshape(-1, robot.n)
    J, Re, pe, zs, os_ = _jac_soa(robot, q2)
    N = q2.shape[0]
    n = robot.n
    Jd = np.zeros((6, n, N))
    # Suffix sums  S_i = sum_{j >= i} Jv_j qd_j  and prefix angular velocity.
    Jvq = J[:3] * qd2.T[None]                   # (3, n, N)
    suffix = np.cumsum(Jvq[:, ::-1], axis=1)[:, ::-1]
    w = np.zeros((3, N))
    for i in range(n):
        z = zs[i]
        zdot = _cross(w, z)
        if robot.prismatic[i]:
            Jd[:3, i] = zdot
        else:
            r = pe - os_[i]
            rdot = _cross(w, r) + suffix[:, i]
            Jd[:3, i] = _cross(zdot, r) + _cross(z, rdot)
            Jd[3:, i] = zdot
            w = w + z * qd2[:, i]
    if frame == "tool":
        # d/dt(R^T J) = R^T Jdot - [w]x R^T J  with everything in tool axes:
        # (R^T)' = -R^T [w_world]x .
        omega = np.einsum("ikN,kN->iN", J[3:], qd2.T)           # world angular velocity
        JdW = Jd.copy()
        for blk in (slice(0, 3), slice(3, 6)):
            JdW[blk] = Jd[blk] - _cross(omega[:, None, :], J[blk])
        Jd = _rotate_rows(JdW, Re)
    elif frame not in ("world", "base"):
        raise InputError(f"expected frame 'world' or 'tool', got {frame!r}", path="frame")
    return Jd.transpose(2, 0, 1).reshape(batch + (6, n))


def rpy_from_R(R) -> np.ndarray:
    """Roll-pitch-yaw (ZYX Euler: R = Rz(yaw) Ry(pitch) Rx(roll)).

    Parameters
    ----------
    R : (..., 3, 3)

    Returns
    -------
    (..., 3) ndarray  [roll, pitch, yaw] in rad.
    """
    R = np.asarray(R, dtype=float)
    cp = np.hypot(R[..., 2, 1], R[..., 2, 2])
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = np.arctan2(-R[..., 2, 0], cp)
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    # Gimbal lock (pitch = ±pi/2): only roll ∓ yaw is defined; take roll = 0
    # and recover yaw from the remaining entries so R_from_rpy(rpy) == R.
    lock = cp < 1e-12
    if np.any(lock):
        roll = np.where(lock, 0.0, roll)
        yaw = np.where(lock, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), yaw)
    return np.stack([roll, pitch, yaw], axis=-1)


def R_from_rpy(rpy) -> np.ndarray:
    """Inverse of :func:`rpy_from_R`.  (..., 3) -> (..., 3, 3)."""
    rpy = np.asarray(rpy, dtype=float)
    cr, sr = np.cos(rpy[..., 0]), np.sin(rpy[..., 0])
    cp, sp = np.cos(rpy[..., 1]), np.sin(rpy[..., 1])
    cy, sy = np.cos(rpy[..., 2]), np.sin(rpy[..., 2])
    R = np.empty(rpy.shape[:-1] + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def analytic_jacobian(robot: Robot, q) -> np.ndarray:
    """Jacobian of ``[x, y, z, roll, pitch, yaw]`` (ZYX RPY) with respect to q.

    Returns
    -------
    (..., 6, n) ndarray
        ``d/dt [p; rpy] = Ja @ qd``.  Near pitch = ±pi/2 the RPY rates are
        undefined and the rows become very large.
    """
    T, J = fkine_jacobian(robot, q)
    rpy = rpy_from_R(T[..., :3, :3])
    r, p = rpy[..., 0], rpy[..., 1]
    cr, sr, cp, sp = np.cos(r), np.sin(r), np.cos(p), np.sin(p)
    # omega = E(rpy) @ rpy_dot with E columns for roll, pitch, yaw rates.
    y = rpy[..., 2]
    cy, sy = np.cos(y), np.sin(y)
    E = np.zeros(rpy.shape[:-1] + (3, 3))
    E[..., 0, 0] = cy * cp
    E[..., 1, 0] = sy * cp
    E[..., 2, 0] = -sp
    E[..., 0, 1] = -sy
    E[..., 1, 1] = cy
    E[..., 2, 2] = 1.0
    del cr, sr
    Ja = J.copy()
    Ja[..., 3:, :] = np.linalg.solve(E, J[..., 3:, :])
    return Ja


def manipulability(robot: Robot, q, part: str = "all") -> np.ndarray:
    """Yoshikawa manipulability ``sqrt(det(J J^T))``.

    Parameters
    ----------
    part : {"all", "trans", "rot"}
        Use all six rows, or only the translational / rotational ones.  For
        arms with fewer than 6 joints "all" uses the singular values that
        exist (the product of the ``min(6, n)`` largest).

    Returns
    -------
    (...,) ndarray
    """
    J = jacobian(robot, q)
    J = _select(J, part)
    s = np.linalg.svd(J, compute_uv=False)
    return np.prod(s, axis=-1)


def condition_number(robot: Robot, q, part: str = "all") -> np.ndarray:
    """Ratio of largest to smallest singular value of J (``inf`` at a singularity)."""
    J = _select(jacobian(robot, q), part)
    s = np.linalg.svd(J, compute_uv=False)
    with np.errstate(divide="ignore"):
        return np.where(s[..., -1] > 0, s[..., 0] / np.where(s[..., -1] > 0, s[..., -1], 1), np.inf)


def _select(J: np.ndarray, part: str) -> np.ndarray:
    if part == "all":
        return J
    if part == "trans":
        return J[..., :3, :]
    if part == "rot":
        return J[..., 3:, :]
    raise InputError(f"expected part 'all', 'trans' or 'rot', got {part!r}", path="part")


def pose_error(T, Td) -> np.ndarray:
    """Pose error ``[p_d - p; log(R_d R^T)]`` (world axes), shape (..., 6).

    The rotational part is the rotation vector of ``R_d R^T``, exact for all
    angles up to pi, so its norm is the true angle between the orientations.
    """
    T = np.asarray(T, float)
    Td = np.asarray(Td, float)
    ep = Td[..., :3, 3] - T[..., :3, 3]
    Re = Td[..., :3, :3] @ np.swapaxes(T[..., :3, :3], -1, -2)
    return np.concatenate([ep, rotvec(Re)], axis=-1)


def rotvec(R) -> np.ndarray:
    """Rotation vector (axis * angle) of rotation matrices (..., 3, 3) -> (..., 3)."""
    R = np.asarray(R, float)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2],
                  R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    tr = np.trace(R, axis1=-2, axis2=-1)
    s = 0.5 * np.linalg.norm(w, axis=-1)       # sin(angle)
    c = np.clip(0.5 * (tr - 1.0), -1.0, 1.0)   # cos(angle)
    ang = np.arctan2(s, c)
    small = s < 1e-8
    # Generic and small-angle branches.
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(small, 0.5 + ang**2 / 12.0, ang / np.where(small, 1.0, 2.0 * s))
    out = w * f[..., None]
    # Near pi: sin(angle) ~ 0 but the angle is large; recover the axis from R + I.
    near_pi = small & (c < 0)
    if np.any(near_pi):
        Rn = R[near_pi]
        B = 0.5 * (Rn + np.eye(3))
        k = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
        col = np.take_along_axis(B, k[:, None, None].repeat(3, axis=1), axis=2)[..., 0]
        axis = col / np.linalg.norm(col, axis=-1, keepdims=True)
        # Fix the sign with the small antisymmetric part (irrelevant at exactly pi).
        sgn = np.sign(np.sum(axis * w[near_pi], axis=-1))
        sgn[sgn == 0] = 1.0
        out[near_pi] = axis * (ang[near_pi] * sgn)[:, None]
    return out
