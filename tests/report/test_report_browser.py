"""Reports in headless Chromium (Debian's package, driven by Playwright): the page
loads with no console errors, every image loads, and the embedded replay shows."""

import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import tomli_w

CHROMIUM = os.environ.get("ARMTRACK_CHROMIUM", "/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--allow-file-access-from-files"]

playwright_api = pytest.importorskip(
    "playwright.sync_api", reason="browser test needs Playwright's Python package: pip install playwright")
if not (Path(CHROMIUM).is_file() or shutil.which(CHROMIUM)):
    pytest.skip(f"browser test needs Chromium at {CHROMIUM}: apt-get install -y chromium", allow_module_level=True)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        yield b
        b.close()


def _check_page(browser, path: Path, min_images: int):
    page = browser.new_page(viewport={"width": 1200, "height": 900})
    errors = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(path.resolve().as_uri())
    page.wait_for_load_state("load")
    imgs = page.eval_on_selector_all(
        "img", "els => els.map(e => ({src: e.getAttribute('src'), ok: e.complete && e.naturalWidth > 0}))")
    page.close()
    assert not errors, errors
    assert len(imgs) >= min_images
    bad = [i["src"] for i in imgs if not i["ok"]]
    assert not bad, f"images that did not load: {bad}"


def test_run_report_with_verification_and_replay(browser, tmp_path):
    from armtrack.experiments.scenario import run_scenario

    sc = {
        "name": "report test", "duration": 0.5,
        "robot": {"model": "elbow3"},
        "plant": {"type": "kinematic"},
        "reference": {"type": "helix", "space": "task"},
        "initial": {"ik_guess": [1.57, 0.2, 1.8]},
        "controller": {"type": "task_pd_clik", "params": {"Kp": 200.0, "Td": 1.0}},
        "verify": {"cell": str(ROOT / "scenarios" / "seed003_cell.toml")},
        "output": {"log_every": 20},
    }
    f = tmp_path / "s.toml"
    f.write_text(tomli_w.dumps(sc))
    out = tmp_path / "run"
    run_scenario(f, out)
    _check_page(browser, out / "report.html", min_images=3)
    text = (out / "report.html").read_text()
    assert "NOT feasible" in text          # the seed-003 helix breaks the Table 3 limits
    assert 'src="replay.html"' in text and (out / "replay.html").exists()


SWEEP_BASE = {
    "name": "sweep report test", "duration": 0.3,
    "robot": {"model": "planar2"},
    "reference": {"type": "circle", "space": "task", "params": {"center": [1.0, 0.5], "radius": 0.3}},
    "controller": {"type": "pd", "params": {"Kp": [100.0, 100.0], "Kd": [20.0, 20.0]}},
    "output": {"log_every": 50},
}


def test_sweep_report_renders_figures_and_tables(browser, tmp_path):
    """A real (small) sweep, its report as ``armtrack sweep`` writes it, in the browser."""
    from armtrack.experiments.sweep import load_sweep, run_sweep
    from armtrack.experiments.sweep_report import write_sweep_report

    (tmp_path / "base.toml").write_text(tomli_w.dumps(SWEEP_BASE))
    # Kd = 1e6 diverges (far outside RK4's stability region at dt = 1 ms): failed runs, a table.
    grid = {"controller.params.Kp": [[50.0, 50.0], [100.0, 100.0], [200.0, 200.0]],
            "controller.params.Kd": [[20.0, 20.0], [1e6, 1e6]]}
    (tmp_path / "sweep.toml").write_text(tomli_w.dumps({"scenario": "base.toml", "seeds": 2, "grid": grid}))
    spec = load_sweep(tmp_path / "sweep.toml")
    out = tmp_path / "sweep"
    rows = run_sweep(spec, out, workers=1)
    failed = [r for r in rows if r["status"] != "done"]
    assert len(rows) == 12 and len(failed) == 6
    path = write_sweep_report(out, spec, rows)
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert len(pngs) >= 3                       # each metric against Kp (Kd has one finished value)
    _check_page(browser, path, min_images=len(pngs))

    page = browser.new_page(viewport={"width": 1200, "height": 900})
    page.goto(path.resolve().as_uri())
    page.wait_for_load_state("load")
    figs = page.eval_on_selector_all("figure", """els => els.map(f => {
        const i = f.querySelector('img'), r = i.getBoundingClientRect();
        return {src: i.getAttribute('src'), w: i.naturalWidth, h: i.naturalHeight, rw: r.width, rh: r.height,
                caption: f.querySelector('figcaption').textContent}; })""")
    assert sorted(f["src"] for f in figs) == pngs
    for f in figs:
        assert f["w"] > 300 and f["h"] > 150 and f["rw"] > 300 and f["rh"] > 150, f    # decoded and laid out
        assert "controller.params.Kp" in f["caption"], f
    assert {f["caption"].split(" against ")[0] for f in figs} >= {"rms_error", "max_error", "final_error"}
    # The figure really shows a plot: not a blank image.
    from PIL import Image
    shot = np.asarray(Image.open(io.BytesIO(page.locator("figure img").first.screenshot())).convert("L"), float)
    assert shot.std() > 5.0
    # The summary line and the table of failed runs, one row per failure, rendered.
    assert "12 runs, 6 done, 6 failed" in page.inner_text("body")
    assert page.locator("h2", has_text="Failed runs").is_visible()
    table = page.locator("table")
    assert table.count() == 1 and table.is_visible() and table.bounding_box()["height"] > 6 * 10
    assert page.eval_on_selector_all("table thead th", "els => els.map(e => e.textContent)") == \
        ["id", "seed", "overrides", "error"]
    cells = page.eval_on_selector_all("table tbody tr", "rs => rs.map(r => [...r.cells].map(c => c.textContent))")
    assert sorted(c[0] for c in cells) == sorted(r["id"] for r in failed)
    assert all("DivergenceError" in c[3] for c in cells)
    page.close()


def test_index_report_loads(browser, tmp_path):
    from armtrack.experiments.index import write_index
    from armtrack.report.html import Report
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sub = tmp_path / "seedX"
    rep = Report(sub, "x")
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    rep.figure(fig, "f", "a figure")
    rep.write()
    summary = {"seedX": {"seconds": 1.0, "report": "seedX/report.html",
                         "results": {"comparison": {"title": "t", "header": ["a", "ours", "paper"],
                                                    "rows": [["x", 1.0, 2.0]], "notes": ["n"]}}}}
    idx = write_index(tmp_path, summary)
    _check_page(browser, idx, min_images=0)
    _check_page(browser, sub / "report.html", min_images=1)
