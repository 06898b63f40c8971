"""Plants: what the simulator integrates.

Every plant is batched over B episodes and exposes

* ``command_type`` : "torque" | "position" | "velocity" (what ``u`` means),
* ``initial_state(q0, qd0) -> x`` (B, m),
* ``rhs(x, u, env) -> xdot`` (B, m) with ``u`` (B, n) held over the step,
* ``outputs(x, u, xdot, env) -> (q, qd, qdd)`` each (B, n),
* ``project(x) -> x`` applied after each step (state constraints),
* ``applied(u) -> u`` the command actually reaching the joints (saturation).

``env`` is a :class:`PlantEnv` holding the disturbances active during the
step (payload-modified inertials, additive joint torque, tool wrench).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armtrack.errors import InputError
from armtrack.robot import kinematics as kin
from armtrack.robot import dynamics as _dyn

__all__ = ["PlantEnv", "RigidBodyPlant", "KinematicPlant", "PLANTS"]


@dataclass(eq=False)
class PlantEnv:
    """Disturbances active over one plant step.

    Attributes
    ----------
    inertials : Inertials or None
        The plant's current inertial parameters (None: the robot's own).
    tau_add : (B, n) ndarray or None
        Additive joint torque (noise), N m.
    wrench : (B, 6) ndarray or None
        External wrench ``[f; m]`` at the tool point, world axes (N, N m);
        it enters as ``J(q)^T wrench``.
    """

    inertials: object = None
    tau_add: np.ndarray | None = None
    wrench: np.ndarray | None = None


def _limit(v, n, name):
    v = np.asarray(v, dtype=float)
    if np.any(np.isnan(v)) or np.any(v <= 0):
        raise InputError("expected positive limits (or inf)", path=name)
    return np.broadcast_to(v, v.shape if v.ndim > 1 else (n,)).copy()


class RigidBodyPlant:
    """Torque-driven rigid-body arm: ``M(q) qdd + C qd + g + tau_f = sat(u) + tau_add + J^T w``.

    Parameters
    ----------
    robot : Robot
        The true model (motor inertia is part of the dynamics).
    inertials : Inertials, optional
        True inertial parameters; default the robot's own.
    friction : bool
        Include the links' viscous + Coulomb joint friction.
    saturate : bool
        Clip the commanded torque to ``±robot.tlim`` (inf = no limit).
    tlim : (n,) or (B, n) array, optional
        Override the torque limits (N m).
    """

    command_type = "torque"

    def __init__(self, robot, inertials=None, friction: bool = True, saturate: bool = True, tlim=None):
        self.robot = robot
        self.n = robot.n
        self.inertials = inertials if inertials is not None else _dyn.inertials_of(robot)
        self.friction = bool(friction)
        self.tlim = _limit(robot.tlim if tlim is None else tlim, robot.n, "tlim")
        self.saturate = bool(saturate) and bool(np.any(np.isfinite(self.tlim)))
        self.has_friction = self.friction and any(ln.viscous or ln.coulomb for ln in robot.links)

    def initial_state(self, q0, qd0):
        return np.concatenate([q0, qd0], axis=-1)

    def applied(self, u):
        if self.saturate:
            return np.clip(u, -self.tlim, self.tlim)
        return u

    def joint_torque(self, q, u, env: PlantEnv):
        """Total joint torque from the (saturated) command plus disturbances."""
        tau = u
        if env.tau_add is not None:
            tau = tau + env.tau_add
        if env.wrench is not None:
            J = kin.jacobian(self.robot, q)                    # (B, 6, n)
            tau = tau + np.einsum("bij,bi->bj", J, env.wrench)
        return tau

    def rhs(self, x, u, env: PlantEnv):
        n = self.n
        q, qd = x[:, :n], x[:, n:]
        tau = self.joint_torque(q, u, env)
        inert = env.inertials if env.inertials is not None else self.inertials
        qdd = _dyn.forward_dynamics(self.robot, q, qd, tau, inertials=inert, friction=self.has_friction)
        return np.concatenate([qd, qdd], axis=-1)

    def outputs(self, x, u, xdot, env):
        n = self.n
        return x[:, :n], x[:, n:], xdot[:, n:]

    def project(self, x):
        return x


class KinematicPlant:
    """Position- or velocity-commanded arm with a joint servo lag and velocity limits.

    Parameters
    ----------
    robot : Robot
    command : {"position", "velocity"}
    order : {1, 2} for "position", {0, 1} for "velocity"
        Position, first order: ``qd = sat((u - q) / T)``.
        Position, second order: ``qdd = wn^2 (u - q) - 2 zeta wn qd`` with
        ``|qd| <= vlim`` enforced (the velocity state saturates).
        Velocity, first order: ``qdd = (sat(u) - qd) / T``; order 0: ``qd = sat(u)``.
    time_constant : float or (n,) / (B, n) array
        T (s) of the first-order lags.
    wn, zeta : float or arrays
        Natural frequency (rad/s) and damping of the second-order servo.
    vlim : (n,) array, optional
        Joint velocity limits; default ``robot.vlim`` (inf = none).
    """

    #: The servo orders each command supports.
    ORDERS = {"position": (1, 2), "velocity": (0, 1)}

    def __init__(self, robot, command: str = "position", order: int = 1, time_constant=0.05,
                 wn=30.0, zeta=1.0, vlim=None):
        if command not in self.ORDERS:
            raise InputError(f"expected command 'position' or 'velocity', got {command!r}", path="command")
        ok = self.ORDERS[command]
        if order not in ok:
            raise InputError(f"a {command}-commanded servo supports order {ok}, got {order!r}",
                             path="order")
        self.robot, self.n = robot, robot.n
        self.command_type, self.order = command, order
        self.T = np.asarray(time_constant, float)
        self.wn, self.zeta = np.asarray(wn, float), np.asarray(zeta, float)
        for nm, v in (("time_constant", self.T), ("wn", self.wn)):
            if np.any(~np.isfinite(v)) or np.any(v <= 0):
                raise InputError("expected positive finite numbers", path=nm)
        if np.any(~np.isfinite(self.zeta)) or np.any(self.zeta < 0):
            raise InputError("expected finite numbers >= 0", path="zeta")
        self.vlim = _limit(robot.vlim if vlim is None else vlim, robot.n, "vlim")
        # First-order position and ideal velocity servos have q as their only state.
        self.m_per_joint = 1 if (command, order) in (("position", 1), ("velocity", 0)) else 2
        self.inertials = None

    def initial_state(self, q0, qd0):
        if self.m_per_joint == 1:
            return np.array(q0, dtype=float, copy=True)
        return np.concatenate([q0, np.clip(qd0, -self.vlim, self.vlim)], axis=-1)

    def applied(self, u):
        if self.command_type == "velocity":
            return np.clip(u, -self.vlim, self.vlim)
        return u

    def _qd_qdd(self, x, u):
        n, vl = self.n, self.vlim
        if self.command_type == "position" and self.order == 1:
            raw = (u - x) / self.T
            qd = np.clip(raw, -vl, vl)
            qdd = np.where(np.abs(raw) < vl, -qd / self.T, 0.0)
            return qd, qdd
        if self.command_type == "velocity" and self.order == 0:
            return u, np.zeros_like(u)               # u already saturated by applied()
        q, v = x[:, :n], x[:, n:]
        if self.command_type == "velocity":
            return v, (u - v) / self.T
        acc = self.wn ** 2 * (u - q) - 2.0 * self.zeta * self.wn * v
        # At the velocity limit the servo cannot accelerate further outwards.
        acc = np.where(((v >= vl) & (acc > 0)) | ((v <= -vl) & (acc < 0)), 0.0, acc)
        return np.clip(v, -vl, vl), acc

    def rhs(self, x, u, env=None):
        qd, qdd = self._qd_qdd(x, u)
        if self.m_per_joint == 1:
            return qd
        return np.concatenate([qd, qdd], axis=-1)

    def outputs(self, x, u, xdot, env=None):
        qd, qdd = self._qd_qdd(x, u)
        return x[:, :self.n], qd, qdd

    def project(self, x):
        if self.m_per_joint == 2 and np.any(np.isfinite(self.vlim)):
            x = x.copy()
            x[:, self.n:] = np.clip(x[:, self.n:], -self.vlim, self.vlim)
        return x


#: Plants by scenario name (``[plant] type = "rigid_body"``); the first is the default.
PLANTS = {"rigid_body": RigidBodyPlant, "kinematic": KinematicPlant}


def _rb_qq(self, x, u_prev):
    return x[:, :self.n], x[:, self.n:]


def _kin_qq(self, x, u_prev):
    qd, _ = self._qd_qdd(x, u_prev)
    return x[:, :self.n], qd


RigidBodyPlant.measured = _rb_qq
RigidBodyPlant.measured.__doc__ = "(q, qd) of state x (the previous command is not needed)."
KinematicPlant.measured = _kin_qq
KinematicPlant.measured.__doc__ = "(q, qd) of state x under the previous applied command."
