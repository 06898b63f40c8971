"""The Numba stereo pixel likelihood equals StereoPixelLikelihood.log_likelihood."""

import zlib

import numpy as np
import pytest

from armtrack.errors import InputError
from armtrack.sensing import ROBUST_MODELS, StereoPixelLikelihood, project_stereo, stereo_rig
from armtrack.sensing._likelihood_numba import log_likelihood_numba

RIG = stereo_rig()


def _cloud(rng, B=3, N=2000, d=6, spread=0.01):
    c = np.array([0.45, 0.0, 0.3])
    x = np.zeros((B, N, d))
    x[..., :3] = c + spread * rng.standard_normal((B, N, 3))
    x[..., 3:] = rng.standard_normal((B, N, d - 3))
    x[:, :5, :3] = [5.0, 0.0, 0.7]  # behind the rig
    x[:, 5, :3] = [1.9, 0.0, 0.7]  # at the rig centre (between the cameras' planes)
    z = project_stereo(RIG, c + spread * rng.standard_normal((B, 3)))
    return x, z


def _R(rng, B):
    A = rng.standard_normal((B, 4, 4))
    return A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(4)


def _close(a, b):
    # Which particles are impossible (-inf) is a decision, not a rounding: exact.
    np.testing.assert_array_equal(np.isneginf(a), np.isneginf(b))
    f = np.isfinite(b)
    assert np.all(np.isfinite(a) == f)
    # Numba vs NumPy: the same 4-D quadratic form r^T R^-1 r / 2 summed in another
    # order.  R's condition number here is <~ 20 and |log p| <~ 5e4 for the far
    # particles; measured <= 8e-14 relative, so 1e-12 leaves a 10x margin.
    np.testing.assert_allclose(a[f], b[f], rtol=1e-12, atol=1e-12)


def _seed(*names) -> int:
    """A seed from the parameters that is the same in every process (unlike hash(),
    which PYTHONHASHSEED randomises per process)."""
    return zlib.crc32("/".join(names).encode())


@pytest.mark.parametrize("robust", ROBUST_MODELS)
@pytest.mark.parametrize("Rkind", ["none", "shared", "batch"])
def test_equals_reference(robust, Rkind):
    rng = np.random.default_rng(_seed(robust, Rkind))
    x, z = _cloud(rng)
    lik = StereoPixelLikelihood(RIG, 0.7, robust, nu=3.5, p_outlier=0.03)
    R = {"none": None, "shared": np.diag([0.5, 0.6, 0.7, 0.8]) + 0.1, "batch": _R(rng, 3)}[Rkind]
    ref = lik.log_likelihood(x, z, R)
    got = log_likelihood_numba(lik, x, z, R)
    assert got.shape == ref.shape == (3, 2000)
    _close(got, ref)
    if robust != "mixture":
        assert np.all(np.isneginf(got[:, :5]))
    else:                                   # the uniform outlier floor keeps them possible
        assert np.all(np.isfinite(got[:, :5]))


def test_no_outlier_mixture_and_broadcast_z():
    rng = np.random.default_rng(7)
    x, z = _cloud(rng, B=2)
    lik = StereoPixelLikelihood(RIG, 1.3, "mixture", p_outlier=0.0)
    _close(log_likelihood_numba(lik, x, z[:1]), lik.log_likelihood(x, z[:1]))


def test_errors():
    lik = StereoPixelLikelihood(RIG, 1.0)
    with pytest.raises(InputError, match="particles"):
        log_likelihood_numba(lik, np.zeros((3, 2)), np.zeros((3, 4)))
    with pytest.raises(InputError, match="z must"):
        log_likelihood_numba(lik, np.zeros((3, 2, 6)), np.zeros((3, 3)))
    with pytest.raises(InputError, match="positive definite"):
        log_likelihood_numba(lik, np.zeros((1, 2, 6)), np.zeros((1, 4)), -np.eye(4))
