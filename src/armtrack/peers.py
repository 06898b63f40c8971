"""Build peer-library models (Pinocchio, Robotics Toolbox) from an armtrack Robot.

Tests and benchmarks check armtrack against these peers *built from the same
parameters*.  The peers are optional dependencies (extras ``test`` and
``bench``) and are imported lazily.

Pinocchio mapping.  A DH link is split into the part before the joint motion
(``pre``) and after it (``post``):

* DH revolute:   pre = I,                post = Rz(off) Tz(d) Tx(a) Rx(alpha)
* DH prismatic:  pre = Rz(theta),        post = Tz(off) Tx(a) Rx(alpha)
* MDH revolute:  pre = Rx(alpha) Tx(a),  post = Rz(off) Tz(d)
* MDH prismatic: pre = Rx(alpha) Tx(a) Rz(theta), post = Tz(off)

Joint ``i`` of the Pinocchio model is a RZ or PZ joint placed at
``post_{i-1} pre_i`` in its parent (``base pre_1`` for the first), so the link
frame ``i`` is ``joint_i(q) post_i`` and its inertia is ``post_i`` acting on
the armtrack inertia.  The tool is an operational frame at ``post_n tool``.
"""

from __future__ import annotations

import numpy as np

from armtrack.robot.model import Robot

__all__ = ["to_pinocchio", "to_rtb"]


def _Rz(t):
    c, s = np.cos(t), np.sin(t)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def _Rx(t):
    c, s = np.cos(t), np.sin(t)
    T = np.eye(4)
    T[1:3, 1:3] = [[c, -s], [s, c]]
    return T


def _Tx(a):
    T = np.eye(4)
    T[0, 3] = a
    return T


def _Tz(d):
    T = np.eye(4)
    T[2, 3] = d
    return T


def _pre_post(robot: Robot, ln):
    if robot.convention == "dh":
        if ln.is_prismatic:
            return _Rz(ln.theta), _Tz(ln.offset) @ _Tx(ln.a) @ _Rx(ln.alpha)
        return np.eye(4), _Rz(ln.offset) @ _Tz(ln.d) @ _Tx(ln.a) @ _Rx(ln.alpha)
    if ln.is_prismatic:
        return _Rx(ln.alpha) @ _Tx(ln.a) @ _Rz(ln.theta), _Tz(ln.offset)
    return _Rx(ln.alpha) @ _Tx(ln.a), _Rz(ln.offset) @ _Tz(ln.d)


def to_pinocchio(robot: Robot, payload_free: bool = True):
    """A Pinocchio model of ``robot``.

    Returns
    -------
    model : pinocchio.Model
        With ``armature`` set to the motor inertias and ``gravity`` to the
        robot's.  Friction is not modelled.
    tool_frame : int
        Id of the operational frame at the tool.
    """
    from armtrack._optional import require
    pin = require("pinocchio", "the Pinocchio peer model")

    model = pin.Model()
    parent = 0
    prev_post = robot.base.copy()
    for i, ln in enumerate(robot.links):
        pre, post = _pre_post(robot, ln)
        M = prev_post @ pre
        placement = pin.SE3(M[:3, :3].copy(), M[:3, 3].copy())
        jm = pin.JointModelPZ() if ln.is_prismatic else pin.JointModelRZ()
        jid = model.addJoint(parent, jm, placement, ln.name or f"j{i + 1}")
        Y = pin.Inertia(ln.mass, ln.com.copy(), ln.inertia.copy())
        P = pin.SE3(post[:3, :3].copy(), post[:3, 3].copy())
        model.appendBodyToJoint(jid, P.act(Y), pin.SE3.Identity())
        model.addFrame(pin.Frame(f"link{i + 1}", jid, P, pin.FrameType.OP_FRAME))
        parent = jid
        prev_post = post
    Tt = prev_post @ robot.tool
    fid = model.addFrame(pin.Frame("tool", parent, pin.SE3(Tt[:3, :3].copy(), Tt[:3, 3].copy()),
                                   pin.FrameType.OP_FRAME))
    model.armature = np.array([ln.motor_inertia for ln in robot.links])
    model.gravity.linear = np.asarray(robot.gravity, float).copy()
    return model, fid


def to_rtb(robot: Robot):
    """A Robotics Toolbox ``DHRobot`` of ``robot`` (same kinematics and inertias)."""
    from armtrack._optional import require
    rtb = require("roboticstoolbox", "the Robotics Toolbox peer model")
    SE3 = require("spatialmath", "the Robotics Toolbox peer model").SE3

    links = []
    for ln in robot.links:
        kw = dict(a=ln.a, alpha=ln.alpha, offset=ln.offset, qlim=list(ln.qlim), m=ln.mass,
                  r=list(ln.com), I=ln.inertia.copy(), Jm=ln.motor_inertia, G=1.0,
                  B=ln.viscous, Tc=[ln.coulomb, -ln.coulomb])
        if robot.convention == "dh":
            L = rtb.PrismaticDH(theta=ln.theta, **kw) if ln.is_prismatic else rtb.RevoluteDH(d=ln.d, **kw)
        else:
            L = rtb.PrismaticMDH(theta=ln.theta, **kw) if ln.is_prismatic else rtb.RevoluteMDH(d=ln.d, **kw)
        links.append(L)
    r = rtb.DHRobot(links, name=robot.name, base=SE3(robot.base, check=False),
                    tool=SE3(robot.tool, check=False), gravity=np.asarray(robot.gravity))
    return r
