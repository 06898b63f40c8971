"""Batched closed-loop rollouts: armtrack's fused loop against MuJoCo (``mujoco.rollout``).

Run:  python benchmarks/mujoco_peer.py [--batch 1000] [--duration 10] [--repeats 3]
                                       [--threads 2] [--chunk 1000] [--log-every 10]
                                       [--spread 0.5] [--seed 0] [--no-batch-api]

Problem (issue 14): ur5, joint PD with gravity compensation, B episodes from
the same start towards random constant set-points (seeded), plant and
controller at 1 kHz, RK4, no contacts, no friction, torque limits of the zoo
file (shared by both: ``RigidBodyPlant`` clips, MuJoCo's
``actuatorfrcrange`` clamps PD + gravity compensation together).  Gains:
critically damped at 10 rad/s on the joint inertias of the start.
``--family`` also runs the other laws MuJoCo's actuators express: PD
without gravity compensation and PID (MuJoCo's ``pid`` actuator; armtrack
runs PID on its per-episode fused kernel, it has no SIMD one).

* armtrack: ``simulate(..., fast=True)``, the fused Numba loop (the
  struct-of-arrays SIMD kernel at this B), logging every ``--log-every``
  (10) steps as ``benchmarks/sim.py`` does; compilation excluded (one
  warm-up call).
* MuJoCo: the same arm from ``armtrack.peers.mujoco_model`` with ``general``
  PD actuators (``ctrl`` = set-point) and ``gravcomp`` bodies, run by a
  ``mujoco.rollout.Rollout`` pool of ``--threads`` threads, ``--chunk``
  steps per call (each call continues from the last state of the previous
  one, bit-identical to one long call -- tested -- and it keeps the
  per-step state record ``rollout`` always writes at 13 doubles x B x
  chunk instead of 1 GB).  Optionally also ``mujoco.batch.Batch.step``
  (MuJoCo >= 4.1, no recording at all).

Both integrate the same ODE; they differ in the controller's discretisation:
armtrack samples the state every 1 ms and holds the torque over the step,
MuJoCo's actuators re-evaluate PD and gravity compensation at every RK4
stage.  The end states therefore differ by O(dt) during the transient and
agree once the set-points are reached (printed).  Repeats alternate between
the peers so machine load hits both alike; wall times are medians, and the
process CPU time (all threads) is printed too, as a check when the shared
machine's load changes during the run.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from _common import table
from armtrack.control.basic import PDParams
from armtrack.control.robust import PIDParams
from armtrack.peers import mujoco_joint_state, mujoco_model, mujoco_state
from armtrack.robot import dynamics as dyn
from armtrack.robot.io import load_zoo
from armtrack.sim import simulate
from armtrack.sim.plants import RigidBodyPlant
from armtrack.reference import constant_reference

Q0 = np.array([0.0, -1.2, 1.0, -1.0, -1.5, 0.3])   # start of every episode (rad)
WN = 10.0                                          # closed-loop bandwidth (rad/s), critically damped
DT = 1e-3
GOAL = 10.0                                        # armtrack >= 10x MuJoCo


#: Controller families MuJoCo's actuators can express (computed torque and the other
#: model-based laws need M(q), C(q, qd) inside the law, which no actuator has).
FAMILIES = {"pd_g": "joint PD + gravity compensation", "pd": "joint PD, no gravity compensation",
            "pid_g": "joint PID + gravity compensation"}
KI_FACTOR, IMAX = 2.0, 0.2                         # PID: Ki = 2 Kp (1/s), integral limit (rad s)


def gains(robot):
    """Kp = WN^2 M_ii(Q0), Kd = 2 WN M_ii(Q0): critically damped at the start's joint inertias."""
    Mref = np.diag(dyn.mass_matrix(robot, Q0))
    return WN ** 2 * Mref, 2.0 * WN * Mref


def family(robot, name):
    """(armtrack family, its Params, to_mujoco actuator arguments) of a FAMILIES key."""
    Kp, Kd = gains(robot)
    if name == "pid_g":
        return ("pid", PIDParams(Kp=Kp, Ki=KI_FACTOR * Kp, Kd=Kd, i_limit=IMAX, gravity_comp=True),
                dict(actuator="pid", kp=Kp, kv=Kd, ki=KI_FACTOR * Kp, imax=IMAX, gravity_comp=True))
    g = name == "pd_g"
    return "pd", PDParams(Kp=Kp, Kd=Kd, gravity_comp=g), dict(actuator="pd", kp=Kp, kv=Kd, gravity_comp=g)


def setpoints(B, spread, seed):
    return Q0 + np.random.default_rng(seed).uniform(-spread, spread, (B, 6))


def run_armtrack(robot, qdes, duration, log_every=10, fam="pd_g"):
    name, params, _ = family(robot, fam)
    t0 = time.perf_counter()
    log = simulate(robot, name, params=params, reference=constant_reference(qdes), duration=duration,
                   q0=Q0, B=len(qdes), dt=DT, integrator="rk4", plant=RigidBodyPlant(robot, friction=False),
                   fast=True, log_every=log_every, log_tool=False)
    wall = time.perf_counter() - t0
    return wall, log.q[-1].copy(), log.qd[-1].copy(), bool(np.any(np.abs(log.tau) >= robot.tlim))


class MujocoRollout:
    """A model, ``nthread`` MjData and a Rollout pool, built once (not timed)."""

    def __init__(self, robot, B, nstep, nthread, chunk, fam="pd_g"):
        import mujoco
        from mujoco import rollout
        self.model = mujoco_model(robot, timestep=DT, integrator="RK4", friction=False, saturate=True,
                                  **family(robot, fam)[2])
        self.data = [mujoco.MjData(self.model) for _ in range(max(nthread, 1))]
        self.pool = rollout.Rollout(nthread=nthread)
        self.nstep = nstep
        self.chunk = nstep if chunk <= 0 else min(chunk, nstep)
        nstate = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self.state = np.empty((B, self.chunk, nstate))
        self.ctrl = np.empty((B, self.chunk, self.model.nu))

    def run(self, qdes):
        B = len(qdes)
        t0 = time.perf_counter()
        x = mujoco_state(self.model, np.broadcast_to(Q0, (B, 6)))
        self.ctrl[:] = qdes[:, None, :]                   # constant set-point per episode
        done = 0
        while done < self.nstep:
            k = min(self.chunk, self.nstep - done)
            full = k == self.chunk                        # a shorter last chunk gets its own arrays
            st, _ = self.pool.rollout(self.model, self.data, x, self.ctrl if full else self.ctrl[:, :k],
                                      nstep=k, state=self.state if full else None)
            x = st[:, -1].copy()
            done += k
        wall = time.perf_counter() - t0
        q, qd = mujoco_joint_state(self.model, x)
        return wall, q, qd

    def close(self):
        self.pool.close()


def run_mujoco_batch(runner, qdes, nthread):
    """``mujoco.batch.Batch``: many simulations stepped on a thread pool, nothing recorded."""
    from mujoco import batch
    t0 = time.perf_counter()
    b = batch.Batch(runner.model, nsim=len(qdes), nthread=nthread)
    b.bind("qpos")[:] = Q0
    b.bind("qvel")[:] = 0.0
    if runner.model.na:
        b.bind("act")[:] = 0.0
    b.bind("ctrl")[:] = qdes
    b.step(nstep=runner.nstep)
    q, qd = np.array(b.bind("qpos")), np.array(b.bind("qvel"))
    return time.perf_counter() - t0, q, qd


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=1000, help="episodes B")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated s per episode")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs of each peer (median reported)")
    ap.add_argument("--threads", type=int, default=2, help="MuJoCo rollout threads")
    ap.add_argument("--chunk", type=int, default=1000, help="MuJoCo steps per rollout call (0: one call)")
    ap.add_argument("--spread", type=float, default=0.5, help="set-points Q0 +- spread (rad), uniform")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--log-every", type=int, default=10, help="armtrack logs every k-th step (as sim.py)")
    ap.add_argument("--family", choices=list(FAMILIES), default="pd_g", help="controller family")
    ap.add_argument("--no-batch-api", action="store_true", help="skip the mujoco.batch.Batch row")
    args = ap.parse_args()

    import mujoco
    import numba
    robot = load_zoo("ur5")
    B, dur = args.batch, args.duration
    N = int(round(dur / DT))
    qdes = setpoints(B, args.spread, args.seed)
    use_batch = not args.no_batch_api
    if use_batch:
        try:
            from mujoco import batch  # noqa: F401
        except ImportError:
            use_batch = False

    fam = args.family
    runner = MujocoRollout(robot, B, N, args.threads, args.chunk, fam)
    run_armtrack(robot, setpoints(32, args.spread, 1), 0.01, fam=fam)        # compile / load the cache
    MujocoRollout(robot, 4, 10, args.threads, 0, fam).run(setpoints(4, args.spread, 1))
    load0 = os.getloadavg()[0]

    walls = {"armtrack": [], "rollout": [], "batch": []}
    cpus = {k: [] for k in walls}
    ends = {}
    saturated = False

    def timed(key, fn, *a):
        c0 = time.process_time()
        w, q, qd, *rest = fn(*a)
        cpus[key].append(time.process_time() - c0)
        walls[key].append(w)
        ends[key] = (q, qd)
        return rest

    for _ in range(args.repeats):                                             # alternate the peers
        saturated |= timed("armtrack", run_armtrack, robot, qdes, dur, args.log_every, fam)[0]
        timed("rollout", runner.run, qdes)
        if use_batch:
            timed("batch", run_mujoco_batch, runner, qdes, args.threads)
    runner.close()
    load1 = os.getloadavg()[0]

    t_a = float(np.median(walls["armtrack"]))
    c_a = float(np.median(cpus["armtrack"]))
    labels = {"armtrack": "armtrack simulate(fast=True), fused " + ("SoA" if fam != "pid_g" else "per-episode"),
              "rollout": f"mujoco.rollout, {args.threads} threads, chunk {runner.chunk}",
              "batch": f"mujoco.batch.Batch.step, {args.threads} threads"}
    rows = []
    for key in ("armtrack", "rollout", "batch"):
        if not walls[key]:
            continue
        w = float(np.median(walls[key]))
        thr = numba.get_num_threads() if key == "armtrack" else args.threads
        cpu = float(np.median(cpus[key]))
        rows.append((labels[key], B, f"{dur:g}", thr, f"{w:.2f}", f"{min(walls[key]):.2f}", f"{cpu:.1f}",
                     f"{B * dur / w:.0f}", f"{w / (B * N) * 1e6:.3f}", f"{w / t_a:.1f}x",
                     f"{cpu / c_a:.1f}x"))
    print(f"ur5, {FAMILIES[fam]}, {B} episodes x {dur:g} s, plant and control "
          f"{1 / DT:g} Hz, RK4, no contacts, no friction; set-points Q0 +- {args.spread:g} rad "
          f"(seed {args.seed}); mujoco {mujoco.__version__}, numba {numba.__version__} "
          f"({numba.threading_layer()} layer); load average {load0:.2f} -> {load1:.2f}")
    table(f"Median of {args.repeats} runs (best wall time in 'best s'; 'CPU s' = process CPU time, all threads)",
          ["implementation", "B", "sim s", "threads", "wall s", "best s", "CPU s", "x real time",
           "us / episode-step", "wall vs armtrack", "CPU vs armtrack"], rows)
    qa, qda = ends["armtrack"]
    print()
    for key in ("rollout", "batch"):
        if key in ends:
            q, qd = ends[key]
            print(f"end state, armtrack vs {key}: max |dq| = {np.abs(q - qa).max():.2e} rad, "
                  f"max |dqd| = {np.abs(qd - qda).max():.2e} rad/s")
    print(f"distance to set-point at the end: armtrack {np.abs(qa - qdes).max():.2e} rad, "
          f"MuJoCo {np.abs(ends['rollout'][0] - qdes).max():.2e} rad; torque limits reached: "
          f"{'yes' if saturated else 'no'}")
    ratio = float(np.median(walls["rollout"])) / t_a
    best = min(walls["rollout"]) / min(walls["armtrack"])
    print(f"armtrack / mujoco.rollout speed ratio (median wall): {ratio:.1f}x, best / best {best:.1f}x, "
          f"CPU time {float(np.median(cpus['rollout'])) / c_a:.1f}x (goal >= {GOAL:g}x: "
          f"{'met' if ratio >= GOAL else 'NOT met'})")


if __name__ == "__main__":
    main()
