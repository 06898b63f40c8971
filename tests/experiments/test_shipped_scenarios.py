"""Every file shipped in scenarios/ is used by a test: scenario files run as
shipped, the sweep file validates and expands, the cell file loads, and the
numbers on each run's report page are the ones in its metrics.json."""

from __future__ import annotations

import json
import math
import tomllib
from html.parser import HTMLParser
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCEN = ROOT / "scenarios"


def _kind(p: Path) -> str:
    if p.suffix == ".csv":
        return "trajectory"
    d = tomllib.loads(p.read_text("utf-8"))
    if "scenario" in d:
        return "sweep"
    if "duration" in d:
        return "scenario"
    return "cell"


FILES = sorted(p for p in SCEN.iterdir() if p.is_file())
SCENARIOS = [p for p in FILES if p.suffix == ".toml" and _kind(p) == "scenario"]


def test_every_shipped_file_has_a_kind_tested_here():
    kinds = {p.name: _kind(p) for p in FILES}
    assert len(SCENARIOS) >= 6, kinds
    assert set(kinds.values()) <= {"scenario", "sweep", "cell", "trajectory"}, kinds
    assert "sweep_seed002_gains.toml" in kinds and kinds["sweep_seed002_gains.toml"] == "sweep"


class _Table(HTMLParser):
    """Cells of every <tr> of an HTML page (an independent reading of the report)."""

    def __init__(self):
        super().__init__()
        self.rows, self._row, self._cell = [], None, None

    def handle_starttag(self, tag, attrs):
        if tag == "tr":
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = ""

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append(self._cell.strip())
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self.rows.append(self._row)
            self._row = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_shipped_scenario_runs_as_shipped_and_its_report_shows_its_metrics(path, tmp_path):
    from armtrack.experiments.scenario import run_scenario
    from armtrack.sim.runlog import RunLog

    met = run_scenario(path, tmp_path / "out")
    saved = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert saved == json.loads(json.dumps(met))
    numbers = {k: v for k, v in saved.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    assert numbers, saved
    assert all(math.isfinite(v) for v in numbers.values()), saved
    log = RunLog.load(tmp_path / "out")
    assert log.q.shape[0] >= 2 and math.isfinite(float(abs(log.q).max()))
    # The report page, read back by an HTML parser, shows the same numbers (4 significant digits).
    p = _Table()
    p.feed((tmp_path / "out" / "report.html").read_text("utf-8"))
    cells = {r[0]: r[1] for r in p.rows if len(r) == 2}
    for k, v in numbers.items():
        assert k in cells, (k, cells)
        shown = float(cells[k])
        assert shown == pytest.approx(v, rel=5e-4, abs=1e-12), (k, shown, v)


def test_shipped_sweep_validates_and_expands():
    from armtrack.experiments.sweep import expand, load_sweep

    spec = load_sweep(SCEN / "sweep_seed002_gains.toml")
    d = tomllib.loads((SCEN / "sweep_seed002_gains.toml").read_text())
    n_grid = math.prod(len(v) for v in d["grid"].values())
    runs = expand(spec)
    assert len(runs) == n_grid * d["seeds"] == 24
    assert len({r.id for r in runs}) == 24
    assert {tuple(r.overrides["controller.params.Kp"]) for r in runs} == {tuple(v) for v in
                                                                          d["grid"]["controller.params.Kp"]}


def test_shipped_cell_and_trajectory_load():
    from armtrack.robot.io import load_zoo
    from armtrack.verify.cell import load_cell
    from armtrack.verify.trajectory_io import read_trajectory

    cell = load_cell(SCEN / "seed003_cell.toml", n_joints=3)
    assert cell is not None
    tr = read_trajectory(SCEN / "seed003_helix.csv", load_zoo("elbow3"))
    assert tr.kind == "poses" and tr.T == 501
