"""Fused Numba loop: rigid-body plant + a compiled control law + RK4.

The same math as the NumPy path of :func:`armtrack.sim.simulate` (tested
equal to rounding): per plant step, check divergence, compute the
controller's command from the true state and the reference, clip it to
``±tlim``, evaluate forward dynamics (``M qdd = tau - C qd - g - friction``)
and take one RK4 step with the torque held.  Used only when the
configuration has nothing the fused loop lacks (single-rate, no delays, no
disturbances, no estimator, a controller family whose every Params field
its compiled law implements); see :func:`why_not` / :func:`can_use`.

The control law is the family's own: a compiled function declared on the
family class (``FUSED_LAW``, with ``FUSED_FIELDS``, ``FUSED_REFERENCE`` and
``fused_setup``; the contract is :mod:`armtrack._fused`).  The loop receives
it as a function pointer, so it is compiled once for every family and knows
none of them by name.

Physics: the loop calls the scalar kernels of
:mod:`armtrack.robot._dynamics_numba` -- the same compiled code behind
``armtrack.robot.dynamics`` with ``backend="numba"`` -- over that module's flat
packing (:func:`~armtrack.robot._dynamics_numba.pack_params`): ``_phys_fd``
(bias torque by Newton-Euler, composite-rigid-body mass matrix, Cholesky
solve, friction) for the plant; the laws call the same kernels over the
controller's model.  Plant and controller each get one packed row per
episode when their inertials are batched (payload / model mismatch per
episode), else one shared row.

Episodes run in parallel (``prange``); each episode's steps are sequential.
For large batches (``B >= SOA_MIN_B``) of a family that also declares
``FUSED_SOA`` (PD and computed torque), :func:`run` uses the
struct-of-arrays kernel of :mod:`armtrack.sim._numba_soa` instead: the same
math with episodes in SIMD lanes (its own layout-specific copy of the
physics and of those two laws, tested against these kernels and the NumPy
path).

Numba's on-disk cache does not notice changes to kernels defined in another
file (numba issue #1833); :func:`armtrack._numba_cache.guard`, called at the
end of this module, flushes this module's cache when
:mod:`armtrack.robot._dynamics_numba` changes.  The laws are not a
dependency of this module's machine code (they are called through a
pointer): each law module guards its own cache.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import numba as nb
from numba import types

from armtrack import _fused
from armtrack.errors import DivergenceError, InputError
from armtrack.robot import _dynamics_numba as _dn
from armtrack.robot._dynamics_numba import _phys_fd

__all__ = ["can_use", "why_not", "fused_law", "run", "pack_plant", "SOA_MIN_B", "SOA_KERNELS"]

_CT, _PD_G, _PD = 0, 1, 2

#: Controller kernels of the struct-of-arrays layout and the Params fields each reads
#: (by name, in :func:`run`); a family opts in with ``FUSED_SOA``.
SOA_KERNELS = {"pd": frozenset({"Kp", "Kd", "gravity_comp"}),
               "computed_torque": frozenset({"Kp", "Kd", "friction_comp"})}

_FRIC_SIGN = 1          # friction mode of the robot kernels: viscous qd + coulomb sign(qd)


# ---------------------------------------------------------------------------
# Packing (the robot kernels' flat layout)
# ---------------------------------------------------------------------------
def pack_plant(robot, inertials, B: int, path: str = "inertials") -> np.ndarray:
    """Flat kernel parameters for B episodes.

    Parameters
    ----------
    robot : Robot
        A physical chain (no closed form).
    inertials : Inertials
        Unbatched, or batched with batch shape ``(1,)`` or ``(B,)`` (one
        parameter set per episode).
    B : int
        Episodes of the run.

    Returns
    -------
    P2 : (Bp, K) float64, C-contiguous
        ``Bp = 1`` (shared) or ``B``; the layout of
        :func:`armtrack.robot._dynamics_numba.pack_params`.
    """
    bs = tuple(inertials.batch_shape)
    if bs == ():
        kind, P2 = _dn.pack_params(robot, inertials)
    elif len(bs) == 1 and bs[0] in (1, B):
        kind, P2 = _dn.pack_params(robot, inertials, bs, bs[0])
    else:
        raise InputError(f"expected inertials unbatched or with batch shape (1,) or ({B},), got {bs}",
                         path=path)
    if kind != _dn._KIND_PHYS:
        raise InputError(f"the fused loop needs a physical chain, {robot.name} is a closed form", path=path)
    return np.ascontiguousarray(P2)


# ---------------------------------------------------------------------------
# The fused loop
# ---------------------------------------------------------------------------
@nb.njit(cache=True)
def _accel(Pp, n, mdh, q, qd, tau, pfric, W, out):
    """Plant forward dynamics into ``out``; NaN (reported as divergence) if M is not PD."""
    if not _phys_fd(Pp, n, mdh, q, qd, tau, pfric, 1.0, W, out):
        for i in range(n):
            out[i] = np.nan


@nb.njit(cache=True, parallel=True)
def _chunk(k0, nsteps, N, x, mdh, PP, pfric, PC, law, G, Z, tlim, R, dt, log_every, qd_bound,
           Lq, Lqd, Lqdd, Ltau, status, nw):
    B = x.shape[0]
    for bb in nb.prange(B):
        # The episode body is a separate function so that no per-episode
        # scratch allocation can be hoisted out of the parallel loop.
        _episode(np.int64(bb), k0, nsteps, N, x, mdh, PP, pfric, PC, law, G, Z, tlim, R, dt,
                 log_every, qd_bound, Lq, Lqd, Lqdd, Ltau, status, nw)


_F2, _F3 = types.float64[:, ::1], types.float64[:, :, ::1]
#: Explicit signature of :func:`_chunk`: the law is a first-class function
#: (``armtrack._fused.LAW_TYPE``), so one compiled, cached loop serves every family.
_CHUNK_SIG = types.void(types.int64, types.int64, types.int64, _F2, types.int64, _F2, types.int64, _F2,
                        _fused.LAW_TYPE, _F2, _F2, types.float64[::1], _F3, types.float64, types.int64,
                        types.float64, _F3, _F3, _F3, _F3, types.int64[::1], types.int64)


@nb.njit(cache=True)
def _episode(b, k0, nsteps, N, x, mdh, PP, pfric, PC, law, G, Z, tlim, R, dt, log_every, qd_bound,
             Lq, Lqd, Lqdd, Ltau, status, nw):
    n = tlim.shape[0]
    if status[b] >= 0:
        return
    Pp = PP[min(b, PP.shape[0] - 1)]            # Bx is 1 or B
    Pc = PC[min(b, PC.shape[0] - 1)]
    ir = min(b, R.shape[1] - 1)
    Gb, Zb = G[b], Z[b]
    W = np.empty(nw)                            # robot-kernel workspace (shared by plant and law)
    S = np.empty(_fused.SCRATCH_PER_JOINT * n)  # the law's scratch
    q, qd = np.empty(n), np.empty(n)
    tau = np.empty(n)
    k1q, k1v = np.empty(n), np.empty(n)
    k2q, k2v = np.empty(n), np.empty(n)
    k3q, k3v = np.empty(n), np.empty(n)
    k4q, k4v = np.empty(n), np.empty(n)
    yq, yv = np.empty(n), np.empty(n)
    for i in range(n):
        q[i] = x[b, i]
        qd[i] = x[b, n + i]
    for s in range(nsteps):
        k = k0 + s
        if k > N:
            break
        bad = False
        for i in range(n):
            if not (np.isfinite(q[i]) and np.isfinite(qd[i])):
                bad = True
        if bad:
            status[b] = 2 * k
            break
        vmax = 0.0
        for i in range(n):
            vmax = max(vmax, abs(qd[i]))
        if vmax > qd_bound:
            status[b] = 2 * k + 1
            break
        t = k * dt
        # Tick length as the NumPy steps compute it (t - t_prev; 0 at the first tick).
        h = t - (k - 1) * dt if k > 0 else 0.0
        law(t, h, q, qd, R[s, ir], Gb, Zb, Pc, mdh, W, S, tau)
        for i in range(n):
            if tau[i] > tlim[i]:
                tau[i] = tlim[i]
            elif tau[i] < -tlim[i]:
                tau[i] = -tlim[i]
        _accel(Pp, n, mdh, q, qd, tau, pfric, W, k1v)
        bad = False
        for i in range(n):
            if not np.isfinite(k1v[i]):
                bad = True
        if bad:
            status[b] = 2 * k
            break
        if k % log_every == 0:
            li = k // log_every
            for i in range(n):
                Lq[li, b, i] = q[i]
                Lqd[li, b, i] = qd[i]
                Lqdd[li, b, i] = k1v[i]
                Ltau[li, b, i] = tau[i]
        if k == N:
            break
        h2 = 0.5 * dt
        for i in range(n):
            k1q[i] = qd[i]
            yq[i] = q[i] + h2 * k1q[i]
            yv[i] = qd[i] + h2 * k1v[i]
        _accel(Pp, n, mdh, yq, yv, tau, pfric, W, k2v)
        for i in range(n):
            k2q[i] = yv[i]
        for i in range(n):
            yq[i] = q[i] + h2 * k2q[i]
            yv[i] = qd[i] + h2 * k2v[i]
        _accel(Pp, n, mdh, yq, yv, tau, pfric, W, k3v)
        for i in range(n):
            k3q[i] = yv[i]
        for i in range(n):
            yq[i] = q[i] + dt * k3q[i]
            yv[i] = qd[i] + dt * k3v[i]
        _accel(Pp, n, mdh, yq, yv, tau, pfric, W, k4v)
        for i in range(n):
            k4q[i] = yv[i]
        for i in range(n):
            q[i] = q[i] + (dt / 6.0) * (k1q[i] + 2.0 * k2q[i] + 2.0 * k3q[i] + k4q[i])
            qd[i] = qd[i] + (dt / 6.0) * (k1v[i] + 2.0 * k2v[i] + 2.0 * k3v[i] + k4v[i])
    for i in range(n):
        x[b, i] = q[i]
        x[b, n + i] = qd[i]


_ENTRY = {}


def _chunk_entry():
    """The compiled entry point of ``_chunk`` for :data:`_CHUNK_SIG` (compiled or loaded once).

    Calling the dispatcher with a law would specialise it on that law's
    dispatcher type (recompiled in every process); the entry point of the
    explicit signature converts the law to a function pointer instead.
    """
    ep = _ENTRY.get("chunk")
    if ep is None:
        _chunk.compile(_CHUNK_SIG)
        ep = _ENTRY["chunk"] = _chunk.overloads[_CHUNK_SIG.args].entry_point
    return ep


def _law_pointer(law):
    """``law`` compiled for :data:`armtrack._fused.LAW_SIG` (loaded from its cache when warm)."""
    if not hasattr(law, "compile") or not hasattr(law, "overloads"):
        raise InputError(f"FUSED_LAW must be a numba.njit function, got {type(law).__name__}",
                         path="controller")
    if _fused.LAW_SIG.args not in law.overloads:
        law.compile(_fused.LAW_SIG)
    return law


# ---------------------------------------------------------------------------
# Dispatch
# ---------------------------------------------------------------------------
def _family_label(family) -> str:
    name = getattr(family, "__dict__", {}).get("name", "") or ""      # registered name (not inherited)
    return f"{family.__name__} ({name!r})" if name else family.__name__


def fused_law(family, params) -> tuple[object | None, str | None]:
    """The compiled law of ``family`` for ``params``, or why there is none.

    A family declares, on its own class (not inherited: a subclass may
    change ``step``), ``FUSED_LAW``, ``FUSED_FIELDS``, ``FUSED_REFERENCE`` and
    ``fused_setup`` (the contract of :mod:`armtrack._fused`).  Every field of
    the params dataclass must be declared.  A family that also declares
    ``FUSED_SOA`` (one of :data:`SOA_KERNELS`) must declare exactly the fields
    that struct-of-arrays kernel reads.

    Returns
    -------
    (law, None) or (None, reason)
    """
    label = _family_label(family)
    own = getattr(family, "__dict__", {})
    law, declared = own.get("FUSED_LAW"), own.get("FUSED_FIELDS")
    if law is None or declared is None:
        return None, f"controller family {label} has no fused kernel (no FUSED_LAW / FUSED_FIELDS)"
    if "FUSED_REFERENCE" not in own or "fused_setup" not in own:
        return None, f"controller family {label} declares FUSED_LAW without FUSED_REFERENCE / fused_setup"
    if not dataclasses.is_dataclass(params) or isinstance(params, type):
        return None, f"controller family {label}: params {type(params).__name__} is not a dataclass instance"
    names = [f.name for f in dataclasses.fields(params)]
    missing = [nm for nm in names if nm not in declared]
    if missing:
        return None, (f"controller family {label}: the fused kernel does not implement Params "
                      f"field(s) {', '.join(missing)} (FUSED_FIELDS = {sorted(declared)})")
    soa = own.get("FUSED_SOA")
    if soa is not None and SOA_KERNELS.get(soa) != frozenset(declared):
        return None, (f"controller family {label} declares FUSED_SOA {soa!r}, whose kernel reads "
                      f"{sorted(SOA_KERNELS.get(soa, ()))}, not FUSED_FIELDS {sorted(declared)}")
    return law, None


def _links(robot):
    return [(ln.a, ln.alpha, ln.d, ln.theta, ln.offset, bool(ln.is_prismatic)) for ln in robot.links]


def why_not(robot, family, params, plant, integrator, estimator, sched, controller_robot,
            controller_inertials, kc, ks, sensor_delay, actuator_delay, reference,
            energy_bound) -> str | None:
    """None when the fused loop implements exactly this configuration, else the reason it does not."""
    from armtrack.sim.plants import RigidBodyPlant
    _, reason = fused_law(family, params)             # first: the message names the family
    if reason is not None:
        return reason
    if type(plant) is not RigidBodyPlant:
        return f"plant {type(plant).__name__} (the fused loop integrates RigidBodyPlant only)"
    if integrator != "rk4":
        return f"integrator {integrator!r} (the fused loop uses 'rk4')"
    if estimator is not None:
        return "an estimator"
    if sched.active:
        return "disturbances"
    if energy_bound is not None:
        return "energy_bound"
    if kc != 1 or ks != 1:
        return "control / sensor rate below the plant rate"
    if sensor_delay or actuator_delay:
        return "sensor / actuator delay"
    if not hasattr(reference, "sample"):
        return "a reference without sample(ts)"
    if robot.closed_form is not None:
        return f"closed-form dynamics ({robot.name})"
    c_robot = robot if controller_robot is None else controller_robot
    if c_robot.closed_form is not None:
        return f"closed-form controller model ({c_robot.name})"
    if c_robot.n != robot.n or not (_links(c_robot) == _links(robot)
                                    and c_robot.convention == robot.convention
                                    and np.array_equal(c_robot.base, robot.base)
                                    and np.array_equal(c_robot.gravity, robot.gravity)):
        return "a controller model whose geometry differs from the plant's"
    return None


def can_use(*args, **kwargs) -> bool:
    """True when the fused loop implements exactly this configuration (arguments of :func:`why_not`)."""
    return why_not(*args, **kwargs) is None


#: Smallest batch for which ``run(layout="auto")`` uses the struct-of-arrays kernel
#: (:mod:`armtrack.sim._numba_soa`); below it the per-episode loop is as fast.
SOA_MIN_B = 16


def run(robot, family, params, reference, plant, q0, qd0, B, N, dt, log_every, qd_bound, meta,
        controller_robot=None, controller_inertials=None, layout="auto"):
    """Run the fused loop and return a RunLog (without reference / tool columns).

    Parameters
    ----------
    q0, qd0 : (B, n) ndarray
        Initial state (rad or m, rad/s or m/s).
    B, N : int
        Episodes and plant steps; dt (s) the plant step.
    layout : {"auto", "episode", "soa"}
        The kernel: "episode" (one episode per thread, scalar code over the
        robot kernels and the family's compiled law), "soa" (episodes
        innermost, SIMD across episodes, see :mod:`armtrack.sim._numba_soa`;
        families declaring ``FUSED_SOA`` only) or "auto" ("soa" when the
        family has it and ``B >= SOA_MIN_B``).  Both compute the same thing
        to rounding.

    Returns
    -------
    RunLog
        q, qd, qdd, tau of shape (T, B, n), ``T = N // log_every + 1``.
    """
    if layout not in ("auto", "episode", "soa"):
        raise InputError(f"expected layout 'auto', 'episode' or 'soa', got {layout!r}", path="layout")
    law, reason = fused_law(family, params)
    if reason is not None:
        raise InputError(f"no fused Numba path: {reason}", path="controller")
    soa = family.__dict__.get("FUSED_SOA")
    if layout == "soa" and soa is None:
        raise InputError(f"layout 'soa': controller family {_family_label(family)} has no "
                         f"struct-of-arrays kernel (FUSED_SOA)", path="layout")
    use_soa = soa is not None and (layout == "soa" or (layout == "auto" and B >= SOA_MIN_B))
    from armtrack.control.base import as_gain
    from armtrack.robot.dynamics import inertials_of
    from armtrack.sim.reference import sample_reference
    from armtrack.sim.runlog import RunLog
    n = robot.n
    mdh = int(robot.convention == "mdh")
    PP = pack_plant(robot, plant.inertials, B, "plant.inertials")
    c_robot = robot if controller_robot is None else controller_robot
    setup = family.fused_setup(params, c_robot, B, np.asarray(q0, float), np.asarray(qd0, float),
                               controller_inertials)
    if not isinstance(setup, _fused.FusedSetup) or setup.G.shape[0] != B or setup.Z.shape[0] != B:
        raise InputError(f"{_family_label(family)}.fused_setup must return a FusedSetup with "
                         f"{B} rows", path="controller")
    if setup.model:
        # The controller's model: its own inertials (payloads are not told to it).
        c_in = inertials_of(c_robot) if controller_inertials is None else controller_inertials
        PC = pack_plant(c_robot, c_in, B, "controller_inertials")
    else:
        PC = PP
    pfric = _FRIC_SIGN if plant.has_friction else 0
    tlim = plant.tlim if plant.saturate else np.full(n, np.inf)
    tlim = np.ascontiguousarray(np.broadcast_to(tlim, (n,)) if np.ndim(tlim) <= 1 else tlim[0], float)
    T = N // log_every + 1
    Lq, Lqd, Lqdd, Ltau = (np.empty((T, B, n)) for _ in range(4))
    x = np.ascontiguousarray(np.concatenate([q0, qd0], axis=1))
    status = np.full(B, -1, dtype=np.int64)
    nw = _dn.work_size(n)
    fields = tuple(family.__dict__["FUSED_REFERENCE"])
    if use_soa:
        from armtrack.sim import _numba_soa
        geo7, base, grav, pin = _numba_soa.from_packed(PP, n)
        cin = pin if PC is PP else _numba_soa.from_packed(PC, n)[3]
        share = all(np.array_equal(a, b) for a, b in zip(pin, cin))
        Kp, Kd = as_gain(params.Kp, B, n, "Kp"), as_gain(params.Kd, B, n, "Kd")
        if soa == "computed_torque":
            ctype, cfric = _CT, bool(params.friction_comp)
        else:
            ctype, cfric = (_PD_G if params.gravity_comp else _PD), False
    else:
        chunk = _chunk_entry()
        law = _law_pointer(law)
    CH = 512
    for k0 in range(0, N + 1, CH):
        ns = min(CH, N + 1 - k0)
        R = _reference_rows(sample_reference(reference, (k0 + np.arange(ns)) * dt), fields, ns, B, n)
        if use_soa:
            rq, rqd, rqdd = (np.ascontiguousarray(R[:, :, j * n:(j + 1) * n]) for j in range(3))
            _numba_soa.run_blocks(k0, ns, N, x, geo7, mdh, base, grav, pin, plant.has_friction, cin,
                                  share, cfric, ctype, Kp, Kd, tlim, rq, rqd, rqdd, dt, log_every,
                                  qd_bound, Lq, Lqd, Lqdd, Ltau, status)
        else:
            chunk(k0, ns, N, x, mdh, PP, pfric, PC, law, setup.G, setup.Z, tlim, R, dt, log_every,
                  qd_bound, Lq, Lqd, Lqdd, Ltau, status, nw)
        if np.any(status >= 0):
            b = int(np.argmax(status >= 0))
            k, kind = divmod(int(status[b]), 2)
            what = f"|qd| exceeded {qd_bound:g}" if kind else "state became NaN/inf"
            raise DivergenceError(f"{what} in episode {b}", t=k * dt,
                                  state={"episode": b, "q": x[b, :n].copy(), "qd": x[b, n:].copy()})
    return RunLog(t=np.arange(T) * (log_every * dt), q=Lq, qd=Lqd, qdd=Lqdd, tau=Ltau, meta=meta)


def _reference_rows(r, fields, ns, B, n) -> np.ndarray:
    """The reference fields ``fields`` of sample ``r`` packed as (ns, Br, len(fields) n), Br 1 or B.

    The first field is required; a missing later one is zeros (as the NumPy
    steps default ``qd_d`` and ``qdd_d``).  Exact C layout: the kernel indexes
    without bounds checks.
    """
    vals = [getattr(r, f) for f in fields]
    if vals[0] is None:
        raise InputError(f"this controller needs reference field {fields[0]!r}", path=f"reference.{fields[0]}")
    vals = [None if v is None else np.asarray(v, float) for v in vals]
    Br = max(v.shape[1] if v.ndim == 3 else 1 for v in vals if v is not None)
    if Br not in (1, B):
        raise InputError(f"reference has {Br} episodes, the run {B}", path="reference")
    R = np.zeros((ns, Br, len(fields) * n))
    for j, v in enumerate(vals):
        if v is not None:
            v = v.reshape(ns, -1, v.shape[-1]) if v.ndim == 3 else v.reshape(ns, 1, -1)
            R[:, :, j * n:(j + 1) * n] = v
    return R


# The kernels above call robot/_dynamics_numba's: recompile when that file changes.
from armtrack import _numba_cache  # noqa: E402
from armtrack.robot import _dynamics_numba as _dep_dyn  # noqa: E402

_numba_cache.guard(globals(), _dep_dyn)
