"""Disturbances applied to the plant on a schedule.

* :class:`PayloadStep` — from time ``t`` the plant carries a payload of
  ``mass`` kg (scalar or (B,), one per episode) at the tool; it *replaces* any
  earlier payload (0 -> 0.5 kg at 4 s is ``PayloadStep(4.0, 0.5)``).
* :class:`ForceStep` — a constant tool wrench ``[f; m]`` (world axes) on
  ``[t_on, t_off)``; it enters the joints as ``J(q)^T w``.
* :class:`ForceImpulse` — a wrench impulse (N s, N m s) delivered over the
  single plant step that contains ``t`` (wrench = impulse / dt there).
* :class:`TorqueNoise` — white joint-torque noise, std (N m) scalar, (n,) or
  (B, n), drawn once per plant step from each episode's own generator and
  held over the step.

Times are compared on the plant grid: an event at ``t`` acts from the first
step ``k`` with ``k dt >= t`` (to 1e-9 dt).

:data:`DISTURBANCES` is the registry of the names a scenario file uses
(``[[disturbances]] type = "payload_step"``): each entry gives the event
class, the fields the file may set (kind, unit, required, default, and
whether the value may differ between the episodes of one batched run) and
the builder from those values to the event.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from armtrack.errors import InputError

__all__ = ["PayloadStep", "ForceStep", "ForceImpulse", "TorqueNoise", "Schedule", "DisturbanceField",
           "DisturbanceKind", "DISTURBANCES", "get_disturbance"]


@dataclass(frozen=True, eq=False)
class PayloadStep:
    t: float
    mass: object
    com: tuple = (0.0, 0.0, 0.0)
    inertia: object = None


@dataclass(frozen=True, eq=False)
class ForceStep:
    t_on: float
    wrench: object
    t_off: float = np.inf


@dataclass(frozen=True, eq=False)
class ForceImpulse:
    t: float
    impulse: object


@dataclass(frozen=True, eq=False)
class TorqueNoise:
    std: object
    t_on: float = 0.0
    t_off: float = np.inf


@dataclass(frozen=True)
class DisturbanceField:
    """One field of a disturbance as a scenario file gives it.

    Attributes
    ----------
    name : str
        The TOML key (and the event's attribute).
    kind : str
        What the value is: ``"time"`` (a number >= 0, s), ``"time_or_inf"``
        (>= 0 or ``inf``), ``"amount"`` (a number >= 0), ``"per_joint"``
        (a number >= 0 or one per joint), ``"vector3"`` (3 numbers),
        ``"wrench"`` (6 numbers ``[f; m]`` or an impulse ``[f dt; m dt]``).
    unit : str
    required : bool
    default : object
        The value used when the file leaves the field out (None: required).
    episode_shape : tuple or None
        The per-episode shape when the value may differ between the episodes
        of one batched simulation (``"n"`` stands for the joint count); None
        when it is shared by all episodes (times).
    doc : str
    """

    name: str
    kind: str
    unit: str
    required: bool = False
    default: object = None
    episode_shape: tuple | None = None
    doc: str = ""


@dataclass(frozen=True)
class DisturbanceKind:
    """A registered disturbance: its event class, fields and builder.

    ``build(values)`` turns the file's values (a mapping of field name to
    value, only the fields given) into the event.
    """

    name: str
    cls: type
    fields: tuple
    build: Callable[[Mapping], object]
    doc: str = ""

    def field(self, name: str) -> DisturbanceField | None:
        """The field called ``name`` (None if this kind has none)."""
        return next((f for f in self.fields if f.name == name), None)

    @property
    def required(self) -> tuple:
        return tuple(f.name for f in self.fields if f.required)


def _payload_step(e):
    return PayloadStep(e["t"], e["mass"], tuple(e.get("com", (0.0, 0.0, 0.0))))


def _force_step(e):
    return ForceStep(e["t_on"], np.asarray(e["wrench"]), e.get("t_off", np.inf))


def _force_impulse(e):
    return ForceImpulse(e["t"], np.asarray(e["impulse"]))


def _torque_noise(e):
    return TorqueNoise(np.asarray(e["std"], float), e.get("t_on", 0.0), e.get("t_off", np.inf))


_F = DisturbanceField

#: Disturbances by scenario name, in the order error messages list them.
DISTURBANCES = {k.name: k for k in (
    DisturbanceKind("payload_step", PayloadStep, (
        _F("t", "time", "s", True, doc="from this time on"),
        _F("mass", "amount", "kg", True, episode_shape=(), doc="payload at the tool (replaces any earlier one)"),
        _F("com", "vector3", "m", default=(0.0, 0.0, 0.0), doc="payload centre of mass in the tool frame")),
        _payload_step, "a payload at the tool from time t"),
    DisturbanceKind("force_step", ForceStep, (
        _F("t_on", "time", "s", True),
        _F("wrench", "wrench", "N, N m", True, episode_shape=(6,), doc="[f; m] at the tool, world axes"),
        _F("t_off", "time_or_inf", "s", default=np.inf)),
        _force_step, "a constant tool wrench on [t_on, t_off)"),
    DisturbanceKind("force_impulse", ForceImpulse, (
        _F("t", "time", "s", True),
        _F("impulse", "wrench", "N s, N m s", True, episode_shape=(6,), doc="delivered over one plant step")),
        _force_impulse, "a wrench impulse over the plant step containing t"),
    DisturbanceKind("torque_noise", TorqueNoise, (
        _F("std", "per_joint", "N m", True, episode_shape=("n",), doc="white joint-torque noise, per step"),
        _F("t_on", "time", "s", default=0.0),
        _F("t_off", "time_or_inf", "s", default=np.inf)),
        _torque_noise, "white joint-torque noise on [t_on, t_off)"),
)}
del _F


def get_disturbance(name: str) -> DisturbanceKind:
    """The disturbance registered as ``name`` (raises InputError listing the valid names)."""
    try:
        return DISTURBANCES[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown disturbance {name!r}; valid names: {', '.join(DISTURBANCES)}",
                         path="disturbances") from None


def _wrench(w, B, name):
    w = np.asarray(w, float)
    try:
        w = np.broadcast_to(w, (B, 6)).copy()
    except ValueError:
        raise InputError(f"expected a (6,) or ({B}, 6) wrench, got shape {w.shape}", path=name) from None
    if not np.all(np.isfinite(w)):
        raise InputError("expected finite numbers", path=name)
    return w


class Schedule:
    """The disturbances of one run, resolved on the plant grid (built by the simulator).

    Parameters
    ----------
    events : sequence of disturbance objects
    B, n : int
    dt : float
        Plant step (s).
    base_inertials : Inertials
        The plant's inertials without payload.
    noise_rngs : list of B np.random.Generator
        One generator per episode for the torque noise.
    """

    CHUNK = 1024

    def __init__(self, events, B, n, dt, base_inertials, noise_rngs):
        self.B, self.n, self.dt = B, n, dt
        self.base = base_inertials
        eps = 1e-9 * dt
        k_of = lambda t: int(np.ceil((t - eps) / dt)) if np.isfinite(t) else np.iinfo(np.int64).max  # noqa: E731
        self.payloads, self.forces, self.noises = [], [], []
        for i, ev in enumerate(events):
            if isinstance(ev, PayloadStep):
                m = np.asarray(ev.mass, float)
                if m.shape not in ((), (B,)) or np.any(~np.isfinite(m)) or np.any(m < 0):
                    raise InputError(f"expected a mass >= 0, scalar or ({B},)", path=f"disturbances[{i}].mass")
                self.payloads.append((k_of(ev.t), ev))
            elif isinstance(ev, ForceStep):
                self.forces.append((k_of(ev.t_on), k_of(ev.t_off), _wrench(ev.wrench, B, f"disturbances[{i}].wrench")))
            elif isinstance(ev, ForceImpulse):
                k = k_of(ev.t)
                self.forces.append((k, k + 1, _wrench(ev.impulse, B, f"disturbances[{i}].impulse") / dt))
            elif isinstance(ev, TorqueNoise):
                std = np.asarray(ev.std, float)
                try:
                    std = np.broadcast_to(std, (B, n)).copy()
                except ValueError:
                    raise InputError(f"expected a scalar, ({n},) or ({B}, {n}) std", path=f"disturbances[{i}].std") from None
                if np.any(~np.isfinite(std)) or np.any(std < 0):
                    raise InputError("expected finite std >= 0", path=f"disturbances[{i}].std")
                self.noises.append((k_of(ev.t_on), k_of(ev.t_off), std))
            else:
                raise InputError(f"unknown disturbance {type(ev).__name__}", path=f"disturbances[{i}]")
        self.payloads.sort(key=lambda p: p[0])
        self.noise_rngs = noise_rngs
        self._buf, self._buf_k0 = None, None
        self._pidx, self._inertials = -1, base_inertials
        self.active = bool(self.payloads or self.forces or self.noises)

    def inertials_at(self, k: int):
        """Plant inertials during step k (payload changes applied)."""
        idx = self._pidx
        while idx + 1 < len(self.payloads) and self.payloads[idx + 1][0] <= k:
            idx += 1
        if idx != self._pidx:
            ev = self.payloads[idx][1]
            m = np.asarray(ev.mass, float)
            self._inertials = self.base if (m.ndim == 0 and m == 0) else self.base.with_payload(
                m, com=ev.com, inertia=ev.inertia)
            self._pidx = idx
        return self._inertials

    def payload_mass_at(self, k: int):
        """(B,) payload mass during step k."""
        m = 0.0
        for kk, ev in self.payloads:
            if kk <= k:
                m = ev.mass
        return np.broadcast_to(np.asarray(m, float), (self.B,)).copy()

    def wrench_at(self, k: int):
        w = None
        for k0, k1, wr in self.forces:
            if k0 <= k < k1:
                w = wr.copy() if w is None else w + wr
        return w

    def _unit_noise(self, k: int):
        # One standard-normal (n,) row per step per episode, drawn in fixed
        # chunks from each episode's generator, so episode b's stream does not
        # depend on B or on the other episodes.
        if self._buf is None or k >= self._buf_k0 + self.CHUNK:
            k0 = (k // self.CHUNK) * self.CHUNK
            self._buf = np.stack([g.standard_normal((self.CHUNK, self.n)) for g in self.noise_rngs], axis=1)
            self._buf_k0 = k0
        return self._buf[k - self._buf_k0]

    def tau_add_at(self, k: int):
        if not self.noises:
            return None
        z = self._unit_noise(k)       # drawn every step so the stream is fixed
        out = None
        for k0, k1, std in self.noises:
            if k0 <= k < k1:
                out = std * z if out is None else out + std * z
        return out
