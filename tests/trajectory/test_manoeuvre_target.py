"""ManoeuvreTarget: piecewise constant velocity, an instant turn and a dead stop."""

import dataclasses

import numpy as np
import pytest

from armtrack.errors import InputError
from armtrack.sensing import stereo_rig, visibility
from armtrack.trajectory import CosineTarget, ManoeuvreTarget, get_target, make_target

T = np.linspace(0.0, 10.0, 1001)
V0 = np.array([0.0, 0.05, 0.0])
V1 = np.array([-0.05, 0.0, 0.0])  # +y turned by +90 deg about +z


def test_defaults_start_where_the_cosine_target_starts():
    np.testing.assert_array_equal(ManoeuvreTarget().sample([0.0]).p[0], CosineTarget().sample([0.0]).p[0])


def test_position_is_continuous_at_the_switches():
    tg = ManoeuvreTarget()
    eps = 1e-9
    for ts in (3.5, 6.5):
        k = tg.sample([ts - eps, ts, ts + eps])
        np.testing.assert_allclose(k.p[0], k.p[1], atol=1e-10)
        np.testing.assert_allclose(k.p[2], k.p[1], atol=1e-10)
    np.testing.assert_allclose(tg.sample([3.5]).p[0], [0.55, -0.075, 0.2], atol=1e-15)
    np.testing.assert_allclose(tg.sample([6.5]).p[0], [0.40, -0.075, 0.2], atol=1e-15)


def test_velocity_before_between_and_after():
    tg = ManoeuvreTarget()
    k = tg.sample(T)
    before, mid, after = T < 3.5, (T >= 3.5) & (T < 6.5), T >= 6.5
    np.testing.assert_allclose(k.v[before], np.broadcast_to(V0, k.v[before].shape), atol=1e-15)
    np.testing.assert_allclose(k.v[mid], np.broadcast_to(V1, k.v[mid].shape), atol=1e-15)
    assert np.all(k.v[after] == 0)
    assert np.all(k.a == 0)  # the Dirac impulses at the switches are not sampled
    # right-continuous at the switches
    np.testing.assert_allclose(tg.sample([3.5]).v[0], V1, atol=1e-15)
    assert np.all(tg.sample([6.5]).v[0] == 0)
    v0, v1 = tg.velocities()
    np.testing.assert_allclose(v0, V0, atol=1e-15)
    np.testing.assert_allclose(v1, V1, atol=1e-15)
    # the turn keeps the speed and turns by 90 deg
    assert np.isclose(np.linalg.norm(v1), 0.05) and abs(v0 @ v1) < 1e-15


def test_finite_differences_match_velocity_away_from_switches():
    tg = ManoeuvreTarget()
    h = 1e-4
    t = T[(np.abs(T - 3.5) > 2 * h) & (np.abs(T - 6.5) > 2 * h)]
    k, kp, km = tg.sample(t), tg.sample(t + h), tg.sample(t - h)
    np.testing.assert_allclose(k.v, (kp.p - km.p) / (2 * h), atol=1e-10)
    np.testing.assert_allclose(k.a, (kp.v - km.v) / (2 * h), atol=1e-12)


def test_default_path_stays_in_the_workspace_and_the_rig_view():
    p = ManoeuvreTarget().sample(T).p
    assert np.all((p[:, 0] >= 0.3) & (p[:, 0] <= 0.6))
    assert np.all((p[:, 1] >= -0.3) & (p[:, 1] <= 0.3))
    np.testing.assert_allclose(p[:, 2], 0.2, atol=1e-15)
    assert np.all(np.linalg.norm(p, axis=-1) < 0.85)  # AUBO i5 reach ~0.89 m
    rig = stereo_rig()
    assert all(visibility(c, p).all() for c in rig.cameras)


def test_other_axes_and_angles():
    # a turn about the vertical plane normal +x: +y turns to +z
    tg = ManoeuvreTarget(v0=(0.0, 0.1, 0.0), normal=(1.0, 0.0, 0.0), turn_deg=90.0, t_turn=1.0, t_stop=2.0)
    np.testing.assert_allclose(tg.velocities()[1], [0.0, 0.0, 0.1], atol=1e-15)
    # 180 deg reverses; 0 deg keeps going straight
    np.testing.assert_allclose(ManoeuvreTarget(turn_deg=180.0).velocities()[1], -V0, atol=1e-15)
    k = ManoeuvreTarget(turn_deg=0.0).sample(T)
    mid = T < 6.5
    np.testing.assert_allclose(k.p[mid], ManoeuvreTarget().sample([0.0]).p[0] + T[mid, None] * V0, atol=1e-15)
    # negative times extend the first leg
    np.testing.assert_allclose(ManoeuvreTarget().sample([-1.0]).p[0], [0.55, -0.30, 0.2], atol=1e-15)


@pytest.mark.two_paths
def test_batched_parameters_equal_a_loop():
    tg = ManoeuvreTarget(turn_deg=[90.0, -45.0, 30.0], t_turn=[1.0, 2.0, 3.0], p0=(0.5, -0.2, 0.25))
    k = tg.sample(T)
    assert k.p.shape == k.v.shape == k.a.shape == (T.size, 3, 3)
    for b in range(3):
        kb = ManoeuvreTarget(turn_deg=tg.turn_deg[b], t_turn=tg.t_turn[b], p0=tg.p0).sample(T)
        np.testing.assert_allclose(k.p[:, b], kb.p, rtol=0, atol=1e-15)
        np.testing.assert_allclose(k.v[:, b], kb.v, rtol=0, atol=1e-15)
    v0, v1 = tg.velocities()
    assert v0.shape == v1.shape == (3, 3)
    np.testing.assert_allclose(v1[1], 0.05 * np.array([np.sin(np.pi / 4), np.cos(np.pi / 4), 0.0]), atol=1e-15)
    # vector parameters batch too
    kb = ManoeuvreTarget(v0=[[0.0, 0.05, 0.0], [0.05, 0.0, 0.0]]).sample(T)
    assert kb.p.shape == (T.size, 2, 3)


def test_registry_and_scenario_style_options():
    assert get_target("manoeuvre") is ManoeuvreTarget
    tg = make_target("manoeuvre")
    assert isinstance(tg, ManoeuvreTarget) and tg.sample([0.0, 1.0]).p.shape == (2, 3)
    # a scenario file passes lists
    tg = make_target("manoeuvre", p0=[0.5, 0.0, 0.3], v0=[0.1, 0.0, 0.0], t_turn=1.0, t_stop=2.0, turn_deg=-90)
    np.testing.assert_allclose(tg.sample([10.0]).p[0], [0.6, -0.1, 0.3], atol=1e-15)
    with pytest.raises(InputError, match="bad options"):
        make_target("manoeuvre", speed=0.1)
    names = {f.name for f in dataclasses.fields(ManoeuvreTarget)}
    assert names == {"p0", "v0", "t_turn", "turn_deg", "t_stop", "normal"}


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"t_turn": -1.0}, "t_turn"),
        ({"t_stop": 3.0}, "t_stop"),
        ({"t_stop": 3.5}, "t_stop"),
        ({"t_turn": [1.0, 5.0], "t_stop": 4.0}, "t_stop"),
        ({"t_turn": np.nan}, "t_turn"),
        ({"t_stop": np.inf}, "t_stop"),
        ({"turn_deg": np.nan}, "turn_deg"),
        ({"p0": (0.5, 0.0)}, "p0"),
        ({"v0": (0.0, np.inf, 0.0)}, "v0"),
        ({"normal": (0.0, 0.0, 2.0)}, "normal"),
        ({"t_turn": [1.0, 2.0], "turn_deg": [1.0, 2.0, 3.0]}, "disagree on B"),
    ],
)
def test_bad_input(kw, match):
    with pytest.raises(InputError, match=match):
        ManoeuvreTarget(**kw)
    with pytest.raises(InputError):
        make_target("manoeuvre", **kw)
