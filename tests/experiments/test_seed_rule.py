"""The one seed rule (armtrack.streams) and the one Reference (armtrack.reference).

* Episode b of a batch with seed s is the single run with seed s + b, for
  every shipped scenario kind: joint reference, task reference (IK image)
  and vision tracking (camera, filter and target streams).
* Streams are per component and per episode: they differ by name, episode
  and run, and do not depend on the batch size.
* The reference logged after a run is exactly the one the controller saw
  (sampling has no side effect), and the IK image of a task path is
  continuous and solves the IK at every tick.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from armtrack.errors import InputError, UnreachableError
from armtrack.experiments.schema import load_scenario_dict, validate_scenario
from armtrack.experiments.build import simulate_scenario
from armtrack.reference import TaskReference, ik_reference, sample_reference
from armtrack.streams import STREAMS, episode_seeds, episode_streams, stream

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.two_paths          # a batch and its single runs are two array shapes


# ---------------------------------------------------------------- the rule itself
def test_episode_b_is_seed_plus_b_for_every_stream():
    batch = episode_streams(40, 3, list(STREAMS), run=2)
    for b in range(3):
        one = episode_streams(40 + b, 1, list(STREAMS), run=2)
        for nm in STREAMS:
            assert batch[nm][b].integers(2**62, size=4).tolist() == one[nm][0].integers(2**62, size=4).tolist()


def test_streams_differ_by_name_episode_and_run():
    draws = set()
    for s in (0, 1):
        for run in (0, 1):
            for nm in STREAMS:
                (g,) = episode_streams(s, 1, [nm], run=run)[nm]
                draws.add(int(g.integers(2**62)))
    assert len(draws) == 2 * 2 * len(STREAMS)


def test_explicit_seed_sequences_and_bad_seeds():
    root = np.random.SeedSequence(9)
    eps = episode_seeds(root, 3)
    assert eps[0] is root and [e.spawn_key for e in eps[1:]] == [(1,), (2,)]
    assert stream(eps[1], "camera").spawn_key == (1, 0, STREAMS["camera"])
    for bad, msg in [(None, "seed is required"), (-1, ">= 0"), (True, "boolean"), ([1, 2], "expected 3")]:
        with pytest.raises(InputError, match=msg):
            episode_seeds(bad, 3)
    with pytest.raises(InputError, match="unknown stream 'cam'.*camera"):
        stream(root, "cam")


# ---------------------------------------------------------------- every scenario kind
def _joint():
    d = load_scenario_dict(ROOT / "scenarios" / "puma560_payload_mismatch.toml")
    d["duration"] = 0.3
    d["disturbances"][0]["t"] = 0.1                       # the payload step inside the short run
    return d


def _task():
    d = load_scenario_dict(ROOT / "scenarios" / "ur5_circle.toml")
    d["duration"] = 0.3
    d.setdefault("disturbances", []).append({"type": "torque_noise", "std": 0.3})
    return d


def _vision():
    d = load_scenario_dict(ROOT / "scenarios" / "aubo_i5_figure8_target.toml")
    d["duration"] = 1.0
    d["camera"]["p_drop"] = 0.2                            # camera draws beyond pixel noise
    d["estimator"]["options"] = {"n_components": 2, "n_samples": 60}
    d["target"] = {"type": "singer", "offset": [0.0, 0.0, 0.0]}
    return d


def _with(d, seed, episodes):
    d = copy.deepcopy(d)
    d["seed"], d["episodes"] = seed, episodes
    return validate_scenario(d)


@pytest.mark.parametrize("kind", [_joint, _task, _vision], ids=["joint", "task", "vision"])
def test_batch_equals_its_single_runs(kind):
    d = kind()
    _, batch = simulate_scenario(_with(d, 5, 2))
    for b in range(2):
        _, one = simulate_scenario(_with(d, 5 + b, 1))
        # Same streams; a batch and a single run are two array shapes (summation order may
        # differ in the last bits), so agreement to a tolerance far below any error shown.
        got = {"q": batch.q, "qd": batch.qd, "tau": batch.tau, "q_d": batch.ref["q_d"]}
        want = {"q": one.q, "qd": one.qd, "tau": one.tau, "q_d": one.ref["q_d"]}
        for k in got:
            np.testing.assert_allclose(got[k][:, b], want[k][:, 0], rtol=0, atol=1e-9,
                                       err_msg=f"{kind.__name__}: {k} of episode {b}")
    # ...and the episodes really are different draws.
    assert not np.allclose(batch.tau[:, 0], batch.tau[:, 1])


# ---------------------------------------------------------------- one Reference
def _circle(ts):
    w = 2.0
    c, s = np.cos(w * ts), np.sin(w * ts)
    p = np.stack([0.4 + 0.1 * c, 0.1 * s, 0.3 + 0 * ts], -1)
    v = np.stack([-0.1 * w * s, 0.1 * w * c, 0 * ts], -1)
    a = np.stack([-0.1 * w * w * c, -0.1 * w * w * s, 0 * ts], -1)
    return p, v, a


def test_logged_reference_is_the_one_the_controller_saw():
    from armtrack.robot.io import load_zoo as load
    ur5 = load("ur5")
    q0 = np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0])
    grid = np.arange(301) * 1e-3
    from armtrack.reference import ik_path
    ref = ik_reference(ur5, TaskReference(_circle), grid, ik_path(ur5, _circle(grid[:1])[0], q0)[0])
    first = sample_reference(ref, grid)
    for chunk in np.array_split(grid[::-1], 7):          # any order, any chunking: no state
        sample_reference(ref, chunk)
    again = sample_reference(ref, grid)
    for f in ("q_d", "qd_d", "qdd_d", "x_d"):
        np.testing.assert_array_equal(getattr(first, f), getattr(again, f))


def test_ik_image_solves_the_path_and_is_continuous_and_differentiable():
    from armtrack.robot.io import load_zoo as load
    from armtrack.robot.kinematics import fkine
    from armtrack.reference import ik_path
    ur5 = load("ur5")
    q0 = np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0])
    grid = np.arange(0, 1.5 + 1e-12, 2e-3)
    ref = ik_reference(ur5, TaskReference(_circle), grid, ik_path(ur5, _circle(grid[:1])[0], q0)[0])
    r = ref.sample(grid)
    q, qd, qdd = r.q_d[:, 0], r.qd_d[:, 0], r.qdd_d[:, 0]
    np.testing.assert_allclose(fkine(ur5, q)[:, :3, 3], _circle(grid)[0], rtol=0, atol=1e-7)
    assert np.abs(np.diff(q, axis=0)).max() < 0.05       # one branch, no 2 pi jumps
    # qd and qdd are the derivatives of q along the grid (central differences, O(h^2)).
    h = grid[1] - grid[0]
    np.testing.assert_allclose((q[2:] - q[:-2]) / (2 * h), qd[1:-1], rtol=0, atol=2e-4)
    np.testing.assert_allclose((qd[2:] - qd[:-2]) / (2 * h), qdd[1:-1], rtol=0, atol=2e-3)
    # Between the grid points: the Hermite interpolant, close to the exact IK.
    mid = grid[:-1] + 0.37 * h
    qm = ref.sample(mid).q_d[:, 0]
    np.testing.assert_allclose(fkine(ur5, qm)[:, :3, 3], _circle(mid)[0], rtol=0, atol=1e-8)


def test_unreachable_task_path_is_reported_with_time_and_position():
    from armtrack.robot.io import load_zoo as load
    ur5 = load("ur5")

    def far(ts):
        p = np.stack([0.4 + 1.5 * ts, 0 * ts, 0.3 + 0 * ts], -1)
        return p, np.broadcast_to([1.5, 0, 0], p.shape), np.zeros_like(p)
    q0 = np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0])
    with pytest.raises(UnreachableError, match=r"out of reach at t = 0\.\d+ s") as e:
        ik_reference(ur5, TaskReference(far), np.arange(0, 1.0, 0.01), q0)
    assert 0.1 < e.value.t < 1.0


def test_task_reference_rows_inferred_or_required():
    two = TaskReference(lambda ts: (np.ones((len(ts), 2)), np.zeros((len(ts), 2)), np.zeros((len(ts), 2))))
    r = two.sample(np.zeros(3))
    assert r.x_d.shape == (3, 1, 4, 4) and np.all(r.x_d[..., :2, 3] == 1.0) and np.all(r.x_d[..., 2, 3] == 0.0)
    one = TaskReference(lambda ts: (np.ones((len(ts), 1)),) * 3)
    with pytest.raises(InputError, match="explicit rows"):
        one.sample(np.zeros(2))
    z = TaskReference(lambda ts: (np.ones((len(ts), 1)),) * 3, rows=(2,)).sample(np.zeros(2))
    assert np.all(z.x_d[..., 2, 3] == 1.0)
    with pytest.raises(InputError, match=r"shape \(K, 2\)"):
        TaskReference(lambda ts: (np.ones((len(ts), 3)),) * 3, rows=(0, 1)).sample(np.zeros(2))
