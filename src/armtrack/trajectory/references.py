"""Task- and joint-space references with analytic velocity and acceleration.

Every reference is a frozen dataclass with ``sample(t) -> Kinematics`` that is
vectorised over times ``t`` (T,) and returns position, velocity and
acceleration of shape (T, n) (n = 2 or 3 in task space, the number of joints
in joint space).  Units: s, m (or rad), m/s, m/s^2.

Seed equations implemented here:

* :class:`Helix` defaults to seed 003 eq. 9, ``R = (0.5 sin t, 0.5 cos t,
  0.5 + 0.05 t)`` (its eq. 10 is the derivative, checked in the tests).
* :class:`Circle.seed002` is seed 002 eq. 22, ``x = cos t, y = sin t``.  (The
  seed's text calls it "a circle with a radius of 1.0 and a center located
  at (1.0, 1.0)", which contradicts eq. 22; eq. 22 is implemented, the text's
  version is ``Circle(center=(1, 1), radius=1)``.)
* :class:`Circle.liu` is the textbook case ``x = 1 + 0.2 cos(pi t)``,
  ``y = 1 + 0.2 sin(pi t)``.

Splines (:class:`CubicSplineReference`, :class:`QuinticSplineReference`) pass
through waypoints in any space; :func:`load_csv` reads sampled references.
Outside the knot range a spline or CSV reference holds its end value with
zero velocity and acceleration.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = [
    "Kinematics",
    "Helix",
    "Circle",
    "Cosine",
    "CubicSplineReference",
    "QuinticSplineReference",
    "CsvReference",
    "load_csv",
    "as_times",
]


@dataclass(frozen=True, eq=False)
class Kinematics:
    """Position, velocity and acceleration sampled at times.

    Attributes
    ----------
    p, v, a : ndarray, shape (T, n) or (T, B, n)
        Position (m or rad), velocity (per s), acceleration (per s^2).
    """

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray


def as_times(t) -> np.ndarray:
    """Validate sample times: a finite 1-D float array (a scalar becomes (1,))."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if t.ndim != 1:
        raise InputError(f"times must be a 1-D array (T,), got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise InputError("times must be finite")
    return t


def _vec(x, n: int | None, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1 or (n is not None and a.shape[0] != n):
        want = f"({n},)" if n is not None else "(n,)"
        raise InputError(f"{name} must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be finite")
    a = a.copy()
    a.setflags(write=False)
    return a


def _scalar(x, name: str, positive=False, nonneg=False) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {x!r}") from None
    if not math.isfinite(v) or (positive and v <= 0) or (nonneg and v < 0):
        cond = "positive" if positive else ("non-negative" if nonneg else "finite")
        raise InputError(f"{name} must be {cond}, got {x!r}")
    return v


class _Path:
    """A path generator (not a controller reference, see :mod:`armtrack.reference`): ``path(t)`` is ``path.sample(t)``."""

    def __call__(self, t) -> Kinematics:
        return self.sample(t)


# ---------------------------------------------------------------- analytic


@dataclass(frozen=True, eq=False)
class Helix(_Path):
    """Helix about a vertical axis (seed 003 eq. 9 by default).

    ``x = cx + r sin(w t + phi)``, ``y = cy + r cos(w t + phi)``,
    ``z = z0 + vz t``.

    Parameters
    ----------
    radius : float
        r, m.
    omega : float
        w, rad/s.
    z0 : float
        Height at t = 0, m.
    vz : float
        Climb rate, m/s.
    center : (float, float)
        (cx, cy), m.
    phase : float
        phi, rad.
    """

    radius: float = 0.5
    omega: float = 1.0
    z0: float = 0.5
    vz: float = 0.05
    center: tuple[float, float] = (0.0, 0.0)
    phase: float = 0.0

    def __post_init__(self):
        for n in ("radius", "omega", "z0", "vz", "phase"):
            object.__setattr__(self, n, _scalar(getattr(self, n), n))
        object.__setattr__(self, "center", tuple(_vec(self.center, 2, "center")))

    dim = 3

    def sample(self, t) -> Kinematics:
        """Sample at times ``t`` (T,) s -> fields (T, 3)."""
        t = as_times(t)
        r, w = self.radius, self.omega
        th = w * t + self.phase
        s, c = np.sin(th), np.cos(th)
        one = np.ones_like(t)
        p = np.stack([self.center[0] + r * s, self.center[1] + r * c, self.z0 + self.vz * t], -1)
        v = np.stack([r * w * c, -r * w * s, self.vz * one], -1)
        a = np.stack([-r * w * w * s, -r * w * w * c, 0.0 * one], -1)
        return Kinematics(p, v, a)


@dataclass(frozen=True, eq=False)
class Circle(_Path):
    """Circle ``p = c + r cos(w t + phi) e1 + r sin(w t + phi) e2``.

    Parameters
    ----------
    center : array_like, shape (2,) or (3,)
        c, m.  Its length sets the dimension n.
    radius : float
        r, m.
    omega : float
        w, rad/s.
    phase : float
        phi, rad.
    e1, e2 : array_like, shape (n,), optional
        Orthonormal in-plane axes (default: the first two unit vectors).
    """

    center: tuple = (0.0, 0.0)
    radius: float = 1.0
    omega: float = 1.0
    phase: float = 0.0
    e1: tuple | None = None
    e2: tuple | None = None

    def __post_init__(self):
        c = _vec(self.center, None, "center")
        n = c.shape[0]
        if n not in (2, 3):
            raise InputError(f"center must have 2 or 3 entries, got {n}")
        e1 = np.eye(n)[0] if self.e1 is None else _vec(self.e1, n, "e1")
        e2 = np.eye(n)[1] if self.e2 is None else _vec(self.e2, n, "e2")
        if not (abs(e1 @ e1 - 1) < 1e-9 and abs(e2 @ e2 - 1) < 1e-9 and abs(e1 @ e2) < 1e-9):
            raise InputError("e1 and e2 must be orthonormal")
        object.__setattr__(self, "center", tuple(c))
        object.__setattr__(self, "e1", tuple(e1))
        object.__setattr__(self, "e2", tuple(e2))
        object.__setattr__(self, "radius", _scalar(self.radius, "radius", nonneg=True))
        object.__setattr__(self, "omega", _scalar(self.omega, "omega"))
        object.__setattr__(self, "phase", _scalar(self.phase, "phase"))

    @property
    def dim(self) -> int:
        return len(self.center)

    @classmethod
    def seed002(cls) -> "Circle":
        """Seed 002 eq. 22: ``x = cos t``, ``y = sin t``."""
        return cls((0.0, 0.0), 1.0, 1.0)

    @classmethod
    def liu(cls) -> "Circle":
        """Liu's textbook case: ``x = 1 + 0.2 cos(pi t)``, ``y = 1 + 0.2 sin(pi t)``."""
        return cls((1.0, 1.0), 0.2, math.pi)

    def sample(self, t) -> Kinematics:
        """Sample at times ``t`` (T,) s -> fields (T, n)."""
        t = as_times(t)
        r, w = self.radius, self.omega
        th = w * t + self.phase
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        e1, e2 = np.asarray(self.e1), np.asarray(self.e2)
        p = np.asarray(self.center) + r * (c * e1 + s * e2)
        v = r * w * (-s * e1 + c * e2)
        a = -r * w * w * (c * e1 + s * e2)
        return Kinematics(p, v, a)


@dataclass(frozen=True, eq=False)
class Cosine(_Path):
    """Per-coordinate cosine ``p_i = offset_i + A_i cos(w_i t + phi_i)``.

    Any space (joint angles in rad, task coordinates in m).

    Parameters
    ----------
    offset : array_like, shape (n,)
    amplitude : array_like, shape (n,) or scalar
    omega : array_like, shape (n,) or scalar
        rad/s.
    phase : array_like, shape (n,) or scalar
        rad.
    """

    offset: tuple = (0.0,)
    amplitude: tuple | float = 1.0
    omega: tuple | float = 1.0
    phase: tuple | float = 0.0

    def __post_init__(self):
        off = _vec(self.offset, None, "offset")
        n = off.shape[0]
        object.__setattr__(self, "offset", tuple(off))
        for name in ("amplitude", "omega", "phase"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.ndim == 0:
                a = np.full(n, float(a))
            object.__setattr__(self, name, tuple(_vec(a, n, name)))

    @property
    def dim(self) -> int:
        return len(self.offset)

    def sample(self, t) -> Kinematics:
        """Sample at times ``t`` (T,) s -> fields (T, n)."""
        t = as_times(t)[:, None]
        A, w = np.asarray(self.amplitude), np.asarray(self.omega)
        th = w * t + np.asarray(self.phase)
        c, s = np.cos(th), np.sin(th)
        return Kinematics(np.asarray(self.offset) + A * c, -A * w * s, -A * w * w * c)


# ---------------------------------------------------------------- splines


#: Smallest step between knot (or sample) times, s.
MIN_KNOT_STEP = 1e-9
#: Largest magnitude of a value in a reference CSV file (s, m, rad): as scenario files.
MAX_ABS = 1e9


def _knots(times, values, min_knots=2):
    t = np.asarray(times, dtype=float)
    y = np.asarray(values, dtype=float)
    if t.ndim != 1 or t.shape[0] < min_knots:
        raise InputError(f"times must be a 1-D array of at least {min_knots} knots, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise InputError("knot times must be finite")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise InputError(f"knot times must be strictly increasing (times[{i}] = {float(t[i])!r} <= times[{i - 1}] = {float(t[i - 1])!r})")
    bad = np.flatnonzero(np.diff(t) < MIN_KNOT_STEP)
    if bad.size:
        # Knots closer than this make the spline's derivatives overflow (~ 1 / h^3).
        i = int(bad[0]) + 1
        raise InputError(f"knot times must be at least {MIN_KNOT_STEP:g} s apart (times[{i}] - times[{i - 1}] = "
                         f"{float(t[i] - t[i - 1]):g} s)")
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2 or y.shape[0] != t.shape[0]:
        raise InputError(f"waypoints must have shape ({t.shape[0]}, n), got {np.shape(values)}")
    if not np.all(np.isfinite(y)):
        raise InputError("waypoints must be finite")
    t = t.copy()
    y = y.copy()
    t.setflags(write=False)
    y.setflags(write=False)
    return t, y


def _eval_held(spline, t0, t1, yend0, yend1, t) -> Kinematics:
    t = as_times(t)
    tc = np.clip(t, t0, t1)
    p = spline(tc)
    v = spline(tc, 1)
    a = spline(tc, 2)
    lo, hi = t < t0, t > t1
    if lo.any() or hi.any():
        p = np.where(lo[:, None], yend0, np.where(hi[:, None], yend1, p))
        out = (lo | hi)[:, None]
        v = np.where(out, 0.0, v)
        a = np.where(out, 0.0, a)
    return Kinematics(p, v, a)


@dataclass(frozen=True, eq=False)
class CubicSplineReference(_Path):
    """C2 cubic spline through waypoints (joint or task space).

    Parameters
    ----------
    times : array_like, shape (K,)
        Strictly increasing knot times, s (K >= 2).
    waypoints : array_like, shape (K, n) or (K,)
        Values at the knots.
    bc : str
        ``"clamped"`` (zero end velocities), ``"natural"`` (zero end
        accelerations) or ``"not-a-knot"``.
    """

    times: np.ndarray
    waypoints: np.ndarray
    bc: str = "clamped"
    _spline: object = field(init=False, repr=False)

    def __post_init__(self):
        t, y = _knots(self.times, self.waypoints)
        if self.bc not in ("clamped", "natural", "not-a-knot"):
            raise InputError(f"unknown spline boundary condition {self.bc!r}; valid: clamped, natural, not-a-knot")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "waypoints", y)
        from scipy.interpolate import CubicSpline      # lazy: 0.5 s of imports most runs never need
        object.__setattr__(self, "_spline", CubicSpline(t, y, axis=0, bc_type=self.bc))

    @property
    def dim(self) -> int:
        return self.waypoints.shape[1]

    def sample(self, t) -> Kinematics:
        """Sample at times ``t`` (T,) s -> fields (T, n)."""
        return _eval_held(self._spline, self.times[0], self.times[-1], self.waypoints[0], self.waypoints[-1], t)


@dataclass(frozen=True, eq=False)
class QuinticSplineReference(_Path):
    """C4 quintic B-spline interpolating waypoints, with end velocity and acceleration.

    Parameters
    ----------
    times : array_like, shape (K,)
        Strictly increasing knot times, s (K >= 2).
    waypoints : array_like, shape (K, n) or (K,)
    v0, vf : array_like, shape (n,) or scalar
        Velocities at the first and last knot (default 0).
    a0, af : array_like, shape (n,) or scalar
        Accelerations at the first and last knot (default 0).
    """

    times: np.ndarray
    waypoints: np.ndarray
    v0: object = 0.0
    vf: object = 0.0
    a0: object = 0.0
    af: object = 0.0
    _spline: object = field(init=False, repr=False)

    def __post_init__(self):
        t, y = _knots(self.times, self.waypoints)
        n = y.shape[1]
        ends = {}
        for name in ("v0", "vf", "a0", "af"):
            a = np.asarray(getattr(self, name), dtype=float)
            try:
                a = np.broadcast_to(a, (n,)).copy()
            except ValueError:
                raise InputError(f"{name} must be a scalar or have shape ({n},), got {a.shape}") from None
            if not np.all(np.isfinite(a)):
                raise InputError(f"{name} must be finite")
            ends[name] = a
            object.__setattr__(self, name, a)
        bc = ([(1, ends["v0"]), (2, ends["a0"])], [(1, ends["vf"]), (2, ends["af"])])
        from scipy.interpolate import make_interp_spline
        sp = make_interp_spline(t, y, k=5, bc_type=bc, axis=0)
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "waypoints", y)
        object.__setattr__(self, "_spline", sp)

    @property
    def dim(self) -> int:
        return self.waypoints.shape[1]

    def sample(self, t) -> Kinematics:
        """Sample at times ``t`` (T,) s -> fields (T, n).

        Outside the knot range the end value is held (velocity and
        acceleration zero, which is continuous with the default end
        conditions).
        """
        return _eval_held(self._spline, self.times[0], self.times[-1], self.waypoints[0], self.waypoints[-1], t)


# ---------------------------------------------------------------- CSV


@dataclass(frozen=True, eq=False)
class CsvReference(_Path):
    """A sampled reference (time + values), interpolated.

    Build it with :func:`load_csv` (or directly from arrays).

    Parameters
    ----------
    times : array_like, shape (K,)
        Strictly increasing sample times, s.
    values : array_like, shape (K, n)
    interpolation : str
        ``"cubic"`` (C2 not-a-knot cubic spline; velocity and acceleration
        from its derivatives) or ``"linear"`` (piecewise-constant velocity,
        zero acceleration).
    columns : tuple of str
        Value column names (from the header, else ``"q0", "q1", ...``).
    source : str, optional
        File it came from.
    """

    times: np.ndarray
    values: np.ndarray
    interpolation: str = "cubic"
    columns: tuple = ()
    source: str | None = None
    _spline: object = field(init=False, repr=False)

    def __post_init__(self):
        t, y = _knots(self.times, self.values)
        from scipy.interpolate import CubicSpline, make_interp_spline
        if self.interpolation == "cubic":
            sp = CubicSpline(t, y, axis=0, bc_type="not-a-knot")
        elif self.interpolation == "linear":
            sp = make_interp_spline(t, y, k=1, axis=0)
        else:
            raise InputError(f"unknown interpolation {self.interpolation!r}; valid: cubic, linear", file=self.source)
        cols = tuple(self.columns) or tuple(f"q{i}" for i in range(y.shape[1]))
        if len(cols) != y.shape[1]:
            raise InputError(f"{len(cols)} column names for {y.shape[1]} value columns", file=self.source)
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "values", y)
        object.__setattr__(self, "columns", cols)
        object.__setattr__(self, "_spline", sp)

    @property
    def dim(self) -> int:
        return self.values.shape[1]

    @classmethod
    def from_file(cls, path, interpolation: str = "cubic") -> "CsvReference":
        """Same as :func:`load_csv`."""
        return load_csv(path, interpolation)

    def sample(self, t) -> Kinematics:
        """Sample at times ``t`` (T,) s -> fields (T, n)."""
        if self.interpolation == "linear":
            # a degree-1 B-spline has no second derivative; it is zero a.e.
            t = as_times(t)
            tc = np.clip(t, self.times[0], self.times[-1])
            p = self._spline(tc)
            v = self._spline(tc, 1)
            out = ((t < self.times[0]) | (t > self.times[-1]))[:, None]
            return Kinematics(p, np.where(out, 0.0, v), np.zeros_like(p))
        return _eval_held(self._spline, self.times[0], self.times[-1], self.values[0], self.values[-1], t)


def _parse_float(s: str):
    try:
        return float(s)
    except ValueError:
        return None


def load_csv(path, interpolation: str = "cubic") -> CsvReference:
    """Read a reference from a CSV file.

    Format: comma-separated, first column time in s, then one column per
    coordinate; an optional header row (all fields non-numeric) names the
    columns; blank lines and lines starting with ``#`` are skipped.

    Parameters
    ----------
    path : str or Path
    interpolation : str
        ``"cubic"`` or ``"linear"`` (see :class:`CsvReference`).

    Returns
    -------
    CsvReference

    Raises
    ------
    InputError
        With the file and the line (and column) at fault: missing file,
        directory, not UTF-8, no data, fewer than two columns or rows,
        ragged rows, non-numeric fields, NaN/inf values, times that do not
        strictly increase.
    """
    p = Path(path)
    f = str(path)
    from ..fileio import path_kind
    kind = path_kind(p)                 # a name the OS refuses (too long, NUL) is an InputError
    if kind is None:
        raise InputError("file not found", file=f)
    if kind != "file":
        raise InputError("expected a CSV file, got a directory", file=f)
    try:
        text = p.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError("expected UTF-8 text", file=f) from None
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", file=f) from None
    rows = []
    for lineno, rec in enumerate(csv.reader(io.StringIO(text)), start=1):
        fields = [x.strip() for x in rec]
        if not fields or all(x == "" for x in fields) or fields[0].startswith("#"):
            continue
        rows.append((lineno, fields))
    if not rows:
        raise InputError("the file is empty (expected rows of: time, value, ...)", file=f)
    header = None
    if all(_parse_float(x) is None for x in rows[0][1]):
        header = rows[0][1]
        rows = rows[1:]
        if not rows:
            raise InputError("the file has a header but no data rows", file=f)
    ncol = len(header) if header is not None else len(rows[0][1])
    if ncol < 2:
        raise InputError(f"expected a time column and at least one value column, got {ncol} column", file=f)
    data = np.empty((len(rows), ncol))
    for i, (lineno, fields) in enumerate(rows):
        if len(fields) != ncol:
            raise InputError(f"expected {ncol} fields, got {len(fields)}", file=f, path=f"line {lineno}")
        for j, x in enumerate(fields):
            v = _parse_float(x)
            name = header[j] if header is not None else ("time" if j == 0 else f"column {j + 1}")
            if v is None:
                raise InputError(f"expected a number in column {j + 1} ({name}), got {x!r}", file=f, path=f"line {lineno}")
            if not math.isfinite(v):
                raise InputError(f"column {j + 1} ({name}) is {x!r}; NaN and inf are not allowed", file=f, path=f"line {lineno}")
            if abs(v) > MAX_ABS:
                raise InputError(f"column {j + 1} ({name}) is {x!r}; expected a magnitude <= {MAX_ABS:g}", file=f,
                                 path=f"line {lineno}")
            data[i, j] = v
    if data.shape[0] < 2:
        raise InputError("need at least 2 samples to interpolate a reference", file=f)
    dt = np.diff(data[:, 0])
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise InputError(
            f"time must strictly increase, but t = {float(data[i, 0])!r} follows t = {float(data[i - 1, 0])!r}",
            file=f,
            path=f"line {rows[i][0]}",
        )
    bad = np.flatnonzero(dt < MIN_KNOT_STEP)
    if bad.size:
        i = int(bad[0]) + 1
        raise InputError(f"samples must be at least {MIN_KNOT_STEP:g} s apart, but t = {float(data[i, 0])!r} follows "
                         f"t = {float(data[i - 1, 0])!r}", file=f, path=f"line {rows[i][0]}")
    cols = tuple(header[1:]) if header is not None else ()
    return CsvReference(data[:, 0], data[:, 1:], interpolation, cols, f)
