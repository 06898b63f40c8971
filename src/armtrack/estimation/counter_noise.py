"""Counter-based process noise of the bootstrap family (``noise="counter"``).

Normal j of an episode is a pure function of (key, j), so a batch and its
single episodes, and the NumPy and Numba paths, draw the same normals.  Both
:mod:`armtrack.estimation.particle` (the vectorized reference) and
:mod:`armtrack.estimation._numba` (the kernel) use these tables and helpers;
they live here, below both, so neither imports the other for them.
"""

from __future__ import annotations

import weakref

import numpy as np

from .base import _check_rng

__all__ = ["counter_normals", "noise_factor", "draw_keys", "ZIG_X", "ZIG_K", "ZIG_F"]


# ---------------------------------------------------------------- counter-based noise
#
# Normal j of an episode is a pure function of (key, j): every uniform draw of
# its ziggurat sampler is ``W(key, c, j) = mix(mix(key + c C1) + j GAMMA)``,
# where c counts that normal's own draws (0 for the first, then 1, 2, ... for
# the rare wedge / tail retries) and ``mix`` is the SplitMix64 finalizer
# (Stafford's Mix13; ``mix(s + j GAMMA)`` over j is SplitMix64, which passes
# BigCrush).  The sampler is Marsaglia & Tsang's 256-layer ziggurat (2000)
# with the layer, sign and abscissa taken from disjoint bits of one word
# (Doornik 2005).  The Numba kernel in ``_numba.py`` runs the same arithmetic
# per normal; this vectorized version is the reference.

_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_C1 = np.uint64(0xD1B54A32D192ED03)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_ZIG_R = 3.6541528853610088  # start of the tail
_ZIG_V = 0.00492867323399  # area of each layer


def _zig_tables():
    f = lambda x: np.exp(-0.5 * x * x)
    x = np.empty(257)
    x[0] = _ZIG_V / f(_ZIG_R)  # pseudo-width of the base layer (rectangle + tail)
    x[1] = _ZIG_R
    for i in range(1, 255):
        x[i + 1] = np.sqrt(-2.0 * np.log(_ZIG_V / x[i] + f(x[i])))
    x[256] = 0.0
    k = x[1:] / x[:-1]  # accept u < k[i] at once: inside the curve
    fx = f(x)
    fx[256] = 1.0
    for a in (x, k, fx):
        a.setflags(write=False)
    return x, k, fx


ZIG_X, ZIG_K, ZIG_F = _zig_tables()


def _mix(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def _words(key, c, j):
    """``W(key, c, j)`` elementwise (uint64 arrays, wrapping arithmetic)."""
    return _mix(_mix(key + c * _C1) + j * _GAMMA)


def counter_normals(keys, m: int) -> np.ndarray:
    """Standard normals of the counter-based stream, vectorized reference.

    Parameters
    ----------
    keys : array_like of uint64, shape (B,)
        One key per episode.
    m : int
        Normals per episode (index j = 0..m-1; particle n, component i is
        ``j = n r + i`` for r normals per particle).

    Returns
    -------
    ndarray, shape (B, m)
    """
    keys = np.asarray(keys, dtype=np.uint64).reshape(-1)
    B = keys.size
    one, s8, s11 = np.uint64(1), np.uint64(8), np.uint64(11)
    with np.errstate(over="ignore"):
        # First draw of every normal, one broadcast over (B, m).
        w = _mix(_mix(keys)[:, None] + np.arange(m, dtype=np.uint64) * _GAMMA).ravel()
        layer = (w & np.uint64(255)).astype(np.intp)
        u = (w >> s11) * 2.0**-53
        out = u * ZIG_X[layer]
        np.negative(out, out=out, where=((w >> s8) & one).astype(bool))
        idx = np.flatnonzero(u >= ZIG_K[layer])  # the ~1% that need more draws
        kb, jj = keys[idx // m], (idx % m).astype(np.uint64)
        cc = np.ones(idx.size, np.uint64)
        lay, neg, x = layer[idx], ((w[idx] >> s8) & one).astype(bool), np.abs(out[idx])
        while idx.size:
            # Tail (base layer beyond r): Marsaglia's exponential rejection, to acceptance.
            t = np.flatnonzero(lay == 0)
            tidx, tk, tj, tc, tneg = idx[t], kb[t], jj[t], cc[t], neg[t]
            while tidx.size:
                u1 = ((_words(tk, tc, tj) >> s11) + 1.0) * 2.0**-53
                u2 = ((_words(tk, tc + one, tj) >> s11) + 1.0) * 2.0**-53
                tc = tc + np.uint64(2)
                a = -np.log(u1) / _ZIG_R
                b = -np.log(u2)
                ok = b + b > a * a
                out[tidx[ok]] = np.where(tneg[ok], -(_ZIG_R + a[ok]), _ZIG_R + a[ok])
                keep = ~ok
                tidx, tk, tj, tc, tneg = tidx[keep], tk[keep], tj[keep], tc[keep], tneg[keep]
            # Wedges: accept under the curve, otherwise start this normal over.
            g = np.flatnonzero(lay != 0)
            idx, kb, jj, cc, lay, x, neg = idx[g], kb[g], jj[g], cc[g], lay[g], x[g], neg[g]
            u2 = (_words(kb, cc, jj) >> s11) * 2.0**-53
            cc = cc + one
            ok = ZIG_F[lay] + u2 * (ZIG_F[lay + 1] - ZIG_F[lay]) < np.exp(-0.5 * x * x)
            out[idx[ok]] = np.where(neg[ok], -x[ok], x[ok])
            rej = ~ok
            idx, kb, jj, cc = idx[rej], kb[rej], jj[rej], cc[rej]
            # A fresh attempt for the rejected ones.
            w = _words(kb, cc, jj)
            cc = cc + one
            lay = (w & np.uint64(255)).astype(np.intp)
            neg = ((w >> s8) & one).astype(bool)
            u = (w >> s11) * 2.0**-53
            x = u * ZIG_X[lay]
            fast = u < ZIG_K[lay]
            out[idx[fast]] = np.where(neg[fast], -x[fast], x[fast])
            slow = ~fast
            idx, kb, jj, cc, lay, x, neg = idx[slow], kb[slow], jj[slow], cc[slow], lay[slow], x[slow], neg[slow]
    return out.reshape(B, m)


def noise_factor(motion) -> np.ndarray:
    """A factor ``L`` (d, r) with ``L L^T = Q`` and r = rank(Q) columns.

    The Cholesky factor when Q is positive definite (r = d).  Otherwise the
    eigenvectors of the eigenvalues above ``d * eps * max(eig)`` (the rest
    are rounding noise of a singular Q), scaled by their square roots, so a
    rank-deficient Q (e.g. discrete white-noise acceleration, rank d/2) needs
    only r normals per particle.  Cached on the (immutable) motion model.
    """
    hit = _FACTORS.get(motion)
    if hit is not None:
        return hit
    L = np.asarray(motion.Q_sqrt, dtype=float)
    d = L.shape[0]
    if not (np.array_equal(np.tril(L), L) and np.all(np.diag(L) > 0)):
        lam, V = np.linalg.eigh(np.asarray(motion.Q, dtype=float))
        keep = lam > d * np.finfo(float).eps * max(lam.max(), 0.0)
        L = V[:, keep] * np.sqrt(lam[keep])
    L = np.ascontiguousarray(L)
    L.setflags(write=False)
    _FACTORS[motion] = L
    return L


_FACTORS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def draw_keys(rng, batch: int) -> np.ndarray:
    """One uint64 key per episode from the filter's generator(s), shape (B,)."""
    rng = _check_rng(rng, batch)
    if isinstance(rng, np.random.Generator):
        return rng.integers(0, 2**64, size=batch, dtype=np.uint64)
    return np.concatenate([g.integers(0, 2**64, size=1, dtype=np.uint64) for g in rng])
