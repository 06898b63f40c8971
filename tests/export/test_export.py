"""Exporters: parse each program back and compare with the trajectory; the CLI refuses violations without --force."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from armtrack.export import to_csv, to_krl, to_rapid, to_urscript
from armtrack.robot.io import load_zoo

ATOL = 1e-6   # rad


def traj(robot, T=60, seed=0):
    rng = np.random.default_rng(seed)
    t = np.cumsum(np.r_[0.0, rng.uniform(0.008, 0.05, T - 1)])
    lo, hi = robot.qlim
    mid, span = (lo + hi) / 2, np.minimum(hi - lo, 2 * np.pi) / 2
    q = mid + 0.9 * span * np.sin(np.outer(t, rng.uniform(0.5, 2, robot.n)) + rng.uniform(0, 6, robot.n))
    return t, q


# ---- tiny parsers, one per language -------------------------------------------------------------
NUM = r"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?"


def parse_urscript(text):
    q, dt = [], []
    m = re.search(r"movej\(\[([^\]]*)\]", text)
    q.append([float(x) for x in m.group(1).split(",")])
    for m in re.finditer(rf"servoj\(\[([^\]]*)\],\s*t=({NUM})", text):
        q.append([float(x) for x in m.group(1).split(",")])
        dt.append(float(m.group(2)))
    assert len(re.findall(r"^def ", text, re.M)) == 1 and text.rstrip().endswith(")")
    return np.array(q), np.array(dt)


def parse_rapid(text):
    assert text.startswith("MODULE ") and "ENDMODULE" in text
    targets = {m.group(1): [float(x) for x in m.group(2).split(",")]
               for m in re.finditer(r"CONST jointtarget (\w+):=\[\[([^\]]*)\],\[([^\]]*)\]\];", text)}
    order = re.findall(r"MoveAbsJ (\w+),", text)
    times = [float(x) for x in re.findall(rf"\\T:=({NUM})", text)]
    return np.array([targets[k] for k in order]), np.array(times)


def parse_krl(src, dat, name):
    assert re.search(rf"^DEF {name}\( \)", src, re.M) and src.rstrip().endswith("END")
    assert re.search(rf"^DEFDAT {name}", dat, re.M) and "ENDDAT" in dat
    pts = {}
    for m in re.finditer(r"DECL E6AXIS (\w+)=\{([^}]*)\}", dat):
        vals = dict(kv.strip().split() for kv in m.group(2).split(","))
        pts[m.group(1)] = [float(vals[f"A{i}"]) for i in range(1, 7)]
    order = re.findall(r"^\s*S?PTP (XP\d+)", src, re.M)
    return np.array([pts[k] for k in order])


def parse_csv(text):
    rows = [r for r in text.splitlines() if r and not r.startswith("#")]
    assert rows[0].startswith("t,q1")
    a = np.array([[float(x) for x in r.split(",")] for r in rows[1:]])
    return a[:, 0], a[:, 1:]


# ---- round trips ---------------------------------------------------------------------------------
def test_urscript_round_trip():
    r = load_zoo("ur5")
    t, q = traj(r)
    qq, dt = parse_urscript(to_urscript(r, t, q, header="test"))
    np.testing.assert_allclose(qq, q, atol=ATOL)
    np.testing.assert_allclose(dt, np.diff(t), atol=1e-6)
    assert np.all((qq >= r.qlim[0]) & (qq <= r.qlim[1]))          # radians


class _URRuntime:
    """The URScript motion functions used by the exporter, with the signatures of the
    UR Script Manual (e-Series): movej(q, a=1.4, v=1.05, t=0, r=0),
    servoj(q, a, v, t=0.002, lookahead_time=0.1, gain=300), stopj(a).  Recording
    calls lets Python's own parser and call binding check the program: a wrong
    keyword, a missing argument or an unbalanced block fails here, not in a regex."""

    def __init__(self):
        self.calls = []

    def movej(self, q, a=1.4, v=1.05, t=0, r=0):
        self.calls.append(("movej", list(q), t))

    def servoj(self, q, a=0.0, v=0.0, t=0.002, lookahead_time=0.1, gain=300):
        assert 0.03 <= lookahead_time <= 0.2 and 100 <= gain <= 2000   # the manual's ranges
        self.calls.append(("servoj", list(q), t))

    def stopj(self, a):
        assert a > 0
        self.calls.append(("stopj", None, 0.0))


def _run_urscript(text):
    """Execute a URScript program of the exporter's subset with Python: ``def name():`` blocks
    closed by ``end`` at the same indentation (URScript) become indented Python blocks."""
    import ast
    lines = []
    for line in text.splitlines():
        if line.strip() == "end":
            continue                            # the block is closed by indentation in Python
        lines.append(line)
    tree = ast.parse("\n".join(lines))         # a syntax error in the program fails here
    calls = {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
    rt = _URRuntime()
    defs = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert calls <= {"movej", "servoj", "stopj"} | defs, calls
    exec(compile(tree, "<urscript>", "exec"), {"movej": rt.movej, "servoj": rt.servoj, "stopj": rt.stopj,
                                                "__builtins__": {}})
    return rt.calls


def test_urscript_program_runs_on_a_runtime_with_the_manuals_signatures():
    r = load_zoo("ur5")
    t, q = traj(r)
    text = to_urscript(r, t, q, header="test\nsecond line")
    assert text.count("\nend\n") == 1 and text.rstrip().endswith("()")
    calls = _run_urscript(text)
    assert [c[0] for c in calls] == ["movej"] + ["servoj"] * (len(t) - 1) + ["stopj"]
    np.testing.assert_allclose([c[1] for c in calls[:-1]], q, atol=ATOL)
    np.testing.assert_allclose([c[2] for c in calls[1:-1]], np.diff(t), atol=1e-6)


@pytest.mark.parametrize("model", ["ur5", "puma560", "elbow3"])
def test_rapid_round_trip_in_degrees(model):
    r = load_zoo(model)
    t, q = traj(r)
    deg, times = parse_rapid(to_rapid(r, t, q, name="prog"))
    assert deg.shape == (len(t), 6)
    np.testing.assert_allclose(np.radians(deg[:, :r.n]), q, atol=ATOL)
    assert np.all(deg[:, r.n:] == 0)
    lo, hi = np.degrees(r.qlim)
    assert np.all((deg[:, :r.n] >= lo - 1e-6) & (deg[:, :r.n] <= hi + 1e-6))
    np.testing.assert_allclose(times, np.diff(t), atol=1e-6)


@pytest.mark.parametrize("motion", ["spline", "ptp"])
@pytest.mark.parametrize("model", ["ur5", "elbow3"])
def test_krl_round_trip_in_degrees(model, motion):
    r = load_zoo(model)
    t, q = traj(r)
    src, dat = to_krl(r, t, q, name="HELIX", motion=motion)
    deg = parse_krl(src, dat, "HELIX")
    np.testing.assert_allclose(np.radians(deg[:, :r.n]), q, atol=ATOL)
    lo, hi = np.degrees(r.qlim)
    assert np.all((deg[:, :r.n] >= lo - 1e-6) & (deg[:, :r.n] <= hi + 1e-6))
    assert ("PTP_SPLINE" in src) == (motion == "spline")


def test_csv_round_trip_is_exact():
    r = load_zoo("ur5")
    t, q = traj(r)
    tt, qq = parse_csv(to_csv(r, t, q, header="a\nb"))
    assert np.array_equal(tt, t) and np.array_equal(qq, q)


def test_urscript_needs_six_axes():
    from armtrack.errors import InputError
    r = load_zoo("elbow3")
    with pytest.raises(InputError, match="6-axis"):
        to_urscript(r, *traj(r))


# ---- CLI -----------------------------------------------------------------------------------------
def run(*args):
    return subprocess.run([sys.executable, "-m", "armtrack.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=180)


def _verified(tmp_path, robot_name, q_shift=0.0, name="v"):
    r = load_zoo(robot_name)
    t = np.linspace(0, 1, 21)
    q = (np.tile([0.1, -1.2, 1.3, -1.6, -1.4, 0.2], (21, 1)) + 0.2 * t[:, None])[:, :r.n]
    q[:, 2] += q_shift
    if robot_name == "elbow3":
        q = np.stack([0.3 * t, np.radians(20) + 0 * t, np.radians(30) + 0 * t], 1)
    f = tmp_path / f"{name}.csv"
    f.write_text("t," + ",".join(f"q{i + 1}" for i in range(r.n)) + "\n" +
                 "\n".join(",".join(repr(float(x)) for x in (ti, *qi)) for ti, qi in zip(t, q)) + "\n")
    out = tmp_path / f"{name}_out"
    res = run("verify", f, "-m", robot_name, "-o", out, "-q")
    return out, t, q, res


def test_cli_exports_a_feasible_trajectory_where_pointed(tmp_path):
    out, t, q, res = _verified(tmp_path, "ur5")
    assert res.returncode == 0, res.stdout + res.stderr
    target = tmp_path / "programs" / "demo.script"
    r = run("export", out, "-f", "urscript", "-o", target)
    assert r.returncode == 0, r.stderr
    qq, _ = parse_urscript(target.read_text())
    np.testing.assert_allclose(qq, q, atol=ATOL)
    r = run("export", out / "verification.json", "-f", "krl", "-o", tmp_path / "DEMO.src")
    assert r.returncode == 0, r.stderr
    deg = parse_krl((tmp_path / "DEMO.src").read_text(), (tmp_path / "DEMO.dat").read_text(), "DEMO")
    np.testing.assert_allclose(np.radians(deg), q, atol=ATOL)
    r = run("export", out, "-f", "rapid", "-o", tmp_path / "demo.mod")
    assert r.returncode == 0
    r = run("export", out, "-f", "csv", "-o", tmp_path / "demo.csv")
    assert r.returncode == 0
    assert np.array_equal(parse_csv((tmp_path / "demo.csv").read_text())[1], q)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []   # no temp files left


def test_cli_refuses_violations_unless_forced(tmp_path):
    out, t, q, res = _verified(tmp_path, "ur5", q_shift=1.8)   # elbow folded onto the upper arm
    assert res.returncode == 1, res.stdout + res.stderr
    doc = json.loads((out / "verification.json").read_text())
    assert not doc["feasible"]
    r = run("export", out, "-f", "urscript", "-o", tmp_path / "x.script")
    assert r.returncode == 1
    assert "refusing to export" in r.stderr and "--force" in r.stderr and "collides" in r.stderr
    assert not (tmp_path / "x.script").exists()
    r = run("export", out, "-f", "urscript", "-o", tmp_path / "x.script", "--force")
    assert r.returncode == 0 and (tmp_path / "x.script").is_file()
    assert "NOT FEASIBLE" in (tmp_path / "x.script").read_text()


def test_cli_rejects_a_trajectory_changed_after_verification(tmp_path):
    out, t, q, res = _verified(tmp_path, "ur5")
    f = out / "verified_trajectory.csv"
    lines = f.read_text().splitlines()
    lines[-1] = lines[-1][:-1] + ("1" if lines[-1][-1] != "1" else "2")
    f.write_text("\n".join(lines) + "\n")
    r = run("export", out, "-f", "csv", "-o", tmp_path / "a.csv")
    assert r.returncode == 2 and "changed after it was verified" in r.stderr


def test_cli_export_bad_input_exit_2(tmp_path):
    r = run("export", tmp_path, "-f", "csv", "-o", tmp_path / "a.csv")
    assert r.returncode == 2 and "verification.json" in r.stderr
    out, t, q, res = _verified(tmp_path, "elbow3", name="e")
    assert res.returncode == 0, res.stdout + res.stderr
    r = run("export", out, "-f", "urscript", "-o", tmp_path / "a.script", "--force")
    assert r.returncode == 2 and "6-axis" in r.stderr
