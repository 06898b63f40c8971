"""The multi-rate closed loop: ``simulate(...) -> RunLog``.

One plant step of length ``dt`` (default 1 ms) is the time grid.  At plant
step k (t = k dt):

1. the true (q, qd) is pushed into the sensor history; divergence is checked;
2. every ``sensor_period`` steps the sensor samples the state from
   ``sensor_delay`` steps ago and holds it (zero-order hold);
3. every ``estimator_period`` steps an optional estimator turns the held
   measurement into an estimate (held too);
4. every ``control_period`` steps the controller computes a new command from
   the estimate (or the measurement) and the reference at t; it is held;
5. the actuator applies the command issued ``actuator_delay`` steps ago
   (torques are saturated by the plant);
6. the plant integrates one step with the command and the disturbances of
   step k held (RK4 by default).

Rates are given in Hz and must divide the plant rate exactly.  All arrays
carry the episode axis B first; B = 1 is the same code path.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from typing import Protocol

import numpy as np

from armtrack.control.base import Measurement, get_controller
from armtrack.errors import DivergenceError, InputError
from armtrack.robot import kinematics as kin
from armtrack.robot import dynamics as _dyn
from armtrack.sim.disturbances import Schedule
from armtrack.sim.integrators import get_integrator
from armtrack.sim.plants import PlantEnv, RigidBodyPlant
from armtrack.reference import Reference, sample_reference
from armtrack.streams import episode_seeds, stream
from armtrack.sim.runlog import RunLog

__all__ = ["simulate", "EstimatorHook", "mechanical_energy", "episode_seeds", "FAST_AUTO_MAX_B"]

#: Largest batch for which ``fast="auto"`` picks the fused Numba loop (None: any).
#: Large batches run the struct-of-arrays kernel (:mod:`armtrack.sim._numba_soa`),
#: which beats the batched NumPy path at every B measured (benchmarks/sim.py).
FAST_AUTO_MAX_B: int | None = None


class EstimatorHook(Protocol):
    """What the simulator needs from an estimator (adapt estimation/ filters to this).

    ``init(robot, B, rng) -> state`` and
    ``step(state, t, meas: Measurement) -> (estimate: Measurement, extras: dict, new_state)``;
    ``extras`` arrays (B, ...) are logged as ``extra["est.<name>"]``.
    """

    def init(self, robot, B: int, rng: np.random.Generator): ...

    def step(self, state, t: float, meas: Measurement): ...


def _period(rate, dt, name):
    if rate is None:
        return 1
    rate = float(rate)
    if not np.isfinite(rate) or rate <= 0:
        raise InputError(f"expected a positive rate in Hz, got {rate}", path=name)
    k = round(1.0 / (rate * dt))
    if k < 1 or abs(k * rate * dt - 1.0) > 1e-9:
        raise InputError(f"{rate:g} Hz does not divide the plant rate {1 / dt:g} Hz "
                         "(rates must be plant rate / integer)", path=name)
    return int(k)


def _batch_rng(seqs):
    if len(seqs) == 1:
        return np.random.default_rng(seqs[0])
    return np.random.default_rng([int(s.generate_state(1)[0]) for s in seqs])


def _as_batch(a, B, n, name):
    a = np.asarray(a, float)
    try:
        return np.broadcast_to(a, (B, n)).copy()
    except ValueError:
        raise InputError(f"expected shape ({n},) or ({B}, {n}), got {a.shape}", path=name) from None


def _params_meta(params):
    if dataclasses.is_dataclass(params):
        out = {}
        for f in dataclasses.fields(params):
            v = getattr(params, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else (
                v if isinstance(v, (int, float, str, bool, list, tuple, type(None))) else repr(v))
        return out
    return repr(params)


def mechanical_energy(robot, q, qd, inertials=None) -> np.ndarray:
    """Kinetic + potential energy (J), shape (...,), for q, qd (..., n).

    Kinetic ``0.5 qd^T M(q) qd`` (motor inertia included via the mass
    matrix); potential ``-sum_i m_i g . p_com_i`` from the link COM positions
    (kinematics), or the closed form's own potential.
    """
    q = np.asarray(q, float)
    qd = np.asarray(qd, float)
    M = _dyn.mass_matrix(robot, q, inertials=inertials)
    ke = 0.5 * np.einsum("...i,...ij,...j->...", qd, M, qd)
    if robot.closed_form is not None:
        if robot.closed_form.kind != "liu2link":
            raise InputError(f"no potential for closed form {robot.closed_form.kind!r}")
        P = np.asarray(robot.closed_form.params["P"])
        g0 = robot.closed_form.params["g"]
        pl = 0.0 if inertials is None else np.asarray(
            getattr(inertials, "payload_mass", getattr(inertials, "payload", 0.0)))
        l1, l2 = robot.closed_form.params["l1"], robot.closed_form.params["l2"]
        p4, p5 = P[3] + pl * l1, P[4] + pl * l2
        scale = 1.0 if inertials is None else np.asarray(
            getattr(inertials, "closed_form_scale", getattr(inertials, "factor", 1.0)))
        return ke + scale * g0 * (p4 * np.sin(q[..., 0]) + p5 * np.sin(q[..., 0] + q[..., 1]))
    frames = kin.fkine_all(robot, q)                         # (..., n+1, 4, 4)
    masses = np.array([ln.mass for ln in robot.links])
    coms = np.array([ln.com for ln in robot.links])
    if inertials is not None and hasattr(inertials, "mass"):
        masses = np.asarray(inertials.mass, float)
        coms = np.asarray(inertials.com, float)
    R, p = frames[..., 1:, :3, :3], frames[..., 1:, :3, 3]
    pc = np.einsum("...ij,...j->...i", R, coms) + p          # (..., n, 3)
    pe = -np.einsum("...i,...ij,j->...", masses * np.ones(pc.shape[:-1]), pc, robot.gravity)
    return ke + pe


def simulate(robot, controller, params=None, reference=None, duration: float = 1.0, *,
             q0, qd0=None, B: int | None = None, plant=None, dt: float = 1e-3,
             integrator: str = "rk4", control_rate=None, sensor_rate=None,
             estimator: EstimatorHook | None = None, estimator_rate=None,
             sensor_delay: int = 0, actuator_delay: int = 0, disturbances=(),
             controller_robot=None, controller_inertials=None, seed=0, log_every: int = 1,
             qd_bound: float = 1e3, energy_bound: float | None = None, log_tool: bool = True,
             run_dir=None, fast: str | bool = "auto", progress=None, sensor_noise=None) -> RunLog:
    """Simulate B closed-loop episodes in one set of arrays.

    Parameters
    ----------
    robot : Robot
        The true robot (used by the default plant and for tool poses).
    controller : str or Controller subclass
        A registered name (``"computed_torque"``) or a family class.
    params : the family's Params, optional (default ``Params()``)
    reference : callable ``t -> Reference``
        Fields (B, n) or broadcastable ((1, n)); see :mod:`armtrack.reference`.
    duration : float
        Simulated time (s); ``N = round(duration / dt)`` plant steps.
    q0, qd0 : (n,) or (B, n)
        Initial joint positions / velocities (qd0 default zero).
    B : int, optional
        Number of episodes (default from q0, else 1).
    plant : RigidBodyPlant or KinematicPlant, optional
        Default ``RigidBodyPlant(robot)`` (friction, torque saturation).
    dt : float
        Plant step (s).
    integrator : {"rk4", "semi_implicit_euler", "euler"}
    control_rate, sensor_rate, estimator_rate : float, optional
        Hz; each must be ``1 / (k dt)``.  Default: every plant step.
    estimator : EstimatorHook, optional
    sensor_delay, actuator_delay : int
        Latency in plant steps.
    disturbances : sequence
        :mod:`armtrack.sim.disturbances` events.
    controller_robot, controller_inertials : optional
        The controller's model (model mismatch); default the true robot and
        its own inertials (payload changes are *not* told to the controller).
    seed : int or sequence of B ints
        The one seed rule (:mod:`armtrack.streams`): episode b's seed is
        ``seed + b`` (or entry b), and its torque noise, controller, sensor
        and estimator streams derive from that seed only, so episode b of a
        batch is the single run with seed ``seed + b``.  (The controller and
        estimator hooks receive one Generator for the batch: with B = 1 it
        is the episode's own stream; no shipped controller draws from it.)
    log_every : int
        Log every k-th plant step (decimation); samples at k = 0, k, 2k, ... <= N.
    qd_bound : float
        ``|qd|`` beyond this (rad/s or m/s) counts as divergence.
    energy_bound : float, optional
        Mechanical energy beyond this (J) counts as divergence (rigid plants).
    sensor_noise : (sigma_q, sigma_qd), optional
        Standard deviations (rad or m, rad/s or m/s; scalars or (n,)) of
        white Gaussian noise added to the measured joint positions and
        velocities at every sensor tick (the controller sees it; divergence
        checks and the log use the true state).  Drawn from each episode's
        sensor stream, so episodes with equal seeds get equal noise (common
        random numbers, e.g. for finite differences across gains).
    log_tool : bool
        Compute tool position / RPY (after the run, vectorised).
    run_dir : path, optional
        Save the log there when (and only when) the run succeeds.
    fast : "auto", True or False
        Use the fused Numba loop when the configuration allows it
        (rigid-body plant of a physical chain or of the ``liu2link`` closed
        form, or kinematic plant; RK4; no delays or estimator; no
        disturbances other than payload steps; and a controller family
        whose compiled law implements every field of its Params:
        ``FUSED_LAW`` / ``FUSED_FIELDS``, see :mod:`armtrack._fused` --
        every shipped family; a closed-form controller model only for the
        families that declare it in ``FUSED_CLOSED_FORMS``, the task-space
        ones task_space_ct and rbf_task_space); "auto" uses it
        when possible (and ``B <= FAST_AUTO_MAX_B`` if that is set); True
        requires it (InputError naming what is missing, e.g. the family and
        its unimplemented Params fields), False forbids it.  Large B runs
        PD and computed torque in SIMD lanes (:mod:`armtrack.sim._numba_soa`).
    progress : callable(fraction), optional
        Called with the fraction of time steps done, about every 1 % (the
        fused loop reports only its end).

    Returns
    -------
    RunLog

    Raises
    ------
    DivergenceError
        NaN / inf / ``|qd| > qd_bound`` / energy > energy_bound; reports t, the
        episode and its state.  Nothing is written.
    InputError
        Bad rates, shapes, names.
    """
    family = get_controller(controller) if isinstance(controller, str) else controller
    if params is None:
        params = family.Params()
    if reference is None:
        raise InputError("a reference callable is required", path="reference")
    n = robot.n
    q0 = np.asarray(q0, float)
    if B is None:
        B = q0.shape[0] if q0.ndim == 2 else 1
    q0 = _as_batch(q0, B, n, "q0")
    qd0 = np.zeros((B, n)) if qd0 is None else _as_batch(qd0, B, n, "qd0")
    if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(qd0))):
        raise InputError("initial state must be finite", path="q0")
    if not np.isfinite(duration) or duration < 0:
        raise InputError(f"expected a duration >= 0, got {duration}", path="duration")
    if not (np.isfinite(dt) and dt > 0):
        raise InputError(f"expected dt > 0, got {dt}", path="dt")
    N = int(round(duration / dt))
    log_every = int(log_every)
    if log_every < 1:
        raise InputError("expected log_every >= 1", path="log_every")
    for nm, v in (("sensor_delay", sensor_delay), ("actuator_delay", actuator_delay)):
        if int(v) != v or v < 0:
            raise InputError("expected an integer >= 0 (plant steps)", path=nm)
    sensor_delay, actuator_delay = int(sensor_delay), int(actuator_delay)
    kc = _period(control_rate, dt, "control_rate")
    ks = _period(sensor_rate, dt, "sensor_rate")
    ke = _period(estimator_rate, dt, "estimator_rate")
    plant = RigidBodyPlant(robot) if plant is None else plant
    if plant.command_type != family.command_type:
        raise InputError(f"controller {family.__name__} commands {family.command_type} but the plant "
                         f"takes {plant.command_type}", path="controller")
    step_fn = get_integrator(integrator)
    seqs = episode_seeds(seed, B)
    # The one seed rule (armtrack.streams): each component of each episode has its own stream.
    noise_rngs = [np.random.default_rng(stream(s, "noise")) for s in seqs]
    ctrl_rng = _batch_rng([stream(s, "controller") for s in seqs])
    est_rng = _batch_rng([stream(s, "estimator") for s in seqs])
    sched = Schedule(disturbances, B, n, dt, plant.inertials, noise_rngs)
    noise = None if sensor_noise is None else SensorNoise(
        sensor_noise, [np.random.default_rng(stream(s, "sensor")) for s in seqs], n, ks)
    if sched.payloads and not isinstance(plant, RigidBodyPlant):
        raise InputError("payload changes need a rigid-body plant", path="disturbances")
    c_robot = robot if controller_robot is None else controller_robot
    if c_robot.n != n:
        raise InputError(f"controller model has {c_robot.n} joints, the robot {n}", path="controller_robot")

    meta = dict(robot=robot.name, n=n, B=B, dt=dt, duration=N * dt, steps=N, integrator=integrator,
                controller=getattr(family, "name", "") or family.__name__, params=_params_meta(params),
                command_type=family.command_type, plant=type(plant).__name__,
                periods=dict(control=kc, sensor=ks, estimator=ke if estimator is not None else None),
                sensor_delay=sensor_delay, actuator_delay=actuator_delay, log_every=log_every,
                seeds=[int(s.entropy) if isinstance(s.entropy, (int, np.integer)) else repr(s.entropy)
                       for s in seqs] if all(not s.spawn_key for s in seqs) else repr(seed),
                disturbances=[f"{type(d).__name__}({', '.join(f'{f.name}={getattr(d, f.name)!r}' for f in dataclasses.fields(d))})"
                              for d in disturbances],
                controller_model=c_robot.name, model_mismatch=controller_robot is not None
                or controller_inertials is not None)

    from armtrack.sim import _numba
    why = _numba.why_not(robot, family, params, plant, integrator, estimator, sched,
                         controller_robot, controller_inertials, kc, ks, sensor_delay,
                         actuator_delay, reference, energy_bound) if fast else "fast=False"
    use_fast = why is None
    # Measured (benchmarks/sim.py): the fused loop (per-episode kernel for small B,
    # struct-of-arrays SIMD kernel for large B) is faster than the NumPy path at any B.
    if fast == "auto" and FAST_AUTO_MAX_B is not None and B > FAST_AUTO_MAX_B:
        use_fast = False
    if fast is True and not use_fast:
        raise InputError(f"fast=True but this configuration has no fused Numba path: {why}", path="fast")
    if use_fast:
        log = _numba.run(robot, family, params, reference, plant, q0, qd0, B, N, dt, log_every,
                         qd_bound, meta, controller_robot=c_robot, controller_inertials=controller_inertials,
                         kc=kc, ks=ks, noise=noise, sched=sched)
    else:
        log = _run_numpy(robot, family, params, reference, plant, q0, qd0, B, N, dt, step_fn,
                         kc, ks, ke, estimator, sensor_delay, actuator_delay, sched, c_robot,
                         controller_inertials, ctrl_rng, est_rng, log_every, qd_bound, energy_bound,
                         meta, progress, noise)
    meta["fast"] = bool(use_fast)
    if progress is not None:
        progress(1.0)
    _finish(log, robot, reference, log_tool, meta)
    if run_dir is not None:
        log.save(run_dir)
    return log


class _RefTicks:
    """Reference values at controller ticks, evaluated in vectorised chunks."""

    CHUNK = 256

    def __init__(self, ref, dt, kc, B):
        self.ref, self.dt, self.kc, self.B = ref, dt, kc, B
        self.vec = hasattr(ref, "sample")
        self.j0, self.buf = None, None

    def at(self, j: int) -> Reference:
        t = j * self.kc * self.dt
        if not self.vec:
            return self.ref(t)
        if self.buf is None or not (self.j0 <= j < self.j0 + self.CHUNK):
            self.j0 = j
            ts = (j + np.arange(self.CHUNK)) * self.kc * self.dt
            self.buf = sample_reference(self.ref, ts)
        i = j - self.j0
        kw = {}
        for f in dataclasses.fields(self.buf):
            v = getattr(self.buf, f.name)
            if v is not None:
                kw[f.name] = v[i]
        return Reference(**kw)


#: Plant steps per block of sensor-noise draws (both paths draw in these blocks).
NOISE_BLOCK = 512


class SensorNoise:
    """White Gaussian measurement noise, drawn per episode in blocks of plant steps.

    ``block(k0, ns)`` returns (ns, B, 2n) additive noise ``[dq, dqd]`` for
    plant steps ``k0 .. k0 + ns - 1``, non-zero at sensor ticks
    (``k % ks == 0``) only.  Each episode's generator is consumed tick after
    tick, so the values do not depend on the block size (the fused and the
    NumPy loop use the same blocks anyway).
    """

    def __init__(self, sigma, rngs, n, ks):
        try:
            sq, sqd = sigma
        except (TypeError, ValueError):
            raise InputError("expected sensor_noise = (sigma_q, sigma_qd)", path="sensor_noise") from None
        sig = np.concatenate([np.broadcast_to(np.asarray(v, float), (n,)) for v in (sq, sqd)])
        if not np.all(np.isfinite(sig)) or np.any(sig < 0):
            raise InputError(f"expected standard deviations >= 0, got {sig}", path="sensor_noise")
        self.sig, self.rngs, self.n, self.ks = sig, rngs, n, ks

    def block(self, k0: int, ns: int) -> np.ndarray:
        ticks = np.flatnonzero((k0 + np.arange(ns)) % self.ks == 0)
        out = np.zeros((ns, len(self.rngs), 2 * self.n))
        for b, g in enumerate(self.rngs):
            out[ticks, b] = g.standard_normal((len(ticks), 2 * self.n)) * self.sig
        return out


def _diverged(msg, t, b, q, qd, extra=None):
    state = {"episode": int(b), "q": np.array(q[b]), "qd": np.array(qd[b])}
    if extra:
        state.update(extra)
    return DivergenceError(f"{msg} in episode {b}", t=t, state=state)


def _check(t, x, q, qd, qd_bound):
    bad = ~np.all(np.isfinite(x), axis=1)
    if bad.any():
        return _diverged("state became NaN/inf", t, int(np.argmax(bad)), q, qd)
    over = np.max(np.abs(qd), axis=1) > qd_bound
    if over.any():
        return _diverged(f"|qd| exceeded {qd_bound:g}", t, int(np.argmax(over)), q, qd)
    return None


def _run_numpy(robot, family, params, reference, plant, q0, qd0, B, N, dt, step_fn, kc, ks, ke,
               estimator, sensor_delay, actuator_delay, sched, c_robot, c_inertials, ctrl_rng,
               est_rng, log_every, qd_bound, energy_bound, meta, progress=None, noise=None) -> RunLog:
    n = robot.n
    cstate = family.init(params, c_robot, B, ctrl_rng, inertials=c_inertials)
    est_state = estimator.init(c_robot, B, est_rng) if estimator is not None else None
    x = plant.initial_state(q0, qd0)
    cmd0 = q0.copy() if family.command_type == "position" else np.zeros((B, n))
    u_prev = plant.applied(cmd0)
    cmd = cmd0
    hist = deque(maxlen=sensor_delay + 1)
    act = deque([cmd0] * actuator_delay)
    refs = _RefTicks(reference, dt, kc, B)
    T = N // log_every + 1
    L = {k: np.empty((T, B, n)) for k in ("q", "qd", "qdd", "tau")}
    extra = {}
    if sched.noises or sched.forces:
        extra["tau_dist"] = np.zeros((T, B, n))
    if sched.payloads:
        extra["payload"] = np.zeros((T, B))
    meas = est = None
    est_extra = {}
    env = PlantEnv()
    every = max(1, N // 100)
    for k in range(N + 1):
        t = k * dt
        if progress is not None and k % every == 0:
            progress(k / max(N, 1))
        q, qd = plant.measured(x, u_prev)
        err = _check(t, x, q, qd, qd_bound)
        if err is not None:
            raise err
        hist.append((q, qd))
        if noise is not None and k % NOISE_BLOCK == 0:
            nz = noise.block(k, min(NOISE_BLOCK, N + 1 - k))
        if k % ks == 0:
            mq, mqd = hist[0]
            if noise is not None:
                nk = nz[k % NOISE_BLOCK]
                mq, mqd = mq + nk[:, :n], mqd + nk[:, n:]
            meas = Measurement(q=mq, qd=mqd)
        if estimator is not None and k % ke == 0:
            est, est_extra, est_state = estimator.step(est_state, t, meas)
        if k % kc == 0:
            cmd, cstate = family.step(params, cstate, t, est if estimator is not None else meas,
                                      refs.at(k // kc))
            cmd = np.asarray(cmd, float)
            if cmd.shape != (B, n):
                raise InputError(f"{family.__name__}.step returned shape {cmd.shape}, expected ({B}, {n})")
        if actuator_delay:
            act.append(cmd)
            u = act.popleft()
        else:
            u = cmd
        u_app = plant.applied(u)
        env = PlantEnv(inertials=sched.inertials_at(k), tau_add=sched.tau_add_at(k),
                       wrench=sched.wrench_at(k)) if sched.active else env
        xdot = plant.rhs(x, u_app, env)
        if not np.all(np.isfinite(xdot)):
            raise _diverged("acceleration became NaN/inf", t, int(np.argmax(~np.all(np.isfinite(xdot), 1))),
                            q, qd, {"command": np.array(u_app)})
        if energy_bound is not None:
            E = mechanical_energy(robot, q, qd, inertials=env.inertials)
            if np.any(~(E <= energy_bound)):
                raise _diverged(f"energy exceeded {energy_bound:g} J", t, int(np.argmax(~(E <= energy_bound))),
                                q, qd)
        if k % log_every == 0:
            i = k // log_every
            lq, lqd, lqdd = plant.outputs(x, u_app, xdot, env)
            L["q"][i], L["qd"][i], L["qdd"][i], L["tau"][i] = lq, lqd, lqdd, u_app
            if "tau_dist" in extra:
                extra["tau_dist"][i] = plant.joint_torque(lq, np.zeros((B, n)), env)
            if "payload" in extra:
                extra["payload"][i] = sched.payload_mass_at(k)
            for nm, v in est_extra.items():
                key = f"est.{nm}"
                if key not in extra:
                    extra[key] = np.zeros((T,) + np.shape(v))
                extra[key][i] = v
            if estimator is not None:
                for nm in ("q", "qd"):
                    key = f"est.{nm}"
                    if key not in extra:
                        extra[key] = np.zeros((T, B, n))
                    extra[key][i] = getattr(est, nm)
        if k < N:
            x = plant.project(step_fn(lambda y: plant.rhs(y, u_app, env), x, dt, k1=xdot))
        u_prev = u_app
    t_log = np.arange(T) * (log_every * dt)
    return RunLog(t=t_log, q=L["q"], qd=L["qd"], qdd=L["qdd"], tau=L["tau"], extra=extra, meta=meta)


def _finish(log: RunLog, robot, reference, log_tool, meta):
    """Reference, errors and tool pose at the logged samples (vectorised, after the run)."""
    T, B, n = log.q.shape
    ref = {}
    for j0 in range(0, T, 512):
        r = sample_reference(reference, log.t[j0:j0 + 512])
        for nm in ("q_d", "qd_d", "qdd_d"):
            v = getattr(r, nm)
            if v is not None:
                ref.setdefault(nm, np.empty((T, B, n)))[j0:j0 + 512] = np.broadcast_to(v, (len(v), B, n))
    log.ref = ref
    log.error = ref["q_d"] - log.q if "q_d" in ref else None
    if log_tool:
        pos = np.empty((T, B, 3))
        rpy = np.empty((T, B, 3))
        step = max(1, 20000 // max(B, 1))
        for j0 in range(0, T, step):
            Tt = kin.fkine(robot, log.q[j0:j0 + step])
            pos[j0:j0 + step] = Tt[..., :3, 3]
            rpy[j0:j0 + step] = kin.rpy_from_R(Tt[..., :3, :3])
        log.tool_pos, log.tool_rpy = pos, rpy
    log.meta = RunLog(t=log.t, q=log.q, qd=log.qd, qdd=log.qdd, tau=log.tau, meta=meta).meta
