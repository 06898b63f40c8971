"""Dynamics given in closed form rather than by link inertias.

``liu2link``
    The planar 2-link arm used by seed 002, after Liu Jinkun's textbook
    (*Robot Control System Design and MATLAB Simulation*): with payload mass
    ``p_l`` at the tip,

    ``p = P + p_l * L``,  ``L = [l1^2, l2^2, l1 l2, l1, l2]``

    ``D = [[p1 + p2 + 2 p3 cos q2,  p2 + p3 cos q2], [p2 + p3 cos q2, p2]]``

    ``C = [[-p3 qd2 sin q2, -p3 (qd1 + qd2) sin q2], [p3 qd1 sin q2, 0]]``

    ``G = [p4 g cos q1 + p5 g cos(q1 + q2),  p5 g cos(q1 + q2)]``

    ``D - 2C`` gives a skew-symmetric ``Ddot - 2C``.  The lumped values
    P = [1.66, 0.42, 0.63, 3.75, 1.25] fit no single set of link masses
    (p3 = m2 l1 lc2 would have to equal p5 = m2 lc2 when l1 = 1), which is why
    this form exists separately from the physical ``planar2``.

All functions are batched: q, qd of shape (..., n).
"""

from __future__ import annotations

import numpy as np

from armtrack.errors import ModelError
from armtrack.robot.model import MAX_ABS

__all__ = ["CLOSED_FORMS", "validate_params", "closed_form_mcg"]


def _liu_validate(params: dict, n: int) -> dict:
    if n != 2:
        raise ModelError(f"liu2link needs a 2-link model, got {n} links", path="kind")
    allowed = {"P", "l1", "l2", "g"}
    for k in params:
        if k not in allowed:
            raise ModelError(f"unknown key (expected one of: {', '.join(sorted(allowed))})", path=k)
    if "P" not in params:
        raise ModelError("missing required field", path="P")
    P = params["P"]
    if not isinstance(P, (list, tuple)) or len(P) != 5 or any(
            isinstance(x, bool) or not isinstance(x, (int, float)) for x in P):
        raise ModelError("expected an array of 5 numbers", path="P")
    if any(abs(x) > MAX_ABS for x in P):
        raise ModelError(f"expected 5 positive finite numbers <= {MAX_ABS:g}", path="P")
    P = tuple(float(x) for x in P)
    if not all(np.isfinite(P)) or min(P) <= 0:
        raise ModelError(f"expected 5 positive finite numbers <= {MAX_ABS:g}", path="P")
    # det D(q) = p1 p2 - p3^2 cos^2 q2 and D22 = p2 > 0, so D(q) is positive
    # definite for every q exactly when p1 p2 > p3^2 (a payload keeps it so:
    # it adds m (p1 l2^2 + p2 l1^2 - 2 p3 l1 l2) >= 0 to the determinant).
    if P[0] * P[1] - P[2] ** 2 <= 0:
        raise ModelError(f"D(q) is not positive definite at every q for these P (need p1 p2 > p3^2, "
                         f"got {P[0] * P[1]:.6g} <= {P[2] ** 2:.6g})", path="P")
    out = {"P": P}
    for k, dflt in (("l1", 1.0), ("l2", 1.0), ("g", 9.8)):
        v = params.get(k, dflt)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v <= MAX_ABS:
            raise ModelError(f"expected a positive number <= {MAX_ABS:g}", path=k)
        out[k] = float(v)
    return out


def _liu_mcg(params: dict, q, qd, payload: float | np.ndarray = 0.0):
    """(M, C, g) of the Liu 2-link form.  q, qd (..., 2) -> (..., 2, 2), (..., 2, 2), (..., 2)."""
    P = np.asarray(params["P"])
    l1, l2, g0 = params["l1"], params["l2"], params["g"]
    L = np.array([l1 * l1, l2 * l2, l1 * l2, l1, l2])
    pl = np.asarray(payload, dtype=float)[..., None]
    p = P + pl * L                                       # (..., 5)
    p1, p2, p3, p4, p5 = (p[..., i] for i in range(5))
    q1, q2 = q[..., 0], q[..., 1]
    qd1, qd2 = qd[..., 0], qd[..., 1]
    c2, s2 = np.cos(q2), np.sin(q2)
    shape = np.broadcast_shapes(q1.shape, p1.shape)
    M = np.empty(shape + (2, 2))
    M[..., 0, 0] = p1 + p2 + 2 * p3 * c2
    M[..., 0, 1] = p2 + p3 * c2
    M[..., 1, 0] = p2 + p3 * c2
    M[..., 1, 1] = p2
    C = np.empty(shape + (2, 2))
    C[..., 0, 0] = -p3 * qd2 * s2
    C[..., 0, 1] = -p3 * (qd1 + qd2) * s2
    C[..., 1, 0] = p3 * qd1 * s2
    C[..., 1, 1] = 0.0
    G = np.empty(shape + (2,))
    c12 = np.cos(q1 + q2)
    G[..., 0] = p4 * g0 * np.cos(q1) + p5 * g0 * c12
    G[..., 1] = p5 * g0 * c12
    return M, C, G


CLOSED_FORMS = {"liu2link": (_liu_validate, _liu_mcg)}


def validate_params(kind: str, params: dict, n: int) -> dict:
    """Check and normalise a closed form's parameters (raises ModelError with the key as path)."""
    return CLOSED_FORMS[kind][0](params, n)


def closed_form_mcg(robot, q, qd, payload=0.0):
    """Mass matrix, Coriolis matrix and gravity vector of a closed-form model.

    Parameters
    ----------
    robot : Robot with ``closed_form`` set
    q, qd : (..., n)
    payload : float or (...,) array
        Tip point-mass payload (kg) for forms that model one.

    Returns
    -------
    M : (..., n, n), C : (..., n, n), g : (..., n)
    """
    cf = robot.closed_form
    return CLOSED_FORMS[cf.kind][1](cf.params, np.asarray(q, float), np.asarray(qd, float), payload)
