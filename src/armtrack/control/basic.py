"""Basic joint-space torque controllers: PD with gravity compensation and
computed torque.  Enough to exercise and benchmark the simulator; richer
families live in their own modules.

Shapes: q, qd, references and commands (B, n); gains scalar, (n,) or (B, n).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armtrack.control.base import Controller, Measurement, Reference, as_gain, register
from armtrack.robot import dynamics as _dyn

__all__ = ["PD", "PDParams", "ComputedTorque", "ComputedTorqueParams", "JointControllerState"]


@dataclass(frozen=True, eq=False)
class JointControllerState:
    """State of the basic controllers (they are memoryless, so this holds the model).

    Attributes
    ----------
    robot : Robot
        The controller's model (may differ from the plant's).
    inertials : Inertials or None
    Kp, Kd : (B, n) ndarray
    """

    robot: object
    inertials: object
    Kp: np.ndarray
    Kd: np.ndarray


def _errors(meas: Measurement, ref: Reference):
    (q_d,) = ref.require("q_d")
    qd_d = ref.qd_d if ref.qd_d is not None else np.zeros_like(meas.qd)
    return q_d - meas.q, qd_d - meas.qd


@dataclass(frozen=True, eq=False)
class PDParams:
    """Joint PD gains (N m / rad, N m s / rad) and whether to add g(q)."""

    Kp: object = 100.0
    Kd: object = 20.0
    gravity_comp: bool = True


@register("pd")
class PD(Controller):
    """``tau = Kp (q_d - q) + Kd (qd_d - qd) [+ g(q)]`` using the controller's model for g."""

    command_type = "torque"
    Params = PDParams
    #: The fused loop (armtrack.sim._numba) implements all of PDParams.
    FUSED_KERNEL = "pd"
    FUSED_FIELDS = frozenset({"Kp", "Kd", "gravity_comp"})

    @staticmethod
    def init(params: PDParams, robot, B: int, rng, inertials=None) -> JointControllerState:
        if params.gravity_comp and inertials is None and (robot.closed_form is not None or robot.has_inertia):
            inertials = _dyn.inertials_of(robot)
        return JointControllerState(robot, inertials, as_gain(params.Kp, B, robot.n, "Kp"),
                                    as_gain(params.Kd, B, robot.n, "Kd"))

    @staticmethod
    def step(params: PDParams, state: JointControllerState, t, meas: Measurement, ref: Reference):
        e, ed = _errors(meas, ref)
        tau = state.Kp * e + state.Kd * ed
        if params.gravity_comp:
            tau = tau + _dyn.gravity_torque(state.robot, meas.q, inertials=state.inertials)
        return tau, state


@dataclass(frozen=True, eq=False)
class ComputedTorqueParams:
    """Outer-loop gains of computed torque; ``friction_comp`` adds the model's friction."""

    Kp: object = 100.0
    Kd: object = 20.0
    friction_comp: bool = False


@register("computed_torque")
class ComputedTorque(Controller):
    """``tau = M(q) (qdd_d + Kd ed + Kp e) + C(q, qd) qd + g(q)``.

    With the exact model the closed loop is ``e'' + Kd e' + Kp e = 0`` per joint.
    """

    command_type = "torque"
    Params = ComputedTorqueParams
    #: The fused loop (armtrack.sim._numba) implements all of ComputedTorqueParams.
    FUSED_KERNEL = "computed_torque"
    FUSED_FIELDS = frozenset({"Kp", "Kd", "friction_comp"})

    @staticmethod
    def init(params: ComputedTorqueParams, robot, B: int, rng, inertials=None) -> JointControllerState:
        if inertials is None:
            inertials = _dyn.inertials_of(robot)
        return JointControllerState(robot, inertials, as_gain(params.Kp, B, robot.n, "Kp"),
                                    as_gain(params.Kd, B, robot.n, "Kd"))

    @staticmethod
    def step(params: ComputedTorqueParams, state: JointControllerState, t, meas: Measurement,
             ref: Reference):
        e, ed = _errors(meas, ref)
        qdd_d = ref.qdd_d if ref.qdd_d is not None else 0.0
        v = qdd_d + state.Kd * ed + state.Kp * e
        tau = _dyn.rnea(state.robot, meas.q, meas.qd, v, inertials=state.inertials,
                        friction=params.friction_comp)
        return tau, state
