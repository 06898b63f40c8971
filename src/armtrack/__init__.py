"""armtrack: a workbench for trajectory tracking by serial robot manipulators.

The pipeline runs one way: robot model -> reference / target -> sensing ->
estimation -> control -> plant -> run log -> metrics, report, verification,
export.  Every numerical function takes a leading batch axis.
"""

__version__ = "0.1.0"

import os as _os

# Numba's OpenMP threading layer (the default where libgomp exists) keeps its
# worker threads spinning after each parallel region; on a 2-vCPU machine the
# spinning worker and the Python thread fight for the cores and every parallel
# call (a 512-step chunk of the fused loop, a particle-filter step) paid ~8 ms,
# B = 1 runs 7x slower than on one thread (measured: benchmarks/sim_families.py).
# Passive waiting costs a few microseconds per call instead.  A user's own
# setting wins; it must be set before libgomp starts, hence here.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from armtrack.errors import ArmtrackError, ModelError, SingularityError, UnreachableError  # noqa: E402,F401
