"""The command line end to end, each command in a fresh process: the main job
with its index, sweeps on a Dask scheduler given by address, the last-resort
handler for internal errors, and a closed pipe."""

from __future__ import annotations

import html
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "MPLBACKEND": "Agg"}


def run(*args, cwd=None, timeout=900, env_cols=False):
    env = {**ENV, "COLUMNS": "160"} if env_cols else ENV
    return subprocess.run([sys.executable, "-m", "armtrack.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=env)


def test_reproduce_all_quick_writes_the_index_linking_every_report(tmp_path):
    r = run("reproduce", "all", "--quick", "--out", tmp_path / "out", "-q")
    assert r.returncode == 0, r.stderr
    index = (tmp_path / "out" / "index.html").read_text("utf-8")
    for name in ("seed000", "seed002", "seed003"):
        assert f'href="{name}/report.html"' in index
        assert (tmp_path / "out" / name / "report.html").is_file()
        res = json.loads((tmp_path / "out" / name / "results.json").read_text())
        assert res, name
        # Every row of the comparison table in results.json appears in the index.
        comp = res.get("comparison")
        comps = comp if isinstance(comp, list) else [comp]
        assert comps and all(c and c["rows"] for c in comps), name
        for c in comps:
            if c.get("title"):
                assert html.escape(c["title"]) in index
    assert "Traceback" not in r.stderr


def test_sweep_on_a_dask_scheduler_given_by_address_equals_local(tmp_path):
    distributed = pytest.importorskip("distributed")
    base = tmp_path / "b.toml"
    base.write_text('name = "b"\nduration = 0.3\n[robot]\nmodel = "planar2"\n[reference]\ntype = "circle"\n'
                    'params = { center = [1.0, 0.5], radius = 0.3 }\n[controller]\ntype = "pd"\n'
                    'params = { Kp = [50.0, 50.0] }\n[output]\nlog_every = 20\n')
    sw = tmp_path / "sw.toml"
    sw.write_text('scenario = "b.toml"\nseeds = 2\n[grid]\n"controller.params.Kp" = [[20.0, 20.0], [60.0, 60.0]]\n')
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host="127.0.0.1") as cluster:
        r = run("sweep", sw, "--out", tmp_path / "dask", "--scheduler", cluster.scheduler_address, "-q")
    assert r.returncode == 0, r.stderr
    loc = run("sweep", sw, "--out", tmp_path / "local", "-q")
    assert loc.returncode == 0, loc.stderr

    def rows(d):
        import csv
        with open(tmp_path / d / "results.csv", newline="") as fh:
            return {row["id"]: row for row in csv.DictReader(fh)}

    a, b = rows("dask"), rows("local")
    assert len(a) == len(b) == 4 and a.keys() == b.keys()
    compared = 0
    for k in a:
        assert a[k]["status"] == b[k]["status"] == "done"
        for col, v in a[k].items():
            if col.endswith("error"):
                # Same code on another process: equal up to the machine's summation order.
                assert float(v) == pytest.approx(float(b[k][col]), rel=1e-9, abs=1e-12), (k, col)
                compared += 1
    assert compared == 4 * 3          # max_error, final_error, rms_error of every run


def test_unreachable_scheduler_on_the_cli_exits_2(tmp_path):
    r = run("sweep", ROOT / "scenarios" / "sweep_seed002_gains.toml", "--out", tmp_path / "o",
            "--scheduler", "tcp://127.0.0.1:9", "-q", timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "o").exists()


_CRASH = """
import sys, click
from armtrack import cli
@cli.cli.command("boom")
def boom():
    raise RuntimeError("kaboom: an unexpected bug")
cli.main(sys.argv[1:])
"""


def test_an_internal_error_is_one_line_with_a_report_and_its_own_status(tmp_path):
    env = {**ENV, "TMPDIR": str(tmp_path)}
    r = subprocess.run([sys.executable, "-c", _CRASH, "boom"], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 70
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "internal error: RuntimeError: kaboom" in r.stderr and "--debug" in r.stderr
    report = Path(re.search(r"the full report is in (\S+?);", r.stderr).group(1))
    assert report.parent == tmp_path and "Traceback" in report.read_text() and "kaboom" in report.read_text()
    d = subprocess.run([sys.executable, "-c", _CRASH, "--debug", "boom"], capture_output=True, text=True, env=env,
                       timeout=120)
    assert d.returncode == 1 and "Traceback" in d.stderr and "kaboom" in d.stderr


def test_bad_input_is_still_exit_2_not_an_internal_error(tmp_path):
    long_name = "x" * 5000 + ".toml"
    r = run("fk", long_name, "0", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr) < 1000, r.stderr


def test_a_closed_pipe_ends_quietly():
    p = subprocess.Popen([sys.executable, "-m", "armtrack.cli", "models"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env={**ENV, "COLUMNS": "200"})
    p.stdout.read(10)
    p.stdout.close()
    err = p.stderr.read().decode()
    p.wait(timeout=120)
    assert "Traceback" not in err and "error" not in err.lower(), err


@pytest.mark.parametrize("blocked,args,extra", [
    ("distributed", ("sweep", "scenarios/sweep_seed002_gains.toml", "--out", "o", "--scheduler",
                     "tcp://127.0.0.1:9"), "cluster"),
])
def test_a_missing_extra_names_its_pip_command_and_exits_2(tmp_path, blocked, args, extra):
    # sys.modules[name] = None makes every import of it fail, as on a plain install without the extra.
    code = (f"import sys; sys.modules[{blocked!r}] = None; sys.modules['dask'] = None\n"
            "from armtrack.cli import main; main(sys.argv[1:])")
    r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT, env=ENV,
                       timeout=300)
    assert r.returncode == 2, r.stderr
    assert f"pip install 'armtrack[{extra}]'" in r.stderr and "Traceback" not in r.stderr
    assert not (ROOT / "o").exists()


def test_peer_models_without_their_packages_say_what_to_install():
    code = ("import sys; sys.modules['pinocchio'] = None; sys.modules['roboticstoolbox'] = None\n"
            "from armtrack.errors import InputError\n"
            "from armtrack.peers import to_pinocchio, to_rtb\n"
            "from armtrack.robot.io import load_zoo\n"
            "for f in (to_pinocchio, to_rtb):\n"
            "    try:\n"
            "        f(load_zoo('ur5'))\n"
            "    except InputError as e:\n"
            "        print(e)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("pip install 'armtrack[bench]'") == 2, r.stdout


def test_compare_shows_each_runs_metrics_and_accepts_the_log_folder(tmp_path):
    base = ('duration = 0.5\n[robot]\nmodel = "planar2"\n[reference]\ntype = "circle"\n'
            'params = { center = [1.0, 0.5], radius = 0.3 }\n[controller]\ntype = "pd"\n'
            'params = { Kp = [KP, KP] }\n[output]\nlog_every = 20\n')
    for name, kp in (("soft", 20.0), ("stiff", 400.0)):
        (tmp_path / f"{name}.toml").write_text(base.replace("KP", str(kp)))
        assert run("run", tmp_path / f"{name}.toml", "--out", tmp_path / name, "-q").returncode == 0
    r = run("compare", tmp_path / "soft", tmp_path / "stiff" / "run", env_cols=True)
    assert r.returncode == 0, r.stderr
    row = next(line for line in r.stdout.splitlines() if "rms_error " in line or "rms_error│" in line
               or line.strip("│┃ ").startswith("rms_error"))
    shown = [float(x) for x in re.findall(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?", row.split("rms_error", 1)[1])]
    want = [json.loads((tmp_path / n / "metrics.json").read_text())["rms_error"] for n in ("soft", "stiff")]
    assert shown == pytest.approx(want, rel=5e-4)
    assert want[1] < want[0]                       # the stiffer PD tracks the circle better
    bad = run("compare", tmp_path / "soft", tmp_path / "nothing")
    assert bad.returncode == 2 and "metrics.json" in bad.stderr
