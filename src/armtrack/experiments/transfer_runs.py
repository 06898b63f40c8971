"""Feedforward that transfers: the machinery of ``armtrack reproduce transfer`` (issue 17, part 2).

An arm whose true dynamics differ from the controller's model tracks the
target paths of :mod:`armtrack.trajectory.targets` (played as references).
Every row of the comparison runs the *same* feedback law,
:class:`~armtrack.control.feedforward.ComputedTorqueFeedforward` (computed
torque on the nominal model), and differs only in the feedforward torque
table ``u_ff(t)``:

* feedback only: ``u_ff = 0``;
* ILC on the evaluated path itself: :func:`run_ilc` (model-inverse learning
  signal, :func:`armtrack.control.learning.ilc_update` with a Q-filter);
* identified model: :func:`identify_fold` fits the arm's parameters to
  closed-loop records of the *other* paths, :func:`model_feedforward`
  evaluates ``Y(q_d, qd_d, qdd_d) pi_hat`` along the evaluated reference;
* identified model plus a residual network
  (:func:`armtrack.control.residual.fit_rbf_ridge`) fitted to what the model
  leaves in those records.

Data provenance is explicit: a :class:`Record` names the path and seed it
was recorded on, and :func:`identify_fold` returns the records it used.

Shapes: time K first, episodes B, joints n.  Everything runs batched: one
:func:`armtrack.sim.simulate` call per row (and per ILC trial) covers every
path and seed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from armtrack.errors import InputError, NumericalError

__all__ = ["TransferConfig", "Arm", "make_arm", "task_path", "joint_path", "table_reference", "run_rows",
           "RowRun", "Record", "identification_samples", "identify_fold", "FoldModel", "model_feedforward",
           "residual_inputs", "run_ilc", "ilc_converged", "learning_signal", "episode_seeds", "rmse",
           "MIN_ROWS"]


@dataclass(frozen=True)
class TransferConfig:
    """Every number of the experiment (documented in the report)."""

    robot: str = "aubo_i5"
    duration_s: float = 10.0
    dt: float = 1e-3
    kp: float = 400.0                      # computed-torque outer loop: wn = 20 rad/s, critically damped
    kd: float = 40.0
    armature: tuple = (0.4, 0.4, 0.2, 0.05, 0.05, 0.05)     # kg m^2, known to controller and plant
    mass_scale: float = 1.3
    payload_kg: float = 2.0
    payload_com_m: tuple = (0.0, 0.0, 0.05)
    viscous: tuple = (5.0, 5.0, 3.0, 0.7, 0.7, 0.7)          # N m s / rad, plant only
    coulomb: tuple = (6.0, 6.0, 4.0, 1.0, 1.0, 1.0)          # N m, plant only
    sigma_q: float = 2e-5                  # encoder noise (rad); velocity noise sqrt(2) sigma_q / dt
    sigma_tau: float = 0.2                 # torque (current) measurement noise, N m
    paths: tuple = ("cosine", "helix", "figure8", "lissajous", "random_jerk")
    random_jerk_q: float = 5e-6            # m^2 s^-5
    random_jerk_box_m: tuple = (0.2, 0.25, 0.2)
    seed: int = 17
    id_cutoff_hz: float = 5.0
    id_trim_s: float = 1.0
    id_decimate: int = 10
    id_min_speed: float = 0.03
    id_rtol: float = 1e-6
    prior_weight: float = 1.0
    id_coulomb_eps: float = 0.01           # rad/s: Coulomb as tanh(qd / eps) in the fit (dithered friction)
    ff_coulomb_eps: float = 1e-3           # rad/s: ... in the feedforward (only silences joints at rest)
    rbf_centres: int = 200
    rbf_width_factors: tuple = (0.5, 1.0, 2.0)
    rbf_lambdas: tuple = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)
    ilc_gamma: float = 0.5
    ilc_q_cutoff_hz: float = 10.0
    ilc_max_trials: int = 50
    ilc_min_trials: int = 6
    ilc_window: int = 3
    ilc_tol: float = 0.02

    @property
    def sigma_qd(self) -> float:
        return float(np.sqrt(2.0) * self.sigma_q / self.dt)

    @property
    def steps(self) -> int:
        return int(round(self.duration_s / self.dt))


@dataclass(frozen=True, eq=False)
class Arm:
    """The controller's model, the true arm and its true inertials."""

    nominal: object
    true: object
    true_inertials: object


def make_arm(cfg: TransferConfig) -> Arm:
    """Nominal model = the zoo arm + armature; truth = masses x scale, a payload, joint friction."""
    from armtrack.robot import dynamics as D
    from armtrack.robot.io import load_zoo
    robot = load_zoo(cfg.robot)
    n = robot.n
    vec = [np.broadcast_to(np.asarray(v, float), (n,)) for v in (cfg.armature, cfg.viscous, cfg.coulomb)]
    nominal = dataclasses.replace(robot, links=[dataclasses.replace(ln, motor_inertia=float(a), viscous=0.0,
                                                                    coulomb=0.0)
                                                for ln, a in zip(robot.links, vec[0])])
    true = dataclasses.replace(nominal, links=[dataclasses.replace(ln, viscous=float(v), coulomb=float(c))
                                               for ln, v, c in zip(nominal.links, vec[1], vec[2])])
    inr = D.inertials_of(true).scaled(cfg.mass_scale)
    if cfg.payload_kg > 0:
        inr = inr.with_payload(cfg.payload_kg, com=cfg.payload_com_m)
    return Arm(nominal, true, inr)


def episode_seeds(cfg: TransferConfig, stream: int, path_index, seeds) -> list:
    """SeedSequence([cfg.seed, stream, path, seed]) per episode (paths x seeds, path-major)."""
    return [np.random.SeedSequence([cfg.seed, stream, int(p), int(s)]) for p in path_index for s in seeds]


# ---------------------------------------------------------------------------
# Paths
# ---------------------------------------------------------------------------
def task_path(name: str, t, seed: int, cfg: TransferConfig):
    """Tool path (p, v, a), each (K, 3), and the number of rejected draws (random-jerk only).

    The deterministic targets use their defaults.  ``random_jerk`` is drawn
    from ``SeedSequence([cfg.seed, 7, seed])`` starting at rest at its default
    ``p0``; draws leaving the box ``p0 +- random_jerk_box_m`` are rejected
    (the path must stay in the arm's tool-down workspace).
    """
    from armtrack.trajectory import make_target
    t = np.asarray(t, float)
    if name != "random_jerk":
        k = make_target(name).sample(t)
        return (np.asarray(k.p), np.asarray(k.v), np.asarray(k.a)), 0
    tgt = make_target("random_jerk", q=cfg.random_jerk_q)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 7, int(seed)]))
    box = np.asarray(cfg.random_jerk_box_m, float)
    for draw in range(1000):
        k = tgt.simulate(t, rng)
        if np.all(np.abs(k.p - np.asarray(tgt.p0)) <= box):
            return (k.p, k.v, k.a), draw
    raise NumericalError(f"no random-jerk draw stayed in the box in 1000 tries (seed {seed})")


def joint_path(robot, p, v, a, coarse: int = 20):
    """IK of a tool path with the tool pointing down: (q, qd, qdd), each (K, n).

    Positions by Levenberg-Marquardt on the full pose (one continuous
    branch: a sequential pass every ``coarse`` samples from the ready posture
    of :func:`~armtrack.experiments.tracking.initial_configuration`, then all
    samples at once from the interpolated coarse solution); rates exactly
    from the Jacobian, ``qd = J^-1 [v; 0]``, ``qdd = J^-1 ([a; 0] - Jd qd)``.
    """
    from armtrack.experiments.tracking import TOOL_DOWN, initial_configuration
    from armtrack.robot import kinematics as kin
    from armtrack.robot.ik import ik_lm
    K = p.shape[0]
    Td = np.tile(np.eye(4), (K, 1, 1))
    Td[:, :3, :3] = TOOL_DOWN
    Td[:, :3, 3] = p
    idx = np.unique(np.r_[np.arange(0, K, coarse), K - 1])
    q = initial_configuration(robot, p[0])
    qc = np.empty((idx.size, robot.n))
    for i, k in enumerate(idx):
        r = ik_lm(robot, Td[k:k + 1], q0=q[None], restarts=0, max_iter=60, tol=1e-12)
        q = r.q[0]
        qc[i] = q
    qi = np.stack([np.interp(np.arange(K), idx, qc[:, j]) for j in range(robot.n)], axis=1)
    res = ik_lm(robot, Td, q0=qi, restarts=0, max_iter=60, tol=1e-12)
    if res.residual.max() > 1e-8:
        raise NumericalError(f"IK of the path failed (residual {res.residual.max():.2g})")
    q = res.q
    J = kin.jacobian(robot, q)
    if np.min(np.abs(np.linalg.det(J))) < 1e-8:
        raise NumericalError("the path passes through a singularity")
    z = np.zeros_like(v)
    qd = np.linalg.solve(J, np.concatenate([v, z], -1)[..., None])[..., 0]
    Jd = kin.jacobian_dot(robot, q, qd)
    acc = np.concatenate([a, z], -1) - np.einsum("kij,kj->ki", Jd, qd)
    return q, qd, np.linalg.solve(J, acc[..., None])[..., 0]


def table_reference(Q, QD, QDD, dt: float):
    """A joint reference playing tables (K, B, n) sampled at ``k dt`` (held after the end)."""
    from armtrack.reference import JointReference

    def fn(ts):
        k = np.minimum(np.rint(np.asarray(ts, float) / dt).astype(np.int64), Q.shape[0] - 1)
        return Q[k], QD[k], QDD[k]
    return JointReference(fn)


# ---------------------------------------------------------------------------
# One row = one batched simulation
# ---------------------------------------------------------------------------
@dataclass(eq=False)
class RowRun:
    """Logged result of one batched run: q, tau (K, B, n); tool (K, B, 3); whether the fused loop ran."""

    q: np.ndarray
    tau: np.ndarray
    tool: np.ndarray
    fast: bool


def run_rows(arm: Arm, cfg: TransferConfig, ref, u_ff, seeds) -> RowRun:
    """Simulate B episodes of the common feedback law with feedforward tables ``u_ff`` (K, B or 1, n)."""
    from armtrack.control.feedforward import (ComputedTorqueFeedforward, ComputedTorqueFeedforwardParams,
                                              TorqueTable)
    from armtrack.sim import RigidBodyPlant, simulate
    r0 = ref.sample(np.array([0.0]))
    B = len(seeds)
    q0 = np.broadcast_to(r0.q_d[0], (B, arm.true.n))
    qd0 = np.broadcast_to(r0.qd_d[0], (B, arm.true.n))
    prm = ComputedTorqueFeedforwardParams(u=TorqueTable(u_ff), period=cfg.dt, Kp=cfg.kp, Kd=cfg.kd)
    log = simulate(arm.true, ComputedTorqueFeedforward, prm, ref, cfg.steps * cfg.dt, q0=q0, qd0=qd0,
                   plant=RigidBodyPlant(arm.true, inertials=arm.true_inertials), controller_robot=arm.nominal,
                   dt=cfg.dt, seed=list(seeds), sensor_noise=(cfg.sigma_q, cfg.sigma_qd), fast="auto")
    return RowRun(q=log.q, tau=log.tau, tool=log.tool_pos, fast=bool(log.meta.get("fast")))


def rmse(err) -> np.ndarray:
    """RMS over time (axis 0) and the last axis: (K, B, m) -> (B,)."""
    return np.sqrt(np.mean(np.square(err), axis=(0, 2)))


# ---------------------------------------------------------------------------
# Identification on the other paths
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Record:
    """Measured closed-loop data of one episode: where it comes from, and what was measured.

    ``q_meas`` encoder positions (K, n), ``tau_meas`` torques (K, n) at ``k dt``.
    """

    path: str
    seed: int
    episode: int
    q_meas: np.ndarray
    tau_meas: np.ndarray


def identification_samples(rec: Record, cfg: TransferConfig):
    """(q, qd, qdd, tau), each (S, n): filtered, differentiated, ends trimmed, decimated.

    Positions and torques pass the same 4th-order zero-phase Butterworth at
    ``id_cutoff_hz`` (parallel filtering, Gautier 1997) by
    :func:`armtrack.robot.identification.joint_derivatives`.  The regressor is
    then evaluated on the filtered motion with a smooth Coulomb term (see
    :func:`identify_fold`).  Filtering the regressor's columns as well (which
    makes noise-free open-loop data exact across a friction jump) fitted the
    closed-loop records worse: training residual 2-3 x larger, because in
    closed loop the velocity dithers around a reversal and the friction the
    arm feels is already smooth.
    """
    from armtrack.robot.identification import joint_derivatives
    q, qd, qdd = joint_derivatives(rec.q_meas, cfg.dt, method="butter", cutoff=cfg.id_cutoff_hz)
    tau = joint_derivatives(rec.tau_meas, cfg.dt, method="butter", cutoff=cfg.id_cutoff_hz)[0]
    trim = int(round(cfg.id_trim_s / cfg.dt))
    sl = slice(trim, q.shape[0] - trim, int(cfg.id_decimate))
    return q[sl], qd[sl], qdd[sl], tau[sl]


@dataclass(eq=False)
class FoldModel:
    """What one fold learnt, and from what.

    Attributes
    ----------
    pi : (13 n,) identified standard parameters (posterior mean, CAD prior)
    n_identified : int
        Combinations the training data identify (rank of their regressor).
    cond : float
        Condition number of the weighted stacked base regressor.
    provenance : list of (path, seed, episode)
        The records used.
    residual : RBFRidge or None
    samples : (n,) int
        Rows of each joint used by the least squares.
    observed : (n,) bool
        Joints with at least ``MIN_ROWS`` rows: only their torque was measured.
    """

    pi: np.ndarray
    n_identified: int
    cond: float
    provenance: list
    residual: object = None
    samples: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    joint_sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))
    observed: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))


#: Rows a joint needs in a fold's least squares for its torque to count as measured.
MIN_ROWS = 50


def residual_inputs(q, qd, qdd) -> np.ndarray:
    """Inputs of the residual network: (..., 3n) = [q, qd, qdd]."""
    return np.concatenate([q, qd, qdd], axis=-1).reshape(-1, 3 * np.shape(q)[-1])


def identify_fold(records, held_out: str, seed: int, arm: Arm, cfg: TransferConfig, samples=None,
                  residual: bool = True) -> FoldModel:
    """Identify the arm from the records of seed ``seed`` on every path but ``held_out``.

    1. Samples of each record (:func:`identification_samples`, or ``samples``
       keyed by ``id(record)`` when precomputed); the regressor on them with
       Coulomb friction as ``tanh(qd / id_coulomb_eps)``; rows of joints slower
       than ``id_min_speed`` are masked (velocity reversals).
    2. The combinations these data identify: QR with column pivoting of their
       stacked regressor (:func:`~armtrack.robot.identification.base_parameters_from`,
       ``id_rtol``).  Only a numerically zero direction is dropped -- a joint
       that never moves (the tool-down wrist) leaves its friction and some
       inertia unidentifiable.
    3. Two-step weighted least squares (:func:`~armtrack.robot.identification.estimate`:
       ordinary, then weights ``1 / sigma_j^2`` from each joint's residual).
    4. Full parameters: posterior mean with the nominal (CAD) model as a
       Gaussian prior, 100 % relative std (:func:`~armtrack.robot.identification.prior_fit`):
       the data fix what they see, the prior the rest.
    5. Optionally the residual network on ``[q, qd, qdd]`` -> measured torque
       minus the identified model, hyper-parameters by leave-one-training-path-out.

    A joint with fewer than :data:`MIN_ROWS` rows (one that never moved) is
    reported as not ``observed``: :func:`model_feedforward` keeps the nominal
    model's torque there, since the fit never saw that joint's torque and
    predicts it only through parameters the other joints constrain.
    """
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1, user_api="blas"):      # small dense problems: threaded BLAS only slows them
        return _identify_fold(records, held_out, seed, arm, cfg, samples, residual)


def _identify_fold(records, held_out, seed, arm, cfg, samples, residual):
    from armtrack.control.residual import fit_rbf_ridge
    from armtrack.robot import identification as ID
    from armtrack.robot import regressor as RG
    use = [r for r in records if r.seed == seed and r.path != held_out]
    if len({r.path for r in use}) < 2:
        raise InputError(f"fold {held_out!r}, seed {seed}: fewer than 2 training paths", path="records")
    parts = [samples[id(r)] if samples is not None else identification_samples(r, cfg) for r in use]
    q, qd, qdd, tau = (np.concatenate([p[i] for p in parts]) for i in range(4))
    groups = np.concatenate([np.full(p[0].shape[0], r.path) for p, r in zip(parts, use)])
    robot = arm.nominal
    W = RG.regressor(robot, q, qd, qdd, friction=True, smooth_eps=cfg.id_coulomb_eps)   # (S, n, 13 n)
    mask = np.abs(qd) >= cfg.id_min_speed
    # The R factor of the stacked (masked) regressor has its column norms and dependencies: the
    # rank analysis on the small square R equals the one on the tall matrix.
    Rw = np.linalg.qr((W * mask[..., None]).reshape(-1, W.shape[-1]), mode="r")
    bp = ID.base_parameters_from(Rw, rtol=cfg.id_rtol, names=RG.parameter_names(robot.n))
    Wb = bp.reduce(W)
    e0 = ID.estimate(Wb, tau, mask=mask)
    # Gautier's weights 1 / sigma_j^2; a joint without rows (it never moved) gets the median weight.
    js = e0.joint_sigma
    ok = mask.any(axis=0) & (js > 0)
    js = np.where(ok, js, np.median(js[ok]) if ok.any() else 1.0)
    est = ID.estimate(Wb, tau, weights=1.0 / js ** 2, mask=mask)
    pi = ID.prior_fit(bp, est, RG.pi_of(robot), prior_weight=cfg.prior_weight)
    res = None
    if residual:
        r = tau - W @ pi
        res = fit_rbf_ridge(residual_inputs(q, qd, qdd), r, n_centres=cfg.rbf_centres,
                            width_factors=cfg.rbf_width_factors, lambdas=cfg.rbf_lambdas, groups=groups,
                            rng=np.random.default_rng(np.random.SeedSequence([cfg.seed, 11, seed])))
    rows = mask.sum(axis=0)
    return FoldModel(pi=pi, n_identified=bp.n_base, cond=float(est.cond),
                     provenance=[(r.path, r.seed, r.episode) for r in use], residual=res,
                     samples=rows, joint_sigma=est.joint_sigma, observed=rows >= MIN_ROWS)


def model_feedforward(arm: Arm, cfg: TransferConfig, pi, Q, QD, QDD, residual=None, observed=None) -> np.ndarray:
    """Feedforward table (K, n) for the common law: ``Y(q_d, qd_d, qdd_d) pi [+ r^] - rnea_nominal(q_d, ...)``.

    The law adds its own nominal computed torque, so at zero tracking error
    the arm receives ``Y pi (+ r^)`` evaluated on the reference.  Coulomb
    friction enters as ``tanh(qd_d / ff_coulomb_eps)``: the friction model's
    sign, smoothed only so that a joint whose reference is at rest
    (``|qd_d| ~ 1e-17``) gets no Coulomb torque; ``ff_coulomb_eps`` must stay
    well below the reference's joint speeds (0.01 rad/s, the fit's value, cost
    the slow random-jerk path a factor of 4-6 even with the true model).  Joints not ``observed``
    ((n,) bool, :class:`FoldModel`) get no correction (zero columns).
    """
    from armtrack.robot import dynamics as D
    from armtrack.robot import regressor as RG
    tau = RG.regressor(arm.nominal, Q, QD, QDD, friction=True, smooth_eps=cfg.ff_coulomb_eps) @ pi
    if residual is not None:
        tau = tau + residual.predict(residual_inputs(Q, QD, QDD)).reshape(tau.shape)
    u = tau - D.rnea(arm.nominal, Q, QD, QDD)
    if observed is not None:
        u[..., ~np.asarray(observed, bool)] = 0.0
    return u


# ---------------------------------------------------------------------------
# ILC on the evaluated path
# ---------------------------------------------------------------------------
def learning_signal(M, e, ed, edd, kp: float, kd: float) -> np.ndarray:
    """``M_nom(q_d) (e'' + Kd e' + Kp e)``: (K, B, n) for M (K, B, n, n) and errors (K, B, n).

    With the common law the error obeys ``M e'' + M_nom (Kd e' + Kp e) = d - u_ff``
    (``d`` the torque the nominal model misses), so this is ``d - u_ff`` up
    to ``(M - M_nom) e''``: the ILC update ``u += gamma (d - u)`` contracts by
    ``1 - gamma`` per trial where the model's inertia is right.
    """
    return np.einsum("kbij,kbj->kbi", M, edd + kd * ed + kp * e)


def ilc_converged(history, groups, window: int, tol: float) -> bool:
    """The plateau test: for every group, the mean RMSE of the last ``window`` trials is at least
    ``1 - tol`` times that of the ``window`` trials before.

    ``history`` is (trials, B) per-episode RMSE, ``groups`` (B,) labels (a
    group's mean over its episodes averages out trial-to-trial noise).
    """
    h = np.asarray(history, float)
    if h.shape[0] < 2 * window:
        return False
    for g in np.unique(groups):
        m = h[:, np.asarray(groups) == g].mean(axis=1)
        if m[-window:].mean() < (1.0 - tol) * m[-2 * window:-window].mean():
            return False
    return True


def run_ilc(arm: Arm, cfg: TransferConfig, ref, Qd, Pd, trial0: RowRun, groups, seeds_of, meas_rng_of,
            progress=None):
    """ILC on every episode's own path until it converges; returns (u, history, trials, converged).

    Trial 0 is ``trial0`` (the feedback-only run).  After trial k the
    measured error ``e = q_d - (q + encoder noise)`` gives ``e, e', e''``
    (zero-phase Butterworth at ``ilc_q_cutoff_hz`` and differences,
    :func:`~armtrack.robot.identification.joint_derivatives`), the learning
    signal :func:`learning_signal` and ``u <- Q[u + gamma L]``
    (:func:`~armtrack.control.learning.ilc_update`, lead 0: the signal is
    already non-causal).  Converged (:func:`ilc_converged` on the tool RMSE
    seen by the encoders, ``FK(q + noise)``, per path ``groups``) after at
    least ``ilc_min_trials`` trials; at most ``ilc_max_trials``.  The returned ``u`` is the table of
    the last trial run.  ``Pd`` (K, B, 3) is the tool path (for the
    history); ``seeds_of(k)`` / ``meas_rng_of(k)`` give trial k's simulator
    seeds and encoder-noise generator.
    """
    from armtrack.control.learning import ILCParams, ilc_update
    from armtrack.robot import dynamics as D
    from armtrack.robot import kinematics as kin
    from armtrack.robot.identification import joint_derivatives
    K, B, n = Qd.shape
    M = D.mass_matrix(arm.nominal, Qd)
    prm = ILCParams(gamma_p=cfg.ilc_gamma, dt=cfg.dt, lead=0, q_cutoff=cfg.ilc_q_cutoff_hz)
    u = np.zeros((K, B, n))
    run, hist, meas = trial0, [], []
    converged = False
    for k in range(cfg.ilc_max_trials + 1):
        qm = run.q + cfg.sigma_q * meas_rng_of(k).standard_normal(run.q.shape)
        e = Qd - qm
        meas.append(rmse(Pd - kin.fkine(arm.nominal, qm)[..., :3, 3]))      # tool error seen by the encoders
        hist.append({"trial": k, "tool_rmse_measured": meas[-1].tolist(), "joint_rmse_measured": rmse(e).tolist(),
                     "joint_rmse": rmse(Qd - run.q).tolist(), "tool_rmse": rmse(Pd - run.tool).tolist()})
        if k >= cfg.ilc_min_trials and ilc_converged(meas, groups, cfg.ilc_window, cfg.ilc_tol):
            converged = True
            break
        if k == cfg.ilc_max_trials:
            break
        ef, ed, edd = joint_derivatives(e.reshape(K, B * n), cfg.dt, method="butter", cutoff=cfg.ilc_q_cutoff_hz)
        L = learning_signal(M, *(x.reshape(K, B, n) for x in (ef, ed, edd)), cfg.kp, cfg.kd)
        u = ilc_update(prm, u, L, k)
        if progress is not None:
            progress(k + 1, cfg.ilc_max_trials)
        run = run_rows(arm, cfg, ref, u, seeds_of(k + 1))
    return u, hist, len(hist) - 1, converged
