"""Typed errors.  Every user-facing failure is one of these, so the CLI can
print one clear line and exit with status 2 instead of a traceback."""

from __future__ import annotations

import re


def _short(s, limit: int = 200) -> str:
    """A file name or field for a one-line message, shortened in the middle when very long."""
    s = str(s)
    return s if len(s) <= limit else f"{s[:limit // 2]}...({len(s)} characters)...{s[-limit // 2:]}"


def _one_line(s: str) -> str:
    """The CLI prints one line per error: line breaks (NumPy prints long arrays over several) become spaces."""
    return re.sub(r"\s*[\r\n]+\s*", " ", s)


class ArmtrackError(Exception):
    """Base class of every armtrack error that the CLI reports to a user."""


class InputError(ArmtrackError):
    """A file or argument is malformed.

    Parameters
    ----------
    message : str
        What was expected.
    file : str, optional
        The file that holds the bad value.
    path : str, optional
        Where inside the file, e.g. ``links[2].mass`` (a TOML path).
    """

    def __init__(self, message: str, file: str | None = None, path: str | None = None):
        self.file = file
        self.path = path
        self.detail = message
        where = ""
        if file:
            where += f"{_short(file)}: "
        if path:
            where += f"{_short(path)}: "
        # A value quoted from a file can be thousands of characters long: keep the line readable.
        super().__init__(_one_line(where + _short(message, 600)))


class ModelError(InputError):
    """A robot model is invalid (bad link, inertia, limit, ...)."""


class NumericalError(ArmtrackError):
    """Numerical trouble, reported with the time and state where it happened."""

    def __init__(self, message: str, t: float | None = None, state=None):
        self.t = t
        self.state = state
        msg = _one_line(message)
        if t is not None:
            msg += f" (at t = {t:.6g} s)"
        super().__init__(msg)


class SingularityError(NumericalError):
    """A Jacobian is (near) singular where an inverse was required."""


class UnreachableError(NumericalError):
    """A target lies outside the workspace."""


class DivergenceError(NumericalError):
    """A simulation produced NaN/inf or runaway energy."""
