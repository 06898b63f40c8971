"""Robot models: immutable serial chains of DH / modified-DH links.

A :class:`Robot` knows geometry and inertia and nothing else (DESIGN.md
convention 1).  It is validated on construction and cannot be changed
afterwards: its arrays are read-only and the dataclasses are frozen.

Conventions
-----------
* Standard DH (``convention = "dh"``):  ``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``.
  Joint ``i`` moves about / along ``z_{i-1}``.  Link ``i``'s inertial
  parameters are expressed in frame ``i`` (at its distal joint), as in
  Corke's Robotics Toolbox.
* Modified DH (Craig, ``convention = "mdh"``):
  ``A_i = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i)``; the row of link
  ``i`` stores ``alpha_{i-1}`` and ``a_{i-1}``.  Joint ``i`` moves about
  ``z_i``; inertial parameters are in frame ``i`` (at its proximal joint).
* For a revolute joint ``theta_i = q_i + offset_i``; for a prismatic joint
  ``d_i = q_i + offset_i`` and the row's ``d`` is ignored in favour of the
  offset.
* SI units and radians throughout.  ``T = base @ A_1 ... A_n @ tool``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from armtrack.errors import ModelError

JointType = Literal["revolute", "prismatic"]
Convention = Literal["dh", "mdh"]

__all__ = ["Link", "Robot", "ClosedFormDynamics", "MAX_ABS"]

#: Largest magnitude of a finite model number (m, rad, kg, kg m^2, N m, ...): finite but
#: absurd values (1e308) would overflow kinematics and dynamics.  Limits may still be inf.
MAX_ABS = 1e9


def _frozen(a, shape=None, name="array") -> np.ndarray:
    arr = np.array(a, dtype=float)
    if shape is not None and arr.shape != shape:
        raise ModelError(f"expected shape {shape}, got {arr.shape}", path=name)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Link:
    """One joint and the rigid link it moves.

    Parameters
    ----------
    a, alpha, d, theta : float
        DH row (m, rad).  ``theta`` is unused for revolute joints (the joint
        offset plays its role) and ``d`` is unused for prismatic joints.
    joint : {"revolute", "prismatic"}
    offset : float
        Joint offset: rad for revolute, m for prismatic.
    qlim : (2,) float
        Position limits [lower, upper] (rad or m).
    vlim, alim, tlim : float
        Velocity (rad/s or m/s), acceleration and torque/force limits;
        ``inf`` when unknown.
    mass : float
        kg, >= 0.
    com : (3,) float
        Centre of mass in the link frame (m).
    inertia : (3, 3) float
        Inertia about the COM, in link-frame axes (kg m^2); symmetric,
        positive semi-definite with principal moments obeying the triangle
        inequality; all zeros means a point mass.  A link of unknown mass may
        still carry a rotational inertia (e.g. Puma 560 link 1).
    motor_inertia : float
        Motor rotor inertia reflected to the joint side (G^2 J_m, kg m^2).
    viscous, coulomb : float
        Friction: tau_f = viscous * qd + coulomb * sign(qd).
    name : str
    """

    a: float = 0.0
    alpha: float = 0.0
    d: float = 0.0
    theta: float = 0.0
    joint: JointType = "revolute"
    offset: float = 0.0
    qlim: np.ndarray = field(default_factory=lambda: np.array([-np.pi, np.pi]))
    vlim: float = np.inf
    alim: float = np.inf
    tlim: float = np.inf
    mass: float = 0.0
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    motor_inertia: float = 0.0
    viscous: float = 0.0
    coulomb: float = 0.0
    name: str = ""

    def __post_init__(self):
        object.__setattr__(self, "qlim", _frozen(self.qlim, (2,), "qlim"))
        object.__setattr__(self, "com", _frozen(self.com, (3,), "com"))
        object.__setattr__(self, "inertia", _frozen(self.inertia, (3, 3), "inertia"))
        for f in ("a", "alpha", "d", "theta", "offset", "vlim", "alim", "tlim", "mass",
                  "motor_inertia", "viscous", "coulomb"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise ModelError(f"expected a number, got {type(v).__name__} {v!r}", path=f)
            object.__setattr__(self, f, float(v))
        self.validate()

    @property
    def is_prismatic(self) -> bool:
        return self.joint == "prismatic"

    def validate(self) -> None:
        """Raise :class:`ModelError` (with the field as ``path``) if invalid."""
        if self.joint not in ("revolute", "prismatic"):
            raise ModelError(f"expected 'revolute' or 'prismatic', got {self.joint!r}", path="joint")
        for f in ("a", "alpha", "d", "theta", "offset", "mass", "motor_inertia", "viscous", "coulomb"):
            if not np.isfinite(getattr(self, f)):
                raise ModelError(f"expected a finite number, got {getattr(self, f)}", path=f)
        for f in ("com", "inertia"):
            if not np.all(np.isfinite(getattr(self, f))):
                raise ModelError("expected finite numbers, got NaN or inf", path=f)
        if np.any(np.isnan(self.qlim)):
            raise ModelError("expected numbers, got NaN", path="qlim")
        for f in ("a", "alpha", "d", "theta", "offset", "mass", "motor_inertia", "viscous", "coulomb", "com",
                  "inertia", "qlim", "vlim", "alim", "tlim"):
            v = np.asarray(getattr(self, f))
            if np.any(np.isfinite(v) & (np.abs(v) > MAX_ABS)):
                inf = " or inf" if f in ("qlim", "vlim", "alim", "tlim") else ""
                raise ModelError(f"expected a magnitude <= {MAX_ABS:g} (SI units){inf}, got {np.abs(v).max():g}",
                                 path=f)
        if not self.qlim[0] < self.qlim[1]:
            raise ModelError(
                f"lower limit {self.qlim[0]:g} is not below upper limit {self.qlim[1]:g}", path="qlim")
        for f in ("vlim", "alim", "tlim"):
            v = getattr(self, f)
            if np.isnan(v) or v <= 0:
                raise ModelError(f"expected a positive limit (or inf), got {v}", path=f)
        if self.mass < 0:
            raise ModelError(f"expected mass >= 0, got {self.mass}", path="mass")
        for f in ("motor_inertia", "viscous", "coulomb"):
            if getattr(self, f) < 0:
                raise ModelError(f"expected >= 0, got {getattr(self, f)}", path=f)
        inertia = self.inertia
        if not np.allclose(inertia, inertia.T, rtol=0, atol=1e-12 * max(1.0, np.abs(inertia).max())):
            raise ModelError("inertia matrix is not symmetric", path="inertia")
        ev = np.linalg.eigvalsh(inertia)
        if np.all(inertia == 0.0):
            return  # a point mass (or a massless link)
        scale = max(ev.max(), 1e-300)
        # Physically realisable: positive semi-definite (a slender rod or a pair
        # of point masses has one zero moment) and the principal moments obey
        # the triangle inequality.
        if ev.min() < -1e-12 * scale or ev.max() <= 0:
            raise ModelError(
                f"inertia is not positive definite (eigenvalues {np.array2string(ev, precision=4)})",
                path="inertia")
        if np.any(2 * ev > ev.sum() * (1 + 1e-9) + 1e-15):
            raise ModelError(
                f"principal moments {np.array2string(ev, precision=4)} violate the triangle "
                "inequality (no rigid body has them)", path="inertia")

    def replace(self, **changes) -> "Link":
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True, eq=False)
class ClosedFormDynamics:
    """Dynamics given in closed form instead of link inertias.

    Parameters
    ----------
    kind : str
        Registered closed form, e.g. ``"liu2link"`` (seed 002 after Liu's
        textbook: p = P + p_l L with L = [l1^2, l2^2, l1 l2, l1, l2]).
    params : dict[str, tuple[float, ...]]
        The form's parameters, e.g. ``{"P": (1.66, 0.42, 0.63, 3.75, 1.25)}``.
    """

    kind: str
    params: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Robot:
    """An immutable serial manipulator.

    Parameters
    ----------
    name : str
    links : tuple of Link
    convention : {"dh", "mdh"}
    base, tool : (4, 4) float
        Homogeneous transforms: world <- frame 0 and frame n <- tool.
    gravity : (3,) float
        Gravity acceleration in the world frame (m/s^2).
    source : str
        Where the numbers come from.
    closed_form : ClosedFormDynamics or None
        When set, dynamics use this closed form rather than link inertias.
    notes : str
        Free text kept with the model (assumptions, discrepancies).
    """

    name: str
    links: tuple
    convention: Convention = "dh"
    base: np.ndarray = field(default_factory=lambda: np.eye(4))
    tool: np.ndarray = field(default_factory=lambda: np.eye(4))
    gravity: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -9.81]))
    source: str = ""
    closed_form: ClosedFormDynamics | None = None
    notes: str = ""

    def __post_init__(self):
        object.__setattr__(self, "links", tuple(self.links))
        if len(self.links) == 0:
            raise ModelError("a robot needs at least one link", path="links")
        for i, ln in enumerate(self.links):
            if not isinstance(ln, Link):
                raise ModelError(f"expected a Link, got {type(ln).__name__}", path=f"links[{i}]")
        if self.convention not in ("dh", "mdh"):
            raise ModelError(f"expected 'dh' or 'mdh', got {self.convention!r}", path="convention")
        for f in ("base", "tool"):
            T = _frozen(getattr(self, f), (4, 4), f)
            if not np.all(np.isfinite(T)):
                raise ModelError("expected finite numbers", path=f)
            if np.abs(T).max() > MAX_ABS:
                raise ModelError(f"expected a magnitude <= {MAX_ABS:g} m, got {np.abs(T).max():g}", path=f)
            R = T[:3, :3]
            if (not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or abs(np.linalg.det(R) - 1) > 1e-9
                    or not np.allclose(T[3], [0, 0, 0, 1])):
                raise ModelError("expected a rigid homogeneous transform", path=f)
            object.__setattr__(self, f, T)
        g = _frozen(self.gravity, (3,), "gravity")
        if not np.all(np.isfinite(g)):
            raise ModelError("expected finite numbers", path="gravity")
        if np.abs(g).max() > MAX_ABS:
            raise ModelError(f"expected a magnitude <= {MAX_ABS:g} m/s^2, got {np.abs(g).max():g}", path="gravity")
        object.__setattr__(self, "gravity", g)
        # Cached parameter arrays, shape (n,), used by the batched kernels.
        arr = {
            "_a": [ln.a for ln in self.links],
            "_alpha": [ln.alpha for ln in self.links],
            "_d": [ln.d for ln in self.links],
            "_theta": [ln.theta for ln in self.links],
            "_offset": [ln.offset for ln in self.links],
        }
        for k, v in arr.items():
            object.__setattr__(self, k, _frozen(v))
        pr = np.array([ln.is_prismatic for ln in self.links])
        pr.setflags(write=False)
        object.__setattr__(self, "_prismatic", pr)

    # ---- sizes and limits -------------------------------------------------
    @property
    def n(self) -> int:
        """Number of joints (DOF)."""
        return len(self.links)

    @property
    def qlim(self) -> np.ndarray:
        """(2, n) position limits: row 0 lower, row 1 upper."""
        return np.array([ln.qlim for ln in self.links]).T

    @property
    def vlim(self) -> np.ndarray:
        return np.array([ln.vlim for ln in self.links])

    @property
    def alim(self) -> np.ndarray:
        return np.array([ln.alim for ln in self.links])

    @property
    def tlim(self) -> np.ndarray:
        return np.array([ln.tlim for ln in self.links])

    @property
    def masses(self) -> np.ndarray:
        return np.array([ln.mass for ln in self.links])

    @property
    def prismatic(self) -> np.ndarray:
        """(n,) bool mask of prismatic joints."""
        return self._prismatic

    @property
    def has_inertia(self) -> bool:
        """True when link inertias define the dynamics."""
        return self.closed_form is None and bool(np.any(self.masses > 0))

    def within_limits(self, q, tol: float = 0.0) -> np.ndarray:
        """(...,) bool: every joint of ``q`` (..., n) lies within its position limits."""
        q = np.asarray(q, dtype=float)
        lim = self.qlim
        return np.all((q >= lim[0] - tol) & (q <= lim[1] + tol), axis=-1)

    def random_q(self, rng: np.random.Generator, size=(), margin: float = 0.0) -> np.ndarray:
        """Uniform random configurations inside the limits (infinite limits clipped to ±pi).

        Returns
        -------
        ndarray, shape ``(*size, n)``
            Joint values, rad (m for prismatic joints).
        """
        lim = np.clip(self.qlim, -np.pi, np.pi)
        lo, hi = lim[0] + margin, lim[1] - margin
        size = (size,) if np.isscalar(size) else tuple(size)
        return rng.uniform(lo, hi, size=size + (self.n,))

    def replace(self, **changes) -> "Robot":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def with_payload(self, mass: float, com=(0.0, 0.0, 0.0), inertia=None) -> "Robot":
        """A copy whose last link carries an added rigid payload.

        Parameters
        ----------
        mass : float
            Payload mass (kg).
        com : (3,) float
            Payload COM in the *tool* frame (m).
        inertia : (3, 3) float, optional
            Payload inertia about its COM in tool axes; ``None`` = point mass.
        """
        if mass < 0 or not np.isfinite(mass):
            raise ModelError(f"expected payload mass >= 0, got {mass}", path="payload.mass")
        if mass == 0:
            return self
        last = self.links[-1]
        Rt, pt = self.tool[:3, :3], self.tool[:3, 3]
        c_p = Rt @ np.asarray(com, float) + pt          # payload COM in link-n frame
        I_p = np.zeros((3, 3)) if inertia is None else Rt @ np.asarray(inertia, float) @ Rt.T
        m0, c0, I0 = last.mass, last.com, last.inertia
        m = m0 + mass
        c = (m0 * c0 + mass * c_p) / m

        def shift(I, mm, r):
            return I + mm * (np.dot(r, r) * np.eye(3) - np.outer(r, r))

        I = shift(I0, m0, c0 - c) + shift(I_p, mass, c_p - c)
        I = 0.5 * (I + I.T)
        links = self.links[:-1] + (last.replace(mass=m, com=c, inertia=I),)
        return self.replace(links=links)

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, n={self.n}, convention={self.convention!r})"
