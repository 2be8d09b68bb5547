"""Full-page screenshots of a report.html in headless Chromium: what a reader sees in a browser.

Not a test (CI has no Chromium); a look at the screen layout, which WeasyPrint's print layout does
not show (the report's CSS has rules for both). Usage::

    python tools/screenshot_report.py out/report.html --out /tmp/shots [--width 1200] [--chunk 4000]

It asks Chromium for the page's height (``--dump-dom`` of a copy that writes the height into the DOM),
then takes screenshots of ``--width`` x ``--chunk`` pixels down the page (a copy shifted up by a negative
margin for each chunk; one screenshot of the whole page can exceed Chromium's largest surface), and
prints the PNG files. Open them with an image viewer.
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

BROWSERS = ("chromium", "chromium-browser", "google-chrome")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--force-device-scale-factor=1"]
HEIGHT_PROBE = ("<script>window.addEventListener('load', () => document.body.setAttribute('data-page-height', "
                "String(document.documentElement.scrollHeight)));</script>")


def browser() -> str:
    """The first Chromium found on PATH (or /usr/bin/chromium)."""
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    raise SystemExit("screenshot_report: no Chromium found (tried " + ", ".join(BROWSERS) + "); "
                     "on Debian: apt-get install chromium")


def _with(html: str, extra: str) -> str:
    """``html`` with ``extra`` inserted before </body>."""
    i = html.rfind("</body>")
    return html[:i] + extra + html[i:] if i >= 0 else html + extra


def page_height(exe: str, html: str, width: int, tmp: Path) -> int:
    """The document's scroll height [CSS px] at ``width``, as Chromium lays it out."""
    probe = tmp / "probe.html"
    probe.write_text(_with(html, HEIGHT_PROBE), encoding="utf-8")
    dom = subprocess.run([exe, *FLAGS, f"--window-size={width},1000", "--virtual-time-budget=5000", "--dump-dom",
                          probe.as_uri()], capture_output=True, text=True, timeout=120).stdout
    m = re.search(r'data-page-height="(\d+)"', dom)
    if not m:
        raise SystemExit("screenshot_report: Chromium did not report the page height")
    return int(m.group(1))


def screenshots(report: Path, out: Path, width: int = 1200, chunk: int = 4000) -> list[Path]:
    """PNG screenshots of ``report`` from top to bottom, ``width`` x at most ``chunk`` pixels each."""
    exe = browser()
    html = report.read_text(encoding="utf-8")
    out.mkdir(parents=True, exist_ok=True)
    files = []
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        height = page_height(exe, html, width, tmp)
        for k, top in enumerate(range(0, height, chunk)):
            n = min(chunk, height - top)
            page = tmp / f"part{k}.html"     # shift the page up: the chunk starts at the window's top
            page.write_text(_with(html, f"<style>html {{ margin-top: -{top}px; }}</style>"), encoding="utf-8")
            png = out / f"{report.stem}-{k + 1:02d}.png"
            subprocess.run([exe, *FLAGS, f"--window-size={width},{n}", "--virtual-time-budget=5000",
                            f"--screenshot={png}", page.as_uri()], capture_output=True, timeout=120, check=True)
            files.append(png)
    return files


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=Path, help="report.html (or sweep_report.html)")
    ap.add_argument("--out", type=Path, default=Path("screenshots"), help="folder for the PNGs")
    ap.add_argument("--width", type=int, default=1200, help="window width [px]")
    ap.add_argument("--chunk", type=int, default=4000, help="height of one screenshot [px]")
    a = ap.parse_args(argv)
    if not a.report.is_file():
        print(f"screenshot_report: {a.report}: no such file", file=sys.stderr)
        return 2
    for f in screenshots(a.report, a.out, a.width, a.chunk):
        print(f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
