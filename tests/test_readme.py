"""Every command the README shows runs as shown, each in a fresh process, with
the exit status the README states (0 unless a line says ``# exit N``).

The commands run in order from a scratch folder holding a copy of
``scenarios/`` (as from the root of a checkout), so a later command can use
what an earlier one wrote (``verify runs/c`` after ``run ... --out runs/c``).
The two install lines at the top (``pip install ... && ...``) are what CI
itself runs: ``.ci/run``'s newcomer stage and test stage.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def _blocks(lang):
    text = README.read_text("utf-8")
    return re.findall(rf"```{lang}\n(.*?)```", text, flags=re.S)


def readme_commands() -> list[tuple[list[str], int, str]]:
    """(argv, expected exit status, line) of every ``armtrack`` line in the README's bash blocks."""
    out = []
    for block in _blocks("bash"):
        for line in block.splitlines():
            line = line.strip()
            if not line.startswith("armtrack "):
                continue
            m = re.search(r"#\s*exit (\d+)", line)
            out.append((shlex.split(line, comments=True), int(m.group(1)) if m else 0, line))
    return out


def _armtrack() -> list[str]:
    exe = Path(sys.executable).parent / "armtrack"
    if exe.is_file():
        return [str(exe)]
    found = shutil.which("armtrack")
    return [found] if found else [sys.executable, "-m", "armtrack.cli"]


def test_the_readme_shows_the_main_job_and_the_test_command():
    first = _blocks("bash")[:2]
    assert first[0].strip() == "pip install -e . && armtrack reproduce all --out out"
    assert first[1].strip() == "pip install -e '.[test]' && pytest"
    ci = (ROOT / ".ci" / "run").read_text()
    assert "pip install -e '.[test]' && pytest\n" in ci


def test_every_readme_command_runs_as_shown(tmp_path):
    cmds = readme_commands()
    assert len(cmds) >= 15, cmds
    shutil.copytree(ROOT / "scenarios", tmp_path / "scenarios")
    env = {**os.environ, "MPLBACKEND": "Agg"}
    exe = _armtrack()
    for argv, status, line in cmds:
        r = subprocess.run(exe + argv[1:], cwd=tmp_path, capture_output=True, text=True, timeout=600, env=env)
        assert r.returncode == status, f"{line}\nexit {r.returncode}\nstdout: {r.stdout[-2000:]}\nstderr: {r.stderr[-2000:]}"
        assert "Traceback" not in r.stderr + r.stdout, line
    # What the commands said they wrote is there.
    for f in ("out/seed002/report.html", "runs/ct/report.html", "runs/c/run/runlog.npz", "runs/c/verification.json",
              "prog.script", "replay.html", "sweeps/gains/report.html", "out/verify/verification.json"):
        assert (tmp_path / f).is_file(), f


def test_readme_python_example_runs(tmp_path):
    shutil.copytree(ROOT / "scenarios", tmp_path / "scenarios")
    blocks = _blocks("python")
    assert blocks
    for code in blocks:
        r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                           timeout=600, env={**os.environ, "MPLBACKEND": "Agg"})
        assert r.returncode == 0, r.stderr[-3000:]
    assert (tmp_path / "sweeps" / "s" / "registry.sqlite").is_file()


@pytest.mark.parametrize("args", [("fk", "elbow3", "0.3", "0.4", "-0.5"), ("fk", "ur5", "-0", "-1.5708", "1.5708",
                                                                          "0", "-1e-3", "0"),
                                  ("ik", "elbow3", "-0.3", "0.45", "1.0")])
def test_negative_numbers_are_values(args):
    r = subprocess.run(_armtrack() + list(args), capture_output=True, text=True, timeout=120)
    assert r.returncode in (0, 1), r.stderr
    assert "No such option" not in r.stderr
    assert ("position" in r.stdout) if args[0] == "fk" else ("solution" in r.stdout)
