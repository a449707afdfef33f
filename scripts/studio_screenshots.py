"""Screenshots of the real studio page for the README and docs/studio.md, at the two screen sizes it is laid out for:
docs/images/studio_1280x800.png and docs/images/studio_1920x1080.png (a take's frame side by side raw and corrected,
a pinned slider, a refinement with a drag, a bookmark), and of its take timeline, docs/images/studio_timeline.png (a
bundled take opened at its worst frame with a range pinned), in headless Debian chromium against a real daemon and
refinement service that ``onmodel studio`` starts on private endpoints.

    python scripts/studio_screenshots.py [--out docs/images]
"""

from __future__ import annotations

import argparse
import io
import os
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from onmodel.paths import bundled_takes  # noqa: E402
from onmodel.viewer.studio.launch import start_child  # noqa: E402

CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
#: A frame of the first bundled take with a clear expression (a smile with the jaw a little open).
TAKE_ROW = 1630
SIZES = ((1280, 800), (1920, 1080))
WAIT_MS = 120_000


def open_page(browser: Any, url: str, size: tuple[int, int]) -> Any:
    page = browser.new_context(viewport={"width": size[0], "height": size[1]}).new_page()
    page.set_default_timeout(WAIT_MS)
    page.goto(url)
    page.wait_for_function("() => window.studio && window.studio.state.connected && "
                           "window.studio.state.channels.length === 52 && window.studio.faces")
    return page


def shoot(browser: Any, url: str, size: tuple[int, int], out: Path) -> None:
    page = open_page(browser, url, size)
    page.fill("#take-path", str(bundled_takes()[0]))
    page.fill("#take-row", str(TAKE_ROW))
    page.click("#take-form button[type=submit]")
    page.wait_for_function("() => window.studio.state.frame && window.studio.state.driven.size === 52")
    page.check("#side-by-side")
    page.click("#refine")
    page.wait_for_function("() => window.studio.metrics.refine.length > 0")
    page.wait_for_function("() => document.querySelectorAll('#previews .preview').length === 5")
    box = page.locator("#map").bounding_box()
    page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.5)
    page.mouse.down()
    for k in range(1, 12):
        x, y = 0.5 + 0.012 * k, 0.5 - 0.01 * k
        page.mouse.move(box["x"] + box["width"] * x, box["y"] + box["height"] * y)
    page.mouse.up()
    page.wait_for_function("() => window.studio.metrics.decode.length > 0")
    page.click(".slider[data-name=jawOpen] .pin")
    page.wait_for_function("() => window.studio.state.frame.mode === 'pinned'")
    page.fill("#bookmark-name", f"softer smile {size[0]}")
    page.click("#bookmark-form button[type=submit]")
    page.wait_for_function("() => document.querySelectorAll('#bookmarks li').length > 0")
    page.evaluate("() => window.scrollTo(0, 0)")  # the top of the page (the bookmark button scrolled it)
    page.wait_for_timeout(1500)
    page.screenshot(path=str(out / f"studio_{size[0]}x{size[1]}.png"))
    page.context.close()


def wait_until_drawn(page: Any, selector: str) -> None:
    """The faces are drawn in a worker and reach the screen some frames after the page gave their weights: wait until
    the element shows more than its blank background."""
    import numpy as np
    from PIL import Image

    deadline = time.monotonic() + WAIT_MS / 1e3
    while np.asarray(Image.open(io.BytesIO(page.locator(selector).screenshot())).convert("L")).std() < 10:
        if time.monotonic() > deadline:
            raise SystemExit(f"{selector} was still blank after {WAIT_MS / 1e3:.0f} s")
        page.wait_for_timeout(200)


def shoot_timeline(browser: Any, url: str, out: Path) -> None:
    page = open_page(browser, url, SIZES[0])
    page.fill("#tl-take", bundled_takes()[0].stem)
    page.click("#tl-open-form button[type=submit]")
    page.wait_for_function("() => window.studio.timeline.shown && window.studio.timeline.faces")
    worst = int(page.evaluate("window.studio.timeline.take.worst[0].frame"))
    page.select_option("#tl-pin-name", "jawOpen")
    page.fill("#tl-first", str(max(0, worst - 60)))
    page.fill("#tl-last", str(worst + 60))
    page.fill("#tl-pin-value", "0.3")
    page.click("#tl-pin")
    page.wait_for_function("() => window.studio.timeline.take.fixes.length === 1")
    page.click(f"#tl-worst button[data-frame='{worst}']")
    page.wait_for_function(f"() => window.studio.timeline.shown && window.studio.timeline.shown.frame === {worst}")
    for face in ("#tl-face-raw", "#tl-face-corrected"):
        wait_until_drawn(page, face)
    page.locator("#timeline-pane").screenshot(path=str(out / "studio_timeline.png"))
    page.context.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "images")
    args = parser.parse_args()
    chromium = shutil.which("chromium")
    if chromium is None:
        raise SystemExit("needs Debian's chromium (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    args.out.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix="omshot", dir="/tmp"))
    eps = {role: f"ipc://{folder}/{role}" for role in ("control", "input", "output", "refine")}
    proc, url = start_child(["--port", "0", "--db", str(folder / "bm.sqlite"),
                             *[a for role, ep in eps.items() for a in (f"--{role}", ep)]],
                            dict(os.environ, XDG_RUNTIME_DIR=str(folder), XDG_DATA_HOME=str(folder)))
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            for size in SIZES:
                shoot(browser, url, size, args.out)
            shoot_timeline(browser, url, args.out)
            browser.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        shutil.rmtree(folder, ignore_errors=True)
    print("wrote " + ", ".join(str(args.out / name) for name in
                               [*(f"studio_{w}x{h}.png" for w, h in SIZES), "studio_timeline.png"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
