"""Every controller family in the closed loop: fused Numba loop against the NumPy path.

Run:  python benchmarks/sim_families.py [--duration 10] [--batch 1000] [--batch-seconds 2]
                                        [--numpy-seconds 0.2] [--families pd,pid,...]

For each registered family, on the problem of issue 14: puma560 (joint
families: a sine on every joint; task-space families: a 3 cm tool-point
circle), RK4 at 1 kHz, controller at 1 kHz; torque families drive the
rigid-body plant (friction on), position / velocity families the kinematic
servo.  The closed-form task-space families (task_space_ct, rbf_task_space)
run on planar2_liu, the arm of seed 002.

Rows per family: a single episode of ``--duration`` s on the fused loop
(target >= 50x real time), the NumPy path at B = 1 for ``--numpy-seconds``
(the ratio), and B = ``--batch`` episodes for ``--batch-seconds`` on the
fused loop (target >= 2,000x real time in aggregate, B x simulated s / wall
s; the per-step cost does not depend on the duration, so a shorter batch
run measures the same rate).  Compilation is excluded (a warm-up call
first).  Also prints the fused result's largest difference from the NumPy
path over the short run.  Families without a fused law are marked.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from armtrack.control.base import get_controller, registered_controllers
from armtrack.control.task_pd import TaskReference
from armtrack.robot.io import load_zoo
from armtrack.robot.kinematics import fkine
from armtrack.sim import KinematicPlant, RigidBodyPlant, joint_reference, simulate
from armtrack.sim import _numba

from _common import table

Q0 = np.array([0.0, 0.4, -0.6, 0.2, 0.5, -0.3])
A = np.array([0.3, 0.25, 0.2, 0.4, 0.3, 0.4])
W = np.array([1.0, 0.8, 1.2, 1.5, 1.1, 0.9])
CLOSED_FORM = {"task_space_ct", "rbf_task_space"}


def joint_ref(q0, a, w):
    return joint_reference(fn=lambda t: (q0 + a * np.sin(w * t[:, None]), a * w * np.cos(w * t[:, None]),
                                         -a * w * w * np.sin(w * t[:, None])))


def circle(p0, r=0.03, w=2.0, axes=((1.0, 0.0, 0.0), (0.0, 0.0, 1.0))):
    e1, e2 = (np.asarray(a, float) for a in axes)

    def fn(t):
        c, s = np.cos(w * t)[:, None], np.sin(w * t)[:, None]
        return (p0 + r * (c - 1) * e1 + r * s * e2, r * w * (-s * e1 + c * e2), r * w * w * (-c * e1 - s * e2))
    return fn


def problem(name, family, duration):
    """(robot, params, reference, plant factory, q0 (n,)) of one family."""
    if name in CLOSED_FORM:
        robot = load_zoo("planar2_liu")
        q0 = np.array([0.3, 1.2])
        p0 = fkine(robot, q0)[:3, 3]
        ref = TaskReference(circle(p0, axes=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))))
        return robot, family.Params(), ref, (lambda: RigidBodyPlant(robot)), q0
    robot = load_zoo("puma560")
    params = family.Params() if name != "ilc_feedforward" else family.Params(
        u=np.zeros((int(round(duration * 1e3)) + 1, 1, 6)), period=1e-3)
    if family.__dict__.get("FUSED_REFERENCE", ("q_d",))[0] == "x_d":
        ref = TaskReference(circle(fkine(robot, Q0)[:3, 3]))
    else:
        ref = joint_ref(Q0, A, W)
    if family.command_type == "torque":
        return robot, params, ref, (lambda: RigidBodyPlant(robot)), Q0
    return robot, params, ref, (lambda: KinematicPlant(robot, command=family.command_type)), Q0


def run(name, B, duration, fast, seed=0):
    family = get_controller(name)
    robot, params, ref, plant, q0 = problem(name, family, duration)
    rng = np.random.default_rng(seed)
    q0b = q0 + 0.02 * rng.standard_normal((B, robot.n))
    t0 = time.perf_counter()
    log = simulate(robot, family, params, ref, duration, q0=q0b, plant=plant(), fast=fast, log_every=10,
                   log_tool=False)
    return time.perf_counter() - t0, log


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0, help="simulated s of the B = 1 fused row")
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--batch-seconds", type=float, default=2.0, help="simulated s of the B-episode row")
    ap.add_argument("--numpy-seconds", type=float, default=0.2, help="simulated s of the NumPy rows")
    ap.add_argument("--families", default="", help="comma-separated subset (default: all registered)")
    args = ap.parse_args()
    names = [s for s in args.families.split(",") if s] or registered_controllers()
    rows = []
    for name in names:
        family = get_controller(name)
        fused = family.__dict__.get("FUSED_LAW") is not None
        run(name, 1, 0.01, False)                                 # warm the NumPy path (imports, caches)
        nw, nlog = run(name, 1, args.numpy_seconds, False)
        np_xrt = args.numpy_seconds / nw
        if not fused:
            rows.append((name, "no fused law", "-", f"{np_xrt:.1f}", "-", "-", "-"))
            continue
        run(name, 2, 0.02, True)                                  # compile / load the cache
        w1, _ = run(name, 1, args.duration, True)
        _, flog = run(name, 1, args.numpy_seconds, True)
        diff = max(float(np.abs(getattr(flog, k) - getattr(nlog, k)).max()) for k in ("q", "tau"))
        wb, _ = run(name, args.batch, args.batch_seconds, True)
        x1 = args.duration / w1
        xb = args.batch * args.batch_seconds / wb
        us = wb / (args.batch * args.batch_seconds * 1e3) * 1e6
        rows.append((name, f"{x1:,.0f} ({x1 / 50:.1f})", f"{x1 / np_xrt:,.0f}", f"{np_xrt:.1f}",
                     f"{xb:,.0f} ({xb / 2000:.2f})", f"{us:.2f}", f"{diff:.1e}"))
    table(f"Closed loop per family: RK4, plant and controller 1 kHz; x real time (x / target); "
          f"B = 1 over {args.duration:g} s, B = {args.batch} over {args.batch_seconds:g} s; "
          f"NumPy over {args.numpy_seconds:g} s; SoA kernel for B >= {_numba.SOA_MIN_B} where declared",
          ["family", "fused B=1 xRT (/50)", "fused/NumPy B=1", "NumPy B=1 xRT",
           f"fused B={args.batch} xRT (/2000)", "us / episode-step", "max |fused - NumPy|"], rows)


if __name__ == "__main__":
    main()
