"""Batched rigid-body dynamics of DH / MDH serial chains.

Every function takes joint arrays of shape ``(..., n)`` with any leading batch
shape (and, optionally, batched :class:`Inertials`) and is vectorised over the
batch: the only Python loop is over the links.

Formulation
-----------
All spatial quantities are expressed in the *world* frame, about the world
origin (Featherstone's "absolute" form, angular part first):

* motion vectors ``[omega; v_O]`` where ``v_O`` is the velocity of the body
  point that momentarily sits at the world origin;
* force vectors ``[n_O; f]``, the moment about the world origin and the force;
* joint ``i``'s motion subspace ``S_i = [z_i; o_i x z_i]`` (revolute about the
  axis ``z_i`` through ``o_i``) or ``[0; z_i]`` (prismatic);
* the spatial inertia of a body is held as ``(m, h_O, Ibar_O)``: mass, first
  moment about the world origin and rotational inertia about the world origin,
  so ``I [w; v] = [Ibar w + h x v;  m v - h x w]``.

In these coordinates ``S_i`` is the same column in every body Jacobian, so
composite inertias are plain sums and the mass matrix is
``M_jk = S_k . (Ic_j S_j)`` for ``k <= j`` (composite rigid-body algorithm).

The Coriolis matrix is the Christoffel one (the one Pinocchio's
``computeCoriolisMatrix`` returns): ``C_ij = sum_k Gamma_ijk qd_k`` with
``Gamma_ijk = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) / 2``.  It is obtained
exactly by polarising the quadratic velocity term ``h(qd) = C(q, qd) qd``:
because ``Gamma`` is symmetric in its last two indices,
``C[:, k] = (h(qd + e_k) - h(qd - e_k)) / 4``.  Hence ``Mdot = C + C^T`` and
``Mdot - 2C`` is skew-symmetric (the property seed 002, eqs. 18-20, relies on).

Motor (rotor) inertia enters as an armature term: ``M += diag(motor)``,
``tau += motor * qdd``, the same as Pinocchio's ``model.armature``.

Robots with ``closed_form`` set (e.g. ``liu2link``) dispatch to
:func:`armtrack.robot.closed_form.closed_form_mcg`; their payload is the
closed form's tip point mass (``Inertials.payload_mass``).

Backends.  ``rnea``, ``mass_matrix``, ``gravity_torque``, ``coriolis_matrix``
and ``forward_dynamics`` take ``backend="auto" | "numpy" | "numba"``.  "auto"
runs compiled Numba kernels (:mod:`armtrack.robot._dynamics_numba`: a loop over
the batch, parallel for large batches, per-episode inertials supported)
whenever one exists for the model, and falls back to the NumPy
struct-of-arrays code, which is the reference path; tests hold the two to
1e-12.  A gravity override always runs NumPy.  For a single-episode
simulator the fastest entry point is ``numba_dynamics(robot).fd_function()``
(a bound ``fd(q, qd, tau) -> qdd``, a couple of microseconds per call).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field

import numpy as np

from armtrack.errors import InputError, ModelError, NumericalError, SingularityError
from armtrack.robot.closed_form import closed_form_mcg
from armtrack.robot.kinematics import _chain, jacobian_dot, fkine_jacobian
from armtrack.robot.model import Robot

__all__ = [
    "Inertials", "inertials_of", "rnea", "mass_matrix", "coriolis_matrix", "gravity_torque",
    "bias_torque", "friction_torque", "forward_dynamics", "TaskSpace", "task_space",
    "numba_dynamics",
]


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


# ---------------------------------------------------------------------------
# Inertial parameters
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Inertials:
    """Per-link inertial and friction parameters, possibly batched.

    Every array may carry leading batch axes ``...`` that broadcast against
    each other and against the joint arrays passed to the dynamics functions,
    so each episode of a batched simulation can have its own payload or model
    error.

    Parameters
    ----------
    mass : (..., n) float
        Link masses (kg).
    h : (..., n, 3) float
        First moments ``m c`` (kg m), ``c`` the COM in the link frame.
    I_o : (..., n, 3, 3) float
        Rotational inertia about the *link-frame origin*, link-frame axes
        (kg m^2): ``I_o = I_com + m (|c|^2 1 - c c^T)``.  Chosen (rather than
        the COM inertia) because it makes the inertia linear in the
        parameters: payloads add, scale factors multiply.
    motor : (..., n) float
        Rotor inertia reflected to the joint (kg m^2 or kg), an armature term.
    viscous, coulomb : (..., n) float
        Friction ``viscous * qd + coulomb * sign(qd)`` (N m s/rad, N m).
    payload_mass : (...,) float
        Total payload added with :meth:`with_payload` (kg).  Physical models
        already carry it in the last link's arrays and ignore this field;
        closed-form models (``Robot.closed_form``) use it as their tip mass.
    closed_form_scale : (...,) float
        Factor applied to a closed form's M, C and g by :meth:`scaled`
        (NaN when per-link factors differ, which a closed form cannot express).
    tool : (4, 4) float
        Link-n frame <- tool frame, used to place payloads.
    """

    mass: np.ndarray
    h: np.ndarray
    I_o: np.ndarray
    motor: np.ndarray
    viscous: np.ndarray
    coulomb: np.ndarray
    payload_mass: np.ndarray = field(default_factory=lambda: _ro(0.0))
    closed_form_scale: np.ndarray = field(default_factory=lambda: _ro(1.0))
    tool: np.ndarray = field(default_factory=lambda: _ro(np.eye(4)))

    def __post_init__(self):
        for f in ("mass", "h", "I_o", "motor", "viscous", "coulomb", "payload_mass",
                  "closed_form_scale", "tool"):
            object.__setattr__(self, f, _ro(getattr(self, f)))
        n = self.mass.shape[-1] if self.mass.ndim else -1
        if n < 1:
            raise ModelError(f"expected mass of shape (..., n), got {self.mass.shape}", path="mass")
        checks = {"h": (n, 3), "I_o": (n, 3, 3), "motor": (n,), "viscous": (n,), "coulomb": (n,),
                  "tool": (4, 4)}
        for f, tail in checks.items():
            a = getattr(self, f)
            if a.shape[a.ndim - len(tail):] != tail or a.ndim < len(tail):
                raise ModelError(f"expected shape (..., {', '.join(map(str, tail))}), got {a.shape}",
                                 path=f)
        try:
            bs = np.broadcast_shapes(self.mass.shape[:-1], self.h.shape[:-2], self.I_o.shape[:-3],
                                     self.motor.shape[:-1], self.viscous.shape[:-1],
                                     self.coulomb.shape[:-1], self.payload_mass.shape,
                                     self.closed_form_scale.shape)
        except ValueError as e:
            raise ModelError(f"batch shapes do not broadcast: {e}", path="Inertials") from None
        object.__setattr__(self, "_batch_shape", tuple(bs))
        for f in ("mass", "h", "I_o", "motor", "viscous", "coulomb", "payload_mass"):
            a = getattr(self, f)
            if not np.all(np.isfinite(a)):
                raise ModelError("expected finite numbers", path=f)
        for f in ("mass", "motor", "viscous", "coulomb", "payload_mass"):
            if np.any(getattr(self, f) < 0):
                raise ModelError("expected values >= 0", path=f)

    @property
    def n(self) -> int:
        """Number of links."""
        return self.mass.shape[-1]

    @property
    def batch_shape(self) -> tuple:
        """Broadcast leading shape of all arrays (``()`` when unbatched)."""
        return self._batch_shape

    @property
    def com(self) -> np.ndarray:
        """(..., n, 3) COM in link frames (zeros for massless links)."""
        m = self.mass[..., None]
        return np.where(m > 0, self.h / np.where(m > 0, m, 1.0), 0.0)

    def _replace(self, **kw) -> "Inertials":
        d = {f: getattr(self, f) for f in self.__dataclass_fields__}
        d.update(kw)
        return Inertials(**d)

    def with_payload(self, mass, com=(0.0, 0.0, 0.0), inertia=None) -> "Inertials":
        """Add a rigid payload fixed to the tool frame.

        Parameters
        ----------
        mass : float or (...,) array
            Payload mass (kg), one per episode if batched.
        com : (3,) or (..., 3) array
            Payload COM in the tool frame (m).
        inertia : (3, 3) or (..., 3, 3) array, optional
            Payload inertia about its COM in tool axes (kg m^2); ``None`` = point mass.

        Returns
        -------
        Inertials
            The last link's ``mass``, ``h`` and ``I_o`` include the payload and
            ``payload_mass`` is increased by ``mass`` (closed forms use only
            the latter: a tip point mass, ``com`` and ``inertia`` ignored).
        """
        mp = np.asarray(mass, dtype=float)
        if not np.all(np.isfinite(mp)) or np.any(mp < 0):
            raise ModelError(f"expected payload mass >= 0, got {mass}", path="payload.mass")
        Rt, pt = self.tool[:3, :3], self.tool[:3, 3]
        com = np.asarray(com, dtype=float)
        c = com @ Rt.T + pt                                     # (..., 3) in link-n frame
        if inertia is None:
            Ic = np.zeros((3, 3))
        else:
            Ic = Rt @ np.asarray(inertia, dtype=float) @ Rt.T   # (..., 3, 3)
        cc = np.sum(c * c, axis=-1)[..., None, None]
        dI = Ic + mp[..., None, None] * (cc * np.eye(3) - c[..., :, None] * c[..., None, :])
        n = self.n
        onehot = np.zeros(n)
        onehot[-1] = 1.0
        mass_new = self.mass + mp[..., None] * onehot
        h_new = self.h + (mp[..., None] * c)[..., None, :] * onehot[:, None]
        I_new = self.I_o + dI[..., None, :, :] * onehot[:, None, None]
        return self._replace(mass=mass_new, h=h_new, I_o=I_new,
                             payload_mass=self.payload_mass + mp)

    def scaled(self, mass_factor) -> "Inertials":
        """Scale each link's mass, first moment and inertia (COMs unchanged).

        Parameters
        ----------
        mass_factor : float or (..., n) array
            Positive factors, e.g. ``1 + 0.2 * rng.uniform(-1, 1, (B, n))`` for a
            +-20 % model mismatch.  Motor inertia and friction are not scaled.
            A payload already added is part of the last link and is scaled
            with it.  For closed forms the factor must be equal across links;
            it scales the whole closed form (payload included).

        Returns
        -------
        Inertials
        """
        f = np.asarray(mass_factor, dtype=float)
        if not np.all(np.isfinite(f)) or np.any(f <= 0):
            raise ModelError(f"expected positive factors, got {mass_factor}", path="mass_factor")
        fb = np.broadcast_to(f, f.shape[:-1] + (self.n,)) if f.ndim else np.full(self.n, f)
        uniform = np.all(fb == fb[..., :1], axis=-1)
        cf = np.where(uniform, fb[..., 0], np.nan) * self.closed_form_scale
        return self._replace(mass=self.mass * fb, h=self.h * fb[..., None],
                             I_o=self.I_o * fb[..., None, None], closed_form_scale=cf)


_CACHE: "weakref.WeakKeyDictionary[Robot, Inertials]" = weakref.WeakKeyDictionary()


def inertials_of(robot: Robot) -> Inertials:
    """The (unbatched) inertial parameters of ``robot``'s links, cached per robot.

    Returns
    -------
    Inertials
        ``mass (n,)``, ``h (n, 3)``, ``I_o (n, 3, 3)``, ``motor``, ``viscous``,
        ``coulomb (n,)``, ``tool = robot.tool``.
    """
    try:
        return _CACHE[robot]
    except KeyError:
        pass
    m = np.array([ln.mass for ln in robot.links])
    c = np.array([ln.com for ln in robot.links])
    Ic = np.array([ln.inertia for ln in robot.links])
    cc = np.sum(c * c, axis=-1)[:, None, None]
    I_o = Ic + m[:, None, None] * (cc * np.eye(3) - c[:, :, None] * c[:, None, :])
    out = Inertials(mass=m, h=m[:, None] * c, I_o=I_o,
                    motor=[ln.motor_inertia for ln in robot.links],
                    viscous=[ln.viscous for ln in robot.links],
                    coulomb=[ln.coulomb for ln in robot.links], tool=robot.tool)
    _CACHE[robot] = out
    return out


def _inert(robot: Robot, inertials) -> Inertials:
    if inertials is None:
        return inertials_of(robot)
    if not isinstance(inertials, Inertials):
        raise InputError(f"expected Inertials, got {type(inertials).__name__}", path="inertials")
    if inertials.n != robot.n:
        raise InputError(f"expected inertials for {robot.n} links, got {inertials.n}", path="inertials")
    return inertials


# ---------------------------------------------------------------------------
# Input handling
# ---------------------------------------------------------------------------
def _prep(robot: Robot, inertials: Inertials, names, *arrays):
    """Broadcast joint arrays and inertials to one batch; flatten to (N, n)."""
    n = robot.n
    arrs = []
    for name, a in zip(names, arrays):
        if type(a) is not np.ndarray or a.dtype != np.float64:
            a = np.asarray(a, dtype=float)
        if a.ndim == 0 or a.shape[-1] != n:
            raise InputError(f"expected {name} with last axis {n} for {robot.name}, got shape {a.shape}",
                             path=name)
        arrs.append(a)
    ib = inertials.batch_shape
    b0 = arrs[0].shape[:-1]
    if ib == () and all(a.shape[:-1] == b0 for a in arrs):
        batch = b0                                   # the common case: nothing to broadcast
    else:
        try:
            batch = np.broadcast_shapes(*(a.shape[:-1] for a in arrs), ib)
        except ValueError:
            shapes = ", ".join(f"{nm} {a.shape}" for nm, a in zip(names, arrs))
            raise InputError(f"batch shapes do not broadcast: {shapes}, inertials {ib}",
                             path=names[0]) from None
    N = math.prod(batch)
    flat = [a.reshape(N, n) if a.shape[:-1] == batch else np.broadcast_to(a, batch + (n,)).reshape(N, n)
            for a in arrs]
    return batch, N, flat


class _Links:
    """Per-link inertial views broadcastable against (N,) / (3, N) / (3, 3, N)."""

    def __init__(self, inr: Inertials, batch: tuple, N: int):
        n = inr.n
        if inr.batch_shape == ():
            self.m = inr.mass
            self.h = inr.h[:, :, None]
            self.I = inr.I_o[:, :, :, None]
            self.motor = inr.motor
        else:
            def b(a, tail):
                return np.broadcast_to(a, batch + (n,) + tail).reshape((N, n) + tail)
            self.m = b(inr.mass, ()).T                                 # (n, N)
            self.h = b(inr.h, (3,)).transpose(1, 2, 0)                 # (n, 3, N)
            self.I = b(inr.I_o, (3, 3)).transpose(1, 2, 3, 0)          # (n, 3, 3, N)
            self.motor = b(inr.motor, ()).T


def _cross(a, b):
    """Cross product of (3, ...) arrays along axis 0."""
    return np.stack((a[1] * b[2] - a[2] * b[1],
                     a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]))


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _gravity(robot: Robot, gravity) -> np.ndarray:
    if gravity is None:
        return robot.gravity
    g = np.asarray(gravity, dtype=float)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise InputError(f"expected gravity of shape (3,) with finite values, got {g.shape}", path="gravity")
    return g


# ---------------------------------------------------------------------------
# Kinematic pass with world-frame inertias
# ---------------------------------------------------------------------------
def _world_bodies(robot: Robot, q2: np.ndarray, L: _Links, need_I: bool = True):
    """Joint subspaces and world-origin spatial inertias of every body.

    Returns
    -------
    z, oz : lists of n (3, N) arrays
        ``S_i = [z; oz]`` (revolute, ``oz = o x z``) or ``[0; z]`` (prismatic,
        then ``oz`` is None).
    m : list of n scalars or (N,) arrays
    hO : list of n (3, N)   first moments about the world origin
    IO : list of n (3, 3, N) rotational inertias about the world origin (None unless need_I)
    """
    Rs, ps, zs, os_ = _chain(robot, q2)
    n = robot.n
    z_out, oz_out, m_out, h_out, I_out = [], [], [], [], []
    eye = np.eye(3)[:, :, None]
    for i in range(n):
        z = zs[i]
        z_out.append(z)
        oz_out.append(None if robot.prismatic[i] else _cross(os_[i], z))
        R, p = Rs[i + 1], ps[i + 1]
        m = L.m[i]
        hl = L.h[i]
        hr = R[:, 0] * hl[0] + R[:, 1] * hl[1] + R[:, 2] * hl[2]      # R h, (3, N)
        m_out.append(m)
        h_out.append(m * p + hr)
        if need_I:
            Il = L.I[i]
            # R I R^T, column by column.
            RI = [R[:, 0] * Il[0, j] + R[:, 1] * Il[1, j] + R[:, 2] * Il[2, j] for j in range(3)]
            Iw = np.stack([RI[0] * R[l, 0] + RI[1] * R[l, 1] + RI[2] * R[l, 2] for l in range(3)],
                          axis=1)                                       # (3, 3, N)
            # Shift from the link origin p to the world origin (parallel axes with
            # the first moment hr about p):  + (m|p|^2 + 2 p.hr) 1 - m p p^T - hr p^T - p hr^T.
            s = m * _dot(p, p) + 2.0 * _dot(p, hr)
            mp = m * p
            Iw = Iw + s * eye - (mp + hr)[:, None] * p[None] - p[:, None] * hr[None]
            I_out.append(Iw)
        else:
            I_out.append(None)
    return z_out, oz_out, m_out, h_out, I_out


def _apply_I(m, h, I, w, v):
    """Spatial inertia times motion [w; v] -> force [n; f]."""
    n = (I * w[None]).sum(axis=1) + _cross(h, v)
    f = m * v - _cross(h, w)
    return n, f


def _rnea_flat(robot: Robot, q2, qd2, qdd2, L: _Links, g: np.ndarray, bodies=None):
    """Newton-Euler without motor inertia / friction.  Arrays (N, n) -> (N, n)."""
    N, n = q2.shape
    z, oz, ms, hs, Is = bodies if bodies is not None else _world_bodies(robot, q2, L)
    w = np.zeros((3, N))
    v = np.zeros((3, N))
    dw = np.zeros((3, N))
    dv = np.broadcast_to(-g[:, None], (3, N))
    fn, ff = [], []
    for i in range(n):
        qdi, qddi = qd2[:, i], qdd2[:, i]
        if oz[i] is not None:
            Sw, Sv = z[i], oz[i]
            Sw_qd, Sv_qd = Sw * qdi, Sv * qdi
            # a_i = a_{i-1} + S qdd + v_{i-1} x (S qd)
            dw = dw + Sw * qddi + _cross(w, Sw_qd)
            dv = dv + Sv * qddi + _cross(w, Sv_qd) + _cross(v, Sw_qd)
            w = w + Sw_qd
            v = v + Sv_qd
        else:
            Sv_qd = z[i] * qdi
            dv = dv + z[i] * qddi + _cross(w, Sv_qd)
            v = v + Sv_qd
        na, fa = _apply_I(ms[i], hs[i], Is[i], dw, dv)
        nv, fv = _apply_I(ms[i], hs[i], Is[i], w, v)
        fn.append(na + _cross(w, nv) + _cross(v, fv))
        ff.append(fa + _cross(w, fv))
    tau = np.empty((N, n))
    Fn = np.zeros((3, N))
    Ff = np.zeros((3, N))
    for i in range(n - 1, -1, -1):
        Fn = Fn + fn[i]
        Ff = Ff + ff[i]
        if oz[i] is not None:
            tau[:, i] = _dot(z[i], Fn) + _dot(oz[i], Ff)
        else:
            tau[:, i] = _dot(z[i], Ff)
    return tau


def _gravity_flat(robot: Robot, q2, L: _Links, g, bodies=None):
    N, n = q2.shape
    z, oz, ms, hs, _ = bodies if bodies is not None else _world_bodies(robot, q2, L, need_I=False)
    tau = np.empty((N, n))
    mc = 0.0
    hc = np.zeros((3, N))
    gcol = g[:, None]
    for i in range(n - 1, -1, -1):
        mc = mc + ms[i]
        hc = hc + hs[i]
        # F = Ic [0; -g] = [h x (-g); -m g]
        Ff = -mc * gcol
        if oz[i] is not None:
            Fn = -_cross(hc, np.broadcast_to(gcol, hc.shape))
            tau[:, i] = _dot(z[i], Fn) + _dot(oz[i], Ff)
        else:
            tau[:, i] = _dot(z[i], Ff)
    return tau


def _crba_flat(robot: Robot, q2, L: _Links, bodies=None):
    N, n = q2.shape
    z, oz, ms, hs, Is = bodies if bodies is not None else _world_bodies(robot, q2, L)
    M = np.empty((N, n, n))
    mc = 0.0
    hc = np.zeros((3, N))
    Ic = np.zeros((3, 3, N))
    zero = np.zeros((3, N))
    for j in range(n - 1, -1, -1):
        mc = mc + ms[j]
        hc = hc + hs[j]
        Ic = Ic + Is[j]
        if oz[j] is not None:
            Fn, Ff = _apply_I(mc, hc, Ic, z[j], oz[j])
        else:
            Fn, Ff = _apply_I(mc, hc, Ic, zero, z[j])
        for k in range(j + 1):
            if oz[k] is not None:
                Mjk = _dot(z[k], Fn) + _dot(oz[k], Ff)
            else:
                Mjk = _dot(z[k], Ff)
            M[:, j, k] = Mjk
            M[:, k, j] = Mjk
    mot = L.motor
    idx = np.arange(n)
    M[:, idx, idx] += mot.T if np.ndim(mot) == 2 else mot
    return M


# ---------------------------------------------------------------------------
# Closed forms
# ---------------------------------------------------------------------------
def _cf_mcg(robot: Robot, inr: Inertials, q, qd, gravity):
    s = inr.closed_form_scale
    if np.any(np.isnan(s)):
        raise InputError("a closed-form model cannot take different scale factors per link",
                         path="inertials.closed_form_scale")
    M, C, G = closed_form_mcg(robot, q, qd, payload=inr.payload_mass)
    M = M * s[..., None, None]
    C = C * s[..., None, None]
    G = G * s[..., None]
    if gravity is not None:
        g = _gravity(robot, gravity)
        if np.any(g != 0):
            raise InputError("a closed-form model has its own gravity; only gravity=(0, 0, 0) "
                             "(gravity off) can be passed", path="gravity")
        G = np.zeros_like(G)
    n = robot.n
    M = M + inr.motor[..., :, None] * np.eye(n)
    return M, C, G


def _cf_inputs(robot, inr, names, *arrays):
    batch, N, flat = _prep(robot, inr, names, *arrays)
    return batch, [f.reshape(batch + (robot.n,)) for f in flat]


# ---------------------------------------------------------------------------
# Numba dispatch
# ---------------------------------------------------------------------------
_NB_CACHE: "weakref.WeakKeyDictionary[Inertials, weakref.WeakKeyDictionary]" = weakref.WeakKeyDictionary()
_BACKENDS = ("auto", "numpy", "numba")


def _use_numba(robot: Robot, backend: str, gravity, what: str) -> bool:
    if backend not in _BACKENDS:
        raise InputError(f"expected backend one of {', '.join(_BACKENDS)}, got {backend!r}", path="backend")
    if backend == "numpy":
        return False
    cf = robot.closed_form
    ok = gravity is None and (cf is None or (cf.kind == "liu2link" and what in ("rnea", "fd")))
    if not ok and backend == "numba":
        raise InputError(f"no Numba kernel for {what} of {robot.name}"
                         + (" with a gravity override" if gravity is not None else ""), path="backend")
    return ok


def _nb_call(what: str, robot: Robot, inr: Inertials, names, arrays, fr=False, eps=None):
    """Run a batched Numba kernel; returns (batch, out (N, n) or (N, n, n))."""
    from armtrack.robot import _dynamics_numba as NB

    batch, N, flat = _prep(robot, inr, names, *arrays)
    if inr.batch_shape == ():
        per_robot = _NB_CACHE.get(inr)
        if per_robot is None:
            per_robot = _NB_CACHE.setdefault(inr, weakref.WeakKeyDictionary())
        packed = per_robot.get(robot)
        if packed is None:
            kind, P2 = NB.pack_params(robot, inr)
            packed = per_robot[robot] = (kind, P2, np.ascontiguousarray(P2[0]))
    else:
        kind, P2 = NB.pack_params(robot, inr, batch, N)
        packed = (kind, P2, np.ascontiguousarray(P2[0]))
    kind, P2, P1 = packed
    flat = [a if a.flags.c_contiguous else np.ascontiguousarray(a) for a in flat]
    n = robot.n
    mdh = int(robot.convention == "mdh")
    fm, ep = NB._fric_mode(fr, eps)
    if N == 1:
        # Single state (a B = 1 simulation): call the scalar kernel directly.
        v = [a[0] for a in flat]
        liu = kind == NB._KIND_LIU
        W = None if liu else np.empty(NB.work_size(n))
        ok = True
        if what == "rnea":
            out = np.empty(n)
            if liu:
                NB._liu_rnea(P1, v[0], v[1], v[2], fm, ep, out)
            else:
                NB._phys_rnea(P1, n, mdh, v[0], v[1], v[2], fm, ep, W, out)
        elif what == "fd":
            out = np.empty(n)
            if liu:
                ok = NB._liu_fd(P1, v[0], v[1], v[2], fm, ep, out)
            else:
                ok = NB._phys_fd(P1, n, mdh, v[0], v[1], v[2], fm, ep, W, out)
        elif what == "mass":
            out = np.empty((n, n))
            NB._phys_mass(P1, n, mdh, v[0], W, out)
        else:
            out = np.empty(n)
            NB._phys_gravity(P1, n, mdh, v[0], W, out)
        if not ok:
            raise NumericalError(f"mass matrix of {robot.name} is not positive definite at "
                                 f"q = {v[0]}", state=v[0].copy())
        return batch, out
    out, ok = NB.batch_call(what, kind, P2, n, mdh, flat, fm, ep)
    if ok is not None and not ok.all():
        b = int(np.argmin(ok))
        raise NumericalError(f"mass matrix of {robot.name} is not positive definite at batch index "
                             f"{b}: q = {flat[0][b]}", state=flat[0][b].copy())
    return batch, out


# ---------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------
def friction_torque(robot_or_inertials, qd, smooth_eps: float | None = None) -> np.ndarray:
    """Joint friction ``viscous * qd + coulomb * sign(qd)``.

    Parameters
    ----------
    robot_or_inertials : Robot or Inertials
    qd : (..., n) array_like
        Joint velocities (rad/s or m/s).
    smooth_eps : float, optional
        When given, ``sign(qd)`` is replaced by ``tanh(qd / smooth_eps)``
        (a smooth model, friendlier to ODE integrators).

    Returns
    -------
    (..., n) ndarray
        Friction torque (N m or N), opposing motion when subtracted from the
        drive torque.
    """
    inr = inertials_of(robot_or_inertials) if isinstance(robot_or_inertials, Robot) else robot_or_inertials
    qd = np.asarray(qd, dtype=float)
    if smooth_eps is None:
        s = np.sign(qd)
    else:
        if not smooth_eps > 0:
            raise InputError(f"expected smooth_eps > 0, got {smooth_eps}", path="smooth_eps")
        s = np.tanh(qd / smooth_eps)
    return inr.viscous * qd + inr.coulomb * s


def rnea(robot: Robot, q, qd, qdd, inertials: Inertials | None = None, gravity=None,
         friction: bool = False, smooth_eps: float | None = None, backend: str = "auto") -> np.ndarray:
    """Inverse dynamics by the recursive Newton-Euler algorithm.

    Parameters
    ----------
    robot : Robot
    q, qd, qdd : (..., n) array_like
        Joint positions, velocities, accelerations (batch shapes broadcast).
    inertials : Inertials, optional
        Defaults to ``inertials_of(robot)``; may be batched.
    gravity : (3,) array_like, optional
        World gravity (m/s^2), default ``robot.gravity``.
    friction : bool
        Add :func:`friction_torque` (with ``smooth_eps``).
    backend : {"auto", "numpy", "numba"}
        "auto" runs the Numba kernel (loop over the batch in compiled code,
        parallel) whenever one exists for the model and no gravity override
        is given, else the NumPy reference; both agree to ~1e-12.

    Returns
    -------
    (..., n) ndarray
        ``tau = M(q) qdd + C(q, qd) qd + g(q) [+ friction]`` (N m or N),
        motor inertia included.
    """
    inr = _inert(robot, inertials)
    if _use_numba(robot, backend, gravity, "rnea"):
        batch, tau = _nb_call("rnea", robot, inr, ("q", "qd", "qdd"), (q, qd, qdd), friction, smooth_eps)
        return tau.reshape(batch + (robot.n,))
    if robot.closed_form is not None:
        batch, (q, qd, qdd) = _cf_inputs(robot, inr, ("q", "qd", "qdd"), q, qd, qdd)
        M, C, G = _cf_mcg(robot, inr, q, qd, gravity)
        tau = (M @ qdd[..., None])[..., 0] + (C @ qd[..., None])[..., 0] + G
    else:
        batch, N, (q2, qd2, qdd2) = _prep(robot, inr, ("q", "qd", "qdd"), q, qd, qdd)
        L = _Links(inr, batch, N)
        tau = _rnea_flat(robot, q2, qd2, qdd2, L, _gravity(robot, gravity))
        mot = L.motor.T if np.ndim(L.motor) == 2 else L.motor
        tau = (tau + mot * qdd2).reshape(batch + (robot.n,))
        qd = qd2.reshape(batch + (robot.n,))
    if friction:
        tau = tau + friction_torque(inr, qd, smooth_eps)
    return tau


def mass_matrix(robot: Robot, q, inertials: Inertials | None = None, backend: str = "auto") -> np.ndarray:
    """Joint-space mass matrix by the composite rigid-body algorithm.

    Parameters
    ----------
    q : (..., n) array_like

    Returns
    -------
    (..., n, n) ndarray
        Symmetric positive definite ``M(q)`` (kg m^2 ...), motor inertia on
        the diagonal.  ``backend`` as in :func:`rnea`.
    """
    inr = _inert(robot, inertials)
    if _use_numba(robot, backend, None, "mass"):
        batch, M = _nb_call("mass", robot, inr, ("q",), (q,))
        return M.reshape(batch + (robot.n, robot.n))
    if robot.closed_form is not None:
        batch, (q,) = _cf_inputs(robot, inr, ("q",), q)
        return _cf_mcg(robot, inr, q, np.zeros_like(q), None)[0]
    batch, N, (q2,) = _prep(robot, inr, ("q",), q)
    M = _crba_flat(robot, q2, _Links(inr, batch, N))
    return M.reshape(batch + (robot.n, robot.n))


def gravity_torque(robot: Robot, q, inertials: Inertials | None = None, gravity=None,
                   backend: str = "auto") -> np.ndarray:
    """Generalised gravity ``g(q)``.

    Parameters
    ----------
    q : (..., n) array_like

    Returns
    -------
    (..., n) ndarray
        The torque that holds the arm still at ``q`` (N m or N).  ``backend``
        as in :func:`rnea`.
    """
    inr = _inert(robot, inertials)
    if _use_numba(robot, backend, gravity, "gravity"):
        batch, g = _nb_call("gravity", robot, inr, ("q",), (q,))
        return g.reshape(batch + (robot.n,))
    if robot.closed_form is not None:
        batch, (q,) = _cf_inputs(robot, inr, ("q",), q)
        return _cf_mcg(robot, inr, q, np.zeros_like(q), gravity)[2]
    batch, N, (q2,) = _prep(robot, inr, ("q",), q)
    tau = _gravity_flat(robot, q2, _Links(inr, batch, N), _gravity(robot, gravity))
    return tau.reshape(batch + (robot.n,))


def bias_torque(robot: Robot, q, qd, inertials: Inertials | None = None, gravity=None,
                backend: str = "auto") -> np.ndarray:
    """``C(q, qd) qd + g(q)`` (one RNEA pass with ``qdd = 0``), shape (..., n)."""
    return rnea(robot, q, qd, np.zeros(np.shape(qd)[-1:]), inertials, gravity, backend=backend)


def coriolis_matrix(robot: Robot, q, qd, inertials: Inertials | None = None,
                    backend: str = "auto") -> np.ndarray:
    """Christoffel Coriolis/centrifugal matrix.

    Parameters
    ----------
    q, qd : (..., n) array_like
    backend : {"auto", "numpy", "numba"}
        As in :func:`rnea` (which does the work).

    Returns
    -------
    (..., n, n) ndarray
        ``C(q, qd)`` with ``C qd = rnea(q, qd, 0) - g(q)`` and ``Mdot = C + C^T``,
        so ``Mdot - 2 C`` is skew-symmetric.  Computed exactly (no finite
        differences) by polarising the velocity term: one batched RNEA over
        ``2 n`` stacked copies of the batch, ``C[:, k] = (h(qd + e_k) - h(qd - e_k)) / 4``
        (gravity cancels in the difference).
    """
    inr = _inert(robot, inertials)
    if robot.closed_form is not None:
        batch, (q, qd) = _cf_inputs(robot, inr, ("q", "qd"), q, qd)
        return _cf_mcg(robot, inr, q, qd, None)[1]
    batch, N, (q2, qd2) = _prep(robot, inr, ("q", "qd"), q, qd)
    n = robot.n
    E = np.eye(n)
    # Stack [qd + e_k, qd - e_k] for k = 0..n-1 -> (2n, N, n).
    V = np.concatenate([qd2[None] + E[:, None], qd2[None] - E[:, None]], axis=0).reshape(-1, n)
    Q = np.broadcast_to(q2[None], (2 * n, N, n)).reshape(-1, n)
    if inr.batch_shape == ():
        inr2 = inr
    else:
        # Per-state inertials, repeated for the 2n stacked copies.
        def rep(a, k):
            a = np.broadcast_to(a, batch + a.shape[a.ndim - k:]).reshape((N,) + a.shape[a.ndim - k:])
            return np.broadcast_to(a[None], (2 * n,) + a.shape).reshape((-1,) + a.shape[1:])
        inr2 = inr._replace(mass=rep(inr.mass, 1), h=rep(inr.h, 2), I_o=rep(inr.I_o, 3),
                            motor=rep(inr.motor, 1), viscous=rep(inr.viscous, 1),
                            coulomb=rep(inr.coulomb, 1), payload_mass=rep(inr.payload_mass, 0),
                            closed_form_scale=rep(inr.closed_form_scale, 0))
    if _use_numba(robot, backend, None, "rnea"):
        h = rnea(robot, Q, V, np.zeros(n), inr2, backend="numba")
    else:
        B2 = inr2.batch_shape
        L2 = _Links(inr2, B2, int(np.prod(B2, dtype=np.int64)))
        h = _rnea_flat(robot, Q, V, np.zeros((2 * n * N, n)), L2, np.zeros(3))
    h = h.reshape(2, n, N, n)
    C = 0.25 * (h[0] - h[1])                         # (k, N, i)
    return C.transpose(1, 2, 0).reshape(batch + (n, n))


def forward_dynamics(robot: Robot, q, qd, tau, inertials: Inertials | None = None,
                     friction: bool = False, smooth_eps: float | None = None,
                     gravity=None, backend: str = "auto") -> np.ndarray:
    """Joint accelerations ``qdd = M^-1 (tau - C qd - g - friction)``.

    Parameters
    ----------
    q, qd, tau : (..., n) array_like

    Returns
    -------
    (..., n) ndarray
        Joint accelerations (rad/s^2 or m/s^2).  Raises
        :class:`~armtrack.errors.NumericalError` if ``M`` is singular (a chain
        with massless distal links and no motor inertia).  ``backend`` as in
        :func:`rnea` (the Numba kernel solves by Cholesky).
    """
    inr = _inert(robot, inertials)
    if _use_numba(robot, backend, gravity, "fd"):
        batch, qdd = _nb_call("fd", robot, inr, ("q", "qd", "tau"), (q, qd, tau), friction, smooth_eps)
        return qdd.reshape(batch + (robot.n,))
    if robot.closed_form is not None:
        batch, (q, qd, tau) = _cf_inputs(robot, inr, ("q", "qd", "tau"), q, qd, tau)
        M, C, G = _cf_mcg(robot, inr, q, qd, gravity)
        rhs = tau - (C @ qd[..., None])[..., 0] - G
    else:
        batch, N, (q2, qd2, tau2) = _prep(robot, inr, ("q", "qd", "tau"), q, qd, tau)
        L = _Links(inr, batch, N)
        bodies = _world_bodies(robot, q2, L)
        rhs = tau2 - _rnea_flat(robot, q2, qd2, np.zeros_like(q2), L, _gravity(robot, gravity), bodies)
        M = _crba_flat(robot, q2, L, bodies)
        qd = qd2
    if friction:
        rhs = rhs - friction_torque(inr, qd, smooth_eps)
    try:
        qdd = np.linalg.solve(M, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        raise NumericalError(f"singular mass matrix for {robot.name} (massless links without "
                             "motor inertia?)") from None
    return qdd.reshape(batch + (robot.n,))


# ---------------------------------------------------------------------------
# Task-space dynamics (seed 002, eqs. 6-8)
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TaskSpace:
    """Task-space dynamics ``Dx xdd + Cx xd + Gx = F``, ``tau = J^T F``.

    Attributes
    ----------
    Dx : (..., m, m)   ``J^-T M J^-1``
    Cx : (..., m, m)   ``J^-T (C - M J^-1 Jdot) J^-1``
    Gx : (..., m)      ``J^-T g``
    J : (..., m, n)    selected rows of the world-axes geometric Jacobian
    Jdot : (..., m, n) their time derivative
    """

    Dx: np.ndarray
    Cx: np.ndarray
    Gx: np.ndarray
    J: np.ndarray
    Jdot: np.ndarray


def task_space(robot: Robot, q, qd, inertials: Inertials | None = None, rows=None,
               damping: float | None = None, sing_tol: float = 1e-6) -> TaskSpace:
    """Task-space (operational-space) dynamics of a non-redundant arm.

    Parameters
    ----------
    q, qd : (..., n) array_like
    rows : sequence of int, optional
        Rows of the geometric Jacobian ``[v; omega]`` forming the task, e.g.
        ``[0, 1]`` for a planar arm's x, y.  Default all six.  The selected
        Jacobian must be square (``len(rows) == n``).
    damping : float, optional
        When given, ``J^-1`` is replaced by the damped least-squares inverse
        ``J^T (J J^T + damping^2 1)^-1`` and no singularity error is raised.
    sing_tol : float
        Without damping, a smallest singular value of ``J`` below this raises
        :class:`~armtrack.errors.SingularityError` naming the batch index and q.

    Returns
    -------
    TaskSpace
        ``Dx, Cx (..., m, m)``, ``Gx (..., m)``, ``J, Jdot (..., m, n)``.  With
        skew-symmetric ``Ddot_x - 2 Cx`` (seed 002 eq. 20).
    """
    inr = _inert(robot, inertials)
    n = robot.n
    rows = list(range(6)) if rows is None else [int(r) for r in rows]
    if len(rows) != n or any(r < 0 or r > 5 for r in rows) or len(set(rows)) != len(rows):
        raise InputError(f"expected {n} distinct task rows in 0..5 for the {n}-joint {robot.name} "
                         f"(a square Jacobian), got {rows}", path="rows")
    batch, _, (q2, qd2) = _prep(robot, inr, ("q", "qd"), q, qd)
    q = q2.reshape(batch + (n,))
    qd = qd2.reshape(batch + (n,))
    _, J6 = fkine_jacobian(robot, q)
    J = J6[..., rows, :]
    Jd = jacobian_dot(robot, q, qd)[..., rows, :]
    if damping is None:
        s = np.linalg.svd(J, compute_uv=False)[..., -1]
        bad = ~(s >= sing_tol)
        if np.any(bad):
            idx = tuple(int(i) for i in np.unravel_index(int(np.argmax(bad.reshape(-1))), batch)) if batch else ()
            raise SingularityError(
                f"task Jacobian of {robot.name} is singular at batch index {idx}: "
                f"sigma_min = {s[idx]:.3g} < {sing_tol:g} at q = {np.array2string(q[idx], precision=6)} "
                "(pass damping= for a damped inverse)", state=q[idx].copy())
        Jinv = np.linalg.solve(J, np.broadcast_to(np.eye(n), J.shape))
    else:
        lam = float(damping)
        if not lam > 0:
            raise InputError(f"expected damping > 0, got {damping}", path="damping")
        JT = np.swapaxes(J, -1, -2)
        A = J @ JT + lam * lam * np.eye(n)
        Jinv = JT @ np.linalg.inv(A)
    M = mass_matrix(robot, q, inr)
    C = coriolis_matrix(robot, q, qd, inr)
    g = gravity_torque(robot, q, inr)
    JinvT = np.swapaxes(Jinv, -1, -2)
    Dx = JinvT @ M @ Jinv
    Dx = 0.5 * (Dx + np.swapaxes(Dx, -1, -2))
    Cx = JinvT @ (C - M @ Jinv @ Jd) @ Jinv
    Gx = (JinvT @ g[..., None])[..., 0]
    for name, a in (("Dx", Dx), ("Cx", Cx), ("Gx", Gx)):
        if not np.all(np.isfinite(a)):
            raise NumericalError(f"task-space {name} of {robot.name} is not finite", state=q)
    return TaskSpace(Dx=Dx, Cx=Cx, Gx=Gx, J=J, Jdot=Jd)


def numba_dynamics(robot: Robot, inertials: Inertials | None = None):
    """Pack ``robot`` for the single-state Numba kernels.

    See :mod:`armtrack.robot._dynamics_numba` (``rnea_nb``,
    ``forward_dynamics_nb``, ...).  Returns a :class:`~armtrack.robot._dynamics_numba.NumbaDynamics`.
    """
    from armtrack.robot._dynamics_numba import pack
    return pack(robot, _inert(robot, inertials))
