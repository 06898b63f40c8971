"""Per-sample verification of a joint trajectory: a status bitmask and margins.

Status bits (:class:`Status`, one ``uint32`` per sample; 0 means the sample is fine):

=====  ================  =========================================================
bit    name              set when
=====  ================  =========================================================
1      OUT_OF_REACH      pose input: no IK solution at all (residual > tolerance)
2      NO_VALID_IK       pose input: IK solutions exist, but none within limits
4      DISCONTINUITY     IK branch changed, or a joint moved more than
                         ``max_joint_step`` since the previous sample
8      JOINT_LIMIT       a joint is closer to a limit than ``joint_margin``
                         (or beyond it)
16     VELOCITY          ``|qd| > vlim`` (central finite differences)
32     ACCELERATION      ``|qdd| > alim``
64     TORQUE            ``|tau| > tlim``, tau from inverse dynamics (RNEA)
128    SINGULARITY       manipulability < ``manipulability_min`` or condition
                         number > ``condition_max``
256    COLLISION         robot-cell clearance < ``min_clearance``
512    SELF_COLLISION    link-link clearance < ``min_clearance``
1024   NEAR_MISS         warning: robot-cell clearance < ``near_miss``
2048   SELF_NEAR_MISS    warning: link-link clearance < ``near_miss``
=====  ================  =========================================================

Bits 1-512 are violations (:data:`VIOLATIONS`); the near-miss bits are
warnings and do not make a trajectory infeasible.  Margins are signed: a
negative margin is the amount of the violation.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from armtrack.errors import InputError
from armtrack.robot.model import Robot
from armtrack.verify.cell import Cell, CheckConfig
from armtrack.verify.collision import ClearanceResult
from armtrack.verify.trajectory_io import JointTrajectory

__all__ = ["Status", "VIOLATIONS", "WARNINGS", "Verification", "verify", "events", "decode"]


class Status(enum.IntFlag):
    OUT_OF_REACH = 1
    NO_VALID_IK = 2
    DISCONTINUITY = 4
    JOINT_LIMIT = 8
    VELOCITY = 16
    ACCELERATION = 32
    TORQUE = 64
    SINGULARITY = 128
    COLLISION = 256
    SELF_COLLISION = 512
    NEAR_MISS = 1024
    SELF_NEAR_MISS = 2048


#: The warning bits (near misses): reported, but the trajectory stays feasible.
WARNINGS = int(Status.NEAR_MISS | Status.SELF_NEAR_MISS)
#: The violation bits (every bit but the warnings): any of them makes a sample infeasible.
VIOLATIONS = int(sum(int(s) for s in Status)) & ~WARNINGS


def _bit(s: Status) -> np.uint32:
    return np.uint32(int(s))


def decode(code: int) -> list[str]:
    """Names of the bits set in ``code``."""
    return [s.name for s in Status if int(code) & int(s)]


@dataclass(frozen=True, eq=False)
class Verification:
    """The verification of one trajectory.

    Attributes
    ----------
    robot : Robot
    traj : JointTrajectory
    status : (T,) uint32      :class:`Status` bits per sample
    qd, qdd : (T, n)          finite-difference velocity and acceleration
    tau : (T, n) or None      inverse-dynamics torque (N m or N)
    position_margin : (T, n)  distance to the nearest position limit (rad or m)
    velocity_margin, acceleration_margin, torque_margin : (T, n) or None
        ``limit - |value|`` (``inf`` where a limit is unknown)
    joint_step : (T,)         largest joint change from the previous sample
    manipulability, condition : (T,) or None
    clearance : ClearanceResult or None
    paint : PaintResult or None
    checks : CheckConfig
    ran : dict[str, bool]     which checks ran (and why not, in ``notes``)
    notes : list of str
    """

    robot: Robot
    traj: JointTrajectory
    status: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray | None
    position_margin: np.ndarray
    velocity_margin: np.ndarray | None
    acceleration_margin: np.ndarray | None
    torque_margin: np.ndarray | None
    joint_step: np.ndarray
    manipulability: np.ndarray | None
    condition: np.ndarray | None
    clearance: ClearanceResult | None
    paint: object | None
    checks: CheckConfig
    ran: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)

    @property
    def violated(self) -> np.ndarray:
        """(T,) bool: the sample has a violation bit."""
        return (self.status & VIOLATIONS) != 0

    @property
    def feasible(self) -> bool:
        return not bool(self.violated.any())

    @property
    def valid_ratio(self) -> float:
        return float(1.0 - self.violated.mean())

    def counts(self) -> dict:
        """Samples with each bit set."""
        return {s.name: int(np.count_nonzero(self.status & int(s))) for s in Status}

    def first_violation(self) -> dict | None:
        """The first violated sample: its index, time and every violation there, with amounts."""
        idx = np.flatnonzero(self.violated)
        if idx.size == 0:
            return None
        return self.describe(int(idx[0]))

    def describe(self, i: int) -> dict:
        """Every problem at sample ``i``: ``{"index", "t", "status", "problems": [...]}``."""
        code = int(self.status[i])
        r = self.robot
        probs = []
        jn = [ln.name or f"J{k + 1}" for k, ln in enumerate(r.links)]

        def worst_joint(margin):
            k = int(np.argmin(margin[i]))
            return k, float(margin[i, k])

        tr = self.traj
        if code & Status.OUT_OF_REACH:
            probs.append({"check": "OUT_OF_REACH", "amount": float(tr.ik_residual[i]), "unit": "m",
                          "text": f"target out of reach (closest IK solution misses by {tr.ik_residual[i]:.4g} m)"})
        if code & Status.NO_VALID_IK:
            k, m = worst_joint(self.position_margin)
            probs.append({"check": "NO_VALID_IK", "joint": jn[k], "amount": -m, "unit": _unit(r, k),
                          "text": f"no IK solution within the joint limits; the closest branch has {jn[k]} "
                                  f"{_fmt_q(r, k, -m)} beyond its limit"})
        if code & Status.DISCONTINUITY:
            k = int(np.argmax(np.abs(tr.q[i] - tr.q[i - 1]))) if i > 0 else 0
            flip = tr.branch is not None and i > 0 and tr.branch[i] != tr.branch[i - 1]
            txt = f"{jn[k]} jumps {_fmt_q(r, k, self.joint_step[i])} between samples " \
                  f"(threshold {_fmt_q(r, k, self.checks.max_joint_step)})"
            if flip:
                txt = f"IK branch flips {tr.branch[i - 1]} -> {tr.branch[i]}; " + txt
            probs.append({"check": "DISCONTINUITY", "joint": jn[k],
                          "amount": float(self.joint_step[i] - self.checks.max_joint_step),
                          "unit": _unit(r, k), "text": txt})
        if code & Status.JOINT_LIMIT:
            jm = np.broadcast_to(np.asarray(self.checks.joint_margin, float), (r.n,))
            k = int(np.argmin(self.position_margin[i] - jm))
            m = float(self.position_margin[i, k])
            side = "upper" if abs(tr.q[i, k] - r.qlim[1, k]) < abs(tr.q[i, k] - r.qlim[0, k]) else "lower"
            txt = (f"{jn[k]} = {_fmt_q(r, k, tr.q[i, k])} is {_fmt_q(r, k, -m)} beyond its {side} limit "
                   f"{_fmt_q(r, k, r.qlim[1 if side == 'upper' else 0, k])}" if m < 0 else
                   f"{jn[k]} is {_fmt_q(r, k, m)} from its {side} limit (required margin {_fmt_q(r, k, jm[k])})")
            probs.append({"check": "JOINT_LIMIT", "joint": jn[k], "amount": float(jm[k] - m), "unit": _unit(r, k),
                          "text": txt})
        for bit, marg, name, val, lim, u in (
                (Status.VELOCITY, self.velocity_margin, "velocity", self.qd, r.vlim, "/s"),
                (Status.ACCELERATION, self.acceleration_margin, "acceleration", self.qdd, r.alim, "/s^2"),
                (Status.TORQUE, self.torque_margin, "torque", self.tau, r.tlim, None)):
            if code & bit:
                k, m = worst_joint(marg)
                unit = ("N m" if not r.prismatic[k] else "N") if u is None else _unit(r, k) + u
                v = abs(val[i, k])
                shown = (f"{v:.4g} {unit} > limit {lim[k]:.4g} {unit}" if u is None else
                         f"{_fmt_q(r, k, v)}{u} > limit {_fmt_q(r, k, lim[k])}{u}")
                probs.append({"check": bit.name, "joint": jn[k], "amount": -m, "unit": unit,
                              "text": f"{jn[k]} {name} {shown} (over by {-m:.4g} {unit})"})
        if code & Status.SINGULARITY:
            probs.append({"check": "SINGULARITY", "amount": float(self.manipulability[i]), "unit": "",
                          "text": f"near a singularity: manipulability {self.manipulability[i]:.3g} "
                                  f"(min {self.checks.manipulability_min:.3g}), condition number "
                                  f"{self.condition[i]:.3g} (max {self.checks.condition_max:.3g})"})
        c = self.clearance
        for bit, wbit, dist, pairf, kind in (
                (Status.COLLISION, Status.NEAR_MISS, None if c is None else c.env,
                 None if c is None else c.env_pair_names, "cell"),
                (Status.SELF_COLLISION, Status.SELF_NEAR_MISS, None if c is None else c.self,
                 None if c is None else c.self_pair_names, "self")):
            if code & (bit | wbit):
                pair = pairf(i)
                d = float(dist[i])
                if code & bit:
                    txt = (f"{pair[0]} collides with {pair[1]} (penetration {-d * 1e3:.1f} mm)" if d < 0 else
                           f"{pair[0]} is {d * 1e3:.1f} mm from {pair[1]} (required clearance "
                           f"{self.checks.min_clearance * 1e3:.1f} mm)")
                    name = bit.name
                    amount = self.checks.min_clearance - d
                else:
                    txt = f"near miss: {pair[0]} is {d * 1e3:.1f} mm from {pair[1]}"
                    name = wbit.name
                    amount = self.checks.near_miss - d
                probs.append({"check": name, "pair": list(pair), "clearance": d, "amount": float(amount),
                              "unit": "m", "text": txt})
        return {"index": i, "t": float(tr.t[i]), "status": code, "bits": decode(code), "problems": probs}


def _unit(r: Robot, k: int) -> str:
    return "m" if r.prismatic[k] else "deg"


def _fmt_q(r: Robot, k: int, v: float) -> str:
    if r.prismatic[k]:
        return f"{v:.4g} m"
    return f"{np.degrees(v):.3f} deg"


def events(v: Verification, mask: int | None = None) -> list[dict]:
    """Runs of consecutive samples sharing a status bit (RobotStudio-style events).

    Returns
    -------
    list of dict
        ``{"check", "start", "end" (sample indices, inclusive), "t_start", "t_end", "samples",
        "worst": describe()-style problem at the worst sample}``, sorted by start time.
    """
    out = []
    t = v.traj.t
    for s in Status:
        if mask is not None and not (int(s) & mask):
            continue
        on = (v.status & int(s)) != 0
        if not on.any():
            continue
        d = np.diff(np.concatenate([[0], on.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
        for a, b in zip(starts, ends):
            worst = _worst_sample(v, s, a, b)
            prob = next((p for p in v.describe(worst)["problems"] if p["check"] == s.name), None)
            out.append({"check": s.name, "start": int(a), "end": int(b), "t_start": float(t[a]),
                        "t_end": float(t[b]), "samples": int(b - a + 1), "worst_index": int(worst),
                        "worst": prob})
    out.sort(key=lambda e: (e["start"], e["check"]))
    return out


def _worst_sample(v: Verification, s: Status, a: int, b: int) -> int:
    sl = slice(a, b + 1)
    key = {Status.JOINT_LIMIT: lambda: v.position_margin[sl].min(axis=1),
           Status.NO_VALID_IK: lambda: v.position_margin[sl].min(axis=1),
           Status.VELOCITY: lambda: v.velocity_margin[sl].min(axis=1),
           Status.ACCELERATION: lambda: v.acceleration_margin[sl].min(axis=1),
           Status.TORQUE: lambda: v.torque_margin[sl].min(axis=1),
           Status.SINGULARITY: lambda: v.manipulability[sl],
           Status.DISCONTINUITY: lambda: -v.joint_step[sl],
           Status.OUT_OF_REACH: lambda: -v.traj.ik_residual[sl],
           Status.COLLISION: lambda: v.clearance.env[sl], Status.NEAR_MISS: lambda: v.clearance.env[sl],
           Status.SELF_COLLISION: lambda: v.clearance.self[sl],
           Status.SELF_NEAR_MISS: lambda: v.clearance.self[sl]}[s]
    return a + int(np.argmin(key()))


def _fd(x, t):
    """Central finite differences along axis 0 (one-sided at the ends), non-uniform t."""
    if len(t) < 3:
        return np.gradient(x, t, axis=0, edge_order=1)
    return np.gradient(x, t, axis=0, edge_order=2)


def verify(robot: Robot, traj: JointTrajectory, cell: Cell | None = None, *, checks: CheckConfig | None = None,
           paint: bool = True) -> Verification:
    """Check every sample of ``traj`` (see the module docstring for the bits).

    Parameters
    ----------
    robot : Robot
    traj : JointTrajectory
        ``q`` of shape (T, n).
    cell : Cell, optional
        Workpiece, obstacles and settings; without one only the robot's own
        limits, singularities and self-collision (default capsules) are checked.
    checks : CheckConfig, optional
        Overrides ``cell.checks``.
    paint : bool
        Evaluate the film when the cell has a ``[paint]`` table.

    Returns
    -------
    Verification
    """
    from armtrack.robot.kinematics import fkine_all, jacobian
    from armtrack.verify.cell import Cell as _Cell
    from armtrack.verify.collision import clearances, robot_bodies

    cell = cell if cell is not None else _Cell()
    cfg = checks or cell.checks
    q = np.asarray(traj.q, float)
    t = np.asarray(traj.t, float)
    if q.ndim != 2 or q.shape[1] != robot.n or len(t) != len(q):
        raise InputError(f"expected q of shape (T, {robot.n}) with T = len(t) = {len(t)}, got {q.shape}",
                         path="q")
    T, n = q.shape
    status = np.zeros(T, np.uint32)
    notes, ran = [], {}

    # Reachability and continuity.
    if traj.ik_reachable is not None:
        status[~traj.ik_reachable] |= _bit(Status.OUT_OF_REACH)
        status[traj.ik_reachable & ~traj.ik_valid] |= _bit(Status.NO_VALID_IK)
        ran["reachability"] = True
    step = np.zeros(T)
    step[1:] = np.abs(np.diff(q, axis=0)).max(axis=1)
    jump = step > cfg.max_joint_step
    if traj.branch is not None and np.all(traj.branch >= 0):
        jump[1:] |= traj.branch[1:] != traj.branch[:-1]
    status[jump] |= _bit(Status.DISCONTINUITY)
    ran["continuity"] = True

    # Limits.
    lo, hi = robot.qlim
    pm = np.minimum(q - lo, hi - q)
    jm = np.broadcast_to(np.asarray(cfg.joint_margin, float), (n,))
    status[np.any(pm < jm, axis=1)] |= _bit(Status.JOINT_LIMIT)
    qd, qdd = _fd(q, t), _fd(_fd(q, t), t)
    vm = am = tm = tau = None
    if cfg.velocity:
        vm = robot.vlim - np.abs(qd)
        status[np.any(vm < 0, axis=1)] |= _bit(Status.VELOCITY)
    ran["velocity"] = cfg.velocity and bool(np.isfinite(robot.vlim).any())
    if cfg.acceleration:
        am = robot.alim - np.abs(qdd)
        status[np.any(am < 0, axis=1)] |= _bit(Status.ACCELERATION)
    ran["acceleration"] = cfg.acceleration and bool(np.isfinite(robot.alim).any())
    if cfg.torque:
        if robot.has_inertia or robot.closed_form is not None:
            from armtrack.robot.dynamics import rnea
            tau = np.asarray(rnea(robot, q, qd, qdd))
            tm = robot.tlim - np.abs(tau)
            status[np.any(tm < 0, axis=1)] |= _bit(Status.TORQUE)
            ran["torque"] = bool(np.isfinite(robot.tlim).any())
        else:
            ran["torque"] = False
            notes.append(f"torque not checked: {robot.name} has no inertial parameters")

    # Singularity: one SVD gives both measures.
    w = cond = None
    if cfg.singularity:
        part = cfg.singularity_part
        if part == "auto":
            part = "all" if n >= 6 else "trans"
        J = jacobian(robot, q)
        J = {"all": J, "trans": J[:, :3], "rot": J[:, 3:]}[part]
        s = np.linalg.svd(J, compute_uv=False)
        w = np.prod(s, axis=1)
        with np.errstate(divide="ignore"):
            cond = np.where(s[:, -1] > 0, s[:, 0] / np.where(s[:, -1] > 0, s[:, -1], 1.0), np.inf)
        status[(w < cfg.manipulability_min) | (cond > cfg.condition_max)] |= _bit(Status.SINGULARITY)
        ran["singularity"] = True
        notes.append(f"singularity measures use the {part} rows of the Jacobian")

    # Collisions.
    clr = None
    if cfg.collision:
        frames = fkine_all(robot, q, include_tool=True)
        bodies = robot_bodies(robot, cell.links)
        clr = clearances(robot, frames, cell, bodies, self_collision=cell.links.self_collision)
        status[clr.env < cfg.min_clearance] |= _bit(Status.COLLISION)
        status[(clr.env >= cfg.min_clearance) & (clr.env < cfg.near_miss)] |= _bit(Status.NEAR_MISS)
        status[clr.self < cfg.min_clearance] |= _bit(Status.SELF_COLLISION)
        status[(clr.self >= cfg.min_clearance) & (clr.self < cfg.near_miss)] |= _bit(Status.SELF_NEAR_MISS)
        ran["collision"] = clr.env_pairs_total > 0
        ran["self_collision"] = clr.self_pairs_total > 0
        if bodies.excluded_self:
            notes.append("self-collision pairs not checked: " + ", ".join(
                f"{a}-{b} ({why})" for a, b, why in bodies.excluded_self))

    pr = None
    if paint and cell.paint is not None and cell.paint.enabled and cell.workpiece is not None:
        from armtrack.verify.paint import paint_trajectory
        pr = paint_trajectory(robot, t, q, cell.workpiece, cell.paint)
        ran["paint"] = True
    return Verification(robot=robot, traj=traj, status=status, qd=qd, qdd=qdd, tau=tau, position_margin=pm,
                        velocity_margin=vm, acceleration_margin=am, torque_margin=tm, joint_step=step,
                        manipulability=w, condition=cond, clearance=clr, paint=pr, checks=cfg, ran=ran,
                        notes=notes)
