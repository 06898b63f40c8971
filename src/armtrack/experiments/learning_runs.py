"""Simulation runners for the learning laws of :mod:`armtrack.control.learning`.

The learning laws (ILC update, Q-filter, the iterative PD search) are pure
functions in control/; the evaluators here close the loop through
:func:`armtrack.sim.simulate` (experiments/ sits above both control/ and sim/).

* :func:`simulate_evaluator` -- an ``evaluate(kp, td)`` for
  :func:`armtrack.control.learning.iterative_pd`: every candidate gain pair
  is an episode of one batched simulation.
"""

from __future__ import annotations

import numpy as np

from armtrack.control.learning import spatial_errors
from armtrack.errors import DivergenceError, InputError
from armtrack.sim import simulate

__all__ = ["simulate_evaluator"]


def simulate_evaluator(robot, family, make_params, reference, duration, *, q0, sample_times, plant,
                       dt=1e-3, control_rate=None, seed=0, **sim_kw):
    """An ``evaluate(kp, td)`` for :func:`~armtrack.control.learning.iterative_pd` that runs
    :func:`armtrack.sim.simulate`.

    All candidates of a batch are episodes of one simulation.  A diverging
    candidate (``DivergenceError``) gets ``w_max = inf`` and the batch is
    re-run without it, so one unstable candidate does not cost the others.

    Parameters
    ----------
    robot : Robot
    family : str or Controller subclass
        As in :func:`armtrack.sim.simulate`.
    make_params : callable (kp (b,), td (b,)) -> the family's Params (gains (b, 3))
    reference : TaskReference (its ``positions`` give the desired tool path)
    duration : float
        Simulated time per candidate (s).
    q0 : (n,) or (b, n)
        Initial joint positions (rad or m).
    sample_times : (S,) evaluation times, multiples of ``dt`` (the paper: 51 at 5 Hz)
    plant : a plant of :mod:`armtrack.sim.plants`
    dt : float
        Plant step (s).
    control_rate : float, optional
        Controller rate (Hz).
    seed : int
    **sim_kw
        Passed on to :func:`armtrack.sim.simulate`.

    Returns
    -------
    evaluate : callable (kp (b,), td (b,)) -> dict
        ``"w_max"`` (b,) max and ``"mean_abs"`` (b,) mean spatial error (m)
        over the sample times; ``inf`` / NaN for a diverged candidate.
    """
    st = np.asarray(sample_times, float)
    steps = np.round(st / dt).astype(int)
    if np.any(np.abs(steps * dt - st) > 1e-9):
        raise InputError("sample times must be multiples of dt", path="sample_times")
    every = int(np.gcd.reduce(steps[steps > 0])) if np.any(steps > 0) else 1
    p_d = reference.task(st)[0]

    def evaluate(kp, td):
        kp, td = np.atleast_1d(kp), np.atleast_1d(td)
        b = len(kp)
        w_max, mean = np.full(b, np.inf), np.full(b, np.nan)
        alive = np.arange(b)
        while len(alive):
            try:
                log = simulate(robot, family, make_params(kp[alive], td[alive]), reference, duration,
                               q0=np.broadcast_to(q0, (len(alive), robot.n)), plant=plant, dt=dt,
                               control_rate=control_rate, seed=seed, log_every=every, **sim_kw)
            except DivergenceError as e:
                bad = int(e.state["episode"]) if getattr(e, "state", None) else 0
                alive = np.delete(alive, bad)
                continue
            idx = np.round(st / (every * dt)).astype(int)
            _, wm, mn = spatial_errors(p_d, log.tool_pos[idx])
            w_max[alive], mean[alive] = wm, mn
            break
        return {"w_max": w_max, "mean_abs": mean}
    return evaluate
