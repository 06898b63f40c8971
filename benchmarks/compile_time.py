"""First-compile time of armtrack's Numba kernels (an empty on-disk cache), and the warm load time.

Run:  python benchmarks/compile_time.py

Runs the same workload twice in fresh processes with ``NUMBA_CACHE_DIR``
pointing at a new empty folder: the first process compiles every kernel a
user's main jobs touch and writes the cache, the second loads it.  The
workload: the fused closed loop for every fused controller family (one
short run each, puma560; the struct-of-arrays kernel for n = 6 and n = 3),
the dynamics and kinematics kernels (RNEA, forward dynamics, mass matrix,
gravity, regressor, IK).  The particle-filter kernels are not in it (their
first compile shows in the cold ``armtrack reproduce all`` of the
README).  Prints the wall time of each step in both processes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

WORKLOAD = r'''
import json, time
T0 = time.perf_counter()
import numpy as np
out = {"import": time.perf_counter() - T0}

def step(name, fn):
    t = time.perf_counter(); fn(); out[name] = time.perf_counter() - t

from armtrack.control.base import get_controller, registered_controllers
from armtrack.control.task_pd import TaskReference
from armtrack.robot.io import load_zoo
from armtrack.robot.kinematics import fkine
from armtrack.sim import KinematicPlant, RigidBodyPlant, joint_reference, simulate
puma, elbow = load_zoo("puma560"), load_zoo("elbow3")
Q0 = np.array([0.0, 0.4, -0.6, 0.2, 0.5, -0.3])
jref = joint_reference(fn=lambda t: (Q0 + 0.1 * np.sin(t[:, None]), 0.1 * np.cos(t[:, None]) + 0 * Q0,
                                     -0.1 * np.sin(t[:, None]) + 0 * Q0))
p0 = fkine(puma, Q0)[:3, 3]
tref = TaskReference(lambda t: (p0 + 0 * t[:, None], 0 * p0 + 0 * t[:, None], 0 * p0 + 0 * t[:, None]))
liu = load_zoo("planar2_liu")
QL = np.array([0.3, 1.2])
pl = fkine(liu, QL)[:3, 3]
lref = TaskReference(lambda t: (pl + 0 * t[:, None], 0 * pl + 0 * t[:, None], 0 * pl + 0 * t[:, None]))
for name in registered_controllers():
    fam = get_controller(name)
    if fam.__dict__.get("FUSED_LAW") is None:
        continue
    params = fam.Params() if name != "ilc_feedforward" else fam.Params(u=np.zeros((3, 1, 6)))
    if "liu2link" in fam.__dict__.get("FUSED_CLOSED_FORMS", ()):      # seed 002's task-space families
        robot, ref, q0 = liu, lref, QL
    else:
        robot, ref, q0 = puma, (tref if fam.__dict__["FUSED_REFERENCE"][0] == "x_d" else jref), Q0
    plant = RigidBodyPlant(robot) if fam.command_type == "torque" else KinematicPlant(robot, command=fam.command_type)
    step(f"fused {name}", lambda: simulate(robot, fam, params, ref, 0.01, q0=q0, plant=plant, fast=True,
                                           log_tool=False))
step("fused SoA n=6 (B=32)", lambda: simulate(puma, "computed_torque", None, jref, 0.01, q0=np.tile(Q0, (32, 1)),
                                               fast=True, log_tool=False))
step("fused SoA n=3 (B=32)", lambda: simulate(elbow, "computed_torque", None, joint_reference(
    fn=lambda t: (np.zeros((len(t), 3)),) * 3), 0.01, q0=np.zeros((32, 3)), fast=True, log_tool=False))
from armtrack.robot import dynamics as D, regressor as RG, ik
q = np.tile(Q0, (64, 1))
step("dynamics kernels", lambda: (D.rnea(puma, q, q, q, backend="numba"), D.forward_dynamics(puma, q, q, q, backend="numba"),
                                  D.mass_matrix(puma, q, backend="numba"), D.gravity_torque(puma, q, backend="numba")))
step("regressor kernel", lambda: RG.regressor(puma, q, q, q, backend="numba"))
ur5 = load_zoo("ur5")
step("IK kernel", lambda: ik.ik(ur5, fkine(ur5, np.zeros(6)), q0=np.zeros(6)))
out["total"] = time.perf_counter() - T0
print("RESULT " + json.dumps(out))
'''


def run(cache):
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", WORKLOAD], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        sys.exit(f"workload failed:\n{p.stderr[-3000:]}")
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("RESULT "))
    return json.loads(line[7:]), wall


def main():
    with tempfile.TemporaryDirectory(prefix="armtrack-numba-cache-") as cache:
        cold, wc = run(cache)
        warm, ww = run(cache)
    w = max(len(k) for k in cold)
    print(f"{'step':<{w}}  {'cold (s)':>9}  {'warm (s)':>9}")
    for k in cold:
        print(f"{k:<{w}}  {cold[k]:>9.2f}  {warm.get(k, float('nan')):>9.2f}")
    print(f"\nprocess wall: cold {wc:.1f} s (target <= 180 s), warm {ww:.1f} s")


if __name__ == "__main__":
    main()
