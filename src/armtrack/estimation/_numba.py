"""Fused Numba kernel for one bootstrap-SIR step (predict + weight + estimate +
systematic resample), parallel over fixed chunks of particles.

The NumPy path in ``particle.py`` is the reference.  Randomness is consumed
from the generator exactly as there:

* ``noise="generator"``: all process-noise normals in C order of (B, N, d),
  drawn in NumPy before the kernel runs;
* ``noise="counter"``: one uint64 key per episode; the kernel computes normal
  ``j = n r + i`` of episode b from ``(key_b, j)`` alone (the counter-based
  stream of :func:`armtrack.estimation.counter_noise.counter_normals`, same
  arithmetic), inside its parallel loop;

then one uniform per resampled episode, in episode order.  So both paths give
the same particles up to floating-point summation order (tested).

Determinism across thread counts: the particle axis is cut into chunks of
``CHUNK`` particles, a constant.  Every chunk produces partial sums (weight
sum and square sum, first and second moments about a fixed reference point)
relative to its own maximum log-weight; partials are combined serially in
chunk order, and the systematic resampler's output positions are split among
chunks by the same prefix sums.  Nothing depends on which thread ran which
chunk, so one thread and many threads give bit-identical results (tested).

Pass 1 (parallel): propagate, log-likelihood, chunk maximum, then, while the
chunk is still in cache, its weights and partial moments.  Combine (serial,
O(B * chunks)).  Pass 2 (parallel): systematic resampling by chunks (an O(N)
merge per chunk), or the normalized log-weights for episodes not resampled.

Measurement models: a :class:`GaussianMeasurement` (sparse ``H``) or an
:class:`armtrack.sensing.StereoPixelLikelihood` (the per-particle kernel of
:mod:`armtrack.sensing._likelihood_numba`).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import replace

import numba as nb
import numpy as np

from ..errors import InputError
from ..sensing._likelihood_numba import stereo_loglik_one
from .base import Estimate, GaussianMeasurement, draw_normal, draw_uniform, missing_rows, rng_subset
from .motion import LinearMotion
from .counter_noise import ZIG_F, ZIG_K, ZIG_X, _ZIG_R, draw_keys, noise_factor

__all__ = ["sir_step_numba", "CHUNK", "PARALLEL_MIN", "PARALLEL_MIN_THREADS"]

#: Particles per chunk: fixed, so results do not depend on the thread count.
CHUNK = 4096
#: Run the parallel driver from this many particles (B * N) ...
PARALLEL_MIN = 16384
#: ... and this many Numba threads.  On the shared 2-core box, 2 threads won
#: on the best step (about 7 vs 10 ms at N = 1e5) but lost on the median
#: whenever the other core was busy; results are identical either way.
PARALLEL_MIN_THREADS = 4

_KIND_LINEAR = 0
_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_C1 = np.uint64(0xD1B54A32D192ED03)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S8 = np.uint64(8)
_S11 = np.uint64(11)
_S27 = np.uint64(27)
_S30 = np.uint64(30)
_S31 = np.uint64(31)
_U1 = np.uint64(1)
_U255 = np.uint64(255)
_TWO53 = 2.0**-53


def _csr(A: np.ndarray):
    """Row pointers, column indices and values of the nonzeros of A.

    The CV/CA/Singer transition, the Cholesky factor of Q and a selection H
    are mostly zeros; skipping them cuts the per-particle flops about 3x.
    """
    A = np.asarray(A, dtype=float)
    ptr = np.zeros(A.shape[0] + 1, np.int64)
    idx, val = [], []
    for i in range(A.shape[0]):
        nz = np.flatnonzero(A[i])
        idx.extend(nz.tolist())
        val.extend(A[i, nz].tolist())
        ptr[i + 1] = len(idx)
    return ptr, np.asarray(idx, np.int64), np.asarray(val, float)


def _coo(A: np.ndarray):
    """Row indices, column indices and values of the nonzeros of A, row-major order."""
    ptr, idx, val = _csr(A)
    rows = np.repeat(np.arange(len(ptr) - 1), np.diff(ptr)).astype(np.int64)
    return rows, idx, val


# ---------------------------------------------------------------- counter stream


@nb.njit(cache=True, inline="always")
def _mix(z):
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@nb.njit(cache=True, inline="always")
def _word(key, c, jg):
    """``W(key, c, j)`` with ``jg = j * GAMMA`` precomputed."""
    return _mix(_mix(key + c * _C1) + jg)


@nb.njit(cache=True)
def _normal_slow(key, jg, layer, neg, x):
    """The ~1% of normals whose first draw falls outside a layer's core."""
    c = _U1
    while True:
        if layer == 0:
            # Tail beyond r: exponential rejection until acceptance.
            while True:
                u1 = (np.float64(_word(key, c, jg) >> _S11) + 1.0) * _TWO53
                u2 = (np.float64(_word(key, c + _U1, jg) >> _S11) + 1.0) * _TWO53
                c += np.uint64(2)
                a = -math.log(u1) / _ZIG_R
                b = -math.log(u2)
                if b + b > a * a:
                    return -(_ZIG_R + a) if neg else _ZIG_R + a
        u2 = np.float64(_word(key, c, jg) >> _S11) * _TWO53
        c += _U1
        if ZIG_F[layer] + u2 * (ZIG_F[layer + 1] - ZIG_F[layer]) < math.exp(-0.5 * x * x):
            return -x if neg else x
        w = _word(key, c, jg)
        c += _U1
        layer = np.intp(w & _U255)
        neg = ((w >> _S8) & _U1) != 0
        u = np.float64(w >> _S11) * _TWO53
        x = u * ZIG_X[layer]
        if u < ZIG_K[layer]:
            return -x if neg else x


@nb.njit(cache=True, inline="always")
def _normal(key, k0, j):
    """Normal j of the stream with key ``key`` (``k0 = mix(key)``)."""
    jg = np.uint64(j) * _GAMMA
    w = _mix(k0 + jg)
    layer = np.intp(w & _U255)
    neg = ((w >> _S8) & _U1) != 0
    u = np.float64(w >> _S11) * _TWO53
    x = u * ZIG_X[layer]
    if u < ZIG_K[layer]:
        return -x if neg else x
    return _normal_slow(key, jg, layer, neg, x)


# ---------------------------------------------------------------- likelihoods


@nb.njit(cache=True, inline="always")
def _loglik(kind, xr, rr, Pb, S, I):
    """Log-likelihood of one particle, before the peak is subtracted.

    kind 0 (linear Gaussian, folded: ``y = Linv z - (Linv H) x``):
    ``I = [m, nnz, rows (nnz), cols (nnz)]`` of ``A = Linv H``,
    ``Pb = [Linv z (m), A values (nnz)]``; returns ``-|y|^2 / 2`` (already
    relative to the peak).  Otherwise the stereo kernel with its own packing.
    """
    if kind == _KIND_LINEAR:
        m = I[0]
        nnz = I[1]
        for i in range(m):
            rr[i] = Pb[i]
        for k in range(nnz):
            rr[I[2 + k]] -= Pb[m + k] * xr[I[2 + nnz + k]]
        maha = 0.0
        for i in range(m):
            maha += rr[i] * rr[i]
        return -0.5 * maha
    return stereo_loglik_one(xr[0], xr[1], xr[2], kind, Pb, S)


# ---------------------------------------------------------------- passes


@nb.njit(cache=True)
def _chunk1(t, nchunk, x, noise, keys, r, Fp, Fi, Fv, Lp, Li, Lv, kind, P, S, I, peak, miss,
            lwp, xref, out_x, out_l, out_w, part):
    """Pass 1 on chunk t: propagate, weight, chunk max, weights and partial moments.

    ``part[t] = [max l, max ll, sum w, sum w^2, sum w dx (d), sum w dx dx^T (d(d+1)/2)]``
    with ``w = exp(l - max l)``, ``dx = x - xref[b]``.
    """
    B, N, d = out_x.shape
    b = t // nchunk
    c = t - b * nchunk
    start = c * CHUNK
    end = min(N, start + CHUNK)
    e = np.empty(max(r, 1))
    xr = np.empty(d)
    rr = np.empty(max(I[0], 1))
    use_noise = noise.shape[1] > 0
    key = keys[b]
    k0 = _mix(key)
    skip = miss[b]
    pk = peak[b]
    Pb = P[b]
    mloc = -np.inf
    best = -np.inf
    for n in range(start, end):
        if use_noise:
            for k in range(r):
                e[k] = noise[b, n, k]
        else:
            base = n * r
            for k in range(r):
                e[k] = _normal(key, k0, base + k)
        # Row-sorted nonzeros as one flat loop each (no per-row inner loops).
        for i in range(d):
            xr[i] = 0.0
        for k in range(Fv.shape[0]):
            xr[Fp[k]] += Fv[k] * x[b, n, Fi[k]]
        for k in range(Lv.shape[0]):
            xr[Lp[k]] += Lv[k] * e[Li[k]]
        for i in range(d):
            out_x[b, n, i] = xr[i]
        lw = lwp[b, n]
        if skip:
            l = lw
        else:
            ll = _loglik(kind, xr, rr, Pb, S, I) - pk
            if not (ll < np.inf):  # NaN or +inf: no support
                ll = -np.inf
            if ll > best:
                best = ll
            l = lw + ll
        out_l[b, n] = l
        if l > mloc:
            mloc = l
    _chunk_moments(b, start, end, mloc, out_x, out_l, xref, out_w, part[t])
    part[t, 1] = best


@nb.njit(cache=True, inline="always")
def _exp_weight(a):
    # exp underflows to exactly 0 below about -745.13; libm's underflow path
    # (errno, flags) costs some 10x a normal exp, and most particles take it
    # when the likelihood is sharp.
    if a < -746.0:
        return 0.0
    return math.exp(a)


@nb.njit(cache=True)
def _chunk_moments6(b, start, end, mloc, xs, l, xref, out_w, pt):
    """:func:`_chunk_moments` for d = 6 with the 27 sums in registers (same order)."""
    r0, r1, r2, r3, r4, r5 = xref[b, 0], xref[b, 1], xref[b, 2], xref[b, 3], xref[b, 4], xref[b, 5]
    s0 = s2 = a0 = a1 = a2 = a3 = a4 = a5 = 0.0
    c00 = c10 = c11 = c20 = c21 = c22 = c30 = c31 = c32 = c33 = 0.0
    c40 = c41 = c42 = c43 = c44 = c50 = c51 = c52 = c53 = c54 = c55 = 0.0
    for n in range(start, end):
        w = _exp_weight(l[b, n] - mloc)
        out_w[b, n] = w
        s0 += w
        s2 += w * w
        d0 = xs[b, n, 0] - r0
        d1 = xs[b, n, 1] - r1
        d2 = xs[b, n, 2] - r2
        d3 = xs[b, n, 3] - r3
        d4 = xs[b, n, 4] - r4
        d5 = xs[b, n, 5] - r5
        a0 += w * d0
        a1 += w * d1
        a2 += w * d2
        a3 += w * d3
        a4 += w * d4
        a5 += w * d5
        w0, w1, w2, w3, w4, w5 = w * d0, w * d1, w * d2, w * d3, w * d4, w * d5
        c00 += w0 * d0
        c10 += w1 * d0
        c11 += w1 * d1
        c20 += w2 * d0
        c21 += w2 * d1
        c22 += w2 * d2
        c30 += w3 * d0
        c31 += w3 * d1
        c32 += w3 * d2
        c33 += w3 * d3
        c40 += w4 * d0
        c41 += w4 * d1
        c42 += w4 * d2
        c43 += w4 * d3
        c44 += w4 * d4
        c50 += w5 * d0
        c51 += w5 * d1
        c52 += w5 * d2
        c53 += w5 * d3
        c54 += w5 * d4
        c55 += w5 * d5
    vals = (s0, s2, a0, a1, a2, a3, a4, a5, c00, c10, c11, c20, c21, c22, c30, c31, c32, c33,
            c40, c41, c42, c43, c44, c50, c51, c52, c53, c54, c55)
    for k in range(29):
        pt[2 + k] = vals[k]


@nb.njit(cache=True)
def _chunk_moments(b, start, end, mloc, xs, l, xref, out_w, pt):
    d = xs.shape[2]
    for k in range(pt.shape[0]):
        pt[k] = 0.0
    pt[0] = mloc
    if not (mloc > -np.inf):
        for n in range(start, end):
            out_w[b, n] = 0.0
        return
    if d == 6:
        _chunk_moments6(b, start, end, mloc, xs, l, xref, out_w, pt)
        return
    dx = np.empty(d)
    for n in range(start, end):
        w = _exp_weight(l[b, n] - mloc)
        out_w[b, n] = w
        pt[2] += w
        pt[3] += w * w
        for i in range(d):
            dx[i] = xs[b, n, i] - xref[b, i]
            pt[4 + i] += w * dx[i]
        o = 4 + d
        for i in range(d):
            wi = w * dx[i]
            for j in range(i + 1):
                pt[o] += wi * dx[j]
                o += 1


@nb.njit(cache=True, parallel=True)
def _pass1_par(nchunk, x, noise, keys, r, Fp, Fi, Fv, Lp, Li, Lv, kind, P, S, I, peak, miss, lwp, xref,
               out_x, out_l, out_w, part):
    for t in nb.prange(part.shape[0]):
        _chunk1(t, nchunk, x, noise, keys, r, Fp, Fi, Fv, Lp, Li, Lv, kind, P, S, I, peak, miss, lwp, xref,
                out_x, out_l, out_w, part)


@nb.njit(cache=True)
def _pass1_ser(nchunk, x, noise, keys, r, Fp, Fi, Fv, Lp, Li, Lv, kind, P, S, I, peak, miss, lwp, xref,
               out_x, out_l, out_w, part):
    for t in range(part.shape[0]):
        _chunk1(t, nchunk, x, noise, keys, r, Fp, Fi, Fv, Lp, Li, Lv, kind, P, S, I, peak, miss, lwp, xref,
                out_x, out_l, out_w, part)


@nb.njit(cache=True)
def _prior_rows(rows, nchunk, xs, lwp, xref, out_l, out_w, part):
    """Degenerate episodes: prior weights instead (recomputes their pass-1 partials)."""
    N = xs.shape[1]
    for k in range(rows.shape[0]):
        b = rows[k]
        for c in range(nchunk):
            start = c * CHUNK
            end = min(N, start + CHUNK)
            mloc = -np.inf
            for n in range(start, end):
                out_l[b, n] = lwp[b, n]
                if lwp[b, n] > mloc:
                    mloc = lwp[b, n]
            t = b * nchunk + c
            _chunk_moments(b, start, end, mloc, xs, out_l, xref, out_w, part[t])
            part[t, 1] = -np.inf


@nb.njit(cache=True)
def _combine(nchunk, part, check, floor, xref, mean, cov, ess, lse, scale, pref, bad):
    """Serial combination of the chunk partials, in chunk order.

    ``bad[b]``: episode b must fall back to its prior weights (every
    log-likelihood below ``floor``, or no finite log-weight), when ``check[b]``.
    """
    B, d = mean.shape
    s1 = np.empty(d)
    sxx = np.empty(d * (d + 1) // 2)
    for b in range(B):
        t0 = b * nchunk
        M = -np.inf
        best = -np.inf
        for c in range(nchunk):
            M = max(M, part[t0 + c, 0])
            best = max(best, part[t0 + c, 1])
        bad[b] = check[b] and not (best >= floor)
        s2 = 0.0
        s1[:] = 0.0
        sxx[:] = 0.0
        P = 0.0
        pref[b, 0] = 0.0
        for c in range(nchunk):
            pt = part[t0 + c]
            g = math.exp(pt[0] - M) if pt[0] > -np.inf else 0.0
            scale[b, c] = g
            P = P + g * pt[2]
            pref[b, c + 1] = P
            s2 += g * g * pt[3]
            for i in range(d):
                s1[i] += g * pt[4 + i]
            for k in range(sxx.shape[0]):
                sxx[k] += g * pt[4 + d + k]
        if not (P > 0):
            bad[b] = bad[b] or check[b]
            P = 1.0  # only reached by a bad row (recomputed) or an all -inf prior
        lse[b] = M + math.log(P)
        ess[b] = P * P / s2 if s2 > 0 else 0.0
        for i in range(d):
            s1[i] /= P
            mean[b, i] = xref[b, i] + s1[i]
        o = 0
        for i in range(d):
            for j in range(i + 1):
                v = sxx[o] / P - s1[i] * s1[j]
                cov[b, i, j] = v
                cov[b, j, i] = v
                o += 1


@nb.njit(cache=True)
def _bounds(res, u0, pref, N, J):
    """First output index of every chunk of a resampled episode: ``#{j : (j + u0) / N < Pn_c}``."""
    nchunk = pref.shape[1] - 1
    for b in range(res.shape[0]):
        if not res[b]:
            continue
        step = pref[b, nchunk] / N
        J[b, 0] = 0
        J[b, nchunk] = N
        for c in range(1, nchunk):
            pc = pref[b, c]
            j = int(math.ceil(pc / step - u0[b]))
            j = min(max(j, 0), N)
            # The exact predicate of the merge in _chunk2: v_j = (j + u0) * step < pc.
            while j > 0 and (j - 1 + u0[b]) * step >= pc:
                j -= 1
            while j < N and (j + u0[b]) * step < pc:
                j += 1
            J[b, c] = j


@nb.njit(cache=True)
def _chunk2(t, nchunk, res, copy, u0, lse, scale, pref, J, xs, w, out_x, logw):
    """Pass 2 on chunk t: systematic resampling merge, or normalized log-weights."""
    B, N, d = xs.shape
    b = t // nchunk
    c = t - b * nchunk
    start = c * CHUNK
    end = min(N, start + CHUNK)
    if res[b]:
        jlo, jhi = J[b, c], J[b, c + 1]
        step = pref[b, nchunk] / N
        P = pref[b, c]
        g = scale[b, c]
        lnN = -math.log(N)
        i = start
        # The same additions as the chunk's weight sum in pass 1, so the
        # running sum reaches pref[b, c + 1] exactly at the chunk's end.
        acc = 0.0 + w[b, i]
        cum = P + g * acc
        for j in range(jlo, jhi):
            v = (j + u0[b]) * step  # unnormalized systematic point
            while i < end - 1 and cum <= v:
                i += 1
                acc += w[b, i]
                cum = P + g * acc
            for k in range(d):
                out_x[b, j, k] = xs[b, i, k]
            logw[b, j] = lnN
    else:
        L = lse[b]
        for n in range(start, end):
            logw[b, n] = logw[b, n] - L
        if copy:
            for n in range(start, end):
                for k in range(d):
                    out_x[b, n, k] = xs[b, n, k]


@nb.njit(cache=True, parallel=True)
def _pass2_par(nchunk, res, copy, u0, lse, scale, pref, J, xs, w, out_x, logw):
    for t in nb.prange(res.shape[0] * nchunk):
        _chunk2(t, nchunk, res, copy, u0, lse, scale, pref, J, xs, w, out_x, logw)


@nb.njit(cache=True)
def _pass2_ser(nchunk, res, copy, u0, lse, scale, pref, J, xs, w, out_x, logw):
    for t in range(res.shape[0] * nchunk):
        _chunk2(t, nchunk, res, copy, u0, lse, scale, pref, J, xs, w, out_x, logw)


# ---------------------------------------------------------------- driver

_MATS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _motion_mats(motion, counter):
    """CSR forms of F and of the noise factor, cached per (immutable) motion model."""
    hit = _MATS.get(motion)
    if hit is not None and counter in hit:
        return hit[counter]
    L = noise_factor(motion) if counter else np.asarray(motion.Q_sqrt, dtype=float)
    mats = (*_coo(motion.F), *_coo(L), L.shape[1])
    _MATS.setdefault(motion, {})[counter] = mats
    return mats


def _measurement_pack(meas, z, B, R):
    """(kind, P, S, I, peak) for the kernel."""
    if isinstance(meas, GaussianMeasurement):
        m = meas.dim_z
        if R is None:
            Linv = np.broadcast_to(meas._Linv, (B, m, m))
        else:
            try:
                Linv = np.linalg.inv(np.linalg.cholesky(meas.covariance(B, R)))
            except np.linalg.LinAlgError:
                raise InputError("R must be symmetric positive definite") from None
        # Fold Linv into H: one sparse (m, d) product per particle.
        A = Linv @ meas.H  # (B, m, d)
        rows, cols = np.nonzero(np.any(A != 0, axis=0))
        P = np.concatenate([np.einsum("bij,bj->bi", Linv, z), A[:, rows, cols]], axis=1)
        I = np.concatenate([[m, rows.size], rows, cols]).astype(np.int64)
        return _KIND_LINEAR, P, np.zeros(1), I, np.zeros(B)
    from ..sensing import StereoPixelLikelihood
    from ..sensing._likelihood_numba import pack

    if isinstance(meas, StereoPixelLikelihood):
        kind, P, S = pack(meas, z, R)
        peak = np.asarray(meas.log_peak(B, R), dtype=float).reshape(B)
        return kind, P, S, np.zeros(1, np.int64), peak
    raise InputError("the numba backend needs a GaussianMeasurement or a StereoPixelLikelihood")


def _use_parallel(total: int) -> bool:
    return total >= PARALLEL_MIN and nb.get_num_threads() >= PARALLEL_MIN_THREADS


def sir_step_numba(params, state, z, rng, R=None):
    """One bootstrap-SIR step with the fused kernel.

    Same contract as :meth:`armtrack.estimation.BootstrapPF.step`, restricted
    to a :class:`LinearMotion`, systematic resampling and a
    :class:`GaussianMeasurement` or :class:`StereoPixelLikelihood`.
    """
    meas = params.measurement
    if params.resampler != "systematic":
        raise InputError("the numba backend implements systematic resampling only")
    if not isinstance(params.motion, LinearMotion):
        raise InputError("the numba backend needs a LinearMotion")
    x = np.ascontiguousarray(state.particles, dtype=float)
    B, N, d = x.shape
    z, miss = missing_rows(z, B, meas.dim_z)
    kind, P, S, I, peak = _measurement_pack(meas, z, B, R)
    counter = params.noise == "counter"
    Fp, Fi, Fv, Lp, Li, Lv, r = _motion_mats(params.motion, counter)
    if counter:
        keys = draw_keys(rng, B)
        noise = np.empty((B, 0, 0))
    else:
        keys = np.zeros(B, np.uint64)
        noise = np.ascontiguousarray(draw_normal(rng, (B, N, d)))
    nchunk = -(-N // CHUNK)
    par = _use_parallel(B * N)
    lwp = np.ascontiguousarray(state.logw, dtype=float)
    xref = x[:, 0, :] @ params.motion.F.T
    xn = np.empty_like(x)
    logw = np.empty((B, N))
    w = np.empty((B, N))
    part = np.empty((B * nchunk, 4 + d + d * (d + 1) // 2))
    if par:
        nb.set_parallel_chunksize(1)  # chunks handed out one at a time: robust to a busy core
    (_pass1_par if par else _pass1_ser)(nchunk, x, noise, keys, r, Fp, Fi, Fv, Lp, Li, Lv, kind,
                                        np.ascontiguousarray(P), S, I, peak, miss, lwp, xref, xn, logw, w, part)
    mean = np.empty((B, d))
    cov = np.empty((B, d, d))
    ess = np.empty(B)
    lse = np.empty(B)
    scale = np.empty((B, nchunk))
    pref = np.empty((B, nchunk + 1))
    bad = np.empty(B, dtype=np.bool_)
    check = ~miss
    floor = float(params.loglik_floor)
    _combine(nchunk, part, check, floor, xref, mean, cov, ess, lse, scale, pref, bad)
    degen = bad.copy()
    if degen.any():
        _prior_rows(np.flatnonzero(degen).astype(np.int64), nchunk, xn, lwp, xref, logw, w, part)
        _combine(nchunk, part, np.zeros(B, np.bool_), floor, xref, mean, cov, ess, lse, scale, pref, bad)
    res = ess < params.ess_threshold * N
    rows = np.flatnonzero(res)
    n_res = state.n_resampled
    u0 = np.zeros(B)
    J = np.zeros((B, nchunk + 1), np.int64)
    if rows.size:
        u0[rows] = draw_uniform(rng_subset(rng, rows), (rows.size, 1))[:, 0]
        _bounds(res, u0, pref, N, J)
        n_res = n_res.copy()
        n_res[rows] += 1
    copy = 0 < rows.size < B
    out_x = np.empty_like(xn) if rows.size else xn
    (_pass2_par if par else _pass2_ser)(nchunk, res, copy, u0, lse, scale, pref, J, xn, w, out_x, logw)
    if par:
        nb.set_parallel_chunksize(0)
    new = replace(
        state,
        particles=out_x,
        logw=logw,
        ess=ess,
        degenerate=degen,
        n_degenerate=state.n_degenerate + degen,
        n_resampled=n_res,
        k=state.k + 1,
    )
    return Estimate(mean, cov), new


# The kernels above call sensing/_likelihood_numba's: recompile when that file changes.
from armtrack import _numba_cache  # noqa: E402
from armtrack.sensing import _likelihood_numba as _dep_lik  # noqa: E402

_numba_cache.guard(globals(), _dep_lik)
