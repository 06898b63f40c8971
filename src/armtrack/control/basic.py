"""Basic joint-space torque controllers: PD with gravity compensation and
computed torque.  Enough to exercise and benchmark the simulator; richer
families live in their own modules.

Shapes: q, qd, references and commands (B, n); gains scalar, (n,) or (B, n).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armtrack._fused import FusedSetup
from armtrack.control import _basic_numba
from armtrack.control.base import Controller, Measurement, Reference, as_gain, gain, gain_rows, register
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

    Kp: object = gain(100.0)
    Kd: object = gain(20.0)
    gravity_comp: bool = True


@register("pd")
class PD(Controller):
    """``tau = Kp (q_d - q) + Kd (qd_d - qd) [+ g(q)]`` using the controller's model for g."""

    command_type = "torque"
    Params = PDParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of PDParams.
    FUSED_LAW = _basic_numba.pd_law
    FUSED_FIELDS = frozenset({"Kp", "Kd", "gravity_comp"})
    FUSED_REFERENCE = ("q_d", "qd_d", "qdd_d")
    FUSED_SOA = "pd"

    @staticmethod
    def fused_setup(params: PDParams, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        g = float(bool(params.gravity_comp))
        return FusedSetup(gain_rows(params, ("Kp", "Kd"), B, robot.n, (g,)), np.zeros((B, 0)), bool(g))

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

    Kp: object = gain(100.0)
    Kd: object = gain(20.0)
    friction_comp: bool = False


@register("computed_torque")
class ComputedTorque(Controller):
    """``tau = M(q) (qdd_d + Kd ed + Kp e) + C(q, qd) qd + g(q)``.

    With the exact model the closed loop is ``e'' + Kd e' + Kp e = 0`` per joint.
    """

    command_type = "torque"
    Params = ComputedTorqueParams
    #: Compiled step for the fused loop (armtrack._fused); implements all of ComputedTorqueParams.
    FUSED_LAW = _basic_numba.computed_torque_law
    FUSED_FIELDS = frozenset({"Kp", "Kd", "friction_comp"})
    FUSED_REFERENCE = ("q_d", "qd_d", "qdd_d")
    FUSED_SOA = "computed_torque"

    @staticmethod
    def fused_setup(params: ComputedTorqueParams, robot, B, q0, qd0, inertials=None) -> FusedSetup:
        fric = 1.0 if params.friction_comp else 0.0          # the robot kernels' viscous + sign mode
        return FusedSetup(gain_rows(params, ("Kp", "Kd"), B, robot.n, (fric,)), np.zeros((B, 0)), True)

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
