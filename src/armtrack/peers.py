"""Build peer-library models (Pinocchio, Robotics Toolbox, MuJoCo) from an armtrack Robot.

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

MuJoCo uses the same split: body ``i`` is the frame of joint ``i`` (a hinge
or slide along its local z), placed at ``post_{i-1} pre_i`` in its parent
body (``base pre_1`` in the world body); link ``i``'s inertia is ``post_i``
acting on the armtrack inertia, and sites ``link{i}`` (at ``post_i``) and
``tool`` (at ``post_n tool``) carry the armtrack frames.  See
:func:`to_mujoco` for what the actuators, friction and limits mean.
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

import numpy as np

from armtrack.robot.model import Robot

__all__ = ["to_pinocchio", "to_rtb", "to_mujoco", "mujoco_model", "mujoco_state", "mujoco_joint_state",
           "MUJOCO_MIN_INERTIA"]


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


# ---------------------------------------------------------------------------
# MuJoCo
# ---------------------------------------------------------------------------
#: Lower bound (kg, kg m^2) that the MJCF asks MuJoCo's compiler to put on the mass and on
#: the principal moments of every body (``<compiler boundmass boundinertia>``).  MuJoCo
#: rejects moving bodies whose mass or any principal moment is below 1e-15 and semi-definite
#: inertias, both of which armtrack allows (Puma 560 link 1 has no mass, planar2's links are
#: slender rods).  Bodies above the bound are untouched; below it, M(q) changes by at most
#: this much per body (tests compare to 1e-9 relative).
MUJOCO_MIN_INERTIA = 1e-12

_MJ_INTEGRATORS = ("Euler", "RK4", "implicit", "implicitfast")


def _quat(R) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] >= R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    return q / np.linalg.norm(q)


def _num(*xs) -> str:
    """Numbers for an MJCF attribute, written so that they read back exactly."""
    return " ".join(repr(float(x)) for x in xs)


def _pose(T) -> str:
    return f'pos="{_num(*T[:3, 3])}" quat="{_num(*_quat(T[:3, :3]))}"'


def _gains(v, n, name):
    from armtrack.errors import InputError
    if v is None:
        raise InputError(f'actuator="pd" needs kp and kv, "pid" also ki (N m / rad, N m s / rad, '
                         f'N m / (rad s)): {name} is missing', path=name)
    a = np.asarray(v, float)
    try:
        a = np.broadcast_to(a, (n,))
    except ValueError:
        raise InputError(f"expected a scalar or shape ({n},), got {a.shape} (MuJoCo's actuators "
                         "have one gain per joint; per-episode gains need one model per episode)",
                         path=name) from None
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise InputError(f"expected finite gains >= 0, got {a}", path=name)
    return a


def to_mujoco(robot: Robot, inertials=None, *, timestep: float = 1e-3, integrator: str = "RK4",
              actuator: str | None = "motor", kp=None, kv=None, ki=None, imax: float = np.inf,
              gravity_comp: bool = False, friction: bool = False, saturate: bool = True) -> str:
    """An MJCF model (XML text) of ``robot``, for MuJoCo as a simulation peer.

    One body per link, placed from the DH / MDH rows as described in the
    module docstring: body ``i`` carries joint ``joint{i}`` (``hinge`` or
    ``slide`` along its local z, ``qpos_i = q_i``), the link's mass, centre
    of mass and inertia about the COM (rotated and moved into the body frame
    by ``post_i``), and the motor inertia as the joint's ``armature`` (the
    same ``M += diag(motor)`` as armtrack).  Sites ``link{i}`` are armtrack's
    link frames ``i`` and site ``tool`` the tool frame, so
    ``data.site("tool").xpos`` / ``xmat`` equal :func:`armtrack.robot.kinematics.fkine`.
    Gravity is ``robot.gravity``, the base is ``robot.base``.  There are no
    geoms, the joints have no position limits and no dry friction, and
    contacts and the constraint solver are disabled (``<flag
    contact="disable" constraint="disable"/>``: there is nothing for them to
    do, and skipping the stage makes MuJoCo's step about 7 % faster), so the
    model is the constraint-free rigid-body ODE
    ``M(q) qdd + C(q, qd) qd + g(q) = tau`` of
    :class:`armtrack.sim.plants.RigidBodyPlant` (``friction=False``).

    Parameters
    ----------
    robot : Robot
        A robot whose dynamics come from link inertias (not ``closed_form``).
    inertials : Inertials, optional
        Unbatched inertial parameters to use instead of the robot's own
        (e.g. ``inertials_of(robot).with_payload(...)``).
    timestep : float
        ``<option timestep>`` (s).
    integrator : {"RK4", "Euler", "implicit", "implicitfast"}
        ``<option integrator>``.  RK4 is the classical four-stage method,
        as armtrack's ``integrator="rk4"``.
    actuator : {"motor", "pd", "pid", None}
        ``"motor"``: one ``motor`` per joint, ``ctrl`` = joint torque (N m)
        or force (N).  MuJoCo holds ``ctrl`` over a step, so a controller
        that sets ``ctrl`` before each ``mj_step`` is armtrack's zero-order
        hold exactly.  ``"pd"``: one ``general`` actuator per joint with
        ``gainprm = kp`` and affine ``biasprm = (0, -kp, -kv)``, so
        ``force = kp (ctrl - q) - kv qd`` with ``ctrl`` the set-point
        ``q_d`` (for a moving reference ``ctrl = q_d + kv / kp * qd_d``
        gives ``Kp e + Kd ed``).  This is the form ``mujoco.rollout``
        can run, but it is *continuous-time* PD: MuJoCo evaluates the
        actuator force at every RK4 stage, while armtrack's controller
        samples the state at the control rate and holds its torque over the
        step.  The two are the same ODE as ``dt -> 0`` and differ at order
        ``dt`` at a finite step: the hold acts like a delay of ``dt / 2``
        (ur5, 1 kHz, after a 1 s transient: 3e-4 rad, halving with ``dt``;
        see ``tests/test_peer_mujoco.py``).
        ``"pid"``: MuJoCo's ``pid`` actuator (MuJoCo >= 3.12) with
        ``input="pos"``: ``force = kp (ctrl - q) - kv qd + ki z`` where the
        activation ``z`` integrates ``ctrl - q`` and stops at ``±imax``:
        armtrack's ``PIDParams`` (``i_limit`` = ``imax``) for constant
        set-points, integrated continuously where armtrack sums ``e dt``
        at its control ticks.  ``None``: no actuators.
    kp, kv, ki : float or (n,) array
        Gains of ``actuator="pd"`` / ``"pid"`` (N m / rad, N m s / rad,
        N m / (rad s); N / m ... for prismatic joints).  One gain per joint:
        MuJoCo's gains are model parameters, shared by every rollout of
        one model.
    imax : float
        Anti-windup limit of the ``pid`` integral (rad s or m s); inf = none.
    gravity_comp : bool
        Every body gets ``gravcomp="1"`` and every joint
        ``actuatorgravcomp="true"``: MuJoCo applies an upward force
        ``-m_i gravity`` at each COM, i.e. the exact generalised gravity
        ``g(q)`` of this model, and books it as actuator force.  With
        ``actuator="pd"`` this is armtrack's ``PDParams(gravity_comp=True)``
        when the controller's model is the plant's (the default of
        :func:`armtrack.sim.simulate`), again evaluated continuously rather
        than held.  The compensation always uses the plant's own inertias:
        a controller with a mismatched model needs ``actuator="motor"`` and
        the control law outside MuJoCo.
    friction : bool
        False (default): no joint friction, the peer of
        ``RigidBodyPlant(robot, friction=False)``.  True: each joint's
        ``damping`` is the link's viscous coefficient (a passive
        ``-viscous * qd``, explicit under RK4).  Coulomb friction is never
        exported: MuJoCo's ``frictionloss`` is dry friction solved as a
        soft constraint (it can hold a joint at rest), not armtrack's
        ``coulomb * sign(qd)`` torque, so ``friction=True`` with a link of
        nonzero ``coulomb`` raises :class:`~armtrack.errors.InputError`.
    saturate : bool
        Joints with a finite ``tlim`` get ``actuatorfrcrange = (-tlim, tlim)``:
        MuJoCo clamps the *total* actuator force on the joint (PD plus
        gravity compensation when ``gravity_comp``), which is what
        ``RigidBodyPlant(saturate=True)`` does to the whole command.

    Returns
    -------
    str
        MJCF text; :func:`mujoco_model` compiles it.  Masses and principal
        moments below :data:`MUJOCO_MIN_INERTIA` are raised to it by
        MuJoCo's compiler (which rejects massless moving bodies).

    Raises
    ------
    InputError
        Closed-form dynamics, batched inertials, a bad ``integrator`` /
        ``actuator`` / gains, or Coulomb friction with ``friction=True``.
    """
    from armtrack.errors import InputError
    from armtrack.robot.dynamics import Inertials, inertials_of

    if robot.closed_form is not None:
        raise InputError(f"{robot.name} has closed-form dynamics ({robot.closed_form.kind}); "
                         "MuJoCo needs link inertias", path="closed_form")
    inr = inertials_of(robot) if inertials is None else inertials
    if not isinstance(inr, Inertials) or inr.n != robot.n or inr.batch_shape != ():
        raise InputError("expected unbatched Inertials of the robot's links (one MuJoCo model "
                         "per parameter set)", path="inertials")
    if integrator not in _MJ_INTEGRATORS:
        raise InputError(f"expected one of {_MJ_INTEGRATORS}, got {integrator!r}", path="integrator")
    if not (np.isfinite(timestep) and timestep > 0):
        raise InputError(f"expected timestep > 0, got {timestep}", path="timestep")
    if actuator not in ("motor", "pd", "pid", None):
        raise InputError(f"expected 'motor', 'pd', 'pid' or None, got {actuator!r}", path="actuator")
    n = robot.n
    if actuator in ("pd", "pid"):
        kp, kv = _gains(kp, n, "kp"), _gains(kv, n, "kv")
    if actuator == "pid":
        ki = _gains(ki, n, "ki")
        if not imax > 0:
            raise InputError(f"expected imax > 0 (or inf), got {imax}", path="imax")
    if friction and np.any(inr.coulomb > 0):
        raise InputError("MuJoCo has no coulomb * sign(qd) joint friction (frictionloss is a "
                         "constraint-based dry friction): zero the links' coulomb or use "
                         "friction=False", path="friction")

    m = inr.mass
    c = inr.com
    cc = np.sum(c * c, axis=-1)[:, None, None]
    Ic = inr.I_o - m[:, None, None] * (cc * np.eye(3) - c[:, :, None] * c[:, None, :])

    lines = [f'<mujoco model={quoteattr(robot.name)}>',
             f'  <compiler angle="radian" autolimits="true" inertiafromgeom="false" '
             f'boundmass="{MUJOCO_MIN_INERTIA!r}" boundinertia="{MUJOCO_MIN_INERTIA!r}"/>',
             f'  <option timestep="{_num(timestep)}" integrator="{integrator}" '
             f'gravity="{_num(*robot.gravity)}">',
             '    <flag contact="disable" constraint="disable"/>',
             '  </option>',
             '  <worldbody>',
             f'    <site name="base" {_pose(robot.base)}/>']
    prev = robot.base
    indent = "    "
    for i, ln in enumerate(robot.links):
        pre, post = _pre_post(robot, ln)
        gc = ' gravcomp="1"' if gravity_comp else ""
        lines.append(f'{indent}<body name="body{i + 1}" {_pose(prev @ pre)}{gc}>')
        ind = indent + "  "
        jattr = [f'name="joint{i + 1}"', f'type="{"slide" if ln.is_prismatic else "hinge"}"',
                 'axis="0 0 1"', 'limited="false"', f'armature="{_num(inr.motor[i])}"']
        if friction:
            jattr.append(f'damping="{_num(inr.viscous[i])}"')
        if gravity_comp:
            jattr.append('actuatorgravcomp="true"')
        if saturate and np.isfinite(ln.tlim):
            jattr.append(f'actuatorfrclimited="true" actuatorfrcrange="{_num(-ln.tlim, ln.tlim)}"')
        lines.append(f'{ind}<joint {" ".join(jattr)}/>')
        Rp = post[:3, :3]
        com_b = Rp @ c[i] + post[:3, 3]
        I_b = Rp @ Ic[i] @ Rp.T
        lines.append(f'{ind}<inertial pos="{_num(*com_b)}" mass="{_num(m[i])}" fullinertia="'
                     f'{_num(I_b[0, 0], I_b[1, 1], I_b[2, 2], I_b[0, 1], I_b[0, 2], I_b[1, 2])}"/>')
        lines.append(f'{ind}<site name="link{i + 1}" {_pose(post)}/>')
        if i == n - 1:
            lines.append(f'{ind}<site name="tool" {_pose(post @ robot.tool)}/>')
        prev = post
        indent = ind
    for i in reversed(range(n)):
        lines.append("    " + "  " * i + "</body>")
    lines.append('  </worldbody>')
    if actuator is not None:
        lines.append('  <actuator>')
        for i in range(n):
            if actuator == "motor":
                lines.append(f'    <motor name="act{i + 1}" joint="joint{i + 1}" gear="1"/>')
            elif actuator == "pid":
                lim = f' imax="{_num(imax)}"' if np.isfinite(imax) else ""       # 0 = unclamped
                lines.append(f'    <pid name="act{i + 1}" joint="joint{i + 1}" input="pos" kp="{_num(kp[i])}" '
                             f'kv="{_num(kv[i])}" ki="{_num(ki[i])}"{lim}/>')
            else:
                lines.append(f'    <general name="act{i + 1}" joint="joint{i + 1}" gaintype="fixed" '
                             f'biastype="affine" gainprm="{_num(kp[i])}" biasprm="{_num(0.0, -kp[i], -kv[i])}"/>')
        lines.append('  </actuator>')
    lines.append('</mujoco>')
    return "\n".join(lines) + "\n"


def mujoco_model(robot: Robot, inertials=None, **kwargs):
    """Compile :func:`to_mujoco` (same arguments) into a ``mujoco.MjModel``.

    Raises
    ------
    MissingDependency
        ``mujoco`` is not installed (one line naming the pip command).
    ModelError
        MuJoCo's compiler rejected the model.
    """
    from armtrack._optional import require
    from armtrack.errors import ModelError
    mujoco = require("mujoco", "the MuJoCo peer")
    xml = to_mujoco(robot, inertials, **kwargs)
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except ValueError as e:
        raise ModelError(f"MuJoCo rejected the model of {robot.name}: {e}", path="mujoco") from None


def mujoco_state(model, q, qd=None) -> np.ndarray:
    """Full-physics MuJoCo states (the ``initial_state`` of ``mujoco.rollout``) at time 0.

    Parameters
    ----------
    model : mujoco.MjModel
        From :func:`mujoco_model` (``qpos`` = ``q``, ``qvel`` = ``qd``).
    q, qd : (B, n) or (n,) array_like
        Joint positions and velocities (rad, rad/s or m, m/s); ``qd`` default zero.

    Returns
    -------
    (B, nstate) ndarray
        ``mj_getState(..., mjSTATE_FULLPHYSICS)`` of each episode; the
        joint part is read back by :func:`mujoco_joint_state`.
    """
    from armtrack._optional import require
    mujoco = require("mujoco", "the MuJoCo peer")
    q = np.atleast_2d(np.asarray(q, float))
    qd = np.zeros_like(q) if qd is None else np.broadcast_to(np.asarray(qd, float), q.shape)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    out = np.empty((q.shape[0], mujoco.mj_stateSize(model, spec)))
    data = mujoco.MjData(model)
    for b in range(q.shape[0]):
        data.qpos[:] = q[b]
        data.qvel[:] = qd[b]
        mujoco.mj_getState(model, data, out[b], spec)
    return out


def mujoco_joint_state(model, state) -> tuple[np.ndarray, np.ndarray]:
    """``(q, qd)``, each (..., n), of full-physics states (..., nstate) such as ``rollout``'s output."""
    from armtrack._optional import require
    mujoco = require("mujoco", "the MuJoCo peer")
    S = mujoco.mjtState
    i0 = mujoco.mj_stateSize(model, S.mjSTATE_TIME)              # the state is laid out in bit order
    i1 = mujoco.mj_stateSize(model, S.mjSTATE_TIME | S.mjSTATE_QPOS)
    state = np.asarray(state)
    return state[..., i0:i0 + model.nq], state[..., i1:i1 + model.nv]
