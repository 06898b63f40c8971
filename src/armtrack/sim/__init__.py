"""armtrack.sim: plants, integrators, the multi-rate loop, disturbances and RunLog.

The names a scenario file uses are the keys of three registries:
:data:`PLANTS` (``[plant] type``), :data:`INTEGRATORS` (``[plant] integrator``)
and :data:`DISTURBANCES` (``[[disturbances]] type``, with the fields each takes).
"""

from armtrack.sim.disturbances import DISTURBANCES, ForceImpulse, ForceStep, PayloadStep, TorqueNoise
from armtrack.sim.integrators import INTEGRATORS, euler, rk4, semi_implicit_euler
from armtrack.sim.plants import PLANTS, KinematicPlant, PlantEnv, RigidBodyPlant
from armtrack.reference import JointReference, constant_reference, joint_reference
from armtrack.sim.runlog import RunLog
from armtrack.sim.simulator import episode_seeds, mechanical_energy, simulate

__all__ = ["simulate", "RunLog", "RigidBodyPlant", "KinematicPlant", "PlantEnv", "rk4", "euler",
           "semi_implicit_euler", "PayloadStep", "ForceStep", "ForceImpulse", "TorqueNoise",
           "JointReference", "joint_reference", "constant_reference", "mechanical_energy",
           "episode_seeds", "PLANTS", "INTEGRATORS", "DISTURBANCES"]
