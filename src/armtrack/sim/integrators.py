"""Fixed-step integrators over batched states ``x`` of shape (B, m).

``f(x) -> xdot`` is the plant right-hand side with the input held (zero-order
hold over the step).  States of second-order plants are laid out
``[q, qd]`` (m = 2 n); :func:`semi_implicit_euler` uses that layout.
"""

from __future__ import annotations

from armtrack.errors import InputError

__all__ = ["rk4", "euler", "semi_implicit_euler", "INTEGRATORS", "get_integrator"]


def rk4(f, x, dt, k1=None):
    """Classical 4th-order Runge-Kutta step.

    Parameters
    ----------
    f : callable (B, m) -> (B, m)
    x : (B, m)
    dt : float
    k1 : (B, m), optional
        ``f(x)`` if the caller already has it (it is reused, not recomputed).

    Returns
    -------
    (B, m) state after dt.
    """
    if k1 is None:
        k1 = f(x)
    h2 = 0.5 * dt
    k2 = f(x + h2 * k1)
    k3 = f(x + h2 * k2)
    k4 = f(x + dt * k3)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def euler(f, x, dt, k1=None):
    """Explicit Euler step (for first-order plants and as a reference)."""
    if k1 is None:
        k1 = f(x)
    return x + dt * k1


def semi_implicit_euler(f, x, dt, k1=None):
    """Symplectic (semi-implicit) Euler for ``[q, qd]`` states: velocity first, then
    position with the new velocity.  States with odd width fall back to Euler."""
    if k1 is None:
        k1 = f(x)
    m = x.shape[-1]
    if m % 2:
        return x + dt * k1
    n = m // 2
    out = x.copy()
    out[..., n:] = x[..., n:] + dt * k1[..., n:]
    out[..., :n] = x[..., :n] + dt * out[..., n:]
    return out


#: Integrators by the name ``[plant] integrator`` of a scenario file takes.
INTEGRATORS = {"rk4": rk4, "euler": euler, "semi_implicit_euler": semi_implicit_euler}


def get_integrator(name: str):
    try:
        return INTEGRATORS[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown integrator {name!r}; valid names: {', '.join(sorted(INTEGRATORS))}",
                         path="integrator") from None
