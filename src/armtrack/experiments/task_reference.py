"""Task-space references for the simulator: continuous-branch IK of a tool path.

A scenario's ``[reference]`` in task space is a tool position path; joint
controllers need joint references.  :class:`TaskReference` gives both: the
task fields ``x_d`` etc. and their IK image ``q_d``, ``qd_d``, ``qdd_d``,
following one IK branch continuously (:func:`ik_path`).  :class:`Planar3`
lifts a 2-D path (x, y in the base plane) to 3-D.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from armtrack.errors import InputError

__all__ = ["Planar3", "TaskReference", "ik_path", "ik_near"]


class Planar3:
    """A 2-D task reference lifted to 3-D (z = 0 in the base frame)."""

    def __init__(self, traj):
        self.traj = traj

    def sample(self, ts):
        from armtrack.trajectory import Kinematics
        k = self.traj.sample(ts)
        pad = [(0, 0)] * (np.ndim(k.p) - 1) + [(0, 1)]
        return Kinematics(np.pad(k.p, pad), np.pad(k.v, pad), np.pad(k.a, pad))


class TaskReference:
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
        qs = ik_path(self.robot, p, self.q_prev)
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


def ik_path(robot, P, q_prev):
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


def ik_near(robot, p, q_prev):
    """IK solution for position p nearest to q_prev."""
    return ik_path(robot, np.asarray(p, float)[None], q_prev)[0]
