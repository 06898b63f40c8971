"""Generic CSV: ``t, q1, ..., qn`` in s and rad (m for prismatic joints), exact float round trip."""

from __future__ import annotations

from armtrack.export._common import check_traj
from armtrack.robot.model import Robot
from armtrack.verify.trajectory_io import joint_csv_text

__all__ = ["to_csv", "SUFFIX"]

SUFFIX = ".csv"


def to_csv(robot: Robot, t, q, *, name: str = "", header: str = "") -> str:
    """CSV text with ``#`` comment lines from ``header`` (see the module docstring)."""
    t, q = check_traj(robot, t, q, language="CSV")
    return joint_csv_text(t, q, header_comment=header)
