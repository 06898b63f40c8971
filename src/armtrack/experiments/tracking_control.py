"""The control side of the tracking pipeline: per-tick controllers and the batched simulation.

:class:`PositionServo` is the robot controller's joint position servo,
:class:`PassThrough` turns a tracker's joint reference into the position
command, and :class:`GroupedController` runs several controller families as
groups of the episodes of one batched :func:`armtrack.sim.simulate` call
(:func:`simulate_groups`).  Shapes: episodes B (b in a group), joints n.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field, replace

import numpy as np

from armtrack.control.base import Controller, Measurement, Reference, get_controller
from armtrack.errors import InputError
from armtrack.experiments.tracking_spec import TrackingSetup, VisionTrack, subset_track

__all__ = ["PositionServoParams", "PositionServo", "PassThroughParams", "PassThrough", "Group", "GroupedParams",
           "GroupedController", "JointServo", "simulate_groups"]


@dataclass(frozen=True, eq=False)
class PositionServoParams:
    """Model-based joint position servo of the robot controller (PID outer loop on computed torque).

    ``tau = M̂(q) (q̈_c + K_p e + K_d ė + K_i ∫e) + Ĉ q̇ + ĝ`` with ``e = q_c − q``
    and ``ė = q̇_c − q̇``; ``K_p = 3 ω²``, ``K_d = 3 ω``, ``K_i = ω³`` (a triple
    pole at ``−ω`` with the exact model).  The integral (clamped to
    ``±i_limit``, rad s) removes the steady error of an unmodelled payload, as
    the integral action of an industrial drive does.  ``q̈_c`` is the
    reference's acceleration (acceleration feedforward; ``acc_ff = False``
    drops it, as does a reference without one).
    """

    omega: float = 20.0
    integral: bool = True
    i_limit: float = 0.02
    acc_ff: bool = True


class PositionServo:
    """Torque for a position command through :class:`PositionServoParams` (pure helper)."""

    @staticmethod
    def torque(params: PositionServoParams, robot, inertials, meas: Measurement, q_c, qd_c, integ, dt, qdd_c=None):
        """Returns ``(tau (b, n), new_integ (b, n))``."""
        from armtrack.robot import dynamics as _dyn
        w = params.omega
        e = q_c - meas.q
        integ = np.clip(integ + e * dt, -params.i_limit, params.i_limit) if params.integral else integ
        v = 3 * w * w * e + 3 * w * (qd_c - meas.qd) + (w ** 3 * integ if params.integral else 0.0)
        if params.acc_ff and qdd_c is not None:
            v = v + qdd_c
        tau = _dyn.rnea(robot, meas.q, meas.qd, v, inertials=inertials, friction=False)
        return tau, integ


class JointServo(Controller):
    """The robot's joint servo as a controller family: torque for the joint reference (:class:`PositionServo`).

    ``PassThrough`` followed by the servo, as one torque family, so that the
    trackers' episodes run in the simulator's compiled loop (its law is
    :func:`armtrack.control._basic_numba.servo_law`).  Model: the
    controller's inertials (a payload is not told to it).
    """

    command_type = "torque"
    Params = PositionServoParams
    name = "joint_servo"
    FUSED_LAW = None                                # set below (the compiled law lives in control/)
    FUSED_FIELDS = frozenset({"omega", "integral", "i_limit", "acc_ff"})
    FUSED_REFERENCE = ("q_d", "qd_d", "qdd_d")

    @staticmethod
    def init(params, robot, B, rng, inertials=None):
        from armtrack.robot import dynamics as _dyn
        return {"integ": np.zeros((B, robot.n)), "t": None, "robot": robot,
                "inertials": inertials if inertials is not None else _dyn.inertials_of(robot)}

    @staticmethod
    def step(params, state, t, meas, ref):
        dt = 0.0 if state["t"] is None else max(float(t) - float(state["t"]), 0.0)
        q_d, = ref.require("q_d")
        qd_d = ref.qd_d if ref.qd_d is not None else np.zeros_like(q_d)
        tau, integ = PositionServo.torque(params, state["robot"], state["inertials"], meas, q_d, qd_d,
                                          state["integ"], dt, ref.qdd_d)
        return tau, {**state, "integ": integ, "t": float(t)}

    @staticmethod
    def fused_setup(params, robot, B, q0, qd0, inertials=None):
        from armtrack._fused import FusedSetup
        G = np.tile([float(params.omega), float(bool(params.integral)), float(params.i_limit),
                     float(bool(params.acc_ff))], (B, 1))
        return FusedSetup(G, np.zeros((B, robot.n)), True)


def _servo_law():
    from armtrack.control._basic_numba import servo_law
    return servo_law


JointServo.FUSED_LAW = _servo_law()


@dataclass(frozen=True, eq=False)
class PassThroughParams:
    """No parameters: the joint reference is the position command."""


class PassThrough(Controller):
    """Position command = the joint reference (the tracker talks to the robot's servo directly)."""

    command_type = "position"
    Params = PassThroughParams
    name = "servo"

    @staticmethod
    def init(params, robot, B, rng, inertials=None):
        return None

    @staticmethod
    def step(params, state, t, meas, ref):
        (q_d,) = ref.require("q_d")
        return np.array(q_d, dtype=float, copy=True), state


@dataclass(frozen=True, eq=False)
class Group:
    """One controller applied to a subset of the episodes.

    Attributes
    ----------
    name : str
    family : Controller subclass or registered name
    params : the family's Params (gains sized for ``len(rows)`` episodes)
    rows : (b,) int array of episode indices
    servo : PositionServoParams (used when the family commands positions)
    """

    name: str
    family: object
    params: object
    rows: np.ndarray
    servo: PositionServoParams = field(default_factory=PositionServoParams)


@dataclass(frozen=True, eq=False)
class GroupedParams:
    groups: tuple


class GroupedController(Controller):
    """Several controller families in one batched simulation (torque command).

    Group g's family sees only its rows of the measurement and reference.
    Position-commanded families (:class:`PassThrough` for the trackers,
    joint-angle compensation, ILC) are followed by the same
    :class:`PositionServo` (with the reference velocity and acceleration as
    ``q̇_c``, ``q̈_c``); torque
    families act directly.
    Wall time per group is accumulated in the state (``state["time_s"]``).
    """

    command_type = "torque"
    Params = GroupedParams
    name = "grouped"

    @staticmethod
    def init(params: GroupedParams, robot, B, rng, inertials=None):
        from armtrack.robot import dynamics as _dyn
        inertials = inertials if inertials is not None else _dyn.inertials_of(robot)
        seen = np.zeros(B, int)
        states, fams = [], []
        for g in params.groups:
            fam = get_controller(g.family) if isinstance(g.family, str) else g.family
            rows = np.asarray(g.rows, int)
            seen[rows] += 1
            fams.append(fam)
            states.append(fam.init(g.params if g.params is not None else fam.Params(), robot, rows.size, rng,
                                   inertials=inertials))
        if np.any(seen != 1):
            raise InputError("every episode must belong to exactly one group", path="groups")
        return {"fams": fams, "states": states, "robot": robot, "inertials": inertials, "B": B,
                "servo": [np.zeros((len(g.rows), robot.n)) for g in params.groups], "t": None,
                "time_s": np.zeros(len(params.groups)), "ticks": 0}

    @staticmethod
    def step(params: GroupedParams, state, t, meas: Measurement, ref: Reference):
        B, n = meas.q.shape
        tau = np.zeros((B, n))
        new_states, new_servo = [], []
        times = state["time_s"].copy()
        dt = 0.0 if state["t"] is None else max(float(t) - float(state["t"]), 0.0)
        for i, (g, fam, st) in enumerate(zip(params.groups, state["fams"], state["states"])):
            t0 = time.perf_counter()
            rows = np.asarray(g.rows, int)
            m = Measurement(q=meas.q[rows], qd=meas.qd[rows])
            r = ref.take(rows)
            cmd, st = fam.step(g.params if g.params is not None else fam.Params(), st, t, m, r)
            if fam.command_type == "position":
                qd_c = r.qd_d if r.qd_d is not None else np.zeros_like(cmd)
                cmd, integ = PositionServo.torque(g.servo, state["robot"], state["inertials"], m, cmd, qd_c,
                                                  state["servo"][i], dt, r.qdd_d)
            elif fam.command_type == "torque":
                integ = state["servo"][i]
            else:
                raise InputError(f"group {g.name!r}: velocity-commanded families are not supported here",
                                 path="groups")
            tau[rows] = cmd
            new_states.append(st)
            new_servo.append(integ)
            times[i] += time.perf_counter() - t0
        return tau, {**state, "states": new_states, "servo": new_servo, "t": float(t), "time_s": times,
                     "ticks": state["ticks"] + 1}


def simulate_groups(setup: TrackingSetup, track: VisionTrack, groups, *, dt=2e-3, log_every=5, plant=None,
                    seed=0):
    """Simulate all episodes of ``track`` with per-group controllers.

    Groups whose family is :class:`PassThrough` are the servo alone: they
    run as :class:`JointServo` in the simulator's compiled loop, one call per
    distinct servo setting.  The other groups (baselines whose laws are
    composed with the servo, learning controllers) run together in one
    batched NumPy call through :class:`GroupedController`.  The episodes are
    independent, so the split changes nothing but the speed.

    An episode that diverges (:class:`~armtrack.errors.DivergenceError`) is
    removed and its call re-run without it; its logged ``q`` and
    ``tool_pos`` are NaN and its index is listed in ``log.meta["diverged"]``.

    Returns
    -------
    log : RunLog (all B episodes, in the order of ``track``)
    ctrl_time_s : (G,) wall time of each group's controller (for a compiled
        group: its share of the compiled call, plant included)
    ticks : int, controller ticks of a run
    """
    from armtrack.sim import RigidBodyPlant, simulate
    robot = setup.robot
    plant = RigidBodyPlant(robot) if plant is None else plant
    times = np.zeros(len(groups))
    buckets, rest = {}, []
    for i, g in enumerate(groups):
        fam = get_controller(g.family) if isinstance(g.family, str) else g.family
        if fam is PassThrough:
            buckets.setdefault(dataclasses.astuple(g.servo), []).append(i)
        else:
            rest.append(i)
    parts = []                                   # (episode rows of track, log, diverged rows of track)
    for idx in buckets.values():
        rows = np.concatenate([np.asarray(groups[i].rows, int) for i in idx])
        servo = groups[idx[0]].servo
        t0 = time.perf_counter()

        def call(sub, alive, servo=servo):
            return simulate(robot, JointServo, servo, sub.reference(), setup.duration, q0=sub.q0, B=sub.B,
                            plant=plant, dt=dt, log_every=log_every, seed=seed, fast="auto")
        log, div = _alive_run(subset_track(track, rows), call)
        wall = time.perf_counter() - t0
        for i in idx:
            times[i] = wall * len(groups[i].rows) / rows.size
        parts.append((rows, log, rows[div]))
    if rest:
        rows = np.concatenate([np.asarray(groups[i].rows, int) for i in rest])
        pos = {int(e): j for j, e in enumerate(rows)}
        timing = {}

        class _Timed(GroupedController):
            @staticmethod
            def step(params, state, t, meas, ref):
                cmd, st = GroupedController.step(params, state, t, meas, ref)
                timing["state"] = st
                return cmd, st

        def call(sub, alive):
            where = {int(e): j for j, e in enumerate(alive)}
            gs = []
            for i in rest:
                g = groups[i]
                old = np.array([pos[int(r)] for r in np.asarray(g.rows)], int)
                keep = np.array([where[int(o)] for o in old if int(o) in where], int)
                if keep.size:
                    gs.append(replace(g, rows=keep, params=_take_params(g.params, old, keep, alive)))
            return simulate(robot, _Timed, GroupedParams(tuple(gs)), sub.reference(), setup.duration, q0=sub.q0,
                            B=sub.B, plant=plant, dt=dt, log_every=log_every, seed=seed, fast=False)
        log, div = _alive_run(subset_track(track, rows), call)
        st = timing.get("state")
        if st:
            alive_groups = [i for i in rest if any(int(r) in pos for r in np.asarray(groups[i].rows))]
            for i, tsec in zip(alive_groups, st["time_s"]):
                times[i] = tsec
        parts.append((rows, log, rows[div]))
    log = _merge_logs(parts, track.B)
    ticks = int(round(setup.duration / dt)) + 1
    return log, times, ticks


def _alive_run(track, call):
    """``call(sub_track, alive)`` on the episodes still alive, dropping each that diverges: (log, diverged)."""
    from armtrack.errors import DivergenceError
    alive = np.arange(track.B)
    diverged = []
    while True:
        try:
            log = call(subset_track(track, alive), alive)
            break
        except DivergenceError as e:
            bad = int(e.state["episode"]) if getattr(e, "state", None) else 0
            diverged.append(int(alive[bad]))
            alive = np.delete(alive, bad)
            if alive.size == 0:
                raise
    if diverged:
        T = log.T
        for nm in ("q", "qd", "qdd", "tau", "tool_pos", "tool_rpy"):
            a = getattr(log, nm)
            if a is None:
                continue
            full = np.full((T, track.B) + a.shape[2:], np.nan)
            full[:, alive] = a
            setattr(log, nm, full)
    return log, np.array(sorted(diverged), int)


def _merge_logs(parts, B):
    """One RunLog of B episodes from parts ``(rows, log, diverged rows)``, episodes back in track order."""
    from armtrack.sim.runlog import RunLog
    rows0, log0, _ = parts[0]
    out = {}
    for nm in ("q", "qd", "qdd", "tau", "tool_pos", "tool_rpy"):
        if any(getattr(lg, nm) is None for _, lg, _ in parts):
            out[nm] = None
            continue
        a0 = getattr(log0, nm)
        full = np.full((log0.T, B) + a0.shape[2:], np.nan)
        for rows, lg, _ in parts:
            full[:, rows] = getattr(lg, nm)
        out[nm] = full
    meta = dict(log0.meta)
    meta["diverged"] = sorted(int(r) for _, _, d in parts for r in d)
    return RunLog(t=log0.t, meta=meta, **out)


def _take_params(params, old_rows, new_rows, alive):
    """Params whose (b, n) gain arrays follow the group's surviving episodes."""
    if params is None or not dataclasses.is_dataclass(params):
        return params
    keep = np.isin(old_rows, alive)
    if keep.all():
        return params
    kw = {}
    for f in dataclasses.fields(params):
        v = getattr(params, f.name)
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == len(old_rows) and len(old_rows) > 1:
            kw[f.name] = v[keep]
        elif isinstance(v, np.ndarray) and v.ndim == 3 and v.shape[1] == len(old_rows):
            kw[f.name] = v[:, keep]                      # ILC tables (K, b, n)
    return replace(params, **kw) if kw else params
