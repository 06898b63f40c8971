"""A checked scenario turned into the simulator's inputs.

:func:`build` makes the robot, controller family and params, reference,
start state, plant, disturbances and the controller's model of a
:class:`~armtrack.experiments.spec.ScenarioSpec` (a :class:`Scenario`); the
robot is the one loaded while the scenario was checked, so a run loads its
model once.  :func:`simulate_kwargs` is the one place a scenario becomes the
arguments of :func:`armtrack.sim.simulate`, for ``armtrack run``
(:func:`simulate_scenario`) and for the batched sweeps alike
(:func:`armtrack.experiments.metrics.run_metrics_batch`, which gives each
episode its own overrides through :func:`episode_overrides`).
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from armtrack.control.base import get_controller
from armtrack.errors import InputError, UnreachableError
from armtrack.experiments.params import is_gain, params_kwargs
from armtrack.experiments.schema import as_spec, resolve_model
from armtrack.experiments.schema_checks import thaw
from armtrack.experiments.spec import ScenarioSpec
from armtrack.sim.disturbances import DISTURBANCES, PayloadStep
from armtrack.sim.plants import PLANTS
from armtrack.streams import episode_seeds, episode_streams

__all__ = ["Scenario", "build", "simulate_kwargs", "simulate_scenario", "batchable", "episode_overrides"]


@dataclasses.dataclass
class Scenario:
    """A checked scenario turned into simulator inputs (B episodes, n joints)."""

    spec: ScenarioSpec
    robot: object
    family: type
    params: object
    reference: object
    task_ref: object
    q0: np.ndarray
    qd0: np.ndarray
    plant: object
    disturbances: list
    controller_inertials: object
    B: int
    vision: dict | None = None


def build(spec, B: int | None = None) -> Scenario:
    """Turn a checked scenario (a ScenarioSpec, or a scenario dict) into the simulator's inputs.

    Parameters
    ----------
    spec : ScenarioSpec or dict
    B : int, optional
        Episodes (default ``spec.episodes``).
    """
    from armtrack import trajectory as TR
    from armtrack.reference import JointReference, ik_path, ik_reference, task_reference_of

    spec = as_spec(spec)
    robot = spec.robot_model if spec.robot_model is not None else resolve_model(spec.robot.model, None)
    B = spec.episodes if B is None else B
    fam = get_controller(spec.controller.type)
    params = fam.Params(**params_kwargs(fam.Params, thaw(spec.controller.params)))
    r = spec.reference
    ini = spec.initial
    qd0 = np.asarray(ini.qd0 if ini.qd0 is not None else np.zeros(robot.n), float)
    if r is None:
        reference, task_ref, q0, vision = _build_tracking(spec, robot, B)
        return _finish_build(spec, robot, fam, params, reference, task_ref, q0, qd0, B, vision)
    traj = TR.make_reference(r.type, **thaw(r.params))
    if r.space == "joint":
        def f(ts, _traj=traj):
            k = _traj.sample(ts)
            return (np.asarray(k.p)[:, None], np.asarray(k.v)[:, None], np.asarray(k.a)[:, None])
        reference = JointReference(f)
        task_ref = None
        q_ref0 = np.asarray(traj.sample(np.array([0.0])).p)[0]
    else:
        if np.asarray(traj.sample(np.array([0.0])).p).shape[-1] == 2:
            traj = Planar3(traj)
        p0 = np.asarray(traj.sample(np.array([0.0])).p)[0]
        mid = 0.5 * (np.clip(robot.qlim[0], -np.pi, np.pi) + np.clip(robot.qlim[1], -np.pi, np.pi))
        guess = np.asarray(ini.ik_guess if ini.ik_guess is not None else ini.q0 if ini.q0 is not None else mid,
                           float)
        q_ref0 = ik_path(robot, p0[None], guess)[0]
        # The IK is solved once, on the simulation's own tick grid: the reference is a pure function
        # of time, so the one logged after the run is the one the controller saw.
        grid = np.arange(int(round(spec.duration / spec.dt)) + 1) * spec.dt
        try:
            reference = ik_reference(robot, task_reference_of(traj, rows=(0, 1, 2)), grid, q_ref0)
        except UnreachableError as e:
            raise InputError(f"{e} (robot {robot.name})", path="reference") from None
        task_ref = traj
    if ini.q0 is not None:
        q0 = np.asarray(ini.q0, float)
    elif ini.x0 is not None:
        q0 = ik_path(robot, np.asarray(ini.x0, float)[None], q_ref0)[0]
    else:
        q0 = q_ref0
    return _finish_build(spec, robot, fam, params, reference, task_ref, q0, qd0, B, None)


def _finish_build(spec: ScenarioSpec, robot, fam, params, reference, task_ref, q0, qd0, B, vision):
    from armtrack.robot import dynamics as _dyn

    pl = spec.plant
    # The plant's own fields (those that apply to its type are set, the others are None).
    kw = {f.name: getattr(pl, f.name) for f in dataclasses.fields(pl)
          if f.name not in ("type", "integrator") and getattr(pl, f.name) is not None}
    plant = PLANTS[pl.type](robot, **kw)
    dists = []
    if spec.robot.payload > 0:
        dists.append(PayloadStep(0.0, spec.robot.payload))
    for e in spec.disturbances:
        dists.append(DISTURBANCES[e.type].build(thaw(e.values)))
    ci = None
    scale = spec.controller.model_scale
    if scale != 1.0:
        ci = _dyn.inertials_of(robot).scaled(scale)
    return Scenario(spec, robot, fam, params, reference, task_ref, q0, qd0, plant, dists, ci, B, vision)


class Planar3:
    """A 2-D path generator (x, y in the base plane) lifted to 3-D, z = 0: ``sample(ts) -> Kinematics``."""

    def __init__(self, traj):
        self.traj = traj

    def sample(self, ts):
        from armtrack.trajectory import Kinematics
        k = self.traj.sample(ts)
        pad = [(0, 0)] * (np.ndim(k.p) - 1) + [(0, 1)]
        return Kinematics(np.pad(k.p, pad), np.pad(k.v, pad), np.pad(k.a, pad))


class TargetTruth:
    """True target positions of each episode (T, B, 3), sampled once on a fine grid (m)."""

    def __init__(self, spec: ScenarioSpec, B):
        from armtrack import trajectory as TR
        self.obj = TR.make_target(spec.target.type, **thaw(spec.target.params))
        self.offset = np.asarray(spec.target.offset, float)
        self.dt = spec.dt
        n = int(round(spec.duration / self.dt)) + 1
        self.t = np.arange(n) * self.dt
        if hasattr(self.obj, "sample"):
            p = np.asarray(self.obj.sample(self.t).p, float)
            self.p = np.repeat(p[:, None], B, axis=1)
        else:
            rngs = episode_streams(spec.seed, B, ["target"])["target"]
            self.p = np.stack([np.asarray(self.obj.simulate(self.t, g).p, float) for g in rngs], axis=1)

    def at(self, ts):
        k = np.clip(np.round(np.asarray(ts, float) / self.dt).astype(int), 0, len(self.t) - 1)
        return self.p[k]


def _build_tracking(spec: ScenarioSpec, robot, B):
    """The vision side of a tracking scenario: the joint reference from the camera and estimator."""
    from armtrack.experiments.schema_tracking import tracker_spec
    from armtrack.experiments.tracking import TrackingSetup, initial_configuration, run_vision_episodes
    from armtrack.sensing import Imperfections, stereo_rig

    cam, es, ini = spec.camera, spec.estimator, spec.initial
    truth = TargetTruth(spec, B)
    offset = truth.offset
    if ini.q0 is not None:
        q0 = np.asarray(ini.q0, float)
    else:
        x0 = np.asarray(ini.x0 if ini.x0 is not None else truth.p[0, 0] + offset + np.array([0.0, 0.0, 0.15]),
                        float)
        q0 = initial_configuration(robot, x0, q_seed=None if ini.ik_guess is None else list(ini.ik_guess))
    rig = stereo_rig(baseline=cam.baseline, frame_rate=cam.fps)
    imp = Imperfections(sigma_px=cam.sigma_px, quantize=cam.quantize, latency_frames=cam.latency_frames,
                        p_drop=cam.p_drop, p_outlier=cam.p_outlier, noise=cam.noise, nu=cam.nu,
                        p_mismatch=cam.p_mismatch, mismatch_px=tuple(cam.mismatch_px),
                        occlusion_rate=cam.occlusion_rate, occlusion_s=cam.occlusion_s)
    setup = TrackingSetup(robot, rig, imp, spec.duration, q0, offset=offset)
    tspec = tracker_spec(es)
    p_capture = truth.at(setup.frame_times)
    track = run_vision_episodes(setup, tspec, p_capture, [int(e.entropy) for e in episode_seeds(spec.seed, B)])
    return track.reference(), None, q0, {"track": track, "truth": truth, "setup": setup}


def simulate_kwargs(sc: Scenario, **overrides) -> dict:
    """The keyword arguments of :func:`armtrack.sim.simulate` for a built scenario.

    ``overrides`` replace entries (a batched sweep passes its per-episode
    ``params``, ``disturbances`` and ``seed``, and ``progress``; ``armtrack
    run`` a ``run_dir``).
    """
    spec = sc.spec
    kw = dict(robot=sc.robot, controller=sc.family, params=sc.params, reference=sc.reference,
              duration=spec.duration, q0=sc.q0, qd0=sc.qd0, B=sc.B, plant=sc.plant, dt=spec.dt,
              integrator=spec.plant.integrator, disturbances=sc.disturbances,
              controller_inertials=sc.controller_inertials, seed=spec.seed, log_every=spec.output.log_every)
    if spec.controller.rate is not None:
        kw["control_rate"] = spec.controller.rate
    kw.update(overrides)
    return kw


def _simulate(**kw):
    from armtrack.sim import simulate
    return simulate(kw.pop("robot"), kw.pop("controller"), kw.pop("params"), kw.pop("reference"),
                    kw.pop("duration"), **kw)


def simulate_scenario(spec, run_dir=None, B: int | None = None):
    """Build and simulate a checked scenario (a ScenarioSpec or a scenario dict); returns (Scenario, RunLog)."""
    sc = build(spec, B)
    return sc, _simulate(**simulate_kwargs(sc, run_dir=run_dir))


# --------------------------------------------------------------- per-episode overrides (sweeps)
#: A disturbance field addressed by a sweep: ``disturbances[i].<field>``.
_DIST_FIELD = re.compile(r"disturbances\[(\d+)\]\.([A-Za-z_][A-Za-z0-9_]*)$")


def _episode_field(types: list, path: str):
    """(index, DisturbanceField) when ``path`` is a per-episode field of disturbance i (of type
    ``types[i]``), else None."""
    m = _DIST_FIELD.match(path)
    if not m or int(m.group(1)) >= len(types) or not isinstance(types[int(m.group(1))], str):
        return None
    kind = DISTURBANCES.get(types[int(m.group(1))])
    f = kind.field(m.group(2)) if kind is not None else None
    return (int(m.group(1)), f) if f is not None and f.episode_shape is not None else None


def batchable(spec, path: str, value) -> bool:
    """Whether the override ``path = value`` can differ between the episodes of one batched simulation.

    Gains of the scenario's controller (see :func:`armtrack.experiments.params.is_gain`) and the
    per-episode fields of its disturbances (payload masses, torque-noise levels, wrenches: the
    ``episode_shape`` of :data:`armtrack.sim.DISTURBANCES`), given as numbers or arrays of numbers.
    ``spec`` is the scenario (ScenarioSpec or dict) the override applies to.
    """
    if isinstance(value, bool):
        return False
    if not (isinstance(value, (int, float)) or (isinstance(value, list) and value and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in value))):
        return False
    if isinstance(spec, ScenarioSpec):
        ctype, types = spec.controller.type, [d.type for d in spec.disturbances]
    else:
        ctype = spec["controller"]["type"]
        types = [d.get("type") if isinstance(d, dict) else None for d in spec.get("disturbances", [])]
    if path.startswith("controller.params."):
        try:
            P = get_controller(ctype).Params
        except InputError:
            return False
        return is_gain(P, path.split(".", 2)[2])
    return _episode_field(types, path) is not None


def episode_overrides(sc: Scenario, overrides: list) -> tuple:
    """Params and disturbance events of a batched simulation whose episode b takes ``overrides[b]``.

    Every path of ``overrides`` (a list of B dicts, path -> value) is :func:`batchable`.  A gain
    becomes a (B, k) array; a disturbance field its (B, ...) stack of ``episode_shape``.

    Returns
    -------
    params, events
    """
    spec = sc.spec
    paths = sorted({p for o in overrides for p in o})
    kw, dist = {}, {}
    first = len(sc.disturbances) - len(spec.disturbances)   # a robot.payload comes first
    for p in paths:
        df = _episode_field([d.type for d in spec.disturbances], p)
        if df is not None:
            i, f = df
            shape = tuple(sc.robot.n if s == "n" else s for s in f.episode_shape)
            dist.setdefault(first + i, {})[f.name] = np.stack(
                [np.broadcast_to(np.asarray(o[p], float), shape) for o in overrides])
            continue
        field = p.split(".", 2)[2]
        vals = [np.atleast_1d(np.asarray(o[p], float)) for o in overrides]
        kw[field] = np.stack([np.broadcast_to(v, (max(len(x) for x in vals),)) for v in vals])
    params = dataclasses.replace(sc.params, **kw) if kw else sc.params
    events = [dataclasses.replace(ev, **dist[i]) if i in dist else ev for i, ev in enumerate(sc.disturbances)]
    return params, events
