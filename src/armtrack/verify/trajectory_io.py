"""Trajectories to verify: run logs, joint CSV files, tool-pose CSV files solved by IK.

CSV files have a header row naming the columns (``#`` lines are comments):

* joints: ``t, q1, ..., qn`` (rad or m); ``q1_deg`` ... for degrees;
* tool poses: ``t, x, y, z`` (position only) or ``t, x, y, z, roll, pitch,
  yaw`` (ZYX, rad; ``roll_deg`` ... for degrees), positions in metres in the
  world frame.

Tool poses are turned into joints with *continuous branch selection*: every
IK branch is computed (closed form where the model has one, else numerical IK
warm-started from the previous sample), and at each sample the branch closest
to the previous sample's joints is kept, preferring branches within the
joint limits.  Revolute joints are unwrapped by multiples of 2 pi towards the
previous sample when that stays within the limits (a +-360 deg joint 1 can
then follow a helix round and round).
"""

from __future__ import annotations

import csv
import hashlib
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from armtrack.errors import InputError
from armtrack.robot.model import Robot

__all__ = ["JointTrajectory", "read_trajectory", "read_csv_table", "joints_from_poses", "from_runlog",
           "write_joint_csv", "joint_csv_text", "sha256_file"]


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """A sampled joint trajectory and where it came from.

    Attributes
    ----------
    t : (T,) float
        Strictly increasing times (s).
    q : (T, n) float
        Joint positions (rad or m).
    source : str
    kind : {"joints", "poses", "runlog"}
    target : (T, 4, 4) or (T, 3) ndarray or None
        The tool targets, for pose input.
    ik_residual : (T,) float or None
        Position residual of the chosen IK solution (m).
    ik_reachable : (T,) bool or None
        Some IK solution exists (ignoring joint limits).
    ik_valid : (T,) bool or None
        Some IK solution exists within the joint limits.
    branch : (T,) int or None
        Index of the chosen closed-form branch (-1 for numerical IK).
    """

    t: np.ndarray
    q: np.ndarray
    source: str = ""
    kind: str = "joints"
    target: np.ndarray | None = None
    ik_residual: np.ndarray | None = None
    ik_reachable: np.ndarray | None = None
    ik_valid: np.ndarray | None = None
    branch: np.ndarray | None = None

    @property
    def T(self) -> int:
        return len(self.t)


#: Largest magnitude of a time, position or angle in a trajectory file (s, m, rad, deg):
#: finite but absurd values would overflow the checks' arithmetic.
MAX_ABS = 1e6


#: Smallest step between samples (s): velocities and accelerations are finite differences, and
#: steps of 1e-300 s would overflow them.
MIN_DT = 1e-6


def _check_times(t, file):
    if len(t) < 2:
        raise InputError(f"expected at least 2 samples, got {len(t)}", file=file)
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        raise InputError(f"expected strictly increasing times, but t[{i + 1}] = {t[i + 1]:g} follows "
                         f"t[{i}] = {t[i]:g}", file=file, path=f"row {i + 2}")
    if np.any(dt < MIN_DT):
        i = int(np.flatnonzero(dt < MIN_DT)[0])
        raise InputError(f"expected samples at least {MIN_DT:g} s apart, but t[{i + 1}] = {t[i + 1]:g} follows "
                         f"t[{i}] = {t[i]:g}", file=file, path=f"row {i + 2}")


def read_csv_table(path) -> tuple[list[str], np.ndarray]:
    """Header names and the (rows, columns) float table of a CSV file.

    ``#`` lines and blank lines are skipped; every failure is an
    :class:`InputError` naming the file and the row.
    """
    from armtrack.fileio import path_kind

    p = Path(path)
    file = str(path)
    kind = path_kind(p)
    if kind != "file":
        raise InputError("trajectory file not found" if kind is None else "expected a file", file=file)
    try:
        text = p.read_text("utf-8")
    except UnicodeDecodeError:
        raise InputError("expected UTF-8 text", file=file) from None
    rows = [(i + 1, r) for i, r in enumerate(csv.reader(io.StringIO(text)))
            if r and not r[0].lstrip().startswith("#") and any(c.strip() for c in r)]
    if not rows:
        raise InputError("empty trajectory file", file=file)
    lineno, header = rows[0]
    header = [h.strip() for h in header]
    try:
        [float(h) for h in header]
        raise InputError("expected a header row naming the columns (t, q1 ... qn, or t, x, y, z "
                         "[, roll, pitch, yaw])", file=file, path="row 1")
    except ValueError:
        pass
    data = np.empty((len(rows) - 1, len(header)))
    for k, (ln, r) in enumerate(rows[1:]):
        if len(r) != len(header):
            raise InputError(f"expected {len(header)} values (like the header), got {len(r)}", file=file,
                             path=f"line {ln}")
        for c, v in enumerate(r):
            try:
                x = float(v)
            except ValueError:
                raise InputError(f"expected a number in column {header[c]!r}, got {v.strip()!r}", file=file,
                                 path=f"line {ln}") from None
            if not np.isfinite(x):
                raise InputError(f"expected a finite number in column {header[c]!r}, got {v.strip()!r}",
                                 file=file, path=f"line {ln}")
            if abs(x) > MAX_ABS:
                raise InputError(f"expected a magnitude <= {MAX_ABS:g} in column {header[c]!r} (s, m, rad or "
                                 f"deg), got {v.strip()!r}", file=file, path=f"line {ln}")
            data[k, c] = x
    return header, data


def _col(header, name):
    """Index and degree flag of column ``name`` (or ``name_deg``), or None."""
    low = [h.lower() for h in header]
    if name in low:
        return low.index(name), False
    if name + "_deg" in low:
        return low.index(name + "_deg"), True
    return None


def read_trajectory(path, robot: Robot, *, q0=None, branch: int | None = None) -> JointTrajectory:
    """Read a joint or tool-pose CSV file (see the module docstring).

    Parameters
    ----------
    path : path
    robot : Robot
    q0 : (n,) array_like, optional
        Configuration near which the first IK solution is chosen (pose input).
    branch : int, optional
        Closed-form branch for the first sample (pose input).
    """
    file = str(path)
    header, data = read_csv_table(path)
    ti = _col(header, "t") or _col(header, "time")
    if ti is None or ti[1]:
        raise InputError(f"expected a time column 't' (s), got columns {', '.join(header)}", file=file,
                         path="header")
    t = data[:, ti[0]]
    _check_times(t, file)
    n = robot.n
    qcols = [_col(header, f"q{i + 1}") for i in range(n)]
    if all(c is not None for c in qcols):
        extra = [h for h in header if h.lower() not in
                 {"t", "time"} | {f"q{i + 1}" for i in range(n)} | {f"q{i + 1}_deg" for i in range(n)}]
        if any(h.lower().startswith("q") and h[1:].split("_")[0].isdigit() for h in extra):
            raise InputError(f"expected {n} joint columns q1 .. q{n} for {robot.name}, got also "
                             f"{', '.join(extra)}", file=file, path="header")
        q = np.stack([np.radians(data[:, c]) if deg and not robot.prismatic[i] else data[:, c]
                      for i, (c, deg) in enumerate(qcols)], axis=1)
        return JointTrajectory(t=t, q=q, source=file, kind="joints")
    if any(c is not None for c in qcols) or any(h.lower().startswith("q") for h in header):
        missing = [f"q{i + 1}" for i, c in enumerate(qcols) if c is None]
        raise InputError(f"expected joint columns q1 .. q{n} for {robot.name} ({n} joints); missing "
                         f"{', '.join(missing) or 'none'}", file=file, path="header")
    pcols = [_col(header, k) for k in ("x", "y", "z")]
    if any(c is None for c in pcols):
        raise InputError(f"expected columns t, q1 .. q{n} (joints) or t, x, y, z [, roll, pitch, yaw] "
                         f"(tool poses), got {', '.join(header)}", file=file, path="header")
    if any(c[1] for c in pcols):
        raise InputError("positions are in metres (x, y, z), not degrees", file=file, path="header")
    pos = np.stack([data[:, c[0]] for c in pcols], axis=1)
    rcols = [_col(header, k) for k in ("roll", "pitch", "yaw")]
    if any(c is not None for c in rcols):
        if any(c is None for c in rcols):
            raise InputError("expected all of roll, pitch, yaw or none of them", file=file, path="header")
        from armtrack.robot.kinematics import R_from_rpy
        rpy = np.stack([np.radians(data[:, c]) if deg else data[:, c] for c, deg in rcols], axis=1)
        target = np.zeros((len(t), 4, 4))
        target[:, :3, :3] = R_from_rpy(rpy)
        target[:, :3, 3] = pos
        target[:, 3, 3] = 1
    else:
        target = pos
    return joints_from_poses(robot, t, target, q0=q0, branch=branch, source=file)


def _unwrap_towards(q, prev, lo, hi, revolute):
    """Shift revolute joints by 2 pi k towards ``prev`` when the result stays within [lo, hi]."""
    k = np.round((prev - q) / (2 * np.pi))
    cand = q + 2 * np.pi * k
    ok = revolute & (cand >= lo) & (cand <= hi)
    return np.where(ok, cand, q)


def _shifts(q, lo, hi, revolute):
    """Every 2 pi k shift of revolute joints of ``q`` (n,) within [lo, hi] (the product over joints)."""
    opts = []
    for j in range(len(q)):
        if not revolute[j]:
            opts.append([q[j]])
            continue
        ks = np.arange(np.ceil((lo[j] - q[j]) / (2 * np.pi) - 1e-12), np.floor((hi[j] - q[j]) / (2 * np.pi) + 1e-12) + 1)
        opts.append(list(q[j] + 2 * np.pi * ks) or [q[j]])
    grids = np.meshgrid(*opts, indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1)


def _fits_limits(Q, lo, hi, revolute):
    """(...,) bool: some 2 pi k shift of the revolute joints of Q (..., n) lies within [lo, hi]."""
    two_pi = 2 * np.pi
    rev_ok = np.ceil((lo - Q) / two_pi - 1e-12) <= np.floor((hi - Q) / two_pi + 1e-12)
    pri_ok = (Q >= lo) & (Q <= hi)
    return np.all(np.where(revolute, rev_ok, pri_ok), axis=-1)


def _greedy(Q, ok, start_k, start_q, lo, hi, revolute):
    """Follow the branches from ``start_q`` (branch ``start_k``), choosing the closest branch each sample.

    Each branch is first unwrapped continuously (2 pi k nearest the previous
    sample); when that leaves the limits, the in-limit shift (a rewind) is a
    second candidate.  In-limit candidates are preferred, then the nearest.
    """
    Tn, K, n = Q.shape
    q = np.empty((Tn, n))
    br = np.empty(Tn, int)
    q[0], br[0] = start_q, start_k
    prev = start_q
    for i in range(1, Tn):
        k = np.round((prev - Q[i]) / (2 * np.pi)) * revolute
        cont = Q[i] + 2 * np.pi * k                                   # (K, n)
        alt = _unwrap_towards(Q[i], prev, lo, hi, revolute)
        alt = np.where((Q[i] >= lo) & (Q[i] <= hi), Q[i], alt)
        cands = np.concatenate([cont, alt])
        kk = np.concatenate([np.arange(K), np.arange(K)])
        reach = np.concatenate([ok[i], ok[i]])
        inlim = np.all((cands >= lo) & (cands <= hi), axis=1) & reach
        pool = np.flatnonzero(inlim) if inlim.any() else (np.flatnonzero(reach) if reach.any()
                                                          else np.arange(2 * K))
        dist = np.abs(cands[pool] - prev).max(axis=1)
        c = int(pool[np.argmin(dist)])
        q[i], br[i] = cands[c], kk[c]
        prev = q[i]
    return q, br


def _score(q, lo, hi, step, max_step):
    over = np.maximum(lo - q, 0).max(axis=1) + np.maximum(q - hi, 0).max(axis=1)
    return (int(np.count_nonzero(over > 0)), int(np.count_nonzero(step > max_step)), float(over.sum()))


def joints_from_poses(robot: Robot, t, target, *, q0=None, branch: int | None = None, tol: float = 1e-6,
                      max_joint_step: float = np.radians(20.0), source: str = "") -> JointTrajectory:
    """IK with continuous branch selection.

    Parameters
    ----------
    robot : Robot
    t : (T,) float
    target : (T, 3) positions or (T, 4, 4) poses (world frame)
    q0 : (n,), optional
        The first sample picks the branch closest to ``q0``.
    branch : int, optional
        The first sample uses this closed-form branch.
    tol : float
        Position residual (m) accepted as a solution.
    max_joint_step : float
        Jump threshold (rad) used to rank candidate starts.

    Returns
    -------
    JointTrajectory with ``ik_*`` fields and ``branch`` filled in.
    """
    from armtrack.robot import ik as IK

    t = np.asarray(t, float)
    target = np.asarray(target, float)
    Tn = len(t)
    lo, hi = robot.qlim
    rev = ~robot.prismatic
    position_only = target.shape[1:] == (3,)
    closed = position_only and robot.n in (2, 3)
    if closed:
        try:
            res = IK.ik_analytic(robot, target)
        except InputError:
            closed = False
    q = np.empty((Tn, robot.n))
    resid = np.empty(Tn)
    reach = np.empty(Tn, bool)
    valid = np.empty(Tn, bool)
    br = np.full(Tn, -1, int)
    if closed:
        Q = res.q                                   # (T, k, n)
        K = Q.shape[1]
        ok_reach = res.residual < tol               # (T, k)
        if branch is not None and not 0 <= branch < K:
            raise InputError(f"expected a branch in 0 .. {K - 1}, got {branch}", path="branch")
        # Candidate starts: each allowed branch at the first sample, with every
        # 2 pi shift within the limits; keep the run with the fewest samples
        # beyond the limits, then the fewest jumps, then the least excess.
        ks = [branch] if branch is not None else [k for k in range(K) if ok_reach[0, k]] or list(range(K))
        starts = [(k, s) for k in ks for s in _shifts(Q[0, k], lo, hi, rev)]
        if q0 is not None:
            q0 = np.asarray(q0, float)
            d = [np.abs(s - q0).max() for _, s in starts]
            starts = [starts[int(np.argmin(d))]]
        best = None
        for k, s in starts:
            qq, bb = _greedy(Q, ok_reach, k, s, lo, hi, rev)
            stp = np.abs(np.diff(qq, axis=0)).max(axis=1)
            sc = _score(qq, lo, hi, stp, max_joint_step) + (float(stp.sum()),)
            if best is None or sc < best[0]:
                best = (sc, qq, bb)
        q, br = best[1], best[2]
        resid = res.residual[np.arange(Tn), br]
        reach = ok_reach.any(axis=1)
        valid = (_fits_limits(Q, lo, hi, rev) & ok_reach).any(axis=1)
    else:
        rng = np.random.default_rng(0)
        prev = None if q0 is None else np.asarray(q0, float)
        for i in range(Tn):
            tgt = target[i:i + 1]
            if prev is None:
                r = IK.ik_lm(robot, tgt, q0=robot.random_q(rng, 1)[0][None], restarts=50, rng=rng,
                             position_only=position_only)
            else:
                r = IK.ik_lm(robot, tgt, q0=prev[None], restarts=0, rng=rng, position_only=position_only)
                if not r.success[0]:
                    r = IK.ik_lm(robot, tgt, q0=prev[None], restarts=30, rng=rng, position_only=position_only)
            qi = r.q[0]
            if prev is not None:
                qi = _unwrap_towards(qi, prev, lo, hi, rev)
            q[i] = qi
            resid[i] = r.residual[0]
            reach[i] = r.residual[0] < tol
            valid[i] = bool(r.success[0]) and bool(robot.within_limits(qi))
            prev = qi
    return JointTrajectory(t=t, q=q, source=source, kind="poses", target=target, ik_residual=resid,
                           ik_reachable=reach, ik_valid=valid, branch=br)


def from_runlog(run_dir, episode: int = 0) -> JointTrajectory:
    """The joint trajectory of one episode of a saved run (``RunLog.load``)."""
    from armtrack.sim.runlog import RunLog

    log = RunLog.load(run_dir)
    if not 0 <= episode < log.B:
        raise InputError(f"expected an episode in 0 .. {log.B - 1}, got {episode}", file=str(run_dir),
                         path="episode")
    t = np.asarray(log.t, float)
    _check_times(t, str(run_dir))
    q = np.asarray(log.q[:, episode], float)
    if not np.all(np.isfinite(q)):
        raise InputError("the run's joint positions contain NaN or inf", file=str(run_dir), path="q")
    return JointTrajectory(t=t, q=q, source=str(run_dir), kind="runlog")


def joint_csv_text(t, q, header_comment: str = "") -> str:
    """CSV text ``t, q1 .. qn`` with 17 significant digits (exact float round trip)."""
    t = np.asarray(t, float)
    q = np.asarray(q, float)
    out = io.StringIO()
    for line in header_comment.splitlines():
        out.write(f"# {line}\n")
    out.write(",".join(["t"] + [f"q{i + 1}" for i in range(q.shape[1])]) + "\n")
    for ti, qi in zip(t, q):
        out.write(",".join(repr(float(v)) for v in (ti, *qi)) + "\n")
    return out.getvalue()


def write_joint_csv(path, t, q, header_comment: str = "") -> Path:
    """Write ``t, q1 .. qn`` atomically."""
    from armtrack.fileio import atomic_write_text
    return atomic_write_text(path, joint_csv_text(t, q, header_comment))


def sha256_file(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
