"""The offline HTML replay in headless Chromium: no console errors, no network, play, scrub, a visible robot.

Needs Debian's ``chromium`` (``apt-get install -y chromium``) and Playwright's
Python package (``pip install playwright``); Playwright's own browser
download is not used.  Set ``ARMTRACK_SCREENSHOT_DIR`` to keep the screenshots.
"""

import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from armtrack.report import replay as RP
from armtrack.report.replay_html import write_html
from armtrack.robot.io import get_model

CHROMIUM = os.environ.get("ARMTRACK_CHROMIUM", "/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]

playwright_api = pytest.importorskip(
    "playwright.sync_api", reason="browser test needs Playwright's Python package: pip install playwright")
if not (Path(CHROMIUM).is_file() or shutil.which(CHROMIUM)):
    pytest.skip(f"browser test needs Chromium at {CHROMIUM}: apt-get install -y chromium",
                allow_module_level=True)

from test_replay import CELL, cell, make_run, status_dict, thickness  # noqa: E402


def _rgb255(c):
    return np.array([round(255 * x) for x in c])


def _count(img: np.ndarray, color, tol=6) -> int:
    return int(np.count_nonzero(np.all(np.abs(img[..., :3].astype(int) - _rgb255(color)) <= tol, axis=-1)))


def _png(data: bytes) -> np.ndarray:
    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


@pytest.fixture(scope="module")
def page_html(tmp_path_factory):
    log, robot = make_run(), get_model("elbow3")
    v = {**status_dict(log), "paint": {"thickness": thickness().tolist(), "grid": CELL["paint"]["grid"]}}
    s = RP.build_scene(log, robot, cell=cell(), verification=v)
    return write_html(s, tmp_path_factory.mktemp("replay") / "replay.html"), s


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        yield b
        b.close()


def _save(name, data):
    d = os.environ.get("ARMTRACK_SCREENSHOT_DIR")
    if d:
        Path(d).mkdir(parents=True, exist_ok=True)
        (Path(d) / name).write_bytes(data)


def test_offline_replay_plays_scrubs_and_shows_the_robot(browser, page_html):
    path, scene = page_html
    page = browser.new_page(viewport={"width": 1200, "height": 800})
    problems, requests = [], []
    page.on("console", lambda m: problems.append(f"console.{m.type}: {m.text}") if m.type in ("error", "warning")
            else None)
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.on("request", lambda r: requests.append(r.url))
    # The page's clock (requestAnimationFrame, performance.now, timers) is Playwright's fake
    # clock, which moves only when told: playback is checked against the page's own time
    # source, not against how fast this machine happens to run.
    page.clock.install(time=0)
    page.goto(path.as_uri())
    page.clock.pause_at(int(page.evaluate("Date.now()")) + 1000)   # from here time stands still ...
    page.clock.run_for(100)                                  # ... but for what we run: the first frames
    page.wait_for_function("() => window.armtrackReplay !== undefined && document.body.dataset.sample === '0'")
    assert page.evaluate("armtrackReplay.K") == scene.K

    # Play at a quarter speed: 10 ms samples, so 600 ms of page time advance 15 samples (the
    # fake animation frames come every 16 ms: +-1 sample of quantization).  Pause stops it.
    page.select_option("#speed", "0.25")
    page.click("#play")
    assert page.inner_text("#play") == "Pause"
    page.clock.run_for(200)
    assert page.evaluate("armtrackReplay.playing()")
    t0, s0 = page.evaluate("[performance.now(), armtrackReplay.sample()]")
    assert 3 <= s0 <= 6, s0                                  # 0.25 x 200 ms = 5 samples, less the first frame
    page.clock.run_for(600)
    t1, s1 = page.evaluate("[performance.now(), armtrackReplay.sample()]")
    assert t1 - t0 == pytest.approx(600.0)
    assert abs((s1 - s0) - 0.25 * (t1 - t0) / 10.0) <= 1, (s0, s1)
    assert int(page.evaluate("document.body.dataset.sample")) == s1      # and it was drawn
    page.click("#play")
    assert page.inner_text("#play") == "Play" and not page.evaluate("armtrackReplay.playing()")
    i = page.evaluate("armtrackReplay.sample()")
    page.clock.run_for(300)
    assert page.evaluate("armtrackReplay.sample()") == i
    # Played to the end, it stops on the last sample by itself: 1 s of run is 4 s of page time.
    page.click("#play")
    page.clock.run_for(4000)
    assert page.evaluate("[armtrackReplay.sample(), armtrackReplay.playing()]") == [scene.K - 1, False]
    assert page.inner_text("#play") == "Play"
    page.clock.resume()                                      # the rest is driven by input events

    # Scrub with the slider to a fine sample: the robot is drawn in its normal colour.
    page.fill("#scrub", "90")
    page.wait_for_function("() => document.body.dataset.sample === '90'")
    assert page.inner_text("#state") == "ok"
    _save("replay_ok.png", page.screenshot())
    img = _png(page.locator("#view").screenshot())          # the 3-D view alone (no legend, no timeline)
    n_blue = _count(img, RP.COLORS["robot"])
    assert n_blue > 500, n_blue
    assert _count(img, RP.COLORS["violation"], tol=4) < 0.01 * n_blue

    # Scrub to a colliding sample: the robot turns red and the label names the check.
    page.fill("#scrub", "35")
    page.wait_for_function("() => document.body.dataset.sample === '35'")
    assert page.inner_text("#state") == "COLLISION"
    _save("replay_collision.png", page.screenshot())
    img = _png(page.locator("#view").screenshot())
    assert _count(img, RP.COLORS["violation"]) > 500
    assert _count(img, RP.COLORS["robot"]) < 0.05 * n_blue

    # The timeline strip: red where the collision is; a click seeks there.
    tl = page.locator("#timeline")
    box = tl.bounding_box()
    strip = _png(tl.screenshot())
    cols = np.flatnonzero(np.all(np.abs(strip[2].astype(int) - _rgb255(RP.COLORS["violation"])) <= 6, axis=-1))
    assert cols.size > 0
    f = cols.mean() / strip.shape[1]
    assert 0.28 < f < 0.42                                   # the collision spans t = 0.30 .. 0.39 s of 1 s
    page.mouse.click(box["x"] + 0.05 * box["width"], box["y"] + box["height"] / 2)
    page.wait_for_function("() => +document.body.dataset.sample <= 6")

    # Orbit by dragging: the picture changes, the robot stays visible.
    before = _png(page.locator("#view").screenshot())
    v = page.locator("#view").bounding_box()
    page.mouse.move(v["x"] + 300, v["y"] + 300)
    page.mouse.down()
    page.mouse.move(v["x"] + 420, v["y"] + 260, steps=5)
    page.mouse.up()
    after = _png(page.locator("#view").screenshot())
    assert np.mean(np.any(before != after, axis=-1)) > 0.01
    assert _count(after, RP.COLORS["robot"]) > 300

    # Paint colour bar and the events panel are there.
    assert "Paint thickness on pipe" in page.inner_text("#side")
    assert "COLLISION" in page.inner_text("#events") and "NEAR_MISS" in page.inner_text("#events")

    assert problems == []
    assert all(u.startswith(("file:", "data:", "about:")) for u in requests), requests
    page.close()


def test_replay_without_cell_or_verification(browser, tmp_path):
    s = RP.build_scene(make_run(), get_model("elbow3"))
    path = write_html(s, tmp_path / "bare.html")
    page = browser.new_page(viewport={"width": 900, "height": 600})
    problems = []
    page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: problems.append(str(e)))
    page.goto(path.as_uri())
    page.wait_for_function("() => document.body.dataset.sample === '0'")
    page.keyboard.press("Space")
    page.wait_for_function("() => armtrackReplay.sample() > 0", timeout=10_000)
    page.keyboard.press("Space")
    assert "no verification" in page.inner_text("#notes")
    shot = page.screenshot()
    _save("replay_bare.png", shot)
    assert _count(_png(shot), RP.COLORS["robot"]) + _count(_png(shot), RP.COLORS["violation"]) > 300
    assert problems == []
    page.close()
