"""3-D replay: scene data (frames, link segments, colours, events), the offline HTML file, the CLI, the live viewer."""

import dataclasses
import json
import os
import re
import socket
import urllib.request
from functools import lru_cache

import numpy as np
import pytest
from click.testing import CliRunner

from armtrack.errors import InputError
from armtrack.report import replay as RP
from armtrack.report.replay_html import render_html, write_html
from armtrack.robot.io import get_model
from armtrack.robot.kinematics import fkine_all
from armtrack.sim import RunLog

Q0 = np.array([0.2, 0.5, -0.4])
AMP = np.array([0.6, 0.5, 0.8])
W = np.array([2.0, 3.0, 4.0])


@lru_cache(maxsize=None)
def make_run(duration: float = 1.0, log_every: int = 10) -> RunLog:
    """elbow3 under PD tracking a sine reference, logged every 10 ms (T = 101)."""
    from armtrack.control.basic import PD, PDParams
    from armtrack.sim import joint_reference, simulate

    robot = get_model("elbow3")
    ref = joint_reference(fn=lambda t: (Q0 + AMP * np.sin(W * t[:, None]), AMP * W * np.cos(W * t[:, None]),
                                        -AMP * W * W * np.sin(W * t[:, None])))
    return simulate(robot, PD, PDParams(Kp=400.0, Kd=40.0, gravity_comp=True), ref, duration, q0=Q0,
                    log_every=log_every)


def status_dict(log, collide=(30, 40), near=(60, 65)):
    st = np.zeros(log.T, int)
    st[collide[0]:collide[1]] |= RP.STATUS_BITS["COLLISION"]
    st[near[0]:near[1]] |= RP.STATUS_BITS["NEAR_MISS"]
    return {"t": log.t.tolist(), "status": st.tolist()}


CELL = {
    "name": "demo",
    "workpiece": {"name": "pipe", "shape": "pipe", "radius": 0.15, "inner_radius": 0.12, "length": 0.8,
                  "pose": {"xyz": [0.8, 0.0, 0.5], "rpy_deg": [0, 90, 0]}},
    "obstacles": [{"name": "table", "shape": "box", "size": [1.0, 0.8, 0.05], "pose": {"xyz": [0.8, 0, 0.2]}},
                  {"name": "ball", "shape": "sphere", "radius": 0.1, "pose": {"xyz": [0.3, 0.6, 0.3]}},
                  {"name": "post", "shape": "cylinder", "radius": 0.05, "length": 0.5,
                   "pose": {"xyz": [-0.4, 0.3, 0.25]}},
                  {"name": "bar", "shape": "capsule", "radius": 0.03, "length": 0.4,
                   "pose": {"xyz": [-0.4, -0.3, 0.25]}}],
    "robot": {"link_radius": [0.06, 0.04, 0.03], "tool_radius": 0.02},
    "paint": {"grid": [60, 20]},
}

CELL_TOML = """name = "demo"
[workpiece]
name = "pipe"
shape = "pipe"
radius = 0.15
inner_radius = 0.12
length = 0.8
pose = { xyz = [0.8, 0.0, 0.5], rpy_deg = [0, 90, 0] }
[[obstacles]]
name = "table"
shape = "box"
size = [1.0, 0.8, 0.05]
pose = { xyz = [0.8, 0.0, 0.2] }
[paint]
grid = [60, 20]
"""


def cell():
    from armtrack.verify.cell import cell_from_dict
    return cell_from_dict(CELL, n_joints=3)


def thickness(nu=60, nv=20):
    return (np.abs(np.sin(np.linspace(0, 3, nu)))[:, None] * np.linspace(1, 2, nv)[None, :] * 20e-6).ravel()


# ---------------------------------------------------------------- frames and links
def test_frames_per_sample_equal_fk():
    log, robot = make_run(), get_model("elbow3")
    s = RP.build_scene(log, robot)
    assert s.K == log.T == 101
    np.testing.assert_array_equal(s.index, np.arange(log.T))
    np.testing.assert_array_equal(s.t, log.t)
    assert s.frames.shape == (log.T, robot.n + 2, 4, 4)
    np.testing.assert_allclose(s.frames, fkine_all(robot, log.q[:, 0], include_tool=True), rtol=0, atol=1e-12)
    # The tool path is the tool frame's origin, which the simulator logged independently.
    np.testing.assert_allclose(s.tool_path, log.tool_pos[:, 0], rtol=0, atol=1e-12)


def test_link_segments_join_consecutive_frame_origins():
    log, robot = make_run(), get_model("elbow3")
    s = RP.build_scene(log, robot)
    # elbow3 has no tool offset: the flange -> TCP segment has zero length and is dropped, as in verify.collision.
    assert s.segments.tolist() == [[0, 1], [1, 2], [2, 3]]
    F = fkine_all(robot, log.q[:, 0], include_tool=True)[:, :, :3, 3]
    P = s.segment_points()
    assert P.shape == (log.T, 3, 2, 3)
    for k, (i, j) in enumerate(s.segments):
        np.testing.assert_allclose(P[:, k, 0], F[:, i], atol=1e-12)
        np.testing.assert_allclose(P[:, k, 1], F[:, j], atol=1e-12)
    # Link lengths from the model's DH parameters: d1 = 0.6, a2 = 0.6, a3 = 0.4.
    np.testing.assert_allclose(np.linalg.norm(P[:, :, 1] - P[:, :, 0], axis=-1), [[0.6, 0.6, 0.4]] * log.T,
                               atol=1e-12)
    np.testing.assert_allclose(s.link_radius, RP.DEFAULT_LINK_RADIUS)


def test_tool_offset_adds_a_tool_segment_with_the_cell_radius():
    log = make_run()
    robot = get_model("elbow3")
    tool = np.eye(4)
    tool[:3, 3] = [0.1, 0.0, 0.05]
    robot = dataclasses.replace(robot, tool=tool)
    s = RP.build_scene(log, robot, cell=cell())
    assert s.segments.tolist() == [[0, 1], [1, 2], [2, 3], [3, 4]]
    np.testing.assert_allclose(s.link_radius, [0.06, 0.04, 0.03, 0.02])
    P = s.segment_points()
    np.testing.assert_allclose(np.linalg.norm(P[:, 3, 1] - P[:, 3, 0], axis=-1), np.hypot(0.1, 0.05), atol=1e-12)


def test_reference_path_is_fk_of_the_joint_reference_and_target_from_extra():
    log, robot = make_run(), get_model("elbow3")
    tgt = np.random.default_rng(0).normal(size=(log.T, 1, 3))
    log2 = dataclasses.replace(log, extra={**log.extra, "target": tgt})
    s = RP.build_scene(log2, robot)
    np.testing.assert_allclose(s.ref_path, fkine_all(robot, log.ref["q_d"][:, 0], include_tool=True)[:, -1, :3, 3],
                               atol=1e-12)
    np.testing.assert_allclose(s.target_path, tgt[:, 0])
    # A pose reference x_d wins over q_d.
    xd = np.tile(np.eye(4), (log.T, 1, 1, 1))
    xd[..., :3, 3] = tgt
    s = RP.build_scene(dataclasses.replace(log, ref={**log.ref, "x_d": xd}), robot)
    np.testing.assert_allclose(s.ref_path, tgt[:, 0])


# ---------------------------------------------------------------- colours and events
def test_colours_follow_the_status_bits():
    log, robot = make_run(), get_model("elbow3")
    s = RP.build_scene(log, robot, verification=status_dict(log))
    red, orange, blue = (np.array(RP.COLORS[k]) for k in ("violation", "warning", "robot"))
    for i in range(s.K):
        want = red if 30 <= i < 40 else orange if 60 <= i < 65 else blue
        np.testing.assert_array_equal(s.robot_color[i], want)
    assert [(e["check"], e["severity"], e["start"], e["end"]) for e in s.events] == [
        ("COLLISION", "violation", 30, 39), ("NEAR_MISS", "warning", 60, 64)]
    assert s.events[0]["t_start"] == pytest.approx(0.30) and s.events[0]["t_end"] == pytest.approx(0.39)
    assert not s.notes


def test_violation_outranks_warning_on_the_same_sample():
    log, robot = make_run(), get_model("elbow3")
    v = status_dict(log, collide=(50, 52), near=(50, 60))
    s = RP.build_scene(log, robot, verification=v)
    np.testing.assert_array_equal(s.robot_color[50:52], [RP.COLORS["violation"]] * 2)
    np.testing.assert_array_equal(s.robot_color[52:60], [RP.COLORS["warning"]] * 8)


def test_decimation_keeps_every_violation_visible():
    log, robot = make_run(), get_model("elbow3")
    v = status_dict(log, collide=(33, 34), near=(0, 0))     # one violating sample
    s = RP.build_scene(log, robot, verification=v, max_samples=20)
    assert s.K <= 20 and s.index[0] == 0 and s.index[-1] == log.T - 1
    assert 33 not in s.index.tolist()                        # not itself shown ...
    bad = np.flatnonzero(s.status & RP.VIOLATION_MASK)
    assert len(bad) == 1 and abs(s.index[bad[0]] - 33) <= 3   # ... but its neighbour turns red
    np.testing.assert_array_equal(s.robot_color[bad[0]], RP.COLORS["violation"])
    np.testing.assert_allclose(s.frames, fkine_all(robot, log.q[s.index, 0], include_tool=True), atol=1e-12)


def test_without_verification_the_model_limits_are_checked():
    robot = get_model("elbow3")
    T = 50
    t = np.linspace(0, 1, T)
    q = np.zeros((T, 1, 3))
    q[:, 0, 1] = np.linspace(0, 2.0, T)                       # J2 passes its 75 deg limit
    z = np.zeros_like(q)
    log = RunLog(t=t, q=q, qd=z, qdd=z, tau=z, meta={"robot": "elbow3"})
    s = RP.build_scene(log, robot)
    over = q[:, 0, 1] > np.radians(75)
    assert np.array_equal((s.status & RP.STATUS_BITS["JOINT_LIMIT"]) != 0, over)
    assert np.array_equal(np.all(s.robot_color == RP.COLORS["violation"], axis=1), over)
    assert s.events[0]["check"] == "JOINT_LIMIT" and any("no verification" in n for n in s.notes)
    assert s.ref_path is None and s.target_path is None


def test_status_matched_by_time_and_length_errors():
    log, robot = make_run(), get_model("elbow3")
    tv = log.t[::2]                                          # verified at half the rate
    st = np.where((tv >= 0.3) & (tv < 0.4), RP.STATUS_BITS["TORQUE"], 0)
    s = RP.build_scene(log, robot, verification={"t": tv.tolist(), "status": st.tolist()})
    on = (s.status & RP.STATUS_BITS["TORQUE"]) != 0
    assert on[30:39].all() and not on[:29].any() and not on[41:].any()
    with pytest.raises(InputError, match="give 't'"):
        RP.build_scene(log, robot, verification={"status": [0, 1, 2]})
    with pytest.raises(InputError, match="status"):
        RP.build_scene(log, robot, verification={"status": "bad"})
    with pytest.raises(InputError, match="expected a per-sample"):
        RP.build_scene(log, robot, verification={"format": "x"})
    with pytest.raises(InputError, match="episode"):
        RP.build_scene(log, robot, episode=1)
    with pytest.raises(InputError, match="joints"):
        RP.build_scene(log, get_model("planar2"))


def test_status_bits_match_verify():
    checks = pytest.importorskip("armtrack.verify.checks")
    assert RP.STATUS_BITS == {s.name: int(s) for s in checks.Status}
    assert RP.VIOLATION_MASK == checks.VIOLATIONS and RP.WARNING_MASK == checks.WARNINGS


# ---------------------------------------------------------------- cell and paint
def test_cell_solids_are_tessellated_closed_and_outward():
    c = cell()
    for solid in c.solids:
        if solid.shape == "pipe":
            continue
        v, f = RP.tessellate_solid(solid)
        # Closed, outward-wound surface: the divergence theorem gives the volume, positive.
        a, b, cc = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        vol = np.einsum("ij,ij->i", a, np.cross(b, cc)).sum() / 6
        exact = {"box": np.prod(solid.size), "sphere": 4 / 3 * np.pi * solid.radius ** 3,
                 "cylinder": np.pi * solid.radius ** 2 * solid.length,
                 "capsule": np.pi * solid.radius ** 2 * (solid.length + 4 / 3 * solid.radius)}[solid.shape]
        assert vol == pytest.approx(exact, rel=0.05), solid.name
    pipe = c.workpiece
    v, f = RP.tessellate_solid(pipe)
    a, b, cc = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, cc)).sum() / 6
    assert vol == pytest.approx(np.pi * (pipe.radius ** 2 - pipe.inner_radius ** 2) * pipe.length, rel=0.05)


def test_workpiece_coloured_by_paint_thickness():
    log, robot = make_run(), get_model("elbow3")
    th = thickness()
    v = {**status_dict(log), "paint": {"thickness": th.tolist(), "grid": [60, 20]}}
    s = RP.build_scene(log, robot, cell=cell(), verification=v)
    names = [m.name for m in s.meshes]
    assert names == ["pipe", "table", "ball", "post", "bar", "pipe (paint)"]
    pm = s.meshes[-1]
    assert pm.role == "paint" and len(pm.faces) == 2 * 60 * 20
    assert s.paint["min"] == pytest.approx(th.min() * 1e6) and s.paint["max"] == pytest.approx(th.max() * 1e6)
    # Thinnest and thickest cells get the colour map's ends.
    import matplotlib
    cmap = matplotlib.colormaps["viridis"]
    k_min, k_max = int(np.argmin(th)), int(np.argmax(th))
    np.testing.assert_allclose(pm.face_colors[2 * k_min], cmap(0.0)[:3], atol=1e-9)
    np.testing.assert_allclose(pm.face_colors[2 * k_max], cmap(1.0)[:3], atol=1e-9)
    # The painted side sits on the pipe's outer radius (local frame: rotation about y by 90 deg).
    P = np.asarray(cell().workpiece.pose)
    loc = (pm.vertices - P[:3, 3]) @ P[:3, :3]
    np.testing.assert_allclose(np.hypot(loc[:, 0], loc[:, 1]), 0.15, atol=1e-12)
    # The plain workpiece no longer has its outer side (the paint overlay replaces it).
    plain = s.meshes[0]
    lp = (plain.vertices - P[:3, 3]) @ P[:3, :3]
    r = np.hypot(lp[:, 0], lp[:, 1])
    on_side = (np.abs(lp[:, 2]) < 0.39)
    assert not np.any(np.isclose(r[on_side], 0.15))


def test_paint_needs_a_cell_and_a_matching_grid():
    log, robot = make_run(), get_model("elbow3")
    v = {"paint": {"thickness": thickness().tolist(), "grid": [60, 20]}}
    s = RP.build_scene(log, robot, verification=v)
    assert s.paint is None and any("cell file" in n for n in s.notes)
    assert any("limits checked against the model" in n for n in s.notes)
    s = RP.build_scene(log, robot, cell=cell(), verification={"paint": {"thickness": [1e-6] * 7}})
    assert s.paint is None and any("does not match" in n for n in s.notes)
    with pytest.raises(InputError, match="paint.grid"):
        RP.load_verification({"paint": {"thickness": [1e-6] * 7, "grid": [2, 2]}})


def test_verification_object_from_verify():
    pytest.importorskip("coal")
    from armtrack.verify.checks import verify
    from armtrack.verify.trajectory_io import JointTrajectory

    log, robot = make_run(), get_model("elbow3")
    c = cell()
    v = verify(robot, JointTrajectory(t=log.t, q=log.q[:, 0]), c)
    s = RP.build_scene(log, robot, cell=c, verification=v)
    np.testing.assert_array_equal(s.status, v.status)
    bad = (v.status & RP.VIOLATION_MASK) != 0
    assert np.array_equal(np.all(s.robot_color == RP.COLORS["violation"], axis=1), bad)
    # The cell has a [paint] table and verify() evaluates it by default: the film is drawn.
    assert v.paint is not None
    assert s.paint is not None and s.meshes[-1].role == "paint"
    assert s.paint["max"] == pytest.approx(np.nanmax(v.paint.thickness) * 1e6, rel=1e-12)
    assert s.paint["min"] == pytest.approx(np.nanmin(v.paint.thickness) * 1e6, rel=1e-12, abs=1e-12)


def test_verification_json_written_by_armtrack_verify(tmp_path):
    pytest.importorskip("coal")
    from armtrack.verify.commands import run_verify

    d = _run_dir(tmp_path)
    (tmp_path / "cell.toml").write_text(CELL_TOML)
    v, doc, out_dir = run_verify(str(d), "elbow3", str(tmp_path / "cell.toml"), None, episode=0, branch=None,
                                 paint=True)
    f = out_dir / "verification.json"
    log, robot = make_run(), get_model("elbow3")
    from armtrack.verify.cell import load_cell
    s = RP.build_scene(log, robot, cell=load_cell(tmp_path / "cell.toml", n_joints=3), verification=f)
    np.testing.assert_array_equal(s.status, v.status)
    bad = (v.status & RP.VIOLATION_MASK) != 0
    assert np.array_equal(np.all(s.robot_color == RP.COLORS["violation"], axis=1), bad)
    # armtrack verify writes the per-cell film (micrometres): the workpiece is coloured by it.
    um = np.asarray(doc["paint"]["thickness_um"], float)
    assert s.paint is not None and s.meshes[-1].role == "paint"
    assert s.paint["max"] == pytest.approx(np.nanmax(um), rel=1e-12)
    # Without the per-cell list (only the summary metrics) the replay says why it is not coloured.
    doc2 = json.loads(f.read_text())
    doc2["paint"] = {k: x for k, x in doc2["paint"].items() if k not in ("thickness", "thickness_um")}
    (tmp_path / "no_thickness.json").write_text(json.dumps(doc2))
    s2 = RP.build_scene(log, robot, cell=load_cell(tmp_path / "cell.toml", n_joints=3),
                        verification=tmp_path / "no_thickness.json")
    assert s2.paint is None and any("no per-cell thickness" in n for n in s2.notes)
    assert all(m.role != "paint" for m in s2.meshes)


# ---------------------------------------------------------------- offline HTML
def _embedded(text):
    m = re.search(r'<script id="scene-data" type="application/json">(.*?)</script>', text, re.S)
    return json.loads(m.group(1))


def test_html_is_self_contained_and_embeds_the_scene(tmp_path):
    log, robot = make_run(), get_model("elbow3")
    v = {**status_dict(log), "paint": {"thickness": thickness().tolist(), "grid": [60, 20]}}
    s = RP.build_scene(log, robot, cell=cell(), verification=v)
    text = render_html(s, title="<b>x</b> & y")
    assert "<b>x</b>" not in text and "&lt;b&gt;x&lt;/b&gt;" in text
    # Nothing fetched at view time: no URLs, no external scripts/styles/images, a CSP that forbids them.
    assert not re.search(r"https?://|//cdn|<link\b|\bsrc=|@import|url\(", text)
    assert "default-src 'none'" in text
    d = _embedded(text)
    assert d == json.loads(json.dumps(RP.scene_to_dict(s)))
    assert len(d["origins"]) == s.K and len(d["origins"][0]) == robot.n + 2
    np.testing.assert_allclose(d["origins"], s.frames[:, :, :3, 3], atol=1e-5)
    assert d["robot_color"][35] == list(RP.COLORS["violation"])


def test_embedded_json_cannot_close_the_script(tmp_path):
    log, robot = make_run(), get_model("elbow3")
    s = RP.build_scene(log, robot)
    s = dataclasses.replace(s, notes=["</script><script>alert(1)</script>"])
    text = render_html(s)
    assert text.count("</script>") == 2
    assert _embedded(text)["notes"] == ["</script><script>alert(1)</script>"]


def test_write_html_is_atomic_and_stays_where_pointed(tmp_path, monkeypatch):
    log, robot = make_run(), get_model("elbow3")
    s = RP.build_scene(log, robot)
    monkeypatch.chdir(tmp_path)
    out = write_html(s, "sub/replay.html")
    assert out == tmp_path / "sub" / "replay.html" and out.is_file()
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["replay.html"]   # no temp files left
    assert (out.stat().st_mode & 0o777) == 0o666 & ~_umask()     # not the temp file's private 0600
    before = out.read_bytes()
    with pytest.raises(InputError, match="directory"):
        write_html(s, tmp_path / "sub")
    with pytest.raises(InputError, match=".html"):
        write_html(s, tmp_path / "replay.txt")
    # A failed render leaves the old file untouched.
    monkeypatch.setattr("armtrack.report.replay_html.render_html", lambda *a, **k: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        write_html(s, out)
    assert out.read_bytes() == before
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["replay.html"]


def _umask():
    import os
    u = os.umask(0)
    os.umask(u)
    return u


# ---------------------------------------------------------------- CLI
def _run_dir(tmp_path):
    d = tmp_path / "run"
    make_run().save(d)
    return d


def test_cli_view_html(tmp_path):
    from armtrack.cli import cli
    d = _run_dir(tmp_path)
    (tmp_path / "cell.toml").write_text(CELL_TOML)
    log = make_run()
    v = {**status_dict(log), "paint": {"thickness": thickness().tolist(), "grid": [60, 20]}}
    (tmp_path / "verification.json").write_text(json.dumps(v))
    out = tmp_path / "out" / "replay.html"
    r = CliRunner().invoke(cli, ["view", str(d), "--cell", str(tmp_path / "cell.toml"), "--verification",
                                 str(tmp_path / "verification.json"), "--html", str(out)])
    assert r.exit_code == 0, r.output
    assert out.is_file() and str(out) in r.output
    data = _embedded(out.read_text())
    assert [m["name"] for m in data["meshes"]] == ["pipe", "table", "pipe (paint)"]
    assert [e["check"] for e in data["events"]] == ["COLLISION", "NEAR_MISS"]


@pytest.mark.parametrize("args, msg", [
    (["nowhere", "--html", "x.html"], "expected a run directory"),
    (["{run}", "--verification", "{tmp}/missing.json", "--html", "{tmp}/x.html"], "verification file not found"),
    (["{run}", "--verification", "{tmp}/bad.json", "--html", "{tmp}/x.html"], "invalid JSON"),
    (["{run}", "--cell", "{tmp}/badcell.toml", "--html", "{tmp}/x.html"], "workpiece.shape"),
    (["{run}", "--episode", "4", "--html", "{tmp}/x.html"], "episode"),
    (["{run}", "--model", "planar2", "--html", "{tmp}/x.html"], "joints"),
    (["{run}", "--html", "{tmp}/x.png"], ".html"),
])
def test_cli_view_bad_input_exits_2(tmp_path, args, msg):
    from armtrack.cli import cli
    d = _run_dir(tmp_path)
    (tmp_path / "bad.json").write_text("{nope")
    (tmp_path / "badcell.toml").write_text('[workpiece]\nshape = "torus"\n')
    args = [a.format(run=d, tmp=tmp_path) for a in args]
    r = CliRunner().invoke(cli, ["view"] + args)
    assert r.exit_code == 2, r.output
    assert msg in r.output and "Traceback" not in r.output


def test_cli_view_names_the_missing_robot(tmp_path):
    from armtrack.cli import cli
    log = make_run()
    d = tmp_path / "run"
    dataclasses.replace(log, meta={**log.meta, "robot": "no_such_robot"}).save(d)
    r = CliRunner().invoke(cli, ["view", str(d), "--html", str(tmp_path / "x.html")])
    assert r.exit_code == 2 and "meta.robot" in r.output and "--model" in r.output
    r = CliRunner().invoke(cli, ["view", str(d), "--model", "elbow3", "--html", str(tmp_path / "x.html")])
    assert r.exit_code == 0, r.output


# ---------------------------------------------------------------- live viewer
def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listeners(port):
    """Local addresses (hex, as in /proc/net/tcp*) of sockets listening on ``port``."""
    out = []
    for f in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(f).read().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            p = ln.split()
            addr, prt = p[1].rsplit(":", 1)
            if p[3] == "0A" and int(prt, 16) == port:
                out.append(addr)
    return out


def test_live_viewer_binds_to_loopback_only():
    pytest.importorskip("viser")
    if not os.path.isfile("/proc/net/tcp"):
        pytest.skip("needs Linux's /proc/net/tcp to list the listening sockets")
    log, robot = make_run(), get_model("elbow3")
    s = RP.build_scene(log, robot, verification=status_dict(log))
    port = _free_port()
    server, stop = RP.serve(s, host="127.0.0.1", port=port, block=False)
    try:
        port = server.get_port()
        assert server.get_host() == "127.0.0.1"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert r.status == 200
        # The only listener on the port is 127.0.0.1 (hex, little-endian in /proc/net/tcp).
        ls = _listeners(port)
        assert ls and set(ls) == {"0100007F"}, ls
    finally:
        stop()
    assert _listeners(port) == []


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.10", "example.org", "::"])
def test_live_viewer_refuses_non_loopback_hosts(host):
    s = RP.build_scene(make_run(), get_model("elbow3"))
    with pytest.raises(InputError, match="loopback"):
        RP.serve(s, host=host, port=_free_port(), block=False)
