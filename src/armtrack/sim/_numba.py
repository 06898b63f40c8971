"""Fused Numba loop: a compiled plant + a compiled control law + RK4.

The same math as the NumPy path of :func:`armtrack.sim.simulate` (tested
equal to rounding), step for step in its order: measure (``plant.measured``),
check divergence, compute the controller's command from the measurement and
the reference, saturate it (``plant.applied``), evaluate the state
derivative, log, take one RK4 step with the command held, project.  Used
only when the configuration has nothing the fused loop lacks (no delays, no
disturbances but payload steps, no estimator, a controller family whose every
Params field its compiled law implements and, for a closed-form controller
model, whose law reads that closed form); see :func:`why_not` /
:func:`can_use`.

Plants: :class:`~armtrack.sim.plants.RigidBodyPlant` of a physical chain or
of the ``liu2link`` closed form, and every servo model of
:class:`~armtrack.sim.plants.KinematicPlant`, as the compiled functions of
:mod:`armtrack.sim._plants_numba` (:func:`fused_plant`).  A payload step
(:class:`~armtrack.sim.disturbances.PayloadStep`) swaps the plant's packed
rows between two chunks of steps (:func:`run`).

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
from armtrack.sim import _plants_numba as _pn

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
def pack_rows(robot, inertials, B: int, path: str = "inertials") -> tuple[int, np.ndarray]:
    """Flat kernel parameters for B episodes, physical chain or closed form.

    Parameters
    ----------
    robot : Robot
    inertials : Inertials
        Unbatched, or batched with batch shape ``(1,)`` or ``(B,)`` (one
        parameter set per episode).
    B : int
        Episodes of the run.

    Returns
    -------
    kind : int
        ``_dynamics_numba._KIND_PHYS`` (link inertias) or ``_KIND_LIU``.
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
    return kind, np.ascontiguousarray(P2)


def pack_plant(robot, inertials, B: int, path: str = "inertials") -> np.ndarray:
    """Flat kernel parameters of a physical chain for B episodes (:func:`pack_rows`, link inertias only).

    Returns
    -------
    P2 : (Bp, K) float64, C-contiguous
        ``Bp = 1`` (shared) or ``B``; the layout of
        :func:`armtrack.robot._dynamics_numba.pack_params`.
    """
    kind, P2 = pack_rows(robot, inertials, B, path)
    if kind != _dn._KIND_PHYS:
        raise InputError(f"the fused loop needs a physical chain, {robot.name} is a closed form", path=path)
    return P2


# ---------------------------------------------------------------------------
# The fused loop
# ---------------------------------------------------------------------------
@nb.njit(cache=True, parallel=True)
def _chunk(k0, nsteps, N, x, mdh, PP, PC, rhs, outputs, measured, applied, project, law, G, Z, C,
           R, NZ, dt, kc, ks, log_every, qd_bound, Lq, Lqd, Lqdd, Ltau, status, nw):
    B = x.shape[0]
    for bb in nb.prange(B):
        # The episode body is a separate function so that no per-episode
        # scratch allocation can be hoisted out of the parallel loop.
        _episode(np.int64(bb), k0, nsteps, N, x, mdh, PP, PC, rhs, outputs, measured, applied, project,
                 law, G, Z, C, R, NZ, dt, kc, ks, log_every, qd_bound, Lq, Lqd, Lqdd, Ltau, status, nw)


_F2, _F3, _V = types.float64[:, ::1], types.float64[:, :, ::1], types.float64[::1]
#: Explicit signature of :func:`_chunk`: the plant's five functions and the law are
#: first-class functions (function pointers), so one compiled, cached loop serves
#: every plant and every family.
_CHUNK_SIG = types.void(types.int64, types.int64, types.int64, _F2, types.int64, _F2, _F2,
                        *(types.FunctionType(s) for s in _pn.SIGS), _fused.LAW_TYPE, _F2, _F2, _F2,
                        _F3, _F3, types.float64, types.int64, types.int64, types.int64, types.float64,
                        _F3, _F3, _F3, _F3, types.int64[::1], types.int64)


@nb.njit(cache=True)
def _episode(b, k0, nsteps, N, x, mdh, PP, PC, rhs, outputs, measured, applied, project, law, G, Z, C,
             R, NZ, dt, kc, ks, log_every, qd_bound, Lq, Lqd, Lqdd, Ltau, status, nw):
    """Steps ``k0 .. k0 + nsteps - 1`` of episode b, in the order of the NumPy loop:
    measure, check, sample the sensor (every ks steps), control (every kc steps, the
    command held between), saturate, derivative, log, RK4 with the command held, project.

    ``C[b]`` carries ``[previous applied command, held command, held measured q, qd]``
    (4n) from one chunk to the next.  ``NZ`` (nsteps or 1, B or 1, 2n) is additive
    measurement noise ``[dq, dqd]`` at the sensor ticks (zeros without noise).
    """
    n = C.shape[1] // 4
    m = x.shape[1]
    if status[b] >= 0:
        return
    Pp = PP[min(b, PP.shape[0] - 1)]            # Bx is 1 or B
    Pc = PC[min(b, PC.shape[0] - 1)]
    ir = min(b, R.shape[1] - 1)
    inz, lnz = min(b, NZ.shape[1] - 1), NZ.shape[0] - 1
    # Per-episode copies of what the steps write (the law's state Z, the carried
    # C): rows of neighbouring episodes share cache lines, and writing them in
    # place every step from several threads (false sharing) costs more than the
    # steps.  Written back after the chunk.
    Gb, Zb, Cb = G[b].copy(), Z[b].copy(), C[b].copy()
    up, cmd, mq, mqd = Cb[0:n], Cb[n:2 * n], Cb[2 * n:3 * n], Cb[3 * n:4 * n]
    W = np.empty(nw)                            # robot-kernel workspace (shared by plant and law)
    S = np.empty(_fused.SCRATCH_PER_JOINT * n)  # the law's scratch
    xs = np.empty(m)
    q, qd, u = np.empty(n), np.empty(n), np.empty(n)
    lq, lqd, lqdd = np.empty(n), np.empty(n), np.empty(n)
    k1, k2, k3, k4, y = np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    for j in range(m):
        xs[j] = x[b, j]
    for s in range(nsteps):
        k = k0 + s
        if k > N:
            break
        measured(Pp, xs, up, q, qd)
        bad = False
        for j in range(m):
            if not np.isfinite(xs[j]):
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
        if k % ks == 0:
            nzr = NZ[min(s, lnz), inz]
            for i in range(n):
                mq[i] = q[i] + nzr[i]
                mqd[i] = qd[i] + nzr[n + i]
        if k % kc == 0:
            t = k * dt
            # Tick length as the NumPy steps compute it (t - t_prev; 0 at the first tick).
            h = t - (k - kc) * dt if k > 0 else 0.0
            law(t, h, mq, mqd, R[s, ir], Gb, Zb, Pc, mdh, W, S, cmd)
        for i in range(n):
            u[i] = cmd[i]
        applied(Pp, u)
        rhs(Pp, mdh, xs, u, W, k1)
        bad = False
        for j in range(m):
            if not np.isfinite(k1[j]):
                bad = True
        if bad:
            status[b] = 2 * k
            break
        if k % log_every == 0:
            li = k // log_every
            outputs(Pp, xs, u, k1, lq, lqd, lqdd)
            for i in range(n):
                Lq[li, b, i] = lq[i]
                Lqd[li, b, i] = lqd[i]
                Lqdd[li, b, i] = lqdd[i]
                Ltau[li, b, i] = u[i]
        for i in range(n):
            up[i] = u[i]
        if k == N:
            break
        h2 = 0.5 * dt
        for j in range(m):
            y[j] = xs[j] + h2 * k1[j]
        rhs(Pp, mdh, y, u, W, k2)
        for j in range(m):
            y[j] = xs[j] + h2 * k2[j]
        rhs(Pp, mdh, y, u, W, k3)
        for j in range(m):
            y[j] = xs[j] + dt * k3[j]
        rhs(Pp, mdh, y, u, W, k4)
        for j in range(m):
            xs[j] = xs[j] + (dt / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        project(Pp, xs)
    for j in range(m):
        x[b, j] = xs[j]
    for j in range(Zb.shape[0]):
        Z[b, j] = Zb[j]
    for j in range(4 * n):
        C[b, j] = Cb[j]


_ENTRY = {}


def _entry(fn, sig):
    """The compiled entry point of ``fn`` for the explicit signature ``sig`` (compiled or loaded once).

    Calling the dispatcher with a law would specialise it on that law's
    dispatcher type (recompiled in every process); the entry point of the
    explicit signature converts each function argument to a pointer instead.
    """
    ep = _ENTRY.get(fn)
    if ep is None:
        fn.compile(sig)
        ep = _ENTRY[fn] = fn.overloads[sig.args].entry_point
    return ep


def _pointer(fn, sig, what):
    """``fn`` compiled for ``sig`` (loaded from its cache when warm), ready to pass as a pointer."""
    if not hasattr(fn, "compile") or not hasattr(fn, "overloads"):
        raise InputError(f"{what} must be a numba.njit function, got {type(fn).__name__}", path="controller")
    if sig.args not in fn.overloads:
        fn.compile(sig)
    return fn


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
    from armtrack.sim.plants import KinematicPlant, RigidBodyPlant
    _, reason = fused_law(family, params)             # first: the message names the family
    if reason is not None:
        return reason
    if type(plant) not in (RigidBodyPlant, KinematicPlant):
        return (f"plant {type(plant).__name__} (the fused loop integrates RigidBodyPlant and "
                f"KinematicPlant)")
    if integrator != "rk4":
        return f"integrator {integrator!r} (the fused loop uses 'rk4')"
    if estimator is not None:
        return "an estimator"
    if sched.forces or sched.noises:
        return "force / impulse / torque-noise disturbances (the fused loop takes payload steps only)"
    if energy_bound is not None:
        return "energy_bound"
    if sensor_delay or actuator_delay:
        return "sensor / actuator delay"
    if not hasattr(reference, "sample"):
        return "a reference without sample(ts)"
    cf = robot.closed_form
    if cf is not None and type(plant) is RigidBodyPlant and cf.kind not in _pn.CLOSED_FORM_PLANTS:
        return f"closed-form dynamics {cf.kind!r} ({robot.name})"
    c_robot = robot if controller_robot is None else controller_robot
    ccf = c_robot.closed_form
    if ccf is not None and ccf.kind not in family.__dict__.get("FUSED_CLOSED_FORMS", ()):
        return (f"closed-form controller model ({c_robot.name}): the fused law of "
                f"{_family_label(family)} reads physical chains only (FUSED_CLOSED_FORMS)")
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
#: (:mod:`armtrack.sim._numba_soa`).  Measured on the 3-DOF arm of seed 003 (computed torque, RK4, 10 s at
#: 1 kHz, 2-core AVX2): the per-episode loop takes 0.05 / 0.22 / 0.50 s for B = 1 / 4 / 10, the SoA kernel
#: 0.19-0.20 s for each, so B = 4 would be the crossover for warm runs.  But the SoA kernel's first compile costs
#: ~70 s per joint count (against a few seconds for a law), and a threshold of 4 made every small batch of a new
#: joint count pay it (a 12-run sweep on planar2: 76 s, the CI's test suite several minutes), so it stays at 16.
SOA_MIN_B = 16


def run(robot, family, params, reference, plant, q0, qd0, B, N, dt, log_every, qd_bound, meta,
        controller_robot=None, controller_inertials=None, layout="auto", kc=1, ks=1, noise=None,
        sched=None):
    """Run the fused loop and return a RunLog (without reference / tool columns).

    Parameters
    ----------
    q0, qd0 : (B, n) ndarray
        Initial state (rad or m, rad/s or m/s).
    B, N : int
        Episodes and plant steps; dt (s) the plant step.
    kc, ks : int
        Control and sensor periods in plant steps (the command and the
        measurement are held in between, as in the NumPy loop).
    noise : armtrack.sim.simulator.SensorNoise, optional
        Measurement noise, drawn in the same blocks as the NumPy loop.
    sched : armtrack.sim.disturbances.Schedule, optional
        Payload steps only (:func:`why_not` refuses the other disturbances):
        the plant's packed rows are swapped at each payload step, the chunks
        of steps cut there, so step k integrates with
        ``sched.inertials_at(k)`` as in the NumPy loop; the log gets
        ``extra["payload"]`` (T, B) as there.
    layout : {"auto", "episode", "soa"}
        The kernel: "episode" (one episode per thread, scalar code over the
        robot kernels and the family's compiled law), "soa" (episodes
        innermost, SIMD across episodes, see :mod:`armtrack.sim._numba_soa`;
        families declaring ``FUSED_SOA`` on physical chains only) or "auto"
        ("soa" when the family has it and ``B >= SOA_MIN_B``).  Both compute
        the same thing to rounding.

    Returns
    -------
    RunLog
        q, qd, qdd, tau of shape (T, B, n), ``T = N // log_every + 1``.

    Raises
    ------
    DivergenceError
        The earliest step at which an episode's state or derivative became
        NaN / inf or ``|qd| > qd_bound`` (lowest episode first among equal
        steps), unless the family's ``fused_error`` names the cause (e.g. a
        singular task Jacobian, as the NumPy step raises it).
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
    from armtrack.reference import sample_reference
    from armtrack.sim.runlog import RunLog
    n = robot.n
    mdh = int(robot.convention == "mdh")
    q0, qd0 = np.asarray(q0, float), np.asarray(qd0, float)
    payloads = [] if sched is None else list(sched.payloads)
    inr0 = sched.inertials_at(0) if payloads else getattr(plant, "inertials", None)
    funcs, PP, x, U = fused_plant(plant, robot, B, q0, qd0, family.command_type, inr0)
    c_robot = robot if controller_robot is None else controller_robot
    setup = family.fused_setup(params, c_robot, B, q0, qd0, controller_inertials)
    if not isinstance(setup, _fused.FusedSetup) or setup.G.shape[0] != B or setup.Z.shape[0] != B:
        raise InputError(f"{_family_label(family)}.fused_setup must return a FusedSetup with "
                         f"{B} rows", path="controller")
    if setup.model:
        # The controller's model: its own inertials (payloads are not told to it).
        c_in = inertials_of(c_robot) if controller_inertials is None else controller_inertials
        ckind, PC = pack_rows(c_robot, c_in, B, "controller_inertials")
        if ckind != _dn._KIND_PHYS and c_robot.closed_form.kind not in family.__dict__.get(
                "FUSED_CLOSED_FORMS", ()):
            raise InputError(f"the fused law of {_family_label(family)} needs a physical chain as its "
                             f"model, {c_robot.name} is a closed form", path="controller_robot")
    else:
        PC = np.zeros((1, 1))                   # never read by a law without a model
    T = N // log_every + 1
    Lq, Lqd, Lqdd, Ltau = (np.empty((T, B, n)) for _ in range(4))
    status = np.full(B, -1, dtype=np.int64)
    nw = max(_dn.work_size(n), 2 * n)
    fields = tuple(family.__dict__["FUSED_REFERENCE"])
    custom_ref = family.__dict__.get("fused_reference")
    tl = plant.tlim if getattr(plant, "saturate", False) else np.full(n, np.inf)
    use_soa = (use_soa and plant.command_type == "torque" and np.ndim(tl) <= 1 and kc == ks == 1
               and noise is None and robot.closed_form is None and c_robot.closed_form is None)
    if use_soa:
        from armtrack.sim import _numba_soa
        cin = None if not setup.model else _numba_soa.from_packed(PC, n)[3]
        Kp, Kd = as_gain(params.Kp, B, n, "Kp"), as_gain(params.Kd, B, n, "Kd")
        tlim = np.ascontiguousarray(np.broadcast_to(tl, (n,)), float)
        if soa == "computed_torque":
            ctype, cfric = _CT, bool(params.friction_comp)
        else:
            ctype, cfric = (_PD_G if params.gravity_comp else _PD), False

        def soa_plant(inr):
            geo7, base, grav, pin = _numba_soa.from_packed(pack_plant(robot, inr, B, "plant.inertials"), n)
            c = pin if cin is None else cin
            return geo7, base, grav, pin, c, all(np.array_equal(a, b) for a, b in zip(pin, c))
        soa_args = soa_plant(inr0)
    else:
        chunk = _entry(_chunk, _CHUNK_SIG)
        funcs = tuple(_pointer(f, sg, "a fused plant function") for f, sg in zip(funcs, _pn.SIGS))
        law = _pointer(law, _fused.LAW_SIG, "FUSED_LAW")
        Cc = np.ascontiguousarray(np.concatenate([U, np.zeros((B, 3 * n))], axis=1))
        zeros_nz = np.zeros((1, 1, 2 * n))
    # Chunks of at most CH steps, cut at the payload steps (the plant rows change there).  Each chunk call
    # costs ~1 ms of fixed overhead (the six function arguments are converted to pointers by the entry
    # point), so the chunk is as long as a ~32 MB reference block allows: 512 steps at B = 1,000, 16,384
    # at B = 1 (the values do not depend on the chunking).
    CH = 512 * int(np.clip((1 << 22) // (512 * B * 3 * n), 1, 32))
    cuts = sorted(set(range(0, N + 1, CH)) | {k for k, _ in payloads if 0 < k <= N} | {N + 1})
    inr = inr0
    for k0, k1 in zip(cuts[:-1], cuts[1:]):
        ns = k1 - k0
        if payloads:
            now = sched.inertials_at(k0)
            if now is not inr:
                inr = now
                if use_soa:
                    soa_args = soa_plant(inr)
                else:
                    PP = fused_plant(plant, robot, B, q0, qd0, family.command_type, inr)[1]
        ts = (k0 + np.arange(ns)) * dt
        r = sample_reference(reference, ts)
        R = (_reference_rows(r, fields, ns, B, n) if custom_ref is None
             else _check_rows(custom_ref(params, r, ts, B, n), ns, B, family))
        if use_soa:
            geo7, base, grav, pin, cin_k, share = soa_args
            rq, rqd, rqdd = (np.ascontiguousarray(R[:, :, j * n:(j + 1) * n]) for j in range(3))
            _numba_soa.run_blocks(k0, ns, N, x, geo7, mdh, base, grav, pin, plant.has_friction, cin_k,
                                  share, cfric, ctype, Kp, Kd, tlim, rq, rqd, rqdd, dt, log_every,
                                  qd_bound, Lq, Lqd, Lqdd, Ltau, status)
        else:
            NZ = noise.block(k0, ns) if noise is not None else zeros_nz
            chunk(k0, ns, N, x, mdh, PP, PC, *funcs, law, setup.G, setup.Z, Cc, R, NZ, dt, kc, ks,
                  log_every, qd_bound, Lq, Lqd, Lqdd, Ltau, status, nw)
        if np.any(status >= 0):
            # The earliest stop (as the NumPy loop, which stops at the first bad step), lowest episode first.
            stopped = np.flatnonzero(status >= 0)
            b = int(stopped[np.argmin(status[stopped] // 2)])
            k, kind = divmod(int(status[b]), 2)
            hook = family.__dict__.get("fused_error")
            err = None if hook is None or use_soa else hook(params, c_robot, setup.Z[b], b, k * dt)
            if err is not None:
                raise err
            what = f"|qd| exceeded {qd_bound:g}" if kind else "state became NaN/inf"
            state = {"episode": b, "q": x[b, :n].copy()}
            if x.shape[1] == 2 * n:
                state["qd"] = x[b, n:].copy()
            raise DivergenceError(f"{what} in episode {b}", t=k * dt, state=state)
    extra = {}
    if payloads:
        extra["payload"] = _payload_log(payloads, T, B, log_every)
    return RunLog(t=np.arange(T) * (log_every * dt), q=Lq, qd=Lqd, qdd=Lqdd, tau=Ltau, extra=extra, meta=meta)


def _payload_log(payloads, T, B, log_every) -> np.ndarray:
    """(T, B) payload mass at the logged steps (``Schedule.payload_mass_at``, vectorised)."""
    ks = np.arange(T) * log_every
    out = np.zeros((T, B))
    for kk, ev in payloads:                     # sorted by step: a later event replaces an earlier one
        out[ks >= kk] = np.broadcast_to(np.asarray(ev.mass, float), (B,))
    return out


def fused_plant(plant, robot, B, q0, qd0, command_type, inertials=None):
    """The compiled functions, packed rows and initial state of ``plant`` for the fused loop.

    Parameters
    ----------
    inertials : Inertials, optional
        The rigid-body plant's inertials (default ``plant.inertials``; a
        payload step passes the inertials with the payload).

    Returns
    -------
    funcs : tuple of 5 compiled functions
        ``(rhs, outputs, measured, applied, project)`` of :mod:`armtrack.sim._plants_numba`:
        ``RIGID`` for a physical chain, the closed form's row of
        ``CLOSED_FORM_PLANTS`` (``LIU``) for a closed-form robot, ``KINEMATIC``.
    PP : (Bp, K) float64
        Packed rows, ``Bp`` 1 (shared) or B.
    x : (B, m) float64
        Initial state (``plant.initial_state``).
    U : (B, n) float64
        The applied command before the first tick (the NumPy loop's ``u_prev``):
        ``q0`` for position commands, else zeros, through ``plant.applied``.
    """
    from armtrack.sim.plants import RigidBodyPlant
    n = robot.n
    x = np.ascontiguousarray(plant.initial_state(q0, qd0), dtype=float)
    cmd0 = q0.copy() if command_type == "position" else np.zeros((B, n))
    U = np.ascontiguousarray(np.broadcast_to(plant.applied(cmd0), (B, n)), dtype=float)
    if type(plant) is RigidBodyPlant:
        kind, P = pack_rows(robot, plant.inertials if inertials is None else inertials, B, "plant.inertials")
        if kind == _dn._KIND_PHYS:
            funcs = _pn.RIGID
        else:
            funcs = _pn.CLOSED_FORM_PLANTS.get(robot.closed_form.kind)
            if funcs is None or P.shape[1] != _pn.LIU_ROW:
                raise InputError(f"the fused loop has no plant for closed form {robot.closed_form.kind!r}",
                                 path="plant")
        tl = plant.tlim if plant.saturate else np.full(n, np.inf)
        tl = np.broadcast_to(np.asarray(tl, float), (B, n) if np.ndim(tl) > 1 else (n,))
        Bp = max(P.shape[0], tl.shape[0] if tl.ndim > 1 else 1)
        PP = np.empty((Bp, P.shape[1] + 1 + n))
        PP[:, :P.shape[1]] = P
        PP[:, P.shape[1]] = _FRIC_SIGN if plant.has_friction else 0
        PP[:, P.shape[1] + 1:] = tl
        return funcs, np.ascontiguousarray(PP), x, U
    mode = _pn.KIN_MODES[(plant.command_type, plant.order)]
    cols = [np.broadcast_to(np.asarray(v, float), (B, n)) for v in (plant.T, plant.wn, plant.zeta, plant.vlim)]
    PP = np.concatenate([np.full((B, 1), float(mode))] + cols, axis=1)
    return _pn.KINEMATIC, np.ascontiguousarray(PP), x, U


def _check_rows(R, ns, B, family) -> np.ndarray:
    R = np.ascontiguousarray(R, dtype=float)
    if R.ndim != 3 or R.shape[0] != ns or R.shape[1] not in (1, B):
        raise InputError(f"{_family_label(family)}.fused_reference must return ({ns}, 1 or {B}, nr) "
                         f"rows, got {R.shape}", path="controller")
    return R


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


# The loop's machine code holds armtrack._fused's constants (the law's scratch size)
# and, through the SoA driver, nothing else of another module; the plants and laws
# are called through pointers and guard their own caches.
from armtrack import _numba_cache  # noqa: E402

_numba_cache.guard(globals(), _fused)
