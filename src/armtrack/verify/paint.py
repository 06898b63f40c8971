"""Spray painting: a beta-profile spray cone depositing a film on the workpiece.

The model
---------
The gun is a point source at the nozzle, spraying along the nozzle frame's
+z axis ``u``.  On the *reference plane* (normal to ``u`` at the nominal
``standoff`` h) the film grows at the beta profile::

    f(r) = f_max (1 - r^2/R^2)^(beta - 1)   for r < R = h tan(alpha),  0 beyond,

with ``f_max = Q beta / (pi R^2)`` so that the integral of f over the disk is
the flow rate Q (m^3/s): ``int_0^R f(r) 2 pi r dr = f_max pi R^2 / beta``.

Paint travels along straight rays from the nozzle, so a ray at angle
``theta`` from the axis carries the flux that lands at ``r' = h tan(theta)``
on the reference plane.  A surface element at distance ``rho`` from the
nozzle, whose normal makes the angle ``gamma`` with the ray towards the
nozzle, grows at::

    g = f(h tan theta) * (h / rho)^2 * cos(gamma) / cos(theta)^3

(inverse-square spreading from the source, projection onto the tilted
element, and the ``1/cos^3`` that converts the reference plane's per-area
profile to flux per solid angle).  On the reference plane itself ``rho =
h / cos theta`` and ``gamma = theta``, so ``g = f``; any surface that
intercepts the whole cone receives exactly Q, whatever its distance or tilt.
Elements facing away (``cos gamma <= 0``) receive nothing; shadowing by other
objects is ignored (a cylinder seen from outside, or a pipe's inside seen
from within, does not shadow itself).

The trajectory's samples are joined by straight lines in joint space (as the
robot's interpolator would) and sub-sampled so the nozzle moves at most
``max_step`` (default R/8) between deposition steps, each step depositing
``g * dt`` at its midpoint time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armtrack.errors import InputError
from armtrack.robot.model import Robot
from armtrack.verify.cell import PaintConfig, Solid

__all__ = ["SurfaceGrid", "PaintResult", "beta_fmax", "beta_profile", "cylinder_surface", "plane_surface",
           "surface_of", "deposition_rate", "deposit", "paint_trajectory", "nozzle_poses"]


@dataclass(frozen=True, eq=False)
class SurfaceGrid:
    """A discretised surface.

    Attributes
    ----------
    points : (M, 3)  cell centres, world (m)
    normals : (M, 3) unit normals of the painted side, world
    areas : (M,)     cell areas (m^2)
    shape : (int, int)  grid shape (around/along or u/v); ``M = shape[0] * shape[1]``
    """

    points: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    shape: tuple


def cylinder_surface(radius: float, length: float, pose, n_around: int, n_along: int,
                     side: str = "outer") -> SurfaceGrid:
    """The side of a cylinder (axis local z, centred at ``pose``).

    ``side = "outer"`` paints the outside (normals point away from the axis);
    ``"inner"`` the inside (normals point to the axis).
    """
    pose = np.asarray(pose, float)
    th = (np.arange(n_around) + 0.5) * 2 * np.pi / n_around
    z = (np.arange(n_along) + 0.5) * length / n_along - length / 2
    TH, Z = np.meshgrid(th, z, indexing="ij")
    nl = np.stack([np.cos(TH), np.sin(TH), np.zeros_like(TH)], axis=-1).reshape(-1, 3)
    pl = radius * nl + np.stack([np.zeros_like(Z), np.zeros_like(Z), Z], axis=-1).reshape(-1, 3)
    if side == "inner":
        nl = -nl
    elif side != "outer":
        raise InputError(f"expected side 'outer' or 'inner', got {side!r}", path="paint.surface")
    R, p = pose[:3, :3], pose[:3, 3]
    area = np.full(len(pl), (2 * np.pi * radius / n_around) * (length / n_along))
    return SurfaceGrid(points=pl @ R.T + p, normals=nl @ R.T, areas=area, shape=(n_around, n_along))


def plane_surface(size, pose, n_u: int, n_v: int) -> SurfaceGrid:
    """A rectangle ``size = (sx, sy)`` in the local xy plane of ``pose``, painted on its +z side."""
    pose = np.asarray(pose, float)
    sx, sy = map(float, size)
    u = (np.arange(n_u) + 0.5) * sx / n_u - sx / 2
    v = (np.arange(n_v) + 0.5) * sy / n_v - sy / 2
    U, Vv = np.meshgrid(u, v, indexing="ij")
    pl = np.stack([U, Vv, np.zeros_like(U)], axis=-1).reshape(-1, 3)
    R, p = pose[:3, :3], pose[:3, 3]
    nrm = np.broadcast_to(R[:, 2], pl.shape).copy()
    return SurfaceGrid(points=pl @ R.T + p, normals=nrm, areas=np.full(len(pl), sx * sy / (n_u * n_v)),
                       shape=(n_u, n_v))


def surface_of(solid: Solid, cfg: PaintConfig) -> SurfaceGrid:
    """The painted surface of a workpiece: a cylinder's or pipe's side, or a box's top (+z) face."""
    nu, nv = cfg.grid
    if solid.shape == "cylinder":
        return cylinder_surface(solid.radius, solid.length, solid.pose, nu, nv, "outer")
    if solid.shape == "pipe":
        r = solid.radius if cfg.surface == "outer" else solid.inner_radius
        return cylinder_surface(r, solid.length, solid.pose, nu, nv, cfg.surface)
    if solid.shape == "box":
        top = solid.pose @ np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, solid.size[2] / 2], [0, 0, 0, 1.0]])
        return plane_surface(solid.size[:2], top, nu, nv)
    raise InputError(f"painting is modelled on a cylinder, pipe or box, got {solid.shape!r}",
                     path="workpiece.shape")


def beta_fmax(flow_rate: float, R: float, beta: float) -> float:
    """Peak film growth rate (m/s) of the beta profile whose disk integral is ``flow_rate``."""
    return flow_rate * beta / (np.pi * R * R)


def beta_profile(r, R: float, f_max: float, beta: float) -> np.ndarray:
    """``f(r) = f_max (1 - r^2/R^2)^(beta-1)`` inside the disk, 0 outside (m/s)."""
    r = np.asarray(r, float)
    x = np.clip(1.0 - (r / R) ** 2, 0.0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = f_max * np.where(x > 0, x ** (beta - 1.0), 0.0)
    return np.where(r < R, out, 0.0)


def deposition_rate(apex, axis, surf: SurfaceGrid, cfg: PaintConfig) -> np.ndarray:
    """Film growth rate on every surface cell for each nozzle pose.

    Parameters
    ----------
    apex : (N, 3) nozzle positions, world (m)
    axis : (N, 3) unit spray directions
    surf : SurfaceGrid (M cells)
    cfg : PaintConfig

    Returns
    -------
    (N, M) ndarray  growth rate (m/s), see the module docstring.
    """
    return _rate(np.asarray(apex, float), np.asarray(axis, float), surf.points, surf.normals, cfg)


def _rate(apex, axis, P, nrm, cfg: PaintConfig) -> np.ndarray:
    h = cfg.standoff
    R = h * np.tan(cfg.half_angle)
    fmax = beta_fmax(cfg.flow_rate, R, cfg.beta)
    # Every (N, M) product through BLAS: v = P - apex, so v.u, |v|^2 and v.n
    # expand into matrix products; the profile is then evaluated only where
    # the cell lies inside the cone and faces the nozzle.
    vu = axis @ P.T - np.einsum("nk,nk->n", apex, axis)[:, None]
    rho2 = np.einsum("mk,mk->m", P, P)[None, :] - 2.0 * (apex @ P.T) + np.einsum("nk,nk->n", apex, apex)[:, None]
    vn = np.einsum("mk,mk->m", P, nrm)[None, :] - apex @ nrm.T
    ca = np.cos(cfg.half_angle)
    ok = (vu > 0) & (vu * vu > ca * ca * rho2) & (vn < 0)
    out = np.zeros(vu.shape)
    i, j = np.nonzero(ok)
    if i.size:
        rho = np.sqrt(np.maximum(rho2[i, j], 1e-24))
        c_th = vu[i, j] / rho
        c_g = -vn[i, j] / rho
        tan_th = np.sqrt(np.clip(1.0 - c_th ** 2, 0.0, None)) / c_th
        f = beta_profile(h * tan_th, R, fmax, cfg.beta)
        out[i, j] = f * (h / rho) ** 2 * c_g / c_th ** 3
    return out


def _blocks(surf: SurfaceGrid, size: int = 8):
    """Cells grouped in size x size patches: (list of index arrays, centres (K, 3), radii (K,))."""
    nu, nv = surf.shape
    iu, iv = np.divmod(np.arange(nu * nv), nv)
    key = (iu // size) * ((nv + size - 1) // size) + iv // size
    order = np.argsort(key, kind="stable")
    ks, starts = np.unique(key[order], return_index=True)
    groups = np.split(order, starts[1:])
    cen = np.array([surf.points[g].mean(axis=0) for g in groups])
    rad = np.array([np.linalg.norm(surf.points[g] - c, axis=1).max() for g, c in zip(groups, cen)])
    # Half a cell diagonal more, since a cell centre stands for its whole cell.
    rad = rad + np.sqrt(surf.areas.max())
    return groups, cen, rad


def deposit(apex, axis, weights, surf: SurfaceGrid, cfg: PaintConfig, group: int = 64) -> np.ndarray:
    """Film thickness (M,) after spraying from ``apex``/``axis`` (N, 3) for ``weights`` (N,) seconds each.

    Consecutive steps are handled ``group`` at a time, on the union of the
    surface patches whose bounding spheres touch one of their spray cones
    (a conservative cull: every cell inside a cone is kept).
    """
    apex = np.asarray(apex, float)
    axis = np.asarray(axis, float)
    w = np.asarray(weights, float)
    out = np.zeros(len(surf.areas))
    groups, cen, rad = _blocks(surf)
    sa = np.sin(cfg.half_angle)
    ca = np.cos(cfg.half_angle)
    for s in range(0, len(w), group):
        A, U = apex[s:s + group], axis[s:s + group]
        d = cen[None, :, :] - A[:, None, :]                  # (G, K, 3)
        L = np.linalg.norm(d, axis=-1)
        along = np.einsum("gkc,gc->gk", d, U)
        perp = np.sqrt(np.maximum(L ** 2 - along ** 2, 0.0))
        # Distance from the block centre to the cone surface (negative inside).
        dist_cone = np.where(along * ca + perp * sa < 0, L, perp * ca - along * sa)
        hit = np.any((dist_cone <= rad[None]) | (L <= rad[None]), axis=0)
        if not hit.any():
            continue
        cells = np.concatenate([groups[k] for k in np.flatnonzero(hit)])
        out[cells] += w[s:s + group] @ _rate(A, U, surf.points[cells], surf.normals[cells], cfg)
    return out


def nozzle_poses(robot: Robot, q, cfg: PaintConfig) -> np.ndarray:
    """Nozzle frames (..., 4, 4) in the world: tool pose times ``cfg.nozzle``."""
    from armtrack.robot.kinematics import fkine
    return fkine(robot, q) @ np.asarray(cfg.nozzle, float)


@dataclass(frozen=True, eq=False)
class PaintResult:
    """Film over the workpiece after a trajectory.

    Attributes
    ----------
    surface : SurfaceGrid
    thickness : (M,) film thickness (m)
    coverage : float
        Area fraction with thickness >= the coverage threshold.
    mean, std, min, max : float
        Area-weighted statistics over the whole surface (m).
    cv : float
        ``std / mean`` (nan when nothing was deposited).
    min_over_mean : float
    mean_covered, cv_covered : float
        The same over the covered cells only.
    sprayed, deposited : float
        Paint volume leaving the gun and landing on the surface (m^3).
    transfer_efficiency : float
        ``deposited / sprayed``.
    f_max, spray_radius : float
        Peak growth rate (m/s) and footprint radius R at the standoff (m).
    steps : int
        Deposition sub-steps used.
    """

    surface: SurfaceGrid
    thickness: np.ndarray
    coverage: float
    mean: float
    std: float
    min: float
    max: float
    cv: float
    min_over_mean: float
    mean_covered: float
    cv_covered: float
    sprayed: float
    deposited: float
    transfer_efficiency: float
    f_max: float
    spray_radius: float
    steps: int

    def metrics(self) -> dict:
        """The scalar results, JSON-ready (thicknesses in m)."""
        keys = ("coverage", "mean", "std", "min", "max", "cv", "min_over_mean", "mean_covered", "cv_covered",
                "sprayed", "deposited", "transfer_efficiency", "f_max", "spray_radius", "steps")
        return {k: float(getattr(self, k)) if k != "steps" else int(self.steps) for k in keys}


def _stats(x, a):
    A = a.sum()
    if A <= 0:
        return np.nan, np.nan
    m = float((x * a).sum() / A)
    s = float(np.sqrt(((x - m) ** 2 * a).sum() / A))
    return m, s


def paint_trajectory(robot: Robot, t, q, workpiece: Solid, cfg: PaintConfig,
                     surface: SurfaceGrid | None = None) -> PaintResult:
    """Spray along a joint trajectory and evaluate the film on the workpiece.

    Parameters
    ----------
    robot : Robot
    t : (T,) times (s); the gun sprays from t[0] to t[-1]
    q : (T, n) joints
    workpiece : Solid
    cfg : PaintConfig
    surface : SurfaceGrid, optional
        Default :func:`surface_of` the workpiece.
    """
    t = np.asarray(t, float)
    q = np.asarray(q, float)
    surf = surface if surface is not None else surface_of(workpiece, cfg)
    R = cfg.standoff * np.tan(cfg.half_angle)
    max_step = cfg.max_step if cfg.max_step is not None else R / 8
    N0 = nozzle_poses(robot, q, cfg)
    # Travel of the nozzle per interval, counting the swing of the spray axis at the standoff.
    dp = np.linalg.norm(np.diff(N0[:, :3, 3], axis=0), axis=1)
    da = np.linalg.norm(np.diff(N0[:, :3, 2], axis=0), axis=1) * cfg.standoff
    # (Clipped before the cast: a tiny max_step must not overflow the integer conversion.)
    m = np.clip(np.ceil((dp + da) / max_step), 1, 10_000).astype(int)
    # Midpoints of m_i equal sub-steps of each interval, in joint space.
    idx = np.repeat(np.arange(len(m)), m)
    frac = (np.concatenate([np.arange(k) for k in m]) + 0.5) / np.repeat(m, m)
    qs = q[idx] + frac[:, None] * (q[idx + 1] - q[idx])
    w = np.repeat(np.diff(t) / m, m)
    N = nozzle_poses(robot, qs, cfg)
    th = deposit(N[:, :3, 3], N[:, :3, 2], w, surf, cfg)
    a = surf.areas
    mean, std = _stats(th, a)
    cov = th >= cfg.coverage_threshold
    mc, sc = _stats(th[cov], a[cov]) if cov.any() else (np.nan, np.nan)
    sprayed = cfg.flow_rate * float(t[-1] - t[0])
    dep = float((th * a).sum())
    return PaintResult(surface=surf, thickness=th, coverage=float(a[cov].sum() / a.sum()), mean=mean, std=std,
                       min=float(th.min()), max=float(th.max()),
                       cv=std / mean if mean > 0 else np.nan,
                       min_over_mean=float(th.min()) / mean if mean > 0 else np.nan,
                       mean_covered=mc, cv_covered=sc / mc if cov.any() and mc > 0 else np.nan,
                       sprayed=sprayed, deposited=dep,
                       transfer_efficiency=dep / sprayed if sprayed > 0 else np.nan,
                       f_max=beta_fmax(cfg.flow_rate, R, cfg.beta), spray_radius=R, steps=int(m.sum()))
