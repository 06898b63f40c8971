"""Regenerate the report screenshots of the documentation (docs/_static/screenshots/*.png).

    python docs/make_screenshots.py                 # runs `armtrack reproduce all --quick` into a temp folder
    python docs/make_screenshots.py --from out      # uses the reports of an earlier `armtrack reproduce all --out out`

Headless Chromium (Debian's ``chromium`` package, ``/usr/bin/chromium``)
renders each report at a fixed window size; the PNG is then reduced to a
256-colour palette with Pillow (a matplotlib dependency) so that each file
stays well under 300 KB.  Nothing here is needed to build the docs: the PNGs
are committed.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "_static" / "screenshots"

#: (file name, report relative to the output folder, window width, height in px).
SHOTS = [
    ("index.png", "index.html", 1200, 1000),
    ("seed000_report.png", "seed000/report.html", 1200, 1400),
    ("seed002_report.png", "seed002/report.html", 1200, 1100),
    ("seed003_report.png", "seed003/report.html", 1200, 1300),
]
MAX_BYTES = 300_000


def chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        exe = shutil.which(name)
        if exe:
            return exe
    sys.exit("error: no Chromium found (apt-get install -y chromium)")


def shoot(browser: str, html: Path, png: Path, width: int, height: int) -> None:
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--force-device-scale-factor=1",
           f"--window-size={width},{height}", f"--screenshot={png}", html.resolve().as_uri()]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if r.returncode != 0 or not png.is_file():
        sys.exit(f"error: chromium failed on {html}:\n{r.stderr[-2000:]}")


def shrink(png: Path) -> int:
    """Quantize to a 256-colour palette (reports are flat colours and text: no visible loss)."""
    from PIL import Image

    with Image.open(png) as im:
        im.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(png, optimize=True)
    return png.stat().st_size


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="src", type=Path, help="folder of an earlier `armtrack reproduce all --out`")
    args = ap.parse_args(argv)
    browser = chromium()
    with tempfile.TemporaryDirectory() as tmp:
        src = args.src
        if src is None:
            src = Path(tmp) / "out"
            subprocess.run([sys.executable, "-m", "armtrack.cli", "reproduce", "all", "--quick", "--out", str(src), "-q"],
                           check=True)
        OUT.mkdir(parents=True, exist_ok=True)
        for name, rel, w, h in SHOTS:
            html = src / rel
            if not html.is_file():
                sys.exit(f"error: {html} not found")
            png = OUT / name
            shoot(browser, html, png, w, h)
            size = shrink(png)
            print(f"{png.relative_to(HERE.parent)}: {size / 1e3:.0f} KB")
            if size > MAX_BYTES:
                sys.exit(f"error: {png} is {size} bytes (> {MAX_BYTES}); lower its window height in SHOTS")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
