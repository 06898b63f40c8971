"""Closed-loop gain-tuning problems for the tuners of :mod:`armtrack.control.tuning`.

:class:`PDNoiseProblem` is the tuning problem of issue 17: per-joint ``Kp``
and ``Kd`` of a 6-DOF arm (12 parameters, in log coordinates) under PD with
gravity compensation, joint-sensor noise and torque limits.  The cost has a
real trade-off::

    J = mean_{k,j} (e_kj / e_ref)^2  +  w * mean_{k,j} (dtau_kj / dtau_ref)^2

(``e`` the joint tracking error, ``dtau`` the change of the applied torque
per 1 ms plant step).  Stiffer gains shrink the error roughly as
``omega_n^-2`` but feed more of the measured-velocity noise into the torque
(``Kd sigma_qd``) and saturate it, so the optimum is interior and differs per joint.  Every lane of
one evaluation sees the same sensor noise (equal seeds: common random
numbers), which makes ``J`` a smooth function of the gains, so batched
central differences are accurate.

The bounds are the discrete-time stability region of the 1 kHz loop in
natural-frequency terms: ``Kp_j in M_jj [1, 200^2]`` and
``Kd_j in M_jj [1, 1000]`` with ``M_jj`` the diagonal of the mass matrix at
the start (a bound, not a tuning choice: beyond it some lanes diverge).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armtrack.errors import DivergenceError, InputError

__all__ = ["PDNoiseProblem"]


@dataclass(eq=False)
class PDNoiseProblem:
    """PD + gravity compensation on a zoo arm with sensor noise and torque limits.

    Parameters
    ----------
    robot : str
        Zoo arm (6 joints for the issue's problem; any n works).  The
        default, puma560, carries its motors' reflected inertia (as a real
        geared arm does), so no joint is a near-massless wrist.
    tlim : (n,) float
        Torque limits (N m) of the plant, chosen for this problem (the zoo
        model has none).
    duration : float
        Simulated time per candidate (s), plant and controller at 1 kHz, RK4.
    sigma_q, sigma_qd : float
        Sensor noise (rad, rad/s).
    e_ref, dtau_ref, w : float
        Scales (rad, N m per step) and weight of the cost.
    seed : int
        The noise seed shared by all lanes.
    """

    robot: str = "puma560"
    duration: float = 2.0
    tlim: tuple = (100.0, 180.0, 90.0, 25.0, 20.0, 20.0)
    sigma_q: float = 1e-4
    sigma_qd: float = 2e-2
    e_ref: float = 1e-3
    dtau_ref: float = 1.0
    w: float = 1.0
    seed: int = 3

    def __post_init__(self):
        from armtrack.robot.dynamics import mass_matrix
        from armtrack.robot.io import load_zoo
        from armtrack.sim import joint_reference
        self.arm = load_zoo(self.robot)
        n = self.n = self.arm.n
        lo, hi = np.asarray(self.arm.qlim, float)
        mid = np.where(np.isfinite(lo + hi), 0.5 * (lo + hi), 0.0)
        base = {"ur5": [0.0, -1.2, 1.4, -1.6, -1.5, 0.0], "puma560": [0.0, 0.4, -0.6, 0.2, 0.5, -0.3],
                "aubo_i5": [0.0, 0.3, 1.2, 0.2, 1.5, 0.0]}.get(self.robot)
        self.q_mid = np.asarray(base, float) if base is not None and len(base) == n else mid
        k = np.arange(n)
        self.A = 0.2 + 0.05 * (k % 3)
        self.W = 1.1 + 0.3 * k
        q0, A, W = self.q_mid, self.A, self.W
        self.reference = joint_reference(fn=lambda t: (q0 + A * np.sin(W * t[:, None]),
                                                       A * W * np.cos(W * t[:, None]),
                                                       -A * W * W * np.sin(W * t[:, None])))
        self.Mdiag = np.diag(mass_matrix(self.arm, q0))
        L = np.log(self.Mdiag)
        self.lo = np.concatenate([L, L])
        self.hi = np.concatenate([L + 2 * np.log(200.0), L + np.log(1000.0)])
        # A neutral start: omega_n = 10 rad/s, critically damped, on every joint.
        self.z0 = np.concatenate([L + 2 * np.log(10.0), L + np.log(20.0)])
        self.p = 2 * n

    def scan(self, lanes: int = 25) -> np.ndarray:
        """Candidates (lanes, 2n) along one physical direction: every joint critically
        damped at a common natural frequency, log-spaced over the box's
        ``omega_n in [1, 200]`` rad/s.  One batched evaluation of them is a
        cheap start for a local tuner."""
        wn = np.geomspace(1.0, 200.0, lanes)[:, None]
        L = np.log(self.Mdiag)[None]
        return np.clip(np.concatenate([L + 2 * np.log(wn), L + np.log(2 * wn)], axis=1), self.lo, self.hi)

    def gains(self, Z):
        """(b, 2n) log-gains -> (Kp (b, n), Kd (b, n))."""
        Z = np.atleast_2d(np.asarray(Z, float))
        return np.exp(Z[:, :self.n]), np.exp(Z[:, self.n:])

    def simulate(self, Z):
        """The RunLogs of candidates ``Z`` (b, 2n); all lanes share one noise realisation."""
        from armtrack.control.basic import PDParams
        from armtrack.sim import RigidBodyPlant, simulate
        Kp, Kd = self.gains(Z)
        b = Kp.shape[0]
        return simulate(self.arm, "pd", PDParams(Kp=Kp, Kd=Kd, gravity_comp=True), self.reference,
                        self.duration, q0=np.broadcast_to(self.q_mid, (b, self.n)),
                        qd0=np.broadcast_to(self.A * self.W, (b, self.n)),
                        plant=RigidBodyPlant(self.arm, tlim=np.asarray(self.tlim, float)),
                        log_every=1, log_tool=False, sensor_noise=(self.sigma_q, self.sigma_qd),
                        seed=[self.seed] * b, fast=True)

    def residuals_of(self, log) -> np.ndarray:
        """(b, m) residuals of a RunLog: scaled errors and torque steps (cost = sum of squares)."""
        e = log.error.transpose(1, 0, 2).reshape(log.error.shape[1], -1)
        d = np.diff(log.tau, axis=0).transpose(1, 0, 2).reshape(log.tau.shape[1], -1)
        return np.concatenate([e / (self.e_ref * np.sqrt(e.shape[1])),
                               np.sqrt(self.w) * d / (self.dtau_ref * np.sqrt(d.shape[1]))], axis=1)

    def evaluate(self, Z) -> np.ndarray:
        """Residuals (b, m) of candidates ``Z`` (b, 2n) in one batched simulation.

        A diverged candidate gets a row of inf (and the others are re-run
        without it), so the tuners see it as infinitely bad.
        """
        Z = np.atleast_2d(np.asarray(Z, float))
        if Z.shape[1] != self.p:
            raise InputError(f"expected candidates of {self.p} log-gains, got shape {Z.shape}", path="Z")
        out = None
        alive = np.arange(len(Z))
        while len(alive):
            try:
                R = self.residuals_of(self.simulate(Z[alive]))
            except DivergenceError as e:
                alive = np.delete(alive, int(e.state["episode"]))
                continue
            if out is None:
                out = np.full((len(Z), R.shape[1]), np.inf)
            out[alive] = R
            break
        if out is None:                   # every candidate diverged
            m = self.n * (2 * int(round(self.duration * 1e3)) + 1)
            out = np.full((len(Z), m), np.inf)
        return out

    def cost(self, Z) -> np.ndarray:
        """(b,) costs of candidates ``Z``."""
        R = self.evaluate(Z)
        return np.where(np.all(np.isfinite(R), axis=1), np.sum(R * R, axis=1), np.inf)
