"""Suite-wide settings.

Skips are reported (``-rs`` in pyproject's addopts).  With
``ARMTRACK_STRICT_SKIPS=1`` (set by ``.ci/run``) a skip whose reason matches
none of :data:`ALLOWED_SKIPS` fails the run: in CI the browser (Chromium),
Dask, URDF and peer-library tests must run, never skip silently.
"""

from __future__ import annotations

import os
import re

import pytest

#: Reasons a test may skip in CI, as regular expressions matched against the
#: skip message.  Keep this list short and say why each one is allowed.
ALLOWED_SKIPS: tuple[str, ...] = ()


#: Test modules that compare two code paths (batch against loop, Numba against
#: NumPy, fused loop against reference, batch against single episodes).  Their
#: tests get the ``two_paths`` marker, which ``.ci/run`` re-runs on a simulated
#: AVX2-only CPU; a test elsewhere can carry the marker itself.
TWO_PATH_MODULES = (
    "tests/robot/test_kinematics.py",
    "tests/robot/test_dynamics.py",
    "tests/robot/test_ik.py",
    "tests/sim/test_simulator.py",
    "tests/sim/test_fast_soa.py",
    "tests/estimation/test_numba_kernel.py",
    "tests/estimation/test_estimator_conformance.py",
    "tests/estimation/test_resampling.py",
    "tests/sensing/test_likelihood_numba.py",
    "tests/sensing/test_camera.py",
    "tests/control/test_conformance.py",
    "tests/experiments/test_tracking.py",
)


def pytest_collection_modifyitems(config, items):
    for item in items:
        path = item.nodeid.split("::", 1)[0]
        if path in TWO_PATH_MODULES:
            item.add_marker(pytest.mark.two_paths)


def _strict() -> bool:
    return os.environ.get("ARMTRACK_STRICT_SKIPS", "") not in ("", "0")


def pytest_sessionfinish(session, exitstatus):
    if not _strict():
        return
    tr = session.config.pluginmanager.get_plugin("terminalreporter")
    if tr is None:
        return
    bad = []
    for rep in tr.stats.get("skipped", []):
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        if not any(re.search(p, reason) for p in ALLOWED_SKIPS):
            bad.append(f"{rep.nodeid}: {reason}")
    if bad:
        tr.write_sep("=", "skips not allowed in CI (ARMTRACK_STRICT_SKIPS=1)", red=True)
        for b in bad:
            tr.write_line(b)
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
