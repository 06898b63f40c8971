"""Moving targets in the robot base frame, vectorised over time and batchable.

Deterministic targets (``sample(t) -> Kinematics``) accept batched
parameters: every vector parameter may be (3,) or (B, 3), every scalar ()
or (B,).  If any parameter is batched the fields are (T, B, 3), else (T, 3).
Random targets (``simulate(t, rng, batch=None) -> Kinematics``) draw from an
explicit generator (or one generator per episode) and give (T, 3) without a
batch and (T, B, 3) with one.

Seed 000 (Zhao 2022) says only that the AUBO i5's target "moves in the
plane space relative to the base frame" and that "the actual motion
trajectory ... is a cosine curve" (its Fig. 6); the paper prints no
equation, and the figure's axis labels and ticks are garbled in the text we
have (ticks -2..6, a "y/mm" label).  :class:`CosineTarget` therefore
implements the principled version: a point sweeping at constant speed along
one in-plane axis while its offset along the other axis is a cosine of time,

    p(t) = origin + v t e1 + A cos(w t + phi) e2,      e1 _|_ e2, both unit,

with defaults chosen to stay inside the AUBO i5's reach and the default
stereo rig's view: a horizontal plane z = 0.2 m of the base frame, sweep
along +y from y = -0.25 m at 0.05 m/s, cosine along +x about x = 0.45 m
with A = 0.1 m and a 5 s period.

:class:`ManoeuvreTarget` moves in the same plane but with sudden
manoeuvres (constant velocity, an instant turn, a dead stop), the classic
test of how fast a tracker recovers from a model mismatch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
import numpy as np

from ..errors import InputError
from .references import Kinematics, as_times

__all__ = [
    "CosineTarget",
    "HelixTarget",
    "Figure8Target",
    "LissajousTarget",
    "ManoeuvreTarget",
    "SingerTarget",
    "RandomJerkTarget",
    "van_loan",
]


# ---------------------------------------------------------------- batched params


def _batch_of(fields: dict[str, tuple[object, int]]) -> tuple[dict[str, np.ndarray], int | None]:
    """Arrays shaped for ``t`` of shape (T, 1, 1): scalars -> (1, B', 1), vectors -> (1, B', 3)."""
    B = None
    out = {}
    for name, (x, k) in fields.items():
        a = np.asarray(x, dtype=float)
        nb = a.ndim - (0 if k == 0 else 1)
        if nb not in (0, 1) or (k and a.shape[-1] != k):
            want = "() or (B,)" if k == 0 else f"({k},) or (B, {k})"
            raise InputError(f"{name} must have shape {want}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise InputError(f"{name} must be finite")
        if nb == 1:
            if B is not None and a.shape[0] != B:
                raise InputError(f"batched parameters disagree on B: {name} has {a.shape[0]}, expected {B}")
            B = a.shape[0]
        if k == 0:
            a = a.reshape(1, -1, 1)
        else:
            a = a.reshape(1, -1, k)
        out[name] = a
    return out, B


def _unit_axes(e1, e2, names=("e1", "e2")):
    """Check orthonormality of (B', 3) axis rows."""
    n1 = np.linalg.norm(e1, axis=-1)
    n2 = np.linalg.norm(e2, axis=-1)
    if np.any(np.abs(n1 - 1) > 1e-9) or np.any(np.abs(n2 - 1) > 1e-9):
        raise InputError(f"{names[0]} and {names[1]} must be unit vectors")
    if np.any(np.abs(np.sum(e1 * e2, axis=-1)) > 1e-9):
        raise InputError(f"{names[0]} and {names[1]} must be orthogonal")


def _finish(p, v, a, B) -> Kinematics:
    T = p.shape[0]
    shape = (T, B if B is not None else 1, 3)
    p, v, a = (np.broadcast_to(x, shape).copy() for x in (p, v, a))
    if B is None:
        p, v, a = p[:, 0], v[:, 0], a[:, 0]
    return Kinematics(p, v, a)


class _Target:
    def __call__(self, t) -> Kinematics:
        return self.sample(t)


# ---------------------------------------------------------------- deterministic


@dataclass(frozen=True, eq=False)
class CosineTarget(_Target):
    """Seed 000's planar cosine target, ``p = origin + v t e1 + A cos(w t + phi) e2``.

    Parameters
    ----------
    origin : array_like, shape (3,) or (B, 3)
        Position of the curve's axis at t = 0 (the cosine oscillates about
        it), m.
    speed : float or (B,)
        v, sweep speed along ``e1``, m/s.
    amplitude : float or (B,)
        A, m.
    omega : float or (B,)
        w, rad/s.
    phase : float or (B,)
        phi, rad.
    e1, e2 : array_like, shape (3,) or (B, 3)
        Orthonormal in-plane axes in the base frame (sweep, oscillation).
    """

    origin: object = (0.45, -0.25, 0.2)
    speed: object = 0.05
    amplitude: object = 0.1
    omega: object = 2.0 * math.pi / 5.0
    phase: object = 0.0
    e1: object = (0.0, 1.0, 0.0)
    e2: object = (1.0, 0.0, 0.0)

    def __post_init__(self):
        prm, _ = self._params()
        _unit_axes(prm["e1"], prm["e2"])

    def _params(self):
        return _batch_of(
            {
                "origin": (self.origin, 3),
                "speed": (self.speed, 0),
                "amplitude": (self.amplitude, 0),
                "omega": (self.omega, 0),
                "phase": (self.phase, 0),
                "e1": (self.e1, 3),
                "e2": (self.e2, 3),
            }
        )

    def sample(self, t) -> Kinematics:
        """Sample at ``t`` (T,) s -> fields (T, 3) or (T, B, 3)."""
        q, B = self._params()
        t = as_times(t)[:, None, None]
        A, w = q["amplitude"], q["omega"]
        th = w * t + q["phase"]
        c, s = np.cos(th), np.sin(th)
        p = q["origin"] + q["speed"] * t * q["e1"] + A * c * q["e2"]
        v = q["speed"] * q["e1"] - A * w * s * q["e2"]
        a = -A * w * w * c * q["e2"] + 0.0 * t
        return _finish(p, v, a, B)


@dataclass(frozen=True, eq=False)
class HelixTarget(_Target):
    """Helix about a vertical line, ``p = c + r (cos th, sin th, 0) + (0, 0, vz t)``.

    ``th = w t + phi``.

    Parameters
    ----------
    center : array_like, shape (3,) or (B, 3)
        Centre at t = 0, m.
    radius, omega, vz, phase : float or (B,)
        m, rad/s, m/s, rad.
    """

    center: object = (0.45, 0.0, 0.15)
    radius: object = 0.1
    omega: object = 1.0
    vz: object = 0.02
    phase: object = 0.0

    def __post_init__(self):
        self._params()

    def _params(self):
        return _batch_of(
            {
                "center": (self.center, 3),
                "radius": (self.radius, 0),
                "omega": (self.omega, 0),
                "vz": (self.vz, 0),
                "phase": (self.phase, 0),
            }
        )

    def sample(self, t) -> Kinematics:
        """Sample at ``t`` (T,) s -> fields (T, 3) or (T, B, 3)."""
        q, B = self._params()
        t = as_times(t)[:, None, None]
        r, w, vz = q["radius"], q["omega"], q["vz"]
        th = w * t + q["phase"]
        c, s = np.cos(th), np.sin(th)
        ex, ey, ez = np.eye(3)
        p = q["center"] + r * (c * ex + s * ey) + vz * t * ez
        v = r * w * (-s * ex + c * ey) + vz * ez
        a = -r * w * w * (c * ex + s * ey)
        return _finish(p, v, a, B)


@dataclass(frozen=True, eq=False)
class Figure8Target(_Target):
    """Figure-8 (lemniscate of Gerono) in a plane.

    ``p = c + A sin(w t) e1 + (A / 2) sin(2 w t) e2``.

    Parameters
    ----------
    center : array_like, shape (3,) or (B, 3)
        m.
    amplitude : float or (B,)
        Half-width A along ``e1``, m.
    omega : float or (B,)
        rad/s (one figure-8 per ``2 pi / w``).
    e1, e2 : array_like, shape (3,) or (B, 3)
        Orthonormal in-plane axes (default: a vertical plane facing +x).
    """

    center: object = (0.45, 0.0, 0.3)
    amplitude: object = 0.15
    omega: object = 0.5
    e1: object = (0.0, 1.0, 0.0)
    e2: object = (0.0, 0.0, 1.0)

    def __post_init__(self):
        q, _ = self._params()
        _unit_axes(q["e1"], q["e2"])

    def _params(self):
        return _batch_of(
            {
                "center": (self.center, 3),
                "amplitude": (self.amplitude, 0),
                "omega": (self.omega, 0),
                "e1": (self.e1, 3),
                "e2": (self.e2, 3),
            }
        )

    def sample(self, t) -> Kinematics:
        """Sample at ``t`` (T,) s -> fields (T, 3) or (T, B, 3)."""
        q, B = self._params()
        t = as_times(t)[:, None, None]
        A, w, e1, e2 = q["amplitude"], q["omega"], q["e1"], q["e2"]
        s1, c1 = np.sin(w * t), np.cos(w * t)
        s2, c2 = np.sin(2 * w * t), np.cos(2 * w * t)
        p = q["center"] + A * s1 * e1 + 0.5 * A * s2 * e2
        v = A * w * c1 * e1 + A * w * c2 * e2
        a = -A * w * w * s1 * e1 - 2.0 * A * w * w * s2 * e2
        return _finish(p, v, a, B)


@dataclass(frozen=True, eq=False)
class LissajousTarget(_Target):
    """Lissajous curve, ``p_i = c_i + A_i sin(w_i t + phi_i)`` per base axis.

    Parameters
    ----------
    center : array_like, shape (3,) or (B, 3)
        m.
    amplitude : array_like, shape (3,) or (B, 3)
        m.
    omega : array_like, shape (3,) or (B, 3)
        rad/s.
    phase : array_like, shape (3,) or (B, 3)
        rad.
    """

    center: object = (0.45, 0.0, 0.3)
    amplitude: object = (0.05, 0.15, 0.1)
    omega: object = (0.6, 0.9, 1.2)
    phase: object = (0.0, math.pi / 2, 0.0)

    def __post_init__(self):
        self._params()

    def _params(self):
        return _batch_of(
            {
                "center": (self.center, 3),
                "amplitude": (self.amplitude, 3),
                "omega": (self.omega, 3),
                "phase": (self.phase, 3),
            }
        )

    def sample(self, t) -> Kinematics:
        """Sample at ``t`` (T,) s -> fields (T, 3) or (T, B, 3)."""
        q, B = self._params()
        t = as_times(t)[:, None, None]
        A, w = q["amplitude"], q["omega"]
        th = w * t + q["phase"]
        s, c = np.sin(th), np.cos(th)
        return _finish(q["center"] + A * s, A * w * c, -A * w * w * s, B)


@dataclass(frozen=True, eq=False)
class ManoeuvreTarget(_Target):
    """Piecewise constant-velocity target: cruise, instant turn, dead stop.

    ::

        p(t) = p0 + v0 t                              t <  t_turn
             = p_turn + v1 (t - t_turn)               t_turn <= t < t_stop
             = p_turn + v1 (t_stop - t_turn)          t >= t_stop

    with ``p_turn = p0 + v0 t_turn`` and ``v1 = R(normal, turn_deg) v0``,
    ``v0`` rotated right-handedly about ``normal`` (Rodrigues).  ``p`` is
    continuous and ``v`` piecewise constant; at a switching instant ``v`` is
    the value after the switch (right-continuous).  The acceleration is zero
    except for Dirac impulses ``(v1 - v0) delta(t - t_turn)`` and
    ``-v1 delta(t - t_stop)``, which a sampled trajectory cannot carry:
    ``a`` is reported as 0 everywhere.  Before ``t = 0`` the first segment is
    extended backwards.

    The defaults start where :class:`CosineTarget`'s defaults start,
    (0.55, -0.25, 0.2) m, in the AUBO i5's reach and the default stereo
    rig's view, cruise along +y at 0.05 m/s (the cosine target's sweep),
    turn by +90 deg about +z at 3.5 s (to -x, towards the robot, which
    stays inside the cosine target's x range [0.35, 0.55] m) and stop at
    6.5 s at (0.40, -0.075, 0.2) m.

    Parameters
    ----------
    p0 : array_like, shape (3,) or (B, 3)
        Position at t = 0, m.
    v0 : array_like, shape (3,) or (B, 3)
        Velocity before the turn, m/s.
    t_turn : float or (B,)
        Instant of the turn, s (>= 0).
    turn_deg : float or (B,)
        Turn angle about ``normal``, degrees (positive: counter-clockwise
        seen from the tip of ``normal``).
    t_stop : float or (B,)
        Instant of the stop, s (> ``t_turn``).
    normal : array_like, shape (3,) or (B, 3)
        Unit axis of the turn, base frame (+z: a turn within the
        horizontal plane).
    """

    p0: object = (0.55, -0.25, 0.2)
    v0: object = (0.0, 0.05, 0.0)
    t_turn: object = 3.5
    turn_deg: object = 90.0
    t_stop: object = 6.5
    normal: object = (0.0, 0.0, 1.0)

    def __post_init__(self):
        q, _ = self._params()
        if np.any(q["t_turn"] < 0):
            raise InputError(f"t_turn must be >= 0 s, got {self.t_turn!r}")
        if np.any(q["t_stop"] <= q["t_turn"]):
            raise InputError(f"t_stop must be later than t_turn, got t_stop={self.t_stop!r}, t_turn={self.t_turn!r}")
        if np.any(np.abs(np.linalg.norm(q["normal"], axis=-1) - 1) > 1e-9):
            raise InputError(f"normal must be a unit vector, got {self.normal!r}")

    def _params(self):
        return _batch_of(
            {
                "p0": (self.p0, 3),
                "v0": (self.v0, 3),
                "t_turn": (self.t_turn, 0),
                "turn_deg": (self.turn_deg, 0),
                "t_stop": (self.t_stop, 0),
                "normal": (self.normal, 3),
            }
        )

    def velocities(self) -> tuple[np.ndarray, np.ndarray]:
        """Velocities before and after the turn, m/s.

        Returns
        -------
        v0, v1 : ndarray, shape (3,) or (B, 3)
        """
        q, B = self._params()
        v0, v1 = q["v0"][0], self._turned(q)[0]
        v0, v1 = (np.broadcast_to(x, (B if B is not None else 1, 3)).copy() for x in (v0, v1))
        return (v0, v1) if B is not None else (v0[0], v1[0])

    @staticmethod
    def _turned(q) -> np.ndarray:
        th = np.deg2rad(q["turn_deg"])
        n, v = q["normal"], q["v0"]
        c, s = np.cos(th), np.sin(th)
        return v * c + np.cross(n, v) * s + n * np.sum(n * v, axis=-1, keepdims=True) * (1.0 - c)

    def sample(self, t) -> Kinematics:
        """Sample at ``t`` (T,) s -> fields (T, 3) or (T, B, 3); ``a`` is 0 (see class notes)."""
        q, B = self._params()
        t = as_times(t)[:, None, None]
        t1, t2, v0 = q["t_turn"], q["t_stop"], q["v0"]
        v1 = self._turned(q)
        p_turn = q["p0"] + v0 * t1
        before, after = t < t1, t >= t2
        tau = np.clip(t, t1, t2) - t1  # time spent on the second leg
        p = np.where(before, q["p0"] + v0 * t, p_turn + v1 * tau)
        v = np.where(before, v0, np.where(after, 0.0, v1))
        return _finish(p, v, 0.0 * p, B)


# ---------------------------------------------------------------- random


def van_loan(A: np.ndarray, G: np.ndarray, qc: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of ``dx = A x dt + G dW`` with ``E[dW^2] = qc dt``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    G : ndarray, shape (n,)
    qc : float
        Spectral density of the driving white noise.
    dt : float
        s.

    Returns
    -------
    F : ndarray, shape (n, n)
    Q : ndarray, shape (n, n)
        ``int_0^dt e^{A s} G qc G^T e^{A^T s} ds``.
    """
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = qc * np.outer(G, G)
    M[n:, n:] = A.T
    import scipy.linalg                                 # lazy (import cost)
    E = scipy.linalg.expm(M * dt)
    F = E[n:, n:].T
    Q = F @ E[:n, n:]
    return F, 0.5 * (Q + Q.T)


def _sqrt_psd(Q):
    # The unique symmetric root: the same draws map to the same path on every CPU.
    from armtrack._linalg import psd_sqrt
    return psd_sqrt(Q)


def _gauss_markov(A, qc, x0, t, rng, batch) -> Kinematics:
    """Exact sampling of a per-axis 3-state (p, v, a) linear SDE on the grid ``t``."""
    t = as_times(t)
    T = t.shape[0]
    if T > 1 and np.any(np.diff(t) <= 0):
        raise InputError("times of a random target must strictly increase")
    if batch is None and isinstance(rng, (list, tuple)):
        batch = len(rng)
    if batch is None and x0.ndim == 3:
        batch = x0.shape[0]
    if x0.ndim == 3 and batch is not None and x0.shape[0] != int(batch):
        raise InputError(f"initial state has batch {x0.shape[0]} but batch is {batch}")
    B = 1 if batch is None else int(batch)
    if B < 1:
        raise InputError(f"batch must be >= 1, got {batch!r}")
    shape = (T - 1, 3, 3)  # step, axis, order
    if isinstance(rng, np.random.Generator):
        e = rng.standard_normal((T - 1, B, 3, 3))
    elif isinstance(rng, (list, tuple)) and all(isinstance(g, np.random.Generator) for g in rng):
        if len(rng) != B:
            raise InputError(f"got {len(rng)} per-episode generators for a batch of {B}")
        e = np.stack([g.standard_normal(shape) for g in rng], axis=1)
    else:
        raise InputError(
            "rng must be a numpy.random.Generator or a list of B Generators "
            f"(got {type(rng).__name__}); the global np.random is never used"
        )
    G = np.array([0.0, 0.0, 1.0])
    x = np.empty((T, B, 3, 3))  # (time, episode, axis, order)
    x[0] = np.broadcast_to(x0, (B, 3, 3))
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    for k in range(T - 1):
        dt = float(t[k + 1] - t[k])
        key = round(dt, 12)
        if key not in cache:
            F, Q = van_loan(A, G, qc, dt)
            cache[key] = (F, _sqrt_psd(Q))
        F, S = cache[key]
        x[k + 1] = x[k] @ F.T + e[k] @ S.T
    p, v, a = x[..., 0], x[..., 1], x[..., 2]
    if batch is None:
        p, v, a = p[:, 0], v[:, 0], a[:, 0]
    return Kinematics(p.copy(), v.copy(), a.copy())


def _x0(p0, v0, a0):
    out = []
    for name, x in (("p0", p0), ("v0", v0), ("a0", a0)):
        arr = np.asarray(x, dtype=float)
        if arr.shape not in ((3,),) and not (arr.ndim == 2 and arr.shape[1] == 3):
            raise InputError(f"{name} must have shape (3,) or (B, 3), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{name} must be finite")
        out.append(arr)
    try:
        return np.stack(np.broadcast_arrays(*out), axis=-1)  # (..., axis, order)
    except ValueError:
        raise InputError("p0, v0, a0 do not broadcast to a common batch") from None


@dataclass(frozen=True, eq=False)
class SingerTarget:
    """Randomly manoeuvring target, Singer model (per base axis).

    Acceleration is a first-order Gauss-Markov process,
    ``da = -a / tau dt + sqrt(2 sigma_a^2 / tau) dW``, so its stationary
    standard deviation is ``sigma_a``; sampled exactly on any time grid
    (van Loan discretisation).

    Parameters
    ----------
    tau : float
        Manoeuvre time constant, s.
    sigma_a : float
        Stationary acceleration standard deviation, m/s^2.
    p0, v0, a0 : array_like, shape (3,) or (B, 3)
        State at ``t[0]``, m, m/s, m/s^2.
    """

    tau: float = 2.0
    sigma_a: float = 0.05
    p0: object = (0.45, 0.0, 0.3)
    v0: object = (0.0, 0.0, 0.0)
    a0: object = (0.0, 0.0, 0.0)

    def __post_init__(self):
        for n in ("tau", "sigma_a"):
            v = float(getattr(self, n))
            if not math.isfinite(v) or v < 0 or (n == "tau" and v == 0):
                raise InputError(f"{n} must be {'positive' if n == 'tau' else 'non-negative'}, got {getattr(self, n)!r}")
            object.__setattr__(self, n, v)
        _x0(self.p0, self.v0, self.a0)

    def simulate(self, t, rng, batch: int | None = None) -> Kinematics:
        """Sample one trajectory per episode.

        Parameters
        ----------
        t : array_like, shape (T,)
            Strictly increasing times, s; the state at ``t[0]`` is ``p0, v0, a0``.
        rng : numpy.random.Generator or sequence of B Generators
        batch : int, optional
            B (inferred from a generator list).

        Returns
        -------
        Kinematics
            Fields (T, 3), or (T, B, 3) when ``batch`` is given.
        """
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / self.tau]])
        return _gauss_markov(A, 2.0 * self.sigma_a**2 / self.tau, _x0(self.p0, self.v0, self.a0), t, rng, batch)


@dataclass(frozen=True, eq=False)
class RandomJerkTarget:
    """Constant-acceleration target with random (white-noise) jerk, per axis.

    ``d^3 p / dt^3 = j(t)``, ``j`` white with spectral density ``q``
    (m^2 s^-5); sampled exactly (the continuous white-noise-jerk model that
    :func:`armtrack.estimation.constant_acceleration` discretises).

    Parameters
    ----------
    q : float
        Jerk spectral density, m^2 s^-5.
    p0, v0, a0 : array_like, shape (3,) or (B, 3)
        State at ``t[0]``.
    """

    q: float = 0.01
    p0: object = (0.45, 0.0, 0.3)
    v0: object = (0.0, 0.0, 0.0)
    a0: object = (0.0, 0.0, 0.0)

    def __post_init__(self):
        v = float(self.q)
        if not (math.isfinite(v) and v >= 0):
            raise InputError(f"q must be non-negative, got {self.q!r}")
        object.__setattr__(self, "q", v)
        _x0(self.p0, self.v0, self.a0)

    def simulate(self, t, rng, batch: int | None = None) -> Kinematics:
        """Sample one trajectory per episode (see :meth:`SingerTarget.simulate`)."""
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
        return _gauss_markov(A, self.q, _x0(self.p0, self.v0, self.a0), t, rng, batch)
